//! The tonic implementation: decode each request against the manifest's
//! declared inputs, run the engine on the blocking pool (ONNX runs are
//! CPU-bound), encode the reply. Errors become statuses only here.

use std::sync::Arc;

use cordvip_bundle::manifest::{JOINTS, Source};
use cordvip_proto::convert::{FieldError, Tensor, decode_pose, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::encoder_service_server::EncoderService;
use tonic::{Request, Response, Status};

use crate::engine::{EncoderEngine, FrameInputs};
use crate::error::EncoderError;

pub struct EncoderRpc {
    engine: Arc<EncoderEngine>,
    max_frames: usize,
}

impl EncoderRpc {
    pub fn new(engine: Arc<EncoderEngine>, max_frames: usize) -> Self {
        Self { engine, max_frames }
    }

    async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce(&EncoderEngine) -> Result<T, EncoderError> + Send + 'static,
    ) -> Result<T, Status> {
        let engine = self.engine.clone();
        // The call's span, so the stage spans on the blocking pool are its
        // children.
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || span.in_scope(|| work(&engine)))
            .await
            .map_err(|e| Status::internal(format!("encoder worker failed: {e}")))?
            .map_err(Status::from)
    }
}

fn decode_frame(
    field: &str,
    frame: &v1::EncoderFrame,
    sources: &[(Source, Vec<usize>)],
) -> Result<FrameInputs, FieldError> {
    let mut inputs = FrameInputs::new();
    for (source, shape) in sources {
        let values = match source {
            Source::HandPointCloud => Tensor::decode_exact(
                &format!("{field}.hand_points"),
                frame.hand_points.as_ref(),
                shape,
            )?,
            Source::ObjectPointCloud => Tensor::decode_exact(
                &format!("{field}.object_points"),
                frame.object_points.as_ref(),
                shape,
            )?,
            Source::ScenePointCloud => Tensor::decode_exact(
                &format!("{field}.scene_points"),
                frame.scene_points.as_ref(),
                shape,
            )?,
            Source::ObjectPose => {
                let pose = decode_pose(
                    &format!("{field}.object_in_base"),
                    frame.object_in_base.as_ref(),
                )?;
                let t = pose.translation.vector;
                let q = pose.rotation.quaternion();
                // x, y, z, qw, qx, qy, qz: the manifest's object_pose order.
                [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
                    .iter()
                    .map(|&v| v as f32)
                    .collect()
            }
            Source::JointState => {
                return Err(FieldError::new(field, "joint states are not frame inputs"));
            }
        };
        inputs.insert(*source, values);
    }
    Ok(inputs)
}

#[tonic::async_trait]
impl EncoderService for EncoderRpc {
    async fn model_info(
        &self,
        _: Request<v1::ModelInfoRequest>,
    ) -> Result<Response<v1::ModelInfo>, Status> {
        Ok(Response::new(self.engine.manifest().model_info()))
    }

    async fn encode_frames(
        &self,
        request: Request<v1::EncodeFramesRequest>,
    ) -> Result<Response<v1::EncodeFramesReply>, Status> {
        let request = request.into_inner();
        cordvip_rpc::check_expected_model(
            "EncodeFramesRequest.expected_model_id",
            &request.expected_model_id,
            &self.engine.manifest().model_id,
        )?;
        let count = request.frames.len();
        if count == 0 {
            return Err(FieldError::new("EncodeFramesRequest.frames", "holds no frames").into());
        }
        if count > self.max_frames {
            return Err(FieldError::new(
                "EncodeFramesRequest.frames",
                format!("holds {count} frames; at most {} per call", self.max_frames),
            )
            .into());
        }
        let sources = self.engine.frame_sources();
        let frames = request
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| decode_frame(&format!("EncodeFramesRequest.frames[{i}]"), f, &sources))
            .collect::<Result<Vec<_>, _>>()?;
        let features = self
            .run(move |engine| engine.encode_frames(&frames))
            .await?;
        Ok(Response::new(v1::EncodeFramesReply {
            frames: features
                .iter()
                .map(|f| v1::FrameFeatures {
                    features: Some(encode_f32(&[f.len()], f)),
                })
                .collect(),
        }))
    }

    async fn fuse_window(
        &self,
        request: Request<v1::FuseWindowRequest>,
    ) -> Result<Response<v1::FuseWindowReply>, Status> {
        let request = request.into_inner();
        let manifest = self.engine.manifest();
        cordvip_rpc::check_expected_model(
            "FuseWindowRequest.expected_model_id",
            &request.expected_model_id,
            &manifest.model_id,
        )?;
        let o = &manifest.observation;
        if request.window.len() != o.n_obs_steps {
            return Err(FieldError::new(
                "FuseWindowRequest.window",
                format!(
                    "holds {} frames; this model's window is n_obs_steps = {}",
                    request.window.len(),
                    o.n_obs_steps
                ),
            )
            .into());
        }
        let features = request
            .window
            .iter()
            .enumerate()
            .map(|(i, f)| {
                Tensor::decode_exact(
                    &format!("FuseWindowRequest.window[{i}].features"),
                    f.features.as_ref(),
                    &[o.frame_feature_dim],
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let joint_states = Tensor::decode_exact(
            "FuseWindowRequest.joint_states",
            request.joint_states.as_ref(),
            &[o.n_obs_steps, JOINTS],
        )?;
        let with_contact = request.with_contact_map;
        let (n_obs, object_points) = (o.n_obs_steps, o.object_points);
        let fused = self
            .run(move |engine| engine.fuse_window(&features, &joint_states, with_contact))
            .await?;
        Ok(Response::new(v1::FuseWindowReply {
            condition: Some(encode_f32(&[fused.condition.len()], &fused.condition)),
            contact: fused
                .contact
                .map(|c| encode_f32(&[n_obs, object_points], &c)),
        }))
    }
}
