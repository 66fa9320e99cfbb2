//! Parallel execution of a sweep: trials in fixed blocks, each block written
//! atomically as a part file when it finishes; resume skips finished parts;
//! shards run the trials t with t mod n == i; the final tables are assembled
//! from the parts in trial order, streamed row group by row group.
//!
//! Only this module knows rayon.

mod finalize;
mod folder;
#[cfg(test)]
mod tests;
mod trials;

use crate::error::{Error, Result};
use crate::output;
use crate::output::tables::{interactions_frame, mean_frame, timeseries_frame, trials_frame};
use crate::plan::Scratch;
use crate::progress::Progress;
use crate::sweep::{Request, Sweep};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::output::parts::failed_in_part;
use finalize::Finalizer;
use folder::{claim_run_file, remove_dir_if_present, run_replacing, RunIdentity};
use trials::{run_chunk, trial_chunks, Block, Chunk};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Output folder.
    pub out: PathBuf,
    /// Worker threads (0 = all cores).
    pub threads: usize,
    /// Finish an interrupted run.
    pub resume: bool,
    /// (index, count).
    pub shard: (u64, u64),
    /// No progress bar.
    pub quiet: bool,
    /// Replace the finished (or unfinished) sweep in `out`: the new tables are
    /// written beside it and swapped in when complete.
    pub force: bool,
}

/// What a run did.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    /// Trials run by this invocation.
    pub trials_run: u64,
    /// Trials found finished.
    pub trials_skipped: u64,
    /// Failed trials in the final tables (or in this shard's parts).
    pub failed: u64,
    /// Wall-clock seconds of this invocation.
    pub wall_s: f64,
    /// Whether the final tables were written.
    pub finalized: bool,
    /// The folder already held the finished tables of this sweep.
    pub already_complete: bool,
}

/// The run file stored with the parts: enough to rebuild the sweep.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RunFile {
    /// Run key.
    pub key: String,
    /// The request.
    pub request: Request,
    /// Shard count.
    pub shards: u64,
    /// Trials per part.
    pub block: u64,
    /// The spec's folder, absolute, as the first shard saw it: a relative
    /// `reference.path` resolves against it, so that `merge` reads the same
    /// file from any working directory. Absent in run files of earlier
    /// versions (then the spec's path is taken as given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spec_dir: Option<std::path::PathBuf>,
}

pub(crate) const PARTS: &str = ".parts";

fn part_name(block: u64, shard: (u64, u64), what: &str) -> String {
    format!("b{block:07}.s{}of{}.{what}.parquet", shard.0, shard.1)
}

/// Run (or resume) a sweep into `opts.out`.
///
/// # Errors
/// I/O errors (exit 3), a folder holding another sweep (exit 2).
pub fn run(sw: &Sweep, opts: &RunOptions) -> Result<RunReport> {
    if opts.force {
        return run_replacing(sw, opts);
    }
    let start = Instant::now();
    let (si, sn) = opts.shard;
    let out = &opts.out;
    // Held until this function returns: no other run writes `out` meanwhile.
    let _lock = crate::lock::for_run(out, opts.shard)?;
    crate::lock::refuse_foreign(out, "sweep")?;
    let parts = out.join(PARTS);
    let key = sw.run_key(sn);
    let manifest = out.join("manifest.json");
    // A finished unsharded run.
    if manifest.exists() {
        let text = std::fs::read_to_string(&manifest).map_err(|e| Error::io(&manifest, e))?;
        let done = serde_json::from_str::<serde_json::Value>(&text).ok();
        let done_key = done
            .as_ref()
            .and_then(|v| v.get("run_key").and_then(|k| k.as_str().map(String::from)));
        if done_key.as_deref() == Some(key.as_str()) && opts.resume {
            // A run killed after its manifest was written leaves its parts.
            remove_dir_if_present(&parts)?;
            return Ok(RunReport {
                trials_run: 0,
                trials_skipped: sw.n_trials(),
                failed: done
                    .as_ref()
                    .and_then(|v| v.get("failed_trials"))
                    .and_then(|v| v.as_u64())
                    .unwrap_or(0),
                wall_s: 0.0,
                finalized: true,
                already_complete: true,
            });
        }
        let what = match done.as_ref().and_then(RunIdentity::from_manifest) {
            Some(theirs) if opts.resume => format!(
                "; --resume needs the same sweep, and {}",
                RunIdentity::of(sw, sn).differences(&theirs).join("; ")
            ),
            _ => String::new(),
        };
        return Err(Error::invalid(
            "--out",
            format!(
                "{} already holds the results of a sweep{what}; pass --force to replace it, or choose another --out",
                out.display()
            ),
        ));
    }
    let run_path = parts.join("run.json");
    if run_path.exists() {
        let text = std::fs::read_to_string(&run_path).map_err(|e| Error::io(&run_path, e))?;
        let rf: RunFile = serde_json::from_str(&text).map_err(|e| Error::table(&run_path, e))?;
        if rf.key != key {
            let what = match RunIdentity::of_run_file(&rf) {
                Some(theirs) => RunIdentity::of(sw, sn).differences(&theirs).join("; "),
                None => "its spec no longer resolves".to_string(),
            };
            return Err(Error::invalid(
                "--out",
                format!(
                    "{} holds parts of a different sweep ({what}); pass --force to replace them, or choose another --out",
                    out.display()
                ),
            ));
        }
        // Shards of one sweep share the folder: each may start without --resume.
        if !opts.resume && sn == 1 {
            return Err(Error::invalid(
                "--out",
                format!(
                    "{} holds an unfinished run of this sweep; pass --resume to finish it (or --force to start over)",
                    out.display()
                ),
            ));
        }
    }
    std::fs::create_dir_all(&parts).map_err(|e| Error::io(&parts, e))?;
    if sn == 1 {
        // Final tables a killed run of this sweep was streaming.
        output::remove_stale_tmp(out, &FINAL_FILES)?;
    }
    let rf = RunFile {
        key,
        request: sw.request.clone(),
        shards: sn,
        block: sw.block_size(),
        spec_dir: sw.spec_dir(),
    };
    claim_run_file(&run_path, &rf, out)?;

    let total = sw.n_trials();
    let block = sw.block_size();
    let n_blocks = total.div_ceil(block);
    let mut pending = Vec::new();
    let mut skipped = 0u64;
    for b in 0..n_blocks {
        let lo = b * block;
        let hi = (lo + block).min(total);
        let mine = (lo..hi).filter(|t| t % sn == si).count() as u64;
        if parts.join(part_name(b, (si, sn), "trials")).exists() {
            skipped += mine;
        } else {
            pending.push(b);
        }
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(opts.threads)
        .build()
        .map_err(|e| Error::invalid("--threads", e.to_string()))?;
    let todo: u64 = pending
        .iter()
        .map(|&b| {
            ((b * block)..((b + 1) * block).min(total))
                .filter(|t| t % sn == si)
                .count() as u64
        })
        .sum();
    let progress = Progress::new(todo, opts.quiet);
    let mut ran = 0u64;
    let mut failed = 0u64;
    // An unsharded run builds its final tables as it goes: each finished
    // block's parts are written, then appended to the final tables, while
    // the pool runs the next block's trials (`rayon::join`, so the work stays
    // on the `--threads` workers). The parts remain the record a resume
    // starts from; the final tables are only renamed into place at the end.
    // A resume with finished blocks runs its missing blocks first and builds
    // the final tables afterwards, so that each block it runs is on disk
    // before any finished one is copied (a run killed every few seconds still
    // progresses).
    let mut fin = if sn == 1 && skipped == 0 {
        Some(Finalizer::new(sw, out)?)
    } else {
        None
    };
    let handle = |fin: &mut Option<Finalizer>, b: u64, done: Option<Vec<Chunk>>| -> Result<()> {
        // The chunks merged here, beside the next block's trials, rather
        // than between the blocks, where the workers would wait for it.
        if let Some(Block { rows, means }) = done.map(Block::of) {
            if sw.task_model {
                let mut df = mean_frame(sw, &means)?;
                output::write_part(&parts.join(part_name(b, (si, sn), "mean")), &mut df)?;
            }
            if sw.request.timeseries {
                let mut ts = timeseries_frame(sw, &rows)?;
                // zstd, as the final table: a trajectory part is large, and
                // waits on disk for `merge` in a sharded run (lz4 made it
                // 1.6 times larger).
                output::write_parquet(
                    &parts.join(part_name(b, (si, sn), "timeseries")),
                    &mut ts,
                    None,
                )?;
            }
            if sw.has_interactions() {
                let mut df = interactions_frame(&rows)?;
                output::write_part(&parts.join(part_name(b, (si, sn), "interactions")), &mut df)?;
            }
            // The trials part last: its presence marks the block finished.
            let mut df = trials_frame(sw, &rows)?;
            output::write_part(&parts.join(part_name(b, (si, sn), "trials")), &mut df)?;
        }
        match fin {
            Some(f) => f.add_block(sw, &parts, b, sn),
            None => Ok(()),
        }
    };
    // The last block run or skipped, not yet handled.
    let mut prev: Option<(u64, Option<Vec<Chunk>>)> = None;
    let mut pending = pending.into_iter().peekable();
    for b in 0..n_blocks {
        if pending.next_if_eq(&b).is_none() {
            // Done before (resume): its parts are on disk.
            if let Some((pb, rows)) = prev.take() {
                pool.install(|| handle(&mut fin, pb, rows))?;
            }
            if sn > 1 {
                // A shard's exit code counts the failures of its earlier parts too.
                failed += failed_in_part(&parts.join(part_name(b, (si, sn), "trials")))?;
            }
            prev = Some((b, None));
            continue;
        }
        let trials: Vec<u64> = ((b * block)..((b + 1) * block).min(total))
            .filter(|t| t % sn == si)
            .collect();
        let chunks = trial_chunks(sw, &trials);
        let (handled, ran_chunks) = pool.install(|| {
            rayon::join(
                || match prev.take() {
                    Some((pb, rows)) => handle(&mut fin, pb, rows),
                    None => Ok(()),
                },
                || {
                    chunks
                        .par_iter()
                        .map_init(Scratch::default, |sc, chunk| {
                            run_chunk(sw, chunk, sc, &|| progress.inc(1))
                        })
                        .collect::<Vec<Chunk>>()
                },
            )
        });
        handled?;
        for (rows, _) in &ran_chunks {
            failed += rows.iter().filter(|r| r.outcome.stop.failed()).count() as u64;
            ran += rows.len() as u64;
        }
        prev = Some((b, Some(ran_chunks)));
    }
    if let Some((pb, rows)) = prev.take() {
        pool.install(|| handle(&mut fin, pb, rows))?;
    }
    progress.finish();
    if sn == 1 {
        let fin = match fin {
            Some(f) => f.finish(sw, out, &rf, opts.threads, start)?,
            None => finalize(sw, out, &rf, opts.threads, start)?,
        };
        return Ok(RunReport {
            trials_run: ran,
            trials_skipped: skipped,
            failed: fin,
            wall_s: start.elapsed().as_secs_f64(),
            finalized: true,
            already_complete: false,
        });
    }
    Ok(RunReport {
        trials_run: ran,
        trials_skipped: skipped,
        failed,
        wall_s: start.elapsed().as_secs_f64(),
        finalized: false,
        already_complete: false,
    })
}

/// Merge the parts of a sharded run in `dir` into the final tables.
///
/// # Errors
/// Missing run file or parts (exit 3), spec errors.
pub fn merge(dir: &Path, threads: usize) -> Result<RunReport> {
    let start = Instant::now();
    let run_path = dir.join(PARTS).join("run.json");
    let manifest = dir.join("manifest.json");
    // Nothing to merge: said before the lock, which would create the folder
    // (a mistyped path) or leave a lock file in it.
    if !dir.is_dir() {
        return Err(Error::io(
            dir,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such folder to merge"),
        ));
    }
    if crate::lock::held_by(dir).is_none() {
        return Err(Error::table(
            &run_path,
            format!(
                "missing: {} holds no shards of a sweep (run them with `ensemble sweep SPEC --shard I/N --out {}`, then merge)",
                dir.display(),
                dir.display()
            ),
        ));
    }
    let _lock = crate::lock::acquire(dir, crate::lock::LOCK_FILE, crate::lock::Mode::Exclusive)?;
    if let Some(kind) = crate::lock::held_by(dir).filter(|k| k != "sweep") {
        // A replay's or a tune's folder is not a merged sweep.
        return Err(Error::invalid(
            "DIR",
            format!(
                "{} holds {}, not the parts or tables of a sweep: merge joins the shards of `ensemble sweep --shard`",
                dir.display(),
                crate::lock::holding(&kind)
            ),
        ));
    }
    if manifest.exists() {
        // Already merged (perhaps killed before the parts were removed).
        let text = std::fs::read_to_string(&manifest).map_err(|e| Error::io(&manifest, e))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| Error::table(&manifest, e))?;
        remove_dir_if_present(&dir.join(PARTS))?;
        return Ok(RunReport {
            trials_run: 0,
            trials_skipped: v.get("trials").and_then(|x| x.as_u64()).unwrap_or(0),
            failed: v.get("failed_trials").and_then(|x| x.as_u64()).unwrap_or(0),
            wall_s: start.elapsed().as_secs_f64(),
            finalized: true,
            already_complete: true,
        });
    }
    let text = std::fs::read_to_string(&run_path).map_err(|e| Error::io(&run_path, e))?;
    let rf: RunFile = serde_json::from_str(&text).map_err(|e| Error::table(&run_path, e))?;
    // The spec's folder as the shards saw it, while it is there (a folder
    // moved or merged on another machine: the spec's path as given).
    let spec_dir = rf.spec_dir.as_deref().filter(|d| d.is_dir());
    let sw = Sweep::resolve_in(rf.request.clone(), spec_dir)?;
    if sw.run_key(rf.shards) != rf.key {
        return Err(Error::table(
            &run_path,
            "the parts were written by a different build or spec; rerun the shards",
        ));
    }
    let failed = finalize(&sw, dir, &rf, threads, start)?;
    Ok(RunReport {
        trials_run: 0,
        trials_skipped: sw.n_trials(),
        failed,
        wall_s: start.elapsed().as_secs_f64(),
        finalized: true,
        already_complete: false,
    })
}

/// The files a finished sweep adds to its folder.
const FINAL_FILES: [&str; 5] = [
    crate::output::schema::files::TRIALS,
    crate::output::schema::files::TIMESERIES,
    crate::output::schema::files::INTERACTIONS,
    crate::output::schema::files::SUMMARY,
    "manifest.json",
];

/// Finish a run from its parts: check that every part is there, then
/// [`Finalizer`] over all blocks.
fn finalize(sw: &Sweep, out: &Path, rf: &RunFile, threads: usize, start: Instant) -> Result<u64> {
    output::remove_stale_tmp(out, &FINAL_FILES)?;
    let parts = out.join(PARTS);
    let total = sw.n_trials();
    let n_blocks = total.div_ceil(rf.block);
    let sn = rf.shards;
    for b in 0..n_blocks {
        parts_present(sw, &parts, b, sn)?;
    }
    let mut fin = Finalizer::new(sw, out)?;
    for b in 0..n_blocks {
        fin.add_block(sw, &parts, b, sn)?;
    }
    fin.finish(sw, out, rf, threads, start)
}

/// Every part of block `b` (all `sn` shards) is on disk, or an error naming
/// the first one missing.
fn parts_present(sw: &Sweep, parts: &Path, b: u64, sn: u64) -> Result<()> {
    for si in 0..sn {
        for what in ["trials"]
            .into_iter()
            .chain(sw.request.timeseries.then_some("timeseries"))
            .chain(sw.task_model.then_some("mean"))
            .chain(sw.has_interactions().then_some("interactions"))
        {
            let p = parts.join(part_name(b, (si, sn), what));
            if !p.exists() {
                return Err(Error::table(
                    &p,
                    "missing part: a shard has not finished (run it, with --resume, then merge)",
                ));
            }
        }
    }
    Ok(())
}
