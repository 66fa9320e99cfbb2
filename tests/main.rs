//! The integration tests, built as one test binary (one link instead of one
//! per suite). Each module is one suite; run one with a filter, for example
//! `cargo test --test main cli::`, and the slow ones with
//! `cargo test --release --test main -- --ignored`.

mod common;

mod agreement;
mod check;
mod cli;
mod dsmts;
mod dwell;
mod explore;
mod hardening;
mod lna;
mod mapping;
mod memory;
mod micro;
mod model;
mod motion;
mod plot;
mod record;
mod reference;
mod replay;
mod simulated;
mod ssa;
mod tank_read;
mod tune;
