//! The direct method for small networks (at most [`MAX_SPECIES`] species and
//! [`MAX_REACTIONS`] reactions): the counts in a fixed-size array, each
//! reaction's propensity as three factors (absent ones 1, which multiplies
//! exactly), only the propensities whose counts changed recomputed, the
//! channel found by counting the cumulative sums at or below the target (no
//! branch per channel) and the net changes applied as whole rows.
//!
//! It is the general loop's arithmetic, operation for operation: the same
//! products in the same order, the same serial cumulative sums and the same
//! draws, so its trials are those of [`Network::simulate_general`] bit for
//! bit (a test runs both on several networks, floors and seeds).

use super::{combinations, Network, MAX_COUNT};
use crate::engine::{Budget, Floor, Outcome, Recorder, StopReason};
use crate::rng::{exp_rate, unit01, TrialRng};

/// Most species of a network the kernel takes.
pub const MAX_SPECIES: usize = 8;
/// Most reactions of a network the kernel takes.
pub const MAX_REACTIONS: usize = 16;

/// The form of a propensity's product.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shape {
    /// No reactant: the rate.
    Zero,
    /// One reactant of stoichiometry 1: `rate n_p`.
    One,
    /// Two reactants of stoichiometry 1: `rate n_p n_q`.
    Pair,
    /// Anything else: the factors `C(n, k)` one by one.
    General,
}

/// A small network in plain arrays.
#[derive(Debug, Clone)]
pub(super) struct Dense {
    nr: usize,
    rate: [f64; MAX_REACTIONS],
    /// Each reaction's reactants, (species, stoichiometry), in the general
    /// loop's order; stoichiometry 0 is an absent factor.
    fac: [[(u8, u8); 3]; MAX_REACTIONS],
    /// The form of each reaction's product.
    shape: [Shape; MAX_REACTIONS],
    /// Net change of every species (constant species 0).
    delta: [[i64; MAX_SPECIES]; MAX_REACTIONS],
    /// Per reaction, the species it takes robots from (a bit each).
    loses: [u16; MAX_REACTIONS],
    /// Per reaction, the reactions whose propensity its firing can change
    /// (a bit each).
    redo: [u16; MAX_REACTIONS],
    floor: Floor,
}

impl Dense {
    /// The kernel's form of `net`, if it is small enough.
    pub(super) fn new(net: &Network) -> Option<Dense> {
        let (ns, nr) = (net.species.len(), net.reactions.len());
        if ns > MAX_SPECIES || nr > MAX_REACTIONS || nr == 0 {
            return None;
        }
        let mut d = Dense {
            nr,
            rate: [0.0; MAX_REACTIONS],
            fac: [[(0, 0); 3]; MAX_REACTIONS],
            shape: [Shape::General; MAX_REACTIONS],
            delta: [[0; MAX_SPECIES]; MAX_REACTIONS],
            loses: [0; MAX_REACTIONS],
            redo: [0; MAX_REACTIONS],
            floor: net.floor,
        };
        // Which reactions read each species: their reactants, and under the
        // mask floor the species they would empty.
        let mut reads = [0u16; MAX_SPECIES];
        for (r, re) in net.reactions.iter().enumerate() {
            d.rate[r] = re.rate;
            if re.reactants.len() > 3 {
                return None;
            }
            for (slot, &(q, k)) in re.reactants.iter().enumerate() {
                d.fac[r][slot] = (q as u8, k as u8);
                reads[q] |= 1 << r;
            }
            // C(n, 1) = n: a product of stoichiometries 1 is a plain product.
            d.shape[r] = match re.reactants.as_slice() {
                [] => Shape::Zero,
                [(_, 1)] => Shape::One,
                [(_, 1), (_, 1)] => Shape::Pair,
                _ => Shape::General,
            };
            for &(q, dq) in &re.delta {
                d.delta[r][q] = dq;
                if dq < 0 {
                    d.loses[r] |= 1 << q;
                    if net.floor == Floor::Mask {
                        reads[q] |= 1 << r;
                    }
                }
            }
        }
        for (redo, row) in d.redo.iter_mut().zip(&d.delta).take(nr) {
            for (&dq, &rq) in row.iter().zip(&reads).take(ns) {
                if dq != 0 {
                    *redo |= rq;
                }
            }
        }
        Some(d)
    }

    /// Reaction `r`'s propensity at `n`: the general loop's product, its
    /// factors in the same order (the common shapes without a loop).
    #[inline(always)]
    pub(super) fn propensity<const S: usize>(&self, r: usize, n: &[i64; S]) -> f64 {
        let rate = self.rate[r];
        let [(p, kp), (q, kq), (w, kw)] = self.fac[r];
        let a = match self.shape[r] {
            Shape::Pair => rate * n[p as usize] as f64 * n[q as usize] as f64,
            Shape::One => rate * n[p as usize] as f64,
            Shape::Zero => rate,
            Shape::General => {
                let mut a = rate;
                for (x, k) in [(p, kp), (q, kq), (w, kw)] {
                    if k > 0 {
                        a *= combinations(n[x as usize], u32::from(k));
                    }
                }
                a
            }
        };
        let mut a = a.max(0.0);
        if self.floor == Floor::Mask && self.would_empty(r, n) {
            a = 0.0;
        }
        a
    }

    /// Whether firing `r` would empty a species it takes from.
    #[inline(always)]
    fn would_empty<const S: usize>(&self, r: usize, n: &[i64; S]) -> bool {
        let mut any = false;
        for (q, (&nq, &dq)) in n.iter().zip(&self.delta[r]).enumerate() {
            any |= (self.loses[r] >> q) & 1 == 1 && nq + dq <= 0;
        }
        any
    }

    /// One trial to simulation time `t_end`, for a network of `S` species.
    pub(super) fn simulate<const S: usize>(
        &self,
        initial: &[i64],
        t_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
    ) -> Outcome {
        rec.reset();
        let nr = self.nr;
        let mut n = [0i64; S];
        n.copy_from_slice(initial);
        let mut a = [0.0f64; MAX_REACTIONS];
        for (r, ar) in a.iter_mut().enumerate().take(nr) {
            *ar = self.propensity(r, &n);
        }
        let mut cum = [0.0f64; MAX_REACTIONS];
        let mut t = 0.0;
        let (mut events, mut blocked, mut selections) = (0u64, 0u64, 0u64);
        let watch = budget.start();
        let mut t_first = None;
        let mut next_rec = rec.next_time();
        let stop = loop {
            let mut a0 = 0.0;
            for (c, &ar) in cum[..nr].iter_mut().zip(&a[..nr]) {
                a0 += ar;
                *c = a0;
            }
            if !(a0 > 0.0) || a0 == f64::INFINITY {
                if !(a0 <= 0.0) {
                    break StopReason::NonFinite;
                }
                rec.fill_fixed(&n);
                break StopReason::Absorbing;
            }
            let tn = t + exp_rate(rng, a0);
            if tn > t_end {
                rec.fill_fixed(&n);
                break StopReason::TEnd;
            }
            if tn > next_rec {
                next_rec = rec.before_fixed(tn, &n);
            }
            t = tn;
            t_first.get_or_insert(t);
            let target = unit01(rng) * a0;
            // The first sum above the target: partition_point's answer, as
            // the sums do not decrease.
            let q = cum[..nr]
                .iter()
                .filter(|&&c| c <= target)
                .count()
                .min(nr - 1);
            if self.floor == Floor::Reject && self.would_empty(q, &n) {
                blocked += 1;
            } else {
                let row = &self.delta[q];
                let mut over = false;
                let mut next = n;
                for ((v, &ns), &ds) in next.iter_mut().zip(&n).zip(row) {
                    *v = ns + ds;
                    over |= *v > MAX_COUNT;
                }
                if over {
                    break StopReason::CountOverflow;
                }
                n = next;
                events += 1;
                let mut redo = self.redo[q];
                while redo != 0 {
                    let r = redo.trailing_zeros() as usize;
                    redo &= redo - 1;
                    a[r] = self.propensity(r, &n);
                }
            }
            selections += 1;
            if let Some(r) = watch.check(selections) {
                break r;
            }
        };
        Outcome {
            events,
            blocked_events: blocked,
            thinned: 0,
            stop,
            t_extinct: None,
            extinct_task: None,
            time_at_one: Vec::new(),
            final_state: n.to_vec(),
            t_first_event: t_first,
            counters: Vec::new(),
            detail: None,
        }
    }
}
