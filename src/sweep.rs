//! The resolved sweep: spec text -> overrides -> grid -> validated cells, and
//! the table schema of its trials. Everything here is a plain value; the
//! runner executes it and the output module writes it.

use crate::engine::{Outcome, StopReason};
use crate::error::{Error, Result};
use crate::metrics::Tracking;
use crate::output::enum_column;
use crate::output::provenance::{self, Provenance};
use crate::plan::CellPlan;
use crate::spec::grid::{canonical_value, CellPoint, Grid};
use crate::spec::{self, Spec};
use polars::prelude::*;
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
        let origin = request.origin.clone();
        let mut table = spec::parse_table(&request.spec_text, &origin)?;
        for s in &request.sets {
            let (k, v) = spec::parse_set(s).map_err(|e| spec_err(&origin, e))?;
            spec::set_dotted(&mut table, &k, v).map_err(|e| spec_err(&origin, e))?;
        }
        let base = spec::typed(&table, &origin)?;
        let grid = Grid::from_table(&table).map_err(|e| spec_err(&origin, e))?;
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
            let typed = spec::typed(&t, &cell_origin)?;
            let plan = CellPlan::new(&typed).map_err(|e| spec_err(&cell_origin, e))?;
            cells.push(Cell {
                id: id as u32,
                point,
                key,
                plan,
            });
        }
        let first = &cells[0].plan;
        let task_model = first.model.is_some();
        let species = first.species.clone();
        for c in &cells {
            if c.plan.species != species
                || c.plan.model.is_some() != task_model
                || c.plan.t_grid != first.t_grid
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
        })
    }

    /// Total number of trials.
    pub fn n_trials(&self) -> u64 {
        self.cells.len() as u64 * self.replicates
    }

    /// Engine name for tables.
    pub fn engine(&self) -> &'static str {
        self.spec.engine.as_str()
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
    /// replicates, seed, timeseries, block size, shard count and the build.
    pub fn run_key(&self, shards: u64) -> String {
        let text = format!(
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
        sha256_hex(text.as_bytes())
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
        }
    }

    /// Key-value metadata for every final table ([`Provenance::table_meta`]).
    pub fn table_meta(&self) -> crate::output::TableMeta {
        self.provenance().table_meta()
    }

    /// The axis columns for a list of cell ids.
    pub fn axis_columns(&self, cell_ids: &[u32]) -> Result<Vec<Column>> {
        let mut cols = Vec::new();
        for axis in &self.grid.axes {
            for (q, key) in axis.keys.iter().enumerate() {
                let vals: Vec<&toml::Value> = axis.values.iter().map(|v| &v[q]).collect();
                let value_of = |cell: u32| -> &toml::Value {
                    let point = &self.cells[cell as usize].point;
                    // Assignments are in axis order; find by key.
                    &point
                        .assignments
                        .iter()
                        .find(|(k, _)| k == key)
                        .expect("every cell assigns every axis key")
                        .1
                };
                let name: PlSmallStr = key.as_str().into();
                let col = if vals.iter().all(|v| v.is_integer()) {
                    Column::new(
                        name,
                        cell_ids
                            .iter()
                            .map(|&c| value_of(c).as_integer().unwrap_or_default())
                            .collect::<Vec<i64>>(),
                    )
                } else if vals.iter().all(|v| v.is_integer() || v.is_float()) {
                    Column::new(
                        name,
                        cell_ids
                            .iter()
                            .map(|&c| match value_of(c) {
                                toml::Value::Integer(i) => *i as f64,
                                toml::Value::Float(f) => *f,
                                _ => f64::NAN,
                            })
                            .collect::<Vec<f64>>(),
                    )
                } else if vals.iter().all(|v| v.is_bool()) {
                    Column::new(
                        name,
                        cell_ids
                            .iter()
                            .map(|&c| value_of(c).as_bool().unwrap_or_default())
                            .collect::<Vec<bool>>(),
                    )
                } else if vals.iter().all(|v| v.is_str()) {
                    let mut cats: Vec<&str> = Vec::new();
                    for v in &vals {
                        let s = v.as_str().unwrap_or_default();
                        if !cats.contains(&s) {
                            cats.push(s);
                        }
                    }
                    enum_column(
                        key,
                        cell_ids
                            .iter()
                            .map(|&c| value_of(c).as_str().unwrap_or_default())
                            .collect(),
                        &cats,
                    )?
                } else {
                    Column::new(
                        name,
                        cell_ids
                            .iter()
                            .map(|&c| canonical_value(value_of(c)))
                            .collect::<Vec<String>>(),
                    )
                };
                cols.push(col);
            }
        }
        Ok(cols)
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
}

/// The categories of the `stop_reason` column, in [`StopReason::ALL`] order.
const STOP_NAMES: [&str; StopReason::ALL.len()] = {
    let mut names = [""; StopReason::ALL.len()];
    let mut q = 0;
    while q < names.len() {
        names[q] = StopReason::ALL[q].as_str();
        q += 1;
    }
    names
};

/// Engine names for the `engine` column.
pub const ENGINE_NAMES: [&str; 3] = ["ssa", "micro", "tank"];

/// The trials table of some rows (its schema is fixed by the sweep).
///
/// # Errors
/// Polars failures.
pub fn trials_frame(sw: &Sweep, rows: &[TrialRow]) -> Result<DataFrame> {
    let ids: Vec<u32> = rows.iter().map(|r| r.cell_id).collect();
    let mut cols: Vec<Column> = vec![
        Column::new("cell_id".into(), ids.clone()),
        Column::new(
            "replicate".into(),
            rows.iter().map(|r| r.replicate).collect::<Vec<u32>>(),
        ),
        Column::new(
            "seed".into(),
            rows.iter().map(|r| r.seed).collect::<Vec<u64>>(),
        ),
        enum_column(
            "engine",
            rows.iter().map(|_| sw.engine()).collect(),
            &ENGINE_NAMES,
        )?,
    ];
    cols.extend(sw.axis_columns(&ids)?);
    let m = sw.species.len();
    if sw.task_model {
        let tr = |f: &dyn Fn(&Tracking) -> f64| -> Vec<Option<f64>> {
            rows.iter().map(|r| r.tracking.as_ref().map(f)).collect()
        };
        cols.push(Column::new("rmse".into(), tr(&|t| t.rmse)));
        cols.push(Column::new("rmse_late".into(), tr(&|t| t.rmse_late)));
        cols.push(Column::new("mae".into(), tr(&|t| t.mae)));
        cols.push(Column::new("max_abs_err".into(), tr(&|t| t.max_abs_err)));
        for i in 0..m {
            cols.push(Column::new(
                format!("rmse_task_{i}").into(),
                tr(&|t| t.rmse_task[i]),
            ));
        }
    }
    cols.push(Column::new(
        "blocked_events".into(),
        rows.iter()
            .map(|r| r.outcome.blocked_events)
            .collect::<Vec<u64>>(),
    ));
    if sw.task_model {
        cols.push(Column::new(
            "extinct".into(),
            rows.iter()
                .map(|r| r.outcome.t_extinct.is_some())
                .collect::<Vec<bool>>(),
        ));
        cols.push(Column::new(
            "t_extinct".into(),
            rows.iter()
                .map(|r| r.outcome.t_extinct)
                .collect::<Vec<Option<f64>>>(),
        ));
        cols.push(Column::new(
            "extinct_task".into(),
            rows.iter()
                .map(|r| r.outcome.extinct_task.map(|t| t as u32))
                .collect::<Vec<Option<u32>>>(),
        ));
    }
    cols.push(Column::new(
        "events".into(),
        rows.iter().map(|r| r.outcome.events).collect::<Vec<u64>>(),
    ));
    cols.push(Column::new(
        "thinned_events".into(),
        rows.iter().map(|r| r.outcome.thinned).collect::<Vec<u64>>(),
    ));
    for (q, name) in sw.cells[0].plan.counters.iter().enumerate() {
        cols.push(Column::new(
            format!("{}_{name}", sw.engine()).into(),
            rows.iter()
                .map(|r| r.outcome.counters.get(q).copied().unwrap_or(0))
                .collect::<Vec<u64>>(),
        ));
    }
    cols.push(enum_column(
        "stop_reason",
        rows.iter().map(|r| r.outcome.stop.as_str()).collect(),
        &STOP_NAMES,
    )?);
    cols.push(Column::new(
        "wall_s".into(),
        rows.iter().map(|r| r.wall_s).collect::<Vec<f64>>(),
    ));
    if sw.task_model {
        for i in 0..m {
            cols.push(Column::new(
                format!("frac_time_at_one_task_{i}").into(),
                rows.iter()
                    .map(|r| r.outcome.time_at_one.get(i).copied())
                    .collect::<Vec<Option<f64>>>(),
            ));
        }
    }
    for (q, name) in sw.species.iter().enumerate() {
        cols.push(Column::new(
            format!("final_{name}").into(),
            rows.iter()
                .map(|r| r.outcome.final_state[q])
                .collect::<Vec<i64>>(),
        ));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("trials", e))
}

/// The long timeseries table of some rows.
///
/// # Errors
/// Polars failures.
pub fn timeseries_frame(sw: &Sweep, rows: &[TrialRow]) -> Result<DataFrame> {
    let m = sw.species.len();
    let (mut cell, mut rep, mut t, mut task, mut count, mut frac, mut ystar) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    for r in rows {
        let Some(c) = &r.counts else { continue };
        let plan = &sw.cells[r.cell_id as usize].plan;
        let recorded = c.len() / m.max(1);
        for k in 0..recorded {
            for i in 0..m {
                cell.push(r.cell_id);
                rep.push(r.replicate);
                t.push(plan.t_grid[k]);
                task.push(i as u32);
                let n = c[k * m + i];
                count.push(n);
                if let Some(rf) = &plan.reference {
                    frac.push(Some(n as f64 / plan.n_total as f64));
                    ystar.push(Some(rf[k * m + i]));
                } else {
                    frac.push(None);
                    ystar.push(None);
                }
            }
        }
    }
    let mut cols = vec![
        Column::new("cell_id".into(), cell),
        Column::new("replicate".into(), rep),
        Column::new("t".into(), t),
    ];
    if sw.task_model {
        cols.push(Column::new("task".into(), task));
    } else {
        let names: Vec<&str> = sw.species.iter().map(|s| s.as_str()).collect();
        cols.push(enum_column(
            "species",
            task.iter().map(|&i| names[i as usize]).collect(),
            &names,
        )?);
    }
    cols.push(Column::new("count".into(), count));
    cols.push(Column::new("fraction".into(), frac));
    cols.push(Column::new("ystar".into(), ystar));
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("timeseries", e))
}
