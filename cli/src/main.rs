//! `cordvip`: the one binary of the CordViP serving stack.
//!
//! - `cordvip serve <service>`: one service on its own port.
//! - `cordvip up`: the embedded stack in one process plus a demonstration
//!   client (the README's main job).
//! - `cordvip pointcloud <tool>`: the point-cloud computations offline on
//!   `.npy` files.

mod command;
mod demo;
mod npy;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(name = "cordvip", version, about = "CordViP serving stack", long_about = None)]
struct Cli {
    /// Log filter (tracing EnvFilter syntax), e.g. `info` or
    /// `cordvip_pointcloud=debug`.
    #[arg(long, env = "CORDVIP_LOG", default_value = "info", global = true)]
    log: String,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one service.
    Serve(command::serve::ServeArgs),
    /// Run the embedded stack and a demonstration client against it.
    Up(command::up::UpArgs),
    /// Point-cloud tools on .npy files.
    Pointcloud(command::pointcloud::PointcloudArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let result = match cli.command {
        Command::Serve(args) => command::serve::run(args),
        Command::Up(args) => command::up::run(args),
        Command::Pointcloud(args) => command::pointcloud::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
