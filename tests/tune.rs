//! `ensemble tune` against an exhaustive grid, and its contracts: the same
//! request gives the same evaluations (whatever the threads, and after a
//! kill -9 and --resume), and bad requests exit 2 naming what is wrong.

use crate::common;

use common::{bin, write};
use ensemble::output::{f64_col, read_parquet};
use std::path::Path;

/// Example 1 under feedback at N = 204, 40 replicates to t = 20: two of the
/// four gains are tuned (ODE units), starting from a corner of the box where
/// the gains are too small to track.
const PROBLEM: &str = r#"name = "tune_problem"
engine = "ssa"
replicates = 40
seed = 7
t_end = 20.0
dt_out = 0.5
late_from = 5.0
[model]
preset = "example1"
[init]
counts = [4, 100, 100]
[ssa]
network = "pairwise"
[control]
gains = { "10" = 0.5, "12" = 0.306, "20" = 0.5, "21" = 0.612 }
gain_units = "ode"
method = "extrande"
"#;

/// The objective: late RMSE plus 0.7 x switch rate, which has its optimum
/// inside the box (more gain tracks better and switches more).
const WEIGHT: f64 = 0.7;
const PARAMS: [&str; 2] = ["control.gains.10=0.5:20.5", "control.gains.20=0.5:20.5"];

fn tune_args<'a>(spec: &'a Path, out: &'a Path, extra: &[&'a str]) -> Vec<String> {
    let mut a: Vec<String> = vec!["tune".into(), spec.display().to_string()];
    for p in PARAMS {
        a.push("--param".into());
        a.push(p.into());
    }
    a.extend(
        ["--effort-weight", "0.7", "--quiet", "--out"]
            .iter()
            .map(|s| s.to_string()),
    );
    a.push(out.display().to_string());
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

/// Mean and SE.
fn mean_se(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

/// The score of every trial of a sweep's trials table.
fn scores(dir: &Path) -> Vec<f64> {
    let t = read_parquet(&dir.join("trials.parquet")).unwrap();
    let (rl, sr) = (
        f64_col(&t, "rmse_late").unwrap(),
        f64_col(&t, "switch_rate").unwrap(),
    );
    rl.iter().zip(&sr).map(|(a, b)| a + WEIGHT * b).collect()
}

/// Per cell of a grid sweep's trials table: the gains, and the mean and SE
/// of the score.
fn cell_scores(dir: &Path) -> Vec<(f64, f64, f64, f64)> {
    let t = read_parquet(&dir.join("trials.parquet")).unwrap();
    let (g10, g20) = (
        f64_col(&t, "control.gains.10").unwrap(),
        f64_col(&t, "control.gains.20").unwrap(),
    );
    let s = scores(dir);
    let mut cells: Vec<((f64, f64), Vec<f64>)> = Vec::new();
    for q in 0..g10.len() {
        match cells.iter_mut().find(|c| c.0 == (g10[q], g20[q])) {
            Some(c) => c.1.push(s[q]),
            None => cells.push(((g10[q], g20[q]), vec![s[q]])),
        }
    }
    cells
        .into_iter()
        .map(|((a, b), v)| {
            let (m, se) = mean_se(&v);
            (a, b, m, se)
        })
        .collect()
}

fn manifest(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("manifest.json")).unwrap()).unwrap()
}

/// The exhaustive 21 x 21 grid of the two gains against three tunes of at
/// most 110 evaluations (a quarter of the grid). The grid's best cell is
/// scored again on fresh seeds (its grid mean is the least of 441 noisy
/// means, biased low); each tune's best, confirmed on its own fresh seeds,
/// must lie within that cell's 95% interval or below it.
#[test]
fn tune_reaches_the_grid_optimum_with_a_quarter_of_the_cells() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "problem.toml", PROBLEM);
    let axis: Vec<String> = (0..21).map(|q| format!("{:.1}", 0.5 + q as f64)).collect();
    let grid = format!(
        "grid={{\"control.gains.10\"=[{0}],\"control.gains.20\"=[{0}]}}",
        axis.join(",")
    );
    let g = dir.path().join("grid");
    common::sweep(&spec, &g, &["--quiet", "--set", &grid])
        .assert()
        .success();
    let cells = cell_scores(&g);
    assert_eq!(cells.len(), 441);
    let best = cells
        .iter()
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .copied()
        .unwrap();
    // The grid's optimum, scored on fresh seeds.
    let fresh = dir.path().join("fresh");
    common::sweep(
        &spec,
        &fresh,
        &[
            "--quiet",
            "--seed",
            "99",
            "--set",
            &format!("control.gains.10={:?}", best.0),
            "--set",
            &format!("control.gains.20={:?}", best.1),
        ],
    )
    .assert()
    .success();
    let (m, se) = mean_se(&scores(&fresh));
    let upper = m + ensemble::stats::t_quantile(0.975, 39.0) * se;
    for seed in ["1", "2", "3"] {
        let out = dir.path().join(format!("tune{seed}"));
        let o = bin()
            .args(tune_args(&spec, &out, &["--budget", "110", "--seed", seed]))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let man = manifest(&out);
        let evals = man["evaluations"].as_u64().unwrap();
        assert!(evals <= 110, "seed {seed}: {evals} evaluations");
        assert_eq!(
            read_parquet(&out.join("evaluations.parquet"))
                .unwrap()
                .height() as u64,
            evals
        );
        let confirmed = man["confirmation"]["best_score_mean"].as_f64().unwrap();
        let cse = man["confirmation"]["best_score_se"].as_f64().unwrap();
        assert!(
            confirmed <= upper,
            "seed {seed}: tune's best {:?} scores {confirmed:.5} (SE {cse:.1e}) on fresh seeds, above the grid optimum ({}, {}): {m:.5} +- {se:.1e} on fresh seeds (grid mean {:.5}), upper end {upper:.5}; {evals} evaluations",
            man["best"]["params"],
            best.0,
            best.1,
            best.2
        );
        eprintln!(
            "seed {seed}: {evals} evaluations, best {} confirmed {confirmed:.5} (SE {cse:.1e}); grid optimum ({}, {}) {m:.5} +- {se:.1e} on fresh seeds, upper {upper:.5} (grid mean {:.5})",
            man["best"]["params"], best.0, best.1, best.2
        );
        // The confirmation's paired difference: the best beats the corner.
        let hi = man["confirmation"]["difference_ci95"][1].as_f64().unwrap();
        assert!(hi < 0.0, "seed {seed}: best - start interval ends at {hi}");
    }
}

/// Same request, same evaluations: with 1 or 2 threads, and after the run is
/// killed (SIGKILL) and resumed.
#[test]
fn tune_is_reproducible_across_threads_and_a_kill() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "problem.toml", PROBLEM);
    let run = |name: &str, extra: &[&str]| {
        let out = dir.path().join(name);
        let o = bin().args(tune_args(&spec, &out, extra)).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        out
    };
    let bytes = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
    let a = run("a", &["--budget", "24", "--threads", "1"]);
    let b = run("b", &["--budget", "24", "--threads", "2"]);
    for f in ["evaluations.parquet", "trials.parquet", "best.toml"] {
        assert!(bytes(&a, f) == bytes(&b, f), "{f}: 1 and 2 threads differ");
    }
    // Killed once some evaluations are written, then resumed.
    let c = dir.path().join("c");
    // 400 replicates per candidate: long enough to be killed halfway.
    let slow = ["--budget", "24", "--threads", "1", "--replicates", "400"];
    let a = run("a400", &slow);
    let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("ensemble"))
        .args(tune_args(&spec, &c, &slow))
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let rows = read_parquet(&c.join("evaluations.parquet")).map_or(0, |d| d.height());
        if rows >= 3 || t0.elapsed().as_secs() > 60 {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let rows = read_parquet(&c.join("evaluations.parquet"))
        .unwrap()
        .height();
    assert!(
        manifest(&c)["complete"] == serde_json::json!(false) && (3..24).contains(&rows),
        "the kill came after the run ended ({rows} evaluations written)"
    );
    // Without --resume the folder is refused.
    let o = bin().args(tune_args(&spec, &c, &slow)).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--resume"));
    let c = run(
        "c",
        &[
            "--budget",
            "24",
            "--replicates",
            "400",
            "--threads",
            "2",
            "--resume",
        ],
    );
    for f in ["evaluations.parquet", "trials.parquet", "best.toml"] {
        assert!(bytes(&a, f) == bytes(&c, f), "{f}: the resumed run differs");
    }
    // A resumed request must be the same request.
    let o = bin()
        .args(tune_args(
            &spec,
            &c,
            &["--budget", "25", "--replicates", "400", "--resume"],
        ))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("different request"));
}

#[test]
fn bad_tune_requests_exit_2_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "problem.toml", PROBLEM);
    let s = spec.display().to_string();
    let cases: [(&[&str], &str); 11] = [
        (&["--param", "control.gains.10=-1:1"], "lower end"),
        (&["--param", "control.gainz.10=0:1"], "gainz"),
        (&["--param", "control.gains.10=1:1"], "empty range"),
        (&["--param", "control.gains.10=2:1"], "empty range"),
        (&["--param", "control.method=0:1"], "control.method"),
        (
            &["--param", "control.gains.10=0:1", "--budget", "0"],
            "--budget",
        ),
        (&["--param", "control.gains.10=0:x"], "not a finite number"),
        // The starting simplex of one parameter is two points.
        (
            &["--param", "control.gains.10=0:1", "--budget", "1"],
            "--budget: must be at least 2 evaluations",
        ),
        (
            &[
                "--param",
                "control.gains.10=0:1",
                "--set",
                "grid={\"control.gains.10\" = [0.5]}",
            ],
            "is also the grid axis `control.gains.10`",
        ),
        (
            &[
                "--param",
                "control.gains.10=0:1",
                "--pareto",
                "3",
                "--effort-weight=-5",
            ],
            "--effort-weight",
        ),
        (
            &["--param", "control.gains.10=0:1", "--objective", "rmse_lat"],
            "rmse_late",
        ),
    ];
    for (args, needle) in cases {
        let out = dir.path().join("out");
        let o = bin()
            .arg("tune")
            .arg(&s)
            .args(args)
            .arg("--out")
            .arg(&out)
            .arg("--quiet")
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{needle}` not in: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            !out.join("evaluations.parquet").exists(),
            "{args:?} wrote a table"
        );
    }
}

/// `--pareto 4` with weights 0 to 0.7: as the weight grows, the bests
/// switch less and track worse, within the SEs of their fresh-seed scores;
/// `plot --kind tune` draws the front.
#[test]
fn a_pareto_front_trades_tracking_for_effort() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "problem.toml", PROBLEM);
    let out = dir.path().join("front");
    let o = bin()
        .args(tune_args(&spec, &out, &["--pareto", "4", "--budget", "40"]))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = read_parquet(&out.join("front.parquet")).unwrap();
    let w = f64_col(&f, "weight").unwrap();
    let (om, os) = (
        f64_col(&f, "objective_mean").unwrap(),
        f64_col(&f, "objective_se").unwrap(),
    );
    let (em, es) = (
        f64_col(&f, "effort_mean").unwrap(),
        f64_col(&f, "effort_se").unwrap(),
    );
    for (q, &x) in w.iter().enumerate() {
        assert!((x - 0.7 * q as f64 / 3.0).abs() < 1e-15, "weights {w:?}");
    }
    assert_eq!(w[3], 0.7, "the last weight is --effort-weight");
    for q in 1..w.len() {
        let (se_e, se_o) = (es[q].hypot(es[q - 1]), os[q].hypot(os[q - 1]));
        assert!(
            em[q] <= em[q - 1] + 3.0 * se_e,
            "weight {} switches more than weight {}: {:.5} against {:.5} (SE of the difference {se_e:.1e})",
            w[q], w[q - 1], em[q], em[q - 1]
        );
        assert!(
            om[q] >= om[q - 1] - 3.0 * se_o,
            "weight {} tracks better than weight {}: {:.5} against {:.5} (SE of the difference {se_o:.1e})",
            w[q], w[q - 1], om[q], om[q - 1]
        );
    }
    // The ends differ by far more than the noise.
    assert!(
        em[0] - em[3] > 5.0 * es[0].hypot(es[3]),
        "effort {em:?} (SE {es:?})"
    );
    let fig = ensemble::plot::tune::tune(&out).unwrap();
    assert_eq!(fig.series_named("front").unwrap().points.len(), 4);
    let path = ensemble::plot::tune::tune(&out.join("w1")).unwrap();
    assert!(path.series_named("best").is_some() && path.series_named("start").is_some());
}

/// The micro engine tunes as the SSA does: a one-cell micro spec (the smoke
/// sweep's grid set to one value), a short search, its tables.
#[test]
fn tune_runs_the_micro_engine() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("micro");
    let o = bin()
        .args([
            "tune",
            &common::spec("smoke_micro"),
            "--param",
            "control.gains.10=0.5:10",
            "--set",
            "grid={}",
            "--set",
            "t_end=5.0",
            "--replicates",
            "4",
            "--budget",
            "3",
            "--quiet",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ev = read_parquet(&out.join("evaluations.parquet")).unwrap();
    assert_eq!(ev.height(), 3);
    let score = f64_col(&ev, "score_mean").unwrap();
    assert!(score.iter().all(|s| s.is_finite() && *s > 0.0), "{score:?}");
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(best.contains("engine = \"micro\""), "{best}");
}

#[test]
fn failed_candidates_score_infinity_and_the_search_goes_on() {
    // max_events = 30 fails every trial: each candidate scores +infinity
    // (inside the box 0 x inf made it NaN, and the simplex aborted with
    // "Reached unreachable point"), and the confirmation reports the failed
    // trials instead of a difference over the seeds where both finished.
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "failing.toml",
        &PROBLEM.replace("late_from = 5.0", "late_from = 5.0\nmax_events = 30"),
    );
    let out = dir.path().join("out");
    let o = bin()
        .args(tune_args(
            &spec,
            &out,
            &["--budget", "8", "--replicates", "4"],
        ))
        .output()
        .unwrap();
    // Exit 1, as a sweep whose trials failed, and no best.toml: it exited 0
    // and wrote the search's first point as the best, with score inf.
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no candidate finished all of its trials"),
        "{err}"
    );
    assert!(!out.join("best.toml").exists());
    let m = manifest(&out);
    let c = &m["confirmation"];
    assert_eq!(c["start_failed"], 4, "{c}");
    assert!(
        c["difference_mean"].is_null() && c["difference_se"].is_null(),
        "{c}"
    );
    let ev = read_parquet(&out.join("evaluations.parquet")).unwrap();
    let score = f64_col(&ev, "score_mean").unwrap();
    assert!(
        score.len() >= 3 && score.iter().all(|s| *s == f64::INFINITY),
        "{score:?}"
    );
}

#[test]
fn best_toml_runs_from_its_own_folder_with_the_specs_reference_file() {
    // A reference table named relative to the spec's folder: best.toml, in
    // the tune's folder, kept the relative path, and `ensemble sweep
    // best.toml` could not read the table.
    let dir = tempfile::tempdir().unwrap();
    let specs = dir.path().join("specs");
    std::fs::create_dir_all(specs.join("data")).unwrap();
    std::fs::write(
        specs.join("data/plan.csv"),
        "t,y_0,y_1,y_2\n0,0.1,0.5,0.4\n4,0.1,0.3,0.6\n",
    )
    .unwrap();
    let spec = write(
        &specs,
        "tabled.toml",
        &format!(
            "{}[reference]\nkind = \"table\"\npath = \"data/plan.csv\"\n",
            small_problem()
        ),
    );
    let out = dir.path().join("elsewhere/tune");
    bin()
        .args(tune_args(&spec, &out, &["--budget", "3"]))
        .assert()
        .success();
    let best = std::fs::read_to_string(out.join("best.toml")).unwrap();
    assert!(!best.contains("\"data/plan.csv\""), "{best}");
    bin()
        .args(["sweep", "--quiet", "--replicates", "2", "--out"])
        .arg(dir.path().join("rerun"))
        .arg(out.join("best.toml"))
        .assert()
        .success();
}

/// [`PROBLEM`] cut down to 4 replicates to t = 4, for the tests of a
/// tune's bookkeeping.
fn small_problem() -> String {
    PROBLEM
        .replace("replicates = 40", "replicates = 4")
        .replace("t_end = 20.0", "t_end = 4.0")
        .replace("late_from = 5.0", "late_from = 2.0")
}

/// A tune and the other commands never write one folder. The tune holds the
/// folder's `.lock` (a held lock refuses it, naming the holder). A sweep, a
/// `--force` sweep and a replay refuse a tune's folder and leave it whole
/// (before, `--force` deleted the tune's tables and a sweep wrote its own
/// beside them); a tune and a replay refuse a sweep's folder.
#[test]
fn a_tune_and_a_sweep_never_share_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "p.toml", &small_problem());
    let small = ["--budget", "3", "--replicates", "4", "--threads", "1"];
    let tuned = dir.path().join("tuned");
    bin()
        .args(tune_args(&spec, &tuned, &small))
        .assert()
        .success();
    let tune_files = ["evaluations.parquet", "best.toml", "manifest.json"];
    let bytes = |d: &Path| -> Vec<Vec<u8>> {
        tune_files
            .iter()
            .map(|f| std::fs::read(d.join(f)).unwrap())
            .collect()
    };
    let before = bytes(&tuned);
    let log =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/tank/ex1_centralized_s101.mcap");
    let refused = |args: Vec<String>, want: &str| {
        let out = bin().args(&args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: the error says {want}: {err}");
    };
    let s = |v: &[&str]| v.iter().map(|a| a.to_string()).collect::<Vec<String>>();
    let (spec_s, tuned_s) = (spec.display().to_string(), tuned.display().to_string());
    let log_s = log.display().to_string();
    refused(
        s(&["sweep", &spec_s, "--out", &tuned_s, "--quiet"]),
        "holds the results of `ensemble tune`",
    );
    refused(
        s(&["sweep", &spec_s, "--out", &tuned_s, "--force", "--quiet"]),
        "holds the results of `ensemble tune`: --force replaces only a sweep's results",
    );
    refused(
        s(&["replay", &log_s, "--out", &tuned_s, "--quiet"]),
        "holds the results of `ensemble tune`",
    );
    assert_eq!(bytes(&tuned), before, "the tune's folder is whole");
    // A sweep's folder, finished: neither a tune nor a replay writes there.
    let swept = dir.path().join("swept");
    common::sweep(&spec, &swept, &["--quiet"])
        .assert()
        .success();
    refused(
        tune_args(&spec, &swept, &small),
        "holds the results of `ensemble sweep`",
    );
    let swept_s = swept.display().to_string();
    refused(
        s(&["replay", &log_s, "--out", &swept_s, "--quiet"]),
        "holds the results of `ensemble sweep`",
    );
    assert!(!swept.join("evaluations.parquet").exists());
    // A folder whose lock another run holds.
    let busy = dir.path().join("busy");
    let _held = ensemble::lock::acquire(
        &busy,
        ensemble::lock::LOCK_FILE,
        ensemble::lock::Mode::Exclusive,
    )
    .unwrap();
    refused(
        tune_args(&spec, &busy, &small),
        &format!("pid {}", std::process::id()),
    );
}

/// With `--log-scale` the first evaluation is the spec's own value, bit for
/// bit: 0.03 in [0.003, 0.031] comes back from its logarithm as
/// 0.029999999999999995, which ran before as the "start" beside a
/// confirmation at 0.03. The request the manifest keeps for `--resume`
/// names the build.
#[test]
fn a_log_scale_tune_starts_at_the_specs_value() {
    let dir = tempfile::tempdir().unwrap();
    let text = small_problem().replace("\"10\" = 0.5", "\"10\" = 0.03");
    let spec = write(dir.path(), "p.toml", &text);
    let out = dir.path().join("log");
    let args = [
        "tune",
        spec.to_str().unwrap(),
        "--param",
        "control.gains.10=0.003:0.031",
        "--log-scale",
        "--budget",
        "2",
        "--replicates",
        "4",
        "--threads",
        "1",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    let o = bin().args(args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ev = read_parquet(&out.join("evaluations.parquet")).unwrap();
    let first = f64_col(&ev, "control.gains.10").unwrap()[0];
    assert_eq!(
        first.to_bits(),
        0.03f64.to_bits(),
        "the start ran at {first:?}"
    );
    let man = manifest(&out);
    assert_eq!(
        man["start"]["params"]["control.gains.10"].as_f64(),
        Some(0.03),
        "{}",
        man["start"]
    );
    for key in ["version", "git_rev", "source_hash"] {
        assert!(
            man["request"][key].is_string(),
            "the request names the build's {key}: {}",
            man["request"]
        );
    }
}
