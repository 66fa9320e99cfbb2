//! The names of the tables' columns that their builders and readers share,
//! and the layout that locates the grid axes: the metadata key that names
//! them, and, for tables written before it existed, the columns that
//! delimit them.
//!
//! A sweep's trials table is `cell_id, replicate, seed, engine`, then one
//! column per grid axis key, then the metrics (from `rmse`, or from
//! `blocked_events` where there is no reference); its summary table is
//! `cell_id`, the axis columns, then `n`. A replay's trials table has the
//! same leading columns, then the descriptors of each log, which play the
//! part of axes.

use crate::error::{Error, Result};
use std::path::Path;

/// The columns of the trials table (one row per trial) that builders and
/// readers both name. The axis columns follow [`trials::ENGINE`]; the
/// metrics start at [`trials::RMSE`] (task models) or
/// [`trials::BLOCKED_EVENTS`].
pub mod trials {
    /// The cell's id (`u32`).
    pub const CELL_ID: &str = "cell_id";
    /// The replicate index (`u32`).
    pub const REPLICATE: &str = "replicate";
    /// The trial's seed (`u64`).
    pub const SEED: &str = "seed";
    /// The engine's name (categorical).
    pub const ENGINE: &str = "engine";
    /// The first tracking metric of a task model.
    pub const RMSE: &str = "rmse";
    /// The tracking metrics of a task model, in column order.
    pub const TRACKING: [&str; 4] = [RMSE, "rmse_late", "mae", "max_abs_err"];
    /// Events the extinction floor blocked: the first metric of every trial.
    pub const BLOCKED_EVENTS: &str = "blocked_events";
    /// Whether a task went extinct (task models).
    pub const EXTINCT: &str = "extinct";
    /// Why the trial stopped (categorical).
    pub const STOP_REASON: &str = "stop_reason";
    /// Prefix of the final counts, `final_<species>`.
    pub const FINAL_PREFIX: &str = "final_";
    /// Prefix of the per-task RMSE, `rmse_task_<i>`.
    const RMSE_TASK_PREFIX: &str = "rmse_task_";
    /// First extinction time (reference clock), task models.
    pub const T_EXTINCT: &str = "t_extinct";
    /// Events that changed the state.
    pub const EVENTS: &str = "events";
    /// Candidates discarded by thinning (Extrande).
    pub const THINNED_EVENTS: &str = "thinned_events";
    /// The trial's wall-clock seconds (a timing column: `check --exact`
    /// skips it).
    pub const WALL_S: &str = "wall_s";
    /// Prefix of the fraction of time each task spent at count 1,
    /// `frac_time_at_one_task_<i>`.
    const AT_ONE_PREFIX: &str = "frac_time_at_one_task_";

    /// The final count of species (or task) `name`.
    pub fn final_of(name: &str) -> String {
        format!("{FINAL_PREFIX}{name}")
    }
    /// The RMSE of task `i`.
    pub fn rmse_task(i: usize) -> String {
        format!("{RMSE_TASK_PREFIX}{i}")
    }
    /// The fraction of time task `i` spent at count 1.
    pub fn at_one(i: usize) -> String {
        format!("{AT_ONE_PREFIX}{i}")
    }
}

/// The columns of the timeseries table (one row per trial, output time and
/// task or species).
pub mod timeseries {
    /// Output time.
    pub const T: &str = "t";
    /// The task (categorical), task models.
    pub const TASK: &str = "task";
    /// The species (categorical), networks.
    pub const SPECIES: &str = "species";
    /// Robots in the task, or molecules of the species.
    pub const COUNT: &str = "count";
    /// `count / N` (task models).
    pub const FRACTION: &str = "fraction";
    /// The reference Y*_i(t) (task models).
    pub const YSTAR: &str = "ystar";
}

/// The columns of a block's ensemble-mean part (one row per cell and output
/// time).
pub mod mean_part {
    /// The output time's index.
    pub const K: &str = "k";
    /// Trials that recorded that time.
    pub const N: &str = "n";
    /// Prefix of the summed counts, `sum_task_<i>`.
    const SUM_PREFIX: &str = "sum_task_";

    /// The summed counts of task `i`.
    pub fn sum(i: usize) -> String {
        format!("{SUM_PREFIX}{i}")
    }
}

/// The columns of the summary table (one row per cell). The axis columns sit
/// between [`trials::CELL_ID`] and [`summary::N`].
pub mod summary {
    /// Trials in the cell.
    pub const N: &str = "n";
    /// Failed trials in the cell.
    pub const N_FAILED: &str = "n_failed";
}

/// The Parquet metadata key of the grid axes: JSON, one array of keys per
/// axis (a zip axis has several), in column order.
pub const AXES_KEY: &str = "ensemble.axes";

/// The value of [`AXES_KEY`] for `axes`.
pub fn axes_json(axes: &[Vec<String>]) -> String {
    serde_json::to_string(axes).unwrap_or_else(|_| "[]".into())
}

/// The grid axes recorded in a table's metadata (one array of keys per
/// axis), or `None` for a table written without them.
///
/// # Errors
/// An unreadable file, or a malformed [`AXES_KEY`] value.
pub fn recorded_axes(path: &Path) -> Result<Option<Vec<Vec<String>>>> {
    let kv = super::read_metadata(path)?;
    let Some((_, v)) = kv.iter().find(|(k, _)| k == AXES_KEY) else {
        return Ok(None);
    };
    serde_json::from_str(v)
        .map(Some)
        .map_err(|e| Error::table(path, format!("metadata `{AXES_KEY}`: {e}")))
}

/// The axis columns of the table at `path` whose columns are `names`: those
/// its metadata records, else those found between the delimiting columns
/// ([`inferred_trial_axes`] or [`inferred_summary_axes`]). Recorded axes
/// must all be columns of the table.
///
/// # Errors
/// As [`recorded_axes`], or a recorded axis that is not a column.
pub fn table_axes(path: &Path, names: &[String], summary: bool) -> Result<Vec<String>> {
    match recorded_axes(path)? {
        Some(groups) => {
            let keys: Vec<String> = groups.into_iter().flatten().collect();
            if let Some(k) = keys.iter().find(|k| !names.contains(k)) {
                return Err(Error::table(
                    path,
                    format!("metadata `{AXES_KEY}` names the axis `{k}`, which is not a column"),
                ));
            }
            Ok(keys)
        }
        None if summary => Ok(inferred_summary_axes(names)),
        None => Ok(inferred_trial_axes(names)),
    }
}

/// The grid axes of a trials table without [`AXES_KEY`]: the columns between
/// `engine` and the first metric (`rmse`, or `blocked_events`).
pub fn inferred_trial_axes(names: &[String]) -> Vec<String> {
    let start = names
        .iter()
        .position(|n| n == trials::ENGINE)
        .map(|p| p + 1)
        .unwrap_or(0);
    let stop = names
        .iter()
        .position(|n| n == trials::RMSE || n == trials::BLOCKED_EVENTS)
        .unwrap_or(names.len());
    names[start..stop.max(start)].to_vec()
}

/// The grid axes of a summary table without [`AXES_KEY`]: the columns
/// between `cell_id` and `n`.
pub fn inferred_summary_axes(names: &[String]) -> Vec<String> {
    let start = names
        .iter()
        .position(|n| n == trials::CELL_ID)
        .map(|p| p + 1)
        .unwrap_or(0);
    let stop = names
        .iter()
        .position(|n| n == summary::N)
        .unwrap_or(names.len());
    names[start..stop.max(start)].to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn inferred_axes_sit_between_the_delimiting_columns() {
        let t = s(&[
            "cell_id",
            "replicate",
            "seed",
            "engine",
            "a",
            "b",
            "rmse",
            "mae",
        ]);
        assert_eq!(inferred_trial_axes(&t), s(&["a", "b"]));
        let t = s(&["cell_id", "replicate", "seed", "engine", "blocked_events"]);
        assert!(inferred_trial_axes(&t).is_empty());
        let u = s(&["cell_id", "x", "n", "n_failed"]);
        assert_eq!(inferred_summary_axes(&u), s(&["x"]));
    }

    #[test]
    fn axes_round_trip_through_json() {
        let axes = vec![s(&["a"]), s(&["b", "c"])];
        let back: Vec<Vec<String>> = serde_json::from_str(&axes_json(&axes)).unwrap();
        assert_eq!(back, axes);
        assert_eq!(axes_json(&[]), "[]");
    }
}
