use std::sync::Arc;
use loco_sim::*;
use loco_sim::spec::*;
fn main() {
    let model = Arc::new(RobotModel::anymal_d().unwrap());
    for b in &model.bodies { println!("{} parent {:?} mass {} com {:?} ncol {}", b.name, b.parent, b.mass, b.com, b.colliders.len()); }
    let sc = Scenario::patch(TerrainParams::nominal(TerrainClass::Flat), 10.0, 0).unwrap();
    let mut env = SimEnv::new(model, sc, EnvConfig::default(), 0).unwrap();
    let s = env.state().clone();
    println!("t0 base {:?} feet {:?} q {:?}", s.base_pos, s.foot_pos, s.joint_pos);
    for i in 0..500 {
        let s = env.step(&DEFAULT_JOINT_POS).unwrap().clone();
        if i % 25 == 0 { println!("step {i} base {:?} g {:?} feetz {:?} force {:?} q {:?}", s.base_pos, s.projected_gravity, s.foot_pos.map(|f| f[2]), s.foot_force, s.joint_pos); }
    }
}
