//! Nothing lost, nothing silent: a training run killed at any point of a checkpoint
//! resumes to the uninterrupted run bit for bit; `bench export` never overwrites the
//! model folder; bad model files, NaN drivers, oversized traffic and odd data folders
//! are one clear line; failed episodes are loud; a deleted frame log is driven again.

use mjdrive::agents::torchscript::TsConfig;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use tch::{CModule, Kind, Tensor};

mod common;
use common::learnable_dataset;

fn bench(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-lost-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &Output) {
    assert!(out.status.success(), "stdout: {}\nstderr: {}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

/// Exit 1 with one line on stderr holding every part.
fn fails_with(out: &Output, parts: &[&str]) -> String {
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_eq!(out.status.code(), Some(1), "stdout: {}\nstderr: {err}", String::from_utf8_lossy(&out.stdout));
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    for p in parts {
        assert!(err.contains(p), "'{p}' in: {err}");
    }
    err
}

const TINY: &str = "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = 12\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
    4\ncheckpoint_every = 4\nvalidation_rows = 8\nseed = 5\n";

fn train_args(data: &Path, cfg: &Path, out: &Path) -> Vec<String> {
    [
        "train",
        "--model",
        "rgb",
        "--data",
        data.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

/// The tensors of a .ot file by name (the file's order follows a hash map).
fn tensors(p: &Path) -> std::collections::BTreeMap<String, Tensor> {
    Tensor::load_multi(p).unwrap().into_iter().collect()
}

fn same_tensors(a: &Path, b: &Path) {
    let (x, y) = (tensors(a), tensors(b));
    assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>(), "{} vs {}", a.display(), b.display());
    for (k, t) in &x {
        assert!(t.equal(&y[k]), "{}: tensor {k} differs", b.display());
    }
}

/// log.csv without the samples/s column (a wall-clock rate).
fn curve(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("log.csv")).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect()
}

#[test]
fn a_training_run_killed_at_any_point_of_a_checkpoint_resumes_to_the_uninterrupted_run_bit_for_bit() {
    let d = tmp("kill-points");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    learnable_dataset(&data, 11);
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, TINY).unwrap();
    let whole = d.join("whole");
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&data, &cfg, &whole)).output().unwrap());
    assert_eq!(curve(&whole).len(), 13);
    // Every step of the checkpoint sequence, at the second checkpoint (iteration 8).
    // Before the journal, a kill after log.csv and before state.json left the new
    // weights with the old iteration, and the resumed run trained a different model.
    // Each killed run starts from a copy of one stopped at the first checkpoint
    // (iteration 4), so its first checkpoint is the one killed, and the eight runs do
    // not each train iterations 1-4 again.
    let base = d.join("base");
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&data, &cfg, &base)).args(["--iters", "4"]).output().unwrap());
    let points = [
        "checkpoint:weights",
        "checkpoint:adam",
        "checkpoint:log",
        "checkpoint:state",
        "checkpoint:apply:last.ot",
        "checkpoint:apply:adam.ot",
        "checkpoint:apply:log.csv",
        "checkpoint:curves",
    ];
    // Two at a time: each run trains on one thread, so the two cores take a pair.
    let check = |p: &str| {
        let out = d.join(p.replace(':', "-"));
        common::copy_tree(&base, &out);
        let killed = Command::new(env!("CARGO_BIN_EXE_bench"))
            .args(train_args(&data, &cfg, &out))
            .env("MJDRIVE_FAILPOINT", format!("{p}@1"))
            .output()
            .unwrap();
        assert!(!killed.status.success(), "{p}: the failpoint aborts the run");
        assert!(String::from_utf8_lossy(&killed.stderr).contains(&format!("failpoint {p}@1")), "{p}");
        let resumed = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&data, &cfg, &out)).output().unwrap();
        ok(&resumed);
        assert_eq!(curve(&whole), curve(&out), "{p}: the same curve");
        same_tensors(&whole.join("last.ot"), &out.join("last.ot"));
        same_tensors(&whole.join("adam.ot"), &out.join("adam.ot"));
        for f in ["last.ot", "adam.ot", "log.csv"] {
            assert!(!out.join(format!("{f}.next")).exists(), "{p}: no staged {f} is left");
        }
        let state: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("state.json")).unwrap()).unwrap();
        assert_eq!(state["iter"], 12, "{p}");
    };
    std::thread::scope(|s| {
        for half in points.chunks(points.len().div_ceil(2)) {
            s.spawn(|| half.iter().for_each(|p| check(p)));
        }
    });
    // A checkpoint file replaced by hand (another run's weights) is refused, naming it.
    let other = d.join("checkpoint-weights");
    let mut w: Vec<(String, Tensor)> = tensors(&other.join("last.ot")).into_iter().collect();
    w[0].1 = &w[0].1 + 1.0;
    Tensor::save_multi(&w.iter().map(|(n, t)| (n.as_str(), t)).collect::<Vec<_>>(), other.join("last.ot")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&data, &cfg, &other)).args(["--iters", "16"]).output().unwrap();
    fails_with(&out, &["last.ot", "not the file of the checkpoint state.json records (iteration 12"]);
    std::fs::remove_dir_all(&d).ok();
}

/// A small trained rgb folder, and the dataset it came from.
fn trained(d: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    learnable_dataset(&data, 11);
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("iters = 12", "iters = 4")).unwrap();
    let m = d.join("m");
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&data, &cfg, &m)).output().unwrap());
    (m, data, cfg)
}

#[test]
fn bench_export_never_overwrites_the_model_folder_or_its_own_output() {
    let d = tmp("export");
    let (m, _, _) = trained(&d);
    let spec = std::fs::read(m.join("model.json")).unwrap();
    // -o M/model.pt: its sidecar M/model.json was the folder's model.json.
    let inside = m.join("model.pt");
    fails_with(
        &bench(&["export", "--model", m.to_str().unwrap(), "-o", inside.to_str().unwrap()]),
        &["would overwrite the model folder's own file", "model.json"],
    );
    // --model . from inside the folder.
    let out =
        Command::new(env!("CARGO_BIN_EXE_bench")).args(["export", "--model", ".", "-o", "model.pt"]).current_dir(&m).output().unwrap();
    fails_with(&out, &["would overwrite the model folder's own file"]);
    // -o M/last.ot: the weights themselves.
    fails_with(&bench(&["export", "--model", m.to_str().unwrap(), "-o", m.join("last.ot").to_str().unwrap()]), &["would overwrite"]);
    // -o x.json: the output would be its own sidecar.
    let json = d.join("x.json");
    fails_with(&bench(&["export", "--model", m.to_str().unwrap(), "-o", json.to_str().unwrap()]), &["its own config sidecar"]);
    assert!(!json.exists());
    assert_eq!(std::fs::read(m.join("model.json")).unwrap(), spec, "model.json untouched");
    assert!(!inside.exists());
    // Beside the folder's files under another name, and elsewhere: fine.
    for o in [m.join("export.pt"), d.join("elsewhere.pt")] {
        ok(&bench(&["export", "--model", m.to_str().unwrap(), "-o", o.to_str().unwrap()]));
        assert!(o.exists() && o.with_extension("json").exists());
    }
    ok(&bench(&["export", "--model", m.to_str().unwrap(), "-o", d.join("again.pt").to_str().unwrap()]));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn a_model_json_whose_variant_does_not_match_its_name_is_one_line_naming_the_field() {
    let d = tmp("variant");
    let (m, data, cfg) = trained(&d);
    let text = std::fs::read_to_string(m.join("model.json")).unwrap();
    let spec: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (k, (field, value, needle)) in [
        ("towers", serde_json::json!([]), "variant.towers: [] is not what variant 'rgb' has"),
        ("towers", serde_json::json!([[]]), "variant.towers: [[]] is not what variant 'rgb' has"),
        ("name", serde_json::json!("ef"), "variant.towers: [[\"rgb\"]] is not what variant 'ef' has"),
        ("name", serde_json::json!("sonar"), "variant.name: unknown model 'sonar'"),
    ]
    .into_iter()
    .enumerate()
    {
        let bad = d.join(format!("bad{k}"));
        std::fs::create_dir_all(&bad).unwrap();
        let mut s = spec.clone();
        s["variant"][field] = value;
        std::fs::write(bad.join("model.json"), serde_json::to_string(&s).unwrap()).unwrap();
        std::fs::copy(m.join("last.ot"), bad.join("last.ot")).unwrap();
        let model_json = bad.join("model.json").display().to_string();
        fails_with(&bench(&["export", "--model", bad.to_str().unwrap(), "-o", d.join("x.pt").to_str().unwrap()]), &[&model_json, needle]);
        let agent = format!("cil:{}", bad.display());
        fails_with(
            &bench(&[
                "run",
                "--condition",
                "training",
                "--tasks",
                "straight",
                "--episodes-limit",
                "1",
                "--agent",
                &agent,
                "--out",
                d.join("run").to_str().unwrap(),
            ]),
            &[&model_json, needle],
        );
        fails_with(&bench(&["cil-eval", "--model", bad.to_str().unwrap(), "--data", data.to_str().unwrap()]), &[&model_json, needle]);
    }
    // The wrong kind of folder is named as such, not as a missing field.
    let depth = d.join("depth");
    std::fs::create_dir_all(&depth).unwrap();
    std::fs::write(depth.join("model.json"), r#"{"arch": "mjdrive-depth-unet-1", "config": {}, "data": "x"}"#).unwrap();
    std::fs::write(depth.join("last.ot"), b"x").unwrap();
    fails_with(
        &bench(&["cil-eval", "--model", depth.to_str().unwrap(), "--data", data.to_str().unwrap()]),
        &["a depth-model folder (bench train-depth), not a CIL model folder"],
    );
    let est = d.join("est");
    fails_with(
        &bench(&[
            "train",
            "--model",
            "est-d",
            "--depth-model",
            m.to_str().unwrap(),
            "--data",
            data.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            est.to_str().unwrap(),
        ]),
        &["a CIL model folder (bench train), not a depth model"],
    );
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn training_names_what_is_wrong_with_its_data_folder_and_its_iterations() {
    let d = tmp("train-data");
    let cfg = d.join("tiny.toml");
    std::fs::write(&cfg, TINY.replace("iters = 12", "iters = 4")).unwrap();
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&empty, &cfg, &d.join("m0"))).output().unwrap();
    fails_with(&out, &["no dataset files (data_EEEEE_KKK.h5"]);
    // Only held-out episodes (every tenth: episode 9).
    let held = d.join("held");
    let all = d.join("all");
    std::fs::create_dir_all(&held).unwrap();
    std::fs::create_dir_all(&all).unwrap();
    learnable_dataset(&all, 10);
    std::fs::copy(all.join("data_00009_000.h5"), held.join("data_00009_000.h5")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&held, &cfg, &d.join("m1"))).output().unwrap();
    fails_with(&out, &["no training files: its 1 files are all of held-out episodes"]);
    // No held-out episode: said once, and training goes on.
    let few = d.join("few");
    std::fs::create_dir_all(&few).unwrap();
    learnable_dataset(&few, 3);
    let m = d.join("m2");
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&few, &cfg, &m)).output().unwrap();
    ok(&out);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("no held-out episode").count(), 1, "{err}");
    // Fewer iterations than the folder holds: the folder's count, not the asked one.
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(train_args(&few, &cfg, &m)).args(["--iters", "2"]).output().unwrap();
    ok(&out);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("already trained to 4 iterations (asked 2)"), "{said}");
    std::fs::remove_dir_all(&d).ok();
}

/// A traced TorchScript driver over rgb: (0, 1, 0) at rest and, when `nan_moving`, NaN
/// once the car moves; NaN always otherwise.
fn nan_driver(path: &Path, nan_moving: bool) {
    let ins = [
        Tensor::zeros([1, 3, 88, 200], (Kind::Uint8, tch::Device::Cpu)),
        Tensor::zeros([1, 1], (Kind::Float, tch::Device::Cpu)),
        Tensor::from_slice(&[2i64]),
    ];
    let mut f = |inp: &[Tensor]| {
        // Built from the input: a constant made with from_slice traces as zeros.
        let z = inp[1].zeros_like();
        let go = Tensor::cat(&[&z, &(&z + 1.0), &z], 1);
        let nan = Tensor::cat(&[&z, &z, &z], 1) + f64::NAN;
        let at_rest = if nan_moving { inp[1].le(0.01) } else { inp[1].gt(1e9) };
        vec![go.where_self(&at_rest, &nan)]
    };
    let m = CModule::create_by_tracing("NanDriver", "forward", &ins, &mut f).unwrap();
    m.save(path).unwrap();
    let cfg = TsConfig { images: vec!["rgb".into()], dtype: "uint8".into() };
    std::fs::write(path.with_extension("json"), serde_json::to_string(&cfg).unwrap()).unwrap();
}

#[test]
fn a_nan_driver_is_refused_at_load_and_a_run_whose_every_episode_failed_says_so() {
    let d = tmp("nan");
    let always = d.join("always.pt");
    nan_driver(&always, false);
    let agent = format!("torchscript:{}", always.display());
    fails_with(
        &bench(&[
            "run",
            "--condition",
            "training",
            "--tasks",
            "straight",
            "--episodes-limit",
            "1",
            "--agent",
            &agent,
            "--out",
            d.join("r0").to_str().unwrap(),
        ]),
        &["always.pt", "non-finite controls [NaN, NaN, NaN]"],
    );
    // Finite at rest, NaN once moving: it loads, and every episode fails.
    let moving = d.join("moving.pt");
    nan_driver(&moving, true);
    let agent = format!("torchscript:{}", moving.display());
    let run = d.join("r1");
    let out = bench(&[
        "run",
        "--condition",
        "training",
        "--tasks",
        "straight",
        "--episodes-limit",
        "2",
        "--agent",
        &agent,
        "--out",
        run.to_str().unwrap(),
    ]);
    let err = fails_with(&out, &["every one of the 2 episodes failed", "non-finite control"]);
    assert!(err.contains("episodes.jsonl"), "{err}");
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("FAILED: 2 of 2 episodes failed"), "{said}");
    let summary = std::fs::read_to_string(run.join("summary.md")).unwrap();
    assert!(summary.contains("FAILED: 2 of 2 episodes failed") && summary.contains("non-finite control"), "{summary}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn traffic_beyond_what_the_town_holds_is_refused_before_the_model_is_built() {
    let town = mjdrive::town::Town::resolve("town2").unwrap();
    let most = mjdrive::actors::town_capacity(&town);
    let suite = mjdrive::bench::suite::Suite::resolve("corl2017").unwrap().dynamic_traffic("town2");
    assert!(most.vehicles > suite.vehicles && most.vehicles < 1000, "{most:?}");
    assert!(most.pedestrians > suite.pedestrians, "{most:?}");
    for (flag, n, kind) in [("--vehicles", "20000", "vehicles"), ("--pedestrians", "100000", "pedestrians")] {
        let t0 = std::time::Instant::now();
        let out = bench(&["drive", "--town", "town2", "--traffic", "dynamic", flag, n]);
        fails_with(&out, &[&format!("{kind}: {n} asked, but town2 holds at most")]);
        // It used to take 64 s to fail (20000) or run out of MuJoCo's stack (5000).
        assert!(t0.elapsed().as_secs() < 30, "{:?}", t0.elapsed());
    }
    // At the capacity itself the world is built, and the drive says how many it placed.
    let cap = most.vehicles.to_string();
    let out = bench(&["drive", "--town", "town2", "--traffic", "dynamic", "--vehicles", &cap, "--pedestrians", "0", "--steps", "1"]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("traffic placed: "));
}

#[test]
fn a_finished_episode_whose_frame_log_was_deleted_is_driven_again_and_unrelated_runs_do_not_merge() {
    let d = tmp("frames");
    let run = d.join("run");
    let args = ["run", "--condition", "training", "--tasks", "straight", "--episodes-limit", "2", "--out", run.to_str().unwrap()];
    ok(&bench(&args));
    let frames: Vec<PathBuf> = std::fs::read_dir(run.join("frames")).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(frames.len(), 2);
    let log = std::fs::read(&frames[0]).unwrap();
    let results = std::fs::read_to_string(run.join("results.json")).unwrap();
    let strip = |t: &str| -> serde_json::Value {
        let mut v: serde_json::Value = serde_json::from_str(t).unwrap();
        v["provenance"] = serde_json::Value::Null;
        v
    };
    std::fs::remove_file(&frames[0]).unwrap();
    let out = bench(&args);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("2 episodes (1 run now)"), "{}", String::from_utf8_lossy(&out.stdout));
    assert_eq!(std::fs::read(&frames[0]).unwrap(), log, "the same log, driven again");
    assert_eq!(strip(&std::fs::read_to_string(run.join("results.json")).unwrap()), strip(&results));
    assert_eq!(std::fs::read_to_string(run.join("episodes.jsonl")).unwrap().lines().count(), 2);
    // Another driver's run of the same episodes: named as another run, not as an
    // episode that differs.
    let other = d.join("other");
    ok(&bench(&[
        "run",
        "--condition",
        "training",
        "--tasks",
        "straight",
        "--episodes-limit",
        "2",
        "--agent",
        "reference",
        "--out",
        other.to_str().unwrap(),
    ]));
    fails_with(
        &bench(&["merge", run.to_str().unwrap(), other.to_str().unwrap(), "-o", d.join("m").to_str().unwrap()]),
        &["is a shard of another run than", "agent"],
    );
    std::fs::remove_dir_all(&d).ok();
}
