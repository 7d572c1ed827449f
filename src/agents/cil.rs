//! `--agent cil:models/NAME`: a CIL model trained by `bench train` drives. It loads the
//! folder's `model.json` (variant and training config) and its best checkpoint by V_P
//! (`best.ot`; `last.ot` when no driving validation ran), reads the centre camera's
//! network view (the variant's inputs: rgb, active depth, segmentation), runs batch 1,
//! and applies the released CIL agent's post-processing (`learn::net::postprocess`;
//! `cil:DIR+avoid-stopping` or `--avoid-stopping` adds its restart rule,
//! `learn::net::avoid_stopping`, which the protocol leaves out).
//!
//! An estimated-depth model (est-d, est-ef) reads only the camera's RGB: the depth model
//! it was trained with (recorded with its hashes in `model.json`) estimates the depth
//! channel, or any other one given (`--depth-model DIR|torchscript:FILE`).
//!
//! `export` traces the same computation into a TorchScript file with the documented
//! signature of `agents::torchscript`, so `--agent torchscript:` and PyTorch drive it
//! exactly as `cil:` does.

use super::spec::AgentOptions;
use super::torchscript::{TsConfig, blank_camera, finite_at_rest, stacked_images, torch_msg};
use super::{Agent, AgentError, ModelFile, Observation};
use crate::learn::depth::{DepthModel, DepthSource};
use crate::learn::net::{Input, Net, Variant};
use crate::learn::train::ModelSpec;
use crate::sensors::rig::{CameraImages, ImageKinds, Rig};
use crate::world::Control;
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor, nn};

#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct ModelError {
    pub path: String,
    pub msg: String,
}

fn me(path: &Path, msg: impl Into<String>) -> ModelError {
    ModelError { path: path.display().to_string(), msg: msg.into() }
}

/// The camera channel names of a variant's inputs, in its stacking order; an
/// estimated-depth variant reads only rgb (its depth comes from the estimator).
pub fn image_names(v: &Variant) -> Vec<String> {
    if v.estimated {
        return vec!["rgb".into()];
    }
    v.inputs()
        .into_iter()
        .map(|i| match i {
            Input::Rgb => "rgb",
            Input::Depth => "active_depth",
            Input::DepthFine => "active_depth_fine",
            Input::Seg => "seg",
        })
        .map(String::from)
        .collect()
}

/// An estimated-depth variant's stacked input from uint8 RGB [N, 3, 88, 200]: the rgb
/// and the estimator's depth channel, in the variant's input order.
fn with_estimate(v: &Variant, rgb: &Tensor, depth: &DepthModel) -> Result<Tensor, String> {
    let est = depth.channel(rgb)?;
    Ok(Tensor::cat(
        &v.inputs().iter().map(|i| if *i == Input::Depth { est.shallow_clone() } else { rgb.shallow_clone() }).collect::<Vec<_>>(),
        1,
    ))
}

/// The checkpoint `cil:DIR` drives: `best.ot` (best by V_P) when present, else `last.ot`.
pub fn driving_checkpoint(dir: &Path) -> Result<PathBuf, ModelError> {
    ["best.ot", "last.ot"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.exists())
        .ok_or_else(|| me(dir, "no checkpoint (best.ot or last.ot): not a trained model folder (bench train --out)"))
}

/// A trained CIL network in evaluation mode.
pub struct Trained {
    pub dir: PathBuf,
    pub spec: ModelSpec,
    pub weights: PathBuf,
    vs: nn::VarStore,
    net: Net,
    /// The estimator of an estimated-depth variant.
    depth: Option<DepthModel>,
    files: Vec<ModelFile>,
}

impl Trained {
    /// The model folder's driving checkpoint.
    pub fn open(dir: &Path) -> Result<Trained, ModelError> {
        Trained::at(dir, None)
    }

    /// The model folder's network with `checkpoint`'s weights when given, else with its
    /// driving checkpoint (what `--checkpoint` selects on the command line).
    pub fn at(dir: &Path, checkpoint: Option<&Path>) -> Result<Trained, ModelError> {
        match checkpoint {
            Some(w) => Trained::with_weights(dir, w),
            None => Trained::with_weights(dir, &driving_checkpoint(dir)?),
        }
    }

    /// The model folder's network with the weights of `weights` (a checkpoint of it).
    pub fn with_weights(dir: &Path, weights: &Path) -> Result<Trained, ModelError> {
        Trained::with_depth(dir, weights, None)
    }

    /// As `with_weights`; an estimated-depth variant uses `depth` instead of the depth
    /// model it was trained with, when given.
    pub fn with_depth(dir: &Path, weights: &Path, depth: Option<&DepthSource>) -> Result<Trained, ModelError> {
        let spec_path = dir.join("model.json");
        let text = std::fs::read(&spec_path).map_err(|e| me(&spec_path, format!("cannot read: {e} (not a trained model folder?)")))?;
        if crate::learn::folder_kind(&text) == Some(crate::learn::FolderKind::Depth) {
            return Err(me(
                dir,
                "a depth-model folder (bench train-depth), not a CIL model folder (bench train): give it as --depth-model",
            ));
        }
        let spec: ModelSpec = serde_json::from_slice(&text).map_err(|e| me(&spec_path, format!("not a model description: {e}")))?;
        spec.variant.check().map_err(|e| me(&spec_path, e))?;
        let mut vs = nn::VarStore::new(tch::Device::Cpu);
        let net = Net::new(&vs.root(), &spec.variant);
        let bytes = crate::learn::train::load_weights(&vs, weights, &spec.variant.name).map_err(|e| me(weights, e))?;
        vs.freeze();
        let mut files = vec![ModelFile::of(&spec_path, &text), ModelFile::of(weights, &bytes)];
        let depth = match (spec.variant.estimated, depth, &spec.depth_model) {
            (false, Some(_), _) => {
                return Err(me(
                    dir,
                    format!("model '{}' reads the sensor's depth: a depth model is for est-d and est-ef", spec.variant.name),
                ));
            }
            (false, None, _) => None,
            (true, Some(src), _) => Some(DepthModel::load(src).map_err(|e| me(dir, e.to_string()))?),
            (true, None, None) => return Err(me(&spec_path, "an estimated-depth model without the depth model it was trained with")),
            (true, None, Some(r)) => {
                let m = DepthModel::load(&r.source.resolved()).map_err(|e| me(dir, format!("its depth model: {e}")))?;
                let hashes = |f: &[ModelFile]| f.iter().map(|f| f.fnv1a64.clone()).collect::<Vec<_>>();
                if hashes(m.files()) != hashes(&r.files) {
                    return Err(me(
                        dir,
                        format!(
                            "its depth model {} changed since training (files {:?}, trained with {:?}): retrain, or drive with --depth-model",
                            r.source,
                            hashes(m.files()),
                            hashes(&r.files)
                        ),
                    ));
                }
                Some(m)
            }
        };
        if let Some(m) = &depth {
            files.extend(m.files().iter().cloned());
        }
        Ok(Trained { dir: dir.to_path_buf(), spec, weights: weights.to_path_buf(), vs, net, depth, files })
    }

    pub fn variant(&self) -> &Variant {
        &self.spec.variant
    }

    /// Post-processed (steer, throttle, brake) [N, 3] from the stacked uint8 images
    /// [N, C, 88, 200], speed [N, 1] m/s and command [N] int64; `restart`: the
    /// released agent's `avoid_stopping` too.
    pub fn act(&self, images: &Tensor, speed: &Tensor, command: &Tensor, restart: bool) -> Tensor {
        tch::no_grad(|| self.net.act(&self.spec.variant, images, speed, command, restart))
    }

    /// Live units of every fully connected ReLU layer (`Net::unit_activity`) over the
    /// stacked images `images` [N, C, 88, 200] at speeds `speed` [N, 1] m/s.
    pub fn unit_activity(&self, images: &Tensor, speed: &Tensor) -> Vec<crate::learn::net::LayerUnits> {
        self.net.unit_activity(&self.spec.variant.towers_of_stacked(images), speed)
    }

    /// The live units of the network's speed-measurement path for `speeds` [N, 1] m/s.
    pub fn measurement_units(&self, speeds: &Tensor) -> Vec<crate::learn::net::LayerUnits> {
        self.net.measurement_units(speeds)
    }

    /// The driver's input tensor of one camera: its images stacked, the estimated depth
    /// channel in place of active depth for an estimated-depth variant.
    pub fn images(&self, cam: &CameraImages) -> Result<Tensor, String> {
        let v = &self.spec.variant;
        let Some(depth) = &self.depth else {
            return stacked_images(cam, &image_names(v), false);
        };
        let rgb = stacked_images(cam, &["rgb".to_string()], false)?;
        with_estimate(v, &rgb, depth)
    }

    /// The driver's input tensor of N dataset rows, as `images` gives for a camera: `rgb`
    /// [N, 88, 200, 3], active depth and segmentation [N, 88, 200], uint8 as stored (a
    /// `d-fine` model's depth: the float fine channel, `sensors::depth::active_fine_channel`).
    pub fn rows_input(&self, rgb: &Tensor, depth: &Tensor, seg: &Tensor) -> Result<Tensor, String> {
        let v = &self.spec.variant;
        let rgb = rgb.permute([0, 3, 1, 2]).contiguous();
        if let Some(d) = &self.depth {
            return with_estimate(v, &rgb, d);
        }
        let one = |t: &Tensor| t.unsqueeze(1);
        let parts: Vec<Tensor> = image_names(v)
            .iter()
            .map(|k| match k.as_str() {
                "rgb" => rgb.shallow_clone(),
                "active_depth" | "active_depth_fine" => one(depth),
                _ => one(seg),
            })
            .collect();
        Ok(super::torchscript::cat_promoted(&parts, 1).contiguous())
    }

    /// The estimator of an estimated-depth variant.
    pub fn depth_model(&self) -> Option<&DepthModel> {
        self.depth.as_ref()
    }

    pub fn files(&self) -> &[ModelFile] {
        &self.files
    }

    /// Parameters of the network.
    pub fn parameters(&self) -> usize {
        self.vs.variables().values().map(|t| t.numel()).sum()
    }

    /// Writes a TorchScript file with `agents::torchscript`'s signature (uint8 images,
    /// channels as `image_names`), the post-processing included, and its config sidecar.
    pub fn export(&self, out: &Path) -> Result<TsConfig, ModelError> {
        let v = &self.spec.variant;
        // The fine depth channel is float: such a model takes float images scaled to
        // [0, 1] as `stacked_images` gives them for a float module.
        let float = v.inputs().contains(&Input::DepthFine);
        let cfg = TsConfig { images: image_names(v), dtype: if float { "float32" } else { "uint8" }.into() };
        if self.depth.as_ref().is_some_and(|d| matches!(d.source, DepthSource::TorchScript(_))) {
            return Err(me(
                out,
                "an estimated-depth model exports with a bench train-depth estimator only (this one drives on a TorchScript depth model)",
            ));
        }
        let c = if v.estimated { 3 } else { v.raw_channels() };
        let ins = [
            Tensor::zeros([1, c, 88, 200], (if float { Kind::Float } else { Kind::Uint8 }, tch::Device::Cpu)),
            Tensor::zeros([1, 1], (Kind::Float, tch::Device::Cpu)),
            Tensor::from_slice(&[2i64]),
        ];
        let mut f = |inp: &[Tensor]| {
            let x = match &self.depth {
                Some(d) => with_estimate(v, &inp[0], d).expect("our estimator traces"),
                None if float => &inp[0] * 255.0,
                None => inp[0].shallow_clone(),
            };
            vec![self.net.act(v, &x, &inp[1].to_kind(Kind::Float), &inp[2], false)]
        };
        let m =
            tch::no_grad(|| tch::CModule::create_by_tracing("MjdriveCil", "forward", &ins, &mut f)).map_err(|e| me(out, torch_msg(&e)))?;
        let tmp = out.with_extension("pt.partial");
        m.save(&tmp).map_err(|e| me(out, torch_msg(&e)))?;
        std::fs::rename(&tmp, out).map_err(|e| me(out, e.to_string()))?;
        crate::store::write_atomic(&out.with_extension("json"), serde_json::to_string_pretty(&cfg).unwrap_or_default().as_bytes())
            .map_err(|e| me(out, e.to_string()))?;
        Ok(cfg)
    }
}

pub struct CilAgent {
    name: String,
    model: Trained,
    kinds: ImageKinds,
    restart: bool,
}

impl CilAgent {
    /// `cil:DIR`, the folder's driving checkpoint; `depth` replaces an estimated-depth
    /// model's estimator; `avoid_stopping` adds the released agent's restart rule.
    pub fn load(dir: &Path, depth: Option<&DepthSource>, avoid_stopping: bool, opts: &AgentOptions) -> Result<CilAgent, ModelError> {
        let name = super::spec::AgentSpec::Cil { dir: dir.to_path_buf(), depth: depth.cloned(), avoid_stopping }.to_string();
        CilAgent::from_model(name, Trained::with_depth(dir, &driving_checkpoint(dir)?, depth)?, avoid_stopping, opts)
    }

    /// A given model (a checkpoint of the folder, for validation), named `name`;
    /// `restart`: the released agent's `avoid_stopping` as well.
    pub fn from_model(name: String, model: Trained, restart: bool, opts: &AgentOptions) -> Result<CilAgent, ModelError> {
        if opts.device.tch() != tch::Device::Cpu {
            return Err(me(&model.dir, "cil: drivers run on the CPU; export to TorchScript (bench export) to drive on a GPU"));
        }
        tch::set_num_threads(opts.torch_threads.max(1) as i32);
        let kinds = ImageKinds::parse(&image_names(model.variant()).join(",")).map_err(|e| me(&model.dir, e))?;
        let mut a = CilAgent { name, model, kinds, restart };
        let c = a.infer(&blank_camera(), 0.0, 2).map_err(|m| me(&a.model.weights, m))?;
        finite_at_rest(c).map_err(|m| me(&a.model.weights, format!("the network gives {m}")))?;
        Ok(a)
    }

    fn infer(&mut self, cam: &CameraImages, speed: f64, command: u8) -> Result<Control, String> {
        let x = self.model.images(cam)?;
        let out =
            self.model.act(&x, &Tensor::from_slice(&[speed as f32]).view([1, 1]), &Tensor::from_slice(&[command as i64]), self.restart);
        let v: Vec<f32> = Vec::try_from(out.flatten(0, -1)).map_err(|e| torch_msg(&e))?;
        Ok(Control { steer: v[0], throttle: v[1], brake: v[2] })
    }
}

impl Agent for CilAgent {
    fn name(&self) -> String {
        self.name.clone()
    }
    fn rig(&self) -> Rig {
        Rig::centre(self.kinds)
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        self.infer(obs.centre()?, obs.measurements.forward_speed, obs.command.code()).map_err(AgentError)
    }
    fn models(&self) -> Vec<ModelFile> {
        self.model.files().to_vec()
    }
}
