//! Open-loop target patterns for benchmarks and tests (not a gait controller).

use crate::spec::{DEFAULT_JOINT_POS, NUM_JOINTS, NUM_LEGS};

/// Trot-like PD targets at time t: diagonal pairs (LF+RH, RF+LH) swing HFE by
/// +-0.3 rad at 2 Hz and flex the knee by up to 0.5 rad in the swing half.
/// launch_scripts/mujoco_anymal.py uses the same pattern for the side-by-side bench.
pub fn trot_targets(t: f32) -> [f32; NUM_JOINTS] {
    let mut q = DEFAULT_JOINT_POS;
    for leg in 0..NUM_LEGS {
        let phase = if leg == 0 || leg == 3 { 0.0 } else { std::f32::consts::PI };
        let s = (std::f32::consts::TAU * 2.0 * t + phase).sin();
        let knee_sign = if leg < 2 { 1.0 } else { -1.0 };
        q[leg * 3 + 1] += 0.3 * s;
        q[leg * 3 + 2] -= 0.5 * knee_sign * s.max(0.0);
    }
    q
}
