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

use super::AgentOptions;
use super::torchscript::{blank_camera, finite_at_rest, torch_msg};
use super::{Agent, AgentError, ModelFile, Observation};
use crate::learn::depth::DepthSource;
use crate::learn::model::me;
pub use crate::learn::model::{ModelError, Trained, driving_checkpoint, image_names};
use crate::sensors::rig::{CameraImages, ImageKinds, Rig};
use crate::world::Control;
use std::path::Path;
use tch::Tensor;

pub struct CilAgent {
    name: String,
    model: Trained,
    kinds: ImageKinds,
    restart: bool,
}

impl CilAgent {
    /// `cil:DIR`, the folder's driving checkpoint, named `name` (its agent spec);
    /// `depth` replaces an estimated-depth model's estimator; `avoid_stopping` adds the
    /// released agent's restart rule.
    pub fn load(
        name: String,
        dir: &Path,
        depth: Option<&DepthSource>,
        avoid_stopping: bool,
        opts: &AgentOptions,
    ) -> Result<CilAgent, ModelError> {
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
    fn max_batch(&self) -> usize {
        super::MAX_BATCH
    }
    fn act_batch(&mut self, obs: &[Observation], rows: usize) -> Vec<Result<Control, AgentError>> {
        let controls = (|| -> Result<Vec<Control>, String> {
            let cams = obs.iter().map(|o| o.centre().map_err(|e| e.0)).collect::<Result<Vec<_>, _>>()?;
            let x = self.model.images_batch(&cams, rows)?;
            let (speed, command) = super::measurement_rows(obs, rows);
            let out = self.model.act(&x, &speed, &command, self.restart);
            super::rows_to_controls(&out, obs.len())
        })();
        super::batch_results(controls, obs.len())
    }
}
