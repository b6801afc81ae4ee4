//! The terrain difficulty curriculum inside the training task: each env's patch is
//! generated at its level, levels move with how episodes end, and a checkpoint keeps
//! them for `--resume`.

use std::sync::Arc;

use loco_sim::spec::NUM_JOINTS;
use loco_sim::{RobotModel, TerrainClass, TerrainParams};
use loco_train::curriculum::GridCurriculum;
use loco_train::difficulty::DifficultyConfig;
use loco_train::rewards::RewardTable;
use loco_train::task::{LocomotionTask, TaskConfig};

const S: TerrainClass = TerrainClass::SteppingStones;

fn model() -> Arc<RobotModel> {
    Arc::new(RobotModel::anymal_d().expect("shipped URDF loads"))
}

fn stones_task(levels: Option<&[u8]>) -> LocomotionTask {
    let mut cfg = TaskConfig::new(6, Some(TerrainClass::SteppingStones), RewardTable::paper());
    // Every env follows the velocity grid (starting at (0, 0)): the climbing commands of
    // the levels below the top are tested in the unit tests.
    cfg.difficulty = DifficultyConfig { levels: 5, start_levels: 5, grid_at_top_level: false, ..Default::default() };
    cfg.episode_s = 0.4;
    cfg.patch_size = 6.0;
    LocomotionTask::new(model(), cfg, GridCurriculum::paper(), levels, 7).unwrap()
}

fn gap(task: &LocomotionTask, i: usize) -> f32 {
    match task.venv.env(i).current_params {
        Some(TerrainParams::SteppingStones { gap, .. }) => gap,
        other => panic!("env {i}: not stepping stones: {other:?}"),
    }
}

#[test]
fn each_patch_is_generated_at_its_envs_level() {
    let levels = [0u8, 1, 2, 3, 4, 4];
    let task = stones_task(Some(&levels));
    let saved: Vec<u8> = (0..6).map(|i| task.difficulty.level(i, S).unwrap()).collect();
    assert_eq!(saved, levels, "one level per env (the format before per-class levels) restores into the class");
    let max_gap = task.cfg.ranges.stone_gap.max;
    for (i, &l) in levels.iter().enumerate() {
        let d = (l as f32 + 1.0) / 5.0;
        assert_eq!(task.difficulty.difficulty(i, S), d);
        assert!(gap(&task, i) <= d * max_gap + 1e-6, "env {i} at level {l}: gap {} > {d} x {max_gap}", gap(&task, i));
        assert!(gap(&task, i) >= d * task.cfg.ranges.stone_gap.min - 1e-6, "env {i}: gap {}", gap(&task, i));
    }
}

#[test]
fn standing_through_an_episode_moves_every_env_up_and_the_next_patch_follows() {
    // The first command is (0, 0): standing still for the whole (0.4 s) episode is a
    // success, so every env moves up one level (or stays at the top) at its time-out.
    let mut task = stones_task(Some(&[0, 1, 2, 3, 4, 4]));
    let actions = vec![0.0f32; task.len() * NUM_JOINTS];
    let mut ended = 0;
    for _ in 0..2 * task.cfg.episode_steps() {
        let r = task.step(&actions).unwrap();
        ended += r.ended.iter().filter(|e| !e.fell).count();
        assert!(r.ended.iter().all(|e| !e.fell), "standing on the spawn pad never falls");
    }
    assert!(ended >= task.len(), "every env timed out at least once ({ended} ends)");
    let levels: Vec<u8> = (0..6).map(|i| task.difficulty.level(i, S).unwrap()).collect();
    assert!(levels.iter().zip([0u8, 1, 2, 3, 4, 4]).all(|(&now, was)| now > was || now == 4), "levels {levels:?}");
    for i in 0..task.len() {
        let d = task.difficulty.difficulty(i, S);
        assert!(gap(&task, i) <= d * task.cfg.ranges.stone_gap.max + 1e-6, "env {i}: the new patch is at the new level");
    }
}

#[test]
fn envs_below_the_top_level_walk_climbing_commands_and_only_the_top_feeds_the_grid() {
    let mut cfg = TaskConfig::new(6, Some(TerrainClass::SteppingStones), RewardTable::paper());
    cfg.difficulty = DifficultyConfig { levels: 5, start_levels: 5, ..Default::default() };
    cfg.patch_size = 6.0;
    let task = LocomotionTask::new(model(), cfg, GridCurriculum::paper(), Some(&[0, 1, 2, 3, 4, 4]), 7).unwrap();
    for i in 0..4 {
        let c = task.command(i);
        assert!(c.vx.abs() <= 1.0 && c.wz.abs() <= 1.0 && (c.vx, c.wz) != (0.0, 0.0), "env {i}: climbing command {c:?}");
    }
    for i in 4..6 {
        assert_eq!((task.command(i).vx, task.command(i).wz), (0.0, 0.0), "env {i} (top level) follows the grid, still at (0, 0)");
    }
}

#[test]
fn saved_levels_that_do_not_fit_start_afresh() {
    let task = stones_task(Some(&[9, 9, 9, 9, 9, 9]));
    assert!(task.difficulty.levels.iter().all(|&l| l < 5), "levels past the 5 configured are not restored");
}

/// `[task.difficulty] inherit_from_base`: a fine-tune starts at its base run's levels (a
/// base already at full difficulty stays there); without it, at [0, start_levels).
/// A tiny run of `task` (16-unit network, 4 steps per iteration) for the fine-tune tests.
fn tiny_run(name: &str, task: TaskConfig, seed: u64) -> loco_train::trainer::TrainConfig {
    loco_train::trainer::TrainConfig {
        name: name.into(),
        task,
        ppo: loco_train::ppo::PpoConfig { hidden: vec![16], ..Default::default() },
        steps_per_env: 4,
        checkpoint_every: 1,
        seed,
        command_line: String::new(),
        git_revision: String::new(),
        init_from: None,
        distill: None,
        handover: None,
    }
}

#[test]
fn a_fine_tune_inherits_the_bases_levels_only_when_asked() {
    use loco_train::trainer::Trainer;
    let cfg = |inherit: bool| {
        let mut task = TaskConfig::new(6, Some(TerrainClass::SteppingStones), RewardTable::paper());
        task.difficulty = DifficultyConfig { levels: 5, start_levels: 2, inherit_from_base: inherit, ..Default::default() };
        tiny_run("stones", task, 3)
    };
    let base = Trainer::new(model(), cfg(false)).unwrap();
    let mut ck = base.checkpoint();
    let top = vec![4u8; ck.header.difficulty_levels.as_ref().unwrap().len()];
    ck.header.difficulty_levels = Some(top.clone());
    let inherited = Trainer::from_base(model(), cfg(true), &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(inherited.task.difficulty.levels, top);
    let fresh = Trainer::from_base(model(), cfg(false), &ck, std::path::Path::new("base.bin")).unwrap();
    assert!(fresh.task.difficulty.levels.iter().all(|&l| l < 2 || l == 4), "{:?}", fresh.task.difficulty.levels);
    assert_ne!(fresh.task.difficulty.levels, top);
}

#[test]
fn a_fine_tune_starts_from_the_bases_velocity_grid_only_when_asked() {
    use loco_train::curriculum::GridCurriculum;
    use loco_train::trainer::Trainer;
    let cfg = |inherit: bool| {
        let mut task = TaskConfig::new(8, Some(TerrainClass::Boxes), RewardTable::paper());
        task.inherit_velocity_grid = inherit;
        tiny_run("boxes", task, 5)
    };
    let base = Trainer::new(model(), cfg(false)).unwrap();
    let mut ck = base.checkpoint();
    // A base that had unlocked the whole grid.
    let mut grid = GridCurriculum::paper();
    grid.unlocked.iter_mut().for_each(|u| *u = true);
    ck.header.curriculum = grid.clone();
    let inherited = Trainer::from_base(model(), cfg(true), &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(inherited.task.curriculum, grid);
    // Its first commands already come from the whole grid, not from (0, 0).
    assert!((0..inherited.task.len()).any(|i| inherited.task.command(i).vx.abs() > 0.5), "commands near zero only");
    let fresh = Trainer::from_base(model(), cfg(false), &ck, std::path::Path::new("base.bin")).unwrap();
    assert_eq!(fresh.task.curriculum, GridCurriculum::paper());
    assert_eq!(fresh.task.curriculum.unlocked_count(), 1);
}
