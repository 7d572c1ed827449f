//! Batches for CIL training from `bench collect` datasets: rows (camera images with
//! their labels; side cameras carry their corrected steering already) sampled with
//! replacement, balanced across the four command branches. A branch with no rows in the
//! data (a tiny set without left turns) is reported and left out of the balance.

use super::net::{BRANCHES, branch_of};
use crate::dataset::{DatasetError, H, TARGETS, W, col};
use crate::rng::Rng;
use hdf5_metno as hdf5;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tch::{Kind, Tensor};

/// Which images a batch carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Needs {
    pub rgb: bool,
    pub depth: bool,
    /// The fine depth channel (`Input::DepthFine`) from the rows' raw depth, in the
    /// batch's `depth` (float) instead of the stored uint8 channel.
    pub depth_fine: bool,
    pub seg: bool,
}

/// One batch: images as stored (uint8: rgb [N, 88, 200, 3], active depth and classes
/// [N, 88, 200]; with `Needs::depth_fine`, depth is the float fine channel [N, 88,
/// 200]), speed [N, 1] m/s, targets [N, 3] (steer, throttle, brake), branch [N].
pub struct Batch {
    pub rgb: Option<Tensor>,
    pub depth: Option<Tensor>,
    pub seg: Option<Tensor>,
    pub speed: Tensor,
    pub targets: Tensor,
    pub branch: Tensor,
    /// When the data label other branches than the commanded one (on-policy rounds with
    /// `all_branches`): every branch's targets [N, 4, 3] and which are labelled [N, 4]
    /// (the commanded branch always; rows without them are labelled there only).
    pub branch_targets: Option<Tensor>,
    pub branch_mask: Option<Tensor>,
}

impl Batch {
    /// The batch on `device`.
    pub fn to_device(self, device: tch::Device) -> Batch {
        if device == tch::Device::Cpu {
            return self;
        }
        let mv = |t: Option<Tensor>| t.map(|t| t.to_device(device));
        Batch {
            rgb: mv(self.rgb),
            depth: mv(self.depth),
            seg: mv(self.seg),
            speed: self.speed.to_device(device),
            targets: self.targets.to_device(device),
            branch: self.branch.to_device(device),
            branch_targets: mv(self.branch_targets),
            branch_mask: mv(self.branch_mask),
        }
    }
}

/// Labels of one row, kept in memory: (steer, throttle, brake, speed, the frame's
/// centre-camera steer).
type Label = [f32; 5];

/// The expert's |steer| (centre camera) from which a moving frame is a steering row
/// (`Loader::with_steer_share`): a corner or a turn, where the follow-lane head steers
/// 0.7 of the expert's at the expert's speed and half of it at cruise
/// (results/issue37-probes/bends/). A side camera's correction alone is 0.17 at cruise,
/// so its rows are judged by their frame's centre steer.
pub const STEER_ROW_MIN: f32 = 0.2;

pub struct Loader {
    files: Vec<PathBuf>,
    /// Per branch: (file, row).
    index: Vec<Vec<(u32, u32)>>,
    labels: Vec<Vec<Label>>,
    /// Per file, the pose (`dataset::row_pose`) of each follow-lane row, `None` for
    /// the others: what `with_bend_share` looks for a bend from, kept so it need not
    /// read the files again.
    follow_poses: Vec<Vec<Option<(crate::town::geom::V2, f64)>>>,
    /// Per file, its rows' `branch_targets` (12 values a row) where it has them.
    branch_labels: Vec<Option<Vec<f32>>>,
    needs: Needs,
    rng: Rng,
    open: BTreeMap<u32, hdf5::File>,
    /// Rows drawn uniformly instead of balanced over the branches.
    uniform: bool,
    /// `with_pull_away_share`: the share of each branch's draws taken from its
    /// setting-off rows, and those rows per branch (positions in `index[b]`).
    pull_away: Option<(f64, Vec<Vec<usize>>)>,
    /// `with_bend_share`: the share of the follow-lane branch's draws taken from its
    /// rows approaching or on a bend from an iteration on, and those rows per branch
    /// (positions in `index[b]`; only follow lane has any).
    bends: Option<(f64, u64, Vec<Vec<usize>>)>,
    /// `with_braking_share`: its moving braking rows.
    braking: Option<TopUp>,
    /// `with_steer_share`: its steering rows.
    steering: Option<TopUp>,
    /// The iteration of the last `reseed`.
    iteration: u64,
}

/// A share that tops each branch's draws up with some of its rows, from an iteration
/// on: per branch the probability of a draw from those rows (`Loader::top_up`), the
/// iteration, and the rows per branch (positions in `index[b]`).
type TopUp = ([f64; 4], u64, Vec<Vec<usize>>);

/// A row of branch `b` drawn by `top`, when it is set, acts at `iteration` and wins its
/// draw.
fn top_up_draw(rng: &mut Rng, iteration: u64, top: &Option<TopUp>, b: usize) -> Option<usize> {
    match top {
        Some((p, from, rows)) if iteration >= *from && p[b] > 0.0 && rng.unit() < p[b] => Some(rows[b][rng.below(rows[b].len())]),
        _ => None,
    }
}

/// Open files kept at once (each holds an HDF5 handle and its chunk cache).
const OPEN_FILES: usize = 64;

fn fe(p: &Path, e: impl std::fmt::Display) -> DatasetError {
    DatasetError::File { path: p.display().to_string(), msg: e.to_string() }
}

impl Loader {
    /// Indexes `files` (their labels only; images are read per batch). Every file must
    /// read and check; an empty list or one with no rows is an error.
    pub fn open(files: &[PathBuf], needs: Needs, seed: u64) -> Result<Loader, DatasetError> {
        let mut index = vec![vec![]; BRANCHES as usize];
        let mut labels = vec![];
        let mut follow_poses = vec![];
        let mut branch_labels = vec![];
        for (fi, p) in files.iter().enumerate() {
            let f = hdf5::File::open(p).map_err(|e| fe(p, e))?;
            let t = f.dataset("targets").map_err(|e| fe(p, format!("dataset 'targets': {e}")))?;
            if t.shape().len() != 2 || t.shape()[1] != TARGETS {
                return Err(DatasetError::Shape {
                    path: p.display().to_string(),
                    name: "targets".into(),
                    found: t.shape(),
                    expected: vec![t.shape().first().copied().unwrap_or(0), TARGETS],
                });
            }
            let v: Vec<f32> = t.read_raw().map_err(|e| fe(p, format!("reading 'targets': {e}")))?;
            let mut ls = vec![];
            let mut poses = vec![];
            for (r, row) in v.chunks_exact(TARGETS).enumerate() {
                let b = branch_of(row[col::COMMAND] as u8) as usize;
                index[b].push((fi as u32, r as u32));
                ls.push([row[col::STEER], row[col::GAS], row[col::BRAKE], row[col::SPEED], crate::dataset::centre_steer(row)]);
                let follow = row[col::COMMAND] as u8 == crate::plan::Command::FollowLane.code();
                poses.push(follow.then(|| crate::dataset::row_pose(row)));
            }
            labels.push(ls);
            follow_poses.push(poses);
            branch_labels.push(if f.link_exists("branch_targets") {
                let d = f.dataset("branch_targets").map_err(|e| fe(p, format!("dataset 'branch_targets': {e}")))?;
                let rows = v.len() / TARGETS;
                if d.shape() != vec![rows, 4, 3] {
                    return Err(DatasetError::Shape {
                        path: p.display().to_string(),
                        name: "branch_targets".into(),
                        found: d.shape(),
                        expected: vec![rows, 4, 3],
                    });
                }
                Some(d.read_raw::<f32>().map_err(|e| fe(p, format!("reading 'branch_targets': {e}")))?)
            } else {
                None
            });
        }
        if index.iter().all(|b| b.is_empty()) {
            return Err(DatasetError::File {
                path: files.first().map_or("(no files)".into(), |p| p.display().to_string()),
                msg: "no rows to train on".into(),
            });
        }
        Ok(Loader {
            files: files.to_vec(),
            index,
            labels,
            follow_poses,
            branch_labels,
            needs,
            rng: Rng::new(seed, 0x6c6f_6164),
            open: BTreeMap::new(),
            uniform: false,
            pull_away: None,
            bends: None,
            braking: None,
            steering: None,
            iteration: 0,
        })
    }

    /// Leaves out the rows where the expert waits (`dataset::waits`) but a `share` of
    /// them (0 to 1), chosen by a hash of the row's file name and row number, so the same
    /// rows stay in every run and on every machine. The rows where it pulls away from
    /// standstill stay. No row left is an error.
    pub fn without_waiting(mut self, share: f64) -> Result<Loader, DatasetError> {
        let labels = &self.labels;
        let names: Vec<String> =
            self.files.iter().map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()).collect();
        for rows in &mut self.index {
            rows.retain(|&(f, r)| {
                let [_, throttle, brake, speed, _] = labels[f as usize][r as usize];
                !crate::dataset::waits(speed, throttle, brake) || kept_waiting(&names[f as usize], r, share)
            });
        }
        if self.index.iter().all(|b| b.is_empty()) {
            return Err(DatasetError::File {
                path: self.files.first().map_or("(no files)".into(), |p| p.display().to_string()),
                msg: "no rows to train on: the expert waits in every row (skip_waiting)".into(),
            });
        }
        Ok(self)
    }

    /// Takes a `share` (0 to 1) of each branch's draws from its setting-off rows
    /// (`dataset::sets_off`: below 2 m/s with the throttle on), the rest from all its
    /// rows as before. Every benchmark episode starts at rest, but at rest almost every
    /// turn or straight-on row is the expert waiting at a red light, so those branches
    /// keep 11-26 pull-away rows at rest of thousands and learn not to throttle near a
    /// junction (results/issue36-probes/init/). A branch with no such rows draws as
    /// before. Call after `without_waiting`, whose rows it leaves out.
    pub fn with_pull_away_share(mut self, share: f64) -> Loader {
        let off = self.positions(|f, r| {
            let [_, throttle, brake, speed, _] = self.labels[f][r];
            crate::dataset::sets_off(speed, throttle, brake)
        });
        self.pull_away = Some((share, off));
        self
    }

    /// Per branch, the positions in `index[b]` of the rows (file, row) that `keep` holds
    /// for: the rows a draw share draws from.
    fn positions(&self, keep: impl Fn(usize, usize) -> bool) -> Vec<Vec<usize>> {
        self.index
            .iter()
            .map(|rows| rows.iter().enumerate().filter(|(_, (f, r))| keep(*f as usize, *r as usize)).map(|(i, _)| i).collect())
            .collect()
    }

    /// Takes a `share` (0 to 1) of the follow-lane branch's draws from its rows
    /// approaching or on a bend outside a junction (`dataset::row_bend_ahead`, in the
    /// town each file's folder names in its `collect.json`). There the command stays
    /// "follow lane" and the expert slows from its plan, so only the image says to brake,
    /// and a plain draw gives such rows 6-12% of the branch: round 6 of the CPU DAgger
    /// run braked in none of the 139 bend frames of its own next round, where the expert
    /// braked in 78% (results/issue37-probes/bends/). The share applies to the batches
    /// of iterations from `from` on (`reseed`'s iteration; a dagger run's rounds after its
    /// warm start). Call after `without_waiting`. With no bend row (`bend_rows`) it draws
    /// as before.
    pub fn with_bend_share(mut self, share: f64, from: u64) -> Result<Loader, DatasetError> {
        // The town of each file's folder, read once per folder.
        let mut nets: BTreeMap<PathBuf, Option<crate::town::network::Network>> = BTreeMap::new();
        let mut file_net = Vec::with_capacity(self.files.len());
        for p in &self.files {
            let dir = p.parent().unwrap_or(Path::new(".")).to_path_buf();
            if !nets.contains_key(&dir) {
                let net = crate::dataset::collected_network(&dir)?;
                nets.insert(dir.clone(), net);
            }
            file_net.push(dir);
        }
        let rows = self.positions(|f, r| match (&nets[&file_net[f]], self.follow_poses[f][r]) {
            (Some(net), Some((p, yaw))) => crate::plan::bend_ahead(net, p, yaw).is_some(),
            _ => false,
        });
        self.bends = Some((share, from, rows));
        Ok(self)
    }

    /// Tops each branch's draws up to a `share` (0 to 1) of rows where the expert brakes
    /// while moving (`dataset::brakes`, above `WAITING_SPEED`), from iteration `from` on:
    /// a branch whose rows brake less often draws the difference from them, one that
    /// brakes more often draws as before. The follow-lane rows brake in 7% of paper-cpu-4's
    /// moving frames (for a car, a walker or a bend), and an L1 regressor then learns a
    /// brake that never passes the deadband: every CPU model's follow-lane branch brakes in
    /// none of its frames (results/issue37-probes/bends/). Call after `without_waiting`.
    pub fn with_braking_share(mut self, share: f64, from: u64) -> Loader {
        let rows = self.positions(|f, r| {
            let [_, _, brake, speed, _] = self.labels[f][r];
            speed >= crate::dataset::WAITING_SPEED && crate::dataset::brakes(brake)
        });
        self.braking = Some((self.top_up(&rows, share), from, rows));
        self
    }

    /// Tops each branch's draws up to a `share` (0 to 1) of steering rows, from iteration
    /// `from` on, as `with_braking_share` does for braking rows: rows of frames above
    /// `SETTING_OFF_SPEED` where the expert's centre-camera |steer| is `STEER_ROW_MIN` or
    /// more, with their side cameras. Every CPU model steers the Town 2 corners at about
    /// 0.7 of the expert's at the expert's own speed, and neither the rounds, the brake
    /// weight, the bend share nor a speed jitter moved it: about 5% of the follow-lane
    /// rows steer that hard, and an L1 regressor fits them loosely
    /// (results/issue37-probes/bends/). Drawn after the bend and braking shares. Call
    /// after `without_waiting`.
    pub fn with_steer_share(mut self, share: f64, from: u64) -> Loader {
        let rows = self.positions(|f, r| {
            let [_, _, _, speed, centre] = self.labels[f][r];
            speed >= crate::dataset::SETTING_OFF_SPEED && centre.abs() >= STEER_ROW_MIN
        });
        self.steering = Some((self.top_up(&rows, share), from, rows));
        self
    }

    /// Per branch, the probability of a draw from `rows` that brings their share of the
    /// branch's draws up to `share`; 0 where they are that common already, or absent.
    fn top_up(&self, rows: &[Vec<usize>], share: f64) -> [f64; 4] {
        [0, 1, 2, 3].map(|b| {
            let natural = rows[b].len() as f64 / self.index[b].len().max(1) as f64;
            if rows[b].is_empty() || natural >= share { 0.0 } else { (share - natural) / (1.0 - natural) }
        })
    }

    /// Steering rows per branch, when `with_steer_share` counted them.
    pub fn steer_rows(&self) -> Option<[usize; 4]> {
        self.steering.as_ref().map(|(_, _, rows)| [0, 1, 2, 3].map(|b| rows[b].len()))
    }

    /// Moving braking rows per branch, when `with_braking_share` counted them.
    pub fn braking_rows(&self) -> Option<[usize; 4]> {
        self.braking.as_ref().map(|(_, _, rows)| [0, 1, 2, 3].map(|b| rows[b].len()))
    }

    /// Bend rows per branch (follow, left, right, straight), when `with_bend_share`
    /// counted them.
    pub fn bend_rows(&self) -> Option<[usize; 4]> {
        self.bends.as_ref().map(|(_, _, rows)| [0, 1, 2, 3].map(|b| rows[b].len()))
    }

    /// Setting-off rows per branch (follow, left, right, straight), when
    /// `with_pull_away_share` counted them.
    #[cfg(test)]
    fn pull_away_rows(&self) -> Option<[usize; 4]> {
        self.pull_away.as_ref().map(|(_, off)| [0, 1, 2, 3].map(|b| off[b].len()))
    }

    /// Draws rows uniformly over all of them (the depth estimator: depth does not depend
    /// on the command).
    pub fn uniform(mut self) -> Loader {
        self.uniform = true;
        self
    }

    /// Restarts the sampling stream at (seed, iteration): a training run resumed at any
    /// iteration draws the same batches as one that never stopped.
    pub fn reseed(&mut self, seed: u64, iteration: u64) {
        self.rng = Rng::new(seed, 0x6c6f_6164_0000_0000 ^ iteration);
        self.iteration = iteration;
    }

    /// Rows per branch (follow, left, right, straight).
    pub fn rows_per_branch(&self) -> [usize; 4] {
        [0, 1, 2, 3].map(|b| self.index[b].len())
    }

    /// Branches with no rows: left out of the balance.
    pub fn missing_branches(&self) -> Vec<&'static str> {
        const NAMES: [&str; 4] = ["follow", "left", "right", "straight"];
        (0..4).filter(|&b| self.index[b].is_empty()).map(|b| NAMES[b]).collect()
    }

    fn file(&mut self, fi: u32) -> Result<&hdf5::File, DatasetError> {
        if !self.open.contains_key(&fi) {
            if self.open.len() >= OPEN_FILES {
                let k = *self.open.keys().next().expect("not empty");
                self.open.remove(&k);
            }
            let p = &self.files[fi as usize];
            self.open.insert(fi, hdf5::File::open(p).map_err(|e| fe(p, e))?);
        }
        Ok(&self.open[&fi])
    }

    /// Row `r`'s raw depth (`depth_m`, uint16 mm) as the fine channel. The active-depth
    /// post-processing runs here on the millimetre values, as the driver runs it on the
    /// camera's: the two can differ by one 4 cm step where a raw depth lies within half a
    /// millimetre of a step's edge.
    fn read_fine_depth(&mut self, fi: u32, r: u32) -> Result<Vec<f32>, DatasetError> {
        let p = self.files[fi as usize].clone();
        let f = self.file(fi)?;
        let d = f.dataset("depth_m").map_err(|e| fe(&p, format!("dataset 'depth_m': {e}")))?;
        let r = r as usize;
        let mm: Vec<u16> = d
            .read_slice::<u16, _, ndarray::Ix3>(ndarray::s![r..r + 1, .., ..])
            .map_err(|e| fe(&p, format!("reading 'depth_m' row {r}: {e}")))?
            .into_raw_vec_and_offset()
            .0;
        if mm.len() != H * W {
            return Err(DatasetError::Shape {
                path: p.display().to_string(),
                name: "depth_m".into(),
                found: vec![mm.len()],
                expected: vec![H * W],
            });
        }
        Ok(crate::sensors::depth::active_fine_channel_mm(&mm, W, H))
    }

    fn read_row(&mut self, fi: u32, r: u32, name: &str, px: usize) -> Result<Vec<u8>, DatasetError> {
        let p = self.files[fi as usize].clone();
        let f = self.file(fi)?;
        let d = f.dataset(name).map_err(|e| fe(&p, format!("dataset '{name}': {e}")))?;
        let r = r as usize;
        let v: Vec<u8> = if px == 3 {
            d.read_slice::<u8, _, ndarray::Ix4>(ndarray::s![r..r + 1, .., .., ..])
                .map_err(|e| fe(&p, format!("reading '{name}' row {r}: {e}")))?
                .into_raw_vec_and_offset()
                .0
        } else {
            d.read_slice::<u8, _, ndarray::Ix3>(ndarray::s![r..r + 1, .., ..])
                .map_err(|e| fe(&p, format!("reading '{name}' row {r}: {e}")))?
                .into_raw_vec_and_offset()
                .0
        };
        if v.len() != H * W * px {
            return Err(DatasetError::Shape {
                path: p.display().to_string(),
                name: name.into(),
                found: vec![v.len()],
                expected: vec![H * W * px],
            });
        }
        Ok(v)
    }

    /// A batch of `n` rows, balanced over the branches that have rows.
    pub fn batch(&mut self, n: usize) -> Result<Batch, DatasetError> {
        let present: Vec<usize> = (0..4).filter(|&b| !self.index[b].is_empty()).collect();
        let mut picks: Vec<(usize, u32, u32)> = Vec::with_capacity(n);
        let total: usize = self.index.iter().map(Vec::len).sum();
        for k in 0..n {
            let (b, i) = if self.uniform {
                let mut i = self.rng.below(total);
                let b = (0..4).find(|&b| {
                    let here = i < self.index[b].len();
                    if !here {
                        i -= self.index[b].len();
                    }
                    here
                });
                (b.expect("i < total"), i)
            } else {
                let b = present[k % present.len()];
                // The share's draw only when one is set: without it the stream (and every
                // batch of older configs) stays as it was.
                let bend = match &self.bends {
                    Some((share, from, rows)) if self.iteration >= *from && !rows[b].is_empty() && self.rng.unit() < *share => {
                        Some(rows[b][self.rng.below(rows[b].len())])
                    }
                    _ => None,
                };
                let drawn = bend
                    .or_else(|| top_up_draw(&mut self.rng, self.iteration, &self.braking, b))
                    .or_else(|| top_up_draw(&mut self.rng, self.iteration, &self.steering, b));
                match (drawn, &self.pull_away) {
                    (Some(i), _) => (b, i),
                    (None, Some((share, off))) if !off[b].is_empty() && self.rng.unit() < *share => {
                        (b, off[b][self.rng.below(off[b].len())])
                    }
                    _ => (b, self.rng.below(self.index[b].len())),
                }
            };
            let (fi, r) = self.index[b][i];
            picks.push((b, fi, r));
        }
        let (mut rgb, mut depth, mut fine, mut seg) = (vec![], vec![], vec![], vec![]);
        let (mut speed, mut targets, mut branch) = (vec![], vec![], vec![]);
        // Every branch's labels, when any file has them.
        let all_branches = self.branch_labels.iter().any(Option::is_some);
        let (mut branch_targets, mut branch_mask) = (vec![], vec![]);
        for &(b, fi, r) in &picks {
            if self.needs.rgb {
                rgb.extend(self.read_row(fi, r, "rgb", 3)?);
            }
            if self.needs.depth {
                depth.extend(self.read_row(fi, r, "depth", 1)?);
            }
            if self.needs.depth_fine {
                fine.extend(self.read_fine_depth(fi, r)?);
            }
            if self.needs.seg {
                seg.extend(self.read_row(fi, r, "seg", 1)?);
            }
            let l = self.labels[fi as usize][r as usize];
            targets.extend_from_slice(&l[..3]);
            speed.push(l[3]);
            branch.push(b as i64);
            if all_branches {
                let mut t = [0f32; 12];
                let mut m = [0f32; 4];
                if let Some(v) = &self.branch_labels[fi as usize] {
                    for k in 0..4 {
                        let x = &v[r as usize * 12 + k * 3..r as usize * 12 + k * 3 + 3];
                        if x.iter().all(|y| y.is_finite()) {
                            t[k * 3..k * 3 + 3].copy_from_slice(x);
                            m[k] = 1.0;
                        }
                    }
                }
                t[b * 3..b * 3 + 3].copy_from_slice(&l[..3]);
                m[b] = 1.0;
                branch_targets.extend_from_slice(&t);
                branch_mask.extend_from_slice(&m);
            }
        }
        let n = n as i64;
        let img = |v: Vec<u8>, c: i64| {
            if c == 3 {
                Tensor::from_slice(&v).view([n, H as i64, W as i64, 3])
            } else {
                Tensor::from_slice(&v).view([n, H as i64, W as i64])
            }
        };
        Ok(Batch {
            rgb: self.needs.rgb.then(|| img(rgb, 3)),
            depth: if self.needs.depth_fine {
                Some(Tensor::from_slice(&fine).view([n, H as i64, W as i64]))
            } else {
                self.needs.depth.then(|| img(depth, 1))
            },
            seg: self.needs.seg.then(|| img(seg, 1)),
            speed: Tensor::from_slice(&speed).view([n, 1]),
            targets: Tensor::from_slice(&targets).view([n, 3]).to_kind(Kind::Float),
            branch: Tensor::from_slice(&branch),
            branch_targets: all_branches.then(|| Tensor::from_slice(&branch_targets).view([n, 4, 3])),
            branch_mask: all_branches.then(|| Tensor::from_slice(&branch_mask).view([n, 4])),
        })
    }
}

/// Whether waiting row `row` of file `name` is among the `share` kept: its FNV-1a hash
/// as a fraction of 2^64.
fn kept_waiting(name: &str, row: u32, share: f64) -> bool {
    if share <= 0.0 {
        return false;
    }
    let h = crate::store::fnv_bytes(&[name.as_bytes(), &row.to_le_bytes()].concat());
    (h as f64) < share * u64::MAX as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Chunk, WAITING_SPEED};

    /// A fresh temporary folder for one test.
    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mjdrive-loader-{name}{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Edits the targets of every row of a written file in place: `edit(row, targets)`.
    fn edit_targets(p: &Path, edit: &dyn Fn(usize, &mut [f32])) {
        let f = hdf5::File::open_rw(p).unwrap();
        let t = f.dataset("targets").unwrap();
        let mut v: Vec<f32> = t.read_raw().unwrap();
        for (r, row) in v.chunks_exact_mut(TARGETS).enumerate() {
            edit(r, row);
        }
        t.write_raw(&v).unwrap();
    }

    /// Sets (speed, throttle, brake) of every row of a written file.
    fn relabel(p: &Path, label: &dyn Fn(usize) -> (f32, f32, f32)) {
        edit_targets(p, &|r, row| (row[col::SPEED], row[col::GAS], row[col::BRAKE]) = label(r));
    }

    /// A file of `n` rows: row r's image bytes are all r, its command `cmds[r % len]`.
    fn file(dir: &Path, name: &str, n: usize, cmds: &[f32]) -> PathBuf {
        let px = H * W;
        let mut c = Chunk::default();
        for r in 0..n {
            c.rgb.extend(std::iter::repeat_n(r as u8, px * 3));
            c.depth.extend(std::iter::repeat_n(r as u8, px));
            c.depth_m.extend(std::iter::repeat_n(0u16, px));
            c.seg.extend(std::iter::repeat_n((r % 5) as u8, px));
            let mut t = [0f32; TARGETS];
            t[col::STEER] = r as f32 / 100.0;
            t[col::SPEED] = 5.0;
            t[col::COMMAND] = cmds[r % cmds.len()];
            c.targets.extend_from_slice(&t);
            c.camera.push(0);
            c.trace.extend_from_slice(&[0, r as u32, 1]);
        }
        let p = dir.join(name);
        c.write(&p, "{}").unwrap();
        p
    }

    #[test]
    fn batches_are_balanced_over_the_branches_present_and_images_match_labels() {
        let d = scratch("");
        // Follow lane, right and straight; no left turns at all.
        let f = vec![file(&d, "data_00000_000.h5", 40, &[2.0, 2.0, 2.0, 4.0, 5.0]), file(&d, "data_00001_000.h5", 10, &[0.0, 5.0])];
        let mut l = Loader::open(&f, Needs { rgb: true, depth: true, ..Needs::default() }, 3).unwrap();
        assert_eq!(l.rows_per_branch(), [29, 0, 8, 13]);
        assert_eq!(l.missing_branches(), vec!["left"]);
        let b = l.batch(120).unwrap();
        let branches: Vec<i64> = Vec::try_from(&b.branch).unwrap();
        for k in [0, 2, 3] {
            assert_eq!(branches.iter().filter(|&&x| x == k).count(), 40, "branch {k}");
        }
        assert!(!branches.contains(&1));
        assert!(b.seg.is_none());
        let rgb = b.rgb.unwrap();
        assert_eq!(rgb.size(), vec![120, 88, 200, 3]);
        // Each row's image is the one its label came from: pixel value = row = 100 * steer.
        let steer: Vec<f32> = Vec::try_from(b.targets.select(1, 0)).unwrap();
        for (k, s) in steer.iter().enumerate() {
            let px = rgb.int64_value(&[k as i64, 10, 10, 1]);
            let dp = b.depth.as_ref().unwrap().int64_value(&[k as i64, 50, 150]);
            assert_eq!((px, dp), ((s * 100.0).round() as i64, (s * 100.0).round() as i64), "row {k}");
        }
        // Seeded: the same seed gives the same batch.
        let mut a = Loader::open(&f, Needs { seg: true, ..Needs::default() }, 9).unwrap();
        let mut c = Loader::open(&f, Needs { seg: true, ..Needs::default() }, 9).unwrap();
        assert!(a.batch(16).unwrap().targets.equal(&c.batch(16).unwrap().targets));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn rows_with_every_branchs_labels_supervise_each_one_and_other_rows_their_command_only() {
        let d = scratch("branches-");
        let plain = file(&d, "data_00000_000.h5", 6, &[2.0]);
        // An on-policy file: commanded left (3); left and straight labelled, the others NaN.
        let rich = d.join("data_00001_000.h5");
        let mut c = Chunk::read(&file(&d, "tmp.h5", 6, &[3.0])).unwrap();
        for r in 0..6 {
            let mut b = [f32::NAN; 12];
            b[3..6].copy_from_slice(&[c.target(r, col::STEER), 0.0, 0.0]);
            b[9..12].copy_from_slice(&[0.5, 0.25, 0.0]);
            c.branches.extend_from_slice(&b);
        }
        c.write(&rich, "{}").unwrap();
        let mut l = Loader::open(&[plain.clone(), rich], Needs::default(), 1).unwrap();
        let b = l.batch(8).unwrap();
        let (mask, t) = (b.branch_mask.unwrap(), b.branch_targets.unwrap());
        let branch: Vec<i64> = Vec::try_from(&b.branch).unwrap();
        for (i, &k) in branch.iter().enumerate() {
            let m: Vec<f32> = Vec::try_from(mask.get(i as i64)).unwrap();
            if k == 0 {
                assert_eq!(m, vec![1.0, 0.0, 0.0, 0.0], "a row without them: its command only");
            } else {
                assert_eq!(m, vec![0.0, 1.0, 0.0, 1.0]);
                let straight: Vec<f32> = Vec::try_from(t.get(i as i64).get(3)).unwrap();
                assert_eq!(straight, vec![0.5, 0.25, 0.0]);
            }
        }
        // Data without them give no branch tensors (training's loss as before).
        assert!(Loader::open(&[plain], Needs::default(), 1).unwrap().batch(4).unwrap().branch_mask.is_none());
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn skip_waiting_leaves_out_standstill_braking_rows_only() {
        let d = scratch("wait-");
        let p = file(&d, "data_00000_000.h5", 12, &[2.0]);
        // Rows 0-3 wait (standing, braking), 4-5 pull away (standing, throttle), 6-7
        // brake while moving, the rest cruise.
        relabel(&p, &|r| match r {
            0..=3 => (0.02, 0.0, 1.0),
            4..=5 => (0.0, 0.8, 0.0),
            6..=7 => (4.0, 0.0, 1.0),
            _ => (8.0, 0.3, 0.0),
        });
        let all = Loader::open(std::slice::from_ref(&p), Needs::default(), 0).unwrap();
        assert_eq!(all.rows_per_branch(), [12, 0, 0, 0]);
        let mut kept = all.without_waiting(0.0).unwrap();
        assert_eq!(kept.rows_per_branch(), [8, 0, 0, 0]);
        let b = kept.batch(200).unwrap();
        let s: Vec<f32> = Vec::try_from(b.speed.view([-1])).unwrap();
        let brake: Vec<f32> = Vec::try_from(b.targets.select(1, 2)).unwrap();
        assert!(s.iter().zip(&brake).all(|(&v, &k)| !(v < WAITING_SPEED && k > 0.0)), "a waiting row was drawn");
        assert!(s.iter().any(|&v| v < WAITING_SPEED), "the pull-away rows stay");
        // A dataset of waiting only has nothing left: an error naming the file.
        let only = file(&d, "data_00001_000.h5", 3, &[2.0]);
        relabel(&only, &|_| (0.0, 0.0, 1.0));
        let e = Loader::open(std::slice::from_ref(&only), Needs::default(), 0)
            .unwrap()
            .without_waiting(0.0)
            .err()
            .expect("refused")
            .to_string();
        assert!(e.contains("data_00001_000.h5") && e.contains("skip_waiting"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_share_of_the_waiting_rows_stays_and_the_same_rows_every_time() {
        let d = scratch("share-");
        // 200 rows, all waiting (standing, braking).
        let p = file(&d, "data_00000_000.h5", 200, &[2.0]);
        relabel(&p, &|_| (0.0, 0.0, 1.0));
        let open = || Loader::open(std::slice::from_ref(&p), Needs::default(), 0).unwrap();
        let quarter = open().without_waiting(0.25).unwrap().rows_per_branch()[0];
        assert!((30..=70).contains(&quarter), "{quarter} of 200 waiting rows kept at a share of 0.25");
        assert_eq!(open().without_waiting(0.25).unwrap().index, open().without_waiting(0.25).unwrap().index);
        assert_eq!(open().without_waiting(1.0).unwrap().rows_per_branch()[0], 200);
        assert!(open().without_waiting(0.0).is_err(), "none kept: nothing to train on");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_pull_away_share_of_each_branchs_draws_sets_off() {
        let d = scratch("pull-away-");
        // Follow lane (even rows) and straight on (odd rows). Rows 0-5 set off, rows 6-7
        // brake at 1 m/s, the other 192 cruise.
        let p = file(&d, "data_00000_000.h5", 200, &[2.0, 5.0]);
        relabel(&p, &|r| match r {
            0..=5 => (r as f32 * 0.3, 1.0, 0.0),
            6..=7 => (1.0, 0.0, 0.5),
            _ => (8.0, 0.3, 0.0),
        });
        let open = || Loader::open(std::slice::from_ref(&p), Needs::default(), 4).unwrap();
        let slow = |l: &mut Loader| -> [usize; 2] {
            let b = l.batch(4000).unwrap();
            let (s, k): (Vec<f32>, Vec<i64>) = (Vec::try_from(b.speed.view([-1])).unwrap(), Vec::try_from(&b.branch).unwrap());
            [0, 3].map(|br| s.iter().zip(&k).filter(|&(&v, &x)| x == br && v < crate::dataset::SETTING_OFF_SPEED).count())
        };
        let mut shared = open().with_pull_away_share(0.25);
        assert_eq!(shared.pull_away_rows(), Some([3, 0, 0, 3]));
        assert_eq!(open().pull_away_rows(), None);
        // 2,000 draws a branch: 25% of them set off, plus the 4 slow rows of 100 (3 set
        // off, 1 brakes) that the plain draw finds 4% of the time.
        let [follow, straight] = slow(&mut shared);
        assert!((500..=650).contains(&straight) && (500..=700).contains(&follow), "{follow} {straight} of 2000");
        let [follow, straight] = slow(&mut open());
        assert!(follow < 150 && straight < 150, "without the share: {follow} {straight} of 2000");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_bend_share_of_the_follow_lane_draws_comes_from_rows_before_a_corner() {
        let d = scratch("bends-");
        let town = crate::town::Town::resolve("town1").unwrap();
        let net = &town.network;
        let corner = (0..net.lanes.len()).find(|&l| crate::plan::is_corner(net, l)).unwrap();
        let from = net.lanes[corner].prev[0];
        let (at, dir) = crate::town::geom::point_at(&net.lanes[from].pts, net.lanes[from].length - 20.0);
        // 200 follow-lane rows: rows 0-9 20 m before a corner, the rest off the lane graph.
        let p = file(&d, "data_00000_000.h5", 200, &[2.0]);
        edit_targets(&p, &|r, row| {
            let (x, y) = if r < 10 { (at.x, at.y) } else { (-1e4, -1e4) };
            (row[col::POS_X], row[col::POS_Y]) = (x as f32, y as f32);
            (row[col::ORIENT_X], row[col::ORIENT_X + 1]) = (dir.x as f32, dir.y as f32);
        });
        let open = || Loader::open(std::slice::from_ref(&p), Needs::default(), 5).unwrap();
        // No collect.json: the folder does not say its town, so no row is a bend row.
        assert_eq!(open().with_bend_share(0.5, 0).unwrap().bend_rows(), Some([0, 0, 0, 0]));
        std::fs::write(d.join("collect.json"), r#"{"town": "town1"}"#).unwrap();
        let mut shared = open().with_bend_share(0.5, 0).unwrap();
        assert_eq!(shared.bend_rows(), Some([10, 0, 0, 0]));
        // `dataset stats` counts the same frames.
        let stats = crate::dataset::stats(&d).unwrap();
        assert_eq!((stats.bend_frames, stats.bend_share_of_follow), (Some(10), Some(0.05)));
        // The bend rows carry steer labels below 0.1 (row / 100).
        let bends = |l: &mut Loader| {
            Vec::<f32>::try_from(l.batch(2000).unwrap().targets.select(1, 0)).unwrap().iter().filter(|&&s| s < 0.1).count()
        };
        let (with, without) = (bends(&mut shared), bends(&mut open()));
        // Half the draws plus 5% of the other half; 5% without the share.
        assert!((950..=1150).contains(&with), "{with} of 2000 with a share of 0.5");
        assert!(without < 160, "{without} of 2000 without the share");
        // From iteration 100 on: the batches before it draw as without the share.
        let mut later = open().with_bend_share(0.5, 100).unwrap();
        later.reseed(5, 99);
        let before = bends(&mut later);
        later.reseed(5, 100);
        let after = bends(&mut later);
        assert!(before < 160 && (950..=1150).contains(&after), "{before} before iteration 100, {after} from it");
        std::fs::write(d.join("collect.json"), r#"{"town": "no-such-town"}"#).unwrap();
        let e = open().with_bend_share(0.5, 0).err().expect("an unknown town is refused").to_string();
        assert!(e.contains("collect.json") && e.contains("no-such-town"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_braking_share_tops_up_the_branches_that_brake_less_and_leaves_the_others() {
        let d = scratch("braking-");
        // Follow lane (even rows) brakes at 8 m/s in rows 0-9 (5 of its 100); straight on
        // (odd rows) in rows 1 mod 4 and rows 3 and 7 (52 of 100). The rest cruise.
        let p = file(&d, "data_00000_000.h5", 200, &[2.0, 5.0]);
        relabel(&p, &|r| if r < 10 || (r % 2 == 1 && r % 4 == 1) { (8.0, 0.0, 0.5) } else { (8.0, 0.3, 0.0) });
        let open = || Loader::open(std::slice::from_ref(&p), Needs::default(), 6).unwrap();
        let braking = |l: &mut Loader| -> [usize; 2] {
            let b = l.batch(4000).unwrap();
            let (t, k): (Vec<f32>, Vec<i64>) = (Vec::try_from(b.targets.select(1, 2)).unwrap(), Vec::try_from(&b.branch).unwrap());
            [0, 3].map(|br| t.iter().zip(&k).filter(|&(&x, &y)| y == br && x > 0.1).count())
        };
        let mut shared = open().with_braking_share(0.3, 0);
        assert_eq!(shared.braking_rows(), Some([5, 0, 0, 52]));
        let [follow, straight] = braking(&mut shared);
        // Of 2,000 draws a branch: follow lane topped up to 30%, straight on left at 50%.
        assert!((520..=680).contains(&follow) && (900..=1100).contains(&straight), "{follow} {straight} of 2000");
        let [follow, straight] = braking(&mut open());
        assert!(follow < 160 && (900..=1100).contains(&straight), "without the share: {follow} {straight} of 2000");
        // Standing rows never count as braking rows.
        relabel(&p, &|_| (0.0, 0.0, 1.0));
        assert_eq!(open().with_braking_share(0.3, 0).braking_rows(), Some([0, 0, 0, 0]));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn a_steer_share_tops_up_the_branches_with_frames_that_steer_hard_judged_by_the_centre_camera() {
        let d = scratch("steering-");
        // Follow lane (even rows) at 8 m/s: rows 0-8 steer 0.3 (5 rows); row 10 is a left
        // camera on a straight (its label is the side correction alone, 0.21 at 8 m/s),
        // row 12 a right camera in a corner (centre -0.3), row 14 steers 0.5 at 1 m/s.
        // Straight on (odd rows): rows 1 mod 4 steer -0.25 (50 of 100).
        let p = file(&d, "data_00000_000.h5", 200, &[2.0, 5.0]);
        let delta = crate::dataset::side_correction(8.0) as f32;
        assert!(delta > STEER_ROW_MIN, "the side correction alone passes the threshold: {delta}");
        edit_targets(&p, &|r, row| {
            let (steer, camera, speed) = match r {
                0..=8 if r % 2 == 0 => (0.3, 0.0, 8.0),
                10 => (delta, 1.0, 8.0),
                12 => (-0.3 - delta, 2.0, 8.0),
                14 => (0.5, 0.0, 1.0),
                _ if r % 4 == 1 => (-0.25, 0.0, 8.0),
                _ => (0.0, 0.0, 8.0),
            };
            (row[col::STEER], row[col::CAMERA], row[col::SPEED], row[col::GAS]) = (steer, camera, speed, 0.3);
        });
        let open = || Loader::open(std::slice::from_ref(&p), Needs::default(), 8).unwrap();
        let steering = |l: &mut Loader| -> [usize; 2] {
            let b = l.batch(4000).unwrap();
            let (t, k): (Vec<f32>, Vec<i64>) = (Vec::try_from(b.targets.select(1, 0)).unwrap(), Vec::try_from(&b.branch).unwrap());
            [0, 3].map(|br| t.iter().zip(&k).filter(|&(&s, &y)| y == br && s.abs() >= 0.25 && s != 0.5).count())
        };
        let mut shared = open().with_steer_share(0.3, 0);
        assert_eq!(shared.steer_rows(), Some([6, 0, 0, 50]));
        let [follow, straight] = steering(&mut shared);
        // Of 2,000 draws a branch: follow lane topped up to 30% (6% natural), straight
        // on left at its 50%.
        assert!((520..=680).contains(&follow) && (900..=1100).contains(&straight), "{follow} {straight} of 2000");
        let [follow, straight] = steering(&mut open());
        assert!(follow < 180 && (900..=1100).contains(&straight), "without the share: {follow} {straight} of 2000");
        // From iteration 100 on: the batches before it draw as without the share.
        let mut later = open().with_steer_share(0.3, 100);
        later.reseed(8, 99);
        let [before, _] = steering(&mut later);
        later.reseed(8, 100);
        let [after, _] = steering(&mut later);
        assert!(before < 180 && (520..=680).contains(&after), "{before} before iteration 100, {after} from it");
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn an_unreadable_file_is_an_error_naming_it() {
        let d = scratch("bad-");
        let p = d.join("data_00000_000.h5");
        std::fs::write(&p, b"garbage").unwrap();
        let e = Loader::open(&[p], Needs::default(), 0).err().expect("refused").to_string();
        assert!(e.contains("data_00000_000.h5"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }
}
