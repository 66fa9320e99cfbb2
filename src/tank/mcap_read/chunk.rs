//! Chunks: decompression bounded by the claimed size, and the walk over one
//! chunk's records (lengths against the rest of the chunk, the records a
//! chunk may not hold); the caller checks the chunk's size and CRC first.

use super::records::{parse_channel, parse_message, parse_schema, rec_name};
use super::{opcode, Item, McapError, Record, ScanSummary, Section};
use std::io::Read;

/// Reads `reader` into `out` (cleared first), producing at most `limit`
/// bytes; returns whether more output was available past the limit.
pub(super) fn read_bounded(
    mut reader: impl Read,
    out: &mut Vec<u8>,
    limit: u64,
) -> std::io::Result<bool> {
    let n = (&mut reader)
        .take(limit.saturating_add(1))
        .read_to_end(out)?;
    Ok(n as u64 > limit)
}

/// Decompresses a chunk's records into `out`, never producing more than
/// `expected + 1` bytes and never reserving more than is produced (beyond a
/// first reservation bounded by the compressed size).
pub(super) fn decompress(
    compression: &str,
    src: &[u8],
    expected: u64,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    out.clear();
    let guess = (src.len() as u64)
        .saturating_mul(8)
        .saturating_add(4096)
        .min(expected);
    out.reserve(usize::try_from(guess).unwrap_or(0));
    let mut over = false;
    match compression {
        "zstd" => {
            let dec = zstd::stream::read::Decoder::with_buffer(src)
                .map_err(|e| format!("zstd decoder: {e}"))?;
            over = read_bounded(dec, out, expected).map_err(|e| format!("zstd: {e}"))?;
        }
        "lz4" => {
            // A chunk may hold several LZ4 frames back to back.
            let mut rest = src;
            while !rest.is_empty() && !over {
                let produced = out.len() as u64;
                let room = expected.saturating_sub(produced);
                let mut dec = lz4::Decoder::new(rest).map_err(|e| format!("lz4 decoder: {e}"))?;
                let mut part = Vec::new();
                over = read_bounded(&mut dec, &mut part, room).map_err(|e| format!("lz4: {e}"))?;
                out.extend_from_slice(&part);
                // An incomplete frame shows as a size mismatch below.
                let (left, _) = dec.finish();
                if left.len() >= rest.len() {
                    break;
                }
                rest = left;
            }
        }
        other => return Err(format!("unsupported chunk compression `{other}`")),
    }
    if over {
        return Err(format!(
            "decompresses to more than its uncompressed_size of {expected} bytes"
        ));
    }
    if out.len() as u64 != expected {
        return Err(format!(
            "decompresses to {} bytes but its uncompressed_size is {expected}",
            out.len()
        ));
    }
    Ok(())
}

/// Walks the records of one chunk's uncompressed data.
pub(super) fn scan_chunk_records<E>(
    data: &[u8],
    chunk_at: u64,
    sum: &mut ScanSummary,
    visit: &mut impl FnMut(&Item<'_>) -> Result<(), E>,
    wrap: &impl Fn(McapError) -> E,
) -> Result<(), E> {
    let mut pos = 0usize;
    while pos < data.len() {
        let at = pos as u64;
        let here = |m: String| {
            wrap(McapError::new(
                chunk_at,
                format!("chunk at byte {chunk_at}: record at byte {at} of its records: {m}"),
            ))
        };
        let head = data
            .get(pos..pos.saturating_add(9))
            .filter(|h| h.len() == 9)
            .ok_or_else(|| {
                here(format!(
                    "record header needs 9 bytes but only {} remain in the chunk",
                    data.len() - pos
                ))
            })?;
        let op = head[0];
        let mut lenb = [0u8; 8];
        lenb.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(lenb);
        let start = pos + 9;
        let left = data.len() - start;
        let n = usize::try_from(len)
            .ok()
            .filter(|&n| n <= left)
            .ok_or_else(|| {
                here(format!(
                    "{}: length {len} exceeds the {left} bytes left in the chunk",
                    rec_name(op)
                ))
            })?;
        let body = &data[start..start + n];
        let bad = |m: String| here(format!("{}: {m}", rec_name(op)));
        let record = match op {
            opcode::SCHEMA => Record::Schema(parse_schema(body).map_err(bad)?),
            opcode::CHANNEL => Record::Channel(parse_channel(body).map_err(bad)?),
            opcode::MESSAGE => {
                sum.messages += 1;
                Record::Message(parse_message(body).map_err(bad)?)
            }
            opcode::HEADER | opcode::FOOTER | opcode::CHUNK | opcode::DATA_END => {
                return Err(bad("this record may not appear inside a chunk".into()));
            }
            _ => Record::Other { opcode: op, body },
        };
        sum.records += 1;
        visit(&Item {
            offset: at,
            chunk: Some(chunk_at),
            section: Section::Data,
            record,
        })?;
        pos = start + n;
    }
    Ok(())
}
