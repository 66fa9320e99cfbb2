//! The resolved sweep: spec text -> overrides -> grid -> validated cells, and
//! the record of one finished trial ([`TrialRow`]). Everything here is a
//! plain value; the runner executes it and [`crate::output`] turns its records
//! into tables.

use crate::engine::{Outcome, Recorder};
use crate::error::{Error, Result};
use crate::metrics::Tracking;
use crate::output::provenance::{self, Provenance};
use crate::plan::CellPlan;
use crate::spec::grid::{CellPoint, Grid};
use crate::spec::{self, Spec};
use sha2::{Digest, Sha256};

/// Default replicates per cell.
pub const DEFAULT_REPLICATES: u64 = 100;
/// Default master seed.
pub const DEFAULT_SEED: u64 = 1;

/// One cell of the grid.
#[derive(Debug, Clone)]
pub struct Cell {
    /// Position in the grid (first axis slowest).
    pub id: u32,
    /// Assignments.
    pub point: CellPoint,
    /// Canonical parameter key (feeds the seeds).
    pub key: String,
    /// Prepared engine and grids.
    pub plan: CellPlan,
}

/// What the user asked for, before resolution.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize, PartialEq)]
pub struct Request {
    /// Where the spec came from (a path).
    pub origin: String,
    /// The spec, verbatim.
    pub spec_text: String,
    /// `--set key=value` arguments, in order.
    pub sets: Vec<String>,
    /// `--replicates`.
    pub replicates: Option<u64>,
    /// `--seed`.
    pub seed: Option<u64>,
    /// Write timeseries tables.
    pub timeseries: bool,
}

/// A resolved, validated sweep.
#[derive(Debug, Clone)]
pub struct Sweep {
    /// The request it came from.
    pub request: Request,
    /// The base spec (typed).
    pub spec: Spec,
    /// Sweep name.
    pub name: String,
    /// The grid.
    pub grid: Grid,
    /// Cells.
    pub cells: Vec<Cell>,
    /// Replicates per cell.
    pub replicates: u64,
    /// Master seed.
    pub seed: u64,
    /// SHA-256 of the spec text.
    pub spec_sha256: String,
    /// Whether the cells are task models (tracking metrics exist).
    pub task_model: bool,
    /// Names of the recorded species.
    pub species: Vec<String>,
    /// The LNA of every cell, in cell order, solved when the spec asks for
    /// it (`lna = true`) before any trial runs.
    pub lna: Option<Vec<crate::output::lna::CellLna>>,
    /// The folder a relative `reference.path` was read from (the spec's
    /// own, or the one a run file recorded); `None` for the working
    /// directory.
    base_dir: Option<std::path::PathBuf>,
}

/// The grid axis that overrides `--set key=value` in every cell, if any:
/// the key is an axis key or lies under one, or the value is a table that
/// holds an axis key below `key`.
fn shadowing_axis(grid: &Grid, key: &str, value: &toml::Value) -> Option<String> {
    if key == "grid" || key.starts_with("grid.") || key == "zip" {
        return None;
    }
    let holds = |rest: &str| {
        let mut v = value;
        for seg in rest.split('.') {
            match v.as_table().and_then(|t| t.get(seg)) {
                Some(next) => v = next,
                None => return false,
            }
        }
        true
    };
    grid.axes
        .iter()
        .flat_map(|a| a.keys.iter())
        .find(|ak| {
            key == ak.as_str()
                || key
                    .strip_prefix(ak.as_str())
                    .is_some_and(|r| r.starts_with('.'))
                || ak
                    .strip_prefix(key)
                    .and_then(|r| r.strip_prefix('.'))
                    .is_some_and(holds)
        })
        .cloned()
}

/// Hex SHA-256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let d = Sha256::digest(bytes);
    d.iter().map(|b| format!("{b:02x}")).collect()
}

fn spec_err(origin: &str, e: Error) -> Error {
    match e {
        Error::Invalid { topic, msg } => Error::Spec {
            path: origin.to_string(),
            msg: format!("{topic}: {msg}"),
        },
        other => other,
    }
}

impl Sweep {
    /// Resolve a request: parse, override, expand and validate every cell.
    ///
    /// # Errors
    /// Any spec error, naming the file and the key (and the cell).
    pub fn resolve(request: Request) -> Result<Sweep> {
        Sweep::resolve_in(request, None)
    }

    /// [`Sweep::resolve`], with the files a spec names (`reference.path`)
    /// read relative to `spec_dir` when given, else to the folder of the
    /// request's `origin` (relative to the working directory).
    ///
    /// # Errors
    /// As [`Sweep::resolve`].
    pub fn resolve_in(request: Request, spec_dir: Option<&std::path::Path>) -> Result<Sweep> {
        let origin = request.origin.clone();
        let base_dir = match spec_dir {
            Some(d) => Some(d.to_path_buf()),
            None => std::path::Path::new(&origin)
                .parent()
                .map(|p| p.to_path_buf()),
        };
        let mut table = spec::parse_table(&request.spec_text, &origin)?;
        let sets = request
            .sets
            .iter()
            .map(|s| spec::parse_set(s).map_err(|e| spec_err(&origin, e)))
            .collect::<Result<Vec<_>>>()?;
        for (k, v) in &sets {
            spec::set_dotted(&mut table, k, v.clone()).map_err(|e| spec_err(&origin, e))?;
        }
        let base = spec::typed(&table, &origin)?;
        let grid = Grid::from_table(&table).map_err(|e| spec_err(&origin, e))?;
        for (k, v) in &sets {
            if let Some(axis) = shadowing_axis(&grid, k, v) {
                // The axis's values replace it in every cell: the override
                // would change nothing, and the run would not be the one
                // asked for.
                return Err(Error::invalid(
                    format!("--set {k}"),
                    format!(
                        "`{axis}` is a grid axis of {origin}, whose values replace this in every cell; set the axis instead (--set 'grid.{axis}=[VALUE]' for a [grid] axis; for a [[zip]] axis, --set zip=[] removes the zips, then --set the key)"
                    ),
                ));
            }
        }
        let replicates = request
            .replicates
            .or(base.replicates)
            .unwrap_or(DEFAULT_REPLICATES);
        if replicates == 0 {
            return Err(Error::Spec {
                path: origin,
                msg: "replicates: must be at least 1".into(),
            });
        }
        if replicates > u32::MAX as u64 {
            return Err(Error::Spec {
                path: origin,
                msg: "replicates: at most 2^32 - 1".into(),
            });
        }
        let seed = request.seed.or(base.seed).unwrap_or(DEFAULT_SEED);
        let name = base.name.clone().unwrap_or_else(|| {
            std::path::Path::new(&origin)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "sweep".into())
        });
        if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
            return Err(Error::Spec {
                path: origin,
                msg: format!("name: `{name}` cannot be a folder name"),
            });
        }
        // At most grid::MAX_CELLS, checked when the grid was read.
        let n_cells = grid.n_cells();
        let mut cells = Vec::with_capacity(n_cells);
        for id in 0..n_cells {
            let point = grid.cell(id);
            let key = point.canonical_key();
            let mut t = table.clone();
            t.remove("grid");
            t.remove("zip");
            for (k, v) in &point.assignments {
                spec::set_dotted(&mut t, k, v.clone()).map_err(|e| spec_err(&origin, e))?;
            }
            let cell_origin = if key.is_empty() {
                origin.clone()
            } else {
                format!("{origin} (cell {key})")
            };
            let mut typed = spec::typed(&t, &cell_origin)?;
            typed.base_dir = base_dir.clone();
            let mut plan = CellPlan::new(&typed).map_err(|e| spec_err(&cell_origin, e))?;
            if let crate::plan::EnginePlan::Micro(mi) = &mut plan.engine {
                if let Some(cfg) = mi.self_consistent() {
                    // Seeded apart from the cell's trials.
                    let ck = format!("{key}#self_consistent");
                    // Without the wall-clock limit: the correction must not
                    // depend on the machine's speed.
                    let budget = crate::engine::Budget {
                        wall_s: None,
                        ..plan.budget
                    };
                    let report = mi.calibrate(cfg, plan.tau_end, budget, |k| {
                        crate::rng::trial_seed(seed, &ck, k)
                    });
                    plan.notes.push(report.note());
                }
                if mi.simulated().is_some() {
                    // Seeded apart from the cell's trials; no wall clock.
                    let ck = format!("{key}#simulated");
                    let analytic = mi.notes();
                    mi.calibrate_by_simulation(crate::rng::trial_seed(seed, &ck, 0))
                        .map_err(|e| spec_err(&cell_origin, e))?;
                    // The measured curve's notes replace the analytic one's.
                    plan.notes.retain(|n| !analytic.contains(n));
                    plan.notes.extend(mi.notes());
                }
            }
            let peer_trials = typed.micro.as_ref().and_then(|m| m.ssa_peer).unwrap_or(0);
            if peer_trials > 0 {
                let pt =
                    crate::plan::peer::peer_table(&t).map_err(|e| spec_err(&cell_origin, e))?;
                let mut ptyped = spec::typed(&pt, &cell_origin)?;
                ptyped.base_dir = typed.base_dir.clone();
                let mut pplan = CellPlan::new(&ptyped).map_err(|e| spec_err(&cell_origin, e))?;
                // As the calibration: no wall-clock limit.
                pplan.budget.wall_s = None;
                let ck = format!("{key}#ssa_peer");
                let peer = crate::plan::peer::Peer::run(&pplan, peer_trials, |r| {
                    crate::rng::trial_seed(seed, &ck, r)
                });
                plan.notes.push(format!(
                    "micro: pairwise SSA peer of {peer_trials} trials at the per-pair rates s |K| / N (summary: ssa_peer_*)"
                ));
                plan.peer = Some(peer);
            }
            if !request.timeseries {
                plan.skip_trajectory();
            }
            cells.push(Cell {
                id: id as u32,
                point,
                key,
                plan,
            });
        }
        // One set of counter columns: where some micro cell explores (has
        // dwell times), every micro cell reports `explored`
        // (`skipped_busy`).
        use crate::plan::EnginePlan;
        let any_micro = |f: fn(&crate::engine::micro::Micro) -> bool| {
            cells
                .iter()
                .any(|c| matches!(&c.plan.engine, EnginePlan::Micro(mi) if f(mi)))
        };
        let (explored, busy) = (
            any_micro(|mi| mi.reports_explored()),
            any_micro(|mi| mi.reports_busy()),
        );
        for c in &mut cells {
            if let EnginePlan::Micro(mi) = &mut c.plan.engine {
                if explored {
                    mi.report_explored();
                }
                if busy {
                    mi.report_busy();
                }
                c.plan.counters = mi.counter_columns();
            }
        }
        // One set of busy columns: where some cell has dwell times, every
        // cell records its busy robots (none without dwell).
        if cells.iter().any(|c| c.plan.records_busy) {
            for c in &mut cells {
                c.plan.records_busy = true;
            }
        }
        let first = &cells[0].plan;
        let task_model = first.model.is_some();
        let species = first.species.clone();
        for c in &cells {
            if c.plan.species != species
                || c.plan.model.is_some() != task_model
                || c.plan.t_grid != first.t_grid
                || c.plan.counters != first.counters
            {
                return Err(Error::Spec {
                    path: origin,
                    msg: format!(
                        "cell {}: every cell of a sweep must have the same tasks (or species) and output times",
                        c.key
                    ),
                });
            }
        }
        // Solved before any trial runs: the finished run adds the LNA's
        // columns to its summary.
        let lna = match base.lna {
            Some(true) => Some(
                cells
                    .iter()
                    .map(|c| {
                        crate::output::lna::cell_lna(c.id, &c.plan).map_err(|e| Error::Spec {
                            path: origin.clone(),
                            msg: format!("lna = true, cell {}: {e}", c.key),
                        })
                    })
                    .collect::<Result<Vec<_>>>()?,
            ),
            _ => None,
        };
        Ok(Sweep {
            spec_sha256: sha256_hex(request.spec_text.as_bytes()),
            request,
            spec: base,
            name,
            grid,
            cells,
            replicates,
            seed,
            task_model,
            species,
            lna,
            base_dir,
        })
    }

    /// The folder a relative `reference.path` of this sweep is read from,
    /// made absolute (against the working directory), for a run file that
    /// another process may resume or merge from elsewhere; `None` if the
    /// working directory cannot be read.
    pub fn spec_dir(&self) -> Option<std::path::PathBuf> {
        let dir = self.base_dir.as_deref().unwrap_or(std::path::Path::new(""));
        let dir = if dir.as_os_str().is_empty() {
            std::path::Path::new(".")
        } else {
            dir
        };
        std::path::absolute(dir).ok()
    }

    /// Total number of trials.
    pub fn n_trials(&self) -> u64 {
        self.cells.len() as u64 * self.replicates
    }

    /// Whether the trials record busy robots (some cell has dwell times,
    /// MODEL.md §14.1): the busy columns of the tables.
    pub fn records_busy(&self) -> bool {
        self.cells[0].plan.records_busy
    }

    /// Whether the sweep's trials write interactions.parquet: a micro
    /// sweep with a cell whose `[micro] interactions` is on.
    pub fn has_interactions(&self) -> bool {
        self.cells.iter().any(|c| match &c.plan.engine {
            crate::plan::EnginePlan::Micro(mi) => mi.observes(),
            _ => false,
        })
    }

    /// Engine name for tables.
    pub fn engine(&self) -> &'static str {
        self.spec.engine.as_str()
    }

    /// Whether the trials table has a `stop_detail` column: some cell
    /// controls with a formula law, whose failures can name the entry and
    /// the time.
    pub fn stop_details(&self) -> bool {
        self.cells.iter().any(|c| match &c.plan.engine {
            crate::plan::EnginePlan::Task(t) => t.control().is_some_and(|c| c.formula.is_some()),
            _ => false,
        })
    }

    /// Trials per part file (depends only on the sweep, never on threads).
    pub fn block_size(&self) -> u64 {
        if self.request.timeseries {
            let per_trial = (self.cells[0].plan.t_grid.len() * self.species.len()).max(1) as u64;
            (400_000 / per_trial).clamp(1, 4096)
        } else {
            4096
        }
    }

    /// A key that changes whenever the tables would: spec, overrides,
    /// replicates, seed, timeseries, block size, shard count and the build
    /// (its version, revision and sources).
    pub fn run_key(&self, shards: u64) -> String {
        let mut text = format!(
            "{}\u{1f}{}\u{1f}{}\u{1f}{}\u{1f}{}\u{1f}{}\u{1f}{}\u{1f}{}\u{1f}{}",
            self.request.spec_text,
            self.request.sets.join("\u{1e}"),
            self.replicates,
            self.seed,
            self.request.timeseries,
            self.block_size(),
            shards,
            env!("CARGO_PKG_VERSION"),
            env!("ENSEMBLE_GIT_REV"),
        );
        // The sources too: a binary rebuilt from edits not committed (or
        // outside a checkout) has the same revision.
        text.push('\u{1f}');
        text.push_str(env!("ENSEMBLE_SOURCE_HASH"));
        // A reference read from a file: its bytes are part of the run.
        for r in self.references() {
            text.push('\u{1f}');
            text.push_str(&r);
        }
        sha256_hex(text.as_bytes())
    }

    /// The distinct references given as data (table or expression) of the
    /// cells, as JSON objects, in cell order.
    pub fn references(&self) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        for c in &self.cells {
            if let Some(info) = &c.plan.reference_info {
                let j = serde_json::to_string(info).expect("plain fields");
                if !out.contains(&j) {
                    out.push(j);
                }
            }
        }
        out
    }

    /// Where this sweep's tables come from.
    pub fn provenance(&self) -> Provenance {
        Provenance {
            kind: provenance::Kind::Sweep,
            engine: self.engine().into(),
            specs: vec![provenance::SpecSource {
                origin: self.request.origin.clone(),
                text: self.request.spec_text.clone(),
                sha256: self.spec_sha256.clone(),
            }],
            sets: self.request.sets.clone(),
            seed: Some(self.seed),
            replicates: Some(self.replicates),
            axes: self.grid.axes.iter().map(|a| a.keys.clone()).collect(),
            references: self.references(),
        }
    }

    /// Key-value metadata for every final table ([`Provenance::table_meta`]).
    pub fn table_meta(&self) -> crate::output::TableMeta {
        self.provenance().table_meta()
    }
}

/// One finished trial.
#[derive(Debug, Clone)]
pub struct TrialRow {
    /// Cell.
    pub cell_id: u32,
    /// Replicate index.
    pub replicate: u32,
    /// The trial's seed.
    pub seed: u64,
    /// Engine outcome.
    pub outcome: Outcome,
    /// Tracking metrics (task models, finished trials).
    pub tracking: Option<Tracking>,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Recorded counts, `recorded * species` (with --timeseries).
    pub counts: Option<Vec<i64>>,
    /// Recorded busy robots per task, laid out like `counts` (with
    /// --timeseries, in sweeps with dwell times).
    pub busy: Option<Vec<i64>>,
    /// The busy fraction averaged over the recorded output times (sweeps
    /// with dwell times).
    pub busy_mean: Option<f64>,
    /// Realised rates per ordered task pair (micro trials; empty otherwise).
    pub interactions: Vec<crate::engine::micro::ChannelRates>,
}

/// Sums over trials of one cell's recorded counts, for the ensemble mean
/// (`rmse_of_mean`) with or without `--timeseries`. Integer sums, so that the
/// mean is the same whatever the order the trials are added in (threads,
/// shards, blocks). `sums[k * m + i]` sums task i at output time k over the
/// `n[k]` trials that recorded time k (a failed trial records a prefix).
#[derive(Debug, Clone)]
pub struct MeanPart {
    /// The cell's id.
    pub cell: u32,
    /// Tasks.
    pub m: usize,
    /// Summed counts, `sums[k * m + i]`.
    pub sums: Vec<i64>,
    /// Summed squared counts (saturating at `i64::MAX`).
    pub sq: Vec<i64>,
    /// Trials that recorded output time k.
    pub n: Vec<u64>,
    /// `2^b - 1` for the fewest bits b that hold the cell's fleet size: no
    /// count of its trials is larger.
    lim: u64,
    /// Trials this part can still add without any sum of squares reaching
    /// `i64::MAX` (each adds at most `lim^2` to each); 0 where `lim` does
    /// not fit 32 bits.
    room: u64,
}

impl MeanPart {
    /// An empty part of cell index `cell` of `sw`.
    pub fn new(sw: &Sweep, cell: usize) -> MeanPart {
        let plan = &sw.cells[cell].plan;
        let fleet = plan.n_total.max(0) as u64;
        MeanPart::empty(
            sw.cells[cell].id,
            sw.species.len(),
            plan.t_grid.len(),
            fleet,
        )
    }

    /// An empty part of cell `cell` with `m` tasks, `k1` output times and
    /// `fleet` robots.
    fn empty(cell: u32, m: usize, k1: usize, fleet: u64) -> MeanPart {
        let lim = fleet
            .checked_add(1)
            .and_then(u64::checked_next_power_of_two)
            .map_or(u64::MAX, |p| p - 1);
        let room = if lim <= u64::from(u32::MAX) {
            (i64::MAX as u64) / (lim * lim).max(1)
        } else {
            0
        };
        MeanPart {
            cell,
            m,
            sums: vec![0; k1 * m],
            sq: vec![0; k1 * m],
            n: vec![0; k1],
            lim,
            room,
        }
    }

    /// Add one trial's recorded rows. Task counts are at most the fleet size,
    /// far below what could overflow a block's sum.
    pub fn record(&mut self, rec: &Recorder) {
        let rows = rec.recorded();
        let counts = &rec.counts[..rows * self.m];
        let plain = self.plain(counts);
        self.add_trial(counts, rows, plain, true);
    }

    /// [`MeanPart::record`] and [`crate::metrics::score`] of one finished
    /// trial of `plan`, in one pass over its counts where the plain
    /// arithmetic holds (the same sums and tracking errors either way).
    pub fn record_scored(
        &mut self,
        plan: &CellPlan,
        outcome: &mut Outcome,
        rec: &Recorder,
    ) -> Option<Tracking> {
        let rows = rec.recorded();
        let counts = &rec.counts[..rows * self.m];
        let plain = self.plain(counts);
        if plain && rows == plan.t_grid.len() {
            let n = counts.len();
            let sums = Some((&mut self.sums[..n], &mut self.sq[..n]));
            if let Some(tr) = crate::metrics::score_summing(plan, outcome, rec, sums) {
                // The pass has added the counts.
                self.add_trial(counts, rows, true, false);
                return Some(tr);
            }
        }
        self.add_trial(counts, rows, plain, true);
        crate::metrics::score(plan, outcome, rec)
    }

    /// Count one trial that recorded `rows` rows of `counts`, adding them
    /// in plain arithmetic when `plain` ([`MeanPart::plain`]; unless `sum`
    /// is false: another pass added them), else saturating, from then on.
    fn add_trial(&mut self, counts: &[i64], rows: usize, plain: bool, sum: bool) {
        debug_assert!(plain || sum, "only the plain sums are added elsewhere");
        if plain {
            // While no sum of squares can reach i64::MAX and every count
            // is in [0, lim], plain arithmetic on 32-bit counts gives the
            // saturating sums' values exactly, several counts per
            // instruction.
            self.room -= 1;
            if sum {
                crate::metrics::add_plain(&mut self.sums, &mut self.sq, counts);
            }
        } else {
            self.room = 0;
            for ((s, q), &c) in self.sums.iter_mut().zip(self.sq.iter_mut()).zip(counts) {
                *s += c;
                *q = q.saturating_add(c.saturating_mul(c));
            }
        }
        for n in &mut self.n[..rows] {
            *n += 1;
        }
    }

    /// Whether one more trial's `counts` can be added in plain arithmetic:
    /// headroom is left and every count is in `[0, lim]` (their bits'
    /// union is, as lim is all ones).
    fn plain(&self, counts: &[i64]) -> bool {
        self.room > 0 && counts.iter().fold(0u64, |a, &c| a | c as u64) <= self.lim
    }

    /// Add another part of the same cell.
    pub fn add(&mut self, other: &MeanPart) {
        for (s, o) in self.sums.iter_mut().zip(&other.sums) {
            *s += o;
        }
        for (s, o) in self.sq.iter_mut().zip(&other.sq) {
            *s = s.saturating_add(*o);
        }
        for (n, o) in self.n.iter_mut().zip(&other.n) {
            *n += o;
        }
        // The merged sums' headroom is not tracked: later trials saturate.
        self.room = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::MeanPart;
    use crate::engine::Recorder;
    use std::sync::Arc;

    /// A recorder of two tasks on four output times holding `rows`.
    fn recorded(rows: &[[i64; 2]]) -> Recorder {
        let mut rec = Recorder::new(Arc::new(vec![0.0, 1.0, 2.0, 3.0]), 2);
        for (k, row) in rows.iter().enumerate() {
            rec.before_fixed(k as f64 + 0.5, row);
        }
        rec
    }

    /// The sums the saturating arithmetic gives, trial by trial.
    fn saturating(trials: &[Vec<[i64; 2]>]) -> (Vec<i64>, Vec<i64>) {
        let (mut s, mut q) = (vec![0i64; 8], vec![0i64; 8]);
        for t in trials {
            for (j, &c) in t.iter().flatten().enumerate() {
                s[j] += c;
                q[j] = q[j].saturating_add(c.saturating_mul(c));
            }
        }
        (s, q)
    }

    /// The plain-arithmetic path gives the saturating sums exactly, and
    /// hands over to them where a count is out of range or the headroom
    /// is spent (the squares then saturate as before).
    #[test]
    fn the_fast_sums_are_the_saturating_sums() {
        let mut trials: Vec<Vec<[i64; 2]>> = vec![
            vec![[0, 102], [51, 51], [102, 0], [3, 99]],
            vec![[7, 95], [8, 94]],
            vec![[127, 0], [0, 127], [1, 1], [2, 2]],
        ];
        let mut part = MeanPart::empty(0, 2, 4, 102);
        assert_eq!(part.lim, 127);
        for t in &trials {
            part.record(&recorded(t));
        }
        assert!(part.room > 0, "in range: the fast path throughout");
        let (s, q) = saturating(&trials);
        assert_eq!((&part.sums, &part.sq), (&s, &q));
        assert_eq!(part.n, vec![3, 3, 2, 2]);

        // Out of range (a count above lim, then a negative one, then one
        // whose square saturates): the saturating path, with the same sums.
        for t in [
            vec![[128, 0]],
            vec![[-1, 3]],
            vec![[1 << 40, 0], [5, 5]],
            vec![[4, 4]],
        ] {
            trials.push(t.clone());
            part.record(&recorded(&t));
        }
        assert_eq!(part.room, 0);
        let (s, q) = saturating(&trials);
        assert_eq!((&part.sums, &part.sq), (&s, &q));
        assert_eq!(part.sq[0], i64::MAX);

        // The headroom: a fleet of 2^31 robots leaves one trial of room.
        let mut big = MeanPart::empty(0, 2, 4, 1 << 31);
        assert_eq!(big.lim, (1 << 32) - 1);
        assert_eq!(big.room, 0, "(2^32 - 1)^2 passes i64::MAX");
        let mut mid = MeanPart::empty(0, 2, 4, (1 << 30) - 1);
        assert_eq!(mid.room, 8);
        let t = vec![[(1 << 30) - 1, 0]];
        for _ in 0..10 {
            mid.record(&recorded(&t));
            big.record(&recorded(&t));
        }
        let (s, q) = saturating(&vec![t; 10]);
        assert_eq!((&mid.sums, &mid.sq), (&s, &q));
        assert_eq!((&big.sums, &big.sq), (&s, &q));
        assert_eq!(mid.room, 0);
    }

    /// One pass for the sums and the tracking errors gives what the two
    /// passes give: a controlled and an open-loop cell, finished trials and
    /// one cut short by its event budget, counted into the same part.
    #[test]
    fn record_scored_is_record_and_score() {
        use super::{Request, Sweep};
        use crate::plan::{recorder, Scratch};
        use crate::rng::trial_rng;
        let spec = "name = \"t\"\nengine = \"ssa\"\nt_end = 20.0\ndt_out = 0.1\n\n[model]\npreset = \"example1\"\n\n[init]\ncounts = [2, 50, 50]\n\n[control]\ngains = { \"10\" = 0.03, \"12\" = 0.003, \"20\" = 0.0225, \"21\" = 0.006 }\ngain_units = \"per_pair\"\n";
        for sets in [vec![], vec!["control.enabled=false".to_string()]] {
            let sw = Sweep::resolve(Request {
                origin: "test".into(),
                spec_text: spec.into(),
                sets,
                replicates: Some(1),
                ..Default::default()
            })
            .expect("spec");
            let mut plan = sw.cells[0].plan.clone();
            let (mut one, mut two) = (MeanPart::new(&sw, 0), MeanPart::new(&sw, 0));
            let mut sc = Scratch::default();
            let mut scored = 0;
            for seed in 0..12 {
                // The last trials stop after 30 events: a prefix of the grid.
                plan.budget.max_events = if seed < 9 { u64::MAX } else { 30 };
                let o = plan.run(&mut trial_rng(seed), &mut sc);
                let rec = recorder(&sc);
                let (mut oa, mut ob) = (o.clone(), o);
                let a = one.record_scored(&plan, &mut oa, rec);
                two.record(rec);
                let b = crate::metrics::score(&plan, &mut ob, rec);
                assert_eq!(a, b, "seed {seed}");
                assert_eq!(oa, ob, "seed {seed}");
                scored += a.is_some() as u32;
            }
            assert_eq!(scored, 9, "the finished trials are scored");
            assert_eq!((&one.sums, &one.sq, &one.n), (&two.sums, &two.sq, &two.n));
            assert_eq!(one.room, two.room);
            assert!(one.n[0] == 12 && one.n[one.n.len() - 1] == 9);
        }
    }
}
