//! The ANYmal-D as a rapier multibody (reduced coordinates) in a [`PhysicsWorld`].
//!
//! PD actuation uses the multibody's implicit joint spring and damper: per physics
//! step the spring rest point is set so that `kp (rest - q) - kd qdot` equals the
//! clipped DC-motor torque (see [`ActuatorConfig::spring_rest`]). Implicit springs
//! are stable at 200 Hz on the light shank links and were measured the fastest PD
//! option (docs/sim.md); rapier offers no setter for generalized joint torques.

use std::sync::Arc;

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::prelude::*;

use crate::actuator::ActuatorConfig;
use crate::physics::{foot_groups, robot_groups};
use crate::spec::{DEFAULT_JOINT_POS, NUM_JOINTS, NUM_LEGS, PHYSICS_DT};
use crate::urdf_model::{RobotModel, ShapeSpec};

/// Revolute joints rotate about the local X axis of their frames in rapier.
const REVOLUTE_AXIS: usize = 3;

#[derive(Clone, Debug)]
pub struct RobotCollider {
    pub handle: ColliderHandle,
    pub body: usize,
    pub foot_of: Option<usize>,
    pub name: String,
}

/// The robot's handles into its world (cloning copies the handles, not the robot).
#[derive(Clone)]
pub struct Robot {
    pub model: Arc<RobotModel>,
    pub body_handles: Vec<RigidBodyHandle>,
    mb_index: MultibodyIndex,
    /// Multibody link id of each canonical joint's child body.
    joint_link: [usize; NUM_JOINTS],
    /// Generalized-coordinate index of each canonical joint.
    joint_dof: [usize; NUM_JOINTS],
    pub colliders: Vec<RobotCollider>,
    pub foot_colliders: [ColliderHandle; NUM_LEGS],
    pub base_colliders: Vec<ColliderHandle>,
}

/// Rotation taking the X axis to `axis` (rapier revolute joints turn about local X).
fn x_to(axis: Vector) -> Rotation {
    Rotation::from_rotation_arc(Vector::X, axis.normalize())
}

impl Robot {
    /// Insert the robot with its base frame at `base_pose` and joints at `joint_pos`.
    pub fn spawn(
        world: &mut PhysicsWorld,
        model: Arc<RobotModel>,
        base_pose: Pose,
        joint_pos: &[f32; NUM_JOINTS],
        added_base_mass: f32,
        actuator: &ActuatorConfig,
    ) -> Self {
        // Zero-configuration world poses: child frame = joint frame at angle 0.
        let mut poses = vec![base_pose; model.bodies.len()];
        for (bi, b) in model.bodies.iter().enumerate() {
            if let (Some(p), Some(j)) = (b.parent, b.joint) {
                poses[bi] = poses[p] * model.joints[j].origin;
            }
        }
        let mut body_handles = Vec::with_capacity(model.bodies.len());
        let mut colliders = Vec::new();
        let mut foot_colliders = [ColliderHandle::invalid(); NUM_LEGS];
        let mut base_colliders = Vec::new();
        for (bi, b) in model.bodies.iter().enumerate() {
            let i = b.inertia;
            let inertia =
                rapier3d::glamx::Mat3::from_cols_array(&[i[0][0], i[1][0], i[2][0], i[0][1], i[1][1], i[2][1], i[0][2], i[1][2], i[2][2]]);
            let mut mprops = MassProperties::with_inertia_matrix(b.com, b.mass, inertia);
            if bi == 0 && added_base_mass != 0.0 {
                // Added payload at the base COM: scales the base inertia with its mass.
                let scale = (b.mass + added_base_mass) / b.mass;
                mprops = MassProperties::with_inertia_matrix(b.com, b.mass * scale, inertia * scale);
            }
            let rb = RigidBodyBuilder::dynamic()
                .pose(poses[bi])
                .additional_mass_properties(mprops)
                .can_sleep(false)
                .linear_damping(0.0)
                .angular_damping(0.0);
            let h = world.insert_body(rb);
            for c in &b.colliders {
                let shape = match c.shape {
                    ShapeSpec::Cuboid { half_extents } => ColliderBuilder::cuboid(half_extents.x, half_extents.y, half_extents.z),
                    // URDF cylinders/capsules are along z, rapier's along y.
                    ShapeSpec::Cylinder { radius, half_length } => ColliderBuilder::cylinder(half_length, radius),
                    ShapeSpec::Capsule { radius, half_length } => ColliderBuilder::capsule_y(half_length, radius),
                    ShapeSpec::Sphere { radius } => ColliderBuilder::ball(radius),
                };
                let local = match c.shape {
                    ShapeSpec::Cylinder { .. } | ShapeSpec::Capsule { .. } => {
                        c.pose * Pose::from_rotation(Rotation::from_axis_angle(Vector::X, std::f32::consts::FRAC_PI_2))
                    }
                    _ => c.pose,
                };
                let col = shape
                    .position(local)
                    .density(0.0)
                    .friction(1.0)
                    .friction_combine_rule(CoefficientCombineRule::Multiply)
                    .restitution(0.0)
                    .collision_groups(if c.foot_of.is_some() { foot_groups() } else { robot_groups() });
                let ch = world.insert_collider(col, Some(h));
                if let Some(leg) = c.foot_of {
                    foot_colliders[leg] = ch;
                }
                if bi == 0 {
                    base_colliders.push(ch);
                }
                colliders.push(RobotCollider { handle: ch, body: bi, foot_of: c.foot_of, name: c.name.clone() });
            }
            body_handles.push(h);
        }
        for j in &model.joints {
            let rax = x_to(j.axis);
            let joint = GenericJointBuilder::new(JointAxesMask::LOCKED_REVOLUTE_AXES)
                .local_frame1(j.origin * Pose::from_rotation(rax))
                .local_frame2(Pose::from_rotation(rax))
                .limits(JointAxis::AngX, [j.lower.max(-1e4), j.upper.min(1e4)])
                .build();
            world
                .multibody_joints
                .insert(body_handles[j.parent_body], body_handles[j.child_body], joint, true)
                .expect("URDF tree is acyclic, so every joint inserts");
        }
        let mb_index = world.multibody_joints.rigid_body_link(body_handles[0]).unwrap().multibody;
        let mut joint_link = [0; NUM_JOINTS];
        let mut joint_dof = [0; NUM_JOINTS];
        {
            let mb = world.multibody_joints.get_multibody(mb_index).unwrap();
            for (ji, j) in model.joints.iter().enumerate() {
                let link = world.multibody_joints.rigid_body_link(body_handles[j.child_body]).unwrap().id;
                joint_link[ji] = link;
                joint_dof[ji] = mb.link(link).unwrap().assembly_id();
            }
        }
        let robot = Robot { model, body_handles, mb_index, joint_link, joint_dof, colliders, foot_colliders, base_colliders };
        robot.configure_drives(world, actuator);
        robot.place(world, base_pose, joint_pos);
        robot
    }

    /// Spawn in the default pose with the base at `base_pose`.
    pub fn spawn_default(world: &mut PhysicsWorld, model: Arc<RobotModel>, base_pose: Pose, actuator: &ActuatorConfig) -> Self {
        Self::spawn(world, model, base_pose, &DEFAULT_JOINT_POS, 0.0, actuator)
    }

    /// The robot's rapier multibody (solver options such as `set_implicit_coriolis`).
    pub fn multibody_mut<'w>(&self, world: &'w mut PhysicsWorld) -> &'w mut Multibody {
        world.multibody_joints.get_multibody_mut(self.mb_index).expect("the robot's multibody lives as long as its world")
    }

    fn configure_drives(&self, world: &mut PhysicsWorld, actuator: &ActuatorConfig) {
        let mb = world.multibody_joints.get_multibody_mut(self.mb_index).unwrap();
        // rapier gives every angular DoF (the floating base's too) a default damping of 0.1.
        mb.damping_mut().fill(0.0);
        for ji in 0..NUM_JOINTS {
            mb.damping_mut()[self.joint_dof[ji]] = actuator.kd;
        }
    }

    /// Place a freshly inserted robot: base pose and joint angles, zero velocity.
    /// (Multibody coordinates start at zero whatever pose the bodies were built at.)
    fn place(&self, world: &mut PhysicsWorld, base_pose: Pose, q: &[f32; NUM_JOINTS]) {
        let mb = world.multibody_joints.get_multibody_mut(self.mb_index).unwrap();
        let mut disp = vec![0.0; mb.ndofs()];
        let root = mb.link(0).unwrap().joint().coords();
        let (axis, angle) = base_pose.rotation.to_axis_angle();
        for k in 0..3 {
            disp[k] = base_pose.translation[k] - root[k];
            disp[3 + k] = axis[k] * angle;
        }
        for ji in 0..NUM_JOINTS {
            let current = mb.link(self.joint_link[ji]).unwrap().joint().coords()[REVOLUTE_AXIS];
            disp[self.joint_dof[ji]] = q[ji] - current;
        }
        mb.apply_displacements(&disp);
        mb.generalized_velocity_mut().fill(0.0);
        mb.forward_kinematics(&world.bodies, false);
        mb.update_rigid_bodies(&mut world.bodies, true);
    }

    pub fn joint_positions(&self, world: &PhysicsWorld) -> [f32; NUM_JOINTS] {
        let mb = world.multibody_joints.get_multibody(self.mb_index).unwrap();
        std::array::from_fn(|ji| mb.link(self.joint_link[ji]).unwrap().joint().coords()[REVOLUTE_AXIS])
    }

    pub fn joint_velocities(&self, world: &PhysicsWorld) -> [f32; NUM_JOINTS] {
        let mb = world.multibody_joints.get_multibody(self.mb_index).unwrap();
        let v = mb.generalized_velocity();
        std::array::from_fn(|ji| v[self.joint_dof[ji]])
    }

    /// Set this physics step's PD drive: spring rest points so that the implicit
    /// spring-damper reproduces the clipped PD torque. Returns the commanded torques.
    pub fn apply_pd(
        &self,
        world: &mut PhysicsWorld,
        actuator: &ActuatorConfig,
        targets: &[f32; NUM_JOINTS],
        q: &[f32; NUM_JOINTS],
        qd: &[f32; NUM_JOINTS],
    ) -> [f32; NUM_JOINTS] {
        let mb = world.multibody_joints.get_multibody_mut(self.mb_index).unwrap();
        let mut rests = [0.0; NUM_JOINTS];
        for ji in 0..NUM_JOINTS {
            let (rest, _) = actuator.spring_rest(targets[ji], q[ji], qd[ji]);
            rests[ji] = rest;
            mb.link_mut(self.joint_link[ji]).unwrap().joint.set_spring(REVOLUTE_AXIS, actuator.kp, rest);
        }
        rests
    }

    /// The torque the implicit spring-damper actually applied over the step that
    /// started at `q_old` with rest points `rests` and ended at velocity `qd_new`.
    pub fn applied_torques(
        actuator: &ActuatorConfig,
        rests: &[f32; NUM_JOINTS],
        q_old: &[f32; NUM_JOINTS],
        qd_new: &[f32; NUM_JOINTS],
    ) -> [f32; NUM_JOINTS] {
        std::array::from_fn(|j| actuator.kp * (rests[j] - q_old[j]) - (actuator.kp * PHYSICS_DT + actuator.kd) * qd_new[j])
    }

    pub fn base_handle(&self) -> RigidBodyHandle {
        self.body_handles[0]
    }

    pub fn base_pose(&self, world: &PhysicsWorld) -> Pose {
        *world.bodies[self.base_handle()].position()
    }

    /// World pose of any body (base frame, or the link frame of a leg body).
    pub fn body_pose(&self, world: &PhysicsWorld, body: usize) -> Pose {
        *world.bodies[self.body_handles[body]].position()
    }

    /// Linear velocity of the base frame origin, world frame.
    pub fn base_linvel_world(&self, world: &PhysicsWorld) -> Vector {
        let rb = &world.bodies[self.base_handle()];
        rb.velocity_at_point(rb.translation())
    }

    pub fn base_angvel_world(&self, world: &PhysicsWorld) -> Vector {
        world.bodies[self.base_handle()].angvel()
    }

    /// World positions of the foot sphere centres, canonical leg order.
    pub fn foot_positions(&self, world: &PhysicsWorld) -> [Vector; NUM_LEGS] {
        std::array::from_fn(|leg| {
            let f = &self.model.feet[leg];
            self.body_pose(world, f.body).transform_point(f.center)
        })
    }

    /// World velocities of the foot sphere centres.
    pub fn foot_velocities(&self, world: &PhysicsWorld) -> [Vector; NUM_LEGS] {
        std::array::from_fn(|leg| {
            let f = &self.model.feet[leg];
            let rb = &world.bodies[self.body_handles[f.body]];
            rb.velocity_at_point(rb.position().transform_point(f.center))
        })
    }

    /// Horizontal speed of the lowest point of each foot sphere (the contact point on
    /// flat ground): the slip speed. The sphere centre also moves when the foot rolls
    /// as the leg pivots, which is not slip.
    pub fn foot_slip_speeds(&self, world: &PhysicsWorld) -> [f32; NUM_LEGS] {
        std::array::from_fn(|leg| {
            let f = &self.model.feet[leg];
            let rb = &world.bodies[self.body_handles[f.body]];
            let bottom = rb.position().transform_point(f.center) - Vector::Z * f.radius;
            let v = rb.velocity_at_point(bottom);
            (v.x * v.x + v.y * v.y).sqrt()
        })
    }
}
