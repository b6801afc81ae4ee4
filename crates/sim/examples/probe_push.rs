use std::sync::Arc;
use loco_sim::*;
use loco_sim::spec::*;
use rapier3d::math::Vector;
fn main() {
    let model = Arc::new(RobotModel::anymal_d().unwrap());
    let w = model.total_mass() * GRAVITY;
    let mut variants = vec![("fast", SolverSettings::fast()), ("default", SolverSettings::rapier_default())];
    
    
    
    
    for (name, s) in variants {
        for frac in [0.5f32, 0.7, 0.8, 0.9, 1.25] {
            let sc = Scenario::patch(TerrainParams::Flat { friction: 0.6 }, 10.0, 0).unwrap();
            let mut env = SimEnv::new(model.clone(), sc, EnvConfig { solver: s, actuator: ActuatorConfig { kp: 400.0, kd: 10.0, ..Default::default() }, ..Default::default() }, 0).unwrap();
            for _ in 0..50 { env.step(&DEFAULT_JOINT_POS).unwrap(); }
            let x0 = env.state().base_pos[0];
            let mut slip = 0.0; let mut ratio = [0.0f32;4];
            for _ in 0..75 { env.base_push_force = Vector::X * frac * 0.6 * w; let st = env.step(&DEFAULT_JOINT_POS).unwrap(); slip = st.foot_vel[3][0]; for l in 0..4 { ratio[l] = st.foot_friction_force[l] / st.foot_force[l].max(1e-3); } }
            let st = env.state();
            println!("{name:14} push {frac} muW: moved {:.3} m, foot RH vx {:.3}, fric/normal {:?} , normal {:?}", st.base_pos[0]-x0, slip, ratio.map(|r| (r*100.0).round()/100.0), st.foot_force.map(|f| f.round()));
        }
    }
}
