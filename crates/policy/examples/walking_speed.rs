//! The measurement behind `loco_policy::estimate::MIN_WALKING_SPEED`: each shipped
//! policy stands for 1 s under a zero command on the track's flat start, then walks at
//! 0.5 and 1.0 m/s. Prints the base's planar speed while standing (steps 10-50, the
//! spawn's settling included) and while walking (from 3 s on), and the first step whose
//! window of the estimator's length counts as walking.
//!
//!   cargo run --release -p loco-policy --example walking_speed

use loco_policy::estimate::MIN_WALKING_SPEED;
use loco_policy::{drive::CourseRun, Command, Manifest};
use loco_sim::{RobotModel, Track};

fn main() {
    let manifest = Manifest::load(&loco_sim::repo_root().join("policies/manifest.toml")).expect("the shipped manifest");
    let window = manifest.estimator().map(|e| loco_policy::estimate::span(e.window, e.stride)).expect("an [estimator] entry");
    let model = std::sync::Arc::new(RobotModel::anymal_d().expect("the robot model"));
    let track = Track::multi_terrain().expect("the track");
    let max = |xs: &[f32]| xs.iter().cloned().fold(0.0f32, f32::max);
    let min = |xs: &[f32]| xs.iter().cloned().fold(f32::INFINITY, f32::min);
    println!("window {window} steps, walking when every frame >= {MIN_WALKING_SPEED} m/s; command from step 50");
    for entry in &manifest.policies {
        for vx in [0.5f32, 1.0] {
            let mut run = CourseRun::new(model.clone(), &track, &manifest, (0.0, 0.0), 3).expect("the robot on the track");
            let policy = manifest.index_of(&entry.name);
            let speed: Vec<f32> = (0..400)
                .map(|k| {
                    let s = run.step(policy, Command { vx: if k < 50 { 0.0 } else { vx }, wz: 0.0 }).expect("a step");
                    s.base_lin_vel[0].hypot(s.base_lin_vel[1])
                })
                .collect();
            let walking_from = (window..=speed.len()).find(|&k| min(&speed[k - window..k]) >= MIN_WALKING_SPEED);
            println!(
                "{:<16} vx {vx}: standing max {:.3} m/s, walking min {:.3} m/s, walking from step {walking_from:?}",
                entry.name,
                max(&speed[10..50]),
                min(&speed[150..])
            );
        }
    }
}
