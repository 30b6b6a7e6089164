//! The tonic implementation: decode and check the request against the
//! manifest, submit it to the batcher, encode the reply. Errors become
//! statuses only here (via `PolicyError`).

use std::sync::Arc;
use std::time::Duration;

use cordvip_bundle::Manifest;
use cordvip_bundle::manifest::JOINTS;
use cordvip_proto::convert::{Tensor, encode_f32};
use cordvip_proto::v1;
use cordvip_proto::v1::policy_service_server::PolicyService;
use tonic::{Request, Response, Status};
use tracing::Instrument;

use crate::batcher::Batcher;
use crate::engine::{PredictInput, seeded_noise};

pub struct PolicyRpc {
    manifest: Arc<Manifest>,
    batcher: Batcher,
    /// Multiplies the noise drawn from a request's seed (`--noise-scale`).
    noise_scale: f32,
}

impl PolicyRpc {
    pub fn new(manifest: Arc<Manifest>, batcher: Batcher, noise_scale: f32) -> Self {
        Self {
            manifest,
            batcher,
            noise_scale,
        }
    }
}

fn timing(stage: &str, duration: Duration) -> v1::StageTiming {
    v1::StageTiming {
        stage: stage.to_owned(),
        duration: prost_types::Duration::try_from(duration).ok(),
        replica: String::new(),
    }
}

#[tonic::async_trait]
impl PolicyService for PolicyRpc {
    async fn model_info(
        &self,
        _: Request<v1::ModelInfoRequest>,
    ) -> Result<Response<v1::ModelInfo>, Status> {
        Ok(Response::new(self.manifest.model_info()))
    }

    async fn predict(
        &self,
        request: Request<v1::PredictRequest>,
    ) -> Result<Response<v1::PredictReply>, Status> {
        let request = request.into_inner();
        let m = &self.manifest;
        cordvip_rpc::check_expected_model(
            "PredictRequest.expected_model_id",
            &request.expected_model_id,
            &m.model_id,
        )?;
        let horizon = m.action.horizon;
        let condition = Tensor::decode_exact(
            "PredictRequest.condition",
            request.condition.as_ref(),
            &[m.condition_dim],
        )?;
        let initial_noise = match request.initial_noise.as_ref() {
            Some(noise) => Tensor::decode_exact(
                "PredictRequest.initial_noise",
                Some(noise),
                &[horizon, JOINTS],
            )?,
            None => {
                let mut noise = seeded_noise(request.noise_seed, horizon * JOINTS);
                noise.iter_mut().for_each(|x| *x *= self.noise_scale);
                noise
            }
        };
        // The caller's session and step, so a trace can be found by them.
        let span = tracing::info_span!(
            "predict",
            session_id = request.session_id.as_str(),
            seq = request.seq
        );
        let prediction = self
            .batcher
            .submit(PredictInput {
                condition,
                initial_noise,
            })
            .instrument(span)
            .await?;
        let count = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        Ok(Response::new(v1::PredictReply {
            action_prediction: Some(encode_f32(&[horizon, JOINTS], &prediction.actions)),
            execute_from: count(m.action.execute_from),
            execute_count: count(m.action.n_action_steps),
            batch_size: count(prediction.batch_size),
            timings: vec![
                timing("policy_queue", prediction.queued),
                timing("policy", prediction.denoise),
            ],
        }))
    }
}
