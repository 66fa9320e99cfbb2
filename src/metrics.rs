//! Per-trial metrics (MODEL.md §8): tracking errors against the reference on
//! the output grid, and extinction facts. Pure functions of a trajectory.

use crate::engine::{Outcome, Recorder, StopReason};
use crate::plan::{CellPlan, GROUP};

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
    scored(outcome, tracking(plan, &rec.counts, rec.recorded()))
}

/// [`score`] with the tracking errors already summed (by [`tracking`] or
/// [`tracking_group`]).
pub fn scored(outcome: &mut Outcome, tracking: Option<Tracking>) -> Option<Tracking> {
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

/// [`tracking`] of [`GROUP`] trials at once, each the same value, bit for
/// bit: each trial's sums add the same terms in the same order, and the
/// trials' chains of dependent additions run side by side (one trial's
/// sums are bound by their latency). A trial that did not record every
/// output time is scored alone (`None`, as [`tracking`] gives it).
pub fn tracking_group(plan: &CellPlan, recs: &[Recorder; GROUP]) -> [Option<Tracking>; GROUP] {
    let k1 = plan.t_grid.len();
    let m = plan.n_species();
    let whole = recs
        .iter()
        .all(|r| r.recorded() >= k1 && r.counts.len() >= k1 * m);
    let Some(reference) = plan.reference.as_ref().filter(|_| whole) else {
        return std::array::from_fn(|j| tracking(plan, &recs[j].counts, recs[j].recorded()));
    };
    if plan.n_total <= 0 || m == 0 || reference.len() < k1 * m {
        return std::array::from_fn(|_| None);
    }
    let inv_n = 1.0 / plan.n_total as f64;
    let mut acc: [Sums; GROUP] = Default::default();
    let mut per = vec![[0.0f64; GROUP]; m];
    let late = plan.late_from.min(k1) * m;
    let counts: [&[i64]; GROUP] = std::array::from_fn(|j| &recs[j].counts[..k1 * m]);
    let reference = &reference[..k1 * m];
    for q in 0..k1 * m {
        let r = reference[q];
        let p = &mut per[q % m];
        let is_late = q >= late;
        for j in 0..GROUP {
            acc[j].term(counts[j][q], r, inv_n, &mut p[j], is_late);
        }
    }
    let n_late = k1 * m - late;
    std::array::from_fn(|j| {
        let Sums {
            sq,
            sq_late,
            abs,
            mx,
        } = acc[j];
        Some(Tracking {
            rmse: (sq / (k1 * m) as f64).sqrt(),
            rmse_late: if n_late > 0 {
                (sq_late / n_late as f64).sqrt()
            } else {
                f64::NAN
            },
            mae: abs / (k1 * m) as f64,
            max_abs_err: mx,
            rmse_task: per.iter().map(|p| (p[j] / k1 as f64).sqrt()).collect(),
        })
    })
}

/// The running sums of [`tracking`].
#[derive(Default, Clone, Copy)]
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
                self.term(c, r, inv_n, p, LATE);
            }
        }
    }

    /// One term: count `c` against reference `r`, into the sums and the
    /// task's square `per`.
    #[inline(always)]
    fn term(&mut self, c: i64, r: f64, inv_n: f64, per: &mut f64, late: bool) {
        let e = c as f64 * inv_n - r;
        let e2 = e * e;
        self.sq += e2;
        *per += e2;
        if late {
            self.sq_late += e2;
        }
        self.abs += e.abs();
        self.mx = self.mx.max(e.abs());
    }
}

/// Whether the trial saw an extinction.
pub fn extinct(out: &Outcome) -> bool {
    out.t_extinct.is_some()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Scratch;
    use crate::rng::{trial_rng, trial_seed};

    /// The tracking errors summed side by side are each trial's own, bit
    /// for bit: groups of four controlled and open-loop trials of the shipped
    /// SSA1c and SSA2c, Extrande and frozen, with groups where some trials
    /// stop early (an event budget), which are scored alone, as `None`.
    #[test]
    fn grouped_tracking_is_each_trials_own() {
        let bits = |t: &Option<Tracking>| {
            t.as_ref().map(|t| {
                let mut v = vec![t.rmse, t.rmse_late, t.mae, t.max_abs_err];
                v.extend(&t.rmse_task);
                v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>()
            })
        };
        let (mut full, mut partial) = (0, 0);
        for spec in ["ssa1c", "ssa2c"] {
            for sets in [
                vec![],
                vec!["control.method=frozen"],
                vec!["control.enabled=false"],
                vec!["max_events=300"],
            ] {
                if spec == "ssa2c" && sets.len() == 1 && sets[0].starts_with("control.enabled") {
                    // Its uncontrolled edges have no rates of their own.
                    continue;
                }
                let path = format!("{}/sweeps/{spec}.toml", env!("CARGO_MANIFEST_DIR"));
                let mut t =
                    crate::spec::parse_table(&std::fs::read_to_string(&path).unwrap(), spec)
                        .unwrap();
                for s in &sets {
                    let (k, v) = s.split_once('=').unwrap();
                    let v: toml::Value =
                        v.parse::<i64>()
                            .map(toml::Value::from)
                            .unwrap_or_else(|_| match v {
                                "false" => false.into(),
                                _ => v.into(),
                            });
                    crate::spec::set_dotted(&mut t, k, v).unwrap();
                }
                let plan = CellPlan::new(&crate::spec::typed(&t, spec).unwrap()).unwrap();
                assert!(plan.groups_trials(), "{spec} {sets:?}");
                let mut sc = Scratch::default();
                for g in 0..6u64 {
                    let mut rngs: [_; GROUP] =
                        std::array::from_fn(|j| trial_rng(trial_seed(3, spec, g * 4 + j as u64)));
                    let (_, recs) = plan.run_group(&mut rngs, &mut sc).unwrap();
                    let grouped = tracking_group(&plan, recs);
                    for (j, rec) in recs.iter().enumerate() {
                        let alone = tracking(&plan, &rec.counts, rec.recorded());
                        assert_eq!(bits(&grouped[j]), bits(&alone), "{spec} {sets:?} {g} {j}");
                        if alone.is_some() {
                            full += 1;
                        } else {
                            partial += 1;
                        }
                    }
                }
            }
        }
        assert!(
            full > 100 && partial > 10,
            "{full} scored, {partial} stopped early"
        );
    }
}
