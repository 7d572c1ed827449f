//! `bench look`: how a town looks in every weather, as one sheet per town: for each of
//! the six weathers, the centre camera at 800x600 (shown at 400x300) and the 200x88
//! network view (shown 2x), rendered at one start pose. With `from`, the sheet is
//! composed from `bench render` folders instead (`FROM/TOWN/wID/center_rgb.png` and
//! `center_net_rgb.png`), which is how the pictures of an older build are shown beside.

use super::weather::PRESETS;
use super::{Control, World, WorldError};
use crate::sensors::camera::CameraMount;
use crate::sensors::render::{View, Want};
use crate::town::Town;
use image::{Rgb, RgbImage, imageops};
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum LookError {
    #[error(transparent)]
    World(#[from] WorldError),
    #[error(transparent)]
    Sensor(#[from] crate::sensors::render::SensorError),
    #[error(transparent)]
    Town(#[from] crate::town::TownError),
    #[error(transparent)]
    Diverged(#[from] super::Divergence),
    #[error("{path}: {msg}")]
    File { path: String, msg: String },
}

fn fe(p: &Path, e: impl std::fmt::Display) -> LookError {
    LookError::File { path: p.display().to_string(), msg: e.to_string() }
}

/// (full 800x600, network 200x88) centre images of `town` at `pose` in weather `id`.
fn render(town: &Arc<Town>, id: u32, pose: usize) -> Result<(RgbImage, RgbImage), LookError> {
    let mount = CameraMount::protocol("center", 0.0);
    let weather = super::Weather::by_id(id).map_err(|e| LookError::File { path: town.source.clone(), msg: e.to_string() })?;
    let mut w = World::new(town.clone(), weather, vec![mount])?;
    let p = w.pose(pose)?;
    w.reset(p);
    for _ in 0..5 {
        w.step(Control::default())?;
    }
    let mut r = w.renderer()?;
    let to_img = |im: crate::sensors::render::Images| {
        RgbImage::from_raw(im.width, im.height, im.rgb)
            .ok_or_else(|| LookError::File { path: town.source.clone(), msg: "image size".into() })
    };
    let full = to_img(w.render(&mut r, 0, View::Full { width: 800, height: 600 }, Want::RGBD)?)?;
    let net = to_img(w.render(&mut r, 0, View::Network, Want::RGBD)?)?;
    Ok((full, net))
}

fn read(p: &Path) -> Result<RgbImage, LookError> {
    Ok(image::open(p).map_err(|e| fe(p, e))?.to_rgb8())
}

/// Writes `out/TOWN.png` for each town; returns the files.
pub fn write_sheets(towns: &[String], pose: usize, from: Option<&Path>, out: &Path) -> Result<Vec<PathBuf>, LookError> {
    std::fs::create_dir_all(out).map_err(|e| fe(out, e))?;
    let mut files = vec![];
    for name in towns {
        let town = Arc::new(Town::resolve(name)?);
        let (cw, rh, label_w) = (400u32, 300u32, 170u32);
        let mut sheet = RgbImage::from_pixel(label_w + cw * 2 + 30, 40 + PRESETS.len() as u32 * (rh + 10), Rgb([255, 255, 255]));
        let title = match from {
            Some(d) => format!("{} at start pose {pose}, from {}", town.name, d.display()),
            None => format!("{} at start pose {pose}: centre camera 800x600 and the 200x88 network view", town.name),
        };
        let text = |img: &mut RgbImage, x: i32, y: i32, t: &str, s: f64| crate::chart::text(img, x, y, t, s).map_err(|e| fe(out, e));
        text(&mut sheet, 10, 8, &title, 20.0)?;
        for (k, w) in PRESETS.iter().enumerate() {
            let (full, net) = match from {
                Some(d) => {
                    let dir = d.join(name).join(format!("w{}", w.id));
                    (read(&dir.join("center_rgb.png"))?, read(&dir.join("center_net_rgb.png"))?)
                }
                None => render(&town, w.id, pose)?,
            };
            let y = 40 + k as u32 * (rh + 10);
            text(&mut sheet, 10, y as i32 + 10, &format!("{} {}", w.id, w.name), 16.0)?;
            let split = if super::weather::TRAIN_WEATHERS.contains(&w.id) { "training" } else { "test" };
            text(&mut sheet, 10, y as i32 + 32, split, 14.0)?;
            imageops::overlay(&mut sheet, &imageops::resize(&full, cw, rh, imageops::FilterType::Triangle), label_w as i64, y as i64);
            let big = imageops::resize(&net, net.width() * 2, net.height() * 2, imageops::FilterType::Nearest);
            imageops::overlay(&mut sheet, &big, (label_w + cw + 20) as i64, (y + (rh - big.height()) / 2) as i64);
        }
        let p = out.join(format!("{name}.png"));
        crate::chart::save(&sheet, &p).map_err(|e| fe(&p, e))?;
        files.push(p);
    }
    Ok(files)
}
