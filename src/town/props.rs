//! Street furniture placed around the road network: buildings, vegetation, traffic lights.
//! Placement is procedural but seeded by the town file, so a town is the same every time.

use super::geom::{ConvexPoly, V2};
use super::network::{Network, NodeKind};
use super::spec::TownSpec;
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

#[derive(Debug, Clone, Default)]
pub struct Props {
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub lights: Vec<TrafficLight>,
}

/// Clear distance kept between furniture and the sidewalk or other furniture (m).
const CLEARANCE: f64 = 0.5;

impl Props {
    pub fn place(spec: &TownSpec, net: &Network) -> Props {
        let mut props = Props::default();
        let hw = net.road.road_width / 2.0;
        let sw = net.road.sidewalk_width;
        let st = &spec.style;
        let mut rng = Rng::new(spec.seed, 1);

        let clear_of_streets = |poly: &ConvexPoly| {
            let grown = poly.aabb().grow(CLEARANCE);
            net.index.query(grown).into_iter().all(|i| {
                let p = &net.pieces[i];
                !p.bbox.overlaps(&grown) || !p.poly.overlaps(&inflate(poly, CLEARANCE), 1e-6)
            })
        };

        for road in &net.roads {
            let a = net.nodes[road.a].pos;
            let n = road.dir.left();
            for side in [1.0, -1.0] {
                let mut t = 0.0;
                let front = hw + sw + st.setback;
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
                    props.buildings.push(Building { centre, dir: road.dir, half_len: w / 2.0, half_depth: depth / 2.0, height, facade, poly });
                    let gap = rng.uniform(1.0, 6.0);
                    if gap > 3.0 && rng.chance(st.vegetation_density) {
                        let pos = a + road.dir * (t + w + gap / 2.0) + n * (side * (front + 1.0));
                        props.try_tree(pos, &mut rng, spec, &clear_of_streets);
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
        props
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
