//! The vendored rapier (crates/vendor/rapier3d/PATCHES.md) computes the multibody's body
//! Jacobians and mass matrices over each link's chain of DoFs only (or, with explicit
//! Coriolis terms, the mass matrix by composite inertias), factorises them by blocks or with
//! its own LU, and skips the solves of joint limits that are not violated. These tests hold
//! the patched computation to upstream's dense one on the robot in motion on every terrain
//! class (its contacts' `M^-1 J^T` go through the same solves), the free accelerations and
//! every contact row of the robot's real contacts likewise, check its LU against
//! nalgebra's, check that a violated limit still stops the joint, that the tighter
//! broad-phase margin of the fast settings finds contacts at the same step, that skipping
//! the unchanged start-of-step kinematics steps bit for bit like upstream (and still sees
//! user changes), and that the closed-form cylinder AABB is parry's.
mod common;

use common::*;
use loco_sim::patterns::trot_targets;
use loco_sim::physics::robot_groups;
use loco_sim::robot::Robot;
use loco_sim::spec::{GRAVITY, PHYSICS_DT, POLICY_DT};
use loco_sim::*;
use rapier3d::math::Vector;
use rapier3d::prelude::*;

#[test]
fn patched_mass_matrices_equal_upstream_dense_ones_on_a_trotting_robot_on_every_terrain() {
    // Both ways of treating the Coriolis terms: semi-implicit builds the augmented matrix
    // (sparse-mass-matrix), explicit builds only M (composite-inertia).
    for class in TerrainClass::ALL {
        for implicit_coriolis in [true, false] {
            patched_matrices_equal_upstream(class, SolverSettings { implicit_coriolis, ..SolverSettings::fast() });
        }
    }
}

fn patched_matrices_equal_upstream(class: TerrainClass, solver: SolverSettings) {
    let mut env = patch_env(TerrainParams::nominal(class), solver, 3);
    let mut worst = (0.0f32, 0.0f32, 0.0f32);
    let mut worst_solve = 0.0f32;
    for k in 0..120 {
        env.step(&trot_targets(k as f32 * POLICY_DT)).unwrap();
        if k % 10 == 9 {
            let base = env.robot().body_handles[0];
            let world = env.world_mut();
            let index = world.multibody_joints.rigid_body_link(base).unwrap().multibody;
            let mb = world.multibody_joints.get_multibody_mut(index).unwrap();
            let e = mb.patched_dynamics_error(PHYSICS_DT, &world.bodies);
            worst = (worst.0.max(e.body_jacobians), worst.1.max(e.mass_matrix), worst.2.max(e.acc_mass_matrix));
            worst_solve = worst_solve.max(e.solves);
            assert!(e.arrow, "ANYmal (a free base with four 3-DoF legs) must take the arrow factorisation");
        }
    }
    eprintln!("{class:?}, implicit Coriolis {}: worst relative errors {worst:?}, solves {worst_solve:e}", solver.implicit_coriolis);
    // f32 round-off of a different summation order: ~1e-7 relative; anything structural
    // (a dropped column, a missing Coriolis term) is O(1).
    assert!(worst.0 < 1e-5, "body Jacobians differ from upstream by {:.2e} (relative)", worst.0);
    assert!(worst.1 < 1e-5, "mass matrix differs from upstream by {:.2e} (relative)", worst.1);
    assert!(worst.2 < 1e-5, "augmented mass matrix differs from upstream by {:.2e} (relative)", worst.2);
    assert!(worst_solve < 1e-4, "solves with the patched factorisations differ from nalgebra's LU by {worst_solve:.2e} (relative)");
}

#[test]
fn patched_accelerations_and_contact_rows_equal_upstream_on_every_terrain() {
    // PATCH(sparse-mass-matrix) computes the free accelerations' `J^T f` over each link's
    // chain, PATCH(explicit-coriolis) solves them with `M`, PATCH(contact-rows) builds every
    // contact row's `J^T f` on contiguous columns and solves it by blocks. Held to upstream's
    // dense code on the robot's real contacts on every terrain class, in both Coriolis modes.
    for class in TerrainClass::ALL {
        for implicit_coriolis in [true, false] {
            let solver = SolverSettings { implicit_coriolis, ..SolverSettings::fast() };
            let mut env = patch_env(TerrainParams::nominal(class), solver, 3);
            let robot = env.robot().clone();
            let (mut worst, mut rows_checked) = ([0.0f32; 5], 0usize);
            for k in 0..120 {
                env.step(&trot_targets(k as f32 * POLICY_DT)).unwrap();
                if k % 10 != 9 {
                    continue;
                }
                let world = env.world_mut();
                let rows = contact_rows(world, &robot);
                rows_checked += rows.len();
                let index = world.multibody_joints.rigid_body_link(robot.body_handles[0]).unwrap().multibody;
                let mb = world.multibody_joints.get_multibody_mut(index).unwrap();
                let e = mb
                    .patched_accelerations_and_contact_rows_error(PHYSICS_DT, &world.bodies, &rows)
                    .expect("ANYmal has no kinematic DoFs and regular mass matrices");
                let e = [
                    e.accelerations,
                    e.accelerations_without_damping_and_springs,
                    e.contact_jacobians,
                    e.contact_inv_mass_jacobians,
                    e.contact_scalars,
                ];
                for (w, e) in worst.iter_mut().zip(e) {
                    *w = w.max(e);
                }
            }
            eprintln!(
                "{class:?}, implicit Coriolis {implicit_coriolis}: {rows_checked} contact rows; worst relative errors: \
                 accelerations {:.1e} (without damping and springs {:.1e}), J^T f {:.1e}, M^-1 J^T f {:.1e}, \
                 J M^-1 J^T and J v {:.1e}",
                worst[0], worst[1], worst[2], worst[3], worst[4]
            );
            // The feet are on the ground in every sampled step of a trot: at least two feet
            // (two points, three rows each) in each of the 12 samples.
            assert!(rows_checked >= 12 * 2 * 3, "{class:?}: only {rows_checked} contact rows to check");
            // f32 round-off of a different summation order and factorisation (~1e-6); a dropped
            // column or a wrong Coriolis term is O(1).
            let names = [
                "free accelerations",
                "free accelerations without damping and springs",
                "contact rows' J^T f",
                "contact rows' M^-1 J^T f",
                "contact rows' J M^-1 J^T or J v",
            ];
            for (name, w) in names.iter().zip(worst) {
                assert!(w < 1e-4, "{class:?}, implicit Coriolis {implicit_coriolis}: {name} differ from upstream by {w:.2e} (relative)");
            }
        }
    }
}

/// Every row the contact constraints hand the robot's multibody: for each contact point of
/// each robot collider's solver manifolds, the normal and two tangents, with their torques
/// about the link's centre of mass (as the generic contact constraint builder forms them).
fn contact_rows(world: &PhysicsWorld, robot: &Robot) -> Vec<(usize, Vector, Vector)> {
    let mut rows = Vec::new();
    for collider in &robot.colliders {
        let body = world.colliders[collider.handle].parent().unwrap();
        let link = world.multibody_joints.rigid_body_link(body).unwrap().id;
        let com = world.bodies[body].center_of_mass();
        for pair in world.narrow_phase.contact_pairs_with(collider.handle) {
            let pose1 = *world.colliders[pair.collider1].position();
            for manifold in pair.solver_manifolds() {
                let normal = manifold.data.normal;
                let (tangent1, tangent2) = normal.any_orthonormal_pair();
                for point in &manifold.points {
                    let arm = pose1 * point.local_p1 - com;
                    rows.extend([normal, tangent1, tangent2].map(|dir| (link, dir, arm.cross(dir))));
                }
            }
        }
    }
    rows
}

#[test]
fn a_violated_joint_limit_still_stops_the_joint() {
    // A 1 kg pendulum on a fixed root, released horizontally, with a +-0.3 rad limit on its
    // hinge: gravity swings it into the limit at ~3 rad/s. Only a violated limit emits an
    // impulse, so this exercises the path the patch keeps.
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
    SolverSettings::fast().apply_to(&mut world);
    let root = world.insert_body(RigidBodyBuilder::fixed());
    let bob = world.insert_body(RigidBodyBuilder::dynamic().translation(Vector::new(0.5, 0.0, 0.0)).can_sleep(false));
    world.insert_collider(ColliderBuilder::ball(0.05).mass(1.0).collision_groups(robot_groups()), Some(bob));
    let hinge = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
        .local_frame1(Pose::from_rotation(Rotation::from_axis_angle(Vector::Z, std::f32::consts::FRAC_PI_2)))
        .local_frame2(Pose::from_parts(Vector::new(-0.5, 0.0, 0.0), Rotation::from_axis_angle(Vector::Z, std::f32::consts::FRAC_PI_2)))
        .limits(JointAxis::AngX, [-0.3, 0.3])
        .build();
    world.multibody_joints.insert(root, bob, hinge, true).unwrap();
    let mut extreme = 0.0f32;
    for _ in 0..400 {
        world.step();
        let z = world.bodies[bob].translation().z;
        extreme = extreme.max(-z);
    }
    // At the limit the bob sits 0.5 sin(0.3) = 0.148 m below the hinge; unconstrained it
    // would swing down to 0.5 m.
    let at_limit = 0.5 * 0.3f32.sin();
    eprintln!("pendulum dropped {extreme:.4} m, limit at {at_limit:.4} m");
    assert!(extreme > at_limit - 0.02, "the pendulum never reached its limit (dropped {extreme:.3} m)");
    assert!(extreme < at_limit + 0.02, "the limit did not hold: dropped {extreme:.3} m, limit at {at_limit:.3} m");
}

#[test]
fn the_broad_phase_margin_changes_cost_not_contacts() {
    // The fast settings track candidate pairs from 2 cm instead of rapier's 8 cm. Contacts are
    // only created within the 2 mm prediction distance, so a foot-sized ball descending onto
    // the ground, slowly or at a swing-foot 2 m/s, must touch at the same step either way.
    let first_contact_step = |margin: f32, speed: f32| {
        let solver = SolverSettings { broad_phase_margin: margin, ..SolverSettings::fast() };
        let mut world = PhysicsWorld::new();
        solver.apply_to(&mut world);
        world.insert_collider(ColliderBuilder::cuboid(1.0, 1.0, 0.5).translation(Vector::new(0.0, 0.0, -0.5)), None);
        let ball = world.insert_body(RigidBodyBuilder::dynamic().gravity_scale(0.0).translation(Vector::new(0.0, 0.0, 0.2)));
        let foot = world.insert_collider(ColliderBuilder::ball(0.031).collision_groups(robot_groups()), Some(ball));
        for k in 0..1000 {
            world.bodies[ball].set_linvel(Vector::new(0.0, 0.0, -speed), true);
            world.step();
            let touching = world.narrow_phase.contact_pairs_with(foot).any(|p| p.has_any_active_contact());
            if touching {
                return Some(k);
            }
        }
        None
    };
    for speed in [0.1, 2.0] {
        let (tight, rapier) = (first_contact_step(0.01, speed), first_contact_step(0.04, speed));
        assert!(tight.is_some(), "no contact at {speed} m/s");
        eprintln!("{speed} m/s: first contact at step {tight:?} (1 cm margin) and {rapier:?} (4 cm)");
        assert_eq!(tight, rapier, "at {speed} m/s the first contact differs between margins");
    }
}

#[test]
fn arrow_factorisation_solves_like_nalgebra_lu_and_falls_back_where_it_does_not_apply() {
    use rapier3d::dynamics::MassLu;
    use rapier3d::na::{DMatrix, DVector};
    // A non-symmetric arrow (6 + 3 x 3 DoFs) whose limb blocks need pivoting (zero first
    // diagonal entries): entries between limbs are exactly zero.
    let n = 15;
    let limb = |i: usize| (i >= 6).then(|| (i - 6) / 3);
    let a = DMatrix::<f32>::from_fn(n, n, |r, c| match (limb(r), limb(c)) {
        (Some(x), Some(y)) if x != y => 0.0,
        _ if r == c && r >= 6 && (r - 6) % 3 == 0 => 0.0,
        _ => ((r * 7 + c * 3) % 11) as f32 - 5.0 + if r == c { 9.5 } else { 0.3 * c as f32 },
    });
    let mut lu = MassLu::new();
    lu.factor(&a, n);
    assert!(lu.is_arrow() && lu.is_invertible());
    let reference = a.clone().lu();
    for k in 0..=n {
        let b = DVector::<f32>::from_fn(n, |r, _| if k < n { f32::from(r == k) } else { r as f32 - 2.0 });
        let mut x = b.clone();
        assert!(lu.solve_mut(&mut x));
        let x_ref = reference.solve(&b).unwrap();
        assert!((&x - &x_ref).amax() < 1e-4 * x_ref.amax().max(1.0), "rhs {k}: {x} vs {x_ref}");
    }
    // One non-zero entry between two limbs: the dense LU, same answers.
    let mut coupled = a.clone();
    coupled[(7, 10)] = 0.25;
    lu.factor(&coupled, n);
    assert!(!lu.is_arrow());
    let b = DVector::<f32>::from_fn(n, |r, _| r as f32 - 2.0);
    let mut x = b.clone();
    assert!(lu.solve_mut(&mut x));
    assert!((x - coupled.clone().lu().solve(&b).unwrap()).amax() < 1e-3);
    // A singular limb block in an invertible matrix: dense. A singular matrix: reported.
    let mut swapped = a.clone();
    swapped.swap_rows(6, 0);
    lu.factor(&swapped, n);
    let mut x = b.clone();
    assert_eq!(lu.solve_mut(&mut x), swapped.clone().lu().solve(&b).is_some());
    lu.factor(&DMatrix::<f32>::zeros(9, 9), 9);
    assert!(!lu.is_invertible() && !lu.solve_mut(&mut DVector::<f32>::zeros(9)));
}

#[test]
fn dense_lu_solves_like_nalgebra_lu_with_pivoting() {
    use rapier3d::dynamics::DenseLu;
    use rapier3d::na::{DMatrix, DVector};
    // A[0][0] = -4.5 is not the largest entry of its column, so the factorisation pivots.
    let n = 7;
    let a = DMatrix::<f32>::from_fn(n, n, |r, c| ((r * 7 + c * 3) % 11) as f32 - 5.0 + if r == c { 0.5 } else { 0.0 });
    let b = DVector::<f32>::from_fn(n, |r, _| r as f32 - 2.0);
    let mut lu = DenseLu::new();
    lu.factor(&a, n);
    let mut x = b.clone();
    assert!(lu.solve_mut(&mut x));
    let reference = a.clone().lu().solve(&b).unwrap();
    assert!((x - reference).amax() < 1e-4);
    // A singular matrix is reported, not solved.
    let mut singular = DenseLu::new();
    singular.factor(&DMatrix::<f32>::zeros(3, 3), 3);
    assert!(!singular.is_invertible());
    assert!(!singular.solve_mut(&mut DVector::<f32>::zeros(3)));
}

/// A robot world stepped with the PD drive of `SimEnv::step` at trot targets; before every
/// physics step `before_step` may touch the world (the user changes of the tests below).
/// `skipped`: how many start-of-step forward kinematics the pipeline skipped.
fn trot_world(
    class: TerrainClass,
    physics_steps: usize,
    skipped: &std::cell::Cell<u64>,
    mut before_step: impl FnMut(usize, &mut PhysicsWorld, &Robot),
) -> Vec<u32> {
    let mut env = patch_env(TerrainParams::nominal(class), SolverSettings::fast(), 5);
    let actuator = EnvConfig::default().actuator;
    let robot = env.robot().clone();
    let world = env.world_mut();
    for k in 0..physics_steps {
        let targets = trot_targets((k / 4) as f32 * POLICY_DT);
        let (q, qd) = (robot.joint_positions(world), robot.joint_velocities(world));
        robot.apply_pd(world, &actuator, &targets, &q, &qd);
        before_step(k, world, &robot);
        world.step();
    }
    skipped.set(robot_multibody(world, &robot).skipped_forward_kinematics());
    // Every bit of the state that the next step starts from.
    let pose = robot.base_pose(world);
    let mut bits: Vec<u32> = robot.joint_positions(world).iter().chain(&robot.joint_velocities(world)).map(|v| v.to_bits()).collect();
    bits.extend(pose.translation.to_array().iter().chain(&pose.rotation.to_array()).map(|v| v.to_bits()));
    bits
}

fn robot_multibody<'w>(world: &'w mut PhysicsWorld, robot: &Robot) -> &'w mut Multibody {
    let index = world.multibody_joints.rigid_body_link(robot.body_handles[0]).unwrap().multibody;
    world.multibody_joints.get_multibody_mut(index).unwrap()
}

/// Upstream's start of a step: forward kinematics from the root body's pose, whatever changed.
fn upstream_forward_kinematics(world: &mut PhysicsWorld, robot: &Robot) {
    let index = world.multibody_joints.rigid_body_link(robot.body_handles[0]).unwrap().multibody;
    let mb = world.multibody_joints.get_multibody_mut(index).unwrap();
    mb.forward_kinematics(&world.bodies, true);
}

#[test]
fn skipping_unchanged_kinematics_steps_bit_for_bit_like_upstream() {
    // PATCH(skip-unchanged-kinematics): the pipeline skips the start-of-step forward
    // kinematics when none of its inputs changed. Forcing it before every step (upstream's
    // behaviour) must give the same bits on every terrain class, contacts included.
    let skipped = std::cell::Cell::new(0);
    for class in TerrainClass::ALL {
        let patched = trot_world(class, 400, &skipped, |_, _, _| {});
        eprintln!("{class:?}: {} of 400 steps skipped the forward kinematics", skipped.get());
        assert!(skipped.get() >= 399, "{class:?}: only {} of 400 steps skipped the unchanged kinematics", skipped.get());
        let upstream = trot_world(class, 400, &skipped, |_, world, robot| upstream_forward_kinematics(world, robot));
        assert_eq!(patched, upstream, "{class:?}: skipping the unchanged forward kinematics changed the trajectory");
    }
}

#[test]
fn a_user_change_between_steps_still_runs_the_forward_kinematics() {
    // Moved joints (`apply_displacements`) and a moved root body (`set_position`) between two
    // steps are inputs that differ from the last forward kinematics: the step must see them as
    // upstream's does. A stale skip would start the step from the old link poses.
    let change = |k: usize, world: &mut PhysicsWorld, robot: &Robot| {
        if k % 50 == 10 {
            let mb = robot_multibody(world, robot);
            let mut displacement = vec![0.0; mb.ndofs()];
            displacement[7] = 0.05;
            mb.apply_displacements(&displacement);
        }
        if k % 50 == 30 {
            let base = robot.body_handles[0];
            let mut pose = *world.bodies[base].position();
            pose.translation.z += 0.01;
            world.bodies[base].set_position(pose, true);
        }
    };
    let skipped = std::cell::Cell::new(0);
    let unchanged = trot_world(TerrainClass::Flat, 200, &skipped, |_, _, _| {});
    let skipped_unchanged = skipped.get();
    let patched = trot_world(TerrainClass::Flat, 200, &skipped, change);
    assert_eq!(skipped.get(), skipped_unchanged - 8, "each of the 8 steps after a change must run the kinematics");
    let upstream = trot_world(TerrainClass::Flat, 200, &skipped, |k, world, robot| {
        change(k, world, robot);
        upstream_forward_kinematics(world, robot);
    });
    assert_ne!(patched, unchanged, "the changes must move the robot for this test to mean anything");
    assert_eq!(patched, upstream, "a user change between steps was not picked up by the step");
}

#[test]
fn a_cylinders_closed_form_aabb_is_parrys_support_map_aabb() {
    // PATCH(cylinder-aabb): `Collider::compute_aabb` of a cylinder in closed form, held to
    // parry's own (six support-point queries) for poses covering every axis direction.
    let mut world = PhysicsWorld::new();
    let body = world.insert_body(RigidBodyBuilder::dynamic());
    let handle = world.insert_collider(ColliderBuilder::cylinder(0.17, 0.04), Some(body));
    let mut worst = 0.0f32;
    for k in 0..500 {
        let t = k as f32 * 0.37;
        let axis = Vector::new(t.sin(), (1.3 * t).cos(), (0.7 * t).sin() + 0.1).normalize();
        let pose = Pose::new(Vector::new(t.cos(), -0.5 * t, 0.2), axis * (2.1 * t));
        let collider = &mut world.colliders[handle];
        collider.set_position(pose);
        let (ours, parry) = (collider.compute_aabb(), collider.shape().compute_aabb(&pose));
        worst = worst.max((ours.mins - parry.mins).abs().max_element()).max((ours.maxs - parry.maxs).abs().max_element());
    }
    // f32 round-off of two formulas of the same extents (~1e-7 m); a wrong axis is ~0.1 m.
    assert!(worst < 1e-5, "the closed-form cylinder AABB differs from parry's by {worst:e} m");
}
