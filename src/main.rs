//! `bench`: the command line over the mjdrive library. The flags are defined and
//! documented once, in `cli.rs` (`bench --help` shows them); here each command calls
//! the library module whose data it touches and prints.

use anyhow::{Context, Result};
use clap::Parser;
use mjdrive::actors::TrafficCounts;
use mjdrive::agents::noise::NoiseKind;
use mjdrive::agents::spec::{AgentOptions, AgentSpec};
use mjdrive::bench::{bar, drive, report, runner, suite};
use mjdrive::town::Town;
use std::path::{Path, PathBuf};

mod cli;
use cli::*;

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
        Cmd::Dagger { model, data, config, out, rounds, warm_start, seed, threads, device } => {
            use mjdrive::dagger::{Dagger, DaggerConfig, Event};
            let variant = mjdrive::learn::net::Variant::parse(&model).map_err(|e| anyhow::anyhow!("--model: {e}"))?;
            anyhow::ensure!(!variant.estimated, "--model {model}: bench dagger trains the sensor variants (rgb, d, ss, ef, mf, lf)");
            let mut cfg = DaggerConfig::load(&config)?;
            cfg.rounds = rounds.unwrap_or(cfg.rounds);
            let mut train = mjdrive::bench::select::load_train_config(Path::new(&cfg.train))
                .map_err(|e| anyhow::anyhow!("{} (the train config of {}): {e}", cfg.train, config.display()))?;
            train.seed = seed.unwrap_or(train.seed);
            cli::set_torch_threads(threads)?;
            note_held_out(&data);
            let run = Dagger {
                variant,
                data,
                config: cfg,
                train,
                out: out.clone(),
                device: mjdrive::agents::Device::from(device).tch(),
                warm_start,
            };
            let bar = progress_bar(1, "{bar:40} {pos}/{len} {msg}, ETA {eta}");
            let rows = run.run(&|e| match e {
                Event::Phase(what, len) => {
                    bar.reset();
                    bar.set_length(len);
                    bar.set_message(what.clone());
                    bar.suspend(|| println!("{what}"));
                }
                Event::Iteration(r) => {
                    bar.set_position(r.iter);
                    bar.set_message(format!("iterations, loss {:.4}, {:.0} samples/s", r.loss, r.samples_per_s));
                }
                Event::Frames(n) => {
                    bar.set_position(n as u64);
                    bar.set_message("frames driven and labelled");
                }
                Event::Validating(set, done, total) => bar.set_message(format!("iterations; validation: {set} {done}/{total}")),
                Event::Done(line) => bar.suspend(|| println!("{line}")),
            })?;
            bar.finish_and_clear();
            let last = rows.last().expect("round 0 is trained before run returns");
            println!(
                "{}: round {} done, iteration {}, V_P {}, {:.2} h of compute; dagger.csv, dagger.png; {}",
                out.display(),
                last.round,
                last.iteration,
                last.vp.map_or("not driven".into(), |v| format!("{v:.1}")),
                last.compute_h,
                mjdrive::provenance::machine()
            );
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
            println!(
                "{:<10} {:>7} {:>10} {:>10} {:>10} {:>11} {:>10}",
                "branch", "frames", "steer MAE", "thr. MAE", "brake MAE", "brake exp.", "brake net"
            );
            println!("{:<10} {:>7} {:>10.4} {:>10.4} {:>10.4}", "all", e.frames, e.mae.steer, e.mae.throttle, e.mae.brake);
            for b in &e.per_branch {
                println!(
                    "{:<10} {:>7} {:>10.4} {:>10.4} {:>10.4} {:>10.0}% {:>9.0}%{}",
                    b.branch,
                    b.frames,
                    b.mae.steer,
                    b.mae.throttle,
                    b.mae.brake,
                    100.0 * b.label_braking_share,
                    100.0 * b.braking_share,
                    if b.label_braking_share > 0.05 && b.braking_share == 0.0 {
                        " (DEAD BRAKE: never brakes where the expert does)"
                    } else {
                        ""
                    }
                );
            }
            println!("(brake exp. and net: the share of the branch's moving frames that brake)");
            println!(
                "where the expert brakes while moving, the head before the post-processing (brake, throttle, brake past the deadband):"
            );
            for b in e.per_branch.iter().filter(|b| b.label_braking_share > 0.0) {
                println!(
                    "{:<10} raw brake {:>7.3}  raw throttle {:>7.3}  past the deadband {:>4.0}%",
                    b.branch,
                    b.raw_brake_when_expert_brakes,
                    b.raw_throttle_when_expert_brakes,
                    100.0 * b.raw_brake_past_deadband_share
                );
            }
            println!(
                "per speed band (m/s); throttle and braking over the frames where the expert does not wait, then the network's braking where it \
                    waits:"
            );
            println!(
                "{:<8} {:>7} {:>7} {:>10} {:>10} {:>10} {:>10} {:>12}",
                "band", "frames", "waiting", "thr. exp.", "thr. net", "brake exp.", "brake net", "waiting net"
            );
            let band_row = |b: &mjdrive::learn::offline::BandEval| {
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
                )
            };
            e.per_speed.iter().for_each(band_row);
            if let (Some(n), Some(m)) = (e.bend_frames, e.bend_mae) {
                println!(
                    "bend frames (follow lane, a corner within {} m or on it): {n}; steer MAE {:.4}, throttle MAE {:.4}, brake MAE {:.4}; per speed \
                        band:",
                    mjdrive::plan::BEND_ZONE,
                    m.steer,
                    m.throttle,
                    m.brake
                );
                e.bend_per_speed.iter().filter(|b| b.frames > 0).for_each(band_row);
                if let Some(line) = steer_response_line(&e.bend_steer_response) {
                    println!("bend steer |mean| with the speed input set to: {line}");
                }
                println!(
                    "bend frames by distance to the corner (m): frames, speed, expert brakes % (mean brake), network brakes % (raw brake):"
                );
                for b in e.bend_per_distance.iter().filter(|b| b.frames > 0) {
                    println!(
                        "  {:>5}: {:>5} {:>5.2} m/s  {:>5.1}% ({:.3})  {:>5.1}% ({:.3})",
                        b.band,
                        b.frames,
                        b.speed_mean,
                        100.0 * b.label_braking_share,
                        b.label_brake_mean,
                        100.0 * b.braking_share,
                        b.raw_brake_mean
                    );
                }
            }
            if let Some(line) = steer_response_line(&e.turn_steer_response) {
                println!("turn steer |mean| on {} moving turn frames with the speed input set to: {line}", e.turn_frames);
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
        Cmd::Keep { model, checkpoint, out } => {
            anyhow::ensure!(
                !out.join("best.ot").exists() && !out.join("last.ot").exists(),
                "--out {}: holds a model already; keep into a new folder",
                out.display()
            );
            // Loading checks the weights against model.json before anything is written.
            let t = mjdrive::agents::cil::Trained::at(&model, checkpoint.as_deref())?;
            let source = t.weights_hash().to_string();
            let size = mjdrive::learn::model::keep_half(&model, &t.weights, &out, &source)?;
            let kept = mjdrive::agents::cil::Trained::open(&out)?;
            println!(
                "wrote {} ({:.1} MB, half precision of {} with FNV-1a {source}, variant '{}'): drive it with --agent cil:{}",
                out.display(),
                size as f64 / 1e6,
                t.weights.display(),
                kept.variant().name,
                out.display()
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
        Cmd::Run {
            condition,
            suite,
            agent,
            learned,
            weathers,
            no_shadows,
            repeats,
            jobs,
            lockstep,
            out,
            tasks,
            episodes_limit,
            shard,
            check,
        } => {
            let spec = learned.agent(&agent)?;
            bench_run(
                &condition,
                &suite,
                &spec,
                learned.options()?,
                weathers,
                !no_shadows,
                repeats,
                (jobs, lockstep),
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
    (jobs, lockstep): (Option<usize>, usize),
    out: Option<PathBuf>,
    tasks: Option<Vec<String>>,
    episodes_limit: Option<usize>,
    shard: Option<String>,
    check: Option<PathBuf>,
) -> Result<()> {
    let s = suite::Suite::resolve(suite_name)?;
    let mut cfg =
        runner::RunConfig::new(&s, suite_name, condition, tasks.as_deref(), repeats, &agent.to_string(), episodes_limit, shard.as_deref())?
            .with_batch(lockstep)?;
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
        "\n{} episodes ({} run now) in {wall:.1} s wall with {jobs} jobs, lockstep {}: {} simulated frames, {:.0} frames/s, on {}; wrote {}",
        run.records.len(),
        run.records.len() - run.before,
        res.config.batch,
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
    let cfg = CollectConfig { town: t.source.clone(), weathers, hours, seed, traffic, agent: agent.to_string(), shadows, learner: None };
    let bar = progress_bar((hours * 36_000.0).ceil() as u64, "{bar:40} {pos}/{len} frames, ETA {eta}");
    let t0 = std::time::Instant::now();
    let entries = collect(&cfg, out, jobs, &|done, _| bar.set_position(done as u64))?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let kept: Vec<_> = entries.iter().filter(|e| e.is_kept()).collect();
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

/// A per-command count of `dataset stats` as "2: n, 3: n, ...".
fn per_command(counts: &std::collections::BTreeMap<String, usize>) -> String {
    counts.iter().map(|(k, v)| format!("{k}: {v}")).collect::<Vec<_>>().join(", ")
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
                let band_line = |b: &mjdrive::dataset::SpeedBand| {
                    println!(
                        "  {:>7}: {:>7} frames, {:>6} waiting; throttle {:.3} (on in {:.0}%), brake {:.3}, braking {:.0}%",
                        b.band,
                        b.frames,
                        b.waiting,
                        b.kept_throttle_mean,
                        100.0 * b.kept_throttle_share,
                        b.kept_brake_mean,
                        100.0 * b.kept_braking_share
                    )
                };
                s.frames_per_speed.iter().for_each(band_line);
                println!("the same over the turn frames (commands 3 and 4):");
                s.turn_frames_per_speed.iter().for_each(band_line);
                println!(
                    "pull-away frames (standing still, the expert on the throttle): {}; per command: {}",
                    s.pull_away,
                    per_command(&s.pull_away_per_command)
                );
                println!(
                    "setting-off frames (below {} m/s, on the throttle) per command: {}",
                    mjdrive::dataset::SETTING_OFF_SPEED,
                    per_command(&s.setting_off_per_command)
                );
                if let (Some(n), Some(share)) = (s.bend_frames, s.bend_share_of_follow) {
                    println!(
                        "bend frames (follow lane, a corner within {} m or on it): {n}, {:.1}% of follow-lane frames; by speed band:",
                        mjdrive::plan::BEND_ZONE,
                        100.0 * share
                    );
                    s.bend_frames_per_speed.iter().filter(|b| b.frames > 0).for_each(band_line);
                }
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

/// `cil-eval`'s steer response at each speed input, then the expert's mean |steer|;
/// `None` when nothing was measured.
fn steer_response_line(r: &[mjdrive::learn::offline::SteerResponse]) -> Option<String> {
    let first = r.first()?;
    let at: Vec<String> = r.iter().map(|b| format!("{} m/s {:.3} (ratio {:.2})", b.speed, b.abs_steer, b.steer_ratio)).collect();
    Some(format!("{}; the expert's {:.3}", at.join(", "), first.label_abs_steer))
}
