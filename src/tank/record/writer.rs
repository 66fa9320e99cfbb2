//! The observer that writes a recording while the trial runs: schemas and
//! channels, the experiment message, task switches at the log times of the
//! replay contract, poses and scenes.

use super::schemas::{pose_stamped_msg, scene_schema, INT32_MSG, PALETTE, STRING_MSG};
use super::{agent_ids, RecordOptions, WriteError, NS, SCENE_TOPIC, SECOND_NS};
use crate::engine::micro::{Micro, MicroFrame, MicroObserver};
use crate::error::Error;
use crate::tank::cdr;
use crate::tank::log::{EXPERIMENT_TOPIC, INT32_SCHEMA, POSE_SCHEMA, STRING_SCHEMA};
use mcap::records::MessageHeader;
use mcap::{McapError, Writer};
use serde_json::Value;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::{Seek, Write};

pub(super) struct TankWriter<'w, W: Write + Seek> {
    w: &'w mut Writer<W>,
    err: Option<McapError>,
    t0: u64,
    s: f64,
    n: usize,
    lx: f64,
    ly: f64,
    ids: Vec<String>,
    ch_experiment: u16,
    ch_pose: Vec<u16>,
    ch_task: Vec<u16>,
    ch_scene: Option<u16>,
    /// Next sequence number per channel id.
    seq: Vec<u32>,
    /// Current task per robot.
    cur: Vec<u8>,
    /// Repeat phase per robot (ns after t0, increasing in the robot).
    phase: Vec<u64>,
    /// Next repeat: second `rep_k`, robot `rep_a`.
    rep_k: u64,
    rep_a: usize,
    pose_period: u64,
    next_pose: u64,
    scene_period: u64,
    next_scene: u64,
    last_ns: u64,
    /// Log times of the task messages, to check that they are distinct.
    task_times: Vec<u64>,
    pose_buf: Vec<u8>,
    scene_buf: String,
    post: Vec<(u64, usize)>,
}

impl<'w, W: Write + Seek> TankWriter<'w, W> {
    pub(super) fn new(
        w: &'w mut Writer<W>,
        mi: &Micro,
        opts: &RecordOptions,
    ) -> std::result::Result<Self, McapError> {
        let n = mi.n_total();
        let ids = agent_ids(n);
        let none = BTreeMap::new();
        let s_string = w.add_schema(STRING_SCHEMA, "ros2msg", STRING_MSG.as_bytes())?;
        let s_pose = w.add_schema(POSE_SCHEMA, "ros2msg", pose_stamped_msg().as_bytes())?;
        let s_int = w.add_schema(INT32_SCHEMA, "ros2msg", INT32_MSG.as_bytes())?;
        let ch_experiment = w.add_channel(s_string, EXPERIMENT_TOPIC, "cdr", &none)?;
        let mut ch_pose = Vec::with_capacity(n);
        let mut ch_task = Vec::with_capacity(n);
        for id in &ids {
            ch_pose.push(w.add_channel(s_pose, &format!("/tank/{id}/pose"), "cdr", &none)?);
            ch_task.push(w.add_channel(s_int, &format!("/tank/{id}/task"), "cdr", &none)?);
        }
        let ch_scene = if opts.scene_hz > 0.0 {
            let s_scene = w.add_schema(
                "foxglove.SceneUpdate",
                "jsonschema",
                scene_schema().as_bytes(),
            )?;
            Some(w.add_channel(s_scene, SCENE_TOPIC, "json", &none)?)
        } else {
            None
        };
        let max_ch = ch_pose
            .iter()
            .chain(&ch_task)
            .chain(ch_scene.iter())
            .copied()
            .max()
            .unwrap_or(ch_experiment)
            .max(ch_experiment);
        let phase = (0..n)
            .map(|a| ((a as f64 + 0.5) * NS / n as f64).round() as u64)
            .collect();
        let period = |hz: f64| {
            if hz > 0.0 {
                ((NS / hz).round() as u64).max(1)
            } else {
                u64::MAX
            }
        };
        let [lx, ly] = mi.arena();
        Ok(TankWriter {
            w,
            err: None,
            t0: opts.t0_ns,
            s: mi.time_scale(),
            n,
            lx,
            ly,
            ids,
            ch_experiment,
            ch_pose,
            ch_task,
            ch_scene,
            seq: vec![0; max_ch as usize + 1],
            cur: vec![0; n],
            phase,
            rep_k: 0,
            rep_a: 0,
            pose_period: period(opts.pose_hz),
            next_pose: opts.t0_ns,
            scene_period: period(opts.scene_hz),
            next_scene: opts.t0_ns,
            last_ns: opts.t0_ns,
            task_times: Vec::new(),
            pose_buf: Vec::with_capacity(84),
            scene_buf: String::new(),
            post: Vec::new(),
        })
    }

    /// `T(t)` for a reference time t.
    pub(super) fn ns(&self, t: f64) -> u64 {
        self.t0 + (t * NS).round().max(0.0) as u64
    }

    pub(super) fn put(&mut self, channel: u16, log_time: u64, data: &[u8]) {
        if self.err.is_some() {
            return;
        }
        let seq = &mut self.seq[channel as usize];
        *seq = seq.wrapping_add(1);
        let header = MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time,
            publish_time: log_time,
        };
        if let Err(e) = self.w.write_to_known_channel(&header, data) {
            self.err = Some(e);
        }
    }

    pub(super) fn write_experiment(&mut self, v: &Value) -> std::result::Result<(), McapError> {
        let data = cdr::encode_string(&v.to_string());
        self.put(self.ch_experiment, self.t0, &data);
        self.take_err()
    }

    pub(super) fn take_err(&mut self) -> std::result::Result<(), McapError> {
        match self.err.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    pub(super) fn task_msg(&mut self, robot: usize, log_time: u64, task: u8) {
        self.task_times.push(log_time);
        self.put(
            self.ch_task[robot],
            log_time,
            &cdr::encode_int32(task as i32),
        );
    }

    /// The time of the next repeat, and its robot.
    pub(super) fn next_repeat(&self) -> (u64, usize) {
        (
            self.t0 + self.phase[self.rep_a] + self.rep_k * SECOND_NS,
            self.rep_a,
        )
    }

    pub(super) fn advance_repeat(&mut self) {
        self.rep_a += 1;
        if self.rep_a == self.n {
            self.rep_a = 0;
            self.rep_k += 1;
        }
    }

    /// Emit the repeats due strictly before `until` with the current tasks.
    pub(super) fn repeats_before(&mut self, until: u64) {
        loop {
            let (r, a) = self.next_repeat();
            if r >= until {
                break;
            }
            self.task_msg(a, r, self.cur[a]);
            self.advance_repeat();
        }
    }

    pub(super) fn poses(&mut self, f: &MicroFrame<'_>, at: u64) {
        let mut buf = std::mem::take(&mut self.pose_buf);
        for ((&[x, y], v), &id) in f.positions.iter().zip(f.velocities).zip(f.ids) {
            let [vx, vy] = v.map(f64::from);
            let (qz, qw) = (0.5 * vy.atan2(vx)).sin_cos();
            cdr::encode_pose_stamped(
                &mut buf,
                (at / SECOND_NS) as i32,
                (at % SECOND_NS) as u32,
                "tank",
                [x, y, 0.0],
                [0.0, 0.0, qz, qw],
            );
            self.put(self.ch_pose[id as usize], at, &buf);
        }
        self.pose_buf = buf;
    }

    pub(super) fn scene(&mut self, f: &MicroFrame<'_>, at: u64) {
        let Some(ch) = self.ch_scene else { return };
        let (sec, nsec) = (at / SECOND_NS, at % SECOND_NS);
        let d = 0.03 * self.lx.min(self.ly);
        let mut b = std::mem::take(&mut self.scene_buf);
        b.clear();
        let head = |b: &mut String, id: &str| {
            let _ = write!(
                b,
                "{{\"timestamp\":{{\"sec\":{sec},\"nsec\":{nsec}}},\"frame_id\":\"tank\",\"id\":\"{id}\",\"lifetime\":{{\"sec\":0,\"nsec\":0}},\"frame_locked\":false,"
            );
        };
        const IDENT: &str =
            "{\"position\":{\"x\":0,\"y\":0,\"z\":0},\"orientation\":{\"x\":0,\"y\":0,\"z\":0,\"w\":1}}";
        b.push_str("{\"deletions\":[],\"entities\":[");
        head(&mut b, "arena");
        let (lx, ly) = (self.lx, self.ly);
        let _ = write!(
            b,
            "\"metadata\":[],\"arrows\":[],\"cubes\":[],\"spheres\":[],\"cylinders\":[],\"lines\":[{{\"type\":1,\"pose\":{IDENT},\"thickness\":{:.4},\"scale_invariant\":false,\"points\":[{{\"x\":0,\"y\":0,\"z\":0}},{{\"x\":{lx},\"y\":0,\"z\":0}},{{\"x\":{lx},\"y\":{ly},\"z\":0}},{{\"x\":0,\"y\":{ly},\"z\":0}}],\"color\":{{\"r\":0.8,\"g\":0.8,\"b\":0.8,\"a\":1}},\"colors\":[],\"indices\":[]}}],\"triangles\":[],\"texts\":[],\"models\":[]}}",
            0.2 * d
        );
        for (((&[x, y], v), &task), &robot) in
            f.positions.iter().zip(f.velocities).zip(f.tasks).zip(f.ids)
        {
            let [vx, vy] = v.map(f64::from);
            let (qz, qw) = (0.5 * vy.atan2(vx)).sin_cos();
            let [r, g, bl] = PALETTE[task as usize % PALETTE.len()];
            let id = &self.ids[robot as usize];
            b.push(',');
            head(&mut b, id);
            let _ = write!(
                b,
                "\"metadata\":[{{\"key\":\"task\",\"value\":\"{task}\"}}],\"arrows\":[],\"cubes\":[],\"spheres\":[{{\"pose\":{{\"position\":{{\"x\":{x:.4},\"y\":{y:.4},\"z\":0}},\"orientation\":{{\"x\":0,\"y\":0,\"z\":{qz:.4},\"w\":{qw:.4}}}}},\"size\":{{\"x\":{d:.4},\"y\":{d:.4},\"z\":{d:.4}}},\"color\":{{\"r\":{r},\"g\":{g},\"b\":{bl},\"a\":1}}}}],\"cylinders\":[],\"lines\":[],\"triangles\":[],\"texts\":[],\"models\":[]}}"
            );
        }
        b.push_str("]}");
        self.put(ch, at, b.as_bytes());
        self.scene_buf = b;
    }

    /// Poses and scene at `at` when due (a nanosecond of slack for the
    /// rounding of step times).
    pub(super) fn samples(&mut self, f: &MicroFrame<'_>, at: u64) {
        if at + 1 >= self.next_pose {
            self.poses(f, at);
            while self.next_pose <= at + 1 {
                self.next_pose += self.pose_period;
            }
        }
        if self.ch_scene.is_some() && at + 1 >= self.next_scene {
            self.scene(f, at);
            while self.next_scene <= at + 1 {
                self.next_scene = self.next_scene.saturating_add(self.scene_period);
            }
        }
    }

    /// Remaining repeats up to `end` (inclusive), then the check that no two
    /// task messages share a log time.
    pub(super) fn finish(&mut self, end: Option<u64>) -> std::result::Result<(), WriteError> {
        if let Some(end) = end {
            self.repeats_before(end.max(self.last_ns) + 1);
            // The log reaches the end time, so that a replay's grid does:
            // after an absorbing stop no step writes poses, and a pose
            // period that does not divide t_end writes none at the end.
            // A repeat of robot 0's state at T(t_end) (unless one is there).
            if !self.task_times.contains(&end) {
                self.task_msg(0, end, self.cur[0]);
            }
        }
        self.take_err()?;
        let mut t = std::mem::take(&mut self.task_times);
        t.sort_unstable();
        if let Some(w) = t.windows(2).find(|w| w[0] == w[1]) {
            return Err(WriteError::Other(Error::invalid(
                "tank log",
                format!("two task messages at log time {} ns", w[0]),
            )));
        }
        Ok(())
    }
}

impl<W: Write + Seek> MicroObserver for TankWriter<'_, W> {
    fn start(&mut self, f: &MicroFrame<'_>) {
        for (&t, &id) in f.tasks.iter().zip(f.ids) {
            self.cur[id as usize] = t;
        }
        for a in 0..self.n {
            self.task_msg(a, self.t0 + 1 + a as u64, self.cur[a]);
        }
        self.samples(f, self.t0);
    }

    fn step(&mut self, f: &MicroFrame<'_>) {
        let at = self.ns(self.s * f.tau);
        let n_sw = f.task_changes().count() as u64;
        let band_lo = at - 1 - n_sw;
        // Repeats before the switches carry the state of the previous step.
        self.repeats_before(band_lo);
        for (q, sw) in f.task_changes().enumerate() {
            let a = sw.robot as usize;
            debug_assert_eq!(self.cur[a], sw.from);
            self.cur[a] = sw.to;
            self.task_msg(a, band_lo + q as u64, sw.to);
        }
        // Repeats among the switches move to just after the step's time;
        // those at T_j - 1 and T_j stay. Both carry the new state.
        self.post.clear();
        loop {
            let (r, a) = self.next_repeat();
            if r > at {
                break;
            }
            let r = if r + 2 <= at { r + n_sw + 2 } else { r };
            self.post.push((r, a));
            self.advance_repeat();
        }
        self.post.sort_unstable();
        let post = std::mem::take(&mut self.post);
        for &(r, a) in &post {
            self.task_msg(a, r, self.cur[a]);
        }
        self.post = post;
        self.last_ns = at;
        self.samples(f, at);
    }
}
