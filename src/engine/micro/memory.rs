//! Local estimation with memory and communication (MODEL.md §14.3).
//!
//! Memory: each robot keeps its estimate `Yhat^a` and updates it every step
//! by `Yhat^a += (dt / tau_m) (ytilde^a - Yhat^a)` from its neighbourhood
//! fractions `ytilde^a` (§7.4), starting from its first observation; tau_m
//! -> 0 gives §7.4. A step in which it senses nobody (`exclude_self` and an
//! empty neighbourhood) is no observation: the estimate stays (before the
//! first observation it is §7.4's, 0). With the robot in its own
//! neighbourhood (the default) the remembered fractions hold the robot
//! itself too, in the tasks it had: after a switch it remembers itself in
//! its old task for about tau_m (MIC1 at R = 2, 40 trials: the mean rmse
//! 0.21 without memory, 0.27 at tau_m = 0.5 and 0.32 at 5; with
//! `exclude_self` 0.19, 0.16 and 0.18).
//! Communication: after that update, `rounds` times per step, every robot
//! replaces its estimate by the mean of the estimates of the robots within
//! the communication radius, itself included, all from the previous round's
//! values (synchronous averaging); with memory, the averaged estimate is
//! what the robot remembers. A robot without an estimate (under
//! `exclude_self`, one that senses nobody and remembers nothing) has none to
//! give: the mean is over the estimates there are, and a robot with none
//! around it still has none. Averaging its zeros in, as a first version did,
//! left estimates summing to about 0.4 at R = 1 in the paper's arena.
//!
//! The estimate then stands for the neighbourhood fractions in the channel
//! weights: `yi = Yhat^a_i`, and the paper calibration's counts are
//! `Yhat^a_i |N_a|` with the step's neighbourhood size. Which robots a robot
//! can meet still follows its neighbourhood (the robots it senses now).
//! The remembered estimates live by robot identity (the layout changes
//! every step).

use super::scratch::MicroScratch;
use super::Micro;

/// Whether a row of estimated fractions is an estimate: fractions sum to 1,
/// and a robot that sensed nobody and remembers nothing has a row of zeros.
#[inline]
fn has_estimate(row: &[f64]) -> bool {
    row.iter().sum::<f64>() > 0.0
}

impl Micro {
    /// Whether local estimates are smoothed (memory or communication).
    #[inline]
    pub(super) fn smooths(&self) -> bool {
        self.memory.is_some() || self.communication.is_some()
    }

    /// This step's estimates into `sc.est_y` (layout order), from the
    /// neighbourhood counts `sc.est_cnt` / `sc.est_size` of this step.
    pub(super) fn smooth_estimates(&self, sc: &mut MicroScratch) {
        let (n, m) = (self.n_total, self.m);
        {
            let MicroScratch {
                est_cnt,
                est_size,
                est_y,
                ..
            } = sc;
            for ((y, c), &size) in est_y[..n * m]
                .chunks_exact_mut(m)
                .zip(est_cnt[..n * m].chunks_exact(m))
                .zip(&est_size[..n])
            {
                let size = size as f64;
                for (yi, &ci) in y.iter_mut().zip(c) {
                    *yi = if size > 0.0 { ci as f64 / size } else { 0.0 };
                }
            }
        }
        if let Some(w) = self.memory {
            let MicroScratch {
                est_y,
                est_size,
                mem_y,
                ids,
                ..
            } = sc;
            for (a, cur) in est_y[..n * m].chunks_exact_mut(m).enumerate() {
                let id = ids[a] as usize;
                let row = &mut mem_y[id * m..(id + 1) * m];
                if est_size[a] > 0 {
                    // NaN: nothing observed yet.
                    if row[0].is_nan() {
                        row.copy_from_slice(cur);
                    } else {
                        for (r, &c) in row.iter_mut().zip(cur.iter()) {
                            *r += w * (c - *r);
                        }
                    }
                }
                if !row[0].is_nan() {
                    cur.copy_from_slice(row);
                }
            }
        }
        if let Some((rc2, rounds)) = self.communication {
            let mut pairs = std::mem::take(&mut sc.comm_pairs);
            pairs.clear();
            self.pairs_within(sc, rc2, |a, b, d2| {
                if d2 <= rc2 {
                    pairs.push([a as u32, b as u32]);
                }
            });
            let MicroScratch {
                est_y,
                comm_acc,
                comm_own,
                comm_cnt,
                ..
            } = sc;
            let (y, acc, own, cnt) = (
                &mut est_y[..n * m],
                &mut comm_acc[..n * m],
                &mut comm_own[..n],
                &mut comm_cnt[..n],
            );
            for _ in 0..rounds {
                // A robot without an estimate (it sensed nobody and remembers
                // nothing: a row of zeros) has none to give: the mean is over
                // the estimates there are (its zeros add nothing to a sum).
                for (o, row) in own.iter_mut().zip(y.chunks_exact(m)) {
                    *o = has_estimate(row) as u8 as f64;
                }
                acc.copy_from_slice(y);
                cnt.copy_from_slice(own);
                for &[a, b] in &pairs {
                    let (a, b) = (a as usize, b as usize);
                    for i in 0..m {
                        acc[a * m + i] += y[b * m + i];
                        acc[b * m + i] += y[a * m + i];
                    }
                    cnt[a] += own[b];
                    cnt[b] += own[a];
                }
                for (a, &c) in cnt.iter().enumerate() {
                    if c > 0.0 {
                        let k = 1.0 / c;
                        for i in 0..m {
                            y[a * m + i] = acc[a * m + i] * k;
                        }
                    }
                }
            }
            sc.comm_pairs = pairs;
            if self.memory.is_some() {
                let MicroScratch {
                    est_y, mem_y, ids, ..
                } = sc;
                for (a, cur) in est_y[..n * m].chunks_exact(m).enumerate() {
                    // Still no estimate: nothing observed yet (NaN) stays so.
                    if has_estimate(cur) {
                        let id = ids[a] as usize;
                        mem_y[id * m..(id + 1) * m].copy_from_slice(cur);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::observer::NoObserver;
    use super::super::spec::{CommunicationSpec, Estimation, MicroSpec};
    use super::*;
    use crate::rng::trial_rng;

    /// The estimates against a direct computation, step after step: the
    /// literal memory update by identity, then synchronous averaging over
    /// every pair within the communication radius (all pairs tested), with
    /// and without the robot itself, with memory, communication or both,
    /// for a communication radius below and beyond the arena's diagonal.
    #[test]
    #[allow(clippy::needless_range_loop, clippy::type_complexity)]
    fn estimates_follow_the_update_and_the_averaging() {
        let cases: [(Option<f64>, Option<(f64, u32)>, bool); 6] = [
            (Some(0.5), None, false),
            (Some(0.05), None, true),
            (None, Some((3.0, 1)), false),
            (None, Some((3.0, 2)), true),
            (Some(2.0), Some((3.0, 2)), true),
            (Some(1.0), Some((40.0, 1)), false),
        ];
        for (c, &(memory, comm, exclude)) in cases.iter().enumerate() {
            let spec = MicroSpec {
                estimation: Estimation::Local,
                sensing_radius: Some(1.5),
                radius_cap: Some(1.0),
                exclude_self: Some(exclude),
                memory,
                communication: comm.map(|(radius, rounds)| CommunicationSpec {
                    radius,
                    rounds: Some(rounds),
                }),
                ..MicroSpec::default()
            };
            let mi = super::super::example1_open(&spec, vec![10, 20, 22]);
            let (n, m) = (mi.n_total, mi.m);
            let mut rng = trial_rng(40 + c as u64);
            let mut sc = MicroScratch::default();
            mi.start_robots(true, &mut rng, &mut sc);
            let mut mem: Vec<Option<Vec<f64>>> = vec![None; n];
            let mut averaged = 0;
            for step in 1..=300u64 {
                mi.move_scatter::<NoObserver>(step, &mut rng, &mut sc);
                mi.neighbourhoods(&mut sc);
                mi.smooth_estimates(&mut sc);
                // Direct: the fractions, the memory by identity.
                let mut y: Vec<Vec<f64>> = (0..n)
                    .map(|a| {
                        let size = sc.est_size[a] as f64;
                        (0..m)
                            .map(|i| {
                                if size > 0.0 {
                                    sc.est_cnt[a * m + i] as f64 / size
                                } else {
                                    0.0
                                }
                            })
                            .collect()
                    })
                    .collect();
                if let Some(tau) = memory {
                    let w = mi.dt / tau;
                    for a in 0..n {
                        let id = sc.ids[a] as usize;
                        if sc.est_size[a] > 0 {
                            mem[id] = Some(match mem[id].take() {
                                None => y[a].clone(),
                                Some(r) => (0..m).map(|i| r[i] + w * (y[a][i] - r[i])).collect(),
                            });
                        }
                        if let Some(r) = &mem[id] {
                            y[a] = r.clone();
                        }
                    }
                }
                if let Some((rc, rounds)) = comm {
                    // The mean of the estimates there are within the radius
                    // (a robot that sensed nobody and remembers nothing has
                    // none: its fractions sum to 0, not 1).
                    let has = |v: &[f64]| v.iter().sum::<f64>() > 0.0;
                    for _ in 0..rounds {
                        let prev = y.clone();
                        for a in 0..n {
                            let mut sum = vec![0.0; m];
                            let mut k = 0.0;
                            for b in 0..n {
                                let d = [sc.pos[a][0] - sc.pos[b][0], sc.pos[a][1] - sc.pos[b][1]];
                                if (b == a || d[0] * d[0] + d[1] * d[1] <= rc * rc) && has(&prev[b])
                                {
                                    k += 1.0;
                                    for i in 0..m {
                                        sum[i] += prev[b][i];
                                    }
                                    averaged += (b != a) as usize;
                                }
                            }
                            if k > 0.0 {
                                y[a] = sum.iter().map(|s| s / k).collect();
                            }
                        }
                    }
                    for a in 0..n {
                        let s: f64 = y[a].iter().sum();
                        assert!(
                            !has(&y[a]) || (s - 1.0).abs() < 1e-12,
                            "case {c}, step {step}, robot {a}: estimate sums to {s}"
                        );
                        if memory.is_some() && has(&y[a]) {
                            mem[sc.ids[a] as usize] = Some(y[a].clone());
                        }
                    }
                }
                for a in 0..n {
                    for i in 0..m {
                        let (got, want) = (sc.est_y[a * m + i], y[a][i]);
                        assert!(
                            (got - want).abs() <= 1e-12,
                            "case {c}, step {step}, robot {a}, task {i}: {got} against {want}"
                        );
                    }
                }
            }
            if comm.is_some() {
                assert!(averaged > 0, "case {c}: some robots communicate");
            }
        }
    }
}
