//! Motion models of the micro engine (MODEL.md §14.2): the Lévy runs' tail,
//! the random waypoint's pauses, and the errors of their keys. The
//! invariants (arena, N, speeds, reproducibility) of every motion are in
//! tests/micro.rs's variants.

use crate::common::assert_spec_error;
use ensemble::engine::micro::{
    Collisions, Micro, MicroFrame, MicroObserver, MicroScratch, MicroSpec, Motion,
};
use ensemble::engine::{Budget, Floor, Recorder};
use ensemble::rng::trial_rng;
use std::sync::Arc;

const K1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];

fn budget() -> Budget {
    Budget {
        max_events: u64::MAX,
        wall_s: None,
    }
}

fn cell(spec: &MicroSpec, init: Vec<i64>) -> Micro {
    Micro::new(
        spec,
        3,
        &K1,
        init,
        0.1,
        Floor::Reject,
        vec![0.0; 9],
        vec![false; 9],
        None,
    )
    .expect("a valid micro cell")
}

/// Per robot identity: its velocity at the last frame, the step of its
/// first heading change, and its paused and total steps.
#[derive(Default)]
struct Track {
    vel: Vec<[f32; 2]>,
    first_turn: Vec<Option<u64>>,
    paused: Vec<u64>,
    steps: u64,
}

impl MicroObserver for Track {
    fn start(&mut self, f: &MicroFrame<'_>) {
        let n = f.ids.len();
        self.vel = vec![[0.0; 2]; n];
        self.first_turn = vec![None; n];
        self.paused = vec![0; n];
        for (l, &id) in f.ids.iter().enumerate() {
            self.vel[id as usize] = f.velocities[l];
        }
    }
    fn step(&mut self, f: &MicroFrame<'_>) {
        self.steps += 1;
        for (l, &id) in f.ids.iter().enumerate() {
            let id = id as usize;
            let v = f.velocities[l];
            if v != self.vel[id] && self.first_turn[id].is_none() {
                self.first_turn[id] = Some(f.step);
            }
            if v == [0.0; 2] {
                self.paused[id] += 1;
            }
            self.vel[id] = v;
        }
    }
}

/// Lévy runs (alpha = 1.5, l_min = 0.5) in an arena too large for any wall
/// to be reached: the first run of each robot, drawn at the start, outlasts
/// x with probability (l_min / x)^alpha (checked at x = 1, 2 and 5 over
/// 6,000 robots, within 5 SE); with speed 1 and dt = 0.01, a run of length
/// l ends at the step ceil(l / 0.01).
#[test]
fn levy_runs_have_the_pareto_tail() {
    let spec = MicroSpec {
        lx: Some(1e6),
        ly: Some(1e6),
        motion: Some(Motion::Levy),
        levy_exponent: Some(1.5),
        levy_min_run: Some(0.5),
        interactions: Some(false),
        ..MicroSpec::default()
    };
    let mi = cell(&spec, vec![1000, 1000, 1000]);
    let mut rec = Recorder::new(Arc::new(vec![0.0]), 3);
    let mut sc = MicroScratch::default();
    let mut first: Vec<Option<u64>> = Vec::new();
    for seed in 0..2 {
        let mut t = Track::default();
        // 6 simulation time units: 600 steps.
        mi.simulate_observed(
            6.0,
            budget(),
            &mut trial_rng(seed),
            &mut rec,
            &mut sc,
            &mut t,
        );
        assert_eq!(t.steps, 600);
        first.extend(t.first_turn);
    }
    let n = first.len() as f64;
    for x in [1.0, 2.0, 5.0] {
        let steps = (x / 0.01f64).round() as u64;
        let p = first.iter().filter(|s| s.is_none_or(|s| s > steps)).count() as f64 / n;
        let want = (0.5f64 / x).powf(1.5);
        let se = (want * (1.0 - want) / n).sqrt();
        assert!(
            (p - want).abs() <= 5.0 * se,
            "P(run > {x}) = {p:.4}, expected {want:.4} (SE {se:.4})"
        );
    }
    // Nothing turns before the shortest run ends.
    assert!(first.iter().all(|s| s.is_none_or(|s| s >= 50)));
}

/// Random waypoint in 18 x 18 at speed 1 with pauses of 5: the long-run
/// fraction of time paused is `pause / (pause + E[D] / v)`, with E[D] =
/// 0.521405 L the mean distance between two uniform points of a square of
/// side L, here 0.3476 (the trial starts with a leg, at the start of a
/// cycle; 1,000 time units are about 70 cycles). Within 5 SE over 200
/// robots (their fractions are independent).
#[test]
fn waypoint_pauses_take_their_share_of_time() {
    let spec = MicroSpec {
        motion: Some(Motion::Waypoint),
        waypoint_pause: Some(5.0),
        interactions: Some(false),
        ..MicroSpec::default()
    };
    let mi = cell(&spec, vec![100, 100, 0]);
    let mut rec = Recorder::new(Arc::new(vec![0.0]), 3);
    let mut sc = MicroScratch::default();
    let mut t = Track::default();
    mi.simulate_observed(
        1000.0,
        budget(),
        &mut trial_rng(3),
        &mut rec,
        &mut sc,
        &mut t,
    );
    let fr: Vec<f64> = t
        .paused
        .iter()
        .map(|&p| p as f64 / t.steps as f64)
        .collect();
    let n = fr.len() as f64;
    let mean = fr.iter().sum::<f64>() / n;
    let se = (fr.iter().map(|f| (f - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    let ed = 18.0 * (2.0 + 2f64.sqrt() + 5.0 * (1.0 + 2f64.sqrt()).ln()) / 15.0;
    let want = 5.0 / (5.0 + ed);
    assert!(
        (mean - want).abs() <= 5.0 * se,
        "paused fraction {mean:.4}, expected {want:.4} (SE {se:.4})"
    );
}

/// The motion keys' errors name the key, exit 2 and do not panic.
#[test]
fn motion_errors_name_their_key() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str); 6] = [
        ("unused", "levy_exponent = -2.0", "micro.levy_exponent"),
        ("crw", "motion = \"crw\"", "micro.motion"),
        (
            "ballistic",
            "motion = \"ballistic\"\nrotational_noise = 0.5",
            "micro.rotational_noise",
        ),
        (
            "pause",
            "motion = \"waypoint\"\nwaypoint_pause = -1.0",
            "micro.waypoint_pause",
        ),
        (
            "levy",
            "motion = \"levy\"\nlevy_exponent = 0.0",
            "micro.levy_exponent",
        ),
        ("body", "collisions = \"elastic\"", "micro.body_radius"),
    ];
    for (name, micro, want) in cases {
        let text = format!(
            "name = \"{name}\"\nengine = \"micro\"\nreplicates = 2\nt_end = 1.0\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 25, 25]\n[micro]\n{micro}\n"
        );
        assert_spec_error(dir.path(), name, &text, want);
    }
}

/// The closest pair of every step, and whether a robot left the arena.
#[derive(Default)]
struct Closest {
    min_d: f64,
    outside: u64,
    steps: u64,
}

impl MicroObserver for Closest {
    fn step(&mut self, f: &MicroFrame<'_>) {
        self.steps += 1;
        let p = f.positions;
        for a in 0..p.len() {
            if !((0.0..=18.0).contains(&p[a][0]) && (0.0..=18.0).contains(&p[a][1])) {
                self.outside += 1;
            }
            for b in a + 1..p.len() {
                let d = (p[a][0] - p[b][0]).hypot(p[a][1] - p[b][1]);
                self.min_d = self.min_d.min(d);
            }
        }
    }
}

/// Elastic robots (body radius 0.3, 52 robots in 18 x 18, with and without
/// a Lévy motion) never overlap by more than 1% of the body diameter after
/// a step, stay in the arena and keep N; without collisions they do
/// overlap (the check can fail).
#[test]
fn elastic_robots_do_not_overlap() {
    let rho = 0.3;
    for (name, collisions, motion) in [
        ("elastic", Collisions::Elastic, None),
        ("elastic levy", Collisions::Elastic, Some(Motion::Levy)),
        ("none", Collisions::None, None),
    ] {
        let spec = MicroSpec {
            collisions,
            body_radius: (collisions != Collisions::None).then_some(rho),
            motion,
            interactions: Some(false),
            ..MicroSpec::default()
        };
        let mi = cell(&spec, vec![11, 10, 31]);
        let mut rec = Recorder::new(Arc::new(vec![0.0, 20.0]), 3);
        let mut sc = MicroScratch::default();
        let mut obs = Closest {
            min_d: f64::INFINITY,
            ..Closest::default()
        };
        let o = mi.simulate_observed(
            20.0,
            budget(),
            &mut trial_rng(9),
            &mut rec,
            &mut sc,
            &mut obs,
        );
        assert_eq!(o.final_state.iter().sum::<i64>(), 52, "{name}");
        assert_eq!(obs.outside, 0, "{name}: a robot left the arena");
        assert_eq!(obs.steps, 2000, "{name}");
        let floor = 2.0 * rho * 0.99;
        println!(
            "{name}: closest pair {:.4} (two body radii {})",
            obs.min_d,
            2.0 * rho
        );
        if collisions == Collisions::None {
            assert!(obs.min_d < floor, "{name}: points overlap somewhere");
        } else {
            assert!(
                obs.min_d >= floor,
                "{name}: robots {:.4} apart, below 99% of two body radii ({floor:.4})",
                obs.min_d
            );
        }
    }
}

/// The largest distance a robot (by identity) moved in one step.
#[derive(Default)]
struct Farthest {
    last: Vec<[f64; 2]>,
    max_step: f64,
    steps: u64,
}

impl MicroObserver for Farthest {
    fn start(&mut self, f: &MicroFrame<'_>) {
        self.last = vec![[0.0; 2]; f.positions.len()];
        for (p, &id) in f.positions.iter().zip(f.ids) {
            self.last[id as usize] = *p;
        }
    }

    fn step(&mut self, f: &MicroFrame<'_>) {
        self.steps += 1;
        for (p, &id) in f.positions.iter().zip(f.ids) {
            let q = &mut self.last[id as usize];
            self.max_step = self.max_step.max((p[0] - q[0]).hypot(p[1] - q[1]));
            *q = *p;
        }
    }
}

/// The searches of a step (the stencils of the pair search, the Verlet
/// lists of local estimation) hold only if no robot moves more than the
/// engine's margin in a step, `2 v dt` (its move and its collision
/// correction) plus 1e-6 of it for the speed's single precision. Crowds of
/// large bodies (340 robots of radius 0.3 in 18 x 18, 30% of the floor
/// covered) against the walls, elastic and repulsive, ballistic and
/// waypoint motion, 10 trials of 1,000 steps each: the largest step stays
/// within it.
#[test]
fn no_robot_moves_more_than_twice_its_speed_in_a_step() {
    let (v, dt) = (1.0, 0.01);
    let mut seen = 0.0f64;
    for collisions in [Collisions::Elastic, Collisions::Repulsive] {
        for motion in [None, Some(Motion::Waypoint)] {
            let spec = MicroSpec {
                collisions,
                body_radius: Some(0.3),
                motion,
                interactions: Some(false),
                ..MicroSpec::default()
            };
            let mi = cell(&spec, vec![60, 60, 220]);
            let mut rec = Recorder::new(Arc::new(vec![0.0, 10.0]), 3);
            let mut sc = MicroScratch::default();
            let mut obs = Farthest::default();
            for seed in 0..10 {
                let mut rng = trial_rng(seed);
                mi.simulate_observed(10.0, budget(), &mut rng, &mut rec, &mut sc, &mut obs);
            }
            let what = format!("{collisions:?} {motion:?}");
            assert_eq!(obs.steps, 10_000, "{what}");
            let margin = 2.0 * v * dt * (1.0 + 1e-6);
            assert!(
                obs.max_step <= margin,
                "{what}: a robot moved {} in one step, beyond the margin {margin}",
                obs.max_step
            );
            println!(
                "{what}: largest step {:.6} (v dt = {})",
                obs.max_step,
                v * dt
            );
            seen = seen.max(obs.max_step);
        }
    }
    // The crowd pushes robots further than their move (the test can fail).
    assert!(
        seen > 1.5 * v * dt,
        "largest step {seen}: no correction was tested"
    );
}
