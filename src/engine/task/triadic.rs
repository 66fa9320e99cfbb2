//! The triadic imitation network (MODEL.md §5) and its controlled form
//! (§6.1 payoffs in §5's channels): construction and the controlled rate.

use super::{Control, Feedback, Net, Rate, TaskSsa, Triad};
use crate::engine::Floor;
use crate::model::Model;

impl TaskSsa {
    /// The triadic imitation network of `model` (MODEL.md §5).
    pub fn triadic(
        model: &Model,
        initial: Vec<i64>,
        s: f64,
        floor: Floor,
        with_replacement: bool,
    ) -> TaskSsa {
        let m = model.m;
        let n_total: i64 = initial.iter().sum();
        let mut weights = Vec::new();
        let mut chans = Vec::new();
        for i in 0..m {
            for l in 0..m {
                if i == l {
                    continue;
                }
                let row: Vec<f64> = (0..m)
                    .map(|j| s * (model.kij(i, j) - model.kij(l, j)).max(0.0))
                    .collect();
                if row.iter().any(|&w| w > 0.0) {
                    chans.push(Rate::Triad {
                        i,
                        l,
                        w: weights.len(),
                    });
                    weights.extend(row);
                }
            }
        }
        let nf = n_total as f64;
        let triadic_norm = if with_replacement {
            1.0 / (nf * nf)
        } else {
            1.0 / ((nf - 1.0) * (nf - 2.0)).max(1.0)
        };
        TaskSsa {
            m,
            n_total,
            initial,
            chans,
            floor,
            s,
            net: Net::Triadic(Triad {
                with_replacement,
                weights,
                norm: triadic_norm,
                g: Vec::new(),
                c: Vec::new(),
                k0: Vec::new(),
                k_max: Vec::new(),
            }),
            feedback: None,
            release: None,
        }
    }

    /// The controlled triadic network: §5's channels with the payoff K^c(t, n/N)
    /// of §6.1. `g` holds the signed gains (ODE units) of the controlled
    /// entries, `controlled` their mask; the other entries of `model` stay
    /// fixed. In counts, `n_i n_l (K^c_ij - K^c_lj) = n_l A_ij - n_i A_lj` with
    /// `A_ij = g_ij (N Y*_i - n_i)` on controlled entries and `n_i K_ij`
    /// elsewhere, so the 1/Y_i of the controller cancels; `[n_i >= 1]` is
    /// required as in §6.3 (an empty task has no robot to imitate).
    #[allow(clippy::too_many_arguments)]
    pub fn triadic_controlled(
        model: &Model,
        initial: Vec<i64>,
        s: f64,
        floor: Floor,
        with_replacement: bool,
        g: Vec<f64>,
        controlled: Vec<bool>,
        control: Control,
    ) -> TaskSsa {
        let m = model.m;
        let mut t = TaskSsa::triadic(model, initial, s, floor, with_replacement);
        t.chans = (0..m)
            .flat_map(|i| {
                (0..m)
                    .filter(move |&l| l != i)
                    .map(move |l| Rate::TriadCtrl { i, l })
            })
            .collect();
        if let Net::Triadic(tr) = &mut t.net {
            tr.weights.clear();
            tr.k0 = (0..m * m)
                .map(|q| if controlled[q] { 0.0 } else { model.k[q] })
                .collect();
            tr.g = g;
            tr.c = controlled;
            tr.k_max = control.k_max.clone();
        }
        t.feedback = Some(Feedback::new(control, s, t.n_total as f64, &t.chans));
        t
    }

    /// `sum_j (n_l A_ij - n_i A_lj)_+ w_j` for the controlled triadic channel,
    /// at `ystar` or (with `bounds`) its maximum over the box `[lo, hi]`.
    #[inline]
    pub(super) fn triad_ctrl(
        &self,
        i: usize,
        l: usize,
        n: &[i64],
        ystar: &[f64],
        bounds: Option<(&[f64], &[f64])>,
    ) -> f64 {
        if n[i] < 1 || n[l] < 1 {
            return 0.0;
        }
        let m = self.m;
        let nf = self.n_total as f64;
        let (ni, nl) = (n[i] as f64, n[l] as f64);
        let tr = self.triad();
        let distinct = !tr.with_replacement;
        let pick_y = |q: usize, coef: f64| -> f64 {
            match bounds {
                None => ystar[q],
                Some((lo, hi)) => {
                    if coef > 0.0 {
                        hi[q]
                    } else {
                        lo[q]
                    }
                }
            }
        };
        let mut acc = 0.0;
        for (j, &nj) in n.iter().enumerate().take(m) {
            let w = if distinct {
                nj - (j == i) as i64 - (j == l) as i64
            } else {
                nj
            };
            if w <= 0 {
                continue;
            }
            // x = n_l A_ij - n_i A_lj = c0 + ci Y*_i + cl Y*_l
            let (mut c0, mut ci, mut cl) = (0.0, 0.0, 0.0);
            let qi = i * m + j;
            if tr.c[qi] {
                ci += nl * tr.g[qi] * nf;
                c0 -= nl * tr.g[qi] * ni;
            } else {
                c0 += nl * ni * tr.k0[qi];
            }
            let ql = l * m + j;
            if tr.c[ql] {
                cl -= ni * tr.g[ql] * nf;
                c0 += ni * tr.g[ql] * nl;
            } else {
                c0 -= ni * nl * tr.k0[ql];
            }
            let (yi, yl) = (pick_y(i, ci), pick_y(l, cl));
            let mut x = c0 + ci * yi + cl * yl;
            if !tr.k_max.is_empty() {
                // law = "saturated": A_qj = n_q K^c_qj is clipped to
                // [-k_max n_q, k_max n_q]. Clipping is monotone, so the
                // maximum over the box still takes Y* where it was taken
                // above; where neither entry clips, x is the paper's.
                let clip = |q: usize, e: usize, y: f64| -> (f64, bool) {
                    let nq = n[q] as f64;
                    let raw = tr.g[e] * (nf * y - nq);
                    let cap = tr.k_max[e] * nq;
                    (raw.clamp(-cap, cap), raw.abs() > cap)
                };
                let (a_ij, c_ij) = if tr.c[qi] {
                    clip(i, qi, yi)
                } else {
                    (ni * tr.k0[qi], false)
                };
                let (a_lj, c_lj) = if tr.c[ql] {
                    clip(l, ql, yl)
                } else {
                    (nl * tr.k0[ql], false)
                };
                if c_ij || c_lj {
                    x = nl * a_ij - ni * a_lj;
                }
            }
            if x > 0.0 {
                acc += x * w as f64;
            }
        }
        self.s * acc * tr.norm
    }
}
