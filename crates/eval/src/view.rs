//! `loco-eval view`: a recorded run as one self-contained HTML file that replays it in
//! a browser, offline from `file://`: the ground (the bag's `/terrain/markers`), the
//! robot (the bag's `/robot_description` visuals, posed by `/tf` and `/tf_static`), a
//! camera that follows, play / pause / scrub, and under it a timeline of commanded and
//! measured vx and wz, the policy that ran as coloured bands, and the terrain estimate.
//!
//! The page is `assets/view.html` with three.js (the npm package pinned in
//! `viewer/package.json`, inlined at build time by `build.rs`) and the run's data
//! (JSON) spliced in. `window.loco` exposes the data and `seek(t)` to tests.
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use locomotion_msgs as m;
use serde::Serialize;

use loco_sim::spec::ODOM_FRAME;
use rapier3d::math::{Pose, Rotation, Vector};

use crate::bag::{decode, step_of, visit_messages};

/// three.js, inlined at build time (empty when `viewer/node_modules` was not installed).
const THREE_JS: &str = include_str!(concat!(env!("OUT_DIR"), "/three.cjs"));
const TEMPLATE: &str = include_str!("../assets/view.html");

/// A pose from a ROS transform message.
fn pose_of_msg(t: &m::Transform) -> Pose {
    let (v, q) = (&t.translation, &t.rotation);
    Pose::from_parts(Vector::new(v.x as f32, v.y as f32, v.z as f32), Rotation::from_array([q.x, q.y, q.z, q.w].map(|c| c as f32)))
}

/// A pose from the simulator's translation and quaternion `[x, y, z, w]`.
fn pose_of_parts(t: [f32; 3], q: [f32; 4]) -> Pose {
    Pose::from_parts(Vector::from_array(t), Rotation::from_array(q))
}

/// x, y, z, qx, qy, qz, qw: how the page takes a pose.
fn pose_values(p: &Pose) -> [f32; 7] {
    let ([x, y, z], [qx, qy, qz, qw]) = (p.translation.to_array(), p.rotation.to_array());
    [x, y, z, qx, qy, qz, qw]
}

/// One primitive of a link, in the link frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Visual {
    /// `box` (size), `cylinder` (radius, length; along z), `sphere` (radius).
    pub shape: &'static str,
    pub size: [f64; 3],
    pub radius: f64,
    pub length: f64,
    /// Origin in the link frame: x, y, z, qx, qy, qz, qw.
    pub origin: [f64; 7],
    pub rgba: [f64; 4],
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LinkView {
    pub name: String,
    pub visuals: Vec<Visual>,
}

/// The ground: boxes [cx, cy, cz, sx, sy, sz, r, g, b] and triangle meshes.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct GroundView {
    pub boxes: Vec<[f32; 9]>,
    pub meshes: Vec<MeshView>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct MeshView {
    pub rgb: [f32; 3],
    /// x, y, z of every vertex, three per triangle.
    pub positions: Vec<f32>,
}

/// The timeline: one row per recorded step.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Timeline {
    pub t: Vec<f32>,
    pub cmd_vx: Vec<f32>,
    pub cmd_wz: Vec<f32>,
    pub vx: Vec<f32>,
    pub wz: Vec<f32>,
    /// Index into `policies` of the policy that ran at the step (-1: hold pose / none).
    pub policy: Vec<i32>,
    pub policies: Vec<String>,
    /// Index into `terrains` of the terrain estimate at the step (-1: none yet).
    pub terrain: Vec<i32>,
    pub terrains: Vec<String>,
}

#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ViewData {
    pub title: String,
    pub dt: f32,
    pub links: Vec<LinkView>,
    /// Per frame, the world pose of every link of `links`: 7 values each, in order.
    pub frames: Vec<Vec<f32>>,
    /// Sim time of each frame, s.
    pub frame_t: Vec<f32>,
    pub ground: GroundView,
    pub timeline: Timeline,
    /// What the page should say is missing (no markers, no /joint_targets, ...).
    pub warnings: Vec<String>,
    /// RGB of each terrain class, as the markers colour the ground
    /// (`loco_sim::terrain_visual::class_colour`): the timeline's terrain strip and the
    /// bands of the specialists use them too.
    pub class_colours: BTreeMap<String, [f32; 3]>,
}

fn class_colours() -> BTreeMap<String, [f32; 3]> {
    loco_sim::TerrainClass::ALL
        .iter()
        .map(|c| {
            let [r, g, b, _] = loco_sim::terrain_visual::class_colour(*c, false);
            (c.name().to_string(), [r, g, b])
        })
        .collect()
}

/// The visual primitives of every link of a URDF (materials by name or inline colour).
pub fn urdf_links(urdf: &str) -> Result<Vec<LinkView>, String> {
    let robot = urdf_rs::read_from_string(urdf).map_err(|e| format!("robot_description: not a readable URDF ({e})"))?;
    let named: HashMap<&str, [f64; 4]> =
        robot.materials.iter().filter_map(|mat| mat.color.as_ref().map(|c| (mat.name.as_str(), *c.rgba))).collect();
    let mut links = Vec::new();
    for l in &robot.links {
        let mut visuals = Vec::new();
        for v in &l.visual {
            let rgba = v
                .material
                .as_ref()
                .and_then(|mat| mat.color.as_ref().map(|c| *c.rgba).or_else(|| named.get(mat.name.as_str()).copied()))
                .unwrap_or([0.6, 0.6, 0.6, 1.0]);
            let origin = pose_values(&loco_sim::urdf_model::urdf_pose(&v.origin)).map(f64::from);
            let base = Visual { shape: "box", size: [0.0; 3], radius: 0.0, length: 0.0, origin, rgba };
            visuals.push(match &v.geometry {
                urdf_rs::Geometry::Box { size } => Visual { size: **size, ..base },
                urdf_rs::Geometry::Cylinder { radius, length } | urdf_rs::Geometry::Capsule { radius, length } => {
                    Visual { shape: "cylinder", radius: *radius, length: *length, ..base }
                }
                urdf_rs::Geometry::Sphere { radius } => Visual { shape: "sphere", radius: *radius, ..base },
                // A mesh file cannot travel inside the page: drawn as nothing.
                urdf_rs::Geometry::Mesh { .. } => continue,
            });
        }
        links.push(LinkView { name: l.name.clone(), visuals });
    }
    Ok(links)
}

/// World pose (in `root`) of `frame` through the tree `parent[child] = (parent, pose)`.
fn world_pose(frame: &str, root: &str, tree: &HashMap<String, (String, Pose)>) -> Option<Pose> {
    let mut chain = Vec::new();
    let mut f = frame;
    while f != root {
        let (p, t) = tree.get(f)?;
        chain.push(*t);
        f = p;
        if chain.len() > 64 {
            return None;
        }
    }
    Some(chain.iter().rev().fold(Pose::IDENTITY, |acc, t| acc * *t))
}

fn intern(names: &mut Vec<String>, name: &str) -> i32 {
    if name.is_empty() {
        return -1;
    }
    match names.iter().position(|n| n == name) {
        Some(i) => i as i32,
        None => {
            names.push(name.to_string());
            names.len() as i32 - 1
        }
    }
}

/// Everything the replay shows, from a recorded bag.
pub fn view_from_bag(path: &Path) -> Result<ViewData, String> {
    let mut urdf = None;
    let mut markers: Option<m::MarkerArray> = None;
    let mut statics: HashMap<String, (String, Pose)> = HashMap::new();
    let mut tf: BTreeMap<u64, Vec<m::TransformStamped>> = BTreeMap::new();
    let mut odom: BTreeMap<u64, (f32, f32)> = BTreeMap::new();
    let mut targets: BTreeMap<u64, m::JointTargets> = BTreeMap::new();
    let mut estimates: BTreeMap<u64, String> = BTreeMap::new();
    let visit = visit_messages(path, |topic, _, data| {
        match topic {
            "/robot_description" => urdf = Some(decode::<m::StringMsg>(topic, data)?.data),
            "/terrain/markers" => markers = Some(decode(topic, data)?),
            "/tf_static" => {
                for t in decode::<m::TFMessage>(topic, data)?.transforms {
                    statics.insert(t.child_frame_id.clone(), (t.header.frame_id.clone(), pose_of_msg(&t.transform)));
                }
            }
            "/tf" => {
                let msg: m::TFMessage = decode(topic, data)?;
                if let Some(first) = msg.transforms.first() {
                    tf.entry(step_of(&first.header.stamp)).or_default().extend(msg.transforms);
                }
            }
            "/odom" => {
                let o: m::Odometry = decode(topic, data)?;
                odom.insert(step_of(&o.header.stamp), (o.twist.twist.linear.x as f32, o.twist.twist.angular.z as f32));
            }
            "/joint_targets" => {
                // Bags from before JointTargets carried command and policy: no timeline rows.
                if let Ok(j) = decode::<m::JointTargets>(topic, data) {
                    targets.insert(j.step, j);
                }
            }
            "/terrain/estimate" => {
                let e: m::TerrainEstimate = decode(topic, data)?;
                estimates.insert(step_of(&e.header.stamp), e.terrain);
            }
            _ => {}
        }
        Ok(())
    })?;
    let mut warnings = Vec::new();
    if let Some((f, n)) = &visit.truncated {
        warnings.push(format!("the last split {} was cut short (a killed recorder): read up to message {n}", f.display()));
    }
    let urdf = urdf.ok_or_else(|| {
        format!("bag {}: no /robot_description (record it: the viewer draws the robot from the bag's URDF)", path.display())
    })?;
    let links = urdf_links(&urdf)?;
    if tf.is_empty() {
        return Err(format!("bag {}: no /tf messages (record /tf: the viewer poses the robot from it)", path.display()));
    }
    let root = ODOM_FRAME;
    let mut tree = statics.clone();
    let mut frames = Vec::with_capacity(tf.len());
    let mut frame_t = Vec::with_capacity(tf.len());
    let mut unposed: Vec<String> = Vec::new();
    for (step, transforms) in &tf {
        for t in transforms {
            tree.insert(t.child_frame_id.clone(), (t.header.frame_id.clone(), pose_of_msg(&t.transform)));
        }
        let mut poses = Vec::with_capacity(7 * links.len());
        for l in &links {
            let p = world_pose(&l.name, root, &tree).unwrap_or_else(|| {
                if !unposed.contains(&l.name) {
                    unposed.push(l.name.clone());
                }
                Pose::IDENTITY
            });
            poses.extend(pose_values(&p));
        }
        frames.push(poses);
        frame_t.push(*step as f32 * loco_sim::spec::POLICY_DT);
    }
    if !unposed.is_empty() {
        warnings.push(format!("no transform from odom to {} in the bag (drawn at the origin)", unposed.join(", ")));
    }
    let ground = match &markers {
        Some(ma) => ground_from_markers(ma),
        None => {
            warnings.push("no /terrain/markers in the bag: the ground is not drawn".into());
            GroundView::default()
        }
    };
    let mut tl = Timeline::default();
    let mut last_estimate = -1;
    for (step, (vx, wz)) in &odom {
        tl.t.push(*step as f32 * loco_sim::spec::POLICY_DT);
        tl.vx.push(*vx);
        tl.wz.push(*wz);
        // The targets answering this step carry the command and the policy that ran.
        let (cvx, cwz, pol) = match targets.get(step) {
            Some(j) => (j.command_vx, j.command_wz, intern(&mut tl.policies, &j.policy_name)),
            None => (f32::NAN, f32::NAN, -1),
        };
        tl.cmd_vx.push(cvx);
        tl.cmd_wz.push(cwz);
        tl.policy.push(pol);
        if let Some(e) = estimates.get(step) {
            last_estimate = intern(&mut tl.terrains, e);
        }
        tl.terrain.push(last_estimate);
    }
    if targets.is_empty() {
        warnings.push("no /joint_targets with command and policy in the bag: no command or policy on the timeline".into());
    }
    Ok(ViewData {
        title: path.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_default(),
        dt: loco_sim::spec::POLICY_DT,
        links,
        frames,
        frame_t,
        ground,
        timeline: tl,
        warnings,
        class_colours: class_colours(),
    })
}

/// Records an in-process run (`loco-eval track --record-view`) step by step: what the
/// bag would have held, taken straight from the simulator.
pub struct ViewRecorder {
    links: Vec<LinkView>,
    statics: HashMap<String, (String, Pose)>,
    base_frame: String,
    frames: Vec<Vec<f32>>,
    frame_t: Vec<f32>,
    timeline: Timeline,
}

impl ViewRecorder {
    pub fn new(model: &loco_sim::RobotModel) -> Result<Self, String> {
        let statics = model.fixed_link_transforms().into_iter().map(|(p, c, t, q)| (c, (p, pose_of_parts(t, q)))).collect();
        Ok(Self {
            links: urdf_links(&model.urdf_text)?,
            statics,
            base_frame: model.base_frame().to_string(),
            frames: vec![],
            frame_t: vec![],
            timeline: Timeline::default(),
        })
    }

    /// The state after a step at sim time `t`, the command given and the policy that ran.
    pub fn record(&mut self, env: &loco_sim::SimEnv, t: f32, command: (f32, f32), policy: &str) {
        let s = env.state();
        let mut tree = self.statics.clone();
        tree.insert(self.base_frame.clone(), (ODOM_FRAME.into(), pose_of_parts(s.base_pos, s.base_quat)));
        for (p, c, t, q) in env.link_transforms() {
            tree.insert(c, (p, pose_of_parts(t, q)));
        }
        let mut poses = Vec::with_capacity(7 * self.links.len());
        for l in &self.links {
            poses.extend(pose_values(&world_pose(&l.name, ODOM_FRAME, &tree).unwrap_or(Pose::IDENTITY)));
        }
        self.frames.push(poses);
        self.frame_t.push(t);
        let tl = &mut self.timeline;
        tl.t.push(t);
        tl.cmd_vx.push(command.0);
        tl.cmd_wz.push(command.1);
        tl.vx.push(s.base_lin_vel[0]);
        tl.wz.push(s.base_ang_vel[2]);
        let pi = intern(&mut tl.policies, policy);
        tl.policy.push(pi);
        let ti = intern(&mut tl.terrains, s.terrain_class.name());
        tl.terrain.push(ti);
    }

    /// The page data, with the ground drawn from the simulator's own terrain.
    pub fn finish(self, terrain: &loco_sim::Terrain, title: String) -> ViewData {
        ViewData {
            title,
            dt: loco_sim::spec::POLICY_DT,
            links: self.links,
            frames: self.frames,
            frame_t: self.frame_t,
            ground: ground_from_terrain(terrain),
            timeline: self.timeline,
            warnings: vec![],
            class_colours: class_colours(),
        }
    }
}

/// The ground of a terrain as the markers would carry it (`terrain_visual`).
pub fn ground_from_terrain(terrain: &loco_sim::Terrain) -> GroundView {
    use loco_sim::terrain_visual::{class_colour, terrain_visual};
    let v = terrain_visual(terrain);
    let mut g = GroundView::default();
    for b in &v.boxes {
        let [r, gg, bb, _] = class_colour(b.class, b.floor);
        g.boxes.push([b.center[0], b.center[1], b.center[2], b.size[0], b.size[1], b.size[2], r, gg, bb]);
    }
    for mesh in &v.meshes {
        let [r, gg, bb, _] = class_colour(mesh.class, false);
        g.meshes.push(MeshView { rgb: [r, gg, bb], positions: mesh.triangles.iter().flatten().flatten().copied().collect() });
    }
    g
}

/// Boxes from CUBE markers, meshes from TRIANGLE_LIST markers (other types are skipped).
pub fn ground_from_markers(ma: &m::MarkerArray) -> GroundView {
    let mut g = GroundView::default();
    for mk in &ma.markers {
        let c = [mk.color.r, mk.color.g, mk.color.b];
        let p = &mk.pose.position;
        if mk.type_ == m::Marker::CUBE {
            let s = &mk.scale;
            let [r, gg, b] = c;
            g.boxes.push([p.x as f32, p.y as f32, p.z as f32, s.x as f32, s.y as f32, s.z as f32, r, gg, b]);
        } else if mk.type_ == m::Marker::TRIANGLE_LIST {
            let positions = mk.points.iter().flat_map(|q| [q.x + p.x, q.y + p.y, q.z + p.z].map(|v| v as f32)).collect();
            g.meshes.push(MeshView { rgb: c, positions });
        }
    }
    g
}

/// The self-contained page: the template with three.js and the data inlined.
pub fn render_html(data: &ViewData) -> Result<String, String> {
    if THREE_JS.is_empty() {
        return Err(
            "loco-eval was built without three.js: run `npm ci --prefix viewer` (launch_scripts/setup_viewer.sh) and rebuild".into()
        );
    }
    let json = serde_json::to_string(data).map_err(|e| e.to_string())?;
    // Inside <script>, "</" would end the element: JSON allows "<\/" for it.
    let json = json.replace("</", "<\\/");
    let three = format!(
        "<script>\n// three.js r{} (MIT), CommonJS build inlined\nvar module = {{ exports: {{}} }};\n(function (module, exports) {{\n{}\n}})(module, module.exports);\nvar THREE = module.exports;\n</script>",
        three_revision(),
        THREE_JS.replace("</script", "<\\/script")
    );
    let title = data.title.replace('&', "&amp;").replace('<', "&lt;");
    Ok(TEMPLATE
        .replace("<!--TITLE-->", &title)
        .replace("<!--THREE-->", &three)
        .replace("<!--DATA-->", &format!("<script id=\"run-data\" type=\"application/json\">{json}</script>")))
}

fn three_revision() -> &'static str {
    THREE_JS.split("const REVISION = '").nth(1).and_then(|s| s.split('\'').next()).unwrap_or("?")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn world_poses_compose_down_the_frame_tree() {
        // base 1 m along x and turned 90 degrees about z; its child 1 m along the base's x.
        let yaw90 = Pose::from_parts(Vector::new(1.0, 0.0, 0.0), Rotation::from_axis_angle(Vector::Z, std::f32::consts::FRAC_PI_2));
        let child = Pose::from_parts(Vector::new(1.0, 0.0, 0.0), Rotation::IDENTITY);
        let back = Pose::from_parts(Vector::ZERO, Rotation::from_axis_angle(Vector::Z, -std::f32::consts::FRAC_PI_2));
        let tree: HashMap<String, (String, Pose)> = [("base", ("odom", yaw90)), ("leg", ("base", child)), ("foot", ("leg", back))]
            .map(|(c, (p, t))| (c.to_string(), (p.to_string(), t)))
            .into();
        let w = world_pose("leg", ODOM_FRAME, &tree).unwrap().translation;
        assert!((w.x - 1.0).abs() < 1e-6 && (w.y - 1.0).abs() < 1e-6, "{w:?}");
        let foot = world_pose("foot", ODOM_FRAME, &tree).unwrap();
        assert!((foot.rotation.w.abs() - 1.0).abs() < 1e-6, "{:?}", foot.rotation);
        assert!(world_pose("nowhere", ODOM_FRAME, &tree).is_none());
    }

    #[test]
    fn the_shipped_urdf_gives_every_collider_link_a_visual() {
        let text = std::fs::read_to_string(loco_sim::urdf_model::default_urdf_path()).unwrap();
        let links = urdf_links(&text).unwrap();
        let visual = |n: &str| links.iter().find(|l| l.name == n).map(|l| l.visuals.len()).unwrap_or(0);
        assert_eq!(visual("base_link"), 1);
        for leg in ["LF", "RF", "LH", "RH"] {
            for part in ["THIGH", "SHANK", "FOOT"] {
                assert_eq!(visual(&format!("{leg}_{part}")), 1, "{leg}_{part}");
            }
        }
        let foot = &links.iter().find(|l| l.name == "LF_FOOT").unwrap().visuals[0];
        assert_eq!(foot.shape, "sphere");
        assert!((foot.radius - 0.031455).abs() < 1e-9 && foot.rgba[0] < 0.2);
    }
}
