//! One in-process episode on a track, as the paper's multi-terrain evaluation runs
//! it: constant vx, a P controller on heading and lateral offset keeps the robot
//! on the centre line (y = 0, heading +x), the selector picks the specialist from
//! the privileged class under the base, or from the blind estimator's probabilities
//! (or one fixed policy runs throughout).
//! Observation and action code: `loco-policy`, as in training and in the controller.

use std::sync::Arc;

use loco_policy::drive::{heading_command, CourseRun};
use loco_policy::estimate::{BlindSelection, FilterBy};
use loco_policy::selector::Selector;
use loco_policy::{Command, Manifest, SensedFrame};
use loco_sim::spec::POLICY_DT;
use loco_sim::{RobotModel, RobotState, Track};
use serde::{Deserialize, Serialize};

use crate::bag::StepInput;
use crate::metrics::{Sample, Trial, TrialMetrics};

/// Where the selector's class comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ClassSource {
    /// The privileged class `lookahead_m` ahead of the base along its heading (0: under
    /// the base, the paper's rule).
    Privileged { lookahead_m: f32 },
    /// The library's blind estimator on the robot's frames, through the class filter
    /// (`loco_policy::estimate`), as the `terrain_estimator` node in `mode: proprioceptive`
    /// and the `selector` node run it.
    /// `by`: what the filter decides between (`loco_policy::estimate::FilterBy`).
    Proprioceptive { smoothing_s: f64, hysteresis: f32, min_confidence: f32, by: FilterBy },
}

impl ClassSource {
    /// The name `--estimator` takes.
    pub fn name(&self) -> &'static str {
        match self {
            ClassSource::Privileged { .. } => "privileged",
            ClassSource::Proprioceptive { .. } => "proprioceptive",
        }
    }
}

pub enum Controller {
    /// The specialist of the class `ClassSource` gives, after the selector's dwell.
    Selector(ClassSource),
    Fixed(String),
}

/// Seconds after a switch within which a fall counts against the switch.
pub const SWITCH_FALL_WINDOW_S: f64 = 1.0;

/// A policy switch during a trial.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Switch {
    /// Time of the first step the new policy ran, s from the start of the trial.
    pub t: f64,
    /// Where the base was along the track then, m (0 in results written before it was kept).
    #[serde(default)]
    pub x_m: f64,
    pub from: String,
    pub to: String,
    /// The trial fell (not: left the course) within [`SWITCH_FALL_WINDOW_S`] after it.
    pub fell_within: bool,
}

pub struct Episode {
    pub trial: Trial,
    pub switches: Vec<Switch>,
    /// Selector only: steps, and steps whose class (after the filter, before the dwell)
    /// was the class under the feet.
    pub class_steps: u32,
    pub class_right: u32,
    /// Blind selector only: steps the default policy served because the estimate was
    /// unsure (under the filter's minimum confidence).
    pub unsure_steps: u32,
    /// The policy that ran the last step: the one in charge when a trial fell.
    pub final_policy: String,
}

/// One trial of a track run, as the CSV, the JSON, the shards and the report hold it.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrialResult {
    pub vx: f64,
    pub trial: usize,
    pub metrics: TrialMetrics,
    pub switches: Vec<Switch>,
    pub class_steps: u32,
    pub class_right: u32,
    #[serde(default)]
    pub unsure_steps: u32,
    /// The policy that ran the last step (empty in results written before it was kept).
    #[serde(default)]
    pub final_policy: String,
}

/// Switches, and those a fall followed within [`SWITCH_FALL_WINDOW_S`].
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitchCount {
    pub switches: usize,
    pub falls_within: usize,
}

impl SwitchCount {
    fn add(&mut self, s: &Switch) {
        self.switches += 1;
        self.falls_within += s.fell_within as usize;
    }
    /// Share of switches a fall followed (None: no switch).
    pub fn fall_share(&self) -> Option<f64> {
        (self.switches > 0).then(|| self.falls_within as f64 / self.switches as f64)
    }
}

/// What the switches of a track run did: by speed, by (from, to) pair, in all; and how
/// often the selector's class was the class under the feet.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitchingSummary {
    pub by_speed: Vec<(f64, SwitchCount)>,
    pub by_pair: Vec<(String, String, SwitchCount)>,
    pub total: SwitchCount,
    /// Selector runs: share of steps whose class was the class under the feet.
    pub class_accuracy: Option<f64>,
    /// Selector runs: share of steps the default policy served because the blind estimate
    /// was unsure.
    #[serde(default)]
    pub unsure_share: Option<f64>,
}

pub fn switching_summary(trials: &[TrialResult], speeds: &[f64]) -> SwitchingSummary {
    let mut out = SwitchingSummary { by_speed: speeds.iter().map(|&v| (v, SwitchCount::default())).collect(), ..Default::default() };
    let (mut steps, mut right, mut unsure) = (0u64, 0u64, 0u64);
    for t in trials {
        steps += t.class_steps as u64;
        right += t.class_right as u64;
        unsure += t.unsure_steps as u64;
        for s in &t.switches {
            out.total.add(s);
            if let Some((_, c)) = out.by_speed.iter_mut().find(|(v, _)| v.to_bits() == t.vx.to_bits()) {
                c.add(s);
            }
            match out.by_pair.iter_mut().find(|(f, to, _)| *f == s.from && *to == s.to) {
                Some((_, _, c)) => c.add(s),
                None => {
                    let mut c = SwitchCount::default();
                    c.add(s);
                    out.by_pair.push((s.from.clone(), s.to.clone(), c));
                }
            }
        }
    }
    out.by_pair.sort_by(|a, b| b.2.switches.cmp(&a.2.switches).then_with(|| (&a.0, &a.1).cmp(&(&b.0, &b.1))));
    out.class_accuracy = (steps > 0).then(|| right as f64 / steps as f64);
    out.unsure_share = (steps > 0).then(|| unsure as f64 / steps as f64);
    out
}

/// Mark the switches that a fall followed within the window.
fn judge_switches(switches: &mut [Switch], trial: &Trial) {
    let fall = if trial.left_course { None } else { trial.fell_at };
    for s in switches {
        s.fell_within = fall.is_some_and(|f| f >= s.t && f - s.t <= SWITCH_FALL_WINDOW_S);
    }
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
    blend_steps: usize,
    dwell_s: f64,
    mut view: Option<&mut crate::view::ViewRecorder>,
) -> Result<Episode, String> {
    let fixed = match controller {
        Controller::Fixed(name) => Some(manifest.index_of(name).ok_or_else(|| format!("policy '{name}' is not in the manifest"))?),
        Controller::Selector(_) => None,
    };
    let source = match controller {
        Controller::Selector(s) => *s,
        Controller::Fixed(_) => ClassSource::Privileged { lookahead_m: 0.0 },
    };
    let mut blind = match source {
        ClassSource::Proprioceptive { smoothing_s, hysteresis, min_confidence, by } if fixed.is_none() => {
            Some(BlindSelection::load(manifest, smoothing_s, hysteresis, min_confidence, by)?)
        }
        _ => None,
    };
    let mut selector = Selector::new(manifest.clone(), dwell_s)?;
    let mut run = CourseRun::new(model, track, manifest, spawn_offset, seed)?;
    let (mut switches, mut class_steps, mut class_right, mut unsure_steps) = (Vec::new(), 0u32, 0u32, 0u32);
    let mut previous: Option<usize> = None;
    // The policy before the last switch and the step of the switch (action blending).
    let mut last_switch: Option<(usize, usize)> = None;
    let end_x = track.end_x() as f64;
    let x0 = run.env.state().base_pos[0] as f64;
    let limit_s = (end_x - x0) / vx_cmd.abs().max(0.1) * 2.0 + 10.0;
    let steps = (limit_s / POLICY_DT as f64) as usize;
    let mut trial = Trial { vx_cmd, end_x, ..Trial::default() };
    for k in 0..steps {
        let s = run.env.state();
        let t_step = k as f64 * POLICY_DT as f64;
        let active = match fixed {
            Some(i) => i,
            None => {
                // `class` is what the class statistics count: the blind estimate in force
                // (one made while the robot does not walk changes nothing, as in the ROS
                // graph), or the privileged class.
                let class = match (&mut blind, source) {
                    (Some(blind), _) => blind.step(&SensedFrame::from_state(s), &mut selector, t_step)?.0,
                    (None, ClassSource::Privileged { lookahead_m }) => {
                        let class = run.env.class_ahead(lookahead_m);
                        selector.update(class, t_step);
                        Some(class)
                    }
                    (None, ClassSource::Proprioceptive { .. }) => unreachable!("the estimator is loaded for this source"),
                };
                class_steps += 1;
                class_right += (class == Some(run.env.class_under_feet())) as u32;
                unsure_steps += selector.current().is_some_and(|c| c.uncertain) as u32;
                selector.current().map_or(selector.default_policy(), |c| c.policy_index)
            }
        };
        if let Some(p) = previous.filter(|&p| p != active) {
            switches.push(Switch {
                t: t_step,
                x_m: s.base_pos[0] as f64,
                from: manifest.policies[p].name.clone(),
                to: manifest.policies[active].name.clone(),
                fell_within: false,
            });
            last_switch = Some((p, k));
        }
        previous = Some(active);
        // For `blend_steps` after a switch the action moves linearly from the old policy's
        // to the new one's (both on the same input).
        let blend =
            last_switch.filter(|(_, at)| k - at < blend_steps).map(|(old, at)| (old, (k - at + 1) as f32 / (blend_steps + 1) as f32));
        let wz = heading_command(s);
        let (vx, wz) = manifest.policies[active].clamp_command(vx_cmd as f32, wz as f32);
        let s = run.step_blended(Some(active), blend, Command { vx, wz })?;
        let t = (k + 1) as f64 * POLICY_DT as f64;
        let done = record(&mut trial, track, s, t);
        if let Some(v) = view.as_deref_mut() {
            v.record(&run.env, t as f32, (vx, wz), &manifest.policies[active].name);
        }
        if done {
            break;
        }
    }
    judge_switches(&mut switches, &trial);
    let final_policy = previous.map(|p| manifest.policies[p].name.clone()).unwrap_or_default();
    Ok(Episode { trial, switches, class_steps, class_right, unsure_steps, final_policy })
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
    let mut switches = Vec::new();
    let mut final_policy = String::new();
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
        if k > 0 && inputs[k - 1].policy != input.policy && !input.policy.is_empty() && k >= first_step {
            let t = (k - first_step) as f64 * POLICY_DT as f64;
            let x_m = run.env.state().base_pos[0] as f64;
            switches.push(Switch { t, x_m, from: inputs[k - 1].policy.clone(), to: input.policy.clone(), fell_within: false });
        }
        let s = run.step(policy, Command { vx: input.vx, wz: input.wz })?;
        final_policy.clone_from(&input.policy);
        if k >= first_step && record(&mut trial, track, s, (k + 1 - first_step) as f64 * POLICY_DT as f64) {
            break;
        }
    }
    judge_switches(&mut switches, &trial);
    Ok(Episode { trial, switches, class_steps: 0, class_right: 0, unsure_steps: 0, final_policy })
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
    fn a_fall_within_a_second_of_a_switch_counts_against_it_and_the_summary_adds_up() {
        let sw = |t: f64, from: &str, to: &str| Switch { t, x_m: 0.0, from: from.into(), to: to.into(), fell_within: false };
        let mut fell = Trial { fell_at: Some(10.5), ..Trial::default() };
        let mut a = vec![sw(3.0, "flat", "boxes"), sw(9.8, "boxes", "waves"), sw(10.6, "waves", "flat")];
        judge_switches(&mut a, &fell);
        assert_eq!(a.iter().map(|s| s.fell_within).collect::<Vec<_>>(), [false, true, false]);
        // Leaving the course is a failure, not a fall.
        fell.left_course = true;
        judge_switches(&mut a, &fell);
        assert!(a.iter().all(|s| !s.fell_within));
        fell.left_course = false;
        judge_switches(&mut a, &fell);
        let m = crate::metrics::trial_metrics(&fell, 0.02);
        let trials = vec![
            TrialResult {
                vx: 1.0,
                trial: 0,
                metrics: m,
                switches: a,
                class_steps: 100,
                class_right: 90,
                unsure_steps: 10,
                final_policy: "waves".into(),
            },
            TrialResult {
                vx: 2.0,
                trial: 0,
                metrics: m,
                switches: vec![sw(1.0, "flat", "boxes")],
                class_steps: 100,
                class_right: 70,
                unsure_steps: 0,
                final_policy: "boxes".into(),
            },
        ];
        let s = switching_summary(&trials, &[1.0, 2.0]);
        assert_eq!(s.total, SwitchCount { switches: 4, falls_within: 1 });
        assert_eq!(s.by_speed[0].1, SwitchCount { switches: 3, falls_within: 1 });
        assert_eq!(s.by_pair[0], ("flat".to_string(), "boxes".to_string(), SwitchCount { switches: 2, falls_within: 0 }));
        assert_eq!(s.class_accuracy, Some(0.8));
        assert_eq!(s.unsure_share, Some(0.05));
    }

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
