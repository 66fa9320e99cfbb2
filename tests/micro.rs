//! Tests of the microscopic engine (MODEL.md §7): closed forms of the
//! calibration, the measured encounter rate against its target, the engine
//! against the pairwise SSA, invariants, options and errors.
//!
//! Statistical checks use fixed seeds and print the expected value and its
//! standard error on failure. The slow ones are `#[ignore]`d; run them with
//! `cargo test --release --test main -- --ignored --nocapture micro::`.

use ensemble::engine::micro::{
    calibration, Calibration, Collisions, Estimation, Estimator, Interaction, Micro, MicroScratch,
    MicroSpec, Motion, Walls,
};
use ensemble::engine::task::{ChannelSpec, Control, Method, Scratch, TaskSsa};
use ensemble::engine::{Budget, Floor, Outcome, Recorder, StopReason};
use ensemble::model::ode::{solve_replicator, Tolerances};
use ensemble::rng::trial_rng;
use std::sync::Arc;

/// Example 1 (REF1): K = [[0,0,0],[2,0,-0.2],[-1.5,0.4,0]].
const K1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
/// MIC1 gains (ODE units), all four edges controlled.
const G1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, 0.2, 1.5, 0.4, 0.0];

fn budget() -> Budget {
    Budget {
        max_events: u64::MAX,
        wall_s: None,
    }
}

fn uncontrolled(
    spec: &MicroSpec,
    m: usize,
    k: &[f64],
    init: Vec<i64>,
    s: f64,
    floor: Floor,
) -> Micro {
    Micro::new(
        spec,
        m,
        k,
        init,
        s,
        floor,
        vec![0.0; m * m],
        vec![false; m * m],
        None,
    )
    .expect("valid micro cell")
}

fn mic1(spec: &MicroSpec, init: Vec<i64>, s: f64) -> Micro {
    let reference = solve_replicator(&K1, 3, &[0.2, 0.2, 0.6], 100.0, Tolerances::default())
        .expect("reference");
    let controlled: Vec<bool> = G1.iter().map(|&g| g != 0.0).collect();
    Micro::new(
        spec,
        3,
        &K1,
        init,
        s,
        Floor::Reject,
        G1.to_vec(),
        controlled,
        Some(Arc::new(reference)),
    )
    .expect("valid MIC1 cell")
}

fn grid(step: f64, n: usize) -> Arc<Vec<f64>> {
    Arc::new((0..=n).map(|k| k as f64 * step).collect())
}

fn run(micro: &Micro, tau: f64, rec: &mut Recorder, sc: &mut MicroScratch, seed: u64) -> Outcome {
    let mut rng = trial_rng(seed);
    micro.simulate(tau, budget(), &mut rng, rec, sc)
}

fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    let v = x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}

// ---------------------------------------------------------------------------
// Closed forms (§7.3, §7.4)

#[test]
fn closed_forms_of_the_calibration() {
    let l = 18.0;
    let rp = calibration::r_peak(l, l);
    assert!((rp / l - 0.4786).abs() < 2e-4, "r_peak / L = {}", rp / l);
    let km = calibration::kappa_max(l, l, 1.0);
    assert!(
        (km * l - 0.5649).abs() < 1e-4,
        "kappa_max L / v = {}",
        km * l
    );
    assert!((km - 0.03139).abs() < 1e-5, "kappa_max = {km}");
    // kappa_max scales as v / L.
    assert!((calibration::kappa_max(36.0, 36.0, 2.0) - km).abs() < 1e-12);
    // F(r): small-r limit pi r^2 / A, and F' is its derivative.
    let f = calibration::f_pair(0.01, l, l);
    assert!((f / (std::f64::consts::PI * 1e-4 / 324.0) - 1.0).abs() < 1e-3);
    for &r in &[0.25, 1.0, 4.0, 8.0, 9.5] {
        let e = 1e-6;
        let num =
            (calibration::f_pair(r + e, l, 10.0) - calibration::f_pair(r - e, l, 10.0)) / (2.0 * e);
        let ana = calibration::f_prime(r, l, 10.0);
        assert!((num - ana).abs() < 1e-7, "F'({r}) = {ana}, numerical {num}");
    }
    // Away from the walls kappa = 2 r vbar / A.
    let r = 0.05;
    let k = calibration::crossing_rate(r, l, l, 1.0);
    let free = 2.0 * r * 4.0 / std::f64::consts::PI / 324.0;
    assert!((k / free - 1.0).abs() < 0.01);
    // F' peaks at r_peak.
    assert!(calibration::f_prime(rp, l, l) > calibration::f_prime(rp * 0.99, l, l));
    assert!(calibration::f_prime(rp, l, l) > calibration::f_prime(rp * 1.01, l, l));
    // Expected neighbours (N - 1) F(R) (§7.4).
    let n5 = calibration::expected_neighbours(52, 5.0, l, l);
    let n10 = calibration::expected_neighbours(52, 10.0, l, l);
    assert!((n5 - 9.60).abs() < 0.005, "(N-1)F(5) = {n5}");
    assert!((n10 - 28.6).abs() < 0.05, "(N-1)F(10) = {n10}");
}

#[test]
fn inversion_round_trip() {
    let spec = MicroSpec::default();
    let micro = uncontrolled(&spec, 2, &[0.0, 0.0, 1.0, 0.0], vec![5, 5], 1.0, Floor::Off);
    let (l, rp) = (18.0, calibration::r_peak(18.0, 18.0));
    assert!(
        (micro.r_cap() - rp).abs() < 1e-12,
        "default cap = r_peak in 18 x 18"
    );
    assert!((micro.kappa_cap() - calibration::kappa_max(l, l, 1.0)).abs() < 1e-12);
    let mut worst: f64 = 0.0;
    for q in 1..=400 {
        let r = rp * q as f64 / 400.0;
        let back = micro.radius_for_rate(calibration::crossing_rate(r, l, l, 1.0));
        let tol = if r < 0.9 * rp {
            1e-5
        } else {
            2.0 * rp / 2048.0
        };
        assert!((back - r).abs() <= tol, "r = {r}: inverted to {back}");
        if r < 0.9 * rp {
            worst = worst.max((back - r).abs());
        }
    }
    assert!(worst < 1e-5);
    // Above the cap: the cap.
    assert_eq!(micro.radius_for_rate(1.0), micro.r_cap());
    assert_eq!(micro.radius_for_rate(0.0), 0.0);
}

// ---------------------------------------------------------------------------
// Calibration against the engine (§7.3)

/// The measured per-pair encounter rate of the crossing rule at radius `r`
/// in 18 x 18, relative to its target (mean and SE over `trials`).
///
/// The model: `ml` loser tasks of one robot each and one winner task B of
/// `nb` robots, with the single channel A_i + B -> 2B on every pair (A_i, B)
/// (`K_{B,i} > 0`, per-pair target `kappa(r)`). Under `floor = reject` the
/// loser's count is 1, so every firing is skipped by the floor and counted
/// in `blocked_events`, and the configuration never changes: the measured
/// rate `blocked / (ml nb tau)` is the encounter rate of independent pairs,
/// free of depletion, with `ml nb` pairs per step for `ml + nb` robots.
fn encounter_rate(
    r: f64,
    ml: usize,
    nb: i64,
    events: f64,
    trials: u64,
    seed: u64,
) -> (f64, f64, f64) {
    let (m, l) = (ml + 1, 18.0);
    let kappa = calibration::crossing_rate(r, l, l, 1.0);
    let n = ml as f64 + nb as f64;
    let mut k = vec![0.0; m * m];
    for i in 0..ml {
        k[ml * m + i] = kappa * n; // per pair s |K| / N = kappa
    }
    let mut init = vec![1i64; m];
    init[ml] = nb;
    let micro = uncontrolled(&MicroSpec::default(), m, &k, init, 1.0, Floor::Reject);
    assert!((micro.radius_for_rate(kappa) - r).abs() < 1e-4);
    let pairs = ml as f64 * nb as f64;
    let tau = (events / (pairs * kappa * trials as f64) / 0.01).ceil() * 0.01;
    let mut rec = Recorder::new(grid(tau, 1), m);
    let mut sc = MicroScratch::default();
    let mut ratio = Vec::new();
    let mut total = 0.0;
    for t in 0..trials {
        let o = run(&micro, tau, &mut rec, &mut sc, seed + t);
        assert_eq!(o.events, 0);
        assert_eq!(o.final_state[ml], nb);
        ratio.push(o.blocked_events as f64 / (pairs * tau * kappa));
        total += o.blocked_events as f64;
    }
    let (mean, se) = mean_se(&ratio);
    (mean, se, total)
}

fn check_encounters(events: f64) {
    for (q, &r) in [0.25, 0.5, 1.0, 2.0, 4.0].iter().enumerate() {
        let (mean, se, total) = encounter_rate(r, 30, 60, events, 10, 1000 + 100 * q as u64);
        println!(
            "crossing r = {r}: measured / target = {mean:.4} (SE {se:.4}, {total} encounters)"
        );
        assert!(se < 0.01, "r = {r}: SE {se} is not well below 1%");
        assert!(
            (mean - 1.0).abs() < 0.03,
            "r = {r}: measured per-pair rate / target = {mean:.4}, expected 1 within 3% (SE {se:.4})"
        );
    }
}

/// About 40,000 encounters per radius (SE about 0.5%).
#[test]
fn calibration_crossing_rate_matches_target() {
    check_encounters(40_000.0);
}

/// 400,000 encounters per radius (SE about 0.16%).
#[test]
#[ignore]
fn calibration_crossing_rate_matches_target_precise() {
    check_encounters(400_000.0);
}

/// The conversion channel itself: A + B -> 2B with the floor off, the
/// per-pair rate fitted as `events / integral of n_A n_B dtau` (counts after
/// every step), pooled over `trials` (each to `3 / (n_B kappa)`, when about
/// 95% of the A robots have converted). With few A robots among many B
/// robots, the B robots are placed independently of the A robots (only the
/// few converted ones sit next to the B robot they met), so the reaction
/// does not deplete the partners: the fit is the encounter rate.
fn conversion_rate(r: f64, na: i64, nb: i64, trials: u64, seed: u64) -> (f64, f64, f64) {
    conversion_rate_with(&MicroSpec::default(), r, na, nb, trials, seed)
}

/// [`conversion_rate`] for any rule: the target is the rule's calibrated
/// rate at `r` (crossing or doi).
fn conversion_rate_with(
    spec: &MicroSpec,
    r: f64,
    na: i64,
    nb: i64,
    trials: u64,
    seed: u64,
) -> (f64, f64, f64) {
    let l = 18.0;
    let kappa = match spec.interaction {
        Interaction::Doi => calibration::doi_rate(r, l, l, 1.0, spec.doi_rate.unwrap_or(1.0)),
        _ => calibration::crossing_rate(r, l, l, 1.0),
    };
    let n = (na + nb) as f64;
    let k = [0.0, 0.0, kappa * n, 0.0]; // K_10 > 0: a 0-robot meeting a 1-robot becomes 1
    let micro = uncontrolled(spec, 2, &k, vec![na, nb], 1.0, Floor::Off);
    let dt = micro.dt();
    let steps = (3.0 / (nb as f64 * kappa) / dt).ceil() as usize;
    let tau = steps as f64 * dt;
    let mut rec = Recorder::new(grid(dt, steps), 2);
    let mut sc = MicroScratch::default();
    let (mut ev, mut expo) = (Vec::new(), Vec::new());
    for t in 0..trials {
        let o = run(&micro, tau, &mut rec, &mut sc, seed + t);
        let e: f64 = rec
            .counts
            .chunks(2)
            .take(steps)
            .map(|c| (c[0] * c[1]) as f64 * dt)
            .sum();
        ev.push(o.events as f64);
        expo.push(e * kappa);
    }
    // Ratio estimator and its delta-method SE over trials.
    let (se_, sx) = (ev.iter().sum::<f64>(), expo.iter().sum::<f64>());
    let ratio = se_ / sx;
    let nt = trials as f64;
    let var = ev
        .iter()
        .zip(&expo)
        .map(|(a, b)| (a - ratio * b).powi(2))
        .sum::<f64>()
        / (nt - 1.0);
    let se = (var * nt).sqrt() / sx;
    (ratio, se, se_)
}

/// 10 A robots among 100 B robots in 18 x 18, about 40,000 conversions per
/// radius (SE about 0.5%). Slow: run in release.
///
/// Measured (release, these seeds): r = 0.25: 1.0011 (SE 0.0052); r = 0.5:
/// 0.9971 (0.0051); r = 1: 0.965 (0.005); r = 2 with one A robot: 0.916
/// (0.010). The deficit at r >= 1 is not a calibration error (the stationary
/// encounter rate is right to about 0.5% up to r = 4, see
/// `calibration_crossing_rate_matches_target`): an A robot converts within
/// `1 / (n_B kappa)`, less than the time `L / v` it needs to cross the arena,
/// so its hazard depends on where it started (a robot within r of a wall
/// meets fewer partners), and the fit `events / exposure = 1 / E[1 / h]` is
/// below `E[h] = n_B kappa` (Jensen). The pairwise mean field assumes mixing
/// faster than reactions; MIC1's radii at small s satisfy it.
#[test]
#[ignore]
fn calibration_conversion_rate_matches_target() {
    for (q, &r) in [0.25, 0.5, 1.0].iter().enumerate() {
        let (ratio, se, events) = conversion_rate(r, 10, 100, 4_000, 300_000 + 10_000 * q as u64);
        println!(
            "A + B -> 2B, r = {r}: fitted / target = {ratio:.4} (SE {se:.4}, {events} conversions)"
        );
        let tol = if r <= 0.5 { 0.03 } else { 0.05 };
        assert!(
            (ratio - 1.0).abs() < tol,
            "r = {r}: fitted per-pair rate / target = {ratio:.4}, expected 1 within {tol} (SE {se:.4})"
        );
    }
}

/// The `doi` calibration (§7.3) on reactive pairs: A + B -> 2B as above
/// (10 A among 100 B, 2,000 trials, about 19,000 conversions, SE about
/// 0.7%). The general formula `2 r E_w[w g(lambda r / w)] F(r) / (pi r^2)`
/// is used at every radius (see `calibration`), and the fit matches it
/// within 3%, where the reaction-limited shortcut `lambda F(r)` would
/// overstate the rate by 11% to 32% here. Measured (release): lambda = 1,
/// r = 0.25: 1.0036 (SE 0.0072); lambda = 1, r = 0.5: 1.0239 (0.0074);
/// lambda = 0.2, r = 0.5: 0.9972 (0.0073). At lambda = 5 the fit is 11%
/// above the formula: the pairs already inside at t = 0 react at rate
/// lambda at once, a start-up burst the per-encounter formula leaves out.
#[test]
#[ignore]
fn calibration_doi_rate_matches_target() {
    for &(lam, r) in &[(1.0, 0.25), (1.0, 0.5), (0.2, 0.5)] {
        let spec = MicroSpec {
            interaction: Interaction::Doi,
            doi_rate: Some(lam),
            ..MicroSpec::default()
        };
        let (ratio, se, events) = conversion_rate_with(&spec, r, 10, 100, 2000, 4242);
        println!("doi lambda = {lam}, r = {r}: fitted / target = {ratio:.4} (SE {se:.4}, {events} conversions)");
        assert!(
            (ratio - 1.0).abs() < 0.03,
            "doi lambda = {lam}, r = {r}: fitted / target = {ratio:.4}, expected 1 within 3% (SE {se:.4})"
        );
    }
}

// ---------------------------------------------------------------------------
// Micro against the pairwise SSA (§4, §7)

/// Ensemble means (and SEs) of the fractions on the output grid, row k = t_k.
struct Ensemble {
    mean: Vec<f64>,
    se: Vec<f64>,
}

fn ensemble(rows: &[Vec<i64>], n: f64) -> Ensemble {
    let len = rows[0].len();
    let mut mean = vec![0.0; len];
    let mut se = vec![0.0; len];
    for q in 0..len {
        let x: Vec<f64> = rows.iter().map(|r| r[q] as f64 / n).collect();
        let (a, b) = mean_se(&x);
        mean[q] = a;
        se[q] = b;
    }
    Ensemble { mean, se }
}

/// Example 1, uncontrolled, as micro and as the pairwise SSA with the same
/// per-pair rates `s |K| / N` (how `src/plan/task.rs` builds pairwise channels).
/// Returns the max over t_k <= 10 and tasks of |mean difference| / SE and
/// of |mean difference|.
fn micro_vs_ssa(n_init: [i64; 3], s: f64, trials: u64) -> (f64, f64, Ensemble, Ensemble) {
    let m = 3;
    let n: i64 = n_init.iter().sum();
    let nf = n as f64;
    let micro = uncontrolled(
        &MicroSpec::default(),
        m,
        &K1,
        n_init.to_vec(),
        s,
        Floor::Reject,
    );
    let mut channels = Vec::new();
    for i in 0..m {
        for j in 0..m {
            let kij = K1[i * m + j];
            if i != j && kij != 0.0 {
                let (winner, loser) = if kij > 0.0 { (i, j) } else { (j, i) };
                channels.push(ChannelSpec::Pair {
                    c: s * kij.abs() / nf,
                    winner,
                    loser,
                });
            }
        }
    }
    let ssa = TaskSsa::new(m, n_init.to_vec(), &channels, s, Floor::Reject, None);
    // Reference times t_k = 0, 0.5, ..., 10, sampled at tau_k = t_k / s.
    let g = grid(0.5 / s, 20);
    micro.check_grid(&g).expect("dt divides the output grid");
    let tau = 10.0 / s;
    let (mut rm, mut rs) = (Vec::new(), Vec::new());
    let mut rec = Recorder::new(g.clone(), m);
    let mut sc = MicroScratch::default();
    let mut ssc = Scratch::default();
    for t in 0..trials {
        let o = run(&micro, tau, &mut rec, &mut sc, 10_000 + t);
        assert_eq!(o.stop, StopReason::TEnd);
        rm.push(rec.counts.clone());
        let mut rng = trial_rng(90_000 + t);
        ssa.simulate(tau, budget(), &mut rng, &mut rec, &mut ssc);
        rs.push(rec.counts.clone());
    }
    let (em, es) = (ensemble(&rm, nf), ensemble(&rs, nf));
    let (mut zmax, mut dmax) = (0.0f64, 0.0f64);
    for q in 0..em.mean.len() {
        let d = (em.mean[q] - es.mean[q]).abs();
        let se = (em.se[q].powi(2) + es.se[q].powi(2)).sqrt();
        if se > 0.0 {
            zmax = zmax.max(d / se);
        }
        dmax = dmax.max(d);
    }
    (zmax, dmax, em, es)
}

/// Uncontrolled Example 1 at s = 0.1 with N = 52 in 18 x 18: the largest
/// per-pair target, k10 = 2, is `0.1 * 2 / 52 = 0.00385`, well below
/// `kappa_max = 0.0314` (at s = 1 it would be infeasible, §7.3), and the radii
/// (0.49 for the pair {0,1}, 0.37 for {0,2}, 0.15 for {1,2}) keep
/// `rho pi r^2` below 0.05. At s = 0.25 (radii up to 1.25) the micro's cycle
/// already lags the SSA's by up to 12 SE at t = 5: the spatial correlations
/// the well-mixed SSA leaves out (the depletion of §7.3: recruits sit next to
/// their recruiter; and reactions faster than the robots mix).
///
/// Allowance: 4 SE of the difference plus 0.01 (fractions) for calibration
/// effects (the measured per-pair rate is within 0.5% of its target, and the
/// residual depletion at these radii is below 1%).
#[test]
fn micro_matches_the_pairwise_ssa() {
    // [2, 25, 25] (MIC1's counts) at s = 0.05: with two robots in task 0 the
    // recruits of a task sit next to their recruiter, and at s = 0.1 the
    // micro's cycle lags the SSA's by up to 3.4 SE at t = 8; at s = 0.05 the
    // largest |z| is about 2.
    for (init, s) in [([11, 10, 31], 0.1), ([2, 25, 25], 0.05)] {
        let trials = 300;
        let (z, d, em, es) = micro_vs_ssa(init, s, trials);
        println!("init {init:?}, s = {s}: max |z| = {z:.2}, max |difference| = {d:.4} over t <= 10 ({trials} trials each)");
        for q in 0..em.mean.len() {
            let diff = (em.mean[q] - es.mean[q]).abs();
            let se = (em.se[q].powi(2) + es.se[q].powi(2)).sqrt();
            assert!(
                diff <= 4.0 * se + 0.01,
                "init {init:?}, t = {}, task {}: micro mean {:.4}, SSA mean {:.4} (SE of the difference {:.4})",
                (q / 3) as f64 * 0.5,
                q % 3,
                em.mean[q],
                es.mean[q],
                se
            );
        }
    }
}

/// MIC1 under feedback (global estimation) against the controlled pairwise
/// SSA (Extrande, §6.3-6.4) with the same gains: the controller's sign rule
/// and units must agree. At s = 0.05 the radii stay below about 1 after the
/// first moments of the run (depletion negligible); allowance as above.
#[test]
fn controlled_micro_matches_the_controlled_ssa() {
    let (m, s) = (3, 0.05);
    let init = vec![2i64, 25, 25];
    let micro = mic1(&MicroSpec::default(), init.clone(), s);
    let reference =
        Arc::new(solve_replicator(&K1, 3, &[0.2, 0.2, 0.6], 100.0, Tolerances::default()).unwrap());
    let mut channels = Vec::new();
    for i in 0..m {
        for j in 0..m {
            if i != j && K1[i * m + j] != 0.0 {
                channels.push(ChannelSpec::Ctrl {
                    i,
                    j,
                    g: G1[i * m + j],
                });
            }
        }
    }
    let lambda = 3.5;
    let control = Control {
        reference,
        lambda,
        method: Method::Extrande {
            h: 0.02 / (s * lambda),
        },
        k_max: Vec::new(),
        formula: None,
        rate_bound: None,
    };
    let ssa = TaskSsa::new(m, init, &channels, s, Floor::Reject, Some(control));
    let g = grid(0.5 / s, 20);
    let tau = 10.0 / s;
    let trials = 200;
    let (mut rm, mut rs) = (Vec::new(), Vec::new());
    let mut rec = Recorder::new(g, m);
    let mut sc = MicroScratch::default();
    let mut ssc = Scratch::default();
    for t in 0..trials {
        run(&micro, tau, &mut rec, &mut sc, 20_000 + t);
        rm.push(rec.counts.clone());
        let mut rng = trial_rng(80_000 + t);
        ssa.simulate(tau, budget(), &mut rng, &mut rec, &mut ssc);
        rs.push(rec.counts.clone());
    }
    let (em, es) = (ensemble(&rm, 52.0), ensemble(&rs, 52.0));
    let mut zmax = 0.0f64;
    for q in 0..em.mean.len() {
        let diff = (em.mean[q] - es.mean[q]).abs();
        let se = (em.se[q].powi(2) + es.se[q].powi(2)).sqrt();
        if se > 0.0 {
            zmax = zmax.max(diff / se);
        }
        assert!(
            diff <= 4.0 * se + 0.01,
            "t = {}, task {}: micro mean {:.4}, controlled SSA mean {:.4} (SE of the difference {:.4})",
            (q / 3) as f64 * 0.5,
            q % 3,
            em.mean[q],
            es.mean[q],
            se
        );
    }
    println!("controlled MIC1, s = {s}: max |z| = {zmax:.2} over t <= 10 ({trials} trials each)");
}

// ---------------------------------------------------------------------------
// Invariants and options

fn variants() -> Vec<(&'static str, MicroSpec)> {
    let local = |r: f64| MicroSpec {
        estimation: Estimation::Local,
        sensing_radius: Some(r),
        ..MicroSpec::default()
    };
    vec![
        ("default", MicroSpec::default()),
        (
            "proximity",
            MicroSpec {
                interaction: Interaction::Proximity,
                ..MicroSpec::default()
            },
        ),
        (
            "doi",
            MicroSpec {
                interaction: Interaction::Doi,
                doi_rate: Some(2.0),
                ..MicroSpec::default()
            },
        ),
        (
            "rot90",
            MicroSpec {
                walls: Walls::PaperRot90,
                ..MicroSpec::default()
            },
        ),
        (
            "noise",
            MicroSpec {
                rotational_noise: Some(0.5),
                ..MicroSpec::default()
            },
        ),
        (
            "paper",
            MicroSpec {
                calibration: Calibration::Paper,
                interaction: Interaction::Proximity,
                ..MicroSpec::default()
            },
        ),
        ("local R=5", local(5.0)),
        (
            "local R=10 other",
            MicroSpec {
                estimator: Estimator::Other,
                ..local(10.0)
            },
        ),
        (
            "local R=5 mean exclude_self",
            MicroSpec {
                estimator: Estimator::Mean,
                exclude_self: Some(true),
                ..local(5.0)
            },
        ),
        (
            "local paper",
            MicroSpec {
                calibration: Calibration::Paper,
                ..local(5.0)
            },
        ),
        (
            "local rot90 noise doi",
            MicroSpec {
                walls: Walls::PaperRot90,
                rotational_noise: Some(0.2),
                interaction: Interaction::Doi,
                ..local(5.0)
            },
        ),
        (
            "rectangle",
            MicroSpec {
                lx: Some(30.0),
                ly: Some(10.0),
                ..MicroSpec::default()
            },
        ),
        (
            "levy",
            MicroSpec {
                motion: Some(Motion::Levy),
                levy_exponent: Some(1.2),
                levy_min_run: Some(0.5),
                ..MicroSpec::default()
            },
        ),
        (
            "levy rot90 local",
            MicroSpec {
                motion: Some(Motion::Levy),
                walls: Walls::PaperRot90,
                ..local(5.0)
            },
        ),
        (
            "waypoint",
            MicroSpec {
                motion: Some(Motion::Waypoint),
                waypoint_pause: Some(0.5),
                ..MicroSpec::default()
            },
        ),
        (
            "waypoint no pause dwell stop",
            MicroSpec {
                motion: Some(Motion::Waypoint),
                waypoint_pause: Some(0.0),
                dwell: Some(ensemble::engine::dwell::DwellSpec {
                    dist: ensemble::engine::dwell::DwellDist::Lognormal,
                    mean: 0.5,
                    cv: Some(0.5),
                }),
                busy_motion: ensemble::engine::micro::BusyMotion::Stop,
                ..MicroSpec::default()
            },
        ),
        (
            "elastic",
            MicroSpec {
                collisions: Collisions::Elastic,
                body_radius: Some(0.3),
                ..MicroSpec::default()
            },
        ),
        (
            "repulsive local levy",
            MicroSpec {
                collisions: Collisions::Repulsive,
                body_radius: Some(0.2),
                motion: Some(Motion::Levy),
                ..local(4.0)
            },
        ),
        (
            "local memory communication",
            MicroSpec {
                memory: Some(2.0),
                communication: Some(ensemble::engine::micro::CommunicationSpec {
                    radius: 3.0,
                    rounds: Some(2),
                }),
                ..local(3.0)
            },
        ),
    ]
}

fn check_invariants(name: &str, spec: &MicroSpec, micro: &Micro, n: i64, tau: f64, seed: u64) {
    let m = micro.m();
    let spec_grid = grid(0.1, (tau / 0.1).round() as usize);
    let mut rec = Recorder::new(spec_grid.clone(), m);
    let mut sc = MicroScratch::default();
    let o = run(micro, tau, &mut rec, &mut sc, seed);
    assert_eq!(o.stop, StopReason::TEnd, "{name}");
    for row in rec.counts.chunks(m) {
        assert!(
            row.iter().all(|&c| c >= 0),
            "{name}: negative count {row:?}"
        );
        assert_eq!(
            row.iter().sum::<i64>(),
            n,
            "{name}: N not conserved {row:?}"
        );
    }
    assert_eq!(
        &rec.counts[rec.counts.len() - m..],
        &o.final_state[..],
        "{name}"
    );
    let mut tasks = vec![0i64; m];
    for &t in sc.tasks() {
        tasks[t as usize] += 1;
    }
    assert_eq!(
        &tasks[..],
        &o.final_state[..],
        "{name}: robots' tasks and counts differ"
    );
    let (lx, ly) = (spec.lx.unwrap_or(18.0), spec.ly.unwrap_or(18.0));
    for p in sc.positions() {
        assert!(
            (0.0..=lx).contains(&p[0]) && (0.0..=ly).contains(&p[1]),
            "{name}: robot outside the arena at {p:?}"
        );
    }
    // A pausing waypoint robot stands still; every other robot moves at v.
    let pauses = spec.motion == Some(Motion::Waypoint);
    for v in sc.velocities() {
        let speed = (v[0] as f64).hypot(v[1] as f64);
        assert!(
            (speed - 1.0).abs() < 1e-6 || (pauses && speed == 0.0),
            "{name}: speed {speed}"
        );
    }
    let names = micro.counter_names();
    assert_eq!(o.counters.len(), names.len(), "{name}");
    let c = |k: &str| {
        names
            .iter()
            .position(|n| *n == k)
            .map_or(0, |q| o.counters[q])
    };
    assert_eq!(
        c("fired"),
        o.events + c("skipped_switched") + c("skipped_floor") + c("skipped_busy"),
        "{name}"
    );
    assert_eq!(c("skipped_floor"), o.blocked_events, "{name}");
    assert_eq!(c("steps"), (tau / micro.dt()).round() as u64, "{name}");
    assert!(
        o.time_at_one.iter().all(|&f| (0.0..=1.0).contains(&f)),
        "{name}"
    );
    // The same seed gives the same trajectory, with a fresh scratch too.
    let first = rec.counts.clone();
    let mut sc2 = MicroScratch::default();
    let o2 = run(micro, tau, &mut rec, &mut sc2, seed);
    assert_eq!(first, rec.counts, "{name}: same seed, different trajectory");
    assert_eq!(o, o2, "{name}");
    let o3 = run(micro, tau, &mut rec, &mut sc, seed);
    assert_eq!(
        first, rec.counts,
        "{name}: reused scratch, different trajectory"
    );
    assert_eq!(o, o3, "{name}");
}

#[test]
fn invariants_of_every_variant() {
    // MIC2 (§1): Example 2 with mu = 0.05, gains 0.5 on the "1" entries, the
    // -mu entries fixed, counts [5, 10, 20, 15].
    let mu = 0.05;
    let k2 = [
        0.0, 1.0, -mu, 0.0, 0.0, 0.0, 1.0, -mu, -mu, 0.0, 0.0, 1.0, 1.0, -mu, 0.0, 0.0,
    ];
    let ctl2: Vec<bool> = k2.iter().map(|&k| k == 1.0).collect();
    let g2: Vec<f64> = ctl2.iter().map(|&c| if c { 0.5 } else { 0.0 }).collect();
    let ref2 = Arc::new(
        solve_replicator(&k2, 4, &[0.1, 0.2, 0.4, 0.3], 100.0, Tolerances::default()).unwrap(),
    );
    for (name, spec) in variants() {
        // Controlled MIC1 at s = 1 and uncontrolled Example 1 at s = 0.5
        // with the floor off; MIC2 at s = 1.
        let micro = mic1(&spec, vec![2, 25, 25], 1.0);
        check_invariants(name, &spec, &micro, 52, 10.0, 7);
        let micro = uncontrolled(&spec, 3, &K1, vec![11, 10, 31], 0.5, Floor::Off);
        check_invariants(name, &spec, &micro, 52, 10.0, 8);
        let micro = Micro::new(
            &spec,
            4,
            &k2,
            vec![5, 10, 20, 15],
            1.0,
            Floor::Reject,
            g2.clone(),
            ctl2.clone(),
            Some(ref2.clone()),
        )
        .expect("valid MIC2 cell");
        check_invariants(name, &spec, &micro, 50, 10.0, 9);
    }
}

#[test]
fn paper_and_doi_radii() {
    // Paper calibration (AMB-14), channel (1,0) of Example 1 at [2, 25, 25]:
    // a = A |K| / (v n_1 n_0) = 324 * 2 / 50 = 12.96, r = sqrt(a / pi).
    let spec = MicroSpec {
        calibration: Calibration::Paper,
        interaction: Interaction::Proximity,
        ..MicroSpec::default()
    };
    let micro = uncontrolled(&spec, 3, &K1, vec![2, 25, 25], 1.0, Floor::Reject);
    let notes = micro.notes().join("\n");
    let r = (12.96f64 / std::f64::consts::PI).sqrt();
    assert!(
        notes.contains(&format!(
            "channel (1,0) at the initial counts: a = 12.9600, r = {r:.4}"
        )),
        "{notes}"
    );
    // With v_ij = 4 v / pi the area shrinks by pi / 4.
    let spec = MicroSpec {
        paper_speed: ensemble::engine::micro::PaperSpeed::MeanRelative,
        ..spec
    };
    let micro = uncontrolled(&spec, 3, &K1, vec![2, 25, 25], 1.0, Floor::Reject);
    let a = 12.96 * std::f64::consts::PI / 4.0;
    assert!(micro.notes().join("\n").contains(&format!("a = {a:.4}")));
    // Doi in the reaction-limited regime (lambda r / vbar = 0.003): kappa is
    // lambda F(r), so r = sqrt(kappa A / (pi lambda)) for small r.
    let spec = MicroSpec {
        interaction: Interaction::Doi,
        doi_rate: Some(0.02),
        ..MicroSpec::default()
    };
    let micro = uncontrolled(&spec, 3, &K1, vec![2, 25, 25], 1.0, Floor::Reject);
    let kappa = 0.02 * calibration::f_pair(0.2, 18.0, 18.0);
    let r = micro.radius_for_rate(kappa);
    assert!(
        (r / 0.2 - 1.0).abs() < 0.01,
        "doi radius {r}, expected about 0.2"
    );
}

#[test]
fn controlled_mic1_saturates_and_reports() {
    // Counts [40, 6, 6]: for the controlled entry (2,0) the target
    // s G |Y*_2 - Yhat_2| / (N Yhat_2) = 1.5 * 0.485 / (52 * 0.115) = 0.12 is
    // far above kappa_cap = 0.0314.
    let micro = mic1(&MicroSpec::default(), vec![40, 6, 6], 1.0);
    let notes = micro.notes().join("\n");
    assert!(notes.contains("kappa_max = 0.0313"), "{notes}");
    let mut rec = Recorder::new(grid(1.0, 20), 3);
    let mut sc = MicroScratch::default();
    let o = run(&micro, 20.0, &mut rec, &mut sc, 3);
    let names = micro.counter_names();
    let c = |k: &str| o.counters[names.iter().position(|n| *n == k).unwrap()];
    assert!(c("saturated") > 0 && c("saturated_steps") > 0);
    assert!(o.events > 0);
    // Task 2 grows towards its reference 0.6.
    assert!(o.final_state[2] > 12, "{:?}", o.final_state);
    // MIC1's uncontrolled rate k10 = 2 at s = 1 is infeasible, and noted.
    let open = uncontrolled(
        &MicroSpec::default(),
        3,
        &K1,
        vec![2, 25, 25],
        1.0,
        Floor::Reject,
    );
    let notes = open.notes().join("\n");
    assert!(
        notes.contains("task pair (0,1)") && notes.contains("infeasible"),
        "{notes}"
    );
    let o = run(&open, 5.0, &mut rec, &mut sc, 3);
    assert_eq!(
        o.counters[5], 500,
        "the fixed pair (0,1) saturates every step"
    );
}

#[test]
fn floor_off_records_extinction_on_the_reference_clock() {
    // A + B -> 2B with 3 A robots among 20 B robots, radius about 2.
    let kappa = calibration::crossing_rate(2.0, 18.0, 18.0, 1.0);
    let s = 0.5;
    let k = [0.0, 0.0, kappa * 23.0 / s, 0.0];
    let spec = MicroSpec::default();
    let dt = 0.01;
    let tau = 200.0;
    let g = grid(dt, (tau / dt).round() as usize);
    let mut rec = Recorder::new(g.clone(), 2);
    let mut sc = MicroScratch::default();
    let off = Micro::new(
        &spec,
        2,
        &k,
        vec![3, 20],
        s,
        Floor::Off,
        vec![0.0; 4],
        vec![false; 4],
        None,
    )
    .unwrap();
    let o = run(&off, tau, &mut rec, &mut sc, 11);
    assert_eq!(o.extinct_task, Some(0));
    let first = rec
        .counts
        .chunks(2)
        .position(|r| r[0] == 0)
        .expect("task 0 dies");
    let t = o.t_extinct.expect("extinction time");
    assert!(
        (t - s * g[first]).abs() < 1e-9,
        "t_extinct = {t}, s * tau = {}",
        s * g[first]
    );
    assert_eq!(o.events, 3);
    assert_eq!(o.blocked_events, 0);
    // Reject: task 0 keeps its last robot; the time at count 1 is the share
    // of steps that started with one robot in task 0.
    let rej = Micro::new(
        &spec,
        2,
        &k,
        vec![3, 20],
        s,
        Floor::Reject,
        vec![0.0; 4],
        vec![false; 4],
        None,
    )
    .unwrap();
    let o = run(&rej, tau, &mut rec, &mut sc, 11);
    assert!(o.t_extinct.is_none());
    assert_eq!(o.events, 2);
    assert!(o.blocked_events > 0);
    assert!(rec.counts.chunks(2).all(|r| r[0] >= 1));
    let steps = (tau / dt).round() as usize;
    let ones = rec
        .counts
        .chunks(2)
        .take(steps)
        .filter(|r| r[0] == 1)
        .count();
    assert!((o.time_at_one[0] - ones as f64 / steps as f64).abs() < 1e-9);
    assert!(o.t_first_event.is_some());
    // An absorbing state (one task left) holds to the end.
    let o = run(&off, tau, &mut rec, &mut sc, 12);
    assert_eq!(o.stop, StopReason::Absorbing);
    assert_eq!(rec.recorded(), rec.len());
    assert_eq!(o.final_state, vec![0, 23]);
}

#[test]
fn positions_stay_uniform() {
    // The number of other robots within R of a robot, over robots and
    // trials, at the end of a trial: (N - 1) F(R) for uniform positions,
    // which specular walls and ballistic motion preserve (§7.4).
    let spec = MicroSpec::default();
    let micro = uncontrolled(&spec, 3, &K1, vec![11, 10, 31], 0.1, Floor::Reject);
    let mut rec = Recorder::new(grid(5.0, 1), 3);
    let mut sc = MicroScratch::default();
    for &r in &[5.0, 10.0] {
        let mut per = Vec::new();
        for t in 0..200 {
            run(&micro, 5.0, &mut rec, &mut sc, 500 + t);
            let p = sc.positions();
            let mut k = 0usize;
            for a in 0..p.len() {
                for b in 0..p.len() {
                    if a != b && (p[a][0] - p[b][0]).hypot(p[a][1] - p[b][1]) <= r {
                        k += 1;
                    }
                }
            }
            per.push(k as f64 / p.len() as f64);
        }
        let (mean, se) = mean_se(&per);
        let expect = calibration::expected_neighbours(52, r, 18.0, 18.0);
        assert!(
            (mean - expect).abs() < 4.0 * se,
            "R = {r}: mean neighbours {mean:.3} (SE {se:.3}), expected (N-1)F(R) = {expect:.3}"
        );
    }
}

#[test]
fn handles_one_hundred_thousand_robots() {
    let n = 100_000i64;
    let side = 18.0 * (n as f64 / 52.0).sqrt();
    let n0 = 20_000;
    for local in [false, true] {
        let spec = MicroSpec {
            lx: Some(side),
            ly: Some(side),
            estimation: if local {
                Estimation::Local
            } else {
                Estimation::Global
            },
            sensing_radius: local.then_some(5.0),
            ..MicroSpec::default()
        };
        let micro = mic1(&spec, vec![n0, n0, n - 2 * n0], 1.0);
        let mut rec = Recorder::new(grid(0.1, 2), 3);
        let mut sc = MicroScratch::default();
        let o = run(&micro, 0.2, &mut rec, &mut sc, 1);
        assert_eq!(o.final_state.iter().sum::<i64>(), n);
        assert!(o.events > 0, "local = {local}");
        assert!(sc
            .positions()
            .iter()
            .all(|p| (0.0..=side).contains(&p[0]) && (0.0..=side).contains(&p[1])));
    }
}

// ---------------------------------------------------------------------------
// Spec and errors

#[test]
fn spec_parses_snake_case_and_rejects_unknown_fields() {
    let spec: MicroSpec = toml::from_str(
        "lx = 20.0\nwalls = \"paper_rot90\"\ninteraction = \"doi\"\ndoi_rate = 3.0\n\
         calibration = \"paper\"\npaper_speed = \"mean_relative\"\nestimation = \"local\"\n\
         sensing_radius = 5.0\nestimator = \"mean\"\nexclude_self = true\nradius_cap = 4.0\n",
    )
    .expect("valid [micro] table");
    assert_eq!(spec.walls, Walls::PaperRot90);
    assert_eq!(spec.interaction, Interaction::Doi);
    assert_eq!(spec.estimation, Estimation::Local);
    assert_eq!(spec.estimator, Estimator::Mean);
    assert_eq!(spec.radius_cap, Some(4.0));
    assert_eq!(
        toml::from_str::<MicroSpec>("").unwrap(),
        MicroSpec::default()
    );
    assert!(toml::from_str::<MicroSpec>("speeed = 1.0").is_err());
    assert!(toml::from_str::<MicroSpec>("walls = \"bouncy\"").is_err());
}

#[test]
fn bad_fields_are_named() {
    let err = |spec: MicroSpec| {
        Micro::new(
            &spec,
            3,
            &K1,
            vec![2, 25, 25],
            1.0,
            Floor::Reject,
            vec![0.0; 9],
            vec![false; 9],
            None,
        )
        .map(|_| ())
        .unwrap_err()
        .to_string()
    };
    let local = MicroSpec {
        estimation: Estimation::Local,
        ..MicroSpec::default()
    };
    assert!(err(local.clone()).starts_with("micro.sensing_radius"));
    let e = err(MicroSpec {
        sensing_radius: Some(2.0),
        radius_cap: Some(3.0),
        ..local
    });
    assert!(e.starts_with("micro.radius_cap"), "{e}");
    assert!(err(MicroSpec {
        radius_cap: Some(9.0),
        ..MicroSpec::default()
    })
    .starts_with("micro.radius_cap"));
    assert!(err(MicroSpec {
        lx: Some(-1.0),
        ..MicroSpec::default()
    })
    .starts_with("micro.lx"));
    assert!(err(MicroSpec {
        dt: Some(10.0),
        ..MicroSpec::default()
    })
    .starts_with("micro.dt"));
    assert!(err(MicroSpec {
        speed: Some(f64::NAN),
        ..MicroSpec::default()
    })
    .starts_with("micro.speed"));
    assert!(err(MicroSpec {
        rotational_noise: Some(-1.0),
        ..MicroSpec::default()
    })
    .starts_with("micro.rotational_noise"));
    // A turn sqrt(2 D dt) that overflows made every position NaN.
    assert!(err(MicroSpec {
        rotational_noise: Some(1e308),
        dt: Some(1.0),
        speed: Some(0.1),
        ..MicroSpec::default()
    })
    .starts_with("micro.rotational_noise"));
    assert!(err(MicroSpec {
        doi_rate: Some(0.0),
        ..MicroSpec::default()
    })
    .starts_with("micro.doi_rate"));
    // A controlled channel needs the reference.
    let e = Micro::new(
        &MicroSpec::default(),
        3,
        &K1,
        vec![2, 25, 25],
        1.0,
        Floor::Reject,
        G1.to_vec(),
        vec![true; 9],
        None,
    )
    .map(|_| ())
    .unwrap_err()
    .to_string();
    assert!(e.starts_with("control"), "{e}");
    // dt must divide the output times.
    let micro = uncontrolled(
        &MicroSpec::default(),
        3,
        &K1,
        vec![2, 25, 25],
        1.0,
        Floor::Reject,
    );
    assert!(micro.check_grid(&[0.0, 0.1, 0.2]).is_ok());
    assert!(micro
        .check_grid(&[0.0, 0.125])
        .unwrap_err()
        .to_string()
        .starts_with("micro.dt"));
}

#[test]
fn engine_is_shared_across_threads() {
    fn send_sync<T: Send + Sync>() {}
    send_sync::<Micro>();
    fn send<T: Send>() {}
    send::<MicroScratch>();
}

/// Local estimation with a sensing radius beyond the arena's diagonal sees
/// every robot (itself included), so it is global estimation: for every
/// calibration, interaction rule and estimator, the same seed gives exactly
/// the same trajectory, outcome and counters (all but `candidates`, which
/// only local estimation counts). Cells: MIC1 under feedback at s = 0.05
/// (few events, long run) and at s = 1 (radii at the cap, so `saturated`
/// counts, and `proximity` cascades into conflicting pairs, whose outcome
/// depends on the processing order), and uncontrolled Example 1 with the
/// floor off (tasks go extinct). The last rule adds `paper_rot90` walls and
/// rotational noise (its draws follow the robots' layout).
#[test]
fn local_estimation_beyond_the_diagonal_is_global() {
    let mut rules = Vec::new();
    for calibration in [Calibration::Consistent, Calibration::Paper] {
        for interaction in [
            Interaction::Crossing,
            Interaction::Proximity,
            Interaction::Doi,
        ] {
            rules.push(MicroSpec {
                calibration,
                interaction,
                ..MicroSpec::default()
            });
        }
    }
    rules.push(MicroSpec {
        calibration: Calibration::Paper,
        interaction: Interaction::Proximity,
        walls: Walls::PaperRot90,
        rotational_noise: Some(0.3),
        ..MicroSpec::default()
    });
    let (mut conflicts, mut saturated) = (0u64, 0u64);
    for global_spec in &rules {
        for estimator in [Estimator::Regulated, Estimator::Other, Estimator::Mean] {
            let local_spec = MicroSpec {
                estimation: Estimation::Local,
                sensing_radius: Some(30.0),
                estimator,
                ..global_spec.clone()
            };
            let name = format!(
                "{:?}, {:?}, {:?} walls, {estimator:?}",
                global_spec.calibration, global_spec.interaction, global_spec.walls
            );
            // (cell, global, local, simulation time, seeds)
            let cells = [
                (
                    "MIC1 s = 0.05",
                    mic1(global_spec, vec![2, 25, 25], 0.05),
                    mic1(&local_spec, vec![2, 25, 25], 0.05),
                    100.0,
                    1u64,
                ),
                (
                    "MIC1 s = 1",
                    mic1(global_spec, vec![2, 25, 25], 1.0),
                    mic1(&local_spec, vec![2, 25, 25], 1.0),
                    5.0,
                    3,
                ),
                (
                    "Example 1, floor off",
                    uncontrolled(global_spec, 3, &K1, vec![11, 10, 31], 0.5, Floor::Off),
                    uncontrolled(&local_spec, 3, &K1, vec![11, 10, 31], 0.5, Floor::Off),
                    10.0,
                    2,
                ),
            ];
            let mut events = 0u64;
            for (cell, global, local, tau, seeds) in &cells {
                let names = global.counter_names();
                let at = |k: &str| names.iter().position(|n| *n == k).unwrap();
                let mut rec = Recorder::new(grid(tau / 40.0, 40), 3);
                let mut sc = MicroScratch::default();
                for seed in 0..*seeds {
                    let a = run(global, *tau, &mut rec, &mut sc, 500 + seed);
                    let ca = rec.counts.clone();
                    let mut b = run(local, *tau, &mut rec, &mut sc, 500 + seed);
                    assert_eq!(
                        ca, rec.counts,
                        "{name}, {cell}, seed {seed}: recorded counts differ (18 x 18 arena, R = 30 > diagonal 25.46)"
                    );
                    assert!(b.counters[at("candidates")] > 0, "{name}, {cell}");
                    b.counters[at("candidates")] = 0;
                    assert_eq!(
                        a, b,
                        "{name}, {cell}, seed {seed}: outcome or counters differ"
                    );
                    events += a.events;
                    conflicts += a.counters[at("skipped_switched")];
                    saturated += a.counters[at("saturated")];
                }
            }
            assert!(
                events > 0,
                "{name}: the trials must switch tasks for the comparison to mean anything"
            );
        }
    }
    assert!(
        conflicts > 0 && saturated > 0,
        "the cells must exercise conflicts ({conflicts}) and saturation ({saturated})"
    );
}
