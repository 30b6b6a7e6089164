//! Test support (feature `test-support`): depth frames rendered from object
//! meshes, so the tracker's tests and benchmark run on the depth a camera
//! would see until the simulated cell renders its own.
//!
//! A frame is ray-cast (parry3d) through the pinhole model the tracker
//! back-projects with: pixel (u, v) looks along the camera-frame ray
//! `((u − cx)/fx, (v − cy)/fy, 1)`, so its time of impact is the depth.
//! A table plane fills the background; meshes and boxes (a hand stand-in)
//! are cast only inside the window their bounding sphere projects onto.

// Test support fails the test that uses it by panicking, as assertions do.
#![allow(clippy::expect_used, clippy::unwrap_used, clippy::panic)]

use std::time::{Duration, SystemTime};

use cordvip_geometry::Point;
use cordvip_geometry::hand_surface::HandSurface;
use cordvip_geometry::mesh::TriangleMesh;
use cordvip_geometry::object_cloud::ObjectModel;
use cordvip_geometry::scene_cloud::{CameraDepth, CameraIntrinsics, OwnedDepth, PixelWindow};
use cordvip_proto::convert::encode_pose;
use cordvip_proto::v1;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Cuboid, TriMesh};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::tracker::{DepthFrame, parry_mesh, parry_vector};

/// The authors' calibrated L515 intrinsics at 640 × 480 (their
/// `camera2base/intrinsic_matrix.npy`).
pub const INTRINSICS: CameraIntrinsics = CameraIntrinsics {
    width: 640,
    height: 480,
    fx: 600.5,
    fy: 601.0,
    cx: 328.8,
    cy: 245.8,
};

/// Depth units of the frames sent: millimetres in uint16, as the authors'
/// recordings store them.
pub const DEPTH_UNIT_M: f64 = 0.001;

/// Depth noise of the decoded test frames: an L515's at half a metre.
pub const DEPTH_NOISE_SIGMA_M: f64 = 0.0007;

/// Where the objects of the tests sit: on the table (base z = 0) in the
/// middle of the paper's workspace.
pub const WORKSPACE_CENTRE_M: [f64; 3] = [-0.15, -0.55, 0.0];

/// A camera 0.55 m from the workspace centre, looking down at it from 50°
/// above the table, from the robot's side.
pub fn camera_in_base() -> Isometry3<f64> {
    let target = Point3::from(WORKSPACE_CENTRE_M);
    let elevation = 50f64.to_radians();
    let distance_m = 0.55;
    let eye = target
        + Vector3::new(
            0.2 * distance_m * elevation.cos(),
            0.98 * distance_m * elevation.cos(),
            distance_m * elevation.sin(),
        );
    look_at(&eye, &target)
}

/// A camera pose (optical frame: z forward, y down) at `eye` looking at
/// `target`, with the image's up towards base +z.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>) -> Isometry3<f64> {
    let forward = (target - eye).normalize();
    let right = forward.cross(&Vector3::z()).normalize();
    let down = forward.cross(&right);
    let rotation = nalgebra::Rotation3::from_basis_unchecked(&[right, down, forward]);
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&rotation),
    )
}

/// An L-shaped block, 8 × 6 × 3 cm with 3 cm wide legs, in its file frame
/// (a corner at the origin, like most CAD exports). No rotation maps it
/// onto itself, so every pose error is observable.
pub fn l_block() -> TriangleMesh {
    let outline = [
        (0.0, 0.0),
        (0.08, 0.0),
        (0.08, 0.03),
        (0.03, 0.03),
        (0.03, 0.06),
        (0.0, 0.06),
        (0.0, 0.03),
    ];
    let height_m = 0.03;
    let mut vertices: Vec<Point3<f64>> = outline
        .iter()
        .map(|&(x, y)| Point3::new(x, y, 0.0))
        .collect();
    vertices.extend(outline.iter().map(|&(x, y)| Point3::new(x, y, height_m)));
    let top = |i: u32| i + 7;
    // The outline counter-clockwise from above, cut into triangles that
    // use only its own corners (no T-junctions, so the surface is closed).
    let cap = [[0, 1, 2], [0, 2, 3], [0, 3, 6], [6, 3, 4], [6, 4, 5]];
    let mut triangles = Vec::new();
    for [a, b, c] in cap {
        triangles.push([top(a), top(b), top(c)]);
        triangles.push([a, c, b]);
    }
    for a in 0..7u32 {
        let b = (a + 1) % 7;
        triangles.push([a, b, top(b)]);
        triangles.push([a, top(b), top(a)]);
    }
    TriangleMesh::new(vertices, triangles, "l_block").unwrap()
}

/// The mesh as OBJ text, for `RegisterObject`.
pub fn to_obj(mesh: &TriangleMesh) -> Vec<u8> {
    let mut text = String::new();
    for v in &mesh.vertices {
        text.push_str(&format!("v {} {} {}\n", v.x, v.y, v.z));
    }
    for [a, b, c] in &mesh.triangles {
        text.push_str(&format!("f {} {} {}\n", a + 1, b + 1, c + 1));
    }
    text.into_bytes()
}

/// The centred model frame in the mesh's file frame (the convention of
/// the registry: poses place the area-weighted surface centroid).
pub fn source_from_centre(mesh: &TriangleMesh) -> Isometry3<f64> {
    *ObjectModel::from_mesh(mesh.clone())
        .unwrap()
        .source_from_centre()
}

enum Shape {
    Mesh(Box<TriMesh>),
    Cuboid(Cuboid),
}

/// A solid in the scene at a pose (its local frame in the base frame).
pub struct SceneSolid {
    shape: Shape,
    /// Local bounding sphere: centre and radius.
    local_centre: Point3<f64>,
    radius_m: f64,
    pub local_in_base: Isometry3<f64>,
}

impl SceneSolid {
    /// A mesh (in its own frame) placed by `mesh_in_base`.
    pub fn mesh(mesh: &TriangleMesh, mesh_in_base: Isometry3<f64>) -> Self {
        let (lo, hi) = mesh.bounds().unwrap();
        let shape = parry_mesh(mesh).unwrap();
        SceneSolid {
            shape: Shape::Mesh(Box::new(shape)),
            local_centre: nalgebra::center(&lo, &hi),
            radius_m: 0.5 * (hi - lo).norm(),
            local_in_base: mesh_in_base,
        }
    }

    /// A box of half-extents `half_m` centred on its frame: a hand or
    /// finger stand-in.
    pub fn cuboid(half_m: Vector3<f64>, box_in_base: Isometry3<f64>) -> Self {
        SceneSolid {
            shape: Shape::Cuboid(Cuboid::new(parry_vector(&half_m))),
            local_centre: Point3::origin(),
            radius_m: half_m.norm(),
            local_in_base: box_in_base,
        }
    }

    fn cast(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> Option<f64> {
        let ray = Ray::new(parry_vector(&origin.coords), parry_vector(direction));
        let hit = match &self.shape {
            Shape::Mesh(mesh) => mesh.cast_local_ray(&ray, f32::MAX, true),
            Shape::Cuboid(cuboid) => cuboid.cast_local_ray(&ray, f32::MAX, true),
        };
        hit.map(f64::from)
    }
}

/// What a frame shows.
pub struct Scene {
    /// Height of the table plane in the base frame; `None` for none.
    pub table_z_m: Option<f64>,
    pub solids: Vec<SceneSolid>,
}

/// Depth in metres, row-major, 0 where the ray hits nothing.
pub fn render_depth(
    scene: &Scene,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
) -> Vec<f32> {
    let (width, height) = (intrinsics.width as usize, intrinsics.height as usize);
    let ray = |u: u32, v: u32| {
        Vector3::new(
            (f64::from(u) - intrinsics.cx) / intrinsics.fx,
            (f64::from(v) - intrinsics.cy) / intrinsics.fy,
            1.0,
        )
    };
    let mut depth = vec![0.0f32; width * height];
    if let Some(table_z_m) = scene.table_z_m {
        let origin_z = camera_in_base.translation.vector.z;
        for v in 0..intrinsics.height {
            for u in 0..intrinsics.width {
                let along_z = (camera_in_base.rotation * ray(u, v)).z;
                let z = (table_z_m - origin_z) / along_z;
                if z > 0.0 {
                    depth[v as usize * width + u as usize] = z as f32;
                }
            }
        }
    }
    for solid in &scene.solids {
        let centre_in_base = solid.local_in_base * solid.local_centre;
        let Some(window) =
            PixelWindow::around_sphere(intrinsics, camera_in_base, &centre_in_base, solid.radius_m)
        else {
            continue;
        };
        let local_from_camera = solid.local_in_base.inverse() * camera_in_base;
        let origin = local_from_camera * Point3::origin();
        for v in window.rows.clone() {
            for u in window.columns.clone() {
                let direction = local_from_camera.rotation * ray(u, v);
                if let Some(z) = solid.cast(&origin, &direction) {
                    let pixel = &mut depth[v as usize * width + u as usize];
                    if *pixel == 0.0 || (z as f32) < *pixel {
                        *pixel = z as f32;
                    }
                }
            }
        }
    }
    depth
}

/// Depth with zero-mean Gaussian noise of `sigma_m` on every measured
/// pixel, quantised to millimetres (deterministic for a seed).
pub fn to_noisy_millimetres(depth_m: &[f32], sigma_m: f64, seed: u64) -> Vec<u16> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    depth_m
        .iter()
        .map(|&z| {
            if z <= 0.0 {
                return 0;
            }
            // Box-Muller: one standard normal from two uniforms.
            let (a, b) = (rng.random::<f64>().max(1e-12), rng.random::<f64>());
            let normal = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
            let noisy_m = f64::from(z) + sigma_m * normal;
            (noisy_m / DEPTH_UNIT_M)
                .round()
                .clamp(0.0, f64::from(u16::MAX)) as u16
        })
        .collect()
}

/// A time `seconds` after an arbitrary fixed epoch of the tests.
pub fn test_time(seconds: f64) -> SystemTime {
    SystemTime::UNIX_EPOCH + Duration::from_secs(1_750_000_000) + Duration::from_secs_f64(seconds)
}

pub fn encode_time(time: SystemTime) -> prost_types::Timestamp {
    let since = time.duration_since(SystemTime::UNIX_EPOCH).unwrap();
    prost_types::Timestamp {
        seconds: since.as_secs() as i64,
        nanos: since.subsec_nanos() as i32,
    }
}

/// A wire frame of uint16 millimetre depth.
pub fn rgbd_frame(
    depth_mm: &[u16],
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
    time: SystemTime,
) -> v1::RgbdFrame {
    v1::RgbdFrame {
        camera_id: "test".into(),
        capture_time: Some(encode_time(time)),
        intrinsics: Some(v1::CameraIntrinsics {
            width: intrinsics.width,
            height: intrinsics.height,
            fx: intrinsics.fx,
            fy: intrinsics.fy,
            cx: intrinsics.cx,
            cy: intrinsics.cy,
        }),
        camera_in_base: Some(encode_pose(camera_in_base)),
        depth: Some(v1::DepthImage {
            encoding: v1::DepthEncoding::Uint16 as i32,
            width: intrinsics.width,
            height: intrinsics.height,
            data: depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect(),
            uint16_unit_m: DEPTH_UNIT_M,
        }),
        color: None,
    }
}

/// Translation (m) and rotation (rad) between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

/// The L-block's centred frame resting flat on the table at the workspace
/// centre, turned by `yaw_rad` about the vertical.
pub fn resting_pose(yaw_rad: f64) -> Isometry3<f64> {
    let centre = source_from_centre(&l_block()).translation.vector;
    let [x, y, _] = WORKSPACE_CENTRE_M;
    Isometry3::from_parts(
        Translation3::new(x, y, centre.z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad),
    )
}

/// A pick-and-turn motion of the centred frame over `duration_secs`: from
/// resting on the table it rises 8 cm, slides 12 cm along x and 4 cm along
/// y, turns 60° about the vertical and tilts 25° about x, along smooth
/// (cosine) profiles; `s` is the time in seconds.
pub fn pick_and_turn(s: f64, duration_secs: f64) -> Isometry3<f64> {
    let progress = (s / duration_secs).clamp(0.0, 1.0);
    let eased = 0.5 - 0.5 * (std::f64::consts::PI * progress).cos();
    let start = resting_pose(0.3);
    let translation =
        start.translation.vector + Vector3::new(0.12 * eased, 0.04 * eased, 0.08 * eased);
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 25f64.to_radians() * eased)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 60f64.to_radians() * eased)
        * start.rotation;
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// The scene of the L-block at `object_in_base` (its centred frame) on the
/// table, with extra solids (hands) added.
pub fn l_block_scene(object_in_base: &Isometry3<f64>, extra: Vec<SceneSolid>) -> Scene {
    let mesh = l_block();
    let mesh_in_base = object_in_base * source_from_centre(&mesh).inverse();
    let mut solids = vec![SceneSolid::mesh(&mesh, mesh_in_base)];
    solids.extend(extra);
    Scene {
        table_z_m: Some(0.0),
        solids,
    }
}

/// A flat 9 × 12 cm "hand" 4 cm in front of the object's centre as seen
/// from the camera, slid `across_m` sideways in the image.
pub fn hand_in_front(
    object_in_base: &Isometry3<f64>,
    camera_in_base: &Isometry3<f64>,
    across_m: f64,
) -> SceneSolid {
    let centre = Point3::from(object_in_base.translation.vector);
    let eye = Point3::from(camera_in_base.translation.vector);
    let towards_camera = (eye - centre).normalize();
    let right = camera_in_base.rotation * Vector3::x();
    let facing = look_at(&eye, &centre).rotation;
    let hand_centre = centre + towards_camera * 0.04 + right * across_m;
    SceneSolid::cuboid(
        Vector3::new(0.045, 0.06, 0.008),
        Isometry3::from_parts(Translation3::from(hand_centre.coords), facing),
    )
}

/// Where [`hand_in_front`] is along a sweep that comes in from the side,
/// hides up to about 60 % of the L-block at `progress` 0.5 and leaves
/// again by 1 (`progress` in [0, 1]).
pub fn hand_sweep_across_m(progress: f64) -> f64 {
    0.036 + 0.08 * (2.0 * progress.clamp(0.0, 1.0) - 1.0).abs()
}

/// The share of the object's pixels that other solids hide: renders the
/// object alone and with everything, and counts its pixels that changed.
pub fn occluded_share(
    object_in_base: &Isometry3<f64>,
    hands: impl Fn() -> Vec<SceneSolid>,
    intrinsics: &CameraIntrinsics,
    camera_in_base: &Isometry3<f64>,
) -> f64 {
    let bare = |extra| {
        let mut scene = l_block_scene(object_in_base, extra);
        scene.table_z_m = None;
        render_depth(&scene, intrinsics, camera_in_base)
    };
    let alone = bare(Vec::new());
    let with_hands = bare(hands());
    let object_pixels = alone.iter().filter(|&&z| z > 0.0).count();
    let hidden = alone
        .iter()
        .zip(&with_hands)
        .filter(|(a, b)| **a > 0.0 && **b < **a - 1e-4)
        .count();
    hidden as f64 / object_pixels.max(1) as f64
}

/// Samples on the six faces of a box of half-extents `half_m` at
/// `box_in_base`, about `spacing_m` apart: a hand part's surface.
pub fn box_surface(
    half_m: Vector3<f64>,
    box_in_base: &Isometry3<f64>,
    spacing_m: f64,
) -> Vec<Point> {
    let steps = |h: f64| ((2.0 * h / spacing_m).ceil() as usize).max(1);
    let mut points = Vec::new();
    for axis in 0..3 {
        let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
        for side in [-1.0, 1.0] {
            for i in 0..=steps(half_m[u]) {
                for j in 0..=steps(half_m[v]) {
                    let mut local = Vector3::zeros();
                    local[axis] = side * half_m[axis];
                    local[u] = -half_m[u] + 2.0 * half_m[u] * i as f64 / steps(half_m[u]) as f64;
                    local[v] = -half_m[v] + 2.0 * half_m[v] * j as f64 / steps(half_m[v]) as f64;
                    let p = box_in_base * Point3::from(local);
                    points.push([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
        }
    }
    points
}

/// A gripper around the L-block (its parts placed in the block's
/// centred frame at the grip): two jaws `gap_m` off the block's end
/// faces and a 30 cm plate 1.5 cm over its top that hides it from the
/// test camera. Returns the scene solids and the hand's surface.
pub fn gripper(hand_in_base: &Isometry3<f64>, gap_m: f64) -> (Vec<SceneSolid>, HandSurface) {
    let centre = source_from_centre(&l_block()).translation.vector;
    let part = |x: f64, y: f64, z: f64| {
        hand_in_base * Isometry3::translation(x - centre.x, y - centre.y, z - centre.z)
    };
    let parts = [
        (
            Vector3::new(0.005, 0.03, 0.015),
            part(-0.005 - gap_m, 0.03, 0.015),
        ),
        (
            Vector3::new(0.005, 0.015, 0.015),
            part(0.085 + gap_m, 0.015, 0.015),
        ),
        (Vector3::new(0.15, 0.15, 0.005), part(0.04, 0.03, 0.05)),
    ];
    let samples: Vec<Point> = parts
        .iter()
        .flat_map(|(half, pose)| box_surface(*half, pose, 0.004))
        .collect();
    let solids = parts
        .iter()
        .map(|(half, pose)| SceneSolid::cuboid(*half, *pose))
        .collect();
    (
        solids,
        HandSurface::from_points(*hand_in_base, &samples).unwrap(),
    )
}

/// The decoded frame the test camera captures at `time` of the L-block at
/// `object_in_base` with `hand`, with [`DEPTH_NOISE_SIGMA_M`] of depth noise
/// (seeded by `noise_seed`).
pub fn l_block_depth_frame(
    object_in_base: &Isometry3<f64>,
    hand: Vec<SceneSolid>,
    time: SystemTime,
    noise_seed: u64,
) -> DepthFrame {
    let camera = camera_in_base();
    let depth = render_depth(&l_block_scene(object_in_base, hand), &INTRINSICS, &camera);
    DepthFrame {
        camera: CameraDepth {
            intrinsics: INTRINSICS,
            camera_in_base: camera,
            depth: OwnedDepth::Uint16 {
                data: to_noisy_millimetres(&depth, DEPTH_NOISE_SIGMA_M, noise_seed),
                unit_m: DEPTH_UNIT_M,
            },
        },
        capture_time: time,
    }
}

/// Where the gripper takes the block: up 6 cm and down again while it
/// slides 10 cm along x and 5 cm along y and turns 40°, `progress` 0..1.
pub fn carry(rest: &Isometry3<f64>, progress: f64) -> Isometry3<f64> {
    let eased = 0.5 - 0.5 * (std::f64::consts::PI * progress).cos();
    let lift = 0.06 * (std::f64::consts::PI * progress).sin();
    Isometry3::from_parts(
        Translation3::from(rest.translation.vector + Vector3::new(0.1 * eased, 0.05 * eased, lift)),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 40f64.to_radians() * eased)
            * rest.rotation,
    )
}

/// The L-block as a wire model with id `object_id`.
pub fn l_block_model(object_id: &str) -> v1::ObjectModel {
    v1::ObjectModel {
        object_id: object_id.to_owned(),
        geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
            format: v1::MeshFormat::Obj as i32,
            data: to_obj(&l_block()),
            scale: 1.0,
        })),
    }
}

/// The wire frame the test camera captures at `time` of the L-block at
/// `object_in_base` with `hands`, uint16 millimetres with `sigma_m` noise
/// (seeded by the time, so a sequence is reproducible).
pub fn l_block_frame(
    object_in_base: &Isometry3<f64>,
    hands: Vec<SceneSolid>,
    time: SystemTime,
    sigma_m: f64,
) -> v1::RgbdFrame {
    let camera = camera_in_base();
    let depth = render_depth(&l_block_scene(object_in_base, hands), &INTRINSICS, &camera);
    let seed = encode_time(time).nanos as u64;
    rgbd_frame(
        &to_noisy_millimetres(&depth, sigma_m, seed),
        &INTRINSICS,
        &camera,
        time,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use cordvip_geometry::scene_cloud::{DepthPixels, WorkspaceBox, depth_to_points_in_box};
    use parry3d::query::PointQuery;

    #[test]
    fn the_l_block_is_closed_and_outward() {
        let mesh = l_block();
        let area: f64 = mesh.area();
        // 2 caps of 8·3 + 3·3 cm², walls of perimeter 28 cm × 3 cm.
        let expected = 2.0 * (0.08 * 0.03 + 0.03 * 0.03) + 0.28 * 0.03;
        assert!((area - expected).abs() < 1e-12, "{area}");
        let centre = source_from_centre(&mesh).translation.vector;
        for i in 0..mesh.triangles.len() {
            let [a, b, c] = mesh.triangle_corners(i).unwrap();
            let normal = (b - a).cross(&(c - a));
            let mid = (a.coords + b.coords + c.coords) / 3.0;
            // Every face of this L is seen from outside when the normal
            // points away from the inside near it: step in and out.
            let inward = Point3::from(mid - normal.normalize() * 1e-4);
            let outward = Point3::from(mid + normal.normalize() * 1e-4);
            let inside = |p: &Point3<f64>| {
                let in_l = (p.x > 0.0 && p.x < 0.08 && p.y > 0.0 && p.y < 0.03)
                    || (p.x > 0.0 && p.x < 0.03 && p.y > 0.0 && p.y < 0.06);
                in_l && p.z > 0.0 && p.z < 0.03
            };
            assert!(inside(&inward) && !inside(&outward), "face {i}");
        }
        assert!((centre.z - 0.015).abs() < 1e-12);
    }

    #[test]
    fn rendered_depth_back_projects_onto_the_surfaces() {
        let camera = camera_in_base();
        let object = resting_pose(0.4);
        let scene = l_block_scene(&object, Vec::new());
        let depth = render_depth(&scene, &INTRINSICS, &camera);
        let points = depth_to_points_in_box(
            DepthPixels::Float32M(&depth),
            &INTRINSICS,
            &camera,
            &WorkspaceBox {
                min_m: [-10.0; 3],
                max_m: [10.0; 3],
            },
        )
        .unwrap();
        assert_eq!(
            points.len(),
            INTRINSICS.pixel_count(),
            "the table fills the view"
        );
        let mesh = l_block();
        let mesh_in_base = object * source_from_centre(&mesh).inverse();
        let parry = parry_mesh(&mesh).unwrap();
        let mut on_block = 0;
        for p in &points {
            let p = Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let local = mesh_in_base.inverse_transform_point(&p);
            let to_block = parry.distance_to_local_point(parry_vector(&local.coords), false);
            if p.z.abs() > 1e-4 {
                assert!(
                    f64::from(to_block.abs()) < 1e-4,
                    "{p} is on neither surface"
                );
                on_block += 1;
            }
        }
        assert!(on_block > 1000, "{on_block} block pixels");
    }

    #[test]
    fn a_hand_in_front_hides_part_of_the_block() {
        let camera = camera_in_base();
        let object = resting_pose(0.4);
        let none = occluded_share(&object, Vec::new, &INTRINSICS, &camera);
        assert_eq!(none, 0.0);
        let centred = occluded_share(
            &object,
            || vec![hand_in_front(&object, &camera, 0.0)],
            &INTRINSICS,
            &camera,
        );
        let aside = occluded_share(
            &object,
            || vec![hand_in_front(&object, &camera, 0.2)],
            &INTRINSICS,
            &camera,
        );
        assert!(centred > 0.5, "{centred}");
        assert_eq!(aside, 0.0);
        let noisy = to_noisy_millimetres(&[0.5, 0.0, 0.25], 0.0, 1);
        assert_eq!(noisy, vec![500, 0, 250]);
    }
}
