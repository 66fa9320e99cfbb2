//! The spec file: one TOML format for `simulate`, `sweep` and the model
//! commands. Raw text -> TOML table -> `--set` overrides -> grid of cells
//! -> one typed, validated [`Spec`] per cell.
//!
//! Every table denies unknown keys; errors carry the file and the dotted key.
//! The complete reference is `sweeps/README.md`.

pub mod grid;

use crate::engine::network::NetworkSpec;
use crate::engine::Floor;
use crate::error::{Error, Result};
use crate::model::ModelSpec;
use serde::Deserialize;
use std::collections::BTreeMap;

/// Engine names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EngineName {
    /// Gillespie SSA (task models or a general `[network]`).
    #[default]
    Ssa,
    /// Point-particle robots in an arena (`[micro]`).
    Micro,
}

impl EngineName {
    /// Name in tables.
    pub fn as_str(self) -> &'static str {
        match self {
            EngineName::Ssa => "ssa",
            EngineName::Micro => "micro",
        }
    }
}

/// Which clock the tracking metrics compare on (MODEL.md §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CompareClock {
    /// Y(t_k / s) against Y*(t_k).
    #[default]
    Reference,
    /// Y(tau) against Y*(tau) (the paper's open-loop captions).
    Simulation,
}

/// What Y*(t) is (MODEL.md §12.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceKind {
    /// The replicator with K from `model.y0` (the controller's reference).
    #[default]
    Replicator,
    /// The replicator with K - K^T (what the pairwise SSA follows); the
    /// controller still tracks the replicator.
    PairwiseMeanField,
    /// Knots read from a CSV or Parquet file.
    Table,
    /// One formula in t per task, sampled onto knots.
    Expression,
}

impl ReferenceKind {
    /// Name in specs and metadata.
    pub fn as_str(self) -> &'static str {
        match self {
            ReferenceKind::Replicator => "replicator",
            ReferenceKind::PairwiseMeanField => "pairwise_mean_field",
            ReferenceKind::Table => "table",
            ReferenceKind::Expression => "expression",
        }
    }
}

/// `reference.interpolation`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Straight lines between rows.
    #[default]
    Linear,
    /// A row holds until the next.
    Step,
}

/// `reference.extrapolate`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Extrapolate {
    /// The table must cover [0, t_end].
    #[default]
    Error,
    /// The first row before the table, the last after it.
    Hold,
}

/// `reference`: a kind name (the shorthand) or a `[reference]` table.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReferenceSpec {
    /// What Y*(t) is.
    #[serde(default)]
    pub kind: ReferenceKind,
    /// The table file (kind = "table"), relative to the spec file.
    pub path: Option<String>,
    /// Name of the time column (default "t").
    pub time_column: Option<String>,
    /// Reference time per unit of the file's time column (default 1).
    pub time_scale: Option<f64>,
    /// Between rows.
    pub interpolation: Option<Interpolation>,
    /// Outside the rows.
    pub extrapolate: Option<Extrapolate>,
    /// One formula in t per task (kind = "expression").
    pub formulas: Option<Vec<String>>,
    /// Sampling step of the formulas (default dt_out / 10).
    pub dt_sample: Option<f64>,
}

/// `reference`: the kind's name (the shorthand), or the `[reference]`
/// table.
fn reference_field<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<ReferenceSpec, D::Error> {
    struct V;
    impl<'de> serde::de::Visitor<'de> for V {
        type Value = ReferenceSpec;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str(
                "a reference kind (\"replicator\", \"pairwise_mean_field\") or a [reference] table",
            )
        }
        fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<ReferenceSpec, E> {
            let kind = ReferenceKind::deserialize(serde::de::value::StrDeserializer::<E>::new(v))?;
            Ok(ReferenceSpec {
                kind,
                ..ReferenceSpec::default()
            })
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            map: A,
        ) -> std::result::Result<ReferenceSpec, A::Error> {
            ReferenceSpec::deserialize(serde::de::value::MapAccessDeserializer::new(map))
        }
    }
    d.deserialize_any(V)
}

/// The whole spec file (grid tables excluded: see [`grid`]).
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Sweep name (default: the file stem); output goes to `results/<name>/`.
    pub name: Option<String>,
    /// Free text.
    pub description: Option<String>,
    /// Engine.
    #[serde(default)]
    pub engine: EngineName,
    /// Replicates per cell.
    pub replicates: Option<u64>,
    /// Master seed.
    pub seed: Option<u64>,
    /// End time (reference clock).
    pub t_end: Option<f64>,
    /// Output spacing (reference clock).
    pub dt_out: Option<f64>,
    /// Maximum selected events per trial.
    pub max_events: Option<u64>,
    /// Wall-clock budget per trial, seconds.
    pub wall_budget_s: Option<f64>,
    /// Clock of the tracking metrics.
    #[serde(default)]
    pub compare_clock: CompareClock,
    /// The reference Y*(t): truth of the tracking metrics and, for the
    /// table and expression kinds, what the controller tracks.
    #[serde(default, deserialize_with = "reference_field")]
    pub reference: ReferenceSpec,
    /// Reference time from which `rmse_late` is computed (default t_end / 2).
    pub late_from: Option<f64>,
    /// Add the linear noise approximation's predictions to the summary and
    /// write `lna.parquet` (MODEL.md §13; task-model SSA sweeps).
    pub lna: Option<bool>,
    /// `[model]`.
    pub model: Option<ModelSpec>,
    /// `[init]`.
    pub init: Option<InitSpec>,
    /// `[ssa]`.
    pub ssa: Option<SsaSpec>,
    /// `[control]`.
    pub control: Option<ControlSpec>,
    /// `[network]`.
    pub network: Option<NetworkSpec>,
    /// `[micro]` (engine = "micro").
    pub micro: Option<crate::engine::micro::MicroSpec>,
    /// The folder of the spec file, against which its relative paths
    /// (`reference.path`) are read; set by the sweep, not by the file.
    #[serde(skip)]
    pub base_dir: Option<std::path::PathBuf>,
}

/// `[init]`: initial counts.
#[derive(Debug, Clone, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct InitSpec {
    /// Explicit counts per task.
    pub counts: Option<Vec<i64>>,
    /// Fleet size (with `fractions`, default the model's y0).
    #[serde(rename = "N")]
    pub n: Option<i64>,
    /// Fractions per task (summing to 1).
    pub fractions: Option<Vec<f64>>,
}

/// `ssa.network`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SsaNetwork {
    /// The paper's pairwise reactions.
    #[default]
    Pairwise,
    /// Triadic imitation.
    Triadic,
}

/// `ssa.rates`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum RateMode {
    /// `c_ij = s |K_ij| / N`.
    #[default]
    Consistent,
    /// Per-pair values from `ssa.pair_rates`.
    Explicit,
}

/// `ssa.triadic_sampling`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Three distinct robots.
    #[default]
    Distinct,
    /// Model and context drawn from all N robots.
    WithReplacement,
}

/// `[ssa]`.
#[derive(Debug, Clone, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SsaSpec {
    /// pairwise or triadic.
    #[serde(default)]
    pub network: SsaNetwork,
    /// consistent or explicit.
    #[serde(default)]
    pub rates: RateMode,
    /// Per-pair constants keyed "ij" (explicit rates).
    #[serde(default)]
    pub pair_rates: BTreeMap<String, f64>,
    /// Time-scale factor s (reference time = s * simulation time).
    pub time_scale: Option<f64>,
    /// Triadic sampling.
    #[serde(default)]
    pub triadic_sampling: Sampling,
    /// Extinction floor.
    #[serde(default)]
    pub floor: Floor,
    /// Dwell times after a switch (MODEL.md §14.1): the pairwise network
    /// with active and busy sub-populations; `dist = "exponential"` only.
    pub dwell: Option<crate::engine::dwell::DwellSpec>,
}

/// `control.gain_units`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GainUnits {
    /// ODE units.
    #[default]
    Ode,
    /// Per pair of robots: G = N * alpha.
    PerPair,
}

/// `control.method`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MethodName {
    /// Exact thinning.
    #[default]
    Extrande,
    /// The paper's frozen rates.
    Frozen,
}

/// `control.mu_mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MuMode {
    /// Uncontrolled entries stay fixed.
    #[default]
    Fixed,
    /// Uncontrolled entries are also multiplied by (Y*_i / Y_i - 1).
    Gain,
}

/// `control.sign_mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SignMode {
    /// Gains used as given (non-negative).
    #[default]
    Unsigned,
    /// G_ij = sign(K_ij) * alpha_ij (diagnostic only).
    Signed,
}

/// `control.law` (MODEL.md §12.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LawName {
    /// K^c_ij = G_ij (Y*_i / Y_i - 1).
    #[default]
    Paper,
    /// The paper's law clipped to [-k_max, k_max].
    Saturated,
    /// K^c_ij given by `control.formula`.
    Expression,
}

impl LawName {
    /// Name in specs.
    pub fn as_str(self) -> &'static str {
        match self {
            LawName::Paper => "paper",
            LawName::Saturated => "saturated",
            LawName::Expression => "expression",
        }
    }
}

/// `control.k_max`: one value for every controlled entry, or per entry.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(untagged)]
pub enum KMax {
    /// Every controlled entry.
    One(f64),
    /// Per controlled entry, keyed "ij".
    Entries(BTreeMap<String, f64>),
}

/// `[control]`.
#[derive(Debug, Clone, Deserialize, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ControlSpec {
    /// Switch the controller off without deleting the table.
    pub enabled: Option<bool>,
    /// Non-negative gains keyed "ij".
    #[serde(default)]
    pub gains: BTreeMap<String, f64>,
    /// Units of the gains.
    #[serde(default)]
    pub gain_units: GainUnits,
    /// Simulation method.
    #[serde(default)]
    pub method: MethodName,
    /// Treatment of uncontrolled entries.
    #[serde(default)]
    pub mu_mode: MuMode,
    /// Sign convention of the gains.
    #[serde(default)]
    pub sign_mode: SignMode,
    /// Extrande look-ahead H in simulation time (default 0.02 / (s * Lambda)).
    pub lookahead: Option<f64>,
    /// The feedback law.
    #[serde(default)]
    pub law: LawName,
    /// The saturation of `law = "saturated"` (ODE units).
    pub k_max: Option<KMax>,
    /// K^c_ij of `law = "expression"`, one formula for every controlled
    /// entry.
    pub formula: Option<String>,
    /// `law = "expression"`: a bound on |K^c_ij| (ODE units) for windows
    /// where interval arithmetic gives none.
    pub rate_bound: Option<f64>,
}

/// Parse TOML text into a table, naming the file on error.
pub fn parse_table(text: &str, origin: &str) -> Result<toml::Table> {
    text.parse::<toml::Table>().map_err(|e| Error::Spec {
        path: origin.to_string(),
        msg: format!("not valid TOML: {}", e.message().trim()),
    })
}

/// Parse a `--set` value: TOML if it parses, else a bare string.
pub fn parse_value(raw: &str) -> toml::Value {
    match format!("v = {raw}").parse::<toml::Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| toml::Value::String(raw.to_string())),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

/// The value at a dotted key of a table, if every part of the path is
/// there.
pub fn get_dotted<'t>(table: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    let (head, last) = match key.rsplit_once('.') {
        Some((head, last)) => (Some(head), last),
        None => (None, key),
    };
    let mut cur = table;
    for part in head.into_iter().flat_map(|h| h.split('.')) {
        cur = cur.get(part)?.as_table()?;
    }
    cur.get(last)
}

/// Set a dotted key in a table, creating intermediate tables.
///
/// # Errors
/// A path through a value that is not a table.
pub fn set_dotted(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(Error::invalid(
            format!("--set {key}"),
            "empty segment in dotted key",
        ));
    }
    // `--set grid.init.N=...` replaces a quoted `"init.N"` axis of the file.
    if parts.len() > 1 && parts[0] == "grid" {
        if let Some(toml::Value::Table(g)) = table.get_mut("grid") {
            g.remove(&parts[1..].join("."));
        }
    }
    let mut cur = table;
    for (q, p) in parts.iter().enumerate() {
        if q + 1 == parts.len() {
            cur.insert((*p).to_string(), value);
            return Ok(());
        }
        let entry = cur
            .entry((*p).to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(Error::invalid(
                    key,
                    format!("`{}` is not a table", parts[..=q].join(".")),
                ))
            }
        };
    }
    Ok(())
}

/// Parse `key=value` into a dotted key and a value.
///
/// # Errors
/// No `=`.
pub fn parse_set(arg: &str) -> Result<(String, toml::Value)> {
    let (k, v) = arg
        .split_once('=')
        .ok_or_else(|| Error::invalid("--set", format!("`{arg}` is not key=value")))?;
    Ok((k.trim().to_string(), parse_value(v.trim())))
}

/// Deserialize a table into the typed spec, naming the dotted path on error.
///
/// # Errors
/// Unknown keys, wrong types, bad enum values.
pub fn typed(table: &toml::Table, origin: &str) -> Result<Spec> {
    let mut t = table.clone();
    t.remove("grid");
    t.remove("zip");
    let v = toml::Value::Table(t);
    serde_path_to_error::deserialize::<_, Spec>(v).map_err(|e| {
        let path = e.path().to_string();
        let inner = e.into_inner().to_string();
        let inner = inner.trim();
        Error::Spec {
            path: origin.to_string(),
            msg: if path == "." || path.is_empty() {
                inner.to_string()
            } else {
                format!("{path}: {inner}")
            },
        }
    })
}
