//! The controller node's logic, without ROS: [`core::ControllerCore`] (commands, watchdog,
//! policy switch, policy step, hold pose), on `loco_ros::step_sync::StepSync` (which state
//! step to answer) and `loco_ros::robot_state` (the frame from the messages). `main.rs` is
//! the ROS shell around them.

pub mod core;
