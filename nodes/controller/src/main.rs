//! `controller`: robot state + /cmd_vel -> policy -> /joint_targets, 50 Hz (one
//! answer per /joint_states step).
//!
//! The observation and action code is `loco-policy`'s, the same `loco-train` trains
//! and plays with; one observation history is kept across policy switches.
//! Safety rules (DESIGN.md):
//! - /cmd_vel watchdog: no valid command for `cmd_timeout_s` (0.5 s) -> zero command.
//! - Commands are clamped to the active policy's trained range; non-finite ones and
//!   absurd ones (|v| > `max_abs_command`) are refused with a log line.
//! - A joint state whose matching /imu and /odom have not arrived within
//!   `state_timeout_s`, or an invalid one, gets the hold pose, never a policy step
//!   on half a state. Wrong-length messages are rejected with a log line.
//! - Every policy is checked against this build's contract at load; a mismatch
//!   stops the node with a message listing what differs.
//! - /sim/reset (the simulator's episode reset) and state stamps that go back (a
//!   restarted simulator) clear the observation history and the previous action.

mod step_sync;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use loco_policy::{ActionMapping, Command, Contract, Manifest, OnnxPolicy, PolicyEntry, PolicyStep, ProprioFrame};
use loco_ros::{log, qos, take_all, RosNode};
use loco_sim::spec::{JOINT_NAMES, NUM_JOINTS, POLICY_DT};
use loco_sim::{ActuatorConfig, RobotModel};
use locomotion_msgs as m;
use serde::Deserialize;
use step_sync::StepSync;

const NODE: &str = "controller";

#[derive(Parser)]
#[command(name = "controller", about = "Runs the ONNX locomotion policy on the robot state and publishes PD joint targets")]
struct Cli {
    #[arg(long)]
    params: Option<PathBuf>,
    /// Run this one policy (by manifest name) instead of following the selector.
    #[arg(long)]
    policy: Option<String>,
    /// Policy manifest (overrides the parameter file).
    #[arg(long)]
    manifest: Option<PathBuf>,
    /// Do not answer robot states until the first valid /cmd_vel arrives.
    #[arg(long)]
    wait_for_command: bool,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    manifest: String,
    /// Empty: follow /selector/active_policy (starting with the manifest's default).
    policy: String,
    cmd_timeout_s: f64,
    state_timeout_s: f64,
    max_abs_command: f64,
    wait_for_command: bool,
    inference_threads: usize,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            manifest: "policies/manifest.toml".into(),
            policy: String::new(),
            cmd_timeout_s: 0.5,
            state_timeout_s: 0.1,
            max_abs_command: 10.0,
            wait_for_command: false,
            inference_threads: 1,
        }
    }
}

impl Params {
    /// Refuse values that would panic (`Duration::from_secs_f64` of a negative or NaN
    /// timeout) or silently disable a safety feature (a NaN or huge watchdog timeout).
    fn validate(&self) -> Result<(), String> {
        let timeout = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 && v <= 60.0 {
                Ok(())
            } else {
                Err(format!("parameter {name} must be in (0, 60] s, got {v}"))
            }
        };
        timeout("cmd_timeout_s", self.cmd_timeout_s)?;
        timeout("state_timeout_s", self.state_timeout_s)?;
        if !(self.max_abs_command.is_finite() && self.max_abs_command > 0.0) {
            return Err(format!("parameter max_abs_command must be finite and > 0, got {}", self.max_abs_command));
        }
        if self.inference_threads == 0 {
            return Err("parameter inference_threads must be >= 1".into());
        }
        Ok(())
    }
}

struct Loaded {
    entry: PolicyEntry,
    runtime: OnnxPolicy,
}

const STATS_PERIOD: Duration = Duration::from_secs(2);

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    loco_ros::exit_on_error(NODE, run());
}

fn step_of(t: &m::Time) -> u64 {
    (t.as_secs() / POLICY_DT as f64).round() as u64
}

/// Joint positions/velocities in canonical order, validated.
fn joints_canonical(js: &m::JointState) -> Result<([f32; NUM_JOINTS], [f32; NUM_JOINTS]), String> {
    if js.position.len() != NUM_JOINTS || js.velocity.len() != NUM_JOINTS {
        return Err(format!("{} positions and {} velocities, expected {NUM_JOINTS} each", js.position.len(), js.velocity.len()));
    }
    let order = loco_sim::spec::canonical_order(&js.name)?;
    let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| js.position[order[j]] as f32);
    let qd: [f32; NUM_JOINTS] = std::array::from_fn(|j| js.velocity[order[j]] as f32);
    if q.iter().chain(&qd).any(|v| !v.is_finite()) {
        return Err("non-finite joint position or velocity".into());
    }
    Ok((q, qd))
}

fn frame(js: &m::JointState, imu: &m::Imu, odom: &m::Odometry) -> Result<ProprioFrame, String> {
    let (q, qd) = joints_canonical(js)?;
    let o = imu.orientation;
    let quat = [o.x as f32, o.y as f32, o.z as f32, o.w as f32];
    let w = imu.angular_velocity;
    let v = odom.twist.twist.linear;
    let f = ProprioFrame {
        joint_pos: q,
        joint_vel: qd,
        projected_gravity: loco_sim::projected_gravity(quat),
        base_lin_vel: [v.x as f32, v.y as f32, v.z as f32],
        base_ang_vel: [w.x as f32, w.y as f32, w.z as f32],
    };
    f.validate().map_err(|e| e.to_string())?;
    Ok(f)
}

fn run() -> Result<(), String> {
    let cli = Cli::parse();
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(mf) = cli.manifest {
        p.manifest = mf.display().to_string();
    }
    if let Some(pol) = cli.policy {
        p.policy = pol;
    }
    p.wait_for_command |= cli.wait_for_command;
    p.validate()?;
    let path = {
        let m = PathBuf::from(&p.manifest);
        if m.is_absolute() {
            m
        } else {
            loco_sim::repo_root().join(m)
        }
    };
    let manifest = Manifest::load(&path).map_err(|e| e.to_string())?;
    let actuator = ActuatorConfig::default();
    let contract = Contract::current(&actuator);
    let wanted: Vec<&PolicyEntry> = if p.policy.is_empty() {
        manifest.policies.iter().collect()
    } else {
        vec![manifest.get(&p.policy).ok_or_else(|| {
            format!(
                "policy '{}' is not in {} (it lists: {})",
                p.policy,
                path.display(),
                manifest.policies.iter().map(|e| e.name.as_str()).collect::<Vec<_>>().join(", ")
            )
        })?]
    };
    let mut policies = Vec::new();
    for e in &wanted {
        contract.check(e).map_err(|err| err.to_string())?;
        let runtime = OnnxPolicy::load(&manifest.file_path(e), p.inference_threads).map_err(|err| err.to_string())?;
        policies.push(Loaded { entry: (*e).clone(), runtime });
    }
    if policies.is_empty() {
        return Err(format!("{} lists no policies", path.display()));
    }
    let policy_names: Vec<String> = policies.iter().map(|l| l.entry.name.clone()).collect();
    let index_of = |name: &str| policy_names.iter().position(|n| n == name);
    let mut active = manifest.default_policy.as_deref().and_then(index_of).unwrap_or(0);
    let model = RobotModel::anymal_d().map_err(|e| e.to_string())?;
    let mapping = ActionMapping::for_model(&model);

    let mut node = RosNode::new(NODE)?;
    let js_sub = node.subscription::<m::JointState>("/joint_states", qos::reliable(10))?;
    let imu_sub = node.subscription::<m::Imu>("/imu", qos::reliable(10))?;
    let odom_sub = node.subscription::<m::Odometry>("/odom", qos::reliable(10))?;
    // Best effort accepts both reliable and best-effort /cmd_vel publishers.
    let cmd_sub = node.subscription::<m::Twist>("/cmd_vel", qos::best_effort(10))?;
    let sel_sub =
        node.subscription::<m::PolicySelection>("/selector/active_policy", qos::reliable(10).durability(qos::Durability::TransientLocal))?;
    // The simulator's episode reset (the same message sim_node takes): a new episode
    // starts with an empty observation history and a zero previous action, as in training.
    let reset_sub = node.subscription::<m::StringMsg>("/sim/reset", qos::reliable(10))?;
    let out = node.publisher::<m::JointTargets>("/joint_targets", qos::reliable(100))?;
    log!(
        NODE,
        "policies: {}; active {}; {}",
        policies.iter().map(|l| l.entry.name.as_str()).collect::<Vec<_>>().join(", "),
        policies[active].entry.name,
        if p.policy.is_empty() { "following /selector/active_policy" } else { "fixed policy" }
    );

    // History and previous action: the policy step that training, play and the
    // evaluations run too.
    let mut policy_step = PolicyStep::default();
    let mut command = Command::default();
    let mut last_cmd: Option<Instant> = None;
    let mut watchdog_tripped = false;
    let mut errors = 0u64;
    // Latency from "the step's last state message taken" to "targets published",
    // and ONNX inference time, reported every `STATS_PERIOD` (wall clock).
    let mut lat_us: Vec<f64> = Vec::new();
    let mut inf_us: Vec<f64> = Vec::new();
    let mut last_stats = Instant::now();
    let mut sync: StepSync<m::JointState, m::Imu, m::Odometry> = StepSync::new(Duration::from_secs_f64(p.state_timeout_s));
    let names: Vec<String> = JOINT_NAMES.iter().map(|s| s.to_string()).collect();
    let publish = |step: u64, stamp: m::Time, targets: &[f32; NUM_JOINTS], given: Command, policy_name: &str| {
        let _ = out.publish(m::JointTargets {
            header: m::Header { stamp, frame_id: "base".into() },
            name: names.clone(),
            position: targets.iter().map(|&t| t as f64).collect(),
            kp: vec![actuator.kp as f64; NUM_JOINTS],
            kd: vec![actuator.kd as f64; NUM_JOINTS],
            step,
            command_vx: given.vx,
            command_wz: given.wz,
            policy_name: policy_name.to_string(),
        });
    };
    let stop = loco_ros::shutdown_flag()?;
    loop {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        let mut got = false;
        for c in take_all(&cmd_sub, &mut errors) {
            got = true;
            let (vx, wz) = (c.linear.x, c.angular.z);
            if !(vx.is_finite() && wz.is_finite()) {
                log!(NODE, "refused /cmd_vel with non-finite values (vx {vx}, wz {wz}); keeping the last valid command");
                continue;
            }
            if vx.abs() > p.max_abs_command || wz.abs() > p.max_abs_command {
                log!(NODE, "refused /cmd_vel (vx {vx}, wz {wz}): beyond +-{} ; keeping the last valid command", p.max_abs_command);
                continue;
            }
            let e = &policies[active].entry;
            let (cvx, cwz) = e.clamp_command(vx as f32, wz as f32);
            if (cvx as f64 - vx).abs() > 1e-6 || (cwz as f64 - wz).abs() > 1e-6 {
                log!(NODE, "/cmd_vel (vx {vx:.2}, wz {wz:.2}) clamped to policy '{}' range: (vx {cvx:.2}, wz {cwz:.2})", e.name);
            }
            // The raw command is kept; it is clamped at each step to the range of the
            // policy active then, so a switch never runs a policy out of its range.
            command = Command { vx: vx as f32, wz: wz as f32 };
            last_cmd = Some(Instant::now());
            if watchdog_tripped {
                log!(NODE, "/cmd_vel back: command (vx {cvx:.2}, wz {cwz:.2})");
                watchdog_tripped = false;
            }
        }
        if let Some(t) = last_cmd {
            if t.elapsed().as_secs_f64() > p.cmd_timeout_s && !watchdog_tripped {
                log!(NODE, "no /cmd_vel for {} s: zero command", p.cmd_timeout_s);
                command = Command::default();
                watchdog_tripped = true;
            }
        }
        for s in take_all(&sel_sub, &mut errors) {
            got = true;
            if !p.policy.is_empty() {
                continue;
            }
            match index_of(&s.policy_name) {
                Some(i) if i != active => {
                    log!(NODE, "switching to policy '{}' for terrain {}", s.policy_name, s.terrain);
                    active = i;
                }
                Some(_) => {}
                None => log!(NODE, "selector chose '{}', which is not loaded; keeping '{}'", s.policy_name, policies[active].entry.name),
            }
        }
        for r in take_all(&reset_sub, &mut errors) {
            got = true;
            log!(NODE, "/sim/reset ('{}'): observation history and previous action reset", r.data.trim());
            policy_step.reset();
        }
        for js in take_all(&js_sub, &mut errors) {
            got = true;
            if let Err(e) = joints_canonical(&js) {
                log!(NODE, "rejected /joint_states: {e}");
                continue;
            }
            sync.joints(step_of(&js.header.stamp), js, Instant::now());
        }
        for imu in take_all(&imu_sub, &mut errors) {
            got = true;
            sync.imu(step_of(&imu.header.stamp), imu, Instant::now());
        }
        for od in take_all(&odom_sub, &mut errors) {
            got = true;
            sync.odom(step_of(&od.header.stamp), od, Instant::now());
        }
        // Answer the newest complete step; older ones are superseded (step_sync.rs).
        if let Some(v) = sync.next(Instant::now()) {
            let step = v.step;
            let js = v.joints;
            if let Some(from) = v.restarted_from {
                log!(NODE, "state stamps went back from step {from} to {step} (simulator restarted?): observation history and previous action reset");
                policy_step.reset();
            }
            if p.wait_for_command && last_cmd.is_none() {
                continue;
            }
            let stamp = js.header.stamp;
            let t_ready = Instant::now();
            let mut t_inf = 0.0;
            let (cvx, cwz) = policies[active].entry.clamp_command(command.vx, command.wz);
            let mut given = Command { vx: cvx, wz: cwz };
            // The policy that produced the targets (None: hold pose), named at publish time.
            let mut used = Some(active);
            let targets = match (&v.imu, &v.odom) {
                (Some(imu), Some(odom)) => match frame(&js, imu, odom) {
                    Ok(f) => {
                        policy_step.observe(&f);
                        let obs = policy_step.input(given);
                        let t0 = Instant::now();
                        let ran = policies[active].runtime.run(&obs);
                        t_inf = t0.elapsed().as_secs_f64() * 1e6;
                        match ran.map_err(|e| e.to_string()).and_then(|a| policy_step.act(&a, &mapping).map_err(|e| e.to_string())) {
                            Ok(t) => t,
                            Err(e) => {
                                log!(NODE, "policy step failed ({e}): hold pose");
                                (given, used) = (Command::default(), None);
                                mapping.hold_pose()
                            }
                        }
                    }
                    Err(e) => {
                        log!(NODE, "invalid state at step {step} ({e}): hold pose");
                        (given, used) = (Command::default(), None);
                        mapping.hold_pose()
                    }
                },
                _ => {
                    log!(NODE, "stale state at step {step} (/imu or /odom missing after {} s): hold pose", p.state_timeout_s);
                    (given, used) = (Command::default(), None);
                    mapping.hold_pose()
                }
            };
            publish(step, stamp, &targets, given, used.map_or("", |i| policies[i].entry.name.as_str()));
            lat_us.push(t_ready.elapsed().as_secs_f64() * 1e6);
            inf_us.push(t_inf);
            sync.answered(step);
            if last_stats.elapsed() >= STATS_PERIOD {
                log!(
                    NODE,
                    "stats: {} steps, latency state->targets p50 {:.0} us p99 {:.0} us, inference p50 {:.0} us p99 {:.0} us, {} steps pending",
                    lat_us.len(),
                    pct(&mut lat_us, 0.5),
                    pct(&mut lat_us, 0.99),
                    pct(&mut inf_us, 0.5),
                    pct(&mut inf_us, 0.99),
                    sync.pending_len()
                );
                lat_us.clear();
                inf_us.clear();
                last_stats = Instant::now();
            }
            continue;
        }
        if errors > 0 {
            log!(NODE, "{errors} messages could not be decoded and were dropped");
            errors = 0;
        }
        if !got {
            std::thread::sleep(Duration::from_micros(50));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_timeouts_and_limits_are_refused_by_name() {
        assert!(Params::default().validate().is_ok());
        for (name, p) in [
            ("cmd_timeout_s", Params { cmd_timeout_s: f64::NAN, ..Params::default() }),
            ("cmd_timeout_s", Params { cmd_timeout_s: 1e12, ..Params::default() }),
            ("state_timeout_s", Params { state_timeout_s: -0.1, ..Params::default() }),
            ("max_abs_command", Params { max_abs_command: f64::INFINITY, ..Params::default() }),
            ("inference_threads", Params { inference_threads: 0, ..Params::default() }),
        ] {
            let e = p.validate().unwrap_err();
            assert!(e.contains(name), "{e}");
        }
    }
    use loco_sim::{EnvConfig, Scenario, SimEnv, TerrainClass, TerrainParams};

    /// Messages built the way sim_node builds them.
    fn messages(s: &loco_sim::RobotState) -> (m::JointState, m::Imu, m::Odometry) {
        let v3 = |a: [f32; 3]| m::Vector3 { x: a[0] as f64, y: a[1] as f64, z: a[2] as f64 };
        let q = m::Quaternion { x: s.base_quat[0] as f64, y: s.base_quat[1] as f64, z: s.base_quat[2] as f64, w: s.base_quat[3] as f64 };
        (
            m::JointState {
                name: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
                position: s.joint_pos.iter().map(|&v| v as f64).collect(),
                velocity: s.joint_vel.iter().map(|&v| v as f64).collect(),
                ..Default::default()
            },
            m::Imu { orientation: q, angular_velocity: v3(s.base_ang_vel), ..Default::default() },
            m::Odometry {
                twist: m::TwistWithCovariance {
                    twist: m::Twist { linear: v3(s.base_lin_vel), angular: v3(s.base_ang_vel) },
                    ..Default::default()
                },
                ..Default::default()
            },
        )
    }

    #[test]
    fn frame_from_messages_is_bit_identical_to_the_simulator_state() {
        let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
        let sc = Scenario::patch(TerrainParams::nominal(TerrainClass::Waves), 8.0, 3).unwrap();
        let mut env = SimEnv::new(model, sc, EnvConfig::default(), 3).unwrap();
        for k in 0..30 {
            let t: Vec<f32> = loco_sim::patterns::trot_targets(k as f32 * 0.02).to_vec();
            env.step(&t).unwrap();
        }
        let s = env.state().clone();
        let (js, imu, odom) = messages(&s);
        assert_eq!(frame(&js, &imu, &odom).unwrap(), ProprioFrame::from_state(&s));
    }

    #[test]
    fn joint_states_are_checked_and_reordered() {
        let s = loco_sim::RobotState { joint_pos: std::array::from_fn(|j| j as f32 * 0.1), ..Default::default() };
        let (mut js, _, _) = messages(&s);
        js.name.swap(2, 7);
        js.position.swap(2, 7);
        js.velocity.swap(2, 7);
        let (q, _) = joints_canonical(&js).unwrap();
        assert_eq!(q, s.joint_pos);
        js.position.pop();
        assert!(joints_canonical(&js).unwrap_err().contains("11 positions"));
        let (mut nan, _, _) = messages(&s);
        nan.velocity[0] = f64::INFINITY;
        assert!(joints_canonical(&nan).unwrap_err().contains("non-finite"));
    }
}
