//! `ensemble`: seeded stochastic ensemble experiments for robot-team task
//! allocation. See the README for the tour and `sweeps/README.md` for the
//! spec format.

// `!(x > 0.0)` is deliberate throughout: it is true for NaN, which must be
// rejected together with the non-positive values.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod check;
pub mod engine;
pub mod error;
pub mod input;
pub mod interactions;
pub mod ks;
pub mod lock;
pub mod metrics;
pub mod model;
pub mod output;
pub mod plan;
pub mod plot;
pub mod progress;
pub mod rng;
pub mod runner;
pub mod slurm;
pub mod spec;
pub mod stats;
pub mod sweep;
pub mod tank;
pub mod tune;
