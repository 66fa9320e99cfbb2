//! The layout of the tables that locates their grid axes: the metadata key
//! that names them, and, for tables written before it existed, the columns
//! that delimit them.
//!
//! A sweep's trials table is `cell_id, replicate, seed, engine`, then one
//! column per grid axis key, then the metrics (from `rmse`, or from
//! `blocked_events` where there is no reference); its summary table is
//! `cell_id`, the axis columns, then `n`. A replay's trials table has the
//! same leading columns, then the descriptors of each log, which play the
//! part of axes.

use crate::error::{Error, Result};
use std::path::Path;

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
        .position(|n| n == "engine")
        .map(|p| p + 1)
        .unwrap_or(0);
    let stop = names
        .iter()
        .position(|n| n == "rmse" || n == "blocked_events")
        .unwrap_or(names.len());
    names[start..stop.max(start)].to_vec()
}

/// The grid axes of a summary table without [`AXES_KEY`]: the columns
/// between `cell_id` and `n`.
pub fn inferred_summary_axes(names: &[String]) -> Vec<String> {
    let start = names
        .iter()
        .position(|n| n == "cell_id")
        .map(|p| p + 1)
        .unwrap_or(0);
    let stop = names.iter().position(|n| n == "n").unwrap_or(names.len());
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
