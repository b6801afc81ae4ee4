//! Handover episodes (`[handover]`, `loco_train::handover`) through the real trainer: the
//! driver of the stripe's class acts while the base is on the stripe, the learner on its
//! own ground, the update learns only from the learner's rows, and the settings are kept
//! and checked.

use std::collections::BTreeMap;
use std::sync::Arc;

use loco_policy::OBS_DIM;
use loco_sim::spec::NUM_JOINTS;
use loco_sim::{Crossings, RobotModel, TerrainClass};
use loco_train::distill::{Teacher, Teachers};
use loco_train::handover::{HandoverConfig, Handovers};
use loco_train::nn::Mlp;
use loco_train::normalizer::Normalizer;
use loco_train::ppo::PpoConfig;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{TrainConfig, Trainer};
use rand::SeedableRng;

const ENVS: usize = 8;
/// The driver's action, whatever it sees: a crouch, far from anything a fresh policy samples.
const CROUCH: [f32; 3] = [0.0, 0.3, -0.3];

fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"))
}

/// A boxes run whose episodes start, half of them, on a stripe of waves.
fn config() -> TrainConfig {
    let mut task = TaskConfig::new(ENVS, Some(TerrainClass::Boxes), RewardTable::paper());
    task.patch_size = 6.0;
    task.crossings = Crossings { share: 0.5, from: [0.0, 0.0, 1.0, 0.0, 0.0], ..Default::default() };
    TrainConfig {
        name: "handover".into(),
        task,
        ppo: PpoConfig { hidden: vec![32], ..Default::default() },
        steps_per_env: 8,
        checkpoint_every: 1,
        seed: 11,
        command_line: String::new(),
        git_revision: String::new(),
        init_from: None,
        distill: None,
        handover: Some(HandoverConfig {
            drivers: BTreeMap::from([("waves".to_string(), "unused: the test sets its driver".into())]),
            max_drive_s: 4.0,
            lookahead_m: 0.0,
            learner_s: None,
        }),
    }
}

fn crouching_waves_driver(max_drive_s: f64) -> Handovers {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut actor = Mlp::<f32>::new(&[OBS_DIM, 8, NUM_JOINTS], 1.0, &mut rng);
    let biases = actor.params.len() - NUM_JOINTS;
    actor.params[..biases].iter_mut().for_each(|p| *p = 0.0);
    for (j, p) in actor.params[biases..].iter_mut().enumerate() {
        *p = CROUCH[j % 3];
    }
    let driver = Teacher { normalizer: Normalizer::new(OBS_DIM), privileged_normalizer: None, actor, source: "crouching".into() };
    Handovers::new(Teachers::from_parts(vec![(TerrainClass::Waves, driver)]), ENVS, loco_policy::selector::DEFAULT_DWELL_S, max_drive_s)
}

#[test]
fn the_driver_walks_the_stripe_and_the_learner_its_own_ground() {
    let mut t = Trainer::new(model(), config()).unwrap();
    t.set_handovers(crouching_waves_driver(4.0));
    let start: Vec<TerrainClass> = t.task.venv.states().map(|s| s.terrain_class).collect();
    let on_stripe = start.iter().filter(|&&c| c == TerrainClass::Waves).count();
    assert!(on_stripe > 0 && on_stripe < ENVS, "seed 11 starts some envs on a waves stripe, some on boxes: {start:?}");
    // 8 steps (0.16 s) keep every base where it started: the stripe is >= 0.8 m deep.
    let l = t.iterate().unwrap();
    assert_eq!(l.handover_share, on_stripe as f64 / ENVS as f64, "the driver acted on every row of the envs on the stripe");
    assert!(l.kl > 0.0 && l.surrogate.is_finite(), "the update still learns from the learner's rows: {l:?}");
    // The observation's last action is the action the env executed.
    let mut obs = Vec::new();
    t.task.observations(&mut obs);
    for (i, class) in start.iter().enumerate() {
        let last = &obs[(i + 1) * OBS_DIM - NUM_JOINTS..(i + 1) * OBS_DIM];
        let crouch = last.iter().enumerate().all(|(j, a)| (a - CROUCH[j % 3]).abs() < 1e-5);
        assert_eq!(crouch, *class == TerrainClass::Waves, "env {i} on {class:?} executed {last:?}");
    }
}

#[test]
fn a_driver_that_never_hands_over_ends_its_episode_as_a_time_out() {
    let mut t = Trainer::new(model(), config()).unwrap();
    // Episodes on the stripe end after 0.1 s (5 steps) of driving; the rollout has 8.
    t.set_handovers(crouching_waves_driver(0.1));
    let start: Vec<TerrainClass> = t.task.venv.states().map(|s| s.terrain_class).collect();
    let on_stripe = start.iter().filter(|&&c| c == TerrainClass::Waves).count();
    let l = t.iterate().unwrap();
    assert!(on_stripe > 0);
    assert_eq!(l.episodes, 0, "no episode of the learner's ended: the truncated ones are not in its statistics");
    assert!(l.handover_share < on_stripe as f64 / ENVS as f64, "the stripe's episodes ended and the next were partly the learner's");
}

#[test]
fn with_a_lookahead_the_class_ahead_of_the_base_selects() {
    // Every episode on a stripe; looking 2 m ahead, the bases facing an edge nearer than
    // that see boxes and start with the learner (the first class decides at once).
    let share_with = |lookahead_m: f32| {
        let mut cfg = config();
        cfg.task.crossings.share = 1.0;
        let mut t = Trainer::new(model(), cfg).unwrap();
        t.set_handovers(crouching_waves_driver(4.0).with_lookahead(lookahead_m));
        t.iterate().unwrap().handover_share
    };
    assert_eq!(share_with(0.0), 1.0, "under the base: the stripe, the driver everywhere");
    let ahead = share_with(2.0);
    assert!(ahead > 0.0 && ahead < 1.0, "2 m ahead: some bases see boxes ({ahead})");
}

#[test]
fn without_a_driver_of_the_stripes_class_the_learner_walks_it() {
    let mut t = Trainer::new(model(), config()).unwrap();
    // A driver for oil only: waves stripes are plain crossings.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let oil = Teacher {
        normalizer: Normalizer::new(OBS_DIM),
        privileged_normalizer: None,
        actor: Mlp::<f32>::new(&[OBS_DIM, 8, NUM_JOINTS], 1.0, &mut rng),
        source: "oil".into(),
    };
    t.set_handovers(Handovers::new(Teachers::from_parts(vec![(TerrainClass::FlatOil, oil)]), ENVS, 0.2, 4.0));
    assert_eq!(t.iterate().unwrap().handover_share, 0.0);
}

#[test]
fn the_checkpoint_keeps_the_settings_and_bad_ones_are_named() {
    let t = Trainer::new(model(), config()).unwrap();
    let dir = std::env::temp_dir().join(format!("loco_handover_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint.bin");
    t.checkpoint().save(&path).unwrap();
    let ck = loco_train::checkpoint::Checkpoint::load(&path).unwrap();
    assert_eq!(ck.header.config.handover, t.cfg.handover, "the checkpoint keeps the [handover] settings");
    std::fs::remove_dir_all(&dir).ok();

    let mut missing = Trainer::new(model(), config()).unwrap();
    let e = missing.load_drivers().unwrap_err();
    assert!(e.contains("[handover.drivers] waves") && e.contains("unused"), "{e}");
    let mut cfg = config();
    cfg.task.crossings.share = 0.0;
    let e = Trainer::new(model(), cfg).unwrap().load_drivers().unwrap_err();
    assert!(e.contains("share > 0"), "{e}");
}

#[test]
fn the_log_tells_how_much_of_a_rollout_is_on_the_patchs_own_ground() {
    // Spawned on the patch's own spawn pad, no robot leaves its class within a rollout of
    // 8 steps; spawned on a crossing stripe, none reaches it.
    for (share, want) in [(0.0, 1.0), (1.0, 0.0)] {
        let mut cfg = config();
        cfg.handover = None;
        cfg.task.crossings.share = share;
        let mut t = Trainer::new(model(), cfg).unwrap();
        let log = t.iterate().unwrap();
        assert_eq!(log.own_ground_share, want, "crossings share {share}");
    }
}
