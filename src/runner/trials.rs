//! Running the trials of a block: chunks of one cell, each trial's seed,
//! engine run and row, and the ensemble-mean parts of task models.

use crate::engine::micro::RateObserver;
use crate::engine::{Outcome, Recorder};
use crate::metrics;
use crate::plan::{recorder, EnginePlan, Scratch};
use crate::rng::{trial_rng, trial_seed};
use crate::sweep::{MeanPart, Sweep, TrialRow};
use std::time::Instant;

/// Trials per unit of parallel work: consecutive trials of one cell, so that
/// an engine that interleaves trials ([`crate::plan::CellPlan::run_batch`]) has enough of
/// them, and few enough that the pool balances its threads.
pub(super) const CHUNK: usize = 32;

/// The trials of a block cut into chunks of at most [`CHUNK`] trials, each of
/// one cell.
pub(super) fn trial_chunks(sw: &Sweep, trials: &[u64]) -> Vec<Vec<u64>> {
    let mut out: Vec<Vec<u64>> = Vec::new();
    for &t in trials {
        match out.last_mut() {
            Some(c) if c.len() < CHUNK && c[0] / sw.replicates == t / sw.replicates => c.push(t),
            _ => out.push(vec![t]),
        }
    }
    out
}

/// Run a chunk of trials of one cell on this thread, in trial order; `tick`
/// is called as each finishes. An engine that interleaves trials runs the
/// chunk as one batch: its trials then share the thread's time, and each
/// trial's `wall_s` is the batch's wall time in proportion to its SSA steps.
/// Otherwise trials run one by one and `wall_s` is each trial's own.
pub(super) fn run_chunk(
    sw: &Sweep,
    chunk: &[u64],
    sc: &mut Scratch,
    tick: &dyn Fn(),
) -> (Vec<TrialRow>, Option<MeanPart>) {
    let Some(&first) = chunk.first() else {
        return (Vec::new(), None);
    };
    let cell = (first / sw.replicates) as usize;
    let plan = &sw.cells[cell].plan;
    let mut mean = sw.task_model.then(|| MeanPart::new(sw, cell));
    if !plan.interleaves() {
        let rows = chunk
            .iter()
            .map(|&t| {
                let row = run_trial(sw, t, sc, mean.as_mut());
                tick();
                row
            })
            .collect();
        return (rows, mean);
    }
    let seeds: Vec<u64> = chunk.iter().map(|&t| trial_seed_of(sw, t)).collect();
    let mut rows: Vec<Option<TrialRow>> = vec![None; chunk.len()];
    let mut jobs = seeds.iter().enumerate().map(|(i, &s)| (i, trial_rng(s)));
    let t0 = Instant::now();
    // Time spent on the rows (metrics, copies), not on the trials.
    let mut aside = 0.0;
    plan.run_batch(&mut jobs, sc, &mut |i, outcome, rec| {
        let t1 = Instant::now();
        rows[i] = Some(trial_row(sw, chunk[i], outcome, rec, 0.0, mean.as_mut()));
        tick();
        aside += t1.elapsed().as_secs_f64();
    });
    let wall = (t0.elapsed().as_secs_f64() - aside).max(0.0);
    let mut rows: Vec<TrialRow> = rows
        .into_iter()
        .map(|r| r.expect("a batch finishes every job"))
        .collect();
    let steps = |r: &TrialRow| (r.outcome.events + r.outcome.blocked_events) as f64;
    let total: f64 = rows.iter().map(steps).sum();
    for r in &mut rows {
        r.wall_s = if total > 0.0 {
            wall * steps(r) / total
        } else {
            wall / chunk.len() as f64
        };
    }
    (rows, mean)
}

/// The seed of trial `t` (master seed, cell key, replicate).
pub(super) fn trial_seed_of(sw: &Sweep, t: u64) -> u64 {
    let cell = &sw.cells[(t / sw.replicates) as usize];
    trial_seed(sw.seed, &cell.key, t % sw.replicates)
}

/// Run one trial (seeded from the master seed, the cell key and the replicate).
pub(super) fn run_trial(
    sw: &Sweep,
    t: u64,
    sc: &mut Scratch,
    mean: Option<&mut MeanPart>,
) -> TrialRow {
    let mut rng = trial_rng(trial_seed_of(sw, t));
    let t0 = Instant::now();
    let plan = &sw.cells[(t / sw.replicates) as usize].plan;
    // A micro trial is watched for its realised rates (the same trial).
    let (outcome, interactions) = match &plan.engine {
        EnginePlan::Micro(mi) if mi.observes() => {
            let mut obs = RateObserver::new(mi);
            let o = plan
                .run_observed(plan.budget, &mut rng, sc, &mut obs)
                .expect("a micro plan runs observed");
            (o, obs.rows())
        }
        _ => (plan.run(&mut rng, sc), Vec::new()),
    };
    let wall_s = t0.elapsed().as_secs_f64();
    let mut row = trial_row(sw, t, outcome, recorder(sc), wall_s, mean);
    row.interactions = interactions;
    row
}

/// The row of trial `t` from its outcome and trajectory.
pub(super) fn trial_row(
    sw: &Sweep,
    t: u64,
    mut outcome: Outcome,
    rec: &Recorder,
    wall_s: f64,
    mean: Option<&mut MeanPart>,
) -> TrialRow {
    let cell = &sw.cells[(t / sw.replicates) as usize];
    let replicate = (t % sw.replicates) as u32;
    let seed = trial_seed_of(sw, t);
    let tracking = match mean {
        Some(m) => m.record_scored(&cell.plan, &mut outcome, rec),
        None => metrics::score(&cell.plan, &mut outcome, rec),
    };
    let width = rec.recorded() * cell.plan.n_species();
    let counts = sw.request.timeseries.then(|| rec.counts[..width].to_vec());
    let busy = (sw.request.timeseries && sw.records_busy()).then(|| rec.busy[..width].to_vec());
    let busy_mean = sw
        .records_busy()
        .then(|| busy_fraction_mean(&rec.busy[..width], cell.plan.n_species(), cell.plan.n_total));
    TrialRow {
        cell_id: cell.id,
        replicate,
        seed,
        outcome,
        tracking,
        wall_s,
        counts,
        busy,
        busy_mean,
        interactions: Vec::new(),
    }
}

/// The busy fraction (all tasks' busy robots over N) averaged over the
/// recorded rows of `busy` (`m` tasks per row; NaN without a row).
fn busy_fraction_mean(busy: &[i64], m: usize, n_total: i64) -> f64 {
    let rows = busy.len() / m.max(1);
    if rows == 0 || n_total <= 0 {
        return f64::NAN;
    }
    // Exact in integers up to the division: the sum over rows and tasks.
    let total: i128 = busy.iter().map(|&b| b as i128).sum();
    total as f64 / rows as f64 / n_total as f64
}

/// A finished block: its rows and the per-cell sums of its trajectories.
pub(super) struct Block {
    pub(super) rows: Vec<TrialRow>,
    pub(super) means: Vec<MeanPart>,
}

/// A chunk's rows and its cell's ensemble-mean sums, as [`run_chunk`] gives
/// them.
pub(super) type Chunk = (Vec<TrialRow>, Option<MeanPart>);

impl Block {
    /// The block of a run's chunks, in trial order: their rows, and one mean
    /// part per cell (a cell's chunks are adjacent).
    pub(super) fn of(chunks: Vec<Chunk>) -> Block {
        let mut rows = Vec::with_capacity(chunks.iter().map(|(r, _)| r.len()).sum());
        let mut means: Vec<MeanPart> = Vec::new();
        for (r, m) in chunks {
            rows.extend(r);
            if let Some(m) = m {
                match means.last_mut() {
                    Some(last) if last.cell == m.cell => last.add(&m),
                    _ => means.push(m),
                }
            }
        }
        Block { rows, means }
    }
}
