//! CDR (ROS 2 serialization) decoding of the three message types of tank log
//! format v1: `std_msgs/msg/Int32`, `std_msgs/msg/String` and
//! `geometry_msgs/msg/PoseStamped`.
//!
//! A payload is a 4-byte encapsulation header (representation identifier in
//! bytes 0-1, options in bytes 2-3) and a body. Only plain CDR little endian
//! (`00 01`) is accepted. Every primitive is aligned to its own size relative
//! to the start of the body, and every length is checked against the bytes
//! that remain before it is used. Trailing bytes after the last field are
//! ignored. Errors are plain strings naming the field; the caller adds the
//! file, topic and record.
//!
//! Encoding (for recording) sits beside: the same three types, plain CDR
//! little endian with the same alignment, so that each `encode_*` decodes
//! back with its `decode_*` (tests).

/// A decoded `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseStamped<'a> {
    pub stamp_sec: i32,
    pub stamp_nanosec: u32,
    pub frame_id: &'a [u8],
    /// x, y, z.
    pub position: [f64; 3],
    /// x, y, z, w.
    pub orientation: [f64; 4],
}

impl PoseStamped<'_> {
    /// `header.stamp` in nanoseconds.
    pub fn stamp_ns(&self) -> i64 {
        stamp_ns(self.stamp_sec, self.stamp_nanosec)
    }

    /// Heading from +x towards +y, `atan2(2(w z + x y), 1 - 2(y^2 + z^2))`.
    pub fn yaw(&self) -> f64 {
        yaw_of(self.orientation)
    }
}

/// A `builtin_interfaces/msg/Time` in nanoseconds.
pub(crate) fn stamp_ns(sec: i32, nanosec: u32) -> i64 {
    i64::from(sec) * 1_000_000_000 + i64::from(nanosec)
}

/// Heading from +x towards +y of the unit quaternion `[x, y, z, w]`:
/// `atan2(2(w z + x y), 1 - 2(y^2 + z^2))`.
pub(crate) fn yaw_of([x, y, z, w]: [f64; 4]) -> f64 {
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Checks the encapsulation header and returns a reader of the body.
pub(crate) fn body<'a>(
    payload: &'a [u8],
    ty: &'static str,
    min_body: usize,
) -> Result<Body<'a>, String> {
    let Some((head, body)) = payload.split_first_chunk::<4>() else {
        return Err(format!(
            "payload too short for {ty}: {} bytes, not even the 4-byte CDR header",
            payload.len()
        ));
    };
    match [head[0], head[1]] {
        [0x00, 0x01] => {}
        [0x00, 0x00] => {
            return Err(format!(
                "{ty} payload is big-endian CDR (representation identifier 00 00); only CDR little endian (00 01) is supported"
            ))
        }
        [a, b] => {
            return Err(format!(
                "{ty} payload has unsupported CDR representation identifier {a:02x} {b:02x} (expected 00 01, CDR little endian)"
            ))
        }
    }
    if body.len() < min_body {
        return Err(format!(
            "payload too short for {ty}: {} bytes, at least {} needed",
            payload.len(),
            min_body + 4
        ));
    }
    Ok(Body {
        buf: body,
        pos: 0,
        ty,
    })
}

/// A little-endian CDR body reader with alignment relative to the body start.
pub(crate) struct Body<'a> {
    buf: &'a [u8],
    pos: usize,
    ty: &'static str,
}

impl<'a> Body<'a> {
    #[inline]
    fn align(&mut self, n: usize) {
        let r = self.pos % n;
        if r != 0 {
            self.pos = self.pos.saturating_add(n - r);
        }
    }

    // The fixed-size reads are inlined and their error is built out of
    // line: a pose is seven of them, and they are the replay's hot path.
    #[inline]
    fn take<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        self.align(N);
        let Some(chunk) = self
            .pos
            .checked_add(N)
            .and_then(|end| self.buf.get(self.pos..end))
        else {
            return Err(self.too_short(field, N));
        };
        let mut a = [0u8; N];
        a.copy_from_slice(chunk);
        self.pos += N;
        Ok(a)
    }

    #[cold]
    #[inline(never)]
    fn too_short(&self, field: &str, n: usize) -> String {
        format!(
            "payload too short for {}: field `{field}` needs {n} bytes at body offset {} but the body has {}",
            self.ty,
            self.pos,
            self.buf.len()
        )
    }

    /// Bytes of the body not yet read.
    pub(crate) fn left(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    /// Skips `n` bytes after aligning to `align`.
    pub(crate) fn skip(&mut self, align: usize, n: usize, field: &str) -> Result<(), String> {
        self.align(align);
        match self.pos.checked_add(n) {
            Some(end) if end <= self.buf.len() => {
                self.pos = end;
                Ok(())
            }
            _ => Err(self.too_short(field, n)),
        }
    }

    /// A little-endian integer of `size` bytes (1, 2, 4 or 8), widened.
    pub(crate) fn int(&mut self, size: usize, signed: bool, field: &str) -> Result<i128, String> {
        Ok(match (size, signed) {
            (1, true) => i128::from(i8::from_le_bytes(self.take(field)?)),
            (1, false) => i128::from(u8::from_le_bytes(self.take(field)?)),
            (2, true) => i128::from(i16::from_le_bytes(self.take(field)?)),
            (2, false) => i128::from(u16::from_le_bytes(self.take(field)?)),
            (4, true) => i128::from(i32::from_le_bytes(self.take(field)?)),
            (4, false) => i128::from(u32::from_le_bytes(self.take(field)?)),
            (8, true) => i128::from(i64::from_le_bytes(self.take(field)?)),
            _ => i128::from(u64::from_le_bytes(self.take(field)?)),
        })
    }

    #[inline]
    pub(crate) fn i32(&mut self, field: &str) -> Result<i32, String> {
        Ok(i32::from_le_bytes(self.take(field)?))
    }

    #[inline]
    pub(crate) fn u32(&mut self, field: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(field)?))
    }

    #[inline]
    pub(crate) fn f64(&mut self, field: &str) -> Result<f64, String> {
        Ok(f64::from_le_bytes(self.take(field)?))
    }

    /// A CDR string: uint32 length counting the terminating NUL, then the
    /// bytes. Returns the bytes without the NUL.
    pub(crate) fn string(&mut self, field: &str) -> Result<&'a [u8], String> {
        let n = self.u32(field)?;
        let left = self.buf.len().saturating_sub(self.pos);
        let len = usize::try_from(n)
            .ok()
            .filter(|&n| n <= left)
            .ok_or_else(|| {
                format!(
                    "{}: string `{field}` declares {n} bytes but only {left} remain in the payload",
                    self.ty
                )
            })?;
        let s = self
            .buf
            .get(self.pos..self.pos + len)
            .ok_or_else(|| format!("{}: string `{field}` out of bounds", self.ty))?;
        self.pos += len;
        match s.split_last() {
            Some((0, text)) => Ok(text),
            Some(_) => Err(format!(
                "{}: string `{field}` is not NUL-terminated",
                self.ty
            )),
            None => Err(format!(
                "{}: string `{field}` has length 0 (a CDR string counts its terminating NUL)",
                self.ty
            )),
        }
    }
}

/// Decodes `std_msgs/msg/Int32`.
pub fn decode_int32(payload: &[u8]) -> Result<i32, String> {
    const TY: &str = "std_msgs/msg/Int32";
    let mut b = body(payload, TY, 4)?;
    b.i32("data")
}

/// Decodes `std_msgs/msg/String`; the text must be UTF-8.
pub fn decode_string(payload: &[u8]) -> Result<&str, String> {
    const TY: &str = "std_msgs/msg/String";
    let mut b = body(payload, TY, 4)?;
    let s = b.string("data")?;
    std::str::from_utf8(s).map_err(|e| format!("{TY}: `data` is not valid UTF-8 ({e})"))
}

/// Decodes `geometry_msgs/msg/PoseStamped`.
pub fn decode_pose_stamped(payload: &[u8]) -> Result<PoseStamped<'_>, String> {
    const TY: &str = "geometry_msgs/msg/PoseStamped";
    let mut b = body(payload, TY, 12)?;
    let stamp_sec = b.i32("header.stamp.sec")?;
    let stamp_nanosec = b.u32("header.stamp.nanosec")?;
    let frame_id = b.string("header.frame_id")?;
    let position = [
        b.f64("pose.position.x")?,
        b.f64("pose.position.y")?,
        b.f64("pose.position.z")?,
    ];
    let orientation = [
        b.f64("pose.orientation.x")?,
        b.f64("pose.orientation.y")?,
        b.f64("pose.orientation.z")?,
        b.f64("pose.orientation.w")?,
    ];
    Ok(PoseStamped {
        stamp_sec,
        stamp_nanosec,
        frame_id,
        position,
        orientation,
    })
}

/// The encapsulation header of plain CDR little endian: `00 01 00 00`.
const CDR_LE: [u8; 4] = [0, 1, 0, 0];

/// Encodes `std_msgs/msg/Int32`.
pub fn encode_int32(v: i32) -> [u8; 8] {
    let mut b = [0u8; 8];
    b[..4].copy_from_slice(&CDR_LE);
    b[4..].copy_from_slice(&v.to_le_bytes());
    b
}

/// Encodes `std_msgs/msg/String` (the length counts the terminating NUL).
pub fn encode_string(s: &str) -> Vec<u8> {
    let mut b = Vec::with_capacity(9 + s.len());
    b.extend_from_slice(&CDR_LE);
    b.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
    b.extend_from_slice(s.as_bytes());
    b.push(0);
    b
}

/// Encodes `geometry_msgs/msg/PoseStamped` into `out` (cleared first): the
/// header (stamp, frame id), then position and orientation as float64,
/// aligned to 8 bytes from the start of the body.
pub fn encode_pose_stamped(
    out: &mut Vec<u8>,
    stamp_sec: i32,
    stamp_nanosec: u32,
    frame_id: &str,
    position: [f64; 3],
    orientation: [f64; 4],
) {
    out.clear();
    out.extend_from_slice(&CDR_LE);
    out.extend_from_slice(&stamp_sec.to_le_bytes());
    out.extend_from_slice(&stamp_nanosec.to_le_bytes());
    out.extend_from_slice(&(frame_id.len() as u32 + 1).to_le_bytes());
    out.extend_from_slice(frame_id.as_bytes());
    out.push(0);
    while !(out.len() - CDR_LE.len()).is_multiple_of(8) {
        out.push(0);
    }
    for v in position.into_iter().chain(orientation) {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encodings_decode_back() {
        for v in [0, 2, -7, i32::MAX, i32::MIN] {
            assert_eq!(decode_int32(&encode_int32(v)).unwrap(), v);
        }
        for s in ["", "hi", "{\"format\": \"tank-log/1\"}"] {
            assert_eq!(decode_string(&encode_string(s)).unwrap(), s);
        }
        let mut b = Vec::new();
        for frame in ["", "tank", "a_longer_frame"] {
            encode_pose_stamped(
                &mut b,
                3,
                250,
                frame,
                [1.5, -2.0, 0.0],
                [0.0, 0.0, 0.6, 0.8],
            );
            let p = decode_pose_stamped(&b).unwrap();
            assert_eq!(p.frame_id, frame.as_bytes());
            assert_eq!(p.stamp_ns(), 3_000_000_250);
            assert_eq!(p.position, [1.5, -2.0, 0.0]);
            assert_eq!(p.orientation, [0.0, 0.0, 0.6, 0.8]);
        }
        // The recorder's pose: frame `tank`, 84 bytes, the layout of the
        // hand-written payload below.
        encode_pose_stamped(&mut b, 7, 5, "tank", [1.0, 2.0, 0.0], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(b, pose_bytes(b"tank"));
    }

    fn pose_bytes(frame: &[u8]) -> Vec<u8> {
        let mut v = vec![0, 1, 0, 0];
        v.extend_from_slice(&7i32.to_le_bytes());
        v.extend_from_slice(&5u32.to_le_bytes());
        v.extend_from_slice(&(frame.len() as u32 + 1).to_le_bytes());
        v.extend_from_slice(frame);
        v.push(0);
        while (v.len() - 4) % 8 != 0 {
            v.push(0);
        }
        for x in [1.0f64, 2.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
            v.extend_from_slice(&x.to_le_bytes());
        }
        v
    }

    #[test]
    fn pose_layout() {
        let v = pose_bytes(b"tank");
        assert_eq!(v.len(), 84);
        let p = decode_pose_stamped(&v).unwrap();
        assert_eq!(p.frame_id, b"tank");
        assert_eq!(p.stamp_ns(), 7_000_000_005);
        assert_eq!(p.position, [1.0, 2.0, 0.0]);
        assert_eq!(p.yaw(), 0.0);
        for cut in 0..v.len() {
            assert!(decode_pose_stamped(&v[..cut]).is_err(), "cut {cut}");
        }
    }

    #[test]
    fn int32_and_string() {
        assert_eq!(decode_int32(&[0, 1, 0, 0, 2, 0, 0, 0]).unwrap(), 2);
        assert!(decode_int32(&[0, 1, 0, 0, 2, 0, 0]).is_err());
        let e = decode_int32(&[0, 0, 0, 0, 0, 0, 0, 2]).unwrap_err();
        assert!(e.contains("big-endian"), "{e}");
        assert_eq!(
            decode_string(&[0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]).unwrap(),
            "hi"
        );
        assert!(decode_string(&[0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff, 0]).is_err());
        assert!(decode_string(&[0, 1, 0, 0, 2, 0, 0, 0, b'h', b'i']).is_err());
        assert!(decode_string(&[0, 1, 0, 0, 0, 0, 0, 0]).is_err());
    }
}
