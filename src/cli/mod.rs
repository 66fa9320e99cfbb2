//! Command-line interface: clap types and the one step that turns them into
//! library calls. Below this module only the plot options know clap (they
//! derive its traits, so `ensemble plot` takes them as they are).

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// The name standard output goes by in errors.
pub const STDOUT: &str = "standard output";

/// A write to standard output: a failure (a full disk) is an error naming
/// it, but a reader that went away (`ensemble ode example1 | head -1`) is
/// not: the command runs on, quietly, to its own exit code, so that the
/// verdict of `check` (exit 1 on a regression) or a sweep's failed trials
/// do not turn into 0 when nobody reads the report to its end.
pub(crate) fn written(r: std::io::Result<()>) -> ensemble::error::Result<()> {
    match r {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other.map_err(|e| ensemble::error::Error::io(STDOUT, e)),
    }
}

/// `println!` that returns a write failure (full disk) as an error instead of
/// panicking, and goes on past a closed pipe ([`written`]).
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        crate::cli::written(writeln!(std::io::stdout().lock(), $($arg)*))?
    }};
}

/// `print!` that returns a write failure as an error ([`written`]).
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        crate::cli::written(write!(std::io::stdout().lock(), $($arg)*))?
    }};
}

mod commands;
mod report;

pub use commands::run;

/// Seeded stochastic ensemble experiments for robot teams.
#[derive(Debug, Parser)]
#[command(
    name = "ensemble",
    version = concat!(env!("CARGO_PKG_VERSION"), " (git ", env!("ENSEMBLE_GIT_REV"), ")"),
    about,
    long_about = None
)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Equilibrium, Jacobian spectra and classification of a model.
    Analyze {
        #[command(flatten)]
        model: ModelArgs,
        /// Print one JSON object.
        #[arg(long)]
        json: bool,
        /// Scan a uniform exploration value, KEY=FROM:TO:COUNT with KEY
        /// exploration.epsilon or exploration.q: the continued interior
        /// equilibrium, its spectrum, the ODE's omega-limit amplitude at each
        /// value, and the Hopf points between them.
        #[arg(long, value_name = "KEY=FROM:TO:COUNT")]
        scan: Option<String>,
        /// With --scan: length of each ODE run whose last tenth gives the
        /// amplitude (reference time).
        #[arg(long, default_value_t = 5000.0, requires = "scan")]
        cycle_time: f64,
    },
    /// Integrate the replicator (or the pairwise mean field) and print Y(t).
    Ode {
        #[command(flatten)]
        model: ModelArgs,
        /// Initial fractions, comma-separated (default: the model's y0).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        y0: Option<Vec<f64>>,
        /// End time [default: 100; with --reference, the spec's t_end].
        #[arg(long)]
        t_end: Option<f64>,
        /// Output spacing [default: 0.1; with --reference, the spec's dt_out].
        #[arg(long)]
        dt_out: Option<f64>,
        /// Integrate the mean field of an SSA network instead of the replicator.
        #[arg(long, value_enum)]
        mean_field: Option<MeanField>,
        /// Print the spec's reference Y*(t) (MODEL is a spec file): a
        /// `[reference]` table or formulas as the runs see them (the spec's
        /// t_end unless --t-end is given), or the ODE its kind names.
        #[arg(long, conflicts_with_all = ["mean_field", "y0"])]
        reference: bool,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Csv)]
        format: Format,
        /// Output file (default: standard output; required for parquet).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// The linear noise approximation of a spec's cells (MODEL.md §13): the
    /// mean and covariance of the task fractions on the output grid into
    /// OUT/lna.parquet, and the predicted per-trial E[rmse^2], without
    /// simulating.
    Lna {
        /// The spec file (TOML): task-model SSA cells.
        spec: PathBuf,
        /// Output folder (default results/lna-<name>/).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a key: --set init.N=5000 (TOML value).
        #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
        sets: Vec<String>,
        /// Print the per-cell predictions as one JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Tasks, payoff matrix, task-graph edges and the implied reactions.
    Model {
        #[command(flatten)]
        model: ModelArgs,
    },
    /// Run replicates of one parameter point (a one-cell sweep with timeseries).
    Simulate {
        #[command(flatten)]
        run: RunArgs,
    },
    /// Run a sweep: every cell of the grid, replicated, into Parquet tables.
    Sweep {
        #[command(flatten)]
        run: RunArgs,
        /// Also write timeseries.parquet.
        #[arg(long)]
        timeseries: bool,
        /// Run only the trials t with t mod n == i ("i/n"); then `ensemble merge`.
        #[arg(long)]
        shard: Option<String>,
    },
    /// Regression check: does a candidate sweep differ from a baseline?
    ///
    /// Per cell and metric, Welch's t test on the means (and Fisher's exact
    /// test on extinction counts, optionally KS on the rmse distribution), with
    /// Holm-Bonferroni over all tests. Exit 1 on a regression.
    Check {
        /// The baseline's folder (e.g. results/baselines/NAME/).
        #[arg(long)]
        baseline: PathBuf,
        /// The candidate sweep's folder.
        #[arg(long)]
        candidate: PathBuf,
        /// Family-wise error rate.
        #[arg(long, default_value_t = 0.01)]
        alpha: f64,
        /// Metrics to test (columns of trials.parquet), comma-separated.
        #[arg(long, value_delimiter = ',')]
        metrics: Vec<String>,
        /// Also test the rmse distribution with Kolmogorov-Smirnov.
        #[arg(long)]
        ks: bool,
        /// Require identical tables instead (same seeds, same code).
        #[arg(long)]
        exact: bool,
    },
    /// Search gains (or any numeric keys) for the best tracking, with the
    /// effort of switching in view: Nelder-Mead over a box, every candidate
    /// on the same replicate seeds, then the best and the starting point on
    /// fresh seeds. Writes evaluations.parquet, best.toml and manifest.json.
    Tune(TuneArgs),
    /// Run a spec and store its tables as a baseline under results/baselines/NAME/.
    Baseline {
        /// The spec file (TOML).
        spec: PathBuf,
        /// Baseline name.
        #[arg(long)]
        name: String,
        /// Folder of baselines.
        #[arg(long, default_value = "results/baselines")]
        dir: PathBuf,
        /// Replace an existing baseline of that name.
        #[arg(long)]
        force: bool,
        /// Replicates per cell (overrides the spec).
        #[arg(long)]
        replicates: Option<u64>,
        /// Master seed (overrides the spec).
        #[arg(long)]
        seed: Option<u64>,
        /// Override a key (TOML value).
        #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
        sets: Vec<String>,
        /// Also store timeseries.parquet.
        #[arg(long)]
        timeseries: bool,
        /// Worker threads (0 = all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Write (and with --submit, submit) a Slurm job array of shards plus a merge job.
    Slurm {
        /// The spec file (TOML).
        spec: PathBuf,
        /// Number of shards (array tasks).
        #[arg(long)]
        shards: u64,
        /// Output folder of the sweep (default results/<name>/), on a shared file system.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Slurm partition.
        #[arg(long)]
        partition: Option<String>,
        /// Time limit per shard (Slurm syntax).
        #[arg(long)]
        time: Option<String>,
        /// CPUs per shard (its worker threads).
        #[arg(long, default_value_t = 1)]
        cpus_per_task: u32,
        /// Submit both jobs with sbatch and print their ids.
        #[arg(long)]
        submit: bool,
        /// Replicates per cell (overrides the spec).
        #[arg(long)]
        replicates: Option<u64>,
        /// Master seed (overrides the spec).
        #[arg(long)]
        seed: Option<u64>,
        /// Override a key (TOML value).
        #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
        sets: Vec<String>,
        /// Also write timeseries.parquet.
        #[arg(long)]
        timeseries: bool,
    },
    /// Plot a sweep's tables (trajectories, bands, heatmaps, extinction, tank replays) to PNG or SVG.
    Plot(ensemble::plot::PlotArgs),
    /// Replay logged tank runs (MCAP, tank log format v1) or, with
    /// --mapping, any ROS 2 bag through the sweep's metrics and tables:
    /// trials.parquet (engine "tank", one row per log), timeseries.parquet,
    /// interactions.parquet and, with --events, the task changes in the
    /// ground-truth layout.
    Replay {
        /// The logs: tank log format v1 .mcap files or, with --mapping or
        /// --inspect, ROS 2 bags (an .mcap file or a rosbag2 directory).
        #[arg(required = true)]
        logs: Vec<PathBuf>,
        /// Read the bags through this topic mapping (sweeps/mappings/README.md).
        #[arg(long, value_name = "MAP.toml")]
        mapping: Option<PathBuf>,
        /// List each bag's topics, types, message counts, rates and time
        /// ranges as comments, followed by a starting mapping file to edit;
        /// replays nothing.
        #[arg(long, conflicts_with = "mapping")]
        inspect: bool,
        /// Output folder (default results/replay-<first log's stem>/).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Also write the task changes: events.parquet (one log) or
        /// events/<stem>.parquet (several).
        #[arg(long)]
        events: bool,
        /// Output spacing in seconds (default 0.1, or the recorded sweep's).
        #[arg(long)]
        dt_out: Option<f64>,
        /// Override a key of the replay spec (TOML value), e.g. late_from=60.
        #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
        sets: Vec<String>,
        /// Extra interaction radius in metres for the encounter statistics
        /// (repeatable; the experiment's sensing radius is always included).
        #[arg(long = "radius")]
        radii: Vec<f64>,
        /// Accept a truncated log's readable prefix (flagged partial; exit 1).
        #[arg(long)]
        partial: bool,
        /// Print nothing on success.
        #[arg(long)]
        quiet: bool,
    },
    /// Join the parts of a sharded sweep into its final tables.
    Merge {
        /// The sweep's output folder.
        dir: PathBuf,
        /// Worker threads.
        #[arg(long, default_value_t = 0)]
        threads: usize,
    },
    /// Print a shell completion script: `ensemble completions bash > ~/.local/share/bash-completion/completions/ensemble`.
    Completions {
        /// The shell.
        shell: clap_complete::Shell,
    },
    /// Print the man page (roff): `ensemble man > ~/.local/share/man/man1/ensemble.1`.
    Man,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum MeanField {
    /// The paper's pairwise network: the replicator with K - K^T.
    Pairwise,
}

#[derive(Debug, Clone, Copy, PartialEq, ValueEnum)]
enum Format {
    Csv,
    Json,
    Parquet,
}

#[derive(Debug, Args)]
struct ModelArgs {
    /// example1, example2, or a TOML file with a [model] table.
    #[arg(value_name = "MODEL")]
    positional: Option<String>,
    /// Same as the positional MODEL.
    #[arg(long)]
    model: Option<String>,
    /// Preset parameter, name=value (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
    /// A custom payoff matrix as nested lists, e.g. '[[0,1],[1,0]]'.
    #[arg(long, allow_hyphen_values = true)]
    payoff: Option<String>,
    /// Uniform exploration rate ε (model.exploration.epsilon, MODEL.md §11).
    #[arg(
        long,
        value_name = "EPS",
        conflicts_with = "eigen_q",
        allow_hyphen_values = true
    )]
    epsilon: Option<f64>,
    /// The Eigen replicator-mutator with uniform mutation probability Q
    /// (model.exploration.form = "eigen", q = Q).
    #[arg(long, value_name = "Q", allow_hyphen_values = true)]
    eigen_q: Option<f64>,
}

/// The arguments of `ensemble tune`.
#[derive(Debug, Args)]
struct TuneArgs {
    /// The spec file (TOML), with one cell.
    spec: PathBuf,
    /// A key to tune and its range: --param control.gains.10=0:10 (repeat for each key).
    #[arg(long = "param", value_name = "KEY=LO:HI", required = true)]
    params: Vec<String>,
    /// Search the logarithms of the parameters (every range must be positive).
    #[arg(long)]
    log_scale: bool,
    /// The per-trial metric to minimise: rmse, rmse_late, mae, max_abs_err or switch_rate.
    #[arg(long, default_value = "rmse_late")]
    objective: String,
    /// Minimise objective + W x switch_rate (switches per robot per unit time).
    #[arg(long, default_value_t = 0.0, value_name = "W")]
    effort_weight: f64,
    /// Trace the trade-off instead: K tunes at effort weights from 0 to W
    /// (--effort-weight, or twice the weight that balances the two terms at
    /// the start), in OUT/w<k>/, and their bests in OUT/front.parquet.
    #[arg(long, value_name = "K")]
    pareto: Option<usize>,
    /// Candidates to evaluate at most (per weight with --pareto).
    #[arg(long, default_value_t = 60)]
    budget: u64,
    /// Replicates per candidate (overrides the spec).
    #[arg(long)]
    replicates: Option<u64>,
    /// Master seed (overrides the spec).
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder (default results/tune-<name>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Override a key before tuning: --set init.N=204 (TOML value).
    #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
    sets: Vec<String>,
    /// Continue an interrupted tune in the same folder (the same evaluations).
    #[arg(long)]
    resume: bool,
    /// No progress lines.
    #[arg(long)]
    quiet: bool,
}

#[derive(Debug, Args)]
struct RunArgs {
    /// The spec file (TOML).
    spec: PathBuf,
    /// Output folder (default results/<name>/).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Replicates per cell (overrides the spec).
    #[arg(long)]
    replicates: Option<u64>,
    /// Master seed (overrides the spec).
    #[arg(long)]
    seed: Option<u64>,
    /// Worker threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    threads: usize,
    /// Override a key: --set control.gains.10=0.05 (TOML value).
    #[arg(long = "set", value_name = "KEY=VALUE", allow_hyphen_values = true)]
    sets: Vec<String>,
    /// Finish an interrupted run in the same folder.
    #[arg(long, conflicts_with = "force")]
    resume: bool,
    /// Replace the tables already in the folder: the new run is written beside
    /// them and swapped in only when complete.
    #[arg(long)]
    force: bool,
    /// No progress bar (and no progress lines in a log).
    #[arg(long)]
    quiet: bool,
    /// Also record trials of the micro engine as tank logs (MCAP with
    /// Foxglove scene topics) into DIR: DIR/cell<id>_rep<r>.mcap.
    #[arg(long, value_name = "DIR")]
    record: Option<PathBuf>,
    /// Replicates to record in every cell: "0,1" or "0-4".
    #[arg(long, value_name = "LIST", default_value = "0", requires = "record")]
    record_replicates: String,
}
