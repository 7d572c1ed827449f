//! Drivers. Every driver, privileged or learned, sees an `Observation` and returns a
//! `Control`; the same episode loop runs any of them.

pub mod expert;
pub mod noise;

use crate::plan::{Command, RouteTracker};
use crate::sensors::render::Images;
use crate::world::{Control, Measurements, World};

/// What a driver sees each frame. `world` and `route` are privileged: only the expert
/// may read them.
pub struct Observation<'a> {
    pub measurements: &'a Measurements,
    pub command: Command,
    /// One image set per camera of the world, when the agent asked for images.
    pub images: Option<&'a [Images]>,
    pub world: &'a World,
    pub route: &'a RouteTracker,
}

pub trait Agent {
    /// A short name for logs and results ("expert", "cil:PATH").
    fn name(&self) -> String;
    /// Called before each episode.
    fn reset(&mut self) {}
    fn act(&mut self, obs: &Observation) -> Control;
    /// Whether `act` needs camera images (the episode loop renders only then).
    fn needs_images(&self) -> bool {
        false
    }
    /// Junction connectors this driver has claimed for the next step (the expert takes
    /// part in the traffic's junction rule; see `actors::vehicles`).
    fn claims(&self) -> Vec<usize> {
        vec![]
    }
    /// For drivers that perturb another's control (noise injection): the unperturbed
    /// control of the last `act` and whether a perturbation was on. Datasets store the
    /// clean control as the label while the perturbed one drives.
    fn label(&self) -> Option<Label> {
        None
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Label {
    pub clean: Control,
    pub noise: bool,
}
