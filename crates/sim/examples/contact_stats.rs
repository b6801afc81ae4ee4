//! What the contact solver gets per physics step on each terrain class: the robot's
//! colliders' active contact pairs, their solver manifolds (after rapier's clustering of a
//! composite shape's manifolds), contact points and solver contacts, averaged over 350
//! policy steps of the open-loop trot and of the standing pose (`sim-bench`'s two patterns)
//! on the nominal patch of each class (after 1 s). Why waves cost twice flat per step
//! (docs/benchmarks.md):
//!   cargo run --release -p loco-sim --example contact_stats
use loco_sim::patterns::trot_targets;
use loco_sim::spec::{DEFAULT_JOINT_POS, POLICY_DT};
use loco_sim::*;
fn main() {
    let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
    for (pattern, trot) in [("trot", true), ("stand", false)] {
        for class in TerrainClass::ALL {
            let mut env =
                SimEnv::new(model.clone(), Scenario::patch(TerrainParams::nominal(class), 10.0, 1).unwrap(), EnvConfig::default(), 1)
                    .unwrap();
            let (mut pairs, mut manifolds, mut points, mut solver_contacts, mut samples) = (0usize, 0usize, 0usize, 0usize, 0usize);
            for k in 0..400 {
                let targets = if trot { trot_targets(k as f32 * POLICY_DT) } else { DEFAULT_JOINT_POS };
                env.step(&targets).unwrap();
                if k < 50 {
                    continue;
                }
                samples += 1;
                let w = env.world();
                for c in &env.robot().colliders {
                    for pair in w.narrow_phase.contact_pairs_with(c.handle) {
                        if !pair.has_any_active_contact() {
                            continue;
                        }
                        pairs += 1;
                        for m in pair.solver_manifolds() {
                            manifolds += 1;
                            points += m.points.len();
                            solver_contacts += m.data.solver_contacts.len();
                        }
                    }
                }
            }
            let s = samples as f32;
            println!(
                "{pattern} {class:?}: per step, active pairs {:.2}, solver manifolds {:.2}, points {:.2}, solver contacts {:.2}",
                pairs as f32 / s,
                manifolds as f32 / s,
                points as f32 / s,
                solver_contacts as f32 / s
            );
        }
    }
}
