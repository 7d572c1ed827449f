//! Sensors: camera mounts, the headless OSMesa GL context, MuJoCo offscreen rendering of
//! RGB, depth and segmentation, the 200x88 network view, and active-depth processing.

pub mod camera;
pub mod depth;
pub mod gl;
pub mod render;
pub mod seg;
pub mod png;
