//! The conditional imitation learning network and its fusion variants.
//!
//! One perception tower P: 8 convolutions (kernel/stride/channels 5/2/32, 3/1/32,
//! 3/2/64, 3/1/64, 3/2/128, 3/1/128, 3/1/256, 3/1/256; no padding; batch norm and ReLU
//! each), flattened (2 x 16 x 256 = 8192 for 88 x 200), then FC 512, 512. Measurements
//! M: speed / 25 through FC 128, 128. Joint J: [P..., M] through FC 512. Four command
//! branches (follow, left, right, straight): FC 256, 256, 3; a speed branch from P:
//! FC 256, 256, 1. Dropout as the protocol's keep probabilities: image FCs 0.7, speed FCs
//! 0.5, joint 0.5, branches 0.5 after their first layer.
//!
//! Variants: `rgb`, `d`, `ss` and `ef` have one tower (3, 1, 5 and 4 input channels:
//! only the first convolution differs); `mf` has an RGB and a depth tower whose features
//! meet at J; `lf` is two whole CILs (RGB, depth) sharing the speed input, whose branch
//! outputs are mapped, per branch, by FC 32, 3 to the action. `est-d` and `est-ef` are
//! `d` and `ef` whose depth channel is a monocular estimate from the RGB image
//! (`learn::depth`), at training and at test time.

use tch::nn::{self, Module, ModuleT};
use tch::{Kind, Tensor};

/// What a tower reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Input {
    /// RGB, 3 channels scaled to [0, 1].
    Rgb,
    /// Active depth, 1 channel: the 0..255 network channel scaled to [0, 1].
    Depth,
    /// Active depth on the same scale without the rounding to 256 levels
    /// (`sensors::depth::active_fine_channel`): stored as float, computed from the
    /// dataset's raw depth (`depth_m`) in training and from the camera's raw depth when
    /// driving. The `d-fine` variant.
    DepthFine,
    /// The 5 segmentation classes, one-hot.
    Seg,
}

impl Input {
    pub fn channels(self) -> i64 {
        match self {
            Input::Rgb => 3,
            Input::Depth | Input::DepthFine => 1,
            Input::Seg => 5,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fusion {
    /// One tower (single modality, or early fusion: the inputs stacked as channels).
    Single,
    /// Several towers whose features meet at the joint layer.
    Mid,
    /// Several whole networks whose branch outputs are mixed.
    Late,
}

/// A variant: the inputs of each tower and how the towers are fused.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Variant {
    pub name: String,
    pub towers: Vec<Vec<Input>>,
    pub fusion: Fusion,
    /// The depth input is estimated from RGB by a depth model (est-d, est-ef), not the
    /// active depth of the sensor.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub estimated: bool,
}

impl Variant {
    pub const NAMES: [&'static str; 7] = ["rgb", "d", "ss", "ef", "mf", "lf", "d-fine"];
    /// The single-sensor variants on estimated depth.
    pub const ESTIMATED: [&'static str; 2] = ["est-d", "est-ef"];

    pub fn parse(name: &str) -> Result<Variant, String> {
        use Input::*;
        if let Some(base) = name.strip_prefix("est-")
            && Variant::ESTIMATED.contains(&name)
        {
            return Ok(Variant { name: name.to_string(), estimated: true, ..Variant::parse(base)? });
        }
        let (towers, fusion) = match name {
            "rgb" => (vec![vec![Rgb]], Fusion::Single),
            "d" => (vec![vec![Depth]], Fusion::Single),
            "d-fine" => (vec![vec![DepthFine]], Fusion::Single),
            "ss" => (vec![vec![Seg]], Fusion::Single),
            "ef" => (vec![vec![Rgb, Depth]], Fusion::Single),
            "mf" => (vec![vec![Rgb], vec![Depth]], Fusion::Mid),
            "lf" => (vec![vec![Rgb], vec![Depth]], Fusion::Late),
            _ => return Err(format!("unknown model '{name}' ({}, {})", Variant::NAMES.join(", "), Variant::ESTIMATED.join(", "))),
        };
        Ok(Variant { name: name.to_string(), towers, fusion, estimated: false })
    }

    /// A variant read from a file (`model.json`) must be the one its name stands for:
    /// towers, fusion and estimation all follow from the name, and the network is
    /// built from them (an empty tower list would panic inside tch). The error names
    /// the field.
    pub fn check(&self) -> Result<(), String> {
        let want = Variant::parse(&self.name).map_err(|e| format!("variant.name: {e}"))?;
        let towers = |t: &[Vec<Input>]| serde_json::to_string(t).unwrap_or_default();
        if self.towers != want.towers {
            return Err(format!(
                "variant.towers: {} is not what variant '{}' has ({})",
                towers(&self.towers),
                self.name,
                towers(&want.towers)
            ));
        }
        if self.fusion != want.fusion {
            return Err(format!("variant.fusion: {:?} is not what variant '{}' has ({:?})", self.fusion, self.name, want.fusion));
        }
        if self.estimated != want.estimated {
            return Err(format!("variant.estimated: {} is not what variant '{}' has ({})", self.estimated, self.name, want.estimated));
        }
        Ok(())
    }

    /// Input channels of each tower.
    pub fn channels(&self) -> Vec<i64> {
        self.towers.iter().map(|t| t.iter().map(|i| i.channels()).sum()).collect()
    }
}

/// The protocol's convolutions: (kernel, stride, channels).
pub const CONVS: [(i64, i64, i64); 8] =
    [(5, 2, 32), (3, 1, 32), (3, 2, 64), (3, 1, 64), (3, 2, 128), (3, 1, 128), (3, 1, 256), (3, 1, 256)];
/// The flattened feature map of an 88 x 200 input (2 x 16 x 256).
pub const FEATURES: i64 = 8192;
/// The protocol's dropout after each layer of the speed-measurement path (keep 0.5).
/// Measured at CPU scale (`results/issue36-probes/`): with it, the path's last layer
/// dies in training (ReLU units that answer no speed in 0-12 m/s: 82 of 128 live at
/// initialisation, 52 after 100 iterations and 10 after 400 at lr 1e-3; 64 after 200 at
/// the protocol's 2e-4) and the throttle stops depending on the speed; without it, 67
/// live after 100 iterations and the throttle still answers the speed. Dropout on a
/// one-number input whose information is redundant across its units only adds noise,
/// which the optimiser removes by switching the units off.
pub const SPEED_DROPOUT: f64 = 0.5;

/// How a network's trainable weights start (`TrainConfig::init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Init {
    /// tch's defaults: Kaiming-uniform weights, U(+-sqrt(6 / fan_in)), and biases
    /// U(+-1/sqrt(fan_in)).
    #[default]
    Torch,
    /// The released CIL model's (carla-simulator/imitation-learning's network file):
    /// Glorot-uniform weights, U(+-sqrt(6 / (fan_in + fan_out))), and every bias 0.1.
    /// Batch norm stays as tch builds it (scale U(0, 1), shift 0; the released model's
    /// scale is 1). For perception fc1 the weights are nearly tch's (bound 0.026 against
    /// 0.027); the 0.1 bias starts more units on the live side. On the speed input
    /// (fan_in 1) tch's biases are U(-1, 1) and its weights reach 2.4, which starts about
    /// a third of the path dead for every speed; Glorot's and 0.1 start all of it live
    /// (results/issue36-probes/init/).
    Xavier,
}

/// Re-draws the trainable weights of a freshly built network as `init` says (under the
/// caller's `tch::manual_seed`; variables are visited in name order, so the draw is a
/// function of the seed). `Init::Torch` leaves them as built.
pub fn initialise(vs: &nn::VarStore, init: Init) {
    if init == Init::Torch {
        return;
    }
    let mut vars: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    vars.sort_by(|a, b| a.0.cmp(&b.0));
    tch::no_grad(|| {
        for (name, mut t) in vars {
            let (layer, param) = name.rsplit_once('.').unwrap_or(("", name.as_str()));
            let layer = layer.rsplit('.').next().unwrap_or(layer);
            if layer.starts_with("bn") || !t.requires_grad() {
                continue;
            }
            match (param, t.dim()) {
                ("weight", d) if d >= 2 => {
                    // Linear [out, in]; convolution [out, in, kh, kw]: fans scale by the kernel.
                    let size = t.size();
                    let field: i64 = size[2..].iter().product();
                    let (fan_out, fan_in) = (size[0] * field, size[1] * field);
                    let a = (6.0 / (fan_in + fan_out) as f64).sqrt();
                    let _ = t.uniform_(-a, a);
                }
                ("bias", 1) => {
                    let _ = t.fill_(0.1);
                }
                _ => {}
            }
        }
    });
}

/// The speed normaliser of the released model (m/s).
pub const SPEED_NORM: f64 = 25.0;
pub const BRANCHES: i64 = 4;

/// Normalisations of the perception head that the protocol does not have
/// (`TrainConfig::feature_norm`, `TrainConfig::fc1_norm`). Each adds batch-norm state to
/// the weights, so a trained model is rebuilt with its config's values.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HeadNorm {
    /// The flattened features standardised (batch norm without scale or shift) before fc1.
    pub features: bool,
    /// Batch norm on fc1's pre-activation.
    pub fc1: bool,
}

/// The perception tower.
#[derive(Debug)]
pub struct Perception {
    convs: Vec<(nn::Conv2D, nn::BatchNorm)>,
    feature_norm: Option<nn::BatchNorm>,
    fc1: nn::Linear,
    fc1_norm: Option<nn::BatchNorm>,
    fc2: nn::Linear,
}

impl Perception {
    pub fn new(p: &nn::Path, c_in: i64, norm: HeadNorm) -> Perception {
        let mut convs = vec![];
        let mut c = c_in;
        for (k, &(ks, st, co)) in CONVS.iter().enumerate() {
            convs.push((
                nn::conv2d(p / format!("conv{k}"), c, co, ks, nn::ConvConfig { stride: st, ..Default::default() }),
                nn::batch_norm2d(p / format!("bn{k}"), co, Default::default()),
            ));
            c = co;
        }
        Perception {
            convs,
            feature_norm: norm
                .features
                .then(|| nn::batch_norm1d(p / "bn_features", FEATURES, nn::BatchNormConfig { affine: false, ..Default::default() })),
            fc1: nn::linear(p / "fc1", FEATURES, 512, Default::default()),
            fc1_norm: norm.fc1.then(|| nn::batch_norm1d(p / "bn_fc1", 512, Default::default())),
            fc2: nn::linear(p / "fc2", 512, 512, Default::default()),
        }
    }

    /// The feature map before flattening, [N, 256, 2, 16] for 88 x 200.
    pub fn features(&self, x: &Tensor, train: bool) -> Tensor {
        let mut x = x.shallow_clone();
        for (cv, bn) in &self.convs {
            x = bn.forward_t(&cv.forward(&x), train).relu();
        }
        x
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.forward_rec(x, train, "", &mut |_, _| {})
    }

    /// `forward_t`, handing each fully connected layer's ReLU output to `rec` under its
    /// name (`PREFIXfc1`, `PREFIXfc2`).
    fn forward_rec(&self, x: &Tensor, train: bool, prefix: &str, rec: &mut Recorder) -> Tensor {
        let f = self.features(x, train).flatten(1, -1);
        let f = match &self.feature_norm {
            Some(bn) => bn.forward_t(&f, train),
            None => f,
        };
        let h = self.fc1.forward(&f);
        let h = match &self.fc1_norm {
            Some(bn) => bn.forward_t(&h, train),
            None => h,
        }
        .relu();
        rec(&format!("{prefix}fc1"), &h);
        let h = self.fc2.forward(&h.dropout(0.3, train)).relu();
        rec(&format!("{prefix}fc2"), &h);
        h.dropout(0.3, train)
    }
}

/// Receives a layer's name and its ReLU output [N, units] (`Net::unit_activity`).
type Recorder<'a> = dyn FnMut(&str, &Tensor) + 'a;

fn mlp(p: &nn::Path, dims: &[i64]) -> Vec<nn::Linear> {
    dims.windows(2).enumerate().map(|(k, w)| nn::linear(p / format!("fc{k}"), w[0], w[1], Default::default())).collect()
}

/// Linear layers with ReLU between them (none after the last), dropout `drop[k]` after
/// layer k's activation; each ReLU output goes to `rec` as `PREFIXfcK`.
fn run_mlp_rec(layers: &[nn::Linear], x: &Tensor, drop: &[f64], train: bool, prefix: &str, rec: &mut Recorder) -> Tensor {
    let mut h = x.shallow_clone();
    for (k, l) in layers.iter().enumerate() {
        h = l.forward(&h);
        if k + 1 < layers.len() {
            h = h.relu();
            rec(&format!("{prefix}fc{k}"), &h);
            h = h.dropout(drop.get(k).copied().unwrap_or(0.0), train);
        }
    }
    h
}

/// One CIL network with one or more perception towers fused at the joint layer.
#[derive(Debug)]
pub struct Cil {
    towers: Vec<Perception>,
    meas: Vec<nn::Linear>,
    /// Dropout after each layer of the measurement path, in training (`SPEED_DROPOUT`).
    meas_drop: f64,
    joint: nn::Linear,
    branches: Vec<Vec<nn::Linear>>,
    speed: Vec<nn::Linear>,
}

impl Cil {
    pub fn new(p: &nn::Path, channels: &[i64], meas_drop: f64, norm: HeadNorm) -> Cil {
        let towers: Vec<Perception> =
            channels.iter().enumerate().map(|(k, &c)| Perception::new(&(p / format!("perception{k}")), c, norm)).collect();
        let pdim = 512 * towers.len() as i64;
        Cil {
            meas: mlp(&(p / "measurements"), &[1, 128, 128]),
            meas_drop,
            joint: nn::linear(p / "joint", pdim + 128, 512, Default::default()),
            branches: (0..BRANCHES).map(|b| mlp(&(p / format!("branch{b}")), &[512, 256, 256, 3])).collect(),
            speed: mlp(&(p / "speed_branch"), &[pdim, 256, 256, 1]),
            towers,
        }
    }

    /// (actions of every branch [N, 4, 3], predicted speed [N, 1] in m/s / 25).
    pub fn forward_t(&self, images: &[Tensor], speed: &Tensor, train: bool) -> (Tensor, Tensor) {
        self.forward_rec(images, speed, train, "", &mut |_, _| {})
    }

    /// `forward_t`, handing every fully connected ReLU output to `rec` under its
    /// parameter path (`perception0.fc1`, `measurements.fc1`, `joint`, `branch2.fc0`, ...).
    fn forward_rec(&self, images: &[Tensor], speed: &Tensor, train: bool, prefix: &str, rec: &mut Recorder) -> (Tensor, Tensor) {
        let p = Tensor::cat(
            &self
                .towers
                .iter()
                .zip(images)
                .enumerate()
                .map(|(k, (t, x))| t.forward_rec(x, train, &format!("{prefix}perception{k}."), rec))
                .collect::<Vec<_>>(),
            1,
        );
        let m = run_mlp_rec(&self.meas, &(speed / SPEED_NORM), &[self.meas_drop], train, &format!("{prefix}measurements."), rec).relu();
        rec(&format!("{prefix}measurements.fc1"), &m);
        let j = self.joint.forward(&Tensor::cat(&[&p, &m.dropout(self.meas_drop, train)], 1)).relu();
        rec(&format!("{prefix}joint"), &j);
        let j = j.dropout(0.5, train);
        let actions = Tensor::stack(
            &self
                .branches
                .iter()
                .enumerate()
                .map(|(b, l)| run_mlp_rec(l, &j, &[0.5, 0.0], train, &format!("{prefix}branch{b}."), rec))
                .collect::<Vec<_>>(),
            1,
        );
        let sp = run_mlp_rec(&self.speed, &p, &[0.5, 0.0], train, &format!("{prefix}speed_branch."), rec);
        (actions, sp)
    }
}

/// One layer of a network's speed-measurement path and how many of its ReLU units
/// answer at all: a unit is live when its output is positive for at least one of the
/// speeds tried. A path with no live unit in its last layer gives the joint layer the
/// same input whatever the speed: the network cannot tell standing from cruising.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LayerUnits {
    pub layer: String,
    pub live: usize,
    pub units: usize,
}

impl LayerUnits {
    /// The live units of a ReLU output `h` [N, units] named `layer`.
    fn of(layer: String, h: &Tensor) -> LayerUnits {
        let live = h.gt(0.0).any_dim(0, false).sum(Kind::Int64).int64_value(&[]) as usize;
        LayerUnits { layer, live, units: h.size()[1] as usize }
    }
}

impl Cil {
    /// `LayerUnits` of the measurement path (FC 128, 128, each with ReLU) over `speeds`
    /// [N, 1] m/s, in evaluation mode (no dropout).
    fn measurement_units(&self, prefix: &str, speeds: &Tensor) -> Vec<LayerUnits> {
        let mut h = speeds / SPEED_NORM;
        let mut out = vec![];
        for (k, l) in self.meas.iter().enumerate() {
            h = l.forward(&h).relu();
            out.push(LayerUnits::of(format!("{prefix}measurements.fc{k}"), &h));
        }
        out
    }
}

/// A network of any variant.
#[derive(Debug)]
pub enum Net {
    Cil(Cil),
    /// Late fusion: whole networks, and per branch FC 32, 3 over their stacked outputs.
    Late {
        nets: Vec<Cil>,
        mix: Vec<Vec<nn::Linear>>,
    },
}

impl Net {
    /// The network of `v` with the protocol's dropout everywhere (what inference uses:
    /// dropout acts only in training).
    pub fn new(p: &nn::Path, v: &Variant) -> Net {
        Net::configured(p, v, SPEED_DROPOUT, HeadNorm::default())
    }

    /// The network of `v` with dropout `speed_dropout` after each layer of the
    /// measurement path (`TrainConfig::speed_dropout`) and the perception heads'
    /// normalisations `norm`.
    pub fn configured(p: &nn::Path, v: &Variant, speed_dropout: f64, norm: HeadNorm) -> Net {
        let ch = v.channels();
        match v.fusion {
            Fusion::Single | Fusion::Mid => Net::Cil(Cil::new(p, &ch, speed_dropout, norm)),
            Fusion::Late => {
                let nets: Vec<Cil> =
                    ch.iter().enumerate().map(|(k, &c)| Cil::new(&(p / format!("cil{k}")), &[c], speed_dropout, norm)).collect();
                let mix = (0..BRANCHES).map(|b| mlp(&(p / format!("mix{b}")), &[3 * nets.len() as i64, 32, 3])).collect();
                Net::Late { nets, mix }
            }
        }
    }

    /// The live units of every measurement path (late fusion has one per network) for
    /// `speeds` [N, 1] m/s.
    pub fn measurement_units(&self, speeds: &Tensor) -> Vec<LayerUnits> {
        tch::no_grad(|| match self {
            Net::Cil(c) => c.measurement_units("", speeds),
            Net::Late { nets, .. } => nets.iter().enumerate().flat_map(|(k, n)| n.measurement_units(&format!("cil{k}."), speeds)).collect(),
        })
    }

    /// `images`: one [N, C, 88, 200] float tensor per tower, as `Variant::towers` lists
    /// them (see `to_input`); `speed` [N, 1] m/s. Returns (actions of every branch
    /// [N, 4, 3], speed prediction [N, 1] normalised by 25).
    pub fn forward_t(&self, images: &[Tensor], speed: &Tensor, train: bool) -> (Tensor, Tensor) {
        self.forward_rec(images, speed, train, &mut |_, _| {})
    }

    /// Per fully connected ReLU layer (named by its parameter path), how many of its
    /// units are positive for at least one of the N inputs, in evaluation mode: a layer
    /// with few live units passes little on, and a layer with none passes a constant
    /// (the joint layer's or a late-fusion mixer's dead units would give every image
    /// the same controls). `images` as `forward_t` takes them.
    pub fn unit_activity(&self, images: &[Tensor], speed: &Tensor) -> Vec<LayerUnits> {
        let mut out = vec![];
        let _ = tch::no_grad(|| {
            self.forward_rec(images, speed, false, &mut |name, h| {
                out.push(LayerUnits::of(name.to_string(), h));
            })
        });
        out
    }

    fn forward_rec(&self, images: &[Tensor], speed: &Tensor, train: bool, rec: &mut Recorder) -> (Tensor, Tensor) {
        match self {
            Net::Cil(c) => c.forward_rec(images, speed, train, "", rec),
            Net::Late { nets, mix } => {
                let outs: Vec<(Tensor, Tensor)> = nets
                    .iter()
                    .zip(images)
                    .enumerate()
                    .map(|(k, (n, x))| n.forward_rec(std::slice::from_ref(x), speed, train, &format!("cil{k}."), rec))
                    .collect();
                let stacked = Tensor::cat(&outs.iter().map(|o| o.0.shallow_clone()).collect::<Vec<_>>(), 2);
                let actions = Tensor::stack(
                    &mix.iter()
                        .enumerate()
                        .map(|(b, m)| run_mlp_rec(m, &stacked.select(1, b as i64), &[0.0], train, &format!("mix{b}."), rec))
                        .collect::<Vec<_>>(),
                    1,
                );
                let sp = Tensor::stack(&outs.iter().map(|o| o.1.shallow_clone()).collect::<Vec<_>>(), 0).mean_dim(
                    [0i64].as_slice(),
                    false,
                    Kind::Float,
                );
                (actions, sp)
            }
        }
    }
}

/// The branch of each command: 2 follow lane -> 0, 3 left -> 1, 4 right -> 2,
/// 5 straight -> 3; 0 (reach goal) drives the follow-lane branch.
pub fn branch_of(command: u8) -> i64 {
    match command {
        3 => 1,
        4 => 2,
        5 => 3,
        _ => 0,
    }
}

/// The active branch's action per row: `actions` [N, 4, 3], `branches` [N] int64.
pub fn select(actions: &Tensor, branches: &Tensor) -> Tensor {
    // -1, not the batch size: an exported (traced) network keeps it and takes any batch.
    actions.gather(1, &branches.view([-1, 1, 1]).expand([-1, 1, 3], false), false).view([-1, 3])
}

/// One input as the network reads it, from its raw uint8 channels [N, C, 88, 200]
/// (rgb 3, active depth 1, segmentation 1 class id): rgb and depth scaled to [0, 1],
/// segmentation one-hot over the five classes.
fn scale(i: Input, raw: &Tensor) -> Tensor {
    match i {
        // The fine depth channel arrives as float on the same 0..255 scale.
        Input::Rgb | Input::Depth | Input::DepthFine => raw.to_kind(Kind::Float) / 255.0,
        Input::Seg => raw.squeeze_dim(1).to_kind(Kind::Int64).one_hot(5).permute([0, 3, 1, 2]).to_kind(Kind::Float),
    }
}

/// Raw channels per input: rgb 3, active depth 1, segmentation 1 (class id).
fn raw_channels(i: Input) -> i64 {
    match i {
        Input::Rgb => 3,
        Input::Depth | Input::DepthFine | Input::Seg => 1,
    }
}

impl Variant {
    /// The distinct inputs, in the order they first appear in the towers: the channel
    /// order of the stacked uint8 image a trained model reads (`towers_of_stacked`).
    pub fn inputs(&self) -> Vec<Input> {
        let mut v: Vec<Input> = vec![];
        for i in self.towers.iter().flatten() {
            if !v.contains(i) {
                v.push(*i);
            }
        }
        v
    }

    /// Channels of the stacked uint8 image.
    pub fn raw_channels(&self) -> i64 {
        self.inputs().into_iter().map(raw_channels).sum()
    }

    /// The towers' float inputs from the stacked uint8 image [N, raw_channels, 88, 200].
    pub fn towers_of_stacked(&self, x: &Tensor) -> Vec<Tensor> {
        let mut at = 0;
        let mut parts = vec![];
        for i in self.inputs() {
            let c = raw_channels(i);
            parts.push((i, scale(i, &x.narrow(1, at, c))));
            at += c;
        }
        self.towers
            .iter()
            .map(|t| {
                Tensor::cat(
                    &t.iter()
                        .map(|i| parts.iter().find(|p| p.0 == *i).expect("every input is stacked").1.shallow_clone())
                        .collect::<Vec<_>>(),
                    1,
                )
            })
            .collect()
    }
}

/// A tower's input from raw images: rgb (HWC uint8), active depth (uint8), seg (class
/// ids) of N frames, stacked in the tower's order as [N, C, 88, 200] float.
pub fn to_input(tower: &[Input], n: i64, rgb: Option<&Tensor>, depth: Option<&Tensor>, seg: Option<&Tensor>) -> Result<Tensor, String> {
    let (h, w) = (88, 200);
    let mut parts = vec![];
    for &i in tower {
        let raw = match i {
            Input::Rgb => rgb.ok_or("the tower needs rgb")?.view([n, h, w, 3]).permute([0, 3, 1, 2]),
            Input::Depth => depth.ok_or("the tower needs active depth")?.view([n, 1, h, w]),
            Input::DepthFine => depth.ok_or("the tower needs fine active depth")?.view([n, 1, h, w]),
            Input::Seg => seg.ok_or("the tower needs segmentation")?.view([n, 1, h, w]),
        };
        parts.push(scale(i, &raw));
    }
    Ok(Tensor::cat(&parts, 1))
}

pub use crate::dataset::BRAKE_DEADBAND;

/// The released CIL agent's test-time post-processing (protocol section 8), as tensor
/// operations so a traced TorchScript export carries it: controls clamped to their
/// ranges, a brake below `BRAKE_DEADBAND` is zero, a throttle above the brake means no brake, and
/// above 10 m/s with no brake there is no throttle. `a` [N, 3], `speed` [N, 1] m/s.
pub fn postprocess(a: &Tensor, speed: &Tensor) -> Tensor {
    let steer = a.narrow(1, 0, 1).clamp(-1.0, 1.0);
    let throttle = a.narrow(1, 1, 1).clamp(0.0, 1.0);
    let brake = a.narrow(1, 2, 1).clamp(0.0, 1.0);
    let zero = brake.zeros_like();
    let brake = zero.where_self(&brake.lt(BRAKE_DEADBAND), &brake);
    let brake = zero.where_self(&throttle.gt_tensor(&brake), &brake);
    let throttle = zero.where_self(&speed.gt(10.0).logical_and(&brake.eq(0.0)), &throttle);
    Tensor::cat(&[steer, throttle, brake], 1)
}

/// `avoid_stopping` of the released CIL agent (CARLA 0.8's `ImitationLearning`, on by
/// default there; not among the protocol's rules, so off unless asked): a car below
/// 2 m/s whose speed branch says it should be doing more than 3 m/s gets no brake and
/// (5.6 m/s - speed) / 25 more throttle. It answers the inertia problem (a network that
/// learnt "standing still -> keep braking") with the one output trained on the image
/// alone. Applied before `postprocess`, as there. `a` [N, 3], `predicted` [N, 1] in
/// m/s / 25 (the speed branch), `speed` [N, 1] m/s.
pub fn avoid_stopping(a: &Tensor, predicted: &Tensor, speed: &Tensor) -> Tensor {
    let stuck = speed.lt(RESTART_BELOW).logical_and(&(predicted * SPEED_NORM).gt(RESTART_PREDICTED));
    let steer = a.narrow(1, 0, 1);
    let throttle = a.narrow(1, 1, 1);
    let brake = a.narrow(1, 2, 1);
    let pushed = &throttle + (RESTART_TARGET - speed) / SPEED_NORM;
    let throttle = pushed.where_self(&stuck, &throttle);
    let brake = brake.zeros_like().where_self(&stuck, &brake);
    Tensor::cat(&[steer, throttle, brake], 1)
}

/// `avoid_stopping`'s numbers, as in the released agent (m/s).
pub const RESTART_BELOW: f64 = 2.0;
pub const RESTART_PREDICTED: f64 = 3.0;
pub const RESTART_TARGET: f64 = 5.6;

impl Net {
    /// The driving output: the commanded branch's action, post-processed (with
    /// `avoid_stopping` first when `restart`). `x` is the stacked uint8 image
    /// [N, raw_channels, 88, 200], `speed` [N, 1] m/s, `command` [N] int64 in the
    /// dataset's codes (2 follow, 3 left, 4 right, 5 straight, 0 goal). In tensor
    /// operations throughout, so the same function is traced for export.
    pub fn act(&self, v: &Variant, x: &Tensor, speed: &Tensor, command: &Tensor, restart: bool) -> Tensor {
        self.act_parts(v, x, speed, command, restart).1
    }

    /// `act` with the commanded branch's head output before `postprocess` (after
    /// `avoid_stopping` when `restart`): a brake that never reaches the car shows there
    /// as just under the deadband, below the throttle, or far from either.
    pub fn act_parts(&self, v: &Variant, x: &Tensor, speed: &Tensor, command: &Tensor, restart: bool) -> (Tensor, Tensor) {
        let (actions, predicted) = self.forward_t(&v.towers_of_stacked(x), speed, false);
        // branch_of in tensor form: 3, 4, 5 -> 1, 2, 3; 2 and 0 -> 0.
        let b = (command - 2).clamp(0, 3);
        let a = select(&actions, &b);
        let a = if restart { avoid_stopping(&a, &predicted, speed) } else { a };
        let post = postprocess(&a, speed);
        (a, post)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xavier_init_draws_glorot_weights_and_biases_of_one_tenth_and_leaves_batch_norm_as_built() {
        let v = Variant::parse("ef").unwrap();
        let build = |init: Init| {
            tch::manual_seed(7);
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let _net = Net::new(&vs.root(), &v);
            initialise(&vs, init);
            vs
        };
        let (vs, torch) = (build(Init::Xavier), build(Init::Torch));
        let get = |vs: &nn::VarStore, name: &str| vs.variables()[name].shallow_clone();
        let max = |t: &Tensor| t.abs().max().double_value(&[]);
        // The weights are float32: a draw next to a bound may round to just past it.
        let within = |x: f64, bound: f64| x <= bound * (1.0 + 1e-6);
        // fc1: 8,192 -> 512; Glorot's bound is sqrt(6 / 8,704) = 0.0263, tch's Kaiming
        // bound sqrt(6 / 8,192) = 0.0271, and tch's bias bound 1/sqrt(8,192) = 0.011.
        let w = get(&vs, "perception0.fc1.weight");
        assert!(within(max(&w), (6.0f64 / 8704.0).sqrt()) && max(&w) > 0.99 * (6.0f64 / 8704.0).sqrt(), "{}", max(&w));
        assert!(max(&get(&torch, "perception0.fc1.weight")) > (6.0f64 / 8704.0).sqrt());
        assert!(within(max(&get(&torch, "perception0.fc1.bias")), 1.0 / 8192f64.sqrt()));
        // The speed input's first layer (fan_in 1): tch's weights reach sqrt(6) and its biases +-1.
        assert!(within(max(&get(&vs, "measurements.fc0.weight")), (6.0f64 / 129.0).sqrt()));
        assert!(max(&get(&torch, "measurements.fc0.weight")) > 1.0);
        // A convolution's fans count its kernel: conv0 of EF is 4 -> 32 channels, 5 x 5.
        let a = (6.0 / ((4 + 32) * 25) as f64).sqrt();
        let c = get(&vs, "perception0.conv0.weight");
        assert!(within(max(&c), a) && max(&c) > 0.9 * a, "{}", max(&c));
        for b in ["perception0.fc1.bias", "measurements.fc0.bias", "branch3.fc2.bias", "perception0.conv7.bias"] {
            assert_eq!(get(&vs, b), Tensor::full([get(&vs, b).numel() as i64], 0.1, (Kind::Float, tch::Device::Cpu)), "{b}");
        }
        // Batch norm as tch builds it: scale U(0, 1), shift 0. (Other tests draw from
        // torch's one generator meanwhile, so the draws themselves are not compared.)
        let scale = get(&vs, "perception0.bn3.weight");
        assert!(scale.min().double_value(&[]) >= 0.0 && within(max(&scale), 1.0) && max(&scale) > 0.5);
        assert_eq!(max(&get(&vs, "perception0.bn3.bias")), 0.0);
    }

    fn trainable(vs: &nn::VarStore) -> i64 {
        vs.trainable_variables().iter().map(|t| t.numel() as i64).sum()
    }

    /// Parameters by the protocol's layer sizes, counted by hand.
    fn expected(v: &Variant) -> i64 {
        let fc = |i: i64, o: i64| i * o + o;
        let tower = |c_in: i64| {
            let mut c = c_in;
            let mut n = 0;
            for (k, _, co) in CONVS {
                n += k * k * c * co + co + 2 * co;
                c = co;
            }
            n + fc(FEATURES, 512) + fc(512, 512)
        };
        let cil = |chs: &[i64]| {
            let p: i64 = chs.iter().map(|&c| tower(c)).sum();
            let pdim = 512 * chs.len() as i64;
            p + fc(1, 128)
                + fc(128, 128)
                + fc(pdim + 128, 512)
                + 4 * (fc(512, 256) + fc(256, 256) + fc(256, 3))
                + fc(pdim, 256)
                + fc(256, 256)
                + fc(256, 1)
        };
        let ch = v.channels();
        match v.fusion {
            Fusion::Late => ch.iter().map(|&c| cil(&[c])).sum::<i64>() + 4 * (fc(6, 32) + fc(32, 3)),
            _ => cil(&ch),
        }
    }

    #[test]
    fn every_variant_has_the_protocols_layers_and_parameter_count() {
        for name in Variant::NAMES {
            let v = Variant::parse(name).unwrap();
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let net = Net::new(&vs.root(), &v);
            assert_eq!(trainable(&vs), expected(&v), "{name}");
            // A forward pass of two frames: every branch's action and a speed.
            let images: Vec<Tensor> =
                v.channels().iter().map(|&c| Tensor::rand([2, c, 88, 200], (Kind::Float, tch::Device::Cpu))).collect();
            let (a, s) = net.forward_t(&images, &Tensor::from_slice(&[3.0f32, 8.0]).view([2, 1]), false);
            assert_eq!(a.size(), vec![2, 4, 3], "{name}");
            assert_eq!(s.size(), vec![2, 1], "{name}");
        }
        // The CIL network's size: about 7 M parameters.
        let n = expected(&Variant::parse("rgb").unwrap());
        assert!((6_500_000..7_500_000).contains(&n), "{n}");
        assert!(Variant::parse("rgbd").unwrap_err().contains("unknown model 'rgbd'"));
        // The estimated-depth variants are d and ef in shape.
        for (est, base) in [("est-d", "d"), ("est-ef", "ef")] {
            let (e, b) = (Variant::parse(est).unwrap(), Variant::parse(base).unwrap());
            assert!(e.estimated && !b.estimated && e.towers == b.towers && e.fusion == b.fusion);
        }
        assert!(Variant::parse("est-rgb").is_err());
    }

    #[test]
    fn head_norms_add_no_trainable_weights_but_fc1s_scale_and_shift_and_fc1_norm_keeps_units_live() {
        for (name, towers) in [("ef", 1), ("mf", 2), ("lf", 2)] {
            let v = Variant::parse(name).unwrap();
            let vs = nn::VarStore::new(tch::Device::Cpu);
            let _net = Net::configured(&vs.root(), &v, 0.0, HeadNorm { fc1: true, features: true });
            assert_eq!(trainable(&vs), expected(&v) + towers * 2 * 512, "{name}");
        }
        // Whatever fc1's weights, about half its units fire on a training batch: none can
        // fall below zero on every frame.
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let p = Perception::new(&vs.root(), 3, HeadNorm { fc1: true, features: false });
        tch::no_grad(|| {
            let _ = vs.variables()["fc1.bias"].shallow_clone().fill_(-100.0);
        });
        let mut live = 0;
        let _ = p.forward_rec(&Tensor::rand([8, 3, 88, 200], (Kind::Float, tch::Device::Cpu)), true, "", &mut |layer, h| {
            if layer == "fc1" {
                live = h.gt(0.0).any_dim(0, false).sum(Kind::Int64).int64_value(&[]);
            }
        });
        assert!(live > 400, "{live} of 512 live");
        // feature_norm hands fc1 features of mean 0 and variance 1 over the batch.
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let p = Perception::new(&vs.root(), 3, HeadNorm { fc1: false, features: true });
        let x = Tensor::rand([8, 3, 88, 200], (Kind::Float, tch::Device::Cpu));
        let f = p.feature_norm.as_ref().unwrap().forward_t(&p.features(&x, true).flatten(1, -1), true);
        assert!(f.mean_dim(0, false, Kind::Float).abs().max().double_value(&[]) < 1e-4);
        assert!(p.features(&x, true).min().double_value(&[]) >= 0.0 && f.min().double_value(&[]) < -0.5);
    }

    #[test]
    fn the_feature_map_of_an_88_by_200_input_is_8192_values() {
        let vs = nn::VarStore::new(tch::Device::Cpu);
        let p = Perception::new(&vs.root(), 3, HeadNorm::default());
        let f = p.features(&Tensor::zeros([1, 3, 88, 200], (Kind::Float, tch::Device::Cpu)), false);
        assert_eq!(f.size(), vec![1, 256, 2, 16]);
        assert_eq!(f.flatten(1, -1).size()[1], FEATURES);
    }

    /// Rows of (speed m/s, speed-branch prediction m/s, raw action) -> driven action.
    #[test]
    fn avoid_stopping_restarts_only_a_stopped_car_the_speed_branch_says_should_move() {
        let rows: [(f32, f32, [f32; 3], [f32; 3]); 5] = [
            // Stopped, the image says 5 m/s: no brake, 0.224 more throttle.
            (0.0, 5.0, [0.1, 0.05, 0.6], [0.1, 0.274, 0.0]),
            // Stopped and meant to be (a red light, as the speed branch sees it).
            (0.0, 2.0, [0.1, 0.05, 0.6], [0.1, 0.05, 0.6]),
            // Already moving at 2.5 m/s: the protocol's rules only.
            (2.5, 8.0, [-2.0, 0.3, 0.05], [-1.0, 0.3, 0.0]),
            (1.0, 6.0, [0.0, 0.0, 0.0], [0.0, 0.184, 0.0]),
            // Above 10 m/s with no brake, no throttle, restart or not.
            (12.0, 9.0, [0.0, 0.5, 0.0], [0.0, 0.0, 0.0]),
        ];
        type Row = (f32, f32, [f32; 3], [f32; 3]);
        let col = |f: &dyn Fn(&Row) -> f32| Tensor::from_slice(&rows.iter().map(f).collect::<Vec<f32>>()).view([5, 1]);
        let speed = col(&|r| r.0);
        let predicted = col(&|r| r.1 / SPEED_NORM as f32);
        let a = Tensor::from_slice(&rows.iter().flat_map(|r| r.2).collect::<Vec<f32>>()).view([5, 3]);
        let out = Vec::<f32>::try_from(postprocess(&avoid_stopping(&a, &predicted, &speed), &speed).flatten(0, -1)).unwrap();
        for (i, r) in rows.iter().enumerate() {
            for k in 0..3 {
                assert!((out[3 * i + k] - r.3[k]).abs() < 1e-6, "row {i}: {:?}, expected {:?}", &out[3 * i..3 * i + 3], r.3);
            }
        }
        // Without it, the stopped car of row 0 keeps braking.
        let plain = Vec::<f32>::try_from(postprocess(&a, &speed).flatten(0, -1)).unwrap();
        assert_eq!(&plain[0..3], &[0.1, 0.05, 0.6]);
    }

    #[test]
    fn the_command_selects_its_branch() {
        let actions = Tensor::arange(24, (Kind::Float, tch::Device::Cpu)).view([2, 4, 3]);
        let b = Tensor::from_slice(&[branch_of(4), branch_of(0)]);
        let s = select(&actions, &b);
        assert_eq!(Vec::<f32>::try_from(s.flatten(0, -1)).unwrap(), vec![6.0, 7.0, 8.0, 12.0, 13.0, 14.0]);
        assert_eq!([2, 3, 4, 5, 0].map(branch_of), [0, 1, 2, 3, 0]);
    }

    #[test]
    fn inputs_are_scaled_and_one_hot_as_the_towers_expect() {
        let n = 1;
        let rgb = Tensor::full([1, 88, 200, 3], 255, (Kind::Uint8, tch::Device::Cpu));
        let depth = Tensor::full([1, 88, 200], 51, (Kind::Uint8, tch::Device::Cpu));
        let seg = Tensor::full([1, 88, 200], 2, (Kind::Uint8, tch::Device::Cpu));
        let x = to_input(&[Input::Rgb, Input::Depth, Input::Seg], n, Some(&rgb), Some(&depth), Some(&seg)).unwrap();
        assert_eq!(x.size(), vec![1, 9, 88, 200]);
        let px = |c: i64| x.double_value(&[0, c, 40, 100]);
        assert_eq!(px(0), 1.0);
        assert!((px(3) - 0.2).abs() < 1e-6);
        assert_eq!((px(4), px(5), px(6), px(7), px(8)), (0.0, 0.0, 1.0, 0.0, 0.0));
        assert!(to_input(&[Input::Seg], n, Some(&rgb), None, None).unwrap_err().contains("segmentation"));
    }
}
