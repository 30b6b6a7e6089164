//! Episodes on the simulated cell: each resets the cell to the next seed,
//! runs the agent, and ends when the cell's own success test passes or its
//! step budget is spent. The cell's verdict is the episode's outcome, so an
//! evaluation measures the task the paper defines, not a proxy of it.

use std::future::Future;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use cordvip_proto::v1;
use cordvip_proto::v1::gateway_client::GatewayClient;
use cordvip_proto::v1::simulated_cell_client::SimulatedCellClient;
use tonic::transport::{Channel, Endpoint};

use crate::config::{ConfigError, DriverKind};
use crate::drivers::DriverError;
use crate::session::{SessionError, attach_call_metadata};
use crate::{EdgeConfig, EdgeError, RunReport};

/// One episode: where it started and what the cell made of it.
#[derive(Debug, Clone)]
pub struct EpisodeOutcome {
    pub task: String,
    pub seed: u64,
    /// The cell's Evaluate at the end of the episode.
    pub verdict: v1::EvaluateReply,
    pub run: RunReport,
}

impl EpisodeOutcome {
    pub fn success(&self) -> bool {
        self.verdict.success
    }
}

/// Runs `config.episodes` episodes (one when unset) with seeds
/// `config.sim_seed`, +1, … in one gateway session, calling `on_episode`
/// after each. A completed `shutdown` ends the current episode and skips
/// the rest; the episodes run so far are returned. With `--record`, each
/// episode is committed after its verdict; `--record-successes-only`
/// drops those the cell judged failures.
pub async fn run_sim_episodes(
    config: &EdgeConfig,
    shutdown: impl Future<Output = ()> + Send,
    mut on_episode: impl FnMut(&EpisodeOutcome) + Send,
) -> Result<Vec<EpisodeOutcome>, EdgeError> {
    config.validate()?;
    if config.drivers != DriverKind::Sim {
        return Err(ConfigError {
            flag: "drivers",
            reason: "episodes are judged by the simulated cell: use --drivers sim".to_owned(),
        }
        .into());
    }
    let limits = crate::load_limits(config)?;
    let mut judge = Judge::connect(&config.sim, config.connect_timeout()).await?;
    let session_id = config
        .session_id
        .clone()
        .unwrap_or_else(|| crate::random_id("edge"));
    let mut shutdown = std::pin::pin!(shutdown);
    let stopped = AtomicBool::new(false);
    let mut outcomes = Vec::new();
    for index in 0..config.episodes.unwrap_or(1) {
        let seed = config.sim_seed + u64::from(index);
        let connect = {
            let (url, task, poses, timeout) = (
                config.sim.clone(),
                config.sim_task.clone(),
                config.sim_poses,
                config.connect_timeout(),
            );
            let limits = limits.clone();
            // The sim drivers block on runtimes of their own, which must
            // not start on this runtime's threads.
            move || {
                crate::drivers::sim::connect(&url, task.as_deref(), seed, poses, &limits, timeout)
            }
        };
        let (drivers, episode) = tokio::task::spawn_blocking(connect)
            .await
            .map_err(|e| EdgeError::Internal(format!("sim connect task failed: {e}")))??;
        let task = episode.task.clone();
        register_objects(config, &episode.reset.objects).await?;
        let mut episode_config = config.clone();
        episode_config.session_id = Some(session_id.clone());
        episode_config.episode_id = Some(match &config.episode_id {
            Some(base) => format!("{base}-{index}"),
            None => episode.reset.episode_id.clone(),
        });
        let mut ended_by_cell = None;
        let period = config.capture_period();
        let until_done = async {
            tokio::select! {
                () = &mut shutdown => stopped.store(true, Ordering::Relaxed),
                verdict = judge.until_done(period, config.max_steps) => ended_by_cell = Some(verdict),
            }
        };
        let finished = crate::run_session(episode_config, drivers, until_done).await?;
        // An episode the gateway or a shutdown ended is judged as the cell
        // is now.
        let (run, verdict) = if config.record_successes_only {
            let verdict = judge.verdict(ended_by_cell).await?;
            let run = if verdict.success {
                finished.commit().await?
            } else {
                finished.discard("the cell judged it a failure (--record-successes-only)")
            };
            (run, verdict)
        } else {
            // Committed before the verdict is asked for, so that a cell
            // that can no longer judge does not cost the episode.
            let run = finished.commit().await?;
            (run, judge.verdict(ended_by_cell).await?)
        };
        let outcome = EpisodeOutcome {
            task,
            seed,
            verdict,
            run,
        };
        tracing::info!(
            task = %outcome.task,
            seed,
            success = outcome.success(),
            steps = outcome.verdict.steps,
            max_steps = outcome.verdict.max_steps,
            "episode judged"
        );
        on_episode(&outcome);
        outcomes.push(outcome);
        if stopped.load(Ordering::Relaxed) {
            break;
        }
    }
    Ok(outcomes)
}

/// Registers the objects the cell placed with the gateway, which fans them
/// out to its point-cloud and pose-tracker replicas: the cell is the one
/// that knows which models this episode's poses refer to.
async fn register_objects(
    config: &EdgeConfig,
    objects: &[v1::ObjectModel],
) -> Result<(), EdgeError> {
    if objects.is_empty() {
        return Ok(());
    }
    let fail = |reason: String| SessionError::Objects {
        url: config.gateway.clone(),
        reason,
    };
    let channel = crate::gateway_endpoint(config)?
        .connect()
        .await
        .map_err(|e| fail(format!("cannot connect: {e}")))?;
    let mut gateway = GatewayClient::new(channel)
        .max_encoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES);
    for model in objects {
        let mut request = tonic::Request::new(v1::RegisterObjectRequest {
            model: Some(model.clone()),
        });
        request.set_timeout(config.connect_timeout());
        attach_call_metadata(&mut request, config.api_key.as_deref())?;
        gateway.register_object(request).await.map_err(|status| {
            fail(format!(
                "RegisterObject {:?}: {}: {}",
                model.object_id,
                status.code(),
                status.message()
            ))
        })?;
    }
    Ok(())
}

/// The cell's Evaluate, asked on the agent's own runtime.
struct Judge {
    client: SimulatedCellClient<Channel>,
}

impl Judge {
    async fn connect(url: &str, timeout: Duration) -> Result<Self, EdgeError> {
        let fail = |reason: String| {
            EdgeError::Driver(DriverError::new(
                "simulated cell",
                format!("{url}: {reason}"),
            ))
        };
        let channel = Endpoint::from_shared(url.to_owned())
            .map_err(|e| fail(format!("not a URL: {e}")))?
            .connect_timeout(timeout)
            .timeout(timeout)
            .tcp_nodelay(true)
            .connect()
            .await
            .map_err(|e| fail(format!("cannot connect: {e}")))?;
        Ok(Self {
            client: SimulatedCellClient::new(channel),
        })
    }

    async fn evaluate(&mut self) -> Result<v1::EvaluateReply, EdgeError> {
        self.client
            .evaluate(v1::EvaluateRequest {})
            .await
            .map(tonic::Response::into_inner)
            .map_err(|status| {
                EdgeError::Driver(DriverError::new(
                    "simulated cell",
                    format!(
                        "SimulatedCell.Evaluate: {}: {}",
                        status.code(),
                        status.message()
                    ),
                ))
            })
    }

    /// The verdict the cell gave when it ended the episode, else the cell's
    /// verdict now.
    async fn verdict(
        &mut self,
        ended_by_cell: Option<v1::EvaluateReply>,
    ) -> Result<v1::EvaluateReply, EdgeError> {
        match ended_by_cell {
            Some(verdict) => Ok(verdict),
            None => self.evaluate().await,
        }
    }

    /// Asks once per control period until the task succeeded or its step
    /// budget (or the smaller `max_steps`) is spent. A failed call is
    /// retried: the drivers see a cell that is really gone and end the run
    /// themselves.
    async fn until_done(&mut self, period: Duration, max_steps: Option<u32>) -> v1::EvaluateReply {
        let mut ticks = tokio::time::interval(period);
        loop {
            ticks.tick().await;
            match self.evaluate().await {
                Ok(verdict)
                    if verdict.success
                        || verdict.steps
                            >= max_steps
                                .map_or(verdict.max_steps, |m| m.min(verdict.max_steps)) =>
                {
                    return verdict;
                }
                Ok(_) => {}
                Err(error) => tracing::warn!(%error, "episode not judged this period"),
            }
        }
    }
}
