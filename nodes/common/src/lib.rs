//! Shared by the nodes: thin ROS 2 plumbing around `ros2-client`, and the robot's state
//! from its messages (the locomotion itself lives in the libraries).
//!
//! - [`robot_state`]: the step a stamp belongs to, the policy's frame from one step's
//!   /joint_states, /imu and /odom (controller and terrain estimator alike).
//! - [`realtime`]: a node's `cpu_affinity`, `thread_priority` (SCHED_FIFO), `lock_memory`
//!   (the controller's, as ros2_control's controller_manager has them).
//! - [`step_sync`]: which state step to answer (the three messages of a step matched,
//!   restarts and stale entries handled).
//! - [`context`]: a ROS 2 context on `ROS_DOMAIN_ID` (ros2-client ignores the
//!   variable by itself and would use domain 0).
//! - [`qos`]: explicit QoS presets (ros2-client's defaults differ from rclpy's).
//! - [`RosNode`]: a node with typed publishers and subscriptions by message type.
//! - [`params`]: parameters from a YAML file (ROS 2 `ros__parameters` layout or flat).
//! - [`ros_args`]: the standard `--ros-args` (`-r` remaps, `__ns`, `__node`, `-p`,
//!   `--params-file`) that every node takes after its own arguments.
//! - [`log`]: one-line logs prefixed with the node name, on stderr and on `/rosout`
//!   (rcl_interfaces/msg/Log, what `ros2 topic echo /rosout` and rqt_console show);
//!   warnings of the DDS layer (QoS mismatches, ...) go to stderr too ([`init_dds_log`]).

use std::path::Path;
use std::time::Duration;

pub mod realtime;
pub mod robot_state;
pub mod step_sync;

use locomotion_msgs::{self as m, RosMessage};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions};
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

/// How far DDS discovery reaches: ROS 2's `ROS_AUTOMATIC_DISCOVERY_RANGE`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DiscoveryRange {
    /// This machine only (loopback): `LOCALHOST`, the deprecated `ROS_LOCALHOST_ONLY=1`,
    /// and `OFF` (the closest this stack has; it runs one process per node).
    Localhost,
    /// Every interface (`SUBNET`, `SYSTEM_DEFAULT`, unset: ROS 2's default).
    Subnet,
}

/// The discovery range from the two variables ROS 2 reads (values as given; `None`:
/// unset). `ROS_AUTOMATIC_DISCOVERY_RANGE` wins where both are set.
pub fn discovery_range_from(range: Option<&str>, localhost_only: Option<&str>) -> RosResult<DiscoveryRange> {
    match range.map(|r| r.trim().to_ascii_uppercase()).as_deref() {
        Some("LOCALHOST") | Some("OFF") => return Ok(DiscoveryRange::Localhost),
        Some("SUBNET") | Some("SYSTEM_DEFAULT") => return Ok(DiscoveryRange::Subnet),
        Some("") | None => {}
        Some(other) => return Err(format!("ROS_AUTOMATIC_DISCOVERY_RANGE='{other}': expected LOCALHOST, SUBNET, OFF or SYSTEM_DEFAULT")),
    }
    Ok(if localhost_only.map(str::trim) == Some("1") { DiscoveryRange::Localhost } else { DiscoveryRange::Subnet })
}

/// The discovery range of this process's environment.
pub fn discovery_range() -> RosResult<DiscoveryRange> {
    let var = |k: &str| std::env::var(k).ok();
    discovery_range_from(var("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(), var("ROS_LOCALHOST_ONLY").as_deref())
}

/// A ROS 2 context on `ROS_DOMAIN_ID`, discovering as far as `discovery_range()` says
/// (ros2-client reads neither variable itself): with `Localhost` the participant uses and
/// advertises the loopback interface only.
pub fn context() -> RosResult<Context> {
    use ros2_client::dds::rustdds::DomainParticipantBuilder;
    let id = domain_id()?;
    let range = discovery_range()?;
    let mut builder = DomainParticipantBuilder::new(id);
    if range == DiscoveryRange::Localhost {
        builder = builder.with_only_networks([std::net::IpAddr::V4(std::net::Ipv4Addr::LOCALHOST)]);
    }
    let participant = builder.build().map_err(|e| format!("cannot start DDS on domain {id} ({range:?}): {e:?}"))?;
    Context::from_domain_participant(participant).map_err(|e| format!("cannot start DDS on domain {id}: {e:?}"))
}

#[cfg(test)]
mod discovery_tests {
    use super::*;

    #[test]
    fn discovery_range_reads_both_ros_variables() {
        use DiscoveryRange::*;
        assert_eq!(discovery_range_from(None, None).unwrap(), Subnet, "ROS 2's default");
        assert_eq!(discovery_range_from(Some("LOCALHOST"), None).unwrap(), Localhost);
        assert_eq!(discovery_range_from(Some("localhost"), Some("0")).unwrap(), Localhost);
        assert_eq!(discovery_range_from(Some("OFF"), None).unwrap(), Localhost);
        assert_eq!(discovery_range_from(Some("SUBNET"), Some("1")).unwrap(), Subnet, "the new variable wins");
        assert_eq!(discovery_range_from(Some("SYSTEM_DEFAULT"), None).unwrap(), Subnet);
        assert_eq!(discovery_range_from(None, Some("1")).unwrap(), Localhost, "the deprecated ROS_LOCALHOST_ONLY");
        assert_eq!(discovery_range_from(Some(""), Some("1")).unwrap(), Localhost);
        let e = discovery_range_from(Some("LAN"), None).unwrap_err();
        assert!(e.contains("ROS_AUTOMATIC_DISCOVERY_RANGE='LAN'") && e.contains("LOCALHOST"), "{e}");
    }

    #[test]
    fn only_the_localhost_no_locators_warning_is_left_out_of_the_log() {
        assert!(is_benign_dds_warning("send_message_to_readers: No locators for RtpsReaderProxy { remote_reader_guid: .. }"));
        assert!(is_benign_dds_warning("send_to_locator: Message size = 65364"));
        for kept in ["Requested incompatible QoS", "send_message_to_readers: socket error", "No locators for RtpsReaderProxy"] {
            assert!(!is_benign_dds_warning(kept), "{kept}");
        }
    }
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
    /// A node named `name` (or `__node:=` from `--ros-args`) in the namespace of
    /// `__ns:=` (default `/`).
    pub fn new(name: &str) -> RosResult<Self> {
        let ctx = context()?;
        let args = ros_args::current();
        let name = args.node_name.clone().unwrap_or_else(|| name.to_string());
        let ns = args.namespace.clone().unwrap_or_else(|| "/".into());
        let node = ctx
            .new_node(NodeName::new(&ns, &name).map_err(|e| format!("node {ns} {name}: {e:?}"))?, NodeOptions::new().enable_rosout(true))
            .map_err(|e| format!("cannot create node {name}: {e:?}"))?;
        let _ = ROSOUT.set(node.logging_handle());
        init_dds_log();
        // No Spinner: ros2-client's spinner subscribes /clock as
        // builtin_interfaces/msg/Time, which puts a second, wrong type on /clock
        // (rosgraph_msgs/msg/Clock is ours). The graph entries (node names, topics)
        // are announced by the context without it; we use no parameter services.
        Ok(Self { node, name: name.to_string() })
    }

    fn topic<M: RosMessage>(&mut self, topic: &str, qos: &QosProfile) -> RosResult<ros2_client::dds::rustdds::Topic> {
        let mut parts = M::TYPE_NAME.split("/msg/");
        let (pkg, ty) = (parts.next().unwrap_or_default(), parts.next().unwrap_or_default());
        let topic = &ros_args::current().resolve(&self.name, topic);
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

/// Blocks a node's loop until one of its subscriptions has data or a timeout passes,
/// instead of polling with short sleeps (each node spun every 50-500 us before: on 2 cores
/// the five nodes' polling cost more than their work). mio readiness on every
/// subscription; registrations are edge-triggered, so after a wake-up a node drains each
/// subscription ([`take_all`] reads until empty).
pub struct Waiter {
    poll: ros2_client::dds::rustdds::mio1::Poll,
    events: ros2_client::dds::rustdds::mio1::Events,
    next_token: usize,
}

impl Waiter {
    pub fn new() -> RosResult<Self> {
        let poll = ros2_client::dds::rustdds::mio1::Poll::new().map_err(|e| format!("cannot create the event poll: {e}"))?;
        Ok(Self { poll, events: ros2_client::dds::rustdds::mio1::Events::with_capacity(64), next_token: 0 })
    }

    /// Wake up when `sub` receives data.
    pub fn watch<M: DeserializeOwned + 'static>(&mut self, sub: &mut Subscription<M>) -> RosResult<()> {
        use ros2_client::dds::rustdds::mio1::{Interest, Token};
        let token = Token(self.next_token);
        self.next_token += 1;
        self.poll.registry().register(sub, token, Interest::READABLE).map_err(|e| format!("cannot watch a subscription: {e}"))
    }

    /// Sleep until data arrives on a watched subscription or `timeout` passes.
    pub fn wait(&mut self, timeout: Duration) {
        if self.poll.poll(&mut self.events, Some(timeout)).is_err() {
            // EINTR (a signal, e.g. Ctrl-C): the caller's loop checks its stop flag.
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// `/diagnostics` (diagnostic_msgs/DiagnosticArray) as ROS's diagnostic_updater
/// publishes it: one status per node, named by the node's full name, about once a second,
/// with the node's health in key-value pairs (rates, watchdogs, counters). Read it with
/// `rqt_robot_monitor`, Foxglove, or `ros2 topic echo /diagnostics`.
pub struct Diagnostics {
    publisher: Publisher<m::DiagnosticArray>,
    name: String,
    last: Option<std::time::Instant>,
}

/// Status levels of diagnostic_msgs/DiagnosticStatus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Ok = 0,
    Warn = 1,
    Error = 2,
}

impl Diagnostics {
    /// Period of the status, s.
    pub const PERIOD_S: f64 = 1.0;

    pub fn new(node: &mut RosNode) -> RosResult<Self> {
        let publisher = node.publisher("/diagnostics", qos::reliable(10))?;
        let ns = ros_args::current().namespace.clone().unwrap_or_else(|| "/".into());
        let name = format!("{}/{}", ns.trim_end_matches('/'), node.name);
        Ok(Self { publisher, name, last: None })
    }

    /// Whether a status is due (the first at once, then every [`Self::PERIOD_S`]).
    pub fn due(&self) -> bool {
        self.last.is_none_or(|t| t.elapsed().as_secs_f64() >= Self::PERIOD_S)
    }

    /// Publish this node's status, stamped `stamp` (the node's sim-time base).
    pub fn publish(&mut self, stamp: m::Time, level: Level, message: &str, values: &[(&str, String)]) {
        self.last = Some(std::time::Instant::now());
        let status = m::DiagnosticStatus {
            level: level as u8,
            name: self.name.clone(),
            message: message.to_string(),
            hardware_id: "anymal_d (simulated)".into(),
            values: values.iter().map(|(k, v)| m::KeyValue { key: k.to_string(), value: v.clone() }).collect(),
        };
        let _ = self.publisher.publish(m::DiagnosticArray { header: m::Header { stamp, frame_id: String::new() }, status: vec![status] });
    }
}

pub mod ros_args {
    //! `--ros-args` as ROS 2 nodes take them, after the node's own arguments:
    //!
    //! ```text
    //! sim_node --terrain waves --ros-args -r __ns:=/robot1 -r cmd_vel:=/teleop/cmd_vel -p seed:=3
    //! ```
    //!
    //! - `-r/--remap FROM:=TO` (also `NODE:FROM:=TO`, applied only in that node): topic
    //!   remapping. `__ns:=/NS` puts the node and its topics in a namespace, `__node:=NAME`
    //!   renames it.
    //! - `-p/--param NAME:=VALUE` (VALUE in YAML) overrides a parameter, after the files.
    //! - `--params-file FILE`: a parameter file (as `--params FILE`).
    //! - `--log-level ...` and `--enable-rosout-logs`/`--disable-rosout-logs` are accepted
    //!   and ignored (logs go to stderr); anything else is an error naming it.
    //!
    //! The stack's topic names are resolved in the node's namespace as relative names (the
    //! stack writes them with a leading `/`): under `__ns:=/robot1`, `/cmd_vel` is
    //! `/robot1/cmd_vel`, so two robots share a domain. `/clock` and `/diagnostics` stay global, as in ROS.
    use super::RosResult;
    use std::path::PathBuf;
    use std::sync::OnceLock;

    #[derive(Clone, Debug, Default, PartialEq)]
    pub struct RosArgs {
        /// (node or None for all, from, to), in order.
        pub remaps: Vec<(Option<String>, String, String)>,
        pub namespace: Option<String>,
        pub node_name: Option<String>,
        /// `-p` overrides, in order: (name, YAML value).
        pub params: Vec<(String, String)>,
        pub params_files: Vec<PathBuf>,
    }

    static CURRENT: OnceLock<RosArgs> = OnceLock::new();

    /// The `--ros-args` of this process ([`init`]; empty if it was not called).
    pub fn current() -> &'static RosArgs {
        CURRENT.get_or_init(RosArgs::default)
    }

    /// Split this process's arguments: returns the node's own (for clap) and keeps the
    /// ROS ones for [`current`]. Call once, first thing in `main`.
    pub fn init() -> RosResult<Vec<String>> {
        let (own, ros) = split(std::env::args())?;
        CURRENT.set(ros).map_err(|_| "ros_args::init called twice".to_string())?;
        Ok(own)
    }

    fn pair(flag: &str, v: Option<String>) -> RosResult<(String, String)> {
        let v = v.ok_or_else(|| format!("--ros-args: {flag} needs NAME:=VALUE"))?;
        let (a, b) = v.split_once(":=").ok_or_else(|| format!("--ros-args: {flag} '{v}' is not NAME:=VALUE"))?;
        if a.is_empty() || b.is_empty() {
            return Err(format!("--ros-args: {flag} '{v}' has an empty side"));
        }
        Ok((a.to_string(), b.to_string()))
    }

    /// Split `argv` at `--ros-args` (up to a `--` or the end; several blocks allowed).
    pub fn split(argv: impl IntoIterator<Item = String>) -> RosResult<(Vec<String>, RosArgs)> {
        let mut own = Vec::new();
        let mut ros = RosArgs::default();
        let mut it = argv.into_iter();
        while let Some(a) = it.next() {
            if a != "--ros-args" {
                own.push(a);
                continue;
            }
            while let Some(f) = it.next() {
                match f.as_str() {
                    "--" => break,
                    "--ros-args" => {}
                    "-r" | "--remap" => {
                        let (from, to) = pair(&f, it.next())?;
                        match from.as_str() {
                            "__ns" => {
                                if !to.starts_with('/') {
                                    return Err(format!("--ros-args: __ns:={to} must be absolute (start with /)"));
                                }
                                ros.namespace = Some(to.trim_end_matches('/').to_string()).filter(|n| !n.is_empty()).or(Some("/".into()));
                            }
                            "__node" | "__name" => ros.node_name = Some(to),
                            _ => match from.split_once(':') {
                                Some((node, from)) if !from.starts_with('=') => ros.remaps.push((Some(node.into()), from.into(), to)),
                                _ => ros.remaps.push((None, from, to)),
                            },
                        }
                    }
                    "-p" | "--param" => ros.params.push(pair(&f, it.next())?),
                    "--params-file" => {
                        ros.params_files.push(it.next().ok_or("--ros-args: --params-file needs a FILE")?.into());
                    }
                    "--log-level" => {
                        it.next().ok_or("--ros-args: --log-level needs a level")?;
                    }
                    "--enable-rosout-logs" | "--disable-rosout-logs" | "--enable-stdout-logs" | "--disable-stdout-logs" => {}
                    other => {
                        return Err(format!(
                            "--ros-args: '{other}' is not supported (supported: -r/--remap, -p/--param, --params-file, --log-level)"
                        ))
                    }
                }
            }
        }
        Ok((own, ros))
    }

    /// Topics that stay global under a namespace, as in ROS: the simulation clock, and
    /// `/diagnostics` (diagnostic_updater publishes it absolute; statuses carry the
    /// node's full name, so robots stay apart).
    pub const GLOBAL_TOPICS: [&str; 2] = ["/clock", "/diagnostics"];

    impl RosArgs {
        /// The topic name node `node` uses for `topic` as the stack writes it: remapped
        /// (a remap names the topic with or without its leading `/`), then put in the
        /// namespace unless the remap target is absolute or the topic is global
        /// ([`GLOBAL_TOPICS`]).
        pub fn resolve(&self, node: &str, topic: &str) -> String {
            let bare = topic.trim_start_matches('/');
            let remap = self
                .remaps
                .iter()
                .rev()
                .find(|(n, from, _)| n.as_deref().is_none_or(|n| n == node) && (from == topic || from.trim_start_matches('/') == bare));
            let (name, absolute) = match remap {
                Some((_, _, to)) if to.starts_with('/') => (to.clone(), true),
                Some((_, _, to)) => (to.clone(), false),
                None if GLOBAL_TOPICS.contains(&topic) => (topic.to_string(), true),
                None => (bare.to_string(), false),
            };
            if absolute {
                return name;
            }
            match self.namespace.as_deref() {
                None | Some("/") => format!("/{name}"),
                Some(ns) => format!("{ns}/{name}"),
            }
        }
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        fn args(s: &str) -> Vec<String> {
            s.split_whitespace().map(String::from).collect()
        }

        #[test]
        fn ros_args_are_split_off_and_parsed() {
            let (own, r) = split(args(
                "sim_node --terrain waves --ros-args -r __ns:=/robot1 -r cmd_vel:=/teleop/cmd_vel -r controller:odom:=est                  -p seed:=3 --params-file a.yaml --log-level debug -- --seed 4",
            ))
            .unwrap();
            assert_eq!(own, args("sim_node --terrain waves --seed 4"));
            assert_eq!(r.namespace.as_deref(), Some("/robot1"));
            assert_eq!(r.params, vec![("seed".to_string(), "3".to_string())]);
            assert_eq!(r.params_files, vec![PathBuf::from("a.yaml")]);
            assert_eq!(r.resolve("sim_node", "/joint_states"), "/robot1/joint_states");
            assert_eq!(r.resolve("sim_node", "/cmd_vel"), "/teleop/cmd_vel", "an absolute target leaves the namespace");
            assert_eq!(r.resolve("sim_node", "/clock"), "/clock", "/clock is global");
            assert_eq!(r.resolve("controller", "/diagnostics"), "/diagnostics", "/diagnostics is global");
            assert_eq!(r.resolve("controller", "/odom"), "/robot1/est", "a node-scoped remap, relative target");
            assert_eq!(r.resolve("sim_node", "/odom"), "/robot1/odom", "another node's remap does not apply");
            assert_eq!(RosArgs::default().resolve("x", "/cmd_vel"), "/cmd_vel", "no --ros-args: the names as written");
        }

        #[test]
        fn bad_ros_args_are_named() {
            for (argv, want) in [
                ("n --ros-args -r cmd_vel", "NAME:=VALUE"),
                ("n --ros-args -r __ns:=robot1", "absolute"),
                ("n --ros-args -p", "needs NAME:=VALUE"),
                ("n --ros-args -p :=3", "empty side"),
                ("n --ros-args --enclave /x", "'--enclave' is not supported"),
            ] {
                let e = split(args(argv)).unwrap_err();
                assert!(e.contains(want), "{argv}: {e}");
            }
        }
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
    /// A path parameter: absolute as given, relative to the repository root otherwise
    /// (the nodes' defaults, `policies/manifest.toml`, are written that way).
    pub fn repo_path(p: &str) -> std::path::PathBuf {
        let path = std::path::PathBuf::from(p);
        if path.is_absolute() {
            path
        } else {
            loco_sim::repo_root().join(path)
        }
    }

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
    ///
    /// `--ros-args` add to this: its `--params-file`s are read after `path`, and its
    /// `-p NAME:=VALUE` overrides come last (an unknown name is an error).
    pub fn load<T: DeserializeOwned + Serialize + Default>(path: Option<&Path>, node: &str) -> RosResult<T> {
        use serde_yaml::{Mapping, Value};
        let args = crate::ros_args::current();
        let mut params = serde_yaml::to_value(T::default()).map_err(|e| e.to_string())?;
        for path in path.into_iter().chain(args.params_files.iter().map(|p| p.as_path())) {
            let text = std::fs::read_to_string(path).map_err(|e| format!("parameter file {}: {e}", path.display()))?;
            let doc: Value = serde_yaml::from_str(&text).map_err(|e| format!("parameter file {}: not YAML: {e}", path.display()))?;
            let section = section_of::<T>(&doc, node).map_err(|e| format!("parameter file {}: {e}", path.display()))?;
            // Validate the file alone, so an error names it.
            serde_yaml::from_value::<T>(Value::Mapping(section.clone())).map_err(|e| format!("parameter file {}: {e}", path.display()))?;
            if let Value::Mapping(m) = &mut params {
                m.extend(section);
            }
        }
        if !args.params.is_empty() {
            let mut over = Mapping::new();
            for (k, v) in &args.params {
                let v: Value = serde_yaml::from_str(v).map_err(|e| format!("--ros-args -p {k}:={v}: not a YAML value: {e}"))?;
                over.insert(Value::String(k.clone()), v);
            }
            serde_yaml::from_value::<T>(Value::Mapping(over.clone())).map_err(|e| format!("--ros-args -p: {e}"))?;
            if let Value::Mapping(m) = &mut params {
                m.extend(over);
            }
        }
        serde_yaml::from_value(params).map_err(|e| e.to_string())
    }

    /// The parameters of `node` in a parsed parameter file (see [`load`]).
    pub fn merged<T: DeserializeOwned + Serialize + Default>(doc: &serde_yaml::Value, node: &str) -> RosResult<T> {
        serde_yaml::from_value(serde_yaml::Value::Mapping(section_of::<T>(doc, node)?)).map_err(|e| e.to_string())
    }

    /// The keys a file sets for `node`: `/**` (keys of `T` only), then its own section.
    fn section_of<T: Serialize + Default>(doc: &serde_yaml::Value, node: &str) -> RosResult<serde_yaml::Mapping> {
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
        Ok(params)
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

/// The process's node's `/rosout` writer, once [`RosNode::new`] made it.
static ROSOUT: std::sync::OnceLock<ros2_client::NodeLoggingHandle> = std::sync::OnceLock::new();

/// The `/rosout` severity of a log line: `fatal: ...` is Fatal; a line that refuses,
/// rejects, fails, holds the pose or kills something is Warn; anything else Info.
pub fn severity(line: &str) -> ros2_client::log::LogLevel {
    use ros2_client::log::LogLevel;
    let l = line.to_ascii_lowercase();
    if l.starts_with("fatal") {
        LogLevel::Fatal
    } else if ["refused", "rejected", "failed", "hold pose", "stale", "could not", "not loaded", "did not"].iter().any(|w| l.contains(w)) {
        LogLevel::Warn
    } else {
        LogLevel::Info
    }
}

/// One log line: stderr (prefixed with the node name unless the launcher prefixes lines
/// itself, `LOCO_LOG_PREFIXED=1`, set by run_stack.sh), and `/rosout` once the node exists.
pub fn log_line(node: &str, line: &str, file: &str, line_no: u32) {
    if std::env::var_os("LOCO_LOG_PREFIXED").is_some() {
        eprintln!("{line}");
    } else {
        eprintln!("[{node}] {line}");
    }
    if let Some(h) = ROSOUT.get() {
        use ros2_client::RosoutRaw;
        h.rosout_raw(ros2_client::builtin_interfaces::Time::now(), severity(line), h.base_name(), line, file, "", line_no);
    }
}

/// Log one line (see [`log_line`]).
#[macro_export]
macro_rules! log {
    ($node:expr, $($arg:tt)*) => {
        $crate::log_line($node, &format!($($arg)*), file!(), line!())
    };
}

/// RustDDS warnings that say nothing is wrong, left out of the log (`LOCO_DDS_LOG=all`
/// shows them): with localhost-only discovery every remote reader is announced with
/// loopback locators only, and RustDDS warns "No locators" (a 2 kB line, about ten per
/// node at start) before it sends to them by its loopback fallback, which works. And
/// RustDDS notes every control-path datagram over 1,500 bytes ("Message size = N",
/// before it sends it; 36 lines in a demo run, from every node that sends a sample over
/// 1.5 kB, sim_node's latched /robot_description and /terrain/markers the largest): a
/// size, not a failure (a failed send is its own warning, which is kept).
const BENIGN_DDS_WARNINGS: &[&str] = &["send_message_to_readers: No locators for RtpsReaderProxy", "send_to_locator: Message size = "];

/// Whether a DDS log line is one of [`BENIGN_DDS_WARNINGS`].
pub fn is_benign_dds_warning(line: &str) -> bool {
    BENIGN_DDS_WARNINGS.iter().any(|b| line.starts_with(b))
}

/// A `log` backend for the DDS layer (RustDDS, ros2-client): its warnings and errors
/// (a QoS mismatch, a dropped sample) on stderr; without one they are lost.
pub fn init_dds_log() {
    struct DdsLog {
        all: bool,
    }
    impl log::Log for DdsLog {
        fn enabled(&self, m: &log::Metadata) -> bool {
            m.level() <= log::Level::Warn
        }
        fn log(&self, r: &log::Record) {
            if !self.enabled(r.metadata()) {
                return;
            }
            let line = r.args().to_string();
            if self.all || !is_benign_dds_warning(&line) {
                eprintln!("dds {} ({}): {line}", r.level().as_str().to_ascii_lowercase(), r.target());
            }
        }
        fn flush(&self) {}
    }
    static LOGGER: std::sync::OnceLock<DdsLog> = std::sync::OnceLock::new();
    let logger = LOGGER.get_or_init(|| DdsLog { all: std::env::var("LOCO_DDS_LOG").is_ok_and(|v| v == "all") });
    if log::set_logger(logger).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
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
