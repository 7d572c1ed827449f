//! Model selection by driving (protocol section 8): a checkpoint drives the three
//! validation sets through the benchmark runner and is scored by
//! V_P = 0.25 V_w + 0.25 V_t + 0.50 V_wt, the success rates (%) of
//!   V_w   Town 1 in soft rainy sunset (a weather not in the training data),
//!   V_t   Town 2 in clear noon (a town not in the training data),
//!   V_wt  Town 2 in soft rainy sunset (neither).
//! Each set is an ordinary run folder under `MODEL/validation/iter_N/SET/` (run.json,
//! episodes.jsonl, results.json, README), so it resumes after a kill and can be read
//! with `bench report`. The episodes are the suite's pairs of one task in that condition
//! and weather, the first `episodes` of them. The suite is `configs/validation.toml`
//! (the benchmark's conditions and rules on pairs drawn with another seed, under its own
//! version, so other episode seeds too): selection never drives an episode the
//! benchmark scores. (The finished `paper-cpu` experiment selected on `corl2017`'s
//! new-town-weather one-turn pairs 0-4, five of the episodes it then scored.)

use super::report;
use super::runner::{self, AgentInfo, RunConfig, RunDir, RunError};
use super::suite::Suite;
use crate::agents::Agent;
use crate::agents::cil::{CilAgent, Trained};
use crate::agents::spec::AgentOptions;
use crate::learn::train::{DrivingScore, DrivingValidation, TrainConfig, TrainError};
use std::path::Path;

/// A training config file with its `[driving]` task checked against the benchmark's
/// tasks as well (`TrainConfig::load` checks the rest): errors name the file and field.
pub fn load_train_config(path: &Path) -> Result<TrainConfig, TrainError> {
    crate::store::load_toml(path, |c: &TrainConfig| {
        c.validate()?;
        match &c.driving {
            Some(d) if super::suite::Task::parse(&d.task).is_none() => {
                Err(format!("driving.task: unknown task '{}' (straight, one-turn, navigation, navigation-dynamic)", d.task))
            }
            _ => Ok(()),
        }
    })
    .map_err(TrainError::Config)
}

/// A validation set: its name, the suite condition (town and weathers) and the one
/// weather driven, and its weight in V_P.
pub struct ValidationSet {
    pub name: &'static str,
    pub condition: &'static str,
    pub weather: u32,
    pub weight: f64,
}

pub const SETS: [ValidationSet; 3] = [
    ValidationSet { name: "V_w", condition: "new-weather", weather: 14, weight: 0.25 },
    ValidationSet { name: "V_t", condition: "new-town", weather: 1, weight: 0.25 },
    ValidationSet { name: "V_wt", condition: "new-town-weather", weather: 14, weight: 0.50 },
];

/// Drives the checkpoint `weights` of the model folder `model` (iteration `iter`) on
/// every set and returns its score. `progress(set, done, total)` after each episode.
pub fn drive_checkpoint(
    model: &Path,
    weights: &Path,
    iter: u64,
    dv: &DrivingValidation,
    opts: &AgentOptions,
    progress: &(dyn Fn(&str, usize, usize) + Sync),
) -> Result<DrivingScore, RunError> {
    let suite = Suite::resolve(&dv.suite)?;
    let name = format!("cil:{}@iter_{iter:07}", model.display());
    let make = || -> Result<Box<dyn Agent>, RunError> {
        let t = Trained::with_weights(model, weights).map_err(|e| RunError::Invalid(e.to_string()))?;
        Ok(Box::new(CilAgent::from_model(name.clone(), t, false, opts).map_err(|e| RunError::Invalid(e.to_string()))?))
    };
    let jobs = if dv.jobs == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { dv.jobs };
    // The drivers set torch's (process-wide) thread count for inference; training's is
    // put back afterwards.
    let threads = tch::get_num_threads();
    // The same driver on every set: described once, for the run folders' provenance.
    let info = AgentInfo::of(make()?.as_ref(), opts);
    tch::set_num_threads(threads);
    let mut sets = vec![];
    let mut vp = 0.0;
    for set in &SETS {
        let cfg =
            RunConfig::new(&suite, &dv.suite, set.condition, Some(std::slice::from_ref(&dv.task)), 1, &name, Some(dv.episodes), None)?
                .with_weathers(&suite, &[set.weather])?
                .with_batch(dv.lockstep)?;
        let dir = model.join("validation").join(format!("iter_{iter:07}")).join(set.name);
        let run = RunDir::open(&dir, &cfg)?;
        let planned = runner::plan(&suite, &cfg)?.len();
        let recs = runner::run_with(&suite, &cfg, &run, jobs, &make, &|done, total, _| progress(set.name, done, total));
        tch::set_num_threads(threads);
        let recs = recs?;
        report::finish(&dir, &suite, &cfg, planned, &recs, &info)?;
        let rate = 100.0 * recs.iter().filter(|r| r.success).count() as f64 / planned.max(1) as f64;
        vp += set.weight * rate;
        sets.push((set.name.to_string(), rate, planned));
    }
    Ok(DrivingScore { sets, vp })
}

/// A checkpoint's score in one line: each set's success rate and episodes, then V_P.
pub fn score_line(score: &DrivingScore) -> String {
    format!("{} -> V_P {:.1}", score.sets.iter().map(|(n, r, k)| format!("{n} {r:.0}% of {k}")).collect::<Vec<_>>().join(", "), score.vp)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::suite::Task;

    #[test]
    fn validation_episodes_are_disjoint_from_the_benchmarks() {
        let (val, bench) = (Suite::resolve("validation").unwrap(), Suite::resolve("corl2017").unwrap());
        assert_ne!(val.version, bench.version, "another version seeds every episode apart");
        // The same conditions and scoring rules, so V_P measures what the benchmark does.
        assert_eq!(val.scoring_hash, bench.scoring_hash);
        for (town, vp) in &val.towns {
            let bp = &bench.towns[town];
            for t in [Task::Straight, Task::OneTurn, Task::Navigation] {
                for p in vp.for_task(t) {
                    assert!(
                        !bp.for_task(t).iter().any(|q| crate::bench::suite::near_pair(p, q)),
                        "{town} {}: a validation pair is a benchmark pair: {p:?}",
                        t.name()
                    );
                }
            }
        }
        // Every episode model selection can drive, against every benchmark episode.
        let seeds = |name: &str| -> std::collections::BTreeSet<u64> {
            let s = &Suite::resolve(name).unwrap();
            let mut out = std::collections::BTreeSet::new();
            for c in &s.conditions {
                let cfg = RunConfig::new(s, name, &c.name, None, 2, "expert", None, None).unwrap();
                for (_, id) in runner::plan(s, &cfg).unwrap() {
                    out.insert(runner::episode_seed(&s.version, &c.town, &id));
                }
            }
            out
        };
        let (a, b) = (seeds("validation"), seeds("corl2017"));
        assert!(a.len() > 500 && b.len() > 500);
        assert!(a.is_disjoint(&b), "a validation episode seed equals a benchmark one");
        // The sets selection drives exist in the validation suite.
        for set in &SETS {
            val.condition(set.condition).unwrap();
        }
    }
}
