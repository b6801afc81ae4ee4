//! Anchored fine-tunes (`[ppo] anchor_checkpoint` / `anchor_coef`) through the real
//! trainer: the rollout carries the anchor's mean on every row, and the update holds the
//! actor near the anchor where an unanchored one moves away.

use std::sync::Arc;

use loco_policy::OBS_DIM;
use loco_sim::{RobotModel, TerrainClass};
use loco_train::distill::Teacher;
use loco_train::ppo::PpoConfig;
use loco_train::rewards::RewardTable;
use loco_train::task::TaskConfig;
use loco_train::trainer::{TrainConfig, Trainer};

const ENVS: usize = 8;

fn config(anchor_coef: f64) -> TrainConfig {
    let mut task = TaskConfig::new(ENVS, Some(TerrainClass::Flat), RewardTable::paper());
    task.patch_size = 6.0;
    TrainConfig {
        name: "anchor".into(),
        task,
        ppo: PpoConfig {
            hidden: vec![32],
            anchor_checkpoint: (anchor_coef > 0.0).then(|| "unused: the test sets its anchor".into()),
            anchor_coef,
            // A rate that moves the actor visibly in one update.
            learning_rate: 3e-3,
            desired_kl: 0.0,
            ..Default::default()
        },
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

/// The mean squared difference between the actor's means and the anchor's on `raw`.
fn distance_to(anchor: &Teacher, t: &Trainer, raw: &[f32]) -> f64 {
    let rows = raw.len() / OBS_DIM;
    let now =
        Teacher { normalizer: t.normalizer.clone(), privileged_normalizer: None, actor: t.ppo.ac.actor.clone(), source: String::new() };
    let (a, b) = (anchor.actions(raw, rows), now.actions(raw, rows));
    a.iter().zip(&b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>() / a.len() as f64
}

#[test]
fn an_anchored_update_stays_nearer_its_anchor_than_a_free_one() {
    let model = Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"));
    let mut distances = vec![];
    for coef in [0.0, 50.0] {
        let mut t = Trainer::new(model.clone(), config(coef)).unwrap();
        t.cfg.ppo.validate().unwrap();
        // The anchor is the policy as it starts (a fine-tune's base).
        let anchor = Teacher {
            normalizer: t.normalizer.clone(),
            privileged_normalizer: None,
            actor: t.ppo.ac.actor.clone(),
            source: "start".into(),
        };
        if coef > 0.0 {
            t.set_anchor(anchor.clone());
        }
        let mut logs = vec![];
        for _ in 0..3 {
            logs.push(t.iterate().unwrap());
        }
        let raw = t.checkpoint().obs_sample;
        assert!(!raw.is_empty());
        distances.push(distance_to(&anchor, &t, &raw));
        if coef > 0.0 {
            assert!(
                logs.iter().all(|l| l.anchor_loss.is_finite()) && logs[2].anchor_loss > 0.0,
                "anchor loss logged: {:?}",
                logs.iter().map(|l| l.anchor_loss).collect::<Vec<_>>()
            );
        } else {
            assert!(logs.iter().all(|l| l.anchor_loss == 0.0));
        }
    }
    assert!(
        distances[1] < 0.5 * distances[0],
        "anchored {} vs free {} (mean squared action difference to the anchor)",
        distances[1],
        distances[0]
    );
}

/// A configured anchor that is not there is a clear error naming the setting.
#[test]
fn a_missing_anchor_checkpoint_is_an_error_naming_the_setting() {
    let model = Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"));
    let mut cfg = config(1.0);
    cfg.ppo.anchor_checkpoint = Some("policies/training/no_such_run/checkpoint.bin".into());
    let mut t = Trainer::new(model, cfg).unwrap();
    let e = t.load_anchor().unwrap_err();
    assert!(e.contains("ppo.anchor_checkpoint") && e.contains("no_such_run"), "{e}");
}
