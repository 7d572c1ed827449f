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
    /// Inspect a town: figures, bird-view map, MJCF model.
    Town {
        #[command(subcommand)]
        cmd: TownCmd,
    },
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

/// Writes via a temporary file and rename, so a killed run never leaves half a file.
fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))?;
    Ok(())
}
