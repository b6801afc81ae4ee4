//! `terrain_estimator`: the terrain class under the robot -> /terrain/estimate.
//!
//! Two modes (parameter `mode`):
//! - `privileged` (default, the paper's deployment setting): forwards the simulator's
//!   privileged class from /terrain/ground_truth.
//! - `proprioceptive`: blind estimation from the robot's own state. The library's estimator
//!   (`[estimator]` of the policy manifest, `loco_policy::estimate::BlindEstimator`) reads
//!   the last frames of /joint_states, /imu and /odom (matched per step as the controller
//!   matches them, `loco_ros::step_sync`) and publishes the probability of every class;
//!   the selector smooths them with hysteresis. Nothing privileged is read. While the
//!   robot does not walk (`loco_policy::estimate::MIN_WALKING_SPEED`) the class is
//!   "unknown" (id 255): standing still tells nothing about the ground.
//!
//! Asking for a mode that does not exist, or `proprioceptive` with a manifest that has no
//! estimator, is an error at start.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use loco_policy::estimate::{most_probable, BlindEstimator, ClassProbs, NOT_WALKING_CLASS_ID, NOT_WALKING_TERRAIN};
use loco_policy::{Manifest, SensedFrame};
use loco_ros::robot_state::{frame, joint_torques_canonical, step_of};
use loco_ros::step_sync::StepSync;
use loco_ros::{log, qos, take_all, RosNode};
use locomotion_msgs as m;
use serde::{Deserialize, Serialize};

const NODE: &str = "terrain_estimator";

#[derive(Parser)]
#[command(name = "terrain_estimator", about = "Terrain class estimation for the policy selector")]
struct Cli {
    /// YAML parameter file.
    #[arg(long)]
    params: Option<PathBuf>,
    /// privileged (the simulator's class) or proprioceptive (the blind estimator).
    #[arg(long)]
    mode: Option<String>,
    /// Policy manifest whose `[estimator]` the proprioceptive mode runs (overrides the
    /// parameter file).
    #[arg(long)]
    manifest: Option<PathBuf>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    mode: String,
    manifest: String,
    /// Proprioceptive: how long a /joint_states waits for its /imu and /odom, s.
    state_timeout_s: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self { mode: "privileged".into(), manifest: "policies/manifest.toml".into(), state_timeout_s: 0.1 }
    }
}

/// The proprioceptive mode without ROS: messages in, estimates out.
struct Proprioceptive {
    estimator: BlindEstimator,
    sync: StepSync<m::JointState, m::Imu, m::Odometry>,
    /// Steps the estimator refused (an estimator of the torque layout fed /joint_states
    /// without effort): said at the first and then every `REFUSED_LOG_EVERY`, not 50 times a second.
    refused: u64,
}

const REFUSED_LOG_EVERY: u64 = 500;

impl Proprioceptive {
    fn new(estimator: BlindEstimator, state_timeout: Duration) -> Self {
        Self { estimator, sync: StepSync::new(state_timeout), refused: 0 }
    }

    /// The estimate of the newest ready step, with the log lines of what happened on the
    /// way. A step without its /imu or /odom, or with invalid values, gives no estimate
    /// and is not put into the window.
    fn next(&mut self, now: Instant, logs: &mut Vec<String>) -> Option<m::TerrainEstimate> {
        let v = self.sync.next(now)?;
        self.sync.answered(v.step);
        if let Some(from) = v.restarted_from {
            logs.push(format!("state stamps went back from step {from} to {} (simulator restarted?): window reset", v.step));
            self.estimator.reset();
        }
        let (Some(imu), Some(odom)) = (&v.imu, &v.odom) else {
            logs.push(format!("step {}: /imu or /odom missing: no estimate", v.step));
            return None;
        };
        // The torques are read only by an estimator whose layout has them: another one
        // ignores whatever /joint_states carries in `effort`.
        let reads_torques = self.estimator.layout().reads_torques();
        let f = match frame(&v.joints, imu, odom).and_then(|proprio| {
            let joint_torque = if reads_torques { joint_torques_canonical(&v.joints)? } else { None };
            Ok(SensedFrame { proprio, joint_torque })
        }) {
            Ok(f) => f,
            Err(e) => {
                logs.push(format!("step {}: invalid state ({e}): no estimate", v.step));
                return None;
            }
        };
        if let Err(e) = self.estimator.observe(&f) {
            if self.refused.is_multiple_of(REFUSED_LOG_EVERY) {
                logs.push(format!("step {}: {e}: no estimate ({} steps so far)", v.step, self.refused + 1));
            }
            self.refused += 1;
            return None;
        }
        match self.estimator.probabilities() {
            Ok(p) => Some(estimate(&p, self.estimator.walking(), v.joints.header.stamp)),
            Err(e) => {
                logs.push(format!("step {}: estimator failed ({e}): no estimate", v.step));
                None
            }
        }
    }
}

/// The estimate of probabilities `p`. While the robot does not walk the probabilities are
/// published as the network gave them (for monitoring) under class "unknown", confidence
/// 0: the selector keeps the selection it has.
fn estimate(p: &ClassProbs, walking: bool, stamp: m::Time) -> m::TerrainEstimate {
    let c = most_probable(p);
    let (terrain, class_id, confidence) =
        if walking { (c.name(), c.id(), p[c.id() as usize]) } else { (NOT_WALKING_TERRAIN, NOT_WALKING_CLASS_ID, 0.0) };
    m::TerrainEstimate {
        header: m::Header { stamp, frame_id: String::new() },
        terrain: terrain.into(),
        class_id,
        confidence,
        probabilities: p.to_vec(),
        source: "proprioceptive".into(),
    }
}

fn main() {
    loco_ros::exit_on_error(NODE, run());
}

fn run() -> Result<(), String> {
    let cli = Cli::parse_from(loco_ros::ros_args::init()?);
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(mode) = cli.mode {
        p.mode = mode;
    }
    if let Some(mf) = cli.manifest {
        p.manifest = mf.display().to_string();
    }
    if !(p.state_timeout_s.is_finite() && p.state_timeout_s > 0.0 && p.state_timeout_s <= 60.0) {
        return Err(format!("parameter state_timeout_s must be in (0, 60] s, got {}", p.state_timeout_s));
    }
    let mut blind = match p.mode.as_str() {
        "privileged" => None,
        "proprioceptive" => {
            let path = loco_ros::params::repo_path(&p.manifest);
            let manifest = Manifest::load(&path).map_err(|e| e.to_string())?;
            let estimator = BlindEstimator::load(&manifest, 1).map_err(|e| format!("mode proprioceptive: {e}"))?;
            log!(
                NODE,
                "estimator {} ({} frames)",
                manifest.dir.join(&manifest.estimator().unwrap().file).display(),
                estimator.window_len()
            );
            Some(Proprioceptive::new(estimator, Duration::from_secs_f64(p.state_timeout_s)))
        }
        other => return Err(format!("unknown mode '{other}'; available: privileged, proprioceptive")),
    };
    let mut node = RosNode::new(NODE)?;
    let mut waiter = loco_ros::Waiter::new()?;
    // Privileged: the simulator's class. Proprioceptive: the robot's sensors, subscribed
    // as the controller does (best effort matches reliable and best-effort publishers),
    // and /sim/reset, which starts a new episode.
    let mut truth = None;
    let mut sensors = None;
    if blind.is_none() {
        let mut t = node.subscription::<m::TerrainEstimate>("/terrain/ground_truth", qos::reliable(10))?;
        waiter.watch(&mut t)?;
        truth = Some(t);
    } else {
        let mut js = node.subscription::<m::JointState>("/joint_states", qos::best_effort(10))?;
        let mut imu = node.subscription::<m::Imu>("/imu", qos::best_effort(10))?;
        let mut odom = node.subscription::<m::Odometry>("/odom", qos::best_effort(10))?;
        let mut reset = node.subscription::<m::StringMsg>("/sim/reset", qos::reliable(10))?;
        waiter.watch(&mut js)?;
        waiter.watch(&mut imu)?;
        waiter.watch(&mut odom)?;
        waiter.watch(&mut reset)?;
        sensors = Some((js, imu, odom, reset));
    }
    let out = node.publisher::<m::TerrainEstimate>("/terrain/estimate", qos::reliable(100))?;
    log!(NODE, "mode {}, domain {}", p.mode, loco_ros::domain_id()?);
    let mut errors = 0;
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    let (mut published, mut diag_t) = (0u64, Instant::now());
    let (mut last_stamp, mut last_class, mut last_confidence) = (m::Time::default(), String::from("none yet"), 0.0f32);
    let stop = loco_ros::shutdown_flag()?;
    let mut logs = Vec::new();
    loop {
        if diagnostics.due() {
            let rate = published as f64 / diag_t.elapsed().as_secs_f64().max(1e-6);
            let waiting = if blind.is_some() { "waiting for /joint_states, /imu, /odom" } else { "waiting for /terrain/ground_truth" };
            let message = if published == 0 { waiting } else { "estimating" };
            diagnostics.publish(
                last_stamp,
                loco_ros::Level::Ok,
                message,
                &[
                    ("mode", p.mode.clone()),
                    ("estimates_per_s", format!("{rate:.1}")),
                    ("class", last_class.clone()),
                    ("confidence", format!("{last_confidence:.2}")),
                ],
            );
            (published, diag_t) = (0, Instant::now());
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        let mut estimates = Vec::new();
        let mut got = false;
        if let Some(t) = &truth {
            for e in take_all(t, &mut errors) {
                got = true;
                estimates.push(m::TerrainEstimate { source: "privileged".into(), ..e });
            }
        }
        if let (Some(b), Some((js, imu, odom, reset))) = (&mut blind, &sensors) {
            let now = Instant::now();
            for r in take_all(reset, &mut errors) {
                got = true;
                b.estimator.reset();
                log!(NODE, "/sim/reset ('{}'): window reset", r.data.trim());
            }
            for x in take_all(js, &mut errors) {
                got = true;
                b.sync.joints(step_of(&x.header.stamp), x, now);
            }
            for x in take_all(imu, &mut errors) {
                got = true;
                b.sync.imu(step_of(&x.header.stamp), x, now);
            }
            for x in take_all(odom, &mut errors) {
                got = true;
                b.sync.odom(step_of(&x.header.stamp), x, now);
            }
            estimates.extend(b.next(Instant::now(), &mut logs));
            for l in logs.drain(..) {
                log!(NODE, "{l}");
            }
        }
        for e in estimates {
            (last_stamp, last_class, last_confidence) = (e.header.stamp, e.terrain.clone(), e.confidence);
            published += 1;
            let _ = out.publish(e);
        }
        if errors > 0 {
            log!(NODE, "{errors} messages could not be decoded and were dropped");
            errors = 0;
        }
        if !got {
            // Until the next message; at the latest in 5 ms (a step whose /imu or /odom is
            // late), or 100 ms in privileged mode (diagnostics, the stop flag).
            waiter.wait(Duration::from_millis(if blind.is_some() { 5 } else { 100 }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_policy::SensedFrame;
    use loco_policy::{drive::CourseRun, Command};
    use loco_ros::robot_state::messages_of;
    use loco_sim::{RobotModel, Track};

    fn shipped() -> Manifest {
        Manifest::load(&loco_sim::repo_root().join("policies/manifest.toml")).unwrap()
    }

    /// From messages, the node's estimates are those of the estimator on the simulator's
    /// own states (the in-process track's), bit for bit; while the robot stands they are
    /// "unknown" (the probabilities still published), once it walks they name the most
    /// probable class; a step without its /imu gives none; stamps going back reset the
    /// window.
    #[test]
    fn estimates_from_messages_are_the_in_process_ones_and_gaps_and_restarts_are_handled() {
        let manifest = shipped();
        let mut node = Proprioceptive::new(BlindEstimator::load(&manifest, 1).unwrap(), Duration::from_millis(100));
        let mut reference = BlindEstimator::load(&manifest, 1).unwrap();
        let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
        let track = Track::multi_terrain().unwrap();
        let mut run = CourseRun::new(model, &track, &manifest, (0.0, 0.0), 3).unwrap();
        let flat = manifest.index_of("flat").unwrap();
        let t0 = Instant::now();
        let mut logs = Vec::new();
        let (mut walked, mut stood) = (0, 0);
        // One second standing (zero command), then 2 s at 1 m/s.
        for k in 0..150u64 {
            let vx = if k < 50 { 0.0 } else { 1.0 };
            let s = run.step(Some(flat), Command { vx, wz: 0.0 }).unwrap().clone();
            let (js, imu, odom) = messages_of(&s, 100 + k);
            let now = t0 + Duration::from_millis(20 * k);
            node.sync.joints(100 + k, js, now);
            node.sync.imu(100 + k, imu, now);
            node.sync.odom(100 + k, odom, now);
            let e = node.next(now, &mut logs).expect("an estimate per complete step");
            reference.observe(&SensedFrame::from_state(&s)).unwrap();
            let want = reference.probabilities().unwrap();
            assert_eq!(e.probabilities, want.to_vec(), "step {k}");
            assert_eq!(e.source, "proprioceptive");
            if reference.walking() {
                let c = most_probable(&want);
                assert_eq!((e.terrain.as_str(), e.class_id, e.confidence), (c.name(), c.id(), want[c.id() as usize]), "step {k}");
                walked += 1;
            } else {
                assert_eq!((e.terrain.as_str(), e.class_id, e.confidence), ("unknown", NOT_WALKING_CLASS_ID, 0.0), "step {k}");
                assert!(k < 100, "step {k}: still not walking 1 s after the command");
                stood += 1;
            }
        }
        assert!(stood >= 50 && walked >= 50, "the run stands, then walks: {stood} standing, {walked} walking estimates");
        assert!(logs.is_empty(), "{logs:?}");
        // A step whose /imu never comes: after the timeout, no estimate, said once.
        let s = run.env.state().clone();
        let (js, _, odom) = messages_of(&s, 260);
        let late = t0 + Duration::from_secs(4);
        node.sync.joints(260, js, late);
        node.sync.odom(260, odom, late);
        assert!(node.next(late, &mut logs).is_none());
        assert!(node.next(late + Duration::from_millis(150), &mut logs).is_none());
        assert!(logs.len() == 1 && logs[0].contains("/imu or /odom missing"), "{logs:?}");
        // The simulator restarted (steps back to 0): the window starts over.
        let (js, imu, odom) = messages_of(&s, 0);
        let now = late + Duration::from_secs(1);
        node.sync.joints(0, js, now);
        node.sync.imu(0, imu, now);
        node.sync.odom(0, odom, now);
        assert!(node.next(now, &mut logs).is_some());
        assert!(logs.last().unwrap().contains("window reset"), "{logs:?}");
    }
}
