//! What the report keeps: the files finished stages rest on, a started benchmark's finished episodes (restored after a cut-off), the kept models in half precision.

use super::drives::short_rev;
use super::words::paper_name;
use super::words::{count, prose_list};
use crate::bench::runner::EpisodeRecord;
use crate::experiment::plan::{ExperimentConfig, ExperimentError, Plan, Stage, State, best_run, stage_err, state};
use crate::store::write_atomic;
use std::path::Path;

/// Archives what a started benchmark stage has finished (`crate::experiment::plan::partial_dir`), with the
/// revision and machine that ran each part. Reads the episodes as whole lines: the stage
/// may be running in another process, appending to them.
pub(crate) fn archive_partial(cfg: &ExperimentConfig, s: &Stage) -> Result<(), ExperimentError> {
    let ep = s.dir.join("episodes.jsonl");
    let lines = crate::experiment::plan::whole_lines(&ep)?;
    let a = crate::experiment::plan::partial_dir(cfg, s);
    if lines.is_empty() || !s.dir.join("run.json").exists() {
        return Ok(());
    }
    for (i, l) in lines.lines().enumerate() {
        serde_json::from_str::<EpisodeRecord>(l).map_err(|e| stage_err(&s.name, format!("{} line {}: {e}", ep.display(), i + 1)))?;
    }
    let n = lines.lines().count();
    let mut parts = match std::fs::read_to_string(s.dir.join(crate::experiment::plan::CARRIED)) {
        Ok(t) => {
            serde_json::from_str::<crate::experiment::plan::Carried>(&t)
                .map_err(|e| stage_err(&s.name, format!("{}: {e}", s.dir.join(crate::experiment::plan::CARRIED).display())))?
                .parts
        }
        Err(_) => vec![],
    };
    let before: usize = parts.iter().map(|p| p.episodes).sum();
    if n > before {
        parts.push(crate::experiment::plan::CarriedPart { episodes: n - before, by: crate::experiment::plan::running_by(s) });
    }
    let c =
        crate::experiment::plan::Carried { stage: s.name.clone(), hash: s.hash.clone(), wall_s: crate::experiment::plan::spent(s), parts };
    copy_into(&s.dir.join("run.json"), &a.join("run.json"))?;
    write_atomic(&a.join("episodes.jsonl"), lines.as_bytes())?;
    write_atomic(&a.join(crate::experiment::plan::CARRIED), serde_json::to_string_pretty(&c).unwrap_or_default().as_bytes())?;
    Ok(())
}

/// Removes a finished stage's partial archive and the folders it leaves empty.
pub(crate) fn remove_partial(a: &Path) -> Result<(), ExperimentError> {
    if !a.exists() {
        return Ok(());
    }
    std::fs::remove_dir_all(a).map_err(|e| ExperimentError::Config(format!("{}: {e}", a.display())))?;
    let mut p = a.parent();
    while let Some(d) = p {
        if std::fs::remove_dir(d).is_err() || d.file_name().is_some_and(|n| n == "partial") {
            break;
        }
        p = d.parent();
    }
    Ok(())
}

/// A finished stage carried from a machine cut off mid-stage.
pub(crate) struct CarriedStage {
    pub(crate) stage: String,
    /// The stage with who drove its carried episodes, as the provenance list names it.
    pub(crate) text: String,
    /// Whether any carried episodes ran on another machine than the one that finished it.
    pub(crate) mixed: bool,
}

/// The finished stages that were carried from a machine cut off mid-stage.
pub(crate) fn carried_stages(plan: &Plan) -> Result<Vec<CarriedStage>, ExperimentError> {
    let mut v = vec![];
    for s in &plan.stages {
        let p = s.dir.join(crate::experiment::plan::CARRIED);
        let State::Done(finished) = state(s)? else { continue };
        if !p.exists() {
            continue;
        }
        let t = std::fs::read_to_string(&p).map_err(|e| ExperimentError::Config(format!("{}: {e}", p.display())))?;
        let c: crate::experiment::plan::Carried =
            serde_json::from_str(&t).map_err(|e| stage_err(&s.name, format!("{}: {e}", p.display())))?;
        let parts: Vec<String> = c
            .parts
            .iter()
            .map(|p| format!("{} by mjdrive `{}` on {}", count(p.episodes, "episode"), short_rev(&p.by.git_revision), p.by.machine))
            .collect();
        let mixed = c.parts.iter().any(|p| p.by.machine != finished.machine);
        v.push(CarriedStage { text: format!("`{}` ({} first)", s.name, prose_list(&parts)), stage: s.name.clone(), mixed });
    }
    Ok(v)
}

/// A hand-written page of the report folder (the pipeline only links it): runs that
/// were replaced and the checks that chose the config.
pub(crate) const ATTEMPTS: &str = "earlier-attempts.md";

/// The benchmarked checkpoint of each of `report.models` whose training is done, as a
/// half-precision `cil:` folder `models/<model>/` (model.json, best.json, best.ot),
/// rewritten only when its source changes; one line each for the README.
pub(crate) fn keep_models(cfg: &ExperimentConfig, out: &Path, dir: &Path) -> Result<Vec<String>, ExperimentError> {
    let mut lines = vec![];
    for m in &cfg.report.models {
        let (r, _) = best_run(out, m, cfg.train.runs);
        let src = out.join("train").join(m).join(format!("run{r}"));
        if !src.join("stage.json").exists() {
            continue;
        }
        let dst = dir.join("models").join(m);
        // A training stage restored from the report without weights (`super::restore`:
        // its model was not kept and every benchmark driving it is done) has nothing to
        // keep; the report says so instead of failing on the missing checkpoint.
        let Ok(ck) = crate::agents::cil::driving_checkpoint(&src) else {
            lines.push(format!(
                "- {}: not kept (over the {} MB limit in half precision); `{}` came back from the report without its weights, as \
                every benchmark that drives it is done, so driving it again means training it again.",
                paper_name(m),
                cfg.report.max_model_mb,
                src.display()
            ));
            continue;
        };
        let bytes = std::fs::read(&ck).map_err(|e| ExperimentError::Config(format!("{}: {e}", ck.display())))?;
        let source = format!("{:016x}", crate::store::fnv_bytes(&bytes));
        let stamp = dst.join("source.txt");
        // A checkpoint restored from the kept one (`super::restore`) is that file itself.
        let kept_now = std::fs::read(dst.join("best.ot")).ok().map(|b| format!("{:016x}", crate::store::fnv_bytes(&b)));
        let stamped = std::fs::read_to_string(&stamp).ok();
        let source = if kept_now.as_deref() == Some(source.as_str()) { stamped.clone().unwrap_or(source) } else { source };
        if stamped.as_deref() != Some(source.as_str()) {
            let size = crate::learn::model::keep_half(&src, &ck, &dst, &source).map_err(|e| ExperimentError::Config(e.to_string()))?;
            if size as f64 > cfg.report.max_model_mb * 1e6 {
                let _ = std::fs::remove_dir_all(&dst);
                lines.push(format!(
                    "- {}: {:.1} MB in half precision, over the {} MB limit: not kept; `bench experiment` rebuilds it from `{}`.",
                    paper_name(m),
                    size as f64 / 1e6,
                    cfg.report.max_model_mb,
                    src.display()
                ));
                continue;
            }
        }
        let size = std::fs::metadata(dst.join("best.ot")).map(|x| x.len()).unwrap_or(0);
        lines.push(format!(
            "- {}: `models/{m}/` ({:.1} MB, half precision of `{}` with FNV-1a `{source}`): drive it with `bench run --agent \
            cil:{}/models/{m}`.",
            paper_name(m),
            size as f64 / 1e6,
            ck.display(),
            crate::store::repo_relative(dir)
        ));
    }
    Ok(lines)
}

pub fn copy_into(src: &Path, dst: &Path) -> Result<(), ExperimentError> {
    if let Some(p) = dst.parent() {
        std::fs::create_dir_all(p).map_err(|e| ExperimentError::Config(format!("{}: {e}", p.display())))?;
    }
    let bytes = std::fs::read(src).map_err(|e| ExperimentError::Config(format!("{}: {e}", src.display())))?;
    Ok(write_atomic(dst, &bytes)?)
}
