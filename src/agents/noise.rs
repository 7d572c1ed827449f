//! Noise injection for recovery data (protocol section 7), as a wrapper around any
//! driver: the perturbed control drives the car, the inner driver's clean control is the
//! label. Everything runs on simulated time and a seeded RNG.
//!
//! The shape follows CARLA's data collector (its `ExpertNoiser`), read as follows:
//! - The intensity is drawn once per noiser: the kind's base plus a whole number in
//!   -2..=2 (lateral 4, longitudinal 10). The ramp-up time is drawn per perturbation:
//!   the kind's minimum (lateral 0.5 s, longitudinal 2 s) plus 0.50..2.00 s in 0.01 s.
//! - A clock ticks every simulated second whatever the state; at a tick, when idle, a
//!   perturbation starts with probability f/61 (lateral 25, longitudinal 15).
//! - Ramp-up: a random sign times min(0.55, 0.001 + 0.03 x intensity x t).
//! - Ramp-down: starts from min(0.55, 0.001 + 0.02 x intensity x ramp-up time) and falls
//!   at 0.03 x intensity per second for as long as the ramp-up lasted (so it ends a little
//!   past zero, on the other side, as CARLA's does).
//! - Lateral: added to steer, scaled by 25 / (2.3 v + 5) with v in km/h, steer clamped to
//!   [-1, 1]. Longitudinal: a positive value is added to throttle, a negative one to
//!   brake (as -value), each clamped to [0, 1]; the expert's other pedal stays as it is.
//! - The noise flag (the dataset's `noise` column) is on only while the noise grows.

use super::{Agent, AgentError, Label, Observation};
pub use crate::dataset::NoiseKind;
use crate::rng::Rng;
use crate::sensors::rig::Rig;
use crate::world::Control;

/// The cap of both kinds (CARLA's 0.55).
pub const CAP: f64 = 0.55;
/// Growth per second per unit of intensity, and the ramp-down's starting share.
pub const RATE: f64 = 0.03;
pub const DOWN_START: f64 = 0.02;
/// The starting offset of a perturbation (CARLA's `current_noise_mean`).
pub const OFFSET: f64 = 0.001;

/// (chances in 61 per second, base intensity, minimum ramp-up time s) of a kind.
pub fn params(kind: NoiseKind) -> (usize, f64, f64) {
    match kind {
        NoiseKind::Longitudinal => (15, 10.0, 2.0),
        _ => (25, 4.0, 0.5),
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Idle,
    Up { start: f64, sign: f64 },
    Down { start: f64, end: f64, sign: f64 },
}

#[derive(Debug, Clone)]
pub struct Noiser {
    pub kind: NoiseKind,
    rng: Rng,
    /// Drawn once per noiser.
    pub intensity: f64,
    /// Ramp-up time of the next (or current) perturbation (s).
    duration: f64,
    /// Time of the last second tick; `None` before the first call.
    tick: Option<f64>,
    phase: Phase,
}

/// Tolerance on simulated-time comparisons (frames are 0.1 s apart; sums of 0.1 drift).
const EPS: f64 = 1e-6;

impl Noiser {
    pub fn new(kind: NoiseKind, seed: u64) -> Noiser {
        let mut rng = Rng::new(seed, 0x6e_6f69_7365);
        let (_, base, _) = params(kind);
        let intensity = base + rng.below(5) as f64 - 2.0;
        let mut n = Noiser { kind, rng, intensity, duration: 0.0, tick: None, phase: Phase::Idle };
        n.duration = n.draw_duration();
        n
    }

    fn draw_duration(&mut self) -> f64 {
        let (_, _, min_time) = params(self.kind);
        min_time + (50 + self.rng.below(151)) as f64 / 100.0
    }

    /// The signed perturbation at simulated time `t` (before the lateral speed scaling)
    /// and whether it is growing (the flag); (0, false) when idle.
    pub fn amount(&mut self, t: f64) -> (f64, bool) {
        if self.kind == NoiseKind::None {
            return (0.0, false);
        }
        let tick = *self.tick.get_or_insert(t);
        let second = t - tick >= 1.0 - EPS;
        if second {
            self.tick = Some(t);
        }
        if let Phase::Up { start, sign } = self.phase
            && t - start >= self.duration - EPS
        {
            self.phase = Phase::Down { start, end: t, sign };
        }
        if let Phase::Down { end, .. } = self.phase
            && t - end > self.duration + EPS
        {
            self.phase = Phase::Idle;
            self.duration = self.draw_duration();
            return (0.0, false);
        }
        if self.phase == Phase::Idle && second {
            let (chance, _, _) = params(self.kind);
            if self.rng.below(61) < chance {
                let sign = if self.rng.chance(0.5) { 1.0 } else { -1.0 };
                self.phase = Phase::Up { start: t, sign };
            }
        }
        let i = self.intensity;
        match self.phase {
            Phase::Idle => (0.0, false),
            Phase::Up { start, sign } => (sign * (OFFSET + (t - start) * RATE * i).min(CAP), true),
            Phase::Down { start, end, sign } => {
                let from = (OFFSET + (end - start) * DOWN_START * i).min(CAP);
                (sign * (from - (t - end) * RATE * i), false)
            }
        }
    }

    /// The perturbed control at time `t` and speed `v` (m/s), and the noise flag.
    pub fn apply(&mut self, clean: Control, t: f64, v: f64) -> (Control, bool) {
        if self.kind == NoiseKind::None {
            return (clean, false);
        }
        let (n, flag) = self.amount(t);
        if self.phase == Phase::Idle {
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
                } else {
                    c.brake = (clean.brake as f64 - n).clamp(0.0, 1.0) as f32;
                }
            }
            NoiseKind::None => {}
        }
        (c, flag)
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
        match self.noiser.kind {
            NoiseKind::None => self.inner.name(),
            k => format!("{}+{}-noise", self.inner.name(), k.name()),
        }
    }
    fn reset(&mut self) {
        self.inner.reset();
        self.last = None;
    }
    fn act(&mut self, obs: &Observation) -> Result<Control, AgentError> {
        let clean = self.inner.act(obs)?;
        let (noisy, on) = self.noiser.apply(clean, obs.measurements.time, obs.measurements.forward_speed);
        self.last = Some(Label { clean, noise: on, learner: false, branches: None });
        Ok(noisy)
    }
    fn rig(&self) -> Rig {
        self.inner.rig()
    }
    fn privileged(&self) -> bool {
        self.inner.privileged()
    }
    fn models(&self) -> Vec<super::ModelFile> {
        self.inner.models()
    }
    fn fatal(&self) -> Option<String> {
        self.inner.fatal()
    }
    fn label(&self) -> Option<Label> {
        self.last
    }
    fn branch_labels(&self, obs: &Observation) -> Option<super::BranchLabels> {
        self.inner.branch_labels(obs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One perturbation traced at 10 Hz: (time, value, flag) from its first frame to its
    /// last non-idle frame.
    fn one_spike(kind: NoiseKind, seed: u64) -> (Noiser, Vec<(f64, f64, bool)>) {
        let mut n = Noiser::new(kind, seed);
        let mut trace = vec![];
        for i in 0..20_000 {
            let t = i as f64 * 0.1;
            let was_idle = n.phase == Phase::Idle;
            let (v, flag) = n.amount(t);
            let idle = n.phase == Phase::Idle;
            if !idle {
                trace.push((t, v, flag));
            } else if !was_idle {
                return (n, trace);
            }
        }
        panic!("no perturbation ended in 2000 s");
    }

    #[test]
    fn ramp_up_grows_at_the_protocol_rate_and_flags_only_then() {
        for kind in [NoiseKind::Lateral, NoiseKind::Longitudinal] {
            let (n, tr) = one_spike(kind, 11);
            let i = n.intensity;
            let (t0, sign) = (tr[0].0, tr[0].1.signum());
            assert_eq!(tr[0].1.abs(), OFFSET, "{kind:?} starts at the offset");
            let up: Vec<_> = tr.iter().filter(|x| x.2).collect();
            let down: Vec<_> = tr.iter().filter(|x| !x.2).collect();
            assert!(tr.iter().take_while(|x| x.2).count() == up.len(), "{kind:?}: the flag is on for the ramp-up only");
            for w in up.windows(2) {
                let (a, b) = (w[0].1.abs(), w[1].1.abs());
                if b < CAP {
                    assert!((b - a - 0.1 * RATE * i).abs() < 1e-9, "{kind:?}: growth {} per frame, expected {}", b - a, 0.1 * RATE * i);
                } else {
                    assert_eq!(b, CAP);
                }
            }
            assert!(up.iter().all(|x| x.1.signum() == sign && x.1.abs() <= CAP));
            // Ramp-down: starts from 0.02 x intensity x ramp-up time (capped) and falls at
            // 0.03 x intensity per second for as long as the ramp-up lasted.
            let t_end = down[0].0;
            let up_time = t_end - t0;
            let from = (OFFSET + up_time * DOWN_START * i).min(CAP);
            assert!((down[0].1 - sign * from).abs() < 1e-9, "{kind:?}: ramp-down starts at {} not {}", down[0].1, sign * from);
            for w in down.windows(2) {
                assert!(((w[0].1 - w[1].1) * sign - 0.1 * RATE * i).abs() < 1e-9);
            }
            let down_time = down.last().expect("a ramp-down").0 - t_end;
            assert!((down_time - up_time).abs() <= 0.1 + 1e-9, "{kind:?}: down {down_time} s vs up {up_time} s");
            let (_, _, min_time) = params(kind);
            assert!(up_time >= min_time + 0.5 - 1e-9 && up_time <= min_time + 2.0 + 0.1 + 1e-9, "{kind:?}: ramp-up {up_time} s");
        }
    }

    #[test]
    fn intensity_is_drawn_once_per_noiser_within_two_of_the_base() {
        let mut seen = std::collections::BTreeSet::new();
        for seed in 0..200 {
            for kind in [NoiseKind::Lateral, NoiseKind::Longitudinal] {
                let mut n = Noiser::new(kind, seed);
                let (_, base, _) = params(kind);
                let i = n.intensity;
                assert!(i.fract() == 0.0 && (i - base).abs() <= 2.0);
                seen.insert((kind, i as i64));
                for k in 0..3000 {
                    n.amount(k as f64 * 0.1);
                }
                assert_eq!(n.intensity, i);
            }
        }
        assert_eq!(seen.len(), 10, "every whole intensity in base +- 2 occurs");
    }

    #[test]
    fn perturbations_start_on_second_ticks_at_the_protocol_frequency() {
        for (kind, chance) in [(NoiseKind::Lateral, 25.0), (NoiseKind::Longitudinal, 15.0)] {
            let mut n = Noiser::new(kind, 5);
            let (mut idle_ticks, mut starts, mut last_tick) = (0, 0, 0.0);
            for k in 0..200_000 {
                let t = k as f64 * 0.1;
                let idle = n.phase == Phase::Idle;
                n.amount(t);
                if let Some(tick) = n.tick
                    && tick == t
                    && k > 0
                {
                    assert!((t - last_tick - 1.0).abs() < 1e-6, "ticks every second");
                    last_tick = t;
                    if idle {
                        idle_ticks += 1;
                        starts += matches!(n.phase, Phase::Up { start, .. } if start == t) as usize;
                    }
                }
                if idle && let Phase::Up { start, .. } = n.phase {
                    assert!(start == t && n.tick == Some(t), "a perturbation starts on a tick");
                }
            }
            let p = starts as f64 / idle_ticks as f64;
            assert!(
                (p - chance / 61.0).abs() < 0.03,
                "{kind:?}: {starts} starts in {idle_ticks} idle ticks = {p:.3}, expected {:.3}",
                chance / 61.0
            );
        }
    }

    #[test]
    fn lateral_noise_is_scaled_by_speed_and_longitudinal_keeps_the_other_pedal() {
        let clean = Control { steer: 0.1, throttle: 0.3, brake: 0.2 };
        // The same seed at two speeds: the same perturbation, scaled by 25 / (2.3 v + 5).
        let mut a = Noiser::new(NoiseKind::Lateral, 8);
        let mut b = Noiser::new(NoiseKind::Lateral, 8);
        let mut checked = 0;
        for k in 0..3000 {
            let t = k as f64 * 0.1;
            let (ca, _) = a.apply(clean, t, 0.0);
            let (cb, _) = b.apply(clean, t, 10.0);
            assert_eq!((ca.throttle, ca.brake), (0.3, 0.2));
            let (da, db) = (ca.steer as f64 - 0.1, cb.steer as f64 - 0.1);
            if da.abs() > 1e-3 && ca.steer.abs() < 1.0 {
                let ratio = (25.0 / (2.3 * 36.0 + 5.0)) / (25.0 / 5.0);
                assert!((db / da - ratio).abs() < 1e-4, "ratio {} vs {ratio}", db / da);
                checked += 1;
            }
        }
        assert!(checked > 50);
        let mut n = Noiser::new(NoiseKind::Longitudinal, 9);
        let (mut th, mut br) = (0, 0);
        for k in 0..20_000 {
            let t = k as f64 * 0.1;
            let (c, _) = n.apply(clean, t, 8.0);
            assert_eq!(c.steer, 0.1);
            assert!(c.throttle >= 0.3 && c.brake >= 0.2, "noise only adds to one pedal");
            assert!(c.throttle == 0.3 || c.brake == 0.2, "never to both at once");
            assert!(c.throttle <= 0.3 + CAP as f32 + 1e-6 && c.brake <= 0.2 + CAP as f32 + 1e-6, "capped at 0.55");
            th += (c.throttle > 0.3) as usize;
            br += (c.brake > 0.2) as usize;
        }
        assert!(th > 100 && br > 100);
        let mut none = Noiser::new(NoiseKind::None, 9);
        assert!((0..100).all(|i| none.apply(clean, i as f64, 5.0) == (clean, false)));
    }

    #[test]
    fn noise_is_seeded() {
        let clean = Control { steer: 0.0, throttle: 0.5, brake: 0.0 };
        let run = |seed| {
            let mut n = Noiser::new(NoiseKind::Lateral, seed);
            (0..3000).map(|i| n.apply(clean, i as f64 * 0.1, 5.0).0.steer).collect::<Vec<f32>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }
}
