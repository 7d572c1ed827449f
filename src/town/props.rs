//! What stands around the road network: buildings, vegetation, traffic lights, and the
//! street furniture (lamps, bins, hydrants, boundary walls, parked cars). Placement is
//! procedural but seeded by the town file, so a town is the same every time.
//!
//! Furniture on the sidewalk keeps to its two edge bands (lamps and hydrants within
//! 0.4 m of the kerb, bins within 0.4 m of the far edge), which walkers, who wander at
//! most 0.8 m off the sidewalk's centreline, never enter; it stays clear of junction
//! zones, traffic lights and mid-block crossings. Parked cars stand on a
//! paved strip behind the sidewalk, never in a lane: the roads have two lanes and no
//! parking lane, and a car at the kerb would block one.

use super::geom::{ConvexPoly, V2};
use super::network::{Network, NodeKind, PieceKind};
use super::spec::{Side, TownSpec};
use crate::rng::Rng;

#[derive(Debug, Clone)]
pub struct Building {
    pub centre: V2,
    /// Unit direction along the street.
    pub dir: V2,
    pub half_len: f64,
    pub half_depth: f64,
    pub height: f64,
    pub facade: usize,
    pub poly: ConvexPoly,
}

#[derive(Debug, Clone)]
pub struct Tree {
    pub pos: V2,
    pub height: f64,
    /// A low bush rather than a tree.
    pub bush: bool,
}

/// One traffic light: a pole on the kerb at the right of an approach to a T-junction.
#[derive(Debug, Clone)]
pub struct TrafficLight {
    pub junction: usize,
    /// The approach road it controls.
    pub road: usize,
    pub pos: V2,
    /// Unit direction its lamps face (towards the approaching cars).
    pub facing: V2,
}

/// A street lamp: a pole at the kerb with an arm reaching over the road.
#[derive(Debug, Clone)]
pub struct Lamp {
    pub pos: V2,
    /// Unit direction of the arm (towards the road centre).
    pub arm: V2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KerbKind {
    Bin,
    Hydrant,
}

#[derive(Debug, Clone)]
pub struct KerbItem {
    pub pos: V2,
    /// Unit direction along the street.
    pub dir: V2,
    pub kind: KerbKind,
}

/// A wall, fence or hedge across a gap between buildings, at their front line.
#[derive(Debug, Clone)]
pub struct Boundary {
    pub poly: ConvexPoly,
    pub centre: V2,
    pub dir: V2,
    pub half_len: f64,
}

/// A parked car: static, solid, and an obstacle to every driver (see `actors`).
#[derive(Debug, Clone)]
pub struct ParkedCar {
    pub pos: V2,
    pub yaw: f64,
    /// Index into the paint colours the actors also use.
    pub paint: usize,
}

#[derive(Debug, Clone, Default)]
pub struct Props {
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub lights: Vec<TrafficLight>,
    pub lamps: Vec<Lamp>,
    pub kerb_items: Vec<KerbItem>,
    pub boundaries: Vec<Boundary>,
    pub parked: Vec<ParkedCar>,
    /// The paved strips the parked cars stand on.
    pub parking_strips: Vec<ConvexPoly>,
}

/// Lateral offsets from the kerb line into the sidewalk (m) of lamp poles (0.08 m
/// radius) and hydrants (0.13 m); bins (0.2 m half-width) stand this far from the
/// sidewalk's far edge.
const LAMP_IN: f64 = 0.3;
const HYDRANT_IN: f64 = 0.25;
pub const HYDRANT_R: f64 = 0.13;
const BIN_OUT: f64 = 0.2;
pub const BIN_HALF: [f64; 2] = [0.28, 0.2];
/// Depth of a parking strip behind the sidewalk (m), and a parked car's lateral offset
/// into it, its length and the gaps between bays.
pub const PARKING_DEPTH: f64 = 3.0;
const PARKED_IN: f64 = 1.3;
const BAY: f64 = 6.0;
/// Sidewalk furniture keeps this far from the ends of a road's straight part and from
/// its mid-block crossing (m).
const END_MARGIN: f64 = 4.0;
const CROSSING_MARGIN: f64 = 3.0;
/// Number of paint colours a parked car draws from (`actors::PAINT`).
pub const PAINTS: usize = 8;

/// Clear distance kept between furniture and the sidewalk or other furniture (m).
const CLEARANCE: f64 = 0.5;

impl Props {
    pub fn place(spec: &TownSpec, net: &Network) -> Props {
        let mut props = Props::default();
        let hw = net.road.road_width / 2.0;
        let sw = net.road.sidewalk_width;
        let st = &spec.style;
        let mut rng = Rng::new(spec.seed, 1);
        // Separate streams: a town's buildings and trees do not move when furniture is
        // added to or removed from its file.
        let mut frng = Rng::new(spec.seed, 2);
        let furniture = spec.furniture.as_ref();
        // Occupancy of the parking strip on `side` (+1 left, -1 right, looking a -> b) of
        // road `ri`, if the town parks cars there.
        let parking_side = |ri: usize, side: f64| -> Option<f64> {
            let (a, b) = (&spec.nodes[net.roads[ri].a].id, &spec.nodes[net.roads[ri].b].id);
            furniture?.parking.iter().find_map(|p| {
                let along = match (&p.from, &p.to) {
                    (f, t) if f == a && t == b => 1.0,
                    (f, t) if f == b && t == a => -1.0,
                    _ => return None,
                };
                let left = if p.side == Side::Left { 1.0 } else { -1.0 };
                (left * along == side).then_some(p.occupancy)
            })
        };

        let clear_of_streets = |poly: &ConvexPoly| {
            let grown = poly.aabb().grow(CLEARANCE);
            net.index.query(grown).into_iter().all(|i| {
                let p = &net.pieces[i];
                !p.bbox.overlaps(&grown) || !p.poly.overlaps(&inflate(poly, CLEARANCE), 1e-6)
            })
        };

        for (ri, road) in net.roads.iter().enumerate() {
            let a = net.nodes[road.a].pos;
            let n = road.dir.left();
            for side in [1.0, -1.0] {
                let mut t = 0.0;
                let parking = parking_side(ri, side);
                let front = hw + sw + st.setback + if parking.is_some() { PARKING_DEPTH } else { 0.0 };
                while t < road.length {
                    let w = rng.range(st.building_width);
                    let depth = rng.range(st.building_depth);
                    let height = rng.range(st.building_height);
                    let facade = rng.below(st.facades.len());
                    let centre = a + road.dir * (t + w / 2.0) + n * (side * (front + depth / 2.0));
                    let poly = ConvexPoly::rect(centre, road.dir, w / 2.0, depth / 2.0);
                    let fits = t + w <= road.length
                        && clear_of_streets(&poly)
                        && !props.buildings.iter().any(|o| o.poly.overlaps(&inflate(&poly, CLEARANCE), 1e-6));
                    if !fits {
                        t += 2.0;
                        continue;
                    }
                    props.buildings.push(Building {
                        centre,
                        dir: road.dir,
                        half_len: w / 2.0,
                        half_depth: depth / 2.0,
                        height,
                        facade,
                        poly,
                    });
                    let gap = rng.uniform(1.0, 6.0);
                    let trees = props.trees.len();
                    if gap > 3.0 && rng.chance(st.vegetation_density) {
                        let pos = a + road.dir * (t + w + gap / 2.0) + n * (side * (front + 1.0));
                        props.try_tree(pos, &mut rng, spec, &clear_of_streets);
                    }
                    if let Some(fu) = furniture
                        && props.trees.len() == trees
                        && frng.chance(fu.boundary_share)
                    {
                        // Across the gap, flush with the facades, overlapping them a little.
                        let half_len = gap / 2.0 + 0.1;
                        let centre = a + road.dir * (t + w + gap / 2.0) + n * (side * (front + 0.15));
                        let poly = ConvexPoly::rect(centre, road.dir, half_len, 0.15);
                        if clear_of_streets(&poly) {
                            props.boundaries.push(Boundary { poly, centre, dir: road.dir, half_len });
                        }
                    }
                    t += w + gap;
                }
            }
        }

        if spec.lights.enabled {
            for (ji, j) in net.junctions.iter().enumerate() {
                let node = &net.nodes[j.node];
                debug_assert_eq!(node.kind, NodeKind::TJunction);
                for &(road, arm) in &node.arms {
                    // Cars approach travelling -arm; their right-hand kerb is (-arm).right().
                    let pos = j.pos + arm * (j.extent + spec.lights.setback) + (-arm).right() * (hw + sw / 2.0);
                    props.lights.push(TrafficLight { junction: ji, road, pos, facing: arm });
                }
            }
        }
        if let Some(fu) = furniture {
            props.place_furniture(net, fu, &mut frng, &parking_side, &clear_of_streets);
        }
        props
    }

    /// Lamps, kerb items and parked cars along every straight sidewalk.
    fn place_furniture(
        &mut self,
        net: &Network,
        fu: &super::spec::FurnitureSpec,
        rng: &mut Rng,
        parking_side: &dyn Fn(usize, f64) -> Option<f64>,
        clear_of_streets: &dyn Fn(&ConvexPoly) -> bool,
    ) {
        let hw = net.road.road_width / 2.0;
        let sw = net.road.sidewalk_width;
        // On the sidewalk and nowhere else: clear of lanes and junction zones.
        let on_sidewalk = |poly: &ConvexPoly| {
            let bb = poly.aabb().grow(0.1);
            net.index.query(bb).into_iter().all(|i| {
                let p = &net.pieces[i];
                matches!(p.kind, PieceKind::Sidewalk) || !p.bbox.overlaps(&bb) || !p.poly.overlaps(poly, 1e-6)
            })
        };
        for (ri, road) in net.roads.iter().enumerate() {
            let len = road.s0.dist(road.s1);
            let n = road.dir.left();
            let mid = len / 2.0;
            let has_crossing = len >= super::network::MIDBLOCK_MIN;
            let free = |t: f64| t >= END_MARGIN && t <= len - END_MARGIN && !(has_crossing && (t - mid).abs() < CROSSING_MARGIN);
            for side in [1.0, -1.0] {
                let at = |t: f64, inward: f64| road.s0 + road.dir * t + n * (side * (hw + inward));
                let mut taken: Vec<V2> = self.lights.iter().map(|l| l.pos).collect();
                let mut t = fu.lamp_spacing * if side > 0.0 { 0.5 } else { 1.0 };
                while t < len {
                    let pos = at(t, LAMP_IN);
                    if free(t) && on_sidewalk(&ConvexPoly::rect(pos, road.dir, 0.12, 0.12)) && taken.iter().all(|q| q.dist(pos) > 2.0) {
                        self.lamps.push(Lamp { pos, arm: n * -side });
                        taken.push(pos);
                    }
                    t += fu.lamp_spacing;
                }
                let items = (len * fu.kerb_items / 100.0).floor() as usize + usize::from(rng.chance((len * fu.kerb_items / 100.0).fract()));
                for _ in 0..items {
                    let t = rng.uniform(0.0, len);
                    let kind = if rng.chance(0.5) { KerbKind::Bin } else { KerbKind::Hydrant };
                    let (pos, [hl, hw]) = match kind {
                        KerbKind::Bin => (at(t, sw - BIN_OUT), BIN_HALF),
                        KerbKind::Hydrant => (at(t, HYDRANT_IN), [HYDRANT_R; 2]),
                    };
                    if free(t) && on_sidewalk(&ConvexPoly::rect(pos, road.dir, hl, hw)) && taken.iter().all(|q| q.dist(pos) > 1.5) {
                        self.kerb_items.push(KerbItem { pos, dir: road.dir, kind });
                        taken.push(pos);
                    }
                }
                let Some(occupancy) = parking_side(ri, side) else { continue };
                let mut bays: Vec<ConvexPoly> = vec![];
                let mut t = END_MARGIN;
                while t + BAY <= len - END_MARGIN {
                    let pos = at(t + BAY / 2.0, sw + PARKED_IN);
                    let foot = ConvexPoly::rect(pos, road.dir, BAY / 2.0, PARKING_DEPTH / 2.0 - 0.1);
                    let fits = clear_of_streets(&ConvexPoly::rect(pos, road.dir, 2.3, 1.0))
                        && !self.trees.iter().any(|tr| foot.contains(tr.pos))
                        && !self.boundaries.iter().any(|b| b.poly.overlaps(&foot, 1e-6));
                    if fits {
                        bays.push(ConvexPoly::rect(at(t + BAY / 2.0, sw + PARKING_DEPTH / 2.0), road.dir, BAY / 2.0, PARKING_DEPTH / 2.0));
                        if rng.chance(occupancy) {
                            let yaw = if rng.chance(0.8) { (road.dir * -side).angle() } else { (road.dir * side).angle() };
                            self.parked.push(ParkedCar { pos, yaw, paint: rng.below(PAINTS) });
                        }
                    }
                    t += BAY;
                }
                self.parking_strips.extend(bays);
            }
        }
    }

    fn try_tree(&mut self, pos: V2, rng: &mut Rng, spec: &TownSpec, clear: &dyn Fn(&ConvexPoly) -> bool) {
        let v = &spec.style.vegetation;
        let bush = rng.chance(v.bush_share);
        let height = if bush { rng.uniform(0.8, 1.6) } else { rng.range(v.height) };
        let r = if bush { 1.0 } else { 0.8 };
        let foot = ConvexPoly::rect(pos, V2::from_angle(0.0), r, r);
        if clear(&foot) && !self.buildings.iter().any(|o| o.poly.overlaps(&foot, 1e-6)) {
            self.trees.push(Tree { pos, height, bush });
        }
    }
}

/// A polygon grown by `m` in every direction (for convex polygons, moving each vertex
/// away from the centroid is enough for a clearance test).
fn inflate(p: &ConvexPoly, m: f64) -> ConvexPoly {
    let c = p.centroid();
    ConvexPoly::new(p.pts.iter().map(|q| *q + (*q - c).norm() * (m * std::f64::consts::SQRT_2)).collect())
}
