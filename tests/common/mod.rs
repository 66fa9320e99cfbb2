//! Helpers shared by the integration tests; each test crate uses a part of
//! them (`mod common;`).
#![allow(dead_code)]

use assert_cmd::Command;
use ensemble::sweep::{Request, Sweep};
use std::path::{Path, PathBuf};

/// A column of `df` as text (string or categorical), one entry per row.
pub fn text_column(df: &polars::prelude::DataFrame, name: &str) -> Vec<Option<String>> {
    let c = df
        .column(name)
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .cast(&polars::prelude::DataType::String)
        .unwrap();
    c.str()
        .unwrap()
        .iter()
        .map(|v| v.map(str::to_owned))
        .collect()
}

/// The `stop_reason` of every trial of the sweep in `dir`, as text.
pub fn stop_reasons(dir: &Path) -> Vec<String> {
    let df = ensemble::output::read_parquet(&dir.join("trials.parquet")).unwrap();
    text_column(&df, "stop_reason")
        .into_iter()
        .map(Option::unwrap_or_default)
        .collect()
}

/// The `ensemble` binary of this build.
pub fn bin() -> Command {
    Command::cargo_bin("ensemble").unwrap()
}

/// `ensemble sweep SPEC ARGS... --out OUT`, to be asserted.
pub fn sweep(spec: impl AsRef<Path>, out: impl AsRef<Path>, args: &[&str]) -> Command {
    let mut c = bin();
    c.arg("sweep")
        .arg(spec.as_ref())
        .args(args)
        .arg("--out")
        .arg(out.as_ref());
    c
}

/// The path of a shipped spec, `sweeps/<name>.toml`.
pub fn spec(name: &str) -> String {
    format!("{}/sweeps/{name}.toml", env!("CARGO_MANIFEST_DIR"))
}

/// A spec text resolved as `ensemble sweep` would, with `--set` overrides.
pub fn resolve(text: &str, sets: &[&str]) -> Sweep {
    Sweep::resolve(Request {
        origin: "test.toml".into(),
        spec_text: text.into(),
        sets: sets.iter().map(|s| s.to_string()).collect(),
        ..Request::default()
    })
    .unwrap()
}

/// Write `text` to `dir/name`; returns the path.
pub fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Example 1 under feedback, Extrande against frozen rates, at two fleet
/// sizes: 2 x 2 cells x 7 replicates, 41 output times, 3 tasks.
pub const SMALL: &str = r#"
name = "small"
replicates = 7
seed = 5
t_end = 20.0
dt_out = 0.5
[model]
preset = "example1"
[init]
counts = [2, 20, 20]
[control]
gains = { "10" = 0.03, "12" = 0.003, "20" = 0.0225, "21" = 0.006 }
gain_units = "per_pair"
[grid]
"control.method" = ["extrande", "frozen"]
"init.counts" = [[2, 20, 20], [4, 40, 40]]
"#;

/// `ensemble sweep` of the spec `text` (written to `dir/name.toml`) fails
/// with the usage exit code (2), an error that names `want`, and no panic.
pub fn assert_spec_error(dir: &Path, name: &str, text: &str, want: &str) {
    let path = write(dir, &format!("{name}.toml"), text);
    let out = bin()
        .args(["sweep", path.to_str().unwrap(), "--out"])
        .arg(dir.join(name))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{name}: {err}");
    assert!(err.contains(want), "{name}: the error names {want}: {err}");
    assert!(!err.contains("panicked"), "{name}: {err}");
}
