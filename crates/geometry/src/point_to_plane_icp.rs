//! Robust point-to-plane ICP of depth points against a rigid object model,
//! the refinement step of model-based 6-D tracking.
//!
//! The model is a [`ModelCloud`] (surface samples with outward normals, in
//! the object's centred frame). A depth camera sees only the side of the
//! object that faces it, so each frame starts by keeping the model points
//! whose normals face the camera at the predicted pose ([`VisibleModel`]):
//! a scene point on the front wall of a thin object must not be matched to
//! the back wall a few millimetres behind it.
//!
//! Each iteration moves the scene points into the model frame, finds each
//! one's nearest visible model point (kiddo k-d tree), drops pairs farther
//! apart than a gate that shrinks from `max_correspondence_m` to
//! `inlier_distance_m` (so a coarse start still finds its matches and the
//! final fit ignores the hand, the table and other clutter), weighs the
//! rest with Tukey's biweight on the point-to-plane residual, and solves
//! the linearised 6×6 normal equations for a small twist of the model
//! frame. Marquardt damping on the diagonal keeps directions the visible
//! surface does not constrain (sliding along a plane, spinning a cylinder)
//! where the prediction put them instead of letting them drift. It stops
//! once the gate has shrunk fully and the update is below the thresholds.
//!
//! ICP can settle on clutter next to the object (a hand's palm against
//! its side) with a small residual. [`see_through_share`] checks a pose
//! against free space instead: where the depth image sees farther than
//! the model's surface, the model cannot be.
//!
//! Why hand-written: the Rust ICP crates we looked at (modern-icp,
//! threecrate-algorithms, kornia-icp) bring their own cloud types and other
//! versions of the linear-algebra and k-d tree crates than this workspace's
//! nalgebra 0.35 and kiddo 6, and none restricts the model to the side
//! that faces the camera or reports the inlier measures a tracker gates on.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::object_cloud::ModelCloud;
use crate::scene_cloud::{CameraIntrinsics, DepthPixels};
use crate::{GeometryError, Point};

/// Default first correspondence gate: covers a 2 cm / 15° start on a
/// hand-sized object (the surface moves at most ~3 cm).
pub const DEFAULT_MAX_CORRESPONDENCE_M: f64 = 0.03;
/// Default final gate and inlier distance: a few times the depth noise of
/// an L515 or D435 at half a metre (1–2 mm).
pub const DEFAULT_INLIER_DISTANCE_M: f64 = 0.005;
/// Default iteration cap.
pub const DEFAULT_MAX_ITERATIONS: usize = 20;
/// Gate factor per iteration: from 3 cm to 5 mm in four iterations.
pub const DEFAULT_GATE_SHRINK: f64 = 0.6;
/// Updates below this translation and rotation end the iterations.
pub const DEFAULT_CONVERGED_TRANSLATION_M: f64 = 1e-5;
/// See [`DEFAULT_CONVERGED_TRANSLATION_M`].
pub const DEFAULT_CONVERGED_ROTATION_RAD: f64 = 1e-4;
/// Fewer matched pairs than this cannot pin six degrees of freedom
/// against noise; the iteration stops with what it has.
pub const DEFAULT_MIN_CORRESPONDENCES: usize = 12;
/// A model point counts as facing the camera when the cosine between its
/// normal and the direction to the camera exceeds this. Slightly negative,
/// so that points just past the silhouette at the predicted pose (which may
/// be a few degrees off) still take part.
pub const DEFAULT_MIN_FACING_COSINE: f32 = -0.2;

/// Relative Marquardt damping added to the normal equations' diagonal.
const DIAGONAL_DAMPING: f64 = 1e-6;
/// Absolute floor of the damping, for a diagonal entry that is zero.
const DAMPING_FLOOR: f64 = 1e-12;

/// How the refinement runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpParameters {
    pub max_iterations: usize,
    /// Gate of the first iteration, metres.
    pub max_correspondence_m: f64,
    /// Gate of the last iterations and the inlier distance of the result.
    pub inlier_distance_m: f64,
    /// Factor applied to the gate after each iteration, in (0, 1].
    pub gate_shrink: f64,
    pub converged_translation_m: f64,
    pub converged_rotation_rad: f64,
    pub min_correspondences: usize,
}

impl Default for IcpParameters {
    fn default() -> Self {
        IcpParameters {
            max_iterations: DEFAULT_MAX_ITERATIONS,
            max_correspondence_m: DEFAULT_MAX_CORRESPONDENCE_M,
            inlier_distance_m: DEFAULT_INLIER_DISTANCE_M,
            gate_shrink: DEFAULT_GATE_SHRINK,
            converged_translation_m: DEFAULT_CONVERGED_TRANSLATION_M,
            converged_rotation_rad: DEFAULT_CONVERGED_ROTATION_RAD,
            min_correspondences: DEFAULT_MIN_CORRESPONDENCES,
        }
    }
}

impl IcpParameters {
    /// Checks every field is finite and in range.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let invalid = |name: &str, reason: &str| GeometryError::InvalidParameter {
            name: format!("icp.{name}"),
            reason: reason.to_owned(),
        };
        if self.max_iterations == 0 {
            return Err(invalid("max_iterations", "must be at least 1"));
        }
        if !(self.inlier_distance_m.is_finite() && self.inlier_distance_m > 0.0) {
            return Err(invalid("inlier_distance_m", "must be finite and > 0"));
        }
        if !(self.max_correspondence_m.is_finite()
            && self.max_correspondence_m >= self.inlier_distance_m)
        {
            return Err(invalid(
                "max_correspondence_m",
                "must be finite and at least inlier_distance_m",
            ));
        }
        if !(self.gate_shrink > 0.0 && self.gate_shrink <= 1.0) {
            return Err(invalid("gate_shrink", "must be in (0, 1]"));
        }
        for (name, value) in [
            ("converged_translation_m", self.converged_translation_m),
            ("converged_rotation_rad", self.converged_rotation_rad),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(invalid(name, "must be finite and >= 0"));
            }
        }
        Ok(())
    }
}

/// The model points that face the camera at one pose, indexed for
/// nearest-neighbour search, in the model's centred frame.
pub struct VisibleModel {
    points: Vec<Point>,
    normals: Vec<Point>,
    tree: ImmutableKdTree<f32, 3>,
}

impl std::fmt::Debug for VisibleModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisibleModel")
            .field("points", &self.points.len())
            .finish_non_exhaustive()
    }
}

impl VisibleModel {
    /// The points of `model` whose normal makes a cosine above
    /// `min_facing_cosine` with the direction to the camera, the camera
    /// being at `camera_in_model` (the camera origin in the model frame).
    /// An error when no point faces the camera or the model has no normals.
    pub fn facing(
        model: &ModelCloud,
        camera_in_model: &Point3<f64>,
        min_facing_cosine: f32,
    ) -> Result<Self, GeometryError> {
        Self::facing_unhidden(model, camera_in_model, min_facing_cosine, |_| false)
    }

    /// [`VisibleModel::facing`] less the points for which `hidden` is
    /// true: those the object's own surface hides from the camera, which
    /// facing the camera does not rule out (a lying cup's inner wall, seen
    /// through the outer one). Fitted to the depth, hidden points pull the
    /// pose toward the surface in front of them.
    pub fn facing_unhidden(
        model: &ModelCloud,
        camera_in_model: &Point3<f64>,
        min_facing_cosine: f32,
        hidden: impl Fn(&Point) -> bool,
    ) -> Result<Self, GeometryError> {
        if model.normals.len() != model.points.len() {
            return Err(GeometryError::InvalidParameter {
                name: "model".into(),
                reason: format!(
                    "{} points but {} normals",
                    model.points.len(),
                    model.normals.len()
                ),
            });
        }
        let camera = camera_in_model.coords.cast::<f32>();
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (p, n) in model.points.iter().zip(&model.normals) {
            let to_camera = camera - Vector3::new(p[0], p[1], p[2]);
            let distance = to_camera.norm();
            let facing = n[0] * to_camera.x + n[1] * to_camera.y + n[2] * to_camera.z;
            if distance > 0.0 && facing > min_facing_cosine * distance && !hidden(p) {
                points.push(*p);
                normals.push(*n);
            }
        }
        if points.is_empty() {
            return Err(GeometryError::Empty {
                what: "model side facing the camera".into(),
            });
        }
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&points).map_err(|e| {
            GeometryError::InvalidParameter {
                name: "model".into(),
                reason: format!("cannot index the model points: {e}"),
            }
        })?;
        Ok(VisibleModel {
            points,
            normals,
            tree,
        })
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The nearest visible model point to `q` (model frame): its index and
    /// squared distance.
    fn nearest(&self, q: &Point) -> (usize, f32) {
        let found = self
            .tree
            .query(q)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        (found.item as usize, found.distance)
    }
}

/// How well a pose explains the scene points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitQuality {
    /// Scene points within the inlier distance of the visible model.
    pub inliers: usize,
    /// `inliers` over all scene points given, 0..1.
    pub inlier_ratio: f64,
    /// RMS point-to-plane residual of the inliers, metres (0 without
    /// inliers).
    pub rms_residual_m: f64,
}

/// The outcome of [`refine_pose`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// The refined pose of the model's centred frame in the base frame.
    pub object_in_base: Isometry3<f64>,
    pub iterations: usize,
    /// The update fell below the thresholds with the gate fully shrunk.
    pub converged: bool,
    /// The fit at `object_in_base`, with the final inlier distance.
    pub fit: FitQuality,
}

/// Refines `initial_object_in_base` so that `scene_in_base` (depth points
/// near the object, base frame, metres) lies on the visible model surface.
/// Scene points with no model point within the current gate are ignored,
/// so the scene may hold clutter; with fewer than
/// `params.min_correspondences` matched pairs the pose stays where it is.
pub fn refine_pose(
    model: &VisibleModel,
    scene_in_base: &[Point],
    initial_object_in_base: &Isometry3<f64>,
    params: &IcpParameters,
) -> Result<IcpResult, GeometryError> {
    params.validate()?;
    if let Some(index) = scene_in_base
        .iter()
        .position(|p| p.iter().any(|c| !c.is_finite()))
    {
        return Err(GeometryError::NonFinite {
            what: "scene points".into(),
            index,
        });
    }
    let mut model_from_base = initial_object_in_base.inverse();
    let mut gate_m = params.max_correspondence_m;
    let mut iterations = 0;
    let mut converged = false;
    let mut stepped = false;
    let mut in_model = Vec::with_capacity(scene_in_base.len());
    while iterations < params.max_iterations {
        iterations += 1;
        transform_all(&model_from_base, scene_in_base, &mut in_model);
        let Some(twist) = solve_step(model, &in_model, gate_m, params.min_correspondences) else {
            break;
        };
        let rotation = UnitQuaternion::from_scaled_axis(twist.fixed_rows::<3>(0).into_owned());
        let translation = Vector3::new(twist[3], twist[4], twist[5]);
        let step = Isometry3::from_parts(Translation3::from(translation), rotation);
        model_from_base = step * model_from_base;
        stepped = true;
        let gate_final = gate_m <= params.inlier_distance_m;
        if gate_final
            && translation.norm() < params.converged_translation_m
            && rotation.angle() < params.converged_rotation_rad
        {
            converged = true;
            break;
        }
        gate_m = (gate_m * params.gate_shrink).max(params.inlier_distance_m);
    }
    let object_in_base = if stepped {
        model_from_base.inverse()
    } else {
        *initial_object_in_base
    };
    let fit = fit_quality(
        model,
        scene_in_base,
        &object_in_base,
        params.inlier_distance_m,
    );
    Ok(IcpResult {
        object_in_base,
        iterations,
        converged,
        fit,
    })
}

/// How well `object_in_base` explains `scene_in_base` without refining it
/// (a pose from an external estimator, say): inliers within
/// `inlier_distance_m` of the visible model and their RMS point-to-plane
/// residual.
pub fn fit_quality(
    model: &VisibleModel,
    scene_in_base: &[Point],
    object_in_base: &Isometry3<f64>,
    inlier_distance_m: f64,
) -> FitQuality {
    let mut in_model = Vec::with_capacity(scene_in_base.len());
    transform_all(&object_in_base.inverse(), scene_in_base, &mut in_model);
    let gate_squared = (inlier_distance_m * inlier_distance_m) as f32;
    let mut inliers = 0usize;
    let mut squared_sum = 0.0f64;
    for q in &in_model {
        let (index, distance_squared) = model.nearest(q);
        if distance_squared <= gate_squared {
            let r = plane_residual(q, &model.points[index], &model.normals[index]);
            inliers += 1;
            squared_sum += r * r;
        }
    }
    FitQuality {
        inliers,
        inlier_ratio: if in_model.is_empty() {
            0.0
        } else {
            inliers as f64 / in_model.len() as f64
        },
        rms_residual_m: if inliers == 0 {
            0.0
        } else {
            (squared_sum / inliers as f64).sqrt()
        },
    }
}

/// Model points count towards [`see_through_share`] only when they face
/// the camera this squarely: near the silhouette a sub-pixel error lands a
/// point on the background behind it.
pub const SEE_THROUGH_MIN_FACING_COSINE: f64 = 0.3;

/// The share of the visible model's points, placed at `object_in_base`,
/// behind which the depth image measures more than `tolerance_m` farther
/// (the camera sees through where the model claims a surface, so the
/// model is not there). Nearer depth (a hand in front, another part of the
/// object) does not count: occlusion is not evidence against a pose. Only
/// points squarely facing the camera and landing on a measured pixel take
/// part; `None` when none does.
pub fn see_through_share(
    model: &VisibleModel,
    object_in_base: &Isometry3<f64>,
    depth: DepthPixels<'_>,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
    tolerance_m: f64,
) -> Option<f64> {
    let camera_from_object = camera_in_base.inverse() * object_in_base;
    let (width, height) = (f64::from(intrinsics.width), f64::from(intrinsics.height));
    let mut measured = 0usize;
    let mut seen_through = 0usize;
    for (p, n) in model.points.iter().zip(&model.normals) {
        let p = camera_from_object * Point3::from(to_f64(p));
        let n = camera_from_object.rotation * to_f64(n);
        // Facing: the normal points back along the ray to the camera.
        if p.z <= 0.0 || -n.dot(&p.coords) < SEE_THROUGH_MIN_FACING_COSINE * p.coords.norm() {
            continue;
        }
        let u = (intrinsics.fx * p.x / p.z + intrinsics.cx).round();
        let v = (intrinsics.fy * p.y / p.z + intrinsics.cy).round();
        if !(u >= 0.0 && v >= 0.0 && u < width && v < height) {
            continue;
        }
        let Some(z_m) = depth.depth_m(v as usize * intrinsics.width as usize + u as usize) else {
            continue;
        };
        measured += 1;
        if f64::from(z_m) > p.z + tolerance_m {
            seen_through += 1;
        }
    }
    (measured > 0).then(|| seen_through as f64 / measured as f64)
}

/// One Gauss-Newton step: the twist (ω, t) of the model frame, in the model
/// frame, that best moves the gated pairs onto their tangent planes, or
/// `None` with too few pairs.
fn solve_step(
    model: &VisibleModel,
    in_model: &[Point],
    gate_m: f64,
    min_correspondences: usize,
) -> Option<Vector6<f64>> {
    let gate_squared = (gate_m * gate_m) as f32;
    let mut normal_matrix = Matrix6::<f64>::zeros();
    let mut gradient = Vector6::<f64>::zeros();
    let mut pairs = 0usize;
    for q in in_model {
        let (index, distance_squared) = model.nearest(q);
        if distance_squared > gate_squared {
            continue;
        }
        let n = to_f64(&model.normals[index]);
        let q64 = to_f64(q);
        let r = plane_residual(q, &model.points[index], &model.normals[index]);
        // Tukey's biweight with the gate as its width: full weight near the
        // plane, none at the gate, smooth in between.
        let u = r / gate_m;
        let weight = (1.0 - u * u).max(0.0).powi(2);
        if weight == 0.0 {
            continue;
        }
        // r(ω, t) ≈ r + (q × n)·ω + n·t for q moved by a small twist.
        let jacobian = {
            let c = q64.cross(&n);
            Vector6::new(c.x, c.y, c.z, n.x, n.y, n.z)
        };
        normal_matrix += weight * jacobian * jacobian.transpose();
        gradient += weight * r * jacobian;
        pairs += 1;
    }
    if pairs < min_correspondences.max(1) {
        return None;
    }
    for i in 0..6 {
        normal_matrix[(i, i)] += DIAGONAL_DAMPING * normal_matrix[(i, i)] + DAMPING_FLOOR;
    }
    let twist = normal_matrix.cholesky()?.solve(&(-gradient));
    twist.iter().all(|v| v.is_finite()).then_some(twist)
}

fn plane_residual(q: &Point, p: &Point, n: &Point) -> f64 {
    f64::from(n[0]) * (f64::from(q[0]) - f64::from(p[0]))
        + f64::from(n[1]) * (f64::from(q[1]) - f64::from(p[1]))
        + f64::from(n[2]) * (f64::from(q[2]) - f64::from(p[2]))
}

fn to_f64(p: &Point) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

fn transform_all(pose: &Isometry3<f64>, points: &[Point], out: &mut Vec<Point>) {
    let rotation = pose.rotation.to_rotation_matrix();
    let r = rotation.matrix().cast::<f32>();
    let t = pose.translation.vector.cast::<f32>();
    out.clear();
    out.extend(points.iter().map(|p| {
        let moved = r * Vector3::new(p[0], p[1], p[2]) + t;
        [moved.x, moved.y, moved.z]
    }));
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::surface_sampling::Shape;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A 10 × 6 × 4 cm box: flat faces constrain every direction once
    /// three of them are in view.
    fn box_model(samples: usize) -> ModelCloud {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let shape = Shape::Box {
            size: Vector3::new(0.10, 0.06, 0.04),
        };
        let (points, normals) = shape.sample_surface(samples, &mut rng).unwrap();
        ModelCloud {
            points: points
                .iter()
                .map(|p| p.coords.cast::<f32>().into())
                .collect(),
            normals: normals.iter().map(|n| n.cast::<f32>().into()).collect(),
        }
    }

    /// Scene points: the faces of the model that the camera sees, placed
    /// by `object_in_base`, with uniform noise of `noise_m`.
    fn visible_scene(
        model: &ModelCloud,
        object_in_base: &Isometry3<f64>,
        camera_in_base: &Point3<f64>,
        noise_m: f64,
        seed: u64,
    ) -> Vec<Point> {
        let camera_in_model = object_in_base.inverse_transform_point(camera_in_base);
        let visible = VisibleModel::facing(model, &camera_in_model, 0.1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        visible
            .points
            .iter()
            .map(|p| {
                let placed = object_in_base * Point3::new(p[0], p[1], p[2]).cast::<f64>();
                let jitter = Vector3::from_fn(|_, _| rng.random_range(-noise_m..=noise_m));
                let noisy = placed + jitter;
                [noisy.x as f32, noisy.y as f32, noisy.z as f32]
            })
            .collect()
    }

    fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        (
            (a.translation.vector - b.translation.vector).norm(),
            a.rotation.angle_to(&b.rotation),
        )
    }

    fn camera() -> Point3<f64> {
        Point3::new(0.3, -0.2, 0.6)
    }

    fn truth() -> Isometry3<f64> {
        Isometry3::new(Vector3::new(0.0, 0.0, 0.05), Vector3::new(0.3, -0.2, 0.5))
    }

    #[test]
    fn converges_from_2_cm_and_15_degrees() {
        let model = box_model(3000);
        let truth = truth();
        let scene = visible_scene(&model, &truth, &camera(), 0.0005, 1);
        let start = Isometry3::from_parts(
            Translation3::from(truth.translation.vector + Vector3::new(0.012, -0.012, 0.01)),
            UnitQuaternion::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.3)),
                15f64.to_radians(),
            ) * truth.rotation,
        );
        let (t0, r0) = pose_error(&start, &truth);
        assert!(t0 > 0.019 && r0 > 0.26, "{t0} {r0}");
        let camera_in_model = start.inverse_transform_point(&camera());
        let visible =
            VisibleModel::facing(&model, &camera_in_model, DEFAULT_MIN_FACING_COSINE).unwrap();
        let result = refine_pose(&visible, &scene, &start, &IcpParameters::default()).unwrap();
        let (t, r) = pose_error(&result.object_in_base, &truth);
        assert!(t < 0.002, "translation error {t} m");
        assert!(
            r < 1f64.to_radians(),
            "rotation error {} deg",
            r.to_degrees()
        );
        assert!(result.fit.inlier_ratio > 0.95, "{:?}", result.fit);
        assert!(result.fit.rms_residual_m < 0.001, "{:?}", result.fit);
    }

    #[test]
    fn clutter_beyond_the_gate_is_ignored_and_counted_as_outliers() {
        let model = box_model(3000);
        let truth = truth();
        let mut scene = visible_scene(&model, &truth, &camera(), 0.0005, 2);
        let object_points = scene.len();
        // A "hand": a square facing the camera, 9 cm from the object's
        // centre towards it (the box reaches at most 6.2 cm), holding as
        // many points again.
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let towards_camera = (camera() - Point3::from(truth.translation.vector)).normalize();
        let across = towards_camera.cross(&Vector3::z()).normalize();
        let up = towards_camera.cross(&across);
        for _ in 0..object_points {
            let spot = Point3::from(truth.translation.vector)
                + towards_camera * 0.09
                + across * rng.random_range(-0.04..0.04)
                + up * rng.random_range(-0.04..0.04);
            scene.push([spot.x as f32, spot.y as f32, spot.z as f32]);
        }
        let start = Isometry3::from_parts(
            Translation3::from(truth.translation.vector + Vector3::new(0.005, 0.004, -0.003)),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.06) * truth.rotation,
        );
        let visible = VisibleModel::facing(
            &model,
            &start.inverse_transform_point(&camera()),
            DEFAULT_MIN_FACING_COSINE,
        )
        .unwrap();
        let result = refine_pose(&visible, &scene, &start, &IcpParameters::default()).unwrap();
        let (t, r) = pose_error(&result.object_in_base, &truth);
        assert!(t < 0.002 && r < 1f64.to_radians(), "{t} {r}");
        assert!(
            (result.fit.inlier_ratio - 0.5).abs() < 0.05,
            "half the points are clutter: {:?}",
            result.fit
        );
    }

    #[test]
    fn only_the_side_facing_the_camera_is_kept() {
        let model = box_model(2000);
        // Camera straight above: only the +z face (and nothing below it).
        let above = Point3::new(0.0, 0.0, 1.0);
        let visible = VisibleModel::facing(&model, &above, 0.0).unwrap();
        assert!(visible.points.iter().all(|p| (p[2] - 0.02).abs() < 1e-6));
        assert!(visible.normals.iter().all(|n| n[2] > 0.99));
        let top_share = 0.10 * 0.06 / (2.0 * (0.10 * 0.06 + 0.10 * 0.04 + 0.06 * 0.04));
        let share = visible.len() as f64 / 2000.0;
        assert!((share - top_share).abs() < 0.03, "{share} vs {top_share}");
        let no_normals = ModelCloud {
            points: model.points.clone(),
            normals: Vec::new(),
        };
        assert!(VisibleModel::facing(&no_normals, &above, 0.0).is_err());

        // Half the top face hidden (as a rim hides a cup's inner wall).
        let unhidden = VisibleModel::facing_unhidden(&model, &above, 0.0, |p| p[0] < 0.0).unwrap();
        assert!(unhidden.points.iter().all(|p| p[0] >= 0.0 && p[2] > 0.019));
        let kept = unhidden.len() as f64 / visible.len() as f64;
        assert!((kept - 0.5).abs() < 0.1, "{kept}");
        assert!(VisibleModel::facing_unhidden(&model, &above, 0.0, |_| true).is_err());
    }

    #[test]
    fn too_few_pairs_leave_the_pose_and_report_no_inliers() {
        let model = box_model(500);
        let start = truth();
        let visible = VisibleModel::facing(
            &model,
            &start.inverse_transform_point(&camera()),
            DEFAULT_MIN_FACING_COSINE,
        )
        .unwrap();
        // Points far from the object: nothing within any gate.
        let far: Vec<Point> = (0..50).map(|i| [1.0 + i as f32 * 0.01, 2.0, 3.0]).collect();
        let result = refine_pose(&visible, &far, &start, &IcpParameters::default()).unwrap();
        assert_eq!(result.object_in_base, start);
        assert_eq!(result.fit.inliers, 0);
        assert_eq!(result.fit.inlier_ratio, 0.0);
        let empty = refine_pose(&visible, &[], &start, &IcpParameters::default()).unwrap();
        assert_eq!(empty.fit.inlier_ratio, 0.0);
        assert!(matches!(
            refine_pose(
                &visible,
                &[[f32::NAN, 0.0, 0.0]],
                &start,
                &IcpParameters::default()
            ),
            Err(GeometryError::NonFinite { index: 0, .. })
        ));
        let bad = IcpParameters {
            max_correspondence_m: 0.001,
            ..IcpParameters::default()
        };
        assert!(matches!(
            refine_pose(&visible, &far, &start, &bad),
            Err(GeometryError::InvalidParameter { name, .. }) if name == "icp.max_correspondence_m"
        ));
    }

    #[test]
    fn seeing_through_the_model_is_counted_and_occluders_are_not() {
        let model = box_model(3000);
        let intrinsics = CameraIntrinsics {
            width: 160,
            height: 120,
            fx: 150.0,
            fy: 150.0,
            cx: 80.0,
            cy: 60.0,
        };
        // Camera 0.5 m above, looking straight down at the box's top face.
        let camera_in_base = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.52),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let object = Isometry3::translation(0.0, 0.0, 0.0);
        let visible = VisibleModel::facing(
            &model,
            &object.inverse_transform_point(&Point3::new(0.0, 0.0, 0.52)),
            DEFAULT_MIN_FACING_COSINE,
        )
        .unwrap();
        let share = |depth_m: f32, pose: &Isometry3<f64>| {
            let depth = vec![depth_m; 160 * 120];
            see_through_share(
                &visible,
                pose,
                DepthPixels::Float32M(&depth),
                &intrinsics,
                &camera_in_base,
                0.01,
            )
        };
        // The top face is 0.5 m from the camera.
        assert_eq!(share(0.5, &object), Some(0.0));
        assert_eq!(share(0.3, &object), Some(0.0), "a hand in front");
        assert_eq!(
            share(0.6, &object),
            Some(1.0),
            "the table where the box should be"
        );
        let lifted = Isometry3::translation(0.0, 0.0, 0.05);
        assert_eq!(share(0.5, &lifted), Some(1.0), "model 5 cm too near");
        let empty = vec![0.0f32; 160 * 120];
        assert_eq!(
            see_through_share(
                &visible,
                &object,
                DepthPixels::Float32M(&empty),
                &intrinsics,
                &camera_in_base,
                0.01
            ),
            None
        );
    }

    #[test]
    fn a_plane_alone_does_not_slide_the_pose() {
        // Only the top face in view: x, y and the spin about z are free;
        // damping must keep them at the start instead of drifting.
        let model = box_model(3000);
        let truth = Isometry3::translation(0.0, 0.0, 0.05);
        let above = Point3::new(0.0, 0.0, 1.0);
        let camera_in_model = truth.inverse_transform_point(&above);
        let top = VisibleModel::facing(&model, &camera_in_model, 0.5).unwrap();
        let scene: Vec<Point> = top
            .points
            .iter()
            .map(|p| [p[0], p[1], p[2] + 0.05])
            .collect();
        let start = Isometry3::translation(0.003, -0.002, 0.053);
        let result = refine_pose(&top, &scene, &start, &IcpParameters::default()).unwrap();
        let moved = result.object_in_base.translation.vector;
        assert!((moved.z - 0.05).abs() < 2e-4, "height fitted: {moved}");
        assert!((moved.x - 0.003).abs() < 1e-3 && (moved.y + 0.002).abs() < 1e-3);
    }
}
