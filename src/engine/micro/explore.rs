//! Exploration in the micro engine (MODEL.md §11.1): after the step's
//! interaction switches, each robot of task j that did not switch in the
//! step switches on its own with probability `1 − exp(−s m_j dt)`,
//! `m_j = Σ_i m_ij`, to task i with probability `m_ij / m_j`; the floor
//! applies as to interactions. Two events of one robot in one step are
//! dropped, an error of order `(s m dt)²`.

use super::scratch::MicroScratch;
use super::{Micro, RunState};
use crate::engine::Floor;
use crate::rng::{unit01, TrialRng};

/// The exploration of a micro cell, per task of origin.
#[derive(Debug, Clone)]
pub(super) struct MicroExplore {
    /// `1 − exp(−s m_j dt)`: the probability that a j-robot explores in a
    /// step.
    p: Vec<f64>,
    /// `s m_j dt`, per task of origin.
    per_step: Vec<f64>,
    /// `cum[j * m + i]`: `Σ_{i' <= i} m_i'j / m_j`, the last exactly 1.
    cum: Vec<f64>,
}

impl MicroExplore {
    /// From the rates `m_ij` (row-major, ODE units), the time scale and the
    /// step; `None` when every rate is 0.
    pub(super) fn new(rates: &[f64], m: usize, s: f64, dt: f64) -> Option<MicroExplore> {
        let mut p = vec![0.0; m];
        let mut per_step = vec![0.0; m];
        let mut cum = vec![0.0; m * m];
        for j in 0..m {
            let total: f64 = (0..m).filter(|&i| i != j).map(|i| rates[i * m + j]).sum();
            if total > 0.0 {
                per_step[j] = s * total * dt;
                p[j] = -(-s * total * dt).exp_m1();
                let mut acc = 0.0;
                for i in 0..m {
                    if i != j {
                        acc += rates[i * m + j];
                    }
                    cum[j * m + i] = acc / total;
                }
                cum[j * m + m - 1] = 1.0;
            }
        }
        p.iter()
            .any(|&v| v > 0.0)
            .then_some(MicroExplore { p, per_step, cum })
    }

    /// The task whose robots explore most per step, with its `s m_j dt`.
    pub(super) fn coarsest(&self) -> (usize, f64) {
        self.per_step
            .iter()
            .copied()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, 0.0))
    }
}

impl Micro {
    /// The exploration switches of step `step` at time `tau` (after
    /// [`Micro::resolve`]): counts, stamps, bins; counted in `explored`
    /// (applied) and `skipped_floor` (blocked by the floor).
    pub(super) fn explore_step(
        &self,
        ex: &MicroExplore,
        step: u64,
        tau: f64,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
        st: &mut RunState,
    ) {
        let m = self.m;
        sc.explored.clear();
        for l in 0..self.n_total {
            let j = sc.task[l] as usize;
            let p = ex.p[j];
            if p == 0.0 || sc.stamp[l] == step || self.is_busy(sc, l, step) {
                continue;
            }
            if unit01(rng) >= p {
                continue;
            }
            let u = unit01(rng);
            let row = &ex.cum[j * m..(j + 1) * m];
            let i = row.iter().position(|&c| u < c).unwrap_or(m - 1);
            debug_assert!(i != j, "exploration leaves its task");
            st.t_first.get_or_insert(tau);
            if self.floor != Floor::Off && sc.counts[j] <= 1 {
                sc.counters.skipped_floor += 1;
                st.blocked += 1;
                continue;
            }
            let pos = sc.pos[l];
            sc.hist[self.bin_of(pos, j as u8) as usize] -= 1;
            sc.hist[self.bin_of(pos, i as u8) as usize] += 1;
            sc.task[l] = i as u8;
            sc.stamp[l] = step;
            sc.stamp_task[l] = j as u8;
            sc.explored.push(l as u32);
            sc.counts[j] -= 1;
            sc.counts[i] += 1;
            if let Some(d) = &self.dwell {
                self.start_busy(d, l, step, rng, sc);
            }
            st.events += 1;
            st.explored += 1;
            st.counts_changed = true;
            if sc.counts[j] == 0 && st.t_extinct.is_none() {
                st.t_extinct = Some(tau);
                st.extinct_task = Some(j);
            }
        }
    }
}
