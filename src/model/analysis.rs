//! Equilibrium and linear-stability analysis of the replicator (MODEL.md §3).
//!
//! The interior equilibrium solves the bordered system `K y - c 1 = 0`,
//! `1^T y = 1` (faer, full-pivot LU; singularity judged from the singular
//! values). The full Jacobian, the simplex spectrum (the reduced Jacobian) and
//! the transverse eigenvalue `-phi` are reported separately: the paper mixes
//! them (AMB-2).

use crate::error::{Error, Result};
use faer::linalg::solvers::Solve;
use faer::Mat;
use serde::Serialize;

/// The result of analysing a payoff matrix.
#[derive(Debug, Clone, Serialize)]
pub struct Analysis {
    /// Number of tasks.
    pub m: usize,
    /// The equilibrium (empty when there is no isolated one).
    pub equilibrium: Vec<f64>,
    /// Whether the equilibrium is isolated (the bordered system is regular).
    pub isolated: bool,
    /// Dimension of the null space of the bordered system (0 when isolated).
    pub null_space_dim: usize,
    /// Whether every component is strictly positive.
    pub interior: bool,
    /// The common fitness c = phi(y).
    pub mean_fitness: f64,
    /// Spectra, as [re, im] pairs.
    pub eigenvalues: Spectra,
    /// The full Jacobian at the equilibrium, row-major.
    pub jacobian: Vec<Vec<f64>>,
    /// center, stable focus, stable node, unstable focus, unstable node, saddle,
    /// saddle-focus (mixed signs with a complex pair),
    /// non-isolated, non-hyperbolic.
    pub classification: String,
    /// With an exploration term: how the equilibrium was found and the
    /// other interior equilibria (absent without one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub exploration: Option<super::explore::ExplorationReport>,
}

/// The three spectra of §3.
#[derive(Debug, Clone, Serialize)]
pub struct Spectra {
    /// The M-1 eigenvalues of the reduced Jacobian (dynamics on the simplex).
    pub simplex: Vec<[f64; 2]>,
    /// The transverse eigenvalue -phi(y).
    pub transverse: [f64; 2],
    /// All M eigenvalues of the full Jacobian.
    pub full: Vec<[f64; 2]>,
}

/// The full Jacobian `J_ik = d_ik (f_i - phi) + Y_i (K_ik - ((K + K^T) Y)_k)`.
pub fn jacobian(k: &[f64], m: usize, y: &[f64]) -> Vec<f64> {
    let f: Vec<f64> = (0..m)
        .map(|i| (0..m).map(|j| k[i * m + j] * y[j]).sum())
        .collect();
    let phi: f64 = (0..m).map(|i| y[i] * f[i]).sum();
    let s: Vec<f64> = (0..m)
        .map(|q| (0..m).map(|l| (k[q * m + l] + k[l * m + q]) * y[l]).sum())
        .collect();
    let mut j = vec![0.0; m * m];
    for i in 0..m {
        for q in 0..m {
            j[i * m + q] = if i == q { f[i] - phi } else { 0.0 } + y[i] * (k[i * m + q] - s[q]);
        }
    }
    j
}

pub(crate) fn eig(a: &[f64], n: usize, topic: &str) -> Result<Vec<[f64; 2]>> {
    if n == 0 {
        return Ok(Vec::new());
    }
    let mat = Mat::<f64>::from_fn(n, n, |i, j| a[i * n + j]);
    let ev = mat.eigenvalues().map_err(|e| Error::Numerical {
        topic: topic.into(),
        msg: format!("eigenvalue computation failed: {e:?}"),
    })?;
    let mut v: Vec<[f64; 2]> = ev.iter().map(|c| [c.re, c.im]).collect();
    v.sort_by(|a, b| b[0].total_cmp(&a[0]).then(b[1].total_cmp(&a[1])));
    Ok(v)
}

/// Solve the bordered system. Returns (y, c) or the null-space dimension.
pub fn equilibrium(k: &[f64], m: usize) -> std::result::Result<(Vec<f64>, f64), usize> {
    let n = m + 1;
    let a = Mat::<f64>::from_fn(n, n, |i, j| {
        if i < m && j < m {
            k[i * m + j]
        } else if i < m && j == m {
            -1.0
        } else if i == m && j < m {
            1.0
        } else {
            0.0
        }
    });
    let sv = a.singular_values().unwrap_or_default();
    let smax = sv.iter().cloned().fold(0.0, f64::max);
    let null = sv.iter().filter(|&&s| s <= 1e-10 * smax.max(1.0)).count();
    if null > 0 || sv.len() != n {
        return Err(null.max(1));
    }
    let mut b = Mat::<f64>::zeros(n, 1);
    b[(m, 0)] = 1.0;
    let x = a.full_piv_lu().solve(&b);
    let y: Vec<f64> = (0..m).map(|i| x[(i, 0)]).collect();
    Ok((y, x[(m, 0)]))
}

/// Analyse the replicator with payoff `k` (M x M, row-major).
///
/// # Errors
/// Only if the eigenvalue solver fails.
pub fn analyze(k: &[f64], m: usize) -> Result<Analysis> {
    let (y, c, isolated, null) = match equilibrium(k, m) {
        Ok((y, c)) => (y, c, true, 0),
        Err(null) => (Vec::new(), f64::NAN, false, null),
    };
    if !isolated {
        return Ok(Analysis {
            m,
            equilibrium: y,
            isolated,
            null_space_dim: null,
            interior: false,
            mean_fitness: c,
            eigenvalues: Spectra {
                simplex: Vec::new(),
                transverse: [f64::NAN, 0.0],
                full: Vec::new(),
            },
            jacobian: Vec::new(),
            classification: "non-isolated".into(),
            exploration: None,
        });
    }
    let interior = y.iter().all(|&v| v > 0.0);
    let j = jacobian(k, m, &y);
    let full = eig(&j, m, "analysis.full")?;
    let r = m - 1;
    let mut jr = vec![0.0; r * r];
    for i in 0..r {
        for q in 0..r {
            jr[i * r + q] = j[i * m + q] - j[i * m + (m - 1)];
        }
    }
    let simplex = eig(&jr, r, "analysis.simplex")?;
    let phi: f64 = (0..m)
        .map(|i| y[i] * (0..m).map(|q| k[i * m + q] * y[q]).sum::<f64>())
        .sum();
    let scale = k.iter().fold(0.0f64, |a, &b| a.max(b.abs())).max(1e-300);
    let classification = classify(&simplex, 1e-9 * scale);
    Ok(Analysis {
        m,
        jacobian: (0..m).map(|i| j[i * m..(i + 1) * m].to_vec()).collect(),
        equilibrium: y,
        isolated,
        null_space_dim: 0,
        interior,
        mean_fitness: c,
        eigenvalues: Spectra {
            simplex,
            transverse: [-phi, 0.0],
            full,
        },
        classification,
        exploration: None,
    })
}

/// Classify an equilibrium from its simplex eigenvalues.
pub fn classify(ev: &[[f64; 2]], tol: f64) -> String {
    let pos = ev.iter().any(|e| e[0] > tol);
    let neg = ev.iter().any(|e| e[0] < -tol);
    let zero = ev.iter().any(|e| e[0].abs() <= tol);
    let complex = ev.iter().any(|e| e[1].abs() > tol);
    let s = match (pos, neg, zero) {
        // Mixed signs with a complex pair: the oscillation grows or decays
        // while another direction does the opposite (Example 2's uniform
        // point below its Hopf point: an unstable focus within a stable
        // direction, MODEL.md §11.2).
        (true, true, _) => {
            if complex {
                "saddle-focus"
            } else {
                "saddle"
            }
        }
        (false, false, true) => "center",
        (false, true, false) => {
            if complex {
                "stable focus"
            } else {
                "stable node"
            }
        }
        (true, false, false) => {
            if complex {
                "unstable focus"
            } else {
                "unstable node"
            }
        }
        _ => "non-hyperbolic",
    };
    s.to_string()
}
