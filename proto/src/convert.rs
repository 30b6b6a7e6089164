//! Checked conversions between wire messages and domain values.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use crate::JOINT_COUNT;
use crate::v1;

/// A request field that cannot be used, with the reason.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct FieldError {
    /// `Message.field` path, e.g. `HandCloudRequest.joint_positions`.
    pub field: String,
    pub reason: String,
}

impl FieldError {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

impl From<FieldError> for tonic::Status {
    fn from(error: FieldError) -> Self {
        tonic::Status::invalid_argument(error.to_string())
    }
}

/// A decoded float32 tensor: row-major values and their shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub values: Vec<f32>,
}

impl Tensor {
    /// Decodes `array`, checking that the byte count matches the shape and
    /// that every value is finite.
    pub fn decode(field: &str, array: Option<&v1::FloatArray>) -> Result<Self, FieldError> {
        let array = array.ok_or_else(|| FieldError::new(field, "is required"))?;
        let shape: Vec<usize> = array.shape.iter().map(|&d| d as usize).collect();
        if shape.is_empty() {
            return Err(FieldError::new(field, "shape is empty"));
        }
        let count = shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| FieldError::new(field, "shape overflows"))?;
        if count == 0 {
            return Err(FieldError::new(
                field,
                format!("shape {shape:?} holds no values"),
            ));
        }
        let expected_bytes = count
            .checked_mul(4)
            .ok_or_else(|| FieldError::new(field, "shape overflows"))?;
        if array.data.len() != expected_bytes {
            return Err(FieldError::new(
                field,
                format!(
                    "shape {shape:?} needs {expected_bytes} bytes of float32, got {}",
                    array.data.len()
                ),
            ));
        }
        let values: Vec<f32> = array
            .data
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(FieldError::new(
                field,
                format!("value {i} is not finite ({})", values[i]),
            ));
        }
        Ok(Self { shape, values })
    }

    /// Reads a stack of rows of width `width`: shape `[width]` is one row,
    /// `[T, width]` is T rows.
    pub fn decode_rows(
        field: &str,
        array: Option<&v1::FloatArray>,
        width: usize,
    ) -> Result<Self, FieldError> {
        let tensor = Self::decode(field, array)?;
        match tensor.shape.as_slice() {
            [w] if *w == width => Ok(Self {
                shape: vec![1, width],
                values: tensor.values,
            }),
            [_, w] if *w == width => Ok(tensor),
            other => Err(FieldError::new(
                field,
                format!("expected shape [{width}] or [T, {width}], got {other:?}"),
            )),
        }
    }

    /// Reads a stack of point clouds: `[N, 3]` is one frame, `[T, N, 3]`
    /// is T frames.
    pub fn decode_clouds(field: &str, array: Option<&v1::FloatArray>) -> Result<Self, FieldError> {
        let tensor = Self::decode(field, array)?;
        match tensor.shape.as_slice() {
            [n, 3] => Ok(Self {
                shape: vec![1, *n, 3],
                values: tensor.values,
            }),
            [_, _, 3] => Ok(tensor),
            other => Err(FieldError::new(
                field,
                format!("expected shape [N, 3] or [T, N, 3], got {other:?}"),
            )),
        }
    }

    /// Reads a tensor of exactly `dims`, or `dims` under a leading batch of
    /// one, and returns its values.
    pub fn decode_exact(
        field: &str,
        array: Option<&v1::FloatArray>,
        dims: &[usize],
    ) -> Result<Vec<f32>, FieldError> {
        let tensor = Self::decode(field, array)?;
        let shape = tensor.shape.as_slice();
        let unbatched = shape.strip_prefix(&[1]).unwrap_or(shape);
        if shape != dims && unbatched != dims {
            return Err(FieldError::new(
                field,
                format!("expected shape {dims:?} (or [1, ...]) for this model, got {shape:?}"),
            ));
        }
        Ok(tensor.values)
    }

    pub fn encode(&self) -> v1::FloatArray {
        encode_f32(&self.shape, &self.values)
    }
}

/// Packs `values` with `shape` into a wire array.
pub fn encode_f32(shape: &[usize], values: &[f32]) -> v1::FloatArray {
    let mut data = Vec::with_capacity(values.len() * 4);
    for v in values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    v1::FloatArray {
        shape: shape.iter().map(|&d| d as u32).collect(),
        data,
    }
}

/// Quaternions further than this from unit norm are refused rather than
/// silently normalised: they are almost certainly not rotations.
const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Decodes a `parent_from_child` pose.
pub fn decode_pose(field: &str, pose: Option<&v1::Pose>) -> Result<Isometry3<f64>, FieldError> {
    let pose = pose.ok_or_else(|| FieldError::new(field, "is required"))?;
    let t = pose
        .translation_m
        .as_ref()
        .ok_or_else(|| FieldError::new(format!("{field}.translation_m"), "is required"))?;
    let q = pose
        .rotation
        .as_ref()
        .ok_or_else(|| FieldError::new(format!("{field}.rotation"), "is required"))?;
    let all = [t.x, t.y, t.z, q.w, q.x, q.y, q.z];
    if all.iter().any(|v| !v.is_finite()) {
        return Err(FieldError::new(field, "has a non-finite component"));
    }
    let quaternion = Quaternion::new(q.w, q.x, q.y, q.z);
    let norm = quaternion.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(FieldError::new(
            format!("{field}.rotation"),
            format!("is not a unit quaternion (norm {norm})"),
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(t.x, t.y, t.z),
        UnitQuaternion::from_quaternion(quaternion),
    ))
}

pub fn encode_pose(pose: &Isometry3<f64>) -> v1::Pose {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    v1::Pose {
        translation_m: Some(encode_vec3(&t)),
        rotation: Some(v1::Quaternion {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }),
    }
}

pub fn decode_vec3(field: &str, v: Option<&v1::Vec3>) -> Result<Vector3<f64>, FieldError> {
    let v = v.ok_or_else(|| FieldError::new(field, "is required"))?;
    let out = Vector3::new(v.x, v.y, v.z);
    if out.iter().any(|c| !c.is_finite()) {
        return Err(FieldError::new(field, "has a non-finite component"));
    }
    Ok(out)
}

pub fn encode_vec3(v: &Vector3<f64>) -> v1::Vec3 {
    v1::Vec3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// Decodes the 22 joint positions of a joint state.
pub fn decode_joint_positions(
    field: &str,
    state: Option<&v1::JointState>,
) -> Result<[f64; JOINT_COUNT], FieldError> {
    let state = state.ok_or_else(|| FieldError::new(field, "is required"))?;
    let field = format!("{field}.position_rad");
    let positions: [f64; JOINT_COUNT] = state.position_rad.as_slice().try_into().map_err(|_| {
        FieldError::new(
            &field,
            format!(
                "expected {JOINT_COUNT} joints, got {}",
                state.position_rad.len()
            ),
        )
    })?;
    if let Some(i) = positions.iter().position(|v| !v.is_finite()) {
        return Err(FieldError::new(field, format!("joint {i} is not finite")));
    }
    Ok(positions)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tensor_round_trips() {
        let t = Tensor {
            shape: vec![2, 3],
            values: vec![1.0, -2.0, 3.5, 0.0, 1e-7, 8.0],
        };
        assert_eq!(Tensor::decode("x", Some(&t.encode())).unwrap(), t);
    }

    #[test]
    fn tensor_rejects_wrong_byte_count_and_nan() {
        let mut wire = encode_f32(&[2, 2], &[1.0, 2.0, 3.0, 4.0]);
        wire.data.pop();
        let err = Tensor::decode("Req.points", Some(&wire)).unwrap_err();
        assert_eq!(err.field, "Req.points");
        assert!(err.reason.contains("needs 16 bytes"), "{err}");

        let wire = encode_f32(&[2], &[1.0, f32::NAN]);
        let err = Tensor::decode("Req.points", Some(&wire)).unwrap_err();
        assert!(err.reason.contains("value 1 is not finite"), "{err}");

        let err = Tensor::decode("Req.points", None).unwrap_err();
        assert!(err.reason.contains("required"));
    }

    #[test]
    fn rows_and_clouds_accept_one_frame_or_a_stack() {
        let row = encode_f32(&[22], &[0.0; 22]);
        assert_eq!(
            Tensor::decode_rows("q", Some(&row), 22).unwrap().shape,
            [1, 22]
        );
        let err = Tensor::decode_rows("q", Some(&encode_f32(&[21], &[0.0; 21])), 22).unwrap_err();
        assert!(err.reason.contains("[T, 22]"), "{err}");
        let cloud = encode_f32(&[4, 3], &[0.0; 12]);
        assert_eq!(
            Tensor::decode_clouds("p", Some(&cloud)).unwrap().shape,
            [1, 4, 3]
        );
        let err = Tensor::decode_clouds("p", Some(&encode_f32(&[4, 2], &[0.0; 8]))).unwrap_err();
        assert!(err.reason.contains("[N, 3]"));
    }

    #[test]
    fn pose_round_trips_and_rejects_non_rotations() {
        let pose = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.4, 0.5, -0.6));
        let back = decode_pose("p", Some(&encode_pose(&pose))).unwrap();
        assert!((back.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);

        let mut wire = encode_pose(&pose);
        wire.rotation = Some(v1::Quaternion {
            w: 2.0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
        });
        let err = decode_pose("Req.object_in_base", Some(&wire)).unwrap_err();
        assert_eq!(err.field, "Req.object_in_base.rotation");
    }

    #[test]
    fn joint_positions_need_22_finite_values() {
        let mut state = v1::JointState {
            position_rad: vec![0.0; 21],
            velocity_rad_per_sec: vec![],
        };
        let err = decode_joint_positions("Obs.joint_state", Some(&state)).unwrap_err();
        assert!(err.reason.contains("expected 22 joints, got 21"));
        state.position_rad = vec![0.0; 22];
        state.position_rad[5] = f64::INFINITY;
        let err = decode_joint_positions("Obs.joint_state", Some(&state)).unwrap_err();
        assert!(err.reason.contains("joint 5"));
    }
}
