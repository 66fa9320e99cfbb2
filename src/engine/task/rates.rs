//! Propensities: one channel's rate and direction, the cumulative sums
//! and their inversion, and Extrande's bound of the total.

use super::{Rate, Scratch, TaskSsa};
use crate::engine::Floor;

impl TaskSsa {
    /// The propensity of one channel and its direction (winner, loser) at
    /// state `n` (and reference `ystar` for controlled channels); `bounds`
    /// replaces `|N Y*_i - n_i|` by its maximum over `[lo, hi]` (Extrande).
    /// `t` is the reference time, or with `bounds` the window `[ta, tb]` of
    /// reference time (read by formula laws only).
    #[inline(always)]
    pub(super) fn rate(
        &self,
        ch: &Rate,
        n: &[i64],
        ystar: &[f64],
        bounds: Option<(&[f64], &[f64])>,
        t: (f64, f64),
    ) -> (f64, usize, usize) {
        let nf = self.n_total as f64;
        match *ch {
            Rate::Pair { c, winner, loser } => (c * (n[winner] * n[loser]) as f64, winner, loser),
            Rate::Explore { c, winner, loser } => (c * n[loser] as f64, winner, loser),
            Rate::Ctrl { i, j, g, gn, cn } => {
                if n[i] < 1 {
                    (0.0, i, j)
                } else {
                    let ni = n[i] as f64;
                    let (mag, d) = match bounds {
                        None => {
                            let d = nf * ystar[i] - ni;
                            (d.abs(), d)
                        }
                        Some((lo, hi)) => {
                            ((nf * lo[i] - ni).abs().max((nf * hi[i] - ni).abs()), 0.0)
                        }
                    };
                    // The paper's law (cn infinite) keeps the plain product.
                    let r = if cn.is_finite() {
                        (gn * mag).min(cn * ni)
                    } else {
                        gn * mag
                    };
                    let a = r * n[j] as f64;
                    if g * d >= 0.0 {
                        (a, i, j)
                    } else {
                        (a, j, i)
                    }
                }
            }
            Rate::CtrlExpr { i, j, g } => {
                let nn = (n[i] * n[j]) as f64;
                if nn == 0.0 {
                    return (0.0, i, j);
                }
                let law = self
                    .feedback
                    .as_ref()
                    .and_then(|f| f.control.formula.as_deref())
                    .expect("a formula entry has its law");
                let x = crate::model::law::State::Counts(n);
                let scale = self.s * nn / nf;
                let rate_bound = self.feedback.as_ref().and_then(|f| f.control.rate_bound);
                match bounds {
                    None => {
                        let k = law.k(t.0, (i, j), g, x, nf, ystar);
                        if rate_bound.is_some_and(|rb| k.abs() > rb) {
                            // The user's bound did not hold: -inf makes a0
                            // -inf, which the loops end as `rate_bound`.
                            return (f64::NEG_INFINITY, i, j);
                        }
                        // A K that is not finite makes a0 NaN or infinite: the
                        // loops end the trial as non_finite.
                        if k >= 0.0 {
                            (scale * k, i, j)
                        } else if k < 0.0 {
                            (scale * -k, j, i)
                        } else {
                            (f64::NAN, i, j)
                        }
                    }
                    Some((lo, hi)) => {
                        let mag = law
                            .k_range(t, (i, j), g, x, nf, lo, hi)
                            .filter(|r| r.is_bounded())
                            .map(|r| r.mag())
                            .or(rate_bound)
                            .unwrap_or(f64::INFINITY);
                        (scale * mag, i, j)
                    }
                }
            }
            Rate::Triad { i, l, w } => {
                let tr = self.triad();
                let row = &tr.weights[w..w + self.m];
                let mut acc = 0.0;
                if tr.with_replacement {
                    for (jj, &wt) in row.iter().enumerate() {
                        acc += wt * n[jj] as f64;
                    }
                } else {
                    for (jj, &wt) in row.iter().enumerate() {
                        let nj = n[jj] - (jj == i) as i64 - (jj == l) as i64;
                        acc += wt * nj.max(0) as f64;
                    }
                }
                ((n[i] * n[l]) as f64 * acc * tr.norm, i, l)
            }
            Rate::TriadCtrl { i, l } => (self.triad_ctrl(i, l, n, ystar, bounds), i, l),
        }
    }

    /// The total rate a0 at the initial state (with Y*(0) for controlled
    /// channels), per unit of simulation time: the event rate a trial starts
    /// with, for the up-front estimate of its work.
    pub fn initial_rate(&self) -> f64 {
        let nc = self.chans.len();
        let mut sc = Scratch {
            cum: vec![0.0; nc],
            win: vec![0; nc],
            lose: vec![0; nc],
            ..Scratch::default()
        };
        let mut ystar = vec![0.0; self.m];
        if let Some(ctl) = self.feedback.as_ref().map(|f| &f.control) {
            ctl.reference.eval_hint(0.0, &mut ystar, &mut 0);
        }
        self.eval(&self.initial, &ystar, None, (0.0, 0.0), &mut sc)
    }

    /// Propensities at state `n` (and reference `ystar` for controlled
    /// channels) into cumulative sums; returns a0. `bound` replaces
    /// `|N Y*_i - n_i|` by its maximum over `[lo, hi]` (Extrande).
    #[inline]
    pub(super) fn eval(
        &self,
        n: &[i64],
        ystar: &[f64],
        bounds: Option<(&[f64], &[f64])>,
        t: (f64, f64),
        sc: &mut Scratch,
    ) -> f64 {
        let mask = self.floor == Floor::Mask && bounds.is_none();
        for (((ch, cum), win), lose) in self
            .chans
            .iter()
            .zip(sc.cum.iter_mut())
            .zip(sc.win.iter_mut())
            .zip(sc.lose.iter_mut())
        {
            let (a, w, l) = self.rate(ch, n, ystar, bounds, t);
            // Mask floor: a channel whose loser has count 1 cannot fire.
            *cum = if mask && n[l] <= 1 { 0.0 } else { a };
            *win = w;
            *lose = l;
        }
        prefix_sums(&mut sc.cum[..self.chans.len()])
    }

    /// Extrande's bound `B`: the total of the propensities with
    /// `|N Y*_i - n_i|` at its maximum over `[lo, hi]` (a formula law: its
    /// range over the reference-time window `win` and the box).
    #[inline]
    pub(super) fn bound_total(&self, n: &[i64], lo: &[f64], hi: &[f64], win: (f64, f64)) -> f64 {
        let mut b = 0.0;
        for ch in &self.chans {
            b += self.rate(ch, n, lo, Some((lo, hi)), win).0;
        }
        b
    }
}

/// Propensities into cumulative sums, in place; returns the total a0. The sums
/// run in blocks of 4 channels: serially within a block, and each block is
/// offset by the total of the blocks before it. Up to 4 channels this is the
/// plain serial sum; beyond, the chain of dependent additions is shorter (for
/// 8 channels, 4 instead of 7). The sums are non-decreasing, as inversion
/// needs. Every engine of this module sums this way, so that the fast
/// pairwise path and the general path agree bit for bit.
#[inline(always)]
pub(super) fn prefix_sums(cum: &mut [f64]) -> f64 {
    let mut off = 0.0;
    for (b, blk) in cum.chunks_mut(4).enumerate() {
        for k in 1..blk.len() {
            blk[k] += blk[k - 1];
        }
        if b > 0 {
            for v in blk.iter_mut() {
                *v += off;
            }
        }
        off = blk[blk.len() - 1];
    }
    off
}

/// The smallest index with cumulative sum > target (inversion, §4 step 3).
#[inline]
pub(super) fn pick(cum: &[f64], target: f64) -> usize {
    let mut q = 0;
    while q + 1 < cum.len() && cum[q] <= target {
        q += 1;
    }
    q
}
