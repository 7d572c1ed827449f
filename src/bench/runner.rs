//! The suite runner: plans the episodes of a run, drives them on worker threads (one
//! world per town and weather per worker), appends each finished episode to
//! `episodes.jsonl` (its per-frame log to `frames/`), and resumes a killed run where it
//! stopped. Results never depend on the number of workers or on interruptions: every
//! episode is a pure function of its id, and reports sort episodes by their plan index.

use super::episode::{self, EpisodeResult, EpisodeSpec, FrameRecord};
use super::metrics::{EventCounts, km_driven};
use super::suite::{Suite, SuiteError, Task, pair_route};
use crate::actors::TrafficCounts;
use crate::agents::Agent;
use crate::agents::expert::Expert;
use crate::town::Town;
use crate::world::{Weather, World};
use std::collections::{BTreeMap, BTreeSet};
use crate::store::{append_jsonl, fnv, read_jsonl, write_atomic};
use std::path::{Path, PathBuf};
use std::sync::Arc;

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
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Suite(#[from] SuiteError),
    #[error("{0}")]
    Town(#[from] crate::town::TownError),
    #[error("{0}")]
    World(#[from] crate::world::WorldError),
    #[error("unknown agent '{0}' (known: expert; learned drivers `cil:PATH` are not part of this build yet)")]
    UnknownAgent(String),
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

fn io(path: &Path, e: impl std::fmt::Display) -> RunError {
    RunError::Io { path: path.display().to_string(), msg: e.to_string() }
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

/// The episodes of a run, in plan order: condition, task, then pair, weather, repeat.
pub fn plan(suite: &Suite, cfg: &RunConfig) -> Result<Vec<(usize, EpisodeId)>, RunError> {
    let mut out = Vec::new();
    for c in &cfg.conditions {
        let cond = suite.condition(c)?;
        let pairs = &suite.towns[&cond.town];
        for &task in &cfg.tasks {
            let mut n = 0;
            'task: for pair in 0..pairs.for_task(task).len() {
                for &weather in &cond.weathers {
                    for repeat in 0..cfg.repeats {
                        if cfg.episodes_limit.is_some_and(|k| n >= k) {
                            break 'task;
                        }
                        n += 1;
                        out.push(EpisodeId { condition: c.clone(), task, weather, pair, repeat });
                    }
                }
            }
        }
    }
    let all: Vec<(usize, EpisodeId)> = out.into_iter().enumerate().collect();
    Ok(match cfg.shard {
        Some((i, n)) => all.into_iter().filter(|(k, _)| k % n == i).collect(),
        None => all,
    })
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
    fn new(index: usize, id: EpisodeId, town: &str, seed: u64, r: &EpisodeResult) -> EpisodeRecord {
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

/// Builds the driver named on the command line, once per worker.
pub fn make_agent(name: &str) -> Result<Box<dyn Agent>, RunError> {
    match name {
        "expert" => Ok(Box::new(Expert::new())),
        _ => Err(RunError::UnknownAgent(name.to_string())),
    }
}

/// The episode records of a run's `episodes.jsonl`.
pub fn read_records(path: &Path) -> Result<Vec<EpisodeRecord>, RunError> {
    Ok(read_jsonl(path)?)
}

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
                if &old != cfg {
                    let mut what = crate::store::field_differences(&old, cfg).join("; ");
                    if old.suite_version == cfg.suite_version && old.suite_hash != cfg.suite_hash {
                        what.push_str(" (another suite with the same version)");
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

    pub fn frames_path(&self, id: &EpisodeId) -> PathBuf {
        self.dir.join("frames").join(format!("{}.csv", id.key()))
    }

    /// Saves the per-frame log, then appends the record (flushed to disk): a kill
    /// between the two re-runs the episode, never loses it.
    fn finish(&self, rec: &EpisodeRecord, log: &[FrameRecord]) -> Result<(), RunError> {
        write_atomic(&self.frames_path(&rec.id), episode::frames_csv(log).as_bytes())?;
        Ok(append_jsonl(&self.dir.join("episodes.jsonl"), rec)?)
    }
}

/// Runs what is left of the plan into `run`; `progress(done, total, successes)` after
/// each episode. Returns every record of the run, in plan order.
pub fn run(suite: &Suite, cfg: &RunConfig, run: &RunDir, jobs: usize, progress: &(dyn Fn(usize, usize, usize) + Sync)) -> Result<Vec<EpisodeRecord>, RunError> {
    make_agent(&cfg.agent)?;
    let planned = plan(suite, cfg)?;
    let have = run.records()?;
    let done: BTreeSet<usize> = have.iter().map(|r| r.index).collect();
    let todo: Vec<(usize, EpisodeId)> = planned.iter().filter(|(k, _)| !done.contains(k)).cloned().collect();
    // Towns are loaded once; each worker builds its worlds on first use.
    let mut towns: BTreeMap<String, Arc<Town>> = BTreeMap::new();
    for c in &cfg.conditions {
        let t = &suite.condition(c)?.town;
        if !towns.contains_key(t) {
            towns.insert(t.clone(), Arc::new(Town::resolve(t)?));
        }
    }
    let total = planned.len();
    let mut records = have;
    let successes = |r: &[EpisodeRecord]| r.iter().filter(|x| x.success).count();
    progress(records.len(), total, successes(&records));
    super::pool::for_each(
        &todo,
        jobs,
        || -> Result<_, RunError> { Ok((BTreeMap::<(String, u32), World>::new(), make_agent(&cfg.agent)?)) },
        |(worlds, agent), _, (index, id)| {
            let (rec, log) = run_one(suite, &towns, worlds, agent.as_mut(), *index, id)?;
            run.finish(&rec, &log)?;
            Ok(rec)
        },
        |_, rec| {
            records.push(rec);
            progress(records.len(), total, successes(&records));
            Ok(())
        },
    )?;
    records.sort_by_key(|r| r.index);
    Ok(records)
}

fn run_one(suite: &Suite, towns: &BTreeMap<String, Arc<Town>>, worlds: &mut BTreeMap<(String, u32), World>, agent: &mut dyn Agent, index: usize, id: &EpisodeId) -> Result<(EpisodeRecord, Vec<FrameRecord>), RunError> {
    let cond = suite.condition(&id.condition)?;
    let town = towns[&cond.town].clone();
    let capacity = suite.traffic[&cond.town];
    let key = (cond.town.clone(), id.weather);
    if !worlds.contains_key(&key) {
        // Every world of a town has room for the dynamic task's traffic, so all its
        // episodes run on the same model whichever worker takes them.
        let w = World::with_traffic(town.clone(), Weather::by_id(id.weather).map_err(|e| RunError::Episode { key: id.key(), msg: e.to_string() })?, vec![], capacity)?;
        worlds.insert(key.clone(), w);
    }
    let world = worlds.get_mut(&key).expect("just inserted");
    let pairs = suite.towns[&cond.town].for_task(id.task);
    let pair = pairs.get(id.pair).ok_or_else(|| RunError::Episode { key: id.key(), msg: format!("pair {} is out of range: {} has {} {} pairs", id.pair, cond.town, pairs.len(), id.task.name()) })?;
    let route = pair_route(&town.network, pair).map_err(|msg| RunError::Episode { key: id.key(), msg })?;
    let seed = episode_seed(&suite.version, &cond.town, id);
    let traffic = if id.task.has_traffic() { capacity } else { TrafficCounts::NONE };
    let spec = EpisodeSpec { start: route.start, goal: route.goal, traffic, seed, success_radius: suite.success_radius, time_budget: Some(suite.time_budget(route.length)) };
    let res = episode::run(world, agent, &spec, None, None).map_err(|e| RunError::Episode { key: id.key(), msg: e.to_string() })?;
    let rec = EpisodeRecord::new(index, id.clone(), &cond.town, seed, &res);
    Ok((rec, res.log))
}
