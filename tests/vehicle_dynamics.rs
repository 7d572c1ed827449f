//! The ego car on the real MuJoCo model: acceleration, top speed, braking distance,
//! steering sign, stability in a town-radius curve, determinism, divergence detection.

mod common;

use mjdrive::town::Town;
use mjdrive::world::{Control, Divergence, Pose2, Weather, World};
use std::sync::Arc;

fn track() -> World {
    let t = Town::from_toml(&common::track_town(), "track", "track.toml").unwrap_or_else(|e| panic!("{e}"));
    let mut w = World::new(Arc::new(t), Weather::by_id(1).unwrap(), vec![]).unwrap();
    // Eastbound on the 1600 m south straight, near its west end.
    w.reset(Pose2 { x: 50.0, y: -1.75, yaw: 0.0 });
    w
}

fn go(w: &mut World, c: Control, steps: usize) {
    for _ in 0..steps {
        w.step(c).unwrap_or_else(|e| panic!("{e}"));
    }
}

const FULL: Control = Control { steer: 0.0, throttle: 1.0, brake: 0.0 };

#[test]
fn reaches_35_kmh_from_rest_in_a_few_seconds() {
    let mut w = track();
    go(&mut w, Control::default(), 10); // settle on the springs
    let mut t = 0.0;
    while w.measurements().forward_speed < 35.0 / 3.6 {
        go(&mut w, FULL, 1);
        t += 0.1;
        assert!(t < 5.0, "35 km/h not reached in 5 s");
    }
    assert!(t > 1.5, "unrealistically quick: {t} s");
}

#[test]
fn top_speed_is_at_least_90_kmh() {
    let mut w = track();
    go(&mut w, FULL, 400);
    let m = w.measurements();
    assert!(m.forward_speed * 3.6 >= 90.0, "{} km/h after 40 s", m.forward_speed * 3.6);
    assert!(m.pos[1].abs() < 4.0, "drifted off the lane: y = {}", m.pos[1]);
}

#[test]
fn stops_from_35_kmh_within_10_m() {
    let mut w = track();
    while w.measurements().forward_speed < 35.0 / 3.6 {
        go(&mut w, FULL, 1);
    }
    let x0 = w.measurements().pos[0];
    let brake = Control { steer: 0.0, throttle: 0.0, brake: 1.0 };
    let mut n = 0;
    while w.measurements().forward_speed > 0.05 {
        go(&mut w, brake, 1);
        n += 1;
        assert!(n < 100, "not stopped after 10 s");
    }
    let d = w.measurements().pos[0] - x0;
    assert!(d > 3.0 && d < 10.0, "stopping distance {d} m");
    // And it stays stopped.
    go(&mut w, brake, 20);
    assert!(w.measurements().forward_speed.abs() < 0.05);
}

#[test]
fn positive_steer_turns_right() {
    for (steer, sign) in [(0.5f32, -1.0), (-0.5, 1.0)] {
        let mut w = track();
        go(&mut w, Control { steer: 0.0, throttle: 0.6, brake: 0.0 }, 30);
        let y0 = w.measurements().yaw;
        go(&mut w, Control { steer, throttle: 0.3, brake: 0.0 }, 15);
        let dyaw = w.measurements().yaw - y0;
        assert!(dyaw * sign > 0.2, "steer {steer}: heading change {dyaw} rad");
    }
}

#[test]
fn stable_at_35_kmh_in_a_12_m_curve() {
    // Hold 35 km/h with a speed controller while steering into a circle about as tight
    // as the towns' corners (centreline radius 12 m): the car may slide wide but must not
    // roll over or shake.
    // Open flat ground in the middle of the track, away from kerbs and buildings.
    let mut w = track();
    w.reset(Pose2 { x: 800.0, y: 70.0, yaw: 0.0 });
    let mut yaws = vec![];
    let mut rolls = vec![];
    for i in 0..300 {
        let m = w.measurements();
        let err = 35.0 / 3.6 - m.forward_speed;
        let steer = if i < 40 { 0.0 } else { -0.4 };
        let c = Control { steer, throttle: (0.5 * err).clamp(0.0, 1.0) as f32, brake: (-0.5 * err).clamp(0.0, 1.0) as f32 };
        w.step(c).unwrap_or_else(|e| panic!("step {i}: {e}"));
        let q = w.measurements().quat;
        // Body up axis z component from the quaternion.
        let up_z = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]);
        rolls.push(up_z);
        yaws.push(w.measurements().yaw);
    }
    let min_up = rolls.iter().cloned().fold(1.0, f64::min);
    assert!(min_up > 0.97, "tilted to up_z = {min_up} (about {} degrees)", min_up.acos().to_degrees());
    // No jitter: once in the curve, the yaw rate changes smoothly step to step.
    let rates: Vec<f64> = yaws.windows(2).map(|p| mjdrive::town::geom::wrap_angle(p[1] - p[0])).collect();
    let jerk = rates[150..].windows(2).map(|r| (r[1] - r[0]).abs()).fold(0.0, f64::max);
    assert!(jerk < 0.02, "yaw rate jumps by {jerk} rad per step");
    assert!(rates[150..].iter().all(|r| *r > 0.0), "left curve keeps turning left: {:?}", &rates[150..]);
    let v = w.measurements().forward_speed * 3.6;
    assert!((v - 35.0).abs() < 3.0, "held {v} km/h");
}

#[test]
fn a_drive_is_bitwise_reproducible() {
    let run = || {
        let mut w = track();
        let mut log = vec![];
        for i in 0..120 {
            let c = Control { steer: ((i as f32) * 0.07).sin() * 0.3, throttle: 0.7, brake: if i % 37 == 0 { 0.5 } else { 0.0 } };
            w.step(c).unwrap();
            log.extend(w.data.qpos().iter().map(|v| v.to_bits()));
        }
        log
    };
    assert!(run() == run(), "two identical drives differ");
}

#[test]
fn a_nan_state_is_reported_as_divergence() {
    let mut w = track();
    go(&mut w, FULL, 5);
    w.data.qvel_mut()[0] = f64::NAN;
    match w.step(FULL) {
        Err(Divergence::NonFinite { .. }) | Err(Divergence::Warning { .. }) => {}
        other => panic!("expected a divergence, got {other:?}"),
    }
}
