//! Learning: the CIL networks of the paper (protocol sections 8 and 9) in tch. The
//! variants are data (`Variant`: which inputs feed which perception tower, and where the
//! towers are fused), built by one network definition (`net`); balanced batches from
//! datasets (`data`); training with resumable checkpoints (`train`); the monocular depth
//! estimator behind the estimated-depth drivers (`depth`); and the offline scoring of a
//! trained model against the expert's labels (`offline`).

pub mod data;
pub mod depth;
pub mod net;
pub mod offline;
pub mod train;

