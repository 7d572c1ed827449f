//! Imitation-learning datasets in the layout of the original CIL dataset: HDF5 files of
//! 200 rows, `rgb` (200 x 88 x 200 x 3, uint8) and `targets` (200 x 28, float32, the
//! protocol's column order), plus mjdrive's own datasets in the same files: `depth`
//! (active depth as the 0..255 network channel), `depth_m` (raw depth, uint16 mm),
//! `seg` (class ids), `camera` (0 centre, 1 left, 2 right) and `trace` (episode, frame,
//! weather) so any row leads back to its episode in `episodes.jsonl`. On-policy rounds
//! (`bench dagger`) add `driver` (0: the expert's control drove the frame, 1: the
//! learner's); the labels are always the expert's.
//!
//! A row is one camera image of one frame; each frame gives three rows (centre, left,
//! right) whose steering labels carry the protocol's side-camera correction.

use hdf5_metno as hdf5;
use std::path::{Path, PathBuf};

pub const ROWS_PER_FILE: usize = 200;
pub const H: usize = 88;
pub const W: usize = 200;
pub const TARGETS: usize = 28;
/// Deflate level of the image datasets: measured fastest for its size (README, Datasets).
pub const DEFLATE_LEVEL: u8 = 3;

/// Column indices of `targets`.
pub mod col {
    pub const STEER: usize = 0;
    pub const GAS: usize = 1;
    pub const BRAKE: usize = 2;
    pub const HAND_BRAKE: usize = 3;
    pub const REVERSE: usize = 4;
    pub const STEER_NOISE: usize = 5;
    pub const GAS_NOISE: usize = 6;
    pub const BRAKE_NOISE: usize = 7;
    pub const POS_X: usize = 8;
    pub const POS_Y: usize = 9;
    pub const SPEED: usize = 10;
    pub const COLLISION_OTHER: usize = 11;
    pub const COLLISION_PEDESTRIANS: usize = 12;
    pub const COLLISION_CARS: usize = 13;
    pub const OPPOSITE_LANE: usize = 14;
    pub const SIDEWALK: usize = 15;
    pub const ACCEL_X: usize = 16;
    pub const PLATFORM_TIME: usize = 19;
    pub const GAME_TIME: usize = 20;
    pub const ORIENT_X: usize = 21;
    pub const COMMAND: usize = 24;
    pub const NOISE: usize = 25;
    pub const CAMERA: usize = 26;
    pub const ANGLE: usize = 27;
}

/// The side-camera steering correction of the protocol: with theta = 30 degrees (rad)
/// and v in km/h, min(6 atan(6 theta / (v + 0.05)) / pi, 0.3). The left camera's label
/// is steer + delta, the right camera's steer - delta (positive steer is right).
pub fn side_correction(speed_ms: f64) -> f64 {
    let theta = 30f64.to_radians();
    let v = speed_ms.abs() * 3.6;
    (6.0 * (6.0 * theta / (v + 0.05)).atan() / std::f64::consts::PI).min(0.3)
}

/// The expert's steer of a row's frame, as its centre camera's label: a side camera's
/// row less its correction (`side_correction` at the row's speed). Where the side
/// label was clamped at +-1 it gives the clamp less the correction.
pub fn centre_steer(targets: &[f32]) -> f32 {
    let delta = side_correction(targets[col::SPEED] as f64) as f32;
    match targets[col::CAMERA] as u8 {
        1 => targets[col::STEER] - delta,
        2 => targets[col::STEER] + delta,
        _ => targets[col::STEER],
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{path}: {msg}")]
    File { path: String, msg: String },
    #[error("{path}: dataset '{name}' has shape {found:?}, expected {expected:?}")]
    Shape { path: String, name: String, found: Vec<usize>, expected: Vec<usize> },
    #[error("{path}: dataset '{name}' is {found}, expected {expected}")]
    Dtype { path: String, name: String, found: String, expected: &'static str },
}

fn fe(path: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::File { path: path.display().to_string(), msg: e.to_string() }
}

/// Rows of one file, kept as flat arrays in row-major order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Chunk {
    pub rgb: Vec<u8>,
    pub targets: Vec<f32>,
    pub depth: Vec<u8>,
    pub depth_m: Vec<u16>,
    pub seg: Vec<u8>,
    pub camera: Vec<u8>,
    pub trace: Vec<u32>,
    /// Who drove each row's frame (`DRIVER_EXPERT`, `DRIVER_LEARNER`): on-policy rounds
    /// only; empty (and not written) in expert collections, whose files stay as they were.
    pub driver: Vec<u8>,
    /// Every branch's label (follow, left, right, straight; steer, throttle, brake),
    /// NaN where the expert could not tell (`branch_targets`, [n, 4, 3]): on-policy
    /// rounds with `all_branches` only; empty (and not written) otherwise.
    pub branches: Vec<f32>,
}

/// Values of the `driver` dataset.
pub const DRIVER_EXPERT: u8 = 0;
pub const DRIVER_LEARNER: u8 = 1;

impl Chunk {
    pub fn rows(&self) -> usize {
        self.camera.len()
    }

    /// Writes the chunk to `path` (created anew). Object timestamps are off, so the same
    /// data gives the same bytes.
    pub fn write(&self, path: &Path, meta: &str) -> Result<(), DatasetError> {
        let n = self.rows();
        let f = hdf5::File::create(path).map_err(|e| fe(path, e))?;
        let put = |name: &str, r: Result<hdf5::Dataset, hdf5::Error>| r.map(|_| ()).map_err(|e| fe(path, format!("writing {name}: {e}")));
        macro_rules! ds {
            ($name:expr, $data:expr, $shape:expr) => {{
                let a = ndarray::ArrayView::from_shape($shape, &$data[..]).map_err(|e| fe(path, e))?;
                put($name, f.new_dataset_builder().obj_track_times(false).with_data(&a).create($name))?;
            }};
            // Images: one chunk per row, byte-shuffled and deflated (h5py reads deflate
            // with no plugin); a reader of one row decompresses one image.
            ($name:expr, $data:expr, $shape:expr, $chunk:expr) => {{
                let a = ndarray::ArrayView::from_shape($shape, &$data[..]).map_err(|e| fe(path, e))?;
                put(
                    $name,
                    f.new_dataset_builder()
                        .obj_track_times(false)
                        .chunk($chunk)
                        .shuffle()
                        .deflate(DEFLATE_LEVEL)
                        .with_data(&a)
                        .create($name),
                )?;
            }};
        }
        ds!("rgb", self.rgb, (n, H, W, 3), (1, H, W, 3));
        ds!("targets", self.targets, (n, TARGETS));
        ds!("depth", self.depth, (n, H, W), (1, H, W));
        ds!("depth_m", self.depth_m, (n, H, W), (1, H, W));
        ds!("seg", self.seg, (n, H, W), (1, H, W));
        ds!("camera", self.camera, (n,));
        ds!("trace", self.trace, (n, 3));
        if !self.driver.is_empty() {
            ds!("driver", self.driver, (n,));
        }
        if !self.branches.is_empty() {
            ds!("branch_targets", self.branches, (n, 4, 3));
        }
        let m = meta.as_bytes();
        ds!("meta", m, (m.len(),));
        Ok(())
    }

    /// Reads and checks a file: every dataset present, with the right dtype and shape.
    pub fn read(path: &Path) -> Result<Chunk, DatasetError> {
        let f = hdf5::File::open(path).map_err(|e| fe(path, e))?;
        let n = f.dataset("targets").map_err(|e| fe(path, e))?.shape().first().copied().unwrap_or(0);
        macro_rules! get {
            ($name:expr, $t:ty, $tn:expr, $shape:expr) => {{
                let d = f.dataset($name).map_err(|e| fe(path, format!("dataset '{}': {e}", $name)))?;
                let shape: Vec<usize> = $shape;
                if d.shape() != shape {
                    return Err(DatasetError::Shape {
                        path: path.display().to_string(),
                        name: $name.into(),
                        found: d.shape(),
                        expected: shape,
                    });
                }
                let dt = d.dtype().map_err(|e| fe(path, e))?;
                if !dt.is::<$t>() {
                    return Err(DatasetError::Dtype {
                        path: path.display().to_string(),
                        name: $name.into(),
                        found: format!("{:?}", dt.to_descriptor().ok()),
                        expected: $tn,
                    });
                }
                d.read_raw::<$t>().map_err(|e| fe(path, format!("reading '{}': {e}", $name)))?
            }};
        }
        Ok(Chunk {
            rgb: get!("rgb", u8, "uint8", vec![n, H, W, 3]),
            targets: get!("targets", f32, "float32", vec![n, TARGETS]),
            depth: get!("depth", u8, "uint8", vec![n, H, W]),
            depth_m: get!("depth_m", u16, "uint16", vec![n, H, W]),
            seg: get!("seg", u8, "uint8", vec![n, H, W]),
            camera: get!("camera", u8, "uint8", vec![n]),
            trace: get!("trace", u32, "uint32", vec![n, 3]),
            driver: if f.link_exists("driver") { get!("driver", u8, "uint8", vec![n]) } else { vec![] },
            branches: if f.link_exists("branch_targets") { get!("branch_targets", f32, "float32", vec![n, 4, 3]) } else { vec![] },
        })
    }

    pub fn target(&self, row: usize, c: usize) -> f32 {
        self.targets[row * TARGETS + c]
    }
}

/// The data files of a dataset folder, in name order.
pub fn files(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| fe(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "h5"))
        .collect();
    v.sort();
    Ok(v)
}

/// Below this forward speed (m/s) the expert counts as standing still.
pub const WAITING_SPEED: f32 = 0.1;

/// The expert waits (at a light or behind traffic): it stands still with more brake than
/// throttle. `skip_waiting` trains without these rows; standing still with throttle is
/// pulling away, and stays.
pub fn waits(speed: f32, throttle: f32, brake: f32) -> bool {
    speed < WAITING_SPEED && brake > throttle
}

/// A brake label that reaches the car: above the released agent's
/// `BRAKE_DEADBAND`, below which its post-processing zeroes the brake. In f32,
/// as the agent's tensor comparison casts the scalar to the tensor's dtype.
pub fn brakes(brake: f32) -> bool {
    brake > BRAKE_DEADBAND as f32
}

/// Upper edges (m/s) of the speed bands of `Stats::frames_per_speed`; the last band is
/// open. The low bands are narrow because that is where a learned driver either pulls
/// away or stalls (the inertia problem).
pub const SPEED_BANDS: [f32; 5] = [WAITING_SPEED, 0.5, 1.0, 2.0, 5.0];

/// The expert's longitudinal labels in one speed band, over the centre-camera frames.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SpeedBand {
    /// "lo-hi" in m/s; the last band is "lo-".
    pub band: String,
    pub frames: usize,
    /// Frames where the expert waits (`waits`): the ones `skip_waiting` leaves out.
    pub waiting: usize,
    /// Over the other frames (what a `skip_waiting` training sees): the mean throttle and
    /// brake labels and the share of frames whose brake would reach the car (`brakes`).
    pub kept_throttle_mean: f64,
    pub kept_brake_mean: f64,
    pub kept_braking_share: f64,
    /// The share of those frames on the throttle: beside the braking share it shows
    /// labels split between two answers at one speed, whose median an L1 fit learns.
    pub kept_throttle_share: f64,
}

/// The speed band (index into `SPEED_BANDS`, the open last band included) of a speed.
pub fn speed_band(v: f32) -> usize {
    SPEED_BANDS.iter().position(|&hi| v < hi).unwrap_or(SPEED_BANDS.len())
}

/// Band `i`'s name: "lo-hi" in m/s, the open last band "lo-".
pub fn speed_band_name(i: usize) -> String {
    let lo = if i == 0 { 0.0 } else { SPEED_BANDS[i - 1] };
    SPEED_BANDS.get(i).map_or(format!("{lo}-"), |hi| format!("{lo}-{hi}"))
}

fn speed_bands(labels: &[(f32, f32, f32)]) -> Vec<SpeedBand> {
    let mut sums = vec![(0usize, 0usize, 0.0f64, 0.0f64, 0usize, 0usize); SPEED_BANDS.len() + 1];
    for &(v, throttle, brake) in labels {
        let b = &mut sums[speed_band(v)];
        b.0 += 1;
        if waits(v, throttle, brake) {
            b.1 += 1;
        } else {
            b.2 += throttle as f64;
            b.3 += brake as f64;
            b.4 += brakes(brake) as usize;
            b.5 += (throttle > 0.0) as usize;
        }
    }
    sums.iter()
        .enumerate()
        .map(|(i, &(frames, waiting, throttle, brake, braking, on_throttle))| {
            let kept = (frames - waiting).max(1) as f64;
            SpeedBand {
                band: speed_band_name(i),
                frames,
                waiting,
                kept_throttle_mean: throttle / kept,
                kept_brake_mean: brake / kept,
                kept_braking_share: braking as f64 / kept,
                kept_throttle_share: on_throttle as f64 / kept,
            }
        })
        .collect()
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Stats {
    pub files: usize,
    /// Rows (camera images) and frames (centre-camera rows).
    pub rows: usize,
    pub frames: usize,
    pub hours: f64,
    pub bytes: u64,
    pub frames_per_command: std::collections::BTreeMap<String, usize>,
    pub frames_per_weather: std::collections::BTreeMap<String, usize>,
    /// Share of frames recorded while noise was on.
    pub noise_share: f64,
    /// Files that could not be read or failed a check, with why.
    pub bad_files: Vec<String>,
    /// From `episodes.jsonl`: per noise kind, the episodes driven and how many were kept
    /// (the rest were dropped for a collision, a timeout or standing still).
    pub episodes_per_noise: std::collections::BTreeMap<String, KeptShare>,
    /// The expert's throttle and brake labels by speed band (`SPEED_BANDS`): what a
    /// network is taught near a standstill, with and without the waiting frames.
    pub frames_per_speed: Vec<SpeedBand>,
    /// The same over the turn frames (commands 3 and 4): how the expert slows for a
    /// turn, the labels a junction branch learns braking from.
    pub turn_frames_per_speed: Vec<SpeedBand>,
    /// Frames where the expert pulls away from a standstill (`pulls_away`): the state
    /// every benchmark episode starts in.
    pub pull_away: usize,
    /// `pull_away` per command (2 follow, 3 left, 4 right, 5 straight): a branch that
    /// never sees one learns to brake at rest, and an episode that starts on its
    /// junction approach never sets off.
    pub pull_away_per_command: std::collections::BTreeMap<String, usize>,
    /// Frames where the expert sets off (`sets_off`: below 2 m/s on the throttle) per
    /// command: the rows a `pull_away_share` draws from.
    pub setting_off_per_command: std::collections::BTreeMap<String, usize>,
    /// Follow-lane frames approaching or on a bend outside a junction
    /// (`plan::bend_ahead`), with their labels by speed band, and their share of the
    /// follow-lane frames: only the image tells a learned driver to slow there (the
    /// rows a `bend_share` draws from). `None` when the folder does not say its town
    /// (no `collect.json`).
    pub bend_frames: Option<usize>,
    pub bend_share_of_follow: Option<f64>,
    pub bend_frames_per_speed: Vec<SpeedBand>,
}

/// The expert pulls away: standing still (below `WAITING_SPEED`) while it sets off.
pub fn pulls_away(speed: f32, throttle: f32, brake: f32) -> bool {
    speed < WAITING_SPEED && sets_off(speed, throttle, brake)
}

/// Top of the speeds (m/s) at which a frame counts as setting off (`sets_off`): the
/// low bands of `SPEED_BANDS`, where a learned driver either gets going or stalls.
pub const SETTING_OFF_SPEED: f32 = 2.0;

/// The expert sets off or keeps getting going: below `SETTING_OFF_SPEED` with throttle
/// and no more brake than throttle (`pulls_away` is its part at a standstill, below
/// `WAITING_SPEED`).
pub fn sets_off(speed: f32, throttle: f32, brake: f32) -> bool {
    speed < SETTING_OFF_SPEED && throttle > 0.0 && throttle >= brake
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct KeptShare {
    pub episodes: usize,
    pub kept: usize,
    /// kept / episodes.
    pub share: f64,
}

impl Stats {
    /// A dataset is usable when it has at least one readable file; with `strict`, every
    /// file must be readable too. The error names the folder and the first bad file.
    pub fn check(&self, dir: &Path, strict: bool) -> Result<(), DatasetError> {
        let first = || self.bad_files.first().cloned().unwrap_or_default();
        if self.files == 0 {
            let msg = if self.bad_files.is_empty() {
                "no data files (*.h5)".to_string()
            } else {
                format!("no readable data file; {} damaged, first: {}", self.bad_files.len(), first())
            };
            return Err(fe(dir, msg));
        }
        if strict && !self.bad_files.is_empty() {
            return Err(fe(dir, format!("{} damaged data file(s) (--strict), first: {}", self.bad_files.len(), first())));
        }
        Ok(())
    }
}

/// Reads every file of a dataset; a bad file is listed, never fatal here (see
/// `Stats::check`).
pub fn stats(dir: &Path) -> Result<Stats, DatasetError> {
    let mut s = Stats::default();
    let index = dir.join("episodes.jsonl");
    if index.exists() {
        // Read without the resume repair: stats never rewrite a dataset.
        let text = std::fs::read_to_string(&index).map_err(|e| fe(&index, e))?;
        for (i, l) in text.lines().enumerate() {
            let Ok(e) = serde_json::from_str::<EpisodeEntry>(l) else {
                s.bad_files.push(format!("{}: line {} is not an episode record", index.display(), i + 1));
                continue;
            };
            let k = s.episodes_per_noise.entry(e.noise.name().to_string()).or_default();
            k.episodes += 1;
            k.kept += e.is_kept() as usize;
        }
        for k in s.episodes_per_noise.values_mut() {
            k.share = k.kept as f64 / k.episodes.max(1) as f64;
        }
    }
    let mut noisy = 0;
    let mut labels = vec![];
    let mut turn_labels = vec![];
    let network = collected_network(dir)?;
    let (mut bend_labels, mut follow) = (vec![], 0usize);
    for p in files(dir)? {
        s.bytes += std::fs::metadata(&p).map(|m| m.len()).unwrap_or(0);
        match Chunk::read(&p) {
            Ok(c) => {
                s.files += 1;
                s.rows += c.rows();
                for r in 0..c.rows() {
                    if c.camera[r] != 0 {
                        continue;
                    }
                    s.frames += 1;
                    let cmd = c.target(r, col::COMMAND) as u8;
                    *s.frames_per_command.entry(format!("{cmd}")).or_default() += 1;
                    *s.frames_per_weather.entry(format!("{}", c.trace[r * 3 + 2])).or_default() += 1;
                    noisy += (c.target(r, col::NOISE) > 0.5) as usize;
                    let (v, t, b) = (c.target(r, col::SPEED), c.target(r, col::GAS), c.target(r, col::BRAKE));
                    labels.push((v, t, b));
                    if cmd == 3 || cmd == 4 {
                        turn_labels.push((v, t, b));
                    }
                    if let Some(net) = &network
                        && cmd == 2
                    {
                        follow += 1;
                        if row_bend_ahead(net, &c.targets[r * TARGETS..(r + 1) * TARGETS]).is_some() {
                            bend_labels.push((v, t, b));
                        }
                    }
                    if pulls_away(v, t, b) {
                        *s.pull_away_per_command.entry(format!("{cmd}")).or_default() += 1;
                    }
                    if sets_off(v, t, b) {
                        *s.setting_off_per_command.entry(format!("{cmd}")).or_default() += 1;
                    }
                }
            }
            Err(e) => s.bad_files.push(e.to_string()),
        }
    }
    s.hours = s.frames as f64 / 36_000.0;
    s.noise_share = if s.frames > 0 { noisy as f64 / s.frames as f64 } else { 0.0 };
    s.frames_per_speed = speed_bands(&labels);
    s.turn_frames_per_speed = speed_bands(&turn_labels);
    s.pull_away = s.pull_away_per_command.values().sum();
    if network.is_some() {
        s.bend_frames = Some(bend_labels.len());
        s.bend_share_of_follow = Some(bend_labels.len() as f64 / follow.max(1) as f64);
        s.bend_frames_per_speed = speed_bands(&bend_labels);
    }
    Ok(s)
}

/// The road network of the town a dataset was collected in, when its `collect.json`
/// says (`None` without one: a folder of copied files). A town named there that does
/// not load is an error naming the manifest: the folder was collected elsewhere.
pub fn collected_network(dir: &Path) -> Result<Option<crate::town::network::Network>, DatasetError> {
    if !dir.join("collect.json").exists() {
        return Ok(None);
    }
    let name = collected_town(dir)?;
    // The manifest keeps the path it was collected from; a clone elsewhere finds the
    // town by its name.
    let town = crate::town::Town::resolve(&name).or_else(|e| {
        let stem = Path::new(&name).file_stem().and_then(|s| s.to_str()).unwrap_or(&name).to_string();
        crate::town::Town::resolve(&stem).map_err(|_| e)
    });
    town.map(|t| Some(t.network)).map_err(|e| fe(&dir.join("collect.json"), format!("town '{name}': {e}")))
}

/// A row's recorded pose: `targets`' position and heading (rad).
pub fn row_pose(targets: &[f32]) -> (crate::town::geom::V2, f64) {
    let p = crate::town::geom::v2(targets[col::POS_X] as f64, targets[col::POS_Y] as f64);
    (p, (targets[col::ORIENT_X + 1] as f64).atan2(targets[col::ORIENT_X] as f64))
}

/// `plan::bend_ahead` at a row's recorded pose.
pub fn row_bend_ahead(net: &crate::town::network::Network, targets: &[f32]) -> Option<f64> {
    let (p, yaw) = row_pose(targets);
    crate::plan::bend_ahead(net, p, yaw)
}

/// A contact sheet: rows `index..index+count` (over all files in name order), each as
/// RGB, active depth and segmentation with its labels.
pub fn contact_sheet(dir: &Path, index: usize, count: usize) -> Result<image::RgbImage, DatasetError> {
    if count == 0 || count > 60 {
        return Err(fe(dir, "--count must be in 1..=60"));
    }
    let mut rows: Vec<(std::sync::Arc<Chunk>, usize)> = Vec::new();
    let mut skip = index;
    for f in files(dir)? {
        if rows.len() >= count {
            break;
        }
        let c = std::sync::Arc::new(Chunk::read(&f)?);
        let n = c.rows();
        if skip >= n {
            skip -= n;
            continue;
        }
        for r in skip..n.min(skip + count - rows.len()) {
            rows.push((c.clone(), r));
        }
        skip = 0;
    }
    if rows.is_empty() {
        return Err(fe(dir, format!("no row {index} (the dataset has fewer rows)")));
    }
    use crate::town::geom::{Aabb, v2};
    use image::{Rgb, RgbImage};
    let (tw, th) = (W as u32, H as u32);
    let strip = 16u32;
    let bounds = Aabb { min: v2(0.0, 0.0), max: v2((3 * tw + 20) as f64, (rows.len() as u32 * (th + strip)) as f64) };
    let mut cv = crate::town::draw::MapCanvas::new(bounds, 1.0, Rgb([255, 255, 255]));
    let px = H * W;
    let palette = crate::sensors::seg::PALETTE;
    for (k, (c, r)) in rows.iter().enumerate() {
        let y0 = k as u32 * (th + strip);
        let rgb = RgbImage::from_fn(tw, th, |x, y| {
            let o = (r * px + (y * tw + x) as usize) * 3;
            Rgb([c.rgb[o], c.rgb[o + 1], c.rgb[o + 2]])
        });
        let dep = RgbImage::from_fn(tw, th, |x, y| {
            let v = c.depth[r * px + (y * tw + x) as usize];
            Rgb([v, v, v])
        });
        let seg = RgbImage::from_fn(tw, th, |x, y| Rgb(palette[(c.seg[r * px + (y * tw + x) as usize] as usize).min(palette.len() - 1)]));
        for (i, img) in [rgb, dep, seg].iter().enumerate() {
            image::imageops::overlay(&mut cv.img, img, (i as u32 * (tw + 10)) as i64, y0 as i64);
        }
        let text = format!(
            "ROW {} CAM {} STEER {:.3} GAS {:.2} BRAKE {:.2} CMD {} V {:.1} NOISE {}",
            index + k,
            c.camera[*r],
            c.target(*r, col::STEER),
            c.target(*r, col::GAS),
            c.target(*r, col::BRAKE),
            c.target(*r, col::COMMAND),
            c.target(*r, col::SPEED),
            c.target(*r, col::NOISE)
        );
        let yc = bounds.max.y - (y0 + th + strip / 2) as f64;
        cv.label(v2(bounds.max.x / 2.0, yc), &text, 2, Rgb([255, 255, 255]));
    }
    Ok(cv.img)
}

/// The documented validation split: whole episodes are held out, never single rows, so
/// validation frames are not near-copies of training ones. Episode `e` of a collection
/// is a validation episode when `e % VALIDATION_EVERY == VALIDATION_EVERY - 1` (every
/// tenth, spread over weathers and noise kinds by the round-robin plan).
pub const VALIDATION_EVERY: u64 = 10;

pub fn is_validation_episode(e: u64) -> bool {
    e % VALIDATION_EVERY == VALIDATION_EVERY - 1
}

/// A dataset's data files split by that rule: (training files, validation files), each
/// in name order. Files are `data_EEEEE_KKK.h5`; a name without an episode is an error.
pub fn split(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), DatasetError> {
    let (mut train, mut val) = (vec![], vec![]);
    for f in files(dir)? {
        let name = f.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let e: u64 = name
            .strip_prefix("data_")
            .and_then(|r| r.split('_').next())
            .and_then(|e| e.parse().ok())
            .ok_or_else(|| fe(&f, "not a data_EEEEE_KKK.h5 file: cannot tell its episode"))?;
        if is_validation_episode(e) { val.push(f) } else { train.push(f) }
    }
    Ok((train, val))
}

/// `split` for a trainer: the training files must not be empty, and the error says
/// whether the folder holds no dataset at all or only held-out episodes.
pub fn training_split(dir: &Path) -> Result<(Vec<PathBuf>, Vec<PathBuf>), DatasetError> {
    let (train, val) = split(dir)?;
    if train.is_empty() && val.is_empty() {
        return Err(fe(dir, "no dataset files (data_EEEEE_KKK.h5, as bench collect --out writes them)"));
    }
    if train.is_empty() {
        return Err(fe(
            dir,
            format!(
                "no training files: its {} files are all of held-out episodes (every {VALIDATION_EVERY}th episode is held out for validation)",
                val.len()
            ),
        ));
    }
    Ok((train, val))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    None,
    Lateral,
    Longitudinal,
}

impl NoiseKind {
    pub fn name(self) -> &'static str {
        match self {
            NoiseKind::None => "none",
            NoiseKind::Lateral => "lateral",
            NoiseKind::Longitudinal => "longitudinal",
        }
    }
}

/// One line of `episodes.jsonl`: what an episode was and what it kept.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeEntry {
    pub episode: u64,
    pub town: String,
    pub weather: u32,
    pub route_seed: u64,
    pub start: [f64; 3],
    pub goal: [f64; 3],
    pub seed: u64,
    pub noise: NoiseKind,
    /// "kept" (in on-policy rounds "kept: ENDING"), or why the episode was dropped.
    pub status: String,
    pub frames: usize,
    /// Frames driven and rendered, kept or not.
    pub driven: usize,
    pub files: Vec<String>,
    /// On-policy rounds (`bench dagger`): the round, and the kept frames the learner's
    /// control drove. Absent in expert collections.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learner_frames: Option<usize>,
}

impl EpisodeEntry {
    /// Whether its frames are in the data: "kept" in expert collections, "kept: ENDING"
    /// in on-policy rounds (which keep every episode, however it ended).
    pub fn is_kept(&self) -> bool {
        kept_status(&self.status)
    }
}

fn kept_status(status: &str) -> bool {
    status == "kept" || status.starts_with("kept: ")
}

/// The town a dataset was collected in: the `town` of its `collect.json` (written by
/// `bench collect`, `collect::CollectConfig`).
pub fn collected_town(dir: &Path) -> Result<String, DatasetError> {
    let manifest = dir.join("collect.json");
    let text = std::fs::read_to_string(&manifest).map_err(|e| fe(&manifest, format!("{e} (not a bench collect folder?)")))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| fe(&manifest, e))?;
    v.get("town").and_then(|t| t.as_str()).map(String::from).ok_or_else(|| fe(&manifest, "no town"))
}

/// The released CIL agent zeroes a brake below this at test time (`learn::net::postprocess`), so a
/// smaller brake never reaches the car.
pub const BRAKE_DEADBAND: f64 = 0.1;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_count_an_on_policy_rounds_episodes_as_kept() {
        // Rounds keep every episode and say how it ended; the count once took only the
        // expert collections' bare "kept" and showed a round as 0% kept.
        assert!(kept_status("kept") && kept_status("kept: timeout") && kept_status("kept: collision"));
        assert!(!kept_status("dropped: collision") && !kept_status("keptx"));
    }

    #[test]
    fn a_brake_label_at_the_deadband_does_not_reach_the_car() {
        // The agent's post-processing zeroes a brake below the deadband and keeps one
        // above it; at the deadband itself (0.1 in f32) the car gets no brake.
        assert!(!brakes(0.0) && !brakes(0.1) && !brakes(0.099));
        assert!(brakes(0.1001) && brakes(1.0));
        let bands = speed_bands(&[(0.0, 0.7, 0.1), (0.0, 0.7, 0.2), (3.0, 0.0, 0.5), (3.0, 0.5, 0.0)]);
        assert_eq!((bands[0].frames, bands[0].waiting, bands[0].kept_braking_share), (2, 0, 0.5));
        assert_eq!(bands[4].kept_braking_share, 0.5);
    }

    #[test]
    fn images_are_stored_one_deflated_chunk_per_row_and_read_back_exactly() {
        let n = 3;
        let px = H * W;
        let c = Chunk {
            rgb: (0..n * px * 3).map(|i| (i % 251) as u8).collect(),
            targets: (0..n * TARGETS).map(|i| i as f32 * 0.5).collect(),
            depth: (0..n * px).map(|i| (i % 256) as u8).collect(),
            depth_m: (0..n * px).map(|i| (i % 60_000) as u16).collect(),
            seg: (0..n * px).map(|i| (i % 5) as u8).collect(),
            camera: vec![0, 1, 2],
            trace: (0..n * 3).map(|i| i as u32).collect(),
            driver: vec![DRIVER_EXPERT, DRIVER_LEARNER, DRIVER_LEARNER],
            branches: (0..n * 12).map(|i| i as f32 * 0.25 - 1.0).collect(),
        };
        let p = std::env::temp_dir().join(format!("mjdrive-chunk-{}.h5", std::process::id()));
        c.write(&p, "{}").unwrap();
        assert_eq!(Chunk::read(&p).unwrap(), c);
        // An expert collection's file has no `driver` dataset and reads back without one.
        let expert = Chunk { driver: vec![], branches: vec![], ..c.clone() };
        expert.write(&p, "{}").unwrap();
        assert!(!hdf5::File::open(&p).unwrap().link_exists("driver"));
        assert_eq!(Chunk::read(&p).unwrap(), expert);
        c.write(&p, "{}").unwrap();
        let f = hdf5::File::open(&p).unwrap();
        for (name, chunk) in [("rgb", vec![1, H, W, 3]), ("depth", vec![1, H, W]), ("depth_m", vec![1, H, W]), ("seg", vec![1, H, W])] {
            let d = f.dataset(name).unwrap();
            assert_eq!(d.chunk(), Some(chunk), "{name}");
            assert!(d.filters().iter().any(|x| matches!(x, hdf5::filters::Filter::Deflate(_))), "{name}: {:?}", d.filters());
        }
        std::fs::remove_file(&p).ok();
    }

    #[test]
    fn speed_bands_count_the_waiting_frames_apart_from_what_skip_waiting_keeps() {
        // Centre-camera frames only: a lateral camera's row repeats its frame's labels.
        let n = 8;
        let px = H * W;
        // (speed, throttle, brake) per row: 0-2 wait, 3 pulls away, 4 slows to a stop,
        // 5 brakes lightly while moving (not braking: below the deadband), 6 cruises, 7 is a
        // lateral camera that would wait.
        let labels = [
            (0.0, 0.0, 1.0),
            (0.05, 0.0, 0.5),
            (0.09, 0.1, 0.2),
            (0.0, 0.8, 0.0),
            (0.3, 0.0, 0.6),
            (3.0, 0.2, 0.05),
            (9.0, 0.4, 0.0),
            (0.0, 0.0, 1.0),
        ];
        let mut targets = vec![0.0; n * TARGETS];
        for (r, &(v, g, b)) in labels.iter().enumerate() {
            (targets[r * TARGETS + col::SPEED], targets[r * TARGETS + col::GAS], targets[r * TARGETS + col::BRAKE]) = (v, g, b);
        }
        // The 3 and 9 m/s frames are turn frames.
        (targets[5 * TARGETS + col::COMMAND], targets[6 * TARGETS + col::COMMAND]) = (4.0, 3.0);
        let c = Chunk {
            rgb: vec![0; n * px * 3],
            targets,
            depth: vec![0; n * px],
            depth_m: vec![0; n * px],
            seg: vec![0; n * px],
            camera: vec![0, 0, 0, 0, 0, 0, 0, 1],
            trace: vec![0; n * 3],
            driver: vec![],
            branches: vec![],
        };
        let d = std::env::temp_dir().join(format!("mjdrive-speed-bands-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        c.write(&d.join("data_00000_000.h5"), "{}").unwrap();
        let st = stats(&d).unwrap();
        let b = &st.frames_per_speed;
        assert_eq!(b.iter().map(|b| b.band.as_str()).collect::<Vec<_>>(), ["0-0.1", "0.1-0.5", "0.5-1", "1-2", "2-5", "5-"]);
        assert_eq!(b.iter().map(|b| (b.frames, b.waiting)).collect::<Vec<_>>(), [(4, 3), (1, 0), (0, 0), (0, 0), (1, 0), (1, 0)]);
        assert_eq!(b.iter().map(|b| b.frames).sum::<usize>(), st.frames);
        // Below 0.1 m/s only the pull-away frame is kept: full throttle, no brake.
        assert_eq!((b[0].kept_throttle_mean, b[0].kept_brake_mean, b[0].kept_braking_share), (0.8f32 as f64, 0.0, 0.0));
        assert_eq!((b[1].kept_brake_mean, b[1].kept_braking_share), (0.6f32 as f64, 1.0));
        assert_eq!(b[4].kept_braking_share, 0.0, "a 0.05 brake never reaches the car");
        assert_eq!(b[2], SpeedBand { band: "0.5-1".into(), ..SpeedBand::default() }, "an empty band has zeros, not NaN");
        assert_eq!((b[0].kept_throttle_share, b[5].kept_throttle_share), (1.0, 1.0));
        let t = &st.turn_frames_per_speed;
        assert_eq!(t.iter().map(|b| b.frames).collect::<Vec<_>>(), [0, 0, 0, 0, 1, 1]);
        assert_eq!((t[4].kept_throttle_share, t[5].kept_throttle_share, t[5].kept_throttle_mean), (1.0, 1.0, 0.4f32 as f64));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn the_split_holds_out_whole_episodes_one_in_ten() {
        let d = std::env::temp_dir().join(format!("mjdrive-split-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for e in 0..25u64 {
            for k in 0..2 {
                std::fs::write(d.join(format!("data_{e:05}_{k:03}.h5")), b"").unwrap();
            }
        }
        let (train, val) = split(&d).unwrap();
        let names = |v: &[PathBuf]| v.iter().map(|p| p.file_name().unwrap().to_string_lossy().to_string()).collect::<Vec<_>>();
        assert_eq!(names(&val), vec!["data_00009_000.h5", "data_00009_001.h5", "data_00019_000.h5", "data_00019_001.h5"]);
        assert_eq!(train.len(), 46);
        std::fs::write(d.join("extra.h5"), b"").unwrap();
        assert!(split(&d).unwrap_err().to_string().contains("extra.h5"));
        std::fs::remove_dir_all(&d).ok();
    }
}
