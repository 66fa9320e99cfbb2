//! Figures over a sweep's grid: the heatmap of a metric over two axes and
//! extinction against one axis, after `--where` filters.

use super::figure::{Axis, ColourBar, Figure, Mark, Point, Series};
use super::tables::{axis_columns, column_names, read_columns, tied, AxisColumn, RunDir};
use crate::error::{Error, Result};
use crate::output::f64_col;
use crate::output::schema::{self, summary, trials};
use crate::stats::wilson95;
use polars::prelude::SerReader;
use std::path::Path;

/// A table of trials (or cells) with its axes, after `--where` filters.
struct Grid {
    path: std::path::PathBuf,
    axes: Vec<AxisColumn>,
    rows: Vec<usize>,
    filters: Vec<(String, String)>,
}

fn parse_filter(s: &str) -> Result<(String, String)> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| Error::invalid("--where", format!("`{s}` is not KEY=VALUE")))?;
    Ok((k.trim().to_string(), v.trim().trim_matches('"').to_string()))
}

fn same_value(label: &str, number: Option<f64>, want: &str) -> bool {
    if label == want {
        return true;
    }
    match (number, want.parse::<f64>()) {
        (Some(a), Ok(b)) => (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0),
        _ => false,
    }
}

fn unknown_axis(flag: &str, key: &str, axes: &[AxisColumn]) -> Error {
    let names: Vec<String> = axes.iter().map(|a| format!("`{}`", a.key)).collect();
    Error::invalid(
        flag,
        if names.is_empty() {
            format!("`{key}` is not a grid axis; this sweep has no grid axes")
        } else {
            format!(
                "`{key}` is not a grid axis; the axes are {}",
                names.join(", ")
            )
        },
    )
}

impl Grid {
    fn load(
        path: &Path,
        axis_names: Vec<String>,
        extra: &[&str],
        filters: &[String],
    ) -> Result<(Grid, polars::prelude::DataFrame)> {
        let mut need: Vec<&str> = axis_names.iter().map(|s| s.as_str()).collect();
        need.extend_from_slice(extra);
        let df = read_columns(path, &need, &[])?;
        let axes = axis_columns(&df, &axis_names, path)?;
        let mut rows: Vec<usize> = (0..df.height()).collect();
        let mut fs = Vec::new();
        for f in filters {
            let (k, v) = parse_filter(f)?;
            let a = axes
                .iter()
                .find(|a| a.key == k)
                .ok_or_else(|| unknown_axis("--where", &k, &axes))?;
            let before = rows.clone();
            rows.retain(|&r| same_value(&a.labels[r], a.numbers.as_ref().map(|n| n[r]), &v));
            if rows.is_empty() {
                return Err(Error::invalid(
                    "--where",
                    format!(
                        "no rows with {k}={v}; its values are {}",
                        a.categories(&before).join(", ")
                    ),
                ));
            }
            fs.push((k, v));
        }
        Ok((
            Grid {
                path: path.to_path_buf(),
                axes,
                rows,
                filters: fs,
            },
            df,
        ))
    }

    fn axis(&self, flag: &str, key: &str) -> Result<usize> {
        self.axes
            .iter()
            .position(|a| a.key == key)
            .ok_or_else(|| unknown_axis(flag, key, &self.axes))
    }

    /// The axis `--x` names, or by default `init.N` (or another key named
    /// N), else the first.
    fn x_axis(&self, x: Option<&str>) -> Result<usize> {
        match x {
            Some(k) => self.axis("--x", k),
            None => Ok(self
                .axes
                .iter()
                .position(|a| a.key == "N" || a.key.ends_with(".N"))
                .unwrap_or(0)),
        }
    }

    fn where_text(&self) -> String {
        if self.filters.is_empty() {
            String::new()
        } else {
            format!(
                " where {}",
                self.filters
                    .iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        }
    }

    /// Axes other than `used` that vary over the rows, one per zip group.
    fn other_axes(&self, used: &[usize]) -> Vec<usize> {
        let mut out: Vec<usize> = Vec::new();
        for (q, a) in self.axes.iter().enumerate() {
            if used.contains(&q) || a.categories(&self.rows).len() < 2 {
                continue;
            }
            if used
                .iter()
                .chain(out.iter())
                .any(|&u| tied(&self.axes[u], a))
            {
                continue;
            }
            out.push(q);
        }
        out
    }
}

/// Units of known axis keys, for labels.
pub fn axis_label(key: &str) -> String {
    let unit = match key {
        "init.N" | "N" => Some("robots"),
        "micro.sensing_radius" | "micro.lx" | "micro.ly" => Some("arena length units"),
        "t_end" | "dt_out" | "late_from" => Some("model time units"),
        _ => None,
    };
    match unit {
        Some(u) => format!("{key} ({u})"),
        None => key.to_string(),
    }
}

fn metric_label(metric: &str) -> String {
    if metric.starts_with("rmse") || metric.starts_with("mae") || metric.starts_with("max_abs_err")
    {
        format!("{metric} (fraction of robots)")
    } else if metric.starts_with("p_extinct") || metric.starts_with("frac_time") {
        format!("{metric} (dimensionless)")
    } else if metric.starts_with(trials::T_EXTINCT) {
        // The reference clock, like every time of the tables.
        format!("{metric} (model time units)")
    } else if metric.starts_with(trials::WALL_S) {
        format!("{metric} (s)")
    } else {
        metric.to_string()
    }
}

/// Most series an extinction figure draws: one colour each.
const MAX_GROUPS: usize = 10;

const ID_COLUMNS: [&str; 6] = [
    trials::CELL_ID,
    trials::REPLICATE,
    trials::SEED,
    trials::ENGINE,
    trials::STOP_REASON,
    summary::N,
];

fn metric_candidates(path: &Path, axes: &[String]) -> Result<Vec<String>> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let empty = polars::prelude::ParquetReader::new(f)
        .with_slice(Some((0, 0)))
        .finish()
        .map_err(|e| Error::table(path, e))?;
    Ok(empty
        .schema()
        .iter()
        .filter(|(n, dt)| {
            let n = n.as_str();
            !ID_COLUMNS.contains(&n)
                && !axes.iter().any(|a| a == n)
                && (dt.is_primitive_numeric() || dt.is_bool())
        })
        .map(|(n, _)| n.to_string())
        .collect())
}

/// Heatmap: the mean of a metric over the trials (or cells) of each
/// (x, y) pair of grid values, averaged over the other axes. `metric` is a
/// column of trials.parquet (`rmse`, `rmse_late`, ...) or, failing that, of
/// summary.parquet (`rmse_of_mean`, `p_extinct`, ...). x and y default to the
/// first two grid axes that are not keys of one zip axis.
///
/// Series: one `Cells` series with one point per (x, y) pair present.
///
/// # Errors
/// Missing tables, fewer than two usable axes, unknown axes or metric.
pub fn heatmap(
    dir: &Path,
    x: Option<&str>,
    y: Option<&str>,
    metric: &str,
    filters: &[String],
) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let trials = run.table("trials.parquet", "run `ensemble sweep SPEC` first")?;
    let tnames = column_names(&trials)?;
    let taxes = schema::table_axes(&trials, &tnames, false)?;
    let tmetrics = metric_candidates(&trials, &taxes)?;
    let (path, axis_names, source) = if tmetrics.iter().any(|m| m == metric) {
        (trials.clone(), taxes.clone(), "trials")
    } else {
        let smetrics = match run.optional("summary.parquet") {
            Some(s) => {
                let names = column_names(&s)?;
                let saxes = schema::table_axes(&s, &names, true)?;
                let cands = metric_candidates(&s, &saxes)?;
                if cands.iter().any(|m| m == metric) {
                    (Some((s, saxes)), cands)
                } else {
                    (None, cands)
                }
            }
            None => (None, Vec::new()),
        };
        match smetrics {
            (Some((s, saxes)), _) => (s, saxes, "cells"),
            (None, cands) => {
                let mut all = tmetrics.clone();
                for c in &cands {
                    if !all.contains(c) {
                        all.push(c.clone());
                    }
                }
                // The summary's own columns, without the five statistics of
                // every trial metric.
                let cell: Vec<&str> = cands
                    .iter()
                    .map(String::as_str)
                    .filter(|c| {
                        !crate::output::schema::summary::metric_of(c)
                            .is_some_and(|base| tmetrics.iter().any(|t| t == base))
                    })
                    .collect();
                return Err(Error::invalid(
                    "--metric",
                    format!(
                        "`{metric}` is not a numeric column of trials.parquet or summary.parquet{}; the trial metrics are {}; summary.parquet has {}, and the _mean, _sd, _se, _ci95_lo and _ci95_hi of each trial metric",
                        crate::error::did_you_mean(metric, all.iter().map(String::as_str)),
                        tmetrics.join(", "),
                        cell.join(", ")
                    ),
                ));
            }
        }
    };
    let (grid, df) = Grid::load(&path, axis_names, &[metric], filters)?;
    if grid.axes.len() < 2 {
        return Err(Error::invalid(
            "--x",
            format!(
                "a heatmap needs two grid axes; {} has {}",
                run.name,
                if grid.axes.is_empty() {
                    "none".to_string()
                } else {
                    format!("only `{}`", grid.axes[0].key)
                }
            ),
        ));
    }
    let xi = match x {
        Some(k) => grid.axis("--x", k)?,
        None => match y {
            Some(k) => {
                let yi = grid.axis("--y", k)?;
                (0..grid.axes.len())
                    .find(|&q| q != yi && !tied(&grid.axes[q], &grid.axes[yi]))
                    .unwrap_or(0)
            }
            None => 0,
        },
    };
    let yi = match y {
        Some(k) => grid.axis("--y", k)?,
        None => (0..grid.axes.len())
            .find(|&q| q != xi && !tied(&grid.axes[q], &grid.axes[xi]))
            .ok_or_else(|| {
                Error::invalid(
                    "--y",
                    format!(
                        "no second grid axis independent of `{}` (keys of one zip axis move together); the axes are {}",
                        grid.axes[xi].key,
                        grid.axes.iter().map(|a| format!("`{}`", a.key)).collect::<Vec<_>>().join(", ")
                    ),
                )
            })?,
    };
    if xi == yi || tied(&grid.axes[xi], &grid.axes[yi]) {
        return Err(Error::invalid(
            "--y",
            format!(
                "`{}` and `{}` are keys of one axis (they move together); choose two independent axes",
                grid.axes[xi].key, grid.axes[yi].key
            ),
        ));
    }
    let values = f64_col(&df, metric).map_err(|e| Error::table(&grid.path, e))?;
    let xa = &grid.axes[xi];
    let ya = &grid.axes[yi];
    let xc = xa.categories(&grid.rows);
    let yc = ya.categories(&grid.rows);
    let mut sum = vec![0.0; xc.len() * yc.len()];
    let mut cnt = vec![0usize; xc.len() * yc.len()];
    let mut seen = vec![false; xc.len() * yc.len()];
    // Every value of a cell, finite or not.
    let mut all = vec![0usize; xc.len() * yc.len()];
    for &r in &grid.rows {
        let a = xc
            .iter()
            .position(|c| *c == xa.labels[r])
            .expect("category");
        let b = yc
            .iter()
            .position(|c| *c == ya.labels[r])
            .expect("category");
        seen[b * xc.len() + a] = true;
        all[b * xc.len() + a] += 1;
        if values[r].is_finite() {
            sum[b * xc.len() + a] += values[r];
            cnt[b * xc.len() + a] += 1;
        }
    }
    let mut pts = Vec::new();
    for b in 0..yc.len() {
        for a in 0..xc.len() {
            let q = b * xc.len() + a;
            if seen[q] {
                let v = if cnt[q] > 0 {
                    sum[q] / cnt[q] as f64
                } else {
                    f64::NAN
                };
                pts.push(Point::cell(a as f64, b as f64, v));
            }
        }
    }
    let finite: Vec<f64> = pts
        .iter()
        .filter_map(|p| p.value.filter(|v| v.is_finite()))
        .collect();
    let (min, max) = if finite.is_empty() {
        (0.0, 1.0)
    } else {
        (
            finite.iter().copied().fold(f64::INFINITY, f64::min),
            finite.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        )
    };
    let others = grid.other_axes(&[xi, yi]);
    let mut notes = vec![format!("mean of {metric} over the {source} of each pair")];
    // A mean over what is left of a cell (failed trials, a t_extinct of a
    // trial that never went extinct) is another quantity: say where.
    let partial: Vec<String> = (0..all.len())
        .filter(|&q| seen[q] && cnt[q] < all[q])
        .map(|q| {
            let (a, b) = (q % xc.len(), q / xc.len());
            format!(
                "{} = {}, {} = {}: {} of {}",
                xa.key, xc[a], ya.key, yc[b], cnt[q], all[q]
            )
        })
        .collect();
    if !partial.is_empty() {
        let shown = partial.len().min(4);
        notes.push(format!(
            "{} cell(s) average only their finite values ({}{})",
            partial.len(),
            partial[..shown].join("; "),
            if partial.len() > shown { "; ..." } else { "" }
        ));
    }
    if !others.is_empty() {
        notes.push(format!(
            "averaged over {}",
            others
                .iter()
                .map(|&q| grid.axes[q].key.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        ));
    }
    Ok(Figure {
        title: format!(
            "{}: mean {metric} by {} and {}{}",
            run.name,
            xa.key,
            ya.key,
            grid.where_text()
        ),
        x: Axis::categorical(axis_label(&xa.key), xc),
        y: Axis::categorical(axis_label(&ya.key), yc),
        series: vec![Series::new(metric.to_string(), Mark::Cells, 0, pts).with_legend(None)],
        colour_bar: Some(ColourBar {
            label: metric_label(metric),
            min,
            max,
        }),
        notes,
    })
}

/// Extinction: the fraction of trials in which some task died out, with
/// Wilson 95% intervals, against a grid axis (default: `init.N` or another
/// key named N, else the first axis); one series per combination of the
/// other axes' values.
///
/// Series: `Interval` series, one per group, one point per x value.
///
/// # Errors
/// Missing tables or the `extinct` column, no grid axis, unknown axes.
pub fn extinction(dir: &Path, x: Option<&str>, filters: &[String]) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let trials = run.table("trials.parquet", "run `ensemble sweep SPEC` first")?;
    let names = column_names(&trials)?;
    if !names.iter().any(|n| n == "extinct") {
        return Err(Error::table(
            &trials,
            "no `extinct` column: extinction is recorded for task models only",
        ));
    }
    let axis_names = schema::table_axes(&trials, &names, false)?;
    let (grid, df) = Grid::load(&trials, axis_names, &["extinct"], filters)?;
    if grid.axes.is_empty() {
        return Err(Error::invalid(
            "--x",
            format!("{} has no grid axis to plot extinction against", run.name),
        ));
    }
    let xi = grid.x_axis(x)?;
    let ext = f64_col(&df, "extinct").map_err(|e| Error::table(&trials, e))?;
    let xa = &grid.axes[xi];
    let xc = xa.categories(&grid.rows);
    let numeric = xa.numbers.is_some();
    let x_of = |c: usize| -> f64 {
        if numeric {
            xc[c].parse::<f64>().unwrap_or(c as f64)
        } else {
            c as f64
        }
    };
    let others = grid.other_axes(&[xi]);
    // Groups in order of first appearance.
    let mut groups: Vec<String> = Vec::new();
    let mut group_of = vec![0usize; df.height()];
    for &r in &grid.rows {
        let label = if others.is_empty() {
            "all trials".to_string()
        } else {
            others
                .iter()
                .map(|&q| format!("{}={}", grid.axes[q].key, grid.axes[q].labels[r]))
                .collect::<Vec<_>>()
                .join(", ")
        };
        group_of[r] = match groups.iter().position(|g| *g == label) {
            Some(p) => p,
            None => {
                groups.push(label);
                groups.len() - 1
            }
        };
    }
    let mut k = vec![0u64; groups.len() * xc.len()];
    let mut n = vec![0u64; groups.len() * xc.len()];
    for &r in &grid.rows {
        let c = xc
            .iter()
            .position(|v| *v == xa.labels[r])
            .expect("category");
        let q = group_of[r] * xc.len() + c;
        if ext[r].is_finite() {
            n[q] += 1;
            if ext[r] > 0.5 {
                k[q] += 1;
            }
        }
    }
    if groups.len() > MAX_GROUPS {
        return Err(Error::invalid(
            "--where",
            format!(
                "{} series ({} combinations of {}) is more than the {MAX_GROUPS} one figure can tell apart; fix the other axes with --where KEY=VALUE (e.g. --where {}={})",
                groups.len(),
                groups.len(),
                others.iter().map(|&q| grid.axes[q].key.as_str()).collect::<Vec<_>>().join(", "),
                grid.axes[others[0]].key,
                grid.axes[others[0]].labels[grid.rows[0]]
            ),
        ));
    }
    let mut series = Vec::new();
    let mut top: f64 = 0.0;
    for (g, name) in groups.iter().enumerate() {
        let mut pts = Vec::new();
        for c in 0..xc.len() {
            let q = g * xc.len() + c;
            if n[q] == 0 {
                continue;
            }
            let (lo, hi) = wilson95(k[q], n[q]);
            top = top.max(hi);
            pts.push(Point::span(x_of(c), k[q] as f64 / n[q] as f64, lo, hi));
        }
        series.push(Series::new(name.clone(), Mark::Interval, g, pts));
    }
    let xaxis = if numeric {
        let xs: Vec<f64> = (0..xc.len()).map(x_of).collect();
        let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let pad = if hi > lo { 0.05 * (hi - lo) } else { 0.5 };
        Axis::numeric(axis_label(&xa.key), lo - pad, hi + pad)
    } else {
        Axis::categorical(axis_label(&xa.key), xc)
    };
    let top = (top * 1.1).clamp(0.05, 1.05);
    Ok(Figure {
        title: format!(
            "{}: P(some task extinct by t_end) against {}{}",
            run.name,
            xa.key,
            grid.where_text()
        ),
        x: xaxis,
        y: Axis::numeric("extinction probability (dimensionless)", 0.0, top),
        series,
        colour_bar: None,
        notes: {
            let mut notes = vec![
                "dots: extinct trials / trials".into(),
                "bars: Wilson 95% interval".into(),
            ];
            if k.iter().all(|&e| e == 0) {
                if let Some(floor) = run.floor() {
                    notes.push(format!(
                        "no trial went extinct: floor = \"{floor}\" keeps every task at 1 robot or more; set ssa.floor = \"off\" to measure extinction"
                    ));
                }
            }
            notes
        },
    })
}

/// LNA: per task the simulated scaled variance `N Var Y_i(t_end)` (the
/// trials' sample variance at the last output time, `var_task_<i>` of a
/// sweep with `lna = true`, with a normal-theory 95% interval) as intervals
/// and the linear noise approximation's `C_ii(t_end)` (`N lna_var_task_<i>`,
/// the same for every N) as a line, against a grid axis (default `init.N`).
/// The other axes must be fixed by `--where`.
///
/// Series: per task `task i: simulated` (Interval) and `task i: LNA` (Line).
///
/// # Errors
/// A folder without the LNA columns, no grid axis, unknown axes, or other
/// axes left free.
pub fn lna_variance(dir: &Path, x: Option<&str>, filters: &[String]) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let path = run.table("summary.parquet", "run `ensemble sweep SPEC` first")?;
    let names = column_names(&path)?;
    let m = (0..)
        .take_while(|i| names.iter().any(|n| *n == format!("lna_var_task_{i}")))
        .count();
    if m == 0 {
        return Err(Error::table(
            &path,
            "no lna_var_task_<i> columns: run the sweep with `lna = true` (MODEL.md §13)",
        ));
    }
    let finals: Vec<String> = names
        .iter()
        .filter(|n| n.starts_with(trials::FINAL_PREFIX) && n.ends_with("_mean"))
        .cloned()
        .collect();
    let axis_names = schema::table_axes(&path, &names, true)?;
    let mut extra: Vec<String> = vec![summary::N.to_string(), summary::N_FAILED.to_string()];
    for i in 0..m {
        extra.push(format!("lna_var_task_{i}"));
        extra.push(format!("var_task_{i}"));
    }
    extra.extend(finals.iter().cloned());
    let extra_ref: Vec<&str> = extra.iter().map(String::as_str).collect();
    let (grid, df) = Grid::load(&path, axis_names, &extra_ref, filters)?;
    if grid.axes.is_empty() {
        return Err(Error::invalid(
            "--x",
            format!("{} has no grid axis", run.name),
        ));
    }
    let xi = grid.x_axis(x)?;
    let others = grid.other_axes(&[xi]);
    if let Some(&q) = others.first() {
        let a = &grid.axes[q];
        return Err(Error::invalid(
            "--where",
            format!(
                "the axis `{}` varies too; fix it with --where {}={}",
                a.key, a.key, a.labels[grid.rows[0]]
            ),
        ));
    }
    let xa = &grid.axes[xi];
    // Categories in order: fleet sizes from tens to thousands on one axis.
    let cats = xa.categories(&grid.rows);
    let col = |c: &str| f64_col(&df, c).map_err(|e| Error::table(&path, e));
    // The variance is over the trials that reached the last output time: a
    // failed trial stops recording where it failed.
    let trials_n: Vec<f64> = col(summary::N)?
        .iter()
        .zip(col(summary::N_FAILED)?)
        .map(|(n, f)| n - f)
        .collect();
    // N per cell: the final counts' means add up to the fleet.
    let mut fleet = vec![0.0; df.height()];
    for f in &finals {
        for (v, x) in fleet.iter_mut().zip(col(f)?) {
            *v += x;
        }
    }
    let mut series = Vec::new();
    let (mut lo_y, mut hi_y) = (f64::INFINITY, 0.0f64);
    for i in 0..m {
        let sim = col(&format!("var_task_{i}"))?;
        let pred = col(&format!("lna_var_task_{i}"))?;
        let (mut sp, mut lp) = (Vec::new(), Vec::new());
        for &r in &grid.rows {
            let xv = cats.iter().position(|c| *c == xa.labels[r]).unwrap_or(0) as f64;
            let nf = fleet[r].round();
            let nt = trials_n[r];
            if sim[r].is_finite() && nt >= 2.0 {
                let v = nf * sim[r];
                let half = 1.96 * v * (2.0 / (nt - 1.0)).sqrt();
                sp.push(Point::span(xv, v, (v - half).max(0.0), v + half));
                lo_y = lo_y.min(v - half);
                hi_y = hi_y.max(v + half);
            }
            if pred[r].is_finite() {
                let v = nf * pred[r];
                lp.push(Point::xy(xv, v));
                lo_y = lo_y.min(v);
                hi_y = hi_y.max(v);
            }
        }
        lp.sort_by(|a, b| a.x.total_cmp(&b.x));
        series.push(Series::new(
            format!("task {i}: simulated"),
            Mark::Interval,
            i,
            sp,
        ));
        series.push(Series::new(format!("task {i}: LNA C_ii"), Mark::Line, i, lp).dashed());
    }
    let xaxis = Axis::categorical(axis_label(&xa.key), cats);
    let span = (hi_y - lo_y.min(0.0)).max(1e-12);
    Ok(Figure {
        title: format!(
            "{}: N Var Y_i(t_end), simulated against the LNA, against {}{}",
            run.name,
            xa.key,
            grid.where_text()
        ),
        x: xaxis,
        y: Axis::numeric(
            "N x variance of the fraction (dimensionless)",
            0.0,
            hi_y + 0.08 * span,
        ),
        series,
        colour_bar: None,
        notes: vec![
            "dots: N x the trials' sample variance at the last output time".into(),
            "bars: 95% interval, var (1 ± 1.96 sqrt(2/(n-1))), n the trials that did not fail"
                .into(),
            "dashed: LNA C_ii(t_end) (MODEL.md §13)".into(),
        ],
    })
}
