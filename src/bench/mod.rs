//! The benchmark: episodes (one start, one goal, one agent) and, built on them, the
//! CoRL 2017 suite runner, metrics and reports.

pub mod bar;
pub mod drive;
pub mod lockstep;
pub mod plot;
pub mod pool;
pub mod record;
pub mod report;
pub mod runner;
pub mod select;
pub mod suite;
