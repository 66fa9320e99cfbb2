//! Cluster runs on Slurm: a job array of shards and a merge job that depends
//! on it. We write plain sbatch scripts and, if asked, submit them with
//! `sbatch`; Slurm does the scheduling. The shard count is written into the
//! script, never read from SLURM_ARRAY_TASK_COUNT (wrong for sparse reruns);
//! threads come from SLURM_CPUS_PER_TASK.

use crate::error::{Error, Result};
use crate::output::write_atomic;
use std::path::{Path, PathBuf};
use std::process::Command;

/// What to write.
#[derive(Debug, Clone)]
pub struct SlurmJob {
    /// Sweep name (job names).
    pub name: String,
    /// The `ensemble` executable.
    pub exe: PathBuf,
    /// Absolute spec path.
    pub spec: PathBuf,
    /// Absolute output folder of the sweep.
    pub out: PathBuf,
    /// Number of shards.
    pub shards: u64,
    /// Partition.
    pub partition: Option<String>,
    /// Time limit (Slurm syntax, e.g. 30 or 1:00:00).
    pub time: Option<String>,
    /// CPUs per shard.
    pub cpus_per_task: u32,
    /// Arguments forwarded to `ensemble sweep` (--set, --seed, ...).
    pub forward: Vec<String>,
}

/// Single-quote a word for a POSIX shell.
pub fn shell_quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn header(job: &SlurmJob, what: &str, log: &str) -> String {
    let mut h = String::from("#!/bin/bash\n");
    h.push_str(&format!(
        "#SBATCH --job-name={}\n",
        shell_safe(&format!("ensemble-{}-{what}", job.name))
    ));
    h.push_str(&format!("#SBATCH --cpus-per-task={}\n", job.cpus_per_task));
    if let Some(p) = &job.partition {
        h.push_str(&format!("#SBATCH --partition={}\n", shell_safe(p)));
    }
    if let Some(t) = &job.time {
        h.push_str(&format!("#SBATCH --time={}\n", shell_safe(t)));
    }
    h.push_str(&format!(
        "#SBATCH --output={}{log}\n",
        directive_path(&job.out.join("slurm").display().to_string())
    ));
    h
}

/// A path as one argument of an `#SBATCH` line, which sbatch reads with
/// rules of its own (not the shell's): a space ends the argument, quotes
/// open quoting and `#` starts a comment unless escaped by a backslash, and
/// `%` starts a file-name pattern unless doubled. Ends with `/`.
fn directive_path(dir: &str) -> String {
    let mut out = String::with_capacity(dir.len() + 1);
    for c in dir.chars() {
        match c {
            '%' => out.push_str("%%"),
            ' ' | '\t' | '\'' | '"' | '\\' | '#' => {
                out.push('\\');
                out.push(c);
            }
            _ => out.push(c),
        }
    }
    out.push('/');
    out
}

fn shell_safe(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.:".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// The array script and the merge script.
pub fn scripts(job: &SlurmJob) -> (String, String) {
    let exe = shell_quote(&job.exe.display().to_string());
    let spec = shell_quote(&job.spec.display().to_string());
    let out = shell_quote(&job.out.display().to_string());
    let fwd: Vec<String> = job.forward.iter().map(|a| shell_quote(a)).collect();
    let mut array = header(job, "shards", "shard-%A_%a.out");
    array.push_str(&format!("#SBATCH --array=0-{}\n", job.shards - 1));
    array.push_str("set -euo pipefail\n");
    array.push_str(&format!(
        "# Shard i of {n} runs the trials t with t mod {n} == i; a finished shard does nothing when rerun.\n",
        n = job.shards
    ));
    array.push_str(&format!(
        "rc=0\n{exe} sweep {spec} --out {out} --shard \"${{SLURM_ARRAY_TASK_ID}}/{}\" --threads \"${{SLURM_CPUS_PER_TASK:-1}}\" --resume --quiet{} || rc=$?\n",
        job.shards,
        fwd.iter().map(|a| format!(" {a}")).collect::<String>()
    ));
    // Exit 1 is a shard that finished with failed trials (rows with their
    // stop_reason, as a local run keeps them): the task completes, and the
    // merge writes the tables and exits 1 itself. A rerun would fail them
    // again, so failing the task would cancel the merge for good.
    array.push_str(
        "# Exit 1: finished, some trials failed (the merge reports them); any other failure fails the task.\n[ \"$rc\" -le 1 ] || exit \"$rc\"\n",
    );
    let mut merge = header(job, "merge", "merge-%j.out");
    merge.push_str("set -euo pipefail\n");
    merge.push_str(&format!(
        "exec {exe} merge {out} --threads \"${{SLURM_CPUS_PER_TASK:-1}}\"\n"
    ));
    (array, merge)
}

/// Write the scripts under `<out>/slurm/`; returns their paths.
///
/// # Errors
/// I/O failures.
pub fn write_scripts(job: &SlurmJob) -> Result<(PathBuf, PathBuf)> {
    let dir = job.out.join("slurm");
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let (a, m) = scripts(job);
    let pa = dir.join("shards.sbatch");
    let pm = dir.join("merge.sbatch");
    write_atomic(&pa, a.as_bytes())?;
    write_atomic(&pm, m.as_bytes())?;
    Ok((pa, pm))
}

fn sbatch(args: &[&str], script: &Path) -> Result<String> {
    let out = Command::new("sbatch")
        .arg("--parsable")
        .args(args)
        .arg(script)
        .output()
        .map_err(|e| Error::io("sbatch", e))?;
    if !out.status.success() {
        return Err(Error::invalid(
            "sbatch",
            format!(
                "{} failed: {}",
                script.display(),
                String::from_utf8_lossy(&out.stderr).trim()
            ),
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let id = text
        .trim()
        .split(';')
        .next()
        .unwrap_or_default()
        .to_string();
    if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit()) {
        return Err(Error::invalid(
            "sbatch",
            format!("unexpected job id `{}`", text.trim()),
        ));
    }
    Ok(id)
}

/// Submit the array, then the merge with `afterok` on it; returns both ids.
///
/// # Errors
/// sbatch missing or refusing.
pub fn submit(array: &Path, merge: &Path) -> Result<(String, String)> {
    let a = sbatch(&[], array)?;
    let dep = format!("--dependency=afterok:{a}");
    let m = sbatch(&[&dep, "--kill-on-invalid-dep=yes"], merge)?;
    Ok((a, m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scripts_carry_the_shard_count_and_quote_arguments() {
        let job = SlurmJob {
            name: "demo".into(),
            exe: "/opt/bin/ensemble".into(),
            spec: "/data/my spec.toml".into(),
            out: "/scratch/out".into(),
            shards: 4,
            partition: Some("short".into()),
            time: Some("0:30:00".into()),
            cpus_per_task: 8,
            forward: vec![
                "--set".into(),
                "init.counts=[2,50,50]".into(),
                "--set".into(),
                "x='y'".into(),
            ],
        };
        let (a, m) = scripts(&job);
        assert!(a.contains("#SBATCH --array=0-3\n"));
        assert!(a.contains("--shard \"${SLURM_ARRAY_TASK_ID}/4\""));
        assert!(a.contains("--threads \"${SLURM_CPUS_PER_TASK:-1}\""));
        assert!(!a.contains("SLURM_ARRAY_TASK_COUNT"));
        assert!(a.contains("'/data/my spec.toml'"));
        assert!(a.contains("'x='\\''y'\\'''"));
        assert!(a.contains("--resume"));
        assert!(a.contains("#SBATCH --partition=short\n#SBATCH --time=0:30:00\n"));
        assert!(m.contains("merge '/scratch/out'"));
        assert!(a.contains("#SBATCH --output=/scratch/out/slurm/shard-%A_%a.out\n"));
    }

    /// sbatch's own reading of a directive's argument: a backslash copies
    /// the next character, quotes (unescaped) open quoting, `#` ends the
    /// line, space ends the argument; then `%%` is one `%`.
    fn sbatch_reads(arg: &str) -> String {
        let mut out = String::new();
        let mut chars = arg.chars();
        while let Some(c) = chars.next() {
            match c {
                '\\' => out.extend(chars.next()),
                ' ' | '#' | '\'' | '"' => panic!("unescaped {c:?} in {arg}"),
                _ => out.push(c),
            }
        }
        out.replace("%%", "%")
    }

    #[test]
    fn the_output_directive_survives_spaces_quotes_hashes_and_percents() {
        for dir in ["/scratch/my runs/o'ut", "/a/#1/b\"c", "/p/100%/q", "/plain"] {
            let arg = directive_path(dir);
            assert_eq!(sbatch_reads(&arg), format!("{dir}/"), "{arg}");
        }
    }
}
