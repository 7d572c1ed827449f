//! Learned drivers in the loop: the steppable episode and its sensor rigs, privileged
//! data only for privileged drivers, one GL context per renderer made current on every
//! render, TorchScript drivers in `bench run` (built and traced here from Rust, no
//! Python), their errors, determinism and provenance, and the traffic's fairness rule.

use mjdrive::actors::TrafficCounts;
use mjdrive::agents::spec::AgentOptions;
use mjdrive::agents::torchscript::{ExampleNet, TorchScriptAgent, TsConfig, example_module};
use mjdrive::agents::{Agent, AgentError, Observation};
use mjdrive::episode::{self, Episode, EpisodeSpec};
use mjdrive::learn::train::{TrainConfig, train};
use mjdrive::sensors::camera::CameraMount;
use mjdrive::sensors::render::{View, Want};
use mjdrive::sensors::rig::{ImageKinds, Rig};
use mjdrive::town::Town;
use mjdrive::world::{Control, Weather, World};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

mod common;
use common::{learnable_dataset, short_run_args, short_suite, synthetic_dataset};

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-learned-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &std::process::Output) {
    assert!(out.status.success(), "stdout: {}\nstderr: {}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

/// `bench` with the kernel pins (or their opt-out) of the caller's environment removed:
/// what the goldens check is `bench`'s defaults.
fn bench_with_default_kernels() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bench"));
    for k in mjdrive::provenance::KERNEL_PINS.iter().chain([&mjdrive::provenance::NATIVE_KERNELS]) {
        c.env_remove(k);
    }
    c
}

/// `bench cil-eval` of every row of `data`, one torch thread, as JSON.
fn cil_eval_all_args(model: &Path, data: &Path) -> Vec<String> {
    ["cil-eval", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap(), "--rows", "all", "--threads", "1", "--json"]
        .map(String::from)
        .to_vec()
}

/// `bench run` of `suite`'s first straight episode of the training condition, driven by
/// `agent` into `out`, then `extra`: the one-episode drive of the tests that train a
/// model of their own.
fn drive_one(suite: &Path, agent: &str, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec!["run", "--suite", suite.to_str().unwrap(), "--condition", "training", "--tasks", "straight"];
    args.extend(["--episodes-limit", "1", "--agent", agent, "--out", out.to_str().unwrap()]);
    args.extend_from_slice(extra);
    bench(&args)
}

/// The results of a `drive_one` run, after checking that it drove its episode to an
/// ending other than a failure.
fn drove_one(out: &Path, agent: &str) -> mjdrive::bench::report::Results {
    let recs = mjdrive::bench::runner::read_records(&out.join("episodes.jsonl")).unwrap();
    assert!(recs.len() == 1 && !recs[0].ending.starts_with("failed"), "{agent}: {:?}", recs.iter().map(|r| &r.ending).collect::<Vec<_>>());
    mjdrive::bench::report::load(out).unwrap()
}

fn ef_config() -> TsConfig {
    TsConfig { images: vec!["rgb".into(), "active_depth".into()], dtype: "uint8".into() }
}

/// Tests run on parallel threads of this process, and torch's random generator (weight
/// init, dropout) is global: tests that draw from it hold this lock, so a seeded run is
/// not disturbed by another test's draws.
fn torch_rng() -> std::sync::MutexGuard<'static, ()> {
    static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
    TORCH_RNG.lock().unwrap_or_else(|p| p.into_inner())
}

fn tiny_model(dir: &Path) -> PathBuf {
    let p = dir.join("tiny.pt");
    let _g = torch_rng();
    example_module(ExampleNet::Tiny, &ef_config(), 7, &p).unwrap();
    p
}

/// Drives straight at a fixed throttle and records what it was shown.
struct Probe {
    rig: Rig,
    seen: Vec<(usize, bool)>,
}

impl Agent for Probe {
    fn name(&self) -> String {
        "probe".into()
    }
    fn rig(&self) -> Rig {
        self.rig.clone()
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        self.seen.push((obs.cameras.len(), obs.privileged.is_some()));
        for c in obs.cameras {
            assert_eq!(c.images.rgb.len(), 200 * 88 * 3);
            assert_eq!(c.active_depth.len(), if self.rig.images.active_depth { 200 * 88 } else { 0 });
            assert!(c.images.seg.is_empty(), "only what the rig asks for is rendered");
        }
        Ok(Control { steer: 0.0, throttle: 0.4, brake: 0.0 })
    }
}

fn world(cams: Vec<CameraMount>) -> (Arc<Town>, World) {
    let t = Arc::new(Town::resolve("town2").unwrap());
    let w = World::with_traffic(t.clone(), Weather::by_id(14).unwrap(), cams, TrafficCounts { vehicles: 5, pedestrians: 5 }).unwrap();
    (t, w)
}

#[test]
fn the_episode_renders_the_agents_rig_and_hides_the_world_from_unprivileged_drivers() {
    let (t, mut w) = world(CameraMount::protocol_set());
    let r = mjdrive::plan::random_route(&t, 1, 100.0);
    let spec = EpisodeSpec::new(r.start, r.goal, TrafficCounts { vehicles: 5, pedestrians: 5 }, 3);
    let mut renderer = w.renderer().unwrap();
    let mut probe = Probe { rig: Rig::centre(ImageKinds { rgb: true, active_depth: true, ..ImageKinds::NONE }), seen: vec![] };
    let mut short = spec.clone();
    short.time_budget = Some(2.0);
    let res = episode::run(&mut w, &mut probe, &short, Some(&mut renderer), &Rig::none(), None).unwrap();
    assert_eq!(res.frames, 21);
    assert!(probe.seen.iter().all(|&(cams, privileged)| cams == 1 && !privileged), "{:?}", probe.seen);
    // Without a renderer a seeing rig is refused before anything is driven.
    let err = Episode::reset(&mut w, None, &short, &probe.rig, false).err().expect("refused").to_string();
    assert!(err.contains("no renderer"), "{err}");
    // A world without the rig's camera: the error names it.
    let (_, mut bare) = world(vec![]);
    let err = Episode::reset(&mut bare, None, &short, &probe.rig, false).err().expect("refused").to_string();
    assert!(err.contains("'center'") && err.contains("none"), "{err}");
}

#[test]
fn stepping_an_episode_by_hand_gives_the_same_log_as_the_loop() {
    let (t, mut w) = world(vec![]);
    let r = mjdrive::plan::random_route(&t, 4, 100.0);
    let mut spec = EpisodeSpec::new(r.start, r.goal, TrafficCounts { vehicles: 5, pedestrians: 5 }, 9);
    spec.time_budget = Some(15.0);
    let looped = episode::run(&mut w, &mut mjdrive::agents::expert::Expert::new(), &spec, None, &Rig::none(), None).unwrap();
    let mut expert = mjdrive::agents::expert::Expert::new();
    expert.reset();
    let mut ep = Episode::reset(&mut w, None, &spec, &Rig::none(), true).unwrap();
    while ep.done().is_none() {
        let c = expert.act(&ep.obs()).unwrap();
        let step = ep.step(c);
        assert!(step.obs.privileged.is_some());
        assert_eq!(step.info.frame as usize + 1, step.obs.measurements.frame as usize + 1);
    }
    let by_hand = ep.finish();
    assert_eq!(by_hand.ending, looped.ending);
    assert!(by_hand.log == looped.log, "the logs differ");
}

#[test]
fn renderers_of_two_worlds_on_one_thread_each_draw_through_their_own_context() {
    // A worker caches worlds for several weathers; their renders must not interfere.
    let t = Arc::new(Town::resolve("town1").unwrap());
    let cam = vec![CameraMount::protocol_set()[0].clone()];
    let mut a = World::new(t.clone(), Weather::by_id(1).unwrap(), cam.clone()).unwrap();
    let mut b = World::new(t.clone(), Weather::by_id(6).unwrap(), cam.clone()).unwrap();
    for w in [&mut a, &mut b] {
        let p = w.pose(3).unwrap();
        w.reset(p);
    }
    let alone = {
        let mut r = a.renderer().unwrap();
        a.render(&mut r, 0, View::Network, Want::ALL).unwrap()
    };
    let mut ra = a.renderer().unwrap();
    let mut rb = b.renderer().unwrap();
    let b1 = b.render(&mut rb, 0, View::Network, Want::ALL).unwrap();
    let a1 = a.render(&mut ra, 0, View::Network, Want::ALL).unwrap();
    let b2 = b.render(&mut rb, 0, View::Network, Want::ALL).unwrap();
    assert!(a1 == alone, "world A rendered through another context");
    assert!(b1 == b2);
    assert!(a1.rgb != b1.rgb, "two weathers look different");
}

#[test]
fn a_torchscript_driver_runs_the_benchmark_with_images_deterministically() {
    let d = tmp("run");
    let model = tiny_model(&d);
    let suite = short_suite(&d);
    let agent = format!("torchscript:{}", model.display());
    let args = |out: &Path, jobs: &str| short_run_args(&suite, "straight,navigation-dynamic", "2", &agent, out, &["--jobs", jobs]);
    let (a, b) = (d.join("a"), d.join("b"));
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&a, "1")).output().unwrap());
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&b, "2")).output().unwrap());
    let recs = mjdrive::bench::runner::read_records(&a.join("episodes.jsonl")).unwrap();
    assert_eq!(recs.len(), 4);
    for r in &recs {
        assert!(!r.ending.starts_with("failed"), "{}: {}", r.id.key(), r.ending);
        let fa = std::fs::read(a.join("frames").join(format!("{}.csv", r.id.key()))).unwrap();
        let fb = std::fs::read(b.join("frames").join(format!("{}.csv", r.id.key()))).unwrap();
        assert!(fa == fb, "frame logs of {} differ between runs", r.id.key());
        // The network drives: its controls are not constant.
        let log = episode::parse_frames_csv(&String::from_utf8(fa).unwrap()).unwrap();
        assert!(log.windows(2).any(|w| w[0].steer != w[1].steer), "{}", r.id.key());
    }
    let res = mjdrive::bench::report::load(&a).unwrap();
    assert!(!res.agent.privileged);
    assert_eq!(res.agent.rig.cameras, vec!["center".to_string()]);
    assert_eq!(res.agent.models.len(), 1);
    let bytes = std::fs::read(&model).unwrap();
    assert_eq!(res.agent.models[0].fnv1a64, format!("{:016x}", mjdrive::store::fnv_bytes(&bytes)));
    assert_eq!(res.provenance.libtorch, "2.15.0");
    let summary = std::fs::read_to_string(a.join("summary.md")).unwrap();
    assert!(summary.contains("not privileged") && summary.contains("fnv1a64"), "{summary}");
    // The run is bound to the weights, not to the path: the same file name with other
    // weights must not resume it (a retrained `best.ot` would mix two checkpoints).
    let cfg: mjdrive::bench::runner::RunConfig = serde_json::from_str(&std::fs::read_to_string(a.join("run.json")).unwrap()).unwrap();
    assert_eq!(cfg.model_hashes, vec![res.agent.models[0].fnv1a64.clone()]);
    {
        let _g = torch_rng();
        example_module(ExampleNet::Tiny, &ef_config(), 8, &model).unwrap();
    }
    let again = Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&a, "1")).output().unwrap();
    assert!(!again.status.success(), "a run resumed with other weights");
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("model_hashes") && err.contains(&res.agent.models[0].fnv1a64) && err.lines().count() == 1, "{err}");
}

/// `bench run --lockstep K`: an episode's log is a function of its id and K alone. The
/// same episodes with 1 or 2 workers, in a batch beside others or alone (padded), and
/// re-driven in a resumed run beside other partners, give the same bits.
#[test]
fn lockstep_episodes_depend_on_the_batch_size_alone() {
    let d = tmp("lockstep");
    let model = tiny_model(&d);
    let suite = short_suite(&d);
    let agent = format!("torchscript:{}", model.display());
    let run = |out: &Path, limit: &str, jobs: &str, k: &str, who: &str| {
        let args = short_run_args(&suite, "straight", limit, who, out, &["--jobs", jobs, "--lockstep", k]);
        ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().unwrap());
        let recs = mjdrive::bench::runner::read_records(&out.join("episodes.jsonl")).unwrap();
        let logs: Vec<Vec<u8>> =
            recs.iter().map(|r| std::fs::read(out.join("frames").join(format!("{}.csv", r.id.key()))).unwrap()).collect();
        let cfg: mjdrive::bench::runner::RunConfig = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
        let mut by_index: Vec<_> = recs.into_iter().zip(logs).collect();
        by_index.sort_by_key(|(r, _)| r.index);
        (by_index, cfg.batch)
    };
    let (three, k) = run(&d.join("three"), "3", "1", "4", &agent);
    assert_eq!(k, 4, "the tiny module takes any batch, so the run is lockstep");
    assert_eq!(three.len(), 3);
    let (two_jobs, _) = run(&d.join("two-jobs"), "3", "2", "4", &agent);
    assert!(three == two_jobs, "lockstep episodes depend on --jobs");
    // Episode 0 alone in its batch (three padding rows) drives as it did beside two others.
    let (alone, _) = run(&d.join("alone"), "1", "1", "4", &agent);
    assert!(alone[0] == three[0], "an episode's log depends on the episodes beside it in the batch");
    // A resumed run re-drives the episode whose log is gone (it shared a batch with
    // episode 0, of the same weather), now alone.
    let resumed = d.join("two-jobs");
    let key = three[2].0.id.key();
    std::fs::remove_file(resumed.join("frames").join(format!("{key}.csv"))).unwrap();
    let (again, _) = run(&resumed, "3", "2", "4", &agent);
    assert!(again == three, "episode {key} re-driven in a resumed run differs");
    // Another batch size is another run: its folder does not resume at this one.
    let other = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(short_run_args(&suite, "straight", "3", &agent, &d.join("three"), &["--lockstep", "2"]))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(!other.status.success() && err.contains("batch") && err.lines().count() == 1, "{err}");
    // A driver that does not batch runs one episode at a time, and run.json says so.
    let (expert, k) = run(&d.join("expert"), "1", "1", "4", "expert");
    assert_eq!((expert.len(), k), (1, 1));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn the_rust_module_and_its_torchscript_file_agree() {
    // The file loaded back gives finite controls from a rendered frame, and the same
    // ones each time (batch 1 on CPU is deterministic).
    let d = tmp("agree");
    let model = tiny_model(&d);
    let mut agent = TorchScriptAgent::load(&model, &AgentOptions::default()).unwrap();
    assert_eq!(agent.rig(), Rig::centre(ImageKinds { rgb: true, active_depth: true, ..ImageKinds::NONE }));
    let (t, mut w) = world(vec![CameraMount::protocol_set()[0].clone()]);
    let p = w.pose(2).unwrap();
    w.reset(p);
    let mut r = w.renderer().unwrap();
    let images = w.render(&mut r, 0, View::Network, Want::RGBD).unwrap();
    let ad = mjdrive::sensors::depth::active_channel(&images.depth, 200, 88);
    let cam = mjdrive::sensors::rig::CameraImages { camera: "center".into(), images, active_depth: ad };
    let m = w.measurements();
    let mut controls = vec![];
    for command in [mjdrive::plan::Command::FollowLane, mjdrive::plan::Command::Left, mjdrive::plan::Command::FollowLane] {
        let obs = Observation { measurements: &m, command, cameras: std::slice::from_ref(&cam), privileged: None };
        controls.push(agent.act(&obs).unwrap());
    }
    assert!(controls.iter().all(|c| c.steer.is_finite() && c.throttle.is_finite() && c.brake.is_finite()));
    assert_eq!(controls[0], controls[2], "same input, same output");
    assert_ne!(controls[0], controls[1], "the command selects another branch");
    drop(t);
}

#[test]
fn bad_torchscript_files_are_one_line_errors_naming_the_file() {
    let d = tmp("bad");
    let run = |agent: &str| {
        let out = bench(&[
            "run",
            "--condition",
            "new-town",
            "--episodes-limit",
            "1",
            "--tasks",
            "straight",
            "--agent",
            agent,
            "--out",
            d.join("run").to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(1), "{agent}");
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        err
    };
    // Not a TorchScript file at all.
    let junk = d.join("junk.pt");
    std::fs::write(&junk, b"this is not a zip archive").unwrap();
    let e = run(&format!("torchscript:{}", junk.display()));
    assert!(e.contains("junk.pt") && e.contains("not a TorchScript module"), "{e}");
    // A truncated model.
    let model = tiny_model(&d);
    let bytes = std::fs::read(&model).unwrap();
    let cut = d.join("cut.pt");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = run(&format!("torchscript:{}", cut.display()));
    assert!(e.contains("cut.pt") && e.contains("not a TorchScript module"), "{e}");
    // The right format, the wrong signature: forward takes one tensor.
    let one = d.join("one_input.pt");
    let mut f = |x: &[tch::Tensor]| vec![x[0].to_kind(tch::Kind::Float).mean(tch::Kind::Float).view([1, 1]).repeat([1, 3])];
    tch::CModule::create_by_tracing(
        "OneInput",
        "forward",
        &[tch::Tensor::zeros([1, 3, 88, 200], (tch::Kind::Uint8, tch::Device::Cpu))],
        &mut f,
    )
    .unwrap()
    .save(&one)
    .unwrap();
    let e = run(&format!("torchscript:{}", one.display()));
    assert!(e.contains("one_input.pt") && e.contains("wrong signature"), "{e}");
    // A config asking for what no rig serves.
    let lidar = d.join("lidar.pt");
    std::fs::copy(&model, &lidar).unwrap();
    std::fs::write(d.join("lidar.json"), r#"{"images": ["rgb", "lidar"]}"#).unwrap();
    let e = run(&format!("torchscript:{}", lidar.display()));
    assert!(e.contains("lidar.pt") && e.contains("'lidar'"), "{e}");
    // A missing file and an unknown agent kind.
    let e = run("torchscript:/no/such/model.pt");
    assert!(e.contains("/no/such/model.pt") && e.contains("cannot read"), "{e}");
    let e = run("policy:/no/model");
    assert!(e.contains("unknown agent 'policy:/no/model'"), "{e}");
}

#[test]
fn the_traffic_sees_every_ego_by_its_pose_and_speed_not_its_driver() {
    // A car running at a T-junction counts as committed, whoever drives it: the traffic
    // treats every connector from its lane as taken once it could no longer stop.
    let t = Arc::new(Town::resolve("town1").unwrap());
    let net = &t.network;
    let lane = (0..net.lanes.len())
        .find(|&l| {
            !matches!(net.lanes[l].kind, mjdrive::town::network::LaneKind::Connector { .. })
                && net.lanes[l].length > 60.0
                && net.lanes[l].next.iter().any(|&c| mjdrive::actors::vehicles::junction_entry(net, c).is_some())
        })
        .expect("a road lane into a T-junction");
    let mut w = World::new(t.clone(), Weather::by_id(1).unwrap(), vec![]).unwrap();
    let start = mjdrive::plan::LanePos { lane, s: net.lanes[lane].length - 45.0 };
    w.reset(start.pose(net));
    assert!(w.ego_occupancy().is_empty(), "at rest, far from the junction");
    let mut committed = None;
    for k in 0..60 {
        w.step(Control { steer: 0.0, throttle: 0.7, brake: 0.0 }).unwrap();
        if !w.ego_occupancy().is_empty() {
            committed = Some(k);
            break;
        }
    }
    let k = committed.expect("the approaching car was seen as committed");
    let occ = w.ego_occupancy();
    for c in &net.lanes[lane].next {
        assert!(occ.contains(c), "connector {c} of the lane is taken: {occ:?}");
    }
    assert!(k > 5, "not before it is close and fast");
}

#[test]
fn the_reference_driver_regression_slice_matches_its_golden_results() {
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/reference.json");
    let text = std::fs::read_to_string(&golden).unwrap();
    let g: mjdrive::bench::report::Results = serde_json::from_str(&text).unwrap();
    assert!(
        g.results.iter().all(|r| r.success_rate > 0.0 && r.success_rate < 100.0),
        "the slice must be able to catch a change of success either way"
    );
    let d = tmp("reference");
    let out = bench(&[
        "run",
        "--condition",
        "new-town-weather",
        "--tasks",
        "one-turn,navigation,navigation-dynamic",
        "--episodes-limit",
        "4",
        "--agent",
        "reference",
        "--out",
        d.to_str().unwrap(),
        "--check",
        golden.to_str().unwrap(),
    ]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("every metric matches"));
}

#[test]
fn bench_train_killed_and_resumed_writes_the_same_log_as_an_uninterrupted_run() {
    let d = tmp("train-kill");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    learnable_dataset(&data, 11);
    let cfg = d.join("tiny.toml");
    std::fs::write(
        &cfg,
        "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = 30\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
        10\ncheckpoint_every = 5\nvalidation_rows = 8\nseed = 1\n",
    )
    .unwrap();
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "--model",
            "ef",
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
    };
    let (whole, killed) = (d.join("whole"), d.join("killed"));
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&whole)).output().unwrap());
    let mut child = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(args(&killed))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let state = killed.join("state.json");
    let t0 = std::time::Instant::now();
    while !std::fs::read_to_string(&state).is_ok_and(|s| s.contains("\"iter\":10")) && t0.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at_kill = serde_json::from_str::<serde_json::Value>(&std::fs::read_to_string(&state).unwrap()).unwrap()["iter"].as_u64().unwrap();
    assert!(at_kill < 30, "killed before the end (checkpoint at {at_kill})");
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&killed)).output().unwrap());
    // Same rows but the samples/s column: the same curve, bit for bit.
    let strip = |p: &Path| {
        std::fs::read_to_string(p.join("log.csv")).unwrap().lines().map(|l| l.rsplit_once(',').unwrap().0.to_string()).collect::<Vec<_>>()
    };
    assert_eq!(strip(&whole), strip(&killed));
    assert_eq!(strip(&whole).len(), 31);
    // The same weights (the file's tensor order follows a hash map, so compare by name).
    let load = |p: &Path| -> std::collections::BTreeMap<String, tch::Tensor> {
        tch::Tensor::load_multi(p.join("last.ot")).unwrap().into_iter().collect()
    };
    let (a, b) = (load(&whole), load(&killed));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, t) in &a {
        assert!(t.equal(&b[k]), "tensor {k} differs");
    }
    // A corrupt checkpoint is refused, naming the file.
    std::fs::write(killed.join("last.ot"), b"junk").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&killed)).args(["--iters", "35"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("last.ot") && err.contains("not a checkpoint") && err.trim().lines().count() == 1, "{err}");
}

fn train_cfg(iters: u64) -> TrainConfig {
    TrainConfig {
        lr: 2e-4,
        lr_halve_every: 1000,
        batch: 8,
        iters,
        loss_weights: [0.5, 0.45, 0.05],
        beta: 0.95,
        validate_every: 5,
        checkpoint_every: 5,
        validation_rows: 8,
        seed: 3,
        skip_waiting: false,
        waiting_share: None,
        pull_away_share: None,
        bend_share: None,
        bend_share_from: 0,
        braking_share: None,
        braking_share_from: 0,
        steer_share: None,
        steer_share_from: 0,
        speed_jitter: None,
        speed_jitter_from: 0,
        speed_dropout: mjdrive::learn::net::SPEED_DROPOUT,
        init: mjdrive::learn::net::Init::Torch,
        lr_warmup: 0,
        fc1_norm: false,
        feature_norm: false,
        lr_fan_in: 0,
        lr_step: None,
        loss_step: None,
        driving: None,
    }
}

#[test]
fn training_lowers_the_loss_and_a_resumed_run_follows_the_same_curve() {
    let _g = torch_rng();
    tch::set_num_threads(1);
    let d = std::env::temp_dir().join(format!("mjdrive-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    learnable_dataset(&data, 11);
    let v = mjdrive::learn::net::Variant::parse("rgb").unwrap();
    let whole = train(&v, &data, &train_cfg(30), &d.join("whole"), tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    assert_eq!(whole.len(), 30);
    let first: f64 = whole[..5].iter().map(|r| r.loss).sum::<f64>() / 5.0;
    let last: f64 = whole[25..].iter().map(|r| r.loss).sum::<f64>() / 5.0;
    assert!(last < first, "loss {first:.4} -> {last:.4}");
    assert!(whole.iter().any(|r| r.val_loss.is_some()), "episode 9 is held out for validation");
    // Stopped after the checkpoint at 15, continued to 30: the same curve.
    train(&v, &data, &train_cfg(15), &d.join("resumed"), tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    let rest = train(&v, &data, &train_cfg(30), &d.join("resumed"), tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    assert_eq!(rest.first().map(|r| r.iter), Some(16));
    assert_eq!(rest.last().unwrap().loss, whole.last().unwrap().loss, "the resumed run follows the same curve");
    let log = std::fs::read_to_string(d.join("resumed").join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 31, "a header and one row per iteration");
    // Another model in the same folder, a corrupt checkpoint: clear errors.
    let e = train(
        &mjdrive::learn::net::Variant::parse("d").unwrap(),
        &data,
        &train_cfg(30),
        &d.join("whole"),
        tch::Device::Cpu,
        None,
        &mut |_| {},
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("holds another model") && e.contains("variant"), "{e}");
    let w = d.join("whole").join("last.ot");
    std::fs::write(&w, b"not a checkpoint").unwrap();
    let e = train(&v, &data, &train_cfg(31), &d.join("whole"), tch::Device::Cpu, None, &mut |_| {}, None).unwrap_err().to_string();
    assert!(e.contains("last.ot") && e.contains("not a checkpoint"), "{e}");
    std::fs::remove_dir_all(&d).ok();
}

/// Rows whose throttle label is set by the speed alone (1 at rest, 0.2 at 10 m/s) on
/// images that say nothing about it: only a network that reads its speed input fits them.
fn speed_dataset(dir: &Path, episodes: u64) {
    use mjdrive::dataset::{TARGETS, col};
    synthetic_dataset(dir, episodes, |e, r| {
        let speed = ((r * 7 + e as usize * 3) % 11) as f32;
        let mut t = [0f32; TARGETS];
        t[col::GAS] = 1.0 - 0.08 * speed;
        t[col::SPEED] = speed;
        t[col::COMMAND] = [2.0, 3.0, 4.0, 5.0][r % 4];
        (((r * 53 + e as usize * 29) % 200) as u8 + 20, t)
    });
}

/// Regression for the dead speed input (issue 36): with the protocol's two 0.5 dropouts
/// on the speed path, the first CPU experiment's networks gave the same controls at 0
/// and 9.5 m/s. Without them (`speed_dropout = 0`, every CPU recipe's setting, checked
/// here too) a short run on rows whose throttle only the speed tells keeps the path
/// live and the throttle answers the speed. (The run with the protocol's dropout, once
/// beside it here, measured 52 live units and a throttle span of 0.10 against 57 and
/// 0.46; it doubled the slowest test of the suite for a reading that does not change.)
#[test]
fn without_the_measurement_dropout_the_speed_input_stays_live_and_the_throttle_answers_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/train");
    for name in ["cil-cpu", "cil-experiment-cpu-2", "cil-experiment-cpu-3"] {
        let c = TrainConfig::load(&root.join(format!("{name}.toml"))).unwrap();
        assert_eq!(c.speed_dropout, 0.0, "configs/train/{name}.toml trains with dropout on the speed input");
    }
    let _g = torch_rng();
    tch::set_num_threads(1);
    let d = tmp("speed-input");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    speed_dataset(&data, 10);
    let v = mjdrive::learn::net::Variant::parse("rgb").unwrap();
    let sweep = mjdrive::learn::offline::sweep();
    let speeds = tch::Tensor::from_slice(&sweep).view([sweep.len() as i64, 1]);
    let cfg = TrainConfig { lr: 1e-3, batch: 16, validate_every: 1000, checkpoint_every: 1000, speed_dropout: 0.0, ..train_cfg(120) };
    let out = d.join("no-dropout");
    train(&v, &data, &cfg, &out, tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    let m = mjdrive::agents::cil::Trained::with_weights(&out, &out.join("last.ot")).unwrap();
    let live = m.measurement_units(&speeds).last().unwrap().live;
    let span = mjdrive::learn::offline::speed_response(&m, &data.join("data_00000_000.h5")).unwrap().throttle_span();
    assert!(live > 40 && span > 0.3, "without the dropout: {live} live units of the last measurement layer, throttle span {span}");
    std::fs::remove_dir_all(&d).ok();
}

/// Trains `v` into `out` and loads its last weights to drive: perception fc1's live
/// units on the first file's frames (`learn::offline::unit_activity`).
fn fc1_live_after_training(v: &mjdrive::learn::net::Variant, data: &Path, cfg: &TrainConfig, out: &Path) -> usize {
    train(v, data, cfg, out, tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    let m = mjdrive::agents::cil::Trained::with_weights(out, &out.join("last.ot")).unwrap();
    let units = mjdrive::learn::offline::unit_activity(&m, &data.join("data_00000_000.h5")).unwrap();
    units.iter().find(|u| u.layer == "perception0.fc1").expect("perception0.fc1 in unit_activity").live
}

/// Regression for the blind perception head (issue 36, results/issue36-probes/init/): with
/// the second CPU experiment's recipe (lr 1e-3 from the first step) Adam's first steps
/// push most of perception fc1's units below zero on every frame within 25 iterations
/// (3 of 512 live after 400 on the probe's collection), so no branch could see a light or
/// a car ahead; the third experiment's recipe keeps them. Both train EF from scratch on
/// the same real frames (route 209), at batch 16 for 25 iterations.
#[test]
fn the_cpu_recipe_keeps_the_perception_head_alive_where_the_old_one_lost_it() {
    let _g = torch_rng();
    tch::set_num_threads(1);
    let d = tmp("fc1-alive");
    let data = d.join("data");
    common::route_209_data(&data);
    let v = mjdrive::learn::net::Variant::parse("ef").unwrap();
    let mut live = vec![];
    for name in ["cil-experiment-cpu-2", "cil-experiment-cpu-3"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/train").join(format!("{name}.toml"));
        let base = TrainConfig::load(&path).unwrap();
        let cfg =
            TrainConfig { batch: 16, iters: 25, validate_every: 25, checkpoint_every: 25, validation_rows: 16, driving: None, ..base };
        live.push(fc1_live_after_training(&v, &data, &cfg, &d.join(name)));
    }
    eprintln!("perception fc1 live units of 512 after 25 iterations (cpu-2, cpu-3): {live:?}");
    // Measured on this data: 105 and 409.
    assert!(live[1] > 256 && live[1] >= 2 * live[0], "cpu-2 recipe: {}, cpu-3 recipe: {}", live[0], live[1]);
    std::fs::remove_dir_all(&d).ok();
}

/// A model trained with `fc1_norm` and `feature_norm` is rebuilt with their batch norms
/// when it is loaded to drive (their running statistics are in its weights file), and
/// its fc1 keeps live units on the frames it learnt from.
#[test]
fn a_model_trained_with_the_head_norms_is_loaded_with_them() {
    let _g = torch_rng();
    tch::set_num_threads(1);
    let d = tmp("head-norms");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    learnable_dataset(&data, 3);
    let v = mjdrive::learn::net::Variant::parse("ef").unwrap();
    let cfg = TrainConfig { fc1_norm: true, feature_norm: true, ..train_cfg(3) };
    assert!(fc1_live_after_training(&v, &data, &cfg, &d.join("m")) > 0);
    std::fs::remove_dir_all(&d).ok();
}

/// The CIL pipeline end to end on real data: a tiny dataset collected by `bench collect`,
/// `bench train` with model selection by driving (V_P), `bench export`, and the model
/// in `bench run` as `--agent cil:` and as `--agent torchscript:`.
#[test]
fn a_cil_model_trained_on_collected_data_is_selected_by_driving_exported_and_drives() {
    let d = tmp("cil");
    let data = d.join("data");
    common::route_209_data(&data);
    let suite = short_suite(&d);
    let cfg = d.join("tiny.toml");
    std::fs::write(
        &cfg,
        format!(
            "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = 40\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
            20\ncheckpoint_every = 10\nvalidation_rows = 8\nseed = 2\n\n[driving]\nsuite = \"{}\"\ntask = \"straight\"\nepisodes = 1\n",
            suite.display()
        ),
    )
    .unwrap();
    let model = d.join("ef");
    let train = || {
        bench(&[
            "train",
            "--model",
            "ef",
            "--data",
            data.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            model.to_str().unwrap(),
            "--threads",
            "2",
        ])
    };
    ok(&train());
    // The loss falls on real images.
    let log = std::fs::read_to_string(model.join("log.csv")).unwrap();
    let loss: Vec<f64> = log.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    assert_eq!(loss.len(), 40);
    let (first, last) = (loss[..8].iter().sum::<f64>() / 8.0, loss[32..].iter().sum::<f64>() / 8.0);
    assert!(last < first, "loss {first:.4} -> {last:.4}");
    // Two validation points, each driven on the three sets, the best kept.
    let rows = mjdrive::learn::train::validation_rows(&model).unwrap();
    assert_eq!(rows.iter().map(|r| r.iter).collect::<Vec<_>>(), vec![20, 40]);
    for r in &rows {
        assert_eq!(r.score.sets.iter().map(|s| (s.0.as_str(), s.2)).collect::<Vec<_>>(), vec![("V_w", 1), ("V_t", 1), ("V_wt", 1)]);
        let vp: f64 = r.score.sets.iter().zip([0.25, 0.25, 0.5]).map(|(s, w)| s.1 * w).sum();
        assert!((vp - r.score.vp).abs() < 1e-9);
        for set in ["V_w", "V_t", "V_wt"] {
            let res = mjdrive::bench::report::load(&model.join("validation").join(format!("iter_{:07}", r.iter)).join(set)).unwrap();
            assert_eq!(res.config.weathers.as_deref(), Some(&[if set == "V_t" { 1 } else { 14 }][..]), "{set}");
        }
    }
    let best: mjdrive::learn::train::Best = serde_json::from_str(&std::fs::read_to_string(model.join("best.json")).unwrap()).unwrap();
    let top = rows.iter().map(|r| r.score.vp).fold(f64::MIN, f64::max);
    assert_eq!(best.vp, top);
    // Among checkpoints of equal V_P, the lowest validation loss (then the earliest).
    let vl = mjdrive::learn::train::validation_losses(&model);
    let tied: Vec<u64> = rows.iter().filter(|r| r.score.vp == top).map(|r| r.iter).collect();
    assert_eq!(
        best.iteration,
        mjdrive::learn::train::best_row(&rows, &vl).unwrap().iter,
        "V_P ties {tied:?} with validation losses {vl:?}"
    );
    assert_eq!(std::fs::read(model.join("best.ot")).unwrap(), std::fs::read(model.join(&best.checkpoint)).unwrap());
    // Running the command again trains and drives nothing more.
    let again = train();
    ok(&again);
    assert!(String::from_utf8_lossy(&again.stdout).contains("already trained"));
    assert_eq!(mjdrive::learn::train::validation_rows(&model).unwrap().len(), 2);

    // Checkpoint round trip and export: the same outputs from the loaded model, a copy of
    // its checkpoint, and its TorchScript file. (Building a network draws its initial
    // weights from torch's global generator, which a seeded test in this process uses.)
    let _g = torch_rng();
    let t = mjdrive::agents::cil::Trained::open(&model).unwrap();
    assert!(t.weights.ends_with("best.ot"));
    // Offline scoring: `bench cil-eval` gives the figures of the driver run frame by frame
    // on the recorded camera images (batch 1, through the closed loop's input path), and
    // its speed bands count what `dataset stats` counts.
    let eval = bench(&cil_eval_all_args(&model, &data).iter().map(String::as_str).collect::<Vec<_>>());
    ok(&eval);
    let e: serde_json::Value = serde_json::from_slice(&eval.stdout).unwrap();
    let stats = bench(&["dataset", "stats", data.to_str().unwrap(), "--json"]);
    ok(&stats);
    let s: serde_json::Value = serde_json::from_slice(&stats.stdout).unwrap();
    assert_eq!(e["frames"], s["frames"]);
    assert_eq!(e["checkpoint"].as_str().map(|c| c.ends_with("best.ot")), Some(true), "{}", e["checkpoint"]);
    assert_eq!(
        e["per_branch"].as_array().unwrap().iter().map(|b| b["frames"].as_u64().unwrap()).sum::<u64>(),
        s["frames"].as_u64().unwrap()
    );
    // Both find the same follow-lane frames before a bend, in the town of collect.json,
    // and give each branch's braking over its moving frames.
    assert!(s["bend_frames"].is_u64(), "{}", s["bend_frames"]);
    assert_eq!(e["bend_frames"], s["bend_frames"]);
    // The same frames by distance to the corner: four bands, the waiting frames left out.
    let bands = e["bend_per_distance"].as_array().unwrap();
    assert_eq!(bands.iter().map(|b| b["band"].as_str().unwrap()).collect::<Vec<_>>(), ["0", "0-10", "10-20", "20-30"]);
    assert!(bands.iter().map(|b| b["frames"].as_u64().unwrap()).sum::<u64>() <= e["bend_frames"].as_u64().unwrap());
    for b in e["per_branch"].as_array().unwrap() {
        for k in ["label_braking_share", "braking_share"] {
            assert!((0.0..=1.0).contains(&b[k].as_f64().unwrap()), "{k} of {}", b["branch"]);
        }
    }
    // The turn heads' steer at four speed inputs: route 209 is straight, so it has no
    // turn frame and no figures (the Town 2 tables of results/issue37-probes/bends/ have).
    let turn_branches: u64 = e["per_branch"].as_array().unwrap()[1..3].iter().map(|b| b["frames"].as_u64().unwrap()).sum();
    assert_eq!((e["turn_frames"].as_u64(), turn_branches), (Some(0), 0));
    assert_eq!(e["turn_steer_response"], serde_json::json!([]));
    // The speed input's health: both measurement layers and the controls at four speeds
    // for every command.
    let layers: Vec<(String, u64, u64)> = e["speed_path"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| (l["layer"].as_str().unwrap().to_string(), l["live"].as_u64().unwrap(), l["units"].as_u64().unwrap()))
        .collect();
    assert_eq!(layers.iter().map(|l| (l.0.as_str(), l.2)).collect::<Vec<_>>(), [("measurements.fc0", 128), ("measurements.fc1", 128)]);
    assert!(layers.iter().all(|l| l.1 <= l.2));
    // Every fully connected ReLU layer's live units: towers, speed path, joint, branches.
    let act: Vec<(String, u64, u64)> = e["unit_activity"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| (l["layer"].as_str().unwrap().to_string(), l["live"].as_u64().unwrap(), l["units"].as_u64().unwrap()))
        .collect();
    let names: Vec<&str> = act.iter().map(|l| l.0.as_str()).collect();
    for (name, units) in [
        ("perception0.fc1", 512),
        ("perception0.fc2", 512),
        ("measurements.fc1", 128),
        ("joint", 512),
        ("branch3.fc1", 256),
        ("speed_branch.fc0", 256),
    ] {
        assert_eq!(act.iter().find(|l| l.0 == name).map(|l| l.2), Some(units), "{name} in {names:?}");
    }
    assert_eq!(act.len(), 2 + 2 + 1 + 4 * 2 + 2, "{names:?}");
    assert!(act.iter().all(|l| l.1 <= l.2) && act.iter().any(|l| l.1 > 0));
    let resp = &e["speed_response"];
    assert_eq!(resp["speeds"].as_array().unwrap().len(), 4);
    assert_eq!(resp["per_branch"].as_array().unwrap().iter().map(|b| b[1].as_array().unwrap().len()).collect::<Vec<_>>(), [4, 4, 4, 4]);
    // The committed D of the CPU experiment: its speed input is dead (0 of 128 units of
    // the last measurement layer answer any speed in 0-12 m/s), and cil-eval says so.
    let dead = bench(&[
        "cil-eval",
        "--model",
        Path::new(env!("CARGO_MANIFEST_DIR")).join("results/paper-cpu/models/d").to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--rows",
        "all",
        "--threads",
        "1",
    ]);
    ok(&dead);
    let said = String::from_utf8_lossy(&dead.stdout);
    assert!(said.contains("measurements.fc1 0/128") && said.contains("DEAD"), "{said}");
    for (b, sb) in e["per_speed"].as_array().unwrap().iter().zip(s["frames_per_speed"].as_array().unwrap()) {
        assert_eq!((&b["band"], &b["frames"], &b["waiting"]), (&sb["band"], &sb["frames"], &sb["waiting"]));
        for (k, sk) in [("label_throttle_mean", "kept_throttle_mean"), ("label_braking_share", "kept_braking_share")] {
            assert!((b[k].as_f64().unwrap() - sb[sk].as_f64().unwrap()).abs() < 1e-9, "{k} in band {}", b["band"]);
        }
    }
    let (mut n, mut sums) = (0usize, [0f64; 3]);
    for f in mjdrive::dataset::files(&data).unwrap() {
        use mjdrive::dataset::{Chunk, H, W, col};
        let c = Chunk::read(&f).unwrap();
        let px = H * W;
        for r in (0..c.rows()).filter(|&r| c.camera[r] == 0) {
            let images = mjdrive::sensors::render::Images {
                width: W as u32,
                height: H as u32,
                rgb: c.rgb[r * px * 3..(r + 1) * px * 3].to_vec(),
                depth: vec![],
                seg: c.seg[r * px..(r + 1) * px].to_vec(),
            };
            let cam = mjdrive::sensors::rig::CameraImages {
                camera: "centre".into(),
                images,
                active_depth: c.depth[r * px..(r + 1) * px].to_vec(),
            };
            let speed = tch::Tensor::from_slice(&[c.target(r, col::SPEED)]).view([1, 1]);
            let a = t.act(&t.images(&cam).unwrap(), &speed, &tch::Tensor::from_slice(&[c.target(r, col::COMMAND) as i64]), false);
            for (k, label) in [col::STEER, col::GAS, col::BRAKE].into_iter().enumerate() {
                sums[k] += (a.double_value(&[0, k as i64]) - c.target(r, label) as f64).abs();
            }
            n += 1;
        }
    }
    assert_eq!(n as u64, e["frames"].as_u64().unwrap());
    // Batches of 50 and batch 1 may round differently; a flipped brake threshold moves a
    // mean by 0.1 / frames.
    for (k, name, tol) in [(0, "steer", 1e-4), (1, "throttle", 2e-3), (2, "brake", 2e-3)] {
        let got = e["mae"][name].as_f64().unwrap();
        assert!((got - sums[k] / n as f64).abs() < tol, "{name} MAE {got} vs {} frame by frame", sums[k] / n as f64);
    }
    // This tiny set has no held-out episode; a bad --rows is refused.
    fails_with(
        &bench(&["cil-eval", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap()]),
        &["no held-out episodes", data.file_name().unwrap().to_str().unwrap()],
    );
    fails_with(
        &bench(&["cil-eval", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap(), "--rows", "some"]),
        &["--rows", "unknown rows 'some'"],
    );
    fails_with(
        &bench(&["cil-eval", "--model", model.to_str().unwrap(), "--data", data.to_str().unwrap(), "--rows", "all", "--threads", "0"]),
        &["--threads must be at least 1"],
    );
    let missing = d.join("no-such.ot");
    for cmd in ["cil-eval", "export"] {
        let mut args = vec![cmd, "--model", model.to_str().unwrap(), "--checkpoint", missing.to_str().unwrap()];
        args.extend(if cmd == "export" { ["-o", "/tmp/unused.pt"] } else { ["--data", data.to_str().unwrap()] });
        fails_with(&bench(&args), &["no-such.ot"]);
    }

    let copy = d.join("copy.ot");
    std::fs::copy(&t.weights, &copy).unwrap();
    let t2 = mjdrive::agents::cil::Trained::at(&model, Some(&copy)).unwrap();
    assert_eq!(t2.weights, copy);
    let pt = d.join("ef.pt");
    ok(&bench(&["export", "--model", model.to_str().unwrap(), "-o", pt.to_str().unwrap()]));
    let module = tch::CModule::load(&pt).unwrap();
    tch::manual_seed(11);
    for (k, command) in [2i64, 3, 4, 5, 0].into_iter().enumerate() {
        let x = (tch::Tensor::rand([1, 4, 88, 200], (tch::Kind::Float, tch::Device::Cpu)) * 255.0).to_kind(tch::Kind::Uint8);
        let speed = tch::Tensor::from_slice(&[k as f32 * 3.0]).view([1, 1]);
        let cmd = tch::Tensor::from_slice(&[command]);
        let a = t.act(&x, &speed, &cmd, false);
        assert!(a.equal(&t2.act(&x, &speed, &cmd, false)), "checkpoint round trip, command {command}");
        let b = tch::no_grad(|| module.forward_ts(&[x.shallow_clone(), speed.shallow_clone(), cmd.shallow_clone()])).unwrap();
        let diff = (&a - &b).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "the TorchScript export differs by {diff} (command {command})");
    }
    assert_eq!(
        std::fs::read_to_string(pt.with_extension("json")).unwrap().replace([' ', '\n'], ""),
        r#"{"images":["rgb","active_depth"],"dtype":"uint8"}"#
    );

    // Both drive an episode in `bench run`, and cil: with the released agent's restart
    // rule too; the results name the driver and the checkpoint it drove.
    for (k, agent) in
        [format!("cil:{}", model.display()), format!("torchscript:{}", pt.display()), format!("cil:{}+avoid-stopping", model.display())]
            .into_iter()
            .enumerate()
    {
        let out = d.join(format!("drive{k}"));
        ok(&drive_one(&suite, &agent, &out, &[]));
        let res = drove_one(&out, &agent);
        assert!(!res.agent.privileged);
        assert_eq!(res.agent.name, agent);
        if agent.starts_with("cil") {
            assert!(res.agent.models.iter().any(|m| m.path.ends_with("best.ot")), "{:?}", res.agent.models);
        }
    }

    // A TorchScript module has no speed branch for the restart rule to read.
    let ts = format!("torchscript:{}", pt.display());
    fails_with(&drive_one(&suite, &ts, &d.join("never"), &["--avoid-stopping"]), &["--avoid-stopping", "no speed branch"]);

    // A checkpoint of another variant, a truncated one: one-line errors naming the file.
    let rgb = d.join("rgb");
    std::fs::create_dir_all(&rgb).unwrap();
    let spec = std::fs::read_to_string(model.join("model.json")).unwrap();
    let mut spec: serde_json::Value = serde_json::from_str(&spec).unwrap();
    spec["variant"] = serde_json::to_value(mjdrive::learn::net::Variant::parse("rgb").unwrap()).unwrap();
    std::fs::write(rgb.join("model.json"), spec.to_string()).unwrap();
    std::fs::copy(model.join("best.ot"), rgb.join("last.ot")).unwrap();
    let bytes = std::fs::read(model.join("best.ot")).unwrap();
    let cut = d.join("cut");
    std::fs::create_dir_all(&cut).unwrap();
    std::fs::copy(model.join("model.json"), cut.join("model.json")).unwrap();
    std::fs::write(cut.join("last.ot"), &bytes[..bytes.len() / 2]).unwrap();
    for (dir, what) in [(&rgb, "variant 'rgb' needs"), (&cut, "not a checkpoint")] {
        let out = drive_one(&suite, &format!("cil:{}", dir.display()), &d.join("never"), &[]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("last.ot") && err.contains(what) && err.trim().lines().count() == 1, "{err}");
    }
    std::fs::remove_dir_all(&d).ok();
}

/// Rows whose steering is set by the raw depth (`depth_m`, 1-65 m, plus a left-right
/// ramp of a few centimetres) under images that say nothing about it.
fn fine_depth_dataset(dir: &Path, episodes: u64) {
    use mjdrive::dataset::{Chunk, H, TARGETS, W, col};
    for e in 0..episodes {
        let mut c = Chunk::default();
        for r in 0..40usize {
            let v = ((r * 37 + e as usize * 11) % 160) as u16;
            c.rgb.extend(std::iter::repeat_n(90u8, H * W * 3));
            c.depth.extend(std::iter::repeat_n(0u8, H * W));
            c.depth_m.extend((0..H * W).map(|i| 1000 + 400 * v + (i % W) as u16 / 4));
            c.seg.extend(std::iter::repeat_n(0u8, H * W));
            let mut t = [0f32; TARGETS];
            t[col::STEER] = (v as f32 - 80.0) / 80.0;
            t[col::GAS] = 0.5;
            t[col::SPEED] = 5.0;
            t[col::COMMAND] = [2.0, 3.0, 4.0, 5.0][r % 4];
            c.targets.extend_from_slice(&t);
            c.camera.push(0);
            c.trace.extend_from_slice(&[e as u32, r as u32, 1]);
        }
        c.write(&dir.join(format!("data_{e:05}_000.h5")), "{}").unwrap();
    }
}

/// `d-fine` reads active depth without the uint8 channel's rounding (issue 36's depth
/// resolution): training computes it from the rows' raw depth, the driver from the
/// camera's, and both give the network the same tensor; the model trains, its export
/// agrees with it, and it drives.
#[test]
fn a_d_fine_model_reads_unrounded_active_depth_in_training_and_driving_alike() {
    use mjdrive::dataset::{Chunk, H, W, col};
    use mjdrive::learn::data::{Loader, Needs};
    let _g = torch_rng();
    tch::set_num_threads(1);
    let d = tmp("d-fine");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    fine_depth_dataset(&data, 4);
    let files = mjdrive::dataset::files(&data).unwrap();
    let chunk = Chunk::read(&files[0]).unwrap();
    let fine_of = |r: usize| {
        mjdrive::sensors::depth::active_fine_channel(
            &chunk.depth_m[r * H * W..(r + 1) * H * W].iter().map(|&mm| mm as f32 / 1000.0).collect::<Vec<_>>(),
            W,
            H,
        )
    };

    // The loader's depth is the float fine channel of the row its label came from.
    let mut l = Loader::open(&files[..1], Needs { depth_fine: true, ..Needs::default() }, 5).unwrap();
    let b = l.batch(6).unwrap();
    let depth = b.depth.unwrap();
    assert_eq!((depth.kind(), depth.size()), (tch::Kind::Float, vec![6, H as i64, W as i64]));
    let steer: Vec<f32> = Vec::try_from(b.targets.select(1, 0)).unwrap();
    for (k, s) in steer.iter().enumerate() {
        let r = (0..chunk.rows()).find(|&r| chunk.target(r, col::STEER) == *s).unwrap();
        let got: Vec<f32> = Vec::try_from(depth.get(k as i64).flatten(0, -1)).unwrap();
        assert_eq!(got, fine_of(r), "row {k}");
        assert!(got.iter().any(|v| v.fract() != 0.0), "the fine channel is not rounded to levels");
    }

    // It trains, from the raw depth alone.
    let v = mjdrive::learn::net::Variant::parse("d-fine").unwrap();
    let model = d.join("model");
    let rows = train(&v, &data, &train_cfg(30), &model, tch::Device::Cpu, None, &mut |_| {}, None).unwrap();
    let (first, last) = (rows[..5].iter().map(|r| r.loss).sum::<f64>() / 5.0, rows[25..].iter().map(|r| r.loss).sum::<f64>() / 5.0);
    assert!(last < first, "loss {first:.4} -> {last:.4}");

    // The camera path (raw depth in metres) gives the tensor the dataset path gives.
    let t = mjdrive::agents::cil::Trained::open(&model).unwrap();
    let raw: Vec<f32> = chunk.depth_m[..H * W].iter().map(|&mm| mm as f32 / 1000.0).collect();
    let images = mjdrive::sensors::render::Images { width: W as u32, height: H as u32, rgb: vec![], depth: raw, seg: vec![] };
    let cam = mjdrive::sensors::rig::CameraImages { camera: "centre".into(), images, active_depth: vec![] };
    let from_camera = t.images(&cam).unwrap();
    let empty = tch::Tensor::zeros([1, H as i64, W as i64], (tch::Kind::Uint8, tch::Device::Cpu));
    let from_rows = t
        .rows_input(
            &tch::Tensor::zeros([1, H as i64, W as i64, 3], (tch::Kind::Uint8, tch::Device::Cpu)),
            &tch::Tensor::from_slice(&fine_of(0)).view([1, H as i64, W as i64]),
            &empty,
        )
        .unwrap();
    assert!(from_camera.equal(&from_rows), "camera and dataset paths disagree");

    // The export takes float images scaled to [0, 1] and agrees with the model.
    let pt = d.join("d-fine.pt");
    ok(&bench(&["export", "--model", model.to_str().unwrap(), "-o", pt.to_str().unwrap()]));
    assert_eq!(
        std::fs::read_to_string(pt.with_extension("json")).unwrap().replace([' ', '\n'], ""),
        r#"{"images":["active_depth_fine"],"dtype":"float32"}"#
    );
    let module = tch::CModule::load(&pt).unwrap();
    let (speed, cmd) = (tch::Tensor::from_slice(&[3.0f32]).view([1, 1]), tch::Tensor::from_slice(&[2i64]));
    let a = t.act(&from_camera, &speed, &cmd, false);
    let m = tch::no_grad(|| module.forward_ts(&[&from_camera / 255.0, speed.shallow_clone(), cmd.shallow_clone()])).unwrap();
    assert!((&a - &m).abs().max().double_value(&[]) < 1e-5, "export {m:?} vs model {a:?}");

    // Both drive a benchmark episode on the rendered raw depth.
    let suite = short_suite(&d);
    for (k, agent) in [format!("cil:{}", model.display()), format!("torchscript:{}", pt.display())].into_iter().enumerate() {
        let out = d.join(format!("drive{k}"));
        ok(&drive_one(&suite, &agent, &out, &[]));
        let res = drove_one(&out, &agent);
        assert!(res.agent.rig.images.depth && !res.agent.rig.images.active_depth, "{agent}: {:?}", res.agent.rig.images);
    }
    std::fs::remove_dir_all(&d).ok();
}

/// A one-line failure of `bench` whose message contains every one of `parts`.
fn fails_with(out: &std::process::Output, parts: &[&str]) {
    assert_eq!(out.status.code(), Some(1), "stdout: {}", String::from_utf8_lossy(&out.stdout));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(parts.iter().all(|p| err.contains(p)) && err.trim().lines().count() == 1, "{err}");
}

/// Monocular depth end to end on real images: `bench train-depth` lowers the loss,
/// `bench depth-eval` scores the held-out rows, est-ef trains on the estimate and drives
/// with it in the loop (its own estimator, the exported one, any TorchScript stand-in),
/// and wrong models or a changed estimator are one-line errors.
#[test]
fn the_depth_estimator_trains_scores_and_drives_est_ef() {
    let d = tmp("depth");
    let data = d.join("data");
    common::route_209_data(&data);
    // The split holds out episodes by file name: name the second file an episode-9
    // file, so the one route gives training rows and held-out rows.
    std::fs::rename(data.join("data_00000_001.h5"), data.join("data_00009_000.h5")).unwrap();
    let cfg = d.join("depth.toml");
    std::fs::write(
        &cfg,
        "lr = 1e-3\nlr_halve_every = 1000\nbatch = 8\niters = 40\nvalidate_every = 20\ncheckpoint_every = 10\nvalidation_rows = \
        16\nseed = 1\n",
    )
    .unwrap();
    let depth = d.join("depth");
    let train_into = |out: &Path, iters: &str| {
        bench(&[
            "train-depth",
            "--data",
            data.to_str().unwrap(),
            "--config",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--threads",
            "1",
            "--iters",
            iters,
        ])
    };
    let train_depth = |iters: &str| train_into(&depth, iters);
    ok(&train_depth("40"));
    // Stopped at 10 and resumed to 20: the first 20 rows of the 40-iteration curve, as
    // `bench train`'s (the schedule does not depend on the run's length).
    let halves = d.join("halves");
    ok(&train_into(&halves, "10"));
    ok(&train_into(&halves, "20"));
    let losses = |dir: &Path| {
        std::fs::read_to_string(dir.join("log.csv")).unwrap().lines().map(|l| l.split(',').nth(1).unwrap().to_string()).collect::<Vec<_>>()
    };
    assert_eq!(losses(&halves)[..], losses(&depth)[..21], "a resumed depth run follows the same curve");
    let log = std::fs::read_to_string(depth.join("log.csv")).unwrap();
    let rows: Vec<Vec<String>> = log.lines().skip(1).map(|l| l.split(',').map(String::from).collect()).collect();
    assert_eq!(rows.len(), 40);
    let mean = |r: &[Vec<String>]| r.iter().map(|x| x[1].parse::<f64>().unwrap()).sum::<f64>() / r.len() as f64;
    assert!(mean(&rows[32..]) < 0.7 * mean(&rows[..8]), "L1 log-depth {:.3} -> {:.3}", mean(&rows[..8]), mean(&rows[32..]));
    assert!(rows[39][3].parse::<f64>().is_ok(), "held-out abs-rel at the validation point");
    assert!(depth.join("loss.png").exists());
    assert!(String::from_utf8_lossy(&train_depth("40").stdout).contains("already trained"));

    // depth-eval: the held-out rows, per weather and per town, and a contact sheet.
    let out = bench(&["depth-eval", "--model", depth.to_str().unwrap(), "--data", data.to_str().unwrap(), "--json"]);
    ok(&out);
    let e: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let all = &e["overall"];
    let held_out = mjdrive::dataset::Chunk::read(&data.join("data_00009_000.h5")).unwrap().camera.len();
    assert_eq!(all["rows"].as_u64(), Some(held_out as u64));
    let m = |k: &str| all[k].as_f64().unwrap();
    assert!(m("abs_rel") > 0.0 && m("abs_rel") < 1.0 && m("rmse") > 0.0, "{all}");
    assert!(m("delta1") <= m("delta2") && m("delta2") <= m("delta3") && m("delta3") <= 1.0, "{all}");
    assert_eq!(e["weathers"]["w1"]["rows"], all["rows"]);
    assert_eq!(e["towns"]["town1"]["rows"], all["rows"]);
    assert!(e["test_weathers"].is_null() && !e["train_weathers"].is_null());
    assert!(depth.join("contact.png").exists() && depth.join("depth-eval.json").exists());
    // --all scores every row (for data the model never trained on, another town).
    let out = bench(&[
        "depth-eval",
        "--model",
        depth.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--all",
        "--json",
        "--out",
        d.join("all").to_str().unwrap(),
    ]);
    ok(&out);
    let every: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows_all: usize =
        mjdrive::dataset::files(&data).unwrap().iter().map(|f| mjdrive::dataset::Chunk::read(f).unwrap().camera.len()).sum();
    assert_eq!((every["episodes"].as_str(), every["overall"]["rows"].as_u64()), (Some("all"), Some(rows_all as u64)));

    // est-ef: trained on the estimate (no depth model: refused), recorded with it.
    let tcfg = d.join("tiny.toml");
    std::fs::write(
        &tcfg,
        "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = 10\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
        10\ncheckpoint_every = 10\nvalidation_rows = 8\nseed = 2\n",
    )
    .unwrap();
    let est = d.join("est-ef");
    let train = |extra: &[&str]| {
        bench(
            &[
                &[
                    "train",
                    "--model",
                    "est-ef",
                    "--data",
                    data.to_str().unwrap(),
                    "--config",
                    tcfg.to_str().unwrap(),
                    "--out",
                    est.to_str().unwrap(),
                    "--threads",
                    "2",
                ],
                extra,
            ]
            .concat(),
        )
    };
    fails_with(&train(&[]), &["est-ef", "--depth-model"]);
    ok(&train(&["--depth-model", depth.to_str().unwrap()]));
    let spec: mjdrive::learn::train::ModelSpec = serde_json::from_str(&std::fs::read_to_string(est.join("model.json")).unwrap()).unwrap();
    assert!(spec.variant.estimated && spec.depth_model.as_ref().is_some_and(|r| r.files.iter().any(|f| f.path.ends_with("last.ot"))));

    // The export carries the estimator: it reads rgb only and matches the Rust model.
    let pt = d.join("est-ef.pt");
    ok(&bench(&["export", "--model", est.to_str().unwrap(), "-o", pt.to_str().unwrap()]));
    assert_eq!(
        std::fs::read_to_string(pt.with_extension("json")).unwrap().replace([' ', '\n'], ""),
        r#"{"images":["rgb"],"dtype":"uint8"}"#
    );
    {
        let _g = torch_rng();
        let t = mjdrive::agents::cil::Trained::open(&est).unwrap();
        let module = tch::CModule::load(&pt).unwrap();
        tch::manual_seed(5);
        let rgb = (tch::Tensor::rand([1, 3, 88, 200], (tch::Kind::Float, tch::Device::Cpu)) * 255.0).to_kind(tch::Kind::Uint8);
        let est_depth = t.depth_model().unwrap().channel(&rgb).unwrap();
        let (speed, cmd) = (tch::Tensor::from_slice(&[4.0f32]).view([1, 1]), tch::Tensor::from_slice(&[2i64]));
        let a = t.act(&tch::Tensor::cat(&[&rgb, &est_depth], 1), &speed, &cmd, false);
        let b = tch::no_grad(|| module.forward_ts(&[rgb, speed, cmd])).unwrap();
        assert!((&a - &b).abs().max().double_value(&[]) < 1e-5);
    }

    // It drives with its estimator, with the exported estimator, and never sees depth.
    let depth_pt = d.join("depth.pt");
    ok(&bench(&["export", "--model", depth.to_str().unwrap(), "-o", depth_pt.to_str().unwrap()]));
    let suite = short_suite(&d);
    let agent = format!("cil:{}", est.display());
    let run = |out: &str, extra: &[&str]| drive_one(&suite, &agent, &d.join(out), extra);
    let ts_depth = format!("torchscript:{}", depth_pt.display());
    for (out, extra) in [("own", vec![]), ("exported", vec!["--depth-model", ts_depth.as_str()])] {
        ok(&run(out, &extra));
        let res = drove_one(&d.join(out), out);
        assert!(res.agent.rig.images.rgb && !res.agent.rig.images.active_depth && !res.agent.rig.images.depth, "{out}");
        assert!(
            res.agent.models.iter().any(|m| m.path.ends_with(if out == "own" { "depth/last.ot" } else { "depth.pt" })),
            "{out}: {:?}",
            res.agent.models
        );
    }
    assert!(mjdrive::bench::report::load(&d.join("exported")).unwrap().agent.name.ends_with(&format!("+depth={ts_depth}")));

    // A depth model of the wrong shape, --depth-model for a driver that reads depth, and
    // an estimator that changed since est-ef was trained: one-line errors.
    let wrong = d.join("wrong.pt");
    {
        let mut f = |inp: &[tch::Tensor]| vec![inp[0].to_kind(tch::Kind::Float)];
        let ins = [tch::Tensor::zeros([1, 3, 88, 200], (tch::Kind::Uint8, tch::Device::Cpu))];
        tch::CModule::create_by_tracing("Wrong", "forward", &ins, &mut f).unwrap().save(&wrong).unwrap();
    }
    fails_with(
        &run("never", &["--depth-model", &format!("torchscript:{}", wrong.display())]),
        &["wrong.pt", "wrong signature", "[1, 3, 88, 200]"],
    );
    fails_with(
        &bench(&[
            "run",
            "--condition",
            "training",
            "--agent",
            "expert",
            "--depth-model",
            depth.to_str().unwrap(),
            "--out",
            d.join("never").to_str().unwrap(),
        ]),
        &["--depth-model", "expert"],
    );
    ok(&train_depth("41"));
    fails_with(&run("never", &[]), &["changed since training"]);
    std::fs::remove_dir_all(&d).ok();
}

/// The arguments of the golden EF runs: four new-town-weather episodes, two jobs.
fn golden_run(model: &Path, out: &Path, tasks: &str, limit: &str) -> Vec<String> {
    let args = [
        "run",
        "--condition",
        "new-town-weather",
        "--tasks",
        tasks,
        "--episodes-limit",
        limit,
        "--jobs",
        "2",
        "--torch-threads",
        "1",
        // One episode at a time, as the golden was made: the lockstep runner's own
        // guarantees are tested in `lockstep_episodes_depend_on_the_batch_size_alone`.
        "--lockstep",
        "1",
    ];
    let mut v: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    v.extend(["--agent".into(), format!("cil:{}", model.display()), "--out".into(), out.display().to_string()]);
    v
}

/// The committed EF model the learned goldens guard: the DAgger run's (issue 37), chosen
/// by 50 validation episodes, which drives (results/dagger-cpu-4/), in place of the first
/// CPU experiment's, which stalled in most episodes (results/paper-cpu/).
const GOLDEN_EF: &str = "results/dagger-cpu-4/models/ef";

/// The committed EF model scored offline (`bench cil-eval`, one torch thread, kernels
/// pinned by `bench`) on fixed textured frames made here, not rendered, against
/// `tests/golden/learned-ef-offline/scores.json`: the errors overall and per branch,
/// and the controls of every branch at four speeds, to the last bit. With the render
/// golden (tests/sensors.rs) it splits the driving golden's CPU-kind question in two: a
/// kind that draws the golden pixels but misses this one computes the network itself
/// differently (libtorch's kernels), one that matches both must differ elsewhere.
/// `verified-on.txt` lists the kinds where it was reproduced (there a difference
/// fails); elsewhere a difference is reported and passes. After an intended change:
/// `MJDRIVE_BLESS_OFFLINE=1 cargo test --release --test learned offline_scores`.
#[test]
fn the_committed_ef_models_offline_scores_have_the_golden_bits_on_verified_cpu_kinds() {
    use mjdrive::dataset::{Chunk, H, TARGETS, W, col};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = root.join("tests/golden/learned-ef-offline");
    let d = tmp("offline-golden");
    let data = d.join("data");
    std::fs::create_dir_all(&data).unwrap();
    // 24 frames of seeded noise over a brightness ramp, every command, speeds 0-11 m/s.
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut byte = |base: usize| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (base + (rng % 64) as usize).min(255) as u8
    };
    let mut c = Chunk::default();
    for r in 0..24usize {
        for i in 0..H * W {
            let ramp = 40 + 120 * (i % W) / W + 40 * (i / W) / H;
            for _ in 0..3 {
                c.rgb.push(byte(ramp));
            }
            c.depth.push(byte(ramp / 2));
        }
        c.depth_m.extend(std::iter::repeat_n(0u16, H * W));
        c.seg.extend(std::iter::repeat_n(0u8, H * W));
        let mut t = [0f32; TARGETS];
        t[col::STEER] = 0.1;
        t[col::GAS] = 0.5;
        t[col::SPEED] = (r % 12) as f32;
        t[col::COMMAND] = [2.0, 3.0, 4.0, 5.0][r % 4];
        c.targets.extend_from_slice(&t);
        c.camera.push(0);
        c.trace.extend_from_slice(&[0, r as u32, 1]);
    }
    c.write(&data.join("data_00000_000.h5"), "{}").unwrap();
    let model = root.join(GOLDEN_EF);
    let out = bench_with_default_kernels().args(cil_eval_all_args(&model, &data)).output().expect("run bench");
    ok(&out);
    let e: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(e["frames"], 24);
    // (speed_response's frame names the file, under this run's temporary folder.)
    let response = serde_json::json!({"speeds": e["speed_response"]["speeds"], "per_branch": e["speed_response"]["per_branch"]});
    assert!(response["per_branch"].as_array().is_some_and(|b| b.len() == 4), "{}", e["speed_response"]);
    let got = serde_json::json!({"mae": e["mae"], "per_branch": e["per_branch"], "speed_response": response});
    let file = dir.join("scores.json");
    if std::env::var("MJDRIVE_BLESS_OFFLINE").is_ok_and(|v| v == "1") {
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(&file, serde_json::to_string_pretty(&got).unwrap() + "\n").unwrap();
        eprintln!("wrote {} on {}", file.display(), mjdrive::provenance::cpu_kind());
        return;
    }
    let gold: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    let moved: Vec<String> = ["mae", "per_branch", "speed_response"].into_iter().filter(|k| gold[k] != got[k]).map(String::from).collect();
    common::cpu_kind_verdict(
        &dir.join("verified-on.txt"),
        &format!("the committed EF model's offline scores ({})", file.display()),
        &moved,
        "libtorch computes the network otherwise on this kind, on the same inputs",
    );
}

/// The committed EF model (`GOLDEN_EF`, half precision) drives four new-town-weather episodes and must reproduce the golden
/// results: a change to rendering, the network code, the driver's post-processing or the
/// loop that moves learned driving fails here, not only one that moves the expert.
/// `bench` pins libtorch's kernels at AVX2 (`perf::pin_kernels`), so that one golden
/// holds on every x86-64 CPU with AVX2; unpinned, an Intel Xeon, an AVX2 EPYC and an
/// AVX-512 EPYC drove this model three ways. `verified-on.txt` lists the CPU kinds on
/// which the pinned run was seen to reproduce the golden: there a difference fails. On a
/// kind never checked, a difference is reported (what differs, and how to add the kind)
/// and passes: the pins are documented to give the same bits (MKL's CBWR) or run the same
/// kernels (oneDNN and ATen capped at AVX2), but only a run on that CPU shows it. After
/// an intended change: `bench run` with these arguments and copy its results.json over
/// `pinned.json`.
#[test]
fn the_committed_ef_model_drives_the_one_golden_with_kernels_pinned_at_avx2() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let model = root.join(GOLDEN_EF);
    let dir = root.join("tests/golden/learned-ef");
    let d = tmp("golden-ef");
    let args = golden_run(&model, &d.join("run"), "straight,one-turn", "2");
    let out = bench_with_default_kernels().args(&args).output().expect("run bench");
    ok(&out);
    let res = mjdrive::bench::report::load(&d.join("run")).unwrap();
    assert!(!res.agent.privileged);
    assert_eq!(res.episodes_done, 4);
    let machine = &res.provenance.machine;
    for (k, v) in mjdrive::provenance::PINNED {
        assert!(machine.contains(&format!("{k}={v}")), "the run is not pinned ({k}={v}): {machine}");
    }
    let gold = mjdrive::bench::report::load_file(&dir.join("pinned.json")).unwrap();
    assert_eq!(gold.config.agent, format!("cil:{GOLDEN_EF}"), "pinned.json: made with another model");
    let diff = mjdrive::bench::report::diff(&gold.results, &res.results);
    let held = common::cpu_kind_verdict(
        &dir.join("verified-on.txt"),
        &format!("the pinned run against pinned.json (made on {})", gold.provenance.machine),
        &diff,
        &format!("the AVX2 pins do not make this kind drive as those; the run is kept in {}", d.display()),
    );
    if !held {
        return;
    }
    // MJDRIVE_NATIVE_KERNELS=1 leaves the kernels to the CPU and the provenance says so
    // (one episode: only the provenance is checked, and the golden's four take a minute).
    let native = bench_with_default_kernels()
        .args(golden_run(&model, &d.join("native"), "straight", "1"))
        .env(mjdrive::provenance::NATIVE_KERNELS, "1")
        .output()
        .expect("run bench");
    ok(&native);
    let machine = mjdrive::bench::report::load(&d.join("native")).unwrap().provenance.machine;
    assert!(mjdrive::provenance::KERNEL_PINS.iter().all(|k| !machine.contains(k)), "{machine}");
    std::fs::remove_dir_all(&d).ok();
}

/// The training config of the dagger tests' rounds: 4 iterations of warm start, rounds
/// of 4, a validation point at each round's end (`iters` is set by the rounds).
const DAGGER_TRAIN: &str = "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = 1\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\n\
                            validate_every = 4\ncheckpoint_every = 2\nvalidation_rows = 8\nseed = 2\n";

/// `bench train --model ef` on `data` with `cfg` for `iters` iterations into `out`, on
/// one thread: the small trained folders the dagger and keep tests start from.
fn bench_train_ef(data: &Path, cfg: &Path, iters: &str, out: &Path) -> std::process::Output {
    bench(&[
        "train",
        "--model",
        "ef",
        "--data",
        data.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--iters",
        iters,
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "1",
    ])
}

#[test]
fn bench_dagger_rounds_label_the_learners_states_select_every_round_and_resume_bitwise_after_kills() {
    let d = tmp("dagger");
    let data = d.join("data");
    common::route_209_data(&data);
    let suite = short_suite(&d);
    let train = DAGGER_TRAIN;
    let selected = d.join("selected.toml");
    std::fs::write(&selected, format!("{train}\n[driving]\nsuite = \"{}\"\ntask = \"straight\"\nepisodes = 1\n", suite.display())).unwrap();
    let plain = d.join("plain.toml");
    std::fs::write(&plain, train).unwrap();
    // Two rounds of one episode capped at 6 s: the first mostly the expert's, the second
    // half the learner's. With selection, the rounds' checkpoints drive 2 validation
    // episodes a set (`select_episodes`), the warm start's its training config's 1.
    let dagger_cfg = |name: &str, train: &Path, beta: &str, extra: &str| {
        let p = d.join(name);
        std::fs::write(
            &p,
            format!(
                "train = \"{}\"\nwarm_iters = 4\nrounds = 2\nround_iters = 4\nround_hours = 0.001\nbeta = [{beta}]\nepisode_s = 6.0\nall_branches = true\njobs = 1\n{extra}",
                train.display()
            ),
        )
        .unwrap();
        p
    };
    // The rounds' speed jitter and steer share on: their draws, every branch's labels
    // with its row weights, resume bitwise after the kills as the rest does.
    let with_selection = dagger_cfg("d1.toml", &selected, "0.9, 0.5", "select_episodes = 2\nspeed_jitter = 0.5\nsteer_share = 0.3\n");
    let without = dagger_cfg("d2.toml", &plain, "0.9, 0.5", "speed_jitter = 0.5\nsteer_share = 0.3\n");
    let run = |cfg: &Path, out: &Path, extra: &[&str], failpoint: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_bench"));
        c.args(["dagger", "--model", "ef", "--data", data.to_str().unwrap(), "--config", cfg.to_str().unwrap()])
            .args(["--out", out.to_str().unwrap(), "--threads", "1"])
            .args(extra);
        if let Some(f) = failpoint {
            c.env("MJDRIVE_FAILPOINT", f);
        }
        c.output().unwrap()
    };
    // Killed after round 1's drive (before it is marked done), then in round 2's training.
    let m = d.join("m");
    let killed = run(&with_selection, &m, &["--rounds", "1"], Some("dagger:drive"));
    assert!(!killed.status.success());
    // The log has the rounds done before the kill (round 0 here).
    let rounds_logged = |m: &Path| -> Vec<String> {
        let csv = std::fs::read_to_string(m.join("dagger.csv")).unwrap_or_default();
        csv.lines().skip(1).map(|l| l.split(',').next().unwrap_or("").to_string()).collect()
    };
    assert_eq!(rounds_logged(&m), vec!["0"]);
    ok(&run(&with_selection, &m, &["--rounds", "1"], None));
    assert!(!m.join("rounds/r02").exists());
    assert!(!run(&with_selection, &m, &[], Some("checkpoint:weights")).status.success());
    ok(&run(&with_selection, &m, &[], None));
    // The same run uninterrupted, without selection drives: the same weights, learners
    // and round data, byte for byte (selection never touches training).
    let a = d.join("a");
    ok(&run(&without, &a, &[], None));
    let same = |f: &str| assert!(std::fs::read(m.join(f)).unwrap() == std::fs::read(a.join(f)).unwrap(), "{f} differs");
    same("last.ot");
    for r in ["r01", "r02"] {
        same(&format!("rounds/{r}/learner.ot"));
        same(&format!("rounds/{r}/data/episodes.jsonl"));
        for f in mjdrive::dataset::files(&m.join(format!("rounds/{r}/data"))).unwrap() {
            same(&format!("rounds/{r}/data/{}", f.file_name().unwrap().to_string_lossy()));
        }
    }
    assert_ne!(std::fs::read(m.join("rounds/r01/learner.ot")).unwrap(), std::fs::read(m.join("rounds/r02/learner.ot")).unwrap());
    // Every round's checkpoint was driven on the validation pairs; the best is kept.
    let vals: Vec<u64> = mjdrive::learn::train::validation_rows(&m).unwrap().iter().map(|r| r.iter).collect();
    assert_eq!(vals, vec![4, 8, 12]);
    let episodes: Vec<Vec<usize>> =
        mjdrive::learn::train::validation_rows(&m).unwrap().iter().map(|r| r.score.sets.iter().map(|s| s.2).collect()).collect();
    assert_eq!(episodes, vec![vec![1; 3], vec![2; 3], vec![2; 3]], "select_episodes from round 1 on");
    // Without a [driving] table there is nothing for select_episodes to set: refused at once.
    let nothing = dagger_cfg("d4.toml", &plain, "0.9, 0.5", "select_episodes = 2\n");
    let refused = run(&nothing, &d.join("n"), &[], None);
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("select_episodes: the training config has no [driving] table"),
        "{refused:?}"
    );
    assert!(!d.join("n/last.ot").exists());
    assert!(m.join("best.ot").exists() && m.join("dagger.png").exists());
    let csv = std::fs::read_to_string(m.join("dagger.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.iter().map(|r| (r[0], r[2])).collect::<Vec<_>>(), vec![("0", "4"), ("1", "8"), ("2", "12")], "{csv}");
    assert!(rows.iter().all(|r| r[7].parse::<f64>().is_ok()), "a round without V_P: {csv}");
    // Round 2's data: the CIL layout with who drove each frame, labelled by the expert.
    let entries: Vec<mjdrive::dataset::EpisodeEntry> = mjdrive::store::read_jsonl(&m.join("rounds/r02/data/episodes.jsonl")).unwrap();
    assert!(!entries.is_empty());
    for e in &entries {
        assert_eq!(e.round, Some(2));
        assert_eq!(e.status, "kept: timeout", "a 6 s episode of a 117 m route times out");
        assert!(e.frames > 0 && e.learner_frames.unwrap() > 0 && e.learner_frames.unwrap() < e.frames, "{e:?}");
    }
    let (mut expert_rows, mut learner_rows, mut learner_differs) = (0, 0, 0);
    for f in mjdrive::dataset::files(&m.join("rounds/r02/data")).unwrap() {
        let c = mjdrive::dataset::Chunk::read(&f).unwrap();
        assert_eq!(c.driver.len(), c.rows(), "{}", f.display());
        // Every branch's labels (all_branches): the commanded one is the row's label.
        assert_eq!(c.branches.len(), 12 * c.rows());
        for row in 0..c.rows() {
            let b = mjdrive::learn::net::branch_of(c.target(row, 24) as u8) as usize;
            assert_eq!(&c.branches[row * 12 + b * 3..row * 12 + b * 3 + 3], &[0, 1, 2].map(|k| c.target(row, k))[..]);
        }
        for row in (0..c.rows()).filter(|&r| c.camera[r] == 0) {
            let (label, applied) = (
                [0, 1, 2].map(|k| c.target(row, k)),
                [5, 6, 7].map(|k| c.target(row, k)), // steer, gas, brake as applied
            );
            if c.driver[row] == mjdrive::dataset::DRIVER_EXPERT {
                expert_rows += 1;
                assert_eq!(label, applied, "the expert drove: its label is what was applied");
            } else {
                learner_rows += 1;
                learner_differs += (label != applied) as usize;
            }
        }
    }
    assert!(expert_rows > 0 && learner_rows > 0 && learner_differs > 0, "{expert_rows} {learner_rows} {learner_differs}");
    // Round 0 from a finished training of the same recipe, its recorded wall time its compute.
    let bc = d.join("bc");
    ok(&bench_train_ef(&data, &plain, "4", &bc));
    let w = d.join("w");
    let warm = |src: &Path| run(&without, &w, &["--rounds", "0", "--warm-start", src.to_str().unwrap()], None);
    let no_wall = warm(&bc);
    assert!(String::from_utf8_lossy(&no_wall.stderr).contains("stage.wall"), "{}", String::from_utf8_lossy(&no_wall.stderr));
    std::fs::write(bc.join("stage.wall"), "1800").unwrap();
    assert!(String::from_utf8_lossy(&warm(&a).stderr).contains("not this run's behaviour cloning"), "a dagger folder is no warm start");
    ok(&warm(&bc));
    assert_eq!(std::fs::read(w.join("last.ot")).unwrap(), std::fs::read(bc.join("last.ot")).unwrap());
    let csv = std::fs::read_to_string(w.join("dagger.csv")).unwrap();
    assert!(csv.lines().nth(1).unwrap().starts_with("0,,4,") && csv.lines().nth(1).unwrap().ends_with(",0.5000"), "{csv}");
    // The folder refuses another run's settings, naming the field.
    let other = dagger_cfg("d3.toml", &selected, "0.9, 0.4", "select_episodes = 2\nspeed_jitter = 0.5\n");
    let refused = run(&other, &m, &[], None);
    assert_eq!(refused.status.code(), Some(1));
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.lines().any(|l| l.starts_with("error:") && l.contains("holds another dagger run") && l.contains("config.beta")), "{err}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn dagger_round_lr_trains_the_rounds_at_their_own_rate_and_leaves_the_warm_start_as_it_was() {
    let d = tmp("dagger-round-lr");
    let data = d.join("data");
    common::route_209_data(&data);
    let plain = d.join("plain.toml");
    std::fs::write(&plain, DAGGER_TRAIN).unwrap();
    let bc = d.join("bc");
    ok(&bench_train_ef(&data, &plain, "4", &bc));
    std::fs::write(bc.join("stage.wall"), "60").unwrap();
    let before = std::fs::read_to_string(bc.join("log.csv")).unwrap();
    let cfg = d.join("fine.toml");
    std::fs::write(
        &cfg,
        format!(
            "train = \"{}\"\nwarm_iters = 4\nrounds = 1\nround_iters = 4\nround_hours = 0.001\nbeta = [0.5]\nepisode_s = 6.0\njobs = 1\n\
             round_lr = 5e-5\nspeed_jitter = 0.5\nsteer_share = 0.3\n",
            plain.display()
        ),
    )
    .unwrap();
    let w = d.join("w");
    ok(&bench(&[
        "dagger",
        "--model",
        "ef",
        "--data",
        data.to_str().unwrap(),
        "--config",
        cfg.to_str().unwrap(),
        "--out",
        w.to_str().unwrap(),
        "--threads",
        "1",
        "--warm-start",
        bc.to_str().unwrap(),
    ]));
    // The log's lr column (the eighth): the warm start's rows as they were, the round's
    // four at round_lr.
    let log = std::fs::read_to_string(w.join("log.csv")).unwrap();
    assert!(log.starts_with(&before), "the warm start's rows changed:\n{log}");
    let lrs: Vec<(u64, f64)> =
        log.lines().skip(1).map(|l| l.split(',').collect::<Vec<_>>()).map(|f| (f[0].parse().unwrap(), f[7].parse().unwrap())).collect();
    assert_eq!(lrs, vec![(1, 2e-4), (2, 2e-4), (3, 2e-4), (4, 2e-4), (5, 5e-5), (6, 5e-5), (7, 5e-5), (8, 5e-5)], "{log}");
    let spec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(w.join("model.json")).unwrap()).unwrap();
    assert_eq!(spec["config"]["lr_step"], serde_json::json!({"at": 4, "lr": 5e-5}));
    // The rounds' speed jitter, as round_lr, from the warm start's end on.
    assert_eq!((&spec["config"]["speed_jitter"], &spec["config"]["speed_jitter_from"]), (&serde_json::json!(0.5), &serde_json::json!(4)));
    assert_eq!((&spec["config"]["steer_share"], &spec["config"]["steer_share_from"]), (&serde_json::json!(0.3), &serde_json::json!(4)));
    // A step inside iterations already trained is another run: refused, naming the field.
    let early = d.join("early.toml");
    std::fs::write(&early, format!("{}\n[lr_step]\nat = 2\nlr = 5e-5\n", std::fs::read_to_string(&plain).unwrap())).unwrap();
    let refused = bench_train_ef(&data, &early, "8", &bc);
    assert!(!refused.status.success());
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(err.contains("holds another model") && err.contains("lr_step"), "{err}");
    std::fs::remove_dir_all(&d).ok();
}

/// `bench keep`: a checkpoint of a trained folder becomes a half-precision `cil:` folder
/// (what the results commit), its weights the source's rounded to float16 and its
/// source named by hash; a folder holding a model and a corrupt checkpoint are refused
/// in one line naming the path.
#[test]
fn bench_keep_writes_a_half_precision_cil_folder_of_the_chosen_checkpoint() {
    use tch::{Kind, Tensor};
    let d = tmp("keep");
    let data = d.join("data");
    common::route_209_data(&data);
    let cfg = d.join("t.toml");
    std::fs::write(&cfg, DAGGER_TRAIN).unwrap();
    let m = d.join("m");
    ok(&bench_train_ef(&data, &cfg, "4", &m));
    let ck = m.join("last.ot");
    let kept = d.join("kept");
    let keep = |out: &Path, ck: &Path| {
        bench(&["keep", "--model", m.to_str().unwrap(), "--checkpoint", ck.to_str().unwrap(), "--out", out.to_str().unwrap()])
    };
    ok(&keep(&kept, &ck));
    let hash = format!("{:016x}", mjdrive::store::fnv_bytes(&std::fs::read(&ck).unwrap()));
    assert_eq!(std::fs::read_to_string(kept.join("source.txt")).unwrap(), hash);
    assert_eq!(std::fs::read(kept.join("model.json")).unwrap(), std::fs::read(m.join("model.json")).unwrap());
    let (full, half) = (Tensor::load_multi(&ck).unwrap(), Tensor::load_multi(kept.join("best.ot")).unwrap());
    assert_eq!(full.len(), half.len());
    let half: std::collections::BTreeMap<String, Tensor> = half.into_iter().collect();
    for (name, t) in &full {
        let h = &half[name];
        if t.is_floating_point() {
            assert_eq!(h.kind(), Kind::Half, "{name}");
            assert!(h.to_kind(Kind::Float).equal(&t.to_kind(Kind::Half).to_kind(Kind::Float)), "{name}: not the source rounded to float16");
        } else {
            assert!(h.equal(t), "{name}");
        }
    }
    let size = |p: &Path| std::fs::metadata(p).unwrap().len() as f64;
    assert!(size(&kept.join("best.ot")) < 0.6 * size(&ck));
    // The kept folder drives: cil-eval loads it as `cil:` does.
    ok(&bench(&["cil-eval", "--model", kept.to_str().unwrap(), "--data", data.to_str().unwrap(), "--rows", "all", "--threads", "1"]));
    let again = keep(&kept, &ck);
    assert!(!again.status.success() && String::from_utf8_lossy(&again.stderr).contains("holds a model already"), "{again:?}");
    let bad = d.join("bad.ot");
    std::fs::write(&bad, b"not a checkpoint").unwrap();
    let refused = keep(&d.join("k2"), &bad);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("bad.ot") && err.lines().count() <= 2, "{err}");
    assert!(!d.join("k2/best.ot").exists());
    std::fs::remove_dir_all(&d).ok();
}
