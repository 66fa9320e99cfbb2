//! Custom task messages: a field read by its path from a message whose
//! layout comes from its own definition, the `ros2msg` text of the bag's
//! Schema record.
//!
//! The text is the message's own fields followed by each message type it
//! uses, each after a line of `=` and a `MSG: pkg/msg/Type` line (the layout
//! rosbag2 and the MCAP ROS 2 writers store). A field line is `type name`
//! (a default value may follow); a line with `=` after the name is a
//! constant and takes no room; `#` starts a comment. Types are the ROS 2
//! primitives, `string` (bounded or not), nested messages (`pkg/Type`,
//! `pkg/msg/Type`, or a bare name in the same package), each optionally an
//! array `[N]`, a sequence `[]` or a bounded sequence `[<=N]`.
//! `builtin_interfaces/msg/Time` and `std_msgs/msg/Header` are known
//! without a definition.
//!
//! Reading walks the fields in order in plain CDR little endian, skipping
//! those before the wanted one with the same checked reader as the built-in
//! types; the field must be an integer, a `bool` or a `string`, and no step
//! of the path may be an array.

use std::collections::{HashMap, HashSet};

use super::cdr::{self, Body};

/// A primitive of the ROS 2 IDL.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Prim {
    Bool,
    /// Size in bytes, signed.
    Int(usize, bool),
    Float(usize),
}

#[derive(Debug, Clone, PartialEq, Eq)]
enum Base {
    Prim(Prim),
    String,
    WString,
    /// A nested message, by full name.
    Msg(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Shape {
    One,
    Array(usize),
    Sequence,
}

#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    base: Base,
    shape: Shape,
}

/// A value read from a custom message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Value {
    Int(i128),
    Text(String),
}

/// A custom message type's definitions and the compiled path to one field.
#[derive(Debug, Clone)]
pub struct FieldReader {
    type_name: String,
    defs: HashMap<String, Vec<Field>>,
    path: Vec<String>,
    /// The field is a string (else an integer or a bool).
    text: bool,
}

/// Canonical `pkg/msg/Type` of a type reference in package `pkg`.
fn full_name(reference: &str, pkg: &str) -> String {
    let parts: Vec<&str> = reference.split('/').collect();
    match parts[..] {
        ["Header"] => "std_msgs/msg/Header".to_string(),
        [t] => format!("{pkg}/msg/{t}"),
        [p, t] => format!("{p}/msg/{t}"),
        _ => reference.to_string(),
    }
}

fn package(full: &str) -> &str {
    full.split('/').next().unwrap_or("")
}

fn prim(name: &str) -> Option<Prim> {
    Some(match name {
        "bool" => Prim::Bool,
        "byte" | "char" | "uint8" => Prim::Int(1, false),
        "int8" => Prim::Int(1, true),
        "int16" => Prim::Int(2, true),
        "uint16" => Prim::Int(2, false),
        "int32" => Prim::Int(4, true),
        "uint32" => Prim::Int(4, false),
        "int64" => Prim::Int(8, true),
        "uint64" => Prim::Int(8, false),
        "float32" => Prim::Float(4),
        "float64" => Prim::Float(8),
        _ => return None,
    })
}

fn parse_field(line: &str, pkg: &str) -> Result<Option<Field>, String> {
    let line = line.split('#').next().unwrap_or("").trim();
    if line.is_empty() {
        return Ok(None);
    }
    let mut words = line.split_whitespace();
    let (Some(ty), Some(name)) = (words.next(), words.next()) else {
        return Err(format!("definition line `{line}` is not `type name`"));
    };
    // A constant: `type NAME=value` or `type NAME = value`.
    if name.contains('=') || words.next().is_some_and(|w| w.starts_with('=')) {
        return Ok(None);
    }
    let (base, shape) = match ty.split_once('[') {
        None => (ty, Shape::One),
        Some((b, rest)) => {
            let inner = rest
                .strip_suffix(']')
                .ok_or_else(|| format!("definition line `{line}`: unclosed `[`"))?;
            let shape =
                if inner.is_empty() || inner.starts_with("<=") {
                    Shape::Sequence
                } else {
                    Shape::Array(inner.parse().map_err(|_| {
                        format!("definition line `{line}`: bad array size `{inner}`")
                    })?)
                };
            (b, shape)
        }
    };
    let base = if let Some(p) = prim(base) {
        Base::Prim(p)
    } else if base == "string" || base.starts_with("string<=") {
        Base::String
    } else if base == "wstring" || base.starts_with("wstring<=") {
        Base::WString
    } else if base == "time" || base == "duration" {
        Base::Msg("builtin_interfaces/msg/Time".to_string())
    } else {
        Base::Msg(full_name(base, pkg))
    };
    Ok(Some(Field {
        name: name.to_string(),
        base,
        shape,
    }))
}

fn builtin(defs: &mut HashMap<String, Vec<Field>>) {
    let f = |name: &str, base: Base| Field {
        name: name.into(),
        base,
        shape: Shape::One,
    };
    defs.entry("builtin_interfaces/msg/Time".into())
        .or_insert_with(|| {
            vec![
                f("sec", Base::Prim(Prim::Int(4, true))),
                f("nanosec", Base::Prim(Prim::Int(4, false))),
            ]
        });
    defs.entry("std_msgs/msg/Header".into()).or_insert_with(|| {
        vec![
            f("stamp", Base::Msg("builtin_interfaces/msg/Time".into())),
            f("frame_id", Base::String),
        ]
    });
}

/// The definitions in a `ros2msg` text: `type_name`'s fields and those of
/// each `MSG:` section, plus the built-in `Time` and `Header`.
fn parse_defs(type_name: &str, text: &str) -> Result<HashMap<String, Vec<Field>>, String> {
    let mut defs: HashMap<String, Vec<Field>> = HashMap::new();
    let mut current = type_name.to_string();
    let mut fields = Vec::new();
    for line in text.lines() {
        let t = line.trim();
        if t.len() >= 3 && t.chars().all(|c| c == '=') {
            defs.insert(std::mem::take(&mut current), std::mem::take(&mut fields));
            continue;
        }
        if let Some(name) = t.strip_prefix("MSG:") {
            current = full_name(name.trim(), package(type_name));
            continue;
        }
        if let Some(f) = parse_field(line, package(&current))? {
            fields.push(f);
        }
    }
    defs.insert(current, fields);
    defs.remove("");
    builtin(&mut defs);
    Ok(defs)
}

/// Fields visited at most when listing a type's readable fields (a
/// definition can nest many types many times).
const MAX_VISITS: usize = 4096;

/// The deepest nesting accepted (definitions are checked for cycles too).
const MAX_DEPTH: usize = 32;

/// The fields a payload's skipping has visited, and the most it may.
struct Work {
    done: u64,
    limit: u64,
}

impl Work {
    /// Visits allowed per payload byte: far above any definition whose
    /// elements take a byte or more (a visit per field per element), far
    /// below the powers that nested arrays of empty elements reach.
    const PER_BYTE: u64 = 1024;
}

impl FieldReader {
    /// Compiles the reader of `path` (dot-separated) in `type_name`, whose
    /// `ros2msg` definition text is `text`.
    pub fn new(type_name: &str, text: &str, path: &str) -> Result<FieldReader, String> {
        let reader = FieldReader {
            type_name: type_name.to_string(),
            defs: parse_defs(type_name, text)?,
            path: path.split('.').map(str::to_string).collect(),
            text: false,
        };
        reader.check_defs(type_name, &mut Vec::new(), &mut HashSet::new())?;
        let text = reader.check_path()?;
        Ok(FieldReader { text, ..reader })
    }

    /// Whether the field is a string (it reads [`Value::Text`]); else an
    /// integer or a bool ([`Value::Int`]).
    pub fn carries_text(&self) -> bool {
        self.text
    }

    /// The fields of `type_name` a reader can take as a task (integers,
    /// bools and strings, not in arrays; those of a `Header` or a `Time`
    /// left out), as (path, type) in definition order, at most `limit`.
    pub fn task_fields(
        type_name: &str,
        text: &str,
        limit: usize,
    ) -> Result<Vec<(String, String)>, String> {
        let reader = FieldReader {
            type_name: type_name.to_string(),
            defs: parse_defs(type_name, text)?,
            path: Vec::new(),
            text: false,
        };
        reader.check_defs(type_name, &mut Vec::new(), &mut HashSet::new())?;
        let mut out = Vec::new();
        let mut budget = MAX_VISITS;
        reader.collect(type_name, "", limit, &mut budget, &mut out)?;
        Ok(out)
    }

    fn collect(
        &self,
        ty: &str,
        prefix: &str,
        limit: usize,
        budget: &mut usize,
        out: &mut Vec<(String, String)>,
    ) -> Result<(), String> {
        for f in self.fields(ty)? {
            if out.len() >= limit || *budget == 0 {
                break;
            }
            *budget -= 1;
            if f.shape != Shape::One {
                continue;
            }
            let path = format!("{prefix}{}", f.name);
            match &f.base {
                Base::Prim(Prim::Bool) => out.push((path, "bool".into())),
                Base::Prim(Prim::Int(size, signed)) => out.push((
                    path,
                    format!("{}int{}", if *signed { "" } else { "u" }, size * 8),
                )),
                Base::String => out.push((path, "string".into())),
                Base::Msg(m)
                    if m != "std_msgs/msg/Header" && m != "builtin_interfaces/msg/Time" =>
                {
                    self.collect(m, &format!("{path}."), limit, budget, out)?;
                }
                _ => {}
            }
        }
        Ok(())
    }

    fn fields(&self, ty: &str) -> Result<&[Field], String> {
        self.defs
            .get(ty)
            .map(Vec::as_slice)
            .ok_or_else(|| format!("the definition of {} lacks the type `{ty}`", self.type_name))
    }

    /// Every type `ty` uses is defined and none contains itself; each type
    /// is checked once (`done`), so shared subtypes cost nothing more.
    fn check_defs(
        &self,
        ty: &str,
        stack: &mut Vec<String>,
        done: &mut HashSet<String>,
    ) -> Result<(), String> {
        if done.contains(ty) {
            return Ok(());
        }
        if stack.iter().any(|s| s == ty) || stack.len() > MAX_DEPTH {
            return Err(format!(
                "the definition of {} nests `{ty}` in itself",
                self.type_name
            ));
        }
        stack.push(ty.to_string());
        for f in self.fields(ty)? {
            if let Base::Msg(m) = &f.base {
                self.check_defs(m, stack, done)?;
            }
        }
        stack.pop();
        done.insert(ty.to_string());
        Ok(())
    }

    /// The path leads to one integer, bool or string: whether a string.
    fn check_path(&self) -> Result<bool, String> {
        let mut ty = self.type_name.clone();
        let mut text = false;
        for (k, step) in self.path.iter().enumerate() {
            let Some(f) = self.fields(&ty)?.iter().find(|f| &f.name == step) else {
                let names: Vec<&str> = self.fields(&ty)?.iter().map(|f| f.name.as_str()).collect();
                return Err(format!(
                    "`{ty}` has no field `{step}` (its fields: {})",
                    names.join(", ")
                ));
            };
            if f.shape != Shape::One {
                return Err(format!(
                    "field `{step}` is an array; a task must be one value"
                ));
            }
            let last = k + 1 == self.path.len();
            match (&f.base, last) {
                (Base::Msg(m), false) => ty = m.clone(),
                (Base::Prim(Prim::Int(..) | Prim::Bool), true) => {}
                (Base::String, true) => text = true,
                (Base::Msg(m), true) => {
                    return Err(format!("field `{step}` is a message (`{m}`), not a value"))
                }
                (_, true) => {
                    return Err(format!("field `{step}` is not an integer, bool or string"))
                }
                (_, false) => return Err(format!("field `{step}` has no fields")),
            }
        }
        Ok(text)
    }

    /// Reads the field from one payload.
    pub fn read(&self, payload: &[u8]) -> Result<Value, String> {
        let mut b = cdr::body(payload, "custom message", 0)?;
        // Fields skipped, against a bound in the payload's size: elements
        // of zero bytes (`uint8[0]`, or messages of only such) consume
        // nothing, and nested arrays of them would otherwise multiply.
        let mut work = Work {
            done: 0,
            limit: (payload.len() as u64 + 1).saturating_mul(Work::PER_BYTE),
        };
        let mut ty = self.type_name.as_str();
        for (k, step) in self.path.iter().enumerate() {
            for f in self.fields(ty)? {
                if &f.name != step {
                    self.skip(&mut b, f, 0, &mut work)?;
                    continue;
                }
                if k + 1 < self.path.len() {
                    if let Base::Msg(m) = &f.base {
                        ty = m.as_str();
                    }
                    break;
                }
                return match &f.base {
                    Base::String => {
                        let s = b.string(step)?;
                        std::str::from_utf8(s)
                            .map(|s| Value::Text(s.to_string()))
                            .map_err(|e| format!("field `{step}` is not valid UTF-8 ({e})"))
                    }
                    Base::Prim(Prim::Bool) => Ok(Value::Int(b.int(1, false, step)?)),
                    Base::Prim(Prim::Int(size, signed)) => {
                        Ok(Value::Int(b.int(*size, *signed, step)?))
                    }
                    _ => Err(format!("field `{step}` is not an integer, bool or string")),
                };
            }
        }
        Err(format!("no field `{}`", self.path.join(".")))
    }

    fn skip(
        &self,
        b: &mut Body<'_>,
        f: &Field,
        depth: usize,
        work: &mut Work,
    ) -> Result<(), String> {
        work.done += 1;
        if work.done > work.limit {
            return Err(format!(
                "skipping field `{}` takes over {} steps for a payload this size: the definition nests arrays of elements of zero bytes",
                f.name, work.limit
            ));
        }
        let n = match f.shape {
            Shape::One => 1,
            Shape::Array(n) => n,
            Shape::Sequence => {
                let n = b.u32(&f.name)? as usize;
                // Every element takes at least one byte (ROS 2 gives an
                // empty message a one-byte member).
                if n > b.left() {
                    return Err(format!(
                        "sequence `{}` declares {n} elements but only {} bytes remain",
                        f.name,
                        b.left()
                    ));
                }
                n
            }
        };
        match &f.base {
            Base::Prim(Prim::Bool) => b.skip(1, n, &f.name),
            Base::Prim(Prim::Int(s, _) | Prim::Float(s)) => {
                let total = s
                    .checked_mul(n)
                    .ok_or_else(|| format!("array `{}` is too large", f.name))?;
                if n == 0 {
                    return Ok(());
                }
                b.skip(*s, total, &f.name)
            }
            Base::String => {
                // Each string takes at least its 4-byte length.
                if n > b.left() {
                    return Err(format!(
                        "array `{}` declares {n} strings but only {} bytes remain",
                        f.name,
                        b.left()
                    ));
                }
                for _ in 0..n {
                    b.string(&f.name)?;
                }
                Ok(())
            }
            Base::WString => Err(format!(
                "field `{}` is a wstring, which this reader cannot skip",
                f.name
            )),
            Base::Msg(m) => {
                if depth > MAX_DEPTH {
                    return Err(format!("field `{}` nests too deep", f.name));
                }
                let inner = self.fields(m)?;
                // A message without fields is one placeholder byte in CDR
                // (ROS 2 gives it a `uint8` member); every other takes at
                // least one byte too, which bounds the work by the payload.
                if inner.is_empty() {
                    return b.skip(1, n, &f.name);
                }
                if n > b.left() {
                    return Err(format!(
                        "array `{}` declares {n} messages but only {} bytes remain",
                        f.name,
                        b.left()
                    ));
                }
                for _ in 0..n {
                    for g in inner {
                        self.skip(b, g, depth + 1, work)?;
                    }
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEF: &str = "\
# The robot's state, as the lab publishes it.
std_msgs/Header header
uint8 IDLE=0
uint8 MONITOR = 1
float64[] history
string[2] labels
Status status
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: lab_msgs/Status
bool busy
int16 task   # the task index
string name
";

    fn payload() -> Vec<u8> {
        let mut v = vec![0u8, 1, 0, 0];
        let pad = |v: &mut Vec<u8>, a: usize| {
            while !(v.len() - 4).is_multiple_of(a) {
                v.push(0)
            }
        };
        let s = |v: &mut Vec<u8>, t: &str| {
            while !(v.len() - 4).is_multiple_of(4) {
                v.push(0)
            }
            v.extend_from_slice(&(t.len() as u32 + 1).to_le_bytes());
            v.extend_from_slice(t.as_bytes());
            v.push(0);
        };
        v.extend_from_slice(&3i32.to_le_bytes());
        v.extend_from_slice(&9u32.to_le_bytes());
        s(&mut v, "map");
        pad(&mut v, 4);
        v.extend_from_slice(&2u32.to_le_bytes());
        pad(&mut v, 8);
        v.extend_from_slice(&1.0f64.to_le_bytes());
        v.extend_from_slice(&2.0f64.to_le_bytes());
        s(&mut v, "a");
        s(&mut v, "bb");
        v.push(1);
        pad(&mut v, 2);
        v.extend_from_slice(&(-2i16).to_le_bytes());
        s(&mut v, "monitor");
        v
    }

    #[test]
    fn a_nested_field_is_read_past_sequences_and_strings() {
        let p = payload();
        let r = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status.task").unwrap();
        assert_eq!(r.read(&p).unwrap(), Value::Int(-2));
        let r = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status.name").unwrap();
        assert_eq!(r.read(&p).unwrap(), Value::Text("monitor".into()));
        let r = FieldReader::new("lab_msgs/msg/RobotState", DEF, "header.stamp.nanosec").unwrap();
        assert_eq!(r.read(&p).unwrap(), Value::Int(9));
        for cut in 0..p.len() {
            let r = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status.name").unwrap();
            assert!(r.read(&p[..cut]).is_err(), "cut {cut}");
        }
    }

    #[test]
    fn task_fields_lists_the_readable_values() {
        let f = FieldReader::task_fields("lab_msgs/msg/RobotState", DEF, 16).unwrap();
        let want = [
            ("status.busy", "bool"),
            ("status.task", "int16"),
            ("status.name", "string"),
        ];
        let got: Vec<(&str, &str)> = f.iter().map(|(p, t)| (p.as_str(), t.as_str())).collect();
        assert_eq!(got, want);
        // Each listed path compiles to a reader.
        for (p, _) in &f {
            FieldReader::new("lab_msgs/msg/RobotState", DEF, p).unwrap();
        }
        assert_eq!(
            FieldReader::task_fields("lab_msgs/msg/RobotState", DEF, 2)
                .unwrap()
                .len(),
            2
        );
    }

    #[test]
    fn an_empty_message_takes_its_placeholder_byte() {
        let def = "std_msgs/Empty flag\nstd_msgs/Empty[3] flags\nuint8 task\n\
                   ================================================================================\n\
                   MSG: std_msgs/Empty\n";
        let r = FieldReader::new("lab_msgs/msg/S", def, "task").unwrap();
        // Encapsulation header, 1 + 3 placeholder bytes, then the task.
        assert_eq!(r.read(&[0, 1, 0, 0, 0, 0, 0, 0, 2]), Ok(Value::Int(2)));
        // A huge array of empty messages is bounded by the payload.
        let huge = "std_msgs/Empty[100000000000] flags\nuint8 task\n\
                    ================================================================================\n\
                    MSG: std_msgs/Empty\n";
        let r = FieldReader::new("lab_msgs/msg/S", huge, "task").unwrap();
        assert!(r.read(&[0, 1, 0, 0, 0, 0, 2]).is_err());
    }

    /// Arrays of elements of zero bytes, nested ten deep (60^10 elements
    /// of a 60-byte payload's prefix): an error at once, not a loop of
    /// years. A plain message is read as before.
    #[test]
    fn nested_arrays_of_empty_elements_are_bounded() {
        let mut def = String::from("Z0[60] z\nuint8 task\n");
        for k in 0..10 {
            let next = if k == 9 {
                "uint8[0] nothing\n".to_string()
            } else {
                format!("Z{}[60] z\n", k + 1)
            };
            def.push_str(&format!("=====\nMSG: p/Z{k}\n{next}"));
        }
        let r = FieldReader::new("p/msg/Top", &def, "task").unwrap();
        let mut bytes = vec![0u8, 1, 0, 0];
        bytes.extend_from_slice(&[7; 60]);
        let e = r.read(&bytes).unwrap_err();
        assert!(e.contains("zero bytes"), "{e}");
        let r = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status.task").unwrap();
        assert_eq!(r.read(&payload()).unwrap(), Value::Int(-2));
    }

    #[test]
    fn deeply_shared_definitions_are_checked_once() {
        // 30 levels of four fields of the next level's type: 4^30 paths,
        // 31 types.
        let mut def = String::from("L0 a\nL0 b\nL0 c\nL0 d\n");
        for k in 0..30 {
            let next = if k == 29 {
                "float64 a\nfloat64 b\nfloat64 c\nfloat64 d\n".to_string()
            } else {
                format!("L{0} a\nL{0} b\nL{0} c\nL{0} d\n", k + 1)
            };
            def.push_str(&format!("=====\nMSG: p/L{k}\n{next}"));
        }
        // Without the memo and the visit budget these would not return.
        assert!(FieldReader::new("p/msg/Top", &def, "a.a").is_err());
        assert_eq!(FieldReader::task_fields("p/msg/Top", &def, 16), Ok(vec![]));
    }

    #[test]
    fn bad_paths_and_definitions_are_named() {
        let e = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status.tsak").unwrap_err();
        assert!(
            e.contains("no field `tsak`") && e.contains("busy, task, name"),
            "{e}"
        );
        let e = FieldReader::new("lab_msgs/msg/RobotState", DEF, "history").unwrap_err();
        assert!(e.contains("is an array"), "{e}");
        let e = FieldReader::new("lab_msgs/msg/RobotState", DEF, "status").unwrap_err();
        assert!(e.contains("is a message"), "{e}");
        let e = FieldReader::new("a/msg/B", "B inner\n", "inner").unwrap_err();
        assert!(e.contains("nests `a/msg/B` in itself"), "{e}");
        let e = FieldReader::new("a/msg/B", "Missing m\nint8 x\n", "x").unwrap_err();
        assert!(e.contains("lacks the type `a/msg/Missing`"), "{e}");
    }
}
