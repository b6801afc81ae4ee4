//! What keeps a walking robot up when its controller dies? The shipped flat policy walks
//! on flat ground at a speed for 2-3 s (40 trials, the kill lands at every gait phase);
//! then the targets freeze for the time the simulator needs to notice (its watchdog), and
//! become a fixed safe pose. Counts the falls within the next 3 s.
//!
//!     cargo run --release -p loco-train --example controller_loss -- [VX ...]
//!
//! The result chose `sim_node`'s reaction (docs/ros.md, "Faults"): after 0.1 s the
//! crouch of `loco_sim::spec::SAFE_CROUCH_JOINT_POS`, not the standing pose.
use std::sync::Arc;

use loco_policy::{ActionMapping, Command, OnnxPolicy, PolicyStep, ProprioFrame};
use loco_sim::spec::{DEFAULT_JOINT_POS, NUM_JOINTS, POLICY_DT, SAFE_CROUCH_JOINT_POS};
use loco_sim::{EnvConfig, RobotModel, Scenario, SimEnv, TerrainClass, TerrainParams};

const TRIALS: u64 = 40;

fn falls(model: &Arc<RobotModel>, policy: &mut OnnxPolicy, vx: f32, freeze_steps: usize, pose: &[f32; NUM_JOINTS]) -> u64 {
    let mapping = ActionMapping::for_model(model);
    let mut falls = 0;
    for t in 0..TRIALS {
        let sc = Scenario::patch(TerrainParams::nominal(TerrainClass::Flat), 40.0, t).unwrap();
        let mut env = SimEnv::new(model.clone(), sc, EnvConfig::default(), t).unwrap();
        let mut ps = PolicyStep::new(&ProprioFrame::from_state(env.state()));
        let mut targets = DEFAULT_JOINT_POS;
        for _ in 0..100 + (t as usize * 7) % 50 {
            let a = policy.run(&ps.input(Command { vx, wz: 0.0 })).unwrap();
            targets = ps.act(&a, &mapping).unwrap();
            env.step(&targets).unwrap();
            ps.observe(&ProprioFrame::from_state(env.state()));
        }
        for k in 0..(3.0 / POLICY_DT) as usize {
            if k == freeze_steps {
                targets = *pose;
            }
            if env.step(&targets).unwrap().fallen() {
                falls += 1;
                break;
            }
        }
    }
    falls
}

fn main() {
    let model = Arc::new(RobotModel::anymal_d().expect("shipped URDF"));
    let mut policy =
        OnnxPolicy::load(&loco_sim::repo_root().join("policies/flat.onnx"), 1).expect("policies/flat.onnx and the ONNX Runtime");
    let speeds: Vec<f32> = std::env::args().skip(1).map(|s| s.parse().expect("speeds in m/s")).collect();
    let speeds = if speeds.is_empty() { vec![0.4, 0.8, 1.5, 2.0] } else { speeds };
    println!("| vx (m/s) | watchdog | falls, standing pose | falls, safe crouch |");
    println!("|---|---|---|---|");
    for vx in speeds {
        for freeze in [5, 10, 25] {
            let stand = falls(&model, &mut policy, vx, freeze, &DEFAULT_JOINT_POS);
            let crouch = falls(&model, &mut policy, vx, freeze, &SAFE_CROUCH_JOINT_POS);
            println!("| {vx} | {:.1} s | {stand}/{TRIALS} | {crouch}/{TRIALS} |", freeze as f32 * POLICY_DT);
        }
    }
}
