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
    /// The floor is not part of it. A controlled entry (i, j) whose task i
    /// starts empty, with no exploration into it, is left out: its
    /// `[n_i >= 1]` keeps it at 0 in every trial.
    ///
    /// # Errors
    /// A controlled triadic network, a formula law, or the frozen method,
    /// which the LNA of §13 does not cover.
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
        if let Some(super::Method::Frozen { .. }) = self.control().map(|c| c.method) {
            // The LNA is that of the exact process (§6.3, simulated exactly
            // by Extrande); the frozen rates (AMB-11) follow another one, and
            // its bias would sit beside the trials as if it were noise.
            return Err(Error::invalid(
                "control.method",
                "the LNA (MODEL.md §13) is that of the exact controlled process; this cell's trials freeze Y* between events (\"frozen\", AMB-11), a biased process it does not approximate: set control.method = \"extrande\" in the spec, or in its grid (--set 'grid.control.method=[\"extrande\"]')",
            ));
        }
        let s = self.s;
        let nf = self.n_total as f64;
        // A task that starts empty and that no exploration refills stays
        // empty in every trial: each channel into it has a propensity
        // proportional to its count, but for the controlled entries (i, j),
        // whose `[n_i >= 1]` (§6.3) the density-dependent β of §13 drops.
        // Those entries are identically 0 in the SSA, so they are left out
        // here too (else the mean recruited into the empty task at G y*_i
        // y_j while no trial ever did).
        // Exploration refills a task only from one that is not empty for
        // good itself: the empty tasks no exploration can reach, found by
        // freeing those that a freed task explores into, until none is left.
        let mut stuck: Vec<bool> = self.initial.iter().map(|&c| c == 0).collect();
        loop {
            let freed = self.chans.iter().find_map(|c| match *c {
                Rate::Explore { winner, loser, .. } if stuck[winner] && !stuck[loser] => {
                    Some(winner)
                }
                _ => None,
            });
            match freed {
                Some(i) => stuck[i] = false,
                None => break,
            }
        }
        let mut channels = Vec::with_capacity(self.chans.len());
        for ch in &self.chans {
            if let Rate::Ctrl { i, .. } = *ch {
                if stuck[i] {
                    continue;
                }
            }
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
