//! References from data (MODEL.md §12.1): a table of task fractions read
//! from a CSV or Parquet file, or one formula per task sampled onto a table;
//! both become [`Knots`]. Every row is checked before use, and an error names
//! the file (or formula), the row and the column.

use crate::error::{Error, Result};
use crate::model::ode::{Interp, Knots, Trajectory};
use crate::model::Model;
use crate::spec::{Extrapolate, Interpolation, ReferenceKind, ReferenceSpec};
use crate::sweep::sha256_hex;
use std::path::{Path, PathBuf};

/// Tolerance on a table row's sum before it is renormalised.
pub const ROW_SUM_TOL: f64 = 1e-6;
/// At most this many knots (rows, or samples of the formulas).
pub const MAX_KNOTS: usize = 10_000_000;

/// What a reference given as data is, for the tables' metadata and the
/// manifest, and for the run key (a changed file is a different run).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReferenceInfo {
    /// `table` or `expression`.
    pub kind: &'static str,
    /// The file as the spec names it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub path: Option<String>,
    /// SHA-256 of the file's bytes (hex).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
    /// The formulas (expression kind).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub formulas: Option<Vec<String>>,
    /// `linear` or `step`.
    pub interpolation: &'static str,
    /// Number of knots.
    pub knots: usize,
    /// First knot time (reference clock).
    pub t_first: f64,
    /// Last knot time (reference clock).
    pub t_last: f64,
}

/// The reference of a `table` or `expression` spec, on `[0, t_end]`; `None`
/// for the replicator kinds (the plan integrates those).
///
/// # Errors
/// Keys that do not apply to the kind, an unreadable file, a bad row, a
/// formula that does not parse or evaluates to a negative value.
pub fn load(
    spec: &ReferenceSpec,
    base_dir: Option<&Path>,
    model: &Model,
    t_end: f64,
    dt_out: f64,
) -> Result<Option<(Trajectory, ReferenceInfo)>> {
    check_keys(spec)?;
    match spec.kind {
        ReferenceKind::Replicator | ReferenceKind::PairwiseMeanField => Ok(None),
        ReferenceKind::Table => load_table(spec, base_dir, model, t_end).map(Some),
        ReferenceKind::Expression => load_expression(spec, model, t_end, dt_out).map(Some),
    }
}

/// Keys given for a kind they do not apply to.
fn check_keys(spec: &ReferenceSpec) -> Result<()> {
    let table_keys = [
        ("path", spec.path.is_some()),
        ("time_column", spec.time_column.is_some()),
        ("time_scale", spec.time_scale.is_some()),
        ("interpolation", spec.interpolation.is_some()),
        ("extrapolate", spec.extrapolate.is_some()),
    ];
    let expr_keys = [
        ("formulas", spec.formulas.is_some()),
        ("dt_sample", spec.dt_sample.is_some()),
    ];
    let ok: &[(&str, bool)] = match spec.kind {
        ReferenceKind::Replicator | ReferenceKind::PairwiseMeanField => &[],
        ReferenceKind::Table => &table_keys,
        ReferenceKind::Expression => &expr_keys,
    };
    let all = table_keys.iter().chain(&expr_keys);
    for &(key, given) in all {
        if given && !ok.iter().any(|(k, _)| *k == key) {
            let for_kind = if table_keys.iter().any(|(k, _)| *k == key) {
                "table"
            } else {
                "expression"
            };
            return Err(Error::invalid(
                format!("reference.{key}"),
                format!(
                    "applies to kind = \"{for_kind}\", not to kind = \"{}\"",
                    spec.kind.as_str()
                ),
            ));
        }
    }
    match spec.kind {
        ReferenceKind::Table if spec.path.is_none() => Err(Error::invalid(
            "reference.path",
            "kind = \"table\" needs the file: path = \"data/schedule.csv\"",
        )),
        ReferenceKind::Expression if spec.formulas.is_none() => Err(Error::invalid(
            "reference.formulas",
            "kind = \"expression\" needs one formula in t per task",
        )),
        _ => Ok(()),
    }
}

/// A table's columns, as read from the file.
struct Columns {
    names: Vec<String>,
    /// Per column, per row; `None` for a missing or non-numeric cell, with
    /// its text.
    values: Vec<Vec<std::result::Result<f64, String>>>,
}

fn load_table(
    spec: &ReferenceSpec,
    base_dir: Option<&Path>,
    model: &Model,
    t_end: f64,
) -> Result<(Trajectory, ReferenceInfo)> {
    let given = spec.path.clone().unwrap_or_default();
    let path: PathBuf = match base_dir {
        Some(d) if Path::new(&given).is_relative() => d.join(&given),
        _ => PathBuf::from(&given),
    };
    let shown = path.display().to_string();
    let bad = |msg: String| Error::invalid("reference.path", format!("`{shown}`: {msg}"));
    let bytes = std::fs::read(&path).map_err(|e| bad(format!("cannot be read ({e})")))?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let cols = match ext.as_str() {
        "csv" => read_csv(&bytes).map_err(bad)?,
        "parquet" => read_parquet(&bytes).map_err(bad)?,
        _ => {
            return Err(bad(
                "is neither .csv nor .parquet (the reference table formats)".into(),
            ))
        }
    };
    // A name given twice would be read from its first column alone.
    for (q, name) in cols.names.iter().enumerate() {
        if cols.names[..q].contains(name) {
            return Err(bad(format!(
                "the column `{name}` appears twice (columns: {})",
                cols.names.join(", ")
            )));
        }
    }
    let time_name = spec.time_column.clone().unwrap_or_else(|| "t".into());
    let col_of = |name: &str| cols.names.iter().position(|c| c == name);
    let tc = col_of(&time_name).ok_or_else(|| {
        bad(format!(
            "no time column `{time_name}` (columns: {}); set reference.time_column",
            cols.names.join(", ")
        ))
    })?;
    let m = model.m;
    let mut task_cols = Vec::with_capacity(m);
    for i in 0..m {
        // The task's name, its index, or `y_<index>` (as `ensemble ode`
        // writes): exactly one of them.
        let mut names = vec![model.tasks[i].clone(), i.to_string(), format!("y_{i}")];
        names.dedup();
        let found: Vec<(usize, &String)> = names
            .iter()
            .filter_map(|n| col_of(n).map(|c| (c, n)))
            .collect();
        match found.as_slice() {
            [(c, _)] => task_cols.push(*c),
            [] => {
                return Err(bad(format!(
                    "no column for task {i} (named `{}`; columns: {})",
                    names.join("`, `"),
                    cols.names.join(", ")
                )))
            }
            [(_, a), (_, b), ..] => {
                return Err(bad(format!("task {i} has two columns, `{a}` and `{b}`")))
            }
        }
    }
    let scale = spec.time_scale.unwrap_or(1.0);
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::invalid(
            "reference.time_scale",
            format!("must be positive and finite, got {scale}"),
        ));
    }
    let rows = cols.values[tc].len();
    if rows == 0 {
        return Err(bad("has no rows".into()));
    }
    if rows > MAX_KNOTS {
        return Err(bad(format!("has {rows} rows; at most {MAX_KNOTS}")));
    }
    let cell = |c: usize, r: usize| -> std::result::Result<f64, Error> {
        match &cols.values[c][r] {
            Ok(v) => Ok(*v),
            Err(text) => Err(bad(format!(
                "row {}, column `{}`: `{text}` is not a number",
                r + 1,
                cols.names[c]
            ))),
        }
    };
    let mut times = Vec::with_capacity(rows);
    let mut y = Vec::with_capacity(rows * m);
    for r in 0..rows {
        let raw = cell(tc, r)?;
        let t = raw * scale;
        if !t.is_finite() {
            return Err(bad(format!(
                "row {}, column `{time_name}`: time {raw} is not finite",
                r + 1
            )));
        }
        if let Some(&prev) = times.last() {
            if !(t > prev) {
                return Err(bad(format!(
                    "row {}, column `{time_name}`: time {raw} is not after the previous row's (times must increase strictly)",
                    r + 1
                )));
            }
        }
        times.push(t);
        let mut sum = 0.0;
        for (i, &c) in task_cols.iter().enumerate() {
            let v = cell(c, r)?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(format!(
                    "row {}, column `{}` (task {i}): {v} is not a fraction (finite and >= 0)",
                    r + 1,
                    cols.names[c]
                )));
            }
            sum += v;
            y.push(v);
        }
        if !((sum - 1.0).abs() <= ROW_SUM_TOL) {
            return Err(bad(format!(
                "row {}: the task columns sum to {sum}, not 1 (within {ROW_SUM_TOL:e})",
                r + 1
            )));
        }
        for v in &mut y[r * m..] {
            *v /= sum;
        }
    }
    let extrapolate = spec.extrapolate.unwrap_or_default();
    if extrapolate == Extrapolate::Error {
        let (first, last) = (times[0], times[rows - 1]);
        let tol = 1e-9 * t_end;
        if first > tol {
            return Err(bad(format!(
                "starts at t = {first} (reference clock, after time_scale), after 0; add a row at 0 or set reference.extrapolate = \"hold\""
            )));
        }
        if last < t_end - tol {
            return Err(bad(format!(
                "ends at t = {last} (reference clock, after time_scale), before t_end = {t_end}; extend it or set reference.extrapolate = \"hold\""
            )));
        }
    }
    let interp = spec.interpolation.unwrap_or_default();
    let info = ReferenceInfo {
        kind: "table",
        path: Some(given),
        sha256: Some(sha256_hex(&bytes)),
        formulas: None,
        interpolation: interp_name(interp),
        knots: rows,
        t_first: times[0],
        t_last: times[rows - 1],
    };
    let kn = Knots::new(m, times, y, interp_of(interp));
    Ok((Trajectory::from_knots(kn), info))
}

fn interp_of(i: Interpolation) -> Interp {
    match i {
        Interpolation::Linear => Interp::Linear,
        Interpolation::Step => Interp::Step,
    }
}

fn interp_name(i: Interpolation) -> &'static str {
    match i {
        Interpolation::Linear => "linear",
        Interpolation::Step => "step",
    }
}

/// A CSV file with a header row; cells parse as f64.
fn read_csv(bytes: &[u8]) -> std::result::Result<Columns, String> {
    let mut rd = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(bytes);
    let names: Vec<String> = rd
        .headers()
        .map_err(|e| format!("not a CSV file with a header row ({e})"))?
        .iter()
        .map(|h| h.to_string())
        .collect();
    if names.is_empty() {
        return Err("has no columns (a header row names the time and task columns)".into());
    }
    let mut values: Vec<Vec<std::result::Result<f64, String>>> = vec![Vec::new(); names.len()];
    for (r, rec) in rd.records().enumerate() {
        let rec = rec.map_err(|e| format!("row {}: {e}", r + 1))?;
        if rec.len() != names.len() {
            return Err(format!(
                "row {} has {} fields, the header {}",
                r + 1,
                rec.len(),
                names.len()
            ));
        }
        for (c, f) in rec.iter().enumerate() {
            values[c].push(f.parse::<f64>().map_err(|_| f.to_string()));
        }
        if values[0].len() > MAX_KNOTS {
            return Err(format!("more than {MAX_KNOTS} rows"));
        }
    }
    Ok(Columns { names, values })
}

/// A Parquet file; numeric columns are read as f64 (nulls and other types
/// are reported per cell).
fn read_parquet(bytes: &[u8]) -> std::result::Result<Columns, String> {
    use polars::prelude::*;
    let unreadable = |e: PolarsError| format!("not a readable Parquet file ({e})");
    let mut reader = ParquetReader::new(std::io::Cursor::new(bytes));
    let schema = reader.schema().map_err(unreadable)?;
    let rows = reader.num_rows().map_err(unreadable)?;
    // Only plain integer and float columns are read: a column of another
    // type (a decimal, a date, a struct) is one of the "other columns" the
    // reference ignores, or, if a task's or the time's, an error naming it
    // (reading it could fail or need a feature this build leaves out).
    let numeric = |t: &ArrowDataType| {
        use ArrowDataType as A;
        matches!(
            t,
            A::Int8
                | A::Int16
                | A::Int32
                | A::Int64
                | A::UInt8
                | A::UInt16
                | A::UInt32
                | A::UInt64
                | A::Float32
                | A::Float64
        )
    };
    let keep: Vec<usize> = schema
        .iter()
        .enumerate()
        .filter(|(_, (_, f))| numeric(&f.dtype))
        .map(|(q, _)| q)
        .collect();
    let df = if keep.is_empty() {
        DataFrame::empty()
    } else {
        reader
            .with_projection(Some(keep))
            .finish()
            .map_err(unreadable)?
    };
    let mut names = Vec::new();
    let mut values = Vec::new();
    for (name, field) in schema.iter() {
        names.push(name.to_string());
        let col = df
            .column(name.as_str())
            .ok()
            .filter(|_| numeric(&field.dtype));
        let vals: Vec<std::result::Result<f64, String>> =
            match col.map(|c| c.cast(&DataType::Float64)) {
                Some(Ok(f)) => f
                    .f64()
                    .map_err(|e| e.to_string())?
                    .iter()
                    .map(|v| v.ok_or_else(|| "null".to_string()))
                    .collect(),
                _ => (0..rows)
                    .map(|_| Err(format!("a value of type {:?}", field.dtype)))
                    .collect(),
            };
        values.push(vals);
    }
    Ok(Columns { names, values })
}

/// Formulas in t, sampled at `dt_sample` on `[0, t_end]` (the last sample at
/// `t_end`), each row normalised, as a linear table.
fn load_expression(
    spec: &ReferenceSpec,
    model: &Model,
    t_end: f64,
    dt_out: f64,
) -> Result<(Trajectory, ReferenceInfo)> {
    use exmex::Express;
    let m = model.m;
    let formulas = spec.formulas.clone().unwrap_or_default();
    if formulas.len() != m {
        return Err(Error::invalid(
            "reference.formulas",
            format!(
                "has {} formulas but the model has {m} tasks",
                formulas.len()
            ),
        ));
    }
    let dt = spec.dt_sample.unwrap_or(dt_out / 10.0);
    if !(dt.is_finite() && dt > 0.0) {
        return Err(Error::invalid(
            "reference.dt_sample",
            format!("must be positive and finite, got {dt}"),
        ));
    }
    let steps = (t_end / dt - 1e-9).ceil();
    if !(steps < MAX_KNOTS as f64) {
        return Err(Error::invalid(
            "reference.dt_sample",
            format!("{dt} gives more than {MAX_KNOTS} samples of [0, t_end = {t_end}]"),
        ));
    }
    let steps = (steps as usize).max(1);
    let mut exprs = Vec::with_capacity(m);
    for (i, f) in formulas.iter().enumerate() {
        let topic = format!("reference.formulas[{i}]");
        let e = crate::model::law::parse_formula(f, &topic)?;
        let mut slots = Vec::new();
        for v in e.var_names() {
            match v.as_str() {
                "t" => slots.push(Var::T),
                "pi" => slots.push(Var::Pi),
                other => {
                    return Err(Error::invalid(
                        &topic,
                        format!("`{f}`: unknown variable `{other}` (a formula may use t and pi, and the constants PI, E)"),
                    ))
                }
            }
        }
        exprs.push((e, slots));
    }
    let mut times = Vec::with_capacity(steps + 1);
    let mut y = Vec::with_capacity((steps + 1) * m);
    let mut args = Vec::new();
    for k in 0..=steps {
        let t = if k == steps { t_end } else { k as f64 * dt };
        let mut sum = 0.0;
        for (i, (e, slots)) in exprs.iter().enumerate() {
            args.clear();
            args.extend(slots.iter().map(|s| match s {
                Var::T => t,
                Var::Pi => std::f64::consts::PI,
            }));
            let v = e.eval(&args).map_err(|err| {
                Error::invalid(
                    format!("reference.formulas[{i}]"),
                    format!("`{}` at t = {t}: {err}", formulas[i]),
                )
            })?;
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(
                    format!("reference.formulas[{i}]"),
                    format!(
                        "`{}` is {v} at t = {t}: a task's share must be finite and >= 0",
                        formulas[i]
                    ),
                ));
            }
            sum += v;
            y.push(v);
        }
        if !(sum > 0.0) {
            return Err(Error::invalid(
                "reference.formulas",
                format!("every formula is 0 at t = {t}: the shares cannot be normalised"),
            ));
        }
        for v in &mut y[k * m..] {
            *v /= sum;
        }
        times.push(t);
    }
    let info = ReferenceInfo {
        kind: "expression",
        path: None,
        sha256: None,
        formulas: Some(formulas),
        interpolation: "linear",
        knots: times.len(),
        t_first: 0.0,
        t_last: t_end,
    };
    let kn = Knots::new(m, times, y, Interp::Linear);
    Ok((Trajectory::from_knots(kn), info))
}

#[derive(Debug, Clone, Copy)]
enum Var {
    T,
    Pi,
}
