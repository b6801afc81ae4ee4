//! Robot description: a URDF read with urdf-rs and reduced to what the simulator needs.
//!
//! Works for any URDF of the ANYmal shape: the 12 canonical revolute joints of
//! [`crate::spec::JOINT_NAMES`], feet as `<LEG>_FOOT` links carrying a sphere collider.
//! Every other joint is treated as fixed and its child lumped into the moving link it
//! hangs from (mass, COM, inertia combined by the parallel-axis theorem), so both the
//! shipped simplified model and the full reference description load.

use std::collections::HashMap;
use std::path::Path;

use rapier3d::math::{Pose, Vector};
use rapier3d::na;

use crate::error::{SimError, SimResult};
use crate::spec::{JOINT_NAMES, LEG_NAMES, NUM_JOINTS, NUM_LEGS};

/// Collision shape of a link, in the link frame.
#[derive(Clone, Debug, PartialEq)]
pub enum ShapeSpec {
    Cuboid {
        half_extents: Vector,
    },
    /// Cylinder along the local z axis (URDF convention).
    Cylinder {
        radius: f32,
        half_length: f32,
    },
    /// Capsule along the local z axis.
    Capsule {
        radius: f32,
        half_length: f32,
    },
    Sphere {
        radius: f32,
    },
}

#[derive(Clone, Debug)]
pub struct ColliderSpec {
    pub name: String,
    pub pose: Pose,
    pub shape: ShapeSpec,
    /// `Some(leg)` for the foot sphere of leg `leg` (canonical leg order).
    pub foot_of: Option<usize>,
}

/// One rigid body of the reduced model (the base or the child of a leg joint).
#[derive(Clone, Debug)]
pub struct BodySpec {
    pub name: String,
    pub parent: Option<usize>,
    /// Index into [`RobotModel::joints`] of the joint that moves this body.
    pub joint: Option<usize>,
    pub mass: f32,
    /// Centre of mass in the body frame.
    pub com: Vector,
    /// Inertia about the COM, expressed in the body frame (symmetric 3x3, row-major).
    pub inertia: [[f32; 3]; 3],
    pub colliders: Vec<ColliderSpec>,
    /// The links lumped into this body (its fixed subtree, e.g. `LF_FOOT` in `LF_SHANK`),
    /// each with its pose in the body frame: their frames go on /tf_static.
    pub fixed_links: Vec<(String, Pose)>,
}

#[derive(Clone, Debug)]
pub struct JointSpec {
    pub name: String,
    pub parent_body: usize,
    pub child_body: usize,
    /// Joint frame in the parent body frame; the child body frame equals the joint frame.
    pub origin: Pose,
    /// Unit rotation axis in the joint frame.
    pub axis: Vector,
    pub lower: f32,
    pub upper: f32,
    pub effort: f32,
    pub velocity: f32,
}

/// A foot: the body carrying it, and the sphere centre in that body's frame.
#[derive(Clone, Debug)]
pub struct FootSpec {
    pub body: usize,
    pub center: Vector,
    pub radius: f32,
}

#[derive(Clone, Debug)]
pub struct RobotModel {
    pub name: String,
    /// Body 0 is the floating base.
    pub bodies: Vec<BodySpec>,
    /// In canonical order ([`JOINT_NAMES`]).
    pub joints: Vec<JointSpec>,
    pub feet: [FootSpec; NUM_LEGS],
    /// The URDF text, as published on /robot_description.
    pub urdf_text: String,
}

impl RobotModel {
    pub fn from_file(path: impl AsRef<Path>) -> SimResult<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| SimError::UrdfIo { path: path.to_path_buf(), source })?;
        Self::from_urdf_str(&text)
    }

    /// The shipped simplified ANYmal-D, `assets/anymal_d/anymal_d.urdf`.
    pub fn anymal_d() -> SimResult<Self> {
        Self::from_file(default_urdf_path())
    }

    /// The frame of the floating base: the URDF's root link (`base_link`, REP 105).
    pub fn base_frame(&self) -> &str {
        &self.bodies[0].name
    }

    /// (parent frame, child frame, translation, rotation xyzw) of every link lumped into
    /// a moving body (the feet): constant, published once on /tf_static.
    pub fn fixed_link_transforms(&self) -> Vec<(String, String, [f32; 3], [f32; 4])> {
        self.bodies
            .iter()
            .flat_map(|b| {
                b.fixed_links
                    .iter()
                    .map(move |(child, pose)| (b.name.clone(), child.clone(), pose.translation.to_array(), pose.rotation.to_array()))
            })
            .collect()
    }

    /// Forward kinematics: the foot sphere centres in the base frame at joint positions `q`
    /// (canonical order, rad). A joint turns its child body about its axis by `q` from the
    /// joint frame, and the child's frame is the joint frame, as `Robot::spawn` builds the
    /// multibody; a robot reads its own feet this way from its encoders (the blind terrain
    /// estimator does, `loco_policy::FrameLayout::ProprioTorquesFeet`).
    pub fn foot_positions_in_base(&self, q: &[f32; NUM_JOINTS]) -> [Vector; NUM_LEGS] {
        // Bodies come parent first (the depth-first walk of `from_urdf_str`).
        let mut poses = vec![Pose::IDENTITY; self.bodies.len()];
        for (bi, b) in self.bodies.iter().enumerate() {
            if let (Some(parent), Some(j)) = (b.parent, b.joint) {
                let joint = &self.joints[j];
                poses[bi] = poses[parent] * joint.origin * Pose::from_rotation(rapier3d::math::Rotation::from_axis_angle(joint.axis, q[j]));
            }
        }
        std::array::from_fn(|leg| poses[self.feet[leg].body].transform_point(self.feet[leg].center))
    }

    pub fn total_mass(&self) -> f32 {
        self.bodies.iter().map(|b| b.mass).sum()
    }

    pub fn from_urdf_str(text: &str) -> SimResult<Self> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| SimError::UrdfParse(e.to_string()))?;
        let shape_err = |m: String| SimError::UrdfShape(m);

        let link_index: HashMap<&str, usize> = robot.links.iter().enumerate().map(|(i, l)| (l.name.as_str(), i)).collect();
        // children[link] = joints whose parent is that link
        let mut children: HashMap<&str, Vec<&urdf_rs::Joint>> = HashMap::new();
        let mut has_parent = vec![false; robot.links.len()];
        for j in &robot.joints {
            let Some(&ci) = link_index.get(j.child.link.as_str()) else {
                return Err(shape_err(format!("joint '{}' names unknown child link '{}'", j.name, j.child.link)));
            };
            if !link_index.contains_key(j.parent.link.as_str()) {
                return Err(shape_err(format!("joint '{}' names unknown parent link '{}'", j.name, j.parent.link)));
            }
            if has_parent[ci] {
                return Err(shape_err(format!("link '{}' has two parent joints", j.child.link)));
            }
            has_parent[ci] = true;
            children.entry(j.parent.link.as_str()).or_default().push(j);
        }
        let roots: Vec<&str> = robot.links.iter().enumerate().filter(|(i, _)| !has_parent[*i]).map(|(_, l)| l.name.as_str()).collect();
        let [root] = roots.as_slice() else {
            return Err(shape_err(format!("expected exactly one root link, found {:?}", roots)));
        };

        // Canonical joints must exist, be revolute, and appear once.
        for name in JOINT_NAMES {
            match robot.joints.iter().find(|j| j.name == name) {
                None => return Err(shape_err(format!("missing joint '{name}' (the 12 leg joints {JOINT_NAMES:?} are required)"))),
                Some(j) if !matches!(j.joint_type, urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous) => {
                    return Err(shape_err(format!("joint '{name}' must be revolute, is {:?}", j.joint_type)))
                }
                _ => {}
            }
        }
        let is_moving = |j: &urdf_rs::Joint| JOINT_NAMES.contains(&j.name.as_str());

        let mut bodies: Vec<BodySpec> = Vec::new();
        let mut joints: Vec<Option<JointSpec>> = vec![None; NUM_JOINTS];
        let mut feet: [Option<FootSpec>; NUM_LEGS] = Default::default();

        // Depth-first over moving bodies. For each, collect its fixed subtree.
        let mut stack: Vec<(String, Option<usize>, Option<usize>)> = vec![(root.to_string(), None, None)];
        let mut visited = 0usize;
        while let Some((link_name, parent, joint_idx)) = stack.pop() {
            visited += 1;
            if visited > robot.links.len() {
                return Err(shape_err("kinematic tree has a cycle".into()));
            }
            let body_idx = bodies.len();
            let mut subtree: Vec<(String, Pose)> = Vec::new();
            collect_fixed(&link_name, Pose::IDENTITY, &children, &is_moving, &mut subtree, 0)?;

            let mut mass = 0.0f64;
            let mut weighted = na::Vector3::<f64>::zeros();
            let mut parts: Vec<(f64, na::Vector3<f64>, na::Matrix3<f64>)> = Vec::new();
            let mut colliders = Vec::new();
            for (name, t) in &subtree {
                let link = &robot.links[link_index[name.as_str()]];
                let inertial = &link.inertial;
                let m = inertial.mass.value;
                if !m.is_finite() || m < 0.0 {
                    return Err(shape_err(format!("link '{name}' has invalid mass {m}")));
                }
                if m > 0.0 {
                    let t_in = *t * urdf_pose(&inertial.origin);
                    let r = quat_to_na(t_in.rotation);
                    let i = &inertial.inertia;
                    let tensor = na::Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
                    if tensor.iter().any(|v| !v.is_finite()) {
                        return Err(shape_err(format!("link '{name}' has a non-finite inertia")));
                    }
                    let p = vec_to_na(t_in.translation);
                    parts.push((m, p, r * tensor * r.transpose()));
                    mass += m;
                    weighted += p * m;
                }
                let leg_of_foot = LEG_NAMES.iter().position(|l| *name == format!("{l}_FOOT"));
                for (ci, c) in link.collision.iter().enumerate() {
                    let pose = *t * urdf_pose(&c.origin);
                    let shape = match &c.geometry {
                        urdf_rs::Geometry::Box { size } => {
                            ShapeSpec::Cuboid { half_extents: Vector::new(size[0] as f32, size[1] as f32, size[2] as f32) * 0.5 }
                        }
                        urdf_rs::Geometry::Cylinder { radius, length } => {
                            ShapeSpec::Cylinder { radius: *radius as f32, half_length: *length as f32 * 0.5 }
                        }
                        urdf_rs::Geometry::Capsule { radius, length } => {
                            ShapeSpec::Capsule { radius: *radius as f32, half_length: *length as f32 * 0.5 }
                        }
                        urdf_rs::Geometry::Sphere { radius } => ShapeSpec::Sphere { radius: *radius as f32 },
                        urdf_rs::Geometry::Mesh { filename, .. } => {
                            return Err(shape_err(format!(
                                "link '{name}' has a mesh collider ({filename}); only box, cylinder, capsule and sphere are supported"
                            )))
                        }
                    };
                    let foot_of = match (&shape, leg_of_foot) {
                        (ShapeSpec::Sphere { radius }, Some(leg)) => {
                            feet[leg] = Some(FootSpec { body: body_idx, center: pose.translation, radius: *radius });
                            Some(leg)
                        }
                        _ => None,
                    };
                    let cname = c.name.clone().unwrap_or_else(|| format!("{name}_{ci}"));
                    colliders.push(ColliderSpec { name: cname, pose, shape, foot_of });
                }
            }
            if mass <= 0.0 {
                return Err(shape_err(format!("moving link '{link_name}' and its fixed children have no mass")));
            }
            let com = weighted / mass;
            let mut inertia = na::Matrix3::<f64>::zeros();
            for (m, p, tensor) in &parts {
                let d = p - com;
                inertia += tensor + (na::Matrix3::identity() * d.dot(&d) - d * d.transpose()) * *m;
            }
            let mut inertia_rows = [[0.0f32; 3]; 3];
            for r in 0..3 {
                for c in 0..3 {
                    inertia_rows[r][c] = inertia[(r, c)] as f32;
                }
            }
            bodies.push(BodySpec {
                name: link_name.clone(),
                parent,
                joint: joint_idx,
                mass: mass as f32,
                com: Vector::new(com.x as f32, com.y as f32, com.z as f32),
                inertia: inertia_rows,
                colliders,
                fixed_links: subtree.iter().skip(1).cloned().collect(),
            });

            // Moving joints below this body's fixed subtree.
            for (name, t) in &subtree {
                for j in children.get(name.as_str()).map(|v| v.as_slice()).unwrap_or(&[]) {
                    if !is_moving(j) {
                        continue;
                    }
                    let ji = JOINT_NAMES.iter().position(|n| *n == j.name).unwrap();
                    let axis = Vector::new(j.axis.xyz[0] as f32, j.axis.xyz[1] as f32, j.axis.xyz[2] as f32);
                    // Written as a negation so that a NaN axis is rejected too.
                    #[allow(clippy::neg_cmp_op_on_partial_ord)]
                    if !(axis.length() > 1e-6) {
                        return Err(shape_err(format!("joint '{}' has a zero axis", j.name)));
                    }
                    let lim = &j.limit;
                    let (lower, upper) = if matches!(j.joint_type, urdf_rs::JointType::Continuous) {
                        (f32::NEG_INFINITY, f32::INFINITY)
                    } else {
                        (lim.lower as f32, lim.upper as f32)
                    };
                    #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN limits are rejected too
                    if !(lower < upper) || lim.effort <= 0.0 {
                        return Err(shape_err(format!(
                            "joint '{}' needs limits lower < upper and effort > 0 (got {lower}, {upper}, effort {})",
                            j.name, lim.effort
                        )));
                    }
                    joints[ji] = Some(JointSpec {
                        name: j.name.clone(),
                        parent_body: body_idx,
                        child_body: usize::MAX, // set when the child is visited
                        origin: *t * urdf_pose(&j.origin),
                        axis: axis.normalize(),
                        lower,
                        upper,
                        effort: lim.effort as f32,
                        velocity: lim.velocity as f32,
                    });
                    stack.push((j.child.link.clone(), Some(body_idx), Some(ji)));
                }
            }
        }
        for (bi, b) in bodies.iter().enumerate() {
            if let Some(ji) = b.joint {
                if let Some(j) = joints[ji].as_mut() {
                    j.child_body = bi;
                }
            }
        }
        // A joint named in the file but not reached from the root (its parent link is not in
        // the tree, or a link is listed twice) was never filled in (found by crates/fuzz).
        let joints: Vec<JointSpec> = joints
            .into_iter()
            .enumerate()
            .map(|(ji, j)| {
                j.ok_or_else(|| {
                    shape_err(format!(
                        "joint '{}' is not reached from the root link (is its parent link connected to the base, and every link listed once?)",
                        JOINT_NAMES[ji]
                    ))
                })
            })
            .collect::<SimResult<_>>()?;
        let mut feet_out = Vec::new();
        for (leg, f) in feet.into_iter().enumerate() {
            match f {
                Some(f) => feet_out.push(f),
                None => {
                    return Err(shape_err(format!(
                        "no foot for leg {}: expected a link '{}_FOOT' with a sphere collider",
                        LEG_NAMES[leg], LEG_NAMES[leg]
                    )))
                }
            }
        }
        Ok(RobotModel { name: robot.name.clone(), bodies, joints, feet: feet_out.try_into().unwrap(), urdf_text: text.to_string() })
    }
}

/// `assets/anymal_d/anymal_d.urdf` of this repository (resolved from the crate's location,
/// overridable with `LOCO_URDF`).
pub fn default_urdf_path() -> std::path::PathBuf {
    if let Ok(p) = std::env::var("LOCO_URDF") {
        return p.into();
    }
    crate::repo_root().join("assets/anymal_d/anymal_d.urdf")
}

fn collect_fixed(
    link: &str,
    t: Pose,
    children: &HashMap<&str, Vec<&urdf_rs::Joint>>,
    is_moving: &dyn Fn(&urdf_rs::Joint) -> bool,
    out: &mut Vec<(String, Pose)>,
    depth: usize,
) -> SimResult<()> {
    if depth > 64 {
        return Err(SimError::UrdfShape("fixed-joint chain deeper than 64 (cycle?)".into()));
    }
    out.push((link.to_string(), t));
    for j in children.get(link).map(|v| v.as_slice()).unwrap_or(&[]) {
        if is_moving(j) {
            continue;
        }
        collect_fixed(&j.child.link, t * urdf_pose(&j.origin), children, is_moving, out, depth + 1)?;
    }
    Ok(())
}

/// A URDF `<origin xyz rpy>` as a pose (the one place of URDF's rpy convention).
pub fn urdf_pose(o: &urdf_rs::Pose) -> Pose {
    let (r, p, y) = (o.rpy[0] as f32, o.rpy[1] as f32, o.rpy[2] as f32);
    // URDF rpy: R = Rz(yaw) * Ry(pitch) * Rx(roll)
    let rot = rapier3d::math::Rotation::from_axis_angle(Vector::Z, y)
        * rapier3d::math::Rotation::from_axis_angle(Vector::Y, p)
        * rapier3d::math::Rotation::from_axis_angle(Vector::X, r);
    Pose::from_parts(Vector::new(o.xyz[0] as f32, o.xyz[1] as f32, o.xyz[2] as f32), rot)
}

fn quat_to_na(q: rapier3d::math::Rotation) -> na::Matrix3<f64> {
    let m = rapier3d::glamx::Mat3::from_quat(q);
    let c = m.to_cols_array();
    na::Matrix3::new(c[0] as f64, c[3] as f64, c[6] as f64, c[1] as f64, c[4] as f64, c[7] as f64, c[2] as f64, c[5] as f64, c[8] as f64)
}

fn vec_to_na(v: Vector) -> na::Vector3<f64> {
    na::Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}
