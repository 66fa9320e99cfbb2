//! The linear noise approximation of a sweep's cells (MODEL.md §13): the
//! table `lna.parquet` (mean, variance and covariances of every task at every
//! output time) and the predicted columns a sweep with `lna = true` adds to
//! `summary.parquet` beside the simulated ones.

use super::summary::CellAcc;
use crate::error::{Error, Result};
use crate::model::lna::LnaSolution;
use crate::model::ode::Tolerances;
use crate::plan::{CellPlan, EnginePlan};
use crate::sweep::Sweep;
use polars::prelude::*;

/// The LNA of one cell on its output grid.
#[derive(Debug, Clone)]
pub struct CellLna {
    /// The cell.
    pub cell_id: u32,
    /// Mean and covariance at the output times (reference clock).
    pub sol: LnaSolution,
    /// Fleet size N.
    pub n: f64,
    /// Predicted E\[rmse²\] over every output time (§13).
    pub mse: f64,
    /// The same over the output times of `rmse_late`.
    pub mse_late: f64,
}

/// The LNA of `plan` (cell `cell_id`): its task SSA's channels from the
/// counts at time 0, on the output grid; with the predicted tracking error
/// against the cell's reference samples.
///
/// # Errors
/// A cell that is not a task-model SSA, a network outside §13 (controlled
/// triadic, formula law), or an integration failure.
pub fn cell_lna(cell_id: u32, plan: &CellPlan) -> Result<CellLna> {
    let EnginePlan::Task(ssa) = &plan.engine else {
        return Err(Error::invalid(
            "engine",
            "the LNA approximates the task-model SSA: engine = \"ssa\" with a [model] (the micro engine and [network] specs have none)",
        ));
    };
    let sys = ssa.lna_system()?;
    let n = plan.n_total as f64;
    let y0: Vec<f64> = ssa.initial().iter().map(|&c| c as f64 / n).collect();
    // The state recorded at tau_k is compared with the reference sample k;
    // the LNA runs on the reference clock, where tau_k is s tau_k.
    let times: Vec<f64> = plan.tau_grid.iter().map(|&t| plan.s * t).collect();
    let sol = sys.solve(&y0, &times, Tolerances::default())?;
    let (mse, mse_late) = match &plan.reference {
        Some(r) => (
            sol.predicted_mse(r, n),
            sol.predicted_mse_from(r, n, plan.late_from),
        ),
        None => (f64::NAN, f64::NAN),
    };
    Ok(CellLna {
        cell_id,
        sol,
        n,
        mse,
        mse_late,
    })
}

/// The LNA of every cell of `sw`, in cell order: the sweep's own where it
/// solved them (`lna = true`), else solved here.
///
/// # Errors
/// As [`cell_lna`], naming the cell.
pub fn sweep_lna(sw: &Sweep) -> Result<std::borrow::Cow<'_, [CellLna]>> {
    if let Some(cells) = &sw.lna {
        return Ok(std::borrow::Cow::Borrowed(cells));
    }
    sw.cells
        .iter()
        .map(|c| {
            cell_lna(c.id, &c.plan).map_err(|e| match e {
                Error::Invalid { topic, msg } => {
                    Error::invalid(topic, format!("cell {}: {msg}", c.id))
                }
                other => other,
            })
        })
        .collect::<Result<Vec<_>>>()
        .map(std::borrow::Cow::Owned)
}

/// Write `cells` as `dir/lna.parquet` ([`lna_frame`]); returns its path.
///
/// # Errors
/// Polars and I/O failures.
pub fn write(
    dir: &std::path::Path,
    cells: &[CellLna],
    m: usize,
    meta: Option<&super::TableMeta>,
) -> Result<std::path::PathBuf> {
    let path = dir.join(super::schema::files::LNA);
    let mut frame = lna_frame(cells, m)?;
    super::write_parquet(&path, &mut frame, meta)?;
    Ok(path)
}

/// `lna.parquet`: one row per cell, output time and task, ordered by
/// (`cell_id`, `t`, `task`): `t` (reference clock), `task` (index), `mean`
/// (y_i), `var` and `sd` (C_ii / N and its root), then `cov_<j>` for every
/// task j (C_ij / N), `approximate` (a controlled network's one-sided
/// derivative, §13) and `within_bounds` (the mean in [0, 1] and the variance
/// at most mean (1 - mean): [`LnaSolution::within_bounds`]).
///
/// # Errors
/// Polars failures.
pub fn lna_frame(cells: &[CellLna], m: usize) -> Result<DataFrame> {
    let rows: usize = cells.iter().map(|c| c.sol.times.len() * m).sum();
    let mut id = Vec::with_capacity(rows);
    let mut t = Vec::with_capacity(rows);
    let mut task = Vec::with_capacity(rows);
    let mut mean = Vec::with_capacity(rows);
    let mut var = Vec::with_capacity(rows);
    let mut sd = Vec::with_capacity(rows);
    let mut approx = Vec::with_capacity(rows);
    let mut within = Vec::with_capacity(rows);
    let mut cov: Vec<Vec<f64>> = vec![Vec::with_capacity(rows); m];
    for c in cells {
        for (k, &tk) in c.sol.times.iter().enumerate() {
            let y = c.sol.mean_at(k);
            for (i, &yi) in y.iter().enumerate().take(m) {
                id.push(c.cell_id);
                t.push(tk);
                task.push(i as u32);
                mean.push(yi);
                let v = c.sol.var(k, i, c.n);
                var.push(v);
                sd.push(v.max(0.0).sqrt());
                approx.push(c.sol.approximate);
                within.push(c.sol.within_bounds(k, i, c.n));
                for (j, col) in cov.iter_mut().enumerate() {
                    col.push(c.sol.cov_y(k, i, j, c.n));
                }
            }
        }
    }
    let mut cols = vec![
        Column::new("cell_id".into(), id),
        Column::new("t".into(), t),
        Column::new("task".into(), task),
        Column::new("mean".into(), mean),
        Column::new("var".into(), var),
        Column::new("sd".into(), sd),
    ];
    for (j, col) in cov.into_iter().enumerate() {
        cols.push(Column::new(format!("cov_{j}").into(), col));
    }
    cols.push(Column::new("approximate".into(), approx));
    cols.push(Column::new("within_bounds".into(), within));
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("lna", e))
}

/// The summary's LNA columns, one value per cell: `lna_rmse2` and
/// `lna_rmse_late2` (predicted E\[rmse²\] and E\[rmse_late²\]) beside the
/// simulated `rmse2_mean` and `rmse_late2_mean` (the trials' mean of the
/// squares); `lna_var_task_<i>` (predicted Var Y_i at the last output time)
/// beside `var_task_<i>` (the trials' sample variance of Y_i there, from the
/// exact count sums); `lna_approximate`; and `lna_within_bounds` (every
/// output time within [`LnaSolution::within_bounds`]: else the predictions
/// beside the trials' are past the LNA's range).
pub(crate) fn summary_columns(
    cells: &[CellLna],
    acc: &[CellAcc],
    m: usize,
    k1: usize,
) -> Vec<Column> {
    let opt = |v: f64| v.is_finite().then_some(v);
    let mut cols = vec![
        Column::new(
            "lna_rmse2".into(),
            cells.iter().map(|c| opt(c.mse)).collect::<Vec<_>>(),
        ),
        Column::new(
            "rmse2_mean".into(),
            acc.iter()
                .map(|a| opt(a.mean_square(0)))
                .collect::<Vec<_>>(),
        ),
        Column::new(
            "lna_rmse_late2".into(),
            cells.iter().map(|c| opt(c.mse_late)).collect::<Vec<_>>(),
        ),
        Column::new(
            "rmse_late2_mean".into(),
            acc.iter()
                .map(|a| opt(a.mean_square(1)))
                .collect::<Vec<_>>(),
        ),
    ];
    let last = k1.saturating_sub(1);
    for i in 0..m {
        cols.push(Column::new(
            format!("lna_var_task_{i}").into(),
            cells
                .iter()
                .map(|c| opt(c.sol.var(last, i, c.n)))
                .collect::<Vec<_>>(),
        ));
        cols.push(Column::new(
            format!("var_task_{i}").into(),
            acc.iter()
                .zip(cells)
                .map(|(a, c)| a.fraction_variance(last, i, c.n).and_then(opt))
                .collect::<Vec<_>>(),
        ));
    }
    cols.push(Column::new(
        "lna_approximate".into(),
        cells
            .iter()
            .map(|c| c.sol.approximate)
            .collect::<Vec<bool>>(),
    ));
    cols.push(Column::new(
        "lna_within_bounds".into(),
        cells
            .iter()
            .map(|c| c.sol.first_beyond(c.n).is_none())
            .collect::<Vec<bool>>(),
    ));
    cols
}
