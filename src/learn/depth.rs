//! Monocular depth: an encoder-decoder that reads the 200x88 RGB network view and
//! predicts the protocol's active depth (1-100 m), trained by `bench train-depth`,
//! scored by `bench depth-eval`, and feeding the estimated-depth drivers `est-d` and
//! `est-ef` in place of the active-depth channel.
//!
//! The network (`DepthNet`, "unet-s"): four stride-2 encoder stages of two 3x3
//! convolutions each (16, 32, 64, 128 channels; 44x100 down to 6x13), three decoder
//! stages that upsample bilinearly, concatenate the encoder's map of that size and apply
//! one 3x3 convolution (48, 24, 16 channels), batch norm and ReLU throughout, then a
//! 1x1 convolution at 44x100 upsampled to 88x200. The output is log-depth squashed into
//! [ln 1 m, ln 100 m] by a sigmoid, the protocol's range. Why this size: on a 2-core CPU
//! a full-resolution decoder stage alone costs more than the rest of the network; at half
//! resolution the whole pass is about 0.13 G multiply-adds, a few milliseconds at batch 1
//! (`bench perf`, key `depth_infer_ms`), and trains at batch 32 in a CPU session.
//!
//! The loss is L1 on log-depth (near and far pixels weigh the same in relative terms).
//!
//! Any TorchScript module can stand in for it (`DepthModel::load`, `--depth-model
//! torchscript:FILE`): `forward(rgb: Tensor[N, 3, 88, 200] uint8) -> Tensor[N, 1, 88, 200]`
//! float, in metres, or in the 0..255 active-depth channel when its sidecar
//! `FILE.json` (or a method `mjdrive_config() -> str`) says `{"output": "active_depth"}`.

use super::data::{Loader, Needs};
use super::fit::{Adam, Folder, Prefetch, TrainError, check_schedule, halved, load_checked, load_config, mean_ms, timed_steps};
use crate::dataset::{DatasetError, H, W};
use crate::provenance::ModelFile;
use crate::sensors::depth::MAX_M;
use crate::store::write_atomic;
use std::path::{Path, PathBuf};
use tch::nn::{self, Module, ModuleT};
use tch::{Kind, Tensor};

/// The architecture's name in `model.json`.
pub const ARCH: &str = "unet-s";
const ENC: [i64; 4] = [16, 32, 64, 128];
const DEC: [i64; 3] = [48, 24, 16];

struct ConvBn {
    conv: nn::Conv2D,
    bn: nn::BatchNorm,
}

impl ConvBn {
    fn new(p: &nn::Path, c_in: i64, c_out: i64, stride: i64) -> ConvBn {
        let cfg = nn::ConvConfig { stride, padding: 1, bias: false, ..Default::default() };
        ConvBn { conv: nn::conv2d(p / "conv", c_in, c_out, 3, cfg), bn: nn::batch_norm2d(p / "bn", c_out, Default::default()) }
    }
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&self.conv.forward(x), train).relu()
    }
}

/// The depth estimator network.
pub struct DepthNet {
    enc: Vec<(ConvBn, ConvBn)>,
    dec: Vec<ConvBn>,
    head: nn::Conv2D,
}

impl DepthNet {
    pub fn new(p: &nn::Path) -> DepthNet {
        let mut c = 3;
        let enc = ENC
            .iter()
            .enumerate()
            .map(|(k, &co)| {
                let s = (ConvBn::new(&(p / format!("enc{k}a")), c, co, 2), ConvBn::new(&(p / format!("enc{k}b")), co, co, 1));
                c = co;
                s
            })
            .collect();
        // Decoder stage k reads the previous stage and encoder map 2 - k.
        let mut dec = vec![];
        for (k, &co) in DEC.iter().enumerate() {
            dec.push(ConvBn::new(&(p / format!("dec{k}")), c + ENC[2 - k], co, 1));
            c = co;
        }
        DepthNet { enc, dec, head: nn::conv2d(p / "head", c, 1, 1, Default::default()) }
    }

    /// Log-depth (ln m) [N, 1, 88, 200] from RGB scaled to [0, 1], [N, 3, 88, 200].
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut skips = vec![];
        let mut h = x.shallow_clone();
        for (a, b) in &self.enc {
            h = b.forward_t(&a.forward_t(&h, train), train);
            skips.push(h.shallow_clone());
        }
        for (k, d) in self.dec.iter().enumerate() {
            let s = &skips[2 - k];
            let size = s.size();
            let up = h.upsample_bilinear2d([size[2], size[3]], false, None, None);
            h = d.forward_t(&Tensor::cat(&[&up, s], 1), train);
        }
        let size = x.size();
        let out = self.head.forward(&h).upsample_bilinear2d([size[2], size[3]], false, None, None);
        out.sigmoid() * (MAX_M as f64).ln()
    }
}

/// Metres from uint8 RGB [N, 3, 88, 200] (as rendered), through the network.
fn metres_of(net: &DepthNet, rgb: &Tensor) -> Tensor {
    net.forward_t(&(rgb.to_kind(Kind::Float) / 255.0), false).exp()
}

/// The active-depth channel (uint8, 0..255 for 0..100 m) from metres.
pub fn channel_of_metres(m: &Tensor) -> Tensor {
    (m.clamp(0.0, MAX_M as f64) / MAX_M as f64 * 255.0).round().to_kind(Kind::Uint8)
}

/// Metres from the active-depth channel (0..255 for 0..100 m).
fn metres_of_channel(ch: &Tensor) -> Tensor {
    ch.to_kind(Kind::Float) / 255.0 * MAX_M as f64
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthConfig {
    pub lr: f64,
    pub lr_halve_every: u64,
    pub batch: usize,
    pub iters: u64,
    /// Validation loss and metrics (held-out episodes) and a checkpoint every this many.
    pub validate_every: u64,
    pub checkpoint_every: u64,
    pub validation_rows: usize,
    pub seed: u64,
}

impl DepthConfig {
    pub fn load(path: &Path) -> Result<DepthConfig, TrainError> {
        load_config(path, DepthConfig::validate)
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
        )
    }

    fn lr_at(&self, iter: u64) -> f64 {
        halved(self.lr, self.lr_halve_every, iter)
    }
}

/// `model.json` of a depth model folder.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DepthSpec {
    pub arch: String,
    pub config: DepthConfig,
    pub data: String,
}

/// One line of a depth model's `log.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthLogRow {
    pub iter: u64,
    /// L1 of log-depth.
    pub loss: f64,
    pub val_loss: Option<f64>,
    pub val_abs_rel: Option<f64>,
    pub lr: f64,
    pub samples_per_s: f64,
}

pub const DEPTH_LOG_HEADER: &str = "iteration,loss,val_loss,val_abs_rel,lr,samples_per_s";

impl DepthLogRow {
    fn csv(&self) -> String {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        format!("{},{},{},{},{},{:.1}", self.iter, self.loss, opt(self.val_loss), opt(self.val_abs_rel), self.lr, self.samples_per_s)
    }
}

/// (log-depth L1 loss, abs-rel) of a batch: RGB [N, 88, 200, 3] and the active-depth
/// channel [N, 88, 200], both uint8 as stored.
fn depth_loss(net: &DepthNet, rgb: &Tensor, depth: &Tensor, train: bool) -> (Tensor, f64) {
    let x = rgb.permute([0, 3, 1, 2]).to_kind(Kind::Float) / 255.0;
    // The training target, at least 1 m (the channel's 0 is a hole the log cannot take).
    let target = metres_of_channel(&depth.unsqueeze(1)).clamp(crate::sensors::depth::MIN_M as f64, MAX_M as f64);
    let pred = net.forward_t(&x, train);
    let loss = (&pred - target.log()).abs().mean(Kind::Float);
    let abs_rel = tch::no_grad(|| ((pred.exp() - &target).abs() / &target).mean(Kind::Float).double_value(&[]));
    (loss, abs_rel)
}

/// Loads a depth checkpoint into `vs` by name and shape (one-line errors).
pub fn load_depth_weights(vs: &nn::VarStore, path: &Path) -> Result<Vec<u8>, String> {
    load_checked(vs, path, &format!("the {ARCH} depth network"), "not a depth checkpoint, or one of another architecture")
}

/// Trains the depth estimator on `data` into `out` (resuming what is there), as
/// `learn::train::train` does for the drivers: `model.json`, `last.ot`, `adam.ot`,
/// `state.json`, `log.csv` and `loss.png`, written atomically at each checkpoint, every
/// draw seeded by (seed, iteration). Rows are drawn uniformly (no branch balance: depth
/// does not depend on the command). Returns the rows this call logged.
pub fn train_depth(
    data: &Path,
    cfg: &DepthConfig,
    out: &Path,
    device: tch::Device,
    progress: &mut dyn FnMut(&DepthLogRow),
) -> Result<Vec<DepthLogRow>, TrainError> {
    cfg.validate().map_err(TrainError::Config)?;
    let spec = DepthSpec { arch: ARCH.into(), config: cfg.clone(), data: crate::store::repo_relative(data) };
    let (train_files, val_files) = crate::dataset::training_split(data)?;
    if device != tch::Device::Cpu && !tch::Cuda::is_available() {
        return Err(TrainError::Config(
            "--device cuda: this libtorch sees no CUDA device (point LIBTORCH at a CUDA build; README, GPU)".into(),
        ));
    }
    let needs = Needs { rgb: true, depth: true, ..Needs::default() };
    let mut loader = Prefetch::new(Loader::open(&train_files, needs, cfg.seed)?.uniform(), cfg.seed, cfg.batch);
    let mut val = if val_files.is_empty() { None } else { Some(Loader::open(&val_files, needs, cfg.seed ^ 0x76616c)?.uniform()) };
    tch::manual_seed(cfg.seed as i64);
    let vs = nn::VarStore::new(device);
    let net = DepthNet::new(&vs.root());
    let mut vars = vs.trainable_variables();
    let mut adam = Adam::new(&vars);
    let mut folder =
        Folder::open(out, &spec, DEPTH_LOG_HEADER, |old: &mut DepthSpec| old.config.iters = cfg.iters, &vs, &mut adam, load_depth_weights)?;
    let mut iter = folder.iter;
    let mut rows = vec![];
    while iter < cfg.iters {
        let t0 = std::time::Instant::now();
        tch::manual_seed((cfg.seed ^ iter.wrapping_mul(0x9e37_79b9)) as i64);
        let b = loader.get(iter, (iter + 1 < cfg.iters).then_some(iter + 1))?.to_device(device);
        let (rgb, depth) = (b.rgb.as_ref().expect("asked for rgb"), b.depth.as_ref().expect("asked for depth"));
        let (l, _) = depth_loss(&net, rgb, depth, true);
        l.backward();
        iter += 1;
        let lr = cfg.lr_at(iter - 1);
        adam.step(&mut vars, iter, lr);
        let mut row = DepthLogRow {
            iter,
            loss: l.double_value(&[]),
            val_loss: None,
            val_abs_rel: None,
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
            let (vl, ar) = tch::no_grad(|| depth_loss(&net, vb.rgb.as_ref().expect("rgb"), vb.depth.as_ref().expect("depth"), false));
            row.val_loss = Some(vl.double_value(&[]));
            row.val_abs_rel = Some(ar);
        }
        folder.log(&row.csv());
        progress(&row);
        rows.push(row);
        if iter.is_multiple_of(cfg.checkpoint_every) || iter == cfg.iters || validation_point {
            folder.iter = iter;
            folder.checkpoint(&vs, &adam, write_depth_curves)?;
        }
    }
    write_depth_curves(out)?;
    Ok(rows)
}

/// `loss.png` of a depth model: the training loss (20-iteration mean), the validation
/// loss and the validation abs-rel.
pub fn write_depth_curves(out: &Path) -> Result<(), TrainError> {
    use crate::chart::{PALETTE, Series, YAxis, lines};
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap_or_default();
    let rows: Vec<Vec<f64>> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap_or(f64::NAN)).collect())
        .filter(|r: &Vec<f64>| r.len() >= 6)
        .collect();
    let smooth: Vec<(f64, f64)> = (0..rows.len())
        .map(|k| {
            let w = &rows[k.saturating_sub(19)..=k];
            (rows[k][0], w.iter().map(|r| r[1]).sum::<f64>() / w.len() as f64)
        })
        .collect();
    let dots = |col: usize| rows.iter().filter(|r| r[col].is_finite()).map(|r| (r[0], r[col])).collect();
    let series = vec![
        Series { name: "training L1 log-depth".into(), colour: PALETTE[0], points: smooth, dots: false },
        Series { name: "validation L1 log-depth".into(), colour: [0, 0, 0], points: dots(2), dots: true },
        Series { name: "validation abs-rel".into(), colour: PALETTE[1 % PALETTE.len()], points: dots(3), dots: true },
    ];
    let path = out.join("loss.png");
    let name = out.file_name().and_then(|n| n.to_str()).unwrap_or("depth");
    let img = lines(&format!("{name}: depth estimator loss (20-iteration mean)"), "iteration", "loss", &series, YAxis::Log, (900, 420))
        .map_err(|e| TrainError::Checkpoint { path: path.display().to_string(), msg: e.to_string() })?;
    crate::chart::save(&img, &path).map_err(|e| TrainError::Checkpoint { path: path.display().to_string(), msg: e.to_string() })
}

/// The depth estimator's speed, for `bench perf`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DepthSpeed {
    /// Training iterations of batch `batch` through the real loader and Adam.
    pub train_samples_per_s: f64,
    pub batch: usize,
    /// Batch-1 inference, uint8 RGB in, metres out.
    pub infer_ms: f64,
    pub parameters: usize,
}

/// Times `iters` training iterations of batch `batch` on `files` after `warmup`, and
/// batch-1 inference; uses torch's current thread count.
pub fn time_depth(files: &[PathBuf], batch: usize, warmup: usize, iters: usize) -> Result<DepthSpeed, TrainError> {
    let vs = nn::VarStore::new(tch::Device::Cpu);
    let net = DepthNet::new(&vs.root());
    // Inference first, on the fresh network (as the drivers' figures are): timed after
    // the training steps in the same process it measured two to three times slower.
    let x = Tensor::zeros([1, 3, H as i64, W as i64], (Kind::Uint8, tch::Device::Cpu));
    let infer_ms = tch::no_grad(|| mean_ms(50, || drop(metres_of(&net, &x))));
    let loader = Loader::open(files, Needs { rgb: true, depth: true, ..Needs::default() }, 0)?.uniform();
    let train = timed_steps(loader, &vs, 1e-3, batch, warmup, iters, |b| {
        Ok(depth_loss(&net, b.rgb.as_ref().expect("rgb"), b.depth.as_ref().expect("depth"), true).0)
    })?;
    Ok(DepthSpeed { train_samples_per_s: train, batch, infer_ms, parameters: vs.variables().values().map(|t| t.numel()).sum() })
}

/// What a TorchScript depth model returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthOutput {
    /// Metres.
    Metres,
    /// The 0..255 active-depth channel (0..100 m).
    ActiveDepth,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthTsConfig {
    #[serde(default = "default_output")]
    pub output: DepthOutput,
}

fn default_output() -> DepthOutput {
    DepthOutput::Metres
}

/// Where the estimated depth comes from: a `bench train-depth` folder or any TorchScript
/// file with the documented signature. Parsed from `DIR` or `torchscript:FILE`.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthSource {
    Folder(PathBuf),
    TorchScript(PathBuf),
}

impl std::str::FromStr for DepthSource {
    type Err = String;
    fn from_str(s: &str) -> Result<DepthSource, String> {
        match s.strip_prefix("torchscript:").unwrap_or(s) {
            "" => Err("the depth model's path is missing (DIR or torchscript:FILE)".into()),
            p if s.starts_with("torchscript:") => Ok(DepthSource::TorchScript(PathBuf::from(p))),
            p => Ok(DepthSource::Folder(PathBuf::from(p))),
        }
    }
}

impl DepthSource {
    /// The folder or file.
    pub fn path(&self) -> &Path {
        match self {
            DepthSource::Folder(p) | DepthSource::TorchScript(p) => p,
        }
    }

    /// The same kind of source at another path.
    fn at(&self, p: PathBuf) -> DepthSource {
        match self {
            DepthSource::Folder(_) => DepthSource::Folder(p),
            DepthSource::TorchScript(_) => DepthSource::TorchScript(p),
        }
    }

    /// The source as `model.json` records it: a path inside the repository relative to
    /// it, so a clone elsewhere finds it.
    pub fn recorded(&self) -> DepthSource {
        self.at(PathBuf::from(crate::store::repo_relative(self.path())))
    }

    /// A recorded source's path as found from here: as given, else under the repository.
    pub fn resolved(&self) -> DepthSource {
        let p = self.path();
        self.at(if p.exists() || p.is_absolute() { p.to_path_buf() } else { crate::store::repo_root().join(p) })
    }
}

impl std::fmt::Display for DepthSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DepthSource::Folder(p) => write!(f, "{}", p.display()),
            DepthSource::TorchScript(p) => write!(f, "torchscript:{}", p.display()),
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("{path}: {msg}")]
pub struct DepthModelError {
    pub path: String,
    pub msg: String,
}

fn dme(path: &Path, msg: impl Into<String>) -> DepthModelError {
    DepthModelError { path: path.display().to_string(), msg: msg.into() }
}

enum Backend {
    Ours { _vs: nn::VarStore, net: Box<DepthNet> },
    Script { module: tch::CModule, output: DepthOutput },
}

/// A loaded depth estimator, in evaluation mode on the CPU.
pub struct DepthModel {
    pub source: DepthSource,
    backend: Backend,
    files: Vec<ModelFile>,
}

impl DepthModel {
    pub fn load(source: &DepthSource) -> Result<DepthModel, DepthModelError> {
        let (backend, files) = match source {
            DepthSource::Folder(dir) => {
                let spec_path = dir.join("model.json");
                let text = std::fs::read(&spec_path)
                    .map_err(|e| dme(&spec_path, format!("cannot read: {e} (not a bench train-depth folder?)")))?;
                if super::folder_kind(&text) == Some(super::FolderKind::Cil) {
                    return Err(dme(dir, "a CIL model folder (bench train), not a depth model (bench train-depth)"));
                }
                let spec: DepthSpec =
                    serde_json::from_slice(&text).map_err(|e| dme(&spec_path, format!("not a depth model description: {e}")))?;
                if spec.arch != ARCH {
                    return Err(dme(&spec_path, format!("architecture '{}' is not {ARCH}", spec.arch)));
                }
                let w = dir.join("last.ot");
                let mut vs = nn::VarStore::new(tch::Device::Cpu);
                let net = DepthNet::new(&vs.root());
                let bytes = load_depth_weights(&vs, &w).map_err(|m| dme(&w, m))?;
                vs.freeze();
                (Backend::Ours { _vs: vs, net: Box::new(net) }, vec![ModelFile::of(&spec_path, &text), ModelFile::of(&w, &bytes)])
            }
            DepthSource::TorchScript(path) => {
                let bytes = std::fs::read(path).map_err(|e| dme(path, format!("cannot read: {e}")))?;
                let mut module = tch::CModule::load_data_on_device(&mut bytes.as_slice(), tch::Device::Cpu)
                    .map_err(|e| dme(path, format!("not a TorchScript module: {}", super::script::torch_msg(&e))))?;
                module.set_eval();
                let cfg: DepthTsConfig =
                    super::script::module_config(path, &module, DepthTsConfig { output: DepthOutput::Metres }, "depth model config")
                        .map_err(|(p, m)| dme(&p, m))?;
                (Backend::Script { module, output: cfg.output }, vec![ModelFile::of(path, &bytes)])
            }
        };
        let m = DepthModel { source: source.clone(), backend, files };
        // The signature check: a blank frame in, one finite depth map of the right shape out.
        let path = source.path();
        let probe = m
            .metres(&Tensor::zeros([1, 3, H as i64, W as i64], (Kind::Uint8, tch::Device::Cpu)))
            .map_err(|msg| dme(path, format!("wrong signature: {msg}")))?;
        if probe.isnan().any().int64_value(&[]) != 0 {
            return Err(dme(path, "wrong signature: the depth of a blank frame is NaN"));
        }
        Ok(m)
    }

    /// Metres [N, 1, 88, 200] (float) from uint8 RGB [N, 3, 88, 200].
    pub fn metres(&self, rgb: &Tensor) -> Result<Tensor, String> {
        let n = rgb.size()[0];
        let out = tch::no_grad(|| match &self.backend {
            Backend::Ours { net, .. } => Ok(metres_of(net, rgb)),
            Backend::Script { module, output } => {
                let y = module.forward_ts(&[rgb.shallow_clone()]).map_err(|e| super::script::torch_msg(&e))?;
                let size = y.size();
                let want = [n, 1, H as i64, W as i64];
                if size != want {
                    return Err(format!("forward returned a tensor of shape {size:?}, expected {want:?} (depth of every pixel)"));
                }
                let y = y.to_kind(Kind::Float);
                Ok(match output {
                    DepthOutput::Metres => y,
                    DepthOutput::ActiveDepth => metres_of_channel(&y),
                })
            }
        })?;
        Ok(out)
    }

    /// The active-depth channel (uint8 [N, 1, 88, 200]) from uint8 RGB [N, 3, 88, 200]:
    /// what the estimated-depth drivers read where the others read active depth.
    pub fn channel(&self, rgb: &Tensor) -> Result<Tensor, String> {
        Ok(channel_of_metres(&self.metres(rgb)?))
    }

    /// The files loaded, with their hashes (for results' provenance).
    pub fn files(&self) -> &[ModelFile] {
        &self.files
    }

    /// Parameters of our network (None for a TorchScript module).
    pub fn parameters(&self) -> Option<usize> {
        match &self.backend {
            Backend::Ours { _vs, .. } => Some(_vs.variables().values().map(|t| t.numel()).sum()),
            Backend::Script { .. } => None,
        }
    }

    /// Writes our network as a TorchScript file with the documented signature (metres
    /// out) and its sidecar.
    pub fn export(&self, out: &Path) -> Result<(), DepthModelError> {
        let Backend::Ours { net, .. } = &self.backend else {
            return Err(dme(out, "only a bench train-depth model can be exported"));
        };
        let ins = [Tensor::zeros([1, 3, H as i64, W as i64], (Kind::Uint8, tch::Device::Cpu))];
        let mut f = |inp: &[Tensor]| vec![metres_of(net, &inp[0])];
        let m = tch::no_grad(|| tch::CModule::create_by_tracing("MjdriveDepth", "forward", &ins, &mut f))
            .map_err(|e| dme(out, super::script::torch_msg(&e)))?;
        let tmp = out.with_extension("pt.partial");
        m.save(&tmp).map_err(|e| dme(out, super::script::torch_msg(&e)))?;
        std::fs::rename(&tmp, out).map_err(|e| dme(out, e.to_string()))?;
        write_atomic(
            &out.with_extension("json"),
            serde_json::to_string_pretty(&DepthTsConfig { output: DepthOutput::Metres }).unwrap_or_default().as_bytes(),
        )
        .map_err(|e| dme(out, e.to_string()))
    }
}

/// The standard monocular-depth metrics over the valid pixels (true depth in 1-100 m),
/// accumulated as sums so batches, weathers and towns add up exactly.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DepthSums {
    /// Rows (images) added.
    pub rows: usize,
    pub pixels: f64,
    abs_rel: f64,
    sq_rel: f64,
    sq: f64,
    sq_log: f64,
    d1: f64,
    d2: f64,
    d3: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    /// Share of pixels with max(pred / true, true / pred) below 1.25, 1.25^2, 1.25^3.
    pub delta1: f64,
    pub delta2: f64,
    pub delta3: f64,
    pub pixels: f64,
    /// Rows (camera images) scored.
    pub rows: usize,
}

impl DepthSums {
    /// Adds one row: the pixels of `pred` and `truth` (metres, any shape, same size)
    /// whose true depth is in 1-100 m; predictions are clamped to that range first.
    pub fn add(&mut self, pred: &Tensor, truth: &Tensor) {
        self.rows += 1;
        let (lo, hi) = (crate::sensors::depth::MIN_M as f64, MAX_M as f64);
        let valid = truth.ge(lo).logical_and(&truth.le(hi));
        let g = truth.masked_select(&valid).to_kind(Kind::Double);
        let p = pred.masked_select(&valid).to_kind(Kind::Double).clamp(lo, hi);
        let n = g.numel() as f64;
        if n == 0.0 {
            return;
        }
        let d = &p - &g;
        let ratio = (&p / &g).max_other(&(&g / &p));
        let s = |t: Tensor| t.sum(Kind::Double).double_value(&[]);
        self.pixels += n;
        self.abs_rel += s(d.abs() / &g);
        self.sq_rel += s(d.square() / &g);
        self.sq += s(d.square());
        self.sq_log += s((p.log() - g.log()).square());
        self.d1 += s(ratio.lt(1.25).to_kind(Kind::Double));
        self.d2 += s(ratio.lt(1.25f64.powi(2)).to_kind(Kind::Double));
        self.d3 += s(ratio.lt(1.25f64.powi(3)).to_kind(Kind::Double));
    }

    pub fn merge(&mut self, o: &DepthSums) {
        self.rows += o.rows;
        self.pixels += o.pixels;
        self.abs_rel += o.abs_rel;
        self.sq_rel += o.sq_rel;
        self.sq += o.sq;
        self.sq_log += o.sq_log;
        self.d1 += o.d1;
        self.d2 += o.d2;
        self.d3 += o.d3;
    }

    pub fn metrics(&self) -> DepthMetrics {
        let n = self.pixels.max(1.0);
        DepthMetrics {
            abs_rel: self.abs_rel / n,
            sq_rel: self.sq_rel / n,
            rmse: (self.sq / n).sqrt(),
            rmse_log: (self.sq_log / n).sqrt(),
            delta1: self.d1 / n,
            delta2: self.d2 / n,
            delta3: self.d3 / n,
            pixels: self.pixels,
            rows: self.rows,
        }
    }
}

/// True depth (metres) of stored rows: `depth_m` (mm, uint16, saturating at 65.535 m),
/// and beyond its range the active-depth channel's metres (0.39 m steps), so the whole
/// protocol range 1-100 m is scored.
pub fn true_depth(depth_mm: &Tensor, channel: &Tensor) -> Tensor {
    let m = depth_mm.to_kind(Kind::Float) / 1000.0;
    let far = metres_of_channel(channel);
    far.where_self(&depth_mm.to_kind(Kind::Int).ge(u16::MAX as i64), &m)
}

/// A depth evaluation: overall, per weather (train / test weathers) and per town.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DepthEval {
    pub model: String,
    pub data: Vec<String>,
    /// "held-out" (every tenth episode of each dataset) or "all" (datasets the model
    /// never trained on, such as another town).
    pub episodes: String,
    pub overall: DepthMetrics,
    /// Keyed "w1", "w3", ...: each weather in the held-out rows.
    pub weathers: std::collections::BTreeMap<String, DepthMetrics>,
    /// Keyed by town name.
    pub towns: std::collections::BTreeMap<String, DepthMetrics>,
    /// Train weathers (1, 3, 6, 8) and test weathers (4, 14) pooled.
    pub train_weathers: Option<DepthMetrics>,
    pub test_weathers: Option<DepthMetrics>,
    pub models: Vec<ModelFile>,
    /// What produced it: git revision, libtorch, machine.
    pub git_revision: String,
    pub libtorch: String,
    pub machine: String,
}

/// Rows of a held-out file: (rgb [N, 3, 88, 200], depth_m [N, 1, ..], active channel,
/// weather per row), read whole (a file is 200 rows).
fn read_eval_file(p: &Path) -> Result<(Tensor, Tensor, Tensor, Vec<u32>), DatasetError> {
    let c = crate::dataset::Chunk::read(p)?;
    let n = c.camera.len() as i64;
    let (h, w) = (H as i64, W as i64);
    let rgb = Tensor::from_slice(&c.rgb).view([n, h, w, 3]).permute([0, 3, 1, 2]).contiguous();
    let mm = Tensor::from_slice(&c.depth_m.iter().map(|&v| v as i32).collect::<Vec<i32>>()).view([n, 1, h, w]);
    let ch = Tensor::from_slice(&c.depth).view([n, 1, h, w]);
    let weather = c.trace.chunks_exact(3).map(|t| t[2]).collect();
    Ok((rgb, mm, ch, weather))
}

/// Held-out rows of each dataset (its validation episodes, `dataset::split`), or with
/// `all` every row, scored against the true depth; `progress` gets (files done, files).
pub fn evaluate(model: &DepthModel, data: &[PathBuf], all: bool, progress: &mut dyn FnMut(usize, usize)) -> Result<DepthEval, String> {
    use std::collections::BTreeMap;
    let mut files: Vec<(String, PathBuf)> = vec![];
    for d in data {
        let source = crate::dataset::collected_town(d).map_err(|e| e.to_string())?;
        // The town's short name (the file stem), as everywhere else.
        let town = Path::new(&source).file_stem().and_then(|s| s.to_str()).unwrap_or(&source).to_string();
        let (train, val) = crate::dataset::split(d).map_err(|e| e.to_string())?;
        let scored = if all { train.into_iter().chain(val).collect() } else { val };
        if scored.is_empty() {
            return Err(format!(
                "{}: no held-out episodes (the split holds out every 10th episode, from episode 9: collect more, or --all for data the model never \
                    trained on)",
                d.display()
            ));
        }
        files.extend(scored.into_iter().map(|f| (town.clone(), f)));
    }
    let (mut total, mut by_w, mut by_t) = (DepthSums::default(), BTreeMap::<u32, DepthSums>::new(), BTreeMap::<String, DepthSums>::new());
    for (k, (town, f)) in files.iter().enumerate() {
        let (rgb, mm, ch, weather) = read_eval_file(f).map_err(|e| e.to_string())?;
        let truth = true_depth(&mm, &ch);
        // Batches of 20 rows keep memory flat.
        let n = rgb.size()[0];
        let mut at = 0;
        while at < n {
            let len = (n - at).min(20);
            let pred = model.metres(&rgb.narrow(0, at, len)).map_err(|m| format!("{}: {m}", f.display()))?;
            for r in 0..len {
                let mut s = DepthSums::default();
                s.add(&pred.get(r), &truth.get(at + r));
                let wid = weather[(at + r) as usize];
                for acc in [&mut total, by_w.entry(wid).or_default(), by_t.entry(town.clone()).or_default()] {
                    acc.merge(&s);
                }
            }
            at += len;
        }
        progress(k + 1, files.len());
    }
    let pool = |ids: &[u32]| {
        let mut s = DepthSums::default();
        by_w.iter().filter(|(w, _)| ids.contains(w)).for_each(|(_, ws)| s.merge(ws));
        (s.rows > 0).then(|| s.metrics())
    };
    Ok(DepthEval {
        model: model.source.to_string(),
        data: data.iter().map(|d| crate::store::repo_relative(d)).collect(),
        episodes: if all { "all" } else { "held-out" }.into(),
        overall: total.metrics(),
        train_weathers: pool(&crate::world::weather::TRAIN_WEATHERS),
        test_weathers: pool(&crate::world::weather::TEST_WEATHERS),
        weathers: by_w.into_iter().map(|(w, s)| (format!("w{w}"), s.metrics())).collect(),
        towns: by_t.into_iter().map(|(t, s)| (t, s.metrics())).collect(),
        models: model.files().to_vec(),
        git_revision: crate::provenance::GIT_REVISION.to_string(),
        libtorch: crate::provenance::libtorch_version(),
        machine: crate::provenance::machine(),
    })
}

/// A contact sheet of `rows` frames of the first held-out file (with `all`, the first
/// file): RGB, true depth, estimated depth and the absolute relative error, side by side
/// at 2x (depth as grey, near is bright).
pub fn contact_sheet(model: &DepthModel, data: &Path, rows: usize, all: bool, out: &Path) -> Result<(), String> {
    let (train, val) = crate::dataset::split(data).map_err(|e| e.to_string())?;
    let f =
        if all { train.first().or(val.first()) } else { val.first() }.ok_or_else(|| format!("{}: no held-out episodes", data.display()))?;
    let (rgb, mm, ch, _) = read_eval_file(f).map_err(|e| e.to_string())?;
    let n = rgb.size()[0] as usize;
    let picks: Vec<i64> = (0..rows.min(n)).map(|k| (k * n / rows.min(n).max(1)) as i64).collect();
    let (w, h) = (W as u32, H as u32);
    let mut sheet = image::RgbImage::from_pixel(4 * w * 2, picks.len() as u32 * h * 2, image::Rgb([255, 255, 255]));
    let grey = |m: f32| {
        // Inverse depth: near is bright, 100 m is black.
        let v = ((1.0 / m.max(1.0) - 0.01) / 0.99).clamp(0.0, 1.0).sqrt();
        let g = (v * 255.0) as u8;
        image::Rgb([g, g, g])
    };
    for (row, &i) in picks.iter().enumerate() {
        let x = rgb.get(i);
        let truth = true_depth(&mm.get(i), &ch.get(i));
        let pred = model.metres(&x.unsqueeze(0)).map_err(|m| format!("{}: {m}", f.display()))?.get(0);
        let te = |e: tch::TchError| e.to_string();
        let px: Vec<u8> = Vec::try_from(x.permute([1, 2, 0]).flatten(0, -1)).map_err(te)?;
        let t: Vec<f32> = Vec::try_from(truth.flatten(0, -1)).map_err(te)?;
        let p: Vec<f32> = Vec::try_from(pred.flatten(0, -1)).map_err(te)?;
        for yy in 0..h {
            for xx in 0..w {
                let k = (yy * w + xx) as usize;
                let err = ((p[k].clamp(1.0, MAX_M) - t[k]).abs() / t[k].max(1.0)).min(1.0);
                let cells = [
                    image::Rgb([px[3 * k], px[3 * k + 1], px[3 * k + 2]]),
                    grey(t[k]),
                    grey(p[k]),
                    image::Rgb([(err * 255.0) as u8, (64.0 * (1.0 - err)) as u8, 0]),
                ];
                for (c, colour) in cells.iter().enumerate() {
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        sheet.put_pixel(c as u32 * w * 2 + 2 * xx + dx, row as u32 * h * 2 + 2 * yy + dy, *colour);
                    }
                }
            }
        }
    }
    let tmp = out.with_extension("png.partial");
    image::DynamicImage::ImageRgb8(sheet).save_with_format(&tmp, image::ImageFormat::Png).map_err(|e| format!("{}: {e}", out.display()))?;
    std::fs::rename(&tmp, out).map_err(|e| format!("{}: {e}", out.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_network_maps_an_88_by_200_frame_to_depth_in_the_protocols_range() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let net = DepthNet::new(&vs.root());
        let x = Tensor::rand([2, 3, 88, 200], (Kind::Float, tch::Device::Cpu));
        let y = net.forward_t(&x, false).exp();
        assert_eq!(y.size(), vec![2, 1, 88, 200]);
        let (lo, hi) = (y.min().double_value(&[]), y.max().double_value(&[]));
        assert!(lo >= 1.0 - 1e-4 && hi <= 100.0 + 1e-3, "{lo} {hi}");
        let n: i64 = vs.trainable_variables().iter().map(|t| t.numel() as i64).sum();
        // Convolutions without bias (batch norm follows) and the 1x1 head with one.
        let conv = |ci: i64, co: i64| 9 * ci * co + 2 * co;
        let expected = conv(3, 16)
            + conv(16, 16)
            + conv(16, 32)
            + conv(32, 32)
            + conv(32, 64)
            + conv(64, 64)
            + conv(64, 128)
            + conv(128, 128)
            + conv(128 + 64, 48)
            + conv(48 + 32, 24)
            + conv(24 + 16, 16)
            + 16
            + 1;
        assert_eq!(n, expected);
    }

    #[test]
    fn metrics_of_a_constant_prediction_match_the_hand_computation() {
        // True depths 2, 4, 8 and 16 m, a 0.5 m pixel and a 150 m pixel (both out of
        // range, not scored); the prediction is 4 m everywhere.
        let truth = Tensor::from_slice(&[2.0f32, 4.0, 8.0, 16.0, 0.5, 150.0]);
        let pred = Tensor::full([6], 4.0, (Kind::Float, tch::Device::Cpu));
        let mut s = DepthSums::default();
        s.add(&pred, &truth);
        let m = s.metrics();
        assert_eq!(m.rows, 1);
        assert_eq!(m.pixels, 4.0);
        // abs-rel: (2/2 + 0 + 4/8 + 12/16) / 4 = (1 + 0.5 + 0.75) / 4.
        assert!((m.abs_rel - 2.25 / 4.0).abs() < 1e-12, "{}", m.abs_rel);
        // sq-rel: (4/2 + 0 + 16/8 + 144/16) / 4 = 13 / 4.
        assert!((m.sq_rel - 13.0 / 4.0).abs() < 1e-12);
        assert!((m.rmse - ((4.0 + 0.0 + 16.0 + 144.0) / 4.0f64).sqrt()).abs() < 1e-12);
        let l2 = 2f64.ln();
        assert!((m.rmse_log - ((l2 * l2 + 0.0 + l2 * l2 + 4.0 * l2 * l2) / 4.0).sqrt()).abs() < 1e-12);
        // Ratios 2, 1, 2, 4: below 1.25 one pixel, below 1.5625 one, below 1.953 one.
        assert_eq!((m.delta1, m.delta2, m.delta3), (0.25, 0.25, 0.25));
        // Sums add: the same pixels twice give the same means.
        let mut twice = s;
        twice.merge(&s);
        assert!((twice.metrics().abs_rel - m.abs_rel).abs() < 1e-15 && twice.rows == 2);
    }

    #[test]
    fn true_depth_takes_the_channel_where_the_millimetres_saturate() {
        let mm = Tensor::from_slice(&[1500i32, 65535, 65535]);
        let ch = Tensor::from_slice(&[4u8, 204, 255]);
        let t: Vec<f32> = Vec::try_from(true_depth(&mm, &ch)).unwrap();
        assert!((t[0] - 1.5).abs() < 1e-6 && (t[1] - 80.0).abs() < 1e-4 && (t[2] - 100.0).abs() < 1e-4, "{t:?}");
    }

    #[test]
    fn sources_parse_and_print_back() {
        for s in ["models/depth", "torchscript:their.pt"] {
            assert_eq!(s.parse::<DepthSource>().unwrap().to_string(), s);
        }
        assert!("torchscript:".parse::<DepthSource>().is_err());
        assert!("".parse::<DepthSource>().is_err());
    }
}
