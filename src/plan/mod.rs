//! Routes on the directed lane graph and the high-level command of each frame.
//!
//! A route is a chain of lanes from a start position on one lane to a goal position on
//! another, shortest by centreline length (Dijkstra, ties broken by lane index so the
//! same query always gives the same route). `RouteTracker` follows the car along it,
//! re-plans when the car leaves it, and gives the protocol's command: "follow lane" more
//! than `COMMAND_DISTANCE` from the next T-junction, otherwise that junction's manoeuvre.

use crate::rng::Rng;
use crate::town::Town;
use crate::town::geom::Pose2;
use crate::town::geom::{V2, point_at, project, wrap_angle};
use crate::town::network::{LaneKind, Network, NodeKind, Turn};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// The CIL high-level command codes (protocol section 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum Command {
    ReachGoal = 0,
    FollowLane = 2,
    Left = 3,
    Right = 4,
    Straight = 5,
}

impl Command {
    pub fn code(self) -> u8 {
        self as u8
    }
    pub fn from_code(c: u8) -> Option<Command> {
        Some(match c {
            0 => Command::ReachGoal,
            2 => Command::FollowLane,
            3 => Command::Left,
            4 => Command::Right,
            5 => Command::Straight,
            _ => return None,
        })
    }
    fn of_turn(t: Turn) -> Command {
        match t {
            Turn::Left => Command::Left,
            Turn::Right => Command::Right,
            Turn::Straight => Command::Straight,
        }
    }
}

/// Closer than this to the next junction along the route (m), the command is its manoeuvre.
pub const COMMAND_DISTANCE: f64 = 33.0;
/// A car this far (m) from every lane centreline of its heading is off the lane graph.
pub const MAX_LANE_OFFSET: f64 = 4.0;

/// A position on a lane: lane index and arc length along its centreline.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct LanePos {
    pub lane: usize,
    pub s: f64,
}

impl LanePos {
    pub fn point(&self, net: &Network) -> (V2, V2) {
        point_at(&net.lanes[self.lane].pts, self.s)
    }
    pub fn pose(&self, net: &Network) -> Pose2 {
        let (p, d) = self.point(net);
        Pose2 { x: p.x, y: p.y, yaw: d.angle() }
    }
}

/// The lane position nearest to `p` among lanes heading within 60 degrees of `yaw`, and
/// its distance; `None` when no such lane is within `MAX_LANE_OFFSET`.
pub fn locate(net: &Network, p: V2, yaw: f64) -> Option<(LanePos, f64)> {
    let mut best: Option<(LanePos, f64)> = None;
    for (i, lane) in net.lanes.iter().enumerate() {
        let pr = project(&lane.pts, p);
        if pr.dist > MAX_LANE_OFFSET || wrap_angle(pr.dir.angle() - yaw).abs() > std::f64::consts::FRAC_PI_3 {
            continue;
        }
        // Prefer road lanes to connectors at equal distance (their ends coincide).
        let score = pr.dist + if matches!(lane.kind, LaneKind::Connector { .. }) { 1e-6 } else { 0.0 };
        if best.as_ref().is_none_or(|b| score < b.1) {
            best = Some((LanePos { lane: i, s: pr.s }, score));
        }
    }
    best
}

/// A planned route: `lanes[0]` from `start.s`, whole lanes, then the last lane up to `goal.s`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Route {
    pub lanes: Vec<usize>,
    pub start: LanePos,
    pub goal: LanePos,
    /// Length along the centrelines (m).
    pub length: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("lane {lane} does not exist (the town has {count} lanes)")]
    NoLane { lane: usize, count: usize },
    #[error("no route from lane {from} to lane {to}")]
    NoRoute { from: usize, to: usize },
}

#[derive(PartialEq)]
struct Item(f64, usize);
impl Eq for Item {}
impl Ord for Item {
    fn cmp(&self, o: &Self) -> Ordering {
        // Min-heap on cost, then on lane index.
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Item {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

/// The shortest route from `start` to `goal`.
pub fn route(net: &Network, start: LanePos, goal: LanePos) -> Result<Route, PlanError> {
    let count = net.lanes.len();
    for l in [start.lane, goal.lane] {
        if l >= count {
            return Err(PlanError::NoLane { lane: l, count });
        }
    }
    if start.lane == goal.lane && goal.s >= start.s {
        return Ok(Route { lanes: vec![start.lane], start, goal, length: goal.s - start.s });
    }
    // Dijkstra over lanes; the cost of reaching a lane is the distance to its start.
    let mut dist = vec![f64::INFINITY; count];
    let mut prev = vec![usize::MAX; count];
    let mut heap = BinaryHeap::new();
    let first = net.lanes[start.lane].length - start.s;
    for &n in &net.lanes[start.lane].next {
        if first < dist[n] {
            dist[n] = first;
            prev[n] = start.lane;
            heap.push(Item(first, n));
        }
    }
    while let Some(Item(d, l)) = heap.pop() {
        if d > dist[l] || l == goal.lane {
            continue;
        }
        let nd = d + net.lanes[l].length;
        for &n in &net.lanes[l].next {
            if nd < dist[n] {
                dist[n] = nd;
                prev[n] = l;
                heap.push(Item(nd, n));
            }
        }
    }
    if !dist[goal.lane].is_finite() {
        return Err(PlanError::NoRoute { from: start.lane, to: goal.lane });
    }
    let mut lanes = vec![goal.lane];
    let mut l = goal.lane;
    // The start lane can be the goal lane (goal behind the start): stop at the first
    // return to it, which is the loop's beginning.
    loop {
        l = prev[l];
        lanes.push(l);
        if l == start.lane {
            break;
        }
    }
    lanes.reverse();
    Ok(Route { lanes, start, goal, length: dist[goal.lane] + goal.s })
}

/// The node of a T-junction connector, if `lane` is one.
pub(crate) fn junction_turn(net: &Network, lane: usize) -> Option<Turn> {
    match net.lanes[lane].kind {
        LaneKind::Connector { node, turn, .. } if net.nodes[node].kind == NodeKind::TJunction => Some(turn),
        _ => None,
    }
}

/// Whether `lane` is the connector of a corner (a node of two roads): a bend outside
/// any junction, where the command stays "follow lane".
pub fn is_corner(net: &Network, lane: usize) -> bool {
    matches!(net.lanes[lane].kind, LaneKind::Connector { node, .. } if net.nodes[node].kind == NodeKind::Corner)
}

/// How far ahead (m) a bend counts as approached (`bend_ahead`): the expert slows from
/// cruise to its turn speed over about 26 m (at 1.5 m/s^2), and this covers it.
pub const BEND_ZONE: f64 = 30.0;

/// The distance (m) along the lane graph from a car at `p` heading `yaw` to the next
/// corner (`is_corner`; 0 on it), when it lies within `BEND_ZONE` and no junction comes
/// first. The image is all a learned driver has here: its command is "follow lane",
/// while the expert slows from its plan. `None` off the lane graph, too far, or past a
/// branching lane (a T-junction, where the command names the turn).
pub fn bend_ahead(net: &Network, p: V2, yaw: f64) -> Option<f64> {
    let (at, _) = locate(net, p, yaw)?;
    if is_corner(net, at.lane) {
        return Some(0.0);
    }
    let mut d = net.lanes[at.lane].length - at.s;
    let mut lane = at.lane;
    while d <= BEND_ZONE {
        let [next] = net.lanes[lane].next[..] else { return None };
        if is_corner(net, next) {
            return Some(d.max(0.0));
        }
        if matches!(net.lanes[next].kind, LaneKind::Connector { .. }) {
            return None;
        }
        d += net.lanes[next].length;
        lane = next;
    }
    None
}

/// Follows the car along its route: progress, remaining distance, command, re-planning.
#[derive(Debug, Clone)]
pub struct RouteTracker {
    pub route: Route,
    /// Index in `route.lanes` of the lane the car is on, and its arc length there.
    pub idx: usize,
    pub s: f64,
    /// Times the route was re-planned because the car left it.
    pub replans: u32,
}

impl RouteTracker {
    pub fn new(route: Route) -> RouteTracker {
        let s = route.start.s;
        RouteTracker { route, idx: 0, s, replans: 0 }
    }

    /// Where the car is on the current lane list; `None` when not on the next few lanes.
    fn find_on_route(&self, net: &Network, p: V2, yaw: f64) -> Option<(usize, f64)> {
        let end = (self.idx + 3).min(self.route.lanes.len());
        for i in self.idx..end {
            let lane = &net.lanes[self.route.lanes[i]];
            let pr = project(&lane.pts, p);
            let at_end = pr.s >= lane.length - 1e-6 && i + 1 < end;
            if pr.dist < 2.5 && wrap_angle(pr.dir.angle() - yaw).abs() < std::f64::consts::FRAC_PI_3 && !at_end {
                return Some((i, pr.s));
            }
        }
        None
    }

    /// Moves progress to the car's pose; re-plans to the same goal when the car has left
    /// the route for another lane. A car off every lane keeps its last progress.
    pub fn update(&mut self, net: &Network, p: V2, yaw: f64) {
        if let Some((i, s)) = self.find_on_route(net, p, yaw) {
            // Never move backwards along a lane already passed.
            if i > self.idx || s > self.s {
                self.idx = i;
                self.s = s;
            }
            return;
        }
        if let Some((lp, _)) = locate(net, p, yaw)
            && let Ok(r) = route(net, lp, self.route.goal)
        {
            self.route = r;
            self.idx = 0;
            self.s = lp.s;
            self.replans += 1;
        }
    }

    /// Distance left along the route (m).
    pub fn remaining(&self, net: &Network) -> f64 {
        let r = &self.route;
        if self.idx + 1 == r.lanes.len() {
            return (r.goal.s - self.s).max(0.0);
        }
        let mut d = net.lanes[r.lanes[self.idx]].length - self.s;
        for &l in &r.lanes[self.idx + 1..r.lanes.len() - 1] {
            d += net.lanes[l].length;
        }
        d + r.goal.s
    }

    /// The protocol command at the current progress. `goal_radius`: within it the
    /// command is "reach goal".
    pub fn command(&self, net: &Network, goal_radius: f64) -> Command {
        if self.remaining(net) <= goal_radius {
            return Command::ReachGoal;
        }
        match self.next_junction(net) {
            Some((t, _)) => Command::of_turn(t),
            None => Command::FollowLane,
        }
    }

    /// The manoeuvre of the T-junction the command names (the one the car is in, or the
    /// next one along the route closer than `COMMAND_DISTANCE`) and the distance to its
    /// connector (m, 0 inside it); `None` where the command is "follow lane". The
    /// expert's slowing for a turn starts from this, so it starts with the command the
    /// learner is given.
    pub fn next_junction(&self, net: &Network) -> Option<(Turn, f64)> {
        self.junction_ahead(net).map(|(_, t, d)| (t, d))
    }

    /// `next_junction` with the index in the route's lanes of that junction's connector.
    fn junction_ahead(&self, net: &Network) -> Option<(usize, Turn, f64)> {
        let lanes = &self.route.lanes;
        if let Some(t) = junction_turn(net, lanes[self.idx]) {
            return Some((self.idx, t, 0.0));
        }
        let mut d = net.lanes[lanes[self.idx]].length - self.s;
        for (k, &l) in lanes.iter().enumerate().skip(self.idx + 1) {
            if d > COMMAND_DISTANCE {
                break;
            }
            if let Some(t) = junction_turn(net, l) {
                return Some((k, t, d));
            }
            d += net.lanes[l].length;
        }
        None
    }

    /// At a junction approach (the command is the next T-junction's manoeuvre and the
    /// car has not yet entered it), a tracker for each way through that junction: the
    /// route's lanes up to it, the connector of that manoeuvre, then onwards along the
    /// first successor of each lane for at least `beyond` m, where its goal lies. The
    /// route's own manoeuvre is among them. Empty anywhere else. What the expert would
    /// do under each command (`Expert::branch_labels`) drives these.
    pub fn alternatives(&self, net: &Network, beyond: f64) -> Vec<(Command, RouteTracker)> {
        let lanes = &self.route.lanes;
        // The first T-junction connector ahead within the command distance, not yet entered.
        let Some((k, _, _)) = self.junction_ahead(net).filter(|&(k, _, _)| k > self.idx) else { return vec![] };
        let entry = lanes[k - 1];
        let mut out = vec![];
        for &c in &net.lanes[entry].next {
            let Some(turn) = junction_turn(net, c) else { continue };
            let mut alt: Vec<usize> = lanes[self.idx..k].to_vec();
            alt.push(c);
            let mut ahead = 0.0;
            let mut last = c;
            while ahead < beyond {
                let Some(&n) = net.lanes[last].next.first() else { break };
                alt.push(n);
                ahead += net.lanes[n].length;
                last = n;
            }
            let goal = LanePos { lane: last, s: net.lanes[last].length };
            let start = LanePos { lane: alt[0], s: self.s };
            let length = alt.iter().map(|&l| net.lanes[l].length).sum::<f64>() - self.s;
            let route = Route { lanes: alt, start, goal, length };
            out.push((Command::of_turn(turn), RouteTracker { route, idx: 0, s: self.s, replans: 0 }));
        }
        out
    }

    /// The route ahead of the car as lane slices: (lane, from s, to s), up to `horizon` m.
    pub fn ahead(&self, net: &Network, horizon: f64) -> Vec<(usize, f64, f64)> {
        let r = &self.route;
        let mut out = Vec::new();
        let mut left = horizon;
        for (k, &l) in r.lanes.iter().enumerate().skip(self.idx) {
            let from = if k == self.idx { self.s } else { 0.0 };
            let to = if k + 1 == r.lanes.len() { r.goal.s } else { net.lanes[l].length };
            let take = (to - from).max(0.0).min(left);
            out.push((l, from, from + take));
            left -= take;
            if left <= 0.0 {
                break;
            }
        }
        out
    }
}

/// A seeded random position on a road lane, at least `margin` m from its ends.
pub fn random_lane_pos(net: &Network, rng: &mut Rng, margin: f64) -> LanePos {
    let road_lanes: Vec<usize> = (0..net.lanes.len())
        .filter(|&l| matches!(net.lanes[l].kind, LaneKind::Road { .. }) && net.lanes[l].length > 2.0 * margin)
        .collect();
    let lane = road_lanes[rng.below(road_lanes.len())];
    let s = rng.uniform(margin, net.lanes[lane].length - margin);
    LanePos { lane, s }
}

/// Random route number `index` of a town: start and goal on road lanes with a route at
/// least `min_len` m long. Seeded by the town's seed and `index` alone.
pub fn random_route(town: &Town, index: u64, min_len: f64) -> Route {
    let net = &town.network;
    let mut rng = Rng::new(town.spec.seed ^ 0x726f_7574_6573, index);
    loop {
        let a = random_lane_pos(net, &mut rng, 5.0);
        let b = random_lane_pos(net, &mut rng, 5.0);
        if let Ok(r) = route(net, a, b)
            && r.length >= min_len
        {
            return r;
        }
    }
}

/// How far before a corner (m, along its incoming road lane) a `corner_route` starts:
/// beyond `BEND_ZONE`, so the car is moving before the approach begins and the whole
/// approach is driven.
pub const CORNER_START: (f64, f64) = (40.0, 80.0);

/// Random corner route number `index`: it starts on the road lane into one of the
/// town's corners (`is_corner`), `CORNER_START` m before it (within the lane), and goes
/// through that corner to a random goal at least `min_len` m away. An on-policy round's
/// episode ends at its first collision, and a random route reaches a corner late or
/// never (about half of Town 1's pass one), so few rounds see the learner in a bend. Seeded by the town's seed and `index` alone; `None` when the town has no
/// corner.
pub fn corner_route(town: &Town, index: u64, min_len: f64) -> Option<Route> {
    let net = &town.network;
    let corners: Vec<usize> = (0..net.lanes.len()).filter(|&l| is_corner(net, l)).collect();
    if corners.is_empty() {
        return None;
    }
    let mut rng = Rng::new(town.spec.seed ^ 0x636f_726e_6572, index);
    loop {
        let c = corners[rng.below(corners.len())];
        let from = net.lanes[c].prev[0];
        let len = net.lanes[from].length;
        let s = (len - rng.uniform(CORNER_START.0, CORNER_START.1)).max(5.0_f64.min(len / 2.0));
        let b = random_lane_pos(net, &mut rng, 5.0);
        if let Ok(r) = route(net, LanePos { lane: from, s }, b)
            && r.length >= min_len
            && r.lanes.get(1) == Some(&c)
        {
            return Some(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_corner_route_starts_on_a_corners_approach_and_goes_through_it_in_both_towns() {
        for name in ["town1", "town2"] {
            let town = Town::resolve(name).unwrap();
            let net = &town.network;
            let mut seen = std::collections::BTreeSet::new();
            for i in 0..200 {
                let r = corner_route(&town, i, 100.0).unwrap();
                assert_eq!(corner_route(&town, i, 100.0).as_ref(), Some(&r), "{name} route {i} is not seeded");
                assert!(is_corner(net, r.lanes[1]) && r.length >= 100.0, "{name} route {i}: {r:?}");
                // The distance to the corner, as the expert's bend zone measures it.
                let (p, d) = point_at(&net.lanes[r.start.lane].pts, r.start.s);
                let ahead = net.lanes[r.start.lane].length - r.start.s;
                assert!((CORNER_START.0 - 1e-9..=CORNER_START.1 + 1e-9).contains(&ahead), "{name} route {i}: {ahead} m before");
                assert!(bend_ahead(net, p, d.angle()).is_none_or(|b| (b - ahead).abs() < 0.5));
                seen.insert(r.lanes[1]);
            }
            // Every corner lane (two through each of the four corners) is drawn.
            assert_eq!(seen.len(), 2 * net.corners(), "{name}");
        }
    }

    #[test]
    fn command_codes_round_trip() {
        for c in [Command::ReachGoal, Command::FollowLane, Command::Left, Command::Right, Command::Straight] {
            assert_eq!(Command::from_code(c.code()), Some(c));
        }
        assert_eq!(Command::from_code(1), None);
    }

    #[test]
    fn a_bend_is_approached_on_the_lane_before_a_corner_and_never_before_a_junction() {
        let town = Town::resolve("town1").unwrap();
        let net = &town.network;
        let corners: Vec<usize> = (0..net.lanes.len()).filter(|&l| is_corner(net, l)).collect();
        // Two lanes (one each way) through each of Town 1's four corners.
        assert_eq!(corners.len(), 2 * net.corners());
        for &c in &corners {
            let (mid, dir) = point_at(&net.lanes[c].pts, net.lanes[c].length / 2.0);
            assert_eq!(bend_ahead(net, mid, dir.angle()), Some(0.0));
            // 20 m before the corner on its incoming road lane.
            let from = net.lanes[c].prev[0];
            let len = net.lanes[from].length;
            let (p, d) = point_at(&net.lanes[from].pts, len - 20.0);
            let got = bend_ahead(net, p, d.angle()).expect("20 m before a corner");
            assert!((got - 20.0).abs() < 0.5, "{got}");
            // Heading the other way there, the car is on the other lane, leaving the corner.
            let back = bend_ahead(net, p, d.angle() + std::f64::consts::PI);
            assert!(back.is_none_or(|b| b > 20.0), "{back:?}");
        }
        // Before every T-junction connector: no bend (the command names the turn).
        for (l, lane) in net.lanes.iter().enumerate() {
            if junction_turn(net, l).is_some() {
                let from = lane.prev[0];
                let len = net.lanes[from].length;
                let (p, d) = point_at(&net.lanes[from].pts, len - 5.0);
                assert_eq!(bend_ahead(net, p, d.angle()), None, "lane {from} before junction connector {l}");
            }
        }
    }
}
