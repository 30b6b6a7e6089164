//! The gateway's errors and their one mapping to gRPC statuses.

use std::net::SocketAddr;
use std::time::Duration;

use cordvip_proto::convert::FieldError;
use tonic::{Code, Status};

#[derive(Debug, thiserror::Error)]
pub enum GatewayError {
    #[error(transparent)]
    Field(#[from] FieldError),
    /// The request cannot be served in the session's or model's state.
    #[error("{0}")]
    Precondition(String),
    #[error("unknown session {0:?}")]
    UnknownSession(String),
    #[error("no {0} replica is reachable (none resolved, or all failed)")]
    NoReplica(&'static str),
    #[error("{stage} ({replica}): {}", status.message())]
    Backend {
        stage: &'static str,
        replica: SocketAddr,
        status: Status,
    },
    #[error("{stage} ({replica}) did not answer within {timeout:?}")]
    BackendTimeout {
        stage: &'static str,
        replica: SocketAddr,
        timeout: Duration,
    },
    #[error("the step did not finish within {0:?}")]
    StepTimeout(Duration),
    /// A backend answered with something the gateway cannot use: a bug or
    /// a replica of another model.
    #[error("{stage} replied with an unusable message: {reason}")]
    BadReply { stage: &'static str, reason: String },
    #[error("gateway is warming up: {0}")]
    NotReady(String),
    #[error("gateway at capacity: {0} steps in flight; retry later")]
    Overloaded(usize),
    /// A Session stream's observation that waited behind the running step
    /// until a newer one pushed it out of the full queue.
    #[error(
        "superseded by observation {newer_seq}: the session queue ({queue}) was full behind the running step, so the oldest waiting observation is dropped"
    )]
    Superseded { newer_seq: u64, queue: usize },
    #[error("rate limit of {per_sec} steps/s exceeded for client {client:?}")]
    RateLimited { client: String, per_sec: f64 },
}

impl GatewayError {
    /// Failures another replica may not have: the replica is gone, shed
    /// the call, or was too slow.
    pub fn is_retryable(&self) -> bool {
        match self {
            Self::Backend { status, .. } => matches!(
                status.code(),
                Code::Unavailable | Code::ResourceExhausted | Code::Aborted | Code::Unknown
            ),
            Self::BackendTimeout { .. } => true,
            _ => false,
        }
    }

    /// Failures that say the replica itself is gone or stuck (not that it
    /// is busy): it is left out for a while ([`crate::replicas`]).
    pub fn ejects_replica(&self) -> bool {
        match self {
            Self::Backend { status, .. } => status.code() == Code::Unavailable,
            Self::BackendTimeout { .. } => true,
            _ => false,
        }
    }

    /// Failures that say the replica serves another model than the
    /// request expects (a restart with another bundle): it gets no step
    /// until it is admitted again ([`crate::backends::Backends::refresh`]).
    pub fn withdraws_replica(&self) -> bool {
        matches!(self, Self::Backend { status, .. } if status.code() == Code::Aborted)
    }

    /// The status code a backend's reply maps to, if this came from one.
    pub fn backend_code(&self) -> Option<Code> {
        match self {
            Self::Backend { status, .. } => Some(status.code()),
            _ => None,
        }
    }

    /// The status code the caller gets for this error.
    pub fn code(&self) -> Code {
        match self {
            GatewayError::Field(_) => Code::InvalidArgument,
            GatewayError::Precondition(_) => Code::FailedPrecondition,
            GatewayError::UnknownSession(_) => Code::NotFound,
            GatewayError::NoReplica(_) | GatewayError::NotReady(_) => Code::Unavailable,
            // The caller's input was wrong as the backend saw it, or the
            // object it names is unknown: keep the backend's verdict.
            GatewayError::Backend { status, .. } => match status.code() {
                c @ (Code::InvalidArgument
                | Code::NotFound
                | Code::FailedPrecondition
                | Code::OutOfRange
                | Code::ResourceExhausted
                | Code::DeadlineExceeded) => c,
                _ => Code::Unavailable,
            },
            GatewayError::BackendTimeout { .. } | GatewayError::StepTimeout(_) => {
                Code::DeadlineExceeded
            }
            GatewayError::BadReply { .. } => Code::Internal,
            GatewayError::Overloaded(_)
            | GatewayError::Superseded { .. }
            | GatewayError::RateLimited { .. } => Code::ResourceExhausted,
        }
    }
}

impl From<GatewayError> for Status {
    fn from(error: GatewayError) -> Self {
        Status::new(error.code(), error.to_string())
    }
}
