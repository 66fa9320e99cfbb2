//! Foundation: the replicator ODE and the equilibrium analysis against closed
//! forms (MODEL.md §2-3).
#![allow(clippy::needless_range_loop)]

use ensemble::model::analysis::analyze;
use ensemble::model::ode::{solve_replicator, Tolerances};
use ensemble::model::{Model, ModelSpec};

fn preset(name: &str, params: &[(&str, f64)]) -> Model {
    let mut s = ModelSpec {
        preset: Some(name.into()),
        ..Default::default()
    };
    for (k, v) in params {
        s.params.insert((*k).into(), *v);
    }
    Model::from_spec(&s).unwrap()
}

fn h_example1(y: &[f64]) -> f64 {
    let (k10, k12, k20, k21) = (2.0, 0.2, 1.5, 0.4);
    let y1 = y[1] / y[0];
    let y2 = y[2] / y[0];
    k21 * y1 - k20 * y1.ln() + k12 * y2 - k10 * y2.ln()
}

#[test]
fn example1_first_integral_is_conserved() {
    let m = preset("example1", &[]);
    let h0 = h_example1(&m.y0);
    assert!((h0 - (-1.197224577336219)).abs() < 1e-14, "H(Y*(0)) = {h0}");
    let tr = solve_replicator(&m.k, 3, &m.y0, 100.0, Tolerances::default()).unwrap();
    let mut y = [0.0; 3];
    let mut worst = 0.0f64;
    for q in 0..=10_000 {
        tr.eval(q as f64 * 0.01, &mut y);
        worst = worst.max((h_example1(&y) - h0).abs());
    }
    assert!(worst < 1e-8, "max |H(Y(t)) - H(Y(0))| = {worst:e}");
}

#[test]
fn simplex_and_faces_are_invariant() {
    for (name, y0) in [
        ("example1", vec![0.2, 0.2, 0.6]),
        ("example2", vec![0.1, 0.2, 0.4, 0.3]),
    ] {
        let m = preset(name, &[]);
        let tr = solve_replicator(&m.k, m.m, &y0, 100.0, Tolerances::default()).unwrap();
        let mut y = vec![0.0; m.m];
        for q in 0..=2000 {
            tr.eval(q as f64 * 0.05, &mut y);
            let s: f64 = y.iter().sum();
            assert!(
                (s - 1.0).abs() < 1e-10,
                "{name}: sum Y = {s} at t = {}",
                q as f64 * 0.05
            );
        }
    }
    // A face: task 1 absent stays absent, exactly.
    let m = preset("example2", &[]);
    let tr = solve_replicator(&m.k, 4, &[0.3, 0.0, 0.4, 0.3], 50.0, Tolerances::default()).unwrap();
    let mut y = [0.0; 4];
    for q in 0..=500 {
        tr.eval(q as f64 * 0.1, &mut y);
        assert_eq!(y[1], 0.0);
        assert!((y.iter().sum::<f64>() - 1.0).abs() < 1e-10);
    }
}

#[test]
fn example1_equilibrium_and_spectrum() {
    let m = preset("example1", &[]);
    let a = analyze(&m.k, 3).unwrap();
    let want = [4.0 / 59.0, 15.0 / 59.0, 40.0 / 59.0];
    for i in 0..3 {
        assert!(
            (a.equilibrium[i] - want[i]).abs() < 1e-12,
            "{:?}",
            a.equilibrium
        );
    }
    assert!(a.interior);
    let omega = want[0] * (2.0f64 * 1.5).sqrt();
    assert!((omega - 0.1174272).abs() < 1e-7);
    let ev = &a.eigenvalues.simplex;
    assert_eq!(ev.len(), 2);
    for e in ev {
        assert!(e[0].abs() < 1e-10, "real part {}", e[0]);
        assert!((e[1].abs() - omega).abs() < 1e-10, "imag part {}", e[1]);
    }
    assert!(a.eigenvalues.transverse[0].abs() < 1e-12);
    assert_eq!(a.classification, "center");
    // The pairwise mean field (K - K^T) has its centre at [k12+k21, k20, k10]/sum.
    let b = analyze(&m.pairwise_mean_field().k, 3).unwrap();
    let s = 0.2 + 0.4 + 1.5 + 2.0;
    let want = [0.6 / s, 1.5 / s, 2.0 / s];
    for i in 0..3 {
        assert!((b.equilibrium[i] - want[i]).abs() < 1e-12);
    }
}

#[test]
fn example2_spectra_for_several_mu() {
    for mu in [0.0, 0.01, 0.05, 0.2, -0.1] {
        let m = preset("example2", &[("mu", mu)]);
        let a = analyze(&m.k, 4).unwrap();
        for v in &a.equilibrium {
            assert!((v - 0.25).abs() < 1e-12);
        }
        let mut want = [
            [mu / 4.0, 0.25],
            [mu / 4.0, -0.25],
            [-(1.0 + mu) / 4.0, 0.0],
        ];
        want.sort_by(|a, b| b[0].total_cmp(&a[0]).then(b[1].total_cmp(&a[1])));
        let got = &a.eigenvalues.simplex;
        for (g, w) in got.iter().zip(&want) {
            assert!(
                (g[0] - w[0]).abs() < 1e-10 && (g[1] - w[1]).abs() < 1e-10,
                "mu = {mu}: got {got:?}, want {want:?}"
            );
        }
        assert!((a.eigenvalues.transverse[0] - (mu - 1.0) / 4.0).abs() < 1e-12);
        assert_eq!(a.eigenvalues.full.len(), 4);
    }
    // The antisymmetric pairwise mean field of Example 2 has a line of equilibria.
    let m = preset("example2", &[]);
    let b = analyze(&m.pairwise_mean_field().k, 4).unwrap();
    assert!(!b.isolated && b.null_space_dim >= 1 && b.classification == "non-isolated");
}

#[test]
fn column_shift_leaves_the_trajectory_unchanged() {
    let m = preset("example1", &[]);
    let c = [0.7, -1.3, 2.1];
    let mut k2 = m.k.clone();
    for i in 0..3 {
        for j in 0..3 {
            k2[i * 3 + j] += c[j];
        }
    }
    let a = solve_replicator(&m.k, 3, &m.y0, 50.0, Tolerances::default()).unwrap();
    let b = solve_replicator(&k2, 3, &m.y0, 50.0, Tolerances::default()).unwrap();
    let (mut ya, mut yb) = ([0.0; 3], [0.0; 3]);
    for q in 0..=500 {
        let t = q as f64 * 0.1;
        a.eval(t, &mut ya);
        b.eval(t, &mut yb);
        for i in 0..3 {
            assert!((ya[i] - yb[i]).abs() < 1e-8, "t = {t}: {ya:?} vs {yb:?}");
        }
    }
}

#[test]
fn example1_orbit_period() {
    // MODEL.md §3: the orbit through Y*(0) has period about 63.73.
    let m = preset("example1", &[]);
    let tr = solve_replicator(&m.k, 3, &m.y0, 200.0, Tolerances::default()).unwrap();
    let mut y = [0.0; 3];
    let mut prev = m.y0[0];
    let mut ups = Vec::new();
    for q in 1..=200_000 {
        let t = q as f64 * 0.001;
        tr.eval(t, &mut y);
        if prev < m.y0[0] && y[0] >= m.y0[0] {
            ups.push(t);
        }
        prev = y[0];
    }
    assert!(ups.len() >= 2, "{ups:?}");
    let period = ups[1] - ups[0];
    assert!((period - 63.73).abs() < 0.05, "period {period}");
}

#[test]
fn bad_models_are_named() {
    let err = |s: ModelSpec| Model::from_spec(&s).unwrap_err().to_string();
    let e = err(ModelSpec {
        payoff: Some(vec![vec![0.0, 1.0], vec![1.0]]),
        ..Default::default()
    });
    assert!(
        e.contains("model.payoff") && e.contains("not square"),
        "{e}"
    );
    let e = err(ModelSpec {
        payoff: Some(vec![vec![0.0, f64::NAN], vec![1.0, 0.0]]),
        ..Default::default()
    });
    assert!(e.contains("not finite"), "{e}");
    let e = err(ModelSpec {
        payoff: Some(vec![
            vec![0.0, 1.0, 0.0],
            vec![1.0, 0.0, 0.0],
            vec![0.0, 0.0, 0.0],
        ]),
        ..Default::default()
    });
    assert!(
        e.contains("not connected") && e.contains("task(s) 2"),
        "{e}"
    );
    let e = err(ModelSpec {
        preset: Some("example1".into()),
        y0: Some(vec![0.5, 0.2, 0.2]),
        ..Default::default()
    });
    assert!(e.contains("model.y0") && e.contains("sum to"), "{e}");
    let e = err(ModelSpec {
        preset: Some("example1".into()),
        y0: Some(vec![1.2, -0.2, 0.0]),
        ..Default::default()
    });
    assert!(e.contains("model.y0") && e.contains("non-negative"), "{e}");
    let e = err(ModelSpec {
        preset: Some("example1".into()),
        y0: Some(vec![0.5, 0.5]),
        ..Default::default()
    });
    assert!(e.contains("model.y0") && e.contains("3 tasks"), "{e}");
    let e = err(ModelSpec {
        payoff: Some(vec![vec![1.0]]),
        ..Default::default()
    });
    assert!(e.contains("at least 2 tasks"), "{e}");
    let e = err(ModelSpec {
        preset: Some("example9".into()),
        ..Default::default()
    });
    assert!(e.contains("unknown preset"), "{e}");
}
