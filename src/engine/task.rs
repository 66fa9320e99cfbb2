//! The SSA of task models: the paper's pairwise network (MODEL.md §4), the
//! triadic imitation network whose mean field is exactly the replicator (§5),
//! and the controlled pairwise network (§6.3) simulated exactly by Extrande
//! thinning (Voliotis, Thomas, Grima and Bowsher 2016) or by the paper's
//! frozen-rate approximation.
//!
//! Time: the engine runs on the simulation clock tau; the reference is
//! evaluated at t = s * tau.

use super::{Budget, Floor, Outcome, Recorder, StopReason};
use crate::model::ode::Trajectory;
use crate::model::Model;
use crate::rng::{exp_rate, unit01, TrialRng};
use std::sync::Arc;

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
}

#[derive(Debug, Clone, Copy)]
enum Rate {
    /// Mass action `c * n_winner * n_loser`.
    Pair { c: f64, winner: usize, loser: usize },
    /// Controlled entry (i, j) with signed gain `g` (already times s):
    /// `|g| |N Y*_i - n_i| n_j / N [n_i >= 1]`.
    Ctrl { i: usize, j: usize, g: f64 },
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
    /// Triadic weights `s * (K_ij - K_lj)_+`, M values per (i, l) row.
    weights: Vec<f64>,
    triadic_norm: f64,
    kind: NetworkKind,
    floor: Floor,
    s: f64,
    control: Option<Control>,
    /// Controlled triadic: signed gains (0 off C), the mask of C, fixed K0.
    tri_g: Vec<f64>,
    tri_c: Vec<bool>,
    tri_k0: Vec<f64>,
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
        let chans = channels
            .iter()
            .map(|c| match *c {
                ChannelSpec::Pair { c, winner, loser } => Rate::Pair { c, winner, loser },
                ChannelSpec::Ctrl { i, j, g } => Rate::Ctrl { i, j, g: s * g },
            })
            .collect();
        TaskSsa {
            m,
            n_total: initial.iter().sum(),
            initial,
            chans,
            weights: Vec::new(),
            triadic_norm: 0.0,
            kind: NetworkKind::Pairwise,
            floor,
            s,
            control,
            tri_g: Vec::new(),
            tri_c: Vec::new(),
            tri_k0: Vec::new(),
        }
    }

    /// The triadic imitation network of `model` (MODEL.md §5).
    pub fn triadic(
        model: &Model,
        initial: Vec<i64>,
        s: f64,
        floor: Floor,
        with_replacement: bool,
    ) -> TaskSsa {
        let m = model.m;
        let n_total: i64 = initial.iter().sum();
        let mut weights = Vec::new();
        let mut chans = Vec::new();
        for i in 0..m {
            for l in 0..m {
                if i == l {
                    continue;
                }
                let row: Vec<f64> = (0..m)
                    .map(|j| s * (model.kij(i, j) - model.kij(l, j)).max(0.0))
                    .collect();
                if row.iter().any(|&w| w > 0.0) {
                    chans.push(Rate::Triad {
                        i,
                        l,
                        w: weights.len(),
                    });
                    weights.extend(row);
                }
            }
        }
        let nf = n_total as f64;
        let triadic_norm = if with_replacement {
            1.0 / (nf * nf)
        } else {
            1.0 / ((nf - 1.0) * (nf - 2.0)).max(1.0)
        };
        TaskSsa {
            m,
            n_total,
            initial,
            chans,
            weights,
            triadic_norm,
            kind: NetworkKind::Triadic { with_replacement },
            floor,
            s,
            control: None,
            tri_g: Vec::new(),
            tri_c: Vec::new(),
            tri_k0: Vec::new(),
        }
    }

    /// The controlled triadic network: §5's channels with the payoff K^c(t, n/N)
    /// of §6.1. `g` holds the signed gains (ODE units) of the controlled
    /// entries, `controlled` their mask; the other entries of `model` stay
    /// fixed. In counts, `n_i n_l (K^c_ij - K^c_lj) = n_l A_ij - n_i A_lj` with
    /// `A_ij = g_ij (N Y*_i - n_i)` on controlled entries and `n_i K_ij`
    /// elsewhere, so the 1/Y_i of the controller cancels; `[n_i >= 1]` is
    /// required as in §6.3 (an empty task has no robot to imitate).
    #[allow(clippy::too_many_arguments)]
    pub fn triadic_controlled(
        model: &Model,
        initial: Vec<i64>,
        s: f64,
        floor: Floor,
        with_replacement: bool,
        g: Vec<f64>,
        controlled: Vec<bool>,
        control: Control,
    ) -> TaskSsa {
        let m = model.m;
        let mut t = TaskSsa::triadic(model, initial, s, floor, with_replacement);
        t.chans = (0..m)
            .flat_map(|i| {
                (0..m)
                    .filter(move |&l| l != i)
                    .map(move |l| Rate::TriadCtrl { i, l })
            })
            .collect();
        t.weights.clear();
        t.tri_k0 = (0..m * m)
            .map(|q| if controlled[q] { 0.0 } else { model.k[q] })
            .collect();
        t.tri_g = g;
        t.tri_c = controlled;
        t.control = Some(control);
        t
    }

    /// `sum_j (n_l A_ij - n_i A_lj)_+ w_j` for the controlled triadic channel,
    /// at `ystar` or (with `bounds`) its maximum over the box `[lo, hi]`.
    #[inline]
    fn triad_ctrl(
        &self,
        i: usize,
        l: usize,
        n: &[i64],
        ystar: &[f64],
        bounds: Option<(&[f64], &[f64])>,
    ) -> f64 {
        if n[i] < 1 || n[l] < 1 {
            return 0.0;
        }
        let m = self.m;
        let nf = self.n_total as f64;
        let (ni, nl) = (n[i] as f64, n[l] as f64);
        let distinct = matches!(
            self.kind,
            NetworkKind::Triadic {
                with_replacement: false
            }
        );
        let pick_y = |q: usize, coef: f64| -> f64 {
            match bounds {
                None => ystar[q],
                Some((lo, hi)) => {
                    if coef > 0.0 {
                        hi[q]
                    } else {
                        lo[q]
                    }
                }
            }
        };
        let mut acc = 0.0;
        for (j, &nj) in n.iter().enumerate().take(m) {
            let w = if distinct {
                nj - (j == i) as i64 - (j == l) as i64
            } else {
                nj
            };
            if w <= 0 {
                continue;
            }
            // x = n_l A_ij - n_i A_lj = c0 + ci Y*_i + cl Y*_l
            let (mut c0, mut ci, mut cl) = (0.0, 0.0, 0.0);
            let qi = i * m + j;
            if self.tri_c[qi] {
                ci += nl * self.tri_g[qi] * nf;
                c0 -= nl * self.tri_g[qi] * ni;
            } else {
                c0 += nl * ni * self.tri_k0[qi];
            }
            let ql = l * m + j;
            if self.tri_c[ql] {
                cl -= ni * self.tri_g[ql] * nf;
                c0 += ni * self.tri_g[ql] * nl;
            } else {
                c0 -= ni * nl * self.tri_k0[ql];
            }
            let x = c0 + ci * pick_y(i, ci) + cl * pick_y(l, cl);
            if x > 0.0 {
                acc += x * w as f64;
            }
        }
        self.s * acc * self.triadic_norm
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
    /// Number of channels.
    pub fn n_channels(&self) -> usize {
        self.chans.len()
    }

    /// Propensities at state `n` (and reference `ystar` for controlled
    /// channels) into cumulative sums; returns a0. `bound` replaces
    /// `|N Y*_i - n_i|` by its maximum over `[lo, hi]` (Extrande).
    #[inline]
    fn eval(
        &self,
        n: &[i64],
        ystar: &[f64],
        bounds: Option<(&[f64], &[f64])>,
        sc: &mut Scratch,
    ) -> f64 {
        let nf = self.n_total as f64;
        let mut a0 = 0.0;
        for (q, ch) in self.chans.iter().enumerate() {
            let (a, w, l) = match *ch {
                Rate::Pair { c, winner, loser } => {
                    (c * (n[winner] * n[loser]) as f64, winner, loser)
                }
                Rate::Ctrl { i, j, g } => {
                    if n[i] < 1 {
                        (0.0, i, j)
                    } else {
                        let ni = n[i] as f64;
                        let (mag, d) = match bounds {
                            None => {
                                let d = nf * ystar[i] - ni;
                                (d.abs(), d)
                            }
                            Some((lo, hi)) => {
                                ((nf * lo[i] - ni).abs().max((nf * hi[i] - ni).abs()), 0.0)
                            }
                        };
                        let a = g.abs() * mag * n[j] as f64 / nf;
                        if g * d >= 0.0 {
                            (a, i, j)
                        } else {
                            (a, j, i)
                        }
                    }
                }
                Rate::Triad { i, l, w } => {
                    let row = &self.weights[w..w + self.m];
                    let mut acc = 0.0;
                    match self.kind {
                        NetworkKind::Triadic {
                            with_replacement: true,
                        } => {
                            for (jj, &wt) in row.iter().enumerate() {
                                acc += wt * n[jj] as f64;
                            }
                        }
                        _ => {
                            for (jj, &wt) in row.iter().enumerate() {
                                let nj = n[jj] - (jj == i) as i64 - (jj == l) as i64;
                                acc += wt * nj.max(0) as f64;
                            }
                        }
                    }
                    ((n[i] * n[l]) as f64 * acc * self.triadic_norm, i, l)
                }
                Rate::TriadCtrl { i, l } => (self.triad_ctrl(i, l, n, ystar, bounds), i, l),
            };
            // Mask floor: a channel whose loser has count 1 cannot fire.
            let a = if self.floor == Floor::Mask && bounds.is_none() && n[l] <= 1 {
                0.0
            } else {
                a
            };
            a0 += a;
            sc.cum[q] = a0;
            sc.win[q] = w;
            sc.lose[q] = l;
        }
        a0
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
        let m = self.m;
        let nc = self.chans.len();
        sc.cum.resize(nc, 0.0);
        sc.win.resize(nc, 0);
        sc.lose.resize(nc, 0);
        sc.ystar.resize(m, 0.0);
        sc.lo.resize(m, 0.0);
        sc.hi.resize(m, 0.0);
        rec.reset();
        let mut st = State {
            n: self.initial.clone(),
            t: 0.0,
            events: 0,
            blocked: 0,
            thinned: 0,
            selections: 0,
            t_extinct: None,
            extinct_task: None,
            at_one: vec![0.0; m],
            last: 0.0,
            t_first: None,
        };
        let start = budget.wall_s.map(|_| std::time::Instant::now());
        let mut hint = 0usize;
        let stop = match &self.control {
            None => self.run_direct(tau_end, budget, rng, rec, sc, &mut st, start),
            Some(ctl) => match ctl.method {
                Method::Extrande { h } => self.run_extrande(
                    ctl, h, tau_end, budget, rng, rec, sc, &mut st, start, &mut hint,
                ),
                Method::Frozen { h } => self.run_frozen(
                    ctl, h, tau_end, budget, rng, rec, sc, &mut st, start, &mut hint,
                ),
            },
        };
        // Dwell at count 1 up to the end of the simulated interval.
        let t_stop = if stop.failed() { st.t } else { tau_end };
        st.dwell(t_stop);
        let span = t_stop.max(f64::MIN_POSITIVE);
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
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn run_direct(
        &self,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut Scratch,
        st: &mut State,
        start: Option<std::time::Instant>,
    ) -> StopReason {
        let empty: [f64; 0] = [];
        loop {
            let a0 = self.eval(&st.n, &empty, None, sc);
            if !(a0 > 0.0) {
                if a0.is_nan() {
                    return StopReason::NonFinite;
                }
                rec.fill(&st.n);
                return StopReason::Absorbing;
            }
            let tn = st.t + exp_rate(rng, a0);
            if tn > tau_end {
                rec.fill(&st.n);
                return StopReason::TEnd;
            }
            rec.before(tn, &st.n);
            st.dwell(tn);
            st.t = tn;
            let q = pick(&sc.cum, unit01(rng) * a0);
            self.apply(st, sc.win[q], sc.lose[q]);
            if let Some(r) = st.check_budget(budget, start) {
                return r;
            }
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn run_extrande(
        &self,
        ctl: &Control,
        h: f64,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut Scratch,
        st: &mut State,
        start: Option<std::time::Instant>,
        hint: &mut usize,
    ) -> StopReason {
        let s = self.s;
        let m = self.m;
        let mut ystar = std::mem::take(&mut sc.ystar);
        let mut lo = std::mem::take(&mut sc.lo);
        let mut hi = std::mem::take(&mut sc.hi);
        let reason = loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            let win = h.min(tau_end - st.t);
            ctl.reference.eval_hint(s * st.t, &mut ystar, hint);
            let spread = s * ctl.lambda * win;
            for i in 0..m {
                lo[i] = (ystar[i] - spread).max(0.0);
                hi[i] = (ystar[i] + spread).min(1.0);
            }
            let b = self.eval(&st.n, &ystar, Some((&lo, &hi)), sc);
            let dt = if b > 0.0 {
                exp_rate(rng, b)
            } else {
                f64::INFINITY
            };
            if dt > win {
                st.t += win;
                if st.t >= tau_end {
                    st.t = tau_end;
                }
                continue;
            }
            let tn = st.t + dt;
            rec.before(tn, &st.n);
            st.dwell(tn);
            st.t = tn;
            ctl.reference.eval_hint(s * tn, &mut ystar, hint);
            let a0 = self.eval(&st.n, &ystar, None, sc);
            debug_assert!(
                a0 <= b * (1.0 + 1e-9) + 1e-12,
                "Extrande bound violated: a0 = {a0} > B = {b}"
            );
            let u = unit01(rng) * b;
            if u < a0 {
                let q = pick(&sc.cum, u);
                self.apply(st, sc.win[q], sc.lose[q]);
                if let Some(r) = st.check_budget(budget, start) {
                    break r;
                }
            } else {
                st.thinned += 1;
            }
        };
        sc.ystar = ystar;
        sc.lo = lo;
        sc.hi = hi;
        reason
    }

    #[allow(clippy::too_many_arguments)]
    fn run_frozen(
        &self,
        ctl: &Control,
        h: f64,
        tau_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        sc: &mut Scratch,
        st: &mut State,
        start: Option<std::time::Instant>,
        hint: &mut usize,
    ) -> StopReason {
        let s = self.s;
        let mut ystar = std::mem::take(&mut sc.ystar);
        let reason = loop {
            if st.t >= tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            ctl.reference.eval_hint(s * st.t, &mut ystar, hint);
            let a0 = self.eval(&st.n, &ystar, None, sc);
            if a0.is_nan() {
                break StopReason::NonFinite;
            }
            if a0 <= 0.0 {
                // Every rate is 0 while Y* moves on: step ahead and re-evaluate.
                st.t = (st.t + h).min(tau_end);
                continue;
            }
            let tn = st.t + exp_rate(rng, a0);
            if tn > tau_end {
                rec.fill(&st.n);
                break StopReason::TEnd;
            }
            rec.before(tn, &st.n);
            st.dwell(tn);
            st.t = tn;
            let q = pick(&sc.cum, unit01(rng) * a0);
            self.apply(st, sc.win[q], sc.lose[q]);
            if let Some(r) = st.check_budget(budget, start) {
                break r;
            }
        };
        sc.ystar = ystar;
        reason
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
        st.n[lose] -= 1;
        st.n[win] += 1;
        st.events += 1;
        if st.n[lose] == 0 && st.t_extinct.is_none() {
            st.t_extinct = Some(st.t);
            st.extinct_task = Some(lose);
        }
    }
}

/// The smallest index with cumulative sum > target (inversion, §4 step 3).
#[inline]
fn pick(cum: &[f64], target: f64) -> usize {
    let mut q = 0;
    while q + 1 < cum.len() && cum[q] <= target {
        q += 1;
    }
    q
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
    at_one: Vec<f64>,
    last: f64,
    t_first: Option<f64>,
}

impl State {
    #[inline]
    fn dwell(&mut self, t: f64) {
        let dt = t - self.last;
        if dt > 0.0 {
            for (a, &c) in self.at_one.iter_mut().zip(&self.n) {
                if c == 1 {
                    *a += dt;
                }
            }
            self.last = t;
        }
    }

    #[inline]
    fn check_budget(
        &self,
        budget: Budget,
        start: Option<std::time::Instant>,
    ) -> Option<StopReason> {
        if self.selections >= budget.max_events {
            return Some(StopReason::MaxEvents);
        }
        if self.selections % 4096 == 0 {
            if let (Some(s), Some(w)) = (start, budget.wall_s) {
                if s.elapsed().as_secs_f64() > w {
                    return Some(StopReason::WallBudget);
                }
            }
        }
        None
    }
}
