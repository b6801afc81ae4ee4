//! `loco-eval`: the paper's two evaluations and their metrics (no ROS).
//!
//! - [`metrics`]: pure functions over trajectories: success, tracking error with
//!   failures counted as full command error from the fall on, total and fail
//!   distance; sweep threshold accounting.
//! - [`sweep`]: the velocity-command sweep on one terrain (batched, all cores).
//! - [`track`]: one in-process episode on a track (constant vx, P control on heading,
//!   selector on the privileged class or one fixed policy), or the replay of a
//!   recorded one.
//! - [`bag`]: the same track metrics from a rosbag2 MCAP bag.
//! - [`report`]: what the full protocol runs, and docs/results.md.
//! - [`plot`]: heatmaps and the success / tracking-error figures.

pub mod bag;
pub mod metrics;
pub mod plot;
pub mod report;
pub mod sweep;
pub mod track;
pub mod view;
