//! The baselines' scene cloud (DP3 style): back-project one depth frame
//! through a pinhole camera, move it into the robot base frame, crop it to
//! the workspace box and reduce it to a fixed size by farthest-point
//! sampling.
//!
//! The paper (RealSense L515, 640×480, depth aligned to colour) crops to
//! x ∈ [−0.4, 0.1] m, y ∈ [−0.7, −0.4] m, z ∈ [0.1, 0.51] m in the base
//! frame and samples 1024 points; CordViP itself does not use this cloud,
//! the baselines it is compared with do.
//!
//! Back-projection is done in `f32` (depth sensors resolve millimetres;
//! `f32` keeps well under a micrometre at these ranges) with the camera
//! rotation folded into per-column and per-row ray terms, so each pixel
//! costs two multiply-adds per axis before the crop test.

use nalgebra::Isometry3;

use crate::Point;
use crate::error::GeometryError;
use crate::farthest_point_sampling::farthest_point_sampling;

/// The paper's crop box, base frame, metres.
pub const PAPER_WORKSPACE_MIN_M: [f64; 3] = [-0.4, -0.7, 0.1];
/// See [`PAPER_WORKSPACE_MIN_M`].
pub const PAPER_WORKSPACE_MAX_M: [f64; 3] = [0.1, -0.4, 0.51];

/// The baselines' scene cloud size.
pub const DEFAULT_SCENE_POINTS: usize = 1024;

/// How far outside the image the principal point may lie, as a fraction of
/// the image size: off-centre crops move it, but a principal point a whole
/// image away is a unit or ordering mistake.
pub const PRINCIPAL_POINT_MARGIN_FRACTION: f64 = 0.5;

/// Pinhole intrinsics of the depth image, pixels. Camera frame: x right,
/// y down, z forward (the optical axis), as Open3D and ROS optical frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    /// Checks the size is non-zero, the focal lengths positive and finite,
    /// and the principal point inside the image or within
    /// [`PRINCIPAL_POINT_MARGIN_FRACTION`] of it.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let invalid = |name: &str, reason: String| GeometryError::InvalidParameter {
            name: format!("intrinsics.{name}"),
            reason,
        };
        if self.width == 0 || self.height == 0 {
            return Err(invalid(
                "width",
                format!("image size {}×{} is empty", self.width, self.height),
            ));
        }
        for (name, focal) in [("fx", self.fx), ("fy", self.fy)] {
            if !(focal.is_finite() && focal > 0.0) {
                return Err(invalid(
                    name,
                    format!("focal length must be positive and finite, got {focal}"),
                ));
            }
        }
        for (name, centre, size) in [("cx", self.cx, self.width), ("cy", self.cy, self.height)] {
            let margin = PRINCIPAL_POINT_MARGIN_FRACTION * f64::from(size);
            if !(centre.is_finite() && centre >= -margin && centre <= f64::from(size) + margin) {
                return Err(invalid(
                    name,
                    format!(
                        "principal point {centre} px is not within the {size}-px image \
                         (± {margin} px)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Pixels in one frame.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// One depth frame, row-major, `width × height` values. 0, NaN and ±∞ mean
/// "no measurement" (negative values are dropped too).
#[derive(Debug, Clone, Copy)]
pub enum DepthPixels<'a> {
    /// Integer depth as sensors send it; `unit_m` metres per count (0.001
    /// for millimetres, 0.00025 for the L515's default scale).
    Uint16 { data: &'a [u16], unit_m: f64 },
    /// Depth in metres.
    Float32M(&'a [f32]),
}

impl DepthPixels<'_> {
    fn len(&self) -> usize {
        match self {
            DepthPixels::Uint16 { data, .. } => data.len(),
            DepthPixels::Float32M(data) => data.len(),
        }
    }

    /// The depth of pixel `index` (row-major) in metres, or `None` where it
    /// holds no measurement or lies past the end.
    pub fn depth_m(&self, index: usize) -> Option<f32> {
        let z = match self {
            DepthPixels::Uint16 { data, unit_m } => f32::from(*data.get(index)?) * *unit_m as f32,
            DepthPixels::Float32M(data) => *data.get(index)?,
        };
        (z > 0.0 && z.is_finite()).then_some(z)
    }
}

/// Depth samples owned by their frame (decoded from the wire): what a
/// [`DepthPixels`] borrows.
#[derive(Debug, Clone)]
pub enum OwnedDepth {
    Uint16 { data: Vec<u16>, unit_m: f64 },
    Float32M(Vec<f32>),
}

impl OwnedDepth {
    pub fn pixels(&self) -> DepthPixels<'_> {
        match self {
            Self::Uint16 { data, unit_m } => DepthPixels::Uint16 {
                data,
                unit_m: *unit_m,
            },
            Self::Float32M(data) => DepthPixels::Float32M(data),
        }
    }
}

/// One depth frame with what lifts it into the base frame: the camera's
/// intrinsics and its pose.
#[derive(Debug, Clone)]
pub struct CameraDepth {
    pub intrinsics: CameraIntrinsics,
    pub camera_in_base: Isometry3<f64>,
    pub depth: OwnedDepth,
}

/// An axis-aligned crop box in the base frame, metres, bounds inclusive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorkspaceBox {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl Default for WorkspaceBox {
    /// The paper's box: x ∈ [−0.4, 0.1], y ∈ [−0.7, −0.4], z ∈ [0.1, 0.51].
    fn default() -> Self {
        WorkspaceBox {
            min_m: PAPER_WORKSPACE_MIN_M,
            max_m: PAPER_WORKSPACE_MAX_M,
        }
    }
}

impl WorkspaceBox {
    /// Checks the bounds are finite and `min ≤ max` on every axis.
    pub fn validate(&self) -> Result<(), GeometryError> {
        for axis in 0..3 {
            let (lo, hi) = (self.min_m[axis], self.max_m[axis]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(GeometryError::InvalidParameter {
                    name: "workspace_box".into(),
                    reason: format!(
                        "axis {} needs finite min ≤ max, got [{lo}, {hi}] m",
                        ["x", "y", "z"][axis]
                    ),
                });
            }
        }
        Ok(())
    }
}

/// A scene cloud of exactly the requested size, base frame, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCloud {
    /// FPS samples of the cropped points (start index 0), repeated
    /// cyclically when the box held fewer points than asked for.
    pub points: Vec<Point>,
    /// How many depth points fell inside the box before sampling.
    pub points_in_box: usize,
}

/// Every measured depth pixel back-projected (x = (u − cx)·z/fx,
/// y = (v − cy)·z/fy, z forward, u, v the pixel's column and row), moved
/// into the base frame by `camera_in_base` (the camera's pose in the base
/// frame, mapping camera-frame points to base-frame points), and kept if it
/// lies inside `workspace`. Points are in pixel order.
pub fn depth_to_points_in_box(
    depth: DepthPixels<'_>,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
    workspace: &WorkspaceBox,
) -> Result<Vec<Point>, GeometryError> {
    depth_to_points_in_window(
        depth,
        intrinsics,
        camera_in_base,
        workspace,
        &PixelWindow::full(intrinsics),
    )
}

/// [`depth_to_points_in_box`] restricted to the pixels of `window` (every
/// `window.stride`-th column and row of it), so that a crop known in the
/// image (an object's projected bounding sphere) costs only its own pixels.
pub fn depth_to_points_in_window(
    depth: DepthPixels<'_>,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
    workspace: &WorkspaceBox,
    window: &PixelWindow,
) -> Result<Vec<Point>, GeometryError> {
    intrinsics.validate()?;
    workspace.validate()?;
    validate_pose(camera_in_base)?;
    window.validate(intrinsics)?;
    if depth.len() != intrinsics.pixel_count() {
        return Err(GeometryError::InvalidParameter {
            name: "depth".into(),
            reason: format!(
                "expected {} values ({}×{}), got {}",
                intrinsics.pixel_count(),
                intrinsics.width,
                intrinsics.height,
                depth.len()
            ),
        });
    }
    if let DepthPixels::Uint16 { unit_m, .. } = depth
        && !(unit_m.is_finite() && unit_m > 0.0)
    {
        return Err(GeometryError::InvalidParameter {
            name: "depth.unit_m".into(),
            reason: format!("must be positive and finite, got {unit_m}"),
        });
    }

    let rays = RayTerms::new(intrinsics, camera_in_base, window);
    let crop = Crop::new(workspace);
    let width = intrinsics.width as usize;
    let stride = window.stride as usize;
    let columns = window.columns.start as usize..window.columns.end as usize;
    let mut points = Vec::new();
    let mut z_row_m = vec![0.0f32; rays.column_m[0].len()];
    for (row_index, row) in window
        .rows
        .clone()
        .step_by(stride)
        .map(|v| v as usize)
        .enumerate()
    {
        let pixels = row * width + columns.start..row * width + columns.end;
        match depth {
            DepthPixels::Uint16 { data, unit_m } => {
                let unit_m = unit_m as f32;
                for (z, &count) in z_row_m.iter_mut().zip(data[pixels].iter().step_by(stride)) {
                    *z = f32::from(count) * unit_m;
                }
            }
            DepthPixels::Float32M(data) => {
                for (z, &metres) in z_row_m.iter_mut().zip(data[pixels].iter().step_by(stride)) {
                    *z = metres;
                }
            }
        }
        rays.back_project_row(row_index, &z_row_m, &crop, &mut points);
    }
    Ok(points)
}

/// A rectangle of image pixels, columns `columns` and rows `rows`
/// (half-open), visited every `stride` pixels along both.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelWindow {
    pub columns: std::ops::Range<u32>,
    pub rows: std::ops::Range<u32>,
    pub stride: u32,
}

impl PixelWindow {
    /// Every pixel of the image.
    pub fn full(intrinsics: &CameraIntrinsics) -> Self {
        PixelWindow {
            columns: 0..intrinsics.width,
            rows: 0..intrinsics.height,
            stride: 1,
        }
    }

    /// The pixels onto which a sphere (base frame) can project, clipped to
    /// the image, or `None` when it lies wholly behind the camera or off the
    /// image. Conservative: the sphere's camera-frame bounding box is
    /// projected, which over-covers by at most the box corners.
    pub fn around_sphere(
        intrinsics: &CameraIntrinsics,
        camera_in_base: &Isometry3<f64>,
        centre_in_base: &nalgebra::Point3<f64>,
        radius_m: f64,
    ) -> Option<Self> {
        let centre = camera_in_base.inverse_transform_point(centre_in_base);
        let (near_m, far_m) = (centre.z - radius_m, centre.z + radius_m);
        if !(far_m > SPHERE_NEAR_PLANE_M && radius_m.is_finite()) {
            return None;
        }
        if near_m <= SPHERE_NEAR_PLANE_M {
            // The sphere reaches the camera: it can cover any pixel.
            return Some(Self::full(intrinsics));
        }
        let span = |centre_px: f64, focal: f64, offset_m: f64| {
            // x/z over the box is extreme at a corner: x = offset ± r,
            // z = near or far.
            let ratios = [offset_m - radius_m, offset_m + radius_m]
                .into_iter()
                .flat_map(|x| [x / near_m, x / far_m]);
            let (lo, hi) = ratios.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
                (lo.min(r), hi.max(r))
            });
            (
                (centre_px + focal * lo).floor(),
                (centre_px + focal * hi).ceil() + 1.0,
            )
        };
        let clip = |(lo, hi): (f64, f64), size: u32| {
            let size = f64::from(size);
            (lo.clamp(0.0, size) as u32, hi.clamp(0.0, size) as u32)
        };
        let (u0, u1) = clip(
            span(intrinsics.cx, intrinsics.fx, centre.x),
            intrinsics.width,
        );
        let (v0, v1) = clip(
            span(intrinsics.cy, intrinsics.fy, centre.y),
            intrinsics.height,
        );
        (u0 < u1 && v0 < v1).then_some(PixelWindow {
            columns: u0..u1,
            rows: v0..v1,
            stride: 1,
        })
    }

    /// The pixels of both windows (the coarser stride), or `None` when they
    /// do not overlap.
    pub fn intersect(&self, other: &PixelWindow) -> Option<Self> {
        let columns =
            self.columns.start.max(other.columns.start)..self.columns.end.min(other.columns.end);
        let rows = self.rows.start.max(other.rows.start)..self.rows.end.min(other.rows.end);
        (!columns.is_empty() && !rows.is_empty()).then(|| PixelWindow {
            columns,
            rows,
            stride: self.stride.max(other.stride),
        })
    }

    /// Pixels in the window (before the stride).
    pub fn pixel_count(&self) -> usize {
        self.columns.len() * self.rows.len()
    }

    /// The same window visited with the smallest stride that leaves at
    /// most `max_pixels` of it to read.
    pub fn with_pixel_budget(mut self, max_pixels: usize) -> Self {
        let budget = max_pixels.max(1) as f64;
        let stride = (self.pixel_count() as f64 / budget).sqrt().ceil();
        self.stride = (stride as u32).max(1);
        self
    }

    fn validate(&self, intrinsics: &CameraIntrinsics) -> Result<(), GeometryError> {
        let fits = self.columns.start < self.columns.end
            && self.columns.end <= intrinsics.width
            && self.rows.start < self.rows.end
            && self.rows.end <= intrinsics.height
            && self.stride > 0;
        if fits {
            Ok(())
        } else {
            Err(GeometryError::InvalidParameter {
                name: "window".into(),
                reason: format!(
                    "columns {:?}, rows {:?}, stride {} is not a non-empty part of the {}×{} image",
                    self.columns, self.rows, self.stride, intrinsics.width, intrinsics.height
                ),
            })
        }
    }
}

/// Depth below which a sphere counts as reaching the camera (a projection
/// through z ≈ 0 is unbounded).
const SPHERE_NEAR_PLANE_M: f64 = 1e-3;

/// The scene cloud of one frame: [`depth_to_points_in_box`], then
/// farthest-point sampling to `num_points` starting at the first cropped
/// point; with fewer points in the box than `num_points`, the samples are
/// repeated cyclically. No point in the box is an error (an empty cloud
/// would feed the policy nothing).
pub fn scene_cloud(
    depth: DepthPixels<'_>,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
    workspace: &WorkspaceBox,
    num_points: usize,
) -> Result<SceneCloud, GeometryError> {
    if num_points == 0 {
        return Err(GeometryError::InvalidParameter {
            name: "num_points".into(),
            reason: "must be at least 1".into(),
        });
    }
    let cropped = depth_to_points_in_box(depth, intrinsics, camera_in_base, workspace)?;
    if cropped.is_empty() {
        return Err(GeometryError::Empty {
            what: format!(
                "scene cloud: no measured depth point lies inside the workspace box \
                 [{:?}, {:?}] m (check the camera pose and the depth unit)",
                workspace.min_m, workspace.max_m
            ),
        });
    }
    let samples = farthest_point_sampling(&cropped, num_points, 0);
    let points = samples
        .iter()
        .cycle()
        .take(num_points)
        .map(|&i| cropped[i])
        .collect();
    Ok(SceneCloud {
        points,
        points_in_box: cropped.len(),
    })
}

fn validate_pose(camera_in_base: &Isometry3<f64>) -> Result<(), GeometryError> {
    let rotation = camera_in_base.rotation.coords;
    let translation = camera_in_base.translation.vector;
    let finite = rotation
        .iter()
        .chain(translation.iter())
        .all(|c| c.is_finite());
    // A unit quaternion from nalgebra is normalised; one built from raw
    // parts may not be, and would scale the cloud.
    let unit = (rotation.norm() - 1.0).abs() < 1e-6;
    if finite && unit {
        Ok(())
    } else {
        Err(GeometryError::InvalidParameter {
            name: "camera_in_base".into(),
            reason: format!(
                "not a finite rigid transform (quaternion {rotation:?}, translation {translation:?})"
            ),
        })
    }
}

/// The crop bounds in `f32`, rounded outwards so that a point exactly on an
/// `f64` bound is not lost to the conversion.
struct Crop {
    min_m: [f32; 3],
    max_m: [f32; 3],
}

impl Crop {
    fn new(workspace: &WorkspaceBox) -> Self {
        Crop {
            min_m: workspace.min_m.map(f32_at_most),
            max_m: workspace.max_m.map(|v| -f32_at_most(-v)),
        }
    }
}

/// The largest `f32` not above `v`.
fn f32_at_most(v: f64) -> f32 {
    let rounded = v as f32;
    if f64::from(rounded) > v {
        rounded.next_down()
    } else {
        rounded
    }
}

/// The camera rotation applied to the pixel rays ahead of time: the base-
/// frame direction of pixel (u, v) per metre of depth is
/// `column[u] + row[v]`, with column[u] = ((u − cx)/fx)·R·x̂ and
/// row[v] = ((v − cy)/fy)·R·ŷ + R·ẑ. Only the window's visited columns and
/// rows get terms, in visiting order.
struct RayTerms {
    column_m: [Vec<f32>; 3],
    row_m: Vec<[f32; 3]>,
    translation_m: [f32; 3],
}

impl RayTerms {
    fn new(
        intrinsics: &CameraIntrinsics,
        camera_in_base: &Isometry3<f64>,
        window: &PixelWindow,
    ) -> Self {
        let rotation = camera_in_base.rotation.to_rotation_matrix();
        let r = rotation.matrix();
        let translation = camera_in_base.translation.vector;
        let stride = window.stride as usize;
        let column_m = std::array::from_fn(|axis| {
            window
                .columns
                .clone()
                .step_by(stride)
                .map(|u| ((f64::from(u) - intrinsics.cx) / intrinsics.fx * r[(axis, 0)]) as f32)
                .collect()
        });
        let row_m = window
            .rows
            .clone()
            .step_by(stride)
            .map(|v| {
                let slope = (f64::from(v) - intrinsics.cy) / intrinsics.fy;
                std::array::from_fn(|axis| (slope * r[(axis, 1)] + r[(axis, 2)]) as f32)
            })
            .collect();
        RayTerms {
            column_m,
            row_m,
            translation_m: std::array::from_fn(|axis| translation[axis] as f32),
        }
    }

    /// Appends the pixels of visited row `row` (an index into the window's
    /// rows) that were measured and land in the box.
    fn back_project_row(&self, row: usize, z_m: &[f32], crop: &Crop, out: &mut Vec<Point>) {
        let row_term = self.row_m[row];
        let [cx, cy, cz] = &self.column_m;
        let (cx, cy, cz) = (&cx[..z_m.len()], &cy[..z_m.len()], &cz[..z_m.len()]);
        let t = self.translation_m;
        for u in 0..z_m.len() {
            let z = z_m[u];
            let p = [
                z * (cx[u] + row_term[0]) + t[0],
                z * (cy[u] + row_term[1]) + t[1],
                z * (cz[u] + row_term[2]) + t[2],
            ];
            // NaN fails every comparison, ±∞ lands outside the finite box,
            // so `z > 0` and the crop together drop every non-measurement.
            let inside = z > 0.0
                && p[0] >= crop.min_m[0]
                && p[0] <= crop.max_m[0]
                && p[1] >= crop.min_m[1]
                && p[1] <= crop.max_m[1]
                && p[2] >= crop.min_m[2]
                && p[2] <= crop.max_m[2];
            if inside {
                out.push(p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    const INTRINSICS: CameraIntrinsics = CameraIntrinsics {
        width: 64,
        height: 48,
        fx: 60.0,
        fy: 62.0,
        cx: 31.5,
        cy: 24.2,
    };

    /// A camera 1 m above the base origin looking straight down (camera z
    /// = base −z, camera x = base x, camera y = base −y).
    fn looking_down(height_m: f64) -> Isometry3<f64> {
        let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        Isometry3::from_parts(Translation3::new(0.0, 0.0, height_m), rotation)
    }

    fn everything() -> WorkspaceBox {
        WorkspaceBox {
            min_m: [-100.0; 3],
            max_m: [100.0; 3],
        }
    }

    /// Depth image of the plane n·x = offset (base frame), seen by `pose`.
    fn plane_depth(pose: &Isometry3<f64>, normal: Vector3<f64>, offset_m: f64) -> Vec<f32> {
        let mut depth = Vec::new();
        for v in 0..INTRINSICS.height {
            for u in 0..INTRINSICS.width {
                let ray_camera = Vector3::new(
                    (f64::from(u) - INTRINSICS.cx) / INTRINSICS.fx,
                    (f64::from(v) - INTRINSICS.cy) / INTRINSICS.fy,
                    1.0,
                );
                let ray = pose.rotation * ray_camera;
                let origin = pose.translation.vector;
                // Solve n·(o + z·ray) = offset for z (depth along camera z).
                let z = (offset_m - normal.dot(&origin)) / normal.dot(&ray);
                depth.push(if z > 0.0 { z as f32 } else { 0.0 });
            }
        }
        depth
    }

    #[test]
    fn plane_points_lie_on_the_plane_in_the_base_frame() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.2, -0.9, 0.8),
            UnitQuaternion::from_euler_angles(2.5, 0.3, -0.4),
        );
        let normal = Vector3::new(0.1, 0.2, 1.0).normalize();
        let offset_m = 0.12;
        let depth = plane_depth(&pose, normal, offset_m);
        let points = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        let measured = depth.iter().filter(|&&z| z > 0.0).count();
        assert!(measured > 1000);
        assert_eq!(points.len(), measured);
        for p in &points {
            let p = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            assert!((normal.dot(&p) - offset_m).abs() < 1e-5, "{p:?}");
        }
        // The first pixel, by hand.
        let z = f64::from(depth[0]);
        let camera = Point3::new(
            (0.0 - INTRINSICS.cx) * z / INTRINSICS.fx,
            (0.0 - INTRINSICS.cy) * z / INTRINSICS.fy,
            z,
        );
        let expected = pose * camera;
        for axis in 0..3 {
            assert!((f64::from(points[0][axis]) - expected[axis]).abs() < 1e-5);
        }
    }

    #[test]
    fn crop_keeps_exactly_the_points_inside() {
        let pose = looking_down(1.0);
        // Floor at z = 0 seen from 1 m: every pixel at depth 1 m.
        let depth = vec![1.0f32; INTRINSICS.pixel_count()];
        let all = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        assert_eq!(all.len(), INTRINSICS.pixel_count());
        let workspace = WorkspaceBox {
            min_m: [-0.1, -0.2, -0.01],
            max_m: [0.25, 0.05, 0.01],
        };
        let cropped = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &workspace,
        )
        .unwrap();
        let expected: Vec<Point> = all
            .iter()
            .copied()
            .filter(|p| {
                (0..3).all(|a| {
                    f64::from(p[a]) >= workspace.min_m[a] && f64::from(p[a]) <= workspace.max_m[a]
                })
            })
            .collect();
        assert!(!expected.is_empty() && expected.len() < all.len());
        assert_eq!(cropped, expected);
        // A box above the floor holds nothing: a clear error from scene_cloud.
        let above = WorkspaceBox {
            min_m: [-1.0, -1.0, 0.1],
            max_m: [1.0, 1.0, 0.5],
        };
        let err = scene_cloud(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &above,
            16,
        )
        .unwrap_err();
        assert!(matches!(err, GeometryError::Empty { .. }), "{err}");
    }

    #[test]
    fn uint16_counts_use_their_unit_and_zero_is_no_measurement() {
        let pose = looking_down(1.0);
        let mut millimetres = vec![1000u16; INTRINSICS.pixel_count()];
        let mut metres = vec![1.0f32; INTRINSICS.pixel_count()];
        for i in (0..millimetres.len()).step_by(7) {
            millimetres[i] = 0;
            metres[i] = 0.0;
        }
        metres[1] = f32::NAN;
        metres[2] = f32::INFINITY;
        metres[3] = -1.0;
        millimetres[1] = 0;
        millimetres[2] = 0;
        millimetres[3] = 0;
        let from_u16 = depth_to_points_in_box(
            DepthPixels::Uint16 {
                data: &millimetres,
                unit_m: 0.001,
            },
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        let from_f32 = depth_to_points_in_box(
            DepthPixels::Float32M(&metres),
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        assert_eq!(
            from_u16.len(),
            millimetres.iter().filter(|&&d| d > 0).count()
        );
        assert_eq!(from_u16.len(), from_f32.len());
        for (a, b) in from_u16.iter().zip(&from_f32) {
            for axis in 0..3 {
                assert!((a[axis] - b[axis]).abs() < 1e-6);
            }
            assert!(a[2].abs() < 1e-6, "floor at base z = 0: {a:?}");
        }
        // The L515 scale: 4000 counts of 0.25 mm are the same 1 m.
        let quarter_mm = vec![4000u16; INTRINSICS.pixel_count()];
        let l515 = depth_to_points_in_box(
            DepthPixels::Uint16 {
                data: &quarter_mm,
                unit_m: 0.00025,
            },
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        assert!(l515.iter().all(|p| p[2].abs() < 1e-6));
    }

    #[test]
    fn scene_cloud_samples_and_repeats_cyclically() {
        let pose = looking_down(1.0);
        let depth = vec![1.0f32; INTRINSICS.pixel_count()];
        let full = scene_cloud(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &everything(),
            100,
        )
        .unwrap();
        assert_eq!(full.points.len(), 100);
        assert_eq!(full.points_in_box, INTRINSICS.pixel_count());
        let cropped = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        let expected: Vec<Point> = farthest_point_sampling(&cropped, 100, 0)
            .into_iter()
            .map(|i| cropped[i])
            .collect();
        assert_eq!(full.points, expected);

        // Four pixels in a tiny box, ten asked for: the four, cyclically.
        let tiny = WorkspaceBox {
            min_m: [-0.03, -0.004, -0.01],
            max_m: [0.03, 0.004, 0.01],
        };
        let few =
            scene_cloud(DepthPixels::Float32M(&depth), &INTRINSICS, &pose, &tiny, 10).unwrap();
        assert!(
            few.points_in_box > 0 && few.points_in_box < 10,
            "{}",
            few.points_in_box
        );
        assert_eq!(few.points.len(), 10);
        let k = few.points_in_box;
        for i in k..10 {
            assert_eq!(few.points[i], few.points[i % k]);
        }
        let mut distinct = few.points[..k].to_vec();
        distinct.sort_by(|a, b| a.partial_cmp(b).unwrap());
        distinct.dedup();
        assert_eq!(distinct.len(), k);
    }

    #[test]
    fn single_pixels_read_in_metres_or_not_at_all() {
        let counts = [0u16, 1500, 7];
        let millimetres = DepthPixels::Uint16 {
            data: &counts,
            unit_m: 0.001,
        };
        assert_eq!(millimetres.depth_m(0), None);
        assert!((millimetres.depth_m(1).unwrap() - 1.5).abs() < 1e-6);
        assert_eq!(millimetres.depth_m(3), None);
        let metres = [0.5f32, f32::NAN, f32::INFINITY, -1.0];
        let metres = DepthPixels::Float32M(&metres);
        assert_eq!(metres.depth_m(0), Some(0.5));
        assert!((1..4).all(|i| metres.depth_m(i).is_none()));
    }

    #[test]
    fn a_window_reads_exactly_its_strided_pixels() {
        let pose = looking_down(1.0);
        let depth = vec![1.0f32; INTRINSICS.pixel_count()];
        let all = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &pose,
            &everything(),
        )
        .unwrap();
        let window = PixelWindow {
            columns: 5..30,
            rows: 7..20,
            stride: 3,
        };
        let millimetres = vec![1000u16; INTRINSICS.pixel_count()];
        let inputs = [
            DepthPixels::Float32M(&depth),
            DepthPixels::Uint16 {
                data: &millimetres,
                unit_m: 0.001,
            },
        ];
        for input in inputs {
            let got = depth_to_points_in_window(input, &INTRINSICS, &pose, &everything(), &window)
                .unwrap();
            let width = INTRINSICS.width as usize;
            let expected: Vec<Point> = (7..20)
                .step_by(3)
                .flat_map(|v| (5..30).step_by(3).map(move |u| v * width + u))
                .map(|i| all[i])
                .collect();
            assert_eq!(got.len(), expected.len());
            for (a, b) in got.iter().zip(&expected) {
                for axis in 0..3 {
                    assert!((a[axis] - b[axis]).abs() < 1e-6);
                }
            }
        }
        let budgeted = PixelWindow::full(&INTRINSICS).with_pixel_budget(300);
        assert_eq!(
            budgeted.stride, 4,
            "3072 pixels / 4² = 192 ≤ 300 < 3072 / 3²"
        );
        let outside = PixelWindow {
            columns: 60..70,
            rows: 0..4,
            stride: 1,
        };
        assert!(matches!(
            depth_to_points_in_window(
                DepthPixels::Float32M(&depth),
                &INTRINSICS,
                &pose,
                &everything(),
                &outside
            ),
            Err(GeometryError::InvalidParameter { name, .. }) if name == "window"
        ));
        assert_eq!(
            window.intersect(&PixelWindow {
                columns: 20..64,
                rows: 0..10,
                stride: 1
            }),
            Some(PixelWindow {
                columns: 20..30,
                rows: 7..10,
                stride: 3
            })
        );
        assert_eq!(window.intersect(&outside), None);
    }

    #[test]
    fn the_sphere_window_covers_every_pixel_that_sees_the_sphere() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.1, -0.3, 0.6),
            UnitQuaternion::from_euler_angles(2.6, 0.2, 0.4),
        );
        let radius_m = 0.05;
        for offset in [
            Vector3::new(0.0, 0.0, 0.5),
            Vector3::new(0.12, -0.05, 0.4),
            Vector3::new(-0.18, 0.13, 0.35),
        ] {
            let centre = pose * Point3::from(offset);
            let window = PixelWindow::around_sphere(&INTRINSICS, &pose, &centre, radius_m).unwrap();
            let mut hits = 0;
            for v in 0..INTRINSICS.height {
                for u in 0..INTRINSICS.width {
                    let ray = Vector3::new(
                        (f64::from(u) - INTRINSICS.cx) / INTRINSICS.fx,
                        (f64::from(v) - INTRINSICS.cy) / INTRINSICS.fy,
                        1.0,
                    )
                    .normalize();
                    let along = ray.dot(&offset);
                    let miss_m = (offset - ray * along).norm();
                    if along > 0.0 && miss_m <= radius_m {
                        hits += 1;
                        assert!(
                            window.columns.contains(&u) && window.rows.contains(&v),
                            "pixel ({u}, {v}) sees the sphere but is outside {window:?}"
                        );
                    }
                }
            }
            assert!(hits > 0);
            assert!(
                window.pixel_count() < 4 * hits + 200,
                "{window:?} for {hits}"
            );
        }
        let behind = pose * Point3::new(0.0, 0.0, -0.5);
        assert_eq!(
            PixelWindow::around_sphere(&INTRINSICS, &pose, &behind, radius_m),
            None
        );
        let touching = pose * Point3::new(0.0, 0.0, 0.02);
        assert_eq!(
            PixelWindow::around_sphere(&INTRINSICS, &pose, &touching, radius_m),
            Some(PixelWindow::full(&INTRINSICS))
        );
    }

    #[test]
    fn bad_sizes_intrinsics_boxes_and_poses_are_errors() {
        let pose = looking_down(1.0);
        let depth = vec![1.0f32; INTRINSICS.pixel_count()];
        let name = |r: Result<Vec<Point>, GeometryError>| match r {
            Err(GeometryError::InvalidParameter { name, .. }) => name,
            other => panic!("unexpected {other:?}"),
        };
        let run = |d: DepthPixels<'_>,
                   i: &CameraIntrinsics,
                   p: &Isometry3<f64>,
                   b: &WorkspaceBox| { name(depth_to_points_in_box(d, i, p, b)) };
        let ok_box = WorkspaceBox::default();
        assert_eq!(
            run(
                DepthPixels::Float32M(&depth[1..]),
                &INTRINSICS,
                &pose,
                &ok_box
            ),
            "depth"
        );
        let u16_depth = vec![1u16; INTRINSICS.pixel_count()];
        for unit_m in [0.0, -0.001, f64::NAN] {
            let d = DepthPixels::Uint16 {
                data: &u16_depth,
                unit_m,
            };
            assert_eq!(run(d, &INTRINSICS, &pose, &ok_box), "depth.unit_m");
        }
        let bad_intrinsics = [
            (
                CameraIntrinsics {
                    width: 0,
                    ..INTRINSICS
                },
                "intrinsics.width",
            ),
            (
                CameraIntrinsics {
                    fx: 0.0,
                    ..INTRINSICS
                },
                "intrinsics.fx",
            ),
            (
                CameraIntrinsics {
                    fy: f64::NAN,
                    ..INTRINSICS
                },
                "intrinsics.fy",
            ),
            (
                CameraIntrinsics {
                    cx: 500.0,
                    ..INTRINSICS
                },
                "intrinsics.cx",
            ),
            (
                CameraIntrinsics {
                    cy: -30.0,
                    ..INTRINSICS
                },
                "intrinsics.cy",
            ),
        ];
        for (intrinsics, expected) in bad_intrinsics {
            assert_eq!(
                run(DepthPixels::Float32M(&depth), &intrinsics, &pose, &ok_box),
                expected
            );
        }
        let inverted = WorkspaceBox {
            min_m: [0.0, 0.5, 0.0],
            max_m: [1.0, 0.4, 1.0],
        };
        assert_eq!(
            run(DepthPixels::Float32M(&depth), &INTRINSICS, &pose, &inverted),
            "workspace_box"
        );
        let not_finite = WorkspaceBox {
            min_m: [0.0, f64::NEG_INFINITY, 0.0],
            max_m: [1.0; 3],
        };
        assert_eq!(
            run(
                DepthPixels::Float32M(&depth),
                &INTRINSICS,
                &pose,
                &not_finite
            ),
            "workspace_box"
        );
        let mut bad_pose = pose;
        bad_pose.translation.vector.x = f64::NAN;
        assert_eq!(
            run(
                DepthPixels::Float32M(&depth),
                &INTRINSICS,
                &bad_pose,
                &ok_box
            ),
            "camera_in_base"
        );
        assert!(matches!(
            scene_cloud(DepthPixels::Float32M(&depth), &INTRINSICS, &pose, &ok_box, 0),
            Err(GeometryError::InvalidParameter { name, .. }) if name == "num_points"
        ));
        // The paper's box is the default and valid.
        assert_eq!(WorkspaceBox::default().min_m, [-0.4, -0.7, 0.1]);
        assert_eq!(WorkspaceBox::default().max_m, [0.1, -0.4, 0.51]);
        assert!(WorkspaceBox::default().validate().is_ok());
    }
}
