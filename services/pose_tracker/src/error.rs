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
    #[error("unknown session {0:?}: start a track first (StartTrack or IngestPoses)")]
    UnknownSession(String),
    #[error("session {session_id:?} does not track object {object_id:?}")]
    UnknownTrack {
        session_id: String,
        object_id: String,
    },
    /// A configured bound (objects, sessions, tracks) is reached.
    #[error("{0}")]
    Capacity(String),
    #[error("{field}: {error}")]
    Geometry {
        field: String,
        #[source]
        error: GeometryError,
    },
    /// The config or another start-up input is unusable.
    #[error("{0}")]
    Setup(String),
}

impl EngineError {
    pub fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Field(FieldError::new(field, reason))
    }

    /// A geometry error about the input `field`; a bad parameter it names
    /// (`intrinsics.fx`) is appended to the field path.
    pub fn geometry(field: impl Into<String>, error: GeometryError) -> Self {
        let field = field.into();
        match error {
            GeometryError::InvalidParameter { name, reason } => {
                Self::field(format!("{field}.{name}"), reason)
            }
            error => Self::Geometry { field, error },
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
            EngineError::UnknownObject(_)
            | EngineError::UnknownSession(_)
            | EngineError::UnknownTrack { .. } => tonic::Status::not_found(error.to_string()),
            EngineError::Capacity(_) => tonic::Status::resource_exhausted(error.to_string()),
            EngineError::Setup(_) => tonic::Status::failed_precondition(error.to_string()),
        }
    }
}
