//! `report.png`: success per task and condition as bars, and under it each town of the
//! run with every episode's trajectory and the places its infraction events happened.

use crate::episode::{FrameRecord, parse_frames_csv};
use crate::episode::metrics::{EventKind, kind_events};
use super::runner::{EpisodeRecord, RunConfig, RunError};
use super::suite::Suite;
use crate::town::Town;
use crate::town::geom::{Aabb, ConvexPoly, v2};
use crate::draw::MapCanvas;
use image::{Rgb, RgbImage};
use std::path::Path;

const CONDITION_COLOURS: [[u8; 3]; 4] = [[40, 110, 200], [230, 140, 30], [60, 160, 70], [200, 50, 60]];

fn bars(cfg: &RunConfig, recs: &[EpisodeRecord], width: u32) -> RgbImage {
    let h = 260.0;
    let w = width as f64;
    let mut cv = MapCanvas::new(Aabb { min: v2(0.0, 0.0), max: v2(w, h) }, 1.0, Rgb([250, 250, 250]));
    let (x0, y0, top) = (40.0, 40.0, 220.0);
    let groups = cfg.tasks.len().max(1) as f64;
    let gw = (w - x0 - 20.0) / groups;
    let bw = (gw - 20.0) / cfg.conditions.len().max(1) as f64;
    cv.polyline(&[v2(x0, y0), v2(w - 10.0, y0)], 1.0, Rgb([0, 0, 0]));
    cv.polyline(&[v2(x0, y0), v2(x0, top)], 1.0, Rgb([0, 0, 0]));
    for pct in [0, 50, 100] {
        let y = y0 + (top - y0) * pct as f64 / 100.0;
        cv.label(v2(x0 - 18.0, y), &format!("{pct}"), 1, Rgb([255, 255, 255]));
    }
    for (ti, t) in cfg.tasks.iter().enumerate() {
        let gx = x0 + 10.0 + ti as f64 * gw;
        cv.label(v2(gx + gw / 2.0 - 10.0, y0 - 14.0), t.name(), 2, Rgb([255, 255, 255]));
        for (ci, c) in cfg.conditions.iter().enumerate() {
            let mine: Vec<&EpisodeRecord> = recs.iter().filter(|r| &r.id.condition == c && r.id.task == *t).collect();
            if mine.is_empty() {
                continue;
            }
            let rate = mine.iter().filter(|r| r.success).count() as f64 / mine.len() as f64;
            let bx = gx + ci as f64 * bw;
            let hgt = (top - y0) * rate;
            let col = Rgb(CONDITION_COLOURS[ci % CONDITION_COLOURS.len()]);
            if hgt > 0.0 {
                cv.fill_poly(&ConvexPoly::new(vec![v2(bx, y0), v2(bx + bw - 4.0, y0), v2(bx + bw - 4.0, y0 + hgt), v2(bx, y0 + hgt)]), col);
            }
            cv.label(v2(bx + bw / 2.0, y0 + hgt + 8.0), &format!("{:.0}", rate * 100.0), 1, Rgb([255, 255, 255]));
        }
    }
    for (ci, c) in cfg.conditions.iter().enumerate() {
        let lx = x0 + 20.0 + ci as f64 * 170.0;
        let col = Rgb(CONDITION_COLOURS[ci % CONDITION_COLOURS.len()]);
        cv.fill_poly(&ConvexPoly::rect(v2(lx, h - 15.0), v2(1.0, 0.0), 6.0, 6.0), col);
        cv.label(v2(lx + 70.0, h - 15.0), c, 2, col);
    }
    cv.img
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
pub fn write_report_png(dir: &Path, suite: &Suite, cfg: &RunConfig, recs: &[EpisodeRecord]) -> Result<(), RunError> {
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
        cv.label(v2(town.bounds().min.x + 30.0, town.bounds().max.y - 8.0), name, 3, Rgb([255, 255, 255]));
        maps.push(cv.img);
    }
    let maps_w: u32 = maps.iter().map(|m| m.width()).sum::<u32>() + 10 * maps.len() as u32;
    let width = maps_w.max(900);
    let chart = bars(cfg, recs, width);
    let maps_h = maps.iter().map(|m| m.height()).max().unwrap_or(0);
    let mut img = RgbImage::from_pixel(width, chart.height() + maps_h + 10, Rgb([250, 250, 250]));
    image::imageops::overlay(&mut img, &chart, 0, 0);
    let mut x = 0i64;
    for m in &maps {
        image::imageops::overlay(&mut img, m, x, chart.height() as i64 + 10);
        x += m.width() as i64 + 10;
    }
    let path = dir.join("report.png");
    let tmp = dir.join("report.partial.png");
    img.save(&tmp).map_err(|e| RunError::Io { path: tmp.display().to_string(), msg: e.to_string() })?;
    std::fs::rename(&tmp, &path).map_err(|e| RunError::Io { path: path.display().to_string(), msg: e.to_string() })
}
