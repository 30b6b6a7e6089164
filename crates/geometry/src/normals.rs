//! Unoriented surface normals from k-nearest-neighbour PCA, as Open3D's
//! `estimate_normals(KDTreeSearchParamKNN(k))` computes them for the
//! authors' contact maps.
//!
//! Each point's neighbourhood is its k nearest points, itself included; the
//! normal is the unit eigenvector of the smallest eigenvalue of the
//! neighbourhood's covariance. No orientation step is run (the authors run
//! none, and the contact map only uses |⟨·, n⟩|), so the sign is arbitrary.

use std::num::NonZeroUsize;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::Point;

/// The authors' neighbourhood size (Open3D KNN search with k = 30).
pub const DEFAULT_NORMAL_NEIGHBORS: usize = 30;

/// The normal given where the neighbourhood defines no plane at all: a
/// non-finite point, or all neighbours at one position. Open3D leaves such
/// normals at +z as well; a unit vector keeps downstream dot products
/// finite.
pub const FALLBACK_NORMAL: Point = [0.0, 0.0, 1.0];

/// Iteration cap for the 3×3 symmetric eigen-solver; it converges in a
/// handful, and the cap turns a pathological input into the fallback
/// instead of a hang.
const EIGEN_MAX_ITERATIONS: usize = 64;

/// One unit normal per point, from the `k` nearest neighbours of each (the
/// point itself included; `k = 0` is taken as 1). With fewer points than
/// `k`, every point's neighbourhood is the whole cloud.
///
/// Non-finite points get [`FALLBACK_NORMAL`] and are no one's neighbour;
/// neighbourhoods with no spread (coincident points) also get it. Collinear
/// neighbourhoods get some unit vector perpendicular to the line. The
/// result never holds a NaN.
pub fn estimate_normals(points: &[Point], k: usize) -> Vec<Point> {
    let mut normals = vec![FALLBACK_NORMAL; points.len()];
    let finite_index: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].iter().all(|c| c.is_finite()))
        .collect();
    let finite: Vec<Point> = finite_index.iter().map(|&i| points[i]).collect();
    let Some(k) = NonZeroUsize::new(k.max(1)) else {
        return normals;
    };
    if finite.is_empty() {
        return normals;
    }

    if finite.len() <= k.get() {
        let normal = normal_of_neighbourhood(finite.iter());
        for &i in &finite_index {
            normals[i] = normal;
        }
        return normals;
    }

    // Construction only fails on inputs kiddo cannot index (its sentinel
    // coordinate values); such a cloud keeps the fallback normals.
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&finite) else {
        return normals;
    };
    let mut scratch = tree.create_scratch::<SquaredEuclidean<f32>>();
    for (query, &original) in finite.iter().zip(&finite_index) {
        let neighbours = tree
            .query(query)
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .unsorted()
            .with_scratch(&mut scratch)
            .execute();
        normals[original] =
            normal_of_neighbourhood(neighbours.iter().map(|n| &finite[n.item as usize]));
    }
    normals
}

/// The smallest-eigenvalue eigenvector of the neighbourhood's covariance,
/// accumulated in `f64` about the mean (two passes: one-pass moment sums
/// lose the small eigenvalue to cancellation for clouds far from the
/// origin).
fn normal_of_neighbourhood<'a>(neighbours: impl Iterator<Item = &'a Point> + Clone) -> Point {
    let mut sum = Vector3::<f64>::zeros();
    let mut count = 0usize;
    for p in neighbours.clone() {
        sum += to_f64(p);
        count += 1;
    }
    if count == 0 {
        return FALLBACK_NORMAL;
    }
    let mean = sum / count as f64;
    let mut covariance = Matrix3::<f64>::zeros();
    for p in neighbours {
        let d = to_f64(p) - mean;
        covariance += d * d.transpose();
    }
    covariance /= count as f64;
    smallest_eigenvector(&covariance).unwrap_or(FALLBACK_NORMAL)
}

fn smallest_eigenvector(covariance: &Matrix3<f64>) -> Option<Point> {
    if !covariance.iter().all(|c| c.is_finite()) || covariance.trace() <= 0.0 {
        return None;
    }
    let eigen = SymmetricEigen::try_new(*covariance, f64::EPSILON, EIGEN_MAX_ITERATIONS)?;
    let smallest = eigen.eigenvalues.imin();
    let v = eigen.eigenvectors.column(smallest);
    let norm = v.norm();
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    Some([
        (v[0] / norm) as f32,
        (v[1] / norm) as f32,
        (v[2] / norm) as f32,
    ])
}

fn to_f64(p: &Point) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn dot(a: Point, b: [f64; 3]) -> f64 {
        f64::from(a[0]) * b[0] + f64::from(a[1]) * b[1] + f64::from(a[2]) * b[2]
    }

    fn assert_unit(n: Point) {
        let len = dot(n, [f64::from(n[0]), f64::from(n[1]), f64::from(n[2])]).sqrt();
        assert!((len - 1.0).abs() < 1e-5, "not unit: {n:?}");
    }

    #[test]
    fn plane_points_get_the_plane_normal() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // A tilted plane through (0.3, -0.5, 0.2): spanned by u and v.
        let u = [0.8f64, 0.6, 0.0];
        let v = [-0.36f64, 0.48, 0.8];
        let normal = [0.48f64, -0.64, 0.6];
        let points: Vec<Point> = (0..500)
            .map(|_| {
                let (a, b) = (rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
                std::array::from_fn(|i| ([0.3, -0.5, 0.2][i] + a * u[i] + b * v[i]) as f32)
            })
            .collect();
        for n in estimate_normals(&points, DEFAULT_NORMAL_NEIGHBORS) {
            assert_unit(n);
            assert!(dot(n, normal).abs() > 0.999, "{n:?}");
        }
    }

    #[test]
    fn sphere_points_get_radial_normals() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let centre = [0.1f32, -0.2, 0.3];
        let radius_m = 0.05f32;
        let points: Vec<Point> = (0..1024)
            .map(|_| {
                let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt().max(1e-6);
                std::array::from_fn(|i| centre[i] + radius_m * d[i] / len)
            })
            .collect();
        let normals = estimate_normals(&points, DEFAULT_NORMAL_NEIGHBORS);
        for (p, n) in points.iter().zip(&normals) {
            assert_unit(*n);
            let radial: [f64; 3] =
                std::array::from_fn(|i| f64::from((p[i] - centre[i]) / radius_m));
            assert!(dot(*n, radial).abs() > 0.99, "{p:?} {n:?}");
        }
    }

    #[test]
    fn fewer_points_than_k_use_all_points() {
        let points = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [1.0, 1.0, 0.0],
        ];
        for n in estimate_normals(&points, 30) {
            assert!((n[2].abs() - 1.0).abs() < 1e-6, "{n:?}");
        }
    }

    #[test]
    fn degenerate_neighbourhoods_are_finite_unit_vectors() {
        let coincident = vec![[0.5f32, 0.5, 0.5]; 50];
        let line: Vec<Point> = (0..50).map(|i| [i as f32 * 0.01, 0.0, 0.0]).collect();
        let mut with_nan = line.clone();
        with_nan[3] = [f32::NAN, 0.0, 0.0];
        with_nan[7] = [0.0, f32::INFINITY, 0.0];
        for cloud in [&coincident, &line, &with_nan] {
            for k in [0, 1, 2, 30, 100] {
                let normals = estimate_normals(cloud, k);
                assert_eq!(normals.len(), cloud.len());
                for n in normals {
                    assert_unit(n);
                }
            }
        }
        // Many coincident points (more than a k-d tree leaf holds) and
        // coordinates at the edge of `f32`.
        let crowd = vec![[0.1f32, 0.2, 0.3]; 500];
        let mut extreme: Vec<Point> = (0..100).map(|i| [i as f32, (i * i) as f32, 1.0]).collect();
        extreme[5] = [f32::MAX, 0.0, 0.0];
        extreme[6] = [f32::MIN, f32::MAX, f32::MAX];
        for cloud in [&crowd, &extreme] {
            for n in estimate_normals(cloud, 30) {
                assert_unit(n);
            }
        }
        let line_normals = estimate_normals(&line, 5);
        assert!(line_normals.iter().all(|n| n[0].abs() < 1e-6));
        assert_eq!(estimate_normals(&with_nan, 5)[3], FALLBACK_NORMAL);
        assert!(estimate_normals(&[], 30).is_empty());
    }

    #[test]
    fn neighbourhood_is_the_k_nearest_including_the_point() {
        // Two parallel planes 1 m apart: with k below one plane's size,
        // each point sees only its own plane, so every normal is ±z even
        // though the union's covariance is not.
        let mut points = Vec::new();
        for z in [0.0f32, 1.0] {
            for i in 0..10 {
                for j in 0..10 {
                    points.push([i as f32 * 0.01, j as f32 * 0.01, z]);
                }
            }
        }
        for n in estimate_normals(&points, 30) {
            assert!((n[2].abs() - 1.0).abs() < 1e-6, "{n:?}");
        }
    }
}
