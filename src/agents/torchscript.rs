//! `--agent torchscript:FILE`: any TorchScript module drives, batch 1, with this
//! signature (the README shows it with a PyTorch example):
//!
//! ```text
//! forward(images: Tensor[1, C, 88, 200], speed: Tensor[1, 1] float32 (m/s),
//!         command: Tensor[1] int64 (2 follow, 3 left, 4 right, 5 straight, 0 goal))
//!     -> Tensor[1, 3]: steer in [-1, 1] (positive right), throttle, brake in [0, 1]
//! ```
//!
//! The images are the centre camera's 200x88 network view, channels stacked in the
//! order the config lists them: `rgb` (3), `active_depth` (1, the 0..255 channel),
//! `active_depth_fine` (1, the same scale unrounded; float32 only), `depth` (1, metres),
//! `seg` (1, class id). With `"dtype": "uint8"` (the default) the
//! tensor is uint8 as rendered (depth is not allowed); with `"float32"`, rgb and
//! active_depth are divided by 255, depth stays in metres and seg is the class id.
//!
//! The config comes from a JSON sidecar next to the file (`model.pt` -> `model.json`),
//! else from a method `mjdrive_config() -> str` returning the same JSON (a scripted
//! module can carry it), else the default `{"images": ["rgb"], "dtype": "uint8"}`.
//! The module is checked by a forward pass on zeros when it loads: a wrong signature is
//! a one-line error naming the file, before any episode runs.

use super::AgentOptions;
use super::{Agent, AgentError, ModelFile, Observation};
use crate::learn::model::padded;
pub use crate::learn::model::{cat_promoted, stacked_images};
pub use crate::learn::script::TsConfig;
pub(crate) use crate::learn::script::{module_config, torch_msg};
use crate::sensors::camera::{NET_H, NET_W};
use crate::sensors::rig::{CameraImages, ImageKinds, Rig};
use crate::world::Control;
use std::path::{Path, PathBuf};
use tch::{CModule, Kind, Tensor};

#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct LoadError {
    pub path: String,
    pub msg: String,
}

pub struct TorchScriptAgent {
    path: PathBuf,
    module: CModule,
    cfg: TsConfig,
    kinds: ImageKinds,
    device: tch::Device,
    model: ModelFile,
    /// Whether the module takes a batch of several rows (`Agent::max_batch`): found by a
    /// forward pass of two rows when it loads, since a module traced at batch 1 may
    /// have the batch size baked in.
    batches: bool,
}

impl TorchScriptAgent {
    pub fn load(path: &Path, opts: &AgentOptions) -> Result<TorchScriptAgent, LoadError> {
        let err = |msg: String| LoadError { path: path.display().to_string(), msg };
        let bytes = std::fs::read(path).map_err(|e| err(format!("cannot read: {e}")))?;
        tch::set_num_threads(opts.torch_threads.max(1) as i32);
        let device = opts.device.tch();
        if device != tch::Device::Cpu && !tch::Cuda::is_available() {
            return Err(err("--device cuda: this libtorch sees no CUDA device (point LIBTORCH at a CUDA build; README, GPU)".into()));
        }
        let mut module = CModule::load_data_on_device(&mut bytes.as_slice(), device)
            .map_err(|e| err(format!("not a TorchScript module: {}", torch_msg(&e))))?;
        module.set_eval();
        let cfg: TsConfig = module_config(path, &module, TsConfig::default(), "TorchScript driver config")
            .map_err(|(p, msg)| LoadError { path: p.display().to_string(), msg })?;
        let kinds = cfg.kinds().map_err(|m| err(format!("config: {m}")))?;
        let mut agent =
            TorchScriptAgent { path: path.to_path_buf(), module, cfg, kinds, device, model: ModelFile::of(path, &bytes), batches: false };
        // The signature check: zeros in, [1, 3] finite out.
        let zeros = blank_camera();
        let c = agent.infer(&zeros, 0.0, 2).map_err(|m| err(format!("wrong signature: {m}")))?;
        finite_at_rest(c).map_err(|m| err(format!("forward returned {m}")))?;
        // The same frame twice at rest, through the batched path.
        let probe = agent.image_tensor(&zeros);
        let (speed, command) = (Tensor::zeros([2, 1], (Kind::Float, device)), Tensor::from_slice(&[2i64, 2]).to_device(device));
        agent.batches = probe.and_then(|x| agent.forward_batch(padded(&[x], 2), speed, command, 2)).is_ok();
        Ok(agent)
    }

    pub fn config(&self) -> &TsConfig {
        &self.cfg
    }

    /// The image tensor [1, C, 88, 200] of one camera, as the config asks.
    pub fn image_tensor(&self, cam: &CameraImages) -> Result<Tensor, String> {
        Ok(stacked_images(cam, &self.cfg.images, self.cfg.dtype == "float32")?.to_device(self.device))
    }

    /// The module's forward pass on a batch of `rows`, its shape checked.
    fn forward_batch(&mut self, images: Tensor, speed: Tensor, command: Tensor, rows: usize) -> Result<Vec<Control>, String> {
        let out = tch::no_grad(|| self.module.forward_ts(&[images, speed, command])).map_err(|e| torch_msg(&e))?;
        if out.size() != [rows as i64, 3] {
            return Err(format!("forward returned a tensor of shape {:?} for a batch of {rows}, expected [{rows}, 3]", out.size()));
        }
        super::rows_to_controls(&out, rows)
    }

    fn infer(&mut self, cam: &CameraImages, speed: f64, command: u8) -> Result<Control, String> {
        let images = self.image_tensor(cam)?;
        let speed = Tensor::from_slice(&[speed as f32]).view([1, 1]).to_device(self.device);
        let command = Tensor::from_slice(&[command as i64]).to_device(self.device);
        let out = tch::no_grad(|| self.module.forward_ts(&[images, speed, command])).map_err(|e| torch_msg(&e))?;
        let size = out.size();
        if !(size == [1, 3] || size == [3]) {
            return Err(format!("forward returned a tensor of shape {size:?}, expected [1, 3] (steer, throttle, brake)"));
        }
        let v: Vec<f32> = Vec::try_from(out.to_kind(Kind::Float).to_device(tch::Device::Cpu).flatten(0, -1)).map_err(|e| torch_msg(&e))?;
        Ok(Control { steer: v[0], throttle: v[1], brake: v[2] })
    }
}

/// The load-time check of a learned driver's answer for `blank_camera` at rest: a
/// driver that answers a non-finite control would fail every episode of a run that
/// otherwise looks fine, so it is refused when it loads.
pub(crate) fn finite_at_rest(c: Control) -> Result<(), String> {
    match c.sanitised() {
        Some(_) => Ok(()),
        None => Err(format!(
            "non-finite controls [{}, {}, {}] (steer, throttle, brake) for a blank frame at rest: the model's weights or its arithmetic are broken",
            c.steer, c.throttle, c.brake
        )),
    }
}

/// A centre camera of zeros at the network view: the load-time signature check.
pub fn blank_camera() -> CameraImages {
    let px = (NET_W * NET_H) as usize;
    CameraImages {
        camera: "center".into(),
        images: crate::sensors::render::Images {
            width: NET_W,
            height: NET_H,
            rgb: vec![0; px * 3],
            depth: vec![0.0; px],
            seg: vec![0; px],
        },
        active_depth: vec![0; px],
    }
}

impl Agent for TorchScriptAgent {
    fn name(&self) -> String {
        format!("torchscript:{}", self.path.display())
    }
    fn rig(&self) -> Rig {
        Rig::centre(self.kinds)
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        self.infer(obs.centre()?, obs.measurements.forward_speed, obs.command.code()).map_err(AgentError)
    }
    fn models(&self) -> Vec<ModelFile> {
        vec![self.model.clone()]
    }
    fn max_batch(&self) -> usize {
        if self.batches { super::MAX_BATCH } else { 1 }
    }
    fn act_batch(&mut self, obs: &[Observation], rows: usize) -> Vec<Result<Control, AgentError>> {
        let controls = (|| -> Result<Vec<Control>, String> {
            let cams = obs.iter().map(|o| o.centre().map_err(|e| e.0)).collect::<Result<Vec<_>, _>>()?;
            let images = padded(&cams.iter().map(|c| self.image_tensor(c)).collect::<Result<Vec<_>, _>>()?, rows);
            let (speed, command) = super::measurement_rows(obs, rows);
            let (speed, command) = (speed.to_device(self.device), command.to_device(self.device));
            let mut c = self.forward_batch(images, speed, command, rows)?;
            c.truncate(obs.len());
            Ok(c)
        })();
        super::batch_results(controls, obs.len())
    }
}

/// Networks `example_module` can build, trace and save.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExampleNet {
    /// One strided convolution, a pooled feature and a linear layer per command branch:
    /// drives (badly) and loads in milliseconds, for tests.
    Tiny,
    /// The CIL network's size and shape (protocol section 8: 8 convolutions with batch
    /// norm, image FCs 512/512, speed FCs 128/128, joint 512, four branches 256/256/3;
    /// about 7 M parameters at 88x200), untrained: for timing the closed loop.
    CilSized,
}

/// Builds `net` with seeded random weights for the config's channels, traces it with
/// tch into a TorchScript file at `path` with the documented signature, and writes the
/// config sidecar next to it. Returns the parameter count.
pub fn example_module(net: ExampleNet, cfg: &TsConfig, seed: i64, path: &Path) -> Result<usize, LoadError> {
    use tch::nn::{self, Module, ModuleT};
    let err = |msg: String| LoadError { path: path.display().to_string(), msg };
    cfg.kinds().map_err(|m| err(format!("config: {m}")))?;
    tch::manual_seed(seed);
    let mut vs = nn::VarStore::new(tch::Device::Cpu);
    let root = vs.root();
    let c_in = cfg.channels();
    let float_in = cfg.dtype == "float32";
    let (h, w) = (NET_H as i64, NET_W as i64);
    let branch = |p: nn::Path, i: i64| {
        nn::seq()
            .add(nn::linear(&p / "fc1", i, 256, Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(&p / "fc2", 256, 256, Default::default()))
            .add_fn(|x| x.relu())
            .add(nn::linear(&p / "out", 256, 3, Default::default()))
    };
    let scale = |x: &Tensor| if float_in { x.to_kind(Kind::Float) } else { x.to_kind(Kind::Float) / 255.0 };
    let module = match net {
        ExampleNet::Tiny => {
            let conv = nn::conv2d(&root / "conv", c_in, 8, 5, nn::ConvConfig { stride: 4, ..Default::default() });
            let heads: Vec<nn::Linear> = (0..4).map(|b| nn::linear(&root / format!("branch{b}"), 9, 3, Default::default())).collect();
            vs.freeze();
            let mut f = |inp: &[Tensor]| {
                let x = conv.forward(&scale(&inp[0])).relu().mean_dim([2i64, 3].as_slice(), false, Kind::Float);
                let x = Tensor::cat(&[x, inp[1].to_kind(Kind::Float) / 10.0], 1);
                let outs = Tensor::stack(&heads.iter().map(|l| l.forward(&x).tanh()).collect::<Vec<_>>(), 1);
                // -1, not the traced batch size: the module takes any batch.
                let idx = (&inp[2] - 2).clamp(0, 3).view([-1, 1, 1]).expand([-1, 1, 3], false);
                vec![outs.gather(1, &idx, false).view([-1, 3])]
            };
            let ins = [
                Tensor::zeros([1, c_in, h, w], (if float_in { Kind::Float } else { Kind::Uint8 }, tch::Device::Cpu)),
                Tensor::zeros([1, 1], (Kind::Float, tch::Device::Cpu)),
                Tensor::from_slice(&[2i64]),
            ];
            CModule::create_by_tracing("MjdriveTiny", "forward", &ins, &mut f).map_err(|e| err(torch_msg(&e)))?
        }
        ExampleNet::CilSized => {
            let spec: [(i64, i64, i64); 8] =
                [(5, 2, 32), (3, 1, 32), (3, 2, 64), (3, 1, 64), (3, 2, 128), (3, 1, 128), (3, 1, 256), (3, 1, 256)];
            let mut convs = vec![];
            let mut c = c_in;
            for (k, (ks, st, co)) in spec.iter().enumerate() {
                convs.push((
                    nn::conv2d(&root / format!("conv{k}"), c, *co, *ks, nn::ConvConfig { stride: *st, ..Default::default() }),
                    nn::batch_norm2d(&root / format!("bn{k}"), *co, Default::default()),
                ));
                c = *co;
            }
            let img_fc = nn::seq()
                .add(nn::linear(&root / "img_fc1", 8192, 512, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(&root / "img_fc2", 512, 512, Default::default()))
                .add_fn(|x| x.relu());
            let spd_fc = nn::seq()
                .add(nn::linear(&root / "speed_fc1", 1, 128, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(&root / "speed_fc2", 128, 128, Default::default()))
                .add_fn(|x| x.relu());
            let joint = nn::linear(&root / "joint", 640, 512, Default::default());
            let branches: Vec<nn::Sequential> = (0..4).map(|b| branch(&root / format!("branch{b}"), 512)).collect();
            let speed_branch = nn::seq()
                .add(nn::linear(&root / "speed_branch1", 512, 256, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(&root / "speed_branch2", 256, 256, Default::default()))
                .add_fn(|x| x.relu())
                .add(nn::linear(&root / "speed_branch3", 256, 1, Default::default()));
            let _ = &speed_branch; // trained only; kept so the parameter count is the CIL's
            // Traced weights become constants of the graph: they must not require grad.
            vs.freeze();
            let mut f = |inp: &[Tensor]| {
                let mut x = scale(&inp[0]);
                for (cv, bn) in &convs {
                    x = bn.forward_t(&cv.forward(&x), false).relu();
                }
                let p = img_fc.forward(&x.flatten(1, -1));
                let m = spd_fc.forward(&(inp[1].to_kind(Kind::Float) / 25.0));
                let j = joint.forward(&Tensor::cat(&[p, m], 1)).relu();
                let outs = Tensor::stack(&branches.iter().map(|b| b.forward(&j)).collect::<Vec<_>>(), 1);
                // -1, not the traced batch size: the module takes any batch.
                let idx = (&inp[2] - 2).clamp(0, 3).view([-1, 1, 1]).expand([-1, 1, 3], false);
                vec![outs.gather(1, &idx, false).view([-1, 3])]
            };
            let ins = [
                Tensor::zeros([1, c_in, h, w], (if float_in { Kind::Float } else { Kind::Uint8 }, tch::Device::Cpu)),
                Tensor::zeros([1, 1], (Kind::Float, tch::Device::Cpu)),
                Tensor::from_slice(&[2i64]),
            ];
            tch::no_grad(|| CModule::create_by_tracing("MjdriveCilSized", "forward", &ins, &mut f)).map_err(|e| err(torch_msg(&e)))?
        }
    };
    module.save(path).map_err(|e| err(torch_msg(&e)))?;
    let sidecar = path.with_extension("json");
    crate::store::write_atomic(&sidecar, serde_json::to_string_pretty(cfg).unwrap_or_default().as_bytes())
        .map_err(|e| err(e.to_string()))?;
    Ok(vs.variables().values().map(|t| t.numel()).sum())
}
