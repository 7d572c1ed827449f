//! Lockstep episodes (`bench run --lockstep K`): each worker drives K episodes of one town
//! and weather side by side, one world each and one renderer for all of them, and
//! answers their K observations with one batched forward pass per tick
//! (`Agent::act_batch`). A lane whose episode ends takes the next episode of that town
//! and weather from the plan; a worker moves to another town or weather when its own
//! are used up. A learned driver's frame is mostly its forward pass, which costs less
//! per row in a batch (`cargo bench --bench inference`).
//!
//! The rule that keeps results reproducible: every forward pass has exactly K rows,
//! the live lanes' observations padded with copies of the first. libtorch does not
//! give a row the same bits at batch K as at batch 1, but at a fixed batch size a
//! row's output depends neither on the other rows nor on its place among them
//! (measured for every CIL variant, pinned kernels, one torch thread: the bench above
//! prints both, and `tests/learned.rs` checks the consequence). So an episode's log is
//! a function of its id and K alone: the same whatever `--jobs`, whichever episodes
//! share its batch, in a resumed run as in a whole one; K = 1 is the one-at-a-time
//! runner's. K is recorded in run.json and a folder resumes only with its own.

use super::record::{EpisodeId, EpisodeRecord, RunConfig, RunError};
use super::record::{RunDir, episode_seed};
use super::suite::Suite;
use super::suite::pair_route;
use crate::actors::TrafficCounts;
use crate::agents::Agent;
use crate::episode::EpisodeSpec;
use crate::episode::{EpisodeState, checked_control};
use crate::sensors::render::Renderer;
use crate::town::Town;
use crate::world::Weather;
use crate::world::World;
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};

/// `bench run --lockstep`'s default: one episode at a time. On two CPU cores a batch
/// of 8 costs a CIL network about 0.65 of batch 1's time per row, but the lanes of a
/// queue that runs dry compute padding rows, and over a 32-episode run that ate the
/// gain and more: 50 frames/s at K = 8 against 73 at K = 1 (2-core AMD EPYC,
/// `results/issue38-probes/lockstep/`). On a GPU, where a batch of 8 costs about what
/// one row does, or for runs of hundreds of episodes per weather, K > 1 pays.
pub const DEFAULT_K: usize = 1;

/// The K `bench perf` sets against K = 1.
pub const PERF_K: usize = 8;

/// The plan's episodes left, one queue per (town, weather), longest time budget first.
type Queues = Vec<(WorldKey, Mutex<VecDeque<Planned>>)>;

/// A town and weather: the episodes one set of lane worlds can drive.
type WorldKey = (String, u32);

/// An episode of the plan: its index, id, spec and seed (`episode_spec`).
struct Planned {
    index: usize,
    id: EpisodeId,
    spec: EpisodeSpec,
    seed: u64,
}

impl Planned {
    fn budget(&self) -> f64 {
        self.spec.time_budget.unwrap_or(f64::INFINITY)
    }
}

/// Drives `todo` in lockstep batches of `cfg.batch` on `jobs` workers, each with a
/// driver from `factory`; `done(record)` after each episode is saved.
#[allow(clippy::too_many_arguments)]
pub fn run(
    suite: &Suite,
    cfg: &RunConfig,
    dir: &RunDir,
    jobs: usize,
    factory: &(dyn Fn() -> Result<Box<dyn Agent>, RunError> + Sync),
    towns: &BTreeMap<String, Arc<Town>>,
    todo: &[(usize, EpisodeId)],
    done: &mut (dyn FnMut(EpisodeRecord) + Send),
) -> Result<(), RunError> {
    // Longest time budget first (then plan order): the lanes pad their batch with rows
    // no episode uses while a queue runs dry, and the long episodes started early leave
    // the short ones to fill the lanes at the end. The order changes no episode's bits.
    let mut by_key: Vec<(WorldKey, Vec<Planned>)> = Vec::new();
    for (index, id) in todo {
        let key = (suite.condition(&id.condition)?.town.clone(), id.weather);
        let (spec, seed) = episode_spec(suite, towns, id)?;
        let p = Planned { index: *index, id: id.clone(), spec, seed };
        match by_key.iter().position(|(k, _)| k == &key) {
            Some(q) => by_key[q].1.push(p),
            None => by_key.push((key, vec![p])),
        }
    }
    let queues: Queues = by_key
        .into_iter()
        .map(|(key, mut eps)| {
            eps.sort_by(|a, b| b.budget().total_cmp(&a.budget()).then(a.index.cmp(&b.index)));
            (key, Mutex::new(eps.into()))
        })
        .collect();
    let failure: Mutex<Option<RunError>> = Mutex::new(None);
    let done = Mutex::new(done);
    let report = |rec: EpisodeRecord| (done.lock().expect("no worker panicked"))(rec);
    let workers = jobs.max(1).min(todo.len().div_ceil(cfg.batch).max(1));
    std::thread::scope(|sc| {
        for _ in 0..workers {
            sc.spawn(|| {
                let w = Worker { suite, cfg, dir, towns, queues: &queues, failure: &failure, done: &report };
                if let Err(e) = w.work(factory) {
                    failure.lock().expect("no worker panicked").get_or_insert(e);
                }
            });
        }
    });
    match failure.into_inner().expect("no worker panicked") {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

struct Worker<'a> {
    suite: &'a Suite,
    cfg: &'a RunConfig,
    dir: &'a RunDir,
    towns: &'a BTreeMap<String, Arc<Town>>,
    queues: &'a Queues,
    failure: &'a Mutex<Option<RunError>>,
    done: &'a (dyn Fn(EpisodeRecord) + Sync),
}

/// A lane's running episode.
struct Lane {
    index: usize,
    id: EpisodeId,
    seed: u64,
    state: EpisodeState,
}

impl Worker<'_> {
    fn work(&self, factory: &(dyn Fn() -> Result<Box<dyn Agent>, RunError> + Sync)) -> Result<(), RunError> {
        let mut agent = factory()?;
        let k = self.cfg.batch;
        if agent.max_batch() < k {
            return Err(RunError::Invalid(format!(
                "driver '{}' acts on at most {} observation(s) at once; the run asks for batch {k}",
                agent.name(),
                agent.max_batch()
            )));
        }
        // A queue is left only when it is empty, so the first with episodes is next.
        loop {
            let pending = |q: usize| !self.queues[q].1.lock().expect("no worker panicked").is_empty();
            let Some(q) = (0..self.queues.len()).find(|&q| pending(q)) else { return Ok(()) };
            self.drive_queue(agent.as_mut(), q)?;
            if self.failed() {
                return Ok(());
            }
        }
    }

    fn failed(&self) -> bool {
        self.failure.lock().expect("no worker panicked").is_some()
    }

    /// Drives queue `q`'s episodes on K lanes until the queue is empty and every lane's
    /// episode has ended.
    fn drive_queue(&self, agent: &mut dyn Agent, q: usize) -> Result<(), RunError> {
        let k = self.cfg.batch;
        let rig = agent.rig();
        let privileged = agent.privileged();
        let name = agent.name();
        let mut worlds: Vec<World> = Vec::new();
        // Declared after the worlds: dropped first, while they live.
        let mut renderer: Option<Renderer> = None;
        let mut lanes: Vec<Option<Lane>> = (0..k).map(|_| None).collect();
        loop {
            if self.failed() {
                return Ok(());
            }
            for (slot, lane) in lanes.iter_mut().enumerate() {
                if lane.is_some() {
                    continue;
                }
                let Some(Planned { index, id, spec, seed }) = self.queues[q].1.lock().expect("no worker panicked").pop_front() else {
                    break;
                };
                if worlds.len() <= slot {
                    let w = match worlds.first() {
                        // The town is composed and compiled once a queue; the other lanes
                        // share its model.
                        Some(first) => first.sibling()?,
                        None => {
                            let mounts = rig.mounts().map_err(|e| RunError::Rig { agent: name.clone(), msg: e.to_string() })?;
                            new_world(self.suite, self.towns, &id, self.cfg.shadows, mounts)?
                        }
                    };
                    worlds.push(w);
                }
                if renderer.is_none() && !rig.is_empty() {
                    // Every lane's world is built from the same model text, so one GL
                    // context (a worker keeps one, see `runner::Worlds`) draws them all.
                    renderer = Some(worlds[0].renderer()?);
                }
                let state = EpisodeState::reset(&mut worlds[slot], renderer.as_mut(), &spec, &rig, privileged)
                    .map_err(|e| RunError::Episode { key: id.key(), msg: e.to_string() })?;
                agent.reset();
                *lane = Some(Lane { index, id, seed, state });
            }
            let live: Vec<usize> = (0..k).filter(|&s| lanes[s].as_ref().is_some_and(|l| l.state.done().is_none())).collect();
            if !live.is_empty() {
                let answers = {
                    let obs: Vec<_> = live.iter().map(|&s| lanes[s].as_ref().expect("live").state.obs(&worlds[s])).collect::<Vec<_>>();
                    agent.act_batch(&obs, k)
                };
                let mut answers = answers.into_iter();
                for &s in &live {
                    let lane = lanes[s].as_mut().expect("live");
                    let frame = lane.state.info().frame;
                    let answer = answers.next().unwrap_or_else(|| {
                        Err(crate::agents::AgentError(format!("the driver answered fewer than the {} observations of a batch", live.len())))
                    });
                    match checked_control(&name, frame, answer) {
                        Ok((control, _)) => lane.state.step(&mut worlds[s], renderer.as_mut(), control),
                        Err(reason) => lane.state.fail(reason),
                    }
                }
            }
            let mut any = false;
            for lane in lanes.iter_mut() {
                if lane.as_ref().is_some_and(|l| l.state.done().is_some()) {
                    let Lane { index, id, seed, state } = lane.take().expect("checked");
                    self.finish(agent, index, &id, seed, state)?;
                } else if lane.is_some() {
                    any = true;
                }
            }
            if !any && self.queues[q].1.lock().expect("no worker panicked").is_empty() {
                return Ok(());
            }
        }
    }

    fn finish(&self, agent: &dyn Agent, index: usize, id: &EpisodeId, seed: u64, state: EpisodeState) -> Result<(), RunError> {
        if let Some(e) = agent.fatal() {
            return Err(RunError::Invalid(format!("agent '{}' stopped the run at episode {}: {e}", agent.name(), id.key())));
        }
        let cond = self.suite.condition(&id.condition)?;
        let res = state.finish();
        let rec = EpisodeRecord::new(index, id.clone(), &cond.town, seed, &res);
        self.dir.finish(&rec, &res.log)?;
        (self.done)(rec);
        Ok(())
    }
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
