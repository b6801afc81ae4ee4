//! The observation contract (DESIGN.md, "Observation and action").
//!
//! Frame `o = [q - q_default (12), qdot (12), projected gravity (3),
//! base linear velocity in base frame (3), base angular velocity in base frame (3)]`;
//! policy input = 15 frames oldest first, then the command (vx, wz), then the
//! previous action: 15 * 33 + 2 + 12 = 509 values. No scaling here: the empirical
//! normalisation learned in training is baked into the ONNX graph.

use loco_sim::spec::{DEFAULT_JOINT_POS, NUM_JOINTS, NUM_LEGS};
use loco_sim::RobotState;

use crate::error::{PolicyError, PolicyResult};

pub const FRAME_DIM: usize = 33;
/// Where a frame's projected gravity, base linear velocity and base angular velocity
/// (3 values each, base frame) start; joint positions and velocities come first.
const GRAVITY_OFFSET: usize = 2 * NUM_JOINTS;
const BASE_LIN_VEL_OFFSET: usize = GRAVITY_OFFSET + 3;
const BASE_ANG_VEL_OFFSET: usize = BASE_LIN_VEL_OFFSET + 3;
pub const HISTORY_LEN: usize = 15;
pub const COMMAND_DIM: usize = 2;
pub const ACTION_DIM: usize = NUM_JOINTS;
/// Where the command (vx, wz) starts in a policy input: after the frames.
pub const COMMAND_OFFSET: usize = HISTORY_LEN * FRAME_DIM;
pub const OBS_DIM: usize = COMMAND_OFFSET + COMMAND_DIM + ACTION_DIM;
/// Layout identifier stored in the manifest; bump it when anything above changes.
pub const OBS_LAYOUT: &str = "anymal_d.proprio33.hist15.cmd2.act12.v1";
/// Layout identifier of one frame alone (the terrain estimator's input is a window of
/// frames, see [`FrameWindow`]); bump it when the frame changes.
pub const FRAME_LAYOUT: &str = "anymal_d.proprio33.v1";
/// The same frames followed by the measured joint torques (`FrameLayout::ProprioAndTorques`).
pub const FRAME_LAYOUT_WITH_TORQUES: &str = "anymal_d.proprio33.torque12.v1";
/// Frames, torques and the feet by forward kinematics (`FrameLayout::ProprioTorquesFeet`).
pub const FRAME_LAYOUT_WITH_TORQUES_AND_FEET: &str = "anymal_d.proprio33.torque12.feet12.v1";
/// Values of the feet in one step: x, y, z of each foot, canonical leg order.
pub const FEET_DIM: usize = 3 * NUM_LEGS;

/// What a terrain estimator reads of each policy step (the manifest's `frame_layout`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameLayout {
    /// The policy's 33 frame values ([`FRAME_LAYOUT`]). Input: `window` frames, oldest first.
    Proprio,
    /// Those and the 12 measured joint torques, Nm, canonical joint order
    /// ([`FRAME_LAYOUT_WITH_TORQUES`]; /joint_states `effort`). Input: `window` frames oldest
    /// first, then the `window` torque vectors of the same steps, oldest first.
    ProprioAndTorques,
    /// Those and the four feet's positions computed from the frame's joint positions by the
    /// robot's forward kinematics, in the base frame levelled by the frame's projected
    /// gravity ([`level_feet`]; [`FRAME_LAYOUT_WITH_TORQUES_AND_FEET`]). Input: the frames,
    /// the torques, then the `window` feet vectors ([`FEET_DIM`] each), each oldest first.
    /// What the ground under each stance foot is (a 6 cm box step, a 2 cm stone) shows
    /// in the feet's heights, which the joint angles hold only through the legs' geometry.
    ProprioTorquesFeet,
}

impl FrameLayout {
    pub const ALL: [FrameLayout; 3] = [FrameLayout::Proprio, FrameLayout::ProprioAndTorques, FrameLayout::ProprioTorquesFeet];

    pub fn name(self) -> &'static str {
        match self {
            FrameLayout::Proprio => FRAME_LAYOUT,
            FrameLayout::ProprioAndTorques => FRAME_LAYOUT_WITH_TORQUES,
            FrameLayout::ProprioTorquesFeet => FRAME_LAYOUT_WITH_TORQUES_AND_FEET,
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|l| l.name() == name)
    }

    /// Values per step of the input.
    pub fn step_dim(self) -> usize {
        match self {
            FrameLayout::Proprio => FRAME_DIM,
            FrameLayout::ProprioAndTorques => FRAME_DIM + NUM_JOINTS,
            FrameLayout::ProprioTorquesFeet => FRAME_DIM + NUM_JOINTS + FEET_DIM,
        }
    }

    pub fn reads_torques(self) -> bool {
        matches!(self, FrameLayout::ProprioAndTorques | FrameLayout::ProprioTorquesFeet)
    }

    /// Whether the input holds the feet by forward kinematics (computed from the frames, so
    /// the robot sends nothing more).
    pub fn reads_feet(self) -> bool {
        self == FrameLayout::ProprioTorquesFeet
    }
}

/// The feet of `frame` for [`FrameLayout::ProprioTorquesFeet`]: each foot sphere centre by
/// `model`'s forward kinematics from the joint positions, turned from the base frame into
/// the base frame levelled by the projected gravity (the shortest rotation taking it onto
/// -z: roll and pitch removed, heading kept), so z is each foot's height under the base
/// along gravity and the stance feet's differences are the ground's. Metres, x y z per leg.
pub fn level_feet(model: &loco_sim::RobotModel, frame: &ProprioFrame) -> [f32; FEET_DIM] {
    use rapier3d::math::{Rotation, Vector};
    let g = Vector::from_array(frame.projected_gravity);
    // A frame of no gravity (never a robot's) is taken as level.
    let level = if g.length() > 1e-3 { Rotation::from_rotation_arc(g.normalize(), -Vector::Z) } else { Rotation::IDENTITY };
    let feet = model.foot_positions_in_base(&frame.joint_pos);
    let mut out = [0.0; FEET_DIM];
    for (leg, p) in feet.iter().enumerate() {
        out[3 * leg..3 * leg + 3].copy_from_slice(&(level * *p).to_array());
    }
    out
}

/// Written as its name (as the manifest has it).
impl serde::Serialize for FrameLayout {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// One policy step as the terrain estimator senses it: the policy's frame and, where the
/// robot reports them, the measured joint torques (canonical order, Nm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensedFrame {
    pub proprio: ProprioFrame,
    pub joint_torque: Option<[f32; NUM_JOINTS]>,
}

impl SensedFrame {
    /// The simulator's state: frame and the torques applied over the last physics step.
    pub fn from_state(s: &RobotState) -> Self {
        Self { proprio: ProprioFrame::from_state(s), joint_torque: Some(s.joint_torque) }
    }
}

/// How far the robot is from its command in one policy input (raw, as the task or the
/// controller builds it): `[|vx_cmd - vx|, |wz_cmd - wz|]`, from the command and the newest
/// frame's base velocities (base frame). The tracking error the training logs report
/// (`loco-train`'s `vx_error` / `wz_error` columns, `loco_sim.tracking_errors` in Python).
pub fn tracking_errors(input: &[f32]) -> [f32; 2] {
    assert_eq!(input.len(), OBS_DIM, "a policy input has {OBS_DIM} values");
    let newest = (HISTORY_LEN - 1) * FRAME_DIM;
    let (vx, wz) = (input[newest + 27], input[newest + 32]);
    let command = command_of(input);
    [(command.vx - vx).abs(), (command.wz - wz).abs()]
}

/// The command of one policy input (raw, as the task or the controller builds it).
pub fn command_of(input: &[f32]) -> Command {
    Command { vx: input[COMMAND_OFFSET], wz: input[COMMAND_OFFSET + 1] }
}

/// Velocity command: forward speed vx [m/s] and yaw rate wz [rad/s].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Command {
    pub vx: f32,
    pub wz: f32,
}

/// One proprioceptive frame, from the simulator state or from ROS messages.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProprioFrame {
    pub joint_pos: [f32; NUM_JOINTS],
    pub joint_vel: [f32; NUM_JOINTS],
    pub projected_gravity: [f32; 3],
    pub base_lin_vel: [f32; 3],
    pub base_ang_vel: [f32; 3],
}

impl ProprioFrame {
    pub fn from_state(s: &RobotState) -> Self {
        Self {
            joint_pos: s.joint_pos,
            joint_vel: s.joint_vel,
            projected_gravity: s.projected_gravity,
            base_lin_vel: s.base_lin_vel,
            base_ang_vel: s.base_ang_vel,
        }
    }

    /// The 33 observation values of this frame.
    pub fn values(&self) -> [f32; FRAME_DIM] {
        let mut o = [0.0; FRAME_DIM];
        for j in 0..NUM_JOINTS {
            o[j] = self.joint_pos[j] - DEFAULT_JOINT_POS[j];
            o[NUM_JOINTS + j] = self.joint_vel[j];
        }
        o[GRAVITY_OFFSET..GRAVITY_OFFSET + 3].copy_from_slice(&self.projected_gravity);
        o[BASE_LIN_VEL_OFFSET..BASE_LIN_VEL_OFFSET + 3].copy_from_slice(&self.base_lin_vel);
        o[BASE_ANG_VEL_OFFSET..BASE_ANG_VEL_OFFSET + 3].copy_from_slice(&self.base_ang_vel);
        o
    }

    pub fn validate(&self) -> PolicyResult<()> {
        let v = self.values();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(PolicyError::InvalidObservation(format!("frame value {i} is {}", v[i])));
        }
        Ok(())
    }
}

/// The last `len` frames, oldest first. After a reset the whole window is filled with
/// the first frame (as Isaac Lab's history buffers do), so the first input looks like a
/// robot that has been standing still. The policy's history ([`ObservationHistory`]) is
/// one of 15 frames; the terrain estimator keeps its own, of its own length.
/// The window is generic in the width of what it holds: the policy's frames
/// ([`FRAME_DIM`], the default) or the estimator's joint torques ([`NUM_JOINTS`]).
#[derive(Clone, Debug)]
pub struct FrameWindow<const W: usize = FRAME_DIM> {
    frames: Vec<[f32; W]>,
    /// Index of the oldest frame.
    head: usize,
    started: bool,
}

impl<const W: usize> FrameWindow<W> {
    /// A window of `len` frames (at least one).
    pub fn new(len: usize) -> Self {
        assert!(len >= 1, "a frame window holds at least one frame");
        Self { frames: vec![[0.0; W]; len], head: 0, started: false }
    }

    /// Frames held.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Values written by [`Self::write`]: `len * W`.
    pub fn dim(&self) -> usize {
        self.frames.len() * W
    }

    /// Forget everything: the next `push` fills the whole window.
    pub fn reset(&mut self) {
        self.started = false;
        self.head = 0;
    }

    pub fn is_empty(&self) -> bool {
        !self.started
    }

    /// Append one step's values (the first fills the whole window).
    pub fn push_values(&mut self, v: &[f32; W]) {
        if !self.started {
            self.frames.iter_mut().for_each(|f| *f = *v);
            self.head = 0;
            self.started = true;
        } else {
            self.frames[self.head] = *v;
            self.head = (self.head + 1) % self.frames.len();
        }
    }

    /// Write the frames, oldest first, into `out` (`dim()` values).
    pub fn write(&self, out: &mut [f32]) {
        self.write_strided(1, out);
    }

    /// Frames [`Self::write_strided`] writes with `stride`: the newest and every
    /// `stride`-th one before it.
    pub fn strided_len(&self, stride: usize) -> usize {
        (self.frames.len() - 1) / stride.max(1) + 1
    }

    /// Write the newest frame and every `stride`-th one before it, oldest first, into
    /// `out` (`strided_len(stride) * W` values): a long horizon in a short input.
    pub fn write_strided(&self, stride: usize, out: &mut [f32]) {
        let stride = stride.max(1);
        let (n, m) = (self.frames.len(), self.strided_len(stride));
        assert_eq!(out.len(), m * W, "frame window buffer must hold {} values", m * W);
        for k in 0..m {
            // Age 0 is the newest frame, at position n - 1 from the oldest.
            let age = (m - 1 - k) * stride;
            let f = &self.frames[(self.head + n - 1 - age) % n];
            out[k * W..(k + 1) * W].copy_from_slice(f);
        }
    }
}

impl FrameWindow<FRAME_DIM> {
    pub fn push(&mut self, frame: &ProprioFrame) {
        self.push_values(&frame.values());
    }

    /// The slowest planar speed of the base over the frames held (the norm of its x-y
    /// velocity in the base frame, m/s); 0 before the first push.
    pub fn min_planar_speed(&self) -> f32 {
        if !self.started {
            return 0.0;
        }
        self.frames.iter().map(|f| f[BASE_LIN_VEL_OFFSET].hypot(f[BASE_LIN_VEL_OFFSET + 1])).fold(f32::INFINITY, f32::min)
    }
}

/// The policy's observation history: the last `HISTORY_LEN` frames.
#[derive(Clone, Debug)]
pub struct ObservationHistory(FrameWindow);

impl Default for ObservationHistory {
    fn default() -> Self {
        Self(FrameWindow::new(HISTORY_LEN))
    }
}

impl ObservationHistory {
    /// Forget everything: the next `push` fills the whole history.
    pub fn reset(&mut self) {
        self.0.reset();
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    pub fn push(&mut self, frame: &ProprioFrame) {
        self.0.push(frame);
    }

    /// Write the 509-value policy input into `out`.
    pub fn write_input(&self, command: Command, prev_action: &[f32; ACTION_DIM], out: &mut [f32]) {
        assert_eq!(out.len(), OBS_DIM, "policy input buffer must hold {OBS_DIM} values");
        let c = COMMAND_OFFSET;
        self.0.write(&mut out[..c]);
        out[c] = command.vx;
        out[c + 1] = command.wz;
        out[c + COMMAND_DIM..].copy_from_slice(prev_action);
    }

    pub fn input(&self, command: Command, prev_action: &[f32; ACTION_DIM]) -> Vec<f32> {
        let mut v = vec![0.0; OBS_DIM];
        self.write_input(command, prev_action, &mut v);
        v
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn min_planar_speed_is_the_slowest_frame_of_the_window() {
        let mut w = FrameWindow::new(3);
        assert_eq!(w.min_planar_speed(), 0.0, "nothing observed yet");
        let moving = |vx: f32, vy: f32| ProprioFrame {
            joint_pos: [0.0; NUM_JOINTS],
            joint_vel: [0.0; NUM_JOINTS],
            projected_gravity: [0.0, 0.0, -1.0],
            base_lin_vel: [vx, vy, 5.0],
            base_ang_vel: [0.0; 3],
        };
        w.push(&moving(3.0, 4.0));
        assert_eq!(w.min_planar_speed(), 5.0, "the first frame fills the window; z is not planar");
        w.push(&moving(0.6, 0.8));
        w.push(&moving(2.0, 0.0));
        assert_eq!(w.min_planar_speed(), 1.0);
        for _ in 0..3 {
            w.push(&moving(2.0, 0.0));
        }
        assert_eq!(w.min_planar_speed(), 2.0, "the slow frame left the window");
    }

    #[test]
    fn frame_layouts_round_trip_by_name_and_a_torque_window_writes_like_a_frame_window() {
        for l in FrameLayout::ALL {
            assert_eq!(FrameLayout::from_name(l.name()), Some(l));
        }
        assert_eq!(FrameLayout::from_name("anymal_d.proprio33"), None);
        let dims = FrameLayout::ALL.map(|l| l.step_dim());
        assert_eq!(dims, [33, 45, 57]);
        assert_eq!(FrameLayout::ALL.map(|l| (l.reads_torques(), l.reads_feet())), [(false, false), (true, false), (true, true)]);
        // Five steps kept, every second one written, oldest first.
        let mut t = FrameWindow::<NUM_JOINTS>::new(5);
        t.push_values(&[1.0; NUM_JOINTS]);
        for k in 2..=6 {
            t.push_values(&[k as f32; NUM_JOINTS]);
        }
        let mut out = vec![0.0; t.strided_len(2) * NUM_JOINTS];
        t.write_strided(2, &mut out);
        let firsts: Vec<f32> = out.chunks(NUM_JOINTS).map(|c| c[0]).collect();
        assert_eq!(firsts, [2.0, 4.0, 6.0]);
    }

    #[test]
    fn level_feet_are_the_feet_under_the_base_along_gravity() {
        // The robot spawned with its base rolled, pitched and turned: the levelled feet's z is
        // each foot's world height less the base's, and the feet keep their horizontal
        // distances (the levelled frame is the world's up to a turn about z).
        use loco_sim::robot::Robot;
        use loco_sim::{ActuatorConfig, RobotModel};
        use rapier3d::math::{Pose, Rotation, Vector};
        use rapier3d::prelude::PhysicsWorld;
        let model = std::sync::Arc::new(RobotModel::anymal_d().unwrap());
        for k in 0..5 {
            let q: [f32; NUM_JOINTS] = std::array::from_fn(|j| DEFAULT_JOINT_POS[j] + 0.15 * ((j + 2 * k) % 5) as f32 - 0.3);
            let rotation = Rotation::from_axis_angle(Vector::Z, 0.7 * k as f32)
                * Rotation::from_axis_angle(Vector::Y, 0.08 * k as f32 - 0.15)
                * Rotation::from_axis_angle(Vector::X, 0.2 - 0.06 * k as f32);
            let base = Pose::from_parts(Vector::new(1.0, 2.0, 0.6), rotation);
            let mut world = PhysicsWorld::new();
            let robot = Robot::spawn(&mut world, model.clone(), base, &q, 0.0, &ActuatorConfig::default());
            let world_feet = robot.foot_positions(&world);
            let mut f = frame(0.0);
            f.joint_pos = q;
            f.projected_gravity = (rotation.inverse() * -Vector::Z).to_array();
            let level = level_feet(&model, &f);
            let foot = |leg: usize| Vector::new(level[3 * leg], level[3 * leg + 1], level[3 * leg + 2]);
            for a in 0..NUM_LEGS {
                assert!((foot(a).z - (world_feet[a].z - 0.6)).abs() < 1e-4, "config {k} leg {a}: {:?} vs {:?}", foot(a), world_feet[a]);
                for b in 0..a {
                    let (l, w) = (foot(a) - foot(b), world_feet[a] - world_feet[b]);
                    assert!((l.x.hypot(l.y) - w.x.hypot(w.y)).abs() < 1e-4, "config {k} legs {a} {b}");
                }
            }
        }
    }

    /// A frame whose every value moves with `x` (upright), for the tests of this crate.
    pub(crate) fn frame(x: f32) -> ProprioFrame {
        ProprioFrame {
            joint_pos: std::array::from_fn(|j| DEFAULT_JOINT_POS[j] + x),
            joint_vel: [x; NUM_JOINTS],
            projected_gravity: [0.0, 0.0, -1.0],
            base_lin_vel: [x, 0.0, 0.0],
            base_ang_vel: [0.0, 0.0, x],
        }
    }

    #[test]
    fn tracking_errors_compare_the_command_with_the_newest_frame() {
        let mut h = ObservationHistory::default();
        let mut old = frame(0.0);
        old.base_lin_vel = [9.0, 0.0, 0.0];
        h.push(&old);
        let mut newest = frame(0.0);
        newest.base_lin_vel = [0.75, 0.1, 0.0];
        newest.base_ang_vel = [0.0, 0.0, -0.5];
        h.push(&newest);
        let input = h.input(Command { vx: 1.0, wz: 0.25 }, &[0.0; ACTION_DIM]);
        assert_eq!(tracking_errors(&input), [0.25, 0.75]);
    }

    #[test]
    fn layout_is_509_oldest_first() {
        assert_eq!(OBS_DIM, 509);
        let mut h = ObservationHistory::default();
        h.push(&frame(1.0));
        let v = h.input(Command { vx: 0.7, wz: -0.2 }, &[0.5; 12]);
        // Filled with the first frame.
        for k in 0..HISTORY_LEN {
            assert_eq!(v[k * FRAME_DIM], 1.0);
        }
        for i in 2..=16 {
            h.push(&frame(i as f32));
        }
        let v = h.input(Command { vx: 0.7, wz: -0.2 }, &[0.5; 12]);
        // Frames 2..16 pushed after 1: history holds 2..16, oldest first.
        for k in 0..HISTORY_LEN {
            assert!((v[k * FRAME_DIM] - (k + 2) as f32).abs() < 1e-5, "frame {k}: {}", v[k * FRAME_DIM]);
            assert_eq!(v[k * FRAME_DIM + 26], -1.0);
            assert_eq!(v[k * FRAME_DIM + 27], (k + 2) as f32);
        }
        assert_eq!(v[495], 0.7);
        assert_eq!(v[496], -0.2);
        assert!(v[497..].iter().all(|&a| a == 0.5));
    }

    #[test]
    fn a_frame_window_of_any_length_is_oldest_first_and_the_history_is_one_of_15() {
        let mut w = FrameWindow::new(4);
        assert!(w.is_empty());
        w.push(&frame(1.0));
        let mut out = vec![0.0; w.dim()];
        w.write(&mut out);
        assert!((0..4).all(|k| out[k * FRAME_DIM] == 1.0));
        for i in 2..=6 {
            w.push(&frame(i as f32));
        }
        w.write(&mut out);
        assert_eq!((0..4).map(|k| out[k * FRAME_DIM]).collect::<Vec<_>>(), [3.0, 4.0, 5.0, 6.0]);
        // Every second frame of a window of 7: the newest and 2 and 4 and 6 steps back.
        let mut long = FrameWindow::new(7);
        for i in 1..=10 {
            long.push(&frame(i as f32));
        }
        let mut strided = vec![0.0; long.strided_len(2) * FRAME_DIM];
        long.write_strided(2, &mut strided);
        assert_eq!((0..4).map(|k| strided[k * FRAME_DIM]).collect::<Vec<_>>(), [4.0, 6.0, 8.0, 10.0]);
        w.reset();
        w.push(&frame(9.0));
        w.write(&mut out);
        assert!((0..4).all(|k| out[k * FRAME_DIM] == 9.0));
        // The policy's history is the first 495 values of its input.
        let mut h = ObservationHistory::default();
        let mut w = FrameWindow::new(HISTORY_LEN);
        for i in 0..20 {
            h.push(&frame(i as f32 * 0.1));
            w.push(&frame(i as f32 * 0.1));
        }
        let mut out = vec![0.0; w.dim()];
        w.write(&mut out);
        assert_eq!(&h.input(Command::default(), &[0.0; 12])[..HISTORY_LEN * FRAME_DIM], &out[..]);
    }

    #[test]
    fn non_finite_frame_is_rejected() {
        let mut f = frame(0.0);
        f.joint_vel[3] = f32::NAN;
        assert!(f.validate().unwrap_err().to_string().contains("frame value 15"));
    }
}
