//! Reading what a sweep (or a tank replay) left in its folder: the manifest,
//! the tables with their required columns, one cell's trajectories, and the
//! grid axes of the trials table.

use crate::error::{Error, Result};
use crate::output::{f64_col, u64_col};
use polars::prelude::*;
use std::fs::File;
use std::path::{Path, PathBuf};

/// A sweep's (or replay's) output folder.
#[derive(Debug, Clone)]
pub struct RunDir {
    /// The folder.
    pub dir: PathBuf,
    /// The sweep name (from manifest.json, else the folder name).
    pub name: String,
    /// manifest.json, when there is one.
    pub manifest: Option<serde_json::Value>,
}

impl RunDir {
    /// The legend label of Y*(t) of `cell`: `reference Y*(t)` and what it
    /// is (the replicator, the pairwise mean field, the table file or
    /// `formulas`), from the manifest's spec and `--set` overrides, or from
    /// the trials table's `reference` column where it is a grid axis.
    pub fn reference_label(&self, cell: u32) -> String {
        let base = "reference Y*(t)";
        let data = self
            .manifest
            .as_ref()
            .and_then(|m| m.get("reference"))
            .and_then(|r| r.as_array());
        if let Some([r]) = data.map(|r| r.as_slice()) {
            match (
                r.get("kind").and_then(|k| k.as_str()),
                r.get("path").and_then(|p| p.as_str()),
            ) {
                (Some("table"), Some(p)) => return format!("{base}, table {p}"),
                (Some("expression"), _) => return format!("{base}, formulas"),
                _ => {}
            }
        }
        let kind = self.cell_reference_kind(cell).or_else(|| {
            let table = self.effective_spec()?;
            match table.get("reference") {
                None => Some("replicator".to_string()),
                Some(toml::Value::String(k)) => Some(k.clone()),
                Some(toml::Value::Table(t)) => Some(
                    t.get("kind")
                        .and_then(|k| k.as_str())
                        .unwrap_or("replicator")
                        .to_string(),
                ),
                Some(_) => None,
            }
        });
        match kind.as_deref() {
            Some("replicator") => format!("{base}: replicator of K"),
            Some("pairwise_mean_field") => format!("{base}: pairwise mean field (K - K^T)"),
            _ => base.to_string(),
        }
    }

    /// A cell's `reference` where it is a grid axis (a column of the trials
    /// table).
    fn cell_reference_kind(&self, cell: u32) -> Option<String> {
        let path = self.dir.join("trials.parquet");
        let df = read_columns(&path, &["cell_id", "reference"], &[]).ok()?;
        let ids = col_u64(&df, "cell_id", &path).ok()?;
        let q = ids.iter().position(|&c| c == u64::from(cell))?;
        let col = df.column("reference").ok()?.cast(&DataType::String).ok()?;
        col.str().ok()?.get(q).map(str::to_string)
    }

    /// The manifest's spec with its `--set` overrides applied.
    fn effective_spec(&self) -> Option<toml::Table> {
        let m = self.manifest.as_ref()?;
        let mut table = crate::spec::parse_table(m.get("spec")?.as_str()?, "manifest").ok()?;
        for s in m.get("sets")?.as_array()? {
            let (k, v) = crate::spec::parse_set(s.as_str()?).ok()?;
            crate::spec::set_dotted(&mut table, &k, v).ok()?;
        }
        Some(table)
    }

    /// The extinction floor every trial ran with, from the manifest's spec and
    /// `--set` overrides: `None` when it is "off", varies over the grid, or the
    /// folder has no spec (a replay).
    pub fn floor(&self) -> Option<String> {
        let table = self.effective_spec()?;
        if table.get("network").is_some() {
            return None;
        }
        let varies = table
            .get("grid")
            .and_then(|g| g.as_table())
            .is_some_and(|g| {
                g.keys().any(|k| k.contains("floor"))
                    || g.get("ssa").is_some_and(|s| s.get("floor").is_some())
            });
        if varies {
            return None;
        }
        let of = |t: &str| {
            table
                .get(t)
                .and_then(|s| s.get("floor"))
                .and_then(|f| f.as_str())
        };
        let micro = table.get("engine").and_then(|e| e.as_str()) == Some("micro");
        let floor = micro
            .then(|| of("micro"))
            .flatten()
            .or_else(|| of("ssa"))
            .unwrap_or("reject");
        (floor != "off").then(|| floor.to_string())
    }

    /// Open a folder.
    ///
    /// # Errors
    /// The folder does not exist, or its manifest.json is malformed.
    pub fn open(dir: &Path) -> Result<RunDir> {
        if !dir.is_dir() {
            return Err(Error::table(
                dir,
                "no such folder (expected the output folder of `ensemble sweep`, `simulate` or `replay`)",
            ));
        }
        let mpath = dir.join("manifest.json");
        let manifest = if mpath.is_file() {
            let text = std::fs::read_to_string(&mpath).map_err(|e| Error::io(&mpath, e))?;
            Some(
                serde_json::from_str::<serde_json::Value>(&text)
                    .map_err(|e| Error::table(&mpath, format!("not JSON: {e}")))?,
            )
        } else {
            None
        };
        let name = manifest
            .as_ref()
            .and_then(|m| m.get("name"))
            .and_then(|n| n.as_str())
            .map(String::from)
            .unwrap_or_else(|| {
                dir.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| dir.display().to_string())
            });
        Ok(RunDir {
            dir: dir.to_path_buf(),
            name,
            manifest,
        })
    }

    /// The path of a table that must exist; `hint` says how to make it.
    ///
    /// # Errors
    /// The file is missing.
    pub fn table(&self, file: &str, hint: &str) -> Result<PathBuf> {
        let p = self.dir.join(file);
        if p.is_file() {
            Ok(p)
        } else {
            Err(Error::table(&p, format!("missing table; {hint}")))
        }
    }

    /// The path of a table if it exists.
    pub fn optional(&self, file: &str) -> Option<PathBuf> {
        let p = self.dir.join(file);
        p.is_file().then_some(p)
    }

    /// The timeseries table, with a hint when it was not written.
    ///
    /// # Errors
    /// The file is missing.
    pub fn timeseries(&self) -> Result<PathBuf> {
        let written = self
            .manifest
            .as_ref()
            .and_then(|m| m.get("timeseries"))
            .and_then(|t| t.as_bool());
        let hint = if written == Some(false) {
            "this sweep ran without --timeseries; rerun it with `ensemble sweep SPEC --timeseries`"
        } else {
            "trajectory plots need timeseries.parquet (`ensemble sweep SPEC --timeseries`, `ensemble simulate` or `ensemble replay`)"
        };
        self.table("timeseries.parquet", hint)
    }
}

/// The LNA of one cell from `lna.parquet`: per output time k and task i,
/// the predicted mean and standard deviation of `Y_i(t_k)`, `k1 × m` each
/// (ordered as the file: time, then task).
///
/// # Errors
/// A missing or malformed table, or a cell it does not hold.
pub fn read_lna(path: &Path, cell: u32, m: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let df = read_columns(path, &["cell_id", "task", "mean", "sd"], &[])?;
    let ids = col_u64(&df, "cell_id", path)?;
    let task = col_u64(&df, "task", path)?;
    let mean = col_f64(&df, "mean", path)?;
    let sd = col_f64(&df, "sd", path)?;
    let (mut mu, mut s) = (Vec::new(), Vec::new());
    for r in 0..ids.len() {
        if ids[r] == cell as u64 {
            if task[r] as usize != mu.len() % m {
                return Err(Error::table(
                    path,
                    "rows are not ordered by time, then task",
                ));
            }
            mu.push(mean[r]);
            s.push(sd[r]);
        }
    }
    if mu.is_empty() {
        return Err(Error::invalid(
            "--cell",
            format!("cell {cell} is not in {}", path.display()),
        ));
    }
    Ok((mu, s))
}

/// The column names of a Parquet file.
///
/// # Errors
/// Missing or malformed file.
pub fn column_names(path: &Path) -> Result<Vec<String>> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    let schema = ParquetReader::new(f)
        .schema()
        .map_err(|e| Error::table(path, e))?;
    Ok(schema.iter_names().map(|n| n.to_string()).collect())
}

/// Read the named columns of a Parquet file (`need` must all exist; the
/// `optional` ones are read when present).
///
/// # Errors
/// Missing file or columns (the message lists the columns the table has).
pub fn read_columns(path: &Path, need: &[&str], optional: &[&str]) -> Result<DataFrame> {
    let names = column_names(path)?;
    let missing: Vec<&str> = need
        .iter()
        .copied()
        .filter(|c| !names.iter().any(|n| n == c))
        .collect();
    if !missing.is_empty() {
        return Err(Error::table(
            path,
            format!(
                "missing column{} {}; the table has: {}",
                if missing.len() > 1 { "s" } else { "" },
                missing
                    .iter()
                    .map(|m| format!("`{m}`"))
                    .collect::<Vec<_>>()
                    .join(", "),
                names.join(", ")
            ),
        ));
    }
    let mut cols: Vec<String> = need.iter().map(|s| s.to_string()).collect();
    for o in optional {
        if names.iter().any(|n| n == o) && !cols.iter().any(|c| c == o) {
            cols.push(o.to_string());
        }
    }
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    ParquetReader::new(f)
        .with_columns(Some(cols))
        .finish()
        .map_err(|e| Error::table(path, e))
}

pub(super) fn col_f64(df: &DataFrame, name: &str, path: &Path) -> Result<Vec<f64>> {
    f64_col(df, name).map_err(|e| Error::table(path, format!("column `{name}`: {e}")))
}

pub(super) fn col_u64(df: &DataFrame, name: &str, path: &Path) -> Result<Vec<u64>> {
    u64_col(df, name).map_err(|e| Error::table(path, format!("column `{name}`: {e}")))
}

/// A column as strings (nulls become "null").
///
/// # Errors
/// Missing column or a type that cannot be shown as text.
pub fn col_strings(df: &DataFrame, name: &str, path: &Path) -> Result<Vec<String>> {
    let c = df
        .column(name)
        .and_then(|c| c.cast(&DataType::String))
        .map_err(|e| Error::table(path, format!("column `{name}`: {e}")))?;
    let s = c
        .str()
        .map_err(|e| Error::table(path, format!("column `{name}`: {e}")))?;
    Ok(s.iter().map(|v| v.unwrap_or("null").to_string()).collect())
}

/// One replicate's trajectory.
#[derive(Debug, Clone)]
pub struct Run {
    /// Replicate index.
    pub replicate: u32,
    /// Fractions at the cell's times, `times * m`, NaN where not recorded.
    pub frac: Vec<f64>,
}

/// The trajectories of one cell of a timeseries table.
#[derive(Debug, Clone)]
pub struct CellSeries {
    /// The cell.
    pub cell: u32,
    /// Number of tasks.
    pub m: usize,
    /// Output times, ascending.
    pub times: Vec<f64>,
    /// Replicates in ascending order.
    pub runs: Vec<Run>,
    /// Y*(t), `times * m` (NaN where the table has none).
    pub reference: Vec<f64>,
}

impl CellSeries {
    /// Whether any reference value is present.
    pub fn has_reference(&self) -> bool {
        self.reference.iter().any(|v| v.is_finite())
    }
}

/// The cells present in a timeseries table.
///
/// # Errors
/// Missing file or column.
pub fn timeseries_cells(path: &Path) -> Result<Vec<u32>> {
    let df = read_columns(path, &["cell_id"], &[])?;
    let mut ids: Vec<u32> = col_u64(&df, "cell_id", path)?
        .into_iter()
        .map(|v| v as u32)
        .collect();
    ids.sort_unstable();
    ids.dedup();
    Ok(ids)
}

fn cell_list(ids: &[u32]) -> String {
    match ids {
        [] => "none".into(),
        [a] => a.to_string(),
        _ if ids.windows(2).all(|w| w[1] == w[0] + 1) => {
            format!("{}..={}", ids[0], ids[ids.len() - 1])
        }
        _ => ids
            .iter()
            .map(|i| i.to_string())
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// Read one cell of a timeseries table (task models: columns `cell_id`,
/// `replicate`, `t`, `task`, `count`, and `fraction` / `reference` where
/// present; a null fraction is taken as count / the sum of counts at that time).
///
/// # Errors
/// Missing file or columns, a network sweep (no `task` column), or a cell that
/// is not in the table.
pub fn read_cell(path: &Path, cell: u32) -> Result<CellSeries> {
    let names = column_names(path)?;
    if !names.iter().any(|n| n == "task") && names.iter().any(|n| n == "species") {
        return Err(Error::table(
            path,
            "this timeseries is of a reaction network (`species` column); the plots need a task model (`task` column)",
        ));
    }
    let df = read_columns(
        path,
        &["cell_id", "replicate", "t", "task", "count"],
        &["fraction", "ystar"],
    )?;
    let ids = col_u64(&df, "cell_id", path)?;
    let present = {
        let mut v: Vec<u32> = ids.iter().map(|&i| i as u32).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    if !present.contains(&cell) {
        return Err(Error::invalid(
            "--cell",
            format!(
                "cell {cell} is not in {}; its cells are {}",
                path.display(),
                cell_list(&present)
            ),
        ));
    }
    let rows: Vec<usize> = (0..ids.len()).filter(|&r| ids[r] == cell as u64).collect();
    let rep = col_u64(&df, "replicate", path)?;
    let t = col_f64(&df, "t", path)?;
    let task = col_u64(&df, "task", path)?;
    let count = col_f64(&df, "count", path)?;
    let frac = if df.column("fraction").is_ok() {
        col_f64(&df, "fraction", path)?
    } else {
        vec![f64::NAN; ids.len()]
    };
    let reference = if df.column("ystar").is_ok() {
        col_f64(&df, "ystar", path)?
    } else {
        vec![f64::NAN; ids.len()]
    };
    let mut m = 0usize;
    let mut times: Vec<f64> = Vec::new();
    let mut reps: Vec<u32> = Vec::new();
    for &r in &rows {
        if task[r] == u64::MAX || !t[r].is_finite() {
            return Err(Error::table(
                path,
                format!("row {r}: null or non-finite `t` or `task`"),
            ));
        }
        m = m.max(task[r] as usize + 1);
        times.push(t[r]);
        reps.push(rep[r] as u32);
    }
    if m > 64 {
        return Err(Error::table(
            path,
            format!("{m} tasks; at most 64 can be plotted"),
        ));
    }
    times.sort_by(f64::total_cmp);
    times.dedup();
    reps.sort_unstable();
    reps.dedup();
    let nt = times.len();
    let mut runs: Vec<Run> = reps
        .iter()
        .map(|&r| Run {
            replicate: r,
            frac: vec![f64::NAN; nt * m],
        })
        .collect();
    let mut counts = vec![f64::NAN; reps.len() * nt * m];
    let mut refs = vec![f64::NAN; nt * m];
    for &r in &rows {
        let k = times
            .binary_search_by(|p| p.total_cmp(&t[r]))
            .expect("collected above");
        let q = reps
            .binary_search(&(rep[r] as u32))
            .expect("collected above");
        let i = task[r] as usize;
        runs[q].frac[k * m + i] = frac[r];
        counts[(q * nt + k) * m + i] = count[r];
        if refs[k * m + i].is_nan() && reference[r].is_finite() {
            refs[k * m + i] = reference[r];
        }
    }
    // Fractions from counts where the table has none.
    for (q, run) in runs.iter_mut().enumerate() {
        for k in 0..nt {
            let row = &counts[(q * nt + k) * m..(q * nt + k + 1) * m];
            let total: f64 = row.iter().filter(|v| v.is_finite()).sum();
            for (f, &c) in run.frac[k * m..(k + 1) * m].iter_mut().zip(row) {
                if !f.is_finite() && c.is_finite() && total > 0.0 {
                    *f = c / total;
                }
            }
        }
    }
    Ok(CellSeries {
        cell,
        m,
        times,
        runs,
        reference: refs,
    })
}

/// One grid axis of a trials (or summary) table, row by row.
#[derive(Debug, Clone)]
pub struct AxisColumn {
    /// Dotted key, as in the column name.
    pub key: String,
    /// Per row, the value as text.
    pub labels: Vec<String>,
    /// Per row, the numeric value (numeric axes only).
    pub numbers: Option<Vec<f64>>,
}

impl AxisColumn {
    /// Distinct values: ascending for numeric axes, else in order of first
    /// appearance (which is grid order).
    pub fn categories(&self, rows: &[usize]) -> Vec<String> {
        let mut out: Vec<String> = Vec::new();
        match &self.numbers {
            Some(nums) => {
                let mut pairs: Vec<(f64, &String)> =
                    rows.iter().map(|&r| (nums[r], &self.labels[r])).collect();
                pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
                for (_, l) in pairs {
                    if !out.contains(l) {
                        out.push(l.clone());
                    }
                }
            }
            None => {
                for &r in rows {
                    if !out.contains(&self.labels[r]) {
                        out.push(self.labels[r].clone());
                    }
                }
            }
        }
        out
    }
}

/// Read the axis columns of a frame.
///
/// # Errors
/// Polars failures.
pub fn axis_columns(df: &DataFrame, keys: &[String], path: &Path) -> Result<Vec<AxisColumn>> {
    let mut out = Vec::new();
    for k in keys {
        let c = df
            .column(k)
            .map_err(|e| Error::table(path, format!("column `{k}`: {e}")))?;
        let numbers = if c.dtype().is_primitive_numeric() {
            Some(col_f64(df, k, path)?)
        } else {
            None
        };
        out.push(AxisColumn {
            key: k.clone(),
            labels: col_strings(df, k, path)?,
            numbers,
        });
    }
    Ok(out)
}

/// Whether two axis columns move together (each value of one goes with one
/// value of the other: keys of one zip axis).
pub fn tied(a: &AxisColumn, b: &AxisColumn) -> bool {
    use std::collections::HashMap;
    let mut ab: HashMap<&str, &str> = HashMap::new();
    let mut ba: HashMap<&str, &str> = HashMap::new();
    for (x, y) in a.labels.iter().zip(&b.labels) {
        if *ab.entry(x).or_insert(y) != y.as_str() || *ba.entry(y).or_insert(x) != x.as_str() {
            return false;
        }
    }
    true
}

/// A text label of one cell: "key=value, ..." from summary.parquet (or
/// trials.parquet), or `None` where neither exists or the cell has no axes.
pub fn cell_label(run: &RunDir, cell: u32) -> Option<String> {
    let summary = run.optional("summary.parquet");
    let from_summary = summary.is_some();
    let path = match summary {
        Some(p) => p,
        None => run.optional("trials.parquet")?,
    };
    let names = column_names(&path).ok()?;
    let axes = crate::output::schema::table_axes(&path, &names, from_summary).ok()?;
    if axes.is_empty() {
        return None;
    }
    let mut need: Vec<&str> = vec!["cell_id"];
    need.extend(axes.iter().map(|s| s.as_str()));
    let df = read_columns(&path, &need, &[]).ok()?;
    let ids = u64_col(&df, "cell_id").ok()?;
    let row = ids.iter().position(|&i| i == cell as u64)?;
    let cols = axis_columns(&df, &axes, &path).ok()?;
    Some(
        cols.iter()
            .map(|c| format!("{}={}", c.key, c.labels[row]))
            .collect::<Vec<_>>()
            .join(", "),
    )
}
