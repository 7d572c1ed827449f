//! Drivers. Every driver, privileged or learned, sees an `Observation` and returns a
//! `Control`; the same episode loop (`crate::episode`) runs any of them.
//!
//! A driver declares what it sees: its sensor rig (cameras and images, rendered by the
//! episode exactly as asked) and whether it is privileged. Only privileged drivers (the
//! expert, noise around it) get the world and the route; the traffic treats every ego
//! the same way, from what can be observed of it (`World::ego_occupancy`).

pub mod cil;
pub mod expert;
pub mod mixture;
pub mod noise;
pub mod reference;
pub mod spec;
pub mod torchscript;

use crate::plan::{Command, RouteTracker};
use crate::sensors::rig::{CameraImages, Rig};
use crate::world::{Control, Measurements, World};

/// What a privileged driver may read besides its observation.
pub struct Privileged<'a> {
    pub world: &'a World,
    pub route: &'a RouteTracker,
}

/// What a driver sees each frame.
pub struct Observation<'a> {
    pub measurements: &'a Measurements,
    pub command: Command,
    /// The rendered cameras (the driver's rig, perhaps with more a recorder asked for),
    /// in protocol order; look a camera up with `camera`.
    pub cameras: &'a [CameraImages],
    /// Some only for drivers that declare `privileged()`.
    pub privileged: Option<Privileged<'a>>,
}

impl Observation<'_> {
    pub fn camera(&self, name: &str) -> Option<&CameraImages> {
        self.cameras.iter().find(|c| c.camera == name)
    }

    /// This observation under `command`, without the world and route: what an
    /// unprivileged driver sees (a DAgger learner; the expert on another branch's route).
    pub fn unprivileged(&self, command: Command) -> Observation<'_> {
        Observation { measurements: self.measurements, command, cameras: self.cameras, privileged: None }
    }

    /// The centre camera, which the learned drivers read (protocol: only it drives).
    pub fn centre(&self) -> Result<&CameraImages, AgentError> {
        self.camera("center").ok_or_else(|| AgentError("no centre camera image in the observation".into()))
    }
}

/// A driver that could not act: the episode fails with this message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct AgentError(pub String);

pub use crate::provenance::ModelFile;

/// Where and how learned drivers run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct AgentOptions {
    pub device: Device,
    /// Torch intra-op threads per worker (each worker also renders; 1 keeps them from
    /// fighting over the cores).
    pub torch_threads: usize,
}

impl Default for AgentOptions {
    fn default() -> Self {
        AgentOptions { device: Device::Cpu, torch_threads: 1 }
    }
}

/// `--device`: cpu, cuda (the first GPU; needs a CUDA libtorch), or auto (cuda when
/// available).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    Cpu,
    Cuda,
    Auto,
}

impl Device {
    pub fn tch(self) -> tch::Device {
        match self {
            Device::Cpu => tch::Device::Cpu,
            Device::Cuda => tch::Device::Cuda(0),
            Device::Auto => tch::Device::cuda_if_available(),
        }
    }
}

pub trait Agent {
    /// A short name for logs and results ("expert", "torchscript:PATH").
    fn name(&self) -> String;
    /// What the episode must render for `act`; nothing by default.
    fn rig(&self) -> Rig {
        Rig::none()
    }
    /// Whether `act` reads the world and route (`Observation::privileged`).
    fn privileged(&self) -> bool {
        false
    }
    /// Called before each episode.
    fn reset(&mut self) {}
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError>;
    /// For drivers that perturb another's control (noise injection): the unperturbed
    /// control of the last `act` and whether a perturbation was on. Datasets store the
    /// clean control as the label while the perturbed one drives.
    fn label(&self) -> Option<Label> {
        None
    }
    /// What this driver would do now under each command (indexed by CIL branch:
    /// follow, left, right, straight), where a command has a path of its own: at a
    /// junction approach each way through the junction, elsewhere the current command
    /// only. None for drivers that cannot tell (every learned one). On-policy rounds
    /// label every branch an image can supervise with it (`bench dagger`,
    /// `all_branches`). Computed without changing the driver's state.
    fn branch_labels(&self, obs: &Observation) -> Option<BranchLabels> {
        let _ = obs;
        None
    }
    /// Model files this driver loaded (hashed into the results' provenance).
    fn models(&self) -> Vec<ModelFile> {
        vec![]
    }
    /// An error that must stop a whole run rather than fail one episode (a Python
    /// policy that raised): the runner checks it after each episode and keeps no record
    /// of that episode, so a resumed run drives it again.
    fn fatal(&self) -> Option<String> {
        None
    }
    /// The most observations `act_batch` takes in one call: more than 1 for a driver
    /// that runs one batched forward pass for several lockstep episodes (`bench run
    /// --lockstep`). Such a driver keeps no state between frames or episodes.
    fn max_batch(&self) -> usize {
        1
    }
    /// Acts on the observations of several episodes at once, one result each, computed
    /// as if `rows` observations were given (`rows` >= `obs.len()`): a batching driver
    /// pads its batch to `rows`, so what an episode gets depends on `rows` alone, never
    /// on which other episodes share the batch (see `bench::lockstep`). By default, one
    /// `act` after another.
    fn act_batch(&mut self, obs: &[Observation], rows: usize) -> Vec<Result<Control, AgentError>> {
        let _ = rows;
        obs.iter().map(|o| self.act(o)).collect()
    }
}

/// The forward speeds [rows, 1] (m/s) and command codes [rows] of a batch's
/// observations, padded with the first's up to `rows` as `learn::model::padded` pads
/// their images.
pub(crate) fn measurement_rows(obs: &[Observation], rows: usize) -> (tch::Tensor, tch::Tensor) {
    fn pad<T: Copy>(mut v: Vec<T>, rows: usize) -> Vec<T> {
        if let Some(&first) = v.first() {
            v.resize(rows.max(v.len()), first);
        }
        v
    }
    let speeds = pad(obs.iter().map(|o| o.measurements.forward_speed as f32).collect(), rows);
    let commands = pad(obs.iter().map(|o| o.command.code() as i64).collect(), rows);
    (tch::Tensor::from_slice(&speeds).view([-1, 1]), tch::Tensor::from_slice(&commands))
}

/// The first `n` rows of a [rows, 3] (steer, throttle, brake) tensor.
pub(crate) fn rows_to_controls(out: &tch::Tensor, n: usize) -> Result<Vec<Control>, String> {
    let v: Vec<f32> = Vec::try_from(out.to_kind(tch::Kind::Float).to_device(tch::Device::Cpu).flatten(0, -1))
        .map_err(|e| crate::learn::script::torch_msg(&e))?;
    if v.len() < 3 * n {
        return Err(format!("forward returned {} values for {n} observations, expected [{n}, 3] at least", v.len()));
    }
    Ok(v.chunks_exact(3).take(n).map(|c| Control { steer: c[0], throttle: c[1], brake: c[2] }).collect())
}

/// A batch's controls, or its one error for every observation.
pub(crate) fn batch_results(r: Result<Vec<Control>, String>, n: usize) -> Vec<Result<Control, AgentError>> {
    match r {
        Ok(c) => c.into_iter().map(Ok).collect(),
        Err(e) => vec![Err(AgentError(e)); n],
    }
}

/// The largest batch the learned drivers take (`Agent::max_batch`).
pub const MAX_BATCH: usize = 64;

/// A control per CIL branch (follow, left, right, straight), where defined.
pub type BranchLabels = [Option<Control>; 4];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Label {
    pub clean: Control,
    pub noise: bool,
    /// The learner's control drove this frame, not the labelling driver's (on-policy
    /// rounds, `mixture::Mixture`).
    pub learner: bool,
    /// The labelling driver's control under every command it can tell
    /// (`Agent::branch_labels`), when asked for.
    pub branches: Option<BranchLabels>,
}

/// A boxed or borrowed driver is a driver (the runner keeps `Box<dyn Agent>`, the
/// collector wraps a borrowed one in noise).
macro_rules! forward_agent {
    ($($t:ty),*) => {$(
        impl<A: Agent + ?Sized> Agent for $t {
            fn name(&self) -> String {
                (**self).name()
            }
            fn rig(&self) -> Rig {
                (**self).rig()
            }
            fn privileged(&self) -> bool {
                (**self).privileged()
            }
            fn reset(&mut self) {
                (**self).reset()
            }
            fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
                (**self).act(obs)
            }
            fn label(&self) -> Option<Label> {
                (**self).label()
            }
            fn branch_labels(&self, obs: &Observation) -> Option<BranchLabels> {
                (**self).branch_labels(obs)
            }
            fn models(&self) -> Vec<ModelFile> {
                (**self).models()
            }
            fn fatal(&self) -> Option<String> {
                (**self).fatal()
            }
            fn max_batch(&self) -> usize {
                (**self).max_batch()
            }
            fn act_batch(&mut self, obs: &[Observation], rows: usize) -> Vec<Result<Control, AgentError>> {
                (**self).act_batch(obs, rows)
            }
        }
    )*};
}

forward_agent!(Box<A>, &mut A);
