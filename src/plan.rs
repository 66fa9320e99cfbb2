//! From a typed spec to a prepared cell: the engine with its channels, the
//! output grid on both clocks, the reference samples for the metrics, budgets.
//! Prepared once per cell and shared (read-only) by the cell's trials.

use crate::engine::micro::{Micro, MicroObserver, MicroScratch};
use crate::engine::network::Network;
use crate::engine::task::{ChannelSpec, Control, Method, TaskSsa};
use crate::engine::{Budget, Floor, Outcome, Recorder};
use crate::error::{Error, Result};
use crate::model::ode::{solve_replicator, Tolerances, Trajectory};
use crate::model::{parse_entry_key, validate_simplex, Model};
use crate::rng::TrialRng;
use crate::spec::{
    CompareClock, EngineName, GainUnits, MethodName, MuMode, RateMode, ReferenceKind, Sampling,
    SignMode, Spec, SsaNetwork,
};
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
    /// Output times, reference clock.
    pub t_grid: Vec<f64>,
    /// Simulation end time.
    pub tau_end: f64,
    /// Y* at `t_grid`, M values per row (task models).
    pub reference: Option<Vec<f64>>,
    /// First output index of `rmse_late`.
    pub late_from: usize,
    /// Budgets.
    pub budget: Budget,
    /// Facts worth reporting (implied time scale, ...).
    pub notes: Vec<String>,
    /// Names of the engine's counters (`Outcome::counters`), for table columns.
    pub counters: Vec<String>,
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
        let late_from = t_grid.partition_point(|&t| t < late_at - 1e-12 * t_end);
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
                ] {
                    if present {
                        return Err(Error::invalid(
                            name,
                            format!("[{name}] applies to task models, not to a [network]"),
                        ));
                    }
                }
                let network = Network::from_spec(net)?;
                Ok(CellPlan {
                    counters: Vec::new(),
                    species: network.species.clone(),
                    engine: EnginePlan::Network(network),
                    model: None,
                    n_total: 0,
                    s: 1.0,
                    tau_grid: Arc::new(t_grid.clone()),
                    t_grid,
                    tau_end: t_end,
                    reference: None,
                    late_from,
                    budget,
                    notes: Vec::new(),
                })
            }
            (None, Some(ms)) => task_plan(
                spec,
                Model::from_spec(ms)?,
                t_end,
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

    /// The scratch's recorder, made for this cell's grid if it is not.
    fn recorder_in<'a>(&self, slot: &'a mut Option<Recorder>) -> &'a mut Recorder {
        let rec =
            slot.get_or_insert_with(|| Recorder::new(self.tau_grid.clone(), self.species.len()));
        if !Arc::ptr_eq(&rec_grid(rec), &self.tau_grid) {
            *rec = Recorder::new(self.tau_grid.clone(), self.species.len());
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
            if !expected.is_finite() {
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
        let bytes = (self.tau_grid.len() as u64)
            .saturating_mul(self.species.len() as u64)
            .saturating_mul(8);
        if bytes > WARN_TRAJECTORY_BYTES {
            w.push(format!(
                "{} output times x {} species: {} MB of trajectory per trial and worker thread; raise dt_out",
                self.tau_grid.len(),
                self.species.len(),
                bytes >> 20
            ));
        }
        w
    }

    /// Whether [`CellPlan::run_batch`] interleaves this cell's trials.
    pub fn interleaves(&self) -> bool {
        matches!(&self.engine, EnginePlan::Task(t) if t.interleaves(self.budget))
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
                let fresh = |r: &Recorder| Arc::ptr_eq(&rec_grid(r), &self.tau_grid);
                if scratch.lanes.len() != TaskSsa::LANES || !scratch.lanes.iter().all(fresh) {
                    scratch.lanes = (0..TaskSsa::LANES)
                        .map(|_| Recorder::new(self.tau_grid.clone(), self.species.len()))
                        .collect();
                }
                t.simulate_batch(
                    self.tau_end,
                    self.budget,
                    jobs,
                    &mut scratch.lanes,
                    &mut scratch.task,
                    &mut |id, o, _, rec| done(id, o, rec),
                );
            }
            _ => {
                for (id, mut rng) in jobs {
                    let o = self.run(&mut rng, scratch);
                    done(id, o, recorder(scratch));
                }
            }
        }
    }
}

fn rec_grid(rec: &Recorder) -> Arc<Vec<f64>> {
    rec.grid_arc()
}

/// The recorder of a scratch (after [`CellPlan::run`]).
pub fn recorder(scratch: &Scratch) -> &Recorder {
    scratch.rec.as_ref().expect("run() creates the recorder")
}

/// Initial counts from `[init]` (MODEL.md §4: floor, then largest remainders).
///
/// # Errors
/// Wrong length, negative counts, empty fleet, bad fractions.
pub fn initial_counts(spec: &Spec, model: &Model) -> Result<Vec<i64>> {
    let m = model.m;
    let init = spec.init.clone().unwrap_or_default();
    if let Some(c) = &init.counts {
        if init.n.is_some() || init.fractions.is_some() {
            return Err(Error::invalid(
                "init",
                "give either `counts` or `N` (with optional `fractions`), not both",
            ));
        }
        if c.len() != m {
            return Err(Error::invalid(
                "init.counts",
                format!("has {} entries but the model has {m} tasks", c.len()),
            ));
        }
        if let Some((i, v)) = c.iter().enumerate().find(|(_, &v)| v < 0) {
            return Err(Error::invalid(
                "init.counts",
                format!("entry {i} is negative ({v})"),
            ));
        }
        // Checked: entries near i64::MAX must not wrap into a small fleet.
        let total = c.iter().try_fold(0i64, |s, &v| s.checked_add(v));
        if total == Some(0) {
            return Err(Error::invalid("init.counts", "the fleet is empty"));
        }
        if total.is_none_or(|t| t > MAX_FLEET) {
            return Err(Error::invalid(
                "init.counts",
                format!("a fleet of more than {MAX_FLEET} robots is not supported"),
            ));
        }
        return Ok(c.clone());
    }
    let n = init
        .n
        .ok_or_else(|| Error::invalid("init", "give `counts` or `N`"))?;
    if !(1..=MAX_FLEET).contains(&n) {
        return Err(Error::invalid(
            "init.N",
            format!("must be in 1..={MAX_FLEET}, got {n}"),
        ));
    }
    let y = init.fractions.clone().unwrap_or_else(|| model.y0.clone());
    validate_simplex(&y, m, "init.fractions")?;
    Ok(counts_from_fractions(n, &y))
}

/// `n_i = floor(N Y_i)`, the remainder to the largest fractional parts, ties
/// to the lower index.
pub fn counts_from_fractions(n: i64, y: &[f64]) -> Vec<i64> {
    let raw: Vec<f64> = y.iter().map(|&v| v * n as f64).collect();
    let mut c: Vec<i64> = raw.iter().map(|v| v.floor() as i64).collect();
    let mut rem = n - c.iter().sum::<i64>();
    let mut order: Vec<usize> = (0..y.len()).collect();
    order.sort_by(|&a, &b| {
        let fa = raw[a] - raw[a].floor();
        let fb = raw[b] - raw[b].floor();
        fb.total_cmp(&fa).then(a.cmp(&b))
    });
    let mut q = 0;
    while rem > 0 {
        c[order[q % order.len()]] += 1;
        rem -= 1;
        q += 1;
    }
    c
}

/// Parse a table of matrix entries keyed "ij" or "i,j": each must be an edge,
/// finite, and named once (two spellings of one entry are an error).
fn entries(
    map: &std::collections::BTreeMap<String, f64>,
    m: usize,
    edges: &[(usize, usize)],
    topic: &str,
) -> Result<Vec<(usize, usize, f64, String)>> {
    let mut out: Vec<(usize, usize, f64, String)> = Vec::new();
    for (key, &v) in map {
        let (i, j) = parse_entry_key(key, m, topic)?;
        if !edges.contains(&(i, j)) {
            return Err(Error::invalid(
                format!("{topic}.{key}"),
                format!("({i},{j}) is not an edge of the task graph (K_ij = 0)"),
            ));
        }
        if !v.is_finite() {
            return Err(Error::invalid(
                format!("{topic}.{key}"),
                format!("must be finite, got {v}"),
            ));
        }
        if let Some(prev) = out.iter().find(|e| (e.0, e.1) == (i, j)) {
            return Err(Error::invalid(
                format!("{topic}.{key}"),
                format!("entry ({i},{j}) is also given as `{}`", prev.3),
            ));
        }
        out.push((i, j, v, key.clone()));
    }
    Ok(out)
}

fn task_plan(
    spec: &Spec,
    model: Model,
    t_end: f64,
    t_grid: Vec<f64>,
    late_from: usize,
    budget: Budget,
) -> Result<CellPlan> {
    let m = model.m;
    let initial = initial_counts(spec, &model)?;
    let n_total: i64 = initial.iter().sum();
    let nf = n_total as f64;
    let ssa = spec.ssa.clone().unwrap_or_default();
    let micro_spec = match spec.engine {
        EngineName::Micro => {
            if spec.ssa.is_some() {
                return Err(Error::invalid("ssa", "[ssa] applies to engine = \"ssa\"; the micro engine takes time_scale and floor in [micro]"));
            }
            Some(spec.micro.clone().unwrap_or_default())
        }
        EngineName::Ssa => {
            if spec.micro.is_some() {
                return Err(Error::invalid("micro", "[micro] needs engine = \"micro\""));
            }
            None
        }
    };
    let scale_topic = if micro_spec.is_some() {
        "micro.time_scale"
    } else {
        "ssa.time_scale"
    };
    let mut notes = Vec::new();
    let edges = model.edges();
    let entry_name = |i: usize, j: usize| {
        if m <= 10 {
            format!("{i}{j}")
        } else {
            format!("{i},{j}")
        }
    };
    // Gains (checked even when the controller is switched off).
    let mut controlled = vec![false; m * m];
    let mut g = vec![0.0; m * m];
    if let Some(c) = &spec.control {
        for (i, j, v, key) in entries(&c.gains, m, &edges, "control.gains")? {
            if v < 0.0 {
                return Err(Error::invalid(
                    format!("control.gains.{key}"),
                    format!("gains are non-negative, got {v}"),
                ));
            }
            let mut gv = if c.gain_units == GainUnits::PerPair {
                nf * v
            } else {
                v
            };
            if c.sign_mode == SignMode::Signed {
                gv *= model.kij(i, j).signum();
            }
            g[i * m + j] = gv;
            controlled[i * m + j] = true;
        }
        if c.mu_mode == MuMode::Gain {
            // Every other entry of E is multiplied by the feedback factor too.
            for &(i, j) in &edges {
                if !controlled[i * m + j] {
                    g[i * m + j] = model.kij(i, j);
                    controlled[i * m + j] = true;
                }
            }
        }
    }
    let control = spec.control.clone().filter(|c| c.enabled != Some(false));
    if control.is_none() {
        controlled.iter_mut().for_each(|c| *c = false);
    }
    // Explicit per-pair rates, for the uncontrolled edges.
    let mut explicit = vec![f64::NAN; m * m];
    if ssa.rates == RateMode::Explicit {
        for (i, j, c, key) in entries(&ssa.pair_rates, m, &edges, "ssa.pair_rates")? {
            if c < 0.0 {
                return Err(Error::invalid(
                    format!("ssa.pair_rates.{key}"),
                    format!("rate {c} must be non-negative"),
                ));
            }
            if controlled[i * m + j] {
                return Err(Error::invalid(
                    format!("ssa.pair_rates.{key}"),
                    "the edge is controlled: its rate comes from control.gains",
                ));
            }
            explicit[i * m + j] = c;
        }
    } else if let Some(k) = ssa.pair_rates.keys().next() {
        return Err(Error::invalid(
            format!("ssa.pair_rates.{k}"),
            "per-pair rates need ssa.rates = \"explicit\"",
        ));
    }
    // Time scale.
    let time_scale = match &micro_spec {
        Some(ms) => ms.time_scale,
        None => ssa.time_scale,
    };
    let s = match time_scale {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            return Err(Error::invalid(
                scale_topic,
                format!("must be positive, got {s}"),
            ))
        }
        Some(s) => s,
        None if ssa.rates == RateMode::Explicit => {
            let implied: Vec<f64> = edges
                .iter()
                .filter(|&&(i, j)| explicit[i * m + j].is_finite())
                .map(|&(i, j)| nf * explicit[i * m + j] / model.kij(i, j).abs())
                .collect();
            if implied.is_empty() {
                1.0
            } else {
                let s0 = implied[0];
                if implied.iter().any(|&v| (v - s0).abs() > 1e-6 * s0.abs()) {
                    return Err(Error::invalid(
                        "ssa.pair_rates",
                        format!("the implied time scales N c_ij / |K_ij| differ ({implied:?}); set ssa.time_scale"),
                    ));
                }
                notes.push(format!("implied time scale s = N c / |K| = {s0:.6}"));
                s0
            }
        }
        None => 1.0,
    };
    if spec.compare_clock == CompareClock::Simulation
        && control.is_some()
        && (s - 1.0).abs() > 1e-12
    {
        return Err(Error::invalid(
            "compare_clock",
            "\"simulation\" compares Y(tau) with Y*(tau), but the controller tracks Y*(s tau): with control, use the reference clock or ssa.time_scale = 1",
        ));
    }
    let pair_c = |i: usize, j: usize| -> Result<f64> {
        if ssa.rates == RateMode::Explicit {
            let c = explicit[i * m + j];
            if c.is_nan() {
                return Err(Error::invalid(
                    format!("ssa.pair_rates.{}", entry_name(i, j)),
                    "missing: explicit rates need a per-pair value for every uncontrolled edge",
                ));
            }
            Ok(c)
        } else {
            Ok(s * model.kij(i, j).abs() / nf)
        }
    };
    let floor: Floor = ssa.floor;
    // The controller, shared by both networks.
    let mut ctl = None;
    if let Some(c) = &control {
        if c.gains.is_empty() {
            return Err(Error::invalid(
                "control.gains",
                "no gains: give at least one, keyed \"ij\", or set control.enabled = false",
            ));
        }
        let lambda = model.lipschitz_bound();
        let h = c.lookahead.unwrap_or(0.02 / (s * lambda));
        if !(h.is_finite() && h > 0.0) {
            return Err(Error::invalid(
                "control.lookahead",
                format!("must be positive, got {h}"),
            ));
        }
        let reference = Arc::new(
            solve_replicator(&model.k, m, &model.y0, t_end, Tolerances::default())
                .map_err(|e| reference_failed(e, "the controller's reference", &model.k, m))?,
        );
        let method = match c.method {
            MethodName::Extrande => Method::Extrande { h },
            MethodName::Frozen => Method::Frozen { h },
        };
        ctl = Some(Control {
            reference,
            lambda,
            method,
        });
    }
    let floor = match &micro_spec {
        Some(ms) => ms.floor.unwrap_or_default(),
        None => floor,
    };
    let mut counters: Vec<String> = Vec::new();
    let engine = if let Some(ms) = &micro_spec {
        let reference = ctl.map(|c| c.reference);
        let micro = Micro::new(ms, m, &model.k, initial, s, floor, g, controlled, reference)
            .map_err(|e| match e {
                Error::Invalid { topic, msg }
                    if !topic.starts_with("micro") && topic != "model" =>
                {
                    Error::invalid(format!("micro.{topic}"), msg)
                }
                other => other,
            })?;
        counters = micro
            .counter_names()
            .iter()
            .map(|n| n.to_string())
            .collect();
        notes.extend(micro.notes());
        EnginePlan::Micro(micro)
    } else {
        EnginePlan::Task(match ssa.network {
            SsaNetwork::Triadic => {
                if ssa.rates == RateMode::Explicit {
                    return Err(Error::invalid(
                        "ssa.rates",
                        "explicit per-pair rates apply to the pairwise network",
                    ));
                }
                let wr = ssa.triadic_sampling == Sampling::WithReplacement;
                if !wr && n_total < 3 {
                    return Err(Error::invalid(
                        "init",
                        format!(
                        "the triadic network with distinct sampling needs N >= 3, got {n_total}"
                    ),
                    ));
                }
                match ctl {
                    None => TaskSsa::triadic(&model, initial, s, floor, wr),
                    Some(ctl) => TaskSsa::triadic_controlled(
                        &model, initial, s, floor, wr, g, controlled, ctl,
                    ),
                }
            }
            SsaNetwork::Pairwise => {
                let mut channels = Vec::new();
                for r in model.pair_reactions() {
                    let (i, j) = r.entry;
                    if controlled[i * m + j] {
                        channels.push(ChannelSpec::Ctrl {
                            i,
                            j,
                            g: g[i * m + j],
                        });
                    } else {
                        channels.push(ChannelSpec::Pair {
                            c: pair_c(i, j)?,
                            winner: r.winner,
                            loser: r.loser,
                        });
                    }
                }
                TaskSsa::new(m, initial, &channels, s, floor, ctl)
            }
        })
    };
    // Clocks and reference samples.
    let (tau_grid, tau_end) = match spec.compare_clock {
        CompareClock::Reference => (t_grid.iter().map(|&t| t / s).collect::<Vec<_>>(), t_end / s),
        CompareClock::Simulation => (t_grid.clone(), t_end),
    };
    let ref_traj: Trajectory = match spec.reference {
        ReferenceKind::Replicator => {
            solve_replicator(&model.k, m, &model.y0, t_end, Tolerances::default())
                .map_err(|e| reference_failed(e, "the replicator reference", &model.k, m))?
        }
        ReferenceKind::PairwiseMeanField => {
            let mf = model.pairwise_mean_field();
            solve_replicator(&mf.k, m, &model.y0, t_end, Tolerances::default())
                .map_err(|e| reference_failed(e, "the pairwise mean-field reference", &mf.k, m))?
        }
    };
    let mut reference = vec![0.0; t_grid.len() * m];
    let mut hint = 0;
    for (k, &t) in t_grid.iter().enumerate() {
        ref_traj.eval_hint(t, &mut reference[k * m..(k + 1) * m], &mut hint);
    }
    if let EnginePlan::Micro(mi) = &engine {
        mi.check_grid(&tau_grid)?;
    }
    Ok(CellPlan {
        counters,
        species: model.tasks.clone(),
        engine,
        model: Some(model),
        n_total,
        s,
        tau_grid: Arc::new(tau_grid),
        t_grid,
        tau_end,
        reference: Some(reference),
        late_from,
        budget,
        notes,
    })
}

/// A reference ODE that cannot be integrated, as an error about the model that
/// names its largest payoff entry (a `model.params` value such as 1e300 is the
/// usual cause).
fn reference_failed(e: Error, what: &str, k: &[f64], m: usize) -> Error {
    match e {
        Error::Numerical { msg, .. } => {
            let (q, big) = k.iter().enumerate().fold((0, 0.0f64), |acc, (q, v)| {
                if v.abs() > acc.1 {
                    (q, v.abs())
                } else {
                    acc
                }
            });
            Error::invalid(
                "model",
                format!(
                    "{what} Y*(t) cannot be integrated ({msg}); the largest payoff entry is |K_{}{}| = {big:e} (set by model.params or model.payoff): use smaller rates, or a shorter t_end",
                    q / m,
                    q % m
                ),
            )
        }
        other => other,
    }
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
