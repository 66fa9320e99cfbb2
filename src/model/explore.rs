//! Exploration: spontaneous task switching (MODEL.md §11).
//!
//! Two forms share one `[model.exploration]` table:
//! * `parallel` (Crow–Kimura selection–mutation, the default): every robot
//!   of task j becomes i at rate `m_ij` whatever it meets, so the ODEs gain
//!   `Σ_j (m_ij Y_j − m_ji Y_i)` and every stochastic network gains
//!   first-order channels. This is what a robot can implement (a timer).
//! * `eigen` (Eigen–Nowak replicator–mutator, §11.3): offspring of j are
//!   i with probability `Q_ji`; ODE and analysis only, for comparison with
//!   published Hopf analyses.
//!
//! Besides the forms, this module holds the vector fields of the models with
//! exploration, their integration, their interior equilibria (Newton on the
//! simplex, continuation from the model without exploration) and the scan
//! over a uniform rate that locates Hopf points and measures the ODE's
//! omega-limit amplitude.

use super::analysis::{classify, eig, Analysis, Spectra};
use super::ode::{integrate, Tolerances, Trajectory};
use super::{parse_entry_key, Model};
use crate::error::{Error, Result};
use faer::linalg::solvers::Solve;
use faer::Mat;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// `model.exploration.form`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ExplorationForm {
    /// Crow–Kimura: rates `m_ij` per robot, independent of payoffs.
    #[default]
    Parallel,
    /// Eigen–Nowak replicator–mutator with a mutation matrix Q (ODE and
    /// analysis only).
    Eigen,
}

/// The `[model.exploration]` table.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ExplorationSpec {
    /// `parallel` (default) or `eigen`.
    #[serde(default)]
    pub form: ExplorationForm,
    /// `parallel`: the uniform rate ε, `m_ij = ε / (M − 1)` (ODE units, per
    /// robot, reference time).
    pub epsilon: Option<f64>,
    /// `parallel`: per-entry rates keyed "ij" (a j-robot becomes i).
    #[serde(default)]
    pub rates: BTreeMap<String, f64>,
    /// `eigen`: the uniform mutation probability q, `Q = (1 − q) I +
    /// q / (M − 1) (11ᵀ − I)`.
    pub q: Option<f64>,
    /// `eigen`: the full mutation matrix, row j holding `Q_j·` (row-stochastic).
    pub mutation: Option<Vec<Vec<f64>>>,
}

/// A validated exploration term.
#[derive(Debug, Clone, PartialEq)]
pub enum Exploration {
    /// Crow–Kimura rates, `rates[i * m + j] = m_ij` (zero diagonal, not all
    /// zero).
    Parallel {
        /// `m_ij`, row-major.
        rates: Vec<f64>,
    },
    /// Eigen–Nowak: `q[j * m + i] = Q_ji` (row-stochastic), and the constant
    /// added to each column of K so that every fitness is non-negative on
    /// the simplex (the replicator is unchanged by it, §2).
    Eigen {
        /// Q, row-major.
        q: Vec<f64>,
        /// `c_j` added to column j of K.
        shift: Vec<f64>,
    },
}

impl Exploration {
    /// The Crow–Kimura rates `m_ij` (row-major), for the parallel form.
    pub fn rates(&self) -> Option<&[f64]> {
        match self {
            Exploration::Parallel { rates } => Some(rates),
            Exploration::Eigen { .. } => None,
        }
    }

    /// The uniform parallel form: `m_ij = ε / (M − 1)`.
    pub fn uniform(epsilon: f64, m: usize) -> Exploration {
        Exploration::Parallel {
            rates: uniform_rates(epsilon, m),
        }
    }

    /// The uniform Eigen form with mutation probability `q`, for payoff `k`.
    pub fn eigen_uniform(q: f64, k: &[f64], m: usize) -> Exploration {
        let off = q / (m - 1) as f64;
        let qm = (0..m * m)
            .map(|p| if p / m == p % m { 1.0 - q } else { off })
            .collect();
        Exploration::Eigen {
            q: qm,
            shift: eigen_shift(k, m),
        }
    }

    /// Validate `spec` for a model with payoff `k` (M tasks). `None` when
    /// every rate is 0, or Q is the identity (no exploration: the model is
    /// the one without the table, trial for trial).
    ///
    /// # Errors
    /// Names the key: `model.exploration.epsilon`, `.rates.ij`, `.q`,
    /// `.mutation`, or a key of the other form.
    pub fn from_spec(spec: &ExplorationSpec, k: &[f64], m: usize) -> Result<Option<Exploration>> {
        const T: &str = "model.exploration";
        let finite_nonneg = |key: String, v: f64| -> Result<f64> {
            if v.is_finite() && v >= 0.0 {
                Ok(v)
            } else {
                Err(Error::invalid(
                    key,
                    format!("must be finite and non-negative, got {v}"),
                ))
            }
        };
        match spec.form {
            ExplorationForm::Parallel => {
                if spec.q.is_some() || spec.mutation.is_some() {
                    let key = if spec.q.is_some() { "q" } else { "mutation" };
                    return Err(Error::invalid(
                        format!("{T}.{key}"),
                        "applies to form = \"eigen\"; the parallel form takes `epsilon` or `rates`",
                    ));
                }
                let mut rates = vec![0.0; m * m];
                match (spec.epsilon, spec.rates.is_empty()) {
                    (Some(_), false) => {
                        return Err(Error::invalid(
                            T,
                            "give either `epsilon` (uniform) or `rates` (per entry), not both",
                        ))
                    }
                    (None, true) => {
                        return Err(Error::invalid(
                            T,
                            "give `epsilon` (uniform rate) or `rates` (per entry, keyed \"ij\": a j-robot becomes i)",
                        ))
                    }
                    (Some(e), true) => {
                        rates = uniform_rates(finite_nonneg(format!("{T}.epsilon"), e)?, m);
                    }
                    (None, false) => {
                        let mut seen: Vec<(usize, usize, &str)> = Vec::new();
                        for (key, &v) in &spec.rates {
                            let topic = format!("{T}.rates");
                            let (i, j) = parse_entry_key(key, m, &topic)?;
                            let full = format!("{topic}.{key}");
                            if i == j {
                                return Err(Error::invalid(
                                    full,
                                    "a robot cannot switch to its own task: give entries with i != j",
                                ));
                            }
                            if let Some(p) = seen.iter().find(|p| (p.0, p.1) == (i, j)) {
                                return Err(Error::invalid(
                                    full,
                                    format!("entry ({i},{j}) is also given as `{}`", p.2),
                                ));
                            }
                            seen.push((i, j, key));
                            rates[i * m + j] = finite_nonneg(full, v)?;
                        }
                    }
                }
                Ok(rates
                    .iter()
                    .any(|&r| r > 0.0)
                    .then_some(Exploration::Parallel { rates }))
            }
            ExplorationForm::Eigen => {
                if spec.epsilon.is_some() || !spec.rates.is_empty() {
                    let key = if spec.epsilon.is_some() {
                        "epsilon"
                    } else {
                        "rates"
                    };
                    return Err(Error::invalid(
                        format!("{T}.{key}"),
                        "applies to form = \"parallel\"; the eigen form takes `q` or `mutation`",
                    ));
                }
                let q = match (spec.q, &spec.mutation) {
                    (Some(_), Some(_)) => {
                        return Err(Error::invalid(
                            T,
                            "give either `q` (uniform) or `mutation` (the matrix), not both",
                        ))
                    }
                    (None, None) => {
                        return Err(Error::invalid(
                            T,
                            "form = \"eigen\" needs `q` (uniform mutation probability) or `mutation` (a row-stochastic matrix)",
                        ))
                    }
                    (Some(q), None) => {
                        if !(q.is_finite() && (0.0..=1.0).contains(&q)) {
                            return Err(Error::invalid(
                                format!("{T}.q"),
                                format!("a probability in [0, 1], got {q}"),
                            ));
                        }
                        // q = 0 is Q = I: the replicator itself.
                        return Ok((q > 0.0).then(|| Exploration::eigen_uniform(q, k, m)));
                    }
                    (None, Some(rows)) => rows,
                };
                let topic = format!("{T}.mutation");
                if q.len() != m || q.iter().any(|r| r.len() != m) {
                    return Err(Error::invalid(
                        topic,
                        format!("must be {m} rows of {m} probabilities"),
                    ));
                }
                for (j, row) in q.iter().enumerate() {
                    if row.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                        return Err(Error::invalid(
                            &topic,
                            format!("row {j} has an entry that is negative or not finite"),
                        ));
                    }
                    let s: f64 = row.iter().sum();
                    if (s - 1.0).abs() > 1e-9 {
                        return Err(Error::invalid(
                            &topic,
                            format!("row {j} sums to {s}, not 1 (row j holds Q_j·: where offspring of j go)"),
                        ));
                    }
                }
                // The identity matrix mutates nothing: the replicator itself.
                let moves = (0..m).any(|j| (0..m).any(|i| i != j && q[j][i] > 0.0));
                Ok(moves.then(|| Exploration::Eigen {
                    q: q.concat(),
                    shift: eigen_shift(k, m),
                }))
            }
        }
    }
}

/// `m_ij = ε / (M − 1)` off the diagonal, row-major.
fn uniform_rates(epsilon: f64, m: usize) -> Vec<f64> {
    let r = epsilon / (m - 1) as f64;
    (0..m * m)
        .map(|q| if q / m == q % m { 0.0 } else { r })
        .collect()
}

/// The constant `c_j = max(0, −min_i K_ij)` added to column j, so that
/// every entry and hence every fitness `f_i = (K Y)_i` is non-negative on
/// the simplex.
fn eigen_shift(k: &[f64], m: usize) -> Vec<f64> {
    (0..m)
        .map(|j| {
            let mn = (0..m).map(|i| k[i * m + j]).fold(f64::INFINITY, f64::min);
            (-mn).max(0.0) + 0.0
        })
        .collect()
}

/// The vector field of a task model on the simplex: a replicator (with K or
/// K − Kᵀ) with or without the parallel exploration term, or the Eigen
/// replicator–mutator.
#[derive(Debug, Clone)]
pub struct Field {
    m: usize,
    /// The payoff (for Eigen, with the shift added to its columns).
    k: Vec<f64>,
    kind: FieldKind,
}

#[derive(Debug, Clone)]
enum FieldKind {
    /// Replicator plus `Σ_j (m_ij Y_j − m_ji Y_i)` (no term when empty).
    Replicator { rates: Vec<f64> },
    /// Eigen: `Σ_j Y_j f_j Q_ji − Y_i φ`.
    Eigen { q: Vec<f64> },
}

impl Field {
    /// The field of `model`: its replicator with K, or with `pairwise`
    /// the mean field of the pairwise network (K − Kᵀ), plus the model's
    /// exploration. The Eigen form has no pairwise mean field.
    ///
    /// # Errors
    /// `pairwise` with the Eigen form.
    pub fn of_model(model: &Model, pairwise: bool) -> Result<Field> {
        let m = model.m;
        let k = if pairwise {
            model.pairwise_mean_field().k
        } else {
            model.k.clone()
        };
        match &model.exploration {
            None => Ok(Field::replicator(k, m, Vec::new())),
            Some(Exploration::Parallel { rates }) => Ok(Field::replicator(k, m, rates.clone())),
            Some(Exploration::Eigen { q, shift }) => {
                if pairwise {
                    return Err(Error::invalid(
                        "model.exploration.form",
                        "the eigen replicator-mutator has no robot mechanism and no pairwise mean field; use form = \"parallel\"",
                    ));
                }
                let mut k = k;
                for i in 0..m {
                    for j in 0..m {
                        k[i * m + j] += shift[j];
                    }
                }
                Ok(Field {
                    m,
                    k,
                    kind: FieldKind::Eigen { q: q.clone() },
                })
            }
        }
    }

    /// The replicator with `k` plus the exploration rates `rates` (`m_ij`,
    /// row-major; empty for none).
    pub fn replicator(k: Vec<f64>, m: usize, rates: Vec<f64>) -> Field {
        Field {
            m,
            k,
            kind: FieldKind::Replicator { rates },
        }
    }

    /// The same field with the exploration scaled by `lambda` (continuation).
    fn scaled(&self, lambda: f64) -> Field {
        let mut f = self.clone();
        match &mut f.kind {
            FieldKind::Replicator { rates } => rates.iter_mut().for_each(|r| *r *= lambda),
            FieldKind::Eigen { q } => {
                let m = self.m;
                for j in 0..m {
                    for i in 0..m {
                        let id = if i == j { 1.0 } else { 0.0 };
                        q[j * m + i] = id + lambda * (q[j * m + i] - id);
                    }
                }
            }
        }
        f
    }

    /// Whether the field has an exploration or mutation term.
    pub fn explores(&self) -> bool {
        match &self.kind {
            FieldKind::Replicator { rates } => rates.iter().any(|&r| r > 0.0),
            FieldKind::Eigen { .. } => true,
        }
    }

    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.m
    }

    /// The payoff the field uses (for Eigen, shifted).
    pub fn payoff(&self) -> &[f64] {
        &self.k
    }

    /// dY/dt at `y` into `dy`.
    pub fn rhs(&self, y: &[f64], dy: &mut [f64]) {
        let m = self.m;
        let k = &self.k;
        let mut f = [0.0f64; super::ode::MAX_TASKS];
        let mut phi = 0.0;
        for i in 0..m {
            let s: f64 = (0..m).map(|j| k[i * m + j] * y[j]).sum();
            f[i] = s;
            phi += y[i] * s;
        }
        match &self.kind {
            FieldKind::Replicator { rates } => {
                for i in 0..m {
                    dy[i] = y[i] * (f[i] - phi);
                }
                if !rates.is_empty() {
                    explore_term(rates, m, y, dy);
                }
            }
            FieldKind::Eigen { q } => {
                for i in 0..m {
                    let gain: f64 = (0..m).map(|j| y[j] * f[j] * q[j * m + i]).sum();
                    dy[i] = gain - y[i] * phi;
                }
            }
        }
    }

    /// The full Jacobian `∂(dY_i/dt)/∂Y_k` at `y`, row-major.
    pub fn jacobian(&self, y: &[f64]) -> Vec<f64> {
        let m = self.m;
        let k = &self.k;
        match &self.kind {
            FieldKind::Replicator { rates } => {
                let mut j = super::analysis::jacobian(k, m, y);
                if !rates.is_empty() {
                    explore_jacobian(rates, m, &mut j);
                }
                j
            }
            FieldKind::Eigen { q } => {
                let f: Vec<f64> = (0..m)
                    .map(|i| (0..m).map(|l| k[i * m + l] * y[l]).sum())
                    .collect();
                let phi: f64 = (0..m).map(|i| y[i] * f[i]).sum();
                // dphi/dY_c = f_c + (K^T Y)_c.
                let dphi: Vec<f64> = (0..m)
                    .map(|c| f[c] + (0..m).map(|l| y[l] * k[l * m + c]).sum::<f64>())
                    .collect();
                let mut jac = vec![0.0; m * m];
                for i in 0..m {
                    for c in 0..m {
                        // d/dY_c of sum_l Y_l f_l Q_li.
                        let mut v = f[c] * q[c * m + i];
                        for l in 0..m {
                            v += y[l] * k[l * m + c] * q[l * m + i];
                        }
                        v -= y[i] * dphi[c];
                        if i == c {
                            v -= phi;
                        }
                        jac[i * m + c] = v;
                    }
                }
                jac
            }
        }
    }

    /// Integrate from `y0` on `[0, t_end]`. Without exploration this is
    /// [`super::ode::solve_replicator`] (log coordinates, the trajectories of
    /// earlier versions bit for bit); with it, linear coordinates (the
    /// faces repel, so a zero fraction does not stay zero).
    ///
    /// # Errors
    /// An integration failure.
    pub fn solve(&self, y0: &[f64], t_end: f64, tol: Tolerances) -> Result<Trajectory> {
        if !self.explores() {
            return super::ode::solve_replicator(&self.k, self.m, y0, t_end, tol);
        }
        let sol = integrate(|_t, y, dy| self.rhs(y, dy), 0.0, y0, t_end, tol)?;
        Ok(Trajectory::from_dense(sol, self.m))
    }

    /// The reduced Jacobian on the simplex (coordinates `Y_0..Y_{M-2}`,
    /// `Y_{M-1} = 1 − Σ`), from the full one.
    fn reduced(&self, j: &[f64]) -> Vec<f64> {
        let m = self.m;
        let r = m - 1;
        let mut jr = vec![0.0; r * r];
        for i in 0..r {
            for q in 0..r {
                jr[i * r + q] = j[i * m + q] - j[i * m + (m - 1)];
            }
        }
        jr
    }

    /// Newton's method on the simplex from `start`: the equilibrium it
    /// converges to (every component within the simplex up to 1e-12), or
    /// `None`.
    pub fn newton(&self, start: &[f64]) -> Option<Vec<f64>> {
        let m = self.m;
        let r = m - 1;
        let mut y = start.to_vec();
        let mut dy = vec![0.0; m];
        let scale = self.scale();
        for _ in 0..100 {
            self.rhs(&y, &mut dy);
            let res = dy[..r].iter().fold(0.0f64, |a, &b| a.max(b.abs()));
            let j = self.jacobian(&y);
            let jr = self.reduced(&j);
            let a = Mat::<f64>::from_fn(r, r, |i, q| jr[i * r + q]);
            let b = Mat::<f64>::from_fn(r, 1, |i, _| -dy[i]);
            let x = a.full_piv_lu().solve(&b);
            let mut step = 0.0f64;
            for i in 0..r {
                let d = x[(i, 0)];
                if !d.is_finite() {
                    return None;
                }
                y[i] += d;
                step = step.max(d.abs());
            }
            y[m - 1] = 1.0 - y[..r].iter().sum::<f64>();
            if y.iter().any(|v| !v.is_finite() || v.abs() > 1e3) {
                return None;
            }
            if step < 1e-14 || (res < 1e-15 * scale && step < 1e-12) {
                self.rhs(&y, &mut dy);
                let res = dy.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
                if res > 1e-10 * scale || y.iter().any(|&v| v < -1e-12) {
                    return None;
                }
                return Some(y);
            }
        }
        None
    }

    /// The interior equilibria Newton finds from a lattice of interior
    /// starts (spacing `1 / d`), distinct to 1e-8, sorted.
    pub fn interior_equilibria(&self) -> Vec<Vec<f64>> {
        let m = self.m;
        let d = match m {
            2 | 3 => 10,
            4 => 7,
            5 => 6,
            _ => m + 1,
        };
        let mut found: Vec<Vec<f64>> = Vec::new();
        let mut comp = vec![1usize; m];
        // Compositions of d into m positive parts.
        fn each(
            pos: usize,
            left: usize,
            comp: &mut Vec<usize>,
            f: &mut dyn FnMut(&[usize]),
            budget: &mut usize,
        ) {
            let m = comp.len();
            if *budget == 0 {
                return;
            }
            if pos == m - 1 {
                comp[pos] = left;
                *budget -= 1;
                f(comp);
                return;
            }
            for v in 1..=left.saturating_sub(m - 1 - pos) {
                comp[pos] = v;
                each(pos + 1, left - v, comp, f, budget);
            }
        }
        let mut budget = 4000usize;
        each(
            0,
            d,
            &mut comp,
            &mut |c| {
                let start: Vec<f64> = c.iter().map(|&v| v as f64 / d as f64).collect();
                if let Some(y) = self.newton(&start) {
                    if y.iter().all(|&v| v > 0.0)
                        && !found
                            .iter()
                            .any(|e| e.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-8))
                    {
                        found.push(y);
                    }
                }
            },
            &mut budget,
        );
        found.sort_by(|a, b| {
            a.iter()
                .zip(b)
                .fold(std::cmp::Ordering::Equal, |o, (x, y)| {
                    o.then(x.total_cmp(y))
                })
        });
        found
    }

    /// Continue an equilibrium `y` of `from` to one of `self`, along the
    /// fields between them (`self` with its exploration scaled from the
    /// fraction `lambda0` to 1), in adaptive steps; `None` if Newton fails
    /// at the smallest step.
    fn continue_from(&self, y: &[f64], lambda0: f64) -> Option<Vec<f64>> {
        let mut lam = lambda0;
        let mut y = y.to_vec();
        let mut h = ((1.0 - lam) / 8.0).max(1e-6);
        while lam < 1.0 {
            let next = (lam + h).min(1.0);
            match self.scaled(next).newton(&y) {
                Some(z) => {
                    y = z;
                    lam = next;
                    h = (h * 2.0).min(0.25);
                }
                None => {
                    h /= 4.0;
                    if h < 1e-9 {
                        return None;
                    }
                }
            }
        }
        Some(y)
    }

    /// The size of the field's rates: the largest |K| entry plus the
    /// largest total exploration rate out of a task (for Eigen, the largest
    /// shifted fitness), the unit of its residuals and eigenvalues.
    fn scale(&self) -> f64 {
        let m = self.m;
        let k = self.k.iter().fold(0.0f64, |a, &b| a.max(b.abs()));
        let out = match &self.kind {
            FieldKind::Replicator { rates } if !rates.is_empty() => (0..m)
                .map(|j| (0..m).map(|i| rates[i * m + j].abs()).sum::<f64>())
                .fold(0.0f64, f64::max),
            _ => 0.0,
        };
        (k + out).max(1e-300)
    }

    /// Analyse the equilibrium `y` (MODEL.md §3 with this field). Where the
    /// reduced Jacobian is singular (a singular value at most 1e-10 of the
    /// field's scale), the equilibrium is reported as not isolated, with
    /// the nullity as `null_space_dim` (a line of equilibria, as the
    /// pairwise mean field of Example 2 with one exploration rate has).
    ///
    /// # Errors
    /// Only if the eigenvalue solver fails.
    pub fn analyze_at(&self, y: &[f64]) -> Result<Analysis> {
        let m = self.m;
        let j = self.jacobian(y);
        let full = eig(&j, m, "analysis.full")?;
        let jr = self.reduced(&j);
        let simplex = eig(&jr, m - 1, "analysis.simplex")?;
        let k = &self.k;
        let phi: f64 = (0..m)
            .map(|i| y[i] * (0..m).map(|q| k[i * m + q] * y[q]).sum::<f64>())
            .sum();
        let scale = self.scale();
        let r = m - 1;
        let null = Mat::<f64>::from_fn(r, r, |i, q| jr[i * r + q])
            .singular_values()
            .map_or(0, |sv| sv.iter().filter(|&&v| v <= 1e-10 * scale).count());
        let classification = if null > 0 {
            "non-isolated".to_string()
        } else {
            classify(&simplex, 1e-9 * scale)
        };
        Ok(Analysis {
            m,
            jacobian: (0..m).map(|i| j[i * m..(i + 1) * m].to_vec()).collect(),
            equilibrium: y.to_vec(),
            isolated: null == 0,
            null_space_dim: null,
            interior: y.iter().all(|&v| v > 0.0),
            mean_fitness: phi,
            eigenvalues: Spectra {
                simplex: simplex.clone(),
                transverse: [-phi, 0.0],
                full,
            },
            classification,
            exploration: None,
        })
    }

    /// The field without exploration (or with the identity for Q).
    fn base(&self) -> Field {
        self.scaled(0.0)
    }

    /// The interior equilibrium of the field, and how it was found: by
    /// continuation from the interior equilibrium without exploration when
    /// that one exists and is isolated, else the first of
    /// [`Field::interior_equilibria`] (lexicographic).
    pub fn equilibrium(&self) -> Option<(Vec<f64>, &'static str)> {
        self.equilibrium_or(|| self.interior_equilibria())
    }

    /// [`Field::equilibrium`], with the lattice's equilibria from `lattice`
    /// when it needs them.
    fn equilibrium_or(
        &self,
        lattice: impl FnOnce() -> Vec<Vec<f64>>,
    ) -> Option<(Vec<f64>, &'static str)> {
        let base = self.base();
        if let Ok((y, _)) = super::analysis::equilibrium(&base.k, self.m) {
            if y.iter().all(|&v| v > 0.0) {
                if !self.explores() {
                    return Some((y, "bordered system (no exploration)"));
                }
                if let Some(z) = self.continue_from(&y, 0.0) {
                    if z.iter().all(|&v| v > 0.0) {
                        return Some((z, "continuation from the equilibrium without exploration"));
                    }
                }
            }
        }
        lattice()
            .into_iter()
            .next()
            .map(|y| (y, "Newton from a lattice of interior starts"))
    }
}

/// Add the parallel exploration term `Σ_j (m_ij Y_j − m_ji Y_i)` to `dy`.
#[inline]
pub fn explore_term(rates: &[f64], m: usize, y: &[f64], dy: &mut [f64]) {
    for i in 0..m {
        let mut s = 0.0;
        for j in 0..m {
            if j != i {
                s += rates[i * m + j] * y[j] - rates[j * m + i] * y[i];
            }
        }
        dy[i] += s;
    }
}

/// Add the Jacobian of [`explore_term`] to `jac` (row-major): `m_ij` off
/// the diagonal, `−Σ_k m_ki` on it.
fn explore_jacobian(rates: &[f64], m: usize, jac: &mut [f64]) {
    for i in 0..m {
        for j in 0..m {
            if j != i {
                jac[i * m + j] += rates[i * m + j];
                jac[i * m + i] -= rates[j * m + i];
            }
        }
    }
}

/// How a model with exploration was analysed (in `ensemble analyze`'s
/// output beside the equilibrium).
#[derive(Debug, Clone, Serialize)]
pub struct ExplorationReport {
    /// `parallel` or `eigen`.
    pub form: &'static str,
    /// How the reported equilibrium was found.
    pub method: &'static str,
    /// Every interior equilibrium Newton found from a lattice of starts.
    pub interior_equilibria: Vec<Vec<f64>>,
    /// Eigen form: the constant added to each column of K.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shift: Option<Vec<f64>>,
}

/// Analyse `model` with its exploration: the interior equilibrium (by
/// continuation or Newton), its spectra and classification, and the other
/// interior equilibria found. `pairwise`: the pairwise mean field.
///
/// # Errors
/// The Eigen form with `pairwise`, or a failing eigenvalue solver.
pub fn analyze_model(model: &Model, pairwise: bool) -> Result<Analysis> {
    let field = Field::of_model(model, pairwise)?;
    if model.exploration.is_none() {
        return super::analysis::analyze(field.payoff(), model.m);
    }
    let others = field.interior_equilibria();
    let (form, shift) = match &model.exploration {
        Some(Exploration::Eigen { shift, .. }) => ("eigen", Some(shift.clone())),
        _ => ("parallel", None),
    };
    let Some((y, method)) = field.equilibrium_or(|| others.clone()) else {
        return Ok(Analysis {
            m: model.m,
            equilibrium: Vec::new(),
            isolated: false,
            null_space_dim: 0,
            interior: false,
            mean_fitness: f64::NAN,
            eigenvalues: Spectra {
                simplex: Vec::new(),
                transverse: [f64::NAN, 0.0],
                full: Vec::new(),
            },
            jacobian: Vec::new(),
            classification: "no interior equilibrium found".into(),
            exploration: Some(ExplorationReport {
                form,
                method: "none found",
                interior_equilibria: others,
                shift,
            }),
        });
    };
    let mut a = field.analyze_at(&y)?;
    a.exploration = Some(ExplorationReport {
        form,
        method,
        interior_equilibria: others,
        shift,
    });
    Ok(a)
}

/// One point of [`scan`].
#[derive(Debug, Clone, Serialize)]
pub struct ScanPoint {
    /// The scanned value (ε or q).
    pub value: f64,
    /// The continued interior equilibrium (empty if lost).
    pub equilibrium: Vec<f64>,
    /// Its simplex eigenvalues, as [re, im].
    pub simplex: Vec<[f64; 2]>,
    /// Its classification.
    pub classification: String,
    /// The largest real part of a complex pair (NaN without one).
    pub focus_re: f64,
    /// `max_i |Y_i(t) − y_i|` over the last window of the ODE's run from
    /// the model's y0: the omega-limit's amplitude (0 at a stable point).
    pub amplitude: f64,
    /// The same over the window before it.
    pub amplitude_before: f64,
    /// Whether the run ends on a periodic orbit: an amplitude above 1e-3
    /// that changed by less than 2% between the two windows.
    pub periodic: bool,
    /// A periodic end around an isolated equilibrium that is not a centre
    /// (a centre's closed orbits, or those around a line of equilibria, are
    /// a family, not a limit cycle).
    pub limit_cycle: bool,
}

/// The result of [`scan`].
#[derive(Debug, Clone, Serialize)]
pub struct Scan {
    /// `exploration.epsilon` or `exploration.q`.
    pub key: String,
    /// The field: `replicator` or `pairwise_mean_field` (or `eigen`).
    pub field: &'static str,
    /// Length of the ODE run of each point, and of each window.
    pub t_run: f64,
    /// The window over which the amplitude is measured.
    pub window: f64,
    /// The points in order.
    pub points: Vec<ScanPoint>,
    /// Where a complex pair crosses the imaginary axis, located by bisection
    /// to 1e-12 between two points whose focus real parts have strictly
    /// opposite signs.
    pub hopf: Vec<f64>,
}

/// What [`scan`] varies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScanKey {
    /// The uniform parallel rate ε.
    Epsilon,
    /// The uniform Eigen mutation probability q.
    Q,
}

impl ScanKey {
    /// Parse `exploration.epsilon` or `exploration.q`.
    ///
    /// # Errors
    /// Any other key.
    pub fn parse(key: &str) -> Result<ScanKey> {
        match key.trim_start_matches("model.") {
            "exploration.epsilon" => Ok(ScanKey::Epsilon),
            "exploration.q" => Ok(ScanKey::Q),
            other => Err(Error::invalid(
                "--scan",
                format!("cannot scan `{other}`: the keys are exploration.epsilon (uniform parallel rate) and exploration.q (uniform Eigen mutation probability)"),
            )),
        }
    }

    fn name(self) -> &'static str {
        match self {
            ScanKey::Epsilon => "exploration.epsilon",
            ScanKey::Q => "exploration.q",
        }
    }
}

/// Scan a uniform exploration value over `values` (increasing): at each, the
/// interior equilibrium continued from the previous point (the first from
/// the model without exploration), its spectrum, and the omega-limit
/// amplitude of the ODE run for `t_run` from the model's y0 (or from the
/// equilibrium moved 0.05 towards task 0 when y0 is on a face); then the
/// Hopf points between points. `pairwise`: the pairwise mean field.
///
/// # Errors
/// Bad values, the Eigen key with `pairwise`, or an integration failure.
pub fn scan(
    model: &Model,
    key: ScanKey,
    values: &[f64],
    pairwise: bool,
    t_run: f64,
) -> Result<Scan> {
    let m = model.m;
    if values.is_empty() || values.windows(2).any(|w| !(w[0] < w[1])) {
        return Err(Error::invalid("--scan", "the values must increase"));
    }
    let lo = values[0];
    let hi = values[values.len() - 1];
    match key {
        ScanKey::Epsilon if !(lo >= 0.0 && hi.is_finite()) => {
            return Err(Error::invalid(
                "--scan",
                "ε must be finite and non-negative",
            ))
        }
        ScanKey::Q if !(lo >= 0.0 && hi <= 1.0) => {
            return Err(Error::invalid("--scan", "q must be in [0, 1]"))
        }
        ScanKey::Q if pairwise => {
            return Err(Error::invalid(
                "--scan",
                "the eigen replicator-mutator has no pairwise mean field",
            ))
        }
        _ => {}
    }
    if !(t_run.is_finite() && t_run > 0.0) {
        return Err(Error::invalid("--cycle-time", "must be positive"));
    }
    let at = |v: f64| -> Result<Field> {
        let mut md = model.clone();
        md.exploration = Some(match key {
            ScanKey::Epsilon => Exploration::uniform(v, m),
            ScanKey::Q => Exploration::eigen_uniform(v, &model.k, m),
        });
        Field::of_model(&md, pairwise)
    };
    let window = (t_run / 10.0).max(1e-9);
    let scale = model
        .k
        .iter()
        .fold(0.0f64, |a, &b| a.max(b.abs()))
        .max(1e-300);
    let tol0 = 1e-9 * scale;
    let focus = |a: &Analysis| -> f64 {
        a.eigenvalues
            .simplex
            .iter()
            .filter(|e| e[1].abs() > tol0)
            .map(|e| e[0])
            .fold(f64::NAN, f64::max)
    };
    let mut points = Vec::with_capacity(values.len());
    let mut prev: Option<Vec<f64>> = None;
    for &v in values {
        let f = at(v)?;
        let y = match &prev {
            Some(p) => f.newton(p).or_else(|| f.equilibrium().map(|e| e.0)),
            None => f.equilibrium().map(|e| e.0),
        };
        let (equilibrium, simplex, classification, focus_re) = match &y {
            Some(y) => {
                let a = f.analyze_at(y)?;
                let fr = focus(&a);
                (y.clone(), a.eigenvalues.simplex, a.classification, fr)
            }
            None => (Vec::new(), Vec::new(), "lost".to_string(), f64::NAN),
        };
        let (amplitude, amplitude_before) = match &y {
            Some(y) => omega_amplitude(&f, model, y, t_run, window)?,
            None => (f64::NAN, f64::NAN),
        };
        let periodic = amplitude > 1e-3 && (amplitude - amplitude_before).abs() < 0.02 * amplitude;
        // A centre's closed orbits, or those around a line of equilibria
        // (`non-isolated`: Example 2's pairwise mean field at epsilon = 0 was
        // reported as a limit cycle), are a family, not a limit cycle; and
        // without an equilibrium there is nothing the cycle is around.
        let limit_cycle =
            periodic && !["center", "non-isolated", "lost"].contains(&classification.as_str());
        prev = y.clone().or(prev);
        points.push(ScanPoint {
            value: v,
            equilibrium,
            simplex,
            classification,
            focus_re,
            amplitude,
            amplitude_before,
            periodic,
            limit_cycle,
        });
    }
    // Hopf points: strictly opposite signs (a centre, |re| <= tol, is not a
    // crossing), bisected on the continued equilibrium.
    let mut hopf = Vec::new();
    for w in 0..points.len().saturating_sub(1) {
        let (a, b) = (&points[w], &points[w + 1]);
        let (ra, rb) = (a.focus_re, b.focus_re);
        if !(ra.is_finite() && rb.is_finite()) || a.equilibrium.is_empty() {
            continue;
        }
        if !((ra > tol0 && rb < -tol0) || (ra < -tol0 && rb > tol0)) {
            continue;
        }
        let (mut l, mut r) = (a.value, b.value);
        let mut y = a.equilibrium.clone();
        let sign_l = ra > 0.0;
        let mut ok = true;
        for _ in 0..200 {
            if r - l <= 1e-12 * r.abs().max(1e-3) {
                break;
            }
            let mid = 0.5 * (l + r);
            let f = at(mid)?;
            let Some(z) = f.newton(&y) else {
                ok = false;
                break;
            };
            let re = focus(&f.analyze_at(&z)?);
            if !re.is_finite() {
                ok = false;
                break;
            }
            if (re > 0.0) == sign_l {
                l = mid;
                y = z;
            } else {
                r = mid;
            }
        }
        if ok {
            hopf.push(0.5 * (l + r));
        }
    }
    Ok(Scan {
        key: key.name().into(),
        field: match (key, pairwise) {
            (ScanKey::Q, _) => "eigen",
            (_, true) => "pairwise_mean_field",
            _ => "replicator",
        },
        t_run,
        window,
        points,
        hopf,
    })
}

/// The amplitude `max_i |Y_i(t) − y_i|` over the last `window` of a run of
/// length `t_run` from the model's y0 (interior) or from `y` moved 0.05
/// towards task 0, and over the window before it.
fn omega_amplitude(
    f: &Field,
    model: &Model,
    y: &[f64],
    t_run: f64,
    window: f64,
) -> Result<(f64, f64)> {
    let m = model.m;
    let start: Vec<f64> = if model.y0.iter().all(|&v| v > 0.0) {
        model.y0.clone()
    } else {
        (0..m)
            .map(|i| 0.95 * y[i] + if i == 0 { 0.05 } else { 0.0 })
            .collect()
    };
    let tol = Tolerances {
        rtol: 1e-10,
        atol: 1e-12,
    };
    let tr = f.solve(&start, t_run, tol)?;
    let steps = 4000usize;
    let mut z = vec![0.0; m];
    let mut hint = 0;
    let mut amp = |a: f64, b: f64, hint: &mut usize| {
        let mut mx = 0.0f64;
        for q in 0..=steps {
            let t = a + (b - a) * q as f64 / steps as f64;
            tr.eval_hint(t, &mut z, hint);
            for i in 0..m {
                mx = mx.max((z[i] - y[i]).abs());
            }
        }
        mx
    };
    let before = amp(t_run - 2.0 * window, t_run - window, &mut hint);
    let last = amp(t_run - window, t_run, &mut hint);
    Ok((last, before))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example2(mu: f64, eps: f64) -> Model {
        let mut m = Model::new(
            super::super::example2_k(mu),
            vec![0.1, 0.2, 0.4, 0.3],
            (0..4).map(|i| i.to_string()).collect(),
            "example2".into(),
        )
        .unwrap();
        m.exploration = (eps > 0.0).then(|| Exploration::uniform(eps, 4));
        m
    }

    #[test]
    fn the_exploration_term_sums_to_zero_and_repels_faces() {
        let rates: Vec<f64> = (0..9)
            .map(|q| {
                if q % 4 == 0 {
                    0.0
                } else {
                    0.1 + q as f64 * 0.01
                }
            })
            .collect();
        let y = [0.0, 0.3, 0.7];
        let mut dy = [0.0; 3];
        explore_term(&rates, 3, &y, &mut dy);
        assert!(dy.iter().sum::<f64>().abs() < 1e-15, "{dy:?}");
        assert!(dy[0] > 0.0, "a face Y_0 = 0 is left: {dy:?}");
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let mut md = example2(0.01, 0.02);
        let fields = [
            Field::of_model(&md, false).unwrap(),
            Field::of_model(&md, true).unwrap(),
            {
                md.exploration = Some(Exploration::eigen_uniform(0.05, &md.k, 4));
                Field::of_model(&md, false).unwrap()
            },
        ];
        let y = [0.15, 0.3, 0.2, 0.35];
        for f in &fields {
            let j = f.jacobian(&y);
            for c in 0..4 {
                let h = 1e-6;
                let (mut a, mut b) = (y, y);
                a[c] += h;
                b[c] -= h;
                let (mut fa, mut fb) = ([0.0; 4], [0.0; 4]);
                f.rhs(&a, &mut fa);
                f.rhs(&b, &mut fb);
                for i in 0..4 {
                    let fd = (fa[i] - fb[i]) / (2.0 * h);
                    assert!(
                        (fd - j[i * 4 + c]).abs() < 1e-7,
                        "J[{i}][{c}] = {} against {fd}",
                        j[i * 4 + c]
                    );
                }
            }
        }
    }
}
