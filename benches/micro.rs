//! Cost of the microscopic engine (MODEL.md §7) in nanoseconds per
//! agent-step, for N = 100, 1,000, 10,000 and 100,000 robots at the paper's
//! density (N = 52 in 18 x 18, so the arena's side is `18 sqrt(N / 52)`),
//! with global and with local (R = 5) estimation.
//!
//! Run with `cargo bench --bench micro` (about two minutes on a quiet
//! core). `-- --test` runs every benchmark once; `MICRO_BENCH_QUICK=1` skips
//! criterion and prints only the table; `MICRO_BENCH_ONLY=substring` keeps
//! the cases whose name contains it (for profiling).
//!
//! * The workload is Example 1 under feedback control (MIC1 of §1): payoff
//!   K = [[0,0,0],[2,0,-0.2],[-1.5,0.4,0]], gains G =
//!   [[0,0,0],[2,0,0.2],[1.5,0.4,0]] in ODE units on all four edges, the
//!   reference `Y*` from `solve_replicator(K, Y*(0) = [0.2,0.2,0.6])`, time
//!   scale s = 1, crossing rule, consistent calibration, floor `reject`.
//! * Two starts: `mic1`, the caption's counts [2,25,25] scaled to N (the
//!   team starts far from its reference), and `track`, the counts
//!   `round(N Y*(0))` (the team starts on its reference, the regime of a long
//!   run).
//! * One iteration is one trial over simulation times [0, 1] (100 steps of
//!   dt = 0.01) with a fixed seed, so every iteration simulates the same
//!   trajectory; criterion's throughput is agent-steps per second.
//! * After criterion, a plain timing prints `ns/agent-step` per case (the
//!   best of 5 batches of at least 0.2 s, 3 at N = 100,000, in thread CPU
//!   time, which leaves out waits for a core on a shared machine) and the
//!   growth from N = 1,000 to 100,000. Local estimation at N = 100,000 is in
//!   the table only (criterion's ten samples would take a minute).
//!   Targets (one core): <= 40 ns per agent-step at N = 1,000 with global
//!   estimation, and at most 1.5x growth from N = 1,000 to 100,000. The
//!   `ratio local_R5/global` lines give local estimation's cost against
//!   global estimation's at the same N and start.
//! * The options of MODEL.md §14 at N = 1,000 (start `track`), each against
//!   its case without it (`option ... x` lines): exponential dwell times of
//!   mean 1 with busy robots moving (`+dwell`) and standing (`+dwell_stop`),
//!   under global estimation; memory tau_m = 5 (`+memory`) and one round of
//!   communication within 3 (`+comm`), under local estimation; Lévy runs
//!   (`+levy`) and random waypoints (`+waypoint`) under global estimation.
//!   Then the time one calibration by simulation takes at the paper's size
//!   (MIC1's cell, 52 robots, the default measurement).

use criterion::{Criterion, Throughput};
use ensemble::engine::dwell::{DwellDist, DwellSpec};
use ensemble::engine::micro::{
    BusyMotion, Calibration, CommunicationSpec, Estimation, Micro, MicroScratch, MicroSpec, Motion,
};
use ensemble::engine::{Budget, Floor, Recorder};
use ensemble::model::ode::{solve_replicator, Tolerances};
use ensemble::rng::trial_rng;
use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

const K: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
const G: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, 0.2, 1.5, 0.4, 0.0];
const Y0: [f64; 3] = [0.2, 0.2, 0.6];
const TAU: f64 = 1.0;
const DT: f64 = 0.01;
const SIZES: [usize; 4] = [100, 1_000, 10_000, 100_000];

#[derive(Clone, Copy, PartialEq)]
enum Start {
    Mic1,
    Track,
}

impl Start {
    fn name(self) -> &'static str {
        match self {
            Start::Mic1 => "mic1",
            Start::Track => "track",
        }
    }
    fn counts(self, n: usize) -> Vec<i64> {
        let n = n as i64;
        match self {
            Start::Mic1 => {
                let n0 = ((2 * n + 26) / 52).max(1);
                let n1 = (n - n0) / 2;
                vec![n0, n1, n - n0 - n1]
            }
            Start::Track => {
                let n0 = (n as f64 * Y0[0]).round() as i64;
                let n1 = (n as f64 * Y0[1]).round() as i64;
                vec![n0, n1, n - n0 - n1]
            }
        }
    }
}

/// An option of MODEL.md §14 on top of a case.
#[derive(Clone, Copy, PartialEq)]
enum Opt {
    None,
    Dwell,
    DwellStop,
    Memory,
    Comm,
    Levy,
    Waypoint,
}

impl Opt {
    fn name(self) -> &'static str {
        match self {
            Opt::None => "",
            Opt::Dwell => "+dwell",
            Opt::DwellStop => "+dwell_stop",
            Opt::Memory => "+memory",
            Opt::Comm => "+comm",
            Opt::Levy => "+levy",
            Opt::Waypoint => "+waypoint",
        }
    }
    fn apply(self, spec: &mut MicroSpec) {
        let dwell = Some(DwellSpec {
            dist: DwellDist::Exponential,
            mean: 1.0,
            cv: None,
        });
        match self {
            Opt::None => {}
            Opt::Dwell => spec.dwell = dwell,
            Opt::DwellStop => {
                spec.dwell = dwell;
                spec.busy_motion = BusyMotion::Stop;
            }
            Opt::Memory => spec.memory = Some(5.0),
            Opt::Comm => {
                spec.communication = Some(CommunicationSpec {
                    radius: 3.0,
                    rounds: Some(1),
                })
            }
            Opt::Levy => spec.motion = Some(Motion::Levy),
            Opt::Waypoint => spec.motion = Some(Motion::Waypoint),
        }
    }
}

struct Case {
    name: String,
    n: usize,
    local: bool,
    start: Start,
    opt: Opt,
    micro: Micro,
}

/// MIC1's model, gains and reference on the robots of `spec`, from `counts`.
fn mic1_cell(spec: &MicroSpec, counts: Vec<i64>) -> Micro {
    let reference = solve_replicator(&K, 3, &Y0, 10.0, Tolerances::default()).expect("reference");
    let controlled: Vec<bool> = G.iter().map(|&g| g != 0.0).collect();
    Micro::new(
        spec,
        3,
        &K,
        counts,
        1.0,
        Floor::Reject,
        G.to_vec(),
        controlled,
        Some(Arc::new(reference)),
    )
    .expect("valid micro cell")
}

fn case(n: usize, local: bool, start: Start, opt: Opt) -> Case {
    let side = 18.0 * (n as f64 / 52.0).sqrt();
    let mut spec = MicroSpec {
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
    opt.apply(&mut spec);
    let micro = mic1_cell(&spec, start.counts(n));
    let est = if local { "local_R5" } else { "global" };
    Case {
        name: format!("{}/{est}{}/N={n}", start.name(), opt.name()),
        n,
        local,
        start,
        opt,
        micro,
    }
}

fn cases() -> Vec<Case> {
    // `MICRO_BENCH_ONLY=substring` keeps the matching cases (profiling).
    let only = std::env::var("MICRO_BENCH_ONLY").ok();
    let mut v = Vec::new();
    for start in [Start::Mic1, Start::Track] {
        for local in [false, true] {
            for &n in &SIZES {
                let c = case(n, local, start, Opt::None);
                if only.as_deref().is_none_or(|o| c.name.contains(o)) {
                    v.push(c);
                }
            }
        }
    }
    for (local, opt) in [
        (false, Opt::Dwell),
        (false, Opt::DwellStop),
        (true, Opt::Memory),
        (true, Opt::Comm),
        (false, Opt::Levy),
        (false, Opt::Waypoint),
    ] {
        let c = case(1_000, local, Start::Track, opt);
        if only.as_deref().is_none_or(|o| c.name.contains(o)) {
            v.push(c);
        }
    }
    v
}

fn run(c: &Case, rec: &mut Recorder, sc: &mut MicroScratch) -> u64 {
    let budget = Budget {
        max_events: u64::MAX,
        wall_s: None,
    };
    let mut rng = trial_rng(7);
    let o = c.micro.simulate(TAU, budget, &mut rng, rec, sc);
    black_box(o.events)
}

fn recorder() -> Recorder {
    let grid: Vec<f64> = (0..=20).map(|k| k as f64 * 0.1).collect();
    Recorder::new(Arc::new(grid), 3)
}

fn criterion_benches(c: &mut Criterion, cases: &[Case]) {
    let mut g = c.benchmark_group("micro");
    g.sample_size(10)
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1));
    let steps = (TAU / DT).round() as u64;
    for cs in cases {
        // Local estimation at N = 100,000 (about 2.5 s per trial) is timed in
        // the table only, to keep the bench short.
        if cs.local && cs.n >= 100_000 {
            continue;
        }
        g.throughput(Throughput::Elements(cs.n as u64 * steps));
        let mut rec = recorder();
        let mut sc = MicroScratch::default();
        g.bench_function(&cs.name, |b| b.iter(|| run(cs, &mut rec, &mut sc)));
    }
    g.finish();
}

/// CPU time of this thread in seconds (Linux `schedstat`), which leaves out
/// the time the thread waited for a core on a shared machine; wall-clock
/// time elsewhere.
fn cpu_s() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// Best-of-`rounds` ns per agent-step for every case, and the growth ratios.
fn table(cases: &[Case], rounds: usize) {
    let steps = (TAU / DT).round();
    println!(
        "\nns per agent-step (best of {rounds}, 3 at N = 100,000; thread CPU time; one core; simulation times [0, {TAU}])"
    );
    let mut ns = Vec::new();
    for cs in cases {
        let mut rec = recorder();
        let mut sc = MicroScratch::default();
        run(cs, &mut rec, &mut sc); // warm the buffers
                                    // Batches of trials of at least 0.2 s, so that the CPU clock's
                                    // granularity does not matter.
        let t0 = Instant::now();
        run(cs, &mut rec, &mut sc);
        let reps = ((0.2 / t0.elapsed().as_secs_f64()).ceil() as usize).clamp(1, 10_000);
        let mut best = f64::INFINITY;
        let rounds = if cs.n >= 100_000 {
            rounds.min(3)
        } else {
            rounds
        };
        for _ in 0..rounds {
            let (t0, c0) = (Instant::now(), cpu_s());
            for _ in 0..reps {
                run(cs, &mut rec, &mut sc);
            }
            let t = match (c0, cpu_s()) {
                (Some(a), Some(b)) => b - a,
                _ => t0.elapsed().as_secs_f64(),
            };
            best = best.min(t / reps as f64);
        }
        let v = best * 1e9 / (cs.n as f64 * steps);
        println!("  {:<24} {v:8.1}", cs.name);
        ns.push(v);
    }
    // Local estimation's cost against global estimation's, same N and start.
    let base = |n: usize, start: Start, local: bool| {
        cases
            .iter()
            .zip(&ns)
            .find(|(c, _)| c.n == n && c.start == start && c.local == local && c.opt == Opt::None)
            .map(|(_, &v)| v)
    };
    for (cs, &v) in cases.iter().zip(&ns).filter(|(c, _)| c.opt != Opt::None) {
        if let Some(b) = base(cs.n, cs.start, cs.local) {
            println!(
                "  option {}: {:.2}x its case without it ({v:.1} against {b:.1} ns)",
                cs.name,
                v / b
            );
        }
    }
    for cs in cases.iter().filter(|c| c.local && c.opt == Opt::None) {
        let at = |local: bool| base(cs.n, cs.start, local);
        if let (Some(l), Some(g)) = (at(true), at(false)) {
            println!(
                "  ratio local_R5/global {} N={}: {:.2}x ({l:.1} against {g:.1} ns)",
                cs.start.name(),
                cs.n,
                l / g
            );
        }
    }
    for start in [Start::Mic1, Start::Track] {
        for local in [false, true] {
            let pick = |n: usize| {
                cases
                    .iter()
                    .zip(&ns)
                    .find(|(c, _)| {
                        c.n == n && c.local == local && c.start == start && c.opt == Opt::None
                    })
                    .map(|(_, &v)| v)
            };
            if let (Some(a), Some(b)) = (pick(1_000), pick(100_000)) {
                println!(
                    "  growth N=1,000 -> 100,000 {}/{}: {:.2}x",
                    start.name(),
                    if local { "local_R5" } else { "global" },
                    b / a
                );
            }
        }
    }
}

/// The wall time of one calibration by simulation of MIC1's cell (52 robots
/// in 18 x 18, the default measurement), best of 3.
fn simulated_calibration_time() {
    let spec = MicroSpec {
        calibration: Calibration::Simulated,
        ..MicroSpec::default()
    };
    let micro = mic1_cell(&spec, vec![2, 25, 25]);
    let mut best = f64::INFINITY;
    let mut time = 0.0;
    for seed in 0..3 {
        let mut mi = micro.clone();
        let t0 = Instant::now();
        let report = mi.calibrate_by_simulation(seed).expect("a measurement");
        best = best.min(t0.elapsed().as_secs_f64());
        time = report.time;
    }
    println!(
        "  calibration by simulation, MIC1's cell (52 robots, {time:.0} time units measured): {best:.2} s"
    );
}

fn main() {
    let start = Instant::now();
    let args: Vec<String> = std::env::args().collect();
    let has = |f: &str| args.iter().any(|a| a == f);
    let quick_env = std::env::var("MICRO_BENCH_QUICK").is_ok();
    let cases = cases();
    let mut c = Criterion::default().configure_from_args();
    if !quick_env {
        criterion_benches(&mut c, &cases);
    }
    if !has("--list") {
        table(&cases, if has("--test") { 1 } else { 5 });
        simulated_calibration_time();
        println!("total bench time {:.1} s", start.elapsed().as_secs_f64());
    }
    c.final_summary();
}
