//! Neighbour search: the (task, cell) bins of the uniform cell grid, the
//! stencil of a reach and the walk over the robots in it.

use super::scratch::MicroScratch;
use super::Micro;
use crate::engine::StopReason;
use crate::error::Result;

impl Micro {
    pub(super) fn n_bins(&self) -> usize {
        self.m * self.nx * self.ny
    }

    /// The bin of a robot at `p` in task `t`: (task, cell), under both
    /// estimations.
    #[inline]
    pub(super) fn bin_of(&self, p: [f64; 2], t: u8) -> u32 {
        let cx = ((p[0] * self.inv_cw_x) as usize).min(self.nx - 1);
        let cy = ((p[1] * self.inv_cw_y) as usize).min(self.ny - 1);
        let cell = cy * self.nx + cx;
        (t as usize * self.nx * self.ny + cell) as u32
    }

    /// The bins of the initial positions: the layout of the first step.
    pub(super) fn initial_bins(&self, sc: &mut MicroScratch) {
        sc.hist.iter_mut().for_each(|c| *c = 0);
        for a in 0..self.n_total {
            let b = self.bin_of(sc.pos[a], sc.task[a]);
            sc.hist[b as usize] += 1;
        }
    }

    /// The cells of the stencil of reach `reach` around `p`: (x_lo, x_hi,
    /// y_lo, y_hi), inclusive.
    #[inline(always)]
    pub(super) fn stencil(&self, [x, y]: [f64; 2], reach: f64) -> (usize, usize, usize, usize) {
        let cell = |v: f64, inv: f64, k: usize| ((v.max(0.0) * inv) as usize).min(k - 1);
        (
            cell(x - reach, self.inv_cw_x, self.nx),
            cell(x + reach, self.inv_cw_x, self.nx),
            cell(y - reach, self.inv_cw_y, self.ny),
            cell(y + reach, self.inv_cw_y, self.ny),
        )
    }

    /// The cells `(x_lo, x_hi)` of row `yy` that can hold a robot within
    /// squared distance `r2` of `(x, y)` (`None`: no robot of the row can
    /// be): the chord of the disc at the row's nearest height. A robot is
    /// binned by its position at the start of the step and has moved at most
    /// `margin` since, so the row's band and the chord are widened by it (and
    /// by a slack far above rounding); the distance test itself stays exact.
    #[inline(always)]
    pub(super) fn chord(&self, x: f64, y: f64, yy: usize, r2: f64) -> Option<(usize, usize)> {
        let slack = 1e-9 * (self.lx + self.ly);
        let widen = self.margin + slack;
        let cw_y = self.ly / self.ny as f64;
        let band_lo = yy as f64 * cw_y - widen;
        let band_hi = (yy + 1) as f64 * cw_y + widen;
        let dy = (band_lo - y).max(y - band_hi).max(0.0);
        let w2 = r2 * (1.0 + 1e-9) - dy * dy;
        if w2 < 0.0 {
            return None;
        }
        let w = w2.sqrt() + widen;
        let cell = |v: f64| ((v.max(0.0) * self.inv_cw_x) as usize).min(self.nx - 1);
        Some((cell(x - w), cell(x + w)))
    }

    /// Every robot of the task block at `to_base` in the stencil of reach
    /// `reach` around robot `a`, in layout order: `f(b, squared distance)`,
    /// until `f` fails.
    /// The one pair search of both estimations (their draws follow its order).
    #[inline(always)]
    pub(super) fn near(
        &self,
        start: &[u32],
        pos: &[[f64; 2]],
        to_base: usize,
        a: usize,
        reach: f64,
        mut f: impl FnMut(usize, f64) -> Result<(), StopReason>,
    ) -> Result<(), StopReason> {
        let [xa, ya] = pos[a];
        let (x_lo, x_hi, y_lo, y_hi) = self.stencil(pos[a], reach);
        for yy in y_lo..=y_hi {
            let row = to_base + yy * self.nx;
            let b0 = start[row + x_lo] as usize;
            let b1 = start[row + x_hi + 1] as usize;
            for (k, &[xb, yb]) in pos[b0..b1].iter().enumerate() {
                let dx = xb - xa;
                let dy = yb - ya;
                f(b0 + k, dx * dx + dy * dy)?;
            }
        }
        Ok(())
    }
}
