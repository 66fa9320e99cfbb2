//! Arbitrary bytes as a one-file bag, read through the lab mapping and
//! through `replay --inspect`: Ok or Err, never a panic, a hang or an
//! allocation from an unchecked length. The suggested mapping must parse
//! or be refused with an error, never panic.
#![no_main]

use std::path::{Path, PathBuf};

use ensemble::tank::bag::{Bag, BagFile};
use ensemble::tank::inspect::inspect;
use ensemble::tank::mapped::read_mapped;
use ensemble::tank::mapping::parse_mapping;
use libfuzzer_sys::fuzz_target;

const LAB: &str = include_str!("../../tests/data/rosbag2/ex1_lab.toml");

fuzz_target!(|data: &[u8]| {
    let map = parse_mapping(Path::new("ex1_lab.toml"), LAB).expect("the shipped mapping parses");
    let bag = Bag {
        path: PathBuf::from("fuzz.mcap"),
        files: vec![BagFile {
            path: PathBuf::from("fuzz.mcap"),
            bytes: Some(data.to_vec()),
            zstd: false,
        }],
    };
    for allow_partial in [false, true] {
        if let Ok(log) = read_mapped(&bag, &map, allow_partial) {
            let rows = log.count_rows();
            assert_eq!(rows.len(), log.changes.len() + 1);
        }
        if let Ok(found) = inspect(&bag, allow_partial) {
            let _ = found.report();
            let _ = parse_mapping(Path::new("suggested.toml"), &found.suggest());
        }
    }
});
