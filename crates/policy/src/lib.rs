//! `loco-policy`: the policy contract, shared by `loco-train` (in-process rollouts)
//! and the ROS `controller` node (from messages). No ROS.
//!
//! - [`obs`]: the 33-value proprioceptive frame, the 15-frame history, the 509-value input.
//! - [`action`]: action -> PD joint targets (scale, default pose, joint limits).
//! - [`drive`]: the centre-line heading controller of the track evaluation.
//! - [`estimate`]: the blind terrain estimator on the robot's frames, and the class filter
//!   (smoothing, hysteresis) between its probabilities and the selector.
//! - [`step`]: [`PolicyStep`], the policy step once (history, input, action -> targets,
//!   previous action) for training, play, evaluation and the controller.
//! - [`symmetry`]: the left-right mirror of the input and the action (training augmentation).
//! - [`manifest`]: `policies/manifest.toml`, one entry per shipped policy, and the
//!   contract check that refuses a policy whose layout, joints or gains differ.
//! - [`runtime`]: ONNX inference through ONNX Runtime (`ort`, loaded at run time).
//!
//! The same code builds the observation in training and in deployment: that is what
//! makes "walks in `loco-train play`" imply "walks through the ROS graph".

pub mod action;
pub mod drive;
pub mod error;
pub mod estimate;
pub mod manifest;
pub mod obs;
pub mod runtime;
pub mod selector;
pub mod step;
pub mod symmetry;

pub use action::ActionMapping;
pub use error::{PolicyError, PolicyResult};
pub use manifest::{Contract, EstimatorEntry, Manifest, PolicyEntry};
pub use obs::{
    command_of, Command, FrameLayout, FrameWindow, ObservationHistory, ProprioFrame, SensedFrame, FRAME_DIM, FRAME_LAYOUT,
    FRAME_LAYOUT_WITH_TORQUES, FRAME_LAYOUT_WITH_TORQUES_AND_FEET, HISTORY_LEN, OBS_DIM, OBS_LAYOUT,
};
pub use runtime::{OnnxEstimator, OnnxPolicy};
pub use step::PolicyStep;
