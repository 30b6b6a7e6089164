//! Triangle meshes (and bare point sets) loaded from OBJ, STL and PLY.
//!
//! Every loader takes a per-axis scale, because URDF `<mesh scale="…">` scales
//! the file's coordinates before the element's origin places them. Every error
//! is a [`GeometryError::Mesh`] naming the file (or the label given for bytes),
//! so a robot description that points at a broken file says which one.

use std::io::{BufReader, Cursor};
use std::path::Path;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::GeometryError;

/// A triangle soup with shared vertices. Coordinates are metres in the mesh's
/// own frame; triangles are counter-clockwise seen from outside when the
/// source file follows that convention (it is not checked).
#[derive(Debug, Clone, PartialEq)]
pub struct TriangleMesh {
    pub vertices: Vec<Point3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

/// Points without faces, as object models scanned as point clouds come.
#[derive(Debug, Clone, PartialEq)]
pub struct PointSet {
    pub points: Vec<Point3<f64>>,
}

/// What a geometry file held: a surface, or only points.
#[derive(Debug, Clone, PartialEq)]
pub enum MeshOrPoints {
    Mesh(TriangleMesh),
    Points(PointSet),
}

/// The file formats the loaders understand.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    Obj,
    Stl,
    Ply,
}

impl MeshFormat {
    /// The format named by the path's extension (case-insensitive), or `None`
    /// for an extension none of the loaders reads.
    pub fn from_path_extension(path: &Path) -> Option<Self> {
        let extension = path.extension()?.to_str()?.to_ascii_lowercase();
        match extension.as_str() {
            "obj" => Some(Self::Obj),
            "stl" => Some(Self::Stl),
            "ply" => Some(Self::Ply),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Obj => "obj",
            Self::Stl => "stl",
            Self::Ply => "ply",
        }
    }
}

/// The scale that leaves a file's coordinates as they are.
pub fn unit_scale() -> Vector3<f64> {
    Vector3::new(1.0, 1.0, 1.0)
}

fn mesh_error(label: &str, reason: impl Into<String>) -> GeometryError {
    GeometryError::Mesh {
        path: label.to_owned(),
        reason: reason.into(),
    }
}

impl MeshOrPoints {
    /// Loads a geometry file whose format is given by its extension. A file
    /// with vertices but no faces (a PLY point cloud) comes back as
    /// [`MeshOrPoints::Points`].
    pub fn from_file(path: &Path, scale: &Vector3<f64>) -> Result<Self, GeometryError> {
        let label = path.display().to_string();
        let format = MeshFormat::from_path_extension(path).ok_or_else(|| {
            mesh_error(
                &label,
                "unknown mesh format (expected extension .obj, .stl or .ply)",
            )
        })?;
        let bytes =
            std::fs::read(path).map_err(|e| mesh_error(&label, format!("cannot read: {e}")))?;
        Self::from_bytes(&bytes, format, scale, &label)
    }

    /// Loads geometry from in-memory file contents; `label` names the data in
    /// errors (a path, an asset name).
    pub fn from_bytes(
        bytes: &[u8],
        format: MeshFormat,
        scale: &Vector3<f64>,
        label: &str,
    ) -> Result<Self, GeometryError> {
        check_scale(scale, label)?;
        let raw = match format {
            MeshFormat::Obj => parse_obj(bytes, label)?,
            MeshFormat::Stl => parse_stl(bytes, label)?,
            MeshFormat::Ply => parse_ply(bytes, label)?,
        };
        raw.finish(scale, label)
    }

    pub fn num_points(&self) -> usize {
        match self {
            Self::Mesh(mesh) => mesh.vertices.len(),
            Self::Points(points) => points.points.len(),
        }
    }
}

impl TriangleMesh {
    /// Loads a surface mesh; a file without triangles is an error.
    pub fn from_file(path: &Path, scale: &Vector3<f64>) -> Result<Self, GeometryError> {
        let label = path.display().to_string();
        require_mesh(MeshOrPoints::from_file(path, scale)?, &label)
    }

    /// Loads a surface mesh from in-memory file contents; `label` names the
    /// data in errors.
    pub fn from_bytes(
        bytes: &[u8],
        format: MeshFormat,
        scale: &Vector3<f64>,
        label: &str,
    ) -> Result<Self, GeometryError> {
        require_mesh(
            MeshOrPoints::from_bytes(bytes, format, scale, label)?,
            label,
        )
    }

    /// Builds a mesh from parts, checking that every index is in range and
    /// every coordinate finite; `label` names the mesh in errors.
    pub fn new(
        vertices: Vec<Point3<f64>>,
        triangles: Vec<[u32; 3]>,
        label: &str,
    ) -> Result<Self, GeometryError> {
        check_finite(&vertices, label)?;
        check_indices(&triangles, vertices.len(), label)?;
        if triangles.is_empty() {
            return Err(mesh_error(label, "no triangles"));
        }
        Ok(Self {
            vertices,
            triangles,
        })
    }

    /// The three corners of triangle `index`, or `None` when the index (or
    /// one of its vertex indices) is out of range.
    pub fn triangle_corners(&self, index: usize) -> Option<[Point3<f64>; 3]> {
        let [a, b, c] = *self.triangles.get(index)?;
        Some([
            *self.vertices.get(a as usize)?,
            *self.vertices.get(b as usize)?,
            *self.vertices.get(c as usize)?,
        ])
    }

    /// Area of each triangle, m², in triangle order (0 for a triangle whose
    /// indices are out of range, which [`TriangleMesh::new`] rules out).
    pub fn triangle_areas_m2(&self) -> Vec<f64> {
        (0..self.triangles.len())
            .map(|i| {
                self.triangle_corners(i)
                    .map_or(0.0, |[a, b, c]| triangle_area_m2(&a, &b, &c))
            })
            .collect()
    }

    /// Total surface area, m².
    pub fn area(&self) -> f64 {
        self.triangle_areas_m2().iter().sum()
    }

    /// Area-weighted centroid of the surface (not of the enclosed volume), or
    /// `None` when the surface has no area.
    pub fn surface_centroid(&self) -> Option<Point3<f64>> {
        let mut total_area_m2 = 0.0;
        let mut weighted = Vector3::zeros();
        for i in 0..self.triangles.len() {
            if let Some([a, b, c]) = self.triangle_corners(i) {
                let area_m2 = triangle_area_m2(&a, &b, &c);
                total_area_m2 += area_m2;
                weighted += (a.coords + b.coords + c.coords) * (area_m2 / 3.0);
            }
        }
        (total_area_m2 > 0.0).then(|| Point3::from(weighted / total_area_m2))
    }

    /// The same surface with every vertex moved by `new_from_old`.
    pub fn transformed(&self, new_from_old: &Isometry3<f64>) -> Self {
        Self {
            vertices: self.vertices.iter().map(|v| new_from_old * v).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// Axis-aligned bounds `(min, max)`, or `None` for a mesh without vertices.
    pub fn bounds(&self) -> Option<(Point3<f64>, Point3<f64>)> {
        let first = *self.vertices.first()?;
        Some(
            self.vertices
                .iter()
                .fold((first, first), |(lo, hi), v| (lo.inf(v), hi.sup(v))),
        )
    }
}

pub(crate) fn triangle_area_m2(a: &Point3<f64>, b: &Point3<f64>, c: &Point3<f64>) -> f64 {
    0.5 * (b - a).cross(&(c - a)).norm()
}

fn require_mesh(geometry: MeshOrPoints, label: &str) -> Result<TriangleMesh, GeometryError> {
    match geometry {
        MeshOrPoints::Mesh(mesh) => Ok(mesh),
        MeshOrPoints::Points(_) => Err(mesh_error(
            label,
            "no triangles (the file holds only points)",
        )),
    }
}

fn check_scale(scale: &Vector3<f64>, label: &str) -> Result<(), GeometryError> {
    if scale.iter().any(|s| !s.is_finite() || *s == 0.0) {
        return Err(mesh_error(
            label,
            format!(
                "scale ({} {} {}) must be finite and non-zero on every axis",
                scale.x, scale.y, scale.z
            ),
        ));
    }
    Ok(())
}

fn check_finite(vertices: &[Point3<f64>], label: &str) -> Result<(), GeometryError> {
    match vertices
        .iter()
        .position(|v| v.iter().any(|c| !c.is_finite()))
    {
        Some(index) => Err(mesh_error(
            label,
            format!("vertex {index} has a non-finite coordinate"),
        )),
        None => Ok(()),
    }
}

fn check_indices(
    triangles: &[[u32; 3]],
    num_vertices: usize,
    label: &str,
) -> Result<(), GeometryError> {
    for (face, triangle) in triangles.iter().enumerate() {
        if let Some(&bad) = triangle.iter().find(|&&i| i as usize >= num_vertices) {
            return Err(mesh_error(
                label,
                format!(
                    "triangle {face} uses vertex index {bad}, but there are {num_vertices} vertices"
                ),
            ));
        }
    }
    Ok(())
}

/// What a parser found, before scaling and checks shared by all formats.
struct RawGeometry {
    vertices: Vec<Point3<f64>>,
    triangles: Vec<[u32; 3]>,
}

impl RawGeometry {
    fn finish(mut self, scale: &Vector3<f64>, label: &str) -> Result<MeshOrPoints, GeometryError> {
        check_finite(&self.vertices, label)?;
        check_indices(&self.triangles, self.vertices.len(), label)?;
        for v in &mut self.vertices {
            v.coords.component_mul_assign(scale);
        }
        // A mirroring scale turns counter-clockwise triangles clockwise; swap
        // two corners so that normals computed from the winding still point out.
        if scale.x * scale.y * scale.z < 0.0 {
            for t in &mut self.triangles {
                t.swap(1, 2);
            }
        }
        if !self.triangles.is_empty() {
            return Ok(MeshOrPoints::Mesh(TriangleMesh {
                vertices: self.vertices,
                triangles: self.triangles,
            }));
        }
        if self.vertices.is_empty() {
            return Err(mesh_error(label, "no triangles and no vertices"));
        }
        Ok(MeshOrPoints::Points(PointSet {
            points: self.vertices,
        }))
    }
}

fn parse_obj(bytes: &[u8], label: &str) -> Result<RawGeometry, GeometryError> {
    // tobj adds option fields with its `merging`/`reordering` features, which
    // another crate in the build may switch on; the update covers them.
    #[allow(clippy::needless_update)]
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let mut reader = BufReader::new(Cursor::new(bytes));
    // Materials only colour the surface; the loader is told none exist so
    // that an `mtllib` line never makes it open other files.
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| mesh_error(label, format!("OBJ parse error: {e}")))?;

    let mut raw = RawGeometry {
        vertices: Vec::new(),
        triangles: Vec::new(),
    };
    for model in &models {
        let mesh = &model.mesh;
        let offset = u32::try_from(raw.vertices.len())
            .map_err(|_| mesh_error(label, "more than 2^32 vertices"))?;
        let num_model_vertices = mesh.positions.len() / 3;
        raw.vertices.extend(
            mesh.positions
                .chunks_exact(3)
                .map(|p| Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))),
        );
        for (face, corners) in mesh.indices.chunks_exact(3).enumerate() {
            let mut triangle = [0u32; 3];
            for (slot, &index) in triangle.iter_mut().zip(corners) {
                if index as usize >= num_model_vertices {
                    return Err(mesh_error(
                        label,
                        format!(
                            "object {:?} face {face} uses vertex index {index}, but it has {num_model_vertices} vertices",
                            model.name
                        ),
                    ));
                }
                *slot = offset
                    .checked_add(index)
                    .ok_or_else(|| mesh_error(label, "more than 2^32 vertices"))?;
            }
            raw.triangles.push(triangle);
        }
    }
    Ok(raw)
}

fn parse_stl(bytes: &[u8], label: &str) -> Result<RawGeometry, GeometryError> {
    let mut cursor = Cursor::new(bytes);
    let stl = stl_io::read_stl(&mut cursor)
        .map_err(|e| mesh_error(label, format!("STL parse error: {e}")))?;
    let vertices = stl
        .vertices
        .iter()
        .map(|v| {
            let [x, y, z] = v.0;
            Point3::new(f64::from(x), f64::from(y), f64::from(z))
        })
        .collect();
    let mut triangles = Vec::with_capacity(stl.faces.len());
    for (face, indexed) in stl.faces.iter().enumerate() {
        let mut triangle = [0u32; 3];
        for (slot, &index) in triangle.iter_mut().zip(&indexed.vertices) {
            *slot = u32::try_from(index).map_err(|_| {
                mesh_error(
                    label,
                    format!("triangle {face} vertex index {index} too large"),
                )
            })?;
        }
        triangles.push(triangle);
    }
    Ok(RawGeometry {
        vertices,
        triangles,
    })
}

fn parse_ply(bytes: &[u8], label: &str) -> Result<RawGeometry, GeometryError> {
    use ply_rs_bw::parser::Parser;
    use ply_rs_bw::ply::{DefaultElement, Property};

    let mut cursor = Cursor::new(bytes);
    let ply = Parser::<DefaultElement>::new()
        .read_ply(&mut cursor)
        .map_err(|e| mesh_error(label, format!("PLY parse error: {e}")))?;

    let vertex_elements = ply
        .payload
        .get("vertex")
        .ok_or_else(|| mesh_error(label, "PLY has no `vertex` element"))?;
    let mut vertices = Vec::with_capacity(vertex_elements.len());
    for (index, element) in vertex_elements.iter().enumerate() {
        let mut xyz = [0.0f64; 3];
        for (value, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
            *value = match element.get(name) {
                Some(Property::Float(v)) => f64::from(*v),
                Some(Property::Double(v)) => *v,
                Some(other) => {
                    return Err(mesh_error(
                        label,
                        format!(
                            "vertex {index} property {name} has type {other:?}, expected float or double"
                        ),
                    ));
                }
                None => {
                    return Err(mesh_error(
                        label,
                        format!("vertex {index} has no property {name}"),
                    ));
                }
            };
        }
        vertices.push(Point3::new(xyz[0], xyz[1], xyz[2]));
    }

    let mut triangles = Vec::new();
    for (face, element) in ply.payload.get("face").into_iter().flatten().enumerate() {
        let property = element
            .get("vertex_indices")
            .or_else(|| element.get("vertex_index"))
            .ok_or_else(|| {
                mesh_error(
                    label,
                    format!("face {face} has no vertex_indices or vertex_index list"),
                )
            })?;
        let polygon = ply_index_list(property).ok_or_else(|| {
            mesh_error(
                label,
                format!("face {face} vertex list is not a list of integers"),
            )
        })?;
        let polygon: Vec<u32> = polygon
            .into_iter()
            .map(|i| {
                u32::try_from(i)
                    .map_err(|_| mesh_error(label, format!("face {face} has vertex index {i}")))
            })
            .collect::<Result<_, _>>()?;
        // A convex polygon splits into a fan around its first corner; PLY
        // exporters write convex faces (quads at most, in practice).
        if let Some((&first, rest)) = polygon.split_first() {
            for pair in rest.windows(2) {
                triangles.push([first, pair[0], pair[1]]);
            }
        }
    }
    Ok(RawGeometry {
        vertices,
        triangles,
    })
}

fn ply_index_list(property: &ply_rs_bw::ply::Property) -> Option<Vec<i64>> {
    use ply_rs_bw::ply::Property;
    Some(match property {
        Property::ListChar(v) => v.iter().map(|&i| i64::from(i)).collect(),
        Property::ListUChar(v) => v.iter().map(|&i| i64::from(i)).collect(),
        Property::ListShort(v) => v.iter().map(|&i| i64::from(i)).collect(),
        Property::ListUShort(v) => v.iter().map(|&i| i64::from(i)).collect(),
        Property::ListInt(v) => v.iter().map(|&i| i64::from(i)).collect(),
        Property::ListUInt(v) => v.iter().map(|&i| i64::from(i)).collect(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str = "\
# unit cube made of quads, two objects to check merging
o bottom_half
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f 1 4 3 2
f 5 6 7 8
f 1 2 6 5
o top_half
f 2 3 7 6
f 3 4 8 7
f 4 1 5 8
";

    fn cube_obj() -> TriangleMesh {
        TriangleMesh::from_bytes(
            CUBE_OBJ.as_bytes(),
            MeshFormat::Obj,
            &unit_scale(),
            "cube.obj",
        )
        .unwrap()
    }

    #[test]
    fn obj_quads_are_triangulated_and_objects_merged() {
        let mesh = cube_obj();
        assert_eq!(mesh.triangles.len(), 12);
        assert!((mesh.area() - 6.0).abs() < 1e-12);
        let centroid = mesh.surface_centroid().unwrap();
        assert!((centroid - Point3::new(0.5, 0.5, 0.5)).norm() < 1e-12);
    }

    #[test]
    fn scale_is_per_axis_and_mirroring_keeps_outward_winding() {
        let plain = cube_obj();
        let scale = Vector3::new(2.0, -3.0, 0.5);
        let scaled =
            TriangleMesh::from_bytes(CUBE_OBJ.as_bytes(), MeshFormat::Obj, &scale, "cube.obj")
                .unwrap();
        // Faces: 2 of 2×3, 2 of 3×0.5, 2 of 2×0.5.
        assert!((scaled.area() - (12.0 + 3.0 + 2.0)).abs() < 1e-12);
        let centroid_of = |m: &TriangleMesh| m.surface_centroid().unwrap();
        // Outward normals: signed volume (divergence theorem) stays positive.
        let signed_volume = |m: &TriangleMesh| -> f64 {
            (0..m.triangles.len())
                .map(|i| {
                    let [a, b, c] = m.triangle_corners(i).unwrap();
                    a.coords.dot(&b.coords.cross(&c.coords)) / 6.0
                })
                .sum()
        };
        assert!(signed_volume(&plain) > 0.0);
        assert!((signed_volume(&scaled) - 3.0).abs() < 1e-12);
        assert!((centroid_of(&scaled) - Point3::new(1.0, -1.5, 0.25)).norm() < 1e-12);
    }

    #[test]
    fn stl_ascii_and_binary_load() {
        let ascii = "solid t
facet normal 0 0 1
outer loop
vertex 0 0 0
vertex 1 0 0
vertex 0 1 0
endloop
endfacet
facet normal 0 0 1
outer loop
vertex 1 0 0
vertex 1 1 0
vertex 0 1 0
endloop
endfacet
endsolid t
";
        let mesh =
            TriangleMesh::from_bytes(ascii.as_bytes(), MeshFormat::Stl, &unit_scale(), "a.stl")
                .unwrap();
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(
            mesh.vertices.len(),
            4,
            "STL vertices are merged by position"
        );
        assert!((mesh.area() - 1.0).abs() < 1e-6);

        let triangles: Vec<stl_io::Triangle> = (0..2)
            .map(|i| {
                let z = i as f32;
                stl_io::Triangle {
                    normal: stl_io::Normal::new([0.0, 0.0, 1.0]),
                    vertices: [
                        stl_io::Vertex::new([0.0, 0.0, z]),
                        stl_io::Vertex::new([2.0, 0.0, z]),
                        stl_io::Vertex::new([0.0, 2.0, z]),
                    ],
                }
            })
            .collect();
        let mut binary = Vec::new();
        stl_io::write_stl(&mut binary, triangles.iter()).unwrap();
        let mesh =
            TriangleMesh::from_bytes(&binary, MeshFormat::Stl, &unit_scale(), "b.stl").unwrap();
        assert_eq!(mesh.triangles.len(), 2);
        assert!((mesh.area() - 4.0).abs() < 1e-6);
    }

    #[test]
    fn ply_polygons_fan_and_both_index_names() {
        for (index_name, scalar) in [("vertex_indices", "float"), ("vertex_index", "double")] {
            let ply = format!(
                "ply
format ascii 1.0
element vertex 5
property {scalar} x
property {scalar} y
property {scalar} z
element face 2
property list uchar int {index_name}
end_header
0 0 0
1 0 0
1 1 0
0 1 0
0 0 1
4 0 1 2 3
3 0 1 4
"
            );
            let mesh =
                TriangleMesh::from_bytes(ply.as_bytes(), MeshFormat::Ply, &unit_scale(), "q.ply")
                    .unwrap();
            assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]]);
            assert!((mesh.area() - 1.5).abs() < 1e-12);
        }
    }

    #[test]
    fn ply_without_faces_is_a_point_set() {
        let ply = "ply
format ascii 1.0
element vertex 3
property float x
property float y
property float z
end_header
0 0 0
1 0 0
0 2 0
";
        let scale = Vector3::new(1.0, 1.0, 2.0);
        let geometry =
            MeshOrPoints::from_bytes(ply.as_bytes(), MeshFormat::Ply, &scale, "p.ply").unwrap();
        match geometry {
            MeshOrPoints::Points(points) => assert_eq!(points.points.len(), 3),
            MeshOrPoints::Mesh(_) => panic!("expected points"),
        }
        let err =
            TriangleMesh::from_bytes(ply.as_bytes(), MeshFormat::Ply, &scale, "p.ply").unwrap_err();
        assert!(
            matches!(err, GeometryError::Mesh { ref path, .. } if path == "p.ply"),
            "{err}"
        );
    }

    #[test]
    fn bad_inputs_name_the_file() {
        let out_of_range = "ply
format ascii 1.0
element vertex 3
property float x
property float y
property float z
element face 1
property list uchar int vertex_indices
end_header
0 0 0
1 0 0
0 1 0
3 0 1 7
";
        let err = TriangleMesh::from_bytes(
            out_of_range.as_bytes(),
            MeshFormat::Ply,
            &unit_scale(),
            "bad.ply",
        )
        .unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("bad.ply") && text.contains("index 7"),
            "{text}"
        );

        let err = TriangleMesh::from_bytes(
            b"v 0 0 0\nf 1 2 3\n",
            MeshFormat::Obj,
            &unit_scale(),
            "bad.obj",
        )
        .unwrap_err();
        assert!(err.to_string().contains("bad.obj"), "{err}");

        let err =
            TriangleMesh::from_bytes(b"not an stl", MeshFormat::Stl, &unit_scale(), "bad.stl")
                .unwrap_err();
        assert!(err.to_string().contains("bad.stl"), "{err}");

        let err =
            TriangleMesh::from_bytes(b"# empty\n", MeshFormat::Obj, &unit_scale(), "empty.obj")
                .unwrap_err();
        assert!(err.to_string().contains("empty.obj"), "{err}");

        let missing = Path::new("no/such/dir/part.stl");
        let err = TriangleMesh::from_file(missing, &unit_scale()).unwrap_err();
        assert!(
            matches!(&err, GeometryError::Mesh { path, .. } if path.contains("part.stl")),
            "{err}"
        );

        let err = TriangleMesh::from_file(Path::new("x.dae"), &unit_scale()).unwrap_err();
        assert!(err.to_string().contains("x.dae"), "{err}");

        let err = TriangleMesh::from_bytes(
            CUBE_OBJ.as_bytes(),
            MeshFormat::Obj,
            &Vector3::new(1.0, 0.0, 1.0),
            "cube.obj",
        )
        .unwrap_err();
        assert!(err.to_string().contains("scale"), "{err}");

        assert!(TriangleMesh::new(vec![Point3::origin()], vec![[0, 0, 1]], "m").is_err());
        assert!(
            TriangleMesh::new(
                vec![Point3::new(f64::NAN, 0.0, 0.0); 3],
                vec![[0, 1, 2]],
                "m"
            )
            .is_err()
        );
    }

    #[test]
    fn transformed_moves_vertices_and_centroid() {
        let mesh = cube_obj();
        let pose = Isometry3::new(Vector3::new(1.0, 2.0, 3.0), Vector3::new(0.0, 0.0, 0.3));
        let moved = mesh.transformed(&pose);
        let expected = pose * mesh.surface_centroid().unwrap();
        assert!((moved.surface_centroid().unwrap() - expected).norm() < 1e-12);
        assert!((moved.area() - mesh.area()).abs() < 1e-12);
        assert_eq!(
            MeshFormat::from_path_extension(Path::new("a/b.OBJ")),
            Some(MeshFormat::Obj)
        );
        assert_eq!(MeshFormat::from_path_extension(Path::new("a/b")), None);
    }
}
