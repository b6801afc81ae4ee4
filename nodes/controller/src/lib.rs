//! The controller node's logic, without ROS: [`core::ControllerCore`] (commands, watchdog,
//! policy switch, policy step, hold pose) and [`step_sync::StepSync`] (which state step
//! to answer). `main.rs` is the ROS shell around them.

pub mod core;
pub mod step_sync;
