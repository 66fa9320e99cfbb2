//! Reading a ROS 2 bag through a topic mapping ([`super::mapping`]) into
//! the same [`TankLog`] the tank log format v1 reader gives, so that replay,
//! its metrics and its tables are one code for both.
//!
//! Rules (documented in `sweeps/mappings/README.md`):
//! - a message belongs to a mapping entry when its topic matches the entry's
//!   topic (and, for transforms and odometry, its child frame the entry's
//!   child frame); everything else is ignored;
//! - the first message of each mapped channel is checked against the
//!   declared type (schema name, CDR encoding); a mismatch names the entry,
//!   the topic, the schema and that message (exit 2);
//! - each agent gets its poses from one `[[pose]]` entry and its task from
//!   one `[[task]]` entry: a second entry giving the same agent is an error;
//! - task messages are replayed in ascending log time (ties: bag order, the
//!   files in the order metadata.yaml lists them); an agent's task at t0 is
//!   its last value at or before t0, or else its first value; a change is a
//!   later message whose value differs from the agent's previous one.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use super::bag::{scan_bag, Bag, ChannelInfo, Msg};
use super::experiment::{parse_document, Dialect};
use super::log::{PoseSample, ReadStats, TankLog, TaskChange, FORMAT};
use super::mapping::{ExperimentSource, Mapping, Name, Stamp, TaskSource, T0};
use super::messages::{decode_int, decode_poses, PoseType, TaskType, STRING_TYPE, TF_MESSAGE};
use super::msgdef::{FieldReader, Value};
use crate::error::{Error, Result};

/// What a mapped channel feeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Src {
    Pose(usize),
    Task(usize),
    Document,
    T0,
}

/// One binding of a channel to a mapping entry.
/// The largest gap accepted between a pose's `header.stamp` and its log
/// time (10 s): beyond it the stamps are on another clock.
pub(crate) const MAX_STAMP_SKEW_NS: u128 = 10_000_000_000;

struct Bound {
    src: Src,
    /// The agent named by the topic (a pattern's capture or `agent`), or
    /// `None` when the child frame names it.
    agent: Option<String>,
    /// A TFMessage channel (a sequence of transforms).
    tf: bool,
    /// The reader of a custom task message.
    reader: Option<FieldReader>,
}

/// A task message's value before the number of tasks is known.
#[derive(Debug, Clone, Copy)]
enum TaskVal {
    Int(i128),
    /// From a names table.
    Named(i64),
}

#[derive(Default)]
struct AgentData {
    /// (entry, topic) that gave the poses and the task.
    pose_src: Option<(usize, String)>,
    task_src: Option<(usize, String)>,
    /// (log_time, bag order, sample)
    poses: Vec<(u64, u64, PoseSample)>,
    /// (log_time, bag order, value, topic)
    tasks: Vec<(u64, u64, TaskVal)>,
    first_log_time: Option<u64>,
}

struct Collect<'m> {
    map: &'m Mapping,
    bag: &'m Bag,
    bindings: HashMap<(usize, u16), Vec<Bound>>,
    /// Topics each pose/task entry matched.
    pose_topics: Vec<BTreeSet<String>>,
    task_topics: Vec<BTreeSet<String>>,
    /// Child frames seen on the topics of pose entries with a child frame
    /// (at most 64 kept), and whether any matched.
    children: Vec<(BTreeSet<String>, bool)>,
    /// Per pose entry without `frame_id`: the first pose's frame and where
    /// it was (poses in two frames are an error).
    frames: Vec<Option<(Vec<u8>, String)>>,
    agents: BTreeMap<String, AgentData>,
    /// Every topic with its schema name (for error messages).
    topics: BTreeMap<String, String>,
    document: Option<(u64, String, String)>,
    duplicate_document: Option<String>,
    t0_topic: Option<u64>,
    /// Messages that fed a mapping entry.
    mapped_messages: u64,
}

fn log_err(bag: &Bag, msg: impl std::fmt::Display) -> Error {
    Error::log(&bag.path, msg)
}

impl<'m> Collect<'m> {
    fn bind(&self, ch: &ChannelInfo, first: &Msg<'_>) -> Result<Vec<Bound>> {
        let mut out = Vec::new();
        for (i, p) in self.map.poses.iter().enumerate() {
            if let Some(a) = p.topic.capture(&ch.topic) {
                let agent = if p.topic.is_pattern() {
                    Some(a.to_string())
                } else if p.child_frame.as_ref().is_some_and(Name::is_pattern) {
                    None
                } else {
                    p.agent.clone()
                };
                out.push(Bound {
                    src: Src::Pose(i),
                    agent,
                    tf: ch.schema_name() == TF_MESSAGE,
                    reader: None,
                });
            }
        }
        for (i, t) in self.map.tasks.iter().enumerate() {
            if let Some(a) = t.topic.capture(&ch.topic) {
                let agent = if t.topic.is_pattern() {
                    Some(a.to_string())
                } else {
                    t.agent.clone()
                };
                out.push(Bound {
                    src: Src::Task(i),
                    agent,
                    tf: false,
                    reader: None,
                });
            }
        }
        match &self.map.experiment {
            ExperimentSource::Document(d) if *d == ch.topic => out.push(Bound {
                src: Src::Document,
                agent: None,
                tf: false,
                reader: None,
            }),
            ExperimentSource::Fields {
                t0: T0::Topic(t), ..
            } if *t == ch.topic => out.push(Bound {
                src: Src::T0,
                agent: None,
                tf: false,
                reader: None,
            }),
            _ => {}
        }
        // Check the declared types against the channel.
        for b in &mut out {
            let (key, declared) = match b.src {
                Src::Pose(i) => (
                    format!("{}.type", self.map.poses[i].key),
                    self.map.poses[i].ty.name().to_string(),
                ),
                Src::Task(i) => (
                    format!("{}.type", self.map.tasks[i].key),
                    self.map.tasks[i].ty.name().to_string(),
                ),
                Src::Document => ("experiment.document".to_string(), STRING_TYPE.to_string()),
                Src::T0 => continue,
            };
            if ch.message_encoding != "cdr" {
                return Err(log_err(
                    self.bag,
                    format!(
                        "topic {}: message_encoding `{}`{}; this reader decodes CDR (ROS 2) messages only{}",
                        ch.topic,
                        ch.message_encoding,
                        if ch.message_encoding == "ros1" { " (ROS 1 serialization)" } else { "" },
                        if ch.message_encoding == "ros1" { ": convert the bag to ROS 2 first (e.g. `rosbags-convert`)" } else { "" }
                    ),
                ));
            }
            let schema = ch.schema_name();
            let fits = match b.src {
                Src::Pose(i) => PoseType::of_schema(schema) == Some(self.map.poses[i].ty),
                _ => schema == declared,
            };
            if !fits {
                return Err(self.map.err(
                    &key,
                    format!(
                        "topic {} has schema `{}`, not the declared `{declared}` (first message: {})",
                        ch.topic,
                        if schema.is_empty() { "(none)" } else { schema },
                        first.place(self.bag)
                    ),
                ));
            }
            if let Src::Pose(i) = b.src {
                let p = &self.map.poses[i];
                if b.tf && p.child_frame.is_none() {
                    return Err(self.map.err(
                        &format!("{}.child_frame", p.key),
                        format!(
                            "topic {} is a {TF_MESSAGE}, which carries the transforms of many frames: give child_frame (this agent's frame, or a {{agent}} pattern)",
                            ch.topic
                        ),
                    ));
                }
            }
            if let Src::Task(i) = b.src {
                let t = &self.map.tasks[i];
                if let TaskType::Custom(name) = &t.ty {
                    let def = ch.schema.as_ref().filter(|s| !s.data.is_empty()).ok_or_else(|| {
                        self.map.err(
                            &format!("{}.type", t.key),
                            format!("topic {}: the bag holds no definition of {name}, so its fields cannot be found", ch.topic),
                        )
                    })?;
                    if def.encoding != "ros2msg" {
                        return Err(self.map.err(
                            &format!("{}.type", t.key),
                            format!(
                                "topic {}: the definition of {name} is `{}`; only ros2msg definitions are read",
                                ch.topic, def.encoding
                            ),
                        ));
                    }
                    let text = String::from_utf8_lossy(&def.data);
                    let reader = FieldReader::new(name, &text, &t.field).map_err(|m| {
                        self.map.err(
                            &format!("{}.field", t.key),
                            format!("topic {}: {m}", ch.topic),
                        )
                    })?;
                    // As for the std_msgs integers: a names table maps
                    // strings, and a number is the task's index itself.
                    if t.names.is_some() && !reader.carries_text() {
                        return Err(self.map.err(
                            &format!("{}.names", t.key),
                            format!(
                                "topic {}: field `{}` of {name} carries numbers: a names table is for strings",
                                ch.topic, t.field
                            ),
                        ));
                    }
                    b.reader = Some(reader);
                }
            }
        }
        Ok(out)
    }

    fn agent_entry(&mut self, agent: &str, src: Src, topic: &str) -> Result<&mut AgentData> {
        let map = self.map;
        let a = self.agents.entry(agent.to_string()).or_default();
        let (slot, i, kind) = match src {
            Src::Pose(i) => (&mut a.pose_src, i, "pose"),
            Src::Task(i) => (&mut a.task_src, i, "task"),
            _ => unreachable!("only pose and task entries give agents"),
        };
        match slot {
            Some((j, t)) if *j != i => {
                let (first, second) = match src {
                    Src::Pose(_) => (&map.poses[*j].key, &map.poses[i].key),
                    _ => (&map.tasks[*j].key, &map.tasks[i].key),
                };
                return Err(map.err(
                    second,
                    format!(
                        "agent {agent}'s {kind} is mapped twice: by {first} (topic {t}) and by {second} (topic {topic}); an agent has one {kind} source"
                    ),
                ));
            }
            Some(_) => {}
            None => *slot = Some((i, topic.to_string())),
        }
        Ok(a)
    }

    fn visit(&mut self, ch: &ChannelInfo, m: &Msg<'_>) -> Result<()> {
        self.topics
            .entry(ch.topic.clone())
            .or_insert_with(|| ch.schema_name().to_string());
        let key = (m.file, ch.id);
        if !self.bindings.contains_key(&key) {
            let b = self.bind(ch, m)?;
            self.bindings.insert(key, b);
        }
        let bindings = std::mem::take(self.bindings.get_mut(&key).expect("bound above"));
        let r = self.visit_bound(&bindings, ch, m);
        self.bindings.insert(key, bindings);
        r
    }

    fn visit_bound(&mut self, bindings: &[Bound], ch: &ChannelInfo, m: &Msg<'_>) -> Result<()> {
        let map = self.map;
        let mut used = false;
        for b in bindings {
            match b.src {
                Src::T0 => {
                    self.t0_topic = Some(self.t0_topic.map_or(m.log_time, |t| t.min(m.log_time)));
                }
                Src::Document => {
                    used = true;
                    let text = super::cdr::decode_string(m.data).map_err(|e| {
                        log_err(
                            self.bag,
                            format!("topic {}: {}: {e}", ch.topic, m.place(self.bag)),
                        )
                    })?;
                    if self.document.is_some() {
                        self.duplicate_document
                            .get_or_insert_with(|| m.place(self.bag));
                    } else {
                        self.document = Some((m.log_time, m.place(self.bag), text.to_string()));
                    }
                }
                Src::Pose(i) => {
                    self.pose_topics[i].insert(ch.topic.clone());
                    let p = &map.poses[i];
                    let mut local = Vec::new();
                    decode_poses(p.ty, b.tf, m.data, &mut local).map_err(|e| {
                        log_err(
                            self.bag,
                            format!("topic {}: {}: {e}", ch.topic, m.place(self.bag)),
                        )
                    })?;
                    for r in &local {
                        let agent: String = match (&b.agent, &p.child_frame) {
                            (Some(a), None) => a.clone(),
                            (Some(a), Some(c)) => {
                                let child =
                                    String::from_utf8_lossy(r.child_frame_id.unwrap_or_default());
                                if c.capture(&child).is_none() {
                                    self.note_child(i, &child);
                                    continue;
                                }
                                a.clone()
                            }
                            (None, Some(c)) => {
                                let child =
                                    String::from_utf8_lossy(r.child_frame_id.unwrap_or_default());
                                match c.capture(&child) {
                                    Some(a) if !a.is_empty() => a.to_string(),
                                    _ => {
                                        self.note_child(i, &child);
                                        continue;
                                    }
                                }
                            }
                            (None, None) => continue,
                        };
                        self.children[i].1 = true;
                        if let Some(f) = &p.frame_id {
                            if r.frame_id != f.as_bytes() {
                                return Err(log_err(
                                    self.bag,
                                    format!(
                                        "topic {}: {}: header.frame_id is \"{}\", but {}.frame_id says \"{f}\"",
                                        ch.topic,
                                        m.place(self.bag),
                                        String::from_utf8_lossy(r.frame_id),
                                        p.key
                                    ),
                                ));
                            }
                        }
                        if p.frame_id.is_none() && p.ty.has_header() {
                            match &self.frames[i] {
                                None => {
                                    self.frames[i] = Some((
                                        r.frame_id.to_vec(),
                                        format!("topic {}, {}", ch.topic, m.place(self.bag)),
                                    ))
                                }
                                Some((f, at)) if f.as_slice() != r.frame_id => {
                                    return Err(map.err(
                                        &format!("{}.frame_id", p.key),
                                        format!(
                                            "poses come in frame \"{}\" ({at}) and in frame \"{}\" (topic {}, {}): positions in two frames do not mix; set frame_id to the frame of the arena",
                                            String::from_utf8_lossy(f),
                                            String::from_utf8_lossy(r.frame_id),
                                            ch.topic,
                                            m.place(self.bag)
                                        ),
                                    ));
                                }
                                Some(_) => {}
                            }
                        }
                        let stamp_ns = match (p.stamp, r.stamp_ns) {
                            (Stamp::Header, Some(s)) => {
                                let skew = i128::from(s) - i128::from(m.log_time);
                                if skew.unsigned_abs() > MAX_STAMP_SKEW_NS {
                                    return Err(map.err(
                                        &format!("{}.stamp", p.key),
                                        format!(
                                            "topic {}: {}: header.stamp is {s} ns, {:.3} s from the log time: the stamps are on another clock (simulated time, a device clock); use stamp = \"log\"",
                                            ch.topic,
                                            m.place(self.bag),
                                            skew as f64 / 1e9
                                        ),
                                    ));
                                }
                                s
                            }
                            _ => i64::try_from(m.log_time).unwrap_or(i64::MAX),
                        };
                        if !(r.x.is_finite() && r.y.is_finite()) {
                            // A NaN never meets anyone and an infinity
                            // crosses every radius: the encounters would
                            // change without a word.
                            return Err(log_err(
                                self.bag,
                                format!(
                                    "topic {}: {}: the pose's position (x {}, y {}) is not finite",
                                    ch.topic,
                                    m.place(self.bag),
                                    r.x,
                                    r.y
                                ),
                            ));
                        }
                        let sample = PoseSample {
                            log_time_ns: m.log_time,
                            stamp_ns,
                            x: r.x - p.origin[0],
                            y: r.y - p.origin[1],
                            yaw: r.yaw,
                        };
                        let (lt, seq) = (m.log_time, m.seq);
                        let a = self.agent_entry(&agent, Src::Pose(i), &ch.topic)?;
                        a.poses.push((lt, seq, sample));
                        a.first_log_time = Some(a.first_log_time.map_or(lt, |t| t.min(lt)));
                        used = true;
                    }
                }
                Src::Task(i) => {
                    self.task_topics[i].insert(ch.topic.clone());
                    let t = &map.tasks[i];
                    let place = || m.place(self.bag);
                    let bad = |e: String| {
                        log_err(self.bag, format!("topic {}: {}: {e}", ch.topic, place()))
                    };
                    let val = match &t.ty {
                        TaskType::Int { name, size, signed } => {
                            TaskVal::Int(decode_int(m.data, name, *size, *signed).map_err(bad)?)
                        }
                        TaskType::String => {
                            let s = super::cdr::decode_string(m.data).map_err(bad)?;
                            text_value(map, t, s, &ch.topic, &place())?
                        }
                        TaskType::Custom(_) => {
                            let r = b.reader.as_ref().expect("compiled when bound");
                            match r
                                .read(m.data)
                                .map_err(|e| bad(format!("{}: {e}", t.ty.name())))?
                            {
                                Value::Int(v) => TaskVal::Int(v),
                                Value::Text(s) => text_value(map, t, &s, &ch.topic, &place())?,
                            }
                        }
                    };
                    let Some(agent) = b.agent.clone() else {
                        continue;
                    };
                    let (lt, seq) = (m.log_time, m.seq);
                    let a = self.agent_entry(&agent, Src::Task(i), &ch.topic)?;
                    a.tasks.push((lt, seq, val));
                    a.first_log_time = Some(a.first_log_time.map_or(lt, |t| t.min(lt)));
                    used = true;
                }
            }
        }
        if used {
            self.mapped_messages += 1;
        }
        Ok(())
    }

    fn note_child(&mut self, i: usize, child: &str) {
        let seen = &mut self.children[i].0;
        if seen.len() < 64 {
            seen.insert(child.to_string());
        }
    }
}

fn text_value(map: &Mapping, t: &TaskSource, s: &str, topic: &str, place: &str) -> Result<TaskVal> {
    match &t.names {
        Some(names) => match names.get(s) {
            Some(&v) => Ok(TaskVal::Named(v)),
            None => Err(map.err(
                &format!("{}.names", t.key),
                format!(
                    "topic {topic}: task \"{s}\" ({place}) is not in the names table (it has {})",
                    names.keys().map(|k| format!("\"{k}\"")).collect::<Vec<_>>().join(", ")
                ),
            )),
        },
        None => s.trim().parse::<i128>().map(TaskVal::Int).map_err(|_| {
            map.err(
                &format!("{}.names", t.key),
                format!(
                    "topic {topic} carries the text \"{s}\" ({place}): give a names table from the task names to task indices"
                ),
            )
        }),
    }
}

/// Reads a bag through a mapping.
///
/// # Errors
/// A mapping that does not fit the bag (exit 2, naming the key), or a bad
/// bag (exit 3).
pub fn read_mapped(bag: &Bag, map: &Mapping, allow_partial: bool) -> Result<TankLog> {
    let mut col = Collect {
        map,
        bag,
        bindings: HashMap::new(),
        pose_topics: vec![BTreeSet::new(); map.poses.len()],
        task_topics: vec![BTreeSet::new(); map.tasks.len()],
        children: vec![(BTreeSet::new(), false); map.poses.len()],
        frames: vec![None; map.poses.len()],
        agents: BTreeMap::new(),
        topics: BTreeMap::new(),
        document: None,
        duplicate_document: None,
        t0_topic: None,
        mapped_messages: 0,
    };
    let sum = scan_bag(bag, allow_partial, |ch, m| col.visit(ch, m))?;
    let partial = sum.truncated.clone();

    // Every entry must have found its topics.
    let listing = |col: &Collect<'_>| -> String {
        col.topics
            .iter()
            .map(|(t, s)| format!("{t} ({s})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for (i, p) in map.poses.iter().enumerate() {
        if col.pose_topics[i].is_empty() {
            return Err(no_topic(map, &p.key, &p.topic, &listing(&col)));
        }
        if p.child_frame.is_some() && !col.children[i].1 {
            let seen: Vec<&str> = col.children[i].0.iter().map(String::as_str).collect();
            return Err(map.err(
                &format!("{}.child_frame", p.key),
                format!(
                    "no transform on {} has a child frame matching \"{}\" (child frames seen: {})",
                    col.pose_topics[i]
                        .iter()
                        .cloned()
                        .collect::<Vec<_>>()
                        .join(", "),
                    p.child_frame.as_ref().map(Name::text).unwrap_or_default(),
                    if seen.is_empty() {
                        "none".to_string()
                    } else {
                        seen.join(", ")
                    }
                ),
            ));
        }
    }
    for (i, t) in map.tasks.iter().enumerate() {
        if col.task_topics[i].is_empty() {
            return Err(no_topic(map, &t.key, &t.topic, &listing(&col)));
        }
    }

    // The experiment, the agents and t0.
    let (experiment, t0, doc_route) = match &map.experiment {
        ExperimentSource::Document(topic) => {
            let Some((lt, place, text)) = col.document.take() else {
                return Err(map.err(
                    "experiment.document",
                    format!("no message on {topic} in the bag"),
                ));
            };
            if let Some(second) = &col.duplicate_document {
                return Err(log_err(
                    bag,
                    format!("duplicate {topic} message: a second one at {second} after the one at {place}; the bag must hold exactly one"),
                ));
            }
            let e = super::experiment::parse_experiment(&text)
                .map_err(|m| log_err(bag, format!("{topic} ({place}): {m}")))?;
            (e, lt, true)
        }
        ExperimentSource::Fields {
            doc,
            agents,
            ignore,
            initial_counts: _,
            t0,
        } => {
            for id in ignore {
                if !col.agents.contains_key(id) {
                    return Err(map.err(
                        "experiment.ignore",
                        format!(
                            "agent {id} is on no mapped topic (agents found: {})",
                            col.agents.keys().cloned().collect::<Vec<_>>().join(", ")
                        ),
                    ));
                }
            }
            let kept: Vec<&String> = col.agents.keys().filter(|a| !ignore.contains(a)).collect();
            if let Some(listed) = agents {
                if let Some(id) = ignore.iter().find(|id| listed.contains_key(id.as_str())) {
                    return Err(map.err(
                        "experiment.ignore",
                        format!("agent {id} is both listed in experiment.agents and ignored: an agent is one or the other"),
                    ));
                }
                for id in listed.keys() {
                    if !col.agents.contains_key(id) {
                        return Err(map.err(
                            &format!("experiment.agents.{id}"),
                            format!(
                                "agent {id} is on no mapped topic (agents found: {})",
                                col.agents.keys().cloned().collect::<Vec<_>>().join(", ")
                            ),
                        ));
                    }
                }
                if let Some(a) = kept.iter().find(|a| !listed.contains_key(a.as_str())) {
                    return Err(map.err(
                        "experiment.agents",
                        format!("the bag has agent {a} (on {}), which the list does not hold: add it, or put it in experiment.ignore", where_found(&col.agents[a.as_str()])),
                    ));
                }
            }
            for a in &kept {
                let d = &col.agents[a.as_str()];
                if d.tasks.is_empty() {
                    let key = d
                        .pose_src
                        .as_ref()
                        .map(|(i, _)| map.poses[*i].key.clone())
                        .unwrap_or_else(|| "task".into());
                    return Err(map.err(
                        &key,
                        format!(
                            "agent {a} has poses on {} but no task messages: map its task topic, or put it in experiment.ignore",
                            where_found(d)
                        ),
                    ));
                }
            }
            if kept.is_empty() {
                return Err(map.err("task", "no agent is left on the mapped topics"));
            }
            let t0 = match t0 {
                T0::At(ns) => *ns,
                T0::First => kept
                    .iter()
                    .filter_map(|a| col.agents[a.as_str()].first_log_time)
                    .min()
                    .unwrap_or(0),
                T0::Topic(t) => col.t0_topic.ok_or_else(|| {
                    map.err("experiment.t0", format!("no message on {t} in the bag"))
                })?,
            };
            let mut d = doc.clone();
            d.insert("format".into(), FORMAT.into());
            let kinds: serde_json::Map<String, serde_json::Value> = kept
                .iter()
                .map(|a| {
                    let kind = agents
                        .as_ref()
                        .and_then(|l| l.get(a.as_str()))
                        .map_or("physical", String::as_str);
                    (a.to_string(), kind.into())
                })
                .collect();
            d.insert("agents".into(), serde_json::Value::Object(kinds));
            // initial_counts is checked once the tasks are replayed: a
            // placeholder of the right length lets the rest be validated.
            let m = d
                .get("reference")
                .and_then(|r| r.get("y0"))
                .and_then(|y| y.as_array())
                .map_or(0, Vec::len);
            let mut placeholder = vec![0i64; m];
            if let Some(first) = placeholder.first_mut() {
                *first = kept.len() as i64;
            }
            d.insert("initial_counts".into(), placeholder.into());
            let e = parse_document(serde_json::Value::Object(d), Dialect::Mapping)
                .map_err(|msg| map.err("experiment", msg))?;
            (e, t0, false)
        }
    };

    let m = experiment.initial_counts.len();
    let n = experiment.agents.len();
    for t in &map.tasks {
        if let Some(names) = &t.names {
            if let Some((k, v)) = names.iter().find(|(_, &v)| v as u64 >= m as u64) {
                return Err(map.err(
                    &format!("{}.names.{k}", t.key),
                    format!(
                        "task index {v} is out of range 0..{} (M = {m})",
                        m.saturating_sub(1)
                    ),
                ));
            }
        }
    }
    let index: HashMap<&str, usize> = experiment
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| (a.id.as_str(), i))
        .collect();
    let mut poses: Vec<Vec<PoseSample>> = vec![Vec::new(); n];
    let mut tasks: Vec<(u64, u64, usize, TaskVal)> = Vec::new();
    let mut last = t0;
    for (id, d) in &mut col.agents {
        let Some(&ai) = index.get(id.as_str()) else {
            continue;
        };
        if let Some(l) = d.poses.iter().map(|p| p.0).max() {
            last = last.max(l);
        }
        d.poses.sort_by_key(|p| (p.0, p.1));
        poses[ai] = d.poses.iter().map(|p| p.2).collect();
        tasks.extend(d.tasks.iter().map(|&(lt, seq, v)| (lt, seq, ai, v)));
    }
    tasks.sort_unstable_by_key(|&(lt, seq, _, _)| (lt, seq));
    let task_messages = tasks.len() as u64;
    let mut current: Vec<Option<usize>> = vec![None; n];
    let mut initial_tasks: Vec<Option<usize>> = vec![None; n];
    let mut changes = Vec::new();
    for &(lt, _, ai, v) in &tasks {
        let id = &experiment.agents[ai].id;
        let task = match v {
            TaskVal::Named(k) => k as usize,
            TaskVal::Int(x) => usize::try_from(x).ok().filter(|&t| t < m).ok_or_else(|| {
                log_err(
                    bag,
                    format!(
                        "agent {id}: task value {x} at log_time {lt} is out of range 0..{} (M = {m})",
                        m.saturating_sub(1)
                    ),
                )
            })?,
        };
        last = last.max(lt);
        match current[ai] {
            None => {}
            Some(prev) if prev != task && lt > t0 => changes.push(TaskChange {
                log_time_ns: lt,
                agent: ai,
                from: prev,
                to: task,
            }),
            Some(_) => {}
        }
        current[ai] = Some(task);
        // The last value at or before t0 is the state at t0; an agent not
        // heard from by then starts in its first value.
        if lt <= t0 || initial_tasks[ai].is_none() {
            initial_tasks[ai] = Some(task);
        }
    }
    let mut tally = vec![0i64; m];
    for t in initial_tasks.iter().flatten() {
        tally[*t] += 1;
    }
    if doc_route {
        let silent = initial_tasks.iter().any(Option::is_none);
        if !super::log::tally_fits(
            &tally,
            &experiment.initial_counts,
            partial.is_some() && silent,
        ) {
            return Err(log_err(
                bag,
                format!(
                    "the agents' tasks at t0 tally to {tally:?}, but initial_counts is {:?}",
                    experiment.initial_counts
                ),
            ));
        }
    } else if let ExperimentSource::Fields {
        initial_counts: Some(given),
        ..
    } = &map.experiment
    {
        if *given != tally {
            return Err(map.err(
                "experiment.initial_counts",
                format!("{given:?}, but the agents' tasks at t0 tally to {tally:?}"),
            ));
        }
    }
    let mut experiment = experiment;
    if !doc_route {
        experiment.initial_counts = tally.clone();
        if let Some(obj) = experiment.json.as_object_mut() {
            obj.insert("initial_counts".into(), tally.clone().into());
        }
    }
    let stats = ReadStats {
        bytes: sum.bytes,
        records: sum.records,
        chunks: sum.chunks,
        messages: sum.messages,
        tank_messages: col.mapped_messages,
        ignored_messages: sum.messages.saturating_sub(col.mapped_messages),
    };
    Ok(TankLog {
        path: bag.path.clone(),
        t0_ns: t0,
        experiment,
        changes,
        task_messages,
        initial_tasks,
        poses,
        last_log_time_ns: last,
        partial,
        stats,
    })
}

fn where_found(d: &AgentData) -> String {
    d.pose_src
        .iter()
        .chain(d.task_src.iter())
        .map(|(_, t)| t.clone())
        .collect::<Vec<_>>()
        .join(", ")
}

fn no_topic(map: &Mapping, key: &str, topic: &Name, listing: &str) -> Error {
    let what = if topic.is_pattern() {
        format!(
            "the pattern \"{}\" matches no topic in the bag",
            topic.text()
        )
    } else {
        format!("no topic \"{}\" in the bag", topic.text())
    };
    map.err(
        &format!("{key}.topic"),
        format!(
            "{what} (its topics: {})",
            if listing.is_empty() { "none" } else { listing }
        ),
    )
}
