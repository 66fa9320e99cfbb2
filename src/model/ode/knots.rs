//! A reference given as knots `(t_k, Y*_k)` (MODEL.md §12.1): linear or step
//! interpolation between them, the first row before the first knot and the
//! last row after the last.
//!
//! Linear interpolation is evaluated so that it is monotone in `t` on each
//! segment and never leaves the segment's end values (the interpolant is
//! clamped to them): the bounds of any interval are then the values at its
//! ends and at the knots inside it, exactly, rounding included.

use super::BoundPieces;

/// Interpolation between knots.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interp {
    /// Straight lines between knots.
    Linear,
    /// The left knot's row until the next knot.
    Step,
}

/// Knots `(t_k, Y*_k)`: strictly increasing finite times, rows of M values.
#[derive(Debug, Clone)]
pub struct Knots {
    m: usize,
    t: Vec<f64>,
    y: Vec<f64>,
    interp: Interp,
}

impl Knots {
    /// Knots from strictly increasing finite times and `t.len()` rows of `m`
    /// values each.
    ///
    /// # Panics
    /// Empty, unsorted or mis-sized input: the reference loader checks all of
    /// these first and names the file, row and column.
    pub fn new(m: usize, t: Vec<f64>, y: Vec<f64>, interp: Interp) -> Knots {
        assert!(m > 0 && !t.is_empty() && y.len() == t.len() * m);
        assert!(t.iter().all(|v| v.is_finite()));
        assert!(t.windows(2).all(|w| w[0] < w[1]));
        Knots { m, t, y, interp }
    }

    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.m
    }
    /// Knot times.
    pub fn times(&self) -> &[f64] {
        &self.t
    }
    /// Row `k`.
    pub fn row(&self, k: usize) -> &[f64] {
        &self.y[k * self.m..(k + 1) * self.m]
    }
    /// The interpolation.
    pub fn interp(&self) -> Interp {
        self.interp
    }
    /// Last knot time.
    pub fn t_end(&self) -> f64 {
        self.t[self.t.len() - 1]
    }

    /// The largest slope `|Y*_{k+1,i} - Y*_{k,i}| / (t_{k+1} - t_k)` (for the
    /// step kind, the jump spread over its segment): the scale of Extrande's
    /// default look-ahead. 0 for a constant reference.
    pub fn slope_bound(&self) -> f64 {
        let m = self.m;
        let mut best = 0.0f64;
        for k in 0..self.t.len().saturating_sub(1) {
            let dt = self.t[k + 1] - self.t[k];
            for i in 0..m {
                let d = (self.y[(k + 1) * m + i] - self.y[k * m + i]).abs();
                best = best.max(d / dt);
            }
        }
        best
    }

    /// The segment holding `t`: the last knot at or before `t` (0 before the
    /// first), from the cursor `hint`, searching forward by galloping.
    #[inline]
    /// Move the cursor `hint` to the segment holding `t`, as a query at `t`
    /// would.
    pub(super) fn cursor(&self, t: f64, hint: &mut usize) {
        self.locate(t, hint);
    }

    fn locate(&self, t: f64, hint: &mut usize) -> usize {
        let s = &self.t;
        let n = s.len();
        let mut i = (*hint).min(n - 1);
        if !(s[i] <= t) {
            i = s.partition_point(|&v| v <= t).saturating_sub(1);
        } else {
            i = super::gallop(s, i, t);
        }
        *hint = i;
        i
    }

    /// `Y*_i(t)` on segment `k`.
    #[inline(always)]
    fn value(&self, k: usize, t: f64, i: usize) -> f64 {
        let m = self.m;
        let a = self.y[k * m + i];
        if self.interp == Interp::Step || k + 1 == self.t.len() || t <= self.t[k] {
            return a;
        }
        let b = self.y[(k + 1) * m + i];
        let w = ((t - self.t[k]) / (self.t[k + 1] - self.t[k])).clamp(0.0, 1.0);
        (a + w * (b - a)).clamp(a.min(b), a.max(b))
    }

    /// Y*(t) into `y`.
    #[inline]
    pub fn eval_hint(&self, t: f64, y: &mut [f64], hint: &mut usize) {
        let k = self.locate(t, hint);
        for (i, v) in y[..self.m].iter_mut().enumerate() {
            *v = self.value(k, t, i);
        }
    }

    /// `Y*_i(t)` alone, exactly as [`Knots::eval_hint`] computes it.
    #[inline]
    pub fn eval_one(&self, t: f64, i: usize, hint: &mut usize) -> f64 {
        let k = self.locate(t, hint);
        self.value(k, t, i)
    }

    /// Bounds over the closed interval `[ta, tb]`: the values at both ends
    /// and every knot row inside (exact: each segment is monotone).
    pub fn bounds(&self, ta: f64, tb: f64, lo: &mut [f64], hi: &mut [f64]) {
        let m = self.m;
        let mut h = 0;
        let (ka, kb) = (self.locate(ta, &mut h), self.locate(tb, &mut h));
        for i in 0..m {
            let (va, vb) = (self.value(ka, ta, i), self.value(kb, tb, i));
            lo[i] = va.min(vb);
            hi[i] = va.max(vb);
            for k in ka + 1..=kb {
                let v = self.y[k * m + i];
                lo[i] = lo[i].min(v);
                hi[i] = hi[i].max(v);
            }
        }
    }

    /// Piecewise-constant bounds, exact on half-open pieces `[a, b)`: before
    /// the first knot its row; a step segment its row; a linear segment split
    /// in 2^p equal parts until each part's bounds are at most `width` wide
    /// (or a part is shorter than `min_len`); after the last knot its row.
    pub fn bound_pieces(&self, width: f64, min_len: f64) -> BoundPieces {
        let m = self.m;
        let mut out = BoundPieces {
            ends: Vec::new(),
            lo: Vec::new(),
            hi: Vec::new(),
            exact: true,
        };
        let push = |out: &mut BoundPieces, end: f64, lo: &[f64], hi: &[f64]| {
            out.ends.push(end);
            out.lo.extend_from_slice(lo);
            out.hi.extend_from_slice(hi);
        };
        let n = self.t.len();
        let min_len = min_len.max((self.t[n - 1] - self.t[0]) / super::PIECES_PER_SPAN);
        if self.t[0] > 0.0 {
            push(&mut out, self.t[0], self.row(0), self.row(0));
        }
        let (mut lo, mut hi) = (vec![0.0; m], vec![0.0; m]);
        for k in 0..n - 1 {
            let (a, b) = (self.t[k], self.t[k + 1]);
            if self.interp == Interp::Step {
                push(&mut out, b, self.row(k), self.row(k));
                continue;
            }
            let mut parts = 1usize;
            loop {
                let len = (b - a) / parts as f64;
                let wide = (0..parts).any(|p| {
                    let (pa, pb) = part(a, b, p, parts);
                    self.bounds(pa, pb, &mut lo, &mut hi);
                    lo.iter().zip(&hi).any(|(l, h)| h - l > width)
                });
                if !wide || len <= min_len || parts >= 1 << 16 {
                    break;
                }
                parts *= 2;
            }
            for p in 0..parts {
                let (pa, pb) = part(a, b, p, parts);
                self.bounds(pa, pb, &mut lo, &mut hi);
                push(&mut out, pb, &lo, &hi);
            }
        }
        push(&mut out, f64::INFINITY, self.row(n - 1), self.row(n - 1));
        out
    }
}

/// Part `p` of `parts` equal parts of `[a, b]` (the last ends at `b` exactly).
fn part(a: f64, b: f64, p: usize, parts: usize) -> (f64, f64) {
    let len = (b - a) / parts as f64;
    let pa = a + p as f64 * len;
    let pb = if p + 1 == parts {
        b
    } else {
        a + (p + 1) as f64 * len
    };
    (pa, pb)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::rng::test_unit as lcg;

    fn random_knots(interp: Interp, seed: u64) -> Knots {
        let mut st = seed;
        let (m, n) = (3, 40);
        let mut t = Vec::new();
        let mut acc = 0.3;
        for _ in 0..n {
            t.push(acc);
            acc += 0.01 + lcg(&mut st) * 2.0;
        }
        let mut y = Vec::new();
        for _ in 0..n {
            let row: Vec<f64> = (0..m).map(|_| lcg(&mut st) + 1e-3).collect();
            let s: f64 = row.iter().sum();
            y.extend(row.iter().map(|v| v / s));
        }
        Knots::new(m, t, y, interp)
    }

    #[test]
    fn pieces_bound_every_evaluation_in_them_exactly() {
        for (q, interp) in [Interp::Linear, Interp::Step].into_iter().enumerate() {
            let kn = random_knots(interp, 7 + q as u64);
            let p = kn.bound_pieces(0.05, 1e-4);
            assert_eq!(p.ends.last(), Some(&f64::INFINITY));
            let mut st = 99u64;
            let mut a = 0.0;
            let mut hint = 0;
            let mut y = [0.0; 3];
            for (k, &b) in p.ends.iter().enumerate() {
                let b_fin = if b.is_finite() { b } else { a + 5.0 };
                for r in 0..200 {
                    // Both ends of the half-open piece, and inside it.
                    let t = match r {
                        0 => a,
                        1 => b_fin.next_down(),
                        _ => a + lcg(&mut st) * (b_fin - a),
                    };
                    if t >= b {
                        continue;
                    }
                    kn.eval_hint(t, &mut y, &mut hint);
                    for (i, &v) in y.iter().enumerate() {
                        let (l, h) = (p.lo[k * 3 + i], p.hi[k * 3 + i]);
                        assert!(
                            l <= v && v <= h,
                            "{interp:?} piece {k} [{a}, {b}) t {t}: {l} <= {v} <= {h}"
                        );
                        assert_eq!(v, kn.eval_one(t, i, &mut 0));
                    }
                }
                if interp == Interp::Linear && b.is_finite() {
                    // Width target met, or the piece is at its shortest.
                    let w = (0..3)
                        .map(|i| p.hi[k * 3 + i] - p.lo[k * 3 + i])
                        .fold(0.0, f64::max);
                    assert!(w <= 0.05 || b - a <= 2e-4, "piece {k}: width {w}");
                }
                a = b;
            }
        }
    }

    #[test]
    fn linear_interpolation_hits_knots_and_midpoints() {
        let kn = Knots::new(
            2,
            vec![0.0, 1.0, 3.0],
            vec![1.0, 0.0, 0.5, 0.5, 0.0, 1.0],
            Interp::Linear,
        );
        let mut y = [0.0; 2];
        let mut h = 0;
        for (t, want) in [
            (-1.0, [1.0, 0.0]),
            (0.0, [1.0, 0.0]),
            (0.5, [0.75, 0.25]),
            (1.0, [0.5, 0.5]),
            (2.0, [0.25, 0.75]),
            (3.0, [0.0, 1.0]),
            (9.0, [0.0, 1.0]),
        ] {
            kn.eval_hint(t, &mut y, &mut h);
            assert_eq!(y, want, "t = {t}");
        }
        let st = Knots::new(2, vec![0.0, 1.0], vec![1.0, 0.0, 0.5, 0.5], Interp::Step);
        st.eval_hint(0.999, &mut y, &mut 0);
        assert_eq!(y, [1.0, 0.0]);
        st.eval_hint(1.0, &mut y, &mut 0);
        assert_eq!(y, [0.5, 0.5]);
        assert_eq!(kn.slope_bound(), 0.5);
    }
}
