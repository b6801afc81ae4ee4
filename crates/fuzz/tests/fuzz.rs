//! The fuzz targets (crates/fuzz/src/lib.rs has the mutation strategy and the budget).
//! Each property: the parser returns, with a value or an error; a panic fails the test and
//! proptest shrinks the input that caused it.
use std::path::{Path, PathBuf};

use byteorder::{BigEndian, LittleEndian};
use loco_fuzz::{config, mutated, mutated_text};
use locomotion_msgs::{self as m, RosMessage};
use proptest::prelude::*;
use ros2_client::dds::rustdds::no_key::DeserializerAdapter;
use ros2_client::dds::rustdds::{CDRDeserializerAdapter, RepresentationIdentifier};
use serde::de::DeserializeOwned;
use serde::Serialize;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("loco-fuzz-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cdr<M: Serialize>(msg: &M) -> Vec<u8> {
    cdr_encoding::to_vec::<M, LittleEndian>(msg).unwrap()
}

/// A message as each of the stack's decoders sees it: the DDS subscription (RustDDS's CDR
/// adapter, both byte orders) and the bag reader (cdr_encoding). Returns the LE decode.
fn decode_all<M: DeserializeOwned + RosMessage>(bytes: &[u8]) -> Option<M> {
    let _ = CDRDeserializerAdapter::<M>::from_bytes(bytes, RepresentationIdentifier::CDR_BE);
    let _ = cdr_encoding::from_bytes::<M, BigEndian>(bytes);
    let _ = cdr_encoding::from_bytes::<M, LittleEndian>(bytes);
    CDRDeserializerAdapter::<M>::from_bytes(bytes, RepresentationIdentifier::CDR_LE).ok()
}

fn joint_state() -> m::JointState {
    m::JointState {
        header: m::Header { stamp: m::Time { sec: 3, nanosec: 20_000_000 }, frame_id: "base".into() },
        name: loco_sim::spec::JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        position: loco_sim::spec::DEFAULT_JOINT_POS.iter().map(|&v| v as f64).collect(),
        velocity: vec![0.1; 12],
        effort: vec![1.0; 12],
    }
}

fn imu() -> m::Imu {
    m::Imu { orientation: m::Quaternion { w: 1.0, ..Default::default() }, ..Default::default() }
}

fn odom() -> m::Odometry {
    let mut o = m::Odometry::default();
    o.pose.pose.orientation.w = 1.0;
    o.pose.pose.position.z = 0.55;
    o
}

proptest! {
    #![proptest_config(config())]

    /// The robot state the controller subscribes, decoded and then turned into the policy's
    /// observation frame (`loco_ros::robot_state`, the controller's and the terrain estimator's checks: lengths, names, finiteness).
    #[test]
    fn controller_state_messages(js in mutated(vec![cdr(&joint_state())], 400), im in mutated(vec![cdr(&imu())], 400), od in mutated(vec![cdr(&odom())], 800)) {
        let (js, im, od) = (decode_all::<m::JointState>(&js), decode_all::<m::Imu>(&im), decode_all::<m::Odometry>(&od));
        if let Some(js) = &js {
            let _ = loco_ros::robot_state::joints_canonical(js);
            if let (Some(im), Some(od)) = (&im, &od) {
                if let Ok(f) = loco_ros::robot_state::frame(js, im, od) {
                    let _ = f.validate();
                }
            }
        }
    }

    /// Every other type a node subscribes or a bag carries.
    #[test]
    fn every_other_subscribed_type(bytes in mutated(vec![
        cdr(&m::Twist { linear: m::Vector3 { x: 0.8, ..Default::default() }, ..Default::default() }),
        cdr(&m::TerrainEstimate { terrain: "waves".into(), class_id: 2, probabilities: vec![0.0, 0.0, 1.0, 0.0, 0.0], source: "privileged".into(), ..Default::default() }),
        cdr(&m::PolicySelection { policy_name: "flat".into(), terrain: "flat".into(), ..Default::default() }),
        cdr(&m::JointTargets { name: vec!["LF_HAA".into(); 12], position: vec![0.0; 12], kp: vec![80.0; 12], kd: vec![2.0; 12], policy_name: "flat".into(), ..Default::default() }),
        cdr(&m::StringMsg { data: "3".into() }),
        cdr(&m::Clock { clock: m::Time { sec: 1, nanosec: 5 } }),
        cdr(&m::TFMessage { transforms: vec![m::TransformStamped::default(); 3] }),
        cdr(&m::DiagnosticArray { status: vec![m::DiagnosticStatus { name: "/controller".into(), values: vec![m::KeyValue::default(); 4], ..Default::default() }], ..Default::default() }),
    ], 600)) {
        let _ = decode_all::<m::Twist>(&bytes);
        let _ = decode_all::<m::TerrainEstimate>(&bytes);
        let _ = decode_all::<m::PolicySelection>(&bytes);
        let _ = decode_all::<m::JointTargets>(&bytes);
        let _ = decode_all::<m::StringMsg>(&bytes);
        let _ = decode_all::<m::Clock>(&bytes);
        let _ = decode_all::<m::TFMessage>(&bytes);
        let _ = decode_all::<m::DiagnosticArray>(&bytes);
    }
}

/// A small valid bag: /odom walking forward, /cmd_vel, /joint_targets, /selector/active_policy.
fn bag_bytes() -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    {
        let mut w = mcap::Writer::new(&mut out).unwrap();
        let channel = |w: &mut mcap::Writer<_>, topic: &str, ty: &str| {
            let sid = w.add_schema(ty, "ros2msg", m::schema_text(ty).unwrap().as_bytes()).unwrap();
            w.add_channel(sid, topic, "cdr", &Default::default()).unwrap()
        };
        let co = channel(&mut w, "/odom", m::Odometry::TYPE_NAME);
        let cc = channel(&mut w, "/cmd_vel", m::Twist::TYPE_NAME);
        let ct = channel(&mut w, "/joint_targets", m::JointTargets::TYPE_NAME);
        let cs = channel(&mut w, "/selector/active_policy", m::PolicySelection::TYPE_NAME);
        let mut seq = 0;
        let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, body: Vec<u8>| {
            seq += 1;
            let mut data = vec![0x00, 0x01, 0x00, 0x00];
            data.extend(body);
            w.write_to_known_channel(&mcap::records::MessageHeader { channel_id: ch, sequence: seq, log_time: t, publish_time: t }, &data)
                .unwrap();
        };
        let tw = m::Twist { linear: m::Vector3 { x: 1.0, ..Default::default() }, ..Default::default() };
        put(&mut w, cc, 0, cdr(&tw));
        put(
            &mut w,
            cs,
            0,
            cdr(&m::PolicySelection { policy_name: "flat".into(), terrain: "flat".into(), switch_count: 1, ..Default::default() }),
        );
        for k in 0..30u64 {
            let mut o = odom();
            o.header.stamp = m::Time::from_secs(k as f64 * 0.02);
            o.pose.pose.position.x = 0.5 + 0.02 * k as f64;
            o.twist.twist.linear.x = 1.0;
            put(&mut w, co, k * 20_000_000, cdr(&o));
            let jt =
                m::JointTargets { step: k, command_vx: 1.0, policy_name: "flat".into(), position: vec![0.0; 12], ..Default::default() };
            put(&mut w, ct, k * 20_000_000, cdr(&jt));
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

fn read_bag_file(dir: &Path, bytes: &[u8], track: &loco_sim::Track) {
    std::fs::write(dir.join("fuzz_0.mcap"), bytes).unwrap();
    if let Ok(run) = loco_eval::bag::read_bag(dir) {
        let _ = run.commanded_vx();
        if let Ok(ep) = run.episode(track) {
            let last = ep.first_step + ep.trial.samples.len() as u64;
            let _ = run.replay_inputs(last.saturating_sub(1));
        }
    }
}

#[test]
fn the_seed_bag_reads() {
    // The seed is what the mutations start from: it must read, or they test only errors.
    let dir = scratch("bag_seed");
    std::fs::write(dir.join("fuzz_0.mcap"), bag_bytes()).unwrap();
    let run = loco_eval::bag::read_bag(&dir).unwrap();
    assert_eq!((run.odom.len(), run.inputs.len(), run.switches), (30, 30, 1));
}

proptest! {
    #![proptest_config(config())]

    /// `loco-eval bag`'s reader on mutated bags (MCAP records, CDR payloads, stamps).
    #[test]
    fn mcap_bags(bytes in mutated(vec![bag_bytes()], 4096)) {
        let track = loco_sim::Track::multi_terrain().unwrap();
        read_bag_file(&scratch("bag"), &bytes, &track);
    }

    /// Policy manifests: parse, validate, and use every entry's command range.
    #[test]
    fn policy_manifests(text in mutated_text(std::fs::read_to_string(loco_sim::repo_root().join("policies/manifest.toml")).unwrap()), vx in any::<f32>(), wz in any::<f32>()) {
        let dir = scratch("manifest");
        std::fs::write(dir.join("manifest.toml"), &text).unwrap();
        if let Ok(mf) = loco_policy::Manifest::load(&dir.join("manifest.toml")) {
            let contract = loco_policy::Contract::current(&loco_sim::ActuatorConfig::default());
            for e in &mf.policies {
                let (a, b) = e.clamp_command(vx, wz);
                prop_assert!(!(vx.is_finite() && wz.is_finite()) || (a.is_finite() && b.is_finite()), "{} clamps ({vx}, {wz}) to ({a}, {b})", e.name);
                let _ = contract.differences(e);
            }
        }
    }

    /// Track files: parse, validate, and build the ground the simulator would.
    #[test]
    fn track_toml(text in mutated_text(std::fs::read_to_string(loco_sim::track::default_track_path()).unwrap())) {
        if let Ok(t) = loco_sim::Track::from_toml_str(&text, Path::new("fuzz.toml")) {
            let _ = t.terrain();
            let _ = t.segment_at(t.length() * 0.5);
        }
    }

    /// URDF text: the loader's shape checks (joints, feet, masses) on mutated XML.
    #[test]
    fn urdf_text(text in mutated_text(std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap())) {
        let _ = loco_sim::RobotModel::from_urdf_str(&text);
    }
}
