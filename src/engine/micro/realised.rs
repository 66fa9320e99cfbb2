//! Realised rates of a micro trial against the well-mixed model's: the
//! observer behind a micro sweep's interactions.parquet and the
//! well-mixedness diagnostic (MODEL.md §7.3, "Accuracy").
//!
//! Per ordered pair of tasks (from, to) that a channel can move, step by
//! step: the exposure `n_from n_to dt` and the switches (the tallies of
//! [`crate::interactions`], as for a replayed log); the **target**, the
//! switches the pairwise SSA expects in the same state, `kappa n_from n_to
//! dt` with `kappa` the per-pair rate of §7.3 at the counts the step started
//! from and the step's `Y*(s tau)` (zero while the extinction floor forbids
//! the move); the encounters, contact time and switches in contact at the
//! task pair's radius in use; and the partner count `n_to` over time, for
//! the partner density `rho pi r^2`.
//!
//! With dwell times (MODEL.md §14.1) the exposure, the target and the
//! partner count are those of the active robots (the SSA with busy robots
//! expects `kappa A_from A_to dt`), so realised / target stays the
//! calibration's measure.
//!
//! Choices (documented here): the target uses the true counts under any
//! estimation, so under local estimation realised / target also holds the
//! estimation's effect; it is uncapped, so a saturated channel falls short
//! of it. An encounter is a pair inside the radius of the step that was at
//! or beyond it at the step's start (the `crossing` rule's first contact);
//! under local estimation the radius is the task pair's bound for the step.

use super::observer::{MicroFrame, MicroObserver};
use super::radii::{Consistent, Est, RadiusRule};
use super::{Chan, ChanKind, Micro, NO_SLOT};
use crate::engine::Floor;
use crate::interactions::{row, ContactTally, InteractionRow, RateTally};
use std::f64::consts::PI;

/// One (from, to) of a micro trial: the row replay writes, and what the
/// well-mixed model expected.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelRates {
    /// The realised statistics (time on the simulation clock).
    pub row: InteractionRow,
    /// Switches the pairwise SSA expects over the same states.
    pub target_switches: f64,
    /// Mean partner count `n_to` over the trial, per unit area, times
    /// `pi r^2` at the row's radius.
    pub partner_density_pi_r2: f64,
}

impl ChannelRates {
    /// `target_switches / exposure`: the target per-pair rate averaged over
    /// the exposure.
    pub fn target_rate(&self) -> f64 {
        self.target_switches / self.row.exposure_pair_s
    }
}

/// Observer of one trial's realised rates ([`Micro::simulate_observed`]).
#[derive(Debug)]
pub struct RateObserver<'a> {
    micro: &'a Micro,
    /// The ordered pairs `from * M + to` some channel moves.
    moves: Vec<usize>,
    rates: RateTally,
    contacts: ContactTally,
    /// `∑ r n_from n_to dt` and `∑ n_to dt` per (from, to).
    r_exposure: Vec<f64>,
    partner: Vec<f64>,
    kappa: Vec<f64>,
    counts: Vec<i64>,
    /// The active robots per task at the step's start (`counts` without
    /// dwell times).
    active: Vec<i64>,
    /// By identity: position and task at the start of the step.
    prev_pos: Vec<[f64; 2]>,
    prev_task: Vec<u8>,
    now_pos: Vec<[f64; 2]>,
    /// This step's robots by cell of the contact grid: (position, previous
    /// position, previous task).
    sorted: Vec<([f64; 2], [f64; 2], u8)>,
    /// The first entry of each cell in `sorted` (and the end), and each
    /// cell's write cursor while sorting.
    start: Vec<u32>,
    fill: Vec<u32>,
    /// This step's squared radius per ordered task pair `a * M + b`.
    r2: Vec<f64>,
    time: f64,
}

impl Micro {
    /// The ordered pairs (from, to) that some channel can move, as
    /// `from * M + to`, sorted.
    pub fn moves(&self) -> Vec<usize> {
        let m = self.m;
        let mut q = Vec::new();
        for c in &self.chans {
            match c.kind {
                ChanKind::Fixed { winner, loser, .. } => q.push(loser * m + winner),
                ChanKind::Ctrl { .. } => {
                    q.push(c.j * m + c.i);
                    q.push(c.i * m + c.j);
                }
            }
        }
        q.sort_unstable();
        q.dedup();
        q
    }

    /// The pairwise SSA's per-pair rates at `counts` and `Y* = ystar`
    /// (simulation clock), summed per (from, to) into `out` (`M * M`);
    /// zero where a task is empty or the floor forbids the move.
    pub fn macro_rates(&self, counts: &[i64], ystar: &[f64], out: &mut [f64]) {
        let m = self.m;
        out.iter_mut().for_each(|x| *x = 0.0);
        for c in &self.chans {
            if counts[c.i] < 1 || counts[c.j] < 1 {
                continue;
            }
            let (w, winner, loser, allowed) = self.chan_target(c, counts, ystar);
            if allowed {
                out[loser * m + winner] += w;
            }
        }
    }

    /// Channel `c`'s per-pair rate at `counts` (both its tasks non-empty)
    /// and `Y* = ystar` with global fractions, its winner and loser, and
    /// whether the floor allows the move.
    pub(super) fn chan_target(
        &self,
        c: &Chan,
        counts: &[i64],
        ystar: &[f64],
    ) -> (f64, usize, usize, bool) {
        let nf = self.n_total as f64;
        let e = Est {
            yi: counts[c.i] as f64 / nf,
            ci: counts[c.i] as f64,
            cj: counts[c.j] as f64,
            size: nf,
        };
        let (w, winner, loser, _) = Consistent::eval_chan(self, c, e, ystar);
        let allowed = !(self.floor != Floor::Off && counts[loser] <= 1);
        (w, winner, loser, allowed)
    }
}

impl<'a> RateObserver<'a> {
    /// A fresh observer of one trial of `micro`.
    pub fn new(micro: &'a Micro) -> RateObserver<'a> {
        let (m, n) = (micro.m, micro.n_total);
        RateObserver {
            micro,
            moves: micro.moves(),
            rates: RateTally::new(m),
            contacts: ContactTally::new(m),
            r_exposure: vec![0.0; m * m],
            partner: vec![0.0; m * m],
            kappa: vec![0.0; m * m],
            counts: micro.initial.clone(),
            active: micro.initial.clone(),
            prev_pos: vec![[0.0; 2]; n],
            prev_task: vec![0; n],
            now_pos: vec![[0.0; 2]; n],
            sorted: Vec::with_capacity(n),
            start: Vec::new(),
            fill: Vec::new(),
            r2: vec![0.0; micro.m * micro.m],
            time: 0.0,
        }
    }

    /// The trial's rows, one per (from, to) some channel moves, in
    /// row-major order.
    pub fn rows(&self) -> Vec<ChannelRates> {
        let mi = self.micro;
        let m = mi.m;
        let ode = mi.n_total as f64 / mi.s;
        self.moves
            .iter()
            .map(|&q| {
                let (from, to) = (q / m, q % m);
                let ex = self.rates.exposure(from, to);
                let r = if ex > 0.0 {
                    self.r_exposure[q] / ex
                } else {
                    f64::NAN
                };
                let density = if self.time > 0.0 {
                    self.partner[q] / (self.time * mi.area)
                } else {
                    f64::NAN
                };
                ChannelRates {
                    row: row(&self.rates, &self.contacts, from, to, r, ode),
                    target_switches: self.rates.expected(from, to),
                    partner_density_pi_r2: density * PI * r * r,
                }
            })
            .collect()
    }

    /// The pairs of robots of different tasks within their pair's radius
    /// at the step's positions, each counted once into the contact tally
    /// (and as an encounter when they were apart at the step's start). The
    /// robots are binned on a grid of cells at least `rmax` wide, so a pair
    /// within `rmax` lies in one cell or two neighbouring ones: each cell
    /// is checked against itself and its four forward neighbours. Every
    /// contact adds the same `dt`, so the tally does not depend on the order
    /// the pairs are found in; the pairs are those of a sweep over x that
    /// stops at `|dx| >= rmax`.
    fn contacts_on_grid(&mut self, rmax: f64, dt: f64) {
        let mi = self.micro;
        let (m, n) = (mi.m, self.now_pos.len());
        // Cells at least rmax wide (the margin covers the rounding of the
        // cell index), at most about 2N of them.
        let side = |len: f64| ((len / (rmax * (1.0 + 1e-9))).floor()).clamp(1.0, 4096.0) as usize;
        let (mut nx, mut ny) = (side(mi.lx), side(mi.ly));
        while nx * ny > 2 * n + 16 {
            if nx >= ny {
                nx = (nx / 2).max(1);
            } else {
                ny = (ny / 2).max(1);
            }
        }
        let (fx, fy) = (nx as f64 / mi.lx, ny as f64 / mi.ly);
        let cell = |p: [f64; 2]| {
            ((p[0] * fx) as usize).min(nx - 1) + nx * ((p[1] * fy) as usize).min(ny - 1)
        };
        let cells = nx * ny;
        self.start.clear();
        self.start.resize(cells + 1, 0);
        for p in &self.now_pos {
            self.start[cell(*p) + 1] += 1;
        }
        for c in 0..cells {
            self.start[c + 1] += self.start[c];
        }
        self.fill.clear();
        self.fill.extend_from_slice(&self.start[..cells]);
        self.sorted.clear();
        self.sorted.resize(n, ([0.0; 2], [0.0; 2], 0));
        for r in 0..n {
            let c = cell(self.now_pos[r]);
            self.sorted[self.fill[c] as usize] =
                (self.now_pos[r], self.prev_pos[r], self.prev_task[r]);
            self.fill[c] += 1;
        }
        let (sorted, start, r2, contacts) =
            (&self.sorted, &self.start, &self.r2, &mut self.contacts);
        let range = |c: usize| start[c] as usize..start[c + 1] as usize;
        for cy in 0..ny {
            for cx in 0..nx {
                let c = cy * nx + cx;
                // The forward neighbours: each unordered pair of cells once.
                let mut next = [usize::MAX; 4];
                if cx + 1 < nx {
                    next[0] = c + 1;
                }
                if cy + 1 < ny {
                    next[1] = c + nx;
                    if cx > 0 {
                        next[2] = c + nx - 1;
                    }
                    if cx + 1 < nx {
                        next[3] = c + nx + 1;
                    }
                }
                let own = range(c);
                for k in own.clone() {
                    let (pa, qa, ta) = sorted[k];
                    let row = &r2[ta as usize * m..(ta as usize + 1) * m];
                    let mut visit = |(pb, qb, tb): ([f64; 2], [f64; 2], u8)| {
                        if (pb[0] - pa[0]).abs() >= rmax {
                            return;
                        }
                        let r2 = row[tb as usize];
                        if ta == tb || !(d2(pa, pb) < r2) {
                            return;
                        }
                        let entered = d2(qa, qb) >= r2;
                        contacts.within(ta as usize, tb as usize, entered, dt);
                    };
                    for &b in &sorted[k + 1..own.end] {
                        visit(b);
                    }
                    for &nc in next.iter().filter(|&&nc| nc != usize::MAX) {
                        for &b in &sorted[range(nc)] {
                            visit(b);
                        }
                    }
                }
            }
        }
    }

    fn radius2(&self, frame: &MicroFrame<'_>, a: usize, b: usize) -> f64 {
        let m = self.micro.m;
        match self.micro.slot_of[a * m + b] {
            NO_SLOT => 0.0,
            id => frame.evals[id as usize].r2max,
        }
    }
}

fn d2(p: [f64; 2], q: [f64; 2]) -> f64 {
    (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)
}

impl MicroObserver for RateObserver<'_> {
    fn start(&mut self, frame: &MicroFrame<'_>) {
        for (l, &id) in frame.ids.iter().enumerate() {
            self.prev_pos[id as usize] = frame.positions[l];
            self.prev_task[id as usize] = frame.tasks[l];
        }
        self.counts.clear();
        self.counts.extend_from_slice(frame.counts);
        frame.active_into(&mut self.active);
    }

    fn step(&mut self, frame: &MicroFrame<'_>) {
        let mi = self.micro;
        let (m, dt) = (mi.m, mi.dt);
        // What the well-mixed model expects of this step's starting state:
        // the rates at its counts, between its active robots (all of them
        // without dwell times).
        mi.macro_rates(&self.counts, frame.ystar, &mut self.kappa);
        let a = &self.active;
        for &q in &self.moves {
            let (from, to) = (q / m, q % m);
            let pairs = (a[from] * a[to]) as f64 * dt;
            self.rates.expect(from, to, self.kappa[q] * pairs);
            let r2 = self.radius2(frame, from, to);
            self.r_exposure[q] += r2.sqrt() * pairs;
            self.partner[q] += a[to] as f64 * dt;
        }
        self.rates.expose(&self.active, dt);
        self.time += dt;
        for (l, &id) in frame.ids.iter().enumerate() {
            self.now_pos[id as usize] = frame.positions[l];
        }
        // Pairs inside their radius, by a sweep over x.
        for a in 0..m {
            for b in 0..m {
                self.r2[a * m + b] = self.radius2(frame, a, b);
            }
        }
        let rmax = self.r2.iter().copied().fold(0.0f64, f64::max).sqrt();
        if rmax > 0.0 {
            self.contacts_on_grid(rmax, dt);
        }
        for sw in frame.switches() {
            let (a, from, to) = (sw.robot as usize, sw.from as usize, sw.to as usize);
            self.rates.switched(from, to);
            let r2 = self.radius2(frame, from, to);
            let pa = self.now_pos[a];
            let met = (0..self.prev_task.len()).any(|b| {
                b != a && self.prev_task[b] as usize == to && d2(pa, self.now_pos[b]) < r2
            });
            if met {
                self.contacts.switched_in_contact(from, to);
            }
        }
        for (l, &id) in frame.ids.iter().enumerate() {
            self.prev_task[id as usize] = frame.tasks[l];
        }
        std::mem::swap(&mut self.prev_pos, &mut self.now_pos);
        self.counts.clear();
        self.counts.extend_from_slice(frame.counts);
        frame.active_into(&mut self.active);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::engine::micro::{example1_open, MicroSpec};
    use crate::rng::test_unit;

    /// The grid's contacts are those of every pair checked directly, for
    /// radii from a hundredth of the arena to beyond it (one cell), with
    /// robots on cell edges and just outside the arena.
    #[test]
    fn grid_contacts_equal_the_direct_count() {
        let micro = example1_open(&MicroSpec::default(), vec![30, 40, 50]);
        let (lx, ly) = (micro.lx, micro.ly);
        let m = 3;
        let mut st = 11u64;
        for (q, rmax) in [0.18, 0.5, 1.3, 4.0, 30.0].into_iter().enumerate() {
            let mut obs = RateObserver::new(&micro);
            let n = obs.now_pos.len();
            for r in 0..n {
                let mut p = [test_unit(&mut st) * lx, test_unit(&mut st) * ly];
                if r % 17 == 0 {
                    // On a cell edge of the grid of this radius, or outside.
                    p[0] = (p[0] / rmax).floor() * rmax;
                }
                if r == 5 {
                    p = [-1e-9, ly + 1e-9];
                }
                obs.now_pos[r] = p;
                obs.prev_pos[r] = [p[0] + 0.3 * (test_unit(&mut st) - 0.5), p[1]];
                obs.prev_task[r] = (r % 3) as u8;
            }
            for a in 0..m {
                for b in 0..m {
                    let v = if a == b {
                        0.0
                    } else {
                        rmax * (0.5 + 0.25 * ((a + b) % 3) as f64)
                    };
                    obs.r2[a * m + b] = v * v;
                }
            }
            let rm = obs.r2.iter().copied().fold(0.0f64, f64::max).sqrt();
            obs.contacts_on_grid(rm, 0.01);
            let mut direct = ContactTally::new(m);
            for a in 0..n {
                for b in a + 1..n {
                    let (pa, pb) = (obs.now_pos[a], obs.now_pos[b]);
                    let (ta, tb) = (obs.prev_task[a] as usize, obs.prev_task[b] as usize);
                    let r2 = obs.r2[ta * m + tb];
                    if ta != tb && d2(pa, pb) < r2 && (pa[0] - pb[0]).abs() < rm {
                        let entered = d2(obs.prev_pos[a], obs.prev_pos[b]) >= r2;
                        direct.within(ta, tb, entered, 0.01);
                    }
                }
            }
            assert_eq!(obs.contacts, direct, "case {q}: rmax {rmax}");
            // The case is not empty: some pair is in contact.
            assert!(
                direct != ContactTally::new(m) || rmax < 0.2,
                "case {q}: no contact at all"
            );
        }
    }
}
