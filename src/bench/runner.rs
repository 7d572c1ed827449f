//! The suite runner: plans the episodes of a run, drives them on worker threads (one
//! world per town and weather per worker), appends each finished episode to
//! `episodes.jsonl` (its per-frame log to `frames/`), and resumes a killed run where it
//! stopped. Results never depend on the number of workers or on interruptions: every
//! episode is a pure function of its id, and reports sort episodes by their plan index.

use super::record::io;
pub use super::record::{AgentInfo, EpisodeId, EpisodeRecord, RunConfig, RunError, episode_seed, read_records};
use super::suite::{Suite, pair_route};
use crate::actors::TrafficCounts;
use crate::agents::Agent;
use crate::agents::spec::{AgentOptions, AgentSpec};
use crate::episode::{self, EpisodeSpec, FrameRecord};
use crate::sensors::render::Renderer;
use crate::sensors::rig::Rig;
use crate::store::{append_jsonl, write_atomic};
use crate::town::Town;
use crate::world::{Weather, World};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Combines shard folders of one run into `out`, identical to a single run. Returns the
/// merged records and the episode keys still missing (a partial merge).
pub fn merge(shards: &[PathBuf], out: &Path) -> Result<(Vec<EpisodeRecord>, Vec<String>), RunError> {
    let rd = |p: &Path| std::fs::read_to_string(p).map_err(|e| io(p, e));
    let mut cfgs: Vec<(PathBuf, RunConfig)> = Vec::new();
    let mut recs: BTreeMap<usize, EpisodeRecord> = BTreeMap::new();
    let mut agent: Option<AgentInfo> = None;
    for d in shards {
        let p = d.join("run.json");
        let cfg: RunConfig = serde_json::from_str(&rd(&p)?).map_err(|e| io(&p, e))?;
        cfgs.push((d.clone(), cfg));
    }
    // The runs first: shards of two different runs are named as such, not as an
    // episode that differs.
    let Some((first_dir, first)) = cfgs.first() else { return Err(RunError::Invalid("no shard folders given".into())) };
    let mut whole = first.clone();
    whole.shard = None;
    for (d, c) in &cfgs {
        let mut c2 = c.clone();
        c2.shard = None;
        if c2 != whole {
            return Err(RunError::Invalid(format!(
                "{} is a shard of another run than {}: {}",
                d.display(),
                first_dir.display(),
                crate::store::field_differences(&whole, &c2).join("; ")
            )));
        }
    }
    for (d, _) in &cfgs {
        for r in read_records(&d.join("episodes.jsonl"))? {
            if let Some(old) = recs.get(&r.index)
                && old != &r
            {
                return Err(RunError::Invalid(format!(
                    "{}: episode {} differs from the same episode in another shard",
                    d.display(),
                    r.id.key()
                )));
            }
            recs.insert(r.index, r);
        }
        let rp = d.join("results.json");
        if agent.is_none()
            && let Ok(text) = std::fs::read_to_string(&rp)
        {
            agent = serde_json::from_str::<super::report::Results>(&text).ok().map(|r| r.agent);
        }
    }
    let suite = Suite::resolve(&whole.suite)?;
    if suite.fingerprint() != whole.suite_hash {
        return Err(RunError::Invalid(format!(
            "the suite {} is now fingerprint {} ({}), the shards were run with {} ({})",
            whole.suite,
            suite.fingerprint(),
            suite.version,
            whole.suite_hash,
            whole.suite_version
        )));
    }
    let planned = plan(&suite, &whole)?;
    let missing: Vec<String> = planned.iter().filter(|(k, _)| !recs.contains_key(k)).map(|(_, id)| id.key()).collect();
    let dir = RunDir::open(out, &whole)?;
    for (d, _) in &cfgs {
        for r in recs.values() {
            let src = d.join("frames").join(format!("{}.csv", r.id.key()));
            if src.exists() {
                std::fs::copy(&src, dir.frames_path(&r.id)).map_err(|e| io(&src, e))?;
            }
        }
    }
    let mut lines = String::new();
    for r in recs.values() {
        lines.push_str(&serde_json::to_string(r).map_err(|e| io(out, e))?);
        lines.push('\n');
    }
    write_atomic(&out.join("episodes.jsonl"), lines.as_bytes())?;
    let all: Vec<EpisodeRecord> = recs.into_values().collect();
    let agent = match agent {
        Some(a) => a,
        None => AgentInfo::of(make_agent(&whole.agent.parse()?, &AgentOptions::default())?.as_ref(), &AgentOptions::default()),
    };
    super::report::finish(out, &suite, &whole, planned.len(), &all, &agent)?;
    Ok((all, missing))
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
                for &weather in cond.weathers.iter().filter(|w| cfg.weathers.as_ref().is_none_or(|only| only.contains(w))) {
                    for repeat in cfg.first_repeat..cfg.first_repeat + cfg.repeats {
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

/// Builds the driver and checks that its rig can be served (before the first episode).
pub fn make_agent(spec: &AgentSpec, opts: &AgentOptions) -> Result<Box<dyn Agent>, RunError> {
    let a = spec.build(opts)?;
    a.rig().mounts().map_err(|e| RunError::Rig { agent: spec.to_string(), msg: e.to_string() })?;
    Ok(a)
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
                if &old != cfg {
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
            let path = self.dir.join("episodes.jsonl");
            let text: String =
                keep.iter().map(|r| serde_json::to_string(r).map(|l| l + "\n")).collect::<Result<_, _>>().map_err(|e| io(&path, e))?;
            write_atomic(&path, text.as_bytes())?;
        }
        Ok(keep)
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

/// Runs what is left of the plan into `run`; `progress(done, total, successes)` after
/// each episode. Returns every record of the run, in plan order.
pub fn run(
    suite: &Suite,
    cfg: &RunConfig,
    run: &RunDir,
    jobs: usize,
    opts: &AgentOptions,
    progress: &(dyn Fn(usize, usize, usize) + Sync),
) -> Result<Vec<EpisodeRecord>, RunError> {
    let spec: AgentSpec = cfg.agent.parse()?;
    let probe = make_agent(&spec, opts)?;
    let cfg = &RunConfig { batch: cfg.batch.min(probe.max_batch()), ..cfg.clone() };
    run_with(suite, cfg, run, jobs, &|| make_agent(&spec, opts), progress)
}

/// `run` with drivers from `factory` (called once per worker, on the worker's thread):
/// for drivers that are not in the registry, such as a Python policy. `cfg.agent` names
/// the driver in the run folder.
pub fn run_with(
    suite: &Suite,
    cfg: &RunConfig,
    run: &RunDir,
    jobs: usize,
    factory: &(dyn Fn() -> Result<Box<dyn Agent>, RunError> + Sync),
    progress: &(dyn Fn(usize, usize, usize) + Sync),
) -> Result<Vec<EpisodeRecord>, RunError> {
    let planned = plan(suite, cfg)?;
    let have = run.kept_records()?;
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
    if cfg.batch > 1 {
        super::lockstep::run(suite, cfg, run, jobs, factory, &towns, &todo, &mut |rec| {
            records.push(rec);
            progress(records.len(), total, successes(&records));
        })?;
        records.sort_by_key(|r| r.index);
        return Ok(records);
    }
    super::pool::for_each(
        &todo,
        jobs,
        || -> Result<_, RunError> { Ok((BTreeMap::<(String, u32), (World, Option<Renderer>)>::new(), factory()?)) },
        |(worlds, agent), _, (index, id)| {
            let (rec, log) = run_one(suite, &towns, worlds, agent.as_mut(), *index, id, cfg.shadows)?;
            if let Some(e) = agent.fatal() {
                return Err(RunError::Invalid(format!("agent '{}' stopped the run at episode {}: {e}", agent.name(), id.key())));
            }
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

/// A worker's worlds, one per (town, weather), and for a driver that sees, the renderer
/// of the one in use: made on the worker's thread. A worker keeps one GL context alive
/// at a time (its renderer is rebuilt on a weather switch), as the collector does: fewer
/// contexts, and no context switches on the render path (see `sensors::gl` for the
/// OSMesa crash this guards against).
type Worlds = BTreeMap<(String, u32), (World, Option<Renderer>)>;

fn run_one(
    suite: &Suite,
    towns: &BTreeMap<String, Arc<Town>>,
    worlds: &mut Worlds,
    agent: &mut dyn Agent,
    index: usize,
    id: &EpisodeId,
    shadows: bool,
) -> Result<(EpisodeRecord, Vec<FrameRecord>), RunError> {
    let cond = suite.condition(&id.condition)?;
    let key = (cond.town.clone(), id.weather);
    let rig = agent.rig();
    if !worlds.contains_key(&key) {
        let mounts = rig.mounts().map_err(|e| RunError::Rig { agent: agent.name(), msg: e.to_string() })?;
        worlds.insert(key.clone(), (new_world(suite, towns, id, shadows, mounts)?, None));
    }
    if !rig.is_empty() && worlds[&key].1.is_none() {
        // One live renderer (GL context) per worker: the others' are freed before this
        // world's is made. Worlds stay cached; a renderer is rebuilt on a weather switch.
        for (k, (_, r)) in worlds.iter_mut() {
            if k != &key {
                *r = None;
            }
        }
        let e = worlds.get_mut(&key).expect("just inserted");
        e.1 = Some(e.0.renderer()?);
    }
    let (world, renderer) = worlds.get_mut(&key).expect("just inserted");
    let (spec, seed) = episode_spec(suite, towns, id)?;
    let res = episode::run(world, agent, &spec, renderer.as_mut(), &Rig::none(), None)
        .map_err(|e| RunError::Episode { key: id.key(), msg: e.to_string() })?;
    let rec = EpisodeRecord::new(index, id.clone(), &cond.town, seed, &res);
    Ok((rec, res.log))
}

/// A world for the episodes of `id`'s town and weather with cameras `mounts`.
pub(super) fn new_world(
    suite: &Suite,
    towns: &BTreeMap<String, Arc<Town>>,
    id: &EpisodeId,
    shadows: bool,
    mounts: Vec<crate::sensors::camera::CameraMount>,
) -> Result<World, RunError> {
    let cond = suite.condition(&id.condition)?;
    // Every world of a town has room for the dynamic task's traffic, so all its
    // episodes run on the same model whichever worker takes them.
    Ok(World::with_traffic(
        towns[&cond.town].clone(),
        Weather::by_id(id.weather).map_err(|e| RunError::Episode { key: id.key(), msg: e.to_string() })?.shadowed(shadows),
        mounts,
        suite.traffic[&cond.town],
    )?)
}

/// The episode `id` of the suite and its seed: a pure function of the id.
pub(super) fn episode_spec(suite: &Suite, towns: &BTreeMap<String, Arc<Town>>, id: &EpisodeId) -> Result<(EpisodeSpec, u64), RunError> {
    let cond = suite.condition(&id.condition)?;
    let town = &towns[&cond.town];
    let capacity = suite.traffic[&cond.town];
    let pairs = suite.towns[&cond.town].for_task(id.task);
    let pair = pairs.get(id.pair).ok_or_else(|| RunError::Episode {
        key: id.key(),
        msg: format!("pair {} is out of range: {} has {} {} pairs", id.pair, cond.town, pairs.len(), id.task.name()),
    })?;
    let route = pair_route(&town.network, pair).map_err(|msg| RunError::Episode { key: id.key(), msg })?;
    let seed = episode_seed(&suite.version, &cond.town, id);
    let traffic = if id.task.has_traffic() { capacity } else { TrafficCounts::NONE };
    let spec = EpisodeSpec {
        start: route.start,
        goal: route.goal,
        traffic,
        seed,
        success_radius: suite.success_radius,
        time_budget: Some(suite.time_budget(route.length)),
    };
    Ok((spec, seed))
}

/// One run folder, whole: opens (or resumes) `out` for `cfg`, drives what is left of
/// the plan with `cfg.agent`, and writes results.json, summary.md, report.png and the
/// README. What `bench run` and `bench experiment` do for every run they make.
pub struct FolderRun {
    pub results: super::report::Results,
    pub records: Vec<EpisodeRecord>,
    /// Episodes already in the folder before this call.
    pub before: usize,
    /// Simulated frames of the episodes run by this call.
    pub frames_now: usize,
}

pub fn run_folder(
    suite: &Suite,
    cfg: &RunConfig,
    out: &Path,
    jobs: usize,
    opts: &AgentOptions,
    progress: &(dyn Fn(usize, usize, usize) + Sync),
) -> Result<FolderRun, RunError> {
    let spec: AgentSpec = cfg.agent.parse()?;
    // The probe that checks the driver before the folder is made also describes it.
    let probe = make_agent(&spec, opts)?;
    let info = AgentInfo::of(probe.as_ref(), opts);
    // A driver that acts one observation at a time runs one episode at a time.
    let batch = cfg.batch.min(probe.max_batch());
    drop(probe);
    let cfg = &RunConfig { model_hashes: info.models.iter().map(|m| m.fnv1a64.clone()).collect(), batch, ..cfg.clone() };
    let dir = RunDir::open(out, cfg)?;
    let planned = plan(suite, cfg)?.len();
    let before: BTreeSet<usize> = dir.kept_records()?.iter().map(|r| r.index).collect();
    let records = run_with(suite, cfg, &dir, jobs, &|| make_agent(&spec, opts), progress)?;
    let results = super::report::finish(out, suite, cfg, planned, &records, &info)?;
    let frames_now = records.iter().filter(|r| !before.contains(&r.index)).map(|r| r.frames).sum();
    Ok(FolderRun { results, records, before: before.len(), frames_now })
}
