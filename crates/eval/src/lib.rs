//! `loco-eval`: the paper's two evaluations and their metrics (no ROS).
//!
//! - [`metrics`]: pure functions over trajectories: success, tracking error with
//!   failures counted as full command error from the fall on, total and fail
//!   distance; sweep threshold accounting.
//! - [`track`]: one in-process episode on a track (constant vx, P control on heading,
//!   selector on the privileged class or one fixed policy).

pub mod metrics;
pub mod track;
