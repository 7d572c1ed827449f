//! `bench dagger`: on-policy training (DAgger, Ross et al., 2011), the recipe by which
//! camera students of a privileged teacher drive well (Learning by Cheating, Chen et
//! al., 2019). Offline behaviour cloning only ever shows the network the expert's own
//! states; here the network drives, the expert labels every frame of the network's own
//! trajectory, the frames are aggregated with the data, and training goes on.
//!
//! The model folder `--out` is an ordinary `bench train` folder (`cil:OUT` drives its
//! best checkpoint), trained as one run whose iterations continue across rounds:
//! - round 0, behaviour cloning: `warm_iters` iterations on the expert dataset;
//! - round r >= 1: the weights at the end of round r - 1 are copied to
//!   `rounds/rRR/learner.ot`; that learner drives seeded routes in the dataset's town,
//!   weathers and traffic in the DAgger mixture with the expert (`agents::mixture`,
//!   beta from the config's schedule), recorded as an on-policy collection in the CIL
//!   layout under `rounds/rRR/data/` (`collect`, `CollectConfig::learner`; every frame
//!   labelled by the expert and marked with its round and who drove); then
//!   `round_iters` more iterations on the dataset and every round's data so far
//!   (`learn::train::train_on`).
//!
//! Every round ends at a validation point, so the checkpoint of every round is driven
//! on the validation suite's pairs (never the benchmark's; `bench::select`) and
//! `best.ot` is the best by V_P. `dagger.csv` has one row per round (data, V_P, the
//! wall time of driving and of training) and `dagger.png` the curve of V_P against
//! compute. A killed run resumes with the same command: a round's drive resumes episode
//! by episode like `bench collect`, its training from the last checkpoint, and a round
//! is marked done (`round.json`, `trained.json`) only when whole.

use crate::bench::select;
use crate::collect::{self, CollectConfig, OnPolicy};
use crate::learn::net::Variant;
use crate::learn::train::{self, BrakeLoss, DrivingScore, LogRow, LossStep, LrStep, TrainConfig, TrainError};
use crate::store::write_atomic;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DaggerConfig {
    /// The training config of every round (`configs/train/*.toml`): its `iters` is not
    /// used (the rounds set the run's length), its `[driving]` table selects.
    pub train: String,
    /// Iterations of behaviour cloning on the expert data before the first round.
    pub warm_iters: u64,
    /// Rounds after the warm start (`--rounds` overrides; more continue a finished run).
    pub rounds: u32,
    /// Iterations of training after each round's drive.
    pub round_iters: u64,
    /// Kept frames each round drives, in hours at 10 frames per second.
    pub round_hours: f64,
    /// The probability that the expert's control is applied at a frame, per round from
    /// round 1; the last value holds for the rounds after it.
    pub beta: Vec<f64>,
    /// Simulated seconds a round's episode lasts at most (it ends as a timeout), below
    /// its route's budget; absent: the route's budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_s: Option<f64>,
    /// Label every branch the expert can tell at each frame (at a junction approach,
    /// each way through it), not only the commanded one: an image then supervises all
    /// the branches it can (`branch_targets`; training uses them where present).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub all_branches: bool,
    /// Workers of the rounds' drives; 0 is one per core.
    #[serde(default)]
    pub jobs: usize,
    /// The learning rate of the rounds' training (the training config's `lr_step` from
    /// `warm_iters` on). Absent: the warm start's rate goes on, which at the CPU
    /// recipes' 1e-3 swung run L's V_P from 40 to 15 in one round
    /// (results/issue37-probes/dagger-l/).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round_lr: Option<f64>,
    /// Validation episodes per set for the rounds' checkpoints (from round 1), in place
    /// of the training config's `[driving] episodes`; the warm start keeps its own. At
    /// the CPU recipes' 5 a set V_P (15 one-turn episodes) ranked round 1 above rounds
    /// 2-4, which drive new-town-weather one-turn 16-28 points better
    /// (results/issue37-probes/dagger-4/). Absent: the training config's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub select_episodes: Option<usize>,
    /// The rounds' training (from round 1) draws this share of its follow-lane rows from
    /// those approaching or on a bend outside a junction (`TrainConfig::bend_share`, from
    /// `warm_iters` on); the warm start keeps its own draw. Round 6 of the CPU run braked
    /// in none of the bend frames of its next round, where the expert braked in 78%
    /// (results/issue37-probes/bends/). Absent: drawn as the training config says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bend_share: Option<f64>,
    /// The rounds' training (from `warm_iters` on, as `bend_share`) tops each branch's
    /// draws up to this share of rows where the expert brakes while moving
    /// (`TrainConfig::braking_share`). The follow-lane branch of every CPU model so far
    /// brakes in none of its frames, where the expert brakes in 7-9%
    /// (results/issue37-probes/bends/). Absent: drawn as the training config says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub braking_share: Option<f64>,
    /// The rounds' training (from `warm_iters` on, as `bend_share`) tops each branch's
    /// draws up to this share of rows of frames where the expert steers hard
    /// (`TrainConfig::steer_share`): the learners steer corners at about 0.7 of the
    /// expert's (results/issue37-probes/bends/). Absent: drawn as the training config says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steer_share: Option<f64>,
    /// The L1 terms' weights (steer, throttle, brake) of the rounds' training (the
    /// training config's `loss_step` from `warm_iters` on, as `round_lr`). At the
    /// protocol's brake weight of 0.05 the follow-lane head's brake stays at 0.001-0.007
    /// where the expert brakes, through ten rounds (results/issue37-probes/bends/).
    /// Absent: the training config's `loss_weights` go on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round_loss_weights: Option<[f64; 3]>,
    /// `l2`: the rounds' brake term is the squared error (`TrainConfig::loss_step`'s
    /// `brake`; with `round_loss_weights`, whose step it joins). On a round's own data the
    /// expert brakes on a minority of the frames before a corner, and the follow head's
    /// L1 brake there is their median, none (results/issue37-probes/bends/). Absent: L1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub round_brake_loss: Option<BrakeLoss>,
    /// The rounds' training (from `warm_iters` on, as `bend_share`) gives this share of
    /// each batch's rows a drawn speed input, their steer trained and their throttle and
    /// brake left out (`TrainConfig::speed_jitter`): the learner reaches corners faster
    /// than the expert ever did, and its heads steer less the faster they think they go
    /// (results/issue37-probes/bends/). Absent: the training config's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub speed_jitter: Option<f64>,
    /// The share of a round's episodes that start 40-80 m before one of the training
    /// town's corners and drive through it (`plan::corner_route`) instead of on a random
    /// route. A random Town 1 route passes a corner half the time, often after its first
    /// collision has ended the episode, and 6-12% of a round's follow-lane frames are
    /// within 30 m of a corner, while the learners hit something on 55-100% of their
    /// Town 2 corner passes (results/issue37-probes/bends/). Absent: random routes only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corner_starts: Option<f64>,
}

impl DaggerConfig {
    pub fn load(path: &Path) -> Result<DaggerConfig, DaggerError> {
        crate::store::load_toml(path, DaggerConfig::validate).map_err(DaggerError::Config)
    }

    pub fn validate(&self) -> Result<(), String> {
        if self.warm_iters == 0 || self.round_iters == 0 {
            return Err("warm_iters and round_iters must be > 0".into());
        }
        if !(self.round_hours.is_finite() && self.round_hours > 0.0) {
            return Err(format!("round_hours must be > 0, got {}", self.round_hours));
        }
        if let Some(e) = self.episode_s
            && !(e.is_finite() && e > 0.0)
        {
            return Err(format!("episode_s must be > 0, got {e}"));
        }
        if let Some(lr) = self.round_lr
            && !(lr.is_finite() && lr > 0.0)
        {
            return Err(format!("round_lr must be > 0, got {lr}"));
        }
        for (name, share) in [
            ("bend_share", self.bend_share),
            ("braking_share", self.braking_share),
            ("steer_share", self.steer_share),
            ("speed_jitter", self.speed_jitter),
            ("corner_starts", self.corner_starts),
        ] {
            if let Some(p) = share
                && !(0.0..1.0).contains(&p)
            {
                return Err(format!("{name} must be in [0, 1), got {p}"));
            }
        }
        if let Some(w) = self.round_loss_weights {
            crate::learn::train::check_loss_weights("round_loss_weights", w)?;
        }
        if self.round_brake_loss.is_some() && self.round_loss_weights.is_none() {
            return Err("round_brake_loss needs round_loss_weights: the two make the rounds' loss step".into());
        }
        if self.select_episodes == Some(0) {
            return Err("select_episodes must be > 0".into());
        }
        if self.beta.is_empty() {
            return Err("beta: give at least one value (the expert's share of the applied controls, per round)".into());
        }
        if let Some(b) = self.beta.iter().find(|b| !(0.0..=1.0).contains(*b)) {
            return Err(format!("beta: {b} is not in [0, 1]"));
        }
        Ok(())
    }

    /// Beta of round `r` (from 1).
    pub fn beta_of(&self, r: u32) -> f64 {
        self.beta[(r.max(1) as usize - 1).min(self.beta.len() - 1)]
    }

    /// The iteration at which round `r` (0: the warm start) ends.
    pub fn end_of(&self, r: u32) -> u64 {
        self.warm_iters + r as u64 * self.round_iters
    }

    /// The training config of a run up to the end of round `r`, checked: every round
    /// must end at a validation point, so selection sees every round's weights.
    pub fn train_config(&self, base: &TrainConfig, r: u32) -> Result<TrainConfig, String> {
        let every = base.validate_every;
        if !self.warm_iters.is_multiple_of(every) || !self.round_iters.is_multiple_of(every) {
            return Err(format!(
                "warm_iters ({}) and round_iters ({}) must be multiples of the training config's validate_every ({every}), so every round's \
                 checkpoint is validated",
                self.warm_iters, self.round_iters
            ));
        }
        let lr_step = match (self.round_lr, base.lr_step) {
            (None, step) => step,
            (Some(lr), None) => Some(LrStep { at: self.warm_iters, lr }),
            (Some(_), Some(_)) => return Err("round_lr: the training config has an lr_step of its own; give one of them".into()),
        };
        let loss_step = match (self.round_loss_weights, base.loss_step) {
            (None, step) => step,
            (Some(weights), None) => Some(LossStep { at: self.warm_iters, weights, brake: self.round_brake_loss.unwrap_or_default() }),
            (Some(_), Some(_)) => {
                return Err("round_loss_weights: the training config has a loss_step of its own; give one of them".into());
            }
        };
        let mut driving = base.driving.clone();
        if let Some(n) = self.select_episodes
            && r >= 1
        {
            match driving.as_mut() {
                Some(d) => d.episodes = n,
                None => return Err("select_episodes: the training config has no [driving] table to select by".into()),
            }
        }
        // The rounds' draws, in every round's config alike, as round_lr: the iterations
        // before warm_iters never draw them.
        let round_share = |name: &str, own: Option<f64>, from: u64, ours: Option<f64>| match ours {
            Some(_) if own.is_some() => Err(format!("{name}: the training config has a {name} of its own; give one of them")),
            Some(p) => Ok((Some(p), self.warm_iters)),
            None => Ok((own, from)),
        };
        let (bend_share, bend_share_from) = round_share("bend_share", base.bend_share, base.bend_share_from, self.bend_share)?;
        let (braking_share, braking_share_from) =
            round_share("braking_share", base.braking_share, base.braking_share_from, self.braking_share)?;
        let (steer_share, steer_share_from) = round_share("steer_share", base.steer_share, base.steer_share_from, self.steer_share)?;
        let (speed_jitter, speed_jitter_from) = round_share("speed_jitter", base.speed_jitter, base.speed_jitter_from, self.speed_jitter)?;
        Ok(TrainConfig {
            iters: self.end_of(r),
            lr_step,
            loss_step,
            driving,
            bend_share,
            bend_share_from,
            braking_share,
            braking_share_from,
            steer_share,
            steer_share_from,
            speed_jitter,
            speed_jitter_from,
            ..base.clone()
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DaggerError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Train(#[from] TrainError),
    #[error(transparent)]
    Collect(#[from] collect::CollectError),
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    #[error("{path}: {msg}")]
    Io { path: String, msg: String },
}

/// CPU seconds this process has used (user and system, all threads), from
/// /proc/self/stat; 0 where it cannot be read. Compute is counted in CPU time, halved
/// to two-core hours, so a run sharing the machine with another job is not charged
/// for the wait.
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name (which is in parentheses and may hold spaces).
    let rest = stat.rsplit_once(')').map_or("", |x| x.1);
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line (man 5 proc), the 12th and 13th
    // after the name (the state is the first), in clock ticks of 100 Hz on Linux.
    match (f.get(11).and_then(|x| x.parse::<f64>().ok()), f.get(12).and_then(|x| x.parse::<f64>().ok())) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => 0.0,
    }
}

/// Cores that two-core hours are counted on.
pub const CORES: f64 = 2.0;

fn read_json<T: serde::de::DeserializeOwned>(p: &Path) -> Result<T, String> {
    let t = std::fs::read_to_string(p).map_err(|e| e.to_string())?;
    serde_json::from_str(&t).map_err(|e| format!("not a record of this kind: {e}"))
}

fn io(p: &Path, e: impl std::fmt::Display) -> DaggerError {
    DaggerError::Io { path: p.display().to_string(), msg: e.to_string() }
}

/// `dagger.json`: what the folder's rounds were made from; a resume with other settings
/// is refused (more rounds continue).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DaggerSpec {
    pub variant: String,
    pub data: String,
    pub config: DaggerConfig,
    pub train: TrainConfig,
}

/// `rounds/rRR/round.json`: a finished drive.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoundDrive {
    pub round: u32,
    pub beta: f64,
    /// The iteration of the weights that drove, and their fnv1a64.
    pub learner_iteration: u64,
    pub learner_hash: String,
    pub episodes: usize,
    /// Kept frames, and those the learner's control drove.
    pub frames: usize,
    pub learner_frames: usize,
    /// Episodes that reached their goal, and how the others ended (collision, stuck,
    /// timeout).
    pub successes: usize,
    pub endings: BTreeMap<String, usize>,
    /// Wall time and CPU time of this drive (s), on `machine`.
    pub drive_s: f64,
    #[serde(default)]
    pub drive_cpu_s: f64,
    pub machine: String,
}

/// `rounds/rRR/trained.json` (`rounds/r00` for the warm start): a finished training.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RoundTrain {
    pub round: u32,
    pub iteration: u64,
    /// Wall time and CPU time of the training call that finished it, validation drives
    /// included (s): a segment resumed after a kill counts from its resume. A warm start
    /// taken from another folder (`warm_start`) counts that folder's recorded wall time
    /// (`bench experiment`'s `stage.json`, or `stage.wall` of an unfinished stage) as its
    /// two-core compute.
    pub train_s: f64,
    #[serde(default)]
    pub train_cpu_s: f64,
    pub vp: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warm_start: Option<String>,
}

impl RoundTrain {
    /// Two-core hours of this training.
    fn compute_h(&self) -> f64 {
        if self.warm_start.is_some() { self.train_s / 3600.0 } else { self.train_cpu_s / CORES / 3600.0 }
    }
}

/// One line of progress for the caller's bar.
pub enum Event<'a> {
    /// A new phase: its description and the length of its bar.
    Phase(String, u64),
    /// Training: a logged iteration.
    Iteration(&'a LogRow),
    /// Driving: kept frames so far.
    Frames(usize),
    /// A validation drive: set, episodes done, of total.
    Validating(&'a str, usize, usize),
    /// A finished step, to print.
    Done(String),
}

/// A `bench dagger` run.
pub struct Dagger {
    pub variant: Variant,
    pub data: PathBuf,
    pub config: DaggerConfig,
    /// The training config, its seed and batch already overridden by the caller.
    pub train: TrainConfig,
    pub out: PathBuf,
    pub device: tch::Device,
    /// A finished `bench train` folder of this run's variant, data and training config,
    /// trained to `warm_iters`: copied as round 0 instead of training it again.
    pub warm_start: Option<PathBuf>,
}

fn round_dir(out: &Path, r: u32) -> PathBuf {
    out.join("rounds").join(format!("r{r:02}"))
}

/// The seed of round `r`'s routes and traffic: another stream per round and training
/// seed, so no round repeats another's episodes (nor the dataset's: `collect` seeds).
fn round_seed(seed: u64, r: u32) -> u64 {
    crate::store::fnv(&format!("dagger/{seed}/{r}")) >> 34
}

impl Dagger {
    /// Runs the warm start and every round not yet done; returns `dagger.csv`'s rows.
    pub fn run(&self, on: &(dyn Fn(Event) + Sync)) -> Result<Vec<CsvRow>, DaggerError> {
        self.config.validate().map_err(DaggerError::Config)?;
        for r in [0, 1] {
            self.config.train_config(&self.train, r).map_err(|m| DaggerError::Config(format!("{}: {m}", self.config.train)))?;
        }
        let base = CollectConfig::of_dataset(&self.data)?;
        if let Some(src) = &self.warm_start {
            self.adopt(src)?;
        }
        self.claim()?;
        let threads = tch::get_num_threads();
        for r in 0..=self.config.rounds {
            let rdir = round_dir(&self.out, r);
            if r > 0 && !rdir.join("round.json").exists() {
                self.drive(r, &base, on)?;
                tch::set_num_threads(threads);
            }
            if !rdir.join("trained.json").exists() {
                self.train_round(r, on)?;
                // The log and the curve grow with every round, so a run that is
                // stopped (or still going) shows what it has done.
                let rows = self.csv()?;
                self.curve(&rows)?;
            }
        }
        let rows = self.csv()?;
        self.curve(&rows)?;
        Ok(rows)
    }

    /// Round 0 from `src`: the folder is checked to be this run's behaviour cloning
    /// (variant, data, training config, trained to exactly `warm_iters`) and copied
    /// whole into `out` (weights, optimiser, logs, validated checkpoints), so the rounds
    /// go on from it as from a warm start trained here. Its compute is its recorded
    /// wall time. A folder that already has its round 0 from `src` is left as it is.
    fn adopt(&self, src: &Path) -> Result<(), DaggerError> {
        let done = round_dir(&self.out, 0).join("trained.json");
        let name = crate::store::repo_relative(src);
        if done.exists() {
            let t: RoundTrain = read_json(&done).map_err(|e| io(&done, e))?;
            return match t.warm_start {
                Some(w) if w.starts_with(&name) => Ok(()),
                _ => {
                    Err(DaggerError::Config(format!("--warm-start {}: {} has its own round 0 already", src.display(), self.out.display())))
                }
            };
        }
        if std::fs::read_dir(&self.out).is_ok_and(|mut d| d.next().is_some()) {
            return Err(DaggerError::Config(format!(
                "--warm-start {}: {} is not empty; a warm start goes into a new --out",
                src.display(),
                self.out.display()
            )));
        }
        let spec_path = src.join("model.json");
        let mut old: train::ModelSpec = read_json(&spec_path).map_err(|e| io(&spec_path, e))?;
        let cfg = self.config.train_config(&self.train, 0).map_err(DaggerError::Config)?;
        old.config.iters = cfg.iters;
        // The rounds' rate, loss weights and draw shares start at warm_iters, where the
        // warm start stopped; one that starts earlier would have changed iterations the
        // folder trained without it, and stays a difference.
        train::adopt_later_steps(&mut old.config, &cfg, cfg.iters);
        let want = train::ModelSpec {
            variant: self.variant.clone(),
            config: cfg.clone(),
            data: crate::store::repo_relative(&self.data),
            extra_data: vec![],
            depth_model: None,
        };
        if old != want {
            return Err(DaggerError::Config(format!(
                "--warm-start {}: not this run's behaviour cloning ({})",
                src.display(),
                crate::store::field_differences(&old, &want).join("; ")
            )));
        }
        let have = train::trained_to(src);
        if have != cfg.iters {
            return Err(DaggerError::Config(format!(
                "--warm-start {}: trained to iteration {have}, the config's warm_iters is {}",
                src.display(),
                cfg.iters
            )));
        }
        // A finished `bench experiment` stage records its wall time in stage.json, a
        // running or cut-off one in stage.wall.
        let (record, wall_path) = (src.join("stage.json"), src.join("stage.wall"));
        let finished = read_json::<serde_json::Value>(&record).ok().and_then(|v| v.get("wall_s").and_then(|w| w.as_f64()));
        let (wall, from) = match finished {
            Some(w) => (w, "stage.json"),
            None => (
                std::fs::read_to_string(&wall_path).ok().and_then(|t| t.trim().parse().ok()).ok_or_else(|| {
                    io(&wall_path, "cannot read the folder's training time (stage.json or stage.wall, as bench experiment writes them); train round 0 here instead")
                })?,
                "stage.wall",
            ),
        };
        let tmp = self.out.with_extension("partial");
        let _ = std::fs::remove_dir_all(&tmp);
        copy_tree(src, &tmp)?;
        if self.out.exists() {
            std::fs::remove_dir(&self.out).map_err(|e| io(&self.out, e))?;
        }
        std::fs::rename(&tmp, &self.out).map_err(|e| io(&self.out, e))?;
        let vp = train::validation_rows(&self.out)?.iter().find(|v| v.iter == cfg.iters).map(|v| v.score.vp);
        let rec = RoundTrain {
            round: 0,
            iteration: cfg.iters,
            train_s: wall,
            train_cpu_s: 0.0,
            vp,
            warm_start: Some(format!("{name} (wall time from its {from})")),
        };
        std::fs::create_dir_all(round_dir(&self.out, 0)).map_err(|e| io(&self.out, e))?;
        write_atomic(&done, serde_json::to_string_pretty(&rec).unwrap_or_default().as_bytes())?;
        Ok(())
    }

    fn claim(&self) -> Result<(), DaggerError> {
        std::fs::create_dir_all(&self.out).map_err(|e| io(&self.out, e))?;
        let spec = DaggerSpec {
            variant: self.variant.name.clone(),
            data: crate::store::repo_relative(&self.data),
            config: self.config.clone(),
            train: TrainConfig { iters: 0, ..self.train.clone() },
        };
        let path = self.out.join("dagger.json");
        if path.exists() {
            let mut old: DaggerSpec = read_json(&path).map_err(|e| io(&path, e))?;
            old.config.rounds = spec.config.rounds;
            if old != spec {
                return Err(DaggerError::Config(format!(
                    "{} holds another dagger run ({}); use another --out",
                    self.out.display(),
                    crate::store::field_differences(&old, &spec).join("; ")
                )));
            }
        }
        write_atomic(&path, serde_json::to_string_pretty(&spec).unwrap_or_default().as_bytes())?;
        Ok(())
    }

    /// Round `r`'s drive: the weights at the end of round r - 1 drive, the expert labels.
    fn drive(&self, r: u32, base: &CollectConfig, on: &(dyn Fn(Event) + Sync)) -> Result<(), DaggerError> {
        let (t0, c0) = (std::time::Instant::now(), cpu_s());
        let rdir = round_dir(&self.out, r);
        std::fs::create_dir_all(&rdir).map_err(|e| io(&rdir, e))?;
        let at = self.config.end_of(r - 1);
        let learner = rdir.join("learner.ot");
        if !learner.exists() {
            let have = train::trained_to(&self.out);
            if have != at {
                return Err(DaggerError::Config(format!(
                    "{}: trained to iteration {have}, but round {r} drives the weights of iteration {at} (was the folder trained further by hand?)",
                    self.out.display()
                )));
            }
            let bytes = std::fs::read(self.out.join("last.ot")).map_err(|e| io(&self.out.join("last.ot"), e))?;
            write_atomic(&learner, &bytes)?;
        }
        let bytes = std::fs::read(&learner).map_err(|e| io(&learner, e))?;
        let hash = format!("{:016x}", crate::store::fnv_bytes(&bytes));
        let beta = self.config.beta_of(r);
        let cfg = CollectConfig {
            learner: Some(OnPolicy {
                model: "../../..".into(),
                weights: "../learner.ot".into(),
                weights_hash: hash.clone(),
                beta,
                round: r,
                episode_s: self.config.episode_s,
                all_branches: self.config.all_branches,
                corner_starts: self.config.corner_starts,
            }),
            hours: self.config.round_hours,
            seed: round_seed(self.train.seed, r),
            ..base.clone()
        };
        let data = rdir.join("data");
        let target = (self.config.round_hours * 36_000.0).ceil() as u64;
        on(Event::Phase(format!("round {r}: the learner of iteration {at} drives, beta {beta}"), target));
        let jobs = if self.config.jobs == 0 { std::thread::available_parallelism().map_or(1, |n| n.get()) } else { self.config.jobs };
        let entries = collect::collect(&cfg, &data, jobs, &|done, _| on(Event::Frames(done)))?;
        crate::store::failpoint("dagger:drive");
        let mut endings = BTreeMap::new();
        for e in &entries {
            let how = e.status.strip_prefix("kept: ").unwrap_or(&e.status).to_string();
            *endings.entry(how).or_insert(0) += 1;
        }
        let rec = RoundDrive {
            round: r,
            beta,
            learner_iteration: at,
            learner_hash: hash,
            episodes: entries.len(),
            frames: entries.iter().map(|e| e.frames).sum(),
            learner_frames: entries.iter().filter_map(|e| e.learner_frames).sum(),
            successes: endings.get("success").copied().unwrap_or(0),
            endings,
            drive_s: t0.elapsed().as_secs_f64(),
            drive_cpu_s: cpu_s() - c0,
            machine: crate::provenance::machine(),
        };
        write_atomic(&rdir.join("round.json"), serde_json::to_string_pretty(&rec).unwrap_or_default().as_bytes())?;
        on(Event::Done(format!(
            "round {r}: {} episodes, {} frames ({:.0}% driven by the learner), {} reached the goal, {:?}",
            rec.episodes,
            rec.frames,
            100.0 * rec.learner_frames as f64 / rec.frames.max(1) as f64,
            rec.successes,
            rec.endings
        )));
        Ok(())
    }

    /// Training to the end of round `r` on the dataset and rounds 1..=r.
    fn train_round(&self, r: u32, on: &(dyn Fn(Event) + Sync)) -> Result<(), DaggerError> {
        let (t0, c0) = (std::time::Instant::now(), cpu_s());
        let cfg = self.config.train_config(&self.train, r).map_err(DaggerError::Config)?;
        let extra: Vec<PathBuf> = (1..=r).map(|k| round_dir(&self.out, k).join("data")).collect();
        on(Event::Phase(
            if r == 0 { "round 0: behaviour cloning on the expert data".into() } else { format!("round {r}: training on the aggregate") },
            cfg.iters,
        ));
        let out = self.out.clone();
        let mut drive = |iter: u64, weights: &Path| -> Result<DrivingScore, String> {
            let dv = cfg.driving.as_ref().expect("validate is passed only with a driving config");
            let show = |set: &str, done: usize, total: usize| on(Event::Validating(set, done, total));
            let score = select::drive_checkpoint(&out, weights, iter, dv, &Default::default(), &show).map_err(|e| e.to_string())?;
            on(Event::Done(format!("iteration {iter}: {}", select::score_line(&score))));
            Ok(score)
        };
        let validate: Option<train::Validate> = if cfg.driving.is_some() { Some(&mut drive) } else { None };
        train::train_on(
            &self.variant,
            &self.data,
            &extra,
            &cfg,
            &self.out,
            self.device,
            None,
            &mut |row| on(Event::Iteration(row)),
            validate,
        )?;
        let vp = train::validation_rows(&self.out)?.iter().find(|v| v.iter == cfg.iters).map(|v| v.score.vp);
        let rec = RoundTrain {
            round: r,
            iteration: cfg.iters,
            train_s: t0.elapsed().as_secs_f64(),
            train_cpu_s: cpu_s() - c0,
            vp,
            warm_start: None,
        };
        let rdir = round_dir(&self.out, r);
        std::fs::create_dir_all(&rdir).map_err(|e| io(&rdir, e))?;
        write_atomic(&rdir.join("trained.json"), serde_json::to_string_pretty(&rec).unwrap_or_default().as_bytes())?;
        Ok(())
    }

    /// `dagger.csv` from the rounds' records, written atomically.
    fn csv(&self) -> Result<Vec<CsvRow>, DaggerError> {
        let rows = rows(&self.out, self.config.rounds)?;
        let mut text = String::from(CSV_HEADER);
        text.push('\n');
        for r in &rows {
            text.push_str(&r.csv());
            text.push('\n');
        }
        write_atomic(&self.out.join("dagger.csv"), text.as_bytes())?;
        Ok(rows)
    }

    /// `dagger.png`: V_P and the rounds' own success against compute.
    fn curve(&self, rows: &[CsvRow]) -> Result<(), DaggerError> {
        use crate::chart::{PALETTE, Series, YAxis};
        let series = vec![
            Series {
                name: "V_P (validation pairs)".into(),
                colour: PALETTE[0],
                points: rows.iter().filter_map(|r| r.vp.map(|v| (r.compute_h, v))).collect(),
                dots: false,
            },
            Series {
                name: "goal reached in the round's own drives".into(),
                colour: PALETTE[1],
                points: rows
                    .iter()
                    .filter(|r| r.episodes > 0)
                    .map(|r| (r.compute_h, 100.0 * r.successes as f64 / r.episodes as f64))
                    .collect(),
                dots: true,
            },
        ];
        let title = format!("bench dagger: {} ({})", self.variant.name, self.out.display());
        let img =
            crate::chart::lines(&title, "compute (two-core hours: CPU hours / 2)", "%", &series, YAxis::Fixed(0.0, 100.0), (900, 500))
                .map_err(|e| DaggerError::Config(e.0))?;
        crate::chart::save(&img, &self.out.join("dagger.png")).map_err(|e| DaggerError::Config(e.0))?;
        Ok(())
    }
}

fn copy_tree(from: &Path, to: &Path) -> Result<(), DaggerError> {
    std::fs::create_dir_all(to).map_err(|e| io(to, e))?;
    for e in std::fs::read_dir(from).map_err(|e| io(from, e))? {
        let p = e.map_err(|e| io(from, e))?.path();
        let dst = to.join(p.file_name().unwrap_or_default());
        if p.is_dir() {
            copy_tree(&p, &dst)?;
        } else {
            std::fs::copy(&p, &dst).map_err(|e| io(&p, e))?;
        }
    }
    Ok(())
}

pub const CSV_HEADER: &str = "round,beta,iteration,episodes,frames,learner_share,successes,vp,drive_h,train_h,compute_h";

/// One round of `dagger.csv` (round 0: the warm start, no drive).
#[derive(Debug, Clone, PartialEq)]
pub struct CsvRow {
    pub round: u32,
    pub beta: Option<f64>,
    pub iteration: u64,
    pub episodes: usize,
    pub frames: usize,
    pub learner_share: Option<f64>,
    pub successes: usize,
    pub vp: Option<f64>,
    /// Wall hours of this round's drive and training.
    pub drive_h: f64,
    pub train_h: f64,
    /// Two-core hours (CPU hours / 2) of every drive and training up to the end of this
    /// round, the warm start included.
    pub compute_h: f64,
}

impl CsvRow {
    fn csv(&self) -> String {
        let opt = |v: Option<f64>| v.map_or(String::new(), |x| format!("{x}"));
        format!(
            "{},{},{},{},{},{},{},{},{:.4},{:.4},{:.4}",
            self.round,
            opt(self.beta),
            self.iteration,
            self.episodes,
            self.frames,
            self.learner_share.map_or(String::new(), |x| format!("{x:.4}")),
            self.successes,
            opt(self.vp),
            self.drive_h,
            self.train_h,
            self.compute_h
        )
    }
}

/// The finished rounds 0..=rounds of a dagger folder (a round counts once trained).
pub fn rows(out: &Path, rounds: u32) -> Result<Vec<CsvRow>, DaggerError> {
    let mut rows = vec![];
    let mut compute = 0.0;
    for r in 0..=rounds {
        let rdir = round_dir(out, r);
        let tp = rdir.join("trained.json");
        if !tp.exists() {
            break;
        }
        let t: RoundTrain = read_json(&tp).map_err(|e| io(&tp, e))?;
        let d: Option<RoundDrive> = if r > 0 {
            let p = rdir.join("round.json");
            Some(read_json(&p).map_err(|e| io(&p, e))?)
        } else {
            None
        };
        let drive_h = d.as_ref().map_or(0.0, |d| d.drive_s / 3600.0);
        compute += d.as_ref().map_or(0.0, |d| d.drive_cpu_s / CORES / 3600.0) + t.compute_h();
        rows.push(CsvRow {
            round: r,
            beta: d.as_ref().map(|d| d.beta),
            iteration: t.iteration,
            episodes: d.as_ref().map_or(0, |d| d.episodes),
            frames: d.as_ref().map_or(0, |d| d.frames),
            learner_share: d.as_ref().map(|d| d.learner_frames as f64 / d.frames.max(1) as f64),
            successes: d.as_ref().map_or(0, |d| d.successes),
            vp: t.vp,
            drive_h,
            train_h: t.train_s / 3600.0,
            compute_h: compute,
        });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> DaggerConfig {
        DaggerConfig {
            train: "t.toml".into(),
            warm_iters: 400,
            rounds: 3,
            round_iters: 200,
            round_hours: 0.05,
            beta: vec![0.5, 0.25],
            episode_s: None,
            all_branches: false,
            jobs: 0,
            round_lr: None,
            select_episodes: None,
            bend_share: None,
            braking_share: None,
            steer_share: None,
            round_loss_weights: None,
            round_brake_loss: None,
            speed_jitter: None,
            corner_starts: None,
        }
    }

    /// A training config validating every 200 iterations, as `cfg()`'s rounds need.
    fn base_train() -> TrainConfig {
        toml::from_str(
            "lr = 1e-3\nlr_halve_every = 50000\nbatch = 120\niters = 7\nloss_weights = [0.5, 0.45, 0.05]\nbeta = 0.95\nvalidate_every = \
             200\ncheckpoint_every = 100\nvalidation_rows = 8\nseed = 0\n",
        )
        .unwrap()
    }

    #[test]
    fn the_committed_dagger_configs_load_and_differ_from_dagger_cpu_in_one_field_each() {
        let root = crate::store::repo_root();
        let load = |name: &str| {
            let c = DaggerConfig::load(&root.join("configs/train").join(name)).unwrap();
            let t = TrainConfig::load(&root.join(&c.train)).unwrap();
            c.train_config(&t, c.rounds).unwrap();
            c
        };
        let (plain, branches) = (load("dagger-cpu.toml"), load("dagger-cpu-branches.toml"));
        assert!(!plain.all_branches && branches.all_branches);
        assert_eq!(DaggerConfig { all_branches: false, ..branches }, plain);
        // The fourth experiment's: its warm start's recipe, the rounds at their own rate.
        let four = load("dagger-cpu-4.toml");
        assert_eq!((four.train.as_str(), four.round_lr), ("configs/train/cil-experiment-cpu-4.toml", Some(2e-4)));
        let four_branches = load("dagger-cpu-4-branches.toml");
        assert!(four_branches.all_branches);
        assert_eq!(DaggerConfig { all_branches: false, ..four_branches }, four.clone());
        let four_bends = load("dagger-cpu-4-bends.toml");
        assert_eq!(four_bends.bend_share, Some(0.25));
        assert_eq!(DaggerConfig { bend_share: None, ..four_bends.clone() }, four.clone());
        let four_brakes = load("dagger-cpu-4-brakes.toml");
        assert_eq!(four_brakes.braking_share, Some(0.3));
        assert_eq!(DaggerConfig { braking_share: None, ..four_brakes.clone() }, four);
        let heavy = load("dagger-cpu-4-brakes-heavy.toml");
        assert_eq!(heavy.round_loss_weights, Some([0.5, 0.45, 0.45]));
        assert_eq!(DaggerConfig { round_loss_weights: None, ..heavy.clone() }, four_brakes);
        let both = load("dagger-cpu-4-brakes-heavy-bends.toml");
        assert_eq!(both.bend_share, four_bends.bend_share);
        assert_eq!(DaggerConfig { bend_share: None, ..both }, heavy);
        let steering = load("dagger-cpu-4-brakes-heavy-steer.toml");
        assert_eq!(steering.steer_share, Some(0.3));
        assert_eq!(DaggerConfig { steer_share: None, ..steering.clone() }, heavy);
        let squared = load("dagger-cpu-4-brakes-heavy-steer-l2.toml");
        assert_eq!((squared.round_brake_loss, squared.round_loss_weights), (Some(BrakeLoss::L2), Some([0.5, 0.45, 0.9])));
        assert_eq!(DaggerConfig { round_brake_loss: None, round_loss_weights: steering.round_loss_weights, ..squared.clone() }, steering);
        let corners = load("dagger-cpu-4-brakes-heavy-corners.toml");
        assert_eq!(corners.corner_starts, Some(0.5));
        assert_eq!(DaggerConfig { corner_starts: None, ..corners }, heavy);
        let moving = load("dagger-cpu-4-brakes-heavy-steer-l2m.toml");
        assert_eq!(moving.round_brake_loss, Some(BrakeLoss::L2Moving));
        assert_eq!(DaggerConfig { round_brake_loss: Some(BrakeLoss::L2), ..moving }, squared);
    }

    #[test]
    fn a_warm_start_is_refused_when_the_config_steps_its_rate_before_warm_iters_and_taken_from_there_on() {
        let base = base_train();
        let dir = std::env::temp_dir().join(format!("mjdrive-warm-adopt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (src, data) = (dir.join("warm"), dir.join("data"));
        std::fs::create_dir_all(&src).unwrap();
        let variant = Variant::parse("ef").unwrap();
        // The warm start trained to warm_iters (400) with neither step nor share.
        let warm = train::ModelSpec {
            variant: variant.clone(),
            config: TrainConfig { iters: 400, ..base.clone() },
            data: crate::store::repo_relative(&data),
            extra_data: vec![],
            depth_model: None,
        };
        std::fs::write(src.join("model.json"), serde_json::to_string(&warm).unwrap()).unwrap();
        let run = |train: TrainConfig, config: DaggerConfig, out: &str| {
            Dagger {
                variant: variant.clone(),
                data: data.clone(),
                config,
                train,
                out: dir.join(out),
                device: tch::Device::Cpu,
                warm_start: Some(src.clone()),
            }
            .adopt(&src)
            .unwrap_err()
            .to_string()
        };
        // A step at 200 would have changed iterations 200-399, which the folder
        // trained at the base rate: another run's folder.
        let early = TrainConfig { lr_step: Some(LrStep { at: 200, lr: 2e-4 }), ..base.clone() };
        let e = run(early, cfg(), "early");
        assert!(e.contains("not this run's behaviour cloning") && e.contains("lr_step"), "{e}");
        let early = TrainConfig { bend_share: Some(0.2), bend_share_from: 200, ..base.clone() };
        let e = run(early, cfg(), "early-share");
        assert!(e.contains("not this run's behaviour cloning") && e.contains("bend_share"), "{e}");
        // From warm_iters on (round_lr, round_loss_weights, the rounds' shares) it is
        // this run's: the check goes on to the folder's trained iterations (none here).
        let rounds = DaggerConfig { round_lr: Some(2e-4), round_loss_weights: Some([0.5, 0.45, 0.45]), braking_share: Some(0.3), ..cfg() };
        let e = run(base.clone(), rounds, "rounds");
        assert!(e.contains("trained to iteration 0, the config's warm_iters is 400"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn rounds_end_at_validation_points_and_beta_holds_its_last_value() {
        let c = cfg();
        assert_eq!((c.beta_of(1), c.beta_of(2), c.beta_of(7)), (0.5, 0.25, 0.25));
        assert_eq!((c.end_of(0), c.end_of(1), c.end_of(3)), (400, 600, 1000));
        let base = base_train();
        assert_eq!(c.train_config(&base, 2).unwrap().iters, 800);
        // round_lr: the training's rate from the warm start's end on, in every round's
        // config alike (the folder's description does not change between rounds).
        assert_eq!(c.train_config(&base, 2).unwrap().lr_step, None);
        let fine = DaggerConfig { round_lr: Some(2e-4), ..cfg() };
        let step = Some(LrStep { at: 400, lr: 2e-4 });
        assert_eq!((fine.train_config(&base, 0).unwrap().lr_step, fine.train_config(&base, 3).unwrap().lr_step), (step, step));
        let own = TrainConfig { lr_step: Some(LrStep { at: 10, lr: 1e-4 }), ..base.clone() };
        assert!(fine.train_config(&own, 1).unwrap_err().contains("round_lr"));
        // round_loss_weights: as round_lr, the weights from the warm start's end on.
        let heavy = DaggerConfig { round_loss_weights: Some([0.5, 0.45, 0.45]), ..cfg() };
        let step = Some(LossStep { at: 400, weights: [0.5, 0.45, 0.45], brake: BrakeLoss::L1 });
        assert_eq!((heavy.train_config(&base, 0).unwrap().loss_step, heavy.train_config(&base, 3).unwrap().loss_step), (step, step));
        // round_brake_loss joins that step, and needs it.
        let squared = DaggerConfig { round_brake_loss: Some(BrakeLoss::L2), ..heavy.clone() };
        assert_eq!(squared.train_config(&base, 1).unwrap().brake_loss_at(400), BrakeLoss::L2);
        assert_eq!(squared.train_config(&base, 1).unwrap().brake_loss_at(399), BrakeLoss::L1);
        let alone = DaggerConfig { round_brake_loss: Some(BrakeLoss::L2), ..cfg() };
        assert!(alone.validate().unwrap_err().starts_with("round_brake_loss needs round_loss_weights"));
        assert_eq!(heavy.train_config(&base, 3).unwrap().loss_weights_at(399), base.loss_weights);
        let own = TrainConfig { loss_step: Some(LossStep { at: 10, weights: [1.0; 3], brake: BrakeLoss::L1 }), ..base.clone() };
        assert!(heavy.train_config(&own, 1).unwrap_err().contains("round_loss_weights"));
        assert!(
            DaggerConfig { round_loss_weights: Some([0.5, -0.1, 0.4]), ..cfg() }.validate().unwrap_err().contains("round_loss_weights")
        );
        // select_episodes: the rounds' validation episodes; the warm start keeps its own.
        let sel = DaggerConfig { select_episodes: Some(17), ..cfg() };
        assert!(sel.train_config(&base, 1).unwrap_err().contains("no [driving] table"));
        let driving = train::DrivingValidation { suite: "validation".into(), task: "one-turn".into(), episodes: 5, jobs: 0, lockstep: 1 };
        let driven = TrainConfig { driving: Some(driving), ..base.clone() };
        let episodes = |r: u32| sel.train_config(&driven, r).unwrap().driving.unwrap().episodes;
        assert_eq!((episodes(0), episodes(1), episodes(3)), (5, 17, 17));
        assert_eq!(cfg().train_config(&driven, 3).unwrap().driving, driven.driving);
        // bend_share: the rounds' draw from warm_iters on, in every round's config alike.
        let bends = DaggerConfig { bend_share: Some(0.25), ..cfg() };
        for r in [0, 2] {
            let t = bends.train_config(&base, r).unwrap();
            assert_eq!((t.bend_share, t.bend_share_from), (Some(0.25), 400));
        }
        let own = TrainConfig { bend_share: Some(0.1), ..base.clone() };
        assert!(bends.train_config(&own, 1).unwrap_err().contains("bend_share"));
        assert!(DaggerConfig { bend_share: Some(1.5), ..cfg() }.validate().unwrap_err().contains("bend_share"));
        let brakes = DaggerConfig { braking_share: Some(0.3), ..cfg() };
        let t = brakes.train_config(&base, 1).unwrap();
        assert_eq!((t.braking_share, t.braking_share_from, t.bend_share), (Some(0.3), 400, None));
        assert!(DaggerConfig { braking_share: Some(1.0), ..cfg() }.validate().unwrap_err().contains("braking_share"));
        let steering = DaggerConfig { steer_share: Some(0.3), ..cfg() };
        let t = steering.train_config(&base, 2).unwrap();
        assert_eq!((t.steer_share, t.steer_share_from, t.braking_share), (Some(0.3), 400, None));
        let own = TrainConfig { steer_share: Some(0.1), ..base.clone() };
        assert!(steering.train_config(&own, 1).unwrap_err().contains("steer_share"));
        assert!(DaggerConfig { steer_share: Some(1.0), ..cfg() }.validate().unwrap_err().contains("steer_share"));
        let jitter = DaggerConfig { speed_jitter: Some(0.25), ..cfg() };
        let t = jitter.train_config(&base, 1).unwrap();
        assert_eq!(
            (t.speed_jitter, t.speed_jitter_from, t.speed_jitter_at(399), t.speed_jitter_at(400)),
            (Some(0.25), 400, None, Some(0.25))
        );
        assert!(jitter.train_config(&TrainConfig { speed_jitter: Some(0.1), ..base.clone() }, 1).unwrap_err().contains("speed_jitter"));
        assert!(DaggerConfig { speed_jitter: Some(-0.1), ..cfg() }.validate().unwrap_err().contains("speed_jitter"));
        let odd = DaggerConfig { round_iters: 300, ..cfg() };
        assert!(odd.train_config(&base, 1).unwrap_err().contains("validate_every (200)"));
        for (bad, what) in [
            (DaggerConfig { beta: vec![], ..cfg() }, "beta"),
            (DaggerConfig { beta: vec![1.5], ..cfg() }, "1.5"),
            (DaggerConfig { round_hours: 0.0, ..cfg() }, "round_hours"),
            (DaggerConfig { warm_iters: 0, ..cfg() }, "warm_iters"),
            (DaggerConfig { episode_s: Some(f64::NAN), ..cfg() }, "episode_s"),
            (DaggerConfig { round_lr: Some(-1e-4), ..cfg() }, "round_lr"),
            (DaggerConfig { select_episodes: Some(0), ..cfg() }, "select_episodes"),
        ] {
            assert!(bad.validate().unwrap_err().contains(what), "{what}");
        }
        // Rounds draw other episodes than each other.
        assert_ne!(round_seed(0, 1), round_seed(0, 2));
        assert_ne!(round_seed(0, 1), round_seed(1, 1));
    }
}
