//! `mjdrive._core`: the Rust engine behind the Python package. A thin binding over the
//! same world, episode and runner that `bench` uses, so results are identical from
//! either side. The Gymnasium environment and the numpy conversions live in the Python
//! package (`python/mjdrive/`); this module hands it plain dicts of bytes and floats.
//!
//! The GIL is released while the world steps and renders (`Python::detach`).

use mjdrive::actors::TrafficCounts;
use mjdrive::agents::expert::Expert;
use mjdrive::agents::{Agent, AgentError, Observation};
use mjdrive::bench::runner::{self, AgentInfo, RunConfig, RunDir};
use mjdrive::bench::{report, suite::Suite};
use mjdrive::episode::metrics::EventCounts;
use mjdrive::episode::{Ending, EpisodeSpec, EpisodeState, FrameRecord};
use mjdrive::sensors::camera::CameraMount;
use mjdrive::sensors::render::{Renderer, View, Want};
use mjdrive::sensors::rig::{CameraImages, ImageKinds, Rig};
use mjdrive::town::Town;
use mjdrive::world::{Control, Weather, World};
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::sync::{Arc, Mutex};

/// Moves a value that is not `Send` (a renderer and its GL context) into a closure that
/// runs while the GIL is released. Sound here: `Python::detach` runs the closure on the
/// calling thread, and an `Env`'s core is only reached on its own thread
/// (`ThreadBound`), so the value never leaves it.
struct SameThread<T>(T);
unsafe impl<T> Send for SameThread<T> {}

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Penalties of the reward (per event of the protocol's rules, counted at its frame).
const LANE_PENALTY: f64 = 10.0;
const COLLISION_PENALTY: f64 = 100.0;

fn rig_of(cameras: &[String], images: &[String]) -> PyResult<Rig> {
    let kinds = ImageKinds::parse(&images.join(",")).map_err(value_err)?;
    let rig = Rig { cameras: cameras.to_vec(), images: kinds };
    rig.mounts().map_err(value_err)?;
    Ok(rig)
}

/// The observation as Python sees it: speed, command, and per camera its images as bytes
/// (uint8 HWC rgb; active_depth and seg one byte a pixel; depth float32 little-endian).
fn obs_dict<'py>(py: Python<'py>, obs: &Observation) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("speed", obs.measurements.forward_speed)?;
    d.set_item("command", obs.command.code())?;
    let cams = PyDict::new(py);
    for c in obs.cameras {
        cams.set_item(&c.camera, camera_dict(py, c)?)?;
    }
    d.set_item("cameras", cams)?;
    Ok(d)
}

fn camera_dict<'py>(py: Python<'py>, c: &CameraImages) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    if !c.images.rgb.is_empty() {
        d.set_item("rgb", PyBytes::new(py, &c.images.rgb))?;
    }
    if !c.active_depth.is_empty() {
        d.set_item("active_depth", PyBytes::new(py, &c.active_depth))?;
    }
    if !c.images.seg.is_empty() {
        d.set_item("seg", PyBytes::new(py, &c.images.seg))?;
    }
    if !c.images.depth.is_empty() {
        let bytes: Vec<u8> = c.images.depth.iter().flat_map(|v| v.to_le_bytes()).collect();
        d.set_item("depth", PyBytes::new(py, &bytes))?;
    }
    Ok(d)
}

fn record_dict<'py>(py: Python<'py>, r: &FrameRecord) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let v = serde_json::to_value(r).map_err(value_err)?;
    if let serde_json::Value::Object(m) = v {
        for (k, x) in m {
            match x {
                serde_json::Value::Number(n) if n.is_u64() => d.set_item(k, n.as_u64())?,
                serde_json::Value::Number(n) => d.set_item(k, n.as_f64())?,
                _ => {}
            }
        }
    }
    Ok(d)
}

fn ending_name(e: &Ending) -> String {
    match e {
        Ending::Success => "success".into(),
        Ending::Timeout => "timeout".into(),
        Ending::Failed { reason } => format!("failed: {reason}"),
        Ending::Stopped { reason } => format!("stopped: {reason}"),
    }
}

/// One world, its renderer and a running episode, driven from Python.
struct EnvCore {
    town: Arc<Town>,
    weather: u32,
    /// The sun weathers' shadows (`Weather::shadowed`).
    shadows: bool,
    rig: Rig,
    traffic: TrafficCounts,
    privileged: bool,
    world: Option<World>,
    renderer: Option<Renderer>,
    state: Option<EpisodeState>,
    expert: Expert,
    events: EventCounts,
    closed: bool,
}

impl EnvCore {
    fn live(&self) -> PyResult<()> {
        if self.closed {
            return Err(PyRuntimeError::new_err("the environment is closed"));
        }
        Ok(())
    }

    /// A world for `weather` with the rig's cameras (and the centre camera, for
    /// `render`), and its renderer; rebuilt only when the weather changes.
    fn ensure_world(&mut self, weather: u32) -> PyResult<()> {
        if self.world.is_some() && self.weather == weather {
            return Ok(());
        }
        let w = Weather::by_id(weather).map_err(value_err)?.shadowed(self.shadows);
        let mut mounts = self.rig.mounts().map_err(value_err)?;
        if !mounts.iter().any(|m| m.name == "center") {
            mounts.insert(0, CameraMount::protocol_set()[0].clone());
        }
        self.renderer = None;
        self.state = None;
        let world = World::with_traffic(self.town.clone(), w, mounts, self.traffic).map_err(value_err)?;
        self.renderer = Some(world.renderer().map_err(value_err)?);
        self.world = Some(world);
        self.weather = weather;
        Ok(())
    }

    /// The privileged extras: the expert's control for this observation and the route
    /// ahead (x, y every 2 m for 50 m).
    fn privileged_dict<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        if !self.privileged {
            return Ok(None);
        }
        let (Some(world), Some(state)) = (&self.world, &self.state) else { return Ok(None) };
        let obs = state.obs(world);
        let c = self.expert.act(&obs).map_err(value_err)?;
        let d = PyDict::new(py);
        d.set_item("expert_action", vec![c.steer, c.throttle, c.brake])?;
        let net = &world.town.network;
        let mut pts = vec![];
        for (lane, from, to) in state.route().ahead(net, 50.0) {
            let mut s = from;
            while s < to {
                let (p, _) = mjdrive::town::geom::point_at(&net.lanes[lane].pts, s);
                pts.push(vec![p.x, p.y]);
                s += 2.0;
            }
        }
        d.set_item("route_ahead", pts)?;
        d.set_item("route_remaining", state.route().remaining(net))?;
        Ok(Some(d))
    }

    fn observation<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (Some(world), Some(state)) = (&self.world, &self.state) else { return Err(PyRuntimeError::new_err("call reset() first")) };
        obs_dict(py, &state.obs(world))
    }

    fn info<'py>(&mut self, py: Python<'py>, new_events: &EventCounts) -> PyResult<Bound<'py, PyDict>> {
        let state = self.state.as_ref().ok_or_else(|| PyRuntimeError::new_err("call reset() first"))?;
        let info = record_dict(py, state.info())?;
        let ev = PyDict::new(py);
        for k in mjdrive::episode::metrics::EventKind::ALL {
            ev.set_item(k.name(), new_events.get(k))?;
        }
        info.set_item("events", ev)?;
        info.set_item("time_budget", state.time_budget())?;
        info.set_item("ending", state.done().map(ending_name))?;
        if let Some(p) = self.privileged_dict(py)? {
            info.set_item("privileged", p)?;
        }
        Ok(info)
    }
}

impl EnvCore {
    #[allow(clippy::too_many_arguments)]
    fn new(
        town: &str,
        weather: u32,
        cameras: Vec<String>,
        images: Vec<String>,
        traffic: &str,
        vehicles: Option<usize>,
        pedestrians: Option<usize>,
        privileged: bool,
        shadows: bool,
    ) -> PyResult<EnvCore> {
        let town = Arc::new(Town::resolve(town).map_err(value_err)?);
        let rig = rig_of(&cameras, &images)?;
        let base = match traffic {
            "none" => TrafficCounts::NONE,
            "dynamic" => Suite::resolve("corl2017").map_err(value_err)?.dynamic_traffic(&town.name),
            t => return Err(PyValueError::new_err(format!("unknown traffic '{t}' (none, dynamic)"))),
        };
        let traffic = TrafficCounts { vehicles: vehicles.unwrap_or(base.vehicles), pedestrians: pedestrians.unwrap_or(base.pedestrians) };
        Weather::by_id(weather).map_err(value_err)?;
        Ok(EnvCore {
            town,
            weather,
            shadows,
            rig,
            traffic,
            privileged,
            world: None,
            renderer: None,
            state: None,
            expert: Expert::new(),
            events: EventCounts::default(),
            closed: false,
        })
    }

    /// Starts an episode: route `route` (a seeded random route; default: the seed) or
    /// the pair `start`/`goal` ([x, y, heading degrees] on lane centrelines). Returns
    /// (observation, info).
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
        route: Option<u64>,
        start: Option<[f64; 3]>,
        goal: Option<[f64; 3]>,
        weather: Option<u32>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        self.live()?;
        if route.is_some() && (start.is_some() || goal.is_some()) {
            return Err(PyValueError::new_err("give a route or a start and goal, not both"));
        }
        self.ensure_world(weather.unwrap_or(self.weather))?;
        let net = &self.town.network;
        let (a, b) = match (start, goal) {
            (Some(s), Some(g)) => {
                let pair = mjdrive::bench::suite::PairSpec { start: s, goal: g };
                let r = mjdrive::bench::suite::pair_route(net, &pair).map_err(value_err)?;
                (r.start, r.goal)
            }
            (None, None) => {
                let r = mjdrive::plan::random_route(&self.town, route.unwrap_or(seed), mjdrive::bench::drive::MIN_ROUTE);
                (r.start, r.goal)
            }
            _ => return Err(PyValueError::new_err("give both start and goal, or neither")),
        };
        let spec = EpisodeSpec::new(a, b, self.traffic, seed);
        self.expert.reset();
        self.events = EventCounts::default();
        let rig = self.rig.clone();
        let privileged = self.privileged;
        let world = SameThread(self.world.as_mut().expect("ensured"));
        let renderer = SameThread(self.renderer.as_mut());
        let state = py.detach(move || {
            let (w, r) = (world, renderer);
            EpisodeState::reset(w.0, r.0, &spec, &rig, privileged).map(SameThread).map_err(|e| e.to_string())
        });
        let state = state.map_err(PyValueError::new_err)?.0;
        if let Some(end) = state.done() {
            // A start at the goal (or within its radius) would hand back an ended episode.
            return Err(PyValueError::new_err(format!(
                "the episode ended at reset ({}): the start is within the goal's radius; choose a goal farther away",
                ending_name(end)
            )));
        }
        self.state = Some(state);
        let obs = self.observation(py)?;
        let info = self.info(py, &EventCounts::default())?;
        info.set_item("reward", 0.0)?;
        Ok((obs, info))
    }

    /// Applies (steer, throttle, brake) for 100 ms. Returns (observation, reward,
    /// terminated, truncated, info).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        steer: f32,
        throttle: f32,
        brake: f32,
    ) -> PyResult<(Bound<'py, PyDict>, f64, bool, bool, Bound<'py, PyDict>)> {
        self.live()?;
        let c = Control { steer, throttle, brake };
        if c.sanitised().is_none() {
            return Err(PyValueError::new_err(format!("the action must be finite, got [{steer}, {throttle}, {brake}]")));
        }
        let state = self.state.as_mut().ok_or_else(|| PyRuntimeError::new_err("call reset() first"))?;
        if state.done().is_some() {
            return Err(PyRuntimeError::new_err("the episode has ended: call reset()"));
        }
        let before = state.info().remaining;
        let world = SameThread(self.world.as_mut().expect("a state has a world"));
        let renderer = SameThread(self.renderer.as_mut());
        let st = SameThread(state);
        py.detach(move || {
            let (w, r, s) = (world, renderer, st);
            s.0.step(w.0, r.0, c);
        });
        let state = self.state.as_ref().expect("still there");
        let now = EventCounts::of(state.log());
        let new = now.since(&self.events);
        self.events = now;
        let progress = before - state.info().remaining;
        let reward = progress - LANE_PENALTY * (new.sidewalk + new.opposite_lane) as f64 - COLLISION_PENALTY * new.collisions() as f64;
        let (terminated, truncated) = match state.done() {
            Some(Ending::Timeout) => (false, true),
            Some(_) => (true, false),
            None => (false, false),
        };
        let obs = self.observation(py)?;
        let info = self.info(py, &new)?;
        info.set_item("progress_m", progress)?;
        Ok((obs, reward, terminated, truncated, info))
    }

    /// The centre camera's view at `width` x `height` (4:3, at most 800x600), RGB bytes.
    fn render<'py>(&mut self, py: Python<'py>, width: u32, height: u32) -> PyResult<Bound<'py, PyBytes>> {
        self.live()?;
        let world = self.world.as_mut().ok_or_else(|| PyRuntimeError::new_err("call reset() first"))?;
        let r = self.renderer.as_mut().expect("a world has a renderer");
        let cam = world.cameras.iter().position(|m| m.name == "center").expect("the world has the centre camera");
        let (w, rr) = (SameThread(world), SameThread(r));
        let img = py.detach(move || {
            let (w, r) = (w, rr);
            w.0.render(r.0, cam, View::Full { width, height }, Want { rgb: true, depth: false, seg: false }).map_err(|e| e.to_string())
        });
        Ok(PyBytes::new(py, &img.map_err(PyValueError::new_err)?.rgb))
    }

    /// Releases the world and its GL context; later calls raise.
    fn close(&mut self) {
        self.state = None;
        self.renderer = None;
        self.world = None;
        self.closed = true;
    }
}

/// The rule an environment's thread follows: its world, renderer and GL context live on
/// the thread that created it.
const THREAD_RULE: &str = "an mjdrive environment is bound to the thread that created it (its GL context and world live there): create one \
    environment per thread and use it only there";

/// A value reached only from the thread that made it; from any other thread `get`
/// raises RuntimeError (not a panic). Dropped elsewhere (a garbage collection on
/// another thread), the value is leaked: its GL context can only be released on its own
/// thread.
struct ThreadBound<T> {
    owner: std::thread::ThreadId,
    inner: std::mem::ManuallyDrop<T>,
}

// Sound: the inner value is touched only on `owner` (`get` checks, `drop` leaks it
// elsewhere), so sharing or moving the wrapper never moves the value's use.
unsafe impl<T> Send for ThreadBound<T> {}
unsafe impl<T> Sync for ThreadBound<T> {}

impl<T> ThreadBound<T> {
    fn new(value: T) -> ThreadBound<T> {
        ThreadBound { owner: std::thread::current().id(), inner: std::mem::ManuallyDrop::new(value) }
    }

    fn get(&mut self) -> PyResult<&mut T> {
        if std::thread::current().id() != self.owner {
            return Err(PyRuntimeError::new_err(THREAD_RULE));
        }
        Ok(&mut self.inner)
    }
}

impl<T> Drop for ThreadBound<T> {
    fn drop(&mut self) {
        if std::thread::current().id() == self.owner {
            // SAFETY: dropped once, here, on its own thread.
            unsafe { std::mem::ManuallyDrop::drop(&mut self.inner) }
        }
    }
}

/// The Python class: an `EnvCore` reached only from its own thread.
#[pyclass]
struct Env {
    town: String,
    core: ThreadBound<EnvCore>,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (town, weather = 1, cameras = vec!["center".to_string()], images = vec!["rgb".to_string()], traffic = "none", vehicles = None, pedestrians = None, privileged = false, shadows = true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        town: &str,
        weather: u32,
        cameras: Vec<String>,
        images: Vec<String>,
        traffic: &str,
        vehicles: Option<usize>,
        pedestrians: Option<usize>,
        privileged: bool,
        shadows: bool,
    ) -> PyResult<Env> {
        let core = EnvCore::new(town, weather, cameras, images, traffic, vehicles, pedestrians, privileged, shadows)?;
        Ok(Env { town: core.town.name.clone(), core: ThreadBound::new(core) })
    }

    /// Starts an episode: route `route` (a seeded random route; default: the seed) or
    /// the pair `start`/`goal` ([x, y, heading degrees] on lane centrelines). Returns
    /// (observation, info).
    #[pyo3(signature = (seed, route = None, start = None, goal = None, weather = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: u64,
        route: Option<u64>,
        start: Option<[f64; 3]>,
        goal: Option<[f64; 3]>,
        weather: Option<u32>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
        self.core.get()?.reset(py, seed, route, start, goal, weather)
    }

    /// Applies (steer, throttle, brake) for 100 ms. Returns (observation, reward,
    /// terminated, truncated, info).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        steer: f32,
        throttle: f32,
        brake: f32,
    ) -> PyResult<(Bound<'py, PyDict>, f64, bool, bool, Bound<'py, PyDict>)> {
        self.core.get()?.step(py, steer, throttle, brake)
    }

    /// The centre camera's view at `width` x `height` (4:3, at most 800x600), RGB bytes.
    #[pyo3(signature = (width = 400, height = 300))]
    fn render<'py>(&mut self, py: Python<'py>, width: u32, height: u32) -> PyResult<Bound<'py, PyBytes>> {
        self.core.get()?.render(py, width, height)
    }

    /// Releases the world and its GL context; later calls raise.
    fn close(&mut self) -> PyResult<()> {
        self.core.get()?.close();
        Ok(())
    }

    #[getter]
    fn town(&self) -> String {
        self.town.clone()
    }
}

/// A Python callable as a driver: called with the raw observation dict, it returns
/// (steer, throttle, brake). The first exception stops the whole run.
struct PyPolicy {
    policy: Py<PyAny>,
    rig: Rig,
    name: String,
    error: Arc<Mutex<Option<String>>>,
}

impl Agent for PyPolicy {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn rig(&self) -> Rig {
        self.rig.clone()
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        let r: PyResult<(f32, f32, f32)> = Python::attach(|py| {
            let d = obs_dict(py, obs)?;
            let out = self.policy.call1(py, (d,))?;
            let v: Vec<f32> = out.extract(py)?;
            if v.len() != 3 {
                return Err(PyValueError::new_err(format!("the policy returned {} numbers, expected 3 (steer, throttle, brake)", v.len())));
            }
            Ok((v[0], v[1], v[2]))
        });
        match r {
            Ok((steer, throttle, brake)) => Ok(Control { steer, throttle, brake }),
            Err(e) => {
                let msg = e.to_string().replace('\n', " ");
                self.error.lock().expect("no panic").get_or_insert(msg.clone());
                Err(AgentError(msg))
            }
        }
    }
    fn fatal(&self) -> Option<String> {
        self.error.lock().expect("no panic").clone()
    }
}

/// Runs the suite (a condition or `all`) with a Python policy through the Rust runner,
/// writing the same run folder as `bench run` (resumable); returns results.json's text.
#[pyfunction]
#[pyo3(signature = (policy, condition, out, jobs = 1, suite = "corl2017", tasks = None, episodes_limit = None, repeats = 1, cameras = vec!["center".to_string()], images = vec!["rgb".to_string()], name = "policy", shadows = true))]
#[allow(clippy::too_many_arguments)]
fn run_benchmark(
    py: Python<'_>,
    policy: Py<PyAny>,
    condition: &str,
    out: &str,
    jobs: usize,
    suite: &str,
    tasks: Option<Vec<String>>,
    episodes_limit: Option<usize>,
    repeats: u32,
    cameras: Vec<String>,
    images: Vec<String>,
    name: &str,
    shadows: bool,
) -> PyResult<String> {
    if jobs == 0 {
        return Err(PyValueError::new_err("jobs must be at least 1"));
    }
    let rig = rig_of(&cameras, &images)?;
    let s = Suite::resolve(suite).map_err(value_err)?;
    let agent_name = format!("python:{name}");
    let mut cfg = RunConfig::new(&s, suite, condition, tasks.as_deref(), repeats, &agent_name, episodes_limit, None).map_err(value_err)?;
    cfg.shadows = shadows;
    let dir = std::path::Path::new(out);
    let rd = RunDir::open(dir, &cfg).map_err(value_err)?;
    let planned = runner::plan(&s, &cfg).map_err(value_err)?.len();
    let error = Arc::new(Mutex::new(None));
    let make = || -> Result<Box<dyn Agent>, runner::RunError> {
        Ok(Box::new(PyPolicy {
            policy: Python::attach(|py| policy.clone_ref(py)),
            rig: rig.clone(),
            name: agent_name.clone(),
            error: error.clone(),
        }))
    };
    let recs =
        py.detach(|| runner::run_with(&s, &cfg, &rd, jobs, &make, &|_, _, _| {})).map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
    let info = AgentInfo {
        name: agent_name.clone(),
        privileged: false,
        rig: rig.clone(),
        models: vec![],
        device: mjdrive::agents::spec::Device::Cpu,
        torch_threads: 1,
    };
    let res = report::finish(dir, &s, &cfg, planned, &recs, &info).map_err(value_err)?;
    serde_json::to_string(&res).map_err(value_err)
}

/// The Rust side of the speed comparison: the same loop as `DrivingEnv.step` with a
/// constant action, without Python; episode steps per second.
#[pyfunction]
#[pyo3(signature = (town = "town1", frames = 300, weather = 1))]
fn rust_step_fps(py: Python<'_>, town: &str, frames: usize, weather: u32) -> PyResult<f64> {
    let t = Arc::new(Town::resolve(town).map_err(value_err)?);
    let rig = Rig::centre(ImageKinds { rgb: true, ..ImageKinds::NONE });
    let w = Weather::by_id(weather).map_err(value_err)?;
    py.detach(move || -> Result<f64, String> {
        let mut world = World::new(t.clone(), w, rig.mounts().map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
        let mut r = world.renderer().map_err(|e| e.to_string())?;
        let route = mjdrive::plan::random_route(&t, 0, mjdrive::bench::drive::MIN_ROUTE);
        let mut spec = EpisodeSpec::new(route.start, route.goal, TrafficCounts::NONE, 0);
        spec.time_budget = Some(1e9);
        let mut st = EpisodeState::reset(&mut world, Some(&mut r), &spec, &rig, false).map_err(|e| e.to_string())?;
        let t0 = std::time::Instant::now();
        let mut n = 0;
        while n < frames {
            if st.done().is_some() {
                st = EpisodeState::reset(&mut world, Some(&mut r), &spec, &rig, false).map_err(|e| e.to_string())?;
            }
            st.step(&mut world, Some(&mut r), Control { steer: 0.0, throttle: 0.3, brake: 0.0 });
            // What the binding copies out each frame.
            let obs = st.obs(&world);
            std::hint::black_box(obs.cameras.first().map(|c| c.images.rgb.clone()));
            n += 1;
        }
        Ok(frames as f64 / t0.elapsed().as_secs_f64())
    })
    .map_err(PyRuntimeError::new_err)
}

/// The versions this build links.
#[pyfunction]
fn versions() -> (String, String) {
    (mjdrive::sim::MUJOCO_VERSION.to_string(), mjdrive::provenance::libtorch_version())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // As `bench` does: learned drivers on the same kernels on every AVX2 CPU (a process
    // whose libtorch already ran, e.g. torch imported and used first, keeps its own).
    mjdrive::provenance::pin_kernels();
    m.add_class::<Env>()?;
    m.add_function(wrap_pyfunction!(run_benchmark, m)?)?;
    m.add_function(wrap_pyfunction!(rust_step_fps, m)?)?;
    m.add_function(wrap_pyfunction!(versions, m)?)?;
    Ok(())
}
