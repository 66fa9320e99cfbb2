//! Extrande thinning (MODEL.md §6.4) for the controlled networks, with
//! piecewise-constant bounds of the reference tabulated once per cell: the
//! general loop (any network, every propensity at every candidate), and the
//! pairwise loop, which bounds each channel and looks at one.

use super::rates::pick;
use super::{not_finite, Control, Method, Rate, TaskSsa, Trial};
use crate::engine::{Floor, StopReason};
use crate::rng::{exp1, unit01};
use std::sync::Arc;

/// Piecewise-constant bounds of Y* for Extrande ([`crate::model::ode::Trajectory::bound_pieces`]
/// on the simulation clock): piece `k` ends at `ends[k]` (the last at
/// infinity), with M lower and M upper bounds valid for every evaluation of
/// the reference in it.
#[derive(Debug)]
pub(super) struct ExtrandeTable {
    pub(super) ends: Vec<f64>,
    /// The bounds hold only on each half-open piece (a reference given as
    /// knots): a piece's latest candidate is the float before its end.
    exact: bool,
    pub(super) lo: Vec<f64>,
    pub(super) hi: Vec<f64>,
    /// The reference's cursor at each piece's start: a query in the piece
    /// starts its search there (the same value, found sooner).
    cursor: Vec<usize>,
    /// `N lo` and `N hi`: the bounds in robots.
    nlo: Vec<f64>,
    nhi: Vec<f64>,
    /// Finer bounds of `N Y*` for the acceptance of a candidate (they never
    /// enter B): see [`Fine`].
    fine: Fine,
}

/// Bounds of `N Y*` on equal parts of each piece of an [`ExtrandeTable`],
/// in robots, so that a candidate's acceptance is settled without
/// evaluating Y* unless `N Y*_i - n_i` may be within about 1/8 of a robot
/// of zero or of the value that decides it. They are rigorous (the
/// reference's own bounds over each part, widened on both sides by 1/1024
/// of a part against the rounding of the part's index), so every decision
/// they settle is the one the evaluation would give: the same trajectories.
#[derive(Debug, Default)]
struct Fine {
    /// Per piece: the first part's row, the number of parts (a power of 2),
    /// the piece's start and parts per unit of simulation time.
    first: Vec<u32>,
    parts: Vec<u32>,
    start: Vec<f64>,
    per_time: Vec<f64>,
    /// `N lo` and `N hi` of each part, side by side for each task (one
    /// cache line serves a lookup), `2 M` per row.
    bounds: Vec<f64>,
}

impl Fine {
    /// The most parts of one piece (the table of a cell stays within the
    /// processor's second-level cache: a trial's candidates are too sparse
    /// in time to reuse a line).
    const MAX_PARTS: usize = 16;
    /// The widest part aimed at, in robots.
    const WIDTH: f64 = 1.0 / 8.0;
    /// The most parts of a table (2^20 rows of `2 M` bounds): a table of very
    /// many pieces (a tiny look-ahead) keeps its later pieces whole, which
    /// only leaves more candidates to the evaluation of Y*.
    const MAX_ROWS: usize = 1 << 20;

    /// The parts of the pieces of `tab` (its `ends`, `nlo` and `nhi` set):
    /// a piece wider than [`Fine::WIDTH`] is halved until its parts' bounds
    /// are that narrow, or until [`Fine::MAX_PARTS`].
    fn of(tab: &ExtrandeTable, ctl: &Control, s: f64, nf: f64) -> Fine {
        let m = ctl.reference.m();
        let mut f = Fine::default();
        let (mut lo, mut hi) = (vec![0.0; m], vec![0.0; m]);
        // The rows of one candidate number of parts (`N lo`, `N hi` per task).
        let mut rows: Vec<f64> = Vec::new();
        for k in 0..tab.ends.len() {
            let a = if k == 0 { 0.0 } else { tab.ends[k - 1] };
            let e = tab.ends[k];
            let (plo, phi) = (&tab.nlo[k * m..(k + 1) * m], &tab.nhi[k * m..(k + 1) * m]);
            // A part's index is computed in floating point: its error,
            // relative to a part, is a few ulps of e / (e - a) times the
            // parts, far below the widening while this holds.
            let len = e - a;
            let resolvable = |p: usize| {
                e.is_finite() && len > 0.0 && (p as f64) * e.abs().max(a.abs()) / len < 1e9
            };
            let mut p = 1usize;
            let room = f.bounds.len() < Self::MAX_ROWS * 2 * m;
            if room && phi.iter().zip(plo).any(|(h, l)| h - l > Self::WIDTH) {
                while p < Self::MAX_PARTS && resolvable(2 * p) {
                    p *= 2;
                    let w = len / p as f64;
                    rows.clear();
                    for q in 0..p {
                        let ta = (a + (q as f64 - 1.0 / 1024.0) * w).max(a);
                        let tb = (a + (q as f64 + 1.0 + 1.0 / 1024.0) * w).min(e);
                        ctl.reference.bounds(s * ta, s * tb, &mut lo, &mut hi);
                        rows.extend(lo.iter().zip(&hi).flat_map(|(&l, &h)| [nf * l, nf * h]));
                    }
                    let worst = rows
                        .chunks_exact(2)
                        .map(|b| b[1] - b[0])
                        .fold(0.0, f64::max);
                    if worst <= Self::WIDTH {
                        break;
                    }
                }
            }
            f.first
                .push(u32::try_from(f.bounds.len() / (2 * m).max(1)).expect("parts fit in u32"));
            f.parts.push(p as u32);
            f.start.push(a);
            if p == 1 {
                // The piece's own bounds.
                f.per_time.push(0.0);
                f.bounds
                    .extend(plo.iter().zip(phi).flat_map(|(&l, &h)| [l, h]));
            } else {
                f.per_time.push(p as f64 / len);
                f.bounds.extend_from_slice(&rows);
            }
        }
        f
    }

    /// The bounds of `N Y*_i` at simulation time `t` in piece `k`.
    #[inline(always)]
    fn robots(&self, k: usize, t: f64, i: usize, m: usize) -> (f64, f64) {
        let p = self.parts[k] as usize;
        // `as` saturates (a time before the start, or NaN, gives part 0).
        let q = (((t - self.start[k]) * self.per_time[k]) as usize).min(p - 1);
        let at = ((self.first[k] as usize + q) * m + i) * 2;
        (self.bounds[at], self.bounds[at + 1])
    }
}

/// The channels of a controlled pairwise network as
/// [`TaskSsa::run_extrande_pair`] reads them: the controlled ones, then the
/// fixed ones, in plain arrays (this is also the order of their bounds'
/// cumulative sums).
#[derive(Debug, Clone, Default)]
pub(super) struct PairChans {
    /// The controlled entries.
    ctrl: Vec<CtrlChan>,
    /// Fixed: `c n_win n_lose`, the same at every time.
    fc: Vec<f64>,
    /// Whether a controlled entry has a finite cap (`law = "saturated"`).
    saturated: bool,
    fw: Vec<usize>,
    fl: Vec<usize>,
}

/// Controlled entry (i, j): `min(gn |N Y*_i - n_i|, cn n_i) n_j [n_i >= 1]`
/// (`cn` infinite under the paper's law); `flip` when the gain is negative
/// (the direction is reversed).
#[derive(Debug, Clone, Copy)]
struct CtrlChan {
    i: usize,
    j: usize,
    gn: f64,
    cn: f64,
    flip: bool,
}

impl PairChans {
    /// The channels of `chans` if they are all pairwise (fixed or
    /// controlled).
    pub(super) fn of(chans: &[Rate]) -> Option<PairChans> {
        let mut p = PairChans::default();
        for ch in chans {
            match *ch {
                Rate::Pair { c, winner, loser } => {
                    p.fc.push(c);
                    p.fw.push(winner);
                    p.fl.push(loser);
                }
                Rate::Ctrl { i, j, g, gn, cn } => {
                    p.saturated |= cn.is_finite();
                    p.ctrl.push(CtrlChan {
                        i,
                        j,
                        gn,
                        cn,
                        flip: g < 0.0,
                    });
                }
                Rate::Triad { .. }
                | Rate::TriadCtrl { .. }
                | Rate::CtrlExpr { .. }
                | Rate::Explore { .. } => return None,
            }
        }
        Some(p)
    }

    /// Number of channels.
    pub(super) fn len(&self) -> usize {
        self.ctrl.len() + self.fc.len()
    }
}

impl ExtrandeTable {
    /// The table of `control` if it runs Extrande. With look-ahead `h`, the
    /// Lipschitz bound of §6.4 spreads `s Λ h` on each side of Y*; the pieces
    /// are as long as possible with bounds at most `s Λ h` wide (so at least as
    /// tight), and no shorter than `h / 16`.
    pub(super) fn of(ctl: &Control, s: f64, nf: f64) -> Option<Arc<ExtrandeTable>> {
        let Method::Extrande { h } = ctl.method else {
            return None;
        };
        let width = s * ctl.lambda * h;
        let p = ctl.reference.bound_pieces(width, s * h / 16.0);
        let m = ctl.reference.m();
        let mut tab = ExtrandeTable {
            ends: Vec::with_capacity(p.ends.len()),
            exact: p.exact,
            lo: Vec::with_capacity(p.lo.len()),
            hi: Vec::with_capacity(p.hi.len()),
            cursor: Vec::new(),
            nlo: Vec::new(),
            nhi: Vec::new(),
            fine: Fine::default(),
        };
        // Consecutive pieces merge while the union of their bounds stays
        // within `width`: the integration steps are far shorter than the
        // time Y* takes to move by `width`, and every piece costs an empty
        // window (one evaluation of B) per trial.
        let piece = |k: usize| (&p.lo[k * m..(k + 1) * m], &p.hi[k * m..(k + 1) * m]);
        let np = p.ends.len();
        let mut k = 0;
        while k < np {
            let (l0, h0) = piece(k);
            let (mut lo, mut hi) = (l0.to_vec(), h0.to_vec());
            while k + 1 < np {
                let (pl, ph) = piece(k + 1);
                if (0..m).any(|i| ph[i].max(hi[i]) - pl[i].min(lo[i]) > width) {
                    break;
                }
                for i in 0..m {
                    lo[i] = lo[i].min(pl[i]);
                    hi[i] = hi[i].max(ph[i]);
                }
                k += 1;
            }
            tab.ends.push(if p.exact {
                preimage(p.ends[k], s)
            } else {
                p.ends[k] / s
            });
            tab.lo.extend_from_slice(&lo);
            tab.hi.extend_from_slice(&hi);
            k += 1;
        }
        debug_assert_eq!(tab.lo.len(), tab.ends.len() * m);
        if p.exact {
            // Exact bounds hold each propensity; a relative margin (as the
            // dense output's bounds have) also holds their sums, which the
            // loops add in other orders than the bounds'.
            tab.lo.iter_mut().for_each(|v| *v *= 1.0 - 1e-12);
            tab.hi.iter_mut().for_each(|v| *v *= 1.0 + 1e-12);
        }
        // A candidate of piece k is at or after its start, and the
        // reference is evaluated at s tau (rounding is monotone).
        tab.cursor = std::iter::once(0.0)
            .chain(tab.ends[..tab.ends.len() - 1].iter().copied())
            .map(|t| ctl.reference.cursor(s * t))
            .collect();
        tab.nlo = tab.lo.iter().map(|v| nf * v).collect();
        tab.nhi = tab.hi.iter().map(|v| nf * v).collect();
        tab.fine = Fine::of(&tab, ctl, s, nf);
        Some(Arc::new(tab))
    }
}

/// The smallest simulation time `tau` with `s tau >= e` in floating point:
/// the reference is evaluated at `s tau`, so a piece ending at `e` on the
/// reference clock holds exactly the `tau` below this one.
fn preimage(e: f64, s: f64) -> f64 {
    if !e.is_finite() {
        return e;
    }
    let mut tau = e / s;
    while s * tau >= e {
        tau = tau.next_down();
    }
    while s * tau < e {
        tau = tau.next_up();
    }
    tau
}

impl ExtrandeTable {
    /// The piece holding simulation time `t`.
    pub(super) fn piece(&self, t: f64) -> usize {
        self.ends.partition_point(|&e| e <= t)
    }

    /// The lower and upper bounds of Y* in piece `k`.
    #[inline]
    pub(super) fn bounds(&self, k: usize, m: usize) -> (&[f64], &[f64]) {
        (&self.lo[k * m..(k + 1) * m], &self.hi[k * m..(k + 1) * m])
    }

    /// The next candidate of the window that runs from `t` to the end of
    /// piece `k` (or `tau_end`), with bound `b` and what is left of the
    /// Exp(1) variate `e`; or, when the window holds none, `None`, with `b w`
    /// of `e` spent (exact by memorylessness), `t` at the window's end and,
    /// if the piece ended, `k` on the next one and `b` to be evaluated (NaN).
    #[inline(always)]
    pub(super) fn candidate(
        &self,
        t: &mut f64,
        k: &mut usize,
        e: &mut f64,
        b: &mut f64,
        tau_end: f64,
    ) -> Option<f64> {
        let w_end = self.ends[*k].min(tau_end);
        let mass = *b * (w_end - *t);
        if !(*b > 0.0) || !(*e < mass) {
            if *b > 0.0 {
                *e -= mass;
            }
            *t = w_end;
            if self.ends[*k] <= tau_end {
                *k += 1;
                *b = f64::NAN;
            }
            return None;
        }
        let cap = if self.ends[*k] > tau_end {
            tau_end
        } else if self.exact {
            self.ends[*k].next_down()
        } else {
            self.ends[*k]
        };
        Some((*t + *e / *b).min(cap))
    }

    /// The finer bounds of `N Y*_i` at simulation time `t` in piece `k`
    /// ([`Fine`]).
    #[inline(always)]
    pub(super) fn fine_robots(&self, k: usize, t: f64, i: usize, m: usize) -> (f64, f64) {
        self.fine.robots(k, t, i, m)
    }

    /// The bounds of `N Y*` in piece `k`.
    #[inline]
    pub(super) fn robots(&self, k: usize, m: usize) -> (&[f64], &[f64]) {
        (&self.nlo[k * m..(k + 1) * m], &self.nhi[k * m..(k + 1) * m])
    }
}

/// The bounds of each channel of `ch` at counts `n` over a piece where
/// `N Y*` lies in `[nlo, nhi]`, as cumulative sums in `cum` (in the order of
/// [`PairChans`]); returns their total B. A controlled channel's bound is its
/// propensity with `|N Y*_i - n_i|` at its maximum over the piece; a fixed
/// channel's is its propensity. The mask floor is left to the acceptance (a
/// controlled channel's loser depends on the sign of `N Y*_i - n_i`).
#[inline]
pub(super) fn channel_bounds(
    ch: &PairChans,
    n: &[i64],
    nlo: &[f64],
    nhi: &[f64],
    cum: &mut [f64],
) -> f64 {
    // The paper's law has no cap: its loop keeps the plain product.
    if ch.saturated {
        bounds_of::<true>(ch, n, nlo, nhi, cum)
    } else {
        bounds_of::<false>(ch, n, nlo, nhi, cum)
    }
}

/// [`channel_bounds`], with the saturation's cap when `SAT`.
#[inline(always)]
fn bounds_of<const SAT: bool>(
    ch: &PairChans,
    n: &[i64],
    nlo: &[f64],
    nhi: &[f64],
    cum: &mut [f64],
) -> f64 {
    let mut acc = 0.0;
    let nc = ch.ctrl.len();
    let (cum_c, cum_f) = cum.split_at_mut(nc);
    for (c, out) in ch.ctrl.iter().zip(cum_c) {
        let (ni, nj) = (n[c.i], n[c.j]);
        let x = ni as f64;
        let mag = (nlo[c.i] - x).abs().max((nhi[c.i] - x).abs());
        // [n_i >= 1] without a branch (the saturation is monotone in mag; at
        // n_i = 0 the cap is 0 or NaN, and the indicator zeroes the term).
        let on = (ni >= 1) as u8 as f64;
        let r = if SAT {
            (c.gn * mag).min(c.cn * x)
        } else {
            c.gn * mag
        };
        acc += r * nj as f64 * on;
        *out = acc;
    }
    for (((&c, &w), &l), out) in ch.fc.iter().zip(&ch.fw).zip(&ch.fl).zip(cum_f.iter_mut()) {
        acc += c * (n[w] * n[l]) as f64;
        *out = acc;
    }
    acc
}

/// A controlled candidate's fate from bounds `(lo, hi)` of `N Y*_i` (its
/// piece's or the finer ones of [`Fine`]), with counts `ni`, `nj`, gain
/// `gn`, cap `cap` and
/// the remainder `r` of the draw in its slot: `Some(Some(up))` fires in the
/// direction `up` (the sign of `N Y*_i - n_i`), `Some(None)` is thinned,
/// and `None` is left to the evaluation of Y*. The propensity is monotone
/// in `|N Y*_i - n_i|`, so a remainder below its least value over the
/// bounds fires and one at or above its largest is thinned.
#[inline(always)]
pub(super) fn settled(
    (lo, hi): (f64, f64),
    ni: f64,
    nj: f64,
    gn: f64,
    cap: f64,
    r: f64,
) -> Option<Option<bool>> {
    let (dlo, dhi) = (lo - ni, hi - ni);
    let (up, near, far) = if dlo > 0.0 {
        (true, dlo, dhi)
    } else if dhi < 0.0 {
        (false, -dhi, -dlo)
    } else {
        // Either sign: thinned if above the largest value.
        return (r >= (gn * (-dlo).max(dhi)).min(cap) * nj).then_some(None);
    };
    if r < (gn * near).min(cap) * nj {
        Some(Some(up))
    } else if r >= (gn * far).min(cap) * nj {
        Some(None)
    } else {
        None
    }
}

impl TaskSsa {
    /// Extrande (§6.4) with the bounds of [`ExtrandeTable`], channel by
    /// channel, for a controlled pairwise network. The candidates of the
    /// whole network form a Poisson process of rate `B`, the sum of the
    /// channels' bounds `b_c` over the current piece and counts; a candidate
    /// belongs to channel `c` with probability `b_c / B` (the uniform `u B`
    /// inverted over the bounds) and fires with probability `a_c(t) / b_c`
    /// (the remainder of `u B` in `c`'s slot is uniform on `[0, b_c)`), so
    /// channel `c` fires at rate `a_c(t)`: exact, as the loop over every
    /// propensity is. Only the chosen channel's propensity is wanted, and
    /// only when the bounds of `N Y*_i` do not settle the comparison (see
    /// [`settled`]): first the piece's, then the finer ones of the part of
    /// the piece holding the candidate ([`Fine`]), which leave few
    /// candidates to the evaluation of Y*. Windows, the
    /// Exp(1) budget and B as in [`TaskSsa::run_extrande`]; a B
    /// that is not finite ends the trial as `non_finite`.
    pub(super) fn run_extrande_pair(
        &self,
        ctl: &Control,
        tab: &ExtrandeTable,
        chans: &PairChans,
        t: Trial<'_>,
    ) -> StopReason {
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
        let nf = self.n_total as f64;
        let mask = self.floor == Floor::Mask;
        let nc = chans.len();
        let ncc = chans.ctrl.len();
        let cum = &mut sc.cum[..nc];
        let mut k = tab.piece(st.t);
        let mut e = exp1(rng);
        let mut b = f64::NAN;
        let mut next_rec = rec.next_time();
        loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                return StopReason::TEnd;
            }
            let (nlo, nhi) = tab.robots(k, m);
            if b.is_nan() {
                b = channel_bounds(chans, &st.n, nlo, nhi, cum);
                if !b.is_finite() {
                    // Finite gains, rates and counts cannot get here but by
                    // overflow.
                    return StopReason::NonFinite;
                }
            }
            let Some(tn) = tab.candidate(&mut st.t, &mut k, &mut e, &mut b, tau_end) else {
                continue;
            };
            e = exp1(rng);
            st.t = tn;
            let u = unit01(rng) * b;
            // The first slot whose sum exceeds u, without a branch per slot.
            let q = cum[..nc - 1].iter().filter(|&&c| c <= u).count();
            let below = if q == 0 { 0.0 } else { cum[q - 1] };
            let (r, bq) = (u - below, cum[q] - below);
            let fire = if !(r < bq) {
                // Rounding can leave u at the top of the last slot.
                None
            } else if q >= ncc {
                // A fixed channel's propensity is its bound.
                Some((chans.fw[q - ncc], chans.fl[q - ncc]))
            } else {
                let CtrlChan { i, j, gn, cn, flip } = chans.ctrl[q];
                let ni = st.n[i] as f64;
                let nj = st.n[j] as f64;
                let cap = cn * ni;
                // Settled by the piece's bounds, else by its part's, else
                // by Y* itself.
                let up = match settled((nlo[i], nhi[i]), ni, nj, gn, cap, r)
                    .or_else(|| settled(tab.fine_robots(k, tn, i, m), ni, nj, gn, cap, r))
                {
                    Some(decided) => decided,
                    None => {
                        *hint = (*hint).max(tab.cursor[k]);
                        let d = nf * ctl.reference.eval_one(s * tn, i, hint) - ni;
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
                Some((win, lose)) if !(mask && st.n[lose] <= 1) => {
                    if tn > next_rec {
                        rec.before(tn, &st.n);
                        next_rec = rec.next_time();
                    }
                    self.apply(st, win, lose);
                    // The counts (may) have changed.
                    b = f64::NAN;
                    if let Some(r) = watch.check(st.selections) {
                        return r;
                    }
                }
                _ => st.thinned += 1,
            }
        }
    }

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
        let mut k = tab.piece(st.t);
        let mut e = exp1(rng);
        // B of the current piece and counts (NaN: to be evaluated).
        let mut b = f64::NAN;
        let reason = loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            if b.is_nan() {
                let (lo, hi) = tab.bounds(k, m);
                // The piece's window of reference time.
                let ta = if k == 0 { 0.0 } else { tab.ends[k - 1] };
                let win = (s * ta, s * tab.ends[k].min(tau_end));
                b = self.bound_total(&st.n, lo, hi, win);
                if !b.is_finite() {
                    // As in run_extrande_pair: only an overflow gets here,
                    // and an infinite B would place every candidate at st.t.
                    break StopReason::NonFinite;
                }
            }
            let Some(tn) = tab.candidate(&mut st.t, &mut k, &mut e, &mut b, tau_end) else {
                continue;
            };
            e = exp1(rng);
            rec.before(tn, &st.n);
            st.t = tn;
            *hint = (*hint).max(tab.cursor[k]);
            ctl.reference.eval_hint(s * tn, &mut ystar, hint);
            let a0 = self.eval(&st.n, &ystar, None, (s * tn, s * tn), sc);
            if !a0.is_finite() {
                // A formula law that is not finite here, or above the user's
                // rate_bound.
                break not_finite(a0);
            }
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
