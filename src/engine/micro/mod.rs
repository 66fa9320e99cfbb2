//! The microscopic engine: point robots moving in a rectangular arena and
//! switching task when they meet robots of a collaborating task
//! (MODEL.md §7; the register entries AMB-12 to AMB-18 of §9).
//!
//! Why it exists: the macro-discrete SSA (§4, §6.3) assumes a well-mixed team
//! with mass-action rates. This engine realises the same channels through
//! encounters of moving robots, with radii calibrated so that the per-pair
//! encounter rate equals the SSA's per-pair rate (§7.3), and with the
//! population estimates of §7.4 (exact, or counted within a sensing radius).
//!
//! What it must not do: know about sweeps, files, threads or progress bars
//! (like every engine it takes prepared parameters, a seeded [`TrialRng`] and
//! a [`Recorder`] and returns an [`Outcome`]); use any other random source;
//! allocate inside the step loop (every buffer lives in [`MicroScratch`], is
//! sized on first use and reused across trials; the list of firing pairs only
//! grows when a step has more entries than any step before it).
//!
//! # One time step (simulation clock tau, reference clock t = s tau)
//! 1. Every robot moves `x += v dt (cos theta, sin theta)` (§7.1), then the
//!    walls act (`specular`: the position is reflected back into the box and
//!    the normal velocity component negated; `paper_rot90`, AMB-12: the
//!    position is clamped onto the wall and the heading turned by +pi/2 or
//!    -pi/2, whichever points inward for every wall touched, else reversed).
//!    With rotational noise `D_theta > 0` (AMB-16) the heading then turns by
//!    `sqrt(2 D_theta dt) Z`, `Z ~ N(0, 1)` (Box-Muller). Lévy runs and
//!    random waypoints (§14.2) are in `motion`, collisions in `collide`,
//!    calibration by simulation in `simulated`; busy robots (dwell times,
//!    §14.1) in `busy`; memory and communication of local estimates (§14.3)
//!    in `memory`.
//! 2. The estimates `Yhat` (§7.4) and `Y*(s tau)` at the step's end give the
//!    per-pair target rates (§7.3) and from them the radii, recomputed every
//!    step for controlled channels (AMB-17).
//! 3. Every pair of robots in different tasks with an active channel is
//!    tested with the interaction rule (§7.2) at the new positions `d_now`
//!    and the old ones `d_prev`; firing pairs are collected.
//! 4. The firing pairs are processed in a uniformly random order (§7.2): a
//!    pair is skipped if either robot already switched in this step, if its
//!    tasks no longer match those it fired with, or if the extinction floor
//!    forbids it (`reject` or `mask`: the losing task has count 1).
//! 5. The counts after the step are recorded at the output times the step
//!    ends (§7.5, §8): `rec.before(tau + dt / 2, n)`.
//!
//! # Channels, radii and rules (§7.2, AMB-13)
//! A pair of robots in tasks `(i, j)` has the channels `{(i,j), (j,i)} ∩ E`.
//! Under `calibration = consistent` the pair uses one radius, from the summed
//! per-pair rate `kappa_tot = sum_c kappa_c`, and a firing pair picks channel
//! c with probability `kappa_c / kappa_tot`. Under `calibration = paper`
//! (AMB-14) each channel has its own radius; the channels that satisfy the
//! rule qualify, and the pair picks one of them with probability proportional
//! to `|a_c|`.
//!
//! Per-pair targets (`consistent`): a fixed channel has `kappa = s |K| / N`
//! with the direction of the sign rule (§4); a controlled channel `(i, j)`
//! has `kappa = s |g_ij| |Y*_i(s tau) - Yhat_i| / (N Yhat_i)`, and a j-robot
//! becomes i when `g_ij (Y*_i - Yhat_i) > 0`, an i-robot becomes j when it is
//! negative (as in the controlled SSA, `engine::task`).
//!
//! Radius from the rate: `crossing` and `proximity` invert the crossing rate
//! `(vbar / pi) F'(r)` of [`calibration`]; `doi` inverts the `doi` rate.
//! `proximity` fires every step while a pair is inside its radius, so its
//! realised rates are far above the targets: it is the paper's rule, kept for
//! reproduction (§7.2). A target above the rate at the cap `r_cap` gets
//! `r_cap` and is counted in `saturated` (§7.3, AMB-18).
//!
//! # Choices where MODEL.md is silent (documented here)
//! * Under global estimation the only pairs searched are those of task pairs
//!   with both counts >= 1; `Yhat_i >= 1/N` then holds for every channel in
//!   use, so the zero-estimate rule only applies to local estimates.
//! * `calibration = paper` multiplies K and G by the time-scale factor s as
//!   everywhere else (the paper has s = 1, where this is its formula); its
//!   counts are global counts (`Yhat* = N Y*`) or the neighbourhood counts of
//!   the robot the estimator picks (`Ytilde* = Y* |N_a|`); `estimator = mean`
//!   averages the two robots' counts and neighbourhood sizes. A zero
//!   denominator (no partner counted) gives the cap radius, with the direction
//!   of the numerator; its weight in the channel choice is effectively
//!   infinite. The paper's rule is `interaction = proximity`; the other rules
//!   apply per channel with that channel's radius.
//! * `doi` under `calibration = paper`: the pair fires with probability
//!   `1 - exp(-lambda_D dt)` when at least one channel has the pair inside its
//!   radius, and picks among those channels.
//! * A robot switches at most once per step, and a robot whose task changed
//!   has switched, so the `switched` check also guarantees that both robots
//!   still hold the tasks the pair was collected with (a debug assertion).
//! * Local estimation: with `estimator = regulated` or `other` each robot's
//!   estimate gives the weights of the channels it sets (per robot, once per
//!   step, for the robots that sense a robot of the channel's other task),
//!   and per channel their maximum bounds the radius of every pair of that
//!   task pair; pairs beyond the bound are not evaluated. With `mean` every
//!   pair within the cap radius is evaluated from both robots' estimates.
//! * `saturated` counts task pairs and steps under both estimations: a task
//!   pair counts once in a step when its target exceeds the cap. Global: its
//!   one evaluation, for task pairs with both counts >= 1. Local: the task
//!   pairs that some robot senses (a robot of one task with one of the other
//!   within R), evaluated at the per-channel maxima over the robots'
//!   estimates (each robot's own estimate under `mean`), or with an evaluated
//!   pair above the cap. With R beyond the arena's diagonal every robot's
//!   estimate is the global one (a robot counting itself, without memory or
//!   communication), so both count the same.
//! * `floor = mask` acts like `reject` (no propensities to mask here): a pair
//!   whose losing task has count 1 is skipped, counted in `skipped_floor` and
//!   in `Outcome::blocked_events`.
//! * `Outcome::t_first_event` is the simulation time of the first step in
//!   which a firing pair was applied or blocked by the floor.
//! * The trial is `absorbing` (and the state held to the end) when no task
//!   pair with an active channel has both counts >= 1.
//! * Budgets: `max_events` counts applied plus floor-blocked pairs, checked
//!   after each step; the wall-clock budget is checked every 256 steps.
//! * The step must divide the output spacing (§8); [`Micro::check_grid`]
//!   checks a grid, and `v dt` must be below half the arena's side (one
//!   reflection per step).
//!
//! # Accuracy and its limits
//! The stationary encounter rate of the `crossing` rule matches its target
//! within its standard error (about 0.5%) for r from 0.25 to 4 in 18 x 18
//! (tests/micro.rs, `calibration_crossing_rate_matches_target`). The
//! well-mixed SSA is the limit of fast mixing and small radii: with
//! `rho pi r^2` of order 0.3 or reactions faster than a robot crosses the
//! arena, spatial correlations (recruits next to their recruiter; robots
//! near walls meeting fewer partners) lower the effective rate by several
//! percent (the depletion of §7.3).
//! * Neighbour search: a uniform cell grid, rebuilt every step by a stable
//!   counting sort that also reorders the robots' arrays (robots are
//!   anonymous: only counts are recorded). The sort is fused with the move:
//!   a step's layout is by the positions at its start, so every search
//!   widens its reach by `v dt`. Cells of side twice the mean spacing
//!   `sqrt(A / N)`, bins by (task, cell), and every task pair is searched
//!   from its less numerous task over a stencil sized for that pair's
//!   (largest) radius, so the cost follows the number of pairs near each
//!   other, not the largest radius times N. Local estimation uses the same
//!   layout and the same pair search (so the pairs meet in the same order
//!   and draw the same random numbers as under global estimation), after a
//!   pass that counts each robot's neighbourhood: over a Verlet list of the
//!   pairs within `R + skin`, made every K steps by identity (the skin is
//!   the most two robots can close in K steps), or directly over a stencil
//!   of reach `R + v dt` where the list would be too long; both give the
//!   same counts (`neighbours`).
//! * `d_prev` with specular walls and no rotational noise comes from time
//!   reversal (`reflect(x - v dt)` undoes a step exactly up to rounding), so
//!   the start-of-step positions are stored only for `paper_rot90` or
//!   `D_theta > 0`. Velocities are stored in single precision; positions and
//!   all distances are double precision.

mod busy;
pub mod calibration;
mod cell;
mod collide;
pub mod consistency;
mod counters;
mod explore;
mod grid;
mod memory;
mod motion;
mod neighbours;
mod observer;
mod radii;
mod realised;
mod resolve;
mod rules;
mod scratch;
mod search;
pub mod simulated;
mod spec;

use super::{Budget, Floor, Outcome, Recorder, StopReason};
use crate::error::{Error, Result};
use crate::model::ode::Trajectory;
use crate::rng::TrialRng;
use calibration::RateCurve;
use std::sync::Arc;

pub use counters::MicroCounters;
pub use observer::{MicroFrame, MicroObserver, NoObserver, Switch};
use radii::RadiusRule;
pub use realised::{ChannelRates, RateObserver};
use rules::Interact;
pub use scratch::MicroScratch;
pub use spec::{
    BusyMotion, Calibration, Collisions, CommunicationSpec, Estimation, Estimator, Interaction,
    MicroSpec, Motion, PaperSpeed, SimulatedSpec, Walls,
};

/// A channel: entry (i, j) of E.
#[derive(Debug, Clone, Copy)]
struct Chan {
    i: usize,
    j: usize,
    kind: ChanKind,
}

#[derive(Debug, Clone, Copy)]
enum ChanKind {
    /// Fixed entry: per-pair target `s |K| / N` (consistent), `s |K|`
    /// (paper), and the sign-rule direction.
    Fixed {
        kappa: f64,
        sk: f64,
        winner: usize,
        loser: usize,
    },
    /// Controlled entry with signed gain `g` (ODE units), its |K^c| at most
    /// `k_max` (infinite under the paper's law).
    Ctrl { g: f64, k_max: f64 },
}

/// A task pair {p, q} (p < q) with its one or two channels.
#[derive(Debug, Clone, Copy)]
struct Slot {
    p: usize,
    q: usize,
    ch: [usize; 2],
    nch: usize,
    /// Whether its radii change every step (a controlled channel).
    dynamic: bool,
}

const NO_SLOT: u32 = u32::MAX;

/// Above this per-step exploration probability scale `s m_j dt` a cell's
/// notes say that the step is coarse for its exploration.
pub const EXPLORE_STEP_NOTE: f64 = 0.05;

/// The microscopic engine of one cell, prepared once and shared read-only by
/// the cell's trials (MODEL.md §7).
#[derive(Debug, Clone)]
pub struct Micro {
    m: usize,
    n_total: usize,
    initial: Vec<i64>,
    s: f64,
    floor: Floor,
    lx: f64,
    ly: f64,
    area: f64,
    v: f64,
    dt: f64,
    walls: Walls,
    /// `sqrt(2 D_theta dt)`, 0 when ballistic.
    noise_sd: f64,
    /// Lévy runs or random waypoints (MODEL.md §14.2); `None`: ballistic or
    /// correlated random walk.
    walk: Option<motion::Walk>,
    /// Collision avoidance and the body radius (MODEL.md §14.2).
    collisions: Option<(spec::Collisions, f64)>,
    interaction: Interaction,
    /// `1 - exp(-lambda_D dt)`.
    p_doi: f64,
    calibration: Calibration,
    /// `calibration = "self_consistent"`: the iteration's settings (the
    /// engine's rule is then `Consistent`).
    self_consistent: Option<consistency::SelfConsistent>,
    /// The self-consistent correction, once measured.
    correction: Option<Arc<consistency::Correction>>,
    /// `calibration = "simulated"`: the measurement's settings (the engine's
    /// rule is then `Consistent`, its curve the measured one once
    /// [`Micro::calibrate_by_simulation`] ran).
    simulated: Option<simulated::SimulatedCfg>,
    /// The notes before the curve's (rebuilt with a measured curve).
    base_notes: Vec<String>,
    /// Whether sweeps watch the trials for their realised rates
    /// (`[micro] interactions`).
    observe: bool,
    /// `v_ij` of the paper calibration.
    v_paper: f64,
    estimation: Estimation,
    r_sense: f64,
    exclude_self: bool,
    estimator: Estimator,
    r_cap: f64,
    /// Inversion of the rate curve (consistent calibration).
    curve: RateCurve,
    chans: Vec<Chan>,
    slots: Vec<Slot>,
    /// `slot_of[i * m + j]`: the slot of tasks {i, j}, or `NO_SLOT`.
    slot_of: Vec<u32>,
    /// `chan_of[i * m + j]`: the channel of entry (i, j), or `NO_SLOT`.
    chan_of: Vec<u32>,
    any_dynamic: bool,
    reference: Option<Arc<Trajectory>>,
    // The cell grid.
    nx: usize,
    ny: usize,
    inv_cw_x: f64,
    inv_cw_y: f64,
    /// `v dt (1 + 1e-6)`: the layout of a step is that of its start, so
    /// searches widen their stencils by the largest displacement of one step
    /// (the factor covers the single-precision velocities).
    margin: f64,
    /// Local estimation counts its neighbourhoods over a Verlet list where
    /// it fits (see `neighbours`); `false` counts directly (the tests'
    /// reference).
    neighbour_list: bool,
    notes: Vec<String>,
    /// Spontaneous switching (MODEL.md §11.1), when the model explores.
    explore: Option<explore::MicroExplore>,
    /// Whether the `explored` counter is reported: with exploration, and in
    /// every cell of a sweep where some cell explores (one set of columns).
    explored_column: bool,
    /// Dwell times after a switch (MODEL.md §14.1), and whether a busy
    /// robot stands still.
    dwell: Option<crate::engine::dwell::Dwell>,
    busy_stop: bool,
    /// Local estimation with memory: `dt / tau_m` (MODEL.md §14.3).
    memory: Option<f64>,
    /// Local estimation with communication: the squared radius and the
    /// rounds per step.
    communication: Option<(f64, u32)>,
    /// Whether the `skipped_busy` counter is reported: with dwell times, and
    /// in every cell of a sweep where some cell has them.
    busy_column: bool,
}

impl Micro {
    /// Names of the engine's counters, in the order of `Outcome::counters`:
    /// `steps`; `fired` (firing pairs collected); `skipped_switched`,
    /// `skipped_floor` (firing pairs skipped, by reason);
    /// `saturated` (task pairs and steps whose target exceeded the cap, under
    /// both estimations: see the module docs); `saturated_steps` (steps
    /// with at least one); `zero_estimate` (channel evaluations under the
    /// zero-estimate rule of §7.4: per robot and channel it sets, among the
    /// robots that sense a robot of the channel's other task, or per
    /// evaluated pair with `estimator = mean`); `pairs_inside` (pair-steps
    /// with `d_now` below the pair's largest radius); `candidates` (local:
    /// pairs within the cap radius and the sensing radius).
    /// With exploration, `explored` follows: the spontaneous switches
    /// applied (those blocked by the floor are in `skipped_floor`). With
    /// dwell times, `skipped_busy` follows: firing pairs skipped because a
    /// robot was busy (MODEL.md §14.1).
    pub fn counter_names(&self) -> Vec<&'static str> {
        let mut v = MicroCounters::NAMES.to_vec();
        if self.explored_column {
            v.push("explored");
        }
        if self.busy_column {
            v.push("skipped_busy");
        }
        v
    }

    /// Add the exploration of MODEL.md §11.1 with rates `m_ij` (row-major,
    /// ODE units, zero diagonal).
    ///
    /// # Panics
    /// `rates` not `M * M` long (the model checked it).
    pub fn set_exploration(&mut self, rates: &[f64]) {
        assert_eq!(rates.len(), self.m * self.m, "exploration rates are M x M");
        self.explore = explore::MicroExplore::new(rates, self.m, self.s, self.dt);
        self.explored_column |= self.explore.is_some();
        // One exploration per robot and step: the law's error grows as
        // (s m_j dt)^2, so say where a step is coarse for it.
        if let Some((j, x)) = self
            .explore
            .as_ref()
            .map(explore::MicroExplore::coarsest)
            .filter(|&(_, x)| x > EXPLORE_STEP_NOTE)
        {
            self.notes.push(format!(
                "micro: a robot of task {j} explores with probability 1 - exp(-s m_j dt) per step, s m_j dt = {x:.3} (above {EXPLORE_STEP_NOTE}); at most one exploration per step (MODEL.md §11.1) errs by a fraction of order s m_j dt / 2 = {:.3} of the exploration rate: a smaller micro.dt reduces it",
                x / 2.0
            ));
        }
    }

    /// Report the `explored` counter (0 without exploration), so that the
    /// cells of one sweep share their columns.
    pub fn report_explored(&mut self) {
        self.explored_column = true;
    }

    /// Whether the cell reports `explored` ([`Micro::counter_names`]).
    pub fn reports_explored(&self) -> bool {
        self.explored_column
    }

    /// Report the `skipped_busy` counter (0 without dwell times), so that
    /// the cells of one sweep share their columns.
    pub fn report_busy(&mut self) {
        self.busy_column = true;
    }

    /// Whether the cell reports `skipped_busy` ([`Micro::counter_names`]).
    pub fn reports_busy(&self) -> bool {
        self.busy_column
    }

    /// Whether robots have dwell times (and the trials record busy counts).
    pub fn has_dwell(&self) -> bool {
        self.dwell.is_some()
    }

    /// [`Micro::counter_names`] as the plan's counter columns.
    pub fn counter_columns(&self) -> Vec<String> {
        self.counter_names().iter().map(|n| n.to_string()).collect()
    }

    /// Facts worth reporting once per cell: the arena's `kappa_max`, the cap,
    /// calibrated radii of the fixed task pairs, infeasible targets.
    pub fn notes(&self) -> Vec<String> {
        self.notes.clone()
    }

    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.m
    }
    /// Fleet size N.
    pub fn n_total(&self) -> usize {
        self.n_total
    }
    /// The time step.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// The initial counts (their sum is N).
    pub fn initial_counts(&self) -> &[i64] {
        &self.initial
    }
    /// The arena `[Lx, Ly]`.
    pub fn arena(&self) -> [f64; 2] {
        [self.lx, self.ly]
    }
    /// The self-consistent calibration's settings, if the cell asks for it
    /// (run it with [`Micro::calibrate`]).
    pub fn self_consistent(&self) -> Option<consistency::SelfConsistent> {
        self.self_consistent
    }
    /// Whether sweeps watch this cell's trials for their realised rates
    /// (`[micro] interactions`, default true).
    pub fn observes(&self) -> bool {
        self.observe
    }
    /// The robots' speed v.
    pub fn speed(&self) -> f64 {
        self.v
    }
    /// The time-scale factor s (reference time `t = s tau`).
    pub fn time_scale(&self) -> f64 {
        self.s
    }
    /// The population estimation.
    pub fn estimation(&self) -> Estimation {
        self.estimation
    }
    /// The sensing radius R (0 under global estimation unless given).
    pub fn sensing_radius(&self) -> f64 {
        self.r_sense
    }
    /// The controlled channels `(i, j)` with their signed gains (ODE units),
    /// in row-major order.
    pub fn gains(&self) -> Vec<((usize, usize), f64)> {
        self.chans
            .iter()
            .filter_map(|c| match c.kind {
                ChanKind::Ctrl { g, .. } => Some(((c.i, c.j), g)),
                ChanKind::Fixed { .. } => None,
            })
            .collect()
    }
    /// `law = "saturated"`: clip each controlled entry's |K^c_ij| to
    /// `k_max[i M + j]` (ODE units; `M * M` values, infinite where unclipped).
    ///
    /// # Errors
    /// The paper's calibration, whose radius formula has no saturated form.
    pub fn saturate(&mut self, k_max: &[f64]) -> Result<()> {
        let m = self.m;
        if self.calibration == Calibration::Paper {
            return Err(Error::invalid(
                "control.law",
                "\"saturated\" needs micro.calibration = \"consistent\" (the paper's radius formula has no saturated form)",
            ));
        }
        for c in &mut self.chans {
            if let ChanKind::Ctrl { k_max: km, .. } = &mut c.kind {
                *km = k_max[c.i * m + c.j];
            }
        }
        Ok(())
    }
    /// The radius cap in use.
    pub fn r_cap(&self) -> f64 {
        self.r_cap
    }
    /// The largest per-pair rate the calibration realises (at `r_cap`).
    pub fn kappa_cap(&self) -> f64 {
        self.curve.kappa_cap()
    }
    /// The consistent-calibration radius for a per-pair target rate (capped).
    pub fn radius_for_rate(&self, kappa: f64) -> f64 {
        self.curve.radius(kappa)
    }

    /// Check that the time step divides every output time (§8: the state is
    /// recorded after the step ending at each output time).
    ///
    /// # Errors
    /// An output time that is not a multiple of dt (`micro.dt`).
    pub fn check_grid(&self, grid: &[f64]) -> Result<()> {
        for &t in grid {
            let k = t / self.dt;
            if (k - k.round()).abs() > 1e-6 * k.abs().max(1.0) {
                return Err(Error::invalid(
                    "micro.dt",
                    format!(
                        "dt = {} does not divide the output time {t} (simulation clock)",
                        self.dt
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Simulate one trial to simulation time `tau_end` (MODEL.md §7).
    pub fn simulate(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut MicroScratch,
    ) -> Outcome {
        self.simulate_observed(tau_end, budget, rng, rec, sc, &mut NoObserver)
    }

    /// [`Micro::simulate`] with an observer of the initial state and of the
    /// state after every step. The trial (random numbers, outcome, recorded
    /// counts) is the same with any observer.
    pub fn simulate_observed<O: MicroObserver>(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut MicroScratch,
        obs: &mut O,
    ) -> Outcome {
        macro_rules! rules {
            ($($c:ident, $i:ident => $C:ty, $I:ty);*) => {
                match (self.calibration, self.interaction) {
                    $((Calibration::$c, Interaction::$i) => {
                        self.simulate_rules::<O, $C, $I>(tau_end, budget, rng, rec, sc, obs)
                    })*
                }
            };
        }
        rules!(
            Consistent, Crossing => radii::Consistent, rules::Crossing;
            Consistent, Proximity => radii::Consistent, rules::Proximity;
            Consistent, Doi => radii::Consistent, rules::Doi;
            SelfConsistent, Crossing => radii::Consistent, rules::Crossing;
            SelfConsistent, Proximity => radii::Consistent, rules::Proximity;
            SelfConsistent, Doi => radii::Consistent, rules::Doi;
            Simulated, Crossing => radii::Consistent, rules::Crossing;
            Simulated, Proximity => radii::Consistent, rules::Proximity;
            Simulated, Doi => radii::Consistent, rules::Doi;
            Paper, Crossing => radii::Paper, rules::Crossing;
            Paper, Proximity => radii::Paper, rules::Proximity;
            Paper, Doi => radii::Paper, rules::Doi
        )
    }

    /// [`Micro::simulate_observed`] compiled for one radius rule and one
    /// interaction rule.
    fn simulate_rules<O: MicroObserver, C: RadiusRule, I: Interact>(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut MicroScratch,
        obs: &mut O,
    ) -> Outcome {
        debug_assert!(C::KIND == self.calibration && I::KIND == self.interaction);
        let watch = budget.start();
        self.start_robots(self.tracks_ids::<O>(), rng, sc);
        rec.reset();
        let m = self.m;
        sc.counts.clear();
        sc.counts.extend_from_slice(&self.initial);
        sc.at_one.clear();
        sc.at_one.resize(m, 0.0);
        sc.counters = MicroCounters::default();
        if self.dwell.is_some() {
            sc.free_at.clear();
            sc.free_at.resize(self.n_total, 0);
        }
        sc.busy_cnt.clear();
        sc.busy_cnt.resize(m, 0);
        self.record(rec, sc, 0.5 * self.dt, 0);
        if O::ACTIVE {
            obs.start(&MicroFrame::new(0, 0.0, self.n_total, sc));
        }
        let n_steps = if tau_end > 0.0 {
            (tau_end / self.dt - 1e-9).ceil().max(0.0) as u64
        } else {
            0
        };
        // A task that starts empty is extinct at time 0 (MODEL.md §8), under
        // any floor.
        let empty = sc.counts[..m].iter().position(|&c| c == 0);
        let mut st = RunState {
            events: 0,
            blocked: 0,
            t_extinct: empty.map(|_| 0.0),
            extinct_task: empty,
            t_first: None,
            hint: 0,
            counts_changed: true,
            window: 0,
            explored: 0,
            skipped_busy: 0,
            wait_release: false,
        };
        let mut stop = StopReason::TEnd;
        let mut done = 0u64;
        for step in 1..=n_steps {
            if (st.counts_changed || st.wait_release)
                && self.explore.is_none()
                && !self.any_pair_active(&sc.counts)
            {
                // Busy robots are released with the time: the trial goes on
                // (with no switch) until none is left.
                st.wait_release = self.any_busy(sc, step - 1);
                if !st.wait_release {
                    stop = StopReason::Absorbing;
                    break;
                }
            }
            let tau = step as f64 * self.dt;
            for (a, &c) in sc.at_one.iter_mut().zip(&sc.counts) {
                if c == 1 {
                    *a += self.dt;
                }
            }
            if let Err(r) = self.step::<O, C, I>(step, tau, rng, sc, &mut st) {
                stop = r;
                done = step;
                break;
            }
            done = step;
            self.record(rec, sc, tau + 0.5 * self.dt, step);
            if O::ACTIVE {
                // The frame's busy counts are those after this step.
                self.count_busy(sc, step);
                obs.step(&MicroFrame::new(step, tau, self.n_total, sc));
            }
            if let Some(r) = watch.events(st.events + st.blocked) {
                stop = r;
                break;
            }
            if let Some(r) = watch.wall(step, 256) {
                stop = r;
                break;
            }
        }
        let span_steps = match stop {
            StopReason::TEnd | StopReason::Absorbing => {
                if rec.records_busy() {
                    self.count_busy(sc, done);
                }
                rec.fill_busy(&sc.counts, &sc.busy_cnt);
                n_steps
            }
            _ => done,
        };
        if stop == StopReason::Absorbing {
            // The state is held: add the remaining dwell at count 1.
            let rest = (n_steps - done) as f64 * self.dt;
            for (a, &c) in sc.at_one.iter_mut().zip(&sc.counts) {
                if c == 1 {
                    *a += rest;
                }
            }
        }
        let span = (span_steps as f64 * self.dt).max(f64::MIN_POSITIVE);
        Outcome {
            events: st.events,
            blocked_events: st.blocked,
            thinned: 0,
            stop,
            t_extinct: st.t_extinct.map(|t| t * self.s),
            extinct_task: st.extinct_task,
            time_at_one: sc.at_one.iter().map(|&d| (d / span).min(1.0)).collect(),
            final_state: sc.counts.clone(),
            t_first_event: st.t_first,
            counters: {
                let mut c = sc.counters.values().to_vec();
                if self.explored_column {
                    c.push(st.explored);
                }
                if self.busy_column {
                    c.push(st.skipped_busy);
                }
                c
            },
            detail: None,
        }
    }

    /// Whether the robots' identities move with the layout: for an active
    /// observer, and for local estimation's list of pairs.
    #[inline(always)]
    fn tracks_ids<O: MicroObserver>(&self) -> bool {
        O::ACTIVE
            || self.estimation == Estimation::Local
            || self.dwell.is_some()
            || self.walk.is_some()
    }

    /// Record the counts (and the busy counts, for a recorder that keeps
    /// them) at the output times before `t`, after step `step`.
    #[inline]
    fn record(&self, rec: &mut Recorder, sc: &mut MicroScratch, t: f64, step: u64) {
        if rec.records_busy() && rec.next_time() < t {
            if self.dwell.is_some() {
                self.count_busy(sc, step);
            }
            rec.before_busy(t, &sc.counts, &sc.busy_cnt);
        } else {
            rec.before(t, &sc.counts);
        }
    }

    /// Whether some task pair with a channel has both counts >= 1.
    fn any_pair_active(&self, counts: &[i64]) -> bool {
        self.slots
            .iter()
            .any(|sl| counts[sl.p] >= 1 && counts[sl.q] >= 1)
    }

    /// One time step (see the module docs). `Err` stops the trial.
    fn step<O: MicroObserver, C: RadiusRule, I: Interact>(
        &self,
        step: u64,
        tau: f64,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
        st: &mut RunState,
    ) -> std::result::Result<(), StopReason> {
        self.move_scatter::<O>(step, rng, sc);
        self.collide(sc);
        if let Some(r) = &self.reference {
            r.eval_hint(self.s * tau, &mut sc.ystar, &mut st.hint);
            if sc.ystar.iter().any(|y| !y.is_finite()) {
                return Err(StopReason::NonFinite);
            }
        }
        sc.fire.clear();
        let sat_before = sc.counters.saturated;
        match self.estimation {
            Estimation::Global => {
                // A new window of the self-consistent correction changes
                // the radii as a change of counts does.
                let window = self.correction_window(tau);
                let fresh = st.counts_changed || window != st.window;
                st.window = window;
                self.eval_global::<C>(sc, fresh, window)?;
                self.search_global::<C, I>(rng, sc);
            }
            Estimation::Local => {
                self.search_local::<C, I>(rng, sc)?;
            }
        }
        if sc.counters.saturated > sat_before {
            sc.counters.saturated_steps += 1;
        }
        sc.counters.steps += 1;
        st.counts_changed = false;
        self.resolve(step, tau, rng, sc, st);
        if let Some(ex) = &self.explore {
            self.explore_step(ex, step, tau, rng, sc, st);
        }
        Ok(())
    }
}

/// Per-trial state of [`Micro::simulate`].
struct RunState {
    events: u64,
    blocked: u64,
    t_extinct: Option<f64>,
    extinct_task: Option<usize>,
    t_first: Option<f64>,
    hint: usize,
    counts_changed: bool,
    /// The self-consistent correction's time window of the last step.
    window: usize,
    /// Exploration switches applied.
    explored: u64,
    /// Firing pairs skipped because a robot was busy (dwell times).
    skipped_busy: u64,
    /// No task pair is active but robots are busy: the absorbing test runs
    /// every step until they are released.
    wait_release: bool,
}

/// Example 1's payoff open loop at s = 0.01 on `spec`'s robots, starting
/// from `counts` (the tests' cell).
#[cfg(test)]
pub(super) fn example1_open(spec: &MicroSpec, counts: Vec<i64>) -> Micro {
    let k = [0.0, 0.0, 0.0, 2.0, 0.0, -0.2, -1.5, 0.4, 0.0];
    Micro::new(
        spec,
        3,
        &k,
        counts,
        0.01,
        Floor::Reject,
        vec![0.0; 9],
        vec![false; 9],
        None,
    )
    .expect("a valid cell")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::trial_rng;

    /// Every task change reaches an observer: replaying the frames' task
    /// changes (interaction switches, then explorations) from the initial
    /// tasks gives every step's tasks and the trial's event count, under
    /// global and local estimation.
    #[test]
    fn observers_see_exploration_switches() {
        struct Replay {
            task: Vec<u8>,
            changes: u64,
            explored: u64,
            ok: bool,
        }
        impl MicroObserver for Replay {
            fn start(&mut self, f: &MicroFrame<'_>) {
                self.task = vec![0; f.tasks.len()];
                for (l, &id) in f.ids.iter().enumerate() {
                    self.task[id as usize] = f.tasks[l];
                }
            }
            fn step(&mut self, f: &MicroFrame<'_>) {
                for sw in f.task_changes() {
                    self.ok &= self.task[sw.robot as usize] == sw.from;
                    self.task[sw.robot as usize] = sw.to;
                    self.changes += 1;
                }
                self.explored += f.explorations().count() as u64;
                for (l, &id) in f.ids.iter().enumerate() {
                    self.ok &= self.task[id as usize] == f.tasks[l];
                }
            }
        }
        for estimation in [Estimation::Global, Estimation::Local] {
            let spec = MicroSpec {
                estimation,
                sensing_radius: Some(5.0),
                ..MicroSpec::default()
            };
            let mut micro = example1_open(&spec, vec![11, 10, 31]);
            micro.set_exploration(&[0.0, 2.0, 2.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.0]);
            let grid = Arc::new(vec![0.0, 10.0]);
            let mut rec = Recorder::new(grid, 3);
            let mut sc = MicroScratch::default();
            let budget = Budget {
                max_events: u64::MAX,
                wall_s: None,
            };
            // Seeds enough that a robot explores at the layout index of an
            // earlier step's interaction switch in a step where no pair fires.
            for seed in 0..16 {
                let mut obs = Replay {
                    task: Vec::new(),
                    changes: 0,
                    explored: 0,
                    ok: true,
                };
                let mut rng = trial_rng(seed);
                let o =
                    micro.simulate_observed(10.0, budget, &mut rng, &mut rec, &mut sc, &mut obs);
                let at = format!("{estimation:?}, seed {seed}");
                assert!(obs.ok, "{at}: the replayed tasks differ from the frames'");
                assert_eq!(obs.changes, o.events, "{at}");
                assert!(obs.explored > 0, "{at}: no exploration in the trial");
                assert_eq!(o.counters.last(), Some(&obs.explored), "{at}");
            }
        }
    }

    /// The local estimation pass (§7.4): the mean neighbourhood size is
    /// `1 + (N - 1) F(R)` (self included), and a task-0 robot of MIC1's
    /// counts [2, 25, 25] estimates its own task at about 0.127 at R = 5
    /// (true fraction 0.038), the self-inclusion bias of §7.4.
    #[test]
    fn local_estimates_match_section_7_4() {
        let spec = MicroSpec {
            estimation: Estimation::Local,
            sensing_radius: Some(5.0),
            ..MicroSpec::default()
        };
        let micro = example1_open(&spec, vec![2, 25, 25]);
        let grid = Arc::new(vec![0.0, 0.01]);
        let mut rec = Recorder::new(grid, 3);
        let mut sc = MicroScratch::default();
        let budget = Budget {
            max_events: u64::MAX,
            wall_s: None,
        };
        let (mut size, mut own, mut n_size, mut n_own) = (0.0, 0.0, 0.0, 0.0);
        let trials = 4000;
        for t in 0..trials {
            let mut rng = trial_rng(t);
            // One step: the estimates are those of the step's positions
            // (tasks unchanged unless a pair fired, rare at s = 0.01).
            micro.simulate(0.01, budget, &mut rng, &mut rec, &mut sc);
            for a in 0..52 {
                size += sc.est_size[a] as f64;
                n_size += 1.0;
                if sc.task[a] == 0 && sc.stamp[a] == 0 {
                    own += sc.est_cnt[a * 3] as f64 / sc.est_size[a] as f64;
                    n_own += 1.0;
                }
            }
        }
        let mean_size = size / n_size;
        let expect = 1.0 + calibration::expected_neighbours(52, 5.0, 18.0, 18.0);
        assert!(
            (mean_size - expect).abs() < 0.05,
            "mean neighbourhood {mean_size:.3}, expected 1 + (N-1)F(R) = {expect:.3}"
        );
        let own = own / n_own;
        println!(
            "neighbourhood {mean_size:.3} (expected {expect:.3}); task-0 self-estimate {own:.4}"
        );
        assert!(
            (own - 0.127).abs() < 0.004,
            "task 0 estimates itself at {own:.4}, expected about 0.127"
        );
    }
}
