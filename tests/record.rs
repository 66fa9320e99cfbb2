//! Recording micro trials as tank logs (src/tank/record/): the files are
//! valid MCAP in tank log format v1, replaying their task messages on the
//! output grid gives the engine's recorded counts exactly, and recording
//! does not change the trial.

use crate::common;

use common::resolve;
use ensemble::engine::Outcome;
use ensemble::error::Error;
use ensemble::plan::{recorder, CellPlan, Scratch};
use ensemble::rng::{trial_rng, trial_seed};
use ensemble::tank::record::{file_name, record_sweep, record_trial, RecordOptions};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

const T0: u64 = ensemble::tank::record::DEFAULT_T0_NS;

/// Example 1 open loop, paper's proximity rule (bursts of switches), N = 12.
const OPEN: &str = r#"
engine = "micro"
replicates = 3
seed = 5
t_end = 4.0
dt_out = 0.1
[model]
preset = "example1"
[init]
counts = [4, 4, 4]
[micro]
lx = 5.0
ly = 4.0
interaction = "proximity"
time_scale = 0.5
"#;

/// Example 1 under feedback with local estimation (distributed), N = 10.
const CONTROLLED: &str = r#"
engine = "micro"
replicates = 2
seed = 7
t_end = 3.0
dt_out = 0.5
[model]
preset = "example1"
[init]
counts = [1, 4, 5]
[control]
gains = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }
[micro]
lx = 4.0
ly = 4.0
estimation = "local"
sensing_radius = 1.5
"#;

/// Example 2 open loop, N = 8, global estimation, time scale 2.
const EXAMPLE2: &str = r#"
engine = "micro"
replicates = 1
seed = 3
t_end = 2.0
dt_out = 0.2
[model]
preset = "example2"
params = { mu = 0.05 }
[init]
counts = [2, 2, 2, 2]
[micro]
lx = 3.0
ly = 3.0
time_scale = 2.0
"#;

/// The sweep's trial: outcome and recorded counts.
fn run(plan: &CellPlan, seed: u64) -> (Outcome, Vec<i64>, usize) {
    let mut sc = Scratch::default();
    let out = plan.run(&mut trial_rng(seed), &mut sc);
    let rec = recorder(&sc);
    (out, rec.counts.clone(), rec.recorded())
}

struct Log {
    profile: String,
    /// (topic, schema name, schema encoding, message encoding) per channel.
    channels: Vec<(String, String, String, String)>,
    /// (topic, log_time, publish_time, data) in file order.
    messages: Vec<(String, u64, u64, Vec<u8>)>,
    chunk_compression: Vec<String>,
}

fn read(path: &Path) -> Log {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n");
    assert_eq!(&bytes[bytes.len() - 8..], b"\x89MCAP0\r\n");
    // Header record: opcode 1, u64 length, profile string.
    assert_eq!(bytes[8], 1);
    let plen = u32::from_le_bytes(bytes[17..21].try_into().unwrap()) as usize;
    let profile = String::from_utf8(bytes[21..21 + plen].to_vec()).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    let mut channels: Vec<_> = summary
        .channels
        .values()
        .map(|c| {
            let s = c.schema.as_ref().expect("every channel has a schema");
            (
                c.topic.clone(),
                s.name.clone(),
                s.encoding.clone(),
                c.message_encoding.clone(),
            )
        })
        .collect();
    channels.sort();
    let mut chunk_compression: Vec<String> = Vec::new();
    for ci in &summary.chunk_indexes {
        chunk_compression.push(ci.compression.clone());
    }
    let messages = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                m.log_time,
                m.publish_time,
                m.data.into_owned(),
            )
        })
        .collect();
    Log {
        profile,
        channels,
        messages,
        chunk_compression,
    }
}

fn agent_of(topic: &str, what: &str) -> Option<String> {
    let rest = topic.strip_prefix("/tank/")?;
    let (id, tail) = rest.split_once('/')?;
    (tail == what).then(|| id.to_string())
}

fn decode_i32(d: &[u8]) -> i32 {
    assert_eq!(d.len(), 8);
    assert_eq!(&d[..2], &[0, 1], "CDR little endian");
    i32::from_le_bytes(d[4..8].try_into().unwrap())
}

fn decode_string(d: &[u8]) -> String {
    assert_eq!(&d[..2], &[0, 1]);
    let n = u32::from_le_bytes(d[4..8].try_into().unwrap()) as usize;
    assert_eq!(d[8 + n - 1], 0, "NUL-terminated");
    String::from_utf8(d[8..8 + n - 1].to_vec()).unwrap()
}

/// (stamp ns, frame_id, [x, y, z, qx, qy, qz, qw]).
fn decode_pose(d: &[u8]) -> (u64, String, [f64; 7]) {
    assert_eq!(d.len(), 84);
    assert_eq!(&d[..2], &[0, 1]);
    let b = &d[4..];
    let sec = i32::from_le_bytes(b[0..4].try_into().unwrap());
    let nsec = u32::from_le_bytes(b[4..8].try_into().unwrap());
    let n = u32::from_le_bytes(b[8..12].try_into().unwrap()) as usize;
    let frame = String::from_utf8(b[12..12 + n - 1].to_vec()).unwrap();
    let mut v = [0.0; 7];
    for (k, x) in v.iter_mut().enumerate() {
        let o = 24 + 8 * k;
        *x = f64::from_le_bytes(b[o..o + 8].try_into().unwrap());
    }
    (sec as u64 * 1_000_000_000 + nsec as u64, frame, v)
}

/// Everything a tank reader checks, plus the replay contract on the grid.
/// Returns the largest number of changes logged for one engine step.
fn check_log(path: &Path, plan: &CellPlan, seed: u64, model: &str, controller: &str) -> u64 {
    let log = read(path);
    assert_eq!(log.profile, "ros2");
    assert!(!log.chunk_compression.is_empty());
    assert!(log.chunk_compression.iter().all(|c| c == "zstd"));
    let (out, counts, recorded) = run(plan, seed);
    let m = plan.n_species();
    let n = plan.n_total as usize;

    // Channels.
    let ids: Vec<String> = (0..n).map(|a| format!("sim{a:02}")).collect();
    let mut expect = vec![(
        "/tank/experiment".to_string(),
        "std_msgs/msg/String".to_string(),
        "ros2msg".to_string(),
        "cdr".to_string(),
    )];
    for id in &ids {
        expect.push((
            format!("/tank/{id}/pose"),
            "geometry_msgs/msg/PoseStamped".into(),
            "ros2msg".into(),
            "cdr".into(),
        ));
        expect.push((
            format!("/tank/{id}/task"),
            "std_msgs/msg/Int32".into(),
            "ros2msg".into(),
            "cdr".into(),
        ));
    }
    expect.push((
        "/viz/scene".into(),
        "foxglove.SceneUpdate".into(),
        "jsonschema".into(),
        "json".into(),
    ));
    expect.sort();
    assert_eq!(log.channels, expect);

    // The experiment.
    let exp: Vec<_> = log
        .messages
        .iter()
        .filter(|m| m.0 == "/tank/experiment")
        .collect();
    assert_eq!(exp.len(), 1);
    assert_eq!(exp[0].1, T0, "the experiment's log time is t0");
    let j: serde_json::Value = serde_json::from_str(&decode_string(&exp[0].3)).unwrap();
    assert_eq!(j["format"], "tank-log/1");
    assert_eq!(j["model"], model);
    assert_eq!(j["controller"], controller);
    assert_eq!(j["agents"].as_object().unwrap().len(), n);
    assert!(j["agents"]
        .as_object()
        .unwrap()
        .values()
        .all(|v| v == "simulated"));
    let initial: Vec<i64> = j["initial_counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_i64().unwrap())
        .collect();
    assert_eq!(initial.len(), m);
    assert_eq!(
        initial.len(),
        j["reference"]["y0"].as_array().unwrap().len()
    );
    assert_eq!(initial, counts[..m].to_vec(), "initial counts = row 0");
    assert_eq!(j["ensemble"]["seed"], seed);
    assert_eq!(j["ensemble"]["time_scale"], plan.s);
    let s = plan.s;
    let (lx, ly) = (
        j["area"][0].as_f64().unwrap(),
        j["area"][1].as_f64().unwrap(),
    );

    // Poses.
    let mut poses: HashMap<String, Vec<u64>> = HashMap::new();
    for (topic, lt, pt, d) in &log.messages {
        if let Some(id) = agent_of(topic, "pose") {
            let (stamp, frame, v) = decode_pose(d);
            assert_eq!(frame, "tank");
            assert!(stamp <= *pt && pt <= lt);
            assert!((0.0..=lx).contains(&v[0]) && (0.0..=ly).contains(&v[1]));
            assert_eq!([v[2], v[3], v[4]], [0.0; 3]);
            assert!((v[5] * v[5] + v[6] * v[6] - 1.0).abs() < 1e-12);
            poses.entry(id).or_default().push(*lt);
        }
    }
    assert_eq!(poses.len(), n);
    let t_end_ref = s * plan.tau_end;
    let step_ref = s * 0.01;
    let end = T0 + (t_end_ref * 1e9).round() as u64;
    let gap = ((0.05f64.max(step_ref) + step_ref) * 1e9) as u64 + 2;
    let n_poses = poses.values().next().unwrap().len();
    assert!(n_poses as f64 >= 20.0 * t_end_ref * 0.99, "20 Hz poses");
    for (id, p) in &poses {
        assert_eq!(p.len(), n_poses, "{id}");
        assert_eq!(p[0], T0);
        for w in p.windows(2) {
            assert!(w[1] > w[0] && w[1] - w[0] <= gap, "{id}: pose gap");
        }
        assert!(end - p.last().unwrap() <= gap, "{id}: poses to the end");
    }
    let scenes = log.messages.iter().filter(|m| m.0 == "/viz/scene").count();
    assert!(scenes >= 2);
    let scene0 = log.messages.iter().find(|m| m.0 == "/viz/scene").unwrap();
    let sv: serde_json::Value = serde_json::from_slice(&scene0.3).unwrap();
    assert_eq!(sv["entities"].as_array().unwrap().len(), n + 1);

    // Task messages, in log-time order.
    let mut tasks: Vec<(u64, usize, i64)> = Vec::new();
    for (topic, lt, pt, d) in &log.messages {
        if let Some(id) = agent_of(topic, "task") {
            assert_eq!(lt, pt);
            let a = ids.iter().position(|x| *x == id).unwrap();
            let v = decode_i32(d) as i64;
            assert!((0..m as i64).contains(&v));
            assert!(*lt >= T0);
            tasks.push((*lt, a, v));
        }
    }
    tasks.sort();
    for w in tasks.windows(2) {
        assert!(w[0].0 < w[1].0, "two task messages at {}", w[0].0);
    }
    // First messages: one per agent, shortly after t0, before any change,
    // tallying to the initial counts.
    let mut state: Vec<Option<i64>> = vec![None; n];
    let mut tally = vec![0i64; m];
    let mut changes = 0u64;
    let mut first_change: Option<u64> = None;
    let mut last_first = 0u64;
    let mut per_agent: Vec<Vec<u64>> = vec![Vec::new(); n];
    let mut change_times = Vec::new();
    for &(lt, a, v) in &tasks {
        per_agent[a].push(lt);
        match state[a] {
            None => {
                assert!(lt - T0 < 100_000_000, "first message within 0.1 s");
                tally[v as usize] += 1;
                last_first = last_first.max(lt);
            }
            Some(p) if p != v => {
                changes += 1;
                first_change.get_or_insert(lt);
                change_times.push(lt);
            }
            _ => {}
        }
        state[a] = Some(v);
    }
    assert!(state.iter().all(|s| s.is_some()));
    assert_eq!(tally, initial, "first task values tally to initial_counts");
    if let Some(fc) = first_change {
        assert!(last_first < fc, "every first message precedes every change");
    }
    assert_eq!(changes, out.events, "one change per switch");
    // 1 Hz repeats: no agent is silent for more than a second (plus the few
    // nanoseconds a repeat moves past a step's switches), to the end.
    for (a, t) in per_agent.iter().enumerate() {
        for w in t.windows(2) {
            assert!(w[1] - w[0] <= 1_000_000_000 + 2 * n as u64 + 4, "agent {a}");
        }
        assert!(
            end.saturating_sub(*t.last().unwrap()) <= 1_000_000_000,
            "agent {a} to the end"
        );
        assert!(t.len() as f64 >= t_end_ref.floor(), "agent {a}: repeats");
    }

    // Replay on the grid: state after every task message with log_time <= G.
    assert_eq!(recorded, plan.t_grid.len());
    // Counts start at initial_counts; each change moves one robot.
    let mut moves = Vec::new();
    let mut prev: Vec<Option<i64>> = vec![None; n];
    for &(lt, a, v) in &tasks {
        if let Some(p) = prev[a] {
            if p != v {
                moves.push((lt, p as usize, v as usize));
            }
        }
        prev[a] = Some(v);
    }
    let mut c = initial.clone();
    let mut q = 0;
    for (k, &g) in plan.t_grid.iter().enumerate() {
        // The replay's grid time, and the same time from the engine's clock.
        let gg = T0 + (g * 1e9).round() as u64;
        assert!(gg.abs_diff(T0 + (s * plan.tau_grid[k] * 1e9).round() as u64) <= 1);
        while q < moves.len() && moves[q].0 <= gg {
            c[moves[q].1] -= 1;
            c[moves[q].2] += 1;
            q += 1;
        }
        assert_eq!(c, counts[k * m..(k + 1) * m].to_vec(), "counts at t = {g}");
    }
    assert_eq!(q, moves.len(), "no change after the last output time");
    assert_eq!(out.final_state, c);
    // Largest number of changes within one reference step.
    let step_ns = (step_ref * 1e9).round() as u64;
    let mut burst = 0u64;
    let mut i = 0;
    for jx in 0..change_times.len() {
        while change_times[jx] - change_times[i] >= step_ns / 2 {
            i += 1;
        }
        burst = burst.max((jx - i + 1) as u64);
    }
    burst
}

#[test]
fn open_loop_log_is_valid_and_replays_the_grid_counts() {
    let sw = resolve(OPEN, &[]);
    let dir = tempfile::tempdir().unwrap();
    let mut max_burst = 0;
    for cell in &sw.cells {
        for r in 0..sw.replicates {
            let seed = trial_seed(sw.seed, &cell.key, r);
            let path = dir.path().join(format!("open{r}.mcap"));
            record_trial(&cell.plan, seed, &path, &RecordOptions::default()).unwrap();
            let burst = check_log(&path, &cell.plan, seed, "example1", "centralized");
            max_burst = max_burst.max(burst);
        }
    }
    assert!(
        max_burst >= 2,
        "the proximity rule should give a step with several switches"
    );
}

#[test]
fn controlled_distributed_log_is_valid_and_replays_the_grid_counts() {
    let sw = resolve(CONTROLLED, &[]);
    let dir = tempfile::tempdir().unwrap();
    let paths = record_sweep(&sw, dir.path(), &[0, 1]).unwrap();
    assert_eq!(paths.len(), 2);
    for (r, path) in paths.iter().enumerate() {
        assert_eq!(path.file_name().unwrap(), file_name(0, r as u64).as_str());
        let cell = &sw.cells[0];
        let seed = trial_seed(sw.seed, &cell.key, r as u64);
        check_log(path, &cell.plan, seed, "example1", "distributed");
        let log = read(path);
        let exp = log
            .messages
            .iter()
            .find(|m| m.0 == "/tank/experiment")
            .unwrap();
        let j: serde_json::Value = serde_json::from_str(&decode_string(&exp.3)).unwrap();
        assert_eq!(j["alpha"]["10"], 2.0);
        assert_eq!(j["alpha"]["21"], 0.4);
        assert_eq!(j["sensing_radius"], 1.5);
        assert_eq!(j["reference"]["k"]["12"], 0.2);
        assert_eq!(j["reference"]["k"]["20"], 1.5);
        assert_eq!(j["ensemble"]["replicate"], r as u64);
        assert_eq!(j["ensemble"]["master_seed"], 7);
        assert_eq!(j["ensemble"]["spec"], CONTROLLED);
        assert_eq!(j["ensemble"]["dt_out"], 0.5);
        assert_eq!(j["ensemble"]["t_end"], 3.0);
    }
    // No temporary files are left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
}

#[test]
fn example2_with_time_scale_is_valid() {
    let sw = resolve(EXAMPLE2, &[]);
    let cell = &sw.cells[0];
    let seed = trial_seed(sw.seed, &cell.key, 0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ex2.mcap");
    record_trial(&cell.plan, seed, &path, &RecordOptions::default()).unwrap();
    check_log(&path, &cell.plan, seed, "example2", "centralized");
    let log = read(&path);
    let exp = log
        .messages
        .iter()
        .find(|m| m.0 == "/tank/experiment")
        .unwrap();
    let j: serde_json::Value = serde_json::from_str(&decode_string(&exp.3)).unwrap();
    assert_eq!(j["reference"]["mu"], 0.05);
    assert_eq!(j["alpha"], serde_json::json!({}));
}

#[test]
fn recording_does_not_change_the_trial() {
    for text in [OPEN, CONTROLLED] {
        let sw = resolve(text, &[]);
        let dir = tempfile::tempdir().unwrap();
        for cell in &sw.cells {
            for r in 0..sw.replicates {
                let seed = trial_seed(sw.seed, &cell.key, r);
                let path = dir.path().join("t.mcap");
                let rec = record_trial(&cell.plan, seed, &path, &RecordOptions::default()).unwrap();
                let (plain, ..) = run(&cell.plan, seed);
                assert_eq!(rec.events, plain.events);
                assert_eq!(rec.final_state, plain.final_state);
                assert_eq!(rec.counters, plain.counters);
                assert_eq!(rec, plain);
                // Same trial, same bytes.
                let a = std::fs::read(&path).unwrap();
                record_trial(&cell.plan, seed, &path, &RecordOptions::default()).unwrap();
                assert_eq!(a, std::fs::read(&path).unwrap());
            }
        }
    }
}

#[test]
fn models_the_format_cannot_express_are_refused() {
    let custom = OPEN.replace(
        "preset = \"example1\"",
        "payoff = [[0.0, 1.0, -1.0], [-1.0, 0.0, 1.0], [1.0, -1.0, 0.0]]",
    );
    let sw = resolve(&custom, &[]);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.mcap");
    let e = record_trial(&sw.cells[0].plan, 1, &path, &RecordOptions::default()).unwrap_err();
    match &e {
        Error::Invalid { topic, msg } => {
            assert_eq!(topic, "model");
            assert!(msg.contains("example1") && msg.contains("custom"), "{msg}");
        }
        other => panic!("expected an invalid-model error, got {other}"),
    }
    assert!(!path.exists());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // Exploration has no field in the format.
    let explore = OPEN.replace(
        "preset = \"example1\"",
        "preset = \"example1\"\nexploration = { epsilon = 0.2 }",
    );
    let sw = resolve(&explore, &[]);
    let e = record_trial(&sw.cells[0].plan, 1, &path, &RecordOptions::default()).unwrap_err();
    assert!(e.to_string().starts_with("model.exploration:"), "{e}");
    assert!(!path.exists());
    // The document says Y* is the replicator of k and y0: a cell scored
    // against another reference would be misdescribed.
    let expression = format!(
        "reference = {{ kind = \"expression\", formulas = [\"0.3\", \"0.3\", \"0.4\"] }}\n{OPEN}"
    );
    let sw = resolve(&expression, &[]);
    let e = record_trial(&sw.cells[0].plan, 1, &path, &RecordOptions::default()).unwrap_err();
    assert!(e.to_string().starts_with("reference:"), "{e}");
    // A step that ends 20 ns past each output time (dt = 0.01666667, which
    // the engine accepts within 1e-6): its switches would be read one
    // output late.
    let off_grid = OPEN.replace("time_scale = 0.5", "time_scale = 0.5\ndt = 0.01666667");
    let sw = resolve(&off_grid, &[]);
    let e = record_trial(&sw.cells[0].plan, 1, &path, &RecordOptions::default()).unwrap_err();
    assert!(
        e.to_string().starts_with("micro.dt:") && e.to_string().contains("ns from it"),
        "{e}"
    );
    assert!(!path.exists());
    // The SSA has no robots to log.
    let ssa = r#"
engine = "ssa"
t_end = 1.0
[model]
preset = "example1"
[init]
counts = [4, 4, 4]
"#;
    let sw = resolve(ssa, &[]);
    let e = record_trial(&sw.cells[0].plan, 1, &path, &RecordOptions::default()).unwrap_err();
    assert!(e.to_string().starts_with("engine:"), "{e}");
    // A replicate outside the sweep.
    let sw = resolve(CONTROLLED, &[]);
    let e = record_sweep(&sw, dir.path(), &[2]).unwrap_err();
    assert!(e.to_string().contains("replicate 2"), "{e}");
}

#[test]
fn poses_follow_the_robots() {
    // Consecutive poses of one robot are v * (time between them) apart
    // (specular walls may fold the path: the distance is at most that).
    let sw = resolve(CONTROLLED, &[]);
    let cell = &sw.cells[0];
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("p.mcap");
    record_trial(&cell.plan, 11, &path, &RecordOptions::default()).unwrap();
    let log = read(&path);
    let mut last: BTreeMap<String, (u64, f64, f64)> = BTreeMap::new();
    let mut moved = 0;
    for (topic, lt, _, d) in &log.messages {
        if let Some(id) = agent_of(topic, "pose") {
            let (_, _, v) = decode_pose(d);
            if let Some(&(t, x, y)) = last.get(&id) {
                let dt = (lt - t) as f64 * 1e-9;
                let dist = ((v[0] - x).powi(2) + (v[1] - y).powi(2)).sqrt();
                assert!(dist <= dt * 1.0 + 1e-6, "{id}: moved {dist} in {dt} s");
                if dist > 0.5 * dt {
                    moved += 1;
                }
            }
            last.insert(id, (*lt, v[0], v[1]));
        }
    }
    assert!(moved > 0);
}

#[test]
fn the_tank_reader_replays_the_recorded_counts() {
    use ensemble::tank::log::{read_tank_log, ReadOptions};
    for (text, model_m) in [(OPEN, 3), (CONTROLLED, 3), (EXAMPLE2, 4)] {
        let sw = resolve(text, &[]);
        let dir = tempfile::tempdir().unwrap();
        let paths = record_sweep(&sw, dir.path(), &[0]).unwrap();
        for (cell, path) in sw.cells.iter().zip(&paths) {
            let seed = trial_seed(sw.seed, &cell.key, 0);
            let (out, counts, _) = run(&cell.plan, seed);
            let log = read_tank_log(path, &ReadOptions::default()).unwrap();
            assert!(log.partial.is_none());
            assert_eq!(log.t0_ns, T0);
            assert_eq!(log.m(), model_m);
            assert_eq!(log.n() as i64, cell.plan.n_total);
            assert_eq!(log.experiment.initial_counts, counts[..model_m].to_vec());
            assert_eq!(log.changes.len() as u64, out.events);
            let m = model_m;
            for (k, &g) in cell.plan.t_grid.iter().enumerate() {
                let at = log.t0_ns + (g * 1e9).round() as u64;
                assert_eq!(
                    log.counts_at(at),
                    counts[k * m..(k + 1) * m].to_vec(),
                    "{}: counts at t = {g}",
                    path.display()
                );
            }
            let rows = log.count_rows();
            assert_eq!(rows.len() as u64, out.events + 1);
            assert_eq!(rows.last().unwrap().counts, out.final_state);
            assert!(log.poses.iter().all(|p| !p.is_empty()));
        }
    }
}

#[test]
fn replicate_lists_parse() {
    use ensemble::tank::record::parse_replicates;
    assert_eq!(parse_replicates("0").unwrap(), vec![0]);
    assert_eq!(parse_replicates("3,0-2, 2").unwrap(), vec![0, 1, 2, 3]);
    for bad in ["", "x", "2-1", "1,", "-1"] {
        let e = parse_replicates(bad).unwrap_err().to_string();
        assert!(e.starts_with("--record-replicates"), "{bad}: {e}");
    }
}
