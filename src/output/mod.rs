//! Tables: writing and reading Parquet, and building every table from its
//! records (a sweep's in [`tables`] and [`summary`], a replay's in
//! [`replay`]); reading tables back: a block's part files ([`parts`]), a
//! table for analysis ([`read`]) and the exact comparison of two tables
//! ([`compare`]). Files are written to a temporary name and renamed into
//! place, and every error carries its path. Outside this module polars is
//! named only by the plot readers.

pub mod compare;
pub mod lna;
pub(crate) mod mixing;
pub mod parts;
pub mod provenance;
pub mod read;
pub mod replay;
pub mod schema;
pub mod summary;
pub mod tables;

use crate::error::{Error, Result};
use polars::prelude::*;
use std::fs::File;
use std::path::{Path, PathBuf};

/// Metadata attached to every final table.
#[derive(Debug, Clone, Default)]
pub struct TableMeta {
    /// (key, value) pairs for the Parquet key-value metadata.
    pub pairs: Vec<(String, String)>,
}

/// An enum (fixed categories) column from strings.
pub fn enum_column(name: &str, values: Vec<&str>, categories: &[&str]) -> Result<Column> {
    let cats = FrozenCategories::new(categories.iter().copied())
        .map_err(|e| Error::table(name, format!("categories: {e}")))?;
    let dt = DataType::from_frozen_categories(cats);
    let s = Series::new(name.into(), values);
    let s = s
        .cast(&dt)
        .map_err(|e| Error::table(name, format!("cast to enum: {e}")))?;
    Ok(s.into_column())
}

/// The temporary sibling of a final path (unique per process, so concurrent
/// shards never share one).
pub fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".{}.tmp", std::process::id()));
    path.with_file_name(name)
}

/// Write bytes atomically (temporary file, fsync, rename).
///
/// # Errors
/// Any I/O failure, with the path.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let tmp = tmp_path(path);
    let mut f = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let guard = RemoveOnDrop(&tmp);
    f.write_all(bytes).map_err(|e| Error::io(&tmp, e))?;
    f.sync_all().map_err(|e| Error::io(&tmp, e))?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    guard.disarm();
    Ok(())
}

/// Removes a temporary file when dropped, unless disarmed: a write that fails
/// half way (a full disk) leaves nothing behind.
struct RemoveOnDrop<'a>(&'a Path);

impl RemoveOnDrop<'_> {
    fn disarm(self) {
        std::mem::forget(self);
    }
}

impl Drop for RemoveOnDrop<'_> {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(self.0);
    }
}

/// The `ARROW:schema` entry polars would write, carrying `pairs` as the
/// schema's metadata too. pyarrow (and so pandas) takes a table's
/// `schema.metadata` from this embedded schema only, never from the footer's
/// other key-value pairs; polars writes its own entry without metadata unless
/// the pairs already hold one. The encoding is polars' own: an IPC schema
/// message behind the continuation marker and its length, in base64.
fn arrow_schema_entry(
    schema: &Schema,
    pairs: &[(String, String)],
) -> PolarsResult<(String, String)> {
    use base64::Engine as _;
    use polars_arrow::io::ipc::write::{default_ipc_fields, schema_to_bytes};
    let arrow = polars::io::schema_to_arrow_checked(schema, CompatLevel::newest(), "parquet")?;
    let md: polars_arrow::datatypes::Metadata = pairs
        .iter()
        .map(|(k, v)| (k.as_str().into(), v.as_str().into()))
        .collect();
    let ipc = schema_to_bytes(&arrow, &default_ipc_fields(arrow.iter_values()), Some(&md));
    let mut buf = Vec::with_capacity(ipc.len() + 8);
    buf.extend_from_slice(&[0xFF; 4]);
    buf.extend_from_slice(&(ipc.len() as u32).to_le_bytes());
    buf.extend_from_slice(&ipc);
    Ok((
        "ARROW:schema".into(),
        base64::engine::general_purpose::STANDARD.encode(&buf),
    ))
}

fn writer(f: File, schema: &Schema, meta: Option<&TableMeta>) -> PolarsResult<ParquetWriter<File>> {
    let w = ParquetWriter::new(f)
        .with_compression(ParquetCompression::Zstd(None))
        .with_statistics(StatisticsOptions::default())
        .set_parallel(false);
    Ok(match meta {
        Some(m) if !m.pairs.is_empty() => {
            // The plain pairs stay for DuckDB and other footer readers.
            let mut kv = vec![arrow_schema_entry(schema, &m.pairs)?];
            kv.extend(m.pairs.iter().cloned());
            w.with_key_value_metadata(Some(KeyValueMetadata::from_static(kv)))
        }
        _ => w,
    })
}

/// Write one DataFrame atomically as Parquet (zstd).
///
/// # Errors
/// I/O or encoding failures, with the path.
pub fn write_parquet(path: &Path, df: &mut DataFrame, meta: Option<&TableMeta>) -> Result<()> {
    let tmp = tmp_path(path);
    let f = File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
    let guard = RemoveOnDrop(&tmp);
    writer(f, df.schema(), meta)
        .and_then(|w| w.finish(df))
        .map_err(|e| Error::table(&tmp, e))?;
    File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    guard.disarm();
    Ok(())
}

/// A Parquet file written batch by batch (one row group per batch) and
/// renamed into place by [`StreamWriter::finish`].
pub struct StreamWriter {
    path: PathBuf,
    tmp: PathBuf,
    inner: Option<polars::io::parquet::write::BatchedWriter<File>>,
    meta: Option<TableMeta>,
    /// Renamed into place (the temporary file is gone).
    done: bool,
}

impl Drop for StreamWriter {
    /// A writer dropped before [`StreamWriter::finish`] (an error, a panic)
    /// removes its temporary file; the final path is never touched.
    fn drop(&mut self) {
        if !self.done {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

impl StreamWriter {
    /// Create the temporary file now, so a bad path fails before any work.
    ///
    /// # Errors
    /// The file cannot be created.
    pub fn create(path: &Path, meta: Option<TableMeta>) -> Result<StreamWriter> {
        let tmp = tmp_path(path);
        File::create(&tmp).map_err(|e| Error::io(&tmp, e))?;
        Ok(StreamWriter {
            path: path.to_path_buf(),
            tmp,
            inner: None,
            meta,
            done: false,
        })
    }

    /// Append a batch (the first batch fixes the schema).
    ///
    /// # Errors
    /// A schema mismatch or an I/O failure.
    pub fn write(&mut self, df: &DataFrame) -> Result<()> {
        if self.inner.is_none() {
            let f = File::create(&self.tmp).map_err(|e| Error::io(&self.tmp, e))?;
            let w = writer(f, df.schema(), self.meta.as_ref())
                .and_then(|w| w.batched(df.schema()))
                .map_err(|e| Error::table(&self.tmp, e))?;
            self.inner = Some(w);
        }
        if df.height() > 0 {
            let w = self.inner.as_mut().expect("set above");
            w.write_batch(df).map_err(|e| Error::table(&self.tmp, e))?;
        }
        Ok(())
    }

    /// Finish the file and rename it into place. `empty` is written when no
    /// batch came (so the file still has its schema).
    ///
    /// # Errors
    /// I/O failures.
    pub fn finish(mut self, empty: Option<&DataFrame>) -> Result<()> {
        if self.inner.is_none() {
            if let Some(df) = empty {
                self.write(df)?;
            }
        }
        match self.inner.take() {
            Some(w) => {
                w.finish().map_err(|e| Error::table(&self.tmp, e))?;
                drop(w);
            }
            None => return Err(Error::table(&self.path, "no data and no schema to write")),
        }
        File::open(&self.tmp)
            .and_then(|f| f.sync_all())
            .map_err(|e| Error::io(&self.tmp, e))?;
        std::fs::rename(&self.tmp, &self.path).map_err(|e| Error::io(&self.path, e))?;
        self.done = true;
        Ok(())
    }
}

/// Read a Parquet file.
///
/// # Errors
/// Missing or malformed file.
pub fn read_parquet(path: &Path) -> Result<DataFrame> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    ParquetReader::new(f)
        .finish()
        .map_err(|e| Error::table(path, e))
}

/// [`read_parquet`] on the calling thread only: a sweep reads its parts from
/// its own workers, where polars' pool would only contend with them.
///
/// # Errors
/// Missing or malformed file.
pub fn read_parquet_here(path: &Path) -> Result<DataFrame> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    ParquetReader::new(f)
        .read_parallel(ParallelStrategy::None)
        .finish()
        .map_err(|e| Error::table(path, e))
}

/// Remove the temporary files that writers of this module left in `dir` for
/// the final tables `names` (a process killed while writing leaves its
/// `<name>.<pid>.tmp`). Returns how many were removed.
///
/// # Errors
/// The folder cannot be listed or a file cannot be removed.
pub fn remove_stale_tmp(dir: &Path, names: &[&str]) -> Result<usize> {
    let mut removed = 0;
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(Error::io(dir, e)),
    };
    for entry in entries {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let stale = names.iter().any(|n| {
            name.strip_prefix(n)
                .and_then(|r| r.strip_prefix('.'))
                .and_then(|r| r.strip_suffix(".tmp"))
                .is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
        });
        if stale {
            std::fs::remove_file(entry.path()).map_err(|e| Error::io(entry.path(), e))?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Read the key-value metadata of a Parquet file's footer.
///
/// # Errors
/// Missing or malformed file.
pub fn read_metadata(path: &Path) -> Result<Vec<(String, String)>> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut r = ParquetReader::new(f);
    let md = r.get_metadata().map_err(|e| Error::table(path, e))?;
    Ok(md
        .key_value_metadata()
        .as_ref()
        .map(|kv| {
            kv.iter()
                .map(|k| (k.key.clone(), k.value.clone().unwrap_or_default()))
                .collect()
        })
        .unwrap_or_default())
}

/// A f64 column as a vector (nulls become NaN).
///
/// # Errors
/// Missing column or wrong type.
pub fn f64_col(df: &DataFrame, name: &str) -> Result<Vec<f64>> {
    let c = df
        .column(name)
        .map_err(|e| Error::table(name, e))?
        .cast(&DataType::Float64)
        .map_err(|e| Error::table(name, e))?;
    let ca = c.f64().map_err(|e| Error::table(name, e))?;
    Ok(ca.iter().map(|v| v.unwrap_or(f64::NAN)).collect())
}

/// A u64 column as a vector (nulls become u64::MAX).
///
/// # Errors
/// Missing column or wrong type.
pub fn u64_col(df: &DataFrame, name: &str) -> Result<Vec<u64>> {
    let c = df
        .column(name)
        .map_err(|e| Error::table(name, e))?
        .cast(&DataType::UInt64)
        .map_err(|e| Error::table(name, e))?;
    let ca = c.u64().map_err(|e| Error::table(name, e))?;
    Ok(ca.iter().map(|v| v.unwrap_or(u64::MAX)).collect())
}

/// An i64 column as a vector (nulls become 0).
///
/// # Errors
/// Missing column or wrong type.
pub fn i64_col(df: &DataFrame, name: &str) -> Result<Vec<i64>> {
    let c = df
        .column(name)
        .map_err(|e| Error::table(name, e))?
        .cast(&DataType::Int64)
        .map_err(|e| Error::table(name, e))?;
    let ca = c.i64().map_err(|e| Error::table(name, e))?;
    Ok(ca.iter().map(|v| v.unwrap_or(0)).collect())
}

/// Reorder rows by a permutation.
///
/// # Errors
/// Polars failures.
pub fn take_rows(df: &DataFrame, order: &[usize]) -> Result<DataFrame> {
    let idx: Vec<IdxSize> = order.iter().map(|&i| i as IdxSize).collect();
    let ca = IdxCa::from_vec("idx".into(), idx);
    df.take(&ca).map_err(|e| Error::table("take", e))
}
