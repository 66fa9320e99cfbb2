//! The network of a cell as the linear noise approximation reads it
//! (MODEL.md §13): every channel's propensity `N β(t, y)` on the reference
//! clock, from the same constants the SSA fires with.

use super::{Rate, TaskSsa};
use crate::error::{Error, Result};
use crate::model::lna::{Beta, Channel, LnaSystem};

impl TaskSsa {
    /// The LNA system of this network: pairwise (`c n_w n_l` per unit τ is
    /// `N (N c / s) y_w y_l` per unit t), exploration (`c n_j` is `N (c / s)
    /// y_j`), triadic (the weights over s; the distinct-sampling variant has
    /// the same LNA at leading order) and controlled pairwise entries under
    /// the paper's or the saturated law (gain and cap back in ODE units).
    /// The floor is not part of it.
    ///
    /// # Errors
    /// A controlled triadic network or a formula law, which the LNA of §13
    /// does not cover.
    pub fn lna_system(&self) -> Result<LnaSystem> {
        if self.has_dwell() {
            // The trials run the busy and active robots of §14.1, whose
            // mean field is not §13's: an LNA of the network without the
            // dwell would be the wrong process's.
            return Err(Error::invalid(
                "ssa.dwell",
                "the LNA (MODEL.md §13) covers networks without dwell times; a cell with ssa.dwell runs busy and active robots (§14.1), which it does not approximate",
            ));
        }
        let s = self.s;
        let nf = self.n_total as f64;
        let mut channels = Vec::with_capacity(self.chans.len());
        for ch in &self.chans {
            let (winner, loser, beta) = match *ch {
                Rate::Pair { c, winner, loser } => (
                    winner,
                    loser,
                    Beta::Pair {
                        c: c * nf / s,
                        a: winner,
                        b: loser,
                    },
                ),
                Rate::Explore { c, winner, loser } => {
                    (winner, loser, Beta::Linear { c: c / s, j: loser })
                }
                Rate::Triad { i, l, w } => {
                    let row = self.triad().weights[w..w + self.m]
                        .iter()
                        .map(|v| v / s)
                        .collect();
                    (i, l, Beta::Triad { i, l, w: row })
                }
                Rate::Ctrl { i, j, g, cn, .. } => (
                    i,
                    j,
                    Beta::Ctrl {
                        i,
                        j,
                        g: g / s,
                        k_max: if cn.is_finite() {
                            cn * nf / s
                        } else {
                            f64::INFINITY
                        },
                    },
                ),
                Rate::CtrlExpr { .. } => {
                    return Err(Error::invalid(
                        "control.law",
                        "the LNA covers the paper's and the saturated law; a formula law (\"expression\") has no derivative it can use",
                    ))
                }
                Rate::TriadCtrl { .. } => {
                    return Err(Error::invalid(
                        "ssa.network",
                        "the LNA covers the controlled pairwise network; the controlled triadic one is not part of MODEL.md §13",
                    ))
                }
            };
            channels.push(Channel {
                winner,
                loser,
                beta,
            });
        }
        Ok(LnaSystem {
            m: self.m,
            channels,
            reference: self.control().map(|c| c.reference.clone()),
        })
    }
}
