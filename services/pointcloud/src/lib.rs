//! The point-cloud service: the paper's interaction-aware clouds as a gRPC
//! service, batched over frames.
//!
//! - [`config`]: the service's one config type (flags, env vars, defaults).
//! - [`engine`]: the domain operations on decoded values (hand clouds, object
//!   clouds, contact maps, scene clouds), usable without RPC.
//! - `service`: the tonic implementation: decode, run on the blocking pool,
//!   encode; the only place that builds a `Status`.

pub mod config;
pub mod engine;
mod error;
mod service;

use std::future::Future;
use std::sync::Arc;

use cordvip_proto::v1::point_cloud_service_server::PointCloudServiceServer;
use tokio::net::TcpListener;

pub use config::{PointCloudConfig, RobotArgs};
pub use engine::PointCloudEngine;
pub use error::EngineError;

/// The name health checks use for this service.
pub const SERVICE_NAME: &str = "cordvip.v1.PointCloudService";
/// The service's name in traces (`service.name`) and metrics (`service`).
pub const TELEMETRY_NAME: &str = "cordvip-pointcloud";

/// Builds the engine (loads the robot, samples the links, chooses the fixed
/// subset), then serves until `shutdown`. Health is NOT_SERVING until the
/// engine is ready.
pub async fn serve(
    listener: TcpListener,
    config: PointCloudConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let max_message_bytes = config.server.max_message_bytes;
    let starting = cordvip_rpc::Starting::new(
        SERVICE_NAME,
        TELEMETRY_NAME,
        &config.server,
        config.telemetry.metrics_listen,
    )
    .await?;
    let engine = tokio::task::spawn_blocking(move || PointCloudEngine::new(&config))
        .await
        .map_err(|e| ServeError::Startup(e.to_string()))??
        .with_metrics(starting.metrics.clone());
    let service = PointCloudServiceServer::new(service::PointCloudRpc::new(Arc::new(engine)))
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(max_message_bytes);
    starting.serve(listener, service, shutdown).await?;
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("point-cloud service cannot start: {0}")]
    Engine(#[from] EngineError),
    #[error("point-cloud service cannot start: {0}")]
    Startup(String),
    #[error(transparent)]
    Rpc(#[from] cordvip_rpc::RpcError),
}
