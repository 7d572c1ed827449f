//! The world: a town, the ego car, the actors (lights, NPC cars, pedestrians) and a
//! weather composed into one MuJoCo model, stepped at 10 Hz over a fixed 10 ms physics
//! step, with measurements (pose, speed, footprint fractions, collision impulses by
//! kind) and divergence checks. Deterministic: the same town, weather, episode seed and
//! controls give bitwise-identical states.

pub mod look;
pub mod vehicle;
pub mod weather;

use crate::actors::{self, Actors, Body2, LightState, TrafficCounts};
use crate::sensors::camera::CameraMount;
use crate::sim::{self, SimError};
use crate::town::Town;
use crate::town::geom::{V2, v2, wrap_angle};
use crate::town::network::LaneKind;
use crate::town::query::{Footprint, Fractions};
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
    #[error("{kind}: {asked} asked, but {town} holds at most {most} ({rule})")]
    TooMuchTraffic { kind: &'static str, asked: usize, town: String, most: usize, rule: String },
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

pub use crate::town::geom::Pose2;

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
    /// Shares of the car's footprint on the opposite lane, off the road surface
    /// (sidewalk or beyond), and on sidewalks.
    pub fractions: Fractions,
    /// Accumulated collision impulse since the episode began (kg m/s), by what was hit.
    pub collision: Impulses,
}

/// Accumulated normal contact impulse between the ego car and what it touched (kg m/s).
/// Contacts at a relative speed below `MIN_COLLISION_SPEED` are not counted.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Impulses {
    pub vehicles: f64,
    pub pedestrians: f64,
    pub other: f64,
}

/// 1 km/h: slower contacts are resting contacts, not collisions (protocol section 4).
pub const MIN_COLLISION_SPEED: f64 = 1.0 / 3.6;
/// The ego car's footprint (m), as in mjcf/vehicle.xml.
pub const EGO_LENGTH: f64 = 4.5;
pub const EGO_WIDTH: f64 = 1.9;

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
/// sky and fog. Returns the main document and the files it names: the vehicle (an
/// included file) and the town's textures.
pub fn compose_mjcf(town: &Town, weather: &Weather, cameras: &[CameraMount], capacity: TrafficCounts) -> (String, Vec<(String, Vec<u8>)>) {
    let parts = town.mjcf_parts_wet(weather.wet);
    let (actor_assets, actor_bodies) = actors::actors_mjcf(capacity);
    let mut cams = String::new();
    for c in cameras {
        let _ = writeln!(cams, "      {}", c.mjcf());
    }
    // The sun rides with the ego car (`mode="track"`: a fixed offset from it, a fixed
    // direction in the world): a directional light's shadow map covers a box around the
    // light's position, so it must follow the car to shade what the cameras see.
    let w = weather;
    let n = (w.sun_dir[0].powi(2) + w.sun_dir[1].powi(2) + w.sun_dir[2].powi(2)).sqrt().max(1e-9);
    let back = w.sun_dir.map(|d| -d / n * SUN_DISTANCE);
    let _ = writeln!(
        cams,
        "      <light name=\"sun\" mode=\"track\" directional=\"true\" pos=\"{:.2} {:.2} {:.2}\" dir=\"{:.3} {:.3} {:.3}\" diffuse=\"{:.3} {:.3} \
            {:.3}\" specular=\"{s:.2} {s:.2} {s:.2}\" castshadow=\"{}\"/>",
        back[0],
        back[1],
        back[2],
        w.sun_dir[0],
        w.sun_dir[1],
        w.sun_dir[2],
        w.sun_diffuse[0],
        w.sun_diffuse[1],
        w.sun_diffuse[2],
        w.shadows,
        s = w.sun_specular
    );
    let vehicle = VEHICLE_XML.replace("<!-- @CAMERAS@ -->", cams.trim_end());
    let b = town.bounds();
    // Depth range: MuJoCo scales znear/zfar by the model extent; fix the extent at 100 m so
    // the clip planes are 0.1 m and 1000 m whatever the town's size.
    const EXTENT: f64 = 100.0;
    let rgb = |c: [f64; 3]| format!("{:.3} {:.3} {:.3}", c[0], c[1], c[2]);
    let fog = if w.fog_end > 0.0 {
        format!(" fogstart=\"{:.4}\" fogend=\"{:.4}\"", w.fog_start / EXTENT, w.fog_end / EXTENT)
    } else {
        String::new()
    };
    let mut s = String::new();
    let _ = writeln!(s, "<mujoco model=\"{}-w{}\">", town.name, w.id);
    s.push_str("  <compiler angle=\"radian\"/>\n");
    let _ = writeln!(s, "  <option timestep=\"{PHYSICS_DT}\" integrator=\"implicitfast\"/>");
    let _ =
        writeln!(s, "  <statistic extent=\"{EXTENT}\" center=\"{:.1} {:.1} 0\"/>", 0.5 * (b.min.x + b.max.x), 0.5 * (b.min.y + b.max.y));
    s.push_str("  <visual>\n");
    let _ = writeln!(s, "    <global offwidth=\"{}\" offheight=\"{}\"/>", crate::sensors::camera::FULL_W, crate::sensors::camera::FULL_H);
    // Fewer slices on the few remaining primitives (wheels): llvmpipe pays per triangle.
    // Shadows only in the weathers with sun (`Weather::shadows`): one directional light's
    // shadow map, which follows the ego car (the sun is in its body, see the vehicle).
    let _ = writeln!(
        s,
        "    <quality shadowsize=\"{}\" offsamples=\"0\" numslices=\"16\" numstacks=\"8\"/>",
        if w.shadows { SHADOW_SIZE } else { 0 }
    );
    // shadowclip: the sun's shadow map covers +-17.5 m around the car (extent 100 m x
    // 0.175): with `SHADOW_SIZE` that keeps a 6.8 cm texel, so the shadows near the car
    // look as they did over +-35 m at 1024 texels, and the map has a quarter of the texels.
    let _ = writeln!(s, "    <map znear=\"0.001\" zfar=\"10\" shadowclip=\"0.175\"{fog}/>");
    let _ = writeln!(s, "    <headlight ambient=\"{}\" diffuse=\"0 0 0\" specular=\"0 0 0\"/>", rgb(w.ambient));
    let _ = writeln!(s, "    <rgba fog=\"{} 1\" haze=\"{} 1\"/>", rgb(w.fog_rgb), rgb(w.sky_horizon));
    s.push_str("  </visual>\n  <include file=\"vehicle.xml\"/>\n  <asset>\n");
    let _ = writeln!(
        s,
        "    <texture name=\"sky\" type=\"skybox\" builtin=\"gradient\" rgb1=\"{}\" rgb2=\"{}\" width=\"256\" height=\"256\"/>",
        rgb(w.sky_top),
        rgb(w.sky_horizon)
    );
    let (rain_asset, rain_body) = rain_mjcf(w);
    s.push_str(&parts.assets);
    s.push_str(&actor_assets);
    s.push_str(&rain_asset);
    s.push_str("  </asset>\n  <worldbody>\n");
    s.push_str(&parts.worldbody);
    s.push_str(&actor_bodies);
    s.push_str(&rain_body);
    s.push_str("  </worldbody>\n</mujoco>\n");
    let mut files = parts.files;
    files.push(("vehicle.xml".into(), vehicle.into_bytes()));
    (s, files)
}

pub use crate::sensors::WEATHER_GROUP;

/// Shadow map size (texels) of the sun weathers. 512 over +-17.5 m draws a sun frame
/// 1.45 times as fast as 1024 over +-35 m did, with the same texel near the car; what
/// changes is that shadows beyond 17.5 m are not drawn (0.7% of the network view's
/// pixels off by more than 16 levels, `results/issue38-probes/shadows/`).
pub const SHADOW_SIZE: u32 = 512;
/// The sun's distance from the car (m) along its direction: above the tallest building.
const SUN_DISTANCE: f64 = 80.0;

/// The ego counts as committed to a junction (see `World::ego_occupancy`) within its
/// braking distance at this deceleration (m/s^2) plus this margin (m) of the line.
const COMMIT_DECEL: f64 = 3.0;
const COMMIT_MARGIN: f64 = 5.0;
/// Rain streaks fill a box around the car this big (m: ahead/behind, sideways, up).
const RAIN_BOX: [f64; 3] = [30.0, 16.0, 6.0];
/// Fall speed of the streak field (m per control step).
const RAIN_FALL: f64 = 0.8;

/// Streaks per unit of `Weather::rain` (heavy rain is 1, soft rain 0.4), and the radius
/// around the car (m) kept free of them.
const RAIN_STREAKS: f64 = 2500.0;
const RAIN_CLEAR: f64 = 3.0;

/// Rain as thin translucent streaks on a mocap body that the world keeps around the car:
/// one merged mesh (one draw call, however dense the rain), returned as (asset, body).
/// Streak positions are fixed by the weather id, so a weather always rains the same way.
fn rain_mjcf(w: &Weather) -> (String, String) {
    let n = (w.rain * RAIN_STREAKS).round() as usize;
    if n == 0 {
        return (String::new(), String::new());
    }
    let mut rng = crate::rng::Rng::new(w.id as u64, 0x7261_696e);
    let mut mesh = crate::town::mjcf::Mesh::default();
    let thin = 0.006;
    for _ in 0..n {
        let (x, y, z) = (
            rng.uniform(-RAIN_BOX[0] / 2.0, RAIN_BOX[0] / 2.0),
            rng.uniform(-RAIN_BOX[1] / 2.0, RAIN_BOX[1] / 2.0),
            rng.uniform(0.0, RAIN_BOX[2]),
        );
        // None right at the cameras, where one streak would be a bar across the image.
        if x.hypot(y) < RAIN_CLEAR {
            continue;
        }
        let streak = crate::town::geom::ConvexPoly::new(vec![
            v2(x - thin, y - thin),
            v2(x + thin, y - thin),
            v2(x + thin, y + thin),
            v2(x - thin, y + thin),
        ]);
        mesh.prism(&streak, z, z + rng.uniform(0.35, 0.6));
    }
    let mut asset = String::new();
    mesh.write_asset(&mut asset, "rain_streaks");
    let _ = writeln!(asset, "    <material name=\"rain\" rgba=\"0.75 0.78 0.85 0.35\" specular=\"0.5\"/>");
    let body = format!(
        "    <body name=\"rain\" mocap=\"true\">\n      <geom name=\"rain_streaks\" type=\"mesh\" mesh=\"rain_streaks\" material=\"rain\" \
            contype=\"0\" conaffinity=\"0\" group=\"{WEATHER_GROUP}\"/>\n    </body>\n"
    );
    (asset, body)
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
    /// Mocap indices of the actor slots.
    npc_mocap: Vec<usize>,
    ped_mocap: Vec<usize>,
    /// What each geom belongs to, for collision accounting.
    owner: Vec<Owner>,
    /// Per traffic light: the geom ids of its red, yellow and green lamps.
    lamps: Vec<[usize; 3]>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Owner {
    Ego,
    /// What the car drives on: the ground plane and the sidewalk blocks.
    Ground,
    Npc(usize),
    Ped(usize),
    Static,
}

pub struct World {
    pub town: Arc<Town>,
    pub weather: Weather,
    pub cameras: Vec<CameraMount>,
    pub params: VehicleParams,
    pub model: Arc<MjModel>,
    pub data: MjData<Arc<MjModel>>,
    pub actors: Actors,
    ids: EgoIds,
    frame: u64,
    control: Control,
    prev_vel: [f64; 3],
    accel: [f64; 3],
    fractions: Fractions,
    impulses: Impulses,
    /// Where the actor bodies were last placed (x, y, z, yaw), NPCs then walkers.
    placed: Vec<[f64; 4]>,
}

fn id(model: &MjModel, kind: MjtObjBase, kind_name: &'static str, name: &str) -> Result<usize, WorldError> {
    model.name_to_id(kind, name).ok_or(WorldError::Missing { kind: kind_name, name: name.to_string() })
}

impl World {
    /// A world without traffic (lights still cycle).
    pub fn new(town: Arc<Town>, weather: Weather, cameras: Vec<CameraMount>) -> Result<World, WorldError> {
        World::with_traffic(town, weather, cameras, TrafficCounts::NONE)
    }

    /// A world with room for `capacity` NPC cars and pedestrians; `reset_episode`
    /// places them.
    pub fn with_traffic(
        town: Arc<Town>,
        weather: Weather,
        cameras: Vec<CameraMount>,
        capacity: TrafficCounts,
    ) -> Result<World, WorldError> {
        if capacity.vehicles > 0 || capacity.pedestrians > 0 {
            let most = actors::town_capacity(&town);
            let too_many = |kind, asked: usize, most: usize, rule: String| {
                (asked > most).then(|| WorldError::TooMuchTraffic { kind, asked, town: town.name.clone(), most, rule })
            };
            if let Some(e) =
                too_many("vehicles", capacity.vehicles, most.vehicles, format!("cars on its road lanes, {} m apart", actors::SPAWN_GAP))
                    .or_else(|| {
                        too_many(
                            "pedestrians",
                            capacity.pedestrians,
                            most.pedestrians,
                            format!("one per {} m of sidewalk", actors::SIDEWALK_PER_PEDESTRIAN),
                        )
                    })
            {
                return Err(e);
            }
        }
        let (xml, files) = compose_mjcf(&town, &weather, &cameras, capacity);
        let files: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
        let model = Arc::new(sim::compile_with_files(&xml, &files, &format!("world {} weather {}", town.name, weather.id))?);
        World::on_model(town, weather, cameras, capacity, model)
    }

    /// Another world of this one's town, weather, cameras and traffic room, on the same
    /// compiled model (which nothing changes after compilation), as a fresh
    /// `with_traffic` would be but without composing and compiling the town again: the
    /// lockstep runner's lanes (`bench::lockstep`) each drive one.
    pub fn sibling(&self) -> Result<World, WorldError> {
        let capacity = TrafficCounts { vehicles: self.ids.npc_mocap.len(), pedestrians: self.ids.ped_mocap.len() };
        World::on_model(self.town.clone(), self.weather, self.cameras.clone(), capacity, self.model.clone())
    }

    fn on_model(
        town: Arc<Town>,
        weather: Weather,
        cameras: Vec<CameraMount>,
        capacity: TrafficCounts,
        model: Arc<MjModel>,
    ) -> Result<World, WorldError> {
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
        let steer_act = [
            id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", "ego_steer_fl")?,
            id(m, MjtObjBase::mjOBJ_ACTUATOR, "actuator", "ego_steer_fr")?,
        ];
        for c in &cameras {
            id(m, MjtObjBase::mjOBJ_CAMERA, "camera", &format!("cam_{}", c.name))?;
        }
        let rain = m.name_to_id(MjtObjBase::mjOBJ_BODY, "rain").map(|b| m.body_mocapid()[b] as usize);
        let body_ids = |names: Vec<String>| names.iter().map(|n| id(m, MjtObjBase::mjOBJ_BODY, "body", n)).collect::<Result<Vec<_>, _>>();
        let npc_bodies = body_ids((0..capacity.vehicles).map(actors::npc_body).collect())?;
        let ped_bodies = body_ids((0..capacity.pedestrians).map(actors::ped_body).collect())?;
        let npc_mocap: Vec<usize> = npc_bodies.iter().map(|&b| m.body_mocapid()[b] as usize).collect();
        let ped_mocap: Vec<usize> = ped_bodies.iter().map(|&b| m.body_mocapid()[b] as usize).collect();
        let owner = (0..m.ffi().ngeom as usize)
            .map(|g| {
                let b = m.geom_bodyid()[g] as usize;
                let name = m.id_to_name(MjtObjBase::mjOBJ_GEOM, g).unwrap_or("");
                if m.body_rootid()[b] as usize == body {
                    Owner::Ego
                } else if let Some(i) = npc_bodies.iter().position(|&x| x == b) {
                    Owner::Npc(i)
                } else if let Some(i) = ped_bodies.iter().position(|&x| x == b) {
                    Owner::Ped(i)
                } else if name == "ground" || name.starts_with("walk_col") {
                    Owner::Ground
                } else {
                    Owner::Static
                }
            })
            .collect();
        let lamps = (0..town.props.lights.len())
            .map(|k| -> Result<[usize; 3], WorldError> {
                Ok([
                    id(m, MjtObjBase::mjOBJ_GEOM, "geom", &format!("tl{k}_red"))?,
                    id(m, MjtObjBase::mjOBJ_GEOM, "geom", &format!("tl{k}_yellow"))?,
                    id(m, MjtObjBase::mjOBJ_GEOM, "geom", &format!("tl{k}_green"))?,
                ])
            })
            .collect::<Result<Vec<_>, _>>()?;
        let ids = EgoIds {
            body,
            qpos: m.jnt_qposadr()[root] as usize,
            qvel: m.jnt_dofadr()[root] as usize,
            steer_act,
            torque_act,
            spin_dof,
            rain,
            npc_mocap,
            ped_mocap,
            owner,
            lamps,
        };
        let data = MjData::new(model.clone());
        let actors = Actors::new(&town, capacity);
        let mut w = World {
            town,
            weather,
            cameras,
            params: VehicleParams::default(),
            model,
            data,
            actors,
            ids,
            frame: 0,
            control: Control::default(),
            prev_vel: [0.0; 3],
            accel: [0.0; 3],
            fractions: Fractions::default(),
            impulses: Impulses::default(),
            placed: vec![],
        };
        let p = start_poses(&w.town)[0];
        w.reset(p);
        Ok(w)
    }

    /// Start pose `index` of this town (see `start_poses`).
    pub fn pose(&self, index: usize) -> Result<Pose2, WorldError> {
        let poses = start_poses(&self.town);
        poses.get(index).copied().ok_or(WorldError::PoseOutOfRange { town: self.town.name.clone(), index, count: poses.len() })
    }

    /// Starts an episode: the car at rest at `pose`, `traffic` actors placed from
    /// `seed` (at most the world's capacity) and light phases drawn from `seed`. Returns
    /// the traffic actually placed.
    pub fn reset_episode(&mut self, pose: Pose2, seed: u64, traffic: TrafficCounts) -> TrafficCounts {
        self.reset(pose);
        let placed = self.actors.spawn(&self.town, seed, traffic, pose);
        self.sync_actors();
        placed
    }

    /// Moves the actor bodies to where the actors are now (after staging actors by hand).
    pub fn sync_actors(&mut self) {
        let poses = self.actor_poses();
        self.place_actors(1.0, &poses, &poses);
        self.placed = poses;
        self.data.forward();
    }

    /// Places the car at rest at `pose`, a few centimetres above the road so it settles
    /// onto its springs; everything else back to the model's initial state (actors keep
    /// their places; see `reset_episode`).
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
        let poses = self.actor_poses();
        self.place_actors(1.0, &poses, &poses);
        self.placed = poses;
        self.data.forward();
        self.control = Control::default();
        self.prev_vel = [0.0; 3];
        self.accel = [0.0; 3];
        self.impulses = Impulses::default();
        self.fractions = self.town.network.footprint_fractions(&self.footprint());
    }

    /// The ego car's footprint now.
    pub fn footprint(&self) -> Footprint {
        let q = self.ids.qpos;
        let m = self.body_rot();
        Footprint { centre: v2(self.data.qpos()[q], self.data.qpos()[q + 1]), yaw: m[3].atan2(m[0]), length: EGO_LENGTH, width: EGO_WIDTH }
    }

    /// The ego car as the actors see it.
    pub fn ego_body(&self) -> Body2 {
        let fp = self.footprint();
        let v = self.velocity();
        Body2 {
            pos: fp.centre,
            yaw: fp.yaw,
            speed: v2(v[0], v[1]).dot(V2::from_angle(fp.yaw)),
            half_len: EGO_LENGTH / 2.0,
            half_wid: EGO_WIDTH / 2.0,
        }
    }

    /// The T-junction connectors the traffic treats as taken by the ego car, from what
    /// anyone could observe of it (pose and speed), whichever driver it has: the
    /// connectors its body is on, and, when it approaches a T-junction too fast to stop
    /// before the line (its braking distance at 3 m/s^2 plus 5 m), every connector it
    /// could take from its lane (a turn it means to make cannot be seen).
    pub fn ego_occupancy(&self) -> Vec<usize> {
        let ego = self.ego_body();
        let mut out = self.connectors_under_ego(&ego);
        let net = &self.town.network;
        if ego.speed > 0.5
            && let Some((lp, _)) = crate::plan::locate(net, ego.pos, ego.yaw)
            && !matches!(net.lanes[lp.lane].kind, LaneKind::Connector { .. })
        {
            let lane = &net.lanes[lp.lane];
            let gap = lane.length - lp.s - ego.half_len;
            if gap < ego.speed * ego.speed / (2.0 * COMMIT_DECEL) + COMMIT_MARGIN {
                for &c in &lane.next {
                    if crate::actors::vehicles::junction_entry(net, c).is_some() && !out.contains(&c) {
                        out.push(c);
                    }
                }
            }
        }
        out
    }

    /// The T-junction connectors the car's body is on.
    fn connectors_under_ego(&self, ego: &Body2) -> Vec<usize> {
        let net = &self.town.network;
        let Some(j) =
            net.junctions.iter().position(|j| (ego.pos - j.pos).x.abs() < j.extent + 2.0 && (ego.pos - j.pos).y.abs() < j.extent + 2.0)
        else {
            return vec![];
        };
        let node = net.junctions[j].node;
        (0..net.lanes.len())
            .filter(|&l| matches!(net.lanes[l].kind, LaneKind::Connector { node: n, .. } if n == node))
            .filter(|&l| crate::town::geom::project(&net.lanes[l].pts, ego.pos).dist < ego.half_wid + 1.5)
            .collect()
    }

    /// Simulated time (s).
    pub fn time(&self) -> f64 {
        self.data.ffi().time
    }

    /// State of each traffic light now.
    pub fn light_states(&self) -> Vec<LightState> {
        let t = self.time();
        (0..self.actors.lights.len()).map(|k| self.actors.lights.state(k, t)).collect()
    }

    /// Colours of the lamp geoms for the renderer: (geom id, rgba, emission), lit or dark.
    pub fn lamp_colours(&self) -> Vec<(usize, [f32; 4], f32)> {
        const LIT: [[f32; 4]; 3] = [[1.0, 0.12, 0.08, 1.0], [1.0, 0.78, 0.1, 1.0], [0.15, 1.0, 0.35, 1.0]];
        const DARK: [f32; 4] = [0.07, 0.07, 0.07, 1.0];
        let mut out = Vec::new();
        for (k, st) in self.light_states().into_iter().enumerate() {
            let on = match st {
                LightState::Red => 0,
                LightState::Yellow => 1,
                LightState::Green => 2,
            };
            for (j, &g) in self.ids.lamps[k].iter().enumerate() {
                out.push(if j == on { (g, LIT[j], 0.9) } else { (g, DARK, 0.0) });
            }
        }
        out
    }

    /// What the renderer needs of the world's state this frame: fog, lamp colours.
    pub fn scene_state(&self) -> crate::sensors::render::SceneState {
        crate::sensors::render::SceneState { fog: self.weather.fog_end > 0.0, colours: self.lamp_colours() }
    }

    /// A renderer for this world's model, on the calling thread.
    pub fn renderer(&self) -> Result<crate::sensors::render::Renderer, crate::sensors::render::SensorError> {
        crate::sensors::render::Renderer::new(&self.model, self.weather.fog_end > 0.0)
    }

    /// A renderer of this world whose sun shadow map is `size` texels a side
    /// (`Renderer::with_shadow_size`).
    pub fn renderer_with_shadow_size(&self, size: u32) -> Result<crate::sensors::render::Renderer, crate::sensors::render::SensorError> {
        crate::sensors::render::Renderer::with_shadow_size(&self.model, self.weather.fog_end > 0.0, size)
    }

    /// Renders world camera `camera` with the world's current fog and lamp state.
    pub fn render(
        &mut self,
        r: &mut crate::sensors::render::Renderer,
        camera: usize,
        view: crate::sensors::render::View,
        want: crate::sensors::render::Want,
    ) -> Result<crate::sensors::render::Images, crate::sensors::render::SensorError> {
        r.set_state(&self.scene_state());
        let mount = self.cameras.get(camera).cloned().ok_or(crate::sensors::render::SensorError::NoCamera(camera))?;
        r.render(&mut self.data, camera, view, want, &mount)
    }

    /// Every camera of the world as PNGs in `out` (`bench render`): the full 800x600
    /// RGB, depth (16-bit mm and an 8-bit preview) and segmentation, and the 200x88
    /// network views with active depth. Returns the files written.
    pub fn save_views(
        &mut self,
        r: &mut crate::sensors::render::Renderer,
        out: &std::path::Path,
    ) -> Result<Vec<std::path::PathBuf>, crate::sensors::render::SensorError> {
        use crate::sensors::render::{View, Want};
        use crate::sensors::{depth, png};
        let mut files = vec![];
        for i in 0..self.cameras.len() {
            let n = self.cameras[i].name.clone();
            let mut put = |name: String| {
                let p = out.join(name);
                files.push(p.clone());
                p
            };
            let full = self.render(r, i, View::Full { width: 800, height: 600 }, Want::ALL)?;
            png::save_rgb(&full.rgb, full.width, full.height, &put(format!("{n}_rgb.png")))?;
            png::save_depth_mm(&full.depth, 800, 600, &put(format!("{n}_depth_mm.png")))?;
            png::save_depth_preview(&full.depth, 800, 600, &put(format!("{n}_depth_preview.png")))?;
            png::save_seg(&full.seg, 800, 600, &put(format!("{n}_seg.png")))?;
            let net = self.render(r, i, View::Network, Want::ALL)?;
            png::save_rgb(&net.rgb, net.width, net.height, &put(format!("{n}_net_rgb.png")))?;
            png::save_depth_mm(&net.depth, net.width, net.height, &put(format!("{n}_net_depth_mm.png")))?;
            png::save_gray(
                &depth::active_channel(&net.depth, net.width as usize, net.height as usize),
                net.width,
                net.height,
                &put(format!("{n}_net_active_depth.png")),
            )?;
            png::save_seg(&net.seg, net.width, net.height, &put(format!("{n}_net_seg.png")))?;
        }
        Ok(files)
    }

    /// Where each actor body goes: (x, y, z, yaw), NPCs then walkers.
    fn actor_poses(&self) -> Vec<[f64; 4]> {
        let net = &self.town.network;
        let curb = net.road.curb_height;
        let mut out = Vec::with_capacity(self.ids.npc_mocap.len() + self.ids.ped_mocap.len());
        for i in 0..self.ids.npc_mocap.len() {
            out.push(match self.actors.npcs.get(i) {
                Some(n) => [n.body.pos.x, n.body.pos.y, 0.0, n.body.yaw],
                None => [6.0 * i as f64, 0.0, actors::PARKED_Z, 0.0],
            });
        }
        for i in 0..self.ids.ped_mocap.len() {
            out.push(match self.actors.walkers.get(i) {
                Some(w) => {
                    let z = if net.area_at(w.body.pos, 0.0) == crate::town::query::Area::Sidewalk { curb } else { 0.0 };
                    [w.body.pos.x, w.body.pos.y, z, w.body.yaw]
                }
                None => [2.0 * i as f64, 10.0, actors::PARKED_Z, 0.0],
            });
        }
        out
    }

    /// Moves the actor bodies a fraction `f` of the way from `from` to `to`.
    fn place_actors(&mut self, f: f64, from: &[[f64; 4]], to: &[[f64; 4]]) {
        let ids: Vec<usize> = self.ids.npc_mocap.iter().chain(self.ids.ped_mocap.iter()).copied().collect();
        for (k, &mid) in ids.iter().enumerate() {
            let (a, b) = (from[k], to[k]);
            let yaw = a[3] + f * wrap_angle(b[3] - a[3]);
            self.data.mocap_pos_mut()[mid] = [a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2])];
            self.data.mocap_quat_mut()[mid] = [(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()];
        }
    }

    /// Adds this physics step's ego contacts to the impulse totals and marks the actors
    /// the car touched.
    fn account_contacts(&mut self) {
        let v = self.velocity();
        let ego_v = v2(v[0], v[1]);
        let n = self.data.ffi().ncon as usize;
        for c in 0..n {
            let con = &self.data.contact()[c];
            let (g1, g2) = (con.geom1 as usize, con.geom2 as usize);
            let (o1, o2) = (self.ids.owner[g1], self.ids.owner[g2]);
            let other = match (o1, o2) {
                (Owner::Ego, o) | (o, Owner::Ego) if o != Owner::Ego => o,
                _ => continue,
            };
            let other_v = match other {
                Owner::Ground => continue,
                Owner::Npc(i) => self.actors.npcs.get(i).map_or(V2::default(), |a| a.body.velocity()),
                Owner::Ped(i) => self.actors.walkers.get(i).map_or(V2::default(), |a| a.body.velocity()),
                _ => V2::default(),
            };
            if (ego_v - other_v).len() < MIN_COLLISION_SPEED {
                continue;
            }
            let f = self.data.contact_force(c)[0].abs() * PHYSICS_DT;
            match other {
                Owner::Npc(i) => {
                    self.impulses.vehicles += f;
                    if let Some(a) = self.actors.npcs.get_mut(i) {
                        a.hit = true;
                    }
                }
                Owner::Ped(i) => {
                    self.impulses.pedestrians += f;
                    if let Some(a) = self.actors.walkers.get_mut(i) {
                        a.hit = true;
                    }
                }
                _ => self.impulses.other += f,
            }
        }
    }

    /// Applies `control` (clamped; NaN refused by the caller, see `Control::sanitised`)
    /// for one 100 ms control step.
    pub fn step(&mut self, control: Control) -> Result<(), Divergence> {
        let c = control.sanitised().unwrap_or_default();
        self.control = c;
        let (l, r) = self.params.steer_angles(c.steer as f64);
        // Actors decide on the state at the start of the step, then glide there.
        let from = std::mem::take(&mut self.placed);
        if !self.actors.npcs.is_empty() || !self.actors.walkers.is_empty() {
            let ego = self.ego_body();
            let t = self.time();
            let taken = self.ego_occupancy();
            self.actors.step(&self.town.network, t, ego, &taken, CONTROL_DT);
        }
        let to = self.actor_poses();
        for k in 0..SUBSTEPS {
            self.place_actors((k + 1) as f64 / SUBSTEPS as f64, &from, &to);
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
            self.account_contacts();
        }
        self.placed = to;
        self.frame += 1;
        self.fractions = self.town.network.footprint_fractions(&self.footprint());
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
            fractions: self.fractions,
            collision: self.impulses,
        }
    }
}
