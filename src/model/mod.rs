//! Task models: the payoff matrix K, its task graph, the reactions it implies,
//! the presets of the paper's examples, the replicator ODE and its analysis.
//!
//! A [`Model`] is validated once at construction (square, finite, M >= 2,
//! connected task graph, a reference initial state on the simplex) and is
//! immutable afterwards. Nothing here knows about files or engines.

pub mod analysis;
pub mod explore;
pub mod law;
pub mod lna;
pub mod ode;

use crate::error::{Error, Result};
use serde::Deserialize;
use std::collections::BTreeMap;

/// The `[model]` table of a spec file.
#[derive(Debug, Clone, Default, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// `example1` or `example2`.
    pub preset: Option<String>,
    /// Preset parameters (`k10`, `k12`, `k20`, `k21` for example1; `mu` for example2).
    #[serde(default)]
    pub params: BTreeMap<String, f64>,
    /// A custom payoff matrix, row i, column j.
    pub payoff: Option<Vec<Vec<f64>>>,
    /// The reference initial state Y*(0) (fractions summing to 1).
    pub y0: Option<Vec<f64>>,
    /// Optional task names (default "0", "1", ...).
    pub tasks: Option<Vec<String>>,
    /// Spontaneous task switching (MODEL.md §11).
    pub exploration: Option<explore::ExplorationSpec>,
}

/// A validated task model.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// Number of tasks M.
    pub m: usize,
    /// Payoff matrix, row-major, `k[i * m + j]` = K_ij.
    pub k: Vec<f64>,
    /// Reference initial state Y*(0).
    pub y0: Vec<f64>,
    /// Task names.
    pub tasks: Vec<String>,
    /// A short description of where the matrix came from.
    pub origin: String,
    /// Spontaneous task switching (MODEL.md §11); `None` without it (or
    /// with every rate 0).
    pub exploration: Option<explore::Exploration>,
}

/// Example 1 (Lotka-Volterra type, 3 tasks): parameter names and defaults.
pub const EXAMPLE1_PARAMS: [(&str, f64); 4] =
    [("k10", 2.0), ("k12", 0.2), ("k20", 1.5), ("k21", 0.4)];
/// Example 1 reference initial state.
pub const EXAMPLE1_Y0: [f64; 3] = [0.2, 0.2, 0.6];
/// Example 2 (Schuster, 4 tasks): default mu.
pub const EXAMPLE2_MU: f64 = 0.01;
/// Example 2 reference initial state.
pub const EXAMPLE2_Y0: [f64; 4] = [0.1, 0.2, 0.4, 0.3];

/// One reaction of the pairwise network implied by the sign rule (MODEL.md §4):
/// a `loser` robot meeting a `winner` robot becomes `winner`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairReaction {
    /// The matrix entry (i, j) the channel comes from.
    pub entry: (usize, usize),
    /// The task that gains a robot.
    pub winner: usize,
    /// The task that loses a robot.
    pub loser: usize,
    /// |K_ij| in ODE units.
    pub magnitude: f64,
}

/// Parse a matrix entry key: "ij" with one digit each (M <= 10) or "i,j".
pub fn parse_entry_key(key: &str, m: usize, topic: &str) -> Result<(usize, usize)> {
    let bad = || {
        Error::invalid(
            format!("{topic}.{key}"),
            format!("entry keys are \"ij\" with 0-based digits (\"10\" is row 1, column 0) or \"i,j\"; tasks are 0..{}", m - 1),
        )
    };
    let (i, j) = if let Some((a, b)) = key.split_once(',') {
        (
            a.trim().parse::<usize>().map_err(|_| bad())?,
            b.trim().parse::<usize>().map_err(|_| bad())?,
        )
    } else {
        let d: Vec<char> = key.chars().collect();
        if d.len() != 2 || m > 10 {
            return Err(bad());
        }
        (
            d[0].to_digit(10).ok_or_else(bad)? as usize,
            d[1].to_digit(10).ok_or_else(bad)? as usize,
        )
    };
    if i >= m || j >= m {
        return Err(bad());
    }
    Ok((i, j))
}

impl Model {
    /// Build a model from its spec table.
    ///
    /// # Errors
    /// Names the offending field (`model.params.k99`, `model.payoff`, `model.y0`).
    pub fn from_spec(spec: &ModelSpec) -> Result<Model> {
        let (k, m, origin, default_y0): (Vec<f64>, usize, String, Option<Vec<f64>>) =
            match (&spec.preset, &spec.payoff) {
                (Some(_), Some(_)) => {
                    return Err(Error::invalid(
                        "model",
                        "give either `preset` or `payoff`, not both",
                    ))
                }
                (None, None) => {
                    return Err(Error::invalid(
                        "model",
                        "no model: set `preset` (example1, example2) or `payoff`",
                    ))
                }
                (Some(p), None) => {
                    let (k, m, origin, y0) = preset(p, &spec.params)?;
                    (k, m, origin, Some(y0))
                }
                (None, Some(rows)) => {
                    if let Some(name) = spec.params.keys().next() {
                        return Err(Error::invalid(
                            format!("model.params.{name}"),
                            "`params` apply to presets only; a custom `payoff` is given in full",
                        ));
                    }
                    let m = rows.len();
                    for (i, r) in rows.iter().enumerate() {
                        if r.len() != m {
                            return Err(Error::invalid(
                                "model.payoff",
                                format!(
                                    "matrix is not square: {m} rows but row {i} has {} entries",
                                    r.len()
                                ),
                            ));
                        }
                    }
                    (rows.concat(), m, "custom".to_string(), None)
                }
            };
        let y0 = match (&spec.y0, default_y0) {
            (Some(y), _) => y.clone(),
            (None, Some(y)) => y,
            (None, None) => vec![1.0 / m as f64; m],
        };
        let tasks = match &spec.tasks {
            Some(t) => t.clone(),
            None => (0..m).map(|i| i.to_string()).collect(),
        };
        let mut model = Model::new(k, y0, tasks, origin)?;
        if let Some(e) = &spec.exploration {
            model.exploration = explore::Exploration::from_spec(e, &model.k, model.m)?;
        }
        Ok(model)
    }

    /// Build and validate a model from a row-major matrix.
    ///
    /// # Errors
    /// M < 2, non-finite entries, a disconnected task graph, a bad `y0` or
    /// wrong number of task names.
    pub fn new(k: Vec<f64>, y0: Vec<f64>, tasks: Vec<String>, origin: String) -> Result<Model> {
        let m = (k.len() as f64).sqrt().round() as usize;
        if m * m != k.len() {
            return Err(Error::invalid("model.payoff", "matrix is not square"));
        }
        if m < 2 {
            return Err(Error::invalid(
                "model.payoff",
                format!("a model needs at least 2 tasks, got {m}"),
            ));
        }
        if m > ode::MAX_TASKS {
            return Err(Error::invalid(
                "model.payoff",
                format!("at most {} tasks are supported, got {m}", ode::MAX_TASKS),
            ));
        }
        for i in 0..m {
            for j in 0..m {
                let v = k[i * m + j];
                if !v.is_finite() {
                    return Err(Error::invalid(
                        "model.payoff",
                        format!("entry ({i},{j}) is not finite: {v}"),
                    ));
                }
            }
        }
        validate_simplex(&y0, m, "model.y0")?;
        if tasks.len() != m {
            return Err(Error::invalid(
                "model.tasks",
                format!("{} names for {m} tasks", tasks.len()),
            ));
        }
        for (a, name) in tasks.iter().enumerate() {
            if name.is_empty() || tasks[..a].contains(name) {
                return Err(Error::invalid(
                    "model.tasks",
                    format!("task names must be distinct and non-empty; `{name}` is not"),
                ));
            }
        }
        let model = Model {
            m,
            k,
            y0,
            tasks,
            origin,
            exploration: None,
        };
        model.check_connected()?;
        Ok(model)
    }

    /// K_ij.
    #[inline]
    pub fn kij(&self, i: usize, j: usize) -> f64 {
        self.k[i * self.m + j]
    }

    /// Edges of the task graph: ordered pairs (i, j), i != j, with K_ij != 0
    /// (lexicographic order).
    pub fn edges(&self) -> Vec<(usize, usize)> {
        let m = self.m;
        let mut e = Vec::new();
        for i in 0..m {
            for j in 0..m {
                if i != j && self.kij(i, j) != 0.0 {
                    e.push((i, j));
                }
            }
        }
        e
    }

    fn check_connected(&self) -> Result<()> {
        let m = self.m;
        let mut seen = vec![false; m];
        let mut stack = vec![0usize];
        seen[0] = true;
        while let Some(a) = stack.pop() {
            for (b, s) in seen.iter_mut().enumerate() {
                if !*s && a != b && (self.k[a * m + b] != 0.0 || self.k[b * m + a] != 0.0) {
                    *s = true;
                    stack.push(b);
                }
            }
        }
        let unreachable: Vec<String> = (0..m)
            .filter(|&i| !seen[i])
            .map(|i| self.tasks[i].clone())
            .collect();
        if !unreachable.is_empty() {
            return Err(Error::invalid(
                "model.payoff",
                format!(
                    "the task graph is not connected: task(s) {} cannot be reached from task {} (an edge needs K_ij or K_ji non-zero)",
                    unreachable.join(", "),
                    self.tasks[0]
                ),
            ));
        }
        Ok(())
    }

    /// The pairwise reactions implied by the sign rule (MODEL.md §4): for every
    /// edge (i, j), K_ij > 0 turns a j-robot into i, K_ij < 0 an i-robot into j.
    pub fn pair_reactions(&self) -> Vec<PairReaction> {
        self.edges()
            .into_iter()
            .map(|(i, j)| {
                let v = self.kij(i, j);
                let (winner, loser) = if v > 0.0 { (i, j) } else { (j, i) };
                PairReaction {
                    entry: (i, j),
                    winner,
                    loser,
                    magnitude: v.abs(),
                }
            })
            .collect()
    }

    /// The antisymmetric matrix K - K^T whose replicator is the mean field of
    /// the pairwise network (MODEL.md §4, AMB-3).
    pub fn pairwise_mean_field(&self) -> Model {
        let m = self.m;
        let mut k = vec![0.0; m * m];
        for i in 0..m {
            for j in 0..m {
                k[i * m + j] = self.kij(i, j) - self.kij(j, i);
            }
        }
        Model {
            m,
            k,
            y0: self.y0.clone(),
            tasks: self.tasks.clone(),
            origin: format!("{} (pairwise mean field K - K^T)", self.origin),
            exploration: self.exploration.clone(),
        }
    }

    /// The mean field of the pairwise network with exponential dwell times
    /// of mean `d` (reference time units; MODEL.md §14.1), integrated from
    /// `y0` (every robot active) on `[0, t_end]`: Y_i = a_i + b_i, with the
    /// active fractions `a` and the busy ones `b` following
    /// * for each reaction "a j-robot becomes i" of [`Model::pair_reactions`],
    ///   `|K_ij| a_i a_j` from `a_j` to `b_i`;
    /// * for each exploration rate `m_ij`, `m_ij a_j` from `a_j` to `b_i`;
    /// * the release `b_i / d` from `b_i` to `a_i`.
    ///
    /// As `d -> 0` this is the replicator with K − Kᵀ plus the exploration.
    ///
    /// # Errors
    /// A `d` that is not positive and finite, the Eigen form (no robot
    /// mechanism), or an integration failure.
    pub fn dwell_mean_field(
        &self,
        d: f64,
        t_end: f64,
        tol: ode::Tolerances,
    ) -> Result<ode::Trajectory> {
        let m = self.m;
        if !(d.is_finite() && d > 0.0) {
            return Err(Error::invalid(
                "dwell.mean",
                format!("the mean field with dwell times needs a positive, finite mean, got {d}"),
            ));
        }
        let explore: &[f64] = match &self.exploration {
            None => &[],
            Some(explore::Exploration::Parallel { rates }) => rates,
            Some(explore::Exploration::Eigen { .. }) => {
                return Err(Error::invalid(
                    "model.exploration.form",
                    "the eigen replicator-mutator has no robot mechanism and no mean field with dwell times; use form = \"parallel\"",
                ))
            }
        };
        let reactions: Vec<(usize, usize, f64)> = self
            .pair_reactions()
            .iter()
            .map(|r| (r.winner, r.loser, r.magnitude))
            .collect();
        let release = 1.0 / d;
        let rhs = |_t: f64, x: &[f64], dx: &mut [f64]| {
            let (a, b) = x.split_at(m);
            dx.iter_mut().for_each(|v| *v = 0.0);
            for &(w, l, c) in &reactions {
                let flux = c * a[w] * a[l];
                dx[l] -= flux;
                dx[m + w] += flux;
            }
            if !explore.is_empty() {
                for i in 0..m {
                    for j in 0..m {
                        let flux = explore[i * m + j] * a[j];
                        dx[j] -= flux;
                        dx[m + i] += flux;
                    }
                }
            }
            for i in 0..m {
                let flux = release * b[i];
                dx[m + i] -= flux;
                dx[i] += flux;
            }
        };
        let x0: Vec<f64> = self
            .y0
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, m))
            .collect();
        let sol = ode::integrate(rhs, 0.0, &x0, t_end, tol)?;
        Ok(ode::Trajectory::from_dense(sol.summed_halves(), m))
    }

    /// The Lipschitz bound of the reference replicator, max K - min K (§6.4).
    pub fn lipschitz_bound(&self) -> f64 {
        let mx = self.k.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mn = self.k.iter().cloned().fold(f64::INFINITY, f64::min);
        (mx - mn).max(f64::MIN_POSITIVE)
    }
}

/// Check that `y` is a point of the M-simplex.
pub fn validate_simplex(y: &[f64], m: usize, topic: &str) -> Result<()> {
    if y.len() != m {
        return Err(Error::invalid(
            topic,
            format!("has {} entries but the model has {m} tasks", y.len()),
        ));
    }
    for (i, &v) in y.iter().enumerate() {
        if !v.is_finite() || v < 0.0 {
            return Err(Error::invalid(
                topic,
                format!("entry {i} is {v}; fractions must be finite and non-negative"),
            ));
        }
    }
    let s: f64 = y.iter().sum();
    if (s - 1.0).abs() > 1e-9 {
        return Err(Error::invalid(
            topic,
            format!("fractions sum to {s}, not 1"),
        ));
    }
    Ok(())
}

/// The payoff matrix of the paper's Example 1 (row-major, M = 3):
/// `[[0, 0, 0], [k10, 0, -k12], [-k20, k21, 0]]`.
pub fn example1_k(k10: f64, k12: f64, k20: f64, k21: f64) -> Vec<f64> {
    vec![0.0, 0.0, 0.0, k10, 0.0, -k12, -k20, k21, 0.0]
}

/// The payoff matrix of the paper's Example 2 (row-major, M = 4): the
/// cyclic model with parameter `mu`.
pub fn example2_k(mu: f64) -> Vec<f64> {
    #[rustfmt::skip]
    let k = vec![
        0.0, 1.0, -mu, 0.0,
        0.0, 0.0, 1.0, -mu,
        -mu, 0.0, 0.0, 1.0,
        1.0, -mu, 0.0, 0.0,
    ];
    k
}

fn preset(
    name: &str,
    params: &BTreeMap<String, f64>,
) -> Result<(Vec<f64>, usize, String, Vec<f64>)> {
    let take = |allowed: &[(&str, f64)]| -> Result<Vec<f64>> {
        for (key, v) in params {
            if !allowed.iter().any(|(n, _)| n == key) {
                let names: Vec<&str> = allowed.iter().map(|(n, _)| *n).collect();
                return Err(Error::invalid(
                    format!("model.params.{key}"),
                    format!(
                        "unknown parameter of preset `{name}`; it has {}",
                        names.join(", ")
                    ),
                ));
            }
            if !v.is_finite() {
                return Err(Error::invalid(
                    format!("model.params.{key}"),
                    "must be finite",
                ));
            }
        }
        Ok(allowed
            .iter()
            .map(|(n, d)| params.get(*n).copied().unwrap_or(*d))
            .collect())
    };
    match name {
        "example1" => {
            let p = take(&EXAMPLE1_PARAMS)?;
            let (k10, k12, k20, k21) = (p[0], p[1], p[2], p[3]);
            let k = example1_k(k10, k12, k20, k21);
            let origin = format!("example1 (k10={k10}, k12={k12}, k20={k20}, k21={k21})");
            Ok((k, 3, origin, EXAMPLE1_Y0.to_vec()))
        }
        "example2" => {
            let p = take(&[("mu", EXAMPLE2_MU)])?;
            let mu = p[0];
            let k = example2_k(mu);
            Ok((k, 4, format!("example2 (mu={mu})"), EXAMPLE2_Y0.to_vec()))
        }
        other => Err(Error::invalid(
            "model.preset",
            format!("unknown preset `{other}`; presets are example1, example2"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(preset: &str) -> ModelSpec {
        ModelSpec {
            preset: Some(preset.into()),
            ..Default::default()
        }
    }

    #[test]
    fn example1_matrix_and_reactions() {
        let m = Model::from_spec(&spec("example1")).unwrap();
        assert_eq!(m.k, vec![0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0]);
        assert_eq!(m.edges(), vec![(1, 0), (1, 2), (2, 0), (2, 1)]);
        let r = m.pair_reactions();
        // (1,0) positive: a 0-robot becomes 1; (1,2) negative: a 1-robot becomes 2.
        assert_eq!((r[0].winner, r[0].loser), (1, 0));
        assert_eq!((r[1].winner, r[1].loser), (2, 1));
        assert_eq!((r[2].winner, r[2].loser), (0, 2));
        assert_eq!((r[3].winner, r[3].loser), (2, 1));
        assert!((m.lipschitz_bound() - 3.5).abs() < 1e-15);
    }

    #[test]
    fn unknown_param_is_named() {
        let mut s = spec("example1");
        s.params.insert("k99".into(), 1.0);
        let e = Model::from_spec(&s).unwrap_err().to_string();
        assert!(e.contains("model.params.k99"), "{e}");
    }

    /// The mean field with dwell times (§14.1) keeps the fractions on the
    /// simplex (a conserved quantity of the channels), and tends to the
    /// replicator with K − Kᵀ (plus the exploration) as the mean dwell goes
    /// to 0: within 2e-3 at d = 1e-3 over t in [0, 5] (the busy fraction is
    /// of order d times the switching rate), and clearly apart at d = 1.
    #[test]
    fn the_mean_field_with_dwell_tends_to_the_pairwise_one() {
        let mut model = Model::from_spec(&spec("example1")).unwrap();
        for explore in [None, Some(explore::Exploration::uniform(0.3, 3))] {
            model.exploration = explore;
            let plain = explore::Field::of_model(&model, true)
                .unwrap()
                .solve(&model.y0, 5.0, ode::Tolerances::default())
                .unwrap();
            let (mut y, mut z) = (vec![0.0; 3], vec![0.0; 3]);
            for (d, near) in [(1e-3, true), (1.0, false)] {
                let busy = model
                    .dwell_mean_field(d, 5.0, ode::Tolerances::default())
                    .unwrap();
                let mut gap: f64 = 0.0;
                for k in 0..=50 {
                    let t = 0.1 * k as f64;
                    busy.eval(t, &mut y);
                    plain.eval(t, &mut z);
                    let sum: f64 = y.iter().sum();
                    assert!((sum - 1.0).abs() < 1e-9, "d = {d}, t = {t}: sum {sum}");
                    gap = gap.max(
                        y.iter()
                            .zip(&z)
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0, f64::max),
                    );
                }
                if near {
                    assert!(gap < 2e-3, "d = {d}: {gap} from the pairwise mean field");
                } else {
                    assert!(
                        gap > 0.02,
                        "d = {d}: only {gap} from the pairwise mean field"
                    );
                }
            }
        }
        assert!(model
            .dwell_mean_field(0.0, 5.0, ode::Tolerances::default())
            .is_err());
    }

    #[test]
    fn entry_keys() {
        assert_eq!(parse_entry_key("10", 3, "g").unwrap(), (1, 0));
        assert_eq!(parse_entry_key("1,2", 3, "g").unwrap(), (1, 2));
        assert!(parse_entry_key("13", 3, "g").is_err());
        assert!(parse_entry_key("x", 3, "g").is_err());
    }
}
