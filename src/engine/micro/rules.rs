//! Interaction rules (MODEL.md §7.2): whether a pair within its radius
//! fires, one [`Interact`] type per rule (crossing, proximity, doi), and the
//! queueing of a firing pair.

use super::radii::{PairEval, RadiusRule};
use super::spec::Interaction;
use super::Micro;
use crate::rng::{unit01, TrialRng};

/// One firing pair: robot `loser` (task `lt`) is to become `wt`, met robot
/// `other` (task `wt`).
#[derive(Debug, Clone, Copy)]
pub(super) struct Fire {
    pub(super) loser: u32,
    pub(super) other: u32,
    pub(super) lt: u8,
    pub(super) wt: u8,
}

impl Micro {
    /// Robots `a` and `b` within the pair's radius (`dn2`, the squared
    /// distance now): the interaction rule decides, and a switch is queued in
    /// `fire` (the robot of the losing task becomes the winning task).
    #[inline(always)]
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    pub(super) fn meet<C: RadiusRule, I: Interact>(
        &self,
        pe: &PairEval,
        a: usize,
        b: usize,
        dn2: f64,
        (pos, vel, prev, task): (&[[f64; 2]], &[[f32; 2]], &[[f64; 2]], &[u8]),
        rng: &mut TrialRng,
        fire: &mut Vec<Fire>,
    ) {
        let dp2 = || {
            let pb = self.prev_of(b, pos, vel, prev);
            let pa = self.prev_of(a, pos, vel, prev);
            let (ex, ey) = (pb[0] - pa[0], pb[1] - pa[1]);
            ex * ex + ey * ey
        };
        if let Some(s) = C::choose::<I>(self, pe, dn2, dp2, rng) {
            let (loser, other) = if task[a] == s.loser { (a, b) } else { (b, a) };
            fire.push(Fire {
                loser: loser as u32,
                other: other as u32,
                lt: s.loser,
                wt: s.winner,
            });
        }
    }
}

/// An interaction rule (MODEL.md §7.2): whether a pair within its radius
/// fires. One type per rule, chosen once per cell with the radius rule
/// ([`RadiusRule::choose`] asks it), so that the pair loops are compiled for
/// one rule; a new rule is one more type here (and its name in
/// [`Interaction`]).
pub(super) trait Interact {
    /// The rule this type implements.
    const KIND: Interaction;
    /// Whether the rule looks at `d_prev`.
    const NEEDS_PREV: bool;

    /// One radius (consistent calibration): whether a pair within squared
    /// radius `r2` fires; `dp2` gives `d_prev^2`.
    fn fires(m: &Micro, r2: f64, dp2: impl Fn() -> f64, rng: &mut TrialRng) -> bool;

    /// Per-channel radii (paper calibration): whether a channel of squared
    /// radius `r2` that holds the pair now qualifies, given `d_prev^2 = dp`
    /// (0 when [`Interact::NEEDS_PREV`] is false).
    fn passes(dp: f64, r2: f64) -> bool;

    /// Per-channel radii: whether a pair with a qualifying channel fires
    /// (drawn once per pair, after the channels qualified).
    fn after_qualifying(m: &Micro, rng: &mut TrialRng) -> bool;
}

/// `crossing`: first contact, fire when `d_prev >= r_now > d_now`.
pub(super) struct Crossing;

/// `proximity`: the paper's, fire every step while `d_now < r_now`.
pub(super) struct Proximity;

/// `doi`: while `d_now < r`, fire with probability `1 - exp(-lambda_D dt)`.
pub(super) struct Doi;

impl Interact for Crossing {
    const KIND: Interaction = Interaction::Crossing;
    const NEEDS_PREV: bool = true;
    #[inline(always)]
    fn fires(_: &Micro, r2: f64, dp2: impl Fn() -> f64, _: &mut TrialRng) -> bool {
        dp2() >= r2
    }
    #[inline(always)]
    fn passes(dp: f64, r2: f64) -> bool {
        dp >= r2
    }
    #[inline(always)]
    fn after_qualifying(_: &Micro, _: &mut TrialRng) -> bool {
        true
    }
}

impl Interact for Proximity {
    const KIND: Interaction = Interaction::Proximity;
    const NEEDS_PREV: bool = false;
    #[inline(always)]
    fn fires(_: &Micro, _: f64, _: impl Fn() -> f64, _: &mut TrialRng) -> bool {
        true
    }
    #[inline(always)]
    fn passes(_: f64, _: f64) -> bool {
        true
    }
    #[inline(always)]
    fn after_qualifying(_: &Micro, _: &mut TrialRng) -> bool {
        true
    }
}

impl Interact for Doi {
    const KIND: Interaction = Interaction::Doi;
    const NEEDS_PREV: bool = false;
    #[inline(always)]
    fn fires(m: &Micro, _: f64, _: impl Fn() -> f64, rng: &mut TrialRng) -> bool {
        unit01(rng) < m.p_doi
    }
    #[inline(always)]
    fn passes(_: f64, _: f64) -> bool {
        true
    }
    #[inline(always)]
    fn after_qualifying(m: &Micro, rng: &mut TrialRng) -> bool {
        unit01(rng) < m.p_doi
    }
}
