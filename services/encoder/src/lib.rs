//! The encoder service: a model bundle's frame_encoder and window_fusion
//! graphs as a gRPC service. Frames are encoded once and the caller keeps
//! the features, so replicas stay stateless.
//!
//! - [`config`]: the service's one config type (flags, env vars, defaults).
//! - [`engine`]: normalization and the two graphs on decoded values.
//! - `service`: the tonic implementation; the only place that builds a
//!   `Status`.

pub mod config;
pub mod engine;
mod error;
mod service;

use std::future::Future;
use std::sync::Arc;

use cordvip_bundle::{Bundle, GraphRole};
use cordvip_proto::v1::encoder_service_server::EncoderServiceServer;
use tokio::net::TcpListener;

pub use config::EncoderConfig;
pub use engine::{EncoderEngine, FrameInputs, FusedWindow};
pub use error::EncoderError;

/// The name health checks use for this service.
pub const SERVICE_NAME: &str = "cordvip.v1.EncoderService";
/// The service's name in traces (`service.name`) and metrics (`service`).
pub const TELEMETRY_NAME: &str = "cordvip-encoder";

/// Loads the bundle's encoder graphs and runs one warm-up frame and window.
pub fn load_engine(config: &EncoderConfig) -> Result<EncoderEngine, EncoderError> {
    let bundle = Bundle::load_graphs(
        &config.bundle,
        &config.runtime(),
        &[GraphRole::FrameEncoder, GraphRole::WindowFusion],
    )?;
    let engine = EncoderEngine::new(bundle)?;
    engine.warm_up()?;
    Ok(engine)
}

/// Loads and warms the model, then serves until `shutdown`. Health is
/// NOT_SERVING until the warm-up has run.
pub async fn serve(
    listener: TcpListener,
    config: EncoderConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let max_message_bytes = config.server.max_message_bytes;
    let max_frames = config.max_frames;
    let starting = cordvip_rpc::Starting::new(
        SERVICE_NAME,
        TELEMETRY_NAME,
        &config.server,
        config.telemetry.metrics_listen,
    )
    .await?;
    let engine = tokio::task::spawn_blocking(move || load_engine(&config))
        .await
        .map_err(|e| ServeError::Startup(e.to_string()))??
        .with_metrics(starting.metrics.clone());
    let model_id = engine.manifest().model_id.clone();
    let service = EncoderServiceServer::new(service::EncoderRpc::new(Arc::new(engine), max_frames))
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(max_message_bytes);
    tracing::info!(%model_id, "encoder model loaded and warmed");
    starting.serve(listener, service, shutdown).await?;
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    // Not a `source`: the message already carries it once.
    #[error("encoder service cannot start: {0}")]
    Encoder(EncoderError),
    #[error("encoder service cannot start: {0}")]
    Startup(String),
    #[error(transparent)]
    Rpc(#[from] cordvip_rpc::RpcError),
}

impl From<EncoderError> for ServeError {
    fn from(error: EncoderError) -> Self {
        Self::Encoder(error)
    }
}
