//! `loco_pub`: publish a message of the stack's types from JSON, like
//! `ros2 topic pub`, including the custom locomotion_msgs types that stock tools
//! only know once the package is built in a ROS 2 workspace.
//!
//! `loco_pub /joint_targets JointTargets '{"position": [0.0, ...], "step": 3}' --count 5`
//! Missing fields take their defaults.

use std::time::{Duration, Instant};

use clap::Parser;
use loco_ros::{qos, RosNode};
use locomotion_msgs as m;
use serde::de::DeserializeOwned;
use serde::Serialize;

#[derive(Parser)]
#[command(name = "loco_pub", about = "Publish a stack message from JSON (ros2 topic pub for locomotion_msgs)")]
struct Cli {
    topic: String,
    /// JointTargets, TerrainEstimate, PolicySelection, JointState, Twist, String.
    msg_type: String,
    /// The message as JSON (missing fields default).
    json: String,
    #[arg(long, default_value_t = 1)]
    count: u32,
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Best-effort instead of reliable.
    #[arg(long)]
    best_effort: bool,
    /// Wait up to this long for a subscriber before publishing, s.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

fn publish<M: m::RosMessage + Serialize + DeserializeOwned + Default + Clone + std::fmt::Debug>(
    node: &mut RosNode,
    c: &Cli,
) -> Result<(), String> {
    let mut v: serde_json::Value = serde_json::from_str(&c.json).map_err(|e| format!("bad JSON: {e}"))?;
    let mut base = serde_json::to_value(M::default()).unwrap();
    if let (Some(b), Some(o)) = (base.as_object_mut(), v.as_object_mut()) {
        for (k, val) in o.iter() {
            if !b.contains_key(k) {
                return Err(format!("{} has no field '{k}'", M::TYPE_NAME));
            }
            b.insert(k.clone(), val.clone());
        }
        v = base;
    }
    let msg: M = serde_json::from_value(v).map_err(|e| format!("not a {}: {e}", M::TYPE_NAME))?;
    let q = if c.best_effort { qos::best_effort(10) } else { qos::reliable(10) };
    let p = node.publisher::<M>(&c.topic, q)?;
    let t0 = Instant::now();
    while p.get_subscription_count(&node.node) == 0 && t0.elapsed().as_secs_f64() < c.wait {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(200));
    for _ in 0..c.count {
        p.publish(msg.clone()).map_err(|e| format!("{e:?}"))?;
        std::thread::sleep(Duration::from_secs_f64(1.0 / c.rate));
    }
    Ok(())
}

fn main() {
    let c = match loco_ros::ros_args::init() {
        Ok(args) => Cli::parse_from(args),
        Err(e) => {
            eprintln!("loco_pub: {e}");
            std::process::exit(2);
        }
    };
    // 1 / rate is a sleep: 0, negative or NaN panicked in Duration::from_secs_f64.
    let rate_ok = c.rate.is_finite() && c.rate > 0.0 && c.rate <= 10_000.0;
    if !(rate_ok && c.wait.is_finite() && c.wait >= 0.0) {
        eprintln!("loco_pub: --rate must be in (0, 10000] Hz and --wait >= 0 s (got --rate {} --wait {})", c.rate, c.wait);
        std::process::exit(2);
    }
    let r = RosNode::new("loco_pub").and_then(|mut n| match c.msg_type.as_str() {
        "JointTargets" => publish::<m::JointTargets>(&mut n, &c),
        "TerrainEstimate" => publish::<m::TerrainEstimate>(&mut n, &c),
        "PolicySelection" => publish::<m::PolicySelection>(&mut n, &c),
        "JointState" => publish::<m::JointState>(&mut n, &c),
        "Twist" => publish::<m::Twist>(&mut n, &c),
        "String" => publish::<m::StringMsg>(&mut n, &c),
        other => Err(format!("unknown type {other}")),
    });
    if let Err(e) = r {
        eprintln!("loco_pub: {e}");
        std::process::exit(1);
    }
}
