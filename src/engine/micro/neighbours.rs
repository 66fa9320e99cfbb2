//! Local estimation's neighbourhoods (MODEL.md §7.4): for every robot, the
//! robots of each task within the sensing radius R, counted with the exact
//! test `dx² + dy² <= R²` on the step's positions.
//!
//! Two ways give the same counts, integer for integer:
//! * direct: every pair in the stencil of the (task, cell) layout, once
//!   from its robot of lower layout index;
//! * a Verlet list (the default): the pairs within `R + skin` are listed
//!   every `K` steps, and each step tests only those. A robot moves at most
//!   `v dt` per step (speed `v`; a wall only shortens the path), so a pair
//!   within R now was within `R + 2 K v dt` when the list was made; the skin
//!   is that, with room for rounding, and the list holds every pair the
//!   direct way would count. The list names robots by identity, since the
//!   layout changes every step. The rebuild schedule depends only on the
//!   step number, never on the trajectory.
//!
//! A robot's own count is added afterwards (unless `exclude_self`).

use super::scratch::MicroScratch;
use super::{Micro, NO_SLOT};
use std::f64::consts::PI;

/// At most this many listed pairs (8 bytes each, per worker); a cell whose
/// list would be longer (a radius near the arena's size with many robots)
/// counts directly.
const MAX_LISTED_PAIRS: f64 = 4.0e6;

/// The skin targets this fraction of R (fewer rebuilds against longer lists;
/// measured at the paper's density with R = 5).
const SKIN_OF_R: f64 = 0.1;

/// Steps between two rebuilds at most.
const MAX_EVERY: u64 = 64;

impl Micro {
    /// The Verlet list's period K (steps) and its radius `R + skin`; `None`
    /// where the list would be too long (then the count is direct).
    pub(super) fn verlet_plan(&self) -> Option<(u64, f64)> {
        if !self.neighbour_list {
            return None;
        }
        // The largest displacement of one step, f32 velocities included.
        let step = self.margin;
        let slack = 1e-9 * (self.lx + self.ly);
        let every = if step > 0.0 {
            ((SKIN_OF_R * self.r_sense / (2.0 * step)).floor() as u64).clamp(1, MAX_EVERY)
        } else {
            MAX_EVERY
        };
        let reach = self.r_sense + 2.0 * every as f64 * step + slack;
        let nf = self.n_total as f64;
        let within = (PI * reach * reach / self.area).min(1.0);
        (0.5 * nf * (nf - 1.0) * within <= MAX_LISTED_PAIRS).then_some((every, reach))
    }

    /// Fill `est_cnt` (robot a's count of task t at `a * M + t`) and
    /// `est_size` for this step's positions; returns the candidates (pairs of
    /// a task pair with a channel within the cap and sensing radii).
    pub(super) fn neighbourhoods(&self, sc: &mut MicroScratch) -> u64 {
        let n = self.n_total;
        let m = self.m;
        let ncand = match self.verlet_plan() {
            Some((every, reach)) => {
                if sc.verlet_age >= every {
                    self.verlet_build(sc, reach);
                    sc.verlet_age = 0;
                }
                sc.verlet_age += 1;
                self.verlet_count(sc)
            }
            None => self.count_direct(sc),
        };
        let (task, est_cnt, est_size) = (
            &sc.task[..n],
            &mut sc.est_cnt[..n * m],
            &mut sc.est_size[..n],
        );
        if !self.exclude_self {
            for a in 0..n {
                est_cnt[a * m + task[a] as usize] += 1;
            }
        }
        for (size, row) in est_size.iter_mut().zip(est_cnt.chunks_exact(m)) {
            *size = row.iter().sum();
        }
        ncand
    }

    /// Whether tasks `ta` and `tb` form a task pair with a channel.
    #[inline(always)]
    fn paired(&self, ta: usize, tb: usize) -> bool {
        ta != tb && self.slot_of[ta * self.m + tb] != NO_SLOT
    }

    /// Every pair within `r2` (squared) of the step's positions, once, from
    /// its robot of lower layout index: `f(a, b, d2)`. The layout is by the
    /// positions at the start of the step, so the stencil is widened by the
    /// step's displacement.
    #[inline(always)]
    pub(super) fn pairs_within(
        &self,
        sc: &MicroScratch,
        r2: f64,
        mut f: impl FnMut(usize, usize, f64),
    ) {
        let n = self.n_total;
        let m = self.m;
        let (nx, nc) = (self.nx, self.nx * self.ny);
        let pos = &sc.pos[..n];
        let start = &sc.start[..self.n_bins() + 1];
        let reach = r2.sqrt() + self.margin;
        for a in 0..n {
            let [xa, ya] = pos[a];
            let (_, _, y_lo, y_hi) = self.stencil(pos[a], reach);
            for yy in y_lo..=y_hi {
                let Some((x_lo, x_hi)) = self.chord(xa, ya, yy, r2) else {
                    continue;
                };
                for t in 0..m {
                    let row = t * nc + yy * nx;
                    let b0 = (start[row + x_lo] as usize).max(a + 1);
                    let b1 = start[row + x_hi + 1] as usize;
                    for (k, &[xb, yb]) in pos[b0.min(b1)..b1].iter().enumerate() {
                        let dx = xb - xa;
                        let dy = yb - ya;
                        f(a, b0 + k, dx * dx + dy * dy);
                    }
                }
            }
        }
    }

    /// The direct count: every pair of the stencils, without a branch per
    /// pair (about half of those scanned are within R, which no predictor
    /// guesses).
    fn count_direct(&self, sc: &mut MicroScratch) -> u64 {
        let n = self.n_total;
        let m = self.m;
        let rs2 = self.r_sense * self.r_sense;
        let cap2 = self.r_cap * self.r_cap;
        let mut est_cnt = std::mem::take(&mut sc.est_cnt);
        est_cnt[..n * m].iter_mut().for_each(|c| *c = 0);
        let task = &sc.task[..n];
        let mut ncand = 0u64;
        self.pairs_within(sc, rs2, |a, b, d2| {
            let inside = d2 <= rs2;
            let (ta, tb) = (task[a] as usize, task[b] as usize);
            est_cnt[a * m + tb] += inside as u32;
            est_cnt[b * m + ta] += inside as u32;
            ncand += (inside && d2 < cap2 && self.paired(ta, tb)) as u64;
        });
        sc.est_cnt = est_cnt;
        ncand
    }

    /// List the pairs within `reach` of the step's positions, by identity.
    fn verlet_build(&self, sc: &mut MicroScratch, reach: f64) {
        let mut list = std::mem::take(&mut sc.verlet);
        list.clear();
        let ids = &sc.ids[..self.n_total];
        let r2 = reach * reach;
        self.pairs_within(sc, r2, |a, b, d2| {
            if d2 <= r2 {
                list.push([ids[a], ids[b]]);
            }
        });
        sc.verlet = list;
    }

    /// The count over the listed pairs. The pairs name identities, so the
    /// robots' positions and tasks are first gathered by identity (one pass),
    /// the counts are made by identity and then put back in layout order.
    fn verlet_count(&self, sc: &mut MicroScratch) -> u64 {
        let n = self.n_total;
        let m = self.m;
        let rs2 = self.r_sense * self.r_sense;
        let cap2 = self.r_cap * self.r_cap;
        let MicroScratch {
            pos,
            task,
            ids,
            est_cnt,
            verlet,
            verlet_by_id,
            verlet_cnt,
            verlet_cap,
            ..
        } = sc;
        let (pos, task, ids) = (&pos[..n], &task[..n], &ids[..n]);
        let by_id = &mut verlet_by_id[..n];
        for ((&id, &p), &t) in ids.iter().zip(pos).zip(task) {
            by_id[id as usize] = (p, t as usize);
        }
        let cnt = &mut verlet_cnt[..n * m];
        cnt.iter_mut().for_each(|c| *c = 0);
        // Pairs within the cap radius, per (task, task).
        let cap = &mut verlet_cap[..m * m];
        cap.iter_mut().for_each(|c| *c = 0);
        for &[i, j] in verlet.iter() {
            let (i, j) = (i as usize, j as usize);
            let ([xa, ya], ta) = by_id[i];
            let ([xb, yb], tb) = by_id[j];
            // The same arithmetic as the direct count (the sign of dx and dy
            // does not change their squares).
            let dx = xb - xa;
            let dy = yb - ya;
            let d2 = dx * dx + dy * dy;
            let inside = d2 <= rs2;
            cnt[i * m + tb] += inside as u32;
            cnt[j * m + ta] += inside as u32;
            cap[ta * m + tb] += (inside & (d2 < cap2)) as u64;
        }
        let est_cnt = &mut est_cnt[..n * m];
        for (row, &id) in est_cnt.chunks_exact_mut(m).zip(ids) {
            let id = id as usize;
            row.copy_from_slice(&cnt[id * m..(id + 1) * m]);
        }
        let mut ncand = 0u64;
        for ta in 0..m {
            for tb in 0..m {
                if self.paired(ta, tb) {
                    ncand += cap[ta * m + tb];
                }
            }
        }
        ncand
    }
}

#[cfg(test)]
mod tests {
    use super::super::observer::NoObserver;
    use super::super::spec::{Estimation, MicroSpec, Walls};
    use super::*;
    use crate::rng::{trial_rng, unit01};

    /// The Verlet list's counts are the direct count's, integer for
    /// integer, step after step: robots moving (ballistic and with noise,
    /// both wall rules), tasks changing under them, with and without the
    /// robot itself, for radii from below a step's reach to beyond the arena,
    /// for a step so long that the list is made every step and for robots
    /// so slow that it lasts the longest.
    #[test]
    fn the_list_counts_what_the_direct_count_counts() {
        let cases: [(f64, f64, Walls, f64, bool, f64); 6] = [
            // (R, dt, walls, rotational noise, exclude_self, speed)
            (5.0, 0.01, Walls::Specular, 0.0, false, 1.0),
            (5.0, 0.01, Walls::PaperRot90, 0.5, true, 1.0),
            (0.3, 0.01, Walls::Specular, 0.2, false, 1.0),
            (2.0, 0.2, Walls::PaperRot90, 0.0, false, 2.0),
            (30.0, 0.05, Walls::Specular, 0.0, false, 1.0),
            (3.0, 0.01, Walls::Specular, 0.0, true, 0.001),
        ];
        let mut steps_listed = 0u64;
        for (c, &(r, dt, walls, noise, exclude, speed)) in cases.iter().enumerate() {
            let spec = MicroSpec {
                estimation: Estimation::Local,
                sensing_radius: Some(r),
                radius_cap: Some(r.min(2.0)),
                dt: Some(dt),
                walls,
                rotational_noise: Some(noise),
                exclude_self: Some(exclude),
                speed: Some(speed),
                ..MicroSpec::default()
            };
            let listed = super::super::example1_open(&spec, vec![40, 60, 50]);
            let every = listed.verlet_plan().expect("a list fits").0;
            let direct = Micro {
                neighbour_list: false,
                ..listed.clone()
            };
            let mut rng = trial_rng(100 + c as u64);
            let mut sc = MicroScratch::default();
            listed.start_robots(true, &mut rng, &mut sc);
            for step in 0..(3 * every + 5) {
                listed.move_scatter::<NoObserver>(step + 1, &mut rng, &mut sc);
                // Tasks change under the list.
                // Tasks change under the list (and in the next layout's
                // bin counts, as a switch does).
                for a in 0..listed.n_total {
                    if unit01(&mut rng) < 0.05 {
                        let old = sc.task[a];
                        sc.task[a] = (unit01(&mut rng) * 3.0) as u8 % 3;
                        sc.hist[listed.bin_of(sc.pos[a], old) as usize] -= 1;
                        sc.hist[listed.bin_of(sc.pos[a], sc.task[a]) as usize] += 1;
                    }
                }
                let mut other = sc.clone();
                let got = listed.neighbourhoods(&mut sc);
                let want = direct.neighbourhoods(&mut other);
                assert_eq!(got, want, "case {c}, step {step}: candidates");
                assert_eq!(sc.est_cnt, other.est_cnt, "case {c}, step {step}: counts");
                assert_eq!(sc.est_size, other.est_size, "case {c}, step {step}: sizes");
                assert!(
                    sc.est_size.iter().any(|&s| s > 1),
                    "case {c}: someone has a neighbour"
                );
                steps_listed += 1;
            }
            if dt == 0.2 {
                assert_eq!(every, 1, "a long step lists every step");
            } else if speed < 0.01 {
                assert_eq!(every, MAX_EVERY, "slow robots keep their list longest");
            } else if r >= 1.0 {
                assert!(every > 1, "case {c}: the list outlives a step ({every})");
            }
        }
        assert!(steps_listed > 100);
    }
}
