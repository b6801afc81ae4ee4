//! Errors of the simulation crate. Each says what is wrong and what to do.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(
        "cannot read robot description {path}: {source}. Pass the path of a URDF file (the shipped one is assets/anymal_d/anymal_d.urdf)"
    )]
    UrdfIo { path: PathBuf, source: std::io::Error },
    #[error("robot description is not valid URDF: {0}")]
    UrdfParse(String),
    #[error("robot description does not fit the ANYmal-D contract: {0}")]
    UrdfShape(String),
    #[error("unknown terrain class '{0}': expected one of flat, flat_oil, waves, stepping_stones, boxes")]
    UnknownTerrain(String),
    #[error("invalid terrain parameters: {0}")]
    TerrainParams(String),
    #[error("cannot read track file {path}: {source}")]
    TrackIo { path: PathBuf, source: std::io::Error },
    #[error("track file {path} is not valid: {msg}")]
    Track { path: PathBuf, msg: String },
    #[error("invalid action: {0}")]
    InvalidAction(String),
    #[error("env index {index} out of range (have {count} envs)")]
    EnvIndex { index: usize, count: usize },
}

pub type SimResult<T> = Result<T, SimError>;
