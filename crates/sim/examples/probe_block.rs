use loco_sim::*;
use loco_sim::ground::build_ground;
use loco_sim::physics::robot_groups;
use loco_sim::spec::*;
use rand::SeedableRng;
use rapier3d::math::Vector;
use rapier3d::prelude::*;
fn main() {
    let mut variants = vec![("fast", SolverSettings::fast()), ("default", SolverSettings::rapier_default())];
    let mut v = SolverSettings::fast(); v.solver_iterations = 2; variants.push(("it2", v));
    let mut v = SolverSettings::fast(); v.internal_pgs_iterations = 2; variants.push(("pgs2", v));
    let mut v = SolverSettings::fast(); v.coulomb_friction = false; variants.push(("fast_simpl", v));
    for (name, s) in variants { for shape in ["box", "ball"] {
        let mu = 0.5; let m = 10.0;
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        world.integration_parameters = s.integration_parameters();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        build_ground(&mut world, &Terrain::patch(&TerrainParams::Flat { friction: mu }, 20.0, &mut rng).unwrap());
        let (sh, z) = if shape == "box" { (ColliderBuilder::cuboid(0.2, 0.2, 0.1), 0.1) } else { (ColliderBuilder::ball(0.05), 0.05) };
        let b = world.insert_body(RigidBodyBuilder::dynamic().translation(Vector::new(0.0, 0.0, z)).can_sleep(false));
        if shape == "ball" { world.bodies[b].lock_rotations(true, true); }
        world.insert_collider(sh.mass(m).friction(1.0).friction_combine_rule(CoefficientCombineRule::Multiply).collision_groups(robot_groups()), Some(b));
        for _ in 0..100 { world.step(); }
        world.bodies[b].set_linvel(Vector::new(2.0, 0.0, 0.0), true);
        let mut vs = vec![];
        for _ in 0..60 { world.step(); vs.push(world.bodies[b].linvel().x); }
        let d = |a: usize, c: usize| (vs[a] - vs[c]) / ((c - a) as f32 * PHYSICS_DT);
        println!("{name:8} {shape}: decel steps0-1 {:.2}, 1-20 {:.3}, 20-40 {:.3} (mu g = {:.3})", d(0,1), d(1,20), d(20,40), mu*GRAVITY);
    }}
}
