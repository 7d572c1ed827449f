//! The paper's whole experiment as one resumable pipeline (`bench experiment`): collect
//! the training set, train the depth estimator, train every CIL variant (each selected
//! by V_P while it trains), run the benchmark, and write the report.
//!
//! The pipeline is a fixed list of stages computed from the config alone. Each stage
//! owns one folder under the experiment folder and has a key (everything its output
//! depends on, with the hashes of the stages it reads) and a hash of that key. A stage
//! that finishes writes `stage.json` with its hash; a later command skips it when the
//! hash still matches, and refuses (naming the differing fields) when it does not, so a
//! changed config never silently mixes outputs. A stage killed half-way has no
//! `stage.json` and is resumed by the same command, through the resume of the command
//! it wraps (`bench collect`, `bench train-depth`, `bench train`, `bench run`), which
//! in turn refuse a folder made with other settings. Stages run in an order that puts
//! each model's headline benchmark right after its training, so a partial experiment
//! already answers the headline question for the models it has.

pub mod plan;
pub mod report;

use crate::agents::spec::{AgentOptions, AgentSpec};
use crate::bench::runner::{self};
use crate::bench::suite::Suite;
use crate::learn::depth::{DepthModel, DepthSource};
use crate::learn::net::Variant;
use crate::learn::train::{self};
use crate::store::write_atomic;
pub use plan::*;
use std::path::{Path, PathBuf};

/// Brings back from the report folder the stages an earlier machine finished, when
/// this experiment folder lacks them (a fresh checkout keeps the committed report but
/// not the git-ignored experiment folder): a stage is restored when the report holds
/// its `stage.json` with the same hash and what later stages need of it. A benchmark
/// run always (its records are kept); the depth estimator always (its weights are
/// kept); a trained model when its half-precision checkpoint is kept or every
/// benchmark that drives it is restored; the data when no stage that reads it is left.
/// Everything else runs again; collection is deterministic, so the data come back
/// bitwise the same. A benchmark stage the report holds only part of (`partial_dir`)
/// comes back with those episodes, to be finished. Returns the names of the restored
/// stages, a part-restored one with how much of it.
pub fn restore(cfg: &ExperimentConfig, plan: &Plan) -> Result<Vec<String>, ExperimentError> {
    let archived = |s: &Stage| -> bool {
        std::fs::read_to_string(cfg.report.dir.join(&s.rel).join("stage.json"))
            .ok()
            .and_then(|t| serde_json::from_str::<StageRecord>(&t).ok())
            .is_some_and(|r| r.hash == s.hash)
    };
    let mut restored = vec![];
    let mut bring = |s: &Stage, extra: &[(PathBuf, &str)]| -> Result<(), ExperimentError> {
        let a = cfg.report.dir.join(&s.rel);
        std::fs::create_dir_all(&s.dir).map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.display())))?;
        for f in archived_files(&s.work) {
            if a.join(f).exists() {
                report::copy_into(&a.join(f), &s.dir.join(f))?;
            }
        }
        for (src, name) in extra {
            report::copy_into(src, &s.dir.join(name))?;
        }
        // stage.json last: a stage is done only with everything in place.
        report::copy_into(&a.join("stage.json"), &s.dir.join("stage.json"))?;
        restored.push(s.name.clone());
        Ok(())
    };
    let local = |s: &Stage| s.dir.join("stage.json").exists();
    let mut carried = vec![];
    let mut done: Vec<String> = plan.stages.iter().filter(|s| local(s)).map(|s| s.name.clone()).collect();
    for s in plan.stages.iter().filter(|s| matches!(s.work, Work::Bench { .. } | Work::Depth)) {
        if !local(s) && archived(s) {
            bring(s, &[])?;
            done.push(s.name.clone());
        } else if !local(s)
            && matches!(s.work, Work::Bench { .. })
            && !s.dir.join("episodes.jsonl").exists()
            && let Some(n) = carry_partial(cfg, s)?
        {
            carried.push(format!("{} ({n} finished episodes of a machine cut off mid-stage)", s.name));
        }
    }
    for s in &plan.stages {
        let Work::Train { model, run } = &s.work else { continue };
        if local(s) || !archived(s) {
            continue;
        }
        let kept = cfg.report.dir.join("models").join(model).join("best.ot");
        let drivers_done =
            plan.stages.iter().filter(|b| matches!(&b.work, Work::Bench { model: m, .. } if m == model)).all(|b| done.contains(&b.name));
        // The kept checkpoint is the benchmarked run's; with several runs only that one
        // comes back with weights.
        let is_best = best_run(&cfg.report.dir, model, cfg.train.runs).0 == *run;
        if kept.exists() && is_best {
            bring(s, &[(kept, "best.ot")])?;
        } else if drivers_done {
            bring(s, &[])?;
        } else {
            continue;
        }
        done.push(s.name.clone());
    }
    let data = &plan.stages[0];
    let readers_done = plan.stages.iter().filter(|s| matches!(s.work, Work::Depth | Work::Train { .. })).all(|s| done.contains(&s.name));
    if !local(data) && archived(data) && readers_done {
        bring(data, &[])?;
    }
    restored.extend(carried);
    Ok(restored)
}

/// Brings a benchmark stage's finished episodes archived from a machine that was cut
/// off while it ran (`partial_dir`) into its folder, for the runner to resume from:
/// the episodes are seeded one by one, so the rest run as they would have there.
/// Returns how many, or None when the report holds none of this stage's hash.
fn carry_partial(cfg: &ExperimentConfig, s: &Stage) -> Result<Option<usize>, ExperimentError> {
    let a = partial_dir(cfg, s);
    let p = a.join(CARRIED);
    let Ok(text) = std::fs::read_to_string(&p) else { return Ok(None) };
    let c: Carried = serde_json::from_str(&text).map_err(|e| stage_err(&s.name, format!("{}: {e}", p.display())))?;
    if c.hash != s.hash {
        return Ok(None);
    }
    let recs = runner::read_records(&a.join("episodes.jsonl")).map_err(|e| stage_err(&s.name, e))?;
    if recs.len() != c.episodes() {
        return Err(stage_err(
            &s.name,
            format!("{} has {} episodes, {} says {}", a.join("episodes.jsonl").display(), recs.len(), p.display(), c.episodes()),
        ));
    }
    std::fs::create_dir_all(&s.dir).map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.display())))?;
    report::copy_into(&a.join("run.json"), &s.dir.join("run.json"))?;
    report::copy_into(&p, &s.dir.join(CARRIED))?;
    write_atomic(&s.dir.join("stage.wall"), format!("{}", c.wall_s).as_bytes())?;
    // Their frame logs stayed on the machine that was cut off: the runner keeps them.
    let keys: String = recs.iter().map(|r| r.id.key() + "\n").collect();
    write_atomic(&s.dir.join(runner::FRAMES_ABSENT), keys.as_bytes()).map_err(|e| stage_err(&s.name, e))?;
    // The episodes last: a folder with them is one the runner resumes.
    report::copy_into(&a.join("episodes.jsonl"), &s.dir.join("episodes.jsonl"))?;
    Ok(Some(recs.len()))
}

/// What a running pipeline tells its caller.
pub trait Observer: Sync {
    /// Stage `k` of the `n` that will run in this command starts.
    fn stage(&self, k: usize, n: usize, s: &Stage);
    /// Progress within the stage.
    fn progress(&self, done: u64, total: u64, msg: &str);
    /// A line worth keeping in the log.
    fn line(&self, msg: &str);
}

/// Runs the stages of `plan` that are not done (within `limit`), then rewrites the
/// report. Returns the names of the stages this call finished.
pub fn run(
    cfg: &ExperimentConfig,
    config_path: &Path,
    out: &Path,
    plan: &Plan,
    limit: &RunLimit,
    obs: &dyn Observer,
) -> Result<Vec<String>, ExperimentError> {
    std::fs::create_dir_all(out).map_err(|e| ExperimentError::Config(format!("{}: {e}", out.display())))?;
    for name in restore(cfg, plan)? {
        obs.line(&format!("{name}: restored from {}", cfg.report.dir.display()));
    }
    let mut todo = vec![];
    for s in &plan.stages {
        if limit.only.as_ref().is_some_and(|p| !s.name.starts_with(p.as_str())) {
            continue;
        }
        if !matches!(state(s)?, State::Done(_)) {
            todo.push(s);
        }
    }
    if let Some(k) = limit.stages {
        todo.truncate(k);
    }
    let mut finished = vec![];
    let mut failure = None;
    for (k, s) in todo.iter().enumerate() {
        if let Some(n) = needs(plan, s).into_iter().find(|n| !matches!(state(n), Ok(State::Done(_)))) {
            failure = Some(stage_err(&s.name, format!("needs stage {} first, which is not done", n.name)));
            break;
        }
        obs.stage(k, todo.len(), s);
        let base = spent(s);
        let t0 = std::time::Instant::now();
        let r = with_wall_heartbeat(s, base, t0, || run_stage(cfg, out, plan, s, obs));
        let wall = base + t0.elapsed().as_secs_f64();
        match r {
            Ok(()) => {
                let rec = StageRecord {
                    stage: s.name.clone(),
                    hash: s.hash.clone(),
                    key: s.key.clone(),
                    wall_s: wall,
                    finished_unix_s: now(),
                    git_revision: crate::provenance::GIT_REVISION.into(),
                    machine: crate::provenance::machine(),
                };
                write_atomic(&s.dir.join("stage.json"), serde_json::to_string_pretty(&rec).unwrap_or_default().as_bytes())?;
                let _ = std::fs::remove_file(s.dir.join("stage.wall"));
                let _ = std::fs::remove_file(s.dir.join("stage.by"));
                obs.line(&format!("{}: done in {:.1} min", s.name, wall / 60.0));
                finished.push(s.name.clone());
            }
            Err(e) => {
                if s.dir.exists() {
                    write_atomic(&s.dir.join("stage.wall"), format!("{wall}").as_bytes())?;
                }
                failure = Some(e);
                break;
            }
        }
    }
    // The report shows what there is, also after a failed stage.
    let rep = report::write(cfg, config_path, out, plan);
    if let Some(e) = failure {
        return Err(e);
    }
    rep?;
    Ok(finished)
}

/// How often a running stage records its wall time so far.
const WALL_HEARTBEAT: std::time::Duration = std::time::Duration::from_secs(5);

/// Runs `f` while a thread rewrites the stage's `stage.wall` (`base` plus the time since
/// `t0`) every `WALL_HEARTBEAT`: a kill (a session's end, a reboot) never reaches the
/// error path that writes it, and without this the killed command's hours would vanish
/// from the stage's wall time and from the report's cost figures.
fn with_wall_heartbeat<T>(s: &Stage, base: f64, t0: std::time::Instant, f: impl FnOnce() -> T) -> T {
    let (done, wait) = std::sync::mpsc::channel::<()>();
    std::thread::scope(|scope| {
        scope.spawn(move || {
            let mut by_written = false;
            while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = wait.recv_timeout(WALL_HEARTBEAT) {
                // The stage makes its folder itself; before that there is nothing to lose.
                if s.dir.exists() {
                    let _ = write_atomic(&s.dir.join("stage.wall"), format!("{}", base + t0.elapsed().as_secs_f64()).as_bytes());
                    if !by_written {
                        by_written =
                            write_atomic(&s.dir.join("stage.by"), serde_json::to_string(&RunningBy::this()).unwrap_or_default().as_bytes())
                                .is_ok();
                    }
                }
            }
        });
        let r = f();
        drop(done);
        r
    })
}

fn run_stage(cfg: &ExperimentConfig, out: &Path, plan: &Plan, s: &Stage, obs: &dyn Observer) -> Result<(), ExperimentError> {
    let e = |x: &dyn std::fmt::Display| stage_err(&s.name, x);
    match &s.work {
        Work::Collect => {
            let town = crate::town::Town::resolve(&cfg.data.town).map_err(|x| e(&x))?;
            let cc = collect_config(cfg, &town.source);
            let entries =
                crate::collect::collect(&cc, &s.dir, cfg.data.jobs, &|done, total| obs.progress(done as u64, total as u64, "frames kept"))
                    .map_err(|x| e(&x))?;
            let st = crate::dataset::stats(&s.dir).map_err(|x| e(&x))?;
            write_atomic(&s.dir.join("stats.json"), serde_json::to_string_pretty(&st).unwrap_or_default().as_bytes())?;
            obs.line(&format!("collect: {} episodes, {} frames = {:.3} h", entries.len(), st.frames, st.frames as f64 / 36_000.0));
        }
        Work::Depth => {
            let dc = plan.depth.as_ref().ok_or_else(|| e(&"no [depth] table"))?;
            crate::learn::depth::train_depth(plan.data_dir(), dc, &s.dir, tch::Device::Cpu, &mut |r| {
                obs.progress(r.iter, dc.iters, &format!("L1 log-depth {:.4}", r.loss))
            })
            .map_err(|x| e(&x))?;
            let (_, held_out) = crate::dataset::split(plan.data_dir()).map_err(|x| e(&x))?;
            if held_out.is_empty() {
                obs.line("depth: no held-out episodes (every tenth) to score the estimator on");
                return Ok(());
            }
            let m = DepthModel::load(&DepthSource::Folder(s.dir.clone())).map_err(|x| e(&x))?;
            let ev = crate::learn::depth::evaluate(&m, &[plan.data_dir().to_path_buf()], false, &mut |d, t| {
                obs.progress(d as u64, t as u64, "held-out files")
            })
            .map_err(|x| e(&x))?;
            write_atomic(&s.dir.join("depth-eval.json"), serde_json::to_string_pretty(&ev).unwrap_or_default().as_bytes())?;
            obs.line(&format!("depth: held-out abs-rel {:.3}", ev.overall.abs_rel));
        }
        Work::Train { model, run } => {
            let v = Variant::parse(model).map_err(|x| e(&x))?;
            let tc = &plan.train.iter().find(|(m, r, _)| m == model && r == run).ok_or_else(|| e(&"not in the plan"))?.2;
            let depth = if v.estimated {
                let d = plan.depth_dir().ok_or_else(|| e(&"needs the depth stage"))?;
                Some(DepthModel::load(&DepthSource::Folder(d.to_path_buf())).map_err(|x| e(&x))?)
            } else {
                None
            };
            if let Some(t) = cfg.train.threads {
                tch::set_num_threads(t as i32);
            }
            let iters = tc.iters;
            let mut drive = |iter: u64, weights: &Path| -> Result<train::DrivingScore, String> {
                let dv = tc.driving.as_ref().ok_or("no driving validation")?;
                let show = |set: &str, done: usize, total: usize| {
                    obs.progress(done as u64, total as u64, &format!("iteration {iter}: driving {set}"))
                };
                let score = crate::bench::select::drive_checkpoint(&s.dir, weights, iter, dv, &AgentOptions::default(), &show)
                    .map_err(|x| x.to_string())?;
                obs.line(&format!("{}: iteration {iter}: {}", s.name, crate::bench::select::score_line(&score)));
                Ok(score)
            };
            let validate: Option<train::Validate> = if tc.driving.is_some() { Some(&mut drive) } else { None };
            train::train(
                &v,
                plan.data_dir(),
                tc,
                &s.dir,
                tch::Device::Cpu,
                depth.as_ref(),
                &mut |r| obs.progress(r.iter, iters, &format!("loss {:.4}, {:.0} samples/s", r.loss, r.samples_per_s)),
                validate,
            )
            .map_err(|x| e(&x))?;
        }
        Work::Bench { model, avoid_stopping, .. } => {
            let suite = Suite::resolve(&cfg.suite).map_err(|x| e(&x))?;
            let spec = if model == EXPERT {
                AgentSpec::Expert
            } else {
                let (r, _) = best_run(out, model, cfg.train.runs);
                AgentSpec::Cil { dir: out.join("train").join(model).join(format!("run{r}")), depth: None, avoid_stopping: *avoid_stopping }
            };
            let rc = run_config(cfg, &suite, &s.work, &spec.to_string()).map_err(|x| e(&x))?;
            let jobs = if cfg.jobs == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { cfg.jobs };
            let r = runner::run_folder(&suite, &rc, &s.dir, jobs, &AgentOptions::default(), &|done, total, ok| {
                obs.progress(done as u64, total as u64, &format!("episodes, {ok} succeeded"))
            })
            .map_err(|x| e(&x))?;
            let line: Vec<String> = r.results.results.iter().map(|t| format!("{} {:.0}%", t.task.name(), t.success_rate)).collect();
            obs.line(&format!("{}: {}", s.name, line.join(", ")));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_cpu() -> ExperimentConfig {
        let root = crate::store::repo_root();
        let mut c = ExperimentConfig::load(&root.join("configs/experiments/paper-cpu.toml")).unwrap();
        c.train.config = root.join(&c.train.config);
        c.depth.as_mut().unwrap().config = root.join(&c.depth.as_ref().unwrap().config);
        c
    }

    #[test]
    fn the_paper_cpu_plan_benchmarks_each_model_right_after_its_training() {
        let p = Plan::new(&paper_cpu(), Path::new("x")).unwrap();
        let names: Vec<&str> = p.stages.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names.len(), 32);
        assert_eq!(
            names[..5],
            ["collect", "bench/expert/new-town-weather/r0", "train/ef/run0", "bench/ef/new-town-weather/r0", "train/rgb/run0"]
        );
        let depth = names.iter().position(|n| *n == "depth").unwrap();
        assert_eq!(names[depth + 1], "train/est-d/run0");
        // The headline's repeats come before the ablation outside the protocol, so a run
        // cut short loses the ablation first.
        assert_eq!(
            names[names.len() - 6..names.len() - 3],
            ["bench/ef/new-town-weather/r1", "bench/rgb/new-town-weather/r1", "bench/d/new-town-weather/r1"]
        );
        // Every stage's folder and hash are its own.
        let mut hashes: Vec<&str> = p.stages.iter().map(|s| s.hash.as_str()).collect();
        hashes.sort();
        hashes.dedup();
        assert_eq!(hashes.len(), 32);
        // No key holds where the repository is: a checkout elsewhere (CI's clean clone)
        // must compute the same hashes to continue from the committed report.
        let root = crate::store::repo_root().canonicalize().unwrap();
        assert!(p.stages.iter().all(|s| !s.key.to_string().contains(root.to_str().unwrap())), "a stage key names {}", root.display());
        assert_eq!(p.stages[0].key["collect"]["town"], "towns/town1.toml");
        // The restart-rule ablation has stages of its own; the plain runs keep the hashes
        // of the runs already done (results/paper-cpu/stages.csv), which adding it to the
        // config must not make stale.
        // It runs repeat 1's episodes (`first_repeat`), paired with the protocol's r1.
        let at = names.iter().position(|n| *n == "bench/ef+avoid-stopping/new-town-weather/r1").unwrap();
        assert_eq!(
            names[at..],
            [
                "bench/ef+avoid-stopping/new-town-weather/r1",
                "bench/rgb+avoid-stopping/new-town-weather/r1",
                "bench/d+avoid-stopping/new-town-weather/r1"
            ]
        );
        assert_eq!(p.stages[at].rel, Path::new("bench/ef+avoid-stopping/new-town-weather/r1"));
        assert_eq!(p.stages[at].key["repeat"], 1);
        assert_eq!(p.stages[at].key["avoid_stopping"], serde_json::json!(true));
        let plain = p.stage("bench/ef/new-town-weather/r0").unwrap();
        assert!(plain.key.get("avoid_stopping").is_none());
        assert_eq!((plain.hash.as_str(), p.stage("train/ef/run0").unwrap().hash.as_str()), ("01b8a49f481a1f1b", "4b60d86fd66e6ff0"));
        // Moving a block in the config reorders its stages without making them stale.
        assert_eq!(p.stage("bench/ef/new-town-weather/r1").unwrap().hash, "4ee2926dd1c75868");
        // The ablation's key is the protocol's r1's, the rule added: the same episodes.
        let mut abl = p.stage("bench/ef+avoid-stopping/new-town-weather/r1").unwrap().key.clone();
        assert_eq!(abl.as_object_mut().unwrap().remove("avoid_stopping"), Some(serde_json::json!(true)));
        assert_eq!(abl, p.stage("bench/ef/new-town-weather/r1").unwrap().key);
        // ef's training-condition run is a stage per task, each with the task in its key
        // and folder; rgb's and d's, run whole before stages could be split, keep their
        // hashes.
        assert_eq!(
            (p.stage("bench/rgb/training/r0").unwrap().hash.as_str(), p.stage("bench/d/training/r0").unwrap().hash.as_str()),
            ("bb91e089cad75b03", "2c6aae8d3f6d2749")
        );
        assert!(p.stage("bench/d/training/r0").unwrap().key.get("tasks").is_none());
        let at = names.iter().position(|n| *n == "bench/ef/training/r0/straight").unwrap();
        assert_eq!(
            names[at..at + 4],
            [
                "bench/ef/training/r0/straight",
                "bench/ef/training/r0/one-turn",
                "bench/ef/training/r0/navigation",
                "bench/ef/training/r0/navigation-dynamic"
            ]
        );
        assert_eq!(names[at - 1], "bench/d/training/r0");
        let piece = p.stage("bench/ef/training/r0/navigation").unwrap();
        assert_eq!(
            (&piece.rel, &piece.key["tasks"]),
            (&Path::new("bench/ef/training/r0/navigation").to_path_buf(), &serde_json::json!(["navigation"]))
        );
        assert!(matches!(&piece.work, Work::Bench { tasks: Some(t), repeat: 0, .. } if t == &["navigation"]));
    }

    #[test]
    fn a_per_model_learning_rate_changes_that_models_training_stages_only() {
        let base = Plan::new(&paper_cpu(), Path::new("x")).unwrap();
        let mut c = paper_cpu();
        c.train.lr.insert("mf".into(), 2e-4);
        c.validate().unwrap();
        let p = Plan::new(&c, Path::new("x")).unwrap();
        let lr = |p: &Plan, m: &str| p.train.iter().find(|t| t.0 == m).unwrap().2.lr;
        assert_eq!((lr(&p, "mf"), lr(&p, "ef")), (2e-4, lr(&base, "ef")));
        for (a, b) in base.stages.iter().zip(&p.stages) {
            assert_eq!(a.name, b.name);
            // The MF run's key changes, and with it the benchmarks that drive it.
            assert_eq!(a.hash == b.hash, !a.name.contains("/mf/"), "{}", a.name);
        }
        c.train.lr.insert("zz".into(), 1e-3);
        assert!(c.validate().unwrap_err().contains("train.lr: 'zz' is not trained"));
        c.train.lr.remove("zz");
        c.train.lr.insert("mf".into(), 0.0);
        assert!(c.validate().unwrap_err().contains("train.lr.mf"));
    }

    #[test]
    fn a_stage_per_task_is_refused_for_the_headline_and_beside_a_whole_run_of_the_same_repeat() {
        let mut c = paper_cpu();
        c.benchmark[0].stage_per_task = true;
        let e = c.validate().unwrap_err();
        assert!(e.starts_with("benchmark[0].stage_per_task") && e.contains("trajectory"), "{e}");
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["rgb".into()],
            repeats: 2,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: true,
        });
        let e = c.validate().unwrap_err();
        assert!(
            e.contains(&format!(
                "benchmark[{}]: 'rgb' on training repeat 0 is already planned by benchmark[1] with other stage_per_task",
                c.benchmark.len() - 1
            )),
            "{e}"
        );
        assert!(paper_cpu().validate().is_ok());
    }

    #[test]
    fn a_second_block_for_the_same_run_with_other_tasks_or_limit_is_refused_not_dropped() {
        // It used to be dropped without a word: the stage of the first block won.
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "new-town-weather".into(),
            models: vec!["ef".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: Some(vec!["straight".into()]),
            episodes_limit: Some(3),
            avoid_stopping: false,
            stage_per_task: false,
        });
        let e = c.validate().unwrap_err();
        assert!(
            e.contains(&format!(
                "benchmark[{}]: 'ef' on new-town-weather repeat 0 is already planned by benchmark[0] with other tasks and episodes_limit",
                c.benchmark.len() - 1
            )),
            "{e}"
        );
        // The same run planned twice alike is one stage (paper-cpu's repeats = 2 block
        // repeats the headline's r0).
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "new-town-weather".into(),
            models: vec!["ef".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: false,
        });
        assert!(c.validate().is_ok());
    }

    #[test]
    fn a_later_first_repeat_is_refused_for_the_headline_only() {
        let mut c = paper_cpu();
        c.benchmark[0].first_repeat = 1;
        let e = c.validate().unwrap_err();
        assert!(e.starts_with("benchmark[0].first_repeat"), "{e}");
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["rgb".into()],
            repeats: 2,
            first_repeat: 3,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
            stage_per_task: false,
        });
        let p = Plan::new(&c, Path::new("x")).unwrap();
        assert!(p.stage("bench/rgb/training/r2").is_none());
        assert_eq!(
            (
                p.stage("bench/rgb/training/r3").unwrap().key["repeat"].clone(),
                p.stage("bench/rgb/training/r4").unwrap().key["repeat"].clone()
            ),
            (serde_json::json!(3), serde_json::json!(4))
        );
    }

    #[test]
    fn the_restart_rule_is_refused_for_the_expert() {
        let mut c = paper_cpu();
        c.benchmark.push(BenchPlan {
            condition: "training".into(),
            models: vec!["expert".into()],
            repeats: 1,
            first_repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: true,
            stage_per_task: false,
        });
        let e = c.validate().unwrap_err();
        assert!(e.contains(&format!("benchmark[{}].avoid_stopping", c.benchmark.len() - 1)) && e.contains("no speed branch"), "{e}");
    }

    #[test]
    fn lockstep_keys_the_learned_benchmark_stages_only_and_absent_keeps_the_old_hashes() {
        let c = paper_cpu();
        assert_eq!(c.lockstep, 1, "a config without the field drives one episode at a time");
        let before = Plan::new(&c, Path::new("x")).unwrap();
        let mut k = c.clone();
        k.lockstep = 8;
        let after = Plan::new(&k, Path::new("x")).unwrap();
        let hash = |p: &Plan, n: &str| p.stage(n).unwrap().hash.clone();
        assert_eq!(hash(&before, "bench/expert/new-town-weather/r0"), hash(&after, "bench/expert/new-town-weather/r0"));
        assert_eq!(hash(&before, "train/ef/run0"), hash(&after, "train/ef/run0"));
        assert_ne!(hash(&before, "bench/ef/new-town-weather/r0"), hash(&after, "bench/ef/new-town-weather/r0"));
        let w = &after.stage("bench/ef/new-town-weather/r0").unwrap().work;
        let suite = crate::bench::suite::Suite::resolve(&k.suite).unwrap();
        assert_eq!(plan::run_config(&k, &suite, w, "cil:x").unwrap().batch, 8);
        k.lockstep = 0;
        assert_eq!(k.validate().unwrap_err(), "lockstep must be at least 1");
    }

    #[test]
    fn training_runs_are_seeded_apart_and_the_benchmark_drives_the_best_v_p() {
        let mut c = paper_cpu();
        c.train.runs = 2;
        let p = Plan::new(&c, Path::new("x")).unwrap();
        let seed = |n: &str| p.stage(n).unwrap().key["config"]["seed"].as_u64().unwrap();
        assert_eq!((seed("train/ef/run0"), seed("train/ef/run1")), (0, 1));
        let trained = &p.stage("bench/ef/new-town-weather/r0").unwrap().key["trained"];
        assert_eq!(trained.as_array().unwrap().len(), 2);
        // The expert's benchmark does not depend on any training.
        assert_eq!(p.stage("bench/expert/new-town-weather/r0").unwrap().key["trained"], serde_json::json!([]));

        let out = std::env::temp_dir().join(format!("mjdrive-best-run-{}", std::process::id()));
        let best = |run: u32, vp: f64| {
            let d = out.join("train/ef").join(format!("run{run}"));
            std::fs::create_dir_all(&d).unwrap();
            std::fs::write(
                d.join("best.json"),
                serde_json::to_string(&train::Best { iteration: 400, vp, checkpoint: "checkpoints/iter_400.ot".into() }).unwrap(),
            )
            .unwrap();
        };
        assert_eq!(best_run(&out, "ef", 2), (0, None), "no validation yet: run 0");
        best(0, 40.0);
        best(1, 55.0);
        assert_eq!(best_run(&out, "ef", 2), (1, Some(55.0)));
        best(1, 40.0);
        assert_eq!(best_run(&out, "ef", 2), (0, Some(40.0)), "the earliest of equals");
        let _ = std::fs::remove_dir_all(&out);
    }
}
