//! Traffic-light cycles. Every T-junction alternates between its through road and its
//! stem: green, yellow, all-red clearance, then the other group. Each junction starts
//! at a seeded offset in the cycle, so the town is not in lock-step.

use crate::rng::Rng;
use crate::town::Town;
use crate::town::spec::LightsSpec;
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LightState {
    Green,
    Yellow,
    Red,
}

impl LightState {
    pub fn code(self) -> u8 {
        match self {
            LightState::Green => 0,
            LightState::Yellow => 1,
            LightState::Red => 2,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Lights {
    green: f64,
    yellow: f64,
    all_red: f64,
    /// Per junction: seconds already elapsed in the cycle at t = 0.
    offsets: Vec<f64>,
    /// Per light (same order as `town.props.lights`): junction and whether it is on the stem.
    lights: Vec<(usize, bool)>,
    /// (junction, approach road) -> light index.
    by_approach: BTreeMap<(usize, usize), usize>,
}

impl Lights {
    /// The town's lights with phase offsets drawn from `seed`.
    pub fn new(town: &Town, seed: u64) -> Lights {
        let LightsSpec { green, yellow, all_red, .. } = town.spec.lights;
        let net = &town.network;
        let period = 2.0 * (green + yellow + all_red);
        let mut rng = Rng::new(seed, 0x6c69_6768_7473);
        let offsets = net.junctions.iter().map(|_| rng.uniform(0.0, period)).collect();
        let mut lights = Vec::new();
        let mut by_approach = BTreeMap::new();
        for (k, tl) in town.props.lights.iter().enumerate() {
            let j = &net.junctions[tl.junction];
            let arm =
                net.nodes[j.node].arms.iter().find(|a| a.0 == tl.road).map(|a| a.1).expect("a light's road is an arm of its junction");
            lights.push((tl.junction, arm.dot(j.stem) > 0.5));
            by_approach.insert((tl.junction, tl.road), k);
        }
        Lights { green, yellow, all_red, offsets, lights, by_approach }
    }

    pub fn period(&self) -> f64 {
        2.0 * (self.green + self.yellow + self.all_red)
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    /// State of light `k` at simulated time `t`.
    pub fn state(&self, k: usize, t: f64) -> LightState {
        let (j, stem) = self.lights[k];
        let half = self.green + self.yellow + self.all_red;
        let mut x = (t + self.offsets[j]).rem_euclid(self.period());
        if stem {
            x = (x - half).rem_euclid(self.period());
        }
        if x < self.green {
            LightState::Green
        } else if x < self.green + self.yellow {
            LightState::Yellow
        } else {
            LightState::Red
        }
    }

    /// The light controlling cars that enter `junction` from `road`; `None` where the
    /// town has no lights (traffic then has right of way everywhere).
    pub fn for_approach(&self, junction: usize, road: usize) -> Option<usize> {
        self.by_approach.get(&(junction, road)).copied()
    }

    /// State for an approach; green where there is no light.
    pub fn approach_state(&self, junction: usize, road: usize, t: f64) -> LightState {
        self.for_approach(junction, road).map_or(LightState::Green, |k| self.state(k, t))
    }
}
