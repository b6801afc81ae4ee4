//! `selector`: /terrain/estimate -> /selector/active_policy.
//!
//! The logic (class -> specialist, default-policy fallback, dwell time against
//! chatter) is `loco_policy::selector`; this node publishes a selection when it
//! changes and re-publishes it at 1 Hz, stamped with the estimate's (sim) time.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use loco_policy::selector::Selector;
use loco_policy::Manifest;
use loco_ros::{log, qos, take_all, RosNode};
use loco_sim::TerrainClass;
use locomotion_msgs as m;
use serde::{Deserialize, Serialize};

const NODE: &str = "selector";

#[derive(Parser)]
#[command(name = "selector", about = "Terrain class -> policy selection")]
struct Cli {
    #[arg(long)]
    params: Option<PathBuf>,
    /// Policy manifest (overrides the parameter file).
    #[arg(long)]
    manifest: Option<PathBuf>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    manifest: String,
    /// A new class must persist this long (sim time) before the policy switches, s.
    dwell_s: f64,
    republish_period_s: f64,
}

impl Default for Params {
    fn default() -> Self {
        Self { manifest: "policies/manifest.toml".into(), dwell_s: 0.2, republish_period_s: 1.0 }
    }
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
    let path = {
        let m = PathBuf::from(&p.manifest);
        if m.is_absolute() {
            m
        } else {
            loco_sim::repo_root().join(m)
        }
    };
    let manifest = Manifest::load(&path).map_err(|e| e.to_string())?;
    let names: Vec<String> = manifest.policies.iter().map(|p| format!("{} ({})", p.name, p.terrain)).collect();
    let mut selector = Selector::new(manifest, p.dwell_s)?;
    let mut node = RosNode::new(NODE)?;
    let est = node.subscription::<m::TerrainEstimate>("/terrain/estimate", qos::reliable(10))?;
    let out =
        node.publisher::<m::PolicySelection>("/selector/active_policy", qos::reliable(10).durability(qos::Durability::TransientLocal))?;
    log!(NODE, "policies: {}; dwell {} s", names.join(", "), p.dwell_s);
    let mut errors = 0;
    let mut last_pub = Instant::now();
    let mut last_stamp = m::Time::default();
    let publish = |sel: &loco_policy::selector::Selection, stamp: m::Time| {
        let _ = out.publish(m::PolicySelection {
            header: m::Header { stamp, frame_id: String::new() },
            policy_name: sel.policy_name.clone(),
            policy_index: sel.policy_index as u32,
            terrain: sel.terrain.name().into(),
            fallback: sel.fallback,
            switch_count: sel.switch_count,
        });
    };
    let stop = loco_ros::shutdown_flag()?;
    loop {
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        let msgs = take_all(&est, &mut errors);
        for e in &msgs {
            let Some(class) = TerrainClass::from_id(e.class_id) else {
                log!(NODE, "ignored estimate with unknown class id {}", e.class_id);
                continue;
            };
            last_stamp = e.header.stamp;
            if let Some(sel) = selector.update(class, e.header.stamp.as_secs()).cloned() {
                log!(
                    NODE,
                    "terrain {} -> policy {}{} (switch {})",
                    class.name(),
                    sel.policy_name,
                    if sel.fallback { " (no specialist: default policy)" } else { "" },
                    sel.switch_count
                );
                publish(&sel, e.header.stamp);
                last_pub = Instant::now();
            }
        }
        if last_pub.elapsed().as_secs_f64() >= p.republish_period_s {
            if let Some(sel) = selector.current() {
                publish(sel, last_stamp);
            }
            last_pub = Instant::now();
        }
        if msgs.is_empty() {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
}
