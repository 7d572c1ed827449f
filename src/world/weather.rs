//! The six weather presets of the protocol (ids 1, 3, 6, 8 for training; 4 and 14 for
//! test). A weather is a visual preset only: light, sky, fog, road wetness, rain. None of
//! them changes physics (wet-road friction is not modelled).

use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Weather {
    pub id: u32,
    pub name: &'static str,
    /// Direction the sunlight travels (world frame, pointing down).
    pub sun_dir: [f64; 3],
    pub sun_diffuse: [f64; 3],
    pub sun_specular: f64,
    pub ambient: [f64; 3],
    /// Sky gradient: zenith and horizon colours.
    pub sky_top: [f64; 3],
    pub sky_horizon: [f64; 3],
    /// Fog from `fog_start` to `fog_end` metres, when `fog_end > 0`.
    pub fog_start: f64,
    pub fog_end: f64,
    pub fog_rgb: [f64; 3],
    /// 0 dry .. 1 soaked: darker, glossier road and sidewalks.
    pub wet: f64,
    /// 0 none .. 1 heavy: density of the rain streaks drawn near the car.
    pub rain: f64,
    /// The sun casts shadows (the weathers with sun: clear noon, clear after rain,
    /// clear sunset).
    pub shadows: bool,
}

pub const TRAIN_WEATHERS: [u32; 4] = [1, 3, 6, 8];
pub const TEST_WEATHERS: [u32; 2] = [4, 14];

const NOON_SUN: [f64; 3] = [0.35, 0.25, -1.0];
const SUNSET_SUN: [f64; 3] = [-1.0, 0.3, -0.4];

pub const PRESETS: [Weather; 6] = [
    Weather {
        id: 1,
        name: "clear noon",
        sun_dir: NOON_SUN,
        sun_diffuse: [0.85, 0.84, 0.8],
        sun_specular: 0.3,
        ambient: [0.38, 0.38, 0.4],
        sky_top: [0.3, 0.5, 0.9],
        sky_horizon: [0.75, 0.85, 0.98],
        fog_start: 0.0,
        fog_end: 0.0,
        fog_rgb: [0.0, 0.0, 0.0],
        wet: 0.0,
        rain: 0.0,
        shadows: true,
    },
    Weather {
        id: 3,
        name: "clear after rain",
        sun_dir: NOON_SUN,
        sun_diffuse: [0.8, 0.8, 0.78],
        sun_specular: 0.6,
        ambient: [0.34, 0.35, 0.38],
        sky_top: [0.35, 0.52, 0.85],
        sky_horizon: [0.8, 0.86, 0.93],
        fog_start: 0.0,
        fog_end: 0.0,
        fog_rgb: [0.0, 0.0, 0.0],
        wet: 0.8,
        rain: 0.0,
        shadows: true,
    },
    Weather {
        id: 6,
        name: "heavy rain noon",
        sun_dir: NOON_SUN,
        sun_diffuse: [0.32, 0.33, 0.35],
        sun_specular: 0.5,
        ambient: [0.42, 0.43, 0.46],
        sky_top: [0.4, 0.42, 0.45],
        sky_horizon: [0.55, 0.57, 0.6],
        fog_start: 10.0,
        fog_end: 110.0,
        fog_rgb: [0.5, 0.52, 0.55],
        wet: 1.0,
        rain: 1.0,
        shadows: false,
    },
    Weather {
        id: 8,
        name: "clear sunset",
        sun_dir: SUNSET_SUN,
        sun_diffuse: [1.0, 0.62, 0.35],
        sun_specular: 0.4,
        ambient: [0.26, 0.22, 0.22],
        sky_top: [0.25, 0.25, 0.5],
        sky_horizon: [0.98, 0.6, 0.35],
        fog_start: 0.0,
        fog_end: 0.0,
        fog_rgb: [0.0, 0.0, 0.0],
        wet: 0.0,
        rain: 0.0,
        shadows: true,
    },
    Weather {
        id: 4,
        name: "wet cloudy noon",
        sun_dir: NOON_SUN,
        sun_diffuse: [0.45, 0.46, 0.48],
        sun_specular: 0.5,
        ambient: [0.45, 0.45, 0.47],
        sky_top: [0.55, 0.57, 0.6],
        sky_horizon: [0.72, 0.73, 0.75],
        fog_start: 60.0,
        fog_end: 300.0,
        fog_rgb: [0.68, 0.69, 0.71],
        wet: 0.7,
        rain: 0.0,
        shadows: false,
    },
    Weather {
        id: 14,
        name: "soft rainy sunset",
        sun_dir: SUNSET_SUN,
        sun_diffuse: [0.7, 0.45, 0.3],
        sun_specular: 0.4,
        ambient: [0.3, 0.27, 0.28],
        sky_top: [0.3, 0.28, 0.4],
        sky_horizon: [0.75, 0.5, 0.4],
        fog_start: 25.0,
        fog_end: 180.0,
        fog_rgb: [0.55, 0.45, 0.42],
        wet: 0.8,
        rain: 0.4,
        shadows: false,
    },
];

#[derive(Debug, thiserror::Error)]
#[error(
    "unknown weather id {0}: the presets are 1 clear noon, 3 clear after rain, 6 heavy rain noon, 8 clear sunset, 4 wet cloudy noon, 14 soft rainy \
        sunset"
)]
pub struct UnknownWeather(pub u32);

impl Weather {
    pub fn by_id(id: u32) -> Result<Weather, UnknownWeather> {
        PRESETS.iter().copied().find(|w| w.id == id).ok_or(UnknownWeather(id))
    }

    /// This weather with its sun's shadows kept (`on`) or turned off: shadows cost
    /// about 6 ms a render on llvmpipe (README, Throughput), so fast collections and
    /// runs may leave them out (`--no-shadows`).
    pub fn shadowed(mut self, on: bool) -> Weather {
        self.shadows &= on;
        self
    }
}
