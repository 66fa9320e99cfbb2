//! Exploration (MODEL.md §11) against truth: the closed forms of §11.2, the
//! Hopf point of Example 2's replicator, laws of large numbers of the SSA
//! with exploration (pairwise, triadic, controlled) against their ODEs, the
//! micro engine against the SSA, extinction without the floor, and the spec's
//! errors. Fixed seeds; tolerances in standard errors, printed on failure.

use crate::common;
use crate::ssa::{agreement, ensemble_stats, sample_at as sample};

use common::resolve as sweep;
use ensemble::engine::StopReason;
use ensemble::model::explore::{analyze_model, scan, Exploration, Field, ScanKey};
use ensemble::model::ode::{solve_closed_loop_explore, solve_replicator, ClosedLoop, Tolerances};
use ensemble::model::{example2_k, Model};
use ensemble::plan::{recorder, Scratch};
use ensemble::rng::{trial_rng, trial_seed};

fn example2(mu: f64) -> Model {
    Model::new(
        example2_k(mu),
        vec![0.1, 0.2, 0.4, 0.3],
        (0..4).map(|i| i.to_string()).collect(),
        "example2".into(),
    )
    .unwrap()
}

#[test]
fn example2_hopf_point_is_three_mu_over_sixteen() {
    // §11.2: simplex eigenvalues (mu ± i)/4 − 4ε/3 and −(1 + mu)/4 − 4ε/3 at the
    // uniform point, so the replicator's complex pair crosses at ε* = 3 mu / 16.
    for mu in [0.01, 0.05] {
        let md = example2(mu);
        let values: Vec<f64> = (0..=10).map(|q| q as f64 * 0.04 * mu).collect();
        let sc = scan(&md, ScanKey::Epsilon, &values, false, 3000.0).unwrap();
        let want = 3.0 * mu / 16.0;
        assert_eq!(sc.hopf.len(), 1, "mu = {mu}: Hopf points {:?}", sc.hopf);
        assert!(
            (sc.hopf[0] - want).abs() < 1e-6,
            "mu = {mu}: Hopf point {} against 3 mu / 16 = {want}",
            sc.hopf[0]
        );
        for p in &sc.points {
            let shift = 4.0 * p.value / 3.0;
            for e in &p.equilibrium {
                assert!(
                    (e - 0.25).abs() < 1e-10,
                    "ε = {}: equilibrium {:?}",
                    p.value,
                    p.equilibrium
                );
            }
            let want = [
                [mu / 4.0 - shift, 0.25],
                [mu / 4.0 - shift, -0.25],
                [-(1.0 + mu) / 4.0 - shift, 0.0],
            ];
            for w in want {
                assert!(
                    p.simplex
                        .iter()
                        .any(|e| (e[0] - w[0]).abs() < 1e-10 && (e[1] - w[1]).abs() < 1e-10),
                    "ε = {}: expected {w:?} among {:?}",
                    p.value,
                    p.simplex
                );
            }
        }
        // The replicator's uniform point: below ε* its complex pair grows
        // while the third direction decays (a saddle-focus, the unstable
        // focus of §11.2 within a stable direction), above it a stable focus.
        for p in &sc.points {
            let want = if p.value < want - 1e-9 {
                "saddle-focus"
            } else if p.value > want + 1e-9 {
                "stable focus"
            } else {
                continue;
            };
            assert_eq!(p.classification, want, "ε = {}: {:?}", p.value, p.simplex);
        }
        // The pairwise mean field (K − Kᵀ): a stable focus for every ε > 0,
        // no Hopf point.
        let pw = scan(&md, ScanKey::Epsilon, &values, true, 1000.0).unwrap();
        assert!(
            pw.hopf.is_empty(),
            "mu = {mu}: pairwise mean field Hopf points {:?}",
            pw.hopf
        );
        for p in pw.points.iter().filter(|p| p.value > 0.0) {
            assert_eq!(
                p.classification, "stable focus",
                "pairwise ε = {}: {:?}",
                p.value, p.simplex
            );
            assert!(
                !p.limit_cycle,
                "pairwise ε = {}: amplitude {}",
                p.value, p.amplitude
            );
        }
    }
}

#[test]
fn example2_cycle_shrinks_towards_the_hopf_point() {
    // §11.2 (mu = 0.01): max |Y_i − 1/4| on the cycle is 0.120 at ε = 0 and
    // 0.081 at ε*/2; beyond ε* the run ends at the stable focus.
    let md = example2(0.01);
    let es = 3.0 * 0.01 / 16.0;
    let sc = scan(
        &md,
        ScanKey::Epsilon,
        &[0.0, es / 2.0, 2.0 * es],
        false,
        8000.0,
    )
    .unwrap();
    let amp: Vec<f64> = sc.points.iter().map(|p| p.amplitude).collect();
    assert!(
        sc.points[0].limit_cycle && sc.points[1].limit_cycle,
        "{amp:?}"
    );
    assert!(
        (amp[0] - 0.120).abs() < 0.003,
        "amplitude at ε = 0: {} against 0.120",
        amp[0]
    );
    assert!(
        (amp[1] - 0.081).abs() < 0.003,
        "amplitude at ε*/2: {} against 0.081",
        amp[1]
    );
    assert!(
        !sc.points[2].limit_cycle && amp[2] < 1e-3,
        "amplitude at 2ε*: {}",
        amp[2]
    );
}

#[test]
fn example1_equilibrium_moves_with_epsilon_and_stays_a_zero_of_the_field() {
    // No closed form (§11.2): continuation from [4, 15, 40]/59 and Newton from
    // a lattice must agree, and the field must vanish there.
    let text = "[model]\npreset = \"example1\"\nexploration = { epsilon = 0.05 }\n";
    let spec: ensemble::model::ModelSpec = toml::from_str::<toml::Table>(text).unwrap()["model"]
        .clone()
        .try_into()
        .unwrap();
    let md = Model::from_spec(&spec).unwrap();
    let a = analyze_model(&md, false).unwrap();
    let rep = a.exploration.as_ref().unwrap();
    assert!(rep.method.starts_with("continuation"), "{}", rep.method);
    assert_eq!(
        rep.interior_equilibria.len(),
        1,
        "{:?}",
        rep.interior_equilibria
    );
    let y = &a.equilibrium;
    for (p, q) in y.iter().zip(&rep.interior_equilibria[0]) {
        assert!(
            (p - q).abs() < 1e-10,
            "{y:?} against {:?}",
            rep.interior_equilibria[0]
        );
    }
    let f = Field::of_model(&md, false).unwrap();
    let mut dy = [0.0; 3];
    f.rhs(y, &mut dy);
    assert!(dy.iter().all(|v| v.abs() < 1e-13), "F(y*) = {dy:?}");
    let base = [4.0 / 59.0, 15.0 / 59.0, 40.0 / 59.0];
    assert!(
        y.iter().zip(&base).any(|(a, b)| (a - b).abs() > 1e-3),
        "{y:?} did not move"
    );
    // A centre at ε = 0 becomes a stable focus: the exploration damps it.
    assert_eq!(a.classification, "stable focus");
}

fn model_of(text: &str) -> Model {
    let spec: ensemble::model::ModelSpec = toml::from_str::<toml::Table>(text).unwrap()["model"]
        .clone()
        .try_into()
        .unwrap();
    Model::from_spec(&spec).unwrap()
}

#[test]
fn a_line_of_equilibria_is_not_reported_as_one_and_large_rates_converge() {
    // Example 2's pairwise mean field (K − Kᵀ) with the one rate m_02: its
    // equilibria satisfy Y0 = Y2 and Y3 = Y1 + m_02, a line, so the
    // reduced Jacobian is singular there and no point is "the" equilibrium.
    let md =
        model_of("[model]\npreset = \"example2\"\nexploration = { rates = { \"02\" = 0.1 } }\n");
    let a = analyze_model(&md, true).unwrap();
    assert!(
        !a.isolated && a.null_space_dim == 1 && a.classification == "non-isolated",
        "isolated {} null {} {}",
        a.isolated,
        a.null_space_dim,
        a.classification
    );
    // With the replicator of K itself the same rate leaves an isolated one.
    let b = analyze_model(&md, false).unwrap();
    assert!(b.isolated && b.null_space_dim == 0, "{}", b.classification);
    // Exploration far faster than the payoff: Newton's residual is judged
    // against the rates too (it was against max |K| alone, and every start
    // was refused above about 1e6 times max |K|). Near the uniform point.
    let c = analyze_model(
        &model_of("[model]\npreset = \"example1\"\nexploration = { epsilon = 1e7 }\n"),
        false,
    )
    .unwrap();
    assert!(c.isolated, "{}", c.classification);
    for v in &c.equilibrium {
        assert!((v - 1.0 / 3.0).abs() < 1e-5, "{:?}", c.equilibrium);
    }
}

#[test]
fn eigen_mutator_keeps_the_uniform_point_and_has_a_hopf_point() {
    // §11.3: with Example 2's K shifted by mu on every column (so that f >= 0)
    // the uniform Q is doubly stochastic and the uniform point stays an
    // equilibrium; q = 0 is the replicator (same spectrum as analyze).
    let mu = 0.01;
    let mut md = example2(mu);
    md.exploration = Some(Exploration::eigen_uniform(0.0, &md.k, 4));
    let a0 = analyze_model(&md, false).unwrap();
    let plain = ensemble::model::analysis::analyze(&md.k, 4).unwrap();
    for (x, y) in a0
        .eigenvalues
        .simplex
        .iter()
        .zip(&plain.eigenvalues.simplex)
    {
        assert!(
            (x[0] - y[0]).abs() < 1e-12 && (x[1] - y[1]).abs() < 1e-12,
            "{x:?} against {y:?}"
        );
    }
    assert_eq!(a0.exploration.as_ref().unwrap().shift, Some(vec![mu; 4]));
    let values: Vec<f64> = (0..=20).map(|q| q as f64 * 0.001).collect();
    let sc = scan(&md, ScanKey::Q, &values, false, 2000.0).unwrap();
    assert_eq!(sc.hopf.len(), 1, "{:?}", sc.hopf);
    let qs = sc.hopf[0];
    for p in &sc.points {
        assert!(
            p.equilibrium.iter().all(|e| (e - 0.25).abs() < 1e-10),
            "{:?}",
            p.equilibrium
        );
        // Unstable before the crossing, stable after.
        assert_eq!(
            p.focus_re > 0.0,
            p.value < qs,
            "q = {}: focus re {}",
            p.value,
            p.focus_re
        );
    }
}

/// The fractions of the cell's initial counts.
fn y0_of(sw: &ensemble::sweep::Sweep) -> Vec<f64> {
    let plan = &sw.cells[0].plan;
    let model = plan.model.as_ref().unwrap();
    let n = plan.n_total as f64;
    ensemble::plan::initial_counts(&sw.spec, model)
        .unwrap()
        .iter()
        .map(|&c| c as f64 / n)
        .collect()
}

const EX1: &str = "t_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\nexploration = { epsilon = 0.3 }\n[init]\nN = 5000\n";
const EX2: &str = "t_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example2\"\n[model.exploration.rates]\n\"01\" = 0.2\n\"20\" = 0.1\n\"32\" = 0.3\n\"13\" = 0.05\n[init]\nN = 5000\n";

#[test]
fn ssa_with_exploration_follows_its_mean_field() {
    // §11.1: pairwise (K − Kᵀ) and triadic (K) networks with first-order
    // exploration channels, N = 5000, 200 runs, t <= 10: within 4 SE + 2/N.
    for (name, text) in [("example1", EX1), ("example2", EX2)] {
        for (net, pairwise) in [("pairwise", true), ("triadic", false)] {
            let sw = sweep(text, &[&format!("ssa.network=\"{net}\"")]);
            let plan = &sw.cells[0].plan;
            let model = plan.model.as_ref().unwrap();
            let y0 = y0_of(&sw);
            let (mean, se) = ensemble_stats(plan, 200, 41);
            let f = Field::of_model(model, pairwise).unwrap();
            let ode = sample(
                &f.solve(&y0, 10.0, Tolerances::default()).unwrap(),
                &plan.t_grid,
                model.m,
            );
            let (z, at) = agreement(plan, &mean, &se, &ode, 2.0 / 5000.0);
            assert!(
                z <= 4.0,
                "{name} {net} with exploration: {z:.2} SE beyond 2/N at {at}"
            );
            // Without the exploration term the ODE is far off: the test can fail.
            let plain = Field::of_model(
                &Model {
                    exploration: None,
                    ..model.clone()
                },
                pairwise,
            )
            .unwrap();
            let ode0 = sample(
                &plain.solve(&y0, 10.0, Tolerances::default()).unwrap(),
                &plan.t_grid,
                model.m,
            );
            let (z0, at0) = agreement(plan, &mean, &se, &ode0, 2.0 / 5000.0);
            assert!(
                z0 > 8.0,
                "{name} {net}: the ODE without exploration is within {z0:.1} SE ({at0})"
            );
        }
    }
}

#[test]
fn controlled_ssa_with_exploration_tracks_its_closed_loop() {
    // Extrande with constant exploration channels in its bound: the ensemble
    // mean at N = 5000 against the controlled pairwise mean field with the
    // exploration term, t <= 10, 4 SE + 2/N.
    let text = format!(
        "{EX1}[ssa]\nfloor = \"reject\"\n[control]\ngains = {{ \"10\" = 2.0, \"12\" = 0.2, \"20\" = 1.5, \"21\" = 0.4 }}\n"
    );
    let sw = sweep(&text, &[]);
    let plan = &sw.cells[0].plan;
    let model = plan.model.as_ref().unwrap();
    let y0 = y0_of(&sw);
    let (mean, se) = ensemble_stats(plan, 200, 43);
    let reference = solve_replicator(&model.k, 3, &model.y0, 10.0, Tolerances::default()).unwrap();
    let mut g = vec![0.0; 9];
    for (i, j, v) in [(1, 0, 2.0), (1, 2, 0.2), (2, 0, 1.5), (2, 1, 0.4)] {
        g[i * 3 + j] = v;
    }
    let rates = model
        .exploration
        .as_ref()
        .unwrap()
        .rates()
        .unwrap()
        .to_vec();
    let cl = |explore: &[f64]| {
        let tr = solve_closed_loop_explore(
            ClosedLoop::PairwiseMeanField,
            &[0.0; 9],
            &g,
            &[],
            explore,
            3,
            &reference,
            &y0,
            10.0,
            Tolerances::default(),
        )
        .unwrap();
        sample(&tr, &plan.t_grid, 3)
    };
    let (z, at) = agreement(plan, &mean, &se, &cl(&rates), 2.0 / 5000.0);
    assert!(
        z <= 4.0,
        "controlled with exploration: {z:.2} SE beyond 2/N at {at}"
    );
    let (z0, at0) = agreement(plan, &mean, &se, &cl(&[]), 2.0 / 5000.0);
    assert!(
        z0 > 8.0,
        "the closed loop without exploration is within {z0:.1} SE ({at0})"
    );
}

#[test]
fn exploration_lowers_extinction_without_the_floor() {
    // Example 1, N = 51, floor off, t = 100: some task dies in almost every
    // run without exploration; exploration brings tasks back before they die.
    let text = "t_end = 100.0\ndt_out = 1.0\n[model]\npreset = \"example1\"\nexploration = { epsilon = 0.0 }\n[init]\nN = 51\n[ssa]\nfloor = \"off\"\n";
    let runs = 300;
    let mut out = Vec::new();
    for eps in [0.0, 0.2, 0.8] {
        let sw = sweep(text, &[&format!("model.exploration.epsilon={eps}")]);
        let plan = &sw.cells[0].plan;
        let mut sc = Scratch::default();
        let mut dead = 0;
        for r in 0..runs {
            let o = plan.run(&mut trial_rng(trial_seed(5, "extinction", r)), &mut sc);
            assert!(
                matches!(o.stop, StopReason::TEnd | StopReason::Absorbing),
                "{:?}",
                o.stop
            );
            dead += o.t_extinct.is_some() as u64;
        }
        out.push((eps, dead, ensemble::stats::wilson95(dead, runs)));
    }
    eprintln!("extinct by t = 100 (of {runs}): {out:?}");
    let (first, last) = (out[0].2, out[out.len() - 1].2);
    assert!(
        out.windows(2).all(|w| w[1].1 < w[0].1),
        "extinctions do not fall: {out:?}"
    );
    assert!(
        last.1 < first.0,
        "Wilson intervals overlap: ε = 0 {first:?}, ε = 0.8 {last:?}"
    );
}

#[test]
fn zero_exploration_is_the_model_without_it() {
    // ε = 0 adds no channel: the trials are those of the model without the
    // table, bit for bit (pairwise fast path and triadic network).
    for extra in ["", "[ssa]\nnetwork = \"triadic\"\n"] {
        let base = format!(
            "t_end = 5.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\n[init]\nN = 300\n{extra}"
        );
        let with = base.replace(
            "preset = \"example1\"\n",
            "preset = \"example1\"\nexploration = { epsilon = 0.0 }\n",
        );
        let (a, b) = (sweep(&base, &[]), sweep(&with, &[]));
        let (mut sa, mut sb) = (Scratch::default(), Scratch::default());
        for r in 0..20 {
            let oa = a.cells[0].plan.run(&mut trial_rng(r), &mut sa);
            let ob = b.cells[0].plan.run(&mut trial_rng(r), &mut sb);
            assert_eq!(oa, ob, "{extra}: trial {r}");
            assert_eq!(recorder(&sa).counts, recorder(&sb).counts);
        }
    }
}

#[test]
fn micro_with_exploration_follows_the_ssa_with_exploration() {
    // §11.1: per step, probability 1 − exp(−s m_j dt) and a target by the
    // rates. Example 1, N = 52, s = 0.1 (radii as in micro.rs), ε = 0.5:
    // the micro's and the SSA's ensemble means within 4 SE of each other for
    // t <= 10, beyond an allowance of 0.01 in fraction (`SLACK`; max |z|
    // without it 3.1 with these seeds).
    let text = "t_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\nexploration = { epsilon = 0.5 }\n[init]\ncounts = [11, 10, 31]\n";
    let micro = sweep(
        &format!("engine = \"micro\"\n{text}[micro]\ntime_scale = 0.1\ndt = 0.05\n"),
        &[],
    );
    let ssa = sweep(
        &format!("engine = \"ssa\"\n{text}[ssa]\ntime_scale = 0.1\n"),
        &[],
    );
    let trials = 300;
    const SLACK: f64 = 0.01;
    let (mm, ms) = ensemble_stats(&micro.cells[0].plan, trials, 47);
    let (sm, ss) = ensemble_stats(&ssa.cells[0].plan, trials, 53);
    let mut worst = (0.0f64, String::new());
    for q in 0..mm.len() {
        let se = (ms[q].powi(2) + ss[q].powi(2)).sqrt();
        let z = (((mm[q] - sm[q]).abs() - SLACK).max(0.0)) / se.max(1e-12);
        let raw = (mm[q] - sm[q]).abs() / se.max(1e-12);
        if raw > worst.0 {
            worst = (
                raw,
                format!(
                    "t = {}, task {}: micro {:.4}, SSA {:.4}, SE {:.4}",
                    (q / 3) as f64 * 0.5,
                    q % 3,
                    mm[q],
                    sm[q],
                    se
                ),
            );
        }
        assert!(
            z <= 4.0,
            "t = {}, task {}: micro {:.4}, SSA {:.4}, SE of the difference {se:.4}, z {raw:.2} ({z:.2} beyond the allowance {SLACK})",
            (q / 3) as f64 * 0.5,
            q % 3,
            mm[q],
            sm[q]
        );
    }
    eprintln!(
        "micro vs SSA with exploration: max |z| = {:.2} ({})",
        worst.0, worst.1
    );
    // The micro counted its spontaneous switches, in every cell of a sweep
    // where one cell explores (one set of columns).
    let names = micro.cells[0].plan.counters.clone();
    assert_eq!(names.last().map(String::as_str), Some("explored"));
    let mixed = sweep(
        &format!("engine = \"micro\"\n{text}[micro]\ntime_scale = 0.1\ndt = 0.05\n[grid]\n\"model.exploration.epsilon\" = [0.0, 0.5]\n"),
        &[],
    );
    let mut sc = Scratch::default();
    for c in &mixed.cells {
        assert_eq!(c.plan.counters, names, "cell {}", c.key);
        let o = c.plan.run(&mut trial_rng(9), &mut sc);
        assert_eq!(o.counters.len(), names.len(), "cell {}", c.key);
    }
}

#[test]
fn exploration_spec_errors_name_the_key() {
    let base = "t_end = 5.0\ndt_out = 0.5\n[init]\nN = 50\n[model]\npreset = \"example1\"\n";
    for (table, key) in [
        ("exploration = { epsilon = -0.1 }", "model.exploration.epsilon"),
        ("exploration = { epsilon = 0.1, rates = { \"01\" = 0.1 } }", "model.exploration"),
        ("exploration = { rates = { \"00\" = 0.1 } }", "model.exploration.rates.00"),
        ("exploration = { rates = { \"01\" = 0.1, \"0,1\" = 0.2 } }", "model.exploration.rates"),
        ("exploration = { epsilonn = 0.1 }", "epsilonn"),
        ("exploration = { form = \"eigen\", q = 0.1 }", "model.exploration.form"),
        ("exploration = { form = \"eigen\", q = 1.5 }", "model.exploration.q"),
        ("exploration = { form = \"eigen\", mutation = [[0.5, 0.5, 0.0], [0, 1, 0], [0, 0, 0.9]] }", "model.exploration.mutation"),
        ("exploration = { q = 0.1 }", "model.exploration.q"),
    ] {
        let text = format!("{base}{table}\n");
        let e = ensemble::sweep::Sweep::resolve(ensemble::sweep::Request {
            origin: "x.toml".into(),
            spec_text: text,
            ..Default::default()
        })
        .err()
        .unwrap_or_else(|| panic!("{table} was accepted"))
        .to_string();
        assert!(e.contains(key), "{table}: `{e}` does not name {key}");
    }
}

/// A step coarse for the micro engine's exploration (s m_j dt above 0.05:
/// at most one exploration per robot and step errs by about half of it)
/// is named in the cell's notes; a fine one is not.
#[test]
fn a_coarse_step_for_exploration_is_noted() {
    for (eps, noted) in [(10.0, true), (0.5, false)] {
        let text = format!(
            "engine = \"micro\"\nt_end = 1.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\nexploration = {{ epsilon = {eps} }}\n[init]\ncounts = [11, 10, 31]\n[micro]\ntime_scale = 1.0\ndt = 0.01\n"
        );
        let sw = sweep(&text, &[]);
        let notes = &sw.cells[0].plan.notes;
        let found = notes
            .iter()
            .any(|n| n.contains("explores with probability") && n.contains("s m_j dt = 0.100"));
        assert_eq!(found, noted, "epsilon = {eps}: {notes:?}");
    }
}
