//! Calibration by simulation (`calibration = "simulated"`, MODEL.md §14.2):
//! the measured encounter-rate curve against the analytic one where both
//! hold (ballistic robots, specular walls), and the realised per-pair rate
//! at the measured radii for the other motions.

use crate::common::assert_spec_error;
use ensemble::engine::micro::{
    calibration, Calibration, Collisions, Micro, MicroScratch, MicroSpec, Motion, SimulatedSpec,
};
use ensemble::engine::{Budget, Floor, Recorder};
use ensemble::rng::trial_rng;
use std::sync::Arc;

fn budget() -> Budget {
    Budget {
        max_events: u64::MAX,
        wall_s: None,
    }
}

/// Ballistic robots with specular walls in 18 x 18 (300 robots, radius cap
/// 4.5, 36 radii, 455 time units measured: about 40,000 crossings at
/// r = 0.25): the measured curve's radius for the analytic rate at r is r
/// within 2%, for r = 0.25, 0.5, 1, 2 and 4 (measured: 0.2498, 0.4979,
/// 0.9934, 1.9788, 3.9438).
#[test]
fn simulated_curve_reproduces_the_analytic_radii() {
    let spec = MicroSpec {
        calibration: Calibration::Simulated,
        radius_cap: Some(4.5),
        simulated: Some(SimulatedSpec {
            time: Some(455.0),
            burn_in: None,
            radii: Some(36),
        }),
        interactions: Some(false),
        ..MicroSpec::default()
    };
    let k = [0.0, 0.0, 0.0, 0.0];
    let mut mi = Micro::new(
        &spec,
        2,
        &k,
        vec![150, 150],
        1.0,
        Floor::Reject,
        vec![0.0; 4],
        vec![false; 4],
        None,
    )
    .expect("a valid cell");
    let report = mi.calibrate_by_simulation(11).expect("a measurement");
    assert!(
        report.crossings[1] > 35_000,
        "crossings at r = 0.25: {}",
        report.crossings[1]
    );
    for r in [0.25, 0.5, 1.0, 2.0, 4.0] {
        let kappa = calibration::crossing_rate(r, 18.0, 18.0, 1.0);
        let got = mi.radius_for_rate(kappa);
        println!("r = {r}: simulated radius {got:.4} for the analytic rate {kappa:.6}");
        assert!(
            (got / r - 1.0).abs() < 0.02,
            "r = {r}: the simulated curve gives {got:.4} for the analytic rate {kappa:.6}"
        );
    }
}

/// The realised per-pair encounter rate at the simulated radius of a target
/// (as tests/micro.rs measures the analytic one: one robot in each of 30
/// losing tasks, 60 robots of the winning task, every firing blocked by the
/// floor, so the configuration never changes): within 3% of the target for
/// the correlated random walk, Lévy runs, random waypoints and elastic
/// collisions (body radius 0.2), with about
/// 40,000 encounters (SE about 0.5%) at a target of the analytic rate at
/// r = 1. Measured: 0.988 (SE 0.004), 0.997 (0.009), 0.995 (0.009) and
/// 1.004 (0.003; its simulated radius 1.014). The
/// waypoint robots crowd the centre and meet more often than uniform ones:
/// their simulated radius for that target is 0.75, not 1.
#[test]
fn realised_rate_matches_the_target_at_simulated_radii() {
    let (ml, nb) = (30usize, 60i64);
    let m = ml + 1;
    let kappa = calibration::crossing_rate(1.0, 18.0, 18.0, 1.0);
    let n = ml as f64 + nb as f64;
    let mut k = vec![0.0; m * m];
    for i in 0..ml {
        k[ml * m + i] = kappa * n;
    }
    let mut init = vec![1i64; m];
    init[ml] = nb;
    let motions: [(&str, MicroSpec); 4] = [
        (
            "crw",
            MicroSpec {
                rotational_noise: Some(0.5),
                ..MicroSpec::default()
            },
        ),
        (
            "levy",
            MicroSpec {
                motion: Some(Motion::Levy),
                levy_exponent: Some(1.5),
                levy_min_run: Some(1.0),
                ..MicroSpec::default()
            },
        ),
        (
            "waypoint",
            MicroSpec {
                motion: Some(Motion::Waypoint),
                waypoint_pause: Some(1.0),
                ..MicroSpec::default()
            },
        ),
        (
            "elastic",
            MicroSpec {
                collisions: Collisions::Elastic,
                body_radius: Some(0.2),
                ..MicroSpec::default()
            },
        ),
    ];
    for (q, (name, base)) in motions.into_iter().enumerate() {
        let spec = MicroSpec {
            calibration: Calibration::Simulated,
            radius_cap: Some(3.0),
            simulated: Some(SimulatedSpec {
                time: Some(1400.0),
                burn_in: None,
                radii: Some(24),
            }),
            interactions: Some(false),
            ..base.clone()
        };
        let mut mi = Micro::new(
            &spec,
            m,
            &k,
            init.clone(),
            1.0,
            Floor::Reject,
            vec![0.0; m * m],
            vec![false; m * m],
            None,
        )
        .expect("a valid cell");
        mi.calibrate_by_simulation(50 + q as u64)
            .expect("a measurement");
        let r = mi.radius_for_rate(kappa);
        let pairs = ml as f64 * nb as f64;
        let trials = 10u64;
        let tau = (40_000.0 / (pairs * kappa * trials as f64) / 0.01).ceil() * 0.01;
        let mut rec = Recorder::new(Arc::new(vec![0.0, tau]), m);
        let mut sc = MicroScratch::default();
        let mut ratios = Vec::new();
        for t in 0..trials {
            let o = mi.simulate(
                tau,
                budget(),
                &mut trial_rng(7_000 + 100 * q as u64 + t),
                &mut rec,
                &mut sc,
            );
            assert_eq!(o.events, 0, "{name}: every firing is blocked");
            ratios.push(o.blocked_events as f64 / (pairs * tau * kappa));
        }
        let mean = ratios.iter().sum::<f64>() / trials as f64;
        let se = (ratios.iter().map(|x| (x - mean).powi(2)).sum::<f64>()
            / (trials as f64 - 1.0)
            / trials as f64)
            .sqrt();
        println!("{name}: simulated radius {r:.4} (analytic 1), realised / target {mean:.4} (SE {se:.4})");
        assert!(
            (mean - 1.0).abs() < 0.03,
            "{name}: realised per-pair rate / target = {mean:.4} at the simulated radius {r:.4}, expected 1 within 3% (SE {se:.4})"
        );
    }
}

/// `simulated` settings and `interaction = "doi"` are checked by name.
#[test]
fn simulated_errors_name_their_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str); 4] = [
        (
            "doi",
            "calibration = \"simulated\"\ninteraction = \"doi\"",
            "micro.calibration",
        ),
        (
            "time",
            "calibration = \"simulated\"\nsimulated = { time = -1.0 }",
            "micro.simulated.time",
        ),
        (
            "radii",
            "calibration = \"simulated\"\nsimulated = { radii = 2 }",
            "micro.simulated.radii",
        ),
        (
            "unknown",
            "calibration = \"simulated\"\nsimulated = { steps = 2 }",
            "steps",
        ),
    ];
    for (name, micro, want) in cases {
        let text = format!(
            "name = \"{name}\"\nengine = \"micro\"\nreplicates = 2\nt_end = 1.0\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 25, 25]\n[micro]\n{micro}\n"
        );
        assert_spec_error(dir.path(), name, &text, want);
    }
}
