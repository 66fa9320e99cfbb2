//! Tank log format v1 (see `tests/data/tank/README.md`): the
//! experiment description, the task and pose topics of every agent, and the
//! population counts replayed from the task changes.
//!
//! The file is read with one linear scan of the container
//! ([`super::mcap_read`]). While scanning, messages on channels whose topic
//! has the shape of a tank topic are decoded and kept per channel; once the
//! scan is over and `/tank/experiment` has given the agent set, the channels
//! of known agents are validated (schema name, encodings, decode errors),
//! merged per agent and ordered by `(log_time, file order)`. Channels of
//! unknown ids and all other topics are ignored. The experiment document
//! itself is parsed and checked by [`super::experiment`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use super::experiment::{parse_experiment, Agent, Experiment, ReferenceModel};

use super::cdr;
use super::mapped::MAX_STAMP_SKEW_NS;
use super::mcap_read::{self, Item, McapError, Record, ScanOptions};
use crate::error::{Error, Result};

/// The `format` value of tank log format v1.
pub const FORMAT: &str = "tank-log/1";
/// The experiment topic.
pub const EXPERIMENT_TOPIC: &str = "/tank/experiment";
/// Schema names required on the tank topics.
pub const STRING_SCHEMA: &str = "std_msgs/msg/String";
pub const POSE_SCHEMA: &str = "geometry_msgs/msg/PoseStamped";
pub const INT32_SCHEMA: &str = "std_msgs/msg/Int32";

/// Options of [`read_tank_log`].
#[derive(Debug, Clone, Default)]
pub struct ReadOptions {
    /// Accept a truncated file: read the readable prefix and flag the result
    /// with [`TankLog::partial`].
    pub allow_partial: bool,
}

/// A task message whose value differs from the agent's previous one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TaskChange {
    pub log_time_ns: u64,
    /// Agent index.
    pub agent: usize,
    pub from: usize,
    pub to: usize,
}

/// One pose message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub log_time_ns: u64,
    /// `header.stamp` in nanoseconds.
    pub stamp_ns: i64,
    pub x: f64,
    pub y: f64,
    /// Heading in radians from +x towards +y.
    pub yaw: f64,
}

/// Counts of what the reader saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadStats {
    /// Bytes in the file.
    pub bytes: u64,
    /// Records, including those inside chunks.
    pub records: u64,
    pub chunks: u64,
    /// All Message records.
    pub messages: u64,
    /// Messages on the tank topics (experiment, and pose and task of known agents).
    pub tank_messages: u64,
    /// The other messages.
    pub ignored_messages: u64,
}

/// A tank log read into memory.
#[derive(Debug, Clone)]
pub struct TankLog {
    pub path: PathBuf,
    /// log_time of the experiment message: the origin of experiment time.
    pub t0_ns: u64,
    pub experiment: Experiment,
    /// Task changes, ascending log_time (ties: file order).
    pub changes: Vec<TaskChange>,
    /// Task messages of known agents.
    pub task_messages: u64,
    /// Each agent's first task value (its task at t0); `None` only for an
    /// agent without task messages in a partial log.
    pub initial_tasks: Vec<Option<usize>>,
    /// Per agent index, ascending log_time (ties: file order).
    pub poses: Vec<Vec<PoseSample>>,
    /// Largest log_time of any tank message.
    pub last_log_time_ns: u64,
    /// Set when only a readable prefix of a truncated file was read.
    pub partial: Option<String>,
    pub stats: ReadStats,
}

/// One row of the ground truth: the t0 row or the counts after one change.
#[derive(Debug, Clone, PartialEq)]
pub struct CountRow {
    pub log_time_ns: u64,
    /// (log_time_ns - t0) / 1e9.
    pub t_s: f64,
    pub agent: Option<String>,
    pub from: Option<usize>,
    pub to: Option<usize>,
    pub counts: Vec<i64>,
}

impl TankLog {
    /// Number of tasks.
    pub fn m(&self) -> usize {
        self.experiment.initial_counts.len()
    }

    /// Number of agents.
    pub fn n(&self) -> usize {
        self.experiment.agents.len()
    }

    /// Experiment time in seconds of a log time.
    pub fn t_s(&self, log_time_ns: u64) -> f64 {
        (log_time_ns as i128 - self.t0_ns as i128) as f64 / 1e9
    }

    /// The ground-truth rows: the t0 row, then one per change with the counts
    /// after it.
    pub fn count_rows(&self) -> Vec<CountRow> {
        let mut counts = self.experiment.initial_counts.clone();
        let mut rows = Vec::with_capacity(self.changes.len() + 1);
        rows.push(CountRow {
            log_time_ns: self.t0_ns,
            t_s: 0.0,
            agent: None,
            from: None,
            to: None,
            counts: counts.clone(),
        });
        for c in &self.changes {
            if let Some(v) = counts.get_mut(c.from) {
                *v -= 1;
            }
            if let Some(v) = counts.get_mut(c.to) {
                *v += 1;
            }
            rows.push(CountRow {
                log_time_ns: c.log_time_ns,
                t_s: self.t_s(c.log_time_ns),
                agent: self.experiment.agents.get(c.agent).map(|a| a.id.clone()),
                from: Some(c.from),
                to: Some(c.to),
                counts: counts.clone(),
            });
        }
        rows
    }

    /// Population counts after replaying every task message with
    /// log_time <= `log_time_ns`.
    pub fn counts_at(&self, log_time_ns: u64) -> Vec<i64> {
        let mut counts = self.experiment.initial_counts.clone();
        for c in self
            .changes
            .iter()
            .take_while(|c| c.log_time_ns <= log_time_ns)
        {
            if let Some(v) = counts.get_mut(c.from) {
                *v -= 1;
            }
            if let Some(v) = counts.get_mut(c.to) {
                *v += 1;
            }
        }
        counts
    }
}

/// Reads and validates a tank log file.
pub fn read_tank_log(path: &Path, opts: &ReadOptions) -> Result<TankLog> {
    let bytes = crate::input::read_regular(path, crate::input::MAX_LOG_BYTES)?;
    parse_tank_log(path, &bytes, opts)
}

/// What a channel's topic makes it.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Kind {
    Experiment,
    Pose(String),
    Task(String),
    Other,
}

fn classify(topic: &str) -> Kind {
    if topic == EXPERIMENT_TOPIC {
        return Kind::Experiment;
    }
    let Some(rest) = topic.strip_prefix("/tank/") else {
        return Kind::Other;
    };
    let Some((id, leaf)) = rest.split_once('/') else {
        return Kind::Other;
    };
    if id.is_empty() {
        return Kind::Other;
    }
    match leaf {
        "pose" => Kind::Pose(id.to_string()),
        "task" => Kind::Task(id.to_string()),
        _ => Kind::Other,
    }
}

fn expected_schema(kind: &Kind) -> Option<&'static str> {
    match kind {
        Kind::Experiment => Some(STRING_SCHEMA),
        Kind::Pose(_) => Some(POSE_SCHEMA),
        Kind::Task(_) => Some(INT32_SCHEMA),
        Kind::Other => None,
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct SchemaDef {
    name: String,
    encoding: String,
    data: Vec<u8>,
}

#[derive(Debug)]
struct Chan {
    id: u16,
    schema_id: u16,
    topic: String,
    encoding: String,
    kind: Kind,
    /// Schema/encoding problem, found at the first message.
    problem: Option<String>,
    checked: bool,
    /// First payload that failed to decode.
    decode_error: Option<String>,
    messages: u64,
    poses: Vec<(u64, PoseSample)>,
    /// (log_time, file sequence, value)
    tasks: Vec<(u64, u64, i32)>,
}

struct ExperimentMsg {
    log_time: u64,
    place: String,
    text: String,
}

#[derive(Default)]
struct Collect {
    schemas: HashMap<u16, SchemaDef>,
    /// Channel id -> index in `chans` (`u32::MAX`: not defined).
    chan_index: Vec<u32>,
    chans: Vec<Chan>,
    experiment: Option<ExperimentMsg>,
    duplicate: Option<(u64, String)>,
    seq: u64,
}

fn msg_place(item: &Item<'_>, topic: &str, log_time: u64) -> String {
    format!(
        "topic {topic}: Message at {} (log_time {log_time})",
        item.place()
    )
}

impl Collect {
    fn chan(&self, id: u16) -> Option<usize> {
        match self.chan_index.get(usize::from(id)) {
            Some(&i) if i != u32::MAX => Some(i as usize),
            _ => None,
        }
    }

    fn visit(&mut self, item: &Item<'_>) -> std::result::Result<(), McapError> {
        match &item.record {
            Record::Schema(s) => {
                if s.id == 0 {
                    return Err(McapError::new(
                        item.file_offset(),
                        format!("Schema record at {}: schema id 0 is reserved", item.place()),
                    ));
                }
                let def = SchemaDef {
                    name: s.name.to_string(),
                    encoding: s.encoding.to_string(),
                    data: s.data.to_vec(),
                };
                match self.schemas.get(&s.id) {
                    Some(old) if *old != def => {
                        return Err(McapError::new(
                            item.file_offset(),
                            format!(
                                "Schema record at {}: schema id {} redefined (was `{}`, now `{}`)",
                                item.place(),
                                s.id,
                                old.name,
                                def.name
                            ),
                        ))
                    }
                    Some(_) => {}
                    None => {
                        self.schemas.insert(s.id, def);
                    }
                }
            }
            Record::Channel(c) => {
                if let Some(i) = self.chan(c.id) {
                    let old = &self.chans[i];
                    if old.topic != c.topic
                        || old.schema_id != c.schema_id
                        || old.encoding != c.message_encoding
                    {
                        return Err(McapError::new(
                            item.file_offset(),
                            format!(
                                "Channel record at {}: channel id {} redefined (was topic {} schema {} encoding `{}`, now topic {} schema {} encoding `{}`)",
                                item.place(),
                                c.id,
                                old.topic,
                                old.schema_id,
                                old.encoding,
                                c.topic,
                                c.schema_id,
                                c.message_encoding
                            ),
                        ));
                    }
                } else {
                    let slot = usize::from(c.id);
                    if self.chan_index.len() <= slot {
                        self.chan_index.resize(slot + 1, u32::MAX);
                    }
                    self.chan_index[slot] = self.chans.len() as u32;
                    self.chans.push(Chan {
                        id: c.id,
                        schema_id: c.schema_id,
                        topic: c.topic.to_string(),
                        encoding: c.message_encoding.to_string(),
                        kind: classify(c.topic),
                        problem: None,
                        checked: false,
                        decode_error: None,
                        messages: 0,
                        poses: Vec::new(),
                        tasks: Vec::new(),
                    });
                }
            }
            Record::Message(m) => {
                let seq = self.seq;
                self.seq += 1;
                let Some(ci) = self.chan(m.channel_id) else {
                    return Err(McapError::new(
                        item.file_offset(),
                        format!(
                            "Message at {} (log_time {}) refers to channel id {}, which no earlier Channel record defines",
                            item.place(),
                            m.log_time,
                            m.channel_id
                        ),
                    ));
                };
                let schemas = &self.schemas;
                let ch = &mut self.chans[ci];
                ch.messages += 1;
                if ch.kind == Kind::Other {
                    return Ok(());
                }
                if !ch.checked {
                    ch.checked = true;
                    ch.problem = channel_problem(ch, schemas);
                }
                let blocked = ch.problem.is_some() || ch.decode_error.is_some();
                let mut experiment_text: Option<Option<String>> = None;
                match &ch.kind {
                    Kind::Experiment if blocked => experiment_text = Some(None),
                    _ if blocked => {}
                    Kind::Pose(_) => match cdr::decode_pose_stamped(m.data) {
                        Ok(p) if p.frame_id == b"tank" && !stamp_on_log_clock(&p, m.log_time) => {
                            ch.decode_error = Some(format!(
                                "{}: header.stamp is {} s {} ns, {:.3} s from the log time: the stamps are on another clock (simulated time, a device clock) or malformed, and the poses are placed by them; a topic mapping with stamp = \"log\" reads such a log",
                                msg_place(item, &ch.topic, m.log_time),
                                p.stamp_sec,
                                p.stamp_nanosec,
                                (i128::from(p.stamp_ns()) - i128::from(m.log_time)) as f64 / 1e9
                            ))
                        }
                        Ok(p)
                            if p.frame_id == b"tank"
                                && !(p.position[0].is_finite() && p.position[1].is_finite()) =>
                        {
                            // A NaN never meets anyone and an infinity
                            // crosses every radius.
                            ch.decode_error = Some(format!(
                                "{}: the pose's position (x {}, y {}) is not finite",
                                msg_place(item, &ch.topic, m.log_time),
                                p.position[0],
                                p.position[1]
                            ))
                        }
                        Ok(p) if p.frame_id == b"tank" => ch.poses.push((
                            seq,
                            PoseSample {
                                log_time_ns: m.log_time,
                                stamp_ns: p.stamp_ns(),
                                x: p.position[0],
                                y: p.position[1],
                                yaw: p.yaw(),
                            },
                        )),
                        Ok(p) => {
                            ch.decode_error = Some(format!(
                                "{}: header.frame_id is \"{}\", expected \"tank\"",
                                msg_place(item, &ch.topic, m.log_time),
                                String::from_utf8_lossy(p.frame_id)
                            ))
                        }
                        Err(e) => {
                            ch.decode_error =
                                Some(format!("{}: {e}", msg_place(item, &ch.topic, m.log_time)))
                        }
                    },
                    Kind::Task(_) => match cdr::decode_int32(m.data) {
                        Ok(v) => ch.tasks.push((m.log_time, seq, v)),
                        Err(e) => {
                            ch.decode_error =
                                Some(format!("{}: {e}", msg_place(item, &ch.topic, m.log_time)))
                        }
                    },
                    Kind::Experiment => match cdr::decode_string(m.data) {
                        Ok(s) => experiment_text = Some(Some(s.to_string())),
                        Err(e) => {
                            ch.decode_error =
                                Some(format!("{}: {e}", msg_place(item, &ch.topic, m.log_time)));
                            experiment_text = Some(None);
                        }
                    },
                    Kind::Other => {}
                }
                if let Some(text) = experiment_text {
                    self.note_experiment(item, m.log_time, text);
                }
            }
            _ => {}
        }
        Ok(())
    }

    fn note_experiment(&mut self, item: &Item<'_>, log_time: u64, text: Option<String>) {
        if self.experiment.is_some() {
            if self.duplicate.is_none() {
                self.duplicate = Some((log_time, item.place()));
            }
            return;
        }
        self.experiment = Some(ExperimentMsg {
            log_time,
            place: item.place(),
            text: text.unwrap_or_default(),
        });
    }
}

fn channel_problem(ch: &Chan, schemas: &HashMap<u16, SchemaDef>) -> Option<String> {
    let want = expected_schema(&ch.kind)?;
    if ch.encoding != "cdr" {
        return Some(format!(
            "topic {}: channel {} has message_encoding `{}`, expected `cdr`",
            ch.topic, ch.id, ch.encoding
        ));
    }
    if ch.schema_id == 0 {
        return Some(format!(
            "topic {}: channel {} has no schema (schema_id 0), expected schema `{want}`",
            ch.topic, ch.id
        ));
    }
    let Some(s) = schemas.get(&ch.schema_id) else {
        return Some(format!(
            "topic {}: channel {} refers to schema id {}, which no earlier Schema record defines",
            ch.topic, ch.id, ch.schema_id
        ));
    };
    if s.name != want {
        return Some(format!(
            "topic {}: schema name is `{}`, expected `{want}`",
            ch.topic, s.name
        ));
    }
    if s.encoding != "ros2msg" {
        return Some(format!(
            "topic {}: schema `{}` has encoding `{}`, expected `ros2msg`",
            ch.topic, s.name, s.encoding
        ));
    }
    None
}

/// Reads and validates a tank log held in memory; `name` is used in messages.
pub fn parse_tank_log(name: &Path, bytes: &[u8], opts: &ReadOptions) -> Result<TankLog> {
    let err = |msg: String| Error::log(name, msg);
    let scan_opts = ScanOptions {
        allow_truncated: opts.allow_partial,
        ..ScanOptions::default()
    };
    let mut col = Collect::default();
    let sum = mcap_read::scan(bytes, &scan_opts, |item| col.visit(item)).map_err(|e| err(e.msg))?;
    let partial = sum.truncated.as_ref().map(|e| e.msg.clone());
    let partial_note = match &partial {
        Some(p) => format!(" (the file is truncated and only a prefix was read: {p})"),
        None => String::new(),
    };
    match (&sum.profile, &partial) {
        (Some(p), _) if p == "ros2" => {}
        (Some(p), _) => return Err(err(format!("Header profile is \"{p}\", expected \"ros2\""))),
        (None, Some(why)) => return Err(err(why.clone())),
        (None, None) => return Err(err("no Header record".into())),
    }

    // The experiment.
    for ch in col
        .chans
        .iter()
        .filter(|c| c.kind == Kind::Experiment && c.messages > 0)
    {
        if let Some(p) = ch.problem.as_ref().or(ch.decode_error.as_ref()) {
            return Err(err(p.clone()));
        }
    }
    let Some(exp_msg) = col.experiment.take() else {
        return Err(err(format!(
            "no {EXPERIMENT_TOPIC} message: the log must hold exactly one{partial_note}"
        )));
    };
    if let Some((lt, place)) = &col.duplicate {
        return Err(err(format!(
            "duplicate {EXPERIMENT_TOPIC} message: a second one at {place} (log_time {lt}) after the one at {} (log_time {}); the log must hold exactly one",
            exp_msg.place, exp_msg.log_time
        )));
    }
    let t0 = exp_msg.log_time;
    let experiment = parse_experiment(&exp_msg.text).map_err(|m| {
        err(format!(
            "{EXPERIMENT_TOPIC} (Message at {}): {m}",
            exp_msg.place
        ))
    })?;
    let m = experiment.initial_counts.len();
    let index: HashMap<&str, usize> = experiment
        .agents
        .iter()
        .enumerate()
        .map(|(i, a)| (a.id.as_str(), i))
        .collect();

    // Validate and merge the channels of known agents.
    let n = experiment.agents.len();
    let mut poses: Vec<Vec<(u64, PoseSample)>> = vec![Vec::new(); n];
    let mut tasks: Vec<(u64, u64, usize, i32)> = Vec::new();
    let mut tank_messages = 1u64;
    let mut last = t0;
    for ch in &mut col.chans {
        let agent = match &ch.kind {
            Kind::Pose(a) | Kind::Task(a) => a,
            _ => continue,
        };
        let Some(&ai) = index.get(agent.as_str()) else {
            continue;
        };
        if ch.messages == 0 {
            continue;
        }
        if let Some(p) = &ch.problem {
            return Err(err(p.clone()));
        }
        if let Some(p) = &ch.decode_error {
            return Err(err(p.clone()));
        }
        tank_messages += ch.messages;
        if let Kind::Pose(_) = ch.kind {
            if let Some(l) = ch.poses.iter().map(|p| p.1.log_time_ns).max() {
                last = last.max(l);
            }
            let dst = &mut poses[ai];
            if dst.is_empty() {
                *dst = std::mem::take(&mut ch.poses);
            } else {
                dst.append(&mut ch.poses);
            }
        } else {
            tasks.extend(ch.tasks.iter().map(|&(lt, seq, v)| (lt, seq, ai, v)));
        }
    }

    let mut pose_out: Vec<Vec<PoseSample>> = Vec::with_capacity(n);
    for mut p in poses {
        let sorted = p
            .windows(2)
            .all(|w| (w[0].1.log_time_ns, w[0].0) <= (w[1].1.log_time_ns, w[1].0));
        if !sorted {
            p.sort_unstable_by_key(|&(seq, s)| (s.log_time_ns, seq));
        }
        pose_out.push(p.into_iter().map(|(_, s)| s).collect());
    }

    // Replay the task messages.
    tasks.sort_unstable_by_key(|&(lt, seq, _, _)| (lt, seq));
    let task_messages = tasks.len() as u64;
    let mut current: Vec<Option<usize>> = vec![None; n];
    let mut changes = Vec::new();
    let mut first_tally = vec![0i64; m];
    let mut initial_tasks: Vec<Option<usize>> = vec![None; n];
    for &(lt, _, ai, v) in &tasks {
        let id = &experiment.agents[ai].id;
        let task = usize::try_from(v).ok().filter(|&t| t < m).ok_or_else(|| {
            err(format!(
                "topic /tank/{id}/task: task value {v} at log_time {lt} is out of range 0..{} (M = {m})",
                m.saturating_sub(1)
            ))
        })?;
        if lt < t0 {
            return Err(err(format!(
                "topic /tank/{id}/task: task message at log_time {lt} precedes t0 = {t0} (the {EXPERIMENT_TOPIC} log_time)"
            )));
        }
        last = last.max(lt);
        match current[ai] {
            None => {
                first_tally[task] += 1;
                initial_tasks[ai] = Some(task);
            }
            Some(prev) if prev != task => changes.push(TaskChange {
                log_time_ns: lt,
                agent: ai,
                from: prev,
                to: task,
            }),
            Some(_) => {}
        }
        current[ai] = Some(task);
    }
    let silent: Vec<&str> = experiment
        .agents
        .iter()
        .zip(&current)
        .filter(|(_, c)| c.is_none())
        .map(|(a, _)| a.id.as_str())
        .collect();
    let tally_ok = tally_fits(
        &first_tally,
        &experiment.initial_counts,
        partial.is_some() && !silent.is_empty(),
    );
    if !tally_ok {
        let mut msg = format!(
            "the first task values of the agents tally to {first_tally:?}, but initial_counts is {:?}",
            experiment.initial_counts
        );
        if !silent.is_empty() {
            msg.push_str(&format!(
                "; agents without any task message: {}",
                silent.join(", ")
            ));
        }
        msg.push_str(&partial_note);
        return Err(err(msg));
    }

    let stats = ReadStats {
        bytes: sum.bytes,
        records: sum.records,
        chunks: sum.chunks,
        messages: sum.messages,
        tank_messages,
        ignored_messages: sum.messages.saturating_sub(tank_messages),
    };
    Ok(TankLog {
        path: name.to_path_buf(),
        t0_ns: t0,
        experiment,
        changes,
        task_messages,
        initial_tasks,
        poses: pose_out,
        last_log_time_ns: last,
        partial,
        stats,
    })
}

/// Whether the agents' tasks at t0 (`tally`) agree with the document's
/// `initial_counts`: equal, or, in a partial log where some agent was never
/// heard from (`silent_in_partial`), no task above its count.
pub(crate) fn tally_fits(tally: &[i64], initial_counts: &[i64], silent_in_partial: bool) -> bool {
    if silent_in_partial {
        tally.iter().zip(initial_counts).all(|(a, b)| a <= b)
    } else {
        tally == initial_counts
    }
}

/// Whether a pose's `header.stamp` is a time on the log's clock: nanoseconds
/// below 1e9 and within [`MAX_STAMP_SKEW_NS`] of the message's log time
/// (the format has `header.stamp <= publish_time <= log_time`, the stamp
/// being the measurement's time).
fn stamp_on_log_clock(p: &cdr::PoseStamped<'_>, log_time: u64) -> bool {
    let skew = i128::from(p.stamp_ns()) - i128::from(log_time);
    p.stamp_nanosec < 1_000_000_000 && skew.unsigned_abs() <= MAX_STAMP_SKEW_NS
}
