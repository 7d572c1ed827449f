//! The benchmark harness as a user runs it: the suite file, `bench run` (small slices),
//! resume after a kill, worker-count independence, shards and merge, the golden check,
//! and bad input.

use mjdrive::bench::report::Results;
use mjdrive::bench::runner::read_records;
use mjdrive::bench::suite::{Suite, Task, fits, pair_route};
use mjdrive::town::Town;
use std::path::{Path, PathBuf};
use std::process::Command;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_bench")).args(args).output().expect("run bench")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mjdrive-bench-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn ok(out: &std::process::Output) {
    assert!(out.status.success(), "stdout: {}\nstderr: {}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

fn results(dir: &Path) -> Results {
    serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap()
}

#[test]
fn every_committed_pair_meets_its_task_definition() {
    let s = Suite::resolve("corl2017").unwrap();
    assert_eq!(s.conditions.len(), 4);
    for (name, pairs) in &s.towns {
        let t = Town::resolve(name).unwrap();
        for task in [Task::Straight, Task::OneTurn, Task::Navigation] {
            let list = pairs.for_task(task);
            assert_eq!(list.len(), 25, "{name} {}", task.name());
            for (i, p) in list.iter().enumerate() {
                let r = pair_route(&t.network, p).unwrap();
                assert!(fits(&t.network, task, &r), "{name} {} pair {i}: {:.0} m", task.name(), r.length);
            }
        }
        // The dynamic task drives the navigation pairs.
        assert_eq!(pairs.for_task(Task::NavigationDynamic), pairs.for_task(Task::Navigation));
    }
}

#[test]
fn an_edited_pair_without_a_new_hash_is_refused() {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/corl2017.toml")).unwrap();
    let d = tmp("edited");
    std::fs::create_dir_all(&d).unwrap();
    let first = text.find("{ start = [").unwrap();
    let edited = format!("{}{{ start = [0.5, {}", &text[..first], &text[first + "{ start = [".len()..]);
    let p = d.join("suite.toml");
    std::fs::write(&p, edited).unwrap();
    let err = Suite::resolve(p.to_str().unwrap()).unwrap_err().to_string();
    assert!(err.contains("pairs_hash") && err.contains("new suite version"), "{err}");
}

#[test]
fn jobs_1_and_2_give_identical_results_and_the_golden_check_passes() {
    let (a, b) = (tmp("jobs1"), tmp("jobs2"));
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/regression.json");
    ok(&bench(&["run", "--condition", "all", "--episodes-limit", "1", "--jobs", "1", "--out", a.to_str().unwrap()]));
    let out = bench(&[
        "run",
        "--condition",
        "all",
        "--episodes-limit",
        "1",
        "--jobs",
        "2",
        "--out",
        b.to_str().unwrap(),
        "--check",
        golden.to_str().unwrap(),
    ]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("every metric matches"));
    let (ra, rb) = (results(&a), results(&b));
    assert_eq!(ra.results, rb.results);
    assert_eq!(ra.results.len(), 16, "4 conditions x 4 tasks");
    assert!(!ra.complete, "a limited run is not the suite");
    let (mut ea, mut eb) = (read_records(&a.join("episodes.jsonl")).unwrap(), read_records(&b.join("episodes.jsonl")).unwrap());
    ea.sort_by_key(|r| r.index);
    eb.sort_by_key(|r| r.index);
    assert_eq!(ea, eb);
    for r in &ea {
        let fa = std::fs::read(a.join("frames").join(format!("{}.csv", r.id.key()))).unwrap();
        let fb = std::fs::read(b.join("frames").join(format!("{}.csv", r.id.key()))).unwrap();
        assert!(fa == fb, "frame logs of {} differ", r.id.key());
    }
    for f in ["summary.md", "README.md", "report.png", "run.json"] {
        assert!(a.join(f).exists(), "{f}");
    }
    let summary = std::fs::read_to_string(a.join("summary.md")).unwrap();
    assert!(summary.contains("PARTIAL") && summary.contains("| navigation-dynamic |"), "{summary}");
}

#[test]
fn the_golden_check_fails_and_names_what_moved() {
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/regression.json");
    let mut g: Results = serde_json::from_str(&std::fs::read_to_string(&golden).unwrap()).unwrap();
    g.results[0].km_driven += 0.001;
    g.results[3].successes += 1;
    let d = tmp("golden");
    std::fs::create_dir_all(&d).unwrap();
    let moved = d.join("golden.json");
    std::fs::write(&moved, serde_json::to_string(&g).unwrap()).unwrap();
    let out = bench(&[
        "run",
        "--condition",
        "training",
        "--episodes-limit",
        "1",
        "--out",
        d.join("run").to_str().unwrap(),
        "--check",
        moved.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("training/straight/km_driven") && err.contains("successes") && err.contains("metric(s) differ"), "{err}");
}

#[test]
fn a_killed_run_resumes_to_the_same_results() {
    let (full, killed) = (tmp("full"), tmp("killed"));
    let args = |d: &Path| {
        vec![
            "run".to_string(),
            "--condition".into(),
            "new-town-weather".into(),
            "--episodes-limit".into(),
            "6".into(),
            "--jobs".into(),
            "2".into(),
            "--out".into(),
            d.to_str().unwrap().into(),
        ]
    };
    ok(&Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&full)).output().unwrap());
    let mut child = Command::new(env!("CARGO_BIN_EXE_bench"))
        .args(args(&killed))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let log = killed.join("episodes.jsonl");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&log).map_or(0, |t| t.lines().count()) < 5 && t0.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let done = std::fs::read_to_string(&log).unwrap().lines().count();
    assert!((5..24).contains(&done), "killed after {done} of 24 episodes");
    // A kill mid-write leaves half a line: the resumed run must cope.
    let mut f = std::fs::OpenOptions::new().append(true).open(&log).unwrap();
    std::io::Write::write_all(&mut f, b"{\"index\": 3, \"id\": {\"cond").unwrap();
    drop(f);
    let out = Command::new(env!("CARGO_BIN_EXE_bench")).args(args(&killed)).output().unwrap();
    ok(&out);
    assert_eq!(results(&full).results, results(&killed).results);
    let n = read_records(&log).unwrap().len();
    assert_eq!(n, 24, "every episode exactly once");
}

#[test]
fn merged_shards_equal_one_run() {
    let (one, merged) = (tmp("one"), tmp("merged"));
    let base = ["run", "--condition", "new-town", "--episodes-limit", "2", "--tasks", "straight,navigation-dynamic"];
    let with = |extra: &[&str]| -> Vec<String> { base.iter().chain(extra.iter()).map(|s| s.to_string()).collect() };
    ok(&bench(&with(&["--out", one.to_str().unwrap()]).iter().map(|s| s.as_str()).collect::<Vec<_>>()));
    let mut shards = vec![];
    for i in 0..3 {
        let d = tmp(&format!("shard{i}"));
        let shard = format!("{i}/3");
        ok(&bench(&with(&["--shard", &shard, "--out", d.to_str().unwrap()]).iter().map(|s| s.as_str()).collect::<Vec<_>>()));
        assert!(!results(&d).complete);
        shards.push(d);
    }
    let mut args: Vec<&str> = vec!["merge"];
    args.extend(shards.iter().map(|d| d.to_str().unwrap()));
    args.extend(["-o", merged.to_str().unwrap()]);
    ok(&bench(&args));
    assert_eq!(results(&one).results, results(&merged).results);
    assert_eq!(read_records(&one.join("episodes.jsonl")).unwrap().len(), read_records(&merged.join("episodes.jsonl")).unwrap().len());
}

#[test]
fn bad_run_input_is_one_clear_line() {
    let d = tmp("bad");
    let ds = d.to_str().unwrap();
    for (args, needle) in [
        (vec!["run", "--condition", "night-town", "--out", ds], "unknown condition 'night-town'"),
        (vec!["run", "--condition", "training", "--tasks", "parking", "--out", ds], "unknown task 'parking'"),
        (vec!["run", "--condition", "training", "--agent", "policy:/no/model.pt", "--out", ds], "unknown agent 'policy:/no/model.pt'"),
        (vec!["run", "--condition", "training", "--agent", "cil:/no/model", "--out", ds], "/no/model: no checkpoint (best.ot or last.ot)"),
        (vec!["run", "--condition", "training", "--shard", "3/3", "--out", ds], "--shard 3/3"),
        (vec!["run", "--condition", "training", "--suite", "/no/suite.toml", "--out", ds], "/no/suite.toml"),
    ] {
        let out = bench(&args);
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle) && err.trim().lines().count() == 1, "{args:?}: {err}");
    }
    // A folder made by another suite version is refused, and nothing in it is touched.
    ok(&bench(&["run", "--condition", "training", "--episodes-limit", "1", "--tasks", "straight", "--out", ds]));
    let manifest = d.join("run.json");
    let text = std::fs::read_to_string(&manifest).unwrap().replace("corl2017-mjdrive-2", "corl2017-mjdrive-0");
    std::fs::write(&manifest, &text).unwrap();
    let before = std::fs::read(d.join("episodes.jsonl")).unwrap();
    let out = bench(&["run", "--condition", "training", "--episodes-limit", "1", "--tasks", "straight", "--out", ds]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("holds a different run") && err.contains(r#"suite_version: "corl2017-mjdrive-0" here, "corl2017-mjdrive-2" asked"#),
        "{err}"
    );
    assert_eq!(std::fs::read(d.join("episodes.jsonl")).unwrap(), before);
    // Other options: each differing field is named with both values, nothing else.
    std::fs::write(&manifest, text.replace("corl2017-mjdrive-0", "corl2017-mjdrive-2")).unwrap();
    let out = bench(&["run", "--condition", "training", "--episodes-limit", "2", "--tasks", "straight", "--repeats", "2", "--out", ds]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        err.contains("repeats: 1 here, 2 asked")
            && err.contains("episodes_limit: 1 here, 2 asked")
            && !err.contains("RunConfig")
            && err.trim().lines().count() == 1,
        "{err}"
    );
    // Shadows are on by default and recorded; a run with them off is another run.
    assert!(std::fs::read_to_string(&manifest).unwrap().contains("\"shadows\": true"));
    let out = bench(&["run", "--condition", "training", "--episodes-limit", "1", "--tasks", "straight", "--no-shadows", "--out", ds]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.code() == Some(1) && err.contains("shadows: true here, false asked"), "{err}");
}

/// The suite file with one edit applied to its text.
fn edited_suite(name: &str, from: &str, to: &str) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/corl2017.toml")).unwrap();
    assert!(text.contains(from), "{from}");
    let d = tmp(name);
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join("suite.toml");
    std::fs::write(&p, text.replacen(from, to, 1)).unwrap();
    p
}

#[test]
fn every_scoring_value_is_fingerprinted() {
    for (name, from, to) in [
        ("radius", "success_radius = 2.0", "success_radius = 5.0"),
        ("budget", "budget_extra_s = 10.0", "budget_extra_s = 20.0"),
        (
            "tasks",
            r#"tasks = ["straight", "one-turn", "navigation", "navigation-dynamic"]"#,
            r#"tasks = ["straight", "one-turn", "navigation"]"#,
        ),
        ("weathers", "weathers = [4, 14]", "weathers = [4]"),
        ("traffic", "vehicles = 15", "vehicles = 10"),
    ] {
        let p = edited_suite(name, from, to);
        let err = Suite::resolve(p.to_str().unwrap()).unwrap_err().to_string();
        assert!(err.contains("scoring_hash") && err.contains("new suite version"), "{name}: {err}");
        let out = bench(&[
            "run",
            "--condition",
            "training",
            "--suite",
            p.to_str().unwrap(),
            "--out",
            tmp(&format!("{name}-run")).to_str().unwrap(),
        ]);
        assert_eq!(out.status.code(), Some(1), "{name}");
    }
    // A comment is not a score.
    let p = edited_suite("comment", "# Success: within", "# (edited) Success: within");
    assert_eq!(Suite::resolve(p.to_str().unwrap()).unwrap().fingerprint(), Suite::resolve("corl2017").unwrap().fingerprint());
}

#[test]
fn a_suite_syntax_error_names_the_line_and_the_reason() {
    let p = edited_suite("syntax", "budget_extra_s = 10.0", "budget_extra_s = 10.0.5");
    let out = bench(&["suite", "check", "--suite", p.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("suite.toml") && err.contains("line ") && err.contains("`budget_extra_s = 10.0.5`") && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!err.contains("TOML parse error"), "the parser's reason, not its heading: {err}");
}

#[test]
fn a_missing_town_file_says_its_cause_once() {
    let out = bench(&["town", "stats", "--town", "/no/such/town.toml"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}

#[test]
fn verify_recomputes_every_metric_from_the_frame_logs() {
    let d = tmp("verify");
    let ds = d.to_str().unwrap();
    ok(&bench(&["run", "--condition", "new-town", "--episodes-limit", "2", "--tasks", "straight,navigation-dynamic", "--out", ds]));
    let out = bench(&["report", "--verify", ds]);
    ok(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("verified"));
    let r = results(&d);
    assert_eq!(r.provenance.suite_file, "configs/corl2017.toml", "named relative to the repository");
    assert!(std::fs::read_to_string(d.join("README.md")).unwrap().contains("aggregated from the records in `episodes.jsonl`"));
    // A tampered frame log: a collision that the records do not count.
    let recs = read_records(&d.join("episodes.jsonl")).unwrap();
    let f = d.join("frames").join(format!("{}.csv", recs[0].id.key()));
    let text = std::fs::read_to_string(&f).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for l in lines.iter_mut().skip(30) {
        let mut v: Vec<&str> = l.split(',').collect();
        v[15] = "5000";
        *l = v.join(",");
    }
    std::fs::write(&f, lines.join("\n") + "\n").unwrap();
    let out = bench(&["report", "--verify", ds]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("events.collision_other: 0 in episodes.jsonl, 1 from frames/") && err.contains("results.json"), "{err}");
}

#[test]
fn report_refuses_runs_of_different_suites_unless_asked() {
    let a = tmp("mixed-a");
    ok(&bench(&["run", "--condition", "new-town-weather", "--episodes-limit", "1", "--tasks", "straight", "--out", a.to_str().unwrap()]));
    let b = tmp("mixed-b");
    std::fs::create_dir_all(&b).unwrap();
    let mut r = results(&a);
    r.config.suite_hash = "0123456789abcdef".into();
    std::fs::write(b.join("results.json"), serde_json::to_string(&r).unwrap()).unwrap();
    let out = bench(&["report", a.to_str().unwrap(), b.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("not comparable") && err.contains("--allow-mixed-suites"), "{err}");
    ok(&bench(&["report", a.to_str().unwrap(), b.to_str().unwrap(), "--allow-mixed-suites"]));
}

#[test]
fn report_compares_runs_with_the_paper() {
    let d = tmp("report");
    ok(&bench(&["run", "--condition", "new-town-weather", "--episodes-limit", "1", "--out", d.to_str().unwrap()]));
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/paper/success_rates.csv");
    let out = bench(&["report", d.to_str().unwrap(), d.to_str().unwrap(), "--paper", paper.to_str().unwrap(), "--models", "RGB,EF"]);
    ok(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("paper RGB") && text.contains("(partial)"), "{text}");
    // Paper: new town and weather, navigation-dynamic, RGB 46.67 +- 6.43 (as published).
    let line = text.lines().find(|l| l.starts_with("new-town-weather") && l.contains("navigation-dynamic")).unwrap();
    assert!(line.contains("100.0 +- 0.0") && line.contains("46.7 +- 6.4"), "{line}");
}

/// The suite with one pair per task in Town 2 (so new-town-weather's whole plan is 2
/// episodes a repeat), under a version and pairs hash of its own.
fn one_pair_suite(name: &str) -> PathBuf {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/corl2017.toml")).unwrap();
    let suite: Suite = toml::from_str(&text).unwrap();
    let mut p = suite.towns["town2"].clone();
    p.straight.truncate(1);
    p.one_turn.truncate(1);
    p.navigation.truncate(1);
    p.pairs_hash = mjdrive::bench::suite::pairs_fingerprint(&p);
    let block = text.find("[towns.town2]").unwrap();
    let text = format!("{}{}", &text[..block], mjdrive::bench::suite::pairs_toml("town2", &p))
        .replace("version = \"corl2017-mjdrive-2\"", "version = \"one-pair-test\"");
    let d = tmp(name);
    std::fs::create_dir_all(&d).unwrap();
    let path = d.join("suite.toml");
    std::fs::write(&path, text).unwrap();
    Suite::resolve(path.to_str().unwrap()).unwrap();
    path
}

#[test]
fn more_repeats_continue_a_run_of_the_whole_plan_and_keep_the_repeats_driven() {
    let suite = one_pair_suite("repeats-suite");
    let d = tmp("repeats");
    let run = |out: &Path, repeats: &str, extra: &[&str]| {
        let mut a = vec!["run", "--suite", suite.to_str().unwrap(), "--condition", "new-town-weather", "--tasks", "straight"];
        a.extend(["--repeats", repeats, "--jobs", "2", "--out", out.to_str().unwrap()]);
        a.extend(extra);
        bench(&a)
    };
    let grown = d.join("grown");
    ok(&run(&grown, "1", &[]));
    let first = read_records(&grown.join("episodes.jsonl")).unwrap();
    assert_eq!(first.len(), 2);
    let logs = |recs: &[mjdrive::bench::runner::EpisodeRecord]| -> Vec<Vec<u8>> {
        recs.iter().map(|r| std::fs::read(grown.join("frames").join(format!("{}.csv", r.id.key()))).unwrap()).collect()
    };
    let (first_logs, first_mtimes): (Vec<Vec<u8>>, Vec<std::time::SystemTime>) = (
        logs(&first),
        first
            .iter()
            .map(|r| std::fs::metadata(grown.join("frames").join(format!("{}.csv", r.id.key()))).unwrap().modified().unwrap())
            .collect(),
    );
    ok(&run(&grown, "2", &[]));
    let recs = read_records(&grown.join("episodes.jsonl")).unwrap();
    assert_eq!(recs.len(), 4);
    // The first repeat's episodes are kept, not driven again: the same records (renumbered
    // in the grown plan, where repeats are innermost) and the same frame logs, unwritten.
    let mut kept: Vec<_> = recs.iter().filter(|r| r.id.repeat == 0).cloned().collect();
    assert_eq!(kept.iter().map(|r| r.index).collect::<Vec<_>>(), vec![0, 2]);
    kept.iter_mut().zip(&first).for_each(|(k, f)| k.index = f.index);
    assert_eq!(kept, first);
    assert_eq!(logs(&first), first_logs);
    for (r, t) in first.iter().zip(&first_mtimes) {
        assert_eq!(&std::fs::metadata(grown.join("frames").join(format!("{}.csv", r.id.key()))).unwrap().modified().unwrap(), t);
    }
    assert_eq!(results(&grown).config.repeats, 2);
    // The same as two repeats in one go.
    let fresh = d.join("fresh");
    ok(&run(&fresh, "2", &[]));
    assert_eq!(results(&fresh).results, results(&grown).results);
    // Fewer repeats than the folder's would drop episodes; under a limit other repeats
    // change which episodes the plan holds: both refused, naming the field.
    for (out, repeats, extra) in [(&grown, "1", vec![]), (&d.join("limited"), "2", vec!["--episodes-limit", "1"])] {
        if !extra.is_empty() {
            ok(&run(out, "1", &extra));
        }
        let refused = run(out, repeats, &extra);
        let err = String::from_utf8_lossy(&refused.stderr);
        assert!(!refused.status.success() && err.contains("repeats"), "{err}");
    }
    std::fs::remove_dir_all(&d).ok();
    std::fs::remove_dir_all(suite.parent().unwrap()).ok();
}
