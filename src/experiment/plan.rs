//! The experiment's plan, computed from its config alone: the config file
//! (`ExperimentConfig`), the stages with their keys and hashes (`Plan`, `Stage`, `Work`),
//! and each stage's state on disk. Below both the runner of the stages (`experiment`) and
//! the report (`experiment::report`), which read it.

use crate::actors::TrafficCounts;
use crate::agents::spec::AgentSpec;
use crate::bench::runner::{self, RunConfig};
use crate::bench::suite::Suite;
use crate::learn::depth::DepthConfig;
use crate::learn::net::Variant;
use crate::learn::train::{self, TrainConfig};
use crate::store::fnv;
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

pub(crate) fn stage_err(stage: &str, e: impl std::fmt::Display) -> ExperimentError {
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
    /// Lockstep episodes per worker in the learned drivers' benchmark runs (`bench run
    /// --lockstep`; their controls depend on it). 1 when absent, as configs from before
    /// the field drove, so their stages keep their hashes.
    #[serde(default = "one")]
    pub lockstep: usize,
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

pub(crate) fn default_suite() -> String {
    "corl2017".into()
}

pub(crate) fn yes() -> bool {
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

pub(crate) fn default_vehicles() -> usize {
    30
}

pub(crate) fn default_pedestrians() -> usize {
    50
}

pub(crate) fn one() -> usize {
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
    /// Learning rates that replace the config's for some models (`lr = { mf = 2e-4 }`):
    /// at the CPU experiment's 1e-3, MF's joint layer dies (`results/issue36-probes/mf-lf/`).
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub lr: std::collections::BTreeMap<String, f64>,
}

pub(crate) fn one_u32() -> u32 {
    1
}

pub(crate) fn is_zero(x: &u32) -> bool {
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

pub(crate) fn default_max_mb() -> f64 {
    20.0
}

pub(crate) fn default_paper() -> PathBuf {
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
        if self.lockstep == 0 {
            return Err("lockstep must be at least 1".into());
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
        for (m, lr) in &self.train.lr {
            if !self.train.models.contains(m) {
                return Err(format!("train.lr: '{m}' is not trained (train.models)"));
            }
            if !(lr.is_finite() && *lr > 0.0) {
                return Err(format!("train.lr.{m}: must be a positive number, got {lr}"));
            }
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

pub(crate) fn hash_of(key: &serde_json::Value) -> String {
    format!("{:016x}", fnv(&key.to_string()))
}

/// The stages of `cfg` under `out`, in the order they run.
pub struct Plan {
    pub stages: Vec<Stage>,
    /// The resolved training configs, per model and run (the run's seed applied).
    pub(crate) train: Vec<(String, u32, TrainConfig)>,
    pub(crate) depth: Option<DepthConfig>,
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
                    if cfg.lockstep != 1 && model != EXPERT {
                        key["lockstep"] = serde_json::json!(cfg.lockstep);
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
                if let Some(&lr) = cfg.train.lr.get(m) {
                    tc.lr = lr;
                }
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

    pub(crate) fn data_dir(&self) -> &Path {
        &self.stages[0].dir
    }

    pub(crate) fn depth_dir(&self) -> Option<&Path> {
        self.stages.iter().find(|s| s.work == Work::Depth).map(|s| s.dir.as_path())
    }
}

pub(crate) fn collect_config(cfg: &ExperimentConfig, town_source: &str) -> crate::collect::CollectConfig {
    crate::collect::CollectConfig {
        town: town_source.to_string(),
        weathers: cfg.data.weathers.clone(),
        hours: cfg.data.hours,
        seed: cfg.data.seed,
        traffic: TrafficCounts { vehicles: cfg.data.vehicles, pedestrians: cfg.data.pedestrians },
        agent: AgentSpec::Expert.to_string(),
        shadows: cfg.shadows,
        learner: None,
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

/// `stage.by`: the build and machine of the command running a stage, written as it
/// starts, so that a report written by another process can say who ran its episodes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunningBy {
    pub git_revision: String,
    pub machine: String,
}

impl RunningBy {
    pub(crate) fn this() -> RunningBy {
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

pub(crate) fn now() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

/// The `bench run` config of a benchmark stage, driven by `agent`.
pub(crate) fn run_config(cfg: &ExperimentConfig, suite: &Suite, w: &Work, agent: &str) -> Result<RunConfig, String> {
    let Work::Bench { condition, repeat, tasks, episodes_limit, .. } = w else { return Err("not a benchmark stage".into()) };
    let mut rc =
        RunConfig::new(suite, &cfg.suite, condition, tasks.as_deref(), 1, agent, *episodes_limit, None).map_err(|e| e.to_string())?;
    rc.shadows = cfg.shadows;
    rc.first_repeat = *repeat;
    // `run_folder` lowers it to 1 for the expert, which does not batch.
    rc.batch = cfg.lockstep;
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
