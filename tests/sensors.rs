//! Cameras on the real renderer (OSMesa + MuJoCo), headless: metric depth, segmentation
//! classes, the network-view fast path, weather looks, and weather-independent physics.

mod common;

use mjdrive::sensors::camera::CameraMount;
use mjdrive::sensors::render::{Images, Renderer, View, Want, crop_and_resize};
use mjdrive::sensors::seg::SegClass;
use mjdrive::town::Town;
use mjdrive::world::{Control, Weather, World};
use std::sync::Arc;

fn town1() -> Arc<Town> {
    Arc::new(Town::resolve("town1").unwrap())
}

/// Town 1, pose 3: westbound in the middle of a 140 m straight, looking down the road.
fn world(weather: u32, cams: Vec<CameraMount>) -> World {
    let mut w = World::new(town1(), Weather::by_id(weather).unwrap(), cams).unwrap();
    let p = w.pose(3).unwrap();
    w.reset(p);
    for _ in 0..5 {
        w.step(Control::default()).unwrap();
    }
    w
}

#[test]
fn depth_of_a_wall_is_its_distance_along_the_axis() {
    // A camera 1.4 m up looking along +x at a wall whose face is at x = 12.5 m.
    let xml = r#"<mujoco><visual><global offwidth="800" offheight="600"/><quality shadowsize="0" offsamples="0"/></visual>
      <statistic extent="100" center="0 0 0"/><visual><map znear="0.001" zfar="10"/></visual>
      <worldbody><light directional="true" dir="0 0 -1"/>
        <geom type="plane" size="50 50 1" rgba="0.3 0.5 0.3 1"/>
        <geom type="box" pos="13 0 5" size="0.5 20 5" rgba="0.8 0.8 0.8 1"/>
        <camera name="c" pos="0 0 1.4" xyaxes="0 -1 0 0 0 1" fovy="60"/>
      </worldbody></mujoco>"#;
    let model = mjdrive::sim::compile(xml, "wall").unwrap();
    let mut data = model.make_data();
    data.forward();
    let mut r = Renderer::new(&model, false).unwrap();
    let mount = CameraMount::protocol("c", 0.0);
    let im = r.render(&mut data, 0, View::Full { width: 320, height: 240 }, Want::RGBD, &mount).unwrap();
    for (x, y) in [(160, 120), (20, 100), (300, 60), (160, 20)] {
        let d = im.depth[y * 320 + x];
        assert!((d - 12.5).abs() < 0.05, "depth at ({x}, {y}) = {d}");
    }
    // The floor near the bottom of the image is closer than the wall.
    assert!(im.depth[239 * 320 + 160] < 5.0);
}

fn share(seg: &[u8], w: usize, rows: std::ops::Range<usize>, cols: std::ops::Range<usize>, class: SegClass) -> f64 {
    let mut n = 0;
    let mut hit = 0;
    for y in rows {
        for x in cols.clone() {
            n += 1;
            hit += (seg[y * w + x] == class as u8) as usize;
        }
    }
    hit as f64 / n as f64
}

#[test]
fn segmentation_down_the_road_has_road_below_and_lane_limits_beside() {
    let mount = CameraMount::protocol("center", 0.0);
    let mut w = world(1, vec![mount.clone()]);
    let mut r = Renderer::new(&w.model, false).unwrap();
    let im = r.render(&mut w.data, 0, View::Full { width: 800, height: 600 }, Want::ALL, &mount).unwrap();
    let s = &im.seg;
    // Bottom centre-right: our lane (road surface).
    assert!(share(s, 800, 500..600, 420..560, SegClass::Road) > 0.9);
    // The double centre line crosses the bottom rows left of centre, and the sidewalk
    // fills the bottom-right corner: both are lane limits.
    let lim_left = share(s, 800, 560..600, 0..400, SegClass::LaneLimit);
    assert!(lim_left > 0.01 && lim_left < 0.5, "centre line share {lim_left}");
    assert!(share(s, 800, 300..330, 760..800, SegClass::LaneLimit) > 0.5, "sidewalk on the right");
    // Sky and buildings above the horizon.
    assert!(share(s, 800, 0..100, 0..800, SegClass::Other) > 0.99);
    assert!(!s.contains(&(SegClass::Pedestrian as u8)));
    // RGB agrees: the road is darker than the sky.
    let lum = |y: usize, x: usize| im.rgb[(y * 800 + x) * 3..(y * 800 + x) * 3 + 3].iter().map(|&v| v as f64).sum::<f64>();
    assert!(lum(580, 480) < lum(20, 400));
}

fn mean_abs(a: &[u8], b: &[u8]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).abs()).sum::<f64>() / a.len() as f64
}

#[test]
fn network_view_fast_path_matches_crop_and_resize() {
    for cam in CameraMount::protocol_set() {
        let mut w = world(1, vec![cam.clone()]);
        let mut r = Renderer::new(&w.model, false).unwrap();
        let full = r.render(&mut w.data, 0, View::Full { width: 800, height: 600 }, Want::ALL, &cam).unwrap();
        let slow = crop_and_resize(&full);
        let fast = r.render(&mut w.data, 0, View::Network, Want::ALL, &cam).unwrap();
        assert_eq!((fast.width, fast.height), (200, 88));
        let rgb = mean_abs(&fast.rgb, &slow.rgb);
        assert!(rgb < 8.0, "{}: mean |RGB difference| {rgb}", cam.name);
        let seg_agree = fast.seg.iter().zip(&slow.seg).filter(|(a, b)| a == b).count() as f64 / fast.seg.len() as f64;
        assert!(seg_agree > 0.97, "{}: segmentation agrees on {seg_agree}", cam.name);
        let mut rel: Vec<f64> =
            fast.depth.iter().zip(&slow.depth).filter(|(_, s)| **s < 100.0).map(|(f, s)| ((f - s) / s).abs() as f64).collect();
        rel.sort_by(f64::total_cmp);
        let med = rel[rel.len() / 2];
        assert!(med < 0.02, "{}: median relative depth error {med}", cam.name);
        // A wrong principal offset would shift the horizon: compare where the road starts.
        let road_rows = |im: &Images| (0..88).find(|&y| im.seg[y * 200 + 100] == SegClass::Road as u8).unwrap();
        assert!((road_rows(&fast) as i32 - road_rows(&slow) as i32).abs() <= 1, "{}", cam.name);
    }
}

fn stats(im: &Images) -> (f64, f64) {
    let lum: Vec<f64> = im.rgb.chunks_exact(3).map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64).collect();
    let mean = lum.iter().sum::<f64>() / lum.len() as f64;
    let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len() as f64;
    (mean, var.sqrt())
}

#[test]
fn every_pair_of_weathers_looks_different_and_drives_the_same() {
    let mount = CameraMount::protocol("center", 0.0);
    let mut looks = vec![];
    let mut states = vec![];
    for wid in [1, 3, 6, 8, 4, 14] {
        let weather = Weather::by_id(wid).unwrap();
        let mut w = world(wid, vec![mount.clone()]);
        let mut r = Renderer::new(&w.model, weather.fog_end > 0.0).unwrap();
        let im = r.render(&mut w.data, 0, View::Network, Want::RGBD, &mount).unwrap();
        let mean_rgb: Vec<f64> =
            (0..3).map(|c| im.rgb.iter().skip(c).step_by(3).map(|&v| v as f64).sum::<f64>() / (200.0 * 88.0)).collect();
        looks.push((wid, mean_rgb, stats(&im)));
        for i in 0..30 {
            w.step(Control { steer: 0.1 * ((i % 7) as f32 - 3.0) / 3.0, throttle: 0.6, brake: 0.0 }).unwrap();
        }
        states.push(w.data.qpos().iter().map(|v| v.to_bits()).collect::<Vec<u64>>());
    }
    for i in 0..looks.len() {
        for j in i + 1..looks.len() {
            let (a, b) = (&looks[i], &looks[j]);
            let colour: f64 = (0..3).map(|c| (a.1[c] - b.1[c]).abs()).sum();
            let contrast = (a.2.1 - b.2.1).abs();
            assert!(
                colour > 6.0 || contrast > 4.0,
                "weathers {} and {} look alike: colour diff {colour:.1}, contrast diff {contrast:.1}",
                a.0,
                b.0
            );
        }
        assert!(states[i] == states[0], "weather {} changed the physics", looks[i].0);
    }
}

#[test]
fn rain_is_drawn_but_segmentation_ignores_the_weather() {
    let mount = CameraMount::protocol("center", 0.0);
    let grab = |wid: u32| {
        let weather = Weather::by_id(wid).unwrap();
        let mut w = world(wid, vec![mount.clone()]);
        let mut r = Renderer::new(&w.model, weather.fog_end > 0.0).unwrap();
        r.render(&mut w.data, 0, View::Network, Want::ALL, &mount).unwrap()
    };
    let (clear, rain) = (grab(1), grab(6));
    assert!(rain.seg == clear.seg, "segmentation changed with the weather");
    assert!(mean_abs(&rain.rgb, &clear.rgb) > 5.0);
    let w = world(1, vec![mount.clone()]);
    assert!(w.model.name_to_id(mujoco_rs::prelude::MjtObjBase::mjOBJ_BODY, "rain").is_none());
    // Streaks: the pixels rain changes against the same weather without it, at 800x600;
    // heavy rain (6) draws well over twice as many as soft rain (14).
    let streaked = |wid: u32| {
        let render = |weather: Weather| {
            let mut w = world_at(weather, 3, vec![mount.clone()]);
            let mut r = Renderer::new(&w.model, weather.fog_end > 0.0).unwrap();
            r.render(&mut w.data, 0, View::Full { width: 800, height: 600 }, Want::ALL, &mount).unwrap()
        };
        let weather = Weather::by_id(wid).unwrap();
        let (wet, dry) = (render(weather), render(Weather { rain: 0.0, ..weather }));
        assert!(wet.seg == dry.seg && wet.depth == dry.depth, "rain changed the classes or the depth");
        wet.rgb.chunks_exact(3).zip(dry.rgb.chunks_exact(3)).filter(|(a, b)| (lum(a) - lum(b)).abs() > 4.0).count()
    };
    let (heavy, soft) = (streaked(6), streaked(14));
    assert!(soft > 500 && heavy > 2 * soft, "streak pixels: heavy {heavy}, soft {soft}");
}

#[test]
fn the_ego_car_never_appears_in_its_own_cameras() {
    // No traffic: any vehicle pixel would be the ego's own bodywork, which the side
    // cameras showed in their bottom corners before its geoms were hidden.
    let mut w = world(1, CameraMount::protocol_set());
    let mut r = Renderer::new(&w.model, false).unwrap();
    for (i, m) in CameraMount::protocol_set().iter().enumerate() {
        for view in [View::Full { width: 800, height: 600 }, View::Network] {
            let im = r.render(&mut w.data, i, view, Want::ALL, m).unwrap();
            assert!(!im.seg.contains(&(SegClass::Vehicle as u8)), "camera {} sees a vehicle in an empty town", m.name);
        }
    }
    // It still collides: the staged collisions in tests/episodes.rs drive it into cars,
    // walkers and buildings.
}

/// A world at `pose` of town 1 in `weather` (as given: a preset or a variation of one).
fn world_at(weather: Weather, pose: usize, cams: Vec<CameraMount>) -> World {
    let mut w = World::new(town1(), weather, cams).unwrap();
    let p = w.pose(pose).unwrap();
    w.reset(p);
    for _ in 0..5 {
        w.step(Control::default()).unwrap();
    }
    w
}

fn lum(p: &[u8]) -> f64 {
    0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64
}

/// The pixels of road and lane markings: where the buildings' shadows fall.
fn ground(im: &Images) -> Vec<usize> {
    (0..im.seg.len()).filter(|&i| im.seg[i] == SegClass::Road as u8 || im.seg[i] == SegClass::LaneLimit as u8).collect()
}

/// How many of `pixels` are more than 15 luminance levels lighter in `a` than in `b`.
fn lighter(a: &Images, b: &Images, pixels: &[usize]) -> usize {
    pixels.iter().filter(|&&i| lum(&a.rgb[3 * i..3 * i + 3]) - lum(&b.rgb[3 * i..3 * i + 3]) > 15.0).count()
}

/// Luminance spread (standard deviation) of the pixels of one class.
fn spread(im: &Images, class: SegClass) -> f64 {
    let l: Vec<f64> = im.rgb.chunks_exact(3).zip(&im.seg).filter(|(_, s)| **s == class as u8).map(|(p, _)| lum(p)).collect();
    let m = l.iter().sum::<f64>() / l.len().max(1) as f64;
    (l.iter().map(|v| (v - m).powi(2)).sum::<f64>() / l.len().max(1) as f64).sqrt()
}

#[test]
fn facades_show_rows_of_windows_and_the_asphalt_has_grain() {
    let mount = CameraMount::protocol("center", 0.0);
    let mut w = world(1, vec![mount.clone()]);
    let mut r = w.renderer().unwrap();
    let im = w.render(&mut r, 0, View::Full { width: 400, height: 300 }, Want::ALL).unwrap();
    // The buildings beside the road (class "other" above the horizon): windows, frames
    // and floor bands, not one flat colour per facade.
    let mut upper = im.clone();
    let half = (upper.width * upper.height / 2) as usize;
    upper.seg[half..].fill(255);
    let facade = spread(&upper, SegClass::Other);
    assert!(facade > 25.0, "facade luminance spread {facade:.1}: windows expected");
    // Asphalt: grain and patches, but far less contrast than the facades.
    let road = spread(&im, SegClass::Road);
    assert!(road > 2.0 && road < facade, "road spread {road:.1}");
}

#[test]
fn the_sun_casts_shadows_in_the_sun_weathers_and_depth_and_classes_do_not_change() {
    let sunny: Vec<u32> = mjdrive::world::weather::PRESETS.iter().filter(|w| w.shadows).map(|w| w.id).collect();
    assert_eq!(sunny, vec![1, 3, 8], "clear noon, clear after rain and clear sunset have sun");
    let mount = CameraMount::protocol("center", 0.0);
    // Town 1, pose 4 at noon: the buildings' shadows fall across the road.
    let grab = |weather: Weather| {
        let mut w = world_at(weather, 4, vec![mount.clone()]);
        let mut r = Renderer::new(&w.model, weather.fog_end > 0.0).unwrap();
        r.render(&mut w.data, 0, View::Network, Want::ALL, &mount).unwrap()
    };
    let noon = Weather::by_id(1).unwrap();
    let (lit, unlit) = (grab(noon), grab(noon.shadowed(false)));
    let ground = ground(&lit);
    let darker = lighter(&unlit, &lit, &ground);
    assert!(darker * 10 > ground.len(), "{darker} of {} ground pixels in shadow", ground.len());
    assert!(lit.seg == unlit.seg && lit.depth == unlit.depth, "shadows changed the classes or the depth");
    // Textures, wetness, shadows and fog are looks only: wet cloudy noon (no sun) has the
    // same depth and classes as clear noon at the same pose.
    let cloudy = grab(Weather::by_id(4).unwrap());
    assert!(cloudy.seg == lit.seg && cloudy.depth == lit.depth, "the weather changed the classes or the depth");
    assert!(mean_abs(&cloudy.rgb, &lit.rgb) > 5.0);
}

/// A driver sees what the collection recorded: a camera's colour and depth images do not
/// depend on what else the renderer drew before them (the other cameras, segmentation
/// passes), in the sun (shadow map), heavy rain (streaks and fog) and at sunset. The
/// collection draws every image of the three cameras; an EF driver the centre camera's
/// RGB and depth alone.
#[test]
fn a_cameras_image_does_not_depend_on_the_other_images_drawn_in_the_frame() {
    let cams = CameraMount::protocol_set();
    let traffic = mjdrive::actors::TrafficCounts { vehicles: 30, pedestrians: 50 };
    for wid in [1, 6, 8] {
        let mut w = World::with_traffic(town1(), Weather::by_id(wid).unwrap(), cams.clone(), traffic).unwrap();
        let (mut collect, mut drive) = (w.renderer().unwrap(), w.renderer().unwrap());
        let p = w.pose(3).unwrap();
        w.reset_episode(p, 3, traffic);
        for step in 0..30 {
            w.step(Control { throttle: 0.5, ..Control::default() }).unwrap();
            if step % 10 != 9 {
                continue;
            }
            let recorded: Vec<Images> = (0..cams.len()).map(|i| w.render(&mut collect, i, View::Network, Want::ALL).unwrap()).collect();
            let seen = w.render(&mut drive, 0, View::Network, Want::RGBD).unwrap();
            let differ = seen.rgb.iter().zip(&recorded[0].rgb).filter(|(a, b)| a != b).count();
            assert!(
                differ == 0 && seen.depth == recorded[0].depth,
                "weather {wid}, step {step}: {differ} colour values differ (mean {:.2} levels) or the depth does",
                mean_abs(&seen.rgb, &recorded[0].rgb)
            );
        }
    }
}

/// The shadow pass's probes (`cargo bench --bench render`) draw with other shadow maps:
/// at Town 1's pose 4 at noon, a map of half the size still shades the road where
/// today's does, a box too small to hold the buildings leaves it lit, and no map draws
/// no shadow; depth and classes never change.
#[test]
fn shadow_maps_of_other_sizes_and_boxes_change_only_how_the_shadows_look() {
    let noon = Weather::by_id(1).unwrap();
    let mount = CameraMount::protocol("center", 0.0);
    let mut w = world_at(noon, 4, vec![mount.clone()]);
    let mut grab = |r: &mut Renderer| r.render(&mut w.data, 0, View::Network, Want::ALL, &mount).unwrap();
    let mut today = Renderer::new(&w.model, false).unwrap();
    assert!((today.shadow_clip_m() - 17.5).abs() < 1e-3, "the composed worlds' box is +-17.5 m: {}", today.shadow_clip_m());
    let lit = grab(&mut today);
    let half = grab(&mut Renderer::with_shadow_size(&w.model, false, mjdrive::world::SHADOW_SIZE / 2).unwrap());
    let none = grab(&mut Renderer::with_shadow_size(&w.model, false, 0).unwrap());
    let mut small = Renderer::new(&w.model, false).unwrap();
    small.set_shadow_clip_m(1.0);
    assert_eq!(small.shadow_clip_m(), 1.0);
    let small = grab(&mut small);
    for (name, im) in [("half", &half), ("none", &none), ("small", &small)] {
        assert!(im.seg == lit.seg && im.depth == lit.depth, "{name}: the shadow map changed the classes or the depth");
    }
    let ground = ground(&lit);
    let darker = |a: &Images, b: &Images| lighter(a, b, &ground);
    let shaded = darker(&none, &lit);
    assert!(shaded * 10 > ground.len(), "no map: {shaded} of {} ground pixels lighter than today's", ground.len());
    assert!(darker(&small, &lit) * 10 > ground.len(), "a 1 m box leaves lit the road that the 17.5 m one shades");
    // Half the texels: the same shadows with coarser edges.
    assert!(half.rgb != lit.rgb && mean_abs(&half.rgb, &lit.rgb) < 3.0, "half-size map: {:.2} levels off", mean_abs(&half.rgb, &lit.rgb));
    assert!(darker(&none, &half) * 10 > shaded * 9, "the half-size map shades {} of the {shaded} pixels", darker(&none, &half));
}

#[test]
fn furniture_and_parked_cars_are_drawn_solid_and_count_as_other() {
    let t = town1();
    assert!(
        t.props.lamps.len() > 50 && t.props.kerb_items.len() > 20 && t.props.boundaries.len() > 20 && t.props.parked.len() > 10,
        "{:?}",
        t.stats()
    );
    // The same town with the furniture taken away: buildings and trees stay where they are.
    let mut bare = (*t).clone();
    bare.props.lamps.clear();
    bare.props.kerb_items.clear();
    bare.props.boundaries.clear();
    bare.props.parked.clear();
    bare.props.parking_strips.clear();
    let mount = CameraMount::protocol("center", 0.0);
    // Pose 22: eastbound on a street with parked cars on the right and lamps on both sides.
    let grab = |town: Town| {
        let mut w = World::new(Arc::new(town), Weather::by_id(1).unwrap(), vec![mount.clone()]).unwrap();
        let p = w.pose(22).unwrap();
        w.reset(p);
        let mut r = w.renderer().unwrap();
        w.render(&mut r, 0, View::Full { width: 400, height: 300 }, Want::ALL).unwrap()
    };
    let (with, without) = (grab((*t).clone()), grab(bare));
    let changed: Vec<usize> = (0..with.seg.len()).filter(|&i| with.depth[i] < without.depth[i] - 0.05).collect();
    assert!(changed.len() > 2000, "only {} pixels show furniture", changed.len());
    let other = changed.iter().filter(|&&i| with.seg[i] == SegClass::Other as u8).count();
    // Parking strips are flat paving: they change neither depth much nor the class.
    assert_eq!(other, changed.len(), "furniture pixels of another class than 'other'");
    // Every class the bare town shows elsewhere is unchanged.
    let mut covered = vec![false; with.seg.len()];
    changed.iter().for_each(|&i| covered[i] = true);
    let same = (0..with.seg.len()).filter(|&i| !covered[i]).all(|i| with.seg[i] == without.seg[i] || with.seg[i] == SegClass::Other as u8);
    assert!(same, "furniture changed the classes of pixels it does not cover");
}

#[test]
fn culling_the_scene_changes_no_pixel_of_any_camera_view_or_weather() {
    // Traffic on, so that cars and walkers in and out of view are culled too; the sun
    // weathers draw the shadow map (casters outside the view shade what is in it; the
    // low sunset sun casts the longest shadows), heavy rain the transparent streaks and
    // fog. Both renderers draw every image with segmentation, whose pass must leave
    // nothing behind that changes the next colour pass.
    let cams = CameraMount::protocol_set();
    let traffic = mjdrive::actors::TrafficCounts { vehicles: 30, pedestrians: 50 };
    let mut seen = (0, 0);
    for town in ["town1", "town2"] {
        let town = Arc::new(Town::resolve(town).unwrap());
        for wid in [1, 6, 8] {
            let weather = Weather::by_id(wid).unwrap();
            let mut w = World::with_traffic(town.clone(), weather, cams.clone(), traffic).unwrap();
            let mut culled = w.renderer().unwrap();
            let mut whole = w.renderer().unwrap();
            whole.set_culling(false);
            for pose in [0, 3, 11] {
                let p = w.pose(pose).unwrap();
                w.reset_episode(p, pose as u64, traffic);
                for _ in 0..20 {
                    w.step(Control { throttle: 0.5, ..Control::default() }).unwrap();
                }
                for (i, _) in cams.iter().enumerate() {
                    for view in [View::Network, View::Full { width: 400, height: 300 }] {
                        let a = w.render(&mut culled, i, view, Want::ALL).unwrap();
                        let b = w.render(&mut whole, i, view, Want::ALL).unwrap();
                        let differ = |x: &[u8], y: &[u8]| x.iter().zip(y).filter(|(p, q)| p != q).count();
                        assert!(
                            a == b,
                            "{} weather {wid} pose {pose} camera {i} {view:?}: {} rgb, {} class values and depth {} differ",
                            town.name,
                            differ(&a.rgb, &b.rgb),
                            differ(&a.seg, &b.seg),
                            if a.depth == b.depth { "does not" } else { "does" }
                        );
                    }
                }
            }
            // The cull of a colour pass depends on the scene alone, not on the pass
            // before it (a segmentation pass turns the shadow map off in the scene).
            let kept = |r: &mut Renderer, w: &mut World, want: Want| {
                let before = r.geoms_seen.1;
                w.render(r, 0, View::Network, want).unwrap();
                r.geoms_seen.1 - before
            };
            let after_colour = {
                kept(&mut culled, &mut w, Want::RGBD);
                kept(&mut culled, &mut w, Want::RGBD)
            };
            kept(&mut culled, &mut w, Want::ALL);
            assert_eq!(kept(&mut culled, &mut w, Want::RGBD), after_colour, "weather {wid}: the cull after a segmentation pass");
            seen = (seen.0 + culled.geoms_seen.0, seen.1 + culled.geoms_seen.1);
            assert_eq!(whole.geoms_seen.0, whole.geoms_seen.1, "culling off drew every geom");
        }
    }
    // Not vacuous: the cull drops a good share of the scene.
    assert!(seen.1 * 10 < seen.0 * 9, "culling kept {} of {} scene geoms", seen.1, seen.0);
    eprintln!("culling kept {} of {} scene geoms", seen.1, seen.0);
}

/// A bit pattern's hash as the golden stores it (`store::fnv_bytes`, FNV-1a 64).
fn hash(bytes: &[u8]) -> String {
    format!("{:016x}", mjdrive::store::fnv_bytes(bytes))
}

/// The bits of rendered frames against `tests/golden/render-bits/frames.json`: every
/// camera's network view (RGB bytes, raw depth's f32 bits, classes, the active-depth
/// channel) in Town 1 and Town 2 at pose 3, under the sun's shadows and under rain. A
/// learned driver sees these pixels, so a CPU kind on which llvmpipe draws other bits
/// drives a learned model its own way whatever libtorch's kernel pins do: the pinned
/// learned golden differs on an Intel Xeon (docs/benchmark.md), and this test tells
/// whether the renderer is why. `verified-on.txt` lists the CPU kinds on which the
/// hashes were reproduced; there a difference fails. On another kind a difference is
/// reported and passes, as the learned golden does. After an intended change to how
/// anything looks: `MJDRIVE_BLESS_RENDER=1 cargo test --release --test sensors
/// rendered_frames` rewrites frames.json.
#[test]
fn rendered_frames_have_the_golden_bits_on_the_cpu_kinds_they_were_checked_on() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/render-bits");
    let mut got = serde_json::Map::new();
    for (town, weather) in [("town1", 1), ("town1", 14), ("town2", 1), ("town2", 6)] {
        let mut w =
            World::new(Arc::new(Town::resolve(town).unwrap()), Weather::by_id(weather).unwrap(), CameraMount::protocol_set()).unwrap();
        let p = w.pose(3).unwrap();
        w.reset(p);
        for _ in 0..5 {
            w.step(Control::default()).unwrap();
        }
        let mut r = w.renderer().unwrap();
        for (i, cam) in CameraMount::protocol_set().iter().enumerate() {
            let im = w.render(&mut r, i, View::Network, Want::ALL).unwrap();
            let ad = mjdrive::sensors::depth::active_channel(&im.depth, im.width as usize, im.height as usize);
            got.insert(
                format!("{town}-pose3-w{weather}-{}", cam.name),
                serde_json::json!({
                    "rgb": hash(&im.rgb),
                    "depth": hash(&im.depth.iter().flat_map(|v| v.to_bits().to_le_bytes()).collect::<Vec<u8>>()),
                    "seg": hash(&im.seg),
                    "active_depth": hash(&ad),
                }),
            );
        }
    }
    let file = dir.join("frames.json");
    if std::env::var("MJDRIVE_BLESS_RENDER").is_ok_and(|v| v == "1") {
        std::fs::write(&file, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
        eprintln!("wrote {} on {}", file.display(), mjdrive::provenance::cpu_kind());
        return;
    }
    let gold: serde_json::Map<String, serde_json::Value> = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(gold.keys().collect::<Vec<_>>(), got.keys().collect::<Vec<_>>(), "{}: other frames", file.display());
    let (mut moved, mut images) = (vec![], 0);
    for (frame, h) in &got {
        for (what, v) in h.as_object().unwrap() {
            images += 1;
            if gold[frame][what] != *v {
                moved.push(format!("{frame} {what}"));
            }
        }
    }
    common::cpu_kind_verdict(
        &dir.join("verified-on.txt"),
        &format!("the rendered frames ({}, {images} images)", file.display()),
        &moved,
        "llvmpipe draws other bits on this kind, so learned drivers see other pixels",
    );
}
