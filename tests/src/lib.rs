//! Fixtures for the end-to-end tests: real servers on real loopback
//! sockets, stopped cleanly when the fixture is dropped.

// Fixtures fail the test that uses them by panicking, like assertions do.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::net::SocketAddr;

use clap::Parser;
use cordvip_pointcloud::PointCloudConfig;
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
pub struct PointCloudServer {
    pub addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), cordvip_pointcloud::ServeError>>,
}

impl PointCloudServer {
    /// Starts the service with `flags` and waits until it accepts calls.
    pub async fn start(flags: &[&str]) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind loopback");
        let addr = listener.local_addr().expect("local addr");
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(cordvip_pointcloud::serve(
            listener,
            pointcloud_config(flags),
            async {
                let _ = stopped.await;
            },
        ));
        Self {
            addr,
            stop: Some(stop),
            task,
        }
    }

    pub fn endpoint(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// A channel to the server; the listener is bound before `start`
    /// returns, so connecting needs no retry loop.
    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.endpoint())
            .expect("endpoint")
            .connect()
            .await
            .expect("connect to the test server")
    }

    /// Stops the server and returns how its task ended.
    pub async fn stop(mut self) -> Result<(), cordvip_pointcloud::ServeError> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        (&mut self.task).await.expect("server task")
    }
}

impl Drop for PointCloudServer {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

/// The 22-vector in the contract order with every joint at `value`.
pub fn joints_all(value: f32) -> Vec<f32> {
    vec![value; cordvip_proto::JOINT_COUNT]
}

/// The demo cup (a real OBJ mesh of the project's assets).
pub const CUP_OBJ: &[u8] = include_bytes!("../../assets/objects/cup.obj");
