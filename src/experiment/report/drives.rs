//! Which weights and machine drove each benchmark: named beside any comparison whose runs differ in more than the model.

use super::words::unique;
use crate::experiment::plan::{EXPERT, ExperimentError, Plan, State, Work, stage_err};
use std::collections::BTreeMap;
use std::path::Path;

/// What a finished benchmark stage of a learned driver drove, besides its episodes:
/// which copy of the weights and on which machine (numbered as in the stage table). Two
/// runs that differ in either differ by more than their traffic: the copies round the
/// network's outputs differently, libtorch's kernels differ by CPU kind, and the closed
/// loop amplifies the last bit.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Drive {
    pub(crate) stage: String,
    pub(crate) model: String,
    pub(crate) condition: String,
    pub(crate) repeat: u32,
    pub(crate) restart: bool,
    /// The kept half-precision copy (`models/<model>/best.ot`, by FNV-1a) rather than
    /// the training run's float32 file.
    pub(crate) half: bool,
    pub(crate) machine: usize,
}

pub(crate) fn drives(plan: &Plan, states: &[State], dir: &Path, machines: &[String]) -> Result<Vec<Drive>, ExperimentError> {
    let mut kept: BTreeMap<&str, Option<String>> = BTreeMap::new();
    let mut out = vec![];
    for (s, st) in plan.stages.iter().zip(states) {
        let Work::Bench { model, condition, repeat, avoid_stopping, .. } = &s.work else { continue };
        let State::Done(done) = st else { continue };
        if model == EXPERT {
            continue;
        }
        let half = kept.entry(model.as_str()).or_insert_with(|| {
            std::fs::read(dir.join("models").join(model).join("best.ot")).ok().map(|b| format!("{:016x}", crate::store::fnv_bytes(&b)))
        });
        let drove_half = match half {
            Some(half) => crate::bench::report::load(&s.dir)
                .map_err(|e| stage_err(&s.name, e))?
                .agent
                .models
                .iter()
                .any(|f| f.path.ends_with("best.ot") && f.fnv1a64 == *half),
            None => false,
        };
        let machine = machine_number(machines, &done.machine).unwrap_or(0);
        out.push(Drive {
            stage: s.name.clone(),
            model: model.clone(),
            condition: condition.clone(),
            repeat: *repeat,
            restart: *avoid_stopping,
            half: drove_half,
            machine,
        });
    }
    Ok(out)
}

/// A machine's number in the stage table (from 1, in the order the done stages name them).
pub(crate) fn machine_number(machines: &[String], machine: &str) -> Option<usize> {
    machines.iter().position(|m| m == machine).map(|i| i + 1)
}

pub(crate) fn select<'a>(
    drives: &'a [Drive],
    model: &'a str,
    condition: &'a str,
    restart: bool,
    only: Option<&'a [u32]>,
) -> impl Iterator<Item = &'a Drive> {
    drives
        .iter()
        .filter(move |d| d.model == model && d.condition == condition && d.restart == restart && only.is_none_or(|o| o.contains(&d.repeat)))
}

/// The distinct (half-precision copy, machine) of those runs.
pub(crate) fn drive_kinds(drives: &[Drive], model: &str, condition: &str, restart: bool, only: Option<&[u32]>) -> Vec<(bool, usize)> {
    unique(select(drives, model, condition, restart, only).map(|d| (d.half, d.machine)))
}

/// How the runs of `model` in `condition` (just `only`'s repeats, if given) were driven,
/// in words: one copy and machine for all, or per repeat where they differ. `machines`:
/// how many the stage table numbers (with one, the machine goes unsaid).
pub(crate) fn drive_words(drives: &[Drive], model: &str, condition: &str, restart: bool, only: Option<&[u32]>, machines: usize) -> String {
    let mut per_repeat: BTreeMap<u32, Vec<(bool, usize)>> = BTreeMap::new();
    for d in select(drives, model, condition, restart, only) {
        let v = per_repeat.entry(d.repeat).or_default();
        if !v.contains(&(d.half, d.machine)) {
            v.push((d.half, d.machine));
        }
    }
    let one = |&(half, machine): &(bool, usize)| {
        format!(
            "{}{}",
            if half { "the half-precision copy" } else { "the float32 checkpoint" },
            if machines > 1 { format!(" on machine {machine}") } else { String::new() }
        )
    };
    match drive_kinds(drives, model, condition, restart, only).as_slice() {
        [] => String::new(),
        [x] => one(x),
        _ => per_repeat
            .iter()
            .map(|(r, v)| format!("r{r} {}", v.iter().map(one).collect::<Vec<_>>().join(" and ")))
            .collect::<Vec<_>>()
            .join(", "),
    }
}

pub(crate) fn short_rev(rev: &str) -> &str {
    rev.get(..7).unwrap_or(rev)
}
