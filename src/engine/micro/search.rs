//! The pair search of a step under global and local estimation (MODEL.md
//! §7.2, §7.4): which pairs are evaluated and tested with the rule.
//!
//! Where local estimation's time goes (Example 1 under feedback at
//! N = 1,000 and the paper's density, R = 5, `micro.interactions = false`,
//! one perf profile of 4 trials of 4,000 steps on a loaded machine): about
//! 130 ns per robot-step, of which 26 moving, 37 the neighbourhoods and 62
//! [`Micro::search_local`], against about 32 ns for a whole step under
//! global estimation. Running the weights' pass twice added 0.2-0.3 s to a
//! run of 0.84-1.03 s, so that pass is about a quarter of the whole; the
//! rest of `search_local` is the pair search within the bound, which is the
//! cap radius whenever one robot's estimate saturates its channel.
//! Measured and left out (best 3 of 5 to 9 interleaved rounds of two such
//! trials, wall time unless said):
//! * the weights kept per (channel, neighbourhood size, count) within a
//!   step, evaluated once each: 0.69-0.69 s against 0.69-0.72 s, no faster;
//! * the weights evaluated for every robot and task and kept by selects,
//!   so that whether a robot senses a rare task is not a branch: slower,
//!   0.78-0.89 s against 0.72-0.76 s (twice the divisions);
//! * the (robot, task) pairs to evaluate gathered first without that
//!   branch, then evaluated in the same order: slower, 0.70-0.78 s against
//!   0.66-0.68 s of user time;
//! * the partners gathered in blocks of 8 (or 4) robots per row, those
//!   past the row's end masked, so that the row's loop is not left at a
//!   count of its own: slower, 0.74-0.76 s (0.68 s) against 0.66-0.67 s of
//!   user time. Callgrind's model counted a third fewer mispredicted
//!   branches and an eighth more instructions; the processor's predictor
//!   does better than that model on the rows' loops.

use super::radii::{Est, PairEval, RadiusRule, Sub};
use super::rules::Interact;
use super::scratch::{MicroScratch, RobotW};
use super::spec::{Calibration, Estimator};
use super::{Chan, Micro, NO_SLOT};
use crate::engine::StopReason;
use crate::rng::TrialRng;

/// Local estimation, per task pair and step: some robot senses a robot of
/// the other task ([`MicroScratch`]'s `slot_flag`).
pub(super) const SLOT_ACTIVE: u8 = 1;
/// Local estimation, per task pair and step: its target exceeded the cap.
pub(super) const SLOT_SAT: u8 = 2;

impl Micro {
    /// Global estimation: search every active task pair from its less
    /// numerous task over a stencil sized for the pair's radius. The layout
    /// is by the positions at the start of the step, so the stencil covers
    /// `r + v dt` around the current position.
    pub(super) fn search_global<C: RadiusRule, I: Interact>(
        &self,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
    ) {
        let nc = self.nx * self.ny;
        let MicroScratch {
            pos,
            vel,
            prev,
            task,
            start,
            counts,
            evals,
            fire,
            counters,
            ..
        } = sc;
        let (pos, vel, prev, task) = (&pos[..], &vel[..], &prev[..], &task[..]);
        let start = &start[..self.n_bins() + 1];
        let mut inside = 0u64;
        for (id, sl) in self.slots.iter().enumerate() {
            let pe = evals[id];
            if !(pe.r2max > 0.0) {
                continue;
            }
            let (from, to) = if counts[sl.p] <= counts[sl.q] {
                (sl.p, sl.q)
            } else {
                (sl.q, sl.p)
            };
            let r2 = pe.r2max;
            let reach = r2.sqrt() + self.margin;
            let a0 = start[from * nc] as usize;
            let a1 = start[(from + 1) * nc] as usize;
            let to_base = to * nc;
            for a in a0..a1 {
                let all = self.near(start, pos, to_base, a, reach, |b, dn2| {
                    if dn2 < r2 {
                        inside += 1;
                        self.meet::<C, I>(&pe, a, b, dn2, (pos, vel, prev, task), rng, fire);
                    }
                    Ok(())
                });
                debug_assert!(all.is_ok(), "the global search never stops early");
            }
        }
        counters.pairs_inside += inside;
    }

    /// Local estimation. Three passes over the (task, cell) layout that
    /// global estimation uses:
    /// 1. every robot counts its neighbourhood (the robots within R, over a
    ///    stencil of reach `R + v dt`), and the candidates (pairs within the
    ///    cap and sensing radii) are counted;
    /// 2. each robot's estimate gives the weights of the channels it sets
    ///    (`regulated`, `other`), for every task it senses; per channel the
    ///    largest weight bounds the task pair's radius and decides its
    ///    saturation (under `mean`, each robot's own estimate);
    /// 3. every task pair is searched like under global estimation (from its
    ///    less numerous task, over a stencil of the bound's reach), and each
    ///    pair within the bound is evaluated with the two robots' weights
    ///    (or the mean of their estimates).
    ///
    /// The pairs meet in the order of global estimation's search and draw
    /// the same random numbers, so with R beyond the arena's diagonal (every
    /// estimate is `n / N`) the trial is that of global estimation. That
    /// holds for a robot that counts itself, without memory or
    /// communication: `exclude_self` makes the estimates `(n_i - [i = own]) /
    /// (N - 1)`, which differ by robot, and the averaging of communication
    /// can change their last bit.
    pub(super) fn search_local<C: RadiusRule, I: Interact>(
        &self,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
    ) -> std::result::Result<(), StopReason> {
        let m = self.m;
        let n = self.n_total;
        let (nx, ny) = (self.nx, self.ny);
        let nc = nx * ny;
        let rs2 = self.r_sense * self.r_sense;
        let cap2 = self.r_cap * self.r_cap;
        let ncand = self.neighbourhoods(sc);
        let smooth = self.smooths();
        if smooth {
            self.smooth_estimates(sc);
        }
        let MicroScratch {
            pos,
            vel,
            prev,
            task,
            start,
            counts,
            ystar,
            evals,
            fire,
            est_cnt,
            est_size,
            est_y,
            rw,
            chan_wmax,
            slot_flag,
            counters,
            near_buf,
            ..
        } = sc;
        let (pos, vel, prev, task) = (&pos[..n], &vel[..n], &prev[..n], &task[..n]);
        let start = &start[..self.n_bins() + 1];
        let est_cnt = &mut est_cnt[..n * m];
        let est_size = &mut est_size[..n];
        // 1. Neighbourhoods (the counts within R of every robot; see
        // `neighbours`).
        counters.candidates += ncand;
        let est_y = &est_y[..if smooth { n * m } else { 0 }];
        let est_of = |r: usize, ch: &Chan| -> Est {
            let size = est_size[r] as f64;
            if smooth {
                // Memory or communication (§14.3): the robot's estimate,
                // in counts of its neighbourhood's size.
                let (yi, yj) = (est_y[r * m + ch.i], est_y[r * m + ch.j]);
                return Est {
                    yi,
                    ci: yi * size,
                    cj: yj * size,
                    size,
                };
            }
            let ci = est_cnt[r * m + ch.i] as f64;
            Est {
                yi: if size > 0.0 { ci / size } else { 0.0 },
                ci,
                cj: est_cnt[r * m + ch.j] as f64,
                size,
            }
        };
        // 2. Channel weights from the robots' estimates, for the tasks each
        // robot senses (the others cannot meet it: r_cap <= R), and their
        // maxima per channel.
        let per_robot = self.estimator != Estimator::Mean;
        let chan_wmax = &mut chan_wmax[..self.chans.len()];
        let slot_flag = &mut slot_flag[..self.slots.len()];
        chan_wmax.iter_mut().for_each(|w| *w = 0.0);
        slot_flag.iter_mut().for_each(|f| *f = 0);
        let rw = &mut rw[..n * m];
        for a in 0..n {
            let t = task[a] as usize;
            for u in 0..m {
                // No stale weight survives (a pair reads only the weights of
                // robots that sense each other).
                rw[a * m + u] = RobotW::default();
                if u == t || est_cnt[a * m + u] == 0 {
                    continue;
                }
                let sid = self.slot_of[t * m + u];
                if sid == NO_SLOT {
                    continue;
                }
                slot_flag[sid as usize] |= SLOT_ACTIVE;
                if per_robot {
                    // Robot a (task t) sets the channel (t, u) (regulated) or
                    // (u, t) (other): rw[a * m + u].
                    let q = match self.estimator {
                        Estimator::Regulated => t * m + u,
                        _ => u * m + t,
                    };
                    let c = self.chan_of[q];
                    if c == NO_SLOT {
                        continue;
                    }
                    let ch = &self.chans[c as usize];
                    let (w, winner, loser, zero) = C::eval_chan(self, ch, est_of(a, ch), ystar);
                    if !w.is_finite() {
                        return Err(StopReason::NonFinite);
                    }
                    if zero {
                        counters.zero_estimate += 1;
                    }
                    let wm = &mut chan_wmax[c as usize];
                    *wm = wm.max(w);
                    rw[a * m + u] = RobotW {
                        w,
                        winner: winner as u8,
                        loser: loser as u8,
                    };
                } else {
                    // Mean: the robot's own estimate for both channels (for
                    // the saturation of the task pair only).
                    for q in [t * m + u, u * m + t] {
                        let c = self.chan_of[q];
                        if c == NO_SLOT {
                            continue;
                        }
                        let ch = &self.chans[c as usize];
                        let (w, ..) = C::eval_chan(self, ch, est_of(a, ch), ystar);
                        if !w.is_finite() {
                            return Err(StopReason::NonFinite);
                        }
                        let wm = &mut chan_wmax[c as usize];
                        *wm = wm.max(w);
                    }
                }
            }
        }
        // The bound of each sensed task pair: its channels at their largest
        // weights (the global evaluation when every estimate is n / N).
        for (id, sl) in self.slots.iter().enumerate() {
            if slot_flag[id] & SLOT_ACTIVE == 0 {
                evals[id] = PairEval::default();
                continue;
            }
            let mut subs = [Sub::default(); 2];
            for (k, &c) in sl.ch[..sl.nch].iter().enumerate() {
                subs[k].w = chan_wmax[c];
            }
            C::finish_pair(self, subs, sl.nch, &mut evals[id]);
            if evals[id].sat {
                slot_flag[id] |= SLOT_SAT;
            }
        }
        // 3. The pair search of global estimation, with per-pair radii.
        let mut inside = 0u64;
        for (id, sl) in self.slots.iter().enumerate() {
            if slot_flag[id] & SLOT_ACTIVE == 0 {
                continue;
            }
            // Per robot, the bound is exact (the radius grows with the
            // weights); under `mean` the pairs within the cap are evaluated.
            let rb2 = if per_robot { evals[id].r2max } else { cap2 };
            if !(rb2 > 0.0) {
                continue;
            }
            let (from, to) = if counts[sl.p] <= counts[sl.q] {
                (sl.p, sl.q)
            } else {
                (sl.q, sl.p)
            };
            let reach = rb2.sqrt() + self.margin;
            let a0 = start[from * nc] as usize;
            let a1 = start[(from + 1) * nc] as usize;
            let to_base = to * nc;
            for a in a0..a1 {
                // The robots within the bound, and sensed (r_cap may exceed
                // R by rounding), in the search's order: gathered without
                // a branch per robot (about a quarter pass, which no
                // predictor guesses), then evaluated one by one.
                let mut k = 0;
                let all = self.near(start, pos, to_base, a, reach, |b, dn2| {
                    near_buf[k] = (b as u32, dn2);
                    k += (dn2 < rb2 && dn2 <= rs2) as usize;
                    Ok(())
                });
                debug_assert!(all.is_ok(), "the gathering never stops early");
                for &(b, dn2) in &near_buf[..k] {
                    let b = b as usize;
                    // The pair's evaluation, made only past the quick test
                    // (`finish_pair` writes all of it).
                    let pe = if per_robot {
                        // Channel (ta, tb) comes from a's weights under
                        // `regulated` and from b's under `other`; (tb, ta)
                        // the other way round.
                        let (ta, tb) = (from, to);
                        let mut subs = [Sub::default(); 2];
                        for (k, &ci) in sl.ch[..sl.nch].iter().enumerate() {
                            let ch = &self.chans[ci];
                            let from_a = (ch.i == ta) == (self.estimator == Estimator::Regulated);
                            let w = if from_a {
                                rw[a * m + tb]
                            } else {
                                rw[b * m + ta]
                            };
                            subs[k] = Sub {
                                r2: 0.0,
                                w: w.w,
                                winner: w.winner,
                                loser: w.loser,
                            };
                        }
                        if C::KIND == Calibration::Consistent {
                            // Quick test in rate space, without the
                            // inversion: the pair is outside its radius
                            // when the curve's rate at d_now is above
                            // the summed target. The relative margin
                            // keeps the test conservative, so the pairs
                            // within are exactly those of `dn2 < r^2`.
                            let ktot = subs[0].w + subs[1].w;
                            if !(ktot > 0.0) {
                                continue;
                            }
                            // The table's floor first (no root): the
                            // pairs it rejects, the exact rate rejects too.
                            let above = ktot * (1.0 + 1e-9);
                            if ktot < self.curve.kappa_cap()
                                && (self.curve.rate_floor_sq(dn2) > above
                                    || self.curve.rate(dn2.sqrt()) > above)
                            {
                                continue;
                            }
                        }
                        let mut pe = PairEval::default();
                        C::finish_pair(self, subs, sl.nch, &mut pe);
                        pe
                    } else {
                        let est = |ch: &Chan| {
                            let (e1, e2) = (est_of(a, ch), est_of(b, ch));
                            Est {
                                yi: 0.5 * (e1.yi + e2.yi),
                                ci: 0.5 * (e1.ci + e2.ci),
                                cj: 0.5 * (e1.cj + e2.cj),
                                size: 0.5 * (e1.size + e2.size),
                            }
                        };
                        let Some(subs) =
                            self.eval_subs::<C>(sl, est, ystar, &mut counters.zero_estimate)
                        else {
                            return Err(StopReason::NonFinite);
                        };
                        let mut pe = PairEval::default();
                        C::finish_pair(self, subs, sl.nch, &mut pe);
                        pe
                    };
                    if pe.sat {
                        slot_flag[id] |= SLOT_SAT;
                    }
                    if dn2 < pe.r2max {
                        inside += 1;
                        self.meet::<C, I>(&pe, a, b, dn2, (pos, vel, prev, task), rng, fire);
                    }
                }
            }
        }
        counters.pairs_inside += inside;
        counters.saturated += slot_flag.iter().filter(|&&f| f & SLOT_SAT != 0).count() as u64;
        Ok(())
    }
}
