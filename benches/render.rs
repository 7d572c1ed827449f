//! The renderer's cost per frame on this machine, with and without scene culling
//! (`Renderer::set_culling`), in a sun weather with and without its shadow map and in
//! heavy rain: the centre camera's 200 x 88 RGB + depth network view, and the three
//! cameras, along a driven stretch of road with collect's traffic. Whole and culled
//! runs alternate in short blocks, so a busy machine slows both alike.
//! `cargo bench --bench render [-- TOWN [STEPS]]` (default town2, 200 steps). Prints
//! one line per figure and the mean share of the scene's geoms the cull keeps.

use mjdrive::actors::TrafficCounts;
use mjdrive::sensors::camera::CameraMount;
use mjdrive::sensors::render::{View, Want};
use mjdrive::town::Town;
use mjdrive::world::{Control, Weather, World};
use std::sync::Arc;
use std::time::Instant;

fn main() {
    let pins = mjdrive::provenance::pin_kernels();
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let town = args.first().map_or("town2", |s| s.as_str()).to_string();
    let steps: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(200);
    let town = Arc::new(Town::resolve(&town).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        std::process::exit(1)
    }));
    let cams = CameraMount::protocol_set();
    let traffic = TrafficCounts { vehicles: 30, pedestrians: 50 };
    let noon = Weather::by_id(1).expect("preset 1 exists");
    let cases =
        [("sun, shadows", noon), ("sun, no shadows", noon.shadowed(false)), ("heavy rain", Weather::by_id(6).expect("preset 6 exists"))];
    println!("town {}, {steps} frames per figure, machine: {} (pins: {pins:?})", town.name, mjdrive::provenance::machine());
    for (label, weather) in cases {
        for cameras in [1, 3] {
            let mut w = World::with_traffic(town.clone(), weather, cams.clone(), traffic).expect("world");
            let mut r = [w.renderer().expect("renderer"), w.renderer().expect("renderer")];
            r[1].set_culling(false);
            let mut secs = [0.0f64; 2];
            let p = w.pose(3).expect("pose 3");
            w.reset_episode(p, 0, traffic);
            // Blocks of 10 frames, each rendered by both renderers, the first of them alternating.
            for block in 0..steps.div_ceil(10) {
                for _ in 0..10 {
                    let _ = w.step(Control { throttle: 0.4, steer: 0.0, brake: 0.0 });
                    for j in 0..2 {
                        let k = (j + block) % 2;
                        let t = Instant::now();
                        for c in 0..cameras {
                            std::hint::black_box(w.render(&mut r[k], c, View::Network, Want::RGBD).expect("render"));
                        }
                        secs[k] += t.elapsed().as_secs_f64();
                    }
                }
            }
            let frames = (steps.div_ceil(10) * 10) as f64;
            let (g0, g1) = r[0].geoms_seen;
            println!(
                "{label:16} {cameras} camera(s): whole {:7.1} frames/s, culled {:7.1} frames/s (x{:.2}); cull keeps {:.0}% of {:.0} geoms",
                frames / secs[1],
                frames / secs[0],
                secs[1] / secs[0],
                100.0 * g1 as f64 / g0.max(1) as f64,
                g0 as f64 / (frames * cameras as f64)
            );
        }
    }
}
