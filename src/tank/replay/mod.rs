//! Replay of tank logs through the sweep's metrics and tables.
//!
//! Each log becomes a one-cell sweep: a spec is built from its
//! `/tank/experiment` document (the model preset with its parameters, `y0`,
//! the initial counts, `t_end` and `dt_out`), `--set` overrides apply to it,
//! and the cell's plan supplies the output grid, the reference `Y*(t)` and the
//! `rmse_late` window exactly as for a simulation. A log written by
//! `--record` carries its cell's spec under the document's `ensemble` key;
//! replay then uses that spec, so a recorded trial is scored as its sweep
//! scored it.
//!
//! Sampling (MODEL.md §8, right-continuous): the counts at output time `t_k`
//! are those after every task message with
//! `log_time_ns <= t0_ns + round(t_k * 1e9)`.
//!
//! Interaction statistics (the paper's "determine k_ij from data"): for each
//! ordered pair of tasks (from, to), the switches from -> to, the exposure
//! `∫ n_from n_to dt` and the mass-action estimate of the per-pair rate
//! `switches / exposure` with its Poisson standard error; and, for each
//! interaction radius, the encounters (a robot of one task coming within the
//! radius of a robot of the other), the time such pairs spend in contact, and
//! how many switches happened while the switching robot was within the radius
//! of a robot of its new task.

use crate::engine::{Outcome, StopReason};
use crate::error::{Error, Result};
use crate::metrics;
use crate::output::write_atomic;
use crate::sweep::{Request, Sweep, TrialRow};
use crate::tank::log::{read_tank_log, ReadOptions, ReferenceModel, TankLog};
use std::path::{Path, PathBuf};

mod interactions;

pub use crate::interactions::InteractionRow;
pub use crate::output::replay::events_table;
use crate::output::replay::write_tables;
pub use interactions::interaction_stats;

/// What to replay and where.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Also write the task-change events (the ground-truth layout).
    pub events: bool,
    /// Output spacing (reference clock, s); `None`: the recorded spec's or 0.1 s.
    pub dt_out: Option<f64>,
    /// `--set key=value` overrides of the replay spec.
    pub sets: Vec<String>,
    /// Interaction radii (m) for the encounter statistics; the experiment's
    /// sensing radius is always included.
    pub radii: Vec<f64>,
    /// Accept a truncated log's readable prefix (flagged `partial`).
    pub allow_partial: bool,
    /// Sampling step of the encounter statistics (s); 0 means 0.05 s.
    pub contact_dt: f64,
    /// Read the logs as ROS 2 bags through this topic mapping instead of
    /// as tank log format v1.
    pub mapping: Option<crate::tank::mapping::Mapping>,
}

/// One replayed log.
#[derive(Debug)]
pub struct Replayed {
    /// The log as read.
    pub log: TankLog,
    /// Its one-cell sweep (spec, plan, reference).
    pub sweep: Sweep,
    /// The spec text it was scored with (before `--set`).
    pub spec_text: String,
    /// The row of trials.parquet; its `counts` are the counts on the output
    /// grid, `K+1` rows of `M`.
    pub row: TrialRow,
    /// Interaction statistics.
    pub interactions: Vec<InteractionRow>,
}

fn err(path: &Path, msg: impl std::fmt::Display) -> Error {
    Error::log(path, msg)
}

/// Entry `key` of the recorder's `ensemble` object in the experiment
/// document (absent in a tank's own log).
fn recorder_entry<'a>(log: &'a TankLog, key: &str) -> Option<&'a serde_json::Value> {
    log.experiment.json.get("ensemble").and_then(|e| e.get(key))
}

/// The spec a log is scored with: the recorder's (if any) or one generated
/// from the experiment document. The flag says which.
fn spec_text_for(log: &TankLog, dt_out: Option<f64>) -> Result<(String, bool)> {
    if let Some(s) = recorder_entry(log, "spec").and_then(|s| s.as_str()) {
        return Ok((s.to_string(), true));
    }
    let e = &log.experiment;
    let last_s = log.t_s(log.last_log_time_ns);
    let dt = dt_out.unwrap_or(crate::plan::DEFAULT_DT_OUT);
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::invalid(
            "--dt-out",
            format!("must be positive, got {dt}"),
        ));
    }
    let k = (last_s / dt + 1e-9).floor();
    if k < 1.0 {
        return Err(err(
            &log.path,
            format!("the log covers {last_s:.3} s after t0, less than one output step of {dt} s"),
        ));
    }
    let t_end = k * dt;
    let (preset, params): (&str, Vec<(&str, f64)>) = match e.model {
        ReferenceModel::Example1 { k10, k12, k20, k21 } => (
            "example1",
            vec![("k10", k10), ("k12", k12), ("k20", k20), ("k21", k21)],
        ),
        ReferenceModel::Example2 { mu } => ("example2", vec![("mu", mu)]),
        ReferenceModel::Payoff { .. } => ("", Vec::new()),
    };
    let name = log
        .path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .filter(|s| !s.is_empty() && !s.starts_with('.'))
        .unwrap_or_else(|| "tank".into());
    use toml::{Table, Value};
    let mut model = Table::new();
    if let ReferenceModel::Payoff { k, m } = &e.model {
        model.insert(
            "payoff".into(),
            Value::Array(
                k.chunks(*m)
                    .map(|row| Value::Array(row.iter().map(|&v| v.into()).collect()))
                    .collect(),
            ),
        );
    } else {
        model.insert("preset".into(), preset.into());
        model.insert(
            "params".into(),
            Value::Table(
                params
                    .into_iter()
                    .map(|(k, v)| (k.to_string(), v.into()))
                    .collect(),
            ),
        );
    }
    model.insert(
        "y0".into(),
        Value::Array(e.y0.iter().map(|&v| v.into()).collect()),
    );
    let mut init = Table::new();
    init.insert(
        "counts".into(),
        Value::Array(e.initial_counts.iter().map(|&c| c.into()).collect()),
    );
    let mut spec = Table::new();
    spec.insert("name".into(), name.into());
    spec.insert("engine".into(), "ssa".into());
    spec.insert("replicates".into(), 1.into());
    spec.insert("t_end".into(), t_end.into());
    spec.insert("dt_out".into(), dt.into());
    spec.insert("model".into(), Value::Table(model));
    spec.insert("init".into(), Value::Table(init));
    let body =
        toml::to_string(&spec).map_err(|e| err(&log.path, format!("the generated spec: {e}")))?;
    // A control character in the path would end the comment: shown as `?`.
    let text = format!(
        "# Generated from the /tank/experiment document of {}.\n{body}",
        log.path
            .display()
            .to_string()
            .chars()
            .map(|c| if c.is_control() { '?' } else { c })
            .collect::<String>()
    );
    Ok((text, false))
}

/// Each agent's task at t0; `usize::MAX` for an agent never heard from (a
/// partial log), which then takes part in no encounter.
fn initial_tasks(log: &TankLog) -> Vec<usize> {
    log.initial_tasks
        .iter()
        .map(|t| t.unwrap_or(usize::MAX))
        .collect()
}

/// Replay one log.
///
/// # Errors
/// A bad log (exit code 3) or a bad override (exit code 2).
pub fn replay_one(path: &Path, opts: &ReplayOptions) -> Result<Replayed> {
    let start = std::time::Instant::now();
    let log = match &opts.mapping {
        Some(map) => {
            let bag = crate::tank::bag::open_bag(path)?;
            crate::tank::mapped::read_mapped(&bag, map, opts.allow_partial)?
        }
        None if path.is_dir() => {
            return Err(Error::log(
                path,
                "a directory is a rosbag2 bag: give its topic mapping with --mapping (see `ensemble replay --inspect`); without one each log is a tank log format v1 .mcap file",
            ))
        }
        None => read_tank_log(
            path,
            &ReadOptions {
                allow_partial: opts.allow_partial,
            },
        )?,
    };
    let (spec_text, recorded) = spec_text_for(&log, opts.dt_out)?;
    let mut sets = Vec::new();
    if recorded {
        // The recording sweep's own overrides first (`ensemble sweep
        // --set`): without them the log is scored against another cell's
        // reference and counts. Then the replay's.
        if let Some(v) = recorder_entry(&log, "sets") {
            let given = v.as_array().and_then(|a| {
                a.iter()
                    .map(|x| x.as_str().map(String::from))
                    .collect::<Option<Vec<_>>>()
            });
            match given {
                Some(g) => sets.extend(g),
                None if v.is_null() => {}
                None => {
                    return Err(err(
                        path,
                        "the experiment document's ensemble.sets is not a list of strings",
                    ))
                }
            }
        }
        if let Some(d) = opts.dt_out {
            sets.push(format!("dt_out={d:?}"));
        }
    }
    sets.extend(opts.sets.iter().cloned());
    let mut sw = Sweep::resolve(Request {
        origin: format!("{} (replay spec)", path.display()),
        spec_text: spec_text.clone(),
        sets,
        replicates: Some(1),
        seed: None,
        timeseries: true,
    })?;
    if recorded && sw.cells.len() > 1 {
        // A recording from a sweep with a grid names its cell.
        let key = recorder_entry(&log, "cell_key").and_then(|k| k.as_str());
        if let Some(pos) = key.and_then(|k| sw.cells.iter().position(|c| c.key == k)) {
            let mut cell = sw.cells.swap_remove(pos);
            cell.id = 0;
            sw.cells = vec![cell];
            sw.lna = sw
                .lna
                .take()
                .and_then(|v| v.into_iter().nth(pos))
                .map(|mut l| {
                    l.cell_id = 0;
                    vec![l]
                });
        }
    }
    if sw.cells.len() != 1 {
        return Err(Error::invalid(
            "--set",
            format!(
                "a replay scores one parameter point, but the spec gives {} cells",
                sw.cells.len()
            ),
        ));
    }
    // A log has no engine counters; the trials table gets none.
    sw.cells[0].plan.counters.clear();
    let plan = &sw.cells[0].plan;
    let m = log.m();
    if plan.n_species() != m || plan.model.is_none() {
        return Err(err(
            path,
            format!(
                "the replay spec has {} tasks but the log has {m}",
                plan.n_species()
            ),
        ));
    }
    if plan.n_total != log.n() as i64 {
        return Err(err(
            path,
            format!(
                "the replay spec has N = {} robots but the experiment lists {} agents",
                plan.n_total,
                log.n()
            ),
        ));
    }
    let last_s = log.t_s(log.last_log_time_ns);
    // The log is on the reference clock: output time k is at s tau_k
    // (the recorder's contract), which is t_k on the reference clock and
    // s t_k under compare_clock = "simulation" (where tau_k = t_k).
    let g_grid: Vec<f64> = if plan.tau_grid[..] == plan.t_grid[..] {
        plan.t_grid.iter().map(|&t| plan.s * t).collect()
    } else {
        plan.t_grid.clone()
    };
    let t_end = g_grid.last().copied().unwrap_or(0.0);
    if t_end > last_s + 1e-9 && log.partial.is_none() {
        return Err(Error::invalid(
            "t_end",
            format!(
                "{}: the output grid ends at {t_end} s but the log's last tank message is at {last_s:.6} s",
                path.display()
            ),
        ));
    }
    // A partial log's tables end at the last output time it reaches: the
    // counts after its last readable message are unknown (a recorded log's
    // grid runs to its spec's t_end, and they were held there).
    let (g_grid, t_end) = if log.partial.is_some() && t_end > last_s + 1e-9 {
        let k = g_grid.partition_point(|&g| g <= last_s + 1e-9);
        (
            g_grid[..k].to_vec(),
            if k > 0 { g_grid[k - 1] } else { 0.0 },
        )
    } else {
        (g_grid, t_end)
    };
    let counts = counts_on_grid(&log, &g_grid);
    let outcome = outcome_of(&log, t_end, &counts);
    // A partial log did not finish: like a failed trial, no tracking
    // metrics (over its prefix they would not compare with whole runs').
    let tracking = if log.partial.is_some() {
        None
    } else {
        metrics::tracking(plan, &counts, g_grid.len())
    };
    let seed = recorder_entry(&log, "seed")
        .and_then(|s| s.as_u64())
        .unwrap_or(0);
    let mut radii = vec![log.experiment.sensing_radius];
    for &r in &opts.radii {
        if !(r.is_finite() && r > 0.0) {
            return Err(Error::invalid(
                "--radius",
                format!("must be positive, got {r}"),
            ));
        }
        if !radii.iter().any(|&x| (x - r).abs() < 1e-12) {
            radii.push(r);
        }
    }
    let h = if opts.contact_dt > 0.0 {
        opts.contact_dt
    } else {
        0.05
    };
    let interactions = interaction_stats(&log, t_end, &radii, h);
    let row = TrialRow {
        cell_id: 0,
        replicate: 0,
        seed,
        outcome,
        tracking,
        wall_s: start.elapsed().as_secs_f64(),
        counts: Some(counts),
        busy: None,
        busy_mean: None,
        interactions: Vec::new(),
    };
    Ok(Replayed {
        log,
        sweep: sw,
        spec_text,
        row,
        interactions,
    })
}

/// The log time (ns) of reference time `t` (s).
fn log_time_of(log: &TankLog, t: f64) -> i128 {
    log.t0_ns as i128 + (t * 1e9).round() as i128
}

/// Counts after every task change with `log_time <= t0 + round(t_k 1e9)`,
/// `t_grid.len()` rows of M.
pub fn counts_on_grid(log: &TankLog, t_grid: &[f64]) -> Vec<i64> {
    let mut c = log.experiment.initial_counts.clone();
    let mut out = Vec::with_capacity(t_grid.len() * c.len());
    let mut next = 0usize;
    for &t in t_grid {
        let thr = log_time_of(log, t);
        while let Some(ch) = log.changes.get(next) {
            if ch.log_time_ns as i128 > thr {
                break;
            }
            c[ch.from] -= 1;
            c[ch.to] += 1;
            next += 1;
        }
        out.extend_from_slice(&c);
    }
    out
}

/// The engine-style outcome of a log on [0, t_end]: task changes as events,
/// the first extinction, the time at count one, the final counts.
fn outcome_of(log: &TankLog, t_end: f64, grid_counts: &[i64]) -> Outcome {
    let m = log.m();
    let mut c = log.experiment.initial_counts.clone();
    let mut at_one = vec![0.0; m];
    let mut t_prev = 0.0;
    let mut events = 0u64;
    let (mut t_extinct, mut extinct_task) = (None, None);
    let mut t_first = None;
    if let Some(i) = c.iter().position(|&v| v == 0) {
        t_extinct = Some(0.0);
        extinct_task = Some(i);
    }
    let end = log_time_of(log, t_end);
    for ch in &log.changes {
        if ch.log_time_ns as i128 > end {
            break;
        }
        let t = log.t_s(ch.log_time_ns);
        for (a, &v) in at_one.iter_mut().zip(&c) {
            if v == 1 {
                *a += t - t_prev;
            }
        }
        t_prev = t;
        c[ch.from] -= 1;
        c[ch.to] += 1;
        events += 1;
        t_first.get_or_insert(t);
        if t_extinct.is_none() && c[ch.from] == 0 {
            t_extinct = Some(t);
            extinct_task = Some(ch.from);
        }
    }
    for (a, &v) in at_one.iter_mut().zip(&c) {
        if v == 1 {
            *a += (t_end - t_prev).max(0.0);
        }
    }
    let span = t_end.max(f64::MIN_POSITIVE);
    let final_state = if grid_counts.len() >= m {
        grid_counts[grid_counts.len() - m..].to_vec()
    } else {
        c
    };
    Outcome {
        events,
        blocked_events: 0,
        thinned: 0,
        stop: StopReason::TEnd,
        t_extinct,
        extinct_task,
        time_at_one: at_one.iter().map(|&d| (d / span).min(1.0)).collect(),
        final_state,
        t_first_event: t_first,
        counters: Vec::new(),
        detail: None,
    }
}

/// What a replay wrote.
#[derive(Debug)]
pub struct ReplayReport {
    /// The replayed logs, in argument order.
    pub logs: Vec<Replayed>,
    /// Files written.
    pub files: Vec<PathBuf>,
}

/// Replay logs and write the tables under `opts.out`.
///
/// # Errors
/// The first bad log (exit code 3), a bad override (2) or an I/O failure (3).
pub fn replay(paths: &[PathBuf], opts: &ReplayOptions) -> Result<ReplayReport> {
    if paths.is_empty() {
        return Err(Error::invalid("replay", "give at least one LOG.mcap"));
    }
    let mut logs = Vec::with_capacity(paths.len());
    for p in paths {
        logs.push(replay_one(p, opts)?);
    }
    let out = &opts.out;
    // Held while the tables are written: no other run writes `out`, and
    // the results of another command are never replaced (a replay's are:
    // it is deterministic).
    let _lock = crate::lock::acquire(out, crate::lock::LOCK_FILE, crate::lock::Mode::Exclusive)?;
    crate::lock::refuse_foreign(out, "replay")?;
    let (mut files, provenance) = write_tables(&logs, out, &opts.sets, opts.events)?;
    let mut manifest = serde_json::json!({
        "logs": logs.iter().map(|r| serde_json::json!({
            "path": r.log.path.display().to_string(),
            "bytes": r.log.stats.bytes,
            "messages": r.log.stats.messages,
            "task_changes": r.log.changes.len(),
            "partial": r.log.partial,
            "spec": r.spec_text,
        })).collect::<Vec<_>>(),
        "files": files.iter().map(|p| p.strip_prefix(out).unwrap_or(p).display().to_string()).collect::<Vec<_>>(),
    });
    if let Some(obj) = manifest.as_object_mut() {
        obj.extend(provenance.manifest_fields());
    }
    let mp = out.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest)
        .map_err(|e| Error::table(&mp, format!("manifest: {e}")))?;
    write_atomic(&mp, text.as_bytes())?;
    files.push(mp);
    Ok(ReplayReport { logs, files })
}
