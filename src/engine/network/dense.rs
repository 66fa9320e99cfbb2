//! The direct method for small networks (at most [`MAX_SPECIES`] species and
//! [`MAX_REACTIONS`] reactions): the counts in a fixed-size array, the
//! reactions padded to a multiple of 4 (rate 0, which adds exactly 0), each
//! propensity as its product of factors (plain products for the usual
//! shapes), all of them recomputed after a firing in a loop of fixed length,
//! the channel found by counting the cumulative sums at or below the target
//! (no branch per channel) and the net changes applied as whole rows; a
//! batch of trials runs in interleaved lanes.
//!
//! It is the general loop's arithmetic, operation for operation: the same
//! products in the same order, the same serial cumulative sums and the same
//! draws, so its trials are those of [`Network::simulate_general`] bit for
//! bit (a test runs both on several networks, floors and seeds, alone and
//! interleaved).
//!
//! On Example 1's chain (callgrind over 5,000 trials) an event takes about
//! 188 instructions, 55 of them the generator's two draws; the kernel is
//! bound by that count rather than by one trial's chain of dependent
//! operations. Measured and left out: converting each count to f64 once per
//! event rather than once per factor (3 instructions fewer per event, and
//! slower in each of three rounds of `benches/ssa.rs` run in turn, 1.10,
//! 1.19 and 0.87 against 1.17, 1.24 and 0.90 times rebop); 2 or 8 lanes
//! instead of 4 (100,000 trials: 0.64-0.70 and 0.67-0.70 s of user time
//! against 0.63-0.74 s, the same within the noise); counts padded to 8
//! species (slower); no count-limit check for networks that keep their
//! total (no faster).

use super::{combinations, Network, MAX_COUNT};
use crate::engine::{Budget, Floor, Outcome, Recorder, StopReason, Watch};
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
    floor: Floor,
    /// Every reaction is `rate n_p n_q` and no floor masks one: the
    /// propensities are one product each, without a case per reaction.
    all_pairs: bool,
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
            floor: net.floor,
            all_pairs: false,
        };
        for (r, re) in net.reactions.iter().enumerate() {
            d.rate[r] = re.rate;
            if re.reactants.len() > 3 {
                return None;
            }
            for (slot, &(q, k)) in re.reactants.iter().enumerate() {
                d.fac[r][slot] = (q as u8, k as u8);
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
                }
            }
        }
        // The padding up to a multiple of 4 reactions: rate 0, no reactant.
        for shape in &mut d.shape[nr..] {
            *shape = Shape::Zero;
        }
        // The padding is a product too: rate 0 times n_0 n_0 is 0.
        d.all_pairs = net.floor != Floor::Mask && d.shape[..nr].iter().all(|&s| s == Shape::Pair);
        Some(d)
    }

    /// Reaction `r`'s propensity at `n`: the general loop's product, its
    /// factors in the same order (the common shapes without a loop).
    #[inline(always)]
    pub(super) fn propensity<const S: usize>(&self, r: usize, n: &[i64; S]) -> f64 {
        let rate = self.rate[r];
        let [(p, kp), (q, kq), (w, kw)] = self.fac[r];
        let a = match self.shape[r] {
            Shape::Pair => self.pair(r, n),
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

    /// `rate n_p n_q` of reaction `r`, a plain pair (the padding too).
    #[inline(always)]
    fn pair<const S: usize>(&self, r: usize, n: &[i64; S]) -> f64 {
        let [(p, _), (q, _), _] = self.fac[r];
        self.pair_of(r, [usize::from(p), usize::from(q)], n)
    }

    /// [`Dense::pair`] with the species `[p, q]` given (those of
    /// [`Dense::pair_indices`] in the kernel's loop).
    #[inline(always)]
    fn pair_of<const S: usize>(&self, r: usize, [p, q]: [usize; 2], n: &[i64; S]) -> f64 {
        self.rate[r] * n[p] as f64 * n[q] as f64
    }

    /// The two species of each reaction's pair product ([`Dense::pair`]),
    /// reduced mod `S`: they are below `S`, so the reduction changes
    /// nothing, and it shows the compiler that they index the counts in
    /// bounds (no check per factor in the kernel's loop).
    #[inline(always)]
    fn pair_indices<const S: usize, const R: usize>(&self) -> [[usize; 2]; R] {
        std::array::from_fn(|r| {
            let [(p, _), (q, _), _] = self.fac[r];
            [usize::from(p) % S, usize::from(q) % S]
        })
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

    /// A trial of `S` species at time 0 on generator `rng`, recording into
    /// `rec` (reset here).
    #[inline(always)]
    fn lane<const S: usize, const R: usize>(
        &self,
        initial: &[i64],
        rng: TrialRng,
        rec: &mut Recorder,
        budget: Budget,
    ) -> Lane<S, R> {
        rec.reset();
        let mut n = [0i64; S];
        n.copy_from_slice(initial);
        let mut a = [0.0f64; R];
        for (r, ar) in a.iter_mut().enumerate() {
            *ar = self.propensity(r, &n);
        }
        Lane {
            rng,
            n,
            a,
            t: 0.0,
            events: 0,
            blocked: 0,
            selections: 0,
            t_first: None,
            next_rec: rec.next_time(),
            watch: budget.start(),
        }
    }

    /// One step of the direct method on lane `l`: `Some` once the trial
    /// has stopped. Every trial, alone or interleaved, runs these steps.
    #[inline(always)]
    fn step<const S: usize, const R: usize>(
        &self,
        ix: &[[usize; 2]; R],
        l: &mut Lane<S, R>,
        rec: &mut Recorder,
        t_end: f64,
    ) -> Option<StopReason> {
        let nr = self.nr;
        let mut cum = [0.0f64; R];
        let mut a0 = 0.0;
        // The padding adds 0 (exactly) and its sums equal the total.
        for (c, &ar) in cum.iter_mut().zip(&l.a) {
            a0 += ar;
            *c = a0;
        }
        if !positive_finite(a0) {
            if !(a0 <= 0.0) {
                return Some(StopReason::NonFinite);
            }
            rec.fill_fixed(&l.n);
            return Some(StopReason::Absorbing);
        }
        let tn = l.t + exp_rate(&mut l.rng, a0);
        if tn > t_end {
            rec.fill_fixed(&l.n);
            return Some(StopReason::TEnd);
        }
        if tn > l.next_rec {
            l.next_rec = rec.before_fixed(tn, &l.n);
        }
        l.t = tn;
        l.t_first.get_or_insert(tn);
        let target = unit01(&mut l.rng) * a0;
        // The first sum above the target: partition_point's answer, as the
        // sums do not decrease.
        let q = cum.iter().filter(|&&c| c <= target).count().min(nr - 1);
        if self.floor == Floor::Reject && self.would_empty(q, &l.n) {
            l.blocked += 1;
        } else {
            let row = &self.delta[q];
            let mut over = false;
            let mut next = l.n;
            for ((v, &ns), &ds) in next.iter_mut().zip(&l.n).zip(row) {
                *v = ns + ds;
                over |= *v > MAX_COUNT;
            }
            if over {
                return Some(StopReason::CountOverflow);
            }
            l.n = next;
            l.events += 1;
            // Every propensity, in a loop of fixed length (the processor
            // predicts it, where a loop over the ones the firing changed
            // ends at a different count after each channel).
            if self.all_pairs {
                for (r, ar) in l.a.iter_mut().enumerate() {
                    *ar = self.pair_of(r, ix[r], &l.n).max(0.0);
                }
            } else {
                for (r, ar) in l.a.iter_mut().enumerate() {
                    *ar = self.propensity(r, &l.n);
                }
            }
        }
        l.selections += 1;
        l.watch.check(l.selections)
    }

    /// One trial to simulation time `t_end`, for a network of `S` species
    /// and at most `R` reactions (a multiple of 4; the rest padding).
    pub(super) fn simulate<const S: usize, const R: usize>(
        &self,
        initial: &[i64],
        t_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
    ) -> Outcome {
        let ix = self.pair_indices::<S, R>();
        let mut l = self.lane::<S, R>(initial, rng.clone(), rec, budget);
        let stop = loop {
            if let Some(stop) = self.step(&ix, &mut l, rec, t_end) {
                break stop;
            }
        };
        let (o, after) = l.finish(stop);
        *rng = after;
        o
    }

    /// Trials of `S` species in `L` interleaved lanes, each in its own
    /// recorder of `recs` (at least `L`): a finished lane hands its outcome,
    /// generator and recorder to `done` and takes the next job. Each lane
    /// runs [`Dense::simulate`]'s steps on its own state, so its trial is the
    /// one run alone, bit for bit; the lanes' dependency chains overlap in
    /// the processor.
    #[inline(never)]
    pub(super) fn simulate_lanes<const S: usize, const R: usize, const L: usize>(
        &self,
        initial: &[i64],
        t_end: f64,
        budget: Budget,
        jobs: &mut dyn Iterator<Item = (usize, TrialRng)>,
        recs: &mut [Recorder],
        done: &mut dyn FnMut(usize, Outcome, TrialRng, &Recorder),
    ) {
        let recs = &mut recs[..L];
        let ix = self.pair_indices::<S, R>();
        let mut lanes: [Option<(usize, Lane<S, R>)>; L] = std::array::from_fn(|_| None);
        let mut active = 0usize;
        for (slot, rec) in lanes.iter_mut().zip(recs.iter_mut()) {
            *slot = jobs
                .next()
                .map(|(id, rng)| (id, self.lane::<S, R>(initial, rng, rec, budget)));
            active += slot.is_some() as usize;
        }
        while active > 0 {
            for (slot, rec) in lanes.iter_mut().zip(recs.iter_mut()) {
                let Some((id, l)) = slot else { continue };
                let Some(stop) = self.step(&ix, l, rec, t_end) else {
                    continue;
                };
                let id = *id;
                let (_, l) = slot.take().expect("a running lane");
                let (o, rng) = l.finish(stop);
                done(id, o, rng, rec);
                *slot = jobs
                    .next()
                    .map(|(id, rng)| (id, self.lane::<S, R>(initial, rng, rec, budget)));
                active -= slot.is_none() as usize;
            }
        }
    }
}

/// Whether `x` is positive and finite (`x > 0.0 && x < inf`): the bits of
/// such an f64 run from 1 to those of `f64::MAX`, so one integer comparison
/// tells. Written with floating-point comparisons, the compiler tested the
/// bits of the number's class in about two dozen instructions, at every
/// event of the kernel.
#[inline(always)]
fn positive_finite(x: f64) -> bool {
    x.to_bits().wrapping_sub(1) < f64::MAX.to_bits()
}

/// One trial in flight on the kernel.
#[derive(Clone)]
struct Lane<const S: usize, const R: usize> {
    rng: TrialRng,
    n: [i64; S],
    /// The propensities at `n` (the padding's 0).
    a: [f64; R],
    t: f64,
    events: u64,
    blocked: u64,
    selections: u64,
    t_first: Option<f64>,
    next_rec: f64,
    watch: Watch,
}

impl<const S: usize, const R: usize> Lane<S, R> {
    /// The outcome of the stopped trial, and its generator.
    fn finish(self, stop: StopReason) -> (Outcome, TrialRng) {
        (
            Outcome {
                events: self.events,
                blocked_events: self.blocked,
                thinned: 0,
                stop,
                t_extinct: None,
                extinct_task: None,
                time_at_one: Vec::new(),
                final_state: self.n.to_vec(),
                t_first_event: self.t_first,
                counters: Vec::new(),
                detail: None,
            },
            self.rng,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::positive_finite;

    /// The one comparison is the two of floating point, at the edges (zeros,
    /// subnormals, the largest, infinities, NaNs) and at 10^6 random bit
    /// patterns.
    #[test]
    fn positive_finite_is_the_floating_point_test() {
        let plain = |x: f64| x > 0.0 && x < f64::INFINITY;
        let edges = [
            0.0,
            -0.0,
            f64::from_bits(1),
            -f64::from_bits(1),
            f64::MIN_POSITIVE,
            f64::MAX,
            -f64::MAX,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            -f64::NAN,
            f64::from_bits(0x7ff0_0000_0000_0001),
            1.0,
            -1.0,
        ];
        for x in edges {
            assert_eq!(positive_finite(x), plain(x), "{x:e} ({:#x})", x.to_bits());
        }
        let mut bits = 0x9e37_79b9_7f4a_7c15u64;
        for _ in 0..1_000_000 {
            // A 64-bit xorshift: patterns over the whole range, NaNs and
            // subnormals included.
            bits ^= bits << 13;
            bits ^= bits >> 7;
            bits ^= bits << 17;
            let x = f64::from_bits(bits);
            assert_eq!(positive_finite(x), plain(x), "{:#x}", bits);
        }
    }
}
