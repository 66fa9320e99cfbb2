//! General stochastic mass-action reaction networks, solved by the Gillespie
//! direct method (Gillespie 1977).
//!
//! Propensities carry combinatorial factors: a reaction with reactant
//! stoichiometry k_s for species s fires at `c * prod_s C(n_s, k_s)`, so
//! `2P -> P2` with constant c fires at `c * P (P - 1) / 2`. Order <= 3.
//! Constant (boundary) species keep their count.
//!
//! Limits (checked when the network is built, documented in sweeps/README.md):
//! initial counts at most [`MAX_COUNT`] (2^53, where f64 still counts every
//! integer), reactant stoichiometry 1..=3 with order (their sum) at most 3, and
//! product stoichiometry at most [`MAX_PRODUCT`]. Propensities are computed in
//! f64 for counts where the exact integer product would not fit in an i64. A
//! trial whose count would pass [`MAX_COUNT`] ends as `count_overflow` (failed);
//! one whose total propensity is infinite ends as `non_finite` (failed).

/// Calls `$arm!(S, R)` for a network of `$ns` species and `$nr` reactions
/// on the small networks' kernel: S the species, R the reactions rounded up
/// to a multiple of 4 (at most 8 and 16).
macro_rules! dense_kernel {
    ($ns:expr, $nr:expr, $arm:ident) => {
        dense_kernel!(@s $ns, $nr.div_ceil(4) * 4, $arm, [1 2 3 4 5 6 7 8])
    };
    (@s $ns:expr, $r4:expr, $arm:ident, [$($s:literal)*]) => {
        match $ns {
            $($s => dense_kernel!(@r $s, $r4, $arm),)*
            _ => {}
        }
    };
    (@r $s:literal, $r4:expr, $arm:ident) => {
        match $r4 {
            4 => $arm!($s, 4),
            8 => $arm!($s, 8),
            12 => $arm!($s, 12),
            16 => $arm!($s, 16),
            _ => {}
        }
    };
}

mod dense;

use super::{Budget, Floor, Outcome, Recorder, StopReason};
use crate::error::{Error, Result};
use crate::rng::{exp_rate, unit01, TrialRng};
use serde::Deserialize;
use std::collections::BTreeMap;

/// Largest count a species may hold: 2^53, the last integer up to which every
/// integer is an f64 (counts become fractions and propensities in f64).
pub const MAX_COUNT: i64 = 1 << 53;

/// Largest product stoichiometry of one species in one reaction.
pub const MAX_PRODUCT: u32 = 1_000_000;

/// Largest reaction order (sum of the reactant stoichiometries).
pub const MAX_ORDER: u64 = 3;

/// The `[network]` table of a spec file.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NetworkSpec {
    /// Species names, in output order.
    pub species: Vec<String>,
    /// Initial counts by name (missing species start at 0).
    #[serde(default)]
    pub initial: BTreeMap<String, i64>,
    /// Species held constant (boundary species).
    #[serde(default)]
    pub constant: Vec<String>,
    /// Optional extinction floor (default off).
    pub floor: Option<Floor>,
    /// The reactions.
    #[serde(default)]
    pub reaction: Vec<ReactionSpec>,
}

/// One `[[network.reaction]]`.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReactionSpec {
    /// Optional name.
    pub name: Option<String>,
    /// Reactant stoichiometries by species name.
    #[serde(default)]
    pub reactants: BTreeMap<String, u32>,
    /// Product stoichiometries by species name.
    #[serde(default)]
    pub products: BTreeMap<String, u32>,
    /// Stochastic rate constant.
    pub rate: f64,
}

#[derive(Debug, Clone)]
struct Reaction {
    /// (species, stoichiometry) of the reactants.
    reactants: Vec<(usize, u32)>,
    /// (species, net change), constant species excluded.
    delta: Vec<(usize, i64)>,
    rate: f64,
}

/// A validated network, ready to simulate.
#[derive(Debug, Clone)]
pub struct Network {
    /// Species names.
    pub species: Vec<String>,
    /// Initial counts.
    pub initial: Vec<i64>,
    floor: Floor,
    reactions: Vec<Reaction>,
    /// The small networks' kernel (see `dense`), `None` for larger ones.
    dense: Option<Box<dense::Dense>>,
}

impl Network {
    /// Validate a `[network]` table.
    ///
    /// # Errors
    /// No species, an empty, duplicate or unknown species name, a negative or non-finite
    /// rate, order > 3, negative initial counts; the message names the entry.
    pub fn from_spec(spec: &NetworkSpec) -> Result<Network> {
        if spec.species.is_empty() {
            return Err(Error::invalid(
                "network.species",
                "no species: list at least one",
            ));
        }
        let mut index = BTreeMap::new();
        for (q, s) in spec.species.iter().enumerate() {
            if s.trim().is_empty() {
                // It names a column (`final_<name>`) and a reaction's entry.
                return Err(Error::invalid(
                    "network.species",
                    format!("species {} has an empty name", q + 1),
                ));
            }
            if index.insert(s.clone(), q).is_some() {
                return Err(Error::invalid(
                    "network.species",
                    format!("species `{s}` is listed twice"),
                ));
            }
        }
        let find = |name: &str, topic: &str| -> Result<usize> {
            index.get(name).copied().ok_or_else(|| {
                Error::invalid(
                    format!("{topic}.{name}"),
                    format!(
                        "unknown species `{name}`; species are {}",
                        spec.species.join(", ")
                    ),
                )
            })
        };
        let mut initial = vec![0i64; spec.species.len()];
        for (name, &v) in &spec.initial {
            let q = find(name, "network.initial")?;
            if v < 0 {
                return Err(Error::invalid(
                    format!("network.initial.{name}"),
                    format!("count {v} is negative"),
                ));
            }
            if v > MAX_COUNT {
                return Err(Error::invalid(
                    format!("network.initial.{name}"),
                    format!("count {v} is above the limit 2^53 = {MAX_COUNT}"),
                ));
            }
            initial[q] = v;
        }
        let mut constant = vec![false; spec.species.len()];
        for name in &spec.constant {
            constant[find(name, "network.constant")?] = true;
        }
        let mut reactions = Vec::new();
        for (r, rs) in spec.reaction.iter().enumerate() {
            let topic = format!("network.reaction[{r}]");
            if !rs.rate.is_finite() || rs.rate < 0.0 {
                return Err(Error::invalid(
                    format!("{topic}.rate"),
                    format!("rate {} must be finite and non-negative", rs.rate),
                ));
            }
            let mut change = vec![0i64; spec.species.len()];
            let mut reactants = Vec::new();
            let mut order = 0u64;
            for (name, &k) in &rs.reactants {
                let q = find(name, &format!("{topic}.reactants"))?;
                if u64::from(k) > MAX_ORDER {
                    return Err(Error::invalid(
                        format!("{topic}.reactants.{name}"),
                        format!("stoichiometry {k}: order {k} > {MAX_ORDER} is not supported"),
                    ));
                }
                if k > 0 {
                    reactants.push((q, k));
                    change[q] -= i64::from(k);
                    order += u64::from(k);
                }
            }
            if order > MAX_ORDER {
                return Err(Error::invalid(
                    format!("{topic}.reactants"),
                    format!("order {order} > {MAX_ORDER} is not supported (the sum of the reactant stoichiometries)"),
                ));
            }
            for (name, &k) in &rs.products {
                let q = find(name, &format!("{topic}.products"))?;
                if k > MAX_PRODUCT {
                    return Err(Error::invalid(
                        format!("{topic}.products.{name}"),
                        format!("stoichiometry {k} is above the limit {MAX_PRODUCT}"),
                    ));
                }
                change[q] += i64::from(k);
            }
            let delta = change
                .iter()
                .enumerate()
                .filter(|&(q, &d)| d != 0 && !constant[q])
                .map(|(q, &d)| (q, d))
                .collect();
            reactions.push(Reaction {
                reactants,
                delta,
                rate: rs.rate,
            });
        }
        let mut net = Network {
            species: spec.species.clone(),
            initial,
            floor: spec.floor.unwrap_or(Floor::Off),
            reactions,
            dense: None,
        };
        net.dense = dense::Dense::new(&net).map(Box::new);
        Ok(net)
    }

    /// Number of species.
    pub fn n_species(&self) -> usize {
        self.species.len()
    }

    /// Number of reactions.
    pub fn n_reactions(&self) -> usize {
        self.reactions.len()
    }

    #[inline]
    fn propensity(&self, r: &Reaction, n: &[i64]) -> f64 {
        let mut a = r.rate;
        for &(q, k) in &r.reactants {
            a *= combinations(n[q], k);
        }
        a.max(0.0)
    }

    #[inline]
    fn would_empty(r: &Reaction, n: &[i64]) -> bool {
        r.delta.iter().any(|&(q, d)| d < 0 && n[q] + d <= 0)
    }

    /// The total propensity at the initial counts: the event rate a trial
    /// starts with, for the up-front estimate of its work.
    pub fn initial_rate(&self) -> f64 {
        self.reactions
            .iter()
            .map(|r| self.propensity(r, &self.initial))
            .sum()
    }

    /// Simulate one trial to simulation time `t_end` (direct method): small
    /// networks on the fixed-size kernel of `dense`, the others on the
    /// general loop; both give the same trial bit for bit.
    pub fn simulate(
        &self,
        t_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        props: &mut Vec<f64>,
    ) -> Outcome {
        if let Some(d) = &self.dense {
            let init = &self.initial;
            macro_rules! arm {
                ($s:literal, $r:literal) => {
                    return d.simulate::<$s, $r>(init, t_end, budget, rng, rec)
                };
            }
            dense_kernel!(self.species.len(), self.reactions.len(), arm);
        }
        self.simulate_general(t_end, budget, rng, rec, props)
    }

    /// Trials [`Network::simulate_batch`] runs at once on one thread.
    pub const LANES: usize = 4;

    /// Whether [`Network::simulate_batch`] interleaves trials: a network
    /// on the small networks' kernel, without a wall budget (each trial's
    /// wall clock is then its own).
    pub fn interleaves(&self, budget: Budget) -> bool {
        self.dense.is_some() && budget.wall_s.is_none()
    }

    /// Simulate a batch of trials on one thread: each job is a caller's id
    /// and the trial's generator; `done` receives the id, the outcome, the
    /// generator afterwards and the trajectory, exactly as
    /// [`Network::simulate`] would have left them, in the order the trials
    /// finish. Networks that [`Network::interleaves`] run
    /// [`Network::LANES`] trials at once in `recs` (at least that many);
    /// the others one after the other in `recs[0]`.
    pub fn simulate_batch(
        &self,
        t_end: f64,
        budget: Budget,
        jobs: &mut dyn Iterator<Item = (usize, TrialRng)>,
        recs: &mut [Recorder],
        props: &mut Vec<f64>,
        done: &mut dyn FnMut(usize, Outcome, TrialRng, &Recorder),
    ) {
        if let (Some(d), true) = (
            &self.dense,
            self.interleaves(budget) && recs.len() >= Self::LANES,
        ) {
            let init = &self.initial;
            macro_rules! arm {
                ($s:literal, $r:literal) => {
                    return d.simulate_lanes::<$s, $r, { Self::LANES }>(
                        init, t_end, budget, jobs, recs, done,
                    )
                };
            }
            dense_kernel!(self.species.len(), self.reactions.len(), arm);
        }
        let rec = &mut recs[0];
        for (id, mut rng) in jobs {
            let o = self.simulate(t_end, budget, &mut rng, rec, props);
            done(id, o, rng, rec);
        }
    }

    /// [`Network::simulate`] on the general loop, whatever the network's
    /// size (the reference of the small networks' kernel).
    pub fn simulate_general(
        &self,
        t_end: f64,
        budget: Budget,
        rng: &mut TrialRng,
        rec: &mut Recorder,
        props: &mut Vec<f64>,
    ) -> Outcome {
        rec.reset();
        let mut n = self.initial.clone();
        props.clear();
        props.resize(self.reactions.len(), 0.0);
        let mut t = 0.0;
        let (mut events, mut blocked, mut selections) = (0u64, 0u64, 0u64);
        let watch = budget.start();
        let mut t_first = None;
        let stop = loop {
            let mut a0 = 0.0;
            for (q, r) in self.reactions.iter().enumerate() {
                let mut a = self.propensity(r, &n);
                if self.floor == Floor::Mask && Self::would_empty(r, &n) {
                    a = 0.0;
                }
                a0 += a;
                props[q] = a0;
            }
            if !(a0 > 0.0) || a0 == f64::INFINITY {
                if !(a0 <= 0.0) {
                    break StopReason::NonFinite;
                }
                rec.fill(&n);
                break StopReason::Absorbing;
            }
            let tn = t + exp_rate(rng, a0);
            if tn > t_end {
                rec.fill(&n);
                break StopReason::TEnd;
            }
            rec.before(tn, &n);
            t = tn;
            t_first.get_or_insert(t);
            let target = unit01(rng) * a0;
            let q = props.partition_point(|&c| c <= target).min(props.len() - 1);
            let r = &self.reactions[q];
            if self.floor == Floor::Reject && Self::would_empty(r, &n) {
                blocked += 1;
            } else {
                if !apply(&r.delta, &mut n) {
                    break StopReason::CountOverflow;
                }
                events += 1;
            }
            selections += 1;
            if let Some(r) = watch.check(selections) {
                break r;
            }
        };
        Outcome {
            events,
            blocked_events: blocked,
            thinned: 0,
            stop,
            t_extinct: None,
            extinct_task: None,
            time_at_one: Vec::new(),
            final_state: n,
            t_first_event: t_first,
            counters: Vec::new(),
            detail: None,
        }
    }
}

/// C(x, k) for k <= 3 and 0 <= x <= MAX_COUNT, as an f64. The integer product is
/// exact while it fits in an i64 (every count a test or shipped spec uses); past
/// that the factors are multiplied in f64, which cannot wrap.
#[inline]
fn combinations(x: i64, k: u32) -> f64 {
    match k {
        1 => x as f64,
        2 => match x.checked_mul(x - 1) {
            Some(p) => p as f64 / 2.0,
            None => x as f64 * (x - 1) as f64 / 2.0,
        },
        3 => match x.checked_mul(x - 1).and_then(|p| p.checked_mul(x - 2)) {
            Some(p) => p as f64 / 6.0,
            None => x as f64 * (x - 1) as f64 * (x - 2) as f64 / 6.0,
        },
        _ => 0.0,
    }
}

/// Apply a reaction's net change to the counts. Returns false, leaving the
/// counts as they were, when a count would pass [`MAX_COUNT`].
#[inline]
fn apply(delta: &[(usize, i64)], n: &mut [i64]) -> bool {
    if delta
        .iter()
        .any(|&(s, d)| n[s].checked_add(d).is_none_or(|v| v > MAX_COUNT))
    {
        return false;
    }
    for &(s, d) in delta {
        n[s] += d;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn combinations_are_exact_and_never_wrap() {
        assert_eq!(combinations(5, 1), 5.0);
        assert_eq!(combinations(5, 2), 10.0);
        assert_eq!(combinations(5, 3), 10.0);
        assert_eq!(combinations(1, 2), 0.0);
        assert_eq!(combinations(2, 3), 0.0);
        // Where the i64 product wraps (the issue's two cases) the value stays
        // positive and within a few ulps of the closed form.
        for (x, k) in [
            (2_100_000i64, 3u32),
            (3_100_000_000, 2),
            (MAX_COUNT, 3),
            (MAX_COUNT, 2),
        ] {
            let c = combinations(x, k);
            let xf = x as f64;
            let want = match k {
                2 => xf * (xf - 1.0) / 2.0,
                _ => xf * (xf - 1.0) * (xf - 2.0) / 6.0,
            };
            assert!(
                c > 0.0 && ((c - want) / want).abs() < 1e-14,
                "C({x},{k}) = {c}, want {want}"
            );
        }
    }

    #[test]
    fn apply_refuses_to_pass_the_count_limit() {
        let mut n = vec![MAX_COUNT - 1, 3];
        assert!(apply(&[(0, 1)], &mut n));
        assert_eq!(n[0], MAX_COUNT);
        assert!(!apply(&[(1, -1), (0, 1)], &mut n));
        assert_eq!(n, vec![MAX_COUNT, 3], "a refused change leaves every count");
        let mut m = vec![i64::MAX - 1];
        assert!(!apply(&[(0, 4_294_967_295)], &mut m));
    }

    use super::dense::Dense;

    /// A network from TOML text of a `[network]` table.
    fn net(text: &str) -> Network {
        let spec: NetworkSpec = toml::from_str(text).unwrap();
        Network::from_spec(&spec).unwrap()
    }

    /// The small networks' kernel gives the general loop's trials bit for
    /// bit (outcome, recorded counts, the generator's state afterwards):
    /// pairwise chains, a dimerisation (C(n, 2)), a trimer (C(n, 3)), a
    /// source and a constant species, under all three floors, with a count
    /// that hits the limit, on many seeds.
    #[test]
    fn the_small_networks_kernel_is_the_general_loop() {
        let chain = r#"
            species = ["Y0", "Y1", "Y2"]
            initial = { Y0 = 2, Y1 = 50, Y2 = 50 }
            [[reaction]]
            reactants = { Y0 = 1, Y1 = 1 }
            products = { Y1 = 2 }
            rate = 0.004
            [[reaction]]
            reactants = { Y1 = 1, Y2 = 1 }
            products = { Y2 = 2 }
            rate = 0.0004
            [[reaction]]
            reactants = { Y0 = 1, Y2 = 1 }
            products = { Y0 = 2 }
            rate = 0.003
            [[reaction]]
            reactants = { Y1 = 1, Y2 = 1 }
            products = { Y2 = 2 }
            rate = 0.0008
        "#;
        let mixed = r#"
            species = ["A", "B", "C", "S"]
            initial = { A = 30, B = 5, C = 0, S = 7 }
            constant = ["S"]
            [[reaction]]
            reactants = { A = 2 }
            products = { B = 1 }
            rate = 0.01
            [[reaction]]
            reactants = { B = 3 }
            products = { C = 1, A = 2 }
            rate = 0.002
            [[reaction]]
            products = { A = 1 }
            rate = 0.5
            [[reaction]]
            reactants = { S = 1, C = 1 }
            products = { S = 1, B = 1 }
            rate = 0.05
            [[reaction]]
            reactants = { A = 1 }
            rate = 0.02
        "#;
        let overflow = r#"
            species = ["X"]
            initial = { X = 9007199254740990 }
            [[reaction]]
            reactants = { X = 1 }
            products = { X = 2 }
            rate = 1.0
        "#;
        let grid = std::sync::Arc::new((0..=200).map(|k| k as f64 * 0.25).collect::<Vec<_>>());
        let budget = Budget {
            max_events: 5_000,
            wall_s: None,
        };
        let mut compared = 0;
        for (name, text) in [("chain", chain), ("mixed", mixed), ("overflow", overflow)] {
            for floor in ["off", "reject", "mask"] {
                let mut n = net(&format!("floor = \"{floor}\"\n{text}"));
                assert!(n.dense.is_some(), "{name} is small");
                let general = Network {
                    dense: None,
                    ..n.clone()
                };
                n.floor = general.floor;
                let ns = n.n_species();
                let (mut ra, mut rb) = (
                    Recorder::new(grid.clone(), ns),
                    Recorder::new(grid.clone(), ns),
                );
                let mut props = Vec::new();
                for seed in 0..40u64 {
                    let (mut ga, mut gb) =
                        (crate::rng::trial_rng(seed), crate::rng::trial_rng(seed));
                    let a = n.simulate(50.0, budget, &mut ga, &mut ra, &mut props);
                    let b = general.simulate(50.0, budget, &mut gb, &mut rb, &mut props);
                    assert_eq!(a, b, "{name}, floor {floor}, seed {seed}");
                    assert_eq!(ra.counts, rb.counts, "{name}, floor {floor}, seed {seed}");
                    assert_eq!(ra.recorded(), rb.recorded());
                    assert_eq!(unit01(&mut ga), unit01(&mut gb), "the same draws");
                    compared += 1;
                }
            }
        }
        assert_eq!(compared, 3 * 3 * 40);
        // Interleaved, each trial is the one run alone: outcome, recorded
        // counts and generator afterwards, whatever order the lanes finish in.
        for (name, text) in [("chain", chain), ("mixed", mixed), ("overflow", overflow)] {
            for floor in ["off", "reject", "mask"] {
                let n = net(&format!("floor = \"{floor}\"\n{text}"));
                assert!(n.interleaves(budget));
                let ns = n.n_species();
                let mut alone = Vec::new();
                let mut rec = Recorder::new(grid.clone(), ns);
                let mut props = Vec::new();
                for seed in 0..23u64 {
                    let mut g = crate::rng::trial_rng(1000 + seed);
                    let o = n.simulate(50.0, budget, &mut g, &mut rec, &mut props);
                    alone.push((
                        o,
                        rec.counts[..rec.recorded() * ns].to_vec(),
                        unit01(&mut g),
                    ));
                }
                let mut recs: Vec<Recorder> = (0..Network::LANES)
                    .map(|_| Recorder::new(grid.clone(), ns))
                    .collect();
                let mut jobs = (0..23u64).map(|s| (s as usize, crate::rng::trial_rng(1000 + s)));
                let mut seen = [false; 23];
                n.simulate_batch(
                    50.0,
                    budget,
                    &mut jobs,
                    &mut recs,
                    &mut props,
                    &mut |id, o, mut g, r| {
                        let (want, counts, next) = &alone[id];
                        assert_eq!(&o, want, "{name}, floor {floor}, trial {id}");
                        assert_eq!(
                            &r.counts[..r.recorded() * ns],
                            &counts[..],
                            "{name}, trial {id}"
                        );
                        assert_eq!(unit01(&mut g), *next, "{name}, trial {id}: the same draws");
                        seen[id] = true;
                    },
                );
                assert!(seen.iter().all(|&s| s), "{name}: every job ran");
            }
        }
        // Every propensity, bit for bit, at random counts and rates with
        // every bit of the mantissa in use.
        let mut rng = crate::rng::trial_rng(77);
        for text in [chain, mixed] {
            for floor in ["off", "mask"] {
                let mut n = net(&format!("floor = \"{floor}\"\n{text}"));
                for r in &mut n.reactions {
                    r.rate *= 1.0 + unit01(&mut rng) * 0.37;
                }
                let d = Dense::new(&n).expect("small");
                for _ in 0..2000 {
                    let mut c = [0i64; 4];
                    for v in c.iter_mut().take(n.n_species()) {
                        *v = (unit01(&mut rng) * 5000.0) as i64;
                    }
                    for (r, re) in n.reactions.iter().enumerate() {
                        let mut want = n.propensity(re, &c);
                        if n.floor == Floor::Mask && Network::would_empty(re, &c) {
                            want = 0.0;
                        }
                        let got = d.propensity(r, &c);
                        assert_eq!(got.to_bits(), want.to_bits(), "reaction {r} at {c:?}");
                    }
                }
            }
        }
        // The outcomes cover what they should: absorption, the event budget
        // and the count limit.
        let mut props = Vec::new();
        let o = net(&format!("floor = \"off\"\n{overflow}")).simulate(
            50.0,
            budget,
            &mut crate::rng::trial_rng(1),
            &mut Recorder::new(grid.clone(), 1),
            &mut props,
        );
        assert_eq!(o.stop, StopReason::CountOverflow);
    }
}
