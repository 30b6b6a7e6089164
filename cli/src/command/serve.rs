//! `cordvip serve <service>`.

use anyhow::Result;
use clap::{Args, Subcommand};
use cordvip_encoder::EncoderConfig;
use cordvip_pointcloud::PointCloudConfig;
use cordvip_policy::PolicyConfig;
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
    /// The encoder service over a model bundle (default port 50053).
    /// SERVING once the bundle loaded and a warm-up frame and window ran.
    Encoder(EncoderConfig),
    /// The policy service over a model bundle (default port 50054).
    /// SERVING once the bundle loaded and a warm-up prediction ran.
    Policy(PolicyConfig),
}

pub fn run(args: ServeArgs) -> Result<()> {
    super::runtime()?.block_on(async {
        match args.service {
            Service::Pointcloud(config) => {
                let listener =
                    cordvip_rpc::bind(config.server.listen_or(ports::POINTCLOUD)).await?;
                cordvip_pointcloud::serve(listener, config, cordvip_rpc::shutdown_signal()).await?;
            }
            Service::Encoder(config) => {
                let listener = cordvip_rpc::bind(config.server.listen_or(ports::ENCODER)).await?;
                cordvip_encoder::serve(listener, config, cordvip_rpc::shutdown_signal()).await?;
            }
            Service::Policy(config) => {
                let listener = cordvip_rpc::bind(config.server.listen_or(ports::POLICY)).await?;
                cordvip_policy::serve(listener, config, cordvip_rpc::shutdown_signal()).await?;
            }
        }
        Ok(())
    })
}
