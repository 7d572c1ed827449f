//! Learning: the CIL networks of the paper (protocol sections 8 and 9) in tch. The
//! variants are data (`Variant`: which inputs feed which perception tower, and where the
//! towers are fused), built by one network definition (`net`); balanced batches from
//! datasets (`data`); training with resumable checkpoints (`train`); the monocular depth
//! estimator behind the estimated-depth drivers (`depth`); and the offline scoring of a
//! trained model against the expert's labels (`offline`).

pub mod data;
pub mod depth;
pub mod fit;
pub mod model;
pub mod net;
pub mod offline;
pub mod script;
pub mod train;

/// What trained a model folder, told from its `model.json`: a CIL driver (`bench
/// train`, a `variant`) or a depth estimator (`bench train-depth`, an `arch`). Lets a
/// command given the wrong kind say so instead of naming a missing field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FolderKind {
    Cil,
    Depth,
}

/// The kind of the `model.json` text (None: neither, or not JSON).
pub fn folder_kind(model_json: &[u8]) -> Option<FolderKind> {
    let v: serde_json::Value = serde_json::from_slice(model_json).ok()?;
    match (v.get("variant").is_some(), v.get("arch").is_some()) {
        (true, false) => Some(FolderKind::Cil),
        (false, true) => Some(FolderKind::Depth),
        _ => None,
    }
}
