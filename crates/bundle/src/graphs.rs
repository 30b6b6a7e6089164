//! One ONNX graph of a bundle: opened, checked against its manifest entry
//! (names, element types, fixed dimensions), and run on owned buffers.
//!
//! Runs check what comes back as well: an output whose shape is not the
//! manifest's (with the run's batch size) or that holds a NaN is an error,
//! so the services can index outputs without further checks and never
//! hand a robot a NaN.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use ort::environment::Environment;
use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, ValueType};

use crate::error::BundleError;
use crate::manifest::{DType, Dim, GraphRole, GraphSpec, TensorSpec, format_shape};
use crate::runtime::{RuntimeConfig, open_session};

/// An input buffer, row-major, with its full shape (batch first).
#[derive(Debug, Clone, PartialEq)]
pub enum InputData {
    F32 { shape: Vec<usize>, values: Vec<f32> },
    I64 { shape: Vec<usize>, values: Vec<i64> },
}

/// An output, row-major, with its full shape.
#[derive(Debug, Clone, PartialEq)]
pub struct OutputData {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

pub struct Graph {
    role: GraphRole,
    spec: GraphSpec,
    path: PathBuf,
    session: Session,
}

impl std::fmt::Debug for Graph {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Graph")
            .field("role", &self.role)
            .field("path", &self.path)
            .finish_non_exhaustive()
    }
}

impl Graph {
    /// Opens `dir/spec.file` and refuses it unless its declared inputs and
    /// outputs are exactly the manifest's.
    pub fn open(
        environment: &Environment,
        config: &RuntimeConfig,
        dir: &Path,
        role: GraphRole,
        spec: &GraphSpec,
    ) -> Result<Self, BundleError> {
        let path = dir.join(&spec.file);
        if !path.is_file() {
            return Err(BundleError::MissingGraph {
                graph: role.as_str().to_owned(),
                path,
            });
        }
        let session = open_session(environment, config, role.as_str(), &path)?;
        let declared_inputs: Vec<(String, ValueType)> = session
            .inputs()
            .iter()
            .map(|o| (o.name().to_owned(), o.dtype().clone()))
            .collect();
        let declared_outputs: Vec<(String, ValueType)> = session
            .outputs()
            .iter()
            .map(|o| (o.name().to_owned(), o.dtype().clone()))
            .collect();
        check_declared(role, "input", &spec.inputs, &declared_inputs)?;
        check_declared(role, "output", &spec.outputs, &declared_outputs)?;
        Ok(Self {
            role,
            spec: spec.clone(),
            path,
            session,
        })
    }

    pub fn role(&self) -> GraphRole {
        self.role
    }

    pub fn spec(&self) -> &GraphSpec {
        &self.spec
    }

    /// Runs the graph on `inputs` (by name; every manifest input once) with
    /// batch size `batch`, and returns every output the manifest lists, in
    /// manifest order.
    pub fn run(
        &mut self,
        batch: usize,
        inputs: Vec<(&str, InputData)>,
    ) -> Result<Vec<OutputData>, BundleError> {
        let graph = self.role.as_str();
        if inputs.len() != self.spec.inputs.len() {
            return Err(BundleError::inference(
                graph,
                format!(
                    "given {} inputs, the graph takes {}",
                    inputs.len(),
                    self.spec.inputs.len()
                ),
            ));
        }
        let mut values: Vec<(Cow<'_, str>, SessionInputValue<'_>)> =
            Vec::with_capacity(inputs.len());
        for (name, data) in inputs {
            let spec = self
                .spec
                .inputs
                .iter()
                .find(|s| s.name == name)
                .ok_or_else(|| {
                    BundleError::inference(graph, format!("{name:?} is not an input"))
                })?;
            let (shape, dtype) = match &data {
                InputData::F32 { shape, .. } => (shape, DType::Float32),
                InputData::I64 { shape, .. } => (shape, DType::Int64),
            };
            if dtype != spec.dtype || !shape_matches(&spec.shape, shape, batch) {
                return Err(BundleError::inference(
                    graph,
                    format!(
                        "input {name:?} given as {dtype} {shape:?}, the graph takes {} {} with batch {batch}",
                        spec.dtype,
                        format_shape(&spec.shape)
                    ),
                ));
            }
            let value: SessionInputValue<'_> = match data {
                InputData::F32 { shape, values } => Tensor::from_array((shape, values))
                    .map_err(|e| BundleError::inference(graph, format!("input {name:?}: {e}")))?
                    .into(),
                InputData::I64 { shape, values } => Tensor::from_array((shape, values))
                    .map_err(|e| BundleError::inference(graph, format!("input {name:?}: {e}")))?
                    .into(),
            };
            values.push((Cow::Owned(name.to_owned()), value));
        }
        let outputs = self
            .session
            .run(values)
            .map_err(|e| BundleError::inference(graph, e))?;
        let mut results = Vec::with_capacity(self.spec.outputs.len());
        for spec in &self.spec.outputs {
            let value = outputs.get(&spec.name).ok_or_else(|| {
                BundleError::inference(graph, format!("output {:?} is missing", spec.name))
            })?;
            let (shape, data) = value.try_extract_tensor::<f32>().map_err(|e| {
                BundleError::inference(graph, format!("output {:?}: {e}", spec.name))
            })?;
            let shape: Vec<usize> = shape
                .iter()
                .map(|&d| usize::try_from(d).unwrap_or(usize::MAX))
                .collect();
            if !shape_matches(&spec.shape, &shape, batch) {
                return Err(BundleError::inference(
                    graph,
                    format!(
                        "output {:?} has shape {shape:?}, the manifest says {} with batch {batch}",
                        spec.name,
                        format_shape(&spec.shape)
                    ),
                ));
            }
            if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                return Err(BundleError::inference(
                    graph,
                    format!(
                        "output {:?} value {i} is not finite ({})",
                        spec.name, data[i]
                    ),
                ));
            }
            results.push(OutputData {
                shape,
                values: data.to_vec(),
            });
        }
        Ok(results)
    }
}

fn shape_matches(spec: &[Dim], shape: &[usize], batch: usize) -> bool {
    spec.len() == shape.len()
        && spec.iter().zip(shape).all(|(d, &n)| match d {
            Dim::Batch => n == batch,
            Dim::Fixed(f) => *f == n,
        })
}

fn dtype_name(ty: TensorElementType) -> String {
    match ty {
        TensorElementType::Float32 => "float32".to_owned(),
        TensorElementType::Int64 => "int64".to_owned(),
        other => format!("{other:?}").to_lowercase(),
    }
}

fn ort_dtype(dtype: DType) -> TensorElementType {
    match dtype {
        DType::Float32 => TensorElementType::Float32,
        DType::Int64 => TensorElementType::Int64,
    }
}

/// Compares the graph's declared inputs or outputs with the manifest's:
/// the same set of names, and per tensor the element type, the rank, a
/// symbolic dimension where the manifest says "batch" and the same size
/// everywhere else.
fn check_declared(
    role: GraphRole,
    kind: &str,
    manifest: &[TensorSpec],
    declared: &[(String, ValueType)],
) -> Result<(), BundleError> {
    let graph = role.as_str().to_owned();
    let mismatch = |tensor: &str, expected: String, found: String| BundleError::GraphMismatch {
        graph: graph.clone(),
        tensor: tensor.to_owned(),
        expected,
        found,
    };
    let declared_names: Vec<&str> = declared.iter().map(|(n, _)| n.as_str()).collect();
    for (name, _) in declared {
        if !manifest.iter().any(|s| &s.name == name) {
            return Err(mismatch(
                name,
                format!(
                    "{kind}s {:?}",
                    manifest.iter().map(|s| s.name.as_str()).collect::<Vec<_>>()
                ),
                format!("an extra {kind} {name:?}"),
            ));
        }
    }
    for spec in manifest {
        let Some((_, ty)) = declared.iter().find(|(n, _)| n == &spec.name) else {
            return Err(mismatch(
                &spec.name,
                format!("an {kind} named {:?}", spec.name),
                format!("{kind}s {declared_names:?}"),
            ));
        };
        let ValueType::Tensor {
            ty: element, shape, ..
        } = ty
        else {
            return Err(mismatch(
                &spec.name,
                "a tensor".to_owned(),
                format!("{ty:?}"),
            ));
        };
        if *element != ort_dtype(spec.dtype) {
            return Err(mismatch(
                &spec.name,
                format!("dtype {}", spec.dtype),
                format!("dtype {}", dtype_name(*element)),
            ));
        }
        let found = format!(
            "shape [{}]",
            shape
                .iter()
                .map(|&d| if d < 0 { "?".to_owned() } else { d.to_string() })
                .collect::<Vec<_>>()
                .join(", ")
        );
        let expected = format!("shape {}", format_shape(&spec.shape));
        if shape.len() != spec.shape.len() {
            return Err(mismatch(&spec.name, expected, found));
        }
        for (i, (want, &got)) in spec.shape.iter().zip(shape.iter()).enumerate() {
            let ok = match want {
                // A fixed batch of 1 in the graph would break batching.
                Dim::Batch => got < 0,
                Dim::Fixed(n) => i64::try_from(*n).is_ok_and(|n| n == got),
            };
            if !ok {
                return Err(mismatch(
                    &spec.name,
                    format!("{expected} (dimension {i}: {want})"),
                    format!(
                        "{found} (dimension {i}: {})",
                        if got < 0 {
                            "symbolic".to_owned()
                        } else {
                            got.to_string()
                        }
                    ),
                ));
            }
        }
    }
    Ok(())
}
