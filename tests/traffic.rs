//! Lights, NPC cars and pedestrians on the real towns and the real MuJoCo model.

mod common;

use mjdrive::actors::{LightState, Lights, TrafficCounts};
use mjdrive::town::Town;
use mjdrive::town::geom::ConvexPoly;
use mjdrive::town::query::Area;
use mjdrive::world::{Control, Weather, World};
use std::sync::Arc;

fn town(name: &str) -> Arc<Town> {
    Arc::new(Town::resolve(name).unwrap())
}

const BRAKE: Control = Control { steer: 0.0, throttle: 0.0, brake: 1.0 };

#[test]
fn light_cycles_follow_the_configured_durations() {
    let t = town("town2");
    let l = Lights::new(&t, 7);
    assert_eq!(l.len(), 3 * t.network.junctions.len());
    assert!((l.period() - 30.0).abs() < 1e-12);
    for k in 0..l.len() {
        let (mut g, mut y, mut r) = (0, 0, 0);
        for i in 0..3000 {
            match l.state(k, i as f64 * 0.01) {
                LightState::Green => g += 1,
                LightState::Yellow => y += 1,
                LightState::Red => r += 1,
            }
        }
        // 10 s green, 3 s yellow, 17 s red in every 30 s (to the 10 ms sample).
        assert!((g - 1000i32).abs() <= 1 && (y - 300i32).abs() <= 1 && (r - 1700i32).abs() <= 2, "light {k}: {g} {y} {r}");
    }
    // At one junction the through road and the stem never may go at the same time, and
    // the two through approaches always show the same.
    for (j, jn) in t.network.junctions.iter().enumerate() {
        let ks: Vec<usize> = (0..l.len()).filter(|&k| t.props.lights[k].junction == j).collect();
        let is_stem = |k: usize| {
            let road = t.props.lights[k].road;
            let arm = t.network.nodes[jn.node].arms.iter().find(|a| a.0 == road).unwrap().1;
            arm.dot(jn.stem) > 0.5
        };
        let (stem, through): (Vec<usize>, Vec<usize>) = ks.iter().partition(|&&k| is_stem(k));
        assert_eq!((stem.len(), through.len()), (1, 2));
        for i in 0..600 {
            let at = i as f64 * 0.05;
            assert_eq!(l.state(through[0], at), l.state(through[1], at));
            assert!(l.state(stem[0], at) == LightState::Red || l.state(through[0], at) == LightState::Red, "junction {j} at {at} s");
        }
    }
    // Seeded offsets: another seed, another phase somewhere.
    let m = Lights::new(&t, 8);
    assert!((0..l.len()).any(|k| l.state(k, 0.0) != m.state(k, 0.0)));
}

/// Both cars' footprints as polygons.
fn overlap(a: &mjdrive::actors::Body2, b: &mjdrive::actors::Body2) -> bool {
    let pa = ConvexPoly::rect(a.pos, a.dir(), a.half_len, a.half_wid);
    let pb = ConvexPoly::rect(b.pos, b.dir(), b.half_len, b.half_wid);
    pa.intersection_area(&pb) > 1e-6
}

#[test]
fn npcs_never_overlap_and_keep_moving_and_walkers_stay_on_sidewalks_for_5_minutes() {
    let t = town("town1");
    let traffic = TrafficCounts { vehicles: 20, pedestrians: 50 };
    let mut w = World::with_traffic(t.clone(), Weather::by_id(1).unwrap(), vec![], traffic).unwrap();
    // The ego car waits, braked, in a corner of the map.
    let p = w.pose(0).unwrap();
    assert_eq!(w.reset_episode(p, 11, traffic), traffic);
    let start: Vec<_> = w.actors.npcs.iter().map(|n| n.body.pos).collect();
    let mut travelled = vec![0.0; start.len()];
    let mut crossing_frames = 0;
    for frame in 0..3000 {
        let before: Vec<_> = w.actors.npcs.iter().map(|n| n.body.pos).collect();
        w.step(BRAKE).unwrap();
        let cars: Vec<_> = w.actors.npcs.iter().map(|n| n.body).collect();
        for (i, c) in cars.iter().enumerate() {
            travelled[i] += c.pos.dist(before[i]);
            for (j, d) in cars.iter().enumerate().skip(i + 1) {
                assert!(!overlap(c, d), "frame {frame}: NPC {i} at {:?} overlaps NPC {j} at {:?}", c.pos, d.pos);
            }
            let a = t.network.area_at(c.pos, c.yaw);
            assert!(matches!(a, Area::OwnLane | Area::Junction(_)), "frame {frame}: NPC {i} at {:?} is on {a:?}", c.pos);
        }
        for (k, wk) in w.actors.walkers.iter().enumerate() {
            if wk.crossing(&w.actors.walk) {
                crossing_frames += 1;
                continue;
            }
            let a = t.network.area_at(wk.body.pos, 0.0);
            assert_eq!(a, Area::Sidewalk, "frame {frame}: walker {k} at {:?} is off the sidewalk", wk.body.pos);
        }
    }
    // Nobody is gridlocked: every car covers at least 300 m in 5 minutes.
    for (i, d) in travelled.iter().enumerate() {
        assert!(*d > 300.0, "NPC {i} only travelled {d:.0} m");
    }
    assert!(crossing_frames > 100, "walkers do cross roads ({crossing_frames} walker-frames)");
    assert_eq!(w.measurements().collision.vehicles, 0.0);
}

#[test]
fn lamps_show_the_light_state_in_the_rendered_image() {
    use mjdrive::sensors::{camera::CameraMount, render::*};
    let t = town("town2");
    let cam = CameraMount::protocol_set()[0].clone();
    let mut w = World::new(t.clone(), Weather::by_id(1).unwrap(), vec![cam.clone()]).unwrap();
    // 12 m before the s1 junction on the south road, eastbound: its light is ahead right.
    let (lp, _) = mjdrive::plan::locate(&t.network, mjdrive::town::geom::v2(58.0, -1.75), 0.0).unwrap();
    w.reset(lp.pose(&t.network));
    let j = t.network.junctions.iter().position(|j| j.pos.x == 80.0 && j.pos.y == 0.0).unwrap();
    let road = t.network.lanes[lp.lane].kind;
    let mjdrive::town::network::LaneKind::Road { road, .. } = road else { panic!("a road lane") };
    let k = w.actors.lights.for_approach(j, road).unwrap();
    let mut r = Renderer::new(&w.model, false).unwrap();
    let mut count = |w: &mut World, want: LightState| {
        for _ in 0..400 {
            if w.light_states()[k] == want {
                break;
            }
            w.step(BRAKE).unwrap();
        }
        assert_eq!(w.light_states()[k], want);
        r.set_geom_colours(&w.lamp_colours());
        let img = r.render(&mut w.data, 0, View::Full { width: 400, height: 300 }, Want::RGBD, &cam).unwrap();
        let px = |f: &dyn Fn(u8, u8, u8) -> bool| img.rgb.chunks_exact(3).filter(|p| f(p[0], p[1], p[2])).count();
        (px(&|r, g, b| r > 200 && g < 90 && b < 90), px(&|r, g, b| g > 200 && r < 120 && b < 150))
    };
    let (red_r, green_r) = count(&mut w, LightState::Red);
    let (red_g, green_g) = count(&mut w, LightState::Green);
    assert!(red_r > 3 && red_r > 3 * red_g.max(1), "red lamp pixels: {red_r} when red, {red_g} when green");
    assert!(green_g > 3 && green_g > 3 * green_r.max(1), "green lamp pixels: {green_g} when green, {green_r} when red");
}

#[test]
fn traffic_is_bitwise_reproducible_and_independent_of_the_previous_episode() {
    let t = town("town2");
    let traffic = TrafficCounts { vehicles: 15, pedestrians: 50 };
    let run = |w: &mut World, seed: u64| {
        let p = w.pose(4).unwrap();
        w.reset_episode(p, seed, traffic);
        let mut log = String::new();
        for _ in 0..300 {
            w.step(Control { steer: 0.0, throttle: 0.3, brake: 0.0 }).unwrap();
            for n in &w.actors.npcs {
                log.push_str(&format!("{:?}{:?}{:?}", n.body.pos, n.body.yaw, n.speed));
            }
            for k in &w.actors.walkers {
                log.push_str(&format!("{:?}", k.body.pos));
            }
            log.push_str(&format!("{:?}\n", w.measurements()));
        }
        log
    };
    let mut a = World::with_traffic(t.clone(), Weather::by_id(1).unwrap(), vec![], traffic).unwrap();
    let first = run(&mut a, 3);
    let other = run(&mut a, 4);
    let again = run(&mut a, 3);
    assert_ne!(first, other, "the seed changes the traffic");
    assert_eq!(first, again, "same seed, same world: identical");
    let mut b = World::with_traffic(t, Weather::by_id(1).unwrap(), vec![], traffic).unwrap();
    assert_eq!(first, run(&mut b, 3), "a fresh world gives the same episode");
}

#[test]
fn sidewalk_furniture_stands_clear_of_the_walkers_paths_and_the_lanes() {
    use mjdrive::actors::walkers::{WALKER_RADIUS, WANDER};
    use mjdrive::town::props::{BIN_HALF, HYDRANT_R, KerbKind};
    for name in ["town1", "town2"] {
        let t = town(name);
        let g = mjdrive::actors::WalkGraph::build(&t.network);
        // Distance from a point to the nearest sidewalk path a walker can wander along.
        let clearance = |p: mjdrive::town::geom::V2| {
            g.edges
                .iter()
                .filter(|e| !e.crossing)
                .map(|e| e.pts.windows(2).map(|s| mjdrive::town::geom::seg_point_dist(s[0], s[1], p)).fold(f64::INFINITY, f64::min))
                .fold(f64::INFINITY, f64::min)
        };
        let reach = WANDER + WALKER_RADIUS;
        let items = t
            .props
            .lamps
            .iter()
            .map(|l| (l.pos, 0.08))
            .chain(t.props.kerb_items.iter().map(|k| (k.pos, if k.kind == KerbKind::Bin { BIN_HALF[1] } else { HYDRANT_R })));
        let mut n = 0;
        for (p, r) in items {
            n += 1;
            assert!(
                clearance(p) >= reach + r - 1e-9,
                "{name}: furniture at ({:.1}, {:.1}) is {:.2} m from a walker path",
                p.x,
                p.y,
                clearance(p)
            );
            assert!(matches!(t.network.area_at(p, 0.0), Area::Sidewalk | Area::OffRoad), "{name}: furniture on the road at {p:?}");
        }
        assert!(n > 50, "{name}: {n} items");
        // Both kinds of kerb item find room (a footprint test too wide once left no hydrants).
        for kind in [KerbKind::Bin, KerbKind::Hydrant] {
            assert!(t.props.kerb_items.iter().filter(|k| k.kind == kind).count() >= 3, "{name}: too few {kind:?}");
        }
    }
}
