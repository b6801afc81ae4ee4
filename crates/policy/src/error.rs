use thiserror::Error;

#[derive(Debug, Error)]
pub enum PolicyError {
    #[error("invalid observation: {0}")]
    InvalidObservation(String),
    #[error("invalid action: {0}")]
    InvalidAction(String),
    #[error("policy manifest {path}: {msg}")]
    Manifest { path: String, msg: String },
    #[error("policy '{name}' does not match the contract this program expects:\n  {}", .differences.join("\n  "))]
    ContractMismatch { name: String, differences: Vec<String> },
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
    #[error("policy file {path}: {msg}")]
    PolicyFile { path: String, msg: String },
}

pub type PolicyResult<T> = Result<T, PolicyError>;
