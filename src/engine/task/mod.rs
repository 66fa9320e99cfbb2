//! The SSA of task models: the paper's pairwise network (MODEL.md §4), the
//! triadic imitation network whose mean field is exactly the replicator (§5),
//! and the controlled pairwise network (§6.3) simulated exactly by Extrande
//! thinning (Voliotis, Thomas, Grima and Bowsher 2016) or by the paper's
//! frozen-rate approximation.
//!
//! Time: the engine runs on the simulation clock tau; the reference is
//! evaluated at t = s * tau.

use super::{Budget, Floor, Outcome, Recorder, StopReason, Watch};
use crate::model::ode::Trajectory;
use crate::rng::TrialRng;
use std::sync::Arc;

use extrande::{ExtrandeTable, PairChans};
use pair::{pair_kernel, PairTable};

mod busy;
mod direct;
mod extrande;
mod frozen;
mod lna;
mod pair;
mod rates;
#[cfg(test)]
mod tests;
mod triadic;

/// Why a trial whose total rate `a0` is not finite stops: `rate_bound` for
/// -inf (a formula law above the user's `rate_bound`), else `non_finite`.
fn not_finite(a0: f64) -> StopReason {
    if a0 == f64::NEG_INFINITY {
        StopReason::RateBound
    } else {
        StopReason::NonFinite
    }
}

/// Which stochastic network realises the task model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NetworkKind {
    /// The paper's pairwise reactions (mean field: replicator with K - K^T).
    Pairwise,
    /// Triadic imitation (mean field: the replicator with K).
    Triadic {
        /// Model and context robots drawn from all N robots, focal included.
        with_replacement: bool,
    },
}

/// How the time-varying controlled propensities are simulated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Method {
    /// Exact thinning with look-ahead `h` (simulation time).
    Extrande {
        /// Look-ahead horizon in simulation time.
        h: f64,
    },
    /// The paper's approximation: Y* frozen between events. `h` is the time
    /// step used to move on when every propensity is 0.
    Frozen {
        /// Step used when the frozen total propensity is 0.
        h: f64,
    },
}

/// The feedback part of a controlled network.
#[derive(Debug, Clone)]
pub struct Control {
    /// The reference trajectory Y*(t) on the reference clock.
    pub reference: Arc<Trajectory>,
    /// Lipschitz bound of Y* (reference clock).
    pub lambda: f64,
    /// The exact or approximate method.
    pub method: Method,
    /// `law = "saturated"`: the bound on `|K^c_ij|` (ODE units) of each
    /// entry, `M * M` values (infinite where unclipped); empty under the
    /// paper's law.
    pub k_max: Vec<f64>,
    /// `law = "expression"`: K^c_ij as a formula (pairwise network only).
    pub formula: Option<Arc<crate::model::law::ExprLaw>>,
    /// `control.rate_bound`: |K^c_ij| at most this (ODE units) wherever
    /// the formula's range has no bound; a candidate above it stops the trial
    /// as `rate_bound`.
    pub rate_bound: Option<f64>,
}

impl Control {
    /// The saturation of entry (i, j) (infinite if none).
    pub fn k_max(&self, i: usize, j: usize, m: usize) -> f64 {
        self.k_max.get(i * m + j).copied().unwrap_or(f64::INFINITY)
    }
}

#[derive(Debug, Clone, Copy)]
enum Rate {
    /// Mass action `c * n_winner * n_loser`.
    Pair { c: f64, winner: usize, loser: usize },
    /// Controlled entry (i, j) with signed gain `g` (already times s):
    /// `|g| |N Y*_i - n_i| n_j / N [n_i >= 1]`, evaluated as
    /// `gn |N Y*_i - n_i| n_j` with `gn = |g| / N`; saturated at
    /// `cn n_i n_j` with `cn = s k_max / N` (infinite for the paper's law,
    /// where the minimum leaves the product as it is).
    Ctrl {
        i: usize,
        j: usize,
        g: f64,
        gn: f64,
        cn: f64,
    },
    /// Controlled entry (i, j) under `law = "expression"`: `s |K^c_ij|
    /// n_i n_j / N` with K^c from the formula, `g` the signed gain in ODE
    /// units; its direction is the sign of K^c.
    CtrlExpr { i: usize, j: usize, g: f64 },
    /// Exploration (MODEL.md §11): a `loser` robot becomes `winner` on its
    /// own, `c * n_loser` with `c = s m_ij`.
    Explore { c: f64, winner: usize, loser: usize },
    /// Triadic l -> i, with the weights row of (i, l).
    Triad { i: usize, l: usize, w: usize },
    /// Controlled triadic l -> i (payoff K^c(t, n/N) of §6.1 in §5's channel).
    TriadCtrl { i: usize, l: usize },
}

/// A task-model SSA, prepared once per cell and shared by its trials.
#[derive(Debug, Clone)]
pub struct TaskSsa {
    m: usize,
    n_total: i64,
    initial: Vec<i64>,
    chans: Vec<Rate>,
    floor: Floor,
    s: f64,
    /// What the network itself needs beyond its channels.
    net: Net,
    /// The feedback part of a controlled network.
    feedback: Option<Feedback>,
    /// Dwell times (MODEL.md §14.1): the release rate `s / d` of a busy
    /// robot (simulation clock); see [`TaskSsa::with_dwell`].
    release: Option<f64>,
}

/// The data of one kind of network.
#[derive(Debug, Clone)]
enum Net {
    /// The pairwise network (§4, controlled §6.3). `fast`: its open-loop
    /// channels in plain arrays, when the fast paths apply.
    Pairwise { fast: Option<PairTable> },
    /// The triadic imitation network (§5), open or controlled.
    Triadic(Triad),
}

/// The triadic network's data.
#[derive(Debug, Clone)]
struct Triad {
    /// Model and context robots drawn from all N robots, focal included.
    with_replacement: bool,
    /// Open loop: the weights `s * (K_ij - K_lj)_+`, M values per (i, l) row.
    weights: Vec<f64>,
    /// `1 / N^2` with replacement, else `1 / ((N - 1)(N - 2))`.
    norm: f64,
    /// Controlled: signed gains (0 off C), the mask of C, fixed K0 (empty
    /// in open loop).
    g: Vec<f64>,
    c: Vec<bool>,
    k0: Vec<f64>,
    /// `law = "saturated"`: `|K^c_ij| <= k_max[ij]` (empty under the
    /// paper's law).
    k_max: Vec<f64>,
}

/// A controlled network's reference and method, with Extrande's bounds of
/// the reference piece by piece (simulation clock).
#[derive(Debug, Clone)]
struct Feedback {
    control: Control,
    xtab: Option<Arc<ExtrandeTable>>,
    /// The channels of a pairwise network as its Extrande loop reads them
    /// (`None` for a triadic one).
    pair: Option<PairChans>,
}

impl Feedback {
    fn new(control: Control, s: f64, nf: f64, chans: &[Rate]) -> Feedback {
        Feedback {
            xtab: ExtrandeTable::of(&control, s, nf),
            control,
            pair: PairChans::of(chans),
        }
    }
}

/// A channel spec for [`TaskSsa::new`].
#[derive(Debug, Clone, Copy)]
pub enum ChannelSpec {
    /// Fixed pairwise channel with per-pair constant `c`.
    Pair {
        /// Per-pair constant (simulation time).
        c: f64,
        /// Task gaining a robot.
        winner: usize,
        /// Task losing a robot.
        loser: usize,
    },
    /// Controlled entry (i, j) with signed gain (ODE units).
    Ctrl {
        /// Row.
        i: usize,
        /// Column.
        j: usize,
        /// Signed gain in ODE units.
        g: f64,
    },
}

/// Scratch buffers reused across trials of one worker.
#[derive(Debug, Default, Clone)]
pub struct Scratch {
    cum: Vec<f64>,
    win: Vec<usize>,
    lose: Vec<usize>,
    ystar: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// Busy robots per task (dwell times).
    busy: Vec<i64>,
}

impl TaskSsa {
    /// The pairwise or controlled network from explicit channels.
    pub fn new(
        m: usize,
        initial: Vec<i64>,
        channels: &[ChannelSpec],
        s: f64,
        floor: Floor,
        control: Option<Control>,
    ) -> TaskSsa {
        let nf = initial.iter().sum::<i64>() as f64;
        let chans: Vec<Rate> = channels
            .iter()
            .map(|c| match *c {
                ChannelSpec::Pair { c, winner, loser } => Rate::Pair { c, winner, loser },
                ChannelSpec::Ctrl { i, j, g }
                    if control.as_ref().is_some_and(|c| c.formula.is_some()) =>
                {
                    Rate::CtrlExpr { i, j, g }
                }
                ChannelSpec::Ctrl { i, j, g } => Rate::Ctrl {
                    i,
                    j,
                    g: s * g,
                    gn: (s * g).abs() / nf,
                    cn: s * control.as_ref().map_or(f64::INFINITY, |c| c.k_max(i, j, m)) / nf,
                },
            })
            .collect();
        let mut pair = PairTable {
            c: Vec::new(),
            win: Vec::new(),
            lose: Vec::new(),
        };
        for ch in &chans {
            if let Rate::Pair { c, winner, loser } = *ch {
                assert!(winner < m && loser < m, "channel task out of range");
                pair.c.push(c);
                pair.win.push(winner);
                pair.lose.push(loser);
            }
        }
        // The fast paths test a0 > 0 only: their total rate is at most
        // sum(c) N^2 (every count is at most N), which must then be finite.
        // Otherwise the general path runs, which ends a trial with an
        // infinite a0 as non_finite.
        let nmax = initial.iter().sum::<i64>() as f64;
        let bounded = (pair.c.iter().sum::<f64>() * nmax * nmax).is_finite();
        let all_pair = control.is_none()
            && bounded
            && pair.c.len() == chans.len()
            && !chans.is_empty()
            && pair.win.iter().zip(&pair.lose).all(|(w, l)| w != l);
        let feedback = control.map(|c| Feedback::new(c, s, nf, &chans));
        TaskSsa {
            m,
            n_total: initial.iter().sum(),
            initial,
            chans,
            floor,
            s,
            net: Net::Pairwise {
                fast: all_pair.then_some(pair),
            },
            feedback,
            release: None,
        }
    }

    /// The same open-loop pairwise network with exponential dwell times of
    /// mean `d` (reference time units, `d > 0`): the active and busy
    /// sub-populations of MODEL.md §14.1, on a direct method of their own
    /// (`busy`). Exploration channels, added before or after, act on active
    /// robots and make them busy too.
    ///
    /// # Errors
    /// A controlled or triadic network (no macro counterpart here: dwell
    /// times of those run in the micro engine), or `d` not positive.
    pub fn with_dwell(mut self, d: f64) -> crate::error::Result<TaskSsa> {
        use crate::error::Error;
        if !(d.is_finite() && d > 0.0) {
            return Err(Error::invalid(
                "ssa.dwell.mean",
                format!("must be positive and finite, got {d}"),
            ));
        }
        if self.feedback.is_some() {
            return Err(Error::invalid(
                "ssa.dwell",
                "the SSA with busy robots has open-loop channels only: a controlled cell with dwell times runs in the micro engine (engine = \"micro\", [micro] dwell)",
            ));
        }
        if matches!(self.net, Net::Triadic(_)) {
            return Err(Error::invalid(
                "ssa.dwell",
                "dwell times apply to the pairwise network (ssa.network = \"pairwise\")",
            ));
        }
        if let Net::Pairwise { fast } = &mut self.net {
            *fast = None;
        }
        self.release = Some(self.s / d);
        Ok(self)
    }

    /// Whether the network has busy robots (dwell times).
    pub fn has_dwell(&self) -> bool {
        self.release.is_some()
    }

    /// The same network with the exploration channels of MODEL.md §11: for
    /// every `rates[i * m + j] = m_ij > 0` (ODE units), "a j-robot becomes
    /// i" at `s m_ij n_j`, after the network's own channels. They run on the
    /// general paths (direct, and Extrande over every propensity: constant
    /// between events, they enter its bound as they are).
    ///
    /// # Panics
    /// `rates` not `M * M` long (the model checked it).
    pub fn with_exploration(mut self, rates: &[f64]) -> TaskSsa {
        let m = self.m;
        assert_eq!(rates.len(), m * m, "exploration rates are M x M");
        for i in 0..m {
            for j in 0..m {
                let r = rates[i * m + j];
                if i != j && r > 0.0 {
                    self.chans.push(Rate::Explore {
                        c: self.s * r,
                        winner: i,
                        loser: j,
                    });
                }
            }
        }
        if let Net::Pairwise { fast } = &mut self.net {
            *fast = None;
        }
        if let Some(f) = &mut self.feedback {
            f.pair = None;
        }
        self
    }

    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.m
    }
    /// Fleet size N.
    pub fn n_total(&self) -> i64 {
        self.n_total
    }
    /// Initial counts.
    pub fn initial(&self) -> &[i64] {
        &self.initial
    }
    /// The controller (reference, method and law) of a controlled network.
    pub fn control(&self) -> Option<&Control> {
        self.feedback.as_ref().map(|f| &f.control)
    }
    /// Number of channels.
    pub fn n_channels(&self) -> usize {
        self.chans.len()
    }

    /// Which network this is.
    pub fn kind(&self) -> NetworkKind {
        match &self.net {
            Net::Pairwise { .. } => NetworkKind::Pairwise,
            Net::Triadic(t) => NetworkKind::Triadic {
                with_replacement: t.with_replacement,
            },
        }
    }

    /// Whether the network is controlled (its rates follow Y*(t)).
    pub fn is_controlled(&self) -> bool {
        self.feedback.is_some()
    }

    /// The open-loop pairwise channels in plain arrays, when the fast paths
    /// apply.
    fn fast_pair(&self) -> Option<&PairTable> {
        match &self.net {
            Net::Pairwise { fast } => fast.as_ref(),
            Net::Triadic(_) => None,
        }
    }

    /// The triadic network's data (its channels exist only in a triadic
    /// network).
    #[inline(always)]
    fn triad(&self) -> &Triad {
        match &self.net {
            Net::Triadic(t) => t,
            Net::Pairwise { .. } => unreachable!("triadic channels belong to a triadic network"),
        }
    }

    /// Simulate one trial to simulation time `tau_end`.
    pub fn simulate(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut Scratch,
    ) -> Outcome {
        self.simulate_with(tau_end, budget, rng, rec, sc, true)
    }

    /// [`TaskSsa::simulate`]; `fast = false` runs every network on its
    /// general loop (`run_direct`, `run_extrande`, `run_frozen`: the
    /// references of the fast paths' tests).
    fn simulate_with(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut Scratch,
        fast: bool,
    ) -> Outcome {
        let m = self.m;
        let nc = self.chans.len();
        sc.cum.resize(nc, 0.0);
        sc.win.resize(nc, 0);
        sc.lose.resize(nc, 0);
        sc.ystar.resize(m, 0.0);
        sc.lo.resize(m, 0.0);
        sc.hi.resize(m, 0.0);
        rec.reset();
        let mut st = self.fresh_state();
        let t = Trial {
            tau_end,
            watch: budget.start(),
            rng,
            rec,
            sc,
            st: &mut st,
        };
        let stop = match self.feedback.as_ref().map(|f| &f.control) {
            None => match (self.release, self.fast_pair(), fast) {
                (Some(release), ..) => self.run_busy(release, t),
                (None, Some(tab), true) => self.run_pair(tab, t),
                _ => self.run_direct(t),
            },
            Some(ctl) => match ctl.method {
                Method::Extrande { .. } => match self.feedback.as_ref().map(|f| (&f.xtab, &f.pair))
                {
                    Some((Some(tab), Some(chans))) if fast => {
                        self.run_extrande_pair(ctl, tab, chans, t)
                    }
                    _ => self.run_extrande(ctl, t),
                },
                Method::Frozen { h } if fast => self.run_frozen_fast(ctl, h, t),
                Method::Frozen { h } => self.run_frozen(ctl, h, t),
            },
        };
        self.outcome(st, stop, tau_end)
    }

    /// Lanes of [`TaskSsa::simulate_batch`] on the fast pairwise path.
    pub const LANES: usize = 4;

    /// Smallest fleet whose trials [`TaskSsa::simulate_batch`] interleaves.
    /// Below it a trial is short and spends much of its time near the floor
    /// and on the output grid, where the lone trial's predicted path is
    /// faster (measured with `cargo bench --bench ssa`: interleaving loses
    /// about 10% at the paper's N = 50 and 102 and wins from N = 150 up).
    pub const INTERLEAVE_MIN_FLEET: i64 = 128;

    /// Whether [`TaskSsa::simulate_batch`] interleaves trials: an open-loop
    /// pairwise network of 2 to 4 tasks, a fleet of at least
    /// [`TaskSsa::INTERLEAVE_MIN_FLEET`], and no wall budget.
    pub fn interleaves(&self, budget: Budget) -> bool {
        self.fast_pair().is_some()
            && self.feedback.is_none()
            && budget.wall_s.is_none()
            && self.n_total >= Self::INTERLEAVE_MIN_FLEET
            && (2..=4).contains(&self.m)
            && (1..=self.m * (self.m - 1)).contains(&self.chans.len())
    }

    /// Simulate a batch of trials on one thread: each job is a caller's id
    /// and the trial's generator; `done` receives the id, the outcome, the
    /// generator afterwards and the trajectory, exactly as
    /// [`TaskSsa::simulate`] would have left them (the same draws, bit for
    /// bit). Open-loop pairwise networks of up to 4 tasks interleave
    /// [`TaskSsa::LANES`] trials (`run_pair_lanes`), in the
    /// recorders `recs` (at least that many); every other network runs its
    /// jobs one after the other in `recs[0]`. A wall budget also runs them
    /// one by one, so that each trial's wall clock is its own.
    pub fn simulate_batch(
        &self,
        tau_end: f64,
        budget: Budget,
        jobs: &mut dyn Iterator<Item = (usize, TrialRng)>,
        recs: &mut [Recorder],
        sc: &mut Scratch,
        done: &mut dyn FnMut(usize, Outcome, TrialRng, &Recorder),
    ) {
        let lanes = self.interleaves(budget);
        // Fused: a lane may ask again after the jobs ran out.
        let jobs = &mut jobs.fuse();
        self.simulate_batch_with(tau_end, budget, Batch { jobs, recs, done }, sc, lanes)
    }

    /// [`TaskSsa::simulate_batch`]; `lanes` says whether to interleave (the
    /// tests interleave small fleets too, where the floor is often reached).
    fn simulate_batch_with(
        &self,
        tau_end: f64,
        budget: Budget,
        mut batch: Batch<'_>,
        sc: &mut Scratch,
        lanes: bool,
    ) {
        let open_loop = self.feedback.is_none() && budget.wall_s.is_none();
        let enough = batch.recs.len() >= Self::LANES;
        if let (Some(tab), true) = (self.fast_pair(), lanes && open_loop && enough) {
            let mask = self.floor == Floor::Mask;
            let ran = pair_kernel!(self.m, tab.c.len(), mask, |M, C, MASK| {
                self.run_pair_lanes::<M, C, MASK, { Self::LANES }>(
                    tab,
                    tau_end,
                    budget,
                    batch.reborrow(),
                )
            });
            if ran.is_some() {
                return;
            }
        }
        let Batch { jobs, recs, done } = batch;
        let rec = &mut recs[0];
        for (id, mut rng) in jobs {
            let o = self.simulate(tau_end, budget, &mut rng, rec, sc);
            done(id, o, rng, rec);
        }
    }

    /// The state of a trial at time 0.
    fn fresh_state(&self) -> State {
        let m = self.m;
        // A task that starts empty is extinct at time 0 (MODEL.md §8: the
        // first time some n_i = 0), under any floor.
        let empty = self.initial.iter().position(|&c| c == 0);
        State {
            n: self.initial.clone(),
            t: 0.0,
            events: 0,
            blocked: 0,
            thinned: 0,
            selections: 0,
            t_extinct: empty.map(|_| 0.0),
            extinct_task: empty,
            at_one: vec![0.0; m],
            enter: vec![0.0; m],
            t_first: None,
        }
    }

    /// A finished trial's outcome.
    fn outcome(&self, mut st: State, stop: StopReason, tau_end: f64) -> Outcome {
        // Dwell at count 1 up to the end of the simulated interval.
        let t_stop = if stop.failed() { st.t } else { tau_end };
        st.close_dwell(t_stop);
        let span = t_stop.max(f64::MIN_POSITIVE);
        let detail = match stop {
            StopReason::RateBound | StopReason::NonFinite => self.formula_detail(&st.n, st.t, stop),
            _ => None,
        };
        Outcome {
            events: st.events,
            blocked_events: st.blocked,
            thinned: st.thinned,
            stop,
            t_extinct: st.t_extinct.map(|t| t * self.s),
            extinct_task: st.extinct_task,
            time_at_one: st.at_one.iter().map(|&d| d / span).collect(),
            final_state: st.n,
            t_first_event: st.t_first,
            counters: Vec::new(),
            detail,
        }
    }

    /// Under a formula law, what stopped a trial at simulation time `tau`
    /// with counts `n`: the first entry whose K^c is not finite or above
    /// `control.rate_bound`, its value and the reference time; for a
    /// non-finite stop where no entry is at fault, the unbounded window
    /// after it. `None` for the other laws.
    fn formula_detail(&self, n: &[i64], tau: f64, stop: StopReason) -> Option<String> {
        let ctl = &self.feedback.as_ref()?.control;
        let law = ctl.formula.as_deref()?;
        let t = self.s * tau;
        let mut ystar = vec![0.0; self.m];
        ctl.reference.eval_hint(t, &mut ystar, &mut 0);
        let nf = self.n_total as f64;
        let entry = |i: usize, j: usize| {
            if self.m <= 10 {
                format!("{i}{j}")
            } else {
                format!("{i},{j}")
            }
        };
        let at_fault = self.chans.iter().find_map(|ch| {
            let Rate::CtrlExpr { i, j, g } = *ch else {
                return None;
            };
            if n[i] * n[j] == 0 {
                return None;
            }
            let k = law.k(
                t,
                (i, j),
                g,
                crate::model::law::State::Counts(n),
                nf,
                &ystar,
            );
            let at = format!("at t = {t} (counts {n:?}, Y* = {ystar:?})");
            // In the engine's order: the bound first (an infinite K^c is
            // above it), then finiteness.
            match ctl.rate_bound.filter(|&rb| k.abs() > rb) {
                Some(rb) => Some(format!(
                    "control.formula gives K^c_{} = {k}, above control.rate_bound = {rb}, {at}",
                    entry(i, j)
                )),
                None if !k.is_finite() => Some(format!(
                    "control.formula gives K^c_{} = {k} {at}",
                    entry(i, j)
                )),
                None => None,
            }
        });
        // Otherwise a non-finite Extrande bound: the formula's interval range
        // over a window after the last event had no bound.
        at_fault.or_else(|| {
            (stop == StopReason::NonFinite).then(|| {
                format!(
                    "control.formula has no finite bound over a window of Y* after t = {t} (counts {n:?}): its interval range is unbounded there; control.rate_bound can stand in"
                )
            })
        })
    }

    /// Apply "a `lose` robot becomes `win`" under the extinction floor.
    #[inline]
    fn apply(&self, st: &mut State, win: usize, lose: usize) {
        st.selections += 1;
        st.t_first.get_or_insert(st.t);
        if st.n[lose] <= 1 && self.floor != Floor::Off {
            st.blocked += 1;
            return;
        }
        if st.n[lose] <= 0 {
            // Cannot happen: a channel with an empty loser has propensity 0.
            st.blocked += 1;
            return;
        }
        st.moved(win, lose);
    }
}

struct State {
    n: Vec<i64>,
    t: f64,
    events: u64,
    blocked: u64,
    thinned: u64,
    selections: u64,
    t_extinct: Option<f64>,
    extinct_task: Option<usize>,
    /// Time spent at count 1 by each task, over its finished stays.
    at_one: Vec<f64>,
    /// When each task at count 1 reached it (meaningless for the others).
    enter: Vec<f64>,
    t_first: Option<f64>,
}

/// One trial's run: what every loop of the engine works on.
struct Trial<'a> {
    /// End of the trial (simulation clock).
    tau_end: f64,
    /// Its budgets, started with the trial.
    watch: Watch,
    rng: &'a mut TrialRng,
    rec: &'a mut Recorder,
    sc: &'a mut Scratch,
    st: &'a mut State,
}

impl Trial<'_> {
    /// The same trial, borrowed for a call that may not take it.
    fn reborrow(&mut self) -> Trial<'_> {
        Trial {
            tau_end: self.tau_end,
            watch: self.watch,
            rng: self.rng,
            rec: self.rec,
            sc: self.sc,
            st: self.st,
        }
    }
}

/// A batch of trials for [`TaskSsa::simulate_batch`]: the jobs, the
/// recorders and where finished trials go.
struct Batch<'a> {
    jobs: &'a mut dyn Iterator<Item = (usize, TrialRng)>,
    recs: &'a mut [Recorder],
    done: &'a mut dyn FnMut(usize, Outcome, TrialRng, &Recorder),
}

impl Batch<'_> {
    /// The same batch, borrowed for a call that may not take it.
    fn reborrow(&mut self) -> Batch<'_> {
        Batch {
            jobs: &mut *self.jobs,
            recs: &mut *self.recs,
            done: &mut *self.done,
        }
    }
}

/// The dwell bookkeeping of one fired event at time `t`, from the counts
/// before it (`ow` of the winner, `ol` of the loser): a stay at count 1 starts
/// when a count reaches 1 and is added to `at_one` when it leaves 1, so that
/// only the two tasks of an event are looked at (every engine of this module
/// uses this one function, so their `time_at_one` agree bit for bit).
#[inline(always)]
fn dwell_moved(
    at_one: &mut [f64],
    enter: &mut [f64],
    t: f64,
    win: usize,
    lose: usize,
    ow: f64,
    ol: f64,
) {
    if ol == 2.0 {
        enter[lose] = t;
    } else if ol == 1.0 {
        at_one[lose] += t - enter[lose];
    }
    if ow == 1.0 {
        at_one[win] += t - enter[win];
    } else if ow == 0.0 {
        enter[win] = t;
    }
}

impl State {
    /// Fire "a `lose` robot becomes `win`" at `self.t` (the floor already
    /// passed): counts, dwell at count 1, first extinction.
    #[inline]
    fn moved(&mut self, win: usize, lose: usize) {
        let (ow, ol) = (self.n[win], self.n[lose]);
        dwell_moved(
            &mut self.at_one,
            &mut self.enter,
            self.t,
            win,
            lose,
            ow as f64,
            ol as f64,
        );
        self.n[lose] = ol - 1;
        self.n[win] += 1;
        self.events += 1;
        if ol == 1 && self.t_extinct.is_none() {
            self.t_extinct = Some(self.t);
            self.extinct_task = Some(lose);
        }
    }

    /// The counts (exact as `f64`), the times at count 1 and the entry
    /// times in fixed-size arrays, for the kernels.
    #[inline(always)]
    fn fixed<const M: usize>(&self) -> [[f64; M]; 3] {
        let mut out = [[0.0f64; M]; 3];
        for (v, &c) in out[0].iter_mut().zip(&self.n) {
            *v = c as f64;
        }
        out[1].copy_from_slice(&self.at_one);
        out[2].copy_from_slice(&self.enter);
        out
    }

    /// Write back what [`State::fixed`] gave.
    #[inline(always)]
    fn set_fixed<const M: usize>(&mut self, n: &[f64; M], at_one: &[f64; M], enter: &[f64; M]) {
        for (c, v) in self.n.iter_mut().zip(n) {
            *c = *v as i64;
        }
        self.at_one.copy_from_slice(at_one);
        self.enter.copy_from_slice(enter);
    }

    /// Close the stays at count 1 still open at `t_stop`.
    fn close_dwell(&mut self, t_stop: f64) {
        for ((a, &e), &c) in self.at_one.iter_mut().zip(&self.enter).zip(&self.n) {
            if c == 1 {
                *a += t_stop - e;
            }
        }
    }
}
