//! Driving a robot along a course's centre line (y = 0, heading +x), as the paper's
//! multi-terrain evaluation does: constant vx, and a P controller on heading and lateral
//! offset for the yaw rate. One place for the gains: the in-process track evaluation
//! (`loco-eval track`), the terrain estimator's data collection (`loco-train estimator`)
//! and, with the same defaults, `launch_scripts/drive_track.py` on the ROS graph.

use loco_sim::RobotState;

/// Heading P controller gains (the same as launch_scripts/drive_track.py's defaults).
pub const K_HEADING: f64 = 1.5;
pub const K_LATERAL: f64 = 0.8;
pub const MAX_WZ: f64 = 1.0;

/// The yaw of an orientation quaternion (x, y, z, w).
pub fn yaw_of(q: [f32; 4]) -> f64 {
    let [x, y, z, w] = q.map(|v| v as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// The yaw rate that turns the robot back onto the centre line.
pub fn heading_command(s: &RobotState) -> f64 {
    (-K_HEADING * yaw_of(s.base_quat) - K_LATERAL * s.base_pos[1] as f64).clamp(-MAX_WZ, MAX_WZ)
}
