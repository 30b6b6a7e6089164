//! Errors of the encoder engine, and their one mapping to gRPC statuses.

use cordvip_bundle::BundleError;
use cordvip_proto::convert::FieldError;

#[derive(Debug, thiserror::Error)]
pub enum EncoderError {
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// Asked for something this bundle's method does not have.
    #[error("{0}")]
    NotInBundle(String),
    #[error("{0}")]
    Setup(String),
}

impl From<EncoderError> for tonic::Status {
    fn from(error: EncoderError) -> Self {
        let message = error.to_string();
        match error {
            EncoderError::Field(_) => tonic::Status::invalid_argument(message),
            EncoderError::NotInBundle(_) | EncoderError::Setup(_) => {
                tonic::Status::failed_precondition(message)
            }
            EncoderError::Bundle(_) => tonic::Status::internal(message),
        }
    }
}
