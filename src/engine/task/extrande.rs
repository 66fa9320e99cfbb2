//! Extrande thinning (MODEL.md §6.4) for the controlled networks, with
//! piecewise-constant bounds of the reference.

use super::rates::pick;
use super::{Control, Method, TaskSsa, Trial};
use crate::engine::StopReason;
use crate::rng::{exp1, unit01};
use std::sync::Arc;

/// Piecewise-constant bounds of Y* for Extrande ([`crate::model::ode::Trajectory::bound_pieces`]
/// on the simulation clock): piece `k` ends at `ends[k]` (the last at
/// infinity), with M lower and M upper bounds valid for every evaluation of
/// the reference in it.
#[derive(Debug)]
pub(super) struct ExtrandeTable {
    pub(super) ends: Vec<f64>,
    pub(super) lo: Vec<f64>,
    pub(super) hi: Vec<f64>,
}

impl ExtrandeTable {
    /// The table of `control` if it runs Extrande. With look-ahead `h`, the
    /// Lipschitz bound of §6.4 spreads `s Λ h` on each side of Y*; the pieces
    /// are as long as possible with bounds at most `s Λ h` wide (so at least as
    /// tight), and no shorter than `h / 16`.
    pub(super) fn of(ctl: &Control, s: f64) -> Option<Arc<ExtrandeTable>> {
        let Method::Extrande { h } = ctl.method else {
            return None;
        };
        let width = s * ctl.lambda * h;
        let p = ctl.reference.bound_pieces(width, s * h / 16.0);
        Some(Arc::new(ExtrandeTable {
            ends: p.ends.iter().map(|&t| t / s).collect(),
            lo: p.lo,
            hi: p.hi,
        }))
    }
}

impl TaskSsa {
    /// Extrande (§6.4) with the bounds of [`ExtrandeTable`]: a look-ahead
    /// window runs to the end of the current piece (or to the next candidate),
    /// with `B` from the piece's bounds of Y* and the current counts. One
    /// Exp(1) variate is spent across windows (`B w` of it per empty window,
    /// exact by memorylessness) and a fresh one is drawn after each candidate,
    /// so an empty window costs one evaluation of `B` and no draw.
    pub(super) fn run_extrande(&self, ctl: &Control, t: Trial<'_>) -> StopReason {
        let Trial {
            tau_end,
            watch,
            rng,
            rec,
            sc,
            st,
        } = t;
        let hint = &mut 0usize;
        let s = self.s;
        let m = self.m;
        let tab = self
            .feedback
            .as_ref()
            .and_then(|f| f.xtab.as_deref())
            .expect("Extrande has its table");
        let mut ystar = std::mem::take(&mut sc.ystar);
        // The piece holding st.t.
        let mut k = tab.ends.partition_point(|&e| e <= st.t);
        let mut e = exp1(rng);
        // B of the current piece and counts (NaN: to be evaluated).
        let mut b = f64::NAN;
        let reason = loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            let w_end = tab.ends[k].min(tau_end);
            if b.is_nan() {
                let (lo, hi) = (&tab.lo[k * m..(k + 1) * m], &tab.hi[k * m..(k + 1) * m]);
                b = self.bound_total(&st.n, lo, hi);
                if b.is_nan() {
                    // As a bound of 0: no candidate can be placed.
                    b = 0.0;
                }
            }
            let mass = b * (w_end - st.t);
            if !(b > 0.0) || !(e < mass) {
                // No candidate before the end of the window.
                if b > 0.0 {
                    e -= mass;
                }
                st.t = w_end;
                if tab.ends[k] <= tau_end {
                    k += 1;
                    b = f64::NAN;
                }
                continue;
            }
            let tn = (st.t + e / b).min(w_end);
            e = exp1(rng);
            rec.before(tn, &st.n);
            st.t = tn;
            ctl.reference.eval_hint(s * tn, &mut ystar, hint);
            let a0 = self.eval(&st.n, &ystar, None, sc);
            debug_assert!(
                a0 <= b * (1.0 + 1e-9) + 1e-12,
                "Extrande bound violated: a0 = {a0} > B = {b}"
            );
            let u = unit01(rng) * b;
            if u < a0 {
                let q = pick(&sc.cum, u);
                self.apply(st, sc.win[q], sc.lose[q]);
                // The counts (may) have changed.
                b = f64::NAN;
                if let Some(r) = watch.check(st.selections) {
                    break r;
                }
            } else {
                // Same counts, same piece: same B.
                st.thinned += 1;
            }
        };
        sc.ystar = ystar;
        reason
    }
}
