//! Uniform (area-weighted) random samples on the surfaces of meshes and of
//! the URDF primitives, with outward normals.
//!
//! Hand-written because parry3d (our collision library) has no surface
//! sampler, and because the clouds must be reproducible: every sample here is
//! drawn from the caller's RNG in a fixed order, so a seeded `ChaCha8Rng`
//! gives the same points on every machine and every run.
//!
//! Frames: primitives follow URDF conventions, centred on their own origin; a
//! box's `size` is its full edge lengths, a cylinder's and capsule's axis is
//! local z. Lengths are metres.

use std::f64::consts::{PI, TAU};

use nalgebra::{Point3, Vector3};
use rand::Rng;

use crate::GeometryError;
use crate::mesh::{TriangleMesh, triangle_area_m2};

/// A surface to sample: a triangle mesh or one of the URDF primitives.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Mesh(TriangleMesh),
    /// Full edge lengths along local x, y, z (URDF `<box size>`).
    Box {
        size: Vector3<f64>,
    },
    /// Axis along local z, centred on the origin (URDF `<cylinder>`).
    Cylinder {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// A cylinder of `length` along local z with hemispherical caps of
    /// `radius` on both ends (URDF 1.2 `<capsule>`; total extent
    /// `length + 2 radius`).
    Capsule {
        radius: f64,
        length: f64,
    },
}

/// Points and their unit outward normals, index for index.
pub type SurfaceSamples = (Vec<Point3<f64>>, Vec<Vector3<f64>>);

impl Shape {
    /// A short name for messages: `mesh`, `box`, `cylinder`, `sphere`,
    /// `capsule`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Mesh(_) => "mesh",
            Self::Box { .. } => "box",
            Self::Cylinder { .. } => "cylinder",
            Self::Sphere { .. } => "sphere",
            Self::Capsule { .. } => "capsule",
        }
    }

    /// Surface area, m².
    pub fn area(&self) -> f64 {
        match self {
            Self::Mesh(mesh) => mesh.area(),
            Self::Box { size } => box_face_areas_m2(size).iter().sum(),
            Self::Cylinder { radius, length } => TAU * radius * length + 2.0 * PI * radius * radius,
            Self::Sphere { radius } => 4.0 * PI * radius * radius,
            Self::Capsule { radius, length } => TAU * radius * length + 4.0 * PI * radius * radius,
        }
    }

    /// Checks that the dimensions are finite and not negative.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let dimensions: Vec<(&str, f64)> = match self {
            Self::Mesh(_) => Vec::new(),
            Self::Box { size } => vec![
                ("box size x", size.x),
                ("box size y", size.y),
                ("box size z", size.z),
            ],
            Self::Cylinder { radius, length } => {
                vec![("cylinder radius", *radius), ("cylinder length", *length)]
            }
            Self::Sphere { radius } => vec![("sphere radius", *radius)],
            Self::Capsule { radius, length } => {
                vec![("capsule radius", *radius), ("capsule length", *length)]
            }
        };
        for (name, value) in dimensions {
            if !value.is_finite() || value < 0.0 {
                return Err(GeometryError::InvalidParameter {
                    name: name.to_owned(),
                    reason: format!("{value} is not a finite, non-negative length"),
                });
            }
        }
        Ok(())
    }

    /// Whether `p` (in the shape's frame) lies strictly inside the solid,
    /// or `None` for a mesh, whose inside is not defined without a
    /// watertight, consistently wound surface.
    pub fn contains_strictly(&self, p: &Point3<f64>) -> Option<bool> {
        match self {
            Self::Mesh(_) => None,
            Self::Box { size } => Some((0..3).all(|k| p[k].abs() < 0.5 * size[k])),
            Self::Cylinder { radius, length } => {
                Some(p.z.abs() < 0.5 * length && p.x * p.x + p.y * p.y < radius * radius)
            }
            Self::Sphere { radius } => Some(p.coords.norm_squared() < radius * radius),
            Self::Capsule { radius, length } => {
                let on_axis = Point3::new(0.0, 0.0, p.z.clamp(-0.5 * length, 0.5 * length));
                Some((p - on_axis).norm_squared() < radius * radius)
            }
        }
    }

    /// `n` points distributed uniformly over the surface area, with their
    /// unit outward normals, in the shape's own frame.
    ///
    /// Fails when a dimension is invalid or, for `n > 0`, when the surface
    /// has no area to put points on.
    pub fn sample_surface<R: Rng + ?Sized>(
        &self,
        n: usize,
        rng: &mut R,
    ) -> Result<SurfaceSamples, GeometryError> {
        self.validate()?;
        if n == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        if self.area().partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            return Err(GeometryError::InvalidParameter {
                name: self.kind().to_owned(),
                reason: "surface has no area to sample".to_owned(),
            });
        }
        let mut points = Vec::with_capacity(n);
        let mut normals = Vec::with_capacity(n);
        match self {
            Self::Mesh(mesh) => sample_mesh(mesh, n, rng, &mut points, &mut normals),
            Self::Box { size } => sample_box(size, n, rng, &mut points, &mut normals),
            Self::Cylinder { radius, length } => {
                sample_capped_tube(
                    *radius,
                    *length,
                    CapKind::Flat,
                    n,
                    rng,
                    &mut points,
                    &mut normals,
                );
            }
            Self::Sphere { radius } => {
                for _ in 0..n {
                    let normal = uniform_unit_vector(rng);
                    points.push(Point3::from(normal * *radius));
                    normals.push(normal);
                }
            }
            Self::Capsule { radius, length } => {
                sample_capped_tube(
                    *radius,
                    *length,
                    CapKind::Hemisphere,
                    n,
                    rng,
                    &mut points,
                    &mut normals,
                );
            }
        }
        Ok((points, normals))
    }
}

/// [`Shape::sample_surface`] on a mesh without wrapping it in a [`Shape`].
pub fn sample_triangle_mesh<R: Rng + ?Sized>(
    mesh: &TriangleMesh,
    n: usize,
    rng: &mut R,
) -> Result<SurfaceSamples, GeometryError> {
    if n == 0 {
        return Ok((Vec::new(), Vec::new()));
    }
    if mesh.area().partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return Err(GeometryError::InvalidParameter {
            name: "mesh".to_owned(),
            reason: "surface has no area to sample".to_owned(),
        });
    }
    let mut points = Vec::with_capacity(n);
    let mut normals = Vec::with_capacity(n);
    sample_mesh(mesh, n, rng, &mut points, &mut normals);
    Ok((points, normals))
}

/// Index of the bin that `u ∈ [0, total)` falls into, given running totals.
/// Bins of zero width are never chosen: the first total strictly above `u`
/// belongs to a bin with positive width.
fn pick_bin(cumulative: &[f64], u: f64) -> usize {
    let index = cumulative.partition_point(|&c| c <= u);
    index.min(cumulative.len().saturating_sub(1))
}

fn cumulative_sums(values: &[f64]) -> Vec<f64> {
    let mut running = 0.0;
    values
        .iter()
        .map(|v| {
            running += v;
            running
        })
        .collect()
}

/// Draws `u ∈ [0, total)` against the table's last entry.
fn draw_in_table<R: Rng + ?Sized>(cumulative: &[f64], rng: &mut R) -> usize {
    let total = cumulative.last().copied().unwrap_or(0.0);
    pick_bin(cumulative, rng.random::<f64>() * total)
}

fn sample_mesh<R: Rng + ?Sized>(
    mesh: &TriangleMesh,
    n: usize,
    rng: &mut R,
    points: &mut Vec<Point3<f64>>,
    normals: &mut Vec<Vector3<f64>>,
) {
    let corners: Vec<[Point3<f64>; 3]> = (0..mesh.triangles.len())
        .filter_map(|i| mesh.triangle_corners(i))
        .collect();
    let areas: Vec<f64> = corners
        .iter()
        .map(|[a, b, c]| triangle_area_m2(a, b, c))
        .collect();
    let cumulative = cumulative_sums(&areas);
    for _ in 0..n {
        let Some([a, b, c]) = corners.get(draw_in_table(&cumulative, rng)) else {
            continue;
        };
        // Uniform on the triangle: the square root undoes the crowding of
        // samples towards corner `a` that a plain (r1, r2) pair would cause.
        let s = rng.random::<f64>().sqrt();
        let r = rng.random::<f64>();
        let point =
            Point3::from(a.coords * (1.0 - s) + b.coords * (s * (1.0 - r)) + c.coords * (s * r));
        let normal = (b - a).cross(&(c - a)).normalize();
        points.push(point);
        normals.push(normal);
    }
}

/// Face areas in the order +x, −x, +y, −y, +z, −z.
fn box_face_areas_m2(size: &Vector3<f64>) -> [f64; 6] {
    let yz = size.y * size.z;
    let xz = size.x * size.z;
    let xy = size.x * size.y;
    [yz, yz, xz, xz, xy, xy]
}

fn sample_box<R: Rng + ?Sized>(
    size: &Vector3<f64>,
    n: usize,
    rng: &mut R,
    points: &mut Vec<Point3<f64>>,
    normals: &mut Vec<Vector3<f64>>,
) {
    let cumulative = cumulative_sums(&box_face_areas_m2(size));
    let half = size * 0.5;
    for _ in 0..n {
        let face = draw_in_table(&cumulative, rng);
        let axis = face / 2;
        let sign = if face.is_multiple_of(2) { 1.0 } else { -1.0 };
        let mut point = Vector3::zeros();
        for k in 0..3 {
            point[k] = if k == axis {
                sign * half[k]
            } else {
                (2.0 * rng.random::<f64>() - 1.0) * half[k]
            };
        }
        let mut normal = Vector3::zeros();
        normal[axis] = sign;
        points.push(Point3::from(point));
        normals.push(normal);
    }
}

#[derive(Clone, Copy)]
enum CapKind {
    Flat,
    Hemisphere,
}

/// A tube of `radius` and `length` along z, closed by flat discs
/// (cylinder) or hemispheres (capsule).
fn sample_capped_tube<R: Rng + ?Sized>(
    radius: f64,
    length: f64,
    caps: CapKind,
    n: usize,
    rng: &mut R,
    points: &mut Vec<Point3<f64>>,
    normals: &mut Vec<Vector3<f64>>,
) {
    let side_area_m2 = TAU * radius * length;
    let caps_area_m2 = match caps {
        CapKind::Flat => 2.0 * PI * radius * radius,
        CapKind::Hemisphere => 4.0 * PI * radius * radius,
    };
    let cumulative = [side_area_m2, side_area_m2 + caps_area_m2];
    let half_length = 0.5 * length;
    for _ in 0..n {
        if draw_in_table(&cumulative, rng) == 0 {
            let angle = TAU * rng.random::<f64>();
            let z = (2.0 * rng.random::<f64>() - 1.0) * half_length;
            let normal = Vector3::new(angle.cos(), angle.sin(), 0.0);
            points.push(Point3::new(radius * normal.x, radius * normal.y, z));
            normals.push(normal);
            continue;
        }
        match caps {
            CapKind::Flat => {
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                // sqrt: equal area per radius band on the disc.
                let rho = radius * rng.random::<f64>().sqrt();
                let angle = TAU * rng.random::<f64>();
                points.push(Point3::new(
                    rho * angle.cos(),
                    rho * angle.sin(),
                    sign * half_length,
                ));
                normals.push(Vector3::new(0.0, 0.0, sign));
            }
            CapKind::Hemisphere => {
                // A uniform point on the whole sphere, pushed out along z by
                // half the length on its own side, lands uniformly on that
                // side's hemispherical cap.
                let normal = uniform_unit_vector(rng);
                let shift = if normal.z >= 0.0 {
                    half_length
                } else {
                    -half_length
                };
                let point = normal * radius + Vector3::new(0.0, 0.0, shift);
                points.push(Point3::from(point));
                normals.push(normal);
            }
        }
    }
}

/// Uniform on the unit sphere: by Archimedes' hat-box theorem, z uniform in
/// [−1, 1] with a uniform azimuth covers equal areas with equal probability.
fn uniform_unit_vector<R: Rng + ?Sized>(rng: &mut R) -> Vector3<f64> {
    let z = 2.0 * rng.random::<f64>() - 1.0;
    let angle = TAU * rng.random::<f64>();
    let ring = (1.0 - z * z).max(0.0).sqrt();
    Vector3::new(ring * angle.cos(), ring * angle.sin(), z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn all_shapes() -> Vec<Shape> {
        let tetra = TriangleMesh::new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(0.1, 0.0, 0.0),
                Point3::new(0.0, 0.2, 0.0),
                Point3::new(0.0, 0.0, 0.3),
            ],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            "tetra",
        )
        .unwrap();
        vec![
            Shape::Mesh(tetra),
            Shape::Box {
                size: Vector3::new(0.1, 0.02, 0.3),
            },
            Shape::Cylinder {
                radius: 0.05,
                length: 0.2,
            },
            Shape::Sphere { radius: 0.07 },
            Shape::Capsule {
                radius: 0.03,
                length: 0.1,
            },
        ]
    }

    /// Signed distance-free surface test that does not reuse the sampler's
    /// own formulas: each primitive's implicit equation.
    fn on_surface(shape: &Shape, p: &Point3<f64>) -> f64 {
        match shape {
            Shape::Box { size } => {
                let h = size * 0.5;
                let inside = (0..3).all(|k| p[k].abs() <= h[k] + 1e-12);
                let on_a_face = (0..3).any(|k| (p[k].abs() - h[k]).abs() < 1e-12);
                if inside && on_a_face { 0.0 } else { 1.0 }
            }
            Shape::Cylinder { radius, length } => {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                let side = (rho - radius)
                    .abs()
                    .max((p.z.abs() - length / 2.0).max(0.0));
                let cap = (p.z.abs() - length / 2.0)
                    .abs()
                    .max((rho - radius).max(0.0));
                side.min(cap)
            }
            Shape::Sphere { radius } => (p.coords.norm() - radius).abs(),
            Shape::Capsule { radius, length } => {
                let z = p.z.clamp(-length / 2.0, length / 2.0);
                ((p - Point3::new(0.0, 0.0, z)).norm() - radius).abs()
            }
            Shape::Mesh(_) => 0.0,
        }
    }

    #[test]
    fn primitive_samples_lie_on_the_surface_with_unit_normals() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for shape in all_shapes() {
            let (points, normals) = shape.sample_surface(2000, &mut rng).unwrap();
            assert_eq!(points.len(), 2000);
            for (p, n) in points.iter().zip(&normals) {
                assert!(on_surface(&shape, p) < 1e-12, "{} {p}", shape.kind());
                assert!((n.norm() - 1.0).abs() < 1e-12);
                // Every primitive here is convex and centred: outward normals
                // point away from the centre.
                if !matches!(shape, Shape::Mesh(_)) {
                    assert!(n.dot(&p.coords) > 0.0, "{} {p} {n}", shape.kind());
                }
            }
        }
    }

    #[test]
    fn samples_spread_in_proportion_to_area() {
        // A box 1 × 1 × 4: each long face holds 4/18 of the area.
        let shape = Shape::Box {
            size: Vector3::new(1.0, 1.0, 4.0),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (points, _) = shape.sample_surface(36_000, &mut rng).unwrap();
        let on_plus_x = points.iter().filter(|p| (p.x - 0.5).abs() < 1e-12).count();
        let expected = 36_000.0 * 4.0 / 18.0;
        assert!(
            (on_plus_x as f64 - expected).abs() < 4.0 * expected.sqrt(),
            "{on_plus_x}"
        );

        // Cylinder r = 1, L = 1: side 2π, caps 2π.
        let shape = Shape::Cylinder {
            radius: 1.0,
            length: 1.0,
        };
        let (points, _) = shape.sample_surface(20_000, &mut rng).unwrap();
        let on_caps = points
            .iter()
            .filter(|p| (p.z.abs() - 0.5).abs() < 1e-12)
            .count();
        assert!((on_caps as f64 - 10_000.0).abs() < 400.0, "{on_caps}");

        // Sphere: each octant gets an eighth.
        let shape = Shape::Sphere { radius: 1.0 };
        let (points, _) = shape.sample_surface(16_000, &mut rng).unwrap();
        let octant = points
            .iter()
            .filter(|p| p.x > 0.0 && p.y > 0.0 && p.z > 0.0)
            .count();
        assert!((octant as f64 - 2000.0).abs() < 200.0, "{octant}");
    }

    #[test]
    fn mesh_samples_are_uniform_over_triangles_of_different_size() {
        // Two coplanar triangles, areas 1 and 3.
        let mesh = TriangleMesh::new(
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(1.0, 0.0, 0.0),
                Point3::new(0.0, 2.0, 0.0),
                Point3::new(-3.0, 0.0, 0.0),
                Point3::new(0.0, 0.0, 0.0),
            ],
            // A zero-area sliver in the middle must never be chosen.
            vec![[0, 1, 2], [0, 0, 1], [3, 4, 2]],
            "two",
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (points, normals) = Shape::Mesh(mesh).sample_surface(40_000, &mut rng).unwrap();
        let right = points.iter().filter(|p| p.x > 0.0).count();
        assert!((right as f64 - 10_000.0).abs() < 350.0, "{right}");
        assert!(normals.iter().all(|n| (n - Vector3::z()).norm() < 1e-12));
        // Within the right triangle the mean is its centroid (1/3, 2/3).
        let mean = points
            .iter()
            .filter(|p| p.x > 0.0)
            .fold(Vector3::zeros(), |acc, p| acc + p.coords)
            / right as f64;
        assert!(
            (mean - Vector3::new(1.0 / 3.0, 2.0 / 3.0, 0.0)).norm() < 0.01,
            "{mean}"
        );
    }

    #[test]
    fn same_seed_same_samples_and_bad_shapes_are_errors() {
        for shape in all_shapes() {
            let a = shape
                .sample_surface(100, &mut ChaCha8Rng::seed_from_u64(5))
                .unwrap();
            let b = shape
                .sample_surface(100, &mut ChaCha8Rng::seed_from_u64(5))
                .unwrap();
            let c = shape
                .sample_surface(100, &mut ChaCha8Rng::seed_from_u64(6))
                .unwrap();
            assert_eq!(a, b);
            assert_ne!(a.0, c.0);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(
            Shape::Sphere { radius: -1.0 }
                .sample_surface(1, &mut rng)
                .is_err()
        );
        assert!(
            Shape::Sphere { radius: f64::NAN }
                .sample_surface(1, &mut rng)
                .is_err()
        );
        assert!(
            Shape::Sphere { radius: 0.0 }
                .sample_surface(1, &mut rng)
                .is_err()
        );
        assert!(
            Shape::Sphere { radius: 0.0 }
                .sample_surface(0, &mut rng)
                .unwrap()
                .0
                .is_empty()
        );
        let flat = Shape::Box {
            size: Vector3::new(1.0, 1.0, 0.0),
        };
        assert!((flat.area() - 2.0).abs() < 1e-12);
        assert_eq!(flat.sample_surface(10, &mut rng).unwrap().0.len(), 10);
    }

    #[test]
    fn containment_is_strict_and_meshes_have_none() {
        let inside = Point3::new(0.0, 0.0, 0.01);
        for shape in all_shapes() {
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let (points, normals) = shape.sample_surface(50, &mut rng).unwrap();
            if let Shape::Mesh(_) = shape {
                assert_eq!(shape.contains_strictly(&inside), None);
                continue;
            }
            assert_eq!(
                shape.contains_strictly(&inside),
                Some(true),
                "{}",
                shape.kind()
            );
            for (p, n) in points.iter().zip(&normals) {
                assert_eq!(
                    shape.contains_strictly(&(p - n * 1e-6)),
                    Some(true),
                    "{}",
                    shape.kind()
                );
                assert_eq!(
                    shape.contains_strictly(&(p + n * 1e-6)),
                    Some(false),
                    "{}",
                    shape.kind()
                );
            }
        }
    }

    #[test]
    fn areas_match_closed_forms() {
        let shapes = all_shapes();
        let expected = [
            0.5 * (0.1 * 0.2 + 0.1 * 0.3 + 0.2 * 0.3)
                + 0.5 * Vector3::new(0.2 * 0.3, 0.1 * 0.3, 0.1 * 0.2).norm(),
            2.0 * (0.1 * 0.02 + 0.1 * 0.3 + 0.02 * 0.3),
            TAU * 0.05 * 0.2 + TAU * 0.05 * 0.05,
            4.0 * PI * 0.07 * 0.07,
            TAU * 0.03 * 0.1 + 4.0 * PI * 0.03 * 0.03,
        ];
        for (shape, want) in shapes.iter().zip(expected) {
            assert!((shape.area() - want).abs() < 1e-12, "{}", shape.kind());
        }
    }
}
