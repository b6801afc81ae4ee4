//! The standing robot settles and stays up on every terrain class, and its rest
//! pose matches the one MuJoCo computes for the same URDF and gains.
mod common;
use common::*;
use loco_sim::spec::DEFAULT_JOINT_POS;
use loco_sim::*;

/// Band for the base height above the ground under it after 10 s: the kinematic
/// height is 0.589 m; under kp 80 the knees sag ~0.25 rad, which both rapier and
/// MuJoCo put at 0.542-0.544 m on flat ground. Waves and boxes shift the ground under
/// the base relative to the feet by up to the terrain amplitude, hence the band.
const HEIGHT_BAND: (f32, f32) = (0.45, 0.65);

#[test]
fn stands_ten_seconds_on_every_class_at_nominal_parameters() {
    for class in TerrainClass::ALL {
        let mut params = TerrainParams::nominal(class);
        if class == TerrainClass::FlatOil {
            // The fixed default pose splays below mu ~0.53 (docs/sim.md): the oil class
            // is meant to be too slippery to stand in it without a policy. Standing is
            // checked at the top of the splay-free range.
            params = params.with_friction(0.6);
        }
        let mut env = patch_env(params, SolverSettings::fast(), 1);
        let s = stand(&mut env, 10.0);
        let h = s.base_pos[2] - s.ground_height;
        assert!(s.is_finite(), "{class}: NaN in state");
        assert!(!s.fallen(), "{class}: fell ({s:?})");
        assert!(s.projected_gravity[2] < -0.98, "{class}: not upright: {:?}", s.projected_gravity);
        assert!(h > HEIGHT_BAND.0 && h < HEIGHT_BAND.1, "{class}: base height {h} outside {HEIGHT_BAND:?}");
        assert_eq!(s.terrain_class, class);
        assert!(s.foot_contact.iter().all(|c| *c), "{class}: all four feet should carry load: {:?}", s.foot_force);
    }
}

/// Reference from `launch_scripts/mujoco_anymal.py stand` (MuJoCo 4.0.1, same URDF,
/// kp 80 / kd 2, elliptic cone, flat ground mu 1, 10 s).
const MUJOCO_REST: [f32; 12] = [0.0011, 0.5196, -1.0511, -0.0011, 0.5196, -1.0511, 0.0010, -0.5417, 1.0260, -0.0011, -0.5418, 1.0260];
const MUJOCO_BASE_Z: f32 = 0.5438;

#[test]
fn rest_pose_matches_mujoco_within_002_rad() {
    let mut env = patch_env(TerrainParams::Flat { friction: 1.0 }, SolverSettings::fast(), 0);
    let s = stand(&mut env, 10.0);
    for (j, (q, rest)) in s.joint_pos.iter().zip(MUJOCO_REST).enumerate() {
        let d = (q - rest).abs();
        assert!(d < 0.02, "joint {j}: rapier {} vs MuJoCo {} (diff {d})", s.joint_pos[j], MUJOCO_REST[j]);
    }
    assert!((s.base_pos[2] - MUJOCO_BASE_Z).abs() < 0.01, "base z {}", s.base_pos[2]);
}

#[test]
fn default_pose_splays_on_oil_below_the_threshold() {
    // Both engines: holds at mu 0.56, splays at 0.50 (docs/sim.md, "Oil friction").
    let mut env = patch_env(TerrainParams::FlatOil { friction: 0.56 }, SolverSettings::fast(), 0);
    assert!(stand(&mut env, 10.0).base_pos[2] > 0.5);
    let mut env = patch_env(TerrainParams::FlatOil { friction: 0.50 }, SolverSettings::fast(), 0);
    let s = stand(&mut env, 10.0);
    assert!(s.base_pos[2] < 0.35, "expected the splay, base at {}", s.base_pos[2]);
    assert!(s.joint_pos[0].abs() > 0.15 || (s.joint_pos[2] - DEFAULT_JOINT_POS[2]).abs() > 0.35);
}

#[test]
fn standing_also_works_with_rapier_default_solver() {
    let mut env = patch_env(TerrainParams::Flat { friction: 1.0 }, SolverSettings::rapier_default(), 0);
    let s = stand(&mut env, 3.0);
    assert!(!s.fallen() && (s.base_pos[2] - MUJOCO_BASE_Z).abs() < 0.02);
}
