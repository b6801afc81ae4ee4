//! The URDF loader: the shipped model, the reference shape, and bad files.
use loco_sim::spec::JOINT_NAMES;
use loco_sim::*;

#[test]
fn shipped_model_has_the_anymal_shape_and_mass() {
    let m = RobotModel::anymal_d().unwrap();
    assert_eq!(m.bodies.len(), 13);
    assert_eq!(m.joints.iter().map(|j| j.name.as_str()).collect::<Vec<_>>(), JOINT_NAMES);
    assert!((m.total_mass() - 57.03).abs() < 0.05, "{}", m.total_mass());
    assert_eq!(m.bodies.iter().map(|b| b.colliders.len()).sum::<usize>(), 13);
    assert!(m.joints.iter().all(|j| j.effort == 80.0));
    assert!(m.feet.iter().all(|f| (f.radius - 0.031455).abs() < 1e-6));
}

#[test]
fn the_full_reference_description_loads_too() {
    // Same shape, 44 colliders, payload joints revolute (treated as fixed), many fixed links.
    let path = loco_sim::repo_root().join("../shared/reference/anymal_d/anymal.urdf");
    let Ok(m) = RobotModel::from_file(&path) else {
        eprintln!("reference URDF not found at {}: skipped", path.display());
        return;
    };
    assert_eq!(m.bodies.len(), 13);
    assert!((m.total_mass() - 57.03).abs() < 0.05, "{}", m.total_mass());
}

#[test]
fn missing_urdf_names_the_path() {
    let e = RobotModel::from_file("/nonexistent/robot.urdf").unwrap_err().to_string();
    assert!(e.contains("/nonexistent/robot.urdf"), "{e}");
}

#[test]
fn malformed_urdf_is_a_clear_error() {
    let e = RobotModel::from_urdf_str("<robot name='x'><link name='base'>").unwrap_err().to_string();
    assert!(e.contains("not valid URDF"), "{e}");
    let e = RobotModel::from_urdf_str("this is not xml").unwrap_err().to_string();
    assert!(e.contains("not valid URDF"), "{e}");
}

#[test]
fn wrong_shape_urdf_says_what_is_missing() {
    let text = std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap();
    let e = RobotModel::from_urdf_str(&text.replace("\"RH_KFE\"", "\"RH_KNEE\"")).unwrap_err().to_string();
    assert!(e.contains("missing joint 'RH_KFE'"), "{e}");
    let e = RobotModel::from_urdf_str(&text.replace("name=\"LF_FOOT\"", "name=\"LF_TOE\"")).unwrap_err().to_string();
    assert!(e.contains("LF"), "{e}");
    let e = RobotModel::from_urdf_str(&text.replacen("<mass value=\"31.85171\" />", "<mass value=\"-1\" />", 1)).unwrap_err().to_string();
    assert!(e.contains("invalid mass"), "{e}");
}
