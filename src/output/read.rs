//! A table read back for analysis (`ensemble check`): its column names and
//! its columns by name as plain vectors.

use super::{f64_col, read_parquet, u64_col};
use crate::error::{Error, Result};
use polars::prelude::*;
use std::path::{Path, PathBuf};

/// A table read from a Parquet file.
pub struct Table {
    path: PathBuf,
    frame: DataFrame,
}

impl Table {
    /// Read the table at `path`.
    ///
    /// # Errors
    /// A missing or malformed file.
    pub fn read(path: &Path) -> Result<Table> {
        Ok(Table {
            path: path.to_path_buf(),
            frame: read_parquet(path)?,
        })
    }

    /// The column names, in order.
    pub fn names(&self) -> Vec<String> {
        self.frame
            .get_column_names()
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.frame.height()
    }

    /// A numeric column as f64 (nulls are NaN).
    ///
    /// # Errors
    /// A missing or non-numeric column.
    pub fn f64(&self, name: &str) -> Result<Vec<f64>> {
        f64_col(&self.frame, name)
    }

    /// An unsigned integer column.
    ///
    /// # Errors
    /// A missing or mistyped column.
    pub fn u64(&self, name: &str) -> Result<Vec<u64>> {
        u64_col(&self.frame, name)
    }

    /// A boolean column (nulls are false), or `None` when the table has no
    /// such boolean column.
    pub fn bools(&self, name: &str) -> Option<Vec<bool>> {
        let c = self.frame.column(name).ok()?.bool().ok()?.clone();
        Some(c.iter().map(|v| v.unwrap_or(false)).collect())
    }

    /// A column as text, row by row (`None` for a null).
    ///
    /// # Errors
    /// A missing column, or one that cannot be shown as text.
    pub fn text(&self, name: &str) -> Result<Vec<Option<String>>> {
        let c = self
            .frame
            .column(name)
            .and_then(|c| c.cast(&DataType::String))
            .map_err(|e| Error::table(&self.path, e))?;
        let s = c.str().map_err(|e| Error::table(&self.path, e))?;
        Ok(s.iter().map(|v| v.map(str::to_string)).collect())
    }
}
