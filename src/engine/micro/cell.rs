//! Preparing the engine of one cell: the channels of E, the task pairs,
//! the calibration curve and radius cap, the cell grid, and the notes.

use super::calibration::{self, RateCurve};
use super::consistency::{SelfConsistent, MAX_TRIALS, MAX_WINDOWS};

/// The most trials of a cell's pairwise SSA peer (`[micro] ssa_peer`).
pub const MAX_PEER: u64 = 10_000_000;
use super::radii::Est;
use super::spec::{positive, Calibration, Estimation, Interaction, MicroSpec, PaperSpeed};
use super::{Chan, ChanKind, Micro, Slot, NO_SLOT};
use crate::engine::Floor;
use crate::error::{Error, Result};
use crate::model::ode::Trajectory;
use std::f64::consts::PI;
use std::sync::Arc;

impl Micro {
    /// Prepare the engine of one cell (MODEL.md §7).
    ///
    /// * `k`: the model's payoff matrix (row-major M x M); its edges
    ///   `E = {(i, j) : i != j, K_ij != 0}` are the channels.
    /// * `initial`: the initial counts (their sum is N).
    /// * `s`: the time-scale factor (reference time `t = s tau`).
    /// * `floor`: the extinction floor (§4).
    /// * `gains`: signed gains in ODE units (row-major, 0 off the controlled
    ///   set); `controlled`: the mask of C. Entries of E not in C keep `K_ij`
    ///   fixed; entries of C outside E have no channel (as in the SSA).
    /// * `reference`: `Y*(t)`, required when some channel is controlled.
    ///
    /// # Errors
    /// An invalid `[micro]` field (`micro.<field>`), bad dimensions, negative
    /// counts, or a controlled channel without a reference.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        spec: &MicroSpec,
        m: usize,
        k: &[f64],
        initial: Vec<i64>,
        s: f64,
        floor: Floor,
        gains: Vec<f64>,
        controlled: Vec<bool>,
        reference: Option<Arc<Trajectory>>,
    ) -> Result<Micro> {
        if m == 0 || m > 255 {
            return Err(Error::invalid(
                "model",
                format!("the micro engine supports 1 to 255 tasks, got {m}"),
            ));
        }
        if k.len() != m * m || gains.len() != m * m || controlled.len() != m * m {
            return Err(Error::invalid(
                "model",
                "payoff, gains and controlled mask must have M x M entries",
            ));
        }
        if initial.len() != m {
            return Err(Error::invalid(
                "init.counts",
                format!("{} counts for {m} tasks", initial.len()),
            ));
        }
        if let Some(c) = initial.iter().find(|&&c| c < 0) {
            return Err(Error::invalid(
                "init.counts",
                format!("counts must be non-negative, got {c}"),
            ));
        }
        let n_total: i64 = initial.iter().sum();
        if n_total < 1 || n_total > u32::MAX as i64 / 2 {
            return Err(Error::invalid(
                "init.counts",
                format!("the micro engine needs 1 <= N <= 2^31, got N = {n_total}"),
            ));
        }
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::invalid(
                "time_scale",
                format!("must be positive, got {s}"),
            ));
        }
        let nf = n_total as f64;
        // The self-consistent calibration is the consistent one with a
        // correction measured afterwards (`consistency`).
        // The settings are checked whatever the calibration, and used only
        // by "self_consistent": one spec can sweep `micro.calibration`.
        let d = SelfConsistent::default();
        let t = spec.self_consistent.unwrap_or_default();
        let cfg = SelfConsistent {
            trials: t.trials.unwrap_or(d.trials),
            iterations: t.iterations.unwrap_or(d.iterations),
            tolerance: t.tolerance.unwrap_or(d.tolerance),
            windows: t.windows.unwrap_or(d.windows),
        };
        if cfg.trials == 0 || cfg.iterations == 0 || cfg.windows == 0 {
            return Err(Error::invalid(
                "micro.self_consistent",
                "trials, iterations and windows must be at least 1",
            ));
        }
        if cfg.trials > MAX_TRIALS {
            return Err(Error::invalid(
                "micro.self_consistent.trials",
                format!("at most {MAX_TRIALS}, got {}", cfg.trials),
            ));
        }
        if spec.ssa_peer.is_some_and(|r| r > MAX_PEER) {
            return Err(Error::invalid(
                "micro.ssa_peer",
                format!(
                    "at most {MAX_PEER} trials, got {}",
                    spec.ssa_peer.unwrap_or(0)
                ),
            ));
        }
        if cfg.windows > MAX_WINDOWS {
            return Err(Error::invalid(
                "micro.self_consistent.windows",
                format!("at most {MAX_WINDOWS}, got {}", cfg.windows),
            ));
        }
        if !(cfg.tolerance.is_finite() && cfg.tolerance > 0.0) {
            return Err(Error::invalid(
                "micro.self_consistent.tolerance",
                format!("must be positive and finite, got {}", cfg.tolerance),
            ));
        }
        let (cal, self_consistent) = match spec.calibration {
            Calibration::SelfConsistent => {
                if spec.estimation != Estimation::Global {
                    return Err(Error::invalid(
                        "micro.calibration",
                        "\"self_consistent\" needs micro.estimation = \"global\" (under local estimation each robot's target differs from the well-mixed one)",
                    ));
                }
                (Calibration::Consistent, Some(cfg))
            }
            Calibration::Simulated => (Calibration::Consistent, None),
            c => (c, None),
        };
        let simulated = (spec.calibration == Calibration::Simulated)
            .then(|| super::simulated::SimulatedCfg::of(spec))
            .transpose()?;
        let lx = positive(spec.lx, 18.0, "micro.lx")?;
        let ly = positive(spec.ly, 18.0, "micro.ly")?;
        let v = positive(spec.speed, 1.0, "micro.speed")?;
        let dt = positive(spec.dt, 0.01, "micro.dt")?;
        if v * dt >= 0.5 * lx.min(ly) {
            return Err(Error::invalid(
                "micro.dt",
                format!(
                    "a step moves a robot by v dt = {}, which must be below half the arena's side",
                    v * dt
                ),
            ));
        }
        let d_theta = spec.rotational_noise.unwrap_or(0.0);
        if !(d_theta.is_finite() && d_theta >= 0.0) {
            return Err(Error::invalid(
                "micro.rotational_noise",
                format!("must be non-negative and finite, got {d_theta}"),
            ));
        }
        // A step turns the heading by sqrt(2 D dt) z: it must be a number
        // (past about 1e308 / dt it overflows, and every position is NaN).
        if !(2.0 * d_theta * dt).is_finite() {
            return Err(Error::invalid(
                "micro.rotational_noise",
                format!("{d_theta:e} gives a turn of sqrt(2 D dt) that overflows at dt = {dt}: use a smaller rotational diffusion"),
            ));
        }
        let lambda_d = positive(spec.doi_rate, 1.0, "micro.doi_rate")?;
        let area = lx * ly;
        let rp = calibration::r_peak(lx, ly);
        let geo_cap = rp.min(0.5 * lx.min(ly));
        let r_sense = match spec.estimation {
            Estimation::Local => match spec.sensing_radius {
                None => {
                    return Err(Error::invalid(
                        "micro.sensing_radius",
                        "required with estimation = \"local\"",
                    ))
                }
                Some(r) => positive(Some(r), 0.0, "micro.sensing_radius")?,
            },
            Estimation::Global => spec.sensing_radius.unwrap_or(0.0),
        };
        let local = spec.estimation == Estimation::Local;
        let (memory, communication) = memory_and_communication(spec, local, dt)?;
        // Checked with any collision rule (so that one spec can sweep
        // micro.collisions), used by "elastic" and "repulsive".
        if let Some(rho) = spec.body_radius {
            if !(rho.is_finite() && rho > 0.0 && 4.0 * rho < lx.min(ly)) {
                return Err(Error::invalid(
                    "micro.body_radius",
                    format!(
                        "must be positive, finite and below a quarter of the arena's side, got {rho}"
                    ),
                ));
            }
            let packing = n_total as f64 * std::f64::consts::PI * rho * rho / (lx * ly);
            if packing > 0.3 {
                return Err(Error::invalid(
                    "micro.body_radius",
                    format!(
                        "the bodies would cover {:.0}% of the arena (N pi rho^2 / (Lx Ly)); at most 30%",
                        100.0 * packing
                    ),
                ));
            }
        }
        let collisions = match (spec.collisions, spec.body_radius) {
            (super::Collisions::None, _) => None,
            (c, Some(rho)) => Some((c, rho)),
            (_, None) => {
                return Err(Error::invalid(
                    "micro.body_radius",
                    "required with collisions = \"elastic\" or \"repulsive\"",
                ))
            }
        };
        let r_cap = match spec.radius_cap {
            None => {
                if local {
                    geo_cap.min(r_sense)
                } else {
                    geo_cap
                }
            }
            Some(c) => {
                let c = positive(Some(c), 0.0, "micro.radius_cap")?;
                let limit = match cal {
                    Calibration::Consistent
                    | Calibration::SelfConsistent
                    | Calibration::Simulated => geo_cap,
                    Calibration::Paper => lx.min(ly),
                };
                if c > limit * (1.0 + 1e-12) {
                    return Err(Error::invalid(
                        "micro.radius_cap",
                        match cal {
                            Calibration::Consistent | Calibration::SelfConsistent | Calibration::Simulated => format!(
                                "{c} is above min(r_peak, min(Lx, Ly) / 2) = {limit:.6}, beyond which the encounter rate no longer increases with r"
                            ),
                            Calibration::Paper => {
                                format!("{c} is above the arena's side min(Lx, Ly) = {limit}")
                            }
                        },
                    ));
                }
                if local && c > r_sense * (1.0 + 1e-12) {
                    return Err(Error::invalid(
                        "micro.radius_cap",
                        format!(
                            "{c} is above the sensing radius R = {r_sense}: under local estimation a robot must sense the robots it meets"
                        ),
                    ));
                }
                c
            }
        };
        let curve = match spec.interaction {
            Interaction::Crossing | Interaction::Proximity => RateCurve::new(
                |r| calibration::crossing_rate(r, lx, ly, v),
                r_cap,
                "micro.radius_cap",
            )?,
            Interaction::Doi => RateCurve::new(
                |r| calibration::doi_rate(r, lx, ly, v, lambda_d),
                r_cap,
                "micro.radius_cap",
            )?,
        };
        let mut notes = Vec::new();
        // A doi curve may stop increasing before the cap: cut there.
        let r_cap = if cal == Calibration::Consistent {
            let rc = curve.r_cap();
            if rc < r_cap * (1.0 - 1e-9) {
                notes.push(format!(
                    "micro: the doi rate stops increasing at r = {rc:.4}; radius cap lowered from {r_cap:.4}"
                ));
            }
            rc
        } else {
            r_cap
        };
        // Channels and task pairs.
        let mut chans = Vec::new();
        let mut any_ctrl = false;
        for i in 0..m {
            for j in 0..m {
                let q = i * m + j;
                if i == j || k[q] == 0.0 {
                    continue;
                }
                if !k[q].is_finite() {
                    return Err(Error::invalid(
                        "model.payoff",
                        format!("K_{i}{j} is not finite"),
                    ));
                }
                let kind = if controlled[q] {
                    if !gains[q].is_finite() {
                        return Err(Error::invalid(
                            "control.gains",
                            format!("the gain of {i}{j} is not finite"),
                        ));
                    }
                    any_ctrl = true;
                    ChanKind::Ctrl {
                        g: gains[q],
                        k_max: f64::INFINITY,
                    }
                } else {
                    let (winner, loser) = if k[q] > 0.0 { (i, j) } else { (j, i) };
                    ChanKind::Fixed {
                        kappa: s * k[q].abs() / nf,
                        sk: s * k[q].abs(),
                        winner,
                        loser,
                    }
                };
                chans.push(Chan { i, j, kind });
            }
        }
        if any_ctrl && reference.is_none() {
            return Err(Error::invalid(
                "control",
                "a controlled channel needs the reference trajectory Y*(t)",
            ));
        }
        if let Some(r) = &reference {
            if r.m() != m {
                return Err(Error::invalid(
                    "control",
                    format!("the reference has {} tasks, the model {m}", r.m()),
                ));
            }
        }
        let mut slots: Vec<Slot> = Vec::new();
        let mut slot_of = vec![NO_SLOT; m * m];
        for (c, ch) in chans.iter().enumerate() {
            let (p, q) = (ch.i.min(ch.j), ch.i.max(ch.j));
            let dynamic = matches!(ch.kind, ChanKind::Ctrl { .. }) || cal == Calibration::Paper;
            match slot_of[p * m + q] {
                NO_SLOT => {
                    let id = slots.len() as u32;
                    slot_of[p * m + q] = id;
                    slot_of[q * m + p] = id;
                    slots.push(Slot {
                        p,
                        q,
                        ch: [c, usize::MAX],
                        nch: 1,
                        dynamic,
                    });
                }
                id => {
                    let sl = &mut slots[id as usize];
                    sl.ch[1] = c;
                    sl.nch = 2;
                    sl.dynamic |= dynamic;
                }
            }
        }
        let any_dynamic = slots.iter().any(|s| s.dynamic);
        // The cell grid (see the module docs).
        let spacing = (area / nf).sqrt();
        // Twice the mean spacing: about 4 robots per cell. Smaller cells
        // scan fewer pairs but make the per-step counting sort touch more
        // bins; measured, 2 is as fast at N = 1,000 and faster at 10^5.
        // Local estimation uses the same grid and layout as global
        // estimation, so that both search the pairs in the same order.
        let h = 2.0 * spacing;
        let mut chan_of = vec![NO_SLOT; m * m];
        for (c, ch) in chans.iter().enumerate() {
            chan_of[ch.i * m + ch.j] = c as u32;
        }
        let nx = ((lx / h).floor() as usize).clamp(1, 1 << 16);
        let ny = ((ly / h).floor() as usize).clamp(1, 1 << 16);
        let (cw_x, cw_y) = (lx / nx as f64, ly / ny as f64);
        let v_paper = match spec.paper_speed {
            PaperSpeed::V => v,
            PaperSpeed::MeanRelative => calibration::mean_relative_speed(v),
        };
        let dwell = match &spec.dwell {
            Some(d) => crate::engine::dwell::Dwell::new(d, "dwell")?,
            None => None,
        };
        let micro = Micro {
            m,
            n_total: n_total as usize,
            initial,
            s,
            floor,
            lx,
            ly,
            area,
            v,
            dt,
            walls: spec.walls,
            noise_sd: (2.0 * d_theta * dt).sqrt(),
            walk: super::motion::Walk::of(spec, d_theta)?,
            collisions,
            interaction: spec.interaction,
            p_doi: -(-lambda_d * dt).exp_m1(),
            calibration: cal,
            self_consistent,
            correction: None,
            simulated,
            base_notes: notes.clone(),
            observe: spec.interactions.unwrap_or(true),
            v_paper,
            estimation: spec.estimation,
            r_sense,
            exclude_self: spec.exclude_self.unwrap_or(false),
            estimator: spec.estimator,
            r_cap,
            curve,
            chans,
            slots,
            slot_of,
            chan_of,
            any_dynamic,
            reference,
            nx,
            ny,
            inv_cw_x: 1.0 / cw_x,
            inv_cw_y: 1.0 / cw_y,
            // A step's largest displacement, with room for the f32
            // velocities' rounding (a speed up to v (1 + 6e-8)).
            margin: if collisions.is_some() { 2.0 } else { 1.0 } * v * dt * (1.0 + 1e-6),
            neighbour_list: true,
            explore: None,
            explored_column: false,
            dwell,
            busy_stop: spec.busy_motion == super::BusyMotion::Stop,
            busy_column: dwell.is_some(),
            memory,
            communication,
            notes,
        };
        let notes = micro.build_notes();
        Ok(Micro { notes, ..micro })
    }

    pub(super) fn build_notes(&self) -> Vec<String> {
        let mut notes = self.notes.clone();
        let (lx, ly, v) = (self.lx, self.ly, self.v);
        notes.push(format!(
            "micro: arena {lx} x {ly}, N = {}, density {:.4}; v = {v}, dt = {}; kappa_max = {:.6} per pair per unit time at r_peak = {:.4} (crossing)",
            self.n_total,
            self.n_total as f64 / self.area,
            self.dt,
            calibration::kappa_max(lx, ly, v),
            calibration::r_peak(lx, ly),
        ));
        notes.push(format!(
            "micro: radius cap r_cap = {:.4}, largest realisable rate kappa_cap = {:.6}",
            self.r_cap,
            self.curve.kappa_cap()
        ));
        if self.estimation == Estimation::Local {
            notes.push(format!(
                "micro: local estimation, R = {}: expected other robots within R (N - 1) F(R) = {:.3}",
                self.r_sense,
                calibration::expected_neighbours(self.n_total, self.r_sense, lx, ly)
            ));
        }
        match self.calibration {
            Calibration::Consistent | Calibration::SelfConsistent | Calibration::Simulated => {
                for sl in &self.slots {
                    if sl.dynamic {
                        continue;
                    }
                    let kap: f64 = sl.ch[..sl.nch]
                        .iter()
                        .map(|&c| match self.chans[c].kind {
                            ChanKind::Fixed { kappa, .. } => kappa,
                            ChanKind::Ctrl { .. } => 0.0,
                        })
                        .sum();
                    let (p, q) = (sl.p, sl.q);
                    if kap > self.curve.kappa_cap() {
                        notes.push(format!(
                            "micro: task pair ({p},{q}): target per-pair rate {kap:.6} exceeds kappa_cap = {:.6}: infeasible, radius capped at {:.4} (realised rate {:.1}% of the target; counted in `saturated`); choose a smaller time scale s",
                            self.curve.kappa_cap(),
                            self.r_cap,
                            100.0 * self.curve.kappa_cap() / kap
                        ));
                    } else {
                        let r = self.curve.radius(kap);
                        notes.push(format!(
                            "micro: task pair ({p},{q}): target per-pair rate {kap:.6}, radius {r:.4}"
                        ));
                        // The crossing rule sees distances at step ends: a
                        // pair that passes through the disc within one step
                        // (a chord shorter than the relative step, up to
                        // 2 v dt) is missed, which the calibration of
                        // continuous encounters does not know (about 7% of
                        // the encounters at r = 1.3 v dt, 2% at 2.5 v dt).
                        let step = self.v * self.dt;
                        if self.interaction == Interaction::Crossing && r > 0.0 && r < 5.0 * step {
                            notes.push(format!(
                                "micro: task pair ({p},{q}): its radius {r:.4} is only {:.1} times the step v dt = {step:.4}: the crossing rule misses pairs that pass through each other's radius within one step, so the realised rate falls short of the target (about 7% at 1.3 v dt, 2% at 2.5 v dt, 0.5% at 5 v dt); use a smaller micro.dt",
                                r / step
                            ));
                        }
                    }
                }
                if self.any_dynamic {
                    notes.push(
                        "micro: controlled radii are recomputed every step; targets above kappa_cap are capped and counted in `saturated`".into(),
                    );
                }
                if self.interaction == Interaction::Proximity {
                    notes.push("micro: interaction = proximity fires every step while a pair is inside its radius: realised rates exceed the calibrated targets (paper reproduction only)".into());
                }
            }
            Calibration::Paper => {
                notes.push("micro: calibration = paper (AMB-14): per-channel radii from the paper's formulas, reproduction only".into());
                let nf = self.n_total as f64;
                for ch in &self.chans {
                    if let ChanKind::Fixed { .. } = ch.kind {
                        let e = Est {
                            yi: self.initial[ch.i] as f64 / nf,
                            ci: self.initial[ch.i] as f64,
                            cj: self.initial[ch.j] as f64,
                            size: nf,
                        };
                        let (a, ..) = self.eval_chan_any(ch, e, &[]);
                        let r = (a / PI).sqrt();
                        notes.push(format!(
                            "micro: paper calibration, channel ({},{}) at the initial counts: a = {a:.4}, r = {:.4}{}",
                            ch.i,
                            ch.j,
                            r.min(self.r_cap),
                            if r > self.r_cap { " (capped)" } else { "" }
                        ));
                    }
                }
                if self.interaction != Interaction::Proximity {
                    notes.push(format!(
                        "micro: calibration = paper with interaction = {:?}; the paper's rule is proximity",
                        self.interaction
                    ));
                }
            }
        }
        notes
    }
}

/// `dt / tau_m`, and the squared communication radius with its rounds.
type Smoothing = (Option<f64>, Option<(f64, u32)>);

/// `[micro] memory` and `communication` (MODEL.md §14.3): `dt / tau_m`,
/// and the squared radius with the rounds.
///
/// # Errors
/// Either without local estimation; a memory shorter than one step; a
/// radius or a number of rounds out of range.
fn memory_and_communication(spec: &MicroSpec, local: bool, dt: f64) -> Result<Smoothing> {
    let memory = match spec.memory {
        None => None,
        Some(0.0) => None,
        Some(t) if t.is_finite() && t >= dt => Some(dt / t),
        Some(t) => {
            return Err(Error::invalid(
                "micro.memory",
                format!("must be 0 (none) or at least one step, dt = {dt} (simulation time), and finite; got {t}"),
            ))
        }
    };
    let communication = match &spec.communication {
        None => None,
        Some(c) => {
            if !(c.radius.is_finite() && c.radius > 0.0) {
                return Err(Error::invalid(
                    "micro.communication.radius",
                    format!("must be positive and finite, got {}", c.radius),
                ));
            }
            match c.rounds.unwrap_or(1) {
                0 => None,
                r @ 1..=1000 => Some((c.radius * c.radius, r)),
                r => {
                    return Err(Error::invalid(
                        "micro.communication.rounds",
                        format!("must be 0 (none) to 1000, got {r}"),
                    ))
                }
            }
        }
    };
    if !local && (memory.is_some() || communication.is_some()) {
        let key = if memory.is_some() {
            "micro.memory"
        } else {
            "micro.communication"
        };
        return Err(Error::invalid(
            key,
            "applies to estimation = \"local\" (global estimates are exact)",
        ));
    }
    Ok((memory, communication))
}
