//! `bench perf`: throughput figures of the simulator and the cameras on this machine.
//! Speed is measured here, never in tests.

use crate::sensors::camera::CameraMount;
use crate::sensors::render::{Renderer, SensorError, View, Want};
use crate::town::Town;
use crate::world::{Control, Weather, World, WorldError};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Clone, serde::Serialize)]
pub struct PerfReport {
    pub town: String,
    pub machine: String,
    pub steps: usize,
    /// 10 Hz control steps per second, physics only (10 physics steps each).
    pub physics_steps_per_s: f64,
    /// Control steps per second with the centre camera's 200x88 RGB + depth each step.
    pub center_rgbd_200x88_fps: f64,
    /// Frames (all three cameras' 200x88 RGB + depth) per second, physics included.
    pub three_cams_rgbd_200x88_fps: f64,
    /// Control steps per second with the centre camera's 800x600 RGB + depth.
    pub center_rgbd_800x600_fps: f64,
    /// Frames per second with all three cameras' 200x88 RGB, depth and segmentation.
    pub three_cams_all_200x88_fps: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PerfError {
    #[error(transparent)]
    World(#[from] WorldError),
    #[error(transparent)]
    Sensor(#[from] SensorError),
}

/// A gentle weave along the road, so the car moves and the views change.
fn control(i: usize) -> Control {
    Control { steer: 0.05 * ((i as f32) * 0.2).sin(), throttle: 0.4, brake: 0.0 }
}

pub fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string()))
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    format!("{cpu}, {cores} cores available, {}", std::env::consts::ARCH)
}

pub fn run(town: Arc<Town>, steps: usize) -> Result<PerfReport, PerfError> {
    let cams = CameraMount::protocol_set();
    let mut w = World::new(town.clone(), Weather::by_id(1).expect("preset 1 exists"), cams.clone())?;
    let start = w.pose(3)?;
    let mut r = Renderer::new(&w.model, false)?;
    let timed = |w: &mut World, per_step: &mut dyn FnMut(&mut World) -> Result<(), PerfError>| -> Result<f64, PerfError> {
        w.reset(start);
        let t0 = Instant::now();
        for i in 0..steps {
            // A crash into a building does not matter for timing; divergence would.
            let _ = w.step(control(i));
            per_step(w)?;
        }
        Ok(steps as f64 / t0.elapsed().as_secs_f64())
    };
    let physics = timed(&mut w, &mut |_| Ok(()))?;
    let net = View::Network;
    let centre = timed(&mut w, &mut |w| {
        r.render(&mut w.data, 0, net, Want::RGBD, &cams[0])?;
        Ok(())
    })?;
    let three = timed(&mut w, &mut |w| {
        for (i, c) in cams.iter().enumerate() {
            r.render(&mut w.data, i, net, Want::RGBD, c)?;
        }
        Ok(())
    })?;
    let three_all = timed(&mut w, &mut |w| {
        for (i, c) in cams.iter().enumerate() {
            r.render(&mut w.data, i, net, Want::ALL, c)?;
        }
        Ok(())
    })?;
    let full = timed(&mut w, &mut |w| {
        r.render(&mut w.data, 0, View::Full { width: 800, height: 600 }, Want::RGBD, &cams[0])?;
        Ok(())
    })?;
    Ok(PerfReport {
        town: town.name.clone(),
        machine: machine(),
        steps,
        physics_steps_per_s: physics,
        center_rgbd_200x88_fps: centre,
        three_cams_rgbd_200x88_fps: three,
        center_rgbd_800x600_fps: full,
        three_cams_all_200x88_fps: three_all,
    })
}
