//! The asymmetric critic (`[ppo] privileged_critic`, crates/train/src/privileged.rs) end to
//! end on a small run: it trains with mirror augmentation, its checkpoint resumes exactly
//! (the privileged normaliser included), and a run fine-tuned from a base without
//! privileged inputs starts from the base's values.

use std::sync::Arc;

use loco_sim::{RobotModel, TerrainClass};
use loco_train::checkpoint::Checkpoint;
use loco_train::ppo::PpoConfig;
use loco_train::privileged::PRIVILEGED_DIM;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{TrainConfig, Trainer};

fn config(privileged: bool) -> TrainConfig {
    let ppo = PpoConfig {
        hidden: vec![32, 32],
        privileged_critic: privileged,
        mirror_augmentation: true,
        dual_clip: 3.0,
        ..PpoConfig::default()
    };
    TrainConfig {
        name: "asym".into(),
        task: TaskConfig::new(4, Some(TerrainClass::Waves), RewardTable::paper()),
        ppo,
        steps_per_env: 8,
        checkpoint_every: 1,
        seed: 7,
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

#[test]
fn a_privileged_run_trains_checkpoints_and_resumes_exactly() {
    let mut t = Trainer::new(model(), config(true)).unwrap();
    assert_eq!(t.ppo.ac.critic_dim(), loco_policy::OBS_DIM + PRIVILEGED_DIM);
    assert_eq!(t.ppo.ac.obs_dim(), loco_policy::OBS_DIM, "the actor keeps the paper's inputs");
    for _ in 0..2 {
        let log = t.iterate().unwrap();
        assert!(log.value_loss.is_finite() && log.kl.is_finite(), "{log:?}");
    }
    let pn = t.privileged_normalizer.clone().unwrap();
    assert!(pn.count > 0.0 && pn.mean.iter().any(|m| *m != 0.0), "the privileged normaliser saw the rows");
    let path = std::env::temp_dir().join(format!("loco-asym-{}.bin", std::process::id()));
    t.checkpoint().save(&path).unwrap();
    let ck = Checkpoint::load(&path).unwrap();
    assert_eq!(ck.header.privileged_normalizer.as_ref(), Some(&pn));
    // Resumed twice from the same checkpoint: the same next iteration, bit for bit.
    let mut a = Trainer::resume(model(), Checkpoint::load(&path).unwrap()).unwrap();
    let mut b = Trainer::resume(model(), Checkpoint::load(&path).unwrap()).unwrap();
    assert_eq!(a.ppo.ac, t.ppo.ac);
    a.iterate().unwrap();
    b.iterate().unwrap();
    assert_eq!(a.ppo.ac, b.ppo.ac);
    assert_eq!(a.privileged_normalizer, b.privileged_normalizer);
    // A checkpoint whose critic does not fit its configuration is refused, naming it.
    let mut bad = Checkpoint::load(&path).unwrap();
    bad.header.config.ppo.privileged_critic = false;
    bad.save(&path).unwrap();
    let err = Checkpoint::load(&path).unwrap_err().to_string();
    assert!(err.contains("privileged_critic"), "{err}");
    std::fs::remove_file(&path).ok();
}

#[test]
fn fine_tuned_from_a_plain_base_the_critic_starts_with_the_bases_values() {
    let mut base = Trainer::new(model(), config(false)).unwrap();
    base.iterate().unwrap();
    let ck = base.checkpoint();
    let t = Trainer::from_base(model(), config(true), &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(t.ppo.ac.actor, base.ppo.ac.actor);
    // Zero weights on the privileged inputs: any privileged row gives the base's value.
    let obs: Vec<f32> = (0..3 * loco_policy::OBS_DIM).map(|k| ((k % 17) as f32 - 8.0) / 8.0).collect();
    let mut wide = Vec::new();
    for r in 0..3 {
        wide.extend_from_slice(&obs[r * loco_policy::OBS_DIM..(r + 1) * loco_policy::OBS_DIM]);
        wide.extend((0..PRIVILEGED_DIM).map(|k| k as f32 * 0.3 - 2.0));
    }
    // (Equal up to the summation order of the wider matrix product.)
    for (w, b) in t.ppo.values(&wide).iter().zip(base.ppo.values(&obs)) {
        assert!((w - b).abs() <= 1e-5 * b.abs().max(1.0), "{w} vs {b}");
    }
}
