//! Conversions from wire messages to `cordvip-geometry` types, for the
//! services that compute on them (feature `geometry`, so that clients of the
//! protocol do not build the geometry stack).

use cordvip_geometry::GeometryError;
use cordvip_geometry::mesh::{MeshFormat, MeshOrPoints, PointSet};
use nalgebra::{Point3, Vector3};

use crate::convert::{FieldError, Tensor};
use crate::v1;

/// Why an `ObjectModel` cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ObjectModelError {
    #[error(transparent)]
    Field(#[from] FieldError),
    /// The mesh bytes did not load; `field` is the mesh's path.
    #[error("{field}: {error}")]
    Mesh { field: String, error: GeometryError },
}

/// The model's geometry: a mesh (OBJ, STL or PLY, scaled uniformly; scale 0
/// means 1) or an `[N, 3]` point set in the object's frame.
pub fn object_geometry(
    field: &str,
    model: &v1::ObjectModel,
) -> Result<MeshOrPoints, ObjectModelError> {
    match &model.geometry {
        None => Err(FieldError::new(format!("{field}.geometry"), "needs a mesh or points").into()),
        Some(v1::object_model::Geometry::Mesh(mesh)) => {
            let format = match v1::MeshFormat::try_from(mesh.format) {
                Ok(v1::MeshFormat::Obj) => MeshFormat::Obj,
                Ok(v1::MeshFormat::Stl) => MeshFormat::Stl,
                Ok(v1::MeshFormat::Ply) => MeshFormat::Ply,
                _ => {
                    return Err(FieldError::new(
                        format!("{field}.mesh.format"),
                        "must be OBJ, STL or PLY",
                    )
                    .into());
                }
            };
            let scale = if mesh.scale == 0.0 { 1.0 } else { mesh.scale };
            if !(scale.is_finite() && scale > 0.0) {
                return Err(FieldError::new(
                    format!("{field}.mesh.scale"),
                    "must be finite and > 0",
                )
                .into());
            }
            let mesh_field = format!("{field}.mesh");
            MeshOrPoints::from_bytes(
                &mesh.data,
                format,
                &Vector3::new(scale, scale, scale),
                &mesh_field,
            )
            .map_err(|error| ObjectModelError::Mesh {
                field: mesh_field,
                error,
            })
        }
        Some(v1::object_model::Geometry::Points(points)) => {
            let field = format!("{field}.points");
            let tensor = Tensor::decode(&field, Some(points))?;
            if tensor.shape.len() != 2 || tensor.shape[1] != 3 {
                return Err(FieldError::new(
                    field,
                    format!("expected shape [N, 3], got {:?}", tensor.shape),
                )
                .into());
            }
            Ok(MeshOrPoints::Points(PointSet {
                points: tensor
                    .values
                    .chunks_exact(3)
                    .map(|p| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
                    .collect(),
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mesh_model(format: v1::MeshFormat, data: &[u8], scale: f64) -> v1::ObjectModel {
        v1::ObjectModel {
            geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
                format: format as i32,
                data: data.to_vec(),
                scale,
            })),
            ..Default::default()
        }
    }

    fn field_of(error: ObjectModelError) -> String {
        match error {
            ObjectModelError::Field(e) => e.field,
            ObjectModelError::Mesh { field, .. } => field,
        }
    }

    #[test]
    fn a_point_set_keeps_its_points_in_order() {
        let model = v1::ObjectModel {
            geometry: Some(v1::object_model::Geometry::Points(
                crate::convert::encode_f32(&[2, 3], &[0.0, 0.5, 1.0, -1.0, 2.0, 3.0]),
            )),
            ..Default::default()
        };
        let MeshOrPoints::Points(set) = object_geometry("m", &model).unwrap() else {
            panic!("a point set came back as a mesh");
        };
        assert_eq!(
            set.points,
            [Point3::new(0.0, 0.5, 1.0), Point3::new(-1.0, 2.0, 3.0)]
        );
    }

    #[test]
    fn bad_models_name_the_field() {
        let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
        let cases = [
            (v1::ObjectModel::default(), "m.geometry"),
            (
                mesh_model(v1::MeshFormat::Unspecified, obj, 1.0),
                "m.mesh.format",
            ),
            (mesh_model(v1::MeshFormat::Obj, obj, -2.0), "m.mesh.scale"),
            (
                mesh_model(v1::MeshFormat::Obj, obj, f64::NAN),
                "m.mesh.scale",
            ),
            (
                mesh_model(v1::MeshFormat::Stl, b"not an stl", 1.0),
                "m.mesh",
            ),
        ];
        for (model, field) in cases {
            assert_eq!(field_of(object_geometry("m", &model).unwrap_err()), field);
        }
        let flat = v1::ObjectModel {
            geometry: Some(v1::object_model::Geometry::Points(
                crate::convert::encode_f32(&[6], &[0.0; 6]),
            )),
            ..Default::default()
        };
        assert_eq!(
            field_of(object_geometry("m", &flat).unwrap_err()),
            "m.points"
        );
        assert!(object_geometry("m", &mesh_model(v1::MeshFormat::Obj, obj, 0.0)).is_ok());
    }
}
