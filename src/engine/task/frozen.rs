//! The frozen-rate controlled pairwise network (the paper's approximation,
//! MODEL.md §6.4) on fixed-size kernels for up to 4 tasks: [`TaskSsa::run_frozen`]
//! with the counts, the reference and the channels in fixed-size arrays (no
//! bounds checks, the channel loop unrolled), and the same reference
//! evaluations, propensities, cumulative sums, draws and recorder calls, bit
//! for bit. Measured as `ensemble sweep sweeps/ssa1c.toml --set
//! control.method=frozen --replicates 20000 --threads 1`: 95-102 ns per event
//! against 124-128 ns on the loop over `Rate`s (the trials' `wall_s`).
//!
//! The same arrangement of Extrande's loop by channel
//! ([`TaskSsa::run_extrande_pair`]) was measured and left out: 104-111 ns per
//! fired event against 108-110, within the noise. Interleaving four
//! controlled trials, as the open-loop network does, took 7% longer. That
//! loop is bound by its random branches (an empty window, a thinned or fired
//! candidate, the sign of `N Y*_i - n_i` settled by the bounds or not), not
//! by bounds checks or by one trial's chain of dependent operations. Tried
//! again once the loop settled its candidates by finer bounds of `N Y*`
//! (fixed-size arrays, the bounds recomputed at every candidate, the
//! generator in a local copy): 20,000 trials of `sweeps/ssa1c.toml` took
//! 0.97-1.08 s against 0.92-0.96 s on the loop (best 3 of 9 interleaved
//! rounds), and it was left out again. A third time, leaner (the bounds
//! into cumulative sums with a leading 0, so that a slot's bottom is a
//! load, and the cap as a plain comparison), on a 2-vCPU AMD EPYC: the
//! same tables bit for bit and 12% fewer instructions by callgrind (644
//! against 734 million for 2,000 trials of `sweeps/ssa1c.toml`, the tables
//! included), yet 93-96 ns per fired event against 85-86 on the loop (the
//! trials' `wall_s`, 20,000 trials, four interleaved rounds); with only B
//! from fixed-size arrays (the loop otherwise as it is), 102-112 against
//! 90-105, slower still. Writing the
//! output rows between two events as one block of fixed size, their end
//! found from the grid's spacing (no branch on their number): with blocks
//! of 8 rows, 86-95 ns per fired event on this loop against 97-101, but
//! 9.8-12.1 us per paper-size open-loop trial (`sweeps/ssa1.toml --set
//! ssa.floor=off`) against 9.3-10.0; with blocks of 4, within the noise on
//! both (97.7 against 97.2 ns best; 8.72 against 8.67 us best). Left out.

use super::pair::pair_kernel;
use super::{dwell_moved, not_finite, Control, TaskSsa};
use crate::engine::{Floor, StopReason};
use crate::rng::{exp1, unit01};

/// The channels of a controlled pairwise network under the frozen-rate
/// method in fixed-size arrays, in channel order: a controlled entry (`ctrl`)
/// is row `a`, column `b`, signed gain `g`, `gn` and cap `cn` of
/// [`super::Rate::Ctrl`]; a fixed one is winner `a`, loser `b` and constant
/// `gn`.
struct FrozenK<const M: usize, const C: usize> {
    ctrl: [bool; C],
    a: [usize; C],
    b: [usize; C],
    g: [f64; C],
    gn: [f64; C],
    cn: [f64; C],
    floor_on: bool,
}

impl<const M: usize, const C: usize> FrozenK<M, C> {
    /// The kernel's constants, if every channel is pairwise (fixed or
    /// controlled by the paper's or the saturated law); `chans` holds `C`
    /// (the dispatch matched them).
    fn new(chans: &[super::Rate], floor: Floor) -> Option<Self> {
        use super::Rate;
        let mut k = FrozenK {
            ctrl: [false; C],
            a: [0; C],
            b: [0; C],
            g: [0.0; C],
            gn: [0.0; C],
            cn: [0.0; C],
            floor_on: floor != Floor::Off,
        };
        for (q, ch) in chans.iter().enumerate() {
            match *ch {
                Rate::Pair { c, winner, loser } => {
                    (k.a[q], k.b[q], k.gn[q]) = (winner % M, loser % M, c);
                }
                Rate::Ctrl { i, j, g, gn, cn } => {
                    (k.ctrl[q], k.a[q], k.b[q]) = (true, i % M, j % M);
                    (k.g[q], k.gn[q], k.cn[q]) = (g, gn, cn);
                }
                _ => return None,
            }
        }
        Some(k)
    }

    /// [`TaskSsa::eval`] with `Y*` frozen at `ystar`: the propensities of
    /// [`TaskSsa::rate`] (under the mask floor, `MASK`, 0 where the loser is
    /// at count 1), their directions, and the same cumulative sums.
    #[inline(always)]
    fn eval<const MASK: bool>(
        &self,
        n: &[f64; M],
        ystar: &[f64; M],
        nf: f64,
        cum: &mut [f64; C],
        dir: &mut [(usize, usize); C],
    ) -> f64 {
        for q in 0..C {
            let (i, j) = (self.a[q], self.b[q]);
            let (a, w, l) = if !self.ctrl[q] {
                (self.gn[q] * (n[i] * n[j]), i, j)
            } else if n[i] < 1.0 {
                (0.0, i, j)
            } else {
                let ni = n[i];
                let d = nf * ystar[i] - ni;
                let mag = d.abs();
                let r = if self.cn[q].is_finite() {
                    (self.gn[q] * mag).min(self.cn[q] * ni)
                } else {
                    self.gn[q] * mag
                };
                let a = r * n[j];
                if self.g[q] * d >= 0.0 {
                    (a, i, j)
                } else {
                    (a, j, i)
                }
            };
            cum[q] = if MASK && n[l] <= 1.0 { 0.0 } else { a };
            dir[q] = (w, l);
        }
        super::rates::prefix_sums(cum)
    }
}

impl TaskSsa {
    /// [`TaskSsa::run_frozen`] on a fixed-size kernel for up to 4 tasks: the
    /// same reference evaluations, propensities, draws and recorder calls,
    /// bit for bit; a shape without one runs [`TaskSsa::run_frozen`].
    pub(super) fn run_frozen_fast(&self, ctl: &Control, h: f64, t: super::Trial<'_>) -> StopReason {
        let mask = self.floor == Floor::Mask;
        let mut t = t;
        pair_kernel!(self.m, self.chans.len(), mask, |M, C, MASK| {
            FrozenK::<M, C>::new(&self.chans, self.floor)
                .map(|kk| self.run_frozen_k::<M, C, MASK>(&kk, ctl, h, t.reborrow()))
        })
        .flatten()
        .unwrap_or_else(|| self.run_frozen(ctl, h, t))
    }

    /// Whether [`TaskSsa::run_frozen_fast`] has a kernel for this network.
    #[cfg(test)]
    pub(super) fn frozen_kernel_fits(&self) -> bool {
        pair_kernel!(self.m, self.chans.len(), false, |M, C, _MASK| {
            FrozenK::<M, C>::new(&self.chans, self.floor).is_some()
        })
        .unwrap_or(false)
    }

    #[inline(never)]
    fn run_frozen_k<const M: usize, const C: usize, const MASK: bool>(
        &self,
        kk: &FrozenK<M, C>,
        ctl: &Control,
        h: f64,
        t: super::Trial<'_>,
    ) -> StopReason {
        let super::Trial {
            tau_end,
            watch,
            rng: rng_out,
            rec,
            st,
            ..
        } = t;
        let s = self.s;
        let nf = self.n_total as f64;
        let mut rng = rng_out.clone();
        let [mut n, mut at_one, mut enter] = st.fixed::<M>();
        let mut extinct = st.t_extinct.zip(st.extinct_task);
        let (mut tt, mut selections, mut events, mut blocked) =
            (st.t, st.selections, st.events, st.blocked);
        let mut t_first = st.t_first;
        let mut hint = 0usize;
        let mut ystar = [0.0f64; M];
        let mut cum = [0.0f64; C];
        let mut dir = [(0usize, 0usize); C];
        let mut next_rec = rec.next_time();
        let mut idle = 0u64;
        let counts = |n: &[f64; M]| n.map(|v| v as i64);
        let reason = loop {
            if tt >= tau_end {
                rec.fill_fixed(&counts(&n));
                break StopReason::TEnd;
            }
            ctl.reference.eval_hint(s * tt, &mut ystar, &mut hint);
            let a0 = kk.eval::<MASK>(&n, &ystar, nf, &mut cum, &mut dir);
            if !a0.is_finite() {
                // Only an overflow gets here (no formula law on this path).
                break not_finite(a0);
            }
            if a0 <= 0.0 {
                // Every rate is 0 while Y* moves on: step ahead and re-evaluate
                // (the wall budget is read here too: no event may come).
                tt = (tt + h).min(tau_end);
                idle += 1;
                if let Some(r) = watch.wall(idle, crate::engine::Watch::SSA_WALL_EVERY) {
                    break r;
                }
                continue;
            }
            let tn = tt + exp1(&mut rng) / a0;
            if tn > tau_end {
                rec.fill_fixed(&counts(&n));
                break StopReason::TEnd;
            }
            if next_rec < tn {
                next_rec = rec.before_fixed(tn, &counts(&n));
            }
            tt = tn;
            let target = unit01(&mut rng) * a0;
            let mut q = 0usize;
            for &c in &cum[..C - 1] {
                q += (c <= target) as usize;
            }
            let (win, lose) = dir[q % C];
            // `apply`.
            selections += 1;
            t_first.get_or_insert(tt);
            let (ow, ol) = (n[win], n[lose]);
            if (ol <= 1.0 && kk.floor_on) || ol <= 0.0 {
                blocked += 1;
            } else {
                dwell_moved(&mut at_one, &mut enter, tt, win, lose, ow, ol);
                n[lose] = ol - 1.0;
                n[win] = ow + 1.0;
                events += 1;
                if ol == 1.0 && extinct.is_none() {
                    extinct = Some((tt, lose));
                }
            }
            if let Some(r) = watch.check(selections) {
                break r;
            }
        };
        st.set_fixed(&n, &at_one, &enter);
        (st.t, st.selections, st.events, st.blocked) = (tt, selections, events, blocked);
        st.t_first = t_first;
        (st.t_extinct, st.extinct_task) = extinct.unzip();
        *rng_out = rng;
        reason
    }
}
