//! `selector`: /terrain/estimate -> /selector/active_policy.
//!
//! The logic (class -> specialist, default-policy fallback, dwell time against
//! chatter) is `loco_policy::selector`; this node publishes a selection when it
//! changes and re-publishes it at 1 Hz, stamped with the robot's (sim) time.
//!
//! Estimates of the blind estimator (`source: proprioceptive`, with a probability per
//! class) go through `loco_policy::estimate::ClassFilter` first: probabilities smoothed
//! over `smoothing_s`, and a new class taken only when it leads the current one by
//! `hysteresis` (by default between the policies the classes select, their probabilities
//! summed: `filter_by: policy`; `filter_by: class` decides between the classes). The
//! privileged class is the truth, so it is taken as it comes (the
//! dwell applies to both). A blind estimate made while the robot does not walk (class
//! "unknown", `loco_policy::estimate::NOT_WALKING_CLASS_ID`) keeps the selection in force.
//! A blind class whose smoothed probability is under `min_confidence` is too unsure to
//! choose a specialist by: the default policy (the generalist) serves, published with
//! terrain "uncertain", until the estimate is sure again and the dwell has passed.
//!
//! A silent estimator (dead, stalled, disconnected) must not leave a specialist in charge
//! of ground it was not chosen for: when the robot's clock (the stamps of its
//! `/joint_states`) runs `estimate_timeout_s` past the last estimate, the default policy
//! (the generalist) takes over until estimates return. Robot time, not wall time, so a
//! paused lockstep simulation is not a lost estimate.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use loco_policy::estimate::{ClassFilter, FilterBy, NOT_WALKING_CLASS_ID};
use loco_policy::selector::Selector;
use loco_policy::Manifest;
use loco_ros::{log, qos, take_all, RosNode};
use loco_sim::TerrainClass;
use locomotion_msgs as m;
use serde::{Deserialize, Serialize};

const NODE: &str = "selector";
/// The `terrain` of a selection made because the blind estimate is too unsure.
const UNCERTAIN_TERRAIN: &str = "uncertain";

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
    /// Robot (sim) time without an estimate after which the default policy serves, s.
    estimate_timeout_s: f64,
    /// Proprioceptive estimates: smoothing time constant of the probabilities, s.
    smoothing_s: f64,
    /// Proprioceptive estimates: lead a new class needs over the current one (smoothed).
    hysteresis: f32,
    /// Proprioceptive estimates: smoothed probability the class needs for its policy (the
    /// manifest's `[selection]`, else its specialist) to serve; below it the default policy
    /// (the generalist) does. 0: always the class's.
    min_confidence: f32,
    /// Proprioceptive estimates: what the filter decides between: `policy` (the classes that
    /// select the same policy count as one, their probabilities summed:
    /// `ClassFilter::grouped_by_policy`) or `class`.
    filter_by: String,
    /// `manifest`: each class runs the policy the manifest's `[selection]` names (else its
    /// specialist); `specialists`: each class its specialist, the table ignored (the paper's
    /// selection).
    selection: String,
}

impl Default for Params {
    fn default() -> Self {
        Self {
            manifest: "policies/manifest.toml".into(),
            dwell_s: loco_policy::selector::DEFAULT_DWELL_S,
            republish_period_s: 1.0,
            estimate_timeout_s: 0.5,
            smoothing_s: loco_policy::estimate::DEFAULT_SMOOTHING_S,
            hysteresis: loco_policy::estimate::DEFAULT_HYSTERESIS,
            min_confidence: loco_policy::estimate::DEFAULT_MIN_CONFIDENCE,
            filter_by: loco_policy::estimate::DEFAULT_FILTER_BY.name().into(),
            selection: "manifest".into(),
        }
    }
}

fn main() {
    loco_ros::exit_on_error(NODE, run());
}

/// The `terrain` a selection is published and diagnosed with: its class, `uncertain` when
/// the blind estimate was too unsure, `unknown` when there is no estimate (or no selection).
fn terrain_label(sel: Option<&loco_policy::selector::Selection>) -> &'static str {
    match sel {
        Some(s) if s.uncertain => UNCERTAIN_TERRAIN,
        s => s.and_then(|s| s.terrain).map_or("unknown", |c| c.name()),
    }
}

fn run() -> Result<(), String> {
    let cli = Cli::parse_from(loco_ros::ros_args::init()?);
    let mut p: Params = loco_ros::params::load(cli.params.as_deref(), NODE)?;
    if let Some(mf) = cli.manifest {
        p.manifest = mf.display().to_string();
    }
    let path = loco_ros::params::repo_path(&p.manifest);
    for (name, v) in [("dwell_s", p.dwell_s), ("republish_period_s", p.republish_period_s), ("estimate_timeout_s", p.estimate_timeout_s)] {
        if !(v.is_finite() && (0.0..=3600.0).contains(&v)) || (name != "dwell_s" && v == 0.0) {
            return Err(format!("parameter {name} must be a duration in (0, 3600] s (dwell_s may be 0), got {v}"));
        }
    }
    let mut filter = ClassFilter::new(p.smoothing_s, p.hysteresis)
        .and_then(|f| f.with_min_confidence(p.min_confidence))
        .map_err(|e| format!("parameters smoothing_s / hysteresis / min_confidence: {e}"))?;
    let manifest = Manifest::load(&path).map_err(|e| e.to_string())?;
    let manifest = match p.selection.as_str() {
        "manifest" => manifest,
        "specialists" => manifest.specialists_only(),
        other => return Err(format!("parameter selection must be 'manifest' or 'specialists', got '{other}'")),
    };
    let by = FilterBy::parse(&p.filter_by).map_err(|e| format!("parameter filter_by: {e}"))?;
    filter = filter.deciding_by(by, &manifest);
    let names: Vec<String> = manifest.policies.iter().map(|p| format!("{} ({})", p.name, p.terrain)).collect();
    let table = manifest.selection_summary();
    let mut selector = Selector::new(manifest, p.dwell_s)?;
    let mut node = RosNode::new(NODE)?;
    let mut est = node.subscription::<m::TerrainEstimate>("/terrain/estimate", qos::reliable(10))?;
    // The robot's clock: the newest /joint_states stamp.
    let mut robot_clock = node.subscription::<m::JointState>("/joint_states", qos::best_effort(1))?;
    let mut waiter = loco_ros::Waiter::new()?;
    waiter.watch(&mut est)?;
    waiter.watch(&mut robot_clock)?;
    let out =
        node.publisher::<m::PolicySelection>("/selector/active_policy", qos::reliable(10).durability(qos::Durability::TransientLocal))?;
    log!(
        NODE,
        "policies: {}; selection ({}): {}; dwell {} s; estimate timeout {} s",
        names.join(", "),
        p.selection,
        table,
        p.dwell_s,
        p.estimate_timeout_s
    );
    let mut errors = 0;
    let mut last_pub = Instant::now();
    let mut last_stamp = m::Time::default();
    // Robot time of the last estimate (or of the first /joint_states seen, before any).
    let mut last_estimate_s: Option<f64> = None;
    // The newest estimate was a blind one made while the robot does not walk.
    let mut not_walking = false;
    let publish = |sel: &loco_policy::selector::Selection, stamp: m::Time| {
        let _ = out.publish(m::PolicySelection {
            header: m::Header { stamp, frame_id: String::new() },
            policy_name: sel.policy_name.clone(),
            policy_index: sel.policy_index as u32,
            terrain: terrain_label(Some(sel)).into(),
            fallback: sel.fallback,
            switch_count: sel.switch_count,
        });
    };
    let mut diagnostics = loco_ros::Diagnostics::new(&mut node)?;
    let stop = loco_ros::shutdown_flag()?;
    loop {
        if diagnostics.due() {
            let age = last_estimate_s.map(|t| last_stamp.as_secs() - t);
            let lost = selector.current().is_some_and(|c| c.terrain.is_none() && !c.uncertain);
            let (level, message) = match selector.current() {
                _ if lost => (loco_ros::Level::Warn, "no /terrain/estimate: the default policy serves".to_string()),
                Some(c) if c.uncertain => (loco_ros::Level::Ok, "the blind estimate is unsure: the default policy serves".to_string()),
                None if not_walking => {
                    (loco_ros::Level::Ok, "the robot stands: no blind estimate yet, the default policy serves".to_string())
                }
                None => (loco_ros::Level::Ok, "waiting for /terrain/estimate".to_string()),
                Some(c) if c.fallback => {
                    (loco_ros::Level::Ok, format!("no specialist for {}: default policy", c.terrain.map_or("?", |t| t.name())))
                }
                Some(_) => (loco_ros::Level::Ok, "selecting".to_string()),
            };
            let current = selector.current();
            diagnostics.publish(
                last_stamp,
                level,
                &message,
                &[
                    ("policy", current.map_or("none".into(), |c| c.policy_name.clone())),
                    ("terrain", terrain_label(current).into()),
                    ("switches", current.map_or(0, |c| c.switch_count).to_string()),
                    ("estimate_age_s", age.map_or("none yet".into(), |a| format!("{a:.2}"))),
                ],
            );
        }
        if stop.load(std::sync::atomic::Ordering::SeqCst) {
            loco_ros::linger(Duration::from_millis(500));
            return Ok(());
        }
        for js in take_all(&robot_clock, &mut errors) {
            let t = js.header.stamp.as_secs();
            // The first clock reading, or the clock went back (the simulator restarted):
            // the timeout counts from here.
            if last_estimate_s.is_none_or(|e| t < e) {
                last_estimate_s = Some(t);
            }
            last_stamp = js.header.stamp;
        }
        let msgs = take_all(&est, &mut errors);
        for e in &msgs {
            if e.source == "proprioceptive" && e.class_id == NOT_WALKING_CLASS_ID {
                // The robot does not walk: the estimate is alive but says nothing about the
                // ground. The selection in force (before any, the controller's default)
                // stays, and the filter is not fed the network's guess.
                last_stamp = e.header.stamp;
                last_estimate_s = Some(e.header.stamp.as_secs());
                not_walking = true;
                continue;
            }
            not_walking = false;
            // The class to select by; None: the blind estimate is too unsure to pick by.
            let class = if e.source == "proprioceptive" {
                match filter.update(&e.probabilities, e.header.stamp.as_secs()) {
                    Ok(c) => filter.confident().then_some(c),
                    Err(err) => {
                        log!(NODE, "ignored proprioceptive estimate: {err}");
                        continue;
                    }
                }
            } else {
                filter.reset();
                let Some(class) = TerrainClass::from_id(e.class_id) else {
                    log!(NODE, "ignored estimate with unknown class id {}", e.class_id);
                    continue;
                };
                Some(class)
            };
            last_stamp = e.header.stamp;
            last_estimate_s = Some(e.header.stamp.as_secs());
            let changed = match class {
                Some(class) => selector.update(class, e.header.stamp.as_secs()).cloned().inspect(|sel| {
                    log!(
                        NODE,
                        "terrain {} -> policy {}{} (switch {})",
                        class.name(),
                        sel.policy_name,
                        if sel.fallback { " (no policy for it: default policy)" } else { "" },
                        sel.switch_count
                    )
                }),
                None => selector.estimate_uncertain().cloned().inspect(|sel| {
                    let c = filter.current().expect("an unsure filter has a class");
                    log!(
                        NODE,
                        "blind estimate unsure ({} at {:.2}, under {}): policy {} (default) (switch {})",
                        c.name(),
                        filter.confidence().unwrap_or(0.0),
                        p.min_confidence,
                        sel.policy_name,
                        sel.switch_count
                    )
                }),
            };
            if let Some(sel) = changed {
                publish(&sel, e.header.stamp);
                last_pub = Instant::now();
            }
        }
        if last_estimate_s.is_some_and(|t| last_stamp.as_secs() - t > p.estimate_timeout_s) {
            if let Some(sel) = selector.estimate_lost().cloned() {
                log!(
                    NODE,
                    "no /terrain/estimate for {:.2} s of robot time: policy {} (default) until estimates return (switch {})",
                    last_stamp.as_secs() - last_estimate_s.unwrap_or(0.0),
                    sel.policy_name,
                    sel.switch_count
                );
                publish(&sel, last_stamp);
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
            waiter.wait(Duration::from_millis(100));
        }
    }
}
