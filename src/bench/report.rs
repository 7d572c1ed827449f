//! Results of a run: metrics per condition and task (pure functions over the episode
//! records), `results.json` with provenance, `summary.md` laid out like the paper's
//! Tables III and IV, `report.png`, comparisons between runs and with the paper, and
//! the regression check against a golden file.

use super::record::{AgentInfo, EpisodeRecord, RunConfig, RunError, read_records};
use super::suite::{Suite, Task};
use crate::episode::metrics::{EventCounts, EventKind, km_per};
use crate::store::write_atomic;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TaskResult {
    pub condition: String,
    pub task: Task,
    pub episodes: usize,
    pub successes: usize,
    /// Percent, mean and sample standard deviation over repeats (0 with one repeat).
    pub success_rate: f64,
    pub success_std: f64,
    pub km_driven: f64,
    pub events: EventCounts,
    /// Km per event of each kind; absent when there was none ("more than km_driven").
    pub km_per: BTreeMap<String, Option<f64>>,
    /// Mean share of the route covered.
    pub avg_completion: f64,
    /// Episodes that failed (divergence, bad control) rather than timing out.
    pub failed: usize,
    pub clamped_controls: u32,
}

/// Metrics for one condition and task from its episode records.
pub fn task_result(condition: &str, task: Task, recs: &[&EpisodeRecord]) -> TaskResult {
    let mut by_repeat: BTreeMap<u32, (usize, usize)> = BTreeMap::new();
    let mut events = EventCounts::default();
    let (mut km, mut completion, mut failed, mut clamped) = (0.0, 0.0, 0, 0);
    for r in recs {
        let e = by_repeat.entry(r.id.repeat).or_default();
        e.0 += 1;
        e.1 += r.success as usize;
        events.add(&r.events);
        km += r.km;
        completion += r.completion;
        failed += r.ending.starts_with("failed") as usize;
        clamped += r.clamped_controls;
    }
    let rates: Vec<f64> = by_repeat.values().map(|(n, s)| 100.0 * *s as f64 / *n as f64).collect();
    let mean = if rates.is_empty() { 0.0 } else { rates.iter().sum::<f64>() / rates.len() as f64 };
    let std = if rates.len() < 2 { 0.0 } else { (rates.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / (rates.len() - 1) as f64).sqrt() };
    let km_per = EventKind::ALL.iter().map(|&k| (k.name().to_string(), km_per(km, events.get(k)))).collect();
    TaskResult {
        condition: condition.to_string(),
        task,
        episodes: recs.len(),
        successes: recs.iter().filter(|r| r.success).count(),
        success_rate: mean,
        success_std: std,
        km_driven: km,
        events,
        km_per,
        avg_completion: if recs.is_empty() { 0.0 } else { completion / recs.len() as f64 },
        failed,
        clamped_controls: clamped,
    }
}

/// Per condition and task, in the run's order.
pub fn results(cfg: &RunConfig, recs: &[EpisodeRecord]) -> Vec<TaskResult> {
    let mut out = Vec::new();
    for c in &cfg.conditions {
        for &t in &cfg.tasks {
            let mine: Vec<&EpisodeRecord> = recs.iter().filter(|r| &r.id.condition == c && r.id.task == t).collect();
            if !mine.is_empty() {
                out.push(task_result(c, t, &mine));
            }
        }
    }
    out
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Provenance {
    pub git_revision: String,
    pub suite_file: String,
    pub suite_hash: String,
    pub seed_rule: String,
    pub mujoco: String,
    pub libtorch: String,
    pub machine: String,
    pub written_unix_s: u64,
}

impl Provenance {
    pub fn now(suite: &Suite, cfg: &RunConfig) -> Provenance {
        Provenance {
            git_revision: crate::provenance::GIT_REVISION.to_string(),
            suite_file: crate::store::repo_relative(&suite.source),
            suite_hash: cfg.suite_hash.clone(),
            seed_rule: "fnv1a(\"{version}/{town}/{task}/w{weather}/p{pair}/r{repeat}\")".into(),
            mujoco: crate::sim::MUJOCO_VERSION.into(),
            libtorch: crate::provenance::libtorch_version(),
            machine: crate::provenance::machine(),
            written_unix_s: std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Results {
    pub suite_version: String,
    pub config: RunConfig,
    /// True only when every episode of the whole suite plan (no shard, no limit) is in.
    pub complete: bool,
    pub episodes_planned: usize,
    pub episodes_done: usize,
    pub results: Vec<TaskResult>,
    /// The driver: privileged or not, its rig, the hashes of its model files, device.
    pub agent: AgentInfo,
    pub provenance: Provenance,
    /// The first few failed episodes (divergence, a non-finite control, a render error)
    /// as "episode: reason", so a run whose driver is broken says so in its summary.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub failed_examples: Vec<String>,
}

impl Results {
    /// Episodes that failed (as opposed to timing out or succeeding).
    pub fn failed(&self) -> usize {
        self.results.iter().map(|r| r.failed).sum()
    }
}

/// How many failed episodes `Results::failed_examples` names.
const FAILED_EXAMPLES: usize = 3;

pub fn make_results(suite: &Suite, cfg: &RunConfig, planned: usize, recs: &[EpisodeRecord], agent: &AgentInfo) -> Results {
    Results {
        agent: agent.clone(),
        suite_version: suite.version.clone(),
        config: cfg.clone(),
        complete: recs.len() == planned && cfg.shard.is_none() && cfg.episodes_limit.is_none(),
        episodes_planned: planned,
        episodes_done: recs.len(),
        results: results(cfg, recs),
        provenance: Provenance::now(suite, cfg),
        failed_examples: recs
            .iter()
            .filter(|r| r.ending.starts_with("failed"))
            .take(FAILED_EXAMPLES)
            .map(|r| format!("{}: {}", r.id.key(), r.ending))
            .collect(),
    }
}

fn km_text(km: f64, per: Option<f64>) -> String {
    match per {
        Some(x) => format!("{x:.2}"),
        None => format!("> {km:.2}"),
    }
}

/// `summary.md`: success rates like the paper's Table III (tasks by condition), and
/// infractions of the dynamic task like Table IV.
pub fn summary_md(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Benchmark results: {} ({})\n", r.suite_version, r.config.agent);
    if !r.complete {
        let why = match (r.config.shard, r.config.episodes_limit) {
            (Some((i, n)), _) => format!("shard {i}/{n}; merge the shards with `bench merge`"),
            (_, Some(k)) => format!("at most {k} episodes per condition and task (--episodes-limit)"),
            _ => "the run was interrupted".into(),
        };
        let _ = writeln!(
            s,
            "**PARTIAL: {} of {} planned episodes; {why}. These are not suite results.**\n",
            r.episodes_done, r.episodes_planned
        );
    }
    let failed = r.failed();
    if failed > 0 {
        let _ = writeln!(
            s,
            "**FAILED: {failed} of {} episodes failed (not timeouts), e.g. {}. Their rows count as unsuccessful; `episodes.jsonl` has every \
                reason.**\n",
            r.episodes_done,
            r.failed_examples.join("; ")
        );
    }
    let conds: Vec<&String> = r.config.conditions.iter().collect();
    let _ = writeln!(s, "## Success rate (%), mean +- std over {} repeat(s)\n", r.config.repeats);
    let _ = writeln!(s, "| task | {} |", conds.iter().map(|c| c.as_str()).collect::<Vec<_>>().join(" | "));
    let _ = writeln!(s, "|---|{}", "---|".repeat(conds.len()));
    for t in &r.config.tasks {
        let cells: Vec<String> = conds
            .iter()
            .map(|c| {
                r.results
                    .iter()
                    .find(|x| &&x.condition == c && x.task == *t)
                    .map_or("-".into(), |x| format!("{:.1} +- {:.1} ({}/{})", x.success_rate, x.success_std, x.successes, x.episodes))
            })
            .collect();
        let _ = writeln!(s, "| {} | {} |", t.name(), cells.join(" | "));
    }
    let _ = writeln!(s, "\n## Infractions: km per event (\"> X\" when none happened in X km)\n");
    let _ = writeln!(s, "| condition | task | km driven | sidewalk | opposite lane | vehicles | pedestrians | other | avg completion |");
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|");
    for x in &r.results {
        let k = |n: &str| km_text(x.km_driven, x.km_per.get(n).copied().flatten());
        let _ = writeln!(
            s,
            "| {} | {} | {:.2} | {} | {} | {} | {} | {} | {:.2} |",
            x.condition,
            x.task.name(),
            x.km_driven,
            k("sidewalk"),
            k("opposite_lane"),
            k("collision_vehicles"),
            k("collision_pedestrians"),
            k("collision_other"),
            x.avg_completion
        );
    }
    let _ = writeln!(s, "\n## Notes\n");
    s.push_str(
        "- Events follow protocol section 6 (skip / recount / threshold per kind); after an event at frame i\n  \
         testing resumes at i + recount + 1, as CARLA 0.8's metrics.py does. On purpose we differ from\n  \
         CARLA 0.8's metric code: for frames i < skip the rise is measured from frame 0 (CARLA's negative index\n  \
         wrapped to the episode's end), and every kind has its own recount jump (CARLA's off-road and\n  \
         opposite-lane counters shared one).\n\
         - Collisions are measured and counted in every task; CARLA counted them only in the dynamic task (compare\n  \
         the navigation-dynamic rows with the paper).\n\
         - Km driven is the sum of frame-to-frame 2D distances. Success: within the suite's radius of the goal before\n  \
         the budget (route at the suite's speed plus its extra seconds). Collisions do not end an episode.\n",
    );
    let p = &r.provenance;
    let a = &r.agent;
    let models: Vec<String> = a.models.iter().map(|m| format!("{} (fnv1a64 {}, {} bytes)", m.path, m.fnv1a64, m.bytes)).collect();
    let _ = writeln!(
        s,
        "\n## Provenance\n\n- agent: {} ({}); sees: {}\n- models: {}\n- git revision: {}\n- suite: {} (hash {})\n- seeds: {}\n- MuJoCo {}; libtorch \
            {} on {:?} with {} torch thread(s) per worker\n- machine: {}",
        a.name,
        if a.privileged { "privileged: reads the world and route" } else { "not privileged: sees only its sensors, speed and command" },
        if a.rig.is_empty() { "no cameras".to_string() } else { format!("{} ({:?})", a.rig.cameras.join(", "), a.rig.images) },
        if models.is_empty() { "none".to_string() } else { models.join("; ") },
        p.git_revision,
        p.suite_file,
        p.suite_hash,
        p.seed_rule,
        p.mujoco,
        p.libtorch,
        a.device,
        a.torch_threads,
        p.machine
    );
    s
}

/// Writes results.json, summary.md and README.md into the run folder.
pub fn write_reports(dir: &Path, r: &Results) -> Result<(), RunError> {
    let json = serde_json::to_string_pretty(r).map_err(|e| RunError::Io { path: dir.display().to_string(), msg: e.to_string() })?;
    write_atomic(&dir.join("results.json"), json.as_bytes())?;
    write_atomic(&dir.join("summary.md"), summary_md(r).as_bytes())?;
    let readme = format!(
        "# mjdrive run\n\nMade by `bench run` ({} on {}, agent {}).\n\n- `run.json`: what the run covers (compared when it resumes).\n- \
            `episodes.jsonl`: one JSON record per finished episode, appended as they finish.\n- `frames/<episode>.csv`: each episode's \
            per-frame log (columns in the mjdrive README).\n- `results.json`: metrics per condition and task, with provenance, aggregated \
            from the records in `episodes.jsonl`; `bench report --verify DIR` recomputes every metric from `frames/` and fails on any \
            difference.\n- `summary.md`: the tables.\n- `report.png`: success per task and condition; every trajectory on its town map with \
            its events.\n",
        r.suite_version, r.provenance.machine, r.config.agent
    );
    Ok(write_atomic(&dir.join("README.md"), readme.as_bytes())?)
}

/// Recomputes a run folder from its per-frame logs: each episode's km, events, frames,
/// duration, success and completion from `frames/<key>.csv` against its record in
/// `episodes.jsonl`, then every metric of `results.json` from the recomputed records.
/// Returns the differences (empty: the folder is consistent).
pub fn verify(dir: &Path, suite: &Suite) -> Result<Vec<String>, RunError> {
    use crate::episode::metrics::km_driven;
    use crate::episode::parse_frames_csv;
    let rd = |p: &Path| std::fs::read_to_string(p).map_err(|e| RunError::Io { path: p.display().to_string(), msg: e.to_string() });
    let stored = load(dir)?;
    let mut recs = read_records(&dir.join("episodes.jsonl"))?;
    recs.sort_by_key(|r| r.index);
    let mut out = Vec::new();
    let mut again = Vec::new();
    for r in &recs {
        let p = dir.join("frames").join(format!("{}.csv", r.id.key()));
        let log = parse_frames_csv(&rd(&p)?).map_err(|msg| RunError::Io { path: p.display().to_string(), msg })?;
        let mut x = r.clone();
        x.km = km_driven(&log);
        x.events = EventCounts::of(&log);
        x.frames = log.len();
        x.duration = log.last().map_or(0.0, |f| f.time);
        x.success = log.last().is_some_and(|f| f.goal_distance <= suite.success_radius);
        let remaining = log.last().map_or(r.route_length, |f| f.remaining);
        x.completion = if x.success { 1.0 } else { (1.0 - remaining / r.route_length.max(1e-9)).clamp(0.0, 1.0) };
        for d in crate::store::field_differences(r, &x) {
            out.push(format!("{}: {}", r.id.key(), d.replace(" here, ", " in episodes.jsonl, ").replace(" asked", " from frames/")));
        }
        again.push(x);
    }
    let planned = stored.episodes_planned;
    let fresh = make_results(suite, &stored.config, planned, &again, &stored.agent);
    out.extend(diff(&stored.results, &fresh.results).into_iter().map(|d| format!("results.json {d}")));
    if stored.episodes_done != again.len() {
        out.push(format!("results.json episodes_done: {} -> {} records", stored.episodes_done, again.len()));
    }
    Ok(out)
}

/// Writes a run's reports (results.json, summary.md, README.md, report.png) from its
/// records, and returns the results.
pub fn finish(
    dir: &Path,
    suite: &Suite,
    cfg: &RunConfig,
    planned: usize,
    recs: &[EpisodeRecord],
    agent: &AgentInfo,
) -> Result<Results, RunError> {
    let res = make_results(suite, cfg, planned, recs, agent);
    write_reports(dir, &res)?;
    let cells: Vec<super::plot::Cell> = res.results.iter().map(|r| (r.condition.as_str(), r.task, r.successes, r.episodes)).collect();
    super::plot::write_report_png(dir, suite, cfg, recs, &cells)?;
    Ok(res)
}

/// A run folder's results.json.
pub fn load(dir: &Path) -> Result<Results, RunError> {
    load_file(&dir.join("results.json"))
}

/// The metrics of `res` that differ from a golden results.json (empty: all match).
pub fn check_golden(golden: &Path, res: &Results) -> Result<Vec<String>, RunError> {
    let g = load_file(golden)?;
    Ok(diff(&g.results, &res.results))
}

/// A results.json by its path (`load` takes the run folder).
pub fn load_file(p: &Path) -> Result<Results, RunError> {
    let text = std::fs::read_to_string(p).map_err(|e| RunError::Io { path: p.display().to_string(), msg: e.to_string() })?;
    serde_json::from_str(&text).map_err(|e| RunError::Io { path: p.display().to_string(), msg: format!("not a results file: {e}") })
}

/// Refuses runs scored under different suite fingerprints side by side, unless `allow`.
pub fn check_comparable(runs: &[(String, Results)], allow: bool) -> Result<(), RunError> {
    if let Some((n0, r0)) = runs.first() {
        for (n, r) in &runs[1..] {
            if r.config.suite_hash != r0.config.suite_hash && !allow {
                return Err(RunError::Invalid(format!(
                    "{n} was scored under suite {} (fingerprint {}), {n0} under {} ({}): not comparable; pass --allow-mixed-suites to show them \
                        anyway",
                    r.suite_version, r.config.suite_hash, r0.suite_version, r0.config.suite_hash
                )));
            }
        }
    }
    Ok(())
}

/// Success rates of runs side by side, with the paper's numbers for `models` if given.
pub fn compare_table(runs: &[(String, Results)], paper: Option<&PaperTable>, models: &[String]) -> String {
    let mut keys: Vec<(String, Task)> = Vec::new();
    for (_, r) in runs {
        for x in &r.results {
            if !keys.contains(&(x.condition.clone(), x.task)) {
                keys.push((x.condition.clone(), x.task));
            }
        }
    }
    let mut out = String::from("success rate, %:\n");
    let mut head = format!("{:18} {:19}", "condition", "task");
    for (n, r) in runs {
        head.push_str(&format!(" {:>22}", format!("{}{}", n.rsplit('/').next().unwrap_or(n), if r.complete { "" } else { " (partial)" })));
    }
    if paper.is_some() {
        for m in models {
            head.push_str(&format!(" {:>14}", format!("paper {m}")));
        }
    }
    out.push_str(&head);
    out.push('\n');
    for (c, t) in &keys {
        let mut line = format!("{:18} {:19}", c, t.name());
        for (_, r) in runs {
            let cell = r
                .results
                .iter()
                .find(|x| &x.condition == c && x.task == *t)
                .map_or("-".to_string(), |x| format!("{:.1} +- {:.1}", x.success_rate, x.success_std));
            line.push_str(&format!(" {cell:>22}"));
        }
        if let Some(p) = paper {
            for m in models {
                let cell =
                    p.get(&(c.clone(), t.name().to_string(), m.clone())).map_or("-".to_string(), |(a, b)| format!("{a:.1} +- {b:.1}"));
                line.push_str(&format!(" {cell:>14}"));
            }
        }
        out.push_str(&line);
        out.push('\n');
    }
    out
}

/// Differences between two result sets, metric by metric ("condition/task/metric: a -> b").
/// Counts must match exactly, real numbers to 1e-9 relative.
pub fn diff(golden: &[TaskResult], now: &[TaskResult]) -> Vec<String> {
    let mut out = Vec::new();
    let key = |t: &TaskResult| format!("{}/{}", t.condition, t.task.name());
    for g in golden {
        let Some(n) = now.iter().find(|n| key(n) == key(g)) else {
            out.push(format!("{}: missing now", key(g)));
            continue;
        };
        let gv = serde_json::to_value(g).unwrap_or_default();
        let nv = serde_json::to_value(n).unwrap_or_default();
        let mut flat_g = BTreeMap::new();
        let mut flat_n = BTreeMap::new();
        crate::store::flatten("", &gv, &mut flat_g);
        crate::store::flatten("", &nv, &mut flat_n);
        for (k, a) in &flat_g {
            let b = flat_n.get(k).cloned().unwrap_or(serde_json::Value::Null);
            let same = match (a.as_f64(), b.as_f64()) {
                (Some(x), Some(y)) if a.is_f64() || b.is_f64() => (x - y).abs() <= 1e-9 * x.abs().max(y.abs()).max(1.0),
                _ => *a == b,
            };
            if !same {
                out.push(format!("{}/{k}: {a} -> {b}", key(g)));
            }
        }
    }
    for n in now {
        if !golden.iter().any(|g| key(g) == key(n)) {
            out.push(format!("{}: new, not in the golden file", key(n)));
        }
    }
    out
}

/// The paper's success rates (configs/paper/success_rates.csv): (condition, task, model)
/// -> (mean, std). Task names are mapped to ours.
pub type PaperTable = BTreeMap<(String, String, String), (f64, f64)>;

pub fn paper_success(path: &Path) -> Result<PaperTable, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = BTreeMap::new();
    for (i, l) in text.lines().enumerate().skip(1) {
        let v: Vec<&str> = l.split(',').collect();
        if v.len() != 5 {
            return Err(format!("{}: line {}: expected condition,task,model,mean,std", path.display(), i + 1));
        }
        let num = |s: &str| s.trim().parse::<f64>().map_err(|_| format!("{}: line {}: '{s}' is not a number", path.display(), i + 1));
        let task = v[1].replace('_', "-");
        out.insert((v[0].replace('_', "-"), task, v[2].to_string()), (num(v[3])?, num(v[4])?));
    }
    Ok(out)
}
