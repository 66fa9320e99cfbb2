//! `ensemble replay` on the fixture tank logs: the events table against the
//! ground truth, the reference against the fixtures' RK4 reference, the
//! metrics against an independent computation from the CSV files, identities
//! of the interaction statistics, and the exit codes of bad logs.

use crate::common;

use common::bin;
use ensemble::output::{f64_col, read_parquet, u64_col};
use polars::prelude::*;
use std::path::{Path, PathBuf};

const FIX: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/tank");
const LOGS: [&str; 2] = ["ex1_centralized_s101", "ex1_distributed_s102"];

fn fixture(name: &str, ext: &str) -> PathBuf {
    Path::new(FIX).join(format!("{name}.{ext}"))
}

/// Rows of a CSV file as strings (header dropped).
fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').map(|s| s.to_string()).collect())
        .collect()
}

fn replay(dir: &Path, log: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(log);
    bin()
        .arg("replay")
        .arg(fixture(log, "mcap"))
        .arg("--out")
        .arg(&out)
        .args(extra)
        .arg("--quiet")
        .assert()
        .success();
    out
}

fn i64s(df: &DataFrame, name: &str) -> Vec<i64> {
    df.column(name)
        .unwrap()
        .cast(&DataType::Int64)
        .unwrap()
        .i64()
        .unwrap()
        .into_no_null_iter()
        .collect()
}

#[test]
fn events_equal_the_ground_truth_row_for_row() {
    let tmp = tempfile::tempdir().unwrap();
    for log in LOGS {
        let out = replay(tmp.path(), log, &["--events"]);
        let ev = read_parquet(&out.join("events.parquet")).unwrap();
        let truth = csv_rows(&fixture(log, "counts.csv"));
        let names: Vec<String> = ev
            .get_column_names()
            .iter()
            .map(|s| s.to_string())
            .collect();
        assert_eq!(
            names,
            [
                "log_time_ns",
                "t_s",
                "agent",
                "from_task",
                "to_task",
                "count_0",
                "count_1",
                "count_2"
            ],
            "{log}: events.parquet columns"
        );
        assert_eq!(ev.height(), truth.len(), "{log}: number of rows");
        let lt = u64_col(&ev, "log_time_ns").unwrap();
        let ts = f64_col(&ev, "t_s").unwrap();
        let agent = ev.column("agent").unwrap().str().unwrap().clone();
        let from = ev.column("from_task").unwrap().u32().unwrap().clone();
        let to = ev.column("to_task").unwrap().u32().unwrap().clone();
        let counts: Vec<Vec<i64>> = (0..3).map(|i| i64s(&ev, &format!("count_{i}"))).collect();
        for (r, row) in truth.iter().enumerate() {
            assert_eq!(lt[r].to_string(), row[0], "{log} row {r}: log_time_ns");
            assert_eq!(format!("{:.6}", ts[r]), row[1], "{log} row {r}: t_s");
            assert_eq!(agent.get(r).unwrap_or(""), row[2], "{log} row {r}: agent");
            let opt = |v: Option<u32>| v.map(|x| x.to_string()).unwrap_or_default();
            assert_eq!(opt(from.get(r)), row[3], "{log} row {r}: from_task");
            assert_eq!(opt(to.get(r)), row[4], "{log} row {r}: to_task");
            for (i, c) in counts.iter().enumerate() {
                assert_eq!(c[r].to_string(), row[5 + i], "{log} row {r}: count_{i}");
            }
        }
    }
}

/// The replay's reference (our ODE from the experiment document) against the
/// fixtures' RK4 (h = 1 ms) reference, and rmse against one computed here
/// from the two CSV files alone.
#[test]
fn metrics_match_an_independent_computation_from_the_csv_files() {
    let tmp = tempfile::tempdir().unwrap();
    for log in LOGS {
        let out = replay(tmp.path(), log, &["--dt-out", "1"]);
        let ts = read_parquet(&out.join("timeseries.parquet")).unwrap();
        let t = f64_col(&ts, "t").unwrap();
        let task = i64s(&ts, "task");
        let reference = f64_col(&ts, "ystar").unwrap();
        let count = i64s(&ts, "count");
        let refcsv = csv_rows(&fixture(log, "reference.csv"));
        let truth = csv_rows(&fixture(log, "counts.csv"));
        let t0: u64 = truth[0][0].parse().unwrap();
        let mut max_ref_err = 0.0f64;
        let mut sq = 0.0;
        for (q, (&tq, &i)) in t.iter().zip(&task).enumerate() {
            let k = tq.round() as usize;
            assert!((tq - k as f64).abs() < 1e-9, "{log}: output time {tq}");
            let r: f64 = refcsv[k][1 + i as usize].parse().unwrap();
            max_ref_err = max_ref_err.max((reference[q] - r).abs());
            // Counts from the ground truth: the last row with log time <= t.
            let thr = t0 + (tq * 1e9).round() as u64;
            let row = truth
                .iter()
                .rev()
                .find(|row| row[0].parse::<u64>().unwrap() <= thr)
                .unwrap();
            let c: i64 = row[5 + i as usize].parse().unwrap();
            assert_eq!(count[q], c, "{log}: count of task {i} at t = {tq}");
            sq += (c as f64 / 10.0 - r).powi(2);
        }
        // The CSV has 9 decimals.
        assert!(
            max_ref_err < 2e-9,
            "{log}: reference differs from the RK4 reference by {max_ref_err:e}"
        );
        let rmse_here = (sq / t.len() as f64).sqrt();
        let tr = read_parquet(&out.join("trials.parquet")).unwrap();
        let rmse = f64_col(&tr, "rmse").unwrap()[0];
        assert!(
            (rmse - rmse_here).abs() < 1e-8,
            "{log}: rmse {rmse} in trials.parquet, {rmse_here} from the CSV files"
        );
        let engine = tr
            .column("engine")
            .unwrap()
            .cast(&DataType::String)
            .unwrap();
        assert_eq!(engine.str().unwrap().get(0), Some("tank"));
        let name = tr
            .column("log")
            .unwrap()
            .str()
            .unwrap()
            .get(0)
            .map(String::from);
        assert_eq!(name, Some(format!("{log}.mcap")));
        let changes = u64_col(&tr, "events").unwrap()[0];
        let last_t = t.iter().cloned().fold(0.0, f64::max);
        let expected = truth[1..]
            .iter()
            .filter(|row| row[0].parse::<u64>().unwrap() <= t0 + (last_t * 1e9).round() as u64)
            .count() as u64;
        assert_eq!(
            changes, expected,
            "{log}: task changes up to t_end = {last_t}"
        );
        // Ten robots: the effort is the changes per robot per second.
        let rate = f64_col(&tr, "switch_rate").unwrap()[0];
        assert_eq!(
            rate,
            expected as f64 / (10.0 * last_t),
            "{log}: switch_rate is the task changes per robot per second"
        );
    }
}

/// Identities of interactions.parquet: switches sum to the task changes, and
/// the exposures sum to ∫ (N² - Σ n_i²) dt computed from the ground truth.
#[test]
fn interaction_statistics_are_consistent_with_the_counts() {
    let tmp = tempfile::tempdir().unwrap();
    let log = LOGS[1];
    let out = replay(tmp.path(), log, &["--radius", "0.5"]);
    let it = read_parquet(&out.join("interactions.parquet")).unwrap();
    let tr = read_parquet(&out.join("trials.parquet")).unwrap();
    let radius = f64_col(&it, "radius_m").unwrap();
    let sw = u64_col(&it, "switches").unwrap();
    let ex = f64_col(&it, "exposure_pair_s").unwrap();
    let enc = u64_col(&it, "encounters").unwrap();
    let inc = u64_col(&it, "switches_in_contact").unwrap();
    let changes = u64_col(&tr, "events").unwrap()[0];
    let mut radii: Vec<f64> = radius.clone();
    radii.sort_by(f64::total_cmp);
    radii.dedup();
    assert_eq!(radii, vec![0.25, 0.5], "the sensing radius and --radius");
    let truth = csv_rows(&fixture(log, "counts.csv"));
    let t_end = f64_col(&read_parquet(&out.join("timeseries.parquet")).unwrap(), "t")
        .unwrap()
        .into_iter()
        .fold(0.0, f64::max);
    let mut integral = 0.0;
    for w in 0..truth.len() {
        let t_a: f64 = truth[w][1].parse().unwrap();
        if t_a > t_end {
            break;
        }
        let t_b = truth
            .get(w + 1)
            .map(|r| r[1].parse::<f64>().unwrap())
            .unwrap_or(f64::INFINITY)
            .min(t_end);
        let c: Vec<f64> = (0..3).map(|i| truth[w][5 + i].parse().unwrap()).collect();
        integral += (100.0 - c.iter().map(|x| x * x).sum::<f64>()) * (t_b - t_a);
    }
    for &r in &radii {
        let rows: Vec<usize> = (0..radius.len()).filter(|&q| radius[q] == r).collect();
        assert_eq!(rows.len(), 6, "ordered pairs of 3 tasks at radius {r}");
        let s: u64 = rows.iter().map(|&q| sw[q]).sum();
        assert_eq!(s, changes, "switches at radius {r} sum to the task changes");
        let e: f64 = rows.iter().map(|&q| ex[q]).sum();
        assert!(
            (e - integral).abs() < 1e-6 * integral,
            "exposure sum {e} vs ∫(N²-Σn²)dt = {integral} (t_s rounded to 1 µs in the CSV)"
        );
        for &q in &rows {
            assert!(inc[q] <= sw[q], "switches in contact exceed switches");
        }
        assert!(
            rows.iter().map(|&q| enc[q]).sum::<u64>() > 0,
            "no encounters at radius {r}"
        );
    }
    // A larger radius sees at least as many switches in contact.
    let at = |r: f64| -> u64 {
        (0..radius.len())
            .filter(|&q| radius[q] == r)
            .map(|q| inc[q])
            .sum()
    };
    assert!(at(0.5) >= at(0.25), "{} < {}", at(0.5), at(0.25));
}

#[test]
fn bad_logs_exit_3_with_the_file_named() {
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture(LOGS[0], "mcap")).unwrap();
    let trunc = tmp.path().join("truncated.mcap");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    let notmcap = tmp.path().join("notes.mcap");
    std::fs::write(&notmcap, b"this is not an MCAP file at all").unwrap();
    for p in [&trunc, &notmcap, &tmp.path().join("missing.mcap")] {
        let a = bin()
            .arg("replay")
            .arg(p)
            .arg("--out")
            .arg(tmp.path().join("out"))
            .assert()
            .code(3);
        let err = String::from_utf8_lossy(&a.get_output().stderr).to_string();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        assert!(err.contains(&name), "stderr names {name}: {err}");
    }
    assert!(
        !tmp.path().join("out").exists(),
        "nothing written for a bad log"
    );
    // The readable prefix of the truncated log, flagged partial: exit 1.
    let a = bin()
        .arg("replay")
        .arg(&trunc)
        .arg("--partial")
        .arg("--out")
        .arg(tmp.path().join("partial"))
        .assert()
        .code(1);
    let err = String::from_utf8_lossy(&a.get_output().stderr).to_string();
    assert!(err.contains("PARTIAL"), "{err}");
    let tr = read_parquet(&tmp.path().join("partial/trials.parquet")).unwrap();
    let partial = tr.column("partial").unwrap().bool().unwrap().get(0);
    assert_eq!(partial, Some(true));
    // Its timeseries is a prefix of the whole log's, ending where the prefix
    // does, and its tracking metrics are null: the grid ran on to t_end with
    // the counts held after the last readable message, and the metrics
    // scored those invented times.
    bin()
        .arg("replay")
        .arg(fixture(LOGS[0], "mcap"))
        .arg("--out")
        .arg(tmp.path().join("whole"))
        .assert()
        .success();
    let series = |d: &str| {
        let ts = read_parquet(&tmp.path().join(d).join("timeseries.parquet")).unwrap();
        let t = f64_col(&ts, "t").unwrap();
        let c: Vec<i64> = ts
            .column("count")
            .unwrap()
            .i64()
            .unwrap()
            .into_no_null_iter()
            .collect();
        (t, c)
    };
    let (tp, cp) = series("partial");
    let (tw, cw) = series("whole");
    assert!(
        !tp.is_empty() && tp.len() < tw.len(),
        "{} of {} rows",
        tp.len(),
        tw.len()
    );
    assert_eq!(&tw[..tp.len()], &tp[..]);
    assert_eq!(&cw[..cp.len()], &cp[..]);
    assert!(tr.column("rmse").unwrap().get(0).unwrap().is_null());
    // An output grid past the end of the log is a usage error.
    bin()
        .arg("replay")
        .arg(fixture(LOGS[0], "mcap"))
        .arg("--set")
        .arg("t_end=500")
        .arg("--out")
        .arg(tmp.path().join("long"))
        .assert()
        .code(2);
}

/// A recorded micro trial replays to the simulation's counts and metrics.
#[test]
fn a_recorded_micro_trial_replays_to_its_own_metrics() {
    // Open loop, the simulation clock at s = 2: the log is on the reference
    // clock, so output time k is at s t_k (it was read at t_k).
    let simulation_clock = SPEC_REC
        .replace(
            "[control]\ngains = { \"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4 }\n",
            "",
        )
        .replace("[model]\n", "compare_clock = \"simulation\"\n[model]\n")
        .replace("[micro]\n", "[micro]\ntime_scale = 2.0\n");
    assert!(simulation_clock.contains("time_scale = 2.0") && !simulation_clock.contains("gains"));
    // A grid: the log of its second cell is scored as that cell.
    let grid = format!("{SPEC_REC}[grid]\n\"micro.sensing_radius\" = [2.0, 3.0]\n");
    // Open loop with the floor off in a small arena: the trials absorb,
    // after which no step wrote a message, and the log ended before t_end
    // (its replay was refused).
    let absorbing = SPEC_REC
        .replace(
            "[control]\ngains = { \"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4 }\n",
            "",
        )
        .replace("counts = [2, 12, 12]", "counts = [1, 2, 2]")
        .replace(
            "lx = 10.0\nly = 10.0",
            "lx = 2.0\nly = 2.0\nfloor = \"off\"",
        );
    assert!(absorbing.contains("floor = \"off\"") && !absorbing.contains("gains"));
    let cases: [(&str, &str, &[&str], u32); 5] = [
        ("as written", SPEC_REC, &[], 0),
        ("absorbing", &absorbing, &[], 0),
        // The sweep's own --set reaches the replay (it was dropped: N did
        // not match the log's).
        (
            "with --set",
            SPEC_REC,
            &["--set", "init.counts=[3, 12, 12]"],
            0,
        ),
        ("simulation clock", &simulation_clock, &[], 0),
        ("grid", &grid, &[], 1),
    ];
    for (name, text, sets, cell) in cases {
        roundtrip(name, text, sets, cell);
    }
}

/// A micro spec recorded by `--record` and replayed in the tests.
const SPEC_REC: &str = r#"
name = "rec"
engine = "micro"
replicates = 3
seed = 4
t_end = 20.0
dt_out = 0.5
[model]
preset = "example1"
[init]
counts = [2, 12, 12]
[control]
gains = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }
[micro]
lx = 10.0
ly = 10.0
estimation = "local"
sensing_radius = 3.0
"#;

/// Sweep `text` with `sets`, record replicates 0-2, replay each log of
/// cell `cell`: the same metrics, final counts and counts on the grid as
/// the sweep's rows.
fn roundtrip(name: &str, text: &str, sets: &[&str], cell: u32) {
    let tmp = tempfile::tempdir().unwrap();
    let spec = common::write(tmp.path(), "rec.toml", text);
    let run = tmp.path().join("run");
    let rec = tmp.path().join("logs");
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&run)
        .arg("--timeseries")
        .arg("--record")
        .arg(&rec)
        .arg("--record-replicates")
        .arg("0-2")
        .args(sets)
        .arg("--quiet")
        .assert()
        .success();
    let sim = read_parquet(&run.join("trials.parquet")).unwrap();
    if name == "absorbing" {
        let absorbed = common::text_column(&sim, "stop_reason")
            .iter()
            .filter(|r| r.as_deref() == Some("absorbing"))
            .count();
        assert!(absorbed > 0, "{name}: no trial absorbed");
    }
    let sim_ts = read_parquet(&run.join("timeseries.parquet")).unwrap();
    let (sim_cell, sim_rep) = (i64s(&sim, "cell_id"), i64s(&sim, "replicate"));
    let (ts_cell, ts_rep) = (i64s(&sim_ts, "cell_id"), i64s(&sim_ts, "replicate"));
    for r in 0..3u32 {
        let log = rec.join(format!("cell{cell}_rep{r}.mcap"));
        let row = (0..sim_cell.len())
            .find(|&q| sim_cell[q] == cell as i64 && sim_rep[q] == r as i64)
            .expect("the sweep's row");
        let out = tmp.path().join(format!("replay{r}"));
        bin()
            .arg("replay")
            .arg(&log)
            .arg("--out")
            .arg(&out)
            .arg("--quiet")
            .assert()
            .success();
        let tr = read_parquet(&out.join("trials.parquet")).unwrap();
        for m in ["rmse", "rmse_late", "mae", "max_abs_err", "rmse_task_0"] {
            let a = f64_col(&sim, m).unwrap()[row];
            let b = f64_col(&tr, m).unwrap()[0];
            assert_eq!(
                a, b,
                "{name}, replicate {r}: {m} simulated {a}, replayed {b}"
            );
        }
        for m in ["final_0", "final_1", "final_2"] {
            let name = sim
                .get_column_names()
                .iter()
                .find(|c| c.starts_with("final_") && c.ends_with(&m[6..]))
                .map(|c| c.to_string())
                .unwrap();
            assert_eq!(i64s(&sim, &name)[row], i64s(&tr, &name)[0], "{name}");
        }
        let ts = read_parquet(&out.join("timeseries.parquet")).unwrap();
        let sim_counts: Vec<i64> = i64s(&sim_ts, "count")
            .into_iter()
            .enumerate()
            .filter(|&(q, _)| ts_cell[q] == cell as i64 && ts_rep[q] == r as i64)
            .map(|(_, c)| c)
            .collect();
        assert_eq!(
            sim_counts,
            i64s(&ts, "count"),
            "{name}, replicate {r}: counts on the grid"
        );
    }
}

#[test]
fn replay_tables_carry_the_same_provenance_as_a_sweep() {
    let tmp = tempfile::tempdir().unwrap();
    let out = replay(tmp.path(), LOGS[0], &["--events"]);
    for t in ["trials", "timeseries", "interactions", "events"] {
        let path = out.join(format!("{t}.parquet"));
        let kv: std::collections::BTreeMap<String, String> = ensemble::output::read_metadata(&path)
            .unwrap()
            .into_iter()
            .collect();
        assert_eq!(kv["ensemble.kind"], "replay", "{t}");
        assert_eq!(kv["ensemble.engine"], "tank", "{t}");
        assert_eq!(kv["ensemble.log.0"], format!("{}.mcap", LOGS[0]), "{t}");
        assert!(kv["ensemble.spec.0"].contains("[model]"), "{t}");
        for k in ["ensemble.version", "ensemble.git_rev", "ensemble.sets"] {
            assert!(kv.contains_key(k), "{t}: {k}");
        }
        // The log's descriptors are its axes.
        if t == "trials" {
            let m: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap())
                    .unwrap();
            assert_eq!(m["kind"], "replay");
            assert_eq!(m["engine"], "tank");
            assert_eq!(m["axes"][0], serde_json::json!(["log"]));
            assert!(m.get("seed").is_none());
        }
        let axes = ensemble::output::schema::recorded_axes(&path)
            .unwrap()
            .unwrap();
        assert_eq!(axes[0], vec!["log".to_string()], "{t}");
        assert!(axes.iter().any(|a| a == &["controller".to_string()]), "{t}");
    }
}

/// The replay's tables have exactly the columns `output::schema` names, so
/// readers that use the schema find them.
#[test]
fn a_replay_without_events_leaves_no_earlier_events_table() {
    // The folder of a replay with --events, replayed into again without:
    // the old events table described another run beside the new tables.
    let tmp = tempfile::tempdir().unwrap();
    let out = replay(tmp.path(), LOGS[0], &["--events"]);
    assert!(out.join("events.parquet").is_file());
    let again = replay(tmp.path(), LOGS[0], &[]);
    assert_eq!(again, out);
    assert!(!out.join("events.parquet").exists());
    assert!(out.join("trials.parquet").is_file());
}

#[test]
fn replay_columns_are_the_ones_the_schema_names() {
    use ensemble::output::schema;
    let tmp = tempfile::tempdir().unwrap();
    let out = replay(tmp.path(), LOGS[0], &["--events"]);
    let names = |t: &str| -> Vec<String> {
        read_parquet(&out.join(t))
            .unwrap()
            .get_column_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    assert_eq!(
        names(schema::files::INTERACTIONS),
        schema::interactions::ALL
    );
    let ev = names(schema::files::EVENTS);
    assert_eq!(ev[..5], schema::events::LEADING);
    let m = ev.len() - 5;
    assert!(m >= 2, "{ev:?}");
    let counts: Vec<String> = (0..m).map(schema::events::count).collect();
    assert_eq!(ev[5..], counts[..]);
    let tr = names(schema::files::TRIALS);
    let engine = tr.iter().position(|c| c == schema::trials::ENGINE).unwrap();
    assert_eq!(
        tr[..engine + 1],
        [
            schema::trials::CELL_ID,
            schema::trials::REPLICATE,
            schema::trials::SEED,
            schema::trials::ENGINE
        ]
    );
    assert_eq!(
        tr[engine + 1..engine + 1 + schema::replay::DESCRIPTORS.len()],
        schema::replay::DESCRIPTORS
    );
    assert_eq!(
        tr[engine + 1 + schema::replay::DESCRIPTORS.len()],
        schema::trials::RMSE
    );
}

#[test]
fn merge_refuses_a_replays_folder() {
    // It said "already merged and complete: 0 trials", exit 0.
    let dir = tempfile::tempdir().unwrap();
    let out = replay(dir.path(), LOGS[0], &[]);
    bin()
        .arg("merge")
        .arg(&out)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("ensemble replay"));
}

#[test]
fn a_refused_recording_leaves_no_folder() {
    // An SSA cell cannot be recorded as a tank log: exit 2, and the
    // recording's folder (which it created first) is not left empty.
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec_ssa");
    bin()
        .args(["sweep", &common::spec("ssa1c"), "--quiet", "--out"])
        .arg(tmp.path().join("run"))
        .arg("--record")
        .arg(&rec)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("engine"));
    assert!(!rec.exists(), "{} was left behind", rec.display());
}

/// Two logs whose events files would collide are refused before anything is
/// written: the refusal came after the tables, which then sat beside the
/// earlier replay's manifest (and its events were deleted).
#[test]
fn a_refused_replay_leaves_the_folder_as_it_was() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    bin()
        .arg("replay")
        .arg(fixture(LOGS[1], "mcap"))
        .arg("--events")
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let before: Vec<(String, Vec<u8>)> = [
        "trials.parquet",
        "timeseries.parquet",
        "events.parquet",
        "manifest.json",
    ]
    .iter()
    .map(|f| (f.to_string(), std::fs::read(out.join(f)).unwrap()))
    .collect();
    let mut copies = Vec::new();
    for d in ["d1", "d2"] {
        let p = tmp.path().join(d).join("run.mcap");
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::copy(fixture(LOGS[0], "mcap"), &p).unwrap();
        copies.push(p);
    }
    bin()
        .arg("replay")
        .args(&copies)
        .arg("--events")
        .arg("--out")
        .arg(&out)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("share the file stem `run`"));
    for (f, bytes) in before {
        assert!(std::fs::read(out.join(&f)).unwrap() == bytes, "{f} changed");
    }
}
