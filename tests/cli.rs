//! The real CLI on tiny specs: exit codes, error messages, determinism across
//! threads and shards, resume after kill -9, table contents.

use crate::common;

use common::{bin, write, SMALL};
use ensemble::output::{f64_col, read_parquet, u64_col};
use polars::prelude::*;
use predicates::prelude::*;
use std::path::Path;

/// A table without its timing columns.
fn without_timing(path: &Path) -> DataFrame {
    let df = read_parquet(path).unwrap();
    let keep: Vec<PlSmallStr> = df
        .get_column_names()
        .into_iter()
        .filter(|n| !n.starts_with("wall_s"))
        .cloned()
        .collect();
    df.select(keep).unwrap()
}

fn assert_same_tables(a: &Path, b: &Path) {
    for t in ["trials.parquet", "summary.parquet"] {
        let x = without_timing(&a.join(t));
        let y = without_timing(&b.join(t));
        assert!(
            x.equals_missing(&y),
            "{t} differs between {} and {}:\n{x}\n{y}",
            a.display(),
            b.display()
        );
    }
    if a.join("timeseries.parquet").exists() {
        let x = read_parquet(&a.join("timeseries.parquet")).unwrap();
        let y = read_parquet(&b.join("timeseries.parquet")).unwrap();
        assert!(x.equals_missing(&y), "timeseries differs");
    }
}

#[test]
fn analyze_json_has_the_documented_fields() {
    let out = bin()
        .args(["analyze", "example1", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["interior"], true);
    assert_eq!(v["classification"], "center");
    let eq = v["equilibrium"].as_array().unwrap();
    assert!((eq[0].as_f64().unwrap() - 4.0 / 59.0).abs() < 1e-12);
    assert_eq!(v["eigenvalues"]["simplex"].as_array().unwrap().len(), 2);
    assert_eq!(v["eigenvalues"]["full"].as_array().unwrap().len(), 3);
    assert_eq!(v["eigenvalues"]["transverse"].as_array().unwrap().len(), 2);
    assert!(v["mean_fitness"].is_number());
    let out = bin()
        .args([
            "analyze",
            "--payoff",
            "[[0,1,-0.5],[0,0,1],[1,0,0]]",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn analyze_scan_reports_the_hopf_point_and_refuses_bad_scans() {
    let out = bin()
        .args([
            "analyze",
            "example2",
            "--scan",
            "exploration.epsilon=0:0.004:9",
            "--cycle-time",
            "2000",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let scans = v["scans"].as_array().unwrap();
    assert_eq!(scans.len(), 2, "replicator and pairwise mean field");
    let hopf = scans[0]["hopf"].as_array().unwrap();
    assert_eq!(hopf.len(), 1);
    assert!(
        (hopf[0].as_f64().unwrap() - 3.0 * 0.01 / 16.0).abs() < 1e-6,
        "{hopf:?}"
    );
    assert!(scans[1]["hopf"].as_array().unwrap().is_empty());
    assert_eq!(scans[0]["points"].as_array().unwrap().len(), 9);
    // The pairwise mean field at epsilon = 0 has a line of equilibria and
    // closed orbits around it: periodic, but no limit cycle (it said one).
    let p0 = &scans[1]["points"][0];
    assert_eq!(p0["classification"], "non-isolated", "{p0}");
    assert_eq!(p0["limit_cycle"], false, "{p0}");
    // The analysis with exploration names how it found the equilibrium.
    let out = bin()
        .args(["analyze", "example1", "--epsilon", "0.05", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["exploration"]["method"]
        .as_str()
        .unwrap()
        .starts_with("continuation"));
    for (args, what) in [
        (vec!["--scan", "model.params.mu=0:1:3"], "cannot scan"),
        (
            vec!["--scan", "exploration.epsilon=0.004:0:3"],
            "FROM must be below TO",
        ),
        (vec!["--scan", "exploration.epsilon=0:1"], "FROM:TO:COUNT"),
        (vec!["--scan", "exploration.epsilon=0:1:1"], "COUNT"),
        (
            vec!["--scan", "exploration.q=0:0.5:3", "--epsilon", "0.1"],
            "",
        ),
        (vec!["--epsilon", "-1"], "model.exploration.epsilon"),
    ] {
        let mut a = vec!["analyze", "example2"];
        a.extend(&args);
        let out = bin().args(&a).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        if what.is_empty() {
            // q scans the Eigen form whatever the model's own exploration.
            assert!(out.status.success(), "{args:?}: {err}");
            continue;
        }
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(what), "{args:?}: `{err}` does not say {what}");
    }
}

#[test]
fn ode_writes_columns_and_rejects_bad_y0() {
    let out = bin()
        .args([
            "ode",
            "example2",
            "--y0",
            "0.1,0.2,0.4,0.3",
            "--t-end",
            "1",
            "--dt-out",
            "0.5",
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "t,y_0,y_1,y_2,y_3");
    assert_eq!(lines.len(), 4);
    bin()
        .args(["ode", "example1", "--y0", "0.5,0.5,0.5"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--y0").and(predicate::str::contains("sum to")));
    bin()
        .args(["ode", "example1", "--y0", "0.5,0.5"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("3 tasks"));
    bin()
        .args(["ode", "example1", "--y0", "1.5,-0.5,0"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("non-negative"));
    // The last row is t_end: a spacing that does not divide it is refused
    // (the output stopped at 0.9 of 1).
    bin()
        .args(["ode", "example1", "--t-end", "1", "--dt-out", "0.3"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "--t-end 1 is not a multiple of --dt-out 0.3",
        ));
    bin()
        .args(["analyze", "--payoff", "[[0,1],[1]]"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("not square"));
    bin()
        .args(["analyze", "--payoff", "[[0,1,0],[1,0,0],[0,0,0]]"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("not connected"));
    bin()
        .args(["analyze", "example1", "--param", "k99=1"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("model.params.k99"));
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("y.parquet");
    bin()
        .args([
            "ode",
            "example1",
            "--mean-field",
            "pairwise",
            "--format",
            "parquet",
            "--out",
        ])
        .arg(&p)
        .assert()
        .success();
    let df = read_parquet(&p).unwrap();
    assert_eq!(df.width(), 4);
    assert_eq!(df.height(), 1001);
}

#[test]
fn simulate_accepts_a_general_network() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "growth.toml",
        "engine = \"ssa\"\nt_end = 50.0\ndt_out = 1.0\n[network]\nspecies = [\"X\"]\ninitial = { X = 100 }\n[[network.reaction]]\nreactants = { X = 1 }\nproducts = { X = 2 }\nrate = 0.01\n",
    );
    let out = dir.path().join("out");
    bin()
        .arg("simulate")
        .arg(&spec)
        .args(["--replicates", "200", "--out"])
        .arg(&out)
        .assert()
        .success()
        .stdout(predicate::str::contains("mean final counts"));
    let trials = read_parquet(&out.join("trials.parquet")).unwrap();
    assert_eq!(trials.height(), 200);
    let fin = f64_col(&trials, "final_X").unwrap();
    let mean = fin.iter().sum::<f64>() / 200.0;
    let sd = (fin.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 199.0).sqrt();
    // Yule process: E[X(50)] = 100 e^{0.5}.
    let want = 100.0 * 0.5f64.exp();
    assert!(
        (mean - want).abs() < 4.5 * sd / 200f64.sqrt(),
        "mean {mean} want {want} sd {sd}"
    );
    let ts = read_parquet(&out.join("timeseries.parquet")).unwrap();
    assert_eq!(ts.height(), 200 * 51);
}

#[test]
fn bad_specs_are_named_and_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let cases: Vec<(&str, String, &str)> = vec![
        ("unknown", SMALL.replace("seed = 5", "seed = 5\nsed = 3"), "unknown field `sed`"),
        ("unknown_nested", SMALL.replace("gain_units", "gain_unit"), "control"),
        ("empty_grid", SMALL.replace("\"control.method\" = [\"extrande\", \"frozen\"]", "\"control.method\" = []"), "grid.control.method"),
        ("wrong_type", SMALL.replace("t_end = 20.0", "t_end = \"long\""), "t_end"),
        ("zero_reps", SMALL.replace("replicates = 7", "replicates = 0"), "replicates"),
        ("bad_enum", SMALL.replace("[\"extrande\", \"frozen\"]", "[\"extrande\", \"frozzen\"]"), "frozzen"),
        ("non_edge_gain", SMALL.replace("\"10\" = 0.03", "\"01\" = 0.03"), "control.gains.01"),
        ("overflowing_gain", SMALL.replace("\"10\" = 0.03", "\"10\" = 1e308"), "control.gains.10: N = 42 times the per-pair gain 1e308 overflows"),
        ("negative_rate", "[network]\nspecies = [\"X\"]\n[[network.reaction]]\nreactants = { X = 1 }\nrate = -1.0\n".into(), "network.reaction[0].rate"),
        ("unknown_species", "[network]\nspecies = [\"X\"]\n[[network.reaction]]\nreactants = { Y = 1 }\nrate = 1.0\n".into(), "unknown species `Y`"),
        ("order4", "[network]\nspecies = [\"X\"]\n[[network.reaction]]\nreactants = { X = 4 }\nrate = 1.0\n".into(), "order 4"),
        ("no_species", "[network]\nspecies = []\n".into(), "no species"),
        ("dup_tasks", SMALL.replace("preset = \"example1\"", "preset = \"example1\"\ntasks = [\"a\", \"a\", \"b\"]"), "distinct"),
        ("sweep_key_axis", SMALL.replace("[grid]", "[grid]\nseed = [1, 2]"), "grid.seed"),
        ("two_spellings", SMALL.replace("\"10\" = 0.03", "\"10\" = 0.03, \"1,0\" = 0.02"), "also given"),
        ("repeated_value", SMALL.replace("[\"extrande\", \"frozen\"]", "[\"extrande\", \"extrande\"]"), "appears twice"),
        ("rate_on_controlled", SMALL.replace("[control]", "[ssa]\nrates = \"explicit\"\npair_rates = { \"10\" = 0.1 }\n[control]"), "controlled"),
        ("clock", SMALL.replace("[control]", "compare_clock = \"simulation\"\n[control]").replace("[model]", "compare_clock = \"simulation\"\n[model]").replace("compare_clock = \"simulation\"\n[control]", "[ssa]\ntime_scale = 0.5\n[control]"), "compare_clock"),
        ("late", SMALL.replace("seed = 5", "seed = 5\nlate_from = 99.0"), "late_from"),
        ("empty_table_axis", SMALL.replace("[grid]", "[grid]\n\"init.N\" = {}"), "grid.init.N: a range table needs exactly one of"),
        ("rounded_too_far", SMALL.replace("[grid]", "[grid]\n\"init.N\" = { linspace = [1.0, 1e19, 2], round = true }"), "grid.init.N.linspace: with round = true the value 10000000000000000000"),
        ("zero_rates", "replicates = 2\nt_end = 2.0\ndt_out = 1.0\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 20, 20]\n[ssa]\nrates = \"explicit\"\npair_rates = { \"10\" = 0.0, \"12\" = 0.0, \"20\" = 0.0, \"21\" = 0.0 }\n".into(), "ssa.pair_rates: the implied time scale N c / |K| is 0"),
        ("network_micro", "engine = \"micro\"\n[network]\nspecies = [\"X\"]\ninitial = { X = 10 }\n[[network.reaction]]\nreactants = { X = 1 }\nrate = 1.0\n".into(), "engine: a [network] runs on the SSA"),
        ("network_empty_species", "[network]\nspecies = [\"X\", \" \"]\ninitial = { X = 10 }\n[[network.reaction]]\nreactants = { X = 1 }\nrate = 1.0\n".into(), "network.species: species 2 has an empty name"),
        ("network_reference", "reference = { kind = \"table\", path = \"nope.csv\" }\n[network]\nspecies = [\"X\"]\ninitial = { X = 10 }\n[[network.reaction]]\nreactants = { X = 1 }\nrate = 1.0\n".into(), "reference: [reference] applies to task models"),
    ];
    for (name, text, needle) in cases {
        let spec = write(dir.path(), &format!("{name}.toml"), &text);
        let out = dir.path().join(format!("out_{name}"));
        bin()
            .arg("sweep")
            .arg(&spec)
            .arg("--out")
            .arg(&out)
            .assert()
            .code(2)
            .stderr(
                predicate::str::contains(needle)
                    .and(predicate::str::contains(format!("{name}.toml"))),
            );
        assert!(!out.exists(), "{name}: output folder was created");
    }
    // An unwritable --out: exit 3, no tables.
    let spec = write(dir.path(), "ok.toml", SMALL);
    let blocker = write(dir.path(), "file", "x");
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(blocker.join("sub"))
        .assert()
        .code(3)
        .stderr(predicate::str::contains("file/sub"));
}

#[test]
fn threads_do_not_change_the_tables() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let a = dir.path().join("t1");
    let b = dir.path().join("t2");
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--threads", "1", "--timeseries", "--out"])
        .arg(&a)
        .assert()
        .success();
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--threads", "2", "--timeseries", "--out"])
        .arg(&b)
        .assert()
        .success();
    assert_same_tables(&a, &b);
    let t = read_parquet(&a.join("trials.parquet")).unwrap();
    assert_eq!(t.height(), 28);
    // Rerunning into a finished folder is refused without --resume and a no-op with it.
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&a)
        .arg("--timeseries")
        .assert()
        .code(2)
        .stderr(predicate::str::contains("already holds"));
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&a)
        .arg("--timeseries")
        .arg("--resume")
        .assert()
        .success();
}

#[test]
fn rmse_recomputed_from_timeseries_matches() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let a = dir.path().join("o");
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--timeseries", "--out"])
        .arg(&a)
        .assert()
        .success();
    let t = read_parquet(&a.join("trials.parquet")).unwrap();
    let ts = read_parquet(&a.join("timeseries.parquet")).unwrap();
    let (cell, rep, frac, rf) = (
        u64_col(&ts, "cell_id").unwrap(),
        u64_col(&ts, "replicate").unwrap(),
        f64_col(&ts, "fraction").unwrap(),
        f64_col(&ts, "ystar").unwrap(),
    );
    let mut sums = std::collections::BTreeMap::<(u64, u64), (f64, u64)>::new();
    for q in 0..ts.height() {
        let e = sums.entry((cell[q], rep[q])).or_default();
        e.0 += (frac[q] - rf[q]).powi(2);
        e.1 += 1;
    }
    let (tc, tr, rmse) = (
        u64_col(&t, "cell_id").unwrap(),
        u64_col(&t, "replicate").unwrap(),
        f64_col(&t, "rmse").unwrap(),
    );
    assert_eq!(sums.len(), t.height());
    for q in 0..t.height() {
        let (s, n) = sums[&(tc[q], tr[q])];
        let r = (s / n as f64).sqrt();
        assert!(
            (r - rmse[q]).abs() < 1e-12,
            "trial ({}, {}): {r} vs {}",
            tc[q],
            tr[q],
            rmse[q]
        );
    }
}

#[test]
fn shards_merge_into_the_unsharded_tables() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let whole = dir.path().join("whole");
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--timeseries", "--out"])
        .arg(&whole)
        .assert()
        .success();
    let sharded = dir.path().join("sharded");
    for i in 0..3 {
        bin()
            .arg("sweep")
            .arg(&spec)
            .args(["--timeseries", "--shard", &format!("{i}/3"), "--out"])
            .arg(&sharded)
            .arg("--resume")
            .assert()
            .success();
        if i < 2 {
            // Merging before every shard is done names the missing part.
            bin()
                .arg("merge")
                .arg(&sharded)
                .assert()
                .code(3)
                .stderr(predicate::str::contains("missing part"));
        }
    }
    // Rerunning a finished shard does nothing.
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--timeseries", "--shard", "1/3", "--resume", "--out"])
        .arg(&sharded)
        .assert()
        .success()
        .stderr(predicate::str::contains("0 trials run"));
    bin().arg("merge").arg(&sharded).assert().success();
    assert_same_tables(&whole, &sharded);
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--shard", "3/3"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--shard"));
}

#[test]
fn kill_9_then_resume_gives_the_same_tables() {
    let dir = tempfile::tempdir().unwrap();
    // Enough trials for several part files (4096 trials each).
    let text = SMALL
        .replace("replicates = 7", "replicates = 6000")
        .replace("t_end = 20.0", "t_end = 10.0");
    let spec = write(dir.path(), "big.toml", &text);
    let whole = dir.path().join("whole");
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&whole)
        .assert()
        .success();
    let cut = dir.path().join("cut");
    let exe = assert_cmd::cargo::cargo_bin("ensemble");
    let mut child = std::process::Command::new(&exe)
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&cut)
        .arg("--threads")
        .arg("1")
        .spawn()
        .unwrap();
    let first = cut.join(".parts").join("b0000000.s0of1.trials.parquet");
    let t0 = std::time::Instant::now();
    while !first.exists() && t0.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(first.exists(), "no part was written before the kill");
    assert!(
        !cut.join("manifest.json").exists(),
        "the run finished before it could be killed; make the test sweep larger"
    );
    let tmp_files = |d: &Path| -> Vec<String> {
        std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".tmp"))
            .collect()
    };
    // The killed run was streaming its final tables into a temporary file.
    assert!(!tmp_files(&cut).is_empty(), "{:?}", tmp_files(&cut));
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&cut)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--resume"));
    bin()
        .arg("sweep")
        .arg(&spec)
        .arg("--out")
        .arg(&cut)
        .arg("--resume")
        .assert()
        .success();
    assert_same_tables(&whole, &cut);
    // The resume removed the killed run's temporary files.
    assert_eq!(tmp_files(&cut), Vec::<String>::new());
}

#[test]
fn tables_carry_their_provenance() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--quiet", "--timeseries", "--out"])
        .arg(&out)
        .assert()
        .success();
    for t in ["trials", "summary", "timeseries"] {
        let kv = ensemble::output::read_metadata(&out.join(format!("{t}.parquet"))).unwrap();
        let keys: Vec<&str> = kv.iter().map(|(k, _)| k.as_str()).collect();
        for want in [
            "ensemble.spec",
            "ensemble.spec_sha256",
            "ensemble.git_rev",
            "ensemble.seed",
            "ensemble.kind",
            "ensemble.engine",
        ] {
            assert!(keys.contains(&want), "{t}: {keys:?}");
        }
        // The grid axes, one array of keys per axis, in column order.
        let axes = ensemble::output::schema::recorded_axes(&out.join(format!("{t}.parquet")))
            .unwrap()
            .unwrap();
        assert_eq!(
            axes,
            vec![
                vec!["control.method".to_string()],
                vec!["init.counts".to_string()]
            ],
            "{t}"
        );
    }
    // The manifest carries the same provenance.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["kind"], "sweep");
    assert_eq!(m["engine"], "ssa");
    assert_eq!(
        m["axes"],
        serde_json::json!([["control.method"], ["init.counts"]])
    );
    assert_eq!(m["seed"], 5);
    assert!(m["spec"].as_str().unwrap().contains("name = \"small\""));
    // They are the axis columns `check` and `plot` find.
    let df = read_parquet(&out.join("trials.parquet")).unwrap();
    let names: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(
        ensemble::output::schema::table_axes(&out.join("trials.parquet"), &names, false).unwrap(),
        ensemble::output::schema::inferred_trial_axes(&names)
    );
}

#[test]
fn recorded_axes_that_are_not_columns_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    common::sweep(&spec, &out, &["--quiet"]).assert().success();
    // The same trials with metadata naming an axis the table lacks.
    let mut df = read_parquet(&out.join("trials.parquet")).unwrap();
    let meta = ensemble::output::TableMeta {
        pairs: vec![(
            ensemble::output::schema::AXES_KEY.into(),
            r#"[["control.method"], ["control.h"]]"#.into(),
        )],
    };
    let bad = dir.path().join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    ensemble::output::write_parquet(&bad.join("trials.parquet"), &mut df, Some(&meta)).unwrap();
    bin()
        .args(["check", "--baseline"])
        .arg(&out)
        .arg("--candidate")
        .arg(&bad)
        .assert()
        .code(3)
        .stderr(
            predicate::str::contains("ensemble.axes").and(predicate::str::contains("control.h")),
        );
}

/// Needs python3 with duckdb and pyarrow (`pip install duckdb pyarrow`);
/// `.ci/run` installs them and runs it with `cargo test --test main -- --ignored cli::`.
#[test]
#[ignore = "needs python3 with duckdb and pyarrow: cargo test --test main -- --ignored cli::"]
fn tables_open_in_python() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--timeseries", "--out"])
        .arg(&out)
        .assert()
        .success();
    let script = format!(
        "import duckdb\nc = duckdb.connect()\nd = '{}'\n\
         n = c.sql(f\"select count(*) from '{{d}}/trials.parquet'\").fetchall()[0][0]\n\
         assert n == 28, n\n\
         r = c.sql(f\"select \\\"control.method\\\", avg(rmse) from '{{d}}/trials.parquet' group by 1 order by 1\").fetchall()\n\
         assert [x[0] for x in r] == ['extrande', 'frozen'], r\n\
         s = c.sql(f\"select n, rmse_mean, p_extinct_ci95_hi from '{{d}}/summary.parquet'\").fetchall()\n\
         assert len(s) == 4 and all(x[0] == 7 for x in s), s\n\
         m = c.sql(f\"select count(*) from '{{d}}/timeseries.parquet' where task = 2\").fetchall()[0][0]\n\
         assert m == 28 * 41, m\n\
         kv = dict(c.sql(f\"select key::varchar, value::varchar from parquet_kv_metadata('{{d}}/trials.parquet')\").fetchall())\n\
         assert 'ensemble.spec_sha256' in kv and 'ensemble.git_rev' in kv, kv.keys()\n\
         import pyarrow.parquet as pq\n\
         for t in ['trials', 'summary', 'timeseries']:\n\
         \x20   md = pq.read_table(f'{{d}}/{{t}}.parquet').schema.metadata\n\
         \x20   assert md is not None and b'ensemble.spec_sha256' in md and b'ensemble.git_rev' in md, (t, md and list(md))\n\
         \x20   assert pq.read_schema(f'{{d}}/{{t}}.parquet').metadata[b'ensemble.seed'] == b'5', t\n\
         import pandas\n\
         assert len(pandas.read_parquet(f'{{d}}/trials.parquet')) == 28\n\
         print('python ok')\n",
        out.display()
    );
    let o = std::process::Command::new("python3")
        .args(["-c", &script])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "python check failed: {}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn tables_have_the_columns_the_schema_names() {
    use ensemble::output::schema::{inferred_trial_axes, summary, timeseries, trials};
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    common::sweep(&spec, &out, &["--quiet", "--timeseries"])
        .assert()
        .success();
    let names = |t: &str| -> Vec<String> {
        read_parquet(&out.join(format!("{t}.parquet")))
            .unwrap()
            .get_column_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let t = names("trials");
    assert_eq!(
        t[..4],
        [
            trials::CELL_ID,
            trials::REPLICATE,
            trials::SEED,
            trials::ENGINE
        ]
    );
    let axes = inferred_trial_axes(&t);
    assert_eq!(axes, ["control.method", "init.counts"]);
    assert_eq!(t[4 + axes.len()..8 + axes.len()], trials::TRACKING);
    for c in [trials::BLOCKED_EVENTS, trials::EXTINCT, trials::STOP_REASON] {
        assert!(t.iter().any(|n| n == c), "{c} in {t:?}");
    }
    assert!(t.last().unwrap().starts_with(trials::FINAL_PREFIX), "{t:?}");
    let ts = names("timeseries");
    assert_eq!(
        ts,
        [
            trials::CELL_ID,
            trials::REPLICATE,
            timeseries::T,
            timeseries::TASK,
            timeseries::COUNT,
            timeseries::FRACTION,
            timeseries::YSTAR
        ]
    );
    let s = names("summary");
    assert_eq!(s[0], trials::CELL_ID);
    assert_eq!(s[3..5], [summary::N, summary::N_FAILED]);
}

#[test]
fn a_set_that_a_grid_axis_overrides_is_refused() {
    // `--set control.method=frozen` on a spec whose grid has control.method
    // ran both methods, exit 0: the axis replaced the override in every
    // cell. So did a table holding an axis key, or a key under an axis.
    let dir = tempfile::tempdir().unwrap();
    let smoke = common::spec("smoke");
    let default = common::spec("default");
    for (spec, set, axis) in [
        (&smoke, "control.method=frozen", "control.method"),
        (
            &smoke,
            r#"control={gains={"10"=0.03,"12"=0.003,"20"=0.0225,"21"=0.006},method="frozen"}"#,
            "control.method",
        ),
        (&default, "control.gains.10=1.0", "control.gains.10"),
        (&default, r#"control.gains={"10"=1.0}"#, "control.gains.10"),
    ] {
        bin()
            .args(["sweep", spec, "--quiet", "--set", set, "--out"])
            .arg(dir.path().join("x"))
            .assert()
            .code(2)
            .stderr(predicate::str::contains(format!("`{axis}` is a grid axis")));
    }
    // The axis itself, set to one value, runs that value only.
    let out = dir.path().join("frozen");
    bin()
        .args([
            "sweep",
            &smoke,
            "--quiet",
            "--set",
            r#"grid.control.method=["frozen"]"#,
            "--out",
        ])
        .arg(&out)
        .assert()
        .success();
    let df = ensemble::output::read_parquet(&out.join("summary.parquet")).unwrap();
    let methods = common::text_column(&df, "control.method");
    assert!(
        methods.iter().all(|m| m.as_deref() == Some("frozen")),
        "{methods:?}"
    );
    // A key beside the axes is still an override.
    bin()
        .args([
            "sweep",
            &smoke,
            "--quiet",
            "--replicates",
            "2",
            "--set",
            "control.lookahead=0.5",
            "--out",
        ])
        .arg(dir.path().join("ok"))
        .assert()
        .success();
}

#[test]
fn first_hour_messages_say_what_happened() {
    // A mistyped preset was "No such file or directory", exit 3.
    bin()
        .args(["analyze", "example3"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "neither a preset (example1, example2) nor a file",
        ));
    // `simulate` of trials that all failed printed "mean -0.00000 over 0
    // trials" and no word of the failures.
    let dir = tempfile::tempdir().unwrap();
    bin()
        .args([
            "simulate",
            &common::spec("ssa1c"),
            "--set",
            "max_events=50",
            "--out",
        ])
        .arg(dir.path().join("s"))
        .assert()
        .code(1)
        .stdout(
            predicate::str::contains("failed trials: 5 of 5")
                .and(predicate::str::contains("no trial finished")),
        );
}
