//! From one cell's time series to [`Figure`]s: trajectories, the band and the
//! tank comparison (the figures over a grid are in [`super::grid`]).
//! Everything here is pure data; nothing is drawn.

use super::figure::{Axis, Figure, Mark, Point, Series};
use super::tables::{read_cell, CellSeries, RunDir};
use crate::error::{Error, Result};
use crate::stats::{quantile_sorted, t95_half_width, Moments};
use std::path::Path;

/// Label of the time axes of sweeps: the reference clock of the model.
pub const TIME_LABEL: &str = "time t (model time units)";
/// Label of the time axis of a tank comparison: the log's seconds, which the
/// ensemble of the log's parameters shares.
pub const TANK_TIME_LABEL: &str = "time t (s)";
/// Label of fraction axes.
pub const FRACTION_LABEL: &str = "fraction of robots Y_i (dimensionless)";
/// At most this many dots per trial and task in a trajectories plot; longer
/// trajectories are thinned to every k-th output time.
pub const MAX_DOTS: usize = 200;

/// How the 95% band of an ensemble is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum BandMethod {
    /// Pointwise mean ± t(0.975, n-1) standard errors: the 95% Student-t
    /// interval of the mean, the rule of summary.parquet's `_ci95` columns.
    #[default]
    Se,
    /// Empirical 2.5% and 97.5% quantiles of the trials (where 95% of the
    /// trials lie).
    Quantile,
}

impl BandMethod {
    fn describe(self) -> &'static str {
        match self {
            BandMethod::Se => "mean ± t95 SE",
            BandMethod::Quantile => "2.5-97.5% quantiles",
        }
    }
}

fn cell_title(run: &RunDir, cell: u32) -> String {
    match super::tables::cell_label(run, cell) {
        Some(l) => format!("{}, cell {cell} ({l})", run.name),
        None => format!("{}, cell {cell}", run.name),
    }
}

/// The stride that keeps at most `MAX_DOTS` dots per trial.
pub fn dot_stride(n_times: usize) -> usize {
    n_times.div_ceil(MAX_DOTS).max(1)
}

fn reference_series(cs: &CellSeries, i: usize, label: &str) -> Series {
    let pts: Vec<Point> = cs
        .times
        .iter()
        .enumerate()
        .filter_map(|(k, &t)| {
            let v = cs.reference[k * cs.m + i];
            v.is_finite().then(|| Point::xy(t, v))
        })
        .collect();
    Series::new(format!("task {i}: {label}"), Mark::Line, i, pts)
}

fn time_axis(times: &[f64]) -> Axis {
    let lo = times.first().copied().unwrap_or(0.0);
    let hi = times.last().copied().unwrap_or(1.0);
    Axis::numeric(TIME_LABEL, lo, hi)
}

fn fraction_axis() -> Axis {
    Axis::numeric(FRACTION_LABEL, 0.0, 1.0)
}

/// Trajectories: Y*(t) as lines and the first `trials` replicates of a cell
/// as dots, per task (as in the paper's Figs. 2-5).
///
/// Series: per task one line `task i: reference Y*(t)` (when the table has a
/// reference), then per shown replicate and task one dot series
/// `task i: trial r` with one dot every [`dot_stride`] output times.
///
/// # Errors
/// Missing folder, timeseries table or columns; an unknown cell.
pub fn trajectories(dir: &Path, cell: u32, trials: usize) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let cs = read_cell(&run.timeseries()?, cell)?;
    let mut series = Vec::new();
    if cs.has_reference() {
        let label = run.reference_label(cell);
        for i in 0..cs.m {
            series.push(reference_series(&cs, i, &label));
        }
    }
    let shown = trials.min(cs.runs.len());
    let stride = dot_stride(cs.times.len());
    for (q, r) in cs.runs.iter().take(shown).enumerate() {
        for i in 0..cs.m {
            let pts: Vec<Point> = (0..cs.times.len())
                .step_by(stride)
                .filter_map(|k| {
                    let v = r.frac[k * cs.m + i];
                    v.is_finite().then(|| Point::xy(cs.times[k], v))
                })
                .collect();
            let legend = (q == 0).then(|| {
                format!(
                    "task {i}: {shown} trial{}",
                    if shown == 1 { "" } else { "s" }
                )
            });
            series.push(
                Series::new(
                    format!("task {i}: trial {}", r.replicate),
                    Mark::Dots,
                    i,
                    pts,
                )
                .with_legend(legend),
            );
        }
    }
    let mut notes = Vec::new();
    if stride > 1 {
        notes.push(format!("dots: one every {stride} output times"));
    }
    Ok(Figure {
        title: format!(
            "{}: Y*(t) and {shown} of {} trials",
            cell_title(&run, cell),
            cs.runs.len()
        ),
        x: time_axis(&cs.times),
        y: fraction_axis(),
        series,
        colour_bar: None,
        notes,
    })
}

/// Per task the pointwise 95% band and the ensemble mean: (band, mean) series.
fn band_series(cs: &CellSeries, method: BandMethod, prefix: &str) -> Vec<Series> {
    let mut out = Vec::new();
    let n_runs = cs.runs.len();
    for i in 0..cs.m {
        let mut band = Vec::new();
        let mut mean_pts = Vec::new();
        // The fewest trials behind a point (failed trials stop recording).
        let mut fewest = n_runs;
        for (k, &t) in cs.times.iter().enumerate() {
            let mut v: Vec<f64> = cs
                .runs
                .iter()
                .map(|r| r.frac[k * cs.m + i])
                .filter(|x| x.is_finite())
                .collect();
            if v.is_empty() {
                continue;
            }
            fewest = fewest.min(v.len());
            let mut mom = Moments::default();
            v.iter().for_each(|&x| mom.push(x));
            let mean = mom.mean();
            mean_pts.push(Point::xy(t, mean));
            let (lo, hi) = match method {
                // One trial has no interval: no band there (not one of
                // width 0, which would look exact).
                BandMethod::Se if mom.n < 2 => continue,
                BandMethod::Se => {
                    let half = t95_half_width(mom.sd(), mom.n);
                    (mean - half, mean + half)
                }
                BandMethod::Quantile => {
                    v.sort_by(f64::total_cmp);
                    (quantile_sorted(&v, 0.025), quantile_sorted(&v, 0.975))
                }
            };
            band.push(Point::span(t, mean, lo, hi));
        }
        let fewer = if fewest < n_runs {
            format!(", as few as {fewest} where trials failed")
        } else {
            String::new()
        };
        out.push(Series::new(
            format!(
                "task {i}: {prefix}95% band ({}, {n_runs} trials{fewer})",
                method.describe()
            ),
            Mark::Band,
            i,
            band,
        ));
        out.push(
            Series::new(format!("task {i}: {prefix}mean"), Mark::Line, i, mean_pts)
                .with_legend(None),
        );
    }
    out
}

/// Band: per task the ensemble mean with a pointwise 95% band and the
/// reference line (dashed).
///
/// Series: per task `task i: 95% band (...)` (Band) and `task i: mean` (Line,
/// no legend entry), then per task `task i: reference Y*(t)` (dashed Line) when
/// the table has a reference.
///
/// # Errors
/// Missing folder, timeseries table or columns; an unknown cell.
pub fn band(dir: &Path, cell: u32, method: BandMethod) -> Result<Figure> {
    band_with(dir, cell, method, false)
}

/// [`band`]; with `lna`, the linear noise approximation's mean ± 1.96 sd
/// of each task (MODEL.md §13, from the folder's `lna.parquet`) as dashed
/// lines over the simulated band, in place of the reference.
///
/// # Errors
/// As [`band`], and a folder without `lna.parquet` or without the cell in it.
pub fn band_with(dir: &Path, cell: u32, method: BandMethod, lna: bool) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let cs = read_cell(&run.timeseries()?, cell)?;
    let mut series = band_series(&cs, method, "");
    let mut notes = Vec::new();
    if lna {
        let path = run.table(
            crate::output::schema::files::LNA,
            "the LNA band needs lna.parquet: run the sweep with `lna = true`, or `ensemble lna SPEC --out DIR` into this folder",
        )?;
        same_run(&path, &run.timeseries()?)?;
        let (mu, sd) = super::tables::read_lna(&path, cell, cs.m)?;
        if mu.len() != cs.times.len() * cs.m {
            return Err(Error::table(
                &path,
                format!(
                    "cell {cell} has {} LNA rows but the timeseries {} output times of {} tasks",
                    mu.len(),
                    cs.times.len(),
                    cs.m
                ),
            ));
        }
        for i in 0..cs.m {
            // One legend entry per task: the lower line's.
            for sign in [-1.0, 1.0] {
                let pts = cs
                    .times
                    .iter()
                    .enumerate()
                    .map(|(k, &t)| Point::xy(t, mu[k * cs.m + i] + sign * 1.96 * sd[k * cs.m + i]))
                    .collect();
                let s = Series::new(format!("task {i}: LNA mean ± 1.96 sd"), Mark::Line, i, pts)
                    .dashed();
                series.push(if sign < 0.0 { s } else { s.with_legend(None) });
            }
        }
        notes.push("dashed: LNA y(t) ± 1.96 sqrt(C_ii(t)/N) (MODEL.md §13)".to_string());
    } else if cs.has_reference() {
        let label = run.reference_label(cell);
        for i in 0..cs.m {
            series.push(reference_series(&cs, i, &label).dashed());
        }
    }
    Ok(Figure {
        title: format!(
            "{}: ensemble of {} trials, 95% band ({})",
            cell_title(&run, cell),
            cs.runs.len(),
            method.describe()
        ),
        x: time_axis(&cs.times),
        y: fraction_axis(),
        series,
        colour_bar: None,
        notes: {
            notes.insert(
                0,
                match method {
                    BandMethod::Se => {
                        "band: pointwise mean ± t(0.975, n-1) SE (Student t, as summary.parquet)"
                            .into()
                    }
                    BandMethod::Quantile => "band: pointwise 2.5% and 97.5% quantiles".into(),
                },
            );
            notes
        },
    })
}

/// Tank: a tank replay against a simulated ensemble of the same parameters.
/// The ensemble's band and mean, its reference (dashed), and the tank's
/// fractions as step lines (one per task and tank replicate). The tank folder
/// needs only timeseries.parquet in the schema of `ensemble sweep`.
///
/// # Errors
/// Missing folders or tables, an unknown ensemble cell, different task counts.
pub fn tank(tank_dir: &Path, ensemble: &Path, cell: u32, method: BandMethod) -> Result<Figure> {
    let tank_run = RunDir::open(tank_dir)?;
    let tank_path = tank_run.timeseries()?;
    // Every log of the replay (one cell each): all of them are drawn.
    let tank_cells = super::tables::timeseries_cells(&tank_path)?;
    if tank_cells.is_empty() {
        return Err(Error::table(&tank_path, "the table has no rows"));
    }
    let logs = tank_cells
        .iter()
        .map(|&c| read_cell(&tank_path, c).map(|cs| (c, cs)))
        .collect::<Result<Vec<_>>>()?;
    let ens_run = RunDir::open(ensemble)?;
    let ens = read_cell(&ens_run.timeseries()?, cell)?;
    if let Some((c, cs)) = logs.iter().find(|(_, cs)| cs.m != ens.m) {
        return Err(Error::invalid(
            "--ensemble",
            format!(
                "the tank log (cell {c}) has {} tasks but the ensemble {} has {}",
                cs.m,
                ensemble.display(),
                ens.m
            ),
        ));
    }
    let tank_cs = &logs[0].1;
    let n_logs: usize = logs.iter().map(|(_, cs)| cs.runs.len()).sum();
    let mut series = band_series(&ens, method, "ensemble ");
    let refsrc = if ens.has_reference() {
        Some(&ens)
    } else if tank_cs.has_reference() {
        Some(tank_cs)
    } else {
        None
    };
    if let Some(src) = refsrc {
        for i in 0..src.m {
            series.push(reference_series(src, i, "reference Y*(t)").dashed());
        }
    }
    for (li, (c, cs)) in logs.iter().enumerate() {
        for (q, r) in cs.runs.iter().enumerate() {
            for i in 0..cs.m {
                let pts: Vec<Point> = cs
                    .times
                    .iter()
                    .enumerate()
                    .filter_map(|(k, &t)| {
                        let v = r.frac[k * cs.m + i];
                        v.is_finite().then(|| Point::xy(t, v))
                    })
                    .collect();
                let legend =
                    (li == 0 && q == 0).then(|| format!("task {i}: tank ({})", tank_run.name));
                series.push(
                    Series::new(
                        if logs.len() == 1 {
                            format!("task {i}: tank {}", r.replicate)
                        } else {
                            format!("task {i}: tank log {c} replicate {}", r.replicate)
                        },
                        Mark::Step,
                        i,
                        pts,
                    )
                    .with_legend(legend),
                );
            }
        }
    }
    let first = |cs: &CellSeries| cs.times.first().copied().unwrap_or(f64::NAN);
    let last = |cs: &CellSeries| cs.times.last().copied().unwrap_or(f64::NAN);
    let lo = logs
        .iter()
        .map(|(_, cs)| first(cs))
        .fold(first(&ens), f64::min);
    let hi = logs
        .iter()
        .map(|(_, cs)| last(cs))
        .fold(last(&ens), f64::max);
    Ok(Figure {
        title: format!(
            "{} ({} log{}) vs ensemble {} ({} trials)",
            if tank_run.name == "tank" {
                "tank".to_string()
            } else {
                format!("tank {}", tank_run.name)
            },
            n_logs,
            if n_logs == 1 { "" } else { "s" },
            cell_title(&ens_run, cell),
            ens.runs.len()
        ),
        x: Axis::numeric(TANK_TIME_LABEL, lo, hi),
        y: fraction_axis(),
        series,
        colour_bar: None,
        notes: vec![
            format!("band: {}", method.describe()),
            "tank: step line of n_i/N".into(),
        ],
    })
}

/// The LNA table `lna` was solved for the spec and `--set` overrides that
/// the trials of `timeseries` ran (their `ensemble.spec_sha256` and
/// `ensemble.sets`), where both carry them: an `ensemble lna` run without
/// the sweep's `--set` (another N, say) would be drawn over the trials.
fn same_run(lna: &Path, timeseries: &Path) -> Result<()> {
    let meta = |p: &Path| -> Result<std::collections::BTreeMap<String, String>> {
        Ok(crate::output::read_metadata(p)?.into_iter().collect())
    };
    let (a, b) = (meta(lna)?, meta(timeseries)?);
    for key in ["ensemble.spec_sha256", "ensemble.sets"] {
        if let (Some(x), Some(y)) = (a.get(key), b.get(key)) {
            if x != y {
                return Err(Error::table(
                    lna,
                    format!(
                        "was solved for another run than the trials beside it ({key}: {x} against {y}): rerun `ensemble lna SPEC --out DIR` with the sweep's --set"
                    ),
                ));
            }
        }
    }
    Ok(())
}
