//! The robot's state from its messages: which policy step a stamp belongs to, and the
//! policy's proprioceptive frame from one step's /joint_states, /imu and /odom, validated.
//! The controller (policy input) and the terrain estimator (its window of frames) both
//! build frames here, so the two see the same values the simulator's own state gives.

use loco_policy::ProprioFrame;
use loco_sim::spec::{JOINT_NAMES, NUM_JOINTS, POLICY_DT};
use locomotion_msgs as m;

/// The step a stamp on the /clock time base belongs to.
pub fn step_of(t: &m::Time) -> u64 {
    (t.as_secs() / POLICY_DT as f64).round() as u64
}

/// Joint positions/velocities in canonical order, validated.
pub fn joints_canonical(js: &m::JointState) -> Result<([f32; NUM_JOINTS], [f32; NUM_JOINTS]), String> {
    if js.position.len() != NUM_JOINTS || js.velocity.len() != NUM_JOINTS {
        return Err(format!("{} positions and {} velocities, expected {NUM_JOINTS} each", js.position.len(), js.velocity.len()));
    }
    let order = loco_sim::spec::canonical_order(&js.name)?;
    let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| js.position[order[j]] as f32);
    let qd: [f32; NUM_JOINTS] = std::array::from_fn(|j| js.velocity[order[j]] as f32);
    if q.iter().chain(&qd).any(|v| !v.is_finite()) {
        return Err("non-finite joint position or velocity".into());
    }
    Ok((q, qd))
}

/// The measured joint torques in canonical order (/joint_states `effort`, Nm): None when
/// the message carries no effort (a driver may leave it empty), an error when it has another
/// count than the joints or a non-finite value.
pub fn joint_torques_canonical(js: &m::JointState) -> Result<Option<[f32; NUM_JOINTS]>, String> {
    if js.effort.is_empty() {
        return Ok(None);
    }
    if js.effort.len() != NUM_JOINTS {
        return Err(format!("{} efforts, expected {NUM_JOINTS} (or none)", js.effort.len()));
    }
    let order = loco_sim::spec::canonical_order(&js.name)?;
    let tau: [f32; NUM_JOINTS] = std::array::from_fn(|j| js.effort[order[j]] as f32);
    if let Some(j) = tau.iter().position(|t| !t.is_finite()) {
        return Err(format!("non-finite effort of joint {}", JOINT_NAMES[j]));
    }
    Ok(Some(tau))
}

/// The policy's proprioceptive frame from one step's three messages (bit-identical to
/// the simulator's own, see the tests).
pub fn frame(js: &m::JointState, imu: &m::Imu, odom: &m::Odometry) -> Result<ProprioFrame, String> {
    let (q, qd) = joints_canonical(js)?;
    let o = imu.orientation;
    let quat = [o.x as f32, o.y as f32, o.z as f32, o.w as f32];
    let w = imu.angular_velocity;
    let v = odom.twist.twist.linear;
    let f = ProprioFrame {
        joint_pos: q,
        joint_vel: qd,
        projected_gravity: loco_sim::projected_gravity(quat),
        base_lin_vel: [v.x as f32, v.y as f32, v.z as f32],
        base_ang_vel: [w.x as f32, w.y as f32, w.z as f32],
    };
    f.validate().map_err(|e| e.to_string())?;
    Ok(f)
}

/// The messages a simulator publishes for state `s` at policy step `step` (the fields
/// [`frame`] reads): the inverse of [`frame`], with which the nodes' tests feed them.
pub fn messages_of(s: &loco_sim::RobotState, step: u64) -> (m::JointState, m::Imu, m::Odometry) {
    let v3 = |a: [f32; 3]| m::Vector3 { x: a[0] as f64, y: a[1] as f64, z: a[2] as f64 };
    let q = m::Quaternion { x: s.base_quat[0] as f64, y: s.base_quat[1] as f64, z: s.base_quat[2] as f64, w: s.base_quat[3] as f64 };
    let ns = step * (POLICY_DT as f64 * 1e9).round() as u64;
    let stamp = m::Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 };
    let header = m::Header { stamp, frame_id: String::new() };
    (
        m::JointState {
            header: header.clone(),
            name: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            position: s.joint_pos.iter().map(|&v| v as f64).collect(),
            velocity: s.joint_vel.iter().map(|&v| v as f64).collect(),
            effort: s.joint_torque.iter().map(|&v| v as f64).collect(),
        },
        m::Imu { header: header.clone(), orientation: q, angular_velocity: v3(s.base_ang_vel), ..Default::default() },
        m::Odometry {
            header,
            twist: m::TwistWithCovariance {
                twist: m::Twist { linear: v3(s.base_lin_vel), angular: v3(s.base_ang_vel) },
                ..Default::default()
            },
            ..Default::default()
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_torques_come_in_canonical_order_or_not_at_all_and_bad_ones_are_refused() {
        let s = loco_sim::RobotState { joint_torque: std::array::from_fn(|j| j as f32 - 5.5), ..Default::default() };
        let (mut js, _, _) = messages_of(&s, 3);
        assert_eq!(joint_torques_canonical(&js).unwrap(), Some(s.joint_torque));
        // Another message order: still canonical out.
        js.name.reverse();
        js.effort.reverse();
        assert_eq!(joint_torques_canonical(&js).unwrap(), Some(s.joint_torque));
        let mut short = js.clone();
        short.effort.pop();
        assert!(joint_torques_canonical(&short).unwrap_err().contains("11 efforts"));
        let mut nan = js.clone();
        nan.effort[0] = f64::NAN;
        assert!(joint_torques_canonical(&nan).unwrap_err().contains("non-finite effort"));
        js.effort.clear();
        assert_eq!(joint_torques_canonical(&js).unwrap(), None, "a driver without effort");
    }
}
