//! The CordViP wire protocol.
//!
//! `v1` holds the code generated from `proto/cordvip/v1/*.proto`; the
//! [`convert`] module holds the checked conversions between wire messages and
//! domain types. A conversion that fails names the offending field
//! (`HandCloudRequest.joint_positions`) and becomes `INVALID_ARGUMENT`.

pub mod convert;
#[cfg(feature = "geometry")]
pub mod geometry;

#[allow(clippy::all, missing_docs)]
pub mod v1 {
    tonic::include_proto!("cordvip.v1");
}

/// Serialized `FileDescriptorSet` of every CordViP proto, for server
/// reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/cordvip_descriptor.bin"));

/// Length of the joint vector: 16 LEAP Hand motors, then 6 UR5 joints.
pub const JOINT_COUNT: usize = 22;
