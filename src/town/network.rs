//! The road network built from a town file: nodes (corners and T-junctions), road
//! segments, the directed lane graph through them, and the exact area pieces (lanes,
//! junction surfaces, sidewalks) that the map queries and the MJCF emitter share.
//!
//! Frame: MuJoCo's world frame, x east, y north, z up; traffic drives on the right.
//! Every road is axis-aligned and joins two nodes. A node with two perpendicular roads is
//! a corner, rounded with `corner_radius`; a node with three is a T-junction whose kerbs
//! are rounded with `junction_radius`. Each node owns a square "zone" around it (its
//! extent along each arm); road segments are the straight parts between zones.

use super::geom::{Aabb, Arc, ConvexPoly, V2, polyline_length, seg_seg_dist, v2, wrap_angle};
use super::spec::{FieldError, RoadSpec, TownSpec};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeKind {
    Corner,
    TJunction,
}

#[derive(Debug, Clone)]
pub struct Node {
    pub id: String,
    pub pos: V2,
    pub kind: NodeKind,
    /// (road index, unit direction from this node along that road), in file order.
    pub arms: Vec<(usize, V2)>,
    /// Distance from the node to where the straight road segments start.
    pub extent: f64,
    /// Index into `Network::junctions` for T-junctions.
    pub junction: Option<usize>,
}

/// Roads whose straight part is at least this long (m) get a mid-block crossing for
/// walkers (`actors::walkers`); furniture keeps clear of it.
pub const MIDBLOCK_MIN: f64 = 30.0;

#[derive(Debug, Clone)]
pub struct Road {
    pub a: usize,
    pub b: usize,
    /// Unit direction a -> b.
    pub dir: V2,
    /// Node-to-node centreline length (the protocol's "road length").
    pub length: f64,
    /// Ends of the straight segment, between the two node zones.
    pub s0: V2,
    pub s1: V2,
}

#[derive(Debug, Clone)]
pub struct Junction {
    pub node: usize,
    pub pos: V2,
    /// Unit direction of the through road (one of its two arms).
    pub through: V2,
    /// Unit direction of the stem arm.
    pub stem: V2,
    /// Half-size of the junction zone along each arm.
    pub extent: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Turn {
    Straight,
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LaneKind {
    /// The lane of a road segment; `forward` is the a -> b direction.
    Road { road: usize, forward: bool },
    /// A path through a node's zone from one road to another.
    Connector { node: usize, from_road: usize, to_road: usize, turn: Turn },
}

#[derive(Debug, Clone)]
pub struct Lane {
    pub kind: LaneKind,
    /// Centreline, in the direction of travel.
    pub pts: Vec<V2>,
    pub length: f64,
    pub next: Vec<usize>,
    pub prev: Vec<usize>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PieceKind {
    /// Half a road: the lane whose direction of travel is `dir` (unit) here.
    Lane {
        dir: V2,
    },
    /// Road surface of a T-junction zone: no lane direction.
    Junction {
        junction: usize,
    },
    Sidewalk,
}

#[derive(Debug, Clone)]
pub struct Piece {
    pub poly: ConvexPoly,
    pub kind: PieceKind,
    pub bbox: Aabb,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkingKind {
    /// The double continuous line between the two directions.
    Centre,
    /// Edge lines near the kerbs and stop lines at junction entries.
    Edge,
}

#[derive(Debug, Clone)]
pub struct Marking {
    pub poly: ConvexPoly,
    pub kind: MarkingKind,
}

#[derive(Debug, Clone)]
pub struct Network {
    pub road: RoadSpec,
    pub nodes: Vec<Node>,
    pub roads: Vec<Road>,
    pub junctions: Vec<Junction>,
    pub lanes: Vec<Lane>,
    /// Non-overlapping convex pieces: all road surface (lanes, junctions) and sidewalks.
    pub pieces: Vec<Piece>,
    pub markings: Vec<Marking>,
    /// Kerb stones along every road edge (part of the sidewalk area).
    pub curbs: Vec<ConvexPoly>,
    pub bounds: Aabb,
    pub index: PieceIndex,
}

/// Marking geometry (m): line width, gap of the double centre line, edge-line inset.
const LINE_W: f64 = 0.12;
const CENTRE_GAP: f64 = 0.10;
const EDGE_INSET: f64 = 0.25;
const CURB_W: f64 = 0.20;
/// Lane polylines are sampled at most this far apart on curves (m).
const CURVE_STEP: f64 = 1.0;

fn fe(field: impl Into<String>, msg: impl Into<String>) -> FieldError {
    FieldError { field: field.into(), msg: msg.into() }
}

fn quad(a: V2, b: V2, c: V2, d: V2) -> ConvexPoly {
    ConvexPoly::new(vec![a, b, c, d])
}

impl Network {
    pub fn build(spec: &TownSpec) -> Result<Network, FieldError> {
        let r = &spec.road;
        let hw = r.road_width / 2.0;
        let sw = r.sidewalk_width;

        // --- nodes and roads, with the topology checks ---------------------------------
        let mut ids: BTreeMap<&str, usize> = BTreeMap::new();
        for (i, n) in spec.nodes.iter().enumerate() {
            ids.insert(n.id.as_str(), i);
        }
        let mut nodes: Vec<Node> = spec
            .nodes
            .iter()
            .map(|n| Node { id: n.id.clone(), pos: v2(n.x, n.y), kind: NodeKind::Corner, arms: vec![], extent: 0.0, junction: None })
            .collect();
        let mut roads = Vec::new();
        for (i, e) in spec.roads.iter().enumerate() {
            let a = *ids.get(e.from.as_str()).ok_or_else(|| fe(format!("roads[{i}].from"), format!("unknown node '{}'", e.from)))?;
            let b = *ids.get(e.to.as_str()).ok_or_else(|| fe(format!("roads[{i}].to"), format!("unknown node '{}'", e.to)))?;
            if a == b {
                return Err(fe(format!("roads[{i}]"), format!("starts and ends at node '{}'", e.from)));
            }
            let d = nodes[b].pos - nodes[a].pos;
            if d.x.abs() > 1e-9 && d.y.abs() > 1e-9 {
                return Err(fe(
                    format!("roads[{i}]"),
                    format!("'{}' -> '{}' is not axis-aligned; only north-south and east-west roads are supported", e.from, e.to),
                ));
            }
            let dir = d.norm();
            nodes[a].arms.push((i, dir));
            nodes[b].arms.push((i, -dir));
            roads.push(Road { a, b, dir, length: d.len(), s0: nodes[a].pos, s1: nodes[b].pos });
        }

        let mut junctions = Vec::new();
        for (k, n) in nodes.iter_mut().enumerate() {
            let field = format!("nodes[{k}]");
            for (x, &(ri, di)) in n.arms.iter().enumerate() {
                if let Some(&(rj, _)) = n.arms[..x].iter().find(|(_, dj)| dj.dot(di) > 0.99) {
                    return Err(fe(field, format!("roads[{rj}] and roads[{ri}] leave node '{}' in the same direction and overlap", n.id)));
                }
            }
            match n.arms.len() {
                0 => return Err(fe(field, format!("node '{}' is on no road", n.id))),
                1 => return Err(fe(field, format!("node '{}' is a dead end (one road); every node needs 2 or 3 roads", n.id))),
                2 => {
                    if n.arms[0].1.dot(n.arms[1].1).abs() > 1e-6 {
                        return Err(fe(field, format!("node '{}' joins two collinear roads; merge them into one road", n.id)));
                    }
                    n.kind = NodeKind::Corner;
                    n.extent = r.corner_radius;
                }
                3 => {
                    let arms: Vec<V2> = n.arms.iter().map(|a| a.1).collect();
                    // The stem is the arm with no opposite arm.
                    let stem = *arms.iter().find(|a| !arms.iter().any(|b| a.dot(*b) < -0.99)).expect("3 axis-aligned arms form a T");
                    let through = *arms.iter().find(|a| a.dot(stem).abs() < 1e-6).expect("a T has a through road");
                    n.kind = NodeKind::TJunction;
                    n.extent = hw + r.junction_radius;
                    n.junction = Some(junctions.len());
                    junctions.push(Junction { node: k, pos: n.pos, through, stem, extent: n.extent });
                }
                m => {
                    return Err(fe(field, format!("node '{}' joins {m} roads; only corners (2) and T-junctions (3) are supported", n.id)));
                }
            }
        }

        for (i, road) in roads.iter_mut().enumerate() {
            let (ea, eb) = (nodes[road.a].extent, nodes[road.b].extent);
            if road.length < ea + eb - 1e-9 {
                return Err(fe(
                    format!("roads[{i}]"),
                    format!(
                        "'{}' -> '{}' is {:.1} m long but its two ends need {:.1} m (corner_radius / road_width/2 + junction_radius each)",
                        nodes[road.a].id,
                        nodes[road.b].id,
                        road.length,
                        ea + eb
                    ),
                ));
            }
            road.s0 = nodes[road.a].pos + road.dir * ea;
            road.s1 = nodes[road.b].pos - road.dir * eb;
        }

        // Roads that do not share a node must keep their sidewalks apart.
        let min_gap = 2.0 * (hw + sw);
        for i in 0..roads.len() {
            for j in i + 1..roads.len() {
                let (p, q) = (&roads[i], &roads[j]);
                if p.a == q.a || p.a == q.b || p.b == q.a || p.b == q.b {
                    continue;
                }
                let d = seg_seg_dist(nodes[p.a].pos, nodes[p.b].pos, nodes[q.a].pos, nodes[q.b].pos);
                if d < min_gap - 1e-9 {
                    let what = if d < 1e-9 {
                        "cross without a junction node".to_string()
                    } else {
                        format!("overlap: their centrelines are {d:.1} m apart, at least {min_gap:.1} m needed")
                    };
                    return Err(fe(format!("roads[{j}]"), format!("roads[{i}] and roads[{j}] {what}")));
                }
            }
        }

        // Every node reachable from the first.
        let mut seen = vec![false; nodes.len()];
        let mut stack = vec![0usize];
        seen[0] = true;
        while let Some(k) = stack.pop() {
            for &(ri, _) in &nodes[k].arms {
                let o = if roads[ri].a == k { roads[ri].b } else { roads[ri].a };
                if !seen[o] {
                    seen[o] = true;
                    stack.push(o);
                }
            }
        }
        if let Some(k) = seen.iter().position(|s| !s) {
            return Err(fe(
                format!("nodes[{k}]"),
                format!("the road network is disconnected: node '{}' cannot be reached from '{}'", nodes[k].id, nodes[0].id),
            ));
        }

        let mut net = Network {
            road: r.clone(),
            nodes,
            roads,
            junctions,
            lanes: vec![],
            pieces: vec![],
            markings: vec![],
            curbs: vec![],
            bounds: Aabb::of(&[v2(0.0, 0.0)]),
            index: PieceIndex::default(),
        };
        net.build_lanes();
        net.build_pieces();
        let mut b = net.pieces[0].bbox;
        for p in &net.pieces {
            b = b.union(p.bbox);
        }
        net.bounds = b;
        net.index = PieceIndex::new(&net.pieces, b);
        Ok(net)
    }

    fn other_end(&self, road: usize, node: usize) -> usize {
        if self.roads[road].a == node { self.roads[road].b } else { self.roads[road].a }
    }

    /// The lane of `road` that leaves `node`.
    fn lane_leaving(&self, road: usize, node: usize) -> usize {
        2 * road + if self.roads[road].a == node { 0 } else { 1 }
    }

    /// The lane of `road` that arrives at `node`.
    fn lane_arriving(&self, road: usize, node: usize) -> usize {
        2 * road + if self.roads[road].b == node { 0 } else { 1 }
    }

    fn build_lanes(&mut self) {
        let lw = self.road.lane_width;
        // Road lanes first: lane 2r is road r forward (a -> b), 2r + 1 backward.
        for (ri, road) in self.roads.iter().enumerate() {
            let o = road.dir.right() * (lw / 2.0);
            for forward in [true, false] {
                let pts = if forward { vec![road.s0 + o, road.s1 + o] } else { vec![road.s1 - o, road.s0 - o] };
                self.lanes.push(Lane {
                    kind: LaneKind::Road { road: ri, forward },
                    length: polyline_length(&pts),
                    pts,
                    next: vec![],
                    prev: vec![],
                });
            }
        }
        // Connectors: every ordered pair of distinct arms of each node (no U-turns).
        for k in 0..self.nodes.len() {
            let n = self.nodes[k].clone();
            for &(ri, ai) in &n.arms {
                for &(rj, aj) in &n.arms {
                    if ri == rj {
                        continue;
                    }
                    let t_in = -ai;
                    let start = n.pos + ai * n.extent + t_in.right() * (lw / 2.0);
                    let end = n.pos + aj * n.extent + aj.right() * (lw / 2.0);
                    let (pts, turn) = if ai.dot(aj) < -0.5 {
                        (vec![start, end], Turn::Straight)
                    } else {
                        let left = t_in.cross(aj) > 0.0;
                        let radius = (end - start).dot(t_in);
                        let c = start + if left { t_in.left() } else { t_in.right() } * radius;
                        let sweep = if left { std::f64::consts::FRAC_PI_2 } else { -std::f64::consts::FRAC_PI_2 };
                        let arc = Arc { c, a0: (start - c).angle(), sweep };
                        let mut pts = arc.polyline(radius, CURVE_STEP);
                        // Land exactly on the lane ends so the graph joins without gaps.
                        pts[0] = start;
                        *pts.last_mut().expect("an arc has points") = end;
                        (pts, if left { Turn::Left } else { Turn::Right })
                    };
                    let from = self.lane_arriving(ri, k);
                    let to = self.lane_leaving(rj, k);
                    let id = self.lanes.len();
                    self.lanes.push(Lane {
                        kind: LaneKind::Connector { node: k, from_road: ri, to_road: rj, turn },
                        length: polyline_length(&pts),
                        pts,
                        next: vec![to],
                        prev: vec![from],
                    });
                    self.lanes[from].next.push(id);
                    self.lanes[to].prev.push(id);
                }
            }
        }
    }

    fn push(&mut self, poly: ConvexPoly, kind: PieceKind) {
        let bbox = poly.aabb();
        self.pieces.push(Piece { poly, kind, bbox });
    }

    fn mark(&mut self, poly: ConvexPoly, kind: MarkingKind) {
        self.markings.push(Marking { poly, kind });
    }

    fn build_pieces(&mut self) {
        let hw = self.road.road_width / 2.0;
        let sw = self.road.sidewalk_width;
        let centre = [(CENTRE_GAP, CENTRE_GAP + LINE_W), (-CENTRE_GAP - LINE_W, -CENTRE_GAP)];
        let edges = [(hw - EDGE_INSET - LINE_W, hw - EDGE_INSET), (-hw + EDGE_INSET, -hw + EDGE_INSET + LINE_W)];

        // Straight segments: two lane halves, two sidewalks, their markings.
        for ri in 0..self.roads.len() {
            let Road { s0, s1, dir, .. } = self.roads[ri].clone();
            self.push(ConvexPoly::band(s0, s1, -hw, 0.0), PieceKind::Lane { dir });
            self.push(ConvexPoly::band(s0, s1, 0.0, hw), PieceKind::Lane { dir: -dir });
            self.push(ConvexPoly::band(s0, s1, hw, hw + sw), PieceKind::Sidewalk);
            self.push(ConvexPoly::band(s0, s1, -hw - sw, -hw), PieceKind::Sidewalk);
            if s0.dist(s1) > 1e-6 {
                for (o0, o1) in centre {
                    self.mark(ConvexPoly::band(s0, s1, o0, o1), MarkingKind::Centre);
                }
                for (o0, o1) in edges {
                    self.mark(ConvexPoly::band(s0, s1, o0, o1), MarkingKind::Edge);
                }
                self.curbs.push(ConvexPoly::band(s0, s1, hw, hw + CURB_W));
                self.curbs.push(ConvexPoly::band(s0, s1, -hw - CURB_W, -hw));
            }
        }

        for k in 0..self.nodes.len() {
            let n = self.nodes[k].clone();
            match n.kind {
                NodeKind::Corner => self.corner_pieces(&n, &centre, &edges),
                NodeKind::TJunction => self.junction_pieces(&n),
            }
        }
    }

    fn corner_pieces(&mut self, n: &Node, centre: &[(f64, f64); 2], edges: &[(f64, f64); 2]) {
        let hw = self.road.road_width / 2.0;
        let sw = self.road.sidewalk_width;
        let rr = n.extent;
        let (u, v) = (n.arms[0].1, n.arms[1].1);
        let c = n.pos + u * rr + v * rr;
        let a0 = (-v).angle();
        let arc = Arc { c, a0, sweep: wrap_angle((-u).angle() - a0) };
        // Right-hand traffic: the lane nearer the centre of the curve turns clockwise
        // around it, the outer lane counter-clockwise.
        for (poly, radial) in arc.ring(rr - hw, rr) {
            self.push(poly, PieceKind::Lane { dir: radial.right() });
        }
        for (poly, radial) in arc.ring(rr, rr + hw) {
            self.push(poly, PieceKind::Lane { dir: radial.left() });
        }
        for (poly, _) in arc.ring(rr - hw - sw, rr - hw).into_iter().chain(arc.ring(rr + hw, rr + hw + sw)) {
            self.push(poly, PieceKind::Sidewalk);
        }
        for (o0, o1) in centre.iter().chain(edges.iter()) {
            let kind = if centre.contains(&(*o0, *o1)) { MarkingKind::Centre } else { MarkingKind::Edge };
            for (poly, _) in arc.ring(rr + o0, rr + o1) {
                self.mark(poly, kind);
            }
        }
        for (poly, _) in arc.ring(rr - hw - CURB_W, rr - hw).into_iter().chain(arc.ring(rr + hw, rr + hw + CURB_W)) {
            self.curbs.push(poly);
        }
    }

    fn junction_pieces(&mut self, n: &Node) {
        let hw = self.road.road_width / 2.0;
        let sw = self.road.sidewalk_width;
        let rf = self.road.junction_radius;
        let ji = n.junction.expect("T-junction nodes have a junction");
        let Junction { pos: p, through: u, stem: v, extent: e, .. } = self.junctions[ji].clone();
        let kind = PieceKind::Junction { junction: ji };
        // Road surface: the through strip, the stem strip, and the two kerb fillets.
        self.push(ConvexPoly::rect(p, u, e, hw), kind);
        self.push(quad(p - u * hw + v * hw, p + u * hw + v * hw, p + u * hw + v * e, p - u * hw + v * e), kind);
        // Far-side sidewalk runs straight past the junction.
        self.push(quad(p - u * e - v * hw, p + u * e - v * hw, p + u * e - v * (hw + sw), p - u * e - v * (hw + sw)), PieceKind::Sidewalk);
        self.curbs.push(quad(p - u * e - v * hw, p + u * e - v * hw, p + u * e - v * (hw + CURB_W), p - u * e - v * (hw + CURB_W)));
        for sigma in [1.0, -1.0] {
            let us = u * sigma;
            let corner = p + us * hw + v * hw;
            let c = p + us * (hw + rf) + v * (hw + rf);
            let a0 = (-v).angle();
            let arc = Arc { c, a0, sweep: wrap_angle((-us).angle() - a0) };
            // The fillet is star-shaped from the kerb corner: a fan of triangles.
            let pts = arc.points(rf);
            for w in pts.windows(2) {
                self.push(ConvexPoly::new(vec![corner, w[0], w[1]]), kind);
            }
            for (poly, _) in arc.ring(rf - sw, rf) {
                self.push(poly, PieceKind::Sidewalk);
            }
            for (poly, _) in arc.ring(rf - CURB_W, rf) {
                self.curbs.push(poly);
            }
        }
        // Stop lines across each incoming lane at the zone boundary.
        for &(_, arm) in &n.arms {
            let w = (-arm).right();
            let (d0, d1) = (e + 0.3, e + 0.7);
            self.mark(
                quad(p + arm * d0, p + arm * d1, p + arm * d1 + w * (hw - EDGE_INSET), p + arm * d0 + w * (hw - EDGE_INSET)),
                MarkingKind::Edge,
            );
        }
    }

    /// Road length: sum of node-to-node centreline lengths (m).
    pub fn road_length(&self) -> f64 {
        self.roads.iter().map(|r| r.length).sum()
    }

    /// Total length of all lane centrelines, connectors through nodes included (m).
    pub fn lane_length(&self) -> f64 {
        self.lanes.iter().map(|l| l.length).sum()
    }

    pub fn t_junctions(&self) -> usize {
        self.nodes.iter().filter(|n| n.kind == NodeKind::TJunction).count()
    }

    pub fn corners(&self) -> usize {
        self.nodes.iter().filter(|n| n.kind == NodeKind::Corner).count()
    }

    /// Lanes that cannot reach, or cannot be reached from, lane 0 (empty when the lane
    /// graph is strongly connected).
    pub fn unreachable_lanes(&self) -> Vec<usize> {
        let reach = |fwd: bool| {
            let mut seen = vec![false; self.lanes.len()];
            let mut stack = vec![0usize];
            seen[0] = true;
            while let Some(l) = stack.pop() {
                let nbrs = if fwd { &self.lanes[l].next } else { &self.lanes[l].prev };
                for &m in nbrs {
                    if !seen[m] {
                        seen[m] = true;
                        stack.push(m);
                    }
                }
            }
            seen
        };
        let (f, b) = (reach(true), reach(false));
        (0..self.lanes.len()).filter(|&l| !(f[l] && b[l])).collect()
    }

    /// Node across `road` from `node`.
    pub fn neighbour(&self, road: usize, node: usize) -> usize {
        self.other_end(road, node)
    }
}

/// A uniform grid over the town's bounds listing the pieces whose box meets each cell.
#[derive(Debug, Clone, Default)]
pub struct PieceIndex {
    origin: V2,
    cell: f64,
    nx: usize,
    ny: usize,
    cells: Vec<Vec<u32>>,
}

impl PieceIndex {
    const CELL: f64 = 8.0;

    fn new(pieces: &[Piece], bounds: Aabb) -> PieceIndex {
        let cell = Self::CELL;
        let nx = ((bounds.max.x - bounds.min.x) / cell).ceil() as usize + 1;
        let ny = ((bounds.max.y - bounds.min.y) / cell).ceil() as usize + 1;
        let mut idx = PieceIndex { origin: bounds.min, cell, nx, ny, cells: vec![vec![]; nx * ny] };
        for (i, p) in pieces.iter().enumerate() {
            let (x0, y0) = idx.cell_of(p.bbox.min);
            let (x1, y1) = idx.cell_of(p.bbox.max);
            for y in y0..=y1 {
                for x in x0..=x1 {
                    idx.cells[y * nx + x].push(i as u32);
                }
            }
        }
        idx
    }

    fn cell_of(&self, p: V2) -> (usize, usize) {
        let x = ((p.x - self.origin.x) / self.cell).floor().clamp(0.0, (self.nx - 1) as f64) as usize;
        let y = ((p.y - self.origin.y) / self.cell).floor().clamp(0.0, (self.ny - 1) as f64) as usize;
        (x, y)
    }

    /// Indices of pieces whose boxes may meet `b`, ascending and without repeats.
    pub fn query(&self, b: Aabb) -> Vec<usize> {
        if self.cells.is_empty() {
            return vec![];
        }
        let (x0, y0) = self.cell_of(b.min);
        let (x1, y1) = self.cell_of(b.max);
        let mut out: Vec<usize> = Vec::new();
        for y in y0..=y1 {
            for x in x0..=x1 {
                out.extend(self.cells[y * self.nx + x].iter().map(|&i| i as usize));
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }
}
