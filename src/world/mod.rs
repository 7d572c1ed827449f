//! The world: a town, the ego car and a weather composed into one MuJoCo model, stepped
//! at 10 Hz over a fixed 10 ms physics step, with measurements and divergence checks.
//! Deterministic: the same town, weather, pose and controls give bitwise-identical states.

pub mod vehicle;
pub mod weather;

use crate::sensors::camera::CameraMount;
use crate::sim::{self, SimError};
use crate::town::Town;
use crate::town::network::LaneKind;
use mujoco_rs::prelude::*;
use std::fmt::Write;
use std::sync::Arc;
pub use vehicle::{Control, VehicleParams};
pub use weather::Weather;

/// Physics step (s) and physics steps per control step (10 Hz control).
pub const PHYSICS_DT: f64 = 0.01;
pub const SUBSTEPS: usize = 10;
pub const CONTROL_DT: f64 = PHYSICS_DT * SUBSTEPS as f64;

/// The vehicle model shipped with the crate.
pub const VEHICLE_XML: &str = include_str!("../../mjcf/vehicle.xml");

#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error("the world model has no {kind} named '{name}' (mjcf/vehicle.xml changed?)")]
    Missing { kind: &'static str, name: String },
    #[error("start pose {index} is out of range: {town} has {count} start poses (0..{count})")]
    PoseOutOfRange { town: String, index: usize, count: usize },
}

/// Why a simulation stopped being trustworthy; the episode fails with this reason.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize)]
pub enum Divergence {
    #[error("non-finite state at t = {time:.2} s")]
    NonFinite { time: f64 },
    #[error("MuJoCo warning '{warning}' at t = {time:.2} s")]
    Warning { warning: String, time: f64 },
    #[error("car flipped (up axis z = {up_z:.2}) at t = {time:.2} s")]
    Flipped { up_z: f64, time: f64 },
    #[error("car speed {speed:.1} m/s is not physical at t = {time:.2} s")]
    Runaway { speed: f64, time: f64 },
}

/// A 2D pose on the map (x, y in m, yaw in rad).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

/// What the car reports each control step.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Measurements {
    pub frame: u64,
    /// Simulated time (s).
    pub time: f64,
    pub pos: [f64; 3],
    /// Orientation quaternion (w, x, y, z) and yaw (rad).
    pub quat: [f64; 4],
    pub yaw: f64,
    /// Speed along the car's heading (m/s; negative when rolling backwards).
    pub forward_speed: f64,
    /// Acceleration over the last control step in the car frame (m/s^2: forward, left, up).
    pub accel: [f64; 3],
    /// The control applied during the last step (after clamping).
    pub control: Control,
}

/// Start poses of a town: the middle of every road lane, heading along it. Pose `k` is
/// lane `k`'s midpoint, so a pose index is stable for a given town file.
pub fn start_poses(town: &Town) -> Vec<Pose2> {
    town.network
        .lanes
        .iter()
        .filter(|l| matches!(l.kind, LaneKind::Road { .. }))
        .map(|l| {
            let (a, b) = (l.pts[0], *l.pts.last().expect("lanes have points"));
            let m = (a + b) * 0.5;
            Pose2 { x: m.x, y: m.y, yaw: (b - a).angle() }
        })
        .collect()
}

/// Composes the world MJCF: town (with the weather's wet look), vehicle, cameras, light,
/// sky and fog. Returns the main document; the vehicle goes in as an included file.
pub fn compose_mjcf(town: &Town, weather: &Weather, cameras: &[CameraMount]) -> (String, String) {
    let parts = town.mjcf_parts_wet(weather.wet);
    let mut cams = String::new();
    for c in cameras {
        let _ = writeln!(cams, "      {}", c.mjcf());
    }
    let vehicle = VEHICLE_XML.replace("<!-- @CAMERAS@ -->", cams.trim_end());
    let b = town.bounds();
    // Depth range: MuJoCo scales znear/zfar by the model extent; fix the extent at 100 m so
    // the clip planes are 0.1 m and 1000 m whatever the town's size.
    const EXTENT: f64 = 100.0;
    let rgb = |c: [f64; 3]| format!("{:.3} {:.3} {:.3}", c[0], c[1], c[2]);
    let w = weather;
    let fog = if w.fog_end > 0.0 {
        format!(" fogstart=\"{:.4}\" fogend=\"{:.4}\"", w.fog_start / EXTENT, w.fog_end / EXTENT)
    } else {
        String::new()
    };
    let mut s = String::new();
    let _ = writeln!(s, "<mujoco model=\"{}-w{}\">", town.name, w.id);
    s.push_str("  <compiler angle=\"radian\"/>\n");
    let _ = writeln!(s, "  <option timestep=\"{PHYSICS_DT}\" integrator=\"implicitfast\"/>");
    let _ = writeln!(s, "  <statistic extent=\"{EXTENT}\" center=\"{:.1} {:.1} 0\"/>", 0.5 * (b.min.x + b.max.x), 0.5 * (b.min.y + b.max.y));
    s.push_str("  <visual>\n");
    let _ = writeln!(s, "    <global offwidth=\"{}\" offheight=\"{}\"/>", crate::sensors::camera::FULL_W, crate::sensors::camera::FULL_H);
    // Fewer slices on the few remaining primitives (wheels): llvmpipe pays per triangle.
    s.push_str("    <quality shadowsize=\"0\" offsamples=\"0\" numslices=\"16\" numstacks=\"8\"/>\n");
    let _ = writeln!(s, "    <map znear=\"0.001\" zfar=\"10\"{fog}/>");
    let _ = writeln!(s, "    <headlight ambient=\"{}\" diffuse=\"0 0 0\" specular=\"0 0 0\"/>", rgb(w.ambient));
    let _ = writeln!(s, "    <rgba fog=\"{} 1\" haze=\"{} 1\"/>", rgb(w.fog_rgb), rgb(w.sky_horizon));
    s.push_str("  </visual>\n  <include file=\"vehicle.xml\"/>\n  <asset>\n");
    let _ = writeln!(
        s,
        "    <texture name=\"sky\" type=\"skybox\" builtin=\"gradient\" rgb1=\"{}\" rgb2=\"{}\" width=\"256\" height=\"256\"/>",
        rgb(w.sky_top),
        rgb(w.sky_horizon)
    );
    s.push_str(&parts.assets);
    s.push_str("  </asset>\n  <worldbody>\n");
    let _ = writeln!(
        s,
        "    <light name=\"sun\" directional=\"true\" pos=\"0 0 300\" dir=\"{:.3} {:.3} {:.3}\" diffuse=\"{}\" specular=\"{s:.2} {s:.2} {s:.2}\" castshadow=\"false\"/>",
        w.sun_dir[0],
        w.sun_dir[1],
        w.sun_dir[2],
        rgb(w.sun_diffuse),
        s = w.sun_specular
    );
    s.push_str(&parts.worldbody);
    s.push_str(&rain_mjcf(w));
    s.push_str("  </worldbody>\n</mujoco>\n");
    (s, vehicle)
}

/// Geom group of weather effects (rain streaks): drawn in RGB, left out of segmentation.
pub const WEATHER_GROUP: u32 = 2;
/// Rain streaks fill a box around the car this big (m: ahead/behind, sideways, up).
const RAIN_BOX: [f64; 3] = [30.0, 16.0, 6.0];
/// Fall speed of the streak field (m per control step).
const RAIN_FALL: f64 = 0.8;

/// Rain as thin translucent streaks on a mocap body that the world keeps around the car.
/// Streak positions are fixed by the weather id, so a weather always rains the same way.
fn rain_mjcf(w: &Weather) -> String {
    let n = (w.rain * 400.0).round() as usize;
    if n == 0 {
        return String::new();
    }
    let mut rng = crate::rng::Rng::new(w.id as u64, 0x7261_696e);
    let mut s = String::from("    <body name=\"rain\" mocap=\"true\">\n");
    for i in 0..n {
        let (x, y, z) = (rng.uniform(-RAIN_BOX[0] / 2.0, RAIN_BOX[0] / 2.0), rng.uniform(-RAIN_BOX[1] / 2.0, RAIN_BOX[1] / 2.0), rng.uniform(0.0, RAIN_BOX[2]));
        let _ = writeln!(
            s,
            "      <geom name=\"rain_{i}\" type=\"capsule\" fromto=\"{x:.2} {y:.2} {z:.2} {x:.2} {y:.2} {:.2}\" size=\"0.008\" rgba=\"0.75 0.78 0.85 0.35\" contype=\"0\" conaffinity=\"0\" group=\"{WEATHER_GROUP}\"/>",
            z + 0.5
        );
    }
    s.push_str("    </body>\n");
    s
}

/// Model indices the world reads and writes each step.
#[derive(Debug, Clone)]
struct EgoIds {
    body: usize,
    qpos: usize,
    qvel: usize,
    steer_act: [usize; 2],
    torque_act: [usize; 4],
    spin_dof: [usize; 4],
    /// Mocap index of the rain body, when the weather rains.
    rain: Option<usize>,
}

pub struct World {
    pub town: Arc<Town>,
    pub weather: Weather,
    pub cameras: Vec<CameraMount>,
    pub params: VehicleParams,
    pub model: Arc<MjModel>,
    pub data: MjData<Arc<MjModel>>,
    ids: EgoIds,
    frame: u64,
    control: Control,
    prev_vel: [f64; 3],
    accel: [f64; 3],
}

fn id(model: &MjModel, kind: MjtObjBase, kind_name: &'static str, name: &str) -> Result<usize, WorldError> {
    model.name_to_id(kind, name).ok_or(WorldError::Missing { kind: kind_name, name: name.to_string() })
}

impl World {
    pub fn new(town: Arc<Town>, weather: Weather, cameras: Vec<CameraMount>) -> Result<World, WorldError> {
        let (xml, vehicle) = compose_mjcf(&town, &weather, &cameras);
        let model = Arc::new(sim::compile_with_files(&xml, &[("vehicle.xml", &vehicle)], &format!("world {} weather {}", town.name, weather.id))?);
        let m = &model;
        let body = id(m, MjtObjBase::mjOBJ_BODY, "body", "ego")?;
        let root = id(m, MjtObjBase::mjOBJ_JOINT, "joint", "ego_root")?;
        let wheels = ["fl", "fr", "rl", "rr"];
        let mut spin_dof = [0; 4];
        let mut torque_act = [0; 4];
        for (i, w) in wheels.iter().enumerate() {
            let j = id(m, MjtObjBase::mjOBJ_JOINT, "joint", &format!("ego_spin_{w}"))?;
            spin_dof[i] = m.jnt_dofadr()[j] as usize;
            torque_act[i] = id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", &format!("ego_torque_{w}"))?;
        }
        let steer_act = [id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", "ego_steer_fl")?, id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", "ego_steer_fr")?];
        for c in &cameras {
            id(m, MjtObjBase::mjOBJ_CAMERA, "camera", &format!("cam_{}", c.name))?;
        }
        let rain = m.name_to_id(MjtObjBase::mjOBJ_BODY, "rain").map(|b| m.body_mocapid()[b] as usize);
        let ids = EgoIds { body, qpos: m.jnt_qposadr()[root] as usize, qvel: m.jnt_dofadr()[root] as usize, steer_act, torque_act, spin_dof, rain };
        let data = MjData::new(model.clone());
        let mut w = World { town, weather, cameras, params: VehicleParams::default(), model, data, ids, frame: 0, control: Control::default(), prev_vel: [0.0; 3], accel: [0.0; 3] };
        let p = start_poses(&w.town)[0];
        w.reset(p);
        Ok(w)
    }

    /// Start pose `index` of this town (see `start_poses`).
    pub fn pose(&self, index: usize) -> Result<Pose2, WorldError> {
        let poses = start_poses(&self.town);
        poses.get(index).copied().ok_or(WorldError::PoseOutOfRange { town: self.town.name.clone(), index, count: poses.len() })
    }

    /// Places the car at rest at `pose`, a few centimetres above the road so it settles
    /// onto its springs; everything else back to the model's initial state.
    pub fn reset(&mut self, pose: Pose2) {
        self.data.reset();
        let q = self.ids.qpos;
        let qpos = self.data.qpos_mut();
        qpos[q] = pose.x;
        qpos[q + 1] = pose.y;
        qpos[q + 2] = 0.07;
        qpos[q + 3] = (pose.yaw / 2.0).cos();
        qpos[q + 4] = 0.0;
        qpos[q + 5] = 0.0;
        qpos[q + 6] = (pose.yaw / 2.0).sin();
        self.frame = 0;
        self.move_rain();
        self.data.forward();
        self.control = Control::default();
        self.prev_vel = [0.0; 3];
        self.accel = [0.0; 3];
    }

    /// Applies `control` (clamped; NaN refused by the caller, see `Control::sanitised`)
    /// for one 100 ms control step.
    pub fn step(&mut self, control: Control) -> Result<(), Divergence> {
        let c = control.sanitised().unwrap_or_default();
        self.control = c;
        let (l, r) = self.params.steer_angles(c.steer as f64);
        for _ in 0..SUBSTEPS {
            let spin: [f64; 4] = std::array::from_fn(|i| self.data.qvel()[self.ids.spin_dof[i]]);
            let torques = self.params.wheel_torques(&c, spin);
            let v = self.velocity();
            let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
            let drag = self.params.resistance(speed);
            {
                let ctrl = self.data.ctrl_mut();
                ctrl[self.ids.steer_act[0]] = l;
                ctrl[self.ids.steer_act[1]] = r;
                for i in 0..4 {
                    ctrl[self.ids.torque_act[i]] = torques[i];
                }
            }
            let f = &mut self.data.xfrc_applied_mut()[self.ids.body];
            if speed > 1e-6 {
                f[0] = -drag * v[0] / speed;
                f[1] = -drag * v[1] / speed;
            } else {
                f[0] = 0.0;
                f[1] = 0.0;
            }
            self.data.step();
        }
        self.frame += 1;
        self.move_rain();
        let v = self.velocity();
        let a_world: [f64; 3] = std::array::from_fn(|i| (v[i] - self.prev_vel[i]) / CONTROL_DT);
        self.prev_vel = v;
        let m = self.body_rot();
        // Car frame: columns of the body rotation are the car's axes in the world.
        self.accel = std::array::from_fn(|k| (0..3).map(|i| m[3 * i + k] * a_world[i]).sum());
        self.check()
    }

    /// Centres the streak field on the car, falling and wrapping every few frames. Drawn
    /// only: the rain body has no physical effect.
    fn move_rain(&mut self) {
        let Some(r) = self.ids.rain else { return };
        let q = self.ids.qpos;
        let (x, y) = (self.data.qpos()[q], self.data.qpos()[q + 1]);
        let fall = (self.frame as f64 * RAIN_FALL) % RAIN_BOX[2];
        self.data.mocap_pos_mut()[r] = [x, y, RAIN_BOX[2] - fall - RAIN_BOX[2] / 2.0 + 0.5];
    }

    fn velocity(&self) -> [f64; 3] {
        let qv = self.data.qvel();
        [qv[self.ids.qvel], qv[self.ids.qvel + 1], qv[self.ids.qvel + 2]]
    }

    fn body_rot(&self) -> [f64; 9] {
        self.data.xmat()[self.ids.body]
    }

    fn check(&self) -> Result<(), Divergence> {
        let time = self.data.ffi().time;
        if !self.data.qpos().iter().chain(self.data.qvel().iter()).all(|v| v.is_finite()) {
            return Err(Divergence::NonFinite { time });
        }
        for (i, w) in self.data.ffi().warning.iter().enumerate() {
            if w.number > 0 {
                const NAMES: [&str; 7] = ["inertia", "contact full", "constraint full", "bad qpos", "bad qvel", "bad qacc", "bad ctrl"];
                let warning = NAMES.get(i).map(|s| s.to_string()).unwrap_or_else(|| format!("warning {i}"));
                return Err(Divergence::Warning { warning, time });
            }
        }
        let up_z = self.body_rot()[8];
        if up_z < 0.3 {
            return Err(Divergence::Flipped { up_z, time });
        }
        let v = self.velocity();
        let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if speed > 100.0 {
            return Err(Divergence::Runaway { speed, time });
        }
        Ok(())
    }

    pub fn measurements(&self) -> Measurements {
        let q = self.ids.qpos;
        let qp = self.data.qpos();
        let quat = [qp[q + 3], qp[q + 4], qp[q + 5], qp[q + 6]];
        let m = self.body_rot();
        let yaw = m[3].atan2(m[0]);
        let v = self.velocity();
        let heading = [m[0], m[3], m[6]];
        Measurements {
            frame: self.frame,
            time: self.data.ffi().time,
            pos: [qp[q], qp[q + 1], qp[q + 2]],
            quat,
            yaw,
            forward_speed: v[0] * heading[0] + v[1] * heading[1] + v[2] * heading[2],
            accel: self.accel,
            control: self.control,
        }
    }
}
