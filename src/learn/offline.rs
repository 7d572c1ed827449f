//! Offline scoring of a trained CIL model (`bench cil-eval`): its controls on a
//! dataset's centre-camera frames set beside the expert's labels, per command branch and
//! per speed band. Closed-loop success says that a driver failed, not where; here the
//! same network, with the same post-processing as in `bench run`, is asked frame by frame
//! what it would do where the expert's answer is known. The speed bands are those of
//! `bench dataset stats`, so the lowest one shows what the network does where the expert
//! pulls away from a standstill and where it waits: the inertia problem behind stalled
//! drivers. Offline error predicts closed-loop driving only loosely (Codevilla et al.,
//! "On offline evaluation of vision-based driving models", 2018): a diagnosis, not a
//! score of the benchmark.

use super::model::Trained;
use crate::dataset::{self, Chunk, H, TARGETS, W, col};
use crate::learn::net::{LayerUnits, branch_of};
use crate::provenance::ModelFile;
use std::path::{Path, PathBuf};
use tch::Tensor;

/// Which episodes of a dataset are scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rows {
    /// The validation episodes (`dataset::split`), which training never sees.
    HeldOut,
    /// The episodes a model trained on this dataset learnt from.
    Training,
    All,
}

impl std::str::FromStr for Rows {
    type Err = String;
    fn from_str(s: &str) -> Result<Rows, String> {
        match s {
            "held-out" => Ok(Rows::HeldOut),
            "training" => Ok(Rows::Training),
            "all" => Ok(Rows::All),
            _ => Err(format!("unknown rows '{s}' (held-out, training, all)")),
        }
    }
}

impl Rows {
    pub fn name(self) -> &'static str {
        match self {
            Rows::HeldOut => "held-out",
            Rows::Training => "training",
            Rows::All => "all",
        }
    }
}

/// Mean absolute error of each control against the label.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Errors {
    pub steer: f64,
    pub throttle: f64,
    pub brake: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BranchEval {
    /// follow, left, right, straight (the goal command drives follow, as in `bench run`).
    pub branch: String,
    pub frames: usize,
    pub mae: Errors,
    /// Over the branch's moving frames (above `dataset::WAITING_SPEED`): the share where
    /// the expert brakes (`dataset::brakes`) and where the network's brake survives the
    /// post-processing. A branch whose network share is 0 where the expert's is not has
    /// a dead brake: it cannot slow for a car or a bend.
    pub label_braking_share: f64,
    pub braking_share: f64,
    /// Over the moving frames where the expert brakes: the head's mean brake and throttle
    /// before the post-processing, and the share whose brake passes the deadband. A dead
    /// brake with a raw brake just under `BRAKE_DEADBAND` needs a nudge; one far below it,
    /// or under its own throttle (which zeroes it), has not learnt when to brake at all.
    pub raw_brake_when_expert_brakes: f64,
    pub raw_throttle_when_expert_brakes: f64,
    pub raw_brake_past_deadband_share: f64,
}

/// One speed band. Braking: a label for which `dataset::brakes` holds (as `dataset stats` counts
/// it), a network brake that survives the post-processing (what the car would get).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BandEval {
    pub band: String,
    pub frames: usize,
    /// Frames where the expert waits (`dataset::waits`), which `skip_waiting` leaves out.
    pub waiting: usize,
    /// Over the other frames: the expert's and the network's mean throttle and braking share.
    pub label_throttle_mean: f64,
    pub label_braking_share: f64,
    pub throttle_mean: f64,
    pub braking_share: f64,
    /// Over the waiting frames: the share where the network brakes too.
    pub waiting_braking_share: f64,
}

#[derive(Debug, Clone, serde::Serialize)]
pub struct CilEval {
    /// The model folder and the checkpoint scored.
    pub model: String,
    pub checkpoint: String,
    pub variant: String,
    pub data: String,
    /// "held-out", "training" or "all".
    pub rows: String,
    /// The released agent's restart rule applied too (`--avoid-stopping`).
    pub avoid_stopping: bool,
    /// Centre-camera frames scored.
    pub frames: usize,
    pub mae: Errors,
    pub per_branch: Vec<BranchEval>,
    pub per_speed: Vec<BandEval>,
    /// The follow-lane frames approaching or on a bend outside a junction
    /// (`dataset::row_bend_ahead`): their count, errors and speed bands. Only the image
    /// tells the network to slow there. `None` when the dataset does not say its town.
    pub bend_frames: Option<usize>,
    pub bend_mae: Option<Errors>,
    pub bend_per_speed: Vec<BandEval>,
    /// The follow-lane head's steering on the bend frames with its speed input set to
    /// each of `RESPONSE_SPEEDS`, beside the expert's: a head that steers the bend at the
    /// speed the expert took it but not at cruise (a state the data hardly show: the
    /// expert slows before a bend) sweeps wide when the car arrives fast. Empty without
    /// the dataset's town.
    pub bend_steer_response: Vec<SteerResponse>,
    /// The bend frames by their distance to the corner (`BEND_DISTANCE_BANDS`): where
    /// the expert brakes and where the network does, and both throttles. The CPU
    /// learners hit something on 55-100% of their passes through Town 2's corners, the
    /// expert on none: in weather 14 they brake too little before the corner, in weather
    /// 4 they throttle inside it, where the expert coasts (results/issue37-probes/bends/).
    /// A brake learnt late shows as a network share under the expert's in the far bands,
    /// the throttle inside as a network throttle over the expert's 0 on the corner.
    /// Empty without the dataset's town.
    pub bend_per_distance: Vec<DistanceBand>,
    /// Moving frames under a turn command (left or right: the junction's approach and
    /// the turn itself).
    pub turn_frames: usize,
    /// As `bend_steer_response`, on the turn frames with their commanded head: the
    /// turn-command failures of the CPU learners enter the turn at 7 m/s and steer
    /// 0.1-0.2 where the expert, at 4 m/s, steers 0.3-0.4 (results/issue37-probes/bends/).
    /// Empty without turn frames.
    pub turn_steer_response: Vec<SteerResponse>,
    /// The measurement path's live units per layer over 0-12 m/s (`SWEEP`): a dead
    /// speed input shows as 0 live units in its last layer.
    pub speed_path: Vec<LayerUnits>,
    /// The controls for one image (the first scored frame) at several speeds, per
    /// command: a network that reads its speed input answers differently at rest and at
    /// cruise.
    pub speed_response: SpeedResponse,
    /// Live units of every fully connected ReLU layer over the first `ACTIVITY_ROWS`
    /// centre-camera rows of the first file, at their recorded speeds: dead units
    /// anywhere (a fusion layer, a late-fusion mixer) show here.
    pub unit_activity: Vec<LayerUnits>,
    pub models: Vec<ModelFile>,
    pub git_revision: String,
    pub libtorch: String,
    pub machine: String,
}

/// Bands of the distance (m) to the corner of `CilEval::bend_per_distance`: on the
/// corner (0), then up to each bound, the last ending at `plan::BEND_ZONE`.
pub const BEND_DISTANCE_BANDS: [f32; 3] = [10.0, 20.0, 30.0];

/// `CilEval::bend_per_distance`: the moving bend frames of one distance band.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DistanceBand {
    /// "0" (on the corner), "0-10", "10-20", "20-30".
    pub band: String,
    pub frames: usize,
    pub speed_mean: f64,
    /// The expert's braking share (`dataset::brakes`) and mean brake and throttle.
    pub label_braking_share: f64,
    pub label_brake_mean: f64,
    pub label_throttle_mean: f64,
    /// The network's: braking share after the post-processing, its brake before it
    /// (the head's own output, deadband or not), and its throttle after it.
    pub braking_share: f64,
    pub raw_brake_mean: f64,
    pub throttle_mean: f64,
}

/// The band of `BEND_DISTANCE_BANDS` a corner `d` m ahead falls in (0: on it).
fn distance_band(d: f32) -> usize {
    if d <= 0.0 {
        return 0;
    }
    // `plan::bend_ahead` gives nothing past BEND_ZONE, the last bound; were it to, the
    // last band would hold it.
    1 + BEND_DISTANCE_BANDS.iter().position(|&b| d <= b).unwrap_or(BEND_DISTANCE_BANDS.len() - 1)
}

fn distance_band_name(i: usize) -> String {
    match i {
        0 => "0".into(),
        1 => format!("0-{}", BEND_DISTANCE_BANDS[0]),
        _ => format!("{}-{}", BEND_DISTANCE_BANDS[i - 2], BEND_DISTANCE_BANDS[i - 1]),
    }
}

/// `CilEval::bend_per_distance` over scored bend frames (every band listed, an empty
/// one with zeros); the frames waiting (`dataset::waits`) are left out.
pub fn per_distance(frames: &[Scored]) -> Vec<DistanceBand> {
    (0..=BEND_DISTANCE_BANDS.len())
        .map(|i| {
            let of: Vec<&Scored> = frames
                .iter()
                .filter(|f| f.bend_ahead.is_some_and(|d| distance_band(d) == i) && !dataset::waits(f.speed, f.label[1], f.label[2]))
                .collect();
            let n = of.len().max(1) as f64;
            let mean = |v: &dyn Fn(&Scored) -> f32| of.iter().fold(0.0, |a, f| a + v(f) as f64) / n;
            let share = |p: &dyn Fn(&Scored) -> bool| of.iter().filter(|f| p(f)).count() as f64 / n;
            DistanceBand {
                band: distance_band_name(i),
                frames: of.len(),
                speed_mean: mean(&|f| f.speed),
                label_braking_share: share(&|f| dataset::brakes(f.label[2])),
                label_brake_mean: mean(&|f| f.label[2]),
                label_throttle_mean: mean(&|f| f.label[1]),
                braking_share: share(&|f| f.control[2] > 0.0),
                raw_brake_mean: mean(&|f| f.raw[2]),
                throttle_mean: mean(&|f| f.control[1]),
            }
        })
        .collect()
}

/// `CilEval::bend_steer_response` or `turn_steer_response` at one speed input.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SteerResponse {
    pub speed: f32,
    /// Mean |steer| of the expert's labels and of the network's post-processed steer.
    pub label_abs_steer: f64,
    pub abs_steer: f64,
    /// Mean of |network steer| / |label| over the frames whose label steers 0.2 or more:
    /// 1 steers the bend or turn as the expert did, under 1 under-steers it.
    pub steer_ratio: f64,
}

/// Speeds (m/s) of the measurement-path sweep: 0 to 12 in steps of 0.1.
pub fn sweep() -> Vec<f32> {
    (0..=120).map(|k| k as f32 / 10.0).collect()
}

/// Speeds (m/s) at which `SpeedResponse` asks the network: rest, pulling away, town
/// cruise, the suite's fastest roads.
pub const RESPONSE_SPEEDS: [f32; 4] = [0.0, 2.0, 5.0, 9.5];

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SpeedResponse {
    /// The image asked: "FILE row R".
    pub frame: String,
    pub speeds: Vec<f32>,
    /// Per branch (follow, left, right, straight): the post-processed (steer, throttle,
    /// brake) at each speed.
    pub per_branch: Vec<(String, Vec<[f32; 3]>)>,
}

impl SpeedResponse {
    /// The largest change of throttle across the speeds, over the branches.
    pub fn throttle_span(&self) -> f32 {
        self.per_branch
            .iter()
            .map(|(_, c)| c.iter().map(|x| x[1]).fold(f32::MIN, f32::max) - c.iter().map(|x| x[1]).fold(f32::MAX, f32::min))
            .fold(0.0, f32::max)
    }
}

/// The controls of `model` for the first centre-camera row of file `p` at each of
/// `RESPONSE_SPEEDS` and every command.
pub fn speed_response(model: &Trained, p: &Path) -> Result<SpeedResponse, String> {
    let c = Chunk::read(p).map_err(|e| e.to_string())?;
    let r = (0..c.rows()).find(|&r| c.camera[r] == 0).ok_or_else(|| format!("{}: no centre-camera row", p.display()))?;
    let n = RESPONSE_SPEEDS.len() as i64;
    let (rgb, depth, seg) = gather_rows(&c, &vec![r; n as usize], fine(model));
    let x = model.rows_input(&rgb, &depth, &seg).map_err(|m| format!("{}: {m}", p.display()))?;
    let speed = Tensor::from_slice(&RESPONSE_SPEEDS).view([n, 1]);
    let mut per_branch = vec![];
    for (b, name) in BRANCH_NAMES.iter().enumerate() {
        let command = Tensor::from_slice(&vec![b as i64 + 2; n as usize]);
        let a: Vec<f32> = Vec::try_from(model.act(&x, &speed, &command, false).flatten(0, -1))
            .map_err(|e| format!("{}: reading the controls: {e}", p.display()))?;
        per_branch.push((name.to_string(), a.chunks(3).map(|x| [x[0], x[1], x[2]]).collect()));
    }
    Ok(SpeedResponse { frame: format!("{} row {r}", crate::store::repo_relative(p)), speeds: RESPONSE_SPEEDS.to_vec(), per_branch })
}

/// Rows of `CilEval::unit_activity`.
pub const ACTIVITY_ROWS: usize = 200;

/// `CilEval::unit_activity` on the first `ACTIVITY_ROWS` centre-camera rows of file `p`.
pub fn unit_activity(model: &Trained, p: &Path) -> Result<Vec<LayerUnits>, String> {
    let c = Chunk::read(p).map_err(|e| e.to_string())?;
    let rows: Vec<usize> = (0..c.rows()).filter(|&r| c.camera[r] == 0).take(ACTIVITY_ROWS).collect();
    let (rgb, depth, seg) = gather_rows(&c, &rows, fine(model));
    let x = model.rows_input(&rgb, &depth, &seg).map_err(|m| format!("{}: {m}", p.display()))?;
    let speed: Vec<f32> = rows.iter().map(|&r| c.target(r, col::SPEED)).collect();
    Ok(model.unit_activity(&x, &Tensor::from_slice(&speed).view([rows.len() as i64, 1])))
}

/// The model reads the fine depth channel (`d-fine`).
fn fine(model: &Trained) -> bool {
    model.variant().inputs().contains(&crate::learn::net::Input::DepthFine)
}

/// The images of `rows` of a chunk as `Trained::rows_input` takes them: rgb [N, 88, 200,
/// 3], active depth and classes [N, 88, 200], uint8; with `fine`, the depth is the
/// float fine channel from the rows' raw depth, as training reads it.
fn gather_rows(c: &Chunk, rows: &[usize], fine: bool) -> (Tensor, Tensor, Tensor) {
    let px = H * W;
    let n = rows.len() as i64;
    let gather = |v: &[u8], k: usize| -> Vec<u8> { rows.iter().flat_map(|&r| v[r * px * k..(r + 1) * px * k].iter().copied()).collect() };
    let rgb = Tensor::from_slice(&gather(&c.rgb, 3)).view([n, H as i64, W as i64, 3]);
    let depth = if fine {
        let v: Vec<f32> =
            rows.iter().flat_map(|&r| crate::sensors::depth::active_fine_channel_mm(&c.depth_m[r * px..(r + 1) * px], W, H)).collect();
        Tensor::from_slice(&v).view([n, H as i64, W as i64])
    } else {
        Tensor::from_slice(&gather(&c.depth, 1)).view([n, H as i64, W as i64])
    };
    let seg = Tensor::from_slice(&gather(&c.seg, 1)).view([n, H as i64, W as i64]);
    (rgb, depth, seg)
}

/// One scored frame: the expert's label and the network's post-processed controls,
/// (steer, throttle, brake) each.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scored {
    pub command: u8,
    pub speed: f32,
    pub label: [f32; 3],
    pub control: [f32; 3],
    /// The commanded branch's output before the post-processing (`Net::act_parts`).
    pub raw: [f32; 3],
    /// On a follow-lane frame approaching or on a bend, the distance (m) to the corner
    /// (`dataset::row_bend_ahead`; 0 on it).
    pub bend_ahead: Option<f32>,
    /// A moving frame under a turn command (left or right).
    pub turn: bool,
    /// On a bend or turn frame, the commanded head's steer with the speed input at each
    /// of `RESPONSE_SPEEDS`; zeros elsewhere.
    pub steer_at: [f32; RESPONSE_SPEEDS.len()],
}

const BRANCH_NAMES: [&str; 4] = ["follow", "left", "right", "straight"];

fn errors(frames: &[&Scored]) -> Errors {
    let n = frames.len().max(1) as f64;
    let mean = |k: usize| frames.iter().map(|f| (f.control[k] - f.label[k]).abs() as f64).sum::<f64>() / n;
    Errors { steer: mean(0), throttle: mean(1), brake: mean(2) }
}

/// The tallies of `CilEval` over scored frames: overall errors, per branch, per speed
/// band (every band listed, an empty one with zeros).
pub fn tally(frames: &[Scored]) -> (Errors, Vec<BranchEval>, Vec<BandEval>) {
    let all: Vec<&Scored> = frames.iter().collect();
    let per_branch = (0..4)
        .map(|b| {
            let of: Vec<&Scored> = frames.iter().filter(|f| branch_of(f.command) == b as i64).collect();
            let moving: Vec<&&Scored> = of.iter().filter(|f| f.speed >= dataset::WAITING_SPEED).collect();
            let share = |p: &dyn Fn(&Scored) -> bool| moving.iter().filter(|f| p(f)).count() as f64 / moving.len().max(1) as f64;
            let braking: Vec<&&&Scored> = moving.iter().filter(|f| dataset::brakes(f.label[2])).collect();
            let n = braking.len().max(1) as f64;
            // Folded from +0: an empty sum of f64 is -0, which reads oddly in the JSON.
            let raw_mean = |k: usize| braking.iter().fold(0.0, |a, f| a + f.raw[k] as f64) / n;
            BranchEval {
                branch: BRANCH_NAMES[b].into(),
                frames: of.len(),
                mae: errors(&of),
                label_braking_share: share(&|f| dataset::brakes(f.label[2])),
                braking_share: share(&|f| f.control[2] > 0.0),
                raw_brake_when_expert_brakes: raw_mean(2),
                raw_throttle_when_expert_brakes: raw_mean(1),
                raw_brake_past_deadband_share: braking.iter().filter(|f| dataset::brakes(f.raw[2])).count() as f64 / n,
            }
        })
        .collect();
    let label_brakes = |f: &Scored| dataset::brakes(f.label[2]);
    let per_speed = (0..=dataset::SPEED_BANDS.len())
        .map(|i| {
            let (waiting, kept): (Vec<&Scored>, Vec<&Scored>) =
                frames.iter().filter(|f| dataset::speed_band(f.speed) == i).partition(|f| dataset::waits(f.speed, f.label[1], f.label[2]));
            let share = |of: &[&Scored], p: &dyn Fn(&Scored) -> bool| of.iter().filter(|f| p(f)).count() as f64 / of.len().max(1) as f64;
            let mean = |of: &[&Scored], v: &dyn Fn(&Scored) -> f32| of.iter().map(|f| v(f) as f64).sum::<f64>() / of.len().max(1) as f64;
            BandEval {
                band: dataset::speed_band_name(i),
                frames: waiting.len() + kept.len(),
                waiting: waiting.len(),
                label_throttle_mean: mean(&kept, &|f| f.label[1]),
                label_braking_share: share(&kept, &label_brakes),
                throttle_mean: mean(&kept, &|f| f.control[1]),
                braking_share: share(&kept, &|f| f.control[2] > 0.0),
                waiting_braking_share: share(&waiting, &|f| f.control[2] > 0.0),
            }
        })
        .collect();
    (errors(&all), per_branch, per_speed)
}

/// `CilEval::bend_steer_response` over scored bend frames, or `turn_steer_response`
/// over turn frames.
pub fn steer_response(frames: &[Scored]) -> Vec<SteerResponse> {
    let n = frames.len().max(1) as f64;
    let steering: Vec<&Scored> = frames.iter().filter(|f| f.label[0].abs() >= 0.2).collect();
    let label_abs_steer = frames.iter().map(|f| f.label[0].abs() as f64).sum::<f64>() / n;
    RESPONSE_SPEEDS
        .iter()
        .enumerate()
        .map(|(j, &speed)| SteerResponse {
            speed,
            label_abs_steer,
            abs_steer: frames.iter().map(|f| f.steer_at[j].abs() as f64).sum::<f64>() / n,
            steer_ratio: steering.iter().map(|f| (f.steer_at[j] / f.label[0]).abs() as f64).sum::<f64>() / steering.len().max(1) as f64,
        })
        .collect()
}

/// A frame of `CilEval::turn_steer_response`: moving under a turn command.
pub fn is_turn_frame(command: u8, speed: f32) -> bool {
    use crate::plan::Command;
    (command == Command::Left.code() || command == Command::Right.code()) && speed >= dataset::WAITING_SPEED
}

/// Rows scored per forward pass: keeps memory flat.
const BATCH: usize = 50;

/// The network's post-processed controls on the centre-camera rows of one data file.
fn score_file(model: &Trained, p: &Path, restart: bool, net: Option<&crate::town::network::Network>) -> Result<Vec<Scored>, String> {
    let c = Chunk::read(p).map_err(|e| e.to_string())?;
    let centre: Vec<usize> = (0..c.rows()).filter(|&r| c.camera[r] == 0).collect();
    let mut out = Vec::with_capacity(centre.len());
    for rows in centre.chunks(BATCH) {
        let n = rows.len() as i64;
        let (rgb, depth, seg) = gather_rows(&c, rows, fine(model));
        let x = model.rows_input(&rgb, &depth, &seg).map_err(|m| format!("{}: {m}", p.display()))?;
        let speed: Vec<f32> = rows.iter().map(|&r| c.target(r, col::SPEED)).collect();
        let command: Vec<i64> = rows.iter().map(|&r| c.target(r, col::COMMAND) as i64).collect();
        let (raw, a) = model.act_parts(&x, &Tensor::from_slice(&speed).view([n, 1]), &Tensor::from_slice(&command), restart);
        let read = |t: Tensor| -> Result<Vec<f32>, String> {
            Vec::try_from(t.flatten(0, -1)).map_err(|e| format!("{}: reading the controls: {e}", p.display()))
        };
        let (raw, a) = (read(raw)?, read(a)?);
        let bend_at = |r: usize| {
            let follow = c.target(r, col::COMMAND) as u8 == crate::plan::Command::FollowLane.code();
            net.filter(|_| follow).and_then(|n| dataset::row_bend_ahead(n, &c.targets[r * TARGETS..(r + 1) * TARGETS])).map(|d| d as f32)
        };
        let ahead: Vec<Option<f32>> = rows.iter().map(|&r| bend_at(r)).collect();
        let turn: Vec<bool> = (0..rows.len()).map(|k| is_turn_frame(command[k] as u8, speed[k])).collect();
        // The bend and turn rows again at every response speed, under their own command:
        // one pass per speed over them.
        let probed: Vec<usize> = (0..rows.len()).filter(|&k| ahead[k].is_some() || turn[k]).collect();
        let mut steer_at = vec![[0f32; RESPONSE_SPEEDS.len()]; rows.len()];
        if !probed.is_empty() {
            let idx = Tensor::from_slice(&probed.iter().map(|&k| k as i64).collect::<Vec<_>>());
            let xb = x.index_select(0, &idx);
            let cmd = Tensor::from_slice(&probed.iter().map(|&k| command[k]).collect::<Vec<_>>());
            let m = probed.len();
            for (j, &v) in RESPONSE_SPEEDS.iter().enumerate() {
                let sp = Tensor::from_slice(&vec![v; m]).view([m as i64, 1]);
                let b = read(model.act_parts(&xb, &sp, &cmd, restart).1)?;
                for (i, &k) in probed.iter().enumerate() {
                    steer_at[k][j] = b[i * 3];
                }
            }
        }
        for (k, &r) in rows.iter().enumerate() {
            let control = [a[k * 3], a[k * 3 + 1], a[k * 3 + 2]];
            if control.iter().any(|v| !v.is_finite()) {
                return Err(format!("{}: row {r}: the network gave a non-finite control {control:?}", p.display()));
            }
            let command = c.target(r, col::COMMAND) as u8;
            out.push(Scored {
                command,
                speed: speed[k],
                label: [c.target(r, col::STEER), c.target(r, col::GAS), c.target(r, col::BRAKE)],
                control,
                raw: [raw[k * 3], raw[k * 3 + 1], raw[k * 3 + 2]],
                bend_ahead: ahead[k],
                turn: turn[k],
                steer_at: steer_at[k],
            });
        }
    }
    Ok(out)
}

/// Scores `model` on the `rows` episodes of dataset `data`; `progress` gets (files done,
/// files). No file to score is an error naming the folder.
pub fn evaluate(
    model: &Trained,
    data: &Path,
    rows: Rows,
    restart: bool,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<CilEval, String> {
    let (train, val) = dataset::split(data).map_err(|e| e.to_string())?;
    let files: Vec<PathBuf> = match rows {
        Rows::HeldOut => val,
        Rows::Training => train,
        Rows::All => train.into_iter().chain(val).collect(),
    };
    if files.is_empty() {
        return Err(format!("{}: no {} episodes to score (every 10th episode, from episode 9, is held out)", data.display(), rows.name()));
    }
    let net = dataset::collected_network(data).map_err(|e| e.to_string())?;
    let mut frames = vec![];
    for (k, f) in files.iter().enumerate() {
        frames.extend(score_file(model, f, restart, net.as_ref())?);
        progress(k + 1, files.len());
    }
    let (mae, per_branch, per_speed) = tally(&frames);
    let bends: Vec<Scored> = frames.iter().filter(|f| f.bend_ahead.is_some()).copied().collect();
    let (bend_mae, _, bend_per_speed) = tally(&bends);
    let bend_steer_response = steer_response(&bends);
    let bend_per_distance = per_distance(&bends);
    let turns: Vec<Scored> = frames.iter().filter(|f| f.turn).copied().collect();
    // No turn frames, no figures (a bend response without bends is zeros, kept so for
    // the committed tables).
    let turn_steer_response = if turns.is_empty() { vec![] } else { steer_response(&turns) };
    let sweep = sweep();
    let speed_path = model.measurement_units(&Tensor::from_slice(&sweep).view([sweep.len() as i64, 1]));
    let speed_response = speed_response(model, &files[0])?;
    let unit_activity = unit_activity(model, &files[0])?;
    Ok(CilEval {
        model: crate::store::repo_relative(&model.dir),
        checkpoint: crate::store::repo_relative(&model.weights),
        variant: model.variant().name.clone(),
        data: crate::store::repo_relative(data),
        rows: rows.name().into(),
        avoid_stopping: restart,
        frames: frames.len(),
        mae,
        per_branch,
        per_speed,
        bend_frames: net.as_ref().map(|_| bends.len()),
        bend_mae: net.as_ref().map(|_| bend_mae),
        bend_per_speed: if net.is_some() { bend_per_speed } else { vec![] },
        bend_steer_response: if net.is_some() { bend_steer_response } else { vec![] },
        bend_per_distance: if net.is_some() { bend_per_distance } else { vec![] },
        turn_frames: turns.len(),
        turn_steer_response,
        speed_path,
        speed_response,
        unit_activity,
        models: model.files().to_vec(),
        git_revision: crate::provenance::GIT_REVISION.to_string(),
        libtorch: crate::provenance::libtorch_version(),
        machine: crate::provenance::machine(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f(command: u8, speed: f32, label: [f32; 3], control: [f32; 3]) -> Scored {
        Scored { command, speed, label, control, raw: control, bend_ahead: None, turn: false, steer_at: [0.0; RESPONSE_SPEEDS.len()] }
    }

    #[test]
    fn turn_frames_are_the_moving_ones_under_a_turn_command() {
        use crate::plan::Command;
        assert!(is_turn_frame(Command::Left.code(), 4.0) && is_turn_frame(Command::Right.code(), dataset::WAITING_SPEED));
        assert!(!is_turn_frame(Command::Left.code(), 0.0), "waiting at the junction");
        assert!(!is_turn_frame(Command::Straight.code(), 4.0) && !is_turn_frame(Command::FollowLane.code(), 4.0));
    }

    #[test]
    fn a_brake_learnt_late_on_the_approach_shows_in_the_far_distance_bands() {
        // The expert brakes 0.25 from 25 m out; the network only from 8 m, and gives a
        // raw 0.05 (under the deadband, so no brake after the post-processing) at 25 m.
        let at =
            |d: f32, label: [f32; 3], control: [f32; 3], raw: [f32; 3]| Scored { bend_ahead: Some(d), raw, ..f(2, 7.0, label, control) };
        let frames = [
            at(25.0, [0.0, 0.0, 0.25], [0.0, 0.3, 0.0], [0.0, 0.3, 0.05]),
            at(15.0, [0.0, 0.0, 0.25], [0.0, 0.3, 0.0], [0.0, 0.3, 0.07]),
            at(8.0, [0.0, 0.0, 0.25], [0.0, 0.0, 0.3], [0.0, 0.0, 0.3]),
            at(0.0, [0.0, 0.2, 0.0], [0.0, 0.2, 0.0], [0.0, 0.2, 0.0]),
            // Waiting on the corner (behind a car): left out.
            Scored { bend_ahead: Some(0.0), ..f(2, 0.0, [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]) },
        ];
        let b = per_distance(&frames);
        assert_eq!(b.iter().map(|b| b.band.as_str()).collect::<Vec<_>>(), ["0", "0-10", "10-20", "20-30"]);
        assert_eq!(b.iter().map(|b| b.frames).collect::<Vec<_>>(), [1, 1, 1, 1]);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(b[3].label_braking_share, 1.0) && close(b[3].braking_share, 0.0) && close(b[3].raw_brake_mean, 0.05), "{b:?}");
        assert!(close(b[1].braking_share, 1.0) && close(b[1].label_brake_mean, 0.25), "{b:?}");
        assert!(close(b[0].label_braking_share, 0.0) && close(b[0].throttle_mean, 0.2) && close(b[0].speed_mean, 7.0), "{b:?}");
        assert_eq!((distance_band(10.0), distance_band(10.01), distance_band(30.0)), (1, 2, 3), "a bound belongs to the nearer band");
    }

    #[test]
    fn a_head_that_steers_a_bend_less_at_cruise_shows_in_the_bend_steer_response() {
        // Two bend frames the expert steers 0.4 and 0.1; the head steers them fully at
        // rest and 5 m/s, at half at 9.5 m/s.
        let at = |full: f32| [full, full, full, full / 2.0];
        let frames = [
            Scored { bend_ahead: Some(5.0), steer_at: at(0.4), ..f(2, 5.0, [0.4, 0.0, 0.0], [0.4, 0.0, 0.0]) },
            Scored { bend_ahead: Some(5.0), steer_at: at(-0.1), ..f(2, 5.0, [-0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]) },
        ];
        let r = steer_response(&frames);
        assert_eq!(r.iter().map(|b| b.speed).collect::<Vec<_>>(), RESPONSE_SPEEDS.to_vec());
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(r.iter().all(|b| close(b.label_abs_steer, 0.25)), "{r:?}");
        assert!(close(r[2].abs_steer, 0.25) && close(r[2].steer_ratio, 1.0), "{r:?}");
        // The ratio is over the frames steering 0.2 or more: the 0.4 one.
        assert!(close(r[3].abs_steer, 0.125) && close(r[3].steer_ratio, 0.5), "{r:?}");
    }

    #[test]
    fn a_network_that_brakes_where_the_expert_pulls_away_shows_in_the_standstill_band() {
        let frames = [
            // Standstill: the expert pulls away twice, the network brakes once.
            f(2, 0.0, [0.0, 0.7, 0.0], [0.0, 0.0, 0.8]),
            f(2, 0.05, [0.0, 0.7, 0.0], [0.0, 0.5, 0.0]),
            // Standstill, the expert waits: the network brakes too.
            f(3, 0.0, [0.0, 0.0, 1.0], [0.0, 0.0, 0.6]),
            // Slowing down with a brake inside the deadband (not braking for the labels).
            f(4, 0.8, [0.2, 0.0, 0.05], [0.1, 0.2, 0.0]),
            // Cruising.
            f(5, 8.0, [-0.1, 0.4, 0.0], [0.1, 0.5, 0.0]),
        ];
        let (mae, branches, bands) = tally(&frames);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(mae.steer, (0.0 + 0.0 + 0.0 + 0.1 + 0.2) / 5.0), "{mae:?}");
        assert!(close(mae.brake, (0.8 + 0.0 + 0.4 + 0.05 + 0.0) / 5.0), "{mae:?}");
        assert_eq!(
            branches.iter().map(|b| (b.branch.as_str(), b.frames)).collect::<Vec<_>>(),
            vec![("follow", 2), ("left", 1), ("right", 1), ("straight", 1)]
        );
        assert!(close(branches[3].mae.steer, 0.2));
        // Braking over the moving frames: right's one frame brakes inside the deadband
        // (not braking) and its network does not brake; none of follow's frames moves.
        assert_eq!((branches[2].label_braking_share, branches[2].braking_share), (0.0, 0.0));
        assert_eq!((branches[0].label_braking_share, branches[0].braking_share), (0.0, 0.0));
        // A follow branch that never brakes where the expert does, at cruise.
        let (_, dead, _) = tally(&[f(2, 8.0, [0.0, 0.0, 0.5], [0.0, 0.2, 0.0]), f(2, 8.0, [0.0, 0.0, 0.4], [0.0, 0.1, 0.0])]);
        assert_eq!((dead[0].label_braking_share, dead[0].braking_share), (1.0, 0.0));
        let (_, live, _) = tally(&[f(2, 8.0, [0.0, 0.0, 0.5], [0.0, 0.0, 0.3]), f(2, 8.0, [0.0, 0.3, 0.0], [0.0, 0.3, 0.0])]);
        assert_eq!((live[0].label_braking_share, live[0].braking_share), (0.5, 0.5));
        // The head's brake before the post-processing, over the frames where the expert
        // brakes: one just under the deadband, one past it but zeroed by a larger throttle.
        let raw = |label: [f32; 3], raw: [f32; 3]| Scored { raw, ..f(2, 8.0, label, [0.0, raw[1], 0.0]) };
        let (_, under, _) = tally(&[
            raw([0.0, 0.0, 0.5], [0.0, 0.05, 0.08]),
            raw([0.0, 0.0, 0.4], [0.0, 0.35, 0.2]),
            raw([0.0, 0.3, 0.0], [0.0, 0.3, 0.9]),
        ]);
        assert_eq!(under[0].braking_share, 0.0);
        assert!(close(under[0].raw_brake_when_expert_brakes, 0.14) && close(under[0].raw_throttle_when_expert_brakes, 0.2));
        assert!(close(under[0].raw_brake_past_deadband_share, 0.5), "{:?}", under[0]);
        assert_eq!(bands.len(), dataset::SPEED_BANDS.len() + 1);
        assert_eq!(bands.iter().map(|b| b.frames).sum::<usize>(), frames.len());
        let still = &bands[0];
        assert_eq!((still.frames, still.waiting), (3, 1));
        assert!(close(still.label_throttle_mean, 0.7) && close(still.label_braking_share, 0.0));
        assert!(close(still.throttle_mean, 0.25) && close(still.braking_share, 0.5));
        assert!(close(still.waiting_braking_share, 1.0));
        let slow = &bands[dataset::speed_band(0.8)];
        assert_eq!(slow.frames, 1);
        assert!(close(slow.label_braking_share, 0.0), "a label brake inside the deadband does not count");
        // An empty band reads zeros, not NaN.
        let empty = &bands[dataset::speed_band(3.0)];
        assert_eq!(empty.frames, 0);
        assert!(
            [empty.label_throttle_mean, empty.throttle_mean, empty.braking_share, empty.waiting_braking_share].iter().all(|&v| v == 0.0)
        );
    }
}
