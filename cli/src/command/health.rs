//! `cordvip health`: one `grpc.health.v1` check, the probe that compose
//! healthchecks (or any exec probe) run inside the image, which has no other
//! gRPC client. Exits 0 only when the server reports SERVING.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use cordvip_rpc::GatewayTlsArgs;
use cordvip_rpc::HealthStatus;
use tonic::transport::Endpoint;

/// Default limit on resolving, connecting and the check together; well
/// under Docker's and Kubernetes' own probe timeouts.
pub const DEFAULT_TIMEOUT_SECS: u64 = 5;

#[derive(Debug, Args)]
pub struct HealthArgs {
    /// Server to ask, HOST:PORT (e.g. 127.0.0.1:50054 or policy:50054).
    #[arg(long, value_name = "HOST:PORT")]
    pub addr: String,
    /// Service whose status is asked, e.g. cordvip.v1.PolicyService; the
    /// empty default asks about the whole server.
    #[arg(long, value_name = "NAME", default_value = "")]
    pub service: String,
    /// Seconds allowed for resolving, connecting and the check, per address.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_TIMEOUT_SECS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub timeout_secs: u64,
    /// Ask every address HOST resolves to (each replica behind a compose
    /// service name or a Kubernetes headless Service); succeeds only when
    /// all of them are SERVING.
    #[arg(long)]
    pub every_address: bool,
    /// TLS towards the server asked (a server started with --tls-cert);
    /// the same flags as the edge agent's towards the gateway.
    #[command(flatten)]
    pub tls: GatewayTlsArgs,
}

pub fn run(args: HealthArgs) -> Result<()> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    for line in runtime.block_on(check(&args))? {
        println!("{line}");
    }
    Ok(())
}

/// Runs the check(s); `Ok` holds one `SERVING <addr> <service>` line per
/// address asked, `Err` says which address is not SERVING and why.
pub async fn check(args: &HealthArgs) -> Result<Vec<String>> {
    let transport = args.tls.load()?;
    let timeout = Duration::from_secs(args.timeout_secs);
    let service = if args.service.is_empty() {
        "(whole server)"
    } else {
        args.service.as_str()
    };
    if !args.every_address {
        // The connector resolves the name and tries each address in turn,
        // so `localhost` works whichever family the server listens on.
        let endpoint = transport
            .endpoint(&args.addr)
            .with_context(|| format!("--addr {:?}", args.addr))?;
        check_one(endpoint, &args.addr, &args.service, timeout).await?;
        return Ok(vec![format!("SERVING {} {service}", args.addr)]);
    }
    let addrs = resolve(&args.addr, timeout).await?;
    let mut lines = Vec::with_capacity(addrs.len());
    let mut failures = Vec::new();
    for addr in &addrs {
        // TLS verifies each address against the name asked for, as the
        // gateway does for the replicas behind one name.
        let endpoint = transport
            .endpoint_at(*addr, &args.addr)
            .with_context(|| format!("--addr {:?}", args.addr))?;
        match check_one(endpoint, &addr.to_string(), &args.service, timeout).await {
            Ok(()) => lines.push(format!("SERVING {addr} {service}")),
            Err(error) => failures.push(format!("{error:#}")),
        }
    }
    if failures.is_empty() {
        Ok(lines)
    } else {
        bail!(
            "{} of {} addresses of {} are not SERVING: {}",
            failures.len(),
            addrs.len(),
            args.addr,
            failures.join("; ")
        )
    }
}

/// Every distinct address `host_port` resolves to, in resolver order.
async fn resolve(host_port: &str, timeout: Duration) -> Result<Vec<SocketAddr>> {
    let found = tokio::time::timeout(timeout, tokio::net::lookup_host(host_port))
        .await
        .map_err(|_| anyhow!("resolving {host_port} took longer than {timeout:?}"))?
        .with_context(|| format!("cannot resolve {host_port} (expected HOST:PORT)"))?;
    let mut addrs: Vec<SocketAddr> = Vec::new();
    for addr in found {
        if !addrs.contains(&addr) {
            addrs.push(addr);
        }
    }
    if addrs.is_empty() {
        bail!("{host_port} resolves to no address");
    }
    Ok(addrs)
}

/// One check of `endpoint`, named `host_port` in what it says.
async fn check_one(
    endpoint: Endpoint,
    host_port: &str,
    service: &str,
    timeout: Duration,
) -> Result<()> {
    let endpoint = endpoint.connect_timeout(timeout);
    let asked = async {
        let channel = endpoint.connect().await.map_err(|e| {
            anyhow!(
                "{host_port}: cannot connect: {}",
                cordvip_rpc::error_chain(&e)
            )
        })?;
        cordvip_rpc::health_status(channel, service)
            .await
            .map_err(|status| match status.code() {
                tonic::Code::NotFound => {
                    anyhow!("{host_port}: the server does not know service {service:?}")
                }
                code => anyhow!(
                    "{host_port}: health check failed: {code:?}: {}",
                    status.message()
                ),
            })
    };
    let status = tokio::time::timeout(timeout, asked)
        .await
        .map_err(|_| anyhow!("{host_port}: no health reply within {timeout:?}"))??;
    match status {
        HealthStatus::Serving => Ok(()),
        other => bail!("{host_port}: {}", other.as_str_name()),
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;
    use clap::Parser;
    use tokio::net::TcpListener;
    use tonic::transport::server::TcpIncoming;

    fn args(flags: &[&str]) -> HealthArgs {
        #[derive(Parser)]
        struct Flags {
            #[command(flatten)]
            health: HealthArgs,
        }
        let argv = std::iter::once("health").chain(flags.iter().copied());
        Flags::try_parse_from(argv).unwrap().health
    }

    /// A real point-cloud service on loopback; it turns SERVING once built.
    async fn pointcloud() -> (SocketAddr, tokio::sync::oneshot::Sender<()>) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        #[derive(Parser)]
        struct Flags {
            #[command(flatten)]
            config: cordvip_pointcloud::PointCloudConfig,
        }
        let config = Flags::try_parse_from(["pointcloud"]).unwrap().config;
        tokio::spawn(cordvip_pointcloud::serve(listener, config, async {
            let _ = stopped.await;
        }));
        (addr, stop)
    }

    /// A server whose health service says NOT_SERVING (a service that has
    /// not finished warming up).
    async fn warming_up() -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (reporter, health) = cordvip_rpc::health_reporter_for("cordvip.v1.PolicyService").await;
        tokio::spawn(async move {
            let _keep = reporter;
            tonic::transport::Server::builder()
                .add_service(health)
                .serve_with_incoming(TcpIncoming::from(listener))
                .await
        });
        addr
    }

    async fn until_serving(flags: &[&str]) -> Vec<String> {
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        loop {
            match check(&args(flags)).await {
                Ok(lines) => return lines,
                Err(error) if tokio::time::Instant::now() > deadline => {
                    panic!("not SERVING within 60 s: {error:#}")
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        }
    }

    #[tokio::test]
    async fn serving_service_passes_for_the_name_and_the_whole_server() {
        let (addr, _stop) = pointcloud().await;
        let addr = addr.to_string();
        let lines = until_serving(&[
            "--addr",
            &addr,
            "--service",
            cordvip_pointcloud::SERVICE_NAME,
        ])
        .await;
        assert_eq!(
            lines,
            [format!(
                "SERVING {addr} {}",
                cordvip_pointcloud::SERVICE_NAME
            )]
        );
        let whole = check(&args(&["--addr", &addr])).await.unwrap();
        assert_eq!(whole, [format!("SERVING {addr} (whole server)")]);
    }

    #[tokio::test]
    async fn every_address_asks_each_resolved_address() {
        let (addr, _stop) = pointcloud().await;
        // `localhost` resolves to 127.0.0.1 (and ::1 where configured); the
        // server listens on 127.0.0.1 only, so with every address asked the
        // check must name each one it reached and fail on any other.
        let port = addr.port().to_string();
        let host = format!("127.0.0.1:{port}");
        let lines = until_serving(&["--addr", &host, "--every-address"]).await;
        assert_eq!(lines, [format!("SERVING {addr} (whole server)")]);
        let resolved = resolve(&format!("localhost:{port}"), Duration::from_secs(5))
            .await
            .unwrap();
        let result = check(&args(&[
            "--addr",
            &format!("localhost:{port}"),
            "--every-address",
        ]))
        .await;
        if resolved.iter().all(|a| a.ip().is_ipv4()) {
            assert_eq!(result.unwrap().len(), resolved.len());
        } else {
            let error = format!("{:#}", result.unwrap_err());
            assert!(error.contains("are not SERVING"), "{error}");
        }
    }

    #[tokio::test]
    async fn not_serving_fails_with_the_status() {
        let addr = warming_up().await.to_string();
        let error = check(&args(&[
            "--addr",
            &addr,
            "--service",
            "cordvip.v1.PolicyService",
        ]))
        .await
        .unwrap_err();
        assert!(format!("{error:#}").ends_with("NOT_SERVING"), "{error:#}");
    }

    #[tokio::test]
    async fn unknown_service_is_named() {
        let addr = warming_up().await.to_string();
        let error = check(&args(&["--addr", &addr, "--service", "cordvip.v1.Nope"]))
            .await
            .unwrap_err();
        assert!(
            format!("{error:#}").contains("does not know service \"cordvip.v1.Nope\""),
            "{error:#}"
        );
    }

    #[tokio::test]
    async fn closed_port_fails_to_connect() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        drop(listener);
        let error = check(&args(&["--addr", &addr])).await.unwrap_err();
        assert!(format!("{error:#}").contains("cannot connect"), "{error:#}");
    }

    #[tokio::test]
    async fn silent_peer_times_out() {
        // Accepts TCP but never speaks HTTP/2: the check must give up after
        // --timeout-secs instead of hanging.
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap().to_string();
        let held = tokio::spawn(async move {
            let mut held = Vec::new();
            while let Ok((socket, _)) = listener.accept().await {
                held.push(socket);
            }
        });
        let result = tokio::time::timeout(
            Duration::from_secs(30),
            check(&args(&["--addr", &addr, "--timeout-secs", "1"])),
        )
        .await
        .expect("the check itself must time out");
        let error = format!("{:#}", result.unwrap_err());
        assert!(
            error.contains("within") || error.contains("timed out"),
            "{error}"
        );
        held.abort();
    }

    #[test]
    fn bad_flags_are_refused() {
        #[derive(Parser, Debug)]
        struct Flags {
            #[command(flatten)]
            health: HealthArgs,
        }
        assert!(
            Flags::try_parse_from(["health"]).is_err(),
            "--addr is required"
        );
        assert!(Flags::try_parse_from(["health", "--addr", "a:1", "--timeout-secs", "0"]).is_err());
    }

    #[tokio::test]
    async fn bad_addr_is_named() {
        let error = check(&args(&["--addr", "no port here", "--every-address"]))
            .await
            .unwrap_err();
        assert!(format!("{error:#}").contains("no port here"), "{error:#}");
    }
}
