//! Noise injection for recovery data (protocol section 7), as a wrapper around any
//! driver: the perturbed control drives the car, the inner driver's clean control is the
//! label. Everything runs on simulated time and a seeded RNG.
//!
//! Lateral noise: once a second, with probability 25/61, a perturbation starts. It lasts
//! 0.5 s plus a uniform 0.5-2.0 s, grows at 0.03 x intensity per second (intensity 4 +- 2,
//! a random sign), is capped at 0.55 steer and scaled by 25 / (2.3 v + 5) (v in km/h), then
//! shrinks back to zero over the same time. Longitudinal noise works alike on throttle
//! (positive) or brake (negative): probability 15/61, intensity 10 +- 2, at least 2 s,
//! cap 1, no speed scaling.

use super::{Agent, Label, Observation};
use crate::rng::Rng;
use crate::world::Control;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    None,
    Lateral,
    Longitudinal,
}

#[derive(Debug, Clone)]
struct Spike {
    start: f64,
    /// Time to grow (s); it then shrinks for as long.
    grow: f64,
    /// Signed growth rate (per second).
    rate: f64,
}

#[derive(Debug, Clone)]
pub struct Noiser {
    pub kind: NoiseKind,
    rng: Rng,
    next_draw: f64,
    spike: Option<Spike>,
}

impl Noiser {
    pub fn new(kind: NoiseKind, seed: u64) -> Noiser {
        Noiser { kind, rng: Rng::new(seed, 0x6e_6f69_7365), next_draw: 1.0, spike: None }
    }

    /// (chances in 61, base intensity, minimum duration, cap)
    fn params(&self) -> (usize, f64, f64, f64) {
        match self.kind {
            NoiseKind::Longitudinal => (15, 10.0, 2.0, 1.0),
            _ => (25, 4.0, 0.5, 0.55),
        }
    }

    /// The perturbation at simulated time `t` (0 when none): signed, before scaling.
    fn amount(&mut self, t: f64) -> f64 {
        if self.kind == NoiseKind::None {
            return 0.0;
        }
        let (chance, intensity, min_time, cap) = self.params();
        if let Some(s) = &self.spike
            && t >= s.start + 2.0 * s.grow
        {
            self.spike = None;
        }
        if self.spike.is_none() && t >= self.next_draw {
            self.next_draw = t + 1.0;
            if self.rng.below(61) < chance {
                let grow = min_time + self.rng.uniform(0.5, 2.0);
                let i = intensity + self.rng.uniform(-2.0, 2.0);
                let sign = if self.rng.chance(0.5) { 1.0 } else { -1.0 };
                self.spike = Some(Spike { start: t, grow, rate: sign * 0.03 * i });
            }
        }
        let Some(s) = &self.spike else { return 0.0 };
        let dt = t - s.start;
        let level = if dt <= s.grow { dt } else { 2.0 * s.grow - dt };
        (s.rate * level).clamp(-cap, cap)
    }

    /// The perturbed control at time `t` and speed `v` (m/s), and whether noise is on.
    pub fn apply(&mut self, clean: Control, t: f64, v: f64) -> (Control, bool) {
        let n = self.amount(t);
        if n == 0.0 {
            return (clean, false);
        }
        let mut c = clean;
        match self.kind {
            NoiseKind::Lateral => {
                let kmh = v.abs() * 3.6;
                c.steer = (clean.steer as f64 + n * 25.0 / (2.3 * kmh + 5.0)).clamp(-1.0, 1.0) as f32;
            }
            NoiseKind::Longitudinal => {
                if n > 0.0 {
                    c.throttle = (clean.throttle as f64 + n).clamp(0.0, 1.0) as f32;
                    c.brake = 0.0;
                } else {
                    c.brake = (clean.brake as f64 - n).clamp(0.0, 1.0) as f32;
                    c.throttle = 0.0;
                }
            }
            NoiseKind::None => {}
        }
        (c, true)
    }
}

/// Any driver with noise injected into its controls.
pub struct Noisy<A: Agent> {
    pub inner: A,
    pub noiser: Noiser,
    last: Option<Label>,
}

impl<A: Agent> Noisy<A> {
    pub fn new(inner: A, noiser: Noiser) -> Noisy<A> {
        Noisy { inner, noiser, last: None }
    }
}

impl<A: Agent> Agent for Noisy<A> {
    fn name(&self) -> String {
        format!("{}+noise", self.inner.name())
    }
    fn reset(&mut self) {
        self.inner.reset();
        self.last = None;
    }
    fn act(&mut self, obs: &Observation) -> Control {
        let clean = self.inner.act(obs);
        let (noisy, on) = self.noiser.apply(clean, obs.measurements.time, obs.measurements.forward_speed);
        self.last = Some(Label { clean, noise: on });
        noisy
    }
    fn needs_images(&self) -> bool {
        self.inner.needs_images()
    }
    fn claims(&self) -> Vec<usize> {
        self.inner.claims()
    }
    fn label(&self) -> Option<Label> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lateral_spikes_have_the_protocols_shape() {
        let mut n = Noiser::new(NoiseKind::Lateral, 3);
        let clean = Control { steer: 0.0, throttle: 0.5, brake: 0.0 };
        let (mut on, mut max, mut starts) = (0, 0.0f64, 0);
        let mut was = false;
        for i in 0..60_000 {
            let t = i as f64 * 0.1;
            let (c, active) = n.apply(clean, t, 0.0);
            assert_eq!(c.throttle, 0.5);
            // At standstill the scale is 25 / 5 = 5; the cap applies before it.
            assert!((c.steer as f64).abs() <= 0.55 * 5.0 + 1e-6 || c.steer.abs() == 1.0);
            max = max.max((c.steer as f64).abs());
            on += active as usize;
            starts += (active && !was) as usize;
            was = active;
        }
        // About 25/61 of the idle seconds start a spike lasting 2 x (1.0..2.5) s.
        let share = on as f64 / 60_000.0;
        assert!(starts > 500 && (0.4..0.75).contains(&share), "{starts} spikes, noise {share:.2} of the time");
        assert!(max > 0.2);
    }

    #[test]
    fn lateral_noise_shrinks_with_speed_and_is_seeded() {
        let clean = Control { steer: 0.1, throttle: 0.0, brake: 0.0 };
        let run = |seed, v| {
            let mut n = Noiser::new(NoiseKind::Lateral, seed);
            (0..3000).map(|i| n.apply(clean, i as f64 * 0.1, v).0.steer).collect::<Vec<f32>>()
        };
        assert_eq!(run(5, 10.0), run(5, 10.0));
        assert_ne!(run(5, 10.0), run(6, 10.0));
        let dev = |v: &[f32]| v.iter().map(|s| (s - 0.1).abs() as f64).fold(0.0, f64::max);
        assert!(dev(&run(5, 10.0)) < dev(&run(5, 1.0)), "faster, smaller perturbation");
    }

    #[test]
    fn longitudinal_noise_touches_only_throttle_and_brake() {
        let mut n = Noiser::new(NoiseKind::Longitudinal, 9);
        let clean = Control { steer: 0.2, throttle: 0.3, brake: 0.0 };
        let (mut th, mut br) = (false, false);
        for i in 0..20_000 {
            let (c, _) = n.apply(clean, i as f64 * 0.1, 8.0);
            assert_eq!(c.steer, 0.2);
            th |= c.throttle > 0.35;
            br |= c.brake > 0.05;
        }
        assert!(th && br);
        let mut none = Noiser::new(NoiseKind::None, 9);
        assert!((0..100).all(|i| none.apply(clean, i as f64, 5.0) == (clean, false)));
    }
}
