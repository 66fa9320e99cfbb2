//! Calibration by simulation (`calibration = "simulated"`, MODEL.md §14.2):
//! the per-pair encounter rate against the radius, measured once per cell
//! in a simulation of its arena (its N, motion, walls, speed and step)
//! without switching, then inverted like the analytic curve of §7.3.
//!
//! After a burn-in the robots move for a measured time T; every step, every
//! pair within the radius cap is tested, and a pair whose distance went
//! from `d_prev` to `d_now < d_prev` crossed every radius `r` of the table
//! with `d_now < r <= d_prev` (the `crossing` rule's first contact). At each
//! radius `kappa(r) = crossings / (N (N - 1) / 2 T)`, with the Poisson SE
//! `sqrt(crossings) / (N (N - 1) / 2 T)`. The table is made non-decreasing
//! by pooling adjacent violators (weights 1 / SE^2), interpolated linearly
//! from `kappa(0) = 0` and tabulated like the analytic curve. For ballistic
//! robots with specular walls it reproduces `(vbar / pi) F'(r)`
//! (tests/simulated.rs).
//!
//! The measurement is seeded from the master seed and the cell, apart from
//! the trials; it has no wall-clock limit, so its table does not depend on
//! the machine. Busy robots (dwell times) and switching play no part: it
//! measures the motion only. `interaction = "doi"` is rejected (its rate is
//! not a crossing rate).

use super::calibration::RateCurve;
use super::observer::NoObserver;
use super::scratch::MicroScratch;
use super::spec::{Interaction, MicroSpec};
use super::Micro;
use crate::error::{Error, Result};
use crate::rng::trial_rng;

/// Most radii in a table.
const MAX_RADII: u32 = 1024;
/// Most steps of one measurement (burn-in and measured time).
const MAX_STEPS: f64 = 1e9;
/// The default measured time gives this many expected crossings at an
/// eighth of the radius cap.
const DEFAULT_CROSSINGS: f64 = 10_000.0;

/// The checked settings of `calibration = "simulated"`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimulatedCfg {
    /// Measured simulation time (`None`: the default of the cell).
    pub time: Option<f64>,
    /// Burn-in simulation time (`None`: two crossings of the arena).
    pub burn_in: Option<f64>,
    /// Radii of the table.
    pub radii: u32,
}

impl SimulatedCfg {
    /// The settings of `spec` (`[micro] simulated`).
    ///
    /// # Errors
    /// `interaction = "doi"`, or a setting out of range; the error names it.
    pub(super) fn of(spec: &MicroSpec) -> Result<SimulatedCfg> {
        if spec.interaction == Interaction::Doi {
            return Err(Error::invalid(
                "micro.calibration",
                "\"simulated\" measures first-contact crossings: it needs interaction = \"crossing\" or \"proximity\"",
            ));
        }
        let s = spec.simulated.unwrap_or_default();
        let pos = |key: &str, v: Option<f64>, zero_ok: bool| -> Result<Option<f64>> {
            match v {
                Some(x) if !(x.is_finite() && (x > 0.0 || (zero_ok && x == 0.0))) => {
                    Err(Error::invalid(
                        format!("micro.simulated.{key}"),
                        format!(
                            "must be {} and finite, got {x}",
                            if zero_ok { ">= 0" } else { "positive" }
                        ),
                    ))
                }
                v => Ok(v),
            }
        };
        let radii = s.radii.unwrap_or(32);
        if !(4..=MAX_RADII).contains(&radii) {
            return Err(Error::invalid(
                "micro.simulated.radii",
                format!("must be 4 to {MAX_RADII}, got {radii}"),
            ));
        }
        Ok(SimulatedCfg {
            time: pos("time", s.time, false)?,
            burn_in: pos("burn_in", s.burn_in, true)?,
            radii,
        })
    }
}

/// What a measurement found: the manifest's note.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedReport {
    /// The table's radii.
    pub radii: Vec<f64>,
    /// Crossings counted at each radius.
    pub crossings: Vec<u64>,
    /// The measured per-pair rate at each radius (before pooling).
    pub kappa: Vec<f64>,
    /// Its Poisson SE.
    pub se: Vec<f64>,
    /// The rate after pooling adjacent violators (what is inverted).
    pub smoothed: Vec<f64>,
    /// Measured simulation time and burn-in.
    pub time: f64,
    pub burn_in: f64,
    /// Pairs of robots, N (N - 1) / 2.
    pub pairs: f64,
}

impl SimulatedReport {
    /// The manifest's note: the settings and the table.
    pub fn note(&self) -> String {
        let rows: Vec<String> = self
            .radii
            .iter()
            .zip(&self.kappa)
            .zip(&self.se)
            .zip(&self.crossings)
            .map(|(((r, k), se), c)| format!("r {r:.4}: {k:.6e} ± {se:.1e} ({c})"))
            .collect();
        format!(
            "micro: calibration = simulated: {} pairs over {} simulation time units after a burn-in of {}; per-pair crossing rate ± SE (crossings): {}",
            self.pairs,
            self.time,
            self.burn_in,
            rows.join("; ")
        )
    }
}

impl Micro {
    /// The settings of `calibration = "simulated"`, if the cell asks for it
    /// (run it with [`Micro::calibrate_by_simulation`]).
    pub fn simulated(&self) -> Option<SimulatedCfg> {
        self.simulated
    }

    /// Measure this cell's encounter rate (see the module docs) from the
    /// generator of `seed` and invert it from now on.
    ///
    /// # Errors
    /// A measurement longer than 10^9 steps, or one without any crossing
    /// (raise `micro.simulated.time`).
    pub fn calibrate_by_simulation(&mut self, seed: u64) -> Result<SimulatedReport> {
        let cfg = self.simulated.unwrap_or(SimulatedCfg {
            time: None,
            burn_in: None,
            radii: 32,
        });
        let n = self.n_total;
        let nf = n as f64;
        let pairs = 0.5 * nf * (nf - 1.0);
        let k = cfg.radii as usize;
        let h = self.r_cap / k as f64;
        let burn_in = cfg.burn_in.unwrap_or(2.0 * self.lx.max(self.ly) / self.v);
        let time = cfg.time.unwrap_or_else(|| {
            let rate = self.curve.rate(self.r_cap / 8.0).max(f64::MIN_POSITIVE);
            DEFAULT_CROSSINGS / (pairs.max(1.0) * rate)
        });
        let (n_burn, n_cal) = ((burn_in / self.dt).ceil(), (time / self.dt).ceil());
        if !(n_burn + n_cal <= MAX_STEPS) {
            return Err(Error::invalid(
                "micro.simulated.time",
                format!(
                    "{} steps of dt = {}: at most 10^9 (shorten time or burn_in)",
                    n_burn + n_cal,
                    self.dt
                ),
            ));
        }
        let time = n_cal * self.dt;
        // The motion only: no busy robots, no estimates.
        let mut probe = self.clone();
        probe.dwell = None;
        let mut rng = trial_rng(seed);
        let mut sc = MicroScratch::default();
        probe.start_robots(true, &mut rng, &mut sc);
        let rmax2 = self.r_cap * self.r_cap;
        // Differences: crossings of radii k0..k1 add 1 at k0, -1 at k1.
        let mut diff = vec![0i64; k + 1];
        for step in 1..=(n_burn + n_cal) as u64 {
            probe.move_scatter::<NoObserver>(step, &mut rng, &mut sc);
            probe.collide(&mut sc);
            if step as f64 <= n_burn {
                continue;
            }
            let (pos, vel, prev) = (&sc.pos, &sc.vel, &sc.prev);
            probe.pairs_within(&sc, rmax2, |a, b, d2| {
                if !(d2 < rmax2) {
                    return;
                }
                let (pa, pb) = (
                    probe.prev_of(a, pos, vel, prev),
                    probe.prev_of(b, pos, vel, prev),
                );
                let (ex, ey) = (pb[0] - pa[0], pb[1] - pa[1]);
                let dp = (ex * ex + ey * ey).sqrt();
                let dn = d2.sqrt();
                if !(dp > dn) {
                    return;
                }
                // Radii r_j = (j + 1) h with dn < r_j <= dp.
                let lo = (dn / h).floor() as usize;
                let hi = ((dp / h).floor() as usize).min(k);
                if lo < hi {
                    diff[lo] += 1;
                    diff[hi] -= 1;
                }
            });
        }
        let mut crossings = Vec::with_capacity(k);
        let mut acc = 0i64;
        for d in &diff[..k] {
            acc += d;
            crossings.push(acc.max(0) as u64);
        }
        // Bodies keep pairs apart: no crossing below two body radii, where
        // the curve stays (almost) 0.
        if crossings[k - 1] == 0 {
            return Err(Error::invalid(
                "micro.simulated.time",
                format!(
                    "no crossing at any radius up to {:.4} in {time} simulation time units: measure longer",
                    self.r_cap
                ),
            ));
        }
        let scale = 1.0 / (pairs * time);
        let kappa: Vec<f64> = crossings.iter().map(|&c| c as f64 * scale).collect();
        let se: Vec<f64> = crossings
            .iter()
            .map(|&c| (c as f64).sqrt() * scale)
            .collect();
        let smoothed = pool_adjacent(&kappa, &se);
        let radii: Vec<f64> = (1..=k).map(|j| j as f64 * h).collect();
        // Strictly increasing for the inversion: a slope far below the SE
        // through any pooled (flat) stretch.
        let top = smoothed[k - 1];
        let table: Vec<f64> = smoothed
            .iter()
            .enumerate()
            .map(|(j, &v)| v + 1e-9 * top * (j + 1) as f64 / k as f64)
            .collect();
        // Linear between the nodes (0, 0) and ((j + 1) h, table[j]).
        let interp = |r: f64| {
            let u = r / h;
            let j = (u.floor() as usize).min(k - 1);
            let left = if j == 0 { 0.0 } else { table[j - 1] };
            left + (u - j as f64) * (table[j] - left)
        };
        self.curve = RateCurve::new(interp, self.r_cap, "micro.simulated")?;
        // The notes of the measured curve (radii, kappa_cap).
        let mut fresh = self.clone();
        fresh.notes = self.base_notes.clone();
        self.notes = fresh.build_notes();
        let report = SimulatedReport {
            radii,
            crossings,
            kappa,
            se,
            smoothed,
            time,
            burn_in: n_burn * self.dt,
            pairs,
        };
        self.notes.push(report.note());
        Ok(report)
    }
}

/// The non-decreasing sequence nearest to `y` in weighted least squares
/// (weights `1 / se^2`; pool adjacent violators).
fn pool_adjacent(y: &[f64], se: &[f64]) -> Vec<f64> {
    // Blocks of (mean, weight, length).
    let mut blocks: Vec<(f64, f64, usize)> = Vec::with_capacity(y.len());
    for (&v, &s) in y.iter().zip(se) {
        let w = if s > 0.0 { 1.0 / (s * s) } else { 1.0 };
        blocks.push((v, w, 1));
        while blocks.len() >= 2 {
            let (m2, w2, l2) = blocks[blocks.len() - 1];
            let (m1, w1, l1) = blocks[blocks.len() - 2];
            if m1 <= m2 {
                break;
            }
            blocks.pop();
            let last = blocks.len() - 1;
            blocks[last] = ((m1 * w1 + m2 * w2) / (w1 + w2), w1 + w2, l1 + l2);
        }
    }
    blocks
        .into_iter()
        .flat_map(|(m, _, l)| std::iter::repeat_n(m, l))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pooling_gives_the_nearest_non_decreasing_sequence() {
        let se = [1.0; 5];
        assert_eq!(
            pool_adjacent(&[1.0, 3.0, 2.0, 4.0, 5.0], &se),
            [1.0, 2.5, 2.5, 4.0, 5.0]
        );
        assert_eq!(
            pool_adjacent(&[3.0, 2.0, 1.0, 4.0, 4.0], &se),
            [2.0, 2.0, 2.0, 4.0, 4.0]
        );
        // Weights: the precise value moves less.
        let p = pool_adjacent(&[2.0, 1.0], &[0.1, 1.0]);
        assert!((p[0] - (2.0 * 100.0 + 1.0) / 101.0).abs() < 1e-12 && p[0] == p[1]);
        let up = [0.0, 1.0, 2.0, 3.0];
        assert_eq!(pool_adjacent(&up, &[1.0; 4]), up);
    }
}
