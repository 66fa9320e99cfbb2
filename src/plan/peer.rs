//! The pairwise SSA beside a micro cell (`[micro] ssa_peer = R`): the same
//! model, initial counts, control and output times as a macro-discrete cell
//! (`engine = "ssa"`, `ssa.network = "pairwise"`, the micro cell's
//! `time_scale` and `floor`), whose per-pair rates `s |K| / N` are the
//! micro calibration's targets (MODEL.md §4, §7.3). Its R trials run when the
//! sweep is resolved, seeded from the master seed, the cell and the
//! replicate apart from the cell's trials; their per-time means and
//! variances are kept, and the summary compares the micro trials' with them
//! (`ssa_peer_max_abs_z`: the largest |difference of the mean counts| over
//! its SE, over output times and tasks). A cell with exponential dwell
//! times has the SSA with busy robots as its peer (`ssa.dwell`, §14.1).

use super::{recorder, CellPlan, Scratch};
use crate::error::{Error, Result};
use crate::rng::trial_rng;

/// The peer's per-time moments, `[k * M + i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Peer {
    /// Trials.
    pub replicates: u64,
    /// Tasks.
    pub m: usize,
    /// Trials that recorded output time k.
    pub n: Vec<u64>,
    /// Sum of the counts.
    pub sum: Vec<f64>,
    /// Sum of their squares.
    pub sq: Vec<f64>,
}

/// How far a micro cell's mean counts are from its peer's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerGap {
    /// Largest |micro mean - SSA mean| / SE over output times and tasks.
    pub max_abs_z: f64,
    /// Largest |micro mean - SSA mean| of the fractions.
    pub max_abs_diff: f64,
    /// The reference time of the largest |z|.
    pub t_max: f64,
}

/// The spec of a micro cell's peer: `engine = "ssa"`, the micro table
/// replaced by `[ssa]` with the pairwise network and the cell's time scale
/// and floor.
///
/// # Errors
/// A `[micro]` that is not a table.
pub fn peer_table(cell: &toml::Table) -> Result<toml::Table> {
    let mut t = cell.clone();
    let micro = match t.remove("micro") {
        Some(toml::Value::Table(m)) => m,
        None => toml::Table::new(),
        Some(_) => return Err(Error::invalid("micro", "must be a table")),
    };
    let mut ssa = toml::Table::new();
    ssa.insert("network".into(), "pairwise".into());
    ssa.insert(
        "time_scale".into(),
        micro
            .get("time_scale")
            .cloned()
            .unwrap_or(toml::Value::Float(1.0)),
    );
    if let Some(f) = micro.get("floor") {
        ssa.insert("floor".into(), f.clone());
    }
    // Dwell times: the SSA with busy robots (MODEL.md §14.1), the macro
    // counterpart of the exponential law only.
    // A mean of 0 is no dwell (as in the micro engine), whatever the law.
    let no_dwell = |d: &toml::Value| {
        d.get("mean")
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            == Some(0.0)
    };
    if let Some(d) = micro.get("dwell").filter(|d| !no_dwell(d)) {
        let exponential = d
            .get("dist")
            .and_then(|v| v.as_str())
            .is_some_and(|s| s == "exponential");
        if !exponential {
            return Err(Error::invalid(
                "micro.ssa_peer",
                "the SSA peer of a cell with dwell times needs micro.dwell.dist = \"exponential\" (the law of its macro counterpart, MODEL.md §14.1)",
            ));
        }
        ssa.insert("dwell".into(), d.clone());
    }
    t.insert("engine".into(), "ssa".into());
    t.insert("ssa".into(), toml::Value::Table(ssa));
    Ok(t)
}

impl Peer {
    /// Run `replicates` trials of the peer `plan`; `seed(r)` seeds trial r.
    pub fn run(plan: &CellPlan, replicates: u64, seed: impl Fn(u64) -> u64) -> Peer {
        let m = plan.species.len();
        let k1 = plan.t_grid.len();
        let mut p = Peer {
            replicates,
            m,
            n: vec![0; k1],
            sum: vec![0.0; k1 * m],
            sq: vec![0.0; k1 * m],
        };
        let mut sc = Scratch::default();
        for r in 0..replicates {
            let mut rng = trial_rng(seed(r));
            plan.run(&mut rng, &mut sc);
            let rec = recorder(&sc);
            let rows = rec.recorded();
            for (q, &c) in rec.counts[..rows * m].iter().enumerate() {
                p.sum[q] += c as f64;
                p.sq[q] += (c as f64) * (c as f64);
            }
            for n in &mut p.n[..rows] {
                *n += 1;
            }
        }
        p
    }

    /// The gap of the micro cell's sums (`n[k]` trials at time k, summed
    /// counts and squares) to this peer, over the output times that both
    /// sides recorded in two trials or more; `None` where there is no such
    /// time. Where both sides are constant at a time and differ, |z| is
    /// infinite.
    pub fn gap(
        &self,
        n: &[u64],
        sum: &[i64],
        sq: &[i64],
        n_total: i64,
        t_grid: &[f64],
    ) -> Option<PeerGap> {
        let m = self.m;
        let nf = n_total as f64;
        let mut g = PeerGap {
            max_abs_z: 0.0,
            max_abs_diff: 0.0,
            t_max: 0.0,
        };
        let mut any = false;
        for (k, (&t, &nk)) in t_grid.iter().zip(&self.n).enumerate() {
            let (na, nb) = (n.get(k).copied().unwrap_or(0) as f64, nk as f64);
            if na < 2.0 || nb < 2.0 {
                continue;
            }
            any = true;
            for i in 0..m {
                let q = k * m + i;
                let (ma, mb) = (sum[q] as f64 / na, self.sum[q] / nb);
                // The micro side's sums are exact integers: its variance
                // numerator n sq - sum^2 too (zero exactly when constant).
                let nk = n[k] as i128;
                let num = nk * sq[q] as i128 - (sum[q] as i128) * (sum[q] as i128);
                let va = (num.max(0) as f64 / (na * (na - 1.0))).max(0.0);
                let vb = ((self.sq[q] - nb * mb * mb) / (nb - 1.0)).max(0.0);
                let d = (ma - mb).abs();
                g.max_abs_diff = g.max_abs_diff.max(d / nf);
                let se = (va / na + vb / nb).sqrt();
                let z = if se > 0.0 {
                    d / se
                } else if d > 0.0 {
                    f64::INFINITY
                } else {
                    0.0
                };
                if z > g.max_abs_z {
                    g.max_abs_z = z;
                    g.t_max = t;
                }
            }
        }
        any.then_some(g)
    }
}
