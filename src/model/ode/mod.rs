//! Adaptive Dormand-Prince 5(4) integration with dense output, the replicator
//! ODE built from K, and the closed-loop ODEs of the controller (MODEL.md §2, §6.2).
//!
//! Why our own integrator: the reference trajectory is evaluated millions of
//! times inside SSA loops, so we want a compact, allocation-free dense output
//! (Hairer, Norsett and Wanner, *Solving ODEs I*, the `dopri5` continuous
//! extension of order 4) with a monotone cursor, and log coordinates for the
//! replicator. The Rust ODE crates we looked at either lack dense output over
//! the whole solution or store it in a form we would have to copy per query.
//! Cross-checked in tests against closed forms (exp, first integral H).

mod dopri;
mod knots;

use crate::error::{Error, Result};

pub use dopri::{integrate, DenseSolution, Tolerances};
pub use knots::{Interp, Knots};

/// The shortest piece of [`Trajectory::bound_pieces`] is the span over
/// this (2^19): at most about a million pieces, whatever the look-ahead.
pub const PIECES_PER_SPAN: f64 = 524_288.0;

/// Piecewise-constant bounds of a [`Trajectory`] ([`Trajectory::bound_pieces`]):
/// piece `k` covers `[ends[k-1], ends[k])` (from 0; the last piece ends at
/// infinity), with M lower and M upper bounds.
#[derive(Debug, Clone)]
pub struct BoundPieces {
    /// End of each piece (reference clock).
    pub ends: Vec<f64>,
    /// Lower bounds, M per piece.
    pub lo: Vec<f64>,
    /// Upper bounds, M per piece.
    pub hi: Vec<f64>,
    /// The bounds hold exactly on each half-open piece `[a, b)` and no
    /// further (a step reference jumps at `b`); otherwise they hold on the
    /// closed piece with a margin.
    pub exact: bool,
}

/// A trajectory Y(t) on the simplex, evaluable at any t in `[0, t_end]`
/// (and beyond, where it holds its value at the end): an ODE's dense
/// output, or a reference given as knots.
#[derive(Debug, Clone)]
pub struct Trajectory {
    m: usize,
    repr: Repr,
}

#[derive(Debug, Clone)]
enum Repr {
    Ode {
        sol: DenseSolution,
        /// Components integrated (in log coordinates when `log`); the others are 0.
        active: Vec<usize>,
        log: bool,
    },
    Knots(Knots),
}

impl Trajectory {
    /// A reference given as knots.
    pub fn from_knots(knots: Knots) -> Trajectory {
        Trajectory {
            m: knots.m(),
            repr: Repr::Knots(knots),
        }
    }
    /// The dense output of an integration in linear coordinates, every
    /// component integrated.
    pub fn from_dense(sol: DenseSolution, m: usize) -> Trajectory {
        Trajectory {
            m,
            repr: Repr::Ode {
                sol,
                active: (0..m).collect(),
                log: false,
            },
        }
    }
    /// The knots, for a reference given as knots.
    pub fn knots(&self) -> Option<&Knots> {
        match &self.repr {
            Repr::Knots(k) => Some(k),
            Repr::Ode { .. } => None,
        }
    }
    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.m
    }
    /// End time (of the integration, or the last knot).
    pub fn t_end(&self) -> f64 {
        match &self.repr {
            Repr::Ode { sol, .. } => sol.t_end(),
            Repr::Knots(k) => k.t_end(),
        }
    }
    /// Accepted steps of the integration (knots: their number).
    pub fn steps(&self) -> usize {
        match &self.repr {
            Repr::Ode { sol, .. } => sol.accepted,
            Repr::Knots(k) => k.times().len(),
        }
    }

    /// Y(t) into `y` (length M).
    pub fn eval(&self, t: f64, y: &mut [f64]) {
        let mut hint = 0;
        self.eval_hint(t, y, &mut hint);
    }

    /// Y(t) with a cursor hint for monotone queries.
    #[inline]
    pub fn eval_hint(&self, t: f64, y: &mut [f64], hint: &mut usize) {
        let (sol, active, log) = match &self.repr {
            Repr::Ode { sol, active, log } => (sol, active, *log),
            Repr::Knots(k) => return k.eval_hint(t, y, hint),
        };
        if active.len() == self.m {
            sol.eval_hint(t, y, hint);
            if log {
                for v in y.iter_mut().take(self.m) {
                    *v = v.exp();
                }
            }
            return;
        }
        let mut z = [0.0f64; 64];
        let z = &mut z[..active.len()];
        sol.eval_hint(t, z, hint);
        y[..self.m].iter_mut().for_each(|v| *v = 0.0);
        for (q, &i) in active.iter().enumerate() {
            y[i] = if log { z[q].exp() } else { z[q] };
        }
    }

    /// The cursor a query at `t` leaves behind: a hint for any later query
    /// (at `t` or after) that skips the search up to `t`. A query's value
    /// does not depend on its hint, only its cost.
    pub fn cursor(&self, t: f64) -> usize {
        let mut hint = 0;
        match &self.repr {
            Repr::Ode { sol, .. } => sol.cursor(t, &mut hint),
            Repr::Knots(k) => k.cursor(t, &mut hint),
        }
        hint
    }

    /// `Y_i(t)` alone, exactly as [`Trajectory::eval_hint`] computes it.
    #[inline]
    pub fn eval_one(&self, t: f64, i: usize, hint: &mut usize) -> f64 {
        let (sol, active, log) = match &self.repr {
            Repr::Ode { sol, active, log } => (sol, active, *log),
            Repr::Knots(k) => return k.eval_one(t, i, hint),
        };
        let q = if active.len() == self.m {
            i
        } else {
            match active.iter().position(|&a| a == i) {
                Some(q) => q,
                None => return 0.0,
            }
        };
        let z = sol.eval_one(t, q, hint);
        if log {
            z.exp()
        } else {
            z
        }
    }

    /// Bounds of Y(t) over `t` in `[ta, tb]`: `lo[i] <= Y_i(t) <= hi[i]` for
    /// the values [`Trajectory::eval`] returns there, rounding included (the
    /// Bernstein hull of each step's dense-output polynomial, with a margin;
    /// for knots, the values at the ends and the knots inside, exactly).
    pub fn bounds(&self, ta: f64, tb: f64, lo: &mut [f64], hi: &mut [f64]) {
        let (sol, active, log) = match &self.repr {
            Repr::Ode { sol, active, log } => (sol, active, *log),
            Repr::Knots(k) => return k.bounds(ta, tb, lo, hi),
        };
        let mut zl = [0.0f64; MAX_TASKS];
        let mut zh = [0.0f64; MAX_TASKS];
        let na = active.len();
        sol.hull(ta, tb, &mut zl[..na], &mut zh[..na]);
        lo[..self.m].fill(0.0);
        hi[..self.m].fill(0.0);
        for (q, &i) in active.iter().enumerate() {
            if log {
                // exp is monotone and within an ulp.
                lo[i] = zl[q].exp() * (1.0 - 1e-12);
                hi[i] = zh[q].exp() * (1.0 + 1e-12);
            } else {
                lo[i] = zl[q];
                hi[i] = zh[q];
            }
        }
    }

    /// Piecewise-constant bounds of Y over `[0, t_end]`: every integration
    /// step is halved until the bounds of each of its pieces are at most
    /// `width` wide in every task, or a piece is shorter than `min_len`
    /// (knots: [`Knots::bound_pieces`], exact on half-open pieces).
    ///
    /// A piece is never shorter than the span over [`PIECES_PER_SPAN`]
    /// either, so a tiny `min_len` (a look-ahead of 1e-8) cannot fill the
    /// memory: there are then fewer than `2 PIECES_PER_SPAN` pieces plus one
    /// per step, their bounds as rigorous and only wider than `width`.
    pub fn bound_pieces(&self, width: f64, min_len: f64) -> BoundPieces {
        let sol = match &self.repr {
            Repr::Ode { sol, .. } => sol,
            Repr::Knots(k) => return k.bound_pieces(width, min_len),
        };
        let span = sol.t_end - sol.starts.first().copied().unwrap_or(sol.t_end);
        let min_len = min_len.max(span / PIECES_PER_SPAN);
        let m = self.m;
        let mut out = BoundPieces {
            ends: Vec::new(),
            lo: Vec::new(),
            hi: Vec::new(),
            exact: false,
        };
        let (mut lo, mut hi) = (vec![0.0; m], vec![0.0; m]);
        let push = |out: &mut BoundPieces, end: f64, lo: &[f64], hi: &[f64]| {
            out.ends.push(end);
            out.lo.extend_from_slice(lo);
            out.hi.extend_from_slice(hi);
        };
        let starts = &sol.starts;
        for (i, &a) in starts.iter().enumerate() {
            let b = starts.get(i + 1).copied().unwrap_or(sol.t_end);
            let mut parts = 1usize;
            loop {
                let len = (b - a) / parts as f64;
                let mut ok = true;
                for p in 0..parts {
                    let pa = a + p as f64 * len;
                    let pb = if p + 1 == parts {
                        b
                    } else {
                        a + (p + 1) as f64 * len
                    };
                    self.bounds(pa, pb, &mut lo, &mut hi);
                    if lo.iter().zip(&hi).any(|(l, h)| h - l > width) {
                        ok = false;
                        break;
                    }
                }
                if ok || len <= min_len || parts >= 1 << 16 {
                    break;
                }
                parts *= 2;
            }
            let len = (b - a) / parts as f64;
            for p in 0..parts {
                let pa = a + p as f64 * len;
                let pb = if p + 1 == parts {
                    b
                } else {
                    a + (p + 1) as f64 * len
                };
                self.bounds(pa, pb, &mut lo, &mut hi);
                push(&mut out, pb, &lo, &hi);
            }
        }
        // After the end, eval holds the value at t_end.
        let te = sol.t_end;
        self.bounds(te, te, &mut lo, &mut hi);
        push(&mut out, f64::INFINITY, &lo, &hi);
        out
    }

    /// Sample on `t = 0, dt, 2 dt, ...` up to `t_end`; rows of M values.
    pub fn sample(&self, dt: f64, n: usize) -> Vec<f64> {
        let mut out = vec![0.0; n * self.m];
        let mut hint = 0;
        for k in 0..n {
            self.eval_hint(
                k as f64 * dt,
                &mut out[k * self.m..(k + 1) * self.m],
                &mut hint,
            );
        }
        out
    }
}

/// The last index `q >= i` with `s[q] <= t`, given `s[i] <= t` and `s`
/// increasing: the cursor's own entry, else a galloping search forward from
/// it (queries that move on by many entries cost the logarithm of the
/// distance).
#[inline(always)]
fn gallop(s: &[f64], i: usize, t: f64) -> usize {
    let n = s.len();
    if !(i + 1 < n && s[i + 1] <= t) {
        return i;
    }
    // s[lo] <= t; widen until s[hi] > t (or the end).
    let mut lo = i + 1;
    let mut width = 1;
    let hi = loop {
        let hi = lo.saturating_add(width);
        if hi >= n || s[hi] > t {
            break hi.min(n);
        }
        lo = hi;
        width *= 2;
    };
    // The last entry in [lo, hi) at or before t.
    lo + s[lo..hi].partition_point(|&v| v <= t) - 1
}

/// Maximum number of tasks supported by the fixed-size scratch of [`Trajectory`].
pub const MAX_TASKS: usize = 64;

/// Integrate the replicator with matrix `k` from `y0` on `[0, t_end]`, in log
/// coordinates `z_i = ln Y_i` for the positive components (zero components
/// stay zero: faces are invariant).
///
/// # Errors
/// Bad dimensions, or an integration failure.
pub fn solve_replicator(
    k: &[f64],
    m: usize,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<Trajectory> {
    if m > MAX_TASKS {
        return Err(Error::invalid(
            "model",
            format!("at most {MAX_TASKS} tasks are supported"),
        ));
    }
    let active: Vec<usize> = (0..m).filter(|&i| y0[i] > 0.0).collect();
    let z0: Vec<f64> = active.iter().map(|&i| y0[i].ln()).collect();
    let mut y = vec![0.0; m];
    let act = active.clone();
    let rhs = move |_t: f64, z: &[f64], dz: &mut [f64]| {
        for (q, &i) in act.iter().enumerate() {
            y[i] = z[q].exp();
        }
        let mut phi = 0.0;
        let mut f = [0.0f64; MAX_TASKS];
        for &i in &act {
            let mut s = 0.0;
            for &j in &act {
                s += k[i * m + j] * y[j];
            }
            f[i] = s;
            phi += y[i] * s;
        }
        for (q, &i) in act.iter().enumerate() {
            dz[q] = f[i] - phi;
        }
    };
    let sol = integrate(rhs, 0.0, &z0, t_end, tol)?;
    Ok(Trajectory {
        m,
        repr: Repr::Ode {
            sol,
            active,
            log: true,
        },
    })
}

/// Which closed loop of §6.2.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClosedLoop {
    /// The controlled replicator (the paper's intended closed loop).
    Replicator,
    /// The mean field of the controlled pairwise SSA.
    PairwiseMeanField,
}

/// Integrate a closed-loop ODE of §6.2 in linear coordinates.
///
/// `k0` holds the fixed entries (zero on controlled entries), `g` the signed
/// gain of every controlled entry (zero elsewhere); the controlled entry (i, j)
/// contributes `P_ij = g_ij (Y*_i(t) - Y_i) Y_j`, a fixed one `K0_ij Y_i Y_j`.
///
/// # Errors
/// An integration failure.
#[allow(clippy::too_many_arguments)]
pub fn solve_closed_loop(
    kind: ClosedLoop,
    k0: &[f64],
    g: &[f64],
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<Trajectory> {
    solve_closed_loop_law(kind, k0, g, &[], m, reference, y0, t_end, tol)
}

/// A closed loop of §6.2 under `law = "expression"`: the controlled entry
/// (`controlled[ij]`) contributes `P_ij = K^c_ij(t, Y, Y*) Y_i Y_j` with K^c
/// from the formula (gain `g_ij`, fleet size `nf` for the formula's `n_k` and
/// `N`), a fixed one `K0_ij Y_i Y_j`.
///
/// # Errors
/// An integration failure.
#[allow(clippy::too_many_arguments)]
pub fn solve_closed_loop_formula(
    kind: ClosedLoop,
    k0: &[f64],
    g: &[f64],
    controlled: &[bool],
    law: &crate::model::law::ExprLaw,
    nf: f64,
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<Trajectory> {
    closed_loop(kind, m, reference, y0, t_end, tol, |t, i, j, y, ystar| {
        let q = i * m + j;
        let k = if controlled[q] {
            law.k(
                t,
                (i, j),
                g[q],
                crate::model::law::State::Fractions(y),
                nf,
                ystar,
            )
        } else {
            k0[q]
        };
        k * y[i] * y[j]
    })
}

/// [`solve_closed_loop`] under a saturated law (MODEL.md §12.2): the
/// controlled entry's `K^c_ij = g_ij (Y*_i / Y_i - 1)` is clipped to
/// `[-k_max_ij, k_max_ij]`, so `P_ij = clip(g_ij (Y*_i - Y_i), -k_max_ij Y_i,
/// k_max_ij Y_i) Y_j`. `k_max` holds `M * M` values (infinite where
/// unclipped), or is empty for the paper's law.
///
/// # Errors
/// An integration failure.
#[allow(clippy::too_many_arguments)]
pub fn solve_closed_loop_law(
    kind: ClosedLoop,
    k0: &[f64],
    g: &[f64],
    k_max: &[f64],
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<Trajectory> {
    solve_closed_loop_explore(kind, k0, g, k_max, &[], m, reference, y0, t_end, tol)
}

/// [`solve_closed_loop_law`] with the exploration term of MODEL.md §11.1,
/// `Σ_j (m_ij Y_j − m_ji Y_i)` with `explore[i * m + j] = m_ij` (ODE
/// units), added to either closed loop.
///
/// # Errors
/// An integration failure.
#[allow(clippy::too_many_arguments)]
pub fn solve_closed_loop_explore(
    kind: ClosedLoop,
    k0: &[f64],
    g: &[f64],
    k_max: &[f64],
    explore: &[f64],
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<Trajectory> {
    closed_loop_with(
        kind,
        m,
        reference,
        y0,
        t_end,
        tol,
        explore,
        |_, i, j, y, ystar| {
            let q = i * m + j;
            let mut u = g[q] * (ystar[i] - y[i]);
            if let Some(&km) = k_max.get(q).filter(|v| v.is_finite()) {
                let cap = km * y[i].max(0.0);
                u = u.clamp(-cap, cap);
            }
            u * y[j] + k0[q] * y[i] * y[j]
        },
    )
}

/// Integrate a closed loop of §6.2 in linear coordinates from the pair flow
/// `flow(t, i, j, Y, Y*) = P_ij`.
fn closed_loop<F>(
    kind: ClosedLoop,
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
    flow: F,
) -> Result<Trajectory>
where
    F: FnMut(f64, usize, usize, &[f64], &[f64]) -> f64,
{
    closed_loop_with(kind, m, reference, y0, t_end, tol, &[], flow)
}

/// [`closed_loop`] plus the exploration term of `explore` (empty: none).
#[allow(clippy::too_many_arguments)]
fn closed_loop_with<F>(
    kind: ClosedLoop,
    m: usize,
    reference: &Trajectory,
    y0: &[f64],
    t_end: f64,
    tol: Tolerances,
    explore: &[f64],
    mut flow: F,
) -> Result<Trajectory>
where
    F: FnMut(f64, usize, usize, &[f64], &[f64]) -> f64,
{
    let mut ystar = vec![0.0; m];
    let mut p = vec![0.0; m * m];
    let mut hint = 0usize;
    let rhs = |t: f64, y: &[f64], dy: &mut [f64]| {
        reference.eval_hint(t, &mut ystar, &mut hint);
        for i in 0..m {
            for j in 0..m {
                p[i * m + j] = flow(t, i, j, y, &ystar);
            }
        }
        closed_loop_rhs(kind, &p, y, m, dy);
        if !explore.is_empty() {
            crate::model::explore::explore_term(explore, m, y, dy);
        }
    };
    let sol = integrate(rhs, 0.0, y0, t_end, tol)?;
    Ok(Trajectory {
        m,
        repr: Repr::Ode {
            sol,
            active: (0..m).collect(),
            log: false,
        },
    })
}

/// dY/dt of a closed loop from the pair flows `P_ij` (§6.2).
#[inline]
fn closed_loop_rhs(kind: ClosedLoop, p: &[f64], y: &[f64], m: usize, dy: &mut [f64]) {
    match kind {
        ClosedLoop::Replicator => {
            let phi: f64 = p.iter().sum();
            for i in 0..m {
                let row: f64 = p[i * m..(i + 1) * m].iter().sum();
                dy[i] = row - y[i] * phi;
            }
        }
        ClosedLoop::PairwiseMeanField => {
            for i in 0..m {
                let mut s = 0.0;
                for j in 0..m {
                    if j != i {
                        s += p[i * m + j] - p[j * m + i];
                    }
                }
                dy[i] = s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bounds_hold_the_evaluated_trajectory() {
        // Example 1's replicator and a linear-coordinates closed loop: every
        // evaluated value lies in the bounds of any interval around it, and
        // the bounds of a short interval are tight.
        let k = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
        let y0 = [0.02, 0.49, 0.49];
        let tr = solve_replicator(&k, 3, &y0, 60.0, Tolerances::default()).unwrap();
        let mut state = 0x1234_5678_9abc_def0u64;
        let mut unit = || crate::rng::test_unit(&mut state);
        let (mut lo, mut hi, mut y) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        for _ in 0..2000 {
            let ta = unit() * 62.0 - 1.0;
            let tb = ta + unit() * unit() * 5.0;
            tr.bounds(ta, tb, &mut lo, &mut hi);
            for _ in 0..20 {
                let t = ta + unit() * (tb - ta);
                tr.eval(t, &mut y);
                for i in 0..3 {
                    assert!(
                        lo[i] <= y[i] && y[i] <= hi[i],
                        "t {t} in [{ta}, {tb}]: {lo:?} {y:?} {hi:?}"
                    );
                }
            }
            tr.eval(ta, &mut y);
            tr.bounds(ta, ta, &mut lo, &mut hi);
            for i in 0..3 {
                assert!(lo[i] <= y[i] && y[i] <= hi[i] && hi[i] - lo[i] < 1e-9);
            }
        }
        let pieces = tr.bound_pieces(0.01, 1e-6);
        assert_eq!(pieces.ends.last(), Some(&f64::INFINITY));
        let mut a = 0.0;
        for (p, &b) in pieces.ends.iter().enumerate().take(pieces.ends.len() - 1) {
            assert!(b > a);
            for i in 0..3 {
                assert!(pieces.hi[p * 3 + i] - pieces.lo[p * 3 + i] <= 0.01);
            }
            for q in 0..=10 {
                let t = a + (b - a) * q as f64 / 10.0;
                tr.eval(t, &mut y);
                for (i, &v) in y.iter().enumerate() {
                    assert!(pieces.lo[p * 3 + i] <= v && v <= pieces.hi[p * 3 + i]);
                }
            }
            a = b;
        }
    }

    #[test]
    fn dense_output_matches_exponential() {
        let sol = integrate(
            |_t, x, dx| {
                dx[0] = x[0];
                dx[1] = -2.0 * x[1];
            },
            0.0,
            &[1.0, 1.0],
            5.0,
            Tolerances {
                rtol: 1e-11,
                atol: 1e-13,
            },
        )
        .unwrap();
        let mut out = [0.0; 2];
        for q in 0..=997 {
            let t = q as f64 * 5.0 / 997.0;
            sol.eval(t, &mut out);
            let rel0 = (out[0] - t.exp()).abs() / t.exp();
            let rel1 = (out[1] - (-2.0 * t).exp()).abs() / (-2.0 * t).exp();
            assert!(rel0 < 1e-9 && rel1 < 1e-8, "t={t} rel0={rel0} rel1={rel1}");
        }
    }

    #[test]
    fn a_start_at_an_equilibrium_integrates_to_any_end() {
        // Rock-paper-scissors from its interior equilibrium: the error is 0,
        // the step grows tenfold per step, and the last step covers more
        // than half the span, where `t + (t_end - t)` may round below
        // `t_end` (651.6 and 901.4 did, and were refused as an underflow).
        let k = [0.0, 1.0, -1.0, -1.0, 0.0, 1.0, 1.0, -1.0, 0.0];
        let y0 = [1.0 / 3.0; 3];
        for t_end in [651.6, 901.4, 100.0, 333.3, 777.7, 1e-3, 5e4] {
            let tr = solve_replicator(&k, 3, &y0, t_end, Tolerances::default())
                .unwrap_or_else(|e| panic!("t_end {t_end}: {e}"));
            let mut y = [0.0; 3];
            tr.eval(t_end, &mut y);
            for v in y {
                assert!((v - 1.0 / 3.0).abs() < 1e-12, "t_end {t_end}: {y:?}");
            }
        }
    }

    #[test]
    fn hint_and_search_agree() {
        let sol = integrate(
            |t, _x, dx| dx[0] = t.cos(),
            0.0,
            &[0.0],
            20.0,
            Tolerances::default(),
        )
        .unwrap();
        let mut hint = 0;
        let mut a = [0.0];
        let mut b = [0.0];
        for q in 0..2000 {
            let t = q as f64 * 0.01;
            sol.eval_hint(t, &mut a, &mut hint);
            sol.eval(t, &mut b);
            assert_eq!(a[0], b[0]);
            assert!((a[0] - t.sin()).abs() < 1e-9);
        }
    }
}
