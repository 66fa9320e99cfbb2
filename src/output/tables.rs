//! The tables of a sweep built from its records ([`TrialRow`]): trials,
//! timeseries, the ensemble-mean parts, the axis columns and the table of
//! `ensemble ode`, with the
//! categories of the `engine` and `stop_reason` columns. The run loop produces records; this module and the
//! summary ([`super::summary`]) turn them into polars frames.

use crate::engine::micro::ChannelRates;
use crate::engine::{Outcome, StopReason};
use crate::error::{Error, Result};
use crate::interactions::InteractionRow;
use crate::metrics::Tracking;
use crate::output::enum_column;
use crate::output::schema::{interactions, mean_part, micro_interactions, timeseries, trials};
use crate::plan::CellPlan;
use crate::spec::grid::canonical_value;
use crate::sweep::{MeanPart, Sweep, TrialRow};
use polars::prelude::*;

/// The axis columns of a sweep for a list of cell ids: one per axis key,
/// typed by its values (sweeps/README.md, Axis columns).
pub fn axis_columns(sw: &Sweep, cell_ids: &[u32]) -> Result<Vec<Column>> {
    let mut cols = Vec::new();
    for axis in &sw.grid.axes {
        for (q, key) in axis.keys.iter().enumerate() {
            let vals: Vec<&toml::Value> = axis.values.iter().map(|v| &v[q]).collect();
            let value_of = |cell: u32| -> &toml::Value {
                let point = &sw.cells[cell as usize].point;
                // Assignments are in axis order; find by key.
                &point
                    .assignments
                    .iter()
                    .find(|(k, _)| k == key)
                    .expect("every cell assigns every axis key")
                    .1
            };
            let name: PlSmallStr = key.as_str().into();
            let col = if vals.iter().all(|v| v.is_integer()) {
                Column::new(
                    name,
                    cell_ids
                        .iter()
                        .map(|&c| value_of(c).as_integer().unwrap_or_default())
                        .collect::<Vec<i64>>(),
                )
            } else if vals.iter().all(|v| v.is_integer() || v.is_float()) {
                Column::new(
                    name,
                    cell_ids
                        .iter()
                        .map(|&c| match value_of(c) {
                            toml::Value::Integer(i) => *i as f64,
                            toml::Value::Float(f) => *f,
                            _ => f64::NAN,
                        })
                        .collect::<Vec<f64>>(),
                )
            } else if vals.iter().all(|v| v.is_bool()) {
                Column::new(
                    name,
                    cell_ids
                        .iter()
                        .map(|&c| value_of(c).as_bool().unwrap_or_default())
                        .collect::<Vec<bool>>(),
                )
            } else if vals.iter().all(|v| v.is_str()) {
                let mut cats: Vec<&str> = Vec::new();
                for v in &vals {
                    let s = v.as_str().unwrap_or_default();
                    if !cats.contains(&s) {
                        cats.push(s);
                    }
                }
                enum_column(
                    key,
                    cell_ids
                        .iter()
                        .map(|&c| value_of(c).as_str().unwrap_or_default())
                        .collect(),
                    &cats,
                )?
            } else {
                Column::new(
                    name,
                    cell_ids
                        .iter()
                        .map(|&c| canonical_value(value_of(c)))
                        .collect::<Vec<String>>(),
                )
            };
            cols.push(col);
        }
    }
    Ok(cols)
}

/// The categories of the `stop_reason` column, in [`StopReason::ALL`] order.
const STOP_NAMES: [&str; StopReason::ALL.len()] = {
    let mut names = [""; StopReason::ALL.len()];
    let mut q = 0;
    while q < names.len() {
        names[q] = StopReason::ALL[q].as_str();
        q += 1;
    }
    names
};

/// Engine names for the `engine` column.
pub const ENGINE_NAMES: [&str; 3] = ["ssa", "micro", "tank"];

/// Task switches per robot per unit of reference time: every event of a
/// task model moves one robot to another task, so `events / (N t_end)`.
/// `None` for a trial that stopped early (its events cover less than
/// `t_end`, and a failure is not scored).
pub fn switch_rate(plan: &CellPlan, outcome: &Outcome) -> Option<f64> {
    let t_end = *plan.t_grid.last()?;
    (!outcome.stop.failed() && plan.n_total > 0 && t_end > 0.0)
        .then(|| outcome.events as f64 / (plan.n_total as f64 * t_end))
}

/// The trials table of some rows (its schema is fixed by the sweep).
///
/// # Errors
/// Polars failures.
pub fn trials_frame(sw: &Sweep, rows: &[TrialRow]) -> Result<DataFrame> {
    let ids: Vec<u32> = rows.iter().map(|r| r.cell_id).collect();
    let mut cols: Vec<Column> = vec![
        Column::new(trials::CELL_ID.into(), ids.clone()),
        Column::new(
            trials::REPLICATE.into(),
            rows.iter().map(|r| r.replicate).collect::<Vec<u32>>(),
        ),
        Column::new(
            trials::SEED.into(),
            rows.iter().map(|r| r.seed).collect::<Vec<u64>>(),
        ),
        enum_column(
            trials::ENGINE,
            rows.iter().map(|_| sw.engine()).collect(),
            &ENGINE_NAMES,
        )?,
    ];
    cols.extend(axis_columns(sw, &ids)?);
    let m = sw.species.len();
    if sw.task_model {
        let tr = |f: &dyn Fn(&Tracking) -> f64| -> Vec<Option<f64>> {
            rows.iter().map(|r| r.tracking.as_ref().map(f)).collect()
        };
        let [rmse, rmse_late, mae, max_abs_err] = trials::TRACKING;
        cols.push(Column::new(rmse.into(), tr(&|t| t.rmse)));
        cols.push(Column::new(rmse_late.into(), tr(&|t| t.rmse_late)));
        cols.push(Column::new(mae.into(), tr(&|t| t.mae)));
        cols.push(Column::new(max_abs_err.into(), tr(&|t| t.max_abs_err)));
        for i in 0..m {
            cols.push(Column::new(
                trials::rmse_task(i).into(),
                tr(&|t| t.rmse_task[i]),
            ));
        }
    }
    cols.push(Column::new(
        trials::BLOCKED_EVENTS.into(),
        rows.iter()
            .map(|r| r.outcome.blocked_events)
            .collect::<Vec<u64>>(),
    ));
    if sw.task_model {
        cols.push(Column::new(
            trials::EXTINCT.into(),
            rows.iter()
                .map(|r| r.outcome.t_extinct.is_some())
                .collect::<Vec<bool>>(),
        ));
        cols.push(Column::new(
            trials::T_EXTINCT.into(),
            rows.iter()
                .map(|r| r.outcome.t_extinct)
                .collect::<Vec<Option<f64>>>(),
        ));
        cols.push(Column::new(
            "extinct_task".into(),
            rows.iter()
                .map(|r| r.outcome.extinct_task.map(|t| t as u32))
                .collect::<Vec<Option<u32>>>(),
        ));
    }
    cols.push(Column::new(
        trials::EVENTS.into(),
        rows.iter().map(|r| r.outcome.events).collect::<Vec<u64>>(),
    ));
    if sw.task_model {
        cols.push(Column::new(
            trials::SWITCH_RATE.into(),
            rows.iter()
                .map(|r| switch_rate(&sw.cells[r.cell_id as usize].plan, &r.outcome))
                .collect::<Vec<Option<f64>>>(),
        ));
    }
    cols.push(Column::new(
        trials::THINNED_EVENTS.into(),
        rows.iter().map(|r| r.outcome.thinned).collect::<Vec<u64>>(),
    ));
    for (q, name) in sw.cells[0].plan.counters.iter().enumerate() {
        cols.push(Column::new(
            format!("{}_{name}", sw.engine()).into(),
            rows.iter()
                .map(|r| r.outcome.counters.get(q).copied().unwrap_or(0))
                .collect::<Vec<u64>>(),
        ));
    }
    cols.push(enum_column(
        trials::STOP_REASON,
        rows.iter().map(|r| r.outcome.stop.as_str()).collect(),
        &STOP_NAMES,
    )?);
    if sw.stop_details() {
        cols.push(Column::new(
            trials::STOP_DETAIL.into(),
            rows.iter()
                .map(|r| r.outcome.detail.as_deref())
                .collect::<Vec<Option<&str>>>(),
        ));
    }
    cols.push(Column::new(
        trials::WALL_S.into(),
        rows.iter().map(|r| r.wall_s).collect::<Vec<f64>>(),
    ));
    if sw.task_model {
        for i in 0..m {
            cols.push(Column::new(
                trials::at_one(i).into(),
                rows.iter()
                    .map(|r| r.outcome.time_at_one.get(i).copied())
                    .collect::<Vec<Option<f64>>>(),
            ));
        }
    }
    if sw.records_busy() {
        cols.push(Column::new(
            trials::BUSY_MEAN.into(),
            rows.iter()
                .map(|r| r.busy_mean.unwrap_or(f64::NAN))
                .collect::<Vec<f64>>(),
        ));
    }
    for (q, name) in sw.species.iter().enumerate() {
        cols.push(Column::new(
            trials::final_of(name).into(),
            rows.iter()
                .map(|r| r.outcome.final_state[q])
                .collect::<Vec<i64>>(),
        ));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("trials", e))
}

/// The long timeseries table of some rows.
///
/// # Errors
/// Polars failures.
pub fn timeseries_frame(sw: &Sweep, rows: &[TrialRow]) -> Result<DataFrame> {
    let m = sw.species.len();
    let (mut cell, mut rep, mut t, mut task, mut count, mut frac, mut ystar) = (
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
        Vec::new(),
    );
    let mut busy: Vec<i64> = Vec::new();
    for r in rows {
        let Some(c) = &r.counts else { continue };
        let plan = &sw.cells[r.cell_id as usize].plan;
        let recorded = c.len() / m.max(1);
        for k in 0..recorded {
            for i in 0..m {
                cell.push(r.cell_id);
                rep.push(r.replicate);
                t.push(plan.t_grid[k]);
                task.push(i as u32);
                let n = c[k * m + i];
                count.push(n);
                if let Some(b) = &r.busy {
                    busy.push(b[k * m + i]);
                }
                if let Some(rf) = &plan.reference {
                    frac.push(Some(n as f64 / plan.n_total as f64));
                    ystar.push(Some(rf[k * m + i]));
                } else {
                    frac.push(None);
                    ystar.push(None);
                }
            }
        }
    }
    let mut cols = vec![
        Column::new(trials::CELL_ID.into(), cell),
        Column::new(trials::REPLICATE.into(), rep),
        Column::new(timeseries::T.into(), t),
    ];
    if sw.task_model {
        cols.push(Column::new(timeseries::TASK.into(), task));
    } else {
        let names: Vec<&str> = sw.species.iter().map(|s| s.as_str()).collect();
        cols.push(enum_column(
            timeseries::SPECIES,
            task.iter().map(|&i| names[i as usize]).collect(),
            &names,
        )?);
    }
    let rows_out = count.len();
    cols.push(Column::new(timeseries::COUNT.into(), count));
    cols.push(Column::new(timeseries::FRACTION.into(), frac));
    cols.push(Column::new(timeseries::YSTAR.into(), ystar));
    if sw.records_busy() {
        if busy.len() != rows_out {
            return Err(Error::Invalid {
                topic: "timeseries".into(),
                msg: "a trial of a sweep with dwell times has no busy counts".into(),
            });
        }
        cols.push(Column::new(timeseries::BUSY.into(), busy));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("timeseries", e))
}

/// The `mean` part of a block: one row per (cell, output time) with the
/// number of trials and the sum of each task's count.
pub fn mean_frame(sw: &Sweep, means: &[MeanPart]) -> Result<DataFrame> {
    let m = sw.species.len();
    let (mut cell, mut k, mut n) = (Vec::new(), Vec::new(), Vec::new());
    let mut sums: Vec<Vec<i64>> = vec![Vec::new(); m];
    let mut sq: Vec<Vec<i64>> = vec![Vec::new(); m];
    for p in means {
        for (q, &nk) in p.n.iter().enumerate() {
            cell.push(p.cell);
            k.push(q as u32);
            n.push(nk);
            for i in 0..m {
                sums[i].push(p.sums[q * m + i]);
                sq[i].push(p.sq[q * m + i]);
            }
        }
    }
    let mut cols = vec![
        Column::new(trials::CELL_ID.into(), cell),
        Column::new(mean_part::K.into(), k),
        Column::new(mean_part::N.into(), n),
    ];
    for (i, col) in sums.into_iter().enumerate() {
        cols.push(Column::new(mean_part::sum(i).into(), col));
    }
    for (i, col) in sq.into_iter().enumerate() {
        cols.push(Column::new(mean_part::sq(i).into(), col));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("mean part", e))
}

/// The table of `ensemble ode --format parquet`: `t` and `y_<i>` for the
/// `n` output times `k dt`, from `rows` (`n * m` values, row k = time k).
///
/// # Errors
/// Polars failures.
pub fn ode_frame(m: usize, dt: f64, n: usize, rows: &[f64]) -> Result<DataFrame> {
    let mut cols = vec![Column::new(
        "t".into(),
        (0..n).map(|k| k as f64 * dt).collect::<Vec<f64>>(),
    )];
    for i in 0..m {
        cols.push(Column::new(
            format!("y_{i}").into(),
            (0..n).map(|k| rows[k * m + i]).collect::<Vec<f64>>(),
        ));
    }
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("ode", e))
}

/// A micro sweep's interactions table of some rows: one row per trial and
/// ordered task pair a channel moves (schema [`micro_interactions`]).
///
/// # Errors
/// Polars failures.
pub fn interactions_frame(rows: &[TrialRow]) -> Result<DataFrame> {
    let x: Vec<(u32, u32, &ChannelRates)> = rows
        .iter()
        .flat_map(|r| {
            r.interactions
                .iter()
                .map(move |c| (r.cell_id, r.replicate, c))
        })
        .collect();
    let f = |g: &dyn Fn(&ChannelRates) -> f64| x.iter().map(|r| g(r.2)).collect::<Vec<f64>>();
    let n = micro_interactions::ALL;
    let ratio = |c: &ChannelRates| c.row.switches as f64 / c.target_switches;
    let mut cols = vec![
        Column::new(n[0].into(), x.iter().map(|r| r.0).collect::<Vec<u32>>()),
        Column::new(n[1].into(), x.iter().map(|r| r.1).collect::<Vec<u32>>()),
    ];
    let rows: Vec<&InteractionRow> = x.iter().map(|r| &r.2.row).collect();
    cols.extend(interaction_row_columns(&rows));
    cols.extend([
        Column::new(n[14].into(), f(&|c| c.target_switches)),
        Column::new(n[15].into(), f(&|c| c.target_rate())),
        Column::new(n[16].into(), f(&ratio)),
        Column::new(
            n[17].into(),
            f(&|c| (c.row.switches as f64).sqrt() / c.target_switches),
        ),
        Column::new(n[18].into(), f(&|c| c.partner_density_pi_r2)),
    ]);
    DataFrame::new_infer_height(cols).map_err(|e| Error::table("interactions", e))
}

/// The columns of interaction rows ([`schema::interactions::ROW`](crate::output::schema::interactions::ROW)), for
/// the replay's table and the micro sweep's.
pub(crate) fn interaction_row_columns(rows: &[&InteractionRow]) -> Vec<Column> {
    let f = |g: fn(&InteractionRow) -> f64| rows.iter().map(|r| g(r)).collect::<Vec<f64>>();
    let u = |g: fn(&InteractionRow) -> u64| rows.iter().map(|r| g(r)).collect::<Vec<u64>>();
    let t = |g: fn(&InteractionRow) -> u32| rows.iter().map(|r| g(r)).collect::<Vec<u32>>();
    let n = interactions::ROW;
    vec![
        Column::new(n[0].into(), f(|r| r.radius_m)),
        Column::new(n[1].into(), t(|r| r.from_task)),
        Column::new(n[2].into(), t(|r| r.to_task)),
        Column::new(n[3].into(), u(|r| r.switches)),
        Column::new(n[4].into(), f(|r| r.exposure_pair_s)),
        Column::new(n[5].into(), f(|r| r.rate_per_pair_per_s)),
        Column::new(n[6].into(), f(|r| r.rate_per_pair_se)),
        Column::new(n[7].into(), f(|r| r.rate_ode_per_s)),
        Column::new(n[8].into(), u(|r| r.encounters)),
        Column::new(n[9].into(), f(|r| r.contact_pair_s)),
        Column::new(n[10].into(), u(|r| r.switches_in_contact)),
        Column::new(n[11].into(), f(|r| r.rate_in_contact_per_s)),
    ]
}
