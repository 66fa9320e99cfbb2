//! ROS 2 bags: a single `.mcap` file, or a rosbag2 directory (its
//! `metadata.yaml` and the `.mcap` files it lists, in that order), read
//! front to back with [`super::mcap_read`] one file at a time.
//!
//! The scan keeps, per file, the Schema and Channel records seen so far
//! (ids are per file) and hands every message to a visitor with its
//! channel's topic, schema and encoding.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::mcap_read::{self, Item, McapError, Record, ScanOptions, ScanSummary};
use crate::error::{Error, Result};

/// One file of a bag: read from disk when scanned, or held in memory.
#[derive(Debug, Clone)]
pub struct BagFile {
    pub path: PathBuf,
    pub bytes: Option<Vec<u8>>,
    /// The file is whole-file zstd (rosbag2 `compression_mode: FILE`),
    /// decompressed when scanned, one file at a time.
    pub zstd: bool,
}

/// A bag: its name (the file or directory given) and its files in order.
#[derive(Debug, Clone)]
pub struct Bag {
    pub path: PathBuf,
    pub files: Vec<BagFile>,
}

/// A Schema record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SchemaDef {
    pub name: String,
    pub encoding: String,
    pub data: Vec<u8>,
}

/// A Channel record with its schema resolved.
#[derive(Debug, Clone)]
pub struct ChannelInfo {
    pub id: u16,
    pub topic: String,
    pub message_encoding: String,
    /// `None`: schema id 0 or a schema no earlier record defined.
    pub schema: Option<SchemaDef>,
}

impl ChannelInfo {
    /// The schema name, or "" without a schema.
    pub fn schema_name(&self) -> &str {
        self.schema.as_ref().map_or("", |s| s.name.as_str())
    }
}

/// A message with its place in the bag.
pub struct Msg<'a> {
    /// Index of the file in the bag.
    pub file: usize,
    /// Message number in the bag, in file order (the tie-break of equal
    /// log times).
    pub seq: u64,
    pub log_time: u64,
    pub data: &'a [u8],
    /// Where it is: "file F, byte N ...".
    pub item: &'a Item<'a>,
}

impl Msg<'_> {
    /// "FILE: byte N (log_time T)".
    pub fn place(&self, bag: &Bag) -> String {
        let name = bag.files[self.file]
            .path
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        format!(
            "{name}: Message at {} (log_time {})",
            self.item.place(),
            self.log_time
        )
    }
}

/// What the scan of a bag saw.
#[derive(Debug, Clone, Default)]
pub struct BagSummary {
    pub bytes: u64,
    pub records: u64,
    pub chunks: u64,
    pub messages: u64,
    /// The first truncation met (only with `allow_truncated`): "FILE: why".
    pub truncated: Option<String>,
}

/// Opens a bag: a directory with `metadata.yaml` (rosbag2), the
/// `metadata.yaml` itself, or one MCAP file.
pub fn open_bag(path: &Path) -> Result<Bag> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let (dir, yaml) = if meta.is_dir() {
        (path.to_path_buf(), path.join("metadata.yaml"))
    } else if path.file_name().is_some_and(|n| n == "metadata.yaml") {
        (
            path.parent().map(Path::to_path_buf).unwrap_or_default(),
            path.to_path_buf(),
        )
    } else {
        return Ok(Bag {
            path: path.to_path_buf(),
            files: vec![BagFile {
                path: path.to_path_buf(),
                bytes: None,
                zstd: false,
            }],
        });
    };
    if !yaml.is_file() {
        return Err(Error::log(
            path,
            "a bag directory needs its metadata.yaml (a recording stopped by a crash lacks it: `ros2 bag reindex` writes it), or give the .mcap files themselves",
        ));
    }
    let text = crate::input::read_regular(&yaml, crate::input::MAX_TEXT_BYTES)?;
    let text = String::from_utf8(text).map_err(|e| Error::log(&yaml, format!("not UTF-8: {e}")))?;
    let (files, compressed) = parse_metadata(&text).map_err(|m| Error::log(&yaml, m))?;
    let mut out = Vec::with_capacity(files.len());
    for f in files {
        let p = dir.join(&f);
        out.push(BagFile {
            path: p,
            bytes: None,
            zstd: compressed,
        });
    }
    Ok(Bag {
        path: path.to_path_buf(),
        files: out,
    })
}

/// The files a rosbag2 `metadata.yaml` lists, and whether they are zstd
/// compressed whole (`compression_mode: FILE`).
pub fn parse_metadata(text: &str) -> std::result::Result<(Vec<String>, bool), String> {
    let docs = yaml_rust2::YamlLoader::load_from_str(text).map_err(|e| format!("not YAML: {e}"))?;
    let info = docs
        .first()
        .map(|d| &d["rosbag2_bagfile_information"])
        .filter(|i| !i.is_badvalue())
        .ok_or("no `rosbag2_bagfile_information` key: not a rosbag2 metadata.yaml")?;
    let storage = info["storage_identifier"].as_str().unwrap_or("");
    if storage != "mcap" {
        return Err(format!(
            "`storage_identifier` is \"{storage}\": only MCAP storage is read (convert with `ros2 bag convert` to mcap)"
        ));
    }
    let mode = info["compression_mode"].as_str().unwrap_or("");
    let format = info["compression_format"].as_str().unwrap_or("");
    let compressed = match (mode.to_ascii_uppercase().as_str(), format) {
        ("" | "NONE", _) => false,
        ("FILE", "zstd") => true,
        (m, f) => {
            return Err(format!(
                "`compression_mode` {m} with `compression_format` \"{f}\" is not read (only whole-file zstd)"
            ))
        }
    };
    let files = info["relative_file_paths"]
        .as_vec()
        .ok_or("no `relative_file_paths` list")?;
    let mut out = Vec::with_capacity(files.len());
    for (i, f) in files.iter().enumerate() {
        let name = f
            .as_str()
            .ok_or_else(|| format!("`relative_file_paths[{i}]` is not a file name"))?;
        let p = Path::new(name);
        if name.is_empty()
            || p.is_absolute()
            || p.components()
                .any(|c| !matches!(c, std::path::Component::Normal(_)))
        {
            return Err(format!(
                "`relative_file_paths[{i}]` \"{name}\" must be a path inside the bag directory"
            ));
        }
        if out.iter().any(|n| n == name) {
            return Err(format!(
                "`relative_file_paths[{i}]` \"{name}\" is listed twice (its messages would be read twice)"
            ));
        }
        out.push(name.to_string());
    }
    if out.is_empty() {
        return Err("`relative_file_paths` is empty".into());
    }
    Ok((out, compressed))
}

/// A whole-file zstd stream, at most `limit` bytes once decompressed.
fn decompress_file(raw: &[u8], limit: u64) -> std::result::Result<Vec<u8>, String> {
    use std::io::Read;
    let dec = zstd::stream::read::Decoder::new(raw).map_err(|e| format!("zstd: {e}"))?;
    let mut out = Vec::new();
    dec.take(limit + 1)
        .read_to_end(&mut out)
        .map_err(|e| format!("zstd: {e}"))?;
    if out.len() as u64 > limit {
        return Err(format!("decompresses to more than {limit} bytes"));
    }
    Ok(out)
}

/// An error of the scan: the container's (a bad file) or the visitor's.
pub enum ScanError {
    Container(String),
    Visitor(Error),
}

/// Scans every file of the bag in order and calls `visit` for each message
/// with its channel.
pub fn scan_bag(
    bag: &Bag,
    allow_truncated: bool,
    mut visit: impl FnMut(&ChannelInfo, &Msg<'_>) -> Result<()>,
) -> Result<BagSummary> {
    let mut out = BagSummary::default();
    let mut seq = 0u64;
    for (fi, f) in bag.files.iter().enumerate() {
        let owned;
        let raw: &[u8] = match &f.bytes {
            Some(b) => b,
            None => {
                owned = crate::input::read_regular(&f.path, crate::input::MAX_LOG_BYTES)?;
                &owned
            }
        };
        let unpacked;
        let bytes: &[u8] = if f.zstd {
            unpacked = decompress_file(raw, crate::input::MAX_LOG_BYTES)
                .map_err(|m| Error::log(&f.path, m))?;
            &unpacked
        } else {
            raw
        };
        let opts = ScanOptions {
            allow_truncated,
            ..ScanOptions::default()
        };
        let mut schemas: HashMap<u16, SchemaDef> = HashMap::new();
        let mut chans: HashMap<u16, ChannelInfo> = HashMap::new();
        let sum: std::result::Result<ScanSummary, ScanError> = mcap_read::scan_with(
            bytes,
            &opts,
            |item| {
                match &item.record {
                Record::Schema(s) => {
                    if s.id == 0 {
                        return Err(ScanError::Container(format!(
                            "Schema record at {}: schema id 0 is reserved",
                            item.place()
                        )));
                    }
                    let def = SchemaDef {
                        name: s.name.to_string(),
                        encoding: s.encoding.to_string(),
                        data: s.data.to_vec(),
                    };
                    match schemas.get(&s.id) {
                        Some(old) if *old != def => Err(ScanError::Container(format!(
                            "Schema record at {}: schema id {} redefined (was `{}`, now `{}`)",
                            item.place(),
                            s.id,
                            old.name,
                            def.name
                        ))),
                        Some(_) => Ok(()),
                        None => {
                            schemas.insert(s.id, def);
                            Ok(())
                        }
                    }
                }
                Record::Channel(c) => {
                    let info = ChannelInfo {
                        id: c.id,
                        topic: c.topic.to_string(),
                        message_encoding: c.message_encoding.to_string(),
                        schema: schemas.get(&c.schema_id).cloned(),
                    };
                    match chans.get(&c.id) {
                        Some(old)
                            if old.topic != info.topic
                                || old.message_encoding != info.message_encoding
                                || old.schema != info.schema =>
                        {
                            Err(ScanError::Container(format!(
                                "Channel record at {}: channel id {} redefined (was topic {}, now topic {})",
                                item.place(),
                                c.id,
                                old.topic,
                                info.topic
                            )))
                        }
                        Some(_) => Ok(()),
                        None => {
                            chans.insert(c.id, info);
                            Ok(())
                        }
                    }
                }
                Record::Header(h) if h.profile == "ros1" => Err(ScanError::Container(
                    "Header profile is \"ros1\": a ROS 1 bag; this reader decodes ROS 2 (CDR) messages only: convert it first (e.g. `rosbags-convert`)".into(),
                )),
                Record::Message(m) => {
                    let s = seq;
                    seq += 1;
                    let Some(ch) = chans.get(&m.channel_id) else {
                        return Err(ScanError::Container(format!(
                            "Message at {} (log_time {}) refers to channel id {}, which no earlier Channel record defines",
                            item.place(),
                            m.log_time,
                            m.channel_id
                        )));
                    };
                    let msg = Msg {
                        file: fi,
                        seq: s,
                        log_time: m.log_time,
                        data: m.data,
                        item,
                    };
                    visit(ch, &msg).map_err(ScanError::Visitor)
                }
                _ => Ok(()),
            }
            },
            |e: McapError| ScanError::Container(e.msg),
        );
        let sum = match sum {
            Ok(s) => s,
            Err(ScanError::Container(m)) => return Err(Error::log(&f.path, m)),
            Err(ScanError::Visitor(e)) => return Err(e),
        };
        if sum.profile.is_none() && sum.truncated.is_none() {
            return Err(Error::log(&f.path, "no Header record"));
        }
        out.bytes += sum.bytes;
        out.records += sum.records;
        out.chunks += sum.chunks;
        out.messages += sum.messages;
        if let Some(t) = &sum.truncated {
            // The readable prefix ends here: a later file's messages would
            // leave a gap of unknown changes between the two.
            out.truncated = Some(format!("{}: {}", f.path.display(), t.msg));
            break;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_lists_the_files_in_order() {
        let text = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n    - run_0.mcap\n    - run_1.mcap\n  compression_format: \"\"\n  compression_mode: \"\"\n";
        assert_eq!(
            parse_metadata(text).unwrap(),
            (
                vec!["run_0.mcap".to_string(), "run_1.mcap".to_string()],
                false
            )
        );
        let e = parse_metadata(&text.replace("mcap\n  rel", "sqlite3\n  rel")).unwrap_err();
        assert!(e.contains("sqlite3"), "{e}");
        let e = parse_metadata(&text.replace("run_1.mcap", "../elsewhere.mcap")).unwrap_err();
        assert!(e.contains("inside the bag directory"), "{e}");
        let e = parse_metadata(&text.replace("run_1.mcap", "run_0.mcap")).unwrap_err();
        assert!(e.contains("listed twice"), "{e}");
        let e = parse_metadata(&text.replace("mode: \"\"", "mode: MESSAGE")).unwrap_err();
        assert!(e.contains("MESSAGE"), "{e}");
        assert!(parse_metadata("a: [").is_err());
        assert!(parse_metadata("other: 1")
            .unwrap_err()
            .contains("rosbag2_bagfile_information"));
    }
}
