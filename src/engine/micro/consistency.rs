//! Self-consistent calibration (`calibration = "self_consistent"`): radii
//! corrected so that the realised per-pair conversion rate, measured in the
//! full micro simulation (switching, the chosen rule), matches the target.
//!
//! The consistent calibration (MODEL.md §7.3) is exact for independent pairs;
//! when `rho pi r^2` is not small, recruits next to their recruiter and
//! partners used up nearby lower the realised rate (the depletion of §7.3).
//! This calibration measures that shortfall and asks the radius inversion
//! for a larger rate: a task pair with target `kappa` gets the radius of
//! `kappa c(kappa)`, where the correction `c` is tabulated per task pair
//! against the target rate (under feedback the targets change every step),
//! on bins a quarter of an octave wide (`round(4 log2 kappa)`), and against
//! the simulation time, in `windows` equal windows of the horizon: the
//! robots start uniformly placed, so pairs are independent at first and the
//! shortfall builds up as recruits gather around their recruiters (for
//! Example 1 at s = 0.25, counts [11, 10, 31], the realised rate of the
//! main channel falls from 0.95 of the target over the first 4 units of
//! simulation time to 0.75 by 16).
//!
//! The table comes from a fixed-point iteration on calibration trials of the
//! cell (seeded apart from its trials): start from `c = 1`; run `trials`
//! trials; per task pair, window and bin, pool the realised switches and the
//! target switches ([`RateObserver`](super::RateObserver)'s: what the pairwise SSA expects of the
//! same states) and take their ratio. Stop when every task pair's pooled
//! ratio is within `max(tolerance, z SE)` of 1, z the Bonferroni level of
//! 5% over the scored task pairs ([`pair_z`], at least 2: 2.64 for six
//! pairs), and each of its windows' within `max(tolerance, 4 SE)` (many
//! windows are tested at once); else, in the task pairs that failed only
//! (a pair that passed keeps its factors, so its noise is not fitted),
//! divide the factor of each bin whose ratio is outside `max(tolerance,
//! z SE)` of 1 by that ratio (bins with at least [`MIN_TARGET`] target
//! switches; the ratio held to [1/2, 2]; from the second iteration on by its
//! square root, since a window's ratio also answers to the factors of the
//! windows before it) and repeat, at most `iterations` times. Without
//! convergence the trials use the factors of the iteration whose
//! measurement came closest (the largest miss in units of what is
//! accepted), never an untried update. A bin without data takes the factor of the nearest bins of its
//! window (linear in the bin index between two, flat beyond); a window
//! without data, that of the nearest window with data. Steps in which a
//! task pair's corrected target is beyond the cap's rate are left out of
//! its sums (no radius reaches it). At small radii the
//! first iteration already passes and `c = 1`: the trials are those of the
//! consistent calibration, bit for bit.
//!
//! Limits: global estimation only (under local estimation each robot's
//! target differs from the well-mixed one, so the ratio would fold in the
//! estimator's bias); the correction cannot raise a rate above the cap's.

use super::observer::{MicroFrame, MicroObserver};
use super::radii::PairEval;
use super::{Micro, MicroScratch, NO_SLOT};
use crate::engine::{Budget, Recorder};
use crate::rng::trial_rng;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Bins with fewer target switches keep their factor.
pub const MIN_TARGET: f64 = 50.0;
/// The most time windows of the correction.
pub const MAX_WINDOWS: u32 = 1000;
/// The most calibration trials per iteration.
pub const MAX_TRIALS: u64 = 1_000_000;

/// The iteration's settings (`[micro] self_consistent`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfConsistent {
    /// Calibration trials per iteration.
    pub trials: u64,
    /// Most iterations.
    pub iterations: u32,
    /// Accepted |realised / target - 1| (or z SE if larger, z from
    /// [`pair_z`]).
    pub tolerance: f64,
    /// Windows of the horizon (simulation time) with factors of their own.
    pub windows: u32,
}

impl Default for SelfConsistent {
    fn default() -> Self {
        SelfConsistent {
            trials: 200,
            iterations: 8,
            tolerance: 0.01,
            windows: 2,
        }
    }
}

/// Correction factors per task pair and time window, by bin of the target
/// rate: `slots[slot][window]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Correction {
    slots: Vec<Vec<BTreeMap<i32, f64>>>,
    /// Simulation time per window.
    width: f64,
}

fn bin_of(kappa: f64) -> i32 {
    (4.0 * kappa.log2()).round().clamp(-400.0, 400.0) as i32
}

impl Correction {
    /// The window of simulation time `tau` (the last one beyond the horizon).
    pub fn window(&self, tau: f64) -> usize {
        let w = self.slots.first().map_or(1, Vec::len);
        if !(tau > 0.0 && self.width > 0.0) {
            return 0;
        }
        ((tau / self.width) as usize).min(w.saturating_sub(1))
    }

    /// The factor of task pair `slot` in window `window` at target rate
    /// `kappa` (1 without data).
    pub fn factor(&self, slot: usize, window: usize, kappa: f64) -> f64 {
        let Some(ws) = self.slots.get(slot) else {
            return 1.0;
        };
        if !(kappa > 0.0) {
            return 1.0;
        }
        // The window, or the nearest one with data (the earlier on a tie).
        let nearest = (0..ws.len())
            .filter(|&q| !ws[q].is_empty())
            .min_by_key(|&q| (q.abs_diff(window), q));
        let Some(t) = nearest.map(|q| &ws[q]) else {
            return 1.0;
        };
        let b = bin_of(kappa);
        if let Some(&f) = t.get(&b) {
            return f;
        }
        let below = t.range(..b).next_back();
        let above = t.range(b..).next();
        match (below, above) {
            (Some((&b0, &f0)), Some((&b1, &f1))) => {
                let w = (b - b0) as f64 / (b1 - b0) as f64;
                f0 + w * (f1 - f0)
            }
            (Some((_, &f)), None) | (None, Some((_, &f))) => f,
            (None, None) => 1.0,
        }
    }

    /// The factors after one iteration's measurement: per task pair, the
    /// (window, rate bin) bins with their switches and targets; the bins
    /// that `off(switches, target)` marks are corrected by their ratio
    /// (clamped to [1/2, 2]), wholly in the `first` iteration and by half of
    /// it (in the logarithm) after, since a window's ratio also answers to
    /// the factors of the windows before it. Every ratio was measured under
    /// `self`, so each new factor corrects `self`'s, never one already
    /// updated in this pass (a bin new to the table falls back on its
    /// neighbours').
    fn updated(
        &self,
        bins: &[Bins],
        first: bool,
        off: impl Fn(usize, u64, f64) -> bool,
    ) -> Correction {
        let mut next = self.clone();
        let step = if first { 1.0 } else { 0.5 };
        for (id, bins) in bins.iter().enumerate() {
            for (&(w, b), &(s, t)) in bins {
                if !off(id, s, t) {
                    continue;
                }
                let ratio = s as f64 / t;
                let cur = self.factor(id, w, 2f64.powf(b as f64 / 4.0));
                next.slots[id][w].insert(b, cur / ratio.clamp(0.5, 2.0).powf(step));
            }
        }
        next
    }

    /// Whether every factor is 1.
    pub fn is_identity(&self) -> bool {
        self.slots
            .iter()
            .flatten()
            .all(|t| t.values().all(|&f| f == 1.0))
    }
}

/// One iteration's measurement, per task pair `{p, q}`.
#[derive(Debug, Clone, PartialEq)]
pub struct PairRatio {
    /// The task pair.
    pub p: usize,
    /// The task pair.
    pub q: usize,
    /// Realised switches of the pair's channels.
    pub switches: u64,
    /// Target switches.
    pub target: f64,
    /// Per time window: (realised, target) switches.
    pub windows: Vec<(u64, f64)>,
}

impl PairRatio {
    /// switches / target.
    pub fn ratio(&self) -> f64 {
        self.switches as f64 / self.target
    }
    /// Its Poisson standard error.
    pub fn se(&self) -> f64 {
        (self.switches as f64).sqrt() / self.target
    }
}

/// One tabulated factor: (time window, target rate at the bin centre,
/// factor).
pub type Factor = (usize, f64, f64);

/// What the iteration did.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    /// Trials per iteration.
    pub trials: u64,
    /// Each iteration's ratios, measured with the factors in force then.
    pub iterations: Vec<Vec<PairRatio>>,
    /// Whether a measurement passed (the last one).
    pub converged: bool,
    /// The iteration whose factors the trials use: the one that passed, or
    /// else the one whose measurement came closest.
    pub chosen: usize,
    /// The factors of the trials, per task pair: (p, q, [(window, kappa at
    /// the bin centre, factor)]).
    pub factors: Vec<(usize, usize, Vec<Factor>)>,
    /// Simulation time per window.
    pub window_width: f64,
}

impl CalibrationReport {
    /// One line for the manifest's notes.
    pub fn note(&self) -> String {
        let last = self
            .iterations
            .get(self.chosen)
            .map(Vec::as_slice)
            .unwrap_or(&[]);
        let ratios: Vec<String> = last
            .iter()
            .filter(|r| r.target > 0.0)
            .map(|r| format!("({},{}) {:.4} ± {:.4}", r.p, r.q, r.ratio(), r.se()))
            .collect();
        let factors: Vec<String> = self
            .factors
            .iter()
            .filter(|f| !f.2.is_empty())
            .map(|(p, q, t)| {
                let fs: Vec<String> = t
                    .iter()
                    .map(|(w, k, f)| format!("{f:.4} in window {w} at {k:.5}"))
                    .collect();
                format!("({p},{q}) {}", fs.join(", "))
            })
            .collect();
        format!(
            "micro: self-consistent calibration {} after {} iteration(s) of {} trials, windows of {:.4} units of simulation time; the trials use the factors of iteration {}, which measured realised/target {}; factors: {}",
            if self.converged { "converged" } else { "did not converge" },
            self.iterations.len(),
            self.trials,
            self.window_width,
            self.chosen + 1,
            if ratios.is_empty() { "none".into() } else { ratios.join(", ") },
            if factors.is_empty() { "none (1)".into() } else { factors.join("; ") },
        )
    }
}

impl Micro {
    /// The correction's window of the step ending at `tau` (0 without one).
    pub(super) fn correction_window(&self, tau: f64) -> usize {
        self.correction
            .as_ref()
            .map_or(0, |c| c.window(tau - 0.5 * self.dt))
    }

    /// Apply the correction of time window `window` to a task pair's
    /// evaluation (global estimation).
    pub(super) fn correct(&self, slot: usize, window: usize, pe: &mut PairEval) {
        let Some(c) = &self.correction else { return };
        let n = pe.n as usize;
        let wtot: f64 = pe.sub[..n].iter().map(|s| s.w).sum();
        if !(wtot > 0.0) {
            return;
        }
        let want = wtot * c.factor(slot, window, wtot);
        let r = self.curve.radius(want);
        let r2 = r * r;
        for s in pe.sub[..n].iter_mut() {
            s.r2 = r2;
        }
        pe.r2max = r2;
        pe.sat = want > self.curve.kappa_cap() * (1.0 + 1e-12);
    }

    /// Run the self-consistent calibration of this cell (see the module
    /// docs) and keep its correction for the trials. `seed(k)` seeds the
    /// k-th calibration trial.
    pub fn calibrate(
        &mut self,
        cfg: SelfConsistent,
        tau_end: f64,
        budget: Budget,
        seed: impl Fn(u64) -> u64,
    ) -> CalibrationReport {
        let nw = cfg.windows.max(1) as usize;
        let mut corr = Correction {
            slots: vec![vec![BTreeMap::new(); nw]; self.slots.len()],
            width: tau_end / nw as f64,
        };
        let mut rec = Recorder::new(Arc::new(vec![0.0, tau_end]), self.m);
        let mut sc = MicroScratch::default();
        let mut report = CalibrationReport {
            trials: cfg.trials,
            iterations: Vec::new(),
            converged: false,
            chosen: 0,
            factors: Vec::new(),
            window_width: corr.width,
        };
        let miss = |r: f64, se: f64, k: f64| (r - 1.0).abs() / cfg.tolerance.max(k * se);
        let mut best: Option<(f64, Correction, usize)> = None;
        for it in 0..cfg.iterations.max(1) {
            self.correction = (!corr.is_identity()).then(|| Arc::new(corr.clone()));
            let mut obs = BinObserver::new(self, &corr);
            for r in 0..cfg.trials {
                let mut rng = trial_rng(seed(it as u64 * cfg.trials + r));
                self.simulate_observed(tau_end, budget, &mut rng, &mut rec, &mut sc, &mut obs);
                obs.counts.clear();
            }
            let pairs: Vec<PairRatio> = self
                .slots
                .iter()
                .enumerate()
                .map(|(id, sl)| {
                    // Over the bins an update can reach: a sparser one
                    // keeps its factor, so it is not scored either.
                    let mut windows = vec![(0u64, 0.0); nw];
                    for (&(w, _), &(bs, bt)) in obs.bins[id].iter().filter(|b| b.1 .1 >= MIN_TARGET)
                    {
                        windows[w].0 += bs;
                        windows[w].1 += bt;
                    }
                    let (s, t) = windows
                        .iter()
                        .fold((0u64, 0.0), |(s, t), &(ws, wt)| (s + ws, t + wt));
                    PairRatio {
                        p: sl.p,
                        q: sl.q,
                        switches: s,
                        target: t,
                        windows,
                    }
                })
                .collect();
            // The worst miss in units of what is accepted: 1 or less passes.
            // Every scored task pair is tested at once, so a pair's z is the
            // Bonferroni level of 5% over them (at least 2).
            let z = pair_z(pairs.iter().filter(|r| r.target >= MIN_TARGET).count());
            let pair_miss = |r: &PairRatio| -> f64 {
                if r.target < MIN_TARGET {
                    return 0.0;
                }
                let windows = r
                    .windows
                    .iter()
                    .filter(|w| w.1 >= MIN_TARGET)
                    .map(|&(s, t)| miss(s as f64 / t, (s as f64).sqrt() / t, 4.0));
                std::iter::once(miss(r.ratio(), r.se(), z))
                    .chain(windows)
                    .fold(0.0, f64::max)
            };
            let misses: Vec<f64> = pairs.iter().map(pair_miss).collect();
            let score = misses.iter().copied().fold(0.0, f64::max);
            report.iterations.push(pairs);
            if best.as_ref().is_none_or(|b| score < b.0) {
                best = Some((score, corr.clone(), it as usize));
            }
            if score <= 1.0 {
                report.converged = true;
                break;
            }
            // Only the task pairs that failed are corrected: a pair that
            // passed keeps its factors, so noise in its bins is not fitted.
            corr = corr.updated(&obs.bins, it == 0, |id, s, t| {
                let (ratio, se) = (s as f64 / t, (s as f64).sqrt() / t);
                misses[id] > 1.0 && t >= MIN_TARGET && miss(ratio, se, z) > 1.0
            });
        }
        // The trials run with measured factors: those that passed, or else
        // those of the iteration that came closest.
        if let Some((_, c, it)) = best {
            corr = c;
            report.chosen = it;
        }
        self.correction = (!corr.is_identity()).then(|| Arc::new(corr.clone()));
        report.factors = self
            .slots
            .iter()
            .zip(&corr.slots)
            .map(|(sl, ws)| {
                let mut t = Vec::new();
                for (w, bins) in ws.iter().enumerate() {
                    for (&b, &f) in bins {
                        t.push((w, 2f64.powf(b as f64 / 4.0), f));
                    }
                }
                (sl.p, sl.q, t)
            })
            .collect();
        report
    }
}

/// The z at which the pooled ratios of `scored` task pairs are accepted:
/// the two-sided Bonferroni level of 5% over them, at least 2 (6 pairs:
/// 2.64). At 2 for each, one of 6 pairs with no shortfall fails by chance
/// in a quarter of the cells, and its noise was then fitted.
pub fn pair_z(scored: usize) -> f64 {
    use statrs::distribution::{ContinuousCDF, Normal};
    let k = scored.max(1) as f64;
    let z = Normal::standard().inverse_cdf(1.0 - 0.05 / (2.0 * k));
    if z.is_finite() {
        z.max(2.0)
    } else {
        2.0
    }
}

/// Per (window, rate bin) of one task pair: the switches and the target.
type Bins = BTreeMap<(usize, i32), (u64, f64)>;

/// Per task pair, time window and bin of its target rate: (realised,
/// target) switches.
struct BinObserver<'a> {
    micro: &'a Micro,
    corr: &'a Correction,
    bins: Vec<Bins>,
    /// The step's (window, bin) per task pair (`None`: inactive).
    now: Vec<Option<(usize, i32)>>,
    counts: Vec<i64>,
    /// The active robots per task (dwell times; `counts` without).
    active: Vec<i64>,
}

impl<'a> BinObserver<'a> {
    fn new(micro: &'a Micro, corr: &'a Correction) -> BinObserver<'a> {
        BinObserver {
            micro,
            corr,
            bins: vec![BTreeMap::new(); micro.slots.len()],
            now: vec![None; micro.slots.len()],
            counts: Vec::new(),
            active: Vec::new(),
        }
    }
}

impl MicroObserver for BinObserver<'_> {
    fn start(&mut self, frame: &MicroFrame<'_>) {
        self.counts.clear();
        self.counts.extend_from_slice(frame.counts);
        frame.active_into(&mut self.active);
    }

    fn step(&mut self, frame: &MicroFrame<'_>) {
        let mi = self.micro;
        let (m, dt) = (mi.m, mi.dt);
        let window = self.corr.window(frame.tau - 0.5 * dt);
        let c = &self.counts;
        for (id, sl) in mi.slots.iter().enumerate() {
            self.now[id] = None;
            if c[sl.p] < 1 || c[sl.q] < 1 {
                continue;
            }
            let (mut wtot, mut target) = (0.0, 0.0);
            for &ci in &sl.ch[..sl.nch] {
                let (w, _, _, allowed) = mi.chan_target(&mi.chans[ci], c, frame.ystar);
                wtot += w;
                if allowed {
                    // Between active robots (all of them without dwell).
                    let a = &self.active;
                    target += w * (a[sl.p] * a[sl.q]) as f64 * dt;
                }
            }
            // A saturated pair is left out: no radius reaches its rate.
            if wtot > 0.0 && wtot * self.corr.factor(id, window, wtot) < mi.curve.kappa_cap() {
                let key = (window, bin_of(wtot));
                self.now[id] = Some(key);
                self.bins[id].entry(key).or_insert((0, 0.0)).1 += target;
            }
        }
        for sw in frame.switches() {
            let id = mi.slot_of[sw.from as usize * m + sw.to as usize];
            if id == NO_SLOT {
                continue;
            }
            if let Some(key) = self.now[id as usize] {
                self.bins[id as usize].entry(key).or_insert((0, 0.0)).0 += 1;
            }
        }
        self.counts.clear();
        self.counts.extend_from_slice(frame.counts);
        frame.active_into(&mut self.active);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(windows: Vec<Vec<(i32, f64)>>) -> Correction {
        Correction {
            slots: vec![windows
                .into_iter()
                .map(|w| w.into_iter().collect())
                .collect()],
            width: 2.0,
        }
    }

    #[test]
    fn an_update_corrects_the_factors_its_ratios_were_measured_under() {
        // Two windows, one rate bin each, measured with no factors: window 0
        // realised 0.8 of its target and window 1 0.6. Each is corrected by
        // its own ratio; window 1 must not also take window 0's new factor
        // (its fallback while it had none).
        let empty = table(vec![vec![], vec![]]);
        let bins = vec![[((0, 0), (80, 100.0)), ((1, 0), (60, 100.0))]
            .into_iter()
            .collect::<BTreeMap<_, _>>()];
        let c = empty.updated(&bins, true, |_, _, _| true);
        assert_eq!(c.factor(0, 0, 1.0), 1.0 / 0.8);
        assert_eq!(c.factor(0, 1, 1.0), 1.0 / 0.6);
        // Later iterations take half the step, from the factors in force;
        // a bin that passed keeps its factor.
        let d = c.updated(&bins, false, |_, s, _| s == 60);
        assert_eq!(d.factor(0, 0, 1.0), 1.0 / 0.8);
        assert_eq!(d.factor(0, 1, 1.0), (1.0 / 0.6) / 0.6f64.sqrt());
    }

    #[test]
    fn factors_interpolate_in_rate_and_fall_back_in_time() {
        let c = table(vec![vec![(0, 1.2), (4, 1.6)], vec![], vec![(0, 0.9)]]);
        // Bin 0 is kappa = 1, bin 4 kappa = 2, bin 2 halfway (in the bin index).
        assert_eq!(c.factor(0, 0, 1.0), 1.2);
        assert!((c.factor(0, 0, 2f64.powf(0.5)) - 1.4).abs() < 1e-12);
        assert_eq!(c.factor(0, 0, 16.0), 1.6, "flat beyond the last bin");
        assert_eq!(c.factor(0, 0, 0.1), 1.2, "flat before the first");
        // Window 1 has no data: the nearest, the earlier on a tie.
        assert_eq!(c.factor(0, 1, 1.0), 1.2);
        assert_eq!(c.factor(0, 2, 1.0), 0.9);
        assert_eq!(c.factor(1, 0, 1.0), 1.0, "no such task pair");
        assert_eq!(c.factor(0, 0, 0.0), 1.0, "no rate");
        // Windows of width 2; beyond the horizon the last.
        assert_eq!(c.window(0.0), 0);
        assert_eq!(c.window(1.99), 0);
        assert_eq!(c.window(2.0), 1);
        assert_eq!(c.window(5.0), 2);
        assert_eq!(c.window(1e9), 2);
        assert!(!c.is_identity());
        assert!(table(vec![vec![(3, 1.0)], vec![]]).is_identity());
    }
}
