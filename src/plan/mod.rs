//! From a typed spec to a prepared cell: the engine with its channels, the
//! output grid on both clocks, the reference samples for the metrics, budgets.
//! Prepared once per cell and shared (read-only) by the cell's trials.

pub mod peer;
pub mod reference;
mod task;

use task::task_plan;
pub use task::{counts_from_fractions, initial_counts, model_reference, reference_dwell};

use crate::engine::micro::{Micro, MicroObserver, MicroScratch};
use crate::engine::network::Network;
use crate::engine::task::TaskSsa;
use crate::engine::{Budget, Outcome, Recorder};
use crate::error::{Error, Result};
use crate::model::Model;
use crate::rng::TrialRng;
use crate::spec::{EngineName, ReferenceSpec, Spec};
use std::sync::Arc;

/// Default end time (reference clock), MODEL.md §8.
pub const DEFAULT_T_END: f64 = 100.0;
/// Default output spacing (reference clock), MODEL.md §8.
pub const DEFAULT_DT_OUT: f64 = 0.1;
/// Largest fleet: keeps every product of two counts within i64.
pub const MAX_FLEET: i64 = 1_000_000_000;
/// Default event budget per trial.
pub const DEFAULT_MAX_EVENTS: u64 = 1_000_000_000;

/// The engine of a cell.
// One per cell, made once and read by every trial: its size does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum EnginePlan {
    /// A task model on the task SSA.
    Task(TaskSsa),
    /// A general reaction network.
    Network(Network),
    /// Point-particle robots.
    Micro(Micro),
}

/// Per-worker scratch for any engine.
#[derive(Debug, Default)]
pub struct Scratch {
    task: crate::engine::task::Scratch,
    props: Vec<f64>,
    micro: MicroScratch,
    rec: Option<Recorder>,
    /// The recorders of [`CellPlan::run_batch`]'s lanes.
    lanes: Vec<Recorder>,
}

/// A prepared cell.
#[derive(Debug, Clone)]
pub struct CellPlan {
    /// The engine.
    pub engine: EnginePlan,
    /// Names of the recorded species (task names for task models).
    pub species: Vec<String>,
    /// The model, for task models.
    pub model: Option<Model>,
    /// Fleet size (task models), else 0.
    pub n_total: i64,
    /// Time-scale factor s.
    pub s: f64,
    /// Output times, simulation clock.
    pub tau_grid: Arc<Vec<f64>>,
    /// The times a trial records its state at: `tau_grid`, or none where
    /// nothing reads the trajectory ([`CellPlan::skip_trajectory`]).
    rec_grid: Arc<Vec<f64>>,
    /// Output times, reference clock.
    pub t_grid: Vec<f64>,
    /// Simulation end time.
    pub tau_end: f64,
    /// Y* at `t_grid`, M values per row (task models).
    pub reference: Option<Vec<f64>>,
    /// A reference given as data (table or expression): what it is.
    pub reference_info: Option<reference::ReferenceInfo>,
    /// First output index of `rmse_late`.
    pub late_from: usize,
    /// Budgets.
    pub budget: Budget,
    /// Facts worth reporting (implied time scale, ...).
    pub notes: Vec<String>,
    /// Names of the engine's counters (`Outcome::counters`), for table columns.
    pub counters: Vec<String>,
    /// A micro cell's pairwise SSA peer (`[micro] ssa_peer`), once run.
    pub peer: Option<peer::Peer>,
    /// Whether the trials record busy robots per task (dwell times,
    /// MODEL.md §14.1; every cell of a sweep where some cell has them).
    pub records_busy: bool,
}

impl CellPlan {
    /// Build a cell from its typed spec.
    ///
    /// # Errors
    /// Any invalid field; the message names it.
    pub fn new(spec: &Spec) -> Result<CellPlan> {
        let t_end = spec.t_end.unwrap_or(DEFAULT_T_END);
        let dt_out = spec.dt_out.unwrap_or(DEFAULT_DT_OUT);
        if !(t_end.is_finite() && t_end > 0.0) {
            return Err(Error::invalid(
                "t_end",
                format!("must be positive and finite, got {t_end}"),
            ));
        }
        if !(dt_out.is_finite() && dt_out > 0.0 && dt_out <= t_end) {
            return Err(Error::invalid(
                "dt_out",
                format!("must be in (0, t_end], got {dt_out}"),
            ));
        }
        let kmax = (t_end / dt_out).round();
        if (kmax * dt_out - t_end).abs() > 1e-9 * t_end {
            return Err(Error::invalid(
                "dt_out",
                format!("t_end = {t_end} is not a multiple of dt_out = {dt_out}"),
            ));
        }
        if kmax > 1e7 {
            return Err(Error::invalid("dt_out", "more than 10^7 output times"));
        }
        let t_grid: Vec<f64> = (0..=kmax as usize).map(|k| k as f64 * dt_out).collect();
        let budget = Budget {
            max_events: spec.max_events.unwrap_or(DEFAULT_MAX_EVENTS).max(1),
            wall_s: spec.wall_budget_s,
        };
        if let Some(w) = spec.wall_budget_s {
            if !(w > 0.0) {
                return Err(Error::invalid("wall_budget_s", "must be positive"));
            }
        }
        let late_at = spec.late_from.unwrap_or(t_end / 2.0);
        if !(late_at.is_finite() && (0.0..=t_end).contains(&late_at)) {
            return Err(Error::invalid(
                "late_from",
                format!("must be in [0, t_end = {t_end}], got {late_at}"),
            ));
        }
        // The grid's tolerance: its times may fall 1e-9 t_end short of the
        // multiples of dt_out (a late_from at t_end keeps the last time).
        let late_from = t_grid.partition_point(|&t| t < late_at - 1e-9 * t_end);
        match (&spec.network, &spec.model) {
            (Some(_), Some(_)) => Err(Error::invalid(
                "network",
                "give either [network] or [model], not both",
            )),
            (None, None) => Err(Error::invalid(
                "model",
                "no model: give a [model] table (or a [network])",
            )),
            (Some(net), None) => {
                for (present, name) in [
                    (spec.init.is_some(), "init"),
                    (spec.ssa.is_some(), "ssa"),
                    (spec.control.is_some(), "control"),
                    (spec.micro.is_some(), "micro"),
                    (spec.reference != ReferenceSpec::default(), "reference"),
                ] {
                    if present {
                        return Err(Error::invalid(
                            name,
                            format!("[{name}] applies to task models, not to a [network]"),
                        ));
                    }
                }
                if spec.engine != EngineName::Ssa {
                    return Err(Error::invalid(
                        "engine",
                        "a [network] runs on the SSA (engine = \"ssa\"); the micro engine runs task models",
                    ));
                }
                let network = Network::from_spec(net)?;
                Ok(CellPlan {
                    counters: Vec::new(),
                    records_busy: false,
                    peer: None,
                    species: network.species.clone(),
                    engine: EnginePlan::Network(network),
                    model: None,
                    n_total: 0,
                    s: 1.0,
                    tau_grid: Arc::new(t_grid.clone()),
                    rec_grid: Arc::new(t_grid.clone()),
                    t_grid,
                    tau_end: t_end,
                    reference: None,
                    reference_info: None,
                    late_from,
                    budget,
                    notes: Vec::new(),
                })
            }
            (None, Some(ms)) => task_plan(
                spec,
                Model::from_spec(ms)?,
                t_end,
                dt_out,
                t_grid,
                late_from,
                budget,
            ),
        }
    }

    /// Number of recorded species.
    pub fn n_species(&self) -> usize {
        self.species.len()
    }

    /// A recorder for this cell's grid (keeping busy counts where the
    /// cell's trials record them).
    fn new_recorder(&self) -> Recorder {
        let rec = Recorder::new(self.rec_grid.clone(), self.species.len());
        if self.records_busy {
            rec.with_busy()
        } else {
            rec
        }
    }

    /// Whether `rec` is a recorder of this cell's.
    fn fits(&self, rec: &Recorder) -> bool {
        Arc::ptr_eq(&rec_grid(rec), &self.rec_grid)
            && (rec.records_busy() == self.records_busy || self.rec_grid.is_empty())
    }

    /// The scratch's recorder, made for this cell if it is not.
    fn recorder_in<'a>(&self, slot: &'a mut Option<Recorder>) -> &'a mut Recorder {
        let rec = slot.get_or_insert_with(|| self.new_recorder());
        if !self.fits(rec) {
            *rec = self.new_recorder();
        }
        rec
    }

    /// One trial of a micro cell with an observer of its initial state and of
    /// every step (the trial, its draws, outcome and recorded counts, is the
    /// same with any observer), under `budget`; the trajectory is left in the
    /// scratch's recorder. `None` for an engine without observers (the SSA
    /// and network engines).
    pub fn run_observed<O: MicroObserver>(
        &self,
        budget: Budget,
        rng: &mut TrialRng,
        scratch: &mut Scratch,
        obs: &mut O,
    ) -> Option<Outcome> {
        let EnginePlan::Micro(mi) = &self.engine else {
            return None;
        };
        let rec = self.recorder_in(&mut scratch.rec);
        Some(mi.simulate_observed(self.tau_end, budget, rng, rec, &mut scratch.micro, obs))
    }

    /// Run one trial; the trajectory is left in the scratch's recorder.
    pub fn run(&self, rng: &mut TrialRng, scratch: &mut Scratch) -> Outcome {
        let rec = self.recorder_in(&mut scratch.rec);
        match &self.engine {
            EnginePlan::Task(t) => {
                t.simulate(self.tau_end, self.budget, rng, rec, &mut scratch.task)
            }
            EnginePlan::Network(n) => {
                n.simulate(self.tau_end, self.budget, rng, rec, &mut scratch.props)
            }
            EnginePlan::Micro(mi) => {
                mi.simulate(self.tau_end, self.budget, rng, rec, &mut scratch.micro)
            }
        }
    }
}

/// A trial whose recorded trajectory needs more than this many bytes is
/// warned about before the run (each worker thread holds one).
pub const WARN_TRAJECTORY_BYTES: u64 = 256 << 20;

impl CellPlan {
    /// Warnings about the work one trial of this cell will take, from what is
    /// known before any trial runs: events expected at the starting rate
    /// against `max_events`, and the size of the recorded trajectory.
    pub fn work_warnings(&self) -> Vec<String> {
        let mut w = Vec::new();
        let rate = match &self.engine {
            EnginePlan::Task(t) => Some(t.initial_rate()),
            EnginePlan::Network(n) => Some(n.initial_rate()),
            EnginePlan::Micro(_) => None,
        };
        if let Some(a0) = rate {
            let expected = a0 * self.tau_end;
            if a0 == f64::NEG_INFINITY {
                w.push(
                    "the formula law's K^c at the starting state is above control.rate_bound: trials will end as rate_bound (failed)"
                        .to_string(),
                );
            } else if !expected.is_finite() {
                w.push(format!(
                    "the starting event rate is {a0:e} per unit time: trials will end as non_finite"
                ));
            } else if expected > self.budget.max_events as f64 {
                w.push(format!(
                    "about {expected:.3e} events per trial at the starting rate ({a0:.3e} per unit time over {} time units), more than max_events = {}: trials will likely end as max_events (failed)",
                    self.tau_end, self.budget.max_events
                ));
            } else if expected > 1e8 {
                w.push(format!(
                    "about {expected:.3e} events per trial at the starting rate: each trial will take minutes"
                ));
            }
        }
        let bytes = (self.rec_grid.len() as u64)
            .saturating_mul(self.species.len() as u64)
            .saturating_mul(8);
        if bytes > WARN_TRAJECTORY_BYTES {
            w.push(format!(
                "{} output times x {} species: {} MB of trajectory per trial and worker thread; raise dt_out",
                self.rec_grid.len(),
                self.species.len(),
                bytes >> 20
            ));
        }
        w
    }

    /// Whether [`CellPlan::run_batch`] interleaves this cell's trials.
    pub fn interleaves(&self) -> bool {
        match &self.engine {
            EnginePlan::Task(t) => t.interleaves(self.budget),
            EnginePlan::Network(n) => n.interleaves(self.budget),
            EnginePlan::Micro(_) => false,
        }
    }

    /// Run a batch of trials of this cell on one thread. Each job is a
    /// caller's id and the trial's generator; `done` receives the id, the
    /// outcome and the trajectory, exactly as [`CellPlan::run`] would have
    /// left them, in the order the trials finish. Open-loop pairwise SSA
    /// cells interleave several trials ([`TaskSsa::simulate_batch`]), which
    /// fires more events per second than one trial at a time.
    pub fn run_batch(
        &self,
        jobs: &mut dyn Iterator<Item = (usize, TrialRng)>,
        scratch: &mut Scratch,
        done: &mut dyn FnMut(usize, Outcome, &Recorder),
    ) {
        match &self.engine {
            EnginePlan::Task(t) => {
                let lanes = self.lane_recorders(&mut scratch.lanes, TaskSsa::LANES);
                t.simulate_batch(
                    self.tau_end,
                    self.budget,
                    jobs,
                    lanes,
                    &mut scratch.task,
                    &mut |id, o, _, rec| done(id, o, rec),
                );
            }
            EnginePlan::Network(n) => {
                let lanes = self.lane_recorders(&mut scratch.lanes, Network::LANES);
                n.simulate_batch(
                    self.tau_end,
                    self.budget,
                    jobs,
                    lanes,
                    &mut scratch.props,
                    &mut |id, o, _, rec| done(id, o, rec),
                );
            }
            EnginePlan::Micro(_) => {
                for (id, mut rng) in jobs {
                    let o = self.run(&mut rng, scratch);
                    done(id, o, recorder(scratch));
                }
            }
        }
    }
}

impl CellPlan {
    /// A general network's cell whose sweep writes no timeseries: nothing
    /// reads its trials' trajectories (they have no tracking metrics), so
    /// they record none. The trials, their draws and every table are the
    /// same.
    pub fn skip_trajectory(&mut self) {
        if matches!(self.engine, EnginePlan::Network(_)) {
            self.rec_grid = Arc::new(Vec::new());
        }
    }
}

fn rec_grid(rec: &Recorder) -> Arc<Vec<f64>> {
    rec.grid_arc()
}

impl CellPlan {
    /// `count` recorders on this cell's grid in `lanes` (made anew when
    /// they are not).
    fn lane_recorders<'a>(&self, lanes: &'a mut Vec<Recorder>, count: usize) -> &'a mut [Recorder] {
        if lanes.len() != count || !lanes.iter().all(|r| self.fits(r)) {
            *lanes = (0..count).map(|_| self.new_recorder()).collect();
        }
        lanes
    }
}

/// The recorder of a scratch (after [`CellPlan::run`]).
pub fn recorder(scratch: &Scratch) -> &Recorder {
    scratch.rec.as_ref().expect("run() creates the recorder")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn largest_remainder() {
        assert_eq!(
            counts_from_fractions(102, &[0.2, 0.2, 0.6]),
            vec![21, 20, 61]
        );
        assert_eq!(
            counts_from_fractions(10, &[0.25, 0.25, 0.25, 0.25]),
            vec![3, 3, 2, 2]
        );
        assert_eq!(
            counts_from_fractions(50, &[0.1, 0.2, 0.4, 0.3]),
            vec![5, 10, 20, 15]
        );
    }
}
