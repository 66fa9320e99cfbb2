//! A block's part files read back for the final tables: the parts of all
//! shards stacked in trial order, with the columns the summary folds (cells,
//! failures, metrics, extinction) and the ensemble-mean sums taken out as
//! plain vectors. The frames stay in here; the runner sees a [`PartBlock`].

use super::schema::{mean_part, trials};
use super::{f64_col, i64_col, read_parquet_here, take_rows, u64_col, StreamWriter};
use crate::engine::StopReason;
use crate::error::{Error, Result};
use polars::prelude::*;
use std::path::{Path, PathBuf};

/// The stacked parts of one block, in trial order.
pub struct PartBlock {
    frame: DataFrame,
}

/// What the summary folds from a block of trials, row by row.
pub struct TrialsView {
    /// Each row's cell id.
    pub cells: Vec<u64>,
    /// Whether each trial failed (an unknown or null `stop_reason` counts as
    /// failed).
    pub failed: Vec<bool>,
    /// The metrics, one vector per name asked for (nulls are NaN).
    pub metrics: Vec<Vec<f64>>,
    /// Whether each trial went extinct (task models; `None` otherwise).
    pub extinct: Option<Vec<bool>>,
}

/// The ensemble-mean sums of a block, row by row.
pub struct MeanView {
    /// Each row's cell id.
    pub cells: Vec<u64>,
    /// The output time's index.
    pub k: Vec<u64>,
    /// Trials that recorded that time.
    pub n: Vec<u64>,
    /// Summed counts, one vector per task.
    pub sums: Vec<Vec<i64>>,
    /// Summed squared counts, one vector per task.
    pub sq: Vec<Vec<i64>>,
}

impl PartBlock {
    /// Read the part files `paths` (one per shard) and stack them, sorted by
    /// the two key columns `keys` (trial order).
    ///
    /// # Errors
    /// A missing or malformed part (the error names it).
    pub fn load(paths: &[PathBuf], keys: [&str; 2]) -> Result<PartBlock> {
        let mut frames = Vec::with_capacity(paths.len());
        for p in paths {
            frames.push(read_parquet_here(p)?);
        }
        if frames.len() == 1 {
            return Ok(PartBlock {
                frame: frames.pop().expect("one frame"),
            });
        }
        let first = paths.first().map(PathBuf::as_path).unwrap_or(Path::new(""));
        let mut df = frames.remove(0);
        for f in &frames {
            df.vstack_mut(f).map_err(|e| Error::table(first, e))?;
        }
        let a = u64_col(&df, keys[0])?;
        let r = u64_col(&df, keys[1])?;
        let mut order: Vec<usize> = (0..df.height()).collect();
        order.sort_by_key(|&i| (a[i], r[i]));
        Ok(PartBlock {
            frame: take_rows(&df, &order)?,
        })
    }

    /// The trials columns the summary folds; `path` names the table in
    /// errors.
    ///
    /// # Errors
    /// A missing or mistyped column.
    pub fn trials_view(
        &self,
        metrics: &[String],
        task_model: bool,
        path: &Path,
    ) -> Result<TrialsView> {
        let df = &self.frame;
        let extinct = if task_model {
            let c = df
                .column(trials::EXTINCT)
                .and_then(|c| c.bool().cloned())
                .map_err(|e| Error::table(path, e))?;
            Some(c.iter().map(|v| v == Some(true)).collect())
        } else {
            None
        };
        Ok(TrialsView {
            cells: u64_col(df, trials::CELL_ID)?,
            failed: failed_rows(df, path)?,
            metrics: metrics
                .iter()
                .map(|n| f64_col(df, n))
                .collect::<Result<_>>()?,
            extinct,
        })
    }

    /// The ensemble-mean sums of `m` tasks.
    ///
    /// # Errors
    /// A missing or mistyped column.
    pub fn mean_view(&self, m: usize) -> Result<MeanView> {
        let df = &self.frame;
        Ok(MeanView {
            cells: u64_col(df, trials::CELL_ID)?,
            k: u64_col(df, mean_part::K)?,
            n: u64_col(df, mean_part::N)?,
            sums: (0..m)
                .map(|i| i64_col(df, &mean_part::sum(i)))
                .collect::<Result<_>>()?,
            sq: (0..m)
                .map(|i| i64_col(df, &mean_part::sq(i)))
                .collect::<Result<_>>()?,
        })
    }
}

impl PartBlock {
    /// The stacked frame.
    pub fn frame(&self) -> &DataFrame {
        &self.frame
    }
}

impl StreamWriter {
    /// Append a block's rows.
    ///
    /// # Errors
    /// As [`StreamWriter::write`].
    pub fn write_block(&mut self, b: &PartBlock) -> Result<()> {
        self.write(&b.frame)
    }
}

impl PartBlock {
    /// The failed trials' `stop_detail` messages, with their cell and
    /// replicate, in row order (empty without the column).
    ///
    /// # Errors
    /// A mistyped column.
    pub fn stop_details(&self, path: &Path) -> Result<Vec<(u64, u64, String)>> {
        let df = &self.frame;
        let Ok(col) = df.column(trials::STOP_DETAIL) else {
            return Ok(Vec::new());
        };
        let col = col.str().map_err(|e| Error::table(path, e))?;
        let cells = u64_col(df, trials::CELL_ID)?;
        let reps = u64_col(df, trials::REPLICATE)?;
        Ok(col
            .iter()
            .zip(cells.iter().zip(&reps))
            .filter_map(|(m, (&c, &r))| m.map(|m| (c, r, m.to_owned())))
            .collect())
    }
}

/// Failed trials in one trials part.
///
/// # Errors
/// A missing or malformed part.
pub fn failed_in_part(path: &Path) -> Result<u64> {
    let df = read_parquet_here(path)?;
    Ok(failed_rows(&df, path)?.into_iter().filter(|&f| f).count() as u64)
}

/// Per row of a trials table, whether the trial failed (an unknown or null
/// `stop_reason` counts as failed).
fn failed_rows(df: &DataFrame, path: &Path) -> Result<Vec<bool>> {
    let stop = df
        .column(trials::STOP_REASON)
        .and_then(|c| c.cast(&DataType::String))
        .map_err(|e| Error::table(path, e))?;
    let stop = stop.str().map_err(|e| Error::table(path, e))?;
    Ok(stop
        .iter()
        .map(|s| s.and_then(StopReason::parse).is_none_or(StopReason::failed))
        .collect())
}
