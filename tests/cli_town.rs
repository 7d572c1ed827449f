//! The `bench town` commands as a user or script runs them.

use std::process::Command;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-cli-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn stats_json_has_the_keys_scripts_rely_on() {
    let out = bench(&["town", "stats", "--town", "town1", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in ["road_km", "junctions", "t_junctions", "geoms", "lane_km"] {
        assert!(v.get(k).is_some(), "missing {k} in {v}");
    }
    assert_eq!(v["junctions"], 12);
    assert!(v["geoms"].as_u64().unwrap() > 100);
}

#[test]
fn map_writes_a_png_with_road_and_ground_colours() {
    let p = tmp("town2.png");
    let out = bench(&["town", "map", "--town", "town2", "-o", p.to_str().unwrap(), "--scale", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let img = image::open(&p).unwrap().to_rgb8();
    assert!(img.width() > 400 && img.height() > 300);
    let t = mjdrive::town::Town::resolve("town2").unwrap();
    let road = t.spec.style.road.map(|c| (c * 255.0).round() as u8);
    let ground = t.spec.style.ground.map(|c| (c * 255.0).round() as u8);
    let count = |c: [u8; 3]| img.pixels().filter(|p| p.0 == c).count();
    assert!(count(road) > 10_000, "few road pixels");
    assert!(count(ground) > 10_000, "few ground pixels");
}

#[test]
fn mjcf_writes_a_model_mujoco_loads() {
    let p = tmp("town1.xml");
    let out = bench(&["town", "mjcf", "--town", "town1", "-o", p.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // MuJoCo loads the file from disk, finding the textures written beside it.
    mjdrive::sim::check_version().unwrap();
    let m = mujoco_rs::wrappers::MjModel::from_xml(&p).unwrap_or_else(|e| panic!("{e}"));
    assert!(m.ffi().ntex >= 5, "the town's textures load");
}

#[test]
fn a_bad_town_file_fails_with_one_line() {
    let p = tmp("bad.toml");
    std::fs::write(&p, "name = \"x\"\nseed = 1\ncolour = 3\n").unwrap();
    let out = bench(&["town", "stats", "--town", p.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("bad.toml") && err.contains("colour"), "{err}");
}
