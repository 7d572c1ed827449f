//! Procedural textures of a town, drawn as images from its style and seed and served to
//! MuJoCo as PNG files of the model's virtual file system: facades with rows of windows
//! (and a ground floor with doors or shopfronts), asphalt with grain, patches, cracks
//! and wear (puddles when wet), paving slabs, grass. Every texture is a pure function
//! of (town seed, style, wetness): the same town always looks the same.
//!
//! Scales (what one texture tile covers): a facade tile is one bay by one storey
//! (`FacadeSpec::repeat` tiles per metre, as the wall's texture coordinates say); asphalt
//! `ASPHALT_M`, paving `PAVING_M`, grass `GRASS_M` metres square, mapped from world x, y.

use super::spec::{FacadePattern, FacadeSpec, Rgb, StyleSpec};
use crate::rng::Rng;
use image::{Rgb as Px, RgbImage};

pub const ASPHALT_M: f64 = 8.0;
pub const PAVING_M: f64 = 2.0;
pub const GRASS_M: f64 = 4.0;
pub const FOLIAGE_M: f64 = 2.0;
pub const BARK_M: f64 = 0.5;

/// One texture: its MJCF name, file name and PNG bytes.
pub struct TextureFile {
    pub name: String,
    pub file: String,
    pub png: Vec<u8>,
}

fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    // Encoding an in-memory RGB image cannot fail.
    img.write_to(&mut out, image::ImageFormat::Png).expect("PNG encoding of an RGB image");
    out.into_inner()
}

fn px(c: [f64; 3]) -> Px<u8> {
    Px(c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
}

fn mix(a: Rgb, b: Rgb, t: f64) -> Rgb {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn scale(a: Rgb, k: f64) -> Rgb {
    a.map(|v| v * k)
}

/// Smooth periodic value noise in [0, 1] with `cells` cells across a `size` tile (so the
/// tile repeats without seams).
struct Noise {
    cells: usize,
    v: Vec<f64>,
}

impl Noise {
    fn new(rng: &mut Rng, cells: usize) -> Noise {
        Noise { cells, v: (0..cells * cells).map(|_| rng.unit()).collect() }
    }

    fn at(&self, x: f64, y: f64) -> f64 {
        let c = self.cells as f64;
        let (fx, fy) = (x * c, y * c);
        let (x0, y0) = (fx.floor(), fy.floor());
        let (tx, ty) = (fx - x0, fy - y0);
        let s = |t: f64| t * t * (3.0 - 2.0 * t);
        let g = |i: f64, j: f64| self.v[(j.rem_euclid(c) as usize) * self.cells + i.rem_euclid(c) as usize];
        let a = g(x0, y0) + (g(x0 + 1.0, y0) - g(x0, y0)) * s(tx);
        let b = g(x0, y0 + 1.0) + (g(x0 + 1.0, y0 + 1.0) - g(x0, y0 + 1.0)) * s(tx);
        a + (b - a) * s(ty)
    }
}

/// An n x n tile: the colour of each pixel (x, y), given also as (u, v) = (x, y) / n.
fn tile(n: u32, colour: impl Fn(u32, u32, f64, f64) -> Rgb) -> RgbImage {
    RgbImage::from_fn(n, n, |x, y| px(colour(x, y, x as f64 / n as f64, y as f64 / n as f64)))
}

/// An upper-storey facade tile: wall with grain and a floor band, and a window whose
/// layout depends on the pattern and the facade's index.
fn facade_upper(fa: &FacadeSpec, k: usize, rng: &mut Rng) -> RgbImage {
    const N: u32 = 128;
    let grain = Noise::new(rng, 16);
    // Window boxes as fractions of the tile (x0, x1, y0, y1; y from the top).
    let windows: Vec<[f64; 4]> = match (fa.pattern, k % 3) {
        (FacadePattern::Checker, 0) => vec![[0.22, 0.78, 0.22, 0.72]],
        (FacadePattern::Checker, 1) => vec![[0.14, 0.44, 0.18, 0.74], [0.56, 0.86, 0.18, 0.74]],
        (FacadePattern::Checker, _) => vec![[0.08, 0.92, 0.26, 0.66]],
        (FacadePattern::Flat, 0) => vec![[0.34, 0.66, 0.28, 0.70]],
        (FacadePattern::Flat, 1) => vec![[0.18, 0.46, 0.30, 0.66], [0.54, 0.82, 0.30, 0.66]],
        (FacadePattern::Flat, _) => vec![[0.30, 0.70, 0.24, 0.62]],
    };
    let frame = scale(fa.wall, 0.72);
    tile(N, |_, _, u, v| {
        let mut c = scale(fa.wall, 0.9 + 0.2 * grain.at(u, v));
        // The floor band at the bottom of each storey.
        if v > 0.92 {
            c = scale(fa.wall, 0.78);
        }
        for w in &windows {
            let m = 0.025;
            if u >= w[0] - m && u <= w[1] + m && v >= w[2] - m && v <= w[3] + m * 2.5 {
                c = frame;
                if u >= w[0] && u <= w[1] && v >= w[2] && v <= w[3] {
                    // Glass: darker at the bottom, a pale reflection across the top.
                    let t = (v - w[2]) / (w[3] - w[2]);
                    c = mix(mix(fa.window, [0.75, 0.8, 0.85], 0.35 * (1.0 - t)), fa.window, t * 0.5);
                    // Mullion and transom.
                    let mid = 0.5 * (w[0] + w[1]);
                    if (u - mid).abs() < 0.012 || (t - 0.3).abs() < 0.02 {
                        c = frame;
                    }
                }
            }
        }
        c
    })
}

/// A ground-storey tile: a door (or, for every third facade, a shopfront) in a wall
/// with a plinth.
fn facade_ground(fa: &FacadeSpec, k: usize, rng: &mut Rng) -> RgbImage {
    const N: u32 = 128;
    let grain = Noise::new(rng, 16);
    let shop = k % 3 == 2;
    let door = [0.36, 0.64, 0.30, 1.0];
    let window = [0.12, 0.88, 0.22, 0.80];
    tile(N, |_, _, u, v| {
        let mut c = scale(fa.wall, 0.85 + 0.2 * grain.at(u, v));
        if v > 0.9 {
            c = scale(fa.wall, 0.55);
        }
        let b = if shop { window } else { door };
        if u >= b[0] - 0.03 && u <= b[1] + 0.03 && v >= b[2] - 0.03 && v <= b[3] {
            c = scale(fa.wall, 0.6);
            if u >= b[0] && u <= b[1] && v >= b[2] && v <= b[3] {
                c = if shop { mix(fa.window, [0.85, 0.85, 0.8], 0.25) } else { mix(scale(fa.wall, 0.35), [0.25, 0.17, 0.1], 0.6) };
            }
        }
        c
    })
}

/// Asphalt: grain, darker and lighter patches, cracks, wear along the tyre tracks, and
/// when `wet`, dark glossy puddles in the hollows.
fn asphalt(base: Rgb, wet: f64, rng: &mut Rng) -> RgbImage {
    const N: u32 = 256;
    let coarse = Noise::new(rng, 6);
    let fine = Noise::new(rng, 64);
    let puddles = Noise::new(rng, 5);
    let patches: Vec<[f64; 5]> =
        (0..3).map(|_| [rng.unit(), rng.unit(), rng.uniform(0.08, 0.25), rng.uniform(0.06, 0.18), rng.uniform(0.85, 1.12)]).collect();
    let mut img = tile(N, |_, _, u, v| {
        let mut k = 0.9 + 0.16 * coarse.at(u, v) + 0.14 * (fine.at(u, v) - 0.5);
        for p in &patches {
            let (du, dv) = ((u - p[0]).rem_euclid(1.0), (v - p[1]).rem_euclid(1.0));
            if du < p[2] && dv < p[3] {
                k *= p[4];
            }
        }
        let c = scale(base, k);
        // Standing water: dark, with the grey of the sky it mirrors.
        if wet > 0.0 && puddles.at(u, v) > 0.62 - 0.12 * wet { mix(c, [0.16, 0.18, 0.21], 0.75 * wet) } else { c }
    });
    // Cracks: a few random walks, darker.
    for _ in 0..4 {
        let (mut x, mut y) = (rng.unit() * N as f64, rng.unit() * N as f64);
        let mut a = rng.unit() * std::f64::consts::TAU;
        for _ in 0..90 {
            a += rng.uniform(-0.5, 0.5);
            x = (x + a.cos()).rem_euclid(N as f64);
            y = (y + a.sin()).rem_euclid(N as f64);
            img.put_pixel(x as u32, y as u32, px(scale(base, 0.55)));
        }
    }
    img
}

/// Paving: 0.5 m slabs with grout lines and a little colour per slab.
fn paving(base: Rgb, rng: &mut Rng) -> RgbImage {
    const N: u32 = 128;
    const SLABS: u32 = 4;
    let fine = Noise::new(rng, 32);
    let jitter: Vec<f64> = (0..SLABS * SLABS).map(|_| rng.uniform(0.9, 1.08)).collect();
    let cell = N / SLABS;
    tile(N, |x, y, u, v| {
        let grout = x % cell < 2 || y % cell < 2;
        let k = if grout { 0.7 } else { jitter[((y / cell) * SLABS + x / cell) as usize] * (0.95 + 0.1 * fine.at(u, v)) };
        scale(base, k)
    })
}

/// Grass: tufts at two scales.
fn grass(base: Rgb, rng: &mut Rng) -> RgbImage {
    const N: u32 = 128;
    let coarse = Noise::new(rng, 4);
    let fine = Noise::new(rng, 48);
    tile(N, |_, _, u, v| {
        let k = 0.8 + 0.25 * coarse.at(u, v) + 0.3 * (fine.at(u, v) - 0.5);
        scale(base, k)
    })
}

/// Foliage: clusters of leaves, lit and shaded.
fn foliage(base: Rgb, rng: &mut Rng) -> RgbImage {
    const N: u32 = 128;
    let clusters = Noise::new(rng, 12);
    let fine = Noise::new(rng, 40);
    tile(N, |_, _, u, v| {
        let c = clusters.at(u, v);
        let k = if c > 0.55 { 1.05 + 0.3 * (c - 0.55) } else { 0.6 + 0.6 * c } + 0.25 * (fine.at(u, v) - 0.5);
        scale(base, k)
    })
}

/// Bark: streaks across the tile (they run up the trunk).
fn bark(base: Rgb, rng: &mut Rng) -> RgbImage {
    const N: u32 = 64;
    let streaks: Vec<f64> = (0..N).map(|_| rng.uniform(0.7, 1.2)).collect();
    tile(N, |x, y, _, _| scale(base, streaks[x as usize] * streaks[y as usize].sqrt()))
}

/// Every texture of a town with its surfaces `wet` (0 dry .. 1 soaked).
pub fn town_textures(style: &StyleSpec, seed: u64, wet: f64) -> Vec<TextureFile> {
    let mut out = vec![];
    let mut add = |name: String, img: RgbImage| out.push(TextureFile { file: format!("{name}.png"), name, png: png(&img) });
    for (k, fa) in style.facades.iter().enumerate() {
        let mut rng = Rng::new(seed, 0x6661_6300 + k as u64);
        add(format!("tex_facade{k}"), facade_upper(fa, k, &mut rng));
        add(format!("tex_facade{k}_ground"), facade_ground(fa, k, &mut rng));
    }
    // Wetness changes the puddles only, never the grain: the same seed for every weather.
    add("tex_asphalt".into(), asphalt(style.road, wet, &mut Rng::new(seed, 0x6173_7068)));
    add("tex_paving".into(), paving(style.sidewalk, &mut Rng::new(seed, 0x7061_7665)));
    add("tex_grass".into(), grass(style.ground, &mut Rng::new(seed, 0x6772_6173)));
    add("tex_foliage".into(), foliage(style.vegetation.foliage, &mut Rng::new(seed, 0x666f_6c69)));
    add("tex_bark".into(), bark(style.vegetation.trunk, &mut Rng::new(seed, 0x6261_726b)));
    out
}
