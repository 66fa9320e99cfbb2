//! The open-loop pairwise network on its fast paths: fixed-size kernels
//! for up to 4 tasks, one trial at a time or interleaved in lanes.

use super::rates::prefix_sums;
use super::{dwell_moved, Batch, State, TaskSsa, Trial};
use crate::engine::{Budget, Floor, Recorder, StopReason, Watch};
use crate::rng::{exp_rate, unit01, TrialRng};

/// The shapes with a fixed-size kernel, dispatched in one place:
/// `pair_kernel!(m, c, mask, |M, C, MASK| body)` is `Some(body)` with the
/// constants `M` (tasks), `C` (channels) and `MASK` (mask floor) of the
/// kernel for `(m, c, mask)`, and `None` for a shape without one (more than
/// 4 tasks, or more channels than task pairs).
macro_rules! pair_kernel {
    ($m:expr, $c:expr, $mask:expr, |$M:ident, $C:ident, $MASK:ident| $body:expr) => {
        pair_kernel!(@arms ($m, $c, $mask) ($M, $C, $MASK) $body;
            2: [1, 2], 3: [1, 2, 3, 4, 5, 6], 4: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12])
    };
    (@arms ($m:expr, $c:expr, $mask:expr) ($M:ident, $C:ident, $MASK:ident) $body:expr;
        $($mm:literal: [$($cc:literal),*]),*) => {
        match ($m, $c, $mask) {
            $($(
                ($mm, $cc, false) => Some({
                    const $M: usize = $mm;
                    const $C: usize = $cc;
                    const $MASK: bool = false;
                    $body
                }),
                ($mm, $cc, true) => Some({
                    const $M: usize = $mm;
                    const $C: usize = $cc;
                    const $MASK: bool = true;
                    $body
                }),
            )*)*
            _ => None,
        }
    };
}
pub(super) use pair_kernel;

/// Open-loop pairwise channels (every channel `Rate::Pair`), in channel
/// order: per-pair constant, winner and loser.
#[derive(Debug, Clone)]
pub(super) struct PairTable {
    pub(super) c: Vec<f64>,
    pub(super) win: Vec<usize>,
    pub(super) lose: Vec<usize>,
}

impl TaskSsa {
    /// The open-loop pairwise network on the fast path: [`TaskSsa::run_pair_k`]
    /// for up to 4 tasks, else the general path (same law, same draws).
    pub(super) fn run_pair(&self, tab: &PairTable, t: Trial<'_>) -> StopReason {
        let mask = self.floor == Floor::Mask;
        let mut t = t;
        pair_kernel!(self.m, tab.c.len(), mask, |M, C, MASK| {
            self.run_pair_k::<M, C, MASK>(tab, t.reborrow())
        })
        .unwrap_or_else(|| self.run_direct(t))
    }

    /// The direct method (§4) for `M` tasks and `C` pairwise channels in
    /// fixed-size arrays. The same draws, propensities, cumulative sums and
    /// inversion as [`TaskSsa::run_direct`] with [`TaskSsa::eval`], bit for
    /// bit, arranged for a short dependency chain from one event to the next
    /// (a single trial is bound by that chain, not by the work):
    ///
    /// * the counts are `f64` in registers (exact: the product of two counts
    ///   rounds once, as the `i64` product converted to `f64` does) and move
    ///   by a row of a table of per-channel changes;
    /// * the channel is predicted from the previous event's cumulative sums
    ///   (the counts moved by one robot, so the prediction is almost always
    ///   right) and the counts are moved by the predicted channel at once; the
    ///   true channel (the number of cumulative sums `<= target`) is computed
    ///   from the current sums as always, and a wrong prediction is undone and
    ///   redone ([`redo_pair`]). The processor then speculates through the
    ///   check instead of waiting for the sums, and the trajectory is that of
    ///   the true channel;
    /// * the generator is a local copy (its state stays in registers);
    /// * recording, time at count 1 and extinction of an event are settled
    ///   one event later, from its time, channel and pre-event counts: their
    ///   branches then depend on values known early, and a mispredicted one
    ///   does not hold up the chain. The recorder calls and the dwell sums are
    ///   those of the general path, in the same order.
    #[inline(never)]
    pub(super) fn run_pair_k<const M: usize, const C: usize, const MASK: bool>(
        &self,
        tab: &PairTable,
        t: Trial<'_>,
    ) -> StopReason {
        let Trial {
            tau_end,
            watch,
            rng: rng_out,
            rec,
            st,
            ..
        } = t;
        let k = PairK::<M, C>::new(tab, self.floor != Floor::Off);
        // A local lane: its state stays in registers.
        let mut lane = Lane::<M, C>::new::<MASK>(&k, st, rng_out.clone(), rec.next_time(), watch);
        let reason = loop {
            if let Some(r) = lane.step::<MASK>(&k, rec, tau_end) {
                break r;
            }
        };
        *rng_out = lane.store(st);
        reason
    }

    /// Trials of the open-loop pairwise network interleaved on one thread:
    /// `L` lanes, each a trial of [`TaskSsa::run_pair_k`] with its own
    /// generator and recorder, stepped in turn. Each lane's trajectory is
    /// that of the trial run alone, bit for bit; the lanes' dependency chains
    /// overlap in the processor, so the thread fires more events per second.
    /// A finished lane is handed to `done` and takes the next job.
    #[inline(never)]
    pub(super) fn run_pair_lanes<
        const M: usize,
        const C: usize,
        const MASK: bool,
        const L: usize,
    >(
        &self,
        tab: &PairTable,
        tau_end: f64,
        budget: Budget,
        batch: Batch<'_>,
    ) {
        let Batch { jobs, recs, done } = batch;
        let k = PairK::<M, C>::new(tab, self.floor != Floor::Off);
        let recs = &mut recs[..L];
        let mut lanes: [Option<(usize, Lane<M, C>)>; L] = std::array::from_fn(|_| None);
        let mut active = 0usize;
        let launch = |job: Option<(usize, TrialRng)>, rec: &mut Recorder| {
            job.map(|(id, rng)| {
                rec.reset();
                let st = self.fresh_state();
                (
                    id,
                    Lane::<M, C>::new::<MASK>(&k, &st, rng, rec.next_time(), budget.start()),
                )
            })
        };
        for (slot, rec) in lanes.iter_mut().zip(recs.iter_mut()) {
            *slot = launch(jobs.next(), rec);
            active += slot.is_some() as usize;
        }
        while active > 0 {
            for (slot, rec) in lanes.iter_mut().zip(recs.iter_mut()) {
                let Some((id, lane)) = slot else { continue };
                let Some(stop) = lane.step_lean::<MASK>(&k, rec, tau_end) else {
                    continue;
                };
                let id = *id;
                let mut st = self.fresh_state();
                let rng = lane.store(&mut st);
                done(id, self.outcome(st, stop, tau_end), rng, rec);
                *slot = launch(jobs.next(), rec);
                active -= slot.is_none() as usize;
            }
        }
    }
}

/// The constants of [`TaskSsa::run_pair_k`] in fixed-size arrays: per-pair
/// constants, winners, losers, and each channel's change of the counts.
struct PairK<const M: usize, const C: usize> {
    c: [f64; C],
    win: [usize; C],
    lose: [usize; C],
    del: [[f64; M]; C],
    floor_on: bool,
}

impl<const M: usize, const C: usize> PairK<M, C> {
    #[inline(always)]
    fn new(tab: &PairTable, floor_on: bool) -> Self {
        let mut k = PairK {
            c: [0.0; C],
            win: [0; C],
            lose: [0; C],
            del: [[0.0; M]; C],
            floor_on,
        };
        for q in 0..C {
            k.c[q] = tab.c[q];
            // In range (checked in `new`); `% M` lets the compiler drop the
            // bounds checks below.
            k.win[q] = tab.win[q] % M;
            k.lose[q] = tab.lose[q] % M;
            k.del[q][k.win[q]] += 1.0;
            k.del[q][k.lose[q]] -= 1.0;
        }
        k
    }
}

/// One trial of [`TaskSsa::run_pair_k`] in flight: the counts as `f64`, its
/// generator, its counters and the last selected event not yet settled.
#[derive(Clone)]
struct Lane<const M: usize, const C: usize> {
    rng: TrialRng,
    n: [f64; M],
    at_one: [f64; M],
    enter: [f64; M],
    t: f64,
    selections: u64,
    events: u64,
    blocked: u64,
    t_first: Option<f64>,
    extinct: Option<(f64, usize)>,
    next_rec: f64,
    /// The last selected event not yet settled: time, pre-event counts,
    /// channel, and whether it fired (none yet: time -inf, nothing fired).
    prev_t: f64,
    prev_pre: [f64; M],
    prev_q: usize,
    prev_fired: bool,
    /// The cumulative sums of the previous event, the predictor.
    pcum: [f64; C],
    pa0: f64,
    /// The trial's budgets.
    watch: Watch,
}

impl<const M: usize, const C: usize> Lane<M, C> {
    #[inline(always)]
    fn new<const MASK: bool>(
        k: &PairK<M, C>,
        st: &State,
        rng: TrialRng,
        next_rec: f64,
        watch: Watch,
    ) -> Self {
        let [n, at_one, enter] = st.fixed::<M>();
        let mut pcum = [0.0f64; C];
        let pa0 = pair_props::<M, C, MASK>(&n, &k.c, &k.win, &k.lose, &mut pcum);
        Lane {
            rng,
            n,
            at_one,
            enter,
            t: st.t,
            selections: st.selections,
            events: st.events,
            blocked: st.blocked,
            t_first: st.t_first,
            extinct: st.t_extinct.zip(st.extinct_task),
            next_rec,
            prev_t: f64::NEG_INFINITY,
            prev_pre: n,
            prev_q: 0,
            prev_fired: false,
            pcum,
            pa0,
            watch,
        }
    }

    /// Write the lane back into `st`; returns its generator.
    #[inline(always)]
    fn store(&self, st: &mut State) -> TrialRng {
        st.set_fixed(&self.n, &self.at_one, &self.enter);
        st.t = self.t;
        st.selections = self.selections;
        st.events = self.events;
        st.blocked = self.blocked;
        st.t_first = self.t_first;
        (st.t_extinct, st.extinct_task) = self.extinct.unzip();
        self.rng.clone()
    }

    #[inline(always)]
    fn counts(n: &[f64; M]) -> [i64; M] {
        n.map(|v| v as i64)
    }

    /// Settle the previous event: record the rows before it, and its changes
    /// at count 1 (and 0).
    #[inline(always)]
    fn settle(&mut self, k: &PairK<M, C>, rec: &mut Recorder) {
        if self.next_rec < self.prev_t {
            self.next_rec = rec.before_fixed(self.prev_t, &Self::counts(&self.prev_pre));
        }
        if self.prev_fired {
            let (w, l) = (k.win[self.prev_q % C], k.lose[self.prev_q % C]);
            let (ow, ol) = (self.prev_pre[w], self.prev_pre[l]);
            dwell_moved(&mut self.at_one, &mut self.enter, self.prev_t, w, l, ow, ol);
            if ol == 1.0 && self.extinct.is_none() {
                self.extinct = Some((self.prev_t, l));
            }
        }
    }

    /// [`Lane::step`] without the channel prediction and the deferred
    /// settling: the same draws, arithmetic and recorder calls, each event
    /// settled at once. A lane interleaved with others is bound by the work
    /// per event, not by the chain from one event to the next, so the
    /// shortest sequence of instructions wins there.
    #[inline(always)]
    fn step_lean<const MASK: bool>(
        &mut self,
        k: &PairK<M, C>,
        rec: &mut Recorder,
        tau_end: f64,
    ) -> Option<StopReason> {
        let mut cum = [0.0f64; C];
        let a0 = pair_props::<M, C, MASK>(&self.n, &k.c, &k.win, &k.lose, &mut cum);
        if !(a0 > 0.0) {
            if !(a0 <= 0.0) {
                return Some(StopReason::NonFinite);
            }
            rec.fill_fixed(&Self::counts(&self.n));
            return Some(StopReason::Absorbing);
        }
        let tn = self.t + exp_rate(&mut self.rng, a0);
        if tn > tau_end {
            rec.fill_fixed(&Self::counts(&self.n));
            return Some(StopReason::TEnd);
        }
        let q = channel(&cum, unit01(&mut self.rng) * a0);
        if self.next_rec < tn {
            self.next_rec = rec.before_fixed(tn, &Self::counts(&self.n));
        }
        self.t = tn;
        if self.selections == 0 {
            self.t_first = Some(tn);
        }
        self.selections += 1;
        let (w, l) = (k.win[q], k.lose[q]);
        let (ow, ol) = (self.n[w], self.n[l]);
        if ol <= 2.0 || ow <= 1.0 {
            // Near the floor or at count 1: the full rules of `apply`.
            self.settle_edge(k, q, ow, ol);
        } else {
            for (v, d) in self.n.iter_mut().zip(&k.del[q]) {
                *v += d;
            }
            self.events += 1;
        }
        self.over_budget()
    }

    /// The trial's budgets after its selections so far.
    #[inline(always)]
    fn over_budget(&self) -> Option<StopReason> {
        self.watch.check(self.selections)
    }

    /// Channel `q` of [`Lane::step_lean`] at `self.t` when a count involved
    /// is at most 2: the floor, the dwell at count 1 and the first extinction.
    #[cold]
    #[inline(never)]
    fn settle_edge(&mut self, k: &PairK<M, C>, q: usize, ow: f64, ol: f64) {
        let (w, l) = (k.win[q], k.lose[q]);
        if ol <= 1.0 && (k.floor_on || ol <= 0.0) {
            self.blocked += 1;
            return;
        }
        dwell_moved(&mut self.at_one, &mut self.enter, self.t, w, l, ow, ol);
        if ol == 1.0 && self.extinct.is_none() {
            self.extinct = Some((self.t, l));
        }
        for (v, d) in self.n.iter_mut().zip(&k.del[q]) {
            *v += d;
        }
        self.events += 1;
    }

    /// One selected event (or the end of the trial, with its reason).
    #[inline(always)]
    fn step<const MASK: bool>(
        &mut self,
        k: &PairK<M, C>,
        rec: &mut Recorder,
        tau_end: f64,
    ) -> Option<StopReason> {
        let mut cum = [0.0f64; C];
        let a0 = pair_props::<M, C, MASK>(&self.n, &k.c, &k.win, &k.lose, &mut cum);
        if !(a0 > 0.0) {
            self.settle(k, rec);
            if !(a0 <= 0.0) {
                return Some(StopReason::NonFinite);
            }
            rec.fill_fixed(&Self::counts(&self.n));
            return Some(StopReason::Absorbing);
        }
        let tn = self.t + exp_rate(&mut self.rng, a0);
        if tn > tau_end {
            self.settle(k, rec);
            rec.fill_fixed(&Self::counts(&self.n));
            return Some(StopReason::TEnd);
        }
        let u = unit01(&mut self.rng);
        // The true channel.
        let q = channel(&cum, u * a0);
        // Its prediction, from the previous sums.
        let qp = channel(&self.pcum, u * self.pa0);
        self.pcum = cum;
        self.pa0 = a0;
        let pre = self.n;
        self.selections += 1;
        if self.t_first.is_none() {
            self.t_first = Some(tn);
        }
        // Apply the predicted channel under the floor (see `apply`).
        let ol = self.n[k.lose[qp]];
        let mut fired = !(ol <= 1.0 && (k.floor_on || ol <= 0.0));
        if fired {
            for (v, d) in self.n.iter_mut().zip(&k.del[qp]) {
                *v += d;
            }
            self.events += 1;
        } else {
            self.blocked += 1;
        }
        if q != qp {
            let f = redo_pair(&mut self.n, &pre, &k.del, &k.lose, q % C, k.floor_on);
            (self.events, self.blocked) = (
                self.events + f as u64 - fired as u64,
                self.blocked + fired as u64 - f as u64,
            );
            fired = f;
        }
        // The previous event, now that the counts after it are `pre`.
        self.settle(k, rec);
        (self.prev_t, self.prev_pre, self.prev_q, self.prev_fired) = (tn, pre, q, fired);
        self.t = tn;
        let stop = self.over_budget();
        if stop.is_some() {
            self.settle(k, rec);
        }
        stop
    }
}

/// The channel of `target` in the cumulative sums `cum` (non-decreasing):
/// the smallest q with `cum[q] > target`, or the last, counted branch-free as
/// the number of `cum[k] <= target` for k < C - 1 (reduced mod C, which is a
/// no-op that lets the compiler drop bounds checks on its uses).
#[inline(always)]
pub(super) fn channel<const C: usize>(cum: &[f64; C], target: f64) -> usize {
    let mut q = 0usize;
    for &v in &cum[..C - 1] {
        q += (v <= target) as usize;
    }
    q % C
}

/// The propensities `c_q n_w n_l` of [`TaskSsa::run_pair_k`] (`n_l` taken as
/// 0 at count 1 under the mask floor), as cumulative sums; returns a0.
#[inline(always)]
pub(super) fn pair_props<const M: usize, const C: usize, const MASK: bool>(
    n: &[f64; M],
    c: &[f64; C],
    win: &[usize; C],
    lose: &[usize; C],
    cum: &mut [f64; C],
) -> f64 {
    for q in 0..C {
        let nl = n[lose[q]];
        let nl = if MASK && nl <= 1.0 { 0.0 } else { nl };
        cum[q] = c[q] * (n[win[q]] * nl);
    }
    prefix_sums(cum)
}

/// Undo a wrongly predicted channel of [`TaskSsa::run_pair_k`]: back to the
/// counts `pre`, then apply channel `q` under the floor. Returns whether it
/// fired. Out of line (and cold), so that the compiler keeps the predicted
/// path free of a data dependence on the true channel.
#[cold]
#[inline(never)]
pub(super) fn redo_pair<const M: usize, const C: usize>(
    n: &mut [f64; M],
    pre: &[f64; M],
    del: &[[f64; M]; C],
    lose: &[usize; C],
    q: usize,
    floor_on: bool,
) -> bool {
    *n = *pre;
    let ol = n[lose[q]];
    let fired = !(ol <= 1.0 && (floor_on || ol <= 0.0));
    if fired {
        for (v, d) in n.iter_mut().zip(&del[q]) {
            *v += d;
        }
    }
    fired
}
