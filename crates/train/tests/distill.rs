//! Distillation runs (`[distill]`, `loco_train::distill`) through the real trainer: the
//! student learns its teacher's actions, PPO takes over at the configured iteration, and a
//! checkpoint resumes into the same schedule.

use std::collections::BTreeMap;
use std::sync::Arc;

use loco_policy::OBS_DIM;
use loco_sim::spec::NUM_JOINTS;
use loco_sim::{RobotModel, TerrainClass};
use loco_train::distill::{DistillConfig, ForwardTeacher, Teacher, Teachers};
use loco_train::nn::Mlp;
use loco_train::normalizer::Normalizer;
use loco_train::ppo::PpoConfig;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{TrainConfig, Trainer};
use rand::SeedableRng;

fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"))
}

fn config(distill_iterations: u64) -> TrainConfig {
    let mut task = TaskConfig::new(8, Some(TerrainClass::Flat), RewardTable::paper());
    task.patch_size = 6.0;
    let teachers = BTreeMap::from([("flat".to_string(), "unused: the test sets its teacher".into())]);
    TrainConfig {
        name: "distill".into(),
        task,
        ppo: PpoConfig { hidden: vec![32], ..Default::default() },
        steps_per_env: 8,
        checkpoint_every: 1,
        seed: 11,
        command_line: String::new(),
        git_revision: String::new(),
        init_from: None,
        distill: Some(DistillConfig {
            teachers,
            iterations: distill_iterations,
            teacher_iterations: 4,
            dataset_rollouts: 4,
            minibatches: 8,
            minibatch_rows: 64,
            learning_rate: 3e-3,
            spawn_pad_teacher: None,
            forward_teacher: None,
        }),
        handover: None,
    }
}

/// A teacher that stands a little crouched: a constant action whatever it sees, so the
/// student's target is known exactly.
fn crouching_teacher() -> Teachers {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let mut actor = Mlp::<f32>::new(&[OBS_DIM, 8, NUM_JOINTS], 1.0, &mut rng);
    let biases = actor.params.len() - NUM_JOINTS;
    actor.params[..biases].iter_mut().for_each(|p| *p = 0.0);
    for (j, p) in actor.params[biases..].iter_mut().enumerate() {
        *p = [0.0, 0.3, -0.3][j % 3];
    }
    let teacher = Teacher { normalizer: Normalizer::new(OBS_DIM), privileged_normalizer: None, actor, source: "crouching".into() };
    Teachers::from_parts(vec![(TerrainClass::Flat, teacher)])
}

#[test]
fn the_student_learns_its_teacher_then_ppo_takes_over() {
    let mut t = Trainer::new(model(), config(12)).unwrap();
    t.set_teachers(crouching_teacher());
    let logs: Vec<_> = (0..14).map(|_| t.iterate().unwrap()).collect();
    assert_eq!(logs[0].teacher_share, 1.0, "the teacher drives every env at first");
    assert!(logs[5].teacher_share == 0.0, "and none after teacher_iterations");
    let (first, last) = (logs[0].student_error, logs[11].student_error);
    assert!(first > 0.01, "a fresh student is far from the teacher: {first}");
    assert!(last < first / 10.0, "the student's error against the teacher falls: {first} -> {last}");
    for l in &logs[..12] {
        assert!(l.imitation_loss > 0.0 && l.kl == 0.0, "iteration {}: distillation, no PPO", l.iteration);
        let [flat, rest @ ..] = l.student_error_by_class;
        assert!((flat - l.student_error).abs() < 1e-9 && rest == [0.0; 4], "a flat run's error is all flat's: {l:?}");
    }
    for l in &logs[12..] {
        assert!(l.imitation_loss == 0.0 && l.kl > 0.0, "iteration {}: PPO after the distillation", l.iteration);
    }
    assert_eq!(t.samples, 14 * 8 * 8, "both kinds of iteration count their samples");
}

#[test]
fn a_distillation_checkpoint_resumes_into_the_same_schedule() {
    let mut t = Trainer::new(model(), config(6)).unwrap();
    t.set_teachers(crouching_teacher());
    for _ in 0..3 {
        t.iterate().unwrap();
    }
    let dir = std::env::temp_dir().join(format!("loco_distill_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("checkpoint.bin");
    t.checkpoint().save(&path).unwrap();
    let ck = loco_train::checkpoint::Checkpoint::load(&path).unwrap();
    assert_eq!(ck.header.config.distill, t.cfg.distill, "the checkpoint keeps the [distill] settings");
    let mut r = Trainer::resume(model(), ck).unwrap();
    assert!(r.distilling(), "iteration 3 of 6 still distils");
    r.set_teachers(crouching_teacher());
    let l = r.iterate().unwrap();
    assert_eq!(l.iteration, 4);
    assert!(l.imitation_loss > 0.0);
    std::fs::remove_dir_all(&dir).ok();
}

/// A run whose class has no teacher stops with a message naming the class, before any
/// iteration.
#[test]
fn missing_or_unreadable_teachers_are_named() {
    let mut cfg = config(4);
    cfg.task.terrain = None;
    let mut t = Trainer::new(model(), cfg).unwrap();
    let e = t.load_teachers().unwrap_err();
    assert!(e.contains("no teacher for flat_oil"), "{e}");
    let mut t = Trainer::new(model(), config(4)).unwrap();
    let e = t.load_teachers().unwrap_err();
    assert!(e.contains("[distill.teachers] flat") && e.contains("unused"), "{e}");
    // A forward teacher that cannot be read is named too (the class teacher here is real).
    let mut cfg = config(4);
    let d = cfg.distill.as_mut().unwrap();
    d.teachers.insert("flat".into(), "policies/flat/checkpoint.bin".into());
    d.forward_teacher =
        Some(ForwardTeacher { checkpoint: "policies/training/no_such_run/checkpoint.bin".into(), vx: [0.3, 2.5], wz_max: 0.5 });
    let e = Trainer::new(model(), cfg).unwrap().load_teachers().unwrap_err();
    assert!(e.contains("[distill.forward_teacher] checkpoint") && e.contains("no_such_run"), "{e}");
}

/// A fine-tune into another network shape (a wider student) starts with fresh networks of
/// its own shape and the base's normaliser and velocity grid.
#[test]
fn a_base_of_another_shape_gives_its_normaliser_and_grid_not_its_networks() {
    let mut base = Trainer::new(model(), config(2)).unwrap();
    base.normalizer.update(&vec![0.5; 4 * OBS_DIM], 4);
    let mut ck = base.checkpoint();
    ck.header.curriculum.update((0.0, 0.0), (0.0, 0.0));
    let mut cfg = config(2);
    cfg.ppo.hidden = vec![48, 24];
    cfg.task.inherit_velocity_grid = true;
    let wide = Trainer::from_base(model(), cfg, &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(wide.ppo.ac.actor.dims, vec![OBS_DIM, 48, 24, NUM_JOINTS]);
    assert_eq!(wide.ppo.ac.critic.dims, vec![OBS_DIM, 48, 24, 1]);
    assert_eq!(wide.normalizer, ck.header.normalizer);
    assert_eq!(wide.task.curriculum.unlocked_count(), ck.header.curriculum.unlocked_count());
    assert!(wide.task.curriculum.unlocked_count() > 1, "the base's grid had unlocked cells around (0, 0)");
}

/// `[ppo] fine_tune_std`: a fine-tune of a student (which never acted with noise) starts its
/// action noise where the recipe says, not at its base's.
#[test]
fn a_fine_tune_can_start_its_action_noise_anew() {
    let base = Trainer::new(model(), config(2)).unwrap();
    let ck = base.checkpoint();
    let mut cfg = config(2);
    cfg.distill = None;
    let kept = Trainer::from_base(model(), cfg.clone(), &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(kept.ppo.ac.log_std, ck.ppo.ac.log_std, "by default the base's noise");
    cfg.ppo.fine_tune_std = 0.2;
    let t = Trainer::from_base(model(), cfg, &ck, std::path::Path::new("base.bin")).unwrap();
    assert!(t.ppo.ac.log_std.iter().all(|l| (l.exp() - 0.2).abs() < 1e-6), "{:?}", t.ppo.ac.log_std);
    assert_eq!(t.ppo.ac.actor, ck.ppo.ac.actor, "the networks are the base's");
}
