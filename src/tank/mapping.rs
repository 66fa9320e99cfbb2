//! Topic mappings: how `ensemble replay --mapping MAP.toml` reads a ROS 2
//! bag that is not in tank log format v1. The file's format is documented
//! in `sweeps/mappings/README.md`; this module parses and checks it.
//! Every error names the mapping file and the key (`pose[1].topic`,
//! `task[0].names`, `experiment.t0`), and exits 2.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::messages::{PoseType, TaskType};
use crate::error::{did_you_mean, Error, Result};

/// The placeholder `--inspect` writes where the user must fill in a value.
pub const PLACEHOLDER: &str = "FILL IN";

/// The keys of `[experiment]` without a document topic.
pub const EXPERIMENT_KEYS: [&str; 11] = [
    "model",
    "reference",
    "alpha",
    "controller",
    "sensing_radius",
    "area",
    "agents",
    "ignore",
    "initial_counts",
    "t0",
    "document",
];

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMapping {
    #[serde(default)]
    pose: Vec<RawPose>,
    #[serde(default)]
    task: Vec<RawTask>,
    experiment: toml::Table,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPose {
    topic: String,
    #[serde(rename = "type")]
    ty: String,
    agent: Option<String>,
    child_frame: Option<String>,
    frame_id: Option<String>,
    stamp: Option<String>,
    origin: Option<[f64; 2]>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawTask {
    topic: String,
    #[serde(rename = "type")]
    ty: String,
    agent: Option<String>,
    field: Option<String>,
    names: Option<BTreeMap<String, i64>>,
}

/// A topic or frame name that gives the agent: a pattern with one
/// `{agent}` (which matches one or more characters other than `/`), or a
/// fixed name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Name {
    Pattern { prefix: String, suffix: String },
    Fixed(String),
}

impl Name {
    fn parse(text: &str) -> std::result::Result<Name, String> {
        match text.split_once("{agent}") {
            None => Ok(Name::Fixed(text.to_string())),
            Some((p, s)) if !s.contains("{agent}") => {
                if p.contains(['{', '}']) || s.contains(['{', '}']) {
                    return Err(format!("`{text}`: the only placeholder is `{{agent}}`"));
                }
                Ok(Name::Pattern {
                    prefix: p.to_string(),
                    suffix: s.to_string(),
                })
            }
            Some(_) => Err(format!("`{text}` holds `{{agent}}` more than once")),
        }
    }

    /// The agent a name gives: the capture of a pattern, or `Some("")` for
    /// a fixed name that matches (the agent then comes from elsewhere).
    pub fn capture<'s>(&self, s: &'s str) -> Option<&'s str> {
        match self {
            Name::Fixed(f) => (f == s).then_some(""),
            Name::Pattern { prefix, suffix } => {
                let mid = s
                    .strip_prefix(prefix.as_str())?
                    .strip_suffix(suffix.as_str())?;
                (!mid.is_empty() && !mid.contains('/')).then_some(mid)
            }
        }
    }

    pub fn is_pattern(&self) -> bool {
        matches!(self, Name::Pattern { .. })
    }

    /// The name as written.
    pub fn text(&self) -> String {
        match self {
            Name::Fixed(f) => f.clone(),
            Name::Pattern { prefix, suffix } => format!("{prefix}{{agent}}{suffix}"),
        }
    }
}

/// Where a pose's measurement time comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stamp {
    Header,
    Log,
}

/// One `[[pose]]` entry.
#[derive(Debug, Clone)]
pub struct PoseSource {
    /// `pose[i]`.
    pub key: String,
    pub topic: Name,
    pub ty: PoseType,
    /// The agent of a fixed topic (and fixed child frame).
    pub agent: Option<String>,
    pub child_frame: Option<Name>,
    pub frame_id: Option<String>,
    pub stamp: Stamp,
    /// The arena's corner in the pose frame: arena x = x - `origin[0]`.
    pub origin: [f64; 2],
}

/// One `[[task]]` entry.
#[derive(Debug, Clone)]
pub struct TaskSource {
    /// `task[i]`.
    pub key: String,
    pub topic: Name,
    pub ty: TaskType,
    pub agent: Option<String>,
    /// The field path of a custom type (`data` for std_msgs).
    pub field: String,
    /// Text values to task indices.
    pub names: Option<BTreeMap<String, i64>>,
}

/// When experiment time starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum T0 {
    /// The first message on a mapped pose or task topic of a kept agent.
    First,
    /// A log time in nanoseconds since the Unix epoch.
    At(u64),
    /// The first message on this topic.
    Topic(String),
}

/// The experiment: from a document topic (tank log format v1's
/// `/tank/experiment`), or from the mapping's own keys.
#[derive(Debug, Clone)]
pub enum ExperimentSource {
    Document(String),
    Fields {
        /// The keys of the document (`model`, `reference`, `alpha`, ...)
        /// as JSON, without `agents`, `ignore`, `initial_counts` and `t0`.
        doc: serde_json::Map<String, serde_json::Value>,
        /// id -> "physical" | "simulated"; `None`: every agent found,
        /// physical.
        agents: Option<BTreeMap<String, String>>,
        ignore: Vec<String>,
        initial_counts: Option<Vec<i64>>,
        t0: T0,
    },
}

/// A checked mapping file.
#[derive(Debug, Clone)]
pub struct Mapping {
    pub path: PathBuf,
    pub poses: Vec<PoseSource>,
    pub tasks: Vec<TaskSource>,
    pub experiment: ExperimentSource,
}

impl Mapping {
    /// An error about `key` of this mapping (exit 2).
    pub fn err(&self, key: &str, msg: impl std::fmt::Display) -> Error {
        key_err(&self.path, key, msg)
    }
}

/// An entry's `agent`, when given, must be a usable agent name.
fn check_agent(agent: &Option<String>) -> std::result::Result<(), String> {
    match agent {
        Some(a) if !super::experiment::valid_mapped_agent_id(a) => Err(format!(
            "\"{a}\" is empty or holds `/`, whitespace or a control character"
        )),
        _ => Ok(()),
    }
}

fn key_err(path: &Path, key: &str, msg: impl std::fmt::Display) -> Error {
    Error::Spec {
        path: path.display().to_string(),
        msg: format!("`{key}`: {msg}"),
    }
}

/// Reads and checks a mapping file.
pub fn read_mapping(path: &Path) -> Result<Mapping> {
    let bytes = crate::input::read_regular(path, 1 << 20)?;
    let text = std::str::from_utf8(&bytes).map_err(|e| Error::Spec {
        path: path.display().to_string(),
        msg: format!("not UTF-8: {e}"),
    })?;
    parse_mapping(path, text)
}

fn placeholder(v: &toml::Value) -> bool {
    match v {
        toml::Value::String(s) => s.contains(PLACEHOLDER),
        toml::Value::Array(a) => a.iter().any(placeholder),
        toml::Value::Table(t) => t.values().any(placeholder),
        _ => false,
    }
}

/// Parses and checks a mapping held in memory; `path` names it in errors.
pub fn parse_mapping(path: &Path, text: &str) -> Result<Mapping> {
    let whole = |msg: String| Error::Spec {
        path: path.display().to_string(),
        msg,
    };
    let value: toml::Value =
        toml::from_str(text).map_err(|e| whole(e.to_string().trim().to_string()))?;
    let raw: RawMapping = serde_path_to_error::deserialize(value).map_err(|e| {
        let p = e.path().to_string();
        // toml appends "in `table`" on a line of its own: the path says it.
        let inner = e.into_inner().to_string();
        let inner = inner.lines().next().unwrap_or("").trim().to_string();
        if p == "." || p.is_empty() {
            whole(inner)
        } else {
            key_err(path, &p, inner)
        }
    })?;
    let mut poses = Vec::with_capacity(raw.pose.len());
    for (i, p) in raw.pose.into_iter().enumerate() {
        let key = format!("pose[{i}]");
        let e = |sub: &str, msg: String| key_err(path, &format!("{key}.{sub}"), msg);
        let ty = PoseType::parse(&p.ty).ok_or_else(|| {
            let names: Vec<&str> = PoseType::ALL.iter().map(|t| t.name()).collect();
            e(
                "type",
                format!(
                    "`{}` is not a pose type (one of {}){}",
                    p.ty,
                    names.join(", "),
                    did_you_mean(&p.ty, names.iter().copied())
                ),
            )
        })?;
        let topic = Name::parse(&p.topic).map_err(|m| e("topic", m))?;
        let child_frame = match &p.child_frame {
            None => None,
            Some(_) if !ty.has_child_frame() => {
                return Err(e(
                    "child_frame",
                    format!("{} has no child frame", ty.name()),
                ))
            }
            Some(c) => Some(Name::parse(c).map_err(|m| e("child_frame", m))?),
        };
        let child_pattern = child_frame.as_ref().is_some_and(Name::is_pattern);
        match (&p.agent, topic.is_pattern(), child_pattern) {
            (_, true, true) => {
                return Err(e(
                    "child_frame",
                    "both the topic and the child frame hold `{agent}`: give it in one".into(),
                ))
            }
            (Some(_), true, _) | (Some(_), _, true) => {
                return Err(e(
                    "agent",
                    "the topic or child frame already names the agent with `{agent}`".into(),
                ))
            }
            (None, false, false) => {
                return Err(e(
                    "topic",
                    "no `{agent}` in the topic or the child frame, and no `agent`: say which agent this topic carries".into(),
                ))
            }
            _ => {}
        }
        check_agent(&p.agent).map_err(|m| e("agent", m))?;
        let stamp = match p.stamp.as_deref() {
            None if ty.has_header() => Stamp::Header,
            None => Stamp::Log,
            Some("log") => Stamp::Log,
            Some("header") if ty.has_header() => Stamp::Header,
            Some("header") => {
                return Err(e(
                    "stamp",
                    format!("{} has no header: use \"log\"", ty.name()),
                ))
            }
            Some(other) => {
                return Err(e(
                    "stamp",
                    format!("\"{other}\": expected \"header\" or \"log\""),
                ))
            }
        };
        if p.frame_id.is_some() && !ty.has_header() {
            return Err(e("frame_id", format!("{} has no header", ty.name())));
        }
        let origin = p.origin.unwrap_or([0.0, 0.0]);
        if origin.iter().any(|v| !v.is_finite()) {
            return Err(e("origin", "must be two finite numbers".into()));
        }
        poses.push(PoseSource {
            key,
            topic,
            ty,
            agent: p.agent,
            child_frame,
            frame_id: p.frame_id,
            stamp,
            origin,
        });
    }
    let mut tasks = Vec::with_capacity(raw.task.len());
    for (i, t) in raw.task.into_iter().enumerate() {
        let key = format!("task[{i}]");
        let e = |sub: &str, msg: String| key_err(path, &format!("{key}.{sub}"), msg);
        let topic = Name::parse(&t.topic).map_err(|m| e("topic", m))?;
        match (&t.agent, topic.is_pattern()) {
            (Some(_), true) => {
                return Err(e(
                    "agent",
                    "the topic already names the agent with `{agent}`".into(),
                ))
            }
            (None, false) => {
                return Err(e(
                    "topic",
                    "no `{agent}` in the topic and no `agent`: say which agent this topic carries"
                        .into(),
                ))
            }
            _ => {}
        }
        check_agent(&t.agent).map_err(|m| e("agent", m))?;
        let ty = TaskType::parse(&t.ty);
        let field = match (&ty, t.field) {
            (TaskType::Custom(_), Some(f)) if !f.is_empty() => f,
            (TaskType::Custom(n), _) => {
                return Err(e(
                    "field",
                    format!("`{n}` is not a std_msgs integer or String: name the field that holds the task, e.g. field = \"state.task\""),
                ))
            }
            (_, None) => "data".to_string(),
            (_, Some(f)) if f == "data" => f,
            (_, Some(f)) => {
                return Err(e("field", format!("{} has only the field `data`, not `{f}`", ty.name())))
            }
        };
        if let Some(names) = &t.names {
            if let TaskType::Int { name, .. } = ty {
                return Err(e(
                    "names",
                    format!("{name} carries numbers: a names table is for strings"),
                ));
            }
            if let Some((n, v)) = names.iter().find(|(_, &v)| v < 0) {
                return Err(e(
                    &format!("names.{n}"),
                    format!("task index {v} is negative"),
                ));
            }
        }
        tasks.push(TaskSource {
            key,
            topic,
            ty,
            agent: t.agent,
            field,
            names: t.names,
        });
    }
    let experiment = parse_experiment_table(path, raw.experiment)?;
    if let ExperimentSource::Fields { .. } = &experiment {
        if tasks.is_empty() {
            return Err(key_err(
                path,
                "task",
                "no [[task]] entry: the task topics give the counts",
            ));
        }
    }
    Ok(Mapping {
        path: path.to_path_buf(),
        poses,
        tasks,
        experiment,
    })
}

fn parse_experiment_table(path: &Path, mut t: toml::Table) -> Result<ExperimentSource> {
    let e = |sub: &str, msg: String| key_err(path, &format!("experiment.{sub}"), msg);
    for (k, v) in &t {
        if !EXPERIMENT_KEYS.contains(&k.as_str()) {
            return Err(e(
                k,
                format!(
                    "unknown key (expected one of {}){}",
                    EXPERIMENT_KEYS.join(", "),
                    did_you_mean(k, EXPERIMENT_KEYS)
                ),
            ));
        }
        if placeholder(v) {
            return Err(e(
                k,
                format!("still holds the placeholder \"{PLACEHOLDER}\" that --inspect wrote: give the run's value"),
            ));
        }
    }
    if let Some(d) = t.remove("document") {
        let Some(topic) = d.as_str() else {
            return Err(e("document", "must be a topic name".into()));
        };
        if let Some(k) = t.keys().next() {
            return Err(e(
                k,
                "the experiment comes from the `document` topic: give no other key beside it"
                    .into(),
            ));
        }
        return Ok(ExperimentSource::Document(topic.to_string()));
    }
    let agents = match t.remove("agents") {
        None => None,
        Some(toml::Value::Table(a)) => {
            let mut out = BTreeMap::new();
            for (id, kind) in a {
                match kind.as_str() {
                    Some(k @ ("physical" | "simulated")) => {
                        out.insert(id, k.to_string());
                    }
                    _ => {
                        return Err(e(
                            &format!("agents.{id}"),
                            format!("must be \"physical\" or \"simulated\", got {kind}"),
                        ))
                    }
                }
            }
            Some(out)
        }
        Some(_) => {
            return Err(e(
                "agents",
                "must be a table of agent = \"physical\" | \"simulated\"".into(),
            ))
        }
    };
    let ignore = match t.remove("ignore") {
        None => Vec::new(),
        Some(toml::Value::Array(a)) => a
            .iter()
            .map(|v| v.as_str().map(str::to_string))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| e("ignore", "must be a list of agent names".into()))?,
        Some(_) => return Err(e("ignore", "must be a list of agent names".into())),
    };
    let initial_counts = match t.remove("initial_counts") {
        None => None,
        Some(v) => Some(
            v.as_array()
                .and_then(|a| {
                    a.iter()
                        .map(|x| x.as_integer())
                        .collect::<Option<Vec<i64>>>()
                })
                .ok_or_else(|| e("initial_counts", "must be a list of integers".into()))?,
        ),
    };
    let t0 = match t.remove("t0") {
        None => T0::First,
        Some(toml::Value::String(s)) if s == "first" => T0::First,
        Some(toml::Value::Integer(ns)) => T0::At(u64::try_from(ns).map_err(|_| {
            e("t0", format!("{ns} is negative: give the log time in nanoseconds since the Unix epoch"))
        })?),
        Some(toml::Value::Table(tt)) => match (tt.get("topic").and_then(|v| v.as_str()), tt.len()) {
            (Some(topic), 1) => T0::Topic(topic.to_string()),
            _ => return Err(e("t0", "a table must be { topic = \"/name\" }".into())),
        },
        Some(other) => {
            return Err(e(
                "t0",
                format!("{other}: expected \"first\", a log time in nanoseconds, or {{ topic = \"/name\" }}"),
            ))
        }
    };
    for k in [
        "model",
        "reference",
        "alpha",
        "controller",
        "sensing_radius",
        "area",
    ] {
        if !t.contains_key(k) {
            return Err(e(
                k,
                "missing: the bag has no experiment document, so the mapping gives it".into(),
            ));
        }
    }
    let doc = match serde_json::to_value(&t) {
        Ok(serde_json::Value::Object(o)) => o,
        _ => return Err(e("", "cannot be read as a document".into())),
    };
    Ok(ExperimentSource::Fields {
        doc,
        agents,
        ignore,
        initial_counts,
        t0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Mapping> {
        parse_mapping(Path::new("m.toml"), text)
    }

    const EXP: &str = r#"
[experiment]
model = "example1"
reference = { k = { "10" = 2.0, "12" = 0.2, "20" = 1.5, "21" = 0.4 }, y0 = [0.2, 0.2, 0.6] }
alpha = { "10" = 2.0 }
controller = "centralized"
sensing_radius = 0.25
area = [2.3, 1.3]
"#;

    #[test]
    fn patterns_capture_one_segment() {
        let n = Name::parse("/mocap/{agent}/pose").unwrap();
        assert_eq!(n.capture("/mocap/r1/pose"), Some("r1"));
        assert_eq!(n.capture("/mocap/a/b/pose"), None);
        assert_eq!(n.capture("/mocap//pose"), None);
        assert_eq!(Name::parse("/tf").unwrap().capture("/tf"), Some(""));
        assert!(Name::parse("/{agent}/{agent}").is_err());
        assert!(Name::parse("/{robot}/pose/{agent}").is_err());
    }

    #[test]
    fn keys_at_fault_are_named() {
        let ok =
            format!("[[task]]\ntopic = \"/{{agent}}/task\"\ntype = \"std_msgs/msg/Int32\"\n{EXP}");
        let m = parse(&ok).unwrap();
        assert!(matches!(
            m.experiment,
            ExperimentSource::Fields { t0: T0::First, .. }
        ));
        let cases = [
            ("[[pose]]\ntopic = \"/tf\"\ntype = \"geometry_msgs/msg/PoseStampd\"\n", "`pose[0].type`", "did you mean `geometry_msgs/msg/PoseStamped`"),
            ("[[pose]]\ntopic = \"/tf\"\ntype = \"geometry_msgs/msg/TransformStamped\"\n", "`pose[0].topic`", "no `{agent}`"),
            ("[[pose]]\ntopic = \"/a/{agent}\"\ntype = \"geometry_msgs/msg/Pose2D\"\nstamp = \"header\"\n", "`pose[0].stamp`", "no header"),
            ("[[pose]]\ntopic = \"/a/{agent}\"\ntype = \"geometry_msgs/msg/PoseStamped\"\nchild_frame = \"x\"\n", "`pose[0].child_frame`", "has no child frame"),
            ("[[pose]]\ntopic = \"/a/{agent}\"\ntype = \"geometry_msgs/msg/PoseStamped\"\ncolour = 1\n", "`pose[0].colour`", "unknown field `colour`"),
            ("[[task]]\ntopic = \"/{agent}/s\"\ntype = \"lab_msgs/msg/State\"\n", "`task[0].field`", "name the field"),
            ("[[task]]\ntopic = \"/{agent}/s\"\ntype = \"std_msgs/msg/Int8\"\nnames = { a = 0 }\n", "`task[0].names`", "carries numbers"),
        ];
        for (head, key, what) in cases {
            let text = format!(
                "{head}[[task]]\ntopic = \"/{{agent}}/task\"\ntype = \"std_msgs/msg/Int32\"\n{EXP}"
            );
            let e = parse(&text).unwrap_err().to_string();
            assert!(
                e.starts_with("m.toml: ") && e.contains(key) && e.contains(what),
                "{key}: {e}"
            );
        }
        let e = parse(&ok.replace("controller", "controler"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`experiment.controler`: unknown key")
                && e.contains("did you mean `controller`"),
            "{e}"
        );
        let e = parse(&ok.replace("\"centralized\"", "\"FILL IN: centralized or distributed\""))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`experiment.controller`: still holds the placeholder"),
            "{e}"
        );
        let e = parse(&format!("{ok}t0 = -5\n")).unwrap_err().to_string();
        assert!(e.contains("`experiment.t0`"), "{e}");
        let e = parse("[experiment]\ndocument = \"/tank/experiment\"\nt0 = 5\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`experiment.t0`: the experiment comes from the `document` topic"),
            "{e}"
        );
    }
}
