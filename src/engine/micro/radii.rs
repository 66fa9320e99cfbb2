//! Per-pair target rates and radii (MODEL.md §7.3): a channel's weight
//! from an estimate, and a task pair's radii under either calibration.

use super::scratch::MicroScratch;
use super::spec::Calibration;
use super::{Chan, ChanKind, Micro, MicroCounters, Slot};
use crate::engine::StopReason;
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

impl Micro {
    /// Evaluate one channel for the estimate `e` (see the module docs):
    /// (weight, winner, loser, zero-estimate rule used). Under `consistent`
    /// the weight is the per-pair target rate; under `paper` it is `|a_c|`.
    #[inline]
    pub(super) fn eval_chan(&self, c: &Chan, e: Est, ystar: &[f64]) -> (f64, usize, usize, bool) {
        let (i, j) = (c.i, c.j);
        match self.calibration {
            Calibration::Consistent => match c.kind {
                ChanKind::Fixed {
                    kappa,
                    winner,
                    loser,
                    ..
                } => (kappa, winner, loser, false),
                ChanKind::Ctrl { g } => {
                    if !(e.yi > 0.0) {
                        // Zero estimate: the cap, recruiting into task i.
                        return (self.curve.kappa_cap(), i, j, true);
                    }
                    let err = ystar[i] - e.yi;
                    let mag = self.s * g.abs() * err.abs() / (self.n_total as f64 * e.yi);
                    if g * err >= 0.0 {
                        (mag, i, j, false)
                    } else {
                        (mag, j, i, false)
                    }
                }
            },
            Calibration::Paper => {
                let (num, den, winner, loser) = match c.kind {
                    ChanKind::Fixed {
                        sk, winner, loser, ..
                    } => (self.area * sk, self.v_paper * e.ci * e.cj, winner, loser),
                    ChanKind::Ctrl { g } => {
                        let num = self.area * self.s * g * (ystar[i] * e.size - e.ci);
                        let (w, l) = if num >= 0.0 { (i, j) } else { (j, i) };
                        (num, self.v_paper * e.cj, w, l)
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
        }
    }

    /// Evaluate a task pair's channels; the `est` closure gives each
    /// channel's estimate. Returns false on a non-finite rate.
    #[inline]
    pub(super) fn eval_pair(
        &self,
        sl: &Slot,
        est: impl Fn(&Chan) -> Est,
        ystar: &[f64],
        out: &mut PairEval,
        counters: &mut MicroCounters,
    ) -> bool {
        let Some(subs) = self.eval_subs(sl, est, ystar, &mut counters.zero_estimate) else {
            return false;
        };
        self.finish_pair(subs, sl.nch, out);
        if out.sat {
            counters.saturated += 1;
        }
        true
    }

    /// The weights of a task pair's channels (`None` on a non-finite rate);
    /// `zero` counts the channels under the zero-estimate rule.
    #[inline]
    pub(super) fn eval_subs(
        &self,
        sl: &Slot,
        est: impl Fn(&Chan) -> Est,
        ystar: &[f64],
        zero: &mut u64,
    ) -> Option<[Sub; 2]> {
        let mut subs = [Sub::default(); 2];
        for (q, &ci) in sl.ch[..sl.nch].iter().enumerate() {
            let ch = &self.chans[ci];
            let (w, winner, loser, z) = self.eval_chan(ch, est(ch), ystar);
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

    /// The radii of a pair's channels from their weights (§7.3): one radius
    /// from the summed rate (consistent) or one per channel (paper), capped
    /// at `r_cap` with saturation counted.
    #[inline]
    pub(super) fn finish_pair(&self, subs: [Sub; 2], nch: usize, out: &mut PairEval) {
        let mut pe = PairEval {
            n: nch as u8,
            sub: subs,
            ..PairEval::default()
        };
        let cap2 = self.r_cap * self.r_cap;
        match self.calibration {
            Calibration::Consistent => {
                let wtot: f64 = pe.sub[..nch].iter().map(|s| s.w).sum();
                let r = self.curve.radius(wtot);
                pe.sat = wtot > self.curve.kappa_cap() * (1.0 + 1e-12);
                let r2 = r * r;
                for s in pe.sub[..nch].iter_mut() {
                    s.r2 = r2;
                }
                pe.r2max = if wtot > 0.0 { r2 } else { 0.0 };
            }
            Calibration::Paper => {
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
            }
        }
        *out = pe;
    }

    /// Global estimation: evaluate every active task pair (dynamic ones every
    /// step, fixed ones when the counts changed).
    pub(super) fn eval_global(
        &self,
        sc: &mut MicroScratch,
        counts_changed: bool,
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
            if !self.eval_pair(sl, est, ystar, &mut evals[id], counters) {
                return Err(StopReason::NonFinite);
            }
        }
        Ok(())
    }
}
