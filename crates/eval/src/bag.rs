//! Track metrics from a recorded rosbag2 (MCAP) bag of one run.
//!
//! Reads the bag without ROS: every `*.mcap` split of the directory in order,
//! CDR-decoded with the message types of `locomotion_msgs`. Needs /odom (pose and
//! base-frame twist per step) and /cmd_vel (the commanded speed); /joint_targets,
//! when recorded, tells which steps were driven, and with what command and policy
//! (the controller tags every step), so an episode can be replayed in-process.
//! Steps are the sim time divided by the policy period (50 Hz).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use byteorder::{BigEndian, LittleEndian};
use loco_sim::spec::POLICY_DT;
use loco_sim::Track;
use locomotion_msgs as m;
use serde::de::DeserializeOwned;

use crate::metrics::{Sample, Trial};

/// The base state of one step, as /odom carries it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdomStep {
    pub pos: [f32; 3],
    pub quat: [f32; 4],
    /// Base-frame forward velocity and yaw rate.
    pub vx: f32,
    pub wz: f32,
    /// When the recorder got it (ns).
    pub log_time: u64,
}

/// What the controller gave the policy at one step (from /joint_targets).
#[derive(Clone, Debug, PartialEq)]
pub struct StepInput {
    pub vx: f32,
    pub wz: f32,
    /// Empty when the controller held the pose instead of running a policy.
    pub policy: String,
}

#[derive(Clone, Debug, Default)]
pub struct BagRun {
    pub files: Vec<PathBuf>,
    pub messages: u64,
    pub odom: BTreeMap<u64, OdomStep>,
    pub inputs: BTreeMap<u64, StepInput>,
    /// (log time ns, vx, wz) of every /cmd_vel message.
    pub cmd_vel: Vec<(u64, f64, f64)>,
    /// The selector's last switch count (0 when /selector/active_policy is absent).
    pub switches: u32,
    /// /joint_targets in the layout before `command_vx`, `command_wz`, `policy_name`.
    pub legacy_targets: bool,
    /// The last split ended without its MCAP footer (a recorder killed mid-split): it was
    /// read up to the cut. (file, messages read from it.)
    pub truncated: Option<(PathBuf, u64)>,
}

/// The magic that opens and closes every complete MCAP file.
const MCAP_MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// `JointTargets` as recorded before it carried the command and policy.
#[derive(serde::Deserialize)]
#[allow(dead_code)]
struct LegacyJointTargets {
    header: m::Header,
    name: Vec<String>,
    position: Vec<f64>,
    kp: Vec<f64>,
    kd: Vec<f64>,
    step: u64,
}

/// The policy step a sim-time stamp is (0.02 s a step).
pub fn step_of(t: &m::Time) -> u64 {
    ((t.sec as f64 + t.nanosec as f64 * 1e-9) / POLICY_DT as f64).round().max(0.0) as u64
}

/// The MCAP files of a bag: the directory's `*.mcap` in split order
/// (`<name>_<k>.mcap`), or a single `.mcap` file.
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>, String> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let rd = std::fs::read_dir(path).map_err(|e| format!("bag {}: {e}", path.display()))?;
    let mut files: Vec<PathBuf> =
        rd.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| p.extension().is_some_and(|x| x == "mcap")).collect();
    let split = |p: &PathBuf| -> (String, u64) {
        let stem = p.file_stem().unwrap_or_default().to_string_lossy().to_string();
        match stem.rsplit_once('_') {
            Some((a, k)) if k.parse::<u64>().is_ok() => (a.to_string(), k.parse().unwrap()),
            _ => (stem, 0),
        }
    };
    files.sort_by_key(split);
    if files.is_empty() {
        return Err(format!("bag {}: no .mcap files (is this a rosbag2 directory recorded with the MCAP storage?)", path.display()));
    }
    Ok(files)
}

/// Decode one CDR message (with its encapsulation header) of the expected type.
pub fn decode<T: DeserializeOwned>(topic: &str, data: &[u8]) -> Result<T, String> {
    let bad = |msg: String| format!("{topic}: {msg}");
    if data.len() < 4 {
        return Err(bad(format!("message of {} bytes has no CDR header", data.len())));
    }
    let r = match data[1] {
        0x01 => cdr_encoding::from_bytes::<T, LittleEndian>(&data[4..]),
        0x00 => cdr_encoding::from_bytes::<T, BigEndian>(&data[4..]),
        e => return Err(bad(format!("unknown CDR encapsulation 0x{e:02x}"))),
    };
    r.map(|(v, _)| v).map_err(|e| bad(format!("not a valid message of the expected type ({e})")))
}

/// What [`visit_messages`] read.
#[derive(Clone, Debug, Default)]
pub struct Visit {
    pub files: Vec<PathBuf>,
    pub messages: u64,
    /// The last split ended without its MCAP footer (a recorder killed mid-split): it was
    /// read up to the cut. (file, messages read from it.)
    pub truncated: Option<(PathBuf, u64)>,
}

/// Hand every message of a bag, split by split in order, to `visit(topic, log time ns,
/// CDR bytes)`. The split a killed recorder left without its footer is read up to the
/// cut; anywhere else a broken record is corruption, and an error.
pub fn visit_messages(path: &Path, mut visit: impl FnMut(&str, u64, &[u8]) -> Result<(), String>) -> Result<Visit, String> {
    let mut out = Visit { files: bag_files(path)?, ..Default::default() };
    let last_file = out.files.last().cloned();
    for f in out.files.clone() {
        let bytes = std::fs::read(&f).map_err(|e| format!("bag file {}: {e}", f.display()))?;
        if !bytes.starts_with(&MCAP_MAGIC[..5]) {
            return Err(format!(
                "bag file {}: not a readable MCAP file (wrong magic bytes; bags in rosbag2's sqlite3 storage must be converted to MCAP)",
                f.display()
            ));
        }
        let cut_short = Some(&f) == last_file.as_ref() && !bytes.ends_with(MCAP_MAGIC);
        // The mcap crate can panic on a corrupt chunk (an integer underflow in its linear
        // reader, found by crates/fuzz): a clear error instead of a crash.
        let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| read_file(&mut out, &f, &bytes, cut_short, &mut visit)));
        match read {
            Ok(Ok(true)) => break,
            Ok(Ok(false)) => {}
            Ok(Err(e)) => return Err(e),
            Err(_) => return Err(format!("bag file {}: corrupt MCAP data (the MCAP reader gave up on a broken record)", f.display())),
        }
    }
    Ok(out)
}

/// Read one split. Ok(true): the split was cut short and read up to the cut (the caller
/// stops: nothing can follow it).
fn read_file(
    out: &mut Visit,
    f: &Path,
    bytes: &[u8],
    cut_short: bool,
    visit: &mut impl FnMut(&str, u64, &[u8]) -> Result<(), String>,
) -> Result<bool, String> {
    let stream = match mcap::MessageStream::new(bytes) {
        Ok(s) => s,
        Err(_) if cut_short => {
            out.truncated = Some((f.to_path_buf(), 0));
            return Ok(true);
        }
        Err(e) => return Err(format!("bag file {}: not a readable MCAP file ({e})", f.display())),
    };
    for (read_here, msg) in stream.enumerate() {
        let msg = match msg {
            Ok(m) => m,
            Err(_) if cut_short => {
                out.truncated = Some((f.to_path_buf(), read_here as u64));
                return Ok(true);
            }
            Err(e) => return Err(format!("bag file {}: corrupt MCAP data ({e})", f.display())),
        };
        out.messages += 1;
        visit(msg.channel.topic.as_str(), msg.log_time, &msg.data)?;
    }
    Ok(false)
}

/// Read the topics the track metrics need from a bag.
pub fn read_bag(path: &Path) -> Result<BagRun, String> {
    let mut run = BagRun::default();
    let visit = visit_messages(path, |topic, log_time, data| {
        match topic {
            "/odom" => {
                let o: m::Odometry = decode(topic, data)?;
                let (p, q, t) = (&o.pose.pose.position, &o.pose.pose.orientation, &o.twist.twist);
                run.odom.insert(
                    step_of(&o.header.stamp),
                    OdomStep {
                        pos: [p.x as f32, p.y as f32, p.z as f32],
                        quat: [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
                        vx: t.linear.x as f32,
                        wz: t.angular.z as f32,
                        log_time,
                    },
                );
            }
            "/cmd_vel" => {
                let c: m::Twist = decode(topic, data)?;
                run.cmd_vel.push((log_time, c.linear.x, c.angular.z));
            }
            "/joint_targets" => match decode::<m::JointTargets>(topic, data) {
                Ok(j) => {
                    run.inputs.insert(j.step, StepInput { vx: j.command_vx, wz: j.command_wz, policy: j.policy_name });
                }
                // Bags recorded before JointTargets said what the policy was given:
                // scored from /odom and /cmd_vel alone (no replay).
                Err(e) => {
                    decode::<LegacyJointTargets>(topic, data).map_err(|_| e)?;
                    run.legacy_targets = true;
                }
            },
            "/selector/active_policy" => {
                let s: m::PolicySelection = decode(topic, data)?;
                run.switches = run.switches.max(s.switch_count);
            }
            _ => {}
        }
        Ok(())
    })?;
    (run.files, run.messages, run.truncated) = (visit.files, visit.messages, visit.truncated);
    if run.odom.is_empty() {
        return Err(format!("bag {}: no /odom messages (record /odom to score a run)", path.display()));
    }
    if run.cmd_vel.is_empty() {
        return Err(format!("bag {}: no /cmd_vel messages (record /cmd_vel to know the commanded speed)", path.display()));
    }
    Ok(run)
}

/// One constant-speed track run found in a bag.
#[derive(Clone, Debug)]
pub struct BagEpisode {
    pub trial: Trial,
    /// The step the run starts from (the first one driven with a non-zero command).
    pub first_step: u64,
    pub switches: u32,
}

impl BagRun {
    /// The commanded speed: every non-zero /cmd_vel must ask the same vx (the
    /// protocol drives at constant speed; the heading controller only sets wz).
    pub fn commanded_vx(&self) -> Result<f64, String> {
        let vs: Vec<f64> = self.cmd_vel.iter().map(|c| c.1).filter(|v| *v != 0.0).collect();
        let Some(&v) = vs.first() else {
            return Err("every /cmd_vel in the bag commands vx = 0: no run to score".into());
        };
        if let Some(w) = vs.iter().find(|w| (*w - v).abs() > 1e-6) {
            return Err(format!("/cmd_vel asks vx {v} and {w}: `loco-eval bag` scores constant-speed runs"));
        }
        Ok(v)
    }

    /// The first step driven: with /joint_targets, the first step whose command is
    /// non-zero; without, the first /odom step after the first non-zero /cmd_vel.
    fn first_driven_step(&self) -> Result<u64, String> {
        if !self.inputs.is_empty() {
            return self
                .inputs
                .iter()
                .find(|(_, i)| !i.policy.is_empty() && (i.vx != 0.0 || i.wz != 0.0))
                .map(|(k, _)| *k)
                .ok_or("no /joint_targets step was driven with a non-zero command".into());
        }
        let t_cmd = self.cmd_vel.iter().find(|c| c.1 != 0.0 || c.2 != 0.0).map(|c| c.0).unwrap_or(0);
        self.odom
            .iter()
            .find(|(_, o)| o.log_time >= t_cmd)
            .map(|(k, _)| *k)
            .ok_or("no /odom was recorded after the first non-zero /cmd_vel".into())
    }

    /// The run as a track trial: samples from the step after the first driven one
    /// until the fall (judged from the pose and the track's ground height, as
    /// in-process) or the base leaving the course sideways, the end of the track, or the
    /// last driven step.
    pub fn episode(&self, track: &Track) -> Result<BagEpisode, String> {
        let vx_cmd = self.commanded_vx()?;
        let s0 = self.first_driven_step()?;
        let last_odom = *self.odom.keys().last().unwrap();
        // The state that answers the last targets may not have been recorded (the
        // sim stopped first): the run ends with the recording.
        let last = if self.inputs.is_empty() {
            last_odom
        } else {
            self.inputs.iter().rev().find(|(_, i)| i.vx != 0.0 || i.wz != 0.0).map(|(k, _)| *k + 1).unwrap_or(s0).min(last_odom)
        };
        let terrain = track.terrain();
        let end_x = track.end_x() as f64;
        let dt = POLICY_DT as f64;
        let mut trial = Trial { vx_cmd, end_x, ..Trial::default() };
        for k in s0 + 1..=last {
            let Some(o) = self.odom.get(&k) else {
                return Err(format!("/odom has no message for step {k} (sim time {:.2} s): the bag misses messages", k as f64 * dt));
            };
            let t = (k - s0) as f64 * dt;
            trial.samples.push(Sample { t, x: o.pos[0] as f64, vx: o.vx as f64, wz: o.wz as f64 });
            let ground = terrain.height_at(o.pos[0], o.pos[1]);
            if loco_sim::pose_fallen(o.quat, o.pos[2], ground) || !o.pos.iter().all(|v| v.is_finite()) {
                trial.fell_at = Some(t);
                break;
            }
            if !track.on_course(o.pos[1]) {
                trial.fell_at = Some(t);
                trial.left_course = true;
                break;
            }
            if o.pos[0] as f64 >= end_x {
                break;
            }
        }
        Ok(BagEpisode { trial, first_step: s0, switches: self.switches })
    }

    /// The controller's inputs for steps 0..=last, in order, for an in-process replay.
    pub fn replay_inputs(&self, last: u64) -> Result<Vec<StepInput>, String> {
        if self.inputs.is_empty() {
            return Err(if self.legacy_targets {
                "the bag's /joint_targets predate the command and policy fields: it cannot be replayed (its metrics can be scored without --replay)"
                    .into()
            } else {
                "the bag has no /joint_targets: record it to replay the run in-process".into()
            });
        }
        (0..=last).map(|k| self.inputs.get(&k).cloned().ok_or(format!("/joint_targets has no message for step {k}"))).collect()
    }
}
