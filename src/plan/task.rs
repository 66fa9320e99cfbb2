//! A task model's cell: initial counts, the SSA network (pairwise or
//! triadic, open or controlled, with its rates, gains and reference) or the
//! micro engine, and the reference samples of the metrics.

use super::{CellPlan, EnginePlan, MAX_FLEET};
use crate::engine::dwell::{Dwell, DwellDist};
use crate::engine::micro::Micro;
use crate::engine::task::{ChannelSpec, Control, Method, TaskSsa};
use crate::engine::{Budget, Floor};
use crate::error::{Error, Result};
use crate::model::ode::{solve_replicator, Tolerances, Trajectory};
use crate::model::{parse_entry_key, validate_simplex, Model};
use crate::spec::{
    CompareClock, ControlSpec, EngineName, GainUnits, KMax, LawName, MethodName, MuMode, RateMode,
    ReferenceKind, Sampling, SignMode, Spec, SsaNetwork,
};
use std::sync::Arc;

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

pub(super) fn task_plan(
    spec: &Spec,
    model: Model,
    t_end: f64,
    dt_out: f64,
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
    // The entries whose gain was given per pair (divided by s below).
    let mut per_pair = Vec::new();
    if let Some(c) = &spec.control {
        for (i, j, v, key) in entries(&c.gains, m, &edges, "control.gains")? {
            if v < 0.0 {
                return Err(Error::invalid(
                    format!("control.gains.{key}"),
                    format!("gains are non-negative, got {v}"),
                ));
            }
            let mut gv = if c.gain_units == GainUnits::PerPair {
                per_pair.push((i * m + j, key.clone(), v));
                nf * v
            } else {
                v
            };
            if !gv.is_finite() {
                return Err(Error::invalid(
                    format!("control.gains.{key}"),
                    format!("N = {nf} times the per-pair gain {v:e} overflows"),
                ));
            }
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
    // The law's saturation (checked even when the controller is off).
    let k_max = match &spec.control {
        Some(c) => law_k_max(c, m, &edges, &controlled)?,
        None => Vec::new(),
    };
    if let Some(c) = spec.control.as_ref().filter(|c| c.k_max.is_some()) {
        if c.law != LawName::Saturated {
            notes.push(format!(
                "control.k_max is checked but not used: control.law = \"{}\"",
                c.law.as_str()
            ));
        }
    }
    // The formula law (checked whatever the law, used by "expression").
    let mut formula = None;
    if let Some(c) = &spec.control {
        match (&c.formula, c.law) {
            (Some(f), law) => {
                let parsed = crate::model::law::ExprLaw::parse(f, m, "control.formula")?;
                if law == LawName::Expression {
                    if !parsed.has_interval_form() {
                        // The f64 parser knows Euler's number as `e` too,
                        // the interval one only as `E`.
                        let bare_e = f
                            .split(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
                            .any(|tok| tok == "e");
                        let hint = if bare_e {
                            " (`e`: write `E` for Euler's number)"
                        } else {
                            ""
                        };
                        return Err(Error::invalid(
                            "control.formula",
                            format!("`{f}` uses an operator without an interval form{hint} (the supported ones: + - * / ^, min, max, abs, sqrt, exp, ln, sin, cos, tanh, and the constants PI, E, TAU), so Extrande cannot bound it"),
                        ));
                    }
                    formula = Some(Arc::new(parsed));
                } else {
                    notes.push(format!(
                        "control.formula is checked but not used: control.law = \"{}\"",
                        law.as_str()
                    ));
                }
            }
            (None, LawName::Expression) => {
                return Err(Error::invalid(
                    "control.formula",
                    "control.law = \"expression\" needs the formula of K^c_ij, e.g. formula = \"G * (Ystar_i / Y_i - 1)\"",
                ))
            }
            (None, _) => {}
        }
        if let Some(rb) = c.rate_bound {
            if !(rb.is_finite() && rb > 0.0) {
                return Err(Error::invalid(
                    "control.rate_bound",
                    format!("must be positive and finite (ODE units), got {rb}"),
                ));
            }
            if c.law != LawName::Expression {
                notes.push(format!(
                    "control.rate_bound is checked but not used: control.law = \"{}\"",
                    c.law.as_str()
                ));
            }
        }
        if c.law == LawName::Expression && c.enabled != Some(false) {
            if micro_spec.is_some() {
                return Err(Error::invalid(
                    "control.law",
                    "\"expression\" runs in the pairwise SSA; the micro engine takes \"paper\" or \"saturated\"",
                ));
            }
            if ssa.network == SsaNetwork::Triadic {
                return Err(Error::invalid(
                    "control.law",
                    "\"expression\" runs in the pairwise network; the triadic one takes \"paper\" or \"saturated\"",
                ));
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
                if !(s0.is_finite() && s0 > 0.0) {
                    return Err(Error::invalid(
                        "ssa.pair_rates",
                        format!(
                            "the implied time scale N c / |K| is {s0}, and it must be positive and finite (rates of 0 on every edge imply none); set ssa.time_scale"
                        ),
                    ));
                }
                notes.push(format!("implied time scale s = N c / |K| = {s0:.6}"));
                s0
            }
        }
        None => 1.0,
    };
    // A per-pair gain acts on counts per unit of simulation time, like an
    // explicit rate: per_pair = s G / N (MODEL.md §0), so G = N alpha / s
    // (N alpha at s = 1, as the captions' conversion of §6.1).
    for (q, key, v) in &per_pair {
        g[*q] /= s;
        if !g[*q].is_finite() {
            return Err(Error::invalid(
                format!("control.gains.{key}"),
                format!("N = {nf} times the per-pair gain {v:e} over s = {s} overflows"),
            ));
        }
    }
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
    // A reference from data: what the controller tracks and the metrics'
    // truth.
    let data_ref = super::reference::load(
        &spec.reference,
        spec.base_dir.as_deref(),
        &model,
        t_end,
        dt_out,
    )?
    .map(|(tr, info)| (Arc::new(tr), info));
    // The controller, shared by both networks.
    let mut ctl = None;
    if let Some(c) = &control {
        if c.gains.is_empty() {
            return Err(Error::invalid(
                "control.gains",
                "no gains: give at least one, keyed \"ij\", or set control.enabled = false",
            ));
        }
        let lambda = match &data_ref {
            Some((tr, _)) => tr.knots().map_or(0.0, |k| k.slope_bound()),
            None => model.lipschitz_bound(),
        };
        // A constant reference moves by nothing in any window; nor, over the
        // whole trial, does a model reference whose payoffs are all equal
        // (Λ at its floor, where the default overflows at a small s).
        let h = c.lookahead.unwrap_or_else(|| {
            let h = 0.02 / (s * lambda);
            if lambda > 0.0 && h.is_finite() {
                h
            } else {
                t_end / s
            }
        });
        if !(h.is_finite() && h > 0.0) {
            return Err(Error::invalid(
                "control.lookahead",
                format!("must be positive, got {h}"),
            ));
        }
        // The frozen method steps by h while every rate is 0: a trial can
        // take t_end / (s h) such steps (and none past the float spacing).
        let idle_steps = t_end / s / h;
        if c.method == MethodName::Frozen && !(idle_steps <= 1e9) {
            return Err(Error::invalid(
                "control.lookahead",
                format!("{h:e} is the frozen method's step while every rate is 0, and a trial to t_end = {t_end} could take {idle_steps:.3e} of them (at most 1e9): use a longer look-ahead"),
            ));
        }
        if micro_spec.is_some() && (c.lookahead.is_some() || c.method != MethodName::default()) {
            notes.push("control.method and control.lookahead are checked but not used by the micro engine (only by its micro.ssa_peer cells)".into());
        }
        let reference = match &data_ref {
            Some((tr, _)) => tr.clone(),
            None => Arc::new(model_reference(
                &model,
                ReferenceKind::Replicator,
                None,
                t_end,
            )?),
        };
        let method = match c.method {
            MethodName::Extrande => Method::Extrande { h },
            MethodName::Frozen => Method::Frozen { h },
        };
        ctl = Some(Control {
            reference,
            lambda,
            method,
            k_max: k_max.clone(),
            formula: formula.clone(),
            rate_bound: c.rate_bound,
        });
    }
    let floor = match &micro_spec {
        Some(ms) => ms.floor.unwrap_or_default(),
        None => floor,
    };
    let mut counters: Vec<String> = Vec::new();
    let explore: Option<Vec<f64>> = match &model.exploration {
        None => None,
        Some(crate::model::explore::Exploration::Parallel { rates }) => Some(rates.clone()),
        Some(crate::model::explore::Exploration::Eigen { .. }) => {
            return Err(Error::invalid(
                "model.exploration.form",
                "\"eigen\" (the replicator-mutator) has no robot mechanism: it runs in `ensemble analyze` and `ensemble ode` only; the engines take form = \"parallel\"",
            ))
        }
    };
    let engine = if let Some(ms) = &micro_spec {
        let saturated = ctl.is_some() && !k_max.is_empty();
        let reference = ctl.map(|c| c.reference);
        let mut micro = Micro::new(ms, m, &model.k, initial, s, floor, g, controlled, reference)
            .map_err(|e| match e {
                Error::Invalid { topic, msg }
                    if !topic.starts_with("micro") && topic != "model" =>
                {
                    Error::invalid(format!("micro.{topic}"), msg)
                }
                other => other,
            })?;
        if saturated {
            micro.saturate(&k_max)?;
        }
        if let Some(rates) = &explore {
            micro.set_exploration(rates);
        }
        counters = micro.counter_columns();
        notes.extend(micro.notes());
        EnginePlan::Micro(micro)
    } else {
        let net = match ssa.network {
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
        };
        let net = match &explore {
            Some(rates) => net.with_exploration(rates),
            None => net,
        };
        EnginePlan::Task(match ssa_dwell(&ssa)? {
            Some(d) => net.with_dwell(d)?,
            None => net,
        })
    };
    let records_busy = match &engine {
        EnginePlan::Task(t) => t.has_dwell(),
        EnginePlan::Micro(mi) => mi.has_dwell(),
        EnginePlan::Network(_) => false,
    };
    // Clocks and reference samples.
    let (tau_grid, tau_end) = match spec.compare_clock {
        CompareClock::Reference => (t_grid.iter().map(|&t| t / s).collect::<Vec<_>>(), t_end / s),
        CompareClock::Simulation => (t_grid.clone(), t_end),
    };
    let ref_traj: Arc<Trajectory> = match (&data_ref, spec.reference.kind) {
        (Some((tr, _)), _) => tr.clone(),
        (None, kind) => Arc::new(model_reference(
            &model,
            kind,
            reference_dwell(spec, kind)?,
            t_end,
        )?),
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
        records_busy,
        peer: None,
        species: model.tasks.clone(),
        engine,
        model: Some(model),
        n_total,
        s,
        rec_grid: Arc::new(tau_grid.clone()),
        tau_grid: Arc::new(tau_grid),
        t_grid,
        tau_end,
        reference: Some(reference),
        reference_info: data_ref.map(|(_, info)| info),
        late_from,
        budget,
        notes,
    })
}

/// The mean of `ssa.dwell` (reference time units), `None` without dwell.
///
/// # Errors
/// An invalid table, or a law other than the exponential (the busy robots
/// of the SSA are released at a constant rate).
fn ssa_dwell(ssa: &crate::spec::SsaSpec) -> Result<Option<f64>> {
    let Some(spec) = &ssa.dwell else {
        return Ok(None);
    };
    if spec.dist != DwellDist::Exponential {
        return Err(Error::invalid(
            "ssa.dwell.dist",
            format!(
                "the SSA releases busy robots at a constant rate: dist = \"exponential\" only, got \"{}\" (fixed and lognormal dwell times run in [micro])",
                spec.dist.name()
            ),
        ));
    }
    Ok(Dwell::new(spec, "ssa.dwell")?.map(|d| d.mean()))
}

/// The saturation `k_max` of every entry under `law = "saturated"` (`M * M`
/// values, infinite where unclipped), or empty under the paper's law.
fn law_k_max(
    c: &ControlSpec,
    m: usize,
    edges: &[(usize, usize)],
    controlled: &[bool],
) -> Result<Vec<f64>> {
    let positive = |key: &str, v: f64| -> Result<f64> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(Error::invalid(
                key,
                format!("must be positive and finite (ODE units), got {v}"),
            ))
        }
    };
    // Checked under every law (so that a grid over control.law can keep one
    // k_max), used only by "saturated".
    let table = match &c.k_max {
        None => None,
        Some(KMax::One(v)) => {
            let v = positive("control.k_max", *v)?;
            Some(
                (0..m * m)
                    .map(|q| if controlled[q] { v } else { f64::INFINITY })
                    .collect::<Vec<f64>>(),
            )
        }
        Some(KMax::Entries(map)) => {
            let mut out = vec![f64::INFINITY; m * m];
            for (i, j, v, key) in entries(map, m, edges, "control.k_max")? {
                let topic = format!("control.k_max.{key}");
                if !controlled[i * m + j] {
                    return Err(Error::invalid(
                        topic,
                        format!("({i},{j}) is not a controlled entry (give it a gain)"),
                    ));
                }
                out[i * m + j] = positive(&topic, v)?;
            }
            Some(out)
        }
    };
    match (c.law, table) {
        (LawName::Saturated, Some(t)) => Ok(t),
        (LawName::Saturated, None) => Err(Error::invalid(
            "control.k_max",
            "control.law = \"saturated\" needs the bound on |K^c_ij|: k_max = 2.0, or per entry k_max = { \"10\" = 2.0 }",
        )),
        _ => Ok(Vec::new()),
    }
}

/// The mean dwell time (reference time units) that the reference of kind
/// `kind` accounts for in the cell `spec`: under `"pairwise_mean_field"`,
/// that of `ssa.dwell` or `micro.dwell` (MODEL.md §14.1); `None` for the
/// other kinds and without dwell times.
///
/// # Errors
/// An invalid dwell table, or `"pairwise_mean_field"` with dwell times that
/// are not exponential (§14.1 gives the macro counterpart of exponential
/// ones only).
pub fn reference_dwell(spec: &Spec, kind: ReferenceKind) -> Result<Option<f64>> {
    if kind != ReferenceKind::PairwiseMeanField {
        return Ok(None);
    }
    let table = match spec.engine {
        // The SSA's busy robots are exponential already (its own check).
        EngineName::Ssa => return spec.ssa.as_ref().map_or(Ok(None), ssa_dwell),
        EngineName::Micro => spec.micro.as_ref().and_then(|m| m.dwell.as_ref()),
    };
    let topic = "micro.dwell";
    let Some(table) = table else {
        return Ok(None);
    };
    let Some(dwell) = Dwell::new(table, topic)? else {
        return Ok(None);
    };
    if table.dist != DwellDist::Exponential {
        return Err(Error::invalid(
            "reference",
            format!(
                "\"pairwise_mean_field\" with {topic}.dist = \"{}\": the mean field with busy robots (MODEL.md §14.1) is that of exponential dwell times; use dist = \"exponential\" or reference = \"replicator\"",
                table.dist.name()
            ),
        ));
    }
    Ok(Some(dwell.mean()))
}

/// The reference of a model-defined kind on `[0, t_end]` from `model.y0`:
/// the replicator with K (the controller's reference: exploration is the
/// robots' behaviour, not part of the target), or the pairwise mean field
/// K − Kᵀ with the model's exploration (what the open-loop pairwise SSA
/// follows), with busy robots when `dwell` holds a mean dwell time
/// ([`Model::dwell_mean_field`], MODEL.md §14.1; see [`reference_dwell`]).
/// The kinds from data are loaded by [`super::reference::load`].
///
/// # Errors
/// An ODE that cannot be integrated, named as an error of the model.
pub fn model_reference(
    model: &Model,
    kind: ReferenceKind,
    dwell: Option<f64>,
    t_end: f64,
) -> Result<Trajectory> {
    let m = model.m;
    match (kind, dwell) {
        (ReferenceKind::PairwiseMeanField, Some(d)) => {
            let mf = model.pairwise_mean_field();
            model
                .dwell_mean_field(d, t_end, Tolerances::default())
                .map_err(|e| {
                    reference_failed(e, "the pairwise mean field with dwell times", &mf.k, m)
                })
        }
        (ReferenceKind::PairwiseMeanField, None) => {
            let mf = model.pairwise_mean_field();
            crate::model::explore::Field::of_model(model, true)?
                .solve(&model.y0, t_end, Tolerances::default())
                .map_err(|e| reference_failed(e, "the pairwise mean-field reference", &mf.k, m))
        }
        _ => solve_replicator(&model.k, m, &model.y0, t_end, Tolerances::default())
            .map_err(|e| reference_failed(e, "the replicator reference", &model.k, m)),
    }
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
