//! General stochastic mass-action reaction networks, solved by the Gillespie
//! direct method (Gillespie 1977).
//!
//! Propensities carry combinatorial factors: a reaction with reactant
//! stoichiometry k_s for species s fires at `c * prod_s C(n_s, k_s)`, so
//! `2P -> P2` with constant c fires at `c * P (P - 1) / 2`. Order <= 3.
//! Constant (boundary) species keep their count.

use super::{Budget, Floor, Outcome, Recorder, StopReason};
use crate::error::{Error, Result};
use crate::rng::{exp_rate, unit01, TrialRng};
use serde::Deserialize;
use std::collections::BTreeMap;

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
}

impl Network {
    /// Validate a `[network]` table.
    ///
    /// # Errors
    /// No species, duplicate or unknown species, a negative or non-finite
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
            let mut order = 0u32;
            for (name, &k) in &rs.reactants {
                let q = find(name, &format!("{topic}.reactants"))?;
                if k > 0 {
                    reactants.push((q, k));
                    change[q] -= k as i64;
                    order += k;
                }
            }
            if order > 3 {
                return Err(Error::invalid(
                    format!("{topic}.reactants"),
                    format!("order {order} > 3 is not supported"),
                ));
            }
            for (name, &k) in &rs.products {
                let q = find(name, &format!("{topic}.products"))?;
                change[q] += k as i64;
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
        Ok(Network {
            species: spec.species.clone(),
            initial,
            floor: spec.floor.unwrap_or(Floor::Off),
            reactions,
        })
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
            let x = n[q];
            a *= match k {
                1 => x as f64,
                2 => (x * (x - 1)) as f64 / 2.0,
                3 => (x * (x - 1) * (x - 2)) as f64 / 6.0,
                _ => 0.0,
            };
        }
        a.max(0.0)
    }

    #[inline]
    fn would_empty(r: &Reaction, n: &[i64]) -> bool {
        r.delta.iter().any(|&(q, d)| d < 0 && n[q] + d <= 0)
    }

    /// Simulate one trial to simulation time `t_end` (direct method).
    pub fn simulate(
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
        let start = budget.wall_s.map(|_| std::time::Instant::now());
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
            if !(a0 > 0.0) {
                if a0.is_nan() {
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
                for &(s, d) in &r.delta {
                    n[s] += d;
                }
                events += 1;
            }
            selections += 1;
            if selections >= budget.max_events {
                break StopReason::MaxEvents;
            }
            if selections % 4096 == 0 {
                if let (Some(s), Some(w)) = (start, budget.wall_s) {
                    if s.elapsed().as_secs_f64() > w {
                        break StopReason::WallBudget;
                    }
                }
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
        }
    }
}
