//! `manifest.json`, schema version 2 (docs/model-bundle.md), and its checks.
//!
//! Reading happens in three steps so that each refusal says the right thing:
//! the version is read first (a newer bundle is refused as "newer", not as
//! "has unknown keys"), then the structure with `deny_unknown_fields` (an
//! unknown or mistyped key is refused with its path), then the meaning
//! ([`Manifest::validate`]: shapes, lengths and graphs agree with each other).

use std::collections::BTreeSet;
use std::fmt;
use std::path::{Component, Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::BundleError;
use crate::normalizer::Affine;

/// The only `schema_version` this reader implements.
pub const SCHEMA_VERSION: u32 = 2;
pub const MANIFEST_FILE: &str = "manifest.json";

/// The 22-joint contract order (proto `JointIndex`), as the built-in robot
/// description names the joints; a bundle trained on another order would
/// silently scramble joints, so it is refused.
pub use cordvip_geometry::hand_cloud::BUILTIN_JOINT_LAYOUT as JOINT_NAMES;
/// Joint vector length.
pub const JOINTS: usize = JOINT_NAMES.len();
/// x, y, z, qw, qx, qy, qz of the first tracked object.
pub const OBJECT_POSE_DIM: usize = 7;
/// The only symbolic dimension a graph may have.
pub const BATCH_DIM: &str = "batch";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub schema_version: u32,
    pub model_id: String,
    pub method: Method,
    pub preset: String,
    pub created_by: String,
    pub observation: Observation,
    pub action: Action,
    pub condition_dim: usize,
    /// Width of condition_film's output: every U-Net block's FiLM scale and
    /// bias terms that do not depend on the diffusion step.
    pub film_condition_dim: usize,
    pub normalizer: Normalizers,
    pub scheduler: SchedulerConfig,
    pub graphs: Graphs,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Cordvip,
    CordvipNoContact,
    CordvipNoCoordination,
    CordvipNoPretrain,
    Dp3,
    StateDp,
}

impl Method {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cordvip => "cordvip",
            Self::CordvipNoContact => "cordvip_no_contact",
            Self::CordvipNoCoordination => "cordvip_no_coordination",
            Self::CordvipNoPretrain => "cordvip_no_pretrain",
            Self::Dp3 => "dp3",
            Self::StateDp => "state_dp",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandSamplingMode {
    Fps,
    Fixed,
}

impl HandSamplingMode {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Fps => "fps",
            Self::Fixed => "fixed",
        }
    }
}

/// Where an input's values come from, which also names its normalizer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    HandPointCloud,
    ObjectPointCloud,
    ScenePointCloud,
    JointState,
    ObjectPose,
}

impl Source {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::HandPointCloud => "hand_point_cloud",
            Self::ObjectPointCloud => "object_point_cloud",
            Self::ScenePointCloud => "scene_point_cloud",
            Self::JointState => "joint_state",
            Self::ObjectPose => "object_pose",
        }
    }

    /// Clouds are normalized per axis; the others per dimension.
    pub fn is_cloud(self) -> bool {
        matches!(
            self,
            Self::HandPointCloud | Self::ObjectPointCloud | Self::ScenePointCloud
        )
    }
}

/// One input the services build from request data.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputSpec {
    pub name: String,
    pub source: Source,
    /// Per-item shape, without the batch dimension.
    pub shape: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Observation {
    pub n_obs_steps: usize,
    pub joint_names: Vec<String>,
    pub hand_points: usize,
    pub object_points: usize,
    pub scene_points: usize,
    pub hand_sampling_mode: HandSamplingMode,
    /// The box the training scene clouds were cropped to; absent, the
    /// paper's box (what the point-cloud service crops to by default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_crop: Option<SceneCrop>,
    pub frame_inputs: Vec<InputSpec>,
    pub frame_feature_dim: usize,
    pub window_inputs: Vec<InputSpec>,
}

/// An axis-aligned box in the base frame, metres: the manifest's form of
/// the geometry crate's `WorkspaceBox`, which stays free of serde.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneCrop {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl From<SceneCrop> for cordvip_geometry::scene_cloud::WorkspaceBox {
    fn from(crop: SceneCrop) -> Self {
        Self {
            min_m: crop.min_m,
            max_m: crop.max_m,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Action {
    pub horizon: usize,
    pub action_dim: usize,
    pub n_action_steps: usize,
    pub execute_from: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalizers {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_point_cloud: Option<Affine>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_point_cloud: Option<Affine>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_point_cloud: Option<Affine>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_pose: Option<Affine>,
    pub joint_state: Affine,
    pub joint_action: Affine,
}

impl Normalizers {
    /// The normalizer of `source`, when the manifest has one.
    pub fn for_source(&self, source: Source) -> Option<&Affine> {
        match source {
            Source::HandPointCloud => self.hand_point_cloud.as_ref(),
            Source::ObjectPointCloud => self.object_point_cloud.as_ref(),
            Source::ScenePointCloud => self.scene_point_cloud.as_ref(),
            Source::ObjectPose => self.object_pose.as_ref(),
            Source::JointState => Some(&self.joint_state),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedulerKind {
    Ddim,
}

/// diffusers' names for the beta schedules.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BetaSchedule {
    Linear,
    ScaledLinear,
    SquaredcosCapV2,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionType {
    /// The network predicts x0 (CordViP, DP3).
    Sample,
    /// The network predicts the added noise.
    Epsilon,
}

/// What the DDIM update's direction term `sqrt(1 - alpha_prev) * d` uses.
/// The two differ only for prediction_type sample, and a policy must be
/// served with the sampler it was evaluated with, so the bundle states it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DdimDirection {
    /// `d` = the noise implied by the model output and the current sample,
    /// `(x_t - sqrt(alpha_t) * x0) / sqrt(1 - alpha_t)` with x0 unclipped:
    /// the DDIM update as published, and current diffusers.
    PredictedEpsilon,
    /// `d` = the raw model output, whatever it predicts: diffusers up to
    /// 0.11.x, including the 0.11.1 the CordViP and DP3 authors pin.
    ModelOutput,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SchedulerConfig {
    pub kind: SchedulerKind,
    pub num_train_timesteps: usize,
    pub beta_schedule: BetaSchedule,
    pub beta_start: f64,
    pub beta_end: f64,
    pub clip_sample: bool,
    pub clip_sample_range: f64,
    pub set_alpha_to_one: bool,
    pub steps_offset: usize,
    pub prediction_type: PredictionType,
    pub num_inference_steps: usize,
    pub eta: f64,
    pub ddim_direction: DdimDirection,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DType {
    Float32,
    Int64,
}

impl fmt::Display for DType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Float32 => "float32",
            Self::Int64 => "int64",
        })
    }
}

/// A graph dimension: the symbolic batch, or a fixed size.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "DimRepr", into = "DimRepr")]
pub enum Dim {
    Batch,
    Fixed(usize),
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum DimRepr {
    Fixed(usize),
    Symbol(String),
}

impl TryFrom<DimRepr> for Dim {
    type Error = String;
    fn try_from(repr: DimRepr) -> Result<Self, String> {
        match repr {
            DimRepr::Fixed(n) => Ok(Self::Fixed(n)),
            DimRepr::Symbol(s) if s == BATCH_DIM => Ok(Self::Batch),
            DimRepr::Symbol(s) => Err(format!(
                "symbolic dimension {s:?}: only {BATCH_DIM:?} may be symbolic"
            )),
        }
    }
}

impl From<Dim> for DimRepr {
    fn from(dim: Dim) -> Self {
        match dim {
            Dim::Batch => Self::Symbol(BATCH_DIM.to_owned()),
            Dim::Fixed(n) => Self::Fixed(n),
        }
    }
}

impl fmt::Display for Dim {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Batch => write!(f, "{BATCH_DIM:?}"),
            Self::Fixed(n) => write!(f, "{n}"),
        }
    }
}

/// `[batch, d1, d2, ...]` as the manifest writes it.
pub fn batched(dims: &[usize]) -> Vec<Dim> {
    std::iter::once(Dim::Batch)
        .chain(dims.iter().map(|&d| Dim::Fixed(d)))
        .collect()
}

pub(crate) fn format_shape(shape: &[Dim]) -> String {
    let dims: Vec<String> = shape.iter().map(Dim::to_string).collect();
    format!("[{}]", dims.join(", "))
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<Dim>,
    pub dtype: DType,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraphSpec {
    /// File name inside the bundle folder.
    pub file: String,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
}

impl GraphSpec {
    pub fn output(&self, name: &str) -> Option<&TensorSpec> {
        self.outputs.iter().find(|t| t.name == name)
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Graphs {
    /// Absent for methods whose frame features are the normalized object
    /// pose (the state-based baseline).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame_encoder: Option<GraphSpec>,
    pub window_fusion: GraphSpec,
    /// Run once per inference: the condition's FiLM terms, which the
    /// denoiser would otherwise recompute (and stream the weights of) at
    /// every DDIM step.
    pub condition_film: GraphSpec,
    pub denoiser: GraphSpec,
}

/// Which graph of a bundle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GraphRole {
    FrameEncoder,
    WindowFusion,
    ConditionFilm,
    Denoiser,
}

impl GraphRole {
    pub const ALL: [GraphRole; 4] = [
        Self::FrameEncoder,
        Self::WindowFusion,
        Self::ConditionFilm,
        Self::Denoiser,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Self::FrameEncoder => "frame_encoder",
            Self::WindowFusion => "window_fusion",
            Self::ConditionFilm => "condition_film",
            Self::Denoiser => "denoiser",
        }
    }
}

/// Tensor names the services feed and read; fixed by the contract.
pub mod names {
    pub const FRAME_FEATURES: &str = "frame_features";
    pub const CONDITION: &str = "condition";
    pub const FILM_CONDITION: &str = "film_condition";
    pub const CONTACT: &str = "contact";
    pub const SAMPLE: &str = "sample";
    pub const TIMESTEP: &str = "timestep";
    pub const PREDICTION: &str = "prediction";
}

impl Graphs {
    pub fn get(&self, role: GraphRole) -> Option<&GraphSpec> {
        match role {
            GraphRole::FrameEncoder => self.frame_encoder.as_ref(),
            GraphRole::WindowFusion => Some(&self.window_fusion),
            GraphRole::ConditionFilm => Some(&self.condition_film),
            GraphRole::Denoiser => Some(&self.denoiser),
        }
    }
}

impl Manifest {
    /// Reads, parses and validates `dir/manifest.json` and checks that every
    /// graph file it names exists.
    pub fn read_dir(dir: &Path) -> Result<Self, BundleError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|error| BundleError::Io {
            path: path.clone(),
            error,
        })?;
        let manifest = Self::parse(&text, &path)?;
        manifest.check_files(dir)?;
        Ok(manifest)
    }

    /// Parses and validates manifest text; `path` only labels errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, BundleError> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|error| BundleError::Json {
                path: path.to_owned(),
                error,
            })?;
        let refuse = |key: &str, reason: String| BundleError::Manifest {
            path: path.to_owned(),
            key: key.to_owned(),
            reason,
        };
        let object = value
            .as_object()
            .ok_or_else(|| refuse("(root)", "must be a JSON object".into()))?;
        match object.get("schema_version") {
            None => return Err(refuse("schema_version", "is missing".into())),
            Some(v) if v.as_u64() == Some(u64::from(SCHEMA_VERSION)) => {}
            Some(v) => {
                return Err(BundleError::SchemaVersion {
                    path: path.to_owned(),
                    found: v.to_string(),
                    known: SCHEMA_VERSION,
                });
            }
        }
        let manifest: Manifest = serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            refuse(&key, e.into_inner().to_string())
        })?;
        manifest
            .validate()
            .map_err(|(key, reason)| refuse(&key, reason))?;
        Ok(manifest)
    }

    /// The manifest as the bundle writer would write it.
    pub fn to_json(&self) -> String {
        // A derived Serialize of plain data into a String cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// The path of `role`'s graph file, when the bundle has that graph.
    pub fn graph_path(&self, dir: &Path, role: GraphRole) -> Option<PathBuf> {
        self.graphs.get(role).map(|g| dir.join(&g.file))
    }

    fn check_files(&self, dir: &Path) -> Result<(), BundleError> {
        for role in GraphRole::ALL {
            if let Some(path) = self.graph_path(dir, role)
                && !path.is_file()
            {
                return Err(BundleError::MissingGraph {
                    graph: role.as_str().to_owned(),
                    path,
                });
            }
        }
        Ok(())
    }

    /// Semantic checks; the error is `(key, reason)`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let o = &self.observation;
        let a = &self.action;
        let fail = |key: &str, reason: String| Err((key.to_owned(), reason));
        if self.model_id.trim().is_empty() {
            return fail("model_id", "is empty".into());
        }
        if o.n_obs_steps < 1 {
            return fail("observation.n_obs_steps", "must be >= 1".into());
        }
        if o.joint_names.iter().map(String::as_str).ne(JOINT_NAMES) {
            return fail(
                "observation.joint_names",
                format!("must be the 22-joint contract order {JOINT_NAMES:?}"),
            );
        }
        if o.frame_feature_dim < 1 {
            return fail("observation.frame_feature_dim", "must be >= 1".into());
        }
        if let Some(crop) = o.scene_crop {
            if o.scene_points == 0 {
                return fail(
                    "observation.scene_crop",
                    "is set, but the model takes no scene cloud (scene_points 0)".into(),
                );
            }
            let crop: cordvip_geometry::scene_cloud::WorkspaceBox = crop.into();
            if let Err(err) = crop.validate() {
                return fail("observation.scene_crop", err.to_string());
            }
        }
        if a.horizon < 1 {
            return fail("action.horizon", "must be >= 1".into());
        }
        if a.action_dim != JOINTS {
            return fail(
                "action.action_dim",
                format!("must be {JOINTS} (the joint vector), got {}", a.action_dim),
            );
        }
        if a.n_action_steps < 1 {
            return fail("action.n_action_steps", "must be >= 1".into());
        }
        if a.execute_from + a.n_action_steps > a.horizon {
            return fail(
                "action.execute_from",
                format!(
                    "execute_from {} + n_action_steps {} exceeds horizon {}",
                    a.execute_from, a.n_action_steps, a.horizon
                ),
            );
        }
        if self.condition_dim < 1 {
            return fail("condition_dim", "must be >= 1".into());
        }
        if self.film_condition_dim < 1 {
            return fail("film_condition_dim", "must be >= 1".into());
        }
        self.validate_inputs()?;
        self.validate_normalizers()?;
        self.validate_scheduler()?;
        self.validate_graphs()
    }

    fn validate_inputs(&self) -> Result<(), (String, String)> {
        let o = &self.observation;
        let mut names = BTreeSet::new();
        let mut sources = BTreeSet::new();
        for (i, input) in o.frame_inputs.iter().enumerate() {
            let key = format!("observation.frame_inputs[{i}]");
            if !names.insert(input.name.as_str()) {
                return Err((
                    format!("{key}.name"),
                    format!("{:?} appears twice", input.name),
                ));
            }
            if !sources.insert(input.source) {
                return Err((
                    format!("{key}.source"),
                    format!("{} appears twice", input.source.as_str()),
                ));
            }
            let expected = match input.source {
                Source::HandPointCloud => vec![o.hand_points, 3],
                Source::ObjectPointCloud => vec![o.object_points, 3],
                Source::ScenePointCloud => vec![o.scene_points, 3],
                Source::ObjectPose => vec![OBJECT_POSE_DIM],
                Source::JointState => {
                    return Err((
                        format!("{key}.source"),
                        "joint_state is a window input, not a frame input".into(),
                    ));
                }
            };
            if expected.contains(&0) {
                return Err((
                    format!("{key}.source"),
                    format!("{} is used but its point count is 0", input.source.as_str()),
                ));
            }
            if input.shape != expected {
                return Err((
                    format!("{key}.shape"),
                    format!(
                        "{} must be {expected:?} by the observation's point counts, got {:?}",
                        input.source.as_str(),
                        input.shape
                    ),
                ));
            }
        }
        if self.graphs.frame_encoder.is_none() {
            // Without a frame encoder a frame's features are its normalized
            // object pose, so that is all a frame may declare.
            if o.frame_inputs
                .iter()
                .any(|i| i.source != Source::ObjectPose)
            {
                return Err((
                    "observation.frame_inputs".into(),
                    "without graphs.frame_encoder only an object_pose input is possible".into(),
                ));
            }
            if o.frame_feature_dim != OBJECT_POSE_DIM {
                return Err((
                    "observation.frame_feature_dim".into(),
                    format!(
                        "without graphs.frame_encoder the features are the object pose: must be {OBJECT_POSE_DIM}"
                    ),
                ));
            }
            if self.normalizer.object_pose.is_none() {
                return Err((
                    "normalizer.object_pose".into(),
                    "is required without graphs.frame_encoder".into(),
                ));
            }
        } else if o.frame_inputs.is_empty() {
            return Err((
                "observation.frame_inputs".into(),
                "is empty but graphs.frame_encoder exists".into(),
            ));
        }
        if o.window_inputs.len() > 1 {
            return Err((
                "observation.window_inputs".into(),
                format!(
                    "holds {} inputs; a window carries joint states only",
                    o.window_inputs.len()
                ),
            ));
        }
        for (i, input) in o.window_inputs.iter().enumerate() {
            let key = format!("observation.window_inputs[{i}]");
            if input.source != Source::JointState {
                return Err((
                    format!("{key}.source"),
                    format!(
                        "must be joint_state, got {} (clouds are frame inputs)",
                        input.source.as_str()
                    ),
                ));
            }
            if input.name == names::FRAME_FEATURES {
                return Err((
                    format!("{key}.name"),
                    format!("{:?} is the features input", names::FRAME_FEATURES),
                ));
            }
            let expected = vec![o.n_obs_steps, JOINTS];
            if input.shape != expected {
                return Err((
                    format!("{key}.shape"),
                    format!(
                        "must be [n_obs_steps, 22] = {expected:?}, got {:?}",
                        input.shape
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_normalizers(&self) -> Result<(), (String, String)> {
        let n = &self.normalizer;
        let entries = [
            (
                Source::HandPointCloud.as_str(),
                n.hand_point_cloud.as_ref(),
                3,
            ),
            (
                Source::ObjectPointCloud.as_str(),
                n.object_point_cloud.as_ref(),
                3,
            ),
            (
                Source::ScenePointCloud.as_str(),
                n.scene_point_cloud.as_ref(),
                3,
            ),
            (
                Source::ObjectPose.as_str(),
                n.object_pose.as_ref(),
                OBJECT_POSE_DIM,
            ),
            (Source::JointState.as_str(), Some(&n.joint_state), JOINTS),
            ("joint_action", Some(&n.joint_action), JOINTS),
        ];
        for (name, affine, len) in entries {
            if let Some(affine) = affine {
                affine
                    .check(len)
                    .map_err(|(field, reason)| (format!("normalizer.{name}.{field}"), reason))?;
            }
        }
        let used = self
            .observation
            .frame_inputs
            .iter()
            .chain(&self.observation.window_inputs);
        for input in used {
            if n.for_source(input.source).is_none() {
                return Err((
                    format!("normalizer.{}", input.source.as_str()),
                    format!("is missing but input {:?} needs it", input.name),
                ));
            }
        }
        Ok(())
    }

    fn validate_scheduler(&self) -> Result<(), (String, String)> {
        let s = &self.scheduler;
        let fail = |key: &str, reason: String| Err((format!("scheduler.{key}"), reason));
        if s.num_train_timesteps < 1 {
            return fail("num_train_timesteps", "must be >= 1".into());
        }
        if s.num_inference_steps < 1 || s.num_inference_steps > s.num_train_timesteps {
            return fail(
                "num_inference_steps",
                format!(
                    "must be in 1..={} (num_train_timesteps), got {}",
                    s.num_train_timesteps, s.num_inference_steps
                ),
            );
        }
        if s.eta != 0.0 {
            return fail(
                "eta",
                format!(
                    "only eta 0 (deterministic DDIM, the authors' setting) is implemented, got {}",
                    s.eta
                ),
            );
        }
        if !(s.clip_sample_range.is_finite() && s.clip_sample_range > 0.0) {
            return fail("clip_sample_range", "must be finite and > 0".into());
        }
        if s.beta_schedule != BetaSchedule::SquaredcosCapV2 {
            for (key, beta) in [("beta_start", s.beta_start), ("beta_end", s.beta_end)] {
                if !(beta.is_finite() && beta > 0.0 && beta < 1.0) {
                    return fail(key, format!("must be in (0, 1), got {beta}"));
                }
            }
        }
        // The largest timestep the loop visits must exist in training.
        let step_ratio = s.num_train_timesteps / s.num_inference_steps;
        let largest = (s.num_inference_steps - 1) * step_ratio + s.steps_offset;
        if largest >= s.num_train_timesteps {
            return fail(
                "steps_offset",
                format!(
                    "timestep {largest} would exceed num_train_timesteps {}",
                    s.num_train_timesteps
                ),
            );
        }
        Ok(())
    }

    fn validate_graphs(&self) -> Result<(), (String, String)> {
        let o = &self.observation;
        let a = &self.action;
        let f32_ = DType::Float32;
        if let Some(encoder) = &self.graphs.frame_encoder {
            let inputs: Vec<TensorSpec> = o
                .frame_inputs
                .iter()
                .map(|i| spec(&i.name, batched(&i.shape), f32_))
                .collect();
            let outputs = [spec(
                names::FRAME_FEATURES,
                batched(&[o.frame_feature_dim]),
                f32_,
            )];
            check_graph("frame_encoder", encoder, &inputs, &outputs, &[])?;
        }
        let mut fusion_inputs = vec![spec(
            names::FRAME_FEATURES,
            batched(&[o.n_obs_steps, o.frame_feature_dim]),
            f32_,
        )];
        fusion_inputs.extend(
            o.window_inputs
                .iter()
                .map(|i| spec(&i.name, batched(&i.shape), f32_)),
        );
        let condition = spec(names::CONDITION, batched(&[self.condition_dim]), f32_);
        let contact = spec(
            names::CONTACT,
            batched(&[o.n_obs_steps, o.object_points]),
            f32_,
        );
        if self.graphs.window_fusion.output(names::CONTACT).is_some() && o.object_points == 0 {
            return Err((
                "graphs.window_fusion.outputs".into(),
                "has a contact output but observation.object_points is 0".into(),
            ));
        }
        check_graph(
            "window_fusion",
            &self.graphs.window_fusion,
            &fusion_inputs,
            std::slice::from_ref(&condition),
            &[contact],
        )?;
        let film = spec(
            names::FILM_CONDITION,
            batched(&[self.film_condition_dim]),
            f32_,
        );
        check_graph(
            "condition_film",
            &self.graphs.condition_film,
            &[condition],
            std::slice::from_ref(&film),
            &[],
        )?;
        let action = batched(&[a.horizon, a.action_dim]);
        let denoiser_inputs = [
            spec(names::SAMPLE, action.clone(), f32_),
            spec(names::TIMESTEP, vec![Dim::Batch], DType::Int64),
            film,
        ];
        check_graph(
            "denoiser",
            &self.graphs.denoiser,
            &denoiser_inputs,
            &[spec(names::PREDICTION, action, f32_)],
            &[],
        )
    }

    /// Whether window_fusion predicts contact maps.
    pub fn has_contact(&self) -> bool {
        self.graphs.window_fusion.output(names::CONTACT).is_some()
    }
}

fn spec(name: &str, shape: Vec<Dim>, dtype: DType) -> TensorSpec {
    TensorSpec {
        name: name.to_owned(),
        shape,
        dtype,
    }
}

/// The manifest's graph table must restate what the observation/action
/// sections imply, in the same order: the services trust both.
fn check_graph(
    role: &str,
    graph: &GraphSpec,
    inputs: &[TensorSpec],
    required_outputs: &[TensorSpec],
    optional_outputs: &[TensorSpec],
) -> Result<(), (String, String)> {
    let key = format!("graphs.{role}");
    check_file_name(&graph.file).map_err(|reason| (format!("{key}.file"), reason))?;
    let names: Vec<&str> = graph.inputs.iter().map(|t| t.name.as_str()).collect();
    let expected: Vec<&str> = inputs.iter().map(|t| t.name.as_str()).collect();
    if names != expected {
        return Err((
            format!("{key}.inputs"),
            format!("must be {expected:?} in this order, got {names:?}"),
        ));
    }
    for (i, (got, want)) in graph.inputs.iter().zip(inputs).enumerate() {
        check_tensor(&format!("{key}.inputs[{i}]"), got, want)?;
    }
    for want in required_outputs {
        if graph.output(&want.name).is_none() {
            return Err((
                format!("{key}.outputs"),
                format!("has no {:?} output", want.name),
            ));
        }
    }
    for (i, got) in graph.outputs.iter().enumerate() {
        let okey = format!("{key}.outputs[{i}]");
        let want = required_outputs
            .iter()
            .chain(optional_outputs)
            .find(|w| w.name == got.name)
            .ok_or_else(|| {
                (
                    format!("{okey}.name"),
                    format!("{:?} is not an output of {role}", got.name),
                )
            })?;
        check_tensor(&okey, got, want)?;
    }
    let mut seen = BTreeSet::new();
    for got in &graph.outputs {
        if !seen.insert(got.name.as_str()) {
            return Err((
                format!("{key}.outputs"),
                format!("{:?} appears twice", got.name),
            ));
        }
    }
    Ok(())
}

fn check_tensor(key: &str, got: &TensorSpec, want: &TensorSpec) -> Result<(), (String, String)> {
    if got.dtype != want.dtype {
        return Err((
            format!("{key}.dtype"),
            format!("{} must be {}, got {}", want.name, want.dtype, got.dtype),
        ));
    }
    if got.shape != want.shape {
        return Err((
            format!("{key}.shape"),
            format!(
                "{} must be {} (from the observation/action sections), got {}",
                want.name,
                format_shape(&want.shape),
                format_shape(&got.shape)
            ),
        ));
    }
    Ok(())
}

/// Graph files live inside the bundle folder: no absolute paths, no `..`.
fn check_file_name(file: &str) -> Result<(), String> {
    let path = Path::new(file);
    if file.is_empty() {
        return Err("is empty".into());
    }
    if !path.components().all(|c| matches!(c, Component::Normal(_))) {
        return Err(format!("{file:?} must be a path inside the bundle folder"));
    }
    Ok(())
}
