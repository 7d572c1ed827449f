//! The paper's five segmentation classes and the geom-to-class table. Classes come from
//! geom name prefixes, which the town and vehicle models assign (see `town::mjcf`).

use mujoco_rs::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[repr(u8)]
pub enum SegClass {
    Road = 0,
    /// Lane markings and sidewalks (with their kerbs).
    LaneLimit = 1,
    Vehicle = 2,
    Pedestrian = 3,
    /// Everything else: buildings, vegetation, poles, ground, sky.
    Other = 4,
}

pub const NUM_CLASSES: usize = 5;

/// Colours for viewing segmentation (indexed by class id).
pub const PALETTE: [[u8; 3]; NUM_CLASSES] = [[128, 64, 128], [244, 220, 40], [0, 0, 230], [220, 20, 60], [70, 70, 70]];

pub fn class_of_name(name: &str) -> SegClass {
    if name.starts_with("road_") {
        SegClass::Road
    } else if name.starts_with("mark_") || name.starts_with("walk_") || name.starts_with("curb_") {
        SegClass::LaneLimit
    } else if name.starts_with("ego_") || name.starts_with("npc_") {
        SegClass::Vehicle
    } else if name.starts_with("ped_") {
        SegClass::Pedestrian
    } else {
        SegClass::Other
    }
}

/// Class of every geom of `model`. Unnamed geoms take the class of their body's name
/// (the ego car's wheels are unnamed geoms of `ego_wheel_*` bodies).
pub fn class_table(model: &MjModel) -> Vec<SegClass> {
    let ngeom = model.ffi().ngeom as usize;
    let bodies = model.geom_bodyid();
    (0..ngeom)
        .map(|g| match model.id_to_name(MjtObjBase::mjOBJ_GEOM, g) {
            Some(n) if !n.is_empty() => class_of_name(n),
            _ => model.id_to_name(MjtObjBase::mjOBJ_BODY, bodies[g] as usize).map(class_of_name).unwrap_or(SegClass::Other),
        })
        .collect()
}
