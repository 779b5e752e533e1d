//! Pairing the points of two tracker files by name.
//!
//! Points are matched by their target name (the part after the last `::` of a
//! SpatialAnalyzer name), because the two files usually come from different
//! collections. A name in one file only is an error that lists every such name.
//! This module owns pairing; it does not fit anything.

use std::collections::BTreeMap;

use crate::CalibError;
use crate::tracker::TrackerPoint;

/// One matched name: its occurrences in each file, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Matched<'a> {
    /// The target name.
    pub name: String,
    /// Occurrences in the first file.
    pub first: Vec<&'a TrackerPoint>,
    /// Occurrences in the second file.
    pub second: Vec<&'a TrackerPoint>,
}

/// Groups both files by target name, in the first file's order; every name must
/// appear in both. With `unique`, a name repeated within a file is an error.
pub fn match_by_name<'a>(
    first_file: &str,
    first: &'a [TrackerPoint],
    second_file: &str,
    second: &'a [TrackerPoint],
    unique: bool,
) -> Result<Vec<Matched<'a>>, CalibError> {
    if unique {
        require_unique_targets(first_file, first)?;
        require_unique_targets(second_file, second)?;
    }
    let mut order: Vec<&str> = Vec::new();
    let mut a: BTreeMap<&str, Vec<&TrackerPoint>> = BTreeMap::new();
    for p in first {
        let entry = a.entry(p.target.as_str()).or_default();
        if entry.is_empty() {
            order.push(p.target.as_str());
        }
        entry.push(p);
    }
    let mut b: BTreeMap<&str, Vec<&TrackerPoint>> = BTreeMap::new();
    for p in second {
        b.entry(p.target.as_str()).or_default().push(p);
    }
    let only_in_first: Vec<String> = order
        .iter()
        .filter(|n| !b.contains_key(*n))
        .map(|n| n.to_string())
        .collect();
    let mut only_in_second: Vec<String> = Vec::new();
    for p in second {
        if !a.contains_key(p.target.as_str()) && !only_in_second.contains(&p.target) {
            only_in_second.push(p.target.clone());
        }
    }
    if !only_in_first.is_empty() || !only_in_second.is_empty() {
        return Err(CalibError::Unmatched {
            first: first_file.into(),
            only_in_first,
            second: second_file.into(),
            only_in_second,
        });
    }
    let mut out = Vec::with_capacity(order.len());
    for name in order {
        let (Some(f), Some(s)) = (a.remove(name), b.remove(name)) else {
            continue;
        };
        if f.len() != s.len() {
            return Err(CalibError::RepeatMismatch {
                first: first_file.into(),
                second: second_file.into(),
                name: name.into(),
                count_first: f.len(),
                count_second: s.len(),
            });
        }
        out.push(Matched {
            name: name.into(),
            first: f,
            second: s,
        });
    }
    Ok(out)
}

fn require_unique_targets(file: &str, points: &[TrackerPoint]) -> Result<(), CalibError> {
    let mut seen: BTreeMap<&str, usize> = BTreeMap::new();
    for p in points {
        if let Some(first_line) = seen.insert(p.target.as_str(), p.line) {
            return Err(CalibError::Tracker(
                crate::tracker::TrackerError::Duplicate {
                    file: file.into(),
                    name: p.target.clone(),
                    first_line,
                    line: p.line,
                },
            ));
        }
    }
    Ok(())
}
