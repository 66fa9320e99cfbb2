//! Aggregation over replicates: running moments, quantiles, and intervals.

use statrs::distribution::{ContinuousCDF, StudentsT};

/// Running mean and variance (Welford 1962), skipping non-finite values.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Moments {
    /// Count of finite values.
    pub n: u64,
    mean: f64,
    m2: f64,
}

impl Moments {
    /// Add a value (non-finite values are ignored).
    pub fn push(&mut self, x: f64) {
        if !x.is_finite() {
            return;
        }
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
    }
    /// Mean (NaN when empty).
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.mean
        }
    }
    /// Sample standard deviation (NaN for n < 2).
    pub fn sd(&self) -> f64 {
        if self.n < 2 {
            f64::NAN
        } else {
            (self.m2 / (self.n - 1) as f64).sqrt()
        }
    }
    /// Standard error of the mean.
    pub fn se(&self) -> f64 {
        self.sd() / (self.n as f64).sqrt()
    }
    /// Two-sided 95% Student-t interval for the mean ([`t95_half_width`]).
    pub fn ci95(&self) -> (f64, f64) {
        if self.n < 2 {
            return (f64::NAN, f64::NAN);
        }
        let h = t95_half_width(self.sd(), self.n);
        (self.mean - h, self.mean + h)
    }
}

/// The half-width of the two-sided 95% interval for a mean, the one rule of
/// the summary table and the plots: Student's t with `n - 1` degrees of
/// freedom times the standard error, `t(0.975, n - 1) sd / sqrt(n)` (NaN for
/// `n < 2`).
pub fn t95_half_width(sd: f64, n: u64) -> f64 {
    if n < 2 {
        return f64::NAN;
    }
    t_quantile(0.975, (n - 1) as f64) * (sd / (n as f64).sqrt())
}

/// Quantile of Student's t with `df` degrees of freedom.
pub fn t_quantile(p: f64, df: f64) -> f64 {
    match StudentsT::new(0.0, 1.0, df) {
        Ok(t) => t.inverse_cdf(p),
        Err(_) => f64::NAN,
    }
}

/// Wilson score 95% interval for `k` successes in `n` trials.
pub fn wilson95(k: u64, n: u64) -> (f64, f64) {
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    let z = 1.959_963_984_540_054_f64;
    let nf = n as f64;
    let p = k as f64 / nf;
    let den = 1.0 + z * z / nf;
    let centre = (p + z * z / (2.0 * nf)) / den;
    let half = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / den;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Linear-interpolation quantile (type 7) of sorted finite data.
pub fn quantile_sorted(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let h = (sorted.len() - 1) as f64 * p;
    let lo = h.floor() as usize;
    let hi = h.ceil() as usize;
    sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_match_two_pass() {
        let xs = [1.0, 2.0, 4.0, 8.0, f64::NAN, 16.0];
        let mut m = Moments::default();
        xs.iter().for_each(|&x| m.push(x));
        let v: Vec<f64> = xs.iter().cloned().filter(|x| x.is_finite()).collect();
        let mean = v.iter().sum::<f64>() / 5.0;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 4.0;
        assert_eq!(m.n, 5);
        assert!((m.mean() - mean).abs() < 1e-12);
        assert!((m.sd() - var.sqrt()).abs() < 1e-12);
        let (lo, hi) = m.ci95();
        // t_{0.975, 4} = 2.776445
        assert!((hi - mean - 2.776445 * var.sqrt() / 5f64.sqrt()).abs() < 1e-5);
        assert!(lo < mean);
    }

    #[test]
    fn wilson_known_values() {
        // 0 of 10: upper bound 0.2775 (standard table value).
        let (lo, hi) = wilson95(0, 10);
        assert_eq!(lo, 0.0);
        assert!((hi - 0.2775).abs() < 1e-4, "{hi}");
        let (lo, hi) = wilson95(5, 10);
        assert!((lo - 0.2366).abs() < 1e-4 && (hi - 0.7634).abs() < 1e-4);
    }

    #[test]
    fn quantiles() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile_sorted(&v, 0.5), 2.5);
        assert_eq!(quantile_sorted(&v, 0.0), 1.0);
        assert_eq!(quantile_sorted(&v, 1.0), 4.0);
    }
}
