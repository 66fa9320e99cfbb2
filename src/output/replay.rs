//! The tables of a replay: trials (the sweep's columns with the log's
//! descriptors), timeseries, events and interactions, one row group per log,
//! and their writing with the replay's provenance.

use crate::error::{Error, Result};
use crate::output::enum_column;
use crate::output::provenance::{self, Provenance};
use crate::output::tables::{self as sweep_tables, ENGINE_NAMES};
use crate::output::{schema, write_parquet};
use crate::tank::log::TankLog;
use crate::tank::replay::{InteractionRow, Replayed};
use polars::prelude::*;
use std::path::{Path, PathBuf};

pub(crate) fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

pub(crate) fn table_err(name: &str, e: PolarsError) -> Error {
    Error::table(name, e)
}

pub(crate) fn stack(
    acc: Option<DataFrame>,
    df: DataFrame,
    what: &str,
    path: &Path,
) -> Result<DataFrame> {
    match acc {
        None => Ok(df),
        Some(mut acc) => {
            acc.vstack_mut(&df).map_err(|e| {
                Error::table(
                    what,
                    format!(
                        "{}: its table does not match the earlier logs' ({e}); replay logs with different numbers of tasks separately",
                        path.display()
                    ),
                )
            })?;
            Ok(acc)
        }
    }
}

/// The trials table: the sweep's columns (engine "tank", cell_id = the log's
/// position among the arguments) with the log's file name and facts after
/// `engine`.
pub(crate) fn trials_table(logs: &[Replayed]) -> Result<DataFrame> {
    let mut out: Option<DataFrame> = None;
    for (i, r) in logs.iter().enumerate() {
        let mut df = sweep_tables::trials_frame(&r.sweep, std::slice::from_ref(&r.row))?;
        let e = &r.log.experiment;
        let n_phys = e.agents.iter().filter(|a| a.physical).count() as u32;
        df.with_column(Column::new(schema::trials::CELL_ID.into(), [i as u32]))
            .map_err(|e| table_err("trials", e))?;
        df.with_column(enum_column(
            schema::trials::ENGINE,
            vec!["tank"],
            &ENGINE_NAMES,
        )?)
        .map_err(|e| table_err("trials", e))?;
        let d = schema::replay::DESCRIPTORS;
        let extra = [
            Column::new(d[0].into(), [file_name(&r.log.path)]),
            Column::new(d[1].into(), [e.controller.clone()]),
            Column::new(d[2].into(), [e.sensing_radius]),
            Column::new(d[3].into(), [r.log.n() as u32]),
            Column::new(d[4].into(), [n_phys]),
            Column::new(d[5].into(), [r.log.task_messages]),
            Column::new(d[6].into(), [r.log.partial.is_some()]),
        ];
        for (k, c) in extra.into_iter().enumerate() {
            df.insert_column(4 + k, c)
                .map_err(|e| table_err("trials", e))?;
        }
        out = Some(stack(out, df, "trials", &r.log.path)?);
    }
    out.ok_or_else(|| Error::invalid("replay", "no logs given"))
}

pub(crate) fn timeseries_table(logs: &[Replayed]) -> Result<DataFrame> {
    let mut out: Option<DataFrame> = None;
    for (i, r) in logs.iter().enumerate() {
        let mut df = sweep_tables::timeseries_frame(&r.sweep, std::slice::from_ref(&r.row))?;
        let h = df.height();
        df.with_column(Column::new(
            schema::trials::CELL_ID.into(),
            vec![i as u32; h],
        ))
        .map_err(|e| table_err("timeseries", e))?;
        out = Some(stack(out, df, "timeseries", &r.log.path)?);
    }
    out.ok_or_else(|| Error::invalid("replay", "no logs given"))
}

/// The events table of one log, with exactly the ground-truth columns
/// (`log_time_ns, t_s, agent, from_task, to_task, count_0 .. count_{M-1}`).
///
/// # Errors
/// Polars failures.
pub fn events_table(log: &TankLog) -> Result<DataFrame> {
    let rows = log.count_rows();
    let h = schema::events::LEADING;
    let mut cols = vec![
        Column::new(
            h[0].into(),
            rows.iter().map(|r| r.log_time_ns).collect::<Vec<u64>>(),
        ),
        Column::new(
            h[1].into(),
            rows.iter().map(|r| r.t_s).collect::<Vec<f64>>(),
        ),
        Column::new(
            h[2].into(),
            rows.iter()
                .map(|r| r.agent.clone())
                .collect::<Vec<Option<String>>>(),
        ),
        Column::new(
            h[3].into(),
            rows.iter()
                .map(|r| r.from.map(|v| v as u32))
                .collect::<Vec<Option<u32>>>(),
        ),
        Column::new(
            h[4].into(),
            rows.iter()
                .map(|r| r.to.map(|v| v as u32))
                .collect::<Vec<Option<u32>>>(),
        ),
    ];
    for i in 0..log.m() {
        cols.push(Column::new(
            schema::events::count(i).into(),
            rows.iter().map(|r| r.counts[i]).collect::<Vec<i64>>(),
        ));
    }
    DataFrame::new_infer_height(cols).map_err(|e| table_err("events", e))
}

pub(crate) fn interactions_table(logs: &[Replayed]) -> Result<DataFrame> {
    let mut cell = Vec::new();
    let mut name = Vec::new();
    let mut rows: Vec<&InteractionRow> = Vec::new();
    for (i, r) in logs.iter().enumerate() {
        for x in &r.interactions {
            cell.push(i as u32);
            name.push(file_name(&r.log.path));
            rows.push(x);
        }
    }
    let n = schema::interactions::ALL;
    let mut cols = vec![
        Column::new(n[0].into(), cell),
        Column::new(n[1].into(), name),
    ];
    cols.extend(sweep_tables::interaction_row_columns(&rows));
    DataFrame::new_infer_height(cols).map_err(|e| table_err("interactions", e))
}

/// The column names of a frame.
pub(crate) fn names_of(df: &DataFrame) -> Vec<String> {
    df.get_column_names()
        .iter()
        .map(|s| s.to_string())
        .collect()
}

/// Write a replay's tables under `out` (trials, timeseries, interactions and,
/// with `events`, the events of each log), each with the provenance's
/// metadata. Returns the files written and the provenance.
///
/// # Errors
/// Polars or I/O failures; two logs whose events files would collide
/// (`--events`).
pub(crate) fn write_tables(
    logs: &[Replayed],
    out: &Path,
    sets: &[String],
    events: bool,
) -> Result<(Vec<PathBuf>, Provenance)> {
    let trials = trials_table(logs)?;
    let timeseries = timeseries_table(logs)?;
    let interactions = interactions_table(logs)?;
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let provenance = Provenance {
        kind: provenance::Kind::Replay,
        engine: "tank".into(),
        specs: logs
            .iter()
            .map(|r| provenance::SpecSource {
                origin: file_name(&r.log.path),
                text: r.spec_text.clone(),
                sha256: String::new(),
            })
            .collect(),
        sets: sets.to_vec(),
        seed: None,
        replicates: None,
        // The log's descriptors (and any grid axes of its spec): the columns
        // between `engine` and the metrics.
        axes: schema::inferred_trial_axes(&names_of(&trials))
            .into_iter()
            .map(|a| vec![a])
            .collect(),
        references: Vec::new(),
    };
    // Each log's events file is named by its stem: two logs sharing one are
    // refused before anything is written (the folder would be left with
    // this replay's tables beside an earlier replay's manifest).
    let mut stems = Vec::new();
    if events && logs.len() > 1 {
        let mut seen = std::collections::BTreeSet::new();
        for r in logs {
            let stem = r
                .log
                .path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            if !seen.insert(stem.clone()) {
                return Err(Error::invalid(
                    "--events",
                    format!(
                        "two logs share the file stem `{stem}`; their events files would collide"
                    ),
                ));
            }
            stems.push(stem);
        }
    }
    let meta = provenance.table_meta();
    let mut files = Vec::new();
    let mut put = |name: &str, mut df: DataFrame| -> Result<()> {
        let p = out.join(name);
        write_parquet(&p, &mut df, Some(&meta))?;
        files.push(p);
        Ok(())
    };
    put(schema::files::TRIALS, trials)?;
    put(schema::files::TIMESERIES, timeseries)?;
    put(schema::files::INTERACTIONS, interactions)?;
    // An earlier replay's events into this folder would sit beside these
    // tables as if they were theirs: the replay overwrites its tables, and
    // the events are among them.
    clear_events(out)?;
    if events {
        if let [one] = logs {
            put(schema::files::EVENTS, events_table(&one.log)?)?;
        } else {
            let dir = out.join("events");
            std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
            for (r, stem) in logs.iter().zip(&stems) {
                put(&format!("events/{stem}.parquet"), events_table(&r.log)?)?;
            }
        }
    }
    Ok((files, provenance))
}

/// Remove `events.parquet` and the `.parquet` files of `events/` in `out`
/// (the folder itself if it is left empty).
fn clear_events(out: &Path) -> Result<()> {
    let one = out.join(schema::files::EVENTS);
    if one.is_file() {
        std::fs::remove_file(&one).map_err(|e| Error::io(&one, e))?;
    }
    let dir = out.join("events");
    if dir.is_dir() {
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let p = entry.map_err(|e| Error::io(&dir, e))?.path();
            if p.extension().is_some_and(|x| x == "parquet") && p.is_file() {
                std::fs::remove_file(&p).map_err(|e| Error::io(&p, e))?;
            }
        }
        // Whatever else is there stays, and so does the folder then.
        let _ = std::fs::remove_dir(&dir);
    }
    Ok(())
}
