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
//! After an absorbing stop the repeats go on to the end time; after a failed
//! trial (budget, non-finite) the log ends at the last step.
//!
//! The wall-clock budget is the one input of a trial that is not a function
//! of its seed; a recording runs without it (a trial the sweep stopped on the
//! wall clock is recorded to its end).

use crate::engine::micro::{Estimation, Micro, MicroFrame, MicroObserver};
use crate::engine::{Budget, Outcome, StopReason};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::plan::{recorder, CellPlan, EnginePlan, Scratch};
use crate::rng::{trial_rng, trial_seed};
use crate::sweep::Sweep;
use mcap::records::MessageHeader;
use mcap::{Compression, McapError, WriteOptions, Writer};
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use super::cdr;
/// The tank log format written (the reader's).
pub use super::log::FORMAT;
use super::log::{EXPERIMENT_TOPIC, INT32_SCHEMA, POSE_SCHEMA, STRING_SCHEMA};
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
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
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

// ---------------------------------------------------------------------------
// Schemas and CDR payloads.

const STRING_MSG: &str = "string data\n";
const INT32_MSG: &str = "int32 data\n";
const SEP: &str =
    "================================================================================\n";

fn pose_stamped_msg() -> String {
    let mut s = String::from("std_msgs/Header header\ngeometry_msgs/Pose pose\n");
    for (name, body) in [
        (
            "std_msgs/Header",
            "builtin_interfaces/Time stamp\nstring frame_id\n",
        ),
        ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
        (
            "geometry_msgs/Pose",
            "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
        ),
        ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
        (
            "geometry_msgs/Quaternion",
            "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
        ),
    ] {
        s.push_str(SEP);
        s.push_str("MSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(body);
    }
    s
}

/// A JSON schema for the subset of `foxglove.SceneUpdate` written here.
fn scene_schema() -> String {
    let vec3 = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let quat = json!({"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"},
        "z": {"type": "number"}, "w": {"type": "number"}}});
    let color = json!({"type": "object", "properties": {
        "r": {"type": "number"}, "g": {"type": "number"},
        "b": {"type": "number"}, "a": {"type": "number"}}});
    let time = json!({"type": "object", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}});
    let pose = json!({"type": "object", "properties": {"position": vec3, "orientation": quat}});
    let sphere = json!({"type": "object", "properties": {
        "pose": pose, "size": vec3, "color": color}});
    let line = json!({"type": "object", "properties": {
        "type": {"type": "integer"}, "pose": pose, "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": vec3}, "color": color,
        "colors": {"type": "array", "items": color},
        "indices": {"type": "array", "items": {"type": "integer"}}}});
    let any = json!({"type": "array", "items": {"type": "object"}});
    let kv = json!({"type": "array", "items": {"type": "object", "properties": {
        "key": {"type": "string"}, "value": {"type": "string"}}}});
    let entity = json!({"type": "object", "properties": {
        "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": time, "frame_locked": {"type": "boolean"}, "metadata": kv,
        "arrows": any, "cubes": any,
        "spheres": {"type": "array", "items": sphere},
        "cylinders": any,
        "lines": {"type": "array", "items": line},
        "triangles": any, "texts": any, "models": any}});
    json!({
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {
            "deletions": any,
            "entities": {"type": "array", "items": entity},
        },
    })
    .to_string()
}

/// Colours of tasks 0, 1, 2, ... in the scene.
const PALETTE: [[f32; 3]; 8] = [
    [0.12, 0.47, 0.71],
    [1.00, 0.50, 0.05],
    [0.17, 0.63, 0.17],
    [0.84, 0.15, 0.16],
    [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29],
    [0.89, 0.47, 0.76],
    [0.50, 0.50, 0.50],
];

// ---------------------------------------------------------------------------
// The observer that writes the log.

struct TankWriter<'w, W: Write + Seek> {
    w: &'w mut Writer<W>,
    err: Option<McapError>,
    t0: u64,
    s: f64,
    n: usize,
    lx: f64,
    ly: f64,
    ids: Vec<String>,
    ch_experiment: u16,
    ch_pose: Vec<u16>,
    ch_task: Vec<u16>,
    ch_scene: Option<u16>,
    /// Next sequence number per channel id.
    seq: Vec<u32>,
    /// Current task per robot.
    cur: Vec<u8>,
    /// Repeat phase per robot (ns after t0, increasing in the robot).
    phase: Vec<u64>,
    /// Next repeat: second `rep_k`, robot `rep_a`.
    rep_k: u64,
    rep_a: usize,
    pose_period: u64,
    next_pose: u64,
    scene_period: u64,
    next_scene: u64,
    last_ns: u64,
    /// Log times of the task messages, to check that they are distinct.
    task_times: Vec<u64>,
    pose_buf: Vec<u8>,
    scene_buf: String,
    post: Vec<(u64, usize)>,
}

impl<'w, W: Write + Seek> TankWriter<'w, W> {
    fn new(
        w: &'w mut Writer<W>,
        mi: &Micro,
        opts: &RecordOptions,
    ) -> std::result::Result<Self, McapError> {
        let n = mi.n_total();
        let ids = agent_ids(n);
        let none = BTreeMap::new();
        let s_string = w.add_schema(STRING_SCHEMA, "ros2msg", STRING_MSG.as_bytes())?;
        let s_pose = w.add_schema(POSE_SCHEMA, "ros2msg", pose_stamped_msg().as_bytes())?;
        let s_int = w.add_schema(INT32_SCHEMA, "ros2msg", INT32_MSG.as_bytes())?;
        let ch_experiment = w.add_channel(s_string, EXPERIMENT_TOPIC, "cdr", &none)?;
        let mut ch_pose = Vec::with_capacity(n);
        let mut ch_task = Vec::with_capacity(n);
        for id in &ids {
            ch_pose.push(w.add_channel(s_pose, &format!("/tank/{id}/pose"), "cdr", &none)?);
            ch_task.push(w.add_channel(s_int, &format!("/tank/{id}/task"), "cdr", &none)?);
        }
        let ch_scene = if opts.scene_hz > 0.0 {
            let s_scene = w.add_schema(
                "foxglove.SceneUpdate",
                "jsonschema",
                scene_schema().as_bytes(),
            )?;
            Some(w.add_channel(s_scene, SCENE_TOPIC, "json", &none)?)
        } else {
            None
        };
        let max_ch = ch_pose
            .iter()
            .chain(&ch_task)
            .chain(ch_scene.iter())
            .copied()
            .max()
            .unwrap_or(ch_experiment)
            .max(ch_experiment);
        let phase = (0..n)
            .map(|a| ((a as f64 + 0.5) * NS / n as f64).round() as u64)
            .collect();
        let period = |hz: f64| {
            if hz > 0.0 {
                ((NS / hz).round() as u64).max(1)
            } else {
                u64::MAX
            }
        };
        let [lx, ly] = mi.arena();
        Ok(TankWriter {
            w,
            err: None,
            t0: opts.t0_ns,
            s: mi.time_scale(),
            n,
            lx,
            ly,
            ids,
            ch_experiment,
            ch_pose,
            ch_task,
            ch_scene,
            seq: vec![0; max_ch as usize + 1],
            cur: vec![0; n],
            phase,
            rep_k: 0,
            rep_a: 0,
            pose_period: period(opts.pose_hz),
            next_pose: opts.t0_ns,
            scene_period: period(opts.scene_hz),
            next_scene: opts.t0_ns,
            last_ns: opts.t0_ns,
            task_times: Vec::new(),
            pose_buf: Vec::with_capacity(84),
            scene_buf: String::new(),
            post: Vec::new(),
        })
    }

    /// `T(t)` for a reference time t.
    fn ns(&self, t: f64) -> u64 {
        self.t0 + (t * NS).round().max(0.0) as u64
    }

    fn put(&mut self, channel: u16, log_time: u64, data: &[u8]) {
        if self.err.is_some() {
            return;
        }
        let seq = &mut self.seq[channel as usize];
        *seq = seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time,
            publish_time: log_time,
        };
        if let Err(e) = self.w.write_to_known_channel(&header, data) {
            self.err = Some(e);
        }
    }

    fn write_experiment(&mut self, v: &Value) -> std::result::Result<(), McapError> {
        let data = cdr::encode_string(&v.to_string());
        self.put(self.ch_experiment, self.t0, &data);
        self.take_err()
    }

    fn take_err(&mut self) -> std::result::Result<(), McapError> {
        match self.err.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn task_msg(&mut self, robot: usize, log_time: u64, task: u8) {
        self.task_times.push(log_time);
        self.put(
            self.ch_task[robot],
            log_time,
            &cdr::encode_int32(task as i32),
        );
    }

    /// The time of the next repeat, and its robot.
    fn next_repeat(&self) -> (u64, usize) {
        (
            self.t0 + self.phase[self.rep_a] + self.rep_k * SECOND_NS,
            self.rep_a,
        )
    }

    fn advance_repeat(&mut self) {
        self.rep_a += 1;
        if self.rep_a == self.n {
            self.rep_a = 0;
            self.rep_k += 1;
        }
    }

    /// Emit the repeats due strictly before `until` with the current tasks.
    fn repeats_before(&mut self, until: u64) {
        loop {
            let (r, a) = self.next_repeat();
            if r >= until {
                break;
            }
            self.task_msg(a, r, self.cur[a]);
            self.advance_repeat();
        }
    }

    fn poses(&mut self, f: &MicroFrame<'_>, at: u64) {
        let mut buf = std::mem::take(&mut self.pose_buf);
        for ((&[x, y], v), &id) in f.positions.iter().zip(f.velocities).zip(f.ids) {
            let [vx, vy] = v.map(f64::from);
            let (qz, qw) = (0.5 * vy.atan2(vx)).sin_cos();
            cdr::encode_pose_stamped(
                &mut buf,
                (at / SECOND_NS) as i32,
                (at % SECOND_NS) as u32,
                "tank",
                [x, y, 0.0],
                [0.0, 0.0, qz, qw],
            );
            self.put(self.ch_pose[id as usize], at, &buf);
        }
        self.pose_buf = buf;
    }

    fn scene(&mut self, f: &MicroFrame<'_>, at: u64) {
        let Some(ch) = self.ch_scene else { return };
        let (sec, nsec) = (at / SECOND_NS, at % SECOND_NS);
        let d = 0.03 * self.lx.min(self.ly);
        let mut b = std::mem::take(&mut self.scene_buf);
        b.clear();
        let head = |b: &mut String, id: &str| {
            let _ = write!(
                b,
                "{{\"timestamp\":{{\"sec\":{sec},\"nsec\":{nsec}}},\"frame_id\":\"tank\",\"id\":\"{id}\",\"lifetime\":{{\"sec\":0,\"nsec\":0}},\"frame_locked\":false,"
            );
        };
        const IDENT: &str =
            "{\"position\":{\"x\":0,\"y\":0,\"z\":0},\"orientation\":{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}";
        b.push_str("{\"deletions\":[],\"entities\":[");
        head(&mut b, "arena");
        let (lx, ly) = (self.lx, self.ly);
        let _ = write!(
            b,
            "\"metadata\":[],\"arrows\":[],\"cubes\":[],\"spheres\":[],\"cylinders\":[],\"lines\":[{{\"type\":1,\"pose\":{IDENT},\"thickness\":{:.4},\"scale_invariant\":false,\"points\":[{{\"x\":0,\"y\":0,\"z\":0}},{{\"x\":{lx},\"y\":0,\"z\":0}},{{\"x\":{lx},\"y\":{ly},\"z\":0}},{{\"x\":0,\"y\":{ly},\"z\":0}}],\"color\":{{\"r\":0.8,\"g\":0.8,\"b\":0.8,\"a\":1}},\"colors\":[],\"indices\":[]}}],\"triangles\":[],\"texts\":[],\"models\":[]}}",
            0.2 * d
        );
        for (((&[x, y], v), &task), &robot) in
            f.positions.iter().zip(f.velocities).zip(f.tasks).zip(f.ids)
        {
            let [vx, vy] = v.map(f64::from);
            let (qz, qw) = (0.5 * vy.atan2(vx)).sin_cos();
            let [r, g, bl] = PALETTE[task as usize % PALETTE.len()];
            let id = &self.ids[robot as usize];
            b.push(',');
            head(&mut b, id);
            let _ = write!(
                b,
                "\"metadata\":[{{\"key\":\"task\",\"value\":\"{task}\"}}],\"arrows\":[],\"cubes\":[],\"spheres\":[{{\"pose\":{{\"position\":{{\"x\":{x:.4},\"y\":{y:.4},\"z\":0}},\"orientation\":{{\"x\":0,\"y\":0,\"z\":{qz:.4},\"w\":{qw:.4}}}}},\"size\":{{\"x\":{d:.4},\"y\":{d:.4},\"z\":{d:.4}}},\"color\":{{\"r\":{r},\"g\":{g},\"b\":{bl},\"a\":1}}}}],\"cylinders\":[],\"lines\":[],\"triangles\":[],\"texts\":[],\"models\":[]}}"
            );
        }
        b.push_str("]}");
        self.put(ch, at, b.as_bytes());
        self.scene_buf = b;
    }

    /// Poses and scene at `at` when due (a nanosecond of slack for the
    /// rounding of step times).
    fn samples(&mut self, f: &MicroFrame<'_>, at: u64) {
        if at + 1 >= self.next_pose {
            self.poses(f, at);
            while self.next_pose <= at + 1 {
                self.next_pose += self.pose_period;
            }
        }
        if self.ch_scene.is_some() && at + 1 >= self.next_scene {
            self.scene(f, at);
            while self.next_scene <= at + 1 {
                self.next_scene = self.next_scene.saturating_add(self.scene_period);
            }
        }
    }

    /// Remaining repeats up to `end` (inclusive), then the check that no two
    /// task messages share a log time.
    fn finish(&mut self, end: Option<u64>) -> std::result::Result<(), WriteError> {
        if let Some(end) = end {
            self.repeats_before(end.max(self.last_ns) + 1);
        }
        self.take_err()?;
        let mut t = std::mem::take(&mut self.task_times);
        t.sort_unstable();
        if let Some(w) = t.windows(2).find(|w| w[0] == w[1]) {
            return Err(WriteError::Other(Error::invalid(
                "tank log",
                format!("two task messages at log time {} ns", w[0]),
            )));
        }
        Ok(())
    }
}

impl<W: Write + Seek> MicroObserver for TankWriter<'_, W> {
    fn start(&mut self, f: &MicroFrame<'_>) {
        for (&t, &id) in f.tasks.iter().zip(f.ids) {
            self.cur[id as usize] = t;
        }
        for a in 0..self.n {
            self.task_msg(a, self.t0 + 1 + a as u64, self.cur[a]);
        }
        self.samples(f, self.t0);
    }

    fn step(&mut self, f: &MicroFrame<'_>) {
        let at = self.ns(self.s * f.tau);
        let n_sw = f.switches().count() as u64;
        let band_lo = at - 1 - n_sw;
        // Repeats before the switches carry the state of the previous step.
        self.repeats_before(band_lo);
        for (q, sw) in f.switches().enumerate() {
            let a = sw.robot as usize;
            debug_assert_eq!(self.cur[a], sw.from);
            self.cur[a] = sw.to;
            self.task_msg(a, band_lo + q as u64, sw.to);
        }
        // Repeats among the switches move to just after the step's time;
        // those at T_j - 1 and T_j stay. Both carry the new state.
        self.post.clear();
        loop {
            let (r, a) = self.next_repeat();
            if r > at {
                break;
            }
            let r = if r + 2 <= at { r + n_sw + 2 } else { r };
            self.post.push((r, a));
            self.advance_repeat();
        }
        self.post.sort_unstable();
        let post = std::mem::take(&mut self.post);
        for &(r, a) in &post {
            self.task_msg(a, r, self.cur[a]);
        }
        self.post = post;
        self.last_ns = at;
        self.samples(f, at);
    }
}
