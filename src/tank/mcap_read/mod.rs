//! MCAP container layer: a linear scan of an MCAP file held in memory.
//!
//! The scan walks the file front to back, validates the framing (magic at
//! both ends, record lengths, CRCs, chunk sizes) and hands every record to a
//! visitor in file order, with the contents of each chunk inline in place of
//! the chunk. Records inside a chunk borrow from a decompression buffer that
//! is reused for the next chunk, so a visitor copies what it wants to keep.
//!
//! # Why not the `mcap` crate's readers
//!
//! The `mcap` crate (0.26.0) has a sans-io linear reader
//! (`mcap::sans_io::LinearReader`) that frames records, checks CRCs and
//! decompresses chunks. Checked against what tank log format v1 demands of a
//! reader, it cannot keep this module's contract:
//!
//! - its events and errors carry no byte offset, and most errors
//!   (`UnexpectedEof`, `BadMagic`, `Parse`, `ChunkTooLarge`) no opcode or
//!   field either; an offset can only be tracked from outside when it also
//!   yields the chunk records (`emit_chunks`), and then it decompresses
//!   nothing for us;
//! - record lengths are compared with a fixed `record_length_limit`, never
//!   with the bytes left in the file or in the enclosing chunk: inside an
//!   uncompressed chunk an inner record longer than the rest of the chunk
//!   underflows its `compressed_remaining` (an overflow panic with overflow
//!   checks on); without a limit `9 + len` overflows for a huge length;
//! - a compressed chunk gets a zero-filled buffer of its claimed
//!   `uncompressed_size` before anything is decompressed (so a file that
//!   claims 200 MiB allocates 200 MiB), an uncompressed chunk's
//!   `uncompressed_size` is not checked at all, and an understated size that
//!   ends on a record boundary drops the rest of the chunk unreported;
//! - a chunk CRC is checked after the chunk's records were handed out, or
//!   before only with that up-front buffer; the summary CRC starts after
//!   DataEnd instead of at `summary_start`;
//! - inside a chunk it hands out Header, Footer, Chunk and DataEnd records
//!   instead of refusing them, and it has no notion of a readable prefix of a
//!   truncated file (`--partial`): every early end is `UnexpectedEof`;
//! - its zstd and lz4 decoders are private to the crate.
//!
//! Used as a bare framer, it would add a copy of every record and leave all
//! of the checks below to this module. The container format itself is small
//! (a record is an opcode, a `u64` length and a body), so this module parses
//! it directly on a byte slice, which gives:
//!
//! - every length is compared with the bytes that remain in the file or in
//!   the enclosing record *before* anything is sliced or allocated, so a
//!   record or chunk that claims 2^40 bytes fails at once in constant memory;
//! - a chunk's `uncompressed_size` is capped ([`ScanOptions::max_chunk_size`])
//!   and the decompressed output grows with the bytes actually produced, never
//!   to the claimed size up front; decompression stops one byte past the
//!   claimed size, and any difference from it is an error;
//! - a CRC of 0 means "not computed"; a non-zero CRC must match;
//! - records are skipped by their length, so records longer than the fields
//!   known here, unknown opcodes, attachments and metadata are passed over;
//! - errors name the record (opcode and name), its byte offset (and the chunk
//!   it sits in) and the field at fault.
//!
//! The `mcap` crate's compression dependencies are used directly: `zstd` for
//! zstd chunks, `lz4` (LZ4 frame format) for lz4 chunks, and `crc32fast` for
//! the CRC-32 checks. The crate's `Writer` is used by the tests to produce
//! the lz4, uncompressed and unchunked variants of the fixtures.

use std::fmt;

mod chunk;
mod records;

use chunk::{decompress, scan_chunk_records};
use records::{
    parse_channel, parse_chunk, parse_data_end, parse_footer, parse_header, parse_message,
    parse_schema, rec_name,
};

/// The 8 bytes at the start and at the end of every MCAP file.
pub const MAGIC: [u8; 8] = [0x89, b'M', b'C', b'A', b'P', b'0', b'\r', b'\n'];

/// Record opcodes of the MCAP specification.
pub mod opcode {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const MESSAGE_INDEX: u8 = 0x07;
    pub const CHUNK_INDEX: u8 = 0x08;
    pub const ATTACHMENT: u8 = 0x09;
    pub const ATTACHMENT_INDEX: u8 = 0x0A;
    pub const STATISTICS: u8 = 0x0B;
    pub const METADATA: u8 = 0x0C;
    pub const METADATA_INDEX: u8 = 0x0D;
    pub const SUMMARY_OFFSET: u8 = 0x0E;
    pub const DATA_END: u8 = 0x0F;
}

/// The record name of an opcode, as the MCAP specification spells it.
pub fn opcode_name(op: u8) -> &'static str {
    match op {
        opcode::HEADER => "Header",
        opcode::FOOTER => "Footer",
        opcode::SCHEMA => "Schema",
        opcode::CHANNEL => "Channel",
        opcode::MESSAGE => "Message",
        opcode::CHUNK => "Chunk",
        opcode::MESSAGE_INDEX => "MessageIndex",
        opcode::CHUNK_INDEX => "ChunkIndex",
        opcode::ATTACHMENT => "Attachment",
        opcode::ATTACHMENT_INDEX => "AttachmentIndex",
        opcode::STATISTICS => "Statistics",
        opcode::METADATA => "Metadata",
        opcode::METADATA_INDEX => "MetadataIndex",
        opcode::SUMMARY_OFFSET => "SummaryOffset",
        opcode::DATA_END => "DataEnd",
        0x80..=0xFF => "private",
        _ => "unknown",
    }
}

/// Default cap on a chunk's `uncompressed_size` (256 MiB).
pub const DEFAULT_MAX_CHUNK_SIZE: u64 = 256 << 20;

/// Options of [`scan`].
#[derive(Debug, Clone)]
pub struct ScanOptions {
    /// When the file is truncated (a record runs past the end of the file,
    /// or the Footer or closing magic is missing), stop there and return the
    /// summary with [`ScanSummary::truncated`] set instead of failing.
    pub allow_truncated: bool,
    /// Largest `uncompressed_size` a chunk may declare.
    pub max_chunk_size: u64,
}

impl Default for ScanOptions {
    fn default() -> Self {
        ScanOptions {
            allow_truncated: false,
            max_chunk_size: DEFAULT_MAX_CHUNK_SIZE,
        }
    }
}

/// A container-level error: where it is and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct McapError {
    /// Byte offset in the file of the record (or chunk) at fault.
    pub offset: u64,
    /// What is wrong, naming the record and field.
    pub msg: String,
    /// The file ends early (as opposed to being corrupt).
    pub truncated: bool,
}

impl McapError {
    /// An error about the record at file offset `offset`.
    pub fn new(offset: u64, msg: impl Into<String>) -> Self {
        McapError {
            offset,
            msg: msg.into(),
            truncated: false,
        }
    }

    fn truncated(offset: u64, msg: impl Into<String>) -> Self {
        McapError {
            offset,
            msg: msg.into(),
            truncated: true,
        }
    }
}

impl fmt::Display for McapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.msg)
    }
}

impl std::error::Error for McapError {}

/// Which part of the file a record is in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Section {
    /// Before the DataEnd record.
    Data,
    /// After the DataEnd record (summary section and Footer).
    Summary,
}

/// Header record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header<'a> {
    pub profile: &'a str,
    pub library: &'a str,
}

/// Footer record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Footer {
    pub summary_start: u64,
    pub summary_offset_start: u64,
    pub summary_crc: u32,
}

/// Schema record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Schema<'a> {
    pub id: u16,
    pub name: &'a str,
    pub encoding: &'a str,
    pub data: &'a [u8],
}

/// Channel record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel<'a> {
    pub id: u16,
    pub schema_id: u16,
    pub topic: &'a str,
    pub message_encoding: &'a str,
    pub metadata: Vec<(&'a str, &'a str)>,
}

/// Message record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Message<'a> {
    pub channel_id: u16,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: &'a [u8],
}

/// The header fields of a Chunk record (its records follow as separate items).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChunkInfo<'a> {
    pub message_start_time: u64,
    pub message_end_time: u64,
    pub uncompressed_size: u64,
    pub uncompressed_crc: u32,
    pub compression: &'a str,
    pub compressed_size: u64,
}

/// One record of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Record<'a> {
    Header(Header<'a>),
    Footer(Footer),
    Schema(Schema<'a>),
    Channel(Channel<'a>),
    Message(Message<'a>),
    /// Emitted before the records of the chunk.
    Chunk(ChunkInfo<'a>),
    DataEnd {
        data_section_crc: u32,
    },
    /// Any other record (indexes, statistics, attachments, metadata,
    /// summary offsets, unknown or private opcodes), not parsed.
    Other {
        opcode: u8,
        body: &'a [u8],
    },
}

/// A record with its place in the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Item<'a> {
    /// Byte offset of the record: in the file, or, for a record inside a
    /// chunk, in the chunk's uncompressed records.
    pub offset: u64,
    /// File offset of the enclosing chunk, for records inside a chunk.
    pub chunk: Option<u64>,
    pub section: Section,
    pub record: Record<'a>,
}

impl Item<'_> {
    /// "byte N" or "byte N of the records of the chunk at byte M".
    pub fn place(&self) -> String {
        match self.chunk {
            None => format!("byte {}", self.offset),
            Some(c) => format!(
                "byte {} of the records of the chunk at byte {}",
                self.offset, c
            ),
        }
    }

    /// The file offset that best locates this record (the chunk's offset for
    /// records inside a chunk).
    pub fn file_offset(&self) -> u64 {
        self.chunk.unwrap_or(self.offset)
    }
}

/// What a scan saw.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ScanSummary {
    /// Bytes in the file.
    pub bytes: u64,
    /// Records read, including those inside chunks.
    pub records: u64,
    /// Chunk records read.
    pub chunks: u64,
    /// Message records read.
    pub messages: u64,
    /// Header profile (None when the scan stopped before the Header).
    pub profile: Option<String>,
    /// The Footer, when the scan reached it.
    pub footer: Option<Footer>,
    /// File offset of the DataEnd record, when the scan reached it.
    pub data_end: Option<u64>,
    /// Set (only with [`ScanOptions::allow_truncated`]) when the file is
    /// truncated: everything before the reported point was read.
    pub truncated: Option<McapError>,
}

/// Scans `bytes` (a whole MCAP file) front to back and calls `visit` for every
/// record in file order, the records of each chunk inline after the chunk's
/// [`Record::Chunk`]. `wrap` turns a container error into the visitor's error
/// type; visitor errors stop the scan and are returned unchanged.
pub fn scan_with<E>(
    bytes: &[u8],
    opts: &ScanOptions,
    mut visit: impl FnMut(&Item<'_>) -> Result<(), E>,
    wrap: impl Fn(McapError) -> E,
) -> Result<ScanSummary, E> {
    let mut sum = ScanSummary {
        bytes: bytes.len() as u64,
        ..ScanSummary::default()
    };
    let stop = |sum: &mut ScanSummary, e: McapError| -> Result<(), E> {
        if e.truncated && opts.allow_truncated {
            sum.truncated = Some(e);
            Ok(())
        } else {
            Err(wrap(e))
        }
    };

    match bytes.get(..8) {
        Some(m) if m == MAGIC => {}
        _ if MAGIC.starts_with(bytes) => {
            let e = McapError::truncated(
                0,
                format!(
                    "truncated: the file has only {} bytes, not even the 8-byte MCAP magic",
                    bytes.len()
                ),
            );
            return Err(wrap(e));
        }
        _ => {
            let shown: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
            return Err(wrap(McapError::new(
                0,
                format!(
                    "not an MCAP file: bad magic [{}] (expected 89 4d 43 41 50 30 0d 0a)",
                    shown.join(" ")
                ),
            )));
        }
    }

    let mut scratch: Vec<u8> = Vec::new();
    let mut pos = 8usize;
    let mut section = Section::Data;
    let mut seen_header = false;
    loop {
        let at = pos as u64;
        let left = bytes.len() - pos;
        if left == 0 {
            let e = McapError::truncated(
                at,
                format!(
                    "truncated: the file ends at byte {at} without a Footer record{}",
                    if section == Section::Data {
                        " (no DataEnd record either)"
                    } else {
                        ""
                    }
                ),
            );
            stop(&mut sum, e)?;
            return Ok(sum);
        }
        let Some(head) = bytes
            .get(pos..pos.saturating_add(9))
            .filter(|h| h.len() == 9)
        else {
            let e = McapError::truncated(
                at,
                format!(
                    "truncated: record header at byte {at} needs 9 bytes but the file has only {left} more"
                ),
            );
            stop(&mut sum, e)?;
            return Ok(sum);
        };
        let op = head[0];
        let mut lenb = [0u8; 8];
        lenb.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(lenb);
        let start = pos + 9;
        let left = bytes.len() - start;
        let Some(n) = usize::try_from(len).ok().filter(|&n| n <= left) else {
            let e = McapError::truncated(
                at,
                format!(
                    "{} at byte {at}: length {len} exceeds the {left} bytes left in the file (truncated or corrupt file)",
                    rec_name(op)
                ),
            );
            stop(&mut sum, e)?;
            return Ok(sum);
        };
        let body = &bytes[start..start + n];
        let next = start + n;
        let bad = |m: String| {
            wrap(McapError::new(
                at,
                format!("{} at byte {at}: {m}", rec_name(op)),
            ))
        };

        if !seen_header && op != opcode::HEADER {
            return Err(bad("the first record must be a Header".into()));
        }
        sum.records += 1;
        let record = match op {
            opcode::HEADER => {
                if seen_header {
                    return Err(bad("a second Header record".into()));
                }
                seen_header = true;
                let h = parse_header(body).map_err(bad)?;
                sum.profile = Some(h.profile.to_string());
                Record::Header(h)
            }
            opcode::SCHEMA => Record::Schema(parse_schema(body).map_err(bad)?),
            opcode::CHANNEL => Record::Channel(parse_channel(body).map_err(bad)?),
            opcode::MESSAGE => {
                if section == Section::Summary {
                    return Err(bad("a Message record in the summary section".into()));
                }
                sum.messages += 1;
                Record::Message(parse_message(body).map_err(bad)?)
            }
            opcode::CHUNK => {
                if section == Section::Summary {
                    return Err(bad("a Chunk record in the summary section".into()));
                }
                sum.chunks += 1;
                let ch = parse_chunk(body).map_err(bad)?;
                let info = ch.info;
                if info.uncompressed_size > opts.max_chunk_size {
                    return Err(bad(format!(
                        "uncompressed_size {} exceeds the limit of {} bytes",
                        info.uncompressed_size, opts.max_chunk_size
                    )));
                }
                let data: &[u8] = if info.compression.is_empty() {
                    if ch.records.len() as u64 != info.uncompressed_size {
                        return Err(bad(format!(
                            "uncompressed chunk holds {} record bytes but its uncompressed_size is {}",
                            ch.records.len(),
                            info.uncompressed_size
                        )));
                    }
                    ch.records
                } else {
                    decompress(
                        info.compression,
                        ch.records,
                        info.uncompressed_size,
                        &mut scratch,
                    )
                    .map_err(bad)?;
                    &scratch
                };
                if info.uncompressed_crc != 0 {
                    let crc = crc32fast::hash(data);
                    if crc != info.uncompressed_crc {
                        return Err(bad(format!(
                            "CRC mismatch: uncompressed_crc is 0x{:08x} but the records hash to 0x{crc:08x}",
                            info.uncompressed_crc
                        )));
                    }
                }
                visit(&Item {
                    offset: at,
                    chunk: None,
                    section,
                    record: Record::Chunk(info),
                })?;
                scan_chunk_records(data, at, &mut sum, &mut visit, &wrap)?;
                pos = next;
                continue;
            }
            opcode::DATA_END => {
                if section == Section::Summary {
                    return Err(bad("a second DataEnd record".into()));
                }
                let crc = parse_data_end(body).map_err(bad)?;
                if crc != 0 {
                    let got = crc32fast::hash(&bytes[..pos]);
                    if got != crc {
                        return Err(bad(format!(
                            "data section CRC mismatch: data_section_crc is 0x{crc:08x} but bytes 0..{at} hash to 0x{got:08x}"
                        )));
                    }
                }
                section = Section::Summary;
                sum.data_end = Some(at);
                Record::DataEnd {
                    data_section_crc: crc,
                }
            }
            opcode::FOOTER => {
                let f = parse_footer(body).map_err(bad)?;
                if f.summary_crc != 0 {
                    let from = if f.summary_start == 0 {
                        at
                    } else {
                        f.summary_start
                    };
                    // summary_crc covers the summary section and the Footer up
                    // to (not including) the summary_crc field itself.
                    let to = at + 9 + 16;
                    if from > at || from < 8 {
                        return Err(bad(format!(
                            "summary_start {} does not point into the file before the Footer",
                            f.summary_start
                        )));
                    }
                    let covered = usize::try_from(from)
                        .ok()
                        .zip(usize::try_from(to).ok())
                        .and_then(|(a, b)| bytes.get(a..b))
                        .ok_or_else(|| bad("summary CRC range outside the file".into()))?;
                    let got = crc32fast::hash(covered);
                    if got != f.summary_crc {
                        return Err(bad(format!(
                            "summary CRC mismatch: summary_crc is 0x{:08x} but bytes {from}..{to} hash to 0x{got:08x}",
                            f.summary_crc
                        )));
                    }
                }
                sum.footer = Some(f);
                visit(&Item {
                    offset: at,
                    chunk: None,
                    section,
                    record: Record::Footer(f),
                })?;
                let tail = &bytes[next..];
                if tail.len() < 8 {
                    if MAGIC.starts_with(tail) {
                        let e = McapError::truncated(
                            next as u64,
                            format!(
                                "truncated: the closing magic after the Footer at byte {at} is missing or incomplete ({} of 8 bytes)",
                                tail.len()
                            ),
                        );
                        stop(&mut sum, e)?;
                        return Ok(sum);
                    }
                    return Err(wrap(McapError::new(
                        next as u64,
                        format!("bad closing magic at byte {next}"),
                    )));
                }
                if tail[..8] != MAGIC {
                    return Err(wrap(McapError::new(
                        next as u64,
                        format!("bad closing magic at byte {next}"),
                    )));
                }
                if tail.len() > 8 {
                    return Err(wrap(McapError::new(
                        next as u64 + 8,
                        format!(
                            "{} unexpected bytes after the closing magic at byte {next}",
                            tail.len() - 8
                        ),
                    )));
                }
                return Ok(sum);
            }
            _ => Record::Other { opcode: op, body },
        };
        visit(&Item {
            offset: at,
            chunk: None,
            section,
            record,
        })?;
        pos = next;
    }
}

/// [`scan_with`] with the container's own error type.
pub fn scan(
    bytes: &[u8],
    opts: &ScanOptions,
    visit: impl FnMut(&Item<'_>) -> Result<(), McapError>,
) -> Result<ScanSummary, McapError> {
    scan_with(bytes, opts, visit, |e| e)
}
