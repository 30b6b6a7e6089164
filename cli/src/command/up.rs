//! `cordvip up`: every service the stack has so far in one process, on
//! loopback, then a demonstration client over a real gRPC socket.

use anyhow::{Context, Result};
use clap::Args;
use cordvip_pointcloud::PointCloudConfig;
use cordvip_rpc::ports;
use tokio::sync::oneshot;

use crate::demo;

#[derive(Debug, Args)]
pub struct UpArgs {
    #[command(flatten)]
    pub pointcloud: PointCloudConfig,
    /// Keep the stack serving after the demonstration until Ctrl-C.
    #[arg(long)]
    pub keep_serving: bool,
}

pub fn run(args: UpArgs) -> Result<()> {
    super::runtime()?.block_on(async {
        let listener =
            cordvip_rpc::bind(args.pointcloud.server.listen_or(ports::POINTCLOUD)).await?;
        let addr = listener.local_addr()?;
        let (stop, stopped) = oneshot::channel::<()>();
        let mut server = tokio::spawn(cordvip_pointcloud::serve(
            listener,
            args.pointcloud,
            async {
                let _ = stopped.await;
            },
        ));
        let endpoint = format!("http://{addr}");
        // A service that fails to start ends its task; the demo must not
        // wait on its health check forever.
        let outcome = tokio::select! {
            finished = &mut server => {
                finished.context("point-cloud service task failed")??;
                anyhow::bail!("point-cloud service stopped before the demonstration ran");
            }
            outcome = demo::run(&endpoint) => outcome,
        };
        if outcome.is_ok() && args.keep_serving {
            println!("point-cloud service serving on {endpoint}; Ctrl-C to stop");
            cordvip_rpc::shutdown_signal().await;
        }
        let _ = stop.send(());
        server
            .await
            .context("point-cloud service task failed")?
            .context("point-cloud service")?;
        outcome
    })
}
