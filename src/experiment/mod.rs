//! The paper's whole experiment as one resumable pipeline (`bench experiment`): collect
//! the training set, train the depth estimator, train every CIL variant (each selected
//! by V_P while it trains), run the benchmark, and write the report.
//!
//! The pipeline is a fixed list of stages computed from the config alone. Each stage
//! owns one folder under the experiment folder and has a key (everything its output
//! depends on, with the hashes of the stages it reads) and a hash of that key. A stage
//! that finishes writes `stage.json` with its hash; a later command skips it when the
//! hash still matches, and refuses (naming the differing fields) when it does not, so a
//! changed config never silently mixes outputs. A stage killed half-way has no
//! `stage.json` and is resumed by the same command, through the resume of the command
//! it wraps (`bench collect`, `bench train-depth`, `bench train`, `bench run`), which
//! in turn refuse a folder made with other settings. Stages run in an order that puts
//! each model's headline benchmark right after its training, so a partial experiment
//! already answers the headline question for the models it has.

pub mod report;

use crate::actors::TrafficCounts;
use crate::agents::spec::{AgentOptions, AgentSpec};
use crate::bench::runner::{self, RunConfig};
use crate::bench::suite::Suite;
use crate::learn::depth::{DepthConfig, DepthModel, DepthSource};
use crate::learn::net::Variant;
use crate::learn::train::{self, TrainConfig};
use crate::store::{fnv, write_atomic};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    #[error("{0}")]
    Config(String),
    #[error("stage {stage}: {msg}")]
    Stage { stage: String, msg: String },
    #[error(
        "stage {stage}: {dir} holds the output of another config (stage.json differs in {fields}); move the folder away to redo the stage"
    )]
    Changed { stage: String, dir: String, fields: String },
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
}

fn stage_err(stage: &str, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::Stage { stage: stage.to_string(), msg: e.to_string() }
}

/// `configs/experiments/*.toml`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    pub name: String,
    /// The benchmark suite (name or path) of every drive: validation and benchmark.
    #[serde(default = "default_suite")]
    pub suite: String,
    /// Sun shadows in the data and in every drive.
    #[serde(default = "yes")]
    pub shadows: bool,
    /// Worker threads of the benchmark runs; 0 is one per core.
    #[serde(default)]
    pub jobs: usize,
    pub data: DataPlan,
    /// The monocular depth estimator, needed by the estimated-depth variants.
    #[serde(default)]
    pub depth: Option<DepthPlan>,
    pub train: TrainPlan,
    /// Benchmark runs in order of priority; a (model, condition, repeat) listed twice
    /// runs once.
    #[serde(default)]
    pub benchmark: Vec<BenchPlan>,
    pub report: ReportPlan,
}

fn default_suite() -> String {
    "corl2017".into()
}

fn yes() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataPlan {
    pub town: String,
    pub weathers: Vec<u32>,
    pub hours: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_vehicles")]
    pub vehicles: usize,
    #[serde(default = "default_pedestrians")]
    pub pedestrians: usize,
    /// Collection workers (the data does not depend on it).
    #[serde(default = "one")]
    pub jobs: usize,
}

fn default_vehicles() -> usize {
    30
}

fn default_pedestrians() -> usize {
    50
}

fn one() -> usize {
    1
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthPlan {
    /// A `bench train-depth` config.
    pub config: PathBuf,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainPlan {
    /// A `bench train` config; its `[driving]` table selects each run's checkpoint by V_P.
    pub config: PathBuf,
    /// Variants, in the order they are trained (`learn::net::Variant` names).
    pub models: Vec<String>,
    /// Training runs per model, seeded config seed + run; the benchmark drives the run
    /// of highest V_P (the paper trains five and keeps the best).
    #[serde(default = "one_u32")]
    pub runs: u32,
    /// Torch threads while training (default: libtorch's, one per core).
    #[serde(default)]
    pub threads: Option<usize>,
}

fn one_u32() -> u32 {
    1
}

fn is_zero(x: &u32) -> bool {
    *x == 0
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchPlan {
    pub condition: String,
    /// Trained variants or `expert`.
    pub models: Vec<String>,
    /// Repeats first_repeat..first_repeat + repeats, each its own stage.
    #[serde(default = "one_u32")]
    pub repeats: u32,
    /// The first repeat (default 0). An ablation planned at a later repeat is paired with
    /// the protocol's run of that repeat: the same episodes, and, where the later
    /// repeats run on one machine from one copy of the weights, the same machine and
    /// weights as well (`bench/MODEL/CONDITION/rK` of an earlier machine may have driven
    /// the float32 checkpoint on another CPU kind).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_repeat: u32,
    /// Only these tasks (default: the suite's), and at most this many episodes per
    /// task: a slice, for pilots and tests (its runs are marked partial).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tasks: Option<Vec<String>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes_limit: Option<usize>,
    /// The learned drivers with the released agent's restart rule as well
    /// (`cil:DIR+avoid-stopping`), an ablation the protocol's rules leave out; its stages
    /// are `bench/MODEL+avoid-stopping/...` and the report sets them beside the plain
    /// runs of the same repeats.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub avoid_stopping: bool,
    /// A stage per task instead of one per repeat (`bench/MODEL/CONDITION/rK/TASK`):
    /// Town 1's routes make a training-condition run of a driver that times out about
    /// four hours, over the two a stage may take. The episodes are the same either way
    /// (each is seeded by its own id); the report pools a repeat once all its tasks are
    /// done.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub stage_per_task: bool,
}

impl BenchPlan {
    pub fn repeat_range(&self) -> std::ops::Range<u32> {
        self.first_repeat..self.first_repeat + self.repeats
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReportPlan {
    /// Where the report is written (committed: small files only).
    pub dir: PathBuf,
    /// The paper's published tables (`configs/paper`).
    #[serde(default = "default_paper")]
    pub paper: PathBuf,
    /// Models whose benchmarked checkpoint the report keeps, in half precision, as a
    /// `cil:` folder (`models/<model>/`), when it is under `max_model_mb`.
    #[serde(default)]
    pub models: Vec<String>,
    #[serde(default = "default_max_mb")]
    pub max_model_mb: f64,
}

fn default_max_mb() -> f64 {
    20.0
}

fn default_paper() -> PathBuf {
    PathBuf::from("configs/paper")
}

pub const EXPERT: &str = "expert";

impl ExperimentConfig {
    /// Reads and checks a config; every error names the file and the field.
    pub fn load(path: &Path) -> Result<ExperimentConfig, ExperimentError> {
        let c: ExperimentConfig = crate::store::load_toml(path, ExperimentConfig::validate).map_err(ExperimentError::Config)?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.data.hours.is_finite() && self.data.hours > 0.0) {
            return Err(format!("data.hours must be > 0, got {}", self.data.hours));
        }
        if self.data.weathers.is_empty() {
            return Err("data.weathers is empty".into());
        }
        for w in &self.data.weathers {
            crate::world::Weather::by_id(*w).map_err(|e| format!("data.weathers: {e}"))?;
        }
        if self.data.jobs == 0 {
            return Err("data.jobs must be at least 1".into());
        }
        if self.train.runs == 0 {
            return Err("train.runs must be at least 1".into());
        }
        if self.train.threads == Some(0) {
            return Err("train.threads must be at least 1".into());
        }
        let mut seen = vec![];
        for m in &self.train.models {
            let v = Variant::parse(m).map_err(|e| format!("train.models: {e}"))?;
            if v.estimated && self.depth.is_none() {
                return Err(format!("train.models: '{m}' needs a depth estimator, but there is no [depth] table"));
            }
            if seen.contains(m) {
                return Err(format!("train.models: '{m}' is listed twice"));
            }
            seen.push(m.clone());
        }
        if let Some(m) = self.report.models.iter().find(|m| !self.train.models.contains(m)) {
            return Err(format!("report.models: '{m}' is not trained (train.models)"));
        }
        let suite = Suite::resolve(&self.suite).map_err(|e| format!("suite: {e}"))?;
        // (model, condition, avoid_stopping, repeat) -> (block, tasks, episodes_limit,
        // stage_per_task) of the first block that plans that run.
        type Planned<'a> = (usize, &'a Option<Vec<String>>, Option<usize>, bool);
        let mut split: std::collections::BTreeMap<(&str, &str, bool, u32), Planned> = std::collections::BTreeMap::new();
        for (i, b) in self.benchmark.iter().enumerate() {
            suite.condition(&b.condition).map_err(|e| format!("benchmark[{i}].condition: {e}"))?;
            RunConfig::new(&suite, &self.suite, &b.condition, b.tasks.as_deref(), 1, EXPERT, b.episodes_limit, None)
                .map_err(|e| format!("benchmark[{i}]: {e}"))?;
            if b.repeats == 0 {
                return Err(format!("benchmark[{i}].repeats must be at least 1"));
            }
            if let Some(m) = b.models.iter().find(|m| m.as_str() != EXPERT && !self.train.models.contains(m)) {
                return Err(format!("benchmark[{i}].models: '{m}' is neither trained (train.models) nor '{EXPERT}'"));
            }
            if b.avoid_stopping && b.models.iter().any(|m| m == EXPERT) {
                return Err(format!(
                    "benchmark[{i}].avoid_stopping: '{EXPERT}' has no speed branch for the rule to read (list learned models only)"
                ));
            }
            if b.first_repeat > 0 && i == 0 {
                return Err(
                    "benchmark[0].first_repeat: the headline starts at repeat 0, which its trajectory pages read (start a later block \
                    further on)"
                        .into(),
                );
            }
            // Blocks may overlap (a repeats = 2 block repeats the headline's r0), but only
            // where they plan the same stage: one run folder cannot hold two slices.
            for m in &b.models {
                for r in b.repeat_range() {
                    let k = (m.as_str(), b.condition.as_str(), b.avoid_stopping, r);
                    let here = (i, &b.tasks, b.episodes_limit, b.stage_per_task);
                    if let Some(&(j, tasks, limit, per_task)) = split.get(&k) {
                        let differs: Vec<&str> = [
                            ("tasks", *tasks != b.tasks),
                            ("episodes_limit", limit != b.episodes_limit),
                            ("stage_per_task", per_task != b.stage_per_task),
                        ]
                        .iter()
                        .filter(|x| x.1)
                        .map(|x| x.0)
                        .collect();
                        if !differs.is_empty() {
                            return Err(format!(
                                "benchmark[{i}]: '{m}' on {} repeat {r}{} is already planned by benchmark[{j}] with other {}; a run is planned once \
                                    (drop one block or give it other repeats)",
                                b.condition,
                                if b.avoid_stopping { " with avoid_stopping" } else { "" },
                                differs.join(" and ")
                            ));
                        }
                    } else {
                        split.insert(k, here);
                    }
                }
            }
            if b.stage_per_task && i == 0 {
                return Err(
                    "benchmark[0].stage_per_task: the headline's trajectory pages read one run folder per repeat (split a later block)"
                        .into(),
                );
            }
        }
        Ok(())
    }
}

/// A benchmark stage's driver as its folder and the report name it: the model, and
/// `+avoid-stopping` with the released agent's restart rule.
pub fn driver_label(model: &str, avoid_stopping: bool) -> String {
    if avoid_stopping { format!("{model}+avoid-stopping") } else { model.to_string() }
}

/// What one stage does.
#[derive(Debug, Clone, PartialEq)]
pub enum Work {
    Collect,
    Depth,
    Train { model: String, run: u32 },
    Bench { model: String, condition: String, repeat: u32, tasks: Option<Vec<String>>, episodes_limit: Option<usize>, avoid_stopping: bool },
}

/// One step of the pipeline: its folder, its key and the key's hash.
#[derive(Debug, Clone)]
pub struct Stage {
    pub name: String,
    /// The stage's folder relative to the experiment folder; the report keeps its
    /// files under the same relative path.
    pub rel: PathBuf,
    pub dir: PathBuf,
    pub work: Work,
    pub key: serde_json::Value,
    pub hash: String,
}

/// `stage.json`: what a finished stage was made from, and what it cost.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageRecord {
    pub stage: String,
    pub hash: String,
    pub key: serde_json::Value,
    /// Wall seconds of the commands that worked on it (a killed command's part is lost).
    pub wall_s: f64,
    pub finished_unix_s: u64,
    pub git_revision: String,
    pub machine: String,
}

fn hash_of(key: &serde_json::Value) -> String {
    format!("{:016x}", fnv(&key.to_string()))
}

/// The stages of `cfg` under `out`, in the order they run.
pub struct Plan {
    pub stages: Vec<Stage>,
    /// The resolved training configs, per model and run (the run's seed applied).
    train: Vec<(String, u32, TrainConfig)>,
    depth: Option<DepthConfig>,
}

impl Plan {
    pub fn new(cfg: &ExperimentConfig, out: &Path) -> Result<Plan, ExperimentError> {
        let suite = Suite::resolve(&cfg.suite).map_err(|e| ExperimentError::Config(format!("suite: {e}")))?;
        let town = crate::town::Town::resolve(&cfg.data.town).map_err(|e| ExperimentError::Config(format!("data.town: {e}")))?;
        // The key names the town file relative to the repository, so that a checkout
        // elsewhere computes the same hashes and continues from the committed report.
        let mut collect = collect_config(cfg, &town.source);
        collect.town = crate::store::repo_relative(Path::new(&town.source));
        let mut stages = vec![];
        let data_key = serde_json::json!({ "collect": collect });
        let data_hash = hash_of(&data_key);
        stages.push(Stage {
            name: "collect".into(),
            rel: "data".into(),
            dir: out.join("data"),
            work: Work::Collect,
            key: data_key,
            hash: data_hash.clone(),
        });
        let depth = cfg
            .depth
            .as_ref()
            .map(|d| DepthConfig::load(&d.config).map_err(|e| ExperimentError::Config(format!("depth.config: {e}"))))
            .transpose()?;
        let depth_stage = depth.as_ref().map(|d| {
            let key = serde_json::json!({ "config": d, "data": data_hash });
            Stage { name: "depth".into(), rel: "depth".into(), dir: out.join("depth"), work: Work::Depth, hash: hash_of(&key), key }
        });
        let base = crate::bench::select::load_train_config(&cfg.train.config)
            .map_err(|e| ExperimentError::Config(format!("train.config: {e}")))?;
        let mut train_cfgs = vec![];
        let mut trained: std::collections::BTreeMap<String, Vec<String>> = Default::default();
        // One stage per repeat, or per repeat and task (`stage_per_task`). A whole stage's
        // key has no `tasks` unless its block names some, so the hashes of the runs
        // already done stay as they were before stages could be split.
        let bench_stages = |model: &str, b: &BenchPlan, repeat: u32, trained: &[String]| -> Vec<Stage> {
            let condition = &b.condition;
            let pieces: Vec<Option<Vec<String>>> = if b.stage_per_task {
                let all: Vec<String> = b.tasks.clone().unwrap_or_else(|| suite.tasks.iter().map(|t| t.name().to_string()).collect());
                all.into_iter().map(|t| Some(vec![t])).collect()
            } else {
                vec![b.tasks.clone()]
            };
            pieces
                .into_iter()
                .map(|tasks| {
                    let mut key = serde_json::json!({
                        "model": model, "trained": trained, "condition": condition, "repeat": repeat,
                        "suite": cfg.suite, "suite_hash": suite.fingerprint(), "shadows": cfg.shadows,
                    });
                    if tasks.is_some() || b.episodes_limit.is_some() {
                        key["tasks"] = serde_json::json!(tasks);
                        key["episodes_limit"] = serde_json::json!(b.episodes_limit);
                    }
                    if b.avoid_stopping {
                        key["avoid_stopping"] = serde_json::json!(true);
                    }
                    let driver = driver_label(model, b.avoid_stopping);
                    let mut rel = Path::new("bench").join(&driver).join(condition).join(format!("r{repeat}"));
                    let mut name = format!("bench/{driver}/{condition}/r{repeat}");
                    if let (true, Some([t])) = (b.stage_per_task, tasks.as_deref()) {
                        rel = rel.join(t);
                        name = format!("{name}/{t}");
                    }
                    let work = Work::Bench {
                        model: model.into(),
                        condition: condition.clone(),
                        repeat,
                        tasks,
                        episodes_limit: b.episodes_limit,
                        avoid_stopping: b.avoid_stopping,
                    };
                    Stage { name, dir: out.join(&rel), rel, work, hash: hash_of(&key), key }
                })
                .collect()
        };
        let headline = cfg.benchmark.first();
        // The expert needs no training: its headline run first (seconds).
        if let Some(h) = headline.filter(|h| h.models.iter().any(|m| m == EXPERT)) {
            for r in h.repeat_range() {
                stages.extend(bench_stages(EXPERT, h, r, &[]));
            }
        }
        let mut depth_pending = depth_stage;
        for m in &cfg.train.models {
            let v = Variant::parse(m).map_err(ExperimentError::Config)?;
            if v.estimated
                && let Some(d) = depth_pending.take()
            {
                stages.push(d);
            }
            let mut hashes = vec![];
            for run in 0..cfg.train.runs {
                let mut tc = base.clone();
                tc.seed = base.seed + run as u64;
                let mut key = serde_json::json!({ "variant": m, "config": tc, "data": data_hash });
                if v.estimated {
                    key["depth"] = serde_json::json!(stages.iter().find(|s| s.work == Work::Depth).map(|s| s.hash.clone()));
                }
                let hash = hash_of(&key);
                hashes.push(hash.clone());
                let rel = Path::new("train").join(m).join(format!("run{run}"));
                stages.push(Stage {
                    name: format!("train/{m}/run{run}"),
                    dir: out.join(&rel),
                    rel,
                    work: Work::Train { model: m.clone(), run },
                    key,
                    hash,
                });
                train_cfgs.push((m.clone(), run, tc));
            }
            if let Some(h) = headline.filter(|h| h.models.contains(m)) {
                for r in h.repeat_range() {
                    stages.extend(bench_stages(m, h, r, &hashes));
                }
            }
            trained.insert(m.clone(), hashes);
        }
        if let Some(d) = depth_pending.take() {
            stages.push(d);
        }
        for b in cfg.benchmark.iter().skip(1) {
            for r in b.repeat_range() {
                for m in &b.models {
                    for s in bench_stages(m, b, r, trained.get(m).map_or(&[][..], |v| &v[..])) {
                        if !stages.iter().any(|x| x.name == s.name) {
                            stages.push(s);
                        }
                    }
                }
            }
        }
        Ok(Plan { stages, train: train_cfgs, depth })
    }

    pub fn stage(&self, name: &str) -> Option<&Stage> {
        self.stages.iter().find(|s| s.name == name)
    }

    fn data_dir(&self) -> &Path {
        &self.stages[0].dir
    }

    fn depth_dir(&self) -> Option<&Path> {
        self.stages.iter().find(|s| s.work == Work::Depth).map(|s| s.dir.as_path())
    }
}

fn collect_config(cfg: &ExperimentConfig, town_source: &str) -> crate::collect::CollectConfig {
    crate::collect::CollectConfig {
        town: town_source.to_string(),
        weathers: cfg.data.weathers.clone(),
        hours: cfg.data.hours,
        seed: cfg.data.seed,
        traffic: TrafficCounts { vehicles: cfg.data.vehicles, pedestrians: cfg.data.pedestrians },
        agent: AgentSpec::Expert.to_string(),
        shadows: cfg.shadows,
    }
}

/// The stages whose output `s` reads.
pub fn needs<'a>(plan: &'a Plan, s: &Stage) -> Vec<&'a Stage> {
    let data = &plan.stages[0];
    match &s.work {
        Work::Collect => vec![],
        Work::Depth => vec![data],
        Work::Train { model, .. } => {
            let mut v = vec![data];
            if Variant::parse(model).is_ok_and(|v| v.estimated) {
                v.extend(plan.stages.iter().filter(|x| x.work == Work::Depth));
            }
            v
        }
        Work::Bench { model, .. } => plan.stages.iter().filter(|x| matches!(&x.work, Work::Train { model: m, .. } if m == model)).collect(),
    }
}

/// The kind of a stage, as the report's cost estimate groups them.
pub fn kind(w: &Work) -> &'static str {
    match w {
        Work::Collect => "collect",
        Work::Depth => "depth",
        Work::Train { .. } => "train",
        Work::Bench { .. } => "bench",
    }
}

/// What the report keeps of each finished stage besides its `stage.json`: the small
/// files its numbers rest on, and enough to restore the stage on a machine that does
/// not have the experiment folder (`restore`). The depth estimator's weights (1.6 MB)
/// are kept whole, so the estimated-depth models can be trained later; a CIL model's
/// weights only for `[report] models`, in half precision.
pub fn archived_files(w: &Work) -> &'static [&'static str] {
    match w {
        Work::Collect => &["collect.json", "stats.json"],
        Work::Depth => &["model.json", "log.csv", "loss.png", "depth-eval.json", "last.ot"],
        Work::Train { .. } => &["model.json", "log.csv", "loss.png", "validation.csv", "best.json"],
        Work::Bench { .. } => &["run.json", "episodes.jsonl", "results.json", "summary.md", CARRIED],
    }
}

/// A benchmark stage's record of the machines that worked on it before the one that
/// finished it: each a machine whose session ended (and whose experiment folder was
/// lost) while the stage ran, after the episodes it had finished were archived.
pub const CARRIED: &str = "carried.json";

/// `carried.json`: the episodes of a benchmark stage that ran elsewhere first.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Carried {
    pub stage: String,
    pub hash: String,
    /// Wall seconds spent on the stage up to the snapshot, all machines together.
    pub wall_s: f64,
    /// In the order they ran.
    pub parts: Vec<CarriedPart>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CarriedPart {
    pub episodes: usize,
    /// Flattened, so `carried.json` names the revision and machine beside the count.
    #[serde(flatten)]
    pub by: RunningBy,
}

impl Carried {
    pub fn episodes(&self) -> usize {
        self.parts.iter().map(|p| p.episodes).sum()
    }
}

/// Where the report keeps the finished episodes of a benchmark stage that was running
/// when the report was written (`report::write`), for `restore` to carry to the next
/// machine: a session's end then costs the episodes since the last report, not the
/// stage's hours.
pub fn partial_dir(cfg: &ExperimentConfig, s: &Stage) -> PathBuf {
    cfg.report.dir.join("partial").join(&s.rel)
}

/// The whole lines of a JSONL file that another process may be appending to: read
/// without the repair of a torn last line that `read_jsonl` writes back, which here
/// would cut the writer's line in two.
pub(crate) fn whole_lines(path: &Path) -> Result<String, ExperimentError> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(String::new()),
        Err(e) => return Err(ExperimentError::Config(format!("{}: {e}", path.display()))),
    };
    Ok(text.rfind('\n').map_or(String::new(), |i| text[..=i].to_string()))
}

/// Brings back from the report folder the stages an earlier machine finished, when
/// this experiment folder lacks them (a fresh checkout keeps the committed report but
/// not the git-ignored experiment folder): a stage is restored when the report holds
/// its `stage.json` with the same hash and what later stages need of it. A benchmark
/// run always (its records are kept); the depth estimator always (its weights are
/// kept); a trained model when its half-precision checkpoint is kept or every
/// benchmark that drives it is restored; the data when no stage that reads it is left.
/// Everything else runs again; collection is deterministic, so the data come back
/// bitwise the same. A benchmark stage the report holds only part of (`partial_dir`)
/// comes back with those episodes, to be finished. Returns the names of the restored
/// stages, a part-restored one with how much of it.
pub fn restore(cfg: &ExperimentConfig, plan: &Plan) -> Result<Vec<String>, ExperimentError> {
    let archived = |s: &Stage| -> bool {
        std::fs::read_to_string(cfg.report.dir.join(&s.rel).join("stage.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<StageRecord>(&t).ok())
            .is_some_and(|r| r.hash == s.hash)
    };
    let mut restored = vec![];
    let mut bring = |s: &Stage, extra: &[(PathBuf, &str)]| -> Result<(), ExperimentError> {
        let a = cfg.report.dir.join(&s.rel);
        std::fs::create_dir_all(&s.dir).map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.display())))?;
        for f in archived_files(&s.work) {
            if a.join(f).exists() {
                report::copy_into(&a.join(f), &s.dir.join(f))?;
            }
        }
        for (src, name) in extra {
            report::copy_into(src, &s.dir.join(name))?;
        }
        // stage.json last: a stage is done only with everything in place.
        report::copy_into(&a.join("stage.json"), &s.dir.join("stage.json"))?;
        restored.push(s.name.clone());
        Ok(())
    };
    let local = |s: &Stage| s.dir.join("stage.json").exists();
    let mut carried = vec![];
    let mut done: Vec<String> = plan.stages.iter().filter(|s| local(s)).map(|s| s.name.clone()).collect();
    for s in plan.stages.iter().filter(|s| matches!(s.work, Work::Bench { .. } | Work::Depth)) {
        if !local(s) && archived(s) {
            bring(s, &[])?;
            done.push(s.name.clone());
        } else if !local(s)
            && matches!(s.work, Work::Bench { .. })
            && !s.dir.join("episodes.jsonl").exists()
            && let Some(n) = carry_partial(cfg, s)?
        {
            carried.push(format!("{} ({n} finished episodes of a machine cut off mid-stage)", s.name));
        }
    }
    for s in &plan.stages {
        let Work::Train { model, run } = &s.work else { continue };
        if local(s) || !archived(s) {
            continue;
        }
        let kept = cfg.report.dir.join("models").join(model).join("best.ot");
        let drivers_done =
            plan.stages.iter().filter(|b| matches!(&b.work, Work::Bench { model: m, .. } if m == model)).all(|b| done.contains(&b.name));
        // The kept checkpoint is the benchmarked run's; with several runs only that one
        // comes back with weights.
        let is_best = best_run(&cfg.report.dir, model, cfg.train.runs).0 == *run;
        if kept.exists() && is_best {
            bring(s, &[(kept, "best.ot")])?;
        } else if drivers_done {
            bring(s, &[])?;
        } else {
            continue;
        }
        done.push(s.name.clone());
    }
    let data = &plan.stages[0];
    let readers_done = plan.stages.iter().filter(|s| matches!(s.work, Work::Depth | Work::Train { .. })).all(|s| done.contains(&s.name));
    if !local(data) && archived(data) && readers_done {
        bring(data, &[])?;
    }
    restored.extend(carried);
    Ok(restored)
}

/// Brings a benchmark stage's finished episodes archived from a machine that was cut
/// off while it ran (`partial_dir`) into its folder, for the runner to resume from:
/// the episodes are seeded one by one, so the rest run as they would have there.
/// Returns how many, or None when the report holds none of this stage's hash.
fn carry_partial(cfg: &ExperimentConfig, s: &Stage) -> Result<Option<usize>, ExperimentError> {
    let a = partial_dir(cfg, s);
    let p = a.join(CARRIED);
    let Ok(text) = std::fs::read_to_string(&p) else { return Ok(None) };
    let c: Carried = serde_json::from_str(&text).map_err(|e| stage_err(&s.name, format!("{}: {e}", p.display())))?;
    if c.hash != s.hash {
        return Ok(None);
    }
    let recs = runner::read_records(&a.join("episodes.jsonl")).map_err(|e| stage_err(&s.name, e))?;
    if recs.len() != c.episodes() {
        return Err(stage_err(
            &s.name,
            format!("{} has {} episodes, {} says {}", a.join("episodes.jsonl").display(), recs.len(), p.display(), c.episodes()),
        ));
    }
    std::fs::create_dir_all(&s.dir).map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.display())))?;
    report::copy_into(&a.join("run.json"), &s.dir.join("run.json"))?;
    report::copy_into(&p, &s.dir.join(CARRIED))?;
    write_atomic(&s.dir.join("stage.wall"), format!("{}", c.wall_s).as_bytes())?;
    // Their frame logs stayed on the machine that was cut off: the runner keeps them.
    let keys: String = recs.iter().map(|r| r.id.key() + "\n").collect();
    write_atomic(&s.dir.join(runner::FRAMES_ABSENT), keys.as_bytes()).map_err(|e| stage_err(&s.name, e))?;
    // The episodes last: a folder with them is one the runner resumes.
    report::copy_into(&a.join("episodes.jsonl"), &s.dir.join("episodes.jsonl"))?;
    Ok(Some(recs.len()))
}

/// Where a stage stands.
#[derive(Debug, Clone, PartialEq)]
pub enum State {
    Done(StageRecord),
    /// Its folder exists without `stage.json`: a killed or running stage.
    Started,
    Pending,
}

pub fn state(s: &Stage) -> Result<State, ExperimentError> {
    let p = s.dir.join("stage.json");
    match std::fs::read_to_string(&p) {
        Ok(t) => {
            let r: StageRecord = serde_json::from_str(&t).map_err(|e| stage_err(&s.name, format!("{}: {e}", p.display())))?;
            if r.hash != s.hash {
                let fields = crate::store::field_differences(&r.key, &s.key);
                return Err(ExperimentError::Changed {
                    stage: s.name.clone(),
                    dir: s.dir.display().to_string(),
                    fields: if fields.is_empty() { "its hash".into() } else { fields.join(", ") },
                });
            }
            Ok(State::Done(r))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(if s.dir.exists() { State::Started } else { State::Pending }),
        Err(e) => Err(stage_err(&s.name, format!("{}: {e}", p.display()))),
    }
}

/// What a running pipeline tells its caller.
pub trait Observer: Sync {
    /// Stage `k` of the `n` that will run in this command starts.
    fn stage(&self, k: usize, n: usize, s: &Stage);
    /// Progress within the stage.
    fn progress(&self, done: u64, total: u64, msg: &str);
    /// A line worth keeping in the log.
    fn line(&self, msg: &str);
}

/// How much of the plan one command runs.
#[derive(Debug, Clone, Default)]
pub struct RunLimit {
    /// At most this many stages that need work (None: all).
    pub stages: Option<usize>,
    /// Only stages whose name starts with this.
    pub only: Option<String>,
}

/// The training run of `model` the benchmark drives: the one of highest V_P (the
/// earliest of equals), or run 0 when none was validated by driving.
pub fn best_run(out: &Path, model: &str, runs: u32) -> (u32, Option<f64>) {
    let mut best = (0, None::<f64>);
    for r in 0..runs {
        if let Some(b) = best_of(out, model, r)
            && best.1.is_none_or(|v| b.vp > v)
        {
            best = (r, Some(b.vp));
        }
    }
    best
}

/// The `best.json` of training run `run` of `model` under `out`, if it has one.
pub fn best_of(out: &Path, model: &str, run: u32) -> Option<train::Best> {
    std::fs::read_to_string(out.join("train").join(model).join(format!("run{run}")).join("best.json"))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
}

/// Runs the stages of `plan` that are not done (within `limit`), then rewrites the
/// report. Returns the names of the stages this call finished.
pub fn run(
    cfg: &ExperimentConfig,
    config_path: &Path,
    out: &Path,
    plan: &Plan,
    limit: &RunLimit,
    obs: &dyn Observer,
) -> Result<Vec<String>, ExperimentError> {
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::Config(format!("{}: {e}", out.display())))?;
    for name in restore(cfg, plan)? {
        obs.line(&format!("{name}: restored from {}", cfg.report.dir.display()));
    }
    let mut todo = vec![];
    for s in &plan.stages {
        if limit.only.as_ref().is_some_and(|p| !s.name.starts_with(p.as_str())) {
            continue;
        }
        if !matches!(state(s)?, State::Done(_)) {
            todo.push(s);
        }
    }
    if let Some(k) = limit.stages {
        todo.truncate(k);
    }
    let mut finished = vec![];
    let mut failure = None;
    for (k, s) in todo.iter().enumerate() {
        if let Some(n) = needs(plan, s).into_iter().find(|n| !matches!(state(n), Ok(State::Done(_)))) {
            failure = Some(stage_err(&s.name, format!("needs stage {} first, which is not done", n.name)));
            break;
        }
        obs.stage(k, todo.len(), s);
        let base = spent(s);
        let t0 = std::time::Instant::now();
        let r = with_wall_heartbeat(s, base, t0, || run_stage(cfg, out, plan, s, obs));
        let wall = base + t0.elapsed().as_secs_f64();
        match r {
            Ok(()) => {
                let rec = StageRecord {
                    stage: s.name.clone(),
                    hash: s.hash.clone(),
                    key: s.key.clone(),
                    wall_s: wall,
                    finished_unix_s: now(),
                    git_revision: crate::provenance::GIT_REVISION.into(),
                    machine: crate::provenance::machine(),
                };
                write_atomic(&s.dir.join("stage.json"), serde_json::to_string_pretty(&rec).unwrap_or_default().as_bytes())?;
                let _ = std::fs::remove_file(s.dir.join("stage.wall"));
                let _ = std::fs::remove_file(s.dir.join("stage.by"));
                obs.line(&format!("{}: done in {:.1} min", s.name, wall / 60.0));
                finished.push(s.name.clone());
            }
            Err(e) => {
                if s.dir.exists() {
                    write_atomic(&s.dir.join("stage.wall"), format!("{wall}").as_bytes())?;
                }
                failure = Some(e);
                break;
            }
        }
    }
    // The report shows what there is, also after a failed stage.
    let rep = report::write(cfg, config_path, out, plan);
    if let Some(e) = failure {
        return Err(e);
    }
    rep?;
    Ok(finished)
}

/// How often a running stage records its wall time so far.
const WALL_HEARTBEAT: std::time::Duration = std::time::Duration::from_secs(5);

/// Runs `f` while a thread rewrites the stage's `stage.wall` (`base` plus the time since
/// `t0`) every `WALL_HEARTBEAT`: a kill (a session's end, a reboot) never reaches the
/// error path that writes it, and without this the killed command's hours would vanish
/// from the stage's wall time and from the report's cost figures.
fn with_wall_heartbeat<T>(s: &Stage, base: f64, t0: std::time::Instant, f: impl FnOnce() -> T) -> T {
    let (done, wait) = std::sync::mpsc::channel::<()>();
    std::thread::scope(|scope| {
        scope.spawn(move || {
            let mut by_written = false;
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = wait.recv_timeout(WALL_HEARTBEAT) {
                // The stage makes its folder itself; before that there is nothing to lose.
                if s.dir.exists() {
                    let _ = write_atomic(&s.dir.join("stage.wall"), format!("{}", base + t0.elapsed().as_secs_f64()).as_bytes());
                    if !by_written {
                        by_written =
                            write_atomic(&s.dir.join("stage.by"), serde_json::to_string(&RunningBy::this()).unwrap_or_default().as_bytes())
                                .is_ok();
                    }
                }
            }
        });
        let r = f();
        drop(done);
        r
    })
}

/// `stage.by`: the build and machine of the command running a stage, written as it
/// starts, so that a report written by another process can say who ran its episodes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunningBy {
    pub git_revision: String,
    pub machine: String,
}

impl RunningBy {
    fn this() -> RunningBy {
        RunningBy { git_revision: crate::provenance::GIT_REVISION.into(), machine: crate::provenance::machine() }
    }
}

/// Who runs (or last ran) stage `s`: its `stage.by`, or this build on this machine.
pub(crate) fn running_by(s: &Stage) -> RunningBy {
    std::fs::read_to_string(s.dir.join("stage.by")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_else(RunningBy::this)
}

/// Wall seconds earlier commands spent on a stage that did not finish.
pub(crate) fn spent(s: &Stage) -> f64 {
    std::fs::read_to_string(s.dir.join("stage.wall")).ok().and_then(|t| t.trim().parse().ok()).unwrap_or(0.0)
}

fn now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// The `bench run` config of a benchmark stage, driven by `agent`.
fn run_config(cfg: &ExperimentConfig, suite: &Suite, w: &Work, agent: &str) -> Result<RunConfig, String> {
    let Work::Bench { condition, repeat, tasks, episodes_limit, .. } = w else { return Err("not a benchmark stage".into()) };
    let mut rc =
        RunConfig::new(suite, &cfg.suite, condition, tasks.as_deref(), 1, agent, *episodes_limit, None).map_err(|e| e.to_string())?;
    rc.shadows = cfg.shadows;
    rc.first_repeat = *repeat;
    Ok(rc)
}

/// How far a benchmark stage is: the episodes in its folder and those it runs (None for
/// other stages). Counts whole lines: the stage may be running, appending to them.
pub fn bench_progress(cfg: &ExperimentConfig, s: &Stage) -> Result<Option<(usize, usize)>, ExperimentError> {
    if !matches!(s.work, Work::Bench { .. }) {
        return Ok(None);
    }
    let suite = Suite::resolve(&cfg.suite).map_err(|e| stage_err(&s.name, e))?;
    let rc = run_config(cfg, &suite, &s.work, EXPERT).map_err(|e| stage_err(&s.name, e))?;
    let total = runner::plan(&suite, &rc).map_err(|e| stage_err(&s.name, e))?.len();
    Ok(Some((whole_lines(&s.dir.join("episodes.jsonl"))?.lines().count(), total)))
}

fn run_stage(cfg: &ExperimentConfig, out: &Path, plan: &Plan, s: &Stage, obs: &dyn Observer) -> Result<(), ExperimentError> {
    let e = |x: &dyn std::fmt::Display| stage_err(&s.name, x);
    match &s.work {
        Work::Collect => {
            let town = crate::town::Town::resolve(&cfg.data.town).map_err(|x| e(&x))?;
            let cc = collect_config(cfg, &town.source);
            let entries =
                crate::collect::collect(&cc, &s.dir, cfg.data.jobs, &|done, total| obs.progress(done as u64, total as u64, "frames kept"))
                    .map_err(|x| e(&x))?;
            let st = crate::dataset::stats(&s.dir).map_err(|x| e(&x))?;
            write_atomic(&s.dir.join("stats.json"), serde_json::to_string_pretty(&st).unwrap_or_default().as_bytes())?;
            obs.line(&format!("collect: {} episodes, {} frames = {:.3} h", entries.len(), st.frames, st.frames as f64 / 36_000.0));
        }
        Work::Depth => {
            let dc = plan.depth.as_ref().ok_or_else(|| e(&"no [depth] table"))?;
            crate::learn::depth::train_depth(plan.data_dir(), dc, &s.dir, tch::Device::Cpu, &mut |r| {
                obs.progress(r.iter, dc.iters, &format!("L1 log-depth {:.4}", r.loss))
            })
            .map_err(|x| e(&x))?;
            let (_, held_out) = crate::dataset::split(plan.data_dir()).map_err(|x| e(&x))?;
            if held_out.is_empty() {
                obs.line("depth: no held-out episodes (every tenth) to score the estimator on");
                return Ok(());
            }
            let m = DepthModel::load(&DepthSource::Folder(s.dir.clone())).map_err(|x| e(&x))?;
            let ev = crate::learn::depth::evaluate(&m, &[plan.data_dir().to_path_buf()], false, &mut |d, t| {
                obs.progress(d as u64, t as u64, "held-out files")
            })
            .map_err(|x| e(&x))?;
            write_atomic(&s.dir.join("depth-eval.json"), serde_json::to_string_pretty(&ev).unwrap_or_default().as_bytes())?;
            obs.line(&format!("depth: held-out abs-rel {:.3}", ev.overall.abs_rel));
        }
        Work::Train { model, run } => {
            let v = Variant::parse(model).map_err(|x| e(&x))?;
            let tc = &plan.train.iter().find(|(m, r, _)| m == model && r == run).ok_or_else(|| e(&"not in the plan"))?.2;
            let depth = if v.estimated {
                let d = plan.depth_dir().ok_or_else(|| e(&"needs the depth stage"))?;
                Some(DepthModel::load(&DepthSource::Folder(d.to_path_buf())).map_err(|x| e(&x))?)
            } else {
                None
            };
            if let Some(t) = cfg.train.threads {
                tch::set_num_threads(t as i32);
            }
            let iters = tc.iters;
            let mut drive = |iter: u64, weights: &Path| -> Result<train::DrivingScore, String> {
                let dv = tc.driving.as_ref().ok_or("no driving validation")?;
                let show = |set: &str, done: usize, total: usize| {
                    obs.progress(done as u64, total as u64, &format!("iteration {iter}: driving {set}"))
                };
                let score = crate::bench::select::drive_checkpoint(&s.dir, weights, iter, dv, &AgentOptions::default(), &show)
                    .map_err(|x| x.to_string())?;
                obs.line(&format!("{}: iteration {iter}: {}", s.name, crate::bench::select::score_line(&score)));
                Ok(score)
            };
            let validate: Option<train::Validate> = if tc.driving.is_some() { Some(&mut drive) } else { None };
            train::train(
                &v,
                plan.data_dir(),
                tc,
                &s.dir,
                tch::Device::Cpu,
                depth.as_ref(),
                &mut |r| obs.progress(r.iter, iters, &format!("loss {:.4}, {:.0} samples/s", r.loss, r.samples_per_s)),
                validate,
            )
            .map_err(|x| e(&x))?;
        }
        Work::Bench { model, avoid_stopping, .. } => {
            let suite = Suite::resolve(&cfg.suite).map_err(|x| e(&x))?;
            let spec = if model == EXPERT {
                AgentSpec::Expert
            } else {
                let (r, _) = best_run(out, model, cfg.train.runs);
                AgentSpec::Cil { dir: out.join("train").join(model).join(format!("run{r}")), depth: None, avoid_stopping: *avoid_stopping }
            };
            let rc = run_config(cfg, &suite, &s.work, &spec.to_string()).map_err(|x| e(&x))?;
            let jobs = if cfg.jobs == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { cfg.jobs };
            let r = runner::run_folder(&suite, &rc, &s.dir, jobs, &AgentOptions::default(), &|done, total, ok| {
                obs.progress(done as u64, total as u64, &format!("episodes, {ok} succeeded"))
            })
            .map_err(|x| e(&x))?;
            let line: Vec<String> = r.results.results.iter().map(|t| format!("{} {:.0}%", t.task.name(), t.success_rate)).collect();
            obs.line(&format!("{}: {}", s.name, line.join(", ")));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_cpu() -> ExperimentConfig {
        let root = crate::store::repo_root();
        let mut c = ExperimentConfig::load(&root.join("configs/experiments/paper-cpu.toml")).unwrap();
        c.train.config = root.join(&c.train.config);
        c.depth.as_mut().unwrap().config = root.join(&c.depth.as_ref().unwrap().config);
        c
    }

    #[test]
    fn the_paper_cpu_plan_benchmarks_each_model_right_after_its_training() {
        let p = Plan::new(&paper_cpu(), Path::new("x")).unwrap();
        let names: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names.len(), 32);
        assert_eq!(
            names[..5],
            ["collect", "bench/expert/new-town-weather/r0", "train/ef/run0", "bench/ef/new-town-weather/r0", "train/rgb/run0"]
        );
        let depth = names.iter().position(|n| *n == "depth").unwrap();
        assert_eq!(names[depth + 1], "train/est-d/run0");
        // The headline's repeats come before the ablation outside the protocol, so a run
        // cut short loses the ablation first.
        assert_eq!(
            names[names.len() - 6..names.len() - 3],
            ["bench/ef/new-town-weather/r1", "bench/rgb/new-town-weather/r1", "bench/d/new-town-weather/r1"]
        );
        // Every stage's folder and hash are its own.
        let mut hashes: Vec<&str> = p.stages.iter().map(|s| s.hash.as_str()).collect();
        hashes.sort();
        hashes.dedup();
        assert_eq!(hashes.len(), 32);
        // No key holds where the repository is: a checkout elsewhere (CI's clean clone)
        // must compute the same hashes to continue from the committed report.
        let root = crate::store::repo_root().canonicalize().unwrap();
        assert!(p.stages.iter().all(|s| !s.key.to_string().contains(root.to_str().unwrap())), "a stage key names {}", root.display());
        assert_eq!(p.stages[0].key["collect"]["town"], "towns/town1.toml");
        // The restart-rule ablation has stages of its own; the plain runs keep the hashes
        // of the runs already done (results/paper-cpu/stages.csv), which adding it to the
        // config must not make stale.
        // It runs repeat 1's episodes (`first_repeat`), paired with the protocol's r1.
        let at = names.iter().position(|n| *n == "bench/ef+avoid-stopping/new-town-weather/r1").unwrap();
        assert_eq!(
            names[at..],
            [
                "bench/ef+avoid-stopping/new-town-weather/r1",
                "bench/rgb+avoid-stopping/new-town-weather/r1",
                "bench/d+avoid-stopping/new-town-weather/r1"
            ]
        );
        assert_eq!(p.stages[at].rel, Path::new("bench/ef+avoid-stopping/new-town-weather/r1"));
        assert_eq!(p.stages[at].key["repeat"], 1);
        assert_eq!(p.stages[at].key["avoid_stopping"], serde_json::json!(true));
        let plain = p.stage("bench/ef/new-town-weather/r0").unwrap();
        assert!(plain.key.get("avoid_stopping").is_none());
        assert_eq!((plain.hash.as_str(), p.stage("train/ef/run0").unwrap().hash.as_str()), ("01b8a49f481a1f1b", "4b60d86fd66e6ff0"));
        // Moving a block in the config reorders its stages without making them stale.
        assert_eq!(p.stage("bench/ef/new-town-weather/r1").unwrap().hash, "4ee2926dd1c75868");
        // The ablation's key is the protocol's r1's, the rule added: the same episodes.
        let mut abl = p.stage("bench/ef+avoid-stopping/new-town-weather/r1").unwrap().key.clone();
        assert_eq!(abl.as_object_mut().unwrap().remove("avoid_stopping"), Some(serde_json::json!(true)));
        assert_eq!(abl, p.stage("bench/ef/new-town-weather/r1").unwrap().key);
        // ef's training-condition run is a stage per task, each with the task in its key
        // and folder; rgb's and d's, run whole before stages could be split, keep their
        // hashes.
        assert_eq!(
            (p.stage("bench/rgb/training/r0").unwrap().hash.as_str(), p.stage("bench/d/training/r0").unwrap().hash.as_str()),
            ("bb91e089cad75b03", "2c6aae8d3f6d2749")
        );
        assert!(p.stage("bench/d/training/r0").unwrap().key.get("tasks").is_none());
        let at = names.iter().position(|n| *n == "bench/ef/training/r0/straight").unwrap();
        assert_eq!(
            names[at..at + 4],
            [
                "bench/ef/training/r0/straight",
                "bench/ef/training/r0/one-turn",
                "bench/ef/training/r0/navigation",
                "bench/ef/training/r0/navigation-dynamic"
            ]
        );
        assert_eq!(names[at - 1], "bench/d/training/r0");
        let piece = p.stage("bench/ef/training/r0/navigation").unwrap();
        assert_eq!(
            (&piece.rel, &piece.key["tasks"]),
            (&Path::new("bench/ef/training/r0/navigation").to_path_buf(), &serde_json::json!(["navigation"]))
        );
        assert!(matches!(&piece.work, Work::Bench { tasks: Some(t), repeat: 0, .. } if t == &["navigation"]));
    }

    #[test]
    fn a_stage_per_task_is_refused_for_the_headline_and_beside_a_whole_run_of_the_same_repeat() {
        let mut c = paper_cpu();
        c.benchmark[0].stage_per_task = true;
        let e = c.validate().unwrap_err();
        assert!(e.starts_with("benchmark[0].stage_per_task") && e.contains("trajectory"), "{e}");
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["rgb".into()],
            repeats: 2,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: true,
        });
        let e = c.validate().unwrap_err();
        assert!(
            e.contains(&format!(
                "benchmark[{}]: 'rgb' on training repeat 0 is already planned by benchmark[1] with other stage_per_task",
                c.benchmark.len() - 1
            )),
            "{e}"
        );
        assert!(paper_cpu().validate().is_ok());
    }

    #[test]
    fn a_second_block_for_the_same_run_with_other_tasks_or_limit_is_refused_not_dropped() {
        // It used to be dropped without a word: the stage of the first block won.
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "new-town-weather".into(),
            models: vec!["ef".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: Some(vec!["straight".into()]),
            episodes_limit: Some(3),
            avoid_stopping: false,
            stage_per_task: false,
        });
        let e = c.validate().unwrap_err();
        assert!(
            e.contains(&format!(
                "benchmark[{}]: 'ef' on new-town-weather repeat 0 is already planned by benchmark[0] with other tasks and episodes_limit",
                c.benchmark.len() - 1
            )),
            "{e}"
        );
        // The same run planned twice alike is one stage (paper-cpu's repeats = 2 block
        // repeats the headline's r0).
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "new-town-weather".into(),
            models: vec!["ef".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: false,
        });
        assert!(c.validate().is_ok());
    }

    #[test]
    fn a_later_first_repeat_is_refused_for_the_headline_only() {
        let mut c = paper_cpu();
        c.benchmark[0].first_repeat = 1;
        let e = c.validate().unwrap_err();
        assert!(e.starts_with("benchmark[0].first_repeat"), "{e}");
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["rgb".into()],
            repeats: 2,
            first_repeat: 3,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: false,
        });
        let p = Plan::new(&c, Path::new("x")).unwrap();
        assert!(p.stage("bench/rgb/training/r2").is_none());
        assert_eq!(
            (
                p.stage("bench/rgb/training/r3").unwrap().key["repeat"].clone(),
                p.stage("bench/rgb/training/r4").unwrap().key["repeat"].clone()
            ),
            (serde_json::json!(3), serde_json::json!(4))
        );
    }

    #[test]
    fn the_restart_rule_is_refused_for_the_expert() {
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["expert".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: true,
            stage_per_task: false,
        });
        let e = c.validate().unwrap_err();
        assert!(e.contains(&format!("benchmark[{}].avoid_stopping", c.benchmark.len() - 1)) && e.contains("no speed branch"), "{e}");
    }

    #[test]
    fn training_runs_are_seeded_apart_and_the_benchmark_drives_the_best_v_p() {
        let mut c = paper_cpu();
        c.train.runs = 2;
        let p = Plan::new(&c, Path::new("x")).unwrap();
        let seed = |n: &str| p.stage(n).unwrap().key["config"]["seed"].as_u64().unwrap();
        assert_eq!((seed("train/ef/run0"), seed("train/ef/run1")), (0, 1));
        let trained = &p.stage("bench/ef/new-town-weather/r0").unwrap().key["trained"];
        assert_eq!(trained.as_array().unwrap().len(), 2);
        // The expert's benchmark does not depend on any training.
        assert_eq!(p.stage("bench/expert/new-town-weather/r0").unwrap().key["trained"], serde_json::json!([]));

        let out = std::env::temp_dir().join(format!("mjdrive-best-run-{}", std::process::id()));
        let best = |run: u32, vp: f64| {
            let d = out.join("train/ef").join(format!("run{run}"));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(
                d.join("best.json"),
                serde_json::to_string(&train::Best { iteration: 400, vp, checkpoint: "checkpoints/iter_400.ot".into() }).unwrap(),
            )
            .unwrap();
        };
        assert_eq!(best_run(&out, "ef", 2), (0, None), "no validation yet: run 0");
        best(0, 40.0);
        best(1, 55.0);
        assert_eq!(best_run(&out, "ef", 2), (1, Some(55.0)));
        best(1, 40.0);
        assert_eq!(best_run(&out, "ef", 2), (0, Some(40.0)), "the earliest of equals");
        let _ = std::fs::remove_dir_all(&out);
    }
}
