//! The experiment's report: a folder of small files (committed) that a reviewer can
//! check number by number: `README.md` with the setup, the stage list, our Tables
//! II-V next to the paper's, and a discussion derived from the numbers; the
//! `results.json` and `stage.json` of every run and stage it quotes; training logs;
//! plots. It is rewritten from the experiment folder after every command, so it always
//! shows what exists, and marks what has not been run yet.

use super::plan::{EXPERT, ExperimentConfig, ExperimentError, Plan, Stage, State, Work, best_run, kind, stage_err, state};
use crate::bench::report::{TaskResult, task_result};
use crate::bench::runner::{EpisodeRecord, read_records};
use crate::bench::suite::{Suite, Task};
use crate::chart::{self, Colour, PALETTE};
use crate::learn::net::{RESTART_BELOW, RESTART_PREDICTED, RESTART_TARGET, SPEED_NORM};
use crate::store::write_atomic;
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

/// One model's benchmark in one condition, pooled over the repeats that are done.
struct Pooled {
    repeats: Vec<u32>,
    tasks: Vec<TaskResult>,
    /// Mean over tasks of the success rate, per repeat.
    per_repeat_mean: Vec<f64>,
    episodes: usize,
    /// Episodes that timed out with under 10% of the route covered (a stalled driver).
    stalled: usize,
    /// Mean share of the route covered, over all episodes.
    completion: f64,
    /// Per weather id: episodes and successes, over all tasks and repeats.
    per_weather: BTreeMap<u32, (usize, usize)>,
    /// Standard error (%) of the all-task mean, with the start/goal pair as the unit
    /// (`clustered_se`).
    se: f64,
    /// Episodes that repeat another of the same task and pair bit for bit (`alike`).
    alike: usize,
    /// Each start/goal pair's term of the all-task mean (`pair_terms`), for the error of a
    /// difference between two models driven on the same pairs (`paired_se`).
    terms: BTreeMap<(Task, usize), f64>,
}

impl Pooled {
    fn task(&self, t: Task) -> Option<&TaskResult> {
        self.tasks.iter().find(|x| x.task == t)
    }

    /// Success over all tasks (%, the mean of the per-task rates, each pooled over the
    /// repeats) and the standard error of that mean (`clustered_se`).
    fn overall(&self) -> (f64, f64) {
        let n = self.tasks.len().max(1) as f64;
        (self.tasks.iter().map(|t| t.success_rate).sum::<f64>() / n, self.se)
    }

    /// The sample standard deviation over repeats of the all-task mean (None with one).
    fn repeat_std(&self) -> Option<f64> {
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
fn pooled(model: &str, condition: &str, restart: bool, only: Option<&[u32]>, plan: &Plan) -> Result<Option<Pooled>, ExperimentError> {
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
fn clustered_se(recs: &[EpisodeRecord]) -> f64 {
    let per_task = task_counts(recs);
    let clusters = pair_terms(recs);
    if clusters.len() < 2 {
        let tasks = per_task.len().max(1) as f64;
        return per_task.values().map(|&(n, k)| (k as f64 / n as f64) * (1.0 - k as f64 / n as f64) / n as f64).sum::<f64>().sqrt() / tasks;
    }
    sandwich(clusters.values().copied())
}

/// Per task: episodes and successes.
fn task_counts(recs: &[EpisodeRecord]) -> BTreeMap<Task, (usize, usize)> {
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
fn pair_terms(recs: &[EpisodeRecord]) -> BTreeMap<(Task, usize), f64> {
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
fn sandwich(terms: impl Iterator<Item = f64>) -> f64 {
    let (c, ss) = terms.fold((0.0, 0.0), |(c, ss), x| (c + 1.0, ss + x * x));
    if c < 2.0 { 0.0 } else { (c / (c - 1.0) * ss).sqrt() }
}

/// Standard error (%) of the difference of two models' all-task means, pair by pair:
/// both drive the same pairs, so what a pair makes hard for one it may make hard for
/// the other, and the difference's error is the spread over pairs of the difference of
/// their terms (the same estimate as `clustered_se`, on the difference). Models whose
/// tasks or pairs differ (nothing to pair): the unpaired error of independent runs.
fn paired_se(a: &Pooled, b: &Pooled) -> f64 {
    let same_tasks = a.tasks.iter().map(|t| t.task).eq(b.tasks.iter().map(|t| t.task));
    match difference_se(&a.terms, &b.terms) {
        Some(se) if same_tasks => 100.0 * se,
        _ => a.se.hypot(b.se),
    }
}

/// The cluster-robust error (a fraction) of a difference from two models' `pair_terms`;
/// None unless they hold the same two or more pairs.
fn difference_se(a: &BTreeMap<(Task, usize), f64>, b: &BTreeMap<(Task, usize), f64>) -> Option<f64> {
    (a.len() >= 2 && a.keys().eq(b.keys())).then(|| sandwich(a.values().zip(b.values()).map(|(x, y)| x - y)))
}

/// How many episodes repeat another of the same task and pair bit for bit (the same
/// ending, frames, km, route covered and events), in another weather or repeat: the
/// same drive, not another draw.
fn alike(recs: &[EpisodeRecord]) -> usize {
    let distinct: std::collections::BTreeSet<_> = recs
        .iter()
        .map(|r| (r.id.task, r.id.pair, r.ending.as_str(), r.frames, r.km.to_bits(), r.completion.to_bits(), r.events))
        .collect();
    recs.len() - distinct.len()
}

/// A small CSV with a header, as a list of column -> value maps.
fn read_csv(path: &Path) -> Result<Vec<BTreeMap<String, String>>, ExperimentError> {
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

pub(super) fn copy_into(src: &Path, dst: &Path) -> Result<(), ExperimentError> {
    if let Some(p) = dst.parent() {
        std::fs::create_dir_all(p).map_err(|e| ExperimentError::Config(format!("{}: {e}", p.display())))?;
    }
    let bytes = std::fs::read(src).map_err(|e| ExperimentError::Config(format!("{}: {e}", src.display())))?;
    Ok(write_atomic(dst, &bytes)?)
}

fn cell(x: Option<(f64, f64)>, repeats: usize) -> String {
    match x {
        Some((m, s)) if repeats > 1 => format!("{m:.1} ± {s:.1}"),
        Some((m, _)) => format!("{m:.1}"),
        None => "–".into(),
    }
}

fn km_cell(t: &TaskResult, kind: &str) -> String {
    match t.km_per.get(kind) {
        Some(Some(x)) => format!("{x:.2}"),
        _ => format!("> {:.2}", t.km_driven),
    }
}

/// Writes the report of the experiment in `out` to `cfg.report.dir`.
pub fn write(cfg: &ExperimentConfig, config_path: &Path, out: &Path, plan: &Plan) -> Result<(), ExperimentError> {
    let dir = &cfg.report.dir;
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::Config(format!("{}: {e}", dir.display())))?;
    let paper = crate::bench::report::paper_success(&cfg.report.paper.join("success_rates.csv")).map_err(ExperimentError::Config)?;
    let paper_vp = read_csv(&cfg.report.paper.join("validation_vp.csv"))?;
    let paper_km = read_csv(&cfg.report.paper.join("infractions_new_town_weather_dynamic.csv"))?;
    let suite = Suite::resolve(&cfg.suite).map_err(|e| ExperimentError::Config(format!("suite: {e}")))?;
    let config_text =
        std::fs::read_to_string(config_path).map_err(|e| ExperimentError::Config(format!("{}: {e}", config_path.display())))?;
    let config_hash = format!("{:016x}", crate::store::fnv(&config_text));
    write_atomic(&dir.join("experiment.toml"), config_text.as_bytes())?;

    // Stages: state, cost, provenance; copy what each finished stage's numbers rest on.
    let mut states = vec![];
    let mut stages_csv = String::from("stage,state,hash,wall_s,git_revision,machine\n");
    for s in &plan.stages {
        let st = state(s)?;
        let rel = &s.rel;
        match &st {
            State::Done(r) => {
                let _ = writeln!(stages_csv, "{},done,{},{:.0},{},\"{}\"", s.name, s.hash, r.wall_s, r.git_revision, r.machine);
                remove_partial(&super::plan::partial_dir(cfg, s))?;
                copy_into(&s.dir.join("stage.json"), &dir.join(rel).join("stage.json"))?;
                for f in super::plan::archived_files(&s.work) {
                    if s.dir.join(f).exists() {
                        copy_into(&s.dir.join(f), &dir.join(rel).join(f))?;
                    }
                }
            }
            State::Started => {
                let _ = writeln!(stages_csv, "{},started,{},,,", s.name, s.hash);
                if matches!(s.work, Work::Bench { .. }) {
                    archive_partial(cfg, s)?;
                }
            }
            State::Pending => {
                let _ = writeln!(stages_csv, "{},pending,{},,,", s.name, s.hash);
            }
        }
        states.push(st);
    }
    write_atomic(&dir.join("stages.csv"), stages_csv.as_bytes())?;
    let done = |name: &str| plan.stages.iter().zip(&states).any(|(s, st)| s.name == name && matches!(st, State::Done(_)));
    let walls: Vec<(&Stage, f64)> =
        plan.stages.iter().zip(&states).filter_map(|(s, st)| if let State::Done(r) = st { Some((s, r.wall_s)) } else { None }).collect();
    let spent_h: f64 = walls.iter().map(|w| w.1).sum::<f64>() / 3600.0;

    let mut md = String::new();
    let _ = writeln!(md, "# {}: the paper's experiment at CPU scale\n", cfg.name);
    let _ = writeln!(
        md,
        "Written by `bench experiment {} --out {}` (do not edit: the next run rewrites it). Config hash `{config_hash}`, written by mjdrive `{}`, \
            MuJoCo {}, libtorch {}, on {}.\n",
        crate::store::repo_relative(config_path),
        out.display(),
        crate::provenance::GIT_REVISION,
        crate::sim::MUJOCO_VERSION,
        crate::provenance::libtorch_version(),
        crate::provenance::machine()
    );
    let n_done = states.iter().filter(|s| matches!(s, State::Done(_))).count();
    let complete = n_done == plan.stages.len();
    if !complete {
        let _ = writeln!(
            md,
            "**PARTIAL: {n_done} of {} stages are done** ({spent_h:.1} h of compute so far); the tables show what exists and mark the rest `–`. The \
                same command continues the experiment (see `stages.csv`).\n",
            plan.stages.len()
        );
    }

    // Setup and scale.
    let tc = &plan.train.first().map(|t| t.2.clone());
    let _ = writeln!(md, "## Setup and how it differs from the paper's scale\n");
    let _ = writeln!(md, "| | this experiment | the paper |\n|---|---|---|");
    let _ = writeln!(
        md,
        "| training data | {} h of expert driving with noise injection, Town 1, weathers {:?}, {} cars, {} pedestrians, seed {} | {PAPER_HOURS} h, \
            Town 1, the same four weathers |",
        cfg.data.hours, cfg.data.weathers, cfg.data.vehicles, cfg.data.pedestrians, cfg.data.seed
    );
    if let Some(t) = tc {
        let _ = writeln!(
            md,
            "| training per model | {} iterations of batch {} ({:.0}k samples, {:.2}% of the paper's), lr {} halved every {} | {}k iterations of \
                batch {PAPER_BATCH} |",
            t.iters,
            t.batch,
            (t.iters as f64 * t.batch as f64) / 1000.0,
            100.0 * (t.iters as f64 * t.batch as f64) / (PAPER_ITERS as f64 * PAPER_BATCH as f64),
            t.lr,
            t.lr_halve_every,
            PAPER_ITERS / 1000
        );
        if t.skip_waiting {
            let _ = writeln!(
                md,
                "| training rows | all but those where the expert stands still (below {} m/s) with the brake held: waiting at lights and behind \
                    traffic (`skip_waiting`) | all |",
                crate::dataset::WAITING_SPEED
            );
        }
        if let Some(d) = &t.driving {
            let _ = writeln!(
                md,
                "| model selection (V_P) | every {} iterations, {} {} episodes per validation set | every 100k iterations, {PAPER_VP_EPISODES} \
                    episodes per set |",
                t.validate_every, d.episodes, d.task
            );
        }
    }
    let _ = writeln!(
        md,
        "| training runs per model | {} (the best V_P is benchmarked) | {PAPER_RUNS} (the best is benchmarked) |",
        cfg.train.runs
    );
    let max_rep = cfg.benchmark.iter().map(|b| b.repeats).max().unwrap_or(0);
    let _ = writeln!(md, "| benchmark repeats | up to {max_rep} per condition (see each table for how many are done) | {PAPER_REPEATS} |");
    if let Some(d) = &plan.depth {
        let _ = writeln!(
            md,
            "| depth estimator | our `unet-s` (401k parameters), {} iterations of batch {}, L1 on log depth | not specified beyond \"a monocular \
                depth network trained on the training set\" |",
            d.iters, d.batch
        );
    }
    let _ = writeln!(
        md,
        "| simulator | mjdrive (MuJoCo 3.17.0), suite `{}` (fingerprint {}), shadows {} | CARLA 0.8 |",
        suite.version,
        suite.fingerprint(),
        if cfg.shadows { "on" } else { "off" }
    );
    let _ = writeln!(md);

    // Stage table with costs.
    // Stages finished on more than one machine get a machine column: wall times compare
    // only within one, and a learned driver's episodes are reproducible only on the
    // same CPU kind.
    let machines = unique(states.iter().filter_map(|st| if let State::Done(r) = st { Some(r.machine.clone()) } else { None }));
    let several = machines.len() > 1;
    let drove = drives(plan, &states, dir, &machines)?;
    let drove_words = |m: &str, c: &str, restart: bool, only: Option<&[u32]>| drive_words(&drove, m, c, restart, only, machines.len());
    let machine_cell = |cell: &str| if several { format!(" {cell} |") } else { String::new() };
    let _ = writeln!(
        md,
        "## Stages\n\n| stage | state | wall time | hash |{}\n|---|---|---|---|{}",
        machine_cell("machine"),
        machine_cell("---")
    );
    for (s, st) in plan.stages.iter().zip(&states) {
        let (label, wall, machine) = match st {
            State::Done(r) => (
                "done".to_string(),
                format!("{:.1} min", r.wall_s / 60.0),
                machine_number(machines.as_slice(), &r.machine).map_or(String::new(), |n| n.to_string()),
            ),
            State::Started => (
                match super::plan::bench_progress(cfg, s)? {
                    Some((done, total)) => format!("started ({done} of {total} episodes)"),
                    None => "started".into(),
                },
                String::new(),
                String::new(),
            ),
            State::Pending => ("pending".into(), String::new(), String::new()),
        };
        let _ = writeln!(md, "| `{}` | {label} | {wall} | `{}` |{}", s.name, s.hash, machine_cell(&machine));
    }
    let _ = writeln!(md);
    if several {
        let _ = writeln!(
            md,
            "Machines: {}. The simulator, the renderer and the expert give the same episodes on the machines seen so far (the expert's golden \
                slices pass on each, and the collected data deflate to the same byte count); a learned driver does not, since libtorch's \
                kernels differ by CPU and the closed loop amplifies the last bit (README, \"The benchmark\"), so a learned driver's \
                benchmark stage is reproducible on its own machine's CPU kind. A model trained on one machine and benchmarked on another is \
                still scored under the same rules.\n",
            machines.iter().enumerate().map(|(i, m)| format!("{} = {m}", i + 1)).collect::<Vec<_>>().join("; ")
        );
    }
    let left: Vec<(&Work, f64)> = plan
        .stages
        .iter()
        .zip(&states)
        .filter(|(_, st)| !matches!(st, State::Done(_)))
        .map(|(s, st)| (&s.work, if matches!(st, State::Started) { super::plan::spent(s) } else { 0.0 }))
        .collect();
    let done_walls: Vec<(&Work, f64)> = walls.iter().map(|(s, w)| (&s.work, *w)).collect();
    let (left_h, unpriced) = price_left(&left, &done_walls, suite.tasks.len());
    if !complete {
        let _ = writeln!(
            md,
            "Left: {} stages, about {left_h:.1} h at the mean cost of finished stages of the same kind (a benchmark: of the same driver kind and \
                condition where one is done; a stage of one task: of that task, else its share of a whole run), less what a started one has \
                spent{}.\n",
            plan.stages.len() - n_done,
            if unpriced > 0 { format!(", plus {unpriced} of a kind not yet measured") } else { String::new() }
        );
    }

    // Table II: V_P.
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
            ours.push(match (super::plan::best_of(out, m, r), done(&format!("train/{m}/run{r}"))) {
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

    // Table III: success per condition and task.
    let conditions: Vec<String> = unique(cfg.benchmark.iter().map(|b| b.condition.clone()));
    let models_of =
        |c: &str| -> Vec<String> { unique(cfg.benchmark.iter().filter(|b| b.condition == c).flat_map(|b| b.models.iter().cloned())) };
    let mut pooled_all: BTreeMap<(String, String), Pooled> = BTreeMap::new();
    for c in &conditions {
        for m in models_of(c) {
            if let Some(p) = pooled(&m, c, false, None, plan)? {
                pooled_all.insert((m.clone(), c.clone()), p);
            }
        }
    }
    let _ = writeln!(md, "## Table III: success rate (%) per task and condition\n");
    let _ = writeln!(
        md,
        "Ours: mean ± standard deviation over the benchmark repeats done (no ± with one repeat); paper: mean ± std over its three runs. Each cell \
            of ours is the suite's pairs of one task times the condition's weathers per repeat (the count is under each condition), so one \
            run has a binomial standard error of up to 50/sqrt(n) points per task if its episodes are independent draws (for a driver that \
            drives a pair alike in every weather they are not: see Success per weather).\n"
    );
    for c in &conditions {
        let _ = writeln!(md, "### {c}\n");
        let per_cell = models_of(c)
            .iter()
            .filter_map(|m| pooled_all.get(&(m.clone(), c.clone())))
            .flat_map(|p| p.tasks.iter().map(|t| t.episodes / p.repeats.len().max(1)))
            .max();
        if let Some(n) = per_cell.filter(|&n| n > 0) {
            let _ = writeln!(
                md,
                "{} per task and repeat: one run's binomial standard error is up to {:.0} points per task.\n",
                count(n, "episode"),
                50.0 / (n as f64).sqrt()
            );
        }
        let _ = writeln!(
            md,
            "| model | repeats | {} | all tasks |\n|---|---|{}---|",
            Task::ALL.iter().map(|t| t.name()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(Task::ALL.len())
        );
        for m in models_of(c) {
            let pn = paper_name(&m);
            let p = pooled_all.get(&(m.clone(), c.clone()));
            let reps = p.map_or(0, |p| p.repeats.len());
            let cells: Vec<String> = Task::ALL
                .iter()
                .map(|&t| {
                    let ours = cell(p.and_then(|p| p.task(t)).map(|x| (x.success_rate, x.success_std)), reps);
                    match paper.get(&(c.clone(), t.name().to_string(), pn.clone())) {
                        Some((a, b)) => format!("{ours} (paper {a:.1} ± {b:.1})"),
                        None => ours,
                    }
                })
                .collect();
            let all = p.map_or("–".into(), |p| format!("{:.1}", p.overall().0));
            let _ = writeln!(md, "| {pn} | {reps} | {} | {all} |", cells.join(" | "));
        }
        let _ = writeln!(md);
        let mixed: Vec<String> = models_of(c)
            .iter()
            .filter(|m| drive_kinds(&drove, m, c, false, None).len() > 1)
            .map(|m| format!("{}: {}", paper_name(m), drove_words(m, c, false, None)))
            .collect();
        if !mixed.is_empty() {
            let _ = writeln!(
                md,
                "Repeats driven from different copies of the weights or on different CPU kinds, so their spread holds the rounding and kernel \
                    differences as well as the traffic's: {}.\n",
                mixed.join("; ")
            );
        }
    }

    let by_weather: Vec<WeatherRow> = conditions
        .iter()
        .flat_map(|c| {
            models_of(c)
                .into_iter()
                .filter_map(|m| pooled_all.get(&(m.clone(), c.clone())).map(|p| (c.clone(), paper_name(&m), &p.per_weather)))
        })
        .collect();
    md.push_str(&weather_table(&by_weather));
    let mut repeated = vec![];
    for c in &conditions {
        for m in models_of(c) {
            if let Some(p) = pooled_all.get(&(m.clone(), c.clone())).filter(|p| p.alike > 0) {
                repeated.push(format!("{} in {c}, {} of {}", paper_name(&m), p.alike, p.episodes));
            }
        }
    }
    if !repeated.is_empty() {
        let _ = writeln!(
            md,
            "Episodes that repeat another of the same task and pair bit for bit (ending, frames, km, route covered and events), in another weather \
                or repeat: {}. A driver whose input does not show the weather (depth, segmentation) drives a pair alike in every weather \
                when nothing else moves (the tasks without traffic), so its rates are equal across weathers by construction, not by \
                robustness; repeats differ only in light phases and traffic, which a driver that cannot see a light's colour does not react \
                to; the others repeat a drive where they stall the same way from the start. The discussion's standard errors take the pair, \
                not the episode, as the unit (`clustered_se`).\n",
            repeated.join("; ")
        );
    }

    // Table IV: infractions, new town and weather, dynamic navigation.
    let headline = cfg.benchmark.first().map(|b| b.condition.clone()).unwrap_or_default();
    let _ = writeln!(md, "## Table IV: km per infraction, {headline}, navigation with dynamic obstacles\n");
    let _ = writeln!(
        md,
        "Ours pooled over the repeats done (\"> X\": none in X km); paper: mean ± std (`configs/paper/infractions_new_town_weather_dynamic.csv`). \
            The paper's table has the two incursions and km driven; our collisions are listed as well.\n"
    );
    let t4: Vec<String> = models_of(&headline).into_iter().filter(|m| ["rgb", "d", "ef", EXPERT].contains(&m.as_str())).collect();
    let _ =
        writeln!(md, "| metric | {} |\n|---|{}", t4.iter().map(|m| paper_name(m)).collect::<Vec<_>>().join(" | "), "---|".repeat(t4.len()));
    let rows = [
        ("km per sidewalk incursion", Some("sidewalk"), "km_per_sidewalk_incursion"),
        ("km per opposite-lane incursion", Some("opposite_lane"), "km_per_opposite_lane_incursion"),
        ("km per collision with cars", Some("collision_vehicles"), ""),
        ("km per collision with pedestrians", Some("collision_pedestrians"), ""),
        ("km per collision with other objects", Some("collision_other"), ""),
        ("km driven", None, "km_driven"),
    ];
    for (label, kind, pkey) in rows {
        let cells: Vec<String> =
            t4.iter()
                .map(|m| {
                    let ours = pooled_all.get(&(m.clone(), headline.clone())).and_then(|p| p.task(Task::NavigationDynamic)).map_or(
                        "–".into(),
                        |t| match kind {
                            Some(k) => km_cell(t, k),
                            None => format!("{:.2}", t.km_driven),
                        },
                    );
                    let pn = paper_name(m);
                    let pv = paper_km.iter().find(|r| r.get("metric").map(String::as_str) == Some(pkey)).and_then(|r| {
                        Some((r.get(&format!("{pn}_mean"))?.clone(), r.get(&format!("{pn}_std")).cloned().unwrap_or_default()))
                    });
                    match pv {
                        Some((a, b)) if !a.is_empty() => {
                            format!("{ours} (paper {a}{})", if b.is_empty() { String::new() } else { format!(" ± {b}") })
                        }
                        _ => ours,
                    }
                })
                .collect();
        let _ = writeln!(md, "| {label} | {} |", cells.join(" | "));
    }
    let _ = writeln!(md);

    // The restart rule, where the config asks for it.
    // Each row pair is the same repeats, so the same episodes: the protocol's run of an
    // ablation planned at a later repeat (`first_repeat`) is that repeat's alone.
    let mut ablation: Vec<((String, String), Vec<u32>)> = vec![];
    for b in cfg.benchmark.iter().filter(|b| b.avoid_stopping) {
        for m in &b.models {
            let k = (m.clone(), b.condition.clone());
            match ablation.iter_mut().find(|(x, _)| x == &k) {
                Some((_, r)) => r.extend(b.repeat_range().filter(|x| !r.contains(x)).collect::<Vec<_>>()),
                None => ablation.push((k, b.repeat_range().collect())),
            }
        }
    }
    if !ablation.is_empty() {
        let _ = writeln!(md, "## The released agent's restart rule (`avoid_stopping`), an ablation\n");
        let _ = writeln!(
            md,
            "The released CIL agent also had, on by default, a rule the protocol leaves out: below {RESTART_BELOW} m/s, when the speed branch reads \
                more than {RESTART_PREDICTED} m/s from the image, no brake and ({RESTART_TARGET} m/s - speed) / {SPEED_NORM} more throttle \
                (`--avoid-stopping`, README). The same checkpoints on the same episodes (the repeats named), with the protocol's rules only \
                and with the restart rule as well; stalled: episodes that ran out of time with under 10% of the route covered; the \
                difference of the all-task means with two standard errors, pair by pair (`paired_se`).\n"
        );
        let _ = writeln!(
            md,
            "| model | condition | rules | repeats | {} | all tasks | difference (two s.e.) | stalled | route covered \
                |\n|---|---|---|---|{}---|---|---|---|",
            Task::ALL.iter().map(|t| t.name()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(Task::ALL.len())
        );
        let mut unlike = vec![];
        for ((m, c), repeats) in &ablation {
            let rows = [pooled(m, c, false, Some(repeats), plan)?, pooled(m, c, true, Some(repeats), plan)?];
            for (restart, p) in [false, true].into_iter().zip(&rows) {
                let reps =
                    p.as_ref().map_or(String::from("–"), |p| p.repeats.iter().map(|r| format!("r{r}")).collect::<Vec<_>>().join(", "));
                let cells: Vec<String> = Task::ALL
                    .iter()
                    .map(|&t| {
                        cell(
                            p.as_ref().and_then(|p| p.task(t)).map(|x| (x.success_rate, x.success_std)),
                            p.as_ref().map_or(0, |p| p.repeats.len()),
                        )
                    })
                    .collect();
                let (all, stalled, covered) = p.as_ref().map_or(("–".into(), "–".into(), "–".into()), |p| {
                    (format!("{:.1}", p.overall().0), format!("{} of {}", p.stalled, p.episodes), format!("{:.0}%", 100.0 * p.completion))
                });
                let diff = match (restart, &rows) {
                    (true, [Some(a), Some(b)]) if a.repeats == b.repeats => {
                        format!("{:+.1} ({:.1})", b.overall().0 - a.overall().0, 2.0 * paired_se(b, a))
                    }
                    _ => String::new(),
                };
                let _ = writeln!(
                    md,
                    "| {} | {c} | {} | {reps} | {} | {all} | {diff} | {stalled} | {covered} |",
                    paper_name(m),
                    if restart { "+ avoid_stopping" } else { "protocol" },
                    cells.join(" | ")
                );
            }
            if rows.iter().all(Option::is_some) {
                let (mut a, mut b) = (drive_kinds(&drove, m, c, false, Some(repeats)), drive_kinds(&drove, m, c, true, Some(repeats)));
                a.sort();
                b.sort();
                if a != b {
                    unlike.push(format!(
                        "{} in {c} (protocol: {}; + avoid_stopping: {})",
                        paper_name(m),
                        drove_words(m, c, false, Some(repeats)),
                        drove_words(m, c, true, Some(repeats))
                    ));
                }
            }
        }
        let _ = writeln!(md);
        if !unlike.is_empty() {
            let _ = writeln!(
                md,
                "The two rows differ in more than the rule for {}: a difference there holds the copies' rounding or the CPU kinds' kernels as \
                    well.\n",
                prose_list(&unlike)
            );
        }
    }

    // Table V: estimated depth against active depth.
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
    for c in &conditions {
        let cells: Vec<String> = t5
            .iter()
            .map(|m| {
                let ours = pooled_all.get(&(m.to_string(), c.clone())).map_or("–".into(), |p| format!("{:.1}", p.overall().0));
                match paper_mean(&paper, c, m) {
                    Some(v) => format!("{ours} (paper {v:.1})"),
                    None => ours,
                }
            })
            .collect();
        let _ = writeln!(md, "| {c} | {} |", cells.join(" | "));
    }
    let _ = writeln!(md);

    // Plots.
    let _ = writeln!(md, "## Plots\n");
    for c in &conditions {
        let ms = models_of(c);
        let series: Vec<crate::chart::ErrorSeries> = ms
            .iter()
            .enumerate()
            .filter_map(|(i, m)| {
                let p = pooled_all.get(&(m.clone(), c.clone()))?;
                Some((paper_name(m), colour(i), Task::ALL.iter().map(|&t| p.task(t).map(|x| (x.success_rate, x.success_std))).collect()))
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        let groups: Vec<String> = Task::ALL.iter().map(|t| t.name().to_string()).collect();
        let img = chart::bars_with_errors(
            &format!("{}: success rate per task (error bars: std over repeats)", c),
            &groups,
            &series,
            "success %",
            100.0,
            (1000, 420),
        )
        .map_err(|e| ExperimentError::Config(e.to_string()))?;
        let f = format!("success-{c}.png");
        chart::save(&img, &dir.join(&f)).map_err(|e| ExperimentError::Config(e.to_string()))?;
        let _ = writeln!(md, "![success, {c}]({f})\n");
    }
    if curves(cfg, out, dir)? {
        let _ = writeln!(
            md,
            "Training curves of the benchmarked run of every model (loss, 20-iteration mean) and its V_P at each validation point:\n\n![training \
                loss](curves-loss.png)\n\n![V_P](curves-vp.png)\n"
        );
    }
    let mut traj = vec![];
    for m in models_of(&headline) {
        let src = out.join("bench").join(&m).join(&headline).join("r0").join("report.png");
        let f = format!("trajectories/{m}.png");
        if src.exists() {
            copy_into(&src, &dir.join(&f))?;
        }
        // A run restored from the report has no report.png; the copy made then stays.
        if dir.join(&f).exists() && done(&format!("bench/{m}/{headline}/r0")) {
            traj.push(format!("[{}]({f})", paper_name(&m)));
        }
    }
    if !traj.is_empty() {
        let _ = writeln!(
            md,
            "Every trajectory of the first {headline} repeat per model (blue: success, grey: not, with events): {}.\n",
            traj.join(", ")
        );
    }

    let kept = keep_models(cfg, out, dir)?;
    if !kept.is_empty() {
        let _ = writeln!(
            md,
            "## Models kept with the report

{}
",
            kept.join("\n")
        );
    }

    // Discussion, from the numbers.
    let _ = writeln!(md, "## Discussion\n");
    let _ = writeln!(md, "{}", discussion(&headline, &pooled_all, &paper));
    let overall: BTreeMap<(String, String), (f64, f64)> = pooled_all.iter().map(|(k, p)| (k.clone(), p.overall())).collect();
    let runs: BTreeMap<(String, String), String> =
        pooled_all.keys().map(|(m, c)| ((m.clone(), c.clone()), drove_words(m, c, false, None))).collect();
    let _ = write!(md, "{}", generalisation(&headline, &overall, &runs, &paper));
    let _ = writeln!(md, "### What the CPU scale may hide\n");
    let _ = writeln!(
        md,
        "- The models saw {:.1}% of the paper's training samples and {:.0}% of its driving hours; the paper's gaps between fusion schemes may only \
            open with more data and iterations, and under-trained models rank by how fast they learn, not by what they can learn.",
        tc.as_ref().map_or(0.0, |t| 100.0 * (t.iters as f64 * t.batch as f64) / (PAPER_ITERS as f64 * PAPER_BATCH as f64)),
        100.0 * cfg.data.hours / PAPER_HOURS
    );
    let _ = writeln!(
        md,
        "- One training run per model (the paper keeps the best of {PAPER_RUNS}): the run-to-run spread of training, which the paper's Table II \
            shows is large (RGB 36-48, EF 71-91), is not sampled, so a ranking can flip with the seed alone."
    );
    if let Some(t) = tc.as_ref().filter(|t| t.lr_halve_every * 4 < t.iters) {
        let _ = writeln!(
            md,
            "- The learning rate is halved every {} iterations, the paper's schedule compressed with the iterations: only the first {} of {} \
                iterations run at a quarter of the initial rate or more (the paper: 100k of 500k), so the models get few effective updates; \
                a slower decay is the first thing to try at this scale.",
            t.lr_halve_every,
            2 * t.lr_halve_every,
            t.iters
        );
    }
    if tc.as_ref().is_some_and(|t| t.skip_waiting) {
        let _ = writeln!(
            md,
            "- The training rows leave out the expert waiting at a standstill (`skip_waiting`). At this scale a network that cannot yet read a red \
                light or the car ahead learns from those rows that standing still means braking, and then never pulls away from its start \
                (the inertia problem of Codevilla et al., 2019). Our drivers learn to stop only from the rows where the expert slows down, \
                not from those where it waits; where that shows, it is in the collisions of Table IV, since CoRL 2017 success does not \
                depend on obeying lights."
        );
        // What the rule was meant to prevent, measured: the stalls that remain.
        let learned: Vec<&Pooled> = pooled_all.iter().filter(|((m, c), _)| c == &headline && m != EXPERT).map(|(_, p)| p).collect();
        if !learned.is_empty() {
            let (stalled, episodes) = learned.iter().fold((0, 0), |(s, e), p| (s + p.stalled, e + p.episodes));
            if stalled > 0 {
                let _ = writeln!(
                    md,
                    "  Leaving those rows out did not stop the stalls: the learned drivers stall (time out under 10% of the route) in {stalled} of \
                        their {episodes} {headline} episodes."
                );
            } else {
                let _ = writeln!(
                    md,
                    "  With those rows left out, the learned drivers stall (time out under 10% of the route) in none of their {episodes} {headline} \
                        episodes."
                );
            }
        }
    }
    if let Some(t) = tc.as_ref().filter(|t| t.lr != PAPER_LR) {
        let _ = writeln!(md, "- The learning rate is {} instead of the paper's {PAPER_LR:e}, chosen for the short run.", t.lr);
    }
    if tc.as_ref().is_some_and(|t| t.skip_waiting || t.lr != PAPER_LR) {
        let _ = writeln!(
            md,
            "  The measurements behind these changes are in the comments of the training config, `{}`.",
            cfg.train.config.display()
        );
    }
    let _ = writeln!(
        md,
        "- V_P is scored on a few one-turn episodes per set instead of 25 navigation episodes, so the selected checkpoint is a noisier choice."
    );
    let _ = writeln!(
        md,
        "- Benchmark repeats differ only in traffic-light phases and traffic (the simulator is deterministic), so their spread is smaller than \
            CARLA's run-to-run spread.\n"
    );
    if dir.join(ATTEMPTS).exists() {
        let _ = writeln!(
            md,
            "Earlier attempts and the checks behind the training config are in [`{ATTEMPTS}`]({ATTEMPTS}) (written by hand).\n"
        );
    }
    let _ = writeln!(md, "## Provenance\n");
    let _ = writeln!(
        md,
        "- `experiment.toml`: the config (hash `{config_hash}`); `stages.csv`: every stage's key hash, wall time, git revision and machine; \
            `<stage>/stage.json`: the full key of each finished stage."
    );
    let _ = writeln!(
        md,
        "- `bench/<model>/<condition>/r<k>/results.json`: each benchmark run's results with its provenance (git revision, suite fingerprint, \
            MuJoCo, libtorch, machine, model file hashes); the frame logs stay in the experiment folder."
    );
    let _ = writeln!(
        md,
        "- `train/<model>/run<k>/`: `model.json` (variant, config, data), `log.csv`, `validation.csv`, `best.json`, `loss.png`; `data/`: \
            `collect.json` and `stats.json`; `depth/`: the estimator's log and evaluation."
    );
    let carried = carried_stages(plan)?;
    if !carried.is_empty() {
        let list: Vec<&str> = carried.iter().map(|c| c.text.as_str()).collect();
        let mixed: Vec<String> = carried.iter().filter(|c| c.mixed).map(|c| format!("`{}`", c.stage)).collect();
        let kinds = if mixed.is_empty() {
            "each was carried between machines of one CPU kind".to_string()
        } else {
            format!(
                "{} mixed CPU kinds, and a learned driver's episodes depend on the kind (README, \"The benchmark\"), so such a run is not what one \
                    machine would have driven, though every episode in it is scored under the same rules",
                prose_list(&mixed)
            )
        };
        let _ = writeln!(
            md,
            "- Stages finished after a machine was cut off mid-stage (a session's end), from the episodes it had finished, kept in the report \
                (`partial/`) and carried to the next machine: {}; the stage table names the machine that finished each. Every episode is \
                seeded by itself, so on one CPU kind the carried episodes are those the finishing machine would have driven; {kinds}. Their \
                frame logs stayed on the lost machine, so these runs' trajectory pages lack the carried episodes.",
            list.join("; ")
        );
    }
    if dir.join("partial").exists() {
        let _ = writeln!(
            md,
            "- `partial/<stage>/`: the finished episodes of a benchmark stage still running when this report was written, which `bench experiment` \
                carries to a machine without the experiment folder."
        );
    }
    let half: Vec<String> = drove.iter().filter(|d| d.half).map(|d| format!("`{}`", d.stage)).collect();
    if !half.is_empty() {
        let _ = writeln!(
            md,
            "- Weights: each benchmark of a trained model drove its training run's float32 `best.ot`, except {}, which drove the half-precision \
                copy kept in `models/` (restored on a machine without the training folder, `experiment::restore`). The two copies round the \
                network's outputs differently and the closed loop amplifies that, so such a run differs from one of the float32 checkpoint \
                by more than its traffic. The FNV-1a of the file each run drove is in its `results.json`.",
            prose_list(&half)
        );
    }
    write_atomic(&dir.join("README.md"), md.as_bytes())?;
    Ok(())
}

/// Success per weather (%, over the tasks and repeats done), a table per condition:
/// a weather that one model fails in shows here and is averaged away in Table III. Rows:
/// (condition, model name, episodes and successes per weather id).
/// A row of `weather_table`: model, condition, and per weather (successes, episodes).
type WeatherRow<'a> = (String, String, &'a BTreeMap<u32, (usize, usize)>);

fn weather_table(rows: &[WeatherRow]) -> String {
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

/// Hours left for the unfinished stages `left` (each with the wall seconds it has spent
/// so far), and how many of them no finished stage prices. Each is priced at the mean
/// wall time of the finished stages of its most specific cost class that has one: a
/// benchmark by who drives (the expert or a network) and condition, since a condition's
/// routes and a stalling network's timeouts set its length, then by who drives alone.
/// A benchmark of some of the suite's `tasks` (a stage per task) is priced first by the
/// finished ones of the same tasks, else at its share of a whole run (the finished
/// runs of the coarser class counted at their whole-run cost).
fn price_left(left: &[(&Work, f64)], done: &[(&Work, f64)], tasks: usize) -> (f64, usize) {
    // A stage's cost classes, each with the share of that class's unit the stage is.
    let classes = |w: &Work| -> Vec<(String, f64)> {
        match w {
            Work::Bench { model, condition, tasks: some, .. } => {
                let who = if model == EXPERT { "bench-expert" } else { "bench-learned" };
                let share = some.as_ref().map_or(1.0, |t| t.len() as f64 / tasks.max(1) as f64);
                let mut v = vec![];
                if let Some(t) = some {
                    v.push((format!("{who}/{condition}/{}", t.join("+")), 1.0));
                }
                v.push((format!("{who}/{condition}"), share));
                v.push((who.to_string(), share));
                v
            }
            w => vec![(kind(w).to_string(), 1.0)],
        }
    };
    let mut hours = 0.0;
    let mut unpriced = 0;
    for (w, spent) in left {
        let price = classes(w).iter().find_map(|(c, share)| {
            let same: Vec<f64> =
                done.iter().filter_map(|(x, wall)| classes(x).into_iter().find(|(xc, _)| xc == c).map(|(_, s)| wall / s)).collect();
            (!same.is_empty()).then(|| share * same.iter().sum::<f64>() / same.len() as f64)
        });
        match price {
            Some(m) => hours += (m - spent).max(0.0) / 3600.0,
            None => unpriced += 1,
        }
    }
    (hours, unpriced)
}

/// What a finished benchmark stage of a learned driver drove, besides its episodes:
/// which copy of the weights and on which machine (numbered as in the stage table). Two
/// runs that differ in either differ by more than their traffic: the copies round the
/// network's outputs differently, libtorch's kernels differ by CPU kind, and the closed
/// loop amplifies the last bit.
#[derive(Debug, Clone, PartialEq)]
struct Drive {
    stage: String,
    model: String,
    condition: String,
    repeat: u32,
    restart: bool,
    /// The kept half-precision copy (`models/<model>/best.ot`, by FNV-1a) rather than
    /// the training run's float32 file.
    half: bool,
    machine: usize,
}

fn drives(plan: &Plan, states: &[State], dir: &Path, machines: &[String]) -> Result<Vec<Drive>, ExperimentError> {
    let mut kept: BTreeMap<&str, Option<String>> = BTreeMap::new();
    let mut out = vec![];
    for (s, st) in plan.stages.iter().zip(states) {
        let Work::Bench { model, condition, repeat, avoid_stopping, .. } = &s.work else { continue };
        let State::Done(done) = st else { continue };
        if model == EXPERT {
            continue;
        }
        let half = kept.entry(model.as_str()).or_insert_with(|| {
            std::fs::read(dir.join("models").join(model).join("best.ot")).ok().map(|b| format!("{:016x}", crate::store::fnv_bytes(&b)))
        });
        let drove_half = match half {
            Some(half) => crate::bench::report::load(&s.dir)
                .map_err(|e| stage_err(&s.name, e))?
                .agent
                .models
                .iter()
                .any(|f| f.path.ends_with("best.ot") && f.fnv1a64 == *half),
            None => false,
        };
        let machine = machine_number(machines, &done.machine).unwrap_or(0);
        out.push(Drive {
            stage: s.name.clone(),
            model: model.clone(),
            condition: condition.clone(),
            repeat: *repeat,
            restart: *avoid_stopping,
            half: drove_half,
            machine,
        });
    }
    Ok(out)
}

/// A machine's number in the stage table (from 1, in the order the done stages name them).
fn machine_number(machines: &[String], machine: &str) -> Option<usize> {
    machines.iter().position(|m| m == machine).map(|i| i + 1)
}

fn select<'a>(
    drives: &'a [Drive],
    model: &'a str,
    condition: &'a str,
    restart: bool,
    only: Option<&'a [u32]>,
) -> impl Iterator<Item = &'a Drive> {
    drives
        .iter()
        .filter(move |d| d.model == model && d.condition == condition && d.restart == restart && only.is_none_or(|o| o.contains(&d.repeat)))
}

/// The distinct (half-precision copy, machine) of those runs.
fn drive_kinds(drives: &[Drive], model: &str, condition: &str, restart: bool, only: Option<&[u32]>) -> Vec<(bool, usize)> {
    unique(select(drives, model, condition, restart, only).map(|d| (d.half, d.machine)))
}

/// How the runs of `model` in `condition` (just `only`'s repeats, if given) were driven,
/// in words: one copy and machine for all, or per repeat where they differ. `machines`:
/// how many the stage table numbers (with one, the machine goes unsaid).
fn drive_words(drives: &[Drive], model: &str, condition: &str, restart: bool, only: Option<&[u32]>, machines: usize) -> String {
    let mut per_repeat: BTreeMap<u32, Vec<(bool, usize)>> = BTreeMap::new();
    for d in select(drives, model, condition, restart, only) {
        let v = per_repeat.entry(d.repeat).or_default();
        if !v.contains(&(d.half, d.machine)) {
            v.push((d.half, d.machine));
        }
    }
    let one = |&(half, machine): &(bool, usize)| {
        format!(
            "{}{}",
            if half { "the half-precision copy" } else { "the float32 checkpoint" },
            if machines > 1 { format!(" on machine {machine}") } else { String::new() }
        )
    };
    match drive_kinds(drives, model, condition, restart, only).as_slice() {
        [] => String::new(),
        [x] => one(x),
        _ => per_repeat
            .iter()
            .map(|(r, v)| format!("r{r} {}", v.iter().map(one).collect::<Vec<_>>().join(" and ")))
            .collect::<Vec<_>>()
            .join(", "),
    }
}

/// Archives what a started benchmark stage has finished (`super::plan::partial_dir`), with the
/// revision and machine that ran each part. Reads the episodes as whole lines: the stage
/// may be running in another process, appending to them.
fn archive_partial(cfg: &ExperimentConfig, s: &Stage) -> Result<(), ExperimentError> {
    let ep = s.dir.join("episodes.jsonl");
    let lines = super::plan::whole_lines(&ep)?;
    let a = super::plan::partial_dir(cfg, s);
    if lines.is_empty() || !s.dir.join("run.json").exists() {
        return Ok(());
    }
    for (i, l) in lines.lines().enumerate() {
        serde_json::from_str::<EpisodeRecord>(l).map_err(|e| stage_err(&s.name, format!("{} line {}: {e}", ep.display(), i + 1)))?;
    }
    let n = lines.lines().count();
    let mut parts = match std::fs::read_to_string(s.dir.join(super::plan::CARRIED)) {
        Ok(t) => {
            serde_json::from_str::<super::plan::Carried>(&t)
                .map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.join(super::plan::CARRIED).display())))?
                .parts
        }
        Err(_) => vec![],
    };
    let before: usize = parts.iter().map(|p| p.episodes).sum();
    if n > before {
        parts.push(super::plan::CarriedPart { episodes: n - before, by: super::plan::running_by(s) });
    }
    let c = super::plan::Carried { stage: s.name.clone(), hash: s.hash.clone(), wall_s: super::plan::spent(s), parts };
    copy_into(&s.dir.join("run.json"), &a.join("run.json"))?;
    write_atomic(&a.join("episodes.jsonl"), lines.as_bytes())?;
    write_atomic(&a.join(super::plan::CARRIED), serde_json::to_string_pretty(&c).unwrap_or_default().as_bytes())?;
    Ok(())
}

/// Removes a finished stage's partial archive and the folders it leaves empty.
fn remove_partial(a: &Path) -> Result<(), ExperimentError> {
    if !a.exists() {
        return Ok(());
    }
    std::fs::remove_dir_all(a).map_err(|e| ExperimentError::Config(format!("{}: {e}", a.display())))?;
    let mut p = a.parent();
    while let Some(d) = p {
        if std::fs::remove_dir(d).is_err() || d.file_name().is_some_and(|n| n == "partial") {
            break;
        }
        p = d.parent();
    }
    Ok(())
}

/// A finished stage carried from a machine cut off mid-stage.
struct CarriedStage {
    stage: String,
    /// The stage with who drove its carried episodes, as the provenance list names it.
    text: String,
    /// Whether any carried episodes ran on another machine than the one that finished it.
    mixed: bool,
}

/// The finished stages that were carried from a machine cut off mid-stage.
fn carried_stages(plan: &Plan) -> Result<Vec<CarriedStage>, ExperimentError> {
    let mut v = vec![];
    for s in &plan.stages {
        let p = s.dir.join(super::plan::CARRIED);
        let State::Done(finished) = state(s)? else { continue };
        if !p.exists() {
            continue;
        }
        let t = std::fs::read_to_string(&p).map_err(|e| ExperimentError::Config(format!("{}: {e}", p.display())))?;
        let c: super::plan::Carried = serde_json::from_str(&t).map_err(|e| stage_err(&s.name, format!("{}: {e}", p.display())))?;
        let parts: Vec<String> = c
            .parts
            .iter()
            .map(|p| format!("{} by mjdrive `{}` on {}", count(p.episodes, "episode"), short_rev(&p.by.git_revision), p.by.machine))
            .collect();
        let mixed = c.parts.iter().any(|p| p.by.machine != finished.machine);
        v.push(CarriedStage { text: format!("`{}` ({} first)", s.name, prose_list(&parts)), stage: s.name.clone(), mixed });
    }
    Ok(v)
}

/// `1 episode`, `2 episodes`.
fn count(n: usize, noun: &str) -> String {
    if n == 1 { format!("1 {noun}") } else { format!("{n} {noun}s") }
}

fn short_rev(rev: &str) -> &str {
    rev.get(..7).unwrap_or(rev)
}

/// `a`, `a and b`, `a, b and c`: a list as a sentence names it.
fn prose_list(items: &[String]) -> String {
    match items {
        [] => String::new(),
        [one] => one.clone(),
        [init @ .., last] => format!("{} and {last}", init.join(", ")),
    }
}

/// `items` in their first order, each once.
fn unique<T: PartialEq>(items: impl IntoIterator<Item = T>) -> Vec<T> {
    let mut v = vec![];
    for x in items {
        if !v.contains(&x) {
            v.push(x);
        }
    }
    v
}

/// A hand-written page of the report folder (the pipeline only links it): runs that
/// were replaced and the checks that chose the config.
const ATTEMPTS: &str = "earlier-attempts.md";

/// The benchmarked checkpoint of each of `report.models` whose training is done, as a
/// half-precision `cil:` folder `models/<model>/` (model.json, best.json, best.ot),
/// rewritten only when its source changes; one line each for the README.
fn keep_models(cfg: &ExperimentConfig, out: &Path, dir: &Path) -> Result<Vec<String>, ExperimentError> {
    let mut lines = vec![];
    for m in &cfg.report.models {
        let (r, _) = best_run(out, m, cfg.train.runs);
        let src = out.join("train").join(m).join(format!("run{r}"));
        if !src.join("stage.json").exists() {
            continue;
        }
        let dst = dir.join("models").join(m);
        // A training stage restored from the report without weights (`super::restore`:
        // its model was not kept and every benchmark driving it is done) has nothing to
        // keep; the report says so instead of failing on the missing checkpoint.
        let Ok(ck) = crate::agents::cil::driving_checkpoint(&src) else {
            lines.push(format!(
                "- {}: not kept (over the {} MB limit in half precision); `{}` came back from the report without its weights, as \
                every benchmark that drives it is done, so driving it again means training it again.",
                paper_name(m),
                cfg.report.max_model_mb,
                src.display()
            ));
            continue;
        };
        let bytes = std::fs::read(&ck).map_err(|e| ExperimentError::Config(format!("{}: {e}", ck.display())))?;
        let source = format!("{:016x}", crate::store::fnv_bytes(&bytes));
        let stamp = dst.join("source.txt");
        // A checkpoint restored from the kept one (`super::restore`) is that file itself.
        let kept_now = std::fs::read(dst.join("best.ot")).ok().map(|b| format!("{:016x}", crate::store::fnv_bytes(&b)));
        let stamped = std::fs::read_to_string(&stamp).ok();
        let source = if kept_now.as_deref() == Some(source.as_str()) { stamped.clone().unwrap_or(source) } else { source };
        if stamped.as_deref() != Some(source.as_str()) {
            std::fs::create_dir_all(&dst).map_err(|e| ExperimentError::Config(format!("{}: {e}", dst.display())))?;
            let size =
                crate::learn::train::write_half(&ck, &dst.join("best.ot.tmp")).map_err(|e| ExperimentError::Config(e.to_string()))?;
            if size as f64 > cfg.report.max_model_mb * 1e6 {
                let _ = std::fs::remove_dir_all(&dst);
                lines.push(format!(
                    "- {}: {:.1} MB in half precision, over the {} MB limit: not kept; `bench experiment` rebuilds it from `{}`.",
                    paper_name(m),
                    size as f64 / 1e6,
                    cfg.report.max_model_mb,
                    src.display()
                ));
                continue;
            }
            std::fs::rename(dst.join("best.ot.tmp"), dst.join("best.ot"))
                .map_err(|e| ExperimentError::Config(format!("{}: {e}", dst.display())))?;
            copy_into(&src.join("model.json"), &dst.join("model.json"))?;
            if src.join("best.json").exists() {
                copy_into(&src.join("best.json"), &dst.join("best.json"))?;
            }
            write_atomic(&stamp, source.as_bytes())?;
        }
        let size = std::fs::metadata(dst.join("best.ot")).map(|x| x.len()).unwrap_or(0);
        lines.push(format!(
            "- {}: `models/{m}/` ({:.1} MB, half precision of `{}` with FNV-1a `{source}`): drive it with `bench run --agent \
            cil:{}/models/{m}`.",
            paper_name(m),
            size as f64 / 1e6,
            ck.display(),
            crate::store::repo_relative(dir)
        ));
    }
    Ok(lines)
}

fn colour(i: usize) -> Colour {
    const MORE: [Colour; 4] = [[20, 20, 20], [0, 170, 170], [190, 160, 0], [240, 100, 160]];
    if i < PALETTE.len() { PALETTE[i] } else { MORE[(i - PALETTE.len()) % MORE.len()] }
}

/// curves-loss.png and curves-vp.png from the benchmarked run of every trained model.
fn curves(cfg: &ExperimentConfig, out: &Path, dir: &Path) -> Result<bool, ExperimentError> {
    let mut loss = vec![];
    let mut vp = vec![];
    for (i, m) in cfg.train.models.iter().enumerate() {
        let (r, _) = best_run(out, m, cfg.train.runs);
        let md = out.join("train").join(m).join(format!("run{r}"));
        let Ok(rows) = read_csv(&md.join("log.csv")) else { continue };
        let pts: Vec<(f64, f64)> =
            rows.iter().filter_map(|r| Some((r.get("iteration")?.parse().ok()?, r.get("loss")?.parse().ok()?))).collect();
        let smooth: Vec<(f64, f64)> =
            pts.chunks(20).map(|c| (c[c.len() - 1].0, c.iter().map(|p| p.1).sum::<f64>() / c.len() as f64)).collect();
        loss.push(chart::Series { name: paper_name(m), colour: colour(i), points: smooth, dots: false });
        if let Ok(v) = crate::learn::train::validation_rows(&md)
            && !v.is_empty()
        {
            vp.push(chart::Series {
                name: paper_name(m),
                colour: colour(i),
                points: v.iter().map(|r| (r.iter as f64, r.score.vp)).collect(),
                dots: false,
            });
        }
    }
    if loss.is_empty() {
        return Ok(false);
    }
    let e = |x: chart::ChartError| ExperimentError::Config(x.to_string());
    chart::save(
        &chart::lines("training loss of every model", "iteration", "loss", &loss, chart::YAxis::Log, (1000, 450)).map_err(e)?,
        &dir.join("curves-loss.png"),
    )
    .map_err(e)?;
    chart::save(
        &chart::lines("V_P at each validation point", "iteration", "V_P %", &vp, chart::YAxis::Fixed(0.0, 100.0), (1000, 450))
            .map_err(e)?,
        &dir.join("curves-vp.png"),
    )
    .map_err(e)?;
    Ok(true)
}

/// The paper's success rate of `model` in `condition`, the mean over the four tasks
/// (None unless the paper has all four).
fn paper_mean(paper: &crate::bench::report::PaperTable, condition: &str, model: &str) -> Option<f64> {
    let v: Vec<f64> = Task::ALL
        .iter()
        .filter_map(|t| paper.get(&(condition.to_string(), t.name().to_string(), paper_name(model))).map(|x| x.0))
        .collect();
    (v.len() == Task::ALL.len()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// The headline comparison in words: our ranking of EF, RGB and D against the paper's,
/// and which of our differences exceed two standard errors of a benchmark run.
fn discussion(headline: &str, pooled: &BTreeMap<(String, String), Pooled>, paper: &crate::bench::report::PaperTable) -> String {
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
fn generalisation(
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

#[cfg(test)]
mod tests {
    use super::{
        Drive, alike, clustered_se, difference_se, drive_kinds, drive_words, generalisation, pair_terms, price_left, prose_list,
        weather_table,
    };
    use crate::bench::runner::EpisodeRecord;
    use crate::bench::suite::Task;
    use crate::experiment::Work;
    use std::collections::BTreeMap;

    #[test]
    fn the_loss_from_training_to_new_town_weather_is_set_beside_the_papers() {
        let mut ours = BTreeMap::new();
        for (m, tr, nt) in [("ef", 60.0, 23.0), ("rgb", 50.0, 31.0), ("d", 10.0, 0.0), ("expert", 100.0, 100.0), ("ss", 70.0, 27.0)] {
            ours.insert((m.to_string(), "training".to_string()), (tr, 3.0));
            ours.insert((m.to_string(), "new-town-weather".to_string()), (nt, 4.0));
        }
        // SS only in the headline: no row, as it has nothing to lose from.
        ours.remove(&("ss".to_string(), "training".to_string()));
        let mut paper = BTreeMap::new();
        for (m, tr, nt) in [("EF", 94.0, 90.0), ("RGB", 90.0, 60.0), ("D", 88.0, 80.0)] {
            for t in mjdrive_tasks() {
                paper.insert(("training".to_string(), t.to_string(), m.to_string()), (tr, 1.0));
                paper.insert(("new-town-weather".to_string(), t.to_string(), m.to_string()), (nt, 1.0));
            }
        }
        let s = generalisation("new-town-weather", &ours, &BTreeMap::new(), &paper);
        assert!(s.contains("**From training to new-town-weather**"), "{s}");
        assert!(s.contains("| EF | 60.0 | 23.0 | 37.0 (10.0) | 94.0 | 90.0 | 4.0 |"), "{s}");
        assert!(s.contains("| RGB | 50.0 | 31.0 | 19.0 (10.0) | 90.0 | 60.0 | 30.0 |"), "{s}");
        assert!(s.contains("| D | 10.0 | 0.0 | 10.0 (10.0) |"), "{s}");
        assert!(!s.contains("| SS |") && !s.contains("| Expert |"), "{s}");
        assert!(s.contains("Ours: EF loses the most, D the least; the paper's: RGB the most, EF the least (not the same)"), "{s}");
        // Nothing in a second condition: nothing to say.
        ours.retain(|(_, c), _| c == "new-town-weather");
        assert_eq!(generalisation("new-town-weather", &ours, &BTreeMap::new(), &paper), "");
    }

    fn mjdrive_tasks() -> Vec<&'static str> {
        crate::bench::suite::Task::ALL.iter().map(|t| t.name()).collect()
    }

    #[test]
    fn a_list_of_stages_reads_as_a_sentence() {
        let l = |v: &[&str]| prose_list(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(l(&[]), "");
        assert_eq!(l(&["`a`"]), "`a`");
        assert_eq!(l(&["`a`", "`b`"]), "`a` and `b`");
        assert_eq!(l(&["`a`", "`b`", "`c`"]), "`a`, `b` and `c`");
    }

    #[test]
    fn what_is_left_is_priced_by_the_same_driver_kind_and_condition() {
        let bench = |model: &str, condition: &str| Work::Bench {
            model: model.into(),
            condition: condition.into(),
            repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
        };
        let train = Work::Train { model: "rgb".into(), run: 0 };
        let (nw_ef, nw_rgb, tr_rgb, tr_expert) =
            (bench("ef", "new-town-weather"), bench("rgb", "new-town-weather"), bench("rgb", "training"), bench("expert", "training"));
        let done = [(&nw_ef, 1800.0), (&nw_rgb, 3600.0), (&tr_rgb, 3.0 * 3600.0), (&tr_expert, 360.0), (&train, 7200.0)];
        let (d_nw, d_tr, d_nt, expert_nw, collect) = (
            bench("d", "new-town-weather"),
            bench("d", "training"),
            bench("d", "new-town"),
            bench("expert", "new-town-weather"),
            Work::Collect,
        );
        // A network's benchmark in a measured condition: that condition's mean.
        assert_eq!(price_left(&[(&d_nw, 0.0)], &done, 4), (0.75, 0));
        assert_eq!(price_left(&[(&d_tr, 0.0)], &done, 4), (3.0, 0));
        // Started: less what it has spent, never below nothing.
        assert_eq!(price_left(&[(&d_tr, 3600.0)], &done, 4), (2.0, 0));
        assert_eq!(price_left(&[(&d_tr, 4.0 * 3600.0)], &done, 4), (0.0, 0));
        // An unmeasured condition: every network benchmark's mean; the expert apart.
        assert_eq!(price_left(&[(&d_nt, 0.0)], &done, 4), ((1800.0 + 3600.0 + 3.0 * 3600.0) / 3.0 / 3600.0, 0));
        assert_eq!(price_left(&[(&expert_nw, 0.0)], &done, 4), (0.1, 0));
        assert_eq!(price_left(&[(&train, 0.0), (&collect, 0.0)], &done, 4), (2.0, 1));
        // A stage of one task: a quarter of a whole run of its kind and condition, until
        // a stage of the same task is done; a finished one counts in the coarser classes
        // at its whole-run equivalent (its wall time over its share).
        let piece = |task: &str| Work::Bench {
            model: "ef".into(),
            condition: "training".into(),
            repeat: 0,
            tasks: Some(vec![task.into()]),
            episodes_limit: None,
            avoid_stopping: false,
        };
        let (straight, navigation) = (piece("straight"), piece("navigation"));
        assert_eq!(price_left(&[(&straight, 0.0), (&navigation, 0.0)], &done, 4), (1.5, 0));
        let with_piece = [(&tr_rgb, 3.0 * 3600.0), (&straight, 900.0)];
        assert_eq!(price_left(&[(&straight, 0.0)], &with_piece, 4), (0.25, 0));
        assert_eq!(price_left(&[(&navigation, 0.0)], &with_piece, 4), ((3.0 * 3600.0 + 4.0 * 900.0) / 2.0 / 4.0 / 3600.0, 0));
        assert_eq!(price_left(&[(&d_tr, 0.0)], &with_piece, 4), ((3.0 * 3600.0 + 4.0 * 900.0) / 2.0 / 3600.0, 0));
    }

    /// An episode record as `episodes.jsonl` has it; `moved` sets the drive's km.
    fn record(task: Task, weather: u32, pair: usize, success: bool, moved: f64) -> EpisodeRecord {
        serde_json::from_value(serde_json::json!({
            "index": 0, "id": {"condition": "training", "task": task, "weather": weather, "pair": pair, "repeat": 0},
            "town": "town1", "seed": weather * 100 + pair as u32, "success": success, "ending": if success { "success" } else { "timeout" },
            "route_length": 150.0, "time_budget": 60.0, "duration": 60.0, "frames": 600, "km": moved, "completion": moved * 6.0,
            "events": {"sidewalk": 0, "opposite_lane": 0, "collision_other": 0, "collision_vehicles": 0, "collision_pedestrians": 0},
            "clamped_controls": 0, "replans": 0, "placed": {"vehicles": 0, "pedestrians": 0}
        }))
        .unwrap()
    }

    #[test]
    fn the_standard_error_takes_the_pair_not_the_episode_as_the_unit() {
        // A driver that drives each of 25 pairs alike in both weathers (D without
        // traffic): 50 episodes, 25 draws. Its error is that of 25 episodes.
        let twice: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [4, 14].map(|w| record(Task::Straight, w, p, p < 10, 0.01 * p as f64))).collect();
        let (p, n) = (0.4_f64, 25.0);
        assert!((clustered_se(&twice) - (p * (1.0 - p) / n * n / (n - 1.0)).sqrt()).abs() < 1e-12, "{}", clustered_se(&twice));
        assert!(clustered_se(&twice) > (p * (1.0 - p) / 50.0_f64).sqrt());
        assert_eq!(alike(&twice), 25);
        // The same rate from 50 different drives: no episode repeats another.
        let apart: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [4, 14].map(|w| record(Task::Straight, w, p, p < 10, 0.01 * p as f64 + f64::from(w)))).collect();
        assert_eq!(alike(&apart), 0);
        // Tasks are strata: every straight drive succeeds and every one-turn one fails, so
        // the all-task mean (50%) has no spread over episodes, where the pooled binomial
        // error would say 5 points.
        let strata: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [record(Task::Straight, 4, p, true, 0.1), record(Task::OneTurn, 4, p, false, 0.01 * p as f64)]).collect();
        assert!(clustered_se(&strata) < 1e-12, "{}", clustered_se(&strata));
        // The two navigation tasks share their pairs: a pair driven alike in both counts
        // once, as a pair driven twice alike in one task does.
        let nav: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [Task::Navigation, Task::NavigationDynamic].map(|t| record(t, 4, p, p < 10, 0.01 * p as f64))).collect();
        let nav_once: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Navigation, 4, p, p < 10, 0.0)).collect();
        assert!((clustered_se(&nav) - clustered_se(&nav_once)).abs() < 1e-12, "{} {}", clustered_se(&nav), clustered_se(&nav_once));
        // One pair: no spread over pairs to estimate; the per-task binomial error.
        assert_eq!(clustered_se(&[record(Task::Straight, 4, 0, true, 0.1)]), 0.0);
        assert!(
            (clustered_se(&[record(Task::Straight, 4, 0, true, 0.1), record(Task::Straight, 14, 0, false, 0.0)]) - 0.5 / 2.0_f64.sqrt())
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn success_is_tabled_per_weather_so_one_failing_weather_shows() {
        let rgb_tr = BTreeMap::from([(1, (100, 28)), (3, (100, 29)), (6, (100, 11)), (8, (100, 28))]);
        let expert_tr = BTreeMap::from([(1, (100, 100)), (3, (100, 100)), (6, (100, 100)), (8, (100, 100))]);
        let rgb_nw = BTreeMap::from([(4, (100, 34)), (14, (100, 28))]);
        let d_nw = BTreeMap::from([(4, (100, 0))]);
        let rows = vec![
            ("training".to_string(), "Expert".to_string(), &expert_tr),
            ("training".to_string(), "RGB".to_string(), &rgb_tr),
            ("new-town-weather".to_string(), "RGB".to_string(), &rgb_nw),
            ("new-town-weather".to_string(), "D".to_string(), &d_nw),
        ];
        let s = weather_table(&rows);
        assert!(
            s.contains("| training | 1 clear noon | 3 clear after rain | 6 heavy rain noon | 8 clear sunset |\n|---|---|---|---|---|"),
            "{s}"
        );
        assert!(s.contains("| RGB | 28.0 (28 of 100) | 29.0 (29 of 100) | 11.0 (11 of 100) | 28.0 (28 of 100) |"), "{s}");
        assert!(s.contains("| Expert | 100.0 (100 of 100) |"), "{s}");
        // The conditions in their first order; a weather a model has no episodes in: a dash.
        assert!(s.find("| training |") < s.find("| new-town-weather |"), "{s}");
        assert!(s.contains("| new-town-weather | 4 wet cloudy noon | 14 soft rainy sunset |"), "{s}");
        assert!(s.contains("| D | 0.0 (0 of 100) | – |"), "{s}");
        assert_eq!(weather_table(&[]), "");
    }

    #[test]
    fn a_difference_between_models_on_the_same_pairs_takes_its_error_pair_by_pair() {
        // Two models that both succeed on pairs 0-9 of 25 and fail on the rest: each has
        // an error of its own, but what a pair makes easy for one it makes easy for the
        // other, so their difference (0) has none.
        let a: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 4, p, p < 10, 0.01 * p as f64)).collect();
        let b: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 14, p, p < 10, 0.02 * p as f64)).collect();
        assert!(clustered_se(&a) > 0.05);
        assert_eq!(difference_se(&pair_terms(&a), &pair_terms(&b)), Some(0.0));
        // One pair apart: the error of one pair's difference, not of two models' spreads.
        let c: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 14, p, p < 11, 0.0)).collect();
        let d = difference_se(&pair_terms(&a), &pair_terms(&c)).unwrap();
        let (mean, n) = (1.0 / 25.0, 25.0_f64);
        let by_hand = (n / (n - 1.0) * ((1.0 / n - mean / n).powi(2) + 24.0 * (mean / n).powi(2))).sqrt();
        assert!((d - by_hand).abs() < 1e-12 && d < clustered_se(&a).hypot(clustered_se(&c)) / 3.0, "{d} {by_hand}");
        // Other pairs (another town's): nothing to pair.
        let other: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 1, p + 100, p < 10, 0.0)).collect();
        assert_eq!(difference_se(&pair_terms(&a), &pair_terms(&other)), None);
    }

    fn drive(model: &str, condition: &str, repeat: u32, restart: bool, half: bool, machine: usize) -> Drive {
        Drive {
            stage: format!("bench/{model}/{condition}/r{repeat}"),
            model: model.into(),
            condition: condition.into(),
            repeat,
            restart,
            half,
            machine,
        }
    }

    #[test]
    fn runs_driven_from_another_copy_of_the_weights_or_machine_are_named_beside_a_comparison() {
        let drives = [
            drive("rgb", "new-town-weather", 0, false, false, 2),
            drive("rgb", "new-town-weather", 1, false, true, 3),
            drive("rgb", "training", 0, false, true, 3),
            drive("rgb", "new-town-weather", 1, true, true, 3),
        ];
        assert_eq!(drive_words(&drives, "rgb", "training", false, None, 3), "the half-precision copy on machine 3");
        assert_eq!(
            drive_words(&drives, "rgb", "new-town-weather", false, None, 3),
            "r0 the float32 checkpoint on machine 2, r1 the half-precision copy on machine 3"
        );
        // The ablation's repeat alone: the same copy and machine as the rule's run.
        assert_eq!(
            drive_words(&drives, "rgb", "new-town-weather", false, Some(&[1]), 3),
            drive_words(&drives, "rgb", "new-town-weather", true, Some(&[1]), 3)
        );
        assert_eq!(drive_kinds(&drives, "rgb", "new-town-weather", false, None).len(), 2);
        // One machine in the stage table: it goes unsaid; nothing driven: nothing said.
        assert_eq!(drive_words(&drives, "rgb", "training", false, None, 1), "the half-precision copy");
        assert_eq!(drive_words(&drives, "d", "training", false, None, 3), "");
        // Beside the loss from training to the headline, where the two columns differ.
        let mut ours = BTreeMap::new();
        let mut runs = BTreeMap::new();
        for (m, c) in [("rgb", "training"), ("rgb", "new-town-weather"), ("d", "training"), ("d", "new-town-weather")] {
            ours.insert((m.to_string(), c.to_string()), (20.0, 2.0));
            runs.insert(
                (m.to_string(), c.to_string()),
                if m == "rgb" { drive_words(&drives, m, c, false, None, 3) } else { "the float32 checkpoint on machine 1".to_string() },
            );
        }
        let s = generalisation("new-town-weather", &ours, &runs, &BTreeMap::new());
        assert!(
            s.contains(
                "differ in more than the town and weather for RGB (training: the half-precision copy on machine 3; new-town-weather: r0 \
            the float32 checkpoint on machine 2, r1 the half-precision copy on machine 3)"
            ),
            "{s}"
        );
        assert!(!s.contains("D (training"), "{s}");
        let same: BTreeMap<_, _> = runs.keys().map(|k| (k.clone(), "the float32 checkpoint".to_string())).collect();
        assert!(!generalisation("new-town-weather", &ours, &same, &BTreeMap::new()).contains("differ in more than"));
    }
}
