//! Per-trial metrics (MODEL.md §8): tracking errors against the reference on
//! the output grid, and extinction facts. Pure functions of a trajectory.

use crate::engine::{Outcome, Recorder, StopReason};
use crate::plan::CellPlan;

/// Tracking errors of one trial.
#[derive(Debug, Clone, PartialEq)]
pub struct Tracking {
    /// RMSE over all output times and tasks.
    pub rmse: f64,
    /// RMSE over output times t_k >= late_from.
    pub rmse_late: f64,
    /// Mean absolute error.
    pub mae: f64,
    /// Largest absolute error.
    pub max_abs_err: f64,
    /// Per-task RMSE.
    pub rmse_task: Vec<f64>,
}

/// The tracking errors of a finished trial from its recorder; a trial that
/// reached t_end with a non-finite tracking error becomes a `NonFinite`
/// failure (one rule for sweeps, recordings and anything else that scores).
pub fn score(plan: &CellPlan, outcome: &mut Outcome, rec: &Recorder) -> Option<Tracking> {
    let tracking = tracking(plan, &rec.counts, rec.recorded());
    if let Some(tr) = &tracking {
        if !tr.rmse.is_finite() && outcome.stop == StopReason::TEnd {
            outcome.stop = StopReason::NonFinite;
        }
    }
    tracking
}

/// Tracking errors of the recorded counts against the plan's reference.
/// `None` for general networks or trials that did not reach the end.
pub fn tracking(plan: &CellPlan, counts: &[i64], recorded: usize) -> Option<Tracking> {
    let reference = plan.reference.as_ref()?;
    let m = plan.n_species();
    let k1 = plan.t_grid.len();
    if recorded < k1 || plan.n_total <= 0 || m == 0 {
        return None;
    }
    let inv_n = 1.0 / plan.n_total as f64;
    let mut acc = Sums::default();
    let mut per = vec![0.0; m];
    // Output times before late_from, then from it: each sum adds the same
    // terms in the same order as one loop over (k, i) would.
    let late = plan.late_from.min(k1) * m;
    let (counts, reference) = (&counts[..k1 * m], &reference[..k1 * m]);
    acc.add::<false>(&counts[..late], &reference[..late], inv_n, &mut per);
    acc.add::<true>(&counts[late..], &reference[late..], inv_n, &mut per);
    let Sums {
        sq,
        sq_late,
        abs,
        mx,
    } = acc;
    let n_late = k1 * m - late;
    Some(Tracking {
        rmse: (sq / (k1 * m) as f64).sqrt(),
        rmse_late: if n_late > 0 {
            (sq_late / n_late as f64).sqrt()
        } else {
            f64::NAN
        },
        mae: abs / (k1 * m) as f64,
        max_abs_err: mx,
        rmse_task: per.iter().map(|&p| (p / k1 as f64).sqrt()).collect(),
    })
}

/// The running sums of [`tracking`].
#[derive(Default)]
struct Sums {
    sq: f64,
    sq_late: f64,
    abs: f64,
    mx: f64,
}

impl Sums {
    /// Add the errors of whole rows of `counts` (M per output time) against
    /// `reference`, into the sums and the per-task squares `per`; `LATE`:
    /// the rows count towards the late RMSE.
    #[inline(always)]
    fn add<const LATE: bool>(
        &mut self,
        counts: &[i64],
        reference: &[f64],
        inv_n: f64,
        per: &mut [f64],
    ) {
        let m = per.len();
        for (c, r) in counts.chunks_exact(m).zip(reference.chunks_exact(m)) {
            for ((&c, &r), p) in c.iter().zip(r).zip(per.iter_mut()) {
                let e = c as f64 * inv_n - r;
                let e2 = e * e;
                self.sq += e2;
                *p += e2;
                if LATE {
                    self.sq_late += e2;
                }
                self.abs += e.abs();
                self.mx = self.mx.max(e.abs());
            }
        }
    }
}

/// Whether the trial saw an extinction.
pub fn extinct(out: &Outcome) -> bool {
    out.t_extinct.is_some()
}
