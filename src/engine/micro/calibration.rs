//! Calibration of the point-robot engine (MODEL.md §7.3): from a target
//! per-pair rate to an interaction radius, with the walls of the arena taken
//! into account.
//!
//! Why it exists: the radius of every controlled task pair changes every time
//! step, so the inversion rate -> radius must be cheap. [`RateCurve`]
//! tabulates the monotone rate curve once (per cell) and inverts it in O(1)
//! per query.
//!
//! What it must not do: allocate or integrate anything per query; know about
//! robots, tasks or the controller.
//!
//! Closed forms (ballistic robots at speed v, independent uniform headings,
//! positions uniform in the `a x b` rectangle, which specular walls keep
//! stationary):
//! * `F(r) = [pi r^2 a b - (4/3) r^3 (a + b) + r^4 / 2] / (a^2 b^2)` is the
//!   probability that two independent uniform points lie within `r`
//!   (r <= min(a, b)); `F'(r)` is its density in the distance.
//! * The relative velocity is isotropic with mean speed `vbar = 4 v / pi`, and
//!   its mean inward normal component on a circle is `vbar / pi`, so the rate
//!   at which one pair enters distance `r` (the `crossing` rule) is
//!   `kappa(r) = (vbar / pi) F'(r)`; away from the walls `2 r vbar / A`.
//! * `F'` increases up to `r_peak`, the smaller root of
//!   `6 r^2 - 8 (a + b) r + 2 pi a b = 0` (0.4786 L for a square), where the
//!   rate reaches `kappa_max` (0.5649 v / L).
//! * `doi` (fire with rate `lambda` while within `r`): the rate per pair is
//!   `kappa(r) = 2 r E_w[w g(lambda r / w)] F(r) / (pi r^2)`, with the relative
//!   speed `w = 2 v |sin(phi / 2)|`, `phi ~ U(0, 2 pi)` and
//!   `g(c) = 1/2 int_{-1}^{1} (1 - exp(-2 c sqrt(1 - s^2))) ds`; it is
//!   `lambda F(r)` in the reaction-limited limit and the free-space
//!   encounter flux `2 r vbar F(r) / (pi r^2)` in the diffusion-limited one.
//!   MODEL.md §7.3 names the shortcut `lambda F(r)` for `lambda r / vbar <=
//!   0.1`; this module uses the general formula at every radius instead. The
//!   slow pairs (`w -> 0`) are diffusion-limited at any lambda, so the
//!   shortcut is only the limit: at `lambda r / vbar = 0.1` it exceeds the
//!   general formula by 15% (0.87 of it), and switching formulas there would
//!   make `kappa(r)` jump and lose its inverse. On reactive pairs the
//!   measured rate matches the general formula within 3% (tests/micro.rs,
//!   `calibration_doi_rate_matches_target`).

use crate::error::{Error, Result};
use std::f64::consts::PI;

/// `F(r)`: the probability that two independent uniform points of the
/// `a x b` rectangle are within distance `r` (MODEL.md §7.3). The polynomial
/// holds for `0 <= r <= min(a, b)`; `r` is clamped to that interval.
pub fn f_pair(r: f64, a: f64, b: f64) -> f64 {
    let r = r.clamp(0.0, a.min(b));
    (PI * r * r * a * b - 4.0 / 3.0 * r * r * r * (a + b) + 0.5 * r.powi(4)) / (a * a * b * b)
}

/// `F'(r)`, the density of the distance of two independent uniform points
/// (`0 <= r <= min(a, b)`; clamped).
pub fn f_prime(r: f64, a: f64, b: f64) -> f64 {
    let r = r.clamp(0.0, a.min(b));
    (2.0 * PI * r * a * b - 4.0 * r * r * (a + b) + 2.0 * r * r * r) / (a * a * b * b)
}

/// `r_peak`: where `F'` (and so the crossing rate) is largest, the smaller
/// root of `F''(r) = 0`. `0.4786 L` for an `L x L` square.
pub fn r_peak(a: f64, b: f64) -> f64 {
    let p = 8.0 * (a + b);
    let disc = (p * p - 48.0 * PI * a * b).max(0.0);
    // Smaller root of 6 r^2 - p r + 2 pi a b, in the cancellation-free form.
    4.0 * PI * a * b / (p + disc.sqrt())
}

/// The mean relative speed of two robots at speed `v` with independent
/// uniform headings, `4 v / pi`.
pub fn mean_relative_speed(v: f64) -> f64 {
    4.0 * v / PI
}

/// The `crossing` rate of one pair at radius `r`: `(vbar / pi) F'(r)`, per
/// unit of simulation time.
pub fn crossing_rate(r: f64, a: f64, b: f64, v: f64) -> f64 {
    mean_relative_speed(v) / PI * f_prime(r, a, b)
}

/// The largest crossing rate the arena allows, at `r_peak` (`0.5649 v / L`
/// for a square; 0.03139 for L = 18, v = 1).
pub fn kappa_max(a: f64, b: f64, v: f64) -> f64 {
    crossing_rate(r_peak(a, b), a, b, v)
}

/// The expected number of other robots within `R` of a robot, `(N - 1) F(R)`
/// (MODEL.md §7.4): 9.60 for N = 52, R = 5 and 28.6 for R = 10 in 18 x 18.
pub fn expected_neighbours(n: usize, r: f64, a: f64, b: f64) -> f64 {
    (n.saturating_sub(1)) as f64 * f_pair(r, a, b)
}

/// `g(c) = int_0^{pi/2} (1 - exp(-2 c cos t)) cos t dt`, which equals
/// `1/2 int_{-1}^{1} (1 - exp(-2 c sqrt(1 - s^2))) ds` (substitute
/// `s = sin t`); midpoint rule on the smooth integrand.
fn g_doi(c: f64) -> f64 {
    const K: usize = 48;
    let h = 0.5 * PI / K as f64;
    let mut acc = 0.0;
    for k in 0..K {
        let ct = ((k as f64 + 0.5) * h).cos();
        acc += -(-2.0 * c * ct).exp_m1() * ct;
    }
    acc * h
}

/// The `doi` rate of one pair at radius `r` with reaction rate `lambda`
/// (MODEL.md §7.3): `2 r E_w[w g(lambda r / w)] F(r) / (pi r^2)`.
/// `E_w` is a midpoint rule over `phi` in `(0, pi)` (the law of `w` is
/// symmetric in `phi -> 2 pi - phi`).
pub fn doi_rate(r: f64, a: f64, b: f64, v: f64, lambda: f64) -> f64 {
    if !(r > 0.0) {
        return 0.0;
    }
    const K: usize = 96;
    let h = PI / K as f64;
    let mut acc = 0.0;
    for k in 0..K {
        let w = 2.0 * v * (0.5 * (k as f64 + 0.5) * h).sin();
        acc += w * g_doi(lambda * r / w);
    }
    let ew = acc / K as f64;
    2.0 * r * ew * f_pair(r, a, b) / (PI * r * r)
}

/// A monotone rate curve `kappa(r)` tabulated on `[0, r_cap]`, with an O(1)
/// inverse (MODEL.md §7.3, "tabulate or cache the inversion").
///
/// The forward curve is piecewise linear between `NODES + 1` equally spaced
/// nodes; the inverse finds the node interval through a guide table on a
/// uniform grid of rates and interpolates linearly, so it is the exact
/// inverse of the piecewise-linear curve. Against the closed-form crossing
/// rate in 18 x 18 the round trip is exact to 1e-5 in r below
/// `0.9 r_peak` and to `2 r_cap / NODES` next to the peak, where the curve is
/// flat.
#[derive(Debug, Clone)]
pub struct RateCurve {
    /// Node spacing in r.
    h: f64,
    /// `kappa` at the nodes, non-decreasing, `kappa[0] = 0`.
    kappa: Vec<f64>,
    /// `guide[g]`: the last node with `kappa <= g * dk`.
    guide: Vec<u32>,
    /// `1 / dk`.
    inv_dk: f64,
    /// Lower bounds of the rate over squared distance (see
    /// [`RateCurve::rate_floor_sq`]), `FLOOR_BINS + 1` entries.
    floor_sq: Vec<f64>,
    /// `FLOOR_BINS / r_cap^2`.
    inv_w2: f64,
}

/// Bins of squared distance in [`RateCurve::rate_floor_sq`]'s table (8 KiB).
const FLOOR_BINS: usize = 1024;

impl RateCurve {
    /// Number of node intervals.
    pub const NODES: usize = 2048;

    /// Tabulate `f` on `[0, r_cap]`. The curve must start at 0 and increase;
    /// if it stops increasing before `r_cap`, it is cut at the last
    /// increasing node (see [`RateCurve::r_cap`]).
    ///
    /// # Errors
    /// A non-positive or non-finite `r_cap`, or a curve that is not finite,
    /// does not start at 0 or never increases (`topic` names the field).
    pub fn new(f: impl Fn(f64) -> f64, r_cap: f64, topic: &str) -> Result<RateCurve> {
        if !(r_cap.is_finite() && r_cap > 0.0) {
            return Err(Error::invalid(
                topic,
                format!("the radius cap must be positive and finite, got {r_cap}"),
            ));
        }
        let n = Self::NODES;
        let h = r_cap / n as f64;
        let mut kappa = Vec::with_capacity(n + 1);
        kappa.push(0.0);
        for k in 1..=n {
            let v = f(k as f64 * h);
            if !v.is_finite() {
                return Err(Error::invalid(
                    topic,
                    format!("the rate curve is not finite at r = {}", k as f64 * h),
                ));
            }
            if v <= kappa[k - 1] {
                break;
            }
            kappa.push(v);
        }
        if kappa.len() < 2 {
            return Err(Error::invalid(topic, "the rate curve does not increase"));
        }
        let top = kappa[kappa.len() - 1];
        let g = Self::NODES;
        let dk = top / g as f64;
        let mut guide = Vec::with_capacity(g + 1);
        let mut node = 0usize;
        for q in 0..=g {
            let target = q as f64 * dk;
            while node + 1 < kappa.len() && kappa[node + 1] <= target {
                node += 1;
            }
            guide.push(node as u32);
        }
        let mut curve = RateCurve {
            h,
            kappa,
            guide,
            inv_dk: 1.0 / dk,
            floor_sq: Vec::new(),
            inv_w2: 0.0,
        };
        // Bin k of the squared distance holds the rate one bin lower (room
        // for the rounding of the bin's index), less a relative 1e-12 (far
        // above the few ulps by which the interpolated curve may fall
        // between two close radii).
        let rc = curve.r_cap();
        let w2 = rc * rc / FLOOR_BINS as f64;
        curve.inv_w2 = 1.0 / w2;
        curve.floor_sq = (0..=FLOOR_BINS)
            .map(|k| curve.rate((k.saturating_sub(1) as f64 * w2).sqrt()) * (1.0 - 1e-12))
            .collect();
        Ok(curve)
    }

    /// A lower bound of [`RateCurve::rate`] at `d2.sqrt()`, from a table over
    /// squared distance (no root, no division): a caller that rejects a pair
    /// when the rate exceeds some value can reject it when this does, and
    /// test the others exactly. 0 for a NaN.
    #[inline]
    pub fn rate_floor_sq(&self, d2: f64) -> f64 {
        let k = ((d2 * self.inv_w2) as usize).min(FLOOR_BINS);
        self.floor_sq[k]
    }

    /// The largest radius of the curve (the cap, or where the curve stopped
    /// increasing).
    pub fn r_cap(&self) -> f64 {
        (self.kappa.len() - 1) as f64 * self.h
    }

    /// The rate at the cap, the largest rate the curve can realise.
    pub fn kappa_cap(&self) -> f64 {
        self.kappa[self.kappa.len() - 1]
    }

    /// The tabulated (piecewise-linear) rate at radius `r` (clamped to
    /// `[0, r_cap]`).
    pub fn rate(&self, r: f64) -> f64 {
        let last = self.kappa.len() - 1;
        let u = (r / self.h).clamp(0.0, last as f64);
        let k = (u as usize).min(last.saturating_sub(1));
        let f = u - k as f64;
        self.kappa[k] + f * (self.kappa[k + 1] - self.kappa[k])
    }

    /// The radius whose rate is `kappa`: 0 for `kappa <= 0`, `r_cap` for
    /// `kappa >= kappa_cap` (the caller counts saturation), else the inverse
    /// of the piecewise-linear curve.
    #[inline]
    pub fn radius(&self, kappa: f64) -> f64 {
        let last = self.kappa.len() - 1;
        if !(kappa > 0.0) {
            return 0.0;
        }
        if kappa >= self.kappa[last] {
            return last as f64 * self.h;
        }
        let q = ((kappa * self.inv_dk) as usize).min(self.guide.len() - 2);
        // The answer's interval [lo, lo + 1] has lo in [guide[q], guide[q+1]].
        let mut lo = self.guide[q] as usize;
        let mut hi = (self.guide[q + 1] as usize + 1).min(last);
        // Invariant: kappa[lo] <= kappa < kappa[hi].
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.kappa[mid] <= kappa {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let (k0, k1) = (self.kappa[lo], self.kappa[lo + 1]);
        (lo as f64 + (kappa - k0) / (k1 - k0)) * self.h
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The table's floor never exceeds the rate at the root, for squared
    /// distances on and between its bins, beyond the cap and at 0, and it is
    /// within two bins of it (so that it rejects most pairs).
    #[test]
    fn the_rate_floor_is_below_the_rate_and_close_to_it() {
        let (l, v) = (18.0, 1.0);
        let rc = r_peak(l, l);
        let curve = RateCurve::new(|r| crossing_rate(r, l, l, v), rc, "test").expect("curve");
        let rc = curve.r_cap();
        let w2 = rc * rc / FLOOR_BINS as f64;
        let (mut within, mut close) = (0, 0);
        // Squared distances to a third beyond the cap, a third of a bin apart.
        for k in 0..=4 * FLOOR_BINS {
            for frac in [0.0, 1e-15, 0.3, 0.999_999_999, 1.0 - 1e-16] {
                let d2 = (k as f64 / 3.0 + frac) * w2;
                let (floor, rate) = (curve.rate_floor_sq(d2), curve.rate(d2.sqrt()));
                assert!(
                    floor <= rate,
                    "d2 {d2}: floor {floor} above the rate {rate}"
                );
                if d2 < rc * rc {
                    within += 1;
                    let lower = curve.rate((d2 - 2.0 * w2).max(0.0).sqrt());
                    close += usize::from(floor >= lower * (1.0 - 1e-9));
                }
            }
        }
        assert!(within > 10_000, "{within} squared distances within the cap");
        assert_eq!(close, within, "the floor is within two bins");
        assert_eq!(curve.rate_floor_sq(f64::NAN), 0.0);
        assert_eq!(curve.rate_floor_sq(0.0), 0.0);
    }

    #[test]
    fn closed_forms_of_the_square() {
        let l = 18.0;
        assert!(
            (r_peak(l, l) / l - 0.47859).abs() < 1e-4,
            "{}",
            r_peak(l, l) / l
        );
        assert!((kappa_max(l, l, 1.0) * l - 0.5649).abs() < 1e-4);
        assert!((kappa_max(l, l, 1.0) - 0.03139).abs() < 1e-5);
        // F(min(a, b)) for the square and F' = dF/dr.
        let (a, b) = (18.0, 11.0);
        for &r in &[0.1, 1.0, 3.0, 7.0, 10.0] {
            let e = 1e-6;
            let num = (f_pair(r + e, a, b) - f_pair(r - e, a, b)) / (2.0 * e);
            assert!((num - f_prime(r, a, b)).abs() < 1e-8);
        }
        let rp = r_peak(a, b);
        let d2 = |r: f64| f_prime(r + 1e-5, a, b) - f_prime(r - 1e-5, a, b);
        assert!(d2(rp).abs() < 1e-9);
    }

    #[test]
    fn curve_round_trip() {
        let (a, b, v) = (18.0, 18.0, 1.0);
        let rp = r_peak(a, b);
        let c = RateCurve::new(|r| crossing_rate(r, a, b, v), rp, "t").unwrap();
        assert!((c.kappa_cap() - kappa_max(a, b, v)).abs() < 1e-12);
        for k in 1..1000 {
            let r = rp * k as f64 / 1000.0;
            let back = c.radius(crossing_rate(r, a, b, v));
            let tol = if r < 0.9 * rp {
                1e-5
            } else {
                2.0 * rp / 2048.0
            };
            assert!((back - r).abs() < tol, "r = {r}, back = {back}");
        }
        assert_eq!(c.radius(0.0), 0.0);
        assert_eq!(c.radius(1.0), c.r_cap());
    }

    #[test]
    fn doi_limits() {
        let (a, b, v) = (18.0, 18.0, 1.0);
        // Reaction-limited: lambda F(r).
        let (lam, r) = (0.01, 0.5);
        let k = doi_rate(r, a, b, v, lam);
        assert!((k / (lam * f_pair(r, a, b)) - 1.0).abs() < 0.01);
        // Diffusion-limited: the crossing rate, within the O(1/lambda) lag.
        let (lam, r) = (1e4, 2.0);
        let k = doi_rate(r, a, b, v, lam);
        let c = 2.0 * r * mean_relative_speed(v) * f_pair(r, a, b) / (PI * r * r);
        assert!((k / c - 1.0).abs() < 0.01, "{k} {c}");
    }
}
