//! The `[micro]` table of a spec and its option enums (MODEL.md §7).

use crate::engine::Floor;
use crate::error::{Error, Result};
use serde::Deserialize;

/// Wall rule (MODEL.md §7.1, AMB-12).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Walls {
    /// Reflect the position and negate the normal velocity component.
    #[default]
    Specular,
    /// Turn the heading by +-pi/2 towards the inside (reverse if neither
    /// points inward); the paper's "angle of deflection pi/2".
    PaperRot90,
}

/// How robots move between encounters (MODEL.md §7.1, §14.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Straight at speed v, turned only by the walls.
    Ballistic,
    /// Correlated random walk: ballistic with rotational diffusion
    /// `rotational_noise`.
    Crw,
    /// Straight runs with Pareto-tailed lengths `P(l > x) = (l_min / x)^alpha`
    /// and a uniform new heading after each.
    Levy,
    /// Random waypoint: to a uniform point at speed v, a pause, repeat.
    Waypoint,
}

/// Collision avoidance between robots with a body radius (MODEL.md
/// §14.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Collisions {
    /// Robots pass through each other (points).
    #[default]
    None,
    /// Approaching robots closer than two body radii exchange their normal
    /// velocity components (kept at speed v) and are separated.
    Elastic,
    /// Robots closer than two body radii are pushed apart, their
    /// velocities unchanged.
    Repulsive,
}

/// Interaction rule (MODEL.md §7.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Interaction {
    /// First contact: fire when `d_prev >= r_now > d_now`.
    #[default]
    Crossing,
    /// The paper's: fire every step while `d_now < r_now` (cascades).
    Proximity,
    /// Doi: while `d_now < r`, fire with probability `1 - exp(-lambda_D dt)`.
    Doi,
}

/// From target rates to radii (MODEL.md §7.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Calibration {
    /// Wall-corrected inversion of the encounter rate, one radius per pair.
    #[default]
    Consistent,
    /// The paper's formulas (AMB-14), one radius per channel; reproduction
    /// only (dimensionally inconsistent).
    Paper,
    /// The consistent inversion with a correction factor measured in
    /// calibration runs of the full simulation (`consistency`).
    SelfConsistent,
    /// The per-pair encounter rate against the radius measured once per cell
    /// in a simulation of the arena without switching, then inverted
    /// (`simulated`, MODEL.md §14.2).
    Simulated,
}

/// `[micro] simulated`: the settings of `calibration = "simulated"`
/// (defaults in `simulated::SimulatedCfg`).
#[derive(Debug, Clone, Copy, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatedSpec {
    /// Simulation time measured (default: an expected 10,000 crossings at
    /// an eighth of the radius cap).
    pub time: Option<f64>,
    /// Simulation time run before (default two crossings of the arena).
    pub burn_in: Option<f64>,
    /// Radii of the table, evenly spaced up to the cap (default 32).
    pub radii: Option<u32>,
}

/// `[micro] self_consistent`: the settings of the self-consistent
/// calibration's iteration (defaults in `consistency::SelfConsistent`).
#[derive(Debug, Clone, Copy, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SelfConsistentSpec {
    /// Calibration trials per iteration (default 200).
    pub trials: Option<u64>,
    /// Most iterations (default 8).
    pub iterations: Option<u32>,
    /// Accepted |realised / target - 1| (default 0.01, or 2 SE if larger).
    pub tolerance: Option<f64>,
    /// Windows of the simulation time over which the factors are tabulated
    /// (default 2).
    pub windows: Option<u32>,
}

/// The speed `v_ij` of the paper's calibration (AMB-14).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PaperSpeed {
    /// `v_ij = v`.
    #[default]
    V,
    /// `v_ij = 4 v / pi`, the mean relative speed.
    MeanRelative,
}

/// Population estimation (MODEL.md §7.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Estimation {
    /// Exact fractions `n / N`.
    #[default]
    Global,
    /// Fractions counted within the sensing radius R.
    Local,
}

/// Whose local estimate sets a channel (MODEL.md §7.4, AMB-15).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Estimator {
    /// Channel (i, j): the robot in task i (whose population is regulated).
    #[default]
    Regulated,
    /// Channel (i, j): the robot in task j.
    Other,
    /// The average of the two robots' estimates.
    Mean,
}

/// What a busy robot does (MODEL.md §14.1): it neither initiates nor accepts
/// a switch either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BusyMotion {
    /// It keeps moving as an active robot does (the well-mixed arena of the
    /// macro counterpart).
    #[default]
    Move,
    /// It stands still where it switched until released.
    Stop,
}

/// `[micro] communication` (MODEL.md §14.3): each step, after the sensing
/// update, `rounds` times, every robot replaces its estimate by the mean of
/// the estimates of the robots within `radius` (itself included).
#[derive(Debug, Clone, Copy, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CommunicationSpec {
    /// The communication radius.
    pub radius: f64,
    /// Averaging rounds per step (default 1; 0: no communication).
    pub rounds: Option<u32>,
}

/// The `[micro]` table of a spec file (MODEL.md §7). Every field is optional;
/// the defaults are those of §7.
#[derive(Debug, Clone, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct MicroSpec {
    /// Arena width (default 18).
    pub lx: Option<f64>,
    /// Arena height (default 18).
    pub ly: Option<f64>,
    /// Robot speed v (default 1).
    pub speed: Option<f64>,
    /// Time step (default 0.01); it must divide the output spacing.
    pub dt: Option<f64>,
    /// Wall rule.
    pub walls: Walls,
    /// Rotational diffusion `D_theta` (default 0: ballistic).
    pub rotational_noise: Option<f64>,
    /// The motion model (default: `ballistic`, or `crw` with
    /// `rotational_noise > 0`).
    pub motion: Option<Motion>,
    /// `motion = "levy"`: the tail exponent alpha (default 1.5).
    pub levy_exponent: Option<f64>,
    /// `motion = "levy"`: the shortest run l_min (default 1).
    pub levy_min_run: Option<f64>,
    /// `motion = "waypoint"`: the pause at each waypoint (simulation time,
    /// default 1).
    pub waypoint_pause: Option<f64>,
    /// Collision avoidance (default none).
    pub collisions: Collisions,
    /// The body radius rho of `collisions` (required with them).
    pub body_radius: Option<f64>,
    /// Interaction rule.
    pub interaction: Interaction,
    /// `lambda_D` of the `doi` rule (default 1).
    pub doi_rate: Option<f64>,
    /// Calibration.
    pub calibration: Calibration,
    /// Settings of `calibration = "self_consistent"`.
    pub self_consistent: Option<SelfConsistentSpec>,
    /// Settings of `calibration = "simulated"`.
    pub simulated: Option<SimulatedSpec>,
    /// Whether the trials are watched for their realised rates
    /// (interactions.parquet and the well-mixedness diagnostic; default
    /// true).
    pub interactions: Option<bool>,
    /// Trials of the pairwise SSA run beside the cell for the summary's
    /// `ssa_peer_*` columns (read by the sweep layer; 0 or absent: none).
    pub ssa_peer: Option<u64>,
    /// `v_ij` of the paper calibration.
    pub paper_speed: PaperSpeed,
    /// Population estimation.
    pub estimation: Estimation,
    /// Sensing radius R (required for `local`).
    pub sensing_radius: Option<f64>,
    /// Leave the robot itself out of its neighbourhood (default false).
    pub exclude_self: Option<bool>,
    /// Whose estimate sets a channel.
    pub estimator: Estimator,
    /// Radius cap (default `min(r_peak, min(Lx, Ly) / 2)`, and `<= R` under
    /// local estimation).
    pub radius_cap: Option<f64>,
    /// Time-scale factor s of the micro cell (reference time `t = s tau`).
    /// Read by the plan layer, which passes s to [`Micro::new`](super::Micro::new).
    pub time_scale: Option<f64>,
    /// Extinction floor of the micro cell (default `reject`). Read by the
    /// plan layer, which passes it to [`Micro::new`](super::Micro::new).
    pub floor: Option<Floor>,
    /// Dwell times after a switch (MODEL.md §14.1; absent or mean 0: none).
    pub dwell: Option<crate::engine::dwell::DwellSpec>,
    /// What a busy robot does (default `move`).
    pub busy_motion: BusyMotion,
    /// Local estimation with memory (MODEL.md §14.3): the time constant of
    /// the exponential forgetting, simulation time (absent or 0: none).
    pub memory: Option<f64>,
    /// Local estimation with communication (MODEL.md §14.3).
    pub communication: Option<CommunicationSpec>,
}

/// A positive, finite optional value with a default.
pub(super) fn positive(v: Option<f64>, default: f64, topic: &str) -> Result<f64> {
    let x = v.unwrap_or(default);
    if !(x.is_finite() && x > 0.0) {
        return Err(Error::invalid(
            topic,
            format!("must be positive and finite, got {x}"),
        ));
    }
    Ok(x)
}
