//! Task dwell (service) times (MODEL.md §14.1): after a switch a robot is
//! busy with its new task for a time D; while busy it neither initiates nor
//! accepts an interaction switch and does not explore, but it counts in its
//! task's n_i. The `dwell` table of `[micro]` and `[ssa]`, its laws and
//! their draws.
//!
//! `mean` is in reference time units, the clock of K and `t_end` (a robot
//! of a cell with time scale s is busy for `D / s` simulation time units),
//! so that the macro release rate per busy robot is `s / d` (§14.1).

use crate::error::{Error, Result};
use crate::rng::{exp1, open01, unit01};
use serde::Deserialize;
use std::f64::consts::PI;

/// The law of D.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DwellDist {
    /// Exponential with mean d (the law the macro counterpart has).
    Exponential,
    /// Exactly d.
    Fixed,
    /// Lognormal with mean d and coefficient of variation `cv`.
    Lognormal,
}

/// The largest lognormal `cv` (sigma = 3.7, a tail heavier than any
/// service time of a robot needs).
pub const MAX_CV: f64 = 1e3;

/// `dwell = { dist = ..., mean = ..., cv = ... }` of a spec.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DwellSpec {
    /// The law.
    pub dist: DwellDist,
    /// Mean dwell d (reference time units; 0: no dwell).
    pub mean: f64,
    /// Coefficient of variation (lognormal only, required there).
    pub cv: Option<f64>,
}

/// A checked dwell law, ready to draw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dwell {
    dist: DwellDist,
    mean: f64,
    /// Lognormal: the log's mean and standard deviation.
    mu: f64,
    sigma: f64,
}

impl Dwell {
    /// Check `spec` (`topic` names its table, e.g. "micro.dwell"). A mean of
    /// 0 is no dwell: `None`.
    ///
    /// # Errors
    /// A mean that is negative or not finite; `cv` where the law has none,
    /// or a lognormal without a positive, finite `cv`.
    pub fn new(spec: &DwellSpec, topic: &str) -> Result<Option<Dwell>> {
        let d = spec.mean;
        if !(d.is_finite() && d >= 0.0) {
            return Err(Error::invalid(
                format!("{topic}.mean"),
                format!("must be finite and >= 0 (reference time units), got {d}"),
            ));
        }
        let (mut mu, mut sigma) = (0.0, 0.0);
        match (spec.dist, spec.cv) {
            (DwellDist::Lognormal, Some(cv)) if cv > MAX_CV => {
                // Above about 1e154 cv^2 overflowed and every draw was NaN:
                // no dwell at all, without a word.
                return Err(Error::invalid(
                    format!("{topic}.cv"),
                    format!("must be at most {MAX_CV}, got {cv}"),
                ));
            }
            (DwellDist::Lognormal, Some(cv)) if cv.is_finite() && cv > 0.0 => {
                let s2 = cv.mul_add(cv, 1.0).ln();
                sigma = s2.sqrt();
                mu = d.ln() - 0.5 * s2;
            }
            (DwellDist::Lognormal, cv) => {
                return Err(Error::invalid(
                    format!("{topic}.cv"),
                    format!(
                        "dist = \"lognormal\" needs a positive, finite cv, got {}",
                        cv.map_or("none".into(), |c| c.to_string())
                    ),
                ))
            }
            (dist, Some(_)) => {
                return Err(Error::invalid(
                    format!("{topic}.cv"),
                    format!(
                        "cv applies to dist = \"lognormal\" only (\"{}\" has none)",
                        dist.name()
                    ),
                ))
            }
            _ => {}
        }
        Ok((d > 0.0).then_some(Dwell {
            dist: spec.dist,
            mean: d,
            mu,
            sigma,
        }))
    }

    /// The law.
    pub fn dist(&self) -> DwellDist {
        self.dist
    }

    /// The mean d (reference time units).
    pub fn mean(&self) -> f64 {
        self.mean
    }

    /// One dwell time (reference time units). `fixed` draws nothing;
    /// `exponential` one variate; `lognormal` two uniforms (Box-Muller).
    #[inline]
    pub fn draw<R: rand::RngCore>(&self, rng: &mut R) -> f64 {
        match self.dist {
            DwellDist::Fixed => self.mean,
            DwellDist::Exponential => self.mean * exp1(rng),
            DwellDist::Lognormal => {
                let (u1, u2) = (open01(rng), unit01(rng));
                let z = (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos();
                (self.mu + self.sigma * z).exp()
            }
        }
    }
}

impl DwellDist {
    /// The name used in specs.
    pub fn name(self) -> &'static str {
        match self {
            DwellDist::Exponential => "exponential",
            DwellDist::Fixed => "fixed",
            DwellDist::Lognormal => "lognormal",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::trial_rng;

    /// Each law's draws have the mean d (and the lognormal's the cv) within
    /// 5 standard errors, and the checks name the field.
    #[test]
    fn draws_have_the_laws_moments() {
        let n = 200_000;
        for (dist, cv, want_cv) in [
            (DwellDist::Exponential, None, 1.0),
            (DwellDist::Fixed, None, 0.0),
            (DwellDist::Lognormal, Some(0.5), 0.5),
            (DwellDist::Lognormal, Some(2.0), 2.0),
        ] {
            let spec = DwellSpec {
                dist,
                mean: 3.0,
                cv,
            };
            let d = Dwell::new(&spec, "micro.dwell").unwrap().unwrap();
            let mut rng = trial_rng(7);
            let xs: Vec<f64> = (0..n).map(|_| d.draw(&mut rng)).collect();
            let mean = xs.iter().sum::<f64>() / n as f64;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            let se = (3.0 * want_cv) / (n as f64).sqrt();
            assert!(
                (mean - 3.0).abs() <= 5.0 * se.max(1e-12),
                "{dist:?}: mean {mean}, expected 3 (SE {se})"
            );
            if dist != DwellDist::Lognormal || want_cv < 1.0 {
                // The sample cv of a heavy lognormal converges too slowly.
                let got = var.sqrt() / mean;
                assert!(
                    (got - want_cv).abs() < 0.02,
                    "{dist:?}: cv {got}, expected {want_cv}"
                );
            }
        }
        let bad = |dist, mean, cv| {
            Dwell::new(&DwellSpec { dist, mean, cv }, "ssa.dwell")
                .unwrap_err()
                .to_string()
        };
        assert!(bad(DwellDist::Fixed, -1.0, None).contains("ssa.dwell.mean"));
        assert!(bad(DwellDist::Lognormal, 1.0, None).contains("ssa.dwell.cv"));
        assert!(bad(DwellDist::Lognormal, 1.0, Some(1e200)).contains("at most 1000"));
        assert!(bad(DwellDist::Exponential, 1.0, Some(1.0)).contains("ssa.dwell.cv"));
        let zero = DwellSpec {
            dist: DwellDist::Exponential,
            mean: 0.0,
            cv: None,
        };
        assert_eq!(Dwell::new(&zero, "micro.dwell").unwrap(), None);
    }
}
