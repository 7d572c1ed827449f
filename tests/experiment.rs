//! `bench experiment`: the whole pipeline (collect, depth, train with V_P, benchmark,
//! report) on a tiny real config, stage by stage; finished stages are skipped, a stage
//! whose config changed is refused by name, bad configs are one-line errors.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{short_run_args, short_suite};

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-experiment-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &std::process::Output) -> String {
    assert!(out.status.success(), "stdout: {}\nstderr: {}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).to_string()
}

fn fails_with(out: &std::process::Output, parts: &[&str]) {
    assert_eq!(out.status.code(), Some(1), "stdout: {}", String::from_utf8_lossy(&out.stdout));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(parts.iter().all(|p| err.contains(p)) && err.trim().lines().count() == 1, "{err}");
}

/// A tiny experiment: Town 1's shortest route (seed 209, no traffic), a depth
/// estimator and two variants trained for a few iterations with V_P on one straight
/// episode per set, benchmarked on one straight episode of the short-budget suite.
fn tiny(d: &Path, iters: u64) -> PathBuf {
    let suite = short_suite(d);
    std::fs::write(
        d.join("depth.toml"),
        "lr = 1e-3\nlr_halve_every = 1000\nbatch = 4\niters = 6\nvalidate_every = 6\ncheckpoint_every = 3\nvalidation_rows = 4\nseed = 1\n",
    )
    .unwrap();
    std::fs::write(
        d.join("train.toml"),
        format!(
            "lr = 2e-4\nlr_halve_every = 1000\nbatch = 8\niters = {iters}\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
            10\ncheckpoint_every = 5\nvalidation_rows = 8\nseed = 2\nskip_waiting = true\n\n[driving]\nsuite = \"{s}\"\ntask = \
            \"straight\"\nepisodes = 1\n",
            s = suite.display()
        ),
    )
    .unwrap();
    let p = d.join("tiny.toml");
    std::fs::write(
        &p,
        format!(
            r#"name = "tiny"
suite = "{s}"
shadows = false
jobs = 2

[data]
town = "town1"
weathers = [1]
hours = 0.003
seed = 209
vehicles = 0
pedestrians = 0

[depth]
config = "{d}/depth.toml"

[train]
config = "{d}/train.toml"
models = ["ef", "est-d"]
threads = 2

[[benchmark]]
condition = "new-town-weather"
models = ["expert", "ef", "est-d"]
tasks = ["straight"]
episodes_limit = 1

[[benchmark]]
condition = "training"
models = ["ef"]
tasks = ["straight"]
episodes_limit = 1
repeats = 2

[[benchmark]]
condition = "training"
models = ["ef"]
tasks = ["straight"]
episodes_limit = 1
avoid_stopping = true
first_repeat = 1

[[benchmark]]
condition = "training"
models = ["expert"]
tasks = ["straight", "one-turn"]
episodes_limit = 1
stage_per_task = true

[report]
dir = "{d}/report"
models = ["ef"]
"#,
            s = suite.display(),
            d = d.display()
        ),
    )
    .unwrap();
    p
}

fn status(cfg: &Path, out: &Path) -> Vec<(String, String)> {
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", out.to_str().unwrap(), "--status"]))
        .lines()
        .filter(|l| !l.contains(": restored from "))
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            (f[0].to_string(), f[1].to_string())
        })
        .collect()
}

#[test]
fn the_experiment_runs_stage_by_stage_skips_what_is_done_and_refuses_a_changed_stage() {
    let d = tmp("pipeline");
    let cfg = tiny(&d, 10);
    let out = d.join("exp");
    let o = out.to_str().unwrap();
    // Each model's headline benchmark right after its training; the depth estimator
    // right before the first estimated-depth model; further conditions and repeats last.
    let names: Vec<String> = status(&cfg, &out).into_iter().map(|s| s.0).collect();
    assert_eq!(
        names,
        [
            "collect",
            "bench/expert/new-town-weather/r0",
            "train/ef/run0",
            "bench/ef/new-town-weather/r0",
            "depth",
            "train/est-d/run0",
            "bench/est-d/new-town-weather/r0",
            "bench/ef/training/r0",
            "bench/ef/training/r1",
            "bench/ef+avoid-stopping/training/r1",
            "bench/expert/training/r0/straight",
            "bench/expert/training/r0/one-turn"
        ]
    );
    assert!(status(&cfg, &out).iter().all(|s| s.1 == "pending"));

    // A stage whose input is not done is refused, not run on nothing.
    fails_with(
        &bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--only", "train/ef"]),
        &["stage train/ef/run0", "needs stage collect first"],
    );

    // Two stages, then the rest.
    let first = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--stages", "2"]));
    assert!(first.contains("2 stage(s) done now"), "{first}");
    let st = status(&cfg, &out);
    assert_eq!(
        st.iter().filter(|s| s.1 == "done").map(|s| s.0.as_str()).collect::<Vec<_>>(),
        ["collect", "bench/expert/new-town-weather/r0"]
    );
    let report = std::fs::read_to_string(d.join("report/README.md")).unwrap();
    assert!(report.contains("PARTIAL: 2 of 12 stages are done"), "{report}");
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o]));
    assert!(status(&cfg, &out).iter().all(|s| s.1 == "done"));

    // What each stage made: V_P-selected models, run folders driven by the selected
    // checkpoint, repeats as folders of their own, the depth estimator feeding est-d.
    let best: mjdrive::learn::train::Best =
        serde_json::from_str(&std::fs::read_to_string(out.join("train/ef/run0/best.json")).unwrap()).unwrap();
    // One V_P drive per model, at the end (selection among checkpoints is
    // `a_cil_model_trained_on_collected_data_is_selected_by_driving_exported_and_drives`'s).
    assert_eq!(best.iteration, 10);
    let res = mjdrive::bench::report::load(&out.join("bench/ef/new-town-weather/r0")).unwrap();
    assert_eq!(res.config.agent, format!("cil:{}", out.join("train/ef/run0").display()));
    assert!(!res.agent.privileged);
    assert!(res.agent.models.iter().any(|m| m.path.ends_with("best.ot")), "{:?}", res.agent.models);
    let r1 = mjdrive::bench::report::load(&out.join("bench/ef/training/r1")).unwrap();
    assert_eq!(r1.config.first_repeat, 1);
    let recs = mjdrive::bench::runner::read_records(&out.join("bench/ef/training/r1/episodes.jsonl")).unwrap();
    assert_eq!(recs.iter().map(|r| r.id.repeat).collect::<Vec<_>>(), [1]);
    // The restart-rule ablation drives the same checkpoint with the rule on, on the
    // episodes of the repeat it is planned at (`first_repeat`).
    let restart = mjdrive::bench::report::load(&out.join("bench/ef+avoid-stopping/training/r1")).unwrap();
    assert_eq!(restart.config.agent, format!("cil:{}+avoid-stopping", out.join("train/ef/run0").display()));
    assert_eq!(restart.agent.models, res.agent.models);
    let restart_recs = mjdrive::bench::runner::read_records(&out.join("bench/ef+avoid-stopping/training/r1/episodes.jsonl")).unwrap();
    assert_eq!(
        restart_recs.iter().map(|r| (r.id.clone(), r.seed)).collect::<Vec<_>>(),
        recs.iter().map(|r| (r.id.clone(), r.seed)).collect::<Vec<_>>()
    );
    let est: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("train/est-d/run0/model.json")).unwrap()).unwrap();
    assert!(est["depth_model"]["source"].to_string().contains("depth"), "{est}");
    let expert = mjdrive::bench::report::load(&out.join("bench/expert/new-town-weather/r0")).unwrap();
    // (The short-budget suite is too short even for the expert: this checks the row.)
    assert!(expert.agent.privileged);
    assert_eq!(expert.results.iter().map(|r| r.episodes).collect::<Vec<_>>(), [1]);

    // The report: tables next to the paper's numbers, provenance copied, plots.
    let rd = d.join("report");
    let report = std::fs::read_to_string(rd.join("README.md")).unwrap();
    for part in [
        "## Table II",
        "## Table III",
        "## Table IV",
        "## Table V",
        "### new-town-weather",
        "### training",
        "| EF | 1 |",
        "(paper 97.3 ± 2.3)",
        "| Expert | 1 | ",
        "## The released agent's restart rule",
        "| EF | training | protocol | r1 |",
        "| EF | training | + avoid_stopping | r1 |",
        "| all tasks | difference (two s.e.) |",
        "### Success per weather",
        " of 1) |",
        "1 episode per task and repeat: one run",
        "## Discussion",
        "**From training to new-town-weather**",
        "| model | ours, training | ours, new-town-weather |",
        "## Provenance",
        "(`skip_waiting`)",
        "stall (time out under 10% of the route) in ",
        "of their 2 new-town-weather episodes.",
    ] {
        assert!(report.contains(part), "no '{part}' in\n{report}");
    }
    assert!(!report.contains("PARTIAL"), "{report}");
    for f in [
        "experiment.toml",
        "stages.csv",
        "bench/ef/new-town-weather/r0/results.json",
        "bench/ef/training/r1/results.json",
        "bench/ef+avoid-stopping/training/r1/results.json",
        "train/ef/run0/validation.csv",
        "train/ef/run0/log.csv",
        "train/est-d/run0/stage.json",
        "data/collect.json",
        "success-new-town-weather.png",
        "curves-loss.png",
        "curves-vp.png",
        "trajectories/ef.png",
    ] {
        assert!(rd.join(f).exists(), "report lacks {f}");
    }
    let copied = mjdrive::bench::report::load(&rd.join("bench/ef/new-town-weather/r0")).unwrap();
    assert_eq!(copied, res);

    // A stage per task: each task's episodes in a run folder of their own, and the
    // report pools the repeat only while every piece of it is done.
    let piece = mjdrive::bench::report::load(&out.join("bench/expert/training/r0/one-turn")).unwrap();
    assert_eq!(piece.results.iter().map(|r| (r.task.name(), r.episodes)).collect::<Vec<_>>(), [("one-turn", 1)]);
    let training_rows = |report: &str| report.split("### training").nth(1).unwrap().split("###").next().unwrap().to_string();
    assert!(training_rows(&report).contains("| Expert | 1 | "), "{report}");
    std::fs::remove_file(out.join("bench/expert/training/r0/one-turn/stage.json")).unwrap();
    std::fs::remove_dir_all(rd.join("bench/expert/training/r0/one-turn")).unwrap();
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--report"]));
    let half_done = std::fs::read_to_string(rd.join("README.md")).unwrap();
    assert!(training_rows(&half_done).contains("| Expert | 0 | – | – | – | – | – |"), "{half_done}");
    let resumed = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o]));
    assert!(resumed.contains("1 stage(s) done now"), "{resumed}");
    assert!(training_rows(&std::fs::read_to_string(rd.join("README.md")).unwrap()).contains("| Expert | 1 | "));

    // The kept model: half the size, and it drives as a `cil:` folder.
    let full = std::fs::metadata(out.join("train/ef/run0/best.ot")).unwrap().len();
    let half = std::fs::metadata(rd.join("models/ef/best.ot")).unwrap().len();
    assert!(half * 10 < full * 6, "{half} bytes in half precision, {full} in float32");
    let suite = d.join("short.toml");
    let kept = short_run_args(&suite, "straight", "1", &format!("cil:{}", rd.join("models/ef").display()), &d.join("kept"), &[]);
    ok(&bench(&kept.iter().map(String::as_str).collect::<Vec<_>>()));

    // Everything done: a re-run does nothing.
    let again = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o]));
    assert!(again.contains("0 stage(s) done now"), "{again}");

    // A fresh checkout has the committed report but not the experiment folder: the
    // finished stages come back from the report, and the report stays the same.
    let before = std::fs::read_to_string(rd.join("README.md")).unwrap();
    std::fs::rename(&out, d.join("exp-elsewhere")).unwrap();
    let back = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o]));
    assert!(back.contains("0 stage(s) done now") && back.contains("train/ef/run0: restored"), "{back}");
    assert!(status(&cfg, &out).iter().all(|s| s.1 == "done"));
    assert_eq!(std::fs::read_to_string(rd.join("README.md")).unwrap(), before);
    // A benchmark lost from both runs again, driven by the kept half-precision model.
    std::fs::remove_dir_all(out.join("bench/ef/training/r1")).unwrap();
    std::fs::remove_dir_all(rd.join("bench/ef/training/r1")).unwrap();
    let redo = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o]));
    assert!(redo.contains("1 stage(s) done now"), "{redo}");
    assert_eq!(std::fs::read(out.join("train/ef/run0/best.ot")).unwrap(), std::fs::read(rd.join("models/ef/best.ot")).unwrap());
    assert!(rd.join("bench/ef/training/r1/results.json").exists());
    let redone = std::fs::read_to_string(rd.join("README.md")).unwrap();
    assert!(redone.contains("float32 `best.ot`, except `bench/ef/training/r1`, which drove the half-precision copy"), "{redone}");
    assert!(!before.contains("which drove the half-precision copy"), "{before}");

    // Stages finished on two machines: the stage table says which ran where.
    assert!(!std::fs::read_to_string(rd.join("README.md")).unwrap().contains("Machines: "));
    let sj = out.join("bench/ef/training/r1/stage.json");
    let mut rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&sj).unwrap()).unwrap();
    rec["machine"] = "Another CPU, 2 cores available, x86_64".into();
    std::fs::write(&sj, serde_json::to_string_pretty(&rec).unwrap()).unwrap();
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--report"]));
    let two = std::fs::read_to_string(rd.join("README.md")).unwrap();
    assert!(
        two.contains("| stage | state | wall time | hash | machine |") && two.contains("2 = Another CPU, 2 cores available, x86_64"),
        "{two}"
    );
    let row = two.lines().find(|l| l.starts_with("| `bench/ef/training/r1`")).unwrap();
    assert!(row.ends_with(" 2 |"), "{row}");

    // A model over the size limit is not kept; a machine without the experiment folder
    // gets its training stage back without weights (its benchmarks are all done), and
    // the report says so instead of failing on the missing checkpoint.
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replace("[report]\n", "[report]\nmax_model_mb = 0.001\n")).unwrap();
    std::fs::remove_dir_all(rd.join("models/ef")).unwrap();
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--report"]));
    assert!(!rd.join("models/ef").exists());
    std::fs::rename(&out, d.join("exp-elsewhere-2")).unwrap();
    let back = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--report"]));
    assert!(back.contains("train/ef/run0: restored") && !out.join("train/ef/run0/best.ot").exists(), "{back}");
    assert!(status(&cfg, &out).iter().all(|s| s.1 == "done"));
    let unkept = std::fs::read_to_string(rd.join("README.md")).unwrap();
    assert!(
        unkept.contains("- EF: not kept (over the 0.001 MB limit in half precision); ")
            && unkept.contains("driving it again means training it again"),
        "{unkept}"
    );
    std::fs::write(&cfg, text).unwrap();

    // More iterations change the training stages' keys and every stage after them: the
    // first one is refused by name, with the field.
    tiny(&d, 15);
    fails_with(
        &bench(&["experiment", cfg.to_str().unwrap(), "--out", o]),
        &["stage train/ef/run0", "config.iters", "move the folder away"],
    );
}

/// A stage's `stage.wall` found under the experiment's folder: the stage's name, the
/// folder it lives in (its name, but `collect`'s is `data`), and the seconds it holds.
#[derive(Debug)]
struct Wall {
    stage: String,
    folder: PathBuf,
    secs: f64,
}

fn walls(root: &Path, dir: &Path, found: &mut Vec<Wall>) {
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = e.path();
        if p.is_dir() {
            walls(root, &p, found);
        } else if p.file_name().is_some_and(|n| n == "stage.wall")
            && let Some(secs) = std::fs::read_to_string(&p).ok().and_then(|t| t.trim().parse().ok())
        {
            let folder = p.parent().unwrap().to_path_buf();
            let rel = folder.strip_prefix(root).unwrap().to_string_lossy().to_string();
            found.push(Wall { stage: if rel == "data" { "collect".into() } else { rel }, folder, secs });
        }
    }
}

#[test]
fn a_killed_stage_keeps_the_wall_time_it_spent_before_the_kill() {
    // A kill (a session's end) skips every error path, so the time a stage had spent is
    // only kept if the stage records it while it runs; the report's cost figures and
    // the experiment's time budget are summed from these records.
    let d = tmp("killed");
    let cfg = tiny(&d, 10);
    let out = d.join("exp");
    let o = out.to_str().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(["experiment", cfg.to_str().unwrap(), "--out", o])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("run bench");
    let t0 = std::time::Instant::now();
    let Wall { stage, folder, secs: before } = loop {
        let mut found = vec![];
        walls(&out, &out, &mut found);
        if let Some(w) = found.into_iter().find(|w| w.secs >= 6.0) {
            break w;
        }
        assert!(child.try_wait().unwrap().is_none(), "the experiment ended before any stage had run 6 s");
        assert!(t0.elapsed().as_secs() < 900, "no stage recorded 6 s of wall time in 15 min");
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(status(&cfg, &out).iter().any(|s| s.0 == stage && s.1 != "done"), "{stage} was done before the kill");

    // The same command again finishes the stage, counting the killed command's time.
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--only", &stage]));
    let rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(folder.join("stage.json")).unwrap()).unwrap();
    assert!(rec["wall_s"].as_f64().unwrap() >= before, "{stage}: {} s recorded, {before} s spent before the kill", rec["wall_s"]);
    let mut left = vec![];
    walls(&out, &out, &mut left);
    assert!(left.iter().all(|w| w.stage != stage), "{stage} still has a stage.wall once done: {left:?}");
}

#[test]
fn bad_experiment_configs_are_one_line_errors_naming_the_file_and_field() {
    let d = tmp("bad");
    let good = tiny(&d, 10);
    let text = std::fs::read_to_string(&good).unwrap();
    let cases = [
        (text.replace("models = [\"ef\", \"est-d\"]", "models = [\"ef\", \"rgbd\"]"), "train.models"),
        (text.replace("[depth]\nconfig", "[nodepth]\nconfig"), "nodepth"),
        (text.replace("condition = \"training\"", "condition = \"moon\""), "benchmark[1].condition"),
        (text.replace("models = [\"ef\"]\ntasks", "models = [\"lf\"]\ntasks"), "benchmark[1].models: 'lf'"),
        (text.replace("hours = 0.003", "hours = -1.0"), "data.hours"),
        (
            text.replace("tasks = [\"straight\"]\nepisodes_limit = 1\nrepeats", "tasks = [\"flying\"]\nepisodes_limit = 1\nrepeats"),
            "benchmark[1]",
        ),
    ];
    for (i, (t, field)) in cases.iter().enumerate() {
        let p = d.join(format!("bad{i}.toml"));
        std::fs::write(&p, t).unwrap();
        fails_with(
            &bench(&["experiment", p.to_str().unwrap(), "--out", d.join("x").to_str().unwrap(), "--status"]),
            &[p.to_str().unwrap(), field],
        );
    }
    // Estimated depth without a [depth] table.
    let p = d.join("nodepth.toml");
    let mut t = text.clone();
    let a = t.find("[depth]").unwrap();
    let b = t.find("[train]").unwrap();
    t.replace_range(a..b, "");
    std::fs::write(&p, t).unwrap();
    fails_with(
        &bench(&["experiment", p.to_str().unwrap(), "--out", d.join("x").to_str().unwrap(), "--status"]),
        &["train.models", "'est-d' needs a depth estimator"],
    );
}

#[test]
fn a_benchmark_stage_cut_off_with_its_machine_finishes_on_the_next_from_the_report() {
    // A session's end takes the machine and its git-ignored experiment folder with it.
    // A report written while a benchmark stage runs keeps the episodes it has finished;
    // the next machine drives only the rest, to the records of one uninterrupted run.
    let d = tmp("carried");
    let cfg = tiny(&d, 10);
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(&cfg, text.replacen("episodes_limit = 1", "episodes_limit = 3", 1)).unwrap();
    let out = d.join("exp");
    let o = out.to_str().unwrap();
    let rd = d.join("report");
    let stage = "bench/expert/new-town-weather/r0";
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--only", stage]));
    let whole = std::fs::read_to_string(out.join(stage).join("episodes.jsonl")).unwrap();
    assert_eq!(whole.lines().count(), 3, "{whole}");
    let sorted = |t: &str| {
        let mut v: Vec<String> = t.lines().map(String::from).collect();
        v.sort();
        v
    };

    // The stage as a report written while it ran sees it: one episode finished, the
    // next one half-appended by the running command, 40 s spent on another machine.
    std::fs::rename(&out, d.join("exp-whole")).unwrap();
    std::fs::remove_dir_all(rd.join(stage)).unwrap();
    let sd = out.join(stage);
    std::fs::create_dir_all(&sd).unwrap();
    std::fs::copy(d.join("exp-whole").join(stage).join("run.json"), sd.join("run.json")).unwrap();
    // The carried episode marked, to tell it from one driven again.
    let mut marked: mjdrive::bench::runner::EpisodeRecord = serde_json::from_str(whole.lines().next().unwrap()).unwrap();
    marked.clamped_controls += 1000;
    let first = &serde_json::to_string(&marked).unwrap();
    let second = whole.lines().nth(1).unwrap();
    let torn = format!("{first}\n{}", &second[..second.len() / 2]);
    std::fs::write(sd.join("episodes.jsonl"), &torn).unwrap();
    std::fs::write(sd.join("stage.wall"), "40").unwrap();
    std::fs::write(sd.join("stage.by"), r#"{"git_revision":"0123456789abcdef","machine":"Lost CPU, 2 cores available, x86_64"}"#).unwrap();
    ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--report"]));
    let a = rd.join("partial").join(stage);
    assert_eq!(std::fs::read_to_string(a.join("episodes.jsonl")).unwrap(), format!("{first}\n"));
    let carried: mjdrive::experiment::Carried = serde_json::from_str(&std::fs::read_to_string(a.join("carried.json")).unwrap()).unwrap();
    assert_eq!(
        (carried.wall_s, carried.episodes(), carried.parts[0].by.machine.as_str()),
        (40.0, 1, "Lost CPU, 2 cores available, x86_64")
    );
    // The running command's half line is left as it is, for it to finish.
    assert_eq!(std::fs::read_to_string(sd.join("episodes.jsonl")).unwrap(), torn);
    assert!(std::fs::read_to_string(rd.join("README.md")).unwrap().contains(&"- `partial/<stage>/`".to_string()));
    // How far it is, in whole episodes of the three it runs, in the status and the report.
    assert!(std::fs::read_to_string(rd.join("README.md")).unwrap().contains(&format!("| `{stage}` | started (1 of 3 episodes) |")));
    let st = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--status"]));
    assert!(st.lines().any(|l| l.starts_with(stage) && l.contains(" started (1/3) ")), "{st}");

    // The machine is lost; the next one finishes the stage from the report.
    std::fs::rename(&out, d.join("exp-lost")).unwrap();
    let back = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--only", stage]));
    assert!(back.contains(&format!("{stage} (1 finished episodes of a machine cut off mid-stage): restored")), "{back}");
    let finished = std::fs::read_to_string(out.join(stage).join("episodes.jsonl")).unwrap();
    assert_eq!(finished.lines().next(), Some(first.as_str()), "{finished}");
    assert_eq!(sorted(&finished)[..], sorted(&whole.replacen(whole.lines().next().unwrap(), first, 1))[..]);
    let rec: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join(stage).join("stage.json")).unwrap()).unwrap();
    assert!(rec["wall_s"].as_f64().unwrap() >= 40.0, "{rec}");
    assert!(!rd.join("partial").exists(), "the finished stage's partial archive stays");
    assert!(rd.join(stage).join("carried.json").exists());
    let report = std::fs::read_to_string(rd.join("README.md")).unwrap();
    assert!(
        report.contains(&format!("`{stage}` (1 episode by mjdrive `0123456` on Lost CPU, 2 cores available, x86_64 first)")),
        "{report}"
    );
    assert!(report.contains(&format!("; `{stage}` mixed CPU kinds, and a learned driver's episodes depend on the kind")), "{report}");
    assert!(!report.contains("`partial/<stage>/`"), "{report}");

    // A partial archive of another config's stage is not carried.
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(rd.join(stage)).unwrap();
    std::fs::create_dir_all(&a).unwrap();
    let mut stale = carried.clone();
    stale.hash = "0000000000000000".into();
    std::fs::write(a.join("carried.json"), serde_json::to_string(&stale).unwrap()).unwrap();
    std::fs::write(a.join("episodes.jsonl"), format!("{first}\n")).unwrap();
    std::fs::copy(d.join("exp-whole").join(stage).join("run.json"), a.join("run.json")).unwrap();
    let st = ok(&bench(&["experiment", cfg.to_str().unwrap(), "--out", o, "--status"]));
    assert!(!st.contains("restored") && !out.join(stage).exists(), "{st}");
}
