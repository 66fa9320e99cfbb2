//! Unit tests of the runner: claiming the run file.

use super::*;

fn run_file(key: &str) -> RunFile {
    RunFile {
        key: key.into(),
        request: Request::default(),
        shards: 2,
        block: 4096,
        spec_dir: None,
    }
}

#[test]
fn the_first_run_file_wins_and_another_sweep_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let path = d.path().join("run.json");
    claim_run_file(&path, &run_file("a"), d.path()).unwrap();
    // A shard of the same sweep joins; one of another sweep is refused
    // and the file stays the first one's.
    claim_run_file(&path, &run_file("a"), d.path()).unwrap();
    let e = claim_run_file(&path, &run_file("b"), d.path()).unwrap_err();
    assert!(e.to_string().contains("different sweep"), "{e}");
    let kept: RunFile = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(kept.key, "a");
    let left: Vec<_> = std::fs::read_dir(d.path()).unwrap().flatten().collect();
    assert_eq!(left.len(), 1, "no temporary file is left");
}
