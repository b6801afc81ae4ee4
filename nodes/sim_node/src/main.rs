//! `sim_node`: the simulated ANYmal-D on a track, as a ROS 2 node.
//!
//! Publishes /clock, /joint_states, /imu, /odom, /tf and /terrain/ground_truth after
//! every policy step (50 Hz of sim time), and latched (transient local, once):
//! /robot_description, /tf_static (the feet, fixed in their shanks) and
//! /terrain/markers (the ground as visualization_msgs/MarkerArray). Frames follow
//! REP 105: `odom` -> `base_link` (the URDF's root link) -> the URDF's links. Every stamp
//! is sim time, the /clock time base: a viewer or node joining the graph sets
//! `use_sim_time: true` (docs/ros.md). Applies
//! /joint_targets through the simulator's PD actuators; /sim/reset (std_msgs/String,
//! optional seed) restarts the episode.
//!
//! Modes: `realtime` (paced by the wall clock; the latest valid targets are held)
//! and `lockstep` (step k+1 happens only when the targets answering step k have
//! arrived: deterministic, as fast as the controller answers).
//! Invalid targets (wrong length or names, non-finite, outside the joint limits,
//! other gains) are rejected with a log line; the robot keeps its last valid
//! targets (the default standing pose at start).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use loco_ros::{log, qos, take_all, RosNode};
use loco_sim::spec::{JOINT_NAMES, NUM_JOINTS, ODOM_FRAME, POLICY_DT};
use loco_sim::{EnvConfig, RobotModel, RobotState, Scenario, SimEnv, TerrainClass, Track};
use locomotion_msgs as m;
use serde::{Deserialize, Serialize};

const NODE: &str = "sim_node";

#[derive(Parser)]
#[command(name = "sim_node", about = "Simulated ANYmal-D on a track (rapier), as a ROS 2 node")]
struct Cli {
    /// YAML parameter file (ROS 2 `sim_node: ros__parameters:` layout or flat).
    #[arg(long)]
    params: Option<PathBuf>,
    /// realtime or lockstep (overrides the parameter file).
    #[arg(long)]
    mode: Option<String>,
    /// Track TOML (overrides the parameter file).
    #[arg(long)]
    track: Option<PathBuf>,
    #[arg(long)]
    seed: Option<u64>,
    /// Instead of the track: one 40 m patch of this class at its nominal
    /// parameters (the ground `loco-train play` uses, for parity runs).
    #[arg(long)]
    terrain: Option<String>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    /// Track file, relative to the repository root unless absolute.
    track: String,
    mode: String,
    seed: u64,
    /// Publish base -> leg link transforms on /tf (odom -> base always).
    publish_link_tf: bool,
    /// Lockstep: log a line when waiting longer than this for targets, s.
    lockstep_warn_after_s: f64,
    /// Lockstep: re-publish the current state this often while waiting (a
    /// controller that joined late has missed it), s.
    lockstep_republish_s: f64,
    /// Realtime: no valid targets for this long (sim time: steps x 0.02 s) -> the safe
    /// crouch, s (5 policy periods: a controller that died or stalled, not one late answer).
    targets_timeout_s: f64,
    /// See --terrain (empty: the track).
    terrain: String,
    /// /terrain/ground_truth names the class this far ahead of the base along its heading,
    /// m (0: under the base, the paper's rule). A selector fed the ground ahead switches
    /// before the front feet reach new ground (docs/evaluation.md, "Selecting by the ground
    /// ahead").
    ground_truth_lookahead_m: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            track: "assets/tracks/multi_terrain.toml".into(),
            mode: "realtime".into(),
            seed: 0,
            publish_link_tf: true,
            lockstep_warn_after_s: 5.0,
            lockstep_republish_s: 0.5,
            targets_timeout_s: 0.1,
            terrain: String::new(),
            ground_truth_lookahead_m: 0.0,
        }
    }
}

#[derive(Clone, Copy, PartialEq)]
enum Mode {
    Realtime,
    Lockstep,
}

fn main() {
    loco_ros::exit_on_error(NODE, run());
}

fn stamp(step: u64) -> m::Time {
    m::Time::from_secs(step as f64 * POLICY_DT as f64)
}

fn header(step: u64, frame: &str) -> m::Header {
    m::Header { stamp: stamp(step), frame_id: frame.into() }
}

fn transform(parent: &str, child: &str, t: [f32; 3], q: [f32; 4], step: u64) -> m::TransformStamped {
    m::TransformStamped {
        header: header(step, parent),
        child_frame_id: child.into(),
        transform: m::Transform {
            translation: m::Vector3 { x: t[0] as f64, y: t[1] as f64, z: t[2] as f64 },
            rotation: m::Quaternion { x: q[0] as f64, y: q[1] as f64, z: q[2] as f64, w: q[3] as f64 },
        },
    }
}

/// The ground as RViz / Foxglove markers in `odom`: one CUBE per flat piece, pit floor,
/// stone and box, one TRIANGLE_LIST per wave region; namespace and colour by class.
fn terrain_markers(terrain: &loco_sim::Terrain) -> m::MarkerArray {
    use loco_sim::terrain_visual::{class_colour, terrain_visual};
    let visual = terrain_visual(terrain);
    let colour = |c: [f32; 4]| m::ColorRGBA { r: c[0], g: c[1], b: c[2], a: c[3] };
    let identity = m::Quaternion { w: 1.0, ..Default::default() };
    let mut markers = Vec::with_capacity(visual.boxes.len() + visual.meshes.len());
    for b in &visual.boxes {
        markers.push(m::Marker {
            header: header(0, ODOM_FRAME),
            ns: if b.floor { format!("{}/floor", b.class.name()) } else { b.class.name().into() },
            id: markers.len() as i32,
            type_: m::Marker::CUBE,
            action: m::Marker::ADD,
            pose: m::Pose {
                position: m::Point { x: b.center[0] as f64, y: b.center[1] as f64, z: b.center[2] as f64 },
                orientation: identity,
            },
            scale: m::Vector3 { x: b.size[0] as f64, y: b.size[1] as f64, z: b.size[2] as f64 },
            color: colour(class_colour(b.class, b.floor)),
            ..Default::default()
        });
    }
    for mesh in &visual.meshes {
        markers.push(m::Marker {
            header: header(0, ODOM_FRAME),
            ns: mesh.class.name().into(),
            id: markers.len() as i32,
            type_: m::Marker::TRIANGLE_LIST,
            action: m::Marker::ADD,
            pose: m::Pose { orientation: identity, ..Default::default() },
            scale: m::Vector3 { x: 1.0, y: 1.0, z: 1.0 },
            color: colour(class_colour(mesh.class, false)),
            points: mesh.triangles.iter().flatten().map(|p| m::Point { x: p[0] as f64, y: p[1] as f64, z: p[2] as f64 }).collect(),
            ..Default::default()
        });
    }
    m::MarkerArray { markers }
}

/// Validate a JointTargets message against the sim: names (any order, all 12),
/// lengths, finiteness, gains, limits. Returns targets in canonical order.
fn validate(msg: &m::JointTargets, env: &SimEnv) -> Result<[f32; NUM_JOINTS], String> {
    if msg.position.len() != NUM_JOINTS {
        return Err(format!("{} positions, expected {NUM_JOINTS}", msg.position.len()));
    }
    let order = loco_sim::spec::canonical_order(&msg.name)?;
    let a = &env.config.actuator;
    for (what, gains, want) in [("kp", &msg.kp, a.kp), ("kd", &msg.kd, a.kd)] {
        if !gains.is_empty() && (gains.len() != NUM_JOINTS || gains.iter().any(|g| (*g as f32 - want).abs() > 1e-4)) {
            return Err(format!("{what} {gains:?} differs from the simulator's actuators ({what} {want} on every joint)"));
        }
    }
    let t: Vec<f32> = order.iter().map(|&i| msg.position[i] as f32).collect();
    env.validate_targets(&t).map_err(|e| e.to_string())
}

struct Pubs {
    clock: loco_ros::Publisher<m::Clock>,
    joints: loco_ros::Publisher<m::JointState>,
    imu: loco_ros::Publisher<m::Imu>,
    odom: loco_ros::Publisher<m::Odometry>,
    tf: loco_ros::Publisher<m::TFMessage>,
    truth: loco_ros::Publisher<m::TerrainEstimate>,
}

fn publish_state(p: &Pubs, env: &SimEnv, step: u64, prev_vel_world: [f32; 3], link_tf: bool, lookahead_m: f32) {
    let s: &RobotState = env.state();
    let base = env.model().base_frame();
    let v3 = |a: [f32; 3]| m::Vector3 { x: a[0] as f64, y: a[1] as f64, z: a[2] as f64 };
    let quat = m::Quaternion { x: s.base_quat[0] as f64, y: s.base_quat[1] as f64, z: s.base_quat[2] as f64, w: s.base_quat[3] as f64 };
    // Specific force in the base frame, as an accelerometer measures it: R^T (a - g).
    let a_world: [f32; 3] = std::array::from_fn(|i| (s.base_lin_vel_world[i] - prev_vel_world[i]) / POLICY_DT);
    let f_world = [a_world[0], a_world[1], a_world[2] + loco_sim::spec::GRAVITY];
    let acc_body = loco_sim::to_base_frame(s.base_quat, f_world);
    let _ = p.clock.publish(m::Clock { clock: stamp(step) });
    let _ = p.imu.publish(m::Imu {
        header: header(step, base),
        orientation: quat,
        angular_velocity: v3(s.base_ang_vel),
        linear_acceleration: v3(acc_body),
        ..Default::default()
    });
    let _ = p.odom.publish(m::Odometry {
        header: header(step, ODOM_FRAME),
        child_frame_id: base.into(),
        pose: m::PoseWithCovariance {
            pose: m::Pose {
                position: m::Point { x: s.base_pos[0] as f64, y: s.base_pos[1] as f64, z: s.base_pos[2] as f64 },
                orientation: quat,
            },
            ..Default::default()
        },
        twist: m::TwistWithCovariance { twist: m::Twist { linear: v3(s.base_lin_vel), angular: v3(s.base_ang_vel) }, ..Default::default() },
    });
    let mut tfs = vec![transform(ODOM_FRAME, base, s.base_pos, s.base_quat, step)];
    if link_tf {
        for (parent, child, t, q) in env.link_transforms() {
            tfs.push(transform(&parent, &child, t, q, step));
        }
    }
    let _ = p.tf.publish(m::TFMessage { transforms: tfs });
    let class = env.class_ahead(lookahead_m);
    let _ = p.truth.publish(m::TerrainEstimate {
        header: header(step, ODOM_FRAME),
        terrain: class.name().into(),
        class_id: class.id(),
        confidence: 1.0,
        probabilities: TerrainClass::ALL.iter().map(|c| if *c == class { 1.0 } else { 0.0 }).collect(),
        source: "ground_truth".into(),
    });
    // Joint states last: the controller answers a step once its joint state is in.
    let _ = p.joints.publish(m::JointState {
        // Joint space: no spatial frame.
        header: header(step, ""),
        name: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        position: s.joint_pos.iter().map(|&v| v as f64).collect(),
        velocity: s.joint_vel.iter().map(|&v| v as f64).collect(),
        effort: s.joint_torque.iter().map(|&v| v as f64).collect(),
    });
}

fn run() -> Result<(), String> {
    let cli = Cli::parse_from(loco_ros::ros_args::init()?);
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(mode) = cli.mode {
        p.mode = mode;
    }
    if let Some(t) = cli.track {
        p.track = t.display().to_string();
    }
    if let Some(s) = cli.seed {
        p.seed = s;
    }
    if let Some(t) = cli.terrain {
        p.terrain = t;
    }
    if !(p.ground_truth_lookahead_m.is_finite() && (0.0..=5.0).contains(&p.ground_truth_lookahead_m)) {
        return Err(format!("parameter ground_truth_lookahead_m must be in [0, 5] m, got {}", p.ground_truth_lookahead_m));
    }
    for (name, v) in [
        ("targets_timeout_s", p.targets_timeout_s),
        ("lockstep_warn_after_s", p.lockstep_warn_after_s),
        ("lockstep_republish_s", p.lockstep_republish_s),
    ] {
        // A NaN or huge timeout would disable its watchdog without a word.
        if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
            return Err(format!("parameter {name} must be a duration in (0, 3600] s, got {v}"));
        }
    }
    let mode = match p.mode.as_str() {
        "realtime" => Mode::Realtime,
        "lockstep" => Mode::Lockstep,
        other => return Err(format!("mode '{other}': expected realtime or lockstep")),
    };
    let track_path = {
        let t = PathBuf::from(&p.track);
        if t.is_absolute() {
            t
        } else {
            loco_sim::repo_root().join(t)
        }
    };
    let model = std::sync::Arc::new(RobotModel::anymal_d().map_err(|e| e.to_string())?);
    let (scenario, ground) = if p.terrain.is_empty() {
        let track = Track::from_file(&track_path).map_err(|e| e.to_string())?;
        (Scenario::track(&track), format!("track {} ({:.0} m)", track_path.display(), track.length()))
    } else {
        let class = TerrainClass::from_name(&p.terrain).ok_or_else(|| format!("unknown terrain '{}'", p.terrain))?;
        let params = loco_sim::TerrainParams::nominal(class);
        (Scenario::patch(params, 40.0, p.seed).map_err(|e| e.to_string())?, format!("40 m patch of {}", class.name()))
    };
    let mut env = SimEnv::new(model.clone(), scenario, EnvConfig::default(), p.seed).map_err(|e| e.to_string())?;

    let mut node = RosNode::new(NODE)?;
    let pubs = Pubs {
        clock: node.publisher("/clock", qos::best_effort(1))?,
        joints: node.publisher("/joint_states", qos::reliable(100))?,
        imu: node.publisher("/imu", qos::reliable(100))?,
        odom: node.publisher("/odom", qos::reliable(100))?,
        tf: node.publisher("/tf", qos::reliable(100))?,
        truth: node.publisher("/terrain/ground_truth", qos::reliable(100))?,
    };
    let description: loco_ros::Publisher<m::StringMsg> = node.publisher("/robot_description", qos::latched())?;
    description.publish(m::StringMsg { data: model.urdf_text.clone() }).map_err(|e| format!("{e:?}"))?;
    let tf_static: loco_ros::Publisher<m::TFMessage> = node.publisher("/tf_static", qos::latched())?;
    let fixed = model.fixed_link_transforms().into_iter().map(|(parent, child, t, q)| transform(&parent, &child, t, q, 0)).collect();
    tf_static.publish(m::TFMessage { transforms: fixed }).map_err(|e| format!("{e:?}"))?;
    let markers_pub: loco_ros::Publisher<m::MarkerArray> = node.publisher("/terrain/markers", qos::latched())?;
    markers_pub.publish(terrain_markers(env.terrain())).map_err(|e| format!("{e:?}"))?;
    let mut targets_sub = node.subscription::<m::JointTargets>("/joint_targets", qos::reliable(10))?;
    let mut reset_sub = node.subscription::<m::StringMsg>("/sim/reset", qos::reliable(10))?;
    let mut waiter = loco_ros::Waiter::new()?;
    waiter.watch(&mut targets_sub)?;
    waiter.watch(&mut reset_sub)?;
    log!(NODE, "{ground}, mode {}, domain {}; waiting for /joint_targets (holding the standing pose)", p.mode, loco_ros::domain_id()?);

    let mut step: u64 = 0;
    let mut targets = *env.targets();
    let mut prev_vel = env.state().base_lin_vel_world;
    let mut errors = 0u64;
    let mut rejected = 0u64;
    publish_state(&pubs, &env, step, prev_vel, p.publish_link_tf, p.ground_truth_lookahead_m as f32);
    let period = Duration::from_secs_f64(POLICY_DT as f64);
    let mut next_tick = Instant::now() + period;
    let mut waiting_since = Instant::now();
    let mut last_warn = Instant::now();
    let mut last_republish = Instant::now();
    // The step at which the last valid targets arrived. The targets watchdog counts sim
    // steps, not wall time: a simulator descheduled on a loaded machine would otherwise
    // wake up to a "silent" controller that was only waiting for it.
    let mut last_valid_targets: Option<u64> = None;
    let timeout_steps = (p.targets_timeout_s / POLICY_DT as f64).round().max(1.0) as u64;
    let mut holding = true;
    let mut stats_t = Instant::now();
    let mut stats_steps = 0u64;
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    let (mut diag_t, mut diag_step) = (Instant::now(), step);
    let mut watchdog_fired = false;
    let stop = loco_ros::shutdown_flag()?;
    loop {
        if diagnostics.due() {
            let wall = diag_t.elapsed().as_secs_f64().max(1e-6);
            let rate = (step - diag_step) as f64 / wall;
            let (level, message) = if watchdog_fired && holding {
                (loco_ros::Level::Warn, format!("no valid /joint_targets for {} s: holding the safe crouch", p.targets_timeout_s))
            } else if holding {
                (loco_ros::Level::Ok, "waiting for /joint_targets (standing pose)".to_string())
            } else {
                (loco_ros::Level::Ok, "stepping on the controller's targets".to_string())
            };
            diagnostics.publish(
                m::Time::from_secs(env.state().time as f64),
                level,
                &message,
                &[
                    ("mode", p.mode.clone()),
                    ("step", step.to_string()),
                    ("steps_per_s", format!("{rate:.1}")),
                    ("real_time_factor", format!("{:.2}", rate * POLICY_DT as f64)),
                    (
                        "targets",
                        match (holding, watchdog_fired) {
                            (false, _) => "controller",
                            (true, true) => "safe crouch",
                            (true, false) => "standing pose",
                        }
                        .into(),
                    ),
                    ("rejected_targets", rejected.to_string()),
                ],
            );
            (diag_t, diag_step) = (Instant::now(), step);
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            log!(NODE, "stopping at step {step}");
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        if stats_t.elapsed().as_secs_f64() >= 2.0 {
            let wall = stats_t.elapsed().as_secs_f64();
            log!(
                NODE,
                "stats: {} steps in {:.1} s: {:.0} steps/s, real-time factor {:.2}",
                stats_steps,
                wall,
                stats_steps as f64 / wall,
                stats_steps as f64 * POLICY_DT as f64 / wall
            );
            stats_t = Instant::now();
            stats_steps = 0;
        }
        for r in take_all(&reset_sub, &mut errors) {
            let seed = r.data.trim().parse().unwrap_or(p.seed);
            env.reset(seed).map_err(|e| e.to_string())?;
            // A reset may rebuild the ground (a patch's layout follows the seed).
            let _ = markers_pub.publish(terrain_markers(env.terrain()));
            targets = *env.targets();
            log!(NODE, "reset at step {step} with seed {seed}");
        }
        let mut answered = false;
        for msg in take_all(&targets_sub, &mut errors) {
            match validate(&msg, &env) {
                Ok(t) => {
                    targets = t;
                    last_valid_targets = Some(step);
                    if holding {
                        log!(NODE, "receiving /joint_targets");
                        holding = false;
                        watchdog_fired = false;
                    }
                    if msg.step == step {
                        answered = true;
                    }
                }
                Err(e) => {
                    rejected += 1;
                    log!(NODE, "rejected /joint_targets for step {} ({e}); holding the last valid targets [{rejected} so far]", msg.step);
                }
            }
        }
        if mode == Mode::Realtime && !holding && last_valid_targets.is_some_and(|s| step.saturating_sub(s) > timeout_steps) {
            log!(NODE, "no valid /joint_targets for {} s: safe crouch", p.targets_timeout_s);
            // Not the standing pose: a walking robot whose targets snap to it falls far more
            // often (spec::SAFE_CROUCH_JOINT_POS; examples/controller_loss.rs).
            targets = loco_sim::spec::SAFE_CROUCH_JOINT_POS;
            holding = true;
            watchdog_fired = true;
        }
        let go = match mode {
            Mode::Realtime => Instant::now() >= next_tick,
            Mode::Lockstep => answered,
        };
        if go {
            prev_vel = env.state().base_lin_vel_world;
            env.step(&targets).map_err(|e| e.to_string())?;
            step += 1;
            stats_steps += 1;
            publish_state(&pubs, &env, step, prev_vel, p.publish_link_tf, p.ground_truth_lookahead_m as f32);
            next_tick += period;
            if Instant::now() > next_tick + period * 10 {
                next_tick = Instant::now() + period; // fell far behind: do not burst
            }
            waiting_since = Instant::now();
            last_republish = Instant::now();
        } else {
            if mode == Mode::Lockstep && last_republish.elapsed().as_secs_f64() > p.lockstep_republish_s {
                publish_state(&pubs, &env, step, prev_vel, p.publish_link_tf, p.ground_truth_lookahead_m as f32);
                last_republish = Instant::now();
            }
            if mode == Mode::Lockstep
                && waiting_since.elapsed().as_secs_f64() > p.lockstep_warn_after_s
                && last_warn.elapsed().as_secs_f64() > p.lockstep_warn_after_s
            {
                log!(NODE, "lockstep: waiting {:.0} s for /joint_targets answering step {step}", waiting_since.elapsed().as_secs_f64());
                last_warn = Instant::now();
            }
            match mode {
                // Targets are taken at the tick: sleep until it.
                Mode::Realtime => std::thread::sleep(next_tick.saturating_duration_since(Instant::now())),
                // Until the answer arrives; at the latest in 5 ms for the re-publish timer.
                Mode::Lockstep => waiter.wait(Duration::from_millis(5)),
            }
        }
        if errors > 0 {
            log!(NODE, "{errors} messages could not be decoded and were dropped");
            errors = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loco_sim::spec::DEFAULT_JOINT_POS;

    fn env() -> SimEnv {
        let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
        let sc = Scenario::patch(loco_sim::TerrainParams::nominal(TerrainClass::Flat), 4.0, 0).unwrap();
        SimEnv::new(model, sc, EnvConfig::default(), 0).unwrap()
    }

    fn msg() -> m::JointTargets {
        m::JointTargets {
            name: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
            position: DEFAULT_JOINT_POS.iter().map(|&v| v as f64).collect(),
            kp: vec![80.0; 12],
            kd: vec![2.0; 12],
            ..Default::default()
        }
    }

    #[test]
    fn targets_are_validated_and_reordered_by_name() {
        let e = env();
        assert_eq!(validate(&msg(), &e).unwrap(), DEFAULT_JOINT_POS);
        // Names in another order: positions follow their names.
        let mut r = msg();
        r.name.swap(0, 1);
        r.position.swap(0, 1);
        assert_eq!(validate(&r, &e).unwrap(), DEFAULT_JOINT_POS);
        let mut short = msg();
        short.position.pop();
        assert!(validate(&short, &e).unwrap_err().contains("11 positions, expected 12"));
        let mut nan = msg();
        nan.position[4] = f64::NAN;
        assert!(validate(&nan, &e).unwrap_err().contains("finite"));
        let mut far = msg();
        far.position[0] = 3.0;
        assert!(validate(&far, &e).unwrap_err().contains("joint limits"));
        let mut gains = msg();
        gains.kp = vec![40.0; 12];
        assert!(validate(&gains, &e).unwrap_err().contains("kp"));
        let mut unknown = msg();
        unknown.name[3] = "XX_HAA".into();
        assert!(validate(&unknown, &e).unwrap_err().contains("RF_HAA missing"));
    }

    #[test]
    fn body_frame_rotation_matches_projected_gravity() {
        // R^T (0, 0, -1) through the accelerometer helper equals the state's gravity.
        let q = [0.1f32, -0.2, 0.3, 0.927];
        let n = (q.iter().map(|v| v * v).sum::<f32>()).sqrt();
        let q = q.map(|v| v / n);
        let a = loco_sim::to_base_frame(q, [0.0, 0.0, -1.0]);
        let b = loco_sim::projected_gravity(q);
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }
}
