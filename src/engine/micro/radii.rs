//! Per-pair target rates and radii (MODEL.md §7.3): a channel's weight
//! from an estimate, a task pair's radii and its channel choice, one
//! [`RadiusRule`] per calibration.

use super::rules::Interact;
use super::scratch::MicroScratch;
use super::spec::Calibration;
use super::{Chan, ChanKind, Micro, MicroCounters, Slot};
use crate::engine::StopReason;
use crate::rng::{unit01, TrialRng};
use std::f64::consts::PI;

/// What the estimator provides to one channel (i, j).
#[derive(Debug, Clone, Copy)]
pub(super) struct Est {
    /// Estimated fraction of task i.
    pub(super) yi: f64,
    /// Counted robots of task i and j, and the neighbourhood size.
    pub(super) ci: f64,
    pub(super) cj: f64,
    pub(super) size: f64,
}

/// One channel of an evaluated pair.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Sub {
    /// Squared radius.
    pub(super) r2: f64,
    /// Weight in the channel choice.
    pub(super) w: f64,
    pub(super) winner: u8,
    pub(super) loser: u8,
}

/// A task pair's channels at the current step.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PairEval {
    pub(super) n: u8,
    pub(super) sub: [Sub; 2],
    /// Largest squared radius of the subs (0: the pair cannot fire).
    pub(super) r2max: f64,
    /// Whether the evaluation hit the cap.
    pub(super) sat: bool,
}

/// A radius rule (MODEL.md §7.3): how a channel's weight and a task pair's
/// radii follow from the target rates, and how a pair within its radius
/// picks its channel. One type per calibration, chosen once per cell
/// ([`Micro::simulate_observed`] dispatches on it), so that the pair loops
/// are compiled for one rule and do not match on the calibration per pair.
pub(super) trait RadiusRule {
    /// The calibration this rule implements.
    const KIND: Calibration;

    /// One channel for the estimate `e` (see the module docs of
    /// [`super`]): (weight, winner, loser, zero-estimate rule used).
    fn eval_chan(m: &Micro, c: &Chan, e: Est, ystar: &[f64]) -> (f64, usize, usize, bool);

    /// The radii of a pair's channels from their weights, capped at `r_cap`
    /// with saturation noted.
    fn finish_pair(m: &Micro, subs: [Sub; 2], nch: usize, out: &mut PairEval);

    /// The channel a pair at `d_now^2 = dn2` fires under interaction rule
    /// `I`, if any (the caller has checked `dn2 < r2max`); `dp2` gives
    /// `d_prev^2`.
    fn choose<I: Interact>(
        m: &Micro,
        pe: &PairEval,
        dn2: f64,
        dp2: impl Fn() -> f64,
        rng: &mut TrialRng,
    ) -> Option<Sub>;
}

/// `calibration = consistent`: one radius per task pair, from the summed
/// per-pair target rate; a firing pair picks channel c with probability
/// `kappa_c / kappa_tot`.
pub(super) struct Consistent;

/// `calibration = paper` (AMB-14): one radius per channel, from `|a_c|`;
/// the channels that satisfy the rule qualify, and the pair picks one with
/// probability proportional to `|a_c|`.
pub(super) struct Paper;

impl RadiusRule for Consistent {
    const KIND: Calibration = Calibration::Consistent;

    #[inline]
    fn eval_chan(m: &Micro, c: &Chan, e: Est, ystar: &[f64]) -> (f64, usize, usize, bool) {
        let (i, j) = (c.i, c.j);
        match c.kind {
            ChanKind::Fixed {
                kappa,
                winner,
                loser,
                ..
            } => (kappa, winner, loser, false),
            ChanKind::Ctrl { g, k_max } => {
                let nf = m.n_total as f64;
                if !(e.yi > 0.0) {
                    // Zero estimate: the cap, recruiting into task i (at
                    // most the saturated rate).
                    let sat = m.s * k_max / nf;
                    return (m.curve.kappa_cap().min(sat), i, j, true);
                }
                let err = ystar[i] - e.yi;
                let mag = if k_max.is_finite() {
                    m.s * (g * err / e.yi).abs().min(k_max) / nf
                } else {
                    m.s * g.abs() * err.abs() / (nf * e.yi)
                };
                // The direction by a select, not a branch: under local
                // estimation its sign changes from robot to robot, which
                // no predictor guesses.
                let winner = if g * err >= 0.0 { i } else { j };
                (mag, winner, i + j - winner, false)
            }
        }
    }

    #[inline]
    fn finish_pair(m: &Micro, subs: [Sub; 2], nch: usize, out: &mut PairEval) {
        let mut pe = PairEval {
            n: nch as u8,
            sub: subs,
            ..PairEval::default()
        };
        let wtot: f64 = pe.sub[..nch].iter().map(|s| s.w).sum();
        let r = m.curve.radius(wtot);
        pe.sat = wtot > m.curve.kappa_cap() * (1.0 + 1e-12);
        let r2 = r * r;
        for s in pe.sub[..nch].iter_mut() {
            s.r2 = r2;
        }
        pe.r2max = if wtot > 0.0 { r2 } else { 0.0 };
        *out = pe;
    }

    #[inline]
    fn choose<I: Interact>(
        m: &Micro,
        pe: &PairEval,
        _dn2: f64,
        dp2: impl Fn() -> f64,
        rng: &mut TrialRng,
    ) -> Option<Sub> {
        if !I::fires(m, pe.r2max, dp2, rng) {
            return None;
        }
        if pe.n == 1 {
            return Some(pe.sub[0]);
        }
        let (w0, w1) = (pe.sub[0].w, pe.sub[1].w);
        if w1 <= 0.0 {
            return Some(pe.sub[0]);
        }
        if w0 <= 0.0 {
            return Some(pe.sub[1]);
        }
        Some(if unit01(rng) * (w0 + w1) < w0 {
            pe.sub[0]
        } else {
            pe.sub[1]
        })
    }
}

impl RadiusRule for Paper {
    const KIND: Calibration = Calibration::Paper;

    #[inline]
    fn eval_chan(m: &Micro, c: &Chan, e: Est, ystar: &[f64]) -> (f64, usize, usize, bool) {
        let (i, j) = (c.i, c.j);
        let (num, den, winner, loser) = match c.kind {
            ChanKind::Fixed {
                sk, winner, loser, ..
            } => (m.area * sk, m.v_paper * e.ci * e.cj, winner, loser),
            ChanKind::Ctrl { g, .. } => {
                let num = m.area * m.s * g * (ystar[i] * e.size - e.ci);
                let (w, l) = if num >= 0.0 { (i, j) } else { (j, i) };
                (num, m.v_paper * e.cj, w, l)
            }
        };
        if !(den > 0.0) {
            if num == 0.0 {
                return (0.0, winner, loser, true);
            }
            return (f64::MAX / 4.0, winner, loser, true);
        }
        ((num / den).abs(), winner, loser, false)
    }

    #[inline]
    fn finish_pair(m: &Micro, subs: [Sub; 2], nch: usize, out: &mut PairEval) {
        let mut pe = PairEval {
            n: nch as u8,
            sub: subs,
            ..PairEval::default()
        };
        let cap2 = m.r_cap * m.r_cap;
        for s in pe.sub[..nch].iter_mut() {
            let r2 = s.w / PI;
            s.r2 = if r2 > cap2 {
                pe.sat = true;
                cap2
            } else {
                r2
            };
            pe.r2max = pe.r2max.max(s.r2);
        }
        *out = pe;
    }

    #[inline]
    fn choose<I: Interact>(
        m: &Micro,
        pe: &PairEval,
        dn2: f64,
        dp2: impl Fn() -> f64,
        rng: &mut TrialRng,
    ) -> Option<Sub> {
        let n = pe.n as usize;
        let mut ok = [false; 2];
        let dp = if I::NEEDS_PREV { dp2() } else { 0.0 };
        for (o, sub) in ok.iter_mut().zip(&pe.sub[..n]) {
            *o = sub.w > 0.0 && dn2 < sub.r2 && I::passes(dp, sub.r2);
        }
        let k = ok[..n].iter().filter(|&&b| b).count();
        if k == 0 {
            return None;
        }
        if !I::after_qualifying(m, rng) {
            return None;
        }
        if k == 1 {
            return Some(if ok[0] { pe.sub[0] } else { pe.sub[1] });
        }
        let (w0, w1) = (pe.sub[0].w, pe.sub[1].w);
        Some(if unit01(rng) * (w0 + w1) < w0 {
            pe.sub[0]
        } else {
            pe.sub[1]
        })
    }
}

impl Micro {
    /// [`RadiusRule::eval_chan`] for the cell's calibration, chosen at run
    /// time (for the notes of a cell, outside the step loop).
    pub(super) fn eval_chan_any(
        &self,
        c: &Chan,
        e: Est,
        ystar: &[f64],
    ) -> (f64, usize, usize, bool) {
        match self.calibration {
            Calibration::Consistent | Calibration::SelfConsistent | Calibration::Simulated => {
                Consistent::eval_chan(self, c, e, ystar)
            }
            Calibration::Paper => Paper::eval_chan(self, c, e, ystar),
        }
    }

    /// Evaluate a task pair's channels; the `est` closure gives each
    /// channel's estimate. Returns false on a non-finite rate.
    #[inline]
    pub(super) fn eval_pair<C: RadiusRule>(
        &self,
        sl: &Slot,
        est: impl Fn(&Chan) -> Est,
        ystar: &[f64],
        out: &mut PairEval,
        counters: &mut MicroCounters,
    ) -> bool {
        let Some(subs) = self.eval_subs::<C>(sl, est, ystar, &mut counters.zero_estimate) else {
            return false;
        };
        C::finish_pair(self, subs, sl.nch, out);
        if out.sat {
            counters.saturated += 1;
        }
        true
    }

    /// The weights of a task pair's channels (`None` on a non-finite rate);
    /// `zero` counts the channels under the zero-estimate rule.
    #[inline]
    pub(super) fn eval_subs<C: RadiusRule>(
        &self,
        sl: &Slot,
        est: impl Fn(&Chan) -> Est,
        ystar: &[f64],
        zero: &mut u64,
    ) -> Option<[Sub; 2]> {
        let mut subs = [Sub::default(); 2];
        for (q, &ci) in sl.ch[..sl.nch].iter().enumerate() {
            let ch = &self.chans[ci];
            let (w, winner, loser, z) = C::eval_chan(self, ch, est(ch), ystar);
            if !w.is_finite() {
                return None;
            }
            if z {
                *zero += 1;
            }
            subs[q] = Sub {
                r2: 0.0,
                w,
                winner: winner as u8,
                loser: loser as u8,
            };
        }
        Some(subs)
    }

    /// Global estimation: evaluate every active task pair (dynamic ones every
    /// step, fixed ones when the counts changed).
    pub(super) fn eval_global<C: RadiusRule>(
        &self,
        sc: &mut MicroScratch,
        counts_changed: bool,
        window: usize,
    ) -> std::result::Result<(), StopReason> {
        let nf = self.n_total as f64;
        let MicroScratch {
            counts,
            ystar,
            evals,
            counters,
            ..
        } = sc;
        for (id, sl) in self.slots.iter().enumerate() {
            if counts[sl.p] < 1 || counts[sl.q] < 1 {
                evals[id].r2max = 0.0;
                continue;
            }
            if !(sl.dynamic || counts_changed || evals[id].n == 0) {
                // Unchanged since the last step: count its saturation again.
                if evals[id].sat {
                    counters.saturated += 1;
                }
                continue;
            }
            let est = |ch: &Chan| Est {
                yi: counts[ch.i] as f64 / nf,
                ci: counts[ch.i] as f64,
                cj: counts[ch.j] as f64,
                size: nf,
            };
            if !self.eval_pair::<C>(sl, est, ystar, &mut evals[id], counters) {
                return Err(StopReason::NonFinite);
            }
            if self.correction.is_some() {
                let was = evals[id].sat;
                self.correct(id, window, &mut evals[id]);
                match (was, evals[id].sat) {
                    (true, false) => counters.saturated -= 1,
                    (false, true) => counters.saturated += 1,
                    _ => {}
                }
            }
        }
        Ok(())
    }
}
