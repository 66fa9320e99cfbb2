//! Watching a trial step by step: the observer trait, the frames it sees
//! and the switches of a step.

use super::radii::PairEval;
use super::scratch::MicroScratch;

/// Watches a trial of [`Micro::simulate_observed`](super::Micro::simulate_observed): the initial state, then
/// the state after every step. The engine only tracks robot identities, and
/// only calls the observer, when [`MicroObserver::ACTIVE`] is true, so an
/// inactive observer ([`NoObserver`]) compiles to the plain engine.
pub trait MicroObserver {
    /// Whether the engine tracks identities and calls [`MicroObserver::start`]
    /// and [`MicroObserver::step`].
    const ACTIVE: bool = true;
    /// The initial state (step 0, `tau = 0`, no switches).
    fn start(&mut self, _frame: &MicroFrame<'_>) {}
    /// The state after step `frame.step` (moves and switches applied).
    fn step(&mut self, _frame: &MicroFrame<'_>) {}
}

/// The observer of [`Micro::simulate`](super::Micro::simulate): does nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoObserver;

impl MicroObserver for NoObserver {
    const ACTIVE: bool = false;
}

/// One task switch of a step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Switch {
    /// The robot's identity (see [`MicroFrame::ids`]).
    pub robot: u32,
    /// Its task before the step.
    pub from: u8,
    /// Its task after the step.
    pub to: u8,
}

/// The state of a trial seen by a [`MicroObserver`]. The robot arrays are in
/// the engine's layout order, which changes every step; `ids` names the
/// robots (their index at the start of the trial, `0..N`).
#[derive(Debug, Clone, Copy)]
pub struct MicroFrame<'a> {
    /// Step number (0 for the initial state).
    pub step: u64,
    /// Simulation time at the end of the step (`step * dt`).
    pub tau: f64,
    /// Positions `[x, y]`.
    pub positions: &'a [[f64; 2]],
    /// Velocities `[vx, vy]` (single precision); the heading is their angle.
    pub velocities: &'a [[f32; 2]],
    /// Tasks.
    pub tasks: &'a [u8],
    /// Robot identities.
    pub ids: &'a [u32],
    /// Task counts.
    pub counts: &'a [i64],
    /// Busy robots per task after the step (dwell times, MODEL.md §14.1:
    /// those that cannot interact at the next step; zeros without dwell).
    pub busy: &'a [i64],
    /// The reference `Y*(s tau)` the step used (zeros without a reference,
    /// and at step 0).
    pub ystar: &'a [f64],
    /// Each task pair's channels as the step evaluated them (the pair's
    /// radius; under local estimation its bound).
    pub(super) evals: &'a [PairEval],
    switched: &'a [u32],
    explored: &'a [u32],
    stamp: &'a [u64],
    stamp_task: &'a [u8],
}

impl<'a> MicroFrame<'a> {
    /// The interaction switches of this step, in the order the engine
    /// applied them (exploration switches: [`MicroFrame::explorations`]).
    pub fn switches(&self) -> impl Iterator<Item = Switch> + 'a {
        self.stamped(self.switched)
    }

    /// The exploration switches of this step (MODEL.md §11.1), after the
    /// interaction switches, in the order the engine applied them.
    pub fn explorations(&self) -> impl Iterator<Item = Switch> + 'a {
        self.stamped(self.explored)
    }

    /// The switches of `list` (layout indices) stamped in this step. The
    /// lists are cleared in every step; the stamp check keeps them honest
    /// should that change.
    fn stamped(&self, list: &'a [u32]) -> impl Iterator<Item = Switch> + 'a {
        let (step, stamp, stamp_task) = (self.step, self.stamp, self.stamp_task);
        let (tasks, ids) = (self.tasks, self.ids);
        list.iter()
            .map(|&l| l as usize)
            .filter(move |&l| step > 0 && stamp[l] == step)
            .map(move |l| Switch {
                robot: ids[l],
                from: stamp_task[l],
                to: tasks[l],
            })
    }

    /// Every task change of this step: the interaction switches, then the
    /// exploration switches.
    /// The active robots per task (`counts - busy`) into `out`: those that
    /// can meet at the next step.
    pub fn active_into(&self, out: &mut Vec<i64>) {
        out.clear();
        out.extend(self.counts.iter().zip(self.busy).map(|(c, b)| c - b));
    }

    pub fn task_changes(&self) -> impl Iterator<Item = Switch> + 'a {
        self.switches().chain(self.explorations())
    }

    pub(super) fn new(step: u64, tau: f64, n: usize, sc: &'a MicroScratch) -> MicroFrame<'a> {
        MicroFrame {
            step,
            tau,
            positions: &sc.pos[..n],
            velocities: &sc.vel[..n],
            tasks: &sc.task[..n],
            ids: &sc.ids[..n],
            counts: &sc.counts,
            busy: &sc.busy_cnt,
            ystar: &sc.ystar,
            evals: &sc.evals,
            switched: &sc.switched,
            explored: &sc.explored,
            stamp: &sc.stamp,
            stamp_task: &sc.stamp_task,
        }
    }
}
