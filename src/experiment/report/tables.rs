//! The report's tables: the paper's scale, the paper's published numbers (`configs/paper`), cells with their errors, success per weather.

use super::words::unique;
use crate::bench::report::TaskResult;
use crate::experiment::plan::{EXPERT, ExperimentError};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// The paper's scale, for the table that says how ours differs.
pub const PAPER_HOURS: f64 = 25.0;

pub const PAPER_ITERS: u64 = 500_000;

pub const PAPER_BATCH: usize = 120;

pub const PAPER_LR: f64 = 2e-4;

pub const PAPER_RUNS: u32 = 5;

pub const PAPER_REPEATS: u32 = 3;

pub const PAPER_VP_EPISODES: usize = 25;

/// Our variant name as the paper's tables write it.
pub fn paper_name(model: &str) -> String {
    match model {
        "rgb" => "RGB".into(),
        "d" => "D".into(),
        "d-fine" => "D (unrounded depth)".into(),
        "ss" => "SS".into(),
        "ef" => "EF".into(),
        "mf" => "MF".into(),
        "lf" => "LF".into(),
        "est-d" => "estD".into(),
        "est-ef" => "estEF".into(),
        EXPERT => "Expert".into(),
        other => other.to_string(),
    }
}

/// A small CSV with a header, as a list of column -> value maps.
pub(crate) fn read_csv(path: &Path) -> Result<Vec<BTreeMap<String, String>>, ExperimentError> {
    let text = std::fs::read_to_string(path).map_err(|e| ExperimentError::Config(format!("{}: {e}", path.display())))?;
    let mut lines = text.lines();
    let head: Vec<String> = lines.next().unwrap_or("").split(',').map(|s| s.trim().to_string()).collect();
    let mut rows = vec![];
    for (i, l) in lines.enumerate() {
        if l.trim().is_empty() {
            continue;
        }
        let v: Vec<&str> = l.split(',').collect();
        if v.len() != head.len() {
            return Err(ExperimentError::Config(format!(
                "{}: line {}: {} fields, the header has {}",
                path.display(),
                i + 2,
                v.len(),
                head.len()
            )));
        }
        rows.push(head.iter().cloned().zip(v.iter().map(|s| s.trim().to_string())).collect());
    }
    Ok(rows)
}

pub(crate) fn cell(x: Option<(f64, f64)>, repeats: usize) -> String {
    match x {
        Some((m, s)) if repeats > 1 => format!("{m:.1} ± {s:.1}"),
        Some((m, _)) => format!("{m:.1}"),
        None => "–".into(),
    }
}

pub(crate) fn km_cell(t: &TaskResult, kind: &str) -> String {
    match t.km_per.get(kind) {
        Some(Some(x)) => format!("{x:.2}"),
        _ => format!("> {:.2}", t.km_driven),
    }
}

/// Success per weather (%, over the tasks and repeats done), a table per condition:
/// a weather that one model fails in shows here and is averaged away in Table III. Rows:
/// (condition, model name, episodes and successes per weather id).
/// A row of `weather_table`: model, condition, and per weather (successes, episodes).
pub(crate) type WeatherRow<'a> = (String, String, &'a BTreeMap<u32, (usize, usize)>);

pub(crate) fn weather_table(rows: &[WeatherRow]) -> String {
    let mut s = String::new();
    if rows.is_empty() {
        return s;
    }
    let _ = writeln!(s, "### Success per weather\n\nOver the four tasks and the repeats done (%, successes of episodes).\n");
    for c in unique(rows.iter().map(|r| r.0.as_str())) {
        let weathers: Vec<u32> = rows
            .iter()
            .filter(|r| r.0 == c)
            .flat_map(|r| r.2.keys().copied())
            .collect::<std::collections::BTreeSet<u32>>()
            .into_iter()
            .collect();
        let name = |w: u32| crate::world::weather::Weather::by_id(w).map_or(format!("weather {w}"), |x| format!("{w} {}", x.name));
        let _ = writeln!(
            s,
            "| {c} | {} |\n|---|{}",
            weathers.iter().map(|&w| name(w)).collect::<Vec<_>>().join(" | "),
            "---|".repeat(weathers.len())
        );
        for (_, model, per) in rows.iter().filter(|r| r.0 == c) {
            let cells: Vec<String> = weathers
                .iter()
                .map(|w| {
                    per.get(w)
                        .filter(|x| x.0 > 0)
                        .map_or("–".into(), |&(n, k)| format!("{:.1} ({k} of {n})", 100.0 * k as f64 / n as f64))
                })
                .collect();
            let _ = writeln!(s, "| {model} | {} |", cells.join(" | "));
        }
        let _ = writeln!(s);
    }
    s
}
