//! Left-right symmetry of the policy contract: the observation and action of the mirrored
//! robot (reflection through the base's x-z plane). ANYmal is mirror-symmetric, so a good
//! policy maps a mirrored observation to the mirrored action; training uses this to
//! double every batch (`[ppo] mirror_augmentation`, crates/train/src/ppo.rs), as rsl_rl's
//! symmetry module does.
//!
//! Each mirrored value is one source value times a sign, so the whole mirror is a signed
//! permutation ([`SignedPermutation`]); applying it twice gives the input back.
//! - joints (positions, velocities, previous action): [`loco_sim::spec::mirror_joints`];
//! - projected gravity and base linear velocity (vectors): y changes sign;
//! - base angular velocity (a pseudo-vector): x and z change sign;
//! - command: vx stays, wz changes sign.

use loco_sim::spec::{MIRROR_JOINT, MIRROR_SIGN, NUM_JOINTS};

use crate::obs::{ACTION_DIM, COMMAND_DIM, COMMAND_OFFSET, FRAME_DIM, HISTORY_LEN, OBS_DIM};

/// `out[k] = sign[k] * x[source[k]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct SignedPermutation {
    pub source: Vec<usize>,
    pub sign: Vec<f32>,
}

impl SignedPermutation {
    pub fn len(&self) -> usize {
        self.source.len()
    }
    pub fn is_empty(&self) -> bool {
        self.source.is_empty()
    }
    /// Mirror one row into `out`.
    pub fn apply(&self, x: &[f32], out: &mut [f32]) {
        assert!(
            x.len() == self.len() && out.len() == self.len(),
            "mirror of {} values given {} in, {} out",
            self.len(),
            x.len(),
            out.len()
        );
        for k in 0..self.len() {
            out[k] = self.sign[k] * x[self.source[k]];
        }
    }
    pub fn applied(&self, x: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; x.len()];
        self.apply(x, &mut out);
        out
    }
}

/// The mirror of one 33-value frame ([`crate::ProprioFrame::values`]).
fn frame_mirror() -> [(usize, f32); FRAME_DIM] {
    let mut m = [(0, 1.0); FRAME_DIM];
    for j in 0..NUM_JOINTS {
        m[j] = (MIRROR_JOINT[j], MIRROR_SIGN[j]);
        m[NUM_JOINTS + j] = (NUM_JOINTS + MIRROR_JOINT[j], MIRROR_SIGN[j]);
    }
    let vector = [1.0, -1.0, 1.0];
    let pseudo_vector = [-1.0, 1.0, -1.0];
    for k in 0..3 {
        m[24 + k] = (24 + k, vector[k]); // projected gravity
        m[27 + k] = (27 + k, vector[k]); // base linear velocity
        m[30 + k] = (30 + k, pseudo_vector[k]); // base angular velocity
    }
    m
}

/// The mirror of the 509-value policy input.
pub fn observation_mirror() -> SignedPermutation {
    let frame = frame_mirror();
    let (mut source, mut sign) = (Vec::with_capacity(OBS_DIM), Vec::with_capacity(OBS_DIM));
    for h in 0..HISTORY_LEN {
        for &(s, g) in &frame {
            source.push(h * FRAME_DIM + s);
            sign.push(g);
        }
    }
    let cmd = COMMAND_OFFSET;
    source.extend([cmd, cmd + 1]);
    sign.extend([1.0, -1.0]);
    let act = cmd + COMMAND_DIM;
    for j in 0..ACTION_DIM {
        source.push(act + MIRROR_JOINT[j]);
        sign.push(MIRROR_SIGN[j]);
    }
    SignedPermutation { source, sign }
}

/// The mirror of the 12 actions.
pub fn action_mirror() -> SignedPermutation {
    SignedPermutation { source: MIRROR_JOINT.to_vec(), sign: MIRROR_SIGN.to_vec() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::obs::{Command, ObservationHistory, ProprioFrame};
    use loco_sim::spec::mirror_joints;

    fn frame(seed: f32) -> ProprioFrame {
        let v = |k: usize| ((k as f32 + seed) * 0.37).sin();
        ProprioFrame {
            joint_pos: std::array::from_fn(v),
            joint_vel: std::array::from_fn(|j| v(j + 12)),
            projected_gravity: [v(24), v(25), v(26)],
            base_lin_vel: [v(27), v(28), v(29)],
            base_ang_vel: [v(30), v(31), v(32)],
        }
    }

    fn mirrored(f: &ProprioFrame) -> ProprioFrame {
        let [gx, gy, gz] = f.projected_gravity;
        let [vx, vy, vz] = f.base_lin_vel;
        let [wx, wy, wz] = f.base_ang_vel;
        ProprioFrame {
            // q - q_default mirrors like q because the default pose is its own mirror.
            joint_pos: mirror_joints(&f.joint_pos),
            joint_vel: mirror_joints(&f.joint_vel),
            projected_gravity: [gx, -gy, gz],
            base_lin_vel: [vx, -vy, vz],
            base_ang_vel: [-wx, wy, -wz],
        }
    }

    #[test]
    fn the_mirrored_input_is_the_input_of_the_mirrored_robot() {
        let (mut h, mut hm) = (ObservationHistory::default(), ObservationHistory::default());
        for t in 0..20 {
            let f = frame(t as f32);
            h.push(&f);
            hm.push(&mirrored(&f));
        }
        let action: [f32; 12] = std::array::from_fn(|j| 0.1 * j as f32 - 0.4);
        let cmd = Command { vx: 1.2, wz: -0.7 };
        let x = h.input(cmd, &action);
        let xm = hm.input(Command { vx: 1.2, wz: 0.7 }, &mirror_joints(&action));
        let got = observation_mirror().applied(&x);
        for k in 0..OBS_DIM {
            assert!((got[k] - xm[k]).abs() < 1e-6, "value {k}: {} vs {}", got[k], xm[k]);
        }
        assert_eq!(action_mirror().applied(&action), mirror_joints(&action).to_vec());
    }

    #[test]
    fn mirroring_twice_gives_the_input_back() {
        let m = observation_mirror();
        assert_eq!(m.len(), OBS_DIM);
        let x: Vec<f32> = (0..OBS_DIM).map(|k| (k as f32 * 0.11).cos()).collect();
        assert_eq!(m.applied(&m.applied(&x)), x);
        // A permutation: every source index once.
        let mut seen = m.source.clone();
        seen.sort();
        assert_eq!(seen, (0..OBS_DIM).collect::<Vec<_>>());
    }
}
