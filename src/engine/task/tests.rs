//! Unit tests of the task SSA: the fast pairwise and interleaved paths draw
//! the general path's trajectories; an unbounded rate ends `non_finite`.

use super::*;
use crate::rng::{trial_rng, trial_seed};

/// Pairwise channels from a payoff matrix (rows of `k`), in the engine's
/// order, with per-pair constants `|K_ij| / n`.
fn pairwise(k: &[f64], m: usize, n: f64) -> Vec<ChannelSpec> {
    let mut out = Vec::new();
    for i in 0..m {
        for j in 0..m {
            let v = k[i * m + j];
            if i != j && v != 0.0 {
                let (winner, loser) = if v > 0.0 { (i, j) } else { (j, i) };
                out.push(ChannelSpec::Pair {
                    c: v.abs() / n,
                    winner,
                    loser,
                });
            }
        }
    }
    out
}

const EX1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
const EX2: [f64; 16] = [
    0.0, 1.0, -0.05, 0.0, 0.0, 0.0, 1.0, -0.05, -0.05, 0.0, 0.0, 1.0, 1.0, -0.05, 0.0, 0.0,
];

/// Networks of 2 to 5 tasks (5: the general fallback) with 1 to 12 channels.
fn networks() -> Vec<(String, usize, Vec<i64>, Vec<ChannelSpec>)> {
    let mut out = vec![
        ("ex1".into(), 3, vec![2, 50, 50], pairwise(&EX1, 3, 102.0)),
        (
            "ex2".into(),
            4,
            vec![5, 10, 15, 20],
            pairwise(&EX2, 4, 50.0),
        ),
        (
            "two tasks".into(),
            2,
            vec![3, 7],
            pairwise(&[0.0, 1.0, -0.5, 0.0], 2, 10.0),
        ),
        (
            "one channel".into(),
            3,
            vec![4, 4, 4],
            vec![ChannelSpec::Pair {
                c: 0.1,
                winner: 2,
                loser: 0,
            }],
        ),
    ];
    // A dense 4-task matrix (12 channels) and a 5-task one.
    let k4: Vec<f64> = (0..16)
        .map(|q| {
            if q % 5 == 0 {
                0.0
            } else {
                ((q * 7 % 11) as f64 - 5.0) / 3.0
            }
        })
        .collect();
    out.push((
        "dense4".into(),
        4,
        vec![3, 8, 2, 12],
        pairwise(&k4, 4, 25.0),
    ));
    let k5: Vec<f64> = (0..25)
        .map(|q| {
            if q % 6 == 0 {
                0.0
            } else {
                ((q * 5 % 9) as f64 - 4.0) / 2.0
            }
        })
        .collect();
    out.push((
        "dense5".into(),
        5,
        vec![2, 5, 9, 4, 10],
        pairwise(&k5, 5, 30.0),
    ));
    out
}

fn grid(tau_end: f64, k: usize) -> Arc<Vec<f64>> {
    Arc::new((0..=k).map(|i| i as f64 * tau_end / k as f64).collect())
}

#[test]
fn an_unbounded_total_rate_runs_the_checked_path_and_ends_non_finite() {
    // c N^2 overflows: the fast path (which only tests a0 > 0) is not
    // used, and the general path ends the trial as non_finite.
    let chans = [ChannelSpec::Pair {
        c: 1e306,
        winner: 0,
        loser: 1,
    }];
    let ssa = TaskSsa::new(2, vec![50, 50], &chans, 1.0, Floor::Off, None);
    assert!(ssa.fast_pair().is_none());
    let mut rec = Recorder::new(grid(1.0, 4), 2);
    let budget = Budget {
        max_events: 1000,
        wall_s: None,
    };
    let o = ssa.simulate(
        1.0,
        budget,
        &mut trial_rng(1),
        &mut rec,
        &mut Scratch::default(),
    );
    assert_eq!(o.stop, StopReason::NonFinite);
    assert_eq!(o.events, 0);
    // A finite bound keeps the fast path.
    let chans = [ChannelSpec::Pair {
        c: 0.01,
        winner: 0,
        loser: 1,
    }];
    let ssa = TaskSsa::new(2, vec![50, 50], &chans, 1.0, Floor::Off, None);
    assert!(ssa.fast_pair().is_some());
    assert_eq!(ssa.kind(), NetworkKind::Pairwise);
    assert!(!ssa.is_controlled());
}

#[test]
fn fast_pairwise_path_draws_the_general_paths_trajectories() {
    let tau_end = 60.0;
    let g = grid(tau_end, 300);
    for (name, m, init, chans) in networks() {
        for floor in [Floor::Reject, Floor::Mask, Floor::Off] {
            let ssa = TaskSsa::new(m, init.clone(), &chans, 1.0, floor, None);
            assert!(ssa.fast_pair().is_some(), "{name}: open-loop pairwise");
            for max_events in [u64::MAX, 37] {
                let budget = Budget {
                    max_events,
                    wall_s: None,
                };
                let (mut sa, mut sb) = (Scratch::default(), Scratch::default());
                let mut ra = Recorder::new(g.clone(), m);
                let mut rb = Recorder::new(g.clone(), m);
                let mut stops = std::collections::HashSet::new();
                for r in 0..40 {
                    let seed = trial_seed(5, &name, r);
                    let a = ssa.simulate_with(
                        tau_end,
                        budget,
                        &mut trial_rng(seed),
                        &mut ra,
                        &mut sa,
                        true,
                    );
                    let b = ssa.simulate_with(
                        tau_end,
                        budget,
                        &mut trial_rng(seed),
                        &mut rb,
                        &mut sb,
                        false,
                    );
                    assert_eq!(a, b, "{name} {floor:?} seed {r}");
                    assert_eq!(ra.recorded(), rb.recorded());
                    assert_eq!(ra.counts, rb.counts, "{name} {floor:?} seed {r}");
                    stops.insert(a.stop);
                }
                if max_events == 37 && floor == Floor::Reject {
                    assert!(stops.contains(&StopReason::MaxEvents), "{name} {floor:?}");
                }
            }
        }
    }
}

#[test]
fn interleaved_batches_draw_each_trials_own_trajectory() {
    let tau_end = 60.0;
    let g = grid(tau_end, 300);
    let mut out_of_order = 0;
    for (name, m, init, chans) in networks() {
        for floor in [Floor::Reject, Floor::Mask, Floor::Off] {
            let ssa = TaskSsa::new(m, init.clone(), &chans, 1.0, floor, None);
            for max_events in [u64::MAX, 37] {
                let budget = Budget {
                    max_events,
                    wall_s: None,
                };
                assert!(!ssa.interleaves(budget), "{name}: below the threshold");
                // 23 jobs: the lanes refill, and finish unevenly.
                let seeds: Vec<u64> = (0..23).map(|r| trial_seed(9, &name, r)).collect();
                let mut alone = Vec::new();
                let (mut sc, mut rec) = (Scratch::default(), Recorder::new(g.clone(), m));
                for &seed in &seeds {
                    let mut rng = trial_rng(seed);
                    let o = ssa.simulate_with(tau_end, budget, &mut rng, &mut rec, &mut sc, false);
                    let rows = rec.recorded();
                    alone.push((o, rng, rec.counts[..rows * m].to_vec(), rows));
                }
                let mut recs: Vec<Recorder> = (0..TaskSsa::LANES)
                    .map(|_| Recorder::new(g.clone(), m))
                    .collect();
                let mut jobs = seeds.iter().enumerate().map(|(i, &s)| (i, trial_rng(s)));
                let mut seen = vec![false; seeds.len()];
                let mut order = Vec::new();
                let report = &mut |i: usize, o: Outcome, rng: TrialRng, rec: &Recorder| {
                    let (ao, arng, acounts, arec) = &alone[i];
                    assert_eq!(&o, ao, "{name} {floor:?} job {i}");
                    assert!(
                        &rng == arng,
                        "{name} {floor:?} job {i}: generator afterwards"
                    );
                    assert_eq!(rec.recorded(), *arec, "{name} {floor:?} job {i}");
                    assert_eq!(
                        &rec.counts[..arec * m],
                        &acounts[..],
                        "{name} {floor:?} job {i}"
                    );
                    assert!(!seen[i], "job {i} reported twice");
                    seen[i] = true;
                    order.push(i);
                };
                // Lanes forced: these fleets are below the threshold.
                let jobs = &mut jobs.by_ref().fuse();
                ssa.simulate_batch_with(
                    tau_end,
                    budget,
                    Batch {
                        jobs,
                        recs: &mut recs,
                        done: report,
                    },
                    &mut sc,
                    true,
                );
                assert!(seen.iter().all(|&b| b), "{name}: every job reported");
                if m <= 4 && order.windows(2).any(|w| w[0] > w[1]) {
                    out_of_order += 1;
                }
            }
        }
    }
    // A fleet above the threshold, through the public entry point.
    let big = TaskSsa::new(
        3,
        vec![6, 150, 150],
        &pairwise(&EX1, 3, 306.0),
        1.0,
        Floor::Reject,
        None,
    );
    let budget = Budget {
        max_events: u64::MAX,
        wall_s: None,
    };
    assert!(big.interleaves(budget));
    let seeds: Vec<u64> = (0..9).map(|r| trial_seed(9, "big", r)).collect();
    let (mut sc, mut rec) = (Scratch::default(), Recorder::new(g.clone(), 3));
    let alone: Vec<(Outcome, Vec<i64>)> = seeds
        .iter()
        .map(|&seed| {
            let o = big.simulate(tau_end, budget, &mut trial_rng(seed), &mut rec, &mut sc);
            (o, rec.counts[..rec.recorded() * 3].to_vec())
        })
        .collect();
    let mut recs: Vec<Recorder> = (0..TaskSsa::LANES)
        .map(|_| Recorder::new(g.clone(), 3))
        .collect();
    let mut jobs = seeds.iter().enumerate().map(|(i, &s)| (i, trial_rng(s)));
    let mut n_done = 0;
    big.simulate_batch(
        tau_end,
        budget,
        &mut jobs,
        &mut recs,
        &mut sc,
        &mut |i, o, _, rec| {
            assert_eq!(o, alone[i].0, "N = 306, job {i}");
            assert_eq!(
                rec.counts[..rec.recorded() * 3],
                alone[i].1[..],
                "N = 306, job {i}"
            );
            n_done += 1;
        },
    );
    assert_eq!(n_done, seeds.len());
    // A fleet at the threshold interleaves, unless a wall budget is set.
    let (_, _, _, chans) = &networks()[0];
    let big = TaskSsa::new(3, vec![2, 63, 63], chans, 1.0, Floor::Reject, None);
    let budget = Budget {
        max_events: u64::MAX,
        wall_s: None,
    };
    assert!(big.interleaves(budget));
    assert!(!big.interleaves(Budget {
        wall_s: Some(10.0),
        ..budget
    }));
    // Interleaved lanes do finish out of order (the batch is not serial).
    assert!(
        out_of_order >= 10,
        "{out_of_order} batches finished out of order"
    );
}

/// Random counts summing to `nt`, zeros included, rotated by `q` so that
/// every task takes every position.
fn random_counts(rng: &mut crate::rng::TrialRng, nt: i64, q: usize, n: &mut [i64]) {
    use rand::Rng;
    let m = n.len();
    let mut left = nt;
    for c in n[..m - 1].iter_mut() {
        *c = rng.random_range(0..=left);
        left -= *c;
    }
    n[m - 1] = left;
    n.rotate_left(q % m);
}

/// The controlled SSA of a shipped sweep's single cell.
fn shipped_controlled(spec: &str, extra: &[(&str, toml::Value)]) -> (TaskSsa, f64, Arc<Vec<f64>>) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/");
    let text = std::fs::read_to_string(format!("{path}{spec}.toml")).unwrap();
    let mut t = crate::spec::parse_table(&text, spec).unwrap();
    for (k, v) in extra {
        crate::spec::set_dotted(&mut t, k, v.clone()).unwrap();
    }
    let plan = crate::plan::CellPlan::new(&crate::spec::typed(&t, spec).unwrap()).unwrap();
    match plan.engine {
        crate::plan::EnginePlan::Task(ssa) => (ssa, plan.tau_end, plan.tau_grid),
        _ => panic!("{spec} is a task SSA"),
    }
}

/// The controlled cells of the Extrande tests: SSA1c, SSA2c (with fixed
/// channels), SSA1c with signed gains under the mask floor, and SSA1c with
/// each reference kind and law of MODEL.md §12: the shipped tide table
/// (linear, and step at a time scale s != 1, where the pieces' ends map to
/// the simulation clock by exact preimage), a formula, and the saturated law
/// (with a formula).
fn controlled_cases() -> Vec<(&'static str, Vec<(&'static str, toml::Value)>)> {
    let tide: Vec<(&'static str, toml::Value)> = vec![
        ("reference.kind", "table".into()),
        (
            "reference.path",
            concat!(env!("CARGO_MANIFEST_DIR"), "/sweeps/data/tide_schedule.csv").into(),
        ),
        ("reference.time_column", "time_s".into()),
        ("reference.time_scale", (1.0 / 3600.0).into()),
    ];
    let formula: Vec<(&'static str, toml::Value)> = vec![
        ("reference.kind", "expression".into()),
        (
            "reference.formulas",
            toml::Value::Array(vec![
                "0.1".into(),
                "0.45 + 0.3*sin(2*pi*t/12.42)".into(),
                "0.45 - 0.3*sin(2*pi*t/12.42)".into(),
            ]),
        ),
    ];
    let mut step = tide.clone();
    step.push(("reference.interpolation", "step".into()));
    step.push(("ssa.time_scale", 0.37.into()));
    let mut saturated = formula.clone();
    saturated.push(("control.law", "saturated".into()));
    saturated.push(("control.k_max", 0.5.into()));
    vec![
        ("ssa1c", vec![]),
        ("ssa2c", vec![]),
        (
            "ssa1c",
            vec![
                ("control.sign_mode", "signed".into()),
                ("ssa.floor", "mask".into()),
            ],
        ),
        ("ssa1c", tide),
        ("ssa1c", step),
        ("ssa1c", formula),
        ("ssa1c", saturated),
    ]
}

/// Extrande is exact only if every channel's bound holds wherever a
/// candidate can fall: at 10^6 random times (and at every piece's ends) and
/// random counts, no propensity exceeds its channel's bound over the piece,
/// and the one-component evaluation of Y* is the full one's, bit for bit.
#[test]
fn extrande_channel_bounds_hold_at_a_million_candidates() {
    use super::extrande::{channel_bounds, PairChans};
    use rand::Rng;
    let cases = controlled_cases();
    let mut rng = trial_rng(7);
    for (spec, extra) in &cases {
        let (ssa, tau_end, _) = shipped_controlled(spec, extra);
        let f = ssa.feedback.as_ref().unwrap();
        let (tab, chans) = (f.xtab.as_deref().unwrap(), f.pair.as_ref().unwrap());
        let ctl = &f.control;
        let (m, nt, nc) = (ssa.m, ssa.n_total, chans.len());
        let mut cum = vec![0.0; nc];
        // The bounds' sums list the controlled channels, then the fixed ones.
        let (ctrl, fixed): (Vec<usize>, Vec<usize>) =
            (0..ssa.chans.len()).partition(|&c| matches!(ssa.chans[c], Rate::Ctrl { .. }));
        let order: Vec<usize> = ctrl.into_iter().chain(fixed).collect();
        assert_eq!(order.len(), nc);
        let mut ystar = vec![0.0; m];
        let mut n = vec![0i64; m];
        let (mut checked, mut violations) = (0u64, 0u64);
        let (mut h1, mut h2) = (0usize, 0usize);
        let draws = 1_000_000 / cases.len();
        let ends: Vec<f64> = tab.ends.iter().copied().filter(|&e| e <= tau_end).collect();
        for q in 0..draws + 2 * ends.len() {
            // Random times, then both sides of each piece's end.
            let t = if q < draws {
                rng.random::<f64>() * tau_end
            } else {
                let e = ends[(q - draws) / 2];
                if q % 2 == 0 {
                    e
                } else {
                    f64::from_bits(e.to_bits() + 1).min(tau_end)
                }
            };
            random_counts(&mut rng, nt, q, &mut n);
            let k = tab.piece(t);
            let (nlo, nhi) = tab.robots(k, m);
            channel_bounds(chans, &n, nlo, nhi, &mut cum);
            ctl.reference.eval_hint(ssa.s * t, &mut ystar, &mut h1);
            for (i, &y) in ystar.iter().enumerate() {
                assert_eq!(
                    ctl.reference.eval_one(ssa.s * t, i, &mut h2).to_bits(),
                    y.to_bits()
                );
                // The finer bounds that settle a candidate hold N Y*_i too.
                let (lo, hi) = tab.fine_robots(k, t, i, m);
                let ny = ssa.n_total as f64 * y;
                assert!(
                    lo <= ny && ny <= hi,
                    "{spec} {extra:?} t = {t}: N Y*_{i} = {ny} outside its finer bounds [{lo}, {hi}]"
                );
            }
            for (p, &c) in order.iter().enumerate() {
                let ch = &ssa.chans[c];
                let (a, _, _) = ssa.rate(ch, &n, &ystar, None, (ssa.s * t, ssa.s * t));
                let slot = cum[p] - if p == 0 { 0.0 } else { cum[p - 1] };
                checked += 1;
                // The bound of the channel, computed alone.
                let one = PairChans::of(std::slice::from_ref(ch)).unwrap();
                let alone = channel_bounds(&one, &n, nlo, nhi, &mut [0.0]);
                if a > alone {
                    if violations < 3 {
                        eprintln!("{spec} t={t} n={n:?} {ch:?}: a = {a} > {alone}, Y* = {ystar:?} in [{nlo:?}, {nhi:?}] / N");
                    }
                    violations += 1;
                }
                // Its slot among the cumulative sums is the bound up to their
                // rounding.
                let total = cum[nc - 1];
                assert!(
                    (slot - alone).abs() <= 1e-14 * total,
                    "{spec}: slot {slot} against bound {alone} (B = {total})"
                );
            }
        }
        assert_eq!(
            violations, 0,
            "{spec} {extra:?}: {violations} of {checked} channel evaluations above their bound"
        );
        assert!(checked >= 1_000_000 / cases.len() as u64);
    }
}

/// A candidate settled by the finer bounds of `N Y*_i` gets the fate the
/// evaluation of Y* would give: at 10^6 random bounds, values of `N Y*_i`
/// in them (their ends and the counts themselves included), counts, gains,
/// caps and remainders, every settled fate is the exact one, and most
/// candidates are settled.
#[test]
fn finer_bounds_settle_only_what_the_evaluation_decides() {
    use super::extrande::settled;
    use rand::Rng;
    let mut rng = trial_rng(11);
    let (mut decided, draws) = (0u64, 1_000_000u64);
    for q in 0..draws {
        let ni = rng.random_range(0..60) as f64;
        let nj = rng.random_range(0..60) as f64;
        let gn = rng.random::<f64>() * 0.2;
        let cap = if q % 3 == 0 {
            f64::INFINITY * ni
        } else {
            rng.random::<f64>() * 2.0 * ni
        };
        // Bounds around the count, narrow or wide, sometimes straddling it.
        let lo = ni + (rng.random::<f64>() - 0.5) * 8.0;
        let hi = lo + rng.random::<f64>() * [0.01, 0.125, 2.0][q as usize % 3];
        let ny = match q % 7 {
            0 => lo,
            1 => hi,
            2 if lo <= ni && ni <= hi => ni,
            _ => lo + (hi - lo) * rng.random::<f64>(),
        };
        let d = ny - ni;
        let a = (gn * d.abs()).min(cap) * nj;
        let r = rng.random::<f64>() * 1.5 * (gn * 8.0).min(cap.max(0.0)) * nj;
        let exact = (r < a).then_some(d >= 0.0);
        if let Some(fate) = settled((lo, hi), ni, nj, gn, cap, r) {
            decided += 1;
            assert_eq!(
                fate, exact,
                "N Y*_i = {ny} in [{lo}, {hi}], n_i = {ni}, n_j = {nj}, gn = {gn}, cap = {cap}, r = {r}: a = {a}"
            );
        }
    }
    assert!(
        decided > draws / 2,
        "{decided} of {draws} candidates settled by the bounds"
    );
}

/// The channel-by-channel Extrande loop of a pairwise network and the loop
/// over every propensity simulate the same process: over 3000 trials each
/// (independent streams), the means of the events, the thinned candidates
/// and the counts at four times agree within 5 standard errors, with fixed
/// channels (SSA2c), the mask floor and a negative gain.
#[test]
fn extrande_by_channel_and_over_all_propensities_agree_in_law() {
    let cases = controlled_cases();
    let trials = 3000u64;
    for (spec, extra) in &cases {
        let (ssa, tau_end, grid) = shipped_controlled(spec, extra);
        let m = ssa.m;
        let k1 = grid.len();
        let at: Vec<usize> = [k1 / 8, k1 / 4, k1 / 2, k1 - 1].to_vec();
        // Per path: sums and sums of squares of events, thinned, and the
        // counts at the times `at`.
        let nq = 2 + at.len() * m;
        let mut stats = [vec![(0.0f64, 0.0f64); nq], vec![(0.0, 0.0); nq]];
        let budget = Budget {
            max_events: 10_000_000,
            wall_s: None,
        };
        for (p, fast) in [(0usize, true), (1, false)] {
            let mut rec = Recorder::new(grid.clone(), m);
            let mut sc = Scratch::default();
            for r in 0..trials {
                let mut rng = trial_rng(trial_seed(99, spec, r + p as u64 * trials));
                let o = ssa.simulate_with(tau_end, budget, &mut rng, &mut rec, &mut sc, fast);
                assert_eq!(o.stop, StopReason::TEnd);
                let mut v = vec![o.events as f64, o.thinned as f64];
                for &k in &at {
                    v.extend(rec.counts[k * m..(k + 1) * m].iter().map(|&c| c as f64));
                }
                for (s, x) in stats[p].iter_mut().zip(v) {
                    s.0 += x;
                    s.1 += x * x;
                }
            }
        }
        let n = trials as f64;
        let mean = |s: (f64, f64)| s.0 / n;
        let var = |s: (f64, f64)| (s.1 / n - (s.0 / n).powi(2)).max(0.0) / (n - 1.0) * n;
        for (q, (&a, &b)) in stats[0].iter().zip(&stats[1]).enumerate() {
            let se = ((var(a) + var(b)) / n).sqrt();
            let diff = mean(a) - mean(b);
            assert!(
                diff.abs() <= 5.0 * se + 1e-12,
                "{spec} {extra:?}, quantity {q}: by channel {} against all propensities {} (difference {diff}, SE {se})",
                mean(a),
                mean(b)
            );
        }
    }
}

/// The frozen-rate kernel draws the trajectories of the frozen loop, bit for
/// bit: every controlled case (fixed channels, signed gains, the mask floor,
/// tables, steps, formulas, the saturated law) under frozen rates, each
/// floor, with and without an event budget, 30 seeds each: the outcome, the
/// recorded counts and the generator afterwards.
#[test]
fn frozen_kernel_draws_the_frozen_loops_trajectories() {
    let mut kernels = 0;
    let mut stops = std::collections::HashSet::new();
    for (spec, extra) in controlled_cases() {
        for floor in ["reject", "mask", "off"] {
            let mut extra = extra.clone();
            if !extra.iter().any(|(k, _)| *k == "ssa.floor") {
                extra.push(("ssa.floor", floor.into()));
            }
            extra.push(("control.method", "frozen".into()));
            let (ssa, tau_end, grid) = shipped_controlled(spec, &extra);
            kernels += ssa.frozen_kernel_fits() as usize;
            let m = ssa.m;
            for max_events in [u64::MAX, 150] {
                let budget = Budget {
                    max_events,
                    wall_s: None,
                };
                let (mut sa, mut sb) = (Scratch::default(), Scratch::default());
                let mut ra = Recorder::new(grid.clone(), m);
                let mut rb = Recorder::new(grid.clone(), m);
                for r in 0..30 {
                    let seed = trial_seed(17, spec, r);
                    let (mut ga, mut gb) = (trial_rng(seed), trial_rng(seed));
                    let a = ssa.simulate_with(tau_end, budget, &mut ga, &mut ra, &mut sa, true);
                    let b = ssa.simulate_with(tau_end, budget, &mut gb, &mut rb, &mut sb, false);
                    let what = format!("{spec} {extra:?} max_events {max_events} seed {r}");
                    assert_eq!(a, b, "{what}");
                    assert_eq!(ra.recorded(), rb.recorded(), "{what}");
                    assert_eq!(ra.counts, rb.counts, "{what}");
                    assert!(ga == gb, "{what}: generator afterwards");
                    stops.insert(a.stop);
                }
            }
        }
    }
    assert!(kernels >= 15, "{kernels} cells ran the kernel");
    assert!(stops.contains(&StopReason::TEnd) && stops.contains(&StopReason::MaxEvents));
}

/// A bound B that overflows ends the trial as `non_finite`, in the pairwise
/// loop and in the loop over all propensities (the triadic network's): an
/// infinite B would place every candidate at the same time, for ever.
#[test]
fn an_overflowing_extrande_bound_ends_non_finite() {
    // N * 1e306 is finite; the bound, times counts, is not.
    let (ssa, tau_end, grid) =
        shipped_controlled("ssa1c", &[("control.gains.10", toml::Value::from(1e306))]);
    for fast in [true, false] {
        let mut rec = Recorder::new(grid.clone(), ssa.m);
        let budget = Budget {
            max_events: 1000,
            wall_s: None,
        };
        let mut sc = Scratch::default();
        let o = ssa.simulate_with(tau_end, budget, &mut trial_rng(3), &mut rec, &mut sc, fast);
        assert_eq!(o.stop, StopReason::NonFinite, "fast = {fast}: {o:?}");
    }
}

/// Totals a0 above the bound B of their piece (beyond 1e-12 relative), at
/// `draws` random times and counts, for a network Extrande runs in the loop
/// over every propensity.
fn total_bound_violations(ssa: &TaskSsa, tau_end: f64, draws: usize, seed: u64) -> u64 {
    use rand::Rng;
    let mut rng = trial_rng(seed);
    let f = ssa.feedback.as_ref().unwrap();
    let tab = f.xtab.as_deref().unwrap();
    let (m, nt) = (ssa.m, ssa.n_total);
    let mut sc = Scratch {
        cum: vec![0.0; ssa.chans.len()],
        win: vec![0; ssa.chans.len()],
        lose: vec![0; ssa.chans.len()],
        ..Scratch::default()
    };
    let mut ystar = vec![0.0; m];
    let mut n = vec![0i64; m];
    let (mut violations, mut hint) = (0u64, 0usize);
    for q in 0..draws {
        let t = rng.random::<f64>() * tau_end;
        random_counts(&mut rng, nt, q, &mut n);
        let k = tab.piece(t);
        let (lo, hi) = tab.bounds(k, m);
        let ta = if k == 0 { 0.0 } else { tab.ends[k - 1] };
        let b = ssa.bound_total(&n, lo, hi, (ssa.s * ta, ssa.s * tab.ends[k].min(tau_end)));
        f.control
            .reference
            .eval_hint(ssa.s * t, &mut ystar, &mut hint);
        let a0 = ssa.eval(&n, &ystar, None, (ssa.s * t, ssa.s * t), &mut sc);
        if a0 > b * (1.0 + 1e-12) {
            if violations < 3 {
                eprintln!("t={t} n={n:?}: a0 = {a0} > B = {b}");
            }
            violations += 1;
        }
    }
    violations
}

/// The loop over every propensity (the triadic network's) is exact only if
/// its bound B over a piece holds the total a0 at every time of the piece:
/// 300,000 random times and counts per case, the triadic network under each
/// reference kind and law of the pairwise cases, and zero violations beyond
/// rounding. B and a0 add their terms in different orders, and a clipped
/// term of the saturated law is the same constant in both, so B can fall an
/// ulp below a0; the acceptance `u B < a0` resolves 2^-53, so such an
/// excess is no bias. Anything above 1e-12 relative is counted.
#[test]
fn triadic_extrande_bounds_hold_for_every_reference_and_law() {
    for (spec, extra) in controlled_cases().iter().filter(|(s, _)| *s == "ssa1c") {
        let mut extra = extra.clone();
        extra.push(("ssa.network", "triadic".into()));
        let (ssa, tau_end, _) = shipped_controlled(spec, &extra);
        let v = total_bound_violations(&ssa, tau_end, 300_000, 11);
        assert_eq!(v, 0, "{extra:?}: {v} of 300000 totals above B");
    }
}

/// A formula law (`law = "expression"`) is bounded by its interval range:
/// the pairwise network under formulas (the paper's law written out, a
/// tanh law, one in t and Y* of another task) with the replicator, the tide
/// table and a formula reference, 200,000 random times and counts each, no
/// total above its bound.
#[test]
fn formula_law_bounds_hold() {
    let laws = [
        "G * (Ystar_i / Y_i - 1)",
        "G * tanh(2 * (Ystar_i - Y_i) / Y_i)",
        "G * (Ystar_i - Y_i) / Y_i * (1 + 0.5 * sin(t)) + 0.1 * (Ystar_j - Y_j)",
    ];
    let refs = controlled_cases();
    for law in laws {
        for (spec, extra) in refs.iter().filter(|(s, e)| {
            *s == "ssa1c"
                && !e
                    .iter()
                    .any(|(k, _)| k.starts_with("control.") || *k == "ssa.floor")
        }) {
            let mut extra = extra.clone();
            extra.push(("control.law", "expression".into()));
            extra.push(("control.formula", law.into()));
            let (ssa, tau_end, _) = shipped_controlled(spec, &extra);
            assert!(ssa.feedback.as_ref().unwrap().pair.is_none());
            let v = total_bound_violations(&ssa, tau_end, 200_000, 13);
            assert_eq!(v, 0, "{law} {extra:?}: {v} of 200000 totals above B");
        }
    }
}
