//! The robot contract shared by every crate: joint order, default pose, timing.
//!
//! This is the one place these constants live. Messages, observations, actions,
//! ONNX files and the policy manifest all use [`JOINT_NAMES`] order; joint order is
//! the most common cause of sim-to-sim failures, so nothing else may hard-code it.

/// Canonical joint order (DESIGN.md): legs LF, RF, LH, RH; per leg HAA, HFE, KFE.
pub const JOINT_NAMES: [&str; NUM_JOINTS] =
    ["LF_HAA", "LF_HFE", "LF_KFE", "RF_HAA", "RF_HFE", "RF_KFE", "LH_HAA", "LH_HFE", "LH_KFE", "RH_HAA", "RH_HFE", "RH_KFE"];
/// Leg order used for per-foot quantities (contacts, air time, gait metrics).
pub const LEG_NAMES: [&str; NUM_LEGS] = ["LF", "RF", "LH", "RH"];
pub const NUM_JOINTS: usize = 12;
pub const NUM_LEGS: usize = 4;

/// Default (nominal standing) joint angles in canonical order, rad.
/// HAA 0; HFE +0.4 front, -0.4 hind; KFE -0.8 front, +0.8 hind (X stance, knees in).
pub const DEFAULT_JOINT_POS: [f32; NUM_JOINTS] = [0.0, 0.4, -0.8, 0.0, 0.4, -0.8, 0.0, -0.4, 0.8, 0.0, -0.4, 0.8];

/// The pose the simulator drives when its controller falls silent (`sim_node`'s
/// watchdog): a crouch, HFE +-0.7 and KFE -+1.4 rad (the standing pose's knees bent
/// further), which lowers the base and widens the support as the feet slide out. A robot
/// walking at 0.8 m/s whose targets freeze for 0.1 s and then become this pose fell in 0
/// of 40 trials, against 13 of 40 with the standing pose (1.5 m/s: 11 against 36;
/// `cargo run --release -p loco-train --example controller_loss`, docs/ros.md). Deeper
/// crouches put the base on the ground.
pub const SAFE_CROUCH_JOINT_POS: [f32; NUM_JOINTS] = [0.0, 0.7, -1.4, 0.0, 0.7, -1.4, 0.0, -0.7, 1.4, 0.0, -0.7, 1.4];

/// The robot's left-right mirror (reflection through the base's x-z plane): in a
/// mirrored configuration joint `j` takes `MIRROR_SIGN[j] * q[MIRROR_JOINT[j]]`. Left and
/// right legs swap; HAA turns about the base x axis, whose rotations a reflection through
/// x-z reverses, so its angle changes sign; HFE and KFE turn about y (the same world axis
/// on both sides in this URDF), so theirs do not. Joint velocities, torques and
/// actions mirror the same way. `tests/robot_description.rs` checks it against the
/// URDF's kinematics (feet of a mirrored configuration are the mirror images).
pub const MIRROR_JOINT: [usize; NUM_JOINTS] = [3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8];
pub const MIRROR_SIGN: [f32; NUM_JOINTS] = [-1.0, 1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0];

/// Joint values (positions, velocities, actions) of the mirrored robot.
pub fn mirror_joints(q: &[f32; NUM_JOINTS]) -> [f32; NUM_JOINTS] {
    std::array::from_fn(|j| MIRROR_SIGN[j] * q[MIRROR_JOINT[j]])
}

/// The world-fixed frame of odometry (REP 105); the base frame is the URDF's root link
/// ([`crate::RobotModel::base_frame`], `base_link`).
pub const ODOM_FRAME: &str = "odom";
/// Physics step, s.
pub const PHYSICS_DT: f32 = 0.005;
/// Physics steps per policy step (policy at 50 Hz).
pub const DECIMATION: usize = 4;
/// Policy step, s.
pub const POLICY_DT: f32 = PHYSICS_DT * DECIMATION as f32;

/// Base height with the feet touching flat ground in the default pose, m
/// (spawn height; measured by forward kinematics of `assets/anymal_d/anymal_d.urdf`).
pub const NOMINAL_BASE_HEIGHT: f32 = 0.60;

/// Standard gravity, m/s^2.
pub const GRAVITY: f32 = 9.81;

/// For a message's joint names, the index of each canonical joint in it (so
/// `values[order[j]]` is joint j). Empty names mean "already canonical".
pub fn canonical_order(names: &[String]) -> Result<[usize; NUM_JOINTS], String> {
    if names.is_empty() {
        return Ok(std::array::from_fn(|j| j));
    }
    if names.len() != NUM_JOINTS {
        return Err(format!("{} names, expected {NUM_JOINTS}", names.len()));
    }
    let mut order = [0; NUM_JOINTS];
    for (j, name) in JOINT_NAMES.iter().enumerate() {
        order[j] = names.iter().position(|n| n == name).ok_or(format!("joint {name} missing from names"))?;
    }
    Ok(order)
}

/// Index of a joint name in canonical order.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mirror_swaps_left_and_right_and_is_its_own_inverse() {
        for j in 0..NUM_JOINTS {
            let partner = JOINT_NAMES[MIRROR_JOINT[j]];
            let expected = JOINT_NAMES[j].replacen('L', "#", 1).replacen('R', "L", 1).replacen('#', "R", 1);
            assert_eq!(partner, expected, "joint {}", JOINT_NAMES[j]);
            assert_eq!(MIRROR_SIGN[j] < 0.0, JOINT_NAMES[j].ends_with("HAA"));
        }
        let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| 0.1 * j as f32 - 0.3);
        assert_eq!(mirror_joints(&mirror_joints(&q)), q);
        // The standing pose and the safe crouch are their own mirror images.
        assert_eq!(mirror_joints(&DEFAULT_JOINT_POS), DEFAULT_JOINT_POS);
        assert_eq!(mirror_joints(&SAFE_CROUCH_JOINT_POS), SAFE_CROUCH_JOINT_POS);
    }
}
