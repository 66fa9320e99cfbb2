//! Local estimation's neighbourhoods (MODEL.md §7.4): for every robot, the
//! robots of each task within the sensing radius R, counted with the exact
//! test `dx² + dy² <= R²` on the step's positions.
//!
//! Two ways give the same counts, integer for integer:
//! * direct: every pair in the stencil of the (task, cell) layout, once
//!   from its robot of lower layout index;
//! * a Verlet list (the default): the pairs within `R + skin` are listed
//!   every `K` steps. A robot moves at most `v dt` per step (speed `v`; a
//!   wall only shortens the path), so a pair within R now was within
//!   `R + 2 K v dt` when the list was made; the skin is that, with room for
//!   rounding, and the list holds every pair the direct way would count.
//!   The list names robots by identity, since the layout changes every
//!   step. The rebuild schedule depends only on the step number, never on
//!   the trajectory. The counts are kept by identity from step to step: a
//!   pair's distance changes by at most twice the step's largest
//!   displacement, so a step tests again only the pairs that may have
//!   crossed R or the cap radius since their last test (each pair knows
//!   when), and a robot that switched task moves its part of its listed
//!   partners' counts.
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
/// measured at the paper's density with R = 5: a step tests only the pairs
/// near R or the cap radius, so a longer list costs only when it is made).
const SKIN_OF_R: f64 = 0.3;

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
                if sc.list.age >= every {
                    self.verlet_build(sc, reach);
                    sc.list.age = 0;
                    self.verlet_count(sc, every);
                } else {
                    self.verlet_update(sc, every);
                }
                sc.list.age += 1;
                // The robot itself and the sizes in the same pass.
                return self.verlet_out(sc);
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
        let mut list = std::mem::take(&mut sc.list.pairs);
        list.clear();
        let ids = &sc.ids[..self.n_total];
        let r2 = reach * reach;
        self.pairs_within(sc, r2, |a, b, d2| {
            if d2 <= r2 {
                list.push([ids[a], ids[b]]);
            }
        });
        sc.list.pairs = list;
    }

    /// Whether a listed pair at squared distance `d2` is within R and
    /// within the cap radius: `INSIDE` and `IN_CAP`, the direct count's tests.
    #[inline(always)]
    fn flags(&self, d2: f64) -> u8 {
        let rs2 = self.r_sense * self.r_sense;
        let cap2 = self.r_cap * self.r_cap;
        let inside = d2 <= rs2;
        (inside as u8 * INSIDE) | ((inside & (d2 < cap2)) as u8 * IN_CAP)
    }

    /// The squared distance of listed pair `[i, j]` at this step's
    /// positions (by identity), with the direct count's arithmetic (the sign
    /// of dx and dy does not change their squares).
    #[inline(always)]
    fn listed_d2(by_id: &[([f64; 2], usize)], [i, j]: [u32; 2]) -> f64 {
        let [xa, ya] = by_id[i as usize].0;
        let [xb, yb] = by_id[j as usize].0;
        let dx = xb - xa;
        let dy = yb - ya;
        dx * dx + dy * dy
    }

    /// The step of the list's life (`age` now, `every` in all) at which
    /// listed pair `p`, at squared distance `d2`, must be tested again: its
    /// distance changes by at most twice the margin per step, so neither
    /// test can change before it comes within that of R or of the cap
    /// radius (less a slack far above the rounding of the distance). `None`:
    /// not before the list is made again.
    #[inline(always)]
    fn due(&self, d2: f64, age: u64, every: u64) -> Option<u64> {
        let d = d2.sqrt();
        let slack = 1e-9 * (self.lx + self.ly + self.r_sense);
        let gap = (d - self.r_sense).abs().min((d - self.r_cap).abs()) - slack;
        // Steps after this one on which the tests cannot change (infinite
        // for robots that do not move, off a radius).
        let safe = gap / (2.0 * self.margin);
        let left = (every - age - 1) as f64;
        if !(safe < left) {
            return None;
        }
        let due = age + 1 + if safe > 0.0 { safe as u64 } else { 0 };
        (due < every).then_some(due)
    }

    /// Gather this step's position and task of every identity.
    fn gather_by_id(&self, sc: &mut MicroScratch) {
        let n = self.n_total;
        let by_id = &mut sc.list.by_id[..n];
        for ((&id, &p), &t) in sc.ids[..n].iter().zip(&sc.pos[..n]).zip(&sc.task[..n]) {
            by_id[id as usize] = (p, t as usize);
        }
    }

    /// The count over every listed pair, on the step the list is made: the
    /// counts by identity, the pairs within the cap per (task, task), each
    /// pair's tests and when to make them again, and each identity's pairs.
    fn verlet_count(&self, sc: &mut MicroScratch, every: u64) {
        let n = self.n_total;
        let m = self.m;
        self.gather_by_id(sc);
        let l = &mut sc.list;
        let by_id = &l.by_id[..n];
        let cnt = &mut l.cnt[..n * m];
        cnt.iter_mut().for_each(|c| *c = 0);
        let cap = &mut l.cap[..m * m];
        cap.iter_mut().for_each(|c| *c = 0);
        l.flag.clear();
        l.due.resize_with(every as usize, Vec::new);
        l.due.iter_mut().for_each(Vec::clear);
        for (p, &[i, j]) in l.pairs.iter().enumerate() {
            let d2 = Self::listed_d2(by_id, [i, j]);
            let f = self.flags(d2);
            let (ta, tb) = (by_id[i as usize].1, by_id[j as usize].1);
            let inside = (f & INSIDE) as u32;
            cnt[i as usize * m + tb] += inside;
            cnt[j as usize * m + ta] += inside;
            cap[ta * m + tb] += u64::from(f & IN_CAP != 0);
            l.flag.push(f);
            if let Some(due) = self.due(d2, 0, every) {
                l.due[due as usize].push(p as u32);
            }
        }
        // Pair indices and adjacency offsets are u32: the list is made only
        // when its expected length is at most `MAX_LISTED_PAIRS`.
        debug_assert!(
            2 * l.pairs.len() <= u32::MAX as usize,
            "a list of u32 indices"
        );
        l.task.clear();
        l.task.extend(by_id.iter().map(|&(_, t)| t as u8));
        // Each identity's pairs, by counting.
        l.adj_start.clear();
        l.adj_start.resize(n + 1, 0);
        for &[i, j] in l.pairs.iter() {
            l.adj_start[i as usize + 1] += 1;
            l.adj_start[j as usize + 1] += 1;
        }
        for id in 0..n {
            l.adj_start[id + 1] += l.adj_start[id];
        }
        l.adj.clear();
        l.adj.resize(2 * l.pairs.len(), 0);
        let mut next: Vec<u32> = l.adj_start[..n].to_vec();
        for (p, &[i, j]) in l.pairs.iter().enumerate() {
            for id in [i, j] {
                let k = &mut next[id as usize];
                l.adj[*k as usize] = p as u32;
                *k += 1;
            }
        }
    }

    /// The counts of a later step of the list's life: the robots whose task
    /// changed move their part of their partners' counts, and only the
    /// pairs due now are tested again (the others' tests cannot have
    /// changed, see [`Micro::due`]). The result is that of testing every
    /// listed pair, integer for integer.
    fn verlet_update(&self, sc: &mut MicroScratch, every: u64) {
        let n = self.n_total;
        let m = self.m;
        let age = sc.list.age;
        self.gather_by_id(sc);
        let l = &mut sc.list;
        let by_id = &l.by_id[..n];
        let cnt = &mut l.cnt[..n * m];
        let cap = &mut l.cap[..m * m];
        // Switches since the last step.
        for (id, &(_, new)) in by_id.iter().enumerate() {
            let old = l.task[id] as usize;
            if new == old {
                continue;
            }
            let (a0, a1) = (l.adj_start[id] as usize, l.adj_start[id + 1] as usize);
            for &p in &l.adj[a0..a1] {
                let [i, j] = l.pairs[p as usize];
                let f = l.flag[p as usize];
                let other = if i as usize == id { j } else { i } as usize;
                if f & INSIDE != 0 {
                    cnt[other * m + old] -= 1;
                    cnt[other * m + new] += 1;
                }
                if f & IN_CAP != 0 {
                    let to = l.task[other] as usize;
                    let (was, now) = if i as usize == id {
                        (old * m + to, new * m + to)
                    } else {
                        (to * m + old, to * m + new)
                    };
                    cap[was] -= 1;
                    cap[now] += 1;
                }
            }
            l.task[id] = new as u8;
        }
        // The pairs due now, tested again.
        let mut due_now = std::mem::take(&mut l.due[age as usize]);
        for &p in &due_now {
            let [i, j] = l.pairs[p as usize];
            let d2 = Self::listed_d2(by_id, [i, j]);
            let f = self.flags(d2);
            let was = std::mem::replace(&mut l.flag[p as usize], f);
            if f != was {
                let (ta, tb) = (by_id[i as usize].1, by_id[j as usize].1);
                if (f ^ was) & INSIDE != 0 {
                    if f & INSIDE != 0 {
                        cnt[i as usize * m + tb] += 1;
                        cnt[j as usize * m + ta] += 1;
                    } else {
                        cnt[i as usize * m + tb] -= 1;
                        cnt[j as usize * m + ta] -= 1;
                    }
                }
                if (f ^ was) & IN_CAP != 0 {
                    if f & IN_CAP != 0 {
                        cap[ta * m + tb] += 1;
                    } else {
                        cap[ta * m + tb] -= 1;
                    }
                }
            }
            if let Some(due) = self.due(d2, age, every) {
                l.due[due as usize].push(p);
            }
        }
        due_now.clear();
        l.due[age as usize] = due_now;
    }

    /// The counts by identity put back in layout order, with the robot
    /// itself (unless `exclude_self`) and the neighbourhoods' sizes, and the
    /// candidates (the pairs within the cap of a task pair with a channel).
    fn verlet_out(&self, sc: &mut MicroScratch) -> u64 {
        let n = self.n_total;
        let m = self.m;
        let own = u32::from(!self.exclude_self);
        let cnt = &sc.list.cnt[..n * m];
        let est_cnt = &mut sc.est_cnt[..n * m];
        let rows = est_cnt.chunks_exact_mut(m).zip(&mut sc.est_size[..n]);
        for ((row, size), (&id, &t)) in rows.zip(sc.ids[..n].iter().zip(&sc.task[..n])) {
            let id = id as usize;
            // Element by element: a few counts, where a copy of a slice
            // calls memcpy.
            let mut sum = 0;
            for (c, &v) in row.iter_mut().zip(&cnt[id * m..(id + 1) * m]) {
                *c = v;
                sum += v;
            }
            row[t as usize] += own;
            *size = sum + own;
        }
        let cap = &sc.list.cap[..m * m];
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

/// Local estimation's Verlet list (robot identities) and the counts it
/// keeps from step to step while it lasts.
#[derive(Debug, Default, Clone)]
pub(super) struct VerletList {
    /// The listed pairs within the list's radius, once each.
    pub(super) pairs: Vec<[u32; 2]>,
    /// Steps since the list was made (`u64::MAX`: make it).
    pub(super) age: u64,
    /// This step's position and task of each identity.
    pub(super) by_id: Vec<([f64; 2], usize)>,
    /// Each identity's count of every task within R (`id * M + t`).
    pub(super) cnt: Vec<u32>,
    /// The listed pairs within the cap radius, per (task, task).
    pub(super) cap: Vec<u64>,
    /// Per listed pair, `INSIDE` and `IN_CAP`.
    pub(super) flag: Vec<u8>,
    /// Per identity, the task the counts were made with.
    pub(super) task: Vec<u8>,
    /// Per identity, its listed pairs: `adj[adj_start[id]..adj_start[id + 1]]`.
    pub(super) adj_start: Vec<u32>,
    pub(super) adj: Vec<u32>,
    /// Per step of the list's life, the listed pairs to test again then.
    pub(super) due: Vec<Vec<u32>>,
}

/// A listed pair's flag: within the sensing radius R.
const INSIDE: u8 = 1;
/// A listed pair's flag: within R and the cap radius.
const IN_CAP: u8 = 2;

#[cfg(test)]
mod tests {
    use super::super::observer::NoObserver;
    use super::super::spec::{Collisions, Estimation, MicroSpec, Walls};
    use super::*;
    use crate::rng::{trial_rng, unit01};

    /// When a listed pair is tested again: never past the list's life,
    /// always after this step, at once for a pair on R or the cap radius,
    /// and never later than its distance allows (twice the margin per
    /// step, less the slack).
    #[test]
    fn a_pair_is_tested_again_before_it_can_cross() {
        let spec = MicroSpec {
            estimation: Estimation::Local,
            sensing_radius: Some(5.0),
            radius_cap: Some(2.0),
            ..MicroSpec::default()
        };
        let mi = super::super::example1_open(&spec, vec![40, 60, 50]);
        let (every, _) = mi.verlet_plan().expect("a list fits");
        assert!(every > 2, "the list outlives two steps ({every})");
        let (r, cap, step) = (mi.r_sense, mi.r_cap, mi.margin);
        let mut tested = 0;
        for age in 0..every {
            for d in [
                0.0,
                0.5,
                cap - 1e-12,
                cap,
                3.0,
                r - 0.05,
                r,
                r + 1e-12,
                5.3,
                9.0,
            ] {
                let due = mi.due(d * d, age, every);
                if let Some(k) = due {
                    assert!(k > age && k < every, "d {d} at {age}: due {k} of {every}");
                    tested += 1;
                }
                // The first step it could cross on: after the steps the
                // gap covers at 2 margins each.
                let gap = (d - r).abs().min((d - cap).abs());
                let first = age + 1 + (gap / (2.0 * step)).floor() as u64;
                match due {
                    Some(k) => assert!(k <= first, "d {d} at {age}: due {k}, may cross at {first}"),
                    None => assert!(
                        first >= every,
                        "d {d} at {age}: not tested again, may cross at {first}"
                    ),
                }
                if gap < 1e-6 && age + 1 < every {
                    assert_eq!(due, Some(age + 1), "d {d} at {age}: on a radius");
                }
            }
        }
        assert!(tested > every, "pairs are tested again ({tested})");
        // Robots that do not move keep every test off a radius.
        let still = Micro {
            margin: 0.0,
            ..mi.clone()
        };
        assert_eq!(still.due(9.0, 0, every), None);
        assert_eq!(still.due(0.0, 3, every), None);
    }

    /// The Verlet list's counts are the direct count's, integer for
    /// integer, step after step: robots moving (ballistic and with noise,
    /// both wall rules), tasks changing under them, with and without the
    /// robot itself, for radii from below a step's reach to beyond the arena,
    /// for a step so long that the list is made every step and for robots
    /// so slow that it lasts the longest, and for robots with bodies whose
    /// collisions push them (elastic and repulsive, into the walls too).
    #[test]
    fn the_list_counts_what_the_direct_count_counts() {
        type Case = (f64, f64, Walls, f64, bool, f64, Option<(Collisions, f64)>);
        let cases: [Case; 8] = [
            // (R, dt, walls, rotational noise, exclude_self, speed, bodies)
            (5.0, 0.01, Walls::Specular, 0.0, false, 1.0, None),
            (5.0, 0.01, Walls::PaperRot90, 0.5, true, 1.0, None),
            (0.3, 0.01, Walls::Specular, 0.2, false, 1.0, None),
            (2.0, 0.2, Walls::PaperRot90, 0.0, false, 2.0, None),
            (30.0, 0.05, Walls::Specular, 0.0, false, 1.0, None),
            (3.0, 0.01, Walls::Specular, 0.0, true, 0.001, None),
            (
                1.0,
                0.01,
                Walls::PaperRot90,
                0.0,
                false,
                1.0,
                Some((Collisions::Elastic, 0.3)),
            ),
            (
                0.7,
                0.02,
                Walls::Specular,
                0.3,
                false,
                1.0,
                Some((Collisions::Repulsive, 0.3)),
            ),
        ];
        let mut steps_listed = 0u64;
        for (c, &(r, dt, walls, noise, exclude, speed, bodies)) in cases.iter().enumerate() {
            let spec = MicroSpec {
                estimation: Estimation::Local,
                sensing_radius: Some(r),
                radius_cap: Some(r.min(2.0)),
                dt: Some(dt),
                walls,
                rotational_noise: Some(noise),
                exclude_self: Some(exclude),
                speed: Some(speed),
                collisions: bodies.map_or(Collisions::None, |b| b.0),
                body_radius: bodies.map(|b| b.1),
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
                listed.collide(&mut sc);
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
