//! Conversions from wire messages to `cordvip-geometry` types, for the
//! services that compute on them (feature `geometry`, so that clients of the
//! protocol do not build the geometry stack).

use cordvip_geometry::GeometryError;
use cordvip_geometry::mesh::{MeshFormat, MeshOrPoints, PointSet};
use cordvip_geometry::scene_cloud::{CameraDepth, CameraIntrinsics, OwnedDepth};
use nalgebra::{Point3, Vector3};

use crate::convert::{FieldError, Tensor, decode_pose};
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

/// The depth image of `frame` with its camera: intrinsics present and
/// valid, the image the intrinsics' size, as many bytes as its encoding
/// needs (little-endian), and a uint16 unit.
pub fn camera_depth(field: &str, frame: &v1::RgbdFrame) -> Result<CameraDepth, FieldError> {
    let k = frame
        .intrinsics
        .as_ref()
        .ok_or_else(|| FieldError::new(format!("{field}.intrinsics"), "is required"))?;
    let intrinsics = CameraIntrinsics {
        width: k.width,
        height: k.height,
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
    };
    intrinsics.validate().map_err(|error| match error {
        // The geometry names the value `intrinsics.fx`.
        GeometryError::InvalidParameter { name, reason } => {
            FieldError::new(format!("{field}.{name}"), reason)
        }
        error => FieldError::new(format!("{field}.intrinsics"), error.to_string()),
    })?;
    let camera_in_base = decode_pose(
        &format!("{field}.camera_in_base"),
        frame.camera_in_base.as_ref(),
    )?;
    let depth = frame
        .depth
        .as_ref()
        .ok_or_else(|| FieldError::new(format!("{field}.depth"), "is required"))?;
    if depth.width != intrinsics.width || depth.height != intrinsics.height {
        return Err(FieldError::new(
            format!("{field}.depth"),
            format!(
                "is {}x{} but the intrinsics are for {}x{}",
                depth.width, depth.height, intrinsics.width, intrinsics.height
            ),
        ));
    }
    let needs_bytes = |per_pixel: usize, name: &str| {
        let expected = intrinsics.pixel_count() * per_pixel;
        if depth.data.len() == expected {
            Ok(())
        } else {
            Err(FieldError::new(
                format!("{field}.depth.data"),
                format!(
                    "{name} depth of {}x{} pixels needs {expected} bytes, got {}",
                    depth.width,
                    depth.height,
                    depth.data.len()
                ),
            ))
        }
    };
    let samples = match v1::DepthEncoding::try_from(depth.encoding) {
        Ok(v1::DepthEncoding::Uint16) => {
            needs_bytes(2, "uint16")?;
            if !(depth.uint16_unit_m.is_finite() && depth.uint16_unit_m > 0.0) {
                return Err(FieldError::new(
                    format!("{field}.depth.uint16_unit_m"),
                    "must be > 0 for uint16 depth (0.001 for millimetres)",
                ));
            }
            OwnedDepth::Uint16 {
                data: depth
                    .data
                    .chunks_exact(2)
                    .map(|b| u16::from_le_bytes([b[0], b[1]]))
                    .collect(),
                unit_m: depth.uint16_unit_m,
            }
        }
        Ok(v1::DepthEncoding::Float32M) => {
            needs_bytes(4, "float32")?;
            OwnedDepth::Float32M(
                depth
                    .data
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            )
        }
        _ => {
            return Err(FieldError::new(
                format!("{field}.depth.encoding"),
                format!("must be UINT16 or FLOAT32_M, got {}", depth.encoding),
            ));
        }
    };
    Ok(CameraDepth {
        intrinsics,
        camera_in_base,
        depth: samples,
    })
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

    fn depth_frame(encoding: v1::DepthEncoding, data: Vec<u8>) -> v1::RgbdFrame {
        v1::RgbdFrame {
            intrinsics: Some(v1::CameraIntrinsics {
                width: 2,
                height: 1,
                fx: 100.0,
                fy: 100.0,
                cx: 1.0,
                cy: 0.5,
            }),
            camera_in_base: Some(crate::convert::encode_pose(&nalgebra::Isometry3::identity())),
            depth: Some(v1::DepthImage {
                encoding: encoding as i32,
                width: 2,
                height: 1,
                data,
                uint16_unit_m: 0.001,
            }),
            ..Default::default()
        }
    }

    #[test]
    fn depth_samples_decode_little_endian_in_pixel_order() {
        let frame = depth_frame(
            v1::DepthEncoding::Uint16,
            [500u16, 1200]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        );
        let camera = camera_depth("f", &frame).unwrap();
        let OwnedDepth::Uint16 { data, unit_m } = &camera.depth else {
            panic!("uint16 depth came back as {:?}", camera.depth);
        };
        assert_eq!((data.as_slice(), *unit_m), ([500, 1200].as_slice(), 0.001));
        assert_eq!(camera.depth.pixels().depth_m(1), Some(1.2));

        let frame = depth_frame(
            v1::DepthEncoding::Float32M,
            [0.75f32, f32::NAN]
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect(),
        );
        let camera = camera_depth("f", &frame).unwrap();
        assert_eq!(camera.depth.pixels().depth_m(0), Some(0.75));
        assert_eq!(camera.depth.pixels().depth_m(1), None);
        assert_eq!(camera.intrinsics.width, 2);
    }

    #[test]
    fn bad_depth_frames_name_the_field() {
        let good = || depth_frame(v1::DepthEncoding::Uint16, vec![0; 4]);
        let edit = |change: &dyn Fn(&mut v1::RgbdFrame)| {
            let mut frame = good();
            change(&mut frame);
            frame
        };
        let cases: [(v1::RgbdFrame, &str); 8] = [
            (edit(&|f| f.intrinsics = None), "f.intrinsics"),
            (
                edit(&|f| f.intrinsics.as_mut().unwrap().fy = -1.0),
                "f.intrinsics.fy",
            ),
            (edit(&|f| f.camera_in_base = None), "f.camera_in_base"),
            (edit(&|f| f.depth = None), "f.depth"),
            (edit(&|f| f.depth.as_mut().unwrap().height = 2), "f.depth"),
            (
                edit(&|f| f.depth.as_mut().unwrap().data.push(0)),
                "f.depth.data",
            ),
            (
                edit(&|f| f.depth.as_mut().unwrap().uint16_unit_m = f64::NAN),
                "f.depth.uint16_unit_m",
            ),
            (
                edit(&|f| f.depth.as_mut().unwrap().encoding = 0),
                "f.depth.encoding",
            ),
        ];
        for (frame, field) in cases {
            assert_eq!(camera_depth("f", &frame).unwrap_err().field, field);
        }
        assert!(camera_depth("f", &good()).is_ok());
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
