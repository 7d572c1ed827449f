//! The discussion, derived from the numbers: the headline ranking, the loss from training to new conditions beside the paper's, what the CPU scale may hide.

use super::stats::{Pooled, paired_se, paper_mean};
use super::words::paper_name;
use super::words::{prose_list, unique};
use crate::experiment::plan::EXPERT;
use std::collections::BTreeMap;
use std::fmt::Write as _;

/// The headline comparison in words: our ranking of EF, RGB and D against the paper's,
/// and which of our differences exceed two standard errors of a benchmark run.
pub(crate) fn discussion(headline: &str, pooled: &BTreeMap<(String, String), Pooled>, paper: &crate::bench::report::PaperTable) -> String {
    let mut s = String::new();
    let paper_overall = |m: &str| paper_mean(paper, headline, m);
    let trio = ["ef", "rgb", "d"];
    let ours: Vec<(&str, f64, f64)> = trio
        .iter()
        .filter_map(|m| pooled.get(&(m.to_string(), headline.to_string())).map(|p| (*m, p.overall().0, p.overall().1)))
        .collect();
    if ours.len() < trio.len() {
        let _ = writeln!(
            s,
            "The headline comparison (EF vs RGB vs D in {headline}) needs all three models benchmarked; {} of 3 so far{}.\n",
            ours.len(),
            if ours.is_empty() {
                String::new()
            } else {
                format!(" ({})", ours.iter().map(|(m, v, _)| format!("{} {v:.1}%", paper_name(m))).collect::<Vec<_>>().join(", "))
            }
        );
    } else {
        let mut ranked = ours.clone();
        ranked.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut pr: Vec<(&str, f64)> = trio.iter().filter_map(|m| paper_overall(m).map(|v| (*m, v))).collect();
        pr.sort_by(|a, b| b.1.total_cmp(&a.1));
        let order = |v: &[&str]| v.iter().map(|m| paper_name(m)).collect::<Vec<_>>().join(" > ");
        let ours_order: Vec<&str> = ranked.iter().map(|x| x.0).collect();
        let paper_order: Vec<&str> = pr.iter().map(|x| x.0).collect();
        let _ = writeln!(
            s,
            "**Headline ({headline}, mean success over the four tasks).** Ours: {} ({}). The paper: {} ({}). The rankings {}.\n",
            order(&ours_order),
            ranked
                .iter()
                .map(|(m, v, e)| format!(
                    "{} {v:.1} ± {e:.1} s.e.{}",
                    paper_name(m),
                    pooled[&(m.to_string(), headline.to_string())]
                        .repeat_std()
                        .map_or(String::new(), |x| format!(", std over repeats {x:.1}"))
                ))
                .collect::<Vec<_>>()
                .join(", "),
            order(&paper_order),
            pr.iter().map(|(m, v)| format!("{} {v:.1}", paper_name(m))).collect::<Vec<_>>().join(", "),
            if ours_order == paper_order { "agree" } else { "disagree" }
        );
        let _ = writeln!(
            s,
            "s.e.: the standard error of the all-task mean from the benchmark's episodes alone, the trained network fixed, with the start/goal pair \
                as the unit, since a pair's weathers, repeats and two navigation tasks are not independent draws (the cluster-robust \
                estimate over the suite's pairs, tasks weighted equally as in the mean). The error of a difference between two models is \
                taken pair by pair, since both drive the same pairs.\n"
        );
        for i in 0..ranked.len() {
            for j in i + 1..ranked.len() {
                let (a, b) = (ranked[i], ranked[j]);
                let d = a.1 - b.1;
                let key = |m: &str| (m.to_string(), headline.to_string());
                let se = paired_se(&pooled[&key(a.0)], &pooled[&key(b.0)]);
                let _ = writeln!(
                    s,
                    "- {} - {} = {d:+.1} points, {} (two standard errors of the difference: {:.1}).",
                    paper_name(a.0),
                    paper_name(b.0),
                    if d > 2.0 * se { "larger than the run-to-run spread of one benchmark run" } else { "within the run-to-run spread" },
                    2.0 * se
                );
            }
        }
        let _ = writeln!(s);
    }
    let mut others = vec![];
    for ((m, c), p) in pooled {
        if c != headline || m == EXPERT || trio.contains(&m.as_str()) {
            continue;
        }
        let (v, e) = p.overall();
        others.push(format!("{} {v:.1} ± {e:.1}{}", paper_name(m), paper_overall(m).map_or(String::new(), |x| format!(" (paper {x:.1})"))));
    }
    if !others.is_empty() {
        let _ = writeln!(s, "Other models in {headline} (mean over tasks ± standard error): {}.\n", others.join(", "));
    }
    let how: Vec<String> = pooled
        .iter()
        .filter(|((m, c), _)| c == headline && m != EXPERT)
        .map(|((m, _), p)| {
            format!(
                "{} covers {:.0}% of its routes on average and stalls (times out under 10% of the route) in {} of {} episodes",
                paper_name(m),
                100.0 * p.completion,
                p.stalled,
                p.episodes
            )
        })
        .collect();
    if !how.is_empty() {
        let _ = writeln!(s, "How the learned drivers fail in {headline}: {}.\n", how.join("; "));
    }
    if let Some(p) = pooled.get(&(EXPERT.to_string(), headline.to_string())) {
        let (v, _) = p.overall();
        let _ = writeln!(
            s,
            "The expert, the reference row, succeeds in {v:.1}% of these {headline} episodes{}.\n",
            if v >= 95.0 { ": the routes and budgets can be driven, so the learned drivers' failures are theirs" } else { "" }
        );
    }
    s
}

/// The paper's second finding, besides the headline ranking: a model that sees depth
/// loses less than RGB alone from the training condition to the headline one (the paper:
/// RGB 91.1 to 63.8, EF 94.8 to 91.7). Each model benchmarked in both, ours beside the
/// paper's. `overall`: (model, condition) -> (success over the four tasks, its
/// standard error); `runs`: (model, condition) -> how its runs were driven
/// (`drive_words`), named where the two conditions' differ.
pub(crate) fn generalisation(
    headline: &str,
    overall: &BTreeMap<(String, String), (f64, f64)>,
    runs: &BTreeMap<(String, String), String>,
    paper: &crate::bench::report::PaperTable,
) -> String {
    let mut s = String::new();
    let conditions = unique(overall.keys().map(|(_, c)| c.as_str()).filter(|c| *c != headline));
    for c in conditions {
        let mut models: Vec<&str> =
            ["ef", "rgb", "d"].into_iter().filter(|m| overall.contains_key(&(m.to_string(), c.to_string()))).collect();
        let others =
            unique(overall.keys().filter(|(m, k)| k == c && m != EXPERT && !models.contains(&m.as_str())).map(|(m, _)| m.as_str()));
        models.extend(others);
        models.retain(|m| overall.contains_key(&(m.to_string(), headline.to_string())));
        if models.is_empty() {
            continue;
        }
        let _ = writeln!(
            s,
            "**From {c} to {headline}** (success over the four tasks, %): how much each model loses in the new town and weather.\n"
        );
        let _ = writeln!(
            s,
            "| model | ours, {c} | ours, {headline} | ours, lost (two s.e.) | paper, {c} | paper, {headline} | paper, lost \
                |\n|---|---|---|---|---|---|---|"
        );
        let mut ours_drop = vec![];
        let mut paper_drop = vec![];
        for m in &models {
            let (a, ea) = overall[&(m.to_string(), c.to_string())];
            let (b, eb) = overall[&(m.to_string(), headline.to_string())];
            ours_drop.push((*m, a - b));
            let (pa, pb) = (paper_mean(paper, c, m), paper_mean(paper, headline, m));
            let fmt = |x: Option<f64>| x.map_or("–".to_string(), |v| format!("{v:.1}"));
            let lost = match (pa, pb) {
                (Some(pa), Some(pb)) => {
                    paper_drop.push((*m, pa - pb));
                    format!("{:.1}", pa - pb)
                }
                _ => "–".into(),
            };
            let _ = writeln!(
                s,
                "| {} | {a:.1} | {b:.1} | {:.1} ({:.1}) | {} | {} | {lost} |",
                paper_name(m),
                a - b,
                2.0 * (ea * ea + eb * eb).sqrt(),
                fmt(pa),
                fmt(pb)
            );
        }
        let _ = writeln!(s);
        let how = |m: &str, k: &str| runs.get(&(m.to_string(), k.to_string())).filter(|w| !w.is_empty());
        let unlike: Vec<String> = models
            .iter()
            .filter_map(|m| match (how(m, c), how(m, headline)) {
                (Some(x), Some(y)) if x != y => Some(format!("{} ({c}: {x}; {headline}: {y})", paper_name(m))),
                _ => None,
            })
            .collect();
        if !unlike.is_empty() {
            let _ = writeln!(
                s,
                "The two columns' runs differ in more than the town and weather for {}: the copies round the network's outputs differently and \
                    libtorch's kernels differ by CPU kind, which the closed loop amplifies, so part of that loss is not the new town's and \
                    weather's.\n",
                prose_list(&unlike)
            );
        }
        fn extremes<'a>(v: &[(&'a str, f64)]) -> (&'a str, &'a str) {
            let most = v.iter().max_by(|x, y| x.1.total_cmp(&y.1)).map_or("", |x| x.0);
            let least = v.iter().min_by(|x, y| x.1.total_cmp(&y.1)).map_or("", |x| x.0);
            (most, least)
        }
        if models.len() > 1 {
            let (om, ol) = extremes(&ours_drop);
            let mut line = format!("Ours: {} loses the most, {} the least", paper_name(om), paper_name(ol));
            if paper_drop.len() == models.len() {
                let (pm, pl) = extremes(&paper_drop);
                let _ = write!(
                    line,
                    "; the paper's: {} the most, {} the least ({})",
                    paper_name(pm),
                    paper_name(pl),
                    if (om, ol) == (pm, pl) { "the same" } else { "not the same" }
                );
            }
            let _ = writeln!(
                s,
                "{line}. A model that already fails in {c} has little left to lose, so a small loss from a low start is no sign that it \
                    generalises.\n"
            );
        }
    }
    s
}
