//! The fields of the records this reader interprets (Header, Footer,
//! Schema, Channel, Message, DataEnd, Chunk), read with bounds checks; errors
//! name the field.

use super::{opcode_name, Channel, ChunkInfo, Footer, Header, Message, Schema};

/// Little-endian field reader over one record body, with bounds checks.
pub(super) struct Fields<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Fields<'a> {
    pub(super) fn new(buf: &'a [u8]) -> Self {
        Fields { buf, pos: 0 }
    }

    pub(super) fn left(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    pub(super) fn take(&mut self, n: usize, field: &str) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| {
                format!(
                    "field `{field}` needs {n} bytes but only {} remain in the record",
                    self.left()
                )
            })?;
        let s = self.buf.get(self.pos..end).ok_or("internal bounds")?;
        self.pos = end;
        Ok(s)
    }

    pub(super) fn array<const N: usize>(&mut self, field: &str) -> Result<[u8; N], String> {
        let s = self.take(N, field)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub(super) fn u16(&mut self, field: &str) -> Result<u16, String> {
        Ok(u16::from_le_bytes(self.array(field)?))
    }

    pub(super) fn u32(&mut self, field: &str) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.array(field)?))
    }

    pub(super) fn u64(&mut self, field: &str) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.array(field)?))
    }

    pub(super) fn sized(&mut self, len: u64, field: &str) -> Result<&'a [u8], String> {
        let n = usize::try_from(len)
            .ok()
            .filter(|&n| n <= self.left())
            .ok_or_else(|| {
                format!(
                    "field `{field}` declares {len} bytes but only {} remain in the record",
                    self.left()
                )
            })?;
        self.take(n, field)
    }

    pub(super) fn bytes32(&mut self, field: &str) -> Result<&'a [u8], String> {
        let len = self.u32(field)?;
        self.sized(u64::from(len), field)
    }

    pub(super) fn bytes64(&mut self, field: &str) -> Result<&'a [u8], String> {
        let len = self.u64(field)?;
        self.sized(len, field)
    }

    pub(super) fn string(&mut self, field: &str) -> Result<&'a str, String> {
        let b = self.bytes32(field)?;
        std::str::from_utf8(b).map_err(|e| format!("field `{field}` is not valid UTF-8 ({e})"))
    }

    pub(super) fn rest(&mut self) -> &'a [u8] {
        let s = self.buf.get(self.pos..).unwrap_or(&[]);
        self.pos = self.buf.len();
        s
    }
}

pub(super) fn parse_header(body: &[u8]) -> Result<Header<'_>, String> {
    let mut f = Fields::new(body);
    Ok(Header {
        profile: f.string("profile")?,
        library: f.string("library")?,
    })
}

pub(super) fn parse_footer(body: &[u8]) -> Result<Footer, String> {
    let mut f = Fields::new(body);
    Ok(Footer {
        summary_start: f.u64("summary_start")?,
        summary_offset_start: f.u64("summary_offset_start")?,
        summary_crc: f.u32("summary_crc")?,
    })
}

pub(super) fn parse_schema(body: &[u8]) -> Result<Schema<'_>, String> {
    let mut f = Fields::new(body);
    Ok(Schema {
        id: f.u16("id")?,
        name: f.string("name")?,
        encoding: f.string("encoding")?,
        data: f.bytes32("data")?,
    })
}

pub(super) fn parse_channel(body: &[u8]) -> Result<Channel<'_>, String> {
    let mut f = Fields::new(body);
    let id = f.u16("id")?;
    let schema_id = f.u16("schema_id")?;
    let topic = f.string("topic")?;
    let message_encoding = f.string("message_encoding")?;
    let map = f.bytes32("metadata")?;
    let mut m = Fields::new(map);
    let mut metadata = Vec::new();
    while m.left() > 0 {
        let k = m.string("metadata key")?;
        let v = m.string("metadata value")?;
        metadata.push((k, v));
    }
    Ok(Channel {
        id,
        schema_id,
        topic,
        message_encoding,
        metadata,
    })
}

pub(super) fn parse_message(body: &[u8]) -> Result<Message<'_>, String> {
    let mut f = Fields::new(body);
    Ok(Message {
        channel_id: f.u16("channel_id")?,
        sequence: f.u32("sequence")?,
        log_time: f.u64("log_time")?,
        publish_time: f.u64("publish_time")?,
        data: f.rest(),
    })
}

pub(super) fn parse_data_end(body: &[u8]) -> Result<u32, String> {
    Fields::new(body).u32("data_section_crc")
}

pub(super) struct ChunkHead<'a> {
    pub(super) info: ChunkInfo<'a>,
    pub(super) records: &'a [u8],
}

pub(super) fn parse_chunk(body: &[u8]) -> Result<ChunkHead<'_>, String> {
    let mut f = Fields::new(body);
    let message_start_time = f.u64("message_start_time")?;
    let message_end_time = f.u64("message_end_time")?;
    let uncompressed_size = f.u64("uncompressed_size")?;
    let uncompressed_crc = f.u32("uncompressed_crc")?;
    let compression = f.string("compression")?;
    let records = f.bytes64("records")?;
    Ok(ChunkHead {
        info: ChunkInfo {
            message_start_time,
            message_end_time,
            uncompressed_size,
            uncompressed_crc,
            compression,
            compressed_size: records.len() as u64,
        },
        records,
    })
}

pub(super) fn rec_name(op: u8) -> String {
    format!("{} record (opcode 0x{op:02X})", opcode_name(op))
}
