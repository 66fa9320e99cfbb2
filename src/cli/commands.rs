//! From parsed arguments to library calls: one arm per subcommand, and the
//! steps they share (resolving a run, the work warnings, `--record`).

use super::report::{print_analysis, print_check, print_json, print_simulate_summary, write_ode};
use super::{Cli, Command, ModelArgs, RunArgs, TuneArgs, STDOUT};
use ensemble::error::{exit, Error};
use ensemble::model::explore::{analyze_model, scan, Exploration, Field, ScanKey};
use ensemble::model::ode::Tolerances;
use ensemble::model::{validate_simplex, Model, ModelSpec};
use ensemble::runner::RunOptions;
use ensemble::sweep::{Request, Sweep};
use ensemble::{runner, spec};
use std::path::PathBuf;

/// Run the CLI; returns the exit code.
pub fn run(cli: Cli) -> anyhow::Result<i32> {
    match cli.command {
        Command::Analyze {
            model,
            json,
            scan,
            cycle_time,
        } => {
            let m = load_model(&model)?;
            if let Some(sc) = scan {
                return analyze_scan(&m, &sc, cycle_time, json);
            }
            let a = analyze_model(&m, false)?;
            let eigen = matches!(m.exploration, Some(Exploration::Eigen { .. }));
            let b = if eigen {
                None
            } else {
                Some(analyze_model(&m, true)?)
            };
            if json {
                let mut v = serde_json::to_value(&a)?;
                v["model"] = serde_json::json!(m.origin);
                v["payoff"] = serde_json::json!((0..m.m)
                    .map(|i| m.k[i * m.m..(i + 1) * m.m].to_vec())
                    .collect::<Vec<_>>());
                if let Some(b) = &b {
                    v["pairwise_mean_field"] = serde_json::to_value(b)?;
                }
                print_json(&v)?;
            } else {
                outln!("model: {}", m.origin);
                match (&m.exploration, &b) {
                    (None, Some(b)) => {
                        print_analysis("replicator with K:", &a)?;
                        print_analysis(
                            "mean field of the pairwise SSA (replicator with K - K^T):",
                            b,
                        )?;
                    }
                    (_, Some(b)) => {
                        print_analysis("replicator with K and exploration:", &a)?;
                        print_analysis(
                            "mean field of the pairwise SSA (K - K^T) with exploration:",
                            b,
                        )?;
                    }
                    (_, None) => print_analysis("Eigen replicator-mutator:", &a)?,
                }
            }
            Ok(exit::OK)
        }
        Command::Ode {
            model,
            y0,
            t_end,
            dt_out,
            mean_field,
            reference,
            format,
            out,
        } => {
            if reference {
                return spec_reference(&model, t_end, dt_out, format, out);
            }
            let t_end = t_end.unwrap_or(100.0);
            let dt_out = dt_out.unwrap_or(0.1);
            let m = load_model(&model)?;
            let y0 = y0.unwrap_or_else(|| m.y0.clone());
            validate_simplex(&y0, m.m, "--y0")?;
            if !(t_end.is_finite() && t_end > 0.0) {
                return Err(usage("--t-end", "must be positive"));
            }
            if !(dt_out.is_finite() && dt_out > 0.0) {
                return Err(usage("--dt-out", "must be positive"));
            }
            let field = Field::of_model(&m, mean_field.is_some())?;
            let traj = field.solve(&y0, t_end, Tolerances::default())?;
            let n = output_times(t_end, dt_out)?;
            let rows = traj.sample(dt_out, n);
            write_ode(m.m, dt_out, n, &rows, format, out)?;
            Ok(exit::OK)
        }
        Command::Lna {
            spec,
            out,
            sets,
            json,
        } => lna_command(&spec, out, sets, json),
        Command::Model { model } => {
            let m = load_model(&model)?;
            outln!("model: {}", m.origin);
            outln!("tasks: {}", m.tasks.join(", "));
            outln!("payoff matrix K (row i, column j):");
            for i in 0..m.m {
                let r: Vec<String> = (0..m.m).map(|j| format!("{:>9.4}", m.kij(i, j))).collect();
                outln!("  {}", r.join(" "));
            }
            let e: Vec<String> = m
                .edges()
                .iter()
                .map(|(i, j)| format!("({i},{j})"))
                .collect();
            outln!("edges (K_ij != 0): {}", e.join(" "));
            outln!("pairwise reactions (sign rule; per-pair constant s*|K_ij|/N in the SSA):");
            for r in m.pair_reactions() {
                let (i, j) = r.entry;
                outln!(
                    "  K_{i}{j} = {:>8.4}:  {} + {} -> 2 {}   rate |K_{i}{j}| = {} (ODE units)",
                    m.kij(i, j),
                    m.tasks[r.loser],
                    m.tasks[r.winner],
                    m.tasks[r.winner],
                    r.magnitude
                );
            }
            match &m.exploration {
                Some(Exploration::Parallel { rates }) => {
                    outln!("exploration (MODEL.md §11; per-robot rate s*m_ij in the SSA):");
                    for i in 0..m.m {
                        for j in 0..m.m {
                            let r = rates[i * m.m + j];
                            if r > 0.0 {
                                outln!(
                                    "  m_{i}{j} = {r}:  {} -> {}",
                                    m.tasks[j],
                                    m.tasks[i]
                                );
                            }
                        }
                    }
                }
                Some(Exploration::Eigen { shift, .. }) => outln!(
                    "Eigen replicator-mutator (ODE and analysis only); K shifted by {shift:?} per column"
                ),
                None => {}
            }
            outln!("reference y0: {:?}", m.y0);
            Ok(exit::OK)
        }
        Command::Simulate { run } => {
            let (sw, opts) = resolve_run(&run, true)?;
            if sw.cells.len() > 1 {
                return Err(usage("grid", format!("simulate runs one parameter point but the spec has {} cells; use `ensemble sweep`", sw.cells.len())));
            }
            warn_work(&sw);
            record(&run, &sw)?;
            let report = runner::run(&sw, &opts)?;
            print_simulate_summary(&sw, &opts.out)?;
            finish(&report)
        }
        Command::Sweep {
            run,
            timeseries,
            shard,
        } => {
            let shard = match shard {
                None => (0, 1),
                Some(s) => parse_shard(&s)?,
            };
            let (sw, mut opts) = resolve_run(&run, timeseries)?;
            opts.shard = shard;
            warn_work(&sw);
            if shard.0 == 0 {
                record(&run, &sw)?;
            }
            let report = runner::run(&sw, &opts)?;
            if report.finalized {
                eprintln!(
                    "{}: {} cells x {} replicates; {} trials run, {} already done, {} failed, {:.2} s ({:.0} trials/s); tables in {}",
                    sw.name,
                    sw.cells.len(),
                    sw.replicates,
                    report.trials_run,
                    report.trials_skipped,
                    report.failed,
                    report.wall_s,
                    report.trials_run as f64 / report.wall_s.max(1e-9),
                    opts.out.display()
                );
                failure_lines(&opts.out, report.failed);
            } else {
                eprintln!(
                    "{}: shard {}/{}: {} trials run, {} already done, {} failed; when every shard is done: ensemble merge {}",
                    sw.name, shard.0, shard.1, report.trials_run, report.trials_skipped, report.failed, opts.out.display()
                );
            }
            finish(&report)
        }
        Command::Replay {
            logs,
            out,
            events,
            dt_out,
            sets,
            radii,
            partial,
            quiet,
            mapping,
            inspect,
        } => {
            if inspect {
                // One bag: the output is one mapping file.
                let [p] = logs.as_slice() else {
                    return Err(usage(
                        "--inspect",
                        format!(
                            "takes one bag (it writes one mapping file), not {}",
                            logs.len()
                        ),
                    ));
                };
                let bag = ensemble::tank::bag::open_bag(p)?;
                let found = ensemble::tank::inspect::inspect(&bag, partial)?;
                for line in found.report().lines() {
                    outln!("# {line}");
                }
                outln!("{}", found.suggest().trim_end());
                return Ok(exit::OK);
            }
            let mapping = match mapping {
                Some(m) => Some(ensemble::tank::mapping::read_mapping(&m)?),
                None => None,
            };
            // A log time as t0 fits one bag only.
            if let Some(m) = &mapping {
                if logs.len() > 1 {
                    if let ensemble::tank::mapping::ExperimentSource::Fields {
                        t0: ensemble::tank::mapping::T0::At(_),
                        ..
                    } = &m.experiment
                    {
                        return Err(m
                            .err(
                                "experiment.t0",
                                format!(
                                    "a fixed log time fits one bag, but {} are given: replay them one by one, or use t0 = \"first\" or {{ topic = .. }}",
                                    logs.len()
                                ),
                            )
                            .into());
                    }
                }
            }
            let out = out.unwrap_or_else(|| {
                let stem = logs[0]
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "tank".into());
                PathBuf::from("results").join(format!("replay-{stem}"))
            });
            let opts = ensemble::tank::replay::ReplayOptions {
                out: out.clone(),
                events,
                dt_out,
                sets,
                radii,
                allow_partial: partial,
                contact_dt: 0.05,
                mapping,
            };
            let report = ensemble::tank::replay::replay(&logs, &opts)?;
            let any_partial = report.logs.iter().any(|r| r.log.partial.is_some());
            if !quiet || any_partial {
                for r in &report.logs {
                    let scores = match (&r.row.tracking, &r.log.partial) {
                        (Some(t), _) => format!("rmse {:.4}, rmse_late {:.4}", t.rmse, t.rmse_late),
                        (None, Some(_)) => "no tracking metrics (a partial log)".to_string(),
                        (None, None) => "no tracking metrics".to_string(),
                    };
                    eprintln!(
                        "{}: {} agents, {} task changes, {} messages{}; {scores}, final counts {:?}",
                        r.log.path.display(),
                        r.log.n(),
                        r.log.changes.len(),
                        r.log.stats.messages,
                        match &r.log.partial {
                            Some(p) => format!(" (PARTIAL: {p})"),
                            None => String::new(),
                        },
                        r.row.outcome.final_state,
                    );
                }
                eprintln!("tables in {}", out.display());
            }
            Ok(if any_partial {
                exit::TRIALS_FAILED
            } else {
                exit::OK
            })
        }
        Command::Plot(args) => {
            let out = ensemble::plot::run(&args)?;
            eprintln!("wrote {}", out.display());
            Ok(exit::OK)
        }
        Command::Check {
            baseline,
            candidate,
            alpha,
            metrics,
            ks,
            exact,
        } => {
            if exact {
                let diffs = ensemble::check::compare_exact(&baseline, &candidate)?;
                if diffs.is_empty() {
                    outln!(
                        "exact: the tables of {} and {} are identical (timing columns aside)",
                        candidate.display(),
                        baseline.display()
                    );
                    return Ok(exit::OK);
                }
                outln!("exact: the tables differ:");
                for d in &diffs {
                    outln!("  {d}");
                }
                return Ok(exit::TRIALS_FAILED);
            }
            if !(alpha > 0.0 && alpha < 1.0) {
                return Err(usage("--alpha", format!("must be in (0, 1), got {alpha}")));
            }
            let report = ensemble::check::compare(
                &baseline,
                &candidate,
                &ensemble::check::CheckOptions { alpha, metrics, ks },
            )?;
            print_check(&report)?;
            Ok(if report.regressions().next().is_some() {
                exit::TRIALS_FAILED
            } else {
                exit::OK
            })
        }
        Command::Tune(a) => tune(a),
        Command::Baseline {
            spec,
            name,
            dir,
            force,
            replicates,
            seed,
            sets,
            timeseries,
            threads,
        } => {
            if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
                return Err(usage("--name", format!("`{name}` cannot be a folder name")));
            }
            let run = RunArgs {
                spec,
                out: None,
                replicates,
                seed,
                threads,
                sets,
                resume: false,
                force: false,
                quiet: true,
                record: None,
                record_replicates: "0".into(),
            };
            let (sw, mut opts) = resolve_run(&run, timeseries)?;
            let dest = dir.join(&name);
            if dest.exists() && !force {
                return Err(usage(
                    "--name",
                    format!("{} exists; pass --force to replace it", dest.display()),
                ));
            }
            // Written beside the old baseline and swapped in when complete.
            opts.out = dest.clone();
            opts.force = true;
            let report = runner::run(&sw, &opts)?;
            eprintln!(
                "baseline {name}: {} cells x {} replicates in {}",
                sw.cells.len(),
                sw.replicates,
                dest.display()
            );
            if report.failed > 0 {
                // Stored all the same (a spec may fail some trials by
                // design); `check` tests candidates' failed fractions
                // against it.
                eprintln!(
                    "warning: {} of {} trials of baseline {name} failed (stop_reason in trials.parquet); a candidate is checked against these failures",
                    report.failed,
                    sw.n_trials()
                );
            }
            finish(&report)
        }
        Command::Slurm {
            spec,
            shards,
            out,
            partition,
            time,
            cpus_per_task,
            submit,
            replicates,
            seed,
            sets,
            timeseries,
        } => {
            if shards == 0 {
                return Err(usage("--shards", "must be at least 1"));
            }
            if cpus_per_task == 0 {
                return Err(usage("--cpus-per-task", "must be at least 1"));
            }
            // Validate the spec now, before anything reaches the queue.
            let run = RunArgs {
                spec: spec.clone(),
                out,
                replicates,
                seed,
                threads: 0,
                sets: sets.clone(),
                resume: false,
                force: false,
                quiet: true,
                record: None,
                record_replicates: "0".into(),
            };
            let (sw, opts) = resolve_run(&run, timeseries)?;
            let abs = |p: &std::path::Path| -> anyhow::Result<PathBuf> {
                Ok(if p.is_absolute() {
                    p.to_path_buf()
                } else {
                    std::env::current_dir()
                        .map_err(|e| Error::io(".", e))?
                        .join(p)
                })
            };
            let mut forward = Vec::new();
            for s in &sets {
                forward.push("--set".to_string());
                forward.push(s.clone());
            }
            if let Some(r) = replicates {
                forward.extend(["--replicates".to_string(), r.to_string()]);
            }
            if let Some(s) = seed {
                forward.extend(["--seed".to_string(), s.to_string()]);
            }
            if timeseries {
                forward.push("--timeseries".into());
            }
            let job = ensemble::slurm::SlurmJob {
                name: sw.name.clone(),
                exe: std::env::current_exe().map_err(|e| Error::io("ensemble executable", e))?,
                spec: abs(&spec)?,
                out: abs(&opts.out)?,
                shards,
                partition,
                time,
                cpus_per_task,
                forward,
            };
            let (a, m) = ensemble::slurm::write_scripts(&job)?;
            outln!("wrote {} and {}", a.display(), m.display());
            if submit {
                let (ja, jm) = ensemble::slurm::submit(&a, &m)?;
                outln!(
                    "submitted array job {ja} ({shards} shards) and merge job {jm} (afterok:{ja})"
                );
                outln!("array_job_id={ja}");
                outln!("merge_job_id={jm}");
            } else {
                outln!("submit with: jid=$(sbatch --parsable {}) && sbatch --dependency=afterok:$jid --kill-on-invalid-dep=yes {}", a.display(), m.display());
            }
            Ok(exit::OK)
        }
        Command::Completions { shell } => {
            let mut buf = Vec::new();
            clap_complete::generate(
                shell,
                &mut <Cli as clap::CommandFactory>::command(),
                "ensemble",
                &mut buf,
            );
            out!("{}", String::from_utf8_lossy(&buf));
            Ok(exit::OK)
        }
        Command::Man => {
            let mut buf = Vec::new();
            clap_mangen::Man::new(<Cli as clap::CommandFactory>::command())
                .render(&mut buf)
                .map_err(|e| Error::io(STDOUT, e))?;
            out!("{}", String::from_utf8_lossy(&buf));
            Ok(exit::OK)
        }
        Command::Merge { dir, threads } => {
            let report = runner::merge(&dir, threads)?;
            if report.already_complete {
                eprintln!(
                    "{} is already merged and complete: {} trials, {} failed",
                    dir.display(),
                    report.trials_skipped,
                    report.failed
                );
            } else {
                eprintln!(
                    "merged into {}: {} failed trials",
                    dir.display(),
                    report.failed
                );
                failure_lines(&dir, report.failed);
            }
            finish(&report)
        }
    }
}

/// `--record DIR`: write the chosen replicates of every cell as tank logs.
pub(super) fn record(run: &RunArgs, sw: &Sweep) -> anyhow::Result<()> {
    if let Some(dir) = &run.record {
        let reps = ensemble::tank::record::parse_replicates(&run.record_replicates)?;
        let paths = ensemble::tank::record::record_sweep(sw, dir, &reps)?;
        if !run.quiet {
            eprintln!("recorded {} tank logs in {}", paths.len(), dir.display());
        }
    }
    Ok(())
}

pub(super) fn usage(topic: &str, msg: impl Into<String>) -> anyhow::Error {
    Error::invalid(topic, msg).into()
}

/// `ensemble ode SPEC --reference`: the reference of a spec file, sampled
/// every `dt_out` on `[0, t_end]` (the spec's t_end and dt_out by default).
fn spec_reference(
    a: &ModelArgs,
    t_end: Option<f64>,
    dt_out: Option<f64>,
    format: super::Format,
    out: Option<PathBuf>,
) -> anyhow::Result<i32> {
    let path = match (&a.positional, &a.model) {
        (Some(p), None) | (None, Some(p)) if p != "example1" && p != "example2" => p.clone(),
        _ => {
            return Err(usage(
                "--reference",
                "needs MODEL to be a spec file (its [reference] and [model])",
            ))
        }
    };
    // The model as the other model commands read it (with --param), and
    // the spec's reference, read beside the file.
    let m = load_model(a)?;
    let text = ensemble::input::read_text(std::path::Path::new(&path))?;
    let typed = spec::typed(&spec::parse_table(&text, &path)?, &path)?;
    let base_dir = std::path::Path::new(&path).parent();
    let named = |e: Error| match e {
        Error::Invalid { topic, msg } => Error::Spec {
            path: path.clone(),
            msg: format!("{topic}: {msg}"),
        },
        other => other,
    };
    let t_end = t_end.or(typed.t_end).unwrap_or(100.0);
    // The runs' output spacing unless asked for another.
    let from_spec = dt_out.is_none() && typed.dt_out.is_some();
    let dt_out = dt_out.or(typed.dt_out).unwrap_or(0.1);
    if !(t_end.is_finite() && t_end > 0.0) {
        return Err(usage("--t-end", "must be positive"));
    }
    if !(dt_out.is_finite() && dt_out > 0.0) || t_end / dt_out > 1e7 {
        return Err(usage(
            "--dt-out",
            "must be positive, with at most 10^7 output times",
        ));
    }
    let dt_ref = typed.dt_out.unwrap_or(0.1);
    let traj = match ensemble::plan::reference::load(&typed.reference, base_dir, &m, t_end, dt_ref)
        .map_err(named)?
    {
        Some((tr, _)) => tr,
        None => {
            let dwell =
                ensemble::plan::reference_dwell(&typed, typed.reference.kind).map_err(named)?;
            ensemble::plan::model_reference(&m, typed.reference.kind, dwell, t_end)?
        }
    };
    let n = output_times(t_end, dt_out).map_err(|e| {
        if from_spec {
            usage(
                "--dt-out",
                format!("--t-end {t_end} is not a multiple of the spec's dt_out {dt_out}: pass --dt-out"),
            )
        } else {
            e
        }
    })?;
    let rows = traj.sample(dt_out, n);
    write_ode(m.m, dt_out, n, &rows, format, out)?;
    Ok(exit::OK)
}

/// The output times `0, dt, ..., t_end` of `ensemble ode`: `t_end` must be
/// a multiple of `dt` (as in a sweep), so that the last row is `t_end`.
fn output_times(t_end: f64, dt_out: f64) -> anyhow::Result<usize> {
    let k = (t_end / dt_out).round();
    if k > 1e7 {
        return Err(usage("--dt-out", "more than 10^7 output times"));
    }
    if (k * dt_out - t_end).abs() > 1e-9 * t_end {
        return Err(usage(
            "--dt-out",
            format!("--t-end {t_end} is not a multiple of --dt-out {dt_out}"),
        ));
    }
    Ok(k as usize + 1)
}

/// `ensemble analyze --scan KEY=FROM:TO:COUNT`.
fn analyze_scan(m: &Model, arg: &str, cycle_time: f64, json: bool) -> anyhow::Result<i32> {
    let bad = |msg: &str| usage("--scan", format!("`{arg}`: {msg}"));
    let (key, range) = arg
        .split_once('=')
        .ok_or_else(|| bad("expected KEY=FROM:TO:COUNT"))?;
    let key = ScanKey::parse(key.trim())?;
    let parts: Vec<&str> = range.split(':').collect();
    let [a, b, n] = parts[..] else {
        return Err(bad("expected FROM:TO:COUNT"));
    };
    let num = |v: &str| -> anyhow::Result<f64> {
        v.trim()
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| bad(&format!("`{v}` is not a finite number")))
    };
    let (a, b) = (num(a)?, num(b)?);
    let n: usize = n
        .trim()
        .parse()
        .ok()
        .filter(|&n| (2..=100_000).contains(&n))
        .ok_or_else(|| bad("COUNT must be an integer from 2 to 100000"))?;
    if a >= b {
        return Err(bad("FROM must be below TO"));
    }
    let values: Vec<f64> = (0..n)
        .map(|q| {
            if q + 1 == n {
                b
            } else {
                a + (b - a) * q as f64 / (n - 1) as f64
            }
        })
        .collect();
    let fields: &[bool] = if key == ScanKey::Q {
        &[false]
    } else {
        &[false, true]
    };
    let mut scans = Vec::new();
    for &pairwise in fields {
        scans.push(scan(m, key, &values, pairwise, cycle_time)?);
    }
    if json {
        let v = serde_json::json!({ "model": m.origin, "scans": scans });
        print_json(&v)?;
        return Ok(exit::OK);
    }
    outln!("model: {}", m.origin);
    for sc in &scans {
        outln!(
            "{} over {} ({} values; amplitude over the last {} of a {} run from y0):",
            sc.field,
            sc.key,
            sc.points.len(),
            sc.window,
            sc.t_run
        );
        outln!(
            "  {:>12}  {:<16} {:>13} {:>11}  {:<6} equilibrium",
            "value",
            "classification",
            "focus re",
            "amplitude",
            "cycle"
        );
        for p in &sc.points {
            let y: Vec<String> = p.equilibrium.iter().map(|v| format!("{v:.6}")).collect();
            outln!(
                "  {:>12.6e}  {:<16} {:>13.6e} {:>11.6}  {:<6} [{}]",
                p.value,
                p.classification,
                p.focus_re,
                p.amplitude,
                if p.limit_cycle {
                    "yes"
                } else if p.periodic {
                    "centre"
                } else {
                    "no"
                },
                y.join(", ")
            );
        }
        if sc.hopf.is_empty() {
            outln!("  no Hopf point in the range");
        } else {
            for h in &sc.hopf {
                outln!("  Hopf point: {} = {h:.10e}", sc.key);
            }
        }
    }
    Ok(exit::OK)
}

pub(super) fn load_model(a: &ModelArgs) -> anyhow::Result<Model> {
    let name = match (&a.positional, &a.model) {
        (Some(_), Some(_)) => {
            return Err(usage(
                "--model",
                "give the model once, positionally or with --model",
            ))
        }
        (Some(n), None) | (None, Some(n)) => Some(n.clone()),
        (None, None) => None,
    };
    let mut ms = match (&name, &a.payoff) {
        (Some(_), Some(_)) => {
            return Err(usage("--payoff", "give either a model name or --payoff"))
        }
        (None, None) => {
            return Err(usage(
                "MODEL",
                "name a model: example1, example2, a TOML file, or --payoff",
            ))
        }
        (None, Some(p)) => {
            let v = spec::parse_value(p);
            let rows: Vec<Vec<f64>> = v.try_into().map_err(|e: toml::de::Error| {
                usage(
                    "--payoff",
                    format!("not a matrix of numbers: {}", e.message()),
                )
            })?;
            ModelSpec {
                payoff: Some(rows),
                ..Default::default()
            }
        }
        (Some(n), None) if n == "example1" || n == "example2" => ModelSpec {
            preset: Some(n.clone()),
            ..Default::default()
        },
        (Some(path), None) => {
            let p = std::path::Path::new(path);
            if !p.exists() && p.extension().is_none() && p.components().count() == 1 {
                // A bare word is a preset's name mistyped, not a file.
                return Err(usage(
                    "MODEL",
                    format!("`{path}` is neither a preset (example1, example2) nor a file"),
                ));
            }
            let text = ensemble::input::read_text(p)?;
            let table = spec::parse_table(&text, path)?;
            let typed = spec::typed(&table, path)?;
            typed.model.ok_or_else(|| Error::Spec {
                path: path.clone(),
                msg: "no [model] table".into(),
            })?
        }
    };
    if a.epsilon.is_some() || a.eigen_q.is_some() {
        ms.exploration = Some(ensemble::model::explore::ExplorationSpec {
            form: if a.eigen_q.is_some() {
                ensemble::model::explore::ExplorationForm::Eigen
            } else {
                ensemble::model::explore::ExplorationForm::Parallel
            },
            epsilon: a.epsilon,
            q: a.eigen_q,
            ..Default::default()
        });
    }
    for p in &a.params {
        let (k, v) = p
            .split_once('=')
            .ok_or_else(|| usage("--param", format!("`{p}` is not name=value")))?;
        let v: f64 = v
            .trim()
            .parse()
            .map_err(|_| usage(&format!("--param {k}"), format!("`{v}` is not a number")))?;
        ms.params.insert(k.trim().to_string(), v);
    }
    // A model read from a file: its errors name the file.
    let file = name
        .as_deref()
        .filter(|n| *n != "example1" && *n != "example2");
    Model::from_spec(&ms).map_err(|e| match (file, e) {
        (Some(path), Error::Invalid { topic, msg }) => Error::Spec {
            path: path.to_string(),
            msg: format!("{topic}: {msg}"),
        }
        .into(),
        (_, e) => e.into(),
    })
}

/// The first failed trials' messages of a finished run (its manifest's
/// `failures`, where the engine could say what stopped them) on stderr.
pub(super) fn failure_lines(out: &std::path::Path, failed: u64) {
    if failed == 0 {
        return;
    }
    let Ok(text) = std::fs::read_to_string(out.join("manifest.json")) else {
        return;
    };
    let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
        return;
    };
    let Some(lines) = v.get("failures").and_then(|f| f.as_array()) else {
        return;
    };
    let mut shown = 0;
    for l in lines.iter().filter_map(|l| l.as_str()).take(3) {
        eprintln!("  failed: {l}");
        shown += 1;
    }
    if shown > 0 && failed > shown {
        eprintln!("  (the trials table's stop_detail column has every failed trial's message)");
    }
}

pub(super) fn finish(report: &runner::RunReport) -> anyhow::Result<i32> {
    Ok(if report.failed > 0 {
        exit::TRIALS_FAILED
    } else {
        exit::OK
    })
}

pub(super) fn parse_shard(s: &str) -> anyhow::Result<(u64, u64)> {
    let bad = || {
        usage(
            "--shard",
            format!("`{s}` is not i/n with 0 <= i < n (shards count from 0: the shards of 3 are 0/3, 1/3 and 2/3)"),
        )
    };
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let i: u64 = i.trim().parse().map_err(|_| bad())?;
    let n: u64 = n.trim().parse().map_err(|_| bad())?;
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// `ensemble lna SPEC`.
fn lna_command(
    spec: &std::path::Path,
    out: Option<PathBuf>,
    sets: Vec<String>,
    json: bool,
) -> anyhow::Result<i32> {
    let text = ensemble::input::read_text(spec)?;
    let sw = Sweep::resolve(Request {
        origin: spec.display().to_string(),
        spec_text: text,
        sets,
        replicates: None,
        seed: None,
        timeseries: false,
    })?;
    let cells = ensemble::output::lna::sweep_lna(&sw)?;
    let m = sw.species.len();
    let dir = out.unwrap_or_else(|| PathBuf::from("results").join(format!("lna-{}", sw.name)));
    // Never a folder a run is writing, nor another command's. A finished
    // sweep's folder takes it (for `plot --lna`, which checks that it was
    // solved for that sweep), unless the sweep wrote its own (`lna = true`:
    // its summary's lna_* columns come from that table).
    let _lock = ensemble::lock::acquire(
        &dir,
        ensemble::lock::LOCK_FILE,
        ensemble::lock::Mode::Exclusive,
    )?;
    if ensemble::lock::held_by(&dir).as_deref() != Some("sweep") {
        ensemble::lock::refuse_foreign(&dir, "lna")?;
    }
    let manifest = dir.join("manifest.json");
    let own = std::fs::read_to_string(&manifest)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .is_some_and(|v| !v["tables"]["lna"].is_null());
    if own {
        return Err(Error::invalid(
            "--out",
            format!(
                "{} holds the lna.parquet its sweep solved (lna = true), which its summary's lna_* columns come from: choose another --out",
                dir.display()
            ),
        )
        .into());
    }
    let path = ensemble::output::lna::write(&dir, &cells, m, Some(&sw.table_meta()))?;
    if json {
        // Built only when asked for (the text below reads the same fields).
        let rows: Vec<serde_json::Value> = cells
            .iter()
            .zip(&sw.cells)
            .map(|(c, cell)| {
                serde_json::json!({
                    "cell_id": c.cell_id,
                    "cell": cell.key,
                    "n": c.n,
                    "predicted_rmse2": c.mse,
                    "predicted_rmse_late2": c.mse_late,
                    "approximate": c.sol.approximate,
                    "beyond_bounds_from": c.sol.first_beyond(c.n).map(|(k, i)| {
                        serde_json::json!({ "t": c.sol.times[k], "task": i })
                    }),
                })
            })
            .collect();
        print_json(&serde_json::json!({ "name": sw.name, "lna": path, "cells": rows }))?;
    } else {
        outln!(
            "{}: the linear noise approximation of {} cells (MODEL.md §13)",
            sw.name,
            cells.len()
        );
        for (c, cell) in cells.iter().zip(&sw.cells) {
            outln!(
                "  cell {} [{}]: N = {}, predicted E[rmse^2] = {:.6e} (sqrt {:.5}), E[rmse_late^2] = {:.6e}{}",
                c.cell_id,
                if cell.key.is_empty() { "-" } else { &cell.key },
                c.n,
                c.mse,
                c.mse.sqrt(),
                c.mse_late,
                if c.sol.approximate {
                    " (approximate: controlled, one-sided derivative)"
                } else {
                    ""
                }
            );
            if let Some((k, i)) = c.sol.first_beyond(c.n) {
                let (y, v) = (c.sol.mean_at(k)[i], c.sol.var(k, i, c.n));
                let why = if (0.0..=1.0).contains(&y) {
                    format!("variance {v:.4e} above mean (1 - mean) at mean {y:.4}; a centre's phase diffusion makes the LNA a short-time statement there (MODEL.md §13)")
                } else {
                    format!("mean {y:.4} outside [0, 1]: the mean field left the simplex")
                };
                outln!(
                    "    beyond the LNA's range from t = {:.6} (task {i}: {why}): these predictions are not a fraction's; lna.parquet's within_bounds marks the rows",
                    c.sol.times[k],
                );
            }
        }
        outln!("table: {}", path.display());
    }
    Ok(exit::OK)
}

pub(super) fn resolve_run(run: &RunArgs, timeseries: bool) -> anyhow::Result<(Sweep, RunOptions)> {
    let origin = run.spec.display().to_string();
    let text = ensemble::input::read_text(&run.spec)?;
    let sw = Sweep::resolve(Request {
        origin,
        spec_text: text,
        sets: run.sets.clone(),
        replicates: run.replicates,
        seed: run.seed,
        timeseries,
    })?;
    let out = run
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("results").join(&sw.name));
    Ok((
        sw,
        RunOptions {
            out,
            threads: run.threads,
            resume: run.resume,
            shard: (0, 1),
            quiet: run.quiet,
            force: run.force,
        },
    ))
}

/// Warn on stderr, before any trial runs, about cells whose trials will take
/// enormous work or memory (the first few; then how many more).
pub(super) fn warn_work(sw: &Sweep) {
    const SHOWN: usize = 5;
    let mut n = 0usize;
    for c in &sw.cells {
        for w in c.plan.work_warnings() {
            if n < SHOWN {
                eprintln!("warning: {}: cell {}: {w}", sw.name, c.id);
            }
            n += 1;
        }
    }
    if n > SHOWN {
        eprintln!("warning: {} more warnings like these", n - SHOWN);
    }
    // The ensemble-mean sums (rmse_of_mean): cells x output times x tasks,
    // and a copy per chunk of trials in flight.
    if sw.task_model {
        let per_cell = (sw.cells[0].plan.t_grid.len() as u64)
            .saturating_mul(sw.species.len() as u64)
            .saturating_mul(8);
        let bytes = per_cell.saturating_mul(sw.cells.len() as u64 + 128);
        if bytes > 1 << 30 {
            eprintln!(
                "warning: {}: the ensemble-mean sums need about {} MB ({} cells x {} output times x {} tasks x 8 bytes, and one copy per chunk of 32 trials in flight); raise dt_out",
                sw.name,
                bytes >> 20,
                sw.cells.len(),
                sw.cells[0].plan.t_grid.len(),
                sw.species.len()
            );
        }
    }
}

/// `ensemble tune`.
fn tune(a: TuneArgs) -> anyhow::Result<i32> {
    use ensemble::tune::{self, Param, TuneRequest};
    let origin = a.spec.display().to_string();
    let text = ensemble::input::read_text(&a.spec)?;
    let params = a
        .params
        .iter()
        .map(|p| Param::parse(p, a.log_scale))
        .collect::<Result<Vec<_>, _>>()?;
    let out = match a.out {
        Some(o) => o,
        None => {
            let sw = Sweep::resolve(Request {
                origin: origin.clone(),
                spec_text: text.clone(),
                sets: a.sets.clone(),
                replicates: a.replicates,
                seed: a.seed,
                timeseries: false,
            })?;
            PathBuf::from("results").join(format!("tune-{}", sw.name))
        }
    };
    let req = TuneRequest {
        origin,
        spec_text: text,
        sets: a.sets,
        params,
        log_scale: a.log_scale,
        objective: a.objective,
        effort_weight: a.effort_weight,
        budget: a.budget,
        replicates: a.replicates,
        seed: a.seed,
        threads: a.threads,
        out: out.clone(),
        resume: a.resume,
        quiet: a.quiet,
    };
    if let Some(k) = a.pareto {
        let front = tune::pareto(&req, k)?;
        for f in &front {
            let c = &f.report.confirmed;
            eprintln!(
                "tune: weight {:.4}: best {} ({} candidates); on fresh seeds {} {:.6} (SE {:.2e}), switch_rate {:.6} (SE {:.2e})",
                f.weight,
                tune::describe(&req.params, &f.report.evaluations[f.report.best].values, " "),
                f.report.evaluations.len(),
                req.objective,
                c.objective.0,
                c.objective.1,
                c.effort.0,
                c.effort.1
            );
        }
        eprintln!(
            "tune: front of {} weights in {}",
            front.len(),
            out.join(tune::files::FRONT).display()
        );
        let failed = front
            .iter()
            .filter(|f| {
                !f.report.evaluations[f.report.best].score.0.is_finite()
                    || f.report.confirmed.failed > 0
            })
            .count();
        if failed > 0 {
            eprintln!(
                "tune: {failed} of {} weights have failed trials in their best or on fresh seeds (infinite scores): raise max_events or wall_budget, or narrow the box",
                front.len()
            );
            return Ok(exit::TRIALS_FAILED);
        }
        return Ok(exit::OK);
    }
    let r = tune::run(&req)?;
    let best = &r.evaluations[r.best];
    let show = |v: &[f64]| tune::describe(&req.params, v, " ");
    let c = &r.confirmation;
    eprintln!(
        "tune: {} candidates ({} from the folder's table), {}; best {} score {:.6} (SE {:.2e}); start {}",
        r.evaluations.len(),
        r.reused,
        r.stopped,
        show(&best.values),
        best.score.0,
        best.score.1,
        show(&r.start),
    );
    eprintln!(
        "tune: on {} fresh seeds: best {:.6} (SE {:.2e}), start {:.6} (SE {:.2e}); best - start {:.6}, 95% interval [{:.6}, {:.6}]; tables in {}",
        c.replicates,
        c.best.0,
        c.best.1,
        c.start.0,
        c.start.1,
        c.difference.0,
        c.difference.2,
        c.difference.3,
        out.display()
    );
    if !best.score.0.is_finite() {
        eprintln!(
            "tune: no candidate finished all of its trials (each had a failed one: see `failed` in {}); raise max_events or wall_budget, or narrow the box. No best.toml was written",
            out.join(tune::files::EVALUATIONS).display()
        );
        return Ok(exit::TRIALS_FAILED);
    }
    if c.failed != (0, 0) {
        eprintln!(
            "tune: on fresh seeds {} trials of the best and {} of the start failed (their scores are infinite)",
            c.failed.0, c.failed.1
        );
        return Ok(exit::TRIALS_FAILED);
    }
    Ok(exit::OK)
}
