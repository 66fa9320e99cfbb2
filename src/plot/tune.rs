//! `--kind tune`: a tune's folder as a figure. With a Pareto front
//! (front.parquet), each weight's best as objective against effort, with
//! 95% intervals of both (fresh seeds); otherwise the search itself: for two
//! parameters the evaluated points in parameter space (where the simplex
//! went and where it closed in), the start and the best marked; for one, the score against the parameter with
//! 95% intervals; for more, the score of each evaluation in order and the
//! best so far.

use super::figure::{Axis, Figure, Mark, Point, Series};
use super::grid::axis_label;
use crate::error::{Error, Result};
use crate::output::{f64_col, read_parquet};
use crate::stats::t_quantile;
use crate::tune::{columns, files};
use std::path::Path;

fn span(v: &[f64]) -> (f64, f64) {
    let lo = v
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::INFINITY, f64::min);
    let hi = v
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .fold(f64::NEG_INFINITY, f64::max);
    let pad = 0.05 * (hi - lo).abs().max(1e-12 * hi.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// Student's t quantile for 95% intervals over the replicates a tune's
/// manifest in `dir` records at `pointer` (a JSON pointer): the intervals
/// of every table and figure use n - 1 degrees of freedom.
fn t95_of(dir: &Path, pointer: &str) -> Result<f64> {
    let path = dir.join(files::MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let man: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| Error::table(&path, e.to_string()))?;
    let n = man
        .pointer(pointer)
        .and_then(serde_json::Value::as_u64)
        .filter(|&n| n >= 2)
        .ok_or_else(|| {
            Error::table(
                &path,
                format!("no replicate count of 2 or more at {pointer}"),
            )
        })?;
    Ok(t_quantile(0.975, (n - 1) as f64))
}

/// The figure of a tune's folder (see the module docs).
///
/// # Errors
/// A folder without a tune's tables, or tables without their columns.
pub fn tune(dir: &Path) -> Result<Figure> {
    let front = dir.join(files::FRONT);
    if front.exists() {
        return front_figure(dir, &front);
    }
    let path = dir.join(files::EVALUATIONS);
    if !path.exists() {
        return Err(Error::invalid(
            "--kind tune",
            format!(
                "{} has no {} (nor {}): not the folder of `ensemble tune`",
                dir.display(),
                files::EVALUATIONS,
                files::FRONT
            ),
        ));
    }
    let df = read_parquet(&path)?;
    let params: Vec<String> = df
        .get_column_names()
        .iter()
        .map(|c| c.to_string())
        .filter(|c| {
            !columns::LEADING.contains(&c.as_str()) && !columns::STATS.contains(&c.as_str())
        })
        .collect();
    let score = f64_col(&df, "score_mean")?;
    let se = f64_col(&df, "score_se")?;
    let n = score.len();
    if n == 0 {
        return Err(Error::table(&path, "no evaluations"));
    }
    let mut best = 0;
    for q in 0..n {
        if score[q] < score[best] {
            best = q;
        }
    }
    let name = dir
        .file_name()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let z = t95_of(dir, "/request/replicates")?;
    match params.len() {
        2 => {
            let x = f64_col(&df, &params[0])?;
            let y = f64_col(&df, &params[1])?;
            let pts: Vec<Point> = x.iter().zip(&y).map(|(&a, &b)| Point::xy(a, b)).collect();
            // The points only: the renderer's lines assume abscissae in
            // order, which a search path is not.
            let series = vec![
                Series::new("evaluated", Mark::Dots, 0, pts.clone())
                    .with_legend(Some(format!("{n} evaluations"))),
                Series::new("start", Mark::Dots, 2, vec![pts[0]])
                    .with_legend(Some(format!("start: score {:.4}", score[0]))),
                Series::new("best", Mark::Dots, 1, vec![pts[best]]).with_legend(Some(format!(
                    "best: score {:.4} (SE {:.1e})",
                    score[best], se[best]
                ))),
            ];
            let (xr, yr) = (span(&x), span(&y));
            Ok(Figure {
                title: format!("{name}: the search over {} and {}", params[0], params[1]),
                x: Axis::numeric(axis_label(&params[0]), xr.0, xr.1),
                y: Axis::numeric(axis_label(&params[1]), yr.0, yr.1),
                series,
                colour_bar: None,
                notes: vec![format!(
                    "best at {} = {:.4}, {} = {:.4}",
                    params[0], x[best], params[1], y[best]
                )],
            })
        }
        1 => {
            let x = f64_col(&df, &params[0])?;
            let pts: Vec<Point> = (0..n)
                .filter(|&q| score[q].is_finite())
                .map(|q| Point::span(x[q], score[q], score[q] - z * se[q], score[q] + z * se[q]))
                .collect();
            let ys: Vec<f64> = pts
                .iter()
                .flat_map(|p| [p.lo.unwrap(), p.hi.unwrap()])
                .collect();
            let (xr, yr) = (span(&x), span(&ys));
            Ok(Figure {
                title: format!("{name}: score against {}", params[0]),
                x: Axis::numeric(axis_label(&params[0]), xr.0, xr.1),
                y: Axis::numeric("score (mean, 95% interval)", yr.0, yr.1),
                series: vec![Series::new("evaluated", Mark::Dots, 0, pts)
                    .with_legend(Some(format!("{n} evaluations")))],
                colour_bar: None,
                notes: vec![format!("best at {} = {:.4}", params[0], x[best])],
            })
        }
        _ => {
            let pts: Vec<Point> = (0..n)
                .filter(|&q| score[q].is_finite())
                .map(|q| Point::xy(q as f64, score[q]))
                .collect();
            let mut so_far = Vec::with_capacity(n);
            let mut b = f64::INFINITY;
            for (q, &s) in score.iter().enumerate() {
                b = b.min(s);
                if b.is_finite() {
                    so_far.push(Point::xy(q as f64, b));
                }
            }
            let yr = span(&score);
            Ok(Figure {
                title: format!(
                    "{name}: score of each evaluation ({} parameters)",
                    params.len()
                ),
                x: Axis::numeric("evaluation", -0.5, n as f64 - 0.5),
                y: Axis::numeric("score", yr.0, yr.1),
                series: vec![
                    Series::new("evaluated", Mark::Dots, 0, pts).with_legend(Some("score".into())),
                    Series::new("best so far", Mark::Step, 1, so_far),
                ],
                colour_bar: None,
                notes: Vec::new(),
            })
        }
    }
}

/// The front: objective against effort per weight.
fn front_figure(dir: &Path, path: &Path) -> Result<Figure> {
    let df = read_parquet(path)?;
    let w = f64_col(&df, "weight")?;
    let (om, os) = (
        f64_col(&df, "objective_mean")?,
        f64_col(&df, "objective_se")?,
    );
    let (em, es) = (f64_col(&df, "effort_mean")?, f64_col(&df, "effort_se")?);
    // The front's points are the confirmations, on the first tune's count.
    let z = t95_of(&dir.join("w0"), "/confirmation/replicates")?;
    let pts: Vec<Point> = (0..w.len())
        .map(|q| Point::span(em[q], om[q], om[q] - z * os[q], om[q] + z * os[q]))
        .collect();
    let xs: Vec<f64> = (0..w.len())
        .flat_map(|q| [em[q] - z * es[q], em[q] + z * es[q]])
        .collect();
    let ys: Vec<f64> = pts
        .iter()
        .flat_map(|p| [p.lo.unwrap(), p.hi.unwrap()])
        .collect();
    let (xr, yr) = (span(&xs), span(&ys));
    let objective = std::fs::read_to_string(dir.join("w0").join(files::MANIFEST))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|m| m["request"]["objective"].as_str().map(String::from))
        .unwrap_or_else(|| "objective".into());
    let name = dir
        .file_name()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    let mut notes: Vec<String> = (0..w.len())
        .map(|q| {
            format!(
                "weight {:.3}: {objective} {:.4}, switch_rate {:.4}",
                w[q], om[q], em[q]
            )
        })
        .collect();
    notes.push("95% intervals on fresh seeds".into());
    Ok(Figure {
        title: format!("{name}: tracking against effort, one tune per weight"),
        x: Axis::numeric("switch_rate (switches per robot per unit time)", xr.0, xr.1),
        y: Axis::numeric(format!("{objective} (mean, 95% interval)"), yr.0, yr.1),
        series: vec![Series::new("front", Mark::Interval, 0, pts)
            .with_legend(Some("best of each weight".into()))],
        colour_bar: None,
        notes,
    })
}
