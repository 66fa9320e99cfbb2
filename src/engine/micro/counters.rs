//! The counters of a micro trial and their column names.

/// What a micro trial counted (columns `micro_<name>` of the trials table;
/// [`crate::engine::micro::Micro::counter_names`] documents each).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MicroCounters {
    /// Steps simulated.
    pub steps: u64,
    /// Firing pairs collected.
    pub fired: u64,
    /// Firing pairs skipped because a robot had already switched.
    pub skipped_switched: u64,
    /// Firing pairs skipped by the extinction floor (and, with exploration,
    /// spontaneous switches the floor blocked).
    pub skipped_floor: u64,
    /// Task-pair evaluations whose target exceeded the cap.
    pub saturated: u64,
    /// Steps with at least one saturated task pair.
    pub saturated_steps: u64,
    /// Channel evaluations under the zero-estimate rule.
    pub zero_estimate: u64,
    /// Pair-steps with `d_now` below the pair's largest radius.
    pub pairs_inside: u64,
    /// Local estimation: pairs within the cap and sensing radii.
    pub candidates: u64,
}

impl MicroCounters {
    /// The column names, in the order of [`MicroCounters::values`].
    pub const NAMES: [&'static str; 9] = [
        "steps",
        "fired",
        "skipped_switched",
        "skipped_floor",
        "saturated",
        "saturated_steps",
        "zero_estimate",
        "pairs_inside",
        "candidates",
    ];

    /// The values, in the order of [`MicroCounters::NAMES`].
    pub fn values(&self) -> [u64; 9] {
        [
            self.steps,
            self.fired,
            self.skipped_switched,
            self.skipped_floor,
            self.saturated,
            self.saturated_steps,
            self.zero_estimate,
            self.pairs_inside,
            self.candidates,
        ]
    }
}
