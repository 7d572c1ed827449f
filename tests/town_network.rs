//! The two shipped towns: the figures the protocol asks of them, a connected lane graph,
//! non-overlapping geometry, and a byte-identical MJCF on every build.

use mjdrive::town::Town;
use mjdrive::town::network::{LaneKind, NodeKind, Turn};

fn town(name: &str) -> Town {
    Town::resolve(name).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn town1_has_2_9_km_and_12_t_junctions() {
    let t = town("town1");
    let s = t.stats();
    assert!((s.road_km - 2.9).abs() <= 0.03 * 2.9, "town1 road km {}", s.road_km);
    assert_eq!(s.junctions, 12);
    assert_eq!(s.t_junctions, 12);
    assert!(t.network.nodes.iter().all(|n| matches!(n.kind, NodeKind::Corner | NodeKind::TJunction)));
}

#[test]
fn town2_has_1_3_to_1_4_km_and_8_t_junctions() {
    let s = town("town2").stats();
    assert!((1.3..=1.4).contains(&s.road_km), "town2 road km {}", s.road_km);
    assert_eq!(s.junctions, 8);
    assert_eq!(s.t_junctions, 8);
}

#[test]
fn lane_graph_is_strongly_connected_in_both_towns() {
    for name in ["town1", "town2"] {
        let t = town(name);
        let bad = t.network.unreachable_lanes();
        assert!(bad.is_empty(), "{name}: lanes {bad:?} are not strongly connected");
        // Each T-junction has 6 connectors (no U-turns), each corner 2.
        let n = &t.network;
        let connectors = n.lanes.iter().filter(|l| matches!(l.kind, LaneKind::Connector { .. })).count();
        assert_eq!(connectors, 6 * n.t_junctions() + 2 * n.corners(), "{name}");
        assert_eq!(n.lanes.len(), 2 * n.roads.len() + connectors);
    }
}

#[test]
fn lanes_join_without_gaps() {
    for name in ["town1", "town2"] {
        let n = town(name).network;
        for (i, l) in n.lanes.iter().enumerate() {
            for &j in &l.next {
                let gap = l.pts.last().unwrap().dist(n.lanes[j].pts[0]);
                assert!(gap < 1e-9, "{name}: lane {i} -> {j} leaves a {gap} m gap");
            }
        }
    }
}

#[test]
fn junction_turns_are_classified_in_our_axes() {
    // Town 1's node m1 (150, 110) is a T with the stem to the south (towards s1).
    // Arriving from the west (heading east) and turning into the stem heads south: a right turn.
    let t = town("town1");
    let n = &t.network;
    let node = n.nodes.iter().position(|x| x.id == "m1").unwrap();
    let road_to = |other: &str| {
        let o = n.nodes.iter().position(|x| x.id == other).unwrap();
        n.roads.iter().position(|r| (r.a == node && r.b == o) || (r.b == node && r.a == o)).unwrap()
    };
    let (west, south, east) = (road_to("w1"), road_to("s1"), road_to("m3"));
    let turn = |from: usize, to: usize| {
        n.lanes
            .iter()
            .find_map(|l| match l.kind {
                LaneKind::Connector { node: k, from_road, to_road, turn } if k == node && from_road == from && to_road == to => Some(turn),
                _ => None,
            })
            .unwrap()
    };
    assert_eq!(turn(west, south), Turn::Right);
    assert_eq!(turn(east, south), Turn::Left);
    assert_eq!(turn(west, east), Turn::Straight);
    assert_eq!(turn(south, west), Turn::Left);
    assert_eq!(turn(south, east), Turn::Right);
}

#[test]
fn area_pieces_never_overlap() {
    for name in ["town1", "town2"] {
        let n = town(name).network;
        for i in 0..n.pieces.len() {
            for j in n.index.query(n.pieces[i].bbox) {
                if j <= i {
                    continue;
                }
                let a = n.pieces[i].poly.intersection_area(&n.pieces[j].poly);
                assert!(a < 1e-6, "{name}: pieces {i} and {j} overlap by {a} m2");
            }
        }
    }
}

#[test]
fn buildings_and_trees_stay_off_streets() {
    for name in ["town1", "town2"] {
        let t = town(name);
        let n = &t.network;
        for (k, b) in t.props.buildings.iter().enumerate() {
            for i in n.index.query(b.poly.aabb()) {
                assert!(n.pieces[i].poly.intersection_area(&b.poly) < 1e-9, "{name}: building {k} is on piece {i}");
            }
        }
        for (k, tr) in t.props.trees.iter().enumerate() {
            assert_eq!(n.area_at(tr.pos, 0.0), mjdrive::town::query::Area::OffRoad, "{name}: tree {k}");
        }
        for (k, tl) in t.props.lights.iter().enumerate() {
            assert_eq!(n.area_at(tl.pos, 0.0), mjdrive::town::query::Area::Sidewalk, "{name}: light {k} is not on a sidewalk");
        }
    }
}

#[test]
fn the_same_town_file_gives_a_byte_identical_mjcf() {
    for name in ["town1", "town2"] {
        let (a, _, fa) = town(name).to_mjcf();
        let (b, _, fb) = town(name).to_mjcf();
        assert!(fa == fb, "{name}: the textures are the same every time");
        assert!(a == b, "{name}: MJCF differs between two builds");
    }
    // And the two towns really differ.
    assert_ne!(town("town1").to_mjcf().0, town("town2").to_mjcf().0);
}

#[test]
fn towns_look_different() {
    let (a, b) = (town("town1"), town("town2"));
    let (sa, sb) = (&a.spec.style, &b.spec.style);
    assert_ne!(sa.vegetation.kind, sb.vegetation.kind);
    assert_ne!(sa.centre_line, sb.centre_line);
    assert!(sa.facades.iter().all(|f| sb.facades.iter().all(|g| f.wall != g.wall)));
    assert_ne!(sa.ground, sb.ground);
}
