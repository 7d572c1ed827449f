//! `bench perf`: throughput figures of the simulator and the cameras on this machine.
//! Speed is measured here, never in tests.

use crate::sensors::camera::CameraMount;
use crate::sensors::render::{Renderer, SensorError, View, Want};
use crate::town::Town;
use crate::world::{Control, Weather, World, WorldError};
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Clone, serde::Serialize)]
pub struct PerfReport {
    pub town: String,
    pub machine: String,
    pub steps: usize,
    /// 10 Hz control steps per second, physics only (10 physics steps each).
    pub physics_steps_per_s: f64,
    /// Control steps per second with the centre camera's 200x88 RGB + depth each step
    /// (clear noon: textures and the sun's shadows).
    pub center_rgbd_200x88_fps: f64,
    /// The same in clear noon with the shadows off: what the shadows cost.
    pub center_rgbd_200x88_no_shadows_fps: f64,
    /// The centre camera in heavy rain noon (preset 6: wet road, rain streaks, fog).
    pub center_rgbd_200x88_heavy_rain_fps: f64,
    /// Frames (all three cameras' 200x88 RGB + depth) per second, physics included.
    pub three_cams_rgbd_200x88_fps: f64,
    /// Control steps per second with the centre camera's 800x600 RGB + depth.
    pub center_rgbd_800x600_fps: f64,
    /// Frames per second with all three cameras' 200x88 RGB, depth and segmentation.
    pub three_cams_all_200x88_fps: f64,
    /// `bench run` frames/s (new-town-weather, straight task) with a TorchScript
    /// CIL-sized network on the centre camera's RGB + active depth (early fusion), torch
    /// threads 1 per worker.
    pub learned_closed_loop_fps_1_job: f64,
    pub learned_closed_loop_fps_2_jobs: f64,
    /// Lockstep (`bench run --lockstep`): closed-loop frames/s with 2 jobs and 1 torch
    /// thread at K = 1 and K = 8, on new-town-weather (no sun) and on the
    /// training condition (sun shadows), straight task ("new-town-weather_k8", ...).
    pub lockstep_fps: std::collections::BTreeMap<String, f64>,
    /// Per frame, one worker (ms): physics, rendering (RGB + depth), active depth,
    /// inference (batch 1).
    pub learned_split_ms: std::collections::BTreeMap<String, f64>,
    pub cil_sized_parameters: usize,
    /// Closed-loop frames/s for jobs x torch threads ("jobs1_threads2", ...).
    pub torch_threads_fps: std::collections::BTreeMap<String, f64>,
    /// CIL training samples/s of the early-fusion network, batch 120, from real data
    /// through the loader, with as many torch threads as cores (the goal: at least
    /// PyTorch 2.15's on the same machine, `../shared/bench/pytorch_cil_reference.py`).
    pub train_ef_samples_per_s: f64,
    /// The monocular depth estimator (`learn::depth`): training at batch 32, batch-1
    /// inference, parameters.
    pub depth_train_samples_per_s: f64,
    pub depth_infer_ms: f64,
    pub depth_parameters: usize,
    /// Batch-1 inference of the early-fusion network (ms, post-processing included).
    pub infer_ef_ms: f64,
    /// Per variant: training samples/s and the loader's alone.
    pub training: std::collections::BTreeMap<String, crate::learn::train::TrainSpeed>,
    /// Per variant: batch-1 inference ms.
    pub inference_ms: std::collections::BTreeMap<String, f64>,
    /// Torch threads of the training and inference figures.
    pub learn_threads: usize,
    /// Where the training figures' data came from.
    pub train_data: String,
}

#[derive(Debug, thiserror::Error)]
pub enum PerfError {
    #[error(transparent)]
    World(#[from] WorldError),
    #[error(transparent)]
    Sensor(#[from] SensorError),
    #[error(transparent)]
    Run(#[from] crate::bench::runner::RunError),
    #[error(transparent)]
    Model(#[from] crate::agents::torchscript::LoadError),
    #[error(transparent)]
    Suite(#[from] crate::bench::suite::SuiteError),
    #[error(transparent)]
    Train(#[from] crate::learn::train::TrainError),
    #[error(transparent)]
    Collect(#[from] crate::collect::CollectError),
    #[error(transparent)]
    Data(#[from] crate::dataset::DatasetError),
}

/// A gentle weave along the road, so the car moves and the views change.
fn control(i: usize) -> Control {
    Control { steer: 0.05 * ((i as f32) * 0.2).sin(), throttle: 0.4, brake: 0.0 }
}

/// Options of the learning figures.
pub struct LearnPerf<'a> {
    /// A `bench collect` dataset; None collects a small one (one town 1 route).
    pub data: Option<&'a std::path::Path>,
    /// Timed training iterations per variant (after 2 untimed).
    pub train_iters: usize,
    /// The variants timed, in this order (empty: all).
    pub variants: Vec<String>,
}

pub fn run(town: Arc<Town>, steps: usize, learned_episodes: usize, lp: &LearnPerf) -> Result<PerfReport, PerfError> {
    let cams = CameraMount::protocol_set();
    let mut w = World::new(town.clone(), Weather::by_id(1).expect("preset 1 exists"), cams.clone())?;
    let start = w.pose(3)?;
    let mut r = Renderer::new(&w.model, false)?;
    let timed = |w: &mut World, per_step: &mut dyn FnMut(&mut World) -> Result<(), PerfError>| -> Result<f64, PerfError> {
        w.reset(start);
        let t0 = Instant::now();
        for i in 0..steps {
            // A crash into a building does not matter for timing; divergence would.
            let _ = w.step(control(i));
            per_step(w)?;
        }
        Ok(steps as f64 / t0.elapsed().as_secs_f64())
    };
    let physics = timed(&mut w, &mut |_| Ok(()))?;
    let net = View::Network;
    let centre = timed(&mut w, &mut |w| {
        r.render(&mut w.data, 0, net, Want::RGBD, &cams[0])?;
        Ok(())
    })?;
    let three = timed(&mut w, &mut |w| {
        for (i, c) in cams.iter().enumerate() {
            r.render(&mut w.data, i, net, Want::RGBD, c)?;
        }
        Ok(())
    })?;
    let three_all = timed(&mut w, &mut |w| {
        for (i, c) in cams.iter().enumerate() {
            r.render(&mut w.data, i, net, Want::ALL, c)?;
        }
        Ok(())
    })?;
    let full = timed(&mut w, &mut |w| {
        r.render(&mut w.data, 0, View::Full { width: 800, height: 600 }, Want::RGBD, &cams[0])?;
        Ok(())
    })?;
    let no_shadows = {
        let noon = Weather::by_id(1).expect("preset 1 exists");
        let mut w = World::new(town.clone(), Weather { shadows: false, ..noon }, cams.clone())?;
        let mut r = Renderer::new(&w.model, false)?;
        timed(&mut w, &mut |w| {
            r.render(&mut w.data, 0, net, Want::RGBD, &cams[0])?;
            Ok(())
        })?
    };
    // Heavy rain: wet materials and the densest streak mesh, no sun.
    let heavy_rain = {
        let mut w = World::new(town.clone(), Weather::by_id(6).expect("preset 6 exists"), cams.clone())?;
        let mut r = Renderer::new(&w.model, true)?;
        timed(&mut w, &mut |w| {
            r.render(&mut w.data, 0, net, Want::RGBD, &cams[0])?;
            Ok(())
        })?
    };
    let learned = learned_loop(&town, &cams, steps, learned_episodes.max(1))?;
    let learn = learning(lp)?;
    Ok(PerfReport {
        train_ef_samples_per_s: learn.training["ef"].samples_per_s,
        infer_ef_ms: learn.inference_ms["ef"],
        depth_train_samples_per_s: learn.depth.train_samples_per_s,
        depth_infer_ms: learn.depth.infer_ms,
        depth_parameters: learn.depth.parameters,
        training: learn.training,
        inference_ms: learn.inference_ms,
        learn_threads: learn.threads,
        train_data: learn.data,
        learned_closed_loop_fps_1_job: learned.fps["jobs1_threads1"],
        learned_closed_loop_fps_2_jobs: learned.fps["jobs2_threads1"],
        learned_split_ms: learned.split,
        lockstep_fps: learned.lockstep,
        cil_sized_parameters: learned.parameters,
        torch_threads_fps: learned.fps,
        town: town.name.clone(),
        machine: crate::provenance::machine(),
        steps,
        physics_steps_per_s: physics,
        center_rgbd_200x88_fps: centre,
        center_rgbd_200x88_no_shadows_fps: no_shadows,
        center_rgbd_200x88_heavy_rain_fps: heavy_rain,
        three_cams_rgbd_200x88_fps: three,
        center_rgbd_800x600_fps: full,
        three_cams_all_200x88_fps: three_all,
    })
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct Learning {
    pub training: std::collections::BTreeMap<String, crate::learn::train::TrainSpeed>,
    pub inference_ms: std::collections::BTreeMap<String, f64>,
    pub threads: usize,
    pub data: String,
    pub depth: crate::learn::depth::DepthSpeed,
}

/// Training throughput (real data, the real loader and optimiser) and batch-1 inference
/// of every CIL variant, with one torch thread per core.
pub fn learning(lp: &LearnPerf) -> Result<Learning, PerfError> {
    use crate::learn::net::{Net, Variant};
    use tch::{Kind, Tensor};
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    tch::set_num_threads(threads as i32);
    let tmp = std::env::temp_dir().join(format!("mjdrive-perf-data-{}", std::process::id()));
    let (dir, label) = match lp.data {
        Some(d) => (d.to_path_buf(), crate::store::repo_relative(d)),
        None => {
            // Town 1, seed 209: a 117 m route, 134 frames of three cameras (402 rows).
            let cfg = crate::collect::CollectConfig {
                town: "town1".into(),
                weathers: vec![1, 3, 6, 8],
                hours: 0.003,
                seed: 209,
                traffic: crate::actors::TrafficCounts::NONE,
                agent: "expert".into(),
                shadows: true,
                learner: None,
            };
            crate::collect::collect(&cfg, &tmp, 1, &|_, _| {})?;
            (tmp.clone(), "bench collect --town town1 --hours 0.003 --seed 209 (no traffic)".to_string())
        }
    };
    let files = crate::dataset::files(&dir)?;
    let mut training = std::collections::BTreeMap::new();
    let mut inference_ms = std::collections::BTreeMap::new();
    let names: Vec<String> =
        if lp.variants.is_empty() { Variant::NAMES.iter().map(|s| s.to_string()).collect() } else { lp.variants.clone() };
    for name in &names {
        let v = Variant::parse(name).map_err(|e| PerfError::Train(crate::learn::train::TrainError::Config(e)))?;
        training.insert(name.clone(), crate::learn::train::time_training(&v, &files, 120, 2, lp.train_iters.max(1))?);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let net = Net::new(&vs.root(), &v);
        let x = Tensor::zeros([1, v.raw_channels(), 88, 200], (Kind::Uint8, tch::Device::Cpu));
        let (sp, cmd) = (Tensor::from_slice(&[5.0f32]).view([1, 1]), Tensor::from_slice(&[2i64]));
        let ms = tch::no_grad(|| crate::learn::fit::mean_ms(50, || drop(net.act(&v, &x, &sp, &cmd, false))));
        inference_ms.insert(name.clone(), ms);
    }
    let depth = crate::learn::depth::time_depth(&files, 32, 2, lp.train_iters.max(1) * 4)?;
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(Learning { training, inference_ms, threads, data: label, depth })
}

struct Learned {
    fps: std::collections::BTreeMap<String, f64>,
    lockstep: std::collections::BTreeMap<String, f64>,
    split: std::collections::BTreeMap<String, f64>,
    parameters: usize,
}

/// The learned driver in the loop: a CIL-sized TorchScript network on RGB + active
/// depth, timed inside `bench run` (1 and 2 jobs, 1 and 2 torch threads per worker),
/// and the per-frame split of one worker's time.
fn learned_loop(town: &Arc<Town>, cams: &[CameraMount], steps: usize, episodes: usize) -> Result<Learned, PerfError> {
    use crate::agents::Agent;
    use crate::agents::spec::{AgentOptions, AgentSpec};
    use crate::agents::torchscript::{ExampleNet, TorchScriptAgent, TsConfig, example_module};
    use crate::bench::{runner, suite::Suite};
    let dir = std::env::temp_dir().join(format!("mjdrive-perf-{}", std::process::id()));
    std::fs::create_dir_all(&dir)
        .map_err(|e| crate::store::StoreError { path: dir.display().to_string(), msg: e.to_string() })
        .map_err(runner::RunError::from)?;
    let model = dir.join("cil_sized_ef.pt");
    let cfg = TsConfig { images: vec!["rgb".into(), "active_depth".into()], dtype: "uint8".into() };
    let parameters = example_module(ExampleNet::CilSized, &cfg, 0, &model)?;
    let spec = AgentSpec::TorchScript(model.clone());
    let suite = Suite::resolve("corl2017")?;
    // `bench run` frames/s of the straight task of `condition`: `limit` episodes, K, jobs
    // and torch threads.
    let frames_per_s = |condition: &str, limit: usize, k: usize, jobs: usize, threads: usize| -> Result<f64, PerfError> {
        let opts = AgentOptions { torch_threads: threads, ..Default::default() };
        let rc = runner::RunConfig::new(
            &suite,
            "corl2017",
            condition,
            Some(&["straight".to_string()]),
            1,
            &spec.to_string(),
            Some(limit),
            None,
        )?
        .with_batch(k)?;
        let out = dir.join(format!("run-{condition}-k{k}-j{jobs}-t{threads}"));
        let _ = std::fs::remove_dir_all(&out);
        let rd = runner::RunDir::open(&out, &rc)?;
        let t0 = Instant::now();
        let recs = runner::run(&suite, &rc, &rd, jobs, &opts, &|_, _, _| {})?;
        let frames: usize = recs.iter().map(|r| r.frames).sum();
        Ok(frames as f64 / t0.elapsed().as_secs_f64())
    };
    let mut fps = std::collections::BTreeMap::new();
    for (jobs, threads) in [(1, 1), (2, 1), (1, 2), (2, 2)] {
        fps.insert(format!("jobs{jobs}_threads{threads}"), frames_per_s("new-town-weather", episodes, 1, jobs, threads)?);
    }
    // Lockstep at K = 1 and 8, with and without the sun's shadows. Enough episodes that
    // the lanes refill: a queue (town and weather) that runs dry drains its lanes,
    // padding rows the last episodes do not use.
    let mut lockstep = std::collections::BTreeMap::new();
    for condition in ["new-town-weather", "training"] {
        for k in [1, crate::bench::lockstep::PERF_K] {
            lockstep.insert(format!("{condition}_k{k}"), frames_per_s(condition, episodes.max(4 * k), k, 2, 1)?);
        }
    }
    // The split, on one thread: the same work the loop does per frame, timed apart.
    let mut agent = TorchScriptAgent::load(&model, &AgentOptions::default())?;
    let mut w = World::new(town.clone(), Weather::by_id(14).expect("preset 14 exists"), vec![cams[0].clone()])?;
    let start = w.pose(3)?;
    w.reset(start);
    let mut r = w.renderer()?;
    let (mut physics, mut render, mut active, mut infer) = (0.0, 0.0, 0.0, 0.0);
    let n = steps.clamp(20, 300);
    for i in 0..n {
        let t = Instant::now();
        let _ = w.step(control(i));
        physics += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let images = w.render(&mut r, 0, View::Network, Want::RGBD)?;
        render += t.elapsed().as_secs_f64();
        let t = Instant::now();
        let ad = crate::sensors::depth::active_channel(&images.depth, images.width as usize, images.height as usize);
        active += t.elapsed().as_secs_f64();
        let cam = crate::sensors::rig::CameraImages { camera: "center".into(), images, active_depth: ad };
        let m = w.measurements();
        let obs = crate::agents::Observation {
            measurements: &m,
            command: crate::plan::Command::FollowLane,
            cameras: std::slice::from_ref(&cam),
            privileged: None,
        };
        let t = Instant::now();
        let _ = agent.act(&obs);
        infer += t.elapsed().as_secs_f64();
    }
    let ms = |x: f64| 1000.0 * x / n as f64;
    let split = [("physics", ms(physics)), ("render_rgbd", ms(render)), ("active_depth", ms(active)), ("inference", ms(infer))]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
    let _ = std::fs::remove_dir_all(&dir);
    Ok(Learned { fps, lockstep, split, parameters })
}

impl PerfReport {
    /// The figures as a table.
    pub fn text(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!("machine                          {}\n", self.machine));
        s.push_str(&format!("town / steps                     {} / {}\n", self.town, self.steps));
        s.push_str(&format!("physics only                     {:8.0} control steps/s (10 physics steps each)\n", self.physics_steps_per_s));
        s.push_str(&format!(
            "centre RGB+depth 200x88          {:8.1} frames/s (physics included; clear noon, shadows on)\n",
            self.center_rgbd_200x88_fps
        ));
        s.push_str(&format!("  the same without shadows       {:8.1} frames/s\n", self.center_rgbd_200x88_no_shadows_fps));
        s.push_str(&format!("  the same in heavy rain         {:8.1} frames/s\n", self.center_rgbd_200x88_heavy_rain_fps));
        s.push_str(&format!("3 cameras RGB+depth 200x88       {:8.1} frames/s\n", self.three_cams_rgbd_200x88_fps));
        s.push_str(&format!("3 cameras RGB+depth+seg 200x88   {:8.1} frames/s\n", self.three_cams_all_200x88_fps));
        s.push_str(&format!("centre RGB+depth 800x600         {:8.1} frames/s\n", self.center_rgbd_800x600_fps));
        s.push_str(&format!(
            "learned closed loop, 1 job       {:8.1} frames/s (bench run, CIL-sized EF TorchScript, {} parameters)\n",
            self.learned_closed_loop_fps_1_job, self.cil_sized_parameters
        ));
        s.push_str(&format!("learned closed loop, 2 jobs      {:8.1} frames/s\n", self.learned_closed_loop_fps_2_jobs));
        for (k, v) in &self.torch_threads_fps {
            s.push_str(&format!("  {k:30} {v:8.1} frames/s\n"));
        }
        for (k, v) in &self.lockstep_fps {
            s.push_str(&format!("  lockstep {k:21} {v:8.1} frames/s (2 jobs)\n"));
        }
        s.push_str("per frame, one worker:           ");
        s.push_str(&self.learned_split_ms.iter().map(|(k, v)| format!("{k} {v:.2} ms")).collect::<Vec<_>>().join(", "));
        s.push('\n');
        s.push_str(&format!("CIL training, batch 120, {} torch threads ({}):\n", self.learn_threads, self.train_data));
        for (k, t) in &self.training {
            s.push_str(&format!(
                "  {k:4} {:8.1} samples/s (loader alone {:8.1} samples/s), batch-1 inference {:6.2} ms\n",
                t.samples_per_s, t.loader_samples_per_s, self.inference_ms[k]
            ));
        }
        s.push_str(&format!(
            "depth estimator ({} parameters): training {:.1} samples/s at batch 32, batch-1 inference {:.2} ms\n",
            self.depth_parameters, self.depth_train_samples_per_s, self.depth_infer_ms
        ));
        s
    }
}

/// One variant's batched inference figures (`batched_inference`).
#[derive(Debug, Clone, serde::Serialize)]
pub struct BatchedInference {
    /// Per batch size K: ms per sample of one forward pass of K samples.
    pub ms_per_sample: std::collections::BTreeMap<i64, f64>,
    /// Per batch size K: whether every sample's action has the same bits at batch K as
    /// alone at batch 1.
    pub same_bits_as_batch_1: std::collections::BTreeMap<i64, bool>,
    /// Per batch size K: whether a sample's action at a given place in the batch keeps
    /// its bits when the other samples change.
    pub independent_of_the_others: std::collections::BTreeMap<i64, bool>,
    /// Per batch size K: whether a sample's action keeps its bits at every place in the
    /// batch.
    pub independent_of_the_place: std::collections::BTreeMap<i64, bool>,
}

/// The CIL networks' forward pass at batch sizes `ks` on `threads` torch threads, at
/// initialisation (seeded), on seeded random images, speeds and commands.
pub fn batched_inference(
    variants: &[String],
    ks: &[i64],
    threads: i32,
) -> Result<std::collections::BTreeMap<String, BatchedInference>, PerfError> {
    use crate::learn::net::{Net, Variant};
    use tch::{Kind, Tensor};
    tch::set_num_threads(threads);
    let mut out = std::collections::BTreeMap::new();
    let kmax = ks.iter().copied().max().unwrap_or(1);
    for name in variants {
        let v = Variant::parse(name).map_err(|e| PerfError::Train(crate::learn::train::TrainError::Config(e)))?;
        tch::manual_seed(7);
        let vs = tch::nn::VarStore::new(tch::Device::Cpu);
        let net = Net::new(&vs.root(), &v);
        let x = Tensor::randint(256, [kmax, v.raw_channels(), 88, 200], (Kind::Int64, tch::Device::Cpu)).to_kind(Kind::Uint8);
        let sp = Tensor::rand([kmax, 1], (Kind::Float, tch::Device::Cpu)) * 12.0;
        let cmd = Tensor::randint_low(2, 6, [kmax], (Kind::Int64, tch::Device::Cpu));
        let act = |k: i64, at: i64| net.act(&v, &x.narrow(0, at, k), &sp.narrow(0, at, k), &cmd.narrow(0, at, k), false);
        let alone: Vec<Vec<f32>> =
            tch::no_grad(|| (0..kmax).map(|i| Vec::<f32>::try_from(act(1, i).flatten(0, -1)).unwrap_or_default()).collect());
        let mut ms = std::collections::BTreeMap::new();
        let mut same = std::collections::BTreeMap::new();
        let (mut others, mut place) = (std::collections::BTreeMap::new(), std::collections::BTreeMap::new());
        let bits =
            |t: Tensor| -> Vec<u32> { Vec::<f32>::try_from(t.flatten(0, -1)).unwrap_or_default().iter().map(|v| v.to_bits()).collect() };
        for &k in ks {
            let reps = (64 / k).max(4) as usize;
            let t = tch::no_grad(|| crate::learn::fit::mean_ms(reps, || drop(act(k, 0))));
            ms.insert(k, t / k as f64);
            let rows: Vec<f32> = tch::no_grad(|| Vec::<f32>::try_from(act(k, 0).flatten(0, -1)).unwrap_or_default());
            let per = rows.len() / k as usize;
            let eq = (0..k as usize).all(|i| rows[i * per..(i + 1) * per].iter().zip(&alone[i]).all(|(a, b)| a.to_bits() == b.to_bits()));
            same.insert(k, eq);
            // Sample 0 beside other samples (rolled), and sample 0 at each place.
            let run = |xs: &Tensor, ss: &Tensor, cs: &Tensor| tch::no_grad(|| bits(net.act(&v, xs, ss, cs, false)));
            let base = run(&x.narrow(0, 0, k), &sp.narrow(0, 0, k), &cmd.narrow(0, 0, k));
            let per = base.len() / k as usize;
            let mut o = true;
            let mut pl = true;
            for shift in 1..k.min(4) {
                let idx: Vec<i64> = (0..k).map(|i| if i == 0 { 0 } else { (i + shift * 3) % kmax }).collect();
                let ix = Tensor::from_slice(&idx);
                let r = run(&x.index_select(0, &ix), &sp.index_select(0, &ix), &cmd.index_select(0, &ix));
                o &= r[..per] == base[..per];
            }
            for at in 1..k {
                let idx: Vec<i64> = (0..k)
                    .map(|i| {
                        if i == at {
                            0
                        } else if i == 0 {
                            at
                        } else {
                            i
                        }
                    })
                    .collect();
                let ix = Tensor::from_slice(&idx);
                let r = run(&x.index_select(0, &ix), &sp.index_select(0, &ix), &cmd.index_select(0, &ix));
                pl &= r[at as usize * per..(at as usize + 1) * per] == base[..per];
            }
            others.insert(k, o);
            place.insert(k, pl);
        }
        out.insert(
            name.clone(),
            BatchedInference {
                ms_per_sample: ms,
                same_bits_as_batch_1: same,
                independent_of_the_others: others,
                independent_of_the_place: place,
            },
        );
    }
    Ok(out)
}
