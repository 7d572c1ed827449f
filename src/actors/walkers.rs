//! Pedestrians: kinematic walkers on a graph of sidewalk centrelines and crossings.
//!
//! The sidewalk centreline runs parallel to the lane beside it, so the graph is made by
//! offsetting lane centrelines to their right: road lanes give the straight sidewalks,
//! corner connectors the curved ones, right-turn connectors the kerb fillets of a
//! T-junction and its far-side straight connector the sidewalk across the stem. The
//! other straight connector runs across the stem's mouth: that edge is a crossing. Roads
//! long enough also get a crossing in the middle. Walkers wait at the kerb until no car
//! is near, then cross without stopping; cars must stop for them.

use super::body::Body2;
use crate::rng::Rng;
use crate::town::geom::{V2, offset_polyline, point_at, polyline_length, project, v2};
use crate::town::network::{LaneKind, MIDBLOCK_MIN, Network, NodeKind, Turn};
use std::collections::BTreeMap;

/// Chance to take a crossing when one leaves the node a walker arrives at.
const CROSS_CHANCE: f64 = 0.35;
/// A walker gives up waiting to cross after this long (s) and walks on.
const MAX_WAIT: f64 = 30.0;
/// Lateral wander within the sidewalk (m either side of its centreline).
pub const WANDER: f64 = 0.8;
pub use super::body::WALKER_RADIUS;

#[derive(Debug, Clone)]
pub struct WalkEdge {
    pub a: usize,
    pub b: usize,
    pub pts: Vec<V2>,
    pub length: f64,
    /// Crosses a carriageway.
    pub crossing: bool,
}

#[derive(Debug, Clone, Default)]
pub struct WalkGraph {
    pub nodes: Vec<V2>,
    pub edges: Vec<WalkEdge>,
    /// Edges at each node.
    pub at: Vec<Vec<usize>>,
}

impl WalkGraph {
    pub fn build(net: &Network) -> WalkGraph {
        let off = -(net.road.road_width / 2.0 - net.road.lane_width / 2.0 + net.road.sidewalk_width / 2.0);
        let mut g = WalkGraph::default();
        let mut keys: BTreeMap<(i64, i64), usize> = BTreeMap::new();
        let mut node = |g: &mut WalkGraph, p: V2| -> usize {
            let k = ((p.x * 20.0).round() as i64, (p.y * 20.0).round() as i64);
            *keys.entry(k).or_insert_with(|| {
                g.nodes.push(p);
                g.at.push(vec![]);
                g.nodes.len() - 1
            })
        };
        let add = |g: &mut WalkGraph, pts: Vec<V2>, crossing: bool, node: &mut dyn FnMut(&mut WalkGraph, V2) -> usize| {
            let a = node(g, pts[0]);
            let b = node(g, *pts.last().expect("edges have points"));
            let e = g.edges.len();
            g.edges.push(WalkEdge { a, b, length: polyline_length(&pts), pts, crossing });
            g.at[a].push(e);
            g.at[b].push(e);
        };
        for lane in &net.lanes {
            let side = offset_polyline(&lane.pts, off);
            match lane.kind {
                LaneKind::Road { road, .. } => {
                    let r = &net.roads[road];
                    if r.s0.dist(r.s1) >= MIDBLOCK_MIN {
                        // Split at the middle; both sides' midpoints face each other.
                        let (m, _) = point_at(&side, polyline_length(&side) / 2.0);
                        add(&mut g, vec![side[0], m], false, &mut node);
                        add(&mut g, vec![m, side[1]], false, &mut node);
                    } else if side[0].dist(side[1]) > 1e-6 {
                        add(&mut g, side, false, &mut node);
                    }
                }
                LaneKind::Connector { node: k, turn, .. } => {
                    let corner = net.nodes[k].kind == NodeKind::Corner;
                    match turn {
                        Turn::Right => add(&mut g, side, false, &mut node),
                        Turn::Left if corner => add(&mut g, side, false, &mut node),
                        Turn::Straight => {
                            // The far side of the through road is sidewalk; the near side
                            // crosses the stem.
                            let j = &net.junctions[net.nodes[k].junction.expect("straight connectors are at T-junctions")];
                            let mid = side[0] + (side[side.len() - 1] - side[0]) * 0.5;
                            let crossing = (mid - j.pos).dot(j.stem) > 0.0;
                            add(&mut g, side, crossing, &mut node);
                        }
                        Turn::Left => {}
                    }
                }
            }
        }
        // Mid-block crossings between the two midpoints of long roads.
        for r in &net.roads {
            if r.s0.dist(r.s1) < MIDBLOCK_MIN {
                continue;
            }
            let m = (r.s0 + r.s1) * 0.5;
            let d = r.dir.left() * (-off + net.road.lane_width / 2.0);
            add(&mut g, vec![m + d, m - d], true, &mut node);
        }
        g
    }
}

#[derive(Debug, Clone)]
pub struct Walker {
    pub edge: usize,
    /// Walking from edge.a to edge.b.
    pub forward: bool,
    /// Arc length from edge.a.
    pub s: f64,
    pub speed: f64,
    /// Current and preferred sideways offset (m, left of edge.a -> edge.b).
    pub lateral: f64,
    pub wander: f64,
    /// Waiting at the kerb for this long (s), with the crossing it waits for.
    pub waiting: Option<(usize, f64)>,
    /// Knocked down by the ego car: stays where it is.
    pub hit: bool,
    /// A walker standing at a fixed place (staged scenes in tests), never moving.
    pub fixed: Option<Body2>,
    pub body: Body2,
    rng: Rng,
}

impl Walker {
    pub fn new(g: &WalkGraph, rng: &mut Rng, seed: u64, index: u64) -> Walker {
        let walkable: Vec<usize> = (0..g.edges.len()).filter(|&e| !g.edges[e].crossing && g.edges[e].length > 1.0).collect();
        let edge = walkable[rng.below(walkable.len())];
        let s = rng.uniform(0.0, g.edges[edge].length);
        let mut own = Rng::new(seed ^ 0x7065_6473, index);
        let wander = own.uniform(-WANDER, WANDER);
        let mut w = Walker {
            edge,
            forward: own.chance(0.5),
            s,
            speed: own.uniform(1.0, 1.5),
            lateral: wander,
            wander,
            waiting: None,
            hit: false,
            fixed: None,
            body: Body2::walker(v2(0.0, 0.0), 0.0, 0.0),
            rng: own,
        };
        w.body = w.pose(g);
        w
    }

    /// A walker that stands at `pos` (on the road or anywhere) and never moves.
    pub fn standing(g: &WalkGraph, pos: V2, yaw: f64) -> Walker {
        let mut w = Walker::new(g, &mut Rng::new(0, 0), 0, 0);
        w.fixed = Some(Body2::walker(pos, yaw, 0.0));
        w.body = w.fixed.expect("just set");
        w
    }

    fn pose(&self, g: &WalkGraph) -> Body2 {
        if let Some(b) = self.fixed {
            return b;
        }
        let e = &g.edges[self.edge];
        let (p, d) = point_at(&e.pts, self.s);
        let pos = p + d.left() * self.lateral;
        let dir = if self.forward { d } else { -d };
        Body2::walker(pos, dir.angle(), if self.waiting.is_some() || self.hit { 0.0 } else { self.speed })
    }

    /// Is a crossing free of cars for long enough to walk over it?
    fn safe_to_cross(g: &WalkGraph, e: usize, cars: &[Body2]) -> bool {
        let pts = &g.edges[e].pts;
        // Clear if every car could still stop comfortably before the crossing, allowing
        // for the time the walk takes.
        let walk = g.edges[e].length / 1.2;
        cars.iter().all(|c| {
            let d = project(pts, c.pos).dist;
            d > 8.0 + c.speed * walk.min(6.0)
        })
    }

    /// Advances by `dt` seconds. `cars`: every vehicle (NPCs and the ego).
    pub fn step(&mut self, g: &WalkGraph, cars: &[Body2], dt: f64) {
        if self.fixed.is_some() {
            return;
        }
        if self.hit {
            self.body.speed = 0.0;
            return;
        }
        if let Some((e, waited)) = self.waiting {
            if Self::safe_to_cross(g, e, cars) {
                self.waiting = None;
                let n = if self.forward { g.edges[self.edge].b } else { g.edges[self.edge].a };
                self.enter(g, e, n);
            } else if waited + dt > MAX_WAIT {
                self.waiting = None;
                let n = if self.forward { g.edges[self.edge].b } else { g.edges[self.edge].a };
                let next = self.choose(g, n, false);
                self.enter(g, next, n);
            } else {
                self.waiting = Some((e, waited + dt));
                self.body = self.pose(g);
                return;
            }
        }
        let mut step = self.speed * dt;
        loop {
            let len = g.edges[self.edge].length;
            let left = if self.forward { len - self.s } else { self.s };
            if step <= left {
                self.s += if self.forward { step } else { -step };
                break;
            }
            step -= left;
            let n = if self.forward { g.edges[self.edge].b } else { g.edges[self.edge].a };
            self.s = if self.forward { len } else { 0.0 };
            let next = self.choose(g, n, true);
            if g.edges[next].crossing && !Self::safe_to_cross(g, next, cars) {
                self.waiting = Some((next, 0.0));
                break;
            }
            self.enter(g, next, n);
        }
        // Drift towards the preferred offset, away from it on crossings.
        let target = if g.edges[self.edge].crossing { 0.0 } else { self.wander };
        let dl = (target - self.lateral).clamp(-0.3 * dt, 0.3 * dt);
        self.lateral += dl;
        self.body = self.pose(g);
    }

    fn choose(&mut self, g: &WalkGraph, n: usize, may_cross: bool) -> usize {
        let came = self.edge;
        let opts: Vec<usize> = g.at[n].iter().copied().filter(|&e| e != came).collect();
        let walk: Vec<usize> = opts.iter().copied().filter(|&e| !g.edges[e].crossing).collect();
        let cross: Vec<usize> = opts.iter().copied().filter(|&e| g.edges[e].crossing).collect();
        if may_cross && !cross.is_empty() && (walk.is_empty() || self.rng.chance(CROSS_CHANCE)) {
            return cross[self.rng.below(cross.len())];
        }
        if walk.is_empty() {
            return came;
        }
        walk[self.rng.below(walk.len())]
    }

    /// Starts along edge `e` from node `n`, keeping the current position (the offset is
    /// re-measured on the new edge so nothing jumps).
    fn enter(&mut self, g: &WalkGraph, e: usize, n: usize) {
        let pos = self.body.pos;
        let edge = &g.edges[e];
        self.edge = e;
        self.forward = edge.a == n;
        self.s = if self.forward { 0.0 } else { edge.length };
        let pr = project(&edge.pts, pos);
        self.lateral = pr.lateral.clamp(-1.2, 1.2);
    }

    /// On a crossing?
    pub fn crossing(&self, g: &WalkGraph) -> bool {
        g.edges[self.edge].crossing && self.waiting.is_none()
    }

    /// While crossing: the part of the crossing still ahead of the walker, from where it
    /// is to the far kerb. Cars treat that whole line as taken, as drivers do.
    pub fn crossing_rest(&self, g: &WalkGraph) -> Option<(V2, V2)> {
        if !self.crossing(g) || self.hit {
            return None;
        }
        let e = &g.edges[self.edge];
        let end = if self.forward { g.nodes[e.b] } else { g.nodes[e.a] };
        Some((self.body.pos, end))
    }
}
