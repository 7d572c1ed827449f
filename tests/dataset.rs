//! A tiny dataset collected as a user would (`bench collect`), read back and checked:
//! shapes, dtypes, label ranges, side-camera steering correction, noise flags; a killed
//! and resumed collection gives the same bytes; bad files are reported by name.

use mjdrive::dataset::{self, Chunk, H, W, col, side_correction};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

const ARGS: [&str; 10] = ["collect", "--town", "town2", "--hours", "0.0112", "--seed", "14", "--vehicles", "15", "--pedestrians"];

/// Without the sun's shadows, which halve the time of this test's collections (measured
/// 80 s against 39 s per collection on a 2-core AMD EPYC); a collection with them is
/// made and checked in `a_collection_with_shadows_says_so_and_is_not_resumed_without_them`.
fn collect_cmd(out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bench"));
    c.args(ARGS).arg("30").arg("--no-shadows").arg("--out").arg(out);
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-data-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn h5_files(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".h5"))
        .collect();
    v.sort();
    v
}

#[test]
fn forty_seconds_of_driving_read_back_right_and_a_killed_collection_resumes_to_the_same_bytes() {
    // The collection that is killed and resumed below runs beside the whole one: each
    // keeps about one core busy, so the pair takes the time of one.
    let (a, b) = (tmp("a"), tmp("b"));
    let log = std::env::temp_dir().join(format!("mjdrive-data-a-{}.log", std::process::id()));
    let mut whole = collect_cmd(&a).stdout(Stdio::null()).stderr(std::fs::File::create(&log).unwrap()).spawn().unwrap();
    let mut child = collect_cmd(&b).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let t0 = std::time::Instant::now();
    while std::fs::read_dir(&b).map_or(0, |d| d.filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().ends_with(".partial")).count())
        < 3
        && t0.elapsed().as_secs() < 120
    {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let files_at_kill = h5_files(&b).len();
    let resumed = collect_cmd(&b).output().unwrap();
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    assert!(whole.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap_or_default());
    std::fs::remove_file(&log).ok();

    // --- what a reader finds ----------------------------------------------------------
    let s = dataset::stats(&a).unwrap();
    assert!(s.bad_files.is_empty(), "{:?}", s.bad_files);
    assert!(s.frames >= 400 && s.files >= 6, "{s:?}");
    assert_eq!(s.rows, s.files * dataset::ROWS_PER_FILE);
    let entries: Vec<serde_json::Value> =
        std::fs::read_to_string(a.join("episodes.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let noise_of = |ep: u32| entries.iter().find(|e| e["episode"] == ep).unwrap()["noise"].as_str().unwrap().to_string();
    let (mut side_checked, mut noisy_rows) = (0, 0);
    for f in dataset::files(&a).unwrap() {
        let c = Chunk::read(&f).unwrap();
        assert_eq!(c.rows(), 200);
        assert_eq!((c.rgb.len(), c.depth.len(), c.depth_m.len(), c.seg.len()), (200 * H * W * 3, 200 * H * W, 200 * H * W, 200 * H * W));
        assert!(c.seg.iter().all(|&k| k < 5), "5 classes");
        assert!(c.seg.contains(&0) && c.rgb.iter().any(|&v| v > 0), "images are not empty");
        for r in 0..c.rows() {
            let t = |k| c.target(r, k);
            assert!((-1.0..=1.0).contains(&t(col::STEER)) && (0.0..=1.0).contains(&t(col::GAS)) && (0.0..=1.0).contains(&t(col::BRAKE)));
            assert!([0.0, 2.0, 3.0, 4.0, 5.0].contains(&t(col::COMMAND)), "command {}", t(col::COMMAND));
            assert_eq!(t(col::CAMERA), c.camera[r] as f32);
            assert_eq!(t(col::ANGLE), [0.0, -30.0, 30.0][c.camera[r] as usize]);
            assert!(t(col::SPEED).abs() < 15.0);
            let ep = c.trace[r * 3];
            if t(col::NOISE) > 0.5 {
                noisy_rows += 1;
                assert_ne!(noise_of(ep), "none", "a noise flag in an episode without noise");
            } else if c.camera[r] == 0 && noise_of(ep) == "none" {
                // No noise (the flag is off while noise ramps down, too): the control that
                // drove is the label.
                assert_eq!((t(col::STEER_NOISE), t(col::GAS_NOISE), t(col::BRAKE_NOISE)), (t(col::STEER), t(col::GAS), t(col::BRAKE)));
            }
            // Left and right rows of the same frame carry the corrected steering.
            if c.camera[r] == 0 && r + 2 < c.rows() && c.trace[(r + 2) * 3 + 1] == c.trace[r * 3 + 1] {
                let delta = side_correction(t(col::SPEED) as f64) as f32;
                let (left, right) = (c.target(r + 1, col::STEER), c.target(r + 2, col::STEER));
                assert!((left - (t(col::STEER) + delta).clamp(-1.0, 1.0)).abs() < 1e-6, "left {left} vs {} + {delta}", t(col::STEER));
                assert!((right - (t(col::STEER) - delta).clamp(-1.0, 1.0)).abs() < 1e-6);
                side_checked += 1;
            }
        }
    }
    assert!(side_checked > 300, "{side_checked} frames with both side cameras checked");
    // Every episode's first recorded frame is the car at rest, the expert pulling away
    // (it used to be frame 10 at 2-3 m/s with full throttle, so the data never showed
    // the state every benchmark episode starts in).
    let mut first: std::collections::BTreeMap<u32, (u32, f32, f32, f32)> = Default::default();
    for f in dataset::files(&a).unwrap() {
        let c = Chunk::read(&f).unwrap();
        for r in (0..c.rows()).filter(|&r| c.camera[r] == 0) {
            let (ep, frame) = (c.trace[r * 3], c.trace[r * 3 + 1]);
            let e = first.entry(ep).or_insert((u32::MAX, 0.0, 0.0, 0.0));
            if frame < e.0 {
                *e = (frame, c.target(r, col::SPEED), c.target(r, col::GAS), c.target(r, col::BRAKE));
            }
        }
    }
    assert!(!first.is_empty());
    for (ep, (frame, speed, gas, brake)) in &first {
        assert_eq!(*frame as u64, mjdrive::collect::SETTLE_FRAMES, "episode {ep}");
        assert!(
            speed.abs() < 0.1 && dataset::pulls_away(*speed, *gas, *brake),
            "episode {ep}: first frame at {speed} m/s, throttle {gas}, brake {brake}"
        );
    }
    assert!(s.pull_away >= first.len(), "{} pull-away frames", s.pull_away);
    // Per command: each episode's first frame counts under its own command.
    assert_eq!(s.pull_away_per_command.values().sum::<usize>(), s.pull_away, "{:?}", s.pull_away_per_command);
    // Setting off includes pulling away, under each command.
    for (cmd, n) in &s.pull_away_per_command {
        assert!(s.setting_off_per_command.get(cmd).is_some_and(|m| m >= n), "{cmd}: {:?}", s.setting_off_per_command);
    }
    assert!(noisy_rows > 0 && s.noise_share > 0.0, "the seed's first episode has lateral noise");
    // About 0.17 at 35 km/h, capped at 0.3 when slow.
    assert!((side_correction(35.0 / 3.6) - 0.17).abs() < 0.01 && side_correction(0.0) == 0.3);

    // --- kill, resume: the same files, byte for byte -----------------------------------
    assert!(files_at_kill < h5_files(&a).len(), "killed before the end");
    assert_eq!(h5_files(&a), h5_files(&b));
    for f in h5_files(&a) {
        assert!(std::fs::read(a.join(&f)).unwrap() == std::fs::read(b.join(&f)).unwrap(), "{f} differs after resume");
    }
    assert_eq!(std::fs::read_to_string(a.join("episodes.jsonl")).unwrap(), std::fs::read_to_string(b.join("episodes.jsonl")).unwrap());
    std::fs::remove_dir_all(&b).ok();

    // --- the command line: stats, view, other options refused --------------------------
    let st = Command::new(env!("CARGO_BIN_EXE_bench")).args(["dataset", "stats", a.to_str().unwrap(), "--json"]).output().unwrap();
    let j: serde_json::Value = serde_json::from_slice(&st.stdout).unwrap();
    assert_eq!(j["frames"], s.frames);
    assert_eq!(j["files"], s.files);
    assert!(j["hours"].as_f64().unwrap() > 0.0 && j["bad_files"].as_array().unwrap().is_empty());
    // The share of episodes kept, per noise kind, from episodes.jsonl.
    let per = &j["episodes_per_noise"];
    let driven: u64 = ["none", "lateral", "longitudinal"].iter().map(|k| per[k]["episodes"].as_u64().unwrap_or(0)).sum();
    assert_eq!(driven as usize, entries.len(), "{per}");
    for (k, v) in per.as_object().unwrap() {
        let (n, kept) = (v["episodes"].as_u64().unwrap(), v["kept"].as_u64().unwrap());
        assert!(kept <= n && (v["share"].as_f64().unwrap() - kept as f64 / n as f64).abs() < 1e-12, "{k}: {v}");
        assert_eq!(kept as usize, entries.iter().filter(|e| e["noise"] == k.as_str() && e["status"] == "kept").count());
    }
    // Every centre-camera frame falls in one speed band, and the waiting ones are among
    // the slowest.
    let bands = j["frames_per_speed"].as_array().unwrap();
    assert_eq!(bands.iter().map(|b| b["frames"].as_u64().unwrap()).sum::<u64>() as usize, s.frames, "{bands:?}");
    assert!(bands[1..].iter().all(|b| b["waiting"] == 0), "{bands:?}");
    let sheet = a.join("sheet.png");
    let v = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["dataset", "view", a.to_str().unwrap(), "--index", "300", "-o", sheet.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(v.status.success(), "{}", String::from_utf8_lossy(&v.stderr));
    assert!(image::open(&sheet).unwrap().width() >= 600);
    let other = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["collect", "--town", "town2", "--hours", "0.1", "--seed", "3", "--out", a.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(other.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&other.stderr).contains("holds another collection"));

    // --- damaged files are reported by name, the rest still counted --------------------
    let first = dataset::files(&a).unwrap()[0].clone();
    let bytes = std::fs::read(&first).unwrap();
    std::fs::write(&first, &bytes[..bytes.len() / 3]).unwrap();
    std::fs::write(a.join("data_99999_000.h5"), b"not an hdf5 file").unwrap();
    let s2 = dataset::stats(&a).unwrap();
    assert_eq!(s2.bad_files.len(), 2, "{:?}", s2.bad_files);
    assert!(s2.bad_files.iter().any(|b| b.contains(first.file_name().unwrap().to_str().unwrap())));
    assert!(s2.bad_files.iter().any(|b| b.contains("data_99999_000.h5")));
    assert_eq!(s2.files, s.files - 1);
    let stats = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_bench")).arg("dataset").arg("stats").args(args).output().unwrap();
    let lenient = stats(&[a.to_str().unwrap()]);
    assert!(
        lenient.status.success() && String::from_utf8_lossy(&lenient.stdout).contains("BAD FILE"),
        "damaged files are listed, the rest counted"
    );
    let strict = stats(&[a.to_str().unwrap(), "--strict"]);
    assert_eq!(strict.status.code(), Some(1), "--strict fails on a damaged file");
    assert!(String::from_utf8_lossy(&strict.stderr).contains("2 damaged data file(s)"), "{}", String::from_utf8_lossy(&strict.stderr));
    // An empty folder, or one with only damaged files, is not a dataset.
    let empty = tmp("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = stats(&[empty.to_str().unwrap()]);
    assert_eq!(e.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&e.stderr).contains("no data files"));
    std::fs::write(empty.join("data_00000_000.h5"), b"garbage").unwrap();
    let e = stats(&[empty.to_str().unwrap()]);
    assert_eq!(e.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&e.stderr).contains("no readable data file"), "{}", String::from_utf8_lossy(&e.stderr));
    std::fs::remove_dir_all(&empty).ok();
    std::fs::remove_dir_all(&a).ok();
}

#[test]
fn a_collection_with_shadows_says_so_and_is_not_resumed_without_them() {
    let d = tmp("shadows");
    let args = |extra: &[&str]| -> Vec<String> {
        [
            "collect",
            "--town",
            "town1",
            "--hours",
            "0.003",
            "--seed",
            "209",
            "--vehicles",
            "0",
            "--pedestrians",
            "0",
            "--out",
            d.to_str().unwrap(),
        ]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
    };
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&[])).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(d.join("collect.json")).unwrap()).unwrap();
    assert_eq!(manifest["shadows"], true, "shadows are the default");
    let s = dataset::stats(&d).unwrap();
    assert!(s.bad_files.is_empty() && s.frames > 0, "{s:?}");
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&["--no-shadows"])).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("shadows: true here, false asked"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}
