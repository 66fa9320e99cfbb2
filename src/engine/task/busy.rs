//! The pairwise SSA with active and busy sub-populations (MODEL.md §14.1),
//! the macro counterpart of exponential dwell times: task i holds `A_i`
//! active and `B_i` busy robots, `n_i = A_i + B_i`. A pairwise channel
//! "a j-robot becomes i" fires at `c A_i A_j` (c = s |K_ij| / N) and turns
//! the converted robot into a busy i-robot (`A_j -> B_i`); exploration
//! `A_j -> B_i` at `s m_ij A_j`; a busy robot is released (`B_i -> A_i`) at
//! `s / d` per robot (simulation clock). The floor acts on `n` as in the
//! other loops: `reject` selects and discards, `mask` gives a channel whose
//! losing task has `n <= 1` the rate 0.
//!
//! Direct method over every propensity (the channels, then one release per
//! task). Releases change no count: they are not events and do not count
//! against `max_events` (each follows one switch, so they are bounded).

use super::rates::pick;
use super::{Rate, TaskSsa, Trial};
use crate::engine::{Floor, StopReason};
use crate::rng::{exp_rate, unit01};

impl TaskSsa {
    /// One trial with busy robots released at `release` per busy robot
    /// (simulation clock); the busy counts go to the recorder's busy rows.
    pub(super) fn run_busy(&self, release: f64, t: Trial<'_>) -> StopReason {
        let Trial {
            tau_end,
            watch,
            rng,
            rec,
            sc,
            st,
        } = t;
        let m = self.m;
        let nc = self.chans.len();
        let mask = self.floor == Floor::Mask;
        let mut busy = std::mem::take(&mut sc.busy);
        busy.clear();
        busy.resize(m, 0);
        sc.cum.resize(nc + m, 0.0);
        let reason = loop {
            let mut acc = 0.0;
            for (q, ch) in self.chans.iter().enumerate() {
                let (a, loser) = match *ch {
                    Rate::Pair { c, winner, loser } => (
                        c * (st.n[winner] - busy[winner]) as f64
                            * (st.n[loser] - busy[loser]) as f64,
                        loser,
                    ),
                    Rate::Explore { c, loser, .. } => {
                        (c * (st.n[loser] - busy[loser]) as f64, loser)
                    }
                    _ => unreachable!(
                        "a network with dwell has fixed pairwise and exploration channels only"
                    ),
                };
                acc += if mask && st.n[loser] <= 1 { 0.0 } else { a };
                sc.cum[q] = acc;
            }
            for (i, &b) in busy.iter().enumerate() {
                acc += release * b as f64;
                sc.cum[nc + i] = acc;
            }
            let a0 = acc;
            if !(a0 > 0.0 && a0 < f64::INFINITY) {
                if !(a0 <= 0.0) {
                    break StopReason::NonFinite;
                }
                rec.fill_busy(&st.n, &busy);
                break StopReason::Absorbing;
            }
            let tn = st.t + exp_rate(rng, a0);
            if tn > tau_end {
                rec.fill_busy(&st.n, &busy);
                break StopReason::TEnd;
            }
            rec.before_busy(tn, &st.n, &busy);
            st.t = tn;
            let q = pick(&sc.cum[..nc + m], unit01(rng) * a0);
            if q >= nc {
                busy[q - nc] -= 1;
                continue;
            }
            let (win, lose) = match self.chans[q] {
                Rate::Pair { winner, loser, .. } | Rate::Explore { winner, loser, .. } => {
                    (winner, loser)
                }
                _ => unreachable!("checked above"),
            };
            let before = st.events;
            self.apply(st, win, lose);
            if st.events > before {
                busy[win] += 1;
            }
            if let Some(r) = watch.check(st.selections) {
                break r;
            }
        };
        sc.busy = busy;
        reason
    }
}
