//! The gateway's one config type: every flag has an env var and a documented
//! default (`cordvip serve gateway --help`).

use std::path::PathBuf;

use cordvip_rpc::{BackendTlsArgs, ServerArgs};
use cordvip_telemetry::TelemetryArgs;

pub const DEFAULT_POINTCLOUD: &str = "127.0.0.1:50051";
pub const DEFAULT_ENCODER: &str = "127.0.0.1:50053";
pub const DEFAULT_POLICY: &str = "127.0.0.1:50054";
/// How often backend names are resolved again, so replicas that join or
/// leave (compose scale, a Kubernetes headless service) are followed.
pub const DEFAULT_DISCOVERY_REFRESH_SECS: f64 = 5.0;
/// One backend call; the DDIM loop of the paper-size model on two CPU cores
/// takes about two seconds.
pub const DEFAULT_CALL_TIMEOUT_MS: u64 = 5_000;
/// A TCP connect to a replica: well above a data-centre or LAN round trip,
/// yet what a step waits when it picks a replica that just died (its
/// address no longer answers) before the retry on another.
pub const DEFAULT_CONNECT_TIMEOUT_MS: u64 = 500;
/// A whole control step; a client's own grpc-timeout shortens it.
pub const DEFAULT_STEP_TIMEOUT_MS: u64 = 10_000;
pub const DEFAULT_RETRIES: u32 = 2;
pub const DEFAULT_MAX_IN_FLIGHT: usize = 64;
pub const DEFAULT_MAX_SESSIONS: usize = 1024;
/// The authors' 5 Hz control rate.
pub const DEFAULT_STEP_PERIOD_MS: u64 = 200;
/// Observations a session stream may queue while its previous step runs.
pub const DEFAULT_SESSION_QUEUE: usize = 2;
/// Ten times the 5 Hz control rate: room for retries and a few clients
/// behind one key, not for a runaway loop.
pub const DEFAULT_RATE_LIMIT_PER_SEC: f64 = 50.0;
pub const DEFAULT_RATE_LIMIT_BURST: u32 = 20;

#[derive(Debug, Clone, clap::Args)]
pub struct GatewayConfig {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub telemetry: TelemetryArgs,
    #[command(flatten)]
    pub backend_tls: BackendTlsArgs,
    /// Point-cloud replicas: comma-separated HOST:PORT. Every address a name
    /// resolves to is a replica (compose scale, a headless service).
    #[arg(long, env = "CORDVIP_GATEWAY_POINTCLOUD", value_delimiter = ',',
          default_value = DEFAULT_POINTCLOUD)]
    pub pointcloud: Vec<String>,
    /// Encoder replicas, as for --pointcloud.
    #[arg(long, env = "CORDVIP_GATEWAY_ENCODER", value_delimiter = ',',
          default_value = DEFAULT_ENCODER)]
    pub encoder: Vec<String>,
    /// Policy replicas, as for --pointcloud.
    #[arg(long, env = "CORDVIP_GATEWAY_POLICY", value_delimiter = ',',
          default_value = DEFAULT_POLICY)]
    pub policy: Vec<String>,
    /// Pose-tracker replicas. Without them every observation must carry
    /// the object poses its model needs.
    #[arg(long, env = "CORDVIP_GATEWAY_POSE_TRACKER", value_delimiter = ',')]
    pub pose_tracker: Vec<String>,
    /// Seconds between resolutions of the backend names.
    #[arg(long, env = "CORDVIP_GATEWAY_DISCOVERY_REFRESH_SECS",
          default_value_t = DEFAULT_DISCOVERY_REFRESH_SECS)]
    pub discovery_refresh_secs: f64,
    /// Deadline of each backend call, milliseconds.
    #[arg(long, env = "CORDVIP_GATEWAY_CALL_TIMEOUT_MS", default_value_t = DEFAULT_CALL_TIMEOUT_MS)]
    pub call_timeout_ms: u64,
    /// Deadline of a TCP connect to a backend replica, milliseconds.
    #[arg(long, env = "CORDVIP_GATEWAY_CONNECT_TIMEOUT_MS", default_value_t = DEFAULT_CONNECT_TIMEOUT_MS)]
    pub connect_timeout_ms: u64,
    /// Deadline of a whole step, milliseconds.
    #[arg(long, env = "CORDVIP_GATEWAY_STEP_TIMEOUT_MS", default_value_t = DEFAULT_STEP_TIMEOUT_MS)]
    pub step_timeout_ms: u64,
    /// Retries of a failed backend call, each on another replica.
    #[arg(long, env = "CORDVIP_GATEWAY_RETRIES", default_value_t = DEFAULT_RETRIES)]
    pub retries: u32,
    /// Steps in flight at once; more are shed with RESOURCE_EXHAUSTED.
    #[arg(long, env = "CORDVIP_GATEWAY_MAX_IN_FLIGHT", default_value_t = DEFAULT_MAX_IN_FLIGHT)]
    pub max_in_flight: usize,
    /// Sessions held; when full, the least recently used one is dropped.
    #[arg(long, env = "CORDVIP_GATEWAY_MAX_SESSIONS", default_value_t = DEFAULT_MAX_SESSIONS)]
    pub max_sessions: usize,
    /// Time between the action steps of a chunk (the control period), ms.
    #[arg(long, env = "CORDVIP_GATEWAY_STEP_PERIOD_MS", default_value_t = DEFAULT_STEP_PERIOD_MS)]
    pub step_period_ms: u64,
    /// Observations a session stream queues behind a running step; when
    /// another comes, the oldest waiting one is answered with a StepError
    /// (superseded) and not used, so the newest is served next.
    #[arg(long, env = "CORDVIP_GATEWAY_SESSION_QUEUE", default_value_t = DEFAULT_SESSION_QUEUE)]
    pub session_queue: usize,
    /// File of API keys, one per line: `KEY` or `CLIENT_NAME KEY`; `#`
    /// starts a comment.
    #[arg(long, env = "CORDVIP_GATEWAY_API_KEYS_FILE", value_name = "PATH")]
    pub api_keys_file: Option<PathBuf>,
    /// API keys, comma-separated (added to those of --api-keys-file).
    #[arg(
        long,
        env = "CORDVIP_GATEWAY_API_KEYS",
        value_delimiter = ',',
        hide_env_values = true
    )]
    pub api_keys: Vec<String>,
    /// Serve without API keys on a non-loopback address. Without keys the
    /// gateway otherwise refuses to start anywhere but loopback.
    #[arg(long, env = "CORDVIP_GATEWAY_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,
    /// Steps per second each client may run (token bucket); 0 = unlimited.
    #[arg(long, env = "CORDVIP_GATEWAY_RATE_LIMIT_PER_SEC", default_value_t = DEFAULT_RATE_LIMIT_PER_SEC)]
    pub rate_limit_per_sec: f64,
    /// Steps a client may run at once above its rate.
    #[arg(long, env = "CORDVIP_GATEWAY_RATE_LIMIT_BURST", default_value_t = DEFAULT_RATE_LIMIT_BURST)]
    pub rate_limit_burst: u32,
    /// Points of named objects when a step has several, `ID=POINTS`
    /// (comma-separated; the authors' two-object tasks use 824 + 200).
    /// Objects not named share what is left of the model's object points.
    #[arg(long, env = "CORDVIP_GATEWAY_OBJECT_POINTS", value_delimiter = ',',
          value_parser = cordvip_rpc::parse_object_points)]
    pub object_points: Vec<(String, u32)>,
}
