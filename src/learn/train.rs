//! Training a CIL variant (protocol section 8): Adam, the learning rate halved every
//! `lr_halve_every` iterations, batches balanced over the branches, the loss
//! beta x weighted L1 on the active branch's (steer, throttle, brake) plus (1 - beta) x
//! L1 on speed. A model folder holds `model.json` (variant, config, data), `last.ot`
//! (weights), `adam.ot` (the optimiser's moments), `state.json` (iteration) and
//! `log.csv`; all are written atomically at each checkpoint, and the same command
//! resumes from the last one. Every random draw is seeded by (seed, iteration), so a run
//! resumed after a kill follows the same curve as one that never stopped.

use super::data::{Loader, Needs};
use super::depth::DepthModel;
use super::fit::{Adam, Folder, Prefetch, check_schedule, halved, load_checked, load_config, save_tensors, timed_steps, torch};
pub use super::fit::{TrainError, trained_to};
use super::net::{Init, Input, Net, Variant, initialise, select, to_input};
use crate::store::write_atomic;
use std::path::Path;
use tch::{Kind, Tensor, nn};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub lr: f64,
    pub lr_halve_every: u64,
    pub batch: usize,
    pub iters: u64,
    /// Weights of the steer, throttle and brake L1 terms.
    pub loss_weights: [f64; 3],
    pub beta: f64,
    /// Validation loss (held-out episodes) and a checkpoint every this many iterations.
    pub validate_every: u64,
    pub checkpoint_every: u64,
    /// Rows of the validation loss.
    pub validation_rows: usize,
    pub seed: u64,
    /// Leave out the rows where the expert stands still with the brake held (waiting at
    /// a light or behind traffic; `Loader::without_waiting`). Not in the paper: at CPU
    /// scale a network that cannot yet read lights learns "standing still -> keep
    /// braking" from them and never starts (the inertia problem of Codevilla et al.,
    /// 2019). Off when absent, so configs without it keep their hashes.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub skip_waiting: bool,
    /// With `skip_waiting`: the share (0 to 1) of the waiting rows kept all the same, a
    /// fixed choice per row (`Loader::without_waiting`). Leaving all of them out teaches
    /// the follow-lane and straight branches never to brake (none of their rows shows a
    /// car that stays stopped: results/issue36-probes/stalls/). Absent: none kept, so
    /// configs without it keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waiting_share: Option<f64>,
    /// The share (0 to 1) of each branch's draws taken from its rows of the expert
    /// setting off, below 2 m/s with the throttle on (`Loader::with_pull_away_share`;
    /// not in the paper). Every benchmark episode starts at rest, yet at rest the turn
    /// and straight-on rows are 97-99% the expert waiting at a red light, so after
    /// `skip_waiting` those branches keep 11-26 pull-away rows at rest of thousands, learn
    /// throttle 0 near junctions, and an episode that starts on a junction approach
    /// never sets off (results/issue36-probes/init/). Absent: drawn as before, so
    /// configs without it keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pull_away_share: Option<f64>,
    /// The share (0 to 1) of the follow-lane branch's draws taken from its rows
    /// approaching or on a bend outside a junction (`Loader::with_bend_share`; not in the
    /// paper): there only the image tells the network to slow. Absent: drawn as before,
    /// so configs without it keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bend_share: Option<f64>,
    /// The iteration from which `bend_share` applies: a dagger run's rounds after its
    /// warm start (`DaggerConfig::bend_share`). Absent: 0, from the start.
    #[serde(default, skip_serializing_if = "is_default")]
    pub bend_share_from: u64,
    /// Each branch's draws topped up to this share (0 to 1) of rows where the expert
    /// brakes while moving (`Loader::with_braking_share`; not in the paper), from
    /// `braking_share_from` on (0 when absent). At the data's 7% the follow-lane branch
    /// learns a brake that never reaches the car. Absent: drawn as before, so configs
    /// without it keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub braking_share: Option<f64>,
    #[serde(default, skip_serializing_if = "is_default")]
    pub braking_share_from: u64,
    /// Each branch's draws topped up to this share (0 to 1) of rows of frames where the
    /// expert steers hard while moving (`Loader::with_steer_share`; not in the paper),
    /// from `steer_share_from` on (0 when absent). Every CPU model steers the corners at
    /// about 0.7 of the expert's at its speed (results/issue37-probes/bends/). Absent:
    /// drawn as before, so configs without it keep their hashes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steer_share: Option<f64>,
    #[serde(default, skip_serializing_if = "is_default")]
    pub steer_share_from: u64,
    /// The share (0 to 1) of each batch's rows whose speed input is drawn uniformly from
    /// 0 to `SPEED_JITTER_MAX` m/s, from `speed_jitter_from` on (not in the paper). Those
    /// rows train the steer only: their throttle and brake labels belong to the real
    /// speed. The expert's steer is the road's geometry (pure pursuit), nearly the same
    /// at any speed, but it always slows before a bend, so no row shows a bend at cruise
    /// and the heads learn "fast, so steer little": on the Town 2 bend frames dagger-4's
    /// follow head steers 0.52 of the expert's with its speed input at 9.5 m/s, 0.70 at
    /// 5, and a learner that reaches a corner fast sweeps wide onto the sidewalk
    /// (results/issue37-probes/bends/). Absent: none (older hashes hold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_jitter: Option<f64>,
    #[serde(default, skip_serializing_if = "is_default")]
    pub speed_jitter_from: u64,
    /// Dropout after each layer of the speed-measurement path (0 to below 1). Absent: the
    /// protocol's 0.5 (`learn::net::SPEED_DROPOUT`), which kills the path at CPU scale
    /// (the network then cannot tell standing from cruising); the CPU configs set 0.
    /// Absent from a file when it is the protocol's, so older configs keep their hashes.
    #[serde(default = "protocol_speed_dropout", skip_serializing_if = "is_protocol_speed_dropout")]
    pub speed_dropout: f64,
    /// How the weights start (`learn::net::Init`): `torch` (PyTorch's defaults) when
    /// absent, so older configs keep their hashes; `xavier` is the released CIL model's,
    /// which keeps the perception head alive at CPU scale (results/issue36-probes/init/).
    #[serde(default, skip_serializing_if = "is_default")]
    pub init: Init,
    /// Iterations over which the learning rate ramps linearly up to `lr` (iteration k of
    /// the ramp, from 0, trains at lr x (k + 1) / lr_warmup). Adam's first steps are about
    /// lr on every weight whatever the gradient's size; the ramp keeps them small while
    /// its moment estimates settle. 0 (absent) is none.
    #[serde(default, skip_serializing_if = "is_default")]
    pub lr_warmup: u64,
    /// Batch norm on each perception tower's fc1 pre-activation (not in the protocol,
    /// whose fully connected layers have none): fc1 reads 8,192 non-negative features,
    /// so one Adam step moves a unit's pre-activation on every frame alike, and at CPU
    /// scale most units end below zero on every frame (results/issue36-probes/init/);
    /// normalised over the batch, a unit cannot. Off when absent (older hashes hold).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub fc1_norm: bool,
    /// Standardise the flattened features before fc1 (batch norm without scale or shift;
    /// not in the protocol). The features are non-negative (BN+ReLU), so a step that
    /// moves a whole row of fc1's weights alike moves the unit's pre-activation on every
    /// frame alike, by lr x the features' sum; centred, those moves cancel and a unit's
    /// mean is left to its bias. Off when absent (older hashes hold).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub feature_norm: bool,
    /// Adam's learning rate of each fully connected weight matrix of fan-in above N
    /// scaled by N / fan-in (not in the protocol; 0, absent, is none, so older hashes
    /// hold). Adam moves every weight by about lr per step, so a unit's pre-activation
    /// moves by up to lr x the sum of its inputs: perception fc1 (8,192 non-negative
    /// inputs) moves 16 times as far per step as a 512-wide layer, and its units die
    /// (results/issue36-probes/init/). With N = 512 fc1 trains at lr / 16 and the joint
    /// layer (640 inputs) at 0.8 lr; convolutions and biases keep lr.
    #[serde(default, skip_serializing_if = "is_default")]
    pub lr_fan_in: u64,
    /// From iteration `at` on the learning rate is `lr` in place of the config's (the
    /// halving goes on by the same iterations). `bench dagger` sets it from its
    /// `round_lr`: the rounds fine-tune a network that has converged at the warm start's
    /// rate, and at 1e-3 its driving swings between checkpoints as far as the rounds'
    /// data move it (results/issue37-probes/). Absent: one rate (older hashes hold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lr_step: Option<LrStep>,
    /// From iteration `at` on the L1 terms weigh `weights` in place of `loss_weights`.
    /// `bench dagger` sets it from its `round_loss_weights`. At the protocol's 0.05 the
    /// brake's gradient into the shared layers is a ninth of the throttle's, and the
    /// follow-lane head's brake stays at 0.001-0.007 on the frames where the expert
    /// brakes, far under the 0.1 deadband (results/issue37-probes/bends/). Absent: one
    /// set of weights (older hashes hold).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub loss_step: Option<LossStep>,
    /// Model selection by driving: at each validation point the checkpoint drives the
    /// protocol's three validation sets and `best.ot` keeps the one of highest V_P.
    /// Absent: no driving validation, and `cil:` drives `last.ot`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub driving: Option<DrivingValidation>,
}

/// `TrainConfig::lr_step`: the learning rate from an iteration on.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrStep {
    pub at: u64,
    pub lr: f64,
}

/// `TrainConfig::loss_step`: the L1 terms' weights (steer, throttle, brake) from an
/// iteration on, and the brake term's kind.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossStep {
    pub at: u64,
    pub weights: [f64; 3],
    /// `l2`: the brake's term is the mean squared error from `at` on; `l2-moving`: the
    /// same on the rows at or above the setting-off speed. Absent: L1, as before (older
    /// hashes hold).
    #[serde(default, skip_serializing_if = "is_default")]
    pub brake: BrakeLoss,
}

/// The brake's loss term. An L1 regressor learns the median of the labels it cannot
/// tell apart, a squared error their mean. On a DAgger round's data the expert brakes
/// on 21-38% of the follow-lane frames 0-20 m before a corner (it brakes only where the
/// learner is above its speed profile), so the median there is no brake, while the
/// learners reach the failed corners 2.7 m/s faster than the expert
/// (results/issue37-probes/bends/).
///
/// `L2Moving` squares it only on the rows whose measured speed is at least
/// `SETTING_OFF_SPEED` and keeps L1 below: the squared term on every row (round 2 of
/// dagger-cpu-4-brakes-heavy-steer-l2) stalled 11 of 50 validation episodes, because
/// near rest the expert either holds the brake or pulls away, and the mean of the two is
/// a brake over the deadband.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BrakeLoss {
    #[default]
    L1,
    L2,
    #[serde(rename = "l2-moving")]
    L2Moving,
}

/// How the validation drives run (protocol section 8: 25 episodes a set).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DrivingValidation {
    /// The suite whose conditions and pairs are driven (name or path): by default
    /// `validation` (configs/validation.toml), the benchmark's conditions on pairs of
    /// its own, so a checkpoint is never chosen on the episodes it is then scored on.
    #[serde(default = "default_suite")]
    pub suite: String,
    /// The suite's task driven (straight, one-turn, navigation, navigation-dynamic).
    pub task: String,
    /// Episodes per validation set.
    pub episodes: usize,
    /// Worker threads of the drives; 0 is one per core.
    #[serde(default)]
    pub jobs: usize,
    /// Lockstep episodes per worker (`bench run --lockstep`): the validation drives'
    /// controls depend on it. 1 when absent, as configs from before the field drove,
    /// so their hashes and selections stay as they were.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub lockstep: usize,
}

/// Leaves a field out of a config file when it has its default, so configs from before
/// the field keep their hashes.
fn is_default<T: Default + PartialEq>(x: &T) -> bool {
    *x == T::default()
}

fn one() -> usize {
    1
}

fn is_one(x: &usize) -> bool {
    *x == 1
}

fn protocol_speed_dropout() -> f64 {
    super::net::SPEED_DROPOUT
}

fn is_protocol_speed_dropout(x: &f64) -> bool {
    *x == super::net::SPEED_DROPOUT
}

fn default_suite() -> String {
    "validation".into()
}

/// A checkpoint's validation drive: the success rate (%) and episodes of each set,
/// and V_P, their weighted sum.
#[derive(Debug, Clone, PartialEq)]
pub struct DrivingScore {
    pub sets: Vec<(String, f64, usize)>,
    pub vp: f64,
}

/// Drives the checkpoint of an iteration (`iteration`, weights file) and scores it.
pub type Validate<'a> = &'a mut dyn FnMut(u64, &Path) -> Result<DrivingScore, String>;

impl TrainConfig {
    /// A config file (`configs/train/*.toml`); errors name the file and the field. The
    /// `[driving]` table's task is not checked here (training does not know the
    /// benchmark's tasks): `bench::select::load_train_config` checks both.
    pub fn load(path: &Path) -> Result<TrainConfig, TrainError> {
        load_config(path, TrainConfig::validate)
    }

    pub fn validate(&self) -> Result<(), String> {
        check_schedule(
            self.lr,
            &[
                ("lr_halve_every", self.lr_halve_every),
                ("batch", self.batch as u64),
                ("iters", self.iters),
                ("validate_every", self.validate_every),
                ("checkpoint_every", self.checkpoint_every),
                ("validation_rows", self.validation_rows as u64),
            ],
        )?;
        let pos = |name: &str, ok: bool| if ok { Ok(()) } else { Err(format!("{name} must be > 0")) };
        if !(0.0..1.0).contains(&self.speed_dropout) {
            return Err(format!("speed_dropout must be in [0, 1), got {}", self.speed_dropout));
        }
        if let Some(w) = self.waiting_share {
            if !(0.0..=1.0).contains(&w) {
                return Err(format!("waiting_share must be in [0, 1], got {w}"));
            }
            if !self.skip_waiting {
                return Err("waiting_share needs skip_waiting = true (without it every waiting row is kept)".into());
            }
        }
        if let Some(p) = self.pull_away_share
            && !(0.0..=1.0).contains(&p)
        {
            return Err(format!("pull_away_share must be in [0, 1], got {p}"));
        }
        for (name, share) in [
            ("bend_share", self.bend_share),
            ("braking_share", self.braking_share),
            ("steer_share", self.steer_share),
            ("speed_jitter", self.speed_jitter),
        ] {
            if let Some(p) = share
                && !(0.0..1.0).contains(&p)
            {
                return Err(format!("{name} must be in [0, 1), got {p}"));
            }
        }
        if let Some(s) = self.lr_step
            && !(s.lr.is_finite() && s.lr > 0.0)
        {
            return Err(format!("lr_step.lr must be > 0, got {}", s.lr));
        }
        if !(0.0..=1.0).contains(&self.beta) {
            return Err(format!("beta must be in [0, 1], got {}", self.beta));
        }
        check_loss_weights("loss_weights", self.loss_weights)?;
        if let Some(s) = self.loss_step {
            check_loss_weights("loss_step.weights", s.weights)?;
        }
        // The task's name is the benchmark's to check (`bench::select::load_train_config`).
        if let Some(d) = &self.driving {
            pos("driving.episodes", d.episodes > 0)?;
            pos("driving.lockstep", d.lockstep > 0)?;
        }
        Ok(())
    }

    pub fn head_norm(&self) -> super::net::HeadNorm {
        super::net::HeadNorm { features: self.feature_norm, fc1: self.fc1_norm }
    }

    /// The learning rate of iteration `iter` (from 0): the halving schedule of `lr` (of
    /// `lr_step`'s from its iteration), times the warm-up ramp while it lasts.
    pub fn lr_at(&self, iter: u64) -> f64 {
        let ramp = if iter < self.lr_warmup { (iter + 1) as f64 / self.lr_warmup as f64 } else { 1.0 };
        let lr = match self.lr_step {
            Some(s) if iter >= s.at => s.lr,
            _ => self.lr,
        };
        halved(lr, self.lr_halve_every, iter) * ramp
    }

    /// `speed_jitter`'s share at iteration `iter` (from 0): none before its iteration.
    pub fn speed_jitter_at(&self, iter: u64) -> Option<f64> {
        self.speed_jitter.filter(|_| iter >= self.speed_jitter_from)
    }

    /// The L1 terms' weights of iteration `iter` (from 0): `loss_step`'s from its
    /// iteration on, `loss_weights` before.
    pub fn loss_weights_at(&self, iter: u64) -> [f64; 3] {
        self.loss_step_at(iter).map_or(self.loss_weights, |s| s.weights)
    }

    /// The brake term's kind at iteration `iter`: `loss_step`'s from its iteration on,
    /// L1 before.
    pub fn brake_loss_at(&self, iter: u64) -> BrakeLoss {
        self.loss_step_at(iter).map_or(BrakeLoss::L1, |s| s.brake)
    }

    /// `loss_step` once iteration `iter` has reached it.
    fn loss_step_at(&self, iter: u64) -> Option<LossStep> {
        self.loss_step.filter(|s| iter >= s.at)
    }
}

/// What a model folder was made from; a resume with other settings is refused.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelSpec {
    pub variant: Variant,
    pub config: TrainConfig,
    pub data: String,
    /// More training folders, every episode of which trains (on-policy rounds of
    /// `bench dagger`, in round order). A run may add folders at the end and go on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub extra_data: Vec<String>,
    /// The depth model an estimated-depth variant was trained with, and its files'
    /// hashes: `cil:` drives with the same one (or refuses if it changed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_model: Option<DepthRef>,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthRef {
    pub source: super::depth::DepthSource,
    pub files: Vec<crate::provenance::ModelFile>,
}

/// The files a trainer writes into a model folder (for commands that write beside them,
/// such as `bench export`, which must not overwrite any).
pub const FOLDER_FILES: [&str; 9] =
    ["model.json", "state.json", "last.ot", "adam.ot", "log.csv", "loss.png", "best.ot", "best.json", "validation.csv"];

/// Where `bench export` may write: the TorchScript file `out` and its config sidecar
/// (`out` with `.json`) must be two files, and neither may replace a file of the model
/// folder `model` (its `model.json`, weights, state, logs, kept checkpoints).
pub fn check_export_target(model: &Path, out: &Path) -> Result<(), String> {
    let sidecar = out.with_extension("json");
    if sidecar == out {
        return Err(format!("-o {}: the output would be its own config sidecar ({}); name it .pt", out.display(), sidecar.display()));
    }
    // Compare real locations: `--model .` and `-o ./x.pt` name the same folder.
    let real = |p: &Path| -> std::path::PathBuf {
        let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
        std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf()).join(p.file_name().unwrap_or_default())
    };
    let folder = std::fs::canonicalize(model).unwrap_or_else(|_| model.to_path_buf());
    for (what, p) in [("the output", out), ("its config sidecar", sidecar.as_path())] {
        let r = real(p);
        let own = r.parent() == Some(folder.as_path()) && r.file_name().and_then(|n| n.to_str()).is_some_and(|n| FOLDER_FILES.contains(&n));
        if own || r.starts_with(folder.join("checkpoints")) {
            return Err(format!(
                "-o {}: {what} {} would overwrite the model folder's own file; write the export elsewhere or under another name (e.g. {})",
                out.display(),
                p.display(),
                model.join("export.pt").display()
            ));
        }
    }
    Ok(())
}

/// One line of `log.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct LogRow {
    pub iter: u64,
    pub loss: f64,
    pub steer: f64,
    pub throttle: f64,
    pub brake: f64,
    pub speed: f64,
    /// Validation loss (at validation iterations).
    pub val_loss: Option<f64>,
    pub lr: f64,
    pub samples_per_s: f64,
}

pub const LOG_HEADER: &str = "iteration,loss,loss_steer,loss_throttle,loss_brake,loss_speed,val_loss,lr,samples_per_s";

impl LogRow {
    fn csv(&self) -> String {
        format!(
            "{},{},{},{},{},{},{},{},{:.1}",
            self.iter,
            self.loss,
            self.steer,
            self.throttle,
            self.brake,
            self.speed,
            self.val_loss.map_or(String::new(), |v| v.to_string()),
            self.lr,
            self.samples_per_s
        )
    }
}

fn needs(v: &Variant) -> Needs {
    let all = v.inputs();
    // Estimated depth is computed from the RGB rows, never read from the sensor's.
    Needs {
        rgb: all.contains(&Input::Rgb) || v.estimated,
        depth: all.contains(&Input::Depth) && !v.estimated,
        depth_fine: all.contains(&Input::DepthFine),
        seg: all.contains(&Input::Seg),
    }
}

/// `TrainConfig::speed_jitter`'s speeds are drawn from 0 to this (m/s): the range
/// `bench cil-eval` sweeps the speed input over.
pub const SPEED_JITTER_MAX: f64 = 12.0;

/// The `crate::rng` stream of `TrainConfig::speed_jitter`'s draws.
const JITTER_STREAM: u64 = 0x6a69_7474;

/// `TrainConfig::speed_jitter` on a batch's speeds `speed` [N, 1]: the speed input, and
/// the per-row weights [N, 3] of the (steer, throttle, brake) terms, 0 on the throttle
/// and brake of a jittered row. Drawn from the project's seeded stream for `seed` (the
/// run's seed and the iteration), never from torch's global generator: the draws are the
/// same whatever else draws from torch, on any thread or device.
fn jittered(speed: &Tensor, share: f64, seed: u64) -> (Tensor, Tensor) {
    let n = speed.size()[0] as usize;
    let mut rng = crate::rng::Rng::new(seed, JITTER_STREAM);
    let (mut jit, mut drawn, mut keep) = (vec![false; n], vec![0f32; n], vec![1f32; 3 * n]);
    for k in 0..n {
        jit[k] = rng.chance(share);
        drawn[k] = rng.uniform(0.0, SPEED_JITTER_MAX) as f32;
        if jit[k] {
            keep[3 * k + 1] = 0.0;
            keep[3 * k + 2] = 0.0;
        }
    }
    let dev = speed.device();
    let jit = Tensor::from_slice(&jit).view([n as i64, 1]).to_device(dev);
    let input = Tensor::from_slice(&drawn).view([n as i64, 1]).to_device(dev).where_self(&jit, speed);
    (input, Tensor::from_slice(&keep).view([n as i64, 3]).to_device(dev))
}

/// Loss terms of a batch: (total, steer, throttle, brake, speed). `jitter`: the share of
/// rows given a drawn speed input (`TrainConfig::speed_jitter`) and the seed of its
/// draws, or none. With `brake` L2 the brake's term (and its reported part) is the
/// squared error.
#[allow(clippy::too_many_arguments)]
fn loss(
    net: &Net,
    v: &Variant,
    cfg: &TrainConfig,
    weights: [f64; 3],
    brake: BrakeLoss,
    jitter: Option<(f64, u64)>,
    b: &super::data::Batch,
    depth: Option<&DepthModel>,
    train: bool,
) -> Result<(Tensor, [f64; 4]), TrainError> {
    let n = b.speed.size()[0];
    let estimated = match depth {
        Some(m) => {
            let rgb = b
                .rgb
                .as_ref()
                .ok_or_else(|| TrainError::Torch("estimated depth needs the rgb rows".into()))?
                .permute([0, 3, 1, 2])
                .to_device(tch::Device::Cpu);
            Some(m.channel(&rgb).map_err(TrainError::Torch)?.to_device(b.speed.device()))
        }
        None => None,
    };
    let d = estimated.as_ref().or(b.depth.as_ref());
    let images: Vec<Tensor> =
        v.towers.iter().map(|t| to_input(t, n, b.rgb.as_ref(), d, b.seg.as_ref())).collect::<Result<_, _>>().map_err(TrainError::Torch)?;
    let jitter = jitter.map(|(p, seed)| jittered(&b.speed, p, seed));
    let (actions, speed) = net.forward_t(&images, jitter.as_ref().map_or(&b.speed, |j| &j.0), train);
    let squared = squared_rows(brake, &b.speed);
    let dist = |a: &Tensor, t: &Tensor| {
        // The branch-label errors are [n, branches, 3]: the rows' [n, 1] goes to [n, 1, 1].
        let rows = squared.as_ref().map(|m| if t.dim() == 3 && m.dim() == 2 { m.unsqueeze(1) } else { m.shallow_clone() });
        distances(a, t, rows.as_ref())
    };
    // Without the jitter, the expressions from before it: a run or golden that never
    // jitters keeps its bits (a mean is not bitwise a sum over a sum of ones).
    let err = match (&b.branch_targets, &b.branch_mask, &jitter) {
        // Every labelled branch of every row, each label weighing the same.
        (Some(t), Some(m), None) => {
            (dist(&actions, t) * m.unsqueeze(-1)).sum_dim_intlist([0i64, 1].as_slice(), false, Kind::Float) / m.sum(Kind::Float)
        }
        (Some(t), Some(m), Some((_, keep))) => {
            let w = m.unsqueeze(-1) * keep.unsqueeze(1);
            let dims = [0i64, 1];
            (dist(&actions, t) * &w).sum_dim_intlist(dims.as_slice(), false, Kind::Float)
                / w.sum_dim_intlist(dims.as_slice(), false, Kind::Float).clamp_min(1.0)
        }
        (_, _, None) => dist(&select(&actions, &b.branch), &b.targets).mean_dim([0i64].as_slice(), false, Kind::Float),
        (_, _, Some((_, keep))) => {
            (dist(&select(&actions, &b.branch), &b.targets) * keep).sum_dim_intlist([0i64].as_slice(), false, Kind::Float)
                / keep.sum_dim_intlist([0i64].as_slice(), false, Kind::Float).clamp_min(1.0)
        }
    };
    let w = Tensor::from_slice(&weights.map(|x| x as f32)).to_device(b.speed.device());
    let act = (&err * w).sum(Kind::Float);
    let sp = (speed - &b.speed / super::net::SPEED_NORM).abs().mean(Kind::Float);
    let total = act * cfg.beta + &sp * (1.0 - cfg.beta);
    let e: Vec<f32> = Vec::try_from(err.detach().to_device(tch::Device::Cpu)).map_err(torch)?;
    Ok((total, [e[0] as f64, e[1] as f64, e[2] as f64, sp.double_value(&[])]))
}

/// Where the brake's error is squared: none under L1; every row under L2 (a scalar 1);
/// under L2Moving [n, 1], 1 on the rows whose measured speed `speed` ([n, 1], m/s) is at
/// least `SETTING_OFF_SPEED`.
fn squared_rows(brake: BrakeLoss, speed: &Tensor) -> Option<Tensor> {
    match brake {
        BrakeLoss::L1 => None,
        BrakeLoss::L2 => Some(Tensor::ones([1], (Kind::Float, speed.device()))),
        BrakeLoss::L2Moving => Some(speed.ge(crate::dataset::SETTING_OFF_SPEED as f64).to_kind(Kind::Float)),
    }
}

/// The per-element error of actions `a` against targets `t` (steer, throttle, brake
/// last): absolute, with the brake's squared where `squared` (broadcastable to `t`, from
/// `squared_rows`) is 1. With none, the expression from before the squared brake, so the
/// L1 runs keep their bits.
fn distances(a: &Tensor, t: &Tensor, squared: Option<&Tensor>) -> Tensor {
    let d = a - t;
    match squared {
        None => d.abs(),
        Some(rows) => {
            let sq = Tensor::from_slice(&[0f32, 0.0, 1.0]).to_device(d.device()) * rows;
            d.abs() * (1.0 - &sq) + d.square() * sq
        }
    }
}

/// Loads the weights file `path` into `vs`, checking every name and shape (tch's
/// `VarStore::load` panics on a shape mismatch). Returns the file's bytes; errors are
/// one line, for the caller to prefix with the path.
pub fn load_weights(vs: &nn::VarStore, path: &Path, variant: &str) -> Result<Vec<u8>, String> {
    load_checked(vs, path, &format!("variant '{variant}'"), "a checkpoint of another variant")
}

/// Trains `variant` on the dataset `data` into `out` (resuming what is there), calling
/// `progress` after each iteration. With a `driving` config and `validate`, every
/// validation point's checkpoint is kept (`checkpoints/iter_N.ot`), driven, scored in
/// `validation.csv`, and the best by V_P copied to `best.ot` (`best.json` says which).
/// Returns the log rows written by this call.
/// Runs on `device` (weights are saved and loaded device-independently; a CUDA device
/// needs a CUDA libtorch, see the README).
/// An estimated-depth variant (est-d, est-ef) needs `depth`, the model whose estimate
/// replaces the depth channel; the others refuse one.
#[allow(clippy::too_many_arguments)]
pub fn train(
    variant: &Variant,
    data: &Path,
    cfg: &TrainConfig,
    out: &Path,
    device: tch::Device,
    depth: Option<&DepthModel>,
    progress: &mut dyn FnMut(&LogRow),
    validate: Option<Validate>,
) -> Result<Vec<LogRow>, TrainError> {
    train_on(variant, data, &[], cfg, out, device, depth, progress, validate)
}

/// `train` on the dataset `data` (its split: the held-out episodes give the validation
/// loss) and every file of the folders `extra` (on-policy rounds, `bench dagger`). The
/// folder `out` may have been trained on fewer of them: the run goes on from its last
/// checkpoint with the new files in the batches' draw from then on.
#[allow(clippy::too_many_arguments)]
pub fn train_on(
    variant: &Variant,
    data: &Path,
    extra: &[std::path::PathBuf],
    cfg: &TrainConfig,
    out: &Path,
    device: tch::Device,
    depth: Option<&DepthModel>,
    progress: &mut dyn FnMut(&LogRow),
    mut validate: Option<Validate>,
) -> Result<Vec<LogRow>, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    match (variant.estimated, depth) {
        (true, None) => {
            return Err(TrainError::Config(format!(
                "model '{}' estimates depth from RGB: name the depth model (--depth-model DIR or torchscript:FILE)",
                variant.name
            )));
        }
        (false, Some(_)) => {
            return Err(TrainError::Config(format!(
                "model '{}' reads the sensor's depth: --depth-model is for est-d and est-ef",
                variant.name
            )));
        }
        _ => {}
    }
    let depth_model = depth.map(|m| DepthRef { source: m.source.recorded(), files: m.files().to_vec() });
    let spec = ModelSpec {
        variant: variant.clone(),
        config: cfg.clone(),
        data: crate::store::repo_relative(data),
        extra_data: extra.iter().map(|d| crate::store::repo_relative(d)).collect(),
        depth_model,
    };
    let (mut train_files, val_files) = crate::dataset::training_split(data)?;
    for d in extra {
        let files = crate::dataset::files(d)?;
        if files.is_empty() {
            return Err(TrainError::Config(format!("{}: no dataset files (data_EEEEE_KKK.h5) in this on-policy round", d.display())));
        }
        train_files.extend(files);
    }
    if device != tch::Device::Cpu && !tch::Cuda::is_available() {
        return Err(TrainError::Config(
            "--device cuda: this libtorch sees no CUDA device (point LIBTORCH at a CUDA build; README, GPU)".into(),
        ));
    }
    let nd = needs(variant);
    let open = |files: &[std::path::PathBuf], seed: u64| -> Result<Loader, TrainError> {
        let l = Loader::open(files, nd, seed)?;
        let l = if cfg.skip_waiting { l.without_waiting(cfg.waiting_share.unwrap_or(0.0))? } else { l };
        let l = match cfg.pull_away_share {
            Some(p) => l.with_pull_away_share(p),
            None => l,
        };
        let l = match cfg.braking_share {
            Some(p) => l.with_braking_share(p, cfg.braking_share_from),
            None => l,
        };
        let l = match cfg.steer_share {
            Some(p) => l.with_steer_share(p, cfg.steer_share_from),
            None => l,
        };
        Ok(match cfg.bend_share {
            Some(p) => l.with_bend_share(p, cfg.bend_share_from)?,
            None => l,
        })
    };
    let train_loader = open(&train_files, cfg.seed)?;
    // A share with no row to draw would change nothing: say so instead of training as
    // if it had.
    let steers = format!("steer_share: no moving training row steers {} or more", super::data::STEER_ROW_MIN);
    for (rows, what) in [
        (
            train_loader.bend_rows(),
            "bend_share: no follow-lane training row approaches a bend (or no data folder's collect.json names its town)",
        ),
        (train_loader.steer_rows(), steers.as_str()),
    ] {
        if let Some([0, 0, 0, 0]) = rows {
            let first = train_files.first().map_or("(no files)".into(), |p| p.display().to_string());
            return Err(TrainError::Config(format!("{what}: {first}")));
        }
    }
    let mut loader = Prefetch::new(train_loader, cfg.seed, cfg.batch);
    let mut val = if val_files.is_empty() { None } else { Some(open(&val_files, cfg.seed ^ 0x76616c)?) };
    tch::manual_seed(cfg.seed as i64);
    let vs = nn::VarStore::new(device);
    let net = Net::configured(&vs.root(), variant, cfg.speed_dropout, cfg.head_norm());
    initialise(&vs, cfg.init);
    let mut vars = vs.trainable_variables();
    let mut adam = Adam::new(&vars).fan_in_scaled(&vars, cfg.lr_fan_in);
    let trained = trained_to(out);
    let mut folder = Folder::open(
        out,
        &spec,
        LOG_HEADER,
        |old: &mut ModelSpec| continues(old, &spec, cfg, trained),
        &vs,
        &mut adam,
        |vs, w| load_weights(vs, w, &variant.name),
    )?;
    let mut iter = folder.iter;
    if cfg.driving.is_none() {
        // Without a driving config there is nothing to select by.
        validate = None;
    }
    if let Some(v) = validate.as_mut() {
        // A run killed at a validation point keeps and drives that checkpoint first
        // (last.ot is that iteration's: validation points always checkpoint).
        if iter > 0 && iter.is_multiple_of(cfg.validate_every) && !checkpoint_of(out, iter).exists() {
            copy_atomic(&out.join("last.ot"), &checkpoint_of(out, iter))?;
        }
        drive_pending(out, &mut **v)?;
    }
    let mut rows = vec![];
    while iter < cfg.iters {
        let t0 = std::time::Instant::now();
        // Seeded by the iteration: batches, dropout and the speed jitter do not depend on
        // where a run resumed.
        let iter_seed = cfg.seed ^ iter.wrapping_mul(0x9e37_79b9);
        tch::manual_seed(iter_seed as i64);
        let b = loader.get(iter, (iter + 1 < cfg.iters).then_some(iter + 1))?.to_device(device);
        let jitter = cfg.speed_jitter_at(iter).map(|p| (p, iter_seed));
        let (l, parts) = loss(&net, variant, cfg, cfg.loss_weights_at(iter), cfg.brake_loss_at(iter), jitter, &b, depth, true)?;
        l.backward();
        iter += 1;
        let lr = cfg.lr_at(iter - 1);
        adam.step(&mut vars, iter, lr);
        let mut row = LogRow {
            iter,
            loss: l.double_value(&[]),
            steer: parts[0],
            throttle: parts[1],
            brake: parts[2],
            speed: parts[3],
            val_loss: None,
            lr,
            samples_per_s: cfg.batch as f64 / t0.elapsed().as_secs_f64(),
        };
        if !row.loss.is_finite() {
            return Err(TrainError::Torch(format!("iteration {iter}: the loss is {} (diverged; lower lr in the config)", row.loss)));
        }
        let validation_point = iter.is_multiple_of(cfg.validate_every);
        if validation_point && let Some(v) = val.as_mut() {
            v.reseed(cfg.seed ^ 0x76616c, 0);
            let vb = v.batch(cfg.validation_rows)?.to_device(device);
            // Weighed as the iteration just trained was, so a loss step shows as a step.
            // At the real speeds: the validation loss measures the driver.
            let (vl, _) = tch::no_grad(|| {
                loss(&net, variant, cfg, cfg.loss_weights_at(iter - 1), cfg.brake_loss_at(iter - 1), None, &vb, depth, false)
            })?;
            row.val_loss = Some(vl.double_value(&[]));
        }
        folder.log(&row.csv());
        progress(&row);
        rows.push(row);
        if iter.is_multiple_of(cfg.checkpoint_every) || iter == cfg.iters || validation_point {
            folder.iter = iter;
            folder.checkpoint(&vs, &adam, write_curves)?;
        }
        if validation_point && let Some(v) = validate.as_mut() {
            let keep = checkpoint_of(out, iter);
            copy_atomic(&out.join("last.ot"), &keep)?;
            drive_pending(out, &mut **v)?;
        }
    }
    write_curves(out)?;
    Ok(rows)
}

/// `loss.png` from `log.csv` and `validation.csv`: the training loss (a 20-iteration
/// moving mean) and its terms, the validation loss, and V_P when the model was driven.
pub fn write_curves(out: &Path) -> Result<(), TrainError> {
    use crate::chart::{PALETTE, Series, YAxis, lines};
    let rows = log_rows(out);
    let smooth = |col: usize| -> Vec<(f64, f64)> {
        rows.iter()
            .enumerate()
            .map(|(k, _)| {
                let w = &rows[k.saturating_sub(19)..=k];
                (rows[k][0], w.iter().map(|r| r[col]).sum::<f64>() / w.len() as f64)
            })
            .collect()
    };
    let names = ["loss", "steer", "throttle", "brake", "speed"];
    let mut series: Vec<Series> = names
        .iter()
        .enumerate()
        .map(|(k, n)| Series {
            name: if k == 0 { "training loss".into() } else { format!("L1 {n}") },
            colour: PALETTE[k % PALETTE.len()],
            points: smooth(k + 1),
            dots: false,
        })
        .collect();
    series.push(Series {
        name: "validation loss".into(),
        colour: [0, 0, 0],
        points: rows.iter().filter(|r| r[VAL_LOSS].is_finite()).map(|r| (r[0], r[VAL_LOSS])).collect(),
        dots: true,
    });
    let chart =
        |e: crate::chart::ChartError| TrainError::Checkpoint { path: out.join("loss.png").display().to_string(), msg: e.to_string() };
    let top = lines(
        &format!("{}: loss (20-iteration mean)", out.file_name().and_then(|n| n.to_str()).unwrap_or("model")),
        "iteration",
        "loss",
        &series,
        YAxis::Log,
        (900, 420),
    )
    .map_err(chart)?;
    let vrows = validation_rows(out)?;
    let img = if vrows.is_empty() {
        top
    } else {
        let mut vs: Vec<Series> = vec![Series {
            name: "V_P".into(),
            colour: [0, 0, 0],
            points: vrows.iter().map(|r| (r.iter as f64, r.score.vp)).collect(),
            dots: false,
        }];
        for (k, (name, _, _)) in vrows[0].score.sets.iter().enumerate() {
            vs.push(Series {
                name: name.clone(),
                colour: PALETTE[k % PALETTE.len()],
                points: vrows.iter().filter_map(|r| r.score.sets.get(k).map(|s| (r.iter as f64, s.1))).collect(),
                dots: true,
            });
        }
        let bottom = lines("driving validation: success rate (%)", "iteration", "success (%)", &vs, YAxis::Fixed(-2.0, 102.0), (900, 300))
            .map_err(chart)?;
        let mut img = image::RgbImage::from_pixel(900, top.height() + bottom.height(), image::Rgb([255, 255, 255]));
        image::imageops::overlay(&mut img, &top, 0, 0);
        image::imageops::overlay(&mut img, &bottom, 0, top.height() as i64);
        img
    };
    crate::chart::save(&img, &out.join("loss.png")).map_err(chart)
}

/// The kept checkpoint of a validation point.
pub fn checkpoint_of(out: &Path, iter: u64) -> std::path::PathBuf {
    out.join("checkpoints").join(format!("iter_{iter:07}.ot"))
}

fn copy_atomic(from: &Path, to: &Path) -> Result<(), TrainError> {
    let ck = |e: std::io::Error| TrainError::Checkpoint { path: to.display().to_string(), msg: e.to_string() };
    if let Some(d) = to.parent() {
        std::fs::create_dir_all(d).map_err(ck)?;
    }
    let tmp = to.with_extension("ot.partial");
    std::fs::copy(from, &tmp).map_err(ck)?;
    std::fs::rename(&tmp, to).map_err(ck)
}

/// One row of `validation.csv`: iteration, then each set's success rate, then V_P.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidationRow {
    pub iter: u64,
    pub score: DrivingScore,
}

/// The rows of a model folder's `validation.csv` (none when it has none).
pub fn validation_rows(out: &Path) -> Result<Vec<ValidationRow>, TrainError> {
    let p = out.join("validation.csv");
    let text = match std::fs::read_to_string(&p) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(TrainError::Checkpoint { path: p.display().to_string(), msg: e.to_string() }),
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let bad = |n: usize, why: &str| TrainError::Checkpoint { path: p.display().to_string(), msg: format!("line {n}: {why}") };
    let mut rows = vec![];
    for (k, l) in lines.enumerate() {
        let f: Vec<&str> = l.split(',').collect();
        // iteration, then (rate, episodes) per set, then V_P.
        if f.len() != header.len() || f.len() < 4 || !f.len().is_multiple_of(2) {
            return Err(bad(k + 2, "wrong number of fields"));
        }
        let num = |s: &str| s.parse::<f64>().map_err(|_| bad(k + 2, &format!("'{s}' is not a number")));
        let iter = f[0].parse::<u64>().map_err(|_| bad(k + 2, "bad iteration"))?;
        let mut sets = vec![];
        for j in (1..f.len() - 1).step_by(2) {
            sets.push((header[j].to_string(), num(f[j])?, num(f[j + 1])? as usize));
        }
        rows.push(ValidationRow { iter, score: DrivingScore { sets, vp: num(f[f.len() - 1])? } });
    }
    Ok(rows)
}

/// What `best.json` records.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Best {
    pub iteration: u64,
    pub vp: f64,
    pub checkpoint: String,
}

/// Drives every kept checkpoint not yet scored, appends its row and refreshes the best.
fn drive_pending(out: &Path, validate: &mut dyn FnMut(u64, &Path) -> Result<DrivingScore, String>) -> Result<(), TrainError> {
    let dir = out.join("checkpoints");
    let mut kept: Vec<u64> = match std::fs::read_dir(&dir) {
        Ok(rd) => rd.filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("iter_")?.strip_suffix(".ot")?.parse().ok()).collect(),
        Err(_) => vec![],
    };
    kept.sort();
    let mut rows = validation_rows(out)?;
    for it in kept {
        if rows.iter().any(|r| r.iter == it) {
            continue;
        }
        let ck = checkpoint_of(out, it);
        let score = validate(it, &ck).map_err(|msg| TrainError::Validation { path: ck.display().to_string(), msg })?;
        rows.push(ValidationRow { iter: it, score });
        let mut text = String::from("iteration");
        for (name, _, _) in &rows[0].score.sets {
            text.push_str(&format!(",{name},{name}_episodes"));
        }
        text.push_str(",V_P\n");
        for r in &rows {
            text.push_str(&r.iter.to_string());
            for (_, rate, n) in &r.score.sets {
                text.push_str(&format!(",{rate},{n}"));
            }
            text.push_str(&format!(",{}\n", r.score.vp));
        }
        write_atomic(&out.join("validation.csv"), text.as_bytes())?;
        refresh_best(out, &rows)?;
        write_curves(out)?;
    }
    // Also after a kill between a row and its best.ot.
    refresh_best(out, &rows)
}

/// The rows of `log.csv` as numbers (an empty field is NaN), in `LOG_HEADER`'s columns.
fn log_rows(out: &Path) -> Vec<Vec<f64>> {
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap_or_default();
    log.lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .filter(|r: &Vec<f64>| r.len() >= LOG_HEADER.split(',').count())
        .collect()
}

/// `val_loss`'s column in `LOG_HEADER`.
const VAL_LOSS: usize = 6;

/// The validation loss of `log.csv` by iteration (the rows that have one).
pub fn validation_losses(out: &Path) -> std::collections::BTreeMap<u64, f64> {
    log_rows(out).into_iter().filter(|r| r[VAL_LOSS].is_finite()).map(|r| (r[0] as u64, r[VAL_LOSS])).collect()
}

/// The row `best.json` names: the highest V_P; among equals the lowest validation loss
/// (a few validation episodes often all fail early on, and then V_P alone would pick
/// the least trained checkpoint), then the earliest.
pub fn best_row<'a>(rows: &'a [ValidationRow], val_loss: &std::collections::BTreeMap<u64, f64>) -> Option<&'a ValidationRow> {
    let vl = |r: &ValidationRow| val_loss.get(&r.iter).copied().unwrap_or(f64::INFINITY);
    rows.iter().fold(None::<&ValidationRow>, |b, r| {
        if b.is_none_or(|b| r.score.vp > b.score.vp || (r.score.vp == b.score.vp && vl(r) < vl(b))) { Some(r) } else { b }
    })
}

/// `best.ot` and `best.json` for `best_row`.
fn refresh_best(out: &Path, rows: &[ValidationRow]) -> Result<(), TrainError> {
    let Some(best) = best_row(rows, &validation_losses(out)) else {
        return Ok(());
    };
    let ck = checkpoint_of(out, best.iter);
    let bj = Best { iteration: best.iter, vp: best.score.vp, checkpoint: ck.strip_prefix(out).unwrap_or(&ck).display().to_string() };
    let old: Option<Best> = std::fs::read_to_string(out.join("best.json")).ok().and_then(|t| serde_json::from_str(&t).ok());
    if old.as_ref() != Some(&bj) || !out.join("best.ot").exists() {
        copy_atomic(&ck, &out.join("best.ot"))?;
        write_atomic(&out.join("best.json"), serde_json::to_string_pretty(&bj).unwrap_or_default().as_bytes())?;
    }
    Ok(())
}

/// Training and loading throughput of one variant, for `bench perf`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TrainSpeed {
    /// Whole iterations (batch read through the loader, forward, backward, Adam step).
    pub samples_per_s: f64,
    /// The loader alone (HDF5 reads, decompression, tensors).
    pub loader_samples_per_s: f64,
}

/// Times `iters` iterations of batch `batch` on `files` after `warmup` untimed ones, with
/// the real loader (on its thread), loss and optimiser of `train`, and the loader alone on as many
/// batches. Uses torch's current thread count.
pub fn time_training(
    variant: &Variant,
    files: &[std::path::PathBuf],
    batch: usize,
    warmup: usize,
    iters: usize,
) -> Result<TrainSpeed, TrainError> {
    let cfg = TrainConfig {
        lr: 2e-4,
        lr_halve_every: 50_000,
        batch,
        iters: iters as u64,
        loss_weights: [0.5, 0.45, 0.05],
        beta: 0.95,
        validate_every: 100_000,
        checkpoint_every: 100_000,
        validation_rows: batch,
        seed: 0,
        skip_waiting: false,
        waiting_share: None,
        pull_away_share: None,
        bend_share: None,
        bend_share_from: 0,
        braking_share: None,
        braking_share_from: 0,
        steer_share: None,
        steer_share_from: 0,
        speed_jitter: None,
        speed_jitter_from: 0,
        speed_dropout: super::net::SPEED_DROPOUT,
        init: Init::Torch,
        lr_warmup: 0,
        fc1_norm: false,
        feature_norm: false,
        lr_fan_in: 0,
        lr_step: None,
        loss_step: None,
        driving: None,
    };
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let net = Net::configured(&vs.root(), variant, cfg.speed_dropout, cfg.head_norm());
    let train = timed_steps(Loader::open(files, needs(variant), 0)?, &vs, cfg.lr, batch, warmup, iters, |b| {
        Ok(loss(&net, variant, &cfg, cfg.loss_weights, BrakeLoss::L1, None, b, None, true)?.0)
    })?;
    let mut alone = Loader::open(files, needs(variant), 1)?;
    let t1 = std::time::Instant::now();
    for _ in 0..iters {
        alone.batch(batch)?;
    }
    Ok(TrainSpeed { samples_per_s: train, loader_samples_per_s: (iters * batch) as f64 / t1.elapsed().as_secs_f64() })
}

/// Writes the tensors of checkpoint `src` to `dst` in half precision (float tensors
/// only): half the size, for committing a model. Loading converts them back to the
/// network's float32, so `cil:` drives a half-precision folder as it drives any other.
/// Returns the size of `dst` in bytes.
pub fn write_half(src: &Path, dst: &Path) -> Result<u64, TrainError> {
    let ck = |p: &Path, msg: String| TrainError::Checkpoint { path: p.display().to_string(), msg };
    let saved =
        Tensor::load_multi(src).map_err(|e| ck(src, format!("not a checkpoint: {}", e.to_string().lines().next().unwrap_or(""))))?;
    let half: Vec<(String, Tensor)> = saved
        .into_iter()
        .map(|(n, t)| {
            let t = if t.is_floating_point() { t.to_kind(Kind::Half) } else { t };
            (n, t)
        })
        .collect();
    let named: Vec<(String, &Tensor)> = half.iter().map(|(n, t)| (n.clone(), t)).collect();
    save_tensors(&named, dst)?;
    std::fs::metadata(dst).map(|m| m.len()).map_err(|e| ck(dst, e.to_string()))
}

/// Brings a folder's recorded spec (`old`) up to `spec` where the difference changes
/// none of the `trained` iterations already in the folder, so the run continues; any
/// other difference stays and the folder is refused as another run's.
fn continues(old: &mut ModelSpec, spec: &ModelSpec, cfg: &TrainConfig, trained: u64) {
    old.config.iters = cfg.iters;
    adopt_later_steps(&mut old.config, cfg, trained);
    // Other validation episodes per set from here on (a dagger run's
    // `select_episodes` from its first round) change none of them either: selection
    // never touches the weights, and validation.csv gives each point's episodes.
    if let (Some(o), Some(n)) = (old.config.driving.as_mut(), cfg.driving.as_ref())
        && (DrivingValidation { episodes: n.episodes, ..o.clone() }) == *n
    {
        o.episodes = n.episodes;
    }
    // More rounds' folders after the same ones continue the same run.
    if spec.extra_data.starts_with(&old.extra_data) {
        old.extra_data = spec.extra_data.clone();
    }
}

/// Takes into a folder's recorded config (`old`) the steps and draw shares of `cfg`
/// that act only from the `trained` iterations on: a learning-rate or loss-weight step
/// added where the folder stopped (a dagger run's rounds after its warm start) changes
/// none of the iterations already trained, nor does a bend or braking share from there
/// on. One that would have acted earlier stays out, so the folder is refused as another
/// run's. `bench train` resuming and `bench dagger --warm-start` both go through here.
pub(crate) fn adopt_later_steps(old: &mut TrainConfig, cfg: &TrainConfig, trained: u64) {
    adopt_from(&mut old.lr_step, cfg.lr_step, cfg.lr_step.map_or(0, |s| s.at), trained);
    adopt_from(&mut old.loss_step, cfg.loss_step, cfg.loss_step.map_or(0, |s| s.at), trained);
    if adopt_from(&mut old.bend_share, cfg.bend_share, cfg.bend_share_from, trained) {
        old.bend_share_from = cfg.bend_share_from;
    }
    if adopt_from(&mut old.braking_share, cfg.braking_share, cfg.braking_share_from, trained) {
        old.braking_share_from = cfg.braking_share_from;
    }
    if adopt_from(&mut old.steer_share, cfg.steer_share, cfg.steer_share_from, trained) {
        old.steer_share_from = cfg.steer_share_from;
    }
    if adopt_from(&mut old.speed_jitter, cfg.speed_jitter, cfg.speed_jitter_from, trained) {
        old.speed_jitter_from = cfg.speed_jitter_from;
    }
}

/// Takes `new` into a folder's `old` setting when the folder had none and `new` acts
/// only from iteration `from` on, at or after the `trained` iterations: those stay as
/// they were trained. Says whether it did.
fn adopt_from<T>(old: &mut Option<T>, new: Option<T>, from: u64, trained: u64) -> bool {
    if old.is_none() && new.is_some() && from >= trained {
        *old = new;
        return true;
    }
    false
}

/// The check every set of L1 weights passes, wherever a config gives one (`loss_weights`,
/// `loss_step.weights`, dagger's `round_loss_weights`): a negative weight would reward error.
pub fn check_loss_weights(name: &str, w: [f64; 3]) -> Result<(), String> {
    if w.iter().any(|w| !w.is_finite() || *w < 0.0) {
        return Err(format!("{name} must be finite and >= 0, got {w:?}"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_squared_brake_term_squares_the_brake_error_alone_and_its_optimum_is_the_labels_mean() {
        let a = Tensor::from_slice(&[0.1f32, 0.5, 0.1, -0.2, 0.0, 0.4]).view([2, 3]);
        let t = Tensor::from_slice(&[0.3f32, 0.2, 0.0, 0.0, 0.0, 0.0]).view([2, 3]);
        let read = |x: Tensor| Vec::<f32>::try_from(x.flatten(0, -1)).unwrap();
        let close = |x: &[f32], y: &[f32]| x.iter().zip(y).all(|(x, y)| (x - y).abs() < 1e-6);
        let speed = Tensor::from_slice(&[5f32, 0.5]).view([2, 1]);
        let dist = |kind| distances(&a, &t, squared_rows(kind, &speed).as_ref());
        assert!(close(&read(dist(BrakeLoss::L1)), &[0.2, 0.3, 0.1, 0.2, 0.0, 0.4]));
        assert!(close(&read(dist(BrakeLoss::L2)), &[0.2, 0.3, 0.01, 0.2, 0.0, 0.16]));
        // The moving row (5 m/s) squared, the one near rest (0.5 m/s) left L1.
        assert!(close(&read(dist(BrakeLoss::L2Moving)), &[0.2, 0.3, 0.01, 0.2, 0.0, 0.4]));
        // Labels of a brake the network cannot tell apart: 0 on 7 frames, 0.3 on 3. The
        // L1 term is least at the median (no brake), the squared one at the mean (0.09).
        let labels = Tensor::from_slice(&[0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.3, 0.3]).view([10, 1]);
        let mean_at = |b: f32, kind: BrakeLoss| {
            let a = Tensor::from_slice(&[0f32, 0.0, b]).view([1, 3]).expand([10, 3], false);
            let t = Tensor::cat(&[Tensor::zeros([10, 2], (Kind::Float, tch::Device::Cpu)), labels.shallow_clone()], 1);
            distances(&a, &t, squared_rows(kind, &Tensor::full([10, 1], 5.0, (Kind::Float, tch::Device::Cpu))).as_ref())
                .mean(Kind::Float)
                .double_value(&[])
        };
        let best =
            |kind: BrakeLoss| (0..=30).map(|i| i as f32 / 100.0).min_by(|&x, &y| mean_at(x, kind).total_cmp(&mean_at(y, kind))).unwrap();
        assert_eq!((best(BrakeLoss::L1), best(BrakeLoss::L2)), (0.0, 0.09));
    }

    #[test]
    fn a_draw_share_rate_or_loss_step_added_where_the_folder_stopped_continues_the_run_and_not_before() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/train/cil-experiment-cpu-4.toml")).unwrap();
        let base: TrainConfig = toml::from_str(&text).unwrap();
        let spec = |config: TrainConfig| ModelSpec {
            variant: Variant::parse("ef").unwrap(),
            config,
            data: "d".into(),
            extra_data: vec![],
            depth_model: None,
        };
        let rounds = TrainConfig {
            iters: 2400,
            bend_share: Some(0.25),
            bend_share_from: 2000,
            braking_share: Some(0.3),
            braking_share_from: 2000,
            speed_jitter: Some(0.25),
            speed_jitter_from: 2000,
            lr_step: Some(LrStep { at: 2000, lr: 2e-4 }),
            loss_step: Some(LossStep { at: 2000, weights: [0.5, 0.45, 0.45], brake: BrakeLoss::L1 }),
            ..base.clone()
        };
        let want = spec(rounds.clone());
        // Stopped at 2,000: both start where it stopped.
        let mut old = spec(TrainConfig { iters: 2000, ..base.clone() });
        continues(&mut old, &want, &rounds, 2000);
        assert_eq!(old, want);
        // Stopped at 2,400 with neither: 400 iterations drew without them, another run.
        let mut old = spec(TrainConfig { iters: 2400, ..base.clone() });
        continues(&mut old, &want, &rounds, 2400);
        assert_ne!(old.config.bend_share, want.config.bend_share);
        assert_ne!(old.config.lr_step, want.config.lr_step);
        assert_ne!(old.config.braking_share, want.config.braking_share);
        assert_ne!(old.config.loss_step, want.config.loss_step);
        assert_ne!(old.config.speed_jitter, want.config.speed_jitter);
        // A different share is never taken over.
        let mut old = spec(TrainConfig { iters: 2000, bend_share: Some(0.1), bend_share_from: 2000, ..base.clone() });
        continues(&mut old, &want, &rounds, 2000);
        assert_eq!(old.config.bend_share, Some(0.1));
    }

    #[test]
    fn speed_jitter_draws_the_speed_of_a_share_of_rows_and_trains_only_their_steer() {
        // A real speed outside the drawn range tells the jittered rows apart.
        let speed = Tensor::full([4000, 1], 20.0, (Kind::Float, tch::Device::Cpu));
        let draw = || {
            let (input, w) = jittered(&speed, 0.25, 11);
            (Vec::<f32>::try_from(input.flatten(0, -1)).unwrap(), Vec::<f32>::try_from(w.flatten(0, -1)).unwrap())
        };
        let (input, w) = draw();
        let mut drawn = vec![];
        for (k, &v) in input.iter().enumerate() {
            let row = &w[k * 3..k * 3 + 3];
            if v == 20.0 {
                assert_eq!(row, [1.0, 1.0, 1.0], "row {k} kept its speed: every term trains");
            } else {
                assert!((0.0..=SPEED_JITTER_MAX as f32).contains(&v), "row {k}: drawn speed {v}");
                assert_eq!(row, [1.0, 0.0, 0.0], "row {k} was given a drawn speed: its throttle and brake labels do not hold");
                drawn.push(v);
            }
        }
        let share = drawn.len() as f64 / input.len() as f64;
        assert!((0.22..0.28).contains(&share), "{share} of the rows jittered, asked 0.25");
        let (lo, hi) = drawn.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        assert!(lo < 0.5 && hi > 11.5, "drawn speeds span {lo}..{hi}");
        // Torch's own generator, moved between the draws, changes nothing.
        tch::manual_seed(5);
        let _ = Tensor::rand([64], (Kind::Float, tch::Device::Cpu));
        assert_eq!(draw(), (input, w), "the same seed draws the same rows and speeds");
        let (other, _) = jittered(&speed, 0.25, 12);
        assert_ne!(Vec::<f32>::try_from(other.flatten(0, -1)).unwrap(), draw().0, "another iteration draws other rows");
    }

    #[test]
    fn ties_of_v_p_go_to_the_lowest_validation_loss_then_the_earliest() {
        let rows = |vps: &[(u64, f64)]| {
            vps.iter().map(|&(iter, vp)| ValidationRow { iter, score: DrivingScore { sets: vec![], vp } }).collect::<Vec<_>>()
        };
        let vl: std::collections::BTreeMap<u64, f64> = [(400, 0.136), (800, 0.115), (1200, 0.112), (1600, 0.089), (2000, 0.094)].into();
        // Every checkpoint failed every episode (train/d/run0 of paper-cpu): the best fit.
        let all_zero = rows(&[(400, 0.0), (800, 0.0), (1200, 0.0), (1600, 0.0), (2000, 0.0)]);
        assert_eq!(best_row(&all_zero, &vl).unwrap().iter, 1600);
        // V_P first, whatever the loss.
        let one = rows(&[(400, 0.0), (800, 25.0), (1600, 5.0)]);
        assert_eq!(best_row(&one, &vl).unwrap().iter, 800);
        // Without validation losses, the earliest of equals.
        assert_eq!(best_row(&all_zero, &Default::default()).unwrap().iter, 400);
        assert!(best_row(&[], &vl).is_none());
    }

    #[test]
    fn lr_warmup_ramps_up_to_the_schedule_and_absent_fields_keep_old_hashes() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/train/cil-experiment-cpu-2.toml")).unwrap();
        let base: TrainConfig = toml::from_str(&text).unwrap();
        assert_eq!((base.init, base.lr_warmup), (Init::Torch, 0));
        let old = toml::to_string(&base).unwrap();
        assert!(
            !old.contains("init")
                && !old.contains("lr_warmup")
                && !old.contains("lr_fan_in")
                && !old.contains("pull_away")
                && !old.contains("bend"),
            "{old}"
        );
        assert_eq!(base.lr_at(0), base.lr);
        let c = TrainConfig {
            lr: 1e-3,
            lr_halve_every: 300,
            lr_warmup: 100,
            init: Init::Xavier,
            lr_fan_in: 512,
            pull_away_share: Some(0.2),
            ..base
        };
        assert_eq!(c.lr_at(0), 1e-5);
        assert!((c.lr_at(49) - 5e-4).abs() < 1e-15);
        assert_eq!(c.lr_at(99), 1e-3);
        assert_eq!(c.lr_at(100), 1e-3);
        assert_eq!(c.lr_at(300), 5e-4);
        // A step: the rate before it is the schedule's, after it the step's, halved on.
        let stepped = TrainConfig { lr_step: Some(LrStep { at: 200, lr: 2e-4 }), ..c.clone() };
        assert_eq!((stepped.lr_at(199), stepped.lr_at(200), stepped.lr_at(300)), (1e-3, 2e-4, 1e-4));
        assert!(TrainConfig { lr_step: Some(LrStep { at: 200, lr: 0.0 }), ..c.clone() }.validate().unwrap_err().contains("lr_step.lr"));
        assert!(!old.contains("lr_step") && toml::to_string(&stepped).unwrap().contains("[lr_step]"));
        // A loss step: the protocol's weights before it, the step's from its iteration.
        let step = LossStep { at: 200, weights: [0.5, 0.45, 0.45], brake: BrakeLoss::L1 };
        let weighed = TrainConfig { loss_step: Some(step), ..c.clone() };
        assert_eq!((weighed.loss_weights_at(199), weighed.loss_weights_at(200)), (c.loss_weights, [0.5, 0.45, 0.45]));
        // The brake's squared term from the step's iteration; an L1 step writes no kind.
        let squared = TrainConfig { loss_step: Some(LossStep { brake: BrakeLoss::L2, ..step }), ..c.clone() };
        assert_eq!(
            (squared.brake_loss_at(199), squared.brake_loss_at(200), weighed.brake_loss_at(200)),
            (BrakeLoss::L1, BrakeLoss::L2, BrakeLoss::L1)
        );
        assert!(toml::to_string(&squared).unwrap().contains("brake = \"l2\"") && !toml::to_string(&weighed).unwrap().contains("brake ="));
        let bad = TrainConfig { loss_step: Some(LossStep { weights: [0.5, f64::NAN, 0.45], ..step }), ..c.clone() };
        assert!(bad.validate().unwrap_err().contains("loss_step.weights"));
        let negative = TrainConfig { loss_weights: [0.5, -0.45, 0.05], ..c.clone() };
        assert!(negative.validate().unwrap_err().starts_with("loss_weights must be finite and >= 0"));
        assert!(!old.contains("loss_step") && toml::to_string(&weighed).unwrap().contains("[loss_step]"));
        let text = toml::to_string(&c).unwrap();
        assert!(
            text.contains("init = \"xavier\"")
                && text.contains("lr_warmup = 100")
                && text.contains("lr_fan_in = 512")
                && text.contains("pull_away_share = 0.2"),
            "{text}"
        );
        assert!(TrainConfig { pull_away_share: Some(1.5), ..c.clone() }.validate().unwrap_err().contains("pull_away_share"));
        assert_eq!(toml::from_str::<TrainConfig>(&text).unwrap(), c);
    }

    #[test]
    fn waiting_share_is_a_share_and_needs_skip_waiting() {
        let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/train/cil-experiment-cpu-2.toml")).unwrap();
        let base: TrainConfig = toml::from_str(&text).unwrap();
        assert!(base.validate().is_ok() && base.waiting_share.is_none());
        // Absent, it leaves the config's serialisation (and so its hash) unchanged.
        assert!(!toml::to_string(&base).unwrap().contains("waiting_share"));
        let with = |w: f64, skip: bool| TrainConfig { waiting_share: Some(w), skip_waiting: skip, ..base.clone() }.validate();
        assert!(with(0.25, true).is_ok());
        assert!(with(1.5, true).unwrap_err().contains("waiting_share"));
        assert!(with(0.25, false).unwrap_err().contains("skip_waiting"));
    }
}
