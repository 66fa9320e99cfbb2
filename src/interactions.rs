//! Realised interaction rates, the one tally behind the interactions tables
//! of a replayed log (`ensemble replay`) and of a micro sweep.
//!
//! For each ordered pair of tasks (from, to): the switches from -> to, the
//! exposure `∫ n_from n_to dt`, and the mass-action estimate of the per-pair
//! rate `switches / exposure` with its Poisson standard error
//! `sqrt(switches) / exposure`; and, at an interaction radius, the
//! encounters (a from-robot and a to-robot coming within the radius), the
//! time such pairs spend within it, and the switches that happened while the
//! switching robot was within the radius of a robot of its new task. A
//! simulation also adds what the well-mixed model expects
//! ([`RateTally::expect`]), so that realised / target is one division.

/// One row of an interactions table: an ordered pair of tasks at one radius.
#[derive(Debug, Clone, PartialEq)]
pub struct InteractionRow {
    /// Interaction radius (arena units: m for a tank log). A micro trial's
    /// is the task pair's radius in use, averaged over the exposure.
    pub radius_m: f64,
    /// Task of the robot that switches.
    pub from_task: u32,
    /// Task it switches to (the task of the robot it met).
    pub to_task: u32,
    /// Switches from -> to in [0, t_end].
    pub switches: u64,
    /// ∫ n_from n_to dt over [0, t_end] (pair-seconds; pair-units of the
    /// simulation clock for a micro trial).
    pub exposure_pair_s: f64,
    /// switches / exposure: per ordered pair of robots.
    pub rate_per_pair_per_s: f64,
    /// Its Poisson standard error.
    pub rate_per_pair_se: f64,
    /// The rate in ODE units: `N * rate_per_pair / s`, comparable to
    /// `|K_ij|` (s = 1 for a tank log).
    pub rate_ode_per_s: f64,
    /// Encounters between a from-robot and a to-robot within the radius.
    pub encounters: u64,
    /// Time such pairs spent within the radius (pair-seconds).
    pub contact_pair_s: f64,
    /// Switches from -> to while a to-robot was within the radius.
    pub switches_in_contact: u64,
    /// switches_in_contact / contact_pair_s.
    pub rate_in_contact_per_s: f64,
}

/// The mass-action part: switches, exposure and expected switches per
/// ordered pair of tasks `(from, to)`, indexed `from * M + to`.
#[derive(Debug, Clone, Default)]
pub struct RateTally {
    m: usize,
    switches: Vec<u64>,
    exposure: Vec<f64>,
    expected: Vec<f64>,
}

impl RateTally {
    /// An empty tally of `m` tasks.
    pub fn new(m: usize) -> RateTally {
        RateTally {
            m,
            switches: vec![0; m * m],
            exposure: vec![0.0; m * m],
            expected: vec![0.0; m * m],
        }
    }

    /// Add `dt` of exposure at the counts `c`: `c_i c_j dt` to every ordered
    /// pair `i != j`.
    pub fn expose(&mut self, c: &[i64], dt: f64) {
        let m = self.m;
        for i in 0..m {
            for j in 0..m {
                if i != j {
                    self.exposure[i * m + j] += (c[i] * c[j]) as f64 * dt;
                }
            }
        }
    }

    /// One switch from -> to.
    pub fn switched(&mut self, from: usize, to: usize) {
        self.switches[from * self.m + to] += 1;
    }

    /// Add `x` expected switches from -> to.
    pub fn expect(&mut self, from: usize, to: usize, x: f64) {
        self.expected[from * self.m + to] += x;
    }

    /// Switches from -> to.
    pub fn switches(&self, from: usize, to: usize) -> u64 {
        self.switches[from * self.m + to]
    }

    /// Exposure of (from, to).
    pub fn exposure(&self, from: usize, to: usize) -> f64 {
        self.exposure[from * self.m + to]
    }

    /// Expected switches from -> to.
    pub fn expected(&self, from: usize, to: usize) -> f64 {
        self.expected[from * self.m + to]
    }

    /// The realised per-pair rate of (from, to) and its Poisson standard
    /// error; NaN without exposure.
    pub fn rate(&self, from: usize, to: usize) -> (f64, f64) {
        let s = self.switches(from, to) as f64;
        let ex = self.exposure(from, to);
        if ex > 0.0 {
            (s / ex, s.sqrt() / ex)
        } else {
            (f64::NAN, f64::NAN)
        }
    }
}

/// The encounter part at one radius per task pair: encounters, contact time
/// and switches in contact per ordered pair of tasks.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactTally {
    m: usize,
    encounters: Vec<u64>,
    contact: Vec<f64>,
    in_contact: Vec<u64>,
}

impl ContactTally {
    /// An empty tally of `m` tasks.
    pub fn new(m: usize) -> ContactTally {
        ContactTally {
            m,
            encounters: vec![0; m * m],
            contact: vec![0.0; m * m],
            in_contact: vec![0; m * m],
        }
    }

    /// A pair of robots in tasks `ta != tb` found within the radius for a
    /// sample of length `h`; `entered`: it was not within at the sample
    /// before (an encounter). Counted for both orders of the pair.
    pub fn within(&mut self, ta: usize, tb: usize, entered: bool, h: f64) {
        let m = self.m;
        self.contact[ta * m + tb] += h;
        self.contact[tb * m + ta] += h;
        if entered {
            self.encounters[ta * m + tb] += 1;
            self.encounters[tb * m + ta] += 1;
        }
    }

    /// A switch from -> to while a to-robot was within the radius.
    pub fn switched_in_contact(&mut self, from: usize, to: usize) {
        self.in_contact[from * self.m + to] += 1;
    }

    /// Encounters of (from, to).
    pub fn encounters(&self, from: usize, to: usize) -> u64 {
        self.encounters[from * self.m + to]
    }
}

/// The row of (from, to) at `radius` from the two tallies; `ode` converts a
/// per-pair rate to ODE units (`N / s`).
pub fn row(
    rates: &RateTally,
    contacts: &ContactTally,
    from: usize,
    to: usize,
    radius: f64,
    ode: f64,
) -> InteractionRow {
    let (rate, se) = rates.rate(from, to);
    let q = from * contacts.m + to;
    let cs = contacts.contact[q];
    InteractionRow {
        radius_m: radius,
        from_task: from as u32,
        to_task: to as u32,
        switches: rates.switches(from, to),
        exposure_pair_s: rates.exposure(from, to),
        rate_per_pair_per_s: rate,
        rate_per_pair_se: se,
        rate_ode_per_s: rate * ode,
        encounters: contacts.encounters[q],
        contact_pair_s: cs,
        switches_in_contact: contacts.in_contact[q],
        rate_in_contact_per_s: if cs > 0.0 {
            contacts.in_contact[q] as f64 / cs
        } else {
            f64::NAN
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exposure integrates `n_from n_to`, the rate is switches over it with
    /// the Poisson SE, and an encounter counts once per entry for both
    /// orders of the pair.
    #[test]
    fn tallies_add_up() {
        let mut r = RateTally::new(2);
        r.expose(&[3, 4], 0.5);
        r.expose(&[2, 5], 1.0);
        for _ in 0..4 {
            r.switched(0, 1);
        }
        assert_eq!(r.exposure(0, 1), 3.0 * 4.0 * 0.5 + 10.0);
        let (rate, se) = r.rate(0, 1);
        assert_eq!(rate, 4.0 / 16.0);
        assert_eq!(se, 2.0 / 16.0);
        assert!(r.rate(1, 0).0 == 0.0);
        let mut c = ContactTally::new(2);
        c.within(0, 1, true, 0.1);
        c.within(0, 1, false, 0.1);
        c.switched_in_contact(0, 1);
        let x = row(&r, &c, 0, 1, 2.0, 10.0);
        assert_eq!((x.encounters, x.switches_in_contact), (1, 1));
        assert_eq!(c.encounters(1, 0), 1);
        assert!((x.contact_pair_s - 0.2).abs() < 1e-15);
        assert_eq!(x.rate_ode_per_s, 2.5);
    }
}
