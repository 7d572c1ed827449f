//! The ego car's control model: what steer / throttle / brake mean in torques and angles.
//! The rigid bodies live in `mjcf/vehicle.xml`; this is the part computed each physics
//! step, kept here so that it is explicit and unit-testable.

/// One control command, the same for every agent.
/// `steer` follows the CARLA / CIL convention, so recorded labels mean what they mean in
/// the original datasets: positive steers right (clockwise, heading decreases).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Control {
    pub steer: f32,
    pub throttle: f32,
    pub brake: f32,
}

impl Control {
    /// Clamped to the valid ranges; `None` when any value is NaN or infinite.
    pub fn sanitised(self) -> Option<Control> {
        if !(self.steer.is_finite() && self.throttle.is_finite() && self.brake.is_finite()) {
            return None;
        }
        Some(Control { steer: self.steer.clamp(-1.0, 1.0), throttle: self.throttle.clamp(0.0, 1.0), brake: self.brake.clamp(0.0, 1.0) })
    }
}

/// Parameters of the control model (SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Road-wheel angle at |steer| = 1 (rad): 35 degrees.
    pub max_steer: f64,
    pub wheelbase: f64,
    pub track: f64,
    pub wheel_radius: f64,
    /// Peak drive torque per rear wheel (N m), and the total engine power cap (W).
    pub max_drive_torque: f64,
    pub max_power: f64,
    /// Brake torque per wheel at brake = 1 (N m), front and rear.
    pub brake_torque_front: f64,
    pub brake_torque_rear: f64,
    /// Wheel speed (rad/s) over which brake torque fades to zero, so a braked car stands
    /// still without chattering.
    pub brake_fade: f64,
    /// Aerodynamic drag coefficient x area x air density / 2 (kg/m), and rolling
    /// resistance force (N).
    pub drag: f64,
    pub rolling: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams {
            max_steer: 35f64.to_radians(),
            wheelbase: 2.8,
            track: 1.6,
            wheel_radius: 0.34,
            max_drive_torque: 800.0,
            max_power: 60_000.0,
            brake_torque_front: 1100.0,
            brake_torque_rear: 700.0,
            brake_fade: 0.3,
            drag: 0.4,
            rolling: 150.0,
        }
    }
}

impl VehicleParams {
    /// Left and right front road-wheel angles (rad, counter-clockwise positive) with
    /// Ackermann geometry: the inner wheel turns `|steer| * max_steer`, the outer wheel
    /// less, so both roll around the same centre on the rear axle line.
    pub fn steer_angles(&self, steer: f64) -> (f64, f64) {
        let inner = steer.clamp(-1.0, 1.0).abs() * self.max_steer;
        if inner < 1e-6 {
            return (0.0, 0.0);
        }
        let r_inner = self.wheelbase / inner.tan();
        let outer = (self.wheelbase / (r_inner + self.track)).atan();
        // Positive steer turns right (clockwise): the right wheel is the inner one.
        if steer > 0.0 { (-outer, -inner) } else { (inner, outer) }
    }

    /// Torque on each wheel (fl, fr, rl, rr) for the control and wheel spin rates (rad/s).
    pub fn wheel_torques(&self, c: &Control, spin: [f64; 4]) -> [f64; 4] {
        let rear_spin = 0.5 * (spin[2].abs() + spin[3].abs());
        let drive = c.throttle as f64 * self.max_drive_torque.min(self.max_power / (2.0 * rear_spin.max(1e-3)));
        let mut t = [0.0; 4];
        for (i, w) in spin.iter().enumerate() {
            let tb = if i < 2 { self.brake_torque_front } else { self.brake_torque_rear };
            t[i] = -(c.brake as f64) * tb * (w / self.brake_fade).tanh();
            if i >= 2 {
                t[i] += drive;
            }
        }
        t
    }

    /// Resistive force magnitude (N) at speed `v` (m/s).
    pub fn resistance(&self, v: f64) -> f64 {
        self.drag * v * v + self.rolling * (v / 0.5).tanh()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn positive_steer_turns_right_with_ackermann() {
        let p = VehicleParams::default();
        let (l, r) = p.steer_angles(1.0);
        assert!(l < 0.0 && r < 0.0, "right turn is clockwise");
        assert!(r.abs() > l.abs(), "the right wheel is inside a right turn");
        assert!((r.abs() - p.max_steer).abs() < 1e-12, "inner wheel at full lock is max_steer");
        let (l, r) = p.steer_angles(-0.5);
        assert!(l > r && r > 0.0);
        assert_eq!(p.steer_angles(0.0), (0.0, 0.0));
    }

    #[test]
    fn torques_drive_rear_and_brake_all() {
        let p = VehicleParams::default();
        let t = p.wheel_torques(&Control { steer: 0.0, throttle: 1.0, brake: 0.0 }, [0.0; 4]);
        assert_eq!((t[0], t[1]), (0.0, 0.0));
        assert!((t[2] - p.max_drive_torque).abs() < 1e-9);
        // Power-limited at speed.
        let w = 25.0 / p.wheel_radius;
        let t = p.wheel_torques(&Control { steer: 0.0, throttle: 1.0, brake: 0.0 }, [w; 4]);
        assert!((t[2] * w * 2.0 - p.max_power).abs() < 1.0);
        let t = p.wheel_torques(&Control { steer: 0.0, throttle: 0.0, brake: 1.0 }, [w; 4]);
        assert!(t.iter().all(|x| *x < 0.0));
        assert!(Control { steer: f32::NAN, throttle: 0.0, brake: 0.0 }.sanitised().is_none());
        assert_eq!(
            Control { steer: 3.0, throttle: -1.0, brake: 2.0 }.sanitised().unwrap(),
            Control { steer: 1.0, throttle: 0.0, brake: 1.0 }
        );
    }
}
