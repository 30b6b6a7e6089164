//! Prometheus metrics of one service and the HTTP endpoint that serves
//! them. One [`Metrics`] per server (not a process global), so servers
//! embedded in one process or one test keep separate counts.

use std::convert::Infallible;
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};

use http_body_util::Full;
use hyper::body::Bytes;
use hyper_util::rt::{TokioIo, TokioTimer};
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::{Registry, Unit};
use tokio::net::TcpListener;

/// The content type of the OpenMetrics text that `prometheus-client`
/// writes; Prometheus reads it natively.
pub const METRICS_CONTENT_TYPE: &str = "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// How long a scraper may take to send its request headers.
const HEADER_READ_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ServiceLabels {
    service: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StageLabels {
    service: String,
    stage: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StageErrorLabels {
    service: String,
    stage: String,
    code: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ShedLabels {
    service: String,
    reason: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct MethodLabels {
    service: String,
    method: String,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RpcLabels {
    service: String,
    method: String,
    code: String,
}

/// 0.1 ms to about 13 s in factors of two: from a loopback call to a slow
/// DDIM loop on CPU.
fn latency_histogram() -> Histogram {
    Histogram::new(exponential_buckets(1e-4, 2.0, 18))
}

/// 1 to 128 in factors of two (the policy's batch limit defaults to 16).
fn batch_size_histogram() -> Histogram {
    Histogram::new(exponential_buckets(1.0, 2.0, 8))
}

struct Instruments {
    registry: Registry,
    service: String,
    stage_latency: Family<StageLabels, Histogram, fn() -> Histogram>,
    stage_errors: Family<StageErrorLabels, Counter>,
    rpc_requests: Family<RpcLabels, Counter>,
    rpc_errors: Family<RpcLabels, Counter>,
    rpc_latency: Family<MethodLabels, Histogram, fn() -> Histogram>,
    queue_depth: Family<ServiceLabels, Gauge>,
    in_flight: Family<ServiceLabels, Gauge>,
    sessions: Family<ServiceLabels, Gauge>,
    shed: Family<ShedLabels, Counter>,
    batch_size: Family<ServiceLabels, Histogram, fn() -> Histogram>,
}

/// The nearest-rank percentile (`fraction` in 0..=1) of `sorted` values,
/// ascending; `None` when there are none. The one definition the latency
/// reports and benchmarks share, so that their p50 and p99 agree.
pub fn percentile<T: Copy>(sorted: &[T], fraction: f64) -> Option<T> {
    let last = sorted.len().checked_sub(1)?;
    let rank = ((sorted.len() as f64 * fraction).ceil() as usize).clamp(1, last + 1) - 1;
    sorted.get(rank).copied()
}

/// The metrics of one service; every series carries `service="<name>"`.
/// Cheap to clone (shared).
#[derive(Clone)]
pub struct Metrics {
    instruments: Arc<Instruments>,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics")
            .field("service", &self.instruments.service)
            .finish_non_exhaustive()
    }
}

impl Metrics {
    pub fn new(service: &str) -> Self {
        let stage_latency =
            Family::<StageLabels, Histogram, fn() -> Histogram>::new_with_constructor(
                latency_histogram,
            );
        let stage_errors = Family::<StageErrorLabels, Counter>::default();
        let rpc_requests = Family::<RpcLabels, Counter>::default();
        let rpc_errors = Family::<RpcLabels, Counter>::default();
        let rpc_latency =
            Family::<MethodLabels, Histogram, fn() -> Histogram>::new_with_constructor(
                latency_histogram,
            );
        let queue_depth = Family::<ServiceLabels, Gauge>::default();
        let in_flight = Family::<ServiceLabels, Gauge>::default();
        let sessions = Family::<ServiceLabels, Gauge>::default();
        let shed = Family::<ShedLabels, Counter>::default();
        let batch_size =
            Family::<ServiceLabels, Histogram, fn() -> Histogram>::new_with_constructor(
                batch_size_histogram,
            );
        let mut registry = Registry::default();
        registry.register_with_unit(
            "stage_latency",
            "Time spent in one stage of a request's work",
            Unit::Seconds,
            stage_latency.clone(),
        );
        registry.register(
            "stage_errors",
            "Stages of a request's work that failed, by status code",
            stage_errors.clone(),
        );
        registry.register(
            "rpc_requests",
            "gRPC calls answered, by method and status code",
            rpc_requests.clone(),
        );
        registry.register(
            "rpc_errors",
            "gRPC calls answered with a status other than OK",
            rpc_errors.clone(),
        );
        registry.register_with_unit(
            "rpc_duration",
            "Time from a gRPC call's arrival to its final status",
            Unit::Seconds,
            rpc_latency.clone(),
        );
        registry.register(
            "queue_depth",
            "Requests waiting for a worker",
            queue_depth.clone(),
        );
        registry.register(
            "in_flight",
            "Requests being worked on now",
            in_flight.clone(),
        );
        registry.register("sessions", "Sessions open now", sessions.clone());
        registry.register(
            "shed",
            "Requests refused before any work was done, by reason",
            shed.clone(),
        );
        registry.register(
            "batch_size",
            "Requests served by one batched model run",
            batch_size.clone(),
        );
        Self {
            instruments: Arc::new(Instruments {
                registry,
                service: service.to_owned(),
                stage_latency,
                stage_errors,
                rpc_requests,
                rpc_errors,
                rpc_latency,
                queue_depth,
                in_flight,
                sessions,
                shed,
                batch_size,
            }),
        }
    }

    pub fn service(&self) -> &str {
        &self.instruments.service
    }

    fn service_labels(&self) -> ServiceLabels {
        ServiceLabels {
            service: self.instruments.service.clone(),
        }
    }

    /// Times `stage` until the returned timer is dropped, into
    /// `stage_latency_seconds{service, stage}`.
    pub fn stage(&self, stage: &str) -> StageTimer {
        StageTimer {
            histogram: self.stage_histogram(stage),
            started: Instant::now(),
        }
    }

    /// Records a stage that was timed elsewhere (a queue wait measured
    /// from a submission time).
    pub fn observe_stage(&self, stage: &str, duration: Duration) {
        self.stage_histogram(stage).observe(duration.as_secs_f64());
    }

    fn stage_histogram(&self, stage: &str) -> Histogram {
        self.instruments
            .stage_latency
            .get_or_create_owned(&StageLabels {
                service: self.instruments.service.clone(),
                stage: stage.to_owned(),
            })
    }

    /// `stage` failed with `code` (`stage_errors_total{service, stage,
    /// code}`, the code's CamelCase name as for `rpc_requests_total`).
    pub fn record_stage_error(&self, stage: &str, code: tonic::Code) {
        self.instruments
            .stage_errors
            .get_or_create(&StageErrorLabels {
                service: self.instruments.service.clone(),
                stage: stage.to_owned(),
                code: format!("{code:?}"),
            })
            .inc();
    }

    /// A request refused at admission (`shed_total{service, reason}`): over
    /// capacity, over a client's rate, a full queue.
    pub fn record_shed(&self, reason: &str) {
        self.instruments
            .shed
            .get_or_create(&ShedLabels {
                service: self.instruments.service.clone(),
                reason: reason.to_owned(),
            })
            .inc();
    }

    /// One request waiting until the guard is dropped (`queue_depth`), for
    /// queues an item can leave in more than one way (taken, or dropped
    /// with its queue).
    pub fn queued(&self) -> GaugeGuard {
        self.hold(&self.instruments.queue_depth)
    }

    /// One request being worked on until the guard is dropped
    /// (`in_flight{service}`).
    pub fn in_flight(&self) -> GaugeGuard {
        self.hold(&self.instruments.in_flight)
    }

    /// One session open until the guard is dropped (`sessions{service}`).
    pub fn session_open(&self) -> GaugeGuard {
        self.hold(&self.instruments.sessions)
    }

    fn hold(&self, family: &Family<ServiceLabels, Gauge>) -> GaugeGuard {
        let gauge = family.get_or_create_owned(&self.service_labels());
        gauge.inc();
        GaugeGuard(gauge)
    }

    /// One more request waiting (`queue_depth{service}`).
    pub fn queue_entered(&self) {
        self.instruments
            .queue_depth
            .get_or_create(&self.service_labels())
            .inc();
    }

    /// One request fewer waiting.
    pub fn queue_left(&self) {
        self.instruments
            .queue_depth
            .get_or_create(&self.service_labels())
            .dec();
    }

    /// One batched run served `size` requests (`batch_size{service}`).
    pub fn observe_batch_size(&self, size: usize) {
        self.instruments
            .batch_size
            .get_or_create(&self.service_labels())
            .observe(size as f64);
    }

    /// One answered gRPC call; `method` is `package.Service/Method`.
    pub(crate) fn record_rpc(&self, method: &str, code: tonic::Code, duration: Duration) {
        let labels = RpcLabels {
            service: self.instruments.service.clone(),
            method: method.to_owned(),
            // The CamelCase names (`InvalidArgument`) grpc-ecosystem's
            // Prometheus interceptors use for `grpc_code`.
            code: format!("{code:?}"),
        };
        self.instruments.rpc_requests.get_or_create(&labels).inc();
        if code != tonic::Code::Ok {
            self.instruments.rpc_errors.get_or_create(&labels).inc();
        }
        self.instruments
            .rpc_latency
            .get_or_create(&MethodLabels {
                service: labels.service,
                method: labels.method,
            })
            .observe(duration.as_secs_f64());
    }

    /// Every series in the OpenMetrics text format.
    pub fn encode(&self) -> String {
        let mut text = String::new();
        // Writing into a String cannot fail.
        let _ = prometheus_client::encoding::text::encode(&mut text, &self.instruments.registry);
        text
    }
}

/// Observes the time since it was made when dropped.
#[must_use = "the stage is timed until this is dropped"]
#[derive(Debug)]
pub struct StageTimer {
    histogram: Histogram,
    started: Instant,
}

impl Drop for StageTimer {
    fn drop(&mut self) {
        self.histogram.observe(self.started.elapsed().as_secs_f64());
    }
}

/// Holds one unit of a gauge (a request queued or in flight, a session
/// open) and gives it back when dropped, so an early return, an error or
/// a cancelled future cannot leave the gauge counting it.
#[must_use = "the gauge counts this only until it is dropped"]
#[derive(Debug)]
pub struct GaugeGuard(Gauge);

impl Drop for GaugeGuard {
    fn drop(&mut self) {
        self.0.dec();
    }
}

type MetricsResponse = http::Response<Full<Bytes>>;

fn respond(metrics: &Metrics, request: &http::Request<hyper::body::Incoming>) -> MetricsResponse {
    let (status, content_type, body) = match (request.method(), request.uri().path()) {
        (&http::Method::GET, "/metrics") => {
            (http::StatusCode::OK, METRICS_CONTENT_TYPE, metrics.encode())
        }
        (_, "/metrics") => (
            http::StatusCode::METHOD_NOT_ALLOWED,
            "text/plain; charset=utf-8",
            "only GET /metrics\n".to_owned(),
        ),
        _ => (
            http::StatusCode::NOT_FOUND,
            "text/plain; charset=utf-8",
            "metrics are at /metrics\n".to_owned(),
        ),
    };
    let mut response = http::Response::new(Full::new(Bytes::from(body)));
    *response.status_mut() = status;
    response.headers_mut().insert(
        http::header::CONTENT_TYPE,
        http::HeaderValue::from_static(content_type),
    );
    response
}

/// Serves `GET /metrics` over HTTP/1.1 on `listener` until `shutdown`
/// completes, then lets in-flight scrapes finish and closes idle
/// connections.
pub async fn serve_metrics(
    listener: TcpListener,
    metrics: Metrics,
    shutdown: impl Future<Output = ()>,
) {
    let (stop, stopped) = tokio::sync::watch::channel(());
    let mut connections = tokio::task::JoinSet::new();
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            () = &mut shutdown => break,
            // Reap finished connections so the set does not grow.
            Some(_) = connections.join_next(), if !connections.is_empty() => {}
            accepted = listener.accept() => {
                let stream = match accepted {
                    Ok((stream, _)) => stream,
                    Err(error) => {
                        // Out of descriptors and the like: the listener
                        // stays usable, so keep serving after a pause.
                        tracing::warn!(%error, "metrics endpoint cannot accept");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let metrics = metrics.clone();
                let mut stopped = stopped.clone();
                connections.spawn(async move {
                    let service = hyper::service::service_fn(move |request| {
                        let response = respond(&metrics, &request);
                        async move { Ok::<_, Infallible>(response) }
                    });
                    let connection = hyper::server::conn::http1::Builder::new()
                        .timer(TokioTimer::new())
                        .header_read_timeout(HEADER_READ_TIMEOUT)
                        .serve_connection(TokioIo::new(stream), service);
                    tokio::pin!(connection);
                    let result = tokio::select! {
                        result = connection.as_mut() => result,
                        _ = stopped.changed() => {
                            connection.as_mut().graceful_shutdown();
                            connection.await
                        }
                    };
                    if let Err(error) = result {
                        tracing::debug!(%error, "metrics connection ended");
                    }
                });
            }
        }
    }
    drop(listener);
    let _ = stop.send(());
    while connections.join_next().await.is_some() {}
}

#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let values = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&values, 0.5), Some(2.0));
        assert_eq!(percentile(&values, 0.99), Some(4.0));
        assert_eq!(percentile(&values, 0.0), Some(1.0));
        assert_eq!(percentile::<f64>(&[], 0.5), None);
        let durations = [Duration::from_millis(3), Duration::from_millis(9)];
        assert_eq!(percentile(&durations, 0.5), Some(Duration::from_millis(3)));
    }

    #[test]
    fn the_text_holds_each_instrument_after_an_observation() {
        let metrics = Metrics::new("pointcloud");
        drop(metrics.stage("hand_cloud"));
        metrics.observe_stage("queue_wait", Duration::from_millis(3));
        metrics.queue_entered();
        metrics.queue_entered();
        metrics.queue_left();
        metrics.observe_batch_size(3);
        metrics.record_stage_error("contact_map", tonic::Code::Unavailable);
        metrics.record_shed("capacity");
        let queued = metrics.queued();
        let in_flight = [metrics.in_flight(), metrics.in_flight()];
        drop(metrics.in_flight());
        let session = metrics.session_open();
        metrics.record_rpc(
            "cordvip.v1.PointCloudService/HandCloud",
            tonic::Code::Ok,
            Duration::from_millis(2),
        );
        metrics.record_rpc(
            "cordvip.v1.PointCloudService/HandCloud",
            tonic::Code::InvalidArgument,
            Duration::from_millis(1),
        );
        let text = metrics.encode();
        for expected in [
            "# TYPE stage_latency_seconds histogram",
            "stage_latency_seconds_count{service=\"pointcloud\",stage=\"hand_cloud\"} 1",
            "stage_latency_seconds_sum{service=\"pointcloud\",stage=\"queue_wait\"} 0.003",
            "stage_latency_seconds_bucket{le=\"0.0032\",service=\"pointcloud\",stage=\"queue_wait\"} 1",
            "stage_latency_seconds_bucket{le=\"0.0016\",service=\"pointcloud\",stage=\"queue_wait\"} 0",
            "rpc_requests_total{service=\"pointcloud\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"Ok\"} 1",
            "rpc_requests_total{service=\"pointcloud\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"InvalidArgument\"} 1",
            "rpc_errors_total{service=\"pointcloud\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"InvalidArgument\"} 1",
            "rpc_duration_seconds_count{service=\"pointcloud\",method=\"cordvip.v1.PointCloudService/HandCloud\"} 2",
            "queue_depth{service=\"pointcloud\"} 2",
            "in_flight{service=\"pointcloud\"} 2",
            "sessions{service=\"pointcloud\"} 1",
            "stage_errors_total{service=\"pointcloud\",stage=\"contact_map\",code=\"Unavailable\"} 1",
            "shed_total{service=\"pointcloud\",reason=\"capacity\"} 1",
            "batch_size_sum{service=\"pointcloud\"} 3.0",
        ] {
            assert!(text.contains(expected), "missing {expected:?} in\n{text}");
        }
        assert!(!text.contains("rpc_errors_total{service=\"pointcloud\",method=\"cordvip.v1.PointCloudService/HandCloud\",code=\"Ok\"}"));
        drop((queued, in_flight, session));
        let text = metrics.encode();
        for released in [
            "queue_depth{service=\"pointcloud\"} 1",
            "in_flight{service=\"pointcloud\"} 0",
            "sessions{service=\"pointcloud\"} 0",
        ] {
            assert!(text.contains(released), "missing {released:?} in\n{text}");
        }
    }

    async fn http_get(addr: std::net::SocketAddr, request: &str) -> String {
        let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut reply = String::new();
        stream.read_to_string(&mut reply).await.unwrap();
        reply
    }

    #[tokio::test]
    async fn the_endpoint_serves_the_text_and_stops_on_shutdown() {
        let metrics = Metrics::new("policy");
        metrics.observe_batch_size(4);
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve_metrics(listener, metrics, async {
            let _ = stopped.await;
        }));
        let bounded = std::time::Duration::from_secs(10);
        let ok = tokio::time::timeout(
            bounded,
            http_get(
                addr,
                "GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
            ),
        )
        .await
        .unwrap();
        assert!(ok.starts_with("HTTP/1.1 200 OK\r\n"), "{ok}");
        assert!(ok.contains(METRICS_CONTENT_TYPE), "{ok}");
        assert!(
            ok.contains("batch_size_count{service=\"policy\"} 1"),
            "{ok}"
        );
        let missing = tokio::time::timeout(
            bounded,
            http_get(
                addr,
                "GET / HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
            ),
        )
        .await
        .unwrap();
        assert!(missing.starts_with("HTTP/1.1 404"), "{missing}");
        let posted = tokio::time::timeout(
            bounded,
            http_get(
                addr,
                "POST /metrics HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
            ),
        )
        .await
        .unwrap();
        assert!(posted.starts_with("HTTP/1.1 405"), "{posted}");
        stop.send(()).unwrap();
        tokio::time::timeout(bounded, server)
            .await
            .unwrap()
            .unwrap();
        assert!(tokio::net::TcpStream::connect(addr).await.is_err());
    }
}
