//! A trained CIL network loaded for inference (`Trained`): its folder's `model.json`
//! and checkpoint, checked against the variant; the camera images stacked as its input
//! (`stacked_images`, shared by every learned driver); batch inference with the released
//! agent's post-processing; its TorchScript export. The drivers (`agents::cil`) and the
//! offline evaluation (`learn::offline`) both use it.

use super::depth::{DepthModel, DepthSource};
use super::net::{Input, Net, Variant};
use super::script::{TsConfig, torch_msg};
use super::train::ModelSpec;
use crate::provenance::ModelFile;
use crate::sensors::camera::{NET_H, NET_W};
use crate::sensors::rig::CameraImages;
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor, nn};

#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct ModelError {
    pub path: String,
    pub msg: String,
}

pub(crate) fn me(path: &Path, msg: impl Into<String>) -> ModelError {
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

/// Keeps checkpoint `ck` of model folder `src` in `dst` as a `cil:` folder to commit:
/// `best.ot` in half precision (`train::write_half`: half the size, driven as float32),
/// `src`'s model.json and best.json, and `source.txt` with `source`, the FNV-1a of the
/// full-precision weights it came from. Returns best.ot's size in bytes.
pub fn keep_half(src: &Path, ck: &Path, dst: &Path, source: &str) -> Result<u64, ModelError> {
    let file = |p: &Path, e: &dyn std::fmt::Display| me(p, e.to_string());
    std::fs::create_dir_all(dst).map_err(|e| file(dst, &e))?;
    let tmp = dst.join("best.ot.tmp");
    let size = super::train::write_half(ck, &tmp).map_err(|e| file(ck, &e))?;
    std::fs::rename(&tmp, dst.join("best.ot")).map_err(|e| file(dst, &e))?;
    for name in ["model.json", "best.json"] {
        let from = src.join(name);
        if name == "best.json" && !from.exists() {
            continue;
        }
        let bytes = std::fs::read(&from).map_err(|e| file(&from, &e))?;
        crate::store::write_atomic(&dst.join(name), &bytes).map_err(|e| file(dst, &e))?;
    }
    crate::store::write_atomic(&dst.join("source.txt"), source.as_bytes()).map_err(|e| file(dst, &e))?;
    Ok(size)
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
        let net = Net::configured(&vs.root(), &spec.variant, crate::learn::net::SPEED_DROPOUT, spec.config.head_norm());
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

    /// `act` with the head's output before the post-processing (`Net::act_parts`).
    pub fn act_parts(&self, images: &Tensor, speed: &Tensor, command: &Tensor, restart: bool) -> (Tensor, Tensor) {
        tch::no_grad(|| self.net.act_parts(&self.spec.variant, images, speed, command, restart))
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

    /// The driver's input tensor [rows, C, 88, 200] of several cameras (lockstep
    /// episodes), padded with copies of the first up to `rows`, so that the estimator
    /// of an estimated-depth variant runs at the batch the network does.
    pub fn images_batch(&self, cams: &[&CameraImages], rows: usize) -> Result<Tensor, String> {
        let v = &self.spec.variant;
        let Some(depth) = &self.depth else {
            let each = cams.iter().map(|c| stacked_images(c, &image_names(v), false)).collect::<Result<Vec<_>, _>>()?;
            return Ok(padded(&each, rows));
        };
        let each = cams.iter().map(|c| stacked_images(c, &["rgb".to_string()], false)).collect::<Result<Vec<_>, _>>()?;
        with_estimate(v, &padded(&each, rows), depth)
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
        Ok(cat_promoted(&parts, 1).contiguous())
    }

    /// The estimator of an estimated-depth variant.
    pub fn depth_model(&self) -> Option<&DepthModel> {
        self.depth.as_ref()
    }

    pub fn files(&self) -> &[ModelFile] {
        &self.files
    }

    /// The FNV-1a 64 of the checkpoint's bytes, as loaded (`files` holds model.json, then
    /// the checkpoint, then any estimator's files).
    pub fn weights_hash(&self) -> &str {
        &self.files[1].fnv1a64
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

/// One camera's images stacked as channels [1, C, 88, 200] in the order `names` lists
/// them (rgb 3, active_depth 1, depth 1 in metres, seg 1 class id): uint8 as rendered,
/// or float32 with rgb and active_depth divided by 255. Shared by every learned driver.
pub fn stacked_images(cam: &CameraImages, names: &[String], float: bool) -> Result<Tensor, String> {
    let (h, w) = (NET_H as i64, NET_W as i64);
    let mut parts = Vec::new();
    for k in names {
        let t = match k.as_str() {
            "rgb" if cam.images.rgb.len() == (h * w * 3) as usize => Tensor::from_slice(&cam.images.rgb).view([h, w, 3]).permute([2, 0, 1]),
            "active_depth" if cam.active_depth.len() == (h * w) as usize => Tensor::from_slice(&cam.active_depth).view([1, h, w]),
            "active_depth_fine" if cam.images.depth.len() == (h * w) as usize => {
                Tensor::from_slice(&crate::sensors::depth::active_fine_channel(&cam.images.depth, w as usize, h as usize)).view([1, h, w])
            }
            "depth" if cam.images.depth.len() == (h * w) as usize => Tensor::from_slice(&cam.images.depth).view([1, h, w]),
            "seg" if cam.images.seg.len() == (h * w) as usize => Tensor::from_slice(&cam.images.seg).view([1, h, w]),
            k => return Err(format!("camera '{}' has no {k} image at 200x88", cam.camera)),
        };
        let t = if float {
            match k.as_str() {
                "rgb" | "active_depth" | "active_depth_fine" => t.to_kind(Kind::Float) / 255.0,
                _ => t.to_kind(Kind::Float),
            }
        } else {
            t
        };
        parts.push(t);
    }
    Ok(cat_promoted(&parts, 0).unsqueeze(0).contiguous())
}

/// Tensors of one row each [1, ...] stacked into [rows, ...], the first row repeated
/// after the last given: a batch whose size is fixed whatever the number of rows in use.
pub fn padded(each: &[Tensor], rows: usize) -> Tensor {
    let n = each.len();
    let x = Tensor::cat(each, 0);
    if rows <= n {
        return x;
    }
    let mut rep = vec![1i64; x.dim()];
    rep[0] = (rows - n) as i64;
    Tensor::cat(&[x.shallow_clone(), x.narrow(0, 0, 1).repeat(rep.as_slice())], 0).contiguous()
}

/// `Tensor::cat` of images of which some may be float (the fine depth channel) and some
/// uint8: all float then, on the same 0..255 scale.
pub fn cat_promoted(parts: &[Tensor], dim: i64) -> Tensor {
    if parts.iter().all(|t| t.kind() == parts[0].kind()) {
        return Tensor::cat(parts, dim);
    }
    Tensor::cat(&parts.iter().map(|t| t.to_kind(Kind::Float)).collect::<Vec<_>>(), dim)
}
