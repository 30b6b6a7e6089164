//! The tonic implementation of `cordvip.v1.Gateway`.

use std::pin::Pin;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use cordvip_proto::v1;
use cordvip_proto::v1::gateway_server;
use cordvip_telemetry::{GaugeGuard, Metrics};
use futures::Stream;
use tokio::sync::{Semaphore, mpsc};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};
use tracing::Instrument;

use crate::auth::{ApiKeys, Client, RateLimiter};
use crate::backends::{Backends, POSE_TRACKER};
use crate::config::GatewayConfig;
use crate::error::GatewayError;
use crate::replicas::{Replica, ReplicaSet, request};
use crate::session::{Session, Sessions, padded_window};
use crate::session_queue::SessionQueue;
use crate::step::{ModelNeeds, Pipeline, Timings, TrackStart, noise_seed};

/// The metrics' name for a whole step (its latency is the reply's
/// `total` timing).
const STEP: &str = "step";

pub struct Gateway {
    config: GatewayConfig,
    backends: Backends,
    model: RwLock<Option<Arc<ModelNeeds>>>,
    /// Why the model is not ready yet (the last warm-up refusal), for the
    /// UNAVAILABLE answers a caller gets meanwhile.
    not_ready_because: RwLock<String>,
    sessions: Sessions,
    keys: ApiKeys,
    limiter: RateLimiter,
    in_flight: Semaphore,
    metrics: Metrics,
}

impl Gateway {
    pub fn new(
        config: GatewayConfig,
        keys: ApiKeys,
        backend_transport: cordvip_rpc::ClientTransport,
        metrics: Metrics,
    ) -> Self {
        Self {
            keys,
            metrics,
            backends: Backends::new(&config, backend_transport),
            model: RwLock::new(None),
            not_ready_because: RwLock::new("the encoder and policy have not answered yet".into()),
            sessions: Sessions::new(config.max_sessions),
            limiter: RateLimiter::new(config.rate_limit_per_sec, config.rate_limit_burst),
            in_flight: Semaphore::new(config.max_in_flight.max(1)),
            config,
        }
    }

    pub fn authenticated(&self) -> bool {
        !self.keys.is_empty()
    }

    /// Waits until every encoder and policy replica that answers ModelInfo
    /// names the same model, resolving the backends again between tries.
    pub async fn warm_up(&self, retry_every: Duration) {
        loop {
            match self.fetch_model().await {
                Ok(needs) => {
                    tracing::info!(model = %needs.info.model_id, method = %needs.info.method, n_obs_steps = needs.info.n_obs_steps, "model ready");
                    if let Ok(mut model) = self.model.write() {
                        *model = Some(Arc::new(needs));
                    }
                    return;
                }
                Err(error) => {
                    // Logged once per new reason; callers get the latest.
                    let message = error.to_string();
                    if let Ok(mut because) = self.not_ready_because.write()
                        && *because != message
                    {
                        tracing::info!(%message, "waiting for the model services");
                        *because = message;
                    }
                }
            }
            tokio::time::sleep(retry_every.min(Duration::from_millis(500))).await;
            self.backends.refresh(None).await;
        }
    }

    /// The model every encoder and policy replica that answers serves;
    /// those replicas are admitted, the others wait for a later refresh.
    async fn fetch_model(&self) -> Result<ModelNeeds, GatewayError> {
        let (encoder, encoders) = self.agreed_model(&self.backends.encoder).await?;
        let (policy, policies) = self.agreed_model(&self.backends.policy).await?;
        if encoder.model_id != policy.model_id {
            return Err(GatewayError::Precondition(format!(
                "the encoder serves model {} but the policy serves {}",
                encoder.model_id, policy.model_id
            )));
        }
        // The DDIM step count is the policy's to choose (`--ddim-steps`);
        // replicas of one model may differ in it, and the first one's is told.
        let info = v1::ModelInfo {
            ddim_steps: policy.ddim_steps,
            ..encoder
        };
        let needs = ModelNeeds::new(info)?;
        for replica in encoders.iter().chain(&policies) {
            replica.admit();
        }
        Ok(needs)
    }

    /// The model of `set` and the replicas that serve it: ModelInfo from
    /// each replica, all of which that answer must name the same model,
    /// since a session's steps go to any of them. A replica that does not
    /// answer is passed over here, and checked when it does
    /// ([`Backends::refresh`]).
    async fn agreed_model(
        &self,
        set: &ReplicaSet,
    ) -> Result<(v1::ModelInfo, Vec<Arc<Replica>>), GatewayError> {
        let mut agreed: Option<(std::net::SocketAddr, v1::ModelInfo)> = None;
        let mut serving = Vec::new();
        let mut unanswered = None;
        for replica in set.all() {
            let info = match self.backends.model_info(set, &replica).await {
                Ok(info) => info,
                Err(error) => {
                    unanswered = Some(error);
                    continue;
                }
            };
            match &agreed {
                None => agreed = Some((replica.addr, info)),
                Some((first, model)) if model.model_id != info.model_id => {
                    return Err(GatewayError::Precondition(format!(
                        "the {} replicas serve different models: {first} serves {} but {} serves {}",
                        set.stage, model.model_id, replica.addr, info.model_id
                    )));
                }
                Some(_) => {}
            }
            serving.push(replica);
        }
        match (agreed, unanswered) {
            (Some((_, info)), _) => Ok((info, serving)),
            (None, Some(error)) => Err(error),
            (None, None) => Err(GatewayError::NoReplica(set.stage)),
        }
    }

    /// Resolves the backends again, admitting new replicas of the model
    /// served (none before warm-up).
    pub async fn refresh_backends(&self) {
        let served = self.model().ok();
        self.backends
            .refresh(served.as_ref().map(|m| m.info.model_id.as_str()))
            .await;
    }

    fn model(&self) -> Result<Arc<ModelNeeds>, GatewayError> {
        self.model
            .read()
            .ok()
            .and_then(|m| m.clone())
            .ok_or_else(|| {
                let because = self
                    .not_ready_because
                    .read()
                    .map(|b| b.clone())
                    .unwrap_or_default();
                GatewayError::NotReady(because)
            })
    }

    /// Admission of one step: the client's rate, then the gateway's
    /// capacity; a refused step is counted as shed.
    fn admit(&self, client: &Client) -> Result<tokio::sync::SemaphorePermit<'_>, GatewayError> {
        if let Err(error) = self.limiter.charge(client) {
            self.metrics.record_shed("rate_limit");
            return Err(error);
        }
        self.in_flight.try_acquire().map_err(|_| {
            self.metrics.record_shed("capacity");
            GatewayError::Overloaded(self.config.max_in_flight)
        })
    }

    fn pipeline<'a>(&'a self, model: &'a ModelNeeds) -> Pipeline<'a> {
        Pipeline {
            backends: &self.backends,
            model,
            object_budgets: &self.config.object_points,
        }
    }

    fn step_period(&self) -> Duration {
        Duration::from_millis(self.config.step_period_ms)
    }

    /// One observation appended to its session's window.
    async fn session_step(
        &self,
        field: &str,
        observation: &v1::Observation,
    ) -> Result<v1::ActReply, GatewayError> {
        let started = Instant::now();
        let model = self.model()?;
        let session = self.sessions.get_or_create(&observation.session_id);
        let mut session = session.lock().await;
        if session.episode_id != observation.episode_id || session.last_seq.is_none() {
            session.start_episode(&observation.episode_id);
        }
        if let Some(last) = session.last_seq {
            if observation.seq == last
                && let Some(reply) = &session.last_reply
            {
                return Ok(reply.clone());
            }
            if observation.seq <= last {
                return Err(GatewayError::Precondition(format!(
                    "{field}.seq {} is not after the session's last observation ({last})",
                    observation.seq
                )));
            }
        }
        let mut timings = Timings::new(&self.metrics);
        let pipeline = self.pipeline(&model);
        let mut frames = pipeline
            .encode(
                &observation.session_id,
                &[(field.to_owned(), observation)],
                &mut session.track_start,
                &mut timings,
            )
            .await?;
        let Some(frame) = frames.pop() else {
            return Err(GatewayError::BadReply {
                stage: crate::backends::ENCODER,
                reason: "no frame features".into(),
            });
        };
        let window = session.push(frame, model.n_obs());
        session.last_seq = Some(observation.seq);
        let seed = noise_seed(
            &observation.session_id,
            &observation.episode_id,
            observation.seq,
        );
        let chunk = pipeline
            .act(&window, observation, seed, self.step_period(), &mut timings)
            .await?;
        timings.record("total", started, None);
        let reply = v1::ActReply {
            chunk: Some(chunk),
            timings: timings.into_stages(),
        };
        session.last_reply = Some(reply.clone());
        Ok(reply)
    }

    /// Observations used as they are: one frame padded, or a whole window.
    /// No session state is read or written.
    async fn window_step(
        &self,
        observations: &[v1::Observation],
    ) -> Result<v1::ActReply, GatewayError> {
        let started = Instant::now();
        let model = self.model()?;
        let mut timings = Timings::new(&self.metrics);
        let pipeline = self.pipeline(&model);
        let fields: Vec<(String, &v1::Observation)> = observations
            .iter()
            .enumerate()
            .map(|(i, o)| (format!("ActRequest.observations[{i}]"), o))
            .collect();
        let Some(newest) = observations.last() else {
            return Err(cordvip_proto::convert::FieldError::new(
                "ActRequest.observations",
                "is empty",
            )
            .into());
        };
        // No session keeps a start for later here: the window's newest
        // given poses start the tracks before the call ends, so a later
        // window of depth only is tracked from them.
        let mut track_start = TrackStart::default();
        let frames = pipeline
            .encode(&newest.session_id, &fields, &mut track_start, &mut timings)
            .await?;
        pipeline
            .start_pending_tracks(&newest.session_id, &mut track_start, &mut timings)
            .await?;
        let window = padded_window(frames, model.n_obs());
        let seed = noise_seed(&newest.session_id, &newest.episode_id, newest.seq);
        let chunk = pipeline
            .act(&window, newest, seed, self.step_period(), &mut timings)
            .await?;
        timings.record("total", started, None);
        Ok(v1::ActReply {
            chunk: Some(chunk),
            timings: timings.into_stages(),
        })
    }

    /// One control step in its span, `gateway.step` ([`step_span`]).
    async fn act_checked(
        &self,
        client: &Client,
        observations: &[v1::Observation],
    ) -> Result<v1::ActReply, GatewayError> {
        let span = step_span(observations.last());
        let outcome = self
            .admitted_step(client, observations)
            .instrument(span.clone())
            .await;
        if let Err(error) = &outcome {
            span.record("otel.status_description", tracing::field::display(error));
        }
        outcome
    }

    /// Admission, then the stages within `--step-timeout-ms`; counted as
    /// in flight while it runs, and as a failed step if it fails after
    /// admission.
    async fn admitted_step(
        &self,
        client: &Client,
        observations: &[v1::Observation],
    ) -> Result<v1::ActReply, GatewayError> {
        let _permit = self.admit(client)?;
        let _in_flight = self.metrics.in_flight();
        let outcome = self.bounded_step(observations).await;
        if let Err(error) = &outcome {
            self.metrics.record_stage_error(STEP, error.code());
        }
        outcome
    }

    async fn bounded_step(
        &self,
        observations: &[v1::Observation],
    ) -> Result<v1::ActReply, GatewayError> {
        let model = self.model()?;
        tracing::Span::current().record("model_id", model.info.model_id.as_str());
        let n_obs = model.n_obs();
        let field = "ActRequest.observations";
        let step = async {
            match observations {
                [] => Err(cordvip_proto::convert::FieldError::new(field, "is empty").into()),
                [one] if !one.session_id.is_empty() => self.session_step(&format!("{field}[0]"), one).await,
                [_] => self.window_step(observations).await,
                many if many.len() == n_obs => self.window_step(observations).await,
                many => Err(cordvip_proto::convert::FieldError::new(
                    field,
                    format!(
                        "holds {} observations: send 1 (appended to its session's window) or the model's n_obs_steps ({n_obs})",
                        many.len()
                    ),
                )
                .into()),
            }
        };
        let timeout = Duration::from_millis(self.config.step_timeout_ms);
        tokio::time::timeout(timeout, step)
            .await
            .map_err(|_| GatewayError::StepTimeout(timeout))?
    }

    async fn end_tracks(&self, session_id: &str) {
        let Some(replica) = self.backends.pose_tracker.pinned(session_id) else {
            return;
        };
        let message = v1::EndTrackRequest {
            session_id: session_id.to_owned(),
            object_id: String::new(),
        };
        let timeout = self.backends.call_timeout;
        let ended = self
            .backends
            .pose_tracker
            .call_on(&replica, timeout, &mut |channel| {
                let message = message.clone();
                let mut client = self.backends.pose_tracker_client(channel);
                async move { client.end_track(request(message, timeout)).await }
            })
            .await;
        if let Err(error) = ended {
            tracing::debug!(stage = POSE_TRACKER, %error, "ending tracks");
        }
    }
}

/// The span of one step, `gateway.step`. Its parent is the caller's step
/// as the newest observation's `trace_context` names it (a Session stream
/// carries many steps, so only the observation can), else the current
/// span: the call's server span, itself parented on the call's metadata.
fn step_span(newest: Option<&v1::Observation>) -> tracing::Span {
    let span = tracing::info_span!(
        "gateway.step",
        session_id = newest.map_or("", |o| o.session_id.as_str()),
        seq = newest.map_or(0, |o| o.seq),
        model_id = tracing::field::Empty,
        otel.status_description = tracing::field::Empty,
    );
    if let Some(observation) = newest {
        cordvip_telemetry::set_parent_from_fields(&span, &observation.trace_context);
    }
    span
}

type SessionStream = Pin<Box<dyn Stream<Item = Result<v1::GatewayToEdge, Status>> + Send>>;

fn to_edge(message: v1::gateway_to_edge::Message) -> Result<v1::GatewayToEdge, Status> {
    Ok(v1::GatewayToEdge {
        message: Some(message),
        timings: Vec::new(),
    })
}

fn step_error(seq: u64, error: GatewayError) -> v1::gateway_to_edge::Message {
    // The same code and message a unary Act would get.
    let status = Status::from(error);
    v1::gateway_to_edge::Message::Error(v1::StepError {
        seq,
        code: status.code() as i32,
        message: status.message().to_owned(),
    })
}

/// The tonic service: a handle on the shared gateway, which session
/// streams' workers keep alive after the call returns.
pub struct GatewayRpc(pub Arc<Gateway>);

#[tonic::async_trait]
impl gateway_server::Gateway for GatewayRpc {
    async fn model_info(
        &self,
        request: Request<v1::ModelInfoRequest>,
    ) -> Result<Response<v1::ModelInfo>, Status> {
        self.0.keys.authenticate(&request)?;
        Ok(Response::new(self.0.model()?.info.clone()))
    }

    async fn act(
        &self,
        request: Request<v1::ActRequest>,
    ) -> Result<Response<v1::ActReply>, Status> {
        let client = self.0.keys.authenticate(&request)?;
        let observations = request.into_inner().observations;
        Ok(Response::new(
            self.0.act_checked(&client, &observations).await?,
        ))
    }

    type SessionStream = SessionStream;

    async fn session(
        &self,
        request: Request<Streaming<v1::EdgeToGateway>>,
    ) -> Result<Response<Self::SessionStream>, Status> {
        let client = self.0.keys.authenticate(&request)?;
        Ok(Response::new(serve_session(
            Arc::clone(&self.0),
            client,
            request,
        )))
    }

    async fn reset(
        &self,
        request: Request<v1::ResetRequest>,
    ) -> Result<Response<v1::ResetReply>, Status> {
        self.0.keys.authenticate(&request)?;
        let reset = request.into_inner();
        if reset.session_id.is_empty() {
            return Err(cordvip_proto::convert::FieldError::new(
                "ResetRequest.session_id",
                "is empty",
            )
            .into());
        }
        let session = self.0.sessions.get_or_create(&reset.session_id);
        let mut session: tokio::sync::MutexGuard<'_, Session> = session.lock().await;
        session.start_episode(&reset.episode_id);
        drop(session);
        self.0.end_tracks(&reset.session_id).await;
        Ok(Response::new(v1::ResetReply {}))
    }

    async fn register_object(
        &self,
        request: Request<v1::RegisterObjectRequest>,
    ) -> Result<Response<v1::RegisterObjectReply>, Status> {
        self.0.keys.authenticate(&request)?;
        let model = request.into_inner().model.ok_or_else(|| {
            cordvip_proto::convert::FieldError::new("RegisterObjectRequest.model", "is required")
        })?;
        if model.object_id.is_empty() {
            return Err(cordvip_proto::convert::FieldError::new(
                "RegisterObjectRequest.model.object_id",
                "is empty",
            )
            .into());
        }
        Ok(Response::new(self.0.backends.register_object(model).await?))
    }
}

/// One edge agent's stream: a hello, then observations answered in order
/// by one step worker; when more than `--session-queue` wait, the oldest
/// is answered with a StepError instead of piling up latency, so the
/// newest observation is always the one served next. The stream's tasks run in the
/// call's span, the fallback parent of steps whose observation carries no
/// trace context.
fn serve_session(
    gateway: Arc<Gateway>,
    client: Client,
    request: Request<Streaming<v1::EdgeToGateway>>,
) -> SessionStream {
    let mut incoming = request.into_inner();
    let (out, replies) = mpsc::channel::<Result<v1::GatewayToEdge, Status>>(16);
    let stream = async move {
        let hello = match incoming.next().await {
            Some(Ok(v1::EdgeToGateway {
                message: Some(v1::edge_to_gateway::Message::Hello(hello)),
            })) => hello,
            Some(Err(status)) => {
                tracing::debug!(%status, "session stream failed before its hello");
                return;
            }
            _ => {
                let _ = out
                    .send(Err(Status::invalid_argument(
                        "EdgeToGateway.hello must be the first message of a session stream",
                    )))
                    .await;
                return;
            }
        };
        if hello.session_id.is_empty() {
            let _ = out
                .send(Err(Status::invalid_argument(
                    "SessionHello.session_id is empty",
                )))
                .await;
            return;
        }
        let model = match gateway.model() {
            Ok(model) => model,
            Err(error) => {
                let _ = out.send(Err(error.into())).await;
                return;
            }
        };
        {
            let session = gateway.sessions.get_or_create(&hello.session_id);
            let mut session = session.lock().await;
            if session.last_seq.is_none()
                || (!hello.episode_id.is_empty() && session.episode_id != hello.episode_id)
            {
                session.start_episode(&hello.episode_id);
            }
            tracing::info!(session = %hello.session_id, robot = %hello.robot_id, resumed_after_seq = hello.last_sent_seq, known_seq = ?session.last_seq, "session stream opened");
        }
        let accepted = v1::gateway_to_edge::Message::Accepted(v1::SessionAccepted {
            session_id: hello.session_id.clone(),
            n_obs_steps: model.info.n_obs_steps,
            model_id: model.info.model_id.clone(),
        });
        if out.send(to_edge(accepted)).await.is_err() {
            return;
        }
        let _open = gateway.metrics.session_open();
        // Each waiting observation holds a unit of the queue gauge, given
        // back when the worker takes it or the queue is dropped with it.
        let pending = Arc::new(SessionQueue::<(v1::Observation, GaugeGuard)>::new(
            gateway.config.session_queue,
        ));
        let worker = {
            let gateway = Arc::clone(&gateway);
            let out = out.clone();
            let client = client.clone();
            let pending = Arc::clone(&pending);
            let answer = async move {
                while let Some((observation, queued)) = pending.pop().await {
                    drop(queued);
                    let seq = observation.seq;
                    let reply = match gateway
                        .act_checked(&client, std::slice::from_ref(&observation))
                        .await
                    {
                        Ok(v1::ActReply {
                            chunk: Some(chunk),
                            timings,
                        }) => Ok(v1::GatewayToEdge {
                            message: Some(v1::gateway_to_edge::Message::Chunk(chunk)),
                            timings,
                        }),
                        Ok(v1::ActReply { chunk: None, .. }) => continue,
                        Err(error) => to_edge(step_error(seq, error)),
                    };
                    if out.send(reply).await.is_err() {
                        return;
                    }
                }
            };
            tokio::spawn(answer.instrument(tracing::Span::current()))
        };
        while let Some(message) = incoming.next().await {
            let message = match message {
                Ok(v1::EdgeToGateway {
                    message: Some(message),
                }) => message,
                Ok(_) => continue,
                Err(status) => {
                    tracing::info!(session = %hello.session_id, %status, "session stream broke");
                    break;
                }
            };
            match message {
                v1::edge_to_gateway::Message::Observation(mut observation) => {
                    if observation.session_id.is_empty() {
                        observation.session_id.clone_from(&hello.session_id);
                    }
                    let seq = observation.seq;
                    if observation.session_id != hello.session_id {
                        let error = GatewayError::Field(cordvip_proto::convert::FieldError::new(
                            "EdgeToGateway.observation.session_id",
                            format!(
                                "{:?} is not this stream's session {:?}",
                                observation.session_id, hello.session_id
                            ),
                        ));
                        if out.send(to_edge(step_error(seq, error))).await.is_err() {
                            break;
                        }
                        continue;
                    }
                    if let Some((displaced, _)) =
                        pending.push((observation, gateway.metrics.queued()))
                    {
                        gateway.metrics.record_shed("session_queue");
                        let error = GatewayError::Superseded {
                            newer_seq: seq,
                            queue: gateway.config.session_queue,
                        };
                        if out
                            .send(to_edge(step_error(displaced.seq, error)))
                            .await
                            .is_err()
                        {
                            break;
                        }
                    }
                }
                v1::edge_to_gateway::Message::Status(status) => {
                    tracing::info!(session = %hello.session_id, safety = status.safety, message = %status.message, "edge status");
                }
                v1::edge_to_gateway::Message::Hello(_) => {
                    let _ = out
                        .send(Err(Status::invalid_argument(
                            "EdgeToGateway.hello may only be the first message",
                        )))
                        .await;
                    break;
                }
            }
        }
        pending.close();
        let _ = worker.await;
        tracing::info!(session = %hello.session_id, "session stream closed");
    };
    tokio::spawn(stream.instrument(tracing::Span::current()));
    Box::pin(ReceiverStream::new(replies))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refused_steps_are_counted_as_shed_by_reason() {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            config: GatewayConfig,
        }
        let flags = [
            "gateway",
            "--max-in-flight",
            "1",
            "--rate-limit-per-sec",
            "0.001",
            "--rate-limit-burst",
            "2",
        ];
        let config = <Flags as clap::Parser>::parse_from(flags).config;
        let metrics = Metrics::new("gateway");
        let gateway = Gateway::new(
            config,
            ApiKeys::default(),
            cordvip_rpc::ClientTransport::plaintext(),
            metrics.clone(),
        );
        let client = Client("robot".into());
        let running = gateway.admit(&client);
        assert!(running.is_ok());
        assert!(matches!(
            gateway.admit(&client),
            Err(GatewayError::Overloaded(1))
        ));
        drop(running);
        // Both tokens of the burst are spent: the rate refuses next.
        assert!(matches!(
            gateway.admit(&client),
            Err(GatewayError::RateLimited { .. })
        ));
        let text = metrics.encode();
        for shed in [
            "shed_total{service=\"gateway\",reason=\"capacity\"} 1",
            "shed_total{service=\"gateway\",reason=\"rate_limit\"} 1",
        ] {
            assert!(text.contains(shed), "missing {shed:?} in\n{text}");
        }
    }
}
