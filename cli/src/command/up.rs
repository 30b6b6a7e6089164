//! `cordvip up`, the README's main job: the whole served stack in one
//! process on loopback (point-cloud, pose tracker, encoder, policy,
//! gateway) over the
//! shipped bundle, the simulated cell beside it (`cordvip-sim serve` from
//! the project's Python environment), and the edge agent running one
//! episode on the cell through the gateway. It prints every step's latency
//! and the cell's verdict.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, ValueEnum};
use cordvip_edge::EdgeConfig;
use cordvip_edge::config::SimPoses;
use cordvip_edge::episodes::EpisodeOutcome;
use cordvip_rpc::ports;
use cordvip_telemetry::percentile;
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;

use super::edge::report;
use super::health::{self, HealthArgs};

/// The shipped bundle, relative to the repository root.
pub const DEFAULT_BUNDLE: &str = "assets/bundles/pickplace-small";
/// The shipped bundle's two-object split (the authors' 824 + 200 scaled
/// to its 1024 object points: the bowl gets 200).
pub const DEFAULT_OBJECT_POINTS: &str = "bowl=200";
/// The project's Python environment, made by the set-up command.
pub const DEFAULT_PYTHON_ENV: &str = ".venv";
/// Loading and warming the models, or importing MuJoCo, takes seconds;
/// this bounds a start that will never finish.
const START_TIMEOUT: Duration = Duration::from_secs(180);

#[derive(Debug, Args)]
pub struct UpArgs {
    /// Model bundle the encoder and policy serve.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_BUNDLE)]
    pub bundle: PathBuf,
    /// The gateway's address (the stack's public API).
    #[arg(long, value_name = "HOST:PORT", default_value_t = std::net::SocketAddr::from(([127, 0, 0, 1], ports::GATEWAY)))]
    pub listen: std::net::SocketAddr,
    /// Object point split for the gateway (`ID=POINTS`, comma-separated).
    #[arg(long, value_name = "ID=POINTS", default_value = DEFAULT_OBJECT_POINTS)]
    pub object_points: String,
    /// Task of the episode.
    #[arg(long, default_value = "pickplace")]
    pub task: String,
    /// Seed that places the task's objects.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Object poses: the cell's ground truth, or tracked by the pose
    /// tracker in the rendered depth after the first frame.
    #[arg(long, value_enum, default_value_t = SimPoses::GroundTruth)]
    pub poses: SimPoses,
    /// Episodes to run (seeds --seed, --seed+1, …); 0 runs none and only
    /// serves (with --keep-serving).
    #[arg(long, default_value_t = 1)]
    pub episodes: u32,
    /// End each episode after at most this many steps (default: the
    /// task's own budget, 400 for PickPlace).
    #[arg(long, value_name = "N")]
    pub max_steps: Option<u32>,
    /// A simulated cell already running (`cordvip-sim serve`), instead of
    /// starting one from --python-env.
    #[arg(long, value_name = "URL")]
    pub sim: Option<String>,
    /// Python environment whose `bin/cordvip-sim` runs the cell.
    #[arg(long, value_name = "DIR", default_value = DEFAULT_PYTHON_ENV)]
    pub python_env: PathBuf,
    /// Keep the stack serving afterwards until Ctrl-C.
    #[arg(long)]
    pub keep_serving: bool,
}

pub fn run(args: UpArgs) -> Result<()> {
    if !args.bundle.join("manifest.json").is_file() {
        bail!(
            "--bundle {}: no manifest.json there (run from the repository root, or pass a \
             bundle that `cordvip-train export` wrote)",
            args.bundle.display()
        );
    }
    super::runtime()?.block_on(async {
        let stack = Stack::start(&args).await?;
        let gateway_url = format!("http://{}", stack.gateway);
        println!(
            "stack serving: gateway {gateway_url} (bundle {})",
            args.bundle.display()
        );
        let outcome = if args.episodes == 0 {
            Ok(())
        } else {
            run_episodes(&args, &gateway_url).await
        };
        if outcome.is_ok() && args.keep_serving {
            println!("serving on {gateway_url}; Ctrl-C to stop");
            cordvip_rpc::shutdown_signal().await;
        }
        stack.stop().await?;
        outcome
    })
}

/// Starts the cell (unless --sim names one), runs the episodes through the
/// gateway and prints them.
async fn run_episodes(args: &UpArgs, gateway_url: &str) -> Result<()> {
    let (sim_url, _cell) = match &args.sim {
        Some(url) => (url.clone(), None),
        None => {
            let cell = SimulatedCell::start(&args.python_env)?;
            (format!("http://127.0.0.1:{}", cell.port), Some(cell))
        }
    };
    let poses = args
        .poses
        .to_possible_value()
        .map(|value| value.get_name().to_owned())
        .unwrap_or_default();
    let (seed, episodes) = (args.seed.to_string(), args.episodes.to_string());
    let mut flags = vec![
        "--drivers",
        "sim",
        "--sim",
        &sim_url,
        "--sim-task",
        &args.task,
        "--sim-seed",
        &seed,
        "--sim-poses",
        &poses,
        "--episodes",
        &episodes,
        "--gateway",
        gateway_url,
        // The cell's first render and the first steps through a cold
        // stack are slower than the control period.
        "--connect-timeout-ms",
        "10000",
    ];
    let max_steps = args.max_steps.map(|n| n.to_string());
    if let Some(max_steps) = &max_steps {
        flags.extend(["--max-steps", max_steps.as_str()]);
    }
    let edge: EdgeConfig = parse_config("edge", &flags)?;
    let outcomes = cordvip_edge::episodes::run_sim_episodes(
        &edge,
        cordvip_rpc::shutdown_signal(),
        print_episode,
    )
    .await?;
    let successes = outcomes.iter().filter(|o| o.success()).count();
    println!("{successes} of {} episodes succeeded", outcomes.len());
    Ok(())
}

/// Every step's latency, then the verdict and the latency percentiles.
fn print_episode(outcome: &EpisodeOutcome) {
    println!("  step   round trip   gateway stages (ms)");
    for step in &outcome.run.steps {
        let stages: Vec<String> = step
            .stages_ms
            .iter()
            .map(|(stage, ms)| format!("{stage} {ms:.1}"))
            .collect();
        println!(
            "  {:>4}   {:>7.1} ms   {}",
            step.seq,
            step.round_trip_ms,
            stages.join("  ")
        );
    }
    let mut round_trips: Vec<f64> = outcome.run.steps.iter().map(|s| s.round_trip_ms).collect();
    round_trips.sort_by(f64::total_cmp);
    if let (Some(p50), Some(p99)) = (
        percentile(&round_trips, 0.5),
        percentile(&round_trips, 0.99),
    ) {
        println!(
            "  {} steps answered, round trip p50 {p50:.1} ms, p99 {p99:.1} ms",
            round_trips.len()
        );
    }
    println!("{}", report::verdict_line(outcome));
}

/// The services, each a task of this process on its own loopback port.
struct Stack {
    gateway: std::net::SocketAddr,
    stop: watch::Sender<bool>,
    tasks: Vec<(&'static str, JoinHandle<Result<()>>)>,
}

impl Stack {
    async fn start(args: &UpArgs) -> Result<Self> {
        let (stop, stopped) = watch::channel(false);
        let mut stack = Stack {
            gateway: args.listen,
            stop,
            tasks: Vec::new(),
        };
        let bundle = args.bundle.display().to_string();
        let pointcloud = stack
            .spawn("point-cloud", &stopped, |listener, shutdown| async move {
                let config = parse_config::<cordvip_pointcloud::PointCloudConfig>(
                    "pointcloud",
                    &[] as &[&str],
                )?;
                Ok(cordvip_pointcloud::serve(listener, config, shutdown).await?)
            })
            .await?;
        let pose_tracker = stack
            .spawn("pose tracker", &stopped, |listener, shutdown| async move {
                let config = parse_config::<cordvip_pose_tracker::PoseTrackerConfig>(
                    "pose-tracker",
                    &[] as &[&str],
                )?;
                Ok(cordvip_pose_tracker::serve(listener, config, shutdown).await?)
            })
            .await?;
        let encoder = {
            let flags = ["--bundle", bundle.as_str()].map(str::to_owned);
            stack
                .spawn("encoder", &stopped, |listener, shutdown| async move {
                    let config = parse_config("encoder", &flags)?;
                    Ok(cordvip_encoder::serve(listener, config, shutdown).await?)
                })
                .await?
        };
        let policy = {
            let flags = ["--bundle", bundle.as_str()].map(str::to_owned);
            stack
                .spawn("policy", &stopped, |listener, shutdown| async move {
                    let config = parse_config("policy", &flags)?;
                    Ok(cordvip_policy::serve(listener, config, shutdown).await?)
                })
                .await?
        };
        let gateway_flags = [
            "--pointcloud".to_owned(),
            pointcloud.to_string(),
            "--encoder".to_owned(),
            encoder.to_string(),
            "--policy".to_owned(),
            policy.to_string(),
            "--pose-tracker".to_owned(),
            pose_tracker.to_string(),
            "--object-points".to_owned(),
            args.object_points.clone(),
        ];
        // Parsed here, so a bad --object-points is refused before anything
        // waits on the gateway.
        let gateway_config: cordvip_gateway::GatewayConfig =
            parse_config("gateway", &gateway_flags)?;
        let listener = cordvip_rpc::bind(args.listen)
            .await
            .with_context(|| format!("--listen {}", args.listen))?;
        stack.gateway = listener.local_addr()?;
        let shutdown = until_stopped(stopped.clone());
        stack.tasks.push((
            "gateway",
            tokio::spawn(async move {
                Ok(cordvip_gateway::serve(listener, gateway_config, shutdown).await?)
            }),
        ));
        // The gateway turns SERVING once the encoder and the policy answer
        // for the same model, i.e. after both loaded and warmed it.
        stack
            .wait_serving(stack.gateway, cordvip_gateway::SERVICE_NAME)
            .await?;
        Ok(stack)
    }

    /// Binds a loopback port and runs `serve` on it as a task.
    async fn spawn<F, Fut>(
        &mut self,
        name: &'static str,
        stopped: &watch::Receiver<bool>,
        serve: F,
    ) -> Result<std::net::SocketAddr>
    where
        F: FnOnce(TcpListener, std::pin::Pin<Box<dyn Future<Output = ()> + Send>>) -> Fut,
        Fut: Future<Output = Result<()>> + Send + 'static,
    {
        let listener = cordvip_rpc::bind(std::net::SocketAddr::from(([127, 0, 0, 1], 0))).await?;
        let addr = listener.local_addr()?;
        let task = tokio::spawn(serve(listener, Box::pin(until_stopped(stopped.clone()))));
        self.tasks.push((name, task));
        Ok(addr)
    }

    /// Polls `addr`'s health until SERVING; a service task that ended
    /// (its bundle refused, say) ends the wait with its error.
    async fn wait_serving(&mut self, addr: std::net::SocketAddr, service: &str) -> Result<()> {
        let probe = HealthArgs {
            addr: addr.to_string(),
            service: service.to_owned(),
            timeout_secs: health::DEFAULT_TIMEOUT_SECS,
            every_address: false,
            // The stack in this process serves plaintext on loopback.
            tls: cordvip_rpc::GatewayTlsArgs::default(),
        };
        let deadline = tokio::time::Instant::now() + START_TIMEOUT;
        loop {
            if health::check(&probe).await.is_ok() {
                return Ok(());
            }
            if let Some(index) = self.tasks.iter().position(|(_, task)| task.is_finished()) {
                let (name, task) = self.tasks.swap_remove(index);
                task.await
                    .with_context(|| format!("{name} task failed"))??;
                bail!("the {name} service stopped before the stack was up");
            }
            if tokio::time::Instant::now() > deadline {
                bail!("{service} at {addr} was not SERVING within {START_TIMEOUT:?}");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    async fn stop(self) -> Result<()> {
        let _ = self.stop.send(true);
        for (name, task) in self.tasks {
            task.await
                .with_context(|| format!("{name} task failed"))?
                .with_context(|| format!("{name} service"))?;
        }
        Ok(())
    }
}

async fn until_stopped(mut stopped: watch::Receiver<bool>) {
    let _ = stopped.wait_for(|stop| *stop).await;
}

/// A service's config from `flags`, exactly as `cordvip serve <service>`
/// parses it, so the embedded stack runs with the defaults users get.
fn parse_config<T: clap::Args>(service: &str, flags: &[impl AsRef<str>]) -> Result<T> {
    #[derive(Parser)]
    struct Flags<T: clap::Args> {
        #[command(flatten)]
        config: T,
    }
    let argv =
        std::iter::once(service.to_owned()).chain(flags.iter().map(|f| f.as_ref().to_owned()));
    Flags::<T>::try_parse_from(argv)
        .map(|flags| flags.config)
        .with_context(|| format!("embedded {service} config"))
}

/// `cordvip-sim serve` as a child process on a free loopback port; killed
/// when dropped.
struct SimulatedCell {
    child: Child,
    port: u16,
}

impl SimulatedCell {
    fn start(python_env: &Path) -> Result<Self> {
        let program = python_env.join("bin").join("cordvip-sim");
        if !program.is_file() {
            bail!(
                "--python-env {}: no bin/cordvip-sim (the set-up command `cargo xtask up` makes \
                 it; or pass --sim URL of a running cell)",
                python_env.display()
            );
        }
        let mut child = Command::new(&program)
            .args(["serve", "--listen", "127.0.0.1:0"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .with_context(|| format!("cannot start {}", program.display()))?;
        let stdout = child.stdout.take().context("the cell's stdout")?;
        // The port is the first thing the cell prints; a thread reads it so
        // a cell that never prints cannot block the start.
        let (found, port) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(port) = line
                    .strip_prefix("SimulatedCell listening on port ")
                    .and_then(|p| p.trim().parse::<u16>().ok())
                {
                    let _ = found.send(port);
                }
            }
        });
        let mut cell = SimulatedCell { child, port: 0 };
        match port.recv_timeout(START_TIMEOUT) {
            Ok(port) => cell.port = port,
            Err(_) => {
                let status = cell.child.try_wait().ok().flatten();
                bail!(
                    "{} did not report its port within {START_TIMEOUT:?}{}",
                    program.display(),
                    status.map_or(String::new(), |s| format!(" (it exited: {s})"))
                );
            }
        }
        Ok(cell)
    }
}

impl Drop for SimulatedCell {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_configs_parse_like_the_command_line() {
        let gateway: cordvip_gateway::GatewayConfig =
            parse_config("gateway", &["--object-points", "bowl=200"]).expect("parses");
        assert_eq!(gateway.object_points, vec![("bowl".to_owned(), 200)]);
        let bad =
            parse_config::<cordvip_gateway::GatewayConfig>("gateway", &["--object-points", "bowl"]);
        assert!(format!("{:#}", bad.expect_err("refused")).contains("--object-points"));
    }
}
