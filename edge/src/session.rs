//! The agent's side of `Gateway.Session`: capture at the control rate,
//! stream observations, take chunks in, and keep the session alive across
//! broken connections.
//!
//! - **Capture** ticks at `--rate-hz` against absolute deadlines
//!   (`MissedTickBehavior::Skip`: a late tick is dropped, the rate does not
//!   drift). The joint state is the servo loop's latest reading and its
//!   capture time is when that reading was taken; RGB-D and object poses
//!   come from the drivers when the cell has them.
//! - **Sequence numbers** increase by one per observation handed to the
//!   stream, across reconnects; captures made while disconnected are
//!   recorded but not numbered, so the gateway sees no gaps it did not
//!   cause.
//! - **Reconnects** wait an exponentially growing, jittered delay
//!   ([`Backoff`]) and resume with `SessionHello { session_id,
//!   last_sent_seq }`. UNAUTHENTICATED and PERMISSION_DENIED end the run:
//!   retrying a refused key helps no one.
//! - **Metadata**: [`attach_call_metadata`] is the one place that decorates
//!   the call (the API key).
//! - **Tracing**: each control step is a span, `edge.step`, from its
//!   observation until its chunk or error arrives. One stream carries many
//!   steps, so the call's metadata cannot parent each of them: the step's
//!   W3C context rides in its observation (`Observation.trace_context`),
//!   and the gateway's step span continues the same trace.

use std::future::Future;
use std::pin::Pin;
use std::time::Duration;

use cordvip_proto::convert::decode_pose;
use cordvip_proto::v1;
use cordvip_proto::v1::edge_to_gateway::Message as Outbound;
use cordvip_proto::v1::gateway_client::GatewayClient;
use cordvip_proto::v1::gateway_to_edge::Message as Inbound;
use rand::{Rng, SeedableRng};
use tokio::sync::mpsc;
use tokio::time::{Instant, MissedTickBehavior};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::Endpoint;

use crate::clock::AgentClock;
use crate::control_loop::{SafetyEvent, ServoCommand, ServoLoop, ServoSnapshot};
use crate::drivers::{Camera, DriverError, ObjectPoseSource};
use crate::recording::{EpisodeBuffer, RecordedFrame};
use crate::schedule::PlannedChunk;

/// Messages waiting to go out. Small on purpose: an observation that
/// cannot be sent within a couple of control periods is stale, and is
/// dropped rather than queued.
pub const OUTBOUND_QUEUE: usize = 4;
/// After a stop, how long the agent waits for the gateway to end the
/// stream once its final status is sent.
pub const CLOSE_GRACE: Duration = Duration::from_millis(500);
/// Jitter: each delay is drawn uniformly from [½, 1] × the exponential
/// value ("equal jitter"), so agents that lost the same gateway do not
/// reconnect in lockstep.
const JITTER_LOW_FRACTION: f64 = 0.5;

/// Exponential reconnect delays with a cap and jitter.
#[derive(Debug, Clone)]
pub struct Backoff {
    min: Duration,
    max: Duration,
    failures: u32,
}

impl Backoff {
    pub fn new(min: Duration, max: Duration) -> Self {
        Self {
            min,
            max,
            failures: 0,
        }
    }

    /// The delay before the next attempt; grows with each call.
    pub fn next_delay(&mut self, rng: &mut impl Rng) -> Duration {
        let exponential = self
            .min
            .saturating_mul(2u32.saturating_pow(self.failures))
            .min(self.max);
        self.failures = self.failures.saturating_add(1);
        exponential.mul_f64(rng.random_range(JITTER_LOW_FRACTION..=1.0))
    }

    /// A session was accepted: start again from `min`.
    pub fn reset(&mut self) {
        self.failures = 0;
    }
}

/// Adds the call's metadata: `authorization: Bearer <key>` when an API key
/// is configured. The one place metadata is attached. (Trace context goes
/// per step in the observations, not here: see the module docs.)
pub fn attach_call_metadata<T>(
    request: &mut tonic::Request<T>,
    api_key: Option<&str>,
) -> Result<(), SessionError> {
    if let Some(key) = api_key {
        let value = format!("Bearer {key}").parse().map_err(|_| {
            SessionError::Config("--api-key holds characters not allowed in a header".into())
        })?;
        request.metadata_mut().insert("authorization", value);
    }
    Ok(())
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("{0}")]
    Config(String),
    #[error("the gateway refused the session: {0}")]
    Refused(tonic::Status),
    /// The cell's objects could not be registered before an episode.
    #[error("{url}: {reason}")]
    Objects { url: String, reason: String },
}

/// Why an attempt to open the session failed.
#[derive(Debug)]
enum ConnectError {
    Transport(String),
    Status(tonic::Status),
    Protocol(String),
    Timeout(Duration),
    /// The gateway answered the hello with a stop.
    Stopped(String),
    Fatal(SessionError),
}

impl std::fmt::Display for ConnectError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Transport(e) => write!(f, "cannot connect: {e}"),
            Self::Status(s) => write!(f, "{}: {}", s.code(), s.message()),
            Self::Protocol(e) => write!(f, "protocol: {e}"),
            Self::Timeout(t) => write!(f, "not accepted within {} ms", t.as_millis()),
            Self::Stopped(reason) => write!(f, "stopped by the gateway: {reason}"),
            Self::Fatal(e) => write!(f, "{e}"),
        }
    }
}

struct Connected {
    outbound: mpsc::Sender<v1::EdgeToGateway>,
    inbound: tonic::Streaming<v1::GatewayToEdge>,
}

type ConnectFuture =
    Pin<Box<dyn Future<Output = Result<(Connected, v1::SessionAccepted), ConnectError>> + Send>>;

enum Link {
    Down { retry_at: Instant },
    Connecting(ConnectFuture),
    Up(Connected),
}

enum LinkEvent {
    Retry,
    Accepted(v1::SessionAccepted),
    ConnectFailed(ConnectError),
    Message(v1::GatewayToEdge),
    Broken(String),
}

impl Link {
    /// Waits for the next thing that happens to the link. Cancel-safe: a
    /// pending connection attempt stays in `self`.
    async fn next_event(&mut self) -> LinkEvent {
        match self {
            Link::Down { retry_at } => {
                tokio::time::sleep_until(*retry_at).await;
                LinkEvent::Retry
            }
            Link::Connecting(attempt) => match attempt.as_mut().await {
                Ok((connected, accepted)) => {
                    *self = Link::Up(connected);
                    LinkEvent::Accepted(accepted)
                }
                Err(error) => {
                    *self = Link::Down {
                        retry_at: Instant::now(),
                    };
                    LinkEvent::ConnectFailed(error)
                }
            },
            Link::Up(connected) => match connected.inbound.message().await {
                Ok(Some(message)) => LinkEvent::Message(message),
                Ok(None) => LinkEvent::Broken("the gateway ended the stream".into()),
                Err(status) => {
                    LinkEvent::Broken(format!("{}: {}", status.code(), status.message()))
                }
            },
        }
    }
}

/// Opens the session: connect, send the hello, wait for SessionAccepted.
async fn open_session(
    endpoint: Endpoint,
    hello: v1::SessionHello,
    api_key: Option<String>,
    timeout: Duration,
) -> Result<(Connected, v1::SessionAccepted), ConnectError> {
    let attempt = async {
        let channel = endpoint
            .connect()
            .await
            .map_err(|e| ConnectError::Transport(cordvip_rpc::error_chain(&e)))?;
        let mut client = GatewayClient::new(channel)
            .max_decoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES)
            .max_encoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES);
        let (outbound, queue) = mpsc::channel(OUTBOUND_QUEUE);
        outbound
            .try_send(v1::EdgeToGateway {
                message: Some(Outbound::Hello(hello)),
            })
            .map_err(|_| ConnectError::Protocol("cannot queue the hello".into()))?;
        let mut request = tonic::Request::new(ReceiverStream::new(queue));
        attach_call_metadata(&mut request, api_key.as_deref()).map_err(ConnectError::Fatal)?;
        let mut inbound = match client.session(request).await {
            Ok(response) => response.into_inner(),
            Err(status)
                if matches!(
                    status.code(),
                    tonic::Code::Unauthenticated | tonic::Code::PermissionDenied
                ) =>
            {
                return Err(ConnectError::Fatal(SessionError::Refused(status)));
            }
            Err(status) => return Err(ConnectError::Status(status)),
        };
        match inbound.message().await.map_err(ConnectError::Status)? {
            Some(v1::GatewayToEdge {
                message: Some(Inbound::Accepted(accepted)),
                ..
            }) => Ok((Connected { outbound, inbound }, accepted)),
            Some(v1::GatewayToEdge {
                message: Some(Inbound::Stop(stop)),
                ..
            }) => Err(ConnectError::Stopped(stop.reason)),
            Some(other) => Err(ConnectError::Protocol(format!(
                "expected SessionAccepted first, got {}",
                inbound_kind(&other)
            ))),
            None => Err(ConnectError::Protocol(
                "the gateway ended the stream before accepting the session".into(),
            )),
        }
    };
    tokio::time::timeout(timeout, attempt)
        .await
        .unwrap_or(Err(ConnectError::Timeout(timeout)))
}

fn inbound_kind(message: &v1::GatewayToEdge) -> &'static str {
    match &message.message {
        Some(Inbound::Accepted(_)) => "SessionAccepted",
        Some(Inbound::Chunk(_)) => "ActionChunk",
        Some(Inbound::Stop(_)) => "StopCommand",
        Some(Inbound::Error(_)) => "StepError",
        None => "an empty message",
    }
}

/// Why the session ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopReason {
    /// The caller's shutdown future completed (Ctrl-C, SIGTERM).
    Shutdown,
    /// The gateway sent a StopCommand.
    Gateway(String),
    /// The servo loop ended on its own (a driver failed).
    ServoEnded,
}

/// Counters of one session.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SessionStats {
    pub observations_sent: u64,
    /// Captured while the stream was full; not numbered, not sent.
    pub observations_dropped: u64,
    pub chunks_received: u64,
    /// Chunks that failed to decode (a bad shape, a missing time, …).
    pub chunks_rejected: u64,
    /// Observations the gateway could not answer, shed ones excepted.
    pub step_errors: u64,
    /// Observations the gateway shed (RESOURCE_EXHAUSTED: at capacity,
    /// rate-limited, or pushed out of its session queue by newer ones):
    /// load, not a failure of a step.
    pub steps_shed: u64,
    pub sessions_accepted: u64,
    pub connect_failures: u64,
    /// Captures whose camera frame or object poses could not be read.
    pub capture_errors: u64,
}

/// At most this many answered steps are kept per run (about 13 minutes at
/// 5 Hz); an agent left running keeps its newest steps, not all of them.
pub const STEP_LOG_CAPACITY: usize = 4096;
/// Observations whose send time is remembered until their chunk comes; an
/// observation never answered drops out after this many newer ones.
const IN_FLIGHT_CAPACITY: usize = 64;

/// One answered observation: how long the stack took for it, as the agent
/// saw it and as the gateway reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepLatency {
    pub seq: u64,
    /// From the observation leaving the agent to its chunk arriving.
    pub round_trip_ms: f64,
    /// The gateway's per-stage figures (`pointcloud`, `encoder`,
    /// `policy`, …, `total`), in its order.
    pub stages_ms: Vec<(String, f64)>,
}

/// An observation sent and not answered yet: when it left, and its step's
/// span, which ends when the answer comes (or the step drops out).
#[derive(Debug)]
struct InFlightStep {
    seq: u64,
    sent_at: Instant,
    span: tracing::Span,
}

/// The sensors read at capture, moved onto the blocking pool and back.
#[derive(Default)]
pub struct Sensors {
    pub camera: Option<Box<dyn Camera>>,
    pub object_poses: Option<Box<dyn ObjectPoseSource>>,
}

struct Capture {
    rgbd: Vec<v1::RgbdFrame>,
    object_poses: Vec<v1::ObjectPose>,
    errors: Vec<DriverError>,
}

impl Sensors {
    fn capture(&mut self) -> Capture {
        let mut capture = Capture {
            rgbd: Vec::new(),
            object_poses: Vec::new(),
            errors: Vec::new(),
        };
        if let Some(camera) = &mut self.camera {
            match camera.capture() {
                Ok(frame) => capture.rgbd.push(frame),
                Err(error) => capture.errors.push(error),
            }
        }
        if let Some(source) = &mut self.object_poses {
            match source.object_poses() {
                Ok(poses) => capture.object_poses = poses,
                Err(error) => capture.errors.push(error),
            }
        }
        capture
    }
}

/// Identity and settings of the session.
pub struct SessionSettings {
    pub endpoint: Endpoint,
    pub api_key: Option<String>,
    pub session_id: String,
    pub robot_id: String,
    pub episode_id: String,
    pub capture_period: Duration,
    pub connect_timeout: Duration,
    pub backoff: Backoff,
    /// Control periods added to every action step's due time.
    pub action_delay_steps: u32,
}

/// One run's session with the gateway.
pub struct Session {
    settings: SessionSettings,
    clock: AgentClock,
    sensors: Option<Sensors>,
    pub recording: Option<EpisodeBuffer>,
    link: Link,
    last_sent_seq: u64,
    /// The latest safety state, re-sent on every (re)connect.
    safety: SafetyEvent,
    pub stats: SessionStats,
    /// Observations not yet answered, oldest first.
    in_flight: std::collections::VecDeque<InFlightStep>,
    /// Answered steps, oldest first, at most [`STEP_LOG_CAPACITY`].
    pub steps: std::collections::VecDeque<StepLatency>,
}

impl Session {
    pub fn new(
        settings: SessionSettings,
        clock: AgentClock,
        sensors: Sensors,
        recording: Option<EpisodeBuffer>,
    ) -> Self {
        Self {
            settings,
            clock,
            sensors: Some(sensors),
            recording,
            link: Link::Down {
                retry_at: Instant::now(),
            },
            last_sent_seq: 0,
            safety: SafetyEvent {
                at_secs: clock.now_secs(),
                safety: v1::SafetyState::Normal,
                message: String::new(),
            },
            stats: SessionStats::default(),
            in_flight: std::collections::VecDeque::with_capacity(IN_FLIGHT_CAPACITY),
            steps: std::collections::VecDeque::new(),
        }
    }

    /// Logs the latency of the step `chunk` answers, if its observation's
    /// send time is still known.
    fn log_step(&mut self, answers_seq: u64, timings: &[v1::StageTiming]) {
        let Some(index) = self.in_flight.iter().position(|s| s.seq == answers_seq) else {
            return;
        };
        let sent_at = self.in_flight[index].sent_at;
        // Older observations left unanswered are not coming any more: the
        // gateway answers a session's steps in order.
        self.in_flight.drain(..=index);
        if self.steps.len() == STEP_LOG_CAPACITY {
            self.steps.pop_front();
        }
        self.steps.push_back(StepLatency {
            seq: answers_seq,
            round_trip_ms: sent_at.elapsed().as_secs_f64() * 1e3,
            stages_ms: timings
                .iter()
                .map(|t| {
                    let ms = t
                        .duration
                        .and_then(|d| Duration::try_from(d).ok())
                        .map_or(0.0, |d| d.as_secs_f64() * 1e3);
                    (t.stage.clone(), ms)
                })
                .collect(),
        });
    }

    pub fn session_id(&self) -> &str {
        &self.settings.session_id
    }

    pub fn last_sent_seq(&self) -> u64 {
        self.last_sent_seq
    }

    /// Runs until `shutdown`, a StopCommand, or the end of the servo loop.
    pub async fn run(
        &mut self,
        servo: &mut ServoLoop,
        shutdown: impl Future<Output = ()>,
    ) -> Result<StopReason, SessionError> {
        let mut captures = tokio::time::interval(self.settings.capture_period);
        captures.set_missed_tick_behavior(MissedTickBehavior::Skip);
        // Seeded once from the OS; `ThreadRng` would make this future !Send.
        let mut rng = rand::rngs::StdRng::from_os_rng();
        tokio::pin!(shutdown);
        loop {
            tokio::select! {
                biased;
                () = &mut shutdown => return Ok(StopReason::Shutdown),
                event = servo.events.recv() => match event {
                    Some(event) => {
                        self.send_status(&event);
                        self.safety = event;
                    }
                    None => return Ok(StopReason::ServoEnded),
                },
                event = self.link.next_event() => match event {
                    LinkEvent::Retry => self.start_connecting(),
                    LinkEvent::Accepted(accepted) => {
                        self.settings.backoff.reset();
                        self.stats.sessions_accepted += 1;
                        if !accepted.session_id.is_empty() {
                            self.settings.session_id = accepted.session_id;
                        }
                        tracing::info!(
                            session_id = %self.settings.session_id,
                            model_id = %accepted.model_id,
                            n_obs_steps = accepted.n_obs_steps,
                            last_sent_seq = self.last_sent_seq,
                            "session accepted"
                        );
                        let current = self.safety.clone();
                        self.send_status(&current);
                    }
                    LinkEvent::ConnectFailed(ConnectError::Fatal(error)) => return Err(error),
                    LinkEvent::ConnectFailed(ConnectError::Stopped(reason)) => {
                        return Ok(StopReason::Gateway(reason));
                    }
                    LinkEvent::ConnectFailed(error) => {
                        self.stats.connect_failures += 1;
                        let delay = self.settings.backoff.next_delay(&mut rng);
                        tracing::warn!(%error, retry_in_ms = delay.as_millis() as u64, "gateway session not opened");
                        self.link = Link::Down { retry_at: Instant::now() + delay };
                    }
                    LinkEvent::Broken(reason) => {
                        let delay = self.settings.backoff.next_delay(&mut rng);
                        tracing::warn!(%reason, retry_in_ms = delay.as_millis() as u64, "gateway session lost");
                        self.link = Link::Down { retry_at: Instant::now() + delay };
                    }
                    LinkEvent::Message(message) => {
                        if let Some(reason) = self.handle(message, servo) {
                            return Ok(StopReason::Gateway(reason));
                        }
                    }
                },
                _ = captures.tick() => self.capture(servo, &mut rng).await,
            }
        }
    }

    fn start_connecting(&mut self) {
        let hello = v1::SessionHello {
            session_id: self.settings.session_id.clone(),
            robot_id: self.settings.robot_id.clone(),
            episode_id: self.settings.episode_id.clone(),
            last_sent_seq: self.last_sent_seq,
        };
        self.link = Link::Connecting(Box::pin(open_session(
            self.settings.endpoint.clone(),
            hello,
            self.settings.api_key.clone(),
            self.settings.connect_timeout,
        )));
    }

    /// Handles one message; `Some(reason)` on a StopCommand.
    fn handle(&mut self, message: v1::GatewayToEdge, servo: &ServoLoop) -> Option<String> {
        match message.message {
            Some(Inbound::Chunk(chunk)) => {
                self.stats.chunks_received += 1;
                self.log_step(chunk.answers_seq, &message.timings);
                let planned = if !chunk.session_id.is_empty()
                    && chunk.session_id != self.settings.session_id
                {
                    Err(cordvip_proto::convert::FieldError::new(
                        "ActionChunk.session_id",
                        format!(
                            "is {:?}, this session is {:?}",
                            chunk.session_id, self.settings.session_id
                        ),
                    ))
                } else {
                    PlannedChunk::from_wire(&chunk, &self.clock, self.settings.action_delay_steps)
                };
                match planned {
                    Ok(planned) => {
                        // The servo thread only ends after a stop or a
                        // driver failure; the events channel reports both.
                        let _ = servo.commands.send(ServoCommand::Chunk(planned));
                    }
                    Err(error) => {
                        self.stats.chunks_rejected += 1;
                        tracing::warn!(%error, answers_seq = chunk.answers_seq, "action chunk rejected");
                    }
                }
                None
            }
            Some(Inbound::Stop(stop)) => Some(stop.reason),
            Some(Inbound::Error(error)) => {
                if error.code == tonic::Code::ResourceExhausted as i32 {
                    self.stats.steps_shed += 1;
                } else {
                    self.stats.step_errors += 1;
                }
                self.fail_step(error.seq, &error.message);
                tracing::warn!(seq = error.seq, code = error.code, message = %error.message, "the gateway could not answer an observation");
                None
            }
            Some(Inbound::Accepted(_)) | None => None,
        }
    }

    /// Ends the span of step `seq` with the gateway's error: no chunk
    /// will answer it. Only this step: an observation pushed out of the
    /// gateway's full session queue is answered while an older one may
    /// still be running.
    fn fail_step(&mut self, seq: u64, message: &str) {
        let Some(index) = self.in_flight.iter().position(|s| s.seq == seq) else {
            return;
        };
        if let Some(step) = self.in_flight.remove(index) {
            step.span.record("otel.status_description", message);
        }
    }

    /// The next step's observation and its span, `edge.step`, whose W3C
    /// context the observation carries (a new trace per step).
    fn observation(
        &self,
        snapshot: &ServoSnapshot,
        capture: Capture,
    ) -> (v1::Observation, tracing::Span) {
        let seq = self.last_sent_seq + 1;
        let span = tracing::info_span!(
            parent: None,
            "edge.step",
            session_id = self.settings.session_id.as_str(),
            seq,
            otel.status_description = tracing::field::Empty,
        );
        let observation = v1::Observation {
            session_id: self.settings.session_id.clone(),
            episode_id: self.settings.episode_id.clone(),
            seq,
            capture_time: Some(self.clock.timestamp_at(snapshot.read_secs)),
            joint_state: Some(v1::JointState {
                position_rad: snapshot.position_rad.to_vec(),
                velocity_rad_per_sec: snapshot.velocity_rad_per_sec.to_vec(),
            }),
            rgbd: capture.rgbd,
            object_poses: capture.object_poses,
            trace_context: cordvip_telemetry::trace_context_fields(&span),
        };
        (observation, span)
    }

    async fn capture(&mut self, servo: &ServoLoop, rng: &mut impl Rng) {
        // Nobody receives a frame while the link is down unless it is
        // recorded; skipping it saves a render, and a pose source that
        // hands out initial poses once (tracked sim poses) keeps them for
        // the first observation the gateway really sees.
        if self.recording.is_none() && !matches!(self.link, Link::Up(_)) {
            return;
        }
        let snapshot = servo.snapshot.borrow().clone();
        let Some(mut sensors) = self.sensors.take() else {
            return;
        };
        let captured = tokio::task::spawn_blocking(move || {
            let capture = sensors.capture();
            (sensors, capture)
        })
        .await;
        let capture = match captured {
            Ok((sensors, capture)) => {
                self.sensors = Some(sensors);
                capture
            }
            Err(error) => {
                // The sensors are gone with the panicked task; observations
                // carry joints only from now on.
                tracing::error!(%error, "sensor capture panicked; continuing without camera and poses");
                self.sensors = Some(Sensors::default());
                Capture {
                    rgbd: Vec::new(),
                    object_poses: Vec::new(),
                    errors: Vec::new(),
                }
            }
        };
        for error in &capture.errors {
            self.stats.capture_errors += 1;
            tracing::warn!(%error, "capture incomplete");
        }
        if let Some(recording) = &mut self.recording {
            let mut poses = Vec::with_capacity(capture.object_poses.len());
            for pose in &capture.object_poses {
                match decode_pose("ObjectPose.object_in_base", pose.object_in_base.as_ref()) {
                    Ok(object_in_base) => poses.push((pose.object_id.clone(), object_in_base)),
                    Err(error) => {
                        self.stats.capture_errors += 1;
                        tracing::warn!(%error, object_id = %pose.object_id, "object pose not recorded");
                    }
                }
            }
            recording.push(RecordedFrame {
                joint_state_rad: snapshot.position_rad,
                commanded_rad: snapshot.commanded_rad,
                object_poses: poses,
            });
        }
        let Link::Up(connected) = &self.link else {
            return;
        };
        let (observation, span) = self.observation(&snapshot, capture);
        match connected.outbound.try_send(v1::EdgeToGateway {
            message: Some(Outbound::Observation(observation)),
        }) {
            Ok(()) => {
                self.last_sent_seq += 1;
                self.stats.observations_sent += 1;
                if self.in_flight.len() == IN_FLIGHT_CAPACITY {
                    self.in_flight.pop_front();
                }
                self.in_flight.push_back(InFlightStep {
                    seq: self.last_sent_seq,
                    sent_at: Instant::now(),
                    span,
                });
            }
            Err(mpsc::error::TrySendError::Full(_)) => self.stats.observations_dropped += 1,
            Err(mpsc::error::TrySendError::Closed(_)) => {
                let delay = self.settings.backoff.next_delay(rng);
                tracing::warn!(
                    retry_in_ms = delay.as_millis() as u64,
                    "gateway session lost while sending"
                );
                self.link = Link::Down {
                    retry_at: Instant::now() + delay,
                };
            }
        }
    }

    fn send_status(&self, event: &SafetyEvent) {
        if let Link::Up(connected) = &self.link {
            let status = v1::EdgeStatus {
                time: Some(self.clock.timestamp_at(event.at_secs)),
                safety: event.safety as i32,
                message: event.message.clone(),
            };
            if connected
                .outbound
                .try_send(v1::EdgeToGateway {
                    message: Some(Outbound::Status(status)),
                })
                .is_err()
            {
                tracing::warn!(
                    safety = event.safety.as_str_name(),
                    "status not sent: the stream is full or closed"
                );
            }
        }
    }

    /// Tells the gateway the agent stopped (`safety` is what the robot is
    /// doing now), ends the request stream and waits up to [`CLOSE_GRACE`]
    /// for the gateway to end its side.
    pub async fn close(&mut self, safety: v1::SafetyState, message: String) {
        self.send_status(&SafetyEvent {
            at_secs: self.clock.now_secs(),
            safety,
            message,
        });
        let link = std::mem::replace(
            &mut self.link,
            Link::Down {
                retry_at: Instant::now(),
            },
        );
        if let Link::Up(Connected {
            outbound,
            mut inbound,
        }) = link
        {
            drop(outbound);
            let _ = tokio::time::timeout(CLOSE_GRACE, async {
                while let Ok(Some(_)) = inbound.message().await {}
            })
            .await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_up_to_the_cap_with_jitter_and_resets() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let (min, max) = (Duration::from_millis(100), Duration::from_millis(1000));
        let mut backoff = Backoff::new(min, max);
        let expected_ms = [100, 200, 400, 800, 1000, 1000];
        for ms in expected_ms {
            let delay = backoff.next_delay(&mut rng).as_secs_f64() * 1e3;
            let full = ms as f64;
            assert!(
                delay >= full * JITTER_LOW_FRACTION - 1e-6 && delay <= full + 1e-6,
                "{delay} ms not in [{}, {full}]",
                full * JITTER_LOW_FRACTION
            );
        }
        backoff.reset();
        assert!(backoff.next_delay(&mut rng) <= min);
    }

    #[test]
    fn backoff_never_overflows() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut backoff = Backoff::new(Duration::from_secs(1), Duration::from_secs(30));
        for _ in 0..200 {
            assert!(backoff.next_delay(&mut rng) <= Duration::from_secs(30));
        }
    }

    #[test]
    fn an_observation_carries_the_trace_context_of_its_step_span() {
        use cordvip_telemetry::test_support::{capture_spans, span_named};

        let settings = SessionSettings {
            endpoint: Endpoint::from_static("http://127.0.0.1:1"),
            api_key: None,
            session_id: "edge-1".into(),
            robot_id: "ur5-leap".into(),
            episode_id: "episode-1".into(),
            capture_period: Duration::from_millis(200),
            connect_timeout: Duration::from_secs(1),
            backoff: Backoff::new(Duration::from_millis(100), Duration::from_secs(1)),
            action_delay_steps: 0,
        };
        let session = Session::new(settings, AgentClock::start(), Sensors::default(), None);
        let snapshot = ServoSnapshot {
            read_secs: 0.0,
            position_rad: [0.0; cordvip_proto::JOINT_COUNT],
            velocity_rad_per_sec: [0.0; cordvip_proto::JOINT_COUNT],
            commanded_rad: [0.0; cordvip_proto::JOINT_COUNT],
            safety: v1::SafetyState::Normal,
        };
        let capture = Capture {
            rgbd: Vec::new(),
            object_poses: Vec::new(),
            errors: Vec::new(),
        };
        let (observation, spans) = capture_spans(|| session.observation(&snapshot, capture).0);
        let step = span_named(&spans, "edge.step");
        assert_eq!(
            observation.trace_context.get("traceparent"),
            Some(&format!(
                "00-{}-{}-01",
                step.span_context.trace_id(),
                step.span_context.span_id()
            ))
        );
        assert_eq!(observation.seq, 1);
        let attribute = |key: &str| {
            step.attributes
                .iter()
                .find(|kv| kv.key.as_str() == key)
                .map(|kv| kv.value.to_string())
        };
        assert_eq!(attribute("session_id").as_deref(), Some("edge-1"));
        assert_eq!(attribute("seq").as_deref(), Some("1"));
    }

    #[test]
    fn the_api_key_goes_in_the_authorization_header() {
        let mut request = tonic::Request::new(());
        attach_call_metadata(&mut request, Some("k-123")).unwrap();
        assert_eq!(
            request.metadata().get("authorization").unwrap(),
            "Bearer k-123"
        );
        let mut request = tonic::Request::new(());
        attach_call_metadata(&mut request, None).unwrap();
        assert!(request.metadata().get("authorization").is_none());
        let mut request = tonic::Request::new(());
        let err = attach_call_metadata(&mut request, Some("bad\nkey")).unwrap_err();
        assert!(err.to_string().contains("--api-key"), "{err}");
    }
}
