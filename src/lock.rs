//! Advisory locks on a results folder, so that two runs never write one folder.
//!
//! A run holds `DIR/.lock` for as long as it writes there: exclusively for an
//! unsharded sweep or a merge, shared by the shards of one sweep, which also
//! hold their own `DIR/.lock.s<i>of<n>` exclusively (two copies of one shard
//! cannot run at once). A lock is an OS file lock (`flock` on Linux and macOS),
//! released when the process ends in any way, kill -9 included, so a stale lock
//! file never blocks a later run. The file holds the PID of the last holder,
//! which is what a refused run names.

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The lock file of a results folder.
pub const LOCK_FILE: &str = ".lock";

/// A held lock; released on drop.
#[derive(Debug)]
pub struct FolderLock {
    _file: File,
    path: PathBuf,
}

impl FolderLock {
    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// How a lock is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// One holder only.
    Exclusive,
    /// Any number of shared holders, no exclusive one.
    Shared,
}

fn holder(f: &mut File) -> String {
    let mut s = String::new();
    let _ = f.seek(SeekFrom::Start(0));
    let _ = f.read_to_string(&mut s);
    match s.trim() {
        "" => "another ensemble process".to_string(),
        pid => format!("pid {pid}"),
    }
}

/// Take the lock `name` in `dir` (created if needed), or refuse at once.
///
/// # Errors
/// The folder cannot be created or the file opened (exit 3); another run
/// holds the lock (exit 2, naming its PID).
pub fn acquire(dir: &Path, name: &str, mode: Mode) -> Result<FolderLock> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| Error::io(&path, e))?;
    let got = match mode {
        Mode::Exclusive => file.try_lock(),
        Mode::Shared => file.try_lock_shared(),
    };
    match got {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            return Err(Error::invalid(
                "--out",
                format!(
                    "{} is in use by another run ({}, lock {}); wait for it to end or choose another --out",
                    dir.display(),
                    holder(&mut file),
                    path.display()
                ),
            ));
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(Error::io(&path, e)),
    }
    // Our PID for whoever is refused next (a shared lock's file names one of
    // its holders).
    let pid = std::process::id().to_string();
    let written = file
        .set_len(0)
        .and_then(|()| file.seek(SeekFrom::Start(0)))
        .and_then(|_| file.write_all(pid.as_bytes()));
    written.map_err(|e| Error::io(&path, e))?;
    Ok(FolderLock { _file: file, path })
}

/// The command whose results `dir` holds, by its files: `"sweep"` (a
/// `.parts/run.json` of a sweep under way, or a manifest of kind `sweep`,
/// or one with a `run_key` from before manifests had a kind), `"tune"`
/// (its manifest, or the `evaluations.parquet` of a tune under way),
/// `"replay"`, the `kind` of some other manifest, or `"unknown"` for a
/// `manifest.json` that is none of these; `None` for a folder with none of
/// these files (empty, or missing). A command writes only into a folder
/// that holds nothing or its own kind of results, so that one never
/// replaces the tables of another.
pub fn held_by(dir: &Path) -> Option<String> {
    if dir.join(crate::runner::PARTS).join("run.json").is_file() {
        return Some("sweep".into());
    }
    if let Ok(text) = std::fs::read_to_string(dir.join("manifest.json")) {
        let v: Option<serde_json::Value> = serde_json::from_str(&text).ok();
        let field = |k: &str| v.as_ref().and_then(|v| v.get(k));
        return Some(match field("kind").and_then(|k| k.as_str()) {
            Some(kind) => kind.to_string(),
            None if field("run_key").is_some() => "sweep".into(),
            None => "unknown".into(),
        });
    }
    if dir.join(crate::tune::files::EVALUATIONS).is_file() {
        return Some("tune".into());
    }
    None
}

/// What a folder held by `kind` ([`held_by`]) holds, for an error.
pub fn holding(kind: &str) -> String {
    if kind == "unknown" {
        "a manifest.json of no ensemble command".to_string()
    } else {
        format!("the results of `ensemble {kind}`")
    }
}

/// Refuse `dir` for a command of kind `kind` when it holds another
/// command's results ([`held_by`]).
///
/// # Errors
/// The folder holds the results of another kind of command (exit 2,
/// naming `--out`).
pub fn refuse_foreign(dir: &Path, kind: &str) -> Result<()> {
    match held_by(dir) {
        Some(k) if k != kind => Err(Error::invalid(
            "--out",
            format!(
                "{} holds {}, not of `ensemble {kind}`: choose another --out",
                dir.display(),
                holding(&k)
            ),
        )),
        _ => Ok(()),
    }
}

/// The locks a run of shard `(i, n)` into `dir` holds.
///
/// # Errors
/// See [`acquire`].
pub fn for_run(dir: &Path, shard: (u64, u64)) -> Result<Vec<FolderLock>> {
    if shard.1 == 1 {
        return Ok(vec![acquire(dir, LOCK_FILE, Mode::Exclusive)?]);
    }
    let folder = acquire(dir, LOCK_FILE, Mode::Shared)?;
    let own = acquire(
        dir,
        &format!("{LOCK_FILE}.s{}of{}", shard.0, shard.1),
        Mode::Exclusive,
    )?;
    Ok(vec![folder, own])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_exclusive_holder_is_refused_with_the_pid() {
        let d = tempfile::tempdir().unwrap();
        let first = acquire(d.path(), LOCK_FILE, Mode::Exclusive).unwrap();
        let e = acquire(d.path(), LOCK_FILE, Mode::Exclusive).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains(&format!("pid {}", std::process::id())) && msg.contains("in use"),
            "{msg}"
        );
        assert_eq!(e.exit_code(), crate::error::exit::USAGE);
        drop(first);
        acquire(d.path(), LOCK_FILE, Mode::Exclusive).expect("free again after drop");
    }

    #[test]
    fn shards_share_the_folder_but_not_a_shard() {
        let d = tempfile::tempdir().unwrap();
        let a = for_run(d.path(), (0, 2)).unwrap();
        let b = for_run(d.path(), (1, 2)).unwrap();
        assert!(
            for_run(d.path(), (1, 2)).is_err(),
            "a second copy of shard 1"
        );
        assert!(
            for_run(d.path(), (0, 1)).is_err(),
            "an unsharded run beside shards"
        );
        drop((a, b));
        for_run(d.path(), (0, 1)).unwrap();
    }
}
