//! Drawing on a metric canvas: filled convex polygons, discs, polylines and a small
//! bitmap font, in map coordinates (metres, y up), on the town's geometry types: the town
//! map, the run report, trajectories and contact sheets all draw through it.

use super::geom::{Aabb, ConvexPoly, V2};
use image::{Rgb, RgbImage};

pub struct MapCanvas {
    pub img: RgbImage,
    bounds: Aabb,
    /// Pixels per metre.
    scale: f64,
}

impl MapCanvas {
    pub fn new(bounds: Aabb, scale: f64, background: Rgb<u8>) -> MapCanvas {
        let w = ((bounds.max.x - bounds.min.x) * scale).ceil().max(1.0) as u32;
        let h = ((bounds.max.y - bounds.min.y) * scale).ceil().max(1.0) as u32;
        MapCanvas { img: RgbImage::from_pixel(w, h, background), bounds, scale }
    }

    fn to_px(&self, p: V2) -> (f64, f64) {
        ((p.x - self.bounds.min.x) * self.scale, (self.bounds.max.y - p.y) * self.scale)
    }

    fn to_world(&self, px: u32, py: u32) -> V2 {
        V2 { x: self.bounds.min.x + (px as f64 + 0.5) / self.scale, y: self.bounds.max.y - (py as f64 + 0.5) / self.scale }
    }

    /// Pixel range covering a world box, clipped to the image.
    fn px_range(&self, b: Aabb) -> Option<(u32, u32, u32, u32)> {
        let (x0, y1) = self.to_px(b.min);
        let (x1, y0) = self.to_px(b.max);
        let (w, h) = (self.img.width() as f64, self.img.height() as f64);
        if x1 < 0.0 || y1 < 0.0 || x0 >= w || y0 >= h {
            return None;
        }
        Some((x0.max(0.0) as u32, y0.max(0.0) as u32, x1.min(w - 1.0) as u32, y1.min(h - 1.0) as u32))
    }

    pub fn fill_poly(&mut self, poly: &ConvexPoly, c: Rgb<u8>) {
        let Some((x0, y0, x1, y1)) = self.px_range(poly.aabb()) else { return };
        for py in y0..=y1 {
            for px in x0..=x1 {
                if poly.contains(self.to_world(px, py)) {
                    self.img.put_pixel(px, py, c);
                }
            }
        }
    }

    pub fn disc(&mut self, centre: V2, radius_m: f64, c: Rgb<u8>) {
        let r = radius_m.max(0.5 / self.scale);
        let b = Aabb { min: V2 { x: centre.x - r, y: centre.y - r }, max: V2 { x: centre.x + r, y: centre.y + r } };
        let Some((x0, y0, x1, y1)) = self.px_range(b) else { return };
        for py in y0..=y1 {
            for px in x0..=x1 {
                if self.to_world(px, py).dist(centre) <= r {
                    self.img.put_pixel(px, py, c);
                }
            }
        }
    }

    /// A polyline `width_m` wide (drawn as discs along it, fine for maps).
    pub fn polyline(&mut self, pts: &[V2], width_m: f64, c: Rgb<u8>) {
        let step = 0.5 / self.scale;
        for w in pts.windows(2) {
            let n = (w[0].dist(w[1]) / step).ceil().max(1.0) as usize;
            for i in 0..=n {
                self.disc(w[0] + (w[1] - w[0]) * (i as f64 / n as f64), width_m / 2.0, c);
            }
        }
    }

    /// Text in a 3x5 pixel font (digits, capitals, - . % /), `px` screen pixels per font
    /// pixel, centred on `centre`, on a dark box so it reads on any background.
    pub fn label(&mut self, centre: V2, text: &str, px: u32, c: Rgb<u8>) {
        let glyphs: Vec<[u8; 5]> = text.chars().map(glyph).collect();
        let w = glyphs.len() as u32 * 4 * px + px;
        let h = 7 * px;
        let (cx, cy) = self.to_px(centre);
        let (ox, oy) = ((cx - w as f64 / 2.0).max(0.0) as u32, (cy - h as f64 / 2.0).max(0.0) as u32);
        for y in oy..(oy + h).min(self.img.height()) {
            for x in ox..(ox + w).min(self.img.width()) {
                self.img.put_pixel(x, y, Rgb([20, 20, 20]));
            }
        }
        for (k, g) in glyphs.iter().enumerate() {
            for (row, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits & (0b100 >> col) == 0 {
                        continue;
                    }
                    for dy in 0..px {
                        for dx in 0..px {
                            let x = ox + px + k as u32 * 4 * px + col * px + dx;
                            let y = oy + px + row as u32 * px + dy;
                            if x < self.img.width() && y < self.img.height() {
                                self.img.put_pixel(x, y, c);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A 3x5 pixel font: digits, capitals (lower case drawn as capitals) and a few signs.
fn glyph(ch: char) -> [u8; 5] {
    match ch.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [7, 4, 4, 4, 7],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [7, 4, 5, 5, 7],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 7],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [7, 5, 5, 5, 7],
        'P' => [7, 5, 7, 4, 4],
        'Q' => [7, 5, 5, 7, 1],
        'R' => [6, 5, 6, 5, 5],
        'S' => [7, 4, 7, 1, 7],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '-' => [0, 0, 7, 0, 0],
        '.' => [0, 0, 0, 0, 2],
        '%' => [5, 1, 2, 4, 5],
        '/' => [1, 1, 2, 4, 4],
        ' ' => [0, 0, 0, 0, 0],
        _ => [0, 0, 2, 0, 0],
    }
}
