//! Arbitrary bytes through the tank log reader: it must return Ok or Err,
//! never panic, hang or allocate from an unchecked length.
#![no_main]

use std::path::Path;

use ensemble::tank::log::{parse_tank_log, ReadOptions};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let name = Path::new("fuzz.mcap");
    for allow_partial in [false, true] {
        let opts = ReadOptions { allow_partial };
        if let Ok(log) = parse_tank_log(name, data, &opts) {
            let rows = log.count_rows();
            assert_eq!(rows.len(), log.changes.len() + 1);
        }
    }
});
