//! The DAgger mixture policy (Ross et al., 2011) of `bench dagger`'s rounds: at every
//! frame the privileged expert computes its control for the state the car is in, and
//! that control is the frame's label; the control applied is the expert's with
//! probability beta and the learner's otherwise. With beta 0 the learner drives alone
//! and the expert only labels what the learner makes it see: the states off the lane
//! centre, over the centre line and past a missed turn that expert driving never shows.
//!
//! The expert acts every frame, whoever drives, so its controller state follows the
//! car; the learner is asked only on the frames it drives (a CIL driver keeps no state
//! between frames) and sees no privileged input. The draw is seeded per episode and
//! taken once per frame, so an episode's log depends on its seed and the weights alone.

use super::{Agent, AgentError, Label, Observation};
use crate::rng::Rng;
use crate::sensors::rig::Rig;
use crate::world::Control;

pub struct Mixture<E: Agent, L: Agent> {
    pub expert: E,
    pub learner: L,
    /// Probability that the expert's control is applied at a frame.
    pub beta: f64,
    /// Label every branch the expert can tell (`Agent::branch_labels`), not only the
    /// commanded one.
    pub all_branches: bool,
    rng: Rng,
    last: Option<Label>,
}

impl<E: Agent, L: Agent> Mixture<E, L> {
    pub fn new(expert: E, learner: L, beta: f64, seed: u64) -> Mixture<E, L> {
        Mixture { expert, learner, beta, all_branches: false, rng: Rng::new(seed, 0x006d_6978_7475_7265), last: None }
    }

    pub fn with_all_branches(mut self, on: bool) -> Mixture<E, L> {
        self.all_branches = on;
        self
    }
}

impl<E: Agent, L: Agent> Agent for Mixture<E, L> {
    fn name(&self) -> String {
        format!("{} (beta {} of {})", self.learner.name(), self.beta, self.expert.name())
    }
    fn rig(&self) -> Rig {
        self.learner.rig().union(&self.expert.rig())
    }
    fn privileged(&self) -> bool {
        true
    }
    fn reset(&mut self) {
        self.expert.reset();
        self.learner.reset();
        self.last = None;
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        // Before the expert acts: each branch's control from the state it is in now.
        let mut branches = if self.all_branches { self.expert.branch_labels(obs) } else { None };
        let clean = self.expert.act(obs)?;
        if let Some(b) = branches.as_mut() {
            // The commanded branch's label is the label.
            b[crate::learn::net::branch_of(obs.command.code()) as usize] = Some(clean);
        }
        let expert_drives = self.rng.unit() < self.beta;
        let applied = if expert_drives {
            clean
        } else {
            // The learner sees what any unprivileged driver sees.
            self.learner.act(&obs.unprivileged(obs.command))?
        };
        self.last = Some(Label { clean, noise: false, learner: !expert_drives, branches });
        Ok(applied)
    }
    fn label(&self) -> Option<Label> {
        self.last
    }
    fn models(&self) -> Vec<super::ModelFile> {
        self.learner.models()
    }
    fn fatal(&self) -> Option<String> {
        self.learner.fatal().or_else(|| self.expert.fatal())
    }
}
