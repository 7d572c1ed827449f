//! The report's tables: the paper's scale, the paper's published numbers (`configs/paper`), cells with their errors, success per weather.

use super::stats::{Pooled, paper_mean};
use super::words::paper_name;
use super::words::unique;
use crate::bench::report::TaskResult;
use crate::experiment::plan::{ExperimentConfig, ExperimentError, Plan, best_of, best_run};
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

/// Table II: V_P per training run at its selected checkpoint, beside the paper's five
/// runs. `done` tells whether a stage is finished.
pub(crate) fn table_ii(
    md: &mut String,
    cfg: &ExperimentConfig,
    out: &Path,
    paper_vp: &[BTreeMap<String, String>],
    done: &dyn Fn(&str) -> bool,
) {
    let _ = writeln!(md, "## Table II: validation V_P (%) per training run\n");
    let _ = writeln!(
        md,
        "V_P = 0.25 V_w + 0.25 V_t + 0.50 V_wt at the selected checkpoint (`best.json`). The paper's five runs are from \
            `configs/paper/validation_vp.csv`.\n"
    );
    let runs = cfg.train.runs;
    let _ = writeln!(
        md,
        "| model | {} | selected | paper runs 1-5 | paper best |\n|---|{}---|---|---|",
        (0..runs).map(|r| format!("ours run {r}")).collect::<Vec<_>>().join(" | "),
        "---|".repeat(runs as usize)
    );
    for m in &cfg.train.models {
        let pn = paper_name(m);
        let mut ours = vec![];
        for r in 0..runs {
            ours.push(match (best_of(out, m, r), done(&format!("train/{m}/run{r}"))) {
                (Some(b), true) => format!("{:.1} (iter {})", b.vp, b.iteration),
                (Some(b), false) => format!("{:.1} (iter {}, training)", b.vp, b.iteration),
                (None, _) => "–".into(),
            });
        }
        let (sel, _) = best_run(out, m, runs);
        let pv: Vec<f64> = paper_vp.iter().filter_map(|r| r.get(&pn)?.parse().ok()).collect();
        let _ = writeln!(
            md,
            "| {pn} | {} | run {sel} | {} | {} |",
            ours.join(" | "),
            if pv.is_empty() { "–".into() } else { pv.iter().map(|v| format!("{v:.0}")).collect::<Vec<_>>().join(", ") },
            pv.iter().cloned().fold(None, |a: Option<f64>, v| Some(a.map_or(v, |a| a.max(v)))).map_or("–".into(), |v| format!("{v:.0}"))
        );
    }
    let _ = writeln!(md);
}

/// Table V: estimated against active depth, success over all four tasks per condition.
pub(crate) fn table_v(
    md: &mut String,
    plan: &Plan,
    conditions: &[String],
    pooled_all: &BTreeMap<(String, String), Pooled>,
    paper: &crate::bench::report::PaperTable,
) {
    let _ = writeln!(md, "## Table V: estimated depth, success rate (%) over all four tasks\n");
    let depth_eval: Option<serde_json::Value> =
        plan.depth_dir().and_then(|d| std::fs::read_to_string(d.join("depth-eval.json")).ok()).and_then(|t| serde_json::from_str(&t).ok());
    if let Some(e) = &depth_eval {
        let _ = writeln!(
            md,
            "The depth estimator on the held-out Town 1 episodes: abs-rel {:.3}, RMSE {:.2} m, delta < 1.25 {:.3} (`depth/depth-eval.json`).\n",
            e["overall"]["abs_rel"].as_f64().unwrap_or(f64::NAN),
            e["overall"]["rmse"].as_f64().unwrap_or(f64::NAN),
            e["overall"]["delta1"].as_f64().unwrap_or(f64::NAN)
        );
    }
    let t5 = ["d", "est-d", "ef", "est-ef"];
    let _ = writeln!(
        md,
        "| condition | {} |\n|---|{}",
        t5.iter().map(|m| paper_name(m)).collect::<Vec<_>>().join(" | "),
        "---|".repeat(t5.len())
    );
    for c in conditions {
        let cells: Vec<String> = t5
            .iter()
            .map(|m| {
                let ours = pooled_all.get(&(m.to_string(), c.clone())).map_or("–".into(), |p| format!("{:.1}", p.overall().0));
                match paper_mean(paper, c, m) {
                    Some(v) => format!("{ours} (paper {v:.1})"),
                    None => ours,
                }
            })
            .collect();
        let _ = writeln!(md, "| {c} | {} |", cells.join(" | "));
    }
    let _ = writeln!(md);
}
