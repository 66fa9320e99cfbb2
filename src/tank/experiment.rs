//! The `/tank/experiment` document of tank log format v1: its typed form
//! ([`Experiment`]) and its parser, which checks every key.

use std::collections::BTreeMap;

use serde_json::Value;

use super::log::FORMAT;

/// The reference model of the experiment and its parameters.
#[derive(Debug, Clone, PartialEq)]
pub enum ReferenceModel {
    /// M = 3; K = [[0, 0, 0], [k10, 0, -k12], [-k20, k21, 0]].
    Example1 {
        k10: f64,
        k12: f64,
        k20: f64,
        k21: f64,
    },
    /// M = 4; the cyclic model with parameter mu.
    Example2 { mu: f64 },
    /// A custom payoff matrix K, row-major, M x M (topic mappings only:
    /// tank log format v1 knows the two presets).
    Payoff { k: Vec<f64>, m: usize },
}

impl ReferenceModel {
    /// Number of tasks.
    pub fn m(&self) -> usize {
        match self {
            ReferenceModel::Example1 { .. } => 3,
            ReferenceModel::Example2 { .. } => 4,
            ReferenceModel::Payoff { m, .. } => *m,
        }
    }

    /// The payoff matrix K of the replicator reference, row-major (the
    /// presets of [`crate::model`]).
    pub fn k_matrix(&self) -> Vec<f64> {
        match *self {
            ReferenceModel::Example1 { k10, k12, k20, k21 } => {
                crate::model::example1_k(k10, k12, k20, k21)
            }
            ReferenceModel::Example2 { mu } => crate::model::example2_k(mu),
            ReferenceModel::Payoff { ref k, .. } => k.clone(),
        }
    }
}

/// One agent of the run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Agent {
    pub id: String,
    /// `"physical"` (a mASV tracked by motion capture) or `"simulated"`.
    pub physical: bool,
}

/// The `/tank/experiment` document.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    /// Always [`FORMAT`].
    pub format: String,
    pub model: ReferenceModel,
    pub y0: Vec<f64>,
    /// Feedback gains alpha_ij, keyed by (i, j), sorted.
    pub alpha: Vec<((usize, usize), f64)>,
    /// `"centralized"` or `"distributed"`.
    pub controller: String,
    pub sensing_radius: f64,
    pub area: [f64; 2],
    /// Sorted by id; an agent's index is its position here.
    pub agents: Vec<Agent>,
    pub initial_counts: Vec<i64>,
    /// The whole document, unknown keys included.
    pub json: Value,
}

/// Which reader a document comes from: the `/tank/experiment` message of
/// tank log format v1, or the `[experiment]` table of a topic mapping
/// (which may give a `payoff` matrix and names agents after the lab's
/// topics: any text without `/`, whitespace or control characters).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dialect {
    TankV1,
    Mapping,
}

/// A mapping's agent name: what a `{agent}` placeholder can capture.
pub(crate) fn valid_mapped_agent_id(id: &str) -> bool {
    !id.is_empty()
        && !id
            .chars()
            .any(|c| c == '/' || c.is_whitespace() || c.is_control())
}

pub(crate) fn valid_agent_id(id: &str) -> bool {
    let mut chars = id.chars();
    matches!(chars.next(), Some('a'..='z'))
        && chars.all(|c| matches!(c, 'a'..='z' | '0'..='9' | '_'))
}

/// The `/tank/experiment` document as written, after `format`, `model` and
/// the model's `reference` keys were read (unknown keys are ignored; they
/// stay in [`Experiment::json`]).
#[derive(serde::Deserialize)]
struct Document {
    reference: DocReference,
    alpha: BTreeMap<String, f64>,
    controller: String,
    sensing_radius: f64,
    area: Vec<f64>,
    agents: BTreeMap<String, String>,
    initial_counts: Vec<i64>,
}

/// `reference`: `y0` here; `k` (example1) and `mu` (example2) are read from
/// the document for its model only, so that the other model's keys may hold
/// anything.
#[derive(serde::Deserialize)]
struct DocReference {
    y0: Vec<f64>,
}

/// A serde error of the document, with the key it concerns: a missing key
/// is `missing required key `...``, anything else `` `path`: what ``.
fn document_error(e: serde_path_to_error::Error<serde_json::Error>) -> String {
    let path = e.path().to_string();
    let inner = e.into_inner().to_string();
    let inside = |msg: String| {
        if path == "." {
            msg
        } else {
            format!("{path}: {msg}")
        }
    };
    match inner
        .strip_prefix("missing field `")
        .and_then(|r| r.split('`').next())
    {
        Some(key) => inside(format!("missing required key `{key}`")),
        None if path == "." => inner,
        None => format!("`{path}`: {inner}"),
    }
}

/// Parses and validates the experiment document.
pub fn parse_experiment(text: &str) -> std::result::Result<Experiment, String> {
    let json: Value = serde_json::from_str(text).map_err(|e| format!("invalid JSON: {e}"))?;
    parse_document(json, Dialect::TankV1)
}

/// Validates an experiment document given as JSON.
pub(crate) fn parse_document(
    json: Value,
    dialect: Dialect,
) -> std::result::Result<Experiment, String> {
    let Some(obj) = json.as_object() else {
        return Err("the document must be a JSON object".to_string());
    };
    // The format, the model and the shape of `reference` first: they decide
    // how the rest is read.
    let text_of = |key: &str| -> std::result::Result<&str, String> {
        obj.get(key)
            .ok_or_else(|| format!("missing required key `{key}`"))?
            .as_str()
            .ok_or_else(|| format!("`{key}` must be a string"))
    };
    let format = text_of("format")?;
    if format != FORMAT {
        return Err(format!(
            "unsupported format \"{format}\" (this reader reads \"{FORMAT}\")"
        ));
    }
    let model_name = text_of("model")?;
    let reference = obj
        .get("reference")
        .ok_or("missing required key `reference`")?
        .as_object()
        .ok_or("`reference` must be an object")?;
    let number = |v: &Value, key: &str| -> std::result::Result<f64, String> {
        v.as_f64()
            .ok_or_else(|| format!("`{key}` must be a number, got {v}"))
    };
    let model = match model_name {
        "example1" => {
            let k = reference
                .get("k")
                .ok_or("reference: missing required key `k`")?
                .as_object()
                .ok_or("`reference.k` must be an object")?;
            let kv = |key: &str| -> std::result::Result<f64, String> {
                let v = k
                    .get(key)
                    .ok_or_else(|| format!("missing required key `reference.k.{key}`"))?;
                number(v, &format!("reference.k.{key}"))
            };
            ReferenceModel::Example1 {
                k10: kv("10")?,
                k12: kv("12")?,
                k20: kv("20")?,
                k21: kv("21")?,
            }
        }
        "example2" => {
            let mu = reference
                .get("mu")
                .ok_or("reference: missing required key `mu`")?;
            ReferenceModel::Example2 {
                mu: number(mu, "reference.mu")?,
            }
        }
        "payoff" if dialect == Dialect::Mapping => {
            let rows = reference
                .get("payoff")
                .ok_or("reference: missing required key `payoff`")?
                .as_array()
                .ok_or("`reference.payoff` must be M arrays of M numbers")?;
            let m = rows.len();
            let mut k = Vec::with_capacity(m * m);
            for (i, row) in rows.iter().enumerate() {
                let row = row.as_array().filter(|r| r.len() == m).ok_or_else(|| {
                    format!("`reference.payoff[{i}]` must be an array of M = {m} numbers")
                })?;
                for (j, v) in row.iter().enumerate() {
                    let x = number(v, &format!("reference.payoff[{i}][{j}]"))?;
                    if !x.is_finite() {
                        return Err(format!("`reference.payoff[{i}][{j}]` must be finite"));
                    }
                    k.push(x);
                }
            }
            if m < 2 {
                return Err("`reference.payoff` must have at least 2 tasks".into());
            }
            ReferenceModel::Payoff { k, m }
        }
        other => {
            return Err(match dialect {
                Dialect::TankV1 => {
                    format!("unknown `model` \"{other}\" (expected \"example1\" or \"example2\")")
                }
                Dialect::Mapping => format!(
                "unknown `model` \"{other}\" (expected \"example1\", \"example2\" or \"payoff\")"
            ),
            })
        }
    };
    let doc: Document = serde_path_to_error::deserialize(&json).map_err(document_error)?;
    let m = model.m();
    let y0 = doc.reference.y0;
    if y0.len() != m {
        return Err(format!(
            "`reference.y0` has {} entries but model {model_name} has M = {m} tasks",
            y0.len()
        ));
    }
    if y0.iter().any(|&y| !(y >= 0.0)) || (y0.iter().sum::<f64>() - 1.0).abs() > 1e-6 {
        return Err(format!(
            "`reference.y0` {y0:?} must be non-negative fractions summing to 1"
        ));
    }

    let mut alpha = Vec::with_capacity(doc.alpha.len());
    for (key, &v) in &doc.alpha {
        let b = key.as_bytes();
        let ij = match b {
            [i @ b'0'..=b'9', j @ b'0'..=b'9'] => Some(((i - b'0') as usize, (j - b'0') as usize)),
            _ => None,
        };
        let Some((i, j)) = ij.filter(|&(i, j)| i < m && j < m && i != j) else {
            return Err(format!(
                "`alpha` key \"{key}\" is not two distinct task digits ij with i, j < {m}"
            ));
        };
        alpha.push(((i, j), v));
    }
    alpha.sort_by_key(|&(ij, _)| ij);

    let controller = doc.controller;
    if controller != "centralized" && controller != "distributed" {
        return Err(format!(
            "unknown `controller` \"{controller}\" (expected \"centralized\" or \"distributed\")"
        ));
    }
    let sensing_radius = doc.sensing_radius;
    if !(sensing_radius >= 0.0) {
        return Err(format!(
            "`sensing_radius` must be non-negative, got {sensing_radius}"
        ));
    }
    let area = match doc.area[..] {
        [x, y] if x > 0.0 && y > 0.0 => [x, y],
        _ => {
            return Err(format!(
                "`area` must be two positive numbers [x extent, y extent], got {:?}",
                doc.area
            ))
        }
    };

    if doc.agents.is_empty() {
        return Err("`agents` is empty".into());
    }
    let mut agents = Vec::with_capacity(doc.agents.len());
    for (id, kind) in &doc.agents {
        match dialect {
            Dialect::TankV1 if !valid_agent_id(id) => {
                return Err(format!("agent id \"{id}\" does not match [a-z][a-z0-9_]*"))
            }
            Dialect::Mapping if !valid_mapped_agent_id(id) => {
                return Err(format!(
                    "agent id \"{id}\" is empty or holds `/`, whitespace or a control character"
                ))
            }
            _ => {}
        }
        let physical = match kind.as_str() {
            "physical" => true,
            "simulated" => false,
            _ => {
                return Err(format!(
                    "agent {id}: kind must be \"physical\" or \"simulated\", got \"{kind}\""
                ))
            }
        };
        agents.push(Agent {
            id: id.clone(),
            physical,
        });
    }
    // Sorted by id (the map's order).

    let initial_counts = doc.initial_counts;
    if let Some((i, c)) = initial_counts.iter().enumerate().find(|(_, &c)| c < 0) {
        return Err(format!(
            "`initial_counts[{i}]` must be a non-negative integer, got {c}"
        ));
    }
    if initial_counts.len() != m {
        return Err(format!(
            "`initial_counts` has {} entries but M = {m} (len of reference.y0)",
            initial_counts.len()
        ));
    }
    let total = initial_counts
        .iter()
        .try_fold(0i64, |a, &c| a.checked_add(c));
    if total != Some(agents.len() as i64) {
        return Err(format!(
            "`initial_counts` {initial_counts:?} does not sum to N = {} (the number of agents)",
            agents.len()
        ));
    }

    Ok(Experiment {
        format: format.to_string(),
        model,
        y0,
        alpha,
        controller,
        sensing_radius,
        area,
        agents,
        initial_counts,
        json,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> Value {
        serde_json::json!({
            "format": FORMAT,
            "model": "example1",
            "reference": {"k": {"10": 2.0, "12": 0.2, "20": 1.5, "21": 0.4}, "y0": [0.2, 0.4, 0.4]},
            "alpha": {"10": 0.1},
            "controller": "centralized",
            "sensing_radius": 1.5,
            "area": [2.3, 1.2],
            "agents": {"b": "simulated", "a": "physical"},
            "initial_counts": [0, 1, 1],
        })
    }

    fn err(v: &Value) -> String {
        parse_experiment(&v.to_string()).unwrap_err()
    }

    #[test]
    fn a_valid_document_parses_with_agents_sorted() {
        let e = parse_experiment(&doc().to_string()).unwrap();
        assert_eq!(e.agents[0].id, "a");
        assert!(e.agents[0].physical && !e.agents[1].physical);
        assert_eq!(e.alpha, vec![((1, 0), 0.1)]);
        assert_eq!(e.initial_counts, vec![0, 1, 1]);
    }

    #[test]
    fn errors_name_the_key_at_fault() {
        let mut v = doc();
        v["sensing_radius"] = "far".into();
        let e = err(&v);
        assert!(e.starts_with("`sensing_radius`: invalid type"), "{e}");
        let mut v = doc();
        v["initial_counts"] = serde_json::json!([0, 1.5, 1]);
        assert!(err(&v).starts_with("`initial_counts[1]`:"), "{}", err(&v));
        let mut v = doc();
        v["initial_counts"] = serde_json::json!([-1, 2, 1]);
        assert!(err(&v).contains("`initial_counts[0]` must be a non-negative integer"));
        let mut v = doc();
        v["reference"].as_object_mut().unwrap().remove("y0");
        assert_eq!(err(&v), "reference: missing required key `y0`");
        let mut v = doc();
        v["reference"].as_object_mut().unwrap().remove("k");
        assert_eq!(err(&v), "reference: missing required key `k`");
        let mut v = doc();
        v["reference"]["k"]["12"] = "x".into();
        assert!(
            err(&v).starts_with("`reference.k.12` must be a number"),
            "{}",
            err(&v)
        );
        let mut v = doc();
        v.as_object_mut().unwrap().remove("alpha");
        assert_eq!(err(&v), "missing required key `alpha`");
        // The format and the model are judged first.
        let mut v = doc();
        v["format"] = "tank-log/2".into();
        v.as_object_mut().unwrap().remove("alpha");
        assert!(err(&v).starts_with("unsupported format"), "{}", err(&v));
        let mut v = doc();
        v["model"] = "example3".into();
        v.as_object_mut().unwrap().remove("alpha");
        assert!(err(&v).starts_with("unknown `model`"), "{}", err(&v));
        // `reference` must be an object, not a positional array.
        let mut v = doc();
        v["reference"] = serde_json::json!([null, 0.5, [0.2, 0.4, 0.4]]);
        assert_eq!(err(&v), "`reference` must be an object");
    }

    #[test]
    fn the_other_models_keys_may_hold_anything() {
        // example1 with a `mu` and extra notes in `k`; example2 with the full
        // matrix under `k`: each model reads only its own keys.
        let mut v = doc();
        v["reference"]["mu"] = "n/a".into();
        v["reference"]["k"]["note"] = "from the lab sheet".into();
        assert!(parse_experiment(&v.to_string()).is_ok());
        let mut v = doc();
        v["model"] = "example2".into();
        v["reference"]["mu"] = 0.3.into();
        v["reference"]["k"] = serde_json::json!([[0, 1], [1, 0]]);
        v["reference"]["y0"] = serde_json::json!([0.25, 0.25, 0.25, 0.25]);
        v["initial_counts"] = serde_json::json!([0, 1, 1, 0]);
        let e = parse_experiment(&v.to_string()).unwrap();
        assert_eq!(e.model, ReferenceModel::Example2 { mu: 0.3 });
    }
}
