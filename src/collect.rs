//! `bench collect`: the expert drives seeded random routes with traffic, balanced over
//! the weathers, with noise injected in 20% (lateral) and 20% (longitudinal) of the
//! episodes; three cameras are recorded at 10 frames per simulated second.
//!
//! The dataset is the shortest prefix of episodes 0, 1, 2, ... whose kept frames reach
//! the requested hours, so it does not depend on the number of workers. Each episode
//! writes its own files (`data_EEEEE_KKK.h5`, 200 rows each; the last rows that do not
//! fill a file are dropped) under temporary names, renamed when the episode is kept, then
//! recorded in `episodes.jsonl`. A killed collection resumes: kept episodes are skipped,
//! temporary files removed, an episode whose record is missing is driven again.
//!
//! An on-policy round (`bench dagger`, `CollectConfig::learner`) is a collection too: a
//! learned driver drives in the DAgger mixture with the expert (`agents::mixture`), the
//! expert labels every frame, no noise is injected, and an episode that crashes, gets
//! stuck or runs out of time is kept up to where it stopped (those frames are the point:
//! states that expert driving never reaches), its last rows in a short file.

use crate::actors::TrafficCounts;
use crate::agents::mixture::Mixture;
use crate::agents::noise::{NoiseKind, Noiser, Noisy};
pub use crate::dataset::EpisodeEntry;
use crate::dataset::{Chunk, DatasetError, H, ROWS_PER_FILE, TARGETS, W, col, side_correction};
use crate::episode::metrics::EventCounts;
use crate::episode::{self, EpisodeSpec, FrameSample};
use crate::rng::Rng;
use crate::sensors::camera::CameraMount;
use crate::sensors::render::Renderer;
use crate::sensors::rig::{ImageKinds, Rig};
use crate::store::{append_jsonl, fnv, read_jsonl, write_atomic};
use crate::town::Town;
use crate::world::{Weather, World};
use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;
use std::sync::{Arc, Mutex};

/// A collection gives up after this many episodes (each a few hundred frames).
const MAX_EPISODES: u64 = 100_000;

/// An episode stops (and is dropped) once its collision impulse passes this (kg m/s, the
/// smallest event threshold), or once the car has not moved for `STUCK_S` seconds.
const COLLISION_STOP: f64 = 300.0;
const STUCK_S: f64 = 60.0;

/// The rules that stop an episode while it is driven, frame by frame: a collision
/// impulse past `COLLISION_STOP`, or standing still for `STUCK_S`.
#[derive(Debug, Clone, Default)]
struct DropWatch {
    still_since: f64,
}

impl DropWatch {
    /// Why the episode must stop at this frame, if it must.
    fn check(&mut self, r: &crate::episode::FrameRecord) -> Option<String> {
        if r.collision_vehicles + r.collision_pedestrians + r.collision_other > COLLISION_STOP {
            return Some("collision".into());
        }
        if r.speed.abs() > 0.2 {
            self.still_since = r.time;
        } else if r.time - self.still_since > STUCK_S {
            return Some(format!("stuck for {STUCK_S} s"));
        }
        None
    }
}

/// Why `bench collect` would drop an episode with this log and ending (None: kept): the
/// `DropWatch` rules (which the collector applies while it drives, to stop such episodes
/// early), not reaching the goal, or any collision event.
pub fn drop_reason(log: &[crate::episode::FrameRecord], ending: &episode::Ending) -> Option<String> {
    let mut watch = DropWatch::default();
    if let Some(why) = log.iter().find_map(|r| watch.check(r)) {
        return Some(why);
    }
    match ending {
        episode::Ending::Success if EventCounts::of(log).collisions() > 0 => Some("collision".into()),
        episode::Ending::Success => None,
        episode::Ending::Stopped { reason } => Some(reason.clone()),
        e => Some(format!("{e:?}").to_lowercase()),
    }
}

/// Frames dropped after spawn while the car settles on its springs (1 s), the brake held
/// (`Settled`), so the first recorded frame is the car at rest with the expert's
/// pull-away as its label: every benchmark episode starts from rest. (Before, the expert
/// drove these frames and the first row was at 2-3 m/s with full throttle.)
pub const SETTLE_FRAMES: u64 = 10;

/// A driver held at rest, brake on, for its first `SETTLE_FRAMES` frames of an episode,
/// then the wrapped driver (not called before, so its own state starts at the first
/// recorded frame).
pub struct Settled<A: crate::agents::Agent> {
    pub inner: A,
    frame: u64,
}

impl<A: crate::agents::Agent> Settled<A> {
    pub fn new(inner: A) -> Settled<A> {
        Settled { inner, frame: 0 }
    }
}

impl<A: crate::agents::Agent> crate::agents::Agent for Settled<A> {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn rig(&self) -> Rig {
        self.inner.rig()
    }
    fn privileged(&self) -> bool {
        self.inner.privileged()
    }
    fn reset(&mut self) {
        self.frame = 0;
        self.inner.reset();
    }
    fn act(&mut self, obs: &crate::agents::Observation) -> Result<crate::world::Control, crate::agents::AgentError> {
        self.frame += 1;
        if self.frame <= SETTLE_FRAMES {
            return Ok(crate::world::Control { steer: 0.0, throttle: 0.0, brake: 1.0 });
        }
        self.inner.act(obs)
    }
    fn label(&self) -> Option<crate::agents::Label> {
        if self.frame <= SETTLE_FRAMES { None } else { self.inner.label() }
    }
    fn branch_labels(&self, obs: &crate::agents::Observation) -> Option<crate::agents::BranchLabels> {
        self.inner.branch_labels(obs)
    }
    fn models(&self) -> Vec<crate::agents::ModelFile> {
        self.inner.models()
    }
    fn fatal(&self) -> Option<String> {
        self.inner.fatal()
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CollectConfig {
    pub town: String,
    pub weathers: Vec<u32>,
    pub hours: f64,
    pub seed: u64,
    pub traffic: TrafficCounts,
    /// The driver (`agents::spec`); noise is injected around it and its clean control
    /// is the label.
    #[serde(default = "expert_name")]
    pub agent: String,
    /// The sun weathers' shadows (`Weather::shadowed`); `--no-shadows` turns them off.
    #[serde(default = "yes")]
    pub shadows: bool,
    /// An on-policy round: who drives besides the expert. Absent in `bench collect`'s
    /// folders, whose manifests stay as they were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learner: Option<OnPolicy>,
}

/// The learner of an on-policy round (`bench dagger`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct OnPolicy {
    /// The CIL model folder and the weights file that drive (a copy taken when the round
    /// began, so the round's data depend on it alone), relative to the collection
    /// folder, and the weights' fnv1a64.
    pub model: String,
    pub weights: String,
    pub weights_hash: String,
    /// The probability that the expert's control is applied at a frame.
    pub beta: f64,
    pub round: u32,
    /// Simulated seconds an episode may last at most (below the route's own budget): a
    /// learner that stalls or wanders gives this much of it, and a round sees more
    /// starts. None: the route's budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_s: Option<f64>,
    /// Label every branch the expert can tell at each frame (`branch_targets`), not
    /// only the commanded one.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub all_branches: bool,
    /// The share of the round's episodes on a corner route (`plan::corner_route`: from
    /// the approach of a corner through it) in place of a random route. Absent: none,
    /// and the plans of the rounds before it hold.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_starts: Option<f64>,
}

fn yes() -> bool {
    true
}

impl CollectConfig {
    /// The `collect.json` of a dataset folder: what it was collected from (its town).
    pub fn of_dataset(dir: &Path) -> Result<CollectConfig, CollectError> {
        let manifest = dir.join("collect.json");
        let t = std::fs::read_to_string(&manifest).map_err(|e| io(&manifest, format!("{e} (not a bench collect folder?)")))?;
        serde_json::from_str(&t).map_err(|e| io(&manifest, e))
    }
}

fn expert_name() -> String {
    "expert".into()
}

#[derive(Debug, thiserror::Error)]
pub enum CollectError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}")]
    World(#[from] crate::world::WorldError),
    #[error("{0}")]
    Sensor(#[from] crate::sensors::render::SensorError),
    #[error("{path}: {msg}")]
    Io { path: String, msg: String },
    #[error("{path} holds another collection ({what}); use another --out or the same options")]
    Mismatch { path: String, what: String },
}

fn io(p: &Path, e: impl std::fmt::Display) -> CollectError {
    CollectError::Io { path: p.display().to_string(), msg: e.to_string() }
}

/// What episode `e` of a collection is: weather (round-robin), route, noise, seed.
pub fn episode_plan(cfg: &CollectConfig, town: &Town, e: u64) -> (u32, crate::plan::Route, u64, NoiseKind, u64) {
    let weather = cfg.weathers[(e % cfg.weathers.len() as u64) as usize];
    let mut rng = Rng::new(cfg.seed, fnv(&format!("collect/{e}")));
    let route_seed = rng.below(1 << 30) as u64;
    // The corner draw is a stream of its own, so the other draws (and every plan without
    // corner starts) keep their values. In a town without corners
    // `corner_route` has none to give, and the random route stands.
    let corner = cfg
        .learner
        .as_ref()
        .and_then(|l| l.corner_starts)
        .is_some_and(|p| Rng::new(cfg.seed, fnv(&format!("collect/{e}/corner"))).unit() < p);
    let route = corner
        .then(|| crate::plan::corner_route(town, route_seed, 100.0))
        .flatten()
        .unwrap_or_else(|| crate::plan::random_route(town, route_seed, 100.0));
    let u = rng.unit();
    let noise = if cfg.learner.is_some() {
        // The learner's own mistakes are the perturbations of an on-policy round.
        NoiseKind::None
    } else if u < 0.2 {
        NoiseKind::Lateral
    } else if u < 0.4 {
        NoiseKind::Longitudinal
    } else {
        NoiseKind::None
    };
    let seed = rng.below(1 << 30) as u64;
    (weather, route, route_seed, noise, seed)
}

/// Camera `ci`'s steering label for the centre's `steer`: the left camera (yawed left)
/// steers back right, + delta; the right camera - delta.
fn side_steer(ci: usize, steer: f32, delta: f32) -> f32 {
    match ci {
        1 => (steer + delta).clamp(-1.0, 1.0),
        2 => (steer - delta).clamp(-1.0, 1.0),
        _ => steer,
    }
}

/// The rows of one frame: three cameras, labels with the side correction.
fn frame_rows(chunk: &mut Chunk, f: &FrameSample, episode: u64, weather: u32, cams: &[CameraMount], on_policy: bool, all_branches: bool) {
    let m = f.measurements;
    let clean = f.label.map_or(f.applied, |l| l.clean);
    let noise = f.label.is_some_and(|l| l.noise);
    let driver = if f.label.is_some_and(|l| l.learner) { crate::dataset::DRIVER_LEARNER } else { crate::dataset::DRIVER_EXPERT };
    let branches = if all_branches { Some(f.label.and_then(|l| l.branches).unwrap_or([None; 4])) } else { None };
    let delta = side_correction(m.forward_speed) as f32;
    for (ci, (c, cam)) in f.cameras.iter().zip(cams).enumerate() {
        let img = &c.images;
        let n = (img.width * img.height) as usize;
        debug_assert_eq!((img.width as usize, img.height as usize), (W, H));
        chunk.rgb.extend_from_slice(&img.rgb);
        chunk.depth.extend_from_slice(&c.active_depth);
        chunk.depth_m.extend(img.depth.iter().map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16));
        chunk.seg.extend_from_slice(&img.seg);
        debug_assert_eq!(img.seg.len(), n);
        // Left camera (yawed left) steers back right: + delta; right camera: - delta.
        let steer = side_steer(ci, clean.steer, delta);
        let mut t = [0f32; TARGETS];
        t[col::STEER] = steer;
        t[col::GAS] = clean.throttle;
        t[col::BRAKE] = clean.brake;
        t[col::HAND_BRAKE] = 0.0;
        t[col::REVERSE] = 0.0;
        t[col::STEER_NOISE] = f.applied.steer;
        t[col::GAS_NOISE] = f.applied.throttle;
        t[col::BRAKE_NOISE] = f.applied.brake;
        t[col::POS_X] = m.pos[0] as f32;
        t[col::POS_Y] = m.pos[1] as f32;
        t[col::SPEED] = m.forward_speed as f32;
        t[col::COLLISION_OTHER] = m.collision.other as f32;
        t[col::COLLISION_PEDESTRIANS] = m.collision.pedestrians as f32;
        t[col::COLLISION_CARS] = m.collision.vehicles as f32;
        t[col::OPPOSITE_LANE] = m.fractions.opposite_lane as f32;
        t[col::SIDEWALK] = m.fractions.off_road as f32;
        for k in 0..3 {
            t[col::ACCEL_X + k] = m.accel[k] as f32;
        }
        // Both clocks are simulated milliseconds, so data replays bitwise.
        t[col::PLATFORM_TIME] = (m.time * 1000.0) as f32;
        t[col::GAME_TIME] = (m.time * 1000.0) as f32;
        t[col::ORIENT_X] = m.yaw.cos() as f32;
        t[col::ORIENT_X + 1] = m.yaw.sin() as f32;
        t[col::ORIENT_X + 2] = 0.0;
        t[col::COMMAND] = f.record.command as f32;
        t[col::NOISE] = noise as u8 as f32;
        t[col::CAMERA] = ci as f32;
        // CARLA's convention, like steer: positive to the right (left camera -30).
        t[col::ANGLE] = -cam.yaw_deg as f32;
        chunk.targets.extend_from_slice(&t);
        chunk.camera.push(ci as u8);
        chunk.trace.extend_from_slice(&[episode as u32, m.frame as u32, weather]);
        if on_policy {
            chunk.driver.push(driver);
        }
        if let Some(b) = branches {
            // As the label: the side cameras' steering corrected; NaN where undefined.
            for c in b {
                let v = c.map_or([f32::NAN; 3], |c| [side_steer(ci, c.steer, delta), c.throttle, c.brake]);
                chunk.branches.extend_from_slice(&v);
            }
        }
    }
}

struct Worker {
    world: Option<(u32, World, Renderer)>,
    agent: Box<dyn crate::agents::Agent>,
    /// An on-policy round's learned driver.
    learner: Option<Box<dyn crate::agents::Agent>>,
}

/// Drives episode `e`, writes its files under temporary names, and returns its entry.
fn drive_episode(cfg: &CollectConfig, town: &Arc<Town>, out: &Path, w: &mut Worker, e: u64) -> Result<EpisodeEntry, CollectError> {
    let (weather, route, route_seed, noise, seed) = episode_plan(cfg, town, e);
    let cams = CameraMount::protocol_set();
    if w.world.as_ref().is_none_or(|x| x.0 != weather) {
        // One GL context per worker: drop the old renderer before making a new one.
        w.world = None;
        let world = World::with_traffic(
            town.clone(),
            Weather::by_id(weather).map_err(|x| io(out, x))?.shadowed(cfg.shadows),
            cams.clone(),
            cfg.traffic,
        )?;
        let r = world.renderer()?;
        w.world = Some((weather, world, r));
    }
    let (_, world, renderer) = w.world.as_mut().expect("just made");
    let mut spec = EpisodeSpec::new(route.start, route.goal, cfg.traffic, seed);
    let on_policy = cfg.learner.as_ref();
    if let Some(cap) = on_policy.and_then(|op| op.episode_s) {
        spec.time_budget = Some(episode::time_budget(route.length).min(cap));
    }
    let noisy = Noisy::new(&mut *w.agent, Noiser::new(noise, seed));
    let mut agent: Box<dyn crate::agents::Agent + '_> = match (on_policy, w.learner.as_deref_mut()) {
        (Some(op), Some(learner)) => Box::new(Settled::new(Mixture::new(noisy, learner, op.beta, seed).with_all_branches(op.all_branches))),
        _ => Box::new(Settled::new(noisy)),
    };
    let mut meta = serde_json::json!({"town": town.name, "collection_seed": cfg.seed, "episode": e, "format": "mjdrive-cil-1"});
    if let Some(op) = on_policy {
        meta["round"] = op.round.into();
        meta["beta"] = op.beta.into();
        meta["learner"] = op.weights_hash.clone().into();
    }
    let meta = meta.to_string();
    let mut learner_frames = 0usize;
    let mut chunk = Chunk::default();
    let mut files: Vec<String> = vec![];
    let mut frames = 0usize;
    let mut err: Option<CollectError> = None;
    let mut watch = DropWatch::default();
    let mut sink = |f: &FrameSample| -> ControlFlow<String> {
        let r = f.record;
        // Crashed or stuck episodes are dropped: stop driving them at once.
        if let Some(why) = watch.check(r) {
            return ControlFlow::Break(why);
        }
        if err.is_some() {
            return ControlFlow::Break("write error".into());
        }
        if r.frame < SETTLE_FRAMES {
            return ControlFlow::Continue(());
        }
        frame_rows(&mut chunk, f, e, weather, &cams, on_policy.is_some(), on_policy.is_some_and(|op| op.all_branches));
        if f.label.is_some_and(|l| l.learner) {
            learner_frames += 1;
        }
        while chunk.rows() >= ROWS_PER_FILE {
            let rest = split_off(&mut chunk, ROWS_PER_FILE);
            match write_next(&chunk, out, e, &mut files, &meta) {
                Ok(n) => frames += n,
                Err(x) => err = Some(x),
            }
            chunk = rest;
        }
        ControlFlow::Continue(())
    };
    let net = town.network.clone();
    let res =
        episode::run(world, &mut agent, &spec, Some(renderer), &Rig::protocol(ImageKinds::ALL), Some(&mut sink)).map_err(|x| io(out, x))?;
    drop(agent);
    if let Some(x) = err {
        return Err(x);
    }
    if let Some(fatal) = w.learner.as_ref().and_then(|l| l.fatal()) {
        return Err(io(out, format!("episode {e}: the learner failed: {fatal}")));
    }
    let (status, kept) = if on_policy.is_some() {
        // Kept however it ended, up to where it stopped: the rows not yet in a file
        // too, so a crash after a few seconds still gives its frames.
        if chunk.rows() > 0 {
            frames += write_next(&chunk, out, e, &mut files, &meta)?;
        }
        let ended = match &res.ending {
            episode::Ending::Success => "success".to_string(),
            episode::Ending::Stopped { reason } => reason.clone(),
            e => format!("{e:?}").to_lowercase(),
        };
        (format!("kept: {ended}"), true)
    } else {
        let status = match &res.ending {
            episode::Ending::Stopped { reason } => format!("dropped: {reason}"),
            e => drop_reason(&res.log, e).map_or("kept".to_string(), |r| format!("dropped: {r}")),
        };
        let kept = status == "kept";
        (status, kept)
    };
    for name in &files {
        let tmp = out.join(format!("{name}.partial"));
        if kept {
            std::fs::rename(&tmp, out.join(name)).map_err(|x| io(&tmp, x))?;
        } else {
            let _ = std::fs::remove_file(&tmp);
        }
    }
    let pose = |p: crate::plan::LanePos| {
        let q = p.pose(&net);
        [q.x, q.y, q.yaw.to_degrees()]
    };
    Ok(EpisodeEntry {
        episode: e,
        town: town.name.clone(),
        weather,
        route_seed,
        start: pose(route.start),
        goal: pose(route.goal),
        seed,
        noise,
        frames: if kept { frames } else { 0 },
        driven: res.frames,
        files: if kept { files } else { vec![] },
        status,
        round: on_policy.map(|op| op.round),
        learner_frames: on_policy.map(|_| learner_frames),
    })
}

/// Writes `chunk` as episode `e`'s next file, under its temporary name (renamed when the
/// episode is kept), and returns its frames (centre-camera rows).
fn write_next(chunk: &Chunk, out: &Path, e: u64, files: &mut Vec<String>, meta: &str) -> Result<usize, CollectError> {
    let name = format!("data_{e:05}_{:03}.h5", files.len());
    // The name is recorded even if the write failed: the caller stops the episode, and
    // the partial file is cleaned up with the others.
    let written = chunk.write(&out.join(format!("{name}.partial")), meta);
    files.push(name);
    written?;
    Ok(chunk.camera.iter().filter(|&&c| c == 0).count())
}

/// An on-policy round's learned driver: the recorded weights, refused if the file
/// changed since the round began.
fn learner_of(op: &OnPolicy, out: &Path) -> Result<Box<dyn crate::agents::Agent>, String> {
    let w = &out.join(&op.weights);
    let bytes = std::fs::read(w).map_err(|e| format!("{}: cannot read the round's learner: {e}", w.display()))?;
    let hash = format!("{:016x}", crate::store::fnv_bytes(&bytes));
    if hash != op.weights_hash {
        return Err(format!("{}: fnv1a64 {hash}, but the round began with {} (the file was changed)", w.display(), op.weights_hash));
    }
    let model = out.join(&op.model);
    let t = crate::agents::cil::Trained::with_weights(&model, w).map_err(|e| e.to_string())?;
    let name = format!("cil:{}@round_{:02}", model.display(), op.round);
    let a = crate::agents::cil::CilAgent::from_model(name, t, false, &Default::default()).map_err(|e| e.to_string())?;
    Ok(Box::new(a))
}

/// Moves rows `at..` of `c` into a new chunk.
fn split_off(c: &mut Chunk, at: usize) -> Chunk {
    let img = H * W;
    Chunk {
        rgb: c.rgb.split_off(at * img * 3),
        targets: c.targets.split_off(at * TARGETS),
        depth: c.depth.split_off(at * img),
        depth_m: c.depth_m.split_off(at * img),
        seg: c.seg.split_off(at * img),
        camera: c.camera.split_off(at),
        trace: c.trace.split_off(at * 3),
        driver: if c.driver.is_empty() { vec![] } else { c.driver.split_off(at) },
        branches: if c.branches.is_empty() { vec![] } else { c.branches.split_off(at * 12) },
    }
}

/// Collects into `out` until the kept frames reach `cfg.hours`; `progress(frames, target)`.
pub fn collect(
    cfg: &CollectConfig,
    out: &Path,
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<Vec<EpisodeEntry>, CollectError> {
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    let manifest = out.join("collect.json");
    match std::fs::read_to_string(&manifest) {
        Ok(t) => {
            let old: CollectConfig = serde_json::from_str(&t).map_err(|e| io(&manifest, e))?;
            if &old != cfg {
                return Err(CollectError::Mismatch {
                    path: out.display().to_string(),
                    what: crate::store::field_differences(&old, cfg).join("; "),
                });
            }
        }
        Err(_) => write_atomic(&manifest, serde_json::to_string_pretty(cfg).map_err(|e| io(&manifest, e))?.as_bytes())
            .map_err(|e| io(&manifest, e))?,
    }
    // Leftovers of a killed run: temporary files and files of unrecorded episodes.
    let index = out.join("episodes.jsonl");
    let have: Vec<EpisodeEntry> = read_jsonl(&index).map_err(|e| io(&index, e))?;
    let recorded: std::collections::BTreeSet<String> = have.iter().flat_map(|e| e.files.iter().cloned()).collect();
    for p in std::fs::read_dir(out).map_err(|e| io(out, e))?.filter_map(|e| e.ok().map(|e| e.path())) {
        let name = p.file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
        if name.ends_with(".partial") || (name.ends_with(".h5") && !recorded.contains(&name)) {
            std::fs::remove_file(&p).map_err(|e| io(&p, e))?;
        }
    }
    let town = Arc::new(Town::resolve(&cfg.town).map_err(|e| io(Path::new(&cfg.town), e))?);
    let target = (cfg.hours * 36_000.0).ceil() as usize;
    let entries: Mutex<BTreeMap<u64, EpisodeEntry>> = Mutex::new(have.into_iter().map(|e| (e.episode, e)).collect());
    let next = Mutex::new(0u64);
    let failure: Mutex<Option<CollectError>> = Mutex::new(None);
    // Kept frames of the prefix of finished episodes 0..k, and whether it reaches the target.
    let prefix = |m: &BTreeMap<u64, EpisodeEntry>| -> (usize, Option<u64>) {
        let mut total = 0;
        let mut e = 0;
        while let Some(x) = m.get(&e) {
            total += x.frames;
            if total >= target {
                return (total, Some(e));
            }
            e += 1;
        }
        (total, None)
    };
    std::thread::scope(|sc| {
        for _ in 0..jobs.max(1) {
            sc.spawn(|| {
                // The expert (or the configured driver) and an on-policy round's learner.
                let drivers = cfg
                    .agent
                    .parse::<crate::agents::spec::AgentSpec>()
                    .map_err(|e| e.to_string())
                    .and_then(|a| a.build(&Default::default()).map_err(|e| e.to_string()))
                    .and_then(|a| Ok((a, cfg.learner.as_ref().map(|op| learner_of(op, out)).transpose()?)));
                let (agent, learner) = match drivers {
                    Ok(d) => d,
                    Err(msg) => {
                        failure
                            .lock()
                            .expect("no worker panicked")
                            .get_or_insert(CollectError::Io { path: out.display().to_string(), msg });
                        return;
                    }
                };
                let mut w = Worker { world: None, agent, learner };
                loop {
                    if failure.lock().expect("no worker panicked").is_some() {
                        return;
                    }
                    let e = {
                        let m = entries.lock().expect("no worker panicked");
                        if prefix(&m).1.is_some() {
                            return;
                        }
                        let mut n = next.lock().expect("no worker panicked");
                        while m.contains_key(&*n) {
                            *n += 1;
                        }
                        if *n >= MAX_EPISODES {
                            failure.lock().expect("no worker panicked").get_or_insert(CollectError::Io {
                                path: out.display().to_string(),
                                msg: format!("{MAX_EPISODES} episodes did not reach {target} frames (are most episodes dropped?)"),
                            });
                            return;
                        }
                        *n += 1;
                        *n - 1
                    };
                    match drive_episode(cfg, &town, out, &mut w, e) {
                        Ok(entry) => {
                            let mut m = entries.lock().expect("no worker panicked");
                            if let Err(x) = append_jsonl(&index, &entry) {
                                failure.lock().expect("no worker panicked").get_or_insert(io(&index, x));
                                return;
                            }
                            m.insert(e, entry);
                            progress(prefix(&m).0.min(target), target);
                        }
                        Err(x) => {
                            failure.lock().expect("no worker panicked").get_or_insert(x);
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().expect("no worker panicked") {
        return Err(e);
    }
    let mut m = entries.into_inner().expect("no worker panicked");
    let (_, last) = prefix(&m);
    let last = last.unwrap_or(u64::MAX);
    // Episodes past the prefix were driven by idle workers: not part of this dataset.
    let extra: Vec<u64> = m.keys().copied().filter(|&e| e > last).collect();
    if !extra.is_empty() {
        for e in &extra {
            for f in &m[e].files {
                let _ = std::fs::remove_file(out.join(f));
            }
            m.remove(e);
        }
        let text: String = m.values().map(|x| serde_json::to_string(x).map(|l| l + "\n").unwrap_or_default()).collect();
        write_atomic(&index, text.as_bytes()).map_err(|e| io(&index, e))?;
    }
    Ok(m.into_values().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(corner_starts: Option<f64>) -> CollectConfig {
        CollectConfig {
            town: "town1".into(),
            weathers: vec![1, 3, 6, 8],
            hours: 0.1,
            seed: 5,
            traffic: TrafficCounts::NONE,
            agent: "expert".into(),
            shadows: true,
            learner: Some(OnPolicy {
                model: "m".into(),
                weights: "w.ot".into(),
                weights_hash: "0".into(),
                beta: 0.5,
                round: 1,
                episode_s: Some(60.0),
                all_branches: false,
                corner_starts,
            }),
        }
    }

    #[test]
    fn corner_starts_put_that_share_of_a_rounds_episodes_on_a_corner_approach_and_leave_the_other_plans_as_they_were() {
        let town = Town::resolve("town1").unwrap();
        let net = &town.network;
        let plans = |c| (0..200).map(|e| episode_plan(&round(c), &town, e)).collect::<Vec<_>>();
        let (none, zero, half) = (plans(None), plans(Some(0.0)), plans(Some(0.5)));
        assert_eq!(none, zero);
        let on_corner = |r: &crate::plan::Route| r.lanes.get(1).is_some_and(|&l| crate::plan::is_corner(net, l));
        let mut moved = 0;
        for (a, b) in none.iter().zip(&half) {
            // Weather, route seed, noise and episode seed are the same draws.
            assert_eq!((a.0, a.2, a.3, a.4), (b.0, b.2, b.3, b.4));
            if a.1 != b.1 {
                assert!(on_corner(&b.1), "{b:?}");
                moved += 1;
            }
        }
        // About half (binomial, 200 draws: 100 +- 7), none of them by chance a corner route already.
        assert!((75..=125).contains(&moved), "{moved} of 200 on corner routes");
        assert!(none.iter().filter(|p| on_corner(&p.1)).count() < 40);
    }
}
