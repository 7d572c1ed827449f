//! The privileged expert: it reads the route, the lane centrelines, every actor and the
//! light states. Pure pursuit on the route's centreline for steering; a speed target
//! from the protocol's speeds (about 35 km/h on straights, 15 km/h in turns), lowered to
//! stop before red lights, cars (moving or parked) and walkers ahead; a PI controller to reach it.

use super::{Agent, AgentError, Observation};
use crate::actors::vehicles::{is_turn, junction_entry};
use crate::actors::{Body2, LightState};
use crate::plan::junction_turn;
use crate::town::geom::{V2, point_at, seg_point_dist};
use crate::town::network::{Network, Turn};
use crate::world::{Control, VehicleParams};

/// Target speeds (m/s).
pub const CRUISE: f64 = 35.0 / 3.6;
pub const TURN: f64 = 15.0 / 3.6;
/// Deceleration used to plan slowing down for turns (m/s^2) and for stops.
const PLAN_DECEL: f64 = 1.5;
const STOP_DECEL: f64 = 3.0;
/// How far ahead the expert looks along its route (m).
const HORIZON: f64 = 50.0;
/// Distances kept to what is ahead (m, front bumper to obstacle).
const CAR_GAP: f64 = 3.5;
const WALKER_GAP: f64 = 4.5;
const LINE_GAP: f64 = 0.8;

#[derive(Debug, Clone)]
pub struct Expert {
    params: VehicleParams,
    integral: f64,
    /// The speed it aimed at in the last step (m/s), for logs.
    pub target_speed: f64,
}

impl Default for Expert {
    fn default() -> Self {
        Expert::new()
    }
}

struct Sample {
    d: f64,
    p: V2,
}

impl Expert {
    pub fn new() -> Expert {
        Expert { params: VehicleParams::default(), integral: 0.0, target_speed: 0.0 }
    }

    fn samples(net: &Network, slices: &[(usize, f64, f64)]) -> Vec<Sample> {
        let mut out = Vec::new();
        let mut base = 0.0;
        for &(lane, from, to) in slices {
            let mut s = from;
            while s < to {
                out.push(Sample { d: base + (s - from), p: point_at(&net.lanes[lane].pts, s).0 });
                s += 1.0;
            }
            base += to - from;
        }
        out
    }

    /// Steering toward the route point `lookahead` metres ahead (pure pursuit about the
    /// rear axle), as a command in [-1, 1] with positive to the right.
    fn steer(&self, ego: &Body2, target: V2) -> f64 {
        let f = ego.dir();
        let rear = ego.pos - f * (self.params.wheelbase / 2.0);
        let to = target - rear;
        let l = to.len().max(0.5);
        let alpha = f.cross(to).atan2(f.dot(to));
        let kappa = 2.0 * alpha.sin() / l;
        if kappa.abs() < 1e-6 {
            return 0.0;
        }
        let r = 1.0 / kappa.abs();
        let r_inner = (r - self.params.track / 2.0).max(self.params.wheelbase * 0.5);
        let inner = (self.params.wheelbase / r_inner).atan();
        let cmd = (inner / self.params.max_steer).min(1.0);
        // Left (counter-clockwise) curvature is a negative steer command.
        if kappa > 0.0 { -cmd } else { cmd }
    }
}

impl Agent for Expert {
    fn name(&self) -> String {
        "expert".into()
    }

    fn privileged(&self) -> bool {
        true
    }

    fn reset(&mut self) {
        self.integral = 0.0;
        self.target_speed = 0.0;
    }

    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        let p = obs.privileged.as_ref().ok_or_else(|| AgentError("the expert is privileged: the episode gave it no world".into()))?;
        Ok(self.drive(obs, p.world, p.route))
    }

    /// At a junction approach, the controller on each way through the junction (a copy
    /// of it, so its own state is untouched), the route's own way included; elsewhere
    /// the current command's control only.
    fn branch_labels(&self, obs: &Observation) -> Option<super::BranchLabels> {
        let p = obs.privileged.as_ref()?;
        let net = &p.world.town.network;
        let mut out: super::BranchLabels = [None; 4];
        let branch = |c: crate::plan::Command| crate::learn::net::branch_of(c.code()) as usize;
        // Past the horizon, so no alternative's goal slows the car.
        for (command, tracker) in p.route.alternatives(net, HORIZON + 30.0) {
            out[branch(command)] = Some(self.clone().drive(&obs.unprivileged(command), p.world, &tracker));
        }
        if out[branch(obs.command)].is_none() {
            out[branch(obs.command)] = Some(self.clone().drive(obs, p.world, p.route));
        }
        Some(out)
    }
}

impl Expert {
    /// The controller on any route (the reference driver gives it its own).
    pub fn drive(&mut self, obs: &Observation, world: &crate::world::World, route: &crate::plan::RouteTracker) -> Control {
        let net = &world.town.network;
        let ego = world.ego_body();
        let v: f64 = obs.measurements.forward_speed;
        let t = world.time();
        let slices = route.ahead(net, HORIZON);
        let samples = Expert::samples(net, &slices);
        let remaining = route.remaining(net);

        // --- steering -------------------------------------------------------------------
        let lookahead = (2.5 + 0.4 * v.max(0.0)).clamp(3.5, 8.0);
        let target = samples.iter().find(|s| s.d >= lookahead).or(samples.last()).map(|s| s.p);
        let steer = match target {
            Some(p) if remaining > 0.5 => self.steer(&ego, p),
            _ => 0.0,
        };

        // --- speed target ---------------------------------------------------------------
        let mut vt: f64 = CRUISE;
        // A left or right turn at a T-junction is slowed for from the moment the command
        // names it, at the one deceleration that reaches the turn speed at the junction
        // (below). Bends outside junctions keep the planned profile: the command there
        // is "follow lane" and the road ahead shows the bend.
        let turn_ahead = match route.next_junction(net) {
            Some((Turn::Left | Turn::Right, d)) => Some(d),
            _ => None,
        };
        if turn_ahead == Some(0.0) {
            vt = vt.min(TURN);
        }
        let mut d = -route.s;
        for &l in route.route.lanes.iter().skip(route.idx) {
            if d > HORIZON {
                break;
            }
            if is_turn(net, l) && junction_turn(net, l).is_none() {
                vt = vt.min((TURN * TURN + 2.0 * PLAN_DECEL * d.max(0.0)).sqrt());
            }
            d += net.lanes[l].length;
        }
        // The road's own speed (cruise, slowing for turns): below it, something to stop
        // or slow for (a car, a walker, a light, the goal) sets the target.
        let road_speed = vt;
        let stop_at = |gap: f64, margin: f64| (2.0 * STOP_DECEL * (gap - margin).max(0.0)).sqrt();

        // Cars and walkers on the path.
        let actors = &world.actors;
        let near = |b: &Body2| b.pos.dist(ego.pos) < HORIZON + 6.0;
        let cars: Vec<&Body2> = actors.npcs.iter().map(|n| &n.body).chain(&actors.parked).filter(|b| near(b)).collect();
        let walkers: Vec<&Body2> = actors.walkers.iter().map(|w| &w.body).filter(|b| near(b)).collect();
        let crossings = actors.crossings();
        'scan: for s in samples.iter().filter(|s| s.d > 0.0) {
            for c in &cars {
                if c.covers(s.p, 0.5, ego.half_wid + 0.35) {
                    // Able to stop behind it even if it brakes hard (6 m/s^2).
                    let gap = s.d - ego.half_len;
                    let lv = c.speed.max(0.0);
                    vt = vt.min((2.0 * STOP_DECEL * (gap - CAR_GAP + lv * lv / 12.0).max(0.0)).sqrt());
                    break 'scan;
                }
            }
            for w in &walkers {
                let soon = w.pos + w.velocity() * 1.5;
                if w.covers(s.p, 0.5, ego.half_wid + 0.6) || s.p.dist(soon) < ego.half_wid + 0.8 {
                    let gap = s.d - ego.half_len;
                    vt = vt.min(stop_at(gap, WALKER_GAP));
                    break 'scan;
                }
            }
            for c in &crossings {
                if seg_point_dist(c.0, c.1, s.p) < ego.half_wid + 1.2 {
                    vt = vt.min(stop_at(s.d - ego.half_len, WALKER_GAP - 1.0));
                    break 'scan;
                }
            }
        }

        // Lights and the junction rule at the next T-junction on the route.
        let mut to_end = 0.0;
        for (i, &(lane, from, to)) in slices.iter().enumerate() {
            if junction_entry(net, lane).is_some() {
                if i == 0 {
                    // Inside the junction: go on through.
                    break;
                }
                let (j, road) = junction_entry(net, lane).expect("checked above");
                let gap = to_end - ego.half_len;
                let light = actors.lights.approach_state(j, road, t);
                let must_stop = match light {
                    LightState::Green => false,
                    LightState::Yellow => gap > v * v / (2.0 * STOP_DECEL),
                    LightState::Red => true,
                };
                let taken = actors.taken(net, &[]);
                let blocked = taken.iter().any(|&(_, c)| actors.conflicts[lane].contains(&c));
                if must_stop || blocked {
                    vt = vt.min(stop_at(gap, LINE_GAP));
                }
                break;
            }
            to_end += to - from;
        }
        // Near the goal: arrive, then stop.
        vt = vt.min(stop_at(remaining + 1.5, 0.0).max(1.0));

        // --- Speed control ----------------------------------------------------------------
        // Throttle modulates speed (PI with a feed-forward of the target); a little over
        // the target the expert lifts off and coasts, and the brake comes in only when
        // coasting cannot slow it enough, in proportion to the excess over the coasting
        // band, and for stops. A controller that braked at 0.3 m/s over the target
        // alternated throttle and light braking at cruise, and an L1 regressor learns the
        // median of such two-valued labels. Only the road's own speed gets the band:
        // behind a car, towards a light, a walker or the goal (a target below the road
        // speed) and at low targets the brake comes in at 0.3 m/s over, as before, so
        // following and stopping stay as safe and precise as they were.
        //
        // Approaching a turn at a T-junction faster than the turn speed, the expert
        // brakes at the deceleration that reaches it at the junction, a_req = (v^2 -
        // TURN^2) / 2d, recomputed each step: on that path a_req stays constant, so the
        // brake label is one level from the command's onset to the junction, a function of
        // the command and the speed that an L1 regressor can fit. The profile it replaced
        // (coast inside the band from 33 m, then brake in proportion to the excess from
        // about 24 m) split the turn rows above 5 m/s between coasting and braking at the
        // same speed, and the learner, fitting their median, entered turns at 8 m/s
        // against the expert's 3 (results/issue36-probes/full-budget/).
        let (own_speed, mut road_speed) = (road_speed, road_speed);
        let braking_for_turn = match turn_ahead {
            Some(d) if d > 0.0 => {
                road_speed = road_speed.min(TURN);
                (v > TURN + TURN_SLACK).then(|| {
                    let a_req = (v * v - TURN * TURN) / (2.0 * (d - TURN_AT).max(1.0));
                    ((a_req - COAST_DECEL) / BRAKE_DECEL).clamp(0.0, 1.0)
                })
            }
            _ => None,
        };
        if braking_for_turn.is_none() {
            vt = vt.min(road_speed);
        }
        self.target_speed = if braking_for_turn.is_some() { vt.min(TURN) } else { vt };
        let err = vt - v;
        let band = if vt >= COAST_FROM && vt >= road_speed - 1e-9 { COAST_BAND } else { 0.3 };
        let mut c = Control { steer: steer as f32, throttle: 0.0, brake: 0.0 };
        if vt < 0.2 && v < 0.5 {
            self.integral = 0.0;
            c.brake = 1.0;
        } else if let Some(b) = braking_for_turn {
            // Something ahead that needs more (a light, a car, a walker: a target under
            // the road's own) still gets it, from 0.3 m/s over as elsewhere.
            self.integral *= 0.9;
            let more = if vt < own_speed - 1e-9 && err < -0.3 { 0.25 * -err } else { 0.0 };
            c.brake = b.max(more).clamp(0.0, 1.0) as f32;
        } else if err >= -band {
            self.integral = (self.integral + err * 0.1).clamp(0.0, 4.0);
            c.throttle = (0.3 * err + 0.08 * self.integral + 0.02 * vt).clamp(0.0, 1.0) as f32;
        } else {
            self.integral *= 0.9;
            c.brake = (0.25 * (-err - band + 0.3)).clamp(0.0, 1.0) as f32;
        }
        c
    }
}

/// Braking for a turn aims to reach `TURN` this far (m) before the junction's connector,
/// and ends within `TURN_SLACK` (m/s) of it, where coasting takes over.
const TURN_AT: f64 = 1.0;
const TURN_SLACK: f64 = 0.5;
/// The ego car's deceleration (m/s^2) per unit brake (3,600 N m of brake torque on
/// 0.34 m wheels against about 1,530 kg: 6.9; 6.7-7.5 measured on Town 2 stops) and
/// when coasting at 5-11 m/s (drag and rolling resistance: 0.1-0.17).
const BRAKE_DECEL: f64 = 6.9;
const COAST_DECEL: f64 = 0.15;

/// Over the target by up to this much (m/s) the expert coasts instead of braking, when
/// the target is the road's own speed and at least `COAST_FROM` (not a stop).
const COAST_BAND: f64 = 1.2;
const COAST_FROM: f64 = 0.9 * TURN;
