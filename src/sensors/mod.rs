//! Sensors: camera mounts, the headless OSMesa GL context, MuJoCo offscreen rendering of
//! RGB, depth and segmentation, the 200x88 network view, and active-depth processing.

pub mod camera;
pub mod depth;
pub mod gl;
pub mod png;
pub mod render;
pub mod rig;
pub mod seg;

/// The MJCF geom group of weather effects (rain streaks): drawn in RGB, left out of
/// segmentation, since they are not objects.
pub const WEATHER_GROUP: u32 = 2;

/// The MJCF geom group of the ego car's visible geoms (`mjcf/vehicle.xml`): never drawn
/// by the cameras, in any view or in segmentation; the car still collides.
pub const EGO_GROUP: u32 = 4;
