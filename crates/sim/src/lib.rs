//! `loco-sim`: the ANYmal-D simulation core (no ROS).
//!
//! - [`spec`]: the robot contract (joint order, default pose, timing): one source of truth.
//! - [`urdf_model`]: URDF -> reduced rigid-body model (fixed links lumped).
//! - [`actuator`]: PD with the DC-motor torque-speed clip.
//! - [`physics`]: solver settings (fast vs rapier default) and collision groups.
//! - [`terrain`], [`ground`], [`track`]: terrain classes, generators, class map, tracks.
//! - [`robot`], [`env`], [`vec_env`]: the multibody robot, one env, N envs on all cores.
//! - [`wave_contact`]: the feet's one analytic contact on waves.

pub mod actuator;
pub mod env;
pub mod error;
pub mod ground;
pub mod patterns;
pub mod physics;
pub mod robot;
pub mod spec;
pub mod terrain;
pub mod terrain_visual;
pub mod track;
pub mod urdf_model;
pub mod vec_env;
pub mod wave_contact;

pub use actuator::ActuatorConfig;
pub use env::{pose_fallen, projected_gravity, to_base_frame, yaw_of, EnvConfig, RobotState, Scenario, SimEnv};
pub use error::{SimError, SimResult};
pub use physics::SolverSettings;
pub use terrain::{Crossings, Range, Terrain, TerrainClass, TerrainParams, TerrainRanges};
pub use track::Track;
pub use urdf_model::RobotModel;
pub use vec_env::VecEnv;

/// The repository root (for the shipped assets), resolved from this crate's
/// location at build time, overridable with `LOCO_REPO_ROOT` for installed binaries.
pub fn repo_root() -> std::path::PathBuf {
    if let Ok(p) = std::env::var("LOCO_REPO_ROOT") {
        return p.into();
    }
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}
