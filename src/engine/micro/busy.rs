//! Dwell times in the micro engine (MODEL.md §14.1): a robot that switched
//! (by an interaction or by exploration) at step k draws its dwell D and is
//! busy until the step `k + ceil(D / (s dt))`, from which it interacts
//! again. While busy it neither initiates nor accepts a switch (a firing
//! pair with a busy robot is skipped, counted in `skipped_busy`), does not
//! explore, stands still under `busy_motion = "stop"`, and counts in its
//! task's n_i and in the others' local estimates. The busy counts recorded
//! after step k are of the robots that cannot interact at step k + 1, so a
//! dwell below one step leaves the trial that of a cell without dwell (and,
//! with `dist = "fixed"`, draws nothing: the same trial bit for bit).
//!
//! The release step is kept per robot identity (`MicroScratch::free_at`),
//! so a cell with dwell times tracks identities through the layout.

use super::scratch::MicroScratch;
use super::Micro;
use crate::engine::dwell::Dwell;
use crate::rng::TrialRng;

impl Micro {
    /// Robot `l` (layout index) switched at step `step`: draw its dwell
    /// and set the step from which it interacts again.
    #[inline]
    pub(super) fn start_busy(
        &self,
        d: &Dwell,
        l: usize,
        step: u64,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
    ) {
        let steps = d.draw(rng) / (self.s * self.dt);
        // A fixed dwell of k steps is k steps despite rounding; `as`
        // saturates a dwell beyond any trial.
        let k = (steps - 1e-9).ceil().max(0.0) as u64;
        sc.free_at[sc.ids[l] as usize] = step.saturating_add(k);
    }

    /// Whether robot `a` (layout index) is busy at step `step`.
    #[inline(always)]
    pub(super) fn is_busy(&self, sc: &MicroScratch, a: usize, step: u64) -> bool {
        self.dwell.is_some() && sc.free_at[sc.ids[a] as usize] > step
    }

    /// The busy robots per task after step `step` (`sc.busy_cnt`): those
    /// that cannot interact at step `step + 1`.
    pub(super) fn count_busy(&self, sc: &mut MicroScratch, step: u64) {
        let MicroScratch {
            busy_cnt,
            free_at,
            ids,
            task,
            ..
        } = sc;
        busy_cnt.iter_mut().for_each(|c| *c = 0);
        if self.dwell.is_none() {
            return;
        }
        for (&id, &t) in ids[..self.n_total].iter().zip(&task[..self.n_total]) {
            if free_at[id as usize] > step + 1 {
                busy_cnt[t as usize] += 1;
            }
        }
    }

    /// Whether some robot is busy after step `step`.
    pub(super) fn any_busy(&self, sc: &MicroScratch, step: u64) -> bool {
        self.dwell.is_some() && sc.free_at[..self.n_total].iter().any(|&f| f > step + 1)
    }
}
