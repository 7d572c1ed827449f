//! mjdrive: a headless, reproducible closed-loop driving benchmark on MuJoCo.
//!
//! Data flows one way: `town` (file -> road network -> MJCF) -> `sim` (MuJoCo models)
//! -> later stages (world, sensors, agents, benchmark). See README.md for the map.

pub mod actors;
pub mod agents;
pub mod bench;
pub mod chart;
pub mod collect;
pub mod dagger;
pub mod dataset;
pub mod episode;
pub mod experiment;
pub mod learn;
pub mod perf;
pub mod plan;
pub mod provenance;
pub mod rng;
pub mod sensors;
pub mod sim;
pub mod store;
pub mod town;
pub mod world;
