//! The only indicatif code: progress on stderr. In a terminal, a bar that
//! fits its width; elsewhere (a cluster job's log), a plain line every 10 s or
//! every 10% of the trials; nothing with `--quiet`.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// Seconds between two plain progress lines.
const LINE_EVERY: Duration = Duration::from_secs(10);

/// A progress reporter for trials.
pub struct Progress {
    mode: Mode,
}

enum Mode {
    Bar(ProgressBar),
    Lines(Lines),
    Quiet,
}

/// Plain lines for a log: the count, and when (and at which tenth) the last
/// line was printed.
struct Lines {
    total: u64,
    done: AtomicU64,
    start: Instant,
    last: Mutex<(Instant, u64)>,
}

impl Lines {
    fn inc(&self, n: u64) {
        let done = self.done.fetch_add(n, Ordering::Relaxed) + n;
        let tenth = done.saturating_mul(10) / self.total.max(1);
        let Ok(mut last) = self.last.try_lock() else {
            return; // another worker is printing
        };
        let now = Instant::now();
        // The last line is `finish`'s.
        if done < self.total && (tenth > last.1 || now.duration_since(last.0) >= LINE_EVERY) {
            *last = (now, tenth);
            drop(last);
            eprintln!("{}", line(done, self.total, now.duration_since(self.start)));
        }
    }
}

/// "progress: 4500/90000 trials (5.0%), 1234 trials/s, ETA 70 s".
fn line(done: u64, total: u64, elapsed: Duration) -> String {
    let s = elapsed.as_secs_f64().max(1e-9);
    let rate = done as f64 / s;
    let eta = if rate > 0.0 {
        format!("{:.0} s", total.saturating_sub(done) as f64 / rate)
    } else {
        "unknown".into()
    };
    format!(
        "progress: {done}/{total} trials ({:.1}%), {rate:.0} trials/s, ETA {eta}",
        100.0 * done as f64 / total.max(1) as f64
    )
}

impl Progress {
    /// Progress for `total` trials.
    pub fn new(total: u64, quiet: bool) -> Progress {
        let mode = if quiet || total == 0 {
            Mode::Quiet
        } else if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template("{wide_bar} {pos}/{len} trials  {rate}  ETA {eta}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .with_key("rate", |s: &ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0}/s", s.per_sec());
                    }),
            );
            bar.set_draw_target(ProgressDrawTarget::stderr());
            Mode::Bar(bar)
        } else {
            let now = Instant::now();
            Mode::Lines(Lines {
                total,
                done: AtomicU64::new(0),
                start: now,
                last: Mutex::new((now, 0)),
            })
        };
        Progress { mode }
    }

    /// Count finished trials.
    pub fn inc(&self, n: u64) {
        match &self.mode {
            Mode::Bar(b) => b.inc(n),
            Mode::Lines(l) => l.inc(n),
            Mode::Quiet => {}
        }
    }

    /// Remove the bar, or print the last line.
    pub fn finish(&self) {
        match &self.mode {
            Mode::Bar(b) => b.finish_and_clear(),
            Mode::Lines(l) => {
                let done = l.done.load(Ordering::Relaxed);
                eprintln!("{}", line(done, l.total, l.start.elapsed()));
            }
            Mode::Quiet => {}
        }
    }
}

/// Progress of `ensemble tune`: in a terminal, a bar over the budget of
/// evaluations with the incumbent as its message; elsewhere, one line per
/// evaluation (the candidate and the incumbent); nothing with `--quiet`.
pub struct TuneProgress {
    bar: Option<ProgressBar>,
    quiet: bool,
}

impl TuneProgress {
    /// Progress over `budget` evaluations.
    pub fn new(budget: u64, quiet: bool) -> TuneProgress {
        let bar = (!quiet && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::new(budget);
            bar.set_style(
                ProgressStyle::with_template("{bar:30} {pos}/{len} evaluations  best {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            bar.set_draw_target(ProgressDrawTarget::stderr());
            bar
        });
        TuneProgress { bar, quiet }
    }

    /// `done` evaluations so far; `line` describes the last, `incumbent`
    /// the best so far.
    pub fn update(&self, done: u64, line: &str, incumbent: &str) {
        match &self.bar {
            Some(b) => {
                b.set_position(done);
                b.set_message(incumbent.to_string());
            }
            None if !self.quiet => eprintln!("{line}"),
            None => {}
        }
    }

    /// Remove the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plain_line_reads_well() {
        assert_eq!(
            line(4500, 90000, Duration::from_secs_f64(4500.0 / 1234.0)),
            "progress: 4500/90000 trials (5.0%), 1234 trials/s, ETA 69 s"
        );
    }
}
