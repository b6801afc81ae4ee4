//! The reward: the paper's Table as one data table, one row per term
//! (name, function, weight), Isaac-Lab style. The per-step reward is
//! `dt * sum_i weight_i * f_i(state)` (dt = 0.02 s, the convention of Isaac Lab and
//! legged_gym whose ANYmal weights the paper's Table reuses), so a weight reads as
//! "per second".
//!
//! Paper Table rows (weights unchanged): r_vx 1.0, r_wz 0.5, r_vyz -2.0, r_wxy -0.05,
//! r_tau -1e-5, r_qdd -2.5e-7, r_da -0.01, r_air 0.2, r_contact -1.0.
//!
//! Constants the paper does not give, named here:
//! - [`TRACKING_SIGMA2`] = 0.25 (Isaac Lab's `std = sqrt(0.25)`).
//! - r_air: the Table's plain count of feet in the air ([`RewardFn::FeetInAir`],
//!   variant `as_written`) and the standard air-time form ([`RewardFn::FeetAirTime`]:
//!   on each touchdown, `t_air - AIR_TIME_THRESHOLD`, only while the command is
//!   non-zero), used by the shipped `paper` table. Why: docs/training.md.
//! - A foot-slip penalty ([`RewardFn::FootSlip`], [`FOOT_SLIP_WEIGHT`]): the table
//!   has no term against loaded feet sliding, and the first policy skated.
//! - A held-up-leg penalty ([`RewardFn::FeetAirTooLong`]): with the slip penalty
//!   a policy learned to keep one foot in the air for good.
//! - A foot-clearance reward ([`RewardFn::FootClearance`], table `paper_foot_clearance`,
//!   opt-in): Isaac Lab's `foot_clearance_reward` (its Spot task) over the ground under
//!   each foot instead of z = 0: a swinging foot is paid for reaching a target height.
//! - A termination penalty ([`RewardFn::Termination`], weight -100 per second, i.e.
//!   -2 per fall): with the bare table the per-step reward under the initial action
//!   noise is negative and falling on purpose is optimal (measured on this
//!   simulator; docs/training.md).

use loco_policy::Command;
use loco_sim::spec::{NUM_JOINTS, NUM_LEGS, POLICY_DT};
use loco_sim::RobotState;
use serde::{Deserialize, Serialize};

/// exp(-err^2 / sigma^2) tracking kernels: sigma^2 (Isaac Lab's value).
pub const TRACKING_SIGMA2: f64 = 0.25;
/// Air time that a touchdown must exceed to earn reward, s. 0.5 s is legged_gym's
/// value for ANYmal; its reward rate grows with stride period, and 0.5 s only pays
/// for strides slower than 1 Hz, which is below the 1 touchdown/s gait we want at
/// 1 m/s. 0.25 s pays from 2 Hz strides down.
pub const AIR_TIME_THRESHOLD: f64 = 0.25;
/// Weight of the foot-slip penalty (per second, per m/s of slip summed over the
/// feet in contact). Without it the first flat run skated: at 1 m/s its feet slid
/// at 0.42 m/s while loaded (docs/training.md); Isaac Lab's `feet_slide` term is
/// the same idea.
pub const FOOT_SLIP_WEIGHT: f64 = -0.5;
/// A swing longer than this is a leg held up, s.
pub const MAX_AIR_TIME: f64 = 0.5;
/// Weight of the held-up-leg penalty (per second per foot). The slip penalty
/// alone trained a three-legged gait (one hind foot held up for good: it never
/// slips); this prices that at what tracking earns.
pub const FEET_AIR_TOO_LONG_WEIGHT: f64 = -1.0;
/// Below this command norm the air-time term is off (standing still is allowed).
pub const AIR_TIME_MIN_COMMAND: f64 = 0.1;
/// Foot clearance (table `paper_foot_clearance`): the swing height paid for, of the foot
/// centre above the ground under it, m (0.15: the sole 12 cm up, near the top of the
/// track's 14 cm box grid, where blind specialists stick at box edges); the kernel's
/// scale, m^2; how fast a foot's horizontal speed makes it count as swinging (tanh); the
/// weight, per second (Isaac Lab's Spot: 0.1 m, 0.05, 2.0, 0.5).
pub const FOOT_CLEARANCE_TARGET: f64 = 0.15;
pub const FOOT_CLEARANCE_STD: f64 = 0.05;
pub const FOOT_CLEARANCE_TANH_MULT: f64 = 2.0;
pub const FOOT_CLEARANCE_WEIGHT: f64 = 0.5;

/// Everything a reward term may read for one env and one policy step.
pub struct RewardInputs<'a> {
    pub state: &'a RobotState,
    pub command: Command,
    pub action: &'a [f32; NUM_JOINTS],
    pub prev_action: &'a [f32; NUM_JOINTS],
    /// The episode ended by a fall this step (not by time-out).
    pub terminated: bool,
}

/// The term functions. Each is a plain function of [`RewardInputs`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "fn", rename_all = "snake_case")]
pub enum RewardFn {
    /// exp(-(vx_cmd - vx)^2 / sigma2), base frame.
    TrackLinVelX { sigma2: f64 },
    /// exp(-(wz_cmd - wz)^2 / sigma2), base frame.
    TrackAngVelZ { sigma2: f64 },
    /// ||v_yz||^2, base frame.
    LinVelYz,
    /// ||w_xy||^2, base frame.
    AngVelXy,
    /// ||tau||^2.
    Torques,
    /// ||qdd||^2.
    JointAcc,
    /// ||a_t - a_{t-1}||^2.
    ActionRate,
    /// Number of feet in the air (the Table as written).
    FeetInAir,
    /// Sum over feet touching down this step of (t_air - threshold), while
    /// ||command|| > min_command.
    FeetAirTime { threshold: f64, min_command: f64 },
    /// Number of non-foot bodies in contact (force above threshold).
    NonFootContacts,
    /// Sum over feet in contact of the contact point's slip speed, m/s.
    FootSlip,
    /// Number of feet that have been in the air for longer than `max_air_s`.
    FeetAirTooLong { max_air_s: f64 },
    /// 1 on the step an episode ends by a fall.
    Termination,
    /// exp(-sum_l (h_l - target)^2 tanh(tanh_mult |v_xy,l|) / std): h_l the foot centre's
    /// height above the ground under it, v_xy,l its horizontal velocity, so that only
    /// swinging feet count (Isaac Lab's `foot_clearance_reward`, on terrain).
    FootClearance { target: f64, std: f64, tanh_mult: f64 },
}

impl RewardFn {
    pub fn eval(&self, x: &RewardInputs) -> f64 {
        let s = x.state;
        let sq = |v: f32| (v as f64) * (v as f64);
        match *self {
            RewardFn::TrackLinVelX { sigma2 } => (-sq(x.command.vx - s.base_lin_vel[0]) / sigma2).exp(),
            RewardFn::TrackAngVelZ { sigma2 } => (-sq(x.command.wz - s.base_ang_vel[2]) / sigma2).exp(),
            RewardFn::LinVelYz => sq(s.base_lin_vel[1]) + sq(s.base_lin_vel[2]),
            RewardFn::AngVelXy => sq(s.base_ang_vel[0]) + sq(s.base_ang_vel[1]),
            RewardFn::Torques => s.joint_torque.iter().map(|&t| sq(t)).sum(),
            RewardFn::JointAcc => s.joint_acc.iter().map(|&a| sq(a)).sum(),
            RewardFn::ActionRate => x.action.iter().zip(x.prev_action).map(|(a, b)| sq(a - b)).sum(),
            RewardFn::FeetInAir => s.foot_contact.iter().filter(|c| !**c).count() as f64,
            RewardFn::FeetAirTime { threshold, min_command } => {
                let cmd = (sq(x.command.vx) + sq(x.command.wz)).sqrt();
                if cmd <= min_command {
                    return 0.0;
                }
                (0..NUM_LEGS).filter(|&l| s.foot_first_contact[l]).map(|l| s.foot_last_air_time[l] as f64 - threshold).sum()
            }
            RewardFn::NonFootContacts => s.non_foot_contacts as f64,
            RewardFn::FeetAirTooLong { max_air_s } => s.foot_air_time.iter().filter(|&&t| t as f64 > max_air_s).count() as f64,
            RewardFn::FootSlip => (0..NUM_LEGS).filter(|&l| s.foot_contact[l]).map(|l| s.foot_slip_speed[l] as f64).sum(),
            RewardFn::FootClearance { target, std, tanh_mult } => {
                let sum: f64 = (0..NUM_LEGS)
                    .map(|l| {
                        let h = (s.foot_pos[l][2] - s.foot_ground_height[l]) as f64;
                        let speed = (sq(s.foot_vel[l][0]) + sq(s.foot_vel[l][1])).sqrt();
                        (h - target).powi(2) * (tanh_mult * speed).tanh()
                    })
                    .sum();
                (-sum / std).exp()
            }
            RewardFn::Termination => {
                if x.terminated {
                    1.0
                } else {
                    0.0
                }
            }
        }
    }
}

/// One row of the table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardTerm {
    pub name: String,
    pub weight: f64,
    #[serde(flatten)]
    pub func: RewardFn,
}

/// The reward table; variants change only the rows that differ.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardTable {
    pub terms: Vec<RewardTerm>,
}

fn row(name: &str, weight: f64, func: RewardFn) -> RewardTerm {
    RewardTerm { name: name.into(), weight, func }
}

impl RewardTable {
    /// The paper's Table exactly as written (r_air = count of feet in the air),
    /// plus the termination penalty.
    pub fn as_written() -> Self {
        Self {
            terms: vec![
                row("track_lin_vel_x", 1.0, RewardFn::TrackLinVelX { sigma2: TRACKING_SIGMA2 }),
                row("track_ang_vel_z", 0.5, RewardFn::TrackAngVelZ { sigma2: TRACKING_SIGMA2 }),
                row("lin_vel_yz", -2.0, RewardFn::LinVelYz),
                row("ang_vel_xy", -0.05, RewardFn::AngVelXy),
                row("torques", -1.0e-5, RewardFn::Torques),
                row("joint_acc", -2.5e-7, RewardFn::JointAcc),
                row("action_rate", -0.01, RewardFn::ActionRate),
                row("feet_air", 0.2, RewardFn::FeetInAir),
                row("non_foot_contact", -1.0, RewardFn::NonFootContacts),
                row("termination", -100.0, RewardFn::Termination),
            ],
        }
    }

    /// The shipped table: as written, with r_air in the standard air-time form and
    /// a foot-slip penalty and a held-up-leg penalty (documented fixes,
    /// docs/training.md).
    pub fn paper() -> Self {
        let mut t = Self::as_written();
        t.replace(row("feet_air", 0.2, RewardFn::FeetAirTime { threshold: AIR_TIME_THRESHOLD, min_command: AIR_TIME_MIN_COMMAND }));
        t.terms.push(row("foot_slip", FOOT_SLIP_WEIGHT, RewardFn::FootSlip));
        t.terms.push(row("feet_air_too_long", FEET_AIR_TOO_LONG_WEIGHT, RewardFn::FeetAirTooLong { max_air_s: MAX_AIR_TIME }));
        t
    }

    /// The shipped table plus the foot-clearance reward ([`RewardFn::FootClearance`]).
    pub fn paper_foot_clearance() -> Self {
        let mut t = Self::paper();
        let clearance =
            RewardFn::FootClearance { target: FOOT_CLEARANCE_TARGET, std: FOOT_CLEARANCE_STD, tanh_mult: FOOT_CLEARANCE_TANH_MULT };
        t.terms.push(row("foot_clearance", FOOT_CLEARANCE_WEIGHT, clearance));
        t
    }

    /// The table names a recipe's `rewards = "..."` and `--rewards` take.
    pub const NAMES: [&str; 3] = ["paper", "as_written", "paper_foot_clearance"];

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "as_written" => Some(Self::as_written()),
            "paper_foot_clearance" => Some(Self::paper_foot_clearance()),
            _ => None,
        }
    }

    /// Replace the row with the same name.
    pub fn replace(&mut self, term: RewardTerm) {
        let r = self.terms.iter_mut().find(|t| t.name == term.name).expect("replace: no row of that name");
        *r = term;
    }

    /// Per-term contributions `dt * weight * f` for one step, in table order.
    pub fn eval_terms(&self, x: &RewardInputs, out: &mut [f64]) -> f64 {
        let mut total = 0.0;
        for (o, t) in out.iter_mut().zip(&self.terms) {
            *o = POLICY_DT as f64 * t.weight * t.func.eval(x);
            total += *o;
        }
        total
    }

    pub fn names(&self) -> Vec<String> {
        self.terms.iter().map(|t| t.name.clone()).collect()
    }
}
