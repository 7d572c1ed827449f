//! NPC vehicles: kinematic cars that follow lane centrelines, take seeded random turns,
//! keep their distance with the intelligent driver model (IDM), stop at red lights and
//! for pedestrians, and take turns through T-junctions.
//!
//! Kinematic (mocap) rather than physical: their motion is exact and cheap, and it does
//! not depend on contact details, so traffic replays bitwise from a seed. The ego car
//! still hits them for real: their geoms collide with its chassis. A car the ego hits
//! stops where it is, as a crashed car would.
//!
//! Junction rule: a car may enter a T-junction connector only if no other car is on, or
//! has claimed, a connector that conflicts with it (paths within `CONFLICT_GAP`). A car
//! claims its connector when it is the first in line and close to the stop line; a claim
//! is kept until it has left the junction. The ego car takes part through what anyone
//! could observe of it, whichever driver it has (`World::ego_occupancy`).

use super::body::Body2;
use super::lights::{LightState, Lights};
use crate::rng::Rng;
use crate::town::geom::{V2, point_at, seg_point_dist, seg_seg_dist};
use crate::town::network::{LaneKind, Network, NodeKind, Turn};

pub use super::body::{NPC_HALF_LEN, NPC_HALF_WID};
/// Two connectors of one junction conflict when their centrelines come this close (m).
const CONFLICT_GAP: f64 = 3.2;
/// Cruise and turning speeds (m/s): about 30 km/h and 16 km/h.
pub const CRUISE: f64 = 8.3;
pub const TURN_SPEED: f64 = 4.5;
/// IDM: max acceleration, comfortable deceleration (m/s^2), jam gap (m), headway (s).
const IDM_A: f64 = 2.0;
const IDM_B: f64 = 3.0;
const IDM_S0: f64 = 2.5;
const IDM_T: f64 = 1.0;
const MAX_DECEL: f64 = 6.0;
/// How far ahead a car looks for obstacles (m) and how finely (m).
const LOOKAHEAD: f64 = 45.0;
const SAMPLE: f64 = 1.0;

/// Which connectors of the same junction conflict, per lane (empty for road lanes).
pub fn conflicts(net: &Network) -> Vec<Vec<usize>> {
    let mut out = vec![vec![]; net.lanes.len()];
    for (i, li) in net.lanes.iter().enumerate() {
        let LaneKind::Connector { node: ni, .. } = li.kind else { continue };
        if net.nodes[ni].kind != NodeKind::TJunction {
            continue;
        }
        for (j, lj) in net.lanes.iter().enumerate() {
            let LaneKind::Connector { node: nj, .. } = lj.kind else { continue };
            if i == j || nj != ni || li.prev == lj.prev {
                continue;
            }
            let close = li.pts.windows(2).any(|a| lj.pts.windows(2).any(|b| seg_seg_dist(a[0], a[1], b[0], b[1]) < CONFLICT_GAP));
            if close {
                out[i].push(j);
            }
        }
    }
    out
}

/// The T-junction and approach road of a connector, if `lane` is one.
pub fn junction_entry(net: &Network, lane: usize) -> Option<(usize, usize)> {
    match net.lanes[lane].kind {
        LaneKind::Connector { node, from_road, .. } => net.nodes[node].junction.map(|j| (j, from_road)),
        _ => None,
    }
}

pub fn is_turn(net: &Network, lane: usize) -> bool {
    matches!(net.lanes[lane].kind, LaneKind::Connector { turn: Turn::Left | Turn::Right, .. })
}

#[derive(Debug, Clone)]
pub struct Npc {
    /// Lanes ahead: `path[0]` is the current one; always at least 3 long.
    pub path: Vec<usize>,
    pub s: f64,
    pub speed: f64,
    /// Personal speed factor (0.85..1.05).
    pub eager: f64,
    /// The junction connector this car has claimed, if any.
    pub claim: Option<usize>,
    pub hit: bool,
    pub body: Body2,
    /// Lane it was on before `path[0]` (for the rear of the body on lane changes).
    prev_lane: Option<usize>,
    rng: Rng,
}

/// What an NPC sees of the world when it decides.
pub struct Scene<'a> {
    pub net: &'a Network,
    pub lights: &'a Lights,
    pub time: f64,
    /// Every car (NPCs by index, then the ego, then the parked cars) and every walker.
    pub cars: &'a [Body2],
    pub walkers: &'a [Body2],
    /// The rest of each crossing a walker is on (see `Walker::crossing_rest`).
    pub crossings: &'a [(V2, V2)],
    pub conflicts: &'a [Vec<usize>],
}

impl Npc {
    pub fn new(net: &Network, lane: usize, s: f64, seed: u64, index: u64) -> Npc {
        let mut rng = Rng::new(seed ^ 0x6e70_6373, index);
        let eager = rng.uniform(0.85, 1.05);
        let mut n = Npc {
            path: vec![lane],
            s,
            speed: 0.0,
            eager,
            claim: None,
            hit: false,
            body: Body2::car(V2::default(), 0.0, 0.0),
            prev_lane: None,
            rng,
        };
        n.extend(net);
        n.body = n.pose(net);
        n
    }

    fn extend(&mut self, net: &Network) {
        while self.path.len() < 4 {
            let last = *self.path.last().expect("a path is never empty");
            let next = &net.lanes[last].next;
            let pick = next[self.rng.below(next.len())];
            self.path.push(pick);
        }
    }

    /// A point on the path `d` metres from the car's centre (negative: behind).
    fn along(&self, net: &Network, d: f64) -> (V2, V2) {
        let mut s = self.s + d;
        if s < 0.0 {
            if let Some(p) = self.prev_lane {
                let l = &net.lanes[p];
                return point_at(&l.pts, l.length + s);
            }
            return point_at(&net.lanes[self.path[0]].pts, 0.0);
        }
        for &l in &self.path {
            let len = net.lanes[l].length;
            if s <= len {
                return point_at(&net.lanes[l].pts, s);
            }
            s -= len;
        }
        let l = &net.lanes[*self.path.last().expect("a path is never empty")];
        point_at(&l.pts, l.length)
    }

    fn pose(&self, net: &Network) -> Body2 {
        let (p, _) = self.along(net, 0.0);
        let (f, _) = self.along(net, 1.4);
        let (r, _) = self.along(net, -1.4);
        let dir = f - r;
        let yaw = if dir.len() > 1e-6 { dir.angle() } else { self.along(net, 0.0).1.angle() };
        Body2::car(p, yaw, self.speed)
    }

    /// Distance from the car's centre to the end of `path[k]` (m).
    fn to_end_of(&self, net: &Network, k: usize) -> f64 {
        let mut d = net.lanes[self.path[0]].length - self.s;
        for &l in &self.path[1..=k] {
            d += net.lanes[l].length;
        }
        d
    }

    /// Free distance ahead (front bumper to obstacle) and the obstacle's speed along
    /// the path, for the nearest car or walker on the path within `LOOKAHEAD`.
    fn leader(&self, sc: &Scene, me: usize) -> Option<(f64, f64)> {
        let here = self.body.pos;
        let near_cars: Vec<&Body2> =
            sc.cars.iter().enumerate().filter(|&(j, c)| j != me && c.pos.dist(here) < LOOKAHEAD + 6.0).map(|(_, c)| c).collect();
        let near_walkers: Vec<&Body2> = sc.walkers.iter().filter(|w| w.pos.dist(here) < LOOKAHEAD + 6.0).collect();
        let near_crossings: Vec<&(V2, V2)> = sc.crossings.iter().filter(|c| seg_point_dist(c.0, c.1, here) < LOOKAHEAD + 6.0).collect();
        if near_cars.is_empty() && near_walkers.is_empty() && near_crossings.is_empty() {
            return None;
        }
        let mut d = NPC_HALF_LEN * 0.5;
        while d < LOOKAHEAD {
            let (q, dir) = self.along(sc.net, d);
            for c in &near_cars {
                if c.covers(q, 0.5, NPC_HALF_WID + 0.3) {
                    return Some((d - NPC_HALF_LEN, c.velocity().dot(dir).max(0.0)));
                }
            }
            for w in &near_walkers {
                // A walker counts where it is and where it will be in a second.
                let ahead = w.pos + w.velocity() * 1.0;
                if w.covers(q, 0.4, NPC_HALF_WID + 0.5) || q.dist(ahead) < NPC_HALF_WID + 0.6 {
                    return Some((d - NPC_HALF_LEN, 0.0));
                }
            }
            for c in &near_crossings {
                if seg_point_dist(c.0, c.1, q) < NPC_HALF_WID + 1.0 {
                    return Some((d - NPC_HALF_LEN, 0.0));
                }
            }
            d += SAMPLE;
        }
        None
    }

    /// Distance from the front bumper to where the car must stop before the next
    /// junction (red light, or a conflicting car in the junction), if it must.
    fn stop_line(&mut self, sc: &Scene, me: usize, leader_gap: Option<f64>, taken: &mut Vec<(usize, usize)>) -> Option<f64> {
        // Already inside a junction: keep going.
        if junction_entry(sc.net, self.path[0]).is_some() {
            return None;
        }
        let next = self.path[1];
        let (j, road) = junction_entry(sc.net, next)?;
        let gap = self.to_end_of(sc.net, 0) - NPC_HALF_LEN - 0.5;
        if self.claim == Some(next) {
            return None;
        }
        if gap > 30.0 {
            return None;
        }
        let must_stop = match sc.lights.approach_state(j, road, sc.time) {
            LightState::Green => false,
            // Stop on yellow when it can be done comfortably.
            LightState::Yellow => gap > self.speed * self.speed / (2.0 * IDM_B),
            LightState::Red => true,
        };
        if must_stop {
            return Some(gap);
        }
        // First in line and close: try to claim the connector.
        let first = leader_gap.is_none_or(|g| g > gap);
        let near = gap < self.speed * self.speed / (2.0 * IDM_B) + 4.0;
        if first && near {
            let blocked = taken.iter().any(|&(car, lane)| car != me && sc.conflicts[next].contains(&lane));
            if blocked {
                return Some(gap);
            }
            self.claim = Some(next);
            taken.push((me, next));
            return None;
        }
        Some(gap)
    }

    /// One control step of `dt` seconds. `taken`: (car index, connector) for every
    /// junction connector a car is on or has claimed; a new claim is added to it.
    pub fn step(&mut self, sc: &Scene, me: usize, taken: &mut Vec<(usize, usize)>, dt: f64) {
        if self.hit {
            self.speed = 0.0;
            self.body = self.pose(sc.net);
            return;
        }
        let net = sc.net;
        let leader = self.leader(sc, me);
        let stop = self.stop_line(sc, me, leader.map(|l| l.0), taken);
        // Desired speed: cruise, slowing ahead of turns.
        let mut v0 = CRUISE * self.eager;
        let mut d = -self.s;
        for &l in &self.path {
            if is_turn(net, l) {
                v0 = v0.min((TURN_SPEED * TURN_SPEED + 2.0 * 1.5 * d.max(0.0)).sqrt());
            }
            d += net.lanes[l].length;
            if d > 60.0 {
                break;
            }
        }
        let v = self.speed;
        let mut acc = IDM_A * (1.0 - (v / v0).powi(4));
        let mut obstacles: Vec<(f64, f64, f64)> = Vec::new();
        if let Some((g, lv)) = leader {
            obstacles.push((g, lv, IDM_S0));
        }
        if let Some(g) = stop {
            obstacles.push((g, 0.0, 0.5));
        }
        let mut hard_gap = f64::INFINITY;
        for (g, lv, s0) in obstacles {
            let s_star = s0 + v * IDM_T + v * (v - lv) / (2.0 * (IDM_A * IDM_B).sqrt());
            acc -= IDM_A * (s_star.max(0.0) / g.max(0.1)).powi(2);
            hard_gap = hard_gap.min(g - 0.3);
        }
        let acc = acc.max(-MAX_DECEL);
        let mut nv = (v + acc * dt).max(0.0);
        // Never move into what is ahead, whatever the model says.
        if nv * dt > hard_gap.max(0.0) {
            nv = hard_gap.max(0.0) / dt;
        }
        self.speed = nv;
        self.advance(net, nv * dt);
        self.body = self.pose(net);
    }

    fn advance(&mut self, net: &Network, ds: f64) {
        self.s += ds;
        while self.s > net.lanes[self.path[0]].length {
            self.s -= net.lanes[self.path[0]].length;
            let left = self.path.remove(0);
            if self.claim == Some(left) {
                self.claim = None;
            }
            self.prev_lane = Some(left);
            self.extend(net);
        }
    }

    /// The connector it is on, if it is inside a junction.
    pub fn on_connector(&self, net: &Network) -> Option<usize> {
        junction_entry(net, self.path[0]).map(|_| self.path[0])
    }
}
