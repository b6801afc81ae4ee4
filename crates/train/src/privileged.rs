//! What the critic may know and the robot cannot sense: the asymmetric actor-critic's
//! privileged inputs (`[ppo] privileged_critic = true`; Pinto et al. 2017, and the usual
//! practice for blind legged locomotion). The actor keeps the paper's 509 proprioceptive
//! inputs and is all that is exported; the critic, used in training only, also sees the
//! ground and the dynamics the policy has to infer, so its value (and the advantages) need
//! not guess them.
//!
//! One row of [`PRIVILEGED_DIM`] values per env, in this order:
//! - 0: ground friction under the base; 1-5: its terrain class, one-hot
//!   ([`TerrainClass::ALL`] order); 6: the env's difficulty level on that class (0-1);
//!   7: the added base mass / 10 kg; 8: base height above the ground under it, m;
//! - 9-12: foot contact (0/1), legs LF, RF, LH, RH; 13-16: foot normal force / robot weight;
//! - 17-36: per leg, the ground 5 times around the foot (under it, then 10 cm ahead,
//!   behind, left, right along the base heading): the foot sphere's lowest point minus the
//!   ground height there, m.
//!
//! The left-right mirror ([`privileged_mirror`]) swaps left and right legs and the left and
//! right samples; every value is a scalar, so no sign changes.

use loco_policy::symmetry::SignedPermutation;
use loco_sim::spec::{GRAVITY, NUM_LEGS};
use loco_sim::{SimEnv, TerrainClass};

pub const PRIVILEGED_DIM: usize = 9 + 2 * NUM_LEGS + NUM_LEGS * GROUND_SAMPLES.len();

/// Where the ground is sampled around each foot, in the base's heading frame (forward,
/// left), m: under the foot, ahead, behind, left, right.
pub const GROUND_SAMPLES: [(f32, f32); 5] = [(0.0, 0.0), (0.1, 0.0), (-0.1, 0.0), (0.0, 0.1), (0.0, -0.1)];
/// The mirror of [`GROUND_SAMPLES`]: left and right swap.
const GROUND_SAMPLE_MIRROR: [usize; 5] = [0, 1, 2, 4, 3];
/// The mirror of the legs LF, RF, LH, RH.
const LEG_MIRROR: [usize; NUM_LEGS] = [1, 0, 3, 2];
const CONTACT: usize = 9;
const FORCE: usize = CONTACT + NUM_LEGS;
const GROUND: usize = FORCE + NUM_LEGS;

/// Write the privileged row of `env` into `out` ([`PRIVILEGED_DIM`] values).
pub fn privileged_row(env: &SimEnv, out: &mut [f32]) {
    assert_eq!(out.len(), PRIVILEGED_DIM, "a privileged row has {PRIVILEGED_DIM} values");
    let s = env.state();
    let terrain = env.terrain();
    let (bx, by) = (s.base_pos[0], s.base_pos[1]);
    out[0] = terrain.friction_at(bx, by);
    let class = s.terrain_class;
    for (k, c) in TerrainClass::ALL.iter().enumerate() {
        out[1 + k] = (*c == class) as u8 as f32;
    }
    out[6] = env.difficulty[class.id() as usize];
    out[7] = env.added_base_mass / 10.0;
    out[8] = s.base_pos[2] - s.ground_height;
    let weight = env.model().total_mass() * GRAVITY;
    let (sin, cos) = (loco_sim::yaw_of(s.base_quat) as f32).sin_cos();
    for leg in 0..NUM_LEGS {
        out[CONTACT + leg] = s.foot_contact[leg] as u8 as f32;
        out[FORCE + leg] = s.foot_force[leg] / weight;
        let [fx, fy, fz] = s.foot_pos[leg];
        let bottom = fz - env.model().feet[leg].radius;
        for (k, (ahead, left)) in GROUND_SAMPLES.iter().enumerate() {
            let (x, y) = (fx + ahead * cos - left * sin, fy + ahead * sin + left * cos);
            out[GROUND + leg * GROUND_SAMPLES.len() + k] = bottom - terrain.height_at(x, y);
        }
    }
}

/// Each row's policy inputs, then its privileged row: the input of an asymmetric critic
/// and of a privileged teacher's actor (`n` rows of each, normalised or raw alike).
pub fn with_privileged_rows(obs: &[f32], privileged: &[f32], n: usize) -> Vec<f32> {
    let od = obs.len() / n.max(1);
    assert_eq!(privileged.len(), n * PRIVILEGED_DIM, "one privileged row per observation row");
    let mut c = Vec::with_capacity(n * (od + PRIVILEGED_DIM));
    for i in 0..n {
        c.extend_from_slice(&obs[i * od..(i + 1) * od]);
        c.extend_from_slice(&privileged[i * PRIVILEGED_DIM..(i + 1) * PRIVILEGED_DIM]);
    }
    c
}

/// The left-right mirror of a privileged row.
pub fn privileged_mirror() -> SignedPermutation {
    let mut source: Vec<usize> = (0..PRIVILEGED_DIM).collect();
    for leg in 0..NUM_LEGS {
        let m = LEG_MIRROR[leg];
        source[CONTACT + leg] = CONTACT + m;
        source[FORCE + leg] = FORCE + m;
        for k in 0..GROUND_SAMPLES.len() {
            source[GROUND + leg * GROUND_SAMPLES.len() + k] = GROUND + m * GROUND_SAMPLES.len() + GROUND_SAMPLE_MIRROR[k];
        }
    }
    SignedPermutation { source, sign: vec![1.0; PRIVILEGED_DIM] }
}

/// The mirror of the critic's whole input, the 509 policy inputs then the privileged row.
pub fn critic_input_mirror() -> SignedPermutation {
    let obs = loco_policy::symmetry::observation_mirror();
    let p = privileged_mirror();
    let n = obs.len();
    SignedPermutation {
        source: obs.source.iter().copied().chain(p.source.iter().map(|k| k + n)).collect(),
        sign: obs.sign.iter().copied().chain(p.sign.iter().copied()).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_sim::{EnvConfig, RobotModel, Scenario, TerrainParams};
    use std::sync::Arc;

    #[test]
    fn the_mirror_is_an_involution_that_swaps_left_and_right() {
        let m = privileged_mirror();
        let x: Vec<f32> = (0..PRIVILEGED_DIM).map(|k| k as f32).collect();
        assert_eq!(m.applied(&m.applied(&x)), x);
        let y = m.applied(&x);
        // LF contact <- RF contact; LH's left sample <- RH's right sample.
        assert_eq!(y[CONTACT], x[CONTACT + 1]);
        assert_eq!(y[GROUND + 2 * 5 + 3], x[GROUND + 3 * 5 + 4]);
        assert_eq!(y[..9], x[..9]);
        let c = critic_input_mirror();
        assert_eq!(c.len(), loco_policy::OBS_DIM + PRIVILEGED_DIM);
    }

    #[test]
    fn a_standing_robot_on_flat_ground_reads_what_the_terrain_says() {
        let model = Arc::new(RobotModel::anymal_d().unwrap());
        let scenario = Scenario::patch(TerrainParams::Flat { friction: 0.8 }, 10.0, 3).unwrap();
        let mut env = SimEnv::new(model, scenario, EnvConfig::default(), 3).unwrap();
        for _ in 0..50 {
            env.step(&loco_sim::spec::DEFAULT_JOINT_POS).unwrap();
        }
        let mut row = vec![0.0; PRIVILEGED_DIM];
        privileged_row(&env, &mut row);
        assert!((row[0] - 0.8).abs() < 1e-6, "friction {}", row[0]);
        assert_eq!(row[1..6], [1.0, 0.0, 0.0, 0.0, 0.0]);
        assert!(row[8] > 0.4 && row[8] < 0.7, "base height {}", row[8]);
        // Standing: four feet down, carrying the robot's weight between them, each on the
        // ground (its lowest point within 5 mm of it) all around.
        assert_eq!(row[CONTACT..CONTACT + 4], [1.0; 4]);
        let load: f32 = row[FORCE..FORCE + 4].iter().sum();
        assert!(load > 0.7 && load < 1.5, "feet carry {load} of the weight");
        for v in &row[GROUND..] {
            assert!(v.abs() < 0.005, "foot clearance {v}");
        }
    }
}
