//! Driving a robot along a course's centre line (y = 0, heading +x), as the paper's
//! multi-terrain evaluation does: constant vx, and a P controller on heading and lateral
//! offset for the yaw rate. One place for the gains and for the closed loop on a course
//! ([`CourseRun`]): the in-process track evaluation (`loco-eval track`), the terrain
//! estimator's data collection (`loco-train estimator`) and, with the same gains,
//! `launch_scripts/drive_track.py` on the ROS graph.

use std::sync::Arc;

use loco_sim::{yaw_of, EnvConfig, RobotModel, RobotState, Scenario, SimEnv, Track};

use crate::{ActionMapping, Command, Manifest, OnnxPolicy, PolicyStep, ProprioFrame};

/// The speeds of the paper's multi-terrain evaluation, m/s (constant vx per trial): what
/// `loco-eval track` and `report` run, and what the blind estimator's data are walked at.
pub const TRACK_SPEEDS: [f64; 5] = [0.5, 1.0, 1.5, 2.0, 2.5];

/// Heading P controller gains (the same as launch_scripts/drive_track.py's defaults).
pub const K_HEADING: f64 = 1.5;
pub const K_LATERAL: f64 = 0.8;
pub const MAX_WZ: f64 = 1.0;

/// The yaw rate that turns the robot back onto the centre line.
pub fn heading_command(s: &RobotState) -> f64 {
    (-K_HEADING * yaw_of(s.base_quat) - K_LATERAL * s.base_pos[1] as f64).clamp(-MAX_WZ, MAX_WZ)
}

/// The robot on a course with every manifest policy loaded: one policy step at a time,
/// observation and action code as in the controller node.
pub struct CourseRun {
    pub env: SimEnv,
    policies: Vec<OnnxPolicy>,
    mapping: ActionMapping,
    policy_step: PolicyStep,
    /// The policy input of the last step that ran a policy.
    last_input: Vec<f32>,
}

impl CourseRun {
    /// Spawned at the course's start, offset by `spawn_offset` = (dy, dyaw).
    pub fn new(model: Arc<RobotModel>, track: &Track, manifest: &Manifest, spawn_offset: (f32, f32), seed: u64) -> Result<Self, String> {
        let mut policies = Vec::new();
        for e in &manifest.policies {
            policies.push(OnnxPolicy::load(&manifest.file_path(e), 1).map_err(|e| e.to_string())?);
        }
        let mut scenario = Scenario::track(track);
        if let Scenario::Fixed { spawn, .. } = &mut scenario {
            spawn[1] += spawn_offset.0;
            spawn[2] += spawn_offset.1;
        }
        let env = SimEnv::new(model.clone(), scenario, EnvConfig::default(), seed).map_err(|e| e.to_string())?;
        let policy_step = PolicyStep::new(&ProprioFrame::from_state(env.state()));
        Ok(Self { env, policies, mapping: ActionMapping::for_model(&model), policy_step, last_input: Vec::new() })
    }

    /// One policy step with `policy` (None: hold the default pose, as the
    /// controller does when it has no valid state or policy output).
    pub fn step(&mut self, policy: Option<usize>, command: Command) -> Result<&RobotState, String> {
        self.step_blended(policy, None, command)
    }

    /// [`Self::step`], with the action blended after a switch: `blend` = (the previous
    /// policy, the weight of the new one in [0, 1]); both run on the same input.
    pub fn step_blended(&mut self, policy: Option<usize>, blend: Option<(usize, f32)>, command: Command) -> Result<&RobotState, String> {
        let targets = match policy {
            Some(i) => {
                self.last_input = self.policy_step.input(command);
                let mut a = self.policies[i].run(&self.last_input).map_err(|e| e.to_string())?;
                if let Some((old, w)) = blend.filter(|(old, w)| *old != i && *w < 1.0) {
                    let b = self.policies[old].run(&self.last_input).map_err(|e| e.to_string())?;
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x = w * *x + (1.0 - w) * y);
                }
                self.policy_step.act(&a, &self.mapping).map_err(|e| e.to_string())?
            }
            None => self.mapping.hold_pose(),
        };
        let s = self.env.step(&targets).map_err(|e| e.to_string())?;
        self.policy_step.observe(&ProprioFrame::from_state(s));
        Ok(s)
    }

    /// The 509 policy inputs of the last step that ran a policy.
    pub fn last_input(&self) -> &[f32] {
        &self.last_input
    }
}
