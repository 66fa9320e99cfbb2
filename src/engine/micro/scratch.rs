//! Per-worker buffers of the engine, re-sized at the start of every trial
//! (allocating only when one is too small) and reused across trials.

use super::neighbours::VerletList;
use super::radii::PairEval;
use super::rules::Fire;
use super::spec::Estimation;
use super::{Micro, MicroCounters};

/// Per-worker buffers, reused across trials (no allocation in the step
/// loop). The robots' arrays are in the grid's layout order after a trial.
#[derive(Debug, Default, Clone)]
pub struct MicroScratch {
    pub(super) pos: Vec<[f64; 2]>,
    /// Velocities, in single precision (they only scale the f64 step).
    pub(super) vel: Vec<[f32; 2]>,
    /// Positions at the start of the step (`d_prev`), stored only when the
    /// motion is not time-reversible (`paper_rot90`, rotational noise).
    pub(super) prev: Vec<[f64; 2]>,
    pub(super) task: Vec<u8>,
    /// Robot identities (the index of each robot at the start of the trial),
    /// permuted with the layout; kept for an active [`super::MicroObserver`]
    /// and for local estimation's Verlet list.
    pub(super) ids: Vec<u32>,
    // Double buffers of the counting sort.
    pub(super) pos2: Vec<[f64; 2]>,
    pub(super) vel2: Vec<[f32; 2]>,
    pub(super) task2: Vec<u8>,
    pub(super) ids2: Vec<u32>,
    /// Robots per bin of their current position and task (the layout of the
    /// next step).
    pub(super) hist: Vec<u32>,
    /// `start[b]`: the first robot of bin b in the current layout, and
    /// `start[b + 1]` the end; during the sort, the write cursor of bin b is
    /// `start[b + 1]`.
    pub(super) start: Vec<u32>,
    /// Step number of the last switch of each robot (0 = none this trial).
    pub(super) stamp: Vec<u64>,
    /// Robots switched in this step (layout indices), and their old tasks.
    pub(super) switched: Vec<u32>,
    /// Robots that switched by exploration in this step (layout indices;
    /// their old tasks in `stamp_task`).
    pub(super) explored: Vec<u32>,
    pub(super) stamp_task: Vec<u8>,
    pub(super) counts: Vec<i64>,
    pub(super) ystar: Vec<f64>,
    pub(super) evals: Vec<PairEval>,
    pub(super) fire: Vec<Fire>,
    pub(super) est_cnt: Vec<u32>,
    pub(super) est_size: Vec<u32>,
    /// Local estimation: each robot's channel weights, `rw[a * M + u]`.
    pub(super) rw: Vec<RobotW>,
    /// Local estimation: per channel, the largest weight over the robots'
    /// estimates in this step.
    pub(super) chan_wmax: Vec<f64>,
    /// Local estimation: per task pair, `SLOT_ACTIVE` and `SLOT_SAT`.
    pub(super) slot_flag: Vec<u8>,
    /// Local estimation: the Verlet list and its counts (see `neighbours`).
    pub(super) list: VerletList,
    /// Local estimation's pair search: one robot's partners within the
    /// bound (layout index, squared distance); room for every robot and
    /// one more, as every robot visited is written before it is kept.
    pub(super) near_buf: Vec<(u32, f64)>,
    pub(super) at_one: Vec<f64>,
    pub(super) counters: MicroCounters,
    /// Dwell times: the step from which each robot (by identity) interacts
    /// again (0: active from the start).
    pub(super) free_at: Vec<u64>,
    /// Busy robots per task after the last recorded step.
    pub(super) busy_cnt: Vec<i64>,
    /// Local estimation with memory or communication (MODEL.md §14.3):
    /// the step's estimates in layout order (`est_y[a * M + i]`), the
    /// remembered ones by identity (NaN before the first observation), and
    /// the communication's pairs and sums.
    pub(super) est_y: Vec<f64>,
    pub(super) mem_y: Vec<f64>,
    pub(super) comm_pairs: Vec<[u32; 2]>,
    pub(super) comm_acc: Vec<f64>,
    pub(super) comm_own: Vec<f64>,
    pub(super) comm_cnt: Vec<f64>,
    /// Lévy and waypoint motion, by identity: the run left, or the pause
    /// left; the waypoint.
    pub(super) walk_left: Vec<f64>,
    pub(super) walk_to: Vec<[f64; 2]>,
    /// Collisions: each robot's position before the step's corrections.
    pub(super) coll_origin: Vec<[f64; 2]>,
}

/// A channel weight computed from one robot's estimate.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct RobotW {
    pub(super) w: f64,
    pub(super) winner: u8,
    pub(super) loser: u8,
}

impl MicroScratch {
    /// The robots' positions `[x, y]` after the last trial (layout order).
    pub fn positions(&self) -> &[[f64; 2]] {
        &self.pos
    }
    /// The robots' tasks after the last trial (same order as the positions).
    pub fn tasks(&self) -> &[u8] {
        &self.task
    }
    /// The robots' velocities after the last trial (same order).
    pub fn velocities(&self) -> &[[f32; 2]] {
        &self.vel
    }
}

impl Micro {
    /// The robots of a fresh trial: the buffers sized ([`Micro::prepare`]),
    /// identities `0..N` when `ids` (they then move with the layout),
    /// positions, headings and tasks drawn, and the first layout's bins.
    pub(super) fn start_robots(
        &self,
        ids: bool,
        rng: &mut crate::rng::TrialRng,
        sc: &mut MicroScratch,
    ) {
        self.prepare(sc);
        if ids {
            let n = self.n_total;
            sc.ids.clear();
            sc.ids.extend(0..n as u32);
            sc.ids2.clear();
            sc.ids2.resize(n, 0);
        }
        self.init_robots(rng, sc);
        self.initial_bins(sc);
    }

    /// Size the scratch buffers for this cell (allocates only when a buffer
    /// is too small).
    pub(super) fn prepare(&self, sc: &mut MicroScratch) {
        let n = self.n_total;
        let m = self.m;
        for v in [&mut sc.pos, &mut sc.prev, &mut sc.pos2] {
            v.clear();
            v.resize(n, [0.0; 2]);
        }
        for v in [&mut sc.vel, &mut sc.vel2] {
            v.clear();
            v.resize(n, [0.0; 2]);
        }
        for v in [&mut sc.task, &mut sc.task2] {
            v.clear();
            v.resize(n, 0);
        }
        sc.stamp.clear();
        sc.stamp.resize(n, 0);
        sc.stamp_task.clear();
        sc.stamp_task.resize(n, 0);
        let bins = self.n_bins();
        sc.hist.clear();
        sc.hist.resize(bins, 0);
        sc.start.clear();
        sc.start.resize(bins + 1, 0);
        sc.ystar.clear();
        sc.ystar.resize(m, 0.0);
        sc.evals.clear();
        sc.evals.resize(self.slots.len(), PairEval::default());
        if self.estimation == Estimation::Local {
            sc.est_cnt.clear();
            sc.est_cnt.resize(n * m, 0);
            sc.est_size.clear();
            sc.est_size.resize(n, 0);
            sc.rw.clear();
            sc.rw.resize(n * m, RobotW::default());
            sc.chan_wmax.clear();
            sc.chan_wmax.resize(self.chans.len(), 0.0);
            sc.slot_flag.clear();
            sc.slot_flag.resize(self.slots.len(), 0);
            sc.near_buf.clear();
            sc.near_buf.resize(n + 1, (0, 0.0));
            let list = &mut sc.list;
            list.pairs.clear();
            list.by_id.clear();
            list.by_id.resize(n, ([0.0; 2], 0));
            list.cnt.clear();
            list.cnt.resize(n * m, 0);
            list.cap.clear();
            list.cap.resize(m * m, 0);
            // The first step lists its pairs.
            sc.list.age = u64::MAX;
            if self.smooths() {
                sc.est_y.clear();
                sc.est_y.resize(n * m, 0.0);
                sc.mem_y.clear();
                sc.mem_y.resize(n * m, f64::NAN);
                sc.comm_acc.clear();
                sc.comm_acc.resize(n * m, 0.0);
                sc.comm_own.clear();
                sc.comm_own.resize(n, 0.0);
                sc.comm_cnt.clear();
                sc.comm_cnt.resize(n, 0.0);
            }
        }
        sc.fire.clear();
        sc.fire.reserve(n);
        sc.switched.clear();
        sc.explored.clear();
        sc.switched.reserve(n);
    }
}
