//! Recording simulated micro-engine trials as tank logs (tank log format v1,
//! `tests/data/tank/README.md`): MCAP files, profile `ros2`, zstd
//! chunks and a full summary, that the tank readers replay and Foxglove opens.
//!
//! A recording re-runs one trial of a cell with its seed (the sweep's trial:
//! same engine, same seed, same random numbers, same [`Outcome`]) and writes,
//! while it runs:
//!
//! * `/tank/experiment` (`std_msgs/msg/String`): one JSON object at t0 with
//!   the tank keys (`format`, `model`, `reference`, `alpha`, `controller`,
//!   `sensing_radius`, `area`, `agents`, `initial_counts`) and an `ensemble`
//!   object naming the sweep trial (spec text, `--set` overrides, cell key,
//!   seeds, replicate, time scale, output grid);
//! * `/tank/<id>/pose` (`geometry_msgs/msg/PoseStamped`, frame `tank`) for
//!   every robot, ids `sim00`, `sim01`, ... (all `"simulated"`), at about
//!   [`RecordOptions::pose_hz`] on the reference clock;
//! * `/tank/<id>/task` (`std_msgs/msg/Int32`): a first message per robot just
//!   after t0, one per task switch, and 1 Hz repeats on a per-robot phase;
//! * `/viz/scene` (`foxglove.SceneUpdate`, JSON encoding, ignored by tank
//!   readers): the arena and one sphere per robot, coloured by task.
//!
//! # Clocks
//! The engine steps on the simulation clock `tau` (step `j` ends at
//! `tau_j = j dt`); the log is on the reference clock `t = s tau` of the
//! tank reference `Y*(t)`: a time t is logged as
//! `T(t) = t0 + round(t 1e9)` nanoseconds, so that the step j ends at
//! `T_j = T(s tau_j)`.
//!
//! # The replay contract
//! Replaying the task messages (every message with `log_time <= G`, in
//! log-time order) at `G = t0 + round(g 1e9)` gives exactly the counts the
//! engine records at an output time (the state after the step that ends
//! there, MODEL.md §7.5), where `g = s tau_k` is the output time on the
//! reference clock (`g = t_k`, the sweep's `t` column, under the default
//! `compare_clock = "reference"`). The log times that make this hold:
//!
//! * first messages: robot a at `t0 + 1 + a` ns (before any switch);
//! * the n switches of step j, in the order the engine applied them, at
//!   `T_j - 1 - n, ..., T_j - 2`: after every output time of earlier steps
//!   and at or before the output time of step j, with a margin of one
//!   nanosecond for the rounding of `g` on either side;
//! * repeats: robot a at `t0 + phase_a + k 1e9` (k = 0, 1, ...), phase
//!   `(a + 1/2) 1e9 / N` ns, carrying the state at that time; one that would
//!   fall among a step's switches moves to just after `T_j` (by `n + 2` ns),
//!   so no two task messages share a log time.
//!
//! This needs the reference-clock step `s dt` to be at least `2 N + 16` ns
//! and `N <= 10,000`; other cells are refused with an error.
//! After an absorbing stop the repeats go on to the end time; a log that
//! ends at t_end has a task message there (robot 0's state, unless a repeat
//! falls there), so a replay reaches t_end after an absorbing stop and with
//! a pose period that does not divide t_end; after a failed trial (budget,
//! non-finite) the log ends at the last step.
//!
//! The wall-clock budget is the one input of a trial that is not a function
//! of its seed; a recording runs without it (a trial the sweep stopped on the
//! wall clock is recorded to its end).

use crate::engine::micro::{Estimation, Micro};
use crate::engine::{Budget, Outcome, StopReason};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::plan::{recorder, CellPlan, EnginePlan, Scratch};
use crate::rng::{trial_rng, trial_seed};
use crate::sweep::Sweep;
use mcap::{Compression, McapError, WriteOptions, Writer};
use serde_json::{json, Map, Value};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

mod schemas;
mod writer;

/// The tank log format written (the reader's).
pub use super::log::FORMAT;
use writer::TankWriter;
/// The topic of the Foxglove scene.
pub const SCENE_TOPIC: &str = "/viz/scene";
/// Largest fleet a recording supports.
pub const MAX_AGENTS: usize = 10_000;
/// Default t0: 2023-11-14T22:13:20Z, a fixed origin so that recordings are
/// reproducible byte for byte.
pub const DEFAULT_T0_NS: u64 = 1_700_000_000_000_000_000;

const NS: f64 = 1e9;
const SECOND_NS: u64 = 1_000_000_000;

/// How to record a trial.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// t0, nanoseconds since the Unix epoch.
    pub t0_ns: u64,
    /// Pose rate on the reference clock (at most one per engine step).
    pub pose_hz: f64,
    /// Scene rate on the reference clock; 0 leaves out the scene topic.
    pub scene_hz: f64,
    /// Target uncompressed chunk size (bytes).
    pub chunk_size: u64,
    /// The spec text of the sweep (provenance, written to `ensemble.spec`).
    pub spec: Option<String>,
    /// `--set` overrides of the sweep.
    pub sets: Vec<String>,
    /// The cell's canonical key (the seed input).
    pub cell_key: Option<String>,
    /// The cell's id.
    pub cell_id: Option<u32>,
    /// The replicate.
    pub replicate: Option<u64>,
    /// The sweep's master seed.
    pub master_seed: Option<u64>,
}

impl Default for RecordOptions {
    fn default() -> Self {
        RecordOptions {
            t0_ns: DEFAULT_T0_NS,
            pose_hz: 20.0,
            scene_hz: 10.0,
            chunk_size: 1 << 20,
            spec: None,
            sets: Vec::new(),
            cell_key: None,
            cell_id: None,
            replicate: None,
            master_seed: None,
        }
    }
}

/// The name of a recording of replicate `replicate` of cell `cell_id`.
pub fn file_name(cell_id: u32, replicate: u64) -> String {
    format!("cell{cell_id}_rep{replicate}.mcap")
}

/// Parse a replicate list for `--record-replicates`: comma-separated
/// replicates or inclusive ranges, `0,1` or `0-4,9`; duplicates removed,
/// ascending.
///
/// # Errors
/// An empty list, a malformed entry or a reversed range
/// (`--record-replicates`).
pub fn parse_replicates(text: &str) -> Result<Vec<u64>> {
    let bad = |part: &str| {
        Error::invalid(
            "--record-replicates",
            format!("`{part}` is not a replicate or a range a-b (for example 0,1 or 0-4)"),
        )
    };
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim) {
        let (lo, hi) = match part.split_once('-') {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (part, part),
        };
        let lo: u64 = lo.parse().map_err(|_| bad(part))?;
        let hi: u64 = hi.parse().map_err(|_| bad(part))?;
        if hi < lo || hi - lo > 1_000_000 {
            return Err(bad(part));
        }
        out.extend(lo..=hi);
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// Record replicates `replicates` of every cell of a sweep into `dir`
/// (created if missing) as `cell<id>_rep<r>.mcap`, with the seeds the runner
/// gives those trials. Returns the paths written, cell by cell.
///
/// # Errors
/// A replicate outside the sweep, a cell the tank format cannot express (not
/// the micro engine, not a preset model), I/O errors.
pub fn record_sweep(sw: &Sweep, dir: &Path, replicates: &[u64]) -> Result<Vec<PathBuf>> {
    if let Some(&r) = replicates.iter().find(|&&r| r >= sw.replicates) {
        return Err(Error::invalid(
            "--record-replicates",
            format!(
                "replicate {r} is not in the sweep (replicates 0..{})",
                sw.replicates - 1
            ),
        ));
    }
    let existed = dir.exists();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let recorded = record_cells(sw, dir, replicates);
    if recorded.is_err() && !existed {
        // A refused cell (an SSA cell, say) leaves no empty folder behind.
        let _ = std::fs::remove_dir(dir);
    }
    recorded
}

/// [`record_sweep`]'s logs, into the folder `dir` that exists.
fn record_cells(sw: &Sweep, dir: &Path, replicates: &[u64]) -> Result<Vec<PathBuf>> {
    let mut paths = Vec::new();
    for cell in &sw.cells {
        for &r in replicates {
            let seed = trial_seed(sw.seed, &cell.key, r);
            let path = dir.join(file_name(cell.id, r));
            let opts = RecordOptions {
                spec: Some(sw.request.spec_text.clone()),
                sets: sw.request.sets.clone(),
                cell_key: Some(cell.key.clone()),
                cell_id: Some(cell.id),
                replicate: Some(r),
                master_seed: Some(sw.seed),
                ..RecordOptions::default()
            };
            record_trial(&cell.plan, seed, &path, &opts).map_err(|e| match e {
                Error::Invalid { topic, msg } if cell.key.is_empty() => {
                    Error::invalid(topic, format!("cell {}: {msg}", cell.id))
                }
                Error::Invalid { topic, msg } => {
                    Error::invalid(topic, format!("cell {} ({}): {msg}", cell.id, cell.key))
                }
                other => other,
            })?;
            paths.push(path);
        }
    }
    Ok(paths)
}

/// Run the trial of `plan` with `seed` (as the runner does) and record it as
/// a tank log at `path` (written to a temporary file, then renamed). Returns
/// the trial's outcome, which equals the sweep's.
///
/// # Errors
/// A cell that is not a micro cell of a preset model (`engine`, `model`), a
/// cell whose clock or fleet does not fit the log (`micro.dt`, `init`), I/O.
pub fn record_trial(
    plan: &CellPlan,
    seed: u64,
    path: &Path,
    opts: &RecordOptions,
) -> Result<Outcome> {
    let EnginePlan::Micro(mi) = &plan.engine else {
        return Err(Error::invalid(
            "engine",
            "only micro-engine trials can be recorded as tank logs (engine = \"micro\")",
        ));
    };
    let model = plan
        .model
        .as_ref()
        .ok_or_else(|| Error::invalid("model", "a tank log needs a task model"))?;
    let (model_name, reference) = tank_model(model)?;
    check_replicator_reference(plan, model)?;
    let n = mi.n_total();
    if n > MAX_AGENTS {
        return Err(Error::invalid(
            "init",
            format!("a tank log records at most {MAX_AGENTS} robots, this cell has N = {n}"),
        ));
    }
    let step_ns = mi.time_scale() * mi.dt() * NS;
    if !(step_ns >= (2 * n + 16) as f64) {
        return Err(Error::invalid(
            "micro.dt",
            format!(
                "the reference-clock step s dt = {step_ns} ns is too short to give each of N = {n} robots' switches its own log time (at least {} ns)",
                2 * n + 16
            ),
        ));
    }
    // The replay contract puts step j's switches just before T(s j dt): the
    // step ending at an output time must end there to the nanosecond (the
    // engine accepts output times within 1e-6 of a step; a dt of 0.01666667
    // with dt_out = 0.1 ends 20 k ns after t_k, and its switches were read
    // one output late).
    let (s, dt) = (mi.time_scale(), mi.dt());
    let ns = |t: f64| (t * NS).round();
    // The replay reads output time k at s t_k under the simulation clock
    // (where tau_k = t_k), else at t_k.
    let simulation_clock = plan.tau_grid[..] == plan.t_grid[..];
    for (&tau, &t) in plan.tau_grid.iter().zip(&plan.t_grid) {
        let j = (tau / dt).round();
        let step = ns(s * (j * dt));
        let g = if simulation_clock { s * t } else { t };
        let off = (step - ns(s * tau)).abs().max((step - ns(g)).abs());
        if !(off <= 1.0) {
            return Err(Error::invalid(
                "micro.dt",
                format!(
                    "the step that ends at output time {g} ends {off} ns from it on the log's clock (dt = {dt}): a tank log needs output times that are whole steps to the nanosecond; choose a dt that divides dt_out exactly in decimal (0.01, 0.02, 0.025, ...)"
                ),
            ));
        }
    }
    if !(opts.pose_hz > 0.0 && opts.pose_hz.is_finite()) {
        return Err(Error::invalid("pose_hz", "must be positive"));
    }
    if !(opts.scene_hz >= 0.0 && opts.scene_hz.is_finite()) {
        return Err(Error::invalid("scene_hz", "must be non-negative"));
    }
    let t_end_ref = mi.time_scale() * plan.tau_end;
    if !(opts.t0_ns as f64 + t_end_ref * NS + 1e9 < u64::MAX as f64 / 2.0) {
        return Err(Error::invalid(
            "t0",
            "t0 + t_end does not fit the log's clock",
        ));
    }
    let experiment = experiment_json(plan, mi, model, model_name, reference, seed, opts);

    let tmp = crate::output::tmp_path(path);
    let file = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let result = write_log(plan, mi, seed, BufWriter::new(file), &experiment, opts);
    let outcome = match result {
        Ok((outcome, buf)) => {
            let file = buf.into_inner().map_err(|e| e.into_error());
            let synced = file.and_then(|f| f.sync_all());
            if let Err(e) = synced {
                let _ = std::fs::remove_file(&tmp);
                return Err(Error::io(&tmp, e));
            }
            outcome
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(match e {
                WriteError::Mcap(e) => Error::log(path, format!("writing the MCAP file: {e}")),
                WriteError::Other(e) => e,
            });
        }
    };
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    Ok(outcome)
}

enum WriteError {
    Mcap(McapError),
    Other(Error),
}

impl From<McapError> for WriteError {
    fn from(e: McapError) -> Self {
        WriteError::Mcap(e)
    }
}

fn write_log<W: Write + Seek>(
    plan: &CellPlan,
    mi: &Micro,
    seed: u64,
    out: W,
    experiment: &Value,
    opts: &RecordOptions,
) -> std::result::Result<(Outcome, W), WriteError> {
    let wopts = WriteOptions::new()
        .profile("ros2")
        .library(format!("ensemble {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(Compression::Zstd))
        .chunk_size(Some(opts.chunk_size.max(4096)))
        .compression_threads(0);
    let mut w = Writer::with_options(out, wopts)?;
    let mut tw = TankWriter::new(&mut w, mi, opts)?;
    tw.write_experiment(experiment)?;
    let budget = Budget {
        wall_s: None,
        ..plan.budget
    };
    let mut sc = Scratch::default();
    let mut rng = trial_rng(seed);
    let mut outcome = plan
        .run_observed(budget, &mut rng, &mut sc, &mut tw)
        .expect("a micro cell (checked by record_trial)");
    // Scored as the runner scores it (a non-finite tracking error fails it).
    crate::metrics::score(plan, &mut outcome, recorder(&sc));
    let end_ns = match outcome.stop {
        StopReason::TEnd | StopReason::Absorbing => Some(tw.ns(mi.time_scale() * plan.tau_end)),
        _ => None,
    };
    tw.finish(end_ns)?;
    drop(tw);
    w.finish()?;
    Ok((outcome, w.into_inner()))
}

/// The tank model name and `reference` object of a preset model.
fn tank_model(model: &Model) -> Result<(&'static str, Value)> {
    if model.exploration.is_some() {
        // A log that said "example1" would hide the spontaneous switches from
        // every replay's reader.
        return Err(Error::invalid(
            "model.exploration",
            "tank log format v1 has no field for exploration (spontaneous switching): a log of this cell would describe a team without it; record a cell without [model.exploration]",
        ));
    }
    let k = &model.k;
    let y0 = json!(model.y0);
    if model.m == 3 && *k == crate::model::example1_k(k[3], -k[5], -k[6], k[7]) {
        let reference = json!({
            "k": {"10": k[3], "12": -k[5], "20": -k[6], "21": k[7]},
            "y0": y0,
        });
        return Ok(("example1", reference));
    }
    if model.m == 4 {
        let mu = -k[2];
        if *k == crate::model::example2_k(mu) {
            return Ok(("example2", json!({"mu": mu, "y0": y0})));
        }
    }
    Err(Error::invalid(
        "model",
        format!(
            "tank log format v1 expresses only the presets example1 (K = [[0,0,0],[k10,0,-k12],[-k20,k21,0]]) and example2 (Schuster, mu); this cell's model is {} with M = {}",
            model.origin, model.m
        ),
    ))
}

/// The log's document defines Y* as the replicator of its `k` and `y0`
/// (format v1): a cell that tracks or scores another reference (a table, an
/// expression, the pairwise mean field) would be misdescribed to every
/// reader but this one's replay, which reads the spec.
fn check_replicator_reference(plan: &CellPlan, model: &Model) -> Result<()> {
    let Some(ys) = &plan.reference else {
        return Ok(());
    };
    let t_end = plan.t_grid.last().copied().unwrap_or(0.0);
    let rep =
        crate::plan::model_reference(model, crate::spec::ReferenceKind::Replicator, None, t_end)?;
    let m = model.m;
    let mut y = vec![0.0; m];
    for (k, &t) in plan.t_grid.iter().enumerate() {
        rep.eval(t, &mut y);
        let row = &ys[k * m..(k + 1) * m];
        if row.iter().zip(&y).any(|(a, b)| (a - b).abs() > 1e-9) {
            return Err(Error::invalid(
                "reference",
                format!(
                    "tank log format v1 defines Y* as the replicator of the model's k and y0, and this cell's reference differs from it (at t = {t}: {row:?} against {y:?}); record a cell with reference = \"replicator\""
                ),
            ));
        }
    }
    Ok(())
}

/// Agent ids `sim00`, `sim01`, ... (at least two digits).
pub fn agent_ids(n: usize) -> Vec<String> {
    let width = n.saturating_sub(1).to_string().len().max(2);
    (0..n).map(|a| format!("sim{a:0width$}")).collect()
}

fn experiment_json(
    plan: &CellPlan,
    mi: &Micro,
    model: &Model,
    model_name: &str,
    reference: Value,
    seed: u64,
    opts: &RecordOptions,
) -> Value {
    let mut alpha = Map::new();
    for ((i, j), g) in mi.gains() {
        // Tank models have 3 or 4 tasks (`tank_model`): "ij" keys.
        alpha.insert(format!("{i}{j}"), json!(g));
    }
    let agents: Map<String, Value> = agent_ids(mi.n_total())
        .into_iter()
        .map(|id| (id, json!("simulated")))
        .collect();
    let initial = mi.initial_counts();
    let s = mi.time_scale();
    let t_end = plan.t_grid.last().copied().unwrap_or(0.0);
    let dt_out = if plan.t_grid.len() > 1 {
        plan.t_grid[1] - plan.t_grid[0]
    } else {
        t_end
    };
    let reference_clock = plan
        .tau_grid
        .iter()
        .zip(&plan.t_grid)
        .all(|(&tau, &t)| (tau * s - t).abs() <= 1e-9 * t.abs().max(1.0));
    json!({
        "format": FORMAT,
        "model": model_name,
        "reference": reference,
        "alpha": alpha,
        "controller": match mi.estimation() {
            Estimation::Global => "centralized",
            Estimation::Local => "distributed",
        },
        "sensing_radius": mi.sensing_radius(),
        "area": mi.arena(),
        "agents": agents,
        "initial_counts": initial,
        "ensemble": {
            "version": env!("CARGO_PKG_VERSION"),
            "spec": opts.spec,
            "sets": opts.sets,
            "cell_key": opts.cell_key,
            "cell_id": opts.cell_id,
            "master_seed": opts.master_seed,
            "seed": seed,
            "replicate": opts.replicate,
            "engine": "micro",
            "time_scale": s,
            "t_end": t_end,
            "dt_out": dt_out,
            "dt": mi.dt(),
            "compare_clock": if reference_clock { "reference" } else { "simulation" },
            "tasks": model.tasks,
        },
    })
}
