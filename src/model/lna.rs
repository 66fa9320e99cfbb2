//! The linear noise approximation (LNA) of a density-dependent task-switching
//! network (MODEL.md §13; van Kampen, *Stochastic Processes in Physics and
//! Chemistry*, ch. X; Kurtz 1971 for the density-dependent setting).
//!
//! Every channel r moves one robot, `ν_r = e_winner − e_loser`, at rate
//! `N·β_r(t, y)` on the reference clock (y = n/N). The mean follows
//! `dy/dt = F(t, y) = Σ_r ν_r β_r`, and `√N (Y − y)` is approximately Gaussian
//! with covariance C: `dC/dt = J C + C Jᵀ + B`, `J = ∂F/∂y`,
//! `B = Σ_r ν_r ν_rᵀ β_r`, `C(0) = 0` (fixed initial counts). So
//! `Var Y_i ≈ C_ii/N` and `Cov(Y_i, Y_j) ≈ C_ij/N`.
//!
//! The joint system (M means and the full M×M covariance) is integrated with
//! the project's Dormand-Prince solver ([`integrate`]). The covariance
//! right-hand side is computed as `P_ij + P_ji + B_ij` with `P = J C`, which
//! is symmetric to the last bit, so C stays exactly symmetric; `C·1 = 0` and
//! `Σ y = 1` are invariants of the equations (every `ν_r` sums to 0) and hold
//! to rounding.
//!
//! The controlled channel of MODEL.md §6.3 ([`Beta::Ctrl`]) has a kink at
//! `y_i = y*_i`; see its documentation for the derivative convention. A
//! solution with such a channel is flagged [`LnaSolution::approximate`].
//!
//! This module knows nothing of specs, engines or files: it takes a network
//! and returns moments.

use crate::error::{Error, Result};
use crate::model::ode::{integrate, Tolerances, Trajectory};
use crate::model::{validate_simplex, Model};
use std::sync::Arc;

/// The propensity form of one channel, per robot count N, on the reference
/// clock: the channel fires at rate `N·β(t, y)` with y the fractions.
#[derive(Debug, Clone, PartialEq)]
pub enum Beta {
    /// `c·y[a]·y[b]`: pairwise mass action (MODEL.md §4); `a != b` are the
    /// two tasks that meet, `c >= 0` in ODE units.
    Pair {
        /// Rate constant (ODE units, `|K_ij|` for consistent rates).
        c: f64,
        /// First task of the meeting pair.
        a: usize,
        /// Second task of the meeting pair.
        b: usize,
    },
    /// `y[i]·y[l]·Σ_j w[j]·y[j]`: triadic imitation with replacement
    /// (MODEL.md §5), `i != l`, `w` has M entries `>= 0`.
    Triad {
        /// The model robot's task.
        i: usize,
        /// The focal robot's task.
        l: usize,
        /// Context weights, `w[j] = (K_ij − K_lj)_+`.
        w: Vec<f64>,
    },
    /// `c·y[j]`: first order, e.g. exploration "a j-robot becomes i"
    /// (MODEL.md §11), `c >= 0`.
    Linear {
        /// Rate per robot (ODE units).
        c: f64,
        /// The task whose robots switch.
        j: usize,
    },
    /// The controlled pairwise entry (i, j) of MODEL.md §6.3 and §12.2:
    /// magnitude `min(|g|·|d|, k_max·y_i)·y_j` with `d = y*_i(t) − y_i`
    /// (`k_max = +∞` for the paper's law), from the system's reference.
    /// Direction: winner i, loser j when `g·d >= 0`, else winner j, loser i.
    /// The channel's `winner`/`loser` must be `i`/`j`.
    ///
    /// The drift contribution is `clip(g·d, ±k_max·y_i)·y_j·(e_i − e_j)`: the
    /// sign flip of the direction cancels the kink of `|d|`, so F is smooth at
    /// `d = 0`, and only B keeps the kink there (B enters the LNA without
    /// being differentiated). Derivatives are taken one-sided in the
    /// direction of the current error: at `d = 0` from the side where the
    /// direction is still "winner i" (`sign d = sign g`), which is the true
    /// derivative of F; at the saturation switch `|g|·|d| = k_max·y_i` from
    /// the unsaturated side. A solution with a `Ctrl` channel is flagged
    /// approximate.
    Ctrl {
        /// The task whose error drives the channel.
        i: usize,
        /// The partner task.
        j: usize,
        /// The gain `G_ij` (ODE units).
        g: f64,
        /// The saturation `k_max >= 0` of §12.2 (`f64::INFINITY`: none).
        k_max: f64,
    },
}

/// One channel: a `loser` robot becomes `winner` at rate `N·beta`.
#[derive(Debug, Clone, PartialEq)]
pub struct Channel {
    /// The task that gains a robot (for [`Beta::Ctrl`]: `i`, the direction
    /// when `g·d >= 0`).
    pub winner: usize,
    /// The task that loses a robot (for [`Beta::Ctrl`]: `j`).
    pub loser: usize,
    /// The propensity form.
    pub beta: Beta,
}

/// A network for the LNA: M tasks, its channels and, for controlled
/// channels, the reference `Y*(t)`.
#[derive(Debug, Clone)]
pub struct LnaSystem {
    /// Number of tasks M.
    pub m: usize,
    /// The channels.
    pub channels: Vec<Channel>,
    /// The reference `Y*(t)` on the reference clock: required when a
    /// [`Beta::Ctrl`] channel is present, unused otherwise.
    pub reference: Option<Arc<Trajectory>>,
}

/// The LNA moments at the requested output times.
#[derive(Debug, Clone, PartialEq)]
pub struct LnaSolution {
    /// Number of tasks M.
    pub m: usize,
    /// The output times given to [`LnaSystem::solve`].
    pub times: Vec<f64>,
    /// The mean `y(t_k)`, `times.len() × m`, row-major.
    pub mean: Vec<f64>,
    /// The covariance `C(t_k)` of `√N (Y − y)` (not divided by N),
    /// `times.len() × m × m`, row-major per time.
    pub cov: Vec<f64>,
    /// True when a [`Beta::Ctrl`] channel was present (the LNA of a
    /// non-differentiable propensity, MODEL.md §13).
    pub approximate: bool,
}

/// The pairwise network of `model` by the sign rule (MODEL.md §4, §13) with
/// consistent rates: one [`Beta::Pair`] channel with `c = |K_ij|` per edge.
/// For explicit per-pair rates `c_ij` (per unit τ), scale `c` to `N·c_ij/s`.
pub fn pairwise_channels(model: &Model) -> Vec<Channel> {
    model
        .pair_reactions()
        .into_iter()
        .map(|r| Channel {
            winner: r.winner,
            loser: r.loser,
            beta: Beta::Pair {
                c: r.magnitude,
                a: r.entry.0,
                b: r.entry.1,
            },
        })
        .collect()
}

/// The triadic network of `model` with replacement (MODEL.md §5, §13): for
/// every ordered `l != i` with some `(K_ij − K_lj)_+ > 0`, "an l-robot
/// switches to i" with `w_j = (K_ij − K_lj)_+`. Its mean field is the
/// replicator with K.
pub fn triadic_channels(model: &Model) -> Vec<Channel> {
    let m = model.m;
    let mut out = Vec::new();
    for i in 0..m {
        for l in 0..m {
            if i == l {
                continue;
            }
            let w: Vec<f64> = (0..m)
                .map(|j| (model.kij(i, j) - model.kij(l, j)).max(0.0))
                .collect();
            if w.iter().any(|&v| v > 0.0) {
                out.push(Channel {
                    winner: i,
                    loser: l,
                    beta: Beta::Triad { i, l, w },
                });
            }
        }
    }
    out
}

/// The effective move of one channel at a point: `loser` becomes `winner`
/// at rate `rate` (>= 0 on the simplex).
struct Move {
    winner: usize,
    loser: usize,
    rate: f64,
}

impl LnaSystem {
    /// Check the system: M >= 2, every index below M, `winner != loser`,
    /// finite non-negative rates and weights, `Ctrl` channels oriented
    /// `winner = i`, `loser = j`, and a reference of M tasks when a `Ctrl`
    /// channel is present.
    ///
    /// # Errors
    /// [`Error::Invalid`] naming the channel (`lna.channels[r]`) and what is
    /// wrong with it.
    pub fn validate(&self) -> Result<()> {
        let m = self.m;
        if m < 2 {
            return Err(Error::invalid(
                "lna.m",
                format!("an LNA needs at least 2 tasks, got {m}"),
            ));
        }
        let mut has_ctrl = false;
        for (r, ch) in self.channels.iter().enumerate() {
            let topic = format!("lna.channels[{r}]");
            let idx = |name: &str, v: usize| -> Result<()> {
                if v >= m {
                    Err(Error::invalid(
                        topic.clone(),
                        format!("index {name} = {v} is out of range; tasks are 0..{}", m - 1),
                    ))
                } else {
                    Ok(())
                }
            };
            let rate = |name: &str, v: f64| -> Result<()> {
                if !v.is_finite() || v < 0.0 {
                    Err(Error::invalid(
                        topic.clone(),
                        format!("rate {name} = {v} must be finite and non-negative"),
                    ))
                } else {
                    Ok(())
                }
            };
            idx("winner", ch.winner)?;
            idx("loser", ch.loser)?;
            if ch.winner == ch.loser {
                return Err(Error::invalid(
                    topic,
                    format!(
                        "winner == loser (= {}): a channel must move a robot between two tasks",
                        ch.winner
                    ),
                ));
            }
            match &ch.beta {
                Beta::Pair { c, a, b } => {
                    idx("a", *a)?;
                    idx("b", *b)?;
                    if a == b {
                        return Err(Error::invalid(
                            topic,
                            format!("a pair channel needs two different tasks, got a = b = {a}"),
                        ));
                    }
                    rate("c", *c)?;
                }
                Beta::Triad { i, l, w } => {
                    idx("i", *i)?;
                    idx("l", *l)?;
                    if i == l {
                        return Err(Error::invalid(
                            topic,
                            format!("a triad channel needs i != l, got i = l = {i}"),
                        ));
                    }
                    if w.len() != m {
                        return Err(Error::invalid(
                            topic,
                            format!("triad weights w have {} entries for {m} tasks", w.len()),
                        ));
                    }
                    for (q, &v) in w.iter().enumerate() {
                        rate(&format!("w[{q}]"), v)?;
                    }
                }
                Beta::Linear { c, j } => {
                    idx("j", *j)?;
                    rate("c", *c)?;
                }
                Beta::Ctrl { i, j, g, k_max } => {
                    idx("i", *i)?;
                    idx("j", *j)?;
                    if (ch.winner, ch.loser) != (*i, *j) {
                        return Err(Error::invalid(
                            topic,
                            format!(
                                "a ctrl channel ({i}, {j}) must have winner = {i} and loser = {j} (the direction when g·d >= 0), got winner = {} and loser = {}",
                                ch.winner, ch.loser
                            ),
                        ));
                    }
                    if !g.is_finite() {
                        return Err(Error::invalid(
                            topic,
                            format!("gain g = {g} must be finite"),
                        ));
                    }
                    if k_max.is_nan() || *k_max < 0.0 {
                        return Err(Error::invalid(
                            topic,
                            format!(
                                "saturation k_max = {k_max} must be non-negative (infinity: none)"
                            ),
                        ));
                    }
                    has_ctrl = true;
                }
            }
        }
        if has_ctrl {
            match &self.reference {
                None => {
                    return Err(Error::invalid(
                        "lna.reference",
                        "a ctrl channel needs the reference Y*(t), but none was given",
                    ))
                }
                Some(r) if r.m() != m => {
                    return Err(Error::invalid(
                        "lna.reference",
                        format!("the reference has {} tasks, the network {m}", r.m()),
                    ))
                }
                Some(_) => {}
            }
        }
        Ok(())
    }

    /// True when a [`Beta::Ctrl`] channel is present.
    pub fn has_ctrl(&self) -> bool {
        self.channels
            .iter()
            .any(|c| matches!(c.beta, Beta::Ctrl { .. }))
    }

    /// Solve the LNA from `y0` (fixed initial fractions, `C(0) = 0`) at time
    /// 0 and report the moments at `times`.
    ///
    /// # Errors
    /// [`Error::Invalid`] for an invalid system ([`LnaSystem::validate`]), a
    /// `y0` that is not on the simplex, `times` that are empty, non-finite,
    /// negative or not strictly increasing, or bad tolerances;
    /// [`Error::Numerical`] when the integration fails.
    pub fn solve(&self, y0: &[f64], times: &[f64], tol: Tolerances) -> Result<LnaSolution> {
        self.validate()?;
        let m = self.m;
        validate_simplex(y0, m, "lna.y0")?;
        if times.is_empty() {
            return Err(Error::invalid("lna.times", "no output times given"));
        }
        for (k, &t) in times.iter().enumerate() {
            if !t.is_finite() || t < 0.0 {
                return Err(Error::invalid(
                    "lna.times",
                    format!("times[{k}] = {t}; output times must be finite and >= 0"),
                ));
            }
            if k > 0 && !(t > times[k - 1]) {
                return Err(Error::invalid(
                    "lna.times",
                    format!(
                        "times must be strictly increasing, but times[{k}] = {t} follows times[{}] = {}",
                        k - 1,
                        times[k - 1]
                    ),
                ));
            }
        }
        if !(tol.rtol.is_finite() && tol.rtol > 0.0 && tol.atol.is_finite() && tol.atol >= 0.0) {
            return Err(Error::invalid(
                "lna.tolerances",
                format!(
                    "rtol = {} must be finite and > 0, atol = {} finite and >= 0",
                    tol.rtol, tol.atol
                ),
            ));
        }

        let mm = m * m;
        let mut x0 = vec![0.0; m + mm];
        x0[..m].copy_from_slice(y0);
        let t_end = times[times.len() - 1];
        // Buffers of the right-hand side, allocated once.
        let mut jac = vec![0.0; mm];
        let mut b = vec![0.0; mm];
        let mut p = vec![0.0; mm];
        let mut hint = 0usize;
        let rhs = |t: f64, x: &[f64], dx: &mut [f64]| {
            let (y, c) = x.split_at(m);
            let (dy, dc) = dx.split_at_mut(m);
            self.eval_into(t, y, &mut hint, dy, Some(&mut jac), Some(&mut b));
            // P = J C.
            for r in 0..m {
                let jr = &jac[r * m..(r + 1) * m];
                let pr = &mut p[r * m..(r + 1) * m];
                pr.fill(0.0);
                for (q, &jv) in jr.iter().enumerate() {
                    if jv != 0.0 {
                        let cq = &c[q * m..(q + 1) * m];
                        for (pv, &cv) in pr.iter_mut().zip(cq) {
                            *pv += jv * cv;
                        }
                    }
                }
            }
            for r in 0..m {
                for s in 0..m {
                    dc[r * m + s] = p[r * m + s] + p[s * m + r] + b[r * m + s];
                }
            }
        };
        let sol = integrate(rhs, 0.0, &x0, t_end, tol)?;

        let mut mean = Vec::with_capacity(times.len() * m);
        let mut cov = Vec::with_capacity(times.len() * mm);
        let mut x = vec![0.0; m + mm];
        let mut h = 0usize;
        for (k, &t) in times.iter().enumerate() {
            sol.eval_hint(t, &mut x, &mut h);
            if let Some(q) = x.iter().position(|v| !v.is_finite()) {
                return Err(Error::Numerical {
                    topic: "lna".into(),
                    msg: format!("non-finite state component {q} at times[{k}] = {t}"),
                });
            }
            mean.extend_from_slice(&x[..m]);
            cov.extend_from_slice(&x[m..]);
        }
        Ok(LnaSolution {
            m,
            times: times.to_vec(),
            mean,
            cov,
            approximate: self.has_ctrl(),
        })
    }

    /// The drift `F(t, y) = Σ_r ν_r β_r(t, y)` into `f` (length M).
    ///
    /// # Panics
    /// When the system is not valid ([`LnaSystem::validate`]) or a buffer
    /// does not have M entries.
    pub fn drift(&self, t: f64, y: &[f64], f: &mut [f64]) {
        let mut hint = 0;
        self.eval_into(t, y, &mut hint, f, None, None);
    }

    /// The Jacobian `J = ∂F/∂y` into `j` (M×M, row-major, `j[r*M + q]` =
    /// ∂F_r/∂y_q), with the one-sided convention of [`Beta::Ctrl`].
    ///
    /// # Panics
    /// As [`LnaSystem::drift`]; `j` must have M×M entries.
    pub fn jacobian(&self, t: f64, y: &[f64], j: &mut [f64]) {
        let mut hint = 0;
        let mut f = vec![0.0; self.m];
        self.eval_into(t, y, &mut hint, &mut f, Some(j), None);
    }

    /// The diffusion matrix `B = Σ_r ν_r ν_rᵀ β_r(t, y)` into `b` (M×M,
    /// row-major).
    ///
    /// # Panics
    /// As [`LnaSystem::drift`]; `b` must have M×M entries.
    pub fn diffusion(&self, t: f64, y: &[f64], b: &mut [f64]) {
        let mut hint = 0;
        let mut f = vec![0.0; self.m];
        self.eval_into(t, y, &mut hint, &mut f, None, Some(b));
    }

    /// F into `f` and, when given, J into `jac` and B into `b`; `hint` is the
    /// reference's cursor. Allocation-free.
    fn eval_into(
        &self,
        t: f64,
        y: &[f64],
        hint: &mut usize,
        f: &mut [f64],
        mut jac: Option<&mut [f64]>,
        mut b: Option<&mut [f64]>,
    ) {
        let m = self.m;
        assert!(
            y.len() == m && f.len() == m,
            "LnaSystem: y and f must have m = {m} entries"
        );
        f.fill(0.0);
        if let Some(j) = jac.as_deref_mut() {
            assert!(
                j.len() == m * m,
                "LnaSystem: the Jacobian needs m*m entries"
            );
            j.fill(0.0);
        }
        if let Some(b) = b.as_deref_mut() {
            assert!(b.len() == m * m, "LnaSystem: B needs m*m entries");
            b.fill(0.0);
        }
        for ch in &self.channels {
            let ystar_i = match ch.beta {
                Beta::Ctrl { i, .. } => self
                    .reference
                    .as_ref()
                    .expect("LnaSystem: a ctrl channel needs a reference (see validate)")
                    .eval_one(t, i, hint),
                _ => 0.0,
            };
            let mv = channel_move(ch, y, ystar_i, jac.as_deref_mut(), m);
            f[mv.winner] += mv.rate;
            f[mv.loser] -= mv.rate;
            if let Some(b) = b.as_deref_mut() {
                let (w, l) = (mv.winner, mv.loser);
                b[w * m + w] += mv.rate;
                b[l * m + l] += mv.rate;
                b[w * m + l] -= mv.rate;
                b[l * m + w] -= mv.rate;
            }
        }
    }
}

/// The move of channel `ch` at `y` (with `ystar_i` = `y*_i(t)` for a `Ctrl`
/// channel) and, when `jac` is given, the gradient of its rate added to the
/// winner's row and subtracted from the loser's.
fn channel_move(ch: &Channel, y: &[f64], ystar_i: f64, jac: Option<&mut [f64]>, m: usize) -> Move {
    let (winner, loser, rate) = match &ch.beta {
        Beta::Pair { c, a, b } => {
            if let Some(j) = jac {
                let mut add = |q: usize, v: f64| {
                    j[ch.winner * m + q] += v;
                    j[ch.loser * m + q] -= v;
                };
                add(*a, c * y[*b]);
                add(*b, c * y[*a]);
            }
            (ch.winner, ch.loser, c * y[*a] * y[*b])
        }
        Beta::Triad { i, l, w } => {
            let s: f64 = w.iter().zip(y).map(|(wv, yv)| wv * yv).sum();
            let yil = y[*i] * y[*l];
            if let Some(j) = jac {
                let mut add = |q: usize, v: f64| {
                    j[ch.winner * m + q] += v;
                    j[ch.loser * m + q] -= v;
                };
                for (q, &wq) in w.iter().enumerate() {
                    if wq != 0.0 {
                        add(q, yil * wq);
                    }
                }
                add(*i, y[*l] * s);
                add(*l, y[*i] * s);
            }
            (ch.winner, ch.loser, yil * s)
        }
        Beta::Linear { c, j: src } => {
            if let Some(j) = jac {
                j[ch.winner * m + src] += c;
                j[ch.loser * m + src] -= c;
            }
            (ch.winner, ch.loser, c * y[*src])
        }
        Beta::Ctrl { i, j: jj, g, k_max } => {
            let (i, jj, g, k_max) = (*i, *jj, *g, *k_max);
            let d = ystar_i - y[i];
            // Direction: winner i when g·d >= 0 (d = 0 included).
            let forward = g * d >= 0.0;
            let sigma = if forward { 1.0 } else { -1.0 };
            let lin = g.abs() * d.abs();
            let cap = if k_max.is_infinite() {
                f64::INFINITY
            } else {
                k_max * y[i]
            };
            // At the switch lin == cap: the unsaturated branch.
            let saturated = lin > cap;
            let mag = if saturated { cap } else { lin };
            if let Some(jm) = jac {
                // Gradient of the signed drift factor sigma·mag·y_j, added
                // to row i and subtracted from row j (the channel's own
                // orientation), which is the same as the rate's gradient on
                // the effective winner's row.
                let (di, dj) = if saturated {
                    (sigma * k_max * y[jj], sigma * cap)
                } else {
                    // sigma·|g|·|d| = g·d on both sides (at d = 0 taken from
                    // the side sign d = sign g, where sigma = +1).
                    (-g * y[jj], g * d)
                };
                jm[i * m + i] += di;
                jm[jj * m + i] -= di;
                jm[i * m + jj] += dj;
                jm[jj * m + jj] -= dj;
            }
            let rate = mag * y[jj];
            if forward {
                (i, jj, rate)
            } else {
                (jj, i, rate)
            }
        }
    };
    Move {
        winner,
        loser,
        rate,
    }
}

impl LnaSolution {
    /// The mean `y(t_k)` (M values).
    pub fn mean_at(&self, k: usize) -> &[f64] {
        &self.mean[k * self.m..(k + 1) * self.m]
    }

    /// The covariance `C(t_k)` (M×M, row-major, not divided by N).
    pub fn cov_at(&self, k: usize) -> &[f64] {
        let mm = self.m * self.m;
        &self.cov[k * mm..(k + 1) * mm]
    }

    /// Predicted `Var Y_i(t_k) ≈ C_ii(t_k)/N` for N robots.
    pub fn var(&self, k: usize, i: usize, n: f64) -> f64 {
        self.cov_y(k, i, i, n)
    }

    /// Whether the prediction for task `i` at `t_k` can be that of a
    /// fraction of N robots: the mean in [0, 1] and the variance at most
    /// `y (1 - y)`, the largest a quantity in [0, 1] with mean y can have
    /// (Bhatia-Davis), each within 1e-9. Past it the LNA has left its
    /// range: a centre's phase diffusion (§13: a short-time statement
    /// there), or a mean that left the simplex.
    pub fn within_bounds(&self, k: usize, i: usize, n: f64) -> bool {
        const TOL: f64 = 1e-9;
        let y = self.mean_at(k)[i];
        let v = self.var(k, i, n);
        (-TOL..=1.0 + TOL).contains(&y) && v <= y * (1.0 - y) + TOL
    }

    /// The first output time (index and task) where [`LnaSolution::within_bounds`]
    /// fails, for N robots; `None` if it holds throughout.
    pub fn first_beyond(&self, n: f64) -> Option<(usize, usize)> {
        (0..self.times.len())
            .flat_map(|k| (0..self.m).map(move |i| (k, i)))
            .find(|&(k, i)| !self.within_bounds(k, i, n))
    }

    /// Predicted `Cov(Y_i, Y_j)(t_k) ≈ C_ij(t_k)/N` for N robots.
    pub fn cov_y(&self, k: usize, i: usize, j: usize, n: f64) -> f64 {
        let m = self.m;
        self.cov[k * m * m + i * m + j] / n
    }

    /// The predicted mean squared tracking error of MODEL.md §13,
    /// `E[RMSE²] ≈ (1/((K+1)M)) Σ_k Σ_i [(y_i(t_k) − y*_{k,i})² + C_ii(t_k)/N]`
    /// over all output times; `ystar` holds the reference at the output
    /// times, `times.len() × m`, row-major.
    ///
    /// # Panics
    /// When `ystar` does not have `times.len() × m` entries.
    pub fn predicted_mse(&self, ystar: &[f64], n: f64) -> f64 {
        self.predicted_mse_from(ystar, n, 0)
    }

    /// [`LnaSolution::predicted_mse`] over the output times from index
    /// `from` on (a "late" window); NaN when the window is empty.
    ///
    /// # Panics
    /// When `ystar` does not have `times.len() × m` entries.
    pub fn predicted_mse_from(&self, ystar: &[f64], n: f64, from: usize) -> f64 {
        let m = self.m;
        let nt = self.times.len();
        assert!(
            ystar.len() == nt * m,
            "predicted_mse: ystar has {} entries, expected {nt} times × {m} tasks",
            ystar.len()
        );
        if from >= nt {
            return f64::NAN;
        }
        let mut sum = 0.0;
        for k in from..nt {
            for i in 0..m {
                let e = self.mean[k * m + i] - ystar[k * m + i];
                sum += e * e + self.var(k, i, n);
            }
        }
        sum / ((nt - from) * m) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ode::{Interp, Knots};
    use crate::model::ModelSpec;

    use crate::rng::test_unit as lcg;

    /// A random point of the simplex interior, every entry above 0.03.
    fn interior(m: usize, st: &mut u64) -> Vec<f64> {
        let mut y: Vec<f64> = (0..m).map(|_| 0.1 + lcg(st)).collect();
        let s: f64 = y.iter().sum();
        y.iter_mut().for_each(|v| *v /= s);
        y
    }

    fn example1() -> Model {
        Model::from_spec(&ModelSpec {
            preset: Some("example1".into()),
            ..Default::default()
        })
        .unwrap()
    }

    fn constant_reference(ystar: &[f64]) -> Arc<Trajectory> {
        let m = ystar.len();
        let mut rows = ystar.to_vec();
        rows.extend_from_slice(ystar);
        Arc::new(Trajectory::from_knots(Knots::new(
            m,
            vec![0.0, 100.0],
            rows,
            Interp::Linear,
        )))
    }

    fn linear(winner: usize, loser: usize, c: f64) -> Channel {
        Channel {
            winner,
            loser,
            beta: Beta::Linear { c, j: loser },
        }
    }

    /// Eigenvalues of a symmetric matrix (cyclic Jacobi rotations).
    fn sym_eigenvalues(a: &[f64], m: usize) -> Vec<f64> {
        let mut a = a.to_vec();
        for _sweep in 0..100 {
            let off: f64 = (0..m)
                .flat_map(|p| (0..m).map(move |q| (p, q)))
                .filter(|(p, q)| p != q)
                .map(|(p, q)| a[p * m + q] * a[p * m + q])
                .sum();
            if off < 1e-30 {
                break;
            }
            for p in 0..m {
                for q in p + 1..m {
                    let apq = a[p * m + q];
                    if apq == 0.0 {
                        continue;
                    }
                    let theta = (a[q * m + q] - a[p * m + p]) / (2.0 * apq);
                    let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                    let t = if theta == 0.0 { 1.0 } else { t };
                    let c = 1.0 / (t * t + 1.0).sqrt();
                    let s = t * c;
                    for k in 0..m {
                        let akp = a[k * m + p];
                        let akq = a[k * m + q];
                        a[k * m + p] = c * akp - s * akq;
                        a[k * m + q] = s * akp + c * akq;
                    }
                    for k in 0..m {
                        let apk = a[p * m + k];
                        let aqk = a[q * m + k];
                        a[p * m + k] = c * apk - s * aqk;
                        a[q * m + k] = s * apk + c * aqk;
                    }
                }
            }
        }
        (0..m).map(|i| a[i * m + i]).collect()
    }

    #[test]
    fn jacobi_eigenvalues_of_a_known_matrix() {
        // [[2,1],[1,2]] has eigenvalues 1 and 3.
        let mut e = sym_eigenvalues(&[2.0, 1.0, 1.0, 2.0], 2);
        e.sort_by(f64::total_cmp);
        assert!(
            (e[0] - 1.0).abs() < 1e-14 && (e[1] - 3.0).abs() < 1e-14,
            "{e:?}, expected [1, 3]"
        );
    }

    #[test]
    fn two_state_first_order_network_is_binomial() {
        let (a, b) = (0.7, 0.3);
        let sys = LnaSystem {
            m: 2,
            channels: vec![linear(1, 0, a), linear(0, 1, b)],
            reference: None,
        };
        let times = [0.0, 0.25, 0.5, 1.0, 2.0, 4.0];
        let sol = sys
            .solve(&[1.0, 0.0], &times, Tolerances::default())
            .unwrap();
        assert!(!sol.approximate);
        for (k, &t) in times.iter().enumerate() {
            let p = a / (a + b) * (1.0 - (-(a + b) * t).exp());
            let want = p * (1.0 - p);
            let y1 = sol.mean_at(k)[1];
            assert!(
                (y1 - p).abs() < 1e-8,
                "t = {t}: mean y_1 = {y1}, expected {p} (tol 1e-8)"
            );
            let c = sol.cov_at(k);
            for (got, w, what) in [
                (c[3], want, "C_11"),
                (c[0], want, "C_00"),
                (c[1], -want, "C_01"),
                (c[2], -want, "C_10"),
            ] {
                assert!(
                    (got - w).abs() < 1e-8,
                    "t = {t}: {what} = {got}, expected p(1-p) = {w} with sign (tol 1e-8)"
                );
            }
            let v = sol.var(k, 1, 100.0);
            assert!((v - want / 100.0).abs() < 1e-10, "var/N = {v}");
        }
    }

    #[test]
    fn three_state_first_order_network_is_multinomial() {
        // Rates q[i][j]: a j-robot becomes i.
        let rates = [
            (1, 0, 0.9),
            (2, 1, 0.5),
            (0, 2, 0.3),
            (0, 1, 0.2),
            (2, 0, 0.1),
        ];
        let sys = LnaSystem {
            m: 3,
            channels: rates.iter().map(|&(w, l, c)| linear(w, l, c)).collect(),
            reference: None,
        };
        let times = [0.5, 1.0, 2.0, 3.0];
        let sol = sys
            .solve(&[1.0, 0.0, 0.0], &times, Tolerances::default())
            .unwrap();
        // p' = Q p by a fine RK4, independently of the module.
        let qdot = |p: &[f64; 3]| {
            let mut d = [0.0; 3];
            for &(w, l, c) in &rates {
                d[w] += c * p[l];
                d[l] -= c * p[l];
            }
            d
        };
        let mut p = [1.0, 0.0, 0.0];
        let h = 1e-4;
        let mut t = 0.0;
        for (k, &tk) in times.iter().enumerate() {
            let steps = ((tk - t) / h).round() as usize;
            for _ in 0..steps {
                let k1 = qdot(&p);
                let p2: [f64; 3] = std::array::from_fn(|i| p[i] + 0.5 * h * k1[i]);
                let k2 = qdot(&p2);
                let p3: [f64; 3] = std::array::from_fn(|i| p[i] + 0.5 * h * k2[i]);
                let k3 = qdot(&p3);
                let p4: [f64; 3] = std::array::from_fn(|i| p[i] + h * k3[i]);
                let k4 = qdot(&p4);
                for i in 0..3 {
                    p[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
                }
            }
            t = tk;
            let c = sol.cov_at(k);
            for i in 0..3 {
                let mi = sol.mean_at(k)[i];
                assert!(
                    (mi - p[i]).abs() < 1e-8,
                    "t = {tk}: mean y_{i} = {mi}, expected p_{i} = {} (tol 1e-8)",
                    p[i]
                );
                for j in 0..3 {
                    let want = if i == j {
                        p[i] * (1.0 - p[i])
                    } else {
                        -p[i] * p[j]
                    };
                    let got = c[i * 3 + j];
                    assert!(
                        (got - want).abs() < 1e-8,
                        "t = {tk}: C_{i}{j} = {got}, expected multinomial {want} (tol 1e-8)"
                    );
                }
            }
        }
    }

    #[test]
    fn pairwise_example1_keeps_the_invariants() {
        let model = example1();
        let sys = LnaSystem {
            m: 3,
            channels: pairwise_channels(&model),
            reference: None,
        };
        assert_eq!(sys.channels.len(), 4);
        let times = [0.0, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0];
        let sol = sys.solve(&model.y0, &times, Tolerances::default()).unwrap();
        for (k, &t) in times.iter().enumerate() {
            let s: f64 = sol.mean_at(k).iter().sum();
            assert!(
                (s - 1.0).abs() < 1e-10,
                "t = {t}: sum of the mean = {s}, expected 1 (tol 1e-10)"
            );
            let c = sol.cov_at(k);
            let scale = c.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for i in 0..3 {
                for j in 0..3 {
                    assert_eq!(c[i * 3 + j], c[j * 3 + i], "t = {t}: C not symmetric");
                }
                let row: f64 = c[i * 3..i * 3 + 3].iter().sum();
                assert!(
                    row.abs() < 1e-10,
                    "t = {t}: row {i} of C sums to {row}, expected 0 (tol 1e-10)"
                );
            }
            let e = sym_eigenvalues(c, 3);
            let min = e.iter().cloned().fold(f64::INFINITY, f64::min);
            assert!(
                min >= -1e-10 * scale.max(1.0),
                "t = {t}: eigenvalues {e:?} of C, expected all >= 0 (tol 1e-10)"
            );
            if t > 0.0 {
                assert!(scale > 1e-3, "t = {t}: C is ~0 ({scale})");
            }
        }
    }

    #[test]
    fn logistic_variance_matches_the_master_equation() {
        let c = 1.0;
        let n = 2000usize;
        let k0 = n / 10;
        let sys = LnaSystem {
            m: 2,
            channels: vec![Channel {
                winner: 0,
                loser: 1,
                beta: Beta::Pair { c, a: 0, b: 1 },
            }],
            reference: None,
        };
        let y00 = k0 as f64 / n as f64;
        let times = [1.0, 2.0, 3.0];
        let sol = sys
            .solve(&[y00, 1.0 - y00], &times, Tolerances::default())
            .unwrap();
        // The exact master equation of the pure birth process k -> k+1 at
        // rate c k (N-k)/N, by RK4 on the N+1 probabilities.
        let nf = n as f64;
        let lam: Vec<f64> = (0..=n)
            .map(|k| c * k as f64 * (n - k) as f64 / nf)
            .collect();
        let deriv = |p: &[f64], d: &mut [f64]| {
            for k in 0..=n {
                let inflow = if k > 0 { lam[k - 1] * p[k - 1] } else { 0.0 };
                d[k] = inflow - lam[k] * p[k];
            }
        };
        let mut p = vec![0.0; n + 1];
        p[k0] = 1.0;
        let (mut k1, mut k2, mut k3, mut k4, mut tmp) = (
            vec![0.0; n + 1],
            vec![0.0; n + 1],
            vec![0.0; n + 1],
            vec![0.0; n + 1],
            vec![0.0; n + 1],
        );
        let h = 2.5e-4; // h·max λ = 0.125
        let mut t = 0.0;
        for (k, &tk) in times.iter().enumerate() {
            let steps = ((tk - t) / h).round() as usize;
            for _ in 0..steps {
                deriv(&p, &mut k1);
                for q in 0..=n {
                    tmp[q] = p[q] + 0.5 * h * k1[q];
                }
                deriv(&tmp, &mut k2);
                for q in 0..=n {
                    tmp[q] = p[q] + 0.5 * h * k2[q];
                }
                deriv(&tmp, &mut k3);
                for q in 0..=n {
                    tmp[q] = p[q] + h * k3[q];
                }
                deriv(&tmp, &mut k4);
                for q in 0..=n {
                    p[q] += h / 6.0 * (k1[q] + 2.0 * k2[q] + 2.0 * k3[q] + k4[q]);
                }
            }
            t = tk;
            let mean: f64 = p.iter().enumerate().map(|(q, v)| q as f64 / nf * v).sum();
            let var: f64 = p
                .iter()
                .enumerate()
                .map(|(q, v)| (q as f64 / nf - mean).powi(2) * v)
                .sum();
            let logistic = 1.0 / (1.0 + (1.0 / y00 - 1.0) * (-c * tk).exp());
            let y0 = sol.mean_at(k)[0];
            assert!(
                (y0 - logistic).abs() < 1e-8,
                "t = {tk}: mean {y0}, expected the logistic {logistic} (tol 1e-8)"
            );
            let lna = sol.var(k, 0, nf);
            // Measured: 0.14%, 0.22%, 0.16% at t = 1, 2, 3 (the LNA is O(1/N)
            // off); the same digits with h halved.
            let rel = (lna - var).abs() / var;
            assert!(
                rel < 0.01,
                "t = {tk}: LNA Var Y_0 = {lna:.6e}, master equation {var:.6e}: relative difference {rel:.3e} (tol 0.01); exact mean {mean}"
            );
        }
    }

    #[test]
    fn triadic_drift_is_the_replicator() {
        let model = example1();
        let sys = LnaSystem {
            m: 3,
            channels: triadic_channels(&model),
            reference: None,
        };
        sys.validate().unwrap();
        let mut st = 7u64;
        let mut f = [0.0; 3];
        for _ in 0..50 {
            let y = interior(3, &mut st);
            sys.drift(0.0, &y, &mut f);
            let ky: Vec<f64> = (0..3)
                .map(|i| (0..3).map(|j| model.kij(i, j) * y[j]).sum())
                .collect();
            let phi: f64 = (0..3).map(|i| y[i] * ky[i]).sum();
            for i in 0..3 {
                let want = y[i] * (ky[i] - phi);
                assert!(
                    (f[i] - want).abs() < 1e-12,
                    "y = {y:?}: F_{i} = {}, replicator {want} (tol 1e-12)",
                    f[i]
                );
            }
        }
    }

    /// The central finite-difference Jacobian of the drift.
    fn fd_jacobian(sys: &LnaSystem, t: f64, y: &[f64], h: f64) -> Vec<f64> {
        let m = sys.m;
        let mut out = vec![0.0; m * m];
        let (mut fp, mut fm) = (vec![0.0; m], vec![0.0; m]);
        for q in 0..m {
            let mut yp = y.to_vec();
            let mut ym = y.to_vec();
            yp[q] += h;
            ym[q] -= h;
            sys.drift(t, &yp, &mut fp);
            sys.drift(t, &ym, &mut fm);
            for r in 0..m {
                out[r * m + q] = (fp[r] - fm[r]) / (2.0 * h);
            }
        }
        out
    }

    fn assert_jacobian_matches_fd(sys: &LnaSystem, y: &[f64], what: &str) {
        let m = sys.m;
        let mut j = vec![0.0; m * m];
        sys.jacobian(0.0, y, &mut j);
        let fd = fd_jacobian(sys, 0.0, y, 1e-6);
        for q in 0..m * m {
            let tol = 1e-6 * j[q].abs().max(1.0);
            assert!(
                (j[q] - fd[q]).abs() <= tol,
                "{what} at y = {y:?}: J[{}][{}] = {}, finite difference {} (tol {tol:e})",
                q / m,
                q % m,
                j[q],
                fd[q]
            );
        }
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let model = example1();
        let m = 3;
        let ystar = [0.3, 0.3, 0.4];
        let mut st = 11u64;
        let kinds: Vec<(&str, Vec<Channel>)> = vec![
            ("pair", pairwise_channels(&model)),
            ("triad", triadic_channels(&model)),
            (
                "linear",
                vec![linear(1, 0, 0.4), linear(2, 1, 1.3), linear(0, 2, 0.05)],
            ),
            (
                "ctrl",
                vec![
                    Channel {
                        winner: 1,
                        loser: 0,
                        beta: Beta::Ctrl {
                            i: 1,
                            j: 0,
                            g: 2.0,
                            k_max: f64::INFINITY,
                        },
                    },
                    Channel {
                        winner: 2,
                        loser: 1,
                        beta: Beta::Ctrl {
                            i: 2,
                            j: 1,
                            g: 0.7,
                            k_max: 1.5,
                        },
                    },
                    Channel {
                        winner: 0,
                        loser: 2,
                        beta: Beta::Ctrl {
                            i: 0,
                            j: 2,
                            g: -1.1,
                            k_max: 0.8,
                        },
                    },
                ],
            ),
        ];
        for (what, channels) in kinds {
            let sys = LnaSystem {
                m,
                channels,
                reference: Some(constant_reference(&ystar)),
            };
            sys.validate().unwrap();
            for _ in 0..30 {
                let y = interior(m, &mut st);
                // Keep the finite difference off the Ctrl kinks.
                let near_kink = sys.channels.iter().any(|ch| match ch.beta {
                    Beta::Ctrl { i, g, k_max, .. } => {
                        let d = ystar[i] - y[i];
                        (g.abs() * d.abs() - k_max * y[i]).abs() < 1e-4
                    }
                    _ => false,
                });
                if !near_kink {
                    assert_jacobian_matches_fd(&sys, &y, what);
                }
            }
        }
    }

    fn ctrl_system(g: f64, k_max: f64, ystar: &[f64]) -> LnaSystem {
        LnaSystem {
            m: 3,
            channels: vec![Channel {
                winner: 1,
                loser: 0,
                beta: Beta::Ctrl {
                    i: 1,
                    j: 0,
                    g,
                    k_max,
                },
            }],
            reference: Some(constant_reference(ystar)),
        }
    }

    #[test]
    fn ctrl_drift_is_the_closed_loop_pairwise_mean_field() {
        let ystar = [0.3, 0.45, 0.25];
        let mut f = [0.0; 3];
        let mut b = [0.0; 9];
        for g in [2.0, -1.5] {
            let sys = ctrl_system(g, f64::INFINITY, &ystar);
            // y_1 below and above y*_1.
            for y in [[0.5, 0.2, 0.3], [0.2, 0.6, 0.2]] {
                sys.drift(0.0, &y, &mut f);
                let want = g * (ystar[1] - y[1]) * y[0];
                assert!(
                    (f[1] - want).abs() < 1e-15 && (f[0] + want).abs() < 1e-15 && f[2] == 0.0,
                    "g = {g}, y = {y:?}: F = {f:?}, expected F_1 = g (y*_1 - y_1) y_0 = {want}, F_0 = -F_1"
                );
                // g > 0 and y_1 < y*_1: a 0-robot becomes 1.
                if g > 0.0 && y[1] < ystar[1] {
                    assert!(f[1] > 0.0, "the sign convention: F_1 = {}", f[1]);
                }
                sys.diffusion(0.0, &y, &mut b);
                let rate = want.abs();
                for (q, w) in [(4, rate), (0, rate), (1, -rate), (3, -rate), (8, 0.0)] {
                    assert!(
                        (b[q] - w).abs() < 1e-15,
                        "g = {g}, y = {y:?}: B[{q}] = {}, expected {w}",
                        b[q]
                    );
                }
            }
        }
        let sys = ctrl_system(2.0, f64::INFINITY, &ystar);
        let sol = sys
            .solve(&[0.5, 0.2, 0.3], &[0.0, 1.0], Tolerances::default())
            .unwrap();
        assert!(sol.approximate, "a ctrl channel must flag the solution");
    }

    #[test]
    fn ctrl_jacobian_follows_the_one_sided_convention() {
        let h = 1e-6;
        let one_sided = |sys: &LnaSystem, y: &[f64], q: usize, dir: f64| -> Vec<f64> {
            let (mut f0, mut f1) = ([0.0; 3], [0.0; 3]);
            let mut y1 = y.to_vec();
            y1[q] += dir * h;
            sys.drift(0.0, y, &mut f0);
            sys.drift(0.0, &y1, &mut f1);
            (0..3).map(|r| (f1[r] - f0[r]) / (dir * h)).collect()
        };
        let mut j = [0.0; 9];

        // At d = 0 (y_1 = y*_1, unsaturated): both one-sided derivatives
        // equal J, which is -g y_0 on (1, 1): F is smooth there.
        let ystar = [0.25, 0.5, 0.25];
        let y = [0.25, 0.5, 0.25];
        let g = 2.0;
        let sys = ctrl_system(g, f64::INFINITY, &ystar);
        sys.jacobian(0.0, &y, &mut j);
        assert_eq!(j[4], -g * y[0], "J_11 at d = 0: expected -g y_0");
        for dir in [-1.0, 1.0] {
            let fd = one_sided(&sys, &y, 1, dir);
            for r in 0..3 {
                assert!(
                    (j[r * 3 + 1] - fd[r]).abs() < 1e-8,
                    "d = 0, side {dir}: J[{r}][1] = {}, one-sided difference {} (tol 1e-8)",
                    j[r * 3 + 1],
                    fd[r]
                );
            }
        }

        // At the saturation switch: y*_1 = 0.75, y_1 = 0.25, g = 2, k_max = 4
        // give |g d| = k_max y_1 = 1 exactly. Increasing y_1 unsaturates, so
        // J equals the forward difference and not the backward one.
        let ystar = [0.125, 0.75, 0.125];
        let y = [0.5, 0.25, 0.25];
        let sys = ctrl_system(2.0, 4.0, &ystar);
        sys.jacobian(0.0, &y, &mut j);
        let fwd = one_sided(&sys, &y, 1, 1.0);
        let bwd = one_sided(&sys, &y, 1, -1.0);
        for r in 0..3 {
            assert!(
                (j[r * 3 + 1] - fwd[r]).abs() < 1e-8,
                "at the switch: J[{r}][1] = {}, forward (unsaturated) difference {} (tol 1e-8)",
                j[r * 3 + 1],
                fwd[r]
            );
        }
        assert!(
            (j[4] - bwd[1]).abs() > 0.1,
            "at the switch the two sides differ: J_11 = {}, backward {}",
            j[4],
            bwd[1]
        );
        // On each side of the switch, J equals the difference from that side.
        for (dy, what) in [(-1e-3, "saturated"), (1e-3, "unsaturated")] {
            let mut ys = y;
            ys[1] += dy;
            ys[0] -= dy;
            sys.jacobian(0.0, &ys, &mut j);
            for dir in [-1.0, 1.0] {
                let fd = one_sided(&sys, &ys, 1, dir);
                for r in 0..3 {
                    assert!(
                        (j[r * 3 + 1] - fd[r]).abs() < 1e-5,
                        "{what} side, direction {dir}: J[{r}][1] = {}, difference {} (tol 1e-5)",
                        j[r * 3 + 1],
                        fd[r]
                    );
                }
            }
        }
    }

    #[test]
    fn ctrl_saturation_caps_the_magnitude() {
        let ystar = [0.1, 0.8, 0.1];
        let y = [0.6, 0.1, 0.3];
        let k_max = 1.5;
        let mut f = [0.0; 3];
        let sys = ctrl_system(5.0, k_max, &ystar);
        sys.drift(0.0, &y, &mut f);
        // Unsaturated it would be 5·0.7·0.6 = 2.1; the cap is 1.5·0.1·0.6.
        let want = k_max * y[1] * y[0];
        assert!(
            (f[1] - want).abs() < 1e-15,
            "F_1 = {}, expected the cap k_max y_1 y_0 = {want}",
            f[1]
        );
        // With the error reversed the cap applies to the flipped direction.
        let ystar = [0.6, 0.0, 0.4];
        let y = [0.2, 0.5, 0.3];
        let sys = ctrl_system(5.0, k_max, &ystar);
        sys.drift(0.0, &y, &mut f);
        let want = -k_max * y[1] * y[0];
        assert!(
            (f[1] - want).abs() < 1e-15,
            "F_1 = {}, expected -k_max y_1 y_0 = {want}",
            f[1]
        );
    }

    #[test]
    fn predicted_mse_by_hand() {
        let sol = LnaSolution {
            m: 2,
            times: vec![0.0, 1.0],
            mean: vec![0.5, 0.5, 0.7, 0.3],
            cov: vec![0.0, 0.0, 0.0, 0.0, 0.2, -0.2, -0.2, 0.2],
            approximate: false,
        };
        let ystar = [0.6, 0.4, 0.5, 0.5];
        let n = 10.0;
        // k = 0: 0.01 + 0.01; k = 1: (0.04 + 0.02) + (0.04 + 0.02).
        let want = (0.02 + 0.12) / 4.0;
        let got = sol.predicted_mse(&ystar, n);
        assert!(
            (got - want).abs() < 1e-15,
            "predicted_mse = {got}, expected {want}"
        );
        let want_late = 0.12 / 2.0;
        let late = sol.predicted_mse_from(&ystar, n, 1);
        assert!(
            (late - want_late).abs() < 1e-15,
            "predicted_mse_from(1) = {late}, expected {want_late}"
        );
        assert!(sol.predicted_mse_from(&ystar, n, 2).is_nan());
        assert_eq!(sol.cov_y(1, 0, 1, n), -0.02);
    }

    fn err_of(sys: &LnaSystem, y0: &[f64], times: &[f64]) -> String {
        sys.solve(y0, times, Tolerances::default())
            .expect_err("expected an error")
            .to_string()
    }

    #[test]
    fn bad_inputs_are_named() {
        let good = LnaSystem {
            m: 2,
            channels: vec![linear(1, 0, 1.0)],
            reference: None,
        };
        let y0 = [1.0, 0.0];
        let ctrl = LnaSystem {
            m: 2,
            channels: vec![Channel {
                winner: 0,
                loser: 1,
                beta: Beta::Ctrl {
                    i: 0,
                    j: 1,
                    g: 1.0,
                    k_max: f64::INFINITY,
                },
            }],
            reference: None,
        };
        let e = err_of(&ctrl, &y0, &[1.0]);
        assert!(e.contains("lna.reference") && e.contains("ctrl"), "{e}");

        let mut s = good.clone();
        s.channels[0].winner = 0;
        let e = err_of(&s, &y0, &[1.0]);
        assert!(
            e.contains("channels[0]") && e.contains("winner == loser"),
            "{e}"
        );

        let mut s = good.clone();
        s.channels[0].beta = Beta::Linear { c: 1.0, j: 2 };
        let e = err_of(&s, &y0, &[1.0]);
        assert!(
            e.contains("channels[0]") && e.contains("j = 2 is out of range"),
            "{e}"
        );

        let mut s = good.clone();
        s.channels[0].beta = Beta::Pair {
            c: -0.5,
            a: 0,
            b: 1,
        };
        let e = err_of(&s, &y0, &[1.0]);
        assert!(e.contains("channels[0]") && e.contains("c = -0.5"), "{e}");

        let mut s = good.clone();
        s.channels[0].beta = Beta::Linear { c: f64::NAN, j: 0 };
        let e = err_of(&s, &y0, &[1.0]);
        assert!(e.contains("c = NaN"), "{e}");

        let e = err_of(&good, &y0, &[0.0, 2.0, 1.0]);
        assert!(
            e.contains("lna.times") && e.contains("strictly increasing"),
            "{e}"
        );
        let e = err_of(&good, &y0, &[-1.0]);
        assert!(e.contains("lna.times") && e.contains(">= 0"), "{e}");
        let e = err_of(&good, &y0, &[]);
        assert!(e.contains("lna.times"), "{e}");
        let e = err_of(&good, &[0.5, 0.6], &[1.0]);
        assert!(e.contains("lna.y0"), "{e}");

        let mut s = ctrl.clone();
        s.channels[0].winner = 1;
        s.channels[0].loser = 0;
        s.reference = Some(constant_reference(&[0.5, 0.5]));
        let e = err_of(&s, &y0, &[1.0]);
        assert!(e.contains("winner = 0 and loser = 1"), "{e}");

        let mut s = ctrl.clone();
        s.reference = Some(constant_reference(&[0.2, 0.3, 0.5]));
        let e = err_of(&s, &y0, &[1.0]);
        assert!(e.contains("reference has 3 tasks"), "{e}");
    }
}
