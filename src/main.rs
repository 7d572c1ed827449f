//! `bench`: the command line over the mjdrive library. Flags are documented here, once;
//! `bench --help` shows them. Each command parses its flags, calls the library module
//! whose data it touches, and prints; no logic lives here.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use mjdrive::actors::TrafficCounts;
use mjdrive::agents::noise::NoiseKind;
use mjdrive::agents::spec::{AgentOptions, AgentSpec, Device};
use mjdrive::bench::{bar, drive, report, runner, suite};
use mjdrive::town::Town;
use std::path::{Path, PathBuf};

#[derive(Parser)]
#[command(name = "bench", version, about = "mjdrive: a headless closed-loop driving benchmark on MuJoCo")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// Where learned drivers run (ignored by the expert).
#[derive(clap::Args, Clone)]
struct LearnedArgs {
    /// Device for learned drivers: cpu, cuda (needs a CUDA libtorch in LIBTORCH; see the
    /// README, GPU), or auto (cuda when available).
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
    /// Torch intra-op threads per worker. 1 (the default) keeps inference from fighting
    /// the worker's rendering for the cores; `bench perf` measures the choice.
    #[arg(long, default_value_t = 1)]
    torch_threads: usize,
    /// For a cil: driver of an estimated-depth model (est-d, est-ef): the depth model
    /// that estimates its depth channel instead of the one it was trained with, a
    /// `bench train-depth` folder or torchscript:FILE (uint8 RGB [N, 3, 88, 200] in,
    /// depth [N, 1, 88, 200] out, in metres unless FILE.json says
    /// {"output": "active_depth"}; README, Monocular depth).
    #[arg(long)]
    depth_model: Option<String>,
    /// For a cil: driver: also the released CIL agent's `avoid_stopping` rule, which the
    /// protocol leaves out: below 2 m/s, when the speed branch reads more than 3 m/s
    /// from the image, no brake and (5.6 m/s - speed) / 25 more throttle. Recorded in
    /// the driver's name (`cil:DIR+avoid-stopping`; README, Learned drivers).
    #[arg(long)]
    avoid_stopping: bool,
}

impl LearnedArgs {
    fn options(&self) -> Result<AgentOptions> {
        anyhow::ensure!(self.torch_threads > 0, "--torch-threads must be at least 1");
        Ok(AgentOptions { device: self.device.into(), torch_threads: self.torch_threads })
    }

    /// The driver `agent` names, with --depth-model and --avoid-stopping applied.
    fn agent(&self, agent: &str) -> Result<AgentSpec> {
        let depth = self
            .depth_model
            .as_deref()
            .map(|d| d.parse::<mjdrive::learn::depth::DepthSource>().map_err(|e| anyhow::anyhow!("--depth-model: {e}")))
            .transpose()?;
        Ok(agent_spec("agent", agent)?.with_depth_model(depth)?.with_avoid_stopping(self.avoid_stopping)?)
    }
}

/// How a training run goes (`bench train`, `bench train-depth`).
#[derive(clap::Args, Clone, Copy)]
struct TrainRunArgs {
    /// Override the config's iterations (more continue a finished run).
    #[arg(long)]
    iters: Option<u64>,
    /// Override the config's batch size.
    #[arg(long)]
    batch: Option<usize>,
    /// Override the config's seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Torch threads (1 makes training bitwise reproducible).
    #[arg(long)]
    threads: Option<usize>,
    /// Where the network trains: cpu, cuda (needs a CUDA libtorch), auto.
    #[arg(long, value_enum, default_value = "cpu")]
    device: DeviceArg,
}

impl TrainRunArgs {
    /// Applies the overrides to a config's (iters, batch, seed) and sets the threads.
    fn apply(&self, iters: &mut u64, batch: &mut usize, seed: &mut u64) -> Result<tch::Device> {
        *iters = self.iters.unwrap_or(*iters);
        *batch = self.batch.unwrap_or(*batch);
        *seed = self.seed.unwrap_or(*seed);
        set_torch_threads(self.threads)?;
        Ok(Device::from(self.device).tch())
    }
}

/// `--threads`: libtorch's intra-op threads when given, libtorch's default otherwise.
fn set_torch_threads(threads: Option<usize>) -> Result<()> {
    if let Some(t) = threads {
        anyhow::ensure!(t > 0, "--threads must be at least 1");
        tch::set_num_threads(t as i32);
    }
    Ok(())
}

#[derive(Subcommand)]
enum Cmd {
    /// Drive one episode on random route N of a town (a seeded start and goal on road
    /// lanes, at least 100 m apart) until the goal or the time budget; prints a summary
    /// and with --record writes the per-frame log. `--agent constant` instead applies
    /// fixed controls from start pose --pose and prints the trajectory.
    Drive {
        #[command(flatten)]
        at: WorldArgs,
        /// Who drives: expert (privileged autopilot), reference (the imperfect reference
        /// driver), torchscript:FILE (a TorchScript module, see the README), or constant
        /// (the fixed controls below).
        #[arg(long, default_value = "expert")]
        agent: String,
        #[command(flatten)]
        learned: LearnedArgs,
        /// Route number: a seeded random start and goal on the town's road lanes.
        #[arg(long, default_value_t = 0)]
        route: u64,
        /// Traffic: none, or dynamic (the suite's counts: Town 1 20 cars and 50
        /// pedestrians, Town 2 15 and 50; other towns Town 1's).
        #[arg(long, value_enum, default_value = "none")]
        traffic: TrafficArg,
        /// Override the number of NPC cars / pedestrians.
        #[arg(long)]
        vehicles: Option<usize>,
        #[arg(long)]
        pedestrians: Option<usize>,
        /// Episode seed (traffic placement, light phases, noise); default: the route number.
        #[arg(long)]
        seed: Option<u64>,
        /// Noise injected into the driver's controls (protocol section 7).
        #[arg(long, value_enum, default_value = "none")]
        noise: NoiseArg,
        /// Folder for the episode: frames.csv (per-frame log), episode.json (summary),
        /// map.png (trajectory on the town map).
        #[arg(long)]
        record: Option<PathBuf>,
        /// With --record: also save the centre camera's 200x88 RGB every K frames.
        #[arg(long)]
        frames_every: Option<u64>,
        /// Control steps (constant agent; 10 per simulated second).
        #[arg(long, default_value_t = 100)]
        steps: u64,
        /// Steer in [-1, 1]; positive steers right (CARLA/CIL convention).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        steer: f32,
        /// Throttle in [0, 1].
        #[arg(long, default_value_t = 0.5)]
        throttle: f32,
        /// Brake in [0, 1].
        #[arg(long, default_value_t = 0.0)]
        brake: f32,
        /// Start pose index (constant agent): the midpoint of road lane N.
        #[arg(long, default_value_t = 0)]
        pose: usize,
    },
    /// How the towns look: one sheet per town with the centre camera at 800x600 and the
    /// 200x88 network view in all six weathers (docs/look/ holds the current sheets and
    /// those of the build before the textures and shadows).
    Look {
        /// Towns (comma-separated).
        #[arg(long, default_value = "town1,town2", value_delimiter = ',')]
        towns: Vec<String>,
        /// Start pose index.
        #[arg(long, default_value_t = 3)]
        pose: usize,
        /// Compose from `bench render` folders FROM/TOWN/wID/ instead of rendering.
        #[arg(long)]
        from: Option<PathBuf>,
        /// Output folder (TOWN.png in it).
        #[arg(short, long, default_value = "docs/look")]
        out: PathBuf,
    },
    /// Render every camera at a start pose: full 800x600 RGB, depth (16-bit mm PNG and an
    /// 8-bit preview), segmentation, and the 200x88 network views (with active depth).
    Render {
        #[command(flatten)]
        at: WorldArgs,
        /// Start pose index: the midpoint of road lane N, heading along it.
        #[arg(long, default_value_t = 0)]
        pose: usize,
        /// Cameras to render (comma-separated).
        #[arg(long, value_enum, default_value = "center,left,right", value_delimiter = ',')]
        cameras: Vec<CameraArg>,
        /// Output folder.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// The paper's whole experiment as resumable stages (README, "The paper's
    /// experiment"): collect, train the depth estimator, train and select every model,
    /// benchmark, report. Each stage is skipped when its output exists with the same
    /// config hash, so the same command continues after a kill or on another day.
    Experiment {
        /// The experiment config (configs/experiments/*.toml).
        config: PathBuf,
        /// The experiment folder (data, models, run folders; not committed).
        #[arg(long)]
        out: PathBuf,
        /// Run at most this many stages that need work, then stop (each stage is at
        /// most about two hours on a 2-core machine); default: all that are left.
        #[arg(long)]
        stages: Option<usize>,
        /// Only the stages whose name starts with this (e.g. `train/ef`, `bench/`).
        #[arg(long)]
        only: Option<String>,
        /// List the stages with their state and hash, run nothing.
        #[arg(long)]
        status: bool,
        /// Rewrite the report from what exists, run nothing.
        #[arg(long)]
        report: bool,
    },
    /// Throughput on this machine: physics-only control steps/s, camera frames/s, and a
    /// learned driver in the closed loop (a benchmark; tests never time anything).
    Perf {
        /// Town name or path to a town .toml file.
        #[arg(long, default_value = "town1")]
        town: String,
        /// Control steps timed per figure.
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Episodes of the learned closed-loop figure (new-town-weather, straight task).
        #[arg(long, default_value_t = 4)]
        learned_episodes: usize,
        /// Dataset for the training figures (default: a small one collected first).
        #[arg(long)]
        data: Option<PathBuf>,
        /// Timed training iterations per CIL variant (batch 120).
        #[arg(long, default_value_t = 6)]
        train_iters: usize,
        /// Print one JSON object (keys: physics_steps_per_s, center_rgbd_200x88_fps,
        /// center_rgbd_200x88_no_shadows_fps, center_rgbd_200x88_heavy_rain_fps,
        /// depth_train_samples_per_s, depth_infer_ms, depth_parameters,
        /// three_cams_rgbd_200x88_fps, center_rgbd_800x600_fps, three_cams_all_200x88_fps,
        /// learned_closed_loop_fps_1_job, learned_closed_loop_fps_2_jobs,
        /// learned_split_ms, cil_sized_parameters, torch_threads_fps,
        /// train_ef_samples_per_s, infer_ef_ms, training, inference_ms, learn_threads,
        /// train_data, machine, town, steps).
        #[arg(long)]
        json: bool,
    },
    /// The expert's quality bar: N seeded random routes with the suite's dynamic
    /// traffic; prints success, events, collisions and speed (a benchmark, not a test).
    /// Exits non-zero when fewer than 98% of the episodes are clean (with --noise: when
    /// collect would keep fewer than 80%).
    ExpertBar {
        #[command(flatten)]
        at: WorldArgs,
        /// Number of routes (route numbers 0..N).
        #[arg(long, default_value_t = 50)]
        routes: u64,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        jobs: usize,
        /// Print one JSON object per episode instead of the table.
        #[arg(long)]
        json: bool,
        /// Inject noise as `bench collect` does; the bar is then that collect keeps at
        /// least 80% of the episodes.
        #[arg(long, value_enum, default_value = "none")]
        noise: NoiseArg,
        /// Override the suite's dynamic-traffic counts (collect drives 30 cars, 50
        /// pedestrians by default).
        #[arg(long)]
        vehicles: Option<usize>,
        #[arg(long)]
        pedestrians: Option<usize>,
    },
    /// Run the CoRL 2017 benchmark (or a slice of it) with a driver; resumable: run the
    /// same command again after a kill and it goes on where it stopped.
    Run {
        /// Condition: training, new-town, new-weather, new-town-weather, or all.
        #[arg(long)]
        condition: String,
        /// Suite name (configs/NAME.toml) or path.
        #[arg(long, default_value = "corl2017")]
        suite: String,
        /// Driver: expert, reference, torchscript:FILE, or cil:DIR (a `bench train` model
        /// folder: its best checkpoint by V_P, else the last).
        #[arg(long, default_value = "expert")]
        agent: String,
        #[command(flatten)]
        learned: LearnedArgs,
        /// Only these weather ids of the condition (comma-separated), as model selection
        /// drives them (soft rainy sunset = 14).
        #[arg(long, value_delimiter = ',')]
        weathers: Option<Vec<u32>>,
        /// No sun shadows in the sun weathers (faster; recorded in run.json, and a run
        /// folder made with shadows refuses to resume without).
        #[arg(long)]
        no_shadows: bool,
        /// Benchmark repeats (the paper ran 3).
        #[arg(long, default_value_t = 1)]
        repeats: u32,
        /// Worker threads (default: all cores). Results do not depend on it.
        #[arg(long)]
        jobs: Option<usize>,
        /// Output folder (default runs/CONDITION-AGENT, with -shardI-N for a shard).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Tasks (comma-separated): straight, one-turn, navigation, navigation-dynamic.
        #[arg(long, value_delimiter = ',')]
        tasks: Option<Vec<String>>,
        /// At most K episodes per condition and task (pairs first, then weathers): a slice
        /// for smoke tests; the results are marked partial.
        #[arg(long)]
        episodes_limit: Option<usize>,
        /// Run only shard I of N (episodes whose plan index is I mod N); `bench merge`
        /// combines the shard folders. On Slurm: --shard $SLURM_ARRAY_TASK_ID/N; as a
        /// Kubernetes Indexed Job: --shard $JOB_COMPLETION_INDEX/N.
        #[arg(long)]
        shard: Option<String>,
        /// Compare the results with a golden results.json and fail on any change.
        #[arg(long)]
        check: Option<PathBuf>,
    },
    /// Combine shard folders of one run into one folder, identical to a single run.
    Merge {
        /// Shard folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
        /// Output folder.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Print runs' success rates side by side, optionally with the paper's.
    Report {
        /// Run folders (each with a results.json).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Also show the paper's numbers from this CSV (configs/paper/success_rates.csv).
        #[arg(long)]
        paper: Option<PathBuf>,
        /// Paper models to show (SS, RGB, D, EF, MF, LF, estD, estEF ...).
        #[arg(long, value_delimiter = ',', default_value = "RGB,D,EF")]
        models: Vec<String>,
        /// Recompute every metric of each run from its frames/ logs and fail on any
        /// difference with episodes.jsonl or results.json.
        #[arg(long)]
        verify: bool,
        /// Put runs of different suite fingerprints side by side anyway (their numbers
        /// were scored under different rules, pairs or conditions).
        #[arg(long)]
        allow_mixed_suites: bool,
    },
    /// Record an imitation-learning dataset: a driver (the expert by default) with noise
    /// injection drives seeded random routes with traffic; three cameras at 10 frames
    /// per second, in the CIL HDF5 layout (see the README). Resumable: rerun the same
    /// command after a kill.
    Collect {
        /// Town name or path to a town .toml file.
        #[arg(long, default_value = "town1")]
        town: String,
        /// Weathers (comma-separated), balanced round-robin over episodes.
        #[arg(long, value_delimiter = ',', default_value = "1,3,6,8")]
        weathers: Vec<u32>,
        /// Hours of driving to keep (36,000 frames an hour).
        #[arg(long)]
        hours: f64,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Who drives: expert, reference, or torchscript:FILE; its clean control is the
        /// label.
        #[arg(long, default_value = "expert")]
        agent: String,
        /// Worker threads. The data does not depend on it. Default 1: one job already
        /// keeps two cores busy (llvmpipe rasterises on all cores), and measured on this
        /// 2-core machine two jobs were no faster.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Collection seed: routes, noise, traffic.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// NPC cars and pedestrians in every episode (CARLA's data: 30-60 and 50-100).
        #[arg(long, default_value_t = 30)]
        vehicles: usize,
        #[arg(long, default_value_t = 50)]
        pedestrians: usize,
        /// No sun shadows in the sun weathers (about 2.5 times faster rendering on
        /// llvmpipe; recorded in collect.json).
        #[arg(long)]
        no_shadows: bool,
    },
    /// Write an example TorchScript driver (seeded random weights, traced from Rust) and
    /// its config sidecar, to try `--agent torchscript:FILE` or time the loop without
    /// PyTorch. examples/export_torchscript.py does the same from PyTorch.
    TorchscriptExample {
        /// tiny (one convolution; loads and runs in milliseconds) or cil-sized (the CIL
        /// network's shape, about 7 M parameters).
        #[arg(long, value_enum, default_value = "tiny")]
        net: NetArg,
        /// Input channels, in order (comma-separated): rgb, active_depth, depth, seg.
        #[arg(long, default_value = "rgb")]
        images: String,
        /// Input dtype: uint8 or float32.
        #[arg(long, default_value = "uint8")]
        dtype: String,
        /// Weight seed.
        #[arg(long, default_value_t = 0)]
        seed: i64,
        /// Output file (the config goes next to it, same name with .json).
        #[arg(short, long, default_value = "model.pt")]
        out: PathBuf,
    },
    /// Train a CIL model on a dataset (resumable: the same command continues from the
    /// last checkpoint). Writes model.json, last.ot, adam.ot, state.json and log.csv
    /// into --out.
    Train {
        /// Variant: rgb, d, ss, ef, mf, lf, or est-d, est-ef (d and ef on the depth
        /// --depth-model estimates from RGB).
        #[arg(long)]
        model: String,
        /// The depth model of est-d and est-ef: a `bench train-depth` folder or
        /// torchscript:FILE; recorded with its hashes in model.json.
        #[arg(long)]
        depth_model: Option<String>,
        /// Dataset folder (`bench collect`); every tenth episode is held out.
        #[arg(long)]
        data: PathBuf,
        /// Training config (configs/train/cil-cpu.toml or cil-paper.toml).
        #[arg(long, default_value = "configs/train/cil-cpu.toml")]
        config: PathBuf,
        /// Model folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        run: TrainRunArgs,
    },
    /// Train the monocular depth estimator (RGB network view in, active depth out) on a
    /// dataset; resumable like `bench train`. Writes model.json, last.ot, adam.ot,
    /// state.json, log.csv and loss.png into --out.
    TrainDepth {
        /// Dataset folder (`bench collect`); every tenth episode is held out.
        #[arg(long)]
        data: PathBuf,
        /// Training config (configs/train/depth-cpu.toml or depth-paper.toml).
        #[arg(long, default_value = "configs/train/depth-cpu.toml")]
        config: PathBuf,
        /// Model folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        run: TrainRunArgs,
    },
    /// Score a depth model on the held-out episodes of datasets: abs-rel, sq-rel, RMSE,
    /// RMSE-log and delta < 1.25, 1.25^2, 1.25^3 in metres against the true depth within
    /// 1-100 m; overall, per weather (train and test weathers pooled too) and per town.
    /// Writes depth-eval.json and contact.png (RGB, true and estimated depth, error)
    /// into --out.
    DepthEval {
        /// A `bench train-depth` folder or torchscript:FILE.
        #[arg(long)]
        model: String,
        /// Dataset folders (one per town for per-town figures).
        #[arg(long, required = true, value_delimiter = ',')]
        data: Vec<PathBuf>,
        /// Output folder (default: the model folder, or the TorchScript file's folder).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Score every episode, not only the held-out ones: for datasets the model never
        /// trained on (another town). Recorded as "episodes" in depth-eval.json.
        #[arg(long)]
        all: bool,
        /// Print the evaluation as one JSON object (keys: model, data, episodes, overall, weathers,
        /// towns, train_weathers, test_weathers, models; each metrics object: abs_rel,
        /// sq_rel, rmse, rmse_log, delta1, delta2, delta3, pixels, rows).
        #[arg(long)]
        json: bool,
    },
    /// Score a CIL model offline on a dataset's centre-camera frames: its controls (with
    /// the post-processing of `bench run`) against the expert's labels, as mean absolute
    /// errors overall and per command branch, and per speed band (those of `dataset
    /// stats`) the expert's and the network's throttle and braking share, the frames
    /// where the expert waits apart. A diagnosis of a closed-loop failure (does the
    /// network brake where the expert pulls away?), not a benchmark score.
    CilEval {
        /// Model folder (`bench train --out`): its driving checkpoint, best.ot else last.ot.
        #[arg(long)]
        model: PathBuf,
        /// Checkpoint to score instead.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Dataset folder (`bench collect`).
        #[arg(long)]
        data: PathBuf,
        /// Episodes scored: held-out (every tenth, which training never sees), training
        /// (the ones a model trained on this dataset learnt from) or all.
        #[arg(long, default_value = "held-out")]
        rows: String,
        /// Apply the released agent's restart rule too, as `bench run --avoid-stopping`.
        #[arg(long)]
        avoid_stopping: bool,
        /// Torch threads (default: libtorch's).
        #[arg(long)]
        threads: Option<usize>,
        /// Print one JSON object (keys: model, checkpoint, variant, data, rows,
        /// avoid_stopping, frames, mae, per_branch, per_speed, speed_path, speed_response,
        /// unit_activity, models, git_revision, libtorch, machine; per_speed rows: band, frames, waiting,
        /// label_throttle_mean, label_braking_share, throttle_mean, braking_share,
        /// waiting_braking_share; speed_path and unit_activity rows: layer, live, units
        /// (unit_activity: every fully connected ReLU layer over up to 200 centre-camera
        /// frames of the first file); speed_response:
        /// frame, speeds, per_branch as [branch, [[steer, throttle, brake] per speed]]).
        #[arg(long)]
        json: bool,
    },
    /// Export a trained CIL model folder to one TorchScript file with the signature of
    /// `--agent torchscript:` (post-processing included, config sidecar next to it):
    /// PyTorch loads it with torch.jit.load and it drives as `--agent cil:` does. An
    /// estimated-depth model carries its estimator and reads rgb only. A `bench
    /// train-depth` folder exports as a depth model for `--depth-model torchscript:`.
    Export {
        /// Model folder (`bench train --out` or `bench train-depth --out`).
        #[arg(long)]
        model: PathBuf,
        /// Checkpoint to export (default: the one `cil:` drives, best.ot else last.ot).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Output file.
        #[arg(short, long, default_value = "model.pt")]
        out: PathBuf,
    },
    /// Inspect a dataset: statistics and file checks, contact sheets.
    Dataset {
        #[command(subcommand)]
        cmd: DatasetCmd,
    },
    /// The benchmark suite file: generate pairs, check a suite.
    Suite {
        #[command(subcommand)]
        cmd: SuiteCmd,
    },
    /// Inspect a town: figures, bird-view map, MJCF model.
    Town {
        #[command(subcommand)]
        cmd: TownCmd,
    },
}

/// Where a world command runs: town and weather.
#[derive(clap::Args)]
struct WorldArgs {
    /// Town name or path to a town .toml file.
    #[arg(long)]
    town: String,
    /// Weather preset id (1, 3, 6, 8, 4, 14).
    #[arg(long, default_value_t = 1)]
    weather: u32,
}

impl WorldArgs {
    /// The world without traffic, the car at rest at start pose `pose`.
    fn world_at(&self, cameras: Vec<mjdrive::sensors::camera::CameraMount>, pose: usize) -> Result<mjdrive::world::World> {
        let t = std::sync::Arc::new(Town::resolve(&self.town)?);
        let w = mjdrive::world::Weather::by_id(self.weather)?;
        let mut world = mjdrive::world::World::with_traffic(t, w, cameras, TrafficCounts::NONE)?;
        let p = world.pose(pose)?;
        world.reset(p);
        Ok(world)
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum TrafficArg {
    None,
    Dynamic,
}

#[derive(Clone, Copy, ValueEnum)]
enum NoiseArg {
    None,
    Lateral,
    Longitudinal,
}

impl From<NoiseArg> for NoiseKind {
    fn from(n: NoiseArg) -> Self {
        match n {
            NoiseArg::None => NoiseKind::None,
            NoiseArg::Lateral => NoiseKind::Lateral,
            NoiseArg::Longitudinal => NoiseKind::Longitudinal,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum DeviceArg {
    Cpu,
    Cuda,
    Auto,
}

impl From<DeviceArg> for Device {
    fn from(d: DeviceArg) -> Self {
        match d {
            DeviceArg::Cpu => Device::Cpu,
            DeviceArg::Cuda => Device::Cuda,
            DeviceArg::Auto => Device::Auto,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum NetArg {
    Tiny,
    CilSized,
}

#[derive(Clone, Copy, ValueEnum)]
enum CameraArg {
    Center,
    Left,
    Right,
}

impl CameraArg {
    fn name(self) -> &'static str {
        match self {
            CameraArg::Center => "center",
            CameraArg::Left => "left",
            CameraArg::Right => "right",
        }
    }
}

#[derive(Subcommand)]
enum DatasetCmd {
    /// Hours, frames, frames per command and weather, noise share, the share of episodes
    /// kept per noise kind, the expert's throttle and brake labels per speed band (with
    /// the waiting frames that `skip_waiting` leaves out), and a check of every file (bad
    /// files are listed by name). --json: one object with frames, files, rows, hours,
    /// bytes, frames_per_command, frames_per_weather, noise_share, bad_files,
    /// episodes_per_noise, frames_per_speed, pull_away. Exits non-zero when the folder has no
    /// readable data file.
    Stats {
        /// Dataset folder.
        path: PathBuf,
        #[arg(long)]
        json: bool,
        /// Also exit non-zero when any file is damaged (for scripts and CI); without it,
        /// damaged files are listed and the rest counted.
        #[arg(long)]
        strict: bool,
    },
    /// A contact sheet PNG: rows N.. (RGB, active depth, segmentation) with their labels.
    View {
        /// Dataset folder.
        path: PathBuf,
        /// First row (over all files in name order).
        #[arg(long, default_value_t = 0)]
        index: usize,
        /// Rows to show (1 to 60).
        #[arg(long, default_value_t = 6)]
        count: usize,
        /// Output PNG.
        #[arg(short, long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum SuiteCmd {
    /// Print a town's `[towns.NAME]` block of start/goal pairs, drawn by the documented
    /// seeded procedure (see `bench::suite::generate_pairs`).
    Pairs {
        /// Town name or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Seed of the draw.
        #[arg(long)]
        seed: u64,
        /// Pairs per task.
        #[arg(long, default_value_t = 25)]
        count: usize,
        /// Draw no pair near one of this suite's pairs of the same task (both ends
        /// within 5 m): validation pairs apart from the benchmark's.
        #[arg(long)]
        avoid: Option<String>,
    },
    /// Load a suite (its fingerprints checked) and check that every pair meets its
    /// task's definition.
    Check {
        /// Suite name (configs/NAME.toml) or path.
        #[arg(long, default_value = "corl2017")]
        suite: String,
    },
}

#[derive(Subcommand)]
enum TownCmd {
    /// Road km, junctions, lane km and geom count; with --json one JSON object.
    Stats {
        /// Town name (a file in towns/, e.g. town1) or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Print one JSON object (keys: road_km, lane_km, junctions, t_junctions, corners,
        /// roads, lanes, traffic_lights, buildings, trees, lamps, kerb_items,
        /// boundaries, parked_cars, geoms).
        #[arg(long)]
        json: bool,
    },
    /// Draw a bird-view PNG: lanes, markings, sidewalks, junction ids, traffic lights.
    Map {
        /// Town name or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Output PNG.
        #[arg(short, long)]
        out: PathBuf,
        /// Pixels per metre.
        #[arg(long, default_value_t = 3.0)]
        scale: f64,
        /// Overlay a driven episode: a frames.csv from `bench drive --record`, drawn with
        /// its sidewalk, opposite-lane and collision events.
        #[arg(long)]
        trajectory: Option<PathBuf>,
    },
    /// Write the town's MJCF model (checked by compiling it in MuJoCo first).
    Mjcf {
        /// Town name or path to a town .toml file.
        #[arg(long)]
        town: String,
        /// Output XML.
        #[arg(short, long)]
        out: PathBuf,
    },
}

fn main() {
    // Before anything can run a libtorch kernel.
    mjdrive::provenance::pin_kernels();
    if let Err(e) = run(Cli::parse()) {
        // One line: the chain of contexts, outermost first.
        let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
        eprintln!("error: {}", msg.join(": "));
        std::process::exit(1);
    }
}

fn agent_spec(flag: &str, s: &str) -> Result<AgentSpec> {
    s.parse::<AgentSpec>().with_context(|| format!("--{flag}"))
}

fn progress_bar(len: u64, template: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(len);
    bar.set_style(indicatif::ProgressStyle::with_template(template).expect("a valid template"));
    bar
}

/// A `bench train-depth` folder (its model.json names an architecture, not a variant).
fn is_depth_folder(dir: &Path) -> bool {
    std::fs::read(dir.join("model.json")).ok().and_then(|t| mjdrive::learn::folder_kind(&t)) == Some(mjdrive::learn::FolderKind::Depth)
}

/// Says once, before training, that a dataset has no held-out episode, so the empty
/// `val_loss` column is not a surprise.
fn note_held_out(data: &Path) {
    if let Ok((train, val)) = mjdrive::dataset::split(data)
        && !train.is_empty()
        && val.is_empty()
    {
        eprintln!(
            "note: {} has no held-out episode (every {}th episode is held out): no validation loss will be computed",
            data.display(),
            mjdrive::dataset::VALIDATION_EVERY
        );
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Town { cmd } => town(cmd),
        Cmd::Suite { cmd } => suite_cmd(cmd),
        Cmd::Collect { town, weathers, hours, out, agent, jobs, seed, vehicles, pedestrians, no_shadows } => {
            collect(&town, weathers, hours, &out, &agent, jobs, seed, TrafficCounts { vehicles, pedestrians }, !no_shadows)
        }
        Cmd::Dataset { cmd } => dataset(cmd),
        Cmd::Train { model, depth_model, data, config, out, run } => {
            use mjdrive::learn::{net::Variant, train};
            let v = Variant::parse(&model).map_err(|e| anyhow::anyhow!("--model: {e}"))?;
            let depth = match depth_model {
                Some(d) => Some(mjdrive::learn::depth::DepthModel::load(&d.parse().map_err(|e| anyhow::anyhow!("--depth-model: {e}"))?)?),
                None => None,
            };
            let mut cfg = mjdrive::bench::select::load_train_config(&config)?;
            note_held_out(&data);
            let device = run.apply(&mut cfg.iters, &mut cfg.batch, &mut cfg.seed)?;
            let bar = progress_bar(cfg.iters, "{bar:40} {pos}/{len} iterations, {msg}, ETA {eta}");
            let mut drive = |iter: u64, weights: &Path| -> std::result::Result<train::DrivingScore, String> {
                let dv = cfg.driving.as_ref().expect("validate is passed only with a driving config");
                let show =
                    |set: &str, done: usize, total: usize| bar.set_message(format!("iteration {iter}: driving {set} {done}/{total}"));
                let score = mjdrive::bench::select::drive_checkpoint(&out, weights, iter, dv, &AgentOptions::default(), &show)
                    .map_err(|e| e.to_string())?;
                bar.suspend(|| println!("iteration {iter}: {}", mjdrive::bench::select::score_line(&score)));
                Ok(score)
            };
            let validate: Option<train::Validate> = if cfg.driving.is_some() { Some(&mut drive) } else { None };
            let rows = train::train(
                &v,
                &data,
                &cfg,
                &out,
                device,
                depth.as_ref(),
                &mut |r| {
                    bar.set_position(r.iter);
                    bar.set_message(format!("loss {:.4}, {:.0} samples/s", r.loss, r.samples_per_s));
                },
                validate,
            )?;
            bar.finish_and_clear();
            match rows.last() {
                Some(r) => println!(
                    "{}: {} iterations now ({} this run), loss {:.4}{}; {}",
                    out.display(),
                    r.iter,
                    rows.len(),
                    r.loss,
                    rows.iter().rev().find_map(|x| x.val_loss).map_or(String::new(), |v| format!(", validation loss {v:.4}")),
                    mjdrive::provenance::machine()
                ),
                None => println!(
                    "{}: already trained to {} iterations (asked {}): nothing to do",
                    out.display(),
                    train::trained_to(&out),
                    cfg.iters
                ),
            }
            Ok(())
        }
        Cmd::TrainDepth { data, config, out, run } => {
            use mjdrive::learn::depth;
            let mut cfg = depth::DepthConfig::load(&config)?;
            note_held_out(&data);
            let device = run.apply(&mut cfg.iters, &mut cfg.batch, &mut cfg.seed)?;
            let bar = progress_bar(cfg.iters, "{bar:40} {pos}/{len} iterations, {msg}, ETA {eta}");
            let rows = depth::train_depth(&data, &cfg, &out, device, &mut |r| {
                bar.set_position(r.iter);
                bar.set_message(format!("L1 log-depth {:.4}, {:.0} samples/s", r.loss, r.samples_per_s));
            })?;
            bar.finish_and_clear();
            match rows.last() {
                Some(r) => println!(
                    "{}: {} iterations now ({} this run), L1 log-depth {:.4}{}; {}",
                    out.display(),
                    r.iter,
                    rows.len(),
                    r.loss,
                    rows.iter().rev().find_map(|x| x.val_abs_rel).map_or(String::new(), |v| format!(", validation abs-rel {v:.3}")),
                    mjdrive::provenance::machine()
                ),
                None => println!(
                    "{}: already trained to {} iterations (asked {}): nothing to do",
                    out.display(),
                    mjdrive::learn::train::trained_to(&out),
                    cfg.iters
                ),
            }
            Ok(())
        }
        Cmd::DepthEval { model, data, out, all, json } => {
            use mjdrive::learn::depth::{DepthModel, DepthSource, contact_sheet, evaluate};
            let src: DepthSource = model.parse().map_err(|e| anyhow::anyhow!("--model: {e}"))?;
            let m = DepthModel::load(&src)?;
            let out = out.unwrap_or_else(|| match &src {
                DepthSource::Folder(d) => d.clone(),
                DepthSource::TorchScript(f) => f.parent().map(Path::to_path_buf).unwrap_or_default(),
            });
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let bar = progress_bar(0, "{bar:40} {pos}/{len} held-out files, ETA {eta}");
            let e = evaluate(&m, &data, all, &mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .map_err(|e| anyhow::anyhow!(e))?;
            bar.finish_and_clear();
            let path = out.join("depth-eval.json");
            mjdrive::store::write_atomic(&path, serde_json::to_string_pretty(&e)?.as_bytes())?;
            contact_sheet(&m, &data[0], 6, all, &out.join("contact.png")).map_err(|e| anyhow::anyhow!(e))?;
            if json {
                println!("{}", serde_json::to_string(&e)?);
                return Ok(());
            }
            let line = |name: &str, x: &mjdrive::learn::depth::DepthMetrics| {
                println!(
                    "{name:<16} {:7.3} {:7.3} {:7.2} {:8.3} {:6.3} {:6.3} {:6.3} {:7}",
                    x.abs_rel, x.sq_rel, x.rmse, x.rmse_log, x.delta1, x.delta2, x.delta3, x.rows
                )
            };
            println!(
                "{:<16} {:>7} {:>7} {:>7} {:>8} {:>6} {:>6} {:>6} {:>7}",
                if all { "all rows" } else { "held-out rows" },
                "abs-rel",
                "sq-rel",
                "RMSE",
                "RMSE-log",
                "d1",
                "d2",
                "d3",
                "rows"
            );
            line("all", &e.overall);
            for (k, v) in [("train weathers", &e.train_weathers), ("test weathers", &e.test_weathers)] {
                if let Some(v) = v {
                    line(k, v);
                }
            }
            for (w, v) in &e.weathers {
                line(&format!("weather {}", &w[1..]), v);
            }
            for (t, v) in &e.towns {
                line(&format!("town {t}"), v);
            }
            println!("wrote {} and {}", path.display(), out.join("contact.png").display());
            Ok(())
        }
        Cmd::CilEval { model, checkpoint, data, rows, avoid_stopping, threads, json } => {
            use mjdrive::learn::offline::{Rows, evaluate};
            let which: Rows = rows.parse().map_err(|e| anyhow::anyhow!("--rows: {e}"))?;
            set_torch_threads(threads)?;
            let t = mjdrive::agents::cil::Trained::at(&model, checkpoint.as_deref())?;
            let bar = progress_bar(0, "{bar:40} {pos}/{len} data files, ETA {eta}");
            let e = evaluate(&t, &data, which, avoid_stopping, &mut |done, total| {
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            })
            .map_err(|e| anyhow::anyhow!(e))?;
            bar.finish_and_clear();
            if json {
                println!("{}", serde_json::to_string(&e)?);
                return Ok(());
            }
            println!(
                "{} ({}, {}) on the {} frames of {}: {} centre-camera frames{}",
                e.model,
                e.variant,
                e.checkpoint,
                e.rows,
                e.data,
                e.frames,
                if avoid_stopping { ", with avoid_stopping" } else { "" }
            );
            println!("{:<10} {:>7} {:>10} {:>10} {:>10}", "branch", "frames", "steer MAE", "thr. MAE", "brake MAE");
            println!("{:<10} {:>7} {:>10.4} {:>10.4} {:>10.4}", "all", e.frames, e.mae.steer, e.mae.throttle, e.mae.brake);
            for b in &e.per_branch {
                println!("{:<10} {:>7} {:>10.4} {:>10.4} {:>10.4}", b.branch, b.frames, b.mae.steer, b.mae.throttle, b.mae.brake);
            }
            println!(
                "per speed band (m/s); throttle and braking over the frames where the expert does not wait, then the network's braking where it \
                    waits:"
            );
            println!(
                "{:<8} {:>7} {:>7} {:>10} {:>10} {:>10} {:>10} {:>12}",
                "band", "frames", "waiting", "thr. exp.", "thr. net", "brake exp.", "brake net", "waiting net"
            );
            for b in &e.per_speed {
                println!(
                    "{:<8} {:>7} {:>7} {:>10.3} {:>10.3} {:>9.0}% {:>9.0}% {:>11.0}%",
                    b.band,
                    b.frames,
                    b.waiting,
                    b.label_throttle_mean,
                    b.throttle_mean,
                    100.0 * b.label_braking_share,
                    100.0 * b.braking_share,
                    100.0 * b.waiting_braking_share
                );
            }
            let units: Vec<String> = e.speed_path.iter().map(|l| format!("{} {}/{}", l.layer, l.live, l.units)).collect();
            println!(
                "speed input: live units over 0-12 m/s: {}{}",
                units.join(", "),
                if e.speed_path.iter().any(|l| l.live == 0) { " (DEAD: the network cannot read its speed)" } else { "" }
            );
            let r = &e.speed_response;
            println!(
                "controls (steer, throttle, brake) for {} at {} m/s:",
                r.frame,
                r.speeds.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", ")
            );
            for (b, c) in &r.per_branch {
                println!(
                    "  {:<9} {}",
                    b,
                    c.iter().map(|x| format!("({:.3}, {:.3}, {:.3})", x[0], x[1], x[2])).collect::<Vec<_>>().join(" ")
                );
            }
            println!("throttle span across speeds: {:.3}", r.throttle_span());
            let low: Vec<String> =
                e.unit_activity.iter().filter(|l| l.live * 10 < l.units).map(|l| format!("{} {}/{}", l.layer, l.live, l.units)).collect();
            println!(
                "live units over {} frames, per fully connected layer: fewest {}; under 10% live: {}",
                mjdrive::learn::offline::ACTIVITY_ROWS,
                e.unit_activity
                    .iter()
                    .min_by_key(|l| (l.live * 1000) / l.units.max(1))
                    .map_or("-".into(), |l| format!("{} {}/{}", l.layer, l.live, l.units)),
                if low.is_empty() { "none".into() } else { low.join(", ") }
            );
            Ok(())
        }
        Cmd::Export { model, checkpoint, out } => {
            mjdrive::learn::train::check_export_target(&model, &out).map_err(anyhow::Error::msg)?;
            if is_depth_folder(&model) {
                anyhow::ensure!(checkpoint.is_none(), "--checkpoint: a depth model exports its last.ot");
                let m = mjdrive::learn::depth::DepthModel::load(&mjdrive::learn::depth::DepthSource::Folder(model.clone()))?;
                m.export(&out)?;
                println!(
                    "wrote {} and {} from {} (depth model, {} parameters, metres out)",
                    out.display(),
                    out.with_extension("json").display(),
                    model.display(),
                    m.parameters().unwrap_or(0)
                );
                return Ok(());
            }
            let t = mjdrive::agents::cil::Trained::at(&model, checkpoint.as_deref())?;
            let cfg = t.export(&out)?;
            println!(
                "wrote {} and {} from {} (variant '{}', {} parameters, images {})",
                out.display(),
                out.with_extension("json").display(),
                t.weights.display(),
                t.variant().name,
                t.parameters(),
                cfg.images.join(",")
            );
            Ok(())
        }
        Cmd::TorchscriptExample { net, images, dtype, seed, out } => {
            use mjdrive::agents::torchscript::{ExampleNet, TsConfig, example_module};
            let cfg = TsConfig { images: images.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect(), dtype };
            let net = match net {
                NetArg::Tiny => ExampleNet::Tiny,
                NetArg::CilSized => ExampleNet::CilSized,
            };
            let n = example_module(net, &cfg, seed, &out)?;
            println!(
                "wrote {} and {} ({n} parameters, {} input channels, {})",
                out.display(),
                out.with_extension("json").display(),
                cfg.channels(),
                cfg.dtype
            );
            Ok(())
        }
        Cmd::Run { condition, suite, agent, learned, weathers, no_shadows, repeats, jobs, out, tasks, episodes_limit, shard, check } => {
            let spec = learned.agent(&agent)?;
            bench_run(
                &condition,
                &suite,
                &spec,
                learned.options()?,
                weathers,
                !no_shadows,
                repeats,
                jobs,
                out,
                tasks,
                episodes_limit,
                shard,
                check,
            )
        }
        Cmd::Merge { shards, out } => {
            let (all, missing) = runner::merge(&shards, &out)?;
            match missing.first() {
                Some(first) => println!(
                    "merged {} episodes into {}; {} still missing (first: {first}), so the result is partial",
                    all.len(),
                    out.display(),
                    missing.len()
                ),
                None => println!("merged {} episodes from {} shards into {}", all.len(), shards.len(), out.display()),
            }
            Ok(())
        }
        Cmd::Report { runs, paper, models, verify, allow_mixed_suites } => {
            bench_report(&runs, paper.as_deref(), &models, verify, allow_mixed_suites)
        }
        Cmd::Experiment { config, out, stages, only, status, report } => experiment(&config, &out, stages, only, status, report),
        Cmd::Perf { town, steps, learned_episodes, data, train_iters, json } => {
            anyhow::ensure!(steps > 0, "--steps must be at least 1");
            let p = mjdrive::perf::run(
                std::sync::Arc::new(Town::resolve(&town)?),
                steps,
                learned_episodes,
                &mjdrive::perf::LearnPerf { data: data.as_deref(), train_iters, variants: vec![] },
            )?;
            if json {
                println!("{}", serde_json::to_string(&p)?);
            } else {
                print!("{}", p.text());
            }
            Ok(())
        }
        Cmd::ExpertBar { at, routes, jobs, json, noise, vehicles, pedestrians } => {
            expert_bar(&at, routes, jobs, json, noise.into(), vehicles, pedestrians)
        }
        Cmd::Look { towns, pose, from, out } => {
            let files = mjdrive::world::look::write_sheets(&towns, pose, from.as_deref(), &out)?;
            for f in files {
                println!("wrote {}", f.display());
            }
            Ok(())
        }
        Cmd::Render { at, pose, cameras, out } => {
            let all = mjdrive::sensors::camera::CameraMount::protocol_set();
            let mounts: Vec<_> = cameras.iter().filter_map(|c| all.iter().find(|m| m.name == c.name()).cloned()).collect();
            let mut world = at.world_at(mounts.clone(), pose)?;
            // Let the car settle on its springs before taking pictures.
            for _ in 0..5 {
                world.step(mjdrive::world::Control::default())?;
            }
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            let mut r = world.renderer()?;
            let files = world.save_views(&mut r, &out)?;
            println!("wrote {} cameras ({} files) to {}", mounts.len(), files.len(), out.display());
            Ok(())
        }
        Cmd::Drive {
            at,
            agent,
            learned,
            route,
            traffic,
            vehicles,
            pedestrians,
            seed,
            noise,
            record,
            frames_every,
            steps,
            steer,
            throttle,
            brake,
            pose,
        } => {
            if agent == "constant" {
                return drive_constant(&at, pose, steps, mjdrive::world::Control { steer, throttle, brake });
            }
            let base = match traffic {
                TrafficArg::None => TrafficCounts::NONE,
                TrafficArg::Dynamic => suite::Suite::resolve("corl2017")?.dynamic_traffic(&Town::resolve(&at.town)?.name),
            };
            let req = drive::DriveRequest {
                town: at.town.clone(),
                weather: at.weather,
                route,
                traffic: TrafficCounts {
                    vehicles: vehicles.unwrap_or(base.vehicles),
                    pedestrians: pedestrians.unwrap_or(base.pedestrians),
                },
                seed: seed.unwrap_or(route),
                noise: noise.into(),
                agent: learned.agent(&agent).context("(or constant)")?,
                options: learned.options()?,
                record,
                frames_every,
            };
            let o = drive::drive(&req)?;
            let r = &o.result;
            println!("town {} weather {} route {route} seed {} agent {}: {:?}", o.town, at.weather, o.spec.seed, req.agent, r.ending);
            println!(
                "route {:.0} m, budget {:.0} s, driven {:.3} km in {:.1} s, {} frames, {} re-plans",
                r.route_length, r.time_budget, o.km, r.duration, r.frames, r.replans
            );
            println!("traffic placed: {} cars, {} pedestrians", r.placed.vehicles, r.placed.pedestrians);
            if r.placed != req.traffic {
                // Random placement keeps 12 m between cars and clear of the start: near the
                // town's capacity it finds room for fewer than asked.
                println!(
                    "note: {} cars and {} pedestrians were asked; the seeded placement found room for the numbers above",
                    req.traffic.vehicles, req.traffic.pedestrians
                );
            }
            if let Some(l) = r.log.last() {
                println!(
                    "collision impulse (kg m/s): vehicles {:.0}, pedestrians {:.0}, other {:.0}",
                    l.collision_vehicles, l.collision_pedestrians, l.collision_other
                );
            }
            if let Some(dir) = &req.record {
                println!("wrote {}", dir.display());
            }
            Ok(())
        }
    }
}

fn experiment(config: &Path, out: &Path, stages: Option<usize>, only: Option<String>, status: bool, report_only: bool) -> Result<()> {
    use mjdrive::experiment::{self, ExperimentConfig, Plan, RunLimit, Stage, State};
    let cfg = ExperimentConfig::load(config)?;
    let plan = Plan::new(&cfg, out)?;
    // What the committed report holds of a fresh checkout's experiment comes back first,
    // so that neither the status nor a rewritten report forgets it (`experiment::run`
    // restores by itself).
    if status || report_only {
        for name in experiment::restore(&cfg, &plan)? {
            println!("{name}: restored from {}", cfg.report.dir.display());
        }
    }
    if status {
        for s in &plan.stages {
            let st = match experiment::state(s)? {
                State::Done(r) => format!("done ({:.1} min)", r.wall_s / 60.0),
                State::Started => match experiment::bench_progress(&cfg, s)? {
                    Some((done, total)) => format!("started ({done}/{total})"),
                    None => "started".into(),
                },
                State::Pending => "pending".into(),
            };
            println!("{:<44} {:<18} {}", s.name, st, s.hash);
        }
        return Ok(());
    }
    if report_only {
        experiment::report::write(&cfg, config, out, &plan)?;
        println!("wrote {}", cfg.report.dir.join("README.md").display());
        return Ok(());
    }
    struct Bars {
        bar: indicatif::ProgressBar,
    }
    impl experiment::Observer for Bars {
        fn stage(&self, k: usize, n: usize, s: &Stage) {
            self.bar.suspend(|| println!("[{}/{n}] {}", k + 1, s.name));
            self.bar.set_position(0);
        }
        fn progress(&self, done: u64, total: u64, msg: &str) {
            self.bar.set_length(total);
            self.bar.set_position(done);
            self.bar.set_message(msg.to_string());
        }
        fn line(&self, msg: &str) {
            self.bar.suspend(|| println!("{msg}"));
        }
    }
    let obs = Bars { bar: progress_bar(0, "{bar:40} {pos}/{len} {msg}, ETA {eta}") };
    let t0 = std::time::Instant::now();
    let done = experiment::run(&cfg, config, out, &plan, &RunLimit { stages, only }, &obs)?;
    obs.bar.finish_and_clear();
    let left = plan.stages.iter().filter(|s| !matches!(experiment::state(s), Ok(State::Done(_)))).count();
    println!(
        "{} stage(s) done now in {:.1} min, {left} of {} left; report in {}; on {}",
        done.len(),
        t0.elapsed().as_secs_f64() / 60.0,
        plan.stages.len(),
        cfg.report.dir.join("README.md").display(),
        mjdrive::provenance::machine()
    );
    Ok(())
}

fn drive_constant(at: &WorldArgs, pose: usize, steps: u64, c: mjdrive::world::Control) -> Result<()> {
    anyhow::ensure!(
        c.sanitised() == Some(c),
        "controls out of range: steer {} must be in [-1, 1], throttle {} and brake {} in [0, 1]",
        c.steer,
        c.throttle,
        c.brake
    );
    let mut world = at.world_at(vec![], pose)?;
    println!("frame\ttime_s\tx_m\ty_m\tyaw_deg\tspeed_kmh");
    for _ in 0..steps {
        let r = world.step(c);
        let m = world.measurements();
        println!("{}\t{:.1}\t{:.3}\t{:.3}\t{:.2}\t{:.2}", m.frame, m.time, m.pos[0], m.pos[1], m.yaw.to_degrees(), m.forward_speed * 3.6);
        if let Err(e) = r {
            anyhow::bail!("episode failed: {e}");
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn bench_run(
    condition: &str,
    suite_name: &str,
    agent: &AgentSpec,
    opts: AgentOptions,
    weathers: Option<Vec<u32>>,
    shadows: bool,
    repeats: u32,
    jobs: Option<usize>,
    out: Option<PathBuf>,
    tasks: Option<Vec<String>>,
    episodes_limit: Option<usize>,
    shard: Option<String>,
    check: Option<PathBuf>,
) -> Result<()> {
    let s = suite::Suite::resolve(suite_name)?;
    let mut cfg =
        runner::RunConfig::new(&s, suite_name, condition, tasks.as_deref(), repeats, &agent.to_string(), episodes_limit, shard.as_deref())?;
    if let Some(w) = weathers {
        cfg = cfg.with_weathers(&s, &w)?;
    }
    cfg.shadows = shadows;
    let out = out.unwrap_or_else(|| cfg.default_out(condition));
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    let planned = runner::plan(&s, &cfg)?.len();
    let bar = progress_bar(planned as u64, "{bar:40} {pos}/{len} episodes, {msg}, ETA {eta}");
    let t0 = std::time::Instant::now();
    let run = runner::run_folder(&s, &cfg, &out, jobs, &opts, &|done, _total, ok| {
        bar.set_position(done as u64);
        bar.set_message(format!("{ok} succeeded"));
    })?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let res = run.results;
    print!("{}", report::summary_md(&res).split("\n## Notes").next().unwrap_or(""));
    println!(
        "\n{} episodes ({} run now) in {wall:.1} s wall with {jobs} jobs: {} simulated frames, {:.0} frames/s, on {}; wrote {}",
        run.records.len(),
        run.records.len() - run.before,
        run.frames_now,
        run.frames_now as f64 / wall.max(1e-9),
        mjdrive::provenance::machine(),
        out.display()
    );
    anyhow::ensure!(
        res.failed() == 0 || res.failed() < res.episodes_done,
        "every one of the {} episodes failed (e.g. {}): the driver is broken; see {}/episodes.jsonl",
        res.episodes_done,
        res.failed_examples.join("; "),
        out.display()
    );
    if let Some(g) = check {
        let d = report::check_golden(&g, &res)?;
        if !d.is_empty() {
            for l in &d {
                eprintln!("  {l}");
            }
            anyhow::bail!(
                "{} metric(s) differ from {}; if the change is intended, copy {}/results.json there in the same commit",
                d.len(),
                g.display(),
                out.display()
            );
        }
        println!("check: every metric matches {}", g.display());
    }
    Ok(())
}

fn bench_report(runs: &[PathBuf], paper: Option<&Path>, models: &[String], verify: bool, allow_mixed_suites: bool) -> Result<()> {
    let mut all = Vec::new();
    for d in runs {
        all.push((d.display().to_string(), report::load(d)?));
    }
    report::check_comparable(&all, allow_mixed_suites)?;
    if verify {
        for (d, r) in &all {
            let s = suite::Suite::resolve(&r.config.suite)?;
            anyhow::ensure!(
                s.fingerprint() == r.config.suite_hash,
                "{d}: run under suite fingerprint {}, but {} is now {}; cannot verify against another suite",
                r.config.suite_hash,
                r.config.suite,
                s.fingerprint()
            );
            let diffs = report::verify(Path::new(d), &s)?;
            if !diffs.is_empty() {
                for l in diffs.iter().take(50) {
                    eprintln!("  {l}");
                }
                anyhow::bail!("{d}: {} difference(s) between the stored results and its frames/ logs", diffs.len());
            }
            println!("verified {d}: every metric recomputed from frames/ matches ({} episodes)", r.episodes_done);
        }
    }
    let paper = paper.map(report::paper_success).transpose().map_err(|e| anyhow::anyhow!(e))?;
    print!("{}", report::compare_table(&all, paper.as_ref(), models));
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn expert_bar(
    at: &WorldArgs,
    routes: u64,
    jobs: usize,
    json: bool,
    noise: NoiseKind,
    vehicles: Option<usize>,
    pedestrians: Option<usize>,
) -> Result<()> {
    anyhow::ensure!(routes > 0, "--routes must be at least 1");
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    let town = std::sync::Arc::new(Town::resolve(&at.town)?);
    let weather = mjdrive::world::Weather::by_id(at.weather)?;
    let base = suite::Suite::resolve("corl2017")?.dynamic_traffic(&town.name);
    let traffic = TrafficCounts { vehicles: vehicles.unwrap_or(base.vehicles), pedestrians: pedestrians.unwrap_or(base.pedestrians) };
    let ids: Vec<u64> = (0..routes).collect();
    let t0 = std::time::Instant::now();
    let eps = bar::run(town.clone(), weather, traffic, noise, &ids, jobs, &|n| eprint!("\r{n}/{routes} episodes"))?;
    eprintln!();
    let wall = t0.elapsed().as_secs_f64();
    let frames: usize = eps.iter().map(|e| e.result.frames).sum();
    if json {
        for e in &eps {
            println!(
                "{}",
                serde_json::json!({"route": e.route, "ending": e.result.ending, "km": e.km, "events": e.events, "caused_collisions": e.caused_collisions, "route_length": e.result.route_length, "duration": e.result.duration, "dropped_by_collect": e.dropped})
            );
        }
    } else {
        print!("{}", bar::table(&eps));
    }
    println!(
        "{}; {frames} frames in {wall:.1} s wall = {:.0} frames/s ({jobs} jobs) on {}",
        bar::summary(&town.name, noise, traffic, &eps),
        frames as f64 / wall,
        mjdrive::provenance::machine()
    );
    bar::verdict(&eps, noise).map_err(|e| anyhow::anyhow!(e))
}

#[allow(clippy::too_many_arguments)]
fn collect(
    town: &str,
    weathers: Vec<u32>,
    hours: f64,
    out: &Path,
    agent: &str,
    jobs: usize,
    seed: u64,
    traffic: TrafficCounts,
    shadows: bool,
) -> Result<()> {
    use mjdrive::collect::{CollectConfig, collect};
    anyhow::ensure!(hours.is_finite() && hours > 0.0, "--hours must be > 0, got {hours}");
    anyhow::ensure!(!weathers.is_empty(), "--weathers is empty");
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    for w in &weathers {
        mjdrive::world::Weather::by_id(*w)?;
    }
    let agent = agent_spec("agent", agent)?;
    runner::make_agent(&agent, &AgentOptions::default())?;
    let t = Town::resolve(town)?;
    let cfg = CollectConfig { town: t.source.clone(), weathers, hours, seed, traffic, agent: agent.to_string(), shadows };
    let bar = progress_bar((hours * 36_000.0).ceil() as u64, "{bar:40} {pos}/{len} frames, ETA {eta}");
    let t0 = std::time::Instant::now();
    let entries = collect(&cfg, out, jobs, &|done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let kept: Vec<_> = entries.iter().filter(|e| e.status == "kept").collect();
    let frames: usize = kept.iter().map(|e| e.frames).sum();
    let s = mjdrive::dataset::stats(out)?;
    let driven: usize = entries.iter().map(|e| e.driven).sum();
    println!(
        "{}: {} episodes ({} kept, {} dropped), {frames} frames = {:.3} h in {} files ({:.0} bytes/frame); {wall:.1} s wall with {jobs} jobs",
        out.display(),
        entries.len(),
        kept.len(),
        entries.len() - kept.len(),
        frames as f64 / 36_000.0,
        s.files,
        s.bytes as f64 / s.frames.max(1) as f64,
    );
    if !s.episodes_per_noise.is_empty() {
        println!("episodes kept per noise kind: {}", kept_per_noise(&s));
    }
    println!(
        "recorded {:.1} kept frames/s ({driven} frames driven by this dataset's episodes) on {}",
        frames as f64 / wall.max(1e-9),
        mjdrive::provenance::machine()
    );
    Ok(())
}

fn kept_per_noise(s: &mjdrive::dataset::Stats) -> String {
    s.episodes_per_noise
        .iter()
        .map(|(k, v)| format!("{k}: {}/{} ({:.0}%)", v.kept, v.episodes, 100.0 * v.share))
        .collect::<Vec<_>>()
        .join(", ")
}

fn dataset(cmd: DatasetCmd) -> Result<()> {
    match cmd {
        DatasetCmd::Stats { path, json, strict } => {
            let s = mjdrive::dataset::stats(&path)?;
            let verdict = s.check(&path, strict);
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                println!(
                    "{}: {} files, {} rows, {} frames = {:.3} h, {:.1} MB",
                    path.display(),
                    s.files,
                    s.rows,
                    s.frames,
                    s.hours,
                    s.bytes as f64 / 1e6
                );
                println!(
                    "frames per command: {}",
                    s.frames_per_command.iter().map(|(k, v)| format!("{k}: {v}")).collect::<Vec<_>>().join(", ")
                );
                println!(
                    "frames per weather: {}",
                    s.frames_per_weather.iter().map(|(k, v)| format!("{k}: {v}")).collect::<Vec<_>>().join(", ")
                );
                println!("noise on in {:.1}% of frames", 100.0 * s.noise_share);
                if !s.episodes_per_noise.is_empty() {
                    println!("episodes kept per noise kind: {}", kept_per_noise(&s));
                }
                println!(
                    "labels per speed band (m/s): frames, waiting (left out by skip_waiting); over the rest: mean throttle, mean brake, braking \
                        (brake > {})",
                    mjdrive::learn::net::BRAKE_DEADBAND
                );
                for b in &s.frames_per_speed {
                    println!(
                        "  {:>7}: {:>7} frames, {:>6} waiting; throttle {:.3}, brake {:.3}, braking {:.0}%",
                        b.band,
                        b.frames,
                        b.waiting,
                        b.kept_throttle_mean,
                        b.kept_brake_mean,
                        100.0 * b.kept_braking_share
                    );
                }
                println!("pull-away frames (standing still, the expert on the throttle): {}", s.pull_away);
                for b in &s.bad_files {
                    println!("BAD FILE {b}");
                }
            }
            Ok(verdict?)
        }
        DatasetCmd::View { path, index, count, out } => {
            let img = mjdrive::dataset::contact_sheet(&path, index, count)?;
            img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({count} rows from {index})", out.display());
            Ok(())
        }
    }
}

fn suite_cmd(cmd: SuiteCmd) -> Result<()> {
    match cmd {
        SuiteCmd::Pairs { town, seed, count, avoid } => {
            anyhow::ensure!(count > 0, "--count must be at least 1");
            let t = Town::resolve(&town)?;
            let other = match &avoid {
                Some(name) => Some(
                    suite::Suite::resolve(name)?
                        .towns
                        .get(&t.name)
                        .cloned()
                        .ok_or_else(|| anyhow::anyhow!("--avoid {name}: the suite has no pairs for {}", t.name))?,
                ),
                None => None,
            };
            let p = suite::generate_pairs(&t, seed, count, other.as_ref());
            for (k, l) in [("straight", &p.straight), ("one_turn", &p.one_turn), ("navigation", &p.navigation)] {
                anyhow::ensure!(l.len() == count, "only {} {k} pairs fit the task definition in {}", l.len(), t.name);
            }
            let avoided = avoid.as_ref().map_or(String::new(), |a| format!(" --avoid {a}"));
            print!("# bench suite pairs --town {town} --seed {seed} --count {count}{avoided}\n{}", suite::pairs_toml(&t.name, &p));
        }
        SuiteCmd::Check { suite: name } => {
            let s = suite::Suite::resolve(&name)?;
            for l in suite::check_pairs(&s)? {
                println!("{l}");
            }
            println!("suite {} ({}) is valid; fingerprint {}", s.version, mjdrive::store::repo_relative(&s.source), s.fingerprint());
        }
    }
    Ok(())
}

fn town(cmd: TownCmd) -> Result<()> {
    match cmd {
        TownCmd::Stats { town, json } => {
            let t = Town::resolve(&town)?;
            let s = t.stats();
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                println!("town            {} ({})", s.name, t.spec.name);
                println!("road length     {:.3} km (node-to-node centrelines)", s.road_km);
                println!("lane length     {:.3} km (all lane centrelines, connectors included)", s.lane_km);
                println!("junctions       {} ({} T-junctions), {} corners", s.junctions, s.t_junctions, s.corners);
                println!("roads / lanes   {} / {}", s.roads, s.lanes);
                println!("traffic lights  {}", s.traffic_lights);
                println!("buildings       {}, vegetation {}", s.buildings, s.trees);
                println!(
                    "furniture       {} lamps, {} bins and hydrants, {} walls or fences, {} parked cars",
                    s.lamps, s.kerb_items, s.boundaries, s.parked_cars
                );
                println!("geoms           {}", s.geoms);
            }
        }
        TownCmd::Map { town, out, scale, trajectory } => {
            anyhow::ensure!(scale.is_finite() && scale > 0.0 && scale <= 20.0, "--scale must be in (0, 20], got {scale}");
            let t = Town::resolve(&town)?;
            let mut cv = t.map_canvas(scale);
            if let Some(p) = trajectory {
                let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
                let log = mjdrive::episode::parse_frames_csv(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
                mjdrive::bench::plot::draw_trajectory(&mut cv, &log);
            }
            cv.img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({}x{})", out.display(), cv.img.width(), cv.img.height());
        }
        TownCmd::Mjcf { town, out } => {
            let t = Town::resolve(&town)?;
            let (xml, geoms, files) = t.to_mjcf();
            let named: Vec<(&str, &[u8])> = files.iter().map(|(n, b)| (n.as_str(), b.as_slice())).collect();
            let model = mjdrive::sim::compile_with_files(&xml, &named, &t.source)?;
            mjdrive::store::write_atomic(&out, xml.as_bytes())?;
            // The textures go next to the model, where MuJoCo looks for them.
            let dir = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
            for (name, bytes) in &files {
                mjdrive::store::write_atomic(&dir.join(name), bytes)?;
            }
            println!(
                "wrote {} and {} textures beside it ({} geoms, compiled: ngeom = {})",
                out.display(),
                files.len(),
                geoms,
                model.ffi().ngeom
            );
        }
    }
    Ok(())
}
