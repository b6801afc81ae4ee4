//! `locomotion_msgs`: the ROS 2 messages of the stack as serde types, fields in
//! .msg order (that is what CDR serialisation needs), plus the message
//! definitions that bags embed so any reader decodes them without our code.
//!
//! Standard messages used: builtin_interfaces/Time, std_msgs/{Header, String},
//! geometry_msgs/{Vector3, Quaternion, Point, Pose, PoseWithCovariance, Twist,
//! TwistWithCovariance, Transform, TransformStamped}, sensor_msgs/{JointState, Imu},
//! nav_msgs/Odometry, tf2_msgs/TFMessage, rosgraph_msgs/Clock,
//! diagnostic_msgs/{DiagnosticArray, DiagnosticStatus, KeyValue},
//! visualization_msgs/{MarkerArray, Marker, UVCoordinate, MeshFile} (with
//! std_msgs/ColorRGBA, builtin_interfaces/Duration, sensor_msgs/CompressedImage).
//! Custom (`msg/*.msg`): TerrainEstimate, PolicySelection, JointTargets.

use serde::de::{SeqAccess, Visitor};
use serde::ser::SerializeTuple;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A ROS message type: its full name and its .msg definition.
pub trait RosMessage {
    /// `pkg/msg/Type`.
    const TYPE_NAME: &'static str;
    /// The .msg text.
    const DEFINITION: &'static str;
    /// Direct dependencies as `pkg/msg/Type`.
    const DEPENDENCIES: &'static [&'static str];
}

/// Fixed-size float64 array (`float64[N]`): CDR writes it without a length.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct F64Array<const N: usize>(pub [f64; N]);

impl<const N: usize> Default for F64Array<N> {
    fn default() -> Self {
        Self([0.0; N])
    }
}

impl<const N: usize> Serialize for F64Array<N> {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for v in &self.0 {
            t.serialize_element(v)?;
        }
        t.end()
    }
}

impl<'de, const N: usize> Deserialize<'de> for F64Array<N> {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V<const N: usize>;
        impl<'de, const N: usize> Visitor<'de> for V<N> {
            type Value = F64Array<N>;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "{N} float64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Self::Value, A::Error> {
                let mut a = [0.0; N];
                for (i, v) in a.iter_mut().enumerate() {
                    *v = seq.next_element()?.ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(F64Array(a))
            }
        }
        d.deserialize_tuple(N, V::<N>)
    }
}

macro_rules! ros_message {
    ($t:ty, $name:literal, $def:expr, [$($dep:literal),*]) => {
        impl RosMessage for $t {
            const TYPE_NAME: &'static str = $name;
            const DEFINITION: &'static str = $def;
            const DEPENDENCIES: &'static [&'static str] = &[$($dep),*];
        }
    };
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}
ros_message!(Time, "builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n", []);

impl Time {
    pub fn from_secs(t: f64) -> Self {
        let sec = t.floor();
        Self { sec: sec as i32, nanosec: (((t - sec) * 1e9).round() as u32).min(999_999_999) }
    }
    pub fn as_secs(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
    pub fn as_nanos(&self) -> u64 {
        (self.sec as i64 * 1_000_000_000 + self.nanosec as i64).max(0) as u64
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}
ros_message!(Header, "std_msgs/msg/Header", "builtin_interfaces/Time stamp\nstring frame_id\n", ["builtin_interfaces/msg/Time"]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMsg {
    pub data: String,
}
ros_message!(StringMsg, "std_msgs/msg/String", "string data\n", []);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}
ros_message!(Vector3, "geometry_msgs/msg/Vector3", "float64 x\nfloat64 y\nfloat64 z\n", []);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}
ros_message!(Point, "geometry_msgs/msg/Point", "float64 x\nfloat64 y\nfloat64 z\n", []);

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}
impl Default for Quaternion {
    fn default() -> Self {
        Self { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}
ros_message!(Quaternion, "geometry_msgs/msg/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n", []);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}
ros_message!(
    Pose,
    "geometry_msgs/msg/Pose",
    "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    ["geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: F64Array<36>,
}
ros_message!(
    PoseWithCovariance,
    "geometry_msgs/msg/PoseWithCovariance",
    "geometry_msgs/Pose pose\nfloat64[36] covariance\n",
    ["geometry_msgs/msg/Pose"]
);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}
ros_message!(
    Twist,
    "geometry_msgs/msg/Twist",
    "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    ["geometry_msgs/msg/Vector3"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: F64Array<36>,
}
ros_message!(
    TwistWithCovariance,
    "geometry_msgs/msg/TwistWithCovariance",
    "geometry_msgs/Twist twist\nfloat64[36] covariance\n",
    ["geometry_msgs/msg/Twist"]
);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}
ros_message!(
    Transform,
    "geometry_msgs/msg/Transform",
    "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    ["geometry_msgs/msg/Vector3", "geometry_msgs/msg/Quaternion"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}
ros_message!(
    TransformStamped,
    "geometry_msgs/msg/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    ["std_msgs/msg/Header", "geometry_msgs/msg/Transform"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}
ros_message!(TFMessage, "tf2_msgs/msg/TFMessage", "geometry_msgs/TransformStamped[] transforms\n", ["geometry_msgs/msg/TransformStamped"]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}
ros_message!(
    JointState,
    "sensor_msgs/msg/JointState",
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    ["std_msgs/msg/Header"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Imu {
    pub header: Header,
    pub orientation: Quaternion,
    pub orientation_covariance: F64Array<9>,
    pub angular_velocity: Vector3,
    pub angular_velocity_covariance: F64Array<9>,
    pub linear_acceleration: Vector3,
    pub linear_acceleration_covariance: F64Array<9>,
}
ros_message!(Imu, "sensor_msgs/msg/Imu", "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n", [
    "std_msgs/msg/Header",
    "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Vector3"
]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}
ros_message!(
    Odometry,
    "nav_msgs/msg/Odometry",
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
    ["std_msgs/msg/Header", "geometry_msgs/msg/PoseWithCovariance", "geometry_msgs/msg/TwistWithCovariance"]
);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}
ros_message!(Clock, "rosgraph_msgs/msg/Clock", "builtin_interfaces/Time clock\n", ["builtin_interfaces/msg/Time"]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TerrainEstimate {
    pub header: Header,
    pub terrain: String,
    pub class_id: u8,
    pub confidence: f32,
    pub probabilities: Vec<f32>,
    pub source: String,
}
ros_message!(TerrainEstimate, "locomotion_msgs/msg/TerrainEstimate", include_str!("../msg/TerrainEstimate.msg"), ["std_msgs/msg/Header"]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PolicySelection {
    pub header: Header,
    pub policy_name: String,
    pub policy_index: u32,
    pub terrain: String,
    pub fallback: bool,
    pub switch_count: u32,
}
ros_message!(PolicySelection, "locomotion_msgs/msg/PolicySelection", include_str!("../msg/PolicySelection.msg"), ["std_msgs/msg/Header"]);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct JointTargets {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub kp: Vec<f64>,
    pub kd: Vec<f64>,
    pub step: u64,
    pub command_vx: f32,
    pub command_wz: f32,
    pub policy_name: String,
}
ros_message!(JointTargets, "locomotion_msgs/msg/JointTargets", include_str!("../msg/JointTargets.msg"), ["std_msgs/msg/Header"]);

/// (type name, definition, dependencies) of every message this crate knows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}
ros_message!(KeyValue, "diagnostic_msgs/msg/KeyValue", "string key\nstring value\n", []);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// OK 0, WARN 1, ERROR 2, STALE 3.
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}
ros_message!(
    DiagnosticStatus,
    "diagnostic_msgs/msg/DiagnosticStatus",
    "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
    ["diagnostic_msgs/msg/KeyValue"]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}
ros_message!(
    DiagnosticArray,
    "diagnostic_msgs/msg/DiagnosticArray",
    "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n",
    ["std_msgs/msg/Header", "diagnostic_msgs/msg/DiagnosticStatus"]
);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}
ros_message!(Duration, "builtin_interfaces/msg/Duration", "int32 sec\nuint32 nanosec\n", []);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRGBA {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}
ros_message!(ColorRGBA, "std_msgs/msg/ColorRGBA", "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n", []);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}
ros_message!(
    CompressedImage,
    "sensor_msgs/msg/CompressedImage",
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    ["std_msgs/msg/Header"]
);

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UVCoordinate {
    pub u: f32,
    pub v: f32,
}
ros_message!(UVCoordinate, "visualization_msgs/msg/UVCoordinate", "float32 u\nfloat32 v\n", []);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}
ros_message!(MeshFile, "visualization_msgs/msg/MeshFile", "string filename\nuint8[] data\n", []);

/// visualization_msgs/Marker as ROS 2 Jazzy and later define it (texture, uv and
/// mesh_file fields included: CDR needs every field in order).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    /// CUBE 1, TRIANGLE_LIST 11, ...
    pub type_: i32,
    /// ADD 0, DELETE 2, DELETEALL 3.
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRGBA,
    /// 0: forever.
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Point>,
    pub colors: Vec<ColorRGBA>,
    pub texture_resource: String,
    pub texture: CompressedImage,
    pub uv_coordinates: Vec<UVCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}
impl Marker {
    pub const CUBE: i32 = 1;
    pub const TRIANGLE_LIST: i32 = 11;
    pub const ADD: i32 = 0;
}
ros_message!(
    Marker,
    "visualization_msgs/msg/Marker",
    "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\nint32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\nstd_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\nUVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\nMeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    [
        "std_msgs/msg/Header",
        "geometry_msgs/msg/Pose",
        "geometry_msgs/msg/Vector3",
        "std_msgs/msg/ColorRGBA",
        "builtin_interfaces/msg/Duration",
        "geometry_msgs/msg/Point",
        "sensor_msgs/msg/CompressedImage",
        "visualization_msgs/msg/UVCoordinate",
        "visualization_msgs/msg/MeshFile"
    ]
);

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}
ros_message!(MarkerArray, "visualization_msgs/msg/MarkerArray", "Marker[] markers\n", ["visualization_msgs/msg/Marker"]);

pub fn registry() -> Vec<(&'static str, &'static str, &'static [&'static str])> {
    macro_rules! e {
        ($($t:ty),*) => { vec![$((<$t>::TYPE_NAME, <$t>::DEFINITION, <$t>::DEPENDENCIES)),*] };
    }
    e!(
        Time,
        Header,
        StringMsg,
        Vector3,
        Point,
        Quaternion,
        Pose,
        PoseWithCovariance,
        Twist,
        TwistWithCovariance,
        Transform,
        TransformStamped,
        TFMessage,
        JointState,
        Imu,
        Odometry,
        Clock,
        KeyValue,
        DiagnosticStatus,
        DiagnosticArray,
        Duration,
        ColorRGBA,
        CompressedImage,
        UVCoordinate,
        MeshFile,
        Marker,
        MarkerArray,
        TerrainEstimate,
        PolicySelection,
        JointTargets
    )
}

/// The `ros2msg` schema text rosbag2 embeds for a type: its definition, then for
/// every transitive dependency a line of 80 `=`, `MSG: pkg/Type`, and its text.
pub fn schema_text(type_name: &str) -> Option<String> {
    let reg = registry();
    let find = |n: &str| reg.iter().find(|(t, _, _)| *t == n).copied();
    let (_, def, deps) = find(type_name)?;
    let mut out = def.to_string();
    let mut seen: Vec<&str> = vec![];
    let mut stack: Vec<&str> = deps.iter().rev().copied().collect();
    while let Some(d) = stack.pop() {
        if seen.contains(&d) {
            continue;
        }
        seen.push(d);
        let (_, ddef, ddeps) = find(d)?;
        out.push_str(&"=".repeat(80));
        out.push('\n');
        out.push_str(&format!("MSG: {}\n", d.replace("/msg/", "/")));
        out.push_str(ddef);
        stack.extend(ddeps.iter().rev());
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_includes_transitive_dependencies_once() {
        let s = schema_text("nav_msgs/msg/Odometry").unwrap();
        for d in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "geometry_msgs/Pose",
            "geometry_msgs/Point",
            "geometry_msgs/Twist",
            "geometry_msgs/Vector3",
        ] {
            assert_eq!(s.matches(&format!("MSG: {d}\n")).count(), 1, "{d} in\n{s}");
        }
        assert!(schema_text("locomotion_msgs/msg/JointTargets").unwrap().contains("uint64 step"));
        assert!(schema_text("nope/msg/X").is_none());
    }

    #[test]
    fn time_conversions() {
        let t = Time::from_secs(12.25);
        assert_eq!((t.sec, t.nanosec), (12, 250_000_000));
        assert_eq!(t.as_nanos(), 12_250_000_000);
    }
}
