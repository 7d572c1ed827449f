//! `bench drive`: one episode of any driver on random route N of a town, with or without
//! the suite's dynamic traffic and with optional noise, recorded to a folder
//! (`frames.csv`, `episode.json`, `map.png`, and camera frames every K frames).

use crate::actors::TrafficCounts;
use crate::agents::noise::{NoiseKind, Noiser, Noisy};
use crate::agents::spec::{AgentOptions, AgentSpec};
use crate::episode::{self, EpisodeResult, EpisodeSpec, FrameSample};
use crate::sensors::rig::{ImageKinds, Rig};
use crate::store::write_atomic;
use crate::town::Town;
use crate::world::{Weather, World};
use std::path::PathBuf;
use std::sync::Arc;

/// Shortest random route (m).
pub const MIN_ROUTE: f64 = 100.0;

#[derive(Debug, Clone)]
pub struct DriveRequest {
    pub town: String,
    pub weather: u32,
    pub route: u64,
    /// None: no traffic; Some: these counts.
    pub traffic: TrafficCounts,
    /// Episode seed (traffic, lights, noise).
    pub seed: u64,
    pub noise: NoiseKind,
    pub agent: AgentSpec,
    pub options: AgentOptions,
    pub record: Option<PathBuf>,
    /// With `record`: the centre camera's 200x88 RGB every K frames.
    pub frames_every: Option<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    #[error("{0}")]
    Msg(String),
    #[error(transparent)]
    Town(#[from] crate::town::TownError),
    #[error(transparent)]
    World(#[from] crate::world::WorldError),
    #[error(transparent)]
    Run(#[from] super::runner::RunError),
    #[error(transparent)]
    Episode(#[from] episode::EpisodeError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error(transparent)]
    Sensor(#[from] crate::sensors::render::SensorError),
}

pub struct DriveOutcome {
    pub town: String,
    pub spec: EpisodeSpec,
    pub result: EpisodeResult,
    pub km: f64,
}

pub fn drive(req: &DriveRequest) -> Result<DriveOutcome, DriveError> {
    if req.frames_every == Some(0) {
        return Err(DriveError::Msg("--frames-every must be at least 1".into()));
    }
    if req.frames_every.is_some() && req.record.is_none() {
        return Err(DriveError::Msg("--frames-every needs --record DIR".into()));
    }
    let town = Arc::new(Town::resolve(&req.town)?);
    let inner = super::runner::make_agent(&req.agent, &req.options)?;
    let mut agent = Noisy::new(inner, Noiser::new(req.noise, req.seed));
    let frames_rig = if req.frames_every.is_some() { Rig::centre(ImageKinds { rgb: true, ..ImageKinds::NONE }) } else { Rig::none() };
    let rig = crate::agents::Agent::rig(&agent).union(&frames_rig);
    let mounts = rig.mounts().map_err(|e| DriveError::Msg(e.to_string()))?;
    let weather = Weather::by_id(req.weather).map_err(|e| DriveError::Msg(e.to_string()))?;
    let mut world = World::with_traffic(town.clone(), weather, mounts, req.traffic)?;
    let r = crate::plan::random_route(&town, req.route, MIN_ROUTE);
    let spec = EpisodeSpec::new(r.start, r.goal, req.traffic, req.seed);
    let mut renderer = if rig.is_empty() { None } else { Some(world.renderer()?) };
    if let Some(dir) = &req.record {
        std::fs::create_dir_all(dir).map_err(|e| DriveError::Msg(format!("creating {}: {e}", dir.display())))?;
    }
    let mut frame_err: Option<String> = None;
    let mut save = |f: &FrameSample| -> std::ops::ControlFlow<String> {
        if let (Some(dir), Some(k), Some(c)) = (&req.record, req.frames_every, f.cameras.iter().find(|c| c.camera == "center"))
            && f.record.frame.is_multiple_of(k)
            && let Err(e) = crate::sensors::png::save_rgb(
                &c.images.rgb,
                c.images.width,
                c.images.height,
                &dir.join(format!("frame_{:05}.png", f.record.frame)),
            )
        {
            frame_err.get_or_insert(e.to_string());
        }
        std::ops::ControlFlow::Continue(())
    };
    let sink: Option<&mut episode::FrameSink> = if req.frames_every.is_some() { Some(&mut save) } else { None };
    let result = episode::run(&mut world, &mut agent, &spec, renderer.as_mut(), &frames_rig, sink)?;
    if let Some(e) = frame_err {
        return Err(DriveError::Msg(format!("saving camera frames: {e}")));
    }
    let km = crate::episode::metrics::km_driven(&result.log);
    if let Some(dir) = &req.record {
        write_atomic(&dir.join("frames.csv"), episode::frames_csv(&result.log).as_bytes())?;
        let summary = serde_json::json!({"town": town.name, "weather": req.weather, "route": req.route, "agent": req.agent.to_string(), "noise": req.noise, "spec": spec, "result": result, "km": km});
        write_atomic(&dir.join("episode.json"), serde_json::to_string_pretty(&summary).unwrap_or_default().as_bytes())?;
        let mut cv = town.map_canvas(2.0);
        super::plot::draw_trajectory(&mut cv, &result.log);
        let png = dir.join("map.png");
        cv.img.save(&png).map_err(|e| DriveError::Msg(format!("writing {}: {e}", png.display())))?;
    }
    Ok(DriveOutcome { town: town.name.clone(), spec, result, km })
}
