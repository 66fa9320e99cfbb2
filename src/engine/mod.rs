//! Stochastic engines. An engine takes its prepared parameters, a seeded RNG
//! and a [`Recorder`], and returns an [`Outcome`]. Engines know nothing of
//! sweeps, files, threads or progress bars.

pub mod dwell;
pub mod micro;
pub mod network;
pub mod task;

use serde::Deserialize;

/// Why a trial stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StopReason {
    /// Reached the end time.
    TEnd,
    /// No reaction can fire (total propensity 0); the state was held to the end.
    Absorbing,
    /// The event budget ran out (a failed trial).
    MaxEvents,
    /// The wall-clock budget ran out (a failed trial).
    WallBudget,
    /// A non-finite value appeared (a failed trial).
    NonFinite,
    /// A count would have passed the largest representable count (a failed
    /// trial; see [`network::MAX_COUNT`]).
    CountOverflow,
    /// A formula law's K^c exceeded the user's `control.rate_bound` (a
    /// failed trial: the bound Extrande drew from did not hold).
    RateBound,
}

impl StopReason {
    /// All reasons, in the order used by the categorical column.
    pub const ALL: [StopReason; 7] = [
        StopReason::TEnd,
        StopReason::Absorbing,
        StopReason::MaxEvents,
        StopReason::WallBudget,
        StopReason::NonFinite,
        StopReason::CountOverflow,
        StopReason::RateBound,
    ];
    /// The name used in tables.
    pub const fn as_str(self) -> &'static str {
        match self {
            StopReason::TEnd => "t_end",
            StopReason::Absorbing => "absorbing",
            StopReason::MaxEvents => "max_events",
            StopReason::WallBudget => "wall_budget",
            StopReason::NonFinite => "non_finite",
            StopReason::CountOverflow => "count_overflow",
            StopReason::RateBound => "rate_bound",
        }
    }
    /// Whether the trial counts as failed.
    pub fn failed(self) -> bool {
        matches!(
            self,
            StopReason::MaxEvents
                | StopReason::WallBudget
                | StopReason::NonFinite
                | StopReason::CountOverflow
                | StopReason::RateBound
        )
    }
    /// Parse a table name.
    pub fn parse(s: &str) -> Option<StopReason> {
        StopReason::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

/// The extinction floor of task models (MODEL.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Floor {
    /// A selected event that would empty a task is discarded (the paper's).
    #[default]
    Reject,
    /// Channels whose losing task has count 1 get propensity 0.
    Mask,
    /// True extinction.
    Off,
}

/// Budgets that end a trial early.
#[derive(Debug, Clone, Copy)]
pub struct Budget {
    /// Maximum number of selected events (fired or blocked).
    pub max_events: u64,
    /// Maximum wall-clock seconds per trial.
    pub wall_s: Option<f64>,
}

impl Budget {
    /// The budgets of one trial that starts now (its wall clock, if it has
    /// one, starts here).
    #[inline]
    pub fn start(self) -> Watch {
        Watch {
            max_events: self.max_events,
            wall: self.wall_s.map(|w| (std::time::Instant::now(), w)),
        }
    }
}

/// The budgets of a running trial: the one check of every engine. The event
/// budget is checked at every call; the wall clock is read only every so many
/// ticks, because reading it costs more than an event.
#[derive(Debug, Clone, Copy)]
pub struct Watch {
    max_events: u64,
    wall: Option<(std::time::Instant, f64)>,
}

impl Watch {
    /// How often the SSA engines read the wall clock, in selected events.
    pub const SSA_WALL_EVERY: u64 = 4096;

    /// `MaxEvents` once `selected` events (fired or blocked) reach the budget.
    #[inline(always)]
    pub fn events(&self, selected: u64) -> Option<StopReason> {
        (selected >= self.max_events).then_some(StopReason::MaxEvents)
    }

    /// `WallBudget` once the trial's wall clock has passed its budget; the
    /// clock is read only when `tick` is a multiple of `every`.
    #[inline(always)]
    pub fn wall(&self, tick: u64, every: u64) -> Option<StopReason> {
        if tick.is_multiple_of(every) {
            if let Some((start, w)) = self.wall {
                if start.elapsed().as_secs_f64() > w {
                    return Some(StopReason::WallBudget);
                }
            }
        }
        None
    }

    /// Both budgets after `selected` events of an SSA engine (the wall clock
    /// every [`Watch::SSA_WALL_EVERY`] events).
    #[inline(always)]
    pub fn check(&self, selected: u64) -> Option<StopReason> {
        match self.events(selected) {
            Some(r) => Some(r),
            None => self.wall(selected, Self::SSA_WALL_EVERY),
        }
    }
}

/// Records the state on a fixed output grid of simulation times, right-continuous:
/// the value at `tau_k` is the state after every event with time <= `tau_k`.
#[derive(Debug, Clone)]
pub struct Recorder {
    grid: std::sync::Arc<Vec<f64>>,
    species: usize,
    next: usize,
    /// Recorded counts, `grid.len() * species`, row k = output time k.
    pub counts: Vec<i64>,
    /// Busy robots per task at each output time (cells with dwell times,
    /// MODEL.md §14.1), laid out like `counts`; empty unless
    /// [`Recorder::with_busy`]. An engine without dwell leaves it at 0.
    pub busy: Vec<i64>,
}

impl Recorder {
    /// A recorder for `species` values on `grid` (simulation times, ascending).
    pub fn new(grid: std::sync::Arc<Vec<f64>>, species: usize) -> Recorder {
        let n = grid.len();
        Recorder {
            grid,
            species,
            next: 0,
            counts: vec![0; n * species],
            busy: Vec::new(),
        }
    }

    /// The same recorder also keeping the busy robots per task.
    pub fn with_busy(mut self) -> Recorder {
        self.busy = vec![0; self.counts.len()];
        self
    }

    /// Whether the recorder keeps busy counts.
    pub fn records_busy(&self) -> bool {
        self.busy.len() == self.counts.len() && !self.counts.is_empty()
    }

    /// [`Recorder::before`] with the busy counts per task (`busy`, as many
    /// as `state`) for the rows it records; a recorder without busy rows
    /// ignores them.
    #[inline]
    pub fn before_busy(&mut self, t: f64, state: &[i64], busy: &[i64]) {
        let k0 = self.next;
        self.before(t, state);
        self.busy_rows(k0, busy);
    }

    /// [`Recorder::fill`] with the busy counts per task.
    pub fn fill_busy(&mut self, state: &[i64], busy: &[i64]) {
        let k0 = self.next;
        self.fill(state);
        self.busy_rows(k0, busy);
    }

    fn busy_rows(&mut self, k0: usize, busy: &[i64]) {
        if self.busy.is_empty() {
            return;
        }
        let m = self.species;
        for k in k0..self.next {
            self.busy[k * m..(k + 1) * m].copy_from_slice(&busy[..m]);
        }
    }

    /// Start a new trial (reuses the buffer).
    pub fn reset(&mut self) {
        self.next = 0;
    }

    /// Number of grid points recorded so far.
    pub fn recorded(&self) -> usize {
        self.next
    }

    /// Number of grid points.
    pub fn len(&self) -> usize {
        self.grid.len()
    }

    /// Whether the grid is empty.
    pub fn is_empty(&self) -> bool {
        self.grid.is_empty()
    }

    /// Record `state` at every grid time strictly before `t` not yet recorded.
    #[inline]
    pub fn before(&mut self, t: f64, state: &[i64]) {
        if !(self.next_time() < t) {
            return;
        }
        // Up to 8 species, each row is one fixed-size copy (a copy of a
        // run-time length is a call per row).
        macro_rules! rows {
            ($($m:literal)*) => {
                match self.species {
                    $($m => {
                        let s: &[i64; $m] = state[..$m].try_into().expect("row width");
                        self.before_fixed::<$m>(t, s);
                        return;
                    })*
                    _ => {}
                }
            };
        }
        rows!(1 2 3 4 5 6 7 8);
        while self.next < self.grid.len() && self.grid[self.next] < t {
            let k = self.next;
            self.counts[k * self.species..(k + 1) * self.species]
                .copy_from_slice(&state[..self.species]);
            self.next += 1;
        }
    }

    /// [`Recorder::before`] for exactly `M` species: each row is one fixed-size
    /// copy. Returns [`Recorder::next_time`] afterwards, so that an engine can
    /// keep it in a register and call this only when an event passes it.
    #[inline]
    pub fn before_fixed<const M: usize>(&mut self, t: f64, state: &[i64; M]) -> f64 {
        assert_eq!(M, self.species, "row width");
        let grid = &self.grid[..];
        let start = self.next.min(grid.len());
        let mut k = start;
        let (rows, _) = self.counts.as_chunks_mut::<M>();
        // Rows and grid times zipped: no bounds check per row.
        for (row, &g) in rows[start..grid.len()].iter_mut().zip(&grid[start..]) {
            if !(g < t) {
                break;
            }
            *row = *state;
            k += 1;
        }
        self.next = k;
        grid.get(k).copied().unwrap_or(f64::INFINITY)
    }

    /// [`Recorder::fill`] for exactly `M` species.
    #[inline]
    pub fn fill_fixed<const M: usize>(&mut self, state: &[i64; M]) {
        assert_eq!(M, self.species, "row width");
        let start = self.next.min(self.grid.len());
        let (rows, _) = self.counts.as_chunks_mut::<M>();
        for row in &mut rows[start..self.grid.len()] {
            *row = *state;
        }
        self.next = self.grid.len();
    }

    /// Record `state` at every remaining grid time.
    pub fn fill(&mut self, state: &[i64]) {
        self.before(f64::INFINITY, state);
    }

    /// The next grid time not yet recorded.
    #[inline]
    pub fn next_time(&self) -> f64 {
        self.grid.get(self.next).copied().unwrap_or(f64::INFINITY)
    }
}

/// The result of one trial (its trajectory stays in the [`Recorder`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// Events fired (selected and not discarded by the floor).
    pub events: u64,
    /// Events discarded by the extinction floor.
    pub blocked_events: u64,
    /// Candidates discarded by thinning (Extrande).
    pub thinned: u64,
    /// Why the trial stopped.
    pub stop: StopReason,
    /// First extinction time (reference clock), with `floor = off`.
    pub t_extinct: Option<f64>,
    /// The task that died first.
    pub extinct_task: Option<usize>,
    /// Fraction of the simulated time each task spent at count 1.
    pub time_at_one: Vec<f64>,
    /// The final state.
    pub final_state: Vec<i64>,
    /// Simulation time of the first selected event (diagnostics and tests).
    pub t_first_event: Option<f64>,
    /// Engine-specific counters, named by the engine (e.g.
    /// [`micro::Micro::counter_names`]); empty for the SSA engines.
    pub counters: Vec<u64>,
    /// What stopped a failed trial, where the engine can say more than its
    /// [`StopReason`] (a formula law: the entry, its value and the time).
    pub detail: Option<String>,
}

impl Recorder {
    /// The shared grid.
    pub fn grid_arc(&self) -> std::sync::Arc<Vec<f64>> {
        self.grid.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::Recorder;
    use rand::{Rng, SeedableRng};
    use std::sync::Arc;

    /// The recorder's rows are those of a scan of the grid (the state at
    /// every grid time before the event's), through `before` and
    /// `before_fixed` alike, on even grids (with and without a start at 0,
    /// of one point) and uneven ones, at event times on grid points, either
    /// side of them, between them, past the grid and NaN.
    #[test]
    fn rows_are_those_of_a_scan_of_the_grid() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let grids: Vec<Vec<f64>> = vec![
            (0..1001).map(|k| k as f64 * 0.1).collect(),
            (0..37).map(|k| 2.5 + k as f64 / 3.0).collect(),
            (0..5).map(|k| k as f64).collect(),
            vec![0.0],
            vec![0.0, 0.1, 0.5, 0.6, 3.0, 3.1, 9.0],
            (0..200).map(|k| (k as f64 * 0.01).powi(2)).collect(),
        ];
        for grid in grids {
            let (lo, hi) = (grid[0] - 1.0, grid[grid.len() - 1] + 1.0);
            let mut rec = Recorder::new(Arc::new(grid.clone()), 3);
            for trial in 0..200 {
                rec.reset();
                // The last event time that is a number.
                let mut last = lo;
                let mut want: Vec<[i64; 3]> = Vec::new();
                let mut state = [trial, 0, 0];
                let fill = |want: &mut Vec<[i64; 3]>, t: f64, s: [i64; 3]| {
                    while want.len() < grid.len() && grid[want.len()] < t {
                        want.push(s);
                    }
                };
                loop {
                    let x = match rng.random_range(0..8) {
                        0 => grid[rng.random_range(0..grid.len())],
                        1 => grid[rng.random_range(0..grid.len())].next_up(),
                        2 => grid[rng.random_range(0..grid.len())].next_down(),
                        3 => f64::NAN,
                        _ => last + rng.random::<f64>() * (hi - lo) / 20.0,
                    };
                    // Ascending, as an engine's events are (NaN aside).
                    let t = if x.is_nan() { x } else { x.max(last) };
                    if t >= hi {
                        break;
                    }
                    let next = if rng.random_range(0..2) == 0 {
                        rec.before(t, &state);
                        rec.next_time()
                    } else if rec.next_time() < t {
                        rec.before_fixed(t, &state)
                    } else {
                        rec.next_time()
                    };
                    fill(&mut want, t, state);
                    assert_eq!(rec.recorded(), want.len(), "grid {grid:?} t {t}");
                    assert_eq!(next.to_bits(), rec.next_time().to_bits());
                    state[1] += 1;
                    state[2] = state[1] * 7;
                    if !t.is_nan() {
                        last = t;
                    }
                }
                if trial % 2 == 0 {
                    rec.fill_fixed(&state);
                } else {
                    rec.fill(&state);
                }
                fill(&mut want, f64::INFINITY, state);
                assert_eq!(rec.recorded(), grid.len());
                assert_eq!(rec.counts, want.concat(), "grid {grid:?} trial {trial}");
            }
        }
    }
}
