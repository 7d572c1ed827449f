//! What both trainers (the CIL networks' `train`, the depth estimator's `depth`) share:
//! the journalled checkpoint folder (`Folder`: weights, Adam's moments and the log staged,
//! then committed by `state.json`), Adam itself, batch prefetching on a thread, the
//! learning-rate schedule, throughput timing and the error type.

use super::data::Loader;
use crate::store::{StoreError, write_atomic};
use std::path::Path;
use tch::{Tensor, nn};

/// What every trainer's config must have: a finite positive learning rate and positive
/// counts (named as in the file).
pub(crate) fn check_schedule(lr: f64, counts: &[(&str, u64)]) -> Result<(), String> {
    if !(lr.is_finite() && lr > 0.0) {
        return Err("lr must be > 0".into());
    }
    match counts.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(format!("{name} must be > 0")),
        None => Ok(()),
    }
}

/// The learning rate at iteration `iter`: `lr` halved every `every` iterations.
pub(crate) fn halved(lr: f64, every: u64, iter: u64) -> f64 {
    lr * 0.5f64.powi((iter / every) as i32)
}

/// A TOML config file checked by `validate`; errors name the file and the field.
pub(crate) fn load_config<T: serde::de::DeserializeOwned>(
    path: &Path,
    validate: impl Fn(&T) -> Result<(), String>,
) -> Result<T, TrainError> {
    crate::store::load_toml(path, validate).map_err(TrainError::Config)
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{0}")]
    Config(String),
    #[error(transparent)]
    Data(#[from] crate::dataset::DatasetError),
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{path}: {msg}")]
    Checkpoint { path: String, msg: String },
    #[error("{0}")]
    Torch(String),
    #[error("driving validation of {path}: {msg}")]
    Validation { path: String, msg: String },
}

pub(crate) fn torch(e: tch::TchError) -> TrainError {
    TrainError::Torch(e.to_string().lines().next().unwrap_or("torch error").to_string())
}

/// `state.json`, the commit record of a checkpoint: its iteration and the FNV-1a of each
/// file that belongs to it. Written after the files' new versions are complete (as
/// `NAME.next`) and before they replace the old ones, so a kill at any point leaves
/// either the old checkpoint whole or the new one recoverable (`Folder::open`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
struct State {
    iter: u64,
    /// File name -> fnv1a64 (hex). Absent in folders written before the journal: those
    /// resume unchecked.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    files: std::collections::BTreeMap<String, String>,
}

/// The files of one checkpoint, in the order they are staged and applied.
const CHECKPOINT_FILES: [&str; 3] = ["last.ot", "adam.ot", "log.csv"];

/// The iteration a model folder's last checkpoint holds (0 without one).
pub fn trained_to(out: &Path) -> u64 {
    std::fs::read_to_string(out.join("state.json")).ok().and_then(|t| serde_json::from_str::<State>(&t).ok()).map_or(0, |s| s.iter)
}

fn staged(out: &Path, name: &str) -> std::path::PathBuf {
    out.join(format!("{name}.next"))
}

fn file_hash(path: &Path) -> Result<String, TrainError> {
    let bytes =
        std::fs::read(path).map_err(|e| TrainError::Checkpoint { path: path.display().to_string(), msg: format!("cannot read: {e}") })?;
    Ok(format!("{:016x}", crate::store::fnv_bytes(&bytes)))
}

/// `load_weights` for any network: `net` names it in the errors ("variant 'ef'"), and
/// `foreign` says what a file with other tensor names is.
pub(crate) fn load_checked(vs: &nn::VarStore, path: &Path, net: &str, foreign: &str) -> Result<Vec<u8>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read: {e}"))?;
    let saved: std::collections::BTreeMap<String, Tensor> =
        Tensor::load_multi_from_stream_with_device(std::io::Cursor::new(&bytes), tch::Device::Cpu)
            .map_err(|e| format!("not a checkpoint: {}", e.to_string().lines().next().unwrap_or("")))?
            .into_iter()
            .collect();
    let mut vars = vs.variables();
    copy_named(
        &saved,
        vars.iter_mut().map(|(n, t)| (n.clone(), t)),
        |name| format!("has no tensor '{name}': {foreign} than {net}"),
        |name, found, need| format!("tensor '{name}' has shape {found:?}, {net} needs {need:?}"),
    )?;
    if let Some(extra) = saved.keys().find(|k| !vars.contains_key(*k)) {
        return Err(format!("has a tensor '{extra}' that {net} does not: {foreign}"));
    }
    Ok(bytes)
}

/// What the trainers share about a model folder: the spec that claims it, the resume
/// point, `log.csv` kept up to it, and the atomic checkpoint of weights, optimiser,
/// log, curves and state.
pub(crate) struct Folder {
    out: std::path::PathBuf,
    log_text: String,
    pub iter: u64,
}

impl Folder {
    /// Claims `out` for `spec` (`model.json`). A folder of another spec is refused,
    /// naming the fields; `same_run` first makes the old spec comparable (more or fewer
    /// iterations continue the same run). If the folder holds a checkpoint, `load` reads
    /// its weights into `vs` and the optimiser's moments are restored.
    pub fn open<S>(
        out: &Path,
        spec: &S,
        header: &str,
        same_run: impl Fn(&mut S),
        vs: &nn::VarStore,
        adam: &mut Adam,
        load: impl Fn(&nn::VarStore, &Path) -> Result<Vec<u8>, String>,
    ) -> Result<Folder, TrainError>
    where
        S: serde::Serialize + serde::de::DeserializeOwned + PartialEq,
    {
        let ck = |p: &Path, msg: String| TrainError::Checkpoint { path: p.display().to_string(), msg };
        std::fs::create_dir_all(out).map_err(|e| ck(out, e.to_string()))?;
        let spec_path = out.join("model.json");
        if let Ok(t) = std::fs::read_to_string(&spec_path) {
            let mut old: S = serde_json::from_str(&t).map_err(|e| ck(&spec_path, format!("not a model description of this kind: {e}")))?;
            same_run(&mut old);
            if &old != spec {
                return Err(TrainError::Config(format!(
                    "{} holds another model ({}); use another --out",
                    out.display(),
                    crate::store::field_differences(&old, spec).join("; ")
                )));
            }
        }
        write_atomic(&spec_path, serde_json::to_string_pretty(spec).unwrap_or_default().as_bytes())?;
        let state_path = out.join("state.json");
        let mut iter = 0;
        let state = match std::fs::read_to_string(&state_path) {
            Ok(t) => Some(serde_json::from_str::<State>(&t).map_err(|e| ck(&state_path, format!("not a checkpoint state: {e}")))?),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => return Err(ck(&state_path, e.to_string())),
        };
        // Finish or undo a checkpoint that a kill interrupted: a staged file that the
        // state names is the committed one (move it into place); any other was staged
        // for a checkpoint never committed (drop it).
        for name in CHECKPOINT_FILES {
            let next = staged(out, name);
            if !next.exists() {
                continue;
            }
            let committed = state.as_ref().and_then(|st| st.files.get(name)).is_some_and(|h| file_hash(&next).is_ok_and(|x| &x == h));
            if committed {
                std::fs::rename(&next, out.join(name)).map_err(|e| ck(&next, e.to_string()))?;
            } else {
                std::fs::remove_file(&next).map_err(|e| ck(&next, e.to_string()))?;
            }
        }
        if let Some(st) = &state {
            let w = out.join("last.ot");
            load(vs, &w).map_err(|msg| ck(&w, msg))?;
            adam.load(&out.join("adam.ot"))?;
            for (name, want) in &st.files {
                let p = out.join(name);
                let got = file_hash(&p)?;
                if &got != want {
                    return Err(ck(
                        &p,
                        format!(
                            "not the file of the checkpoint state.json records (iteration {}, fnv1a64 {want}; this one {got}): the folder was \
                                changed by hand; restore it or train into a new --out",
                            st.iter
                        ),
                    ));
                }
            }
            iter = st.iter;
        }
        // Rows past the last checkpoint were not saved with it: drop them before going on.
        let log_text = std::fs::read_to_string(out.join("log.csv")).unwrap_or_else(|_| format!("{header}\n"));
        let kept: Vec<&str> = log_text
            .lines()
            .filter(|l| l.starts_with("iteration") || l.split(',').next().and_then(|x| x.parse::<u64>().ok()).is_some_and(|i| i <= iter))
            .collect();
        Ok(Folder { out: out.to_path_buf(), log_text: kept.join("\n") + "\n", iter })
    }

    pub fn log(&mut self, line: &str) {
        self.log_text.push_str(line);
        self.log_text.push('\n');
    }

    /// Writes the checkpoint of iteration `self.iter` as one atomic step: the new
    /// weights, optimiser moments and log are staged complete as `NAME.next`, then
    /// `state.json` commits them (iteration and hashes), then they replace the old
    /// files; `curves` (derived from the log) come last. `open` finishes a commit that
    /// a kill cut short, or drops an uncommitted stage.
    pub fn checkpoint(&self, vs: &nn::VarStore, adam: &Adam, curves: impl Fn(&Path) -> Result<(), TrainError>) -> Result<(), TrainError> {
        use crate::store::failpoint;
        let weights = vs.variables();
        save_tensors(&weights.iter().map(|(n, t)| (n.clone(), t)).collect::<Vec<_>>(), &staged(&self.out, "last.ot"))?;
        failpoint("checkpoint:weights");
        adam.save(&staged(&self.out, "adam.ot"))?;
        failpoint("checkpoint:adam");
        write_atomic(&staged(&self.out, "log.csv"), self.log_text.as_bytes())?;
        failpoint("checkpoint:log");
        let files =
            CHECKPOINT_FILES.iter().map(|n| Ok((n.to_string(), file_hash(&staged(&self.out, n))?))).collect::<Result<_, TrainError>>()?;
        write_atomic(
            &self.out.join("state.json"),
            serde_json::to_string(&State { iter: self.iter, files }).unwrap_or_default().as_bytes(),
        )?;
        failpoint("checkpoint:state");
        for name in CHECKPOINT_FILES {
            let next = staged(&self.out, name);
            std::fs::rename(&next, self.out.join(name))
                .map_err(|e| TrainError::Checkpoint { path: next.display().to_string(), msg: e.to_string() })?;
            failpoint(&format!("checkpoint:apply:{name}"));
        }
        curves(&self.out)?;
        failpoint("checkpoint:curves");
        Ok(())
    }
}

/// The training loader on its own thread, one batch ahead, so reading and decompressing
/// overlap the network's work. A batch is a pure function of (seed, iteration), so
/// reading ahead changes nothing but the time.
pub(crate) struct Prefetch {
    req: Option<std::sync::mpsc::Sender<u64>>,
    got: std::sync::mpsc::Receiver<Result<super::data::Batch, crate::dataset::DatasetError>>,
    thread: Option<std::thread::JoinHandle<()>>,
    pending: Option<u64>,
}

impl Prefetch {
    pub(crate) fn new(mut loader: Loader, seed: u64, batch: usize) -> Prefetch {
        let (req, rx) = std::sync::mpsc::channel::<u64>();
        let (tx, got) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            for it in rx {
                loader.reseed(seed, it);
                if tx.send(loader.batch(batch)).is_err() {
                    break;
                }
            }
        });
        Prefetch { req: Some(req), got, thread: Some(thread), pending: None }
    }

    fn ask(&mut self, iter: u64) -> Result<(), TrainError> {
        self.req.as_ref().and_then(|r| r.send(iter).ok()).ok_or_else(|| TrainError::Torch("the loader thread stopped".into()))?;
        self.pending = Some(iter);
        Ok(())
    }

    /// The batch of `iter`; starts reading `ahead`'s.
    pub(crate) fn get(&mut self, iter: u64, ahead: Option<u64>) -> Result<super::data::Batch, TrainError> {
        if self.pending != Some(iter) {
            self.ask(iter)?;
        }
        let b = self.got.recv().map_err(|_| TrainError::Torch("the loader thread stopped".into()))?;
        self.pending = None;
        if let Some(a) = ahead {
            self.ask(a)?;
        }
        Ok(b?)
    }
}

impl Drop for Prefetch {
    fn drop(&mut self) {
        self.req = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Copies the tensors of `saved` into `dst` by name, checking each name and shape;
/// `missing` and `shape` word the errors (name; name, shape found, shape needed).
pub(crate) fn copy_named<'a>(
    saved: &std::collections::BTreeMap<String, Tensor>,
    dst: impl IntoIterator<Item = (String, &'a mut Tensor)>,
    missing: impl Fn(&str) -> String,
    shape: impl Fn(&str, &[i64], &[i64]) -> String,
) -> Result<(), String> {
    for (name, dst) in dst {
        let src = saved.get(&name).ok_or_else(|| missing(&name))?;
        if src.size() != dst.size() {
            return Err(shape(&name, &src.size(), &dst.size()));
        }
        tch::no_grad(|| dst.copy_(src));
    }
    Ok(())
}

/// Writes named tensors (a `.ot` file, as `VarStore::save` does) atomically.
/// Writes `named` in name order: a `VarStore`'s variables come out of a hash map in an
/// order that differs between processes, and the same weights must give the same file
/// bytes (their fnv1a64 names them in results, rounds and provenance).
pub(crate) fn save_tensors(named: &[(String, &Tensor)], path: &Path) -> Result<(), TrainError> {
    let tmp = path.with_extension("ot.partial");
    let mut sorted: Vec<&(String, &Tensor)> = named.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(&b.0));
    let sorted: Vec<(&str, &Tensor)> = sorted.into_iter().map(|(n, t)| (n.as_str(), *t)).collect();
    Tensor::save_multi(&sorted, &tmp).map_err(torch)?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::Checkpoint { path: path.display().to_string(), msg: e.to_string() })
}

/// Adam over the trainable variables, its moments kept as tensors so a checkpoint can
/// hold them (tch's optimiser does not expose its state).
pub(crate) struct Adam {
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    /// Each variable's learning rate as a multiple of the schedule's (`fan_in_scaled`).
    scale: Vec<f64>,
}

const B1: f64 = 0.9;

const B2: f64 = 0.999;

const EPS: f64 = 1e-8;

impl Adam {
    pub(crate) fn new(vars: &[Tensor]) -> Adam {
        Adam {
            m: vars.iter().map(|t| t.zeros_like()).collect(),
            v: vars.iter().map(|t| t.zeros_like()).collect(),
            scale: vec![1.0; vars.len()],
        }
    }

    /// Scales the learning rate of every fully connected weight matrix (2-D, [out, in])
    /// whose fan-in exceeds `n` by n / fan-in (`TrainConfig::lr_fan_in`); 0 leaves all at 1.
    /// An Adam step moves each weight by about lr whatever its gradient, so it moves a
    /// unit's pre-activation by up to lr x the sum of its inputs: a wide layer moves
    /// fan-in / n times as far as an n-wide one at the same lr.
    pub(crate) fn fan_in_scaled(mut self, vars: &[Tensor], n: u64) -> Adam {
        if n > 0 {
            for (s, t) in self.scale.iter_mut().zip(vars) {
                let size = t.size();
                if size.len() == 2 && size[1] as u64 > n {
                    *s = n as f64 / size[1] as f64;
                }
            }
        }
        self
    }

    /// One step at iteration `t` (1-based) with learning rate `lr`, in place as PyTorch's
    /// single-tensor Adam: m <- lerp(m, g, 1 - b1), v <- lerp(v, g^2, 1 - b2),
    /// p <- p - lr / c1 * m / (sqrt(v) / sqrt(c2) + eps), lr times the variable's scale.
    pub(crate) fn step(&mut self, vars: &mut [Tensor], t: u64, lr: f64) {
        tch::no_grad(|| {
            let (c1, c2) = (1.0 - B1.powi(t as i32), 1.0 - B2.powi(t as i32));
            for (k, p) in vars.iter_mut().enumerate() {
                let mut g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = self.m[k].lerp_(&g, 1.0 - B1);
                let _ = self.v[k].lerp_(&g.square(), 1.0 - B2);
                let mut denom = self.v[k].sqrt();
                let _ = denom.g_mul_scalar_(1.0 / c2.sqrt()).g_add_scalar_(EPS).g_mul_scalar_(-c1 / (lr * self.scale[k]));
                let _ = p.addcdiv_(&self.m[k], &denom);
                let _ = g.zero_();
            }
        })
    }

    pub(crate) fn save(&self, path: &Path) -> Result<(), TrainError> {
        let named: Vec<(String, &Tensor)> = self
            .m
            .iter()
            .enumerate()
            .map(|(k, t)| (format!("m{k}"), t))
            .chain(self.v.iter().enumerate().map(|(k, t)| (format!("v{k}"), t)))
            .collect();
        save_tensors(&named, path)
    }

    pub(crate) fn load(&mut self, path: &Path) -> Result<(), TrainError> {
        let ck = |msg: String| TrainError::Checkpoint { path: path.display().to_string(), msg };
        let all = Tensor::load_multi(path)
            .map_err(|e| ck(format!("not an optimiser checkpoint: {}", e.to_string().lines().next().unwrap_or(""))))?;
        let map: std::collections::BTreeMap<String, Tensor> = all.into_iter().collect();
        copy_named(
            &map,
            self.m
                .iter_mut()
                .enumerate()
                .map(|(k, t)| (format!("m{k}"), t))
                .chain(self.v.iter_mut().enumerate().map(|(k, t)| (format!("v{k}"), t))),
            |name| format!("no tensor {name}: another model's checkpoint"),
            |name, found, need| format!("tensor {name} has shape {found:?}, the model needs {need:?}"),
        )
        .map_err(ck)
    }
}

/// Samples/s of `iters` training iterations of batch `batch` after `warmup` untimed
/// ones: batches from `loader` on its thread, `loss` of each, backward, an Adam step at
/// `lr` over the trainable variables of `vs`.
pub(crate) fn timed_steps(
    loader: Loader,
    vs: &nn::VarStore,
    lr: f64,
    batch: usize,
    warmup: usize,
    iters: usize,
    loss: impl Fn(&super::data::Batch) -> Result<Tensor, TrainError>,
) -> Result<f64, TrainError> {
    let mut loader = Prefetch::new(loader, 0, batch);
    let mut vars = vs.trainable_variables();
    let mut adam = Adam::new(&vars);
    let total = (warmup + iters) as u64;
    let mut t0 = std::time::Instant::now();
    for k in 0..total {
        if k == warmup as u64 {
            t0 = std::time::Instant::now();
        }
        let b = loader.get(k, (k + 1 < total).then_some(k + 1))?;
        loss(&b)?.backward();
        adam.step(&mut vars, k + 1, lr);
    }
    Ok((iters * batch) as f64 / t0.elapsed().as_secs_f64())
}

/// Mean milliseconds of one call of `f` over `n` calls after 5 untimed ones.
pub(crate) fn mean_ms(n: usize, f: impl Fn()) -> f64 {
    for _ in 0..5 {
        f();
    }
    let t = std::time::Instant::now();
    for _ in 0..n {
        f();
    }
    1000.0 * t.elapsed().as_secs_f64() / n as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn fan_in_scaling_slows_only_the_wide_fully_connected_weights() {
        let shapes: [&[i64]; 5] = [&[4, 8192], &[4], &[4, 640], &[4, 1], &[4, 3, 5, 5]];
        let mut vars: Vec<Tensor> =
            shapes.iter().map(|s| Tensor::zeros(*s, (Kind::Float, tch::Device::Cpu)).set_requires_grad(true)).collect();
        let mut adam = Adam::new(&vars).fan_in_scaled(&vars, 512);
        assert_eq!(adam.scale, [512.0 / 8192.0, 1.0, 0.8, 1.0, 1.0]);
        assert_eq!(Adam::new(&vars).fan_in_scaled(&vars, 0).scale, [1.0; 5]);
        // Every gradient 1: Adam's first step moves each weight by lr times its scale.
        for v in &vars {
            v.sum(Kind::Float).backward();
        }
        adam.step(&mut vars, 1, 1e-3);
        let moved: Vec<f64> = vars.iter().map(|v| -v.mean(Kind::Double).double_value(&[])).collect();
        for (m, want) in moved.iter().zip([1e-3 / 16.0, 1e-3, 8e-4, 1e-3, 1e-3]) {
            assert!((m - want).abs() < 1e-9, "moved {moved:?}");
        }
    }
}
