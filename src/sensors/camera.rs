//! Camera mounts and projections. The protocol's camera: 2.0 m forward, 1.4 m up, pitched
//! 15 degrees down, 100 degrees horizontal field of view on an 800x600 image; the side
//! cameras are the same, yawed 30 degrees left and right.

use serde::Serialize;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraMount {
    pub name: String,
    /// Position in the car frame (m): x forward, y left, z up from the ground-level origin.
    pub pos: [f64; 3],
    pub pitch_down_deg: f64,
    /// Yaw (degrees, counter-clockwise: positive looks left).
    pub yaw_deg: f64,
    /// Horizontal field of view of the full 4:3 image (degrees).
    pub hfov_deg: f64,
}

/// Full image size of the protocol's camera.
pub const FULL_W: u32 = 800;
pub const FULL_H: u32 = 600;
/// The CIL crop: rows [CROP_TOP, CROP_BOTTOM) of the full image, resized to NET_W x NET_H.
pub const CROP_TOP: u32 = 115;
pub const CROP_BOTTOM: u32 = 510;
pub const NET_W: u32 = 200;
pub const NET_H: u32 = 88;

impl CameraMount {
    pub fn protocol(name: &str, yaw_deg: f64) -> CameraMount {
        CameraMount { name: name.to_string(), pos: [2.0, 0.0, 1.4], pitch_down_deg: 15.0, yaw_deg, hfov_deg: 100.0 }
    }

    /// Centre, left (+30 degrees), right (-30 degrees).
    pub fn protocol_set() -> Vec<CameraMount> {
        vec![CameraMount::protocol("center", 0.0), CameraMount::protocol("left", 30.0), CameraMount::protocol("right", -30.0)]
    }

    /// MuJoCo's `fovy` (vertical, degrees) for the 4:3 full image.
    pub fn fovy_deg(&self) -> f64 {
        2.0 * ((self.hfov_deg.to_radians() / 2.0).tan() * FULL_H as f64 / FULL_W as f64).atan().to_degrees()
    }

    /// The `<camera>` element for the car body. MuJoCo cameras look along their -z axis
    /// with +y up; `xyaxes` gives the camera's x (right) and y (up) in the car frame.
    pub fn mjcf(&self) -> String {
        let (p, y) = (self.pitch_down_deg.to_radians(), self.yaw_deg.to_radians());
        let (cy, sy) = (y.cos(), y.sin());
        // Un-yawed: right = (0, -1, 0), up = (sin p, 0, cos p); then rotate about z by yaw.
        let right = [sy, -cy, 0.0];
        let up = [p.sin() * cy, p.sin() * sy, p.cos()];
        format!(
            "<camera name=\"cam_{}\" pos=\"{} {} {}\" xyaxes=\"{:.6} {:.6} {:.6} {:.6} {:.6} {:.6}\" fovy=\"{:.6}\"/>",
            self.name,
            self.pos[0],
            self.pos[1],
            self.pos[2],
            right[0],
            right[1],
            right[2],
            up[0],
            up[1],
            up[2],
            self.fovy_deg()
        )
    }
}

/// The vertical extent of the CIL crop in tangent units (y up): (top, bottom).
pub fn crop_tangents(m: &CameraMount) -> (f64, f64) {
    let vt = (m.fovy_deg().to_radians() / 2.0).tan();
    let half = FULL_H as f64 / 2.0;
    ((half - CROP_TOP as f64) / half * vt, (half - CROP_BOTTOM as f64) / half * vt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fovy_of_a_100_degree_4_3_camera() {
        let m = CameraMount::protocol("c", 0.0);
        // 2 atan(tan(50 deg) * 3/4) = 83.58 degrees.
        assert!((m.fovy_deg() - 83.58).abs() < 0.01, "{}", m.fovy_deg());
        let (t, b) = crop_tangents(&m);
        assert!(t > 0.0 && b < 0.0 && b.abs() > t, "the crop is below the image centre");
    }
}
