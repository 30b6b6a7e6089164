//! The pose tracker: model-based 6-D object tracking on depth, and ingest of
//! poses from an external estimator (a FoundationPose process), behind one
//! gRPC API (`cordvip.v1.PoseTrackerService`).
//!
//! The paper tracks objects with FoundationPose (a large CUDA network) from
//! RGB-D and a digital-twin mesh. This service tracks on its own with
//! classical geometry, fast on one CPU core: per frame and object it
//! predicts the pose (constant velocity), reads only the depth pixels onto
//! which the model's bounding sphere projects, and refines the pose by
//! robust point-to-plane ICP against the side of the model facing the
//! camera (`cordvip_geometry::point_to_plane_icp`). A fit that is poor (the
//! hand covers the object) keeps the last good pose, flagged HELD; a
//! refined pose that moved faster than the velocity bound is flagged
//! JUMP_FLAGGED and not accepted. When a frame comes with the robot's
//! joints, the hand is posed by forward kinematics of the robot
//! description (`cordvip_geometry::hand_surface`): depth on the hand's own
//! surface is left out of every fit, and an object the hand grips (touches
//! on opposite faces) moves with the palm, refined where it shows and
//! flagged CARRIED where the fingers hide it; the place it was taken from
//! stays a guess, so an object the hand never lifted is found again. Poses pushed through `IngestPoses`
//! replace the track's pose: the next `Track` reply reports them as
//! EXTERNAL, and later frames refine from them, so an estimator that pushes
//! every frame is used instead of ICP and one that pushes now and then
//! re-initialises it (see docs/external-pose-ingest.md).
//!
//! - [`config`]: the service's one config type (flags, env vars, defaults).
//! - [`tracker`]: one object's track (predict, crop, refine, gate).
//! - [`engine`]: the object registry and the bounded sessions.
//! - `service`: the tonic implementation: decode, run on the blocking pool,
//!   encode; the only place that builds a `Status`.
//! - `testing` (feature `test-support`): synthetic RGB-D frames rendered
//!   from meshes, for the tests and the benchmark.

pub mod config;
pub mod engine;
mod error;
mod service;
#[cfg(feature = "test-support")]
pub mod testing;
pub mod tracker;

use std::future::Future;
use std::sync::Arc;

use cordvip_proto::v1::pose_tracker_service_server::PoseTrackerServiceServer;
use tokio::net::TcpListener;

pub use config::PoseTrackerConfig;
pub use engine::PoseTrackerEngine;
pub use error::EngineError;

/// The name health checks use for this service.
pub const SERVICE_NAME: &str = "cordvip.v1.PoseTrackerService";
/// The service's name in traces (`service.name`) and metrics (`service`).
pub const TELEMETRY_NAME: &str = "cordvip-pose-tracker";

/// Checks the config and registers its `--object` models, then serves
/// until `shutdown`. Health is NOT_SERVING until the models are ready.
pub async fn serve(
    listener: TcpListener,
    config: PoseTrackerConfig,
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
    let engine = tokio::task::spawn_blocking(move || PoseTrackerEngine::new(&config))
        .await
        .map_err(|e| ServeError::Startup(e.to_string()))??
        .with_metrics(starting.metrics.clone());
    let service = PoseTrackerServiceServer::new(service::PoseTrackerRpc::new(Arc::new(engine)))
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(max_message_bytes);
    starting.serve(listener, service, shutdown).await?;
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("pose tracker cannot start: {0}")]
    Engine(#[from] EngineError),
    #[error("pose tracker cannot start: {0}")]
    Startup(String),
    #[error(transparent)]
    Rpc(#[from] cordvip_rpc::RpcError),
}
