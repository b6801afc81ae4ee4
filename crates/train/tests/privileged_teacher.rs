//! The privileged teacher (`[ppo] privileged_actor`): an actor that also reads the
//! privileged row (the ground around the feet, contacts, friction), trained by PPO and
//! distilled into a blind student (Lee et al. 2020's teacher-student training). Here, on a
//! small run: a teacher fine-tuned from a blind policy starts as that policy, it trains
//! with mirror augmentation and resumes exactly, it labels a distillation from the
//! privileged rows, and everything that stands for the robot (export, an anchor, a
//! handover driver, a distillation student) refuses it with a message that says why.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use loco_policy::OBS_DIM;
use loco_sim::{RobotModel, TerrainClass};
use loco_train::checkpoint::Checkpoint;
use loco_train::distill::{DistillConfig, Teacher, Teachers};
use loco_train::ppo::PpoConfig;
use loco_train::privileged::PRIVILEGED_DIM;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{TrainConfig, Trainer};

fn config(privileged_actor: bool) -> TrainConfig {
    let ppo = PpoConfig {
        hidden: vec![32, 32],
        privileged_critic: true,
        privileged_actor,
        mirror_augmentation: true,
        dual_clip: 3.0,
        ..PpoConfig::default()
    };
    TrainConfig {
        name: "teacher".into(),
        task: TaskConfig::new(4, Some(TerrainClass::Boxes), RewardTable::paper()),
        ppo,
        steps_per_env: 8,
        checkpoint_every: 1,
        seed: 11,
        command_line: String::new(),
        git_revision: String::new(),
        init_from: None,
        distill: None,
        handover: None,
    }
}

fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().unwrap())
}

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("loco-teacher-{}-{name}.bin", std::process::id()))
}

#[test]
fn a_teacher_from_a_blind_base_starts_as_the_base_and_trains_and_resumes_exactly() {
    let mut base = Trainer::new(model(), config(false)).unwrap();
    base.iterate().unwrap();
    let mut t = Trainer::from_base(model(), config(true), &base.checkpoint(), Path::new("base.bin")).unwrap();
    assert_eq!(t.ppo.ac.obs_dim(), OBS_DIM + PRIVILEGED_DIM, "the actor reads the privileged row too");
    assert_eq!(t.ppo.ac.critic_dim(), OBS_DIM + PRIVILEGED_DIM);
    // Zero weights on the privileged inputs: whatever the ground, the base's actions.
    let obs: Vec<f32> = (0..3 * OBS_DIM).map(|k| ((k % 13) as f32 - 6.0) / 6.0).collect();
    let mut wide = Vec::new();
    for r in 0..3 {
        wide.extend_from_slice(&obs[r * OBS_DIM..(r + 1) * OBS_DIM]);
        wide.extend((0..PRIVILEGED_DIM).map(|k| k as f32 * 0.7 - 5.0));
    }
    for (w, b) in t.ppo.act_mean(&wide).iter().zip(base.ppo.act_mean(&obs)) {
        assert!((w - b).abs() <= 1e-5 * b.abs().max(1.0), "{w} vs {b}");
    }
    // It trains, and the privileged weights move: the teacher learns to use the ground.
    for _ in 0..2 {
        let log = t.iterate().unwrap();
        assert!(log.kl.is_finite() && log.value_loss.is_finite() && log.mirror_loss.is_finite(), "{log:?}");
    }
    let (w0, _) = t.ppo.ac.actor.layer(0);
    let moved =
        (0..32).any(|o| w0[o * (OBS_DIM + PRIVILEGED_DIM) + OBS_DIM..(o + 1) * (OBS_DIM + PRIVILEGED_DIM)].iter().any(|v| *v != 0.0));
    assert!(moved, "PPO left every weight on the privileged row at zero");
    // Resumed twice from one checkpoint: the same next iteration, bit for bit.
    let path = temp("resume");
    t.checkpoint().save(&path).unwrap();
    let mut a = Trainer::resume(model(), Checkpoint::load(&path).unwrap()).unwrap();
    let mut b = Trainer::resume(model(), Checkpoint::load(&path).unwrap()).unwrap();
    assert_eq!(a.ppo.ac, t.ppo.ac);
    a.iterate().unwrap();
    b.iterate().unwrap();
    assert_eq!(a.ppo.ac, b.ppo.ac);
    // A checkpoint whose actor does not fit its configuration is refused, naming it.
    let mut bad = Checkpoint::load(&path).unwrap();
    bad.header.config.ppo.privileged_actor = false;
    bad.save(&path).unwrap();
    let err = Checkpoint::load(&path).unwrap_err().to_string();
    assert!(err.contains("privileged_actor"), "{err}");
    std::fs::remove_file(&path).ok();
}

#[test]
fn a_teacher_labels_from_the_ground_and_what_stands_for_the_robot_refuses_it() {
    let mut t = Trainer::new(model(), config(true)).unwrap();
    t.iterate().unwrap();
    let path = temp("refuse");
    t.checkpoint().save(&path).unwrap();

    // Loaded as a teacher it is privileged, and its labels depend on the privileged row.
    let teacher = Teacher::load(&path, "test").unwrap();
    assert!(teacher.is_privileged());
    let raw = vec![0.1f32; 2 * OBS_DIM];
    let (flat, high): (Vec<f32>, Vec<f32>) =
        ((0..2 * PRIVILEGED_DIM).map(|_| 0.0).collect(), (0..2 * PRIVILEGED_DIM).map(|_| 0.3).collect());
    let teachers = Teachers::from_parts(vec![(TerrainClass::Boxes, teacher.clone())]);
    let classes = [TerrainClass::Boxes; 2];
    let err = teachers.actions(&raw, None, &classes).unwrap_err();
    assert!(err.contains("privileged"), "{err}");
    let a = teachers.actions(&raw, Some(&flat), &classes).unwrap();
    assert_eq!(a, teacher.actions_with(&raw, Some(&flat), 2));
    assert_ne!(a, teachers.actions(&raw, Some(&high), &classes).unwrap(), "the labels ignore the privileged row");

    // Export, an anchor and a handover driver stand for the robot, which senses no ground.
    let dir = std::env::temp_dir().join(format!("loco-teacher-export-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let err = loco_train::export::export(&path, &dir, "boxes", Some("boxes")).unwrap_err();
    assert!(err.contains("privileged teacher") && err.contains("[distill.teachers]"), "{err}");
    assert!(!dir.join("boxes.onnx").exists(), "nothing written");
    let err = Teacher::load_blind(&path, "ppo.anchor_checkpoint").unwrap_err();
    assert!(err.starts_with("ppo.anchor_checkpoint") && err.contains("privileged"), "{err}");
    let mut run = Trainer::new(model(), config(false)).unwrap();
    run.cfg.ppo.anchor_checkpoint = Some(path.clone());
    run.cfg.ppo.anchor_coef = 1.0;
    assert!(run.load_anchor().unwrap_err().contains("privileged teacher"));

    // A student of a distillation is blind.
    let mut cfg = config(true);
    cfg.distill = Some(DistillConfig {
        teachers: BTreeMap::from([("boxes".to_string(), path.clone())]),
        iterations: 2,
        teacher_iterations: 1,
        dataset_rollouts: 2,
        minibatches: 1,
        minibatch_rows: 16,
        learning_rate: 5e-4,
        spawn_pad_teacher: None,
        forward_teacher: None,
    });
    let mut student = Trainer::new(model(), cfg.clone()).unwrap();
    assert!(student.load_teachers().unwrap_err().contains("drop privileged_actor"));

    // A blind student distils from it: the teacher's labels come from the privileged rows.
    cfg.ppo.privileged_actor = false;
    let mut student = Trainer::new(model(), cfg).unwrap();
    student.load_teachers().unwrap();
    let log = student.iterate().unwrap();
    assert!(log.imitation_loss > 0.0 && log.imitation_loss.is_finite(), "{log:?}");

    // Without privileged_critic there is no privileged row to read.
    let bad = PpoConfig { privileged_critic: false, privileged_actor: true, ..PpoConfig::default() };
    assert!(bad.validate().unwrap_err().contains("privileged_critic"));
    std::fs::remove_file(&path).ok();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_blind_run_cannot_be_fine_tuned_from_a_teacher() {
    let mut teacher = Trainer::new(model(), config(true)).unwrap();
    teacher.iterate().unwrap();
    let err = Trainer::from_base(model(), config(false), &teacher.checkpoint(), Path::new("teacher.bin")).err().unwrap();
    assert!(err.contains("teacher.bin") && err.contains("distillation"), "{err}");
}
