//! PD position actuators with the DC-motor torque-speed clip (as in a motor drive).
//!
//! `tau = kp (q* - q) - kd qdot`, then clipped to the torque-speed envelope
//! `[sat (-1 - qdot/v_max), sat (1 - qdot/v_max)]` intersected with `[-effort, effort]`
//! (saturation 120 Nm, effort limit 80 Nm, velocity limit 7.5 rad/s): the same model as
//! Isaac Lab's `DCMotorCfg`, which is what the paper's policies were trained with.

use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActuatorConfig {
    /// Position gain, Nm/rad.
    pub kp: f32,
    /// Velocity gain, Nm s/rad.
    pub kd: f32,
    /// Peak (stall) torque of the torque-speed line, Nm.
    pub saturation_torque: f32,
    /// Continuous torque limit, Nm.
    pub effort_limit: f32,
    /// No-load speed of the torque-speed line, rad/s.
    pub velocity_limit: f32,
}

impl Default for ActuatorConfig {
    /// kp 80, kd 2: stiff enough that the standing robot sags ~0.26 rad at the knee
    /// (MuJoCo agrees, see docs/sim.md), soft enough for stable 200 Hz PD.
    fn default() -> Self {
        Self { kp: 80.0, kd: 2.0, saturation_torque: 120.0, effort_limit: 80.0, velocity_limit: 7.5 }
    }
}

impl ActuatorConfig {
    /// Torque bounds `(min, max)` the motor can produce at joint speed `qdot`.
    #[inline]
    pub fn torque_bounds(&self, qdot: f32) -> (f32, f32) {
        let ratio = qdot / self.velocity_limit;
        let max = (self.saturation_torque * (1.0 - ratio)).clamp(0.0, self.effort_limit);
        let min = (self.saturation_torque * (-1.0 - ratio)).clamp(-self.effort_limit, 0.0);
        (min, max)
    }

    /// Clipped PD torque for target `q_target` at state `(q, qdot)`.
    #[inline]
    pub fn torque(&self, q_target: f32, q: f32, qdot: f32) -> f32 {
        let tau = self.kp * (q_target - q) - self.kd * qdot;
        let (lo, hi) = self.torque_bounds(qdot);
        tau.clamp(lo, hi)
    }

    /// The spring rest point that makes the simulator's implicit joint spring
    /// (`kp (rest - q) - kd qdot` at the start of the step) produce exactly the
    /// clipped torque. Unclipped this is `q_target` itself.
    #[inline]
    pub fn spring_rest(&self, q_target: f32, q: f32, qdot: f32) -> (f32, f32) {
        let tau = self.torque(q_target, q, qdot);
        (q + (tau + self.kd * qdot) / self.kp, tau)
    }

    pub fn validate(&self) -> Result<(), String> {
        let finite_pos = |v: f32| v.is_finite() && v > 0.0;
        if !(finite_pos(self.kp) && self.kd.is_finite() && self.kd >= 0.0) {
            return Err(format!("gains must be finite with kp > 0, kd >= 0 (got kp {}, kd {})", self.kp, self.kd));
        }
        if !(finite_pos(self.saturation_torque) && finite_pos(self.effort_limit) && finite_pos(self.velocity_limit)) {
            return Err("saturation torque, effort limit and velocity limit must be finite and > 0".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_torque_unclipped_inside_envelope() {
        let a = ActuatorConfig::default();
        assert!((a.torque(0.1, 0.0, 0.0) - 8.0).abs() < 1e-6);
        assert!((a.torque(0.0, 0.0, 1.0) + 2.0).abs() < 1e-6);
    }

    #[test]
    fn effort_limit_clips_at_rest() {
        let a = ActuatorConfig::default();
        assert_eq!(a.torque(10.0, 0.0, 0.0), 80.0);
        assert_eq!(a.torque(-10.0, 0.0, 0.0), -80.0);
    }

    #[test]
    fn torque_speed_line_limits_torque_at_speed() {
        let a = ActuatorConfig::default();
        // At qdot = 5 rad/s: max = 120 (1 - 5/7.5) = 40 Nm; min = -80 (effort limit).
        let (lo, hi) = a.torque_bounds(5.0);
        assert!((hi - 40.0).abs() < 1e-4, "{hi}");
        assert_eq!(lo, -80.0);
        assert!((a.torque(10.0, 0.0, 5.0) - 40.0).abs() < 1e-4);
        // Beyond the no-load speed the motor cannot drive further forward.
        assert_eq!(a.torque_bounds(8.0).1, 0.0);
        assert_eq!(a.torque_bounds(-8.0).0, 0.0);
    }

    #[test]
    fn spring_rest_reproduces_clipped_torque() {
        let a = ActuatorConfig::default();
        for &(qt, q, qd) in &[(0.1, 0.0, 0.0), (3.0, 0.0, 2.0), (-3.0, 0.5, -6.0)] {
            let (rest, tau) = a.spring_rest(qt, q, qd);
            assert!((a.kp * (rest - q) - a.kd * qd - tau).abs() < 1e-3);
        }
    }
}
