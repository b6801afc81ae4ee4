//! The controller's logic without ROS: commands and their watchdog, the policy switch,
//! step synchronisation, the policy step and the hold pose. The node (`main.rs`) takes
//! messages off the topics, hands them here with the time they arrived, logs what this
//! returns and publishes the answers; the unit tests below drive it the same way, with
//! the shipped ONNX policies and injected clocks.
//!
//! Safety rules (DESIGN.md):
//! - /cmd_vel watchdog: no valid command for `cmd_timeout` -> zero command.
//! - Commands are clamped, at every step, to the range of the policy active at that step;
//!   non-finite ones and absurd ones (|v| > `max_abs_command`) are refused.
//! - A joint state whose /imu and /odom have not arrived within `state_timeout`, or an
//!   invalid one, gets the hold pose, never a policy step on half a state.
//! - /sim/reset and state stamps that go back (a restarted simulator) clear the
//!   observation history and the previous action.

use std::time::{Duration, Instant};

use loco_policy::{ActionMapping, Command, OnnxPolicy, PolicyEntry, PolicyStep};
use loco_sim::spec::NUM_JOINTS;
use locomotion_msgs as m;

use loco_ros::robot_state::{frame, joints_canonical, step_of};
use loco_ros::step_sync::StepSync;

/// A policy of the library, loaded.
pub struct Loaded {
    pub entry: PolicyEntry,
    pub runtime: OnnxPolicy,
}

#[derive(Clone, Debug, PartialEq)]
pub struct CoreConfig {
    pub cmd_timeout: Duration,
    pub state_timeout: Duration,
    pub max_abs_command: f64,
    /// Run the policy the core starts with and ignore the selector.
    pub fixed_policy: bool,
    /// Answer no state until the first valid command.
    pub wait_for_command: bool,
}

/// One answered step: what to publish on /joint_targets.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    pub step: u64,
    pub stamp: m::Time,
    pub targets: [f32; NUM_JOINTS],
    /// The command the targets answer (zero for the hold pose).
    pub given: Command,
    /// The policy that produced the targets; empty for the hold pose.
    pub policy_name: String,
    /// ONNX inference time, us (0 for the hold pose).
    pub inference_us: f64,
}

pub struct ControllerCore {
    cfg: CoreConfig,
    policies: Vec<Loaded>,
    active: usize,
    mapping: ActionMapping,
    /// History and previous action: the policy step that training, play and the
    /// evaluations run too.
    policy_step: PolicyStep,
    /// The raw (unclamped) command: it is clamped at each step to the range of the policy
    /// active then, so a switch never runs a policy out of its range.
    command: Command,
    last_cmd: Option<Instant>,
    watchdog_tripped: bool,
    sync: StepSync<m::JointState, m::Imu, m::Odometry>,
}

impl ControllerCore {
    /// `policies` must not be empty; `active` is the one to start with.
    pub fn new(cfg: CoreConfig, policies: Vec<Loaded>, active: usize, mapping: ActionMapping) -> Result<Self, String> {
        if policies.is_empty() {
            return Err("the controller needs at least one policy".into());
        }
        if active >= policies.len() {
            return Err(format!("active policy {active} of {} loaded", policies.len()));
        }
        let sync = StepSync::new(cfg.state_timeout);
        Ok(Self {
            cfg,
            policies,
            active,
            mapping,
            policy_step: PolicyStep::default(),
            command: Command::default(),
            last_cmd: None,
            watchdog_tripped: false,
            sync,
        })
    }

    pub fn active(&self) -> &PolicyEntry {
        &self.policies[self.active].entry
    }
    pub fn policy_names(&self) -> Vec<&str> {
        self.policies.iter().map(|l| l.entry.name.as_str()).collect()
    }
    /// The raw command in force (zero after the watchdog tripped).
    pub fn command(&self) -> Command {
        self.command
    }
    pub fn prev_action(&self) -> &[f32; NUM_JOINTS] {
        self.policy_step.prev_action()
    }
    /// Whether the /cmd_vel watchdog has zeroed the command (until the next valid one).
    pub fn command_timed_out(&self) -> bool {
        self.watchdog_tripped
    }
    /// Whether any valid /cmd_vel has arrived yet.
    pub fn has_command(&self) -> bool {
        self.last_cmd.is_some()
    }
    pub fn pending_steps(&self) -> usize {
        self.sync.pending_len()
    }

    /// A /cmd_vel at `now`. Returns the log line, if any.
    pub fn on_cmd_vel(&mut self, vx: f64, wz: f64, now: Instant) -> Option<String> {
        if !(vx.is_finite() && wz.is_finite()) {
            return Some(format!("refused /cmd_vel with non-finite values (vx {vx}, wz {wz}); keeping the last valid command"));
        }
        let limit = self.cfg.max_abs_command;
        if vx.abs() > limit || wz.abs() > limit {
            return Some(format!("refused /cmd_vel (vx {vx}, wz {wz}): beyond +-{limit} ; keeping the last valid command"));
        }
        self.command = Command { vx: vx as f32, wz: wz as f32 };
        let first = self.last_cmd.is_none();
        self.last_cmd = Some(now);
        let e = self.active();
        let (cvx, cwz) = e.clamp_command(vx as f32, wz as f32);
        let mut facts = Vec::new();
        if (cvx as f64 - vx).abs() > 1e-6 || (cwz as f64 - wz).abs() > 1e-6 {
            facts.push(format!("/cmd_vel (vx {vx:.2}, wz {wz:.2}) clamped to policy '{}' range: (vx {cvx:.2}, wz {cwz:.2})", e.name));
        }
        // The first command is logged: until it arrives the robot stands (zero command), and
        // an operator who sees it not move asks first whether /cmd_vel was ever matched.
        if first {
            facts.push(format!("first /cmd_vel: command (vx {cvx:.2}, wz {cwz:.2})"));
        }
        if self.watchdog_tripped {
            self.watchdog_tripped = false;
            facts.push(format!("/cmd_vel back: command (vx {cvx:.2}, wz {cwz:.2})"));
        }
        (!facts.is_empty()).then(|| facts.join("; "))
    }

    /// The /cmd_vel watchdog at `now`. Returns the log line when it trips.
    pub fn check_watchdog(&mut self, now: Instant) -> Option<String> {
        let t = self.last_cmd?;
        if now.saturating_duration_since(t) > self.cfg.cmd_timeout && !self.watchdog_tripped {
            self.command = Command::default();
            self.watchdog_tripped = true;
            return Some(format!("no /cmd_vel for {} s: zero command", self.cfg.cmd_timeout.as_secs_f64()));
        }
        None
    }

    /// A /selector/active_policy message. Returns the log line, if any.
    pub fn on_selection(&mut self, policy_name: &str, terrain: &str) -> Option<String> {
        if self.cfg.fixed_policy {
            return None;
        }
        match self.policies.iter().position(|l| l.entry.name == policy_name) {
            Some(i) if i != self.active => {
                self.active = i;
                Some(format!("switching to policy '{policy_name}' for terrain {terrain}"))
            }
            Some(_) => None,
            None => Some(format!("selector chose '{policy_name}', which is not loaded; keeping '{}'", self.active().name)),
        }
    }

    /// A /sim/reset: a new episode starts with an empty history and a zero previous action.
    pub fn on_reset(&mut self, data: &str) -> String {
        self.policy_step.reset();
        format!("/sim/reset ('{}'): observation history and previous action reset", data.trim())
    }

    /// A /joint_states message. Returns the log line of a rejected one.
    pub fn on_joint_state(&mut self, js: m::JointState, now: Instant) -> Option<String> {
        if let Err(e) = joints_canonical(&js) {
            return Some(format!("rejected /joint_states: {e}"));
        }
        self.sync.joints(step_of(&js.header.stamp), js, now);
        None
    }
    pub fn on_imu(&mut self, imu: m::Imu, now: Instant) {
        self.sync.imu(step_of(&imu.header.stamp), imu, now);
    }
    pub fn on_odom(&mut self, odom: m::Odometry, now: Instant) {
        self.sync.odom(step_of(&odom.header.stamp), odom, now);
    }

    /// The answer to the newest step that is ready at `now` (complete, or its /imu or
    /// /odom timed out), with the log lines of what happened on the way.
    /// Run the active policy once on the current input and discard what it says: brings
    /// its ~0.9 MB of weights back into the caches shortly before the next state is due
    /// (between two 50 Hz steps other work evicts them, and a cold inference takes 4-7x a
    /// warm one: docs/benchmarks.md). Changes no state. Returns the inference time, us, or
    /// None before the first observed state.
    pub fn warm_up(&mut self) -> Option<f64> {
        if self.policy_step.is_empty() {
            return None;
        }
        let entry = &self.policies[self.active].entry;
        let (vx, wz) = entry.clamp_command(self.command.vx, self.command.wz);
        let obs = self.policy_step.input(Command { vx, wz });
        let t0 = Instant::now();
        let _ = self.policies[self.active].runtime.run(&obs);
        Some(t0.elapsed().as_secs_f64() * 1e6)
    }

    pub fn answer(&mut self, now: Instant, logs: &mut Vec<String>) -> Option<Answer> {
        let v = self.sync.next(now)?;
        let step = v.step;
        if let Some(from) = v.restarted_from {
            logs.push(format!(
                "state stamps went back from step {from} to {step} (simulator restarted?): observation history and previous action reset"
            ));
            self.policy_step.reset();
        }
        if self.cfg.wait_for_command && self.last_cmd.is_none() {
            return None;
        }
        let entry = &self.policies[self.active].entry;
        let (cvx, cwz) = entry.clamp_command(self.command.vx, self.command.wz);
        let given = Command { vx: cvx, wz: cwz };
        let hold_pose = self.mapping.hold_pose();
        let hold = |why: String, logs: &mut Vec<String>| {
            logs.push(why);
            (hold_pose, Command::default(), String::new(), 0.0)
        };
        let (targets, given, policy_name, inference_us) = match (&v.imu, &v.odom) {
            (Some(imu), Some(odom)) => match frame(&v.joints, imu, odom) {
                Ok(f) => {
                    self.policy_step.observe(&f);
                    let obs = self.policy_step.input(given);
                    let t0 = Instant::now();
                    let ran = self.policies[self.active].runtime.run(&obs);
                    let inference_us = t0.elapsed().as_secs_f64() * 1e6;
                    match ran.map_err(|e| e.to_string()).and_then(|a| self.policy_step.act(&a, &self.mapping).map_err(|e| e.to_string())) {
                        Ok(t) => (t, given, self.policies[self.active].entry.name.clone(), inference_us),
                        Err(e) => hold(format!("policy step failed ({e}): hold pose"), logs),
                    }
                }
                Err(e) => hold(format!("invalid state at step {step} ({e}): hold pose"), logs),
            },
            _ => hold(
                format!("stale state at step {step} (/imu or /odom missing after {} s): hold pose", self.cfg.state_timeout.as_secs_f64()),
                logs,
            ),
        };
        self.sync.answered(step);
        Some(Answer { step, stamp: v.joints.header.stamp, targets, given, policy_name, inference_us })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_policy::{Contract, Manifest, ProprioFrame};
    use loco_ros::robot_state::messages_of as messages;
    use loco_sim::{ActuatorConfig, EnvConfig, RobotModel, Scenario, SimEnv, TerrainClass, TerrainParams};

    /// Messages built the way sim_node builds them.
    fn env() -> SimEnv {
        let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
        let sc = Scenario::patch(TerrainParams::nominal(TerrainClass::Flat), 8.0, 3).unwrap();
        SimEnv::new(model, sc, EnvConfig::default(), 3).unwrap()
    }

    fn cfg() -> CoreConfig {
        CoreConfig {
            cmd_timeout: Duration::from_millis(500),
            state_timeout: Duration::from_millis(100),
            max_abs_command: 10.0,
            fixed_policy: false,
            wait_for_command: false,
        }
    }

    /// The shipped flat and flat_oil policies, loaded as the node loads them.
    fn core(cfg: CoreConfig) -> ControllerCore {
        let manifest = Manifest::load(&loco_sim::repo_root().join("policies/manifest.toml")).unwrap();
        let contract = Contract::current(&ActuatorConfig::default());
        let policies = ["flat", "flat_oil"]
            .iter()
            .map(|n| {
                let entry = manifest.get(n).unwrap().clone();
                contract.check(&entry).unwrap();
                let runtime = OnnxPolicy::load(&manifest.file_path(&entry), 1).unwrap();
                Loaded { entry, runtime }
            })
            .collect();
        let mapping = ActionMapping::for_model(&RobotModel::anymal_d().unwrap());
        ControllerCore::new(cfg, policies, 0, mapping).unwrap()
    }

    fn feed(c: &mut ControllerCore, s: &loco_sim::RobotState, step: u64, now: Instant) {
        let (js, imu, odom) = messages(s, step);
        assert!(c.on_joint_state(js, now).is_none());
        c.on_imu(imu, now);
        c.on_odom(odom, now);
    }

    /// A cache warm-up runs the policy and changes nothing: the answers after it are those
    /// of a controller that never warmed up.
    #[test]
    fn a_warm_up_changes_no_answer() {
        let (mut plain, mut warmed) = (core(cfg()), core(cfg()));
        assert!(warmed.warm_up().is_none(), "nothing observed yet");
        let mut env = env();
        let (t0, mut logs) = (Instant::now(), vec![]);
        for step in 1..20u64 {
            let t: Vec<f32> = loco_sim::patterns::trot_targets(step as f32 * 0.02).to_vec();
            env.step(&t).unwrap();
            for c in [&mut plain, &mut warmed] {
                c.on_cmd_vel(0.8, 0.2, t0);
                feed(c, env.state(), step, t0);
            }
            let a = plain.answer(t0, &mut logs).unwrap();
            // Between the last answer and this step's (before the first: nothing observed).
            assert_eq!(warmed.warm_up().is_some(), step > 1);
            let b = warmed.answer(t0, &mut logs).unwrap();
            assert_eq!((a.targets, a.given, a.policy_name), (b.targets, b.given, b.policy_name), "step {step}");
            assert_eq!(plain.prev_action(), warmed.prev_action());
        }
    }

    #[test]
    fn frame_from_messages_is_bit_identical_to_the_simulator_state() {
        let mut env = env();
        for k in 0..30 {
            let t: Vec<f32> = loco_sim::patterns::trot_targets(k as f32 * 0.02).to_vec();
            env.step(&t).unwrap();
        }
        let s = env.state().clone();
        let (js, imu, odom) = messages(&s, 30);
        assert_eq!(frame(&js, &imu, &odom).unwrap(), ProprioFrame::from_state(&s));
    }

    #[test]
    fn joint_states_are_checked_and_reordered() {
        let s = loco_sim::RobotState { joint_pos: std::array::from_fn(|j| j as f32 * 0.1), ..Default::default() };
        let (mut js, _, _) = messages(&s, 0);
        js.name.swap(2, 7);
        js.position.swap(2, 7);
        js.velocity.swap(2, 7);
        let (q, _) = joints_canonical(&js).unwrap();
        assert_eq!(q, s.joint_pos);
        js.position.pop();
        assert!(joints_canonical(&js).unwrap_err().contains("11 positions"));
        let (mut nan, _, _) = messages(&s, 0);
        nan.velocity[0] = f64::INFINITY;
        assert!(joints_canonical(&nan).is_err());
    }

    #[test]
    fn commands_are_refused_clamped_and_zeroed_by_the_watchdog() {
        let mut c = core(cfg());
        let t0 = Instant::now();
        assert!(c.on_cmd_vel(f64::NAN, 0.0, t0).unwrap().contains("non-finite"));
        assert!(c.on_cmd_vel(1e6, 0.0, t0).unwrap().contains("refused"));
        assert_eq!(c.command(), Command::default(), "refused commands change nothing");
        assert!(c.on_cmd_vel(0.5, 0.2, t0).unwrap().contains("first /cmd_vel"), "the first valid command is logged");
        assert_eq!(c.command(), Command { vx: 0.5, wz: 0.2 });
        assert!(c.on_cmd_vel(0.5, 0.2, t0).is_none(), "later ones in range are not");
        let vx_max = c.active().vx_range[1] as f64;
        assert!(c.on_cmd_vel(vx_max + 2.0, 0.0, t0).unwrap().contains("clamped"));
        assert!(c.check_watchdog(t0 + Duration::from_millis(400)).is_none());
        assert!(c.check_watchdog(t0 + Duration::from_millis(600)).unwrap().contains("zero command"));
        assert_eq!(c.command(), Command::default());
        assert!(c.check_watchdog(t0 + Duration::from_millis(900)).is_none(), "it trips once");
        assert!(c.on_cmd_vel(0.3, 0.0, t0 + Duration::from_secs(1)).unwrap().contains("back"));
    }

    #[test]
    fn the_selector_switches_policies_unless_one_is_fixed() {
        let mut c = core(cfg());
        assert!(c.on_selection("flat_oil", "flat_oil").unwrap().contains("switching"));
        assert_eq!(c.active().name, "flat_oil");
        assert!(c.on_selection("flat_oil", "flat_oil").is_none());
        assert!(c.on_selection("lava_walker", "lava").unwrap().contains("not loaded; keeping 'flat_oil'"));
        let mut fixed = core(CoreConfig { fixed_policy: true, ..cfg() });
        assert!(fixed.on_selection("flat_oil", "flat_oil").is_none());
        assert_eq!(fixed.active().name, "flat");
    }

    #[test]
    fn complete_steps_run_the_policy_and_incomplete_ones_hold_the_pose() {
        let mut c = core(cfg());
        let env = env();
        let t0 = Instant::now();
        let mut logs = vec![];
        c.on_cmd_vel(1.0, 0.0, t0);
        feed(&mut c, env.state(), 1, t0);
        let a = c.answer(t0, &mut logs).unwrap();
        assert_eq!((a.step, a.policy_name.as_str(), a.given), (1, "flat", Command { vx: 1.0, wz: 0.0 }));
        assert!(a.targets.iter().all(|t| t.is_finite()) && a.targets != c.mapping.hold_pose());
        assert!(logs.is_empty(), "{logs:?}");
        assert!(c.answer(t0, &mut logs).is_none(), "a step is answered once");
        // Step 2's /imu and /odom never come: nothing before the timeout, the hold pose after.
        let (js, _, _) = messages(env.state(), 2);
        c.on_joint_state(js, t0);
        assert!(c.answer(t0 + Duration::from_millis(50), &mut logs).is_none());
        let h = c.answer(t0 + Duration::from_millis(150), &mut logs).unwrap();
        assert_eq!((h.step, h.policy_name.as_str(), h.given, h.targets), (2, "", Command::default(), c.mapping.hold_pose()));
        assert!(logs[0].contains("stale state at step 2"), "{logs:?}");
        // An invalid orientation: the hold pose too.
        let (js, mut imu, odom) = messages(env.state(), 3);
        imu.orientation.w = f64::NAN;
        c.on_joint_state(js, t0);
        c.on_imu(imu, t0);
        c.on_odom(odom, t0);
        let h = c.answer(t0, &mut logs).unwrap();
        assert_eq!((h.step, h.policy_name.as_str()), (3, ""));
        assert!(logs.last().unwrap().contains("invalid state at step 3"), "{logs:?}");
    }

    #[test]
    fn a_reset_or_a_restarted_simulator_clears_the_policy_memory() {
        let mut c = core(cfg());
        let env = env();
        let t0 = Instant::now();
        let mut logs = vec![];
        c.on_cmd_vel(1.0, 0.0, t0);
        for step in 100..103 {
            feed(&mut c, env.state(), step, t0);
            c.answer(t0, &mut logs).unwrap();
        }
        assert_ne!(c.prev_action(), &[0.0; NUM_JOINTS]);
        assert!(c.on_reset("7").contains("reset"));
        assert_eq!(c.prev_action(), &[0.0; NUM_JOINTS]);
        // Steps going back to 0 (a restarted sim_node): reset before answering.
        feed(&mut c, env.state(), 103, t0);
        c.answer(t0, &mut logs).unwrap();
        let first_after_103 = *c.prev_action();
        feed(&mut c, env.state(), 0, t0);
        let a = c.answer(t0, &mut logs).unwrap();
        assert_eq!(a.step, 0);
        assert!(logs.iter().any(|l| l.contains("went back from step 103 to 0")), "{logs:?}");
        // With a fresh history, the same state gives the same action as the first step after the reset.
        assert_eq!(c.prev_action(), &first_after_103);
    }

    #[test]
    fn waiting_for_a_command_answers_nothing_until_one_comes() {
        let mut c = core(CoreConfig { wait_for_command: true, ..cfg() });
        let env = env();
        let t0 = Instant::now();
        let mut logs = vec![];
        feed(&mut c, env.state(), 1, t0);
        assert!(c.answer(t0, &mut logs).is_none());
        c.on_cmd_vel(0.0, 0.0, t0);
        feed(&mut c, env.state(), 2, t0);
        assert_eq!(c.answer(t0, &mut logs).unwrap().step, 2);
    }
}
