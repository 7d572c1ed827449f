//! Map queries used by the infraction metrics and the expert: the kind of area under a
//! point, and how much of a car's footprint lies on the opposite lane or off the road.

use super::geom::{Aabb, ConvexPoly, V2};
use super::network::{Network, PieceKind};

/// What lies under a point, for a car heading a given way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Area {
    /// The half of the road whose traffic goes the way the car heads.
    OwnLane,
    /// The half of the road with oncoming traffic (more than 90 degrees off the heading).
    OppositeLane,
    /// Road surface inside a T-junction zone, which belongs to no lane.
    Junction(usize),
    Sidewalk,
    /// Neither road nor sidewalk: grass, buildings, beyond the town.
    OffRoad,
}

/// Shares of a footprint's area, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Fractions {
    pub opposite_lane: f64,
    /// Not on road surface (sidewalk or beyond): the protocol's off-road value.
    pub off_road: f64,
    pub sidewalk: f64,
}

/// A car's 2D footprint: centre, heading (rad, counter-clockwise from +x), length, width.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Footprint {
    pub centre: V2,
    pub yaw: f64,
    pub length: f64,
    pub width: f64,
}

impl Footprint {
    pub fn poly(&self) -> ConvexPoly {
        ConvexPoly::rect(self.centre, V2::from_angle(self.yaw), self.length / 2.0, self.width / 2.0)
    }
}

/// More than 90 degrees between a lane's direction and a heading (perpendicular, up to
/// rounding, is not opposite).
fn is_opposite(lane_dir: V2, heading: V2) -> bool {
    lane_dir.dot(heading) < -1e-9
}

impl Network {
    /// The area under point `p` for a car with heading `yaw`.
    pub fn area_at(&self, p: V2, yaw: f64) -> Area {
        let h = V2::from_angle(yaw);
        let b = Aabb { min: p, max: p };
        for i in self.index.query(b) {
            let piece = &self.pieces[i];
            if !piece.bbox.contains(p) || !piece.poly.contains(p) {
                continue;
            }
            return match piece.kind {
                PieceKind::Lane { dir } => {
                    if is_opposite(dir, h) {
                        Area::OppositeLane
                    } else {
                        Area::OwnLane
                    }
                }
                PieceKind::Junction { junction } => Area::Junction(junction),
                PieceKind::Sidewalk => Area::Sidewalk,
            };
        }
        Area::OffRoad
    }

    /// Exact shares of the footprint on the opposite lane, off the road, and on sidewalks.
    pub fn footprint_fractions(&self, fp: &Footprint) -> Fractions {
        let poly = fp.poly();
        let total = poly.area();
        let h = V2::from_angle(fp.yaw);
        let (mut opposite, mut road, mut sidewalk) = (0.0, 0.0, 0.0);
        let bbox = poly.aabb();
        for i in self.index.query(bbox) {
            let piece = &self.pieces[i];
            if !piece.bbox.overlaps(&bbox) {
                continue;
            }
            let a = poly.intersection_area(&piece.poly);
            if a <= 0.0 {
                continue;
            }
            match piece.kind {
                PieceKind::Lane { dir } => {
                    road += a;
                    if is_opposite(dir, h) {
                        opposite += a;
                    }
                }
                PieceKind::Junction { .. } => road += a,
                PieceKind::Sidewalk => sidewalk += a,
            }
        }
        let clamp = |x: f64| (x / total).clamp(0.0, 1.0);
        Fractions { opposite_lane: clamp(opposite), off_road: (1.0 - clamp(road)).clamp(0.0, 1.0), sidewalk: clamp(sidewalk) }
    }
}
