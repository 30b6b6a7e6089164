//! The paper's object-centric contact map, exact, with the authors'
//! constants.
//!
//! For each object point v with normal n, over all hand points p:
//!
//! ```text
//! d = ‖p − v‖,  a = |⟨(p − v) / (d + 1e-8), n⟩|
//! D(v) = min_p exp(γ·(1 − a))·d
//! C(v) = 1 − 2·(σ(θ·D(v)) − 0.5)        (= 2 / (1 + exp(θ·D)))
//! ```
//!
//! C is 1 where a hand point touches v and falls toward 0 with distance.
//! The authors compute D by brute force over all 1024 × 1024 pairs; here
//! the minimum is the same true minimum, found with far fewer pairs:
//!
//! - The hand points are packed, in Morton order, into buckets of 16
//!   structure-of-arrays lanes with their bounding boxes.
//! - A bucket's box gives a lower bound on every value inside it: the value
//!   grows with d and falls with |⟨p − v, n⟩|, so it is at least
//!   `d_min·exp(γ·(1 − min(‖n‖, t_max / d_min)))` with d_min the distance to
//!   the box and t_max the largest |⟨p − v, n⟩| over it. For γ ≥ 0 that is
//!   never below d_min, and it is the reason tangential hand points (a ≈ 0,
//!   penalised by e^γ) prune as well as facing ones.
//! - Per object point, the bucket with the smallest bound is evaluated
//!   first, then only the buckets whose bound is below the best value so
//!   far. Bounds carry a safety margin well above their `f32` rounding, so a
//!   bucket is never skipped that could hold the minimum.
//!
//! Values are computed in `f32` with a polynomial `exp` that vectorises;
//! the result matches a float64 brute force to ~1e-7 (tests check 1e-5).
//! Parameters outside the range where `f32` holds the exponentials (γ·‖n‖
//! above [`F32_MAX_EXPONENT`]) take an exact `f64` path instead.
//!
//! Built for AVX2 this kernel ran about 30% faster than on the SSE2
//! baseline (1024 × 1024 grasp: 0.8–1.0 ms against 1.2 ms). That is the
//! only kernel of the crate that gained, and it is already well inside its
//! 2 ms budget on SSE2, so there is no runtime dispatch (`multiversion`);
//! a deployment that knows its CPUs can get the same by building with
//! `-C target-cpu=x86-64-v3`.

use crate::Point;
use crate::error::GeometryError;
use crate::farthest_point_sampling::morton_order;
use crate::normals::{DEFAULT_NORMAL_NEIGHBORS, estimate_normals};

/// γ, the alignment scale of the aligned distance: the paper sets it to 1
/// and the authors' call sites pass 1 (the function default of 0.2 is
/// overridden).
pub const AUTHORS_GAMMA: f64 = 1.0;

/// θ, the sigmoid scale of the contact value: the authors' call sites pass
/// 10 (the function default of 5 is overridden).
pub const AUTHORS_THETA: f64 = 10.0;

/// The authors' normal estimation: Open3D KNN with k = 30.
pub const AUTHORS_NORMAL_NEIGHBORS: usize = DEFAULT_NORMAL_NEIGHBORS;

/// The authors' guard in the alignment term's denominator, metres.
pub const ALIGNMENT_EPSILON_M: f64 = 1e-8;

/// Largest |exponent| the `f32` path meets (γ·max(1, ‖n‖)): `exp` of it
/// stays far inside `f32` range even after multiplying by distances.
pub const F32_MAX_EXPONENT: f64 = 60.0;

/// Hand points per bucket: four SSE or two AVX2 registers per coordinate.
/// On the benchmark's grasp, 8 was about twice as slow (twice the bounds
/// per object point) and 32 no faster (looser boxes evaluate more pairs).
const HAND_LANES: usize = 16;
const _: () = assert!(HAND_LANES.is_power_of_two(), "min_of_lanes halves");

/// Relative safety margin on bucket bounds. Rounding in the `f32` bound and
/// in the `f32` values is ~1e-6 relative; pruning a little less is free.
const BOUND_MARGIN: f32 = 1e-4;

/// Slack added to t_max per metre of the coordinates involved, so that its
/// `f32` rounding cannot make the bound too high when d_min is tiny.
const DOT_SLACK_PER_M: f32 = 1e-6;

/// The contact map's constants.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactParameters {
    /// γ, the alignment scale (≥ 0, finite).
    pub gamma: f64,
    /// θ, the sigmoid scale, per metre (≥ 0, finite).
    pub theta: f64,
    /// k of the k-nearest-neighbour normal fit, when normals are estimated.
    pub normal_neighbors: usize,
}

impl Default for ContactParameters {
    /// The authors' values: γ = 1, θ = 10, k = 30.
    fn default() -> Self {
        ContactParameters {
            gamma: AUTHORS_GAMMA,
            theta: AUTHORS_THETA,
            normal_neighbors: AUTHORS_NORMAL_NEIGHBORS,
        }
    }
}

/// The contact value C(v) ∈ [0, 1] of every object point, in object order.
///
/// `object_normals` are used as given (one per object point; Open3D's are
/// unit length and unoriented, and the sign does not matter). Errors name
/// the input: an empty cloud, a normal count that differs from the object
/// count, a non-finite coordinate, or γ / θ negative or not finite.
pub fn contact_map(
    object_points: &[Point],
    object_normals: &[Point],
    hand_points: &[Point],
    params: &ContactParameters,
) -> Result<Vec<f32>, GeometryError> {
    validate_parameters(params)?;
    validate_cloud("object_points", object_points)?;
    validate_cloud("hand_points", hand_points)?;
    if object_normals.len() != object_points.len() {
        return Err(GeometryError::InvalidParameter {
            name: "object_normals".into(),
            reason: format!(
                "expected {} normals (one per object point), got {}",
                object_points.len(),
                object_normals.len()
            ),
        });
    }
    validate_finite("object_normals", object_normals)?;

    let max_normal_length = object_normals
        .iter()
        .map(|n| f64::from(length(n)))
        .fold(1.0, f64::max);
    let fits_f32 = params.gamma * max_normal_length <= F32_MAX_EXPONENT
        && u32::try_from(hand_points.len()).is_ok();
    let aligned_distances = if fits_f32 {
        let hand = HandBuckets::new(hand_points);
        let gamma = params.gamma as f32;
        let mut scratch = vec![0.0f32; hand.len()];
        object_points
            .iter()
            .zip(object_normals)
            .map(|(v, n)| f64::from(hand.min_aligned_distance(*v, *n, gamma, &mut scratch)))
            .collect::<Vec<f64>>()
    } else {
        object_points
            .iter()
            .zip(object_normals)
            .map(|(v, n)| min_aligned_distance_f64(*v, *n, hand_points, params.gamma))
            .collect()
    };
    Ok(aligned_distances
        .into_iter()
        .map(|d| contact_value(d, params.theta))
        .collect())
}

/// [`contact_map`] with the object normals estimated as the authors do
/// (k-nearest-neighbour PCA with `params.normal_neighbors`, unoriented).
pub fn contact_map_estimating_normals(
    object_points: &[Point],
    hand_points: &[Point],
    params: &ContactParameters,
) -> Result<Vec<f32>, GeometryError> {
    validate_parameters(params)?;
    if params.normal_neighbors < 3 {
        return Err(GeometryError::InvalidParameter {
            name: "normal_neighbors".into(),
            reason: format!(
                "{} is too few: a plane fit needs at least 3 neighbours",
                params.normal_neighbors
            ),
        });
    }
    validate_cloud("object_points", object_points)?;
    validate_cloud("hand_points", hand_points)?;
    let normals = estimate_normals(object_points, params.normal_neighbors);
    contact_map(object_points, &normals, hand_points, params)
}

/// C = 1 − 2·(σ(θ·D) − 0.5), written as 2 / (1 + e^{θD}), which is the same
/// number without the cancellation of 1 − 2σ near contact.
fn contact_value(aligned_distance_m: f64, theta: f64) -> f32 {
    (2.0 / (1.0 + (theta * aligned_distance_m).exp())) as f32
}

fn validate_parameters(params: &ContactParameters) -> Result<(), GeometryError> {
    for (name, value) in [("gamma", params.gamma), ("theta", params.theta)] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(GeometryError::InvalidParameter {
                name: name.into(),
                reason: format!("must be finite and non-negative, got {value}"),
            });
        }
    }
    Ok(())
}

fn validate_cloud(what: &str, points: &[Point]) -> Result<(), GeometryError> {
    if points.is_empty() {
        return Err(GeometryError::Empty { what: what.into() });
    }
    validate_finite(what, points)
}

fn validate_finite(what: &str, points: &[Point]) -> Result<(), GeometryError> {
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        Some(index) => Err(GeometryError::NonFinite {
            what: what.into(),
            index,
        }),
        None => Ok(()),
    }
}

/// The smallest of the lanes by halving, so that the reduction stays in
/// vector registers (a left-to-right fold is a chain of scalar `minss`).
#[inline(always)]
fn min_of_lanes(mut values: [f32; HAND_LANES]) -> f32 {
    let mut width = HAND_LANES / 2;
    while width > 0 {
        for lane in 0..width {
            let other = values[lane + width];
            values[lane] = if other < values[lane] {
                other
            } else {
                values[lane]
            };
        }
        width /= 2;
    }
    values[0]
}

/// `max` as a compare and select, which vectorises without the NaN
/// handling of `f32::max`; no NaN reaches it (inputs are validated).
#[inline(always)]
fn select_max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

fn length(v: &Point) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The exact `f64` path for parameters past the `f32` range: every hand
/// point, skipping those whose distance alone already rules them out.
fn min_aligned_distance_f64(v: Point, n: Point, hand_points: &[Point], gamma: f64) -> f64 {
    let n = n.map(f64::from);
    let normal_length = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    // a ≤ ‖n‖, so every value is at least d·exp(γ(1 − ‖n‖)).
    let floor_factor = (gamma * (1.0 - normal_length)).exp();
    let mut best = f64::INFINITY;
    for p in hand_points {
        let d_vec: [f64; 3] = std::array::from_fn(|i| f64::from(p[i]) - f64::from(v[i]));
        let d = (d_vec[0] * d_vec[0] + d_vec[1] * d_vec[1] + d_vec[2] * d_vec[2]).sqrt();
        if d * floor_factor >= best {
            continue;
        }
        let dot = d_vec[0] * n[0] + d_vec[1] * n[1] + d_vec[2] * n[2];
        let a = dot.abs() / (d + ALIGNMENT_EPSILON_M);
        best = best.min((gamma * (1.0 - a)).exp() * d);
    }
    best
}

/// The hand cloud as buckets of structure-of-arrays lanes, with each
/// bucket's box as its corners (for distances) and as centre and half
/// extent (for the spread of ⟨p − v, n⟩), in separate arrays so that the
/// bounds vectorise across buckets.
struct HandBuckets {
    x_m: Vec<[f32; HAND_LANES]>,
    y_m: Vec<[f32; HAND_LANES]>,
    z_m: Vec<[f32; HAND_LANES]>,
    lo_m: [Vec<f32>; 3],
    hi_m: [Vec<f32>; 3],
    centre_m: [Vec<f32>; 3],
    half_m: [Vec<f32>; 3],
}

impl HandBuckets {
    fn new(hand_points: &[Point]) -> Self {
        let order = morton_order(hand_points);
        let count = order.len().div_ceil(HAND_LANES);
        let mut buckets = HandBuckets {
            x_m: Vec::with_capacity(count),
            y_m: Vec::with_capacity(count),
            z_m: Vec::with_capacity(count),
            lo_m: std::array::from_fn(|_| Vec::with_capacity(count)),
            hi_m: std::array::from_fn(|_| Vec::with_capacity(count)),
            centre_m: std::array::from_fn(|_| Vec::with_capacity(count)),
            half_m: std::array::from_fn(|_| Vec::with_capacity(count)),
        };
        for members in order.chunks(HAND_LANES) {
            // Unused lanes repeat the first point: a duplicate cannot change
            // a minimum, and the box stays the same.
            let first = hand_points[members[0] as usize];
            let mut lanes = [
                [first[0]; HAND_LANES],
                [first[1]; HAND_LANES],
                [first[2]; HAND_LANES],
            ];
            let mut lo = first;
            let mut hi = first;
            for (lane, &index) in members.iter().enumerate() {
                let p = hand_points[index as usize];
                for axis in 0..3 {
                    lanes[axis][lane] = p[axis];
                    lo[axis] = lo[axis].min(p[axis]);
                    hi[axis] = hi[axis].max(p[axis]);
                }
            }
            let [x, y, z] = lanes;
            buckets.x_m.push(x);
            buckets.y_m.push(y);
            buckets.z_m.push(z);
            for axis in 0..3 {
                buckets.lo_m[axis].push(lo[axis]);
                buckets.hi_m[axis].push(hi[axis]);
                let centre = 0.5 * (lo[axis] + hi[axis]);
                buckets.centre_m[axis].push(centre);
                // Rounded up so that the box of centre ± half covers both
                // corners despite the rounding of the centre.
                let half = (hi[axis] - centre).max(centre - lo[axis]);
                buckets.half_m[axis].push(half * (1.0 + 1e-6) + f32::MIN_POSITIVE);
            }
        }
        buckets
    }

    fn len(&self) -> usize {
        self.x_m.len()
    }

    /// min over the hand of exp(γ(1 − a))·d for one object point, in `f32`.
    /// `bounds` is scratch of one value per bucket.
    fn min_aligned_distance(&self, v: Point, n: Point, gamma: f32, bounds: &mut [f32]) -> f32 {
        self.lower_bounds(v, n, gamma, bounds);
        let mut first = 0;
        for (b, &bound) in bounds.iter().enumerate() {
            if bound < bounds[first] {
                first = b;
            }
        }
        let mut best = self.bucket_minimum(first, v, n, gamma);
        for (b, &bound) in bounds.iter().enumerate() {
            if bound < best && b != first {
                best = best.min(self.bucket_minimum(b, v, n, gamma));
            }
        }
        best
    }

    /// A lower bound on the values of each bucket (see the module docs),
    /// lowered by [`BOUND_MARGIN`].
    fn lower_bounds(&self, v: Point, n: Point, gamma: f32, bounds: &mut [f32]) {
        let count = bounds.len();
        let normal_length = length(&n);
        let abs_n = n.map(f32::abs);
        // Equal-length slices let LLVM drop the bounds checks and vectorise
        // across buckets.
        let lo: [&[f32]; 3] = std::array::from_fn(|axis| &self.lo_m[axis][..count]);
        let hi: [&[f32]; 3] = std::array::from_fn(|axis| &self.hi_m[axis][..count]);
        let centre: [&[f32]; 3] = std::array::from_fn(|axis| &self.centre_m[axis][..count]);
        let half: [&[f32]; 3] = std::array::from_fn(|axis| &self.half_m[axis][..count]);
        for b in 0..count {
            let mut gap2 = 0.0;
            let mut centre_dot = 0.0;
            let mut spread = 0.0;
            let mut extent = 0.0;
            for axis in 0..3 {
                let below = lo[axis][b] - v[axis];
                let above = v[axis] - hi[axis][b];
                let gap = select_max(select_max(below, above), 0.0);
                gap2 += gap * gap;
                let offset = centre[axis][b] - v[axis];
                centre_dot += offset * n[axis];
                spread += half[axis][b] * abs_n[axis];
                extent += offset.abs() + half[axis][b];
            }
            let distance = gap2.sqrt();
            let t_max = centre_dot.abs() + spread + DOT_SLACK_PER_M * extent;
            // Inside the box (distance 0) the bound is 0 whatever the ratio;
            // the division's 0/0 there is replaced.
            let ratio = t_max / distance;
            let ratio = if ratio < normal_length {
                ratio
            } else {
                normal_length
            };
            let bound = distance * exp_f32(gamma * (1.0 - ratio)) * (1.0 - BOUND_MARGIN);
            bounds[b] = if distance > 0.0 { bound } else { 0.0 };
        }
    }

    /// The exact minimum over one bucket's lanes, the formula lane by lane.
    #[inline]
    fn bucket_minimum(&self, b: usize, v: Point, n: Point, gamma: f32) -> f32 {
        let (xs, ys, zs) = (&self.x_m[b], &self.y_m[b], &self.z_m[b]);
        let epsilon = ALIGNMENT_EPSILON_M as f32;
        let mut values = [0.0f32; HAND_LANES];
        for lane in 0..HAND_LANES {
            let dx = xs[lane] - v[0];
            let dy = ys[lane] - v[1];
            let dz = zs[lane] - v[2];
            let d = (dx * dx + dy * dy + dz * dz).sqrt();
            let dot = dx * n[0] + dy * n[1] + dz * n[2];
            let a = dot.abs() / (d + epsilon);
            values[lane] = exp_f32(gamma * (1.0 - a)) * d;
        }
        min_of_lanes(values)
    }
}

/// e^x for |x| ≤ [`F32_MAX_EXPONENT`] to a few ulp (within 5e-7 relative,
/// tested), in operations that vectorise (libm's `expf` does not):
/// x = k·ln 2 + r with |r| ≤ ln 2 / 2, a degree-7 Taylor polynomial for e^r
/// (truncation below 6e-9 there), and 2^k assembled in the exponent bits.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    // Adding and subtracting 1.5·2^23 rounds to the nearest integer in the
    // FPU's rounding, without `round`, which SSE2 lacks.
    const ROUND_TO_INTEGER: f32 = 12_582_912.0;
    // ln 2 split so that k·LN2_HIGH is exact for the k that occur.
    const LN2_HIGH: f32 = 0.693_145_75;
    const LN2_LOW: f32 = 1.428_606_8e-6;
    let limit = F32_MAX_EXPONENT as f32;
    let x = if x > limit { limit } else { x };
    let x = if x < -limit { -limit } else { x };
    let shifted = x * std::f32::consts::LOG2_E + ROUND_TO_INTEGER;
    let k = shifted - ROUND_TO_INTEGER;
    let r = (x - k * LN2_HIGH) - k * LN2_LOW;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    // k also sits in the low mantissa bits of `shifted`; taking it from
    // there keeps the lanes vectorised (`k as i32` is a scalar saturating
    // conversion per lane).
    let k_bits = shifted.to_bits().wrapping_sub(ROUND_TO_INTEGER.to_bits());
    let two_to_k = f32::from_bits(k_bits.wrapping_add(127) << 23);
    p * two_to_k
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The definition, pair by pair, in `f64`.
    fn brute_force(
        object: &[Point],
        normals: &[Point],
        hand: &[Point],
        gamma: f64,
        theta: f64,
    ) -> Vec<f64> {
        object
            .iter()
            .zip(normals)
            .map(|(v, n)| {
                let mut best = f64::INFINITY;
                for p in hand {
                    let diff: Vec<f64> =
                        (0..3).map(|i| f64::from(p[i]) - f64::from(v[i])).collect();
                    let d = diff.iter().map(|x| x * x).sum::<f64>().sqrt();
                    let dot: f64 = (0..3).map(|i| diff[i] / (d + 1e-8) * f64::from(n[i])).sum();
                    best = best.min((gamma * (1.0 - dot.abs())).exp() * d);
                }
                let sigmoid = 1.0 / (1.0 + (-theta * best).exp());
                1.0 - 2.0 * (sigmoid - 0.5)
            })
            .collect()
    }

    fn random_unit(rng: &mut ChaCha8Rng) -> Point {
        loop {
            let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let len = length(&v);
            if len > 0.1 && len < 1.0 {
                return v.map(|c| c / len);
            }
        }
    }

    fn sphere(
        rng: &mut ChaCha8Rng,
        centre: Point,
        radius_m: f32,
        count: usize,
    ) -> (Vec<Point>, Vec<Point>) {
        let normals: Vec<Point> = (0..count).map(|_| random_unit(rng)).collect();
        let points = normals
            .iter()
            .map(|n| std::array::from_fn(|i| centre[i] + radius_m * n[i]))
            .collect();
        (points, normals)
    }

    fn assert_matches(
        object: &[Point],
        normals: &[Point],
        hand: &[Point],
        params: &ContactParameters,
    ) {
        let fast = contact_map(object, normals, hand, params).unwrap();
        let reference = brute_force(object, normals, hand, params.gamma, params.theta);
        assert_eq!(fast.len(), reference.len());
        for (i, (&c, &r)) in fast.iter().zip(&reference).enumerate() {
            assert!((f64::from(c) - r).abs() <= 1e-5, "point {i}: {c} vs {r}");
            assert!((0.0..=1.0).contains(&c));
        }
    }

    #[test]
    fn matches_float64_brute_force_on_random_clouds() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &(objects, hands, scale) in &[
            (1, 1, 0.1f32),
            (50, 7, 0.1),
            (300, 1024, 0.2),
            (1024, 333, 0.05),
        ] {
            let object: Vec<Point> = (0..objects)
                .map(|_| std::array::from_fn(|_| rng.random_range(-scale..scale)))
                .collect();
            let normals: Vec<Point> = (0..objects).map(|_| random_unit(&mut rng)).collect();
            let hand: Vec<Point> = (0..hands)
                .map(|_| std::array::from_fn(|_| rng.random_range(-scale..scale) + 0.02))
                .collect();
            assert_matches(&object, &normals, &hand, &ContactParameters::default());
            let other = ContactParameters {
                gamma: 0.2,
                theta: 5.0,
                ..Default::default()
            };
            assert_matches(&object, &normals, &hand, &other);
        }
    }

    #[test]
    fn matches_float64_brute_force_on_a_grasp() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let centre = [-0.15, -0.55, 0.2];
        let radius_m = 0.04;
        let (object, normals) = sphere(&mut rng, centre, radius_m, 1024);
        // A cluster pressed onto one side of the sphere (some points inside,
        // some touching, some a few millimetres off) and a second one a few
        // centimetres away.
        let mut hand = Vec::new();
        for offset_m in [0.0f32, 0.05] {
            for _ in 0..512 {
                let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-0.02..0.02));
                hand.push([
                    centre[0] + radius_m + offset_m + d[0],
                    centre[1] + d[1],
                    centre[2] + d[2],
                ]);
            }
        }
        // Exactly coincident hand and object points.
        hand.extend_from_slice(&object[..5]);
        let params = ContactParameters::default();
        assert_matches(&object, &normals, &hand, &params);
        let map = contact_map(&object, &normals, &hand, &params).unwrap();
        for value in &map[..5] {
            assert_eq!(*value, 1.0);
        }
        // Large γ takes the f64 path, still exact.
        assert_matches(
            &object[..200],
            &normals[..200],
            &hand,
            &ContactParameters {
                gamma: 80.0,
                ..params
            },
        );
    }

    #[test]
    fn matches_float64_brute_force_at_many_scales_and_normal_lengths() {
        // Pruning bounds are the risky part: tiny and huge clouds, object
        // points inside the hand cloud, and normals that are not unit
        // length (zero included) must all still give the true minimum.
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for trial in 0..24 {
            let scale = [1e-3f32, 1e-2, 0.1, 1.0, 5.0][trial % 5];
            let offset = [0.0f32, 0.5, -2.0][trial % 3] * scale;
            let object: Vec<Point> = (0..200)
                .map(|_| std::array::from_fn(|_| rng.random_range(-scale..scale)))
                .collect();
            let normals: Vec<Point> = (0..200)
                .map(|i| {
                    let length = match i % 4 {
                        0 => 1.0,
                        1 => 0.0,
                        2 => rng.random_range(0.0..1.0),
                        _ => rng.random_range(1.0..3.0),
                    };
                    random_unit(&mut rng).map(|c| c * length)
                })
                .collect();
            let hand: Vec<Point> = (0..700)
                .map(|_| std::array::from_fn(|_| rng.random_range(-scale..scale) + offset))
                .collect();
            for gamma in [0.0, 1.0, 7.5] {
                let params = ContactParameters {
                    gamma,
                    ..Default::default()
                };
                assert_matches(&object, &normals, &hand, &params);
            }
        }
    }

    #[test]
    fn decreases_with_distance() {
        let object = [[0.0f32, 0.0, 0.0]];
        let normals = [[0.0f32, 0.0, 1.0]];
        let params = ContactParameters::default();
        let mut previous = f32::INFINITY;
        for step in 0..40 {
            let hand = [[0.0f32, 0.0, step as f32 * 0.01]];
            let c = contact_map(&object, &normals, &hand, &params).unwrap()[0];
            assert!(c < previous || (step == 0 && c == 1.0), "step {step}: {c}");
            assert!((0.0..=1.0).contains(&c));
            previous = c;
        }
        // Along the normal the value is 2/(1 + e^{θd}); sideways e^γ further.
        let along = contact_map(&object, &normals, &[[0.0, 0.0, 0.05]], &params).unwrap()[0];
        let sideways = contact_map(&object, &normals, &[[0.05, 0.0, 0.0]], &params).unwrap()[0];
        assert!((f64::from(along) - 2.0 / (1.0 + (0.5f64).exp())).abs() < 1e-6);
        assert!(
            (f64::from(sideways) - 2.0 / (1.0 + (0.5 * std::f64::consts::E).exp())).abs() < 1e-6
        );
    }

    #[test]
    fn estimating_normals_matches_brute_force_with_those_normals() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (object, _) = sphere(&mut rng, [0.0, 0.0, 0.0], 0.05, 400);
        let hand: Vec<Point> = (0..300)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.03..0.08)))
            .collect();
        let params = ContactParameters::default();
        let normals = estimate_normals(&object, params.normal_neighbors);
        let estimated = contact_map_estimating_normals(&object, &hand, &params).unwrap();
        assert_eq!(
            estimated,
            contact_map(&object, &normals, &hand, &params).unwrap()
        );
    }

    #[test]
    fn bad_inputs_are_errors_naming_the_input() {
        let p = [[0.0f32; 3]; 4];
        let n = [[0.0f32, 0.0, 1.0]; 4];
        let ok = ContactParameters::default();
        let name = |r: Result<Vec<f32>, GeometryError>| match r {
            Err(GeometryError::InvalidParameter { name, .. }) => name,
            Err(GeometryError::Empty { what }) => what,
            Err(GeometryError::NonFinite { what, index }) => format!("{what}[{index}]"),
            other => panic!("unexpected {other:?}"),
        };
        assert_eq!(name(contact_map(&[], &[], &p, &ok)), "object_points");
        assert_eq!(name(contact_map(&p, &n, &[], &ok)), "hand_points");
        assert_eq!(name(contact_map(&p, &n[..3], &p, &ok)), "object_normals");
        let mut bad = p;
        bad[2][1] = f32::NAN;
        assert_eq!(name(contact_map(&bad, &n, &p, &ok)), "object_points[2]");
        assert_eq!(name(contact_map(&p, &n, &bad, &ok)), "hand_points[2]");
        let mut bad_n = n;
        bad_n[3][0] = f32::INFINITY;
        assert_eq!(name(contact_map(&p, &bad_n, &p, &ok)), "object_normals[3]");
        for (gamma, theta, which) in [
            (-1.0, 10.0, "gamma"),
            (f64::NAN, 10.0, "gamma"),
            (1.0, f64::INFINITY, "theta"),
            (1.0, -2.0, "theta"),
        ] {
            let params = ContactParameters { gamma, theta, ..ok };
            assert_eq!(name(contact_map(&p, &n, &p, &params)), which);
            assert_eq!(name(contact_map_estimating_normals(&p, &p, &params)), which);
        }
        let few = ContactParameters {
            normal_neighbors: 2,
            ..ok
        };
        assert_eq!(
            name(contact_map_estimating_normals(&p, &p, &few)),
            "normal_neighbors"
        );
        assert_eq!(
            name(contact_map_estimating_normals(&[], &p, &ok)),
            "object_points"
        );
    }

    #[test]
    fn exp_f32_is_accurate_over_its_range() {
        let mut x = -F32_MAX_EXPONENT as f32;
        while x <= F32_MAX_EXPONENT as f32 {
            let exact = f64::from(x).exp();
            let approx = f64::from(exp_f32(x));
            assert!(
                ((approx - exact) / exact).abs() < 5e-7,
                "{x}: {approx} vs {exact}"
            );
            x += 0.0137;
        }
        assert_eq!(exp_f32(0.0), 1.0);
    }
}
