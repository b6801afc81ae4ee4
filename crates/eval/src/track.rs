//! One in-process episode on a track, as the paper's multi-terrain evaluation runs
//! it: constant vx, a P controller on heading and lateral offset keeps the robot
//! on the centre line (y = 0, heading +x), the selector picks the specialist from
//! the privileged class under the base (or one fixed policy runs throughout).
//! Observation and action code: `loco-policy`, as in training and in the controller.

use std::sync::Arc;

use loco_policy::selector::Selector;
use loco_policy::{ActionMapping, Command, Manifest, ObservationHistory, OnnxPolicy, ProprioFrame};
use loco_sim::spec::{NUM_JOINTS, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, Scenario, SimEnv, Track};

use crate::metrics::{Sample, Trial};

/// Heading P controller gains (the same as launch_scripts/drive_track.py).
pub const K_HEADING: f64 = 1.5;
pub const K_LATERAL: f64 = 0.8;
pub const MAX_WZ: f64 = 1.0;
/// Selector dwell time, s (the selector node's default).
pub const DWELL_S: f64 = 0.2;

pub enum Controller {
    Selector,
    Fixed(String),
}

pub struct Episode {
    pub trial: Trial,
    pub switches: u32,
}

fn yaw_of(q: [f32; 4]) -> f64 {
    let [x, y, z, w] = q.map(|v| v as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// Run one trial. `spawn_offset` = (dy, dyaw) perturbs the start (per-trial variety).
pub fn run_episode(
    model: Arc<RobotModel>,
    track: &Track,
    manifest: &Manifest,
    controller: &Controller,
    vx_cmd: f64,
    spawn_offset: (f32, f32),
    seed: u64,
) -> Result<Episode, String> {
    let mut policies: Vec<OnnxPolicy> = Vec::new();
    for e in &manifest.policies {
        policies.push(OnnxPolicy::load(&manifest.file_path(e), 1).map_err(|e| e.to_string())?);
    }
    let fixed = match controller {
        Controller::Fixed(name) => {
            Some(manifest.index_of(name).ok_or_else(|| format!("policy '{name}' is not in the manifest"))?)
        }
        Controller::Selector => None,
    };
    let mut selector = Selector::new(manifest.clone(), DWELL_S)?;
    let mut scenario = Scenario::track(track);
    if let Scenario::Fixed { spawn, .. } = &mut scenario {
        spawn[1] += spawn_offset.0;
        spawn[2] += spawn_offset.1;
    }
    let mut env = SimEnv::new(model.clone(), scenario, EnvConfig::default(), seed).map_err(|e| e.to_string())?;
    let mapping = ActionMapping::for_model(&model);
    let mut history = ObservationHistory::default();
    history.push(&ProprioFrame::from_state(env.state()));
    let mut prev = [0.0f32; NUM_JOINTS];
    let end_x = track.end_x() as f64;
    let x0 = env.state().base_pos[0] as f64;
    let limit_s = (end_x - x0) / vx_cmd.abs().max(0.1) * 2.0 + 10.0;
    let steps = (limit_s / POLICY_DT as f64) as usize;
    let mut trial = Trial { vx_cmd, samples: vec![], fell_at: None, end_x };
    for k in 0..steps {
        let s = env.state();
        let active = match fixed {
            Some(i) => i,
            None => {
                let t = k as f64 * POLICY_DT as f64;
                selector.update(s.terrain_class, t);
                selector.current().map(|c| c.policy_index).unwrap_or(0)
            }
        };
        let wz = (-K_HEADING * yaw_of(s.base_quat) - K_LATERAL * s.base_pos[1] as f64).clamp(-MAX_WZ, MAX_WZ);
        let entry = &manifest.policies[active];
        let (cvx, cwz) = entry.clamp_command(vx_cmd as f32, wz as f32);
        let obs = history.input(Command { vx: cvx, wz: cwz }, &prev);
        let a = policies[active].run(&obs).map_err(|e| e.to_string())?;
        let targets = mapping.targets(&a).map_err(|e| e.to_string())?;
        prev.copy_from_slice(&a);
        let s = env.step(&targets).map_err(|e| e.to_string())?;
        history.push(&ProprioFrame::from_state(s));
        let t = (k + 1) as f64 * POLICY_DT as f64;
        trial.samples.push(Sample { t, x: s.base_pos[0] as f64, vx: s.base_lin_vel[0] as f64, wz: s.base_ang_vel[2] as f64 });
        if s.fallen() || !s.is_finite() {
            trial.fell_at = Some(t);
            break;
        }
        if s.base_pos[0] as f64 >= end_x {
            break;
        }
    }
    Ok(Episode { trial, switches: selector.current().map(|c| c.switch_count).unwrap_or(0) })
}
