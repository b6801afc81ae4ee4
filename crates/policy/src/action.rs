//! Action -> PD position targets: `q* = q_default + scale * a`, clamped to the
//! joint limits. Applied outside the ONNX graph, identically in training and in the
//! controller node; the scale is recorded in the manifest.

use loco_sim::spec::{DEFAULT_JOINT_POS, NUM_JOINTS};
use loco_sim::RobotModel;

use crate::error::{PolicyError, PolicyResult};

/// Action scale of every shipped policy (DESIGN.md).
pub const ACTION_SCALE: f32 = 0.5;

#[derive(Clone, Debug, PartialEq)]
pub struct ActionMapping {
    pub scale: f32,
    pub default_pose: [f32; NUM_JOINTS],
    pub lower: [f32; NUM_JOINTS],
    pub upper: [f32; NUM_JOINTS],
}

impl ActionMapping {
    /// The mapping for a robot model (its joint limits) with the standard scale.
    pub fn for_model(model: &RobotModel) -> Self {
        Self {
            scale: ACTION_SCALE,
            default_pose: DEFAULT_JOINT_POS,
            lower: std::array::from_fn(|j| model.joints[j].lower),
            upper: std::array::from_fn(|j| model.joints[j].upper),
        }
    }

    /// PD targets for an action. A non-finite or wrongly sized action is an error
    /// (the caller keeps the robot in its hold pose), never a silent clamp.
    pub fn targets(&self, action: &[f32]) -> PolicyResult<[f32; NUM_JOINTS]> {
        if action.len() != NUM_JOINTS {
            return Err(PolicyError::InvalidAction(format!("expected {NUM_JOINTS} actions, got {}", action.len())));
        }
        if let Some(i) = action.iter().position(|a| !a.is_finite()) {
            return Err(PolicyError::InvalidAction(format!("action {i} is {}", action[i])));
        }
        Ok(self.targets_unchecked(action))
    }

    /// As [`Self::targets`] for actions already known finite (training hot loop).
    pub fn targets_unchecked(&self, action: &[f32]) -> [f32; NUM_JOINTS] {
        std::array::from_fn(|j| (self.default_pose[j] + self.scale * action[j]).clamp(self.lower[j], self.upper[j]))
    }

    /// The hold pose: the default standing pose.
    pub fn hold_pose(&self) -> [f32; NUM_JOINTS] {
        self.default_pose
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mapping() -> ActionMapping {
        ActionMapping { scale: 0.5, default_pose: DEFAULT_JOINT_POS, lower: [-1.0; 12], upper: [1.0; 12] }
    }

    #[test]
    fn scales_offsets_and_clamps() {
        let m = mapping();
        let mut a = [0.0; 12];
        a[1] = 0.2;
        a[2] = -10.0;
        let t = m.targets(&a).unwrap();
        assert!((t[1] - (0.4 + 0.1)).abs() < 1e-6);
        assert_eq!(t[2], -1.0);
        assert_eq!(t[0], 0.0);
    }

    #[test]
    fn rejects_nan_and_wrong_size() {
        let m = mapping();
        let mut a = [0.0; 12];
        a[5] = f32::NAN;
        assert!(m.targets(&a).unwrap_err().to_string().contains("action 5"));
        assert!(m.targets(&[0.0; 11]).unwrap_err().to_string().contains("expected 12"));
    }
}
