//! A CordViP model bundle (docs/model-bundle.md, schema v2): its manifest,
//! validated, and its ONNX graphs, opened with ONNX Runtime and checked
//! against the manifest. Nothing about a model is assumed here: every
//! shape, order, normalizer and scheduler setting comes from the manifest,
//! and a bundle that disagrees with itself is refused at load with a
//! message naming the key, the file or the tensor.
//!
//! - [`manifest`]: the serde types and their validation.
//! - [`normalizer`]: the affine normalizers.
//! - [`runtime`]: finding and loading ONNX Runtime, execution providers.
//! - [`graphs`]: one checked graph, and running it.

pub mod error;
pub mod graphs;
pub mod manifest;
pub mod normalizer;
pub mod runtime;
#[cfg(any(test, feature = "test-support"))]
pub mod testing;

use std::path::{Path, PathBuf};

use cordvip_proto::convert::encode_vec3;
use cordvip_proto::v1;

pub use error::BundleError;
pub use graphs::{Graph, InputData, OutputData};
pub use manifest::{GraphRole, Manifest};
pub use normalizer::Affine;
pub use runtime::{ExecutionProviderKind, RuntimeConfig};

/// A loaded bundle: the manifest and the graphs that were asked for.
#[derive(Debug)]
pub struct Bundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
    /// The ONNX Runtime library in use.
    pub library: PathBuf,
    pub frame_encoder: Option<Graph>,
    pub window_fusion: Option<Graph>,
    pub condition_film: Option<Graph>,
    pub denoiser: Option<Graph>,
}

impl Bundle {
    /// Loads every graph of the bundle in `dir`.
    pub fn load(dir: &Path, config: &RuntimeConfig) -> Result<Self, BundleError> {
        Self::load_graphs(dir, config, &GraphRole::ALL)
    }

    /// Loads the manifest (validating all of it and checking that every
    /// graph file exists) but opens only the graphs in `roles` that the
    /// bundle has: the encoder service needs no denoiser, the policy service
    /// only condition_film and the denoiser.
    pub fn load_graphs(
        dir: &Path,
        config: &RuntimeConfig,
        roles: &[GraphRole],
    ) -> Result<Self, BundleError> {
        let manifest = Manifest::read_dir(dir)?;
        let (environment, library) = runtime::environment(config)?;
        let open = |role: GraphRole| -> Result<Option<Graph>, BundleError> {
            match manifest.graphs.get(role) {
                Some(spec) if roles.contains(&role) => {
                    Graph::open(&environment, config, dir, role, spec).map(Some)
                }
                _ => Ok(None),
            }
        };
        let frame_encoder = open(GraphRole::FrameEncoder)?;
        let window_fusion = open(GraphRole::WindowFusion)?;
        let condition_film = open(GraphRole::ConditionFilm)?;
        let denoiser = open(GraphRole::Denoiser)?;
        tracing::info!(
            dir = %dir.display(),
            model_id = %manifest.model_id,
            method = manifest.method.as_str(),
            "model bundle loaded"
        );
        Ok(Self {
            dir: dir.to_owned(),
            manifest,
            library,
            frame_encoder,
            window_fusion,
            condition_film,
            denoiser,
        })
    }
}

impl Manifest {
    /// What `ModelInfo` reports for this bundle.
    pub fn model_info(&self) -> v1::ModelInfo {
        let o = &self.observation;
        let a = &self.action;
        let n = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        v1::ModelInfo {
            model_id: self.model_id.clone(),
            method: self.method.as_str().to_owned(),
            schema_version: self.schema_version,
            n_obs_steps: n(o.n_obs_steps),
            horizon: n(a.horizon),
            n_action_steps: n(a.n_action_steps),
            hand_points: n(o.hand_points),
            object_points: n(o.object_points),
            hand_sampling_mode: o.hand_sampling_mode.as_str().to_owned(),
            condition_dim: n(self.condition_dim),
            action_dim: n(a.action_dim),
            ddim_steps: n(self.scheduler.num_inference_steps),
            scene_points: n(o.scene_points),
            scene_crop: o.scene_crop.map(|crop| v1::WorkspaceBox {
                min_m: Some(encode_vec3(&crop.min_m.into())),
                max_m: Some(encode_vec3(&crop.max_m.into())),
            }),
            frame_inputs: o
                .frame_inputs
                .iter()
                .map(|i| i.source.as_str().to_owned())
                .collect(),
        }
    }
}

#[cfg(test)]
mod load_tests;
