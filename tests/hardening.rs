//! Wrong numbers with exit 0, panics and rough edges: each test here failed
//! (or could not be written) before the hardening pass.

use crate::common;

use common::{bin, stop_reasons, sweep, write, SMALL};
use ensemble::output::read::Table;
use ensemble::output::{f64_col, read_parquet};
use predicates::prelude::*;
use std::path::Path;

fn network(reaction: &str, initial: &str) -> String {
    format!(
        "t_end = 1.0\ndt_out = 0.5\nreplicates = 3\n[network]\nspecies = [\"X\", \"Y\"]\ninitial = {{ {initial} }}\n[[network.reaction]]\n{reaction}\n"
    )
}

#[test]
fn huge_propensities_fire_instead_of_wrapping_to_absorbing() {
    // C(2.1e6, 3) and C(3.1e9, 2) wrapped negative in i64 and the trial ended
    // as `absorbing` with nothing fired. At rate 1e-17 they fire about 15 and
    // 48 times per unit time (P(no event in a trial) < 1e-6).
    let dir = tempfile::tempdir().unwrap();
    for (name, reaction, initial) in [
        (
            "third",
            "reactants = { X = 3 }\nproducts = { X = 2 }\nrate = 1e-17",
            "X = 2100000",
        ),
        (
            "second",
            "reactants = { X = 2 }\nproducts = { X = 1 }\nrate = 1e-17",
            "X = 3100000000",
        ),
    ] {
        let spec = write(
            dir.path(),
            &format!("{name}.toml"),
            &network(reaction, initial),
        );
        let out = dir.path().join(name);
        sweep(&spec, &out, &[]).assert().success();
        let df = read_parquet(&out.join("trials.parquet")).unwrap();
        let events = f64_col(&df, "events").unwrap();
        assert!(
            events.iter().all(|&e| e > 0.0),
            "{name}: events {events:?}, stop {:?}",
            stop_reasons(&out)
        );
        assert!(stop_reasons(&out).iter().all(|s| s == "t_end"), "{name}");
    }
}

#[test]
fn counts_that_would_overflow_end_the_trial_failed() {
    let dir = tempfile::tempdir().unwrap();
    // X -> 2X from just below the limit, and a huge product stoichiometry
    // (refused when read), never write negative counts.
    let spec = write(
        dir.path(),
        "grow.toml",
        &network(
            "reactants = { X = 1 }\nproducts = { X = 2 }\nrate = 1.0",
            "X = 9007199254740990",
        ),
    );
    let out = dir.path().join("grow");
    sweep(&spec, &out, &[]).assert().code(1);
    assert!(
        stop_reasons(&out).iter().all(|s| s == "count_overflow"),
        "{:?}",
        stop_reasons(&out)
    );
    let df = read_parquet(&out.join("trials.parquet")).unwrap();
    assert!(f64_col(&df, "final_X").unwrap().iter().all(|&x| x > 0.0));
    for (name, reaction, initial, needle) in [
        (
            "product",
            "reactants = { X = 1 }\nproducts = { X = 4294967295 }\nrate = 1.0",
            "X = 1",
            "network.reaction[0].products.X",
        ),
        (
            "initial",
            "reactants = { X = 1 }\nrate = 1.0",
            "X = 9223372036854775807",
            "network.initial.X",
        ),
        (
            "order_wraps",
            "reactants = { X = 4294967295, Y = 1 }\nrate = 1.0",
            "X = 1",
            "network.reaction[0].reactants.X",
        ),
        (
            "order_sum",
            "reactants = { X = 2, Y = 2 }\nrate = 1.0",
            "X = 1",
            "order 4 > 3",
        ),
    ] {
        let spec = write(
            dir.path(),
            &format!("{name}.toml"),
            &network(reaction, initial),
        );
        sweep(&spec, dir.path().join(name), &[])
            .assert()
            .code(2)
            .stderr(predicate::str::contains(needle));
    }
}

#[test]
fn an_infinite_propensity_ends_the_trial_as_non_finite() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "inf.toml",
        &network(
            "reactants = { X = 2 }\nproducts = { Y = 1 }\nrate = 1e300",
            "X = 1000000000",
        ),
    );
    let out = dir.path().join("inf");
    sweep(&spec, &out, &[]).assert().code(1);
    assert!(stop_reasons(&out).iter().all(|s| s == "non_finite"));
}

#[test]
fn check_ks_passes_identical_data() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let a = dir.path().join("a");
    sweep(&spec, &a, &["--quiet"]).assert().success();
    bin()
        .args(["check", "--ks", "--baseline"])
        .arg(&a)
        .arg("--candidate")
        .arg(&a)
        .assert()
        .success()
        .stdout(predicate::str::contains("no cell moved"));
}

#[test]
fn a_second_run_on_the_same_folder_is_refused_while_the_first_runs() {
    let dir = tempfile::tempdir().unwrap();
    // Long enough to still run when the second one starts.
    let spec = write(
        dir.path(),
        "long.toml",
        &SMALL.replace("replicates = 7", "replicates = 4000"),
    );
    let out = dir.path().join("o");
    let mut first = std::process::Command::new(assert_cmd::cargo::cargo_bin("ensemble"))
        .arg("sweep")
        .arg(&spec)
        .args(["--quiet", "--threads", "1", "--out"])
        .arg(&out)
        .spawn()
        .unwrap();
    let lock = out.join(".lock");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |s| s.is_empty()) {
        assert!(
            t0.elapsed().as_secs() < 60,
            "the first run never took its lock"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let second = sweep(&spec, &out, &["--quiet", "--resume", "--seed", "9"])
        .assert()
        .code(2);
    let err = String::from_utf8_lossy(&second.get_output().stderr).to_string();
    let running = first.try_wait().unwrap().is_none();
    assert!(
        err.contains(&format!("pid {}", first.id())) || !running,
        "{err}"
    );
    bin()
        .arg("merge")
        .arg(&out)
        .assert()
        .failure()
        .stderr(predicate::str::contains("in use").or(predicate::str::contains("run.json")));
    assert!(first.wait().unwrap().success());
    // The tables are the first run's alone.
    let df = read_parquet(&out.join("trials.parquet")).unwrap();
    assert_eq!(df.height(), 4 * 4000);
}

#[test]
fn a_resumed_shard_counts_failures_of_its_earlier_parts() {
    let dir = tempfile::tempdir().unwrap();
    // Every trial fails (max_events = 5), in several blocks.
    let spec = write(
        dir.path(),
        "fail.toml",
        &SMALL
            .replace("replicates = 7", "replicates = 2100")
            .replace("t_end = 20.0", "t_end = 20.0\nmax_events = 5"),
    );
    let out = dir.path().join("o");
    sweep(&spec, &out, &["--quiet", "--shard", "0/2"])
        .assert()
        .code(1);
    // Remove the last part: the resume runs one block and skips the others.
    let parts = out.join(".parts");
    let mut names: Vec<_> = std::fs::read_dir(&parts)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".trials."))
        .collect();
    names.sort();
    assert!(names.len() >= 2, "{names:?}");
    std::fs::remove_file(parts.join(names.last().unwrap())).unwrap();
    sweep(&spec, &out, &["--quiet", "--shard", "0/2", "--resume"])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("already done"));
    // And a finished unsharded run resumed reports its failures too.
    let whole = dir.path().join("w");
    sweep(&spec, &whole, &["--quiet"]).assert().code(1);
    sweep(&spec, &whole, &["--quiet", "--resume"])
        .assert()
        .code(1);
}

#[test]
fn broken_pipes_exit_quietly_and_full_disks_exit_3() {
    for args in [
        vec!["ode", "example1", "--t-end", "1000", "--dt-out", "0.01"],
        vec!["model", "example1"],
        vec!["analyze", "example1"],
    ] {
        let mut child = std::process::Command::new(assert_cmd::cargo::cargo_bin("ensemble"))
            .args(&args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        // Read one byte, then close the pipe (as `| head -c 1` does).
        {
            use std::io::Read;
            let mut stdout = child.stdout.take().unwrap();
            let mut b = [0u8; 1];
            stdout.read_exact(&mut b).unwrap();
        }
        let o = child.wait_with_output().unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(
            o.stderr.is_empty(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    if Path::new("/dev/full").exists() {
        let full = std::fs::OpenOptions::new()
            .write(true)
            .open("/dev/full")
            .unwrap();
        let o = std::process::Command::new(assert_cmd::cargo::cargo_bin("ensemble"))
            .args(["model", "example1"])
            .stdout(full)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(3));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("standard output"), "{err}");
    }
}

#[test]
fn check_exact_reports_axis_values_in_another_order() {
    let dir = tempfile::tempdir().unwrap();
    let a = write(dir.path(), "a.toml", SMALL);
    let b = write(
        dir.path(),
        "b.toml",
        &SMALL.replace("[\"extrande\", \"frozen\"]", "[\"frozen\", \"extrande\"]"),
    );
    for (spec, out) in [(&a, "ra"), (&b, "rb")] {
        sweep(spec, dir.path().join(out), &["--quiet"])
            .assert()
            .success();
    }
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(dir.path().join("ra"))
        .arg("--candidate")
        .arg(dir.path().join("rb"))
        .assert()
        .code(1)
        .stdout(predicate::str::contains(
            "column control.method has type Enum[\"extrande\", \"frozen\"] against Enum[\"frozen\", \"extrande\"]",
        ));
}

#[test]
fn huge_grids_are_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "huge.toml",
        &SMALL.replace(
            "[grid]",
            "[grid]\n\"control.gains.10\" = { linspace = [0.0, 1.0, 1000000000] }",
        ),
    );
    let t0 = std::time::Instant::now();
    bin()
        .arg("sweep")
        .arg(&spec)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("more than 1000000 cells"));
    assert!(t0.elapsed().as_secs() < 20);
    // A long range behind a short first key of a zip group, or behind an
    // empty axis (a product of 0): refused from the headers, naming the
    // axis, before anything is expanded (they aborted on the allocation).
    let huge = "{ linspace = [0.0, 1.0, 4000000000000000000] }";
    for (name, axes, needle) in [
        (
            "zip",
            format!("[[zip]]\n\"init.N\" = [10, 20]\n\"control.gains.10\" = {huge}\n[grid]\n"),
            "zip[0].control.gains.10: has 4000000000000000000 values but init.N has 2",
        ),
        (
            "empty",
            format!("[grid]\n\"init.N\" = []\n\"control.gains.10\" = {huge}\n"),
            "grid.init.N: empty list",
        ),
    ] {
        let text = SMALL.replace("[grid]\n", &axes);
        let spec = write(dir.path(), &format!("{name}.toml"), &text);
        bin()
            .arg("sweep")
            .arg(&spec)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(needle));
    }
}

#[test]
fn replay_and_specs_refuse_devices() {
    bin()
        .args(["replay", "/dev/zero"])
        .assert()
        .code(3)
        .stderr(predicate::str::contains("/dev/zero: not a regular file"));
    bin()
        .args(["sweep", "/dev/zero"])
        .assert()
        .code(3)
        .stderr(predicate::str::contains("not a regular file"));
}

#[test]
fn force_replaces_finished_tables_and_resume_says_what_differs() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    let run = |extra: &[&str]| {
        let mut c = bin();
        c.arg("sweep")
            .arg(&spec)
            .args(["--quiet", "--out"])
            .arg(&out)
            .args(extra);
        c.assert()
    };
    run(&[]).success();
    run(&[])
        .code(2)
        .stderr(predicate::str::contains("already holds").and(predicate::str::contains("--force")));
    run(&[
        "--resume",
        "--replicates",
        "3",
        "--timeseries",
        "--set",
        "seed=8",
    ])
    .code(2)
    .stderr(
        predicate::str::contains("replicates: 7 in the folder, 3 now")
            .and(predicate::str::contains(
                "--timeseries: false in the folder, true now",
            ))
            .and(predicate::str::contains("--set"))
            .and(predicate::str::contains("seed: 5 in the folder, 8 now")),
    );
    // The staging folder of a killed --force run (it stayed for ever) goes
    // too; a `.old` one, which may hold the only copy of older results,
    // and a folder of another name stay.
    // A finished `.new` (a manifest: a kill between two renames where the
    // system has no exchange) stays as well.
    for stale in [
        ".o.4242.new/.parts",
        ".o.4243.old",
        ".other.4244.new",
        ".o.4245.new",
    ] {
        std::fs::create_dir_all(dir.path().join(stale)).unwrap();
    }
    std::fs::write(dir.path().join(".o.4245.new/manifest.json"), "{}").unwrap();
    run(&["--force", "--replicates", "3"]).success();
    assert!(!dir.path().join(".o.4242.new").exists());
    for kept in [".o.4243.old", ".other.4244.new", ".o.4245.new"] {
        assert!(dir.path().join(kept).exists(), "{kept}");
        std::fs::remove_dir_all(dir.path().join(kept)).unwrap();
    }
    let df = read_parquet(&out.join("trials.parquet")).unwrap();
    assert_eq!(df.height(), 4 * 3);
    // Nothing of the old run or the staging folder is left beside it.
    let left: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".o."))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // simulate twice with --force works as well.
    let one = write(
        dir.path(),
        "one.toml",
        &SMALL.replace(
            "[grid]\n\"control.method\" = [\"extrande\", \"frozen\"]\n\"init.counts\" = [[2, 20, 20], [4, 40, 40]]\n",
            "",
        ),
    );
    let sim = dir.path().join("sim");
    for force in [false, true] {
        let mut c = bin();
        c.arg("simulate")
            .arg(&one)
            .args(["--quiet", "--out"])
            .arg(&sim);
        if force {
            c.arg("--force");
        }
        c.assert().success();
    }
}

#[test]
fn plain_progress_lines_when_stderr_is_not_a_terminal() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    let o = sweep(&spec, &out, &[]).assert().success();
    let err = String::from_utf8_lossy(&o.get_output().stderr).to_string();
    assert!(err.contains("progress: 28/28 trials (100.0%)"), "{err}");
    let o = sweep(&spec, dir.path().join("q"), &["--quiet"])
        .assert()
        .success();
    assert!(!String::from_utf8_lossy(&o.get_output().stderr).contains("progress:"));
}

#[test]
fn rmse_of_mean_is_there_without_timeseries_and_the_same_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let mut got = Vec::new();
    for ts in [false, true] {
        let out = dir.path().join(format!("o{ts}"));
        let mut c = bin();
        c.arg("sweep")
            .arg(&spec)
            .args(["--quiet", "--out"])
            .arg(&out);
        if ts {
            c.arg("--timeseries");
        }
        c.assert().success();
        let s = read_parquet(&out.join("summary.parquet")).unwrap();
        got.push(f64_col(&s, "rmse_of_mean").unwrap());
    }
    assert!(
        got[0].iter().all(|v| v.is_finite() && *v > 0.0),
        "{:?}",
        got[0]
    );
    assert_eq!(got[0], got[1]);
    // And it is the RMSE of the mean trajectory of the timeseries table.
    let out = dir.path().join("otrue");
    let ts = read_parquet(&out.join("timeseries.parquet")).unwrap();
    let cell = f64_col(&ts, "cell_id").unwrap();
    let k: Vec<f64> = f64_col(&ts, "t").unwrap();
    let frac = f64_col(&ts, "fraction").unwrap();
    let ystar = f64_col(&ts, "ystar").unwrap();
    let task = f64_col(&ts, "task").unwrap();
    for (c, &want) in got[1].iter().enumerate() {
        let mut sum = std::collections::BTreeMap::<(u64, u64), (f64, f64, f64)>::new();
        for r in 0..ts.height() {
            if cell[r] as usize == c {
                let e = sum
                    .entry(((k[r] * 1000.0).round() as u64, task[r] as u64))
                    .or_insert((0.0, 0.0, ystar[r]));
                e.0 += frac[r];
                e.1 += 1.0;
            }
        }
        let se: f64 = sum.values().map(|(f, n, y)| (f / n - y).powi(2)).sum();
        let rmse = (se / sum.len() as f64).sqrt();
        assert!(
            (rmse - want).abs() < 1e-12,
            "cell {c}: {rmse} from the timeseries, {want} in the summary"
        );
    }
}

#[test]
fn error_texts_name_what_is_wrong_once() {
    let dir = tempfile::tempdir().unwrap();
    // The OS error is printed once.
    let o = bin().args(["sweep", "no/such/spec.toml"]).assert().code(3);
    let err = String::from_utf8_lossy(&o.get_output().stderr).to_string();
    assert_eq!(err.matches("os error 2").count(), 1, "{err}");
    // analyze names the file of a bad model.
    let bad = write(
        dir.path(),
        "bad.toml",
        "[model]\npayoff = [[0, 1], [1, 0]]\ny0 = [0.5, 0.6]\n",
    );
    bin()
        .arg("analyze")
        .arg(&bad)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("bad.toml"));
    // A typo in a metric gets a suggestion.
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    sweep(&spec, &out, &["--quiet"]).assert().success();
    bin()
        .arg("plot")
        .arg(&out)
        .args(["--kind", "heatmap", "--metric", "rmse_lat", "--out"])
        .arg(dir.path().join("h.svg"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("did you mean `rmse_late`?"));
    // Shards count from 0.
    bin()
        .arg("sweep")
        .arg(&spec)
        .args(["--shard", "3/3"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("shards count from 0"));
    // A huge rate names the model entry.
    sweep(
        &spec,
        dir.path().join("p"),
        &["--set", "model.params.k10=1e300"],
    )
    .assert()
    .code(2)
    .stderr(predicate::str::contains("K_10").and(predicate::str::contains("model.params")));
}

#[test]
fn merge_of_a_merged_folder_is_complete_and_leftover_parts_go() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let out = dir.path().join("o");
    for i in 0..2 {
        sweep(&spec, &out, &["--quiet", "--shard", &format!("{i}/2")])
            .assert()
            .success();
    }
    bin().arg("merge").arg(&out).assert().success();
    bin()
        .arg("merge")
        .arg(&out)
        .assert()
        .success()
        .stderr(predicate::str::contains("already merged and complete"));
    // A run killed after its manifest but before removing its parts.
    std::fs::create_dir_all(out.join(".parts")).unwrap();
    std::fs::write(out.join(".parts/b0000000.s0of1.trials.parquet"), "x").unwrap();
    bin().arg("merge").arg(&out).assert().success();
    assert!(!out.join(".parts").exists());
}

#[test]
fn merge_of_a_folder_without_shards_creates_nothing() {
    // A mistyped folder was created (with a lock file inside) and the error
    // named `.parts/run.json` as a missing file.
    let dir = tempfile::tempdir().unwrap();
    let typo = dir.path().join("reslts");
    bin()
        .arg("merge")
        .arg(&typo)
        .assert()
        .code(3)
        .stderr(predicate::str::contains("no such folder to merge"));
    assert!(!typo.exists(), "merge created {}", typo.display());
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    bin()
        .arg("merge")
        .arg(&empty)
        .assert()
        .code(3)
        .stderr(predicate::str::contains("holds no shards of a sweep"));
    let left: Vec<_> = std::fs::read_dir(&empty).unwrap().collect();
    assert!(left.is_empty(), "merge left {left:?}");
}

#[test]
fn version_names_the_git_revision_and_completions_exist() {
    let o = bin().arg("--version").assert().success();
    let v = String::from_utf8_lossy(&o.get_output().stdout).to_string();
    assert!(
        v.contains(env!("CARGO_PKG_VERSION")) && v.contains("(git "),
        "{v}"
    );
    for shell in ["bash", "zsh", "fish"] {
        bin()
            .args(["completions", shell])
            .assert()
            .success()
            .stdout(predicate::str::contains("sweep"));
    }
    bin()
        .arg("man")
        .assert()
        .success()
        .stdout(predicate::str::contains(".TH ensemble"));
}

#[test]
fn enormous_work_is_warned_about_before_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(
        dir.path(),
        "fast.toml",
        &network(
            "reactants = { X = 1 }\nproducts = { Y = 1 }\nrate = 1e6",
            "X = 1000",
        )
        .replace("replicates = 3", "replicates = 2\nmax_events = 1000"),
    );
    sweep(&spec, dir.path().join("o"), &["--quiet"])
        .assert()
        .code(1)
        .stderr(
            predicate::str::contains("warning: fast: cell 0: about 1.000e9 events per trial")
                .and(predicate::str::contains("max_events = 1000")),
        );
}

#[test]
fn fleet_sizes_that_would_wrap_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for (q, counts) in [
        "[9223372036854775807, 1, 0]",
        "[9223372036854775807, 9223372036854775807, 2]",
    ]
    .into_iter()
    .enumerate()
    {
        let text = SMALL.replace(
            "[[2, 20, 20], [4, 40, 40]]",
            &format!("[{counts}, [4, 40, 40]]"),
        );
        let spec = write(dir.path(), &format!("wrap{q}.toml"), &text);
        sweep(&spec, dir.path().join("o"), &[])
            .assert()
            .code(2)
            .stderr(
                predicate::str::contains("init.counts")
                    .and(predicate::str::contains("more than 1000000000 robots")),
            );
    }
}

#[test]
fn force_replaces_only_a_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let spec = write(dir.path(), "small.toml", SMALL);
    let other = dir.path().join("notes");
    std::fs::create_dir_all(&other).unwrap();
    write(&other, "thesis.tex", "precious");
    sweep(&spec, &other, &["--quiet", "--force"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("holds no sweep"));
    assert!(other.join("thesis.tex").exists());
    sweep(&spec, ".", &["--quiet", "--force"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("has none"));
}

#[cfg(unix)]
#[test]
fn a_fifo_is_refused_without_waiting_for_a_writer() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("spec.toml");
    let made = std::process::Command::new("mkfifo").arg(&fifo).status();
    if !made.is_ok_and(|s| s.success()) {
        panic!("mkfifo is needed for this test");
    }
    bin()
        .arg("sweep")
        .arg(&fifo)
        .timeout(std::time::Duration::from_secs(20))
        .assert()
        .code(3)
        .stderr(predicate::str::contains("not a regular file"));
}

/// A task that starts with no robot is extinct at time 0 (MODEL.md §8: the
/// first time some n_i = 0), in the SSA (open loop, controlled, either
/// floor) and in the micro engine; it was reported as never extinct, and
/// `p_extinct` as 0.
#[test]
fn a_task_that_starts_empty_is_extinct_at_time_zero() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "ssa1",
            vec![
                "--set",
                "init.counts=[51, 0, 51]",
                "--set",
                "ssa.floor=\"off\"",
            ],
        ),
        ("ssa1c", vec!["--set", "init.counts=[51, 0, 51]"]),
        (
            "smoke_micro",
            vec!["--set", "init.counts=[26, 0, 26]", "--set", "t_end=2.0"],
        ),
    ];
    for (name, sets) in cases {
        let out = dir.path().join(name);
        let mut args = vec!["--quiet", "--replicates", "4"];
        args.extend(sets.iter().copied());
        sweep(common::spec(name), &out, &args).assert().success();
        let t = Table::read(&out.join("trials.parquet")).unwrap();
        let rows = t.rows();
        assert!(rows >= 4, "{name}: {rows} trials");
        assert_eq!(t.bools("extinct").unwrap(), vec![true; rows], "{name}");
        assert_eq!(t.f64("t_extinct").unwrap(), vec![0.0; rows], "{name}");
        assert_eq!(t.u64("extinct_task").unwrap(), vec![1; rows], "{name}");
        let s = Table::read(&out.join("summary.parquet")).unwrap();
        assert!(
            s.f64("p_extinct").unwrap().iter().all(|&p| p == 1.0),
            "{name}"
        );
    }
}

/// `late_from = t_end` keeps the last output time when the grid falls
/// within its tolerance of t_end (dt_out = 0.3333333333 for t_end = 1: the
/// last time is 0.9999999999), so `rmse_late` is the error there, not NaN.
#[test]
fn late_from_at_t_end_keeps_the_last_output_time() {
    let dir = tempfile::tempdir().unwrap();
    let text = SMALL
        .replace("t_end = 20.0", "t_end = 1.0\nlate_from = 1.0")
        .replace("dt_out = 0.5", "dt_out = 0.3333333333");
    let path = write(dir.path(), "late.toml", &text);
    let out = dir.path().join("out");
    sweep(&path, &out, &["--quiet"]).assert().success();
    let t = Table::read(&out.join("trials.parquet")).unwrap();
    let late = t.f64("rmse_late").unwrap();
    assert!(late.iter().all(|v| v.is_finite() && *v >= 0.0), "{late:?}");
}

/// The manifest names the build's sources, and a folder finished by
/// another build (here: another source hash and run key written into its
/// manifest, as a binary rebuilt from uncommitted edits leaves) is refused
/// by `--resume` with both builds named.
#[test]
fn resume_names_the_build_of_the_sources() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "s.toml", SMALL);
    let out = dir.path().join("out");
    sweep(&path, &out, &["--quiet"]).assert().success();
    let mpath = out.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&mpath).unwrap()).unwrap();
    let hash = m["source_hash"].as_str().unwrap().to_string();
    assert!(
        hash.len() == 32 && hash.chars().all(|c| c.is_ascii_hexdigit()),
        "source_hash {hash}"
    );
    // The same build resumes a finished folder to nothing.
    sweep(&path, &out, &["--quiet", "--resume"])
        .assert()
        .success();
    m["source_hash"] = "0123456789abcdef0123456789abcdef".into();
    m["run_key"] = "another".into();
    std::fs::write(&mpath, serde_json::to_string(&m).unwrap()).unwrap();
    sweep(&path, &out, &["--quiet", "--resume"])
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("sources 0123456789ab) in the folder").and(
                predicate::str::contains(format!("sources {}) now", &hash[..12])),
            ),
        );
}

#[test]
fn zero_estimates_are_counted_under_the_saturated_law() {
    // Local estimation at R = 2 without the robot itself: a robot of task 1
    // or 2 that senses a robot of task 0 but no other of its own task has
    // the estimate 0 of its task, and the zero-estimate rule (§7.4) sets
    // the channel. With k_max so small that s k_max / N is below the cap,
    // the rule was applied but not counted.
    let dir = tempfile::tempdir().unwrap();
    let text = r#"engine = "micro"
replicates = 2
seed = 3
t_end = 2.0
dt_out = 1.0
[model]
preset = "example1"
[init]
counts = [2, 25, 25]
[control]
gains = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }
law = "saturated"
k_max = 0.01
[micro]
lx = 18.0
ly = 18.0
speed = 1.0
dt = 0.01
estimation = "local"
sensing_radius = 2.0
exclude_self = true
"#;
    let spec = write(dir.path(), "zero.toml", text);
    let out = dir.path().join("out");
    sweep(&spec, &out, &["--quiet"]).assert().success();
    let t = ensemble::output::read_parquet(&out.join("trials.parquet")).unwrap();
    let z = ensemble::output::u64_col(&t, "micro_zero_estimate").unwrap();
    assert!(z.iter().all(|&v| v > 0), "micro_zero_estimate {z:?}");
}

#[test]
fn per_pair_gains_are_per_unit_of_simulation_time() {
    // MODEL.md §0: per_pair = s G / N. At s = 0.5 the per-pair gains α of
    // SMALL's first cell (N = 42) are the ODE gains G = N α / s: the two
    // specs run the same trials, bit for bit (G was N α, half as strong on
    // the reference clock).
    let dir = tempfile::tempdir().unwrap();
    let base = "replicates = 6\nseed = 5\nt_end = 20.0\ndt_out = 0.5\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 20, 20]\n[ssa]\ntime_scale = 0.5\n";
    let alphas = [("10", 0.03), ("12", 0.003), ("20", 0.0225), ("21", 0.006)];
    let entries = |f: &dyn Fn(f64) -> f64| {
        alphas
            .iter()
            .map(|(k, a)| format!("\"{k}\" = {:?}", f(*a)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let pp = format!(
        "{base}[control]\ngains = {{ {} }}\ngain_units = \"per_pair\"\n",
        entries(&|a| a)
    );
    let ode = format!(
        "{base}[control]\ngains = {{ {} }}\ngain_units = \"ode\"\n",
        entries(&|a| 42.0 * a / 0.5)
    );
    for (name, text) in [("pp", &pp), ("ode", &ode)] {
        let spec = write(dir.path(), &format!("{name}.toml"), text);
        sweep(&spec, dir.path().join(name), &["--quiet", "--timeseries"])
            .assert()
            .success();
    }
    bin()
        .args(["check", "--exact", "--baseline"])
        .arg(dir.path().join("ode"))
        .arg("--candidate")
        .arg(dir.path().join("pp"))
        .assert()
        .success();
}

#[test]
fn the_frozen_method_honours_the_wall_budget_while_every_rate_is_0() {
    // Task 0 is empty, so both controlled channels are 0 at every time and
    // the frozen method steps by its look-ahead until t_end: 1e8 steps at
    // 1e-7, which ignored wall_budget_s; at 1e-300 the clock never moved.
    let dir = tempfile::tempdir().unwrap();
    let text = r#"replicates = 1
seed = 1
t_end = 10.0
dt_out = 1.0
wall_budget_s = 0.3
[model]
payoff = [[0.0, 1.0], [-1.0, 0.0]]
y0 = [0.5, 0.5]
[init]
counts = [0, 100]
[ssa]
floor = "off"
[control]
gains = { "01" = 1.0, "10" = 1.0 }
method = "frozen"
"#;
    let spec = write(dir.path(), "idle.toml", text);
    sweep(
        &spec,
        dir.path().join("tiny"),
        &["--set", "control.lookahead=1e-300"],
    )
    .assert()
    .code(2)
    .stderr(predicate::str::contains(
        "control.lookahead: 1e-300 is the frozen method's step",
    ));
    let t0 = std::time::Instant::now();
    let out = dir.path().join("slow");
    sweep(&spec, &out, &["--quiet", "--set", "control.lookahead=1e-7"])
        .assert()
        .code(1);
    assert!(t0.elapsed().as_secs_f64() < 30.0, "{:?}", t0.elapsed());
    assert_eq!(stop_reasons(&out)[0], "wall_budget");
}

#[test]
fn a_constant_model_reference_runs_at_a_small_time_scale() {
    // Equal payoffs keep Y* where it starts; its Lipschitz bound is at its
    // floor, and the default look-ahead 0.02 / (s Λ) overflowed at s = 1e-3
    // ("control.lookahead: must be positive, got inf", a key nobody set).
    let dir = tempfile::tempdir().unwrap();
    let text = r#"replicates = 4
seed = 1
t_end = 10.0
dt_out = 1.0
[model]
payoff = [[1.0, 1.0], [1.0, 1.0]]
y0 = [0.5, 0.5]
[init]
counts = [10, 30]
[ssa]
time_scale = 1e-3
[control]
gains = { "01" = 0.5, "10" = 0.5 }
"#;
    let spec = write(dir.path(), "constant.toml", text);
    let out = dir.path().join("out");
    sweep(&spec, &out, &["--quiet"]).assert().success();
    let reasons = stop_reasons(&out);
    assert!(reasons.iter().all(|r| r == "t_end"), "{reasons:?}");
}

#[test]
fn write_errors_name_the_file_asked_for() {
    // They named the table's temporary file, and a figure's printed the
    // drawing backend's debug dump.
    let dir = tempfile::tempdir().unwrap();
    let want = dir.path().join("missing").join("y.parquet");
    let o = bin()
        .args(["ode", "example1", "--format", "parquet", "--out"])
        .arg(&want)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("{}:", want.display())) && !err.contains("y.parquet."),
        "{err}"
    );
    if Path::new("/proc/self").exists() {
        let run = dir.path().join("run");
        sweep(
            common::spec("smoke"),
            &run,
            &["--quiet", "--timeseries", "--replicates", "2"],
        )
        .assert()
        .success();
        let o = bin()
            .args(["plot"])
            .arg(&run)
            .args(["--kind", "band", "--out", "/proc/x.png"])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(3));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("/proc/x.png:") && !err.contains("ImageError"),
            "{err}"
        );
    }
}
