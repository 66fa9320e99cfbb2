//! `--kind agreement`: how far a micro sweep's mean counts are from the
//! pairwise SSA's (`[micro] ssa_peer`), against the well-mixedness
//! diagnostic. One dot per cell: the largest partner density times `pi r^2`
//! over its task pairs (`mixing_density_max`) across, the largest |z| of the
//! mean counts against the peer (`ssa_peer_max_abs_z`) up; one series per
//! value of `micro.calibration` where that is a grid axis. A dashed line
//! marks |z| = 4, beyond which the two engines part by more than sampling
//! noise explains.

use super::figure::{Axis, Figure, Mark, Point, Series};
use super::tables::{col_strings, column_names, read_columns, RunDir};
use crate::error::{Error, Result};
use crate::output::f64_col;
use crate::output::mixing::DENSITY_LIMIT;
use crate::output::schema::{self, summary};
use std::path::Path;

/// The grid axis that splits the cells into series, where present.
const SERIES_AXIS: &str = "micro.calibration";
/// The |z| drawn as a dashed line.
const Z_LINE: f64 = 4.0;

/// The figure (see the module docs).
///
/// # Errors
/// A folder without summary.parquet, or a summary without the diagnostic
/// and peer columns (a micro sweep run without `ssa_peer`).
pub fn agreement(dir: &Path) -> Result<Figure> {
    let run = RunDir::open(dir)?;
    let path = run.table("summary.parquet", "run `ensemble sweep SPEC` first")?;
    let names = column_names(&path)?;
    let z_col = summary::PEER[0];
    if !names.iter().any(|n| n == z_col) {
        return Err(Error::table(
            &path,
            format!(
                "no `{z_col}` column: the agreement plot needs a micro sweep with `[micro] ssa_peer = R` (sweeps/agreement.toml)"
            ),
        ));
    }
    let axes = schema::table_axes(&path, &names, true)?;
    let by = axes.iter().any(|a| a == SERIES_AXIS);
    let need = [summary::MIXING_DENSITY, z_col, summary::WELL_MIXED];
    let df = read_columns(&path, &need, if by { &[SERIES_AXIS] } else { &[] })?;
    let density = f64_col(&df, summary::MIXING_DENSITY).map_err(|e| Error::table(&path, e))?;
    let z = f64_col(&df, z_col).map_err(|e| Error::table(&path, e))?;
    let groups = if by {
        col_strings(&df, SERIES_AXIS, &path)?
    } else {
        vec!["cells".to_string(); df.height()]
    };
    let mut order: Vec<String> = Vec::new();
    for g in &groups {
        if !order.contains(g) {
            order.push(g.clone());
        }
    }
    let (mut xmax, mut ymax) = (DENSITY_LIMIT, Z_LINE);
    let mut beyond = 0usize;
    let mut series = Vec::new();
    for (c, g) in order.iter().enumerate() {
        let pts: Vec<Point> = (0..df.height())
            .filter(|&r| groups[r] == *g && density[r].is_finite() && z[r].is_finite())
            .map(|r| Point::xy(density[r], z[r]))
            .collect();
        for p in &pts {
            xmax = xmax.max(p.x);
            ymax = ymax.max(p.y);
            if p.y > Z_LINE {
                beyond += 1;
            }
        }
        let label = if by {
            format!("calibration = {g} ({} cells)", pts.len())
        } else {
            format!("{} cells", pts.len())
        };
        series.push(Series::new(g.clone(), Mark::Dots, c, pts).with_legend(Some(label)));
    }
    let xhi = xmax * 1.05;
    series.push(
        Series::new(
            "|z| = 4",
            Mark::Line,
            order.len(),
            vec![Point::xy(0.0, Z_LINE), Point::xy(xhi, Z_LINE)],
        )
        .with_legend(Some(format!("|z| = {Z_LINE}")))
        .dashed(),
    );
    let total = (0..df.height()).filter(|&r| z[r].is_finite()).count();
    Ok(Figure {
        title: format!("{}: micro against the pairwise SSA, per cell", run.name),
        x: Axis::numeric(
            format!("{} (dimensionless)", summary::MIXING_DENSITY),
            0.0,
            xhi,
        ),
        y: Axis::numeric(
            "max |micro - SSA| / SE of the mean counts (dimensionless)",
            0.0,
            ymax * 1.08,
        ),
        series,
        colour_bar: None,
        notes: vec![
            format!("{beyond} of {total} cells beyond |z| = {Z_LINE}"),
            format!("the diagnostic flags density x pi r^2 > {DENSITY_LIMIT}"),
        ],
    })
}
