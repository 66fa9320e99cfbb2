//! `ensemble`: seeded stochastic ensemble experiments for robot-team task
//! allocation. See the README for the tour and `sweeps/README.md` for the
//! spec format.

pub mod engine;
pub mod error;
pub mod model;
pub mod rng;
pub mod metrics;
pub mod output;
pub mod plan;
pub mod progress;
pub mod runner;
pub mod spec;
pub mod stats;
pub mod sweep;
