//! `ensemble replay --mapping` and `--inspect` on ROS 2 bags that are not
//! in tank log format v1: a lab-like rosbag2 directory made from the
//! centralized fixture (4 bodies on `/tf`, 6 simulated agents on odometry,
//! tasks as `std_msgs/String`, an unrelated camera topic, split in two
//! files), the shipped tank-v1 mapping on both fixtures, the errors of wrong
//! mappings, `--inspect` snapshots, and mutated bags.
//!
//! The lab bag under tests/data/rosbag2/ex1_lab/ and its mapping are written
//! by [`lab_bag`]; after a change to it, regenerate them with
//! `ENSEMBLE_BLESS=1 cargo test --test main mapping::`, which also rewrites
//! the `--inspect` snapshots in tests/data/inspect/.

use crate::common;

use common::bin;
use ensemble::output::read_parquet;
use ensemble::tank::bag::{Bag, BagFile};
use ensemble::tank::cdr::decode_pose_stamped;
use ensemble::tank::mcap_read::{self, Record, ScanOptions};
use polars::prelude::*;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const CENTRAL: &str = "ex1_centralized_s101";
const DISTRIB: &str = "ex1_distributed_s102";
/// The lab's task names, by task index.
const NAMES: [&str; 3] = ["forage", "monitor", "patrol"];

fn fixture(name: &str) -> PathBuf {
    Path::new(ROOT).join(format!("tests/data/tank/{name}.mcap"))
}

fn lab_dir() -> PathBuf {
    Path::new(ROOT).join("tests/data/rosbag2/ex1_lab")
}

fn lab_mapping() -> PathBuf {
    Path::new(ROOT).join("tests/data/rosbag2/ex1_lab.toml")
}

fn blessing() -> bool {
    std::env::var_os("ENSEMBLE_BLESS").is_some()
}

// ---------------------------------------------------------------- CDR

struct Cdr(Vec<u8>);

impl Cdr {
    fn new() -> Cdr {
        Cdr(vec![0, 1, 0, 0])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.align(8);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
    }
    fn header(&mut self, stamp_ns: i64, frame: &str) {
        self.i32(stamp_ns.div_euclid(1_000_000_000) as i32);
        self.u32(stamp_ns.rem_euclid(1_000_000_000) as u32);
        self.string(frame);
    }
}

const HEADER_DEF: &str =
    "================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

const VEC_QUAT_DEF: &str =
    "================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x 0
float64 y 0
float64 z 0
float64 w 1
";

fn schema_text(name: &str) -> String {
    match name {
        "tf2_msgs/msg/TFMessage" => format!(
            "geometry_msgs/TransformStamped[] transforms\n================================================================================\nMSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\nTransform transform\n{HEADER_DEF}================================================================================\nMSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n{VEC_QUAT_DEF}"
        ),
        "nav_msgs/msg/Odometry" => format!(
            "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n{HEADER_DEF}================================================================================\nMSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n================================================================================\nMSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n================================================================================\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n================================================================================\nMSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n================================================================================\nMSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n{VEC_QUAT_DEF}"
        ),
        "sensor_msgs/msg/CompressedImage" => {
            format!("std_msgs/Header header\nstring format\nuint8[] data\n{HEADER_DEF}")
        }
        _ => "string data\n".to_string(),
    }
}

// ---------------------------------------------------------------- the lab bag

/// A message of the lab bag: topic, log time, publish time, payload.
struct Out {
    topic: String,
    schema: &'static str,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// The centralized fixture's messages in the lab's layout, sorted by log
/// time (stable, so equal times keep the fixture's order), and its
/// experiment document.
fn lab_messages(src: &[u8]) -> (Vec<Out>, serde_json::Value) {
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut doc = serde_json::Value::Null;
    let mut raw: Vec<(String, u64, u64, Vec<u8>)> = Vec::new();
    mcap_read::scan(src, &ScanOptions::default(), |item| {
        match &item.record {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic.to_string());
            }
            Record::Message(m) => raw.push((
                topics[&m.channel_id].clone(),
                m.log_time,
                m.publish_time,
                m.data.to_vec(),
            )),
            _ => {}
        }
        Ok(())
    })
    .unwrap();
    let mut out = Vec::new();
    for (topic, log_time, publish_time, data) in raw {
        if topic == "/tank/experiment" {
            doc = serde_json::from_slice(&data[8..data.len() - 1]).unwrap();
            continue;
        }
        let Some(rest) = topic.strip_prefix("/tank/") else {
            continue;
        };
        let Some((agent, leaf)) = rest.split_once('/') else {
            continue;
        };
        let msg = |topic: String, schema, data| Out {
            topic,
            schema,
            log_time,
            publish_time,
            data,
        };
        match leaf {
            "pose" => {
                let p = decode_pose_stamped(&data).unwrap();
                let mut c = Cdr::new();
                if agent.starts_with("masv") {
                    // Motion capture: one transform per message on /tf.
                    c.u32(1);
                    c.header(p.stamp_ns(), "world");
                    c.string(agent);
                    for v in p.position.iter().chain(&p.orientation) {
                        c.f64(*v);
                    }
                    out.push(msg("/tf".into(), "tf2_msgs/msg/TFMessage", c.0));
                } else {
                    c.header(p.stamp_ns(), "world");
                    c.string(&format!("{agent}/base_link"));
                    for v in p.position.iter().chain(&p.orientation) {
                        c.f64(*v);
                    }
                    for _ in 0..36 + 6 + 36 {
                        c.f64(0.0);
                    }
                    out.push(msg(
                        format!("/sim/{agent}/odom"),
                        "nav_msgs/msg/Odometry",
                        c.0,
                    ));
                }
            }
            "task" => {
                let v = i32::from_le_bytes(data[4..8].try_into().unwrap());
                let mut c = Cdr::new();
                c.string(NAMES[v as usize]);
                out.push(msg(
                    format!("/{agent}/task_state"),
                    "std_msgs/msg/String",
                    c.0,
                ));
            }
            _ => {}
        }
    }
    // A camera at 2 Hz with small pseudo-random frames.
    let first = out.iter().map(|m| m.log_time).min().unwrap();
    let last = out.iter().map(|m| m.log_time).max().unwrap();
    let mut state = 0x5eed_u64;
    let mut t = first + 3_000_000;
    while t < last {
        let mut c = Cdr::new();
        c.header(t as i64 - 1_000_000, "camera");
        c.string("jpeg");
        c.u32(256);
        for _ in 0..256 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            c.0.push((state >> 56) as u8);
        }
        out.push(Out {
            topic: "/camera/image_raw/compressed".into(),
            schema: "sensor_msgs/msg/CompressedImage",
            log_time: t,
            publish_time: t,
            data: c.0,
        });
        t += 500_000_000;
    }
    out.sort_by_key(|m| m.log_time);
    (out, doc)
}

/// One MCAP file of the bag; channel ids are given in reverse order in the
/// second file (ids are per file).
fn write_file(msgs: &[&Out], reverse_ids: bool) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(512 << 10))
        .compression_threads(0)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let mut topics: Vec<(&str, &str)> = msgs.iter().map(|m| (m.topic.as_str(), m.schema)).collect();
    topics.sort_unstable();
    topics.dedup();
    if reverse_ids {
        topics.reverse();
    }
    let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
    let mut channels: BTreeMap<&str, u16> = BTreeMap::new();
    for (topic, schema) in &topics {
        let sid = match schemas.get(schema) {
            Some(&s) => s,
            None => {
                let s = w
                    .add_schema(schema, "ros2msg", schema_text(schema).as_bytes())
                    .unwrap();
                schemas.insert(schema, s);
                s
            }
        };
        let cid = w.add_channel(sid, topic, "cdr", &BTreeMap::new()).unwrap();
        channels.insert(topic, cid);
    }
    for (seq, m) in msgs.iter().enumerate() {
        let h = mcap::records::MessageHeader {
            channel_id: channels[m.topic.as_str()],
            sequence: seq as u32,
            log_time: m.log_time,
            publish_time: m.publish_time,
        };
        w.write_to_known_channel(&h, &m.data).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

/// The lab bag's files (name, bytes), its metadata.yaml and its mapping
/// (with the fixture's experiment filled in).
fn lab_bag(src: &[u8], name: &str) -> (Vec<(String, Vec<u8>)>, String, String) {
    let (msgs, doc) = lab_messages(src);
    let first = msgs.first().unwrap().log_time;
    let last = msgs.last().unwrap().log_time;
    let mid = first + (last - first) / 2;
    let (a, b): (Vec<&Out>, Vec<&Out>) = msgs.iter().partition(|m| m.log_time < mid);
    let files = vec![
        (format!("{name}_0.mcap"), write_file(&a, false)),
        (format!("{name}_1.mcap"), write_file(&b, true)),
    ];
    let mut counts: BTreeMap<(&str, &str), u64> = BTreeMap::new();
    for m in &msgs {
        *counts.entry((m.topic.as_str(), m.schema)).or_default() += 1;
    }
    let mut yaml = format!(
        "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  duration:\n    nanoseconds: {}\n  starting_time:\n    nanoseconds_since_epoch: {first}\n  message_count: {}\n  topics_with_message_count:\n",
        last - first,
        msgs.len()
    );
    for ((topic, schema), n) in &counts {
        yaml.push_str(&format!(
            "    - topic_metadata:\n        name: {topic}\n        type: {schema}\n        serialization_format: cdr\n        offered_qos_profiles: \"\"\n      message_count: {n}\n"
        ));
    }
    yaml.push_str("  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n");
    for (f, _) in &files {
        yaml.push_str(&format!("    - {f}\n"));
    }
    let o = doc.as_object().unwrap();
    let r = &o["reference"];
    let agents: Vec<String> = o["agents"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| format!("{k} = {}", v))
        .collect();
    let kv = |v: &serde_json::Value| -> String {
        v.as_object()
            .unwrap()
            .iter()
            .map(|(k, x)| format!("\"{k}\" = {x}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let t0: u64 = std::fs::read_to_string(
        Path::new(ROOT).join(format!("tests/data/tank/{CENTRAL}.counts.csv")),
    )
    .unwrap()
    .lines()
    .nth(1)
    .unwrap()
    .split(',')
    .next()
    .unwrap()
    .parse()
    .unwrap();
    let mapping = format!(
        "# The lab-like bag made from {CENTRAL}.mcap (see tests/mapping.rs).\n\n[[pose]]\ntopic = \"/tf\"\ntype = \"geometry_msgs/msg/TransformStamped\"\nchild_frame = \"{{agent}}\"\nframe_id = \"world\"\n\n[[pose]]\ntopic = \"/sim/{{agent}}/odom\"\ntype = \"nav_msgs/msg/Odometry\"\nframe_id = \"world\"\n\n[[task]]\ntopic = \"/{{agent}}/task_state\"\ntype = \"std_msgs/msg/String\"\nnames = {{ forage = 0, monitor = 1, patrol = 2 }}\n\n{}",
        experiment_section(&doc, t0, &agents, &kv(&r["k"]), &kv(&o["alpha"]))
    );
    (files, yaml, mapping)
}

/// The `[experiment]` table of the lab mapping: the fixture's document.
fn experiment_section(
    doc: &serde_json::Value,
    t0: u64,
    agents: &[String],
    k: &str,
    alpha: &str,
) -> String {
    let o = doc.as_object().unwrap();
    format!(
        "[experiment]\nmodel = {}\nreference = {{ k = {{ {k} }}, y0 = {} }}\nalpha = {{ {alpha} }}\ncontroller = {}\nsensing_radius = {}\narea = {}\nt0 = {t0}\nagents = {{ {} }}\n",
        o["model"],
        o["reference"]["y0"],
        o["controller"],
        o["sensing_radius"],
        o["area"],
        agents.join(", ")
    )
}

#[test]
fn the_lab_bag_is_what_the_generator_writes() {
    let src = std::fs::read(fixture(CENTRAL)).unwrap();
    let (files, yaml, mapping) = lab_bag(&src, "ex1_lab");
    let dir = lab_dir();
    if blessing() {
        std::fs::create_dir_all(&dir).unwrap();
        for (n, b) in &files {
            std::fs::write(dir.join(n), b).unwrap();
        }
        std::fs::write(dir.join("metadata.yaml"), &yaml).unwrap();
        std::fs::write(lab_mapping(), &mapping).unwrap();
    }
    for (n, b) in &files {
        assert!(
            std::fs::read(dir.join(n)).unwrap() == *b,
            "{n} differs from the generator's: regenerate with ENSEMBLE_BLESS=1"
        );
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("metadata.yaml")).unwrap(),
        yaml
    );
    assert_eq!(std::fs::read_to_string(lab_mapping()).unwrap(), mapping);
}

// ---------------------------------------------------------------- replay

fn replay(args: &[&std::ffi::OsStr], out: &Path) {
    bin()
        .arg("replay")
        .args(args)
        .arg("--events")
        .arg("--out")
        .arg(out)
        .arg("--quiet")
        .assert()
        .success();
}

/// The frame without the columns that name the log or time the run.
fn strip(df: DataFrame) -> DataFrame {
    let drop: Vec<&str> = ["log", "wall_s"]
        .into_iter()
        .filter(|c| df.column(c).is_ok())
        .collect();
    df.drop_many(drop)
}

fn same_tables(a: &Path, b: &Path, tables: &[&str]) {
    for t in tables {
        let x = strip(read_parquet(&a.join(t)).unwrap());
        let y = strip(read_parquet(&b.join(t)).unwrap());
        assert!(x.height() > 0, "{t} is empty");
        assert!(x.equals_missing(&y), "{t} differs:\n{x}\n{y}");
    }
}

#[test]
fn the_lab_bag_replays_to_the_tank_log_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("v1"), tmp.path().join("lab"));
    replay(&[fixture(CENTRAL).as_os_str()], &a);
    replay(
        &[
            lab_dir().as_os_str(),
            "--mapping".as_ref(),
            lab_mapping().as_os_str(),
        ],
        &b,
    );
    same_tables(
        &a,
        &b,
        &[
            "events.parquet",
            "timeseries.parquet",
            "trials.parquet",
            "interactions.parquet",
        ],
    );
    // The bag's other topics were read past: 120 s of camera frames.
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join("manifest.json")).unwrap()).unwrap();
    let v1: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(m["logs"][0]["task_changes"], 83);
    assert!(
        m["logs"][0]["messages"].as_u64().unwrap()
            > v1["logs"][0]["messages"].as_u64().unwrap() - 1 + 200
    );
}

#[test]
fn the_tank_v1_mapping_gives_the_built_in_readers_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let map = Path::new(ROOT).join("sweeps/mappings/tank-v1.toml");
    for log in [CENTRAL, DISTRIB] {
        let (a, b) = (
            tmp.path().join(format!("{log}-v1")),
            tmp.path().join(format!("{log}-map")),
        );
        replay(&[fixture(log).as_os_str()], &a);
        replay(
            &[
                fixture(log).as_os_str(),
                "--mapping".as_ref(),
                map.as_os_str(),
            ],
            &b,
        );
        bin()
            .args(["check", "--exact", "--baseline"])
            .arg(&a)
            .arg("--candidate")
            .arg(&b)
            .assert()
            .success();
        same_tables(&a, &b, &["events.parquet", "trials.parquet"]);
        // The log column too: the same file.
        let x = read_parquet(&a.join("trials.parquet")).unwrap();
        let y = read_parquet(&b.join("trials.parquet")).unwrap();
        assert!(x
            .column("log")
            .unwrap()
            .equals_missing(y.column("log").unwrap()));
    }
}

// ---------------------------------------------------------------- inspect

fn inspect(bag: &Path) -> String {
    let out = bin()
        .arg("replay")
        .arg("--inspect")
        .arg(bag)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn inspect_output_is_stable() {
    let dir = Path::new(ROOT).join("tests/data/inspect");
    for (bag, name) in [
        (fixture(CENTRAL), CENTRAL),
        (fixture(DISTRIB), DISTRIB),
        (lab_dir(), "ex1_lab"),
    ] {
        let text = inspect(&bag);
        let snap = dir.join(format!("{name}.txt"));
        if blessing() {
            std::fs::create_dir_all(&dir).unwrap();
            std::fs::write(&snap, &text).unwrap();
        }
        let want = std::fs::read_to_string(&snap).unwrap();
        assert!(
            text == want,
            "--inspect {name} changed:\n{text}\n(regenerate with ENSEMBLE_BLESS=1)"
        );
    }
}

#[test]
fn the_suggested_mapping_replays_once_the_experiment_is_filled_in() {
    let tmp = tempfile::tempdir().unwrap();
    let suggested = inspect(&lab_dir());
    assert!(
        suggested.contains("child_frame = \"{agent}\""),
        "{suggested}"
    );
    assert!(
        suggested.contains("topic = \"/sim/{agent}/odom\""),
        "{suggested}"
    );
    assert!(
        !suggested.contains("camera/image_raw/compressed\"\n"),
        "{suggested}"
    );
    // As written, the placeholders are refused.
    let raw = common::write(tmp.path(), "raw.toml", &suggested);
    let out = bin()
        .arg("replay")
        .arg(lab_dir())
        .arg("--mapping")
        .arg(&raw)
        .arg("--out")
        .arg(tmp.path().join("x"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("placeholder"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Fill in only [experiment], from the lab mapping.
    let filled_exp = std::fs::read_to_string(lab_mapping()).unwrap();
    let exp = &filled_exp[filled_exp.find("[experiment]").unwrap()..];
    let head = &suggested[..suggested.find("[experiment]").unwrap()];
    let filled = common::write(tmp.path(), "filled.toml", &format!("{head}{exp}"));
    let (a, b) = (tmp.path().join("v1"), tmp.path().join("suggested"));
    replay(&[fixture(CENTRAL).as_os_str()], &a);
    replay(
        &[
            lab_dir().as_os_str(),
            "--mapping".as_ref(),
            filled.as_os_str(),
        ],
        &b,
    );
    same_tables(
        &a,
        &b,
        &["events.parquet", "trials.parquet", "timeseries.parquet"],
    );
    // On a tank log it suggests the tank-v1 mapping's entries.
    let v1 = inspect(&fixture(CENTRAL));
    for line in [
        "topic = \"/tank/{agent}/pose\"",
        "topic = \"/tank/{agent}/task\"",
        "document = \"/tank/experiment\"",
    ] {
        assert!(v1.contains(line), "{line}: {v1}");
    }
}

// ---------------------------------------------------------------- wrong mappings

#[test]
fn wrong_mappings_exit_2_naming_the_key() {
    let tmp = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(lab_mapping()).unwrap();
    let cases: [(&str, String, &[&str]); 8] = [
        (
            "a topic that does not exist",
            good.replace("topic = \"/tf\"", "topic = \"/tf_mocap\"\nagent = \"masv1\"").replace("child_frame = \"{agent}\"", "child_frame = \"masv1\""),
            &["`pose[0].topic`", "no topic \"/tf_mocap\""],
        ),
        (
            "a type mismatch",
            good.replace("type = \"nav_msgs/msg/Odometry\"", "type = \"geometry_msgs/msg/PoseStamped\""),
            &["`pose[1].type`", "/sim/", "schema `nav_msgs/msg/Odometry`", "log_time"],
        ),
        (
            "a task name not in the table",
            good.replace("monitor = 1, ", ""),
            &["`task[0].names`", "\"monitor\"", "log_time"],
        ),
        (
            "a pattern that matches no topic",
            good.replace("/sim/{agent}/odom", "/sim/{agent}/odometry"),
            &["`pose[1].topic`", "the pattern \"/sim/{agent}/odometry\" matches no topic"],
        ),
        (
            "two mappings of one agent",
            good.replacen(
                "[[task]]",
                "[[pose]]\ntopic = \"/sim/sim1/odom\"\ntype = \"nav_msgs/msg/Odometry\"\nagent = \"sim1\"\n\n[[task]]",
                1,
            ),
            &["`pose[2]`", "agent sim1's pose is mapped twice", "pose[1]"],
        ),
        (
            "/tf without a child frame",
            good.replace("child_frame = \"{agent}\"", "agent = \"masv1\""),
            &["`pose[0].child_frame`", "carries the transforms of many frames"],
        ),
        (
            "a child frame pattern that matches no transform",
            good.replace("child_frame = \"{agent}\"", "child_frame = \"mocap/{agent}\""),
            &["`pose[0].child_frame`", "child frames seen: masv1, masv2, masv3, masv4"],
        ),
        (
            "an agent both listed and ignored",
            good.replace("agents = {", "ignore = [\"sim1\"]\nagents = {"),
            &["`experiment.ignore`", "agent sim1 is both listed in experiment.agents and ignored"],
        ),
    ];
    for (what, text, wants) in cases {
        assert_ne!(text, good, "{what}: the case did not change the mapping");
        let m = common::write(tmp.path(), "m.toml", &text);
        let out = bin()
            .arg("replay")
            .arg(lab_dir())
            .arg("--mapping")
            .arg(&m)
            .arg("--out")
            .arg(tmp.path().join("out"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{what}: {err}");
        assert!(err.contains("m.toml"), "{what}: {err}");
        for w in wants {
            assert!(err.contains(w), "{what}: `{w}` not in: {err}");
        }
    }
    // A bag directory without --mapping, and a ROS 1 encoded channel.
    let out = bin()
        .arg("replay")
        .arg(lab_dir())
        .arg("--out")
        .arg(tmp.path().join("o"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(3));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--mapping"));
    // A fixed t0 with two bags, and --inspect of two bags (one mapping
    // file each): usage errors, exit 2.
    let out = bin()
        .arg("replay")
        .args([lab_dir(), lab_dir()])
        .arg("--mapping")
        .arg(lab_mapping())
        .arg("--out")
        .arg(tmp.path().join("o2"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr)
        .contains("`experiment.t0`: a fixed log time fits one bag"));
    let out = bin()
        .arg("replay")
        .arg("--inspect")
        .args([lab_dir(), lab_dir()])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--inspect: takes one bag"));
}

// ---------------------------------------------------------------- in memory

fn mem_bag(files: Vec<(String, Vec<u8>)>) -> Bag {
    Bag {
        path: PathBuf::from("lab"),
        files: files
            .into_iter()
            .map(|(n, b)| BagFile {
                path: PathBuf::from(n),
                bytes: Some(b),
                zstd: false,
            })
            .collect(),
    }
}

#[test]
fn task_state_before_t0_sets_the_state_at_t0() {
    // t0 two seconds into the run: the changes before it are not events,
    // and the counts at t0 are the states then.
    let src = std::fs::read(fixture(CENTRAL)).unwrap();
    let (files, _, mapping) = lab_bag(&src, "lab");
    let bag = mem_bag(files);
    let map = ensemble::tank::mapping::parse_mapping(Path::new("m.toml"), &mapping).unwrap();
    let full = ensemble::tank::mapped::read_mapped(&bag, &map, false).unwrap();
    let v1 = ensemble::tank::log::read_tank_log(&fixture(CENTRAL), &Default::default()).unwrap();
    assert_eq!(full.changes, v1.changes);
    assert_eq!(full.poses, v1.poses);
    let t0 = full.t0_ns + 2_000_000_000;
    let late = mapping.replace(&format!("t0 = {}", full.t0_ns), &format!("t0 = {t0}"));
    let map = ensemble::tank::mapping::parse_mapping(Path::new("m.toml"), &late).unwrap();
    let log = ensemble::tank::mapped::read_mapped(&bag, &map, false).unwrap();
    let before: Vec<_> = full
        .changes
        .iter()
        .filter(|c| c.log_time_ns <= t0)
        .collect();
    assert!(!before.is_empty());
    assert_eq!(log.changes.len(), full.changes.len() - before.len());
    assert_eq!(log.experiment.initial_counts, full.counts_at(t0));
}

/// A small deterministic generator (SplitMix64).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

#[test]
fn mutated_lab_bags_never_panic() {
    // The lab bag's first 1.5 s, uncompressed and without CRCs so that the
    // mutations reach records and payloads.
    let src = std::fs::read(fixture(CENTRAL)).unwrap();
    let (msgs, _) = lab_messages(&src);
    let t0 = msgs[0].log_time;
    let few: Vec<&Out> = msgs
        .iter()
        .filter(|m| m.log_time < t0 + 1_500_000_000)
        .collect();
    let (_, _, mapping) = lab_bag(&src, "lab");
    let map = ensemble::tank::mapping::parse_mapping(
        Path::new("m.toml"),
        &mapping.replace(
            &mapping[mapping.find("t0 = ").unwrap()..mapping.find("\nagents").unwrap()],
            "t0 = \"first\"",
        ),
    )
    .unwrap();
    let plain = |m: &[&Out]| {
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(None)
            .chunk_size(Some(4096))
            .calculate_chunk_crcs(false)
            .calculate_data_section_crc(false)
            .calculate_summary_section_crc(false)
            .create(Cursor::new(Vec::new()))
            .unwrap();
        let mut ids = BTreeMap::new();
        for o in m {
            if !ids.contains_key(&o.topic) {
                let s = w
                    .add_schema(o.schema, "ros2msg", schema_text(o.schema).as_bytes())
                    .unwrap();
                ids.insert(
                    o.topic.clone(),
                    w.add_channel(s, &o.topic, "cdr", &BTreeMap::new()).unwrap(),
                );
            }
            let h = mcap::records::MessageHeader {
                channel_id: ids[&o.topic],
                sequence: 0,
                log_time: o.log_time,
                publish_time: o.publish_time,
            };
            w.write_to_known_channel(&h, &o.data).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    };
    let half = few.len() / 2;
    let seeds = [plain(&few[..half]), plain(&few[half..])];
    let ok = ensemble::tank::mapped::read_mapped(
        &mem_bag(vec![
            ("a".into(), seeds[0].clone()),
            ("b".into(), seeds[1].clone()),
        ]),
        &map,
        false,
    );
    assert!(ok.is_ok(), "{:?}", ok.err());
    // A truncated first file ends the readable prefix: the second file's
    // messages were read after a gap of unknown changes.
    let cut = seeds[0][..seeds[0].len() * 3 / 5].to_vec();
    let changes = |files: Vec<(String, Vec<u8>)>| {
        let log = ensemble::tank::mapped::read_mapped(&mem_bag(files), &map, true).unwrap();
        assert!(log.partial.is_some());
        log.changes
            .iter()
            .map(|c| (c.log_time_ns, c.from, c.to))
            .collect::<Vec<_>>()
    };
    assert_eq!(
        changes(vec![
            ("a".into(), cut.clone()),
            ("b".into(), seeds[1].clone())
        ]),
        changes(vec![("a".into(), cut)])
    );
    let mut rng = Rng(0x1ab_ba6);
    let (mut good, mut bad) = (0u32, 0u32);
    for round in 0..6_000 {
        let k = round % 2;
        let mut b = seeds[k].clone();
        for _ in 0..1 + rng.below(3) {
            let at = rng.below(b.len());
            match rng.below(5) {
                0 => b[at] ^= 1 << rng.below(8),
                1 => b[at] = rng.next() as u8,
                2 => b.truncate(at),
                3 => {
                    let end = (at + 1 + rng.below(64)).min(b.len());
                    b.drain(at..end);
                }
                _ => {
                    let v = [u64::MAX, 1 << 40, u32::MAX as u64, 0][rng.below(4)];
                    let end = (at + 8).min(b.len());
                    b[at..end].copy_from_slice(&v.to_le_bytes()[..end - at]);
                }
            }
        }
        let mut files = vec![
            ("a".to_string(), seeds[0].clone()),
            ("b".to_string(), seeds[1].clone()),
        ];
        files[k].1 = b;
        let bag = mem_bag(files);
        for partial in [false, true] {
            match ensemble::tank::mapped::read_mapped(&bag, &map, partial) {
                Ok(log) => {
                    good += 1;
                    assert_eq!(log.count_rows().len(), log.changes.len() + 1);
                }
                Err(_) => bad += 1,
            }
        }
        let _ = ensemble::tank::inspect::inspect(&bag, true).map(|i| (i.report(), i.suggest()));
    }
    assert!(good > 100 && bad > 100, "ok {good}, errors {bad}");
}

#[test]
fn a_mapping_without_poses_keeps_the_task_tables_and_counts_no_encounters() {
    // The lab mapping less its two [[pose]] entries.
    let text = std::fs::read_to_string(lab_mapping()).unwrap();
    let start = text.find("[[pose]]").unwrap();
    let end = text.find("[[task]]").unwrap();
    let tasks_only = format!("{}{}", &text[..start], &text[end..]);
    assert!(!tasks_only.contains("pose"));
    let tmp = tempfile::tempdir().unwrap();
    let map = tmp.path().join("tasks.toml");
    std::fs::write(&map, tasks_only).unwrap();
    let (a, b) = (tmp.path().join("full"), tmp.path().join("tasks"));
    for (out, m) in [(&a, lab_mapping()), (&b, map)] {
        replay(
            &[lab_dir().as_os_str(), "--mapping".as_ref(), m.as_os_str()],
            out,
        );
    }
    // The run ends at the last mapped message: without poses (10 Hz to
    // 120 s) that is the last task message (1 Hz), so the grid ends a
    // second earlier and is otherwise the same.
    same_tables(&a, &b, &["events.parquet"]);
    let full_ts = strip(read_parquet(&a.join("timeseries.parquet")).unwrap());
    let bare_ts = strip(read_parquet(&b.join("timeseries.parquet")).unwrap());
    let last = bare_ts.column("t").unwrap().f64().unwrap().max().unwrap();
    assert_eq!(last, 119.0);
    let head = full_ts.head(Some(bare_ts.height()));
    // Y*(t) is integrated to the run's end: the last steps of the shorter
    // integration round differently.
    let ystar = |df: &DataFrame| df.column("ystar").unwrap().f64().unwrap().clone();
    let gap = ystar(&head)
        .into_no_null_iter()
        .zip(ystar(&bare_ts).into_no_null_iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(gap < 1e-10, "ystar differs by {gap}");
    let (head, bare_ts) = (head.drop("ystar").unwrap(), bare_ts.drop("ystar").unwrap());
    assert!(
        head.equals_missing(&bare_ts),
        "timeseries:\n{head}\n{bare_ts}"
    );
    let full = read_parquet(&a.join("interactions.parquet")).unwrap();
    let bare = read_parquet(&b.join("interactions.parquet")).unwrap();
    assert_eq!(full.height(), bare.height());
    // The switch counts need no poses (no change falls in the last second);
    // the encounter columns are zero without poses.
    assert!(full
        .column("switches")
        .unwrap()
        .equals_missing(bare.column("switches").unwrap()));
    let total = |df: &DataFrame, c: &str| -> f64 {
        df.column(c)
            .unwrap()
            .cast(&DataType::Float64)
            .unwrap()
            .f64()
            .unwrap()
            .sum()
            .unwrap_or(0.0)
    };
    for c in ["encounters", "contact_pair_s", "switches_in_contact"] {
        assert!(total(&full, c) > 0.0, "the full replay has no {c}");
        assert_eq!(total(&bare, c), 0.0, "{c} without poses");
    }
}

/// The entries of a mapping for the bag `scripts/rosbags_rewrite.py` writes;
/// its `[experiment]` is the lab mapping's.
const REWRITTEN: &str = r#"
[[pose]]
topic = "/tf"
type = "geometry_msgs/msg/TransformStamped"
child_frame = "{agent}"
frame_id = "world"

[[pose]]
topic = "/sim/{agent}/pose"
type = "geometry_msgs/msg/PoseWithCovarianceStamped"
frame_id = "world"

[[task]]
topic = "/{agent}/state"
type = "lab_msgs/msg/RobotState"
field = "status.task"

[[task]]
topic = "/{agent}/task"
type = "std_msgs/msg/UInt8"

"#;

/// An independent rosbag2 implementation (Python `rosbags`) reads the lab
/// bag, deserializes it with its own CDR code and writes it back as another
/// rosbag2 MCAP bag, in other message types (a custom message with its own
/// definition among them), plain and whole-file zstd compressed: replayed
/// through the matching mapping each gives the lab bag's tables exactly. `.ci/run` installs rosbags and runs it with
/// `cargo test --test main -- --ignored mapping::`.
#[test]
#[ignore = "needs python3 with rosbags: cargo test --test main -- --ignored mapping::"]
fn a_bag_written_by_rosbags_replays_to_the_same_tables() {
    let tmp = tempfile::tempdir().unwrap();
    let lab = std::fs::read_to_string(lab_mapping()).unwrap();
    let experiment = &lab[lab.find("[experiment]").unwrap()..];
    let map = tmp.path().join("rewritten.toml");
    std::fs::write(&map, format!("{REWRITTEN}{experiment}")).unwrap();
    let a = tmp.path().join("lab");
    replay(
        &[
            lab_dir().as_os_str(),
            "--mapping".as_ref(),
            lab_mapping().as_os_str(),
        ],
        &a,
    );
    // Plain, and with rosbag2's whole-file zstd compression.
    for flags in [&[][..], &["--zstd-file"][..]] {
        let bag = tmp.path().join(format!("rewritten{}", flags.len()));
        let status = std::process::Command::new("python3")
            .arg(Path::new(ROOT).join("scripts/rosbags_rewrite.py"))
            .arg(lab_dir())
            .arg(&bag)
            .args(flags)
            .status()
            .expect("python3 runs");
        assert!(
            status.success(),
            "scripts/rosbags_rewrite.py {flags:?} failed"
        );
        let b = tmp.path().join(format!("rosbags{}", flags.len()));
        replay(
            &[bag.as_os_str(), "--mapping".as_ref(), map.as_os_str()],
            &b,
        );
        same_tables(
            &a,
            &b,
            &[
                "events.parquet",
                "timeseries.parquet",
                "trials.parquet",
                "interactions.parquet",
            ],
        );
        // --inspect reads the peer's message definitions: the custom type's
        // readable fields, and a commented entry with the task field picked.
        let report = inspect(&bag);
        for want in [
            "/masv1/state fields a [[task]] `field` can read: robot (string), status.task (uint8), status.ok (bool)",
            "# topic = \"/{agent}/state\"\n# type = \"lab_msgs/msg/RobotState\"\n# field = \"status.task\"",
            "topic = \"/sim/{agent}/pose\"\ntype = \"geometry_msgs/msg/PoseWithCovarianceStamped\"",
        ] {
            assert!(report.contains(want), "no {want:?} in:\n{report}");
        }
    }
}

/// The `[experiment]` of the small synthetic bags: two tasks, a payoff
/// reference.
const TWO_TASKS: &str = r#"[experiment]
model = "payoff"
reference = { payoff = [[0, 1], [1, 0]], y0 = [0.5, 0.5] }
alpha = { "01" = 1.0 }
controller = "centralized"
sensing_radius = 0.3
area = [3.0, 2.0]
"#;

#[test]
fn pose2d_origin_and_a_t0_topic() {
    // Two agents with Pose2D poses (log-time stamps) and Int32 tasks, and a
    // start topic: t0 is its message, positions are shifted by `origin`,
    // and the task changes before t0 only set the state at t0.
    let s = 1_000_000_000u64;
    let t_start = 1_700_000_005 * s;
    let base = t_start - 5 * s;
    let mut msgs: Vec<Out> = Vec::new();
    let mut push = |topic: &str, schema: &'static str, t: u64, data: Vec<u8>| {
        msgs.push(Out {
            topic: topic.into(),
            schema,
            log_time: t,
            publish_time: t,
            data,
        })
    };
    let mut start = Cdr::new();
    start.string("go");
    push("/start", "std_msgs/msg/String", t_start, start.0);
    let raw = |agent: usize, k: u64| -> (f64, f64, f64) {
        (
            1.5 + 0.1 * k as f64 + agent as f64,
            2.25 - 0.05 * k as f64,
            0.3 * agent as f64 - 1.0,
        )
    };
    for (ai, a) in ["a", "b"].into_iter().enumerate() {
        for k in 0..=20u64 {
            let (x, y, th) = raw(ai, k);
            let mut c = Cdr::new();
            c.f64(x);
            c.f64(y);
            c.f64(th);
            push(
                &format!("/r/{a}/pose2d"),
                "geometry_msgs/msg/Pose2D",
                base + s + k * s / 2,
                c.0,
            );
        }
    }
    // (agent, seconds after base, task): a is 1 at t0 (set at 3 s), b is 1.
    let tasks = [
        ("a", 1, 0),
        ("a", 3, 1),
        ("a", 7, 0),
        ("b", 2, 1),
        ("b", 6, 1),
        ("b", 8, 0),
    ];
    for (a, t, v) in tasks {
        let mut c = Cdr::new();
        c.i32(v);
        push(
            &format!("/r/{a}/task"),
            "std_msgs/msg/Int32",
            base + t * s,
            c.0,
        );
    }
    msgs.sort_by_key(|m| m.log_time);
    let refs: Vec<&Out> = msgs.iter().collect();
    let bag = mem_bag(vec![("two.mcap".into(), write_file(&refs, false))]);
    let text = format!(
        "{}{TWO_TASKS}t0 = {{ topic = \"/start\" }}\n",
        r#"
[[pose]]
topic = "/r/{agent}/pose2d"
type = "geometry_msgs/msg/Pose2D"
origin = [1.0, 2.0]

[[task]]
topic = "/r/{agent}/task"
type = "std_msgs/msg/Int32"

"#
    );
    let map = ensemble::tank::mapping::parse_mapping(Path::new("two.toml"), &text).unwrap();
    let log = ensemble::tank::mapped::read_mapped(&bag, &map, false).unwrap();
    assert_eq!(log.t0_ns, t_start);
    assert_eq!(log.experiment.initial_counts, vec![0, 2]);
    let ids: Vec<&str> = log
        .experiment
        .agents
        .iter()
        .map(|a| a.id.as_str())
        .collect();
    assert_eq!(ids, ["a", "b"]);
    let changes: Vec<(u64, usize, usize, usize)> = log
        .changes
        .iter()
        .map(|c| (c.log_time_ns, c.agent, c.from, c.to))
        .collect();
    assert_eq!(changes, [(base + 7 * s, 0, 1, 0), (base + 8 * s, 1, 1, 0)]);
    assert_eq!(log.last_log_time_ns, base + 11 * s);
    for (ai, poses) in log.poses.iter().enumerate() {
        assert_eq!(poses.len(), 21);
        for (k, p) in poses.iter().enumerate() {
            let (x, y, th) = raw(ai, k as u64);
            let lt = base + s + k as u64 * s / 2;
            assert_eq!(p.log_time_ns, lt);
            assert_eq!(p.stamp_ns, lt as i64, "Pose2D is stamped with its log time");
            assert_eq!((p.x, p.y, p.yaw), (x - 1.0, y - 2.0, th));
        }
    }
}

/// An MCAP file in memory with one message, the int32 1 in CDR, on
/// `topic` (message encoding `encoding`), under a schema `(name, ros2msg
/// definition)` and the Header profile `profile`.
fn one_message_file(
    profile: &str,
    (schema, def): (&str, &[u8]),
    topic: &str,
    encoding: &str,
) -> Vec<u8> {
    let mut w = mcap::WriteOptions::new()
        .profile(profile)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let sid = w.add_schema(schema, "ros2msg", def).unwrap();
    let cid = w
        .add_channel(sid, topic, encoding, &BTreeMap::new())
        .unwrap();
    let h = mcap::records::MessageHeader {
        channel_id: cid,
        sequence: 0,
        log_time: 1,
        publish_time: 1,
    };
    w.write_to_known_channel(&h, &[0, 1, 0, 0, 1, 0, 0, 0])
        .unwrap();
    w.finish().unwrap();
    w.into_inner().into_inner()
}

#[test]
fn a_names_table_on_a_numeric_custom_field_is_refused() {
    // A custom message whose task field is an integer: the number is the
    // task's index, and a names table (for strings) was silently ignored.
    let file = one_message_file(
        "ros2",
        ("lab_msgs/msg/State", b"int32 task\n"),
        "/r/a/state",
        "cdr",
    );
    let bag = mem_bag(vec![("one.mcap".into(), file)]);
    for (names, want) in [
        (
            "names = { \"0\" = 1, \"1\" = 0 }\n",
            Some("`task[0].names`: topic /r/a/state: field `task` of lab_msgs/msg/State carries numbers"),
        ),
        ("", None),
    ] {
        let text = format!(
            "[[task]]\ntopic = \"/r/{{agent}}/state\"\ntype = \"lab_msgs/msg/State\"\nfield = \"task\"\n{names}\n{TWO_TASKS}"
        );
        let map = ensemble::tank::mapping::parse_mapping(Path::new("m.toml"), &text).unwrap();
        let got = ensemble::tank::mapped::read_mapped(&bag, &map, false);
        match want {
            Some(want) => {
                let err = got.unwrap_err().to_string();
                assert!(err.contains(want), "{err}");
            }
            // Without the table the log reads past the binding (it has
            // one agent and no experiment t0, whatever it says then).
            None => {
                if let Err(e) = got {
                    assert!(!e.to_string().contains("names"), "{e}");
                }
            }
        }
    }
}

#[test]
fn ros1_bags_and_channels_are_refused_by_name() {
    // A ROS 1 bag (Header profile "ros1"), and a ROS 2 bag with one mapped
    // channel in ROS 1 serialization: both are refused, saying so.
    let file = |profile: &str, encoding: &str| {
        one_message_file(
            profile,
            ("std_msgs/msg/Int32", b"int32 data\n"),
            "/r/a/task",
            encoding,
        )
    };
    let text = format!(
        "[[task]]\ntopic = \"/r/{{agent}}/task\"\ntype = \"std_msgs/msg/Int32\"\n\n{TWO_TASKS}"
    );
    let map = ensemble::tank::mapping::parse_mapping(Path::new("m.toml"), &text).unwrap();
    for (profile, encoding, want) in [
        ("ros1", "ros1", "Header profile is \"ros1\""),
        ("ros2", "ros1", "ROS 1 serialization"),
    ] {
        let bag = mem_bag(vec![("one.mcap".into(), file(profile, encoding))]);
        let err = ensemble::tank::mapped::read_mapped(&bag, &map, false)
            .unwrap_err()
            .to_string();
        assert!(err.contains(want), "{profile}/{encoding}: {err}");
        assert!(err.contains("rosbags-convert"), "{err}");
    }
}

#[test]
fn poses_in_two_frames_or_on_another_clock_are_refused() {
    // PoseStamped poses of two robots: the same frame and stamps near the
    // log times read; a second frame without `frame_id`, or stamps on
    // another clock, are refused naming the key.
    let s = 1_000_000_000u64;
    let base = 1_700_000_000 * s;
    let bag_with = |frames: [&str; 2], stamp_offset: i64, x: f64| {
        let mut msgs: Vec<Out> = Vec::new();
        for (ai, a) in ["a", "b"].into_iter().enumerate() {
            for k in 0..4u64 {
                let t = base + k * s;
                let mut c = Cdr::new();
                c.header(t as i64 + stamp_offset, frames[ai]);
                let x = if ai == 1 && k == 2 { x } else { 1.0 };
                for v in [x, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
                    c.f64(v);
                }
                msgs.push(Out {
                    topic: format!("/mocap/{a}/pose"),
                    schema: "geometry_msgs/msg/PoseStamped",
                    log_time: t,
                    publish_time: t,
                    data: c.0,
                });
                let mut c = Cdr::new();
                c.i32(ai as i32);
                msgs.push(Out {
                    topic: format!("/{a}/task"),
                    schema: "std_msgs/msg/Int32",
                    log_time: t,
                    publish_time: t,
                    data: c.0,
                });
            }
        }
        msgs.sort_by_key(|m| m.log_time);
        let refs: Vec<&Out> = msgs.iter().collect();
        mem_bag(vec![("two.mcap".into(), write_file(&refs, false))])
    };
    let bag_of = |frames: [&str; 2], stamp_offset: i64| bag_with(frames, stamp_offset, 1.0);
    let text = format!(
        "{}{TWO_TASKS}",
        r#"
[[pose]]
topic = "/mocap/{agent}/pose"
type = "geometry_msgs/msg/PoseStamped"

[[task]]
topic = "/{agent}/task"
type = "std_msgs/msg/Int32"

"#
    );
    let map = ensemble::tank::mapping::parse_mapping(Path::new("m.toml"), &text).unwrap();
    let read =
        |frames, offset| ensemble::tank::mapped::read_mapped(&bag_of(frames, offset), &map, false);
    let log = read(["world", "world"], -20_000_000).unwrap();
    assert_eq!(log.poses[1][0].stamp_ns, base as i64 - 20_000_000);
    let err = read(["world", "map"], 0).unwrap_err().to_string();
    for want in [
        "`pose[0].frame_id`",
        "\"world\"",
        "\"map\"",
        "/mocap/b/pose",
    ] {
        assert!(err.contains(want), "`{want}` not in: {err}");
    }
    let err = read(["world", "world"], -(base as i64) + 5 * s as i64)
        .unwrap_err()
        .to_string();
    for want in ["`pose[0].stamp`", "another clock", "stamp = \"log\""] {
        assert!(err.contains(want), "`{want}` not in: {err}");
    }
    // With stamp = "log" the same bag reads.
    let log_clock = ensemble::tank::mapping::parse_mapping(
        Path::new("m.toml"),
        &text.replace("PoseStamped\"\n", "PoseStamped\"\nstamp = \"log\"\n"),
    )
    .unwrap();
    let log = ensemble::tank::mapped::read_mapped(
        &bag_of(["world", "world"], -(base as i64) + 5 * s as i64),
        &log_clock,
        false,
    )
    .unwrap();
    assert_eq!(log.poses[0][0].stamp_ns, base as i64);
    // A position that is not finite names its topic (it changed the
    // encounters with exit 0).
    for bad in [f64::NAN, f64::NEG_INFINITY] {
        let e =
            ensemble::tank::mapped::read_mapped(&bag_with(["world", "world"], 0, bad), &map, false)
                .unwrap_err();
        let err = e.to_string();
        assert!(
            err.contains("/mocap/b/pose") && err.contains("not finite"),
            "{err}"
        );
        assert_eq!(e.exit_code(), 3, "{err}");
    }
}
