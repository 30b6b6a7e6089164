//! The one error type of bundle loading and inference. Every refusal names
//! what it refuses: the manifest key, the graph file, or the graph tensor.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    // The cause is part of the message (it reaches clients as a status
    // message) and deliberately not a `source`, so error chains do not
    // print it twice.
    #[error("{}: {error}", path.display())]
    Io {
        path: PathBuf,
        error: std::io::Error,
    },
    #[error("{}: not valid JSON: {error}", path.display())]
    Json {
        path: PathBuf,
        error: serde_json::Error,
    },
    /// `schema_version` is not one this reader implements.
    #[error(
        "{}: schema_version {found} is not supported: this reader knows schema_version {known} only \
         (a bundle from a newer cordvip-train needs a newer service; an older one, \
         `cordvip-train export` of its checkpoint again)",
        path.display()
    )]
    SchemaVersion {
        path: PathBuf,
        found: String,
        known: u32,
    },
    /// A manifest key that is missing, unknown, mistyped or inconsistent.
    #[error("{}: `{key}`: {reason}", path.display())]
    Manifest {
        path: PathBuf,
        key: String,
        reason: String,
    },
    #[error("graph `{graph}`: file {} is missing (manifest key graphs.{graph}.file)", path.display())]
    MissingGraph { graph: String, path: PathBuf },
    /// ONNX Runtime could not open a graph file.
    #[error("graph `{graph}` ({}): {reason}", path.display())]
    GraphLoad {
        graph: String,
        path: PathBuf,
        reason: String,
    },
    /// A graph's declared input or output disagrees with the manifest.
    #[error(
        "graph `{graph}`, tensor `{tensor}`: the manifest says {expected}, the graph declares {found}"
    )]
    GraphMismatch {
        graph: String,
        tensor: String,
        expected: String,
        found: String,
    },
    /// The ONNX Runtime shared library cannot be found or loaded.
    #[error("ONNX Runtime library: {0}")]
    Library(String),
    #[error("execution provider `{provider}`: {reason}")]
    ExecutionProvider { provider: String, reason: String },
    /// A run failed, or produced something the manifest does not allow.
    #[error("graph `{graph}`: inference failed: {reason}")]
    Inference { graph: String, reason: String },
}

impl BundleError {
    pub(crate) fn inference(graph: &str, reason: impl std::fmt::Display) -> Self {
        Self::Inference {
            graph: graph.to_owned(),
            reason: reason.to_string(),
        }
    }
}
