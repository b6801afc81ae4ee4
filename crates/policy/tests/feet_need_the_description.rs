//! The feet's layout computes the feet from the robot's description: where that does not load,
//! the estimator's window is refused with an error naming the layout and the file. Its own
//! test binary, since the description is read once per process (`LOCO_URDF` set first).

use loco_policy::estimate::SensedWindow;
use loco_policy::FrameLayout;

#[test]
fn a_feet_layout_without_a_robot_description_is_refused_by_name() {
    std::env::set_var("LOCO_URDF", "/nonexistent/anymal_d.urdf");
    let e = SensedWindow::new(FrameLayout::ProprioTorquesFeet, 30).unwrap_err().to_string();
    assert!(e.contains(FrameLayout::ProprioTorquesFeet.name()) && e.contains("/nonexistent/anymal_d.urdf"), "{e}");
    // The layouts without the feet need no description.
    assert!(SensedWindow::new(FrameLayout::ProprioAndTorques, 30).is_ok());
}
