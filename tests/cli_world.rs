//! `bench drive` and `bench render` as a user runs them.

use std::process::Command;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

#[test]
fn drive_prints_a_trajectory_that_moves_forward() {
    let out = bench(&["drive", "--agent", "constant", "--town", "town1", "--pose", "3", "--steps", "30", "--throttle", "0.8"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let rows: Vec<Vec<f64>> = text.lines().skip(1).map(|l| l.split('\t').map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 30);
    // Pose 3 heads west (yaw 180 degrees) along y = 1.75: x decreases, y stays.
    let (first, last) = (&rows[0], &rows[29]);
    assert!(last[2] < first[2] - 5.0, "x {} -> {}", first[2], last[2]);
    assert!((last[3] - 1.75).abs() < 0.3);
    assert!(last[5] > 15.0, "speed {} km/h", last[5]);
}

#[test]
fn drive_rejects_bad_input_in_one_line() {
    for (args, needle) in [
        (vec!["drive", "--town", "town1", "--weather", "2"], "unknown weather id 2"),
        (vec!["drive", "--agent", "constant", "--town", "town1", "--pose", "9999"], "start pose 9999 is out of range"),
        (vec!["drive", "--agent", "constant", "--town", "town1", "--throttle", "1.5"], "controls out of range"),
        (vec!["drive", "--agent", "pilot", "--town", "town1"], "unknown agent 'pilot'"),
    ] {
        let out = bench(&args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle) && err.trim().lines().count() == 1, "{args:?}: {err}");
    }
    // Enumerated flags are checked by the parser, which names the value and the choices.
    for (args, needle) in [
        (vec!["drive", "--town", "town1", "--traffic", "heavy"], "[possible values: none, dynamic]"),
        (vec!["drive", "--town", "town1", "--noise", "spiky"], "[possible values: none, lateral, longitudinal]"),
    ] {
        let out = bench(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("invalid value") && err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn drive_expert_records_an_episode_log_and_map() {
    let dir = std::env::temp_dir().join(format!("mjdrive-drive-{}", std::process::id()));
    let out = bench(&[
        "drive",
        "--town",
        "town2",
        "--weather",
        "1",
        "--route",
        "3",
        "--agent",
        "expert",
        "--traffic",
        "dynamic",
        "--record",
        dir.to_str().unwrap(),
        "--frames-every",
        "100",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Success") && text.contains("15 cars, 50 pedestrians"), "{text}");
    let csv = std::fs::read_to_string(dir.join("frames.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next().unwrap(), mjdrive::episode::FrameRecord::CSV_HEADER);
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    assert!(rows.len() > 100);
    // The last frame is within 2 m of the goal; commands are protocol codes.
    assert!(rows.last().unwrap()[17] <= 2.0);
    assert!(rows.iter().all(|r| [0.0, 2.0, 3.0, 4.0, 5.0].contains(&r[9])));
    let ep: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("episode.json")).unwrap()).unwrap();
    assert_eq!(ep["result"]["ending"]["kind"], "success");
    assert!(image::open(dir.join("map.png")).is_ok());
    let frame = image::open(dir.join("frame_00100.png")).unwrap();
    assert_eq!((frame.width(), frame.height()), (200, 88));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn render_writes_every_image_of_a_camera() {
    let dir = std::env::temp_dir().join(format!("mjdrive-render-{}", std::process::id()));
    let out = bench(&["render", "--town", "town2", "--weather", "14", "--pose", "2", "--cameras", "left", "-o", dir.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for (f, w, h) in [
        ("left_rgb.png", 800, 600),
        ("left_depth_mm.png", 800, 600),
        ("left_depth_preview.png", 800, 600),
        ("left_seg.png", 800, 600),
        ("left_net_rgb.png", 200, 88),
        ("left_net_depth_mm.png", 200, 88),
        ("left_net_active_depth.png", 200, 88),
        ("left_net_seg.png", 200, 88),
    ] {
        let img = image::open(dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!((img.width(), img.height()), (w, h), "{f}");
    }
    // The millimetre depth is 16-bit and metric. The bottom-centre ray leaves the camera
    // (1.4 m up, pitched 15 degrees down, half vertical fov 41.79 degrees) 56.79 degrees
    // below the horizon and meets flat road 1.4 / sin(56.79) = 1.673 m away, which is
    // 1.673 * cos(41.79) = 1.247 m along the camera axis.
    let d = image::open(dir.join("left_depth_mm.png")).unwrap().to_luma16();
    let bottom = d.get_pixel(400, 599).0[0] as f64;
    let expected = 1.4 / (15f64 + 41.79).to_radians().sin() * 41.79f64.to_radians().cos() * 1000.0;
    assert!((bottom - expected).abs() < 60.0, "bottom-centre depth {bottom} mm, expected {expected:.0}");
}
