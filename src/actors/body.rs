//! A body on the town's plane: an actor's pose, extent and speed, as the expert, the
//! traffic and the metrics see it.

use crate::town::geom::V2;

/// Half length and half width of an NPC car (m).
pub const NPC_HALF_LEN: f64 = 2.2;
pub const NPC_HALF_WID: f64 = 0.9;
/// A walker's radius (m).
pub const WALKER_RADIUS: f64 = 0.3;

/// A moving thing seen from above: a box (cars) or a disc (walkers) with a speed along
/// its heading.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Body2 {
    pub pos: V2,
    pub yaw: f64,
    pub speed: f64,
    pub half_len: f64,
    pub half_wid: f64,
}

impl Body2 {
    pub fn car(pos: V2, yaw: f64, speed: f64) -> Body2 {
        Body2 { pos, yaw, speed, half_len: NPC_HALF_LEN, half_wid: NPC_HALF_WID }
    }
    pub fn walker(pos: V2, yaw: f64, speed: f64) -> Body2 {
        let r = WALKER_RADIUS;
        Body2 { pos, yaw, speed, half_len: r, half_wid: r }
    }
    pub fn dir(&self) -> V2 {
        V2::from_angle(self.yaw)
    }
    pub fn velocity(&self) -> V2 {
        self.dir() * self.speed
    }
    /// Is `q` inside the body grown by `mx` along and `my` across it?
    pub fn covers(&self, q: V2, mx: f64, my: f64) -> bool {
        let d = q - self.pos;
        let f = self.dir();
        d.dot(f).abs() <= self.half_len + mx && d.cross(f).abs() <= self.half_wid + my
    }
}
