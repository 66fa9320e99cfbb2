//! The only indicatif code: a progress bar on stderr, hidden when stderr is
//! not a terminal or when asked to be quiet.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// A progress reporter for trials.
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar for `total` trials.
    pub fn new(total: u64, quiet: bool) -> Progress {
        let bar = ProgressBar::new(total);
        if quiet || !std::io::stderr().is_terminal() {
            bar.set_draw_target(ProgressDrawTarget::hidden());
        } else {
            bar.set_style(
                ProgressStyle::with_template("{bar:40} {pos}/{len} trials  {per_sec}  ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
        }
        Progress { bar }
    }
    /// Count finished trials.
    pub fn inc(&self, n: u64) {
        self.bar.inc(n);
    }
    /// Remove the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}
