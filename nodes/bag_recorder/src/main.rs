//! `bag_recorder`: chosen topics -> a rosbag2 directory with MCAP storage.
//!
//! Layout (what rosbags and rosbag2 read): `<dir>/metadata.yaml` and
//! `<dir>/<name>_<k>.mcap`, MCAP profile `ros2`, one schema per type (encoding
//! `ros2msg`: the .msg text and its dependencies, so readers decode custom types
//! from the bag alone), channels with `offered_qos_profiles`, CDR messages with
//! their 4-byte encapsulation header, log time = receive time (ns since epoch).
//!
//! Crash safety: the bag is split every `split_period_s` (default 2 s); each split
//! is a complete MCAP file (footer and index) and metadata.yaml is rewritten
//! atomically after each one. A recorder killed with SIGKILL leaves a bag that
//! reads up to its last finished split; SIGINT/SIGTERM finish the current one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use clap::Parser;
use loco_ros::{log, qos, QosProfile, RosNode, Subscription};
use locomotion_msgs::{self as m, RosMessage};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

const NODE: &str = "bag_recorder";

#[derive(Parser)]
#[command(name = "bag_recorder", about = "Record topics to a rosbag2 (MCAP) directory")]
struct Cli {
    /// Output bag directory (must not exist yet).
    #[arg(long)]
    out: PathBuf,
    #[arg(long)]
    params: Option<PathBuf>,
    /// Topics to record (default: every topic of the stack).
    #[arg(long, value_delimiter = ',')]
    topics: Option<Vec<String>>,
}

#[derive(Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
struct Params {
    topics: Vec<String>,
    split_period_s: f64,
}

/// Every topic of the stack with its type (DESIGN.md).
const STACK_TOPICS: &[(&str, &str)] = &[
    ("/clock", m::Clock::TYPE_NAME),
    ("/joint_states", m::JointState::TYPE_NAME),
    ("/imu", m::Imu::TYPE_NAME),
    ("/odom", m::Odometry::TYPE_NAME),
    ("/tf", m::TFMessage::TYPE_NAME),
    ("/tf_static", m::TFMessage::TYPE_NAME),
    ("/robot_description", m::StringMsg::TYPE_NAME),
    ("/terrain/markers", m::MarkerArray::TYPE_NAME),
    ("/terrain/ground_truth", m::TerrainEstimate::TYPE_NAME),
    ("/terrain/estimate", m::TerrainEstimate::TYPE_NAME),
    ("/selector/active_policy", m::PolicySelection::TYPE_NAME),
    ("/joint_targets", m::JointTargets::TYPE_NAME),
    ("/cmd_vel", m::Twist::TYPE_NAME),
    ("/diagnostics", m::DiagnosticArray::TYPE_NAME),
];

impl Default for Params {
    fn default() -> Self {
        Self { topics: STACK_TOPICS.iter().map(|(t, _)| t.to_string()).collect(), split_period_s: 2.0 }
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos() as u64).unwrap_or(0)
}

/// Transient-local topics published once (depth 1). Their last message is written again
/// at the start of every split (as rosbag2's `--repeat-latched`), so each split file is a
/// self-contained recording that Foxglove or RViz can open: robot, frames and ground.
const LATCHED_TOPICS: &[&str] = &["/robot_description", "/tf_static", "/terrain/markers"];

/// The QoS a topic is subscribed with, and its rosbag2 YAML description.
fn topic_qos(topic: &str) -> (QosProfile, String) {
    let (q, reliability, durability, depth) = match topic {
        "/cmd_vel" | "/clock" => (qos::best_effort(100), 2, 2, 100),
        t if LATCHED_TOPICS.contains(&t) => (qos::latched(), 1, 1, 1),
        "/selector/active_policy" => (qos::reliable(100).durability(qos::Durability::TransientLocal), 1, 1, 100),
        _ => (qos::reliable(1000), 1, 2, 1000),
    };
    let inf = "\n    sec: 2147483647\n    nsec: 4294967295";
    let yaml = format!(
        "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  avoid_ros_namespace_conventions: false"
    );
    (q, yaml)
}

/// A typed subscription that hands out CDR bytes.
trait Tap {
    fn drain(&mut self, out: &mut Vec<Vec<u8>>, errors: &mut u64);
    /// Wake `waiter` when this topic has data.
    fn watch(&mut self, waiter: &mut loco_ros::Waiter) -> Result<(), String>;
}

struct TypedTap<M> {
    sub: Subscription<M>,
}

impl<M: Serialize + DeserializeOwned + 'static> Tap for TypedTap<M> {
    fn watch(&mut self, waiter: &mut loco_ros::Waiter) -> Result<(), String> {
        waiter.watch(&mut self.sub)
    }

    fn drain(&mut self, out: &mut Vec<Vec<u8>>, errors: &mut u64) {
        for msg in loco_ros::take_all(&self.sub, errors) {
            // CDR little-endian with its encapsulation header, as on the wire.
            let mut bytes = vec![0x00, 0x01, 0x00, 0x00];
            match cdr_encoding::to_vec::<M, byteorder::LittleEndian>(&msg) {
                Ok(body) => {
                    bytes.extend(body);
                    out.push(bytes);
                }
                Err(_) => *errors += 1,
            }
        }
    }
}

fn tap(node: &mut RosNode, topic: &str, type_name: &str, q: QosProfile) -> Result<Box<dyn Tap>, String> {
    macro_rules! t {
        ($($ty:ty),*) => {
            $(if type_name == <$ty>::TYPE_NAME {
                return Ok(Box::new(TypedTap::<$ty> { sub: node.subscription::<$ty>(topic, q)? }));
            })*
        };
    }
    t!(
        m::Clock,
        m::JointState,
        m::Imu,
        m::Odometry,
        m::TFMessage,
        m::StringMsg,
        m::TerrainEstimate,
        m::PolicySelection,
        m::JointTargets,
        m::Twist,
        m::DiagnosticArray,
        m::MarkerArray
    );
    Err(format!("{topic}: type {type_name} has no recorder"))
}

struct TopicRec {
    name: String,
    type_name: String,
    qos_yaml: String,
    count: u64,
    tap: Box<dyn Tap>,
    /// The last message of a latched topic (repeated at each split's start).
    latched: Option<Vec<u8>>,
}

struct FileInfo {
    path: String,
    start: u64,
    end: u64,
    count: u64,
}

struct Bag {
    dir: PathBuf,
    stem: String,
    topics: Vec<TopicRec>,
    writer: Option<(mcap::Writer<BufWriter<File>>, Vec<u16>)>,
    current: FileInfo,
    files: Vec<FileInfo>,
    start: Option<u64>,
    end: u64,
    sequence: u32,
}

impl Bag {
    fn open_split(&mut self) -> Result<(), String> {
        let k = self.files.len();
        let name = format!("{}_{k}.mcap", self.stem);
        let f = File::create(self.dir.join(&name)).map_err(|e| format!("{name}: {e}"))?;
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .library("loco bag_recorder")
            .compression(None)
            .create(BufWriter::new(f))
            .map_err(|e| e.to_string())?;
        let mut channels = Vec::new();
        for t in &self.topics {
            let schema = m::schema_text(&t.type_name).ok_or(format!("no schema for {}", t.type_name))?;
            let sid = w.add_schema(&t.type_name, "ros2msg", schema.as_bytes()).map_err(|e| e.to_string())?;
            let mut meta = BTreeMap::new();
            meta.insert("offered_qos_profiles".to_string(), t.qos_yaml.clone());
            meta.insert("topic_type_hash".to_string(), String::new());
            channels.push(w.add_channel(sid, &t.name, "cdr", &meta).map_err(|e| e.to_string())?);
        }
        self.writer = Some((w, channels));
        self.current = FileInfo { path: name, start: u64::MAX, end: 0, count: 0 };
        Ok(())
    }

    fn write(&mut self, topic: usize, t: u64, data: &[u8]) -> Result<(), String> {
        let (w, ch) = self.writer.as_mut().expect("open split");
        self.sequence += 1;
        let header = mcap::records::MessageHeader { channel_id: ch[topic], sequence: self.sequence, log_time: t, publish_time: t };
        w.write_to_known_channel(&header, data).map_err(|e| e.to_string())?;
        self.topics[topic].count += 1;
        self.current.count += 1;
        self.current.start = self.current.start.min(t);
        self.current.end = self.current.end.max(t);
        self.start = Some(self.start.map_or(t, |s| s.min(t)));
        self.end = self.end.max(t);
        Ok(())
    }

    /// Finish the current split (footer + index) and record it in metadata.yaml.
    fn close_split(&mut self) -> Result<(), String> {
        if let Some((mut w, _)) = self.writer.take() {
            w.finish().map_err(|e| e.to_string())?;
            let f = std::mem::replace(&mut self.current, FileInfo { path: String::new(), start: 0, end: 0, count: 0 });
            self.files.push(f);
            self.write_metadata()?;
        }
        Ok(())
    }

    fn write_metadata(&self) -> Result<(), String> {
        let start = self.start.unwrap_or(0);
        let duration = self.end.saturating_sub(start);
        let mut y = String::from("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n");
        y += &format!("  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n");
        let total: u64 = self.files.iter().map(|f| f.count).sum();
        y += &format!("  message_count: {total}\n  topics_with_message_count:\n");
        // Counts of the finished splits only: that is what the listed files hold.
        for t in &self.topics {
            let indented = t.qos_yaml.lines().map(|l| format!("          {l}")).collect::<Vec<_>>().join("\n");
            y += &format!(
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles:\n{indented}\n        type_description_hash: \"\"\n      message_count: {}\n",
                t.name, t.type_name, t.count
            );
        }
        y += "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n";
        for f in &self.files {
            y += &format!("    - {}\n", f.path);
        }
        y += "  files:\n";
        for f in &self.files {
            let (s, e) = if f.count == 0 { (start, start) } else { (f.start, f.end) };
            y += &format!(
                "    - path: {}\n      starting_time:\n        nanoseconds_since_epoch: {s}\n      duration:\n        nanoseconds: {}\n      message_count: {}\n",
                f.path,
                e - s,
                f.count
            );
        }
        y += "  custom_data: ~\n  ros_distro: kilted\n";
        let tmp = self.dir.join(".metadata.yaml.tmp");
        std::fs::write(&tmp, y).map_err(|e| e.to_string())?;
        std::fs::rename(&tmp, self.dir.join("metadata.yaml")).map_err(|e| e.to_string())
    }
}

fn main() {
    loco_ros::exit_on_error(NODE, run());
}

fn run() -> Result<(), String> {
    let cli = Cli::parse_from(loco_ros::ros_args::init()?);
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(t) = cli.topics {
        p.topics = t;
    }
    // A zero period split every loop; a negative or NaN one panicked in Duration.
    if !(p.split_period_s.is_finite() && (0.1..=3600.0).contains(&p.split_period_s)) {
        return Err(format!("bag_recorder.split_period_s must be in [0.1, 3600] s, got {}", p.split_period_s));
    }
    if cli.out.exists() {
        return Err(format!("{} already exists; a bag is never overwritten", cli.out.display()));
    }
    std::fs::create_dir_all(&cli.out).map_err(|e| format!("{}: {e}", cli.out.display()))?;
    let stem = cli.out.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or("bag".into());
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    ctrlc::set_handler(move || s2.store(true, Ordering::SeqCst)).map_err(|e| e.to_string())?;

    let mut node = RosNode::new(NODE)?;
    let mut topics = Vec::new();
    for name in &p.topics {
        let type_name = STACK_TOPICS.iter().find(|(t, _)| t == name).map(|(_, ty)| *ty).ok_or_else(|| {
            format!(
                "topic {name} is not a topic of the stack; known: {}",
                STACK_TOPICS.iter().map(|(t, _)| *t).collect::<Vec<_>>().join(" ")
            )
        })?;
        let (q, qos_yaml) = topic_qos(name);
        let tap = tap(&mut node, name, type_name, q)?;
        topics.push(TopicRec { name: name.clone(), type_name: type_name.into(), qos_yaml, count: 0, tap, latched: None });
    }
    let mut bag = Bag {
        dir: cli.out.clone(),
        stem,
        topics,
        writer: None,
        current: FileInfo { path: String::new(), start: 0, end: 0, count: 0 },
        files: vec![],
        start: None,
        end: 0,
        sequence: 0,
    };
    bag.write_metadata()?;
    bag.open_split()?;
    log!(NODE, "recording {} topics to {} (split every {} s)", p.topics.len(), cli.out.display(), p.split_period_s);
    let split = Duration::from_secs_f64(p.split_period_s);
    let mut split_started = Instant::now();
    let mut errors = 0u64;
    let mut buf = Vec::new();
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    let (mut diag_t, mut diag_written) = (Instant::now(), 0u64);
    let mut waiter = loco_ros::Waiter::new()?;
    for t in &mut bag.topics {
        t.tap.watch(&mut waiter)?;
    }
    while !stop.load(Ordering::SeqCst) {
        if diagnostics.due() {
            let rate = diag_written as f64 / diag_t.elapsed().as_secs_f64().max(1e-6);
            let (level, message) = if errors > 0 {
                (loco_ros::Level::Warn, format!("{errors} messages could not be decoded or encoded"))
            } else {
                (loco_ros::Level::Ok, format!("recording to {}", cli.out.display()))
            };
            let total: u64 = bag.topics.iter().map(|t| t.count).sum();
            diagnostics.publish(
                m::Time::default(),
                level,
                &message,
                &[
                    ("messages", total.to_string()),
                    ("messages_per_s", format!("{rate:.0}")),
                    ("finished_splits", bag.files.len().to_string()),
                    ("topics", bag.topics.len().to_string()),
                ],
            );
            (diag_t, diag_written) = (Instant::now(), 0);
        }
        let mut got = false;
        for i in 0..bag.topics.len() {
            buf.clear();
            bag.topics[i].tap.drain(&mut buf, &mut errors);
            let t = now_ns();
            for data in &buf {
                bag.write(i, t, data)?;
                got = true;
                diag_written += 1;
            }
            if let Some(last) = buf.last().filter(|_| LATCHED_TOPICS.contains(&bag.topics[i].name.as_str())) {
                bag.topics[i].latched = Some(last.clone());
            }
        }
        if split_started.elapsed() >= split {
            bag.close_split()?;
            bag.open_split()?;
            let t = now_ns();
            for i in 0..bag.topics.len() {
                if let Some(data) = bag.topics[i].latched.clone() {
                    bag.write(i, t, &data)?;
                }
            }
            split_started = Instant::now();
        }
        if !got {
            // Until a message; at the latest in 50 ms for the split timer and the stop flag.
            waiter.wait(Duration::from_millis(50));
        }
    }
    bag.close_split()?;
    let total: u64 = bag.topics.iter().map(|t| t.count).sum();
    log!(NODE, "stopped: {total} messages in {} files, {}", bag.files.len(), Path::new(&cli.out).display());
    if errors > 0 {
        log!(NODE, "{errors} messages could not be decoded or encoded");
    }
    Ok(())
}
