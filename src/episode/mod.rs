//! One episode, steppable: a world reset to a start, a route to a goal, and a driver's
//! controls applied frame by frame until it arrives, runs out of time, or the episode
//! fails. `Episode::reset` / `Episode::step` is the one place that drives anything: the
//! benchmark, the dataset collector, training's validation and the Python front end all
//! go through it (`run` is the loop over it for a Rust `Agent`).
//!
//! Each frame the episode renders exactly the rig it was given (the driver's, perhaps
//! with a recorder's), once, and computes active depth once. The per-frame log is
//! everything the metrics need; nothing outside the episode's spec and the controls
//! affects it.

pub mod metrics;

use crate::actors::TrafficCounts;
use crate::agents::{Agent, AgentError, Label, Observation, Privileged};
use crate::plan::{self, Command, LanePos, Route, RouteTracker};
use crate::sensors::render::{Renderer, View};
use crate::sensors::rig::{CameraImages, Rig, RigError};
use crate::world::{Control, Measurements, World};

/// Success: within this distance (m, 2D) of the goal (protocol section 5).
pub const SUCCESS_RADIUS: f64 = 2.0;

/// Time budget (s) for a route of `length` m: driven at 10 km/h, plus 10 s.
pub fn time_budget(length: f64) -> f64 {
    length / (10.0 / 3.6) + 10.0
}

/// What defines an episode once the world (town, weather) is chosen.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeSpec {
    pub start: LanePos,
    pub goal: LanePos,
    pub traffic: TrafficCounts,
    /// Seeds the traffic, the light phases and anything random in the agent's world.
    pub seed: u64,
    /// Success: within this distance of the goal (m).
    pub success_radius: f64,
    /// Seconds allowed; `None`: the protocol's rule on the route length (`time_budget`).
    pub time_budget: Option<f64>,
}

impl EpisodeSpec {
    /// An episode under the protocol's success radius and time budget.
    pub fn new(start: LanePos, goal: LanePos, traffic: TrafficCounts, seed: u64) -> EpisodeSpec {
        EpisodeSpec { start, goal, traffic, seed, success_radius: SUCCESS_RADIUS, time_budget: None }
    }
}

/// One line of the per-frame log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameRecord {
    pub frame: u64,
    pub time: f64,
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
    pub speed: f64,
    pub steer: f32,
    pub throttle: f32,
    pub brake: f32,
    pub command: u8,
    pub opposite_lane: f64,
    pub off_road: f64,
    pub sidewalk: f64,
    pub collision_vehicles: f64,
    pub collision_pedestrians: f64,
    pub collision_other: f64,
    /// Distance left along the route and straight-line distance to the goal (m).
    pub remaining: f64,
    pub goal_distance: f64,
}

impl FrameRecord {
    /// The record of measurements `m` under `command`, with the route's distances.
    pub fn new(m: &Measurements, command: Command, remaining: f64, goal_distance: f64) -> FrameRecord {
        FrameRecord {
            frame: m.frame,
            time: m.time,
            x: m.pos[0],
            y: m.pos[1],
            yaw: m.yaw,
            speed: m.forward_speed,
            steer: m.control.steer,
            throttle: m.control.throttle,
            brake: m.control.brake,
            command: command.code(),
            opposite_lane: m.fractions.opposite_lane,
            off_road: m.fractions.off_road,
            sidewalk: m.fractions.sidewalk,
            collision_vehicles: m.collision.vehicles,
            collision_pedestrians: m.collision.pedestrians,
            collision_other: m.collision.other,
            remaining,
            goal_distance,
        }
    }

    pub const CSV_HEADER: &'static str = "frame,time,x,y,yaw,speed,steer,throttle,brake,command,opposite_lane,off_road,sidewalk,collision_vehicles,collision_pedestrians,collision_other,remaining,goal_distance";

    /// A CSV line; floats in Rust's shortest round-trip form, so logs compare bitwise.
    pub fn csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.frame,
            self.time,
            self.x,
            self.y,
            self.yaw,
            self.speed,
            self.steer,
            self.throttle,
            self.brake,
            self.command,
            self.opposite_lane,
            self.off_road,
            self.sidewalk,
            self.collision_vehicles,
            self.collision_pedestrians,
            self.collision_other,
            self.remaining,
            self.goal_distance
        )
    }
}

/// A whole `frames.csv`: the header and one line per frame.
pub fn frames_csv(log: &[FrameRecord]) -> String {
    let mut csv = String::from(FrameRecord::CSV_HEADER);
    csv.push('\n');
    for f in log {
        csv.push_str(&f.csv());
        csv.push('\n');
    }
    csv
}

/// Reads a `frames.csv` written by `FrameRecord::csv`; errors name the line.
pub fn parse_frames_csv(text: &str) -> Result<Vec<FrameRecord>, String> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == FrameRecord::CSV_HEADER => {}
        Some(h) => return Err(format!("line 1: expected the header '{}', found '{h}'", FrameRecord::CSV_HEADER)),
        None => return Err("the file is empty".into()),
    }
    let mut out = Vec::new();
    for (i, l) in lines.enumerate() {
        let n = i + 2;
        let v: Vec<&str> = l.split(',').collect();
        if v.len() != 18 {
            return Err(format!("line {n}: {} fields, expected 18", v.len()));
        }
        let f = |k: usize| v[k].parse::<f64>().map_err(|_| format!("line {n}: field {} '{}' is not a number", k + 1, v[k]));
        let g = |k: usize| v[k].parse::<f32>().map_err(|_| format!("line {n}: field {} '{}' is not a number", k + 1, v[k]));
        out.push(FrameRecord {
            frame: v[0].parse().map_err(|_| format!("line {n}: frame '{}' is not a count", v[0]))?,
            time: f(1)?,
            x: f(2)?,
            y: f(3)?,
            yaw: f(4)?,
            speed: f(5)?,
            steer: g(6)?,
            throttle: g(7)?,
            brake: g(8)?,
            command: v[9].parse().map_err(|_| format!("line {n}: command '{}' is not a code", v[9]))?,
            opposite_lane: f(10)?,
            off_road: f(11)?,
            sidewalk: f(12)?,
            collision_vehicles: f(13)?,
            collision_pedestrians: f(14)?,
            collision_other: f(15)?,
            remaining: f(16)?,
            goal_distance: f(17)?,
        });
    }
    Ok(out)
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Ending {
    Success,
    Timeout,
    /// The simulation diverged or the agent returned an invalid control.
    Failed {
        reason: String,
    },
    /// The caller's frame sink ended the episode.
    Stopped {
        reason: String,
    },
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct EpisodeResult {
    pub ending: Ending,
    pub route_length: f64,
    pub time_budget: f64,
    /// Simulated seconds driven.
    pub duration: f64,
    pub frames: usize,
    pub replans: u32,
    /// Controls outside their range, clamped before use.
    pub clamped_controls: u32,
    pub placed: TrafficCounts,
    #[serde(skip)]
    pub log: Vec<FrameRecord>,
}

impl EpisodeResult {
    pub fn success(&self) -> bool {
        self.ending == Ending::Success
    }
}

fn record(m: &Measurements, net: &crate::town::network::Network, tracker: &RouteTracker, command: Command) -> FrameRecord {
    let (g, _) = tracker.route.goal.point(net);
    let goal_distance = g.dist(crate::town::geom::v2(m.pos[0], m.pos[1]));
    FrameRecord::new(m, command, tracker.remaining(net), goal_distance)
}

#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    #[error(transparent)]
    Plan(#[from] plan::PlanError),
    #[error("sensor rig: {0}")]
    Rig(#[from] RigError),
}

/// What `Episode::step` returns: the next observation, whether the episode has ended,
/// and the frame's log line.
pub struct Step<'a> {
    pub obs: Observation<'a>,
    pub done: Option<&'a Ending>,
    pub info: &'a FrameRecord,
}

/// The state of a running episode, apart from the world and renderer it runs on: a
/// caller that owns those (the Python environment) keeps this beside them and passes
/// them to each call; `Episode` pairs it with borrowed ones.
pub struct EpisodeState {
    rig: Rig,
    /// World camera index of each rig camera.
    cams: Vec<usize>,
    privileged: bool,
    spec: EpisodeSpec,
    town: std::sync::Arc<crate::town::Town>,
    route: Route,
    budget: f64,
    tracker: RouteTracker,
    log: Vec<FrameRecord>,
    clamped: u32,
    placed: TrafficCounts,
    m: Measurements,
    command: Command,
    images: Vec<CameraImages>,
    ending: Option<Ending>,
}

impl EpisodeState {
    /// Resets `world` to the spec's start and takes the first frame. `rig` is what to
    /// render each frame; `privileged` whether observations carry the world and route.
    /// A rig the world or renderer cannot serve is an error before anything is driven.
    pub fn reset(
        world: &mut World,
        renderer: Option<&mut Renderer>,
        spec: &EpisodeSpec,
        rig: &Rig,
        privileged: bool,
    ) -> Result<EpisodeState, EpisodeError> {
        let cams = rig.indices(&world.cameras)?;
        if !cams.is_empty() && renderer.is_none() {
            return Err(RigError::NoRenderer.into());
        }
        let town = world.town.clone();
        let net = &town.network;
        let route: Route = plan::route(net, spec.start, spec.goal)?;
        let budget = spec.time_budget.unwrap_or_else(|| time_budget(route.length));
        let placed = world.reset_episode(spec.start.pose(net), spec.seed, spec.traffic);
        let tracker = RouteTracker::new(route.clone());
        let m = world.measurements();
        let mut ep = EpisodeState {
            rig: rig.clone(),
            cams,
            privileged,
            spec: spec.clone(),
            town: town.clone(),
            route,
            budget,
            tracker,
            log: Vec::new(),
            clamped: 0,
            placed,
            m,
            command: Command::FollowLane,
            images: vec![],
            ending: None,
        };
        ep.observe(world, renderer);
        Ok(ep)
    }

    /// Measures, tracks the route, renders the rig, logs the frame, and ends the episode
    /// on arrival or when the budget is spent.
    fn observe(&mut self, world: &mut World, renderer: Option<&mut Renderer>) {
        let net = &self.town.network;
        self.m = world.measurements();
        let pos = crate::town::geom::v2(self.m.pos[0], self.m.pos[1]);
        self.tracker.update(net, pos, self.m.yaw);
        self.command = self.tracker.command(net, self.spec.success_radius);
        let rec = record(&self.m, net, &self.tracker, self.command);
        self.images.clear();
        if let Some(r) = renderer {
            let want = self.rig.images.want();
            for (k, &ci) in self.cams.iter().enumerate() {
                match world.render(r, ci, View::Network, want) {
                    Ok(mut images) => {
                        let active_depth = if self.rig.images.active_depth {
                            crate::sensors::depth::active_channel(&images.depth, images.width as usize, images.height as usize)
                        } else {
                            vec![]
                        };
                        // Raw depth was rendered for active depth only: hand out what was asked.
                        if !self.rig.images.depth {
                            images.depth = vec![];
                        }
                        self.images.push(CameraImages { camera: self.rig.cameras[k].clone(), images, active_depth });
                    }
                    Err(e) => {
                        self.ending = Some(Ending::Failed { reason: format!("rendering failed at frame {}: {e}", self.m.frame) });
                        break;
                    }
                }
            }
        }
        let goal_distance = rec.goal_distance;
        self.log.push(rec);
        if self.ending.is_some() {
            return;
        }
        if goal_distance <= self.spec.success_radius {
            self.ending = Some(Ending::Success);
        } else if self.m.time >= self.budget {
            self.ending = Some(Ending::Timeout);
        }
    }

    /// What a driver sees now (`world` must be the one the episode runs on).
    pub fn obs<'s>(&'s self, world: &'s World) -> Observation<'s> {
        Observation {
            measurements: &self.m,
            command: self.command,
            cameras: &self.images,
            privileged: self.privileged.then_some(Privileged { world, route: &self.tracker }),
        }
    }

    pub fn done(&self) -> Option<&Ending> {
        self.ending.as_ref()
    }

    /// The last frame's log line.
    pub fn info(&self) -> &FrameRecord {
        self.log.last().expect("reset logs the first frame")
    }

    /// The log so far.
    pub fn log(&self) -> &[FrameRecord] {
        &self.log
    }

    pub fn route(&self) -> &RouteTracker {
        &self.tracker
    }

    pub fn time_budget(&self) -> f64 {
        self.budget
    }

    /// Ends the episode here (a recorder's or caller's decision).
    pub fn stop(&mut self, reason: String) {
        if self.ending.is_none() {
            self.ending = Some(Ending::Stopped { reason });
        }
    }

    /// Fails the episode here (a driver that could not act).
    pub fn fail(&mut self, reason: String) {
        if self.ending.is_none() {
            self.ending = Some(Ending::Failed { reason });
        }
    }

    /// Applies `control` for 100 ms and observes the next frame. A non-finite control
    /// fails the episode; an out-of-range one is clamped and counted. Stepping an ended
    /// episode changes nothing.
    pub fn step(&mut self, world: &mut World, renderer: Option<&mut Renderer>, control: Control) {
        if self.ending.is_some() {
            return;
        }
        match control.sanitised() {
            None => self.ending = Some(Ending::Failed { reason: format!("non-finite control {control:?} at frame {}", self.m.frame) }),
            Some(c) => {
                if c != control {
                    self.clamped += 1;
                }
                match world.step(c) {
                    Ok(()) => self.observe(world, renderer),
                    Err(d) => self.ending = Some(Ending::Failed { reason: format!("simulation diverged: {d}") }),
                }
            }
        }
    }

    pub fn finish(self) -> EpisodeResult {
        let last = self.log.last().map_or(0.0, |r| r.time);
        EpisodeResult {
            ending: self.ending.unwrap_or(Ending::Stopped { reason: "not finished".into() }),
            route_length: self.route.length,
            time_budget: self.budget,
            duration: last,
            frames: self.log.len(),
            replans: self.tracker.replans,
            clamped_controls: self.clamped,
            placed: self.placed,
            log: self.log,
        }
    }
}

/// A running episode over a borrowed world (and, when the rig sees anything, a renderer
/// made for that world on this thread).
pub struct Episode<'a> {
    world: &'a mut World,
    renderer: Option<&'a mut Renderer>,
    state: EpisodeState,
}

impl<'a> Episode<'a> {
    /// See `EpisodeState::reset`.
    pub fn reset(
        world: &'a mut World,
        mut renderer: Option<&'a mut Renderer>,
        spec: &EpisodeSpec,
        rig: &Rig,
        privileged: bool,
    ) -> Result<Episode<'a>, EpisodeError> {
        let state = EpisodeState::reset(world, renderer.as_deref_mut(), spec, rig, privileged)?;
        Ok(Episode { world, renderer, state })
    }

    /// What a driver sees now.
    pub fn obs(&self) -> Observation<'_> {
        self.state.obs(self.world)
    }

    pub fn done(&self) -> Option<&Ending> {
        self.state.done()
    }

    pub fn info(&self) -> &FrameRecord {
        self.state.info()
    }

    pub fn stop(&mut self, reason: String) {
        self.state.stop(reason)
    }

    pub fn fail(&mut self, reason: String) {
        self.state.fail(reason)
    }

    /// Applies `control` for 100 ms; the next observation, the ending if any, the log line.
    pub fn step(&mut self, control: Control) -> Step<'_> {
        self.state.step(self.world, self.renderer.as_deref_mut(), control);
        Step { obs: self.state.obs(self.world), done: self.state.done(), info: self.state.info() }
    }

    pub fn finish(self) -> EpisodeResult {
        self.state.finish()
    }
}

/// What a sink sees of each frame the agent acted on: the measurements and record at
/// the frame, the rendered cameras, the control applied for the next 100 ms, and the
/// agent's label for it (see `Agent::label`).
pub struct FrameSample<'a> {
    pub record: &'a FrameRecord,
    pub measurements: &'a Measurements,
    pub cameras: &'a [CameraImages],
    pub applied: Control,
    pub label: Option<Label>,
}

/// Optional per-frame output, called after the agent acted; `Break(reason)` ends the
/// episode there (`Ending::Stopped`), e.g. a recorder that drops crashed episodes.
pub type FrameSink<'a> = dyn FnMut(&FrameSample) -> std::ops::ControlFlow<String> + 'a;

/// A driver's answer at `frame` as an episode takes it: the control and its sanitised
/// form (what is applied), or, for an error or a non-finite control, the reason the
/// episode fails. The loop here and the lockstep runner (`bench::lockstep`) share it.
pub fn checked_control(agent: &str, frame: u64, answer: Result<Control, AgentError>) -> Result<(Control, Control), String> {
    let control = answer.map_err(|e| format!("agent '{agent}' failed at frame {frame}: {e}"))?;
    match control.sanitised() {
        Some(applied) => Ok((control, applied)),
        None => Err(format!("agent '{agent}' returned a non-finite control {control:?} at frame {frame}")),
    }
}

/// Runs one episode with `agent`: the loop over `Episode`. The episode renders the
/// agent's rig together with `sink_rig` (what the sink wants to see); `renderer` must be
/// given when either sees anything, and the world must have their cameras.
pub fn run(
    world: &mut World,
    agent: &mut dyn Agent,
    spec: &EpisodeSpec,
    renderer: Option<&mut Renderer>,
    sink_rig: &Rig,
    sink: Option<&mut FrameSink>,
) -> Result<EpisodeResult, EpisodeError> {
    let rig = agent.rig().union(sink_rig);
    let privileged = agent.privileged();
    agent.reset();
    let mut ep = Episode::reset(world, renderer, spec, &rig, privileged)?;
    let mut sink = sink;
    let name = agent.name();
    while ep.done().is_none() {
        let answer = agent.act(&ep.obs());
        let (control, applied) = match checked_control(&name, ep.info().frame, answer) {
            Ok(c) => c,
            Err(reason) => {
                ep.fail(reason);
                break;
            }
        };
        if let Some(s) = sink.as_deref_mut() {
            let obs = ep.obs();
            let sample =
                FrameSample { record: ep.info(), measurements: obs.measurements, cameras: obs.cameras, applied, label: agent.label() };
            if let std::ops::ControlFlow::Break(reason) = s(&sample) {
                ep.stop(reason);
                break;
            }
        }
        ep.step(control);
    }
    Ok(ep.finish())
}
