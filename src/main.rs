//! `bench`: the command line over the mjdrive library. Flags are documented here, once;
//! `bench --help` shows them.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use mjdrive::store::write_atomic;
use mjdrive::town::Town;
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "bench", version, about = "mjdrive: a headless closed-loop driving benchmark on MuJoCo")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Drive one episode. With `--agent expert` (the default): random route N of the
    /// town, with or without traffic, until the goal or the time budget; prints a summary
    /// and with --record writes the per-frame log. With `--agent constant`: fixed
    /// controls from start pose --pose, printing the trajectory (one line per 100 ms).
    Drive {
        #[command(flatten)]
        at: WorldArgs,
        /// Who drives: expert (privileged autopilot) or constant (the fixed controls below).
        #[arg(long, default_value = "expert")]
        agent: String,
        /// Route number: a seeded random start and goal on the town's road lanes.
        #[arg(long, default_value_t = 0)]
        route: u64,
        /// Traffic: none, or dynamic (the protocol's counts: Town 1 20 cars and 50
        /// pedestrians, Town 2 15 and 50; other towns 20 and 50).
        #[arg(long, default_value = "none")]
        traffic: String,
        /// Override the number of NPC cars / pedestrians.
        #[arg(long)]
        vehicles: Option<usize>,
        #[arg(long)]
        pedestrians: Option<usize>,
        /// Episode seed (traffic placement, light phases, noise); default: the route number.
        #[arg(long)]
        seed: Option<u64>,
        /// Noise injected into the expert's controls: none, lateral, longitudinal.
        #[arg(long, default_value = "none")]
        noise: String,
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
    /// Render every camera at a start pose: full 800x600 RGB, depth (16-bit mm PNG and an
    /// 8-bit preview), segmentation, and the 200x88 network views (with active depth).
    Render {
        #[command(flatten)]
        at: WorldArgs,
        /// Start pose index: the midpoint of road lane N, heading along it.
        #[arg(long, default_value_t = 0)]
        pose: usize,
        /// Cameras to render (comma-separated): center, left, right.
        #[arg(long, default_value = "center,left,right", value_delimiter = ',')]
        cameras: Vec<String>,
        /// Output folder.
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Throughput on this machine: physics-only control steps/s and camera frames/s
    /// (a benchmark; tests never time anything).
    Perf {
        /// Town name or path to a town .toml file.
        #[arg(long, default_value = "town1")]
        town: String,
        /// Control steps timed per figure.
        #[arg(long, default_value_t = 300)]
        steps: usize,
        /// Print one JSON object (keys: physics_steps_per_s, center_rgbd_200x88_fps,
        /// three_cams_rgbd_200x88_fps, center_rgbd_800x600_fps, three_cams_all_200x88_fps,
        /// machine, town, steps).
        #[arg(long)]
        json: bool,
    },
    /// The expert's quality bar: N seeded random routes with the protocol's dynamic
    /// traffic; prints success, events, collisions and speed (a benchmark, not a test).
    /// Exits non-zero when fewer than 98% of the episodes are clean.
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
        /// Inject noise (lateral, longitudinal) as `bench collect` does; the bar is then
        /// that collect keeps at least 80% of the episodes.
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
        /// Driver: expert (the privileged autopilot).
        #[arg(long, default_value = "expert")]
        agent: String,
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
    /// Record an imitation-learning dataset: the expert with noise injection drives
    /// seeded random routes with traffic; three cameras at 10 frames per second, in the
    /// CIL HDF5 layout (see the README). Resumable: rerun the same command after a kill.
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

/// Where a world command runs: town, weather and start pose.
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
    fn world(&self, cameras: Vec<mjdrive::sensors::camera::CameraMount>, capacity: mjdrive::actors::TrafficCounts) -> Result<mjdrive::world::World> {
        let t = std::sync::Arc::new(Town::resolve(&self.town)?);
        let w = mjdrive::world::Weather::by_id(self.weather)?;
        Ok(mjdrive::world::World::with_traffic(t, w, cameras, capacity)?)
    }

    /// The world without traffic, the car at rest at start pose `pose`.
    fn world_at(&self, cameras: Vec<mjdrive::sensors::camera::CameraMount>, pose: usize) -> Result<mjdrive::world::World> {
        let mut world = self.world(cameras, mjdrive::actors::TrafficCounts::NONE)?;
        let p = world.pose(pose)?;
        world.reset(p);
        Ok(world)
    }
}

#[derive(Subcommand)]
enum DatasetCmd {
    /// Hours, frames, frames per command and weather, noise share, the share of episodes
    /// kept per noise kind, and a check of every file (bad files are listed by name).
    /// --json: one object with frames, files, rows, hours, bytes, frames_per_command,
    /// frames_per_weather, noise_share, bad_files, episodes_per_noise. Exits non-zero when
    /// the folder has no readable data file.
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
        /// Rows to show.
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
    },
    /// Load a suite and check that every pair meets its task's definition.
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
        /// roads, lanes, traffic_lights, buildings, trees, geoms).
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
    if let Err(e) = run(Cli::parse()) {
        // One line: the chain of contexts, outermost first.
        let msg: Vec<String> = e.chain().map(|c| c.to_string()).collect();
        eprintln!("error: {}", msg.join(": "));
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Town { cmd } => town(cmd),
        Cmd::Suite { cmd } => suite(cmd),
        Cmd::Collect { town, weathers, hours, out, jobs, seed, vehicles, pedestrians } => collect(&town, weathers, hours, &out, jobs, seed, vehicles, pedestrians),
        Cmd::Dataset { cmd } => dataset(cmd),
        Cmd::Run { condition, suite, agent, repeats, jobs, out, tasks, episodes_limit, shard, check } => bench_run(&condition, &suite, &agent, repeats, jobs, out, tasks, episodes_limit, shard, check),
        Cmd::Merge { shards, out } => bench_merge(&shards, &out),
        Cmd::Report { runs, paper, models, verify, allow_mixed_suites } => bench_report(&runs, paper.as_deref(), &models, verify, allow_mixed_suites),
        Cmd::Perf { town, steps, json } => {
            anyhow::ensure!(steps > 0, "--steps must be at least 1");
            let p = mjdrive::perf::run(std::sync::Arc::new(Town::resolve(&town)?), steps)?;
            if json {
                println!("{}", serde_json::to_string(&p)?);
            } else {
                println!("machine                          {}", p.machine);
                println!("town / steps                     {} / {}", p.town, p.steps);
                println!("physics only                     {:8.0} control steps/s (10 physics steps each)", p.physics_steps_per_s);
                println!("centre RGB+depth 200x88          {:8.1} frames/s (physics included)", p.center_rgbd_200x88_fps);
                println!("3 cameras RGB+depth 200x88       {:8.1} frames/s", p.three_cams_rgbd_200x88_fps);
                println!("3 cameras RGB+depth+seg 200x88   {:8.1} frames/s", p.three_cams_all_200x88_fps);
                println!("centre RGB+depth 800x600         {:8.1} frames/s", p.center_rgbd_800x600_fps);
            }
            Ok(())
        }
        Cmd::ExpertBar { at, routes, jobs, json, noise, vehicles, pedestrians } => expert_bar(&at, routes, jobs, json, noise.into(), vehicles, pedestrians),
        Cmd::Render { at, pose, cameras, out } => render(&at, pose, &cameras, &out),
        Cmd::Drive { at, agent, route, traffic, vehicles, pedestrians, seed, noise, record, frames_every, steps, steer, throttle, brake, pose } => {
            if agent == "expert" {
                return drive_expert(&at, route, &traffic, vehicles, pedestrians, seed, &noise, record.as_deref(), frames_every);
            }
            anyhow::ensure!(agent == "constant", "--agent: unknown agent '{agent}' (expert, constant)");
            let mut world = at.world_at(vec![], pose)?;
            let c = mjdrive::world::Control { steer, throttle, brake };
            anyhow::ensure!(c.sanitised() == Some(c), "controls out of range: steer {steer} must be in [-1, 1], throttle {throttle} and brake {brake} in [0, 1]");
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
    }
}

#[allow(clippy::too_many_arguments)]
fn bench_run(condition: &str, suite: &str, agent: &str, repeats: u32, jobs: Option<usize>, out: Option<PathBuf>, tasks: Option<Vec<String>>, episodes_limit: Option<usize>, shard: Option<String>, check: Option<PathBuf>) -> Result<()> {
    use mjdrive::bench::{report, runner, suite::{Suite, SuiteError, Task}};
    let s = Suite::resolve(suite)?;
    let conditions: Vec<String> = if condition == "all" { s.conditions.iter().map(|c| c.name.clone()).collect() } else { vec![s.condition(condition)?.name.clone()] };
    let tasks: Vec<Task> = match tasks {
        Some(v) => v.iter().map(|t| Task::parse(t).ok_or(SuiteError::UnknownTask { name: t.clone() })).collect::<Result<_, _>>()?,
        None => s.tasks.clone(),
    };
    anyhow::ensure!(repeats > 0, "--repeats must be at least 1");
    anyhow::ensure!(episodes_limit != Some(0), "--episodes-limit must be at least 1");
    let shard = shard.as_deref().map(runner::parse_shard).transpose()?;
    runner::make_agent(agent)?;
    let cfg = runner::RunConfig { suite: suite.to_string(), suite_version: s.version.clone(), suite_hash: s.fingerprint(), conditions, tasks, repeats, agent: agent.to_string(), episodes_limit, shard };
    let out = out.unwrap_or_else(|| {
        let mut name = format!("{condition}-{}", agent.replace([':', '/'], "_"));
        if let Some((i, n)) = shard {
            name.push_str(&format!("-shard{i}-{n}"));
        }
        PathBuf::from("runs").join(name)
    });
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    let dir = runner::RunDir::open(&out, &cfg)?;
    let planned = runner::plan(&s, &cfg)?.len();
    let bar = indicatif::ProgressBar::new(planned as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} episodes, {msg}, ETA {eta}").expect("a valid template"));
    let t0 = std::time::Instant::now();
    let before = dir.records()?;
    let recs = runner::run(&s, &cfg, &dir, jobs, &|done, _total, ok| {
        bar.set_position(done as u64);
        bar.set_message(format!("{ok} succeeded"));
    })?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let res = report::make_results(&s, &cfg, planned, &recs);
    report::write_reports(&out, &res)?;
    mjdrive::bench::plot::write_report_png(&out, &s, &cfg, &recs)?;
    print!("{}", report::summary_md(&res).split("\n## Notes").next().unwrap_or(""));
    let done_before: std::collections::BTreeSet<usize> = before.iter().map(|r| r.index).collect();
    let frames: usize = recs.iter().filter(|r| !done_before.contains(&r.index)).map(|r| r.frames).sum();
    println!(
        "\n{} episodes ({} run now) in {wall:.1} s wall with {jobs} jobs: {frames} simulated frames, {:.0} frames/s, on {}; wrote {}",
        recs.len(),
        recs.len() - before.len(),
        frames as f64 / wall.max(1e-9),
        mjdrive::perf::machine(),
        out.display()
    );
    if let Some(g) = check {
        let text = std::fs::read_to_string(&g).with_context(|| format!("reading {}", g.display()))?;
        let golden: report::Results = serde_json::from_str(&text).with_context(|| format!("parsing {}", g.display()))?;
        let d = report::diff(&golden.results, &res.results);
        if !d.is_empty() {
            for l in &d {
                eprintln!("  {l}");
            }
            anyhow::bail!("{} metric(s) differ from {}; if the change is intended, copy {}/results.json there in the same commit", d.len(), g.display(), out.display());
        }
        println!("check: every metric matches {}", g.display());
    }
    Ok(())
}

fn bench_merge(shards: &[PathBuf], out: &std::path::Path) -> Result<()> {
    use mjdrive::bench::{report, runner, suite::Suite};
    let mut cfgs = Vec::new();
    let mut recs: std::collections::BTreeMap<usize, runner::EpisodeRecord> = std::collections::BTreeMap::new();
    for d in shards {
        let p = d.join("run.json");
        let cfg: runner::RunConfig = serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?).with_context(|| format!("parsing {}", p.display()))?;
        for r in runner::read_records(&d.join("episodes.jsonl"))? {
            if let Some(old) = recs.get(&r.index) {
                anyhow::ensure!(old == &r, "{}: episode {} differs from the same episode in another shard", d.display(), r.id.key());
            }
            recs.insert(r.index, r);
        }
        cfgs.push((d.clone(), cfg));
    }
    let (_, first) = &cfgs[0];
    let mut whole = first.clone();
    whole.shard = None;
    for (d, c) in &cfgs {
        let mut c2 = c.clone();
        c2.shard = None;
        anyhow::ensure!(c2 == whole, "{} is a shard of another run than {}", d.display(), cfgs[0].0.display());
    }
    let s = Suite::resolve(&whole.suite)?;
    anyhow::ensure!(s.version == whole.suite_version, "the suite file is now version {}, the shards were run with {}", s.version, whole.suite_version);
    let planned = runner::plan(&s, &whole)?;
    let missing: Vec<String> = planned.iter().filter(|(k, _)| !recs.contains_key(k)).map(|(_, id)| id.key()).collect();
    let dir = runner::RunDir::open(out, &whole)?;
    let mut lines = String::new();
    for (d, _) in &cfgs {
        for r in recs.values() {
            let src = d.join("frames").join(format!("{}.csv", r.id.key()));
            if src.exists() {
                std::fs::copy(&src, dir.frames_path(&r.id)).with_context(|| format!("copying {}", src.display()))?;
            }
        }
    }
    for r in recs.values() {
        lines.push_str(&serde_json::to_string(r)?);
        lines.push('\n');
    }
    write_atomic(&out.join("episodes.jsonl"), lines.as_bytes())?;
    let all: Vec<runner::EpisodeRecord> = recs.into_values().collect();
    let res = report::make_results(&s, &whole, planned.len(), &all);
    report::write_reports(out, &res)?;
    mjdrive::bench::plot::write_report_png(out, &s, &whole, &all)?;
    if !missing.is_empty() {
        println!("merged {} episodes into {}; {} still missing (first: {}), so the result is partial", all.len(), out.display(), missing.len(), missing[0]);
    } else {
        println!("merged {} episodes from {} shards into {}", all.len(), shards.len(), out.display());
    }
    Ok(())
}

fn bench_report(runs: &[PathBuf], paper: Option<&std::path::Path>, models: &[String], verify: bool, allow_mixed_suites: bool) -> Result<()> {
    use mjdrive::bench::report;
    let mut all: Vec<(String, report::Results)> = Vec::new();
    for d in runs {
        let p = d.join("results.json");
        let r: report::Results = serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?).with_context(|| format!("parsing {}", p.display()))?;
        if let Some((n0, r0)) = all.first()
            && r0.config.suite_hash != r.config.suite_hash
            && !allow_mixed_suites
        {
            anyhow::bail!(
                "{} was scored under suite {} (fingerprint {}), {n0} under {} ({}): not comparable; pass --allow-mixed-suites to show them anyway",
                d.display(),
                r.suite_version,
                r.config.suite_hash,
                r0.suite_version,
                r0.config.suite_hash
            );
        }
        if verify {
            let s = mjdrive::bench::suite::Suite::resolve(&r.config.suite)?;
            anyhow::ensure!(s.fingerprint() == r.config.suite_hash, "{}: run under suite fingerprint {}, but {} is now {}; cannot verify against another suite", d.display(), r.config.suite_hash, r.config.suite, s.fingerprint());
            let diffs = report::verify(d, &s)?;
            if !diffs.is_empty() {
                for l in diffs.iter().take(50) {
                    eprintln!("  {l}");
                }
                anyhow::bail!("{}: {} difference(s) between the stored results and its frames/ logs", d.display(), diffs.len());
            }
            println!("verified {}: every metric recomputed from frames/ matches ({} episodes)", d.display(), r.episodes_done);
        }
        all.push((d.display().to_string(), r));
    }
    let paper = paper.map(report::paper_success).transpose().map_err(|e| anyhow::anyhow!(e))?;
    let mut keys: Vec<(String, mjdrive::bench::suite::Task)> = Vec::new();
    for (_, r) in &all {
        for x in &r.results {
            if !keys.contains(&(x.condition.clone(), x.task)) {
                keys.push((x.condition.clone(), x.task));
            }
        }
    }
    let mut head = format!("{:18} {:19}", "condition", "task");
    for (n, r) in &all {
        head.push_str(&format!(" {:>22}", format!("{}{}", n.rsplit('/').next().unwrap_or(n), if r.complete { "" } else { " (partial)" })));
    }
    if paper.is_some() {
        for m in models {
            head.push_str(&format!(" {:>14}", format!("paper {m}")));
        }
    }
    println!("success rate, %:\n{head}");
    for (c, t) in &keys {
        let mut line = format!("{:18} {:19}", c, t.name());
        for (_, r) in &all {
            let cell = r.results.iter().find(|x| &x.condition == c && x.task == *t).map_or("-".to_string(), |x| format!("{:.1} +- {:.1}", x.success_rate, x.success_std));
            line.push_str(&format!(" {cell:>22}"));
        }
        if let Some(p) = &paper {
            for m in models {
                let cell = p.get(&(c.clone(), t.name().to_string(), m.clone())).map_or("-".to_string(), |(a, b)| format!("{a:.1} +- {b:.1}"));
                line.push_str(&format!(" {cell:>14}"));
            }
        }
        println!("{line}");
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn collect(town: &str, weathers: Vec<u32>, hours: f64, out: &std::path::Path, jobs: usize, seed: u64, vehicles: usize, pedestrians: usize) -> Result<()> {
    use mjdrive::dataset::collect::{CollectConfig, collect};
    anyhow::ensure!(hours.is_finite() && hours > 0.0, "--hours must be > 0, got {hours}");
    anyhow::ensure!(!weathers.is_empty(), "--weathers is empty");
    for w in &weathers {
        mjdrive::world::Weather::by_id(*w)?;
    }
    let t = Town::resolve(town)?;
    let cfg = CollectConfig { town: t.source.clone(), weathers, hours, seed, traffic: mjdrive::actors::TrafficCounts { vehicles, pedestrians } };
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    let bar = indicatif::ProgressBar::new((hours * 36_000.0).ceil() as u64);
    bar.set_style(indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames, ETA {eta}").expect("a valid template"));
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
        println!("episodes kept per noise kind: {}", s.episodes_per_noise.iter().map(|(k, v)| format!("{k}: {}/{} ({:.0}%)", v.kept, v.episodes, 100.0 * v.share)).collect::<Vec<_>>().join(", "));
    }
    println!("recorded {:.1} kept frames/s ({driven} frames driven by this dataset's episodes) on {}", frames as f64 / wall.max(1e-9), mjdrive::perf::machine());
    Ok(())
}

fn dataset(cmd: DatasetCmd) -> Result<()> {
    use mjdrive::dataset::{self, Chunk, H, W, col};
    match cmd {
        DatasetCmd::Stats { path, json, strict } => {
            let s = dataset::stats(&path)?;
            let verdict = s.check(&path, strict);
            if json {
                println!("{}", serde_json::to_string(&s)?);
            } else {
                println!("{}: {} files, {} rows, {} frames = {:.3} h, {:.1} MB", path.display(), s.files, s.rows, s.frames, s.hours, s.bytes as f64 / 1e6);
                println!("frames per command: {}", s.frames_per_command.iter().map(|(k, v)| format!("{k}: {v}")).collect::<Vec<_>>().join(", "));
                println!("frames per weather: {}", s.frames_per_weather.iter().map(|(k, v)| format!("{k}: {v}")).collect::<Vec<_>>().join(", "));
                println!("noise on in {:.1}% of frames", 100.0 * s.noise_share);
                if !s.episodes_per_noise.is_empty() {
                    println!("episodes kept per noise kind: {}", s.episodes_per_noise.iter().map(|(k, v)| format!("{k}: {}/{} ({:.0}%)", v.kept, v.episodes, 100.0 * v.share)).collect::<Vec<_>>().join(", "));
                }
                for b in &s.bad_files {
                    println!("BAD FILE {b}");
                }
            }
            verdict?;
        }
        DatasetCmd::View { path, index, count, out } => {
            anyhow::ensure!(count > 0 && count <= 60, "--count must be in 1..=60");
            let files = dataset::files(&path)?;
            let mut rows: Vec<(Chunk, usize)> = Vec::new();
            let mut skip = index;
            for f in &files {
                if rows.len() >= count {
                    break;
                }
                let c = Chunk::read(f)?;
                let n = c.rows();
                if skip >= n {
                    skip -= n;
                    continue;
                }
                for r in skip..n.min(skip + count - rows.len()) {
                    rows.push((c.clone(), r));
                }
                skip = 0;
            }
            anyhow::ensure!(!rows.is_empty(), "{}: no row {index} (the dataset has fewer rows)", path.display());
            let (tw, th) = (W as u32, H as u32);
            let strip = 16u32;
            let bounds = mjdrive::town::geom::Aabb { min: mjdrive::town::geom::v2(0.0, 0.0), max: mjdrive::town::geom::v2((3 * tw + 20) as f64, (rows.len() as u32 * (th + strip)) as f64) };
            let mut cv = mjdrive::town::map::MapCanvas::new(bounds, 1.0, image::Rgb([255, 255, 255]));
            for (k, (c, r)) in rows.iter().enumerate() {
                let y0 = k as u32 * (th + strip);
                let px = H * W;
                let rgb = image::RgbImage::from_raw(tw, th, c.rgb[r * px * 3..(r + 1) * px * 3].to_vec()).expect("a full image");
                let dep = image::RgbImage::from_fn(tw, th, |x, y| {
                    let v = c.depth[r * px + (y * tw + x) as usize];
                    image::Rgb([v, v, v])
                });
                let seg = image::RgbImage::from_fn(tw, th, |x, y| {
                    let v = c.seg[r * px + (y * tw + x) as usize] as usize;
                    image::Rgb(mjdrive::sensors::seg::PALETTE[v.min(mjdrive::sensors::seg::PALETTE.len() - 1)])
                });
                for (i, img) in [rgb, dep, seg].iter().enumerate() {
                    image::imageops::overlay(&mut cv.img, img, (i as u32 * (tw + 10)) as i64, y0 as i64);
                }
                let text = format!(
                    "ROW {} CAM {} STEER {:.3} GAS {:.2} BRAKE {:.2} CMD {} V {:.1} NOISE {}",
                    index + k,
                    c.camera[*r],
                    c.target(*r, col::STEER),
                    c.target(*r, col::GAS),
                    c.target(*r, col::BRAKE),
                    c.target(*r, col::COMMAND),
                    c.target(*r, col::SPEED),
                    c.target(*r, col::NOISE)
                );
                let yc = bounds.max.y - (y0 + th + strip / 2) as f64;
                cv.label(mjdrive::town::geom::v2(bounds.max.x / 2.0, yc), &text, 2, image::Rgb([255, 255, 255]));
            }
            cv.img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({} rows from {})", out.display(), rows.len(), index);
        }
    }
    Ok(())
}

fn suite(cmd: SuiteCmd) -> Result<()> {
    use mjdrive::bench::suite;
    match cmd {
        SuiteCmd::Pairs { town, seed, count } => {
            anyhow::ensure!(count > 0, "--count must be at least 1");
            let t = Town::resolve(&town)?;
            let p = suite::generate_pairs(&t, seed, count);
            for (k, l) in [("straight", &p.straight), ("one_turn", &p.one_turn), ("navigation", &p.navigation)] {
                anyhow::ensure!(l.len() == count, "only {} {k} pairs fit the task definition in {}", l.len(), t.name);
            }
            print!("# bench suite pairs --town {town} --seed {seed} --count {count}\n{}", suite::pairs_toml(&t.name, &p));
        }
        SuiteCmd::Check { suite: name } => {
            let s = suite::Suite::resolve(&name)?;
            for (town, pairs) in &s.towns {
                let t = Town::resolve(town)?;
                for task in [suite::Task::Straight, suite::Task::OneTurn, suite::Task::Navigation] {
                    for (i, p) in pairs.for_task(task).iter().enumerate() {
                        let r = suite::pair_route(&t.network, p).map_err(|e| anyhow::anyhow!("{}: towns.{town}.{} pair {i}: {e}", s.source.display(), task.name()))?;
                        anyhow::ensure!(suite::fits(&t.network, task, &r), "{}: towns.{town} {} pair {i} does not fit its task ({:.0} m, turns {:?})", s.source.display(), task.name(), r.length, suite::turns(&t.network, &r));
                    }
                }
                println!("{town}: {} straight, {} one-turn, {} navigation pairs fit their tasks", pairs.straight.len(), pairs.one_turn.len(), pairs.navigation.len());
            }
            println!("suite {} ({}) is valid", s.version, s.source.display());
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
                println!("geoms           {}", s.geoms);
            }
        }
        TownCmd::Map { town, out, scale, trajectory } => {
            anyhow::ensure!(scale.is_finite() && scale > 0.0 && scale <= 20.0, "--scale must be in (0, 20], got {scale}");
            let t = Town::resolve(&town)?;
            let mut cv = t.map_canvas(scale);
            if let Some(p) = trajectory {
                let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
                let log = mjdrive::bench::episode::parse_frames_csv(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
                draw_trajectory(&mut cv, &log);
            }
            cv.img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            println!("wrote {} ({}x{})", out.display(), cv.img.width(), cv.img.height());
        }
        TownCmd::Mjcf { town, out } => {
            let t = Town::resolve(&town)?;
            let (xml, geoms) = t.to_mjcf();
            let model = mjdrive::sim::compile(&xml, &t.source)?;
            write_atomic(&out, xml.as_bytes())?;
            println!("wrote {} ({} geoms, compiled: ngeom = {})", out.display(), geoms, model.ffi().ngeom);
        }
    }
    Ok(())
}

/// The dynamic-task traffic of a town: the suite's `[traffic]` table (protocol section 5:
/// Town 1 20 cars and 50 pedestrians, Town 2 15 and 50); towns not in it get Town 1's.
fn dynamic_traffic(town: &str) -> Result<mjdrive::actors::TrafficCounts> {
    let s = mjdrive::bench::suite::Suite::resolve("corl2017")?;
    Ok(s.traffic.get(town).or_else(|| s.traffic.get("town1")).copied().unwrap_or(mjdrive::actors::TrafficCounts { vehicles: 20, pedestrians: 50 }))
}

#[allow(clippy::too_many_arguments)]
fn drive_expert(at: &WorldArgs, route: u64, traffic: &str, vehicles: Option<usize>, pedestrians: Option<usize>, seed: Option<u64>, noise: &str, record: Option<&std::path::Path>, frames_every: Option<u64>) -> Result<()> {
    use mjdrive::agents::noise::{NoiseKind, Noiser, Noisy};
    let noise = match noise {
        "none" => NoiseKind::None,
        "lateral" => NoiseKind::Lateral,
        "longitudinal" => NoiseKind::Longitudinal,
        n => anyhow::bail!("--noise: unknown noise '{n}' (none, lateral, longitudinal)"),
    };
    use mjdrive::bench::episode::{self, EpisodeSpec};
    let base = match traffic {
        "none" => mjdrive::actors::TrafficCounts::NONE,
        "dynamic" => dynamic_traffic(&Town::resolve(&at.town)?.name)?,
        t => anyhow::bail!("--traffic: unknown traffic '{t}' (none, dynamic)"),
    };
    let counts = mjdrive::actors::TrafficCounts { vehicles: vehicles.unwrap_or(base.vehicles), pedestrians: pedestrians.unwrap_or(base.pedestrians) };
    if let Some(k) = frames_every {
        anyhow::ensure!(k > 0, "--frames-every must be at least 1");
        anyhow::ensure!(record.is_some(), "--frames-every needs --record DIR");
    }
    let cams = if frames_every.is_some() { vec![mjdrive::sensors::camera::CameraMount::protocol_set()[0].clone()] } else { vec![] };
    let mut world = at.world(cams, counts)?;
    let town = world.town.clone();
    let r = mjdrive::plan::random_route(&town, route, 100.0);
    let spec = EpisodeSpec::new(r.start, r.goal, counts, seed.unwrap_or(route));
    let mut agent = Noisy::new(mjdrive::agents::expert::Expert::new(), Noiser::new(noise, spec.seed));
    let mut renderer = match frames_every {
        Some(_) => Some(mjdrive::sensors::render::Renderer::new(&world.model, world.weather.fog_end > 0.0)?),
        None => None,
    };
    if let Some(dir) = record {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut frame_err: Option<anyhow::Error> = None;
    let mut save = |f: &episode::FrameSample| -> std::ops::ControlFlow<String> {
        if let (Some(dir), Some(k), Some(imgs)) = (record, frames_every, f.images)
            && f.record.frame.is_multiple_of(k)
            && let Err(e) = mjdrive::sensors::png::save_rgb(&imgs[0], &dir.join(format!("frame_{:05}.png", f.record.frame)))
        {
            frame_err.get_or_insert(e.into());
        }
        std::ops::ControlFlow::Continue(())
    };
    let sink: Option<&mut episode::FrameSink> = if frames_every.is_some() { Some(&mut save) } else { None };
    let res = episode::run(&mut world, &mut agent, &spec, renderer.as_mut(), sink)?;
    if let Some(e) = frame_err {
        return Err(e.context("saving camera frames"));
    }
    let km = mjdrive::bench::metrics::km_driven(&res.log);
    let last = res.log.last().copied();
    println!("town {} weather {} route {route} seed {}: {:?}", town.name, at.weather, spec.seed, res.ending);
    println!("route {:.0} m, budget {:.0} s, driven {:.3} km in {:.1} s, {} frames, {} re-plans", res.route_length, res.time_budget, km, res.duration, res.frames, res.replans);
    println!("traffic placed: {} cars, {} pedestrians", res.placed.vehicles, res.placed.pedestrians);
    if let Some(l) = last {
        println!("collision impulse (kg m/s): vehicles {:.0}, pedestrians {:.0}, other {:.0}", l.collision_vehicles, l.collision_pedestrians, l.collision_other);
    }
    if let Some(dir) = record {
        write_atomic(&dir.join("frames.csv"), episode::frames_csv(&res.log).as_bytes())?;
        let summary = serde_json::json!({"town": town.name, "weather": at.weather, "route": route, "spec": spec, "result": res, "km": km});
        write_atomic(&dir.join("episode.json"), serde_json::to_string_pretty(&summary)?.as_bytes())?;
        let mut cv = town.map_canvas(2.0);
        draw_trajectory(&mut cv, &res.log);
        cv.img.save(dir.join("map.png")).with_context(|| format!("writing {}", dir.join("map.png").display()))?;
        println!("wrote {}", dir.display());
    }
    Ok(())
}

/// Noise injected into the expert's controls (`agents::noise`).
#[derive(Clone, Copy, clap::ValueEnum)]
enum NoiseArg {
    None,
    Lateral,
    Longitudinal,
}

impl From<NoiseArg> for mjdrive::agents::noise::NoiseKind {
    fn from(n: NoiseArg) -> Self {
        use mjdrive::agents::noise::NoiseKind;
        match n {
            NoiseArg::None => NoiseKind::None,
            NoiseArg::Lateral => NoiseKind::Lateral,
            NoiseArg::Longitudinal => NoiseKind::Longitudinal,
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn expert_bar(at: &WorldArgs, routes: u64, jobs: usize, json: bool, noise: mjdrive::agents::noise::NoiseKind, vehicles: Option<usize>, pedestrians: Option<usize>) -> Result<()> {
    anyhow::ensure!(routes > 0, "--routes must be at least 1");
    anyhow::ensure!(jobs > 0, "--jobs must be at least 1");
    let town = std::sync::Arc::new(Town::resolve(&at.town)?);
    let weather = mjdrive::world::Weather::by_id(at.weather)?;
    let base = dynamic_traffic(&town.name)?;
    let traffic = mjdrive::actors::TrafficCounts { vehicles: vehicles.unwrap_or(base.vehicles), pedestrians: pedestrians.unwrap_or(base.pedestrians) };
    let ids: Vec<u64> = (0..routes).collect();
    let t0 = std::time::Instant::now();
    let eps = mjdrive::bench::bar::run(town.clone(), weather, traffic, noise, &ids, jobs, &|n| eprint!("\r{n}/{routes} episodes"))?;
    eprintln!();
    let wall = t0.elapsed().as_secs_f64();
    let frames: usize = eps.iter().map(|e| e.result.frames).sum();
    if json {
        for e in &eps {
            println!("{}", serde_json::json!({"route": e.route, "ending": e.result.ending, "km": e.km, "events": e.events, "caused_collisions": e.caused_collisions, "route_length": e.result.route_length, "duration": e.result.duration, "dropped_by_collect": e.dropped}));
        }
    } else {
        println!("route  ending      length_m  time_s  budget_s  sidewalk  opposite  coll(v/p/o)  caused  collect");
        for e in &eps {
            let ending = match &e.result.ending {
                mjdrive::bench::episode::Ending::Failed { reason } => format!("failed: {reason}"),
                x => format!("{x:?}").to_lowercase(),
            };
            let ev = &e.events;
            println!(
                "{:5}  {:10}  {:8.0}  {:6.1}  {:8.0}  {:8}  {:8}  {:>11}  {:6}  {}",
                e.route,
                ending,
                e.result.route_length,
                e.result.duration,
                e.result.time_budget,
                ev.sidewalk,
                ev.opposite_lane,
                format!("{}/{}/{}", ev.collision_vehicles, ev.collision_pedestrians, ev.collision_other),
                e.caused_collisions,
                e.dropped.as_deref().map_or("kept".to_string(), |r| format!("dropped: {r}"))
            );
        }
    }
    let clean = eps.iter().filter(|e| e.clean()).count();
    let success = eps.iter().filter(|e| e.result.success()).count();
    let km: f64 = eps.iter().map(|e| e.km).sum();
    let kept = eps.iter().filter(|e| e.dropped.is_none()).count();
    println!(
        "{}: noise {}: {success}/{} reached the goal, {clean} clean ({:.1}%), {kept} kept by collect's rule ({:.1}%), {:.2} km; {} cars, {} pedestrians; {frames} frames in {wall:.1} s wall = {:.0} frames/s ({jobs} jobs) on {}",
        town.name,
        noise.name(),
        eps.len(),
        100.0 * clean as f64 / eps.len() as f64,
        100.0 * kept as f64 / eps.len() as f64,
        km,
        traffic.vehicles,
        traffic.pedestrians,
        frames as f64 / wall,
        mjdrive::perf::machine()
    );
    mjdrive::bench::bar::verdict(&eps, noise).map_err(|e| anyhow::anyhow!(e))?;
    Ok(())
}

/// The driven path in blue from green (start) to black (end), with a dot at every
/// event by the protocol's rules: sidewalk (purple), opposite lane (orange), collision
/// (red).
fn draw_trajectory(cv: &mut mjdrive::town::map::MapCanvas, log: &[mjdrive::bench::episode::FrameRecord]) {
    use image::Rgb;
    mjdrive::bench::plot::draw_episode(cv, log, Rgb([30, 90, 220]), 0.8, 2.0);
    if let (Some(a), Some(b)) = (log.first(), log.last()) {
        cv.disc(mjdrive::town::geom::v2(a.x, a.y), 2.0, Rgb([20, 160, 40]));
        cv.disc(mjdrive::town::geom::v2(b.x, b.y), 2.0, Rgb([20, 20, 20]));
    }
}

fn render(at: &WorldArgs, pose: usize, cameras: &[String], out: &std::path::Path) -> Result<()> {
    use mjdrive::sensors::{camera::CameraMount, depth, png, render::*};
    let all = CameraMount::protocol_set();
    let mounts: Vec<CameraMount> = cameras
        .iter()
        .map(|n| all.iter().find(|m| &m.name == n).cloned().ok_or_else(|| anyhow::anyhow!("--cameras: unknown camera '{n}' (center, left, right)")))
        .collect::<Result<_>>()?;
    let mut world = at.world_at(mounts.clone(), pose)?;
    // Let the car settle on its springs before taking pictures.
    for _ in 0..5 {
        world.step(mjdrive::world::Control::default())?;
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut r = Renderer::new(&world.model, world.weather.fog_end > 0.0)?;
    r.set_geom_colours(&world.lamp_colours());
    for (i, m) in mounts.iter().enumerate() {
        let n = &m.name;
        let full = r.render(&mut world.data, i, View::Full { width: 800, height: 600 }, Want::ALL, m)?;
        png::save_rgb(&full, &out.join(format!("{n}_rgb.png")))?;
        png::save_depth_mm(&full.depth, 800, 600, &out.join(format!("{n}_depth_mm.png")))?;
        png::save_depth_preview(&full.depth, 800, 600, &out.join(format!("{n}_depth_preview.png")))?;
        png::save_seg(&full.seg, 800, 600, &out.join(format!("{n}_seg.png")))?;
        let net = r.render(&mut world.data, i, View::Network, Want::ALL, m)?;
        png::save_rgb(&net, &out.join(format!("{n}_net_rgb.png")))?;
        png::save_depth_mm(&net.depth, net.width, net.height, &out.join(format!("{n}_net_depth_mm.png")))?;
        let active = depth::active_depth(&net.depth, net.width as usize, net.height as usize);
        png::save_gray(&depth::to_channel(&active), net.width, net.height, &out.join(format!("{n}_net_active_depth.png")))?;
        png::save_seg(&net.seg, net.width, net.height, &out.join(format!("{n}_net_seg.png")))?;
    }
    println!("wrote {} cameras to {}", mounts.len(), out.display());
    Ok(())
}
