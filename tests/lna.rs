//! The linear noise approximation (MODEL.md §13) against the SSA: the
//! sample variance of every task fraction at N = 5000 within 4 standard
//! errors of C_ii(t)/N for t <= 5, on the pairwise, triadic, exploration and
//! (flagged approximate) controlled networks; the predicted tracking error
//! against the simulated mean of rmse²; the sweep's summary columns and
//! lna.parquet; and the errors for networks outside §13.

use crate::common;

use common::resolve as sweep;
use ensemble::output::lna::cell_lna;
use ensemble::plan::{recorder, CellPlan, Scratch};
use ensemble::rng::{trial_rng, trial_seed};

/// Per output time and task: the sample variance of Y_i(t_k) over `runs`
/// trials and its standard error (from the sample fourth central moment),
/// and the mean of the trials' rmse² with its standard error.
fn sample_variance(plan: &CellPlan, runs: u64, master: u64) -> (Vec<f64>, Vec<f64>, (f64, f64)) {
    let m = plan.n_species();
    let k1 = plan.t_grid.len();
    let n = plan.n_total as f64;
    let mut ys = vec![Vec::with_capacity(runs as usize); k1 * m];
    let mut sc = Scratch::default();
    let mut mse = Vec::with_capacity(runs as usize);
    for r in 0..runs {
        let mut rng = trial_rng(trial_seed(master, "lna", r));
        let o = plan.run(&mut rng, &mut sc);
        assert!(!o.stop.failed(), "{:?}", o.stop);
        let rec = recorder(&sc);
        let reference = plan.reference.as_ref().unwrap();
        let mut s = 0.0;
        for q in 0..k1 * m {
            let y = rec.counts[q] as f64 / n;
            ys[q].push(y);
            s += (y - reference[q]).powi(2);
        }
        mse.push(s / (k1 * m) as f64);
    }
    let rf = runs as f64;
    let mse_mean = mse.iter().sum::<f64>() / rf;
    let mse_se = (mse.iter().map(|v| (v - mse_mean).powi(2)).sum::<f64>() / (rf - 1.0) / rf).sqrt();
    let mut var = vec![0.0; k1 * m];
    let mut se = vec![0.0; k1 * m];
    for q in 0..k1 * m {
        let mu = ys[q].iter().sum::<f64>() / rf;
        let m2 = ys[q].iter().map(|y| (y - mu).powi(2)).sum::<f64>() / rf;
        let m4 = ys[q].iter().map(|y| (y - mu).powi(4)).sum::<f64>() / rf;
        var[q] = m2 * rf / (rf - 1.0);
        se[q] = ((m4 - m2 * m2 * (rf - 3.0) / (rf - 1.0)) / rf)
            .max(0.0)
            .sqrt();
    }
    (var, se, (mse_mean, mse_se))
}

/// max over 0 < t <= 5 and tasks of |sample var − C_ii/N| / SE, with where.
fn worst(plan: &CellPlan, var: &[f64], se: &[f64]) -> (f64, f64, String) {
    let m = plan.n_species();
    let l = cell_lna(0, plan).unwrap();
    let (mut z, mut rel, mut at) = (0.0f64, 0.0f64, String::new());
    for (k, &t) in plan.t_grid.iter().enumerate() {
        if k == 0 || t > 5.0 + 1e-9 {
            continue;
        }
        for i in 0..m {
            let q = k * m + i;
            let p = l.sol.var(k, i, l.n);
            let zq = (var[q] - p).abs() / se[q].max(1e-300);
            rel = rel.max((var[q] / p - 1.0).abs());
            if zq > z {
                z = zq;
                at = format!(
                    "t = {t}, task {i}: sample variance {:.4e} (SE {:.2e}), LNA {p:.4e}",
                    var[q], se[q]
                );
            }
        }
    }
    (z, rel, at)
}

const BASE: &str = "t_end = 5.0\ndt_out = 0.25\n[init]\nN = 5000\n";

#[test]
fn lna_variance_matches_the_ssa_at_n_5000() {
    let cases = [
        ("pairwise example 1", "[model]\npreset = \"example1\"\n"),
        (
            "triadic example 2",
            "[model]\npreset = \"example2\"\n[ssa]\nnetwork = \"triadic\"\n",
        ),
        (
            "pairwise example 1 with exploration",
            "[model]\npreset = \"example1\"\nexploration = { epsilon = 0.5 }\n",
        ),
    ];
    for (name, model) in cases {
        let sw = sweep(&format!("{BASE}{model}"), &[]);
        let plan = &sw.cells[0].plan;
        let (var, se, mse) = sample_variance(plan, 400, 61);
        let (z, rel, at) = worst(plan, &var, &se);
        let l = cell_lna(0, plan).unwrap();
        eprintln!("{name}: max |z| {z:.2}, max relative difference {rel:.3} ({at}); E[rmse^2] LNA {:.4e} against {:.4e} (SE {:.1e})", l.mse, mse.0, mse.1);
        assert!(!l.sol.approximate, "{name}");
        assert!(z <= 4.0, "{name}: {z:.2} SE at {at}");
        // The predicted tracking error against the trials' mean of rmse².
        assert!(
            (l.mse - mse.0).abs() <= 4.0 * mse.1,
            "{name}: predicted E[rmse^2] {:.5e} against the trials' mean {:.5e} (SE {:.2e})",
            l.mse,
            mse.0,
            mse.1
        );
    }
}

#[test]
fn controlled_lna_is_flagged_and_close() {
    // The controlled pairwise network (§6.3) with the one-sided derivative:
    // flagged approximate; at N = 5000 under the gains of Fig. 3a the
    // variance still agrees with the SSA.
    let text = format!(
        "{BASE}[model]\npreset = \"example1\"\n[control]\ngains = {{ \"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4 }}\n"
    );
    let sw = sweep(&text, &[]);
    let plan = &sw.cells[0].plan;
    let l = cell_lna(0, plan).unwrap();
    assert!(l.sol.approximate);
    let (var, se, mse) = sample_variance(plan, 400, 67);
    let (z, rel, at) = worst(plan, &var, &se);
    eprintln!("controlled example 1: max |z| {z:.2}, max relative difference {rel:.3} ({at}); E[rmse^2] LNA {:.4e} against {:.4e} (SE {:.1e})", l.mse, mse.0, mse.1);
    assert!(z <= 5.0, "controlled: {z:.2} SE at {at}");
}

#[test]
fn sweep_with_lna_adds_the_predicted_columns() {
    let dir = tempfile::tempdir().unwrap();
    let spec = common::write(
        dir.path(),
        "l.toml",
        &format!("name = \"l\"\nreplicates = 40\nlna = true\n{BASE}[model]\npreset = \"example1\"\n[grid]\n\"init.N\" = [500, 5000]\n"),
    );
    let out = dir.path().join("out");
    common::sweep(&spec, &out, &["--quiet"]).assert().success();
    let summary = ensemble::output::read_parquet(&out.join("summary.parquet")).unwrap();
    for c in [
        "lna_rmse2",
        "rmse2_mean",
        "lna_rmse_late2",
        "rmse_late2_mean",
        "lna_var_task_0",
        "var_task_2",
        "lna_approximate",
    ] {
        assert!(
            summary.column(c).is_ok(),
            "summary lacks {c}: {:?}",
            summary.get_column_names()
        );
    }
    let lna = ensemble::output::read_parquet(&out.join("lna.parquet")).unwrap();
    // 2 cells x 21 output times x 3 tasks.
    assert_eq!(lna.height(), 2 * 21 * 3);
    let var = summary.column("lna_var_task_1").unwrap().f64().unwrap();
    let (a, b) = (var.get(0).unwrap(), var.get(1).unwrap());
    // The variance of the fractions falls as 1/N.
    assert!(
        (a / b - 10.0).abs() < 1e-6,
        "Var at N = 500 over N = 5000: {}",
        a / b
    );
    // And `ensemble lna` writes the sweep's own table.
    common::bin()
        .arg("lna")
        .arg(&spec)
        .arg("--out")
        .arg(dir.path().join("lna"))
        .assert()
        .success();
    let a = ensemble::output::read_parquet(&dir.path().join("lna/lna.parquet")).unwrap();
    assert!(
        a.equals(&lna),
        "ensemble lna and the sweep's lna.parquet differ"
    );
    // It does not write into the sweep's folder: it replaced the sweep's
    // lna.parquet with another spec's, beside that sweep's summary.
    let before = std::fs::read(out.join("lna.parquet")).unwrap();
    common::bin()
        .arg("lna")
        .arg(&spec)
        .args(["--set", "grid.init.N=[700]", "--out"])
        .arg(&out)
        .assert()
        .code(2)
        .stderr(predicates::str::contains("lna = true"));
    assert!(std::fs::read(out.join("lna.parquet")).unwrap() == before);
}

#[test]
fn lna_refuses_what_section_13_does_not_cover() {
    for (top, extra, key) in [
        ("engine = \"micro\"\n", "[model]\npreset = \"example1\"\n[micro]\ntime_scale = 0.1\ndt = 0.05\n", "engine"),
        ("", "[model]\npreset = \"example1\"\n[ssa]\nnetwork = \"triadic\"\n[control]\ngains = { \"10\" = 2.0 }\n", "ssa.network"),
        // Dwell times (§14.1) run busy robots the LNA does not have.
        ("", "[model]\npreset = \"example1\"\n[ssa]\ndwell = { dist = \"exponential\", mean = 1.0 }\n", "ssa.dwell"),
        // The frozen rates (AMB-11) are another process than the exact one.
        ("", "[model]\npreset = \"example1\"\n[control]\ngains = { \"10\" = 2.0 }\nmethod = \"frozen\"\n", "control.method"),
    ] {
        let e = ensemble::sweep::Sweep::resolve(ensemble::sweep::Request {
            origin: "x.toml".into(),
            spec_text: format!("lna = true\n{top}{BASE}{extra}"),
            ..Default::default()
        })
        .err()
        .unwrap_or_else(|| panic!("{extra} was accepted"))
        .to_string();
        assert!(e.contains(key) && e.contains("lna"), "`{e}` does not name {key}");
    }
}

#[test]
fn an_lna_table_of_another_run_is_not_drawn_over_the_trials() {
    // `ensemble lna` into a sweep's folder without the sweep's --set (N =
    // 102 against 1,020): the band was drawn over the trials, exit 0.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/ssa1.toml");
    let sets = ["--set", "t_end=5", "--set", "dt_out=0.5"];
    let bin = common::bin;
    bin()
        .args([
            "sweep",
            spec,
            "--timeseries",
            "--quiet",
            "--replicates",
            "4",
        ])
        .args(sets)
        .args(["--set", "init.counts=[20,500,500]", "--out"])
        .arg(&out)
        .assert()
        .success();
    let lna = |extra: &[&str]| {
        bin()
            .args(["lna", spec])
            .args(sets)
            .args(extra)
            .arg("--out")
            .arg(&out)
            .assert()
            .success();
    };
    let plot = || {
        bin()
            .args(["plot"])
            .arg(&out)
            .args(["--kind", "band", "--lna", "--out"])
            .arg(dir.path().join("b.svg"))
            .output()
            .unwrap()
    };
    lna(&[]);
    let o = plot();
    assert_eq!(o.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&o.stderr).contains("was solved for another run"));
    lna(&["--set", "init.counts=[20,500,500]"]);
    assert!(plot().status.success());
}

#[test]
fn a_controlled_task_that_starts_empty_stays_empty() {
    // Example 1 under control from counts [N/2, 0, N/2]: task 1's
    // controlled entries carry [n_1 >= 1] (§6.3), so no trial ever recruits
    // into it. Before, the LNA's mean did (Y_1 near 0.68 at t = 5 against 0
    // in every trial, and E[rmse^2] 40 times too small); now its mean and
    // variance stay 0, and the predicted tracking error is the trials'.
    let text = "t_end = 5.0\ndt_out = 0.25\n[init]\ncounts = [1000, 0, 1000]\n[ssa]\nfloor = \"off\"\n[model]\npreset = \"example1\"\n[control]\ngains = { \"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4 }\n";
    let sw = sweep(text, &[]);
    let plan = &sw.cells[0].plan;
    let l = cell_lna(0, plan).unwrap();
    for k in 0..l.sol.times.len() {
        assert_eq!(
            l.sol.mean_at(k)[1],
            0.0,
            "mean of Y_1 at t = {}",
            l.sol.times[k]
        );
        assert_eq!(
            l.sol.var(k, 1, l.n),
            0.0,
            "var of Y_1 at t = {}",
            l.sol.times[k]
        );
    }
    let (var, _, mse) = sample_variance(plan, 200, 71);
    let m = plan.n_species();
    assert!(
        (0..plan.t_grid.len()).all(|k| var[k * m + 1] == 0.0),
        "some trial recruited into the empty task"
    );
    // Exploration into task 1 ("10": from task 0) from task 0, empty
    // too, cannot refill it.
    let sw = sweep(
        &text
            .replace("counts = [1000, 0, 1000]", "counts = [0, 0, 2000]")
            .replace(
                "preset = \"example1\"\n",
                "preset = \"example1\"\nexploration = { rates = { \"10\" = 0.1 } }\n",
            ),
        &[],
    );
    let l2 = cell_lna(0, &sw.cells[0].plan).unwrap();
    let last = l2.sol.times.len() - 1;
    assert_eq!(l2.sol.mean_at(last)[1], 0.0, "task 1 from an empty task 0");
    let z = (l.mse - mse.0) / mse.1;
    eprintln!(
        "empty controlled task: E[rmse^2] LNA {:.4e} against {:.4e} (SE {:.1e}), z = {z:.2}",
        l.mse, mse.0, mse.1
    );
    assert!(
        (l.mse - mse.0).abs() <= 5.0 * mse.1 + 0.02 * mse.0,
        "E[rmse^2]: LNA {:.4e}, trials {:.4e} (SE {:.1e})",
        l.mse,
        mse.0,
        mse.1
    );
}

#[test]
fn predictions_past_a_fractions_range_are_marked() {
    // Example 1 open loop is a centre: the LNA's variance grows without
    // bound (phase diffusion, §13) and passes y (1 - y), which no fraction's
    // variance can. The rows past it are marked, and `ensemble lna` says
    // from when; the short runs of the other tests stay within.
    let sw = sweep(
        "t_end = 100.0\ndt_out = 0.5\n[init]\ncounts = [2, 50, 50]\n[model]\npreset = \"example1\"\n",
        &[],
    );
    let l = cell_lna(0, &sw.cells[0].plan).unwrap();
    let (k, i) = l
        .sol
        .first_beyond(l.n)
        .expect("a centre's variance passes y (1 - y)");
    let y = l.sol.mean_at(k)[i];
    assert!(
        l.sol.times[k] > 1.0 && l.sol.var(k, i, l.n) > y * (1.0 - y),
        "first beyond at t = {}, task {i}",
        l.sol.times[k]
    );
    assert!((0..k).all(|q| (0..3).all(|j| l.sol.within_bounds(q, j, l.n))));
    let short = sweep(&format!("{BASE}[model]\npreset = \"example1\"\n"), &[]);
    let ls = cell_lna(0, &short.cells[0].plan).unwrap();
    assert_eq!(ls.sol.first_beyond(ls.n), None);
    let dir = tempfile::tempdir().unwrap();
    let done = common::bin()
        .args(["lna", &common::spec("ssa1"), "--out"])
        .arg(dir.path())
        .assert()
        .success();
    let text = String::from_utf8_lossy(&done.get_output().stdout);
    assert!(text.contains("beyond the LNA's range from t = "), "{text}");
    let lna = ensemble::output::read_parquet(&dir.path().join("lna.parquet")).unwrap();
    let within = lna.column("within_bounds").unwrap().bool().unwrap();
    assert_eq!(within.get(0), Some(true));
    assert!(within.iter().any(|v| v == Some(false)));
}
