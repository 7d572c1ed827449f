//! The report's plots: training curves of every model.

use super::tables::read_csv;
use super::words::paper_name;
use crate::chart::{self, Colour, PALETTE};
use crate::experiment::plan::{ExperimentConfig, ExperimentError, best_run};
use std::path::Path;

pub(crate) fn colour(i: usize) -> Colour {
    const MORE: [Colour; 4] = [[20, 20, 20], [0, 170, 170], [190, 160, 0], [240, 100, 160]];
    if i < PALETTE.len() { PALETTE[i] } else { MORE[(i - PALETTE.len()) % MORE.len()] }
}

/// curves-loss.png and curves-vp.png from the benchmarked run of every trained model.
pub(crate) fn curves(cfg: &ExperimentConfig, out: &Path, dir: &Path) -> Result<bool, ExperimentError> {
    let mut loss = vec![];
    let mut vp = vec![];
    for (i, m) in cfg.train.models.iter().enumerate() {
        let (r, _) = best_run(out, m, cfg.train.runs);
        let md = out.join("train").join(m).join(format!("run{r}"));
        let Ok(rows) = read_csv(&md.join("log.csv")) else { continue };
        let pts: Vec<(f64, f64)> =
            rows.iter().filter_map(|r| Some((r.get("iteration")?.parse().ok()?, r.get("loss")?.parse().ok()?))).collect();
        let smooth: Vec<(f64, f64)> =
            pts.chunks(20).map(|c| (c[c.len() - 1].0, c.iter().map(|p| p.1).sum::<f64>() / c.len() as f64)).collect();
        loss.push(chart::Series { name: paper_name(m), colour: colour(i), points: smooth, dots: false });
        if let Ok(v) = crate::learn::train::validation_rows(&md)
            && !v.is_empty()
        {
            vp.push(chart::Series {
                name: paper_name(m),
                colour: colour(i),
                points: v.iter().map(|r| (r.iter as f64, r.score.vp)).collect(),
                dots: false,
            });
        }
    }
    if loss.is_empty() {
        return Ok(false);
    }
    let e = |x: chart::ChartError| ExperimentError::Config(x.to_string());
    chart::save(
        &chart::lines("training loss of every model", "iteration", "loss", &loss, chart::YAxis::Log, (1000, 450)).map_err(e)?,
        &dir.join("curves-loss.png"),
    )
    .map_err(e)?;
    chart::save(
        &chart::lines("V_P at each validation point", "iteration", "V_P %", &vp, chart::YAxis::Fixed(0.0, 100.0), (1000, 450))
            .map_err(e)?,
        &dir.join("curves-vp.png"),
    )
    .map_err(e)?;
    Ok(true)
}
