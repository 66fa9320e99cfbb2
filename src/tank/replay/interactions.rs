//! Encounter statistics of a replayed log: the poses resampled on a fine
//! grid, and per radius and task pair the exposure, switches and encounters
//! from which the realised per-pair rates follow.

use super::{initial_tasks, log_time_of};
use crate::interactions::{ContactTally, InteractionRow, RateTally};
use crate::tank::log::TankLog;

/// Positions of every agent on the clock `0, h, 2h, ..` up to `t_end`,
/// linearly interpolated between pose samples by measurement time
/// (`header.stamp`); `None` before an agent's first sample or more than one
/// step after its last. One step at a time: a table of every step held
/// steps x agents slots (9.6 GB for 200 agents over 10^5 s of a 47 KB log).
struct Resampler {
    /// Per agent: (time, x, y) by time, and the sample at or before the
    /// last step asked for.
    tracks: Vec<Vec<(f64, f64, f64)>>,
    at: Vec<usize>,
    steps: usize,
    h: f64,
}

impl Resampler {
    fn new(log: &TankLog, t_end: f64, h: f64) -> Resampler {
        let n = log.n();
        let tracks = log
            .poses
            .iter()
            .take(n)
            .map(|track| {
                let mut pts: Vec<(f64, f64, f64)> = track
                    .iter()
                    .map(|p| {
                        (
                            (p.stamp_ns as i128 - log.t0_ns as i128) as f64 / 1e9,
                            p.x,
                            p.y,
                        )
                    })
                    .collect();
                pts.sort_by(|p, q| p.0.total_cmp(&q.0));
                pts
            })
            .collect();
        Resampler {
            tracks,
            at: vec![0; n],
            steps: (t_end / h + 1e-9).floor() as usize + 1,
            h,
        }
    }

    /// The positions at step `k` (asked for in increasing order) into `row`.
    fn step(&mut self, k: usize, row: &mut [Option<[f64; 2]>]) {
        let t = k as f64 * self.h;
        row.fill(None);
        for ((pts, j), slot) in self.tracks.iter().zip(&mut self.at).zip(row.iter_mut()) {
            while *j + 1 < pts.len() && pts[*j + 1].0 <= t {
                *j += 1;
            }
            let Some(&p) = pts.get(*j) else { continue };
            if p.0 > t {
                continue;
            }
            *slot = match pts.get(*j + 1) {
                Some(&q) if q.0 > p.0 => {
                    let w = (t - p.0) / (q.0 - p.0);
                    Some([p.1 + w * (q.1 - p.1), p.2 + w * (q.2 - p.2)])
                }
                Some(_) => Some([p.1, p.2]),
                None if t - p.0 <= self.h => Some([p.1, p.2]),
                None => None,
            };
        }
    }
}

/// Interaction statistics of one log on [0, t_end] (see the module docs),
/// with positions sampled every `h` seconds.
pub fn interaction_stats(log: &TankLog, t_end: f64, radii: &[f64], h: f64) -> Vec<InteractionRow> {
    let m = log.m();
    let n = log.n();
    let end = log_time_of(log, t_end);
    // Mass-action part: switches and exposure per ordered (from, to).
    let mut rates = RateTally::new(m);
    let mut c = log.experiment.initial_counts.clone();
    let mut t_prev = 0.0;
    for ch in &log.changes {
        if ch.log_time_ns as i128 > end {
            break;
        }
        let t = log.t_s(ch.log_time_ns);
        rates.expose(&c, t - t_prev);
        t_prev = t;
        rates.switched(ch.from, ch.to);
        c[ch.from] -= 1;
        c[ch.to] += 1;
    }
    rates.expose(&c, (t_end - t_prev).max(0.0));

    // Encounters on the contact clock.
    let mut poses = Resampler::new(log, t_end, h);
    let steps = poses.steps;
    let mut row = vec![None; n];
    let mut task_now = initial_tasks(log);
    let nr = radii.len();
    let mut contacts = vec![ContactTally::new(m); nr];
    let mut was_within = vec![false; nr * n * n];
    let mut next = 0usize;
    let mut switched: Vec<(usize, usize, usize)> = Vec::new();
    let mut d2 = vec![f64::NAN; n * n];
    for k in 0..steps {
        let thr = log_time_of(log, k as f64 * h).min(end);
        // The switches since the last sample are judged at this sample.
        switched.clear();
        while let Some(ch) = log.changes.get(next) {
            if ch.log_time_ns as i128 > thr {
                break;
            }
            switched.push((ch.agent, ch.from, ch.to));
            task_now[ch.agent] = ch.to;
            next += 1;
        }
        // Squared distances of this sample, once for every radius (NaN: a
        // pose is missing).
        poses.step(k, &mut row);
        for a in 0..n {
            for b in (a + 1)..n {
                let v = match (row[a], row[b]) {
                    (Some(pa), Some(pb)) => (pa[0] - pb[0]).powi(2) + (pa[1] - pb[1]).powi(2),
                    _ => f64::NAN,
                };
                (d2[a * n + b], d2[b * n + a]) = (v, v);
            }
        }
        for (ri, &r) in radii.iter().enumerate() {
            let r2 = r * r;
            let near = |a: usize, b: usize| -> Option<bool> {
                let v = d2[a * n + b];
                (!v.is_nan()).then_some(v <= r2)
            };
            let tally = &mut contacts[ri];
            for a in 0..n {
                for b in (a + 1)..n {
                    let Some(within) = near(a, b) else { continue };
                    let w = &mut was_within[(ri * n + a) * n + b];
                    let (ta, tb) = (task_now[a], task_now[b]);
                    // Sample k stands for ((k - 1) h, k h], as a micro step
                    // for the one it ends: the sample at 0 adds an
                    // encounter but no time (the contact time covered
                    // [0, t_end + h), and could exceed the exposure).
                    if within && ta != tb && ta < m && tb < m {
                        tally.within(ta, tb, !*w, if k == 0 { 0.0 } else { h });
                    }
                    *w = within;
                }
            }
            for &(a, from, to) in &switched {
                let met = (0..n).any(|b| b != a && task_now[b] == to && near(a, b) == Some(true));
                if met {
                    tally.switched_in_contact(from, to);
                }
            }
        }
    }
    let big_n = n as f64;
    let mut rows = Vec::with_capacity(nr * m * (m.saturating_sub(1)));
    for (ri, &r) in radii.iter().enumerate() {
        for i in 0..m {
            for j in 0..m {
                if i != j {
                    rows.push(crate::interactions::row(
                        &rates,
                        &contacts[ri],
                        i,
                        j,
                        r,
                        big_n,
                    ));
                }
            }
        }
    }
    rows
}
