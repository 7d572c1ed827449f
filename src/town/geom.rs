//! Exact planar geometry for the map: 2D vectors, convex polygons, clipping and areas.
//!
//! Every area of a town (lanes, junctions, sidewalks) is a set of convex pieces that do not
//! overlap, so the area of a footprint on a kind of area is a sum of convex-convex
//! intersections, computed exactly (up to the polygonisation of arcs) with
//! Sutherland-Hodgman clipping. Curves are split into pieces of a few degrees.

use std::ops::{Add, Mul, Neg, Sub};

#[derive(Clone, Copy, Debug, PartialEq, Default, serde::Serialize)]
pub struct V2 {
    pub x: f64,
    pub y: f64,
}

pub const fn v2(x: f64, y: f64) -> V2 {
    V2 { x, y }
}

impl V2 {
    pub fn dot(self, o: V2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// z component of the 3D cross product: > 0 when `o` is counter-clockwise of `self`.
    pub fn cross(self, o: V2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub fn len(self) -> f64 {
        self.dot(self).sqrt()
    }
    pub fn norm(self) -> V2 {
        let l = self.len();
        v2(self.x / l, self.y / l)
    }
    /// Rotated +90 degrees (to the left of a direction of travel).
    pub fn left(self) -> V2 {
        v2(-self.y, self.x)
    }
    /// Rotated -90 degrees (to the right of a direction of travel).
    pub fn right(self) -> V2 {
        v2(self.y, -self.x)
    }
    pub fn from_angle(a: f64) -> V2 {
        v2(a.cos(), a.sin())
    }
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
    pub fn dist(self, o: V2) -> f64 {
        (self - o).len()
    }
}

impl Add for V2 {
    type Output = V2;
    fn add(self, o: V2) -> V2 {
        v2(self.x + o.x, self.y + o.y)
    }
}
impl Sub for V2 {
    type Output = V2;
    fn sub(self, o: V2) -> V2 {
        v2(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f64> for V2 {
    type Output = V2;
    fn mul(self, s: f64) -> V2 {
        v2(self.x * s, self.y * s)
    }
}
impl Neg for V2 {
    type Output = V2;
    fn neg(self) -> V2 {
        v2(-self.x, -self.y)
    }
}

/// Axis-aligned bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: V2,
    pub max: V2,
}

impl Aabb {
    pub fn of(pts: &[V2]) -> Aabb {
        let mut b = Aabb { min: v2(f64::INFINITY, f64::INFINITY), max: v2(f64::NEG_INFINITY, f64::NEG_INFINITY) };
        for p in pts {
            b.min.x = b.min.x.min(p.x);
            b.min.y = b.min.y.min(p.y);
            b.max.x = b.max.x.max(p.x);
            b.max.y = b.max.y.max(p.y);
        }
        b
    }
    pub fn union(self, o: Aabb) -> Aabb {
        Aabb { min: v2(self.min.x.min(o.min.x), self.min.y.min(o.min.y)), max: v2(self.max.x.max(o.max.x), self.max.y.max(o.max.y)) }
    }
    pub fn overlaps(&self, o: &Aabb) -> bool {
        self.min.x <= o.max.x && o.min.x <= self.max.x && self.min.y <= o.max.y && o.min.y <= self.max.y
    }
    pub fn contains(&self, p: V2) -> bool {
        p.x >= self.min.x && p.x <= self.max.x && p.y >= self.min.y && p.y <= self.max.y
    }
    pub fn grow(self, m: f64) -> Aabb {
        Aabb { min: v2(self.min.x - m, self.min.y - m), max: v2(self.max.x + m, self.max.y + m) }
    }
}

/// A convex polygon with counter-clockwise vertices.
#[derive(Clone, Debug, PartialEq)]
pub struct ConvexPoly {
    pub pts: Vec<V2>,
}

/// Signed area by the shoelace formula (> 0 for counter-clockwise).
pub fn signed_area(pts: &[V2]) -> f64 {
    let n = pts.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        s += pts[i].cross(pts[(i + 1) % n]);
    }
    0.5 * s
}

impl ConvexPoly {
    /// Builds a polygon from vertices in either winding; stores them counter-clockwise.
    pub fn new(mut pts: Vec<V2>) -> ConvexPoly {
        if signed_area(&pts) < 0.0 {
            pts.reverse();
        }
        ConvexPoly { pts }
    }

    /// A rectangle centred at `c`, long axis along unit `dir`.
    pub fn rect(c: V2, dir: V2, half_len: f64, half_w: f64) -> ConvexPoly {
        let n = dir.left();
        ConvexPoly::new(vec![
            c - dir * half_len - n * half_w,
            c + dir * half_len - n * half_w,
            c + dir * half_len + n * half_w,
            c - dir * half_len + n * half_w,
        ])
    }

    /// The band between lateral offsets `o0 < o1` (left of `dir` is positive) of the
    /// segment from `a` to `b`.
    pub fn band(a: V2, b: V2, o0: f64, o1: f64) -> ConvexPoly {
        let n = (b - a).norm().left();
        ConvexPoly::new(vec![a + n * o0, b + n * o0, b + n * o1, a + n * o1])
    }

    pub fn area(&self) -> f64 {
        signed_area(&self.pts)
    }

    pub fn aabb(&self) -> Aabb {
        Aabb::of(&self.pts)
    }

    pub fn centroid(&self) -> V2 {
        let n = self.pts.len() as f64;
        self.pts.iter().fold(v2(0.0, 0.0), |s, p| s + *p) * (1.0 / n)
    }

    /// Inside or on the boundary.
    pub fn contains(&self, p: V2) -> bool {
        let n = self.pts.len();
        (0..n).all(|i| {
            let a = self.pts[i];
            let b = self.pts[(i + 1) % n];
            (b - a).cross(p - a) >= -1e-9
        })
    }

    /// Area of the intersection with another convex polygon.
    pub fn intersection_area(&self, other: &ConvexPoly) -> f64 {
        signed_area(&clip(&self.pts, other)).max(0.0)
    }

    /// True when the two polygons share some area (more than `eps` square metres).
    pub fn overlaps(&self, other: &ConvexPoly, eps: f64) -> bool {
        self.aabb().overlaps(&other.aabb()) && self.intersection_area(other) > eps
    }

    /// Distance from a point to the polygon (0 inside).
    pub fn distance(&self, p: V2) -> f64 {
        if self.contains(p) {
            return 0.0;
        }
        let n = self.pts.len();
        (0..n).map(|i| seg_point_dist(self.pts[i], self.pts[(i + 1) % n], p)).fold(f64::INFINITY, f64::min)
    }
}

/// Sutherland-Hodgman: the part of `subject` (any simple polygon) inside convex `clip`.
pub fn clip(subject: &[V2], clip: &ConvexPoly) -> Vec<V2> {
    let mut out: Vec<V2> = subject.to_vec();
    let n = clip.pts.len();
    for i in 0..n {
        if out.is_empty() {
            break;
        }
        let a = clip.pts[i];
        let b = clip.pts[(i + 1) % n];
        let e = b - a;
        let input = std::mem::take(&mut out);
        let m = input.len();
        for j in 0..m {
            let p = input[j];
            let q = input[(j + 1) % m];
            let dp = e.cross(p - a);
            let dq = e.cross(q - a);
            if dp >= 0.0 {
                out.push(p);
            }
            if (dp >= 0.0) != (dq >= 0.0) {
                let t = dp / (dp - dq);
                out.push(p + (q - p) * t);
            }
        }
    }
    out
}

pub fn seg_point_dist(a: V2, b: V2, p: V2) -> f64 {
    let ab = b - a;
    let l2 = ab.dot(ab);
    let t = if l2 == 0.0 { 0.0 } else { ((p - a).dot(ab) / l2).clamp(0.0, 1.0) };
    (a + ab * t).dist(p)
}

/// Minimum distance between segments ab and cd (0 when they cross).
pub fn seg_seg_dist(a: V2, b: V2, c: V2, d: V2) -> f64 {
    let d1 = (b - a).cross(c - a);
    let d2 = (b - a).cross(d - a);
    let d3 = (d - c).cross(a - c);
    let d4 = (d - c).cross(b - c);
    if ((d1 > 0.0 && d2 < 0.0) || (d1 < 0.0 && d2 > 0.0)) && ((d3 > 0.0 && d4 < 0.0) || (d3 < 0.0 && d4 > 0.0)) {
        return 0.0;
    }
    seg_point_dist(a, b, c).min(seg_point_dist(a, b, d)).min(seg_point_dist(c, d, a)).min(seg_point_dist(c, d, b))
}

/// Normalises an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a <= -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    } else if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    }
    a
}

/// An arc around `c` of radius `r` from angle `a0` sweeping `sweep` (signed) radians.
#[derive(Clone, Copy, Debug)]
pub struct Arc {
    pub c: V2,
    pub a0: f64,
    pub sweep: f64,
}

impl Arc {
    /// Number of pieces a curve is split into: one per `MAX_PIECE_ANGLE` at most.
    pub fn pieces(&self) -> usize {
        (self.sweep.abs() / MAX_PIECE_ANGLE).ceil().max(1.0) as usize
    }
    pub fn angle_at(&self, i: usize, n: usize) -> f64 {
        self.a0 + self.sweep * (i as f64 / n as f64)
    }
    pub fn point(&self, r: f64, a: f64) -> V2 {
        self.c + V2::from_angle(a) * r
    }
    /// Quads of the annulus between radii `r0 < r1`, one per piece, with the outward radial
    /// unit vector at the middle of each piece.
    pub fn ring(&self, r0: f64, r1: f64) -> Vec<(ConvexPoly, V2)> {
        let n = self.pieces();
        (0..n)
            .map(|i| {
                let (a, b) = (self.angle_at(i, n), self.angle_at(i + 1, n));
                let poly = ConvexPoly::new(vec![self.point(r0, a), self.point(r1, a), self.point(r1, b), self.point(r0, b)]);
                (poly, V2::from_angle(0.5 * (a + b)))
            })
            .collect()
    }
    /// Points on the arc at radius `r`: the `pieces() + 1` piece boundaries.
    pub fn points(&self, r: f64) -> Vec<V2> {
        let n = self.pieces();
        (0..=n).map(|i| self.point(r, self.angle_at(i, n))).collect()
    }
    /// Points along the arc at radius `r`, spaced at most `step` metres apart.
    pub fn polyline(&self, r: f64, step: f64) -> Vec<V2> {
        let n = ((self.sweep.abs() * r) / step).ceil().max(1.0) as usize;
        (0..=n).map(|i| self.point(r, self.angle_at(i, n))).collect()
    }
}

/// Largest angle of one polygon piece of a curve: 5 degrees, where a chord polygon's
/// area falls short of the true annulus by theta^2 / 6 = 0.13%.
pub const MAX_PIECE_ANGLE: f64 = std::f64::consts::PI / 36.0;

pub fn polyline_length(pts: &[V2]) -> f64 {
    pts.windows(2).map(|w| w[0].dist(w[1])).sum()
}

/// Where a point projects onto a polyline: arc length `s` of the nearest point, its
/// distance, its signed lateral offset (> 0 left of the direction of travel) and the
/// unit direction of the segment there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Projection {
    pub s: f64,
    pub dist: f64,
    pub lateral: f64,
    pub dir: V2,
}

/// The non-degenerate segments of a polyline: (start, unit direction, length).
fn segments(pts: &[V2]) -> impl Iterator<Item = (V2, V2, f64)> + '_ {
    pts.windows(2).filter_map(|w| {
        let ab = w[1] - w[0];
        let l = ab.len();
        (l >= 1e-12).then(|| (w[0], ab * (1.0 / l), l))
    })
}

pub fn project(pts: &[V2], p: V2) -> Projection {
    let mut best = Projection { s: 0.0, dist: f64::INFINITY, lateral: 0.0, dir: v2(1.0, 0.0) };
    let mut s0 = 0.0;
    for (a, d, l) in segments(pts) {
        let t = (p - a).dot(d).clamp(0.0, l);
        let q = a + d * t;
        let dist = q.dist(p);
        if dist < best.dist - 1e-12 {
            best = Projection { s: s0 + t, dist, lateral: d.cross(p - a), dir: d };
        }
        s0 += l;
    }
    best
}

/// The point at arc length `s` (clamped to the polyline) and the unit direction there.
pub fn point_at(pts: &[V2], s: f64) -> (V2, V2) {
    let mut left = s.max(0.0);
    let mut last = (pts[0], v2(1.0, 0.0));
    for (a, d, l) in segments(pts) {
        if left <= l {
            return (a + d * left, d);
        }
        left -= l;
        last = (a + d * l, d);
    }
    last
}

/// The polyline offset sideways by `off` (> 0 to the left), vertex by vertex along the
/// mean normal of the two adjacent segments (exact for arcs and straight lines).
pub fn offset_polyline(pts: &[V2], off: f64) -> Vec<V2> {
    let n = pts.len();
    (0..n)
        .map(|i| {
            let a = if i == 0 { pts[1] - pts[0] } else { pts[i] - pts[i - 1] }.norm();
            let b = if i + 1 == n { pts[n - 1] - pts[n - 2] } else { pts[i + 1] - pts[i] }.norm();
            let m = (a + b).norm().left();
            // Scale so the offset is `off` from both segments at a corner.
            let k = off / m.dot(a.left()).max(0.5);
            pts[i] + m * k
        })
        .collect()
}

/// A 2D pose on the map (x, y in m, yaw in rad, counter-clockwise).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unit_square_area_and_half_overlap() {
        let a = ConvexPoly::rect(v2(0.0, 0.0), v2(1.0, 0.0), 0.5, 0.5);
        assert!((a.area() - 1.0).abs() < 1e-12);
        let b = ConvexPoly::rect(v2(0.5, 0.0), v2(1.0, 0.0), 0.5, 0.5);
        assert!((a.intersection_area(&b) - 0.5).abs() < 1e-12);
        let c = ConvexPoly::rect(v2(3.0, 0.0), v2(1.0, 0.0), 0.5, 0.5);
        assert_eq!(a.intersection_area(&c), 0.0);
    }

    #[test]
    fn rotated_square_in_square() {
        // A square rotated 45 degrees with diagonal 1, inside the unit square: area 0.5.
        let a = ConvexPoly::rect(v2(0.0, 0.0), v2(1.0, 0.0), 0.5, 0.5);
        let h = 0.5 / 2f64.sqrt();
        let d = ConvexPoly::rect(v2(0.0, 0.0), v2(1.0, 1.0).norm(), h, h);
        assert!((a.intersection_area(&d) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn ring_area_approaches_annulus() {
        let arc = Arc { c: v2(0.0, 0.0), a0: 0.0, sweep: std::f64::consts::FRAC_PI_2 };
        let area: f64 = arc.ring(8.5, 15.5).iter().map(|(p, _)| p.area()).sum();
        let exact = std::f64::consts::FRAC_PI_4 * (15.5f64.powi(2) - 8.5f64.powi(2));
        assert!((area - exact).abs() / exact < 1.5e-3, "{area} vs {exact}");
    }

    #[test]
    fn segment_distances() {
        assert_eq!(seg_seg_dist(v2(0.0, 0.0), v2(2.0, 0.0), v2(1.0, -1.0), v2(1.0, 1.0)), 0.0);
        assert!((seg_seg_dist(v2(0.0, 0.0), v2(2.0, 0.0), v2(0.0, 3.0), v2(2.0, 3.0)) - 3.0).abs() < 1e-12);
        assert!((wrap_angle(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn projection_and_point_at_agree_on_an_l_shape() {
        let pts = [v2(0.0, 0.0), v2(10.0, 0.0), v2(10.0, 10.0)];
        let pr = project(&pts, v2(4.0, 1.5));
        assert!((pr.s - 4.0).abs() < 1e-12 && (pr.lateral - 1.5).abs() < 1e-12);
        let pr = project(&pts, v2(11.0, 5.0));
        assert!((pr.s - 15.0).abs() < 1e-12 && (pr.lateral + 1.0).abs() < 1e-12, "{pr:?}");
        let (q, d) = point_at(&pts, 15.0);
        assert!(q.dist(v2(10.0, 5.0)) < 1e-12 && d.dist(v2(0.0, 1.0)) < 1e-12);
        assert_eq!(point_at(&pts, 99.0).0, v2(10.0, 10.0));
        let off = offset_polyline(&pts, -1.0);
        assert!(
            off[0].dist(v2(0.0, -1.0)) < 1e-12 && off[1].dist(v2(11.0, -1.0)) < 1e-12 && off[2].dist(v2(11.0, 10.0)) < 1e-12,
            "{off:?}"
        );
    }
}
