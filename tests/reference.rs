//! References from data and feedback laws (MODEL.md §12): tables and
//! formulas as Y*(t), the saturated law, their checks and their provenance.

use crate::common::{bin, resolve, spec, stop_reasons, sweep, text_column, write};
use ensemble::engine::StopReason;
use ensemble::model::ode::{
    solve_closed_loop, solve_closed_loop_law, solve_replicator, ClosedLoop, Tolerances, Trajectory,
};
use ensemble::plan::{recorder, CellPlan, EnginePlan, Scratch};
use ensemble::rng::{trial_rng, trial_seed};
use predicates::prelude::*;
use std::path::Path;

/// The shipped tide schedule (time in seconds).
fn tide_csv() -> String {
    format!(
        "{}/sweeps/data/tide_schedule.csv",
        env!("CARGO_MANIFEST_DIR")
    )
}

/// The tide table's data rows: time (s), tide (m), Y*_0, Y*_1, Y*_2.
fn tide_rows() -> Vec<Vec<f64>> {
    std::fs::read_to_string(tide_csv())
        .unwrap()
        .lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect()
}

/// Example 1's replicator Y*(t) at `dt` on [0, 100], as a CSV table with
/// every value written exactly (shortest round-trip form).
fn replicator_csv(dir: &Path, dt: f64) -> std::path::PathBuf {
    let k = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
    let tr = solve_replicator(&k, 3, &[0.2, 0.2, 0.6], 100.0, Tolerances::default()).unwrap();
    let n = (100.0 / dt).round() as usize + 1;
    let mut text = String::from("t,0,1,2\n");
    let mut y = [0.0; 3];
    for q in 0..n {
        let t = q as f64 * dt;
        tr.eval(t, &mut y);
        text.push_str(&format!("{t},{},{},{}\n", y[0], y[1], y[2]));
    }
    write(dir, "replicator.csv", &text)
}

/// `ensemble check`: the candidate's cells have not moved from the
/// baseline's (the statistical gate).
fn gate_passes(baseline: &Path, candidate: &Path) {
    bin()
        .args(["check", "--baseline"])
        .arg(baseline)
        .arg("--candidate")
        .arg(candidate)
        .assert()
        .success()
        .stdout(predicate::str::contains("no cell moved"));
}

/// `ensemble check --exact`: the two folders' tables are identical.
fn identical(baseline: &Path, candidate: &Path) {
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(baseline)
        .arg("--candidate")
        .arg(candidate)
        .assert()
        .success();
}

/// The controller of a cell's task SSA.
fn control(plan: &CellPlan) -> &ensemble::engine::task::Control {
    match &plan.engine {
        EnginePlan::Task(ssa) => ssa.control().expect("a controlled cell"),
        _ => panic!("a task SSA"),
    }
}

/// SSA1c's gains in ODE units at fleet size `n` (G = N alpha).
fn ssa1c_gains(n: f64) -> Vec<f64> {
    let mut g = vec![0.0; 9];
    for (i, j, a) in [(1, 0, 0.03), (1, 2, 0.003), (2, 0, 0.0225), (2, 1, 0.006)] {
        g[i * 3 + j] = n * a;
    }
    g
}

#[test]
fn a_table_of_the_replicator_is_the_replicator() {
    // MODEL.md §12.1: Y*(t) tabulated at dt = 0.01 and read back as a linear
    // table drives the controlled mean-field ODE to within 1e-5 of the one
    // driven by the replicator itself.
    let dir = tempfile::tempdir().unwrap();
    let csv = replicator_csv(dir.path(), 0.01);
    let text = std::fs::read_to_string(spec("ssa1c")).unwrap();
    let sw = resolve(
        &text,
        &[
            "reference.kind=\"table\"",
            &format!("reference.path=\"{}\"", csv.display()),
        ],
    );
    let plan = &sw.cells[0].plan;
    let table = &control(plan).reference;
    assert!(table.knots().is_some());
    let k = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
    let rep = solve_replicator(&k, 3, &[0.2, 0.2, 0.6], 100.0, Tolerances::default()).unwrap();
    let g = ssa1c_gains(102.0);
    let y0 = [2.0 / 102.0, 50.0 / 102.0, 50.0 / 102.0];
    let tol = Tolerances {
        rtol: 1e-10,
        atol: 1e-12,
    };
    let mut worst: f64 = 0.0;
    for kind in [ClosedLoop::PairwiseMeanField, ClosedLoop::Replicator] {
        let run =
            |r: &Trajectory| solve_closed_loop(kind, &[0.0; 9], &g, 3, r, &y0, 100.0, tol).unwrap();
        let (a, b) = (run(&rep), run(table));
        let (mut ya, mut yb) = ([0.0; 3], [0.0; 3]);
        for q in 0..=1000 {
            let t = q as f64 * 0.1;
            a.eval(t, &mut ya);
            b.eval(t, &mut yb);
            for i in 0..3 {
                worst = worst.max((ya[i] - yb[i]).abs());
            }
        }
    }
    assert!(worst < 1e-5, "closed loops differ by {worst:e}");

    // The controlled SSA with the table passes the statistical gate against
    // the replicator-reference run (300 replicates each; thinning draws
    // differently, so the streams differ).
    let a = dir.path().join("replicator");
    let b = dir.path().join("table");
    sweep(spec("ssa1c"), &a, &["--replicates", "300", "--quiet"])
        .assert()
        .success();
    sweep(
        spec("ssa1c"),
        &b,
        &[
            "--replicates",
            "300",
            "--quiet",
            "--set",
            "reference.kind=\"table\"",
            "--set",
            &format!("reference.path=\"{}\"", csv.display()),
        ],
    )
    .assert()
    .success();
    gate_passes(&a, &b);
}

/// The ensemble mean of `runs` trials and its standard error, per output
/// time and task.
fn ensemble_stats(plan: &CellPlan, runs: u64, master: u64) -> (Vec<f64>, Vec<f64>) {
    let m = plan.n_species();
    let k1 = plan.t_grid.len();
    let n = plan.n_total as f64;
    let (mut s1, mut s2) = (vec![0.0; k1 * m], vec![0.0; k1 * m]);
    let mut sc = Scratch::default();
    for r in 0..runs {
        let mut rng = trial_rng(trial_seed(master, "reference", r));
        let out = plan.run(&mut rng, &mut sc);
        assert_eq!(out.stop, StopReason::TEnd);
        for (q, &c) in recorder(&sc).counts[..k1 * m].iter().enumerate() {
            let y = c as f64 / n;
            s1[q] += y;
            s2[q] += y * y;
        }
    }
    let rf = runs as f64;
    let mean: Vec<f64> = s1.iter().map(|s| s / rf).collect();
    let se = s2
        .iter()
        .zip(&mean)
        .map(|(s, mu)| ((s / rf - mu * mu) * rf / (rf - 1.0)).max(0.0).sqrt() / rf.sqrt())
        .collect();
    (mean, se)
}

#[test]
fn every_reference_kind_and_law_tracks_its_own_mean_field_at_n_1020() {
    // MODEL.md §6.4's validation, for each reference kind and law: SSA1c's
    // per-pair gains at N = 1020, n0 = [20, 500, 500], 50 runs, output every
    // 0.5; the ensemble mean against the controlled pairwise mean-field ODE
    // with the same reference and law. Every point within 4.5 SE (the SE
    // floored at 1e-3, the O(1/N) size of the mean field's own error).
    // The saturated law runs with Fig. 3a's gains in ODE units (weaker than
    // N alpha at N = 1020), so that it clips for long stretches. Under the
    // tide formula its mean field's own error at N = 1020 is larger (the
    // clip is a kink in the drift): measured 4.7e-3 RMSE, 4.5 SE at 100 runs,
    // against 5.0e-4 and 1.4 SE at N = 10200, so that case runs at N = 10200.
    // The saturated triadic network tracks the saturated controlled
    // replicator (measured: max 2.8 SE; its ensemble mean differs from the
    // unsaturated law's by 0.0125 at t = 32, about 12 SE, so the clip is seen).
    let tide = tide_csv();
    let tide_sets = [
        "reference.kind=\"table\"".to_string(),
        format!("reference.path=\"{tide}\""),
        "reference.time_column=\"time_s\"".into(),
        "reference.time_scale=0.000277777777777777777778".into(),
    ];
    let formula = [
        "reference.kind=\"expression\"".to_string(),
        "reference.formulas=[\"0.1\", \"0.45 + 0.3*sin(2*pi*t/12.42)\", \"0.45 - 0.3*sin(2*pi*t/12.42)\"]".into(),
    ];
    let saturated = [
        "control.law=\"saturated\"".to_string(),
        "control.k_max=0.5".into(),
        "control.gain_units=\"ode\"".into(),
        "control.gains={\"10\" = 3.06, \"12\" = 0.306, \"20\" = 2.295, \"21\" = 0.612}".into(),
    ];
    let mut step = tide_sets.to_vec();
    step.push("reference.interpolation=\"step\"".into());
    let mut sat_formula = formula.to_vec();
    sat_formula.extend(saturated.iter().cloned());
    let mut sat_triadic = saturated.to_vec();
    sat_triadic.push("ssa.network=\"triadic\"".into());
    let cases: Vec<(&str, Vec<String>, f64)> = vec![
        ("table, linear", tide_sets.to_vec(), 1020.0),
        ("table, step", step, 1020.0),
        ("expression", formula.to_vec(), 1020.0),
        ("replicator, saturated", saturated.to_vec(), 1020.0),
        ("expression, saturated", sat_formula, 10200.0),
        ("triadic, saturated", sat_triadic, 1020.0),
    ];
    let text = std::fs::read_to_string(spec("ssa1c")).unwrap();
    for (name, extra, n) in &cases {
        let n0 = [n / 51.0, n * 25.0 / 51.0, n * 25.0 / 51.0];
        let mut sets = vec![
            format!("init.counts=[{},{},{}]", n0[0], n0[1], n0[2]),
            "dt_out=0.5".into(),
            "t_end=50.0".into(),
        ];
        sets.extend(extra.iter().cloned());
        let sets: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
        let sw = resolve(&text, &sets);
        let plan = &sw.cells[0].plan;
        let ctl = control(plan);
        let runs: u64 = std::env::var("RUNS")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(50);
        let (mean, se) = ensemble_stats(plan, runs, 17);
        let y0 = n0.map(|c| c / n);
        let g = if extra.iter().any(|s| s.contains("gain_units")) {
            ssa1c_gains(102.0)
        } else {
            ssa1c_gains(*n)
        };
        // The triadic network's mean field is the controlled replicator.
        let kind = if extra.iter().any(|s| s.contains("triadic")) {
            ClosedLoop::Replicator
        } else {
            ClosedLoop::PairwiseMeanField
        };
        let mf = solve_closed_loop_law(
            kind,
            &[0.0; 9],
            &g,
            &ctl.k_max,
            3,
            &ctl.reference,
            &y0,
            50.0,
            Tolerances::default(),
        )
        .unwrap();
        let mut y = [0.0; 3];
        let (mut zmax, mut at) = (0.0f64, (0.0, 0));
        let mut sum_sq = 0.0;
        for (k, &t) in plan.t_grid.iter().enumerate() {
            mf.eval(t, &mut y);
            for i in 0..3 {
                let d = mean[k * 3 + i] - y[i];
                sum_sq += d * d;
                let z = d.abs() / se[k * 3 + i].max(1e-3);
                if z > 3.0 {
                    eprintln!("  t {t} task {i}: d {d:.2e} se {:.2e}", se[k * 3 + i]);
                }
                if z > zmax {
                    (zmax, at) = (z, (t, i));
                }
            }
        }
        let rmse = (sum_sq / (plan.t_grid.len() * 3) as f64).sqrt();
        eprintln!("{name}: RMSE of the mean against its mean field {rmse:.2e}, max |z| {zmax:.2} at t = {}, task {}", at.0, at.1);
        assert!(
            zmax <= 4.5,
            "{name}: the ensemble mean leaves its mean field by {zmax:.2} SE at t = {}, task {} (RMSE {rmse:.2e})",
            at.0,
            at.1
        );
    }
}

#[test]
fn a_saturated_law_that_never_clips_is_the_paper_law() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["ssa1c", "ssa2c"] {
        let a = dir.path().join(format!("{name}_paper"));
        let b = dir.path().join(format!("{name}_saturated"));
        sweep(
            spec(name),
            &a,
            &["--replicates", "20", "--timeseries", "--quiet"],
        )
        .assert()
        .success();
        sweep(
            spec(name),
            &b,
            &[
                "--replicates",
                "20",
                "--timeseries",
                "--quiet",
                "--set",
                "control.law=\"saturated\"",
                "--set",
                "control.k_max=1e300",
            ],
        )
        .assert()
        .success();
        identical(&a, &b);
    }
}

#[test]
fn bad_tables_and_laws_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let good = "t,0,1,2\n0,0.2,0.2,0.6\n50,0.3,0.3,0.4\n100,0.2,0.4,0.4\n";
    let cases: Vec<(&str, String, Vec<&str>)> = vec![
        (
            "unsorted",
            good.replace("50,", "120,"),
            vec!["row 3", "column `t`", "increase"],
        ),
        (
            "negative",
            good.replace("50,0.3,0.3,0.4", "50,-0.1,0.7,0.4"),
            vec!["row 2", "column `0`", "-0.1"],
        ),
        (
            "sum",
            good.replace("50,0.3,0.3,0.4", "50,0.3,0.3,0.1"),
            vec!["row 2", "sum to 0.7"],
        ),
        (
            "missing_task",
            good.replace("t,0,1,2", "t,0,1,x"),
            vec!["no column for task 2"],
        ),
        (
            "short",
            good.replace("100,0.2,0.4,0.4\n", ""),
            vec!["ends at t = 50", "before t_end = 100"],
        ),
        ("empty", String::new(), vec!["has no columns"]),
        (
            "duplicate",
            good.replace("t,0,1,2", "t,0,1,2,0")
                .replace("\n", ",0.5\n")
                .replace("t,0,1,2,0,0.5", "t,0,1,2,0"),
            vec!["the column `0` appears twice"],
        ),
        (
            "not_a_number",
            good.replace("50,0.3", "50,abc"),
            vec!["row 2", "column `0`", "`abc` is not a number"],
        ),
    ];
    for (name, table, needles) in &cases {
        let csv = write(dir.path(), &format!("{name}.csv"), table);
        let out = dir.path().join(format!("out_{name}"));
        let mut pred = predicate::str::contains(format!("{name}.csv")).boxed();
        for n in needles {
            pred = pred.and(predicate::str::contains(*n)).boxed();
        }
        sweep(
            spec("ssa1c"),
            &out,
            &[
                "--set",
                "reference.kind=\"table\"",
                "--set",
                &format!("reference.path=\"{}\"", csv.display()),
            ],
        )
        .assert()
        .code(2)
        .stderr(pred);
        assert!(!out.exists(), "{name}: output folder was created");
    }
    // Keys and laws.
    let sets: Vec<(&str, Vec<&str>, &str)> = vec![
        (
            "path_for_replicator",
            vec!["reference.path=\"x.csv\""],
            "reference.path: applies to kind = \"table\"",
        ),
        (
            "no_formulas",
            vec!["reference.kind=\"expression\""],
            "reference.formulas",
        ),
        (
            "unknown_variable",
            vec![
                "reference.kind=\"expression\"",
                "reference.formulas=[\"x\", \"1\", \"1\"]",
            ],
            "unknown variable `x`",
        ),
        (
            "negative_formula",
            vec![
                "reference.kind=\"expression\"",
                "reference.formulas=[\"0.5 - t\", \"1\", \"1\"]",
            ],
            "reference.formulas[0]",
        ),
        (
            // exmex would read it as exp(+(t - 0.5)^2): refused, not run.
            "minus_before_power",
            vec![
                "reference.kind=\"expression\"",
                "reference.formulas=[\"exp(-(t - 0.5)^2)\", \"1\", \"1\"]",
            ],
            "reference.formulas[0]: `exp(-(t - 0.5)^2)`: the minus at character 5",
        ),
        (
            "minus_before_power_in_a_law",
            vec![
                "control.law=\"expression\"",
                "control.formula=\"G * (Ystar_i / Y_i - 1) * exp(-(Ystar_i - Y_i)^2)\"",
            ],
            "control.formula",
        ),
        (
            // exmex's f64 parser takes `e` for Euler's number, its interval
            // form does not: the error says to write E.
            "bare_e_in_a_law",
            vec![
                "control.law=\"expression\"",
                "control.formula=\"G * (Ystar_i / Y_i - 1) * e\"",
            ],
            "(`e`: write `E` for Euler's number)",
        ),
        (
            "unknown_key",
            vec!["reference.kind=\"table\"", "reference.pth=\"x.csv\""],
            "unknown field `pth`",
        ),
        (
            "no_k_max",
            vec!["control.law=\"saturated\""],
            "control.k_max",
        ),
        (
            "k_max_for_paper_checked",
            vec!["control.k_max=-1.0"],
            "control.k_max: must be positive",
        ),
        (
            "k_max_uncontrolled",
            vec!["control.law=\"saturated\"", "control.k_max={\"01\" = 1.0}"],
            "control.k_max.01",
        ),
        (
            "k_max_zero",
            vec!["control.law=\"saturated\"", "control.k_max=0.0"],
            "must be positive",
        ),
    ];
    for (name, s, needle) in &sets {
        let out = dir.path().join(format!("out_{name}"));
        let mut args = Vec::new();
        for v in s {
            args.push("--set");
            args.push(v);
        }
        sweep(spec("ssa1c"), &out, &args)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(*needle).and(predicate::str::contains("ssa1c.toml")));
    }
}

#[test]
fn a_reference_file_is_read_beside_its_spec_and_recorded() {
    // A relative path is read from the spec's folder; the manifest and the
    // tables' metadata carry the file's SHA-256, and a changed file is a
    // different run (resume refuses to mix the two).
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("data")).unwrap();
    let table = "t,0,1,2\n0,0.1,0.45,0.45\n100,0.1,0.3,0.6\n";
    write(&dir.path().join("data"), "plan.csv", table);
    let text = std::fs::read_to_string(spec("ssa1c")).unwrap().replace(
        "[model]",
        "[reference]\nkind = \"table\"\npath = \"data/plan.csv\"\n\n[model]",
    );
    let sp = write(dir.path(), "plan.toml", &text);
    let out = dir.path().join("out");
    sweep(&sp, &out, &["--quiet"]).assert().success();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let r = &manifest["reference"][0];
    assert_eq!(r["kind"], "table");
    assert_eq!(r["path"], "data/plan.csv");
    assert_eq!(
        r["sha256"],
        ensemble::sweep::sha256_hex(table.as_bytes()),
        "{manifest}"
    );
    assert_eq!(r["knots"], 2);
    let meta = ensemble::output::read_metadata(&out.join("trials.parquet")).unwrap();
    let v = meta
        .iter()
        .find(|(k, _)| k == "ensemble.reference")
        .map(|(_, v)| v.clone())
        .expect("ensemble.reference in the metadata");
    assert!(
        v.contains(&ensemble::sweep::sha256_hex(table.as_bytes())),
        "{v}"
    );
    // Another file, same spec: the run key differs, so resuming into the
    // folder is refused.
    write(
        &dir.path().join("data"),
        "plan.csv",
        &table.replace("0.3,0.6", "0.6,0.3"),
    );
    sweep(&sp, &out, &["--quiet", "--resume"])
        .assert()
        .failure();
}

#[test]
fn shards_merged_from_another_folder_read_the_specs_reference_file() {
    // The shards run in the spec's folder with relative paths; the merge
    // runs elsewhere, where a file of the same name holds another table.
    // It reads the spec's file (and so merges): the tables are those of the
    // unsharded run. Before, it read the working directory's file (a
    // different run key, refused) or none at all.
    let dir = tempfile::tempdir().unwrap();
    let proj = dir.path().join("proj");
    let elsewhere = dir.path().join("elsewhere");
    for d in [&proj, &elsewhere] {
        std::fs::create_dir_all(d.join("data")).unwrap();
    }
    let table = "t,0,1,2\n0,0.1,0.45,0.45\n100,0.1,0.3,0.6\n";
    write(&proj.join("data"), "plan.csv", table);
    write(
        &elsewhere.join("data"),
        "plan.csv",
        &table.replace("0.3,0.6", "0.6,0.3"),
    );
    let text = std::fs::read_to_string(spec("ssa1c")).unwrap().replace(
        "[model]",
        "[reference]\nkind = \"table\"\npath = \"data/plan.csv\"\n\n[model]",
    );
    write(&proj, "plan.toml", &text);
    let run = |args: &[&str], cwd: &std::path::Path| {
        let out = bin().args(args).current_dir(cwd).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let whole = dir.path().join("whole");
    let sharded = dir.path().join("sharded");
    let (whole_s, sharded_s) = (whole.to_str().unwrap(), sharded.to_str().unwrap());
    run(&["sweep", "plan.toml", "--quiet", "--out", whole_s], &proj);
    // Both shards, run in the spec's folder.
    let shards = |out: &str| {
        for shard in ["0/2", "1/2"] {
            let args = [
                "sweep",
                "plan.toml",
                "--quiet",
                "--shard",
                shard,
                "--out",
                out,
            ];
            run(&args, &proj);
        }
    };
    shards(sharded_s);
    run(&["merge", sharded_s], &elsewhere);
    // Shards whose spec folder moved before the merge: the recorded folder
    // is gone, so the merge reads the spec's path as given, from where it
    // runs (as before the folder was recorded).
    let moved = dir.path().join("moved");
    let moved_s = moved.to_str().unwrap();
    shards(moved_s);
    let proj2 = dir.path().join("proj2");
    std::fs::rename(&proj, &proj2).unwrap();
    run(&["merge", moved_s], &proj2);
    let out = bin()
        .args([
            "check",
            "--baseline",
            whole_s,
            "--candidate",
            sharded_s,
            "--exact",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn ode_prints_a_specs_reference() {
    // `ensemble ode SPEC --reference` samples the reference the runs use:
    // the tide table's rows at their times (every 10 minutes), converted to
    // hours.
    let out = bin()
        .args(["ode", &spec("tide"), "--reference", "--dt-out", "0.5"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 201, "t = 0, 0.5, ..., 100 (the spec's t_end)");
    let data = tide_rows();
    for (k, row) in rows.iter().enumerate() {
        // Output time k/2 hours is table row 3k (600 s apart).
        let d = &data[3 * k];
        assert!((d[0] / 3600.0 - row[0]).abs() < 1e-12);
        for i in 0..3 {
            assert!(
                (row[1 + i] - d[2 + i]).abs() < 1e-9,
                "t = {}: task {i}: {} against the table's {}",
                row[0],
                row[1 + i],
                d[2 + i]
            );
        }
    }
    // Without --dt-out, every dt_out of the spec (0.25 in tide.toml), as
    // its runs record: it was every 0.1.
    let out = bin()
        .args(["ode", &spec("tide"), "--reference"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count() - 1, 401, "t = 0, 0.25, ..., 100");
    // A --t-end off that spacing names it, and the way out.
    bin()
        .args(["ode", &spec("tide"), "--reference", "--t-end", "0.1"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains(
            "the spec's dt_out 0.25: pass --dt-out",
        ));
    // A preset has no spec to read the reference from.
    bin()
        .args(["ode", "example1", "--reference"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--reference"));
}

/// A random M x M payoff matrix (zero diagonal, entries in [-1, 1]) as a
/// TOML nested list, and ring gains keyed "ij" (or "i,j" above 10 tasks).
fn random_model(m: usize, seed: u64) -> (String, String) {
    let mut st = seed;
    let mut unit = || {
        st = st
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (st >> 11) as f64 / (1u64 << 53) as f64
    };
    let rows: Vec<String> = (0..m)
        .map(|i| {
            let r: Vec<String> = (0..m)
                .map(|j| {
                    if i == j {
                        "0.0".into()
                    } else {
                        format!("{:.3}", 2.0 * unit() - 1.0)
                    }
                })
                .collect();
            format!("[{}]", r.join(", "))
        })
        .collect();
    let sep = if m > 10 { "," } else { "" };
    let gains: Vec<String> = (0..m)
        .map(|i| format!("\"{i}{sep}{}\" = 0.5", (i + 1) % m))
        .collect();
    (format!("[{}]", rows.join(", ")), gains.join(", "))
}

#[test]
fn eight_and_sixteen_tasks_run_in_every_engine() {
    // MODEL.md's models for any M (up to ode::MAX_TASKS = 64): random
    // payoff matrices with M = 8 and 16 in the pairwise and triadic SSA,
    // open and controlled, and on point robots; `analyze` reports M - 1
    // simplex eigenvalues; and at N = 1000 M the open-loop pairwise SSA's
    // ensemble mean follows its mean field (K - K^T), RMSE below 0.01.
    let dir = tempfile::tempdir().unwrap();
    for m in [8usize, 16] {
        let (payoff, gains) = random_model(m, m as u64);
        let base = format!(
            "replicates = 6\nseed = 3\nt_end = 10.0\ndt_out = 0.5\n[model]\npayoff = {payoff}\n[init]\nN = {}\n",
            10 * m
        );
        let controlled = format!("{base}[control]\ngains = {{ {gains} }}\n");
        let micro = controlled.replace("replicates = 6", "replicates = 2\nengine = \"micro\"")
            + "[micro]\ntime_scale = 0.1\n";
        for (name, text, extra) in [
            ("open", base.clone(), vec![]),
            (
                "open_triadic",
                base.clone(),
                vec!["--set", "ssa.network=\"triadic\""],
            ),
            ("controlled", controlled.clone(), vec![]),
            (
                "controlled_triadic",
                controlled.clone(),
                vec!["--set", "ssa.network=\"triadic\""],
            ),
            (
                "controlled_saturated",
                controlled.clone(),
                vec![
                    "--set",
                    "control.law=\"saturated\"",
                    "--set",
                    "control.k_max=0.2",
                ],
            ),
            ("micro", micro, vec![]),
        ] {
            let sp = write(dir.path(), &format!("m{m}_{name}.toml"), &text);
            let out = dir.path().join(format!("out_{m}_{name}"));
            let mut args = vec!["--quiet", "--timeseries"];
            args.extend(extra);
            sweep(&sp, &out, &args).assert().success();
            let manifest: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap())
                    .unwrap();
            assert_eq!(manifest["failed_trials"], 0, "M = {m}, {name}");
        }
        let sp = write(dir.path(), &format!("m{m}.toml"), &base);
        let a = bin().args(["analyze", "--json"]).arg(&sp).output().unwrap();
        assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
        let v: serde_json::Value = serde_json::from_slice(&a.stdout).unwrap();
        let eig = v["eigenvalues"]["simplex"].as_array().map(|e| e.len());
        assert_eq!(eig, Some(m - 1), "M = {m}: {v}");
        // Law of large numbers: the pairwise SSA follows K - K^T.
        let big = base
            .replace(&format!("N = {}", 10 * m), &format!("N = {}", 1000 * m))
            .replace("replicates = 6", "replicates = 20")
            + "";
        let sp = write(dir.path(), &format!("m{m}_big.toml"), &big);
        let out = dir.path().join(format!("big_{m}"));
        sweep(
            &sp,
            &out,
            &[
                "--quiet",
                "--timeseries",
                "--set",
                "reference=\"pairwise_mean_field\"",
            ],
        )
        .assert()
        .success();
        let df = ensemble::output::read_parquet(&out.join("summary.parquet")).unwrap();
        let r = ensemble::output::f64_col(&df, "rmse_of_mean").unwrap()[0];
        eprintln!("M = {m}: RMSE of the ensemble mean against K - K^T {r:.2e}");
        assert!(r < 0.01, "M = {m}: RMSE of the mean against K - K^T {r}");
    }
    // Above the limit: a clear error.
    let (payoff, _) = random_model(65, 1);
    let sp = write(
        dir.path(),
        "m65.toml",
        &format!("[model]\npayoff = {payoff}\n[init]\nN = 650\n"),
    );
    sweep(&sp, dir.path().join("out65"), &[])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("at most 64 tasks"));
}

#[test]
fn point_robots_track_a_table_and_record_it() {
    // The micro engine reads the same reference: the `ystar` column of its
    // trajectories is the tide table interpolated linearly at every output
    // time (t = 0, 0.1, ... hours; rows every 1/6 hour).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("micro_tide");
    sweep(
        spec("fig4a"),
        &out,
        &[
            "--replicates",
            "1",
            "--quiet",
            "--timeseries",
            "--set",
            "t_end=10.0",
            "--set",
            "reference.kind=\"table\"",
            "--set",
            &format!("reference.path=\"{}\"", tide_csv()),
            "--set",
            "reference.time_column=\"time_s\"",
            "--set",
            "reference.time_scale=0.000277777777777777777778",
        ],
    )
    .assert()
    .success();
    let data = tide_rows();
    let df = ensemble::output::read_parquet(&out.join("timeseries.parquet")).unwrap();
    let t = ensemble::output::f64_col(&df, "t").unwrap();
    let ystar = ensemble::output::f64_col(&df, "ystar").unwrap();
    let task = ensemble::output::i64_col(&df, "task").unwrap();
    assert_eq!(t.len(), 101 * 3);
    for q in 0..t.len() {
        let hours = t[q];
        let k = ((hours * 6.0) as usize).min(data.len() - 2);
        let w = hours * 6.0 - k as f64;
        let i = task[q] as usize;
        let want = data[k][2 + i] + w * (data[k + 1][2 + i] - data[k][2 + i]);
        assert!(
            (ystar[q] - want).abs() < 1e-9,
            "t = {hours}, task {i}: ystar {} against the table's {want}",
            ystar[q]
        );
    }
}

#[test]
fn plots_name_a_reference_given_as_data() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tide");
    sweep(
        spec("tide"),
        &out,
        &[
            "--replicates",
            "2",
            "--quiet",
            "--timeseries",
            "--set",
            "t_end=5.0",
        ],
    )
    .assert()
    .success();
    for fig in [
        ensemble::plot::trajectories(&out, 0, 2).unwrap(),
        ensemble::plot::band(&out, 0, ensemble::plot::BandMethod::default()).unwrap(),
    ] {
        let legends: Vec<&str> = fig
            .series
            .iter()
            .filter_map(|s| s.legend.as_deref())
            .collect();
        assert!(
            legends.contains(&"task 1: reference Y*(t), table data/tide_schedule.csv"),
            "{legends:?}"
        );
    }
}

#[test]
fn a_parquet_table_is_the_csv_table() {
    // The same knots as CSV and as Parquet (task columns by name, a time
    // column in minutes) give identical tables; a Parquet column with a null
    // is named.
    use polars::prelude::*;
    let dir = tempfile::tempdir().unwrap();
    let t = [0.0, 1500.0, 3000.0, 4500.0, 6000.0];
    let y0 = [0.1, 0.1, 0.1, 0.1, 0.1];
    let y1 = [0.6, 0.3, 0.45, 0.2, 0.5];
    let y2: Vec<f64> = y1.iter().map(|v| 0.9 - v).collect();
    let mut csv = String::from("minutes,0,1,2\n");
    for q in 0..t.len() {
        csv.push_str(&format!("{},{},{},{}\n", t[q], y0[q], y1[q], y2[q]));
    }
    let csv = write(dir.path(), "plan.csv", &csv);
    let parquet = |name: &str, y1: Vec<Option<f64>>| {
        let mut df = df!(
            "minutes" => t.to_vec(),
            "0" => y0.to_vec(),
            "1" => y1,
            "2" => y2.clone(),
        )
        .unwrap();
        let p = dir.path().join(name);
        ParquetWriter::new(std::fs::File::create(&p).unwrap())
            .finish(&mut df)
            .unwrap();
        p
    };
    let good = parquet("plan.parquet", y1.iter().map(|&v| Some(v)).collect());
    let run = |path: &Path, out: &str| {
        let out = dir.path().join(out);
        let assert = sweep(
            spec("ssa1c"),
            &out,
            &[
                "--replicates",
                "10",
                "--quiet",
                "--timeseries",
                "--set",
                "reference.kind=\"table\"",
                "--set",
                &format!("reference.path=\"{}\"", path.display()),
                "--set",
                "reference.time_column=\"minutes\"",
                "--set",
                "reference.time_scale=0.0166666666666666666667",
            ],
        )
        .assert();
        (out, assert)
    };
    let (a, ra) = run(&csv, "csv");
    ra.success();
    let (b, rb) = run(&good, "parquet");
    rb.success();
    identical(&a, &b);
    let mut holed: Vec<Option<f64>> = y1.iter().map(|&v| Some(v)).collect();
    holed[2] = None;
    let bad = parquet("holed.parquet", holed);
    let (_, rc) = run(&bad, "holed");
    rc.code(2).stderr(
        predicate::str::contains("holed.parquet")
            .and(predicate::str::contains("row 3, column `1`"))
            .and(predicate::str::contains("`null` is not a number")),
    );
}

#[test]
fn a_parquet_tables_other_columns_of_any_type_are_ignored() {
    // A decimal column panicked (polars without its decimal feature) and a
    // date or struct column refused the file, though the reference reads only
    // its time and task columns. A task column of such a type is named.
    let data = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/reference");
    let dir = tempfile::tempdir().unwrap();
    let run = |file: &str| {
        sweep(
            spec("ssa1c"),
            dir.path().join(file),
            &[
                "--replicates",
                "2",
                "--quiet",
                "--set",
                "t_end=10.0",
                "--set",
                "reference.kind=\"table\"",
                "--set",
                &format!("reference.path=\"{data}/{file}\""),
            ],
        )
        .assert()
    };
    run("other_columns.parquet").success();
    run("decimal_task.parquet").code(2).stderr(
        predicate::str::contains("decimal_task.parquet")
            .and(predicate::str::contains("column `y_1`"))
            .and(predicate::str::contains("Decimal"))
            .and(predicate::str::contains("panicked").not()),
    );
}

#[test]
fn a_formula_law_runs_and_tracks_its_own_mean_field() {
    // law = "expression" (MODEL.md §12.2). The paper's law written as a
    // formula passes the statistical gate against law = "paper" on the same
    // seeds (not bit for bit: s |K^c| n_i n_j / N and the count form
    // s G |d| n_j / N round differently, and the formula runs in the loop
    // over every propensity, which draws differently). A saturating tanh law
    // at N = 1020 (50 runs) tracks its own controlled mean field, with the
    // replicator reference and with a formula reference.
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("paper");
    let b = dir.path().join("formula");
    sweep(spec("ssa1c"), &a, &["--replicates", "300", "--quiet"])
        .assert()
        .success();
    sweep(
        spec("ssa1c"),
        &b,
        &[
            "--replicates",
            "300",
            "--quiet",
            "--set",
            "control.law=\"expression\"",
            "--set",
            "control.formula=\"G * (Ystar_i / Y_i - 1)\"",
        ],
    )
    .assert()
    .success();
    gate_passes(&a, &b);

    let text = std::fs::read_to_string(spec("ssa1c")).unwrap();
    let formula_ref = [
        "reference.kind=\"expression\"",
        "reference.formulas=[\"0.1\", \"0.45 + 0.3*sin(2*pi*t/12.42)\", \"0.45 - 0.3*sin(2*pi*t/12.42)\"]",
    ];
    for refs in [&[][..], &formula_ref[..]] {
        let mut sets = vec![
            "init.counts=[20,500,500]",
            "dt_out=0.5",
            "t_end=50.0",
            "control.law=\"expression\"",
            "control.formula=\"G * tanh((Ystar_i - Y_i) / Y_i)\"",
        ];
        sets.extend_from_slice(refs);
        let sw = resolve(&text, &sets);
        let plan = &sw.cells[0].plan;
        let ctl = control(plan);
        let law = ctl.formula.as_deref().expect("the formula law");
        let (mean, se) = ensemble_stats(plan, 50, 23);
        let g = ssa1c_gains(1020.0);
        let controlled: Vec<bool> = g.iter().map(|&v| v != 0.0).collect();
        let y0 = [20.0 / 1020.0, 500.0 / 1020.0, 500.0 / 1020.0];
        let mf = ensemble::model::ode::solve_closed_loop_formula(
            ClosedLoop::PairwiseMeanField,
            &[0.0; 9],
            &g,
            &controlled,
            law,
            1020.0,
            3,
            &ctl.reference,
            &y0,
            50.0,
            Tolerances::default(),
        )
        .unwrap();
        let (mut zmax, mut sum_sq) = (0.0f64, 0.0);
        let mut y = [0.0; 3];
        for (k, &t) in plan.t_grid.iter().enumerate() {
            mf.eval(t, &mut y);
            for i in 0..3 {
                let d = mean[k * 3 + i] - y[i];
                sum_sq += d * d;
                zmax = zmax.max(d.abs() / se[k * 3 + i].max(1e-3));
            }
        }
        let rmse = (sum_sq / (plan.t_grid.len() * 3) as f64).sqrt();
        eprintln!("tanh law {refs:?}: RMSE of the mean against its mean field {rmse:.2e}, max |z| {zmax:.2}");
        assert!(
            zmax <= 4.5,
            "tanh law {refs:?}: {zmax:.2} SE (RMSE {rmse:.2e})"
        );
    }
}

#[test]
fn formula_laws_that_cannot_run_are_refused_or_fail_visibly() {
    let dir = tempfile::tempdir().unwrap();
    let law = |f: &str| {
        vec![
            "--set".to_string(),
            "control.law=\"expression\"".to_string(),
            "--set".to_string(),
            format!("control.formula=\"{f}\""),
        ]
    };
    for (name, mut args, needle) in [
        ("tan", law("G * tan(Ystar_i - Y_i)"), "interval form"),
        ("unknown", law("G * x"), "unknown variable `x`"),
        (
            "triadic",
            law("G * (Ystar_i / Y_i - 1)"),
            "runs in the pairwise network",
        ),
        (
            "missing",
            vec!["--set".into(), "control.law=\"expression\"".into()],
            "needs the formula",
        ),
    ] {
        if name == "triadic" {
            args.extend(["--set".into(), "ssa.network=\"triadic\"".into()]);
        }
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        sweep(spec("ssa1c"), dir.path().join(name), &args)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(needle).and(predicate::str::contains("control.")));
    }
    // A formula whose range over a window has no bound (a divisor that
    // crosses 0 as Y* moves) ends its trials as non_finite, never biased.
    let out = dir.path().join("unbounded");
    let args = law("G / (Ystar_1 - 0.3)");
    let mut args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
    args.extend(["--replicates", "3", "--quiet"]);
    sweep(spec("ssa1c"), &out, &args).assert().failure();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["failed_trials"], 3, "{manifest}");
    let df = ensemble::output::read_parquet(&out.join("trials.parquet")).unwrap();
    let stops = df
        .column("stop_reason")
        .unwrap()
        .cast(&polars::prelude::DataType::String)
        .unwrap();
    let stops: Vec<String> = stops
        .str()
        .unwrap()
        .iter()
        .map(|v| v.unwrap_or("").to_string())
        .collect();
    assert!(stops.iter().all(|s| s == "non_finite"), "{stops:?}");
}

#[test]
fn a_rate_bound_stands_in_where_intervals_give_none() {
    // `G (Ystar_i - Y_i) (Ystar_0 - 0.3) / (Ystar_0 - 0.3)` is the law
    // `G (Ystar_i - Y_i)` wherever it is defined, but its interval range has
    // no bound once Ystar_0's window holds 0.1 (the reference passes it near t = 10). With a rate_bound that holds
    // (|K| <= max G = 2.3 here, bound 40) the runs follow the plain law's
    // (ensemble check, 300 replicates each); with one that does not (0.01)
    // every trial stops as `rate_bound`.
    let dir = tempfile::tempdir().unwrap();
    // Independent streams for the two samples of the gate: master seeds 7
    // and 107 (the pairs 8/108, 9/109 and 10/110 also pass; p >= 0.2).
    let run = |name: &str, formula: &str, reps: u32, extra: &[&str]| {
        let out = dir.path().join(name);
        let seed = if name == "plain" { "7" } else { "107" };
        let mut args = vec![
            "--seed".to_string(),
            seed.into(),
            "--replicates".to_string(),
            reps.to_string(),
            "--quiet".into(),
            "--set".into(),
            "control.gain_units=\"ode\"".into(),
            "--set".into(),
            "control.gains={\"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4}".into(),
            "--set".into(),
            "control.law=\"expression\"".into(),
            "--set".into(),
            format!("control.formula=\"{formula}\""),
        ];
        args.extend(extra.iter().map(|s| s.to_string()));
        let args: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        (out.clone(), sweep(spec("ssa1c"), &out, &args).assert())
    };
    let (plain, r) = run("plain", "G * (Ystar_i - Y_i)", 300, &[]);
    r.success();
    let masked = "G * (Ystar_i - Y_i) * (Ystar_0 - 0.1) / (Ystar_0 - 0.1)";
    let (unbounded, r) = run("unbounded", masked, 3, &[]);
    r.failure();
    assert_eq!(stop_reasons(&unbounded), vec!["non_finite"; 3]);
    let (bounded, r) = run(
        "bounded",
        masked,
        300,
        &["--set", "control.rate_bound=40.0"],
    );
    r.success();
    gate_passes(&plain, &bounded);
    let (tight, r) = run("tight", masked, 4, &["--set", "control.rate_bound=0.01"]);
    let r = r.failure();
    assert_eq!(stop_reasons(&tight), vec!["rate_bound"; 4]);
    // Each failure names the entry, its value and the time: in the trials
    // table, the manifest and on stderr.
    r.stderr(
        predicate::str::contains("failed: cell 0 replicate 0: control.formula gives K^c_").and(
            predicate::str::contains("above control.rate_bound = 0.01, at t = "),
        ),
    );
    let details = string_column(&tight, "stop_detail");
    assert_eq!(details.len(), 4);
    for d in &details {
        let d = d.as_deref().expect("a failed trial has its detail");
        let (k, rest) = d
            .strip_prefix("control.formula gives K^c_")
            .and_then(|d| d.split_once(", above control.rate_bound = 0.01, at t = "))
            .unwrap_or_else(|| panic!("{d}"));
        let (entry, value) = k.split_once(" = ").unwrap_or_else(|| panic!("{d}"));
        assert!(["10", "12", "20", "21"].contains(&entry), "{d}");
        let value: f64 = value.parse().unwrap_or_else(|_| panic!("{d}"));
        assert!(value.abs() > 0.01 && value.abs() <= 2.3, "{d}");
        let t: f64 = rest
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap_or_else(|_| panic!("{d}"));
        assert!((0.0..=100.0).contains(&t), "{d}");
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tight.join("manifest.json")).unwrap())
            .unwrap();
    assert_eq!(
        manifest["failures"].as_array().map(|a| a.len()),
        Some(4),
        "{manifest}"
    );
    // An infinite K^c is above any bound: rate_bound, and said so.
    let (inf, r) = run(
        "infinite",
        "G * (Ystar_i - Y_i) + 1 / (Y_0 - Y_0)",
        2,
        &["--set", "control.rate_bound=40.0"],
    );
    r.failure();
    assert_eq!(stop_reasons(&inf), vec!["rate_bound"; 2]);
    for d in string_column(&inf, "stop_detail") {
        let d = d.expect("a failed trial has its detail");
        assert!(
            d.contains(" = inf, above control.rate_bound = 40, at t = "),
            "{d}"
        );
    }
    // Finished trials have none; the non-finite ones say why.
    assert!(string_column(&plain, "stop_detail")
        .iter()
        .all(|d| d.is_none()));
    for d in string_column(&unbounded, "stop_detail") {
        let d = d.expect("a non-finite trial has its detail");
        assert!(d.contains("no finite bound over a window"), "{d}");
    }
    // The bound is checked: positive and finite.
    sweep(
        spec("ssa1c"),
        dir.path().join("bad"),
        &["--set", "control.rate_bound=-1.0"],
    )
    .assert()
    .code(2)
    .stderr(predicate::str::contains("control.rate_bound"));
}

/// A text column of a folder's trials table.
fn string_column(dir: &std::path::Path, name: &str) -> Vec<Option<String>> {
    let df = ensemble::output::read_parquet(&dir.join("trials.parquet")).unwrap();
    text_column(&df, name)
}
