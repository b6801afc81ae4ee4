//! Contact fidelity with the shipped fast solver settings: a policy exploits any
//! artefact, so friction must behave as Coulomb says. Each check also runs against
//! rapier's default solver settings; docs/sim.md compares both with MuJoCo.
mod common;
use common::*;
use loco_sim::ground::build_ground;
use loco_sim::physics::robot_groups;
use loco_sim::spec::{DEFAULT_JOINT_POS, GRAVITY, PHYSICS_DT, POLICY_DT};
use loco_sim::*;
use rand::SeedableRng;
use rapier3d::math::Vector;
use rapier3d::prelude::*;

type NamedSettings = (&'static str, fn() -> SolverSettings);
const SETTINGS: [NamedSettings; 2] = [("fast", SolverSettings::fast), ("rapier_default", SolverSettings::rapier_default)];

/// A world with flat ground of friction `mu` and one dynamic body of `shape`.
fn world_with_body(mu: f32, solver: &SolverSettings, shape: ColliderBuilder, mass: f32, z: f32) -> (PhysicsWorld, RigidBodyHandle) {
    let mut world = PhysicsWorld::new();
    world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
    solver.apply_to(&mut world);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let terrain = Terrain::patch(&TerrainParams::Flat { friction: mu }, 20.0, &mut rng).unwrap();
    build_ground(&mut world, &terrain, solver.analytic_wave_feet);
    let rb = world.insert_body(RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.0, z)).can_sleep(false));
    world.insert_collider(
        shape.mass(mass).friction(1.0).friction_combine_rule(CoefficientCombineRule::Multiply).collision_groups(robot_groups()),
        Some(rb),
    );
    (world, rb)
}

/// The robot tests are about friction, not about the PD stance: with kp 80 the
/// compliant legs let the robot pitch over (front legs collapse under the shifted
/// load) at ~0.3 W, long before friction is reached. A stiff stance (kp 400, kd 10)
/// keeps the geometry, so sliding can only come from the contacts.
fn stiff_env(mu: f32, solver: SolverSettings) -> SimEnv {
    let config =
        EnvConfig { solver, actuator: ActuatorConfig { kp: 400.0, kd: 10.0, ..ActuatorConfig::default() }, ..EnvConfig::default() };
    SimEnv::new(model(), Scenario::patch(TerrainParams::Flat { friction: mu }, 10.0, 0).unwrap(), config, 0).unwrap()
}

fn settle(world: &mut PhysicsWorld, steps: usize) {
    for _ in 0..steps {
        world.step();
    }
}

#[test]
fn block_sticks_below_mu_m_g_and_slides_at_mu_g() {
    let (mu, m) = (0.5, 10.0);
    for (name, s) in SETTINGS {
        let solver = s();
        // Push at 0.8 mu m g: static friction holds.
        let (mut w, b) = world_with_body(mu, &solver, ColliderBuilder::cuboid(0.2, 0.2, 0.1), m, 0.1);
        settle(&mut w, 100);
        let x0 = w.bodies[b].translation().x;
        for _ in 0..200 {
            w.bodies[b].reset_forces(true);
            w.bodies[b].add_force(Vector::new(0.8 * mu * m * GRAVITY, 0.0, 0.0), true);
            w.step();
        }
        let drift = w.bodies[b].translation().x - x0;
        assert!(drift.abs() < 2e-3, "{name}: block crept {drift} m under 0.8 mu m g");

        // Launched at 2 m/s with no force: decelerates at mu g.
        let (mut w, b) = world_with_body(mu, &solver, ColliderBuilder::cuboid(0.2, 0.2, 0.1), m, 0.1);
        settle(&mut w, 100);
        w.bodies[b].set_linvel(Vector::new(2.0, 0.0, 0.0), true);
        w.step();
        let v0 = w.bodies[b].linvel().x;
        let n = 40;
        settle(&mut w, n);
        let v1 = w.bodies[b].linvel().x;
        let decel = (v0 - v1) / (n as f32 * PHYSICS_DT);
        let expected = mu * GRAVITY;
        assert!((decel - expected).abs() / expected < 0.05, "{name}: deceleration {decel} vs mu g {expected}");

        // Pushed at 1.5 mu m g: accelerates at (F - mu m g) / m.
        let (mut w, b) = world_with_body(mu, &solver, ColliderBuilder::cuboid(0.2, 0.2, 0.1), m, 0.1);
        settle(&mut w, 100);
        let f = 1.5 * mu * m * GRAVITY;
        let mut v_start = 0.0;
        for k in 0..100 {
            w.bodies[b].reset_forces(true);
            w.bodies[b].add_force(Vector::new(f, 0.0, 0.0), true);
            w.step();
            if k == 19 {
                v_start = w.bodies[b].linvel().x;
            }
        }
        let acc = (w.bodies[b].linvel().x - v_start) / (80.0 * PHYSICS_DT);
        let expected = (f - mu * m * GRAVITY) / m;
        assert!((acc - expected).abs() / expected < 0.05, "{name}: acceleration {acc} vs {expected}");
    }
}

/// The probe's skating hind feet: a lightly loaded sphere (a foot, 0.8 kg, pressed
/// with only a few N) dragged sideways. Friction must be mu x normal force, not less.
#[test]
fn lightly_loaded_foot_cannot_slide_faster_than_friction_allows() {
    let mu = 1.0;
    for (name, s) in SETTINGS {
        let solver = s();
        for (m, press) in [(0.8f32, 0.0f32), (0.8, 20.0)] {
            let (mut w, b) = world_with_body(mu, &solver, ColliderBuilder::ball(0.031455), m, 0.0315);
            // A foot is held by its shank: it cannot roll like a free ball.
            w.bodies[b].lock_rotations(true, true);
            settle(&mut w, 50);
            let normal = m * GRAVITY + press;
            // Drag at 1.5 mu N: the net force is 0.5 mu N, so a = 0.5 mu N / m.
            let drag = 1.5 * mu * normal;
            let mut v20 = 0.0;
            for k in 0..60 {
                w.bodies[b].reset_forces(true);
                w.bodies[b].add_force(Vector::new(drag, 0.0, -press), true);
                w.step();
                if k == 19 {
                    v20 = w.bodies[b].linvel().x;
                }
            }
            let acc = (w.bodies[b].linvel().x - v20) / (40.0 * PHYSICS_DT);
            let friction_over_normal = (drag - m * acc) / normal;
            assert!(
                (friction_over_normal - mu).abs() < 0.05,
                "{name}: sliding sphere (N = {normal} N) has friction/normal {friction_over_normal}, expected {mu}"
            );
            // Spheres roll: torque from friction spins the ball; the contact-point slip
            // is what friction resists. With a free ball, rolling without slipping needs
            // only 2/7 of the drag, so a *held* foot (no rotation: a shank) is the case
            // that matters; see the robot tests below.
        }
    }
}

#[test]
fn standing_robot_holds_on_an_incline_below_atan_mu_and_slides_above() {
    // Tilting gravity is an incline without re-meshing the ground.
    let mu = 0.8f32; // atan = 38.7 deg
    for (name, s) in SETTINGS {
        for (deg, should_hold) in [(20.0f32, true), (45.0, false)] {
            let mut env = stiff_env(mu, s());
            stand(&mut env, 1.0);
            let a = deg.to_radians();
            env.world_mut().gravity = Vector::new(GRAVITY * a.sin(), 0.0, -GRAVITY * a.cos());
            let x0 = env.state().base_pos[0];
            let st = stand(&mut env, 2.0);
            let slid = st.base_pos[0] - x0;
            if should_hold {
                assert!(slid.abs() < 0.03, "{name}: slid {slid} m on a {deg} deg incline (atan mu = 38.7 deg)");
            } else {
                assert!(slid > 0.5, "{name}: only {slid} m on {deg} deg, above atan mu it must slide");
            }
        }
    }
}

#[test]
fn standing_robot_resists_a_push_up_to_mu_times_weight() {
    // Pushed at the base. Judged by how far the *feet* slide (the base also moves by
    // leg compliance). Forward: the stance is 1 m long, so the robot tips only near
    // ~0.9 W. Sideways it would tip at ~0.57 W, before friction is reached at mu 0.6,
    // so sideways only holding is checked. The load shifts to the front feet, which
    // saturate first (friction/normal = mu there) while the hind feet hold the rest:
    // at 0.5 mu W the feet stay put (at 0.7 mu W they creep ~2 cm in 1.5 s: docs/sim.md);
    // at 1.25 mu W all of them slide.
    let mu = 0.6f32;
    let weight = model().total_mass() * GRAVITY;
    for (name, s) in SETTINGS {
        for (fraction, dir, should_hold) in [(0.5f32, Vector::X, true), (0.5, Vector::Y, true), (1.25, Vector::X, false)] {
            let mut env = stiff_env(mu, s());
            stand(&mut env, 1.0);
            let f0 = env.state().foot_pos;
            for _ in 0..(1.5 / POLICY_DT) as usize {
                env.base_push_force = dir * (fraction * mu * weight);
                env.step(&DEFAULT_JOINT_POS).unwrap();
            }
            let f1 = env.state().foot_pos;
            let slide = (0..4).map(|l| (f1[l][0] - f0[l][0]) * dir.x + (f1[l][1] - f0[l][1]) * dir.y).sum::<f32>() / 4.0;
            if should_hold {
                // 2 cm: the foot spheres also roll (r = 3 cm) as the legs lean under the push.
                assert!(slide.abs() < 0.02, "{name}: feet slid {slide} m under {fraction} mu W along {dir:?}");
            } else {
                assert!(slide > 0.5, "{name}: feet slid only {slide} m under {fraction} mu W");
            }
        }
    }
}

#[test]
fn contact_is_decided_by_force_not_by_prediction_distance() {
    // At spawn the feet hover ~1 cm above the ground, inside rapier's default 2 cm
    // prediction distance: rapier already reports an active contact, but no force
    // acts, so the foot is not in contact. Once the robot lands, it is.
    let mut env = patch_env(TerrainParams::Flat { friction: 1.0 }, SolverSettings::rapier_default(), 0);
    let s = env.step(&DEFAULT_JOINT_POS).unwrap().clone();
    let clearance = s.foot_pos[0][2] - 0.031455 - s.ground_height;
    assert!(clearance > 0.005 && clearance < 0.02, "clearance {clearance}");
    let foot = env.robot().foot_colliders[0];
    let rapier_says = env.world().narrow_phase.contact_pairs_with(foot).any(|p| p.has_any_active_contact());
    assert!(rapier_says, "rapier's flag should already be set within the prediction distance");
    assert!(s.foot_contact.iter().all(|c| !c), "hovering feet reported in contact: {:?} N", s.foot_force);
    let s = stand(&mut env, 0.5);
    assert!(s.foot_contact.iter().all(|c| *c), "{:?}", s.foot_force);
}
