//! The general direct method (MODEL.md §4) and the paper's frozen-rate
//! approximation of the controlled network (§6.3).

use super::rates::pick;
use super::{not_finite, Control, TaskSsa, Trial};
use crate::engine::StopReason;
use crate::rng::{exp_rate, unit01};

impl TaskSsa {
    /// The direct method on every network: all propensities, their sums and
    /// the inversion at each event.
    pub(super) fn run_direct(&self, t: Trial<'_>) -> StopReason {
        let Trial {
            tau_end,
            watch,
            rng,
            rec,
            sc,
            st,
        } = t;
        let empty: [f64; 0] = [];
        loop {
            let a0 = self.eval(&st.n, &empty, None, (0.0, 0.0), sc);
            if !(a0 > 0.0 && a0 < f64::INFINITY) {
                if !(a0 <= 0.0) {
                    return StopReason::NonFinite;
                }
                rec.fill(&st.n);
                return StopReason::Absorbing;
            }
            let tn = st.t + exp_rate(rng, a0);
            if tn > tau_end {
                rec.fill(&st.n);
                return StopReason::TEnd;
            }
            rec.before(tn, &st.n);
            st.t = tn;
            let q = pick(&sc.cum, unit01(rng) * a0);
            self.apply(st, sc.win[q], sc.lose[q]);
            if let Some(r) = watch.check(st.selections) {
                return r;
            }
        }
    }

    /// The paper's approximation: the controlled rates with Y* frozen from
    /// one event to the next; `h` steps on while every rate is 0.
    pub(super) fn run_frozen(&self, ctl: &Control, h: f64, t: Trial<'_>) -> StopReason {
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
        let mut ystar = std::mem::take(&mut sc.ystar);
        let mut idle = 0u64;
        let reason = loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            ctl.reference.eval_hint(s * st.t, &mut ystar, hint);
            let a0 = self.eval(&st.n, &ystar, None, (s * st.t, s * st.t), sc);
            if !a0.is_finite() {
                break not_finite(a0);
            }
            if a0 <= 0.0 {
                // Every rate is 0 while Y* moves on: step ahead and re-evaluate
                // (the wall budget is read here too: no event may come).
                st.t = (st.t + h).min(tau_end);
                idle += 1;
                if let Some(r) = watch.wall(idle, crate::engine::Watch::SSA_WALL_EVERY) {
                    break r;
                }
                continue;
            }
            let tn = st.t + exp_rate(rng, a0);
            if tn > tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            rec.before(tn, &st.n);
            st.t = tn;
            let q = pick(&sc.cum, unit01(rng) * a0);
            self.apply(st, sc.win[q], sc.lose[q]);
            if let Some(r) = watch.check(st.selections) {
                break r;
            }
        };
        sc.ystar = ystar;
        reason
    }
}
