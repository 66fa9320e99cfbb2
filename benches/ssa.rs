//! Events per second of the pairwise SSA of the paper's Example 1 and
//! Example 2, at the paper's fleet sizes and at 100x, open loop and under
//! feedback control, next to the same open-loop networks written in rebop's
//! compile-time `define_system!` macro.
//!
//! Run with `cargo bench --bench ssa` (`-- --test` runs every benchmark once).
//!
//! * Our networks are defined at run time, as users define them: the shipped
//!   specs `sweeps/ssa1.toml`, `ssa1c.toml`, `ssa2.toml` and `ssa2c.toml` go
//!   through `Sweep::resolve` with `--set`-style overrides (`Request.sets`) for
//!   the 100x fleets and for the extinction floor.
//! * The 100x fleets multiply the initial counts by 100 and divide every
//!   per-pair constant (rates and, with `gain_units = "per_pair"`, gains) by
//!   100, so that `N c` and `N alpha` — the rates and gains in ODE units, the
//!   implied time scale `s` and the simulated horizon `t_end / s` — are those
//!   of the paper's cells. Events per trial then grow about 100-fold.
//! * One criterion iteration is one batch of trials, each to the specs'
//!   `t_end = 100` (reference clock; the simulation clock runs to `t_end / s`),
//!   with fixed seeds, so every iteration simulates the same trajectories and
//!   the throughput (`Throughput::Elements`) is exact: criterion's "thrpt" is
//!   events per second.
//! * What an "event" is: for ours, every selected SSA step, fired or blocked
//!   by the extinction floor (`Outcome.events + Outcome.blocked_events`);
//!   Extrande's thinned candidates are not counted (they are the price of the
//!   time-varying rates). For rebop, every reaction fired. `define_system!`
//!   exposes no step counter, so each rebop network is defined twice: the
//!   timed one exactly as a user would write it, and a counting twin whose
//!   every reaction also produces one `E`, a species that appears in no
//!   reactant (so no rate or random draw changes). With the same seed both
//!   twins draw the same trajectory (checked below on the final states); the
//!   twin's `E` is the event count of the timed batch.
//! * The extinction floor: the shipped specs use `ssa.floor = "reject"` (a
//!   selected event that would empty a task is discarded). rebop has no floor,
//!   so every comparison with rebop runs our side with `ssa.floor = "off"`
//!   (true extinction, absorbing once no reaction can fire) and both engines
//!   simulate the same Markov chain. The `reject` runs, the real workload, are
//!   measured too, for ours only.
//! * Controlled networks (Extrande, time-varying rates) are ours only: rebop's
//!   macro has constant mass-action rates.
//! * Ours runs a batch the way a sweep runs a chunk of a cell's trials:
//!   through `CellPlan::run_batch`, which interleaves several trials on the
//!   thread for fleets of at least `TaskSsa::INTERLEAVE_MIN_FLEET` (each
//!   trial's trajectory is its own, bit for bit; asserted below on the event
//!   counts). `ensemble_off` is the same batch one trial at a time
//!   (`CellPlan::run`).
//! * After the criterion benchmarks, a plain timing (`std::time::Instant`,
//!   best of a few interleaved rounds over a fixed batch) prints
//!   `ratio ensemble/rebop <example> N=<n>: X.XX`, the ratio of events per
//!   second (above 1: ours is faster), together with the mean events per trial
//!   of both engines (equal up to noise, since they simulate the same chain).
//!   A second line, `ratio ensemble/rebop-with-output-grid`, times rebop on
//!   the sweep workload: it also reads the state at every output time
//!   (`advance_until` to each of the 1001 grid points), as a sweep needs the
//!   trajectory on the output grid and our engine records it in every trial.
//!   A third line gives both ratios for ours one trial at a time.
//! * `ratio ensemble-network/rebop example1 N=102` is the same chain written
//!   as a general `[network]` spec (run as a sweep runs it: interleaved, no
//!   trajectory recorded without --timeseries) against rebop's `Ex1` run to
//!   the end; `ratio
//!   controlled/open-loop` is ssa1c.toml's Extrande cell against itself with
//!   `control.enabled = false`, per fired event.
// rebop's define_system! generates constructors with one argument per rate.
#![allow(clippy::too_many_arguments)]
#![allow(non_snake_case)]

use criterion::{BenchmarkGroup, Criterion, SamplingMode, Throughput};
use ensemble::plan::{CellPlan, Scratch};
use ensemble::rng::{trial_rng, trial_seed};
use ensemble::sweep::{Request, Sweep};
use rebop::define_system;
use std::hint::black_box;
use std::time::{Duration, Instant};

const SSA1: &str = include_str!("../sweeps/ssa1.toml");
const SSA1C: &str = include_str!("../sweeps/ssa1c.toml");
const SSA2: &str = include_str!("../sweeps/ssa2.toml");
const SSA2C: &str = include_str!("../sweeps/ssa2c.toml");

/// Master seed of the benchmark trials.
const SEED: u64 = 2024;

// Example 1, K = [[0,0,0],[2,0,-0.2],[-1.5,0.4,0]]. Pairwise reactions, in the
// engine's channel order (edges row by row): K_ij > 0, a j-robot meeting an
// i-robot becomes i; K_ij < 0, the i-robot becomes j; propensity c n_i n_j.
define_system! {
    c10 c12 c20 c21;
    Ex1 { Y0, Y1, Y2 }
    r10 : Y0 + Y1 => 2 Y1 @ c10
    r12 : Y1 + Y2 => 2 Y2 @ c12
    r20 : Y0 + Y2 => 2 Y0 @ c20
    r21 : Y1 + Y2 => 2 Y2 @ c21
}

// The counting twin of `Ex1` (see the module docs).
define_system! {
    c10 c12 c20 c21;
    Ex1Count { Y0, Y1, Y2, E }
    r10 : Y0 + Y1 => 2 Y1 + E @ c10
    r12 : Y1 + Y2 => 2 Y2 + E @ c12
    r20 : Y0 + Y2 => 2 Y0 + E @ c20
    r21 : Y1 + Y2 => 2 Y2 + E @ c21
}

// Example 2, K = [[0,1,-mu,0],[0,0,1,-mu],[-mu,0,0,1],[1,-mu,0,0]]: the "1"
// entries (0,1),(1,2),(2,3),(3,0) turn the j-robot into i, the "-mu" entries
// (0,2),(1,3),(2,0),(3,1) turn the i-robot into j.
define_system! {
    c01 c02 c12 c13 c20 c23 c30 c31;
    Ex2 { Y0, Y1, Y2, Y3 }
    r01 : Y0 + Y1 => 2 Y0 @ c01
    r02 : Y0 + Y2 => 2 Y2 @ c02
    r12 : Y1 + Y2 => 2 Y1 @ c12
    r13 : Y1 + Y3 => 2 Y3 @ c13
    r20 : Y0 + Y2 => 2 Y0 @ c20
    r23 : Y2 + Y3 => 2 Y2 @ c23
    r30 : Y0 + Y3 => 2 Y3 @ c30
    r31 : Y1 + Y3 => 2 Y1 @ c31
}

// The counting twin of `Ex2`.
define_system! {
    c01 c02 c12 c13 c20 c23 c30 c31;
    Ex2Count { Y0, Y1, Y2, Y3, E }
    r01 : Y0 + Y1 => 2 Y0 + E @ c01
    r02 : Y0 + Y2 => 2 Y2 + E @ c02
    r12 : Y1 + Y2 => 2 Y1 + E @ c12
    r13 : Y1 + Y3 => 2 Y3 + E @ c13
    r20 : Y0 + Y2 => 2 Y0 + E @ c20
    r23 : Y2 + Y3 => 2 Y2 + E @ c23
    r30 : Y0 + Y3 => 2 Y3 + E @ c30
    r31 : Y1 + Y3 => 2 Y1 + E @ c31
}

/// The paper's per-pair rates of Example 1 (ssa1.toml), keyed "ij".
const EX1_RATES: [(&str, f64); 4] = [("10", 0.004), ("12", 0.0004), ("20", 0.003), ("21", 0.0008)];
/// The paper's per-pair rates of Example 2 (ssa2.toml).
const EX2_RATES: [(&str, f64); 8] = [
    ("01", 0.01),
    ("02", 0.0001),
    ("12", 0.01),
    ("13", 0.0001),
    ("20", 0.0001),
    ("23", 0.01),
    ("30", 0.01),
    ("31", 0.0001),
];
/// ssa1c.toml's per-pair gains.
const EX1_GAINS: [(&str, f64); 4] = [("10", 0.03), ("12", 0.003), ("20", 0.0225), ("21", 0.006)];
/// ssa2c.toml's per-pair gains and fixed "-mu" rates.
const EX2C_GAINS: [(&str, f64); 4] = [("01", 0.1), ("12", 0.1), ("23", 0.1), ("30", 0.1)];
const EX2C_RATES: [(&str, f64); 4] = [("02", 0.001), ("13", 0.001), ("20", 0.001), ("31", 0.001)];
const EX1_COUNTS: [i64; 3] = [2, 50, 50];
const EX2_COUNTS: [i64; 4] = [5, 10, 15, 20];

/// `--set` overrides for a fleet `scale` times the paper's: counts times
/// `scale`, per-pair constants under `table` divided by `scale`.
fn scale_sets(counts: &[i64], scale: i64, tables: &[(&str, &[(&str, f64)])]) -> Vec<String> {
    let mut sets = Vec::new();
    if scale != 1 {
        let c: Vec<String> = counts.iter().map(|v| (v * scale).to_string()).collect();
        sets.push(format!("init.counts=[{}]", c.join(",")));
        for (table, entries) in tables {
            for (k, v) in entries.iter() {
                // `{:?}` prints the shortest text that parses back to the same
                // f64, so the spec and rebop see bit-identical constants.
                sets.push(format!("{table}.{k}={:?}", v / scale as f64));
            }
        }
    }
    sets
}

/// The cell a user would get from `ensemble run <origin> --set ...`.
fn plan(origin: &str, text: &str, sets: Vec<String>) -> CellPlan {
    let request = Request {
        origin: origin.to_string(),
        spec_text: text.to_string(),
        sets,
        replicates: Some(1),
        ..Default::default()
    };
    let sweep = Sweep::resolve(request).unwrap_or_else(|e| panic!("{origin}: {e}"));
    assert_eq!(sweep.cells.len(), 1, "{origin}: one cell expected");
    sweep.cells.into_iter().next().unwrap().plan
}

fn seeds(n: usize, key: &str) -> Vec<u64> {
    (0..n as u64).map(|r| trial_seed(SEED, key, r)).collect()
}

#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    trials: u64,
    events: u64,
    blocked: u64,
    thinned: u64,
    /// Sum over trials of steps^2 (for the standard error of the mean).
    steps_sq: f64,
}

impl Tally {
    /// Selected SSA steps: fired plus blocked by the floor.
    fn steps(&self) -> u64 {
        self.events + self.blocked
    }
}

/// Mean and standard error from a count, a sum and a sum of squares.
fn mean_se(n: u64, sum: u64, sum_sq: f64) -> (f64, f64) {
    let n = n as f64;
    let mean = sum as f64 / n;
    let var = if n > 1.0 {
        ((sum_sq - n * mean * mean) / (n - 1.0)).max(0.0)
    } else {
        0.0
    };
    (mean, (var / n).sqrt())
}

/// One batch of our trials.
fn run_ours(plan: &CellPlan, seeds: &[u64], scratch: &mut Scratch) -> Tally {
    let mut t = Tally::default();
    for &s in seeds {
        let mut rng = trial_rng(s);
        let o = plan.run(&mut rng, scratch);
        t.trials += 1;
        t.events += o.events;
        t.blocked += o.blocked_events;
        t.thinned += o.thinned;
        t.steps_sq += ((o.events + o.blocked_events) as f64).powi(2);
    }
    t
}

/// The same batch through [`CellPlan::run_batch`], as a sweep runs it
/// (several trials interleaved on the thread); the same trajectories.
fn run_ours_batch(plan: &CellPlan, seeds: &[u64], scratch: &mut Scratch) -> Tally {
    let mut t = Tally::default();
    let mut jobs = seeds.iter().enumerate().map(|(i, &s)| (i, trial_rng(s)));
    plan.run_batch(&mut jobs, scratch, &mut |_, o, _| {
        t.trials += 1;
        t.events += o.events;
        t.blocked += o.blocked_events;
        t.thinned += o.thinned;
        t.steps_sq += ((o.events + o.blocked_events) as f64).powi(2);
    });
    t
}

/// An open-loop network in rebop: the timed system and its counting twin.
#[derive(Clone)]
enum Rebop {
    Ex1(Ex1, Ex1Count),
    Ex2(Ex2, Ex2Count),
}

impl Rebop {
    fn new(example: u8, counts: &[i64], scale: i64) -> Rebop {
        let r = |tab: &[(&str, f64)], k: &str| {
            tab.iter().find(|(kk, _)| *kk == k).unwrap().1 / scale as f64
        };
        let n = |q: usize| (counts[q] * scale) as isize;
        if example == 1 {
            let t = &EX1_RATES;
            let mut a = Ex1::with_parameters(r(t, "10"), r(t, "12"), r(t, "20"), r(t, "21"));
            let mut b = Ex1Count::with_parameters(a.c10, a.c12, a.c20, a.c21);
            (a.Y0, a.Y1, a.Y2) = (n(0), n(1), n(2));
            (b.Y0, b.Y1, b.Y2) = (a.Y0, a.Y1, a.Y2);
            Rebop::Ex1(a, b)
        } else {
            let t = &EX2_RATES;
            let mut a = Ex2::with_parameters(
                r(t, "01"),
                r(t, "02"),
                r(t, "12"),
                r(t, "13"),
                r(t, "20"),
                r(t, "23"),
                r(t, "30"),
                r(t, "31"),
            );
            let mut b =
                Ex2Count::with_parameters(a.c01, a.c02, a.c12, a.c13, a.c20, a.c23, a.c30, a.c31);
            (a.Y0, a.Y1, a.Y2, a.Y3) = (n(0), n(1), n(2), n(3));
            (b.Y0, b.Y1, b.Y2, b.Y3) = (a.Y0, a.Y1, a.Y2, a.Y3);
            Rebop::Ex2(a, b)
        }
    }

    /// One timed batch: fresh copies of the initial system, reseeded, run to
    /// `tau_end`. Returns a checksum of the final states.
    fn run(&self, seeds: &[u64], tau_end: f64) -> i64 {
        let mut sum = 0i64;
        match self {
            Rebop::Ex1(init, _) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    p.advance_until(tau_end);
                    sum += (p.Y0 + 3 * p.Y1) as i64;
                }
            }
            Rebop::Ex2(init, _) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    p.advance_until(tau_end);
                    sum += (p.Y0 + 3 * p.Y1 + 7 * p.Y2) as i64;
                }
            }
        }
        sum
    }

    /// The sweep workload: like [`Rebop::run`], but the state is also read at
    /// every output time (`advance_until` to each grid point), as a sweep
    /// needs the trajectory on the output grid for its metrics, which our
    /// engine records in every trial. Returns a checksum of the samples.
    fn run_grid(&self, seeds: &[u64], grid: &[f64], buf: &mut Vec<i64>) -> i64 {
        let mut sum = 0i64;
        match self {
            Rebop::Ex1(init, _) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    buf.clear();
                    for &t in grid {
                        p.advance_until(t);
                        buf.extend_from_slice(&[p.Y0 as i64, p.Y1 as i64, p.Y2 as i64]);
                    }
                    sum += buf.iter().sum::<i64>();
                }
            }
            Rebop::Ex2(init, _) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    buf.clear();
                    for &t in grid {
                        p.advance_until(t);
                        buf.extend_from_slice(&[
                            p.Y0 as i64,
                            p.Y1 as i64,
                            p.Y2 as i64,
                            p.Y3 as i64,
                        ]);
                    }
                    sum += buf.iter().sum::<i64>();
                }
            }
        }
        sum
    }

    /// The counting twin over the same seeds: (events, sum of squared
    /// events per trial, checksum).
    fn count(&self, seeds: &[u64], tau_end: f64) -> (u64, f64, i64) {
        let (mut events, mut sq, mut sum) = (0u64, 0f64, 0i64);
        match self {
            Rebop::Ex1(_, init) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    p.advance_until(tau_end);
                    events += p.E as u64;
                    sq += (p.E as f64).powi(2);
                    sum += (p.Y0 + 3 * p.Y1) as i64;
                }
            }
            Rebop::Ex2(_, init) => {
                for &s in seeds {
                    let mut p = init.clone();
                    p.seed(s);
                    p.advance_until(tau_end);
                    events += p.E as u64;
                    sq += (p.E as f64).powi(2);
                    sum += (p.Y0 + 3 * p.Y1 + 7 * p.Y2) as i64;
                }
            }
        }
        (events, sq, sum)
    }
}

/// One open-loop network at one size.
struct Pair {
    label: String,
    /// Ours with `floor = "reject"` (the shipped spec, the real workload).
    reject: CellPlan,
    /// Ours with `floor = "off"` (the same chain as rebop's).
    off: CellPlan,
    rebop: Rebop,
    /// Trials per criterion iteration.
    batch: usize,
    /// Trials per round of the plain ratio timing.
    ratio_batch: usize,
}

fn pairs() -> Vec<Pair> {
    let mut out = Vec::new();
    for (example, spec, origin, counts, rates) in [
        (
            1u8,
            SSA1,
            "sweeps/ssa1.toml",
            &EX1_COUNTS[..],
            &EX1_RATES[..],
        ),
        (
            2u8,
            SSA2,
            "sweeps/ssa2.toml",
            &EX2_COUNTS[..],
            &EX2_RATES[..],
        ),
    ] {
        for scale in [1i64, 100] {
            let sets = scale_sets(counts, scale, &[("ssa.pair_rates", rates)]);
            let reject = plan(origin, spec, sets.clone());
            let mut off_sets = sets;
            off_sets.push("ssa.floor=\"off\"".into());
            let off = plan(origin, spec, off_sets);
            let n: i64 = counts.iter().sum::<i64>() * scale;
            assert_eq!(off.n_total, n);
            out.push(Pair {
                label: format!("example{example} N={n}"),
                reject,
                off,
                rebop: Rebop::new(example, counts, scale),
                batch: if scale == 1 { 100 } else { 4 },
                ratio_batch: if scale == 1 { 2000 } else { 64 },
            });
        }
    }
    out
}

/// The controlled networks (ours only).
fn controlled() -> Vec<(String, CellPlan, usize)> {
    let mut out = Vec::new();
    for scale in [1i64, 100] {
        let sets = scale_sets(&EX1_COUNTS, scale, &[("control.gains", &EX1_GAINS[..])]);
        let p = plan("sweeps/ssa1c.toml", SSA1C, sets);
        out.push((
            format!("example1c N={}", p.n_total),
            p,
            if scale == 1 { 100 } else { 4 },
        ));
        let sets = scale_sets(
            &EX2_COUNTS,
            scale,
            &[
                ("control.gains", &EX2C_GAINS[..]),
                ("ssa.pair_rates", &EX2C_RATES[..]),
            ],
        );
        let p = plan("sweeps/ssa2c.toml", SSA2C, sets);
        out.push((
            format!("example2c N={}", p.n_total),
            p,
            if scale == 1 { 100 } else { 4 },
        ));
    }
    out
}

fn configure(group: &mut BenchmarkGroup<'_, criterion::measurement::WallTime>) {
    group
        .sample_size(10)
        .sampling_mode(SamplingMode::Flat)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2));
}

fn bench_ours(
    group: &mut BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    plan: &CellPlan,
    seeds: &[u64],
) -> Tally {
    let mut scratch = Scratch::default();
    let tally = run_ours(plan, seeds, &mut scratch);
    println!(
        "  {name}: {} trials to tau_end = {:.4} (s = {:.4}): {:.1} steps/trial ({:.2}% blocked, {} thinned)",
        tally.trials,
        plan.tau_end,
        plan.s,
        tally.steps() as f64 / tally.trials as f64,
        100.0 * tally.blocked as f64 / tally.steps().max(1) as f64,
        tally.thinned,
    );
    group.throughput(Throughput::Elements(tally.steps()));
    group.bench_function(name, |b| {
        b.iter(|| black_box(run_ours(plan, black_box(seeds), &mut scratch)))
    });
    tally
}

/// [`bench_ours`] through [`CellPlan::run_batch`], as a sweep runs the cell.
fn bench_ours_batch(
    group: &mut BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    plan: &CellPlan,
    seeds: &[u64],
) {
    let mut scratch = Scratch::default();
    let tally = run_ours_batch(plan, seeds, &mut scratch);
    group.throughput(Throughput::Elements(tally.steps()));
    group.bench_function(name, |b| {
        b.iter(|| black_box(run_ours_batch(plan, black_box(seeds), &mut scratch)))
    });
}

fn criterion_benches(c: &mut Criterion, pairs: &[Pair], ctl: &[(String, CellPlan, usize)]) {
    for p in pairs {
        let seeds = seeds(p.batch, &p.label);
        let mut group = c.benchmark_group(p.label.replace(' ', "_"));
        configure(&mut group);
        bench_ours(&mut group, "ensemble_reject", &p.reject, &seeds);
        bench_ours(&mut group, "ensemble_off", &p.off, &seeds);
        bench_ours_batch(&mut group, "ensemble_off_batch", &p.off, &seeds);
        let tau_end = p.off.tau_end;
        let (events, _, check) = p.rebop.count(&seeds, tau_end);
        assert_eq!(
            check,
            p.rebop.run(&seeds, tau_end),
            "rebop's counting twin must draw the same trajectories"
        );
        println!(
            "  rebop_off: {} trials to tau_end = {tau_end:.4}: {:.1} events/trial",
            seeds.len(),
            events as f64 / seeds.len() as f64
        );
        group.throughput(Throughput::Elements(events));
        group.bench_function("rebop_off", |b| {
            b.iter(|| black_box(p.rebop.run(black_box(&seeds), tau_end)))
        });
        group.finish();
    }
    for (label, plan, batch) in ctl {
        let seeds = seeds(*batch, label);
        let mut group = c.benchmark_group(label.replace(' ', "_"));
        configure(&mut group);
        bench_ours(&mut group, "ensemble_extrande", plan, &seeds);
        group.finish();
    }
}

/// Plain timing of ours (`floor = "off"`) against rebop, interleaved, best of
/// `rounds`; prints the ratio of events per second. `scale` multiplies the
/// batches (`SSA_BENCH_RATIO_SCALE`, default 1; `--test` runs 1/20 of them).
fn ratios(pairs: &[Pair], rounds: usize, scale: f64) {
    println!("\nensemble (floor = \"off\") vs rebop define_system!, best of {rounds} interleaved rounds:");
    for p in pairs {
        let n = ((p.ratio_batch as f64 * scale).round() as usize).max(1);
        let seeds = seeds(n, &format!("ratio {}", p.label));
        let tau_end = p.off.tau_end;
        let mut scratch = Scratch::default();
        let ours = run_ours(&p.off, &seeds, &mut scratch);
        let (theirs, theirs_sq, _) = p.rebop.count(&seeds, tau_end);
        let grid = p.off.tau_grid.clone();
        let mut buf = Vec::new();
        let batched = run_ours_batch(&p.off, &seeds, &mut scratch);
        assert_eq!(
            (batched.events, batched.blocked),
            (ours.events, ours.blocked),
            "a batch draws the trials' own trajectories"
        );
        let (mut t_ours, mut t_theirs, mut t_grid) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut t_batch = f64::INFINITY;
        for _ in 0..rounds {
            let t0 = Instant::now();
            black_box(run_ours(&p.off, black_box(&seeds), &mut scratch));
            t_ours = t_ours.min(t0.elapsed().as_secs_f64());
            let t0 = Instant::now();
            black_box(run_ours_batch(&p.off, black_box(&seeds), &mut scratch));
            t_batch = t_batch.min(t0.elapsed().as_secs_f64());
            let t0 = Instant::now();
            black_box(p.rebop.run(black_box(&seeds), tau_end));
            t_theirs = t_theirs.min(t0.elapsed().as_secs_f64());
            let t0 = Instant::now();
            black_box(p.rebop.run_grid(black_box(&seeds), &grid, &mut buf));
            t_grid = t_grid.min(t0.elapsed().as_secs_f64());
        }
        let eps_ours = ours.steps() as f64 / t_ours;
        let eps_theirs = theirs as f64 / t_theirs;
        let (m_ours, se_ours) = mean_se(ours.trials, ours.steps(), ours.steps_sq);
        let (m_theirs, se_theirs) = mean_se(seeds.len() as u64, theirs, theirs_sq);
        println!(
            "  {}: {} trials; ensemble {m_ours:.1} +- {se_ours:.1} events/trial, {eps_ours:.3e} events/s ({t_ours:.3} s); \
             rebop {m_theirs:.1} +- {se_theirs:.1} events/trial, {eps_theirs:.3e} events/s ({t_theirs:.3} s)",
            p.label,
            seeds.len(),
        );
        // Ours as a sweep runs it (`run_batch`), against rebop alone and
        // against rebop on the sweep workload (reading the state at every
        // output time our engine records); then one trial at a time.
        let eps_batch = ours.steps() as f64 / t_batch;
        let eps_grid = theirs as f64 / t_grid;
        println!(
            "ratio ensemble/rebop {}: {:.2} ({}; {eps_batch:.3e} events/s, {t_batch:.3} s)",
            p.label,
            eps_batch / eps_theirs,
            if p.off.interleaves() {
                "trials interleaved"
            } else {
                "one trial at a time, below the interleaving threshold"
            },
        );
        println!(
            "ratio ensemble/rebop-with-output-grid {}: {:.2} (rebop sampling {} output times: {:.3} s)",
            p.label,
            eps_batch / eps_grid,
            grid.len(),
            t_grid
        );
        println!(
            "ratio ensemble-one-at-a-time/rebop {}: {:.2} (with output grid: {:.2}; {eps_ours:.3e} events/s, {t_ours:.3} s)",
            p.label,
            eps_ours / eps_theirs,
            eps_ours / eps_grid,
        );
    }
}

/// Example 1's chain as a general `[network]` spec (the engine a user's own
/// network runs on): rebop's `Ex1` reaction for reaction, the paper's counts
/// and per-pair rates, to simulation time `tau_end` with 1001 output times.
fn ex1_network(tau_end: f64) -> String {
    let rate = |k: &str| EX1_RATES.iter().find(|(kk, _)| *kk == k).unwrap().1;
    let [y0, y1, y2] = EX1_COUNTS;
    let mut text = format!(
        "name = \"ex1_network\"\nengine = \"ssa\"\nt_end = {tau_end:?}\ndt_out = {:?}\n\n[network]\nspecies = [\"Y0\", \"Y1\", \"Y2\"]\ninitial = {{ Y0 = {y0}, Y1 = {y1}, Y2 = {y2} }}\n",
        tau_end / 1000.0
    );
    for (a, b, winner, k) in [
        ("Y0", "Y1", "Y1", "10"),
        ("Y1", "Y2", "Y2", "12"),
        ("Y0", "Y2", "Y0", "20"),
        ("Y1", "Y2", "Y2", "21"),
    ] {
        text.push_str(&format!(
            "\n[[network.reaction]]\nreactants = {{ {a} = 1, {b} = 1 }}\nproducts = {{ {winner} = 2 }}\nrate = {:?}\n",
            rate(k)
        ));
    }
    text
}

/// W1: Example 1's chain as a general `[network]` against rebop's `Ex1`,
/// ns per event, interleaved, best of `rounds`. Ours runs the batch as a
/// sweep does (`CellPlan::run_batch`: interleaved lanes, and no trajectory
/// recorded, since a sweep without --timeseries reads none); rebop runs to
/// the end.
fn network_ratio(pairs: &[Pair], rounds: usize, scale: f64) {
    let p = pairs
        .iter()
        .find(|p| p.label == "example1 N=102")
        .expect("the paper's Example 1");
    let tau_end = p.off.tau_end;
    let net = plan(
        "bench: example 1 as [network]",
        &ex1_network(tau_end),
        Vec::new(),
    );
    let n = ((20000.0 * scale).round() as usize).max(1);
    let seeds = seeds(n, "w1 example1 network");
    let mut scratch = Scratch::default();
    let ours = run_ours_batch(&net, &seeds, &mut scratch);
    let (theirs, _, _) = p.rebop.count(&seeds, tau_end);
    let (mut t_ours, mut t_theirs) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..rounds {
        let t0 = Instant::now();
        black_box(run_ours_batch(&net, black_box(&seeds), &mut scratch));
        t_ours = t_ours.min(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        black_box(p.rebop.run(black_box(&seeds), tau_end));
        t_theirs = t_theirs.min(t0.elapsed().as_secs_f64());
    }
    let (ns_ours, ns_theirs) = (
        t_ours * 1e9 / ours.events as f64,
        t_theirs * 1e9 / theirs as f64,
    );
    println!(
        "ratio ensemble-network/rebop example1 N=102: {:.2} ({ns_ours:.1} against {ns_theirs:.1} ns per event; {:.1} and {:.1} events/trial, {n} trials)",
        ns_theirs / ns_ours,
        ours.events as f64 / n as f64,
        theirs as f64 / n as f64,
    );
}

/// W4: the controlled pairwise SSA (Extrande) of `sweeps/ssa1c.toml`
/// against the same cell with `control.enabled = false`,
/// in ns per fired event, interleaved, best of `rounds`.
fn controlled_ratios(rounds: usize, scale: f64) {
    println!("\ncontrolled (Extrande) vs the same cell open loop, ns per fired event, best of {rounds} interleaved rounds:");
    let (origin, text) = ("sweeps/ssa1c.toml", SSA1C);
    let closed = plan(origin, text, Vec::new());
    let open = plan(origin, text, vec!["control.enabled=false".into()]);
    let n = ((2000.0 * scale).round() as usize).max(1);
    let seeds = seeds(n, &format!("w4 {origin}"));
    let mut scratch = Scratch::default();
    let (tc, to) = (
        run_ours(&closed, &seeds, &mut scratch),
        run_ours(&open, &seeds, &mut scratch),
    );
    let (mut bc, mut bo) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..rounds {
        let t0 = Instant::now();
        black_box(run_ours(&closed, black_box(&seeds), &mut scratch));
        bc = bc.min(t0.elapsed().as_secs_f64());
        let t0 = Instant::now();
        black_box(run_ours(&open, black_box(&seeds), &mut scratch));
        bo = bo.min(t0.elapsed().as_secs_f64());
    }
    let (nc, no) = (bc * 1e9 / tc.events as f64, bo * 1e9 / to.events as f64);
    println!(
        "ratio controlled/open-loop per fired event {origin} N={}: {:.2} ({nc:.1} against {no:.1} ns; {:.1} and {:.1} events/trial, {:.1} thinned candidates/trial)",
        closed.n_total,
        nc / no,
        tc.events as f64 / n as f64,
        to.events as f64 / n as f64,
        tc.thinned as f64 / n as f64,
    );
}

fn main() {
    let start = Instant::now();
    let args: Vec<String> = std::env::args().collect();
    let has = |f: &str| args.iter().any(|a| a == f);
    let listing = has("--list");
    let quick = has("--test");
    let pairs = pairs();
    let ctl = controlled();
    let mut c = Criterion::default().configure_from_args();
    criterion_benches(&mut c, &pairs, &ctl);
    // `SSA_BENCH_NO_RATIOS=1` skips the plain timing (for profiling one
    // criterion benchmark with `--profile-time`).
    if !listing && std::env::var_os("SSA_BENCH_NO_RATIOS").is_none() {
        let scale: f64 = std::env::var("SSA_BENCH_RATIO_SCALE")
            .ok()
            .and_then(|v| v.parse().ok())
            .filter(|v: &f64| *v > 0.0)
            .unwrap_or(1.0);
        if quick {
            ratios(&pairs, 1, scale / 20.0);
            network_ratio(&pairs, 1, scale / 20.0);
            controlled_ratios(1, scale / 20.0);
        } else {
            ratios(&pairs, 5, scale);
            network_ratio(&pairs, 5, scale);
            controlled_ratios(5, scale);
        }
        println!("total bench time {:.1} s", start.elapsed().as_secs_f64());
    }
    c.final_summary();
}
