//! The renderer's cost per frame on this machine, with and without scene culling
//! (`Renderer::set_culling`), in a sun weather with and without its shadow map and in
//! heavy rain: the centre camera's 200 x 88 RGB + depth network view, and the three
//! cameras, along a driven stretch of road with collect's traffic. Whole and culled
//! runs alternate in short blocks, so a busy machine slows both alike.
//! Then the shadow pass alone: the sun weather's centre camera (network view, culled)
//! with shadow maps of other sizes and boxes of other extents against today's
//! (`world::SHADOW_SIZE` texels over +-17.5 m; the second is the 1024 over +-35 m drawn
//! before 2026-12-23), all rendered at every frame in rotating
//! order, with how far each one's pixels are from today's.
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
    shadow_pass(&town, &cams, traffic, noon, steps);
}

/// Frames/s of the centre camera's RGB + depth network view in `sun` with each shadow
/// map (texels a side, box half-width in m), the first today's, and each one's distance
/// from the first's pixels: the mean absolute difference over RGB (0-255) and the share
/// of pixels with a channel more than 16 levels off.
fn shadow_pass(town: &Arc<Town>, cams: &[CameraMount], traffic: TrafficCounts, sun: Weather, steps: usize) {
    let size = mjdrive::world::SHADOW_SIZE;
    let maps: [(u32, f32); 5] = [(size, 17.5), (1024, 35.0), (size / 2, 17.5), (size, 35.0), (size / 2, 8.75)];
    let mut w = World::with_traffic(town.clone(), sun, cams.to_vec(), traffic).expect("world");
    let mut rs: Vec<_> = maps
        .iter()
        .map(|&(texels, half)| {
            let mut r = w.renderer_with_shadow_size(texels).expect("renderer");
            r.set_shadow_clip_m(half);
            r
        })
        .collect();
    assert!((w.renderer().expect("renderer").shadow_clip_m() - 17.5).abs() < 1e-3, "today's box is +-17.5 m");
    let n = maps.len();
    let (mut secs, mut abs, mut far, mut px) = (vec![0.0f64; n], vec![0.0f64; n], vec![0u64; n], 0u64);
    let p = w.pose(3).expect("pose 3");
    w.reset_episode(p, 0, traffic);
    for frame in 0..steps {
        let _ = w.step(Control { throttle: 0.4, steer: 0.0, brake: 0.0 });
        let mut rgb: Vec<Vec<u8>> = vec![vec![]; n];
        for j in 0..n {
            let k = (j + frame) % n;
            let t = Instant::now();
            rgb[k] = std::hint::black_box(w.render(&mut rs[k], 0, View::Network, Want::RGBD).expect("render")).rgb;
            secs[k] += t.elapsed().as_secs_f64();
        }
        for k in 0..n {
            for (a, b) in rgb[0].chunks_exact(3).zip(rgb[k].chunks_exact(3)) {
                let d = [0, 1, 2].map(|c| (a[c] as i32 - b[c] as i32).abs());
                abs[k] += d.iter().sum::<i32>() as f64 / 3.0;
                far[k] += d.iter().any(|&x| x > 16) as u64;
            }
        }
        px += (rgb[0].len() / 3) as u64;
    }
    for (k, (texels, half)) in maps.iter().enumerate() {
        println!(
            "shadow map {texels:5} texels over +-{half:4.1} m: {:7.1} frames/s (x{:.2}); pixels off today's: mean {:.2} levels, {:.2}% by more than 16",
            steps as f64 / secs[k],
            secs[0] / secs[k],
            abs[k] / px as f64,
            100.0 * far[k] as f64 / px as f64
        );
    }
}
