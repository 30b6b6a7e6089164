//! What every CordViP gRPC server shares, so that each service crate holds
//! only its own logic: the listen address and message limits (one clap
//! struct, flattened into each service's config), `grpc.health.v1`, server
//! reflection over the CordViP descriptors, TCP_NODELAY on accepted sockets,
//! a server span per call under the caller's W3C trace context (and RPC
//! metrics, with [`serve_with_metrics`]), one shutdown signal, and optional
//! TLS on both ends ([`tls`]).

pub mod tls;

use std::future::Future;
use std::net::SocketAddr;

use cordvip_telemetry::{GrpcServerLayer, Metrics};
use futures::FutureExt;
use tokio::net::TcpListener;
use tonic::body::Body;
use tonic::server::NamedService;
use tonic::transport::ServerTlsConfig;
use tonic::transport::server::TcpIncoming;
use tonic_health::server::HealthReporter;

pub use tls::{BackendTlsArgs, ClientTransport, GatewayTlsArgs, ServerTlsArgs, TlsError};
pub use tonic_health::ServingStatus;
/// A health reply's status, as [`health_status`] reads it.
pub use tonic_health::pb::health_check_response::ServingStatus as HealthStatus;

/// Default largest message a server accepts or sends. A 640×480 RGB-D frame
/// is about 1.5 MB; a window of four with colour fits easily.
pub const DEFAULT_MAX_MESSAGE_BYTES: usize = 16 * 1024 * 1024;

/// Where a server listens, how large its messages may be, and whether it
/// serves TLS.
#[derive(Debug, Clone, clap::Args)]
pub struct ServerArgs {
    /// Address to listen on. Loopback unless told otherwise: exposing a
    /// service is a deliberate choice.
    #[arg(long = "listen", value_name = "ADDR")]
    pub listen: Option<SocketAddr>,
    /// Largest request or reply, in bytes; larger ones are refused with
    /// OUT_OF_RANGE before they are decoded.
    #[arg(long, value_name = "BYTES", default_value_t = DEFAULT_MAX_MESSAGE_BYTES)]
    pub max_message_bytes: usize,
    #[command(flatten)]
    pub tls: ServerTlsArgs,
}

impl ServerArgs {
    /// The listen address, or loopback on `default_port`.
    pub fn listen_or(&self, default_port: u16) -> SocketAddr {
        self.listen
            .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], default_port)))
    }
}

/// Default ports, one per part, so that a stack on one host needs no flags.
pub mod ports {
    pub const GATEWAY: u16 = 50050;
    pub const POINTCLOUD: u16 = 50051;
    pub const POSE_TRACKER: u16 = 50052;
    pub const ENCODER: u16 = 50053;
    pub const POLICY: u16 = 50054;
}

#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    #[error("cannot bind {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("server TLS: {0}")]
    Tls(#[from] TlsError),
    #[error("reflection service: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("server: {0}")]
    Transport(#[from] tonic::transport::Error),
}

/// An error and its causes on one line ("transport error: tcp connect
/// error: Connection refused"): tonic's transport errors say only
/// "transport error" at the top.
pub fn error_chain(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

/// An object's point budget, `ID=POINTS`, as a clap value parser: the
/// gateway's `--object-points` and the edge recorder's
/// `--record-object-points` (clap names the flag in its message).
pub fn parse_object_points(value: &str) -> Result<(String, u32), String> {
    let (id, points) = value
        .split_once('=')
        .ok_or_else(|| format!("{value:?}: expected ID=POINTS"))?;
    if id.is_empty() {
        return Err(format!("{value:?}: the object id is empty"));
    }
    let points = points
        .parse()
        .map_err(|e| format!("{value:?}: POINTS: {e}"))?;
    Ok((id.to_owned(), points))
}

/// The check of a request that names the model its caller expects
/// (`expected`; empty: any): ABORTED when this server's bundle is
/// `served` instead, so that a gateway which reached a replica restarted
/// with another bundle retries elsewhere rather than mixing two models in
/// one session's steps.
pub fn check_expected_model(
    field: &str,
    expected: &str,
    served: &str,
) -> Result<(), tonic::Status> {
    if expected.is_empty() || expected == served {
        return Ok(());
    }
    Err(tonic::Status::aborted(format!(
        "{field}: the caller expects model {expected:?}, this replica serves {served:?}"
    )))
}

pub async fn bind(addr: SocketAddr) -> Result<TcpListener, RpcError> {
    TcpListener::bind(addr)
        .await
        .map_err(|source| RpcError::Bind { addr, source })
}

/// Binds `addr` when there is one (an optional listener such as
/// `--metrics-listen`), so a taken port fails at start, before warm-up.
pub async fn bind_optional(addr: Option<SocketAddr>) -> Result<Option<TcpListener>, RpcError> {
    match addr {
        Some(addr) => Ok(Some(bind(addr).await?)),
        None => Ok(None),
    }
}

/// The grpc.health.v1 service every server carries.
pub type HealthServer =
    tonic_health::pb::health_server::HealthServer<tonic_health::server::HealthService>;

/// A health reporter that starts NOT_SERVING for `service_name` (and the
/// whole server, ""); the caller flips it to SERVING once warm.
pub async fn health_reporter_for(service_name: &str) -> (HealthReporter, HealthServer) {
    // tonic_health::server::health_reporter() is the same pair with an
    // unnameable server type, which a struct field cannot hold.
    let reporter = HealthReporter::new();
    let server = tonic_health::pb::health_server::HealthServer::new(
        tonic_health::server::HealthService::from_health_reporter(reporter.clone()),
    );
    reporter
        .set_service_status(service_name, ServingStatus::NotServing)
        .await;
    reporter
        .set_service_status("", ServingStatus::NotServing)
        .await;
    (reporter, server)
}

/// The status `service` ("" for the whole server) reports on `channel`;
/// an unknown status number reads as UNKNOWN.
pub async fn health_status(
    channel: tonic::transport::Channel,
    service: &str,
) -> Result<HealthStatus, tonic::Status> {
    let reply = tonic_health::pb::health_client::HealthClient::new(channel)
        .check(tonic_health::pb::HealthCheckRequest {
            service: service.to_owned(),
        })
        .await?;
    Ok(HealthStatus::try_from(reply.into_inner().status).unwrap_or(HealthStatus::Unknown))
}

/// Marks `service_name` and the whole server SERVING.
pub async fn mark_serving(reporter: &HealthReporter, service_name: &str) {
    reporter
        .set_service_status(service_name, ServingStatus::Serving)
        .await;
    reporter
        .set_service_status("", ServingStatus::Serving)
        .await;
}

/// Serves `service` with health and reflection on `listener` until
/// `shutdown` completes, then drains in-flight calls; over TLS when `tls`
/// is given ([`ServerTlsArgs::load`]). Every call gets a server span
/// ([`GrpcServerLayer`]).
pub async fn serve<S, H>(
    listener: TcpListener,
    tls: Option<ServerTlsConfig>,
    health: H,
    service: S,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), RpcError>
where
    S: RoutedService,
    S::Future: Send + 'static,
    H: RoutedService,
    H::Future: Send + 'static,
{
    serve_layered(
        listener,
        tls,
        health,
        service,
        GrpcServerLayer::new(),
        shutdown,
    )
    .await
}

/// [`serve`], also counting and timing every call in `metrics`, and
/// serving `metrics` at `GET /metrics` on `metrics_listener` when given
/// (plain HTTP even when the gRPC listener serves TLS); both stop on
/// `shutdown`.
pub async fn serve_with_metrics<S, H>(
    listener: TcpListener,
    tls: Option<ServerTlsConfig>,
    health: H,
    service: S,
    metrics: Metrics,
    metrics_listener: Option<TcpListener>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), RpcError>
where
    S: RoutedService,
    S::Future: Send + 'static,
    H: RoutedService,
    H::Future: Send + 'static,
{
    let shutdown = shutdown.shared();
    let layer = GrpcServerLayer::with_metrics(metrics.clone());
    let grpc = serve_layered(listener, tls, health, service, layer, shutdown.clone());
    let Some(metrics_listener) = metrics_listener else {
        return grpc.await;
    };
    if let Ok(addr) = metrics_listener.local_addr() {
        tracing::info!(%addr, service = metrics.service(), "metrics at /metrics");
    }
    let metrics_server = async {
        cordvip_telemetry::serve_metrics(metrics_listener, metrics, shutdown).await;
        Ok(())
    };
    // A gRPC server that fails ends the metrics server with it.
    tokio::try_join!(grpc, metrics_server).map(|((), ())| ())
}

/// A service on its way up: its health answers NOT_SERVING and its
/// metrics exist, until [`Starting::serve`] marks it SERVING once the
/// caller's engine has loaded and warmed. The one start-up sequence every
/// stage service shares.
pub struct Starting {
    service_name: &'static str,
    reporter: HealthReporter,
    health: HealthServer,
    /// The service's metrics, for its engine to record stages in.
    pub metrics: Metrics,
    metrics_listener: Option<TcpListener>,
    tls: Option<ServerTlsConfig>,
}

impl Starting {
    /// `service_name` is the gRPC name health checks ask about,
    /// `telemetry_name` the name in metrics; `server`'s TLS files are read
    /// and `metrics_listen` bound now, so a bad file or a taken port fails
    /// the start at once, before the engine loads.
    pub async fn new(
        service_name: &'static str,
        telemetry_name: &str,
        server: &ServerArgs,
        metrics_listen: Option<SocketAddr>,
    ) -> Result<Self, RpcError> {
        let tls = server.tls.load()?;
        let metrics_listener = bind_optional(metrics_listen).await?;
        let (reporter, health) = health_reporter_for(service_name).await;
        Ok(Self {
            service_name,
            reporter,
            health,
            metrics: Metrics::new(telemetry_name),
            metrics_listener,
            tls,
        })
    }

    /// Marks the service SERVING and serves it until `shutdown`
    /// ([`serve_with_metrics`]).
    pub async fn serve<S>(
        self,
        listener: TcpListener,
        service: S,
        shutdown: impl Future<Output = ()> + Send,
    ) -> Result<(), RpcError>
    where
        S: RoutedService,
        S::Future: Send + 'static,
    {
        mark_serving(&self.reporter, self.service_name).await;
        if let Ok(addr) = listener.local_addr() {
            let tls = self.tls.is_some();
            tracing::info!(%addr, service = self.service_name, tls, "serving");
        }
        serve_with_metrics(
            listener,
            self.tls,
            self.health,
            service,
            self.metrics,
            self.metrics_listener,
            shutdown,
        )
        .await
    }
}

/// A tonic service the server's router can hold.
pub trait RoutedService:
    tower_service::Service<
        http::Request<Body>,
        Response = http::Response<Body>,
        Error = std::convert::Infallible,
    > + NamedService
    + Clone
    + Send
    + Sync
    + 'static
{
}

impl<T> RoutedService for T where
    T: tower_service::Service<
            http::Request<Body>,
            Response = http::Response<Body>,
            Error = std::convert::Infallible,
        > + NamedService
        + Clone
        + Send
        + Sync
        + 'static
{
}

async fn serve_layered<S, H>(
    listener: TcpListener,
    tls: Option<ServerTlsConfig>,
    health: H,
    service: S,
    layer: GrpcServerLayer,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), RpcError>
where
    S: RoutedService,
    S::Future: Send + 'static,
    H: RoutedService,
    H::Future: Send + 'static,
{
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(cordvip_proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    // Nagle's algorithm on accepted sockets costs ~4x in unary latency.
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let mut server = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        server = server.tls_config(tls)?;
    }
    server
        .layer(layer)
        .add_service(health)
        .add_service(reflection)
        .add_service(service)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await?;
    Ok(())
}

/// Resolves on SIGTERM or Ctrl-C (SIGINT). The handlers are installed when
/// this is called, not when the future is first polled: a signal that
/// arrives while a service is still loading or warming up must still stop
/// it cleanly instead of killing the process.
pub fn shutdown_signal() -> impl Future<Output = ()> + Send {
    #[cfg(unix)]
    let handlers = {
        use tokio::signal::unix::{SignalKind, signal};
        (
            signal(SignalKind::terminate()),
            signal(SignalKind::interrupt()),
        )
    };
    async move {
        #[cfg(unix)]
        match handlers {
            (Ok(mut terminate), Ok(mut interrupt)) => {
                tokio::select! {
                    _ = terminate.recv() => {},
                    _ = interrupt.recv() => {},
                }
            }
            (Err(error), _) | (_, Err(error)) => {
                tracing::warn!(%error, "cannot listen for SIGTERM/SIGINT");
                std::future::pending::<()>().await;
            }
        }
        #[cfg(not(unix))]
        if let Err(error) = tokio::signal::ctrl_c().await {
            tracing::warn!(%error, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
        tracing::info!("shutdown signal received");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_for_another_model_is_aborted_and_says_both() {
        assert!(check_expected_model("R.expected_model_id", "", "m-1").is_ok());
        assert!(check_expected_model("R.expected_model_id", "m-1", "m-1").is_ok());
        let refused = check_expected_model("R.expected_model_id", "m-2", "m-1").unwrap_err();
        assert_eq!(refused.code(), tonic::Code::Aborted);
        for part in ["R.expected_model_id", "\"m-2\"", "\"m-1\""] {
            assert!(refused.message().contains(part), "{}", refused.message());
        }
    }
}
