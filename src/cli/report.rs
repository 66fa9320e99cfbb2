//! What the commands print: the analysis, the check report, a simulation's
//! summary and the ODE table.

use super::commands::usage;
use super::Format;
use ensemble::model::analysis::Analysis;
use ensemble::sweep::Sweep;
use std::path::PathBuf;

pub(super) fn fmt_c(e: &[f64; 2]) -> String {
    let e = [e[0] + 0.0, e[1] + 0.0];
    let e = [if e[0].abs() < 5e-8 { 0.0 } else { e[0] }, e[1]];
    if e[1].abs() < 1e-14 {
        format!("{:.7}", e[0])
    } else {
        format!(
            "{:.7} {} {:.7}i",
            e[0],
            if e[1] < 0.0 { "-" } else { "+" },
            e[1].abs()
        )
    }
}

pub(super) fn print_analysis(title: &str, a: &Analysis) -> anyhow::Result<()> {
    outln!("{title}");
    if !a.isolated {
        outln!(
            "  no isolated equilibrium (the equilibrium conditions have a null space of dimension {})",
            a.null_space_dim
        );
        outln!("  classification: {}", a.classification);
        return Ok(());
    }
    let y: Vec<String> = a.equilibrium.iter().map(|v| format!("{v:.7}")).collect();
    outln!(
        "  equilibrium:  [{}]  ({})",
        y.join(", "),
        if a.interior {
            "interior"
        } else {
            "not interior"
        }
    );
    outln!("  mean fitness: {:.7}", a.mean_fitness);
    let s: Vec<String> = a.eigenvalues.simplex.iter().map(fmt_c).collect();
    outln!("  simplex eigenvalues:    {}", s.join(", "));
    outln!(
        "  transverse eigenvalue:  {}",
        fmt_c(&a.eigenvalues.transverse)
    );
    let f: Vec<String> = a.eigenvalues.full.iter().map(fmt_c).collect();
    outln!("  full Jacobian spectrum: {}", f.join(", "));
    outln!("  classification: {}", a.classification);
    Ok(())
}

pub(super) fn print_json<T: serde::Serialize>(v: &T) -> anyhow::Result<()> {
    // Non-finite numbers become null.
    outln!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

pub(super) fn print_check(r: &ensemble::check::CheckReport) -> anyhow::Result<()> {
    let moved: Vec<_> = r.regressions().collect();
    outln!(
        "check: {} test{}, family-wise alpha = {} (Holm-Bonferroni)",
        r.tests.len(),
        if r.tests.len() == 1 { "" } else { "s" },
        r.alpha
    );
    if moved.is_empty() {
        let min_p = r.tests.iter().map(|t| t.p).fold(1.0, f64::min);
        outln!("no cell moved (smallest raw p = {min_p:.3e})");
        return Ok(());
    }
    outln!("{} moved:", moved.len());
    outln!(
        "  {:<40} {:<14} {:<6} {:>12} {:>12} {:>12} {:>27} {:>10}",
        "cell",
        "metric",
        "test",
        "baseline",
        "candidate",
        "difference",
        "95% CI",
        "p"
    );
    for t in moved {
        let ci = if t.ci.0.is_finite() {
            format!("[{:+.4e}, {:+.4e}]", t.ci.0, t.ci.1)
        } else {
            "-".into()
        };
        outln!(
            "  {:<40} {:<14} {:<6} {:>12.5e} {:>12.5e} {:>+12.4e} {:>27} {:>10.3e}",
            t.cell,
            t.metric,
            t.test,
            t.baseline,
            t.candidate,
            t.candidate - t.baseline,
            ci,
            t.p
        );
    }
    Ok(())
}

pub(super) fn print_simulate_summary(sw: &Sweep, out: &std::path::Path) -> anyhow::Result<()> {
    let df = ensemble::output::read_parquet(&out.join("trials.parquet"))?;
    let cell = &sw.cells[0];
    outln!(
        "{}: {} replicates of one cell, seed {}",
        sw.name,
        sw.replicates,
        sw.seed
    );
    for n in &cell.plan.notes {
        outln!("  note: {n}");
    }
    let ev = ensemble::output::f64_col(&df, "events")?;
    let bl = ensemble::output::f64_col(&df, "blocked_events")?;
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    outln!(
        "  events per trial: {:.1}, blocked by the floor: {:.1}",
        mean(&ev),
        mean(&bl)
    );
    let finals: Vec<String> = sw
        .species
        .iter()
        .map(|s| {
            ensemble::output::f64_col(&df, &format!("final_{s}"))
                .map(|v| format!("{s}: {:.2}", mean(&v)))
        })
        .collect::<Result<_, _>>()?;
    outln!("  mean final counts: {}", finals.join(", "));
    let failed = {
        use polars::prelude::DataType;
        let reasons = df.column("stop_reason")?.cast(&DataType::String)?;
        reasons
            .str()?
            .iter()
            .filter(|r| {
                r.and_then(ensemble::engine::StopReason::parse)
                    .is_some_and(|r| r.failed())
            })
            .count()
    };
    if failed > 0 {
        outln!(
            "  failed trials: {failed} of {} (stop_reason in trials.parquet)",
            df.height()
        );
    }
    if sw.task_model {
        let r = ensemble::output::f64_col(&df, "rmse")?;
        let fin: Vec<f64> = r.into_iter().filter(|v| v.is_finite()).collect();
        if fin.is_empty() {
            outln!("  tracking RMSE against the reference: no trial finished");
        } else {
            outln!(
                "  tracking RMSE against the reference: mean {:.5} over {} trials",
                mean(&fin),
                fin.len()
            );
        }
    }
    outln!("  tables: {}", out.display());
    Ok(())
}

pub(super) fn write_ode(
    m: usize,
    dt: f64,
    n: usize,
    rows: &[f64],
    format: Format,
    out: Option<PathBuf>,
) -> anyhow::Result<()> {
    let header: Vec<String> = std::iter::once("t".to_string())
        .chain((0..m).map(|i| format!("y_{i}")))
        .collect();
    match format {
        Format::Parquet => {
            let path = out.ok_or_else(|| usage("--out", "parquet output needs --out FILE"))?;
            let mut df = ensemble::output::tables::ode_frame(m, dt, n, rows)?;
            ensemble::output::write_parquet(&path, &mut df, None)?;
        }
        Format::Csv | Format::Json => {
            let mut s = String::new();
            if format == Format::Csv {
                s.push_str(&header.join(","));
                s.push('\n');
                for k in 0..n {
                    s.push_str(&format!("{}", k as f64 * dt));
                    for i in 0..m {
                        s.push_str(&format!(",{:.15e}", rows[k * m + i]));
                    }
                    s.push('\n');
                }
            } else {
                let mut obj = serde_json::Map::new();
                obj.insert(
                    "t".into(),
                    serde_json::json!((0..n).map(|k| k as f64 * dt).collect::<Vec<_>>()),
                );
                for i in 0..m {
                    obj.insert(
                        format!("y_{i}"),
                        serde_json::json!((0..n).map(|k| rows[k * m + i]).collect::<Vec<_>>()),
                    );
                }
                s = serde_json::to_string(&serde_json::Value::Object(obj))?;
                s.push('\n');
            }
            match out {
                Some(p) => ensemble::output::write_atomic(&p, s.as_bytes())?,
                None => out!("{s}"),
            }
        }
    }
    Ok(())
}
