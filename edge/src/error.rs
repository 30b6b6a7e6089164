//! The agent's one error type: each variant says which part failed, so
//! `cordvip edge` can print one line a user can act on.

use crate::config::ConfigError;
use crate::drivers::DriverError;
use crate::recording::RecordingError;
use crate::safety::LimitsError;
use crate::session::SessionError;

#[derive(Debug, thiserror::Error)]
pub enum EdgeError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("joint limits: {0}")]
    Limits(#[from] LimitsError),
    #[error("driver: {0}")]
    Driver(#[from] DriverError),
    #[error("gateway: {0}")]
    Session(#[from] SessionError),
    #[error("gateway TLS: {0}")]
    GatewayTls(#[from] cordvip_rpc::TlsError),
    #[error("recording: {0}")]
    Recording(#[from] RecordingError),
    #[error("point-cloud service {url}: {reason}")]
    PointCloud { url: String, reason: String },
    #[error("{0}")]
    Internal(String),
}
