//! Dwell (service) times (MODEL.md §14.1): the micro engine's busy robots
//! against the pairwise SSA with active and busy sub-populations, that SSA
//! against its mean field, the limit of no dwell, the rules a busy robot
//! follows, and the tables and errors of a sweep with dwell times.
//!
//! Statistical checks use fixed seeds and print the expected value and its
//! standard error on failure.

use crate::common::{assert_spec_error, sweep, write};
use ensemble::engine::dwell::{DwellDist, DwellSpec};
use ensemble::engine::micro::{
    BusyMotion, Micro, MicroFrame, MicroObserver, MicroScratch, MicroSpec,
};
use ensemble::engine::task::{ChannelSpec, Scratch, TaskSsa};
use ensemble::engine::{Budget, Floor, Recorder, StopReason};
use ensemble::output::read::Table;
use ensemble::rng::trial_rng;
use std::sync::Arc;

/// Example 1 (REF1): K = [[0,0,0],[2,0,-0.2],[-1.5,0.4,0]].
const K1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];

/// The allowance of the micro engine against the well-mixed SSA beyond
/// 4 SE (fractions): the calibration's and the depletion's effects, as in
/// tests/micro.rs.
const SLACK: f64 = 0.01;

fn budget() -> Budget {
    Budget {
        max_events: u64::MAX,
        wall_s: None,
    }
}

fn exponential(mean: f64) -> Option<DwellSpec> {
    Some(DwellSpec {
        dist: DwellDist::Exponential,
        mean,
        cv: None,
    })
}

fn micro(spec: &MicroSpec, init: Vec<i64>, s: f64) -> Micro {
    Micro::new(
        spec,
        3,
        &K1,
        init,
        s,
        Floor::Reject,
        vec![0.0; 9],
        vec![false; 9],
        None,
    )
    .expect("a valid micro cell")
}

/// The pairwise SSA of Example 1 with per-pair rates `s |K| / N`, as the
/// plan builds it, with exponential dwell of mean `d` (none if 0).
fn ssa(init: Vec<i64>, s: f64, d: f64) -> TaskSsa {
    let nf = init.iter().sum::<i64>() as f64;
    let mut channels = Vec::new();
    for i in 0..3 {
        for j in 0..3 {
            let k = K1[i * 3 + j];
            if i != j && k != 0.0 {
                let (winner, loser) = if k > 0.0 { (i, j) } else { (j, i) };
                channels.push(ChannelSpec::Pair {
                    c: s * k.abs() / nf,
                    winner,
                    loser,
                });
            }
        }
    }
    let net = TaskSsa::new(3, init, &channels, s, Floor::Reject, None);
    if d > 0.0 {
        net.with_dwell(d).expect("an open-loop pairwise network")
    } else {
        net
    }
}

/// Per output time and task, the mean and SE of `count / N` over trials.
struct Ens {
    mean: Vec<f64>,
    se: Vec<f64>,
}

fn ens(rows: &[Vec<i64>], n: f64) -> Ens {
    let len = rows[0].len();
    let r = rows.len() as f64;
    let (mut mean, mut se) = (vec![0.0; len], vec![0.0; len]);
    for q in 0..len {
        let x: Vec<f64> = rows.iter().map(|row| row[q] as f64 / n).collect();
        let m = x.iter().sum::<f64>() / r;
        let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (r - 1.0);
        mean[q] = m;
        se[q] = (v / r).sqrt();
    }
    Ens { mean, se }
}

/// The largest |z| of two ensembles, and the first (time, task, means, SE)
/// beyond `4 SE + slack`.
fn compare(a: &Ens, b: &Ens, dt: f64, slack: f64) -> (f64, Option<String>) {
    let mut zmax = 0.0f64;
    let mut bad = None;
    for q in 0..a.mean.len() {
        let d = (a.mean[q] - b.mean[q]).abs();
        let se = (a.se[q].powi(2) + b.se[q].powi(2)).sqrt();
        if se > 0.0 {
            zmax = zmax.max(d / se);
        }
        if d > 4.0 * se + slack && bad.is_none() {
            bad = Some(format!(
                "t = {}, task {}: means {:.4} and {:.4}, SE of the difference {:.4}",
                (q / 3) as f64 * dt,
                q % 3,
                a.mean[q],
                b.mean[q],
                se
            ));
        }
    }
    (zmax, bad)
}

fn grid(step: f64, n: usize) -> Arc<Vec<f64>> {
    Arc::new((0..=n).map(|k| k as f64 * step).collect())
}

/// Micro with exponential dwell (mean 0.5 reference units, busy robots
/// moving) follows the SSA with active and busy sub-populations: Example 1,
/// N = 52, s = 0.1 (the radii of tests/micro.rs's comparison), 300 trials
/// each, output times t = 0, 0.5, ..., 10: the fractions and the busy
/// fractions of every task within 4 SE plus the micro allowance, and the
/// largest |z| at most 4.
#[test]
fn micro_with_dwell_follows_the_ssa_with_busy_robots() {
    let (s, init, trials) = (0.1, vec![11i64, 10, 31], 300u64);
    let spec = MicroSpec {
        dwell: exponential(0.5),
        ..MicroSpec::default()
    };
    let mi = micro(&spec, init.clone(), s);
    let net = ssa(init, s, 0.5);
    let g = grid(0.5 / s, 20);
    let tau = 10.0 / s;
    let mut rec = Recorder::new(g, 3).with_busy();
    let (mut sc, mut ssc) = (MicroScratch::default(), Scratch::default());
    let (mut mc, mut mb, mut sc_, mut sb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for t in 0..trials {
        let o = mi.simulate(tau, budget(), &mut trial_rng(5_000 + t), &mut rec, &mut sc);
        assert_eq!(o.stop, StopReason::TEnd);
        mc.push(rec.counts.clone());
        mb.push(rec.busy.clone());
        let o = net.simulate(tau, budget(), &mut trial_rng(7_000 + t), &mut rec, &mut ssc);
        assert_eq!(o.stop, StopReason::TEnd);
        sc_.push(rec.counts.clone());
        sb.push(rec.busy.clone());
    }
    let (zc, bad_c) = compare(&ens(&mc, 52.0), &ens(&sc_, 52.0), 0.5, SLACK);
    let (zb, bad_b) = compare(&ens(&mb, 52.0), &ens(&sb, 52.0), 0.5, SLACK);
    println!(
        "micro vs SSA with busy robots: max |z| {zc:.2} (fractions), {zb:.2} (busy fractions)"
    );
    assert!(bad_c.is_none(), "fractions: {}", bad_c.unwrap_or_default());
    assert!(
        bad_b.is_none(),
        "busy fractions: {}",
        bad_b.unwrap_or_default()
    );
    // And without the allowance (measured: 1.42 and 2.02).
    assert!(
        zc <= 4.0 && zb <= 4.0,
        "max |z| {zc:.2} (fractions), {zb:.2} (busy fractions)"
    );
    // The dwell matters: at t = 5 a sizeable part of the team is busy.
    let busy5: f64 = (0..3).map(|i| ens(&sb, 52.0).mean[10 * 3 + i]).sum();
    assert!(busy5 > 0.05, "busy fraction at t = 5: {busy5}");
}

/// The mean field of §14.1 in reference time, Example 1: for each channel
/// "a loser becomes winner" at `|K| a_w a_l`, `a_l -> b_w`; release `b_i /
/// d` (`d = 0`: no busy robots, `a_l -> a_w`, the replicator with K − Kᵀ).
/// RK4 with a small step; returns (n_i, b_i) fractions at `times`.
fn mean_field(y0: [f64; 3], d: f64, times: &[f64]) -> Vec<([f64; 3], [f64; 3])> {
    let chans: Vec<(f64, usize, usize)> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .filter(|&(i, j)| i != j && K1[i * 3 + j] != 0.0)
        .map(|(i, j)| {
            let k = K1[i * 3 + j];
            if k > 0.0 {
                (k, i, j)
            } else {
                (-k, j, i)
            }
        })
        .collect();
    let f = |x: &[f64; 6]| -> [f64; 6] {
        let mut dx = [0.0; 6];
        for &(k, w, l) in &chans {
            let r = k * x[w] * x[l];
            dx[l] -= r;
            dx[if d > 0.0 { 3 + w } else { w }] += r;
        }
        for i in (0..3).filter(|_| d > 0.0) {
            let r = x[3 + i] / d;
            dx[3 + i] -= r;
            dx[i] += r;
        }
        dx
    };
    let mut x = [y0[0], y0[1], y0[2], 0.0, 0.0, 0.0];
    let h: f64 = 1e-3;
    let mut t: f64 = 0.0;
    let mut out = Vec::new();
    for &target in times {
        while t < target - 1e-12 {
            let step = h.min(target - t);
            let k1 = f(&x);
            let add = |a: &[f64; 6], b: &[f64; 6], c: f64| {
                let mut r = *a;
                for q in 0..6 {
                    r[q] += c * b[q];
                }
                r
            };
            let k2 = f(&add(&x, &k1, step / 2.0));
            let k3 = f(&add(&x, &k2, step / 2.0));
            let k4 = f(&add(&x, &k3, step));
            for q in 0..6 {
                x[q] += step / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]);
            }
            t += step;
        }
        let n = [x[0] + x[3], x[1] + x[4], x[2] + x[5]];
        out.push((n, [x[3], x[4], x[5]]));
    }
    out
}

/// The SSA with busy robots follows its mean field (§14.1) at N = 20,000:
/// 60 trials, the fractions and busy fractions at t = 1, ..., 6 within
/// 5 SE of the ODE (the O(1/N) bias is far below the SE), for a short
/// and a long dwell; counts and busy counts stay consistent.
#[test]
fn ssa_with_busy_robots_follows_its_mean_field() {
    let n = 20_000i64;
    let init = vec![4_000, 4_000, 12_000];
    let times: Vec<f64> = (0..=6).map(|k| k as f64).collect();
    for d in [0.2, 2.0] {
        let net = ssa(init.clone(), 1.0, d);
        let mut rec = Recorder::new(Arc::new(times.clone()), 3).with_busy();
        let mut sc = Scratch::default();
        let (mut rc, mut rb) = (Vec::new(), Vec::new());
        for t in 0..60 {
            let o = net.simulate(6.0, budget(), &mut trial_rng(100 + t), &mut rec, &mut sc);
            assert_eq!(o.stop, StopReason::TEnd);
            for (c, b) in rec.counts.iter().zip(&rec.busy) {
                assert!((0..=*c).contains(b), "busy {b} of {c} robots");
            }
            assert_eq!(o.final_state.iter().sum::<i64>(), n);
            rc.push(rec.counts.clone());
            rb.push(rec.busy.clone());
        }
        let (ec, eb) = (ens(&rc, n as f64), ens(&rb, n as f64));
        let mf = mean_field([0.2, 0.2, 0.6], d, &times);
        for (k, (yn, yb)) in mf.iter().enumerate().skip(1) {
            for i in 0..3 {
                let q = k * 3 + i;
                for (what, got, se, want) in [
                    ("fraction", ec.mean[q], ec.se[q], yn[i]),
                    ("busy fraction", eb.mean[q], eb.se[q], yb[i]),
                ] {
                    assert!(
                        (got - want).abs() <= 5.0 * se,
                        "d = {d}, t = {k}, task {i}: {what} {got:.5}, mean field {want:.5} (SE {se:.5})"
                    );
                }
            }
        }
        println!(
            "d = {d}: busy fraction at t = 6: SSA {:.4}, mean field {:.4}",
            (0..3).map(|i| eb.mean[18 + i]).sum::<f64>(),
            mf[6].1.iter().sum::<f64>()
        );
    }
}

/// `reference = "pairwise_mean_field"` with dwell times is the mean field of
/// §14.1, which the SSA with busy robots follows (above): the `ystar`
/// column at t = 1, ..., 6 is this file's RK4 integration of it within
/// 1e-6, for a short and a long dwell, and the replicator with K − Kᵀ
/// without dwell (before, every cell had that one). At d = 2 the two
/// differ by more than 0.05, so the test tells them apart.
#[test]
fn the_pairwise_mean_field_reference_has_the_busy_robots() {
    let dir = tempfile::tempdir().unwrap();
    let spec = r#"
name = "mean_field_dwell"
engine = "ssa"
replicates = 1
seed = 3
t_end = 6.0
dt_out = 1.0
reference = "pairwise_mean_field"

[model]
preset = "example1"

[init]
counts = [11, 10, 31]

[ssa]
time_scale = 0.1
dwell = { dist = "exponential", mean = 0.2 }

[grid]
"ssa.dwell.mean" = [0.0, 0.2, 2.0]
"#;
    let path = write(dir.path(), "mf.toml", spec);
    let out = dir.path().join("out");
    sweep(&path, &out, &["--timeseries", "--quiet"])
        .assert()
        .success();
    let ts = Table::read(&out.join("timeseries.parquet")).unwrap();
    let (cell, t, task, ystar) = (
        ts.f64("cell_id").unwrap(),
        ts.f64("t").unwrap(),
        ts.f64("task").unwrap(),
        ts.f64("ystar").unwrap(),
    );
    let times: Vec<f64> = (0..=6).map(|k| k as f64).collect();
    let mut seen = 0;
    let mut gap: f64 = 0.0;
    for (c, d) in [0.0, 0.2, 2.0].into_iter().enumerate() {
        let mf = mean_field([0.2, 0.2, 0.6], d, &times);
        let plain = mean_field([0.2, 0.2, 0.6], 0.0, &times);
        for r in (0..cell.len()).filter(|&r| cell[r] == c as f64) {
            let (k, i) = (t[r].round() as usize, task[r] as usize);
            let want = mf[k].0[i];
            assert!(
                (ystar[r] - want).abs() < 1e-6,
                "d = {d}, t = {k}, task {i}: ystar {} against the mean field {want}",
                ystar[r]
            );
            if d == 2.0 {
                gap = gap.max((want - plain[k].0[i]).abs());
            }
            seen += 1;
        }
    }
    assert_eq!(seen, 3 * 7 * 3, "every cell, time and task");
    assert!(
        gap > 0.05,
        "the dwell's mean field differs from K - K^T by {gap}"
    );
}

/// Dwell -> 0 is today's engines. A fixed dwell below one step never makes
/// a robot busy and draws nothing: the micro trial is the same bit for bit
/// (counts, outcome, draws). An exponential dwell of mean 1e-6 and the
/// SSA with a release rate of 10^5 per busy robot are today's micro engine
/// and pairwise SSA in law (300 trials each, within 4.5 SE, no allowance).
#[test]
fn no_dwell_is_the_limit_of_a_short_dwell() {
    let (s, init) = (0.1, vec![11i64, 10, 31]);
    let plain = micro(&MicroSpec::default(), init.clone(), s);
    let fixed = micro(
        &MicroSpec {
            dwell: Some(DwellSpec {
                dist: DwellDist::Fixed,
                mean: 0.5 * 0.01 * s,
                cv: None,
            }),
            ..MicroSpec::default()
        },
        init.clone(),
        s,
    );
    let g = grid(0.5 / s, 20);
    let tau = 10.0 / s;
    let mut rec = Recorder::new(g.clone(), 3).with_busy();
    let mut sc = MicroScratch::default();
    for seed in 0..20 {
        let (mut r1, mut r2) = (trial_rng(seed), trial_rng(seed));
        let a = plain.simulate(tau, budget(), &mut r1, &mut rec, &mut sc);
        let ca = rec.counts.clone();
        let b = fixed.simulate(tau, budget(), &mut r2, &mut rec, &mut sc);
        assert_eq!(rec.counts, ca, "seed {seed}: counts");
        assert!(rec.busy.iter().all(|&x| x == 0), "seed {seed}: nobody busy");
        assert_eq!(a.events, b.events, "seed {seed}");
        assert_eq!(a.final_state, b.final_state, "seed {seed}");
        assert_eq!(
            a.counters[..],
            b.counters[..a.counters.len()],
            "seed {seed}: counters"
        );
        assert_eq!(b.counters.last(), Some(&0), "seed {seed}: skipped_busy");
        assert_eq!(
            rand::RngCore::next_u64(&mut r1),
            rand::RngCore::next_u64(&mut r2),
            "seed {seed}: the generators afterwards"
        );
    }
    // In law.
    let short = micro(
        &MicroSpec {
            dwell: exponential(1e-6),
            ..MicroSpec::default()
        },
        init.clone(),
        s,
    );
    let (ssa0, ssa_short) = (ssa(init.clone(), s, 0.0), ssa(init, s, 1e-6));
    let mut ssc = Scratch::default();
    let run_all = |f: &mut dyn FnMut(u64) -> Vec<i64>| (0..300u64).map(f).collect::<Vec<_>>();
    let mut rec2 = Recorder::new(g, 3).with_busy();
    let a = run_all(&mut |t| {
        plain.simulate(tau, budget(), &mut trial_rng(1_000 + t), &mut rec2, &mut sc);
        rec2.counts.clone()
    });
    let b = run_all(&mut |t| {
        short.simulate(tau, budget(), &mut trial_rng(2_000 + t), &mut rec2, &mut sc);
        rec2.counts.clone()
    });
    let c = run_all(&mut |t| {
        ssa0.simulate(
            tau,
            budget(),
            &mut trial_rng(3_000 + t),
            &mut rec2,
            &mut ssc,
        );
        rec2.counts.clone()
    });
    let d = run_all(&mut |t| {
        ssa_short.simulate(
            tau,
            budget(),
            &mut trial_rng(4_000 + t),
            &mut rec2,
            &mut ssc,
        );
        rec2.counts.clone()
    });
    for (what, x, y) in [("micro", &a, &b), ("SSA", &c, &d)] {
        let (ex, ey) = (ens(x, 52.0), ens(y, 52.0));
        let mut zmax = 0.0f64;
        for q in 0..ex.mean.len() {
            let diff = (ex.mean[q] - ey.mean[q]).abs();
            let se = (ex.se[q].powi(2) + ey.se[q].powi(2)).sqrt();
            if se > 0.0 {
                zmax = zmax.max(diff / se);
            }
            assert!(
                diff <= 4.5 * se,
                "{what}, t = {}, task {}: no dwell {:.4}, dwell 1e-6 {:.4} (SE of the difference {se:.4})",
                (q / 3) as f64 * 0.5,
                q % 3,
                ex.mean[q],
                ey.mean[q]
            );
        }
        println!("{what}: no dwell against a dwell of 1e-6: max |z| {zmax:.2}");
    }
}

/// Watches robots by identity: each robot's switches, and whether a busy
/// robot stands still.
struct Watch {
    switches: Vec<u32>,
    last_pos: Vec<[f64; 2]>,
    moved_while_busy: u64,
    busy_until: Vec<u64>,
    steps_per_dwell: u64,
}

impl MicroObserver for Watch {
    fn start(&mut self, f: &MicroFrame<'_>) {
        let n = f.ids.len();
        self.switches = vec![0; n];
        self.last_pos = vec![[0.0; 2]; n];
        self.busy_until = vec![0; n];
        for (l, &id) in f.ids.iter().enumerate() {
            self.last_pos[id as usize] = f.positions[l];
        }
    }
    fn step(&mut self, f: &MicroFrame<'_>) {
        for (l, &id) in f.ids.iter().enumerate() {
            let id = id as usize;
            if f.step < self.busy_until[id] && f.positions[l] != self.last_pos[id] {
                self.moved_while_busy += 1;
            }
            self.last_pos[id] = f.positions[l];
        }
        for sw in f.task_changes() {
            let id = sw.robot as usize;
            assert!(
                f.step >= self.busy_until[id],
                "robot {id} switched at step {} while busy until {}",
                f.step,
                self.busy_until[id]
            );
            self.switches[id] += 1;
            self.busy_until[id] = f.step + self.steps_per_dwell;
        }
    }
}

/// A busy robot neither initiates nor accepts a switch: with a fixed dwell
/// longer than the trial every robot switches at most once (a recruit
/// cannot recruit), firing pairs with a busy robot are counted as
/// skipped; with a fixed dwell of 300 steps no robot switches within 300
/// steps of its last switch, and under `busy_motion = "stop"` a busy robot
/// does not move.
#[test]
fn busy_robots_neither_initiate_nor_accept() {
    let s = 0.1;
    for (mean_steps, motion) in [(1e6, BusyMotion::Move), (300.0, BusyMotion::Stop)] {
        let spec = MicroSpec {
            dwell: Some(DwellSpec {
                dist: DwellDist::Fixed,
                mean: mean_steps * 0.01 * s,
                cv: None,
            }),
            busy_motion: motion,
            ..MicroSpec::default()
        };
        let mi = micro(&spec, vec![11, 10, 31], s);
        let mut rec = Recorder::new(grid(5.0, 20), 3).with_busy();
        let mut sc = MicroScratch::default();
        let (mut switched, mut skipped) = (0u64, 0u64);
        for seed in 0..10 {
            let mut w = Watch {
                switches: Vec::new(),
                last_pos: Vec::new(),
                moved_while_busy: 0,
                busy_until: Vec::new(),
                steps_per_dwell: mean_steps.min(1e9) as u64,
            };
            let o = mi.simulate_observed(
                100.0,
                budget(),
                &mut trial_rng(seed),
                &mut rec,
                &mut sc,
                &mut w,
            );
            if mean_steps > 1e5 {
                assert!(
                    w.switches.iter().all(|&k| k <= 1),
                    "seed {seed}: a robot switched twice under an endless dwell"
                );
                // Everyone who switched is busy to the end.
                let last = &rec.busy[rec.busy.len() - 3..];
                assert_eq!(last.iter().sum::<i64>() as u64, o.events, "seed {seed}");
            }
            if motion == BusyMotion::Stop {
                assert_eq!(w.moved_while_busy, 0, "seed {seed}: a busy robot moved");
            }
            switched += o.events;
            skipped += o.counters.last().copied().unwrap_or(0);
        }
        assert!(switched > 20, "{motion:?}: {switched} switches");
        assert!(skipped > 0, "{motion:?}: no pair was skipped as busy");
        println!("{motion:?}, dwell {mean_steps} steps: {switched} switches, {skipped} busy pairs skipped");
    }
}

const MICRO_SPEC: &str = r#"
name = "dwell_tables"
engine = "micro"
replicates = 6
seed = 4
t_end = 4.0
dt_out = 0.5

[model]
preset = "example1"

[init]
counts = [11, 10, 31]

[micro]
time_scale = 0.1
ssa_peer = 40

[grid]
"micro.dwell.mean" = [0.0, 0.5]
"#;

/// A sweep with dwell times: the trials table has `busy_mean` and
/// `micro_skipped_busy`, the timeseries `busy` (at most `count`, 0 in the
/// cell without dwell), and `busy_mean` is the mean of the recorded busy
/// fractions; the SSA peer runs with busy robots.
#[test]
fn a_sweep_with_dwell_has_busy_columns() {
    let dir = tempfile::tempdir().unwrap();
    let spec = MICRO_SPEC.replace(
        "ssa_peer = 40",
        "ssa_peer = 40\ndwell = { dist = \"exponential\", mean = 0.5 }",
    );
    let path = write(dir.path(), "dwell.toml", &spec);
    let out = dir.path().join("out");
    sweep(&path, &out, &["--timeseries", "--quiet"])
        .assert()
        .success();
    let read = |f: &str| Table::read(&out.join(f)).unwrap();
    let (trials, ts, summary) = (
        read("trials.parquet"),
        read("timeseries.parquet"),
        read("summary.parquet"),
    );
    for (table, col) in [
        (&trials, "busy_mean"),
        (&trials, "micro_skipped_busy"),
        (&ts, "busy"),
        (&summary, "busy_mean_mean"),
        (&summary, "ssa_peer_max_abs_z"),
    ] {
        assert!(
            table.names().iter().any(|n| n == col),
            "missing column {col}: {:?}",
            table.names()
        );
    }
    let (cell, rep, busy, count) = (
        ts.f64("cell_id").unwrap(),
        ts.f64("replicate").unwrap(),
        ts.f64("busy").unwrap(),
        ts.f64("count").unwrap(),
    );
    assert!(busy.iter().zip(&count).all(|(b, c)| b <= c));
    let (tcell, trep, bm) = (
        trials.f64("cell_id").unwrap(),
        trials.f64("replicate").unwrap(),
        trials.f64("busy_mean").unwrap(),
    );
    let mut busy_cell1 = 0.0;
    for r in 0..tcell.len() {
        let sum: f64 = (0..cell.len())
            .filter(|&q| cell[q] == tcell[r] && rep[q] == trep[r])
            .map(|q| busy[q])
            .sum();
        // 9 output times of 52 robots.
        let want = sum / 9.0 / 52.0;
        assert!(
            (bm[r] - want).abs() < 1e-12,
            "trial {r}: busy_mean {} against {want}",
            bm[r]
        );
        if tcell[r] == 0.0 {
            assert_eq!(bm[r], 0.0, "no dwell, nobody busy");
        } else {
            busy_cell1 += bm[r];
        }
    }
    assert!(busy_cell1 > 0.0, "the cell with dwell has busy robots");
}

/// Sweeps without dwell times have no busy column (their tables are those
/// of before, which `check --exact` on the shipped specs confirms), and the
/// spec errors name their field.
#[test]
fn dwell_errors_name_their_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str); 7] = [
        (
            "ssa_fixed",
            "engine = \"ssa\"\n@[ssa]\ndwell = { dist = \"fixed\", mean = 1.0 }",
            "ssa.dwell.dist",
        ),
        (
            "ssa_control",
            "engine = \"ssa\"\n@[ssa]\ndwell = { dist = \"exponential\", mean = 1.0 }\n[control]\ngains = { \"10\" = 2.0 }",
            "ssa.dwell",
        ),
        (
            "ssa_triadic",
            "engine = \"ssa\"\n@[ssa]\nnetwork = \"triadic\"\ndwell = { dist = \"exponential\", mean = 1.0 }",
            "ssa.dwell",
        ),
        (
            "micro_cv",
            "engine = \"micro\"\n@[micro]\ndwell = { dist = \"lognormal\", mean = 1.0 }",
            "micro.dwell.cv",
        ),
        (
            "micro_negative",
            "engine = \"micro\"\n@[micro]\ndwell = { dist = \"fixed\", mean = -1.0 }",
            "micro.dwell.mean",
        ),
        (
            "micro_fixed_mean_field",
            "engine = \"micro\"\nreference = \"pairwise_mean_field\"\n@[micro]\ndwell = { dist = \"fixed\", mean = 1.0 }",
            "reference",
        ),
        (
            "micro_unknown",
            "engine = \"micro\"\n@[micro]\ndwell = { dist = \"fixed\", mean = 1.0, sd = 2.0 }",
            "sd",
        ),
    ];
    for (name, body, want) in cases {
        // The engine line, then the tables.
        let (engine, tables) = body.split_once('@').expect("an engine line");
        let text = format!(
            "name = \"{name}\"\nreplicates = 2\nt_end = 1.0\n{engine}[model]\npreset = \"example1\"\n[init]\ncounts = [11, 10, 31]\n{tables}\n"
        );
        assert_spec_error(dir.path(), name, &text, want);
    }
    // A fixed dwell of mean 0 is no dwell: the SSA peer runs (it was
    // refused for its law); of mean 0.5 the peer has no counterpart.
    let no_grid = MICRO_SPEC.replace("\n[grid]\n\"micro.dwell.mean\" = [0.0, 0.5]\n", "\n");
    for (mean, ok) in [("0.0", true), ("0.5", false)] {
        let spec = no_grid.replace(
            "ssa_peer = 40",
            &format!("ssa_peer = 40\ndwell = {{ dist = \"fixed\", mean = {mean} }}"),
        );
        let path = write(dir.path(), &format!("fixed_{mean}.toml"), &spec);
        let out = dir.path().join(format!("fixed_{mean}"));
        let o = sweep(&path, &out, &["--quiet"]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        if ok {
            assert!(
                o.status.success(),
                "fixed dwell of mean 0 with a peer: {err}"
            );
        } else {
            assert_eq!(o.status.code(), Some(2), "{err}");
            assert!(err.contains("micro.ssa_peer"), "{err}");
        }
    }
    // Without dwell: no busy column.
    let spec = no_grid.clone();
    let path = write(dir.path(), "plain.toml", &spec);
    let out = dir.path().join("plain");
    sweep(&path, &out, &["--timeseries", "--quiet"])
        .assert()
        .success();
    let names = |f: &str| Table::read(&out.join(f)).unwrap().names();
    let (trials, ts) = (names("trials.parquet"), names("timeseries.parquet"));
    for col in ["busy_mean", "busy", "micro_skipped_busy"] {
        assert!(
            !trials.iter().chain(&ts).any(|n| n == col),
            "a sweep without dwell has no {col}"
        );
    }
}

/// With dwell times the realised rates count between active robots: in the
/// well-mixed setting of the comparison above (Example 1, N = 52, s = 0.1,
/// mean dwell 2) every channel's pooled switches over its target switches
/// is 1 within 4 SE (Poisson, 1 / sqrt(target)) plus 3% for the spatial
/// correlations, although 30% of the team is busy; over all robots'
/// exposure the ratio would be about (1 - 0.3)^2 = 0.5. Measured over 400
/// trials: 1.023-1.028 (SE 0.008-0.012) with this dwell, 0.966-1.004
/// without (the depletion of §7.3): the correlations at these radii shift
/// by a few percent either way.
#[test]
fn realised_rates_count_between_active_robots() {
    use ensemble::engine::micro::RateObserver;
    let s = 0.1;
    let (dw, trials) = (2.0, 100u64);
    let spec = MicroSpec {
        dwell: exponential(dw),
        ..MicroSpec::default()
    };
    let mi = micro(&spec, vec![11, 10, 31], s);
    let mut rec = Recorder::new(grid(5.0, 20), 3).with_busy();
    let mut sc = MicroScratch::default();
    let mut pooled: std::collections::BTreeMap<(u32, u32), (u64, f64)> = Default::default();
    let mut busy = 0.0;
    for seed in 0..trials {
        let mut obs = RateObserver::new(&mi);
        mi.simulate_observed(
            100.0,
            budget(),
            &mut trial_rng(seed),
            &mut rec,
            &mut sc,
            &mut obs,
        );
        busy += rec.busy.iter().sum::<i64>() as f64 / 21.0 / 52.0 / trials as f64;
        for r in obs.rows() {
            let e = pooled.entry((r.row.from_task, r.row.to_task)).or_default();
            e.0 += r.row.switches;
            e.1 += r.target_switches;
        }
    }
    assert!(busy > 0.15, "busy fraction {busy}");
    for ((from, to), (sw, target)) in pooled {
        if target < 100.0 {
            continue;
        }
        let ratio = sw as f64 / target;
        let se = 1.0 / target.sqrt();
        println!("{from}->{to}: realised/target {ratio:.3} (SE {se:.3}, {target:.0} target switches), busy {busy:.3}");
        assert!(
            (ratio - 1.0).abs() <= 4.0 * se + 0.03,
            "{from}->{to}: realised/target {ratio:.4}, expected 1 (SE {se:.4})"
        );
    }
}

/// Under `busy_motion = "stop"` with ballistic specular motion (positions
/// at the step's start rebuilt by reversing the step) a stopped busy robot
/// was put where a step it never made would have started: a stopped pair
/// "crossed" step after step, and `micro_skipped_busy` and `micro_fired`
/// rose (161.8 +- 46.4 against 72.9 +- 1.2 in 100 trials, one trial at 4421).
/// They now agree with the same cell under a negligible rotational noise,
/// which stores the positions.
#[test]
fn stopped_busy_robots_do_not_cross_again_and_again() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "stop.toml",
        "name = \"stop\"\nengine = \"micro\"\nreplicates = 60\nseed = 3\nt_end = 10.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\n[init]\ncounts = [11, 10, 31]\n[micro]\ntime_scale = 0.1\nbusy_motion = \"stop\"\ndwell = { dist = \"exponential\", mean = 2.0 }\n[grid]\n\"micro.rotational_noise\" = [0.0, 1e-9]\n",
    );
    let out = dir.path().join("out");
    sweep(&spec, &out, &["--quiet"]).assert().success();
    let t = Table::read(&out.join("trials.parquet")).unwrap();
    let cell = t.u64("cell_id").unwrap();
    for col in ["micro_skipped_busy", "micro_fired"] {
        let v = t.u64(col).unwrap();
        let stats = |c: u64| {
            let x: Vec<f64> = v
                .iter()
                .zip(&cell)
                .filter(|(_, &k)| k == c)
                .map(|(&a, _)| a as f64)
                .collect();
            let n = x.len() as f64;
            let m = x.iter().sum::<f64>() / n;
            let var = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / (n - 1.0);
            (m, var / n, x.iter().cloned().fold(0.0, f64::max))
        };
        let ((a, va, top), (b, vb, _)) = (stats(0), stats(1));
        let se = (va + vb).sqrt();
        assert!(
            (a - b).abs() <= 5.0 * se,
            "{col}: ballistic {a} against stored positions {b} (SE of the difference {se})"
        );
        assert!(
            top < 4.0 * b,
            "{col}: a trial at {top} against a mean of {b}"
        );
    }
}
