//! `bench`: the command line over the mjdrive library. Flags are documented here, once;
//! `bench --help` shows them.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mjdrive::town::Town;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "bench", version, about = "mjdrive: a headless closed-loop driving benchmark on MuJoCo")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Drive the ego car with fixed controls and print its trajectory (one line per 100 ms).
    Drive {
        #[command(flatten)]
        at: WorldArgs,
        /// Control steps (10 per simulated second).
        #[arg(long, default_value_t = 100)]
        steps: u64,
        /// Steer in [-1, 1]; positive steers right (CARLA/CIL convention).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        steer: f32,
        /// Throttle in [0, 1].
        #[arg(long, default_value_t = 0.5)]
        throttle: f32,
        /// Brake in [0, 1].
        #[arg(long, default_value_t = 0.0)]
        brake: f32,
    },
    /// Render every camera at a start pose: full 800x600 RGB, depth (16-bit mm PNG and an
    /// 8-bit preview), segmentation, and the 200x88 network views (with active depth).
    Render {
        #[command(flatten)]
        at: WorldArgs,
        /// Cameras to render (comma-separated): center, left, right.
        #[arg(long, default_value = "center,left,right", value_delimiter = ',')]
        cameras: Vec<String>,
        /// Output folder.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Throughput on this machine: physics-only control steps/s and camera frames/s
    /// (a benchmark; tests never time anything).
    Perf {
        /// Town name or path to a town .toml file.
        #[arg(long, default_value = "town1")]
        town: String,
        /// Control steps timed per figure.
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Print one JSON object (keys: physics_steps_per_s, center_rgbd_200x88_fps,
        /// three_cams_rgbd_200x88_fps, center_rgbd_800x600_fps, three_cams_all_200x88_fps,
        /// machine, town, steps).
        #[arg(long)]
        json: bool,
    },
    /// Inspect a town: figures, bird-view map, MJCF model.
    Town {
        #[command(subcommand)]
        cmd: TownCmd,
    },
}

/// Where a world command runs: town, weather and start pose.
#[derive(clap::Args)]
struct WorldArgs {
    /// Town name or path to a town .toml file.
    #[arg(long)]
    town: String,
    /// Weather preset id (1, 3, 6, 8, 4, 14).
    #[arg(long, default_value_t = 1)]
    weather: u32,
    /// Start pose index: the midpoint of road lane N, heading along it.
    #[arg(long, default_value_t = 0)]
    pose: usize,
}

impl WorldArgs {
    /// The world with the car reset at the start pose.
    fn world(&self, cameras: Vec<mjdrive::sensors::camera::CameraMount>) -> Result<mjdrive::world::World> {
        let t = std::sync::Arc::new(Town::resolve(&self.town)?);
        let w = mjdrive::world::Weather::by_id(self.weather)?;
        let mut world = mjdrive::world::World::new(t, w, cameras)?;
        let p = world.pose(self.pose)?;
        world.reset(p);
        Ok(world)
    }
}

#[derive(Subcommand)]
enum TownCmd {
    /// Road km, junctions, lane km and geom count; with --json one JSON object.
    Stats {
        /// Town name (a file in towns/, e.g. town1) or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Print one JSON object (keys: road_km, lane_km, junctions, t_junctions, corners,
        /// roads, lanes, traffic_lights, buildings, trees, geoms).
        #[arg(long)]
        json: bool,
    },
    /// Draw a bird-view PNG: lanes, markings, sidewalks, junction ids, traffic lights.
    Map {
        /// Town name or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Output PNG.
        #[arg(short, long)]
        out: PathBuf,
        /// Pixels per metre.
        #[arg(long, default_value_t = 3.0)]
        scale: f64,
    },
    /// Write the town's MJCF model (checked by compiling it in MuJoCo first).
    Mjcf {
        /// Town name or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Output XML.
        #[arg(short, long)]
        out: PathBuf,
    },
}

fn main() {
    if let Err(e) = run(Cli::parse()) {
        // One line: the chain of contexts, outermost first.
        let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
        eprintln!("error: {}", msg.join(": "));
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Town { cmd } => town(cmd),
        Cmd::Perf { town, steps, json } => {
            anyhow::ensure!(steps > 0, "--steps must be at least 1");
            let p = mjdrive::perf::run(std::sync::Arc::new(Town::resolve(&town)?), steps)?;
            if json {
                println!("{}", serde_json::to_string(&p)?);
            } else {
                println!("machine                          {}", p.machine);
                println!("town / steps                     {} / {}", p.town, p.steps);
                println!("physics only                     {:8.0} control steps/s (10 physics steps each)", p.physics_steps_per_s);
                println!("centre RGB+depth 200x88          {:8.1} frames/s (physics included)", p.center_rgbd_200x88_fps);
                println!("3 cameras RGB+depth 200x88       {:8.1} frames/s", p.three_cams_rgbd_200x88_fps);
                println!("3 cameras RGB+depth+seg 200x88   {:8.1} frames/s", p.three_cams_all_200x88_fps);
                println!("centre RGB+depth 800x600         {:8.1} frames/s", p.center_rgbd_800x600_fps);
            }
            Ok(())
        }
        Cmd::Render { at, cameras, out } => render(&at, &cameras, &out),
        Cmd::Drive { at, steps, steer, throttle, brake } => {
            let mut world = at.world(vec![])?;
            let c = mjdrive::world::Control { steer, throttle, brake };
            anyhow::ensure!(c.sanitised() == Some(c), "controls out of range: steer {steer} must be in [-1, 1], throttle {throttle} and brake {brake} in [0, 1]");
            println!("frame\ttime_s\tx_m\ty_m\tyaw_deg\tspeed_kmh");
            for _ in 0..steps {
                let r = world.step(c);
                let m = world.measurements();
                println!("{}\t{:.1}\t{:.3}\t{:.3}\t{:.2}\t{:.2}", m.frame, m.time, m.pos[0], m.pos[1], m.yaw.to_degrees(), m.forward_speed * 3.6);
                if let Err(e) = r {
                    anyhow::bail!("episode failed: {e}");
                }
            }
            Ok(())
        }
    }
}

fn town(cmd: TownCmd) -> Result<()> {
    match cmd {
        TownCmd::Stats { town, json } => {
            let t = Town::resolve(&town)?;
            let s = t.stats();
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                println!("town            {} ({})", s.name, t.spec.name);
                println!("road length     {:.3} km (node-to-node centrelines)", s.road_km);
                println!("lane length     {:.3} km (all lane centrelines, connectors included)", s.lane_km);
                println!("junctions       {} ({} T-junctions), {} corners", s.junctions, s.t_junctions, s.corners);
                println!("roads / lanes   {} / {}", s.roads, s.lanes);
                println!("traffic lights  {}", s.traffic_lights);
                println!("buildings       {}, vegetation {}", s.buildings, s.trees);
                println!("geoms           {}", s.geoms);
            }
        }
        TownCmd::Map { town, out, scale } => {
            anyhow::ensure!(scale.is_finite() && scale > 0.0 && scale <= 20.0, "--scale must be in (0, 20], got {scale}");
            let t = Town::resolve(&town)?;
            let cv = t.map_canvas(scale);
            cv.img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({}x{})", out.display(), cv.img.width(), cv.img.height());
        }
        TownCmd::Mjcf { town, out } => {
            let t = Town::resolve(&town)?;
            let (xml, geoms) = t.to_mjcf();
            let model = mjdrive::sim::compile(&xml, &t.source)?;
            write_atomic(&out, xml.as_bytes())?;
            println!("wrote {} ({} geoms, compiled: ngeom = {})", out.display(), geoms, model.ffi().ngeom);
        }
    }
    Ok(())
}

fn render(at: &WorldArgs, cameras: &[String], out: &std::path::Path) -> Result<()> {
    use mjdrive::sensors::{camera::CameraMount, depth, png, render::*};
    let all = CameraMount::protocol_set();
    let mounts: Vec<CameraMount> = cameras
        .iter()
        .map(|n| all.iter().find(|m| &m.name == n).cloned().ok_or_else(|| anyhow::anyhow!("--cameras: unknown camera '{n}' (center, left, right)")))
        .collect::<Result<_>>()?;
    let mut world = at.world(mounts.clone())?;
    // Let the car settle on its springs before taking pictures.
    for _ in 0..5 {
        world.step(mjdrive::world::Control::default())?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut r = Renderer::new(&world.model, world.weather.fog_end > 0.0)?;
    for (i, m) in mounts.iter().enumerate() {
        let n = &m.name;
        let full = r.render(&mut world.data, i, View::Full { width: 800, height: 600 }, Want::ALL, m)?;
        png::save_rgb(&full, &out.join(format!("{n}_rgb.png")))?;
        png::save_depth_mm(&full.depth, 800, 600, &out.join(format!("{n}_depth_mm.png")))?;
        png::save_depth_preview(&full.depth, 800, 600, &out.join(format!("{n}_depth_preview.png")))?;
        png::save_seg(&full.seg, 800, 600, &out.join(format!("{n}_seg.png")))?;
        let net = r.render(&mut world.data, i, View::Network, Want::ALL, m)?;
        png::save_rgb(&net, &out.join(format!("{n}_net_rgb.png")))?;
        png::save_depth_mm(&net.depth, net.width, net.height, &out.join(format!("{n}_net_depth_mm.png")))?;
        let active = depth::active_depth(&net.depth, net.width as usize, net.height as usize);
        png::save_gray(&depth::to_channel(&active), net.width, net.height, &out.join(format!("{n}_net_active_depth.png")))?;
        png::save_seg(&net.seg, net.width, net.height, &out.join(format!("{n}_net_seg.png")))?;
    }
    println!("wrote {} cameras to {}", mounts.len(), out.display());
    Ok(())
}

/// Writes via a temporary file and rename, so a killed run never leaves half a file.
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}
