//! `loco-train`: trains ANYmal-D locomotion policies offline (no ROS).
//!
//! - [`nn`]: the MLP core on `gemm` with a hand-written backward pass (why: its docs).
//! - [`ppo`]: PPO as rsl_rl (act, store, GAE, update with KL-adaptive rate).
//! - [`rewards`]: the paper's reward table, one row per term.
//! - [`curriculum`]: the paper's grid velocity curriculum (Algorithm 1).
//! - [`difficulty`]: the terrain difficulty curriculum (levels per env; recipes opt in).
//! - [`distill`]: DAgger distillation of the specialists into one blind policy (recipes opt in).
//! - [`handover`]: crossing episodes whose stripe a frozen neighbour walks (recipes opt in).
//! - [`task`]: N robots on randomised terrain: commands, observations, rewards, resets.
//! - [`privileged`]: what the critic may know and the robot cannot sense (asymmetric critic).
//! - [`trainer`]: the loop (collect, update, log), [`checkpoint`], [`normalizer`].
//! - [`onnx`], [`export`]: ONNX export checked through ONNX Runtime.
//! - [`estimator`]: blind terrain estimation, a classifier of the class on proprioception.
//! - [`play`]: run an exported policy in-process and measure tracking and gait.
//! - [`plot`]: PNG plots of a run.
//! - [`recipe`]: `policies/<name>/train.toml`, the settings that reproduce a run.

pub mod checkpoint;
pub mod curriculum;
pub mod difficulty;
pub mod distill;
pub mod estimator;
pub mod export;
pub mod handover;
pub mod nn;
pub mod normalizer;
pub mod onnx;
pub mod play;
pub mod plot;
pub mod ppo;
pub mod privileged;
pub mod recipe;
pub mod rewards;
pub mod task;
pub mod trainer;

/// `git describe`-like revision of the working tree (with `-dirty` when modified).
pub fn git_revision() -> String {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .current_dir(loco_sim::repo_root())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "--short=12", "HEAD"]) {
        Some(rev) => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"]).map(|s| !s.is_empty()).unwrap_or(false);
            if dirty {
                format!("{rev}-dirty")
            } else {
                rev
            }
        }
        None => "unknown".into(),
    }
}
