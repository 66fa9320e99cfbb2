//! The summary table, folded cell by cell from the trials in trial order
//! on top of [`crate::stats`]: moments and Student-t intervals, the Wilson
//! interval of extinction, RMSE quantiles and the RMSE of the ensemble mean.

use crate::error::{Error, Result};
use crate::output::schema::{summary, trials};
use crate::stats::{quantile_sorted, wilson95, Moments};
use crate::sweep::Sweep;
use polars::prelude::*;

/// One cell's summary, folded trial by trial in trial order.
pub(crate) struct CellAcc {
    n: u64,
    failed: u64,
    extinct: u64,
    metrics: Vec<Moments>,
    rmse: Vec<f64>,
    /// Sums of counts per (output time, task), None once a sum overflowed.
    mean_sum: Option<Vec<i64>>,
    /// Sums of squared counts, None once one saturated.
    mean_sq: Option<Vec<i64>>,
    mean_n: Vec<u64>,
    m: usize,
}

impl CellAcc {
    /// An empty cell of `n_metrics` metrics; a task model also sums the
    /// counts of its `k1` output times and `m` tasks.
    pub(crate) fn new(n_metrics: usize, task_model: bool, k1: usize, m: usize) -> CellAcc {
        CellAcc {
            n: 0,
            failed: 0,
            extinct: 0,
            metrics: vec![Moments::default(); n_metrics],
            rmse: Vec::new(),
            mean_sum: task_model.then(|| vec![0; k1 * m]),
            mean_sq: task_model.then(|| vec![0; k1 * m]),
            mean_n: if task_model { vec![0; k1] } else { Vec::new() },
            m,
        }
    }

    /// One trial's row: whether it failed and went extinct, and its metrics
    /// in the order of [`summary_metrics`] (the first is the RMSE of a task
    /// model).
    pub(crate) fn add_trial(
        &mut self,
        failed: bool,
        extinct: bool,
        values: impl Iterator<Item = f64>,
        task_model: bool,
    ) {
        self.n += 1;
        self.failed += failed as u64;
        self.extinct += extinct as u64;
        for (q, v) in values.enumerate() {
            self.metrics[q].push(v);
            if q == 0 && task_model && v.is_finite() {
                self.rmse.push(v);
            }
        }
    }

    /// The mean of the squares of metric `q` (`mean² + m2 / n`), NaN
    /// without values.
    pub(crate) fn mean_square(&self, q: usize) -> f64 {
        let mo = &self.metrics[q];
        if mo.n == 0 {
            return f64::NAN;
        }
        let sd = if mo.n >= 2 { mo.sd() } else { 0.0 };
        mo.mean().powi(2) + sd * sd * (mo.n - 1) as f64 / mo.n as f64
    }

    /// The sample variance of the fraction of task `i` at output time `k`
    /// over the trials that recorded it, for a fleet of `n` (`None` when
    /// the sums overflowed or fewer than 2 trials recorded it).
    pub(crate) fn fraction_variance(&self, k: usize, i: usize, n: f64) -> Option<f64> {
        let c = *self.mean_n.get(k)?;
        if c < 2 {
            return None;
        }
        let q = k * self.m + i;
        // Exact in integers: c s2 - s^2 over c (c - 1).
        let s = *self.mean_sum.as_ref()?.get(q)? as i128;
        let s2 = *self.mean_sq.as_ref()?.get(q)? as i128;
        let c = c as i128;
        let num = c.checked_mul(s2)?.checked_sub(s.checked_mul(s)?)?;
        Some(num as f64 / (c * (c - 1)) as f64 / (n * n))
    }

    /// One row of a mean part: `n` trials' summed counts and squared
    /// counts at output time `k` (a sum that would overflow drops the
    /// cell's ensemble mean, or its squares; a part's square sum saturates
    /// at `i64::MAX`, which counts as an overflow).
    pub(crate) fn add_mean(
        &mut self,
        k: usize,
        n: u64,
        sums: impl Iterator<Item = i64>,
        sq: impl Iterator<Item = i64>,
    ) {
        self.mean_n[k] += n;
        fold_row(&mut self.mean_sum, k * self.m, sums);
        fold_row(&mut self.mean_sq, k * self.m, sq);
    }
}

/// Add `values` to `acc[at..]`; on an overflow the sums are dropped.
fn fold_row(acc: &mut Option<Vec<i64>>, at: usize, values: impl Iterator<Item = i64>) {
    let Some(v) = acc.as_mut() else { return };
    for (s, x) in v[at..].iter_mut().zip(values) {
        match s.checked_add(x) {
            Some(t) if x < i64::MAX && t < i64::MAX => *s = t,
            _ => {
                *acc = None;
                return;
            }
        }
    }
}

pub(crate) fn summary_metrics(sw: &Sweep) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    if sw.task_model {
        v.extend(trials::TRACKING.map(String::from));
        v.extend((0..sw.species.len()).map(trials::rmse_task));
        v.push(trials::T_EXTINCT.into());
    }
    v.push(trials::BLOCKED_EVENTS.into());
    v.push(trials::EVENTS.into());
    if sw.task_model {
        v.push(trials::SWITCH_RATE.into());
    }
    v.extend([trials::THINNED_EVENTS, trials::WALL_S].map(String::from));
    v.extend(
        sw.cells[0]
            .plan
            .counters
            .iter()
            .map(|c| format!("{}_{c}", sw.engine())),
    );
    if sw.task_model {
        v.extend((0..sw.species.len()).map(trials::at_one));
    }
    if sw.records_busy() {
        v.push(trials::BUSY_MEAN.into());
    }
    v.extend(sw.species.iter().map(|s| trials::final_of(s)));
    v
}

/// The summary table: per cell, the counts of trials, the moments and
/// Student-t intervals of every metric ([`Moments`]), the Wilson interval of
/// the extinction probability, quantiles of the RMSE and the RMSE of the
/// ensemble mean.
pub(crate) fn summary_frame(
    sw: &Sweep,
    names: &[String],
    acc: &mut [CellAcc],
    m: usize,
    k1: usize,
) -> Result<DataFrame> {
    let ids: Vec<u32> = sw.cells.iter().map(|c| c.id).collect();
    let mut cols: Vec<Column> = vec![Column::new(trials::CELL_ID.into(), ids.clone())];
    cols.extend(super::tables::axis_columns(sw, &ids)?);
    cols.push(Column::new(
        summary::N.into(),
        acc.iter().map(|a| a.n).collect::<Vec<u64>>(),
    ));
    cols.push(Column::new(
        summary::N_FAILED.into(),
        acc.iter().map(|a| a.failed).collect::<Vec<u64>>(),
    ));
    let opt = |v: f64| if v.is_finite() { Some(v) } else { None };
    for (q, name) in names.iter().enumerate() {
        let mom: Vec<&Moments> = acc.iter().map(|a| &a.metrics[q]).collect();
        cols.push(Column::new(
            summary::stat(name, summary::STATS[0]).into(),
            mom.iter().map(|m| opt(m.mean())).collect::<Vec<_>>(),
        ));
        cols.push(Column::new(
            summary::stat(name, summary::STATS[1]).into(),
            mom.iter().map(|m| opt(m.sd())).collect::<Vec<_>>(),
        ));
        cols.push(Column::new(
            summary::stat(name, summary::STATS[2]).into(),
            mom.iter().map(|m| opt(m.se())).collect::<Vec<_>>(),
        ));
        cols.push(Column::new(
            summary::stat(name, summary::STATS[3]).into(),
            mom.iter().map(|m| opt(m.ci95().0)).collect::<Vec<_>>(),
        ));
        cols.push(Column::new(
            summary::stat(name, summary::STATS[4]).into(),
            mom.iter().map(|m| opt(m.ci95().1)).collect::<Vec<_>>(),
        ));
    }
    if sw.task_model {
        cols.push(Column::new(
            summary::P_EXTINCT.into(),
            acc.iter()
                .map(|a| a.extinct as f64 / a.n.max(1) as f64)
                .collect::<Vec<f64>>(),
        ));
        cols.push(Column::new(
            summary::P_EXTINCT_CI[0].into(),
            acc.iter()
                .map(|a| wilson95(a.extinct, a.n).0)
                .collect::<Vec<f64>>(),
        ));
        cols.push(Column::new(
            summary::P_EXTINCT_CI[1].into(),
            acc.iter()
                .map(|a| wilson95(a.extinct, a.n).1)
                .collect::<Vec<f64>>(),
        ));
        for a in acc.iter_mut() {
            a.rmse.sort_by(f64::total_cmp);
        }
        for (p, label) in summary::RMSE_QUANTILES {
            cols.push(Column::new(
                label.into(),
                acc.iter()
                    .map(|a| opt(quantile_sorted(&a.rmse, p)))
                    .collect::<Vec<_>>(),
            ));
        }
        let rom: Vec<Option<f64>> = acc
            .iter()
            .zip(&sw.cells)
            .map(|(a, c)| {
                if a.mean_n.is_empty() || a.mean_n.contains(&0) {
                    return None;
                }
                let rf = c.plan.reference.as_ref()?;
                let sums = a.mean_sum.as_ref()?;
                let mut s = 0.0;
                for k in 0..k1 {
                    // The mean fraction: summed counts over summed team sizes.
                    let row = &sums[k * m..(k + 1) * m];
                    let team: i64 = row.iter().sum();
                    if team <= 0 {
                        return None;
                    }
                    for i in 0..m {
                        let e = row[i] as f64 / team as f64 - rf[k * m + i];
                        s += e * e;
                    }
                }
                Some((s / (k1 * m) as f64).sqrt())
            })
            .collect();
        cols.push(Column::new(summary::RMSE_OF_MEAN.into(), rom));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("summary", e))
}

/// The summary's `ssa_peer_*` columns ([`summary::PEER`]), one value per
/// cell (null for a cell without a peer, or whose sums overflowed).
pub(crate) fn peer_columns(sw: &Sweep, acc: &[CellAcc]) -> Vec<Column> {
    let gaps: Vec<Option<(crate::plan::peer::PeerGap, u64)>> = sw
        .cells
        .iter()
        .zip(acc)
        .map(|(c, a)| {
            let peer = c.plan.peer.as_ref()?;
            let g = peer.gap(
                &a.mean_n,
                a.mean_sum.as_ref()?,
                a.mean_sq.as_ref()?,
                c.plan.n_total,
                &c.plan.t_grid,
            )?;
            Some((g, peer.replicates))
        })
        .collect();
    let f = |h: &dyn Fn(&crate::plan::peer::PeerGap) -> f64| -> Vec<Option<f64>> {
        gaps.iter().map(|g| g.as_ref().map(|(g, _)| h(g))).collect()
    };
    let [z, d, t, n] = summary::PEER;
    vec![
        Column::new(z.into(), f(&|g| g.max_abs_z)),
        Column::new(d.into(), f(&|g| g.max_abs_diff)),
        Column::new(t.into(), f(&|g| g.t_max)),
        Column::new(
            n.into(),
            gaps.iter()
                .map(|g| g.as_ref().map(|(_, n)| *n))
                .collect::<Vec<Option<u64>>>(),
        ),
    ]
}
