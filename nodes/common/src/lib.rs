//! Shared by the nodes: thin ROS 2 plumbing around `ros2-client`, nothing about
//! locomotion (that lives in the libraries).
//!
//! - [`context`]: a ROS 2 context on `ROS_DOMAIN_ID` (ros2-client ignores the
//!   variable by itself and would use domain 0).
//! - [`qos`]: explicit QoS presets (ros2-client's defaults differ from rclpy's).
//! - [`RosNode`]: a node with typed publishers and subscriptions by message type.
//! - [`params`]: parameters from a YAML file (ROS 2 `ros__parameters` layout or flat).
//! - [`log`]: one-line logs prefixed with the node name.

use std::path::Path;
use std::time::Duration;

use locomotion_msgs::RosMessage;
use ros2_client::{Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions};
use serde::de::DeserializeOwned;
use serde::Serialize;

pub use ros2_client::{Publisher, QosProfile, Subscription};

pub type RosResult<T> = Result<T, String>;

/// The domain from `ROS_DOMAIN_ID` (default 0), validated.
pub fn domain_id() -> RosResult<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => {
            s.trim().parse::<u16>().ok().filter(|d| *d <= 232).ok_or_else(|| format!("ROS_DOMAIN_ID='{s}' is not a domain id (0-232)"))
        }
    }
}

pub fn context() -> RosResult<Context> {
    let id = domain_id()?;
    Context::with_options(ContextOptions::new().domain_id(id)).map_err(|e| format!("cannot start DDS on domain {id}: {e:?}"))
}

pub mod qos {
    pub use ros2_client::qos::{Durability, History, Reliability, WhenFull};
    use ros2_client::QosProfile;

    /// Reliable, volatile, keep last `depth` (rclpy's default profile).
    pub fn reliable(depth: usize) -> QosProfile {
        QosProfile::publisher_default()
            .reliability_reliable(WhenFull::DEFAULT)
            .durability(Durability::Volatile)
            .history(History::KeepLast { depth })
    }
    /// Best effort, keep last `depth` (sensor data). A best-effort subscriber
    /// accepts reliable and best-effort publishers alike.
    pub fn best_effort(depth: usize) -> QosProfile {
        QosProfile::publisher_default().reliability_best_effort().durability(Durability::Volatile).history(History::KeepLast { depth })
    }
    /// Reliable + transient local, depth 1 (latched, e.g. /robot_description).
    pub fn latched() -> QosProfile {
        reliable(1).durability(Durability::TransientLocal)
    }
}

/// A ROS 2 node (names, topics and types visible to rclpy and the ros2 CLI).
pub struct RosNode {
    pub node: Node,
    pub name: String,
}

impl RosNode {
    pub fn new(name: &str) -> RosResult<Self> {
        let ctx = context()?;
        let node = ctx
            .new_node(NodeName::new("/", name).map_err(|e| format!("{e:?}"))?, NodeOptions::new().enable_rosout(true))
            .map_err(|e| format!("cannot create node {name}: {e:?}"))?;
        // No Spinner: ros2-client's spinner subscribes /clock as
        // builtin_interfaces/msg/Time, which puts a second, wrong type on /clock
        // (rosgraph_msgs/msg/Clock is ours). The graph entries (node names, topics)
        // are announced by the context without it; we use no parameter services.
        Ok(Self { node, name: name.to_string() })
    }

    fn topic<M: RosMessage>(&mut self, topic: &str, qos: &QosProfile) -> RosResult<ros2_client::dds::rustdds::Topic> {
        let mut parts = M::TYPE_NAME.split("/msg/");
        let (pkg, ty) = (parts.next().unwrap_or_default(), parts.next().unwrap_or_default());
        let name = Name::parse(topic).map_err(|e| format!("bad topic name {topic}: {e:?}"))?;
        self.node.create_topic(&name, MessageTypeName::new(pkg, ty), qos).map_err(|e| format!("cannot create topic {topic}: {e:?}"))
    }

    pub fn publisher<M: RosMessage + Serialize>(&mut self, topic: &str, qos: QosProfile) -> RosResult<Publisher<M>> {
        let t = self.topic::<M>(topic, &qos)?;
        self.node.create_publisher(&t, Some(qos)).map_err(|e| format!("cannot publish {topic}: {e:?}"))
    }

    pub fn subscription<M: RosMessage + DeserializeOwned + 'static>(&mut self, topic: &str, qos: QosProfile) -> RosResult<Subscription<M>> {
        let t = self.topic::<M>(topic, &qos)?;
        self.node.create_subscription(&t, Some(qos)).map_err(|e| format!("cannot subscribe {topic}: {e:?}"))
    }
}

/// Take every pending message, keeping the last (and counting decode errors).
pub fn take_latest<M: DeserializeOwned + 'static>(sub: &Subscription<M>, errors: &mut u64) -> Option<M> {
    let mut last = None;
    loop {
        match sub.take() {
            Ok(Some((m, _))) => last = Some(m),
            Ok(None) => return last,
            Err(_) => {
                *errors += 1;
                return last;
            }
        }
    }
}

/// Take every pending message in order.
pub fn take_all<M: DeserializeOwned + 'static>(sub: &Subscription<M>, errors: &mut u64) -> Vec<M> {
    let mut v = Vec::new();
    loop {
        match sub.take() {
            Ok(Some((m, _))) => v.push(m),
            Ok(None) => return v,
            Err(_) => {
                *errors += 1;
                return v;
            }
        }
    }
}

pub mod params {
    use super::*;

    /// `use_sim_time`, the one standard ROS 2 parameter every node of this stack accepts
    /// (in its own section or in `/**`): its stamps are on the simulator's /clock time
    /// base whatever the value (docs/ros.md).
    pub const STANDARD_KEYS: &[&str] = &["use_sim_time"];

    /// Load parameters of type `T` from a YAML file, as ROS 2 does: the `/**` section's
    /// `ros__parameters` apply to every node (keys this node does not have are for other
    /// nodes and are skipped), then the node's own section (`<node>` or `/<node>`)
    /// overrides them key by key. A file without `ros__parameters` sections is a flat
    /// mapping for this node. In the node's own section (or a flat file) an unknown key
    /// is an error: a typo must not pass silently.
    pub fn load<T: DeserializeOwned + Serialize + Default>(path: Option<&Path>, node: &str) -> RosResult<T> {
        let Some(path) = path else {
            return Ok(T::default());
        };
        let text = std::fs::read_to_string(path).map_err(|e| format!("parameter file {}: {e}", path.display()))?;
        let doc: serde_yaml::Value =
            serde_yaml::from_str(&text).map_err(|e| format!("parameter file {}: not YAML: {e}", path.display()))?;
        merged::<T>(&doc, node).map_err(|e| format!("parameter file {}: {e}", path.display()))
    }

    /// The parameters of `node` in a parsed parameter file (see [`load`]).
    pub fn merged<T: DeserializeOwned + Serialize + Default>(doc: &serde_yaml::Value, node: &str) -> RosResult<T> {
        use serde_yaml::{Mapping, Value};
        let section = |k: &str| doc.get(k).and_then(|v| v.get("ros__parameters"));
        let ros_layout = doc.as_mapping().is_some_and(|m| m.values().any(|v| v.get("ros__parameters").is_some()));
        let mut params = Mapping::new();
        let take = |from: &Value, only_known: bool, params: &mut Mapping| -> RosResult<()> {
            let m = from.as_mapping().ok_or_else(|| format!("the parameters of {node} must be a mapping"))?;
            let known = serde_yaml::to_value(T::default()).ok().and_then(|v| v.as_mapping().cloned()).unwrap_or_default();
            for (k, v) in m {
                if k.as_str().is_some_and(|k| STANDARD_KEYS.contains(&k)) || (only_known && !known.contains_key(k)) {
                    continue;
                }
                params.insert(k.clone(), v.clone());
            }
            Ok(())
        };
        if ros_layout {
            if let Some(all) = section("/**") {
                take(all, true, &mut params)?;
            }
            if let Some(own) = section(node).or_else(|| section(&format!("/{node}"))) {
                take(own, false, &mut params)?;
            }
        } else if !doc.is_null() {
            take(doc, false, &mut params)?;
        }
        serde_yaml::from_value(Value::Mapping(params)).map_err(|e| e.to_string())
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use serde::Deserialize;

        #[derive(Debug, Default, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        struct P {
            rate: f64,
            name: String,
        }

        fn parse(yaml: &str) -> RosResult<P> {
            merged::<P>(&serde_yaml::from_str(yaml).unwrap(), "n")
        }

        #[test]
        fn wildcard_then_own_section_key_by_key_as_ros_2_does() {
            let p = parse("/**:\n  ros__parameters:\n    use_sim_time: true\n    rate: 5.0\n    other_nodes_key: 1\nn:\n  ros__parameters:\n    name: x\n").unwrap();
            assert_eq!(p, P { rate: 5.0, name: "x".into() }, "the wildcard's rate stays, the own section adds name");
            let p = parse("/**:\n  ros__parameters:\n    rate: 5.0\n/n:\n  ros__parameters:\n    rate: 7.0\n").unwrap();
            assert_eq!(p.rate, 7.0, "the node's own section wins");
            let p = parse("/**:\n  ros__parameters:\n    use_sim_time: true\n").unwrap();
            assert_eq!(p, P::default(), "a wildcard with only use_sim_time leaves the defaults");
            let p = parse("other:\n  ros__parameters:\n    speed: 3\n").unwrap();
            assert_eq!(p, P::default(), "another node's section is not ours");
        }

        #[test]
        fn unknown_keys_of_the_own_section_or_a_flat_file_are_errors() {
            let e = parse("n:\n  ros__parameters:\n    rtae: 5.0\n").unwrap_err();
            assert!(e.contains("rtae"), "{e}");
            let e = parse("rtae: 5.0\n").unwrap_err();
            assert!(e.contains("rtae"), "{e}");
            assert_eq!(parse("rate: 2.0\nuse_sim_time: false\n").unwrap().rate, 2.0);
        }
    }
}

/// Log one line to stderr, prefixed with the node name (unless the launcher
/// prefixes lines itself: `LOCO_LOG_PREFIXED=1`, set by run_stack.sh).
#[macro_export]
macro_rules! log {
    ($node:expr, $($arg:tt)*) => {
        if std::env::var_os("LOCO_LOG_PREFIXED").is_some() {
            eprintln!("{}", format!($($arg)*))
        } else {
            eprintln!("[{}] {}", $node, format!($($arg)*))
        }
    };
}

/// Sleep helper for poll loops.
pub fn nap(d: Duration) {
    std::thread::sleep(d);
}

/// A node's `main`: run it, and on error log "fatal: ..." and exit with status 1
/// (run_stack.sh then stops the other nodes).
pub fn exit_on_error(node: &str, result: RosResult<()>) {
    if let Err(e) = result {
        log!(node, "fatal: {e}");
        std::process::exit(1);
    }
}

/// Set on SIGINT/SIGTERM. Publishing nodes check it, stop their work, and
/// [`linger`] so that reliable readers (a bag recorder) get the last messages
/// re-sent if a datagram was dropped, instead of dying mid-burst.
pub fn shutdown_flag() -> RosResult<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let f = flag.clone();
    ctrlc::set_handler(move || f.store(true, std::sync::atomic::Ordering::SeqCst)).map_err(|e| e.to_string())?;
    Ok(flag)
}

/// Keep the participant alive for `d` so reliable writers can finish.
pub fn linger(d: Duration) {
    std::thread::sleep(d);
}
