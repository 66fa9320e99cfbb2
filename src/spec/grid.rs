//! Grid expansion: `[grid]` axes (lists or ranges) and `[[zip]]` groups whose
//! keys move together, expanded as a cartesian product: the `[grid]` axes in
//! the order of the TOML table (unquoted dotted keys are grouped under their
//! first segment, as TOML nests them), then the `[[zip]]` groups in order; the
//! first axis varies slowest. Each cell is a list of (dotted key, value)
//! assignments; its canonical key (sorted assignments) feeds the seeds.

use crate::error::{Error, Result};

/// Most cells a sweep may have (documented in sweeps/README.md). The count is
/// computed from the axis headers (list lengths, range counts) before any
/// range is expanded.
pub const MAX_CELLS: u64 = 1_000_000;

/// One axis of the product: one or more keys that move together.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// Dotted keys.
    pub keys: Vec<String>,
    /// `values[v][q]` is the value of `keys[q]` at position v.
    pub values: Vec<Vec<toml::Value>>,
}

/// The grid of a spec.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Grid {
    /// Axes in order.
    pub axes: Vec<Axis>,
}

/// One cell: its assignments, in axis order.
#[derive(Debug, Clone, PartialEq)]
pub struct CellPoint {
    /// (dotted key, value).
    pub assignments: Vec<(String, toml::Value)>,
}

impl CellPoint {
    /// The canonical parameter key: assignments sorted by key, `k=v` joined by `;`.
    pub fn canonical_key(&self) -> String {
        let mut a: Vec<String> = self
            .assignments
            .iter()
            .map(|(k, v)| format!("{k}={}", canonical_value(v)))
            .collect();
        a.sort();
        a.join(";")
    }
}

/// A string in double quotes with `"` and `\\` escaped by a backslash, `\n`,
/// `\r`, `\t` and `\0` by their escapes and every other control character as
/// `\u{hex}`; everything else as it is. This is the project's own encoding
/// (it feeds the seeds). It equals what `{:?}` printed when seeds were first
/// defined for every string without combining marks or non-printing
/// characters other than the control characters (which `{:?}` also escapes
/// as `\u{hex}`, from Unicode tables that change between Rust versions): the
/// seeds of such values differ from those of earlier versions.
fn canonical_string(s: &str) -> String {
    use std::fmt::Write as _;
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            '\0' => out.push_str("\\0"),
            c if c.is_control() => {
                let _ = write!(out, "\\u{{{:x}}}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// A stable text form of a TOML value (inline, keys sorted).
pub fn canonical_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => canonical_string(s),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => {
            if f.fract() == 0.0 && f.is_finite() {
                format!("{f:.1}")
            } else {
                format!("{f}")
            }
        }
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => d.to_string(),
        toml::Value::Array(a) => format!(
            "[{}]",
            a.iter().map(canonical_value).collect::<Vec<_>>().join(",")
        ),
        toml::Value::Table(t) => {
            let mut kv: Vec<String> = t
                .iter()
                .map(|(k, v)| format!("{k}={}", canonical_value(v)))
                .collect();
            kv.sort();
            format!("{{{}}}", kv.join(","))
        }
    }
}

fn is_range(t: &toml::Table) -> bool {
    ["linspace", "logspace", "values", "round"]
        .iter()
        .any(|k| t.contains_key(*k))
}

/// Keys that apply to the whole sweep and cannot vary between cells.
const SWEEP_KEYS: [&str; 6] = ["name", "description", "engine", "replicates", "seed", "lna"];

fn num(v: &toml::Value, topic: &str) -> Result<f64> {
    match v {
        toml::Value::Integer(i) => Ok(*i as f64),
        toml::Value::Float(f) => Ok(*f),
        _ => Err(Error::invalid(topic, "range bounds must be numbers")),
    }
}

fn expand_range(t: &toml::Table, topic: &str) -> Result<Vec<toml::Value>> {
    for k in t.keys() {
        if !matches!(k.as_str(), "linspace" | "logspace" | "values" | "round") {
            return Err(Error::invalid(
                format!("{topic}.{k}"),
                "unknown key in a range; use linspace = [a, b, n], logspace = [a, b, n], values = [...], round = true",
            ));
        }
    }
    let kinds = ["linspace", "logspace", "values"]
        .iter()
        .filter(|k| t.contains_key(**k))
        .count();
    if kinds != 1 {
        return Err(Error::invalid(
            topic,
            "a range table needs exactly one of linspace = [a, b, n], logspace = [a, b, n], values = [...]",
        ));
    }
    if t.contains_key("values") && t.contains_key("round") {
        return Err(Error::invalid(
            format!("{topic}.round"),
            "round applies to linspace and logspace only",
        ));
    }
    let round = match t.get("round") {
        None => false,
        Some(toml::Value::Boolean(b)) => *b,
        Some(_) => {
            return Err(Error::invalid(
                format!("{topic}.round"),
                "must be true or false",
            ))
        }
    };
    let (kind, spec) = if let Some(v) = t.get("linspace") {
        ("linspace", v)
    } else if let Some(v) = t.get("logspace") {
        ("logspace", v)
    } else {
        let vals = match t.get("values") {
            Some(toml::Value::Array(a)) => a.clone(),
            _ => return Err(Error::invalid(format!("{topic}.values"), "must be a list")),
        };
        return Ok(vals);
    };
    let arr = match spec {
        toml::Value::Array(a) if a.len() == 3 => a,
        _ => {
            return Err(Error::invalid(
                format!("{topic}.{kind}"),
                "must be [start, stop, count]",
            ))
        }
    };
    let a = num(&arr[0], topic)?;
    let b = num(&arr[1], topic)?;
    let n = match &arr[2] {
        toml::Value::Integer(n) if *n >= 1 => *n as usize,
        _ => {
            return Err(Error::invalid(
                format!("{topic}.{kind}"),
                "count must be an integer >= 1",
            ))
        }
    };
    if kind == "logspace" && (a <= 0.0 || b <= 0.0) {
        return Err(Error::invalid(
            format!("{topic}.logspace"),
            "bounds must be positive",
        ));
    }
    let mut out = Vec::with_capacity(n);
    for q in 0..n {
        let f = if n == 1 {
            0.0
        } else {
            q as f64 / (n - 1) as f64
        };
        let x = if kind == "linspace" {
            a + (b - a) * f
        } else {
            // Strip the last-bit noise of exp/ln (10^0 must be 1, not 1.0000000000000004).
            let x = (a.ln() + (b.ln() - a.ln()) * f).exp();
            format!("{x:.13e}").parse().unwrap_or(x)
        };
        // Clean the end points of rounding noise.
        let x = if q == 0 {
            a
        } else if q + 1 == n {
            b
        } else {
            x
        };
        if round && !(x.round().abs() < 9.2e18) {
            return Err(Error::invalid(
                format!("{topic}.{kind}"),
                format!("with round = true the value {x} is not an integer TOML can hold"),
            ));
        }
        out.push(if round {
            toml::Value::Integer(x.round() as i64)
        } else {
            toml::Value::Float(x)
        });
    }
    Ok(out)
}

/// The axes of a `[grid]` or `[[zip]]` table: every entry that is not a
/// nested table of dotted keys (a list, a range table, or a wrong value),
/// with its dotted key, in the order of the table.
fn axes_of<'t>(prefix: &str, t: &'t toml::Table, out: &mut Vec<(String, &'t toml::Value)>) {
    for (k, v) in t {
        let key = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match v {
            // An empty table holds no axis: it is one, and refused as such
            // (it was dropped without a word).
            toml::Value::Table(inner) if !is_range(inner) && !inner.is_empty() => {
                axes_of(&key, inner, out)
            }
            _ => out.push((key, v)),
        }
    }
}

/// The number of values of each axis in `t` (dotted key, count), read from
/// list lengths and range headers without expanding anything. Malformed
/// entries count 1: [`flatten`] reports them.
fn header_counts(t: &toml::Table, out: &mut Vec<(String, u64)>) {
    let mut axes = Vec::new();
    axes_of("", t, &mut axes);
    for (key, v) in axes {
        let n = match v {
            toml::Value::Array(a) => a.len() as u64,
            toml::Value::Table(inner) => ["linspace", "logspace"]
                .iter()
                .find_map(|kind| match inner.get(*kind) {
                    Some(toml::Value::Array(a)) if a.len() == 3 => match a[2] {
                        toml::Value::Integer(n) if n >= 1 => Some(n as u64),
                        _ => Some(1),
                    },
                    Some(_) => Some(1),
                    None => None,
                })
                .or_else(|| match inner.get("values") {
                    Some(toml::Value::Array(a)) => Some(a.len() as u64),
                    _ => None,
                })
                .unwrap_or(1),
            _ => 1,
        };
        out.push((key, n));
    }
}

/// Refuse a grid of more than [`MAX_CELLS`] cells from its headers alone.
fn check_size(table: &toml::Table) -> Result<()> {
    let mut lens: Vec<(String, u64)> = Vec::new();
    if let Some(toml::Value::Table(g)) = table.get("grid") {
        let mut flat = Vec::new();
        header_counts(g, &mut flat);
        lens.extend(flat.into_iter().map(|(k, n)| (format!("grid.{k}"), n)));
    }
    if let Some(toml::Value::Array(z)) = table.get("zip") {
        for (q, group) in z.iter().enumerate() {
            if let toml::Value::Table(group) = group {
                let mut flat = Vec::new();
                header_counts(group, &mut flat);
                // Zipped axes move together: the group has as many values
                // as each of its keys, so every key's count is checked
                // (the first's alone let a longer one be expanded).
                if let Some((k0, n0)) = flat.first() {
                    if let Some((k, n)) = flat.iter().find(|(_, n)| n != n0) {
                        return Err(Error::invalid(
                            format!("zip[{q}].{k}"),
                            format!("has {n} values but {k0} has {n0}; zipped axes move together"),
                        ));
                    }
                }
                if let Some((k, n)) = flat.into_iter().next() {
                    lens.push((format!("zip[{q}].{k}"), n));
                }
            }
        }
    }
    // An empty axis makes the product 0, which would let any other axis
    // through to be expanded.
    if let Some((k, _)) = lens.iter().find(|(_, n)| *n == 0) {
        return Err(Error::invalid(
            k.clone(),
            "empty list: an axis needs at least one value",
        ));
    }
    let product = lens.iter().try_fold(1u64, |acc, (_, n)| {
        acc.checked_mul(*n).filter(|&p| p <= MAX_CELLS)
    });
    if product.is_none() {
        let shown: Vec<String> = lens.iter().map(|(k, n)| format!("{k}: {n}")).collect();
        return Err(Error::invalid(
            "grid",
            format!(
                "more than {MAX_CELLS} cells, the limit ({}); split the sweep or use fewer values",
                shown.join(" x ")
            ),
        ));
    }
    Ok(())
}

/// Flatten nested tables into (dotted key, list of values).
fn flatten(t: &toml::Table, out: &mut Vec<(String, Vec<toml::Value>)>, topic: &str) -> Result<()> {
    let mut axes = Vec::new();
    axes_of("", t, &mut axes);
    for (key, v) in axes {
        let vals = match v {
            toml::Value::Array(a) => a.clone(),
            toml::Value::Table(inner) => expand_range(inner, &format!("{topic}.{key}"))?,
            _ => {
                return Err(Error::invalid(
                    format!("{topic}.{key}"),
                    "a grid axis must be a list of values or a range table (linspace, logspace, values)",
                ))
            }
        };
        out.push((key, vals));
    }
    Ok(())
}

impl Grid {
    /// Read `[grid]` and `[[zip]]` from a spec table.
    ///
    /// # Errors
    /// An empty axis, zip lists of different lengths, a key on two axes.
    pub fn from_table(table: &toml::Table) -> Result<Grid> {
        check_size(table)?;
        let mut axes = Vec::new();
        if let Some(g) = table.get("grid") {
            let g = g
                .as_table()
                .ok_or_else(|| Error::invalid("grid", "must be a table of dotted keys"))?;
            let mut flat = Vec::new();
            flatten(g, &mut flat, "grid")?;
            for (k, vals) in flat {
                if vals.is_empty() {
                    return Err(Error::invalid(
                        format!("grid.{k}"),
                        "empty list: an axis needs at least one value",
                    ));
                }
                axes.push(Axis {
                    keys: vec![k],
                    values: vals.into_iter().map(|v| vec![v]).collect(),
                });
            }
        }
        if let Some(z) = table.get("zip") {
            let z = z
                .as_array()
                .ok_or_else(|| Error::invalid("zip", "must be an array of tables ([[zip]])"))?;
            for (q, group) in z.iter().enumerate() {
                let topic = format!("zip[{q}]");
                let group = group
                    .as_table()
                    .ok_or_else(|| Error::invalid(&topic, "must be a table"))?;
                let mut flat = Vec::new();
                flatten(group, &mut flat, &topic)?;
                if flat.is_empty() {
                    return Err(Error::invalid(&topic, "empty zip group"));
                }
                let len = flat[0].1.len();
                if len == 0 {
                    return Err(Error::invalid(
                        format!("{topic}.{}", flat[0].0),
                        "empty list",
                    ));
                }
                for (k, v) in &flat {
                    if v.len() != len {
                        return Err(Error::invalid(
                            format!("{topic}.{k}"),
                            format!(
                                "has {} values but {} has {len}; zipped axes move together",
                                v.len(),
                                flat[0].0
                            ),
                        ));
                    }
                }
                let keys: Vec<String> = flat.iter().map(|(k, _)| k.clone()).collect();
                let values = (0..len)
                    .map(|p| flat.iter().map(|(_, v)| v[p].clone()).collect())
                    .collect();
                axes.push(Axis { keys, values });
            }
        }
        // An axis whose key holds another's (`init` and `init.N`): each
        // cell would set the inner key twice, and one value would win
        // silently while the other labels the cell.
        let all: Vec<&String> = axes.iter().flat_map(|a| a.keys.iter()).collect();
        for outer in &all {
            if let Some(inner) = all.iter().find(|k| {
                k.strip_prefix(outer.as_str())
                    .is_some_and(|r| r.starts_with('.'))
            }) {
                return Err(Error::invalid(
                    format!("grid.{outer}"),
                    format!(
                        "holds the key of another axis, `{inner}`: each cell would set it twice; make `{inner}` part of the `{outer}` values or drop one axis"
                    ),
                ));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for a in &axes {
            for k in &a.keys {
                if !seen.insert(k.clone()) {
                    return Err(Error::invalid(
                        format!("grid.{k}"),
                        "the key is on two axes",
                    ));
                }
                let root = k.split('.').next().unwrap_or_default();
                if SWEEP_KEYS.contains(&root) || root == "grid" || root == "zip" {
                    return Err(Error::invalid(
                        format!("grid.{k}"),
                        "applies to the whole sweep and cannot be a grid axis (run one sweep per value)",
                    ));
                }
            }
            let mut texts = std::collections::HashSet::with_capacity(a.values.len());
            for v in &a.values {
                let t = v.iter().map(canonical_value).collect::<Vec<_>>().join(",");
                if !texts.insert(t) {
                    let t = v.iter().map(canonical_value).collect::<Vec<_>>().join(",");
                    return Err(Error::invalid(
                        format!("grid.{}", a.keys.join("+")),
                        format!("the value {t} appears twice: two cells would be identical"),
                    ));
                }
            }
        }
        Ok(Grid { axes })
    }

    /// All dotted keys, in column order.
    pub fn keys(&self) -> Vec<String> {
        self.axes
            .iter()
            .flat_map(|a| a.keys.iter().cloned())
            .collect()
    }

    /// Number of cells (at most [`MAX_CELLS`], checked when the grid was read).
    pub fn n_cells(&self) -> usize {
        self.axes
            .iter()
            .try_fold(1usize, |acc, a| acc.checked_mul(a.values.len()))
            .expect("grid size checked against MAX_CELLS when read")
    }

    /// The cell with index `id` (first axis slowest).
    pub fn cell(&self, id: usize) -> CellPoint {
        let mut rem = id;
        let mut idx = vec![0; self.axes.len()];
        for (q, a) in self.axes.iter().enumerate().rev() {
            idx[q] = rem % a.values.len();
            rem /= a.values.len();
        }
        let mut assignments = Vec::new();
        for (a, &p) in self.axes.iter().zip(&idx) {
            for (k, v) in a.keys.iter().zip(&a.values[p]) {
                assignments.push((k.clone(), v.clone()));
            }
        }
        CellPoint { assignments }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(text: &str) -> Result<Grid> {
        Grid::from_table(&text.parse::<toml::Table>().unwrap())
    }

    #[test]
    fn product_and_zip() {
        let g = grid(
            r#"
            [grid]
            "control.gains.10" = [1.0, 2.0]
            init.N = [10, 20, 30]
            [[zip]]
            "a.x" = [1, 2]
            "a.y" = ["p", "q"]
            "#,
        )
        .unwrap();
        assert_eq!(g.keys(), vec!["control.gains.10", "init.N", "a.x", "a.y"]);
        assert_eq!(g.n_cells(), 12);
        let c = g.cell(0);
        assert_eq!(
            c.canonical_key(),
            "a.x=1;a.y=\"p\";control.gains.10=1.0;init.N=10"
        );
        let c = g.cell(11);
        assert_eq!(c.assignments[0].1, toml::Value::Float(2.0));
        assert_eq!(c.assignments[1].1, toml::Value::Integer(30));
        assert_eq!(c.assignments[3].1, toml::Value::String("q".into()));
        // Every cell distinct.
        let keys: std::collections::BTreeSet<String> =
            (0..12).map(|i| g.cell(i).canonical_key()).collect();
        assert_eq!(keys.len(), 12);
    }

    #[test]
    fn ranges() {
        let g = grid(
            "[grid]\nx = { linspace = [0, 1, 5] }\ny = { logspace = [1, 100, 3], round = true }",
        )
        .unwrap();
        assert_eq!(g.axes[0].values.len(), 5);
        assert_eq!(g.axes[0].values[4][0], toml::Value::Float(1.0));
        assert_eq!(g.axes[1].values[1][0], toml::Value::Integer(10));
    }

    #[test]
    fn bad_grids() {
        assert!(grid("[grid]\nx = []")
            .unwrap_err()
            .to_string()
            .contains("grid.x"));
        assert!(grid("[[zip]]\na = [1,2]\nb = [1]")
            .unwrap_err()
            .to_string()
            .contains("zip[0].b"));
        assert!(grid("[grid]\nx = 3")
            .unwrap_err()
            .to_string()
            .contains("grid.x"));
        // An axis holding another's key, in either order, on the grid or in a
        // zip (the cells ran one value and were labelled with the other).
        for text in [
            "[grid]\n\"init.N\" = [100, 200]\n\"init\" = [{ N = 50 }, { N = 60 }]",
            "[grid]\n\"init\" = [{ N = 50 }, { N = 60 }]\n\"init.N\" = [100, 200]",
            "[grid]\n\"init.N\" = [100, 200]\n[[zip]]\ninit = [{ N = 50 }, { N = 60 }]\nseedx = [1, 2]",
            "[[zip]]\ncontrol = [{ gains = { \"10\" = 1.0 } }]\n\"control.gains.10\" = [2.0]",
        ] {
            let e = grid(text).unwrap_err().to_string();
            assert!(e.contains("holds the key of another axis"), "{text}: {e}");
        }
        // Sibling keys with a common stem are separate axes.
        grid("[grid]\n\"init.N\" = [1, 2]\n\"init.Nx\" = [1, 2]").unwrap();
    }

    #[test]
    fn huge_grids_are_refused_from_their_headers() {
        let t0 = std::time::Instant::now();
        for text in [
            "[grid]\nx = { linspace = [0, 1, 1000000000] }",
            "[grid]\nx = { linspace = [0, 1, 9223372036854775807] }",
            "[grid]\nx = { logspace = [1, 2, 1001] }\ny = { linspace = [0, 1, 1000] }",
        ] {
            let e = grid(text).unwrap_err().to_string();
            assert!(e.contains("more than 1000000 cells"), "{e}");
        }
        // 64 axes of 2 values wrap a u64 product.
        let axes: String = (0..64).map(|q| format!("a{q} = [1, 2]\n")).collect();
        let e = grid(&format!("[grid]\n{axes}")).unwrap_err().to_string();
        assert!(
            e.contains("more than 1000000 cells") && e.contains("a63: 2"),
            "{e}"
        );
        assert!(
            t0.elapsed().as_secs_f64() < 5.0,
            "refused without expanding"
        );
    }

    #[test]
    fn duplicates_in_a_long_axis_are_found_by_hash() {
        let vals: Vec<String> = (0..100_000).map(|i| i.to_string()).collect();
        let g = grid(&format!("[grid]\nx = [{}]", vals.join(","))).unwrap();
        assert_eq!(g.n_cells(), 100_000);
        let e = grid(&format!("[grid]\nx = [{}, 5]", vals.join(",")))
            .unwrap_err()
            .to_string();
        assert!(e.contains("the value 5 appears twice"), "{e}");
    }

    #[test]
    fn canonical_keys_are_pinned() {
        // These texts feed the seeds of every sweep: they must never change.
        let point = CellPoint {
            assignments: vec![
                (
                    "b".into(),
                    toml::Value::String("tab\there \"q\" back\\slash\nnl é".into()),
                ),
                ("a".into(), toml::Value::Float(2.0)),
                ("c".into(), toml::Value::Float(0.1)),
                ("d".into(), toml::Value::Integer(-3)),
                (
                    "e".into(),
                    toml::Value::Array(vec![toml::Value::Boolean(true), toml::Value::Float(1e-7)]),
                ),
                ("f".into(), toml::Value::String("\u{1b}[0m\r\0".into())),
            ],
        };
        assert_eq!(
            point.canonical_key(),
            r#"a=2.0;b="tab\there \"q\" back\\slash\nnl é";c=0.1;d=-3;e=[true,0.0000001];f="\u{1b}[0m\r\0""#
        );
        // The same as the `{:?}` form the seeds were defined with.
        for s in [
            "plain",
            "tab\t",
            "q\"uote",
            "back\\",
            "\u{1b}x",
            "\0",
            "é ü 中",
        ] {
            assert_eq!(canonical_string(s), format!("{s:?}"), "{s}");
        }
    }

    #[test]
    fn no_grid_is_one_cell() {
        let g = grid("").unwrap();
        assert_eq!(g.n_cells(), 1);
        assert_eq!(g.cell(0).canonical_key(), "");
    }
}
