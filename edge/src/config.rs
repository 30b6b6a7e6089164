//! The agent's one config type. Every field is a flag with an environment
//! variable (`CORDVIP_EDGE_*`) and a documented default; `cordvip edge
//! --help` prints them.

use std::net::IpAddr;
use std::path::PathBuf;
use std::time::Duration;

use cordvip_dynamixel::{BusConfig, LeapConfig};
use cordvip_rtde::UrConfig;
use cordvip_rtde::arm::{
    DEFAULT_DASHBOARD_PORT, DEFAULT_GAIN, DEFAULT_LOOKAHEAD_TIME_SECS, DEFAULT_RTDE_PORT,
    DEFAULT_SCRIPT_PORT,
};

use crate::recording::ActionSource;
use crate::schedule::BlendMode;

/// The gateway on this host (`cordvip_rpc::ports::GATEWAY`).
pub const DEFAULT_GATEWAY_URL: &str = "http://127.0.0.1:50050";
pub const DEFAULT_ROBOT_ID: &str = "ur5-leap-right";
/// The paper's control rate.
pub const DEFAULT_RATE_HZ: f64 = 5.0;
/// The UR5 CB3 controller's rate (e-Series: 500).
pub const DEFAULT_SERVO_HZ: f64 = 125.0;
/// ACT's ensembling constant m.
pub const DEFAULT_AVERAGE_DECAY: f64 = 0.01;
/// Control periods added to each action step's due time: none, the
/// authors' runner, which commands each target the moment it arrives.
pub const DEFAULT_ACTION_DELAY_STEPS: u32 = 0;
/// Hold still after this long without a usable chunk.
pub const DEFAULT_WATCHDOG_MS: u64 = 1000;
pub const DEFAULT_BACKOFF_MIN_MS: u64 = 100;
pub const DEFAULT_BACKOFF_MAX_MS: u64 = 5000;
/// Connecting, opening the session and receiving SessionAccepted must take
/// no longer than this.
pub const DEFAULT_CONNECT_TIMEOUT_MS: u64 = 2000;
/// `cordvip-sim serve`'s default address.
pub const DEFAULT_SIM_URL: &str = "http://127.0.0.1:50060";
/// Fraction of the URDF velocity limits the agent may use.
pub const DEFAULT_VELOCITY_SCALE: f64 = 1.0;
/// The LEAP Hand's USB serial adapter (a `/dev/serial/by-id/...` link is
/// steadier when several adapters are plugged in).
pub const DEFAULT_LEAP_PORT: &str = "/dev/ttyUSB0";

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DriverKind {
    /// The kinematic stand-in cell (no hardware).
    Kinematic,
    /// The simulated cell over gRPC (`--sim`, `--sim-task`, `--sim-seed`).
    Sim,
    /// The UR5 over RTDE and the LEAP Hand over Dynamixel (`--ur-*`,
    /// `--leap-*`).
    Real,
}

/// Where the object poses of a simulated episode come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum SimPoses {
    /// The cell's ground truth with every observation.
    #[default]
    GroundTruth,
    /// Ground truth with the first observation only, to start the tracks;
    /// afterwards the gateway's pose tracker follows the objects in the
    /// rendered depth, as on the real cell.
    Tracked,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BlendArg {
    /// ACT-style weighted average of overlapping chunks (`--average-decay`):
    /// in the simulated cell it solved 42 of 50 PickPlace trials where
    /// `latest` solved 31 (BENCHMARKS.md).
    Average,
    /// The newest chunk wins from its arrival.
    Latest,
    /// Each chunk runs its executed steps to the end before the next one
    /// is taken (the authors' runner).
    Commit,
}

/// Configuration of the robot-edge agent.
#[derive(Debug, Clone, clap::Args)]
pub struct EdgeConfig {
    /// Gateway URL. With --gateway-tls-ca the connection is https whatever
    /// the scheme written here.
    #[arg(long, env = "CORDVIP_EDGE_GATEWAY", default_value = DEFAULT_GATEWAY_URL)]
    pub gateway: String,
    #[command(flatten)]
    pub gateway_tls: cordvip_rpc::GatewayTlsArgs,
    /// API key, sent as `authorization: Bearer <key>`.
    #[arg(long, env = "CORDVIP_EDGE_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Session id. Default: `edge-` and 16 random hex digits, new per run;
    /// a reconnect within the run resumes the same session.
    #[arg(long, env = "CORDVIP_EDGE_SESSION_ID")]
    pub session_id: Option<String>,
    /// Robot id, told to the gateway in SessionHello.
    #[arg(long, env = "CORDVIP_EDGE_ROBOT_ID", default_value = DEFAULT_ROBOT_ID)]
    pub robot_id: String,
    /// Episode id of this run's observations and recording. Default:
    /// `episode-` and 16 random hex digits.
    #[arg(long, env = "CORDVIP_EDGE_EPISODE_ID")]
    pub episode_id: Option<String>,
    /// Observation (control) rate, Hz.
    #[arg(long, env = "CORDVIP_EDGE_RATE_HZ", default_value_t = DEFAULT_RATE_HZ)]
    pub rate_hz: f64,
    /// Servo rate at which targets are interpolated and commanded, Hz (125
    /// for a UR5 CB3, 500 for an e-Series).
    #[arg(long, env = "CORDVIP_EDGE_SERVO_HZ", default_value_t = DEFAULT_SERVO_HZ)]
    pub servo_hz: f64,
    /// How overlapping action chunks combine.
    #[arg(long, env = "CORDVIP_EDGE_BLEND", value_enum, default_value_t = BlendArg::Average)]
    pub blend: BlendArg,
    /// For `--blend average`: weight exp(-m·i) for the i-th oldest chunk
    /// (ACT's m; 0 = plain mean, negative favours newer chunks).
    #[arg(long, env = "CORDVIP_EDGE_AVERAGE_DECAY", default_value_t = DEFAULT_AVERAGE_DECAY, allow_negative_numbers = true)]
    pub average_decay: f64,
    /// Control periods by which every action step is due later than the
    /// gateway plans it (step n_obs - 1 due when the newest observation was
    /// captured). The authors' action is the measured state two frames on,
    /// commanded at once: on their robot, whose servos take about that long
    /// to reach a target, the demonstrations' pace. A robot that reaches a
    /// target within one period (the simulated cell) runs that convention
    /// two periods ahead of its demonstrations unless delayed by 2.
    #[arg(long, env = "CORDVIP_EDGE_ACTION_DELAY_STEPS", default_value_t = DEFAULT_ACTION_DELAY_STEPS)]
    pub action_delay_steps: u32,
    /// Hold the robot still when no usable chunk arrived for this long, ms.
    #[arg(long, env = "CORDVIP_EDGE_WATCHDOG_MS", default_value_t = DEFAULT_WATCHDOG_MS)]
    pub watchdog_ms: u64,
    /// First reconnect delay, ms; doubles per failed attempt.
    #[arg(long, env = "CORDVIP_EDGE_BACKOFF_MIN_MS", default_value_t = DEFAULT_BACKOFF_MIN_MS)]
    pub backoff_min_ms: u64,
    /// Longest reconnect delay, ms.
    #[arg(long, env = "CORDVIP_EDGE_BACKOFF_MAX_MS", default_value_t = DEFAULT_BACKOFF_MAX_MS)]
    pub backoff_max_ms: u64,
    /// Deadline for connecting and being accepted, ms.
    #[arg(long, env = "CORDVIP_EDGE_CONNECT_TIMEOUT_MS", default_value_t = DEFAULT_CONNECT_TIMEOUT_MS)]
    pub connect_timeout_ms: u64,
    /// Fraction (0, 1] of the URDF velocity limits the agent may command.
    #[arg(long, env = "CORDVIP_EDGE_VELOCITY_SCALE", default_value_t = DEFAULT_VELOCITY_SCALE)]
    pub velocity_scale: f64,
    /// URDF with the joint limits. Default: the built-in UR5 + right LEAP
    /// Hand (assets/robot/ur5_leap_right.urdf, compiled in).
    #[arg(long, env = "CORDVIP_EDGE_URDF", value_name = "PATH")]
    pub urdf: Option<PathBuf>,
    /// The 22 URDF joint names in joint-vector order, comma-separated.
    /// Default: the built-in robot's (leap_0..leap_15, shoulder_pan …
    /// wrist_3).
    #[arg(
        long,
        env = "CORDVIP_EDGE_JOINT_NAMES",
        value_delimiter = ',',
        value_name = "NAMES"
    )]
    pub joint_names: Vec<String>,
    /// Record the run as one episode into this zarr dataset (created if
    /// missing, appended to otherwise).
    #[arg(long, env = "CORDVIP_EDGE_RECORD", value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Point-cloud service whose InteractionCloud fills the recording's
    /// hand and object clouds and contact maps at commit.
    #[arg(long, env = "CORDVIP_EDGE_POINTCLOUD", value_name = "URL")]
    pub pointcloud: Option<String>,
    /// Points of a recorded object's clouds and contact maps, `ID=POINTS`
    /// (comma-separated or repeated; the authors' two-object tasks use 824
    /// + 200). Objects not named get the point-cloud service's default.
    #[arg(long, env = "CORDVIP_EDGE_RECORD_OBJECT_POINTS", value_delimiter = ',',
          value_name = "ID=POINTS", value_parser = cordvip_rpc::parse_object_points)]
    pub record_object_points: Vec<(String, u32)>,
    /// For `--drivers sim` with `--record`: commit only the episodes the
    /// cell judged successful (expert demonstrations: the authors train on
    /// those). Default: every episode.
    #[arg(long, env = "CORDVIP_EDGE_RECORD_SUCCESSES_ONLY")]
    pub record_successes_only: bool,
    /// With `--record`, what each frame's `joint_action` is: `measured`,
    /// the authors' rule, the joint state 2 frames on; `commanded`, the
    /// target sent to the drivers at the next frame, which keeps a closed
    /// hand squeezing.
    #[arg(long, env = "CORDVIP_EDGE_RECORD_ACTIONS", value_enum,
          default_value_t = ActionSource::Measured)]
    pub record_actions: ActionSource,
    /// Which drivers run the robot.
    #[arg(long, env = "CORDVIP_EDGE_DRIVERS", value_enum, default_value_t = DriverKind::Kinematic)]
    pub drivers: DriverKind,
    /// Simulated cell address, for `--drivers sim`.
    #[arg(long, env = "CORDVIP_EDGE_SIM", value_name = "URL", default_value = DEFAULT_SIM_URL)]
    pub sim: String,
    /// For `--drivers sim`: the task the cell is reset to (default: the
    /// first it lists).
    #[arg(long, env = "CORDVIP_EDGE_SIM_TASK")]
    pub sim_task: Option<String>,
    /// For `--drivers sim`: the seed that places the task's objects.
    #[arg(long, env = "CORDVIP_EDGE_SIM_SEED", default_value_t = 0)]
    pub sim_seed: u64,
    /// For `--drivers sim`: where object poses come from.
    #[arg(long, env = "CORDVIP_EDGE_SIM_POSES", value_enum, default_value_t = SimPoses::GroundTruth)]
    pub sim_poses: SimPoses,
    /// For `--drivers sim`: run this many episodes, seeds `--sim-seed`,
    /// `--sim-seed`+1, …, each ended by the cell's success test or its
    /// step budget (or Ctrl-C), then exit. Default: one.
    #[arg(long, env = "CORDVIP_EDGE_EPISODES", value_name = "N")]
    pub episodes: Option<u32>,
    /// For `--drivers sim`: end each episode after at most this many
    /// control steps, even when the task allows more (its success test
    /// still decides). Default: the task's own budget (the paper's).
    #[arg(long, env = "CORDVIP_EDGE_MAX_STEPS", value_name = "N")]
    pub max_steps: Option<u32>,
    /// Write what the run did as JSON here when it ends: per episode the
    /// cell's verdict (with `--episodes`) and every step's latency.
    #[arg(long, env = "CORDVIP_EDGE_REPORT", value_name = "PATH")]
    pub report: Option<PathBuf>,
    /// For `--drivers real` (required there): the UR controller's IP
    /// address.
    #[arg(long, env = "CORDVIP_EDGE_UR_HOST", value_name = "IP")]
    pub ur_host: Option<IpAddr>,
    /// For `--drivers real`: the controller's RTDE port.
    #[arg(long, env = "CORDVIP_EDGE_UR_RTDE_PORT", default_value_t = DEFAULT_RTDE_PORT)]
    pub ur_rtde_port: u16,
    /// For `--drivers real`: the controller's dashboard port.
    #[arg(long, env = "CORDVIP_EDGE_UR_DASHBOARD_PORT", default_value_t = DEFAULT_DASHBOARD_PORT)]
    pub ur_dashboard_port: u16,
    /// For `--drivers real`: the port the control script is sent to (the
    /// realtime interface).
    #[arg(long, env = "CORDVIP_EDGE_UR_SCRIPT_PORT", default_value_t = DEFAULT_SCRIPT_PORT)]
    pub ur_script_port: u16,
    /// For `--drivers real`: servoj lookahead time, s (the controller
    /// allows 0.03–0.2; longer is smoother and lags more).
    #[arg(long, env = "CORDVIP_EDGE_UR_LOOKAHEAD_SECS", default_value_t = DEFAULT_LOOKAHEAD_TIME_SECS)]
    pub ur_lookahead_secs: f64,
    /// For `--drivers real`: servoj gain (the controller allows 100–2000;
    /// higher follows more stiffly).
    #[arg(long, env = "CORDVIP_EDGE_UR_GAIN", default_value_t = DEFAULT_GAIN)]
    pub ur_gain: f64,
    /// For `--drivers real`: servoj time t, s (at least the controller's
    /// 0.002). Default: one controller cycle (2 ms e-Series, 8 ms CB3).
    #[arg(long, env = "CORDVIP_EDGE_UR_SERVO_TIME_SECS", value_name = "SECS")]
    pub ur_servo_time_secs: Option<f64>,
    /// For `--drivers real`: a UR state older than this, ms, means the
    /// controller stopped streaming, and ends the run. Default: the RTDE
    /// driver's (100 ms).
    #[arg(long, env = "CORDVIP_EDGE_UR_STATE_TIMEOUT_MS", value_name = "MS")]
    pub ur_state_timeout_ms: Option<u64>,
    /// For `--drivers real`: the LEAP Hand's serial device.
    #[arg(long, env = "CORDVIP_EDGE_LEAP_PORT", value_name = "PATH", default_value = DEFAULT_LEAP_PORT)]
    pub leap_port: PathBuf,
    /// For `--drivers real`: the LEAP bus speed, baud (the hand's motors
    /// are set to 4 Mbaud).
    #[arg(long, env = "CORDVIP_EDGE_LEAP_BAUD", default_value_t = cordvip_dynamixel::bus::DEFAULT_BAUD_RATE)]
    pub leap_baud: u32,
    /// For `--drivers real`: Return Delay Time written to every LEAP motor
    /// at start-up, µs (even, at most 508; the LEAP authors suggest 0).
    /// Default: leave the motors' own value.
    #[arg(long, env = "CORDVIP_EDGE_LEAP_RETURN_DELAY_US", value_name = "US")]
    pub leap_return_delay_us: Option<u16>,
    /// For `--drivers real`: the LEAP motors' Goal Current, mA, which caps
    /// the grip (350 for the lite hand, 550 for the full one).
    #[arg(long, env = "CORDVIP_EDGE_LEAP_GOAL_CURRENT_MA", default_value_t = cordvip_dynamixel::leap::DEFAULT_GOAL_CURRENT_MA)]
    pub leap_goal_current_ma: u16,
}

/// A flag whose value the agent cannot run with.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--{flag}: {reason}")]
pub struct ConfigError {
    pub flag: &'static str,
    pub reason: String,
}

/// A driver's refusal of a field of its config, by the flag that sets the
/// field. The fields no flag sets keep the drivers' defaults, so a refusal
/// of one is reported under `--drivers`.
fn refused_by_driver(field: &str, reason: String) -> ConfigError {
    let flag = match field {
        "lookahead_time_secs" => "ur-lookahead-secs",
        "gain" => "ur-gain",
        "servo_time_secs" => "ur-servo-time-secs",
        "return_delay_us" => "leap-return-delay-us",
        _ => "drivers",
    };
    ConfigError { flag, reason }
}

impl EdgeConfig {
    /// Checks every value before anything starts.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |flag: &'static str, reason: String| Err(ConfigError { flag, reason });
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return bad("rate-hz", format!("must be positive, got {}", self.rate_hz));
        }
        if !(self.servo_hz.is_finite() && self.servo_hz >= self.rate_hz) {
            return bad(
                "servo-hz",
                format!(
                    "must be at least --rate-hz ({}), got {}",
                    self.rate_hz, self.servo_hz
                ),
            );
        }
        if !self.average_decay.is_finite() {
            return bad("average-decay", "must be finite".to_owned());
        }
        if self.watchdog_ms == 0 {
            return bad("watchdog-ms", "must be positive".to_owned());
        }
        if self.backoff_min_ms == 0 || self.backoff_min_ms > self.backoff_max_ms {
            return bad(
                "backoff-min-ms",
                format!(
                    "must be positive and at most --backoff-max-ms ({}), got {}",
                    self.backoff_max_ms, self.backoff_min_ms
                ),
            );
        }
        if self.connect_timeout_ms == 0 {
            return bad("connect-timeout-ms", "must be positive".to_owned());
        }
        if !(self.velocity_scale > 0.0 && self.velocity_scale <= 1.0) {
            return bad(
                "velocity-scale",
                format!("must be in (0, 1], got {}", self.velocity_scale),
            );
        }
        if let Some(episodes) = self.episodes {
            if episodes == 0 {
                return bad("episodes", "must be at least 1".to_owned());
            }
            if self.drivers != DriverKind::Sim {
                return bad(
                    "episodes",
                    "needs --drivers sim: only the simulated cell judges an episode".to_owned(),
                );
            }
        }
        if self.max_steps == Some(0) {
            return bad("max-steps", "must be at least 1".to_owned());
        }
        if self.max_steps.is_some() && self.drivers != DriverKind::Sim {
            return bad(
                "max-steps",
                "needs --drivers sim: only the simulated cell counts steps".to_owned(),
            );
        }
        if self.pointcloud.is_some() && self.record.is_none() {
            return bad(
                "pointcloud",
                "only fills recordings; it needs --record".to_owned(),
            );
        }
        if !self.record_object_points.is_empty() && self.pointcloud.is_none() {
            return bad(
                "record-object-points",
                "sizes the recording's clouds; it needs --pointcloud".to_owned(),
            );
        }
        for (i, (id, points)) in self.record_object_points.iter().enumerate() {
            if *points == 0 {
                return bad(
                    "record-object-points",
                    format!("{id}: needs at least one point"),
                );
            }
            if self.record_object_points[..i]
                .iter()
                .any(|(seen, _)| seen == id)
            {
                return bad("record-object-points", format!("{id} is given twice"));
            }
        }
        if self.record_actions != ActionSource::Measured && self.record.is_none() {
            return bad(
                "record-actions",
                "chooses what is recorded; it needs --record".to_owned(),
            );
        }
        if self.record_successes_only {
            if self.record.is_none() {
                return bad(
                    "record-successes-only",
                    "chooses what is recorded; it needs --record".to_owned(),
                );
            }
            if self.drivers != DriverKind::Sim {
                return bad(
                    "record-successes-only",
                    "needs --drivers sim: only the simulated cell judges an episode".to_owned(),
                );
            }
        }
        if self.drivers == DriverKind::Real {
            self.validate_real()?;
        }
        Ok(())
    }

    /// The `--ur-*` and `--leap-*` flags. The ranges are the drivers' own
    /// checks, run here so that a bad value is refused, by its flag, before
    /// anything connects.
    fn validate_real(&self) -> Result<(), ConfigError> {
        let bad = |flag: &'static str, reason: String| Err(ConfigError { flag, reason });
        for (flag, port) in [
            ("ur-rtde-port", self.ur_rtde_port),
            ("ur-dashboard-port", self.ur_dashboard_port),
            ("ur-script-port", self.ur_script_port),
        ] {
            if port == 0 {
                return bad(flag, "must be a port number, got 0".to_owned());
            }
        }
        if self.ur_state_timeout_ms == Some(0) {
            return bad("ur-state-timeout-ms", "must be positive".to_owned());
        }
        if self.leap_baud == 0 {
            return bad("leap-baud", "must be positive".to_owned());
        }
        self.ur_config()?.validate().map_err(|error| match error {
            cordvip_rtde::Error::Config { field, reason } => refused_by_driver(field, reason),
            other => refused_by_driver("", other.to_string()),
        })?;
        self.leap_config().validate().map_err(|error| match error {
            cordvip_dynamixel::Error::Config { field, reason } => refused_by_driver(field, reason),
            other => refused_by_driver("", other.to_string()),
        })
    }

    /// The UR5 driver's settings from the `--ur-*` flags (the driver's
    /// defaults for the rest).
    pub fn ur_config(&self) -> Result<UrConfig, ConfigError> {
        let host = self.ur_host.ok_or_else(|| ConfigError {
            flag: "ur-host",
            reason: "is required with --drivers real: the UR controller's IP address".to_owned(),
        })?;
        let mut ur = UrConfig::new(host);
        ur.rtde_port = self.ur_rtde_port;
        ur.dashboard_port = self.ur_dashboard_port;
        ur.script_port = self.ur_script_port;
        ur.lookahead_time_secs = self.ur_lookahead_secs;
        ur.gain = self.ur_gain;
        ur.servo_time_secs = self.ur_servo_time_secs;
        if let Some(ms) = self.ur_state_timeout_ms {
            ur.state_timeout = Duration::from_millis(ms);
        }
        Ok(ur)
    }

    /// The LEAP Hand driver's settings from the `--leap-*` flags (the
    /// driver's defaults for the rest: IDs 0–15, the LEAP gains and
    /// limits).
    pub fn leap_config(&self) -> LeapConfig {
        let mut bus = BusConfig::new(&self.leap_port);
        bus.baud_rate = self.leap_baud;
        let mut leap = LeapConfig::new(bus);
        leap.return_delay_us = self.leap_return_delay_us;
        leap.goal_current_ma = self.leap_goal_current_ma;
        leap
    }

    pub fn blend_mode(&self) -> BlendMode {
        match self.blend {
            BlendArg::Latest => BlendMode::Latest,
            BlendArg::Average => BlendMode::Average {
                decay: self.average_decay,
            },
            BlendArg::Commit => BlendMode::Commit,
        }
    }

    pub fn capture_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.rate_hz)
    }

    pub fn servo_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.servo_hz)
    }

    pub fn watchdog(&self) -> Duration {
        Duration::from_millis(self.watchdog_ms)
    }

    pub fn connect_timeout(&self) -> Duration {
        Duration::from_millis(self.connect_timeout_ms)
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;

    #[derive(Parser)]
    struct Flags {
        #[command(flatten)]
        config: EdgeConfig,
    }

    fn parse(flags: &[&str]) -> EdgeConfig {
        Flags::try_parse_from(std::iter::once("edge").chain(flags.iter().copied()))
            .unwrap()
            .config
    }

    #[test]
    fn defaults_are_the_documented_ones_and_valid() {
        let config = parse(&[]);
        assert_eq!(
            config.gateway,
            format!("http://127.0.0.1:{}", cordvip_rpc::ports::GATEWAY)
        );
        assert_eq!(config.rate_hz, 5.0);
        assert_eq!(config.servo_hz, 125.0);
        assert_eq!(
            config.blend_mode(),
            BlendMode::Average {
                decay: DEFAULT_AVERAGE_DECAY
            }
        );
        assert_eq!(config.watchdog(), Duration::from_secs(1));
        assert_eq!(config.drivers, DriverKind::Kinematic);
        assert_eq!(config.action_delay_steps, DEFAULT_ACTION_DELAY_STEPS);
        config.validate().unwrap();
    }

    #[test]
    fn action_delay_is_whole_control_periods() {
        assert_eq!(parse(&["--action-delay-steps", "2"]).action_delay_steps, 2);
        for bad in ["-1", "1.5", "two"] {
            let flags = ["edge", "--action-delay-steps", bad];
            assert!(
                Flags::try_parse_from(flags).is_err(),
                "{bad:?} was accepted"
            );
        }
    }

    #[test]
    fn record_object_points_are_id_points_pairs_comma_separated_or_repeated() {
        let config = parse(&[
            "--drivers",
            "sim",
            "--record",
            "d.zarr",
            "--pointcloud",
            "http://127.0.0.1:1",
            "--record-object-points",
            "toy=312,bowl=200",
            "--record-object-points",
            "cup=64",
            "--record-successes-only",
        ]);
        assert_eq!(
            config.record_object_points,
            [
                ("toy".to_owned(), 312),
                ("bowl".to_owned(), 200),
                ("cup".to_owned(), 64)
            ]
        );
        assert!(config.record_successes_only);
        config.validate().unwrap();
        for bad in ["toy", "=3", "toy=many", "toy=-1"] {
            let flags = ["edge", "--record-object-points", bad];
            assert!(
                Flags::try_parse_from(flags).is_err(),
                "{bad:?} was accepted"
            );
        }
    }

    #[test]
    fn blend_average_takes_the_decay_including_negative_ones() {
        let config = parse(&["--blend", "average", "--average-decay", "-0.2"]);
        assert_eq!(config.blend_mode(), BlendMode::Average { decay: -0.2 });
    }

    #[test]
    fn bad_values_name_their_flag() {
        let cases: &[(&[&str], &str)] = &[
            (&["--rate-hz", "0"], "rate-hz"),
            (&["--rate-hz", "10", "--servo-hz", "5"], "servo-hz"),
            (&["--watchdog-ms", "0"], "watchdog-ms"),
            (
                &["--backoff-min-ms", "600", "--backoff-max-ms", "500"],
                "backoff-min-ms",
            ),
            (&["--velocity-scale", "1.5"], "velocity-scale"),
            (&["--pointcloud", "http://127.0.0.1:1"], "pointcloud"),
            (
                &["--record-object-points", "toy=300"],
                "record-object-points",
            ),
            (
                &[
                    "--record",
                    "d.zarr",
                    "--pointcloud",
                    "http://127.0.0.1:1",
                    "--record-object-points",
                    "toy=0",
                ],
                "record-object-points",
            ),
            (
                &[
                    "--record",
                    "d.zarr",
                    "--pointcloud",
                    "http://127.0.0.1:1",
                    "--record-object-points",
                    "toy=300,toy=200",
                ],
                "record-object-points",
            ),
            (&["--record-actions", "commanded"], "record-actions"),
            (
                &["--drivers", "sim", "--record-successes-only"],
                "record-successes-only",
            ),
            (
                &["--record", "d.zarr", "--record-successes-only"],
                "record-successes-only",
            ),
            (&["--drivers", "sim", "--episodes", "0"], "episodes"),
            (&["--episodes", "3"], "episodes"),
            (&["--drivers", "sim", "--max-steps", "0"], "max-steps"),
            (&["--drivers", "real"], "ur-host"),
        ];
        for (flags, flag) in cases {
            let err = parse(flags).validate().unwrap_err();
            assert_eq!(err.flag, *flag, "{flags:?}: {err}");
        }
    }

    const REAL: [&str; 4] = ["--drivers", "real", "--ur-host", "192.168.1.10"];

    #[test]
    fn the_real_cell_defaults_are_the_drivers_own() {
        let config = parse(&REAL);
        config.validate().unwrap();
        let ur = config.ur_config().unwrap();
        assert_eq!(ur.host.to_string(), "192.168.1.10");
        assert_eq!(
            (ur.rtde_port, ur.dashboard_port, ur.script_port),
            (30004, 29999, 30003)
        );
        let driver = UrConfig::new(ur.host);
        assert_eq!(
            ur, driver,
            "nothing else differs from the driver's defaults"
        );
        let leap = config.leap_config();
        assert_eq!(leap.bus.port, PathBuf::from("/dev/ttyUSB0"));
        assert_eq!(leap.bus.baud_rate, 4_000_000);
        assert_eq!(leap, LeapConfig::new(BusConfig::new("/dev/ttyUSB0")));
    }

    #[test]
    fn real_cell_flags_reach_the_driver_configs() {
        let mut flags = REAL.to_vec();
        flags.extend([
            "--ur-rtde-port",
            "40004",
            "--ur-lookahead-secs",
            "0.05",
            "--ur-servo-time-secs",
            "0.008",
            "--ur-state-timeout-ms",
            "1000",
            "--leap-port",
            "/dev/serial/by-id/leap",
            "--leap-return-delay-us",
            "0",
            "--leap-goal-current-ma",
            "550",
        ]);
        let config = parse(&flags);
        config.validate().unwrap();
        let ur = config.ur_config().unwrap();
        assert_eq!(ur.rtde_port, 40004);
        assert_eq!(ur.lookahead_time_secs, 0.05);
        assert_eq!(ur.servo_time_secs, Some(0.008));
        assert_eq!(ur.state_timeout, Duration::from_secs(1));
        let leap = config.leap_config();
        assert_eq!(leap.bus.port, PathBuf::from("/dev/serial/by-id/leap"));
        assert_eq!(leap.return_delay_us, Some(0));
        assert_eq!(leap.goal_current_ma, 550);
    }

    #[test]
    fn real_cell_values_the_drivers_refuse_name_their_flag() {
        let cases: &[(&[&str], &str)] = &[
            (&["--ur-gain", "50"], "ur-gain"),
            (&["--ur-lookahead-secs", "0.5"], "ur-lookahead-secs"),
            (&["--ur-servo-time-secs", "0.001"], "ur-servo-time-secs"),
            (&["--ur-script-port", "0"], "ur-script-port"),
            (&["--ur-state-timeout-ms", "0"], "ur-state-timeout-ms"),
            (&["--leap-baud", "0"], "leap-baud"),
            (&["--leap-return-delay-us", "3"], "leap-return-delay-us"),
        ];
        for (extra, flag) in cases {
            let flags: Vec<&str> = REAL.iter().chain(extra.iter()).copied().collect();
            let err = parse(&flags).validate().unwrap_err();
            assert_eq!(err.flag, *flag, "{flags:?}: {err}");
        }
        // The same values are not checked for drivers that do not use them.
        parse(&["--ur-gain", "50"]).validate().unwrap();
    }
}
