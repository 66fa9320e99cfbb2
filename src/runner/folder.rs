//! Who owns an output folder: the run file that claims it, the identity
//! of the sweep in it (for refusals that say what differs), and `--force`,
//! which builds the new tables beside the old and swaps them in.

use super::{run, RunFile, RunOptions, RunReport};
use crate::error::{Error, Result};
use crate::output;
use crate::sweep::Sweep;
use std::path::{Path, PathBuf};

/// Write the run file unless one is there, atomically: shards of two
/// different sweeps that start together in one folder cannot both claim it
/// (the second finds the first's and compares keys). The file is written
/// whole beside it and hard-linked into place, which fails if it exists; a
/// file system without hard links creates it exclusively instead
/// (`create_new`) and writes it there. Neither ever replaces a run file.
pub(super) fn claim_run_file(path: &Path, rf: &RunFile, out: &Path) -> Result<()> {
    let tmp = output::tmp_path(path);
    let bytes = serde_json::to_string_pretty(rf).unwrap_or_default();
    std::fs::write(&tmp, bytes.as_bytes())
        .and_then(|()| std::fs::File::open(&tmp)?.sync_all())
        .map_err(|e| Error::io(&tmp, e))?;
    let claimed = match std::fs::hard_link(&tmp, path) {
        Err(e) if e.kind() != std::io::ErrorKind::AlreadyExists => {
            create_new(path, bytes.as_bytes())
        }
        other => other,
    };
    let _ = std::fs::remove_file(&tmp);
    match claimed {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let theirs = read_claimed(path)?;
            if theirs.key == rf.key {
                Ok(())
            } else {
                Err(Error::invalid(
                    "--out",
                    format!(
                        "{} holds parts of a different sweep, started at the same time; choose another --out",
                        out.display()
                    ),
                ))
            }
        }
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Create `path` only if it does not exist, and write `bytes` into it.
fn create_new(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

/// The run file another run claimed. Created exclusively (without hard
/// links) it may still be being written: a file that does not parse is
/// read again for up to about a second before it counts as malformed.
fn read_claimed(path: &Path) -> Result<RunFile> {
    let mut tries = 0;
    loop {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        match serde_json::from_str::<RunFile>(&text) {
            Ok(rf) => return Ok(rf),
            Err(_) if tries < 20 => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(50));
            }
            Err(e) => return Err(Error::table(path, e)),
        }
    }
}

/// Remove a folder and what it holds (the parts of a finished run, a
/// staging folder), if it is there.
pub(super) fn remove_dir_if_present(dir: &Path) -> Result<()> {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(dir, e)),
    }
}

/// `--force`: run into a sibling folder, then swap it in for `opts.out`. The
/// old tables stay whole until the new ones are complete; the old folder is
/// removed only after the swap.
pub(super) fn run_replacing(sw: &Sweep, opts: &RunOptions) -> Result<RunReport> {
    let out = &opts.out;
    if opts.shard.1 > 1 {
        return Err(Error::invalid(
            "--force",
            "shards share one folder: remove it (or choose another --out) instead of --force",
        ));
    }
    if opts.resume {
        return Err(Error::invalid(
            "--force",
            "--force starts over: it cannot --resume",
        ));
    }
    if out.file_name().is_none() {
        return Err(Error::invalid(
            "--force",
            format!(
                "--force replaces a folder by name, and `{}` has none: give the folder's path",
                out.display()
            ),
        ));
    }
    let empty = match std::fs::read_dir(out) {
        Ok(mut d) => d.all(|e| {
            e.is_ok_and(|e| e.file_name() == std::ffi::OsStr::new(crate::lock::LOCK_FILE))
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => true,
        Err(e) => return Err(Error::io(out, e)),
    };
    let plain = RunOptions {
        force: false,
        ..opts.clone()
    };
    if empty {
        return run(sw, &plain);
    }
    // Only the results of a sweep are replaced, never some other folder
    // (a tune's or a replay's included).
    match crate::lock::held_by(out).as_deref() {
        Some("sweep") => {}
        other => {
            let what = other.map_or_else(
                || "no sweep (no manifest.json, no .parts/run.json)".to_string(),
                crate::lock::holding,
            );
            return Err(Error::invalid(
                "--force",
                format!(
                    "{} holds {what}: --force replaces only a sweep's results; choose another --out",
                    out.display()
                ),
            ));
        }
    }
    // Nobody else may be writing the folder we replace.
    let lock = crate::lock::acquire(out, crate::lock::LOCK_FILE, crate::lock::Mode::Exclusive)?;
    let sibling = |what: &str| {
        let mut name = std::ffi::OsString::from(".");
        name.push(out.file_name().unwrap_or_default());
        name.push(format!(".{}.{what}", std::process::id()));
        out.with_file_name(name)
    };
    let (staging, old) = (sibling("new"), sibling("old"));
    for p in [&staging, &old] {
        remove_dir_if_present(p)?;
    }
    // The staging folders of earlier --force runs into `out` that were
    // killed (each named by its pid, so none was ever reused): while this
    // run holds the lock, no other can be writing one.
    remove_stale_staging(out)?;
    let report = run(
        sw,
        &RunOptions {
            out: staging.clone(),
            ..plain
        },
    )?;
    let replaced = swap_in(&staging, out, &old)?;
    drop(lock);
    remove_dir_if_present(&replaced)?;
    Ok(report)
}

/// Remove the siblings `.<name>.<pid>.new` of `out` without a manifest:
/// the unfinished staging folders of killed `--force` runs (never the `.old`
/// ones, nor a finished `.new`, which may hold the only copy of results).
fn remove_stale_staging(out: &Path) -> Result<()> {
    let (Some(parent), Some(name)) = (out.parent(), out.file_name()) else {
        return Ok(());
    };
    let parent = if parent.as_os_str().is_empty() {
        Path::new(".")
    } else {
        parent
    };
    let prefix = format!(".{}.", name.to_string_lossy());
    let entries = match std::fs::read_dir(parent) {
        Ok(e) => e,
        Err(_) => return Ok(()),
    };
    for e in entries.flatten() {
        let file = e.file_name();
        let file = file.to_string_lossy();
        let stale = file
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(".new"))
            .is_some_and(|pid| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()));
        // A staging folder with a manifest holds finished tables (a kill
        // between the two renames of a system without an exchange): kept.
        let finished = e.path().join("manifest.json").exists();
        if stale && !finished && e.file_type().is_ok_and(|t| t.is_dir()) {
            remove_dir_if_present(&e.path())?;
        }
    }
    Ok(())
}

/// Put the folder `staging` in the place of `out`, and return where the old
/// `out` went. On Linux the two are exchanged in one step (renameat2 with
/// RENAME_EXCHANGE), so that a kill leaves at `out` either the old results
/// or the new ones; where the system or the file system has no exchange,
/// `out` is renamed to `old` and `staging` to `out`, and a kill between the
/// two leaves both in the hidden siblings.
fn swap_in(staging: &Path, out: &Path, old: &Path) -> Result<PathBuf> {
    #[cfg(target_os = "linux")]
    {
        use rustix::fs::{renameat_with, RenameFlags, CWD};
        use rustix::io::Errno;
        match renameat_with(CWD, staging, CWD, out, RenameFlags::EXCHANGE) {
            Ok(()) => return Ok(staging.to_path_buf()),
            // No exchange here: the two renames below.
            Err(e) if [Errno::INVAL, Errno::NOSYS, Errno::NOTSUP].contains(&e) => {}
            Err(e) => return Err(Error::io(out, std::io::Error::from(e))),
        }
    }
    std::fs::rename(out, old).map_err(|e| Error::io(out, e))?;
    std::fs::rename(staging, out).map_err(|e| Error::io(out, e))?;
    Ok(old.to_path_buf())
}

/// What a run of a sweep is, for saying how two runs differ.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RunIdentity {
    pub(super) spec_sha256: String,
    pub(super) sets: Vec<String>,
    pub(super) replicates: u64,
    pub(super) seed: u64,
    pub(super) timeseries: bool,
    pub(super) shards: u64,
    pub(super) build: String,
}

/// A build as the refusals name it: version, revision and the first 12
/// digits of the source hash.
fn build_name(version: &str, rev: &str, sources: &str) -> String {
    let short: String = sources.chars().take(12).collect();
    format!("{version} ({rev}, sources {short})")
}

impl RunIdentity {
    pub(super) fn of(sw: &Sweep, shards: u64) -> RunIdentity {
        RunIdentity {
            spec_sha256: sw.spec_sha256.clone(),
            sets: sw.request.sets.clone(),
            replicates: sw.replicates,
            seed: sw.seed,
            timeseries: sw.request.timeseries,
            shards,
            build: build_name(
                env!("CARGO_PKG_VERSION"),
                env!("ENSEMBLE_GIT_REV"),
                env!("ENSEMBLE_SOURCE_HASH"),
            ),
        }
    }

    pub(super) fn of_run_file(rf: &RunFile) -> Option<RunIdentity> {
        let sw = Sweep::resolve(rf.request.clone()).ok()?;
        let mut id = RunIdentity::of(&sw, rf.shards);
        // The build is part of the key but not of the run file.
        if sw.run_key(rf.shards) != rf.key {
            id.build = "another build".into();
        }
        Some(id)
    }

    pub(super) fn from_manifest(v: &serde_json::Value) -> Option<RunIdentity> {
        let s = |k: &str| v.get(k).and_then(|x| x.as_str()).map(String::from);
        let u = |k: &str| v.get(k).and_then(|x| x.as_u64());
        Some(RunIdentity {
            spec_sha256: s("spec_sha256")?,
            sets: v
                .get("sets")?
                .as_array()?
                .iter()
                .filter_map(|x| x.as_str().map(String::from))
                .collect(),
            replicates: u("replicates")?,
            seed: u("seed")?,
            timeseries: v.get("timeseries")?.as_bool()?,
            shards: u("shards")?,
            // A manifest of a build before the source hash has none.
            build: build_name(
                &s("version")?,
                &s("git_rev")?,
                &s("source_hash").unwrap_or_else(|| "unknown".into()),
            ),
        })
    }

    /// "field: X in the folder, Y now" for each field that differs.
    pub(super) fn differences(&self, theirs: &RunIdentity) -> Vec<String> {
        let mut d = Vec::new();
        let mut cmp = |what: &str, now: String, then: String| {
            if now != then {
                d.push(format!("{what}: {then} in the folder, {now} now"));
            }
        };
        cmp(
            "spec sha256",
            self.spec_sha256.clone(),
            theirs.spec_sha256.clone(),
        );
        cmp(
            "--set",
            format!("{:?}", self.sets),
            format!("{:?}", theirs.sets),
        );
        cmp(
            "replicates",
            self.replicates.to_string(),
            theirs.replicates.to_string(),
        );
        cmp("seed", self.seed.to_string(), theirs.seed.to_string());
        cmp(
            "--timeseries",
            self.timeseries.to_string(),
            theirs.timeseries.to_string(),
        );
        cmp("shards", self.shards.to_string(), theirs.shards.to_string());
        cmp("build", self.build.clone(), theirs.build.clone());
        if d.is_empty() {
            d.push("the run keys differ".into());
        }
        d
    }
}
