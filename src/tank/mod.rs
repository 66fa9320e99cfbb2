//! Tank runs: reading logged mixed-reality runs ("tank log format v1", MCAP
//! with CDR payloads), replaying them through the sweep metrics and tables,
//! and recording simulated micro trials in the same format; other ROS 2
//! bags are read through a topic mapping ([`mapping`], [`mapped`]).

pub mod bag;
pub mod cdr;
pub mod experiment;
pub mod inspect;
pub mod log;
pub mod mapped;
pub mod mapping;
pub mod mcap_read;
pub mod messages;
pub mod msgdef;
pub mod record;
pub mod replay;
