//! `terrain_estimator`: /terrain/ground_truth (+ proprioception later) -> /terrain/estimate.
//!
//! Estimators implement [`Estimator`]; the node only moves messages. `privileged`
//! forwards the simulator's privileged class (the paper's deployment setting). A
//! proprioceptive estimator (a classifier on /joint_states and /imu history) plugs
//! in as another implementation; asking for a mode that does not exist is an error.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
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
    /// privileged (the only mode implemented so far).
    #[arg(long)]
    mode: Option<String>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    mode: String,
}

impl Default for Params {
    fn default() -> Self {
        Self { mode: "privileged".into() }
    }
}

/// One way of estimating the terrain class.
trait Estimator {
    /// Called for each ground-truth message; returns an estimate to publish.
    fn on_ground_truth(&mut self, truth: &m::TerrainEstimate) -> Option<m::TerrainEstimate>;
}

/// The paper's setting: the privileged class is the estimate.
struct Privileged;

impl Estimator for Privileged {
    fn on_ground_truth(&mut self, truth: &m::TerrainEstimate) -> Option<m::TerrainEstimate> {
        Some(m::TerrainEstimate { source: "privileged".into(), ..truth.clone() })
    }
}

fn estimator(mode: &str) -> Result<Box<dyn Estimator>, String> {
    match mode {
        "privileged" => Ok(Box::new(Privileged)),
        "proprioceptive" => Err("mode 'proprioceptive' is not implemented yet; use 'privileged'".into()),
        other => Err(format!("unknown mode '{other}'; available: privileged")),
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
    let mut est = estimator(&p.mode)?;
    let mut node = RosNode::new(NODE)?;
    let mut truth = node.subscription::<m::TerrainEstimate>("/terrain/ground_truth", qos::reliable(10))?;
    let mut waiter = loco_ros::Waiter::new()?;
    waiter.watch(&mut truth)?;
    let out = node.publisher::<m::TerrainEstimate>("/terrain/estimate", qos::reliable(100))?;
    log!(NODE, "mode {}, domain {}", p.mode, loco_ros::domain_id()?);
    let mut errors = 0;
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    let (mut published, mut diag_t) = (0u64, Instant::now());
    let (mut last_stamp, mut last_class) = (m::Time::default(), String::from("none yet"));
    let stop = loco_ros::shutdown_flag()?;
    loop {
        if diagnostics.due() {
            let rate = published as f64 / diag_t.elapsed().as_secs_f64().max(1e-6);
            let (level, message) = match published {
                0 => (loco_ros::Level::Ok, "waiting for /terrain/ground_truth"),
                _ => (loco_ros::Level::Ok, "estimating"),
            };
            diagnostics.publish(
                last_stamp,
                level,
                message,
                &[("mode", p.mode.clone()), ("estimates_per_s", format!("{rate:.1}")), ("class", last_class.clone())],
            );
            (published, diag_t) = (0, Instant::now());
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        let msgs = take_all(&truth, &mut errors);
        for t in &msgs {
            if let Some(e) = est.on_ground_truth(t) {
                (last_stamp, last_class) = (e.header.stamp, e.terrain.clone());
                published += 1;
                let _ = out.publish(e);
            }
        }
        if msgs.is_empty() {
            // Until the next ground truth, or the next diagnostics (and the stop flag).
            waiter.wait(Duration::from_millis(100));
        }
    }
}
