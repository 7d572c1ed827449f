//! Writing sensor images as PNG files: RGB, depth as 16-bit millimetres plus an 8-bit
//! preview, and segmentation colour-coded with the class palette.

use super::seg::PALETTE;
use image::{GrayImage, ImageBuffer, Luma, RgbImage};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
#[error("writing {path}: {msg}")]
pub struct PngError {
    pub path: String,
    pub msg: String,
}

fn save<P: image::Pixel<Subpixel = S> + image::PixelWithColorType, S: image::Primitive>(
    img: &ImageBuffer<P, Vec<S>>,
    path: &Path,
) -> Result<(), PngError>
where
    [S]: image::EncodableLayout,
{
    img.save(path).map_err(|e| PngError { path: path.display().to_string(), msg: e.to_string() })
}

/// RGB (row-major, 3 bytes a pixel) of a w x h image.
pub fn save_rgb(rgb: &[u8], w: u32, h: u32, path: &Path) -> Result<(), PngError> {
    let img = RgbImage::from_raw(w, h, rgb.to_vec()).expect("rgb buffer matches its size");
    save(&img, path)
}

/// Depth as 16-bit PNG in millimetres (saturating at 65.535 m).
pub fn save_depth_mm(depth: &[f32], w: u32, h: u32, path: &Path) -> Result<(), PngError> {
    let mm: Vec<u16> = depth.iter().map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16).collect();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(w, h, mm).expect("depth buffer matches its size");
    save(&img, path)
}

/// A viewable 8-bit depth: near is bright, 100 m and beyond black.
pub fn save_depth_preview(depth: &[f32], w: u32, h: u32, path: &Path) -> Result<(), PngError> {
    let px: Vec<u8> = depth.iter().map(|d| (255.0 * (1.0 - (d / 100.0).clamp(0.0, 1.0)).powf(2.0)).round() as u8).collect();
    save(&GrayImage::from_raw(w, h, px).expect("preview matches its size"), path)
}

pub fn save_gray(px: &[u8], w: u32, h: u32, path: &Path) -> Result<(), PngError> {
    save(&GrayImage::from_raw(w, h, px.to_vec()).expect("gray buffer matches its size"), path)
}

pub fn save_seg(seg: &[u8], w: u32, h: u32, path: &Path) -> Result<(), PngError> {
    let px: Vec<u8> = seg.iter().flat_map(|&c| PALETTE.get(c as usize).copied().unwrap_or([255, 255, 255])).collect();
    save(&RgbImage::from_raw(w, h, px).expect("seg buffer matches its size"), path)
}
