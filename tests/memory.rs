//! Local estimation with memory and communication (MODEL.md §14.3) on MIC1
//! at small sensing radii (52 robots in 18 x 18, the paper's density):
//! what each does to the tracking error, with 95% intervals, and the errors
//! of bad settings. The estimates themselves are checked against a direct
//! computation in the engine's unit tests (`memory`).

use crate::common::{assert_spec_error, sweep, write};
use ensemble::output::read::Table;

const SPEC: &str = r#"
name = "memory_test"
engine = "micro"
replicates = 20
seed = 1443
t_end = 100.0
dt_out = 0.5

[model]
preset = "example1"

[init]
counts = [2, 25, 25]

[control]
gains = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }

[micro]
estimation = "local"
sensing_radius = 2.0
memory = 0.0
communication = { radius = 3.0, rounds = 0 }
interactions = false

[grid]
"micro.sensing_radius" = [1.0, 2.0]
"micro.memory" = [0.0, 5.0]
"micro.communication.rounds" = [0, 1]
"#;

/// At R = 1 and R = 2, 20 trials per cell, the mean rmse and its 95%
/// interval (Student t):
/// * one round of communication within 3 lowers it against local
///   estimation alone, the intervals apart (measured 0.264 -> 0.193 at
///   R = 1, 0.204 -> 0.175 at R = 2);
/// * a memory of tau_m = 5 on top of that lowers it further, apart again
///   (0.143, 0.123);
/// * a memory of 5 alone raises it, apart again (0.48, 0.35): with itself
///   in its neighbourhood a robot that switched remembers itself in its old
///   task, and under feedback its own task's estimate then lags by tau_m.
#[test]
fn communication_and_memory_change_the_tracking_error() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "memory.toml", SPEC);
    let out = dir.path().join("out");
    sweep(&path, &out, &["--quiet"]).assert().success();
    let s = Table::read(&out.join("summary.parquet")).unwrap();
    let col = |c: &str| s.f64(c).unwrap();
    let (r, mem, rounds) = (
        col("micro.sensing_radius"),
        col("micro.memory"),
        col("micro.communication.rounds"),
    );
    let (mean, lo, hi) = (col("rmse_mean"), col("rmse_ci95_lo"), col("rmse_ci95_hi"));
    let cell = |rr: f64, m: f64, c: f64| {
        (0..r.len())
            .find(|&q| r[q] == rr && mem[q] == m && rounds[q] == c)
            .expect("a cell")
    };
    for rr in [1.0, 2.0] {
        let (base, comm, both, alone) = (
            cell(rr, 0.0, 0.0),
            cell(rr, 0.0, 1.0),
            cell(rr, 5.0, 1.0),
            cell(rr, 5.0, 0.0),
        );
        let show = |q: usize| format!("{:.4} [{:.4}, {:.4}]", mean[q], lo[q], hi[q]);
        println!(
            "R = {rr}: local {}, communication {}, both {}, memory alone {}",
            show(base),
            show(comm),
            show(both),
            show(alone)
        );
        for (better, worse, what) in [
            (comm, base, "one communication round against none"),
            (
                both,
                comm,
                "memory 5 with communication against communication",
            ),
            (base, alone, "no memory against memory 5 alone"),
        ] {
            assert!(
                hi[better] < lo[worse],
                "R = {rr}, {what}: {} should lie below {}",
                show(better),
                show(worse)
            );
        }
    }
}

/// Bad settings name their field, exit 2 and do not panic.
#[test]
fn memory_and_communication_errors_name_their_field() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &str, &str); 6] = [
        ("global_memory", "estimation = \"global\"\nmemory = 5.0", "micro.memory"),
        (
            "global_comm",
            "estimation = \"global\"\ncommunication = { radius = 3.0 }",
            "micro.communication",
        ),
        ("short_memory", "estimation = \"local\"\nsensing_radius = 2.0\nmemory = 0.001", "micro.memory"),
        (
            "radius",
            "estimation = \"local\"\nsensing_radius = 2.0\ncommunication = { radius = -1.0 }",
            "micro.communication.radius",
        ),
        (
            "rounds",
            "estimation = \"local\"\nsensing_radius = 2.0\ncommunication = { radius = 3.0, rounds = 5000 }",
            "micro.communication.rounds",
        ),
        (
            "unknown",
            "estimation = \"local\"\nsensing_radius = 2.0\ncommunication = { radius = 3.0, hops = 2 }",
            "hops",
        ),
    ];
    for (name, micro, want) in cases {
        let text = format!(
            "name = \"{name}\"\nengine = \"micro\"\nreplicates = 2\nt_end = 1.0\n[model]\npreset = \"example1\"\n[init]\ncounts = [2, 25, 25]\n[micro]\n{micro}\n"
        );
        assert_spec_error(dir.path(), name, &text, want);
    }
}
