//! Every reward term against values computed by hand on a crafted state.

use loco_policy::Command;
use loco_sim::RobotState;
use loco_train::rewards::{RewardFn, RewardInputs, RewardTable, AIR_TIME_THRESHOLD, TRACKING_SIGMA2};

fn state() -> RobotState {
    let mut s =
        RobotState { base_lin_vel: [0.8, 0.1, -0.2], base_ang_vel: [0.3, -0.4, 0.25], joint_torque: [0.0; 12], ..Default::default() };
    s.joint_torque[0] = 10.0;
    s.joint_torque[5] = -20.0;
    s.joint_acc = [0.0; 12];
    s.joint_acc[2] = 100.0;
    s.joint_acc[11] = -300.0;
    s.foot_contact = [true, false, false, true];
    s.foot_first_contact = [true, false, false, true];
    s.foot_last_air_time = [0.40, 0.0, 0.0, 0.10];
    s.non_foot_contacts = 2;
    s
}

fn eval(f: RewardFn, cmd: Command, terminated: bool) -> f64 {
    let s = state();
    let mut a = [0.0f32; 12];
    a[0] = 0.5;
    a[1] = -0.25;
    let prev = [0.0f32; 12];
    f.eval(&RewardInputs { state: &s, command: cmd, action: &a, prev_action: &prev, terminated })
}

fn close(a: f64, b: f64) {
    assert!((a - b).abs() < 1e-6 * (1.0 + b.abs()), "{a} vs {b}");
}

#[test]
fn each_term_matches_hand_computation() {
    let cmd = Command { vx: 1.0, wz: 0.5 };
    close(eval(RewardFn::TrackLinVelX { sigma2: TRACKING_SIGMA2 }, cmd, false), (-(0.2f64.powi(2)) / 0.25).exp());
    close(eval(RewardFn::TrackAngVelZ { sigma2: TRACKING_SIGMA2 }, cmd, false), (-(0.25f64.powi(2)) / 0.25).exp());
    close(eval(RewardFn::LinVelYz, cmd, false), 0.01 + 0.04);
    close(eval(RewardFn::AngVelXy, cmd, false), 0.09 + 0.16);
    close(eval(RewardFn::Torques, cmd, false), 100.0 + 400.0);
    close(eval(RewardFn::JointAcc, cmd, false), 1e4 + 9e4);
    close(eval(RewardFn::ActionRate, cmd, false), 0.25 + 0.0625);
    // Table as written: feet in the air counted.
    close(eval(RewardFn::FeetInAir, cmd, false), 2.0);
    // Air-time form: two touchdowns, after 0.40 s and 0.10 s in the air.
    let air = RewardFn::FeetAirTime { threshold: AIR_TIME_THRESHOLD, min_command: 0.1 };
    close(eval(air.clone(), cmd, false), (0.40 - AIR_TIME_THRESHOLD) + (0.10 - AIR_TIME_THRESHOLD));
    // ... and off while standing still.
    close(eval(air, Command { vx: 0.05, wz: 0.0 }, false), 0.0);
    close(eval(RewardFn::NonFootContacts, cmd, false), 2.0);
    // Slip counted on the two feet in contact only (LF, RH).
    let mut st = state();
    st.foot_slip_speed = [0.3, 9.0, 9.0, 0.1];
    let a = [0.0f32; 12];
    let x = RewardInputs { state: &st, command: cmd, action: &a, prev_action: &a, terminated: false };
    close(RewardFn::FootSlip.eval(&x), 0.4);
    st.foot_air_time = [0.0, 0.7, 0.3, 2.0];
    let x = RewardInputs { state: &st, command: cmd, action: &a, prev_action: &a, terminated: false };
    close(RewardFn::FeetAirTooLong { max_air_s: 0.5 }.eval(&x), 2.0);
    close(eval(RewardFn::Termination, cmd, true), 1.0);
    close(eval(RewardFn::Termination, cmd, false), 0.0);
}

#[test]
fn table_holds_the_paper_weights_and_scales_by_dt() {
    let t = RewardTable::paper();
    let w: Vec<(&str, f64)> = t.terms.iter().map(|r| (r.name.as_str(), r.weight)).collect();
    assert_eq!(
        w,
        [
            ("track_lin_vel_x", 1.0),
            ("track_ang_vel_z", 0.5),
            ("lin_vel_yz", -2.0),
            ("ang_vel_xy", -0.05),
            ("torques", -1e-5),
            ("joint_acc", -2.5e-7),
            ("action_rate", -0.01),
            ("feet_air", 0.2),
            ("non_foot_contact", -1.0),
            ("termination", -100.0),
            ("foot_slip", -0.5),
            ("feet_air_too_long", -1.0),
        ]
    );
    // The as-written variant differs only in r_air (and lacks the slip penalty).
    let a = RewardTable::as_written();
    assert_eq!(a.terms.len() + 2, t.terms.len());
    let differing: Vec<&str> = t.terms.iter().zip(&a.terms).filter(|(x, y)| x != y).map(|(x, _)| x.name.as_str()).collect();
    assert_eq!(differing, ["feet_air"]);
    // Total = dt * sum(weight * f).
    let s = state();
    let act = [0.0f32; 12];
    let x = RewardInputs { state: &s, command: Command { vx: 1.0, wz: 0.5 }, action: &act, prev_action: &act, terminated: false };
    let mut parts = vec![0.0; t.terms.len()];
    let total = t.eval_terms(&x, &mut parts);
    let by_hand: f64 = t.terms.iter().map(|r| 0.02 * r.weight * r.func.eval(&x)).sum();
    close(total, by_hand);
    close(parts[2], 0.02 * -2.0 * 0.05);
}

/// Foot clearance: the swinging feet's height above the ground under them against the
/// target, weighted by how fast each moves horizontally; a standing foot does not count.
#[test]
fn foot_clearance_counts_swinging_feet_against_the_ground_under_them() {
    use loco_train::rewards::{FOOT_CLEARANCE_STD, FOOT_CLEARANCE_TANH_MULT, FOOT_CLEARANCE_TARGET};
    let f = RewardFn::FootClearance { target: FOOT_CLEARANCE_TARGET, std: FOOT_CLEARANCE_STD, tanh_mult: FOOT_CLEARANCE_TANH_MULT };
    let mut st = state();
    // LF swings 0.10 m above a 0.14 m box at 1 m/s; RF stands on the ground (no speed); LH
    // swings at the target height over the floor at 0.5 m/s; RH is still, in the air.
    st.foot_pos = [[0.4, 0.2, 0.24], [0.4, -0.2, 0.03], [-0.4, 0.2, 0.15], [-0.4, -0.2, 0.3]];
    st.foot_ground_height = [0.14, 0.0, 0.0, 0.0];
    st.foot_vel = [[0.6, 0.8, 0.0], [0.0, 0.0, 0.0], [0.3, 0.4, 0.2], [0.0, 0.0, 0.5]];
    let a = [0.0f32; 12];
    let x = RewardInputs { state: &st, command: Command { vx: 1.0, wz: 0.0 }, action: &a, prev_action: &a, terminated: false };
    let lf = (0.10f64 - FOOT_CLEARANCE_TARGET).powi(2) * (FOOT_CLEARANCE_TANH_MULT * 1.0).tanh();
    let lh = (0.15f64 - FOOT_CLEARANCE_TARGET).powi(2) * (FOOT_CLEARANCE_TANH_MULT * 0.5).tanh();
    close(f.eval(&x), (-(lf + lh) / FOOT_CLEARANCE_STD).exp());
    // Every foot at the target or still: the full reward.
    st.foot_pos[0][2] = 0.14 + FOOT_CLEARANCE_TARGET as f32;
    st.foot_vel[2] = [0.0; 3];
    let x = RewardInputs { state: &st, command: Command { vx: 1.0, wz: 0.0 }, action: &a, prev_action: &a, terminated: false };
    close(f.eval(&x), 1.0);
    // The table: the shipped one plus this row.
    let t = RewardTable::paper_foot_clearance();
    assert_eq!(t.terms.len(), RewardTable::paper().terms.len() + 1);
    assert_eq!(t.terms.last().unwrap().name, "foot_clearance");
    assert!(RewardTable::NAMES.iter().all(|n| RewardTable::by_name(n).is_some()));
}
