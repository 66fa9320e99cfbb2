//! The macro-discrete engines against truth (MODEL.md §4-6): mean fields,
//! the exact first-event law, conservation, and the controlled network under
//! Extrande against its mean-field ODE. Fixed seeds; tolerances in standard
//! errors, printed on failure.

use crate::common;

use common::resolve as sweep;
use ensemble::engine::StopReason;
use ensemble::model::ode::{solve_closed_loop, solve_replicator, ClosedLoop, Tolerances};
use ensemble::plan::{recorder, CellPlan, Scratch};
use ensemble::rng::{trial_rng, trial_seed};

/// Mean and SE of fractions over runs: (mean, se), `grid x m` each.
pub(crate) fn ensemble_stats(plan: &CellPlan, runs: u64, master: u64) -> (Vec<f64>, Vec<f64>) {
    let m = plan.n_species();
    let k1 = plan.t_grid.len();
    let n = plan.n_total as f64;
    let mut s1 = vec![0.0; k1 * m];
    let mut s2 = vec![0.0; k1 * m];
    let mut sc = Scratch::default();
    for r in 0..runs {
        let mut rng = trial_rng(trial_seed(master, "stats", r));
        let out = plan.run(&mut rng, &mut sc);
        assert_eq!(out.stop, StopReason::TEnd);
        let rec = recorder(&sc);
        for q in 0..k1 * m {
            let y = rec.counts[q] as f64 / n;
            s1[q] += y;
            s2[q] += y * y;
        }
    }
    let rf = runs as f64;
    let mean: Vec<f64> = s1.iter().map(|s| s / rf).collect();
    let se: Vec<f64> = s2
        .iter()
        .zip(&mean)
        .map(|(s, mu)| ((s / rf - mu * mu) * rf / (rf - 1.0)).max(0.0).sqrt() / rf.sqrt())
        .collect();
    (mean, se)
}

/// max over t <= 10 and tasks of |mean - ode| - slack, in units of SE.
pub(crate) fn agreement(
    plan: &CellPlan,
    mean: &[f64],
    se: &[f64],
    ode: &[f64],
    slack: f64,
) -> (f64, String) {
    let m = plan.n_species();
    let mut worst = 0.0f64;
    let mut at = String::new();
    for (k, &t) in plan.t_grid.iter().enumerate() {
        if t > 10.0 + 1e-9 || k == 0 {
            continue;
        }
        for i in 0..m {
            let q = k * m + i;
            let z = ((mean[q] - ode[q]).abs() - slack).max(0.0) / se[q].max(1e-12);
            if z > worst {
                worst = z;
                at = format!(
                    "t = {t}, task {i}: mean {:.5}, ODE {:.5}, SE {:.2e}, slack {slack:.1e}",
                    mean[q], ode[q], se[q]
                );
            }
        }
    }
    (worst, at)
}

fn sample(k: &[f64], m: usize, y0: &[f64], t: &[f64]) -> Vec<f64> {
    let tr = solve_replicator(k, m, y0, *t.last().unwrap(), Tolerances::default()).unwrap();
    sample_at(&tr, t, m)
}

/// `tr` at the times `t`, `t.len() x m` values.
pub(crate) fn sample_at(tr: &ensemble::model::ode::Trajectory, t: &[f64], m: usize) -> Vec<f64> {
    let mut out = vec![0.0; t.len() * m];
    for (q, &tq) in t.iter().enumerate() {
        tr.eval(tq, &mut out[q * m..(q + 1) * m]);
    }
    out
}

const EX1: &str = "t_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\n[init]\nN = 5000\n";
const EX2: &str = "t_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example2\"\n[init]\nN = 5000\n";

#[test]
fn pairwise_follows_the_antisymmetric_mean_field() {
    for (name, text) in [("example1", EX1), ("example2", EX2)] {
        let sw = sweep(text, &[]);
        let plan = &sw.cells[0].plan;
        let model = plan.model.as_ref().unwrap();
        let y0: Vec<f64> = ensemble::plan::initial_counts(&sw.spec, model)
            .unwrap()
            .iter()
            .map(|&c| c as f64 / 5000.0)
            .collect();
        let (mean, se) = ensemble_stats(plan, 200, 17);
        let mf = sample(&model.pairwise_mean_field().k, model.m, &y0, &plan.t_grid);
        let (z, at) = agreement(plan, &mean, &se, &mf, 0.0);
        assert!(
            z <= 4.0,
            "{name}: pairwise SSA vs K - K^T mean field: {z:.2} SE at {at}"
        );
        // And it is far from the replicator with K (the paper's claim fails).
        let rep = sample(&model.k, model.m, &y0, &plan.t_grid);
        let (zr, at) = agreement(plan, &mean, &se, &rep, 0.0);
        assert!(zr > 10.0, "{name}: pairwise SSA should not follow the replicator with K, but is within {zr:.1} SE ({at})");
    }
}

#[test]
fn triadic_follows_the_replicator() {
    for (name, text) in [("example1", EX1), ("example2", EX2)] {
        let sw = sweep(text, &["ssa.network=\"triadic\""]);
        let plan = &sw.cells[0].plan;
        let model = plan.model.as_ref().unwrap();
        let y0: Vec<f64> = ensemble::plan::initial_counts(&sw.spec, model)
            .unwrap()
            .iter()
            .map(|&c| c as f64 / 5000.0)
            .collect();
        let (mean, se) = ensemble_stats(plan, 200, 23);
        let rep = sample(&model.k, model.m, &y0, &plan.t_grid);
        let (z, at) = agreement(plan, &mean, &se, &rep, 2.0 / 5000.0);
        assert!(
            z <= 4.0,
            "{name}: triadic SSA vs replicator: {z:.2} SE beyond 2/N at {at}"
        );
    }
}

#[test]
fn triadic_with_replacement_has_the_exact_drift_at_small_n() {
    // With replacement the drift equals F(Y) at every N (§5); N = 60, many runs.
    let text = "t_end = 2.0\ndt_out = 0.5\n[model]\npreset = \"example2\"\n[init]\nN = 60\n[ssa]\nnetwork = \"triadic\"\ntriadic_sampling = \"with_replacement\"\nfloor = \"off\"\n";
    let sw = sweep(text, &[]);
    let plan = &sw.cells[0].plan;
    let model = plan.model.as_ref().unwrap();
    let y0: Vec<f64> = ensemble::plan::initial_counts(&sw.spec, model)
        .unwrap()
        .iter()
        .map(|&c| c as f64 / 60.0)
        .collect();
    let (mean, se) = ensemble_stats(plan, 4000, 5);
    let rep = sample(&model.k, model.m, &y0, &plan.t_grid);
    // Only the first output step is a pure drift test (nonlinearity enters later).
    let m = model.m;
    for i in 0..m {
        let q = m + i; // t = 0.5
        let z = (mean[q] - rep[q]).abs() / se[q];
        assert!(
            z < 4.5,
            "task {i} at t = 0.5: mean {:.5} ODE {:.5} SE {:.2e} ({z:.2} SE)",
            mean[q],
            rep[q],
            se[q]
        );
    }
}

#[test]
fn first_event_time_is_exponential_with_rate_a0() {
    // From the fixed state [2, 50, 50] of SSA1 the total propensity is
    // a0 = sum_c c * n_i n_j; the first event time must be Exp(a0) (KS test).
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/ssa1.toml")).unwrap();
    let sw = sweep(&text, &["t_end=1.0", "dt_out=0.1", "ssa.floor=\"off\""]);
    let plan = &sw.cells[0].plan;
    let (n0, n1, n2) = (2.0, 50.0, 50.0);
    let a0 = 0.004 * n1 * n0 + 0.0004 * n1 * n2 + 0.003 * n2 * n0 + 0.0008 * n1 * n2;
    let mut sc = Scratch::default();
    let runs = 4000;
    let mut times: Vec<f64> = (0..runs)
        .map(|r| {
            let mut rng = trial_rng(trial_seed(99, "ks", r));
            let out = plan.run(&mut rng, &mut sc);
            out.t_first_event.unwrap_or(f64::INFINITY)
        })
        .collect();
    times.sort_by(f64::total_cmp);
    let nf = runs as f64;
    let mut d = 0.0f64;
    for (q, &t) in times.iter().enumerate() {
        let cdf = if t.is_finite() {
            1.0 - (-a0 * t).exp()
        } else {
            1.0
        };
        d = d
            .max((cdf - q as f64 / nf).abs())
            .max(((q + 1) as f64 / nf - cdf).abs());
    }
    // Critical value at alpha = 0.001: 1.95 / sqrt(n).
    let crit = 1.95 / nf.sqrt();
    assert!(
        d < crit,
        "KS distance {d:.4} >= {crit:.4} (a0 = {a0}, mean first time {:.4} vs 1/a0 = {:.4})",
        times.iter().filter(|t| t.is_finite()).sum::<f64>() / nf,
        1.0 / a0
    );
}

#[test]
fn counts_stay_non_negative_and_n_is_conserved() {
    for sets in [
        vec!["ssa.floor=\"off\""],
        vec!["ssa.floor=\"reject\""],
        vec!["ssa.floor=\"mask\""],
        vec!["ssa.network=\"triadic\"", "ssa.floor=\"off\""],
    ] {
        let text = "t_end = 30.0\ndt_out = 0.1\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 5, 13]\n";
        let sw = sweep(text, &sets);
        let plan = &sw.cells[0].plan;
        let mut sc = Scratch::default();
        let mut floor_violations = 0;
        for r in 0..200 {
            let mut rng = trial_rng(trial_seed(3, "conserve", r));
            let out = plan.run(&mut rng, &mut sc);
            let rec = recorder(&sc);
            for row in rec.counts.chunks(3) {
                assert!(
                    row.iter().all(|&c| c >= 0),
                    "{sets:?}: negative count {row:?}"
                );
                assert_eq!(
                    row.iter().sum::<i64>(),
                    20,
                    "{sets:?}: N not conserved {row:?}"
                );
                if row.contains(&0) {
                    floor_violations += 1;
                }
            }
            if sets[0].contains("off") {
                if let Some(t) = out.t_extinct {
                    assert!(out.extinct_task.is_some() && t <= 30.0);
                }
            }
        }
        if !sets.iter().any(|s| s.contains("off")) {
            assert_eq!(
                floor_violations, 0,
                "{sets:?}: a task reached 0 under the floor"
            );
        }
    }
}

#[test]
fn reject_and_mask_floors_agree_in_law() {
    // A rejected event is a self-loop: the state process is the same in law.
    let text =
        "t_end = 20.0\ndt_out = 1.0\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 5, 13]\n";
    let mut means = Vec::new();
    for floor in ["reject", "mask"] {
        let sw = sweep(text, &[&format!("ssa.floor=\"{floor}\"")]);
        let (mean, se) = ensemble_stats(
            &sw.cells[0].plan,
            3000,
            if floor == "reject" { 1 } else { 2 },
        );
        means.push((mean, se));
    }
    for q in 0..means[0].0.len() {
        let d = (means[0].0[q] - means[1].0[q]).abs();
        let s = (means[0].1[q].powi(2) + means[1].1[q].powi(2)).sqrt();
        assert!(
            d <= 4.5 * s.max(1e-9),
            "point {q}: reject {:.4} mask {:.4} (SE {s:.2e})",
            means[0].0[q],
            means[1].0[q]
        );
    }
}

#[test]
fn controlled_extrande_tracks_its_mean_field_at_n_1020() {
    // MODEL.md §6.4: SSA1c gains at N = 1020 (G = 1020 alpha), n0 = [20, 500, 500],
    // 50 runs, grid 0.5: RMSE of the ensemble mean against the controlled
    // pairwise mean-field ODE about 3e-4; we require < 0.01 and report frozen.
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/ssa1c.toml")).unwrap();
    let mut rmse = Vec::new();
    for method in ["extrande", "frozen"] {
        let sw = sweep(
            &text,
            &[
                "init.counts=[20,500,500]",
                "dt_out=0.5",
                &format!("control.method=\"{method}\""),
            ],
        );
        let plan = &sw.cells[0].plan;
        let model = plan.model.as_ref().unwrap();
        let (mean, _se) = ensemble_stats(plan, 50, 31);
        let m = 3;
        let reference =
            solve_replicator(&model.k, m, &model.y0, 100.0, Tolerances::default()).unwrap();
        let alpha = [(1, 0, 0.03), (1, 2, 0.003), (2, 0, 0.0225), (2, 1, 0.006)];
        let mut g = vec![0.0; 9];
        for (i, j, a) in alpha {
            g[i * 3 + j] = 1020.0 * a;
        }
        let y0 = [20.0 / 1020.0, 500.0 / 1020.0, 500.0 / 1020.0];
        let mf = solve_closed_loop(
            ClosedLoop::PairwiseMeanField,
            &[0.0; 9],
            &g,
            m,
            &reference,
            &y0,
            100.0,
            Tolerances::default(),
        )
        .unwrap();
        let mut s = 0.0;
        let mut y = [0.0; 3];
        for (k, &t) in plan.t_grid.iter().enumerate() {
            mf.eval(t, &mut y);
            for i in 0..m {
                s += (mean[k * m + i] - y[i]).powi(2);
            }
        }
        rmse.push((s / (plan.t_grid.len() * m) as f64).sqrt());
    }
    eprintln!("ensemble-mean RMSE against the controlled pairwise mean field at N = 1020: extrande {:.2e}, frozen {:.2e}", rmse[0], rmse[1]);
    assert!(
        rmse[0] < 0.01,
        "extrande RMSE {:.2e} >= 0.01 (frozen: {:.2e})",
        rmse[0],
        rmse[1]
    );
}

#[test]
fn same_seed_same_trajectory() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/ssa1c.toml")).unwrap();
    let sw = sweep(&text, &[]);
    let plan = &sw.cells[0].plan;
    let mut a = Scratch::default();
    let mut b = Scratch::default();
    let oa = plan.run(&mut trial_rng(12345), &mut a);
    // Another trial in between on b must not matter.
    plan.run(&mut trial_rng(1), &mut b);
    let ob = plan.run(&mut trial_rng(12345), &mut b);
    assert_eq!(oa, ob);
    assert_eq!(recorder(&a).counts, recorder(&b).counts);
}

#[test]
fn controlled_triadic_tracks_the_controlled_replicator() {
    // The controlled triadic network's mean field is the controlled replicator
    // (§5, §6.2), up to the O(1/N) finite-size terms of §5.
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/ssa1c.toml")).unwrap();
    let sw = sweep(
        &text,
        &[
            "init.counts=[20,500,500]",
            "dt_out=0.5",
            "ssa.network=\"triadic\"",
            "t_end=50.0",
        ],
    );
    let plan = &sw.cells[0].plan;
    let model = plan.model.as_ref().unwrap();
    let (mean, _se) = ensemble_stats(plan, 50, 41);
    let reference = solve_replicator(&model.k, 3, &model.y0, 50.0, Tolerances::default()).unwrap();
    let mut g = vec![0.0; 9];
    for (i, j, a) in [(1, 0, 0.03), (1, 2, 0.003), (2, 0, 0.0225), (2, 1, 0.006)] {
        g[i * 3 + j] = 1020.0 * a;
    }
    let y0 = [20.0 / 1020.0, 500.0 / 1020.0, 500.0 / 1020.0];
    let cl = solve_closed_loop(
        ClosedLoop::Replicator,
        &[0.0; 9],
        &g,
        3,
        &reference,
        &y0,
        50.0,
        Tolerances::default(),
    )
    .unwrap();
    let mut s = 0.0;
    let mut y = [0.0; 3];
    for (k, &t) in plan.t_grid.iter().enumerate() {
        cl.eval(t, &mut y);
        for i in 0..3 {
            s += (mean[k * 3 + i] - y[i]).powi(2);
        }
    }
    let rmse = (s / (plan.t_grid.len() * 3) as f64).sqrt();
    eprintln!(
        "controlled triadic vs controlled replicator at N = 1020: RMSE of the mean {rmse:.2e}"
    );
    assert!(rmse < 0.01, "RMSE {rmse:.2e}");
}

/// `switch_rate` is a trial's task switches per robot per unit of reference
/// time, `events / (N t_end)`, and its mean is the mean field's switching:
/// an open-loop pairwise network at N = 10,200 moves
/// `sum over edges |K_ij| Y_i Y_j` robots per robot and unit of time, here
/// averaged along the K - K^T mean field from the initial fractions (the
/// finite-N corrections are O(1/N), about 1e-4 of the rate, well below the
/// SE).
#[test]
fn switch_rate_is_the_mean_fields_switching() {
    use ensemble::output::{f64_col, read_parquet, u64_col};
    let text = "name = \"switching\"\nengine = \"ssa\"\nreplicates = 24\nseed = 5\nt_end = 5.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\n[init]\nN = 10200\n";
    let dir = tempfile::tempdir().unwrap();
    let spec = common::write(dir.path(), "switching.toml", text);
    let out = dir.path().join("out");
    common::sweep(&spec, &out, &["--quiet"]).assert().success();
    let trials = read_parquet(&out.join("trials.parquet")).unwrap();
    let events = u64_col(&trials, "events").unwrap();
    let rate = f64_col(&trials, "switch_rate").unwrap();
    let (n, t_end) = (10200.0, 5.0);
    for (e, r) in events.iter().zip(&rate) {
        assert_eq!(
            *r,
            *e as f64 / (n * t_end),
            "switch_rate is events / (N t_end)"
        );
    }
    let runs = rate.len() as f64;
    let mean = rate.iter().sum::<f64>() / runs;
    let var = rate.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (runs - 1.0);
    let se = (var / runs).sqrt();

    let sw = sweep(text, &[]);
    let model = sw.cells[0].plan.model.as_ref().unwrap();
    let y0: Vec<f64> = ensemble::plan::initial_counts(&sw.spec, model)
        .unwrap()
        .iter()
        .map(|&c| c as f64 / n)
        .collect();
    let steps = 2000;
    let t: Vec<f64> = (0..=steps)
        .map(|q| q as f64 * t_end / steps as f64)
        .collect();
    let m = model.m;
    let y = sample(&model.pairwise_mean_field().k, m, &y0, &t);
    let switching = |q: usize| -> f64 {
        model
            .edges()
            .iter()
            .map(|&(i, j)| model.kij(i, j).abs() * y[q * m + i] * y[q * m + j])
            .sum()
    };
    // Trapezoid rule over the fine grid, divided by t_end.
    let h = t_end / steps as f64;
    let integral: f64 = (0..steps)
        .map(|q| 0.5 * h * (switching(q) + switching(q + 1)))
        .sum();
    let expected = integral / t_end;
    let z = (mean - expected).abs() / se;
    eprintln!("switch_rate: mean {mean:.6}, mean field {expected:.6}, SE {se:.2e}, z {z:.2}");
    assert!(
        z <= 4.5,
        "mean switch_rate {mean:.6} against the mean field's {expected:.6}: {z:.2} SE (SE {se:.2e}, {runs} trials)"
    );
}
