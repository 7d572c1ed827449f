//! Sensor rigs: what a driver sees. A rig names cameras of the protocol's set and the
//! images wanted from each, at the 200x88 network view; the episode renders exactly the
//! union of the driver's rig and whatever a recorder asks for, once per frame, and
//! computes active depth once.

use super::camera::{CameraMount, NET_H, NET_W};
use super::render::{Images, Want};

/// Kinds of image a rig can ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct ImageKinds {
    #[serde(default)]
    pub rgb: bool,
    /// The protocol's post-processed depth (1-100 m, 4 cm, inpainted, median) as the
    /// 0..255 network channel.
    #[serde(default)]
    pub active_depth: bool,
    /// Raw depth along the camera axis (m).
    #[serde(default)]
    pub depth: bool,
    /// The five segmentation classes.
    #[serde(default)]
    pub seg: bool,
}

impl ImageKinds {
    pub const NONE: ImageKinds = ImageKinds { rgb: false, active_depth: false, depth: false, seg: false };
    pub const ALL: ImageKinds = ImageKinds { rgb: true, active_depth: true, depth: true, seg: true };

    pub fn any(self) -> bool {
        self.rgb || self.active_depth || self.depth || self.seg
    }

    pub fn union(self, o: ImageKinds) -> ImageKinds {
        ImageKinds {
            rgb: self.rgb || o.rgb,
            active_depth: self.active_depth || o.active_depth,
            depth: self.depth || o.depth,
            seg: self.seg || o.seg,
        }
    }

    /// What the renderer must produce for these kinds.
    pub fn want(self) -> Want {
        Want { rgb: self.rgb, depth: self.depth || self.active_depth, seg: self.seg }
    }

    /// Parses "rgb,active_depth" (also "depth", "seg"); errors name the bad entry.
    pub fn parse(s: &str) -> Result<ImageKinds, String> {
        let mut k = ImageKinds::NONE;
        for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            match part {
                "rgb" => k.rgb = true,
                "active_depth" => k.active_depth = true,
                "depth" => k.depth = true,
                // Computed from the raw depth by the driver (`stacked_images`).
                "active_depth_fine" => k.depth = true,
                "seg" => k.seg = true,
                x => return Err(format!("unknown image kind '{x}' (rgb, active_depth, active_depth_fine, depth, seg)")),
            }
        }
        Ok(k)
    }
}

/// Cameras (by protocol name: center, left, right) and images at the network view.
#[derive(Debug, Clone, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub struct Rig {
    pub cameras: Vec<String>,
    pub images: ImageKinds,
}

#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("unknown camera '{0}' (center, left, right)")]
    UnknownCamera(String),
    #[error("camera '{camera}' is not in this world (it has: {have}); build the world with the rig's cameras")]
    NotInWorld { camera: String, have: String },
    #[error("the rig asks for images but no renderer was given")]
    NoRenderer,
}

impl Rig {
    /// Sees nothing: the privileged expert, replays.
    pub fn none() -> Rig {
        Rig::default()
    }

    /// The CIL drivers' rig: the centre camera only.
    pub fn centre(images: ImageKinds) -> Rig {
        Rig { cameras: vec!["center".into()], images }
    }

    /// All three protocol cameras (dataset collection).
    pub fn protocol(images: ImageKinds) -> Rig {
        Rig { cameras: CameraMount::protocol_set().into_iter().map(|m| m.name).collect(), images }
    }

    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty() || !self.images.any()
    }

    /// Both rigs' cameras (in protocol order) and images.
    pub fn union(&self, o: &Rig) -> Rig {
        if self.is_empty() {
            return o.clone();
        }
        if o.is_empty() {
            return self.clone();
        }
        let cameras =
            CameraMount::protocol_set().into_iter().map(|m| m.name).filter(|n| self.cameras.contains(n) || o.cameras.contains(n)).collect();
        Rig { cameras, images: self.images.union(o.images) }
    }

    /// The mounts of the rig's cameras, for building a world that can serve it.
    pub fn mounts(&self) -> Result<Vec<CameraMount>, RigError> {
        if self.is_empty() {
            return Ok(vec![]);
        }
        let all = CameraMount::protocol_set();
        self.cameras.iter().map(|n| all.iter().find(|m| &m.name == n).cloned().ok_or_else(|| RigError::UnknownCamera(n.clone()))).collect()
    }

    /// Indices of the rig's cameras among a world's cameras.
    pub fn indices(&self, world_cameras: &[CameraMount]) -> Result<Vec<usize>, RigError> {
        if self.is_empty() {
            return Ok(vec![]);
        }
        self.cameras
            .iter()
            .map(|n| {
                world_cameras.iter().position(|m| &m.name == n).ok_or_else(|| RigError::NotInWorld {
                    camera: n.clone(),
                    have: if world_cameras.is_empty() {
                        "none".into()
                    } else {
                        world_cameras.iter().map(|m| m.name.as_str()).collect::<Vec<_>>().join(", ")
                    },
                })
            })
            .collect()
    }
}

/// One camera's images of a frame at the network view (200x88).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraImages {
    pub camera: String,
    /// RGB, raw depth (m) and classes as rendered; empty where not asked for.
    pub images: Images,
    /// Active depth as the 0..255 channel; empty where not asked for.
    pub active_depth: Vec<u8>,
}

impl CameraImages {
    pub const W: usize = NET_W as usize;
    pub const H: usize = NET_H as usize;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unions_keep_protocol_order_and_every_kind() {
        let a = Rig { cameras: vec!["right".into()], images: ImageKinds { seg: true, ..ImageKinds::NONE } };
        let b = Rig::centre(ImageKinds { rgb: true, active_depth: true, ..ImageKinds::NONE });
        let u = a.union(&b);
        assert_eq!(u.cameras, vec!["center".to_string(), "right".to_string()]);
        assert_eq!(u.images, ImageKinds { rgb: true, active_depth: true, depth: false, seg: true });
        assert_eq!(Rig::none().union(&b), b);
        assert!(u.images.want().depth, "active depth needs the raw depth");
    }

    #[test]
    fn a_rig_that_cannot_be_served_is_an_error_naming_the_camera() {
        let r = Rig { cameras: vec!["roof".into()], images: ImageKinds::ALL };
        assert!(r.mounts().unwrap_err().to_string().contains("'roof'"));
        let c = Rig::centre(ImageKinds::ALL);
        let e = c.indices(&[]).unwrap_err().to_string();
        assert!(e.contains("'center'") && e.contains("none"), "{e}");
        assert_eq!(c.indices(&CameraMount::protocol_set()).unwrap(), vec![0]);
        assert!(ImageKinds::parse("rgb,lidar").unwrap_err().contains("'lidar'"));
    }
}
