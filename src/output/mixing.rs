//! The well-mixedness diagnostic of a micro sweep, per cell: folded from
//! the interactions parts in trial order, written as summary columns and as
//! notes in the manifest (MODEL.md §7.3, "Accuracy"; sweeps/README.md).
//!
//! Per ordered task pair (from, to) that a channel moves: the realised /
//! target ratio pooled over the cell's trials, `sum switches / sum
//! target_switches`, with its Poisson standard error; the mean partner
//! density times `pi r^2`; and, per cell, the time a robot takes to cross
//! the arena (its longer side over the speed) against the horizon.
//!
//! A cell is flagged (`well_mixed = false`, and a warning) when some task
//! pair's partner density times `pi r^2` exceeds [`DENSITY_LIMIT`] or its
//! ratio is outside [`RATIO_LIMIT`, 2 - `RATIO_LIMIT`] by more than four
//! standard errors: beyond either, the micro engine's mean counts part from
//! the pairwise SSA's by several standard errors at a few hundred trials
//! (sweeps/agreement.toml measures where; a ratio above the range, from
//! walls or motion the analytic calibration does not assume, is as far from
//! the SSA as one below it).

use super::parts::PartBlock;
use super::schema::{micro_interactions as mi, summary, trials};
use super::{f64_col, u64_col};
use crate::engine::micro::Micro;
use crate::error::Result;
use crate::plan::EnginePlan;
use crate::sweep::Sweep;
use polars::prelude::*;

/// Partner density times `pi r^2` above which a cell is flagged: measured
/// with sweeps/agreement.toml (consistent calibration, Example 2 open loop,
/// 200 micro against 4,000 SSA trials), the mean fractions differ by at
/// most 0.012 at 0.006-0.012 and by 0.028-0.074 at 0.038-0.35.
pub const DENSITY_LIMIT: f64 = 0.03;
/// Realised / target ratio below which, or above 2 minus which (by more
/// than 4 SE), a cell is flagged.
pub const RATIO_LIMIT: f64 = 0.97;
/// Target switches below which a task pair's ratio is left out of the
/// summary's `realised_over_target_min` and `_max` (its SE would exceed 10%).
pub const RATIO_MIN_TARGET: f64 = 100.0;

/// One task pair's sums over a cell's trials.
#[derive(Debug, Clone, Default)]
struct Move {
    from: u32,
    to: u32,
    switches: u64,
    target: f64,
    density: f64,
    rows: u64,
}

/// The diagnostic's sums of every cell.
#[derive(Debug, Clone, Default)]
pub(crate) struct MixingAcc {
    cells: Vec<Vec<Move>>,
}

/// What the diagnostic found for one task pair (from, to) of a cell.
#[derive(Debug, Clone, PartialEq)]
pub struct PairMixing {
    /// The switching robots' task.
    pub from: u32,
    /// The task they join.
    pub to: u32,
    /// Target switches, summed over the cell's trials.
    pub target: f64,
    /// Realised / target switches (NaN without target).
    pub ratio: f64,
    /// Its Poisson SE, sqrt(switches) / target.
    pub se: f64,
    /// Mean partner density times pi r^2.
    pub density: f64,
}

impl PairMixing {
    /// Whether the ratio is below [`RATIO_LIMIT`], or above 2 minus it, by
    /// more than 4 SE of a Poisson count with the target's mean (the null's
    /// SE, 1 / sqrt(target): a pair with few switches has an unreliable SE
    /// of its own). Only a shortfall was flagged at first: 1.13-1.26 under
    /// `paper_rot90` walls or waypoint motion (13-18 SE) passed.
    pub fn off_target(&self) -> bool {
        // An excess needs a target of RATIO_MIN_TARGET switches: at a target
        // of 0.05 one switch is a ratio of 20, and 4 / sqrt(target) is no
        // longer 4 SE of the count (a shortfall there cannot pass its bound).
        let margin = 4.0 / self.target.sqrt();
        self.ratio.is_finite()
            && (self.ratio < RATIO_LIMIT - margin
                || (self.target >= RATIO_MIN_TARGET && self.ratio > 2.0 - RATIO_LIMIT + margin))
    }
}

/// What the diagnostic found for one cell.
#[derive(Debug, Clone)]
pub struct CellMixing {
    /// Per task pair, ordered by (from, to).
    pub moves: Vec<PairMixing>,
    /// Arena crossing time over the horizon (simulation clock).
    pub crossing_over_horizon: f64,
    /// Whether the cell is inside the regime where micro follows the SSA.
    pub well_mixed: bool,
}

impl MixingAcc {
    pub(crate) fn new(sw: &Sweep) -> MixingAcc {
        MixingAcc {
            cells: vec![Vec::new(); sw.cells.len()],
        }
    }

    /// Fold one block of interaction rows (trial order).
    pub(crate) fn add_block(&mut self, block: &PartBlock) -> Result<()> {
        let df = block.frame();
        let cell = u64_col(df, trials::CELL_ID)?;
        let from = u64_col(df, "from_task")?;
        let to = u64_col(df, "to_task")?;
        let sw = u64_col(df, "switches")?;
        let target = f64_col(df, mi::TARGET_SWITCHES)?;
        let density = f64_col(df, mi::DENSITY)?;
        for r in 0..cell.len() {
            let moves = &mut self.cells[cell[r] as usize];
            let (f, t) = (from[r] as u32, to[r] as u32);
            let k = match moves.iter().position(|x| x.from == f && x.to == t) {
                Some(k) => k,
                None => {
                    moves.push(Move {
                        from: f,
                        to: t,
                        ..Move::default()
                    });
                    moves.len() - 1
                }
            };
            let x = &mut moves[k];
            x.switches += sw[r];
            x.target += target[r];
            if density[r].is_finite() {
                x.density += density[r];
                x.rows += 1;
            }
        }
        Ok(())
    }

    /// The diagnostic of every cell (`None` for a cell without a micro plan,
    /// or whose trials were not watched).
    pub(crate) fn finish(&self, sw: &Sweep) -> Vec<Option<CellMixing>> {
        sw.cells
            .iter()
            .zip(&self.cells)
            .map(|(c, moves)| {
                let EnginePlan::Micro(micro) = &c.plan.engine else {
                    return None;
                };
                if !micro.observes() {
                    return None;
                }
                Some(cell_mixing(micro, c.plan.tau_end, moves))
            })
            .collect()
    }
}

fn cell_mixing(micro: &Micro, tau_end: f64, moves: &[Move]) -> CellMixing {
    let mut out: Vec<PairMixing> = moves
        .iter()
        .map(|x| {
            let s = x.switches as f64;
            let (ratio, se) = if x.target > 0.0 {
                (s / x.target, s.sqrt() / x.target)
            } else {
                (f64::NAN, f64::NAN)
            };
            let d = if x.rows > 0 {
                x.density / x.rows as f64
            } else {
                f64::NAN
            };
            PairMixing {
                from: x.from,
                to: x.to,
                target: x.target,
                ratio,
                se,
                density: d,
            }
        })
        .collect();
    out.sort_by_key(|x| (x.from, x.to));
    let [lx, ly] = micro.arena();
    let crossing = lx.max(ly) / micro.speed();
    let flagged = out
        .iter()
        .any(|x| x.density > DENSITY_LIMIT || x.off_target());
    CellMixing {
        moves: out,
        crossing_over_horizon: crossing / tau_end,
        well_mixed: !flagged,
    }
}

impl CellMixing {
    /// The smallest and largest ratio over the task pairs with at least
    /// [`RATIO_MIN_TARGET`] target switches (NaN if none).
    fn ratio_range(&self) -> (f64, f64) {
        let r = self
            .moves
            .iter()
            .filter(|m| m.target >= RATIO_MIN_TARGET)
            .map(|m| m.ratio)
            .filter(|r| r.is_finite());
        let lo = r.clone().fold(f64::NAN, f64::min);
        let hi = r.fold(f64::NAN, f64::max);
        (lo, hi)
    }

    /// One line for the manifest's notes.
    pub fn note(&self) -> String {
        let pairs: Vec<String> = self
            .moves
            .iter()
            .map(|x| {
                format!(
                    "{}->{}: realised/target {:.4} ± {:.4} ({:.0} target switches), density x pi r^2 {:.4}",
                    x.from, x.to, x.ratio, x.se, x.target, x.density
                )
            })
            .collect();
        format!(
            "well-mixedness: {}; crossing time / horizon {:.3}; {}",
            pairs.join("; "),
            self.crossing_over_horizon,
            if self.well_mixed {
                "inside the regime where micro follows the SSA".to_string()
            } else {
                format!(
                    "outside the regime where micro follows the SSA (density x pi r^2 > {DENSITY_LIMIT} or realised/target outside [{RATIO_LIMIT}, {}] by 4 / sqrt(target switches))",
                    2.0 - RATIO_LIMIT
                )
            }
        )
    }
}

/// The summary's diagnostic columns, one value per cell.
pub(crate) fn columns(cells: &[Option<CellMixing>]) -> Vec<Column> {
    // NaN (no task pair qualified) is written as null.
    let f = |g: &dyn Fn(&CellMixing) -> f64| -> Vec<Option<f64>> {
        cells
            .iter()
            .map(|c| c.as_ref().map(g).filter(|v| !v.is_nan()))
            .collect()
    };
    let density = |c: &CellMixing| c.moves.iter().map(|m| m.density).fold(f64::NAN, f64::max);
    vec![
        Column::new(summary::MIXING_DENSITY.into(), f(&density)),
        Column::new(summary::RATIO_MIN.into(), f(&|c| c.ratio_range().0)),
        Column::new(summary::RATIO_MAX.into(), f(&|c| c.ratio_range().1)),
        Column::new(summary::CROSSING.into(), f(&|c| c.crossing_over_horizon)),
        Column::new(
            summary::WELL_MIXED.into(),
            cells
                .iter()
                .map(|c| c.as_ref().map(|c| c.well_mixed))
                .collect::<Vec<Option<bool>>>(),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(ratio: f64, target: f64) -> PairMixing {
        PairMixing {
            from: 0,
            to: 1,
            target,
            ratio,
            se: ratio.sqrt() / target.sqrt(),
            density: 0.01,
        }
    }

    /// A realised rate off its target by more than 4 SE of the target's
    /// count is flagged on either side (an excess, such as 1.136 at 3,900
    /// target switches under `paper_rot90` walls, passed); within the range
    /// or within the margin it is not, nor without a target.
    #[test]
    fn rates_off_target_on_either_side_are_flagged() {
        for (ratio, target, flagged) in [
            (1.136, 3900.0, true),
            (0.90, 3900.0, true),
            (1.02, 3900.0, false),
            (0.98, 3900.0, false),
            (1.08, 100.0, false),
            (1.50, 100.0, true),
            (19.7, 0.05, false),
            (f64::NAN, 0.0, false),
        ] {
            assert_eq!(
                pair(ratio, target).off_target(),
                flagged,
                "{ratio} at {target}"
            );
        }
    }
}
