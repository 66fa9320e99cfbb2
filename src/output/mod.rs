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
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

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

/// The temporary sibling of a final path, `<name>.<pid>-<token>-<k>.tmp`:
/// unique per call and per process, where the process id alone is not
/// (shards on two nodes of a cluster, or in two containers, can have the
/// same one and write into one shared folder). The token is drawn once per
/// process from the standard library's random hash keys.
pub fn tmp_path(path: &Path) -> PathBuf {
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::OnceLock;
    static TOKEN: OnceLock<u64> = OnceLock::new();
    static CALLS: AtomicU64 = AtomicU64::new(0);
    let token = *TOKEN.get_or_init(|| {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        h.finish()
    });
    let k = CALLS.fetch_add(1, Ordering::Relaxed);
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(format!(".{}-{token:016x}-{k}.tmp", std::process::id()));
    path.with_file_name(name)
}

/// Whether `tag` is the part of a temporary name between the final name
/// and `.tmp` ([`tmp_path`]'s `<pid>-<token>-<k>`, or an older `<pid>`).
fn is_tmp_tag(tag: &str) -> bool {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    let mut parts = tag.split('-');
    match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(pid), None, None, None) => digits(pid),
        (Some(pid), Some(token), Some(k), None) => {
            digits(pid)
                && token.len() == 16
                && token.bytes().all(|b| b.is_ascii_hexdigit())
                && digits(k)
        }
        _ => false,
    }
}

/// Flush the entries of folder `dir` (the renames into it) to disk. A file
/// system that cannot sync a folder (it answers that the operation is
/// invalid or unsupported) is left as it is.
///
/// # Errors
/// Any other I/O failure, with the path.
pub fn sync_dir(dir: &Path) -> Result<()> {
    use std::io::ErrorKind;
    match File::open(dir).and_then(|f| f.sync_all()) {
        Ok(()) => Ok(()),
        Err(e) if matches!(e.kind(), ErrorKind::InvalidInput | ErrorKind::Unsupported) => Ok(()),
        Err(e) => Err(Error::io(dir, e)),
    }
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

/// A temporary table file, buffered, shared with the polars writer that
/// takes it by value. That writer puts a footer out field by field (a system
/// call each on a bare [`File`], a serial tail of every sweep); the owner
/// keeps a handle to flush the buffer and see its error before the file is
/// synced and renamed (a buffer flushed only when dropped hides a full disk).
#[derive(Clone)]
struct TableFile(Arc<Mutex<BufWriter<File>>>);

impl TableFile {
    /// Create (or truncate) the file at `path`.
    fn create(path: &Path) -> Result<TableFile> {
        let f = File::create(path).map_err(|e| Error::io(path, e))?;
        Ok(TableFile::of(f))
    }

    fn of(f: File) -> TableFile {
        TableFile(Arc::new(Mutex::new(BufWriter::with_capacity(1 << 16, f))))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BufWriter<File>> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Flush the buffer and sync the file to disk (`path` names it in an
    /// error).
    fn sync(&self, path: &Path) -> Result<()> {
        let mut w = self.lock();
        w.flush()
            .and_then(|()| w.get_ref().sync_all())
            .map_err(|e| Error::io(path, e))
    }
}

impl Write for TableFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.lock().write(buf)
    }

    fn write_all(&mut self, buf: &[u8]) -> std::io::Result<()> {
        self.lock().write_all(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.lock().flush()
    }
}

/// How a table file is encoded: a final table (zstd, column statistics for
/// readers that skip row groups), or a run's small part (trials, ensemble
/// means, interactions), read back only by this program (lz4, no
/// statistics: cheaper to write and read, where a short trial's cost is
/// mostly its tables).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Final,
    Part,
}

fn writer(
    f: TableFile,
    schema: &Schema,
    meta: Option<&TableMeta>,
    kind: Kind,
) -> PolarsResult<ParquetWriter<TableFile>> {
    let (codec, stats) = match kind {
        Kind::Final => (ParquetCompression::Zstd(None), StatisticsOptions::default()),
        Kind::Part => (ParquetCompression::Lz4Raw, StatisticsOptions::empty()),
    };
    let w = ParquetWriter::new(f)
        .with_compression(codec)
        .with_statistics(stats)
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
    write_kind(path, df, meta, Kind::Final)
}

/// [`write_parquet`] for a run's small part file (trials, ensemble means,
/// interactions): the same table, lz4 and no column statistics. Its reader
/// is [`read_parquet_here`], never a user's tool, and the final tables built
/// from it are the same bit for bit.
///
/// # Errors
/// I/O or encoding failures, with the path.
pub fn write_part(path: &Path, df: &mut DataFrame) -> Result<()> {
    write_kind(path, df, None, Kind::Part)
}

fn write_kind(path: &Path, df: &mut DataFrame, meta: Option<&TableMeta>, kind: Kind) -> Result<()> {
    let tmp = tmp_path(path);
    // Errors name the table asked for, not its temporary file.
    let named = |e: Error| match e {
        Error::Io { source, .. } => Error::io(path, source),
        other => other,
    };
    let f = TableFile::create(&tmp).map_err(named)?;
    let guard = RemoveOnDrop(&tmp);
    writer(f.clone(), df.schema(), meta, kind)
        .and_then(|w| w.finish(df))
        .map_err(|e| Error::table(path, e))?;
    f.sync(&tmp).map_err(named)?;
    // Closed before the rename (the writer's handle went with it).
    drop(f);
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))?;
    guard.disarm();
    Ok(())
}

/// A Parquet file written batch by batch (one row group per batch) and
/// renamed into place by [`StreamWriter::finish`].
pub struct StreamWriter {
    path: PathBuf,
    tmp: PathBuf,
    inner: Option<(
        polars::io::parquet::write::BatchedWriter<TableFile>,
        TableFile,
    )>,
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
            let f = TableFile::create(&self.tmp)?;
            let w = writer(f.clone(), df.schema(), self.meta.as_ref(), Kind::Final)
                .and_then(|w| w.batched(df.schema()))
                .map_err(|e| Error::table(&self.tmp, e))?;
            self.inner = Some((w, f));
        }
        if df.height() > 0 {
            let (w, _) = self.inner.as_mut().expect("set above");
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
            Some((w, f)) => {
                w.finish().map_err(|e| Error::table(&self.tmp, e))?;
                drop(w);
                f.sync(&self.tmp)?;
            }
            None => return Err(Error::table(&self.path, "no data and no schema to write")),
        }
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
/// [`tmp_path`]). Returns how many were removed.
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
                .is_some_and(is_tmp_tag)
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

#[cfg(test)]
mod tests {
    use super::{remove_stale_tmp, tmp_path, TableFile};
    use std::io::Write;
    use std::path::Path;

    /// A write the buffer took is not yet on disk: a failure to flush it (a
    /// full disk) is the sync's error, not lost with the buffer.
    #[test]
    fn a_buffered_table_file_reports_a_full_disk_at_its_sync() {
        let Ok(full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
            // Not every system has the device.
            return;
        };
        let f = TableFile::of(full);
        let mut w = f.clone();
        w.write_all(b"PAR1 and a footer")
            .expect("the buffer takes it");
        drop(w);
        let err = f
            .sync(Path::new("t.parquet"))
            .expect_err("a full disk fails the sync");
        // ENOSPC from the flush (the device's sync fails otherwise, EINVAL).
        let text = err.to_string();
        let enospc = std::io::Error::from_raw_os_error(28).to_string();
        assert!(
            text.contains("t.parquet") && text.contains(&enospc),
            "{text}"
        );
    }

    /// Temporary names differ from call to call within one process (not
    /// only between processes), and the stale ones of either form are
    /// removed, nothing else.
    #[test]
    fn temporary_names_are_unique_and_found_again() {
        let dir = tempfile::tempdir().unwrap();
        let final_path = dir.path().join("trials.parquet");
        let (a, b) = (tmp_path(&final_path), tmp_path(&final_path));
        assert_ne!(a, b);
        for p in [&a, &b] {
            std::fs::write(p, b"x").unwrap();
        }
        let pid = std::process::id();
        let keep = [
            "trials.parquet".to_string(),
            "trials.parquet.backup".to_string(),
            format!("trials.parquet.{pid}-zz.tmp"),
            format!("other.parquet.{pid}.tmp"),
        ];
        for n in &keep {
            std::fs::write(dir.path().join(n), b"x").unwrap();
        }
        std::fs::write(dir.path().join(format!("trials.parquet.{pid}.tmp")), b"x").unwrap();
        assert_eq!(
            remove_stale_tmp(dir.path(), &["trials.parquet"]).unwrap(),
            3
        );
        for n in &keep {
            assert!(dir.path().join(n).exists(), "{n} was removed");
        }
    }
}
