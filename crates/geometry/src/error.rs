//! The one error type of this crate. Every variant names what was wrong
//! (the file, the link, the joint, the parameter) so that a service can turn
//! it into a precise status and a CLI into a message naming the input.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("URDF {what}: {reason}")]
    Urdf { what: String, reason: String },
    #[error("mesh {path}: {reason}")]
    Mesh { path: String, reason: String },
    #[error("joint vector: expected {expected} values, got {got}")]
    JointCount { expected: usize, got: usize },
    #[error("{what}: value {index} is not finite")]
    NonFinite { what: String, index: usize },
    #[error("unknown joint {0:?}")]
    UnknownJoint(String),
    #[error("unknown link {0:?}")]
    UnknownLink(String),
    #[error("{what} is empty")]
    Empty { what: String },
    #[error("{name}: {reason}")]
    InvalidParameter { name: String, reason: String },
}
