//! `[task.forward_commands]`: a share of the commands drawn as the track drives the robot,
//! outside the velocity grid, which they do not feed; share 0 changes nothing.

use std::sync::Arc;

use loco_sim::spec::NUM_JOINTS;
use loco_sim::{RobotModel, TerrainClass};
use loco_train::curriculum::GridCurriculum;
use loco_train::rewards::RewardTable;
use loco_train::task::{ForwardCommands, LocomotionTask, TaskConfig};

fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"))
}

fn task(forward: ForwardCommands) -> LocomotionTask {
    let mut cfg = TaskConfig::new(6, Some(TerrainClass::Flat), RewardTable::paper());
    cfg.patch_size = 6.0;
    cfg.command_resample_s = 1.2;
    cfg.curriculum_settle_s = 0.1;
    cfg.forward_commands = forward;
    LocomotionTask::new(model(), cfg, GridCurriculum::paper(), None, 7).unwrap()
}

#[test]
fn forward_commands_are_the_tracks_and_do_not_feed_the_grid() {
    let fc = ForwardCommands { share: 1.0, vx: [0.5, 2.0], wz_max: 0.3 };
    let t = task(fc.clone());
    for i in 0..t.len() {
        let c = t.command(i);
        assert!((0.5..=2.0).contains(&c.vx) && c.wz.abs() <= 0.3, "env {i}: {c:?}");
    }
    // Standing still answers a (0, 0) command perfectly: from the grid, the interval unlocks
    // the cells around it; as a forward command it must leave the grid as it was.
    let standing = |forward: ForwardCommands| {
        let mut t = task(forward);
        let cells = t.curriculum.unlocked_count();
        let hold = vec![0.0f32; t.len() * NUM_JOINTS];
        for _ in 0..70 {
            t.step(&hold).unwrap();
        }
        (cells, t.curriculum.unlocked_count())
    };
    let (before, after) = standing(ForwardCommands { share: 0.0, ..Default::default() });
    assert!(after > before, "from the grid, a standing interval unlocks cells ({before} -> {after})");
    let (before, after) = standing(ForwardCommands { share: 1.0, vx: [0.0, 0.0], wz_max: 0.0 });
    assert_eq!(after, before, "forward commands do not feed the grid");
}

#[test]
fn share_zero_draws_nothing_and_bad_settings_are_named() {
    let plain = task(ForwardCommands::default());
    let other = task(ForwardCommands { share: 0.0, vx: [1.0, 1.5], wz_max: 0.1 });
    for i in 0..plain.len() {
        assert_eq!((plain.command(i).vx, plain.command(i).wz), (other.command(i).vx, other.command(i).wz));
    }
    for (bad, field) in [
        (ForwardCommands { share: 1.5, ..Default::default() }, "share"),
        (ForwardCommands { vx: [2.0, 1.0], ..Default::default() }, "vx"),
        (ForwardCommands { wz_max: f32::NAN, ..Default::default() }, "wz_max"),
    ] {
        let e = bad.validate().unwrap_err();
        assert!(e.contains(field), "{e}");
    }
}
