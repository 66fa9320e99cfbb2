//! Conflict resolution of a step (MODEL.md §7.2): the firing pairs in a
//! uniformly random order, at most one switch per robot, the extinction
//! floor, and the counts and bins after the switches.

use super::scratch::MicroScratch;
use super::{Micro, RunState};
use crate::engine::Floor;
use crate::rng::{unit01, TrialRng};

impl Micro {
    /// Apply the step's firing pairs (`sc.fire`) in a uniformly random order:
    /// a pair is skipped if either robot already switched in this step or
    /// the floor forbids it; each applied pair moves its losing robot to the
    /// winning task (counts, stamps, bins).
    pub(super) fn resolve(
        &self,
        step: u64,
        tau: f64,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
        st: &mut RunState,
    ) {
        let nfire = sc.fire.len();
        // Cleared in every step: an exploration later in the step stamps
        // robots too, so an old entry would pass for this step's switch.
        sc.switched.clear();
        if nfire == 0 {
            return;
        }
        sc.counters.fired += nfire as u64;
        // Uniformly random processing order (Fisher-Yates).
        for i in (1..nfire).rev() {
            let j = ((unit01(rng) * (i + 1) as f64) as usize).min(i);
            sc.fire.swap(i, j);
        }
        for q in 0..nfire {
            let f = sc.fire[q];
            let (l, o) = (f.loser as usize, f.other as usize);
            if sc.stamp[l] == step || sc.stamp[o] == step {
                sc.counters.skipped_switched += 1;
                continue;
            }
            if self.is_busy(sc, l, step) || self.is_busy(sc, o, step) {
                st.skipped_busy += 1;
                continue;
            }
            debug_assert!(
                sc.task[l] == f.lt && sc.task[o] == f.wt,
                "a robot that has not switched this step holds its task"
            );
            st.t_first.get_or_insert(tau);
            let (lt, wt) = (f.lt as usize, f.wt as usize);
            if self.floor != Floor::Off && sc.counts[lt] <= 1 {
                sc.counters.skipped_floor += 1;
                st.blocked += 1;
                continue;
            }
            sc.task[l] = f.wt;
            sc.stamp[l] = step;
            sc.switched.push(l as u32);
            sc.stamp_task[l] = f.lt;
            sc.counts[lt] -= 1;
            sc.counts[wt] += 1;
            if let Some(d) = &self.dwell {
                self.start_busy(d, l, step, rng, sc);
            }
            st.events += 1;
            st.counts_changed = true;
            if sc.counts[lt] == 0 && st.t_extinct.is_none() {
                st.t_extinct = Some(tau);
                st.extinct_task = Some(lt);
            }
        }
        // A switch moves the robot to another task's bins.
        for &l in &sc.switched {
            let (l, old) = (l as usize, sc.stamp_task[l as usize]);
            sc.hist[self.bin_of(sc.pos[l], old) as usize] -= 1;
            sc.hist[self.bin_of(sc.pos[l], sc.task[l]) as usize] += 1;
        }
    }
}
