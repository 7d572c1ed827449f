//! The records of a run: what it covers (`RunConfig`, `run.json`), each finished
//! episode (`EpisodeRecord`, one line of `episodes.jsonl`), what drove it (`AgentInfo`)
//! and the errors of running one. Below both the runner, which writes them, and the
//! report, which reads them.

use super::suite::{Suite, SuiteError, Task};
use crate::actors::TrafficCounts;
use crate::agents::Agent;
use crate::agents::spec::AgentOptions;
use crate::episode::metrics::{EventCounts, km_driven};
use crate::episode::{self, EpisodeResult, FrameRecord};
use crate::store::{append_jsonl, fnv, read_jsonl, write_atomic};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The whole identity of an episode within a suite version.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub struct EpisodeId {
    pub condition: String,
    pub task: Task,
    pub weather: u32,
    pub pair: usize,
    pub repeat: u32,
}

impl EpisodeId {
    /// A file-name-safe key: `new-town-weather.navigation.w14.p03.r0`.
    pub fn key(&self) -> String {
        format!("{}.{}.w{}.p{:02}.r{}", self.condition, self.task.name(), self.weather, self.pair, self.repeat)
    }
}

/// The seed of an episode: from the suite version, town, task, weather, pair and repeat
/// only (not the condition's name: the same episode in two conditions is the same).
pub fn episode_seed(version: &str, town: &str, id: &EpisodeId) -> u64 {
    fnv(&format!("{version}/{town}/{}/w{}/p{}/r{}", id.task.name(), id.weather, id.pair, id.repeat))
}

/// What a run covers; stored as `run.json` and compared when a run resumes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RunConfig {
    /// The suite as named on the command line (`corl2017` or a path).
    pub suite: String,
    pub suite_version: String,
    /// Fingerprint of the suite file's text.
    pub suite_hash: String,
    pub conditions: Vec<String>,
    pub tasks: Vec<Task>,
    pub repeats: u32,
    pub agent: String,
    /// At most this many episodes per condition and task (pairs first, then weathers).
    pub episodes_limit: Option<usize>,
    /// Shard (index, count) of the plan, or None for the whole plan.
    pub shard: Option<(usize, usize)>,
    /// Only these of each condition's weathers (model selection drives one weather of a
    /// condition); None: all of them. Absent from run.json when None.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weathers: Option<Vec<u32>>,
    /// The sun weathers' shadows (`Weather::shadowed`); a run.json from before the
    /// field had them on.
    #[serde(default = "yes")]
    pub shadows: bool,
    /// The first repeat index: the run covers repeats `first_repeat..first_repeat +
    /// repeats`, so further repeats of a condition can be run (and resumed) as folders
    /// of their own (`bench experiment` does). Absent from run.json when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_repeat: u32,
    /// The FNV-1a 64 of each file the driver loads (`AgentInfo::models`), filled in by
    /// `run_folder`: a `cil:DIR` name stays the same when its `best.ot` is replaced, so
    /// without these a resumed run could mix two checkpoints. Absent when the driver
    /// loads no file.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub model_hashes: Vec<String>,
    /// Lockstep episodes per worker, whose observations one batched forward pass of
    /// exactly this many rows answers (`bench::lockstep`; 1: one episode at a time, as
    /// every run.json from before the field). A learned driver's controls depend on it,
    /// so a folder is resumed only with the batch it was started with. Absent when 1.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub batch: usize,
}

fn one() -> usize {
    1
}

fn is_one(x: &usize) -> bool {
    *x == 1
}

fn yes() -> bool {
    true
}

fn is_zero(x: &u32) -> bool {
    *x == 0
}

impl RunConfig {
    /// The run a command line asks for: `condition` (a name or `all`), tasks (default:
    /// the suite's), repeats, the driver's name (an `AgentSpec`, or `python:NAME` for a
    /// driver outside the registry), an episode limit and a shard ("I/N").
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        suite: &Suite,
        suite_name: &str,
        condition: &str,
        tasks: Option<&[String]>,
        repeats: u32,
        agent: &str,
        episodes_limit: Option<usize>,
        shard: Option<&str>,
    ) -> Result<RunConfig, RunError> {
        let conditions: Vec<String> = if condition == "all" {
            suite.conditions.iter().map(|c| c.name.clone()).collect()
        } else {
            vec![suite.condition(condition)?.name.clone()]
        };
        let tasks: Vec<Task> = match tasks {
            Some(v) => v.iter().map(|t| Task::parse(t).ok_or(SuiteError::UnknownTask { name: t.clone() })).collect::<Result<_, _>>()?,
            None => suite.tasks.clone(),
        };
        if repeats == 0 {
            return Err(RunError::Invalid("--repeats must be at least 1".into()));
        }
        if episodes_limit == Some(0) {
            return Err(RunError::Invalid("--episodes-limit must be at least 1".into()));
        }
        let shard = shard.map(parse_shard).transpose()?;
        Ok(RunConfig {
            suite: suite_name.to_string(),
            suite_version: suite.version.clone(),
            suite_hash: suite.fingerprint(),
            conditions,
            tasks,
            repeats,
            agent: agent.to_string(),
            episodes_limit,
            shard,
            weathers: None,
            shadows: true,
            first_repeat: 0,
            model_hashes: vec![],
            batch: 1,
        })
    }

    /// The run with `k` lockstep episodes per worker (`bench::lockstep`); `run_folder`
    /// lowers it to 1 for a driver that does not batch.
    pub fn with_batch(mut self, k: usize) -> Result<RunConfig, RunError> {
        if k == 0 {
            return Err(RunError::Invalid("--lockstep must be at least 1".into()));
        }
        self.batch = k;
        Ok(self)
    }

    /// Restricts the run to `weathers`, each of which every condition of the run must have.
    pub fn with_weathers(mut self, suite: &Suite, weathers: &[u32]) -> Result<RunConfig, RunError> {
        if weathers.is_empty() {
            return Err(RunError::Invalid("--weathers lists no weather".into()));
        }
        for c in &self.conditions {
            let cond = suite.condition(c)?;
            if let Some(w) = weathers.iter().find(|w| !cond.weathers.contains(w)) {
                return Err(RunError::Invalid(format!("--weathers: condition '{c}' has no weather {w} (it has {:?})", cond.weathers)));
            }
        }
        self.weathers = Some(weathers.to_vec());
        Ok(self)
    }

    /// `runs/CONDITION-AGENT` (with `-shardI-N` for a shard).
    pub fn default_out(&self, condition: &str) -> PathBuf {
        let mut name = format!("{condition}-{}", self.agent.replace([':', '/'], "_"));
        if let Some((i, n)) = self.shard {
            name.push_str(&format!("-shard{i}-{n}"));
        }
        PathBuf::from("runs").join(name)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Suite(#[from] SuiteError),
    #[error("{0}")]
    Town(#[from] crate::town::TownError),
    #[error("{0}")]
    World(#[from] crate::world::WorldError),
    #[error(transparent)]
    Agent(#[from] crate::agents::spec::AgentSpecError),
    #[error("agent '{agent}': {msg}")]
    Rig { agent: String, msg: String },
    #[error("{0}")]
    Sensor(#[from] crate::sensors::render::SensorError),
    #[error("{path}: {msg}")]
    Io { path: String, msg: String },
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("{path} holds a different run ({what}); use another --out or the same options")]
    Mismatch { path: String, what: String },
    #[error("episode {key}: {msg}")]
    Episode { key: String, msg: String },
    #[error("--shard {0}: expected I/N with 0 <= I < N")]
    BadShard(String),
}

pub(crate) fn io(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io { path: path.display().to_string(), msg: e.to_string() }
}

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRecord {
    /// Position in the whole (unsharded) plan.
    pub index: usize,
    pub id: EpisodeId,
    pub town: String,
    pub seed: u64,
    pub success: bool,
    /// "success", "timeout" or "failed: reason".
    pub ending: String,
    pub route_length: f64,
    pub time_budget: f64,
    pub duration: f64,
    pub frames: usize,
    pub km: f64,
    /// Share of the route covered when the episode ended, in [0, 1].
    pub completion: f64,
    pub events: EventCounts,
    pub clamped_controls: u32,
    pub replans: u32,
    pub placed: TrafficCounts,
}

impl EpisodeRecord {
    pub(crate) fn new(index: usize, id: EpisodeId, town: &str, seed: u64, r: &EpisodeResult) -> EpisodeRecord {
        let ending = match &r.ending {
            episode::Ending::Success => "success".to_string(),
            episode::Ending::Timeout => "timeout".to_string(),
            episode::Ending::Failed { reason } => format!("failed: {reason}"),
            episode::Ending::Stopped { reason } => format!("stopped: {reason}"),
        };
        let remaining = r.log.last().map_or(r.route_length, |f| f.remaining);
        let completion = if r.success() { 1.0 } else { (1.0 - remaining / r.route_length.max(1e-9)).clamp(0.0, 1.0) };
        EpisodeRecord {
            index,
            id,
            town: town.to_string(),
            seed,
            success: r.success(),
            ending,
            route_length: r.route_length,
            time_budget: r.time_budget,
            duration: r.duration,
            frames: r.frames,
            km: km_driven(&r.log),
            completion,
            events: EventCounts::of(&r.log),
            clamped_controls: r.clamped_controls,
            replans: r.replans,
            placed: r.placed,
        }
    }
}

/// What drove a run, for its provenance: the driver, whether it was privileged, the
/// model files it loaded (hashed), and where learned drivers ran.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AgentInfo {
    pub name: String,
    pub privileged: bool,
    pub rig: crate::sensors::rig::Rig,
    pub models: Vec<crate::agents::ModelFile>,
    pub device: crate::agents::spec::Device,
    pub torch_threads: usize,
}

impl AgentInfo {
    pub fn of(agent: &dyn Agent, opts: &AgentOptions) -> AgentInfo {
        AgentInfo {
            name: agent.name(),
            privileged: agent.privileged(),
            rig: agent.rig(),
            models: agent.models(),
            device: opts.device,
            torch_threads: opts.torch_threads,
        }
    }
}

/// The episode records of a run's `episodes.jsonl`.
pub fn read_records(path: &Path) -> Result<Vec<EpisodeRecord>, RunError> {
    Ok(read_jsonl(path)?)
}

pub fn parse_shard(s: &str) -> Result<(usize, usize), RunError> {
    let bad = || RunError::BadShard(s.to_string());
    let (i, n) = s.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
    if n == 0 || i >= n {
        return Err(bad());
    }
    Ok((i, n))
}

/// In a run folder, the keys (one a line) of finished episodes whose frame logs stayed
/// behind on purpose (records carried from a machine that was cut off): a resume keeps
/// them although `frames/` lacks their logs.
pub const FRAMES_ABSENT: &str = "frames-absent.txt";

/// A run folder: `run.json`, `episodes.jsonl`, `frames/`, and the reports.
pub struct RunDir {
    pub dir: PathBuf,
}

impl RunDir {
    /// Opens or creates `dir` for `cfg`; a folder made for another run is refused.
    pub fn open(dir: &Path, cfg: &RunConfig) -> Result<RunDir, RunError> {
        std::fs::create_dir_all(dir.join("frames")).map_err(|e| io(dir, e))?;
        let manifest = dir.join("run.json");
        match std::fs::read_to_string(&manifest) {
            Ok(text) => {
                let old: RunConfig = serde_json::from_str(&text).map_err(|e| io(&manifest, e))?;
                // More repeats continue a run of the whole plan: an episode depends on
                // its id alone, so the repeats driven stay as they are. (Under a limit
                // or a shard, other repeats change which episodes the plan holds.)
                let grown = cfg.repeats > old.repeats
                    && old.episodes_limit.is_none()
                    && old.shard.is_none()
                    && RunConfig { repeats: cfg.repeats, ..old.clone() } == *cfg;
                if grown {
                    write_atomic(&manifest, serde_json::to_string_pretty(cfg).map_err(|e| io(&manifest, e))?.as_bytes())?;
                } else if &old != cfg {
                    let mut what = crate::store::field_differences(&old, cfg).join("; ");
                    if old.suite_version == cfg.suite_version && old.suite_hash != cfg.suite_hash {
                        what.push_str(" (another suite with the same version)");
                    }
                    if old.agent == cfg.agent && old.model_hashes != cfg.model_hashes {
                        what.push_str(" (the same driver name with other weights)");
                    }
                    return Err(RunError::Mismatch { path: dir.display().to_string(), what });
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                write_atomic(&manifest, serde_json::to_string_pretty(cfg).map_err(|e| io(&manifest, e))?.as_bytes())?;
            }
            Err(e) => return Err(io(&manifest, e)),
        }
        Ok(RunDir { dir: dir.to_path_buf() })
    }

    pub fn records(&self) -> Result<Vec<EpisodeRecord>, RunError> {
        read_records(&self.dir.join("episodes.jsonl"))
    }

    /// The finished episodes a resumed run keeps: those whose frame log is in
    /// `frames/` (or named in `FRAMES_ABSENT`, carried from another machine without
    /// it). A record whose log was deleted is dropped from `episodes.jsonl`, so its
    /// episode is driven again (deterministically: the same record and log come back).
    pub fn kept_records(&self) -> Result<Vec<EpisodeRecord>, RunError> {
        let have = self.records()?;
        let absent_file = self.dir.join(FRAMES_ABSENT);
        let absent: BTreeSet<String> =
            std::fs::read_to_string(&absent_file).map(|t| t.lines().map(str::to_string).collect()).unwrap_or_default();
        let (keep, lost): (Vec<EpisodeRecord>, Vec<EpisodeRecord>) =
            have.into_iter().partition(|r| absent.contains(&r.id.key()) || self.frames_path(&r.id).exists());
        if !lost.is_empty() {
            self.write_records(&keep)?;
        }
        Ok(keep)
    }

    /// Replaces `episodes.jsonl` with `recs`, atomically.
    pub fn write_records(&self, recs: &[EpisodeRecord]) -> Result<(), RunError> {
        let path = self.dir.join("episodes.jsonl");
        let text: String =
            recs.iter().map(|r| serde_json::to_string(r).map(|l| l + "\n")).collect::<Result<_, _>>().map_err(|e| io(&path, e))?;
        Ok(write_atomic(&path, text.as_bytes())?)
    }

    pub fn frames_path(&self, id: &EpisodeId) -> PathBuf {
        self.dir.join("frames").join(format!("{}.csv", id.key()))
    }

    /// Saves the per-frame log, then appends the record (flushed to disk): a kill
    /// between the two re-runs the episode, never loses it.
    pub(super) fn finish(&self, rec: &EpisodeRecord, log: &[FrameRecord]) -> Result<(), RunError> {
        write_atomic(&self.frames_path(&rec.id), episode::frames_csv(log).as_bytes())?;
        Ok(append_jsonl(&self.dir.join("episodes.jsonl"), rec)?)
    }
}
