//! The policy service: the diffusion policy's denoiser (denoiser.onnx of a
//! model bundle) run through the DDIM loop, batched across sessions.
//!
//! - [`config`]: the service's one config type (flags, env vars, defaults).
//! - [`ddim`]: diffusers' DDIM sampler in Rust.
//! - [`engine`]: noise, the batched DDIM loop and unnormalization on
//!   decoded values, usable without RPC.
//! - [`batcher`]: the worker thread that owns the engine and batches
//!   concurrent requests.
//! - `service`: the tonic implementation; the only place that builds a
//!   `Status`.

pub mod batcher;
pub mod config;
pub mod ddim;
pub mod engine;
mod error;
mod service;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

use cordvip_bundle::Bundle;
use cordvip_bundle::manifest::JOINTS;
use cordvip_proto::v1::policy_service_server::PolicyServiceServer;
use tokio::net::TcpListener;

pub use batcher::{BatchLimits, Batcher, Prediction};
pub use config::PolicyConfig;
pub use engine::{PolicyEngine, PredictInput, seeded_noise};
pub use error::PolicyError;

/// The name health checks use for this service.
pub const SERVICE_NAME: &str = "cordvip.v1.PolicyService";
/// The service's name in traces (`service.name`) and metrics (`service`).
pub const TELEMETRY_NAME: &str = "cordvip-policy";

/// Loads the bundle's policy graphs and runs one warm-up prediction (the first
/// ONNX run allocates and plans; no caller should pay for it).
pub fn load_engine(config: &PolicyConfig) -> Result<PolicyEngine, PolicyError> {
    let mut bundle = Bundle::load_graphs(&config.bundle, &config.runtime(), &PolicyEngine::GRAPHS)?;
    if let Some(steps) = config.ddim_steps {
        bundle.manifest.scheduler.num_inference_steps = steps;
        bundle.manifest.validate().map_err(|(key, reason)| {
            PolicyError::Setup(format!("--ddim-steps {steps}: {key} {reason}"))
        })?;
    }
    let mut engine = PolicyEngine::new(bundle)?;
    let _span = tracing::info_span!("warm_up").entered();
    let warm_up = PredictInput {
        condition: vec![0.0; engine.manifest().condition_dim],
        initial_noise: seeded_noise(0, engine.manifest().action.horizon * JOINTS),
    };
    engine.predict(&[warm_up])?;
    Ok(engine)
}

/// Loads and warms the model, then serves until `shutdown`. Health is
/// NOT_SERVING until the warm-up prediction has run.
pub async fn serve(
    listener: TcpListener,
    config: PolicyConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let max_message_bytes = config.server.max_message_bytes;
    let noise_scale = config.noise_scale;
    let limits = BatchLimits {
        max_batch: config.max_batch,
        max_delay: Duration::from_millis(config.max_batch_delay_ms),
        max_queue: config.max_queue,
    };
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
    let manifest = Arc::new(engine.manifest().clone());
    let batcher = Batcher::start(engine, limits).map_err(|e| ServeError::Startup(e.to_string()))?;
    let service = PolicyServiceServer::new(service::PolicyRpc::new(
        manifest.clone(),
        batcher,
        noise_scale,
    ))
    .max_decoding_message_size(max_message_bytes)
    .max_encoding_message_size(max_message_bytes);
    tracing::info!(model_id = %manifest.model_id, max_batch = limits.max_batch, noise_scale, "policy model loaded and warmed");
    starting.serve(listener, service, shutdown).await?;
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    // Not a `source`: the message already carries it once.
    #[error("policy service cannot start: {0}")]
    Policy(PolicyError),
    #[error("policy service cannot start: {0}")]
    Startup(String),
    #[error(transparent)]
    Rpc(#[from] cordvip_rpc::RpcError),
}

impl From<PolicyError> for ServeError {
    fn from(error: PolicyError) -> Self {
        Self::Policy(error)
    }
}
