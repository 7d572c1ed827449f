//! The command line's flags, documented once, where they are defined: `bench --help`
//! shows them. `main.rs` holds what each command does with them.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use mjdrive::actors::TrafficCounts;
use mjdrive::agents::noise::NoiseKind;
use mjdrive::agents::spec::{AgentOptions, AgentSpec, Device};
use mjdrive::town::Town;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "bench", version, about = "mjdrive: a headless closed-loop driving benchmark on MuJoCo")]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) cmd: Cmd,
}

/// Where learned drivers run (ignored by the expert).
#[derive(clap::Args, Clone)]
pub(crate) struct LearnedArgs {
    /// Device for learned drivers: cpu, cuda (needs a CUDA libtorch in LIBTORCH; see the
    /// README, GPU), or auto (cuda when available).
    #[arg(long, value_enum, default_value = "cpu")]
    pub(crate) device: DeviceArg,
    /// Torch intra-op threads per worker. 1 (the default) keeps inference from fighting
    /// the worker's rendering for the cores; `bench perf` measures the choice.
    #[arg(long, default_value_t = 1)]
    pub(crate) torch_threads: usize,
    /// For a cil: driver of an estimated-depth model (est-d, est-ef): the depth model
    /// that estimates its depth channel instead of the one it was trained with, a
    /// `bench train-depth` folder or torchscript:FILE (uint8 RGB [N, 3, 88, 200] in,
    /// depth [N, 1, 88, 200] out, in metres unless FILE.json says
    /// {"output": "active_depth"}; README, Monocular depth).
    #[arg(long)]
    pub(crate) depth_model: Option<String>,
    /// For a cil: driver: also the released CIL agent's `avoid_stopping` rule, which the
    /// protocol leaves out: below 2 m/s, when the speed branch reads more than 3 m/s
    /// from the image, no brake and (5.6 m/s - speed) / 25 more throttle. Recorded in
    /// the driver's name (`cil:DIR+avoid-stopping`; README, Learned drivers).
    #[arg(long)]
    pub(crate) avoid_stopping: bool,
}

impl LearnedArgs {
    pub(crate) fn options(&self) -> Result<AgentOptions> {
        anyhow::ensure!(self.torch_threads > 0, "--torch-threads must be at least 1");
        Ok(AgentOptions { device: self.device.into(), torch_threads: self.torch_threads })
    }

    /// The driver `agent` names, with --depth-model and --avoid-stopping applied.
    pub(crate) fn agent(&self, agent: &str) -> Result<AgentSpec> {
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
pub(crate) struct TrainRunArgs {
    /// Override the config's iterations (more continue a finished run).
    #[arg(long)]
    pub(crate) iters: Option<u64>,
    /// Override the config's batch size.
    #[arg(long)]
    pub(crate) batch: Option<usize>,
    /// Override the config's seed.
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Torch threads (1 makes training bitwise reproducible).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Where the network trains: cpu, cuda (needs a CUDA libtorch), auto.
    #[arg(long, value_enum, default_value = "cpu")]
    pub(crate) device: DeviceArg,
}

impl TrainRunArgs {
    /// Applies the overrides to a config's (iters, batch, seed) and sets the threads.
    pub(crate) fn apply(&self, iters: &mut u64, batch: &mut usize, seed: &mut u64) -> Result<tch::Device> {
        *iters = self.iters.unwrap_or(*iters);
        *batch = self.batch.unwrap_or(*batch);
        *seed = self.seed.unwrap_or(*seed);
        set_torch_threads(self.threads)?;
        Ok(Device::from(self.device).tch())
    }
}

/// `--threads`: libtorch's intra-op threads when given, libtorch's default otherwise.
pub(crate) fn set_torch_threads(threads: Option<usize>) -> Result<()> {
    if let Some(t) = threads {
        anyhow::ensure!(t > 0, "--threads must be at least 1");
        tch::set_num_threads(t as i32);
    }
    Ok(())
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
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
        /// Benchmark repeats (the paper ran 3). A folder of the whole plan (no
        /// --episodes-limit, no --shard) run with fewer repeats goes on with the ones it
        /// lacks, keeping the episodes driven; fewer than its own are refused.
        #[arg(long, default_value_t = 1)]
        repeats: u32,
        /// Worker threads (default: all cores). Results do not depend on it.
        #[arg(long)]
        jobs: Option<usize>,
        /// Episodes each worker drives in lockstep for a learned driver that batches
        /// (cil:, and torchscript: modules that take any batch), their observations
        /// answered by one forward pass of exactly K rows per frame. A learned driver's
        /// results depend on K (batch 1 is not bitwise batch K in libtorch) but on
        /// nothing else: not on --jobs nor on which episodes share a batch. Recorded in
        /// run.json; ignored (1) for the expert, the reference driver and batch-1
        /// modules. 1 by default: on two CPU cores K = 8 was slower (docs/benchmark.md,
        /// Lockstep; `bench perf` measures both).
        #[arg(long, default_value_t = mjdrive::bench::lockstep::DEFAULT_K)]
        lockstep: usize,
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
    /// On-policy training (DAgger): behaviour cloning on --data, then rounds in which the
    /// model drives the dataset's town, weathers and traffic in a mixture with the expert
    /// (beta from the config), the expert labels every frame it sees, the frames join the
    /// data and training goes on; every round's checkpoint is selected by driving the
    /// validation pairs. Resumable round by round with the same command. Writes a `bench
    /// train` folder (cil:OUT drives it) with rounds/, dagger.csv and dagger.png.
    Dagger {
        /// Variant: rgb, d, ss, ef, mf, lf.
        #[arg(long)]
        model: String,
        /// The expert dataset (`bench collect`) of the warm start; the rounds drive its
        /// town, weathers and traffic.
        #[arg(long)]
        data: PathBuf,
        /// DAgger config (configs/train/dagger-cpu.toml).
        #[arg(long, default_value = "configs/train/dagger-cpu.toml")]
        config: PathBuf,
        /// Model folder.
        #[arg(long)]
        out: PathBuf,
        /// Override the config's rounds (more continue a finished run).
        #[arg(long)]
        rounds: Option<u32>,
        /// Take round 0 from a finished `bench train` folder of the same variant, data
        /// and training config trained to warm_iters (a `bench experiment` training
        /// stage, whose recorded wall time counts as its compute), copied into a new --out.
        #[arg(long)]
        warm_start: Option<PathBuf>,
        /// Override the training config's seed (the rounds' routes follow it).
        #[arg(long)]
        seed: Option<u64>,
        /// Torch threads of training (1 makes it bitwise reproducible).
        #[arg(long)]
        threads: Option<usize>,
        /// Where the network trains: cpu, cuda (needs a CUDA libtorch), auto. The
        /// rounds' drives run on the CPU.
        #[arg(long, value_enum, default_value = "cpu")]
        device: DeviceArg,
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
        /// avoid_stopping, frames, mae, per_branch, per_speed, bend_frames, bend_mae,
        /// bend_per_speed (the follow-lane frames approaching a bend; null without the
        /// dataset's town), bend_steer_response (rows: speed, label_abs_steer, abs_steer,
        /// steer_ratio: the follow head's steer on those frames with the speed input set
        /// to 0, 2, 5, 9.5 m/s; empty without the town), bend_per_distance (rows: band (m to the corner: 0, 0-10, 10-20, 20-30), frames, speed_mean, label_braking_share, label_brake_mean, label_throttle_mean, braking_share, raw_brake_mean, throttle_mean; empty without the town), turn_frames and
        /// turn_steer_response (the same on the moving turn-left and turn-right frames, with
        /// their commanded head), speed_path, speed_response,
        /// unit_activity, models, git_revision, libtorch, machine; per_branch rows: branch,
        /// frames, mae, label_braking_share, braking_share (over the moving frames); per_speed rows: band, frames, waiting,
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
    /// Keep a trained CIL model folder's checkpoint as a half-precision `cil:` folder to
    /// commit (best.ot in half precision, model.json, best.json, source.txt with the
    /// FNV-1a of the full-precision checkpoint): half the size, and it drives as the
    /// full-precision folder does up to float16 rounding of the weights.
    Keep {
        /// Model folder (`bench train --out` or `bench dagger --out`).
        #[arg(long)]
        model: PathBuf,
        /// Checkpoint to keep (default: the one `cil:` drives, best.ot else last.ot).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Output folder (made; must not hold a model already).
        #[arg(long)]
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
pub(crate) struct WorldArgs {
    /// Town name or path to a town .toml file.
    #[arg(long)]
    pub(crate) town: String,
    /// Weather preset id (1, 3, 6, 8, 4, 14).
    #[arg(long, default_value_t = 1)]
    pub(crate) weather: u32,
}

impl WorldArgs {
    /// The world without traffic, the car at rest at start pose `pose`.
    pub(crate) fn world_at(&self, cameras: Vec<mjdrive::sensors::camera::CameraMount>, pose: usize) -> Result<mjdrive::world::World> {
        let t = std::sync::Arc::new(Town::resolve(&self.town)?);
        let w = mjdrive::world::Weather::by_id(self.weather)?;
        let mut world = mjdrive::world::World::with_traffic(t, w, cameras, TrafficCounts::NONE)?;
        let p = world.pose(pose)?;
        world.reset(p);
        Ok(world)
    }
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum TrafficArg {
    None,
    Dynamic,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum NoiseArg {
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
pub(crate) enum DeviceArg {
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
pub(crate) enum NetArg {
    Tiny,
    CilSized,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum CameraArg {
    Center,
    Left,
    Right,
}

impl CameraArg {
    pub(crate) fn name(self) -> &'static str {
        match self {
            CameraArg::Center => "center",
            CameraArg::Left => "left",
            CameraArg::Right => "right",
        }
    }
}

#[derive(Subcommand)]
pub(crate) enum DatasetCmd {
    /// Hours, frames, frames per command and weather, noise share, the share of episodes
    /// kept per noise kind, the expert's throttle and brake labels per speed band (with
    /// the waiting frames that `skip_waiting` leaves out), over all frames and over the
    /// turn frames, and a check of every file (bad files are listed by name). --json:
    /// one object with frames, files, rows, hours, bytes, frames_per_command,
    /// frames_per_weather, noise_share, bad_files, episodes_per_noise, frames_per_speed,
    /// turn_frames_per_speed, pull_away, pull_away_per_command, setting_off_per_command,
    /// bend_frames, bend_share_of_follow, bend_frames_per_speed (the follow-lane frames
    /// approaching or on a bend outside a junction; null where the folder does not say
    /// its town). Exits non-zero when the
    /// folder has no readable data file.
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
pub(crate) enum SuiteCmd {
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
pub(crate) enum TownCmd {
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

/// An `--agent`-like flag's value as a driver spec; errors name the flag.
pub(crate) fn agent_spec(flag: &str, s: &str) -> Result<AgentSpec> {
    s.parse::<AgentSpec>().with_context(|| format!("--{flag}"))
}
