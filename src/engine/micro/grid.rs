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
