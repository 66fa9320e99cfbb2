//! `ensemble check` and `ensemble baseline`: power against real regressions,
//! exactness, and (slow, ignored) the false-alarm rate under reseeding.

use crate::common;

use common::{bin, spec};
use ensemble::check::{compare, CheckOptions};
use predicates::prelude::*;
use std::path::Path;

fn sweep(spec: &str, out: &Path, extra: &[&str]) {
    bin()
        .args(["sweep", spec, "--quiet", "--out"])
        .arg(out)
        .args(extra)
        .assert()
        .success();
}

#[test]
fn halved_gains_and_frozen_rates_are_caught() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    let ssa1c = spec("ssa1c");
    bin()
        .args([
            "baseline",
            &ssa1c,
            "--name",
            "ssa1c",
            "--replicates",
            "100",
            "--dir",
        ])
        .arg(&base)
        .assert()
        .success();
    let b = base.join("ssa1c");
    // Halved gains, new seeds.
    let half = dir.path().join("half");
    sweep(
        &ssa1c,
        &half,
        &[
            "--replicates",
            "100",
            "--seed",
            "77",
            "--set",
            "control.gains.10=0.015",
            "--set",
            "control.gains.12=0.0015",
            "--set",
            "control.gains.20=0.01125",
            "--set",
            "control.gains.21=0.003",
        ],
    );
    bin()
        .args(["check", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&half)
        .assert()
        .code(1)
        .stdout(predicate::str::contains("moved"));
    // The paper's frozen rates, new seeds.
    let frozen = dir.path().join("frozen");
    sweep(
        &ssa1c,
        &frozen,
        &[
            "--replicates",
            "100",
            "--seed",
            "78",
            "--set",
            "control.method=\"frozen\"",
        ],
    );
    bin()
        .args(["check", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&frozen)
        .assert()
        .code(1);
    // The same process with other seeds passes.
    let again = dir.path().join("again");
    sweep(&ssa1c, &again, &["--replicates", "100", "--seed", "79"]);
    bin()
        .args(["check", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&again)
        .assert()
        .success()
        .stdout(predicate::str::contains("no cell moved"));
}

#[test]
fn exact_passes_on_a_rerun_and_fails_when_one_seed_changes() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("b");
    let smoke = spec("smoke");
    bin()
        .args(["baseline", &smoke, "--name", "smoke", "--dir"])
        .arg(&base)
        .assert()
        .success();
    // An existing baseline is not replaced without --force.
    bin()
        .args(["baseline", &smoke, "--name", "smoke", "--dir"])
        .arg(&base)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--force"));
    let b = base.join("smoke");
    let rerun = dir.path().join("rerun");
    sweep(&smoke, &rerun, &[]);
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&rerun)
        .assert()
        .success();
    // Change one trial's seed in a copy of the trials table.
    let one = dir.path().join("one");
    std::fs::create_dir_all(&one).unwrap();
    let mut df = ensemble::output::read_parquet(&rerun.join("trials.parquet")).unwrap();
    let mut seeds = ensemble::output::u64_col(&df, "seed").unwrap();
    seeds[3] ^= 1;
    {
        df.replace("seed", polars::prelude::Column::new("seed".into(), seeds))
            .unwrap();
    }
    ensemble::output::write_parquet(&one.join("trials.parquet"), &mut df, None).unwrap();
    std::fs::copy(rerun.join("summary.parquet"), one.join("summary.parquet")).unwrap();
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&one)
        .assert()
        .code(1)
        .stdout(predicate::str::contains(
            "column seed differs first at row 3",
        ));
    // And with another master seed everything differs, but statistically nothing moved.
    let other = dir.path().join("other");
    sweep(&smoke, &other, &["--seed", "4242"]);
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&other)
        .assert()
        .code(1);
    bin()
        .args(["check", "--baseline"])
        .arg(&b)
        .arg("--candidate")
        .arg(&other)
        .assert()
        .success();
}

#[test]
fn mismatched_grids_and_metrics_are_usage_errors() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a");
    let c = dir.path().join("c");
    sweep(&spec("smoke"), &a, &[]);
    sweep(&spec("ssa1c"), &c, &["--replicates", "3"]);
    bin()
        .args(["check", "--baseline"])
        .arg(&a)
        .arg("--candidate")
        .arg(&c)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("differ"));
    bin()
        .args(["check", "--metrics", "nope", "--baseline"])
        .arg(&a)
        .arg("--candidate")
        .arg(&a)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--metrics nope"));
    // One trial per cell (as in a replay): no test can run, which is an
    // error, not a pass.
    let one = dir.path().join("one");
    sweep(&spec("smoke"), &one, &["--replicates", "1"]);
    bin()
        .args(["check", "--baseline"])
        .arg(&one)
        .arg("--candidate")
        .arg(&one)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("no test could be run")
                .and(predicate::str::contains("--exact")),
        );
    bin()
        .args(["check", "--baseline"])
        .arg(dir.path().join("missing"))
        .arg("--candidate")
        .arg(&a)
        .assert()
        .code(3);
}

/// The false-alarm rate: 100 reseeded candidates of the smoke baseline at
/// alpha = 0.01 must fail at most 3 times. Slow: `just false-alarms`.
#[test]
#[ignore]
fn false_alarms_under_reseeding() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("b");
    let smoke = spec("smoke");
    bin()
        .args(["baseline", &smoke, "--name", "smoke", "--dir"])
        .arg(&base)
        .assert()
        .success();
    let b = base.join("smoke");
    let opts = CheckOptions {
        alpha: 0.01,
        metrics: Vec::new(),
        ks: false,
    };
    let mut fails = 0;
    for k in 0..100u64 {
        let c = dir.path().join(format!("c{k}"));
        sweep(&smoke, &c, &["--seed", &(1000 + k).to_string()]);
        let r = compare(&b, &c, &opts).unwrap();
        if r.regressions().next().is_some() {
            fails += 1;
        }
        std::fs::remove_dir_all(&c).unwrap();
    }
    eprintln!("false alarms: {fails} of 100 reseeded candidates at alpha = 0.01");
    assert!(
        fails <= 3,
        "{fails} of 100 reseeded candidates failed (expected about 1 or fewer)"
    );
}

/// A candidate whose trials fail is a regression, though the values its
/// remaining trials leave pass: SSA1c with an event budget a little below
/// its mean (about 324 events), so that most trials stop early with no
/// tracking metrics. Its missing values are tested as counts.
#[test]
fn failed_trials_are_caught() {
    let dir = tempfile::tempdir().unwrap();
    let ssa1c = spec("ssa1c");
    let base = dir.path().join("base");
    sweep(&ssa1c, &base, &["--replicates", "60", "--seed", "81"]);
    let short = dir.path().join("short");
    // Exit 1: some trials failed (their rows are written).
    bin()
        .args([
            "sweep",
            &ssa1c,
            "--quiet",
            "--replicates",
            "60",
            "--seed",
            "82",
        ])
        .args(["--set", "max_events=320", "--out"])
        .arg(&short)
        .assert()
        .code(1);
    let metric = format!("rmse{}", ensemble::check::MISSING_SUFFIX);
    assert_one_rejected(&base, &short, &metric, 0.3);
}

/// The check of `cand` against `base` (default metrics) has one row of
/// `metric`, rejected, at 0 in the baseline and above `above` in the
/// candidate; and `ensemble check` exits 1 naming it.
fn assert_one_rejected(base: &Path, cand: &Path, metric: &str, above: f64) {
    let opts = CheckOptions {
        alpha: 0.01,
        metrics: Vec::new(),
        ks: false,
    };
    let report = compare(base, cand, &opts).unwrap();
    let rows: Vec<_> = report.tests.iter().filter(|t| t.metric == metric).collect();
    assert_eq!(rows.len(), 1, "{:?}", report.tests);
    let t = rows[0];
    assert!(
        t.rejected && t.baseline == 0.0 && t.candidate > above,
        "{metric}: {} against {}, p = {}",
        t.baseline,
        t.candidate,
        t.p
    );
    bin()
        .args(["check", "--baseline"])
        .arg(base)
        .arg("--candidate")
        .arg(cand)
        .assert()
        .code(1)
        .stdout(predicate::str::contains(metric));
}

#[test]
fn failed_trials_of_a_network_are_caught() {
    // A network's default metrics are its final counts, finite in a trial
    // stopped early: before, a candidate whose every trial stopped at
    // max_events passed (its `_missing` rows never appeared). The `failed`
    // row tests the failed trials themselves.
    let dir = tempfile::tempdir().unwrap();
    let bd = spec("dsmts_001_01");
    let base = dir.path().join("base");
    sweep(&bd, &base, &["--replicates", "60"]);
    let cut = dir.path().join("cut");
    bin()
        .args(["sweep", &bd, "--quiet", "--replicates", "60", "--seed", "8"])
        .args(["--set", "max_events=50", "--out"])
        .arg(&cut)
        .assert()
        .code(1);
    assert_one_rejected(&base, &cut, ensemble::check::FAILED_METRIC, 0.9);
}

#[test]
fn a_column_only_one_table_has_is_an_error() {
    // The baseline says every trial went extinct; a candidate without the
    // `extinct` column says nothing, and passed. Now it is a usage error
    // naming the column, as is --ks where no table has rmse.
    let dir = tempfile::tempdir().unwrap();
    let smoke = spec("smoke");
    let base = dir.path().join("base");
    sweep(&smoke, &base, &["--replicates", "10"]);
    let cand = dir.path().join("cand");
    std::fs::create_dir_all(&cand).unwrap();
    let mut df = ensemble::output::read_parquet(&base.join("trials.parquet")).unwrap();
    let _ = df.drop_in_place("extinct").unwrap();
    ensemble::output::write_parquet(&cand.join("trials.parquet"), &mut df, None).unwrap();
    for (b, c) in [(&base, &cand), (&cand, &base)] {
        bin()
            .args(["check", "--baseline"])
            .arg(b)
            .arg("--candidate")
            .arg(c)
            .assert()
            .code(2)
            .stderr(predicate::str::contains("`extinct`"));
    }
    let net = dir.path().join("net");
    sweep(&spec("dsmts_001_01"), &net, &["--replicates", "10"]);
    bin()
        .args(["check", "--ks", "--baseline"])
        .arg(&net)
        .arg("--candidate")
        .arg(&net)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--ks").and(predicate::str::contains("rmse")));
}

#[test]
fn a_regression_exits_1_when_nobody_reads_the_report() {
    // The report goes to a pipe whose reader is gone before the first
    // line: a broken pipe used to end the command with exit 0, so `check |
    // head` passed a regression.
    let dir = tempfile::tempdir().unwrap();
    let smoke = spec("smoke");
    let (base, half) = (dir.path().join("base"), dir.path().join("half"));
    sweep(&smoke, &base, &[]);
    sweep(
        &smoke,
        &half,
        &[
            "--seed",
            "999",
            "--set",
            r#"control.gains={"10"=0.015,"12"=0.0015,"20"=0.01125,"21"=0.003}"#,
        ],
    );
    for extra in [&[][..], &["--exact"][..]] {
        let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("ensemble"))
            .args(["check", "--baseline"])
            .arg(&base)
            .arg("--candidate")
            .arg(&half)
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        assert_eq!(
            o.status.code(),
            Some(1),
            "check {extra:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
fn a_candidate_without_values_has_moved_and_two_failed_tables_compare_nothing() {
    // At 5 trials a cell, a candidate whose every trial failed passed:
    // Fisher's test of its missing values cannot reach the corrected level.
    // Its cells now move (test `absent`). Two tables whose every trial
    // failed compare no metric: exit 2, not a pass on their counts.
    let dir = tempfile::tempdir().unwrap();
    let ssa1c = spec("ssa1c");
    let base = dir.path().join("base");
    sweep(&ssa1c, &base, &[]);
    let failing = |out: &Path, seed: &str| {
        bin()
            .args([
                "sweep",
                &ssa1c,
                "--quiet",
                "--seed",
                seed,
                "--set",
                "max_events=50",
                "--out",
            ])
            .arg(out)
            .assert()
            .code(1);
    };
    let (f1, f2) = (dir.path().join("f1"), dir.path().join("f2"));
    failing(&f1, "3");
    failing(&f2, "4");
    bin()
        .args(["check", "--baseline"])
        .arg(&base)
        .arg("--candidate")
        .arg(&f1)
        .assert()
        .code(1)
        .stdout(predicate::str::contains("absent"));
    bin()
        .args(["check", "--baseline"])
        .arg(&f1)
        .arg("--candidate")
        .arg(&f2)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("no test could be run"));
    // A metric null by design in trials that finished is not `absent`:
    // without a floor, seed 1 has 2 extinction times in a cell where seed 12
    // has none, by chance (p = 0.49 on the counts).
    let smoke = spec("smoke");
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    for (out, seed) in [(&a, "1"), (&b, "12")] {
        sweep(
            &smoke,
            out,
            &["--seed", seed, "--set", r#"ssa.floor="off""#],
        );
    }
    bin()
        .args(["check", "--metrics", "rmse,t_extinct", "--baseline"])
        .arg(&a)
        .arg("--candidate")
        .arg(&b)
        .assert()
        .success()
        .stdout(predicate::str::contains("absent").not());
}
