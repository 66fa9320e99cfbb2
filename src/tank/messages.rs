//! The ROS 2 message types a topic mapping reads ([`super::mapping`]): poses
//! (`geometry_msgs` PoseStamped, PoseWithCovarianceStamped, Pose2D,
//! TransformStamped alone or in a `tf2_msgs/msg/TFMessage`, and
//! `nav_msgs/msg/Odometry`) and task state (`std_msgs` integers and String).
//!
//! The layouts are those of the ROS 2 IDL in plain CDR little endian, read
//! with [`super::cdr`]'s checked body reader: every primitive aligned to its
//! size from the start of the body, every length checked against the bytes
//! that remain before it is used, and every field of the message read (so a
//! truncated covariance or twist is an error even though only the pose is
//! kept). Custom task messages are read from their own definitions
//! ([`super::msgdef`]).

use super::cdr::{self, Body};

/// A pose message type of a mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseType {
    PoseStamped,
    PoseWithCovarianceStamped,
    Pose2D,
    TransformStamped,
    Odometry,
}

/// The schema name of a `/tf` message: a sequence of TransformStamped.
pub const TF_MESSAGE: &str = "tf2_msgs/msg/TFMessage";

impl PoseType {
    /// Every pose type, in the order the docs list them.
    pub const ALL: [PoseType; 5] = [
        PoseType::PoseStamped,
        PoseType::PoseWithCovarianceStamped,
        PoseType::Pose2D,
        PoseType::TransformStamped,
        PoseType::Odometry,
    ];

    /// The ROS 2 type name.
    pub fn name(self) -> &'static str {
        match self {
            PoseType::PoseStamped => "geometry_msgs/msg/PoseStamped",
            PoseType::PoseWithCovarianceStamped => "geometry_msgs/msg/PoseWithCovarianceStamped",
            PoseType::Pose2D => "geometry_msgs/msg/Pose2D",
            PoseType::TransformStamped => "geometry_msgs/msg/TransformStamped",
            PoseType::Odometry => "nav_msgs/msg/Odometry",
        }
    }

    /// The type of a ROS 2 type name.
    pub fn parse(name: &str) -> Option<PoseType> {
        PoseType::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The type a channel's schema name carries, if it is a pose type; a
    /// `TFMessage` carries TransformStamped.
    pub fn of_schema(schema: &str) -> Option<PoseType> {
        if schema == TF_MESSAGE {
            return Some(PoseType::TransformStamped);
        }
        PoseType::parse(schema)
    }

    /// Whether the message has a `header` (a stamp and a frame id).
    pub fn has_header(self) -> bool {
        self != PoseType::Pose2D
    }

    /// Whether the message names a child frame (`child_frame_id`).
    pub fn has_child_frame(self) -> bool {
        matches!(self, PoseType::TransformStamped | PoseType::Odometry)
    }
}

/// One pose read from a message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseReading<'a> {
    /// `header.stamp` in nanoseconds; `None` for Pose2D.
    pub stamp_ns: Option<i64>,
    /// `header.frame_id` (empty for Pose2D).
    pub frame_id: &'a [u8],
    /// `child_frame_id` of a transform or odometry message.
    pub child_frame_id: Option<&'a [u8]>,
    pub x: f64,
    pub y: f64,
    /// Heading in radians from +x towards +y.
    pub yaw: f64,
}

fn header<'a>(b: &mut Body<'a>) -> Result<(i64, &'a [u8]), String> {
    let sec = b.i32("header.stamp.sec")?;
    let nanosec = b.u32("header.stamp.nanosec")?;
    if nanosec >= 1_000_000_000 {
        return Err(format!(
            "header.stamp.nanosec is {nanosec}, and a time's nanoseconds are below 1e9"
        ));
    }
    let frame = b.string("header.frame_id")?;
    Ok((cdr::stamp_ns(sec, nanosec), frame))
}

/// The field names of a `geometry_msgs/msg/Pose`, for errors.
const POSE_FIELDS: [&str; 7] = [
    "pose.position.x",
    "pose.position.y",
    "pose.position.z",
    "pose.orientation.x",
    "pose.orientation.y",
    "pose.orientation.z",
    "pose.orientation.w",
];

/// The field names of a `geometry_msgs/msg/Transform`, for errors.
const TRANSFORM_FIELDS: [&str; 7] = [
    "transform.translation.x",
    "transform.translation.y",
    "transform.translation.z",
    "transform.rotation.x",
    "transform.rotation.y",
    "transform.rotation.z",
    "transform.rotation.w",
];

/// Position and yaw of a `geometry_msgs/msg/Pose` (or a Transform: a
/// translation and a rotation have the same layout); `fields` names them.
fn pose(b: &mut Body<'_>, fields: &[&str; 7]) -> Result<(f64, f64, f64), String> {
    let mut v = [0.0; 7];
    for (slot, f) in v.iter_mut().zip(fields) {
        *slot = b.f64(f)?;
    }
    let [x, y, _, qx, qy, qz, qw] = v;
    Ok((x, y, cdr::yaw_of([qx, qy, qz, qw])))
}

fn skip_f64s(b: &mut Body<'_>, n: usize, field: &str) -> Result<(), String> {
    b.skip(8, 8 * n, field)
}

fn transform<'a>(b: &mut Body<'a>) -> Result<PoseReading<'a>, String> {
    let (stamp, frame_id) = header(b)?;
    let child = b.string("child_frame_id")?;
    let (x, y, yaw) = pose(b, &TRANSFORM_FIELDS)?;
    Ok(PoseReading {
        stamp_ns: Some(stamp),
        frame_id,
        child_frame_id: Some(child),
        x,
        y,
        yaw,
    })
}

/// Decodes the poses of one message of type `ty` into `out` (cleared
/// first). `tf_message` says the channel carries a `TFMessage` (a sequence of
/// transforms); every other type gives one pose.
pub fn decode_poses<'a>(
    ty: PoseType,
    tf_message: bool,
    payload: &'a [u8],
    out: &mut Vec<PoseReading<'a>>,
) -> Result<(), String> {
    out.clear();
    if tf_message {
        let mut b = cdr::body(payload, TF_MESSAGE, 4)?;
        let n = b.u32("transforms.length")?;
        // A transform takes at least 4 + 4 + 5 + 3 + 56 bytes: a count
        // beyond what remains is refused before anything is reserved.
        let n = usize::try_from(n)
            .ok()
            .filter(|&n| n.checked_mul(72).is_some_and(|need| need <= b.left()))
            .ok_or_else(|| {
                format!(
                    "{TF_MESSAGE}: `transforms` declares {n} transforms but only {} bytes remain",
                    b.left()
                )
            })?;
        out.reserve(n);
        for _ in 0..n {
            out.push(transform(&mut b)?);
        }
        return Ok(());
    }
    let name = ty.name();
    let mut b = cdr::body(payload, name, if ty.has_header() { 12 } else { 24 })?;
    let reading = match ty {
        PoseType::Pose2D => {
            let x = b.f64("x")?;
            let y = b.f64("y")?;
            let theta = b.f64("theta")?;
            PoseReading {
                stamp_ns: None,
                frame_id: b"",
                child_frame_id: None,
                x,
                y,
                yaw: theta,
            }
        }
        PoseType::TransformStamped => transform(&mut b)?,
        PoseType::PoseStamped | PoseType::PoseWithCovarianceStamped | PoseType::Odometry => {
            let (stamp, frame_id) = header(&mut b)?;
            let child = match ty {
                PoseType::Odometry => Some(b.string("child_frame_id")?),
                _ => None,
            };
            let (x, y, yaw) = pose(&mut b, &POSE_FIELDS)?;
            if ty != PoseType::PoseStamped {
                skip_f64s(&mut b, 36, "pose.covariance")?;
            }
            if ty == PoseType::Odometry {
                skip_f64s(&mut b, 6, "twist.twist")?;
                skip_f64s(&mut b, 36, "twist.covariance")?;
            }
            PoseReading {
                stamp_ns: Some(stamp),
                frame_id,
                child_frame_id: child,
                x,
                y,
                yaw,
            }
        }
    };
    out.push(reading);
    Ok(())
}

/// A task message type of a mapping.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TaskType {
    /// `std_msgs/msg/{Int,UInt}{8,16,32,64}`: `data`, `size` bytes.
    Int {
        name: &'static str,
        size: usize,
        signed: bool,
    },
    /// `std_msgs/msg/String`: `data`, mapped through a names table.
    String,
    /// Any other type: the field at a path, read from the message's own
    /// definition in the bag.
    Custom(String),
}

/// The `std_msgs` integer types.
pub const INT_TYPES: [(&str, usize, bool); 8] = [
    ("std_msgs/msg/Int8", 1, true),
    ("std_msgs/msg/UInt8", 1, false),
    ("std_msgs/msg/Int16", 2, true),
    ("std_msgs/msg/UInt16", 2, false),
    ("std_msgs/msg/Int32", 4, true),
    ("std_msgs/msg/UInt32", 4, false),
    ("std_msgs/msg/Int64", 8, true),
    ("std_msgs/msg/UInt64", 8, false),
];

/// The schema name of `std_msgs/msg/String`.
pub const STRING_TYPE: &str = "std_msgs/msg/String";

impl TaskType {
    /// The type of a ROS 2 type name: a `std_msgs` integer or String, else
    /// a custom type.
    pub fn parse(name: &str) -> TaskType {
        if name == STRING_TYPE {
            return TaskType::String;
        }
        match INT_TYPES.iter().find(|t| t.0 == name) {
            Some(&(name, size, signed)) => TaskType::Int { name, size, signed },
            None => TaskType::Custom(name.to_string()),
        }
    }

    /// The ROS 2 type name.
    pub fn name(&self) -> &str {
        match self {
            TaskType::Int { name, .. } => name,
            TaskType::String => STRING_TYPE,
            TaskType::Custom(n) => n,
        }
    }
}

/// Decodes a `std_msgs` integer message.
pub fn decode_int(
    payload: &[u8],
    name: &'static str,
    size: usize,
    signed: bool,
) -> Result<i128, String> {
    let mut b = cdr::body(payload, name, size)?;
    b.int(size, signed, "data")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header_bytes(v: &mut Vec<u8>, frame: &str) {
        v.extend_from_slice(&7i32.to_le_bytes());
        v.extend_from_slice(&5u32.to_le_bytes());
        v.extend_from_slice(&(frame.len() as u32 + 1).to_le_bytes());
        v.extend_from_slice(frame.as_bytes());
        v.push(0);
    }

    fn string_bytes(v: &mut Vec<u8>, s: &str) {
        while !(v.len() - 4).is_multiple_of(4) {
            v.push(0);
        }
        v.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
        v.extend_from_slice(s.as_bytes());
        v.push(0);
    }

    fn f64s(v: &mut Vec<u8>, xs: &[f64]) {
        while !(v.len() - 4).is_multiple_of(8) {
            v.push(0);
        }
        for x in xs {
            v.extend_from_slice(&x.to_le_bytes());
        }
    }

    const POSE: [f64; 7] = [1.5, 0.25, 0.0, 0.0, 0.0, 0.6, 0.8];

    fn odometry() -> Vec<u8> {
        let mut v = vec![0, 1, 0, 0];
        header_bytes(&mut v, "odom");
        string_bytes(&mut v, "base_link");
        f64s(&mut v, &POSE);
        f64s(&mut v, &[0.0; 36]);
        f64s(&mut v, &[0.0; 42]);
        v
    }

    #[test]
    fn odometry_reads_every_field_and_refuses_every_cut() {
        let v = odometry();
        let mut out = Vec::new();
        decode_poses(PoseType::Odometry, false, &v, &mut out).unwrap();
        let p = out[0];
        assert_eq!((p.x, p.y), (1.5, 0.25));
        assert_eq!(p.stamp_ns, Some(7_000_000_005));
        assert_eq!(p.frame_id, b"odom");
        assert_eq!(p.child_frame_id, Some(&b"base_link"[..]));
        assert!((p.yaw - 2.0 * 0.6f64.atan2(0.8)).abs() < 1e-15);
        for cut in 0..v.len() {
            assert!(
                decode_poses(PoseType::Odometry, false, &v[..cut], &mut out).is_err(),
                "cut {cut}"
            );
        }
    }

    #[test]
    fn tf_messages_hold_a_checked_sequence() {
        let mut v = vec![0, 1, 0, 0];
        v.extend_from_slice(&2u32.to_le_bytes());
        for child in ["r1", "robot_two"] {
            while !(v.len() - 4).is_multiple_of(4) {
                v.push(0);
            }
            header_bytes(&mut v, "world");
            string_bytes(&mut v, child);
            f64s(&mut v, &POSE);
        }
        let mut out = Vec::new();
        decode_poses(PoseType::TransformStamped, true, &v, &mut out).unwrap();
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].child_frame_id, Some(&b"robot_two"[..]));
        assert_eq!(out[1].frame_id, b"world");
        for cut in 0..v.len() {
            assert!(decode_poses(PoseType::TransformStamped, true, &v[..cut], &mut out).is_err());
        }
        // A huge count is refused before anything is reserved.
        drop(out);
        v[4..8].copy_from_slice(&u32::MAX.to_le_bytes());
        let e = decode_poses(PoseType::TransformStamped, true, &v, &mut Vec::new()).unwrap_err();
        assert!(e.contains("declares 4294967295 transforms"), "{e}");
    }

    #[test]
    fn pose2d_and_covariance_and_integers() {
        let mut v = vec![0, 1, 0, 0];
        f64s(&mut v, &[0.5, 0.75, -1.0]);
        let mut out = Vec::new();
        decode_poses(PoseType::Pose2D, false, &v, &mut out).unwrap();
        assert_eq!(
            (out[0].x, out[0].y, out[0].yaw, out[0].stamp_ns),
            (0.5, 0.75, -1.0, None)
        );
        assert!(decode_poses(PoseType::Pose2D, false, &v[..27], &mut out).is_err());
        let mut v = vec![0, 1, 0, 0];
        header_bytes(&mut v, "map");
        f64s(&mut v, &POSE);
        f64s(&mut v, &[0.0; 36]);
        decode_poses(PoseType::PoseWithCovarianceStamped, false, &v, &mut out).unwrap();
        assert_eq!(out[0].x, 1.5);
        assert!(decode_poses(
            PoseType::PoseWithCovarianceStamped,
            false,
            &v[..v.len() - 1],
            &mut out
        )
        .is_err());
        assert_eq!(
            decode_int(&[0, 1, 0, 0, 0xff], "std_msgs/msg/Int8", 1, true).unwrap(),
            -1
        );
        assert_eq!(
            decode_int(&[0, 1, 0, 0, 0xff], "std_msgs/msg/UInt8", 1, false).unwrap(),
            255
        );
        assert!(decode_int(&[0, 1, 0, 0, 1, 0], "std_msgs/msg/Int32", 4, true).is_err());
        assert_eq!(
            decode_int(
                &[0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x80],
                "std_msgs/msg/Int64",
                8,
                true
            )
            .unwrap(),
            i128::from(i64::MIN)
        );
        assert_eq!(
            TaskType::parse("std_msgs/msg/UInt16"),
            TaskType::Int {
                name: "std_msgs/msg/UInt16",
                size: 2,
                signed: false
            }
        );
        assert_eq!(
            PoseType::of_schema(TF_MESSAGE),
            Some(PoseType::TransformStamped)
        );
    }
}
