//! Arena and motion (MODEL.md §7.1): initial placement, the fused move and
//! counting sort of a step, the walls, rotational noise and `d_prev`.

use super::observer::MicroObserver;
use super::scratch::MicroScratch;
use super::spec::{MicroSpec, Motion, Walls};
use super::Micro;
use crate::error::{Error, Result};
use crate::rng::{open01, unit01, TrialRng};
use std::f64::consts::PI;

/// Motion with a state per robot (MODEL.md §14.2), kept by robot identity
/// in `MicroScratch::walk_left` and `walk_to`.
/// * `Levy`: a run continues (reflected by the walls like a ballistic
///   robot) until its length is spent, checked at the end of each step;
///   then a uniform new heading and a new length `l_min U^(-1/alpha)`. The
///   first runs are drawn fresh at the start (not the stationary residual).
/// * `Waypoint`: straight to a uniform point of the arena at speed v, where
///   it stops (within the step) and pauses for `pause`, then the next point;
///   the walls are never reached. The trial starts with every robot moving
///   to its first point. A pausing robot's velocity is 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Walk {
    Levy { alpha: f64, l_min: f64 },
    Waypoint { pause: f64 },
}

impl Walk {
    /// The motion of `spec`, checked against its keys (`d_theta` is the
    /// rotational noise).
    ///
    /// # Errors
    /// A rotational noise the motion does not have, or a parameter out of
    /// range (of any motion: they are checked, and ignored, with the
    /// others); the error names the key.
    pub(super) fn of(spec: &MicroSpec, d_theta: f64) -> Result<Option<Walk>> {
        let motion = spec.motion.unwrap_or(if d_theta > 0.0 {
            Motion::Crw
        } else {
            Motion::Ballistic
        });
        let no_noise = |name: &str| -> Result<()> {
            if d_theta > 0.0 {
                return Err(Error::invalid(
                    "micro.rotational_noise",
                    format!(
                        "motion = \"{name}\" has no rotational noise (that is motion = \"crw\")"
                    ),
                ));
            }
            Ok(())
        };
        let positive = |key: &str, v: Option<f64>, default: f64, zero_ok: bool| -> Result<f64> {
            let x = v.unwrap_or(default);
            if x.is_finite() && (x > 0.0 || (zero_ok && x == 0.0)) {
                Ok(x)
            } else {
                Err(Error::invalid(
                    format!("micro.{key}"),
                    format!(
                        "must be {} and finite, got {x}",
                        if zero_ok { ">= 0" } else { "positive" }
                    ),
                ))
            }
        };
        // Checked under every motion (so that one spec can sweep
        // micro.motion), used by their own.
        let alpha = positive("levy_exponent", spec.levy_exponent, 1.5, false)?;
        let l_min = positive("levy_min_run", spec.levy_min_run, 1.0, false)?;
        let pause = positive("waypoint_pause", spec.waypoint_pause, 1.0, true)?;
        match motion {
            Motion::Ballistic => {
                no_noise("ballistic")?;
                Ok(None)
            }
            Motion::Crw => {
                if !(d_theta > 0.0) {
                    return Err(Error::invalid(
                        "micro.motion",
                        "\"crw\" needs rotational_noise > 0 (the rotational diffusion D_theta)",
                    ));
                }
                Ok(None)
            }
            Motion::Levy => {
                no_noise("levy")?;
                Ok(Some(Walk::Levy { alpha, l_min }))
            }
            Motion::Waypoint => {
                no_noise("waypoint")?;
                Ok(Some(Walk::Waypoint { pause }))
            }
        }
    }

    /// A Lévy run's length.
    #[inline]
    fn run(alpha: f64, l_min: f64, rng: &mut TrialRng) -> f64 {
        l_min * open01(rng).powf(-1.0 / alpha)
    }
}

/// A uniform heading at speed `v`.
#[inline]
fn heading(v: f64, rng: &mut TrialRng) -> [f32; 2] {
    let (s, c) = (2.0 * PI * unit01(rng)).sin_cos();
    [(v * c) as f32, (v * s) as f32]
}

impl Micro {
    /// Uniform positions and headings; tasks a uniformly random permutation
    /// of the initial counts (§7.1).
    pub(super) fn init_robots(&self, rng: &mut TrialRng, sc: &mut MicroScratch) {
        let n = self.n_total;
        for a in 0..n {
            let x = self.lx * unit01(rng);
            let y = self.ly * unit01(rng);
            sc.pos[a] = [x, y];
            sc.vel[a] = heading(self.v, rng);
        }
        if let Some((_, rho)) = self.collisions {
            // Bodies do not overlap at the start: a robot placed within two
            // body radii of an earlier one is placed again (random
            // sequential placement; the packing is checked at the cell's
            // construction, so this ends; after 10^5 tries the last stays).
            let d2min = 4.0 * rho * rho;
            for a in 1..n {
                for _ in 0..100_000 {
                    let p = sc.pos[a];
                    let clash = sc.pos[..a].iter().any(|q| {
                        let (dx, dy) = (p[0] - q[0], p[1] - q[1]);
                        dx * dx + dy * dy < d2min
                    });
                    if !clash {
                        break;
                    }
                    sc.pos[a] = [self.lx * unit01(rng), self.ly * unit01(rng)];
                }
            }
        }
        let mut a = 0;
        for (t, &c) in self.initial.iter().enumerate() {
            for _ in 0..c {
                sc.task[a] = t as u8;
                a += 1;
            }
        }
        for i in (1..n).rev() {
            let j = ((unit01(rng) * (i + 1) as f64) as usize).min(i);
            sc.task.swap(i, j);
        }
        // Identities are layout indices at the start.
        match self.walk {
            None => {}
            Some(Walk::Levy { alpha, l_min }) => {
                sc.walk_left.clear();
                sc.walk_left
                    .extend((0..n).map(|_| Walk::run(alpha, l_min, rng)));
            }
            Some(Walk::Waypoint { .. }) => {
                sc.walk_left.clear();
                sc.walk_left.resize(n, 0.0);
                sc.walk_to.clear();
                for a in 0..n {
                    let to = [self.lx * unit01(rng), self.ly * unit01(rng)];
                    sc.walk_to.push(to);
                    sc.vel[a] = toward(sc.pos[a], to, self.v);
                }
            }
        }
    }

    /// One step of a random-waypoint robot from `p` (identity `id`): its
    /// new position and velocity.
    #[inline]
    fn waypoint_step(
        &self,
        pause: f64,
        id: usize,
        p: [f64; 2],
        rng: &mut TrialRng,
        left: &mut [f64],
        to: &mut [[f64; 2]],
    ) -> ([f64; 2], [f32; 2]) {
        if left[id] > 0.0 {
            // Pausing.
            left[id] -= self.dt;
            if left[id] > 1e-9 * self.dt {
                return (p, [0.0; 2]);
            }
            left[id] = 0.0;
            to[id] = [self.lx * unit01(rng), self.ly * unit01(rng)];
            return (p, toward(p, to[id], self.v));
        }
        let t = to[id];
        let (dx, dy) = (t[0] - p[0], t[1] - p[1]);
        let dist = (dx * dx + dy * dy).sqrt();
        let step = self.v * self.dt;
        if dist > step {
            let k = step / dist;
            return ([p[0] + k * dx, p[1] + k * dy], toward(p, t, self.v));
        }
        // Arrived within the step: pause there (or go on at once).
        if pause > 0.0 {
            left[id] = pause;
            (t, [0.0; 2])
        } else {
            to[id] = [self.lx * unit01(rng), self.ly * unit01(rng)];
            (t, toward(t, to[id], self.v))
        }
    }

    /// One fused pass: lay the robots out by the bins of their positions at
    /// the start of the step (a stable counting sort; `hist` holds the bin
    /// counts), move them (walls, noise) and count the bins of their new
    /// positions for the next step.
    /// With an active observer the robots' identities move with them.
    /// Under `busy_motion = "stop"` a robot busy at step `step` stays where
    /// it is (its heading kept, no noise drawn).
    pub(super) fn move_scatter<O: MicroObserver>(
        &self,
        step: u64,
        rng: &mut TrialRng,
        sc: &mut MicroScratch,
    ) {
        let n = self.n_total;
        let nb = self.n_bins();
        let (lx, ly, dt) = (self.lx, self.ly, self.dt);
        let store_prev = self.store_prev();
        let track = self.tracks_ids::<O>();
        let MicroScratch {
            pos,
            vel,
            task,
            pos2,
            vel2,
            task2,
            hist,
            start,
            prev,
            ids,
            ids2,
            free_at,
            walk_left,
            walk_to,
            ..
        } = sc;
        let stop_busy = self.busy_stop && self.dwell.is_some();
        let hist = &mut hist[..nb];
        let start = &mut start[..nb + 1];
        // start[b + 1] = first slot of bin b (the write cursor).
        let mut acc = 0u32;
        start[0] = 0;
        for b in 0..nb {
            start[b + 1] = acc;
            acc += hist[b];
            hist[b] = 0;
        }
        let (p1, v1, t1) = (&pos[..n], &vel[..n], &task[..n]);
        let (p2, v2, t2) = (&mut pos2[..n], &mut vel2[..n], &mut task2[..n]);
        let pr = &mut prev[..n];
        let mut spare: Option<f64> = None;
        for a in 0..n {
            let [x0, y0] = p1[a];
            let t = t1[a];
            let b = self.bin_of([x0, y0], t) as usize;
            let d = start[b + 1] as usize;
            start[b + 1] += 1;
            let [mut vx, mut vy] = v1[a].map(f64::from);
            if stop_busy && free_at[ids[a] as usize] > step {
                if store_prev {
                    pr[d] = [x0, y0];
                }
                p2[d] = [x0, y0];
                v2[d] = v1[a];
                t2[d] = t;
                ids2[d] = ids[a];
                hist[b] += 1;
                continue;
            }
            if let Some(Walk::Waypoint { pause }) = self.walk {
                let id = ids[a] as usize;
                let (p, v) = self.waypoint_step(pause, id, [x0, y0], rng, walk_left, walk_to);
                if store_prev {
                    pr[d] = [x0, y0];
                }
                p2[d] = p;
                v2[d] = v;
                t2[d] = t;
                ids2[d] = ids[a];
                hist[self.bin_of(p, t) as usize] += 1;
                continue;
            }
            let mut x = x0 + vx * dt;
            let mut y = y0 + vy * dt;
            match self.walls {
                Walls::Specular => {
                    (x, vx) = reflect(x, vx, lx);
                    (y, vy) = reflect(y, vy, ly);
                }
                Walls::PaperRot90 => {
                    if x < 0.0 || x > lx || y < 0.0 || y > ly {
                        (x, y, vx, vy) = rot90(x, y, vx, vy, lx, ly);
                    }
                }
            }
            if self.noise_sd > 0.0 {
                let z = match spare.take() {
                    Some(z) => z,
                    None => {
                        let (u1, u2) = (open01(rng), unit01(rng));
                        let rad = (-2.0 * u1.ln()).sqrt();
                        let (s, c) = (2.0 * PI * u2).sin_cos();
                        spare = Some(rad * s);
                        rad * c
                    }
                };
                let (s, c) = (self.noise_sd * z).sin_cos();
                let (nvx, nvy) = (c * vx - s * vy, s * vx + c * vy);
                let norm = self.v / (nvx * nvx + nvy * nvy).sqrt();
                vx = nvx * norm;
                vy = nvy * norm;
            }
            if let Some(Walk::Levy { alpha, l_min }) = self.walk {
                // The run's length is spent at the end of a step: a new
                // heading (the wall's reflection already applied).
                let id = ids[a] as usize;
                walk_left[id] -= self.v * dt;
                if walk_left[id] <= 0.0 {
                    [vx, vy] = heading(self.v, rng).map(f64::from);
                    walk_left[id] = Walk::run(alpha, l_min, rng);
                }
            }
            debug_assert!((0.0..=lx).contains(&x) && (0.0..=ly).contains(&y));
            if store_prev {
                pr[d] = [x0, y0];
            }
            p2[d] = [x, y];
            v2[d] = [vx as f32, vy as f32];
            t2[d] = t;
            if track {
                ids2[d] = ids[a];
            }
            hist[self.bin_of([x, y], t) as usize] += 1;
        }
        std::mem::swap(pos, pos2);
        std::mem::swap(vel, vel2);
        std::mem::swap(task, task2);
        if track {
            std::mem::swap(ids, ids2);
        }
        // The switch stamps are per layout index and only compared within a
        // step, after this pass: stale stamps hold earlier step numbers.
    }

    /// Whether `d_prev` needs stored positions: specular ballistic motion is
    /// time-reversible, so the start of the step is `reflect(x - v dt)`,
    /// unless a busy robot stood still (`busy_motion = "stop"`: reversing a
    /// step it never made put it elsewhere, and a stopped pair "crossed"
    /// step after step).
    pub(super) fn store_prev(&self) -> bool {
        self.walls != Walls::Specular
            || self.noise_sd > 0.0
            || self.walk.is_some()
            || self.collisions.is_some()
            || (self.busy_stop && self.dwell.is_some())
    }

    /// The position of robot `a` at the start of the step.
    #[inline]
    pub(super) fn prev_of(
        &self,
        a: usize,
        pos: &[[f64; 2]],
        vel: &[[f32; 2]],
        prev: &[[f64; 2]],
    ) -> [f64; 2] {
        if self.store_prev() {
            prev[a]
        } else {
            let [x, y] = pos[a];
            let [vx, vy] = vel[a].map(f64::from);
            [
                reflect(x - vx * self.dt, vx, self.lx).0,
                reflect(y - vy * self.dt, vy, self.ly).0,
            ]
        }
    }
}

/// The velocity from `p` toward `t` at speed `v` (0 at `t`).
#[inline]
fn toward(p: [f64; 2], t: [f64; 2], v: f64) -> [f32; 2] {
    let (dx, dy) = (t[0] - p[0], t[1] - p[1]);
    let dist = (dx * dx + dy * dy).sqrt();
    if dist > 0.0 {
        [(v * dx / dist) as f32, (v * dy / dist) as f32]
    } else {
        [0.0; 2]
    }
}

/// A specular wall on `[0, l]` (one coordinate, at most one reflection:
/// `v dt < l / 2`): the position reflected back inside and the velocity
/// component negated. Applied to `x - v dt` it also undoes a step.
#[inline]
pub(super) fn reflect(x: f64, v: f64, l: f64) -> (f64, f64) {
    if x < 0.0 {
        (-x, -v)
    } else if x > l {
        (2.0 * l - x, -v)
    } else {
        (x, v)
    }
}

/// The `paper_rot90` wall (AMB-12): clamp the position onto the walls it
/// crossed and turn the heading by +pi/2 or -pi/2, whichever points inward
/// for every wall touched; reverse it if neither does.
pub(super) fn rot90(x: f64, y: f64, vx: f64, vy: f64, lx: f64, ly: f64) -> (f64, f64, f64, f64) {
    let nxw = if x < 0.0 {
        1.0
    } else if x > lx {
        -1.0
    } else {
        0.0
    };
    let nyw = if y < 0.0 {
        1.0
    } else if y > ly {
        -1.0
    } else {
        0.0
    };
    let inward =
        |ux: f64, uy: f64| (nxw == 0.0 || ux * nxw > 0.0) && (nyw == 0.0 || uy * nyw > 0.0);
    let (x, y) = (x.clamp(0.0, lx), y.clamp(0.0, ly));
    if inward(-vy, vx) {
        (x, y, -vy, vx)
    } else if inward(vy, -vx) {
        (x, y, vy, -vx)
    } else {
        (x, y, -vx, -vy)
    }
}
