//! The controlled pairwise network on fixed-size kernels for up to 4 tasks,
//! under Extrande ([`TaskSsa::run_extrande_pair`]) and under frozen rates
//! ([`TaskSsa::run_frozen`]): the counts and the channels in fixed-size
//! arrays (no bounds checks, the channel loop unrolled), and the same draws,
//! bounds, propensities, cumulative sums, reference evaluations and recorder
//! calls, bit for bit.
//!
//! Interleaving controlled trials in lanes, as the open-loop network does,
//! was measured and left out: four lanes took 7% longer than one trial at a
//! time (`ensemble sweep sweeps/ssa1c.toml --replicates 30000 --threads 1`,
//! 1.53 s against 1.45 s of user time, best of three). A candidate's
//! branches (empty window, thinned or fired, the sign settled by the bounds
//! or not) are random, so the loop is bound by mispredictions, which lanes
//! do not hide.

use super::extrande::{ExtrandeTable, PairChans};
use super::{dwell_moved, Control, State, TaskSsa};
use crate::engine::{Floor, Recorder, StopReason, Watch};
use crate::rng::{exp1, unit01, TrialRng};

/// The channels of [`PairChans`] in fixed-size arrays: the `nc` controlled
/// entries first (row `a`, column `b`, gain `g = gn`, cap `cn`, `flip`),
/// then the fixed ones (winner `a`, loser `b`, constant `g`), the order of
/// their bounds' cumulative sums.
pub(super) struct CtrlK<const M: usize, const C: usize> {
    nc: usize,
    a: [usize; C],
    b: [usize; C],
    g: [f64; C],
    cn: [f64; C],
    flip: [bool; C],
    saturated: bool,
    /// The extinction floor is on (`reject` or `mask`).
    floor_on: bool,
    /// The mask floor: a candidate whose loser is at count 1 is thinned.
    mask: bool,
}

impl<const M: usize, const C: usize> CtrlK<M, C> {
    /// The kernel's constants, if `chans` has `C` channels.
    pub(super) fn new(chans: &PairChans, floor: Floor) -> Option<Self> {
        if chans.len() != C {
            return None;
        }
        let mut k = CtrlK {
            nc: chans.ctrl.len(),
            a: [0; C],
            b: [0; C],
            g: [0.0; C],
            cn: [0.0; C],
            flip: [false; C],
            saturated: chans.saturated,
            floor_on: floor != Floor::Off,
            mask: floor == Floor::Mask,
        };
        // Indices in range (checked in `TaskSsa::new`); `% M` lets the
        // compiler drop the bounds checks on their uses.
        for (q, c) in chans.ctrl.iter().enumerate() {
            (k.a[q], k.b[q], k.g[q], k.cn[q], k.flip[q]) = (c.i % M, c.j % M, c.gn, c.cn, c.flip);
        }
        for (f, ((&c, &w), &l)) in chans.fc.iter().zip(&chans.fw).zip(&chans.fl).enumerate() {
            let q = k.nc + f;
            (k.a[q], k.b[q], k.g[q]) = (w % M, l % M, c);
        }
        Some(k)
    }

    /// [`super::extrande::channel_bounds`] on the lane's counts: the same
    /// terms added in the same order (a count is an exact `f64`, and the
    /// product of two rounds once, as the `i64` product converted does).
    #[inline(always)]
    fn bounds(&self, n: &[f64; M], nlo: &[f64], nhi: &[f64], cum: &mut [f64; C]) -> f64 {
        let (nlo, nhi): (&[f64; M], &[f64; M]) = match (nlo.try_into(), nhi.try_into()) {
            (Ok(l), Ok(h)) => (l, h),
            _ => unreachable!("a piece bounds M tasks"),
        };
        let mut acc = 0.0;
        for (q, out) in cum.iter_mut().enumerate() {
            let (a, b) = (self.a[q], self.b[q]);
            if q < self.nc {
                let x = n[a];
                let mag = (nlo[a] - x).abs().max((nhi[a] - x).abs());
                let on = (x >= 1.0) as u8 as f64;
                let r = if self.saturated {
                    (self.g[q] * mag).min(self.cn[q] * x)
                } else {
                    self.g[q] * mag
                };
                acc += r * n[b] * on;
            } else {
                acc += self.g[q] * (n[a] * n[b]);
            }
            *out = acc;
        }
        acc
    }
}

/// One controlled trial in flight: its counts as `f64`, generator, Extrande
/// state (piece, Exp(1) budget, bound), cumulative bounds and counters.
pub(super) struct CtrlLane<const M: usize, const C: usize> {
    rng: TrialRng,
    n: [f64; M],
    at_one: [f64; M],
    enter: [f64; M],
    t: f64,
    selections: u64,
    events: u64,
    blocked: u64,
    thinned: u64,
    t_first: Option<f64>,
    extinct: Option<(f64, usize)>,
    next_rec: f64,
    /// The piece holding `t`, the Exp(1) variate left, the bound `B` of the
    /// piece and counts (NaN: to be evaluated) and its cumulative sums.
    k: usize,
    e: f64,
    b: f64,
    cum: [f64; C],
    /// The reference's cursor.
    hint: usize,
    watch: Watch,
}

/// What a lane steps with: the kernel's constants, the cell's table and
/// reference, and the clocks.
#[derive(Clone, Copy)]
pub(super) struct CtrlCtx<'a, const M: usize, const C: usize> {
    k: &'a CtrlK<M, C>,
    tab: &'a ExtrandeTable,
    ctl: &'a Control,
    s: f64,
    nf: f64,
    tau_end: f64,
}

impl<const M: usize, const C: usize> CtrlLane<M, C> {
    /// A lane at `st` (the state at time 0): the piece of its time and the
    /// first Exp(1) variate, drawn as [`TaskSsa::run_extrande_pair`] does.
    #[inline(always)]
    fn new(
        tab: &ExtrandeTable,
        st: &State,
        mut rng: TrialRng,
        next_rec: f64,
        watch: Watch,
    ) -> Self {
        let mut n = [0.0f64; M];
        for (v, &c) in n.iter_mut().zip(&st.n) {
            *v = c as f64;
        }
        let mut at_one = [0.0f64; M];
        let mut enter = [0.0f64; M];
        at_one.copy_from_slice(&st.at_one);
        enter.copy_from_slice(&st.enter);
        let k = tab.piece(st.t);
        let e = exp1(&mut rng);
        CtrlLane {
            rng,
            n,
            at_one,
            enter,
            t: st.t,
            selections: st.selections,
            events: st.events,
            blocked: st.blocked,
            thinned: st.thinned,
            t_first: st.t_first,
            extinct: st.t_extinct.zip(st.extinct_task),
            next_rec,
            k,
            e,
            b: f64::NAN,
            cum: [0.0; C],
            hint: 0,
            watch,
        }
    }

    /// Write the lane back into `st`; returns its generator.
    #[inline(always)]
    fn store(&self, st: &mut State) -> TrialRng {
        for (c, v) in st.n.iter_mut().zip(self.n) {
            *c = v as i64;
        }
        st.at_one.copy_from_slice(&self.at_one);
        st.enter.copy_from_slice(&self.enter);
        st.t = self.t;
        st.selections = self.selections;
        st.events = self.events;
        st.blocked = self.blocked;
        st.thinned = self.thinned;
        st.t_first = self.t_first;
        (st.t_extinct, st.extinct_task) = self.extinct.unzip();
        self.rng.clone()
    }

    #[inline(always)]
    fn counts(&self) -> [i64; M] {
        self.n.map(|v| v as i64)
    }

    /// One pass of [`TaskSsa::run_extrande_pair`]'s loop: the end of the
    /// trial, an empty window, or a candidate (fired or thinned).
    #[inline(always)]
    fn step(&mut self, cx: &CtrlCtx<'_, M, C>, rec: &mut Recorder) -> Option<StopReason> {
        let CtrlCtx {
            k: kk,
            tab,
            ctl,
            s,
            nf,
            tau_end,
        } = *cx;
        if self.t >= tau_end {
            rec.fill_fixed(&self.counts());
            return Some(StopReason::TEnd);
        }
        let (nlo, nhi) = tab.robots(self.k, M);
        if self.b.is_nan() {
            self.b = kk.bounds(&self.n, nlo, nhi, &mut self.cum);
            if !self.b.is_finite() {
                return Some(StopReason::NonFinite);
            }
        }
        let tn = tab.candidate(&mut self.t, &mut self.k, &mut self.e, &mut self.b, tau_end)?;
        self.e = exp1(&mut self.rng);
        self.t = tn;
        let u = unit01(&mut self.rng) * self.b;
        let cum = &self.cum;
        // The first slot whose sum exceeds u, without a branch per slot.
        let mut q = 0usize;
        for &c in &cum[..C - 1] {
            q += (c <= u) as usize;
        }
        let q = q % C;
        let below = if q == 0 { 0.0 } else { cum[(q + C - 1) % C] };
        let (r, bq) = (u - below, cum[q] - below);
        let fire = if !(r < bq) {
            // Rounding can leave u at the top of the last slot.
            None
        } else if q >= kk.nc {
            // A fixed channel's propensity is its bound.
            Some((kk.a[q], kk.b[q]))
        } else {
            let (i, j, gn, cn, flip) = (kk.a[q], kk.b[q], kk.g[q], kk.cn[q], kk.flip[q]);
            let ni = self.n[i];
            let nj = self.n[j];
            let (dlo, dhi) = (nlo[i] - ni, nhi[i] - ni);
            let cap = cn * ni;
            let settled = if dlo > 0.0 {
                Some((true, (gn * dlo).min(cap) * nj))
            } else if dhi < 0.0 {
                Some((false, (gn * -dhi).min(cap) * nj))
            } else {
                None
            };
            let up = match settled {
                Some((up, least)) if r < least => Some(up),
                _ => {
                    self.hint = self.hint.max(tab.cursor_at(self.k));
                    let d = nf * ctl.reference.eval_one(s * tn, i, &mut self.hint) - ni;
                    let a = (gn * d.abs()).min(cap) * nj;
                    debug_assert!(
                        a <= bq * (1.0 + 1e-9) + 1e-12,
                        "Extrande bound violated: a = {a} > b = {bq} in channel {q}"
                    );
                    (r < a).then_some(d >= 0.0)
                }
            };
            up.map(|up| if up != flip { (i, j) } else { (j, i) })
        };
        match fire {
            Some((win, lose)) if !(kk.mask && self.n[lose] <= 1.0) => {
                if tn > self.next_rec {
                    self.next_rec = rec.before_fixed(tn, &self.counts());
                }
                self.apply(kk, win, lose);
                // The counts (may) have changed.
                self.b = f64::NAN;
                self.watch.check(self.selections)
            }
            _ => {
                self.thinned += 1;
                None
            }
        }
    }

    /// [`TaskSsa::apply`] at the lane's time.
    #[inline(always)]
    fn apply(&mut self, kk: &CtrlK<M, C>, win: usize, lose: usize) {
        self.selections += 1;
        self.t_first.get_or_insert(self.t);
        let (ow, ol) = (self.n[win], self.n[lose]);
        if (ol <= 1.0 && kk.floor_on) || ol <= 0.0 {
            self.blocked += 1;
            return;
        }
        dwell_moved(&mut self.at_one, &mut self.enter, self.t, win, lose, ow, ol);
        self.n[lose] = ol - 1.0;
        self.n[win] = ow + 1.0;
        self.events += 1;
        if ol == 1.0 && self.extinct.is_none() {
            self.extinct = Some((self.t, lose));
        }
    }
}

/// The shapes with a controlled kernel, dispatched in one place:
/// `ctrl_kernel!(m, c, |M, C| body)` is `Some(body)` for up to 4 tasks and
/// at most one channel per ordered task pair, `None` otherwise.
macro_rules! ctrl_kernel {
    ($m:expr, $c:expr, |$M:ident, $C:ident| $body:expr) => {
        ctrl_kernel!(@arms ($m, $c) ($M, $C) $body;
            2: [1, 2], 3: [1, 2, 3, 4, 5, 6], 4: [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12])
    };
    (@arms ($m:expr, $c:expr) ($M:ident, $C:ident) $body:expr;
        $($mm:literal: [$($cc:literal),*]),*) => {
        match ($m, $c) {
            $($(
                ($mm, $cc) => Some({
                    const $M: usize = $mm;
                    const $C: usize = $cc;
                    $body
                }),
            )*)*
            _ => None,
        }
    };
}

impl TaskSsa {
    /// The controlled pairwise network on its fixed-size kernel, one trial;
    /// `None` for a shape without one (then [`TaskSsa::run_extrande_pair`]).
    pub(super) fn run_extrande_pair_fast(
        &self,
        ctl: &Control,
        tab: &ExtrandeTable,
        chans: &PairChans,
        t: super::Trial<'_>,
    ) -> Option<StopReason> {
        ctrl_kernel!(self.m, chans.len(), |M, C| {
            let kk = CtrlK::<M, C>::new(chans, self.floor)?;
            let super::Trial {
                tau_end,
                watch,
                rng,
                rec,
                st,
                ..
            } = t;
            let cx = CtrlCtx {
                k: &kk,
                tab,
                ctl,
                s: self.s,
                nf: self.n_total as f64,
                tau_end,
            };
            let mut lane = CtrlLane::<M, C>::new(tab, st, rng.clone(), rec.next_time(), watch);
            let reason = loop {
                if let Some(r) = lane.step(&cx, rec) {
                    break r;
                }
            };
            *rng = lane.store(st);
            reason
        })
    }
}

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
    mask: bool,
}

impl<const M: usize, const C: usize> FrozenK<M, C> {
    /// The kernel's constants, if every channel is pairwise (fixed or
    /// controlled by the paper's or the saturated law) and there are `C`.
    fn new(chans: &[super::Rate], floor: Floor) -> Option<Self> {
        use super::Rate;
        if chans.len() != C {
            return None;
        }
        let mut k = FrozenK {
            ctrl: [false; C],
            a: [0; C],
            b: [0; C],
            g: [0.0; C],
            gn: [0.0; C],
            cn: [0.0; C],
            floor_on: floor != Floor::Off,
            mask: floor == Floor::Mask,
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
    /// [`TaskSsa::rate`] (under the mask floor, 0 where the loser is at
    /// count 1), their directions, and the same cumulative sums.
    #[inline(always)]
    fn eval(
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
            cum[q] = if self.mask && n[l] <= 1.0 { 0.0 } else { a };
            dir[q] = (w, l);
        }
        super::rates::prefix_sums(cum)
    }
}

impl TaskSsa {
    /// [`TaskSsa::run_frozen`] on a fixed-size kernel for up to 4 tasks: the
    /// same reference evaluations, propensities, draws and recorder calls,
    /// bit for bit. `None` for a shape without one.
    pub(super) fn run_frozen_fast(
        &self,
        ctl: &Control,
        h: f64,
        t: super::Trial<'_>,
    ) -> Option<StopReason> {
        ctrl_kernel!(self.m, self.chans.len(), |M, C| {
            let kk = FrozenK::<M, C>::new(&self.chans, self.floor)?;
            Some(self.run_frozen_k::<M, C>(&kk, ctl, h, t))
        })
        .flatten()
    }

    #[inline(never)]
    fn run_frozen_k<const M: usize, const C: usize>(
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
        let mut n = [0.0f64; M];
        for (v, &c) in n.iter_mut().zip(&st.n) {
            *v = c as f64;
        }
        let mut at_one = [0.0f64; M];
        let mut enter = [0.0f64; M];
        at_one.copy_from_slice(&st.at_one);
        enter.copy_from_slice(&st.enter);
        let mut extinct = st.t_extinct.zip(st.extinct_task);
        let (mut tt, mut selections, mut events, mut blocked) =
            (st.t, st.selections, st.events, st.blocked);
        let mut t_first = st.t_first;
        let mut hint = 0usize;
        let mut ystar = [0.0f64; M];
        let mut cum = [0.0f64; C];
        let mut dir = [(0usize, 0usize); C];
        let mut next_rec = rec.next_time();
        let counts = |n: &[f64; M]| n.map(|v| v as i64);
        let reason = loop {
            if tt >= tau_end {
                rec.fill_fixed(&counts(&n));
                break StopReason::TEnd;
            }
            ctl.reference.eval_hint(s * tt, &mut ystar, &mut hint);
            let a0 = kk.eval(&n, &ystar, nf, &mut cum, &mut dir);
            if !a0.is_finite() {
                // Only an overflow gets here (no formula law on this path).
                break if a0 == f64::NEG_INFINITY {
                    StopReason::RateBound
                } else {
                    StopReason::NonFinite
                };
            }
            if a0 <= 0.0 {
                // Every rate is 0 while Y* moves on: step ahead and re-evaluate.
                tt = (tt + h).min(tau_end);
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
        for (c, v) in st.n.iter_mut().zip(n) {
            *c = v as i64;
        }
        st.at_one.copy_from_slice(&at_one);
        st.enter.copy_from_slice(&enter);
        (st.t, st.selections, st.events, st.blocked) = (tt, selections, events, blocked);
        st.t_first = t_first;
        (st.t_extinct, st.extinct_task) = extinct.unzip();
        *rng_out = rng;
        reason
    }
}
