//! Errors of the policy engine and worker, and their one mapping to gRPC
//! statuses.

use cordvip_bundle::BundleError;
use cordvip_proto::convert::FieldError;

#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// The bundle loaded but cannot be served.
    #[error("{0}")]
    Setup(String),
    #[error("policy queue is full ({0} requests waiting); retry later")]
    QueueFull(usize),
    /// A batch failed; every request in it gets this.
    #[error("policy inference failed: {0}")]
    Inference(String),
    #[error("policy worker stopped")]
    WorkerGone,
}

impl From<PolicyError> for tonic::Status {
    fn from(error: PolicyError) -> Self {
        let message = error.to_string();
        match error {
            PolicyError::Field(_) => tonic::Status::invalid_argument(message),
            PolicyError::QueueFull(_) => tonic::Status::resource_exhausted(message),
            PolicyError::WorkerGone => tonic::Status::unavailable(message),
            PolicyError::Setup(_) => tonic::Status::failed_precondition(message),
            PolicyError::Bundle(_) | PolicyError::Inference(_) => tonic::Status::internal(message),
        }
    }
}
