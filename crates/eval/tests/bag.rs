//! `loco-eval bag` on crafted bags: known trajectories give known metrics, and
//! unreadable bags give errors that name the problem.

use std::path::{Path, PathBuf};
use std::process::Command;

use locomotion_msgs as m;
use serde::Serialize;

fn out_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cdr<T: Serialize>(msg: &T) -> Vec<u8> {
    let mut b = vec![0x00, 0x01, 0x00, 0x00];
    b.extend(cdr_encoding::to_vec::<T, byteorder::LittleEndian>(msg).unwrap());
    b
}

fn stamp(step: u64) -> m::Time {
    let ns = step * 20_000_000;
    m::Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
}

fn odom(step: u64, x: f64, vx: f64, tilted: bool) -> m::Odometry {
    odom_at(step, x, 0.0, vx, tilted)
}

fn odom_at(step: u64, x: f64, y: f64, vx: f64, tilted: bool) -> m::Odometry {
    let mut o = m::Odometry::default();
    o.header.stamp = stamp(step);
    o.pose.pose.position.x = x;
    o.pose.pose.position.y = y;
    o.pose.pose.position.z = 0.55;
    // Upright, or rolled 90 degrees (a fall).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    o.pose.pose.orientation =
        if tilted { m::Quaternion { x: s, y: 0.0, z: 0.0, w: s } } else { m::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
    o.twist.twist.linear.x = vx;
    o
}

/// A bag on the multi-terrain track (starts at x = 0.5): walking at `vx` from
/// step 1, commanded 1.0 m/s; tilted from step `fall` on.
fn write_bag(dir: &Path, vx: f64, steps: u64, fall: Option<u64>) {
    write_drifting_bag(dir, vx, 0.0, steps, fall)
}

/// As `write_bag`, drifting sideways at `vy` m/s from y = 0.
fn write_drifting_bag(dir: &Path, vx: f64, vy: f64, steps: u64, fall: Option<u64>) {
    let f = std::fs::File::create(dir.join("run_0.mcap")).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(f)).unwrap();
    let channel = |w: &mut mcap::Writer<_>, topic: &str, ty: &str| {
        let schema = m::schema_text(ty).unwrap();
        let sid = w.add_schema(ty, "ros2msg", schema.as_bytes()).unwrap();
        w.add_channel(sid, topic, "cdr", &Default::default()).unwrap()
    };
    let (co, cc) = (channel(&mut w, "/odom", "nav_msgs/msg/Odometry"), channel(&mut w, "/cmd_vel", "geometry_msgs/msg/Twist"));
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, data: Vec<u8>| {
        seq += 1;
        let h = mcap::records::MessageHeader { channel_id: ch, sequence: seq, log_time: t, publish_time: t };
        w.write_to_known_channel(&h, &data).unwrap();
    };
    let mut tw = m::Twist::default();
    tw.linear.x = 1.0;
    put(&mut w, cc, 0, cdr(&tw));
    for k in 0..=steps {
        let x = 0.5 + vx * k as f64 * 0.02;
        let y = vy * k as f64 * 0.02;
        put(&mut w, co, k * 20_000_000, cdr(&odom_at(k, x, y, if k == 0 { 0.0 } else { vx }, fall.is_some_and(|f| k >= f))));
    }
    w.finish().unwrap();
}

fn bag_json(dir: &Path) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(["bag", dir.to_str().unwrap(), "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn a_clean_run_to_the_finish_is_a_success() {
    // 0.9 m/s against 1.0 commanded, long enough to pass x = 65.5 m.
    let d = out_dir("bag_clean");
    write_bag(&d, 0.9, 3700, None);
    let v = bag_json(&d);
    let mm = &v["metrics"];
    assert_eq!(mm["success"], true, "{v}");
    assert!((mm["tracking_error"].as_f64().unwrap() - 0.1).abs() < 1e-6, "{v}");
    assert!(mm["fail_distance_m"].is_null());
    assert_eq!(v["vx_cmd"], 1.0);
}

#[test]
fn a_fall_counts_full_command_error_for_the_rest_of_the_course() {
    // Perfect tracking until the fall seen at step 500 (x = 10.5 m). Samples start
    // at step 1 (x = 0.52); the rest of the course to x = 65 at 1 m/s needs
    // round(64.48 / 0.02) = 3224 steps: error = (500 * 0 + 1 * (3224 - 500)) / 3224.
    let d = out_dir("bag_fall");
    write_bag(&d, 1.0, 800, Some(500));
    let v = bag_json(&d);
    let mm = &v["metrics"];
    assert_eq!(mm["success"], false);
    let fd = mm["fail_distance_m"].as_f64().unwrap();
    assert!((fd - 9.98).abs() < 1e-6, "{v}");
    let want = (3224.0 - 500.0) / 3224.0;
    assert!((mm["tracking_error"].as_f64().unwrap() - want).abs() < 1e-9, "{v} want {want}");
}

#[test]
fn walking_off_the_side_of_the_course_is_a_failure_where_the_base_crosses_the_edge() {
    // Upright all the way, 1 m/s forwards and 0.21 m/s sideways: the base centre crosses
    // the 4 m track's edge (y = 2) between steps 476 and 477 (y = 0.0042 k), beside the
    // terrain from then on. Walking on past the finish beside the course is no traversal.
    let d = out_dir("bag_off_course");
    write_drifting_bag(&d, 1.0, 0.21, 3400, None);
    let v = bag_json(&d);
    let mm = &v["metrics"];
    assert_eq!(mm["success"], false, "{v}");
    assert_eq!(mm["left_course"], true, "{v}");
    // It ends at the first sample past the edge, step 477: 476 steps of 2 cm after the
    // first sample (step 1).
    assert!((mm["fail_distance_m"].as_f64().unwrap() - 9.52).abs() < 1e-4, "{v}");
    // The same run on the course is a success.
    let d = out_dir("bag_on_course");
    write_drifting_bag(&d, 1.0, 0.0, 3400, None);
    assert_eq!(bag_json(&d)["metrics"]["left_course"], false);
    assert_eq!(bag_json(&d)["metrics"]["success"], true);
}

#[test]
fn unreadable_bags_are_clear_errors() {
    let run = |p: &Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(["bag", p.to_str().unwrap()]).output().unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    assert!(run(Path::new("/no/such/bag")).contains("/no/such/bag"));
    let empty = out_dir("bag_empty");
    assert!(run(&empty).contains("no .mcap files"));
    let corrupt = out_dir("bag_corrupt");
    std::fs::write(corrupt.join("run_0.mcap"), b"this is not an mcap file at all").unwrap();
    assert!(run(&corrupt).contains("not a readable MCAP file"), "{}", run(&corrupt));
    // A split cut short that is not the last one: corruption, an error naming it.
    let cut = out_dir("bag_cut_middle");
    write_bag(&cut, 1.0, 200, None);
    let bytes = std::fs::read(cut.join("run_0.mcap")).unwrap();
    std::fs::write(cut.join("run_0.mcap"), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(cut.join("run_1.mcap"), &bytes).unwrap();
    let e = run(&cut);
    assert!(e.contains("run_0.mcap") && e.contains("corrupt"), "{e}");
}

#[test]
fn a_last_split_cut_by_a_killed_recorder_is_read_up_to_the_cut() {
    // SIGKILL leaves the split being written without its footer (bag_recorder.rs); the
    // rest of the bag is complete. rosbags reads such a bag; so does `loco-eval bag`.
    let d = out_dir("bag_killed");
    write_bag(&d, 1.0, 800, Some(500));
    let bytes = std::fs::read(d.join("run_0.mcap")).unwrap();
    std::fs::write(d.join("run_0.mcap"), &bytes[..bytes.len() * 2 / 3]).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_loco-eval")).args(["bag", d.to_str().unwrap(), "--json"]).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("ends early") && stderr.contains("run_0.mcap"), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["truncated_file"].as_str().unwrap().ends_with("run_0.mcap"), "{v}");
    // Two thirds of the file: the fall at step 500 is still in it, the rest is not.
    let steps = v["messages"].as_u64().unwrap();
    assert!((400..790).contains(&steps), "{v}");
    assert_eq!(v["metrics"]["success"], false, "{v}");
}

/// `loco-eval view` on crafted bags: one without the robot is a clear error that writes
/// nothing; one with the robot and its frames but no ground is a page that says so.
#[test]
fn view_needs_the_robot_and_says_what_else_is_missing() {
    let view = |bag: &Path, out: &Path| {
        Command::new(env!("CARGO_BIN_EXE_loco-eval"))
            .args(["view", bag.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"])
            .output()
            .unwrap()
    };
    let d = out_dir("view_no_robot");
    write_bag(&d, 1.0, 50, None);
    let page = d.with_extension("html");
    let o = view(&d, &page);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no /robot_description"), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!page.exists());

    // The robot (the shipped URDF) and its base frame walking along x.
    let d = out_dir("view_robot");
    let f = std::fs::File::create(d.join("run_0.mcap")).unwrap();
    let mut w = mcap::Writer::new(std::io::BufWriter::new(f)).unwrap();
    let channel = |w: &mut mcap::Writer<_>, topic: &str, ty: &str| {
        let sid = w.add_schema(ty, "ros2msg", m::schema_text(ty).unwrap().as_bytes()).unwrap();
        w.add_channel(sid, topic, "cdr", &Default::default()).unwrap()
    };
    let (cd, ct, co) = (
        channel(&mut w, "/robot_description", "std_msgs/msg/String"),
        channel(&mut w, "/tf", "tf2_msgs/msg/TFMessage"),
        channel(&mut w, "/odom", "nav_msgs/msg/Odometry"),
    );
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, data: Vec<u8>| {
        seq += 1;
        w.write_to_known_channel(&mcap::records::MessageHeader { channel_id: ch, sequence: seq, log_time: t, publish_time: t }, &data)
            .unwrap();
    };
    let urdf = std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap();
    put(&mut w, cd, 0, cdr(&m::StringMsg { data: urdf }));
    for k in 0..100u64 {
        let x = 0.5 + 0.02 * k as f64;
        let tf = m::TransformStamped {
            header: m::Header { stamp: stamp(k), frame_id: "odom".into() },
            child_frame_id: "base_link".into(),
            transform: m::Transform {
                translation: m::Vector3 { x, y: 0.0, z: 0.55 },
                rotation: m::Quaternion { w: 1.0, ..Default::default() },
            },
        };
        put(&mut w, ct, k * 20_000_000, cdr(&m::TFMessage { transforms: vec![tf] }));
        put(&mut w, co, k * 20_000_000, cdr(&odom(k, x, 1.0, false)));
    }
    w.finish().unwrap();
    let page = d.with_extension("html");
    let o = view(&d, &page);
    let stderr = String::from_utf8_lossy(&o.stderr);
    if stderr.contains("built without three.js") {
        eprintln!("skipped: {stderr}");
        return;
    }
    assert!(o.status.success(), "{stderr}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["frames"], 100);
    let warnings = v["warnings"].to_string();
    for missing in ["/terrain/markers", "/joint_targets", "LF_HIP"] {
        assert!(warnings.contains(missing), "{missing} not named in {warnings}");
    }
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("three.js r171") && html.contains("\"base_link\""));
}
