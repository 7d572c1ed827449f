//! Per-frame infraction measurements on staged scenes, the expert's bar on seeded
//! routes with full traffic, and episode reproducibility.

mod common;

use mjdrive::actors::TrafficCounts;
use mjdrive::agents::{Agent, AgentError, Observation};
use mjdrive::episode::metrics::{EventCounts, EventKind, kind_events};
use mjdrive::episode::{self, Ending, EpisodeSpec, FrameRecord};
use mjdrive::plan::Command;
use mjdrive::sensors::rig::Rig;
use mjdrive::town::Town;
use mjdrive::town::geom::v2;
use mjdrive::world::{Control, Pose2, Weather, World};
use std::sync::Arc;

fn track(capacity: TrafficCounts) -> World {
    let t = Town::from_toml(&common::track_town(), "track", "track.toml").unwrap();
    World::with_traffic(Arc::new(t), Weather::by_id(1).unwrap(), vec![], capacity).unwrap()
}

/// Drives straight, holding `kmh`, until the car has stopped against something or
/// `frames` have passed; returns the log as frame records.
fn drive_into(w: &mut World, kmh: f64, frames: usize) -> Vec<FrameRecord> {
    let mut log = vec![];
    for i in 0..frames {
        let m = w.measurements();
        log.push(FrameRecord::new(&m, Command::FollowLane, 0.0, 0.0));
        let hit = m.collision.vehicles + m.collision.pedestrians + m.collision.other > 0.0;
        if hit && i > 0 && log.len() > 40 && m.forward_speed.abs() < 0.2 {
            break;
        }
        let err = kmh / 3.6 - m.forward_speed;
        let c = if hit {
            Control { steer: 0.0, throttle: 0.0, brake: 1.0 }
        } else {
            Control { steer: 0.0, throttle: (0.5 * err + 0.15).clamp(0.0, 1.0) as f32, brake: 0.0 }
        };
        w.step(c).unwrap();
    }
    log
}

fn speed_at_first_contact(log: &[FrameRecord]) -> f64 {
    let i =
        log.iter().position(|f| f.collision_vehicles + f.collision_pedestrians + f.collision_other > 0.0).expect("a collision happened");
    log[i - 1].speed * 3.6
}

#[test]
fn a_car_parked_across_the_centre_line_is_half_on_the_opposite_lane() {
    let mut w = track(TrafficCounts::NONE);
    w.reset(Pose2 { x: 400.0, y: 0.0, yaw: 0.0 });
    let f = w.measurements().fractions;
    assert!((f.opposite_lane - 0.5).abs() < 1e-9 && f.off_road == 0.0, "{f:?}");
    // Right side of the road, in its own lane: nothing.
    w.reset(Pose2 { x: 400.0, y: -1.75, yaw: 0.0 });
    let f = w.measurements().fractions;
    assert!(f.opposite_lane == 0.0 && f.off_road == 0.0, "{f:?}");
    // On the sidewalk (3.5 to 6.5 m right of the centre line): all off-road.
    w.reset(Pose2 { x: 400.0, y: -5.0, yaw: 0.0 });
    let f = w.measurements().fractions;
    assert!((f.off_road - 1.0).abs() < 1e-9 && (f.sidewalk - 1.0).abs() < 1e-9, "{f:?}");
}

#[test]
fn hitting_a_pedestrian_at_20_kmh_is_one_pedestrian_collision() {
    let mut w = track(TrafficCounts { vehicles: 0, pedestrians: 1 });
    w.reset_episode(Pose2 { x: 100.0, y: -1.75, yaw: 0.0 }, 0, TrafficCounts::NONE);
    assert!(w.actors.stage_standing_walker(v2(150.0, -1.75), 1.57));
    w.sync_actors();
    let log = drive_into(&mut w, 20.0, 300);
    let v = speed_at_first_contact(&log);
    assert!((17.0..23.0).contains(&v), "hit at {v:.1} km/h");
    let e = EventCounts::of(&log);
    assert_eq!((e.collision_pedestrians, e.collision_vehicles, e.collision_other), (1, 0, 0), "{e:?}");
    let last = log.last().unwrap();
    assert!(last.collision_pedestrians > 300.0, "impulse {}", last.collision_pedestrians);
    assert!(w.actors.walkers[0].hit);
}

#[test]
fn running_into_a_parked_car_is_one_vehicle_collision() {
    let mut w = track(TrafficCounts { vehicles: 1, pedestrians: 0 });
    w.reset_episode(Pose2 { x: 100.0, y: -1.75, yaw: 0.0 }, 0, TrafficCounts::NONE);
    let net = w.town.network.clone();
    let (lp, _) = mjdrive::plan::locate(&net, v2(160.0, -1.75), 0.0).unwrap();
    assert!(w.actors.stage_parked_car(&net, lp.lane, lp.s));
    w.sync_actors();
    let log = drive_into(&mut w, 25.0, 300);
    assert!(speed_at_first_contact(&log) > 20.0);
    let e = EventCounts::of(&log);
    assert_eq!((e.collision_vehicles, e.collision_pedestrians, e.collision_other), (1, 0, 0), "{e:?}");
    assert!(log.last().unwrap().collision_vehicles > 400.0);
}

#[test]
fn driving_into_a_building_is_a_collision_with_other_and_a_sidewalk_event() {
    let mut w = track(TrafficCounts::NONE);
    // A building south of the southern road, and the car north of it, facing it.
    let b = w
        .town
        .props
        .buildings
        .iter()
        .find(|b| b.centre.y < -8.0 && b.centre.y > -30.0 && b.centre.x > 200.0 && b.centre.x < 1400.0)
        .expect("a building by the south road")
        .clone();
    // From the far lane, so the car has a run-up to the kerb.
    w.reset(Pose2 { x: b.centre.x, y: 1.75, yaw: -std::f64::consts::FRAC_PI_2 });
    let log = drive_into(&mut w, 20.0, 300);
    let e = EventCounts::of(&log);
    assert_eq!((e.collision_other, e.collision_vehicles, e.collision_pedestrians), (1, 0, 0), "{e:?}");
    assert_eq!(e.sidewalk, 1, "{e:?}");
    assert!(!kind_events(&log, EventKind::CollisionOther).is_empty());
}

/// The track with a parked car standing in the eastbound lane at x = 300 (the towns
/// park theirs off the lanes; a staged one in a lane shows who treats it as an obstacle).
fn track_with_a_car_parked_at_300(capacity: TrafficCounts) -> World {
    let mut t = Town::from_toml(&common::track_town(), "track", "track.toml").unwrap();
    t.props.parked.push(mjdrive::town::props::ParkedCar { pos: v2(300.0, -1.75), yaw: 0.0, paint: 1 });
    World::with_traffic(Arc::new(t), Weather::by_id(1).unwrap(), vec![], capacity).unwrap()
}

#[test]
fn the_expert_and_the_npcs_stop_behind_a_parked_car() {
    let mut w = track_with_a_car_parked_at_300(TrafficCounts { vehicles: 1, pedestrians: 0 });
    let net = w.town.network.clone();
    let at = |x: f64| mjdrive::plan::locate(&net, v2(x, -1.75), 0.0).unwrap().0;
    let mut spec = EpisodeSpec::new(at(150.0), at(450.0), TrafficCounts::NONE, 0);
    spec.time_budget = Some(40.0);
    let res = episode::run(&mut w, &mut mjdrive::agents::expert::Expert::new(), &spec, None, &Rig::none(), None).unwrap();
    assert_eq!(res.ending, Ending::Timeout);
    let e = EventCounts::of(&res.log);
    assert_eq!((e.collision_vehicles, e.collision_pedestrians, e.collision_other), (0, 0, 0), "{e:?}");
    let last = res.log.last().unwrap();
    // Its front bumper (2.4 m ahead of its centre) a few metres short of the car's rear.
    let gap = (300.0 - 2.2) - (last.x + 2.4);
    assert!((1.0..8.0).contains(&gap) && last.speed.abs() < 0.1, "stopped {gap:.1} m short at {:.2} m/s", last.speed);

    // An NPC in the same lane, the ego far away: it too waits behind the parked car.
    w.reset_episode(mjdrive::world::Pose2 { x: 1000.0, y: 1.75, yaw: std::f64::consts::PI }, 0, TrafficCounts::NONE);
    let lp = at(200.0);
    w.actors.npcs.push(mjdrive::actors::Npc::new(&net, lp.lane, lp.s, 0, 0));
    w.sync_actors();
    for _ in 0..300 {
        w.step(Control { steer: 0.0, throttle: 0.0, brake: 1.0 }).unwrap();
    }
    let npc = w.actors.npcs[0].body;
    let gap = (300.0 - 2.2) - (npc.pos.x + npc.half_len);
    assert!((0.5..8.0).contains(&gap) && npc.speed < 0.1, "NPC {gap:.1} m short at {:.2} m/s", npc.speed);
}

#[test]
fn running_into_a_parked_car_of_the_town_is_a_collision_with_other() {
    let mut w = track_with_a_car_parked_at_300(TrafficCounts::NONE);
    w.reset(mjdrive::world::Pose2 { x: 250.0, y: -1.75, yaw: 0.0 });
    let log = drive_into(&mut w, 20.0, 300);
    let e = EventCounts::of(&log);
    // Scenery, not traffic: the protocol's "other" column.
    assert_eq!((e.collision_other, e.collision_vehicles, e.collision_pedestrians), (1, 0, 0), "{e:?}");
    assert!(log.last().unwrap().x < 300.0 - 2.2 - 2.0);
}

#[test]
fn the_expert_meets_its_bar_on_seeded_routes_with_full_traffic() {
    for (name, routes) in [("town2", 0..8u64), ("town1", 0..5u64)] {
        let t = Arc::new(Town::resolve(name).unwrap());
        let traffic = TrafficCounts { vehicles: if name == "town2" { 15 } else { 20 }, pedestrians: 50 };
        let ids: Vec<u64> = routes.collect();
        let eps = mjdrive::bench::bar::run(
            t.clone(),
            Weather::by_id(1).unwrap(),
            traffic,
            mjdrive::agents::noise::NoiseKind::None,
            &ids,
            2,
            &|_| {},
        )
        .unwrap();
        for e in &eps {
            assert!(
                e.clean(),
                "{name} route {}: {:?}, events {:?}, caused collisions {}",
                e.route,
                e.result.ending,
                e.events,
                e.caused_collisions
            );
            assert_eq!(e.result.placed, traffic);
        }
        // One worker gives the same episodes as two.
        let one = mjdrive::bench::bar::run(
            t,
            Weather::by_id(1).unwrap(),
            traffic,
            mjdrive::agents::noise::NoiseKind::None,
            &ids[..2],
            1,
            &|_| {},
        )
        .unwrap();
        for (a, b) in one.iter().zip(&eps) {
            assert_eq!(a.result.log, b.result.log, "{name} route {}", a.route);
        }
    }
}

#[test]
fn the_experts_labels_do_not_alternate_throttle_and_brake() {
    // The earlier controller braked at 0.3 m/s over its target, also at cruise: on
    // Town 2 routes 0-7 with the dynamic traffic (`bench drive --traffic dynamic`) it
    // switched between throttle and brake 678 times in 4,251 frames (about 160 per
    // 1,000), and an L1 regressor learns the median of such labels. Coasting over the
    // road speed, the same drives switch 82 times in 4,118 frames.
    let t = Arc::new(Town::resolve("town2").unwrap());
    let traffic = TrafficCounts { vehicles: 15, pedestrians: 50 };
    let ids: Vec<u64> = (0..8).collect();
    let eps = mjdrive::bench::bar::run(t, Weather::by_id(1).unwrap(), traffic, mjdrive::agents::noise::NoiseKind::None, &ids, 2, &|_| {})
        .unwrap();
    let (mut frames, mut switches) = (0usize, 0usize);
    for e in &eps {
        let kind: Vec<u8> = e
            .result
            .log
            .iter()
            .map(|r| {
                if r.brake > 0.0 {
                    b'b'
                } else if r.throttle > 0.0 {
                    b't'
                } else {
                    b'0'
                }
            })
            .collect();
        frames += kind.len();
        switches += kind.windows(2).filter(|w| w[0] != w[1] && w[0] != b'0' && w[1] != b'0').count();
    }
    let per_1000 = 1000.0 * switches as f64 / frames as f64;
    assert!(per_1000 < 50.0, "{switches} throttle/brake switches in {frames} frames ({per_1000:.0} per 1,000)");
}

#[test]
fn the_experts_brake_for_a_turn_is_one_level_from_the_commands_onset() {
    // The planned profile coasted inside the band from the command's onset and braked
    // in proportion to the excess from about 24 m: on new-town-weather one-turn, 42% of
    // the turn rows at 8.5-12 m/s had throttle and 46% no brake, the rest braked at
    // 0.1-0.2, and the learner, fitting their median, entered turns at 8 m/s against the
    // expert's 3. Braking at the one deceleration that reaches the turn speed at the
    // junction gives a single level from the onset on.
    use mjdrive::agents::expert::TURN;
    let t = Arc::new(Town::resolve("town2").unwrap());
    let ids: Vec<u64> = (0..12).collect();
    let eps = mjdrive::bench::bar::run(
        t,
        Weather::by_id(1).unwrap(),
        TrafficCounts::NONE,
        mjdrive::agents::noise::NoiseKind::None,
        &ids,
        2,
        &|_| {},
    )
    .unwrap();
    let rows: Vec<(f32, f32)> = eps
        .iter()
        .flat_map(|e| e.result.log.iter())
        .filter(|r| (r.command == 3 || r.command == 4) && r.speed > TURN + 1.0 && r.speed < 12.0)
        .map(|r| (r.throttle, r.brake))
        .collect();
    assert!(rows.len() > 100, "only {} turn-approach rows in 12 routes", rows.len());
    let n = rows.len() as f64;
    let throttle = rows.iter().filter(|r| r.0 > 0.0).count() as f64 / n;
    let mut brake: Vec<f32> = rows.iter().map(|r| r.1).collect();
    brake.sort_by(f32::total_cmp);
    let (p10, p50, p90) = (brake[brake.len() / 10], brake[brake.len() / 2], brake[9 * brake.len() / 10]);
    assert!(throttle < 0.05, "{:.0}% of {} turn-approach rows have throttle", 100.0 * throttle, rows.len());
    let coasting = rows.iter().filter(|r| r.1 == 0.0).count() as f64 / n;
    assert!(coasting < 0.05, "{:.0}% of {} turn-approach rows have no brake", 100.0 * coasting, rows.len());
    assert!(p90 - p10 < 0.2, "turn-approach brake p10 {p10:.2}, median {p50:.2}, p90 {p90:.2} over {} rows", rows.len());
}

#[test]
fn a_car_ahead_in_a_turn_approach_is_braked_for_from_03_over_its_target() {
    // The first version of the turn braking gave a car ahead (a target under the road's
    // own speed but over the turn speed) the coasting band of 1.2 m/s: under collect's
    // longitudinal noise (throttle on while it brakes) the expert then rear-ended the car
    // waiting at the junction on Town 1 routes 9, 48 and 52, clean before and after.
    let t = Arc::new(Town::resolve("town1").unwrap());
    let traffic = TrafficCounts { vehicles: 30, pedestrians: 50 };
    let eps = mjdrive::bench::bar::run(
        t,
        Weather::by_id(1).unwrap(),
        traffic,
        mjdrive::agents::noise::NoiseKind::Longitudinal,
        &[9, 48, 52],
        2,
        &|_| {},
    )
    .unwrap();
    for e in &eps {
        assert!(e.clean(), "route {}: {:?}, events {:?}", e.route, e.result.ending, e.events);
    }
}

/// Returns NaN steering from frame 10 on.
struct Broken(u32);
impl Agent for Broken {
    fn name(&self) -> String {
        "broken".into()
    }
    fn act(&mut self, _obs: &Observation) -> Result<Control, AgentError> {
        self.0 += 1;
        Ok(Control { steer: if self.0 > 10 { f32::NAN } else { 0.0 }, throttle: 0.5, brake: 0.0 })
    }
}

#[test]
fn a_nan_control_fails_the_episode_with_a_reason() {
    let t = Arc::new(Town::resolve("town2").unwrap());
    let mut w = World::new(t.clone(), Weather::by_id(1).unwrap(), vec![]).unwrap();
    let r = mjdrive::plan::random_route(&t, 2, 100.0);
    let spec = EpisodeSpec::new(r.start, r.goal, TrafficCounts::NONE, 2);
    let res = episode::run(&mut w, &mut Broken(0), &spec, None, &Rig::none(), None).unwrap();
    match &res.ending {
        Ending::Failed { reason } => assert!(reason.contains("non-finite") && reason.contains("frame 10"), "{reason}"),
        e => panic!("expected a failure, got {e:?}"),
    }
}

#[test]
fn the_expert_labels_every_way_through_a_junction_on_its_approach_and_only_the_command_elsewhere() {
    use mjdrive::agents::expert::Expert;
    let t = Arc::new(Town::resolve("town2").unwrap());
    let net = &t.network;
    let mut w = World::new(t.clone(), Weather::by_id(1).unwrap(), vec![]).unwrap();
    // East along the south road, then left up the s1 -> m1 street (tests/planner.rs).
    let at = |x: f64, y: f64, yaw: f64| mjdrive::plan::locate(net, v2(x, y), yaw.to_radians()).unwrap().0;
    let spec = EpisodeSpec::new(at(20.0, -1.75, 0.0), at(81.75, 45.0, 90.0), TrafficCounts::NONE, 1);
    let mut expert = Expert::new();
    let mut ep = episode::Episode::reset(&mut w, None, &spec, &Rig::none(), true).unwrap();
    let (mut approach, mut inside, mut follow) = (0, 0, 0);
    let mut last_approach = None;
    while ep.done().is_none() {
        let obs = ep.obs();
        let labels = expert.branch_labels(&obs).unwrap();
        let defined: Vec<usize> = (0..4).filter(|&b| labels[b].is_some()).collect();
        let on_connector = matches!(
            net.lanes[obs.privileged.as_ref().unwrap().route.route.lanes[obs.privileged.as_ref().unwrap().route.idx]].kind,
            mjdrive::town::network::LaneKind::Connector { .. }
        );
        match obs.command {
            Command::Left if !on_connector => {
                // The approach: the left turn and straight on, each on its own path.
                assert_eq!(defined, vec![1, 3], "frame {}", obs.measurements.frame);
                approach += 1;
                last_approach = Some(labels);
            }
            Command::Left => {
                assert_eq!(defined, vec![1], "inside the junction only its own way");
                inside += 1;
            }
            Command::FollowLane => {
                assert_eq!(defined, vec![0]);
                follow += 1;
            }
            _ => {}
        }
        let c = expert.act(&obs).unwrap();
        ep.step(c);
    }
    assert!(ep.done() == Some(&Ending::Success));
    assert!(approach > 20 && inside > 5 && follow > 10, "{approach} {inside} {follow}");
    // At the junction's edge the left turn steers left of straight on, and slows for it.
    let l = last_approach.unwrap();
    let (left, straight) = (l[1].unwrap(), l[3].unwrap());
    assert!(left.steer < straight.steer - 0.05, "left {left:?} straight {straight:?}");
}
