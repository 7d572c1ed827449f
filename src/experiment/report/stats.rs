//! Statistics of pooled benchmark runs: success per model and condition over the repeats done, and standard errors that take the pair, not the episode, as the unit.

use super::words::paper_name;
use crate::bench::report::{TaskResult, task_result};
use crate::bench::runner::{EpisodeRecord, read_records};
use crate::bench::suite::Task;
use crate::experiment::plan::{ExperimentError, Plan, Stage, State, Work, stage_err, state};
use std::collections::BTreeMap;

/// One model's benchmark in one condition, pooled over the repeats that are done.
pub(crate) struct Pooled {
    pub(crate) repeats: Vec<u32>,
    pub(crate) tasks: Vec<TaskResult>,
    /// Mean over tasks of the success rate, per repeat.
    pub(crate) per_repeat_mean: Vec<f64>,
    pub(crate) episodes: usize,
    /// Episodes that timed out with under 10% of the route covered (a stalled driver).
    pub(crate) stalled: usize,
    /// Mean share of the route covered, over all episodes.
    pub(crate) completion: f64,
    /// Per weather id: episodes and successes, over all tasks and repeats.
    pub(crate) per_weather: BTreeMap<u32, (usize, usize)>,
    /// Standard error (%) of the all-task mean, with the start/goal pair as the unit
    /// (`clustered_se`).
    pub(crate) se: f64,
    /// Episodes that repeat another of the same task and pair bit for bit (`alike`).
    pub(crate) alike: usize,
    /// Each start/goal pair's term of the all-task mean (`pair_terms`), for the error of a
    /// difference between two models driven on the same pairs (`paired_se`).
    pub(crate) terms: BTreeMap<(Task, usize), f64>,
}

impl Pooled {
    pub(crate) fn task(&self, t: Task) -> Option<&TaskResult> {
        self.tasks.iter().find(|x| x.task == t)
    }

    /// Success over all tasks (%, the mean of the per-task rates, each pooled over the
    /// repeats) and the standard error of that mean (`clustered_se`).
    pub(crate) fn overall(&self) -> (f64, f64) {
        let n = self.tasks.len().max(1) as f64;
        (self.tasks.iter().map(|t| t.success_rate).sum::<f64>() / n, self.se)
    }

    /// The sample standard deviation over repeats of the all-task mean (None with one).
    pub(crate) fn repeat_std(&self) -> Option<f64> {
        let v = &self.per_repeat_mean;
        (v.len() > 1).then(|| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        })
    }
}

/// `restart`: the runs with the released agent's restart rule (`avoid_stopping`) instead
/// of the protocol's plain ones. A repeat counts once every stage of it is done (with
/// `stage_per_task`, one per task), so an all-task mean never stands on some tasks.
/// `only`: just these repeats (an ablation's, to set beside it the same episodes).
pub(crate) fn pooled(
    model: &str,
    condition: &str,
    restart: bool,
    only: Option<&[u32]>,
    plan: &Plan,
) -> Result<Option<Pooled>, ExperimentError> {
    let mut per_repeat: BTreeMap<u32, Vec<&Stage>> = BTreeMap::new();
    for s in &plan.stages {
        if let Work::Bench { model: m, condition: c, repeat, avoid_stopping, .. } = &s.work
            && m == model
            && c == condition
            && *avoid_stopping == restart
            && only.is_none_or(|o| o.contains(repeat))
        {
            per_repeat.entry(*repeat).or_default().push(s);
        }
    }
    let mut recs: Vec<EpisodeRecord> = vec![];
    let mut repeats = vec![];
    for (repeat, stages) in per_repeat {
        let mut all_done = true;
        for s in &stages {
            all_done &= matches!(state(s)?, State::Done(_));
        }
        if !all_done {
            continue;
        }
        for s in stages {
            recs.extend(read_records(&s.dir.join("episodes.jsonl")).map_err(|e| stage_err(&s.name, e))?);
        }
        repeats.push(repeat);
    }
    if recs.is_empty() {
        return Ok(None);
    }
    let mut tasks = vec![];
    for t in Task::ALL {
        let mine: Vec<&EpisodeRecord> = recs.iter().filter(|r| r.id.task == t).collect();
        if !mine.is_empty() {
            tasks.push(task_result(condition, t, &mine));
        }
    }
    let per_repeat_mean = repeats
        .iter()
        .map(|&r| {
            let rates: Vec<f64> = Task::ALL
                .iter()
                .filter_map(|&t| {
                    let x: Vec<&EpisodeRecord> = recs.iter().filter(|e| e.id.task == t && e.id.repeat == r).collect();
                    (!x.is_empty()).then(|| 100.0 * x.iter().filter(|e| e.success).count() as f64 / x.len() as f64)
                })
                .collect();
            rates.iter().sum::<f64>() / rates.len().max(1) as f64
        })
        .collect();
    let stalled = recs.iter().filter(|r| r.ending == "timeout" && r.completion < 0.1).count();
    let completion = recs.iter().map(|r| r.completion).sum::<f64>() / recs.len() as f64;
    let mut per_weather: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
    for r in &recs {
        let w = per_weather.entry(r.id.weather).or_default();
        w.0 += 1;
        w.1 += usize::from(r.success);
    }
    Ok(Some(Pooled {
        repeats,
        tasks,
        per_repeat_mean,
        episodes: recs.len(),
        stalled,
        completion,
        per_weather,
        se: 100.0 * clustered_se(&recs),
        alike: alike(&recs),
        terms: pair_terms(&recs),
    }))
}

/// Standard error (a fraction) of the mean over tasks of the per-task success rates,
/// with the start/goal pair as the sampling unit. A pair's episodes are not independent
/// draws: its weathers and repeats share the route, the two navigation tasks share the
/// pairs, and a driver whose input does not show the weather (depth, segmentation)
/// drives a pair bit for bit alike in every weather when nothing else moves. So the
/// per-episode binomial error would be too small for such a driver, and, since it
/// ignores that the tasks are strata with very different rates, too large for the
/// mean of a driver that succeeds on one task and fails on the others. This is the
/// cluster-robust (sandwich) estimate over pairs, with the C / (C - 1) correction;
/// with under two pairs, the per-task binomial one.
pub(crate) fn clustered_se(recs: &[EpisodeRecord]) -> f64 {
    let per_task = task_counts(recs);
    let clusters = pair_terms(recs);
    if clusters.len() < 2 {
        let tasks = per_task.len().max(1) as f64;
        return per_task.values().map(|&(n, k)| (k as f64 / n as f64) * (1.0 - k as f64 / n as f64) / n as f64).sum::<f64>().sqrt() / tasks;
    }
    sandwich(clusters.values().copied())
}

/// Per task: episodes and successes.
pub(crate) fn task_counts(recs: &[EpisodeRecord]) -> BTreeMap<Task, (usize, usize)> {
    let mut per_task: BTreeMap<Task, (usize, usize)> = BTreeMap::new();
    for r in recs {
        let t = per_task.entry(r.id.task).or_default();
        t.0 += 1;
        t.1 += usize::from(r.success);
    }
    per_task
}

/// Each start/goal pair's share of the all-task mean's deviation (a fraction): the
/// episode's success less its task's rate, over the tasks times the task's episodes,
/// summed over the pair's episodes (the two navigation tasks share a pair).
pub(crate) fn pair_terms(recs: &[EpisodeRecord]) -> BTreeMap<(Task, usize), f64> {
    let per_task = task_counts(recs);
    let tasks = per_task.len().max(1) as f64;
    let mut clusters: BTreeMap<(Task, usize), f64> = BTreeMap::new();
    for r in recs {
        let (n, k) = per_task[&r.id.task];
        *clusters.entry((r.id.task.pair_task(), r.id.pair)).or_default() +=
            (f64::from(u8::from(r.success)) - k as f64 / n as f64) / (tasks * n as f64);
    }
    clusters
}

/// The cluster-robust standard error from the clusters' terms, with C / (C - 1).
pub(crate) fn sandwich(terms: impl Iterator<Item = f64>) -> f64 {
    let (c, ss) = terms.fold((0.0, 0.0), |(c, ss), x| (c + 1.0, ss + x * x));
    if c < 2.0 { 0.0 } else { (c / (c - 1.0) * ss).sqrt() }
}

/// Standard error (%) of the difference of two models' all-task means, pair by pair:
/// both drive the same pairs, so what a pair makes hard for one it may make hard for
/// the other, and the difference's error is the spread over pairs of the difference of
/// their terms (the same estimate as `clustered_se`, on the difference). Models whose
/// tasks or pairs differ (nothing to pair): the unpaired error of independent runs.
pub(crate) fn paired_se(a: &Pooled, b: &Pooled) -> f64 {
    let same_tasks = a.tasks.iter().map(|t| t.task).eq(b.tasks.iter().map(|t| t.task));
    match difference_se(&a.terms, &b.terms) {
        Some(se) if same_tasks => 100.0 * se,
        _ => a.se.hypot(b.se),
    }
}

/// The cluster-robust error (a fraction) of a difference from two models' `pair_terms`;
/// None unless they hold the same two or more pairs.
pub(crate) fn difference_se(a: &BTreeMap<(Task, usize), f64>, b: &BTreeMap<(Task, usize), f64>) -> Option<f64> {
    (a.len() >= 2 && a.keys().eq(b.keys())).then(|| sandwich(a.values().zip(b.values()).map(|(x, y)| x - y)))
}

/// How many episodes repeat another of the same task and pair bit for bit (the same
/// ending, frames, km, route covered and events), in another weather or repeat: the
/// same drive, not another draw.
pub(crate) fn alike(recs: &[EpisodeRecord]) -> usize {
    let distinct: std::collections::BTreeSet<_> = recs
        .iter()
        .map(|r| (r.id.task, r.id.pair, r.ending.as_str(), r.frames, r.km.to_bits(), r.completion.to_bits(), r.events))
        .collect();
    recs.len() - distinct.len()
}

/// The paper's success rate of `model` in `condition`, the mean over the four tasks
/// (None unless the paper has all four).
pub(crate) fn paper_mean(paper: &crate::bench::report::PaperTable, condition: &str, model: &str) -> Option<f64> {
    let v: Vec<f64> = Task::ALL
        .iter()
        .filter_map(|t| paper.get(&(condition.to_string(), t.name().to_string(), paper_name(model))).map(|x| x.0))
        .collect();
    (v.len() == Task::ALL.len()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}
