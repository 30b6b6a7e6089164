//! Test support (feature `test-support`): tiny but real ONNX graphs and
//! whole bundles written from Rust, so the loader, the services and the
//! end-to-end tests run without the Python exporter.
//!
//! The graphs are small closed-form functions, with Rust references here,
//! so tests can check numbers and not only shapes:
//! - frame_encoder: `tanh(concat(mean(hand), mean(object)) @ W)`
//! - window_fusion: `condition = concat(flatten(features), flatten(joint_states))`,
//!   `contact = sigmoid(mean(features, last axis) * ramp)`
//! - condition_film: `film_condition = [mean(condition)]`
//! - denoiser: `tanh(0.5 * sample + film_condition + 0.01 * timestep)`, so
//!   the two compose to [`reference_denoiser`] of the condition
//!
//! The ONNX messages are the few fields of onnx.proto (proto2) these graphs
//! need, declared with prost under their onnx.proto field numbers.

use std::path::Path;

use prost::Message;

use crate::manifest::{
    Action, BetaSchedule, DType, DdimDirection, Dim, GraphSpec, Graphs, HandSamplingMode,
    InputSpec, JOINT_NAMES, JOINTS, Manifest, Method, Normalizers, OBJECT_POSE_DIM, Observation,
    PredictionType, SCHEMA_VERSION, SchedulerConfig, SchedulerKind, Source, TensorSpec, batched,
    names,
};
use crate::normalizer::Affine;

/// The few onnx.proto messages the tiny graphs use.
pub mod onnx {
    use crate::manifest::{DType, Dim};

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ModelProto {
        #[prost(int64, tag = "1")]
        pub ir_version: i64,
        #[prost(string, tag = "2")]
        pub producer_name: String,
        #[prost(message, optional, tag = "7")]
        pub graph: Option<GraphProto>,
        #[prost(message, repeated, tag = "8")]
        pub opset_import: Vec<OperatorSetIdProto>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct OperatorSetIdProto {
        #[prost(string, tag = "1")]
        pub domain: String,
        #[prost(int64, tag = "2")]
        pub version: i64,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct GraphProto {
        #[prost(message, repeated, tag = "1")]
        pub node: Vec<NodeProto>,
        #[prost(string, tag = "2")]
        pub name: String,
        #[prost(message, repeated, tag = "5")]
        pub initializer: Vec<TensorProto>,
        #[prost(message, repeated, tag = "11")]
        pub input: Vec<ValueInfoProto>,
        #[prost(message, repeated, tag = "12")]
        pub output: Vec<ValueInfoProto>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct NodeProto {
        #[prost(string, repeated, tag = "1")]
        pub input: Vec<String>,
        #[prost(string, repeated, tag = "2")]
        pub output: Vec<String>,
        #[prost(string, tag = "3")]
        pub name: String,
        #[prost(string, tag = "4")]
        pub op_type: String,
        #[prost(message, repeated, tag = "5")]
        pub attribute: Vec<AttributeProto>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct AttributeProto {
        #[prost(string, tag = "1")]
        pub name: String,
        #[prost(int64, optional, tag = "3")]
        pub i: Option<i64>,
        #[prost(int64, repeated, tag = "8")]
        pub ints: Vec<i64>,
        /// AttributeType: INT = 2, INTS = 7.
        #[prost(int32, tag = "20")]
        pub r#type: i32,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorProto {
        #[prost(int64, repeated, tag = "1")]
        pub dims: Vec<i64>,
        /// DataType: FLOAT = 1, INT64 = 7.
        #[prost(int32, tag = "2")]
        pub data_type: i32,
        #[prost(float, repeated, tag = "4")]
        pub float_data: Vec<f32>,
        #[prost(int64, repeated, tag = "7")]
        pub int64_data: Vec<i64>,
        #[prost(string, tag = "8")]
        pub name: String,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct ValueInfoProto {
        #[prost(string, tag = "1")]
        pub name: String,
        #[prost(message, optional, tag = "2")]
        pub r#type: Option<TypeProto>,
    }

    /// `TypeProto` with only its `tensor_type` member of the oneof.
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TypeProto {
        #[prost(message, optional, tag = "1")]
        pub tensor_type: Option<TensorTypeProto>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorTypeProto {
        #[prost(int32, tag = "1")]
        pub elem_type: i32,
        #[prost(message, optional, tag = "2")]
        pub shape: Option<TensorShapeProto>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct TensorShapeProto {
        #[prost(message, repeated, tag = "1")]
        pub dim: Vec<Dimension>,
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Dimension {
        #[prost(int64, optional, tag = "1")]
        pub dim_value: Option<i64>,
        #[prost(string, optional, tag = "2")]
        pub dim_param: Option<String>,
    }

    pub const FLOAT: i32 = 1;
    pub const INT64: i32 = 7;

    fn elem(dtype: DType) -> i32 {
        match dtype {
            DType::Float32 => FLOAT,
            DType::Int64 => INT64,
        }
    }

    /// A graph input or output.
    pub fn value_info(name: &str, dtype: DType, shape: &[Dim]) -> ValueInfoProto {
        let dim = shape
            .iter()
            .map(|d| match d {
                Dim::Batch => Dimension {
                    dim_value: None,
                    dim_param: Some("batch".into()),
                },
                Dim::Fixed(n) => Dimension {
                    dim_value: Some(*n as i64),
                    dim_param: None,
                },
            })
            .collect();
        ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto {
                tensor_type: Some(TensorTypeProto {
                    elem_type: elem(dtype),
                    shape: Some(TensorShapeProto { dim }),
                }),
            }),
        }
    }

    pub fn f32_tensor(name: &str, dims: &[i64], values: Vec<f32>) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: FLOAT,
            float_data: values,
            int64_data: vec![],
            name: name.into(),
        }
    }

    pub fn i64_tensor(name: &str, dims: &[i64], values: Vec<i64>) -> TensorProto {
        TensorProto {
            dims: dims.to_vec(),
            data_type: INT64,
            float_data: vec![],
            int64_data: values,
            name: name.into(),
        }
    }

    pub fn int(name: &str, value: i64) -> AttributeProto {
        AttributeProto {
            name: name.into(),
            i: Some(value),
            ints: vec![],
            r#type: 2,
        }
    }

    pub fn ints(name: &str, values: &[i64]) -> AttributeProto {
        AttributeProto {
            name: name.into(),
            i: None,
            ints: values.to_vec(),
            r#type: 7,
        }
    }

    pub fn node(
        op: &str,
        inputs: &[&str],
        output: &str,
        attribute: Vec<AttributeProto>,
    ) -> NodeProto {
        NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![output.to_owned()],
            name: format!("{op}_{output}"),
            op_type: op.into(),
            attribute,
        }
    }

    /// An ONNX model (IR 8, opset 17) with one graph.
    pub fn model(
        name: &str,
        node: Vec<NodeProto>,
        input: Vec<ValueInfoProto>,
        output: Vec<ValueInfoProto>,
        initializer: Vec<TensorProto>,
    ) -> ModelProto {
        ModelProto {
            ir_version: 8,
            producer_name: "cordvip-bundle tests".into(),
            graph: Some(GraphProto {
                node,
                name: name.into(),
                initializer,
                input,
                output,
            }),
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
        }
    }
}

/// The sizes of a tiny bundle.
#[derive(Debug, Clone, PartialEq)]
pub struct TinySpec {
    pub method: Method,
    pub n_obs_steps: usize,
    pub hand_points: usize,
    pub object_points: usize,
    /// Width of the frame encoder's output (7 without a frame encoder).
    pub frame_feature_dim: usize,
    pub horizon: usize,
    pub n_action_steps: usize,
    pub execute_from: usize,
    pub with_contact: bool,
    /// `false` makes a state-based bundle: no frame_encoder, features are
    /// the normalized object pose.
    pub with_frame_encoder: bool,
    pub prediction_type: PredictionType,
}

impl Default for TinySpec {
    fn default() -> Self {
        Self {
            method: Method::Cordvip,
            n_obs_steps: 2,
            hand_points: 16,
            object_points: 12,
            frame_feature_dim: 8,
            horizon: 8,
            n_action_steps: 4,
            execute_from: 1,
            with_contact: true,
            with_frame_encoder: true,
            prediction_type: PredictionType::Sample,
        }
    }
}

impl TinySpec {
    /// The state-based baseline's layout.
    pub fn state_based() -> Self {
        Self {
            method: Method::StateDp,
            hand_points: 0,
            object_points: 0,
            frame_feature_dim: OBJECT_POSE_DIM,
            with_contact: false,
            with_frame_encoder: false,
            ..Self::default()
        }
    }

    pub fn condition_dim(&self) -> usize {
        self.n_obs_steps * (self.frame_feature_dim + JOINTS)
    }

    /// The frame encoder's weight, `[6, F]` row-major.
    pub fn encoder_weight(&self) -> Vec<f32> {
        (0..6 * self.frame_feature_dim)
            .map(|k| ((k % 7) as f32 - 3.0) * 0.1)
            .collect()
    }

    fn contact_ramp(&self) -> Vec<f32> {
        (0..self.object_points)
            .map(|j| (j as f32 + 1.0) / self.object_points as f32)
            .collect()
    }

    /// The manifest describing graphs of this spec.
    pub fn manifest(&self) -> Manifest {
        let f32_ = DType::Float32;
        let t = |name: &str, shape: Vec<Dim>, dtype| TensorSpec {
            name: name.into(),
            shape,
            dtype,
        };
        let frame_inputs = if self.with_frame_encoder {
            vec![
                InputSpec {
                    name: "hand_points".into(),
                    source: Source::HandPointCloud,
                    shape: vec![self.hand_points, 3],
                },
                InputSpec {
                    name: "object_points".into(),
                    source: Source::ObjectPointCloud,
                    shape: vec![self.object_points, 3],
                },
            ]
        } else {
            vec![InputSpec {
                name: "object_pose".into(),
                source: Source::ObjectPose,
                shape: vec![OBJECT_POSE_DIM],
            }]
        };
        let frame_encoder = self.with_frame_encoder.then(|| GraphSpec {
            file: "frame_encoder.onnx".into(),
            inputs: frame_inputs
                .iter()
                .map(|i| t(&i.name, batched(&i.shape), f32_))
                .collect(),
            outputs: vec![t(
                names::FRAME_FEATURES,
                batched(&[self.frame_feature_dim]),
                f32_,
            )],
        });
        let mut fusion_outputs = vec![t(names::CONDITION, batched(&[self.condition_dim()]), f32_)];
        if self.with_contact {
            fusion_outputs.push(t(
                names::CONTACT,
                batched(&[self.n_obs_steps, self.object_points]),
                f32_,
            ));
        }
        let action = batched(&[self.horizon, JOINTS]);
        let cloud = |scale: f32, offset: f32| Affine {
            scale: vec![scale; 3],
            offset: vec![offset, -offset, 0.0],
        };
        Manifest {
            schema_version: SCHEMA_VERSION,
            model_id: "tiny-test-0001".into(),
            method: self.method,
            preset: "custom".into(),
            created_by: "cordvip-bundle testing".into(),
            observation: Observation {
                n_obs_steps: self.n_obs_steps,
                joint_names: JOINT_NAMES.iter().map(|s| (*s).to_owned()).collect(),
                hand_points: self.hand_points,
                object_points: self.object_points,
                scene_points: 0,
                hand_sampling_mode: HandSamplingMode::Fps,
                scene_crop: None,
                frame_inputs,
                frame_feature_dim: self.frame_feature_dim,
                window_inputs: vec![InputSpec {
                    name: "joint_states".into(),
                    source: Source::JointState,
                    shape: vec![self.n_obs_steps, JOINTS],
                }],
            },
            action: Action {
                horizon: self.horizon,
                action_dim: JOINTS,
                n_action_steps: self.n_action_steps,
                execute_from: self.execute_from,
            },
            condition_dim: self.condition_dim(),
            film_condition_dim: 1,
            normalizer: Normalizers {
                hand_point_cloud: self.with_frame_encoder.then(|| cloud(2.0, 0.1)),
                object_point_cloud: self.with_frame_encoder.then(|| cloud(4.0, -0.2)),
                scene_point_cloud: None,
                object_pose: (!self.with_frame_encoder).then(|| Affine {
                    scale: vec![2.0, 2.0, 2.0, 1.0, 1.0, 1.0, 1.0],
                    offset: vec![-0.5, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0],
                }),
                joint_state: Affine {
                    scale: (0..JOINTS).map(|i| 0.5 + 0.01 * i as f32).collect(),
                    offset: vec![0.1; JOINTS],
                },
                joint_action: Affine {
                    scale: (0..JOINTS).map(|i| 0.25 + 0.02 * i as f32).collect(),
                    offset: (0..JOINTS).map(|i| -0.05 * i as f32).collect(),
                },
            },
            scheduler: SchedulerConfig {
                kind: SchedulerKind::Ddim,
                num_train_timesteps: 100,
                beta_schedule: BetaSchedule::SquaredcosCapV2,
                beta_start: 0.0001,
                beta_end: 0.02,
                clip_sample: true,
                clip_sample_range: 1.0,
                set_alpha_to_one: true,
                steps_offset: 0,
                prediction_type: self.prediction_type,
                num_inference_steps: 10,
                eta: 0.0,
                ddim_direction: DdimDirection::PredictedEpsilon,
            },
            graphs: Graphs {
                frame_encoder,
                window_fusion: GraphSpec {
                    file: "window_fusion.onnx".into(),
                    inputs: vec![
                        t(
                            names::FRAME_FEATURES,
                            batched(&[self.n_obs_steps, self.frame_feature_dim]),
                            f32_,
                        ),
                        t("joint_states", batched(&[self.n_obs_steps, JOINTS]), f32_),
                    ],
                    outputs: fusion_outputs,
                },
                condition_film: GraphSpec {
                    file: "condition_film.onnx".into(),
                    inputs: vec![t(names::CONDITION, batched(&[self.condition_dim()]), f32_)],
                    outputs: vec![t(names::FILM_CONDITION, batched(&[1]), f32_)],
                },
                denoiser: GraphSpec {
                    file: "denoiser.onnx".into(),
                    inputs: vec![
                        t(names::SAMPLE, action.clone(), f32_),
                        t(names::TIMESTEP, vec![Dim::Batch], DType::Int64),
                        t(names::FILM_CONDITION, batched(&[1]), f32_),
                    ],
                    outputs: vec![t(names::PREDICTION, action, f32_)],
                },
            },
        }
    }

    /// Writes this spec's graphs (not the manifest) into `dir`.
    pub fn write_graphs(&self, dir: &Path) -> std::io::Result<()> {
        use onnx::{f32_tensor, i64_tensor, int, ints, model, node, value_info};
        let f32_ = DType::Float32;
        std::fs::create_dir_all(dir)?;
        let write =
            |file: &str, m: onnx::ModelProto| std::fs::write(dir.join(file), m.encode_to_vec());
        if self.with_frame_encoder {
            let f = self.frame_feature_dim as i64;
            write(
                "frame_encoder.onnx",
                model(
                    "frame_encoder",
                    vec![
                        node(
                            "ReduceMean",
                            &["hand_points"],
                            "hand_mean",
                            vec![ints("axes", &[1]), int("keepdims", 0)],
                        ),
                        node(
                            "ReduceMean",
                            &["object_points"],
                            "object_mean",
                            vec![ints("axes", &[1]), int("keepdims", 0)],
                        ),
                        node(
                            "Concat",
                            &["hand_mean", "object_mean"],
                            "means",
                            vec![int("axis", 1)],
                        ),
                        node("MatMul", &["means", "weight"], "projected", vec![]),
                        node("Tanh", &["projected"], names::FRAME_FEATURES, vec![]),
                    ],
                    vec![
                        value_info("hand_points", f32_, &batched(&[self.hand_points, 3])),
                        value_info("object_points", f32_, &batched(&[self.object_points, 3])),
                    ],
                    vec![value_info(
                        names::FRAME_FEATURES,
                        f32_,
                        &batched(&[self.frame_feature_dim]),
                    )],
                    vec![f32_tensor("weight", &[6, f], self.encoder_weight())],
                ),
            )?;
        }
        let mut fusion_nodes = vec![
            node(
                "Flatten",
                &[names::FRAME_FEATURES],
                "flat_features",
                vec![int("axis", 1)],
            ),
            node(
                "Flatten",
                &["joint_states"],
                "flat_joints",
                vec![int("axis", 1)],
            ),
            node(
                "Concat",
                &["flat_features", "flat_joints"],
                names::CONDITION,
                vec![int("axis", 1)],
            ),
        ];
        let mut fusion_outputs = vec![value_info(
            names::CONDITION,
            f32_,
            &batched(&[self.condition_dim()]),
        )];
        let mut fusion_init = vec![];
        if self.with_contact {
            fusion_nodes.extend([
                node(
                    "ReduceMean",
                    &[names::FRAME_FEATURES],
                    "feature_mean",
                    vec![ints("axes", &[2]), int("keepdims", 1)],
                ),
                node("Mul", &["feature_mean", "ramp"], "contact_logits", vec![]),
                node("Sigmoid", &["contact_logits"], names::CONTACT, vec![]),
            ]);
            fusion_outputs.push(value_info(
                names::CONTACT,
                f32_,
                &batched(&[self.n_obs_steps, self.object_points]),
            ));
            fusion_init.push(f32_tensor(
                "ramp",
                &[1, 1, self.object_points as i64],
                self.contact_ramp(),
            ));
        }
        write(
            "window_fusion.onnx",
            model(
                "window_fusion",
                fusion_nodes,
                vec![
                    value_info(
                        names::FRAME_FEATURES,
                        f32_,
                        &batched(&[self.n_obs_steps, self.frame_feature_dim]),
                    ),
                    value_info("joint_states", f32_, &batched(&[self.n_obs_steps, JOINTS])),
                ],
                fusion_outputs,
                fusion_init,
            ),
        )?;
        write(
            "condition_film.onnx",
            model(
                "condition_film",
                vec![node(
                    "ReduceMean",
                    &[names::CONDITION],
                    names::FILM_CONDITION,
                    vec![ints("axes", &[1]), int("keepdims", 1)],
                )],
                vec![value_info(
                    names::CONDITION,
                    f32_,
                    &batched(&[self.condition_dim()]),
                )],
                vec![value_info(names::FILM_CONDITION, f32_, &batched(&[1]))],
                vec![],
            ),
        )?;
        let action = batched(&[self.horizon, JOINTS]);
        write(
            "denoiser.onnx",
            model(
                "denoiser",
                vec![
                    node(
                        "Reshape",
                        &[names::FILM_CONDITION, "to_b11"],
                        "cond_b11",
                        vec![],
                    ),
                    node(
                        "Cast",
                        &[names::TIMESTEP],
                        "t_float",
                        vec![int("to", onnx::FLOAT.into())],
                    ),
                    node("Reshape", &["t_float", "to_b11"], "t_b11", vec![]),
                    node("Mul", &[names::SAMPLE, "half"], "half_sample", vec![]),
                    node("Mul", &["t_b11", "t_gain"], "t_term", vec![]),
                    node("Add", &["half_sample", "cond_b11"], "partial", vec![]),
                    node("Add", &["partial", "t_term"], "pre", vec![]),
                    node("Tanh", &["pre"], names::PREDICTION, vec![]),
                ],
                vec![
                    value_info(names::SAMPLE, f32_, &action),
                    value_info(names::TIMESTEP, DType::Int64, &[Dim::Batch]),
                    value_info(names::FILM_CONDITION, f32_, &batched(&[1])),
                ],
                vec![value_info(names::PREDICTION, f32_, &action)],
                vec![
                    i64_tensor("to_b11", &[3], vec![-1, 1, 1]),
                    f32_tensor("half", &[], vec![0.5]),
                    f32_tensor("t_gain", &[], vec![0.01]),
                ],
            ),
        )
    }

    /// Writes graphs and manifest: a complete bundle in `dir`.
    pub fn write_bundle(&self, dir: &Path) -> std::io::Result<Manifest> {
        self.write_graphs(dir)?;
        let manifest = self.manifest();
        write_manifest(dir, &manifest)?;
        Ok(manifest)
    }

    /// frame_encoder's function on normalized clouds of one frame.
    pub fn reference_frame_features(&self, hand: &[f32], object: &[f32]) -> Vec<f32> {
        let mean = |points: &[f32]| {
            let n = (points.len() / 3) as f32;
            let mut m = [0.0f32; 3];
            for p in points.chunks_exact(3) {
                for k in 0..3 {
                    m[k] += p[k];
                }
            }
            m.map(|v| v / n)
        };
        let means: Vec<f32> = mean(hand).into_iter().chain(mean(object)).collect();
        let w = self.encoder_weight();
        let f = self.frame_feature_dim;
        (0..f)
            .map(|j| (0..6).map(|i| means[i] * w[i * f + j]).sum::<f32>().tanh())
            .collect()
    }

    /// window_fusion's contact output for one window's features.
    pub fn reference_contact(&self, features: &[f32]) -> Vec<f32> {
        let ramp = self.contact_ramp();
        features
            .chunks_exact(self.frame_feature_dim)
            .flat_map(|frame| {
                let mean = frame.iter().sum::<f32>() / frame.len() as f32;
                ramp.iter()
                    .map(move |r| 1.0 / (1.0 + (-(mean * r)).exp()))
                    .collect::<Vec<_>>()
            })
            .collect()
    }
}

/// condition_film then the denoiser, for one item.
pub fn reference_denoiser(sample: &[f32], timestep: i64, condition: &[f32]) -> Vec<f32> {
    let c = condition.iter().sum::<f32>() / condition.len() as f32;
    sample
        .iter()
        .map(|x| (x * 0.5 + c + timestep as f32 * 0.01).tanh())
        .collect()
}

pub fn write_manifest(dir: &Path, manifest: &Manifest) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    std::fs::write(dir.join(crate::manifest::MANIFEST_FILE), manifest.to_json())
}

/// Set (CI does) to make a missing ONNX Runtime library fail the tests
/// that need it instead of skipping them.
pub const REQUIRE_ORT_ENV: &str = "CORDVIP_REQUIRE_ORT";

/// The ONNX Runtime library for tests, when one can be found (the same
/// search the services do); tests that need it skip with this message
/// otherwise.
pub fn runtime_or_skip() -> Option<crate::RuntimeConfig> {
    match crate::runtime::locate_library(None) {
        Ok(path) => Some(crate::RuntimeConfig {
            dylib: Some(path),
            intra_op_threads: 1,
            ..crate::RuntimeConfig::default()
        }),
        Err(e) if std::env::var_os(REQUIRE_ORT_ENV).is_some() => {
            panic!("{REQUIRE_ORT_ENV} is set but {e}")
        }
        Err(e) => {
            eprintln!(
                "SKIPPED: no ONNX Runtime library ({e}); set {REQUIRE_ORT_ENV}=1 to fail instead"
            );
            None
        }
    }
}
