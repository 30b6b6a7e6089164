//! The gateway: the public policy API of the CordViP stack.
//!
//! - [`config`]: the one config type (flags, env vars, defaults).
//! - `replicas`: discovery by name resolution, power-of-two-choices
//!   selection, retries on another replica.
//! - `backends`: the four stage services and the object models every
//!   replica must know.
//! - `session`: per-session observation windows (the stage replicas are
//!   stateless); `session_queue`: the observations waiting behind a
//!   session's running step, newest kept.
//! - `step`: one control step, pose tracker → point-cloud → encoder → policy,
//!   a span and a timing per stage.
//! - `auth`: API keys and per-client rate limits.
//! - `service`: the tonic implementation (Act, Session, Reset,
//!   RegisterObject, ModelInfo); `error` maps every failure to one status.

mod auth;
mod backends;
pub mod config;
mod error;
mod replicas;
mod service;
mod session;
mod session_queue;
mod step;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use cordvip_proto::v1::gateway_server::GatewayServer;
use cordvip_telemetry::Metrics;
use tokio::net::TcpListener;

pub use config::GatewayConfig;
pub use error::GatewayError;
pub use step::noise_seed;

/// The name health checks use for this service.
pub const SERVICE_NAME: &str = "cordvip.v1.Gateway";
/// The service's name in traces (`service.name`) and metrics (`service`).
pub const TELEMETRY_NAME: &str = "cordvip-gateway";

/// Checks the config, resolves the backends, then serves until `shutdown`.
/// Health turns SERVING once the encoder and the policy answered ModelInfo
/// with the same model (their replicas load and warm the bundle before they
/// answer).
pub async fn serve(
    listener: TcpListener,
    config: GatewayConfig,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), ServeError> {
    let keys = auth::ApiKeys::load(config.api_keys_file.as_deref(), &config.api_keys)?;
    let local = listener.local_addr().map_err(ServeError::Listener)?;
    check_exposure(local, keys.is_empty(), config.allow_unauthenticated)?;
    check_periods(&config)?;
    let refresh_period = Duration::from_secs_f64(config.discovery_refresh_secs);
    let max_message_bytes = config.server.max_message_bytes;
    let server_tls = config
        .server
        .tls
        .load()
        .map_err(cordvip_rpc::RpcError::from)?;
    let backend_transport = config.backend_tls.load().map_err(ServeError::BackendTls)?;
    let metrics_listener = cordvip_rpc::bind_optional(config.telemetry.metrics_listen).await?;
    let metrics = Metrics::new(TELEMETRY_NAME);
    let (reporter, health) = cordvip_rpc::health_reporter_for(SERVICE_NAME).await;
    let tls = server_tls.is_some();
    let backends_tls = backend_transport.is_tls();
    let gateway = Arc::new(service::Gateway::new(
        config,
        keys,
        backend_transport,
        metrics.clone(),
    ));
    gateway.refresh_backends().await;

    let background = {
        let gateway = Arc::clone(&gateway);
        tokio::spawn(async move {
            gateway.warm_up(refresh_period).await;
            cordvip_rpc::mark_serving(&reporter, SERVICE_NAME).await;
            tracing::info!("gateway serving");
            loop {
                tokio::time::sleep(refresh_period).await;
                gateway.refresh_backends().await;
            }
        })
    };
    tracing::info!(addr = %local, authenticated = gateway.authenticated(), tls, backends_tls, "gateway listening (NOT_SERVING until the model answers)");
    let server = GatewayServer::new(service::GatewayRpc(gateway))
        .max_decoding_message_size(max_message_bytes)
        .max_encoding_message_size(max_message_bytes);
    let served = cordvip_rpc::serve_with_metrics(
        listener,
        server_tls,
        health,
        server,
        metrics,
        metrics_listener,
        shutdown,
    )
    .await;
    background.abort();
    served?;
    Ok(())
}

/// Without keys, anything beyond loopback could drive the robots: refuse
/// unless the operator says so.
fn check_exposure(
    local: SocketAddr,
    no_keys: bool,
    allow_unauthenticated: bool,
) -> Result<(), ServeError> {
    if no_keys && !local.ip().is_loopback() && !allow_unauthenticated {
        return Err(ServeError::Config(format!(
            "listening on {local} without API keys: give --api-keys-file or --api-keys, or pass --allow-unauthenticated"
        )));
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("gateway config: {0}")]
    Config(String),
    #[error("gateway API keys: {0}")]
    Keys(#[from] auth::KeyFileError),
    #[error("gateway backend TLS: {0}")]
    BackendTls(cordvip_rpc::TlsError),
    #[error("gateway listener: {0}")]
    Listener(std::io::Error),
    #[error(transparent)]
    Rpc(#[from] cordvip_rpc::RpcError),
}

/// The periods that must be positive for the gateway to work at all.
fn check_periods(config: &GatewayConfig) -> Result<(), ServeError> {
    if config.discovery_refresh_secs.is_nan() || config.discovery_refresh_secs <= 0.0 {
        return Err(ServeError::Config(format!(
            "--discovery-refresh-secs must be > 0, got {}",
            config.discovery_refresh_secs
        )));
    }
    if config.connect_timeout_ms == 0 {
        return Err(ServeError::Config(
            "--connect-timeout-ms must be > 0, got 0".into(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn periods_that_are_not_positive_are_refused_naming_the_flag() {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            config: GatewayConfig,
        }
        let parse = |flags: &[&str]| {
            <Flags as clap::Parser>::parse_from([&["gateway"], flags].concat()).config
        };
        assert!(check_periods(&parse(&[])).is_ok());
        for (flags, named) in [
            (
                ["--discovery-refresh-secs", "0"],
                "--discovery-refresh-secs",
            ),
            (
                ["--discovery-refresh-secs", "NaN"],
                "--discovery-refresh-secs",
            ),
            (["--connect-timeout-ms", "0"], "--connect-timeout-ms"),
        ] {
            let refused = check_periods(&parse(&flags)).unwrap_err().to_string();
            assert!(refused.contains(named), "{refused}");
        }
    }

    #[test]
    fn unauthenticated_exposure_beyond_loopback_is_refused() {
        let loopback = SocketAddr::from(([127, 0, 0, 1], 1));
        let any = SocketAddr::from(([0, 0, 0, 0], 1));
        assert!(check_exposure(loopback, true, false).is_ok());
        assert!(check_exposure(any, true, false).is_err());
        assert!(check_exposure(any, true, true).is_ok());
        assert!(check_exposure(any, false, false).is_ok());
    }
}
