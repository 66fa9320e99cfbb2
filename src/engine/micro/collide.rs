//! Collision avoidance (MODEL.md §14.2): robots with a body radius rho.
//! After the move of every step, each pair closer than `2 rho`:
//! * `elastic`: if they approach, their velocity components along the line
//!   between them are exchanged, and each velocity is then scaled back to
//!   the speed v (robots keep their cruise speed: the collision turns them);
//!   they are moved apart along that line to `2 rho`, half each;
//! * `repulsive`: no velocity change; each is pushed apart by a quarter of
//!   the overlap (a short-range repulsion that acts over a few steps).
//!
//! The pairs are found on the cell grid (every pair within `2 rho`, once),
//! the elastic separation is repeated up to three times per step for
//! contacts that touch each other, positions are clamped into the arena, and
//! a robot's correction within one step is at most `v dt`, so that no robot
//! moves more than `2 v dt` in a step (the engine's search margin: the
//! stencils of the pair search and the Verlet lists of local estimation
//! miss pairs if a robot goes further). The correction is measured from
//! where the robot was before it (see [`corrected`]), not summed from the
//! pushes it was given: a push that the wall's clamp took back would count
//! as made, and a later push rescaled against that sum could carry the
//! robot beyond `v dt`.
//! Collisions change the layout's bins, so they are counted again.

use super::scratch::MicroScratch;
use super::spec::Collisions;
use super::Micro;

/// Elastic separation passes per step.
const PASSES: usize = 3;

impl Micro {
    /// The step's collisions (after [`Micro::move_scatter`]).
    pub(super) fn collide(&self, sc: &mut MicroScratch) {
        let Some((kind, rho)) = self.collisions else {
            return;
        };
        let n = self.n_total;
        let d2min = 4.0 * rho * rho;
        let cap = self.v * self.dt;
        let mut pairs = std::mem::take(&mut sc.comm_pairs);
        // Where each robot was before the step's corrections.
        let mut origin = std::mem::take(&mut sc.coll_origin);
        origin.clear();
        origin.extend_from_slice(&sc.pos[..n]);
        let passes = if kind == Collisions::Elastic {
            PASSES
        } else {
            1
        };
        for pass in 0..passes {
            pairs.clear();
            self.pairs_within(sc, d2min, |a, b, d2| {
                if d2 < d2min {
                    pairs.push([a as u32, b as u32]);
                }
            });
            if pairs.is_empty() {
                break;
            }
            let (pos, vel) = (&mut sc.pos, &mut sc.vel);
            for &[a, b] in &pairs {
                let (a, b) = (a as usize, b as usize);
                let (dx, dy) = (pos[b][0] - pos[a][0], pos[b][1] - pos[a][1]);
                let d = (dx * dx + dy * dy).sqrt();
                if !(d < 2.0 * rho) {
                    continue;
                }
                // The unit normal from a to b (any, for robots on one spot).
                let (nx, ny) = if d > 0.0 {
                    (dx / d, dy / d)
                } else {
                    (1.0, 0.0)
                };
                if kind == Collisions::Elastic && pass == 0 {
                    let [vax, vay] = vel[a].map(f64::from);
                    let [vbx, vby] = vel[b].map(f64::from);
                    let (va, vb) = (vax * nx + vay * ny, vbx * nx + vby * ny);
                    if va > vb {
                        // Approaching: exchange the normal components.
                        let turn = |vx: f64, vy: f64, from: f64, to: f64| {
                            let (wx, wy) = (vx + (to - from) * nx, vy + (to - from) * ny);
                            let s = (wx * wx + wy * wy).sqrt();
                            if s > 0.0 {
                                [(self.v * wx / s) as f32, (self.v * wy / s) as f32]
                            } else {
                                [(-self.v * nx) as f32, (-self.v * ny) as f32]
                            }
                        };
                        vel[a] = turn(vax, vay, va, vb);
                        vel[b] = turn(vbx, vby, vb, va);
                    }
                }
                let part = if kind == Collisions::Elastic {
                    0.5
                } else {
                    0.25
                };
                let push = part * (2.0 * rho - d);
                for (r, sgn) in [(a, -1.0), (b, 1.0)] {
                    let by = [sgn * push * nx, sgn * push * ny];
                    pos[r] = corrected(pos[r], origin[r], by, cap, [self.lx, self.ly]);
                }
            }
        }
        sc.comm_pairs = pairs;
        sc.coll_origin = origin;
        // The bins of the positions after the collisions: the next layout.
        let MicroScratch {
            pos, task, hist, ..
        } = sc;
        hist.iter_mut().for_each(|c| *c = 0);
        for (p, &t) in pos[..n].iter().zip(&task[..n]) {
            hist[self.bin_of(*p, t) as usize] += 1;
        }
    }
}

/// Robot position `p` pushed by `by`, for a robot that was at `origin`
/// (inside the arena `[0, lx] x [0, ly]`) before the step's corrections: its
/// whole correction `p + by - origin` shortened to at most `cap`, then
/// clamped into the arena. The clamp is the nearest point of the arena,
/// which holds `origin`, so it moves no point further from `origin`: the
/// robot ends within `cap` of `origin` (up to rounding), however many pushes
/// it gets and however many of them the walls take back.
#[inline]
fn corrected(
    p: [f64; 2],
    origin: [f64; 2],
    by: [f64; 2],
    cap: f64,
    [lx, ly]: [f64; 2],
) -> [f64; 2] {
    let want = [p[0] - origin[0] + by[0], p[1] - origin[1] + by[1]];
    let len = (want[0] * want[0] + want[1] * want[1]).sqrt();
    let k = if len > cap { cap / len } else { 1.0 };
    [
        (origin[0] + want[0] * k).clamp(0.0, lx),
        (origin[1] + want[1] * k).clamp(0.0, ly),
    ]
}

#[cfg(test)]
mod tests {
    use super::corrected;
    use crate::rng::{trial_rng, unit01};

    /// A robot on the wall x = 0 pushed into it by `cap`, then twice along
    /// it by `cap` (a crowd pressing it against the wall): it ends within
    /// `cap` of where it was. Summing the pushes as given, the clamp's part
    /// of the first counted as made and the robot ended 1.11 `cap` away.
    #[test]
    fn a_push_the_wall_takes_back_does_not_count() {
        let (cap, arena) = (0.01, [18.0, 18.0]);
        let origin = [0.0, 5.0];
        let mut p = origin;
        for by in [[-cap, 0.0], [0.0, cap], [0.0, cap]] {
            p = corrected(p, origin, by, cap, arena);
            let d = (p[0] - origin[0]).hypot(p[1] - origin[1]);
            assert!(
                d <= cap * (1.0 + 1e-12),
                "{p:?}: {d} from the origin, above {cap}"
            );
            assert!(p[0] >= 0.0, "{p:?} left the arena");
        }
        // The last pushes moved it along the wall by the whole cap.
        assert!((p[1] - 5.0 - cap).abs() < 1e-12 && p[0] == 0.0, "{p:?}");
    }

    /// 200,000 sequences of 1 to 8 pushes of up to `2 cap` in random
    /// directions, from origins in the arena (a third of them on a wall or
    /// in a corner): every position stays in the arena and within `cap` of
    /// its origin.
    #[test]
    fn a_correction_never_exceeds_the_cap() {
        let (cap, arena) = (0.01, [18.0, 12.0]);
        let mut rng = trial_rng(31);
        let mut worst = 0.0f64;
        for q in 0..200_000 {
            let mut origin = [unit01(&mut rng) * arena[0], unit01(&mut rng) * arena[1]];
            match q % 6 {
                0 => origin[0] = 0.0,
                1 => origin[1] = arena[1],
                2 => origin = [arena[0], 0.0],
                _ => {}
            }
            let mut p = origin;
            for _ in 0..1 + q % 8 {
                let (ang, len) = (
                    unit01(&mut rng) * std::f64::consts::TAU,
                    2.0 * cap * unit01(&mut rng),
                );
                p = corrected(p, origin, [len * ang.cos(), len * ang.sin()], cap, arena);
                assert!(
                    (0.0..=arena[0]).contains(&p[0]) && (0.0..=arena[1]).contains(&p[1]),
                    "sequence {q}: {p:?} outside the arena"
                );
                let d = (p[0] - origin[0]).hypot(p[1] - origin[1]);
                assert!(
                    d <= cap * (1.0 + 1e-12),
                    "sequence {q}: {d} from {origin:?}, above {cap}"
                );
                worst = worst.max(d);
            }
        }
        // Corrections do reach the cap (the test can fail).
        assert!(worst > cap * (1.0 - 1e-9), "largest correction {worst}");
    }
}
