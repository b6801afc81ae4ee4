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

/// REP 105 and /tf_static: the base frame is `base_link`, and the four feet (fixed in
/// their shanks, lumped into them by the loader) are the fixed frames, at the sphere
/// centres the simulator uses.
#[test]
fn the_base_frame_is_base_link_and_the_feet_are_the_fixed_frames() {
    let m = RobotModel::anymal_d().unwrap();
    assert_eq!(m.base_frame(), "base_link");
    let fixed = m.fixed_link_transforms();
    let mut names: Vec<(&str, &str)> = fixed.iter().map(|(p, c, _, _)| (p.as_str(), c.as_str())).collect();
    names.sort();
    assert_eq!(names, [("LF_SHANK", "LF_FOOT"), ("LH_SHANK", "LH_FOOT"), ("RF_SHANK", "RF_FOOT"), ("RH_SHANK", "RH_FOOT")]);
    for (parent, child, t, q) in &fixed {
        let foot = m.feet.iter().find(|f| m.bodies[f.body].name == *parent).unwrap_or_else(|| panic!("{child}: no foot in {parent}"));
        let c = foot.center;
        assert!((t[0] - c.x).abs() < 1e-6 && (t[1] - c.y).abs() < 1e-6 && (t[2] - c.z).abs() < 1e-6, "{t:?} vs {c:?}");
        assert!((q[3].abs() - 1.0).abs() < 1e-6, "{q:?}");
    }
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

#[test]
fn the_joint_mirror_is_the_urdf_kinematics_mirror() {
    // Feet of a configuration and of its mirror (`spec::mirror_joints`) must be mirror
    // images through the base's x-z plane; the masses and joint limits mirror too. This is
    // what the symmetry augmentation of training relies on (crates/policy/src/symmetry.rs).
    use loco_sim::robot::Robot;
    use loco_sim::spec::{mirror_joints, DEFAULT_JOINT_POS, MIRROR_JOINT, MIRROR_SIGN, NUM_JOINTS};
    use rapier3d::math::Pose;
    use rapier3d::prelude::PhysicsWorld;
    use std::sync::Arc;
    let model = Arc::new(RobotModel::anymal_d().unwrap());
    let feet = |q: &[f32; NUM_JOINTS]| {
        let mut world = PhysicsWorld::new();
        let robot = Robot::spawn(&mut world, model.clone(), Pose::IDENTITY, q, 0.0, &ActuatorConfig::default());
        robot.foot_positions(&world)
    };
    let leg_mirror = [1, 0, 3, 2]; // LF <-> RF, LH <-> RH
    for k in 0..5 {
        let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| DEFAULT_JOINT_POS[j] + 0.25 * ((j * 7 + k * 3) % 5) as f32 - 0.5);
        let (a, b) = (feet(&q), feet(&mirror_joints(&q)));
        for leg in 0..4 {
            let (p, m) = (a[leg], b[leg_mirror[leg]]);
            assert!(
                (p.x - m.x).abs() < 1e-4 && (p.y + m.y).abs() < 1e-4 && (p.z - m.z).abs() < 1e-4,
                "config {k} leg {leg}: {p:?} vs mirrored {m:?}"
            );
        }
    }
    for j in 0..NUM_JOINTS {
        let (a, b) = (&model.joints[j], &model.joints[MIRROR_JOINT[j]]);
        let (lo, hi) = if MIRROR_SIGN[j] < 0.0 { (-b.upper, -b.lower) } else { (b.lower, b.upper) };
        assert!(
            (a.lower - lo).abs() < 1e-4 && (a.upper - hi).abs() < 1e-4,
            "{}: limits [{}, {}] vs mirrored [{lo}, {hi}]",
            a.name,
            a.lower,
            a.upper
        );
    }
    for (bi, b) in model.bodies.iter().enumerate() {
        let partner = model.bodies.iter().find(|o| o.name == b.name.replacen('L', "#", 1).replacen('R', "L", 1).replacen('#', "R", 1));
        if let Some(o) = partner {
            assert!((b.mass - o.mass).abs() < 1e-3, "body {bi} {} mass {} vs {} {}", b.name, b.mass, o.name, o.mass);
        }
    }
}

#[test]
fn forward_kinematics_puts_the_feet_where_the_simulator_has_them() {
    // `RobotModel::foot_positions_in_base` against the multibody: the robot spawned with its
    // base tilted and displaced, in configurations across the joint ranges; the simulator's
    // world feet taken into the base frame must be the kinematics' feet.
    use loco_sim::robot::Robot;
    use loco_sim::spec::{DEFAULT_JOINT_POS, NUM_JOINTS};
    use rapier3d::math::{Pose, Rotation, Vector};
    use rapier3d::prelude::PhysicsWorld;
    use std::sync::Arc;
    let model = Arc::new(RobotModel::anymal_d().unwrap());
    for k in 0..6 {
        let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| DEFAULT_JOINT_POS[j] + 0.2 * ((j * 5 + k * 3) % 7) as f32 - 0.6);
        let base = Pose::from_parts(
            Vector::new(0.3 * k as f32, -0.2, 0.8),
            Rotation::from_axis_angle(Vector::new(1.0, 0.5 * k as f32, 0.3).normalize(), 0.1 * k as f32),
        );
        let mut world = PhysicsWorld::new();
        let robot = Robot::spawn(&mut world, model.clone(), base, &q, 0.0, &ActuatorConfig::default());
        let simulated = robot.foot_positions(&world).map(|p| base.inverse_transform_point(p));
        let kinematic = model.foot_positions_in_base(&q);
        for leg in 0..4 {
            let (s, f) = (simulated[leg], kinematic[leg]);
            assert!((s - f).length() < 1e-4, "config {k} leg {leg}: simulator {s:?}, kinematics {f:?}");
        }
    }
}

#[test]
fn the_safe_crouch_is_inside_the_joint_limits_and_keeps_the_base_off_the_ground() {
    use loco_sim::robot::Robot;
    use loco_sim::spec::SAFE_CROUCH_JOINT_POS;
    use rapier3d::math::Pose;
    use rapier3d::prelude::PhysicsWorld;
    use std::sync::Arc;
    let model = Arc::new(RobotModel::anymal_d().unwrap());
    for (&q, jt) in SAFE_CROUCH_JOINT_POS.iter().zip(&model.joints) {
        assert!(jt.lower < q && q < jt.upper, "{}: {q} outside [{}, {}]", jt.name, jt.lower, jt.upper);
    }
    let mut world = PhysicsWorld::new();
    let robot = Robot::spawn(&mut world, model.clone(), Pose::IDENTITY, &SAFE_CROUCH_JOINT_POS, 0.0, &ActuatorConfig::default());
    // Feet on the ground: the ground is a foot radius below the lowest foot centre; the
    // base's lowest collider point must clear it.
    let ground = robot.foot_positions(&world).iter().map(|p| p.z).fold(f32::MAX, f32::min) - model.feet[0].radius;
    let base_bottom = world
        .colliders
        .iter()
        .filter(|(h, _)| robot.base_colliders.contains(h))
        .map(|(_, c)| c.compute_aabb().mins.z)
        .fold(f32::MAX, f32::min);
    eprintln!("crouch: base origin {:.3} m above the ground, lowest base point {:.3} m", -ground, base_bottom - ground);
    assert!(base_bottom - ground > 0.08, "base {base_bottom:.3} m, ground {ground:.3} m: under 8 cm of clearance");
}

#[test]
fn a_joint_whose_parent_link_is_unknown_is_an_error_naming_both() {
    let text = std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap();
    let cut = text.replacen("<parent link=\"LF_HIP\" />", "<parent link=\"NOWHERE\" />", 1);
    assert_ne!(cut, text, "the shipped URDF names LF_HIP as a parent");
    let e = RobotModel::from_urdf_str(&cut).unwrap_err().to_string();
    assert!(e.contains("joint 'LF_HFE' names unknown parent link 'NOWHERE'"), "{e}");
}

#[test]
fn a_leg_cut_off_from_the_base_by_a_loop_is_an_error_not_a_panic() {
    // Found by crates/fuzz (two parent lines swapped): RH_HIP and RH_THIGH parent each
    // other, so RH_HAA and RH_HFE hang in a loop no walk from the base reaches.
    let text = std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap();
    let (haa, kfe) = (
        "<joint name=\"RH_HAA\" type=\"revolute\">\n    <parent link=\"base_link\" />",
        "<joint name=\"RH_KFE\" type=\"revolute\">\n    <parent link=\"RH_THIGH\" />",
    );
    assert!(text.contains(haa) && text.contains(kfe), "the shipped URDF's RH joints");
    let looped = text
        .replace(haa, "<joint name=\"RH_HAA\" type=\"revolute\">\n    <parent link=\"RH_THIGH\" />")
        .replace(kfe, "<joint name=\"RH_KFE\" type=\"revolute\">\n    <parent link=\"base_link\" />");
    let e = RobotModel::from_urdf_str(&looped).unwrap_err().to_string();
    assert!(e.contains("is not reached from the root link"), "{e}");
}
