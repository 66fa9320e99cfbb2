//! Reader of tank log format v1: fixtures against their ground truth, the
//! MCAP conformance files, re-encoded variants, and bad inputs derived from
//! the fixtures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::LazyLock;

use ensemble::error::Error;
use ensemble::tank::log::{parse_tank_log, read_tank_log, ReadOptions, TankLog};
use ensemble::tank::mcap_read::{self, opcode, Record, ScanOptions, Section};

const FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data");
const CENTRAL: &str = "ex1_centralized_s101";
const DISTRIB: &str = "ex1_distributed_s102";

fn tank_path(name: &str, ext: &str) -> PathBuf {
    Path::new(FIXTURES)
        .join("tank")
        .join(format!("{name}.{ext}"))
}

fn fixture_bytes(name: &str) -> &'static [u8] {
    static C: LazyLock<Vec<u8>> =
        LazyLock::new(|| std::fs::read(tank_path(CENTRAL, "mcap")).expect("fixture"));
    static D: LazyLock<Vec<u8>> =
        LazyLock::new(|| std::fs::read(tank_path(DISTRIB, "mcap")).expect("fixture"));
    if name == CENTRAL {
        &C
    } else {
        &D
    }
}

fn strict() -> ReadOptions {
    ReadOptions::default()
}

fn partial() -> ReadOptions {
    ReadOptions {
        allow_partial: true,
    }
}

/// Parses `bytes` and expects an error whose message contains every needle.
fn expect_err(bytes: &[u8], opts: &ReadOptions, needles: &[&str]) -> String {
    let name = Path::new("bad.mcap");
    let err = match parse_tank_log(name, bytes, opts) {
        Ok(_) => panic!("expected an error containing {needles:?}, got Ok"),
        Err(e) => e,
    };
    assert!(matches!(err, Error::Log { .. }), "{err:?}");
    assert_eq!(err.exit_code(), 3);
    let msg = err.to_string();
    assert!(msg.starts_with("bad.mcap: "), "{msg}");
    for n in needles {
        assert!(msg.contains(n), "error {msg:?} lacks {n:?}");
    }
    msg
}

// ---------------------------------------------------------------- heap accounting

/// Counts the heap bytes each thread holds, so a test can bound the peak
/// allocation of one call while other tests run on other threads.
struct CountingAlloc;

thread_local! {
    static HELD: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn track(delta: isize) {
    let _ = HELD.try_with(|h| {
        let now = h.get() + delta;
        h.set(now);
        let _ = PEAK.try_with(|p| p.set(p.get().max(now)));
    });
}

unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            track(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        track(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            track(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

/// Peak heap bytes allocated by `f` on this thread, beyond what was held before.
fn peak_heap<T>(f: impl FnOnce() -> T) -> (T, usize) {
    let base = HELD.with(Cell::get);
    PEAK.with(|p| p.set(base));
    let out = f();
    let peak = PEAK.with(Cell::get) - base;
    (out, peak.max(0) as usize)
}

// ---------------------------------------------------------------- ground truth

struct CsvRow {
    log_time_ns: u64,
    t_s: String,
    agent: Option<String>,
    from: Option<usize>,
    to: Option<usize>,
    counts: Vec<i64>,
}

fn read_counts_csv(name: &str) -> Vec<CsvRow> {
    let text = std::fs::read_to_string(tank_path(name, "counts.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("log_time_ns,t_s,agent,from_task,to_task,count_0"));
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let opt = |s: &str| (!s.is_empty()).then(|| s.to_string());
            CsvRow {
                log_time_ns: f[0].parse().unwrap(),
                t_s: f[1].to_string(),
                agent: opt(f[2]),
                from: opt(f[3]).map(|s| s.parse().unwrap()),
                to: opt(f[4]).map(|s| s.parse().unwrap()),
                counts: f[5..].iter().map(|s| s.parse().unwrap()).collect(),
            }
        })
        .collect()
}

/// Compares `log.count_rows()` with the first rows of the ground truth
/// (all of them when `all`).
fn check_rows(log: &TankLog, truth: &[CsvRow], all: bool) {
    let rows = log.count_rows();
    if all {
        assert_eq!(rows.len(), truth.len(), "row count");
    } else {
        assert!(rows.len() <= truth.len());
    }
    for (i, (r, t)) in rows.iter().zip(truth).enumerate() {
        assert_eq!(r.log_time_ns, t.log_time_ns, "row {i} log_time");
        assert_eq!(format!("{:.6}", r.t_s), t.t_s, "row {i} t_s");
        assert_eq!(r.agent, t.agent, "row {i} agent");
        assert_eq!(r.from, t.from, "row {i} from");
        assert_eq!(r.to, t.to, "row {i} to");
        assert_eq!(r.counts, t.counts, "row {i} counts");
    }
}

#[test]
fn fixtures_match_ground_truth() {
    // name, messages, poses, task messages, changes, chunks, final counts
    let cases = [
        (
            CENTRAL,
            72_901u64,
            71_617usize,
            1_283u64,
            83usize,
            8u64,
            [1i64, 1, 8],
        ),
        (DISTRIB, 72_760, 71_367, 1_392, 192, 32, [3, 1, 6]),
    ];
    for (name, messages, poses, tasks, changes, chunks, last) in cases {
        let path = tank_path(name, "mcap");
        let log = read_tank_log(&path, &strict()).unwrap();
        assert_eq!(log.path, path);
        assert!(log.partial.is_none());
        let truth = read_counts_csv(name);
        check_rows(&log, &truth, true);
        assert_eq!(log.changes.len(), changes);
        assert_eq!(log.count_rows().last().unwrap().counts, last.to_vec());
        assert_eq!(log.counts_at(u64::MAX), last.to_vec());
        assert_eq!(log.stats.messages, messages);
        assert_eq!(log.stats.tank_messages, messages);
        assert_eq!(log.stats.ignored_messages, 0);
        assert_eq!(log.stats.chunks, chunks);
        assert_eq!(log.stats.bytes, std::fs::metadata(&path).unwrap().len());
        assert_eq!(log.task_messages, tasks);
        assert_eq!(log.poses.iter().map(Vec::len).sum::<usize>(), poses);
        assert_eq!(log.m(), 3);
        assert_eq!(log.n(), 10);

        let e = &log.experiment;
        assert_eq!(e.format, "tank-log/1");
        assert_eq!(e.initial_counts, vec![2, 4, 4]);
        assert_eq!(e.y0, vec![0.2, 0.2, 0.6]);
        assert_eq!(e.area, [2.3, 1.3]);
        assert_eq!(e.sensing_radius, 0.25);
        assert_eq!(
            e.model,
            ensemble::tank::log::ReferenceModel::Example1 {
                k10: 2.0,
                k12: 0.2,
                k20: 1.5,
                k21: 0.4
            }
        );
        assert_eq!(
            e.alpha,
            vec![((1, 0), 2.0), ((1, 2), 0.2), ((2, 0), 1.5), ((2, 1), 0.4)]
        );
        let ids: Vec<&str> = e.agents.iter().map(|a| a.id.as_str()).collect();
        assert_eq!(
            ids,
            ["masv1", "masv2", "masv3", "masv4", "sim1", "sim2", "sim3", "sim4", "sim5", "sim6"]
        );
        assert!(e.agents[..4].iter().all(|a| a.physical));
        assert!(e.agents[4..].iter().all(|a| !a.physical));
        assert_eq!(
            e.controller,
            if name == CENTRAL {
                "centralized"
            } else {
                "distributed"
            }
        );
        assert_eq!(e.json["agents"]["sim1"], "simulated");

        // Poses: ascending log time, in the tank, header.stamp <= log_time,
        // physical agents about 120 Hz and simulated ones 20 Hz.
        for (i, p) in log.poses.iter().enumerate() {
            assert!(p.windows(2).all(|w| w[0].log_time_ns <= w[1].log_time_ns));
            for s in p {
                assert!(
                    s.x > -0.01 && s.x < 2.31 && s.y > -0.01 && s.y < 1.31,
                    "{s:?}"
                );
                assert!(s.stamp_ns <= s.log_time_ns as i64);
                assert!(s.yaw.is_finite() && s.yaw.abs() <= std::f64::consts::PI);
            }
            let span = (p.last().unwrap().log_time_ns - p[0].log_time_ns) as f64 / 1e9;
            let rate = p.len() as f64 / span;
            if e.agents[i].physical {
                assert!(rate > 100.0 && rate < 121.0, "agent {i} rate {rate}");
            } else {
                assert!((rate - 20.0).abs() < 0.5, "agent {i} rate {rate}");
            }
        }
        assert!(log.last_log_time_ns >= log.t0_ns + 119_000_000_000);
        for c in &log.changes {
            assert!(c.log_time_ns <= log.last_log_time_ns);
        }
    }
}

// ---------------------------------------------------------------- conformance

fn json_u64(v: &serde_json::Value) -> u64 {
    v.as_str().unwrap().parse().unwrap()
}

fn json_bytes(v: &serde_json::Value) -> Vec<u8> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_str().unwrap().parse().unwrap())
        .collect()
}

/// A record as the conformance `.json` lists it: type name and fields.
fn record_json(r: &Record<'_>) -> Option<(String, BTreeMap<String, serde_json::Value>)> {
    use serde_json::json;
    let s = |x: u64| json!(x.to_string());
    let b = |d: &[u8]| json!(d.iter().map(|x| x.to_string()).collect::<Vec<_>>());
    let mut f = BTreeMap::new();
    let ty = match r {
        Record::Header(h) => {
            f.insert("profile".into(), json!(h.profile));
            f.insert("library".into(), json!(h.library));
            "Header"
        }
        Record::Schema(x) => {
            f.insert("id".into(), s(x.id.into()));
            f.insert("name".into(), json!(x.name));
            f.insert("encoding".into(), json!(x.encoding));
            f.insert("data".into(), b(x.data));
            "Schema"
        }
        Record::Channel(c) => {
            f.insert("id".into(), s(c.id.into()));
            f.insert("schema_id".into(), s(c.schema_id.into()));
            f.insert("topic".into(), json!(c.topic));
            f.insert("message_encoding".into(), json!(c.message_encoding));
            let md: serde_json::Map<String, serde_json::Value> = c
                .metadata
                .iter()
                .map(|(k, v)| (k.to_string(), json!(v)))
                .collect();
            f.insert("metadata".into(), serde_json::Value::Object(md));
            "Channel"
        }
        Record::Message(m) => {
            f.insert("channel_id".into(), s(m.channel_id.into()));
            f.insert("sequence".into(), s(m.sequence.into()));
            f.insert("log_time".into(), s(m.log_time));
            f.insert("publish_time".into(), s(m.publish_time));
            f.insert("data".into(), b(m.data));
            "Message"
        }
        Record::DataEnd { data_section_crc } => {
            f.insert("data_section_crc".into(), s((*data_section_crc).into()));
            "DataEnd"
        }
        Record::Footer(x) => {
            f.insert("summary_start".into(), s(x.summary_start));
            f.insert("summary_offset_start".into(), s(x.summary_offset_start));
            f.insert("summary_crc".into(), s(x.summary_crc.into()));
            "Footer"
        }
        Record::Chunk(_) => return None,
        Record::Other { opcode: op, .. } if *op == opcode::MESSAGE_INDEX => return None,
        Record::Other { opcode: op, .. } => {
            return Some((mcap_read::opcode_name(*op).to_string(), BTreeMap::new()))
        }
    };
    Some((ty.to_string(), f))
}

#[test]
fn conformance_files_match_their_json() {
    let dir = Path::new(FIXTURES).join("mcap-conformance");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    files.sort();
    assert_eq!(files.len(), 24);
    let fully_compared = [
        "Header", "Schema", "Channel", "Message", "DataEnd", "Footer",
    ];
    for path in files {
        let bytes = std::fs::read(&path).unwrap();
        let expected: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path.with_extension("json")).unwrap())
                .unwrap();
        let expected = expected["records"].as_array().unwrap();
        let mut got = Vec::new();
        let mut messages = Vec::new();
        let sum = mcap_read::scan(&bytes, &ScanOptions::default(), |item| {
            if let Some(r) = record_json(&item.record) {
                got.push(r);
            }
            if let Record::Message(m) = &item.record {
                assert_eq!(item.section, Section::Data);
                messages.push((m.log_time, m.sequence));
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(sum.truncated.is_none());
        assert!(sum.footer.is_some());
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        assert_eq!(got.len(), expected.len(), "{name}: record count");
        let mut n_messages = 0;
        for (i, ((ty, fields), want)) in got.iter().zip(expected).enumerate() {
            assert_eq!(
                ty,
                want["type"].as_str().unwrap(),
                "{name}: record {i} type"
            );
            if ty == "Message" {
                n_messages += 1;
            }
            if !fully_compared.contains(&ty.as_str()) {
                continue;
            }
            let want_fields: BTreeMap<String, serde_json::Value> = want["fields"]
                .as_array()
                .unwrap()
                .iter()
                .map(|kv| (kv[0].as_str().unwrap().to_string(), kv[1].clone()))
                .collect();
            assert_eq!(fields, &want_fields, "{name}: record {i} ({ty}) fields");
        }
        assert_eq!(sum.messages, n_messages, "{name}: message count");
        let expected_count = if name.starts_with("TenMessages") {
            10
        } else if name.starts_with("OneMessage") || name.starts_with("OneSchemaless") {
            1
        } else {
            0
        };
        assert_eq!(n_messages, expected_count, "{name}");
        // A log-time-ordered read (stable: ties keep file order).
        if name.starts_with("TenMessages") {
            messages.sort_by_key(|&(t, _)| t);
            let times: Vec<u64> = messages.iter().map(|m| m.0).collect();
            assert_eq!(times, [0, 1, 2, 3, 3, 4, 5, 7, 8, 9], "{name}");
            let threes: Vec<u32> = messages.iter().filter(|m| m.0 == 3).map(|m| m.1).collect();
            assert!(threes[0] < threes[1], "{name}: ties keep file order");
        }
        // Messages of the json, compared by channel, log time and data.
        let want_msgs: Vec<(u64, u64, Vec<u8>)> = expected
            .iter()
            .filter(|r| r["type"] == "Message")
            .map(|r| {
                let f: BTreeMap<&str, &serde_json::Value> = r["fields"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|kv| (kv[0].as_str().unwrap(), &kv[1]))
                    .collect();
                (
                    json_u64(f["channel_id"]),
                    json_u64(f["log_time"]),
                    json_bytes(f["data"]),
                )
            })
            .collect();
        assert_eq!(want_msgs.len() as u64, n_messages);
        // The container layer alone is not a tank log: the tank reader must
        // reject these files with a clear reason (profile is not "ros2").
        let err = parse_tank_log(&path, &bytes, &strict()).unwrap_err();
        assert!(err.to_string().contains("profile"), "{err}");
    }
}

// ---------------------------------------------------------------- re-encoding

#[derive(Clone)]
struct Msg {
    channel: u16,
    sequence: u32,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

impl Msg {
    fn header(&self) -> mcap::records::MessageHeader {
        mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: self.sequence,
            log_time: self.log_time,
            publish_time: self.publish_time,
        }
    }
}

#[derive(Clone)]
struct Chan {
    id: u16,
    schema_id: u16,
    topic: String,
    encoding: String,
}

#[derive(Clone)]
struct Schema {
    id: u16,
    name: String,
    encoding: String,
    data: Vec<u8>,
}

/// A log taken apart into its schemas, channels and messages (file order).
#[derive(Clone)]
struct Parts {
    schemas: Vec<Schema>,
    channels: Vec<Chan>,
    messages: Vec<Msg>,
}

impl Parts {
    fn of(bytes: &[u8]) -> Parts {
        let mut p = Parts {
            schemas: Vec::new(),
            channels: Vec::new(),
            messages: Vec::new(),
        };
        mcap_read::scan(bytes, &ScanOptions::default(), |item| {
            if item.section != Section::Data {
                return Ok(());
            }
            match &item.record {
                Record::Schema(s) => p.schemas.push(Schema {
                    id: s.id,
                    name: s.name.into(),
                    encoding: s.encoding.into(),
                    data: s.data.to_vec(),
                }),
                Record::Channel(c) => p.channels.push(Chan {
                    id: c.id,
                    schema_id: c.schema_id,
                    topic: c.topic.into(),
                    encoding: c.message_encoding.into(),
                }),
                Record::Message(m) => p.messages.push(Msg {
                    channel: m.channel_id,
                    sequence: m.sequence,
                    log_time: m.log_time,
                    publish_time: m.publish_time,
                    data: m.data.to_vec(),
                }),
                _ => {}
            }
            Ok(())
        })
        .unwrap();
        p
    }

    fn channel_of(&self, topic: &str) -> u16 {
        self.channels.iter().find(|c| c.topic == topic).unwrap().id
    }

    /// Index of the n-th message on `topic`.
    fn nth_on(&self, topic: &str, n: usize) -> usize {
        let ch = self.channel_of(topic);
        self.messages
            .iter()
            .enumerate()
            .filter(|(_, m)| m.channel == ch)
            .nth(n)
            .unwrap()
            .0
    }

    fn experiment_index(&self) -> usize {
        self.nth_on("/tank/experiment", 0)
    }

    fn experiment_json(&self) -> serde_json::Value {
        let d = &self.messages[self.experiment_index()].data;
        serde_json::from_slice(&d[8..d.len() - 1]).unwrap()
    }

    fn set_experiment_text(&mut self, text: &str) {
        let i = self.experiment_index();
        self.messages[i].data = cdr_string(text);
    }

    fn set_experiment_json(&mut self, v: &serde_json::Value) {
        self.set_experiment_text(&v.to_string());
    }

    fn add_channel(&mut self, topic: &str, encoding: &str, schema_id: u16) -> u16 {
        let id = self.channels.iter().map(|c| c.id).max().unwrap() + 1;
        self.channels.push(Chan {
            id,
            schema_id,
            topic: topic.into(),
            encoding: encoding.into(),
        });
        id
    }

    fn add_schema(&mut self, name: &str, encoding: &str) -> u16 {
        let id = self.schemas.iter().map(|s| s.id).max().unwrap() + 1;
        self.schemas.push(Schema {
            id,
            name: name.into(),
            encoding: encoding.into(),
            data: b"int32 data\n".to_vec(),
        });
        id
    }

    /// A writer with this log's schemas and channels, before any message.
    fn writer(&self, opts: mcap::WriteOptions) -> mcap::Writer<Cursor<Vec<u8>>> {
        let mut w = opts
            .profile("ros2")
            .compression_threads(0)
            .create(Cursor::new(Vec::new()))
            .unwrap();
        for s in &self.schemas {
            w.add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)
                .unwrap();
        }
        for c in &self.channels {
            w.add_channel_with_id(c.id, c.schema_id, &c.topic, &c.encoding, &BTreeMap::new())
                .unwrap();
        }
        w
    }

    fn write(&self, opts: mcap::WriteOptions) -> Vec<u8> {
        let mut w = self.writer(opts);
        for m in &self.messages {
            w.write_to_known_channel(&m.header(), &m.data).unwrap();
        }
        w.finish().unwrap();
        w.into_inner().into_inner()
    }
}

fn cdr_string(text: &str) -> Vec<u8> {
    let mut v = vec![0, 1, 0, 0];
    v.extend_from_slice(&(text.len() as u32 + 1).to_le_bytes());
    v.extend_from_slice(text.as_bytes());
    v.push(0);
    v
}

fn zstd_opts() -> mcap::WriteOptions {
    mcap::WriteOptions::new().compression(Some(mcap::Compression::Zstd))
}

static FULL: LazyLock<Parts> = LazyLock::new(|| Parts::of(fixture_bytes(DISTRIB)));

/// The distributed fixture cut to its first `SMALL_S` seconds after t0
/// (experiment, tasks, poses), plus t0.
const SMALL_S: u64 = 4;
static SMALL: LazyLock<(Parts, u64)> = LazyLock::new(|| {
    let full = &*FULL;
    let t0 = full.messages[full.experiment_index()].log_time;
    let mut p = full.clone();
    p.messages
        .retain(|m| m.log_time <= t0 + SMALL_S * 1_000_000_000);
    (p, t0)
});

fn small() -> Parts {
    SMALL.0.clone()
}

fn small_bytes() -> Vec<u8> {
    small().write(zstd_opts().chunk_size(Some(64 << 10)))
}

fn parse(bytes: &[u8]) -> TankLog {
    parse_tank_log(Path::new("test.mcap"), bytes, &strict()).unwrap()
}

fn same_log(a: &TankLog, b: &TankLog) {
    same_content(a, b);
    assert_eq!(a.stats.messages, b.stats.messages);
    assert_eq!(a.stats.tank_messages, b.stats.tank_messages);
}

/// Same experiment, changes and poses.
fn same_content(a: &TankLog, b: &TankLog) {
    assert_eq!(a.t0_ns, b.t0_ns);
    assert_eq!(a.experiment, b.experiment);
    assert_eq!(a.changes, b.changes);
    assert_eq!(a.task_messages, b.task_messages);
    assert_eq!(a.poses, b.poses);
    assert_eq!(a.last_log_time_ns, b.last_log_time_ns);
}

#[test]
fn reencoded_variants_read_identically() {
    let original = read_tank_log(&tank_path(DISTRIB, "mcap"), &strict()).unwrap();
    let variants: Vec<(&str, mcap::WriteOptions)> = vec![
        ("zstd", zstd_opts()),
        (
            "lz4",
            mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)),
        ),
        (
            "uncompressed chunks",
            mcap::WriteOptions::new().compression(None),
        ),
        (
            "unchunked",
            mcap::WriteOptions::new()
                .compression(None)
                .use_chunks(false),
        ),
        (
            "no summary",
            zstd_opts()
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_statistics(false)
                .emit_chunk_indexes(false)
                .emit_message_indexes(false)
                .repeat_channels(false)
                .repeat_schemas(false),
        ),
        (
            "no CRCs, small lz4 chunks",
            mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Lz4))
                .chunk_size(Some(4096))
                .calculate_chunk_crcs(false)
                .calculate_data_section_crc(false)
                .calculate_summary_section_crc(false),
        ),
    ];
    let truth = read_counts_csv(DISTRIB);
    for (what, opts) in variants {
        let bytes = FULL.write(opts);
        let log = parse(&bytes);
        same_log(&log, &original);
        check_rows(&log, &truth, true);
        let mut chunks = 0;
        let mut compressions = std::collections::BTreeSet::new();
        let sum = mcap_read::scan(&bytes, &ScanOptions::default(), |it| {
            if let Record::Chunk(c) = &it.record {
                chunks += 1;
                compressions.insert(c.compression.to_string());
            }
            Ok(())
        })
        .unwrap();
        match what {
            "lz4" | "no CRCs, small lz4 chunks" => {
                assert_eq!(compressions.iter().collect::<Vec<_>>(), ["lz4"], "{what}")
            }
            "uncompressed chunks" => assert_eq!(compressions.iter().collect::<Vec<_>>(), [""]),
            "unchunked" => assert_eq!(chunks, 0),
            "no summary" => assert_eq!(sum.footer.unwrap().summary_start, 0),
            _ => {}
        }
        if what.starts_with("no CRCs") {
            assert!(chunks > 100);
        }
    }
}

#[test]
fn messages_out_of_log_time_order() {
    let truth = read_counts_csv(DISTRIB);
    let original = read_tank_log(&tank_path(DISTRIB, "mcap"), &strict()).unwrap();
    // Reverse the file order of all messages; the experiment and every
    // channel still come first because the writer emits them on first use.
    let mut p = FULL.clone();
    p.messages.reverse();
    let bytes = p.write(zstd_opts().chunk_size(Some(128 << 10)));
    let log = parse(&bytes);
    same_log(&log, &original);
    check_rows(&log, &truth, true);

    // Interleave: each topic in log-time order, topics one after another.
    let mut p = FULL.clone();
    p.messages.sort_by_key(|m| m.channel);
    let log = parse(&p.write(mcap::WriteOptions::new().compression(None)));
    same_log(&log, &original);

    // Ties: two task messages of one agent at the same log time resolve in
    // file order.
    let mut p = small();
    let a = p.nth_on("/tank/sim1/task", 0);
    let mut extra = p.messages[a].clone();
    let v = extra.data[4];
    extra.data[4] = (v + 1) % 3;
    let mut back = p.messages[a].clone();
    back.log_time += 1_000; // still before any other message of sim1
    extra.log_time = back.log_time;
    p.messages.insert(a + 1, extra);
    p.messages.insert(a + 2, back);
    let log = parse(&p.write(zstd_opts()));
    let sim1 = log
        .experiment
        .agents
        .iter()
        .position(|x| x.id == "sim1")
        .unwrap();
    let c: Vec<_> = log
        .changes
        .iter()
        .filter(|c| c.agent == sim1)
        .take(2)
        .collect();
    assert_eq!(c[0].from, v as usize);
    assert_eq!(c[0].to, (v as usize + 1) % 3);
    assert_eq!(c[1].from, (v as usize + 1) % 3);
    assert_eq!(c[1].to, v as usize);
    assert_eq!(c[0].log_time_ns, c[1].log_time_ns);
}

#[test]
fn small_log_is_a_prefix_of_the_ground_truth() {
    let log = parse(&small_bytes());
    let (_, t0) = &*SMALL;
    let truth = read_counts_csv(DISTRIB);
    let n = truth
        .iter()
        .filter(|r| r.log_time_ns <= t0 + SMALL_S * 1_000_000_000)
        .count();
    assert!(n > 3);
    assert_eq!(log.count_rows().len(), n);
    check_rows(&log, &truth, false);
}

#[test]
fn ignores_foreign_topics_and_channels() {
    let mut p = small();
    let n0 = p.messages.len() as u64;
    let int32 = p
        .schemas
        .iter()
        .find(|s| s.name == "std_msgs/msg/Int32")
        .unwrap()
        .id;
    let json = p.add_channel("/rosout", "json", 0);
    let battery = p.add_channel("/tank/sim1/battery", "cdr", int32);
    let wand = p.add_channel("/tank/wand/pose", "json", 0);
    let wand_task = p.add_channel("/tank/wand/task", "cdr", int32);
    let bad = p.add_schema("not/a/Type", "ros2msg");
    let tf = p.add_channel("/tf", "cdr", bad);
    let t = p.messages[5].log_time;
    for (k, ch) in [json, battery, wand, wand_task, tf].into_iter().enumerate() {
        p.messages.push(Msg {
            channel: ch,
            sequence: 0,
            log_time: t + k as u64,
            publish_time: t,
            data: vec![0xff; k * 3],
        });
    }
    let log = parse(&p.write(zstd_opts()));
    same_content(&log, &parse(&small_bytes()));
    assert_eq!(log.stats.messages, n0 + 5);
    assert_eq!(log.stats.tank_messages, n0);
    assert_eq!(log.stats.ignored_messages, 5);
}

// ---------------------------------------------------------------- container errors

/// Top-level records of a file: (offset, opcode, length).
fn top_records(bytes: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut out = Vec::new();
    let mut pos = 8;
    while pos + 9 <= bytes.len() - 8 {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap());
        out.push((pos, op, len));
        pos += 9 + len as usize;
        if op == opcode::FOOTER {
            break;
        }
    }
    out
}

fn first(bytes: &[u8], op: u8) -> usize {
    top_records(bytes)
        .into_iter()
        .find(|r| r.1 == op)
        .unwrap()
        .0
}

fn put_u64(b: &mut [u8], at: usize, v: u64) {
    b[at..at + 8].copy_from_slice(&v.to_le_bytes());
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    b[at..at + 4].copy_from_slice(&v.to_le_bytes());
}

#[test]
fn truncated_files() {
    let full = fixture_bytes(CENTRAL);
    let truth = read_counts_csv(CENTRAL);
    let len = full.len();
    let chunk1 = top_records(full)
        .into_iter()
        .filter(|r| r.1 == opcode::CHUNK)
        .nth(1)
        .unwrap()
        .0;
    for cut in [
        0,
        5,
        8,
        12,
        17,
        100,
        5_000,
        chunk1 + 3,
        len / 2,
        len - 300,
        len - 20,
        len - 9,
        len - 1,
    ] {
        let bytes = &full[..cut];
        let msg = expect_err(bytes, &strict(), &["truncated"]);
        if cut >= 17 && cut < len - 100 {
            assert!(msg.contains("at byte"), "{msg}");
        }
        // The readable prefix, flagged.
        match parse_tank_log(Path::new("cut.mcap"), bytes, &partial()) {
            Ok(log) => {
                assert!(cut >= chunk1, "cut {cut}");
                let why = log.partial.as_deref().unwrap();
                assert!(why.contains("truncated"), "{why}");
                check_rows(&log, &truth, cut >= len - 300);
            }
            Err(e) => {
                assert!(cut < chunk1, "cut {cut}: {e}");
                assert!(e.to_string().contains("truncated"), "{e}");
            }
        }
    }
}

#[test]
fn bad_magic() {
    let mut b = fixture_bytes(CENTRAL).to_vec();
    b[1] = b'X';
    expect_err(&b, &strict(), &["not an MCAP file", "bad magic"]);
    expect_err(
        b"hello, world, this is text",
        &strict(),
        &["not an MCAP file"],
    );
    let mut b = fixture_bytes(CENTRAL).to_vec();
    let n = b.len();
    b[n - 3] ^= 0x40;
    expect_err(&b, &strict(), &["bad closing magic"]);
    let mut b = fixture_bytes(CENTRAL).to_vec();
    b.extend_from_slice(b"junk");
    expect_err(&b, &strict(), &["after the closing magic"]);
    expect_err(&b, &partial(), &["after the closing magic"]);
}

#[test]
fn bad_crcs() {
    let src = fixture_bytes(CENTRAL);
    // Chunk uncompressed_crc (body offset 24).
    let mut b = src.to_vec();
    let c = first(&b, opcode::CHUNK);
    b[c + 9 + 24] ^= 1;
    expect_err(
        &b,
        &strict(),
        &[
            "Chunk record (opcode 0x06)",
            &format!("at byte {c}"),
            "CRC mismatch",
        ],
    );
    expect_err(&b, &partial(), &["CRC mismatch"]);
    // A flipped message byte in an uncompressed chunk.
    let mut b = small().write(mcap::WriteOptions::new().compression(None));
    let c = first(&b, opcode::CHUNK);
    let at = c + 9 + 200;
    b[at] ^= 0x10;
    expect_err(&b, &strict(), &["CRC mismatch", "uncompressed_crc"]);
    // DataEnd data_section_crc.
    let mut b = src.to_vec();
    let d = first(&b, opcode::DATA_END);
    b[d + 9] ^= 1;
    expect_err(
        &b,
        &strict(),
        &["DataEnd record (opcode 0x0F)", "data section CRC mismatch"],
    );
    // A byte of the data section outside any chunk (the Header's library).
    // The fixtures leave data_section_crc at 0, so use a file that sets it.
    let mut b = small().write(zstd_opts());
    b[8 + 9 + 12 + 2] ^= 1;
    expect_err(&b, &strict(), &["data section CRC mismatch"]);
    // Footer summary_crc.
    let mut b = src.to_vec();
    let f = first(&b, opcode::FOOTER);
    b[f + 9 + 16] ^= 1;
    expect_err(
        &b,
        &strict(),
        &["Footer record (opcode 0x02)", "summary CRC mismatch"],
    );
    // CRC 0 means "not computed": zeroing every CRC field is accepted.
    let mut b = src.to_vec();
    for (at, op, _) in top_records(&b) {
        match op {
            opcode::CHUNK => put_u32(&mut b, at + 9 + 24, 0),
            opcode::DATA_END => put_u32(&mut b, at + 9, 0),
            opcode::FOOTER => put_u32(&mut b, at + 9 + 16, 0),
            _ => {}
        }
    }
    same_log(&parse(&b), &parse(src));
}

#[test]
fn huge_lengths_fail_fast() {
    let src = small_bytes();
    let c = first(&src, opcode::CHUNK);
    // A record length claiming 2^40 bytes.
    let mut b = src.clone();
    put_u64(&mut b, c + 1, 1 << 40);
    let msg = expect_err(
        &b,
        &strict(),
        &["Chunk record", "length 1099511627776", "exceeds"],
    );
    assert!(msg.contains(&format!("at byte {c}")), "{msg}");
    // Also on the first record after the magic.
    let mut b = src.clone();
    put_u64(&mut b, 9, 1 << 40);
    expect_err(&b, &strict(), &["Header record", "length 1099511627776"]);
    // The chunk's records field claiming 2^40 bytes.
    let mut b = src.clone();
    let clen = {
        let compression_len = u32::from_le_bytes(b[c + 9 + 28..c + 9 + 32].try_into().unwrap());
        c + 9 + 32 + compression_len as usize
    };
    put_u64(&mut b, clen, 1 << 40);
    expect_err(
        &b,
        &strict(),
        &["Chunk record", "`records`", "1099511627776"],
    );
    // uncompressed_size claiming 2^40 bytes.
    let mut b = src.clone();
    put_u64(&mut b, c + 9 + 16, 1 << 40);
    expect_err(
        &b,
        &strict(),
        &["uncompressed_size 1099511627776 exceeds the limit"],
    );
    // A size under the limit but far larger than the data: bounded output.
    let mut b = src.clone();
    put_u64(&mut b, c + 9 + 16, 200 << 20);
    expect_err(
        &b,
        &strict(),
        &["decompresses to", "uncompressed_size is 209715200"],
    );
    // A record inside an uncompressed chunk claiming 2^40 bytes.
    let mut b = small().write(mcap::WriteOptions::new().compression(None));
    let c = first(&b, opcode::CHUNK);
    let clen = u32::from_le_bytes(b[c + 9 + 28..c + 9 + 32].try_into().unwrap()) as usize;
    let records = c + 9 + 32 + clen + 8;
    put_u64(&mut b, records + 1, 1 << 40);
    put_u32(&mut b, c + 9 + 24, 0);
    expect_err(
        &b,
        &strict(),
        &[
            "exceeds the",
            "left in the chunk",
            &format!("chunk at byte {c}"),
        ],
    );
}

/// A file of a few bytes whose first record after the Header claims
/// 2^40 bytes.
fn tiny_huge_record(op: u8) -> Vec<u8> {
    let mut b = mcap_read::MAGIC.to_vec();
    let mut header = Vec::new();
    for s in ["ros2", "tiny"] {
        header.extend_from_slice(&(s.len() as u32).to_le_bytes());
        header.extend_from_slice(s.as_bytes());
    }
    b.push(opcode::HEADER);
    b.extend_from_slice(&(header.len() as u64).to_le_bytes());
    b.extend_from_slice(&header);
    b.push(op);
    b.extend_from_slice(&(1u64 << 40).to_le_bytes());
    b.extend_from_slice(&[0; 16]);
    b
}

#[test]
fn huge_lengths_allocate_little() {
    for op in [opcode::CHUNK, opcode::MESSAGE, opcode::SCHEMA, 0x42] {
        let b = tiny_huge_record(op);
        let (r, peak) = peak_heap(|| parse_tank_log(Path::new("tiny.mcap"), &b, &strict()));
        let msg = r.unwrap_err().to_string();
        assert!(
            msg.contains("length 1099511627776 exceeds the 16 bytes left"),
            "{msg}"
        );
        assert!(peak < 16 << 10, "opcode {op:#x}: peak heap {peak} bytes");
        let (r, peak) = peak_heap(|| parse_tank_log(Path::new("tiny.mcap"), &b, &partial()));
        assert!(r.unwrap_err().to_string().contains("truncated or corrupt"));
        assert!(peak < 16 << 10, "opcode {op:#x}: peak heap {peak} bytes");
    }
}

#[test]
fn huge_uncompressed_size_allocates_little() {
    // Chunks claiming a huge uncompressed_size: refused, or decompressed
    // into a buffer that grows only with the bytes produced.
    let src = small().write(zstd_opts().chunk_size(Some(64 << 10)));
    let c = first(&src, opcode::CHUNK);
    for (size, needle) in [
        (1u64 << 40, "exceeds the limit"),
        (200 << 20, "decompresses to"),
        (u64::MAX, "exceeds the limit"),
    ] {
        let mut b = src.clone();
        put_u64(&mut b, c + 9 + 16, size);
        let (r, peak) = peak_heap(|| parse_tank_log(Path::new("b.mcap"), &b, &strict()));
        let msg = r.unwrap_err().to_string();
        assert!(msg.contains(needle), "{msg}");
        assert!(
            peak < 8 << 20,
            "uncompressed_size {size}: peak heap {peak} bytes"
        );
        eprintln!("uncompressed_size {size}: peak heap {peak} bytes");
    }
}

#[test]
fn wrong_uncompressed_size() {
    for opts in [
        zstd_opts(),
        mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)),
        mcap::WriteOptions::new().compression(None),
    ] {
        let src = small().write(opts.chunk_size(Some(32 << 10)));
        let c = first(&src, opcode::CHUNK);
        let size = u64::from_le_bytes(src[c + 9 + 16..c + 9 + 24].try_into().unwrap());
        for (delta, needle) in [(1i64, "uncompressed_size"), (-1, "uncompressed_size")] {
            let mut b = src.clone();
            put_u64(&mut b, c + 9 + 16, (size as i64 + delta) as u64);
            expect_err(
                &b,
                &strict(),
                &["Chunk record", needle, &format!("at byte {c}")],
            );
        }
        let mut b = src.clone();
        put_u64(&mut b, c + 9 + 16, size - 1);
        let msg = expect_err(&b, &strict(), &["uncompressed_size"]);
        assert!(msg.contains("more than") || msg.contains("holds"), "{msg}");
    }
}

#[test]
fn unsupported_compression_and_corrupt_stream() {
    let src = small_bytes();
    let c = first(&src, opcode::CHUNK);
    let mut b = src.clone();
    // "zstd" -> "zstx"
    b[c + 9 + 32 + 3] = b'x';
    expect_err(&b, &strict(), &["unsupported chunk compression `zstx`"]);
    let mut b = src.clone();
    let clen = u32::from_le_bytes(b[c + 9 + 28..c + 9 + 32].try_into().unwrap()) as usize;
    let data = c + 9 + 32 + clen + 8;
    for i in 0..8 {
        b[data + i] ^= 0x5a;
    }
    expect_err(&b, &strict(), &["Chunk record", "zstd"]);
}

// ---------------------------------------------------------------- tank errors

#[test]
fn missing_and_duplicate_experiment() {
    let mut p = small();
    let i = p.experiment_index();
    p.messages.remove(i);
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["no /tank/experiment message"],
    );

    let mut p = small();
    let i = p.experiment_index();
    let mut dup = p.messages[i].clone();
    dup.log_time += 5;
    p.messages.insert(i + 1, dup);
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["duplicate /tank/experiment"],
    );
}

#[test]
fn bad_experiment_documents() {
    let base = small().experiment_json();
    let check = |v: Option<serde_json::Value>, text: Option<&str>, needles: &[&str]| {
        let mut p = small();
        match (v, text) {
            (Some(v), _) => p.set_experiment_json(&v),
            (None, Some(t)) => p.set_experiment_text(t),
            _ => unreachable!(),
        }
        let mut all = vec!["/tank/experiment"];
        all.extend_from_slice(needles);
        expect_err(&p.write(zstd_opts()), &strict(), &all)
    };
    check(
        None,
        Some("{\"format\": \"tank-log/1\", "),
        &["invalid JSON"],
    );
    check(None, Some("[1, 2]"), &["JSON object"]);
    for key in [
        "format",
        "model",
        "reference",
        "alpha",
        "controller",
        "sensing_radius",
        "area",
        "agents",
        "initial_counts",
    ] {
        let mut v = base.clone();
        v.as_object_mut().unwrap().remove(key);
        check(Some(v), None, &[&format!("missing required key `{key}`")]);
    }
    let mut v = base.clone();
    v["reference"].as_object_mut().unwrap().remove("y0");
    check(Some(v), None, &["missing required key `y0`"]);
    let mut v = base.clone();
    v["reference"]["k"].as_object_mut().unwrap().remove("21");
    check(Some(v), None, &["reference.k.21"]);
    let mut v = base.clone();
    v["format"] = "tank-log/2".into();
    check(Some(v), None, &["unsupported format \"tank-log/2\""]);
    let mut v = base.clone();
    v["model"] = "example3".into();
    check(Some(v), None, &["unknown `model`"]);
    let mut v = base.clone();
    v["initial_counts"] = serde_json::json!([2, 4]);
    check(Some(v), None, &["initial_counts"]);
    let mut v = base.clone();
    v["initial_counts"] = serde_json::json!([2, 4, 5]);
    check(Some(v), None, &["does not sum to N = 10"]);
    let mut v = base.clone();
    v["agents"]["Bad-Id"] = "simulated".into();
    check(Some(v), None, &["agent id \"Bad-Id\""]);
    let mut v = base.clone();
    v["agents"]["sim1"] = "ghost".into();
    check(Some(v), None, &["agent sim1"]);
    let mut v = base.clone();
    v["alpha"]["33"] = 1.0.into();
    check(Some(v), None, &["`alpha` key \"33\""]);
    let mut v = base.clone();
    v["area"] = serde_json::json!([2.3]);
    check(Some(v), None, &["`area`"]);
    // Unknown keys are kept and ignored.
    let mut v = base.clone();
    v["ensemble"] = serde_json::json!({"seed": 7});
    let mut p = small();
    p.set_experiment_json(&v);
    let log = parse(&p.write(zstd_opts()));
    assert_eq!(log.experiment.json["ensemble"]["seed"], 7);
}

#[test]
fn first_task_values_must_match_initial_counts() {
    let mut p = small();
    let mut v = p.experiment_json();
    v["initial_counts"] = serde_json::json!([3, 3, 4]);
    p.set_experiment_json(&v);
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &[
            "first task values",
            "[2, 4, 4]",
            "initial_counts is [3, 3, 4]",
        ],
    );
    // An agent without any task message.
    let mut p = small();
    let ch = p.channel_of("/tank/sim4/task");
    p.messages.retain(|m| m.channel != ch);
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["without any task message: sim4"],
    );
}

fn with_schema_name(topic: &str, name: &str) -> Vec<u8> {
    let mut p = small();
    let ch = p.channel_of(topic);
    let sid = p.channels.iter().find(|c| c.id == ch).unwrap().schema_id;
    let new = p.add_schema(name, "ros2msg");
    // Point every channel of the old schema at the renamed copy.
    for c in p.channels.iter_mut().filter(|c| c.schema_id == sid) {
        c.schema_id = new;
    }
    p.write(zstd_opts())
}

#[test]
fn wrong_schema_or_encoding_on_tank_topics() {
    let b = with_schema_name("/tank/sim2/task", "std_msgs/Int32");
    expect_err(
        &b,
        &strict(),
        &[
            "/tank/",
            "/task",
            "schema name is `std_msgs/Int32`",
            "expected `std_msgs/msg/Int32`",
        ],
    );
    let b = with_schema_name("/tank/masv1/pose", "geometry_msgs/msg/Pose");
    expect_err(
        &b,
        &strict(),
        &["/pose", "expected `geometry_msgs/msg/PoseStamped`"],
    );
    let b = with_schema_name("/tank/experiment", "std_msgs/msg/Strin");
    expect_err(
        &b,
        &strict(),
        &["topic /tank/experiment", "expected `std_msgs/msg/String`"],
    );

    let mut p = small();
    let ch = p.channel_of("/tank/sim3/pose");
    p.channels.iter_mut().find(|c| c.id == ch).unwrap().encoding = "json".into();
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &[
            "topic /tank/sim3/pose",
            "message_encoding `json`",
            "expected `cdr`",
        ],
    );
    let mut p = small();
    let ch = p.channel_of("/tank/sim3/task");
    p.channels
        .iter_mut()
        .find(|c| c.id == ch)
        .unwrap()
        .schema_id = 0;
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["topic /tank/sim3/task", "no schema"],
    );
    let mut p = small();
    let sid = p
        .schemas
        .iter()
        .find(|s| s.name == "std_msgs/msg/Int32")
        .unwrap()
        .id;
    p.schemas.iter_mut().find(|s| s.id == sid).unwrap().encoding = "ros1msg".into();
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["/task", "encoding `ros1msg`"],
    );
}

#[test]
fn bad_payloads() {
    let edit = |topic: &str, n: usize, f: &dyn Fn(&mut Vec<u8>), needles: &[&str]| {
        let mut p = small();
        let i = p.nth_on(topic, n);
        f(&mut p.messages[i].data);
        let lt = p.messages[i].log_time;
        let mut all = vec![topic.to_string(), format!("log_time {lt}")];
        all.extend(needles.iter().map(|s| s.to_string()));
        let all: Vec<&str> = all.iter().map(String::as_str).collect();
        expect_err(&p.write(zstd_opts()), &strict(), &all)
    };
    edit(
        "/tank/sim1/task",
        1,
        &|d| d.truncate(6),
        &["payload too short", "std_msgs/msg/Int32"],
    );
    edit(
        "/tank/masv2/pose",
        10,
        &|d| d.truncate(80),
        &["payload too short", "pose.orientation.w"],
    );
    edit(
        "/tank/masv2/pose",
        0,
        &|d| d.truncate(3),
        &["payload too short"],
    );
    edit(
        "/tank/sim5/pose",
        3,
        &|d| d[12..16].copy_from_slice(&1000u32.to_le_bytes()),
        &["frame_id", "1000"],
    );
    edit("/tank/sim5/pose", 3, &|d| d[1] = 0, &["big-endian"]);
    // A stamp on another clock (simulation time from 0), or with
    // nanoseconds past a second: the poses are placed by their stamps.
    edit(
        "/tank/sim5/pose",
        3,
        &|d| d[4..8].copy_from_slice(&0i32.to_le_bytes()),
        &["/tank/sim5/pose", "header.stamp is 0 s", "another clock"],
    );
    edit(
        "/tank/sim5/pose",
        3,
        &|d| d[8..12].copy_from_slice(&1_500_000_000u32.to_le_bytes()),
        &["/tank/sim5/pose", "1500000000 ns"],
    );
    edit("/tank/sim6/task", 0, &|d| d[1] = 0, &["big-endian"]);
    edit(
        "/tank/sim6/task",
        0,
        &|d| d[1] = 3,
        &["representation identifier 00 03"],
    );
    edit(
        "/tank/sim4/pose",
        0,
        &|d| d[16] = b'w',
        &["frame_id is \"wank\""],
    );
    edit(
        "/tank/experiment",
        0,
        &|d| {
            let n = d.len();
            d[n - 1] = b' ';
        },
        &["not NUL-terminated"],
    );
    edit("/tank/experiment", 0, &|d| d[10] = 0xff, &["UTF-8"]);
    // Trailing bytes after the last field are allowed.
    let mut p = small();
    for m in p.messages.iter_mut() {
        m.data.extend_from_slice(&[1, 2, 3]);
    }
    let log = parse(&p.write(zstd_opts()));
    same_log(&log, &parse(&small_bytes()));
}

#[test]
fn task_values_out_of_range_or_before_t0() {
    for (value, shown) in [(3i32, "3"), (-1, "-1"), (i32::MAX, "2147483647")] {
        let mut p = small();
        let i = p.nth_on("/tank/masv3/task", 2);
        p.messages[i].data[4..8].copy_from_slice(&value.to_le_bytes());
        expect_err(
            &p.write(zstd_opts()),
            &strict(),
            &[
                "topic /tank/masv3/task",
                &format!("task value {shown}"),
                "out of range 0..2",
            ],
        );
    }
    let mut p = small();
    let i = p.nth_on("/tank/masv3/task", 0);
    let t0 = p.messages[p.experiment_index()].log_time;
    p.messages[i].log_time = t0 - 1;
    expect_err(
        &p.write(zstd_opts()),
        &strict(),
        &["/tank/masv3/task", "precedes t0"],
    );
}

#[test]
fn unknown_records_and_opcodes_are_skipped() {
    // Private records (opcode >= 0x80), attachments and metadata in the data
    // section, written by the mcap crate, are passed over.
    let p = small();
    let mut w = p.writer(zstd_opts());
    for (k, m) in p.messages.iter().enumerate() {
        if k % 500 == 0 {
            w.write_private_record(0x90, &[1, 2, 3, 4], Default::default())
                .unwrap();
            w.write_private_record(
                0xA1,
                &[9; 17],
                mcap::write::PrivateRecordOptions::IncludeInChunks.into(),
            )
            .unwrap();
            w.attach(&mcap::Attachment {
                log_time: 1,
                create_time: 2,
                name: "a".into(),
                media_type: "text/plain".into(),
                data: std::borrow::Cow::Borrowed(b"hello"),
            })
            .unwrap();
            w.write_metadata(&mcap::records::Metadata {
                name: "m".into(),
                metadata: BTreeMap::from([("k".to_string(), "v".to_string())]),
            })
            .unwrap();
        }
        w.write_to_known_channel(&m.header(), &m.data).unwrap();
    }
    w.finish().unwrap();
    let b = w.into_inner().into_inner();
    same_log(&parse(&b), &parse(&small_bytes()));

    // A Header with extra bytes after its known fields (record padding).
    let src = small().write(
        mcap::WriteOptions::new()
            .compression(None)
            .calculate_data_section_crc(false),
    );
    let (h, _, hlen) = top_records(&src)[0];
    let end = h + 9 + hlen as usize;
    let mut b = src[..end].to_vec();
    b.extend_from_slice(&[1, 0xff, 0xff]);
    b.extend_from_slice(&src[end..]);
    put_u64(&mut b, h + 1, hlen + 3);
    // Move the footer's summary pointers by 3 bytes.
    let f = first(&b, opcode::FOOTER);
    for field in [0, 8] {
        let v = u64::from_le_bytes(b[f + 9 + field..f + 17 + field].try_into().unwrap());
        if v != 0 {
            put_u64(&mut b, f + 9 + field, v + 3);
        }
    }
    put_u32(&mut b, f + 9 + 16, 0);
    same_log(&parse(&b), &parse(&src));
}

// ---------------------------------------------------------------- mutation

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
fn mutated_logs_never_panic() {
    // A tiny log: experiment, first task messages, a few poses.
    let mut p = small();
    let t0 = p.messages[p.experiment_index()].log_time;
    p.messages.retain(|m| m.log_time <= t0 + 150_000_000);
    let seeds: Vec<Vec<u8>> = vec![
        // No CRCs, so mutations reach records and payloads.
        p.write(
            mcap::WriteOptions::new()
                .compression(None)
                .chunk_size(Some(2048))
                .calculate_chunk_crcs(false)
                .calculate_data_section_crc(false)
                .calculate_summary_section_crc(false),
        ),
        p.write(
            mcap::WriteOptions::new()
                .use_chunks(false)
                .calculate_data_section_crc(false)
                .calculate_summary_section_crc(false),
        ),
        // (The mcap crate's writer computes a wrong data_section_crc when
        // chunk CRCs are off, so both are turned off together.)
        p.write(
            zstd_opts()
                .chunk_size(Some(4096))
                .calculate_chunk_crcs(false)
                .calculate_data_section_crc(false),
        ),
        p.write(
            mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Lz4))
                .chunk_size(Some(4096))
                .calculate_chunk_crcs(false)
                .calculate_data_section_crc(false),
        ),
    ];
    for s in &seeds {
        parse(s);
    }
    let mut rng = Rng(0x7a11c0de);
    let (mut ok, mut err) = (0u32, 0u32);
    let rounds = 6_000;
    for round in 0..rounds {
        let mut b = seeds[round % seeds.len()].clone();
        for _ in 0..1 + rng.below(3) {
            let at = rng.below(b.len());
            match rng.below(6) {
                0 => b[at] ^= 1 << rng.below(8),
                1 => b[at] = rng.next() as u8,
                2 => b.truncate(at),
                3 => {
                    let n = 1 + rng.below(16);
                    let junk: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                    b.splice(at..at, junk);
                }
                4 => {
                    let end = (at + 1 + rng.below(64)).min(b.len());
                    b.drain(at..end);
                }
                _ => {
                    // A large little-endian value in a length-like slot.
                    let v = [u64::MAX, 1 << 40, u32::MAX as u64, 0][rng.below(4)];
                    let end = (at + 8).min(b.len());
                    let bytes = v.to_le_bytes();
                    b[at..end].copy_from_slice(&bytes[..end - at]);
                }
            }
            if b.is_empty() {
                break;
            }
        }
        let opts = if round % 2 == 0 { strict() } else { partial() };
        match parse_tank_log(Path::new("mut.mcap"), &b, &opts) {
            Ok(_) => ok += 1,
            Err(e) => {
                assert_eq!(e.exit_code(), 3);
                assert!(e.to_string().starts_with("mut.mcap: "));
                err += 1;
            }
        }
    }
    assert_eq!(ok + err, rounds as u32);
    assert!(err > 1000, "ok {ok} err {err}");
}

#[test]
fn a_pose_that_is_not_finite_is_an_error_naming_its_topic() {
    // A NaN position never met anyone and an infinite one crossed every
    // radius: the encounter statistics changed with exit 0.
    let base = small();
    let topic = base
        .channels
        .iter()
        .map(|c| c.topic.clone())
        .find(|t| t.starts_with("/tank/") && t.ends_with("/pose"))
        .unwrap();
    for bad in [f64::NAN, f64::INFINITY] {
        let mut p = base.clone();
        let i = p.nth_on(&topic, 2);
        let d = &mut p.messages[i].data;
        let x = ensemble::tank::cdr::decode_pose_stamped(d)
            .unwrap()
            .position[0];
        let at = d
            .windows(8)
            .position(|w| w == x.to_le_bytes())
            .expect("x in the payload");
        d[at..at + 8].copy_from_slice(&bad.to_le_bytes());
        let bytes = p.write(zstd_opts());
        expect_err(&bytes, &strict(), &[&topic, "not finite"]);
    }
}
