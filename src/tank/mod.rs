//! Tank runs: reading logged mixed-reality runs ("tank log format v1", MCAP
//! with CDR payloads), replaying them through the sweep metrics and tables,
//! and recording simulated micro trials in the same format.

pub mod cdr;
pub mod experiment;
pub mod log;
pub mod mcap_read;
pub mod record;
pub mod replay;
