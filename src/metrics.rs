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
/// A failed trial is not scored, even where its engine recorded every
/// output time before the budget ran out (the micro engine's last step).
pub fn score(plan: &CellPlan, outcome: &mut Outcome, rec: &Recorder) -> Option<Tracking> {
    score_summing(plan, outcome, rec, None)
}

/// [`score`] with the sums of [`tracking_summing`] (a failed trial adds
/// nothing to them).
pub fn score_summing(
    plan: &CellPlan,
    outcome: &mut Outcome,
    rec: &Recorder,
    sums: Option<(&mut [i64], &mut [i64])>,
) -> Option<Tracking> {
    if outcome.stop.failed() {
        return None;
    }
    let tracking = tracking_summing(plan, &rec.counts, rec.recorded(), sums);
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
    tracking_summing(plan, counts, recorded, None)
}

/// [`tracking`], adding in the same pass each count of the grid to `sums`
/// and its square to `squares` (as many as the grid's counts), when it
/// returns `Some`; with `None` the sums are untouched. The caller vouches
/// that every count is in `[0, 2^32)` and that no sum can overflow. The
/// integer work fills the time the tracking's chain of additions waits.
pub fn tracking_summing(
    plan: &CellPlan,
    counts: &[i64],
    recorded: usize,
    sums: Option<(&mut [i64], &mut [i64])>,
) -> Option<Tracking> {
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
    // Rows of a fixed width for the usual task counts (the same operations
    // in the same order, without a loop per row).
    macro_rules! rows {
        ($($w:literal)*) => {
            match (m, sums) {
                $(($w, None) => {
                    let p: &mut [f64; $w] = (&mut per[..]).try_into().expect("row width");
                    acc.add_rows::<$w, false, false>(&counts[..late], &reference[..late], inv_n, p, &mut [], &mut []);
                    acc.add_rows::<$w, true, false>(&counts[late..], &reference[late..], inv_n, p, &mut [], &mut []);
                })*
                $(($w, Some((s, q))) => {
                    let p: &mut [f64; $w] = (&mut per[..]).try_into().expect("row width");
                    let (s, q) = (&mut s[..k1 * m], &mut q[..k1 * m]);
                    let (s0, s1) = s.split_at_mut(late);
                    let (q0, q1) = q.split_at_mut(late);
                    acc.add_rows::<$w, false, true>(&counts[..late], &reference[..late], inv_n, p, s0, q0);
                    acc.add_rows::<$w, true, true>(&counts[late..], &reference[late..], inv_n, p, s1, q1);
                })*
                (_, sums) => {
                    acc.add::<false>(&counts[..late], &reference[..late], inv_n, &mut per);
                    acc.add::<true>(&counts[late..], &reference[late..], inv_n, &mut per);
                    if let Some((s, q)) = sums {
                        add_plain(s, q, counts);
                    }
                }
            }
        };
    }
    rows!(1 2 3 4 5 6 7 8);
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

/// Add each count to `sums` and its square to `squares`, in plain
/// arithmetic on the counts as 32-bit values: the caller vouches that every
/// count is in `[0, 2^32)` and that no sum can overflow.
#[inline]
pub fn add_plain(sums: &mut [i64], squares: &mut [i64], counts: &[i64]) {
    for ((s, q), &c) in sums.iter_mut().zip(squares.iter_mut()).zip(counts) {
        add_count(s, q, c);
    }
}

/// One count of [`add_plain`] (also added in the tracking's pass).
#[inline(always)]
fn add_count(sum: &mut i64, square: &mut i64, c: i64) {
    let v = i64::from(c as u32);
    *sum += v;
    *square += v * v;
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

    /// [`Sums::add`] for rows of exactly `M` tasks: the same terms, added
    /// in the same order, with the sums held in registers. `SUM`: each
    /// count is also added to `sums` and its square to `squares` (as long
    /// as `counts`; counts in `[0, 2^32)`).
    #[inline(always)]
    fn add_rows<const M: usize, const LATE: bool, const SUM: bool>(
        &mut self,
        counts: &[i64],
        reference: &[f64],
        inv_n: f64,
        per: &mut [f64; M],
        sums: &mut [i64],
        squares: &mut [i64],
    ) {
        let (counts, _) = counts.as_chunks::<M>();
        let (reference, _) = reference.as_chunks::<M>();
        let Sums {
            mut sq,
            mut sq_late,
            mut abs,
            mut mx,
        } = *self;
        let mut p = *per;
        macro_rules! term {
            ($c:expr, $r:expr, $i:expr) => {{
                let e = $c as f64 * inv_n - $r;
                let e2 = e * e;
                sq += e2;
                p[$i] += e2;
                if LATE {
                    sq_late += e2;
                }
                let a = e.abs();
                abs += a;
                // f64::max here: mx is never NaN, and a NaN a leaves it.
                mx = if a > mx { a } else { mx };
            }};
        }
        if SUM {
            let (sums, _) = sums.as_chunks_mut::<M>();
            let (squares, _) = squares.as_chunks_mut::<M>();
            assert!(sums.len() == counts.len() && squares.len() == counts.len());
            for ((c, r), (s, q)) in counts
                .iter()
                .zip(reference)
                .zip(sums.iter_mut().zip(squares))
            {
                for i in 0..M {
                    term!(c[i], r[i], i);
                    add_count(&mut s[i], &mut q[i], c[i]);
                }
            }
        } else {
            for (c, r) in counts.iter().zip(reference) {
                for i in 0..M {
                    term!(c[i], r[i], i);
                }
            }
        }
        *self = Sums {
            sq,
            sq_late,
            abs,
            mx,
        };
        *per = p;
    }
}

/// Whether the trial saw an extinction.
pub fn extinct(out: &Outcome) -> bool {
    out.t_extinct.is_some()
}

#[cfg(test)]
mod tests {
    use super::Sums;
    use rand::{Rng, SeedableRng};

    /// The fixed-width rows add the same terms in the same order as the
    /// general loop: every sum equal bit for bit, for every width the
    /// tracking dispatches and either side of the late split.
    #[test]
    fn fixed_width_rows_are_the_general_loop_bit_for_bit() {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        macro_rules! check {
            ($($w:literal)*) => {$(
                for rows in [0usize, 1, 5, 1001] {
                    let counts: Vec<i64> = (0..rows * $w).map(|_| rng.random_range(0..=102)).collect();
                    let mut reference: Vec<f64> = (0..rows * $w).map(|_| rng.random::<f64>()).collect();
                    if rows > 1 {
                        // A NaN reference value: max_abs_err keeps what it had.
                        reference[$w] = f64::NAN;
                    }
                    let split = rows / 3 * $w;
                    let (mut a, mut b) = (Sums::default(), Sums::default());
                    let (mut pa, mut pb) = (vec![0.0; $w], [0.0; $w]);
                    a.add::<false>(&counts[..split], &reference[..split], 1.0 / 102.0, &mut pa);
                    a.add::<true>(&counts[split..], &reference[split..], 1.0 / 102.0, &mut pa);
                    b.add_rows::<$w, false, false>(&counts[..split], &reference[..split], 1.0 / 102.0, &mut pb, &mut [], &mut []);
                    b.add_rows::<$w, true, false>(&counts[split..], &reference[split..], 1.0 / 102.0, &mut pb, &mut [], &mut []);
                    let bits = |s: &Sums| [s.sq, s.sq_late, s.abs, s.mx].map(f64::to_bits);
                    assert_eq!(bits(&a), bits(&b), "width {}, {rows} rows", $w);
                    // The same pass adding the counts and their squares.
                    let (mut c, mut pc) = (Sums::default(), [0.0; $w]);
                    let (mut sums, mut squares) = (vec![5i64; rows * $w], vec![7i64; rows * $w]);
                    let (s0, s1) = sums.split_at_mut(split);
                    let (q0, q1) = squares.split_at_mut(split);
                    c.add_rows::<$w, false, true>(&counts[..split], &reference[..split], 1.0 / 102.0, &mut pc, s0, q0);
                    c.add_rows::<$w, true, true>(&counts[split..], &reference[split..], 1.0 / 102.0, &mut pc, s1, q1);
                    assert_eq!(bits(&a), bits(&c), "width {}, {rows} rows, summing", $w);
                    assert_eq!(pb.map(f64::to_bits), pc.map(f64::to_bits), "width {}", $w);
                    assert_eq!(sums, counts.iter().map(|&v| 5 + v).collect::<Vec<_>>());
                    assert_eq!(squares, counts.iter().map(|&v| 7 + v * v).collect::<Vec<_>>());
                    assert_eq!(
                        pa.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        pb.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        "width {}, {rows} rows", $w
                    );
                }
            )*};
        }
        check!(1 2 3 4 5 6 7 8);
    }
}
