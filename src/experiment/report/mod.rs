//! The experiment's report: a folder of small files (committed) that a reviewer can
//! check number by number: `README.md` with the setup, the stage list, our Tables
//! II-V next to the paper's, and a discussion derived from the numbers; the
//! `results.json` and `stage.json` of every run and stage it quotes; training logs;
//! plots. It is rewritten from the experiment folder after every command, so it always
//! shows what exists, and marks what has not been run yet.

mod archive;
mod discussion;
mod drives;
mod plots;
mod stats;
mod tables;
mod words;

use super::plan::{EXPERT, ExperimentConfig, ExperimentError, Plan, Stage, State, Work, kind, state};
use crate::bench::suite::{Suite, Task};
use crate::chart::{self};
use crate::learn::net::{RESTART_BELOW, RESTART_PREDICTED, RESTART_TARGET, SPEED_NORM};
use crate::store::write_atomic;
use archive::{ATTEMPTS, archive_partial, carried_stages, keep_models, remove_partial};
use discussion::{discussion, generalisation};
use drives::{drive_kinds, drive_words, drives, machine_number};
use plots::{colour, curves};
use stats::{Pooled, paired_se, pooled};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use tables::{WeatherRow, cell, km_cell, read_csv, weather_table};
use words::{count, prose_list, unique};

pub use archive::copy_into;
pub use tables::{PAPER_BATCH, PAPER_HOURS, PAPER_ITERS, PAPER_LR, PAPER_REPEATS, PAPER_RUNS, PAPER_VP_EPISODES};
pub use words::paper_name;

/// Writes the report of the experiment in `out` to `cfg.report.dir`.
pub fn write(cfg: &ExperimentConfig, config_path: &Path, out: &Path, plan: &Plan) -> Result<(), ExperimentError> {
    let dir = &cfg.report.dir;
    std::fs::create_dir_all(dir).map_err(|e| ExperimentError::Config(format!("{}: {e}", dir.display())))?;
    let paper = crate::bench::report::paper_success(&cfg.report.paper.join("success_rates.csv")).map_err(ExperimentError::Config)?;
    let paper_vp = read_csv(&cfg.report.paper.join("validation_vp.csv"))?;
    let paper_km = read_csv(&cfg.report.paper.join("infractions_new_town_weather_dynamic.csv"))?;
    let suite = Suite::resolve(&cfg.suite).map_err(|e| ExperimentError::Config(format!("suite: {e}")))?;
    let config_text =
        std::fs::read_to_string(config_path).map_err(|e| ExperimentError::Config(format!("{}: {e}", config_path.display())))?;
    let config_hash = format!("{:016x}", crate::store::fnv(&config_text));
    write_atomic(&dir.join("experiment.toml"), config_text.as_bytes())?;

    // Stages: state, cost, provenance; copy what each finished stage's numbers rest on.
    let mut states = vec![];
    let mut stages_csv = String::from("stage,state,hash,wall_s,git_revision,machine\n");
    for s in &plan.stages {
        let st = state(s)?;
        let rel = &s.rel;
        match &st {
            State::Done(r) => {
                let _ = writeln!(stages_csv, "{},done,{},{:.0},{},\"{}\"", s.name, s.hash, r.wall_s, r.git_revision, r.machine);
                remove_partial(&super::plan::partial_dir(cfg, s))?;
                copy_into(&s.dir.join("stage.json"), &dir.join(rel).join("stage.json"))?;
                for f in super::plan::archived_files(&s.work) {
                    if s.dir.join(f).exists() {
                        copy_into(&s.dir.join(f), &dir.join(rel).join(f))?;
                    }
                }
            }
            State::Started => {
                let _ = writeln!(stages_csv, "{},started,{},,,", s.name, s.hash);
                if matches!(s.work, Work::Bench { .. }) {
                    archive_partial(cfg, s)?;
                }
            }
            State::Pending => {
                let _ = writeln!(stages_csv, "{},pending,{},,,", s.name, s.hash);
            }
        }
        states.push(st);
    }
    write_atomic(&dir.join("stages.csv"), stages_csv.as_bytes())?;
    let done = |name: &str| plan.stages.iter().zip(&states).any(|(s, st)| s.name == name && matches!(st, State::Done(_)));
    let walls: Vec<(&Stage, f64)> =
        plan.stages.iter().zip(&states).filter_map(|(s, st)| if let State::Done(r) = st { Some((s, r.wall_s)) } else { None }).collect();
    let spent_h: f64 = walls.iter().map(|w| w.1).sum::<f64>() / 3600.0;

    let mut md = String::new();
    let _ = writeln!(md, "# {}: the paper's experiment at CPU scale\n", cfg.name);
    let _ = writeln!(
        md,
        "Written by `bench experiment {} --out {}` (do not edit: the next run rewrites it). Config hash `{config_hash}`, written by mjdrive `{}`, \
            MuJoCo {}, libtorch {}, on {}.\n",
        crate::store::repo_relative(config_path),
        out.display(),
        crate::provenance::GIT_REVISION,
        crate::sim::MUJOCO_VERSION,
        crate::provenance::libtorch_version(),
        crate::provenance::machine()
    );
    let n_done = states.iter().filter(|s| matches!(s, State::Done(_))).count();
    let complete = n_done == plan.stages.len();
    if !complete {
        let _ = writeln!(
            md,
            "**PARTIAL: {n_done} of {} stages are done** ({spent_h:.1} h of compute so far); the tables show what exists and mark the rest `–`. The \
                same command continues the experiment (see `stages.csv`).\n",
            plan.stages.len()
        );
    }

    // Setup and scale.
    let tc = &plan.train.first().map(|t| t.2.clone());
    let _ = writeln!(md, "## Setup and how it differs from the paper's scale\n");
    let _ = writeln!(md, "| | this experiment | the paper |\n|---|---|---|");
    let _ = writeln!(
        md,
        "| training data | {} h of expert driving with noise injection, Town 1, weathers {:?}, {} cars, {} pedestrians, seed {} | {PAPER_HOURS} h, \
            Town 1, the same four weathers |",
        cfg.data.hours, cfg.data.weathers, cfg.data.vehicles, cfg.data.pedestrians, cfg.data.seed
    );
    if let Some(t) = tc {
        let _ = writeln!(
            md,
            "| training per model | {} iterations of batch {} ({:.0}k samples, {:.2}% of the paper's), lr {} halved every {} | {}k iterations of \
                batch {PAPER_BATCH} |",
            t.iters,
            t.batch,
            (t.iters as f64 * t.batch as f64) / 1000.0,
            100.0 * (t.iters as f64 * t.batch as f64) / (PAPER_ITERS as f64 * PAPER_BATCH as f64),
            t.lr,
            t.lr_halve_every,
            PAPER_ITERS / 1000
        );
        if t.skip_waiting {
            let _ = writeln!(
                md,
                "| training rows | all but those where the expert stands still (below {} m/s) with the brake held: waiting at lights and behind \
                    traffic (`skip_waiting`) | all |",
                crate::dataset::WAITING_SPEED
            );
        }
        if let Some(d) = &t.driving {
            let _ = writeln!(
                md,
                "| model selection (V_P) | every {} iterations, {} {} episodes per validation set | every 100k iterations, {PAPER_VP_EPISODES} \
                    episodes per set |",
                t.validate_every, d.episodes, d.task
            );
        }
    }
    let _ = writeln!(
        md,
        "| training runs per model | {} (the best V_P is benchmarked) | {PAPER_RUNS} (the best is benchmarked) |",
        cfg.train.runs
    );
    let max_rep = cfg.benchmark.iter().map(|b| b.repeats).max().unwrap_or(0);
    let _ = writeln!(md, "| benchmark repeats | up to {max_rep} per condition (see each table for how many are done) | {PAPER_REPEATS} |");
    if let Some(d) = &plan.depth {
        let _ = writeln!(
            md,
            "| depth estimator | our `unet-s` (401k parameters), {} iterations of batch {}, L1 on log depth | not specified beyond \"a monocular \
                depth network trained on the training set\" |",
            d.iters, d.batch
        );
    }
    let _ = writeln!(
        md,
        "| simulator | mjdrive (MuJoCo 3.17.0), suite `{}` (fingerprint {}), shadows {} | CARLA 0.8 |",
        suite.version,
        suite.fingerprint(),
        if cfg.shadows { "on" } else { "off" }
    );
    let _ = writeln!(md);

    // Stage table with costs.
    // Stages finished on more than one machine get a machine column: wall times compare
    // only within one, and a learned driver's episodes are reproducible only on the
    // same CPU kind.
    let machines = unique(states.iter().filter_map(|st| if let State::Done(r) = st { Some(r.machine.clone()) } else { None }));
    let several = machines.len() > 1;
    let drove = drives(plan, &states, dir, &machines)?;
    let drove_words = |m: &str, c: &str, restart: bool, only: Option<&[u32]>| drive_words(&drove, m, c, restart, only, machines.len());
    let machine_cell = |cell: &str| if several { format!(" {cell} |") } else { String::new() };
    let _ = writeln!(
        md,
        "## Stages\n\n| stage | state | wall time | hash |{}\n|---|---|---|---|{}",
        machine_cell("machine"),
        machine_cell("---")
    );
    for (s, st) in plan.stages.iter().zip(&states) {
        let (label, wall, machine) = match st {
            State::Done(r) => (
                "done".to_string(),
                format!("{:.1} min", r.wall_s / 60.0),
                machine_number(machines.as_slice(), &r.machine).map_or(String::new(), |n| n.to_string()),
            ),
            State::Started => (
                match super::plan::bench_progress(cfg, s)? {
                    Some((done, total)) => format!("started ({done} of {total} episodes)"),
                    None => "started".into(),
                },
                String::new(),
                String::new(),
            ),
            State::Pending => ("pending".into(), String::new(), String::new()),
        };
        let _ = writeln!(md, "| `{}` | {label} | {wall} | `{}` |{}", s.name, s.hash, machine_cell(&machine));
    }
    let _ = writeln!(md);
    if several {
        let _ = writeln!(
            md,
            "Machines: {}. The simulator, the renderer and the expert give the same episodes on the machines seen so far (the expert's golden \
                slices pass on each, and the collected data deflate to the same byte count); a learned driver does not, since libtorch's \
                kernels differ by CPU and the closed loop amplifies the last bit (README, \"The benchmark\"), so a learned driver's \
                benchmark stage is reproducible on its own machine's CPU kind. A model trained on one machine and benchmarked on another is \
                still scored under the same rules.\n",
            machines.iter().enumerate().map(|(i, m)| format!("{} = {m}", i + 1)).collect::<Vec<_>>().join("; ")
        );
    }
    let left: Vec<(&Work, f64)> = plan
        .stages
        .iter()
        .zip(&states)
        .filter(|(_, st)| !matches!(st, State::Done(_)))
        .map(|(s, st)| (&s.work, if matches!(st, State::Started) { super::plan::spent(s) } else { 0.0 }))
        .collect();
    let done_walls: Vec<(&Work, f64)> = walls.iter().map(|(s, w)| (&s.work, *w)).collect();
    let (left_h, unpriced) = price_left(&left, &done_walls, suite.tasks.len());
    if !complete && unpriced == left.len() {
        // Nothing to price by yet: "about 0.0 h" would read as "almost done".
        let _ = writeln!(
            md,
            "Left: {} stages, none of a kind already measured (no estimate until a stage of each kind is done).\n",
            plan.stages.len() - n_done
        );
    } else if !complete {
        let _ = writeln!(
            md,
            "Left: {} stages, about {left_h:.1} h at the mean cost of finished stages of the same kind (a benchmark: of the same driver kind and \
                condition where one is done; a stage of one task: of that task, else its share of a whole run), less what a started one has \
                spent{}.\n",
            plan.stages.len() - n_done,
            if unpriced > 0 { format!(", plus {unpriced} of a kind not yet measured") } else { String::new() }
        );
    }

    tables::table_ii(&mut md, cfg, out, &paper_vp, &done);

    // Table III: success per condition and task.
    let conditions: Vec<String> = unique(cfg.benchmark.iter().map(|b| b.condition.clone()));
    let models_of =
        |c: &str| -> Vec<String> { unique(cfg.benchmark.iter().filter(|b| b.condition == c).flat_map(|b| b.models.iter().cloned())) };
    let mut pooled_all: BTreeMap<(String, String), Pooled> = BTreeMap::new();
    for c in &conditions {
        for m in models_of(c) {
            if let Some(p) = pooled(&m, c, false, None, plan)? {
                pooled_all.insert((m.clone(), c.clone()), p);
            }
        }
    }
    let _ = writeln!(md, "## Table III: success rate (%) per task and condition\n");
    let _ = writeln!(
        md,
        "Ours: mean ± standard deviation over the benchmark repeats done (no ± with one repeat); paper: mean ± std over its three runs. Each cell \
            of ours is the suite's pairs of one task times the condition's weathers per repeat (the count is under each condition), so one \
            run has a binomial standard error of up to 50/sqrt(n) points per task if its episodes are independent draws (for a driver that \
            drives a pair alike in every weather they are not: see Success per weather).\n"
    );
    for c in &conditions {
        let _ = writeln!(md, "### {c}\n");
        let per_cell = models_of(c)
            .iter()
            .filter_map(|m| pooled_all.get(&(m.clone(), c.clone())))
            .flat_map(|p| p.tasks.iter().map(|t| t.episodes / p.repeats.len().max(1)))
            .max();
        if let Some(n) = per_cell.filter(|&n| n > 0) {
            let _ = writeln!(
                md,
                "{} per task and repeat: one run's binomial standard error is up to {:.0} points per task.\n",
                count(n, "episode"),
                50.0 / (n as f64).sqrt()
            );
        }
        let _ = writeln!(
            md,
            "| model | repeats | {} | all tasks |\n|---|---|{}---|",
            Task::ALL.iter().map(|t| t.name()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(Task::ALL.len())
        );
        for m in models_of(c) {
            let pn = paper_name(&m);
            let p = pooled_all.get(&(m.clone(), c.clone()));
            let reps = p.map_or(0, |p| p.repeats.len());
            let cells: Vec<String> = Task::ALL
                .iter()
                .map(|&t| {
                    let ours = cell(p.and_then(|p| p.task(t)).map(|x| (x.success_rate, x.success_std)), reps);
                    match paper.get(&(c.clone(), t.name().to_string(), pn.clone())) {
                        Some((a, b)) => format!("{ours} (paper {a:.1} ± {b:.1})"),
                        None => ours,
                    }
                })
                .collect();
            let all = p.map_or("–".into(), |p| format!("{:.1}", p.overall().0));
            let _ = writeln!(md, "| {pn} | {reps} | {} | {all} |", cells.join(" | "));
        }
        let _ = writeln!(md);
        let mixed: Vec<String> = models_of(c)
            .iter()
            .filter(|m| drive_kinds(&drove, m, c, false, None).len() > 1)
            .map(|m| format!("{}: {}", paper_name(m), drove_words(m, c, false, None)))
            .collect();
        if !mixed.is_empty() {
            let _ = writeln!(
                md,
                "Repeats driven from different copies of the weights or on different CPU kinds, so their spread holds the rounding and kernel \
                    differences as well as the traffic's: {}.\n",
                mixed.join("; ")
            );
        }
    }

    let by_weather: Vec<WeatherRow> = conditions
        .iter()
        .flat_map(|c| {
            models_of(c)
                .into_iter()
                .filter_map(|m| pooled_all.get(&(m.clone(), c.clone())).map(|p| (c.clone(), paper_name(&m), &p.per_weather)))
        })
        .collect();
    md.push_str(&weather_table(&by_weather));
    let mut repeated = vec![];
    for c in &conditions {
        for m in models_of(c) {
            if let Some(p) = pooled_all.get(&(m.clone(), c.clone())).filter(|p| p.alike > 0) {
                repeated.push(format!("{} in {c}, {} of {}", paper_name(&m), p.alike, p.episodes));
            }
        }
    }
    if !repeated.is_empty() {
        let _ = writeln!(
            md,
            "Episodes that repeat another of the same task and pair bit for bit (ending, frames, km, route covered and events), in another weather \
                or repeat: {}. A driver whose input does not show the weather (depth, segmentation) drives a pair alike in every weather \
                when nothing else moves (the tasks without traffic), so its rates are equal across weathers by construction, not by \
                robustness; repeats differ only in light phases and traffic, which a driver that cannot see a light's colour does not react \
                to; the others repeat a drive where they stall the same way from the start. The discussion's standard errors take the pair, \
                not the episode, as the unit (`clustered_se`).\n",
            repeated.join("; ")
        );
    }

    // Table IV: infractions, new town and weather, dynamic navigation.
    let headline = cfg.benchmark.first().map(|b| b.condition.clone()).unwrap_or_default();
    let _ = writeln!(md, "## Table IV: km per infraction, {headline}, navigation with dynamic obstacles\n");
    let _ = writeln!(
        md,
        "Ours pooled over the repeats done (\"> X\": none in X km); paper: mean ± std (`configs/paper/infractions_new_town_weather_dynamic.csv`). \
            The paper's table has the two incursions and km driven; our collisions are listed as well.\n"
    );
    let t4: Vec<String> = models_of(&headline).into_iter().filter(|m| ["rgb", "d", "ef", EXPERT].contains(&m.as_str())).collect();
    let _ =
        writeln!(md, "| metric | {} |\n|---|{}", t4.iter().map(|m| paper_name(m)).collect::<Vec<_>>().join(" | "), "---|".repeat(t4.len()));
    let rows = [
        ("km per sidewalk incursion", Some("sidewalk"), "km_per_sidewalk_incursion"),
        ("km per opposite-lane incursion", Some("opposite_lane"), "km_per_opposite_lane_incursion"),
        ("km per collision with cars", Some("collision_vehicles"), ""),
        ("km per collision with pedestrians", Some("collision_pedestrians"), ""),
        ("km per collision with other objects", Some("collision_other"), ""),
        ("km driven", None, "km_driven"),
    ];
    for (label, kind, pkey) in rows {
        let cells: Vec<String> =
            t4.iter()
                .map(|m| {
                    let ours = pooled_all.get(&(m.clone(), headline.clone())).and_then(|p| p.task(Task::NavigationDynamic)).map_or(
                        "–".into(),
                        |t| match kind {
                            Some(k) => km_cell(t, k),
                            None => format!("{:.2}", t.km_driven),
                        },
                    );
                    let pn = paper_name(m);
                    let pv = paper_km.iter().find(|r| r.get("metric").map(String::as_str) == Some(pkey)).and_then(|r| {
                        Some((r.get(&format!("{pn}_mean"))?.clone(), r.get(&format!("{pn}_std")).cloned().unwrap_or_default()))
                    });
                    match pv {
                        Some((a, b)) if !a.is_empty() => {
                            format!("{ours} (paper {a}{})", if b.is_empty() { String::new() } else { format!(" ± {b}") })
                        }
                        _ => ours,
                    }
                })
                .collect();
        let _ = writeln!(md, "| {label} | {} |", cells.join(" | "));
    }
    let _ = writeln!(md);

    // The restart rule, where the config asks for it.
    // Each row pair is the same repeats, so the same episodes: the protocol's run of an
    // ablation planned at a later repeat (`first_repeat`) is that repeat's alone.
    let mut ablation: Vec<((String, String), Vec<u32>)> = vec![];
    for b in cfg.benchmark.iter().filter(|b| b.avoid_stopping) {
        for m in &b.models {
            let k = (m.clone(), b.condition.clone());
            match ablation.iter_mut().find(|(x, _)| x == &k) {
                Some((_, r)) => r.extend(b.repeat_range().filter(|x| !r.contains(x)).collect::<Vec<_>>()),
                None => ablation.push((k, b.repeat_range().collect())),
            }
        }
    }
    if !ablation.is_empty() {
        let _ = writeln!(md, "## The released agent's restart rule (`avoid_stopping`), an ablation\n");
        let _ = writeln!(
            md,
            "The released CIL agent also had, on by default, a rule the protocol leaves out: below {RESTART_BELOW} m/s, when the speed branch reads \
                more than {RESTART_PREDICTED} m/s from the image, no brake and ({RESTART_TARGET} m/s - speed) / {SPEED_NORM} more throttle \
                (`--avoid-stopping`, README). The same checkpoints on the same episodes (the repeats named), with the protocol's rules only \
                and with the restart rule as well; stalled: episodes that ran out of time with under 10% of the route covered; the \
                difference of the all-task means with two standard errors, pair by pair (`paired_se`).\n"
        );
        let _ = writeln!(
            md,
            "| model | condition | rules | repeats | {} | all tasks | difference (two s.e.) | stalled | route covered \
                |\n|---|---|---|---|{}---|---|---|---|",
            Task::ALL.iter().map(|t| t.name()).collect::<Vec<_>>().join(" | "),
            "---|".repeat(Task::ALL.len())
        );
        let mut unlike = vec![];
        for ((m, c), repeats) in &ablation {
            let rows = [pooled(m, c, false, Some(repeats), plan)?, pooled(m, c, true, Some(repeats), plan)?];
            for (restart, p) in [false, true].into_iter().zip(&rows) {
                let reps =
                    p.as_ref().map_or(String::from("–"), |p| p.repeats.iter().map(|r| format!("r{r}")).collect::<Vec<_>>().join(", "));
                let cells: Vec<String> = Task::ALL
                    .iter()
                    .map(|&t| {
                        cell(
                            p.as_ref().and_then(|p| p.task(t)).map(|x| (x.success_rate, x.success_std)),
                            p.as_ref().map_or(0, |p| p.repeats.len()),
                        )
                    })
                    .collect();
                let (all, stalled, covered) = p.as_ref().map_or(("–".into(), "–".into(), "–".into()), |p| {
                    (format!("{:.1}", p.overall().0), format!("{} of {}", p.stalled, p.episodes), format!("{:.0}%", 100.0 * p.completion))
                });
                let diff = match (restart, &rows) {
                    (true, [Some(a), Some(b)]) if a.repeats == b.repeats => {
                        format!("{:+.1} ({:.1})", b.overall().0 - a.overall().0, 2.0 * paired_se(b, a))
                    }
                    _ => String::new(),
                };
                let _ = writeln!(
                    md,
                    "| {} | {c} | {} | {reps} | {} | {all} | {diff} | {stalled} | {covered} |",
                    paper_name(m),
                    if restart { "+ avoid_stopping" } else { "protocol" },
                    cells.join(" | ")
                );
            }
            if rows.iter().all(Option::is_some) {
                let (mut a, mut b) = (drive_kinds(&drove, m, c, false, Some(repeats)), drive_kinds(&drove, m, c, true, Some(repeats)));
                a.sort();
                b.sort();
                if a != b {
                    unlike.push(format!(
                        "{} in {c} (protocol: {}; + avoid_stopping: {})",
                        paper_name(m),
                        drove_words(m, c, false, Some(repeats)),
                        drove_words(m, c, true, Some(repeats))
                    ));
                }
            }
        }
        let _ = writeln!(md);
        if !unlike.is_empty() {
            let _ = writeln!(
                md,
                "The two rows differ in more than the rule for {}: a difference there holds the copies' rounding or the CPU kinds' kernels as \
                    well.\n",
                prose_list(&unlike)
            );
        }
    }

    tables::table_v(&mut md, plan, &conditions, &pooled_all, &paper);

    // Plots.
    let _ = writeln!(md, "## Plots\n");
    for c in &conditions {
        let ms = models_of(c);
        let series: Vec<crate::chart::ErrorSeries> = ms
            .iter()
            .enumerate()
            .filter_map(|(i, m)| {
                let p = pooled_all.get(&(m.clone(), c.clone()))?;
                Some((paper_name(m), colour(i), Task::ALL.iter().map(|&t| p.task(t).map(|x| (x.success_rate, x.success_std))).collect()))
            })
            .collect();
        if series.is_empty() {
            continue;
        }
        let groups: Vec<String> = Task::ALL.iter().map(|t| t.name().to_string()).collect();
        let img = chart::bars_with_errors(
            &format!("{}: success rate per task (error bars: std over repeats)", c),
            &groups,
            &series,
            "success %",
            100.0,
            (1000, 420),
        )
        .map_err(|e| ExperimentError::Config(e.to_string()))?;
        let f = format!("success-{c}.png");
        chart::save(&img, &dir.join(&f)).map_err(|e| ExperimentError::Config(e.to_string()))?;
        let _ = writeln!(md, "![success, {c}]({f})\n");
    }
    if curves(cfg, out, dir)? {
        let _ = writeln!(
            md,
            "Training curves of the benchmarked run of every model (loss, 20-iteration mean) and its V_P at each validation point:\n\n![training \
                loss](curves-loss.png)\n\n![V_P](curves-vp.png)\n"
        );
    }
    let mut traj = vec![];
    for m in models_of(&headline) {
        let src = out.join("bench").join(&m).join(&headline).join("r0").join("report.png");
        let f = format!("trajectories/{m}.png");
        if src.exists() {
            copy_into(&src, &dir.join(&f))?;
        }
        // A run restored from the report has no report.png; the copy made then stays.
        if dir.join(&f).exists() && done(&format!("bench/{m}/{headline}/r0")) {
            traj.push(format!("[{}]({f})", paper_name(&m)));
        }
    }
    if !traj.is_empty() {
        let _ = writeln!(
            md,
            "Every trajectory of the first {headline} repeat per model (blue: success, grey: not, with events): {}.\n",
            traj.join(", ")
        );
    }

    let kept = keep_models(cfg, out, dir)?;
    if !kept.is_empty() {
        let _ = writeln!(
            md,
            "## Models kept with the report

{}
",
            kept.join("\n")
        );
    }

    // Discussion, from the numbers.
    let _ = writeln!(md, "## Discussion\n");
    let _ = writeln!(md, "{}", discussion(&headline, &pooled_all, &paper));
    let overall: BTreeMap<(String, String), (f64, f64)> = pooled_all.iter().map(|(k, p)| (k.clone(), p.overall())).collect();
    let runs: BTreeMap<(String, String), String> =
        pooled_all.keys().map(|(m, c)| ((m.clone(), c.clone()), drove_words(m, c, false, None))).collect();
    let _ = write!(md, "{}", generalisation(&headline, &overall, &runs, &paper));
    let _ = writeln!(md, "### What the CPU scale may hide\n");
    let _ = writeln!(
        md,
        "- The models saw {:.1}% of the paper's training samples and {:.0}% of its driving hours; the paper's gaps between fusion schemes may only \
            open with more data and iterations, and under-trained models rank by how fast they learn, not by what they can learn.",
        tc.as_ref().map_or(0.0, |t| 100.0 * (t.iters as f64 * t.batch as f64) / (PAPER_ITERS as f64 * PAPER_BATCH as f64)),
        100.0 * cfg.data.hours / PAPER_HOURS
    );
    let _ = writeln!(
        md,
        "- One training run per model (the paper keeps the best of {PAPER_RUNS}): the run-to-run spread of training, which the paper's Table II \
            shows is large (RGB 36-48, EF 71-91), is not sampled, so a ranking can flip with the seed alone."
    );
    if let Some(t) = tc.as_ref().filter(|t| t.lr_halve_every * 4 < t.iters) {
        let _ = writeln!(
            md,
            "- The learning rate is halved every {} iterations, the paper's schedule compressed with the iterations: only the first {} of {} \
                iterations run at a quarter of the initial rate or more (the paper: 100k of 500k), so the models get few effective updates; \
                a slower decay is the first thing to try at this scale.",
            t.lr_halve_every,
            2 * t.lr_halve_every,
            t.iters
        );
    }
    if tc.as_ref().is_some_and(|t| t.skip_waiting) {
        let _ = writeln!(
            md,
            "- The training rows leave out the expert waiting at a standstill (`skip_waiting`). At this scale a network that cannot yet read a red \
                light or the car ahead learns from those rows that standing still means braking, and then never pulls away from its start \
                (the inertia problem of Codevilla et al., 2019). Our drivers learn to stop only from the rows where the expert slows down, \
                not from those where it waits; where that shows, it is in the collisions of Table IV, since CoRL 2017 success does not \
                depend on obeying lights."
        );
        // What the rule was meant to prevent, measured: the stalls that remain.
        let learned: Vec<&Pooled> = pooled_all.iter().filter(|((m, c), _)| c == &headline && m != EXPERT).map(|(_, p)| p).collect();
        if !learned.is_empty() {
            let (stalled, episodes) = learned.iter().fold((0, 0), |(s, e), p| (s + p.stalled, e + p.episodes));
            if stalled > 0 {
                let _ = writeln!(
                    md,
                    "  Leaving those rows out did not stop the stalls: the learned drivers stall (time out under 10% of the route) in {stalled} of \
                        their {episodes} {headline} episodes."
                );
            } else {
                let _ = writeln!(
                    md,
                    "  With those rows left out, the learned drivers stall (time out under 10% of the route) in none of their {episodes} {headline} \
                        episodes."
                );
            }
        }
    }
    if let Some(t) = tc.as_ref().filter(|t| t.lr != PAPER_LR) {
        let _ = writeln!(md, "- The learning rate is {} instead of the paper's {PAPER_LR:e}, chosen for the short run.", t.lr);
    }
    if tc.as_ref().is_some_and(|t| t.skip_waiting || t.lr != PAPER_LR) {
        let _ = writeln!(
            md,
            "  The measurements behind these changes are in the comments of the training config, `{}`.",
            cfg.train.config.display()
        );
    }
    let _ = writeln!(
        md,
        "- V_P is scored on a few one-turn episodes per set instead of 25 navigation episodes, so the selected checkpoint is a noisier choice."
    );
    let _ = writeln!(
        md,
        "- Benchmark repeats differ only in traffic-light phases and traffic (the simulator is deterministic), so their spread is smaller than \
            CARLA's run-to-run spread.\n"
    );
    if dir.join(ATTEMPTS).exists() {
        let _ = writeln!(
            md,
            "Earlier attempts and the checks behind the training config are in [`{ATTEMPTS}`]({ATTEMPTS}) (written by hand).\n"
        );
    }
    let _ = writeln!(md, "## Provenance\n");
    let _ = writeln!(
        md,
        "- `experiment.toml`: the config (hash `{config_hash}`); `stages.csv`: every stage's key hash, wall time, git revision and machine; \
            `<stage>/stage.json`: the full key of each finished stage."
    );
    let _ = writeln!(
        md,
        "- `bench/<model>/<condition>/r<k>/results.json`: each benchmark run's results with its provenance (git revision, suite fingerprint, \
            MuJoCo, libtorch, machine, model file hashes); the frame logs stay in the experiment folder."
    );
    let _ = writeln!(
        md,
        "- `train/<model>/run<k>/`: `model.json` (variant, config, data), `log.csv`, `validation.csv`, `best.json`, `loss.png`; `data/`: \
            `collect.json` and `stats.json`; `depth/`: the estimator's log and evaluation."
    );
    let carried = carried_stages(plan)?;
    if !carried.is_empty() {
        let list: Vec<&str> = carried.iter().map(|c| c.text.as_str()).collect();
        let mixed: Vec<String> = carried.iter().filter(|c| c.mixed).map(|c| format!("`{}`", c.stage)).collect();
        let kinds = if mixed.is_empty() {
            "each was carried between machines of one CPU kind".to_string()
        } else {
            format!(
                "{} mixed CPU kinds, and a learned driver's episodes depend on the kind (README, \"The benchmark\"), so such a run is not what one \
                    machine would have driven, though every episode in it is scored under the same rules",
                prose_list(&mixed)
            )
        };
        let _ = writeln!(
            md,
            "- Stages finished after a machine was cut off mid-stage (a session's end), from the episodes it had finished, kept in the report \
                (`partial/`) and carried to the next machine: {}; the stage table names the machine that finished each. Every episode is \
                seeded by itself, so on one CPU kind the carried episodes are those the finishing machine would have driven; {kinds}. Their \
                frame logs stayed on the lost machine, so these runs' trajectory pages lack the carried episodes.",
            list.join("; ")
        );
    }
    if dir.join("partial").exists() {
        let _ = writeln!(
            md,
            "- `partial/<stage>/`: the finished episodes of a benchmark stage still running when this report was written, which `bench experiment` \
                carries to a machine without the experiment folder."
        );
    }
    let half: Vec<String> = drove.iter().filter(|d| d.half).map(|d| format!("`{}`", d.stage)).collect();
    if !half.is_empty() {
        let _ = writeln!(
            md,
            "- Weights: each benchmark of a trained model drove its training run's float32 `best.ot`, except {}, which drove the half-precision \
                copy kept in `models/` (restored on a machine without the training folder, `experiment::restore`). The two copies round the \
                network's outputs differently and the closed loop amplifies that, so such a run differs from one of the float32 checkpoint \
                by more than its traffic. The FNV-1a of the file each run drove is in its `results.json`.",
            prose_list(&half)
        );
    }
    write_atomic(&dir.join("README.md"), md.as_bytes())?;
    Ok(())
}

/// Hours left for the unfinished stages `left` (each with the wall seconds it has spent
/// so far), and how many of them no finished stage prices. Each is priced at the mean
/// wall time of the finished stages of its most specific cost class that has one: a
/// benchmark by who drives (the expert or a network) and condition, since a condition's
/// routes and a stalling network's timeouts set its length, then by who drives alone.
/// A benchmark of some of the suite's `tasks` (a stage per task) is priced first by the
/// finished ones of the same tasks, else at its share of a whole run (the finished
/// runs of the coarser class counted at their whole-run cost).
fn price_left(left: &[(&Work, f64)], done: &[(&Work, f64)], tasks: usize) -> (f64, usize) {
    // A stage's cost classes, each with the share of that class's unit the stage is.
    let classes = |w: &Work| -> Vec<(String, f64)> {
        match w {
            Work::Bench { model, condition, tasks: some, .. } => {
                let who = if model == EXPERT { "bench-expert" } else { "bench-learned" };
                let share = some.as_ref().map_or(1.0, |t| t.len() as f64 / tasks.max(1) as f64);
                let mut v = vec![];
                if let Some(t) = some {
                    v.push((format!("{who}/{condition}/{}", t.join("+")), 1.0));
                }
                v.push((format!("{who}/{condition}"), share));
                v.push((who.to_string(), share));
                v
            }
            w => vec![(kind(w).to_string(), 1.0)],
        }
    };
    let mut hours = 0.0;
    let mut unpriced = 0;
    for (w, spent) in left {
        let price = classes(w).iter().find_map(|(c, share)| {
            let same: Vec<f64> =
                done.iter().filter_map(|(x, wall)| classes(x).into_iter().find(|(xc, _)| xc == c).map(|(_, s)| wall / s)).collect();
            (!same.is_empty()).then(|| share * same.iter().sum::<f64>() / same.len() as f64)
        });
        match price {
            Some(m) => hours += (m - spent).max(0.0) / 3600.0,
            None => unpriced += 1,
        }
    }
    (hours, unpriced)
}

#[cfg(test)]
mod tests {
    use super::discussion::generalisation;
    use super::drives::{Drive, drive_kinds, drive_words};
    use super::price_left;
    use super::stats::{alike, clustered_se, difference_se, pair_terms};
    use super::tables::weather_table;
    use super::words::prose_list;
    use crate::bench::runner::EpisodeRecord;
    use crate::bench::suite::Task;
    use crate::experiment::Work;
    use std::collections::BTreeMap;

    #[test]
    fn the_loss_from_training_to_new_town_weather_is_set_beside_the_papers() {
        let mut ours = BTreeMap::new();
        for (m, tr, nt) in [("ef", 60.0, 23.0), ("rgb", 50.0, 31.0), ("d", 10.0, 0.0), ("expert", 100.0, 100.0), ("ss", 70.0, 27.0)] {
            ours.insert((m.to_string(), "training".to_string()), (tr, 3.0));
            ours.insert((m.to_string(), "new-town-weather".to_string()), (nt, 4.0));
        }
        // SS only in the headline: no row, as it has nothing to lose from.
        ours.remove(&("ss".to_string(), "training".to_string()));
        let mut paper = BTreeMap::new();
        for (m, tr, nt) in [("EF", 94.0, 90.0), ("RGB", 90.0, 60.0), ("D", 88.0, 80.0)] {
            for t in mjdrive_tasks() {
                paper.insert(("training".to_string(), t.to_string(), m.to_string()), (tr, 1.0));
                paper.insert(("new-town-weather".to_string(), t.to_string(), m.to_string()), (nt, 1.0));
            }
        }
        let s = generalisation("new-town-weather", &ours, &BTreeMap::new(), &paper);
        assert!(s.contains("**From training to new-town-weather**"), "{s}");
        assert!(s.contains("| EF | 60.0 | 23.0 | 37.0 (10.0) | 94.0 | 90.0 | 4.0 |"), "{s}");
        assert!(s.contains("| RGB | 50.0 | 31.0 | 19.0 (10.0) | 90.0 | 60.0 | 30.0 |"), "{s}");
        assert!(s.contains("| D | 10.0 | 0.0 | 10.0 (10.0) |"), "{s}");
        assert!(!s.contains("| SS |") && !s.contains("| Expert |"), "{s}");
        assert!(s.contains("Ours: EF loses the most, D the least; the paper's: RGB the most, EF the least (not the same)"), "{s}");
        // Nothing in a second condition: nothing to say.
        ours.retain(|(_, c), _| c == "new-town-weather");
        assert_eq!(generalisation("new-town-weather", &ours, &BTreeMap::new(), &paper), "");
    }

    fn mjdrive_tasks() -> Vec<&'static str> {
        crate::bench::suite::Task::ALL.iter().map(|t| t.name()).collect()
    }

    #[test]
    fn a_list_of_stages_reads_as_a_sentence() {
        let l = |v: &[&str]| prose_list(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(l(&[]), "");
        assert_eq!(l(&["`a`"]), "`a`");
        assert_eq!(l(&["`a`", "`b`"]), "`a` and `b`");
        assert_eq!(l(&["`a`", "`b`", "`c`"]), "`a`, `b` and `c`");
    }

    #[test]
    fn what_is_left_is_priced_by_the_same_driver_kind_and_condition() {
        let bench = |model: &str, condition: &str| Work::Bench {
            model: model.into(),
            condition: condition.into(),
            repeat: 0,
            tasks: None,
            episodes_limit: None,
            avoid_stopping: false,
        };
        let train = Work::Train { model: "rgb".into(), run: 0 };
        let (nw_ef, nw_rgb, tr_rgb, tr_expert) =
            (bench("ef", "new-town-weather"), bench("rgb", "new-town-weather"), bench("rgb", "training"), bench("expert", "training"));
        let done = [(&nw_ef, 1800.0), (&nw_rgb, 3600.0), (&tr_rgb, 3.0 * 3600.0), (&tr_expert, 360.0), (&train, 7200.0)];
        let (d_nw, d_tr, d_nt, expert_nw, collect) = (
            bench("d", "new-town-weather"),
            bench("d", "training"),
            bench("d", "new-town"),
            bench("expert", "new-town-weather"),
            Work::Collect,
        );
        // A network's benchmark in a measured condition: that condition's mean.
        assert_eq!(price_left(&[(&d_nw, 0.0)], &done, 4), (0.75, 0));
        assert_eq!(price_left(&[(&d_tr, 0.0)], &done, 4), (3.0, 0));
        // Started: less what it has spent, never below nothing.
        assert_eq!(price_left(&[(&d_tr, 3600.0)], &done, 4), (2.0, 0));
        assert_eq!(price_left(&[(&d_tr, 4.0 * 3600.0)], &done, 4), (0.0, 0));
        // An unmeasured condition: every network benchmark's mean; the expert apart.
        assert_eq!(price_left(&[(&d_nt, 0.0)], &done, 4), ((1800.0 + 3600.0 + 3.0 * 3600.0) / 3.0 / 3600.0, 0));
        assert_eq!(price_left(&[(&expert_nw, 0.0)], &done, 4), (0.1, 0));
        assert_eq!(price_left(&[(&train, 0.0), (&collect, 0.0)], &done, 4), (2.0, 1));
        // A stage of one task: a quarter of a whole run of its kind and condition, until
        // a stage of the same task is done; a finished one counts in the coarser classes
        // at its whole-run equivalent (its wall time over its share).
        let piece = |task: &str| Work::Bench {
            model: "ef".into(),
            condition: "training".into(),
            repeat: 0,
            tasks: Some(vec![task.into()]),
            episodes_limit: None,
            avoid_stopping: false,
        };
        let (straight, navigation) = (piece("straight"), piece("navigation"));
        assert_eq!(price_left(&[(&straight, 0.0), (&navigation, 0.0)], &done, 4), (1.5, 0));
        let with_piece = [(&tr_rgb, 3.0 * 3600.0), (&straight, 900.0)];
        assert_eq!(price_left(&[(&straight, 0.0)], &with_piece, 4), (0.25, 0));
        assert_eq!(price_left(&[(&navigation, 0.0)], &with_piece, 4), ((3.0 * 3600.0 + 4.0 * 900.0) / 2.0 / 4.0 / 3600.0, 0));
        assert_eq!(price_left(&[(&d_tr, 0.0)], &with_piece, 4), ((3.0 * 3600.0 + 4.0 * 900.0) / 2.0 / 3600.0, 0));
    }

    /// An episode record as `episodes.jsonl` has it; `moved` sets the drive's km.
    fn record(task: Task, weather: u32, pair: usize, success: bool, moved: f64) -> EpisodeRecord {
        serde_json::from_value(serde_json::json!({
            "index": 0, "id": {"condition": "training", "task": task, "weather": weather, "pair": pair, "repeat": 0},
            "town": "town1", "seed": weather * 100 + pair as u32, "success": success, "ending": if success { "success" } else { "timeout" },
            "route_length": 150.0, "time_budget": 60.0, "duration": 60.0, "frames": 600, "km": moved, "completion": moved * 6.0,
            "events": {"sidewalk": 0, "opposite_lane": 0, "collision_other": 0, "collision_vehicles": 0, "collision_pedestrians": 0},
            "clamped_controls": 0, "replans": 0, "placed": {"vehicles": 0, "pedestrians": 0}
        }))
        .unwrap()
    }

    #[test]
    fn the_standard_error_takes_the_pair_not_the_episode_as_the_unit() {
        // A driver that drives each of 25 pairs alike in both weathers (D without
        // traffic): 50 episodes, 25 draws. Its error is that of 25 episodes.
        let twice: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [4, 14].map(|w| record(Task::Straight, w, p, p < 10, 0.01 * p as f64))).collect();
        let (p, n) = (0.4_f64, 25.0);
        assert!((clustered_se(&twice) - (p * (1.0 - p) / n * n / (n - 1.0)).sqrt()).abs() < 1e-12, "{}", clustered_se(&twice));
        assert!(clustered_se(&twice) > (p * (1.0 - p) / 50.0_f64).sqrt());
        assert_eq!(alike(&twice), 25);
        // The same rate from 50 different drives: no episode repeats another.
        let apart: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [4, 14].map(|w| record(Task::Straight, w, p, p < 10, 0.01 * p as f64 + f64::from(w)))).collect();
        assert_eq!(alike(&apart), 0);
        // Tasks are strata: every straight drive succeeds and every one-turn one fails, so
        // the all-task mean (50%) has no spread over episodes, where the pooled binomial
        // error would say 5 points.
        let strata: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [record(Task::Straight, 4, p, true, 0.1), record(Task::OneTurn, 4, p, false, 0.01 * p as f64)]).collect();
        assert!(clustered_se(&strata) < 1e-12, "{}", clustered_se(&strata));
        // The two navigation tasks share their pairs: a pair driven alike in both counts
        // once, as a pair driven twice alike in one task does.
        let nav: Vec<EpisodeRecord> =
            (0..25).flat_map(|p| [Task::Navigation, Task::NavigationDynamic].map(|t| record(t, 4, p, p < 10, 0.01 * p as f64))).collect();
        let nav_once: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Navigation, 4, p, p < 10, 0.0)).collect();
        assert!((clustered_se(&nav) - clustered_se(&nav_once)).abs() < 1e-12, "{} {}", clustered_se(&nav), clustered_se(&nav_once));
        // One pair: no spread over pairs to estimate; the per-task binomial error.
        assert_eq!(clustered_se(&[record(Task::Straight, 4, 0, true, 0.1)]), 0.0);
        assert!(
            (clustered_se(&[record(Task::Straight, 4, 0, true, 0.1), record(Task::Straight, 14, 0, false, 0.0)]) - 0.5 / 2.0_f64.sqrt())
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn success_is_tabled_per_weather_so_one_failing_weather_shows() {
        let rgb_tr = BTreeMap::from([(1, (100, 28)), (3, (100, 29)), (6, (100, 11)), (8, (100, 28))]);
        let expert_tr = BTreeMap::from([(1, (100, 100)), (3, (100, 100)), (6, (100, 100)), (8, (100, 100))]);
        let rgb_nw = BTreeMap::from([(4, (100, 34)), (14, (100, 28))]);
        let d_nw = BTreeMap::from([(4, (100, 0))]);
        let rows = vec![
            ("training".to_string(), "Expert".to_string(), &expert_tr),
            ("training".to_string(), "RGB".to_string(), &rgb_tr),
            ("new-town-weather".to_string(), "RGB".to_string(), &rgb_nw),
            ("new-town-weather".to_string(), "D".to_string(), &d_nw),
        ];
        let s = weather_table(&rows);
        assert!(
            s.contains("| training | 1 clear noon | 3 clear after rain | 6 heavy rain noon | 8 clear sunset |\n|---|---|---|---|---|"),
            "{s}"
        );
        assert!(s.contains("| RGB | 28.0 (28 of 100) | 29.0 (29 of 100) | 11.0 (11 of 100) | 28.0 (28 of 100) |"), "{s}");
        assert!(s.contains("| Expert | 100.0 (100 of 100) |"), "{s}");
        // The conditions in their first order; a weather a model has no episodes in: a dash.
        assert!(s.find("| training |") < s.find("| new-town-weather |"), "{s}");
        assert!(s.contains("| new-town-weather | 4 wet cloudy noon | 14 soft rainy sunset |"), "{s}");
        assert!(s.contains("| D | 0.0 (0 of 100) | – |"), "{s}");
        assert_eq!(weather_table(&[]), "");
    }

    #[test]
    fn a_difference_between_models_on_the_same_pairs_takes_its_error_pair_by_pair() {
        // Two models that both succeed on pairs 0-9 of 25 and fail on the rest: each has
        // an error of its own, but what a pair makes easy for one it makes easy for the
        // other, so their difference (0) has none.
        let a: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 4, p, p < 10, 0.01 * p as f64)).collect();
        let b: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 14, p, p < 10, 0.02 * p as f64)).collect();
        assert!(clustered_se(&a) > 0.05);
        assert_eq!(difference_se(&pair_terms(&a), &pair_terms(&b)), Some(0.0));
        // One pair apart: the error of one pair's difference, not of two models' spreads.
        let c: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 14, p, p < 11, 0.0)).collect();
        let d = difference_se(&pair_terms(&a), &pair_terms(&c)).unwrap();
        let (mean, n) = (1.0 / 25.0, 25.0_f64);
        let by_hand = (n / (n - 1.0) * ((1.0 / n - mean / n).powi(2) + 24.0 * (mean / n).powi(2))).sqrt();
        assert!((d - by_hand).abs() < 1e-12 && d < clustered_se(&a).hypot(clustered_se(&c)) / 3.0, "{d} {by_hand}");
        // Other pairs (another town's): nothing to pair.
        let other: Vec<EpisodeRecord> = (0..25).map(|p| record(Task::Straight, 1, p + 100, p < 10, 0.0)).collect();
        assert_eq!(difference_se(&pair_terms(&a), &pair_terms(&other)), None);
    }

    fn drive(model: &str, condition: &str, repeat: u32, restart: bool, half: bool, machine: usize) -> Drive {
        Drive {
            stage: format!("bench/{model}/{condition}/r{repeat}"),
            model: model.into(),
            condition: condition.into(),
            repeat,
            restart,
            half,
            machine,
        }
    }

    #[test]
    fn runs_driven_from_another_copy_of_the_weights_or_machine_are_named_beside_a_comparison() {
        let drives = [
            drive("rgb", "new-town-weather", 0, false, false, 2),
            drive("rgb", "new-town-weather", 1, false, true, 3),
            drive("rgb", "training", 0, false, true, 3),
            drive("rgb", "new-town-weather", 1, true, true, 3),
        ];
        assert_eq!(drive_words(&drives, "rgb", "training", false, None, 3), "the half-precision copy on machine 3");
        assert_eq!(
            drive_words(&drives, "rgb", "new-town-weather", false, None, 3),
            "r0 the float32 checkpoint on machine 2, r1 the half-precision copy on machine 3"
        );
        // The ablation's repeat alone: the same copy and machine as the rule's run.
        assert_eq!(
            drive_words(&drives, "rgb", "new-town-weather", false, Some(&[1]), 3),
            drive_words(&drives, "rgb", "new-town-weather", true, Some(&[1]), 3)
        );
        assert_eq!(drive_kinds(&drives, "rgb", "new-town-weather", false, None).len(), 2);
        // One machine in the stage table: it goes unsaid; nothing driven: nothing said.
        assert_eq!(drive_words(&drives, "rgb", "training", false, None, 1), "the half-precision copy");
        assert_eq!(drive_words(&drives, "d", "training", false, None, 3), "");
        // Beside the loss from training to the headline, where the two columns differ.
        let mut ours = BTreeMap::new();
        let mut runs = BTreeMap::new();
        for (m, c) in [("rgb", "training"), ("rgb", "new-town-weather"), ("d", "training"), ("d", "new-town-weather")] {
            ours.insert((m.to_string(), c.to_string()), (20.0, 2.0));
            runs.insert(
                (m.to_string(), c.to_string()),
                if m == "rgb" { drive_words(&drives, m, c, false, None, 3) } else { "the float32 checkpoint on machine 1".to_string() },
            );
        }
        let s = generalisation("new-town-weather", &ours, &runs, &BTreeMap::new());
        assert!(
            s.contains(
                "differ in more than the town and weather for RGB (training: the half-precision copy on machine 3; new-town-weather: r0 \
            the float32 checkpoint on machine 2, r1 the half-precision copy on machine 3)"
            ),
            "{s}"
        );
        assert!(!s.contains("D (training"), "{s}");
        let same: BTreeMap<_, _> = runs.keys().map(|k| (k.clone(), "the float32 checkpoint".to_string())).collect();
        assert!(!generalisation("new-town-weather", &ours, &same, &BTreeMap::new()).contains("differ in more than"));
    }
}
