//! Exact comparison of two tables (`ensemble check --exact`): columns, row
//! counts, types and values, timing columns aside.

use super::read_parquet;
use super::schema::trials;
use crate::error::{Error, Result};
use polars::prelude::*;
use std::path::Path;

/// The differences between the tables at `bp` (baseline) and `cp`
/// (candidate), named `t` in the messages; empty when identical. Columns
/// whose names start with `wall_s` (timings) are left out; the columns both
/// have are compared whatever else differs.
///
/// # Errors
/// An unreadable table.
pub fn table_diffs(t: &str, bp: &Path, cp: &Path) -> Result<Vec<String>> {
    let mut diffs = Vec::new();
    let strip = |df: DataFrame| -> Result<DataFrame> {
        let keep: Vec<PlSmallStr> = df
            .get_column_names()
            .into_iter()
            .filter(|n| !n.starts_with(trials::WALL_S))
            .cloned()
            .collect();
        df.select(keep).map_err(|e| Error::table(t, e))
    };
    let b = strip(read_parquet(bp)?)?;
    let c = strip(read_parquet(cp)?)?;
    let (bn, cn) = (b.get_column_names(), c.get_column_names());
    if bn != cn {
        let only = |a: &[&PlSmallStr], o: &[&PlSmallStr]| -> Vec<String> {
            a.iter()
                .filter(|n| !o.contains(n))
                .map(|n| n.to_string())
                .collect()
        };
        let (ob, oc) = (only(&bn, &cn), only(&cn, &bn));
        diffs.push(if ob.is_empty() && oc.is_empty() {
            format!("{t}: the columns come in another order")
        } else {
            format!(
                "{t}: columns only in the baseline: [{}]; only in the candidate: [{}]",
                ob.join(", "),
                oc.join(", ")
            )
        });
    }
    if b.height() != c.height() {
        diffs.push(format!("{t}: {} rows against {}", b.height(), c.height()));
        return Ok(diffs);
    }
    // The columns both have are compared whatever else differs.
    for name in bn.iter().filter(|n| cn.contains(n)) {
        let x = b.column(name).map_err(|e| Error::table(t, e))?;
        let y = c.column(name).map_err(|e| Error::table(t, e))?;
        // Compare types first: polars cannot compare two Enum columns of
        // different categories (axis values in another order, say). Then
        // the values, as text when both are categories.
        let (x, y) = if x.dtype() != y.dtype() {
            // A category list that only grew at its end (a stop reason added
            // by a later version) is the same type for the values it held.
            if !appended_categories(x.dtype(), y.dtype()) {
                diffs.push(format!(
                    "{t}: column {name} has type {} against {}",
                    type_text(x.dtype()),
                    type_text(y.dtype())
                ));
            }
            let categories =
                |d: &DataType| matches!(d, DataType::Enum(..) | DataType::Categorical(..));
            if !(categories(x.dtype()) && categories(y.dtype())) {
                continue;
            }
            let text = |col: &Column| col.cast(&DataType::String).map_err(|e| Error::table(t, e));
            (text(x)?, text(y)?)
        } else {
            (x.clone(), y.clone())
        };
        if !x
            .as_materialized_series()
            .equals_missing(y.as_materialized_series())
        {
            let first = (0..b.height()).find(|&q| x.get(q).ok() != y.get(q).ok());
            diffs.push(match first {
                Some(q) => format!(
                    "{t}: column {name} differs first at row {q}: {:?} against {:?}",
                    x.get(q).ok(),
                    y.get(q).ok()
                ),
                None => format!("{t}: column {name} differs"),
            });
        }
    }
    Ok(diffs)
}

/// A column type for a message; an Enum with its categories in order.
/// Whether two Enum types list the same categories, one list followed by
/// more at its end.
fn appended_categories(a: &DataType, b: &DataType) -> bool {
    let names = |d: &DataType| -> Option<Vec<String>> {
        match d {
            DataType::Enum(cats, _) => Some(
                cats.categories()
                    .values_iter()
                    .map(|s| s.to_string())
                    .collect(),
            ),
            _ => None,
        }
    };
    match (names(a), names(b)) {
        (Some(x), Some(y)) => {
            let (short, long) = if x.len() <= y.len() { (x, y) } else { (y, x) };
            long.starts_with(&short)
        }
        _ => false,
    }
}

fn type_text(dt: &DataType) -> String {
    match dt {
        DataType::Enum(cats, _) => {
            let names: Vec<String> = cats
                .categories()
                .values_iter()
                .map(|s| format!("{s:?}"))
                .collect();
            format!("Enum[{}]", names.join(", "))
        }
        other => other.to_string(),
    }
}
