//! Where a folder of tables came from: one value, written the same way by
//! `sweep` (and `baseline`, which is a sweep) and `replay` into the Parquet
//! metadata of every table (`ensemble.*` keys) and into `manifest.json`
//! (its keys there; the rest of each manifest is its command's: run key,
//! counts and timings of a sweep, the logs of a replay).

use super::schema::AXES_KEY;
use super::TableMeta;

/// What produced the tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// `ensemble sweep` or `ensemble baseline`: one spec, a grid of cells.
    Sweep,
    /// `ensemble replay`: one log per cell, each with its one-cell spec.
    Replay,
}

/// A spec the tables were computed from.
#[derive(Debug, Clone)]
pub struct SpecSource {
    /// Where it came from: the spec's path, or the log a replay spec was
    /// built for.
    pub origin: String,
    /// The spec, verbatim.
    pub text: String,
    /// SHA-256 of the text (hex); empty where not computed (replay).
    pub sha256: String,
}

/// The provenance of a folder of tables.
#[derive(Debug, Clone)]
pub struct Provenance {
    /// What produced them.
    pub kind: Kind,
    /// The engine's table name (`ssa`, `micro` or `tank`).
    pub engine: String,
    /// The specs: one for a sweep, one per log for a replay.
    pub specs: Vec<SpecSource>,
    /// `--set key=value` overrides, in order.
    pub sets: Vec<String>,
    /// Master seed (sweeps).
    pub seed: Option<u64>,
    /// Replicates per cell (sweeps).
    pub replicates: Option<u64>,
    /// The grid axes: the keys of each axis (several for a zip axis), which
    /// are also the names of the axis columns of the tables.
    pub axes: Vec<Vec<String>>,
    /// The references given as data (`reference.kind` = "table" or
    /// "expression"), one JSON object each: kind, path and SHA-256 of the
    /// file, or the formulas; interpolation, knots and their time range.
    pub references: Vec<String>,
}

impl Provenance {
    /// The package version that wrote the tables.
    pub const VERSION: &'static str = env!("CARGO_PKG_VERSION");
    /// The git revision of the build (`unknown` outside a checkout).
    pub const GIT_REV: &'static str = env!("ENSEMBLE_GIT_REV");
    /// A hash of the sources the build was made from (see `build.rs`): two
    /// builds of one revision with different edits differ here.
    pub const SOURCE_HASH: &'static str = env!("ENSEMBLE_SOURCE_HASH");

    /// The Parquet key-value metadata of every table. A sweep writes its
    /// spec as `ensemble.spec` (with `spec_sha256`, `spec_path`, `seed` and
    /// `replicates`); a replay writes `ensemble.log.<i>` and
    /// `ensemble.spec.<i>` per log. Both write `ensemble.kind`,
    /// `ensemble.engine`, `ensemble.sets`, `ensemble.version`,
    /// `ensemble.git_rev` and `ensemble.axes` (JSON, one array of keys per
    /// axis), and `ensemble.reference` (a JSON array) where a reference is
    /// given as data.
    pub fn table_meta(&self) -> TableMeta {
        let mut pairs: Vec<(String, String)> = Vec::new();
        let mut put = |k: &str, v: String| pairs.push((format!("ensemble.{k}"), v));
        match self.kind {
            Kind::Sweep => {
                if let Some(s) = self.specs.first() {
                    put("spec", s.text.clone());
                    put("spec_sha256", s.sha256.clone());
                    put("spec_path", s.origin.clone());
                }
            }
            Kind::Replay => {
                for (i, s) in self.specs.iter().enumerate() {
                    put(&format!("log.{i}"), s.origin.clone());
                    put(&format!("spec.{i}"), s.text.clone());
                }
            }
        }
        put("sets", self.sets.join("\n"));
        put("version", Self::VERSION.into());
        put("git_rev", Self::GIT_REV.into());
        if let Some(seed) = self.seed {
            put("seed", seed.to_string());
        }
        if let Some(r) = self.replicates {
            put("replicates", r.to_string());
        }
        put(
            "kind",
            match self.kind {
                Kind::Sweep => "sweep",
                Kind::Replay => "replay",
            }
            .into(),
        );
        put("engine", self.engine.clone());
        if !self.references.is_empty() {
            put("reference", format!("[{}]", self.references.join(",")));
        }
        pairs.push((AXES_KEY.into(), super::schema::axes_json(&self.axes)));
        TableMeta { pairs }
    }

    /// The provenance keys of `manifest.json`: `kind`, `engine`, `version`,
    /// `git_rev`, `source_hash`, `sets` and `axes`, and for a sweep `spec`, `spec_path`,
    /// `spec_sha256`, `seed` and `replicates` (a replay names its specs per
    /// log).
    pub fn manifest_fields(&self) -> serde_json::Map<String, serde_json::Value> {
        use serde_json::json;
        let mut m = serde_json::Map::new();
        let kind = match self.kind {
            Kind::Sweep => "sweep",
            Kind::Replay => "replay",
        };
        m.insert("kind".into(), json!(kind));
        m.insert("engine".into(), json!(self.engine));
        m.insert("version".into(), json!(Self::VERSION));
        m.insert("git_rev".into(), json!(Self::GIT_REV));
        m.insert("source_hash".into(), json!(Self::SOURCE_HASH));
        m.insert("sets".into(), json!(self.sets));
        m.insert("axes".into(), json!(self.axes));
        if !self.references.is_empty() {
            let refs: Vec<serde_json::Value> = self
                .references
                .iter()
                .map(|r| serde_json::from_str(r).expect("written as JSON"))
                .collect();
            m.insert("reference".into(), json!(refs));
        }
        if self.kind == Kind::Sweep {
            if let Some(s) = self.specs.first() {
                m.insert("spec".into(), json!(s.text));
                m.insert("spec_path".into(), json!(s.origin));
                m.insert("spec_sha256".into(), json!(s.sha256));
            }
            if let Some(seed) = self.seed {
                m.insert("seed".into(), json!(seed));
            }
            if let Some(r) = self.replicates {
                m.insert("replicates".into(), json!(r));
            }
        }
        m
    }
}
