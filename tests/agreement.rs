//! Micro and macro side by side: the realised rates of micro trials against
//! the well-mixed targets (interactions), the well-mixedness diagnostic,
//! and the self-consistent calibration (src/engine/micro/realised.rs,
//! consistency.rs, src/output/mixing.rs).
//!
//! The cases are the issue's: Example 2 open loop (mu = 0.05, counts
//! [5, 10, 20, 15], 18 x 18, v = 1, crossing rule) over 10 units of
//! simulation time at s = 0.1 (radii about 0.3) and s = 0.5 (radii about
//! 1.4), and Example 1 open loop at s = 0.25 (counts [11, 10, 31]); the
//! micro engine against the pairwise SSA at the same per-pair rates
//! `s |K| / N`.

use crate::common;
use ensemble::engine::micro::consistency::{CalibrationReport, SelfConsistent};
use ensemble::engine::micro::{Micro, MicroScratch, MicroSpec, RateObserver};
use ensemble::engine::task::{ChannelSpec, Scratch, TaskSsa};
use ensemble::engine::{Budget, Floor, Recorder, StopReason};
use ensemble::model::example2_k;
use ensemble::output::{f64_col, read_parquet, u64_col};
use ensemble::rng::trial_rng;
use std::sync::Arc;

/// The issue's Example 2 cell (open loop, floor off), as spec tables.
const EX2: &str = r#"[model]
preset = "example2"
params = { mu = 0.05 }
[init]
counts = [5, 10, 20, 15]
[micro]
floor = "off"
"#;

const K1: [f64; 9] = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];

fn budget() -> Budget {
    Budget {
        max_events: u64::MAX,
        wall_s: None,
    }
}

fn open_loop(k: &[f64], m: usize, init: &[i64], s: f64, spec: &MicroSpec) -> Micro {
    Micro::new(
        spec,
        m,
        k,
        init.to_vec(),
        s,
        Floor::Off,
        vec![0.0; m * m],
        vec![false; m * m],
        None,
    )
    .expect("a valid micro cell")
}

/// What one side-by-side run measured.
struct Side {
    /// Max over output times and tasks of |micro - SSA| / SE.
    max_z: f64,
    /// Pooled realised / target over the task pairs with at least 1,000
    /// target switches, and its SE.
    ratio: f64,
    ratio_se: f64,
    report: Option<CalibrationReport>,
}

/// Micro (optionally self-consistent) against the pairwise SSA: `tm` micro
/// and `ts` SSA trials to simulation time `tau`, counts every `tau / 20`.
#[allow(clippy::too_many_arguments)]
fn side_by_side(
    k: &[f64],
    m: usize,
    init: &[i64],
    s: f64,
    tau: f64,
    tm: u64,
    ts: u64,
    sc_cfg: Option<SelfConsistent>,
) -> Side {
    let n: i64 = init.iter().sum();
    let nf = n as f64;
    let mut micro = open_loop(k, m, init, s, &MicroSpec::default());
    let report = sc_cfg.map(|cfg| micro.calibrate(cfg, tau, budget(), |q| 7_000_000 + q));
    let mut channels = Vec::new();
    for i in 0..m {
        for j in 0..m {
            let kij = k[i * m + j];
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
    let ssa = TaskSsa::new(m, init.to_vec(), &channels, s, Floor::Off, None);
    let g = Arc::new(
        (0..=20)
            .map(|q| q as f64 * tau / 20.0)
            .collect::<Vec<f64>>(),
    );
    micro.check_grid(&g).expect("dt divides the grid");
    let mut rec = Recorder::new(g.clone(), m);
    let mut sc = MicroScratch::default();
    let len = g.len() * m;
    let (mut sum_m, mut sq_m) = (vec![0.0; len], vec![0.0; len]);
    let (mut sw, mut target) = (vec![0u64; m * m], vec![0.0; m * m]);
    for t in 0..tm {
        let mut obs = RateObserver::new(&micro);
        let mut rng = trial_rng(10_000 + t);
        let o = micro.simulate_observed(tau, budget(), &mut rng, &mut rec, &mut sc, &mut obs);
        assert!(matches!(o.stop, StopReason::TEnd | StopReason::Absorbing));
        for (q, &c) in rec.counts.iter().enumerate() {
            sum_m[q] += c as f64;
            sq_m[q] += (c * c) as f64;
        }
        for r in obs.rows() {
            let q = r.row.from_task as usize * m + r.row.to_task as usize;
            sw[q] += r.row.switches;
            target[q] += r.target_switches;
        }
    }
    let (mut sum_s, mut sq_s) = (vec![0.0; len], vec![0.0; len]);
    let mut ssc = Scratch::default();
    for t in 0..ts {
        let mut rng = trial_rng(900_000 + t);
        ssa.simulate(tau, budget(), &mut rng, &mut rec, &mut ssc);
        for (q, &c) in rec.counts.iter().enumerate() {
            sum_s[q] += c as f64;
            sq_s[q] += (c * c) as f64;
        }
    }
    let stats = |sum: f64, sq: f64, n: f64| {
        let mean = sum / n;
        let var = (sq / n - mean * mean) * n / (n - 1.0);
        (mean, var / n)
    };
    let mut max_z = 0.0f64;
    for q in 0..len {
        let (a, va) = stats(sum_m[q], sq_m[q], tm as f64);
        let (b, vb) = stats(sum_s[q], sq_s[q], ts as f64);
        if va + vb > 0.0 {
            max_z = max_z.max((a - b).abs() / (va + vb).sqrt());
        }
    }
    let (mut s_main, mut t_main) = (0u64, 0.0);
    for q in 0..m * m {
        if target[q] >= 1000.0 {
            s_main += sw[q];
            t_main += target[q];
        }
    }
    Side {
        max_z,
        ratio: s_main as f64 / t_main,
        ratio_se: (s_main as f64).sqrt() / t_main,
        report,
    }
}

/// Independent pairs (s = 0.1, radii about 0.3, partner density x pi r^2
/// about 0.01): the realised conversion rate is the target's within 3% and
/// 4 SE (pooled over the channels with 1,000 target switches or more, and
/// over 100 units of simulation time so that the SE is below 1%); at
/// s = 0.5 the shortfall the issue measured from mean counts (conversion
/// about 15% slower) shows in the interactions themselves.
#[test]
fn realised_rates_against_targets() {
    let k2 = example2_k(0.05);
    let init = [5, 10, 20, 15];
    let small = side_by_side(&k2, 4, &init, 0.1, 100.0, 200, 2, None);
    println!(
        "s = 0.1: realised / target {:.4} ± {:.4}",
        small.ratio, small.ratio_se
    );
    assert!(
        (small.ratio - 1.0).abs() <= (4.0 * small.ratio_se).min(0.03),
        "s = 0.1: realised / target {:.4}, expected 1 within 4 SE = {:.4} and 3%",
        small.ratio,
        4.0 * small.ratio_se
    );
    let big = side_by_side(&k2, 4, &init, 0.5, 10.0, 400, 2, None);
    println!(
        "s = 0.5: realised / target {:.4} ± {:.4}",
        big.ratio, big.ratio_se
    );
    assert!(
        big.ratio < 1.0 - 4.0 * big.ratio_se && big.ratio > 0.75 && big.ratio < 0.92,
        "s = 0.5: realised / target {:.4} ± {:.4}, expected a shortfall of 8-25% (about 15%)",
        big.ratio,
        big.ratio_se
    );
}

/// The self-consistent calibration at s = 0.5 (Example 2) and s = 0.25
/// (Example 1): the realised / target ratio of the trials comes within 3%
/// of 1 (the calibration's own noise, 200 trials per iteration accepted at
/// the Bonferroni level of its task pairs, exceeds the trials' SE), and the
/// largest |z| of the mean counts against the pairwise SSA (400 micro
/// trials, 4,000 SSA trials) falls by at least half for Example 2 (measured
/// 14.9 to 3.2) and by at least 40% for Example 1 (measured 17.3 to 8.3):
/// what remains of Example 1's lag is not
/// a rate effect, since its pooled rate matches (0.3%).
#[test]
fn self_consistent_calibration_removes_the_rate_shortfall() {
    let k2 = example2_k(0.05);
    let cfg = SelfConsistent {
        trials: 200,
        ..SelfConsistent::default()
    };
    for (name, k, m, init, s, tau) in [
        (
            "Example 2",
            k2.as_slice(),
            4,
            vec![5i64, 10, 20, 15],
            0.5,
            10.0,
        ),
        ("Example 1", &K1[..], 3, vec![11i64, 10, 31], 0.25, 40.0),
    ] {
        let before = side_by_side(k, m, &init, s, tau, 400, 4000, None);
        let after = side_by_side(k, m, &init, s, tau, 400, 4000, Some(cfg));
        let rep = after.report.as_ref().expect("a report");
        println!(
            "{name} at s = {s}: consistent max |z| {:.2}, realised/target {:.4} ± {:.4}; self-consistent max |z| {:.2}, realised/target {:.4} ± {:.4}\n  {}",
            before.max_z, before.ratio, before.ratio_se, after.max_z, after.ratio, after.ratio_se, rep.note()
        );
        assert!(
            (after.ratio - 1.0).abs() <= 0.03
                && (after.ratio - 1.0).abs() <= 4.0 * after.ratio_se.max(0.0075),
            "{name}: self-consistent realised / target {:.4} ± {:.4}, expected 1 within 3%",
            after.ratio,
            after.ratio_se
        );
        let keep = if name == "Example 2" { 0.5 } else { 0.6 };
        assert!(
            after.max_z <= keep * before.max_z,
            "{name}: max |z| against the SSA {:.2} (self-consistent) is not {keep} of {:.2} (consistent)",
            after.max_z,
            before.max_z
        );
    }
}

/// At small radii the first calibration iteration already passes: the
/// correction stays 1 and the trials are those of the consistent
/// calibration.
#[test]
fn self_consistent_at_small_radii_is_consistent() {
    let k2 = example2_k(0.05);
    let mut micro = open_loop(&k2, 4, &[5, 10, 20, 15], 0.1, &MicroSpec::default());
    let rep = micro.calibrate(SelfConsistent::default(), 10.0, budget(), |q| 77 + q);
    assert!(rep.converged && rep.iterations.len() == 1, "{}", rep.note());
    assert!(rep.factors.iter().all(|f| f.2.is_empty()), "{}", rep.note());
}

/// Where radii are small (Example 2 at s = 0.1, N = 50, the realised rates
/// are the targets' within their SE) the calibration leaves c = 1 in almost
/// every cell: six task pairs are accepted at the Bonferroni level of 5%
/// over them (z = 2.64), not at 2 SE each, which failed about one cell in
/// four by chance and then fitted the noise. Over 40 calibrations with
/// their own seeds at most 6 change a factor (5% expected, 2 at that rate;
/// 10 expected at the old rate, P(<= 6) = 0.07 there); and the cell a
/// review found (seed 22 of a sweep, whose first iteration measured pair
/// (1, 3) at 2.03 SE and then set factors of 0.92 that left its trials 10%
/// slow, z = -4) now converges at once with c = 1 (its manifest's note).
#[test]
fn small_radii_keep_the_consistent_radii() {
    let k2 = example2_k(0.05);
    let init = [5i64, 10, 20, 15];
    let mut changed = Vec::new();
    for cell in 0..40u64 {
        let mut micro = open_loop(&k2, 4, &init, 0.1, &MicroSpec::default());
        let rep = micro.calibrate(SelfConsistent::default(), 10.0, budget(), |q| {
            1_000_003 * (cell + 1) + q
        });
        if !rep.factors.iter().all(|f| f.2.is_empty()) {
            changed.push((cell, rep.note()));
        }
    }
    assert!(
        changed.len() <= 6,
        "{} of 40 calibrations without shortfall changed a factor (expected about 2):\n{}",
        changed.len(),
        changed
            .iter()
            .map(|(c, n)| format!("{c}: {n}"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    println!("{} of 40 changed a factor", changed.len());
    // The review's cell, through a sweep.
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = common::write(
        dir.path(),
        "ag1.toml",
        r#"
name = "ag1"
engine = "micro"
replicates = 1
seed = 22
t_end = 5.0
dt_out = 0.25
[model]
preset = "example2"
params = { mu = 0.05 }
[init]
N = 50
fractions = [0.1, 0.2, 0.4, 0.3]
[micro]
floor = "off"
time_scale = 0.1
calibration = "self_consistent"
"#,
    );
    let out = dir.path().join("out");
    let st = common::sweep(&spec, &out, &["--quiet"])
        .output()
        .expect("runs");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let man = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    assert!(
        man.contains("converged after 1 iteration(s)") && man.contains("factors: none (1)"),
        "{man}"
    );
}

/// The sweep's tables: interactions.parquet has a row per trial and moved
/// task pair with `realised_over_target = switches / target_switches`; the
/// summary flags the s = 0.5 cell and not the s = 0.1 cell; and the trials
/// of a micro sweep are the same with the observer (the engine's counters
/// and events agree with the interactions).
#[test]
fn sweep_writes_interactions_and_the_diagnostic() {
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = common::write(
        dir.path(),
        "agree.toml",
        &format!(
            r#"
name = "agree"
engine = "micro"
replicates = 100
seed = 5
t_end = 1.0
dt_out = 0.05
{EX2}[grid]
"micro.time_scale" = [0.1, 0.5]
"#
        ),
    );
    let out = dir.path().join("out");
    let st = common::sweep(&spec, &out, &["--quiet"])
        .output()
        .expect("runs");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let stderr = String::from_utf8_lossy(&st.stderr);
    assert!(
        stderr.contains("cell 1: well-mixedness") && !stderr.contains("cell 0: well-mixedness"),
        "the warning names the s = 0.5 cell only: {stderr}"
    );
    let it = read_parquet(&out.join("interactions.parquet")).expect("interactions");
    let sw = u64_col(&it, "switches").unwrap();
    let target = f64_col(&it, "target_switches").unwrap();
    let ratio = f64_col(&it, "realised_over_target").unwrap();
    for q in 0..sw.len() {
        assert!(ratio[q].is_nan() || ratio[q] == sw[q] as f64 / target[q]);
    }
    let cells = u64_col(&it, "cell_id").unwrap();
    let tr = read_parquet(&out.join("trials.parquet")).expect("trials");
    let events = u64_col(&tr, "events").unwrap();
    let tcell = u64_col(&tr, "cell_id").unwrap();
    for c in 0..2u64 {
        let a: u64 = (0..sw.len())
            .filter(|&q| cells[q] == c)
            .map(|q| sw[q])
            .sum();
        let b: u64 = (0..events.len())
            .filter(|&q| tcell[q] == c)
            .map(|q| events[q])
            .sum();
        assert_eq!(
            a, b,
            "cell {c}: switches in interactions = events in trials"
        );
    }
    let su = read_parquet(&out.join("summary.parquet")).expect("summary");
    let mixed = su.column("well_mixed").unwrap().bool().unwrap().clone();
    assert_eq!(mixed.get(0), Some(true), "s = 0.1 is well mixed");
    assert_eq!(mixed.get(1), Some(false), "s = 0.5 is flagged");
    let density = f64_col(&su, "mixing_density_max").unwrap();
    assert!(density[0] < 0.05 && density[1] > 0.2, "{density:?}");
    let manifest = std::fs::read_to_string(out.join("manifest.json")).unwrap();
    assert!(manifest.contains("\"interactions\": \"interactions.parquet\""));
}

/// `ssa_peer`: the summary's gap to the pairwise SSA is within sampling noise
/// for the well-mixed cell (s = 0.1) and far beyond it at s = 0.5 (the
/// issue's 13 SE at 400 trials; here 200 micro and 2,000 SSA trials over 10
/// units of simulation time at s = 0.5), and the agreement plot shows one dot
/// per cell with the |z| = 4 line.
#[test]
fn ssa_peer_measures_the_gap_and_plots() {
    use ensemble::plot::{figure, Kind, PlotArgs};
    let dir = tempfile::tempdir().expect("tempdir");
    let spec = common::write(
        dir.path(),
        "peer.toml",
        &format!(
            r#"
name = "peer"
engine = "micro"
replicates = 200
seed = 8
t_end = 5.0
dt_out = 0.25
{EX2}ssa_peer = 2000
[grid]
"micro.time_scale" = [0.1, 0.5]
"#
        ),
    );
    let out = dir.path().join("out");
    let st = common::sweep(&spec, &out, &["--quiet"])
        .output()
        .expect("runs");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let su = read_parquet(&out.join("summary.parquet")).expect("summary");
    let z = f64_col(&su, "ssa_peer_max_abs_z").unwrap();
    let n = u64_col(&su, "ssa_peer_n").unwrap();
    let t = f64_col(&su, "ssa_peer_t_max").unwrap();
    println!("ssa_peer_max_abs_z {z:?} at t {t:?}");
    assert_eq!(n, vec![2000, 2000]);
    // The largest of 84 correlated |z| (21 times x 4 tasks) of one
    // well-mixed cell: about 2-3, rarely beyond 4.5.
    assert!(
        z[0] < 4.5,
        "s = 0.1: max |z| {} against the SSA, expected below 4.5",
        z[0]
    );
    assert!(
        z[1] > 6.0,
        "s = 0.5: max |z| {} against the SSA, expected far beyond 4",
        z[1]
    );
    assert!(t.iter().all(|&t| (0.0..=5.0).contains(&t)));
    let fig = figure(&PlotArgs::new(&out, Kind::Agreement)).expect("the agreement plot");
    assert_eq!(
        fig.n_points(),
        2 + 2,
        "two cells and the two ends of the |z| = 4 line"
    );
    assert!(
        fig.notes[0].starts_with("1 of 2 cells beyond"),
        "{:?}",
        fig.notes
    );
}

/// `[micro] interactions = false`: the same trials, without the observer's
/// table; a sweep with no watched cell writes no interactions.parquet and
/// no diagnostic columns, and one with a watched cell has null diagnostics
/// for the other.
#[test]
fn interactions_off_keeps_the_trials() {
    let dir = tempfile::tempdir().expect("tempdir");
    let base = format!(
        r#"
name = "off"
engine = "micro"
replicates = 20
seed = 3
t_end = 1.0
dt_out = 0.1
{EX2}time_scale = 0.25
"#
    );
    let on = common::write(dir.path(), "on.toml", &base);
    let off = common::write(
        dir.path(),
        "off.toml",
        &base.replace(
            "time_scale = 0.25",
            "time_scale = 0.25\ninteractions = false",
        ),
    );
    let mixed = common::write(
        dir.path(),
        "mixed.toml",
        &format!("{base}[grid]\n\"micro.interactions\" = [true, false]\n"),
    );
    let run = |spec: &std::path::Path, name: &str| {
        let out = dir.path().join(name);
        let st = common::sweep(spec, &out, &["--quiet"])
            .output()
            .expect("runs");
        assert!(
            st.status.success(),
            "{}",
            String::from_utf8_lossy(&st.stderr)
        );
        out
    };
    let (a, b, c) = (run(&on, "a"), run(&off, "b"), run(&mixed, "c"));
    assert!(a.join("interactions.parquet").exists());
    assert!(!b.join("interactions.parquet").exists());
    let ta = read_parquet(&a.join("trials.parquet")).unwrap();
    let tb = read_parquet(&b.join("trials.parquet")).unwrap();
    for col in ["events", "rmse"] {
        assert!(
            ta.column(col).unwrap().equals(tb.column(col).unwrap()),
            "{col} differs with the observer off"
        );
    }
    let sb = read_parquet(&b.join("summary.parquet")).unwrap();
    assert!(
        sb.column("well_mixed").is_err(),
        "no diagnostic without a watched cell"
    );
    let sc = read_parquet(&c.join("summary.parquet")).unwrap();
    let mixed = sc.column("well_mixed").unwrap().bool().unwrap().clone();
    assert!(
        mixed.get(0).is_some() && mixed.get(1).is_none(),
        "{mixed:?}"
    );
    let it = read_parquet(&c.join("interactions.parquet")).unwrap();
    assert!(u64_col(&it, "cell_id").unwrap().iter().all(|&c| c == 0));
}
