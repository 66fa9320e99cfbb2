//! Adaptive Dormand-Prince 5(4) integration with dense output (Hairer,
//! Norsett and Wanner, *Solving ODEs I*, the `dopri5` continuous extension of
//! order 4), with a monotone cursor for queries in increasing time.

use crate::error::{Error, Result};

/// Tolerances of an integration.
#[derive(Debug, Clone, Copy)]
pub struct Tolerances {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance.
    pub atol: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            rtol: 1e-11,
            atol: 1e-13,
        }
    }
}

// Dormand-Prince 5(4) tableau.
const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;
const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;
const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// A solution with dense output over `[t0, t_end]`.
#[derive(Debug, Clone)]
pub struct DenseSolution {
    pub(super) dim: usize,
    /// Start time of each step; `starts.len()` = number of steps.
    pub(super) starts: Vec<f64>,
    /// Step sizes.
    pub(super) steps: Vec<f64>,
    /// Five coefficient vectors per step, `5 * dim` values per step.
    pub(super) coef: Vec<f64>,
    pub(super) t0: f64,
    pub(super) t_end: f64,
    /// The state at `t0` (for zero-length solutions).
    pub(super) x0: Vec<f64>,
    /// Number of accepted and rejected steps.
    pub accepted: usize,
    /// Number of rejected steps.
    pub rejected: usize,
}

impl DenseSolution {
    /// Dimension of the state.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The solution of the sums `x_k + x_{k + d/2}` of a state made of two
    /// halves (a task's active and busy robots, MODEL.md §14.1): each
    /// step's dense output is linear in its coefficients, so the same steps
    /// with the halves' coefficients added. Its bounds are those of the sum.
    ///
    /// # Panics
    /// An odd dimension (a caller's error).
    pub fn summed_halves(&self) -> DenseSolution {
        assert!(
            self.dim.is_multiple_of(2),
            "two halves need an even dimension"
        );
        let (d, h) = (self.dim, self.dim / 2);
        let coef = self
            .coef
            .chunks_exact(d)
            .flat_map(|row| (0..h).map(move |k| row[k] + row[h + k]))
            .collect();
        DenseSolution {
            dim: h,
            starts: self.starts.clone(),
            steps: self.steps.clone(),
            coef,
            t0: self.t0,
            t_end: self.t_end,
            x0: (0..h).map(|k| self.x0[k] + self.x0[h + k]).collect(),
            accepted: self.accepted,
            rejected: self.rejected,
        }
    }
    /// End time.
    pub fn t_end(&self) -> f64 {
        self.t_end
    }

    /// Step index containing `t` (clamped to the solution's interval).
    #[inline]
    pub(super) fn step_index(&self, t: f64) -> usize {
        match self
            .starts
            .binary_search_by(|s| s.partial_cmp(&t).unwrap_or(std::cmp::Ordering::Less))
        {
            Ok(i) => i,
            Err(0) => 0,
            Err(i) => i - 1,
        }
    }

    /// Evaluate the state at `t` into `out` (clamped to `[t0, t_end]`).
    pub fn eval(&self, t: f64, out: &mut [f64]) {
        let mut hint = 0;
        self.eval_hint(t, out, &mut hint);
    }

    /// Evaluate with a step hint, for monotone queries (amortised O(1)).
    #[inline]
    pub fn eval_hint(&self, t: f64, out: &mut [f64], hint: &mut usize) {
        let d = self.dim;
        if self.starts.is_empty() {
            out[..d].copy_from_slice(&self.x0);
            return;
        }
        let (i, theta) = self.locate(t, hint);
        for (k, o) in out[..d].iter_mut().enumerate() {
            *o = self.horner(i, theta, k);
        }
    }

    /// Component `k` of the state at `t`, exactly as [`DenseSolution::eval_hint`]
    /// computes it.
    #[inline]
    pub fn eval_one(&self, t: f64, k: usize, hint: &mut usize) -> f64 {
        if self.starts.is_empty() {
            return self.x0[k];
        }
        let (i, theta) = self.locate(t, hint);
        self.horner(i, theta, k)
    }

    /// Move the cursor `hint` to the step holding `t`, as a query at `t`
    /// would.
    pub(super) fn cursor(&self, t: f64, hint: &mut usize) {
        if !self.starts.is_empty() {
            self.locate(t, hint);
        }
    }

    /// The step holding `t` (clamped to the solution's interval) and the
    /// position in it, from the cursor `hint`: the hint's step, else a
    /// galloping search forward from it (queries that move on by many steps
    /// cost the logarithm of the distance), else a search of every step.
    #[inline]
    fn locate(&self, t: f64, hint: &mut usize) -> (usize, f64) {
        let t = t.clamp(self.t0, self.t_end);
        let s = &self.starts;
        let n = s.len();
        let mut i = (*hint).min(n - 1);
        if !(s[i] <= t) {
            i = self.step_index(t);
        } else {
            i = super::gallop(s, i, t);
        }
        *hint = i;
        (i, ((t - s[i]) / self.steps[i]).clamp(0.0, 1.0))
    }

    /// Component `k` of step `i`'s dense-output polynomial at `theta`.
    #[inline(always)]
    fn horner(&self, i: usize, theta: f64, k: usize) -> f64 {
        let d = self.dim;
        let th1 = 1.0 - theta;
        let c = &self.coef[i * 5 * d..(i + 1) * 5 * d];
        let (r1, r2, r3, r4, r5) = (c[k], c[d + k], c[2 * d + k], c[3 * d + k], c[4 * d + k]);
        r1 + theta * (r2 + th1 * (r3 + theta * (r4 + th1 * r5)))
    }
}

impl DenseSolution {
    /// Bounds of every component over `t` in `[ta, tb]` within step `i`, as
    /// [`DenseSolution::eval_hint`] evaluates it there (the same `theta`):
    /// the hull of the Bernstein coefficients of the step's quartic in
    /// `theta`, widened by a margin for the rounding of the evaluation.
    pub(super) fn step_hull(&self, i: usize, ta: f64, tb: f64, lo: &mut [f64], hi: &mut [f64]) {
        let d = self.dim;
        let th = |t: f64| ((t - self.starts[i]) / self.steps[i]).clamp(0.0, 1.0);
        let (a, b) = (th(ta), th(tb));
        let w = b - a;
        let c = &self.coef[i * 5 * d..(i + 1) * 5 * d];
        for k in 0..d {
            let r = [c[k], c[d + k], c[2 * d + k], c[3 * d + k], c[4 * d + k]];
            // r1 + u (r2 + (1-u) (r3 + u (r4 + (1-u) r5))) in powers of u.
            let mut p = [
                r[0],
                r[1] + r[2],
                -r[2] + r[3] + r[4],
                -r[3] - 2.0 * r[4],
                r[4],
            ];
            // Taylor shift to u = a + w v (Horner), then powers of v.
            for j in 0..4 {
                for q in (j..4).rev() {
                    p[q] += a * p[q + 1];
                }
            }
            let mut wk = 1.0;
            for v in p.iter_mut() {
                *v *= wk;
                wk *= w;
            }
            // Bernstein coefficients of degree 4: b_i = sum_k C(i,k)/C(4,k) p_k.
            const F: [[f64; 5]; 5] = [
                [1.0, 0.0, 0.0, 0.0, 0.0],
                [1.0, 0.25, 0.0, 0.0, 0.0],
                [1.0, 0.5, 1.0 / 6.0, 0.0, 0.0],
                [1.0, 0.75, 0.5, 0.25, 0.0],
                [1.0, 1.0, 1.0, 1.0, 1.0],
            ];
            let (mut mn, mut mx) = (f64::INFINITY, f64::NEG_INFINITY);
            for row in &F {
                let bi: f64 = row.iter().zip(&p).map(|(f, v)| f * v).sum();
                mn = mn.min(bi);
                mx = mx.max(bi);
            }
            // The rounding of the evaluation and of the above: far below
            // 1e-12 of the size of the terms.
            let scale: f64 =
                r.iter().map(|v| v.abs()).sum::<f64>() + p.iter().map(|v| v.abs()).sum::<f64>();
            let margin = 1e-12 * scale + 1e-300;
            lo[k] = mn - margin;
            hi[k] = mx + margin;
        }
    }

    /// Bounds of every component over `[ta, tb]` (clamped to the solution's
    /// interval, as [`DenseSolution::eval`] clamps).
    pub(super) fn hull(&self, ta: f64, tb: f64, lo: &mut [f64], hi: &mut [f64]) {
        let d = self.dim;
        if self.starts.is_empty() {
            lo[..d].copy_from_slice(&self.x0);
            hi[..d].copy_from_slice(&self.x0);
            return;
        }
        let ta = ta.clamp(self.t0, self.t_end);
        let tb = tb.clamp(self.t0, self.t_end).max(ta);
        let (i0, i1) = (self.step_index(ta), self.step_index(tb));
        let mut l = [0.0f64; 64];
        let mut h = [0.0f64; 64];
        lo[..d].fill(f64::INFINITY);
        hi[..d].fill(f64::NEG_INFINITY);
        for i in i0..=i1 {
            let a = if i == i0 { ta } else { self.starts[i] };
            let b = if i == i1 { tb } else { self.starts[i + 1] };
            self.step_hull(i, a, b, &mut l[..d], &mut h[..d]);
            for k in 0..d {
                lo[k] = lo[k].min(l[k]);
                hi[k] = hi[k].max(h[k]);
            }
        }
    }
}

/// Integrate `dx/dt = f(t, x)` from `t0` to `t_end` with dense output.
///
/// # Errors
/// Step-size underflow, a non-finite state, or more than 10^7 steps.
pub fn integrate<F>(
    mut f: F,
    t0: f64,
    x0: &[f64],
    t_end: f64,
    tol: Tolerances,
) -> Result<DenseSolution>
where
    F: FnMut(f64, &[f64], &mut [f64]),
{
    let d = x0.len();
    let mut sol = DenseSolution {
        dim: d,
        starts: Vec::new(),
        steps: Vec::new(),
        coef: Vec::new(),
        t0,
        t_end,
        x0: x0.to_vec(),
        accepted: 0,
        rejected: 0,
    };
    if !(t_end > t0) || d == 0 {
        return Ok(sol);
    }
    let mut x = x0.to_vec();
    let mut k1 = vec![0.0; d];
    let mut k2 = vec![0.0; d];
    let mut k3 = vec![0.0; d];
    let mut k4 = vec![0.0; d];
    let mut k5 = vec![0.0; d];
    let mut k6 = vec![0.0; d];
    let mut k7 = vec![0.0; d];
    let mut xs = vec![0.0; d];
    let mut x1 = vec![0.0; d];
    f(t0, &x, &mut k1);
    // Initial step (Hairer's heuristic, simplified).
    let scale = |v: f64| tol.atol + tol.rtol * v.abs();
    let d0 = (x.iter().map(|&v| (v / scale(v)).powi(2)).sum::<f64>() / d as f64).sqrt();
    let d1 = (x
        .iter()
        .zip(&k1)
        .map(|(&v, &dv)| (dv / scale(v)).powi(2))
        .sum::<f64>()
        / d as f64)
        .sqrt();
    let mut h = if d0 < 1e-5 || d1 < 1e-5 {
        1e-6
    } else {
        0.01 * d0 / d1
    };
    h = h.min(t_end - t0);
    let mut t = t0;
    let mut last_fac_err = 1e-4_f64;
    let max_steps = 2_000_000usize;
    while t < t_end {
        if sol.accepted + sol.rejected > max_steps {
            return Err(Error::Numerical {
                topic: "ode".into(),
                msg: format!("more than {max_steps} steps before t = {t_end}"),
            });
        }
        // The step that ends the integration: `t + (t_end - t)` may round
        // below `t_end` when the step covers more than half of the span (a
        // start at an equilibrium, where h grows tenfold per step), so an
        // accepted last step sets `t_end` itself.
        let last = t + h > t_end || t_end - (t + h) < 1e-12 * t_end.abs().max(1.0);
        if last {
            h = t_end - t;
        }
        for q in 0..d {
            xs[q] = x[q] + h * A21 * k1[q];
        }
        f(t + C2 * h, &xs, &mut k2);
        for q in 0..d {
            xs[q] = x[q] + h * (A31 * k1[q] + A32 * k2[q]);
        }
        f(t + C3 * h, &xs, &mut k3);
        for q in 0..d {
            xs[q] = x[q] + h * (A41 * k1[q] + A42 * k2[q] + A43 * k3[q]);
        }
        f(t + C4 * h, &xs, &mut k4);
        for q in 0..d {
            xs[q] = x[q] + h * (A51 * k1[q] + A52 * k2[q] + A53 * k3[q] + A54 * k4[q]);
        }
        f(t + C5 * h, &xs, &mut k5);
        for q in 0..d {
            xs[q] =
                x[q] + h * (A61 * k1[q] + A62 * k2[q] + A63 * k3[q] + A64 * k4[q] + A65 * k5[q]);
        }
        f(t + h, &xs, &mut k6);
        for q in 0..d {
            x1[q] =
                x[q] + h * (A71 * k1[q] + A73 * k3[q] + A74 * k4[q] + A75 * k5[q] + A76 * k6[q]);
        }
        f(t + h, &x1, &mut k7);
        let mut err = 0.0;
        for q in 0..d {
            let e =
                h * (E1 * k1[q] + E3 * k3[q] + E4 * k4[q] + E5 * k5[q] + E6 * k6[q] + E7 * k7[q]);
            let sc = tol.atol + tol.rtol * x[q].abs().max(x1[q].abs());
            err += (e / sc) * (e / sc);
        }
        let err = (err / d as f64).sqrt();
        if !err.is_finite() {
            h *= 0.1;
            sol.rejected += 1;
            if h < 1e-14 * t.abs().max(1.0) {
                return Err(Error::Numerical {
                    topic: "ode".into(),
                    msg: format!("non-finite state near t = {t}"),
                });
            }
            continue;
        }
        if err <= 1.0 {
            // Accept: store the dense-output coefficients of this step.
            sol.starts.push(t);
            sol.steps.push(h);
            let base = sol.coef.len();
            sol.coef.resize(base + 5 * d, 0.0);
            let c = &mut sol.coef[base..];
            for q in 0..d {
                let ydiff = x1[q] - x[q];
                let bspl = h * k1[q] - ydiff;
                c[q] = x[q];
                c[d + q] = ydiff;
                c[2 * d + q] = bspl;
                c[3 * d + q] = ydiff - h * k7[q] - bspl;
                c[4 * d + q] = h
                    * (D1 * k1[q] + D3 * k3[q] + D4 * k4[q] + D5 * k5[q] + D6 * k6[q] + D7 * k7[q]);
            }
            sol.accepted += 1;
            t = if last { t_end } else { t + h };
            std::mem::swap(&mut x, &mut x1);
            std::mem::swap(&mut k1, &mut k7);
            // PI step-size control (Gustafsson), as in dopri5.
            let fac = (err.max(1e-10)).powf(0.17) / last_fac_err.powf(0.04);
            last_fac_err = err.max(1e-4);
            h *= (0.9 / fac).clamp(0.2, 10.0);
        } else {
            sol.rejected += 1;
            h *= (0.9 * err.powf(-0.2)).max(0.2);
        }
        if t < t_end && h < 1e-14 * t.abs().max(1.0) {
            return Err(Error::Numerical {
                topic: "ode".into(),
                msg: format!("step size underflow at t = {t}"),
            });
        }
    }
    Ok(sol)
}
