//! The robot-edge agent: it drives the UR5 + LEAP cell, streams
//! observations to the gateway at the control rate and executes the action
//! chunks that come back, safely, and records episodes.
//!
//! - [`config`]: the agent's one config type (flags, env vars, defaults).
//! - [`drivers`]: the arm, hand, camera and object-pose traits, and the
//!   kinematic stand-in cell.
//! - [`clock`]: the monotonic agent timeline and its wall-clock anchor.
//! - [`schedule`]: chunks → per-tick targets (late steps dropped, blending,
//!   interpolation); pure.
//! - [`safety`]: joint and velocity limits from the URDF, applied to every
//!   command.
//! - [`control_loop`]: the servo thread (pacing, watchdog, safety states).
//! - [`session`]: the `Gateway.Session` stream (capture, sequence numbers,
//!   reconnects with backoff, metadata).
//! - [`recording`]: episodes into the authors' zarr layout, committed
//!   atomically.
//! - [`episodes`]: episodes on the simulated cell, each ended and judged
//!   by the cell's own success test.
//!
//! [`run`] composes them: `cordvip edge` calls it with the drivers the
//! flags chose and Ctrl-C as the shutdown.

pub mod clock;
pub mod config;
pub mod control_loop;
pub mod drivers;
pub mod episodes;
mod error;
pub mod recording;
pub mod safety;
pub mod schedule;
pub mod session;

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use cordvip_geometry::hand_cloud::BUILTIN_JOINT_LAYOUT;
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use tonic::transport::{Channel, Endpoint};

pub use config::EdgeConfig;
pub use error::EdgeError;

use crate::clock::AgentClock;
use crate::control_loop::{ServoCommand, ServoConfig, ServoLoop, ServoReport};
use crate::drivers::Drivers;
use crate::recording::{Dataset, EpisodeBuffer};
use crate::safety::SafetyLimits;
use crate::session::{
    Backoff, Sensors, Session, SessionSettings, SessionStats, StepLatency, StopReason,
};

/// gRPC keep-alive pings on the gateway connection: a gateway that
/// vanished without closing its socket is noticed within about two
/// intervals instead of at the next TCP timeout.
pub const KEEP_ALIVE_INTERVAL: Duration = Duration::from_secs(2);
pub const KEEP_ALIVE_TIMEOUT: Duration = Duration::from_secs(2);

/// What a run did.
#[derive(Debug, Clone)]
pub struct RunReport {
    pub session_id: String,
    pub episode_id: String,
    pub stop: StopReason,
    pub last_sent_seq: u64,
    pub session: SessionStats,
    pub servo: ServoReport,
    pub recorded: Option<RecordedEpisode>,
    /// The answered steps, oldest first (the newest
    /// [`session::STEP_LOG_CAPACITY`]).
    pub steps: Vec<StepLatency>,
    /// The capture period the run observed at: each observation's chunk
    /// is due before the next observation.
    pub capture_period: Duration,
}

impl RunReport {
    /// Observations whose chunk did not come within one capture period:
    /// answered late, or never answered (a step error or a lost reply).
    /// Counts late answers among [`Self::steps`] only, so a run longer
    /// than its step log undercounts them.
    pub fn deadline_misses(&self) -> u64 {
        let period_ms = self.capture_period.as_secs_f64() * 1e3;
        let late = self
            .steps
            .iter()
            .filter(|step| step.round_trip_ms > period_ms)
            .count() as u64;
        let unanswered = self
            .session
            .observations_sent
            .saturating_sub(self.session.chunks_received);
        late + unanswered
    }
}

/// Where the run's episode went.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedEpisode {
    pub dataset: PathBuf,
    pub frames: usize,
    /// Episodes in the dataset after this one.
    pub episodes: usize,
}

/// The limits `config` names (its URDF and joint names, or the built-in
/// robot's).
pub fn load_limits(config: &EdgeConfig) -> Result<SafetyLimits, EdgeError> {
    let limits = if config.joint_names.is_empty() {
        SafetyLimits::load(
            config.urdf.as_deref(),
            &BUILTIN_JOINT_LAYOUT,
            config.velocity_scale,
        )?
    } else {
        SafetyLimits::load(
            config.urdf.as_deref(),
            &config.joint_names,
            config.velocity_scale,
        )?
    };
    Ok(limits)
}

/// Runs the agent until `shutdown` completes or the gateway sends a stop:
/// the robot is held, the session closed, and the episode (with
/// `--record`) committed. A driver failure also holds the robot and ends
/// the run, with the error; its episode is not committed.
pub async fn run(
    config: EdgeConfig,
    drivers: Drivers,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<RunReport, EdgeError> {
    run_session(config, drivers, shutdown).await?.commit().await
}

/// A run whose session has ended, the robot held, and whose episode (with
/// `--record`) waits for the caller's decision: [`FinishedRun::commit`]
/// writes it, [`FinishedRun::discard`] drops it. The report's `recorded`
/// is set by the commit.
pub struct FinishedRun {
    pub report: RunReport,
    pending: Option<PendingEpisode>,
}

struct PendingEpisode {
    dataset: Dataset,
    buffer: EpisodeBuffer,
    pointcloud: Option<PointCloudServiceClient<Channel>>,
    object_points: Vec<(String, u32)>,
}

impl FinishedRun {
    /// Commits the episode (its clouds filled first with `--pointcloud`),
    /// if the run recorded frames.
    pub async fn commit(self) -> Result<RunReport, EdgeError> {
        let Self {
            mut report,
            pending,
        } = self;
        let Some(PendingEpisode {
            mut dataset,
            buffer,
            pointcloud,
            object_points,
        }) = pending
        else {
            return Ok(report);
        };
        let mut episode = buffer.into_episode()?;
        if let Some(mut client) = pointcloud {
            episode.fill_clouds(&mut client, &object_points).await?;
        }
        let frames = episode.frames;
        let dataset = blocking(move || dataset.commit(&episode).map(|()| dataset)).await??;
        tracing::info!(dataset = %dataset.path().display(), frames, episodes = dataset.episodes(), "episode committed");
        report.recorded = Some(RecordedEpisode {
            dataset: dataset.path().to_owned(),
            frames,
            episodes: dataset.episodes(),
        });
        Ok(report)
    }

    /// Drops the recorded frames; `why` goes to the log.
    pub fn discard(self, why: &str) -> RunReport {
        if let Some(pending) = &self.pending {
            tracing::info!(
                dataset = %pending.dataset.path().display(),
                frames = pending.buffer.len(),
                why,
                "episode not committed"
            );
        }
        self.report
    }
}

/// [`run`] up to the commit: the session runs until `shutdown` or a stop,
/// the robot is held and the session closed; the episode is left to the
/// returned [`FinishedRun`].
pub async fn run_session(
    config: EdgeConfig,
    drivers: Drivers,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<FinishedRun, EdgeError> {
    config.validate()?;
    let limits = load_limits(&config)?;
    let endpoint = gateway_endpoint(&config)?;
    let clock = AgentClock::start();
    let session_id = config
        .session_id
        .clone()
        .unwrap_or_else(|| random_id("edge"));
    let episode_id = config
        .episode_id
        .clone()
        .unwrap_or_else(|| random_id("episode"));

    let dataset = match &config.record {
        Some(path) => {
            let path = path.clone();
            Some(blocking(move || Dataset::open(&path)).await??)
        }
        None => None,
    };
    let pointcloud = match &config.pointcloud {
        Some(url) => Some(connect_pointcloud(url, config.connect_timeout()).await?),
        None => None,
    };

    let Drivers {
        arm,
        hand,
        camera,
        object_poses,
    } = drivers;
    let mut servo = ServoLoop::start(
        arm,
        hand,
        limits,
        ServoConfig {
            period: config.servo_period(),
            watchdog: config.watchdog(),
            blend: config.blend_mode(),
        },
        clock,
    )
    .await?;
    let settings = SessionSettings {
        endpoint,
        api_key: config.api_key.clone(),
        session_id,
        robot_id: config.robot_id.clone(),
        episode_id: episode_id.clone(),
        capture_period: config.capture_period(),
        connect_timeout: config.connect_timeout(),
        backoff: Backoff::new(
            Duration::from_millis(config.backoff_min_ms),
            Duration::from_millis(config.backoff_max_ms),
        ),
        action_delay_steps: config.action_delay_steps,
    };
    let recording = dataset
        .as_ref()
        .map(|_| EpisodeBuffer::new(episode_id.clone(), config.record_actions));
    let mut session = Session::new(
        settings,
        clock,
        Sensors {
            camera,
            object_poses,
        },
        recording,
    );
    tracing::info!(session_id = %session.session_id(), %episode_id, gateway = %config.gateway, "edge agent running");

    let outcome = session.run(&mut servo, shutdown).await;

    // Whatever ended the session, the robot stops first.
    let _ = servo.commands.send(ServoCommand::Stop);
    let ServoLoop { thread, .. } = servo;
    let servo_result = blocking(move || {
        thread
            .join()
            .map_err(|_| EdgeError::Internal("the servo thread panicked".into()))
    })
    .await??;
    let reason = match (&outcome, &servo_result) {
        (Ok(StopReason::Gateway(reason)), _) => format!("stopped by the gateway: {reason}"),
        (Ok(_), Ok(_)) => "stopped".to_owned(),
        (Err(error), _) => format!("stopped: {error}"),
        (Ok(_), Err(error)) => format!("stopped: {error}"),
    };
    let held = if servo_result.is_ok() {
        v1::SafetyState::Holding
    } else {
        v1::SafetyState::Fault
    };
    session.close(held, reason).await;
    let stop = outcome?;
    let servo_report = servo_result?;

    let pending = match (dataset, session.recording.take()) {
        (Some(dataset), Some(buffer)) if !buffer.is_empty() => Some(PendingEpisode {
            dataset,
            buffer,
            pointcloud,
            object_points: config.record_object_points.clone(),
        }),
        _ => None,
    };
    let report = RunReport {
        session_id: session.session_id().to_owned(),
        episode_id,
        stop,
        last_sent_seq: session.last_sent_seq(),
        session: session.stats.clone(),
        servo: servo_report,
        recorded: None,
        steps: std::mem::take(&mut session.steps).into(),
        capture_period: config.capture_period(),
    };
    Ok(FinishedRun { report, pending })
}

pub(crate) fn gateway_endpoint(config: &EdgeConfig) -> Result<Endpoint, EdgeError> {
    let transport = config.gateway_tls.load()?;
    let endpoint = transport
        .endpoint(&config.gateway)
        .map_err(|e| config::ConfigError {
            flag: "gateway",
            reason: e.to_string(),
        })?;
    Ok(endpoint
        .connect_timeout(config.connect_timeout())
        .tcp_nodelay(true)
        .http2_keep_alive_interval(KEEP_ALIVE_INTERVAL)
        .keep_alive_timeout(KEEP_ALIVE_TIMEOUT)
        .keep_alive_while_idle(true))
}

async fn connect_pointcloud(
    url: &str,
    timeout: Duration,
) -> Result<PointCloudServiceClient<Channel>, EdgeError> {
    let fail = |reason: String| EdgeError::PointCloud {
        url: url.to_owned(),
        reason,
    };
    let channel = Endpoint::from_shared(url.to_owned())
        .map_err(|e| fail(format!("not a URL: {e}")))?
        .connect_timeout(timeout)
        .tcp_nodelay(true)
        .connect()
        .await
        .map_err(|e| fail(format!("cannot connect: {e}")))?;
    Ok(PointCloudServiceClient::new(channel)
        .max_decoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES)
        .max_encoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES))
}

async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> T + Send + 'static,
) -> Result<T, EdgeError> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| EdgeError::Internal(format!("blocking task failed: {e}")))
}

fn random_id(prefix: &str) -> String {
    format!("{prefix}-{:016x}", rand::random::<u64>())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answered(seq: u64, round_trip_ms: f64) -> StepLatency {
        StepLatency {
            seq,
            round_trip_ms,
            stages_ms: Vec::new(),
        }
    }

    #[test]
    fn late_and_unanswered_observations_both_miss_their_deadline() {
        let report = RunReport {
            session_id: "s".into(),
            episode_id: "e".into(),
            stop: StopReason::Shutdown,
            last_sent_seq: 5,
            session: SessionStats {
                observations_sent: 5,
                chunks_received: 4,
                ..SessionStats::default()
            },
            servo: ServoReport::default(),
            recorded: None,
            // Exactly one period is on time; the 200.5 ms answer is not.
            steps: vec![
                answered(1, 20.0),
                answered(2, 200.0),
                answered(3, 200.5),
                answered(5, 35.0),
            ],
            capture_period: Duration::from_millis(200),
        };
        assert_eq!(report.deadline_misses(), 2);
    }
}
