//! Map queries on a hand-made loop town with hand-computed answers.
//! Geometry: lanes 3.5 m, road 7 m (half-width 3.5), sidewalks 3 m. The south road runs
//! along y = 0 from (0, 0) to (200, 0); eastbound traffic keeps right, on y < 0.

mod common;

use mjdrive::rng::Rng;
use mjdrive::town::Town;
use mjdrive::town::geom::{V2, v2};
use mjdrive::town::query::{Area, Footprint};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

fn town() -> Town {
    Town::from_toml(&common::loop_town(), "loop", "loop.toml").unwrap_or_else(|e| panic!("{e}"))
}

fn car(x: f64, y: f64, yaw: f64) -> Footprint {
    Footprint { centre: v2(x, y), yaw, length: 4.0, width: 2.0 }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn point_areas_on_a_straight_road() {
    let n = town().network;
    assert_eq!(n.area_at(v2(50.0, -1.75), 0.0), Area::OwnLane);
    assert_eq!(n.area_at(v2(50.0, -1.75), PI), Area::OppositeLane);
    assert_eq!(n.area_at(v2(50.0, 1.75), 0.0), Area::OppositeLane);
    assert_eq!(n.area_at(v2(50.0, 1.75), PI), Area::OwnLane);
    // Heading 80 degrees off the lane direction still counts as own lane; 100 does not.
    assert_eq!(n.area_at(v2(50.0, -1.75), 80f64.to_radians()), Area::OwnLane);
    assert_eq!(n.area_at(v2(50.0, -1.75), 100f64.to_radians()), Area::OppositeLane);
    assert_eq!(n.area_at(v2(50.0, 5.0), 0.0), Area::Sidewalk);
    assert_eq!(n.area_at(v2(50.0, -5.0), 0.0), Area::Sidewalk);
    assert_eq!(n.area_at(v2(50.0, 10.0), 0.0), Area::OffRoad);
    assert_eq!(n.area_at(v2(50.0, -10.0), 0.0), Area::OffRoad);
}

#[test]
fn point_areas_in_a_junction_and_a_corner() {
    let n = town().network;
    let j = n.junctions.iter().position(|j| j.pos == v2(100.0, 0.0)).unwrap();
    assert_eq!(n.area_at(v2(100.0, 0.0), 0.0), Area::Junction(j));
    assert_eq!(n.area_at(v2(100.0, 8.0), 0.0), Area::Junction(j), "inside the stem mouth");
    // Kerb fillet: the fillet arc is centred at (109.5, 9.5) with radius 6; the point
    // (104.5, 4.5) is 7.07 m from it, outside the disc, so it is road.
    assert_eq!(n.area_at(v2(104.5, 4.5), 0.0), Area::Junction(j));
    // (107, 7) is 3.5 m from the fillet centre: on the fillet's 3 m sidewalk ring.
    assert_eq!(n.area_at(v2(107.0, 7.0), 0.0), Area::Sidewalk);
    // South-east corner (200, 0): arms west and north, curve centred at (188, 12).
    // On the outer (eastbound -> northbound) lane at 45 degrees round the curve, the
    // direction of travel is north-east.
    let c = v2(188.0, 12.0);
    let p = c + V2::from_angle(-FRAC_PI_4) * 13.75;
    assert_eq!(n.area_at(p, FRAC_PI_4), Area::OwnLane);
    assert_eq!(n.area_at(p, FRAC_PI_4 + PI), Area::OppositeLane);
    let q = c + V2::from_angle(-FRAC_PI_4) * 10.25;
    assert_eq!(n.area_at(q, FRAC_PI_4 + PI), Area::OwnLane);
    // The square corner beyond the outer sidewalk is off-road.
    assert_eq!(n.area_at(v2(199.5, -0.5) + v2(5.0, -5.0), 0.0), Area::OffRoad);
}

#[test]
fn footprint_fractions_hand_computed() {
    let n = town().network;
    // Centred on the centre line: half on each direction.
    let f = n.footprint_fractions(&car(50.0, 0.0, 0.0));
    assert!(close(f.opposite_lane, 0.5) && close(f.off_road, 0.0), "{f:?}");
    // In its own lane, and the same place driving the wrong way.
    let f = n.footprint_fractions(&car(50.0, -1.75, 0.0));
    assert!(close(f.opposite_lane, 0.0) && close(f.off_road, 0.0), "{f:?}");
    let f = n.footprint_fractions(&car(50.0, -1.75, PI));
    assert!(close(f.opposite_lane, 1.0), "{f:?}");
    // Straddling the kerb: half road, half sidewalk.
    let f = n.footprint_fractions(&car(50.0, -3.5, 0.0));
    assert!(close(f.off_road, 0.5) && close(f.sidewalk, 0.5) && close(f.opposite_lane, 0.0), "{f:?}");
    // A quarter over the centre line: 0.5 m of the 2 m width.
    let f = n.footprint_fractions(&car(50.0, -0.5, 0.0));
    assert!(close(f.opposite_lane, 0.25), "{f:?}");
    // Crosswise (heading north) in the eastbound lane: y from -3.75 to 0.25, so 0.25 m of
    // 4 m is on the sidewalk and 0.25 m on the westbound half, which is perpendicular to
    // the heading and so not opposite.
    let f = n.footprint_fractions(&car(50.0, -1.75, FRAC_PI_2));
    assert!(close(f.off_road, 0.0625) && close(f.opposite_lane, 0.0), "{f:?}");
    // Far from any road.
    let f = n.footprint_fractions(&car(50.0, 40.0, 0.3));
    assert!(close(f.off_road, 1.0) && close(f.sidewalk, 0.0) && close(f.opposite_lane, 0.0), "{f:?}");
}

#[test]
fn footprint_fractions_stay_in_unit_range_everywhere() {
    let t = town();
    let b = t.network.bounds;
    let mut rng = Rng::new(11, 0);
    for _ in 0..3000 {
        let fp = Footprint {
            centre: v2(rng.uniform(b.min.x, b.max.x), rng.uniform(b.min.y, b.max.y)),
            yaw: rng.uniform(-PI, PI),
            length: rng.uniform(0.5, 6.0),
            width: rng.uniform(0.5, 3.0),
        };
        let f = t.network.footprint_fractions(&fp);
        for v in [f.opposite_lane, f.off_road, f.sidewalk] {
            assert!((0.0..=1.0).contains(&v), "{fp:?} -> {f:?}");
        }
        assert!(f.sidewalk <= f.off_road + 1e-9, "sidewalk is part of off-road: {fp:?} -> {f:?}");
        assert!(f.opposite_lane <= 1.0 - f.off_road + 1e-9, "opposite lane is road: {fp:?} -> {f:?}");
        // The footprint's centre agrees with the point query.
        let at = t.network.area_at(fp.centre, fp.yaw);
        if f.off_road == 1.0 && f.sidewalk == 0.0 {
            assert_eq!(at, Area::OffRoad);
        }
    }
}
