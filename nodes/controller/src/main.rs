//! `controller`: robot state + /cmd_vel -> policy -> /joint_targets, 50 Hz (one
//! answer per /joint_states step).
//!
//! A thin ROS shell around [`controller::core::ControllerCore`], which holds the logic
//! and its safety rules (command watchdog, clamping, refusal, policy switch, step
//! synchronisation, hold pose, resets) and is unit-tested without ROS. This file loads
//! the parameters and the policies, takes messages off the topics, logs what the core
//! says and publishes its answers. Every policy is checked against this build's contract
//! at load; a mismatch stops the node with a message listing what differs.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use controller::core::{Answer, ControllerCore, CoreConfig, Loaded};
use loco_policy::{ActionMapping, Contract, Manifest, OnnxPolicy, PolicyEntry};
use loco_ros::{log, qos, take_all, RosNode};
use loco_sim::spec::JOINT_NAMES;
use loco_sim::{ActuatorConfig, RobotModel};
use locomotion_msgs as m;
use serde::{Deserialize, Serialize};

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

#[derive(Deserialize, Serialize)]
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
    /// Real-time settings (loco_ros::realtime): cores, SCHED_FIFO priority of the control
    /// loop, memory lock. Off by default; `run_stack.sh --rt-core K` sets them.
    cpu_affinity: Vec<usize>,
    thread_priority: i32,
    lock_memory: bool,
    /// Run the policy once, its answer discarded, this long before the next state is due
    /// (the period measured from the last steps; only when it is at least 4x this lead, so
    /// never in lockstep): the weights are back in the caches when the state comes. 0: off.
    warm_up_lead_s: f64,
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
            cpu_affinity: Vec::new(),
            thread_priority: 0,
            lock_memory: false,
            warm_up_lead_s: 0.001,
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
        if !(self.warm_up_lead_s.is_finite() && (0.0..=0.01).contains(&self.warm_up_lead_s)) {
            return Err(format!("parameter warm_up_lead_s must be in [0, 0.01] s, got {}", self.warm_up_lead_s));
        }
        self.realtime().validate()
    }
}

impl Params {
    fn realtime(&self) -> loco_ros::realtime::RealtimeSettings {
        loco_ros::realtime::RealtimeSettings {
            cpu_affinity: self.cpu_affinity.clone(),
            thread_priority: self.thread_priority,
            lock_memory: self.lock_memory,
        }
    }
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

fn run() -> Result<(), String> {
    let cli = Cli::parse_from(loco_ros::ros_args::init()?);
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(mf) = cli.manifest {
        p.manifest = mf.display().to_string();
    }
    if let Some(pol) = cli.policy {
        p.policy = pol;
    }
    p.wait_for_command |= cli.wait_for_command;
    p.validate()?;
    let path = loco_ros::params::repo_path(&p.manifest);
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
    let active = manifest.default_policy.as_deref().and_then(|d| policies.iter().position(|l| l.entry.name == d)).unwrap_or(0);
    let model = RobotModel::anymal_d().map_err(|e| e.to_string())?;
    let cfg = CoreConfig {
        cmd_timeout: Duration::from_secs_f64(p.cmd_timeout_s),
        state_timeout: Duration::from_secs_f64(p.state_timeout_s),
        max_abs_command: p.max_abs_command,
        fixed_policy: !p.policy.is_empty(),
        wait_for_command: p.wait_for_command,
    };
    let mut core = ControllerCore::new(cfg, policies, active, ActionMapping::for_model(&model))?;

    let mut node = RosNode::new(NODE)?;
    // Sensor data as ROS 2 subscribes it (SensorDataQoS: best effort), which matches
    // reliable publishers (sim_node) and best-effort drivers alike; a reliable
    // subscription never matches a best-effort driver.
    let mut js_sub = node.subscription::<m::JointState>("/joint_states", qos::best_effort(10))?;
    let mut imu_sub = node.subscription::<m::Imu>("/imu", qos::best_effort(10))?;
    let mut odom_sub = node.subscription::<m::Odometry>("/odom", qos::best_effort(10))?;
    // Best effort accepts both reliable and best-effort /cmd_vel publishers.
    let mut cmd_sub = node.subscription::<m::Twist>("/cmd_vel", qos::best_effort(10))?;
    let mut sel_sub =
        node.subscription::<m::PolicySelection>("/selector/active_policy", qos::reliable(10).durability(qos::Durability::TransientLocal))?;
    // The simulator's episode reset (the same message sim_node takes): a new episode
    // starts with an empty observation history and a zero previous action, as in training.
    let mut reset_sub = node.subscription::<m::StringMsg>("/sim/reset", qos::reliable(10))?;
    let mut waiter = loco_ros::Waiter::new()?;
    waiter.watch(&mut js_sub)?;
    waiter.watch(&mut imu_sub)?;
    waiter.watch(&mut odom_sub)?;
    waiter.watch(&mut cmd_sub)?;
    waiter.watch(&mut sel_sub)?;
    waiter.watch(&mut reset_sub)?;
    let out = node.publisher::<m::JointTargets>("/joint_targets", qos::reliable(100))?;
    // After the middleware started its threads: they are pinned with the loop (the
    // affinity is per thread, applied to all there are) but stay on the normal
    // scheduler; only this thread, which answers the states, runs at FIFO priority.
    let realtime = p.realtime().apply()?;
    for line in &realtime {
        log!(NODE, "{line}");
    }
    let realtime = if realtime.is_empty() { "off".to_string() } else { realtime.join("; ") };
    log!(
        NODE,
        "policies: {}; active {}; {}",
        core.policy_names().join(", "),
        core.active().name,
        if p.policy.is_empty() { "following /selector/active_policy" } else { "fixed policy" }
    );

    let mut errors = 0u64;
    // Latency from "the step's last state message taken" to "targets published",
    // and ONNX inference time, reported every `STATS_PERIOD` (wall clock).
    let mut lat_us: Vec<f64> = Vec::new();
    let mut inf_us: Vec<f64> = Vec::new();
    let mut last_stats = Instant::now();
    let names: Vec<String> = JOINT_NAMES.iter().map(|s| s.to_string()).collect();
    let publish = |a: &Answer| {
        let _ = out.publish(m::JointTargets {
            // Joint-space targets have no spatial frame (as /joint_states).
            header: m::Header { stamp: a.stamp, frame_id: String::new() },
            name: names.clone(),
            position: a.targets.iter().map(|&t| t as f64).collect(),
            kp: vec![actuator.kp as f64; a.targets.len()],
            kd: vec![actuator.kd as f64; a.targets.len()],
            step: a.step,
            command_vx: a.given.vx,
            command_wz: a.given.wz,
            policy_name: a.policy_name.clone(),
        });
    };
    let say = |line: Option<String>| {
        if let Some(l) = line {
            log!(NODE, "{l}");
        }
    };
    let stop = loco_ros::shutdown_flag()?;
    let mut logs = Vec::new();
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    // Per diagnostics period: answered steps, hold-pose answers, latency; the last stamp.
    let (mut diag_t, mut diag_steps, mut diag_holds, mut diag_lat) = (Instant::now(), 0u64, 0u64, Vec::<f64>::new());
    let mut last_stamp = m::Time::default();
    // The cache warm-up (`warm_up_lead_s`): the state period, measured between answers,
    // and when the next warm-up is due.
    let warm_up_lead = Duration::from_secs_f64(p.warm_up_lead_s);
    let mut warm_up = WarmUp::new(warm_up_lead);
    let mut warm_ups = 0usize;
    loop {
        if diagnostics.due() {
            let rate = diag_steps as f64 / diag_t.elapsed().as_secs_f64().max(1e-6);
            let cmd = core.command();
            let (level, message) = if diag_holds > 0 {
                (
                    loco_ros::Level::Warn,
                    format!("{diag_holds} steps answered with the hold pose (stale or invalid state, or a failed policy step)"),
                )
            } else if diag_steps == 0 {
                (loco_ros::Level::Ok, "waiting for the simulator's state".to_string())
            } else {
                (loco_ros::Level::Ok, format!("running policy '{}'", core.active().name))
            };
            let cmd_vel = match (core.has_command(), core.command_timed_out()) {
                (false, _) => "none yet",
                (true, true) => "timed out: zero command",
                (true, false) => "live",
            };
            diagnostics.publish(
                last_stamp,
                level,
                &message,
                &[
                    ("policy", core.active().name.clone()),
                    ("cmd_vel", cmd_vel.into()),
                    ("command_vx", format!("{:.2}", cmd.vx)),
                    ("command_wz", format!("{:.2}", cmd.wz)),
                    ("steps_per_s", format!("{rate:.1}")),
                    ("hold_pose_steps", diag_holds.to_string()),
                    ("latency_p99_us", if diag_lat.is_empty() { "none".into() } else { format!("{:.0}", pct(&mut diag_lat, 0.99)) }),
                    ("pending_steps", core.pending_steps().to_string()),
                    ("realtime", realtime.clone()),
                ],
            );
            (diag_t, diag_steps, diag_holds) = (Instant::now(), 0, 0);
            diag_lat.clear();
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        let mut got = false;
        for c in take_all(&cmd_sub, &mut errors) {
            got = true;
            say(core.on_cmd_vel(c.linear.x, c.angular.z, Instant::now()));
        }
        say(core.check_watchdog(Instant::now()));
        for s in take_all(&sel_sub, &mut errors) {
            got = true;
            say(core.on_selection(&s.policy_name, &s.terrain));
        }
        for r in take_all(&reset_sub, &mut errors) {
            got = true;
            say(Some(core.on_reset(&r.data)));
        }
        for js in take_all(&js_sub, &mut errors) {
            got = true;
            say(core.on_joint_state(js, Instant::now()));
        }
        for imu in take_all(&imu_sub, &mut errors) {
            got = true;
            core.on_imu(imu, Instant::now());
        }
        for od in take_all(&odom_sub, &mut errors) {
            got = true;
            core.on_odom(od, Instant::now());
        }
        // Answer the newest complete step; older ones are superseded (step_sync.rs).
        let t_ready = Instant::now();
        let answer = core.answer(t_ready, &mut logs);
        for l in logs.drain(..) {
            log!(NODE, "{l}");
        }
        if let Some(a) = answer {
            publish(&a);
            warm_up.answered(t_ready);
            lat_us.push(t_ready.elapsed().as_secs_f64() * 1e6);
            diag_lat.push(t_ready.elapsed().as_secs_f64() * 1e6);
            diag_steps += 1;
            diag_holds += a.policy_name.is_empty() as u64;
            last_stamp = a.stamp;
            inf_us.push(a.inference_us);
            if last_stats.elapsed() >= STATS_PERIOD {
                log!(
                    NODE,
                    "stats: {} steps, latency state->targets p50 {:.0} us p99 {:.0} us, inference p50 {:.0} us p99 {:.0} us, {} steps pending, {} cache warm-ups",
                    lat_us.len(),
                    pct(&mut lat_us, 0.5),
                    pct(&mut lat_us, 0.99),
                    pct(&mut inf_us, 0.5),
                    pct(&mut inf_us, 0.99),
                    core.pending_steps(),
                    warm_ups
                );
                warm_ups = 0;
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
        if warm_up.due(Instant::now()) {
            warm_ups += core.warm_up().is_some() as usize;
            continue;
        }
        if !got {
            // Until a message; at the latest in 5 ms for the timers (the /cmd_vel watchdog,
            // a step whose /imu or /odom is late, diagnostics), or at the warm-up.
            waiter.wait(warm_up.wait_at_most(Instant::now(), Duration::from_millis(5)));
        }
    }
}

/// When to warm the policy's caches: `lead` before the next state, the period being the
/// mean interval between the last answers (an exponential average), and only while that
/// period is at least 4 leads (not in lockstep, where the next state follows the targets).
struct WarmUp {
    lead: Duration,
    last_answer: Option<Instant>,
    period_s: Option<f64>,
    due_at: Option<Instant>,
}

impl WarmUp {
    fn new(lead: Duration) -> Self {
        Self { lead, last_answer: None, period_s: None, due_at: None }
    }

    fn answered(&mut self, at: Instant) {
        if let Some(prev) = self.last_answer {
            let dt = at.duration_since(prev).as_secs_f64();
            self.period_s = Some(self.period_s.map_or(dt, |p| 0.9 * p + 0.1 * dt));
        }
        self.last_answer = Some(at);
        self.due_at = match self.period_s {
            Some(p) if !self.lead.is_zero() && p >= 4.0 * self.lead.as_secs_f64() => Some(at + Duration::from_secs_f64(p) - self.lead),
            _ => None,
        };
    }

    /// Whether the warm-up is due now (once per step).
    fn due(&mut self, now: Instant) -> bool {
        if self.due_at.is_some_and(|t| now >= t) {
            self.due_at = None;
            return true;
        }
        false
    }

    /// How long to wait for messages: `longest`, or until the warm-up.
    fn wait_at_most(&self, now: Instant, longest: Duration) -> Duration {
        self.due_at.map_or(longest, |t| t.saturating_duration_since(now).min(longest))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_warm_up_comes_a_lead_before_the_next_state_and_never_in_lockstep() {
        let t0 = Instant::now();
        let ms = |k: f64| t0 + Duration::from_secs_f64(k * 1e-3);
        let mut w = WarmUp::new(Duration::from_millis(1));
        w.answered(ms(0.0));
        assert!(!w.due(ms(30.0)), "no period known yet");
        w.answered(ms(20.0));
        // Period 20 ms: due at 39 ms, once.
        assert!(!w.due(ms(38.5)));
        assert_eq!(w.wait_at_most(ms(38.5), Duration::from_millis(5)), Duration::from_micros(500));
        assert!(w.due(ms(39.0)) && !w.due(ms(39.5)));
        // Lockstep: answers 0.8 ms apart bring the period under 4 leads: no warm-up.
        let mut l = WarmUp::new(Duration::from_millis(1));
        for k in 0..60 {
            l.answered(ms(0.8 * k as f64));
        }
        assert!(!l.due(ms(100.0)));
        assert_eq!(l.wait_at_most(ms(100.0), Duration::from_millis(5)), Duration::from_millis(5));
        // Off.
        let mut off = WarmUp::new(Duration::ZERO);
        off.answered(ms(0.0));
        off.answered(ms(20.0));
        assert!(!off.due(ms(60.0)));
    }

    #[test]
    fn bad_timeouts_and_limits_are_refused_by_name() {
        assert!(Params::default().validate().is_ok());
        for (name, p) in [
            ("cmd_timeout_s", Params { cmd_timeout_s: f64::NAN, ..Params::default() }),
            ("cmd_timeout_s", Params { cmd_timeout_s: 1e12, ..Params::default() }),
            ("state_timeout_s", Params { state_timeout_s: -0.1, ..Params::default() }),
            ("max_abs_command", Params { max_abs_command: f64::INFINITY, ..Params::default() }),
            ("inference_threads", Params { inference_threads: 0, ..Params::default() }),
            ("thread_priority", Params { thread_priority: 120, ..Params::default() }),
            ("cpu_affinity", Params { cpu_affinity: vec![4096], ..Params::default() }),
            ("warm_up_lead_s", Params { warm_up_lead_s: -0.001, ..Params::default() }),
            ("warm_up_lead_s", Params { warm_up_lead_s: f64::NAN, ..Params::default() }),
        ] {
            let e = p.validate().unwrap_err();
            assert!(e.contains(name), "{e}");
        }
    }
}
