//! Statistical regression checks between two sweeps of the same grid: per
//! cell and metric a two-sample test (Welch's t on means; `absent` where one
//! side has values and every trial of the other failed), Fisher's exact tests
//! on the trials without a finite value of each metric (`<metric>_missing`),
//! on the failed trials (`failed`) and on extinction counts, optionally
//! Kolmogorov-Smirnov on the rmse distribution, Holm-Bonferroni over all
//! tests; or, with `exact`, identical tables. Reads both folders' tables and returns a report; printing is the
//! caller's.

use crate::error::{Error, Result};
use crate::output::compare::table_diffs;
use crate::output::read::Table;
use crate::output::schema::{self, trials};
use statrs::distribution::{ContinuousCDF, Discrete, Hypergeometric, StudentsT};
use std::collections::BTreeMap;
use std::path::Path;

/// What to test.
#[derive(Debug, Clone)]
pub struct CheckOptions {
    /// Family-wise error rate.
    pub alpha: f64,
    /// Metrics (columns of trials.parquet); empty = the defaults.
    pub metrics: Vec<String>,
    /// Also run a KS test on the rmse distribution of each cell.
    pub ks: bool,
}

/// One test.
#[derive(Debug, Clone)]
pub struct TestRow {
    /// Cell label (its axis values).
    pub cell: String,
    /// Metric (or `<metric>_missing`, `failed`, `p_extinct`, `rmse_ks`).
    pub metric: String,
    /// Test name.
    pub test: &'static str,
    /// Baseline estimate.
    pub baseline: f64,
    /// Candidate estimate.
    pub candidate: f64,
    /// 95% interval of candidate - baseline (NaN where not defined).
    pub ci: (f64, f64),
    /// Raw p-value.
    pub p: f64,
    /// Rejected after Holm-Bonferroni.
    pub rejected: bool,
    /// Sample sizes.
    pub n: (usize, usize),
}

/// The result of a check.
#[derive(Debug, Clone)]
pub struct CheckReport {
    /// Every test, in cell then metric order.
    pub tests: Vec<TestRow>,
    /// The alpha used.
    pub alpha: f64,
}

impl CheckReport {
    /// Tests rejected after correction.
    pub fn regressions(&self) -> impl Iterator<Item = &TestRow> {
        self.tests.iter().filter(|t| t.rejected)
    }
}

/// The suffix of a metric's test of its missing values: the fraction of a
/// cell's trials without a finite value of it.
pub const MISSING_SUFFIX: &str = "_missing";

/// The test of the fraction of a cell's trials that failed (their
/// `stop_reason` is a failure: max_events, wall_budget, non_finite,
/// count_overflow, rate_bound).
pub const FAILED_METRIC: &str = "failed";

/// Columns that identify a trial or describe the run, never tested.
const ID_COLUMNS: [&str; 5] = [
    trials::CELL_ID,
    trials::REPLICATE,
    trials::SEED,
    trials::ENGINE,
    trials::STOP_REASON,
];

/// Default metrics: the tracking errors (task models) or the final counts.
fn default_metrics(df: &Table) -> Vec<String> {
    let names = df.names();
    let tracking: Vec<String> = trials::TRACKING
        .iter()
        .filter(|m| names.iter().any(|n| n == *m))
        .map(|m| m.to_string())
        .collect();
    if !tracking.is_empty() {
        return tracking;
    }
    names
        .into_iter()
        .filter(|n| n.starts_with(trials::FINAL_PREFIX))
        .collect()
}

/// The grid axes of the trials table at `path` ([`schema::table_axes`]).
fn axis_columns(df: &Table, path: &Path) -> Result<Vec<String>> {
    schema::table_axes(path, &df.names(), false)
}

fn cell_labels(df: &Table, axes: &[String]) -> Result<Vec<String>> {
    let mut labels = vec![String::new(); df.rows()];
    for a in axes {
        let s = df.text(a)?;
        for (q, l) in labels.iter_mut().enumerate() {
            if !l.is_empty() {
                l.push_str(", ");
            }
            l.push_str(&format!("{a}={}", s[q].as_deref().unwrap_or("null")));
        }
    }
    Ok(labels)
}

struct Sample {
    groups: BTreeMap<String, Vec<usize>>,
    df: Table,
}

fn load(dir: &Path) -> Result<(Sample, Vec<String>)> {
    let path = dir.join(schema::files::TRIALS);
    let df = Table::read(&path)?;
    let axes = axis_columns(&df, &path)?;
    let labels = cell_labels(&df, &axes)?;
    let cells = df.u64(trials::CELL_ID)?;
    let mut groups: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (q, l) in labels.into_iter().enumerate() {
        let key = if l.is_empty() {
            format!("cell {}", cells[q])
        } else {
            l
        };
        groups.entry(key).or_default().push(q);
    }
    Ok((Sample { groups, df }, axes))
}

/// The mean of `x` (not empty), taken from its first value: a column of one
/// value has exactly that value as its mean, whatever its length (`sum / n`
/// rounds, differently for different lengths, and Welch's test would then
/// see two identical constant columns as different).
fn mean(x: &[f64]) -> f64 {
    let x0 = x[0];
    x0 + x.iter().map(|v| v - x0).sum::<f64>() / x.len() as f64
}

/// Values beyond this size are scaled by the largest before [`welch`]
/// squares them.
const WELCH_SCALE_ABOVE: f64 = 1e100;

/// The row of Fisher's exact test for `k1` of `n1` trials against `k2` of
/// `n2`, with the two fractions as the estimates.
fn counts_row(cell: &str, metric: String, (k1, n1): (u64, u64), (k2, n2): (u64, u64)) -> TestRow {
    TestRow {
        cell: cell.to_string(),
        metric,
        test: "fisher",
        baseline: k1 as f64 / n1 as f64,
        candidate: k2 as f64 / n2 as f64,
        ci: (f64::NAN, f64::NAN),
        p: fisher(k1, n1, k2, n2),
        rejected: false,
        n: (n1 as usize, n2 as usize),
    }
}

/// Welch's two-sample t test: (diff, 95% CI, p).
pub fn welch(a: &[f64], b: &[f64]) -> (f64, (f64, f64), f64) {
    // The test is the same on scaled values; scaled down, the squared
    // deviations of very large values (beyond about 1e150) cannot overflow
    // (an infinite variance made every such test pass with p = 1).
    let big = a.iter().chain(b).fold(0.0f64, |m, v| m.max(v.abs()));
    if big > WELCH_SCALE_ABOVE && big.is_finite() {
        let scaled = |x: &[f64]| x.iter().map(|v| v / big).collect::<Vec<f64>>();
        let (d, (lo, hi), p) = welch(&scaled(a), &scaled(b));
        return (d * big, (lo * big, hi * big), p);
    }
    let n1 = a.len() as f64;
    let n2 = b.len() as f64;
    let m1 = mean(a);
    let m2 = mean(b);
    let v1 = a.iter().map(|x| (x - m1).powi(2)).sum::<f64>() / (n1 - 1.0);
    let v2 = b.iter().map(|x| (x - m2).powi(2)).sum::<f64>() / (n2 - 1.0);
    let diff = m2 - m1;
    let (a1, a2) = (v1 / n1, v2 / n2);
    let se2 = a1 + a2;
    if !(se2 > 0.0) {
        let p = if diff == 0.0 { 1.0 } else { 0.0 };
        return (diff, (diff, diff), p);
    }
    let se = se2.sqrt();
    // Welch-Satterthwaite, with each side's share of se2 (the squares of
    // the plain form underflow for variances below about 1e-154). The
    // degrees of freedom lie between min(n1, n2) - 1 and n1 + n2 - 2.
    let (w1, w2) = (a1 / se2, a2 / se2);
    let df = 1.0 / (w1 * w1 / (n1 - 1.0) + w2 * w2 / (n2 - 1.0));
    let t = StudentsT::new(0.0, 1.0, df.max(1.0)).expect("finite degrees of freedom >= 1");
    let p = 2.0 * t.sf((diff / se).abs());
    let q = t.inverse_cdf(0.975);
    (diff, (diff - q * se, diff + q * se), p.clamp(0.0, 1.0))
}

/// Fisher's exact test (two-sided) for k1 of n1 against k2 of n2: the sum
/// of the hypergeometric probabilities at most the observed one. They are
/// taken in logarithms: as plain floats, the binomial coefficients of about
/// 1,030 trials or more overflow, and every probability came out NaN.
pub fn fisher(k1: u64, n1: u64, k2: u64, n2: u64) -> f64 {
    let total = n1 + n2;
    let succ = k1 + k2;
    if succ == 0 || succ == total {
        return 1.0;
    }
    let Ok(h) = Hypergeometric::new(total, succ, n1) else {
        return 1.0;
    };
    let ln_obs = h.ln_pmf(k1);
    let lo = succ.saturating_sub(n2);
    let hi = succ.min(n1);
    let mut p = 0.0;
    for k in lo..=hi {
        let ln_pk = h.ln_pmf(k);
        // A relative tolerance of 1e-7 on the probabilities, for ties.
        if ln_pk <= ln_obs + 1e-7 {
            p += ln_pk.exp();
        }
    }
    p.min(1.0)
}

/// Two-sample Kolmogorov-Smirnov test, two-sided: (D, p), exact for
/// n1·n2 <= 10^8 and by the Kolmogorov distribution beyond (see [`crate::ks`]).
pub fn ks(a: &[f64], b: &[f64]) -> (f64, f64) {
    crate::ks::ks(a, b)
}

/// Holm-Bonferroni: which p-values are rejected at family-wise level `alpha`.
pub fn holm(p: &[f64], alpha: f64) -> Vec<bool> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let mut rejected = vec![false; m];
    for (rank, &q) in order.iter().enumerate() {
        if p[q] <= alpha / (m - rank) as f64 {
            rejected[q] = true;
        } else {
            break;
        }
    }
    rejected
}

/// Compare a candidate sweep with a baseline.
///
/// # Errors
/// Missing or malformed tables (exit 3); different grids or unknown metrics
/// (exit 2).
pub fn compare(baseline: &Path, candidate: &Path, opts: &CheckOptions) -> Result<CheckReport> {
    let (base, base_axes) = load(baseline)?;
    let (cand, cand_axes) = load(candidate)?;
    if base_axes != cand_axes {
        return Err(Error::invalid(
            "--candidate",
            format!("the grids differ: baseline axes {base_axes:?}, candidate axes {cand_axes:?}"),
        ));
    }
    let base_cells: Vec<&String> = base.groups.keys().collect();
    let cand_cells: Vec<&String> = cand.groups.keys().collect();
    if base_cells != cand_cells {
        return Err(Error::invalid(
            "--candidate",
            format!("the cells differ: baseline {base_cells:?}, candidate {cand_cells:?}"),
        ));
    }
    let metrics = if opts.metrics.is_empty() {
        default_metrics(&base.df)
    } else {
        opts.metrics.clone()
    };
    let mut cols = Vec::new();
    for m in &metrics {
        if ID_COLUMNS.contains(&m.as_str()) {
            return Err(Error::invalid(format!("--metrics {m}"), "not a metric"));
        }
        let b = base.df.f64(m).map_err(|_| {
            Error::invalid(
                format!("--metrics {m}"),
                "no such column in the baseline trials table",
            )
        })?;
        let c = cand.df.f64(m).map_err(|_| {
            Error::invalid(
                format!("--metrics {m}"),
                "no such column in the candidate trials table",
            )
        })?;
        cols.push((m.clone(), b, c));
    }
    // A column one table has and the other lacks is not a test to skip:
    // the candidate says nothing where the baseline says something.
    let both = |name: &str, b: bool, c: bool| -> Result<bool> {
        match (b, c) {
            (true, false) | (false, true) => Err(Error::invalid(
                "--candidate",
                format!(
                    "the {} trials table has no `{name}` column and the {} has one: \
                     the tables were written by different versions or edited",
                    if b { "candidate" } else { "baseline" },
                    if b { "baseline" } else { "candidate" },
                ),
            )),
            (has, _) => Ok(has),
        }
    };
    let has = |df: &Table, name: &str| df.names().iter().any(|n| n == name);
    let (be, ce) = if both(
        trials::EXTINCT,
        has(&base.df, trials::EXTINCT),
        has(&cand.df, trials::EXTINCT),
    )? {
        let bools = |df: &Table, dir: &Path| {
            df.bools(trials::EXTINCT).ok_or_else(|| {
                Error::table(
                    dir.join(schema::files::TRIALS),
                    "extinct: not a Boolean column",
                )
            })
        };
        (
            Some(bools(&base.df, baseline)?),
            Some(bools(&cand.df, candidate)?),
        )
    } else {
        (None, None)
    };
    let (b_rmse, c_rmse) = if opts.ks {
        if !both(
            trials::RMSE,
            has(&base.df, trials::RMSE),
            has(&cand.df, trials::RMSE),
        )? {
            return Err(Error::invalid(
                "--ks",
                "the trials tables have no `rmse` column (not a task model under tracking)",
            ));
        }
        (
            base.df.f64(trials::RMSE).ok(),
            cand.df.f64(trials::RMSE).ok(),
        )
    } else {
        (None, None)
    };
    // Every trial's stop reason: failed trials are tested on their own,
    // whatever the metrics (a network's final counts stay finite in a trial
    // stopped early, so their missing values would not show the failures).
    let failed = |s: &Sample, dir: &Path| -> Result<Vec<bool>> {
        if !has(&s.df, trials::STOP_REASON) {
            return Ok(vec![false; s.df.rows()]);
        }
        let col = s.df.text(trials::STOP_REASON)?;
        col.iter()
            .map(
                |r| match r.as_deref().map(crate::engine::StopReason::parse) {
                    // A trial without a stop reason did not finish (as the
                    // summary counts it).
                    None => Ok(true),
                    Some(Some(r)) => Ok(r.failed()),
                    Some(None) => Err(Error::table(
                        dir.join(schema::files::TRIALS),
                        format!(
                            "stop_reason: `{}` is not a stop reason",
                            r.as_deref().unwrap_or("null")
                        ),
                    )),
                },
            )
            .collect()
    };
    both(
        trials::STOP_REASON,
        has(&base.df, trials::STOP_REASON),
        has(&cand.df, trials::STOP_REASON),
    )?;
    let (bf, cf) = (failed(&base, baseline)?, failed(&cand, candidate)?);
    let mut tests = Vec::new();
    // Tests of a metric's values (Welch's, or values on one side only): a
    // check without one has compared no metric, whatever the counts say.
    let mut metric_tests = 0usize;
    for (cell, bi) in &base.groups {
        let ci = &cand.groups[cell];
        for (m, b, c) in &cols {
            let x: Vec<f64> = bi.iter().map(|&q| b[q]).filter(|v| v.is_finite()).collect();
            let y: Vec<f64> = ci.iter().map(|&q| c[q]).filter(|v| v.is_finite()).collect();
            if x.len() >= 2 && y.len() >= 2 {
                let (d, int, p) = welch(&x, &y);
                let mb = mean(&x);
                tests.push(TestRow {
                    cell: cell.clone(),
                    metric: m.clone(),
                    test: "welch",
                    baseline: mb,
                    candidate: mb + d,
                    ci: int,
                    p,
                    rejected: false,
                    n: (x.len(), y.len()),
                });
                metric_tests += 1;
            } else if (x.len() >= 2 && y.is_empty() && ci.iter().all(|&q| cf[q]))
                || (x.is_empty() && y.len() >= 2 && bi.iter().all(|&q| bf[q]))
            {
                // One side has values to test and the other none, because
                // every one of its trials failed: different whatever the
                // sample sizes (at 5 trials a side, Fisher's tests of the
                // failures cannot reach the corrected level, and every
                // failed candidate passed). A metric that is null by design
                // in trials that finished (t_extinct where none died) is
                // left to those tests.
                tests.push(TestRow {
                    cell: cell.clone(),
                    metric: m.clone(),
                    test: "absent",
                    baseline: if x.is_empty() { f64::NAN } else { mean(&x) },
                    candidate: if y.is_empty() { f64::NAN } else { mean(&y) },
                    ci: (f64::NAN, f64::NAN),
                    p: 0.0,
                    rejected: false,
                    n: (x.len(), y.len()),
                });
                metric_tests += 1;
            }
            // The trials without a finite value (stopped early, or not
            // finite), as counts: a candidate whose trials fail would
            // otherwise pass on the values that are left, or untested.
            let (n1, n2) = (bi.len() as u64, ci.len() as u64);
            let (k1, k2) = (n1 - x.len() as u64, n2 - y.len() as u64);
            if k1 + k2 > 0 && (k1, k2) != (n1, n2) {
                tests.push(counts_row(
                    cell,
                    format!("{m}{MISSING_SUFFIX}"),
                    (k1, n1),
                    (k2, n2),
                ));
            }
        }
        // Fisher's test of the trials with a flag (failed, extinct) in the
        // cell, where some trial has it.
        let mut flagged = |metric: &str, b: &[bool], c: &[bool]| {
            let k1 = bi.iter().filter(|&&q| b[q]).count() as u64;
            let k2 = ci.iter().filter(|&&q| c[q]).count() as u64;
            if k1 + k2 > 0 {
                let n = (bi.len() as u64, ci.len() as u64);
                tests.push(counts_row(cell, metric.into(), (k1, n.0), (k2, n.1)));
            }
        };
        flagged(FAILED_METRIC, &bf, &cf);
        if let (Some(be), Some(ce)) = (&be, &ce) {
            flagged(schema::summary::P_EXTINCT, be, ce);
        }
        if opts.ks {
            if let (Some(b), Some(c)) = (&b_rmse, &c_rmse) {
                let x: Vec<f64> = bi.iter().map(|&q| b[q]).filter(|v| v.is_finite()).collect();
                let y: Vec<f64> = ci.iter().map(|&q| c[q]).filter(|v| v.is_finite()).collect();
                if !x.is_empty() && !y.is_empty() {
                    let (d, p) = ks(&x, &y);
                    tests.push(TestRow {
                        cell: cell.clone(),
                        metric: "rmse_ks".into(),
                        test: "ks",
                        baseline: 0.0,
                        candidate: d,
                        ci: (f64::NAN, f64::NAN),
                        p,
                        rejected: false,
                        n: (x.len(), y.len()),
                    });
                }
            }
        }
    }
    if metric_tests == 0 {
        // A gate that tests nothing cannot fail: say so instead of passing
        // (on the counts of failed or extinct trials alone, two tables
        // whose every trial failed would pass).
        return Err(Error::invalid(
            "--candidate",
            format!(
                "no test could be run: no cell has at least 2 finite values of {} in both tables \
                 (a replay has one trial per log: compare replays with --exact)",
                metrics.join(", ")
            ),
        ));
    }
    let p: Vec<f64> = tests.iter().map(|t| t.p).collect();
    for (t, r) in tests.iter_mut().zip(holm(&p, opts.alpha)) {
        t.rejected = r;
    }
    Ok(CheckReport {
        tests,
        alpha: opts.alpha,
    })
}

/// Compare the tables of two sweeps exactly (timing columns aside). Returns
/// the differences found, empty when identical.
///
/// # Errors
/// Missing or malformed tables.
pub fn compare_exact(baseline: &Path, candidate: &Path) -> Result<Vec<String>> {
    let mut diffs = Vec::new();
    let mut tables: Vec<String> = schema::files::ALL.iter().map(|s| s.to_string()).collect();
    // A replay of several logs keeps one events table per log.
    let mut per_log = std::collections::BTreeSet::new();
    for dir in [baseline, candidate] {
        if let Ok(rd) = std::fs::read_dir(dir.join("events")) {
            for e in rd.flatten() {
                let name = e.file_name().to_string_lossy().into_owned();
                if name.ends_with(".parquet") {
                    per_log.insert(format!("events/{name}"));
                }
            }
        }
    }
    tables.extend(per_log);
    let mut compared = 0usize;
    for t in &tables {
        let t = t.as_str();
        let (bp, cp) = (baseline.join(t), candidate.join(t));
        match (bp.exists(), cp.exists()) {
            (false, false) => continue,
            (true, false) | (false, true) => {
                diffs.push(format!("{t}: present in only one of the two folders"));
                continue;
            }
            _ => {}
        }
        compared += 1;
        diffs.extend(table_diffs(t, &bp, &cp)?);
    }
    if compared == 0 && diffs.is_empty() {
        // Two wrong paths are not two identical sweeps.
        return Err(Error::table(
            baseline,
            format!(
                "neither this folder nor {} holds a table of a sweep or a replay ({})",
                candidate.display(),
                schema::files::ALL.join(", ")
            ),
        ));
    }
    Ok(diffs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_steps_down() {
        assert_eq!(holm(&[0.001, 0.03, 0.04], 0.05), vec![true, false, false]);
        assert_eq!(holm(&[0.001, 0.02, 0.04], 0.05), vec![true, true, true]);
        assert_eq!(holm(&[0.01, 0.02, 0.03], 0.1), vec![true, true, true]);
        assert_eq!(holm(&[0.5, 0.001], 0.01), vec![false, true]);
    }

    #[test]
    fn fisher_known_value() {
        // Classic tea-tasting table [[3,1],[1,3]]: two-sided p = 0.4857.
        let p = fisher(3, 4, 1, 4);
        assert!((p - 0.485714).abs() < 1e-5, "{p}");
        assert_eq!(fisher(0, 10, 0, 10), 1.0);
    }

    /// Past about 1,030 trials the binomial coefficients overflow as plain
    /// floats (every probability was NaN and p came out 0). Reference values
    /// by exact rational arithmetic (Python's `math.comb` and `Fraction`,
    /// the same tie tolerance).
    #[test]
    fn fisher_holds_for_large_samples() {
        let cases = [
            ((3, 600, 3, 600), 1.0),
            ((2, 600, 12, 600), 0.012443762111842106),
            ((30, 5000, 55, 5000), 0.008553087706692416),
            ((3, 4, 1, 4), 0.4857142857142857),
        ];
        for ((k1, n1, k2, n2), want) in cases {
            let p = fisher(k1, n1, k2, n2);
            assert!(
                (p - want).abs() <= 1e-9 * want,
                "fisher({k1}, {n1}, {k2}, {n2}) = {p}, exact {want}"
            );
        }
    }

    /// Two columns of one constant value are the same sample whatever their
    /// lengths (sum / n put their means 2e-16 apart, and p was 1e-14); tiny
    /// variances give a p-value, not a panic.
    #[test]
    fn welch_of_constant_and_tiny_columns() {
        let (d, _, p) = welch(&[0.1; 10], &[0.1; 100]);
        assert_eq!((d, p), (0.0, 1.0));
        let (d, _, p) = welch(&[0.0, 1e-100], &[0.0, 1e-100]);
        assert_eq!(d, 0.0);
        assert!((p - 1.0).abs() < 1e-12, "{p}");
        let (_, _, p) = welch(&[0.0, 1e-100, 2e-100], &[1e-99, 1.1e-99, 1.2e-99]);
        assert!(p.is_finite() && p < 0.01, "{p}");
    }

    /// The squared deviations of values near 1e160 overflow: the variance
    /// was infinite and the test passed with p = 1. Scaled, it is the test
    /// of the same values at unit size.
    #[test]
    fn welch_of_huge_values_is_the_scaled_test() {
        let a: Vec<f64> = (0..20).map(|k| 1.0 + k as f64 / 20.0).collect();
        let b: Vec<f64> = (0..20).map(|k| 10.0 + k as f64 / 20.0).collect();
        let (d, (lo, hi), p) = welch(&a, &b);
        let big = |x: &[f64]| x.iter().map(|v| v * 1e160).collect::<Vec<f64>>();
        let (dh, (loh, hih), ph) = welch(&big(&a), &big(&b));
        assert!(p < 1e-20, "{p}");
        assert!((ph - p).abs() <= 1e-9 * p, "{ph} against {p}");
        for (x, y) in [(dh, d), (loh, lo), (hih, hi)] {
            assert!(
                (x / 1e160 - y).abs() <= 1e-9 * y.abs(),
                "{x} against {y} e160"
            );
        }
    }

    /// Two folders without a table are not two identical sweeps.
    #[test]
    fn exact_on_two_empty_folders_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        std::fs::create_dir_all(&a).unwrap();
        let e = compare_exact(&a, &b).unwrap_err();
        assert_eq!(e.exit_code(), crate::error::exit::IO, "{e}");
        assert!(e.to_string().contains("trials.parquet"), "{e}");
    }

    #[test]
    fn welch_matches_a_hand_computation() {
        let a = [1.0, 2.0, 3.0, 4.0];
        let b = [2.0, 4.0, 6.0, 8.0];
        let (d, ci, p) = welch(&a, &b);
        assert!((d - 2.5).abs() < 1e-12);
        // t = 2.5 / sqrt(1.6667/4 + 6.6667/4) = 1.7321, df = 4.41; p ~ 0.151.
        assert!((p - 0.151).abs() < 0.01, "{p}");
        assert!(ci.0 < 0.0 && ci.1 > 2.5);
    }

    #[test]
    fn ks_detects_a_shift_and_not_noise() {
        let a: Vec<f64> = (0..500).map(|i| (i as f64 + 0.5) / 500.0).collect();
        let b: Vec<f64> = a.iter().map(|x| x + 0.2).collect();
        assert!(ks(&a, &b).1 < 1e-6);
        let c: Vec<f64> = (0..400).map(|i| (i as f64 + 0.25) / 400.0).collect();
        assert!(ks(&a, &c).1 > 0.5);
        // Identical samples: D = 0 and p = 1 (the old series gave p = 0).
        assert_eq!(ks(&a, &a), (0.0, 1.0));
    }
}
