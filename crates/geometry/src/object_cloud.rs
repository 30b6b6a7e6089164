//! Object model clouds, placed by tracked poses.
//!
//! As the authors do it: one sampling pass on the object's model, then every
//! frame moves that same cloud rigidly by the object's pose, so point `i` is
//! the same spot on the object in every frame. Two-object tasks concatenate
//! a budget per object (824 for the moving object, 200 for the static one).
//!
//! Frames: a model is recentred on its own centre (a mesh's area-weighted
//! surface centroid, a point model's mean); [`ObjectModel::source_from_centre`]
//! keeps the offset, so a pose of the file's own frame (what a tracker such
//! as FoundationPose reports) converts with
//! [`ObjectModel::base_from_centre`].

use std::path::Path;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::farthest_point_sampling::farthest_point_sampling;
use crate::mesh::{MeshOrPoints, TriangleMesh};
use crate::normals::estimate_normals;
use crate::surface_sampling::sample_triangle_mesh;
use crate::{GeometryError, Point};

/// Neighbours used to estimate a point model's normals: the authors' 30-NN
/// PCA for contact maps.
pub const POINT_MODEL_NORMAL_NEIGHBOURS: usize = crate::normals::DEFAULT_NORMAL_NEIGHBORS;

/// The authors' budgets for two-object tasks: moving object, static object.
pub const TWO_OBJECT_POINT_BUDGETS: [usize; 2] = [824, 200];

/// An object model in its centred frame.
#[derive(Debug, Clone, PartialEq)]
pub enum ObjectGeometry {
    Mesh(TriangleMesh),
    Points(Vec<Point3<f64>>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct ObjectModel {
    geometry: ObjectGeometry,
    source_from_centre: Isometry3<f64>,
}

/// A cloud on an object, with unit normals, index for index.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelCloud {
    pub points: Vec<Point>,
    pub normals: Vec<Point>,
}

impl ObjectModel {
    /// A surface model, recentred on its area-weighted surface centroid.
    pub fn from_mesh(mesh: TriangleMesh) -> Result<Self, GeometryError> {
        let centre = mesh
            .surface_centroid()
            .ok_or_else(|| GeometryError::InvalidParameter {
                name: "object mesh".to_owned(),
                reason: "surface has no area".to_owned(),
            })?;
        let source_from_centre = Isometry3::from_parts(
            Translation3::from(centre.coords),
            UnitQuaternion::identity(),
        );
        let centred = TriangleMesh {
            vertices: mesh.vertices.iter().map(|v| v - centre.coords).collect(),
            triangles: mesh.triangles,
        };
        Ok(Self {
            geometry: ObjectGeometry::Mesh(centred),
            source_from_centre,
        })
    }

    /// A point model (a scan), recentred on its mean.
    pub fn from_points(points: Vec<Point3<f64>>) -> Result<Self, GeometryError> {
        if points.is_empty() {
            return Err(GeometryError::Empty {
                what: "object point model".to_owned(),
            });
        }
        if let Some(index) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(GeometryError::NonFinite {
                what: "object point model".to_owned(),
                index,
            });
        }
        let mean = points
            .iter()
            .fold(Vector3::zeros(), |sum, p| sum + p.coords)
            / points.len() as f64;
        Ok(Self {
            geometry: ObjectGeometry::Points(points.iter().map(|p| p - mean).collect()),
            source_from_centre: Isometry3::from_parts(
                Translation3::from(mean),
                UnitQuaternion::identity(),
            ),
        })
    }

    pub fn from_geometry(geometry: MeshOrPoints) -> Result<Self, GeometryError> {
        match geometry {
            MeshOrPoints::Mesh(mesh) => Self::from_mesh(mesh),
            MeshOrPoints::Points(points) => Self::from_points(points.points),
        }
    }

    /// Loads an OBJ, STL or PLY model (a PLY without faces is a point model).
    pub fn from_file(path: &Path, scale: &Vector3<f64>) -> Result<Self, GeometryError> {
        Self::from_geometry(MeshOrPoints::from_file(path, scale)?)
    }

    /// The model, in its centred frame.
    pub fn geometry(&self) -> &ObjectGeometry {
        &self.geometry
    }

    /// The centred frame in the source file's frame (a pure translation).
    pub fn source_from_centre(&self) -> &Isometry3<f64> {
        &self.source_from_centre
    }

    /// Converts a pose of the source file's frame into a pose of the
    /// centred frame, which is what [`ModelCloud::placed`] takes.
    pub fn base_from_centre(&self, base_from_source: &Isometry3<f64>) -> Isometry3<f64> {
        base_from_source * self.source_from_centre
    }

    /// `n` points with normals in the centred frame.
    ///
    /// A mesh gets `n` independent area-weighted surface samples (seeded by
    /// `seed`), so any prefix of the cloud is itself a uniform sample. A
    /// point model is reduced by farthest-point sampling from its first
    /// point (any prefix is again a farthest-point subset) or, when it has
    /// fewer than `n` points, repeated cyclically; its normals come from a
    /// [`POINT_MODEL_NORMAL_NEIGHBOURS`]-neighbour plane fit over all its
    /// points, signed to point away from the centre (outward on convex
    /// objects; a guess on others). `seed` does not matter for point models.
    pub fn sample(&self, n: usize, seed: u64) -> Result<ModelCloud, GeometryError> {
        if n == 0 {
            return Err(GeometryError::InvalidParameter {
                name: "object cloud size".to_owned(),
                reason: "must be at least 1".to_owned(),
            });
        }
        match &self.geometry {
            ObjectGeometry::Mesh(mesh) => {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let (points, normals) = sample_triangle_mesh(mesh, n, &mut rng)?;
                Ok(ModelCloud {
                    points: points.iter().map(|p| to_f32(&p.coords)).collect(),
                    normals: normals.iter().map(to_f32).collect(),
                })
            }
            ObjectGeometry::Points(model) => {
                let all: Vec<Point> = model.iter().map(|p| to_f32(&p.coords)).collect();
                let mut all_normals = estimate_normals(&all, POINT_MODEL_NORMAL_NEIGHBOURS);
                // PCA leaves the sign open; pointing away from the centre
                // makes scans agree with meshes (outward) on convex objects.
                for (normal, p) in all_normals.iter_mut().zip(&all) {
                    if normal[0] * p[0] + normal[1] * p[1] + normal[2] * p[2] < 0.0 {
                        *normal = normal.map(|c| -c);
                    }
                }
                let chosen: Vec<usize> = if all.len() > n {
                    farthest_point_sampling(&all, n, 0)
                } else {
                    (0..n).map(|i| i % all.len()).collect()
                };
                let mut cloud = ModelCloud {
                    points: Vec::with_capacity(n),
                    normals: Vec::with_capacity(n),
                };
                for index in chosen {
                    if let (Some(&p), Some(&normal)) = (all.get(index), all_normals.get(index)) {
                        cloud.points.push(p);
                        cloud.normals.push(normal);
                    }
                }
                if cloud.points.len() != n {
                    return Err(GeometryError::InvalidParameter {
                        name: "object point model".to_owned(),
                        reason: format!("got {} of {n} points with normals", cloud.points.len()),
                    });
                }
                Ok(cloud)
            }
        }
    }
}

fn to_f32(v: &Vector3<f64>) -> Point {
    [v.x as f32, v.y as f32, v.z as f32]
}

/// Rotation rows and translation in f32: a cloud is moved point by point.
fn rigid_f32(pose: &Isometry3<f64>) -> ([[f32; 3]; 3], [f32; 3]) {
    let rotation = pose.rotation.to_rotation_matrix();
    let m = rotation.matrix();
    let rows = [0, 1, 2].map(|i| [m[(i, 0)] as f32, m[(i, 1)] as f32, m[(i, 2)] as f32]);
    (rows, to_f32(&pose.translation.vector))
}

#[inline]
fn rotate(rows: &[[f32; 3]; 3], v: &Point) -> Point {
    rows.map(|r| r[0] * v[0] + r[1] * v[1] + r[2] * v[2])
}

impl ModelCloud {
    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The cloud moved by `base_from_object`, the pose of the model's
    /// centred frame in the base frame.
    pub fn placed(&self, base_from_object: &Isometry3<f64>) -> ModelCloud {
        let mut placed = ModelCloud {
            points: Vec::with_capacity(self.len()),
            normals: Vec::with_capacity(self.len()),
        };
        self.place_prefix_into(
            base_from_object,
            self.len(),
            &mut placed.points,
            &mut placed.normals,
        );
        placed
    }

    /// Appends the first `count` points (and normals) moved by the pose.
    fn place_prefix_into(
        &self,
        base_from_object: &Isometry3<f64>,
        count: usize,
        points: &mut Vec<Point>,
        normals: &mut Vec<Point>,
    ) {
        let (rows, t) = rigid_f32(base_from_object);
        for p in self.points.iter().take(count) {
            let r = rotate(&rows, p);
            points.push([r[0] + t[0], r[1] + t[1], r[2] + t[2]]);
        }
        normals.extend(self.normals.iter().take(count).map(|n| rotate(&rows, n)));
    }
}

/// One object of a scene: its model cloud, its poses and its share of the
/// points.
#[derive(Debug, Clone, Copy)]
pub struct ObjectTrack<'a> {
    /// At least `num_points` points; the first `num_points` are used.
    pub cloud: &'a ModelCloud,
    /// The centred model frame in the base frame, one pose per frame, or a
    /// single pose for an object that does not move.
    pub base_from_object: &'a [Isometry3<f64>],
    pub num_points: usize,
}

/// Object clouds for `num_frames` frames: frame after frame, each frame the
/// tracks' points concatenated in track order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ObjectCloudFrames {
    pub points_per_frame: usize,
    pub points: Vec<Point>,
    pub normals: Vec<Point>,
}

impl ObjectCloudFrames {
    /// Points and normals of frame `t`, or `None` past the end.
    pub fn frame(&self, t: usize) -> Option<(&[Point], &[Point])> {
        let range =
            t.checked_mul(self.points_per_frame)?..(t + 1).checked_mul(self.points_per_frame)?;
        Some((self.points.get(range.clone())?, self.normals.get(range)?))
    }

    pub fn num_frames(&self) -> usize {
        self.points
            .len()
            .checked_div(self.points_per_frame)
            .unwrap_or(0)
    }
}

/// The scene's object cloud for `num_frames` frames from several tracks
/// (e.g. an 824-point moving object and a 200-point static one).
pub fn multi_object_cloud(
    tracks: &[ObjectTrack<'_>],
    num_frames: usize,
) -> Result<ObjectCloudFrames, GeometryError> {
    if tracks.is_empty() {
        return Err(GeometryError::Empty {
            what: "object track list".to_owned(),
        });
    }
    for (k, track) in tracks.iter().enumerate() {
        let what = |reason: String| GeometryError::InvalidParameter {
            name: format!("object track {k}"),
            reason,
        };
        if track.num_points == 0
            || track.num_points > track.cloud.len()
            || track.cloud.normals.len() != track.cloud.len()
        {
            return Err(what(format!(
                "wants {} points of a cloud with {} points and {} normals",
                track.num_points,
                track.cloud.len(),
                track.cloud.normals.len()
            )));
        }
        let poses = track.base_from_object.len();
        if poses != 1 && poses != num_frames {
            return Err(what(format!("has {poses} poses for {num_frames} frames")));
        }
        if let Some(index) = track.base_from_object.iter().position(|pose| {
            let finite_translation = pose.translation.vector.iter().all(|v| v.is_finite());
            let finite_rotation = pose.rotation.coords.iter().all(|v| v.is_finite());
            !(finite_translation && finite_rotation)
        }) {
            return Err(GeometryError::NonFinite {
                what: format!("object track {k} poses"),
                index,
            });
        }
    }
    let points_per_frame: usize = tracks.iter().map(|t| t.num_points).sum();
    let mut frames = ObjectCloudFrames {
        points_per_frame,
        points: Vec::with_capacity(points_per_frame * num_frames),
        normals: Vec::with_capacity(points_per_frame * num_frames),
    };
    for t in 0..num_frames {
        for track in tracks {
            let pose = match track.base_from_object {
                [only] => only,
                poses => match poses.get(t) {
                    Some(pose) => pose,
                    None => continue,
                },
            };
            track.cloud.place_prefix_into(
                pose,
                track.num_points,
                &mut frames.points,
                &mut frames.normals,
            );
        }
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{MeshFormat, unit_scale};

    fn offset_box() -> TriangleMesh {
        // A 0.1 × 0.2 × 0.3 box whose corner, not centre, is the origin.
        let mut vertices = Vec::new();
        for i in 0..8 {
            vertices.push(Point3::new(
                if i & 1 == 0 { 0.0 } else { 0.1 },
                if i & 2 == 0 { 0.0 } else { 0.2 },
                if i & 4 == 0 { 0.0 } else { 0.3 },
            ));
        }
        let triangles = vec![
            [0, 2, 1],
            [1, 2, 3],
            [4, 5, 6],
            [5, 7, 6],
            [0, 1, 4],
            [1, 5, 4],
            [2, 6, 3],
            [3, 6, 7],
            [0, 4, 2],
            [2, 4, 6],
            [1, 3, 5],
            [3, 7, 5],
        ];
        TriangleMesh::new(vertices, triangles, "box").unwrap()
    }

    #[test]
    fn mesh_models_are_centred_and_sampled_on_their_surface() {
        let model = ObjectModel::from_mesh(offset_box()).unwrap();
        assert!(
            (model.source_from_centre().translation.vector - Vector3::new(0.05, 0.1, 0.15)).norm()
                < 1e-12
        );
        let cloud = model.sample(1024, 7).unwrap();
        assert_eq!((cloud.points.len(), cloud.normals.len()), (1024, 1024));
        let half = [0.05f32, 0.1, 0.15];
        for (p, n) in cloud.points.iter().zip(&cloud.normals) {
            let on_face = (0..3).any(|k| (p[k].abs() - half[k]).abs() < 1e-6);
            let inside = (0..3).all(|k| p[k].abs() <= half[k] + 1e-6);
            assert!(on_face && inside, "{p:?}");
            // Outward: the normal points the way of the face it is on.
            let dot: f32 = (0..3).map(|k| p[k] * n[k]).sum();
            assert!(dot > 0.0);
        }
        assert_eq!(cloud, model.sample(1024, 7).unwrap());
        assert_ne!(cloud, model.sample(1024, 8).unwrap());
    }

    #[test]
    fn placing_moves_points_and_turns_normals() {
        let model = ObjectModel::from_mesh(offset_box()).unwrap();
        let cloud = model.sample(64, 0).unwrap();
        let base_from_source =
            Isometry3::new(Vector3::new(0.4, -0.2, 0.1), Vector3::new(0.0, 0.0, 1.0));
        let base_from_object = model.base_from_centre(&base_from_source);
        let placed = cloud.placed(&base_from_object);
        for i in 0..cloud.len() {
            let p = cloud.points[i];
            let centre_point = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            // The same spot via the source frame.
            let in_source = model.source_from_centre() * centre_point;
            let want = base_from_source * in_source;
            let got = placed.points[i];
            for k in 0..3 {
                assert!((f64::from(got[k]) - want[k]).abs() < 1e-6);
            }
            let n = placed.normals[i];
            let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            assert!((norm - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn two_object_scene_concatenates_budgets_per_frame() {
        let moving = ObjectModel::from_mesh(offset_box())
            .unwrap()
            .sample(1024, 1)
            .unwrap();
        let still = ObjectModel::from_mesh(offset_box())
            .unwrap()
            .sample(200, 2)
            .unwrap();
        let poses: Vec<Isometry3<f64>> = (0..3)
            .map(|t| Isometry3::translation(0.1 * t as f64, 0.0, 0.0))
            .collect();
        let shelf = [Isometry3::translation(0.0, 0.5, 0.0)];
        let [moving_budget, still_budget] = TWO_OBJECT_POINT_BUDGETS;
        let tracks = [
            ObjectTrack {
                cloud: &moving,
                base_from_object: &poses,
                num_points: moving_budget,
            },
            ObjectTrack {
                cloud: &still,
                base_from_object: &shelf,
                num_points: still_budget,
            },
        ];
        let frames = multi_object_cloud(&tracks, 3).unwrap();
        assert_eq!(frames.points_per_frame, 1024);
        assert_eq!(frames.num_frames(), 3);
        for (t, pose) in poses.iter().enumerate() {
            let (points, normals) = frames.frame(t).unwrap();
            assert_eq!(points.len(), 1024);
            assert_eq!(normals.len(), 1024);
            let moved = moving.placed(pose);
            assert_eq!(points[..824], moved.points[..824]);
            assert_eq!(points[824..], still.placed(&shelf[0]).points[..]);
        }
        assert!(frames.frame(3).is_none());

        let too_many = [ObjectTrack {
            cloud: &still,
            base_from_object: &shelf,
            num_points: 201,
        }];
        assert!(multi_object_cloud(&too_many, 3).is_err());
        let wrong_frames = [ObjectTrack {
            cloud: &moving,
            base_from_object: &poses,
            num_points: 10,
        }];
        assert!(multi_object_cloud(&wrong_frames, 4).is_err());
        assert!(matches!(
            multi_object_cloud(&[], 1),
            Err(GeometryError::Empty { .. })
        ));
        let mut nan_pose = poses.clone();
        nan_pose[1].translation.vector.x = f64::NAN;
        let bad = [ObjectTrack {
            cloud: &moving,
            base_from_object: &nan_pose,
            num_points: 10,
        }];
        assert!(matches!(
            multi_object_cloud(&bad, 3),
            Err(GeometryError::NonFinite { index: 1, .. })
        ));
    }

    #[test]
    fn point_models_are_reduced_by_fps_or_repeated() {
        // A flat 20 × 20 grid in z = 0.5, off-centre.
        let grid: Vec<Point3<f64>> = (0..400)
            .map(|i| {
                Point3::new(
                    f64::from(i % 20) * 0.01 + 1.0,
                    f64::from(i / 20) * 0.01,
                    0.5,
                )
            })
            .collect();
        let model = ObjectModel::from_points(grid.clone()).unwrap();
        let mean = model.source_from_centre().translation.vector;
        assert!((mean - Vector3::new(1.095, 0.095, 0.5)).norm() < 1e-12);

        let reduced = model.sample(50, 0).unwrap();
        assert_eq!(reduced.len(), 50);
        // FPS from point 0 takes the far corner next.
        assert_eq!(reduced.points[0], [-0.095, -0.095, 0.0]);
        let corner = reduced.points[1];
        assert!(
            (corner[0] - 0.095).abs() < 1e-6 && (corner[1] - 0.095).abs() < 1e-6,
            "{corner:?}"
        );
        // A plane's normals are ±z.
        for n in &reduced.normals {
            assert!((n[2].abs() - 1.0).abs() < 1e-4, "{n:?}");
        }

        let repeated = ObjectModel::from_points(grid[..3].to_vec())
            .unwrap()
            .sample(7, 0)
            .unwrap();
        assert_eq!(repeated.len(), 7);
        assert_eq!(repeated.points[0], repeated.points[3]);
        assert_eq!(repeated.points[1], repeated.points[4]);

        assert!(matches!(
            ObjectModel::from_points(Vec::new()),
            Err(GeometryError::Empty { .. })
        ));
        assert!(ObjectModel::from_points(vec![Point3::new(f64::NAN, 0.0, 0.0)]).is_err());
        assert!(model.sample(0, 0).is_err());
    }

    #[test]
    fn ply_point_clouds_load_as_point_models() {
        let ply = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n2 0 0\n0 2 0\n2 2 0\n";
        let geometry =
            MeshOrPoints::from_bytes(ply.as_bytes(), MeshFormat::Ply, &unit_scale(), "scan.ply")
                .unwrap();
        let model = ObjectModel::from_geometry(geometry).unwrap();
        assert!(matches!(model.geometry(), ObjectGeometry::Points(p) if p.len() == 4));
        assert_eq!(
            model.source_from_centre().translation.vector,
            Vector3::new(1.0, 1.0, 0.0)
        );
    }
}
