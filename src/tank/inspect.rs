//! `ensemble replay --inspect BAG`: what a bag holds (topics, types, message
//! counts, rates and time ranges; the child frames on `/tf`; the values on
//! task-like topics) and a starting mapping file for it.
//!
//! The suggested mapping groups topics (and `/tf` child frames) that differ
//! in one path segment into a `{agent}` pattern; pose types become
//! `[[pose]]` entries, `std_msgs` integers and strings `[[task]]` entries
//! (strings with a names table in alphabetical order, which the user
//! checks), and a `std_msgs/msg/String` topic whose first message is a tank
//! log format v1 document becomes `experiment.document`. A custom type
//! (outside the standard ROS 2 interface packages) with a `ros2msg`
//! definition gets its readable fields listed and a commented `[[task]]`
//! entry, its `field` a name with `task` in it where there is one. Without one, the
//! experiment's keys are written with the placeholder
//! [`super::mapping::PLACEHOLDER`], which the mapping reader refuses until
//! each is filled in.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use super::bag::{scan_bag, Bag};
use super::log::FORMAT;
use super::mapping::PLACEHOLDER;
use super::messages::{decode_int, decode_poses, PoseType, INT_TYPES, STRING_TYPE, TF_MESSAGE};
use super::msgdef::FieldReader;
use crate::error::Result;

/// Distinct values kept per task-like topic (more: not a task topic).
const MAX_VALUES: usize = 64;
/// Packages of the standard ROS 2 interfaces, whose types the suggestion
/// does not offer as custom task messages.
const STANDARD_PACKAGES: [&str; 14] = [
    "actionlib_msgs",
    "builtin_interfaces",
    "diagnostic_msgs",
    "foxglove_msgs",
    "geometry_msgs",
    "nav_msgs",
    "rcl_interfaces",
    "rosgraph_msgs",
    "sensor_msgs",
    "shape_msgs",
    "std_msgs",
    "stereo_msgs",
    "tf2_msgs",
    "visualization_msgs",
];
/// Readable fields listed per custom message type.
const MAX_FIELDS: usize = 16;

#[derive(Debug, Clone, Default)]
struct Topic {
    schema: String,
    encoding: String,
    messages: u64,
    first: u64,
    last: u64,
    /// Child frame -> (parent frame, transforms) on a TFMessage or odometry
    /// topic.
    children: BTreeMap<String, (BTreeSet<String>, u64)>,
    /// Value -> messages, on integer and string topics (None: too many).
    values: Option<BTreeMap<String, u64>>,
    /// The first message is a tank log format v1 document.
    document: bool,
    /// For a type of none of the built-in kinds with a `ros2msg` schema:
    /// the fields a `[[task]]` entry's `field` can read, or why the
    /// definition does not parse.
    task_fields: Option<std::result::Result<Vec<(String, String)>, String>>,
    decode_errors: u64,
}

/// What a bag holds.
#[derive(Debug, Clone)]
pub struct Inspection {
    name: String,
    files: usize,
    bytes: u64,
    messages: u64,
    truncated: Option<String>,
    topics: BTreeMap<String, Topic>,
}

/// Scans a bag for [`Inspection::report`] and [`Inspection::suggest`].
pub fn inspect(bag: &Bag, allow_partial: bool) -> Result<Inspection> {
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    let sum = scan_bag(bag, allow_partial, |ch, m| {
        let t = topics.entry(ch.topic.clone()).or_insert_with(|| Topic {
            schema: ch.schema_name().to_string(),
            encoding: ch.message_encoding.clone(),
            first: m.log_time,
            last: m.log_time,
            values: Some(BTreeMap::new()),
            ..Topic::default()
        });
        let first_message = t.messages == 0;
        t.messages += 1;
        t.first = t.first.min(m.log_time);
        t.last = t.last.max(m.log_time);
        if ch.message_encoding != "cdr" {
            t.values = None;
            return Ok(());
        }
        let schema = ch.schema_name();
        let value: Option<std::result::Result<String, String>> = if schema == STRING_TYPE {
            Some(super::cdr::decode_string(m.data).map(|s| {
                if first_message {
                    t.document = serde_json::from_str::<serde_json::Value>(s)
                        .is_ok_and(|v| v.get("format").and_then(|f| f.as_str()) == Some(FORMAT));
                }
                s.to_string()
            }))
        } else if let Some(&(name, size, signed)) = INT_TYPES.iter().find(|t| t.0 == schema) {
            Some(decode_int(m.data, name, size, signed).map(|v| v.to_string()))
        } else {
            None
        };
        match value {
            Some(Ok(v)) => {
                if let Some(vals) = &mut t.values {
                    if v.chars().count() > 64
                        || (vals.len() >= MAX_VALUES && !vals.contains_key(&v))
                    {
                        t.values = None;
                    } else {
                        *vals.entry(v).or_insert(0) += 1;
                    }
                }
            }
            Some(Err(_)) => t.decode_errors += 1,
            None => {
                t.values = None;
                let pose = PoseType::of_schema(schema);
                if first_message && pose.is_none() && schema != TF_MESSAGE {
                    t.task_fields =
                        ch.schema
                            .as_ref()
                            .filter(|d| d.encoding == "ros2msg")
                            .map(|d| {
                                let text = String::from_utf8_lossy(&d.data);
                                FieldReader::task_fields(schema, &text, MAX_FIELDS)
                            });
                }
                if let Some(ty) = pose.filter(|p| p.has_child_frame()) {
                    let mut out = Vec::new();
                    match decode_poses(ty, schema == TF_MESSAGE, m.data, &mut out) {
                        Ok(()) => {
                            for r in out {
                                let child =
                                    String::from_utf8_lossy(r.child_frame_id.unwrap_or_default())
                                        .into_owned();
                                if t.children.len() >= MAX_VALUES
                                    && !t.children.contains_key(&child)
                                {
                                    continue;
                                }
                                let e = t.children.entry(child).or_default();
                                if e.0.len() < 4 {
                                    e.0.insert(String::from_utf8_lossy(r.frame_id).into_owned());
                                }
                                e.1 += 1;
                            }
                        }
                        Err(_) => t.decode_errors += 1,
                    }
                }
            }
        }
        Ok(())
    })?;
    let name = bag
        .path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| bag.path.display().to_string());
    Ok(Inspection {
        name,
        files: bag.files.len(),
        bytes: sum.bytes,
        messages: sum.messages,
        truncated: sum.truncated,
        topics,
    })
}

fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// TOML basic string.
fn q(s: &str) -> String {
    toml::Value::String(s.to_string()).to_string()
}

/// (agent, the name it came from) pairs.
type Members = Vec<(String, String)>;

/// A `{agent}` pattern (or a fixed name) and the agents it gives.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Group {
    pattern: String,
    members: Members,
}

/// Groups names that differ in one `/`-separated segment into patterns
/// (largest groups first); names left alone get a group of their own, with
/// their next-to-last segment as a guess of the agent.
fn group(names: &[String]) -> Vec<Group> {
    let mut left: BTreeSet<String> = names.iter().cloned().collect();
    let mut out = Vec::new();
    loop {
        let mut best: Option<(String, Members)> = None;
        let mut candidates: BTreeMap<String, Members> = BTreeMap::new();
        for n in &left {
            let segs: Vec<&str> = n.split('/').collect();
            for (k, s) in segs.iter().enumerate() {
                if s.is_empty() {
                    continue;
                }
                let mut p = segs.clone();
                p[k] = "{agent}";
                candidates
                    .entry(p.join("/"))
                    .or_default()
                    .push((s.to_string(), n.clone()));
            }
        }
        for (p, members) in candidates {
            if members.len() >= 2 && best.as_ref().is_none_or(|b| members.len() > b.1.len()) {
                best = Some((p, members));
            }
        }
        let Some((pattern, members)) = best else {
            break;
        };
        for (_, n) in &members {
            left.remove(n);
        }
        out.push(Group { pattern, members });
    }
    for n in left {
        let segs: Vec<&str> = n.split('/').filter(|s| !s.is_empty()).collect();
        let guess = match segs.len() {
            0 => "agent".to_string(),
            1 => segs[0].to_string(),
            k => segs[k - 2].to_string(),
        };
        out.push(Group {
            pattern: n.clone(),
            members: vec![(guess, n)],
        });
    }
    out
}

impl Inspection {
    /// The table of topics (and `/tf` frames, task values), stable for a
    /// given bag.
    pub fn report(&self) -> String {
        let mut s = String::new();
        let first = self.topics.values().map(|t| t.first).min().unwrap_or(0);
        let last = self.topics.values().map(|t| t.last).max().unwrap_or(0);
        let _ = writeln!(
            s,
            "bag {}: {} file{}, {} bytes, {} messages on {} topics, log_time {first} to {last} ({:.3} s)",
            self.name,
            self.files,
            if self.files == 1 { "" } else { "s" },
            thousands(self.bytes),
            thousands(self.messages),
            self.topics.len(),
            (last - first) as f64 / 1e9
        );
        if let Some(t) = &self.truncated {
            let _ = writeln!(s, "truncated: {t}");
        }
        let w = self
            .topics
            .keys()
            .map(String::len)
            .max()
            .unwrap_or(5)
            .max(5);
        let tw = self
            .topics
            .values()
            .map(|t| t.schema.len())
            .max()
            .unwrap_or(4)
            .max(4);
        let _ = writeln!(
            s,
            "{:<w$}  {:<tw$}  {:>10}  {:>9}  {:>9}  {:>9}",
            "topic", "type", "messages", "rate Hz", "from s", "to s"
        );
        for (name, t) in &self.topics {
            let span = (t.last - t.first) as f64 / 1e9;
            let rate = if t.messages > 1 && span > 0.0 {
                format!("{:.2}", (t.messages - 1) as f64 / span)
            } else {
                "-".into()
            };
            let ty = if t.encoding == "cdr" {
                t.schema.clone()
            } else {
                format!("{} ({})", t.schema, t.encoding)
            };
            let _ = writeln!(
                s,
                "{name:<w$}  {ty:<tw$}  {:>10}  {rate:>9}  {:>9.3}  {:>9.3}",
                thousands(t.messages),
                (t.first - first) as f64 / 1e9,
                (t.last - first) as f64 / 1e9
            );
        }
        for (name, t) in &self.topics {
            if !t.children.is_empty() {
                let list: Vec<String> = t
                    .children
                    .iter()
                    .map(|(c, (parents, n))| {
                        format!(
                            "{c} (from {}, {n})",
                            parents.iter().cloned().collect::<Vec<_>>().join("|")
                        )
                    })
                    .collect();
                let _ = writeln!(s, "{name} child frames: {}", list.join(", "));
            }
            if let Some(v) = &t.values {
                if !t.document && !v.is_empty() {
                    let list: Vec<String> = v.iter().map(|(k, n)| format!("{k} ({n})")).collect();
                    let _ = writeln!(s, "{name} values: {}", list.join(", "));
                }
            }
            if t.document {
                let _ = writeln!(s, "{name}: a {FORMAT} experiment document");
            }
            match &t.task_fields {
                Some(Ok(f)) if !f.is_empty() => {
                    let list: Vec<String> = f.iter().map(|(p, ty)| format!("{p} ({ty})")).collect();
                    let _ = writeln!(
                        s,
                        "{name} fields a [[task]] `field` can read: {}",
                        list.join(", ")
                    );
                }
                Some(Err(e)) => {
                    let _ = writeln!(
                        s,
                        "{name}: the definition of {} does not parse: {e}",
                        t.schema
                    );
                }
                _ => {}
            }
            if t.decode_errors > 0 {
                let _ = writeln!(
                    s,
                    "{name}: {} messages do not decode as {}",
                    t.decode_errors, t.schema
                );
            }
        }
        s
    }

    /// The topics `keep` accepts, by type (in name order), each type's
    /// names grouped into patterns.
    fn groups_by_type(&self, keep: impl Fn(&Topic) -> bool) -> BTreeMap<String, Vec<Group>> {
        let mut by_type: BTreeMap<String, Vec<String>> = BTreeMap::new();
        for (n, t) in self.topics.iter().filter(|(_, t)| keep(t)) {
            by_type.entry(t.schema.clone()).or_default().push(n.clone());
        }
        by_type
            .into_iter()
            .map(|(ty, names)| (ty, group(&names)))
            .collect()
    }

    /// A starting mapping file for the bag.
    pub fn suggest(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# A starting mapping for {}, written by `ensemble replay --inspect`.\n# Check every entry against the run; the format is in sweeps/mappings/README.md.",
            self.name
        );
        let document = self
            .topics
            .iter()
            .find(|(_, t)| t.document)
            .map(|(n, _)| n.clone());
        let mut pose_agents: BTreeSet<String> = BTreeSet::new();
        // Pose topics, by type.
        for ty in PoseType::ALL {
            let names: Vec<String> = self
                .topics
                .iter()
                .filter(|(_, t)| t.schema == ty.name() && t.encoding == "cdr")
                .map(|(n, _)| n.clone())
                .collect();
            for g in group(&names) {
                let _ = writeln!(
                    s,
                    "\n[[pose]]\ntopic = {}\ntype = {}",
                    q(&g.pattern),
                    q(ty.name())
                );
                if !g.pattern.contains("{agent}") {
                    let _ = writeln!(s, "agent = {}", q(&g.members[0].0));
                }
                if let Some(t) = self.topics.get(&g.members[0].1) {
                    if let Some(parent) = common_parent(t) {
                        let _ = writeln!(s, "frame_id = {}", q(&parent));
                    }
                }
                pose_agents.extend(g.members.into_iter().map(|m| m.0));
            }
        }
        // Transforms: one entry per group of child frames.
        // Static transforms (`/tf_static`) hold fixed frames, not bodies.
        for (topic, t) in self
            .topics
            .iter()
            .filter(|(n, t)| t.schema == TF_MESSAGE && !n.ends_with("tf_static"))
        {
            let children: Vec<String> = t.children.keys().cloned().collect();
            for g in group(&children) {
                let fixed = !g.pattern.contains("{agent}");
                let _ = writeln!(
                    s,
                    "\n[[pose]]\ntopic = {}\ntype = {}\nchild_frame = {}",
                    q(topic),
                    q(PoseType::TransformStamped.name()),
                    q(&g.pattern)
                );
                if fixed {
                    let _ = writeln!(s, "agent = {}", q(&g.members[0].0));
                }
                let parents: BTreeSet<&String> = g
                    .members
                    .iter()
                    .filter_map(|(_, c)| t.children.get(c))
                    .flat_map(|(p, _)| p.iter())
                    .collect();
                if parents.len() == 1 {
                    let _ = writeln!(s, "frame_id = {}", q(parents.iter().next().expect("one")));
                }
                pose_agents.extend(g.members.into_iter().map(|m| m.0));
            }
        }
        // Task topics.
        let mut task_agents: BTreeSet<String> = BTreeSet::new();
        let task_like = |t: &Topic| {
            !t.document
                && t.encoding == "cdr"
                && t.values.as_ref().is_some_and(|v| !v.is_empty())
                && (t.schema == STRING_TYPE || INT_TYPES.iter().any(|i| i.0 == t.schema))
        };
        for (ty, groups) in self.groups_by_type(task_like) {
            let ty = ty.as_str();
            for g in groups {
                let _ = writeln!(s, "\n[[task]]\ntopic = {}\ntype = {}", q(&g.pattern), q(ty));
                if !g.pattern.contains("{agent}") {
                    let _ = writeln!(s, "agent = {}", q(&g.members[0].0));
                }
                if ty == STRING_TYPE {
                    let mut values: BTreeSet<&String> = BTreeSet::new();
                    for (_, n) in &g.members {
                        if let Some(v) = self.topics.get(n).and_then(|t| t.values.as_ref()) {
                            values.extend(v.keys());
                        }
                    }
                    if !values.iter().all(|v| v.trim().parse::<u32>().is_ok()) {
                        let _ = writeln!(
                            s,
                            "# The task index of each name (alphabetical here: check them)."
                        );
                        let entries: Vec<String> = values
                            .iter()
                            .enumerate()
                            .map(|(i, v)| format!("{} = {i}", q(v)))
                            .collect();
                        let _ = writeln!(s, "names = {{ {} }}", entries.join(", "));
                    }
                }
                task_agents.extend(g.members.into_iter().map(|m| m.0));
            }
        }
        // Custom types from outside the standard packages: commented entries
        // to complete by hand.
        let custom = |t: &Topic| {
            t.encoding == "cdr"
                && !STANDARD_PACKAGES.contains(&t.schema.split('/').next().unwrap_or(""))
                && matches!(&t.task_fields, Some(Ok(f)) if !f.is_empty())
        };
        for (ty, groups) in self.groups_by_type(custom) {
            let ty = ty.as_str();
            for g in groups {
                let Some(Some(Ok(fields))) =
                    self.topics.get(&g.members[0].1).map(|t| &t.task_fields)
                else {
                    continue;
                };
                let pick = fields
                    .iter()
                    .find(|(p, _)| p.rsplit('.').next().is_some_and(|l| l.contains("task")))
                    .unwrap_or(&fields[0]);
                let list: Vec<&str> = fields.iter().map(|(p, _)| p.as_str()).collect();
                let _ = writeln!(
                    s,
                    "\n# If this custom type holds the task, uncomment the entry and pick its field\n# (readable: {}).\n# [[task]]\n# topic = {}\n# type = {}",
                    list.join(", "),
                    q(&g.pattern),
                    q(ty)
                );
                if !g.pattern.contains("{agent}") {
                    let _ = writeln!(s, "# agent = {}", q(&g.members[0].0));
                }
                let _ = writeln!(s, "# field = {}", q(&pick.0));
            }
        }
        let _ = writeln!(s, "\n[experiment]");
        if let Some(d) = document {
            let _ = writeln!(s, "document = {}", q(&d));
            return s;
        }
        let p = q(PLACEHOLDER);
        let _ = writeln!(
            s,
            "# The bag has no experiment document: give the run's own values.\nmodel = {}  # example1, example2 or payoff\nreference = {p}  # example1: {{ k = {{ \"10\" = .., \"12\" = .., \"20\" = .., \"21\" = .. }}, y0 = [..] }}; example2: {{ mu = .., y0 = [..] }}; payoff: {{ payoff = [[..]], y0 = [..] }}\nalpha = {p}  # feedback gains, e.g. {{ \"10\" = 2.0 }}\ncontroller = {}  # centralized or distributed\nsensing_radius = {p}  # metres\narea = {p}  # [x extent, y extent] in metres\nt0 = \"first\"  # or a log time in nanoseconds, or {{ topic = \"/name\" }}",
            q(&format!("{PLACEHOLDER}: example1")),
            q(&format!("{PLACEHOLDER}: centralized")),
        );
        let only_pose: Vec<String> = pose_agents.difference(&task_agents).map(|a| q(a)).collect();
        if !only_pose.is_empty() {
            let _ = writeln!(
                s,
                "# Bodies with poses but no task topic:\nignore = [{}]",
                only_pose.join(", ")
            );
        }
        let agents: Vec<String> = task_agents
            .iter()
            .map(|a| format!("{} = \"physical\"", q(a)))
            .collect();
        let _ = writeln!(
            s,
            "# physical or simulated, per agent:\nagents = {{ {} }}",
            agents.join(", ")
        );
        s
    }
}

/// The one parent frame of a child-frame topic, if it has one.
fn common_parent(t: &Topic) -> Option<String> {
    let parents: BTreeSet<&String> = t.children.values().flat_map(|(p, _)| p.iter()).collect();
    (parents.len() == 1)
        .then(|| parents.into_iter().next().cloned())
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_differ_in_one_segment_form_a_pattern() {
        let names: Vec<String> = [
            "/tank/a/pose",
            "/tank/b/pose",
            "/tank/c/pose",
            "/vrpn/wand/pose",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        let g = group(&names);
        assert_eq!(g[0].pattern, "/tank/{agent}/pose");
        assert_eq!(
            g[0].members
                .iter()
                .map(|m| m.0.as_str())
                .collect::<Vec<_>>(),
            ["a", "b", "c"]
        );
        assert_eq!(g[1].pattern, "/vrpn/wand/pose");
        assert_eq!(g[1].members[0].0, "wand");
        let frames: Vec<String> = ["r1", "r2"].iter().map(|s| s.to_string()).collect();
        assert_eq!(group(&frames)[0].pattern, "{agent}");
    }
}
