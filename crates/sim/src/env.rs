//! One simulated robot on one ground: reset by seed, step by PD targets, full state.

use std::sync::Arc;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

use crate::actuator::ActuatorConfig;
use crate::error::{SimError, SimResult};
use crate::ground::build_ground;
use crate::physics::SolverSettings;
use crate::robot::Robot;
use crate::spec::{DECIMATION, DEFAULT_JOINT_POS, GRAVITY, NOMINAL_BASE_HEIGHT, NUM_JOINTS, NUM_LEGS, PHYSICS_DT, POLICY_DT};
use crate::terrain::{Crossings, Range, Terrain, TerrainClass, TerrainParams, TerrainRanges};
use crate::urdf_model::RobotModel;

/// Everything fixed for the lifetime of an env.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EnvConfig {
    pub actuator: ActuatorConfig,
    pub solver: SolverSettings,
    /// A collider is "in contact" when the solver's normal force on it exceeds this, N.
    /// Decided by force, not by rapier's active-contact flag, which is already true
    /// within the prediction distance (a foot hovering 2 cm up counted as standing).
    pub contact_force_threshold: f32,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self { actuator: ActuatorConfig::default(), solver: SolverSettings::fast(), contact_force_threshold: 1.0 }
    }
}

/// Where the robot goes on reset.
#[derive(Clone, Debug)]
pub enum Scenario {
    /// The same ground every reset (a track, or one fixed patch); spawn at (x, y, yaw).
    Fixed { terrain: Arc<Terrain>, spawn: [f32; 3] },
    /// Training: every reset samples a patch. `class: None` samples c ~ Cat(alpha)
    /// (the generalist); `Some(c)` trains a specialist on class c. theta_c and the
    /// friction come from `ranges`; the added base mass is uniform in `added_mass`;
    /// `crossings` starts a share of episodes on a stripe of another class.
    Randomized { ranges: TerrainRanges, class: Option<TerrainClass>, patch_size: f32, added_mass: Range, crossings: Crossings },
}

impl Scenario {
    /// A fixed square patch of one class at the given parameters, spawn at the origin.
    pub fn patch(params: TerrainParams, size: f32, seed: u64) -> SimResult<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ok(Scenario::Fixed { terrain: Arc::new(Terrain::patch(&params, size, &mut rng)?), spawn: [0.0, 0.0, 0.0] })
    }

    pub fn track(track: &crate::track::Track) -> Self {
        Scenario::Fixed { terrain: Arc::new(track.terrain()), spawn: [track.start_x() + 0.5, 0.0, 0.0] }
    }
}

/// A fall judged from the base pose alone: tilted past 60 degrees, or the base
/// within 0.2 m of the ground under it. Evaluation uses this (not the base-contact
/// flag) so that a recorded bag (/odom + the track) and an in-process run judge a
/// fall at the same step.
pub fn pose_fallen(base_quat: [f32; 4], base_z: f32, ground_z: f32) -> bool {
    projected_gravity(base_quat)[2] > -0.5 || base_z - ground_z < 0.2
}

/// Gravity direction in the base frame from the base orientation quaternion
/// `[x, y, z, w]`. The simulator's state and the controller node (which gets the
/// quaternion from /imu) both call this, so their observations are bit-identical.
pub fn projected_gravity(base_quat: [f32; 4]) -> [f32; 3] {
    to_base_frame(base_quat, [0.0, 0.0, -1.0])
}

/// The heading (yaw about world z) of a base quaternion `[x, y, z, w]`, rad: what the track's
/// heading controller, the look-ahead selector and the privileged critic read.
pub fn yaw_of(base_quat: [f32; 4]) -> f64 {
    let [x, y, z, w] = base_quat.map(|v| v as f64);
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// A world-frame vector in the base frame, `R^T v`, from the base quaternion `[x, y, z, w]`.
pub fn to_base_frame(base_quat: [f32; 4], v: [f32; 3]) -> [f32; 3] {
    (Rotation::from_array(base_quat).inverse() * Vector::from_array(v)).to_array()
}

/// Full per-robot state after a policy step (all vectors in SI units).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RobotState {
    /// Simulated time since reset, s.
    pub time: f32,
    /// Policy steps since reset.
    pub step: u64,
    pub joint_pos: [f32; NUM_JOINTS],
    pub joint_vel: [f32; NUM_JOINTS],
    /// Finite difference over the last physics step, rad/s^2.
    pub joint_acc: [f32; NUM_JOINTS],
    /// Torque applied over the last physics step, Nm.
    pub joint_torque: [f32; NUM_JOINTS],
    pub base_pos: [f32; 3],
    /// Orientation quaternion (x, y, z, w), base to world.
    pub base_quat: [f32; 4],
    pub base_lin_vel_world: [f32; 3],
    /// Base-frame linear velocity of the base origin.
    pub base_lin_vel: [f32; 3],
    /// Base-frame angular velocity.
    pub base_ang_vel: [f32; 3],
    /// Gravity direction (unit) in the base frame; (0, 0, -1) upright.
    pub projected_gravity: [f32; 3],
    pub foot_pos: [[f32; 3]; NUM_LEGS],
    pub foot_vel: [[f32; 3]; NUM_LEGS],
    /// Horizontal speed of each foot's lowest point (slip while in contact), m/s.
    pub foot_slip_speed: [f32; NUM_LEGS],
    /// Largest normal contact force on each foot during the last policy step, N.
    pub foot_force: [f32; NUM_LEGS],
    /// Largest tangential (friction) contact force on each foot during the step, N.
    pub foot_friction_force: [f32; NUM_LEGS],
    pub foot_contact: [bool; NUM_LEGS],
    /// The foot touched down during this step (was in the air before).
    pub foot_first_contact: [bool; NUM_LEGS],
    /// Time in the air so far (0 while in contact), s.
    pub foot_air_time: [f32; NUM_LEGS],
    /// Time in contact so far (0 while in the air), s.
    pub foot_contact_time: [f32; NUM_LEGS],
    /// Duration of the swing that ended with the last touchdown, s.
    pub foot_last_air_time: [f32; NUM_LEGS],
    /// Colliders other than feet touching the ground (knees, shanks, thighs, base).
    pub non_foot_contacts: u32,
    pub base_contact: bool,
    pub terrain_class: TerrainClass,
    pub ground_height: f32,
    /// The ground's height under each foot centre (the analytic terrain), m: a foot's
    /// clearance is `foot_pos[l][2] - foot_ground_height[l]` minus its radius.
    #[serde(default)]
    pub foot_ground_height: [f32; NUM_LEGS],
}

impl RobotState {
    /// Base on the ground, or tilted past 60 degrees, or below the ground.
    pub fn fallen(&self) -> bool {
        self.base_contact || self.pose_fallen()
    }
    /// The part of [`fallen`](Self::fallen) a pose alone decides (what a bag's /odom
    /// and the track tell): see [`pose_fallen`].
    pub fn pose_fallen(&self) -> bool {
        pose_fallen(self.base_quat, self.base_pos[2], self.ground_height)
    }
    pub fn is_finite(&self) -> bool {
        self.joint_pos
            .iter()
            .chain(&self.joint_vel)
            .chain(&self.base_pos)
            .chain(&self.base_lin_vel)
            .chain(&self.base_ang_vel)
            .all(|v| v.is_finite())
    }
}

pub struct SimEnv {
    pub config: EnvConfig,
    model: Arc<RobotModel>,
    scenario: Scenario,
    world: PhysicsWorld,
    robot: Robot,
    terrain: Arc<Terrain>,
    state: RobotState,
    targets: [f32; NUM_JOINTS],
    /// Parameters of the current ground (for logs).
    pub current_params: Option<TerrainParams>,
    pub added_base_mass: f32,
    /// Per-step external force on the base (tests: push the robot), N, world frame.
    pub base_push_force: Vector,
    /// Terrain difficulty in [0, 1] per class (indexed by class id) at which the next
    /// [`reset`](Self::reset) of a [`Scenario::Randomized`] generates its patch
    /// ([`TerrainRanges::sample_params_at`]); 1 (the default) is the full range. The
    /// training task's difficulty curriculum sets it.
    pub difficulty: [f32; TerrainClass::COUNT],
}

impl SimEnv {
    pub fn new(model: Arc<RobotModel>, scenario: Scenario, config: EnvConfig, seed: u64) -> SimResult<Self> {
        config.actuator.validate().map_err(SimError::InvalidAction)?;
        let (world, robot, terrain, params, mass) = Self::build(&model, &scenario, &config, seed, [1.0; TerrainClass::COUNT])?;
        let mut env = SimEnv {
            config,
            model,
            scenario,
            world,
            robot,
            terrain,
            state: RobotState::default(),
            targets: DEFAULT_JOINT_POS,
            current_params: params,
            added_base_mass: mass,
            base_push_force: Vector::ZERO,
            difficulty: [1.0; TerrainClass::COUNT],
        };
        env.refresh_state();
        Ok(env)
    }

    #[allow(clippy::type_complexity)]
    fn build(
        model: &Arc<RobotModel>,
        scenario: &Scenario,
        config: &EnvConfig,
        seed: u64,
        difficulty: [f32; TerrainClass::COUNT],
    ) -> SimResult<(PhysicsWorld, Robot, Arc<Terrain>, Option<TerrainParams>, f32)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (terrain, spawn, params, added_mass) = match scenario {
            Scenario::Fixed { terrain, spawn } => (terrain.clone(), *spawn, None, 0.0),
            Scenario::Randomized { ranges, class, patch_size, added_mass, crossings } => {
                let class = class.unwrap_or_else(|| ranges.sample_class(&mut rng));
                let params = ranges.sample_params_at(class, difficulty[class.id() as usize], &mut rng);
                let terrain = Arc::new(match crossings.draw(class, &mut rng) {
                    None => Terrain::patch(&params, *patch_size, &mut rng)?,
                    Some(from) => {
                        let stripe = ranges.sample_params_at(from, difficulty[from.id() as usize], &mut rng);
                        let edges = [crossings.stripe_edge.sample(&mut rng), crossings.stripe_edge.sample(&mut rng)];
                        Terrain::patch_with_stripe(&params, &stripe, *patch_size, edges, &mut rng)?
                    }
                });
                let yaw = rand::Rng::random_range(&mut rng, -std::f32::consts::PI..std::f32::consts::PI);
                (terrain, [0.0, 0.0, yaw], Some(params), added_mass.sample(&mut rng))
            }
        };
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::new(0.0, 0.0, -GRAVITY);
        config.solver.apply_to(&mut world);
        build_ground(&mut world, &terrain, config.solver.analytic_wave_feet);
        let ground_z = terrain.height_at(spawn[0], spawn[1]);
        let base_pose = Pose::from_parts(
            Vector::new(spawn[0], spawn[1], ground_z + NOMINAL_BASE_HEIGHT),
            Rotation::from_axis_angle(Vector::Z, spawn[2]),
        );
        let robot = Robot::spawn(&mut world, model.clone(), base_pose, &DEFAULT_JOINT_POS, added_mass, &config.actuator);
        robot.multibody_mut(&mut world).set_implicit_coriolis(config.solver.implicit_coriolis);
        Ok((world, robot, terrain, params, added_mass))
    }

    /// Rebuild the world for a new episode. Same seed, same episode, bit for bit.
    pub fn reset(&mut self, seed: u64) -> SimResult<&RobotState> {
        let (world, robot, terrain, params, mass) = Self::build(&self.model, &self.scenario, &self.config, seed, self.difficulty)?;
        self.world = world;
        self.robot = robot;
        self.terrain = terrain;
        self.current_params = params;
        self.added_base_mass = mass;
        self.targets = DEFAULT_JOINT_POS;
        self.base_push_force = Vector::ZERO;
        self.state = RobotState::default();
        self.refresh_state();
        Ok(&self.state)
    }

    pub fn state(&self) -> &RobotState {
        &self.state
    }
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }
    /// The terrain class `lookahead_m` ahead of the base along its heading (0: under the
    /// base, the paper's selection rule): what a selector that switches before the front
    /// feet reach new ground is given (`loco-eval track --lookahead`, the sim node's
    /// `ground_truth_lookahead_m`; docs/evaluation.md, "Selecting by the ground ahead").
    pub fn class_ahead(&self, lookahead_m: f32) -> TerrainClass {
        if lookahead_m == 0.0 {
            return self.state.terrain_class;
        }
        let yaw = yaw_of(self.state.base_quat) as f32;
        let [x, y, _] = self.state.base_pos;
        self.terrain.class_at(x + lookahead_m * yaw.cos(), y + lookahead_m * yaw.sin())
    }
    /// The terrain class under the feet: the majority of the four feet, ties to the class
    /// under the base (the blind estimator's label, and what its estimate is judged by).
    pub fn class_under_feet(&self) -> TerrainClass {
        let mut votes = [0u8; TerrainClass::COUNT];
        for f in &self.state.foot_pos {
            votes[self.terrain.class_at(f[0], f[1]).id() as usize] += 1;
        }
        let best = *votes.iter().max().unwrap();
        let base = self.state.terrain_class;
        if votes[base.id() as usize] == best {
            return base;
        }
        TerrainClass::ALL[votes.iter().position(|v| *v == best).unwrap()]
    }
    pub fn model(&self) -> &Arc<RobotModel> {
        &self.model
    }
    pub fn world(&self) -> &PhysicsWorld {
        &self.world
    }
    pub fn world_mut(&mut self) -> &mut PhysicsWorld {
        &mut self.world
    }
    pub fn robot(&self) -> &Robot {
        &self.robot
    }
    /// Pose of every leg link relative to its parent link (for /tf):
    /// (parent name, child name, translation, rotation [x, y, z, w]).
    pub fn link_transforms(&self) -> Vec<(String, String, [f32; 3], [f32; 4])> {
        let bodies = &self.model.bodies;
        (1..bodies.len())
            .filter_map(|b| {
                let parent = bodies[b].parent?;
                let rel = self.robot.body_pose(&self.world, parent).inverse() * self.robot.body_pose(&self.world, b);
                Some((bodies[parent].name.clone(), bodies[b].name.clone(), rel.translation.to_array(), rel.rotation.to_array()))
            })
            .collect()
    }

    pub fn targets(&self) -> &[f32; NUM_JOINTS] {
        &self.targets
    }

    /// Check PD targets: finite and within the joint limits.
    pub fn validate_targets(&self, targets: &[f32]) -> SimResult<[f32; NUM_JOINTS]> {
        if targets.len() != NUM_JOINTS {
            return Err(SimError::InvalidAction(format!("expected {NUM_JOINTS} joint targets, got {}", targets.len())));
        }
        for (i, (&t, j)) in targets.iter().zip(&self.model.joints).enumerate() {
            if !t.is_finite() {
                return Err(SimError::InvalidAction(format!("target {i} ({}) is {t}; targets must be finite", j.name)));
            }
            if t < j.lower || t > j.upper {
                return Err(SimError::InvalidAction(format!(
                    "target {i} ({}) = {t} rad is outside the joint limits [{}, {}]",
                    j.name, j.lower, j.upper
                )));
            }
        }
        Ok(targets.try_into().unwrap())
    }

    /// One policy step (DECIMATION physics steps) towards PD position targets.
    /// Invalid targets are rejected before anything moves: the robot keeps its last
    /// valid targets and the caller gets an error naming the bad value.
    pub fn step(&mut self, targets: &[f32]) -> SimResult<&RobotState> {
        self.targets = self.validate_targets(targets)?;
        let mut foot_force = [0.0f32; NUM_LEGS];
        let mut foot_friction = [0.0f32; NUM_LEGS];
        let mut non_foot_max = vec![0.0f32; self.robot.colliders.len()];
        let mut q = self.robot.joint_positions(&self.world);
        let mut qd = self.robot.joint_velocities(&self.world);
        let mut qd_prev = qd;
        let mut torques = [0.0; NUM_JOINTS];
        for _ in 0..DECIMATION {
            let rests = self.robot.apply_pd(&mut self.world, &self.config.actuator, &self.targets, &q, &qd);
            if self.base_push_force != Vector::ZERO {
                let h = self.robot.base_handle();
                let rb = &mut self.world.bodies[h];
                rb.reset_forces(false);
                rb.add_force(self.base_push_force, true);
            }
            self.world.step();
            qd_prev = qd;
            let q_old = q;
            q = self.robot.joint_positions(&self.world);
            qd = self.robot.joint_velocities(&self.world);
            torques = Robot::applied_torques(&self.config.actuator, &rests, &q_old, &qd);
            let forces = contact_forces(&self.world, &self.robot);
            for (ci, c) in self.robot.colliders.iter().enumerate() {
                let (n, t) = forces[ci];
                match c.foot_of {
                    Some(leg) => {
                        foot_force[leg] = foot_force[leg].max(n);
                        foot_friction[leg] = foot_friction[leg].max(t);
                    }
                    None => non_foot_max[ci] = non_foot_max[ci].max(n),
                }
            }
        }
        if self.base_push_force != Vector::ZERO {
            let h = self.robot.base_handle();
            self.world.bodies[h].reset_forces(false);
        }
        let thr = self.config.contact_force_threshold;
        let prev_contact = self.state.foot_contact;
        let s = &mut self.state;
        s.time += POLICY_DT;
        s.step += 1;
        s.joint_acc = std::array::from_fn(|j| (qd[j] - qd_prev[j]) / PHYSICS_DT);
        s.joint_torque = torques;
        s.foot_force = foot_force;
        s.foot_friction_force = foot_friction;
        for leg in 0..NUM_LEGS {
            let contact = foot_force[leg] > thr;
            s.foot_first_contact[leg] = contact && !prev_contact[leg];
            if contact {
                if s.foot_first_contact[leg] {
                    s.foot_last_air_time[leg] = s.foot_air_time[leg] + POLICY_DT;
                }
                s.foot_air_time[leg] = 0.0;
                s.foot_contact_time[leg] += POLICY_DT;
            } else {
                s.foot_air_time[leg] += POLICY_DT;
                s.foot_contact_time[leg] = 0.0;
            }
            s.foot_contact[leg] = contact;
        }
        let mut non_foot = 0;
        let mut base_contact = false;
        for (ci, c) in self.robot.colliders.iter().enumerate() {
            if c.foot_of.is_none() && non_foot_max[ci] > thr {
                non_foot += 1;
                if c.body == 0 {
                    base_contact = true;
                }
            }
        }
        s.non_foot_contacts = non_foot;
        s.base_contact = base_contact;
        self.refresh_state();
        Ok(&self.state)
    }

    /// Kinematic part of the state (after reset or a step).
    fn refresh_state(&mut self) {
        let w = &self.world;
        let r = &self.robot;
        let pose = r.base_pose(w);
        let inv = pose.rotation.inverse();
        let v = r.base_linvel_world(w);
        let om = r.base_angvel_world(w);
        let s = &mut self.state;
        s.joint_pos = r.joint_positions(w);
        s.joint_vel = r.joint_velocities(w);
        s.base_pos = pose.translation.to_array();
        s.base_quat = pose.rotation.to_array();
        s.base_lin_vel_world = v.to_array();
        s.base_lin_vel = (inv * v).to_array();
        s.base_ang_vel = (inv * om).to_array();
        s.projected_gravity = projected_gravity(s.base_quat);
        let fp = r.foot_positions(w);
        let fv = r.foot_velocities(w);
        s.foot_pos = std::array::from_fn(|i| fp[i].to_array());
        s.foot_vel = std::array::from_fn(|i| fv[i].to_array());
        s.foot_slip_speed = r.foot_slip_speeds(w);
        s.terrain_class = self.terrain.class_at(pose.translation.x, pose.translation.y);
        s.ground_height = self.terrain.height_at(pose.translation.x, pose.translation.y);
        s.foot_ground_height = std::array::from_fn(|i| self.terrain.height_at(fp[i].x, fp[i].y));
    }
}

/// One robot-ground contact of the last physics step that carried force: which robot
/// collider touched which ground collider, where, how hard. The diagnostic behind
/// `non_foot_contacts` (`loco-train play --contacts` lists them).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct GroundContact {
    /// The robot collider (URDF link + collision index, e.g. "LF_SHANK/0").
    pub robot_collider: String,
    pub is_foot: bool,
    /// "apron" or "region N (class)" (crate::ground::ground_collider_name).
    pub ground: String,
    /// The ground collider's shape: "cuboid", "heightfield", ...
    pub ground_shape: String,
    /// Normal force, N.
    pub force: f32,
    /// Deepest contact point on the robot collider (world frame), m.
    pub point: [f32; 3],
    /// Penetration depth of that point (positive inside), m.
    pub depth: f32,
}

impl SimEnv {
    /// Every robot-ground contact with a normal force above the contact threshold in the
    /// last physics step.
    pub fn ground_contacts(&self) -> Vec<GroundContact> {
        let w = &self.world;
        let mut out = Vec::new();
        for c in &self.robot.colliders {
            for pair in w.narrow_phase.contact_pairs_with(c.handle) {
                let robot_is_1 = pair.collider1 == c.handle;
                let other = if robot_is_1 { pair.collider2 } else { pair.collider1 };
                let mut force = 0.0;
                let mut deepest: Option<(f32, [f32; 3])> = None;
                for m in pair.solver_manifolds() {
                    for p in &m.points {
                        force += p.data.impulse / PHYSICS_DT;
                        let depth = -p.dist;
                        if p.data.impulse > 0.0 && deepest.is_none_or(|(d, _)| depth > d) {
                            let local = if robot_is_1 { p.local_p1 } else { p.local_p2 };
                            let pos = w.colliders[c.handle].position().transform_point(local);
                            deepest = Some((depth, pos.to_array()));
                        }
                    }
                }
                if force <= self.config.contact_force_threshold {
                    continue;
                }
                let (depth, point) = deepest.unwrap_or((0.0, [f32::NAN; 3]));
                let g = &w.colliders[other];
                out.push(GroundContact {
                    robot_collider: c.name.clone(),
                    is_foot: c.foot_of.is_some(),
                    ground: crate::ground::ground_collider_name(&self.terrain, g.user_data),
                    ground_shape: format!("{:?}", g.shape().shape_type()).to_lowercase(),
                    force,
                    point,
                    depth,
                });
            }
        }
        out
    }
}

/// Normal and tangential contact force on every robot collider (from the solver's
/// impulses of the last physics step), N.
fn contact_forces(world: &PhysicsWorld, robot: &Robot) -> Vec<(f32, f32)> {
    robot
        .colliders
        .iter()
        .map(|c| {
            let mut normal = 0.0;
            let mut tangent = 0.0;
            for pair in world.narrow_phase.contact_pairs_with(c.handle) {
                for m in pair.solver_manifolds() {
                    for p in &m.points {
                        normal += p.data.impulse;
                        tangent += p.data.tangent_impulse.norm();
                    }
                }
            }
            (normal / PHYSICS_DT, tangent / PHYSICS_DT)
        })
        .collect()
}
