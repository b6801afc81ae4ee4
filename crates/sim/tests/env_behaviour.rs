//! Determinism, vectorized env equality, PD tracking, class map, oil slip, bad input.
mod common;
use std::sync::Arc;

use common::*;
use loco_sim::spec::{DEFAULT_JOINT_POS, POLICY_DT};
use loco_sim::*;

use loco_sim::patterns::trot_targets as trot;

fn randomized() -> Scenario {
    Scenario::Randomized {
        ranges: TerrainRanges::default(),
        class: None,
        patch_size: 8.0,
        added_mass: Range::new(-2.0, 5.0),
        crossings: Default::default(),
    }
}

#[test]
fn same_seed_and_actions_give_bit_identical_states() {
    let run = || {
        let mut env = SimEnv::new(model(), randomized(), EnvConfig::default(), 42).unwrap();
        let mut states = Vec::new();
        for k in 0..100 {
            states.push(env.step(&trot(k as f32 * POLICY_DT)).unwrap().clone());
        }
        env.reset(7).unwrap();
        for k in 0..50 {
            states.push(env.step(&trot(k as f32 * POLICY_DT)).unwrap().clone());
        }
        states
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b, "two runs with the same seed diverged");
    // And a different seed gives a different episode.
    let mut env = SimEnv::new(model(), randomized(), EnvConfig::default(), 43).unwrap();
    let other = env.step(&trot(0.0)).unwrap().clone();
    assert_ne!(other, a[0]);
}

#[test]
fn vectorized_env_equals_n_single_envs() {
    let seeds = [3u64, 5, 8, 13];
    let mut vec_env = VecEnv::new(model(), randomized(), EnvConfig::default(), &seeds).unwrap();
    let mut singles: Vec<SimEnv> = seeds.iter().map(|&s| SimEnv::new(model(), randomized(), EnvConfig::default(), s).unwrap()).collect();
    for k in 0..60 {
        let targets: Vec<f32> = (0..seeds.len()).flat_map(|i| trot(k as f32 * POLICY_DT + i as f32 * 0.1)).collect();
        vec_env.step(&targets).unwrap();
        for (i, e) in singles.iter_mut().enumerate() {
            e.step(&trot(k as f32 * POLICY_DT + i as f32 * 0.1)).unwrap();
        }
        if k == 30 {
            vec_env.reset(2, 99).unwrap();
            singles[2].reset(99).unwrap();
        }
    }
    for (i, e) in singles.iter().enumerate() {
        assert_eq!(vec_env.env(i).state(), e.state(), "env {i} differs from its single twin");
    }
    assert!(matches!(vec_env.reset(9, 0), Err(SimError::EnvIndex { index: 9, count: 4 })));
}

#[test]
fn pd_tracks_targets_and_clips_torque() {
    let mut env = patch_env(TerrainParams::Flat { friction: 1.0 }, SolverSettings::fast(), 0);
    stand(&mut env, 1.0);
    // A step in LF_HFE: the joint follows and the torque never exceeds the effort limit.
    let mut q = DEFAULT_JOINT_POS;
    q[1] += 0.3;
    let mut peak: f32 = 0.0;
    for _ in 0..25 {
        let s = env.step(&q).unwrap();
        peak = peak.max(s.joint_torque.iter().fold(0.0f32, |m, t| m.max(t.abs())));
    }
    let s = env.state();
    assert!((s.joint_pos[1] - q[1]).abs() < 0.1, "LF_HFE at {} for target {}", s.joint_pos[1], q[1]);
    assert!(peak <= 80.0 + 1e-3, "torque {peak} above the 80 Nm effort limit");
    // A huge step saturates: 80 Nm at rest, then the torque-speed line
    // 120 (1 - qdot / 7.5) caps it as the joint speeds up.
    q[1] = DEFAULT_JOINT_POS[1] + 3.0;
    let s = env.step(&q).unwrap();
    let (tau, qd) = (s.joint_torque[1], s.joint_vel[1]);
    let cap = (120.0 * (1.0 - qd / 7.5)).min(80.0);
    assert!(qd > 1.0 && tau <= cap + 5.0 && tau > 0.5 * cap, "tau {tau} at qdot {qd} (cap {cap})");
}

#[test]
fn class_map_answers_at_known_track_points() {
    let track = Track::multi_terrain().unwrap();
    assert_eq!(track.segments.len(), 13);
    assert!((track.length() - 65.0).abs() < 1e-4);
    let t = track.terrain();
    for (x, class) in [
        (2.5, TerrainClass::Flat),
        (7.5, TerrainClass::Waves),
        (12.5, TerrainClass::FlatOil),
        (17.5, TerrainClass::Boxes),
        (32.5, TerrainClass::SteppingStones),
        (37.5, TerrainClass::FlatOil),
        (62.5, TerrainClass::Flat),
        (-1.0, TerrainClass::Flat),
    ] {
        assert_eq!(t.class_at(x, 0.3), class, "class at x = {x}");
    }
    assert!((t.friction_at(12.5, 0.0) - 0.3).abs() < 1e-6);
    assert!((t.friction_at(37.5, 0.0) - 0.25).abs() < 1e-6);
    // The robot reports the class under its base.
    let mut env = SimEnv::new(model(), Scenario::Fixed { terrain: Arc::new(t), spawn: [12.5, 0.0, 0.0] }, EnvConfig::default(), 0).unwrap();
    assert_eq!(env.step(&DEFAULT_JOINT_POS).unwrap().terrain_class, TerrainClass::FlatOil);
}

/// The class ahead of the base along its heading (the look-ahead selector's input).
#[test]
fn the_class_ahead_follows_the_heading() {
    let t = Arc::new(Track::multi_terrain().unwrap().terrain());
    // On the first oil patch (10-15 m), 0.5 m before the low boxes, facing +x.
    let env = SimEnv::new(model(), Scenario::Fixed { terrain: t.clone(), spawn: [14.5, 0.0, 0.0] }, EnvConfig::default(), 0).unwrap();
    assert_eq!(env.class_ahead(0.0), TerrainClass::FlatOil);
    assert_eq!(env.class_ahead(0.3), TerrainClass::FlatOil);
    assert_eq!(env.class_ahead(1.0), TerrainClass::Boxes);
    // Facing -x, 5 m ahead is back in the gentle waves (5-10 m).
    let back = Scenario::Fixed { terrain: t, spawn: [14.5, 0.0, std::f32::consts::PI] };
    let env = SimEnv::new(model(), back, EnvConfig::default(), 0).unwrap();
    assert_eq!(env.class_ahead(5.0), TerrainClass::Waves);
}

#[test]
fn ground_colliders_match_the_height_map() {
    // The wave heightfield must be where the class map says (parry heightfields are
    // Y-up and column-major: an easy place for a flipped axis).
    let params = TerrainParams::Waves { friction: 1.0, amplitude: 0.15, wavelength: 2.0 };
    let mut env = patch_env(params, SolverSettings::fast(), 5);
    let s = stand(&mut env, 2.0);
    for leg in 0..4 {
        let [x, y, z] = s.foot_pos[leg];
        let ground = env.terrain().height_at(x, y);
        let gap = z - 0.031455 - ground;
        assert!(gap.abs() < 0.015, "foot {leg} at z {z}, ground {ground} (gap {gap})");
    }
}

#[test]
fn oil_lets_feet_slip_where_flat_friction_does_not() {
    let slip = |params: TerrainParams| {
        let mut env = patch_env(params, SolverSettings::fast(), 0);
        // The default stance pushes the feet outward with friction/normal ~0.5:
        // held on mu 1, it slides on oil.
        let (mut sum, mut n) = (0.0, 0);
        for _ in 0..100 {
            let s = env.step(&DEFAULT_JOINT_POS).unwrap();
            for leg in 0..4 {
                if s.foot_contact[leg] {
                    sum += s.foot_slip_speed[leg];
                    n += 1;
                }
            }
        }
        sum / n.max(1) as f32
    };
    let flat = slip(TerrainParams::Flat { friction: 1.0 });
    let oil = slip(TerrainParams::FlatOil { friction: 0.25 });
    assert!(flat < 0.02, "feet slip {flat} m/s on mu 1.0");
    assert!(oil > 2.0 * flat && oil > 0.1, "oil slip {oil} m/s vs flat {flat} m/s");
}

#[test]
fn bad_actions_are_rejected_without_moving_the_robot() {
    let mut env = patch_env(TerrainParams::Flat { friction: 1.0 }, SolverSettings::fast(), 0);
    stand(&mut env, 0.2);
    let before = env.state().clone();
    let mut nan = DEFAULT_JOINT_POS;
    nan[4] = f32::NAN;
    let e = env.step(&nan).unwrap_err().to_string();
    assert!(e.contains("target 4 (RF_HFE) is NaN"), "{e}");
    let mut inf = DEFAULT_JOINT_POS;
    inf[0] = f32::INFINITY;
    assert!(env.step(&inf).unwrap_err().to_string().contains("LF_HAA"));
    let mut far = DEFAULT_JOINT_POS;
    far[0] = 2.0; // HAA limit is about +-0.7 rad
    let e = env.step(&far).unwrap_err().to_string();
    assert!(e.contains("outside the joint limits"), "{e}");
    let e = env.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("expected 12 joint targets, got 5"), "{e}");
    assert_eq!(env.state(), &before, "a rejected action must not step the simulation");
    assert_eq!(env.targets(), &DEFAULT_JOINT_POS, "the last valid targets are kept");
    // The vectorized env validates every env before stepping any.
    let mut v =
        VecEnv::new(model(), Scenario::patch(TerrainParams::Flat { friction: 1.0 }, 6.0, 0).unwrap(), EnvConfig::default(), &[0, 1])
            .unwrap();
    let mut t: Vec<f32> = [DEFAULT_JOINT_POS, DEFAULT_JOINT_POS].concat();
    t[12 + 3] = f32::NAN;
    let e = v.step(&t).unwrap_err().to_string();
    assert!(e.contains("env 1"), "{e}");
    assert_eq!(v.env(0).state().step, 0);
    assert!(v.step(&t[..20]).unwrap_err().to_string().contains("expected 2 x 12"));
}

#[test]
fn crossings_start_episodes_on_a_stripe_of_another_class_and_share_zero_changes_nothing() {
    let scenario = |share: f32| Scenario::Randomized {
        ranges: TerrainRanges::default(),
        class: Some(TerrainClass::Boxes),
        patch_size: 16.0,
        added_mass: Range::new(0.0, 0.0),
        crossings: Crossings { share, from: [0.0, 1.0, 3.0, 0.0, 0.0], ..Default::default() },
    };
    let mut spawned_on = std::collections::BTreeMap::new();
    let mut env = SimEnv::new(model(), scenario(1.0), EnvConfig::default(), 0).unwrap();
    for seed in 0..40 {
        env.reset(seed).unwrap();
        // The episode is a boxes episode (its patch, its curriculum), started on the stripe.
        assert_eq!(env.current_params.map(|p| p.class()), Some(TerrainClass::Boxes));
        let from = env.state().terrain_class;
        assert!(matches!(from, TerrainClass::FlatOil | TerrainClass::Waves), "seed {seed}: spawned on {from}");
        *spawned_on.entry(from.name()).or_insert(0) += 1;
        assert_eq!(env.terrain().class_at(7.5, 0.0), TerrainClass::Boxes);
        assert_eq!(env.terrain().class_at(-7.5, 0.0), TerrainClass::Boxes);
    }
    // The weights 1 : 3 are honoured (about 10 : 30 of 40).
    assert!((4..=18).contains(&spawned_on["flat_oil"]), "{spawned_on:?}");
    // share 0: exactly the plain patch the scenario built before crossings existed (the
    // same random stream: seed -> the class's parameters -> the patch).
    let mut plain = SimEnv::new(model(), scenario(0.0), EnvConfig::default(), 0).unwrap();
    for seed in 0..5 {
        plain.reset(seed).unwrap();
        let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(seed);
        let params = TerrainRanges::default().sample_params_at(TerrainClass::Boxes, 1.0, &mut rng);
        assert_eq!(plain.terrain(), &Terrain::patch(&params, 16.0, &mut rng).unwrap(), "seed {seed}");
        assert_eq!(plain.state().terrain_class, TerrainClass::Boxes);
    }
    // Bad settings are named.
    let bad = Crossings { share: 1.5, ..Default::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("share must be in [0, 1]"));
    let bad = Crossings { stripe_edge: Range::new(0.3, 1.0), ..Default::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("stripe_edge"));
    let bad = Crossings { from: [0.0; 5], ..Default::default() };
    assert!(bad.validate().unwrap_err().to_string().contains("positive sum"));
}

/// `foot_ground_height` is the analytic ground under each foot: standing on flat ground a
/// foot centre is one foot radius above it; on boxes each foot reads its own box.
#[test]
fn the_ground_under_each_foot_is_the_terrain_there() {
    let mut env = patch_env(TerrainParams::nominal(TerrainClass::Flat), SolverSettings::fast(), 3);
    let s = stand(&mut env, 1.0);
    for l in 0..4 {
        assert!(s.foot_ground_height[l].abs() < 1e-6, "{:?}", s.foot_ground_height);
        let clearance = s.foot_pos[l][2] - s.foot_ground_height[l];
        assert!((clearance - 0.0315).abs() < 0.005, "foot {l} centre {clearance} m above the ground");
    }
    let mut env = patch_env(TerrainParams::nominal(TerrainClass::Boxes), SolverSettings::fast(), 3);
    for k in 0..100 {
        env.step(&trot(k as f32 * POLICY_DT)).unwrap();
    }
    let s = env.state().clone();
    for l in 0..4 {
        let [x, y, _] = s.foot_pos[l];
        assert_eq!(s.foot_ground_height[l], env.terrain().height_at(x, y));
    }
}
