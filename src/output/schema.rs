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
    /// What stopped a failed trial, in words (sweeps with a formula law
    /// only; null for the trials that finished).
    pub const STOP_DETAIL: &str = "stop_detail";
    /// Prefix of the final counts, `final_<species>`.
    pub const FINAL_PREFIX: &str = "final_";
    /// Prefix of the per-task RMSE, `rmse_task_<i>`.
    const RMSE_TASK_PREFIX: &str = "rmse_task_";
    /// First extinction time (reference clock), task models.
    pub const T_EXTINCT: &str = "t_extinct";
    /// Events fired (selected and not discarded by the floor).
    pub const EVENTS: &str = "events";
    /// Task switches per robot per unit of reference time (task models,
    /// trials that reached t_end).
    pub const SWITCH_RATE: &str = "switch_rate";
    /// Candidates discarded by thinning (Extrande).
    pub const THINNED_EVENTS: &str = "thinned_events";
    /// The trial's wall-clock seconds (a timing column: `check --exact`
    /// skips it).
    pub const WALL_S: &str = "wall_s";
    /// Prefix of the fraction of time each task spent at count 1,
    /// `frac_time_at_one_task_<i>`.
    const AT_ONE_PREFIX: &str = "frac_time_at_one_task_";
    /// The busy fraction of the team (busy robots over N, every task)
    /// averaged over the trial's recorded output times (sweeps with dwell
    /// times, MODEL.md §14.1).
    pub const BUSY_MEAN: &str = "busy_mean";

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
    /// Busy robots of the task (sweeps with dwell times, MODEL.md §14.1).
    pub const BUSY: &str = "busy";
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

    /// The summed squared counts of task `i` (saturating at `i64::MAX`).
    pub fn sq(i: usize) -> String {
        format!("sq_task_{i}")
    }
}

/// The columns of the summary table (one row per cell). The axis columns sit
/// between [`trials::CELL_ID`] and [`summary::N`]; then come five
/// statistics of every trial metric ([`summary::STATS`]), and for task
/// models the extinction probability, RMSE quantiles and the RMSE of the
/// ensemble mean.
pub mod summary {
    /// Trials in the cell.
    pub const N: &str = "n";
    /// Failed trials in the cell.
    pub const N_FAILED: &str = "n_failed";
    /// The suffixes of the statistics of each trial metric, in column order:
    /// mean, standard deviation, standard error and the Student-t 95%
    /// interval of the mean.
    pub const STATS: [&str; 5] = ["_mean", "_sd", "_se", "_ci95_lo", "_ci95_hi"];
    /// The fraction of trials in which a task went extinct.
    pub const P_EXTINCT: &str = "p_extinct";
    /// Micro: the largest partner density times `pi r^2` over the task
    /// pairs a channel moves (the well-mixedness diagnostic).
    pub const MIXING_DENSITY: &str = "mixing_density_max";
    /// Micro: the smallest realised / target ratio over those task pairs.
    pub const RATIO_MIN: &str = "realised_over_target_min";
    /// Micro: the largest realised / target ratio.
    pub const RATIO_MAX: &str = "realised_over_target_max";
    /// Micro: the arena's crossing time over the horizon.
    pub const CROSSING: &str = "crossing_over_horizon";
    /// Micro: whether the cell is inside the regime where micro follows the
    /// SSA.
    pub const WELL_MIXED: &str = "well_mixed";
    /// Micro with `ssa_peer`: the largest |mean count difference| / SE
    /// against the pairwise SSA, its largest |difference| of the mean
    /// fractions, the reference time of the largest |z|, and the SSA's
    /// trials.
    pub const PEER: [&str; 4] = [
        "ssa_peer_max_abs_z",
        "ssa_peer_max_abs_diff",
        "ssa_peer_t_max",
        "ssa_peer_n",
    ];
    /// The Wilson 95% interval of [`P_EXTINCT`].
    pub const P_EXTINCT_CI: [&str; 2] = ["p_extinct_ci95_lo", "p_extinct_ci95_hi"];
    /// The RMSE quantiles, with their probabilities.
    pub const RMSE_QUANTILES: [(f64, &str); 5] = [
        (0.05, "rmse_q05"),
        (0.25, "rmse_q25"),
        (0.5, "rmse_q50"),
        (0.75, "rmse_q75"),
        (0.95, "rmse_q95"),
    ];
    /// The RMSE of the ensemble-mean fraction against the reference.
    pub const RMSE_OF_MEAN: &str = "rmse_of_mean";

    /// The column of statistic `suffix` (one of [`STATS`]) of `metric`.
    pub fn stat(metric: &str, suffix: &str) -> String {
        format!("{metric}{suffix}")
    }
    /// The trial metric whose statistic `column` is, if it is one.
    pub fn metric_of(column: &str) -> Option<&str> {
        STATS.iter().find_map(|s| column.strip_suffix(s))
    }
}

/// The descriptor columns a replay's trials table has after
/// [`trials::ENGINE`], in order; they play the part of axes.
pub mod replay {
    /// The log's file name.
    pub const LOG: &str = "log";
    /// The descriptors, in column order.
    pub const DESCRIPTORS: [&str; 7] = [
        LOG,
        "controller",
        "sensing_radius_m",
        "n_agents",
        "n_physical",
        "task_messages",
        "partial",
    ];
}

/// The columns of a replay's events table (one row per task message), the
/// ground-truth columns of the fixtures.
pub mod events {
    /// The leading columns, in order; the counts follow.
    pub const LEADING: [&str; 5] = ["log_time_ns", "t_s", "agent", "from_task", "to_task"];

    /// The count of task `i` after the event.
    pub fn count(i: usize) -> String {
        format!("count_{i}")
    }
}

/// The columns of a replay's interactions table (one row per log, radius
/// and ordered task pair), in order.
pub mod interactions {
    /// The columns of one [`InteractionRow`](crate::interactions::InteractionRow),
    /// shared with the micro sweep's table.
    pub const ROW: [&str; 12] = [
        "radius_m",
        "from_task",
        "to_task",
        "switches",
        "exposure_pair_s",
        "rate_per_pair_per_s",
        "rate_per_pair_se",
        "rate_ode_per_s",
        "encounters",
        "contact_pair_s",
        "switches_in_contact",
        "rate_in_contact_per_s",
    ];
    /// Every column, in order.
    pub const ALL: [&str; 14] = [
        super::trials::CELL_ID,
        super::replay::LOG,
        ROW[0],
        ROW[1],
        ROW[2],
        ROW[3],
        ROW[4],
        ROW[5],
        ROW[6],
        ROW[7],
        ROW[8],
        ROW[9],
        ROW[10],
        ROW[11],
    ];
}

/// The columns of a micro sweep's interactions table (one row per trial and
/// ordered task pair that a channel moves), in order: replay's columns
/// (without `log`), then the well-mixed model's target.
pub mod micro_interactions {
    use super::interactions::ROW;

    /// Switches the pairwise SSA expects over the trial's states.
    pub const TARGET_SWITCHES: &str = "target_switches";
    /// `target_switches / exposure_pair_s`.
    pub const TARGET_RATE: &str = "target_rate_per_pair";
    /// `switches / target_switches`.
    pub const RATIO: &str = "realised_over_target";
    /// Its Poisson standard error, `sqrt(switches) / target_switches`.
    pub const RATIO_SE: &str = "realised_over_target_se";
    /// Mean partner density times `pi r^2`.
    pub const DENSITY: &str = "partner_density_pi_r2";
    /// Every column, in order.
    pub const ALL: [&str; 19] = [
        super::trials::CELL_ID,
        super::trials::REPLICATE,
        ROW[0],
        ROW[1],
        ROW[2],
        ROW[3],
        ROW[4],
        ROW[5],
        ROW[6],
        ROW[7],
        ROW[8],
        ROW[9],
        ROW[10],
        ROW[11],
        TARGET_SWITCHES,
        TARGET_RATE,
        RATIO,
        RATIO_SE,
        DENSITY,
    ];
}

/// The file names of the tables in a results folder.
pub mod files {
    /// One row per trial.
    pub const TRIALS: &str = "trials.parquet";
    /// One row per cell.
    pub const SUMMARY: &str = "summary.parquet";
    /// One row per trial, output time and task (with `--timeseries`).
    pub const TIMESERIES: &str = "timeseries.parquet";
    /// The linear noise approximation of every cell (`lna = true`).
    pub const LNA: &str = "lna.parquet";
    /// Realised rates per task pair (a replay's logs, a micro sweep's trials).
    pub const INTERACTIONS: &str = "interactions.parquet";
    /// A replay's task messages (one log).
    pub const EVENTS: &str = "events.parquet";
    /// Every table, in the order `check --exact` compares them.
    pub const ALL: [&str; 6] = [TRIALS, SUMMARY, TIMESERIES, INTERACTIONS, EVENTS, LNA];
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
    fn summary_statistics_name_their_metric() {
        for suffix in summary::STATS {
            let c = summary::stat("rmse_late", suffix);
            assert_eq!(summary::metric_of(&c), Some("rmse_late"), "{c}");
        }
        assert_eq!(summary::metric_of("p_extinct"), None);
        assert_eq!(summary::metric_of("rmse_q05"), None);
        // A metric whose name ends like a statistic keeps that ending.
        assert_eq!(summary::metric_of("x_se_mean"), Some("x_se"));
    }

    #[test]
    fn axes_round_trip_through_json() {
        let axes = vec![s(&["a"]), s(&["b", "c"])];
        let back: Vec<Vec<String>> = serde_json::from_str(&axes_json(&axes)).unwrap();
        assert_eq!(back, axes);
        assert_eq!(axes_json(&[]), "[]");
    }
}
