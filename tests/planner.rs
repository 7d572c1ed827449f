//! Routes and high-level commands on hand-checked routes in both towns.

use mjdrive::plan::{self, Command, LanePos, RouteTracker};
use mjdrive::town::Town;
use mjdrive::town::geom::{V2, point_at, v2};

fn at(town: &Town, x: f64, y: f64, yaw_deg: f64) -> LanePos {
    let (lp, d) = plan::locate(&town.network, v2(x, y), yaw_deg.to_radians()).expect("on a lane");
    assert!(d < 0.01, "({x}, {y}) is {d} m from the lane");
    lp
}

/// Commands met when following the route's centreline in 1 m steps, with repeats merged,
/// and the distance to go when each command began.
fn commands_along(town: &Town, start: LanePos, goal: LanePos) -> Vec<(Command, f64)> {
    let net = &town.network;
    let r = plan::route(net, start, goal).unwrap();
    let mut t = RouteTracker::new(r.clone());
    let mut out: Vec<(Command, f64)> = vec![];
    for (k, &l) in r.lanes.iter().enumerate() {
        let from = if k == 0 { start.s } else { 0.0 };
        let to = if k + 1 == r.lanes.len() { goal.s } else { net.lanes[l].length };
        let mut s = from;
        while s <= to {
            let (p, d): (V2, V2) = point_at(&net.lanes[l].pts, s);
            t.update(net, p, d.angle());
            let c = t.command(net, 2.0);
            if out.last().is_none_or(|x| x.0 != c) {
                out.push((c, t.remaining(net)));
            }
            s += 1.0;
        }
    }
    assert_eq!(t.replans, 0, "following the centreline never leaves the route");
    out
}

fn codes(v: &[(Command, f64)]) -> Vec<u8> {
    v.iter().map(|c| c.0.code()).collect()
}

#[test]
fn town2_left_turn_at_s1_is_command_3_from_33_m_out() {
    let t = Town::resolve("town2").unwrap();
    // East along the south road (y = -1.75), then north up the s1 -> m1 street.
    let start = at(&t, 20.0, -1.75, 0.0);
    let goal = at(&t, 81.75, 45.0, 90.0);
    let r = plan::route(&t.network, start, goal).unwrap();
    // Hand-computed: 50.5 m to the junction zone, a quarter circle of radius 11.25 m,
    // then 45 - 9.5 = 35.5 m up the stem.
    let expect = 50.5 + std::f64::consts::FRAC_PI_2 * 11.25 + 35.5;
    assert!((r.length - expect).abs() < 0.05, "{} vs {expect}", r.length);
    let c = commands_along(&t, start, goal);
    assert_eq!(codes(&c), vec![2, 3, 2, 0], "{c:?}");
    // "Turn left" starts 33 m before the junction zone.
    let before_zone = c[1].1 - (std::f64::consts::FRAC_PI_2 * 11.25 + 35.5);
    assert!((before_zone - 33.0).abs() <= 1.0, "left began {before_zone} m before the junction");
}

#[test]
fn town2_straight_through_s1_is_command_5() {
    let t = Town::resolve("town2").unwrap();
    let start = at(&t, 20.0, -1.75, 0.0);
    let goal = at(&t, 120.0, -1.75, 0.0);
    let r = plan::route(&t.network, start, goal).unwrap();
    assert!((r.length - 100.0).abs() < 1e-9, "{}", r.length);
    assert_eq!(codes(&commands_along(&t, start, goal)), vec![2, 5, 2, 0]);
}

#[test]
fn town2_right_turn_from_the_stem_is_command_4() {
    let t = Town::resolve("town2").unwrap();
    // South down the s1 street (x = 78.25), right (west) onto the south road.
    let start = at(&t, 78.25, 70.0, -90.0);
    let goal = at(&t, 30.0, 1.75, 180.0);
    assert_eq!(codes(&commands_along(&t, start, goal)), vec![2, 4, 2, 0]);
}

#[test]
fn town1_corners_are_follow_lane_not_turns() {
    let t = Town::resolve("town1").unwrap();
    // Around the south-west corner of the outer loop: a 90 degree bend but no junction.
    let sw = &t.network.nodes.iter().find(|n| n.id == "c_sw").unwrap().pos;
    let start = at(&t, sw.x + 40.0, sw.y + 1.75, 180.0);
    let goal = at(&t, sw.x + 1.75, sw.y + 30.0, 90.0);
    assert_eq!(codes(&commands_along(&t, start, goal)), vec![2, 0]);
}

#[test]
fn a_goal_behind_the_start_on_the_same_lane_goes_round_the_block() {
    let t = Town::resolve("town2").unwrap();
    let start = at(&t, 60.0, -1.75, 0.0);
    let goal = at(&t, 40.0, -1.75, 0.0);
    let r = plan::route(&t.network, start, goal).unwrap();
    assert!(r.lanes.len() > 3 && r.lanes[0] == r.lanes[r.lanes.len() - 1]);
    assert!(r.length > 200.0, "{}", r.length);
}

#[test]
fn a_wrong_turn_re_plans_to_the_same_goal() {
    let t = Town::resolve("town2").unwrap();
    let net = &t.network;
    let start = at(&t, 20.0, -1.75, 0.0);
    let goal = at(&t, 120.0, -1.75, 0.0);
    let mut tr = RouteTracker::new(plan::route(net, start, goal).unwrap());
    let before = tr.remaining(net);
    // Drive the left-turn connector at s1 instead of going straight, then up the stem.
    for y in [20.0, 30.0, 40.0] {
        tr.update(net, v2(81.75, y), std::f64::consts::FRAC_PI_2);
    }
    assert!(tr.replans >= 1);
    assert_eq!(tr.route.goal, goal);
    assert!(tr.remaining(net) > before, "a wrong turn makes the route longer");
}

#[test]
fn random_routes_are_seeded_and_long_enough() {
    let t = Town::resolve("town1").unwrap();
    for i in 0..20 {
        let a = plan::random_route(&t, i, 100.0);
        assert_eq!(a, plan::random_route(&t, i, 100.0));
        assert!(a.length >= 100.0);
    }
    assert_ne!(plan::random_route(&t, 0, 100.0), plan::random_route(&t, 1, 100.0));
}
