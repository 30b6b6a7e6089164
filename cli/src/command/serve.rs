//! `cordvip serve <service>`.

use anyhow::Result;
use clap::{Args, Subcommand};
use cordvip_pointcloud::PointCloudConfig;
use cordvip_rpc::ports;

#[derive(Debug, Args)]
pub struct ServeArgs {
    #[command(subcommand)]
    pub service: Service,
}

#[derive(Debug, Subcommand)]
pub enum Service {
    /// The point-cloud service (default port 50051).
    Pointcloud(PointCloudConfig),
}

pub fn run(args: ServeArgs) -> Result<()> {
    super::runtime()?.block_on(async {
        match args.service {
            Service::Pointcloud(config) => {
                let listener =
                    cordvip_rpc::bind(config.server.listen_or(ports::POINTCLOUD)).await?;
                cordvip_pointcloud::serve(listener, config, cordvip_rpc::shutdown_signal()).await?;
            }
        }
        Ok(())
    })
}
