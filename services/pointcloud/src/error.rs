//! Errors of the engine, and their one mapping to gRPC statuses.

use cordvip_geometry::GeometryError;
use cordvip_proto::convert::FieldError;
use cordvip_proto::geometry::ObjectModelError;

#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// A request field that cannot be used.
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error("unknown object {0:?}: register it first (RegisterObject)")]
    UnknownObject(String),
    #[error("{field}: {error}")]
    Geometry {
        field: String,
        #[source]
        error: GeometryError,
    },
    /// The robot description or another start-up input is unusable.
    #[error("{0}")]
    Setup(String),
}

impl EngineError {
    pub fn geometry(field: impl Into<String>, error: GeometryError) -> Self {
        Self::Geometry {
            field: field.into(),
            error,
        }
    }
}

impl From<ObjectModelError> for EngineError {
    fn from(error: ObjectModelError) -> Self {
        match error {
            ObjectModelError::Field(error) => error.into(),
            ObjectModelError::Mesh { field, error } => Self::geometry(field, error),
        }
    }
}

impl From<EngineError> for tonic::Status {
    fn from(error: EngineError) -> Self {
        match &error {
            EngineError::Field(_) | EngineError::Geometry { .. } => {
                tonic::Status::invalid_argument(error.to_string())
            }
            EngineError::UnknownObject(_) => tonic::Status::not_found(error.to_string()),
            EngineError::Setup(_) => tonic::Status::failed_precondition(error.to_string()),
        }
    }
}
