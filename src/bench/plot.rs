//! `report.png`: success per task and condition as bars, and under it each town of the
//! run with every episode's trajectory and the places its infraction events happened.

use super::record::{EpisodeRecord, RunConfig, RunError};
use super::suite::Suite;
use crate::episode::metrics::{EventKind, kind_events};
use crate::episode::{FrameRecord, parse_frames_csv};
use crate::town::Town;
use crate::town::draw::MapCanvas;
use crate::town::geom::v2;
use image::{Rgb, RgbImage};
use std::path::Path;

/// A cell of the run's results: (condition, task, successes, episodes).
pub type Cell<'a> = (&'a str, super::suite::Task, usize, usize);

/// Success rate (%) per task (groups) and condition (bars).
fn bars(cfg: &RunConfig, results: &[Cell], width: u32) -> Result<RgbImage, RunError> {
    let groups: Vec<String> = cfg.tasks.iter().map(|t| t.name().to_string()).collect();
    let series: Vec<(String, crate::chart::Colour, Vec<Option<f64>>)> = cfg
        .conditions
        .iter()
        .enumerate()
        .map(|(ci, c)| {
            // Successes over all the episodes of the cell (a cell without any: no bar).
            let rates =
                cfg.tasks.iter().map(|t| results.iter().find(|r| r.0 == c && r.1 == *t).map(|r| 100.0 * r.2 as f64 / r.3 as f64)).collect();
            (c.clone(), crate::chart::PALETTE[ci % crate::chart::PALETTE.len()], rates)
        })
        .collect();
    crate::chart::bars(
        &format!("Success rate by task and condition ({})", cfg.agent),
        &groups,
        &series,
        "success rate (%)",
        100.0,
        (width, 300),
    )
    .map_err(|e| RunError::Invalid(e.to_string()))
}

/// An episode's path in `colour`, with a dot of radius `dot` (m) at every event by the
/// protocol's rules: sidewalk purple, opposite lane orange, collisions red.
/// One recorded episode on a map: the driven path in blue from green (start) to black
/// (end), with a dot at every event by the protocol's rules.
pub fn draw_trajectory(cv: &mut MapCanvas, log: &[FrameRecord]) {
    draw_episode(cv, log, Rgb([30, 90, 220]), 0.8, 2.0);
    if let (Some(a), Some(b)) = (log.first(), log.last()) {
        cv.disc(v2(a.x, a.y), 2.0, Rgb([20, 160, 40]));
        cv.disc(v2(b.x, b.y), 2.0, Rgb([20, 20, 20]));
    }
}

pub fn draw_episode(cv: &mut MapCanvas, log: &[FrameRecord], colour: Rgb<u8>, width: f64, dot: f64) {
    let pts: Vec<_> = log.iter().map(|f| v2(f.x, f.y)).collect();
    cv.polyline(&pts, width, colour);
    for k in EventKind::ALL {
        let c = match k {
            EventKind::Sidewalk => Rgb([150, 40, 200]),
            EventKind::OppositeLane => Rgb([255, 140, 0]),
            _ => Rgb([230, 20, 20]),
        };
        for i in kind_events(log, k) {
            cv.disc(pts[i], dot, c);
        }
    }
}

/// Writes `report.png` in the run folder from the records and their frame logs.
/// `results`: the run's cells, as `report::results` gives them.
pub fn write_report_png(dir: &Path, suite: &Suite, cfg: &RunConfig, recs: &[EpisodeRecord], results: &[Cell]) -> Result<(), RunError> {
    let mut maps: Vec<RgbImage> = Vec::new();
    let mut towns: Vec<String> = Vec::new();
    for c in &cfg.conditions {
        let t = suite.condition(c)?.town.clone();
        if !towns.contains(&t) {
            towns.push(t);
        }
    }
    for name in &towns {
        let town = Town::resolve(name)?;
        let mut cv = town.map_canvas(1.5);
        for r in recs.iter().filter(|r| &r.town == name) {
            let path = dir.join("frames").join(format!("{}.csv", r.id.key()));
            let Ok(text) = std::fs::read_to_string(&path) else { continue };
            let log = parse_frames_csv(&text).map_err(|e| RunError::Io { path: path.display().to_string(), msg: e })?;
            let col = if r.success { Rgb([30, 90, 220]) } else { Rgb([120, 120, 120]) };
            draw_episode(&mut cv, &log, col, 0.7, 3.0);
        }
        let mut img = cv.img;
        crate::chart::text(&mut img, 10, 8, name, 22.0).map_err(|e| RunError::Invalid(e.to_string()))?;
        maps.push(img);
    }
    let maps_w: u32 = maps.iter().map(|m| m.width()).sum::<u32>() + 10 * maps.len() as u32;
    let width = maps_w.max(900);
    let chart = bars(cfg, results, width)?;
    let maps_h = maps.iter().map(|m| m.height()).max().unwrap_or(0);
    let mut img = RgbImage::from_pixel(width, chart.height() + maps_h + 10, Rgb([250, 250, 250]));
    image::imageops::overlay(&mut img, &chart, 0, 0);
    let mut x = 0i64;
    for m in &maps {
        image::imageops::overlay(&mut img, m, x, chart.height() as i64 + 10);
        x += m.width() as i64 + 10;
    }
    crate::chart::save(&img, &dir.join("report.png"))
        .map_err(|e| RunError::Io { path: dir.join("report.png").display().to_string(), msg: e.to_string() })
}
