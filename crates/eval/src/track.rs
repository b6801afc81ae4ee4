//! One in-process episode on a track, as the paper's multi-terrain evaluation runs
//! it: constant vx, a P controller on heading and lateral offset keeps the robot
//! on the centre line (y = 0, heading +x), the selector picks the specialist from
//! the privileged class under the base (or one fixed policy runs throughout).
//! Observation and action code: `loco-policy`, as in training and in the controller.

use std::sync::Arc;

use loco_policy::drive::{heading_command, CourseRun};
use loco_policy::selector::Selector;
use loco_policy::{Command, Manifest};
use loco_sim::spec::POLICY_DT;
use loco_sim::{RobotModel, RobotState, Track};

use crate::bag::StepInput;
use crate::metrics::{Sample, Trial};

/// Selector dwell time, s (the selector node's default).
pub const DWELL_S: f64 = 0.2;

pub enum Controller {
    /// The specialist of the privileged class `lookahead_m` ahead of the base along its
    /// heading (0: under the base, the paper's rule).
    Selector {
        lookahead_m: f32,
    },
    Fixed(String),
}

pub struct Episode {
    pub trial: Trial,
    pub switches: u32,
}

/// Append the state after a step to the trial; true when the trial is over (a fall,
/// the base off the course sideways, or the end of the track reached).
fn record(trial: &mut Trial, track: &Track, s: &RobotState, t: f64) -> bool {
    trial.samples.push(Sample { t, x: s.base_pos[0] as f64, vx: s.base_lin_vel[0] as f64, wz: s.base_ang_vel[2] as f64 });
    if s.pose_fallen() || !s.is_finite() {
        trial.fell_at = Some(t);
        return true;
    }
    if !track.on_course(s.base_pos[1]) {
        trial.fell_at = Some(t);
        trial.left_course = true;
        return true;
    }
    s.base_pos[0] as f64 >= trial.end_x
}

/// Run one closed-loop trial at constant `vx_cmd`. `spawn_offset` = (dy, dyaw)
/// perturbs the start (per-trial variety). A fall is judged from the pose alone
/// (`loco_sim::pose_fallen`), as from a bag. `view` records every step for a replay page.
#[allow(clippy::too_many_arguments)]
pub fn run_episode(
    model: Arc<RobotModel>,
    track: &Track,
    manifest: &Manifest,
    controller: &Controller,
    vx_cmd: f64,
    spawn_offset: (f32, f32),
    seed: u64,
    mut view: Option<&mut crate::view::ViewRecorder>,
) -> Result<Episode, String> {
    let fixed = match controller {
        Controller::Fixed(name) => Some(manifest.index_of(name).ok_or_else(|| format!("policy '{name}' is not in the manifest"))?),
        Controller::Selector { .. } => None,
    };
    let lookahead = match controller {
        Controller::Selector { lookahead_m } => *lookahead_m,
        Controller::Fixed(_) => 0.0,
    };
    let mut selector = Selector::new(manifest.clone(), DWELL_S)?;
    let mut run = CourseRun::new(model, track, manifest, spawn_offset, seed)?;
    let end_x = track.end_x() as f64;
    let x0 = run.env.state().base_pos[0] as f64;
    let limit_s = (end_x - x0) / vx_cmd.abs().max(0.1) * 2.0 + 10.0;
    let steps = (limit_s / POLICY_DT as f64) as usize;
    let mut trial = Trial { vx_cmd, end_x, ..Trial::default() };
    for k in 0..steps {
        let s = run.env.state();
        let active = match fixed {
            Some(i) => i,
            None => {
                let class = run.env.class_ahead(lookahead);
                selector.update(class, k as f64 * POLICY_DT as f64);
                selector.current().map(|c| c.policy_index).unwrap_or(0)
            }
        };
        let wz = heading_command(s);
        let (vx, wz) = manifest.policies[active].clamp_command(vx_cmd as f32, wz as f32);
        let s = run.step(Some(active), Command { vx, wz })?;
        let t = (k + 1) as f64 * POLICY_DT as f64;
        let done = record(&mut trial, track, s, t);
        if let Some(v) = view.as_deref_mut() {
            v.record(&run.env, t as f32, (vx, wz), &manifest.policies[active].name);
        }
        if done {
            break;
        }
    }
    Ok(Episode { trial, switches: selector.current().map(|c| c.switch_count).unwrap_or(0) })
}

/// Replay a recorded run in-process: at step k the policy and command the
/// controller used (`inputs[k]`, from the bag's /joint_targets); the trial is
/// measured from `first_step` on, exactly as [`crate::bag::BagRun::episode`] does.
pub fn replay_episode(
    model: Arc<RobotModel>,
    track: &Track,
    manifest: &Manifest,
    inputs: &[StepInput],
    first_step: usize,
    vx_cmd: f64,
    seed: u64,
) -> Result<Episode, String> {
    let mut run = CourseRun::new(model, track, manifest, (0.0, 0.0), seed)?;
    let mut trial = Trial { vx_cmd, end_x: track.end_x() as f64, ..Trial::default() };
    let mut switches = 0;
    for (k, input) in inputs.iter().enumerate() {
        let policy = if input.policy.is_empty() {
            None
        } else {
            Some(
                manifest
                    .index_of(&input.policy)
                    .ok_or_else(|| format!("the bag ran policy '{}' at step {k}, which this manifest does not have", input.policy))?,
            )
        };
        if k > 0 && inputs[k - 1].policy != input.policy && !input.policy.is_empty() {
            switches += 1;
        }
        let s = run.step(policy, Command { vx: input.vx, wz: input.wz })?;
        if k >= first_step && record(&mut trial, track, s, (k + 1 - first_step) as f64 * POLICY_DT as f64) {
            break;
        }
    }
    Ok(Episode { trial, switches })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn upright_at(x: f32, y: f32) -> RobotState {
        RobotState { base_pos: [x, y, 0.55], base_quat: [0.0, 0.0, 0.0, 1.0], ..RobotState::default() }
    }

    /// The in-process rule of a trial's end, the same as from a bag (crates/eval/tests/bag.rs):
    /// upright on the course goes on, past the side edge is a failure that says so, the
    /// finish ends it as it was.
    #[test]
    fn a_trial_ends_when_the_base_leaves_the_course_sideways() {
        let track = Track::multi_terrain().unwrap();
        let half = 0.5 * track.width;
        let mut trial = Trial { vx_cmd: 1.0, end_x: track.end_x() as f64, ..Trial::default() };
        assert!(!record(&mut trial, &track, &upright_at(10.0, half - 0.01), 0.02));
        assert!(trial.fell_at.is_none() && !trial.left_course);
        assert!(record(&mut trial, &track, &upright_at(10.1, -(half + 0.01)), 0.04));
        assert_eq!((trial.fell_at, trial.left_course), (Some(0.04), true));
        let m = crate::metrics::trial_metrics(&trial, 0.02);
        assert!(!m.success && m.left_course && m.fail_distance_m.is_some());
        // A fall is a fall, not leaving the course.
        let mut fallen = Trial { vx_cmd: 1.0, end_x: track.end_x() as f64, ..Trial::default() };
        let mut s = upright_at(10.0, 0.0);
        s.base_pos[2] = 0.1;
        assert!(record(&mut fallen, &track, &s, 0.02));
        assert!(fallen.fell_at.is_some() && !fallen.left_course);
    }
}
