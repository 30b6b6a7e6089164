//! One control step: pose tracker → point-cloud → encoder → policy.
//!
//! Frames are encoded once, when they arrive; a session's window keeps
//! their features, so each step encodes one frame and fuses n_obs_steps.

use std::future::Future;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use cordvip_proto::convert::{FieldError, Tensor, decode_joint_positions, decode_pose, encode_f32};
use cordvip_proto::v1;
use cordvip_telemetry::Metrics;
use tracing::Instrument;

use crate::backends::{Backends, ENCODER, POINTCLOUD, POLICY, POSE_TRACKER};
use crate::error::GatewayError;
use crate::replicas::request;
use crate::session::WindowFrame;

const HAND_POINT_CLOUD: &str = "hand_point_cloud";
const OBJECT_POINT_CLOUD: &str = "object_point_cloud";
const SCENE_POINT_CLOUD: &str = "scene_point_cloud";
const OBJECT_POSE: &str = "object_pose";

/// What the served model needs per frame, read from its ModelInfo (which
/// the bundle manifest states).
#[derive(Debug, Clone)]
pub struct ModelNeeds {
    pub info: v1::ModelInfo,
    hand: bool,
    object: bool,
    scene: bool,
    pose: bool,
}

impl ModelNeeds {
    pub fn new(info: v1::ModelInfo) -> Result<Self, GatewayError> {
        let has = |key: &str| info.frame_inputs.iter().any(|k| k == key);
        let needs = Self {
            hand: has(HAND_POINT_CLOUD),
            object: has(OBJECT_POINT_CLOUD),
            scene: has(SCENE_POINT_CLOUD),
            pose: has(OBJECT_POSE),
            info,
        };
        if let Some(unknown) = needs.info.frame_inputs.iter().find(|k| {
            ![
                HAND_POINT_CLOUD,
                OBJECT_POINT_CLOUD,
                SCENE_POINT_CLOUD,
                OBJECT_POSE,
            ]
            .contains(&k.as_str())
        }) {
            return Err(GatewayError::Precondition(format!(
                "model {} needs frame input {unknown:?}, which this gateway cannot build",
                needs.info.model_id
            )));
        }
        if needs.info.n_obs_steps == 0 {
            return Err(GatewayError::Precondition(format!(
                "model {} declares n_obs_steps 0",
                needs.info.model_id
            )));
        }
        Ok(needs)
    }

    pub fn n_obs(&self) -> usize {
        self.info.n_obs_steps as usize
    }

    fn needs_poses(&self) -> bool {
        self.object || self.pose
    }

    /// The scene clouds of `frames` as the model was trained on them: its
    /// point count, from the box its training clouds were cropped to (absent
    /// from older bundles: the paper's box, the service's default).
    fn scene_cloud_request(&self, frames: Vec<v1::RgbdFrame>) -> v1::SceneCloudRequest {
        v1::SceneCloudRequest {
            frames,
            crop: self.info.scene_crop,
            num_points: self.info.scene_points,
        }
    }
}

/// Latencies of one step, in pipeline order, for the reply; each is also
/// observed in the gateway's `stage_latency_seconds{stage}`.
#[derive(Debug)]
pub struct Timings<'a> {
    metrics: &'a Metrics,
    stages: Vec<v1::StageTiming>,
}

impl<'a> Timings<'a> {
    pub fn new(metrics: &'a Metrics) -> Self {
        Self {
            metrics,
            stages: Vec::new(),
        }
    }

    pub fn record(&mut self, stage: &str, started: Instant, replica: Option<SocketAddr>) {
        let elapsed = started.elapsed();
        self.metrics.observe_stage(stage, elapsed);
        self.stages.push(v1::StageTiming {
            stage: stage.to_owned(),
            duration: prost_types::Duration::try_from(elapsed).ok(),
            replica: replica.map(|r| r.to_string()).unwrap_or_default(),
        });
    }

    /// Runs one backend stage of the step in a span of its own, named
    /// `stage` (`pointcloud`, `encoder`, ...): a child of the step's span
    /// and, since every backend request carries the current span's context
    /// (`replicas::request`), the parent of the backend's server span. The
    /// span records the replica that answered or the error; `timing` names
    /// the stage in the reply's timings and in the metrics, where a failure
    /// is counted by its status code.
    pub async fn stage<T>(
        &mut self,
        stage: &'static str,
        timing: &'static str,
        call: impl Future<Output = Result<(T, SocketAddr), GatewayError>>,
    ) -> Result<(T, SocketAddr), GatewayError> {
        let span = tracing::info_span!(
            "stage",
            otel.name = stage,
            timing,
            replica = tracing::field::Empty,
            otel.status_description = tracing::field::Empty,
        );
        let started = Instant::now();
        let outcome = call.instrument(span.clone()).await;
        match &outcome {
            Ok((_, replica)) => {
                span.record("replica", tracing::field::display(replica));
                self.record(timing, started, Some(*replica));
            }
            Err(error) => {
                span.record("otel.status_description", tracing::field::display(error));
                self.metrics.record_stage_error(timing, error.code());
            }
        }
        outcome
    }

    /// The timings a backend reported of its own work, passed on as
    /// `<stage>.<name>` (the backend's own metrics observe them).
    fn pass_on(&mut self, stage: &str, replica: SocketAddr, reported: Vec<v1::StageTiming>) {
        self.stages
            .extend(reported.into_iter().map(|inner| v1::StageTiming {
                stage: format!("{stage}.{}", inner.stage),
                replica: replica.to_string(),
                ..inner
            }));
    }

    pub fn into_stages(self) -> Vec<v1::StageTiming> {
        self.stages
    }
}

/// Object poses a client gave with depth, not yet handed to the pose
/// tracker as the start of its tracks (`Pipeline::object_poses`).
#[derive(Debug, Default)]
pub struct TrackStart(Option<Vec<v1::ObjectPose>>);

/// The stage calls of a step, over the gateway's backends.
pub struct Pipeline<'a> {
    pub backends: &'a Backends,
    pub model: &'a ModelNeeds,
    /// Points of named objects when a frame has several.
    pub object_budgets: &'a [(String, u32)],
}

/// Frame `t` of a `[T, N, 3]` reply as its own `[N, 3]` array.
fn split_clouds(
    stage: &'static str,
    field: &str,
    array: Option<&v1::FloatArray>,
    frames: usize,
) -> Result<Vec<v1::FloatArray>, GatewayError> {
    let tensor = Tensor::decode_clouds(field, array).map_err(|e| GatewayError::BadReply {
        stage,
        reason: e.to_string(),
    })?;
    if tensor.shape[0] != frames {
        return Err(GatewayError::BadReply {
            stage,
            reason: format!(
                "{field}: {} frames for a request of {frames}",
                tensor.shape[0]
            ),
        });
    }
    let points = tensor.shape[1];
    Ok(tensor
        .values
        .chunks_exact(points * 3)
        .map(|frame| encode_f32(&[points, 3], frame))
        .collect())
}

impl Pipeline<'_> {
    /// Object poses of each frame: given by the client, or tracked from the
    /// frame's depth. Given poses in a frame that has depth too are where
    /// the tracks start when a later frame has depth only, so a client can
    /// give poses once and let the tracker follow. The start waits in
    /// `track_start` until such a frame comes: a client that gives poses
    /// with every frame costs the tracker nothing.
    async fn object_poses(
        &self,
        session_id: &str,
        observations: &[(String, &v1::Observation)],
        track_start: &mut TrackStart,
        timings: &mut Timings<'_>,
    ) -> Result<Vec<Vec<v1::ObjectPose>>, GatewayError> {
        let tracker = self.backends.pose_tracker.is_configured();
        let mut per_frame = Vec::with_capacity(observations.len());
        for (field, observation) in observations {
            if !observation.object_poses.is_empty() {
                for (i, pose) in observation.object_poses.iter().enumerate() {
                    decode_pose(
                        &format!("{field}.object_poses[{i}].object_in_base"),
                        pose.object_in_base.as_ref(),
                    )?;
                    if pose.object_id.is_empty() {
                        return Err(FieldError::new(
                            format!("{field}.object_poses[{i}].object_id"),
                            "is empty",
                        )
                        .into());
                    }
                }
                if tracker && !observation.rgbd.is_empty() {
                    track_start.0 = Some(observation.object_poses.clone());
                }
                per_frame.push(observation.object_poses.clone());
            } else if tracker && !observation.rgbd.is_empty() {
                self.start_pending_tracks(session_id, track_start, timings)
                    .await?;
                per_frame.push(
                    self.track(
                        session_id,
                        &observation.rgbd[0],
                        observation.joint_state.as_ref(),
                        timings,
                    )
                    .await?,
                );
            } else {
                return Err(GatewayError::Precondition(format!(
                    "{field}.object_poses is empty: model {} needs object poses; send them, or send rgbd to a gateway with a pose tracker (--pose-tracker)",
                    self.model.info.model_id
                )));
            }
        }
        Ok(per_frame)
    }

    /// Starts the tracks `track_start` holds, if any, on the session's
    /// pose-tracker replica.
    pub async fn start_pending_tracks(
        &self,
        session_id: &str,
        track_start: &mut TrackStart,
        timings: &mut Timings<'_>,
    ) -> Result<(), GatewayError> {
        let Some(poses) = track_start.0.take() else {
            return Ok(());
        };
        let set = &self.backends.pose_tracker;
        let start = async {
            let replica = set
                .pinned(session_id)
                .ok_or(GatewayError::NoReplica(POSE_TRACKER))?;
            for pose in &poses {
                let message = v1::StartTrackRequest {
                    session_id: session_id.to_owned(),
                    object_id: pose.object_id.clone(),
                    initial_object_in_base: pose.object_in_base,
                    first_frame_box: None,
                };
                let timeout = self.backends.call_timeout;
                set.call_on(&replica, timeout, &mut |channel| {
                    let message = message.clone();
                    let mut client = self.backends.pose_tracker_client(channel);
                    async move { client.start_track(request(message, timeout)).await }
                })
                .await?;
            }
            Ok(((), replica.addr))
        };
        timings
            .stage(POSE_TRACKER, "pose_tracker_start", start)
            .await?;
        Ok(())
    }

    /// Tracks stay on the replica the session is pinned to: a track's state
    /// lives there, so this call is not retried elsewhere. The joints go
    /// along so that the tracker can tell the hand from what it holds.
    async fn track(
        &self,
        session_id: &str,
        frame: &v1::RgbdFrame,
        joint_state: Option<&v1::JointState>,
        timings: &mut Timings<'_>,
    ) -> Result<Vec<v1::ObjectPose>, GatewayError> {
        let set = &self.backends.pose_tracker;
        let message = v1::TrackRequest {
            session_id: session_id.to_owned(),
            frame: Some(frame.clone()),
            joint_state: joint_state.cloned(),
        };
        let timeout = self.backends.call_timeout;
        let track = async {
            let replica = set
                .pinned(session_id)
                .ok_or(GatewayError::NoReplica(POSE_TRACKER))?;
            let reply = set
                .call_on(&replica, timeout, &mut |channel| {
                    let message = message.clone();
                    let mut client = self.backends.pose_tracker_client(channel);
                    async move { client.track(request(message, timeout)).await }
                })
                .await?;
            Ok((reply, replica.addr))
        };
        let (reply, _) = timings.stage(POSE_TRACKER, POSE_TRACKER, track).await?;
        Ok(reply.poses)
    }

    /// Points for each object of a frame: named budgets first, the rest of
    /// the model's object points shared by the others.
    fn budgets(&self, object_ids: &[String]) -> Result<Vec<u32>, GatewayError> {
        let total = self.model.info.object_points;
        if object_ids.len() == 1 {
            return Ok(vec![total]);
        }
        let named = |id: &str| {
            self.object_budgets
                .iter()
                .find(|(n, _)| n == id)
                .map(|(_, p)| *p)
        };
        let fixed: u32 = object_ids.iter().filter_map(|id| named(id)).sum();
        let free: Vec<usize> = (0..object_ids.len())
            .filter(|&i| named(&object_ids[i]).is_none())
            .collect();
        let remaining = total.checked_sub(fixed).ok_or_else(|| {
            GatewayError::Precondition(format!(
                "--object-points give {fixed} points, more than the model's {total}"
            ))
        })?;
        if free.is_empty() && remaining != 0 {
            return Err(GatewayError::Precondition(format!(
                "--object-points give {fixed} points for objects {object_ids:?}; the model needs {total}"
            )));
        }
        let share = if free.is_empty() {
            0
        } else {
            remaining / free.len() as u32
        };
        let mut extra = if free.is_empty() {
            0
        } else {
            remaining % free.len() as u32
        };
        Ok(object_ids
            .iter()
            .map(|id| {
                named(id).unwrap_or_else(|| {
                    let bonus = u32::from(extra > 0);
                    extra = extra.saturating_sub(1);
                    share + bonus
                })
            })
            .collect())
    }

    /// Encodes each observation (oldest first) into a window frame.
    pub async fn encode(
        &self,
        session_id: &str,
        observations: &[(String, &v1::Observation)],
        track_start: &mut TrackStart,
        timings: &mut Timings<'_>,
    ) -> Result<Vec<WindowFrame>, GatewayError> {
        let frames = observations.len();
        let mut joints = Vec::with_capacity(frames * cordvip_proto::JOINT_COUNT);
        for (field, observation) in observations {
            let q = decode_joint_positions(
                &format!("{field}.joint_state"),
                observation.joint_state.as_ref(),
            )?;
            joints.extend(q.iter().map(|&v| v as f32));
        }
        let poses = if self.model.needs_poses() {
            self.object_poses(session_id, observations, track_start, timings)
                .await?
        } else {
            vec![Vec::new(); frames]
        };
        let object_ids: Vec<String> = poses
            .first()
            .map(|p| p.iter().map(|o| o.object_id.clone()).collect())
            .unwrap_or_default();
        for (t, frame_poses) in poses.iter().enumerate() {
            let ids: Vec<&str> = frame_poses.iter().map(|o| o.object_id.as_str()).collect();
            if ids != object_ids.iter().map(String::as_str).collect::<Vec<_>>() {
                return Err(FieldError::new(
                    format!("{}.object_poses", observations[t].0),
                    format!(
                        "objects {ids:?} differ from the window's first frame ({object_ids:?})"
                    ),
                )
                .into());
            }
        }

        let mut hand_frames = vec![None; frames];
        let mut object_frames = vec![None; frames];
        if self.model.hand || self.model.object {
            let objects = if self.model.object {
                if object_ids.is_empty() {
                    return Err(GatewayError::Precondition(
                        "the model needs an object cloud but the frame has no object".into(),
                    ));
                }
                let budgets = self.budgets(&object_ids)?;
                object_ids
                    .iter()
                    .enumerate()
                    .map(|(i, id)| v1::ObjectTrack {
                        object_id: id.clone(),
                        object_in_base: poses
                            .iter()
                            .map(|p| p[i].object_in_base.unwrap_or_default())
                            .collect(),
                        num_points: budgets[i],
                    })
                    .collect()
            } else {
                Vec::new()
            };
            let mode = match self.model.info.hand_sampling_mode.as_str() {
                "fixed" => v1::HandSamplingMode::Fixed,
                _ => v1::HandSamplingMode::Fps,
            };
            let message = v1::InteractionCloudRequest {
                joint_positions: Some(encode_f32(&[frames, cordvip_proto::JOINT_COUNT], &joints)),
                objects,
                mode: mode as i32,
                hand_points: self.model.info.hand_points,
                with_contact_map: false,
                contact_parameters: None,
            };
            let (reply, _) = timings
                .stage(POINTCLOUD, POINTCLOUD, self.interaction_cloud(message))
                .await?;
            if self.model.hand {
                for (t, cloud) in split_clouds(
                    POINTCLOUD,
                    "InteractionCloudReply.hand_points",
                    reply.hand_points.as_ref(),
                    frames,
                )?
                .into_iter()
                .enumerate()
                {
                    hand_frames[t] = Some(cloud);
                }
            }
            if self.model.object {
                for (t, cloud) in split_clouds(
                    POINTCLOUD,
                    "InteractionCloudReply.object_points",
                    reply.object_points.as_ref(),
                    frames,
                )?
                .into_iter()
                .enumerate()
                {
                    object_frames[t] = Some(cloud);
                }
            }
        }
        let mut scene_frames = vec![None; frames];
        if self.model.scene {
            let mut rgbd = Vec::with_capacity(frames);
            for (field, observation) in observations {
                let frame = observation.rgbd.first().ok_or_else(|| {
                    FieldError::new(
                        format!("{field}.rgbd"),
                        "is empty; the model needs a scene cloud from depth",
                    )
                })?;
                rgbd.push(frame.clone());
            }
            let message = self.model.scene_cloud_request(rgbd);
            let timeout = self.backends.call_timeout;
            let scene = self
                .backends
                .pointcloud
                .call(timeout, self.backends.retries, |channel| {
                    let message = message.clone();
                    let mut client = self.backends.pointcloud_client(channel);
                    async move { client.scene_cloud(request(message, timeout)).await }
                });
            let (reply, _) = timings.stage(POINTCLOUD, "scene_cloud", scene).await?;
            for (t, cloud) in split_clouds(
                POINTCLOUD,
                "SceneCloudReply.points",
                reply.points.as_ref(),
                frames,
            )?
            .into_iter()
            .enumerate()
            {
                scene_frames[t] = Some(cloud);
            }
        }

        let encoder_frames: Vec<v1::EncoderFrame> = (0..frames)
            .map(|t| v1::EncoderFrame {
                hand_points: hand_frames[t].take(),
                object_points: object_frames[t].take(),
                scene_points: scene_frames[t].take(),
                object_in_base: if self.model.pose {
                    poses[t].first().and_then(|p| p.object_in_base)
                } else {
                    None
                },
            })
            .collect();
        let message = v1::EncodeFramesRequest {
            frames: encoder_frames,
            expected_model_id: self.model.info.model_id.clone(),
        };
        let timeout = self.backends.call_timeout;
        let encode = self
            .backends
            .encoder
            .call(timeout, self.backends.retries, |channel| {
                let message = message.clone();
                let mut client = self.backends.encoder_client(channel);
                async move { client.encode_frames(request(message, timeout)).await }
            });
        let (reply, _) = timings.stage(ENCODER, "encoder_frames", encode).await?;
        if reply.frames.len() != frames {
            return Err(GatewayError::BadReply {
                stage: ENCODER,
                reason: format!("{} frame features for {frames} frames", reply.frames.len()),
            });
        }
        Ok(reply
            .frames
            .into_iter()
            .zip(joints.chunks_exact(cordvip_proto::JOINT_COUNT))
            .map(|(features, q)| WindowFrame {
                features,
                joint_state: q.to_vec(),
            })
            .collect())
    }

    /// InteractionCloud with one repair: a replica that does not know an
    /// object (it joined or restarted after RegisterObject) is given every
    /// registered object and asked again.
    async fn interaction_cloud(
        &self,
        message: v1::InteractionCloudRequest,
    ) -> Result<(v1::InteractionCloudReply, SocketAddr), GatewayError> {
        let timeout = self.backends.call_timeout;
        let call = |channel| {
            let message = message.clone();
            let mut client = self.backends.pointcloud_client(channel);
            async move { client.interaction_cloud(request(message, timeout)).await }
        };
        match self
            .backends
            .pointcloud
            .call(timeout, self.backends.retries, call)
            .await
        {
            Err(GatewayError::Backend {
                replica, status, ..
            }) if status.code() == tonic::Code::NotFound => {
                let Some(replica) = self
                    .backends
                    .pointcloud
                    .all()
                    .into_iter()
                    .find(|r| r.addr == replica)
                else {
                    return Err(GatewayError::Backend {
                        stage: POINTCLOUD,
                        replica,
                        status,
                    });
                };
                self.backends
                    .register_all_on(&self.backends.pointcloud, &replica)
                    .await?;
                let reply = self
                    .backends
                    .pointcloud
                    .call_on(&replica, timeout, &mut |channel| call(channel))
                    .await?;
                Ok((reply, replica.addr))
            }
            other => other,
        }
    }

    /// Fuses the window and runs the policy; returns the chunk.
    pub async fn act(
        &self,
        window: &[WindowFrame],
        answers: &v1::Observation,
        noise_seed: u64,
        step_period: Duration,
        timings: &mut Timings<'_>,
    ) -> Result<v1::ActionChunk, GatewayError> {
        let n_obs = window.len();
        let joints: Vec<f32> = window
            .iter()
            .flat_map(|f| f.joint_state.iter().copied())
            .collect();
        let message = v1::FuseWindowRequest {
            window: window.iter().map(|f| f.features.clone()).collect(),
            joint_states: Some(encode_f32(&[n_obs, cordvip_proto::JOINT_COUNT], &joints)),
            with_contact_map: false,
            expected_model_id: self.model.info.model_id.clone(),
        };
        let timeout = self.backends.call_timeout;
        let fuse = self
            .backends
            .encoder
            .call(timeout, self.backends.retries, |channel| {
                let message = message.clone();
                let mut client = self.backends.encoder_client(channel);
                async move { client.fuse_window(request(message, timeout)).await }
            });
        let (fused, _) = timings.stage(ENCODER, "window_fusion", fuse).await?;

        let message = v1::PredictRequest {
            condition: fused.condition,
            noise_seed,
            initial_noise: None,
            session_id: answers.session_id.clone(),
            seq: answers.seq,
            expected_model_id: self.model.info.model_id.clone(),
        };
        let predict = self
            .backends
            .policy
            .call(timeout, self.backends.retries, |channel| {
                let message = message.clone();
                let mut client = self.backends.policy_client(channel);
                async move { client.predict(request(message, timeout)).await }
            });
        let (mut prediction, replica) = timings.stage(POLICY, POLICY, predict).await?;
        timings.pass_on(POLICY, replica, std::mem::take(&mut prediction.timings));
        let horizon = self.model.info.horizon as usize;
        let actions = Tensor::decode_exact(
            "PredictReply.action_prediction",
            prediction.action_prediction.as_ref(),
            &[horizon, cordvip_proto::JOINT_COUNT],
        )
        .map_err(|e| GatewayError::BadReply {
            stage: POLICY,
            reason: e.to_string(),
        })?;
        // Step i of the prediction belongs to window frame i: step
        // n_obs - 1 is due when the newest observation was captured.
        let lead =
            step_period.saturating_mul(u32::try_from(n_obs.saturating_sub(1)).unwrap_or(u32::MAX));
        let first_step_time = answers.capture_time.and_then(|t| {
            let capture = std::time::SystemTime::try_from(t).ok()?;
            Some(prost_types::Timestamp::from(capture.checked_sub(lead)?))
        });
        Ok(v1::ActionChunk {
            session_id: answers.session_id.clone(),
            answers_seq: answers.seq,
            first_step_time,
            step_period: prost_types::Duration::try_from(step_period).ok(),
            actions: Some(encode_f32(&[horizon, cordvip_proto::JOINT_COUNT], &actions)),
            execute_from: prediction.execute_from,
            execute_count: prediction.execute_count,
            model_id: self.model.info.model_id.clone(),
        })
    }
}

/// The initial-noise seed of a step: a function of the session, episode and
/// seq, so a retried step (or one replayed on another replica) gives the
/// same actions.
pub fn noise_seed(session_id: &str, episode_id: &str, seq: u64) -> u64 {
    use std::hash::{Hash, Hasher};
    // DefaultHasher::new() has fixed keys: stable within one build of the
    // gateway, which is what replaying a step needs.
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    (session_id, episode_id, seq).hash(&mut hasher);
    hasher.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn needs(inputs: &[&str], object_points: u32) -> ModelNeeds {
        let info = v1::ModelInfo {
            model_id: "m".into(),
            n_obs_steps: 4,
            object_points,
            frame_inputs: inputs.iter().map(|s| (*s).to_owned()).collect(),
            ..Default::default()
        };
        ModelNeeds::new(info).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn needs_follow_the_manifest_inputs_and_refuse_unknown_ones() {
        let cordvip = needs(&["hand_point_cloud", "object_point_cloud"], 1024);
        assert!(cordvip.hand && cordvip.object && !cordvip.scene && cordvip.needs_poses());
        let dp3 = needs(&["scene_point_cloud"], 0);
        assert!(dp3.scene && !dp3.needs_poses());
        let unknown = ModelNeeds::new(v1::ModelInfo {
            n_obs_steps: 1,
            frame_inputs: vec!["tactile".into()],
            ..Default::default()
        });
        assert!(matches!(unknown, Err(GatewayError::Precondition(_))));
    }

    #[test]
    fn scene_clouds_are_asked_for_in_the_box_the_model_was_trained_on() {
        let crop = v1::WorkspaceBox {
            min_m: Some(v1::Vec3 {
                x: -0.4,
                y: -0.8,
                z: 0.005,
            }),
            max_m: Some(v1::Vec3 {
                x: 0.2,
                y: -0.35,
                z: 0.5,
            }),
        };
        let mut dp3 = needs(&["scene_point_cloud"], 0);
        dp3.info.scene_points = 512;
        let request = dp3.scene_cloud_request(vec![v1::RgbdFrame::default(); 2]);
        assert_eq!(
            (request.crop, request.num_points, request.frames.len()),
            (None, 512, 2)
        );
        dp3.info.scene_crop = Some(crop);
        assert_eq!(dp3.scene_cloud_request(Vec::new()).crop, Some(crop));
    }

    #[test]
    fn object_budgets_name_some_and_share_the_rest() {
        #[derive(clap::Parser)]
        struct Flags {
            #[command(flatten)]
            config: crate::config::GatewayConfig,
        }
        let backends = Backends::new(
            &<Flags as clap::Parser>::parse_from(["gateway"]).config,
            cordvip_rpc::ClientTransport::plaintext(),
        );
        let model = needs(&["object_point_cloud"], 1024);
        let named = [("bowl".to_owned(), 200)];
        let pipeline = Pipeline {
            backends: &backends,
            model: &model,
            object_budgets: &named,
        };
        let ids = |v: &[&str]| v.iter().map(|s| (*s).to_owned()).collect::<Vec<_>>();
        assert_eq!(pipeline.budgets(&ids(&["toy"])).ok(), Some(vec![1024]));
        assert_eq!(
            pipeline.budgets(&ids(&["toy", "bowl"])).ok(),
            Some(vec![824, 200])
        );
        assert_eq!(
            pipeline.budgets(&ids(&["a", "b", "bowl"])).ok(),
            Some(vec![412, 412, 200])
        );
        let too_many = [("a".to_owned(), 2000), ("b".to_owned(), 1)];
        let pipeline = Pipeline {
            backends: &backends,
            model: &model,
            object_budgets: &too_many,
        };
        assert!(pipeline.budgets(&ids(&["a", "b"])).is_err());
    }

    #[tokio::test]
    async fn a_stage_is_timed_and_its_failure_counted_by_code() {
        let metrics = Metrics::new("gateway");
        let mut timings = Timings::new(&metrics);
        let replica = SocketAddr::from(([127, 0, 0, 1], 50051));
        let answered = timings
            .stage(POINTCLOUD, POINTCLOUD, async { Ok((7, replica)) })
            .await;
        assert_eq!(answered.ok(), Some((7, replica)));
        let failed = timings
            .stage(ENCODER, "encoder_frames", async {
                Err::<((), SocketAddr), _>(GatewayError::NoReplica(ENCODER))
            })
            .await;
        assert!(matches!(failed, Err(GatewayError::NoReplica(ENCODER))));
        let stages = timings.into_stages();
        assert_eq!(stages.len(), 1, "{stages:?}");
        assert_eq!(stages[0].stage, POINTCLOUD);
        assert_eq!(stages[0].replica, "127.0.0.1:50051");
        let text = metrics.encode();
        for expected in [
            "stage_latency_seconds_count{service=\"gateway\",stage=\"pointcloud\"} 1",
            "stage_errors_total{service=\"gateway\",stage=\"encoder_frames\",code=\"Unavailable\"} 1",
        ] {
            assert!(text.contains(expected), "missing {expected:?} in\n{text}");
        }
        assert!(
            !text.contains(
                "stage_latency_seconds_count{service=\"gateway\",stage=\"encoder_frames\"}"
            )
        );
    }

    #[test]
    fn noise_seeds_are_stable_and_differ_per_step() {
        assert_eq!(noise_seed("s", "e", 3), noise_seed("s", "e", 3));
        assert_ne!(noise_seed("s", "e", 3), noise_seed("s", "e", 4));
        assert_ne!(noise_seed("s", "e", 3), noise_seed("t", "e", 3));
    }
}
