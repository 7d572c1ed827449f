#![allow(dead_code)]
//! Small hand-made towns and a short-budget suite for tests.

use std::path::{Path, PathBuf};

/// Style and lights sections every test town shares.
pub const STYLE: &str = r#"
[style]
ground = [0.3, 0.4, 0.2]
road = [0.2, 0.2, 0.2]
sidewalk = [0.6, 0.6, 0.6]
curb = [0.7, 0.7, 0.7]
centre_line = [0.9, 0.8, 0.1]
edge_line = [0.9, 0.9, 0.9]
building_width = [10.0, 20.0]
building_depth = [8.0, 12.0]
building_height = [5.0, 10.0]
setback = 1.0
vegetation_density = 0.5
facades = [{ pattern = "checker", wall = [0.5, 0.3, 0.2], window = [0.1, 0.1, 0.1], repeat = 0.3 }]

[style.vegetation]
kind = "round"
trunk = [0.3, 0.2, 0.1]
foliage = [0.2, 0.4, 0.1]
height = [5.0, 8.0]
bush_share = 0.3
"#;

pub const ROAD: &str = r#"
[road]
lane_width = 3.5
road_width = 7.0
sidewalk_width = 3.0
curb_height = 0.15
corner_radius = 12.0
junction_radius = 6.0
"#;

/// A 200 m x 100 m rectangular loop (four corners, no junctions) with a north-south
/// street at x = 100 that makes two T-junctions, at (100, 0) and (100, 100).
pub fn loop_town() -> String {
    format!(
        r#"name = "loop"
seed = 3
nodes = [
  {{ id = "sw", x = 0.0, y = 0.0 }}, {{ id = "se", x = 200.0, y = 0.0 }},
  {{ id = "ne", x = 200.0, y = 100.0 }}, {{ id = "nw", x = 0.0, y = 100.0 }},
  {{ id = "s", x = 100.0, y = 0.0 }}, {{ id = "n", x = 100.0, y = 100.0 }},
]
roads = [
  {{ from = "sw", to = "s" }}, {{ from = "s", to = "se" }}, {{ from = "se", to = "ne" }},
  {{ from = "ne", to = "n" }}, {{ from = "n", to = "nw" }}, {{ from = "nw", to = "sw" }},
  {{ from = "s", to = "n" }},
]
{ROAD}{STYLE}"#
    )
}

/// A 1600 m x 200 m rectangle of roads: long straights for speed and braking tests.
pub fn track_town() -> String {
    format!(
        r#"name = "track"
seed = 5
nodes = [
  {{ id = "sw", x = 0.0, y = 0.0 }}, {{ id = "se", x = 1600.0, y = 0.0 }},
  {{ id = "ne", x = 1600.0, y = 200.0 }}, {{ id = "nw", x = 0.0, y = 200.0 }},
]
roads = [
  {{ from = "sw", to = "se" }}, {{ from = "se", to = "ne" }},
  {{ from = "ne", to = "nw" }}, {{ from = "nw", to = "sw" }},
]
{ROAD}{STYLE}
[lights]
enabled = false
pole_height = 4.0
setback = 1.0
"#
    )
}

/// The CoRL 2017 suite with budgets four to six times shorter (an untrained network uses
/// its whole budget), re-fingerprinted as a new suite version must be.
pub fn short_suite(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/corl2017.toml")).unwrap();
    let text = text
        .replace("version = \"corl2017-mjdrive-2\"", "version = \"short-budget-test\"")
        .replace("budget_speed_kmh = 10.0", "budget_speed_kmh = 60.0")
        .replace("budget_extra_s = 10.0", "budget_extra_s = 2.0");
    let s: mjdrive::bench::suite::Suite = toml::from_str(&text).unwrap();
    let old = format!("scoring_hash = \"{}\"", s.scoring_hash);
    let text = text.replace(&old, &format!("scoring_hash = \"{}\"", mjdrive::bench::suite::scoring_fingerprint(&s)));
    let p = dir.join("short.toml");
    std::fs::write(&p, text).unwrap();
    mjdrive::bench::suite::Suite::resolve(p.to_str().unwrap()).unwrap();
    p
}

/// `bench run` arguments on `suite`'s new-town-weather: `tasks` (comma-separated), at
/// most `limit` episodes each, driven by `agent` into `out`, then `extra`.
pub fn short_run_args(suite: &Path, tasks: &str, limit: &str, agent: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = ["run", "--suite", suite.to_str().unwrap(), "--condition", "new-town-weather", "--tasks", tasks]
        .into_iter()
        .chain(["--episodes-limit", limit, "--agent", agent, "--out", out.to_str().unwrap()])
        .map(String::from)
        .collect();
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

/// Synthetic centre-camera episodes 0..n of 40 rows each: `row(episode, r)` gives a
/// row's brightness (every pixel of every image) and its targets.
pub fn synthetic_dataset(dir: &Path, episodes: u64, row: impl Fn(u64, usize) -> (u8, [f32; mjdrive::dataset::TARGETS])) {
    use mjdrive::dataset::{Chunk, H, W};
    let px = H * W;
    for e in 0..episodes {
        let mut c = Chunk::default();
        for r in 0..40usize {
            let (v, t) = row(e, r);
            c.rgb.extend(std::iter::repeat_n(v, px * 3));
            c.depth.extend(std::iter::repeat_n(v, px));
            c.depth_m.extend(std::iter::repeat_n(0u16, px));
            c.seg.extend(std::iter::repeat_n(0u8, px));
            c.targets.extend_from_slice(&t);
            c.camera.push(0);
            c.trace.extend_from_slice(&[e as u32, r as u32, 1]);
        }
        c.write(&dir.join(format!("data_{e:05}_000.h5")), "{}").unwrap();
    }
}

/// Rows whose brightness sets the steering label, in episodes 0..n (episode 9 is held out).
pub fn learnable_dataset(dir: &Path, episodes: u64) {
    use mjdrive::dataset::{TARGETS, col};
    synthetic_dataset(dir, episodes, |e, r| {
        let v = ((r * 37 + e as usize * 11) % 200) as u8 + 20;
        let mut t = [0f32; TARGETS];
        t[col::STEER] = (v as f32 - 120.0) / 100.0;
        t[col::GAS] = 0.5;
        t[col::SPEED] = 5.0;
        t[col::COMMAND] = [2.0, 3.0, 4.0, 5.0][r % 4];
        (v, t)
    });
}

/// The expert's data on Town 1's route of seed 209 without traffic (one of the town's
/// shortest, 117 m: 134 frames in two files), as `bench collect` writes it, copied into
/// `dest` (which must not exist yet) for the caller to use or change. It is collected once
/// per test binary, the first time a test asks, and the tests that ask share it: the
/// three training tests of tests/learned.rs each collected it themselves.
pub fn route_209_data(dest: &Path) {
    static ONCE: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let src = ONCE.get_or_init(|| {
        // Under target/ (cargo's scratch folder for tests), where `cargo clean` removes it.
        let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("route-209-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_bench"))
            .args(["collect", "--town", "town1", "--hours", "0.003", "--seed", "209", "--vehicles", "0", "--pedestrians", "0", "--out"])
            .arg(&d)
            .output()
            .expect("run bench collect");
        assert!(out.status.success(), "bench collect: {}", String::from_utf8_lossy(&out.stderr));
        d
    });
    copy_tree(src, dest);
}

/// Copies a folder with everything below it.
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

/// The CPU kinds listed in a golden's `verified-on.txt` (one a line, `#` comments): the
/// kinds on which the golden was reproduced, where a difference from it fails.
pub fn verified_kinds(file: &Path) -> Vec<String> {
    let kinds: Vec<String> = std::fs::read_to_string(file)
        .unwrap_or_else(|e| panic!("{}: {e}", file.display()))
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(String::from)
        .collect();
    assert!(!kinds.is_empty(), "{}: no CPU kind", file.display());
    kinds
}

/// The verdict of a golden whose bits may depend on the CPU kind, given `moved` (what
/// differs from it): on a kind listed in `verified_on` a difference fails; on another
/// kind it is reported with `meaning` (what it says about that kind) and passes, and a
/// match there asks for the kind to be listed. `what` names the golden. Returns whether
/// the golden held (false only for a reported difference on an unlisted kind).
pub fn cpu_kind_verdict(verified_on: &Path, what: &str, moved: &[String], meaning: &str) -> bool {
    let verified = verified_kinds(verified_on);
    let kind = mjdrive::provenance::cpu_kind();
    if moved.is_empty() {
        if !verified.contains(&kind) {
            eprintln!("note: {what} has the golden bits on {kind} too; add that line to {}", verified_on.display());
        }
    } else if verified.contains(&kind) {
        panic!("{what}: {} differ on {kind}, a kind it was reproduced on; first {}", moved.len(), moved[0]);
    } else {
        eprintln!(
            "note: {kind} is a CPU kind {what} was never checked on ({}); {} differ (first {}): {meaning}; not a failure of the code under test",
            verified.join(", "),
            moved.len(),
            moved[0]
        );
        return false;
    }
    true
}
