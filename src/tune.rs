//! Gain design: `ensemble tune` searches a box of numeric spec keys for the
//! point that minimises a per-trial objective (a tracking error, plus a
//! weight times the effort `switch_rate`), one cell at a time.
//!
//! * Common random numbers: every candidate runs the same `R` replicate
//!   seeds, `trial_seed(master, "tune", r)`, which do not depend on the
//!   candidate. Two candidates differ by their parameters, not by seed
//!   noise, and a candidate's score is a deterministic function of its
//!   parameters: the search is reproducible, and evaluating a point again
//!   would return the same value (so the incumbent is re-evaluated with
//!   fresh seeds only, in the confirmation).
//! * The optimiser is the Nelder-Mead simplex of the `argmin` crate, on the
//!   unit cube that maps onto the box (linearly, or in logarithms with
//!   `--log-scale`); a vertex outside the cube is simulated at its
//!   projection onto it and scored worse by its distance from the cube. Nelder-Mead needs no gradient (the objective of a
//!   stochastic simulation has none worth estimating at these sample sizes),
//!   copes with a few parameters, and argmin is a maintained crate whose
//!   solver we can bound by evaluations. The search stops when the budget of
//!   evaluations is spent, when the best score has improved by less than its
//!   standard error over the last `10 d` evaluations (`d` parameters), or
//!   when the simplex has collapsed onto one point.
//! * A candidate with a failed trial scores +infinity (a wrong number is
//!   worse than none); its objective over the finished trials is still
//!   recorded.
//! * The confirmation runs the best point and the starting point on `R`
//!   fresh seeds (`trial_seed(master, "tune-confirm", r)`, shared by the
//!   two, so the difference is paired) and reports the difference of their
//!   mean scores with its 95% Student-t interval.
//! * Outputs in the folder: `evaluations.parquet` and `trials.parquet`
//!   (every candidate's trials; both rewritten atomically after every new
//!   evaluation), `best.toml`, `manifest.json`. `--resume` reads
//!   the evaluations back and replays the search: the optimiser asks for the
//!   same points in the same order, so the finished folder is the one an
//!   uninterrupted run writes, byte for byte.

use crate::error::{did_you_mean, Error, Result};
use crate::metrics;
use crate::output::provenance::Provenance;
use crate::output::schema::trials;
use crate::output::tables::switch_rate;
use crate::output::{f64_col, read_parquet, u64_col, write_atomic, write_parquet};
use crate::plan::{recorder, CellPlan, Scratch};
use crate::progress::TuneProgress;
use crate::rng::{trial_rng, trial_seed};
use crate::spec;
use crate::stats::{t95_half_width, Moments};
use crate::sweep::{Request, Sweep};
use argmin::core::observers::{Observe, ObserverMode};
use argmin::core::{CostFunction, Executor, KV};
use argmin::solver::neldermead::NelderMead;
use polars::prelude::*;
use rayon::prelude::*;
use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// The metrics a tune can minimise (columns of trials.parquet).
pub const OBJECTIVES: [&str; 5] = [
    trials::RMSE,
    "rmse_late",
    "mae",
    "max_abs_err",
    trials::SWITCH_RATE,
];

/// A per-trial metric to minimise, one of [`OBJECTIVES`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Objective {
    Rmse,
    RmseLate,
    Mae,
    MaxAbsErr,
    SwitchRate,
}

impl Objective {
    /// The objective named `name`.
    ///
    /// # Errors
    /// A name not in [`OBJECTIVES`] (exit 2, with a suggestion).
    fn parse(name: &str) -> Result<Objective> {
        const ALL: [Objective; 5] = [
            Objective::Rmse,
            Objective::RmseLate,
            Objective::Mae,
            Objective::MaxAbsErr,
            Objective::SwitchRate,
        ];
        OBJECTIVES
            .iter()
            .position(|&o| o == name)
            .map(|q| ALL[q])
            .ok_or_else(|| {
                Error::invalid(
                    "--objective",
                    format!(
                        "`{name}` is not one of {}{}",
                        OBJECTIVES.join(", "),
                        did_you_mean(name, OBJECTIVES)
                    ),
                )
            })
    }

    /// Its value for a trial with these tracking errors (none: the trial
    /// did not finish) and switch rate.
    fn value(self, tr: Option<&metrics::Tracking>, effort: f64) -> f64 {
        let nan = f64::NAN;
        match self {
            Objective::SwitchRate => effort,
            Objective::Rmse => tr.map_or(nan, |t| t.rmse),
            Objective::RmseLate => tr.map_or(nan, |t| t.rmse_late),
            Objective::Mae => tr.map_or(nan, |t| t.mae),
            Objective::MaxAbsErr => tr.map_or(nan, |t| t.max_abs_err),
        }
    }
}

/// The columns of evaluations.parquet before the parameters' (one per
/// tuned key, named by it) and after them.
pub mod columns {
    /// Before the parameters.
    pub const LEADING: [&str; 2] = ["evaluation", "iteration"];
    /// After them.
    pub const STATS: [&str; 7] = [
        "objective_mean",
        "objective_se",
        "effort_mean",
        "effort_se",
        "score_mean",
        "score_se",
        "failed",
    ];
}

/// The file names of a tune's folder.
pub mod files {
    /// Every evaluated candidate, in the order of evaluation.
    pub const EVALUATIONS: &str = "evaluations.parquet";
    /// Every candidate's trials: objective, effort, failed, per replicate.
    pub const TRIALS: &str = "trials.parquet";
    /// The spec with the best parameters written in.
    pub const BEST: &str = "best.toml";
    /// The request, the result and the confirmation.
    pub const MANIFEST: &str = "manifest.json";
    /// A Pareto run's front: one row per effort weight.
    pub const FRONT: &str = "front.parquet";
    /// The folder's lock: the one every command writing a results folder
    /// takes, so that a tune and a sweep never write one folder.
    pub const LOCK: &str = crate::lock::LOCK_FILE;
}

/// One tuned key and its range.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    /// Dotted spec key (`control.gains.10`).
    pub key: String,
    /// Lower end of the range.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

impl Param {
    /// Parse `KEY=LO:HI`.
    ///
    /// # Errors
    /// Not of that form, bounds that are not finite numbers, an empty range,
    /// or (with `log`) a bound that is not positive; each names the argument.
    pub fn parse(arg: &str, log: bool) -> Result<Param> {
        let bad = |msg: String| Error::invalid(format!("--param {arg}"), msg);
        let (key, range) = arg
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=LO:HI, e.g. control.gains.10=0:10".into()))?;
        let (lo, hi) = range
            .split_once(':')
            .ok_or_else(|| bad(format!("the range `{range}` is not LO:HI")))?;
        let num = |s: &str| -> Result<f64> {
            s.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| bad(format!("`{}` is not a finite number", s.trim())))
        };
        let (lo, hi) = (num(lo)?, num(hi)?);
        if !(lo < hi) {
            return Err(bad(format!("empty range: {lo} is not below {hi}")));
        }
        if log && lo <= 0.0 {
            return Err(bad(format!(
                "--log-scale needs a positive range, got a lower end of {lo}"
            )));
        }
        let key = key.trim().to_string();
        if key.is_empty() {
            return Err(bad("empty key".into()));
        }
        Ok(Param { key, lo, hi })
    }
}

/// What `ensemble tune` was asked.
#[derive(Debug, Clone)]
pub struct TuneRequest {
    /// The spec's path (for messages) and text.
    pub origin: String,
    /// The spec, verbatim.
    pub spec_text: String,
    /// `--set` overrides, applied before the parameters.
    pub sets: Vec<String>,
    /// The tuned keys.
    pub params: Vec<Param>,
    /// Search in logarithms of the parameters.
    pub log_scale: bool,
    /// The per-trial metric to minimise ([`OBJECTIVES`]).
    pub objective: String,
    /// Weight of the effort (`switch_rate`) added to the objective.
    pub effort_weight: f64,
    /// Candidates to evaluate at most.
    pub budget: u64,
    /// Replicates per candidate (default: the spec's).
    pub replicates: Option<u64>,
    /// Master seed (default: the spec's).
    pub seed: Option<u64>,
    /// Worker threads (0: all cores).
    pub threads: usize,
    /// Output folder.
    pub out: PathBuf,
    /// Continue a folder's search.
    pub resume: bool,
    /// No progress lines.
    pub quiet: bool,
}

/// One evaluated candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The parameters, in the order of the request.
    pub values: Vec<f64>,
    /// Mean and SE over the replicates of the objective (finished trials).
    pub objective: (f64, f64),
    /// Mean and SE of `switch_rate` (finished trials).
    pub effort: (f64, f64),
    /// Mean and SE of objective + weight x effort, per trial; +inf when a
    /// trial failed.
    pub score: (f64, f64),
    /// Failed trials.
    pub failed: u64,
    /// Per replicate: objective, effort and whether the trial failed.
    pub trials: Vec<TrialValues>,
    /// The simplex's iteration that asked for it (0: the starting simplex).
    pub iteration: u64,
}

/// The difference between the best and the starting point on fresh seeds.
#[derive(Debug, Clone)]
pub struct Confirmation {
    /// Replicates (shared seeds).
    pub replicates: u64,
    /// Mean score of the best and of the starting point, with their SEs.
    pub best: (f64, f64),
    /// The starting point's.
    pub start: (f64, f64),
    /// Mean of the paired differences best - start, its SE and 95% interval.
    pub difference: (f64, f64, f64, f64),
    /// Failed trials of the best and of the starting point.
    pub failed: (u64, u64),
}

/// A finished tune.
#[derive(Debug, Clone)]
pub struct TuneReport {
    /// Every candidate, in order.
    pub evaluations: Vec<Evaluation>,
    /// Index of the best.
    pub best: usize,
    /// The starting point's parameters.
    pub start: Vec<f64>,
    /// Candidates that came from a previous run's table.
    pub reused: usize,
    /// Why the search ended.
    pub stopped: String,
    /// Fresh seeds for the best and the start.
    pub confirmation: Confirmation,
    /// The best on the confirmation's fresh seeds: objective, effort and
    /// score with their SEs.
    pub confirmed: Evaluation,
}

/// Per-trial values of one candidate: objective, effort, failed.
pub type TrialValues = (f64, f64, bool);

/// The problem: the request resolved, its worker pool, and the log of
/// evaluations (a cache by parameter bits, for the simplex's repeated
/// points and for `--resume`).
struct Tuner<'a> {
    req: &'a TuneRequest,
    pool: rayon::ThreadPool,
    master: u64,
    replicates: u64,
    objective: Objective,
    log: RefCell<Log>,
    progress: TuneProgress,
    /// The simplex's iteration, counted by [`Iterations`].
    iteration: Rc<Cell<u64>>,
    /// The starting point and its unit-cube point: [`Tuner::values`] gives
    /// the spec's value itself there, not its round trip through the
    /// logarithm (which can differ in the last bit).
    start: Vec<f64>,
    start_unit: Vec<f64>,
}

/// Counts the simplex's iterations for [`Evaluation::iteration`]: 0 while
/// the starting simplex is evaluated, then k during iteration k.
struct Iterations(Rc<Cell<u64>>);

impl<I> Observe<I> for Iterations {
    fn observe_init(
        &mut self,
        _: &str,
        _: &I,
        _: &KV,
    ) -> std::result::Result<(), argmin::core::Error> {
        self.0.set(1);
        Ok(())
    }

    fn observe_iter(&mut self, _: &I, _: &KV) -> std::result::Result<(), argmin::core::Error> {
        self.0.set(self.0.get() + 1);
        Ok(())
    }
}

#[derive(Default)]
struct Log {
    evals: Vec<Evaluation>,
    /// From a previous run, by parameter bits.
    previous: HashMap<Vec<u64>, Evaluation>,
    reused: usize,
    /// Already evaluated in this run, by bits: index into `evals`.
    seen: HashMap<Vec<u64>, usize>,
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

impl Tuner<'_> {
    /// The parameters at unit-cube point `x` (projected onto the cube).
    fn values(&self, x: &[f64]) -> Vec<f64> {
        self.req
            .params
            .iter()
            .zip(x)
            .enumerate()
            .map(|(q, (p, &u))| {
                if self
                    .start_unit
                    .get(q)
                    .is_some_and(|s| s.to_bits() == u.to_bits())
                {
                    return self.start[q];
                }
                let u = if u.is_nan() { 0.5 } else { u.clamp(0.0, 1.0) };
                if self.req.log_scale {
                    (p.lo.ln() + u * (p.hi.ln() - p.lo.ln()))
                        .exp()
                        .clamp(p.lo, p.hi)
                } else {
                    (p.lo + u * (p.hi - p.lo)).clamp(p.lo, p.hi)
                }
            })
            .collect()
    }

    /// The unit-cube point of parameters `v`.
    fn unit(&self, v: &[f64]) -> Vec<f64> {
        unit_point(self.req, v)
    }

    /// The `--set` arguments of a candidate.
    fn sets(&self, values: &[f64]) -> Vec<String> {
        let mut sets = self.req.sets.clone();
        for (p, v) in self.req.params.iter().zip(values) {
            sets.push(format!("{}={v:?}", p.key));
        }
        sets
    }

    /// The one cell of the spec at `values`.
    fn plan(&self, values: &[f64]) -> Result<CellPlan> {
        plan_at(self.req, &self.sets(values), self.replicates)
    }

    /// Run replicates `0..n` of the plan on seed stream `stream`.
    fn trials(&self, plan: &CellPlan, stream: &str, n: u64) -> Vec<TrialValues> {
        let obj = self.objective;
        let master = self.master;
        self.pool.install(|| {
            (0..n)
                .into_par_iter()
                .map_init(Scratch::default, |sc, r| {
                    let mut rng = trial_rng(trial_seed(master, stream, r));
                    let mut out = plan.run(&mut rng, sc);
                    let tr = metrics::score(plan, &mut out, recorder(sc));
                    let effort = switch_rate(plan, &out).unwrap_or(f64::NAN);
                    (obj.value(tr.as_ref(), effort), effort, out.stop.failed())
                })
                .collect()
        })
    }

    /// Score per-trial values.
    fn summarise(&self, values: Vec<f64>, t: &[TrialValues]) -> Evaluation {
        let (mut o, mut e, mut s) = (Moments::default(), Moments::default(), Moments::default());
        let mut failed = 0;
        for tv in t {
            failed += tv.2 as u64;
            o.push(tv.0);
            e.push(tv.1);
            s.push(self.score(tv));
        }
        let score = if failed > 0 || s.n < t.len() as u64 {
            (f64::INFINITY, f64::NAN)
        } else {
            (s.mean(), s.se())
        };
        Evaluation {
            values,
            objective: (o.mean(), o.se()),
            effort: (e.mean(), e.se()),
            score,
            failed,
            trials: t.to_vec(),
            iteration: self.iteration.get(),
        }
    }

    /// Evaluate the candidate at unit-cube point `x`: from this run's log,
    /// a previous run's table, or by simulation (then the table is
    /// rewritten).
    fn evaluate(&self, x: &[f64]) -> Result<Evaluation> {
        let values = self.values(x);
        let key = bits(&values);
        if let Some(&q) = self.log.borrow().seen.get(&key) {
            return Ok(self.log.borrow().evals[q].clone());
        }
        if self.log.borrow().evals.len() as u64 >= self.req.budget {
            return Err(Error::invalid("--budget", "spent"));
        }
        if let Some(why) = self.stalled() {
            return Err(Error::invalid("tune", why));
        }
        let previous = self.log.borrow_mut().previous.remove(&key);
        let ev = match previous {
            Some(ev) => {
                self.log.borrow_mut().reused += 1;
                ev
            }
            None => {
                let plan = self.plan(&values)?;
                let t = self.trials(&plan, "tune", self.replicates);
                self.summarise(values, &t)
            }
        };
        {
            let mut log = self.log.borrow_mut();
            let q = log.evals.len();
            log.evals.push(ev.clone());
            log.seen.insert(key, q);
        }
        self.write_evaluations()?;
        {
            let log = self.log.borrow();
            let best = &log.evals[best_of(&log.evals)];
            let incumbent = format!("{:.6} at {}", best.score.0, self.describe(&best.values));
            self.progress.update(
                log.evals.len() as u64,
                &format!(
                    "tune: {}/{} {} score {:.6} (SE {:.2e}); best {incumbent}",
                    log.evals.len(),
                    self.req.budget,
                    self.describe(&ev.values),
                    ev.score.0,
                    ev.score.1,
                ),
                &incumbent,
            );
        }
        Ok(ev)
    }

    /// Evaluations in the window of [`Tuner::stalled`].
    fn window(&self) -> usize {
        10 * self.req.params.len()
    }

    /// A trial's score.
    fn score(&self, t: &TrialValues) -> f64 {
        let w = self.req.effort_weight;
        if w == 0.0 {
            t.0
        } else {
            t.0 + w * t.1
        }
    }

    /// Why the search should stop before the budget: over the last
    /// [`Tuner::window`] evaluations the best score improved by less than
    /// the standard error of that improvement (paired over the common
    /// seeds, so a real improvement far below each score's own SE counts).
    fn stalled(&self) -> Option<String> {
        let log = self.log.borrow();
        let (n, w) = (log.evals.len(), self.window());
        if n <= w {
            return None;
        }
        let now = &log.evals[best_of(&log.evals)];
        let before = &log.evals[best_of(&log.evals[..n - w])];
        if !(now.score.0.is_finite() && before.score.0.is_finite()) {
            return None;
        }
        let mut d = Moments::default();
        for (b, a) in before.trials.iter().zip(&now.trials) {
            d.push(self.score(b) - self.score(a));
        }
        let (gain, se) = (d.mean(), d.se());
        (gain < se || (gain == 0.0 && se == 0.0)).then(|| {
            format!(
                "over the last {w} evaluations the best score improved by {gain:.3e}, less than the SE {se:.3e} of that improvement (paired over the seeds)"
            )
        })
    }

    fn describe(&self, values: &[f64]) -> String {
        format!("[{}]", describe(&self.req.params, values, ", "))
    }

    fn write_evaluations(&self) -> Result<()> {
        let log = self.log.borrow();
        // Trials first: a table of evaluations never names one whose trials
        // are missing.
        let mut tr = trials_frame(&log.evals)?;
        write_parquet(&self.req.out.join(files::TRIALS), &mut tr, None)?;
        let mut df = evaluations_frame(&self.req.params, &log.evals)?;
        write_parquet(&self.req.out.join(files::EVALUATIONS), &mut df, None)
    }
}

/// The cell of a spec with these sets, checked to be a task model with one
/// cell.
fn plan_at(req: &TuneRequest, sets: &[String], replicates: u64) -> Result<CellPlan> {
    let sw = Sweep::resolve(Request {
        origin: req.origin.clone(),
        spec_text: req.spec_text.clone(),
        sets: sets.to_vec(),
        replicates: Some(replicates),
        seed: req.seed,
        timeseries: false,
    })?;
    if sw.cells.len() != 1 {
        return Err(Error::invalid(
            &req.origin,
            format!(
                "tune explores one cell at a time, and the spec has {} (remove [grid] and [[zip]], or give each axis one value that is not a tuned key: --set 'grid.KEY=[VALUE]')",
                sw.cells.len()
            ),
        ));
    }
    if !sw.task_model {
        return Err(Error::invalid(
            &req.origin,
            "tune needs a task model (its objective is a tracking error or the switch rate); a [network] has neither",
        ));
    }
    Ok(sw.cells.into_iter().next().expect("one cell").plan)
}

/// The index of the lowest score (the first of equals).
fn best_of(evals: &[Evaluation]) -> usize {
    let mut b = 0;
    for (q, e) in evals.iter().enumerate() {
        if e.score.0 < evals[b].score.0 {
            b = q;
        }
    }
    b
}

/// Column names of the parameters in evaluations.parquet: the keys.
fn evaluations_frame(params: &[Param], evals: &[Evaluation]) -> Result<DataFrame> {
    let col = |name: &str, f: &dyn Fn(&Evaluation) -> f64| -> Column {
        Column::new(name.into(), evals.iter().map(f).collect::<Vec<f64>>())
    };
    let [evaluation, iteration] = columns::LEADING;
    let [om, os, em, es, sm, ss, failed] = columns::STATS;
    let mut cols = vec![
        Column::new(
            evaluation.into(),
            (0..evals.len() as u64).collect::<Vec<u64>>(),
        ),
        Column::new(
            iteration.into(),
            evals.iter().map(|e| e.iteration).collect::<Vec<u64>>(),
        ),
    ];
    for (q, p) in params.iter().enumerate() {
        cols.push(col(&p.key, &|e| e.values[q]));
    }
    cols.push(col(om, &|e| e.objective.0));
    cols.push(col(os, &|e| e.objective.1));
    cols.push(col(em, &|e| e.effort.0));
    cols.push(col(es, &|e| e.effort.1));
    cols.push(col(sm, &|e| e.score.0));
    cols.push(col(ss, &|e| e.score.1));
    cols.push(Column::new(
        failed.into(),
        evals.iter().map(|e| e.failed).collect::<Vec<u64>>(),
    ));
    DataFrame::new_infer_height(cols).map_err(|e| Error::table(files::EVALUATIONS, e))
}

/// Every trial of every evaluation, in order (long format).
fn trials_frame(evals: &[Evaluation]) -> Result<DataFrame> {
    let (mut ev, mut rep, mut obj, mut eff, mut failed) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (q, e) in evals.iter().enumerate() {
        for (r, t) in e.trials.iter().enumerate() {
            ev.push(q as u64);
            rep.push(r as u64);
            obj.push(t.0);
            eff.push(t.1);
            failed.push(t.2);
        }
    }
    DataFrame::new_infer_height(vec![
        Column::new("evaluation".into(), ev),
        Column::new("replicate".into(), rep),
        Column::new("objective".into(), obj),
        Column::new("effort".into(), eff),
        Column::new("failed".into(), failed),
    ])
    .map_err(|e| Error::table(files::TRIALS, e))
}

/// The evaluations of a previous run's tables.
fn read_evaluations(dir: &Path, params: &[Param]) -> Result<Vec<Evaluation>> {
    let path = dir.join(files::EVALUATIONS);
    let df = read_parquet(&path)?;
    let tp = dir.join(files::TRIALS);
    let tr = read_parquet(&tp)?;
    let (tev, tobj, teff) = (
        u64_col(&tr, "evaluation")?,
        f64_col(&tr, "objective")?,
        f64_col(&tr, "effort")?,
    );
    let tfail: Vec<bool> = tr
        .column("failed")
        .and_then(|c| c.bool().cloned())
        .map_err(|e| Error::table(&tp, e))?
        .iter()
        .map(|v| v != Some(false))
        .collect();
    let mut per: Vec<Vec<TrialValues>> = vec![Vec::new(); df.height()];
    for q in 0..tev.len() {
        // Rows of an evaluation beyond the table are those of a run killed
        // between writing the two files (trials first): it is simulated
        // again.
        if let Some(slot) = per.get_mut(tev[q] as usize) {
            slot.push((tobj[q], teff[q], tfail[q]));
        }
    }
    let vals: Vec<Vec<f64>> = params
        .iter()
        .map(|p| f64_col(&df, &p.key))
        .collect::<Result<_>>()?;
    let g = |n: &str| f64_col(&df, n);
    let (om, os, em, es, sm, ss) = (
        g("objective_mean")?,
        g("objective_se")?,
        g("effort_mean")?,
        g("effort_se")?,
        g("score_mean")?,
        g("score_se")?,
    );
    let failed = u64_col(&df, "failed")?;
    let iteration = u64_col(&df, "iteration")?;
    Ok(per
        .into_iter()
        .enumerate()
        .map(|(r, trials)| Evaluation {
            values: vals.iter().map(|c| c[r]).collect(),
            objective: (om[r], os[r]),
            effort: (em[r], es[r]),
            score: (sm[r], ss[r]),
            failed: failed[r],
            trials,
            iteration: iteration[r],
        })
        .collect())
}

/// The tuner as argmin's problem (borrowed, so that its log outlives a
/// search that ends in an error).
struct Cost<'t, 'a>(&'t Tuner<'a>);

impl CostFunction for Cost<'_, '_> {
    type Param = Vec<f64>;
    type Output = f64;

    /// The score at the projection of `x` onto the cube, plus (outside it)
    /// a penalty that grows with the distance: the simplex then turns back
    /// into the box instead of collapsing onto its faces.
    fn cost(&self, x: &Vec<f64>) -> std::result::Result<f64, argmin::core::Error> {
        let out: f64 = x
            .iter()
            .map(|&u| {
                if u.is_nan() {
                    1.0
                } else {
                    (u - u.clamp(0.0, 1.0)).abs()
                }
            })
            .sum();
        // Inside the cube no penalty is added: `0 * inf` would make a failed
        // candidate's +infinity NaN, which the simplex cannot order.
        self.0
            .evaluate(x)
            .map(|e| {
                if out > 0.0 {
                    e.score.0 + out * e.score.0.abs().max(1e-12)
                } else {
                    e.score.0
                }
            })
            .map_err(|e| argmin::core::Error::msg(e.to_string()))
    }
}

/// The unit-cube point of parameters `v` under `req`'s ranges and scale.
fn unit_point(req: &TuneRequest, v: &[f64]) -> Vec<f64> {
    req.params
        .iter()
        .zip(v)
        .map(|(p, &x)| {
            if req.log_scale {
                (x.ln() - p.lo.ln()) / (p.hi.ln() - p.lo.ln())
            } else {
                (x - p.lo) / (p.hi - p.lo)
            }
        })
        .collect()
}

/// The request's identity in the manifest: a resumed run must be asked the
/// same.
fn fingerprint(req: &TuneRequest, master: u64, replicates: u64) -> serde_json::Value {
    use crate::output::provenance::Provenance;
    serde_json::json!({
        // The build, as a sweep's run key has it: a rebuilt binary does
        // not finish another build's tune.
        "version": Provenance::VERSION,
        "git_rev": Provenance::GIT_REV,
        "source_hash": Provenance::SOURCE_HASH,
        "spec": req.spec_text,
        "sets": req.sets,
        "params": req.params.iter().map(|p| serde_json::json!({"key": p.key, "lo": p.lo, "hi": p.hi})).collect::<Vec<_>>(),
        "log_scale": req.log_scale,
        "objective": req.objective,
        "effort_weight": req.effort_weight,
        "budget": req.budget,
        "replicates": replicates,
        "seed": master,
    })
}

/// The spec's table with `sets` applied, as [`Sweep::resolve`] applies
/// them.
fn table_with(req: &TuneRequest, sets: &[String]) -> Result<toml::Table> {
    let mut table = spec::parse_table(&req.spec_text, &req.origin)?;
    for s in sets {
        let (k, v) = spec::parse_set(s)?;
        spec::set_dotted(&mut table, &k, v)?;
    }
    Ok(table)
}

/// `key=value` for each parameter, joined by `sep`.
pub fn describe(params: &[Param], values: &[f64], sep: &str) -> String {
    params
        .iter()
        .zip(values)
        .map(|(p, v)| format!("{}={v:.6}", p.key))
        .collect::<Vec<_>>()
        .join(sep)
}

/// The starting point: the spec's value of each key where it has one in
/// the range, else the middle of the range (of its logarithm with
/// `--log-scale`).
fn start_values(req: &TuneRequest) -> Result<Vec<f64>> {
    let table = table_with(req, &req.sets)?;
    Ok(req
        .params
        .iter()
        .map(|p| {
            let found = spec::get_dotted(&table, &p.key)
                .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)));
            match found {
                Some(v) if v >= p.lo && v <= p.hi => v,
                _ if req.log_scale => (0.5 * (p.lo.ln() + p.hi.ln())).exp(),
                _ => 0.5 * (p.lo + p.hi),
            }
        })
        .collect())
}

/// Run a tune (see the module docs).
///
/// # Errors
/// Bad parameters, objective, budget or spec (exit 2, naming them), a
/// folder in use or holding another tune, I/O.
pub fn run(req: &TuneRequest) -> Result<TuneReport> {
    if req.params.is_empty() {
        return Err(Error::invalid(
            "--param",
            "at least one KEY=LO:HI is needed",
        ));
    }
    for (q, p) in req.params.iter().enumerate() {
        if req.params[..q].iter().any(|o| o.key == p.key) {
            return Err(Error::invalid(format!("--param {}", p.key), "given twice"));
        }
    }
    let objective = Objective::parse(&req.objective)?;
    if !(req.effort_weight.is_finite() && req.effort_weight >= 0.0) {
        return Err(Error::invalid(
            "--effort-weight",
            format!("must be a finite number >= 0, got {}", req.effort_weight),
        ));
    }
    let vertices = req.params.len() as u64 + 1;
    if req.budget < vertices {
        return Err(Error::invalid(
            "--budget",
            format!(
                "must be at least {vertices} evaluations (the starting simplex of {} parameters), got {}",
                req.params.len(),
                req.budget
            ),
        ));
    }
    // The spec at its starting point: every key must exist and take a number.
    let start = start_values(req)?;
    let base = Sweep::resolve(Request {
        origin: req.origin.clone(),
        spec_text: req.spec_text.clone(),
        sets: req.sets.clone(),
        replicates: req.replicates,
        seed: req.seed,
        timeseries: false,
    })?;
    // A grid value wins over the tuned one in every cell: every candidate
    // would run the axis's value.
    let covers = |a: &str, b: &str| a == b || b.strip_prefix(a).is_some_and(|r| r.starts_with('.'));
    for p in &req.params {
        for k in base.grid.axes.iter().flat_map(|a| &a.keys) {
            if covers(k, &p.key) || covers(&p.key, k) {
                return Err(Error::invalid(
                    format!("--param {}", p.key),
                    format!("is also the grid axis `{k}`, whose value wins in every cell, so no candidate would differ: remove the axis to tune the key"),
                ));
            }
        }
    }
    let (master, replicates) = (base.seed, base.replicates);
    if replicates < 2 {
        return Err(Error::invalid(
            "--replicates",
            "tune needs at least 2 replicates per candidate (a standard error)",
        ));
    }
    let threads = if req.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        req.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::invalid("--threads", e.to_string()))?;
    let tuner = Tuner {
        req,
        pool,
        master,
        replicates,
        objective,
        log: RefCell::new(Log::default()),
        progress: TuneProgress::new(req.budget, req.quiet),
        iteration: Rc::new(Cell::new(0)),
        start: start.clone(),
        start_unit: unit_point(req, &start),
    };
    // Every key is checked before anything is written: unknown keys, values
    // that are not numbers, a grid, and both ends of every range (a range
    // the spec rejects at one end would fail halfway through the search).
    tuner.plan(&start)?;
    for end in [0.0, 1.0] {
        let corner = tuner.values(&vec![end; req.params.len()]);
        tuner.plan(&corner).map_err(|e| {
            Error::invalid(
                "--param",
                format!(
                    "the spec rejects the {} end of the ranges ({}): {e}",
                    if end == 0.0 { "lower" } else { "upper" },
                    tuner.describe(&corner)
                ),
            )
        })?;
    }

    let _lock = crate::lock::acquire(&req.out, files::LOCK, crate::lock::Mode::Exclusive)?;
    crate::lock::refuse_foreign(&req.out, "tune")?;
    let man_path = req.out.join(files::MANIFEST);
    let ev_path = req.out.join(files::EVALUATIONS);
    let print = fingerprint(req, master, replicates);
    if ev_path.exists() || man_path.exists() {
        if !req.resume {
            return Err(Error::invalid(
                "--out",
                format!(
                    "{} already holds a tune; --resume continues it, or choose another --out",
                    req.out.display()
                ),
            ));
        }
        let old: serde_json::Value = std::fs::read_to_string(&man_path)
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default();
        if old.get("request") != Some(&print) {
            return Err(Error::invalid(
                "--resume",
                format!(
                    "{} was written by a different request (spec, sets, parameters, objective, budget, replicates, seed or build); rerun it as it was, or choose another --out",
                    req.out.display()
                ),
            ));
        }
        if ev_path.exists() {
            let mut log = tuner.log.borrow_mut();
            for ev in read_evaluations(&req.out, &req.params)? {
                // A table cut short (it cannot be: both are written
                // atomically, trials first) would just be simulated again.
                if ev.trials.len() as u64 == replicates {
                    log.previous.insert(bits(&ev.values), ev);
                }
            }
        }
    }
    // The manifest first: a resumed run can check its request.
    let mut manifest = serde_json::json!({
        "kind": "tune",
        "version": Provenance::VERSION,
        "git_rev": Provenance::GIT_REV,
        "spec_path": req.origin,
        "request": print,
        "complete": false,
    });
    write_atomic(&man_path, pretty(&manifest).as_bytes())?;

    // The simplex: the start and one step of a quarter of the cube along
    // each axis (inwards at the far side).
    let x0 = tuner.unit(&start);
    let first = tuner.evaluate(&x0)?;
    if first.failed == 0 && !first.score.0.is_finite() {
        // Not a bad region but an objective these trials do not define
        // (`rmse_late` with `late_from` past every output time, say).
        return Err(Error::invalid(
            "--objective",
            format!(
                "`{}` is not finite for the trials of the starting point (mean {}, effort {}), although none failed: choose another objective or fix the spec",
                req.objective, first.objective.0, first.effort.0
            ),
        ));
    }
    let mut simplex = vec![x0.clone()];
    for q in 0..x0.len() {
        let mut x = x0.clone();
        x[q] = if x[q] + 0.25 <= 1.0 {
            x[q] + 0.25
        } else {
            x[q] - 0.25
        };
        simplex.push(x);
    }
    // The simplex's vertices first, in its order, so that a value the spec
    // rejects is an error here (the solver's start unwraps their costs, and
    // finds them in the log).
    for x in &simplex[1..] {
        tuner.evaluate(x)?;
    }
    // The simplex's own test only ends a search whose vertices have
    // collapsed onto one point (a corner of the box, say): a spread of
    // scores about the SE is no reason to stop, since with common seeds
    // nearby points differ by much less than their SE.
    let tol = if first.score.0.is_finite() {
        1e-12 * first.score.0.abs().max(1e-300)
    } else {
        1e-300
    };
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(tol)
        .map_err(|e| Error::invalid("tune", e.to_string()))?;
    let budget = req.budget;
    let outcome = Executor::new(Cost(&tuner), solver)
        .configure(|s| s.max_iters(budget.saturating_mul(4)))
        .add_observer(Iterations(tuner.iteration.clone()), ObserverMode::Always)
        .timer(false)
        .run();
    let stopped = match outcome {
        Ok(r) => format!("{}", r.state().termination_status),
        Err(e) => {
            if tuner.log.borrow().evals.len() as u64 >= budget {
                "budget of evaluations spent".to_string()
            } else if let Some(why) = tuner.stalled() {
                why
            } else {
                // A candidate's own error (a value the spec rejects).
                return Err(Error::invalid("tune", e.to_string()));
            }
        }
    };
    tuner.progress.finish();
    let (evals, reused) = {
        let log = tuner.log.borrow();
        (log.evals.clone(), log.reused)
    };
    let best = best_of(&evals);

    // Fresh seeds, shared by the best and the start: a paired difference.
    let bp = tuner.plan(&evals[best].values)?;
    let sp = tuner.plan(&start)?;
    let tb = tuner.trials(&bp, "tune-confirm", replicates);
    let ts = tuner.trials(&sp, "tune-confirm", replicates);
    let eb = tuner.summarise(evals[best].values.clone(), &tb);
    let es = tuner.summarise(start.clone(), &ts);
    let w = req.effort_weight;
    let mut d = Moments::default();
    let mut unpaired = 0u64;
    for (b, s) in tb.iter().zip(&ts) {
        let v = tuner.score(b) - tuner.score(s);
        if v.is_finite() {
            d.push(v);
        } else {
            unpaired += 1;
        }
    }
    let h = t95_half_width(d.sd(), d.n);
    let difference = if unpaired == 0 {
        (d.mean(), d.se(), d.mean() - h, d.mean() + h)
    } else {
        // A failed trial scores +infinity, and so does its point: the
        // difference is the points' (minus infinity where only the start
        // failed, NaN where both did), with no interval. The pairs left
        // would describe only the seeds on which both finished.
        let nan = f64::NAN;
        (eb.score.0 - es.score.0, nan, nan, nan)
    };
    let confirmation = Confirmation {
        replicates,
        best: eb.score,
        start: es.score,
        difference,
        failed: (eb.failed, es.failed),
    };

    // best.toml: the spec, the sets and the best parameters in one table,
    // with a reference file's relative path made absolute (it was relative
    // to the spec's folder, and best.toml lives in another).
    let mut table = table_with(req, &tuner.sets(&evals[best].values))?;
    let relative = spec::get_dotted(&table, "reference.path")
        .and_then(|v| v.as_str())
        .filter(|p| Path::new(p).is_relative())
        .map(str::to_string);
    if let Some(rel) = relative {
        let base = Path::new(&req.origin).parent().unwrap_or(Path::new(""));
        let abs =
            std::path::absolute(base.join(&rel)).map_err(|e| Error::io(base.join(&rel), e))?;
        spec::set_dotted(
            &mut table,
            "reference.path",
            toml::Value::String(abs.display().to_string()),
        )?;
    }
    let body = toml::to_string(&table).map_err(|e| Error::invalid("best.toml", e.to_string()))?;
    let text = format!(
        "# Written by `ensemble tune` from {}: the best of {} candidates, {} = {:.6} (SE {:.2e}).\n{body}",
        req.origin,
        evals.len(),
        if w == 0.0 {
            req.objective.clone()
        } else {
            format!("{} + {w} switch_rate", req.objective)
        },
        evals[best].score.0,
        evals[best].score.1
    );
    let best_path = req.out.join(files::BEST);
    if evals[best].score.0.is_finite() {
        write_atomic(&best_path, text.as_bytes())?;
    } else {
        // Every candidate had a failed trial: no best to run (and none left
        // from an earlier tune in this folder).
        match std::fs::remove_file(&best_path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(Error::io(&best_path, e)),
        }
    }

    let params: serde_json::Map<String, serde_json::Value> = req
        .params
        .iter()
        .zip(&evals[best].values)
        .map(|(p, v)| (p.key.clone(), serde_json::json!(v)))
        .collect();
    let startm: serde_json::Map<String, serde_json::Value> = req
        .params
        .iter()
        .zip(&start)
        .map(|(p, v)| (p.key.clone(), serde_json::json!(v)))
        .collect();
    manifest["complete"] = serde_json::json!(true);
    manifest["evaluations"] = serde_json::json!(evals.len());
    manifest["stopped"] = serde_json::json!(stopped);
    manifest["best"] = serde_json::json!({
        "evaluation": best,
        "params": params,
        "score_mean": json_num(evals[best].score.0),
        "score_se": json_num(evals[best].score.1),
    });
    manifest["start"] = serde_json::json!({ "params": startm });
    manifest["confirmation"] = serde_json::json!({
        "seeds": "tune-confirm",
        "replicates": replicates,
        "best_score_mean": json_num(eb.score.0),
        "best_score_se": json_num(eb.score.1),
        "start_score_mean": json_num(es.score.0),
        "start_score_se": json_num(es.score.1),
        "best_failed": eb.failed,
        "start_failed": es.failed,
        "difference_mean": json_num(confirmation.difference.0),
        "difference_se": json_num(confirmation.difference.1),
        "difference_ci95": [json_num(confirmation.difference.2), json_num(confirmation.difference.3)],
    });
    write_atomic(&man_path, pretty(&manifest).as_bytes())?;
    Ok(TuneReport {
        evaluations: evals,
        best,
        start,
        reused,
        stopped,
        confirmation,
        confirmed: eb,
    })
}

/// One point of a Pareto front: a tune at one effort weight.
#[derive(Debug, Clone)]
pub struct FrontPoint {
    /// The effort weight.
    pub weight: f64,
    /// Its subfolder's tune.
    pub report: TuneReport,
}

/// `--pareto K`: `K` tunes at effort weights `W k / (K - 1)`, `k = 0..K`,
/// each in `OUT/w<k>/`, and `OUT/front.parquet` with each best's objective
/// and effort on the confirmation's fresh seeds. `W` is `--effort-weight`
/// when given, else twice the weight at which the two terms are equal at the
/// starting point (its objective over its effort, from the first tune).
///
/// # Errors
/// As [`run`]; `K < 2`.
pub fn pareto(req: &TuneRequest, k: usize) -> Result<Vec<FrontPoint>> {
    if k < 2 {
        return Err(Error::invalid(
            "--pareto",
            format!("needs at least 2 weights, got {k}"),
        ));
    }
    // Checked here too: the first tune runs at weight 0, and 0 (or less)
    // would otherwise stand for "derive the largest weight".
    if !(req.effort_weight.is_finite() && req.effort_weight >= 0.0) {
        return Err(Error::invalid(
            "--effort-weight",
            format!("must be a finite number >= 0, got {}", req.effort_weight),
        ));
    }
    let sub = |q: usize, w: f64| TuneRequest {
        effort_weight: w,
        out: req.out.join(format!("w{q}")),
        ..req.clone()
    };
    let mut front = Vec::with_capacity(k);
    let first = run(&sub(0, 0.0))?;
    let top = if req.effort_weight > 0.0 {
        req.effort_weight
    } else {
        let s = &first.evaluations[0];
        let w = 2.0 * s.objective.0 / s.effort.0;
        if !(w.is_finite() && w > 0.0) {
            return Err(Error::invalid(
                "--pareto",
                format!(
                    "the starting point's objective ({}) and effort ({}) give no weight; give the largest with --effort-weight",
                    s.objective.0, s.effort.0
                ),
            ));
        }
        w
    };
    front.push(FrontPoint {
        weight: 0.0,
        report: first,
    });
    for q in 1..k {
        let w = top * (q as f64 / (k - 1) as f64);
        front.push(FrontPoint {
            weight: w,
            report: run(&sub(q, w))?,
        });
    }
    let col = |name: &str, f: &dyn Fn(&FrontPoint) -> f64| -> Column {
        Column::new(name.into(), front.iter().map(f).collect::<Vec<f64>>())
    };
    let mut cols = vec![col("weight", &|p| p.weight)];
    for (q, p) in req.params.iter().enumerate() {
        cols.push(col(&p.key, &|f| {
            f.report.evaluations[f.report.best].values[q]
        }));
    }
    cols.push(col("objective_mean", &|f| f.report.confirmed.objective.0));
    cols.push(col("objective_se", &|f| f.report.confirmed.objective.1));
    cols.push(col("effort_mean", &|f| f.report.confirmed.effort.0));
    cols.push(col("effort_se", &|f| f.report.confirmed.effort.1));
    let mut df = DataFrame::new_infer_height(cols).map_err(|e| Error::table(files::FRONT, e))?;
    write_parquet(&req.out.join(files::FRONT), &mut df, None)?;
    Ok(front)
}

fn json_num(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn pretty(v: &serde_json::Value) -> String {
    serde_json::to_string_pretty(v).unwrap_or_default() + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run killed between writing trials.parquet and evaluations.parquet
    /// leaves one evaluation's trials beyond the table: they are ignored
    /// (the evaluation runs again), and every evaluation in the table reads
    /// back as written.
    #[test]
    fn tables_read_back_and_a_half_written_evaluation_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let params = vec![Param::parse("control.gains.10=0:1", false).unwrap()];
        let ev = |x: f64, iteration: u64| Evaluation {
            values: vec![x],
            objective: (x, 0.1),
            effort: (0.5, 0.01),
            score: (x + 0.5, 0.1),
            failed: 0,
            trials: vec![(x, 0.5, false), (x + 0.1, 0.4, false)],
            iteration,
        };
        let all = vec![ev(0.25, 0), ev(0.5, 0), ev(0.75, 1)];
        let mut tr = trials_frame(&all).unwrap();
        write_parquet(&dir.path().join(files::TRIALS), &mut tr, None).unwrap();
        let mut df = evaluations_frame(&params, &all[..2]).unwrap();
        write_parquet(&dir.path().join(files::EVALUATIONS), &mut df, None).unwrap();
        let back = read_evaluations(dir.path(), &params).unwrap();
        assert_eq!(back, all[..2].to_vec());
    }

    #[test]
    fn params_parse_and_refuse_bad_ranges() {
        let p = Param::parse("control.gains.10=0:10", false).unwrap();
        assert_eq!(
            (p.key.as_str(), p.lo, p.hi),
            ("control.gains.10", 0.0, 10.0)
        );
        for bad in [
            "control.gains.10",
            "k=1",
            "k=a:2",
            "k=2:1",
            "k=1:1",
            "=0:1",
            "k=0:inf",
        ] {
            let e = Param::parse(bad, false).unwrap_err();
            assert!(e.to_string().contains("--param"), "{bad}: {e}");
        }
        assert!(
            Param::parse("k=0:1", true).is_err(),
            "log scale needs lo > 0"
        );
    }
}
