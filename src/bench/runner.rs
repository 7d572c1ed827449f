//! The suite runner: plans the episodes of a run, drives them on worker threads (one
//! world per town and weather per worker), appends each finished episode to
//! `episodes.jsonl` (its per-frame log to `frames/`), and resumes a killed run where it
//! stopped. Results never depend on the number of workers or on interruptions: every
//! episode is a pure function of its id, and reports sort episodes by their plan index.

use super::lockstep::{episode_spec, new_world};
use super::record::io;
pub use super::record::{AgentInfo, EpisodeId, EpisodeRecord, FRAMES_ABSENT, RunConfig, RunDir, RunError, episode_seed, read_records};
use super::suite::Suite;
use crate::agents::Agent;
use crate::agents::spec::{AgentOptions, AgentSpec};
use crate::episode::{self, FrameRecord};
use crate::sensors::render::Renderer;
use crate::sensors::rig::Rig;
use crate::store::write_atomic;
use crate::town::Town;
use crate::world::World;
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
    let mut have = run.kept_records()?;
    // Kept records are matched to the plan by id: a run grown by repeats numbers its
    // plan anew (repeats are innermost), and a record has the index of the plan it was
    // driven in, which the reports sort by.
    let index_of: BTreeMap<String, usize> = planned.iter().map(|(k, id)| (id.key(), *k)).collect();
    let mut renumbered = false;
    for r in &mut have {
        if let Some(&k) = index_of.get(&r.id.key())
            && k != r.index
        {
            r.index = k;
            renumbered = true;
        }
    }
    if renumbered {
        run.write_records(&have)?;
    }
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
    let before: BTreeSet<String> = dir.kept_records()?.iter().map(|r| r.id.key()).collect();
    let records = run_with(suite, cfg, &dir, jobs, &|| make_agent(&spec, opts), progress)?;
    let results = super::report::finish(out, suite, cfg, planned, &records, &info)?;
    let frames_now = records.iter().filter(|r| !before.contains(&r.id.key())).map(|r| r.frames).sum();
    Ok(FolderRun { results, records, before: before.len(), frames_now })
}
