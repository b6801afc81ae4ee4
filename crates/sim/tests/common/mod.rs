#![allow(dead_code)]
use std::sync::Arc;

use loco_sim::spec::{DEFAULT_JOINT_POS, POLICY_DT};
use loco_sim::*;

pub fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"))
}

pub fn patch_env(params: TerrainParams, solver: SolverSettings, seed: u64) -> SimEnv {
    let config = EnvConfig { solver, ..EnvConfig::default() };
    SimEnv::new(model(), Scenario::patch(params, 10.0, seed).unwrap(), config, seed).unwrap()
}

/// Hold the default pose for `seconds`; returns the final state.
pub fn stand(env: &mut SimEnv, seconds: f32) -> RobotState {
    for _ in 0..(seconds / POLICY_DT).round() as usize {
        env.step(&DEFAULT_JOINT_POS).unwrap();
    }
    env.state().clone()
}
