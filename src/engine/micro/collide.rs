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
//! moves more than `2 v dt` in a step (the engine's search margin).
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
        let mut shift = std::mem::take(&mut sc.coll_shift);
        shift.clear();
        shift.resize(n, [0.0; 2]);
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
                    let want = [shift[r][0] + sgn * push * nx, shift[r][1] + sgn * push * ny];
                    let len = (want[0] * want[0] + want[1] * want[1]).sqrt();
                    let k = if len > cap { cap / len } else { 1.0 };
                    let step = [want[0] * k - shift[r][0], want[1] * k - shift[r][1]];
                    shift[r] = [want[0] * k, want[1] * k];
                    pos[r] = [
                        (pos[r][0] + step[0]).clamp(0.0, self.lx),
                        (pos[r][1] + step[1]).clamp(0.0, self.ly),
                    ];
                }
            }
        }
        sc.comm_pairs = pairs;
        sc.coll_shift = shift;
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
