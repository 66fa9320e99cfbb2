//! Plots of sweep tables and tank replays: `ensemble plot DIR --kind K`.
//!
//! Each plot is first built as a plain [`Figure`] (series of lines, dots,
//! bands, intervals or heatmap cells, with axes and legend entries) from the
//! Parquet tables of a sweep folder, then drawn to PNG or SVG with plotters
//! and the bundled DejaVu Sans font. The kinds:
//!
//! * `trajectories`: Y*(t) as lines and a few trials as dots per task
//!   (timeseries.parquet), as in the paper's Figs. 2-5;
//! * `band`: per task the ensemble mean with a pointwise 95% band and Y*(t);
//! * `heatmap`: the mean of a metric over two grid axes (trials.parquet, or
//!   summary.parquet for per-cell metrics such as `rmse_of_mean`);
//! * `extinction`: P(extinction) with Wilson 95% intervals against an axis;
//! * `tank`: a tank replay's counts against a simulated ensemble's band;
//! * `tune`: a tune's search path, or its Pareto front.

pub mod agreement;
pub mod build;
pub mod figure;
pub mod font;
pub mod glyphs;
pub mod grid;
pub mod render;
pub mod tables;
pub mod tune;

pub use build::{band, tank, trajectories, BandMethod};
pub use figure::{Axis, ColourBar, Figure, Mark, Point, Series};
pub use grid::{extinction, heatmap};
pub use render::{render, Format};

use crate::error::{Error, Result};
use std::path::PathBuf;

/// Which plot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Kind {
    /// Y*(t) as lines and a few trials as dots, per task.
    #[default]
    Trajectories,
    /// Ensemble mean with a pointwise 95% band and Y*(t), per task.
    Band,
    /// Mean of a metric over two grid axes, values written in the cells.
    Heatmap,
    /// P(extinction) with Wilson 95% intervals against a grid axis.
    Extinction,
    /// A tank replay against a simulated ensemble (--ensemble).
    Tank,
    /// A tune's search path (DIR of `ensemble tune`), or its Pareto front.
    Tune,
    /// A micro sweep's max |z| against its pairwise SSA peer, against the
    /// well-mixedness diagnostic, per cell.
    Agreement,
    /// The simulated N Var Y_i(t_end) against the linear noise
    /// approximation's C_ii, against a grid axis (a sweep with lna = true).
    Lna,
}

impl Kind {
    /// The name used on the command line and in default file names.
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Trajectories => "trajectories",
            Kind::Band => "band",
            Kind::Heatmap => "heatmap",
            Kind::Extinction => "extinction",
            Kind::Tank => "tank",
            Kind::Tune => "tune",
            Kind::Agreement => "agreement",
            Kind::Lna => "lna",
        }
    }
}

/// Arguments of `ensemble plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The sweep's output folder (for --kind tank: the folder written by `ensemble replay`).
    #[arg(value_name = "DIR")]
    pub dir: PathBuf,
    /// Which plot.
    #[arg(long, value_enum, default_value_t = Kind::Trajectories)]
    pub kind: Kind,
    /// Output file, .png or .svg (default `DIR/plot-<kind>.png`).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The cell to plot (trajectories, band; for tank: the ensemble's cell).
    #[arg(long, default_value_t = 0)]
    pub cell: u32,
    /// Trials shown as dots (trajectories).
    #[arg(long, default_value_t = 5)]
    pub trials: usize,
    /// Grid axis on the horizontal axis, a dotted key as in the table columns
    /// (heatmap: default the first axis; extinction: default init.N or the first axis).
    #[arg(long)]
    pub x: Option<String>,
    /// Grid axis on the vertical axis (heatmap; default the next independent axis).
    #[arg(long)]
    pub y: Option<String>,
    /// Heatmap metric: a column of trials.parquet (rmse, rmse_late, mae, ...)
    /// or of summary.parquet (rmse_of_mean, p_extinct, ...).
    #[arg(long, default_value = "rmse")]
    pub metric: String,
    /// How the 95% band is computed: `se`, the interval of the mean (the
    /// default of band), or `quantile`, where the trials lie (the default of
    /// tank).
    #[arg(long, value_enum)]
    pub band: Option<BandMethod>,
    /// The simulated ensemble to compare a tank replay with (tank): a sweep
    /// folder written with --timeseries.
    #[arg(long, value_name = "SWEEPDIR")]
    pub ensemble: Option<PathBuf>,
    /// Band: draw the linear noise approximation's mean ± 1.96 sd over the
    /// simulated band (from the folder's lna.parquet; the band defaults to
    /// the trials' 2.5-97.5% quantiles).
    #[arg(long)]
    pub lna: bool,
    /// Keep only the cells with this grid value (heatmap, extinction, lna; repeatable).
    #[arg(long = "where", value_name = "KEY=VALUE")]
    pub filters: Vec<String>,
    /// Replace the title.
    #[arg(long)]
    pub title: Option<String>,
}

impl PlotArgs {
    /// The defaults of the command line for a folder and a kind.
    pub fn new(dir: impl Into<PathBuf>, kind: Kind) -> PlotArgs {
        PlotArgs {
            dir: dir.into(),
            kind,
            out: None,
            cell: 0,
            trials: 5,
            x: None,
            y: None,
            metric: "rmse".into(),
            band: None,
            ensemble: None,
            lna: false,
            filters: Vec::new(),
            title: None,
        }
    }

    /// The output file: --out, or `DIR/plot-<kind>.png`.
    pub fn out_path(&self) -> PathBuf {
        self.out
            .clone()
            .unwrap_or_else(|| self.dir.join(format!("plot-{}.png", self.kind.as_str())))
    }
}

/// Build the figure the arguments describe, without drawing it.
///
/// # Errors
/// Missing folders, tables or columns; unknown cells, axes or metrics.
pub fn figure(args: &PlotArgs) -> Result<Figure> {
    if args.lna && args.kind != Kind::Band {
        return Err(Error::invalid("--lna", "applies to --kind band"));
    }
    let mut fig = match args.kind {
        Kind::Trajectories => trajectories(&args.dir, args.cell, args.trials)?,
        // Beside the LNA the band of interest is where the trials lie.
        Kind::Band => build::band_with(
            &args.dir,
            args.cell,
            args.band.unwrap_or(if args.lna {
                BandMethod::Quantile
            } else {
                BandMethod::Se
            }),
            args.lna,
        )?,
        Kind::Heatmap => heatmap(
            &args.dir,
            args.x.as_deref(),
            args.y.as_deref(),
            &args.metric,
            &args.filters,
        )?,
        Kind::Extinction => extinction(&args.dir, args.x.as_deref(), &args.filters)?,
        Kind::Lna => grid::lna_variance(&args.dir, args.x.as_deref(), &args.filters)?,
        Kind::Tune => tune::tune(&args.dir)?,
        Kind::Agreement => agreement::agreement(&args.dir)?,
        Kind::Tank => {
            let ens = args.ensemble.as_ref().ok_or_else(|| {
                Error::invalid(
                    "--ensemble",
                    "the tank plot needs --ensemble SWEEPDIR: a sweep of the same parameters run with --timeseries",
                )
            })?;
            tank(
                &args.dir,
                ens,
                args.cell,
                args.band.unwrap_or(BandMethod::Quantile),
            )?
        }
    };
    if let Some(t) = &args.title {
        fig.title = t.clone();
    }
    Ok(fig)
}

/// `ensemble plot`: build the figure and draw it; returns the file written.
///
/// # Errors
/// As [`figure()`], an unknown output extension, or I/O failures.
pub fn run(args: &PlotArgs) -> Result<PathBuf> {
    let out = args.out_path();
    Format::of(&out)?;
    let fig = figure(args)?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    render(&fig, &out)?;
    Ok(out)
}
