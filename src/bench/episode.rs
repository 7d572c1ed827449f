//! One episode: a world reset to a start, a route to a goal, an agent driving until it
//! arrives, runs out of time, or the episode fails. The per-frame log is everything the
//! metrics need; nothing outside the episode's spec and the agent affects it.

use crate::actors::TrafficCounts;
use crate::agents::{Agent, Label, Observation};
use crate::plan::{self, Command, LanePos, Route, RouteTracker};
use crate::sensors::render::{Images, Renderer, View, Want};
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
    Failed { reason: String },
    /// The caller's frame sink ended the episode.
    Stopped { reason: String },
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

/// What a sink sees of each frame the agent acted on: the measurements and record at
/// the frame, the images (when rendering), the control applied for the next 100 ms, and
/// the agent's label for it (see `Agent::label`).
pub struct FrameSample<'a> {
    pub record: &'a FrameRecord,
    pub measurements: &'a Measurements,
    pub images: Option<&'a [Images]>,
    pub applied: Control,
    pub label: Option<Label>,
}

/// Optional per-frame output, called after the agent acted; `Break(reason)` ends the
/// episode there (`Ending::Stopped`), e.g. a recorder that drops crashed episodes.
pub type FrameSink<'a> = dyn FnMut(&FrameSample) -> std::ops::ControlFlow<String> + 'a;

/// Runs one episode. `renderer` is needed when the agent wants images or `sink` wants
/// them; every camera of the world is rendered at the network view.
pub fn run(world: &mut World, agent: &mut dyn Agent, spec: &EpisodeSpec, mut renderer: Option<&mut Renderer>, sink: Option<&mut FrameSink>) -> Result<EpisodeResult, plan::PlanError> {
    let net = world.town.network.clone();
    let route: Route = plan::route(&net, spec.start, spec.goal)?;
    let budget = spec.time_budget.unwrap_or_else(|| time_budget(route.length));
    let placed = world.reset_episode(spec.start.pose(&net), spec.seed, spec.traffic);
    agent.reset();
    let mut tracker = RouteTracker::new(route.clone());
    let mut log = Vec::new();
    let mut clamped = 0u32;
    let mut sink = sink;
    let (goal, _) = spec.goal.point(&net);
    let ending = loop {
        let m = world.measurements();
        let pos = crate::town::geom::v2(m.pos[0], m.pos[1]);
        tracker.update(&net, pos, m.yaw);
        let command = tracker.command(&net, spec.success_radius);
        let rec = record(&m, &net, &tracker, command);
        let want_images = agent.needs_images() || sink.is_some() && renderer.is_some();
        let images: Option<Vec<Images>> = match (&mut renderer, want_images) {
            (Some(r), true) => {
                r.set_geom_colours(&world.lamp_colours());
                let cams = world.cameras.clone();
                match cams.iter().enumerate().map(|(i, cam)| r.render(&mut world.data, i, View::Network, Want::ALL, cam)).collect::<Result<Vec<_>, _>>() {
                    Ok(v) => Some(v),
                    Err(e) => break Ending::Failed { reason: format!("rendering failed at frame {}: {e}", m.frame) },
                }
            }
            _ => None,
        };
        log.push(rec);
        if pos.dist(goal) <= spec.success_radius {
            break Ending::Success;
        }
        if m.time >= budget {
            break Ending::Timeout;
        }
        let control = {
            let obs = Observation { measurements: &m, command, images: images.as_deref(), world, route: &tracker };
            agent.act(&obs)
        };
        let Some(c) = control.sanitised() else {
            break Ending::Failed { reason: format!("agent '{}' returned a non-finite control {control:?} at frame {}", agent.name(), m.frame) };
        };
        if c != control {
            clamped += 1;
        }
        if let Some(s) = sink.as_deref_mut()
            && let std::ops::ControlFlow::Break(reason) = s(&FrameSample { record: &rec, measurements: &m, images: images.as_deref(), applied: c, label: agent.label() })
        {
            break Ending::Stopped { reason };
        }
        world.set_ego_claims(agent.claims());
        if let Err(d) = world.step(c) {
            break Ending::Failed { reason: format!("simulation diverged: {d}") };
        }
    };
    let last = log.last().map_or(0.0, |r| r.time);
    Ok(EpisodeResult { ending, route_length: route.length, time_budget: budget, duration: last, frames: log.len(), replans: tracker.replans, clamped_controls: clamped, placed, log })
}
