//! The final tables from the parts, block by block in block order (during
//! a run or at a merge): the same bytes either way, and the manifest last.

use super::{part_name, parts_present, RunFile, PARTS};
use crate::error::{Error, Result};
use crate::output;
use crate::output::mixing::{self, MixingAcc};
use crate::output::parts::PartBlock;
use crate::output::schema::{files, mean_part, trials};
use crate::output::summary::{peer_columns, summary_frame, summary_metrics, CellAcc};
use crate::output::tables::{interactions_frame, timeseries_frame, trials_frame};
use crate::output::StreamWriter;
use crate::sweep::Sweep;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// At most this many failed trials' messages go into the manifest.
pub(super) const MAX_FAILURES: usize = 10;
/// At most this many cells' well-mixedness warnings go to stderr.
const MAX_WARNINGS: usize = 5;

/// The final tables built block by block, in block order: each block's parts
/// are appended to trials.parquet (and timeseries.parquet) and folded into
/// the per-cell accumulators of summary.parquet. The same bytes whether the
/// blocks come during the run ([`super::run`]) or afterwards ([`super::merge`]).
pub(super) struct Finalizer {
    pub(super) trials_path: PathBuf,
    pub(super) meta: crate::output::TableMeta,
    pub(super) tw: StreamWriter,
    pub(super) tsw: Option<StreamWriter>,
    pub(super) names: Vec<String>,
    pub(super) m: usize,
    pub(super) k1: usize,
    pub(super) acc: Vec<CellAcc>,
    pub(super) failed: u64,
    /// The first failed trials' `stop_detail` messages.
    pub(super) failures: Vec<String>,
    /// A micro sweep's interactions table and its diagnostic.
    pub(super) iw: Option<(StreamWriter, MixingAcc)>,
}

impl Finalizer {
    pub(super) fn new(sw: &Sweep, out: &Path) -> Result<Finalizer> {
        let meta = sw.table_meta();
        let trials_path = out.join(files::TRIALS);
        let tw = StreamWriter::create(&trials_path, Some(meta.clone()))?;
        let tsw = if sw.request.timeseries {
            Some(StreamWriter::create(
                &out.join(files::TIMESERIES),
                Some(meta.clone()),
            )?)
        } else {
            None
        };
        let iw = if sw.has_interactions() {
            Some((
                StreamWriter::create(&out.join(files::INTERACTIONS), Some(meta.clone()))?,
                MixingAcc::new(sw),
            ))
        } else {
            None
        };
        let names = summary_metrics(sw);
        let m = sw.species.len();
        let k1 = sw.cells[0].plan.t_grid.len();
        let acc: Vec<CellAcc> = sw
            .cells
            .iter()
            .map(|_| CellAcc::new(names.len(), sw.task_model, k1, m))
            .collect();
        Ok(Finalizer {
            trials_path,
            meta,
            tw,
            tsw,
            names,
            m,
            k1,
            acc,
            failed: 0,
            failures: Vec::new(),
            iw,
        })
    }

    /// Append block `b` (all `sn` shards' parts).
    pub(super) fn add_block(&mut self, sw: &Sweep, parts: &Path, b: u64, sn: u64) -> Result<()> {
        parts_present(sw, parts, b, sn)?;
        let files = |what: &str| -> Vec<PathBuf> {
            (0..sn)
                .map(|si| parts.join(part_name(b, (si, sn), what)))
                .collect()
        };
        let block = PartBlock::load(&files("trials"), [trials::CELL_ID, trials::REPLICATE])?;
        let v = block.trials_view(&self.names, sw.task_model, &self.trials_path)?;
        for r in 0..v.cells.len() {
            let extinct = v.extinct.as_ref().is_some_and(|e| e[r]);
            self.acc[v.cells[r] as usize].add_trial(
                v.failed[r],
                extinct,
                v.metrics.iter().map(|c| c[r]),
                sw.task_model,
            );
            self.failed += v.failed[r] as u64;
        }
        if self.failures.len() < MAX_FAILURES {
            for (c, r, m) in block.stop_details(&self.trials_path)? {
                if self.failures.len() < MAX_FAILURES {
                    self.failures.push(format!("cell {c} replicate {r}: {m}"));
                }
            }
        }
        self.tw.write_block(&block)?;
        if sw.task_model {
            let mean = PartBlock::load(&files("mean"), [trials::CELL_ID, mean_part::K])?
                .mean_view(self.m)?;
            for r in 0..mean.cells.len() {
                self.acc[mean.cells[r] as usize].add_mean(
                    mean.k[r] as usize,
                    mean.n[r],
                    mean.sums.iter().map(|s| s[r]),
                    mean.sq.iter().map(|s| s[r]),
                );
            }
        }
        if let Some((w, mix)) = self.iw.as_mut() {
            let ib = PartBlock::load(&files("interactions"), [trials::CELL_ID, trials::REPLICATE])?;
            mix.add_block(&ib)?;
            w.write_block(&ib)?;
        }
        if let Some(w) = self.tsw.as_mut() {
            let ts = PartBlock::load(&files("timeseries"), [trials::CELL_ID, trials::REPLICATE])?;
            w.write_block(&ts)?;
        }
        Ok(())
    }

    /// The summary and the manifest; the parts are removed. Returns the
    /// number of failed trials.
    pub(super) fn finish(
        mut self,
        sw: &Sweep,
        out: &Path,
        rf: &RunFile,
        threads: usize,
        start: Instant,
    ) -> Result<u64> {
        let total = sw.n_trials();
        let sn = rf.shards;
        let parts = out.join(PARTS);
        let (names, m, k1, meta, failed) = (
            std::mem::take(&mut self.names),
            self.m,
            self.k1,
            self.meta.clone(),
            self.failed,
        );
        let mut acc = std::mem::take(&mut self.acc);
        let empty = trials_frame(sw, &[])?;
        self.tw.finish(Some(&empty))?;
        if let Some(w) = self.tsw {
            w.finish(Some(&timeseries_frame(sw, &[])?))?;
        }
        let mut summary = summary_frame(sw, &names, &mut acc, m, k1)?;
        let mut notes: Vec<String> = sw
            .cells
            .iter()
            .flat_map(|c| {
                c.plan
                    .notes
                    .iter()
                    .map(move |n| format!("cell {}: {n}", c.id))
            })
            .collect();
        let mut warnings = Vec::new();
        if let Some((w, mix)) = self.iw.take() {
            w.finish(Some(&interactions_frame(&[])?))?;
            let cells = mix.finish(sw);
            summary
                .hstack_mut(&mixing::columns(&cells))
                .map_err(|e| Error::table(files::SUMMARY, e))?;
            for (c, x) in sw.cells.iter().zip(&cells) {
                if let Some(x) = x {
                    notes.push(format!("cell {}: {}", c.id, x.note()));
                    if !x.well_mixed {
                        warnings.push(format!("cell {}: {}", c.id, x.note()));
                    }
                }
            }
        }
        if sw.cells.iter().any(|c| c.plan.peer.is_some()) {
            summary
                .hstack_mut(&peer_columns(sw, &acc))
                .map_err(|e| Error::table(files::SUMMARY, e))?;
        }
        let lna = sw.spec.lna == Some(true);
        if lna {
            let cells = crate::output::lna::sweep_lna(sw)?;
            summary
                .hstack_mut(&crate::output::lna::summary_columns(&cells, &acc, m, k1))
                .map_err(|e| Error::table(files::SUMMARY, e))?;
            crate::output::lna::write(out, &cells, m, Some(&meta))?;
        }
        output::write_parquet(&out.join(files::SUMMARY), &mut summary, Some(&meta))?;
        // Manifest last: its presence marks a finished run.
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let mut manifest = serde_json::json!({
            "name": sw.name,
            "run_key": rf.key,
            "cells": sw.cells.len(),
            "trials": total,
            "failed_trials": failed,
            "grid_axes": sw.grid.keys(),
            "timeseries": sw.request.timeseries,
            "shards": sn,
            "block_trials": rf.block,
            "threads": if threads == 0 { rayon::current_num_threads() } else { threads },
            "finished_unix_s": now,
            "finalize_wall_s": start.elapsed().as_secs_f64(),
            "notes": notes,
            "tables": {
                "trials": files::TRIALS,
                "interactions": if sw.has_interactions() { Some(files::INTERACTIONS) } else { None },
                "summary": files::SUMMARY,
                "timeseries": if sw.request.timeseries { Some(files::TIMESERIES) } else { None },
            },
        });
        if lna {
            manifest["tables"]["lna"] = serde_json::json!(files::LNA);
        }
        if let Some(obj) = manifest.as_object_mut() {
            if sw.stop_details() {
                obj.insert("failures".into(), serde_json::json!(self.failures));
            }
            obj.extend(sw.provenance().manifest_fields());
        }
        output::write_atomic(
            &out.join("manifest.json"),
            serde_json::to_string_pretty(&manifest)
                .unwrap_or_default()
                .as_bytes(),
        )?;
        // The renames of the tables and the manifest reach the disk before
        // the parts they were made from go.
        output::sync_dir(out)?;
        std::fs::remove_dir_all(&parts).map_err(|e| Error::io(&parts, e))?;
        for w in warnings.iter().take(MAX_WARNINGS) {
            eprintln!("warning: {w}");
        }
        if warnings.len() > MAX_WARNINGS {
            eprintln!(
                "warning: {} more cells outside the well-mixed regime (manifest.json, notes)",
                warnings.len() - MAX_WARNINGS
            );
        }
        Ok(failed)
    }
}
