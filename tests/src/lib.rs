//! Fixtures for the end-to-end tests: real servers on real loopback
//! sockets, stopped cleanly when the fixture is dropped.

// Fixtures fail the test that uses them by panicking, like assertions do.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

pub mod bench;
pub mod scripted_gateway;
pub mod stack;

use std::net::SocketAddr;

use clap::Parser;
use cordvip_pointcloud::PointCloudConfig;
use cordvip_rpc::ClientTransport;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::transport::Channel;

/// Parses a point-cloud config from flags, as `cordvip serve pointcloud`
/// would, so tests exercise the same defaults users get.
pub fn pointcloud_config(flags: &[&str]) -> PointCloudConfig {
    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        config: PointCloudConfig,
    }
    let args = std::iter::once("pointcloud").chain(flags.iter().copied());
    match Flags::try_parse_from(args) {
        Ok(flags) => flags.config,
        Err(error) => panic!("bad test flags {flags:?}: {error}"),
    }
}

/// A point-cloud service on 127.0.0.1:<ephemeral>.
pub type PointCloudServer = TestServer<cordvip_pointcloud::ServeError>;

impl PointCloudServer {
    /// Starts the service with `flags`; the listener is bound when this
    /// returns, so calls need no retry loop.
    pub async fn start(flags: &[&str]) -> Self {
        Self::start_over(flags, ClientTransport::plaintext()).await
    }

    /// [`Self::start`] for a service the tests reach over `transport`
    /// (one started with `--tls-cert`).
    pub async fn start_over(flags: &[&str], transport: ClientTransport) -> Self {
        let config = pointcloud_config(flags);
        Self::spawn_over(transport, |listener, stopped| {
            cordvip_pointcloud::serve(listener, config, async {
                let _ = stopped.await;
            })
        })
        .await
    }
}

/// A loopback port nobody listens on now (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// `GET path` as one HTTP/1.1 request on a fresh connection (a
/// `/metrics` endpoint); the whole reply, headers and body.
pub async fn http_get(addr: SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
        stream
            .write_all(
                format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n")
                    .as_bytes(),
            )
            .await
            .unwrap();
        let mut reply = String::new();
        stream.read_to_string(&mut reply).await.unwrap();
        reply
    };
    tokio::time::timeout(std::time::Duration::from_secs(10), exchange)
        .await
        .expect("metrics endpoint answered within 10 s")
}

/// The 22-vector in the contract order with every joint at `value`.
pub fn joints_all(value: f32) -> Vec<f32> {
    vec![value; cordvip_proto::JOINT_COUNT]
}

/// The demo cup (a real OBJ mesh of the project's assets).
pub const CUP_OBJ: &[u8] = include_bytes!("../../assets/objects/cup.obj");

/// A service on 127.0.0.1:<ephemeral>, stopped when dropped.
pub struct TestServer<E> {
    pub addr: SocketAddr,
    /// How the tests' clients reach it: plaintext unless it serves TLS.
    pub transport: ClientTransport,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), E>>,
}

impl<E: std::fmt::Debug + Send + 'static> TestServer<E> {
    async fn spawn<F, Fut>(serve: F) -> Self
    where
        F: FnOnce(tokio::net::TcpListener, oneshot::Receiver<()>) -> Fut,
        Fut: std::future::Future<Output = Result<(), E>> + Send + 'static,
    {
        Self::spawn_over(ClientTransport::plaintext(), serve).await
    }

    async fn spawn_over<F, Fut>(transport: ClientTransport, serve: F) -> Self
    where
        F: FnOnce(tokio::net::TcpListener, oneshot::Receiver<()>) -> Fut,
        Fut: std::future::Future<Output = Result<(), E>> + Send + 'static,
    {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind loopback");
        Self::spawn_on(listener, transport, serve)
    }

    /// Serves on a listener the test bound earlier: its address can be
    /// handed out before the service answers on it.
    fn spawn_on<F, Fut>(
        listener: tokio::net::TcpListener,
        transport: ClientTransport,
        serve: F,
    ) -> Self
    where
        F: FnOnce(tokio::net::TcpListener, oneshot::Receiver<()>) -> Fut,
        Fut: std::future::Future<Output = Result<(), E>> + Send + 'static,
    {
        let addr = listener.local_addr().expect("local addr");
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(serve(listener, stopped));
        Self {
            addr,
            transport,
            stop: Some(stop),
            task,
        }
    }

    pub fn endpoint(&self) -> String {
        format!("{}://{}", self.transport.scheme(), self.addr)
    }

    pub async fn channel(&self) -> Channel {
        self.transport
            .endpoint(&self.addr.to_string())
            .expect("endpoint")
            .connect()
            .await
            .expect("connect to the test server")
    }

    /// Waits until health says SERVING for `service` (the model loaded and
    /// warmed up); fails the test if the server stops first or takes more
    /// than a minute.
    pub async fn wait_serving(&mut self, service: &str) {
        use tonic_health::pb::health_check_response::ServingStatus;
        use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
        let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(60);
        let mut client = HealthClient::new(self.channel().await);
        loop {
            if self.task.is_finished() {
                let ended = (&mut self.task).await.expect("server task");
                panic!("the server stopped before serving: {ended:?}");
            }
            let status = client
                .check(HealthCheckRequest {
                    service: service.to_owned(),
                })
                .await
                .map(|r| r.into_inner().status);
            if status.is_ok_and(|s| s == ServingStatus::Serving as i32) {
                return;
            }
            assert!(
                tokio::time::Instant::now() < deadline,
                "not SERVING after 60 s"
            );
            tokio::time::sleep(std::time::Duration::from_millis(20)).await;
        }
    }

    /// Stops the server and returns how its task ended.
    pub async fn stop(mut self) -> Result<(), E> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        (&mut self.task).await.expect("server task")
    }
}

impl<E> Drop for TestServer<E> {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

fn parse_flags<C: clap::FromArgMatches + clap::Args>(name: &str, flags: &[String]) -> C {
    #[derive(Parser)]
    struct Flags<C: clap::FromArgMatches + clap::Args> {
        #[command(flatten)]
        config: C,
    }
    let args = std::iter::once(name.to_owned()).chain(flags.iter().cloned());
    match Flags::<C>::try_parse_from(args) {
        Ok(flags) => flags.config,
        Err(error) => panic!("bad test flags {flags:?}: {error}"),
    }
}

/// Flags for a model service over `bundle`, with the test's ONNX Runtime
/// library and one intra-op thread (the machine is small).
pub fn model_flags(
    bundle: &std::path::Path,
    runtime: &cordvip_bundle::RuntimeConfig,
    extra: &[&str],
) -> Vec<String> {
    let mut flags = vec![
        "--bundle".to_owned(),
        bundle.display().to_string(),
        "--intra-op-threads".to_owned(),
        "1".to_owned(),
    ];
    if let Some(dylib) = &runtime.dylib {
        flags.push("--ort-dylib".to_owned());
        flags.push(dylib.display().to_string());
    }
    flags.extend(extra.iter().map(|s| (*s).to_owned()));
    flags
}

/// Starts the encoder service and waits until it is SERVING.
pub async fn start_encoder(flags: &[String]) -> TestServer<cordvip_encoder::ServeError> {
    start_encoder_over(flags, ClientTransport::plaintext()).await
}

/// [`start_encoder`] for a service the tests reach over `transport`.
pub async fn start_encoder_over(
    flags: &[String],
    transport: ClientTransport,
) -> TestServer<cordvip_encoder::ServeError> {
    let config: cordvip_encoder::EncoderConfig = parse_flags("encoder", flags);
    let mut server = TestServer::spawn_over(transport, |listener, stopped| {
        cordvip_encoder::serve(listener, config, async {
            let _ = stopped.await;
        })
    })
    .await;
    server.wait_serving(cordvip_encoder::SERVICE_NAME).await;
    server
}

/// Starts the policy service and waits until it is SERVING.
pub async fn start_policy(flags: &[String]) -> TestServer<cordvip_policy::ServeError> {
    start_policy_over(flags, ClientTransport::plaintext()).await
}

/// [`start_policy`] for a service the tests reach over `transport`.
pub async fn start_policy_over(
    flags: &[String],
    transport: ClientTransport,
) -> TestServer<cordvip_policy::ServeError> {
    let config: cordvip_policy::PolicyConfig = parse_flags("policy", flags);
    let mut server = TestServer::spawn_over(transport, |listener, stopped| {
        cordvip_policy::serve(listener, config, async {
            let _ = stopped.await;
        })
    })
    .await;
    server.wait_serving(cordvip_policy::SERVICE_NAME).await;
    server
}

/// [`start_policy`] on `listener`, which the test bound earlier.
pub async fn start_policy_on(
    listener: tokio::net::TcpListener,
    flags: &[String],
) -> TestServer<cordvip_policy::ServeError> {
    let config: cordvip_policy::PolicyConfig = parse_flags("policy", flags);
    let mut server = TestServer::spawn_on(
        listener,
        ClientTransport::plaintext(),
        |listener, stopped| {
            cordvip_policy::serve(listener, config, async {
                let _ = stopped.await;
            })
        },
    );
    server.wait_serving(cordvip_policy::SERVICE_NAME).await;
    server
}

/// Starts the pose tracker with `flags` and waits until it is SERVING.
pub async fn start_pose_tracker(flags: &[&str]) -> TestServer<cordvip_pose_tracker::ServeError> {
    let flags: Vec<String> = flags.iter().map(|s| (*s).to_owned()).collect();
    let config: cordvip_pose_tracker::PoseTrackerConfig = parse_flags("pose-tracker", &flags);
    let mut server = TestServer::spawn(|listener, stopped| {
        cordvip_pose_tracker::serve(listener, config, async {
            let _ = stopped.await;
        })
    })
    .await;
    server
        .wait_serving(cordvip_pose_tracker::SERVICE_NAME)
        .await;
    server
}

/// A tiny bundle written from Rust (see `cordvip_bundle::testing`) in a
/// temporary folder that lives as long as the returned guard.
pub fn tiny_bundle(spec: &cordvip_bundle::testing::TinySpec) -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    spec.write_bundle(dir.path())
        .expect("write the tiny bundle");
    dir
}

/// Set to a bundle exported by `cordvip-train export` to run the
/// end-to-end tests on a real exported model as well.
pub const TEST_BUNDLE_ENV: &str = "CORDVIP_TEST_BUNDLE";

/// The services a server lists over gRPC reflection.
pub async fn reflected_services(channel: Channel) -> Vec<String> {
    use tokio_stream::StreamExt;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let request = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut replies = ServerReflectionClient::new(channel)
        .server_reflection_info(tokio_stream::iter([request]))
        .await
        .expect("reflection call")
        .into_inner();
    let reply = replies
        .next()
        .await
        .expect("a reflection reply")
        .expect("a good reflection reply");
    let Some(MessageResponse::ListServicesResponse(list)) = reply.message_response else {
        panic!("unexpected reflection reply {reply:?}");
    };
    list.service.into_iter().map(|s| s.name).collect()
}
