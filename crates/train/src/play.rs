//! `play`: run a policy in-process (ONNX through ort, `loco-policy`'s observation
//! and action code, exactly as the controller node runs it) on one terrain with a
//! fixed command, and measure tracking and gait.

use std::path::Path;
use std::sync::Arc;

use loco_policy::{ActionMapping, Command, Contract, Manifest, OnnxPolicy, PolicyEntry, PolicyStep, ProprioFrame};
use loco_sim::spec::{NUM_JOINTS, NUM_LEGS, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, Scenario, SimEnv, TerrainClass, TerrainParams};
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct PlayReport {
    pub policy: String,
    pub terrain: String,
    pub friction: f32,
    pub vx_cmd: f32,
    pub wz_cmd: f32,
    pub seconds: f32,
    pub warmup_s: f32,
    pub mean_abs_err_vx: f64,
    pub mean_abs_err_wz: f64,
    pub mean_vx: f64,
    pub mean_wz: f64,
    /// Path length of the base in the horizontal plane, m.
    pub distance_m: f64,
    pub fell: bool,
    pub time_to_fall_s: Option<f64>,
    /// Per foot, LF RF LH RH: share of steps in contact (after warm-up).
    pub contact_frac: [f64; NUM_LEGS],
    pub touchdowns_per_s: [f64; NUM_LEGS],
    /// Mean slip speed of the feet while in contact (all feet), m/s.
    pub foot_slip_mps: f64,
    pub foot_slip_per_foot_mps: [f64; NUM_LEGS],
    /// Share of steps with any non-foot body (knee, shank, thigh, base) in contact.
    pub non_foot_contact_frac: f64,
    pub mean_base_height_m: f64,
    /// Every non-foot contact seen (last physics step of each policy step, after
    /// warm-up), by robot collider and ground collider: what touched what.
    pub non_foot_contact_log: Vec<ContactTally>,
}

/// How often one robot collider touched one ground collider, and where.
#[derive(Clone, Debug, Serialize)]
pub struct ContactTally {
    pub robot_collider: String,
    pub ground: String,
    pub ground_shape: String,
    pub steps: usize,
    pub max_force_n: f32,
    /// Contact point height above the analytic ground (Terrain::height_at) under it,
    /// mean over the steps, m: ~0 on the real surface, > 0 above it.
    pub mean_height_above_terrain_m: f64,
    pub mean_depth_m: f64,
}

/// Find the manifest entry for a policy file (the manifest next to it).
pub fn entry_for_file(policy: &Path) -> Result<PolicyEntry, String> {
    let dir = policy.parent().unwrap_or(Path::new("."));
    let manifest_path = dir.join("manifest.toml");
    let m = Manifest::load(&manifest_path).map_err(|e| e.to_string())?;
    let file = policy.file_name().map(|f| f.to_string_lossy().to_string()).unwrap_or_default();
    m.policies.iter().find(|p| p.file == file).cloned().ok_or_else(|| {
        format!("{} lists no policy with file '{file}'; export the policy with `loco-train export`", manifest_path.display())
    })
}

pub struct PlayArgs<'a> {
    pub policy: &'a Path,
    pub terrain: TerrainClass,
    pub friction: Option<f32>,
    pub command: Command,
    pub seconds: f32,
    pub seed: u64,
    pub warmup_s: f32,
    /// Write the joint positions of every step (CSV: step, 12 joints) here.
    pub trajectory: Option<&'a Path>,
}

pub fn play(model: Arc<RobotModel>, env_cfg: EnvConfig, a: &PlayArgs) -> Result<PlayReport, String> {
    let entry = entry_for_file(a.policy)?;
    Contract::current(&env_cfg.actuator).check(&entry).map_err(|e| e.to_string())?;
    let mut policy = OnnxPolicy::load(a.policy, 1).map_err(|e| e.to_string())?;
    let mut params = TerrainParams::nominal(a.terrain);
    if let Some(mu) = a.friction {
        params = params.with_friction(mu);
    }
    let friction = params.friction();
    let scenario = Scenario::patch(params, 40.0, a.seed).map_err(|e| e.to_string())?;
    let mut env = SimEnv::new(model.clone(), scenario, env_cfg, a.seed).map_err(|e| e.to_string())?;
    let mapping = ActionMapping::for_model(&model);
    let mut policy_step = PolicyStep::new(&ProprioFrame::from_state(env.state()));
    let steps = (a.seconds / POLICY_DT).round() as usize;
    let warm = (a.warmup_s / POLICY_DT).round() as usize;
    let (mut ev, mut ew, mut svx, mut swz, mut n) = (0.0, 0.0, 0.0, 0.0, 0usize);
    let (mut contact, mut touch, mut slip_sum, mut slip_n) =
        ([0usize; NUM_LEGS], [0usize; NUM_LEGS], [0.0f64; NUM_LEGS], [0usize; NUM_LEGS]);
    let (mut non_foot, mut height) = (0usize, 0.0f64);
    let mut distance = 0.0f64;
    let mut last_xy = [env.state().base_pos[0], env.state().base_pos[1]];
    let mut fell_at = None;
    let mut tallies: Vec<ContactTally> = Vec::new();
    let mut traj = String::new();
    let mut record = |step: usize, q: &[f32; NUM_JOINTS]| {
        if a.trajectory.is_some() {
            traj += &format!("{step},{}\n", q.iter().map(|v| format!("{v:.9}")).collect::<Vec<_>>().join(","));
        }
    };
    record(0, &env.state().joint_pos);
    for k in 0..steps {
        let act = policy.run(&policy_step.input(a.command)).map_err(|e| e.to_string())?;
        let targets = policy_step.act(&act, &mapping).map_err(|e| e.to_string())?;
        let s = env.step(&targets).map_err(|e| e.to_string())?.clone();
        policy_step.observe(&ProprioFrame::from_state(&s));
        record(k + 1, &s.joint_pos);
        distance += ((s.base_pos[0] - last_xy[0]).hypot(s.base_pos[1] - last_xy[1])) as f64;
        last_xy = [s.base_pos[0], s.base_pos[1]];
        if s.fallen() || !s.is_finite() {
            fell_at = Some((k + 1) as f64 * POLICY_DT as f64);
            break;
        }
        if k >= warm {
            n += 1;
            ev += (a.command.vx - s.base_lin_vel[0]).abs() as f64;
            ew += (a.command.wz - s.base_ang_vel[2]).abs() as f64;
            svx += s.base_lin_vel[0] as f64;
            swz += s.base_ang_vel[2] as f64;
            height += (s.base_pos[2] - s.ground_height) as f64;
            if s.non_foot_contacts > 0 {
                non_foot += 1;
            }
            for c in env.ground_contacts().into_iter().filter(|c| !c.is_foot) {
                let above = (c.point[2] - env.terrain().height_at(c.point[0], c.point[1])) as f64;
                let k = match tallies.iter().position(|t| t.robot_collider == c.robot_collider && t.ground == c.ground) {
                    Some(k) => k,
                    None => {
                        tallies.push(ContactTally {
                            robot_collider: c.robot_collider.clone(),
                            ground: c.ground.clone(),
                            ground_shape: c.ground_shape.clone(),
                            steps: 0,
                            max_force_n: 0.0,
                            mean_height_above_terrain_m: 0.0,
                            mean_depth_m: 0.0,
                        });
                        tallies.len() - 1
                    }
                };
                let t = &mut tallies[k];
                t.steps += 1;
                t.max_force_n = t.max_force_n.max(c.force);
                t.mean_height_above_terrain_m += above;
                t.mean_depth_m += c.depth as f64;
            }
            for l in 0..NUM_LEGS {
                if s.foot_contact[l] {
                    contact[l] += 1;
                    slip_sum[l] += s.foot_slip_speed[l] as f64;
                    slip_n[l] += 1;
                }
                if s.foot_first_contact[l] {
                    touch[l] += 1;
                }
            }
        }
    }
    if let Some(path) = a.trajectory {
        let header = format!("step,{}\n", loco_sim::spec::JOINT_NAMES.join(","));
        std::fs::write(path, header + &traj).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let nf = n.max(1) as f64;
    let dur = n as f64 * POLICY_DT as f64;
    Ok(PlayReport {
        policy: entry.name,
        terrain: a.terrain.name().into(),
        friction,
        vx_cmd: a.command.vx,
        wz_cmd: a.command.wz,
        seconds: a.seconds,
        warmup_s: a.warmup_s,
        mean_abs_err_vx: ev / nf,
        mean_abs_err_wz: ew / nf,
        mean_vx: svx / nf,
        mean_wz: swz / nf,
        distance_m: distance,
        fell: fell_at.is_some(),
        time_to_fall_s: fell_at,
        contact_frac: std::array::from_fn(|l| contact[l] as f64 / nf),
        touchdowns_per_s: std::array::from_fn(|l| if dur > 0.0 { touch[l] as f64 / dur } else { 0.0 }),
        foot_slip_mps: slip_sum.iter().sum::<f64>() / slip_n.iter().sum::<usize>().max(1) as f64,
        foot_slip_per_foot_mps: std::array::from_fn(|l| slip_sum[l] / slip_n[l].max(1) as f64),
        non_foot_contact_frac: non_foot as f64 / nf,
        mean_base_height_m: height / nf,
        non_foot_contact_log: tallies
            .into_iter()
            .map(|mut t| {
                t.mean_height_above_terrain_m /= t.steps as f64;
                t.mean_depth_m /= t.steps as f64;
                t
            })
            .collect(),
    })
}
