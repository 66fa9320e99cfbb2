//! Interaction rules (MODEL.md §7.2): whether a pair within its radius
//! fires (crossing, proximity, doi) and which channel it fires.

use super::radii::{PairEval, Sub};
use super::spec::{Calibration, Interaction};
use super::Micro;
use crate::rng::{unit01, TrialRng};

/// One firing pair: robot `loser` (task `lt`) is to become `wt`, met robot
/// `other` (task `wt`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Fire {
    pub(super) loser: u32,
    pub(super) other: u32,
    pub(super) lt: u8,
    pub(super) wt: u8,
}

impl Micro {
    /// Robots `a` and `b` within the pair's radius (`dn2`, the squared
    /// distance now): the interaction rule decides, and a switch is queued in
    /// `fire` (the robot of the losing task becomes the winning task).
    #[inline(always)]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    pub(super) fn meet(
        &self,
        pe: &PairEval,
        a: usize,
        b: usize,
        dn2: f64,
        (pos, vel, prev, task): (&[[f64; 2]], &[[f32; 2]], &[[f64; 2]], &[u8]),
        rng: &mut TrialRng,
        fire: &mut Vec<Fire>,
    ) {
        let dp2 = || {
            let pb = self.prev_of(b, pos, vel, prev);
            let pa = self.prev_of(a, pos, vel, prev);
            let (ex, ey) = (pb[0] - pa[0], pb[1] - pa[1]);
            ex * ex + ey * ey
        };
        if let Some(s) = self.rule(pe, dn2, dp2, rng) {
            let (loser, other) = if task[a] == s.loser { (a, b) } else { (b, a) };
            fire.push(Fire {
                loser: loser as u32,
                other: other as u32,
                lt: s.loser,
                wt: s.winner,
            });
        }
    }

    /// Apply the interaction rule to a pair at `d_now^2 = dn2` (the caller
    /// has checked `dn2 < r2max`); `dp2` gives `d_prev^2`. Returns the chosen
    /// sub-channel.
    #[inline]
    pub(super) fn rule(
        &self,
        pe: &PairEval,
        dn2: f64,
        dp2: impl Fn() -> f64,
        rng: &mut TrialRng,
    ) -> Option<Sub> {
        let n = pe.n as usize;
        match self.calibration {
            Calibration::Consistent => {
                let r2 = pe.r2max;
                let fires = match self.interaction {
                    Interaction::Crossing => dp2() >= r2,
                    Interaction::Proximity => true,
                    Interaction::Doi => unit01(rng) < self.p_doi,
                };
                if !fires {
                    return None;
                }
                if n == 1 {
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
            Calibration::Paper => {
                let mut ok = [false; 2];
                let dp = if self.interaction == Interaction::Crossing {
                    dp2()
                } else {
                    0.0
                };
                for (o, sub) in ok.iter_mut().zip(&pe.sub[..n]) {
                    *o = sub.w > 0.0
                        && dn2 < sub.r2
                        && (self.interaction != Interaction::Crossing || dp >= sub.r2);
                }
                let k = ok[..n].iter().filter(|&&b| b).count();
                if k == 0 {
                    return None;
                }
                if self.interaction == Interaction::Doi && !(unit01(rng) < self.p_doi) {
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
    }
}
