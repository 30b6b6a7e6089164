//! Timing of the geometry kernels on realistic sizes, std only.
//!
//! `cargo bench -p cordvip-geometry --bench geometry [-- [--quick] [FILTER]]`
//! (or `CORDVIP_BENCH_QUICK=1`). Each kernel is warmed up, then timed one
//! call at a time; the table gives the median and the 99th percentile, so
//! one noisy neighbour on the shared cores shows in p99, not in the median.

// A benchmark whose set-up fails has nothing to measure; stop loudly.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use cordvip_geometry::Point;
use cordvip_geometry::contact_map::{
    ContactParameters, contact_map, contact_map_estimating_normals,
};
use cordvip_geometry::farthest_point_sampling::farthest_point_sampling;
use cordvip_geometry::forward_kinematics::JointMap;
use cordvip_geometry::hand_cloud::{HandCloudConfig, HandCloudGenerator, SamplingMode};
use cordvip_geometry::normals::{DEFAULT_NORMAL_NEIGHBORS, estimate_normals};
use cordvip_geometry::robot_description::RobotModel;
use cordvip_geometry::scene_cloud::{
    CameraIntrinsics, DepthPixels, WorkspaceBox, depth_to_points_in_box, scene_cloud,
};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const FULL_ITERATIONS: usize = 200;
const QUICK_ITERATIONS: usize = 20;
const WARM_UP_MIN_CALLS: usize = 3;
const WARM_UP_MIN_TIME: Duration = Duration::from_millis(200);

/// The paper's sizes: 17 hand links × 1024 samples, reduced to 1024.
const HAND_LINKS: usize = 17;
const SAMPLES_PER_LINK: usize = 1024;
const CLOUD_POINTS: usize = 1024;

/// One timed kernel: a name for the table and the call to time.
struct Case {
    name: String,
    run: Box<dyn FnMut()>,
}

impl Case {
    fn new(name: impl Into<String>, run: impl FnMut() + 'static) -> Self {
        Case {
            name: name.into(),
            run: Box::new(run),
        }
    }
}

/// Every group of cases, in table order.
fn case_groups() -> Vec<fn() -> Vec<Case>> {
    vec![
        hand_cloud_cases,
        fps_cases,
        contact_map_cases,
        scene_cloud_cases,
    ]
}

/// The built-in UR5 + LEAP hand cloud per frame in both modes, and the
/// forward kinematics alone, over a fixed set of random configurations.
fn hand_cloud_cases() -> Vec<Case> {
    let generator = HandCloudGenerator::new(
        RobotModel::builtin().expect("built-in robot"),
        HandCloudConfig::default(),
    )
    .expect("built-in hand cloud");
    let map = JointMap::new(generator.model(), generator.joint_layout()).expect("joint map");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let frames: Vec<Vec<f64>> = (0..64)
        .map(|_| (0..22).map(|_| rng.random_range(-0.5..0.5)).collect())
        .collect();
    let generator = std::sync::Arc::new(generator);
    let mut cases = Vec::new();
    for mode in [SamplingMode::Fixed, SamplingMode::Fps] {
        let generator = generator.clone();
        let frames = frames.clone();
        let mut out = Vec::with_capacity(CLOUD_POINTS);
        let mut i = 0;
        cases.push(Case::new(
            format!(
                "hand cloud {mode}, {} samples -> {CLOUD_POINTS}",
                generator.total_samples()
            ),
            move || {
                i = (i + 1) % frames.len();
                generator
                    .cloud_into(black_box(&frames[i]), mode, CLOUD_POINTS, &mut out)
                    .expect("hand cloud");
                black_box(&out);
            },
        ));
    }
    let mut i = 0;
    cases.push(Case::new("forward kinematics, 30 links", move || {
        i = (i + 1) % frames.len();
        black_box(
            generator
                .model()
                .forward_kinematics(&map, black_box(&frames[i]))
                .expect("fk"),
        );
    }));
    cases
}

fn fps_cases() -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let hand = hand_like_cloud(&mut rng);
    // Points filling a volume prune worst (surfaces are what real clouds
    // are); this bounds what an odd input costs.
    let volume: Vec<Point> = (0..40_000)
        .map(|_| std::array::from_fn(|_| rng.random_range(0.0..0.4)))
        .collect();
    vec![
        Case::new(
            format!("fps {} -> {CLOUD_POINTS} (hand-like)", hand.len()),
            move || {
                black_box(farthest_point_sampling(black_box(&hand), CLOUD_POINTS, 0));
            },
        ),
        Case::new(
            format!("fps {} -> {CLOUD_POINTS} (uniform volume)", volume.len()),
            move || {
                black_box(farthest_point_sampling(black_box(&volume), CLOUD_POINTS, 0));
            },
        ),
    ]
}

fn contact_map_cases() -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let hand_all = hand_like_cloud(&mut rng);
    let hand: Vec<Point> = farthest_point_sampling(&hand_all, CLOUD_POINTS, 0)
        .into_iter()
        .map(|i| hand_all[i])
        .collect();
    // A 4 cm sphere 3 mm under the palm and finger roots: a grasp-like
    // share of near and far pairs.
    let (object, normals) = sphere_cloud(&mut rng, [-0.14, -0.50, 0.195], 0.04, CLOUD_POINTS);
    // The same hand 30 cm away: hardly any pair can be ruled out, the
    // kernel's worst case.
    let far_hand: Vec<Point> = hand.iter().map(|p| [p[0], p[1], p[2] + 0.3]).collect();
    let params = ContactParameters::default();
    let n = CLOUD_POINTS;
    let (o1, n1, h1) = (object.clone(), normals.clone(), hand.clone());
    let (o2, n2) = (object.clone(), normals);
    let (o3, h3) = (object.clone(), hand);
    let o4 = object;
    vec![
        Case::new(
            format!("contact map {n}x{n}, normals given (grasp)"),
            move || {
                black_box(contact_map(black_box(&o1), &n1, &h1, &params).ok());
            },
        ),
        Case::new(
            format!("contact map {n}x{n}, normals given (hand 30 cm off)"),
            move || {
                black_box(contact_map(black_box(&o2), &n2, &far_hand, &params).ok());
            },
        ),
        Case::new(
            format!("contact map {n}x{n}, normals estimated k=30 (grasp)"),
            move || {
                black_box(contact_map_estimating_normals(black_box(&o3), &h3, &params).ok());
            },
        ),
        Case::new(
            format!("normals {n} points, k={DEFAULT_NORMAL_NEIGHBORS}"),
            move || {
                black_box(estimate_normals(black_box(&o4), DEFAULT_NORMAL_NEIGHBORS));
            },
        ),
    ]
}

/// The L515's depth stream aligned to 640×480 colour, roughly.
const L515_640X480: CameraIntrinsics = CameraIntrinsics {
    width: 640,
    height: 480,
    fx: 605.0,
    fy: 605.0,
    cx: 320.0,
    cy: 240.0,
};

/// The L515's depth unit: 0.25 mm per count.
const L515_DEPTH_UNIT_M: f64 = 0.00025;

fn scene_cloud_cases() -> Vec<Case> {
    let (depth, camera_in_base) = synthetic_depth_frame(&L515_640X480);
    let workspace = WorkspaceBox::default();
    let frame = DepthPixels::Uint16 {
        data: &depth,
        unit_m: L515_DEPTH_UNIT_M,
    };
    let in_box = depth_to_points_in_box(frame, &L515_640X480, &camera_in_base, &workspace)
        .map_or(0, |points| points.len());
    let depth_for_crop = depth.clone();
    let (w, h) = (L515_640X480.width, L515_640X480.height);
    vec![
        Case::new(
            format!("scene {w}x{h} back-project + crop ({in_box} in box)"),
            move || {
                let frame = DepthPixels::Uint16 {
                    data: &depth_for_crop,
                    unit_m: L515_DEPTH_UNIT_M,
                };
                black_box(
                    depth_to_points_in_box(frame, &L515_640X480, &camera_in_base, &workspace).ok(),
                );
            },
        ),
        Case::new(
            format!("scene cloud {w}x{h} -> {CLOUD_POINTS} (crop + fps, {in_box} in box)"),
            move || {
                let frame = DepthPixels::Uint16 {
                    data: &depth,
                    unit_m: L515_DEPTH_UNIT_M,
                };
                black_box(
                    scene_cloud(
                        frame,
                        &L515_640X480,
                        &camera_in_base,
                        &workspace,
                        CLOUD_POINTS,
                    )
                    .ok(),
                );
            },
        ),
    ]
}

/// A ray-cast depth frame of a table (top at z = 0.12 m, inside the paper's
/// box, whose floor is z = 0.1 m) with a box, a sphere and a cylinder-ish
/// stack on it, seen from about 1.1 m in front of and above the workspace; 2% of
/// pixels have no return, as on dark or shiny surfaces. Returns the uint16
/// frame and the camera pose in the base frame.
fn synthetic_depth_frame(intrinsics: &CameraIntrinsics) -> (Vec<u16>, Isometry3<f64>) {
    let target = Vector3::new(-0.15, -0.55, 0.2);
    let eye = Vector3::new(-0.15, -1.4, 0.85);
    let forward = (target - eye).normalize();
    let right = forward.cross(&Vector3::z()).normalize();
    let down = forward.cross(&right);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[right, down, forward]));
    let camera_in_base = Isometry3::from_parts(
        Translation3::from(eye),
        UnitQuaternion::from_rotation_matrix(&rotation),
    );
    let table_top_m = 0.12;
    let boxes = [
        (
            Vector3::new(-0.30, -0.62, table_top_m),
            Vector3::new(-0.20, -0.54, table_top_m + 0.12),
        ),
        (
            Vector3::new(0.0, -0.50, table_top_m),
            Vector3::new(0.06, -0.44, table_top_m + 0.2),
        ),
    ];
    let spheres = [(Vector3::new(-0.1, -0.6, table_top_m + 0.05), 0.05)];
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut depth = Vec::with_capacity(intrinsics.pixel_count());
    for v in 0..intrinsics.height {
        for u in 0..intrinsics.width {
            let ray_camera = Vector3::new(
                (f64::from(u) - intrinsics.cx) / intrinsics.fx,
                (f64::from(v) - intrinsics.cy) / intrinsics.fy,
                1.0,
            );
            // Ray parameter = depth, since the camera-frame ray has z = 1.
            let ray = rotation * ray_camera;
            let mut nearest = f64::INFINITY;
            if ray.z < 0.0 {
                let t = (table_top_m - eye.z) / ray.z;
                let hit = eye + ray * t;
                if (-0.9..0.5).contains(&hit.x) && (-1.0..0.0).contains(&hit.y) {
                    nearest = t;
                }
            }
            for (lo, hi) in &boxes {
                nearest = nearest.min(ray_box(&eye, &ray, lo, hi));
            }
            for (centre, radius) in &spheres {
                nearest = nearest.min(ray_sphere(&eye, &ray, centre, *radius));
            }
            let missing = rng.random_bool(0.02);
            let counts = nearest / L515_DEPTH_UNIT_M;
            depth.push(if missing || counts >= f64::from(u16::MAX) {
                0
            } else {
                counts.round() as u16
            });
        }
    }
    (depth, camera_in_base)
}

fn ray_box(origin: &Vector3<f64>, ray: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>) -> f64 {
    let (mut enter, mut exit) = (0.0f64, f64::INFINITY);
    for axis in 0..3 {
        let (a, b) = (
            (lo[axis] - origin[axis]) / ray[axis],
            (hi[axis] - origin[axis]) / ray[axis],
        );
        enter = enter.max(a.min(b));
        exit = exit.min(a.max(b));
    }
    if enter <= exit { enter } else { f64::INFINITY }
}

fn ray_sphere(
    origin: &Vector3<f64>,
    ray: &Vector3<f64>,
    centre: &Vector3<f64>,
    radius: f64,
) -> f64 {
    let offset = origin - centre;
    let (a, b, c) = (
        ray.dot(ray),
        2.0 * ray.dot(&offset),
        offset.dot(&offset) - radius * radius,
    );
    let discriminant = b * b - 4.0 * a * c;
    if discriminant < 0.0 {
        return f64::INFINITY;
    }
    let t = (-b - discriminant.sqrt()) / (2.0 * a);
    if t > 0.0 { t } else { f64::INFINITY }
}

/// Points uniform on a sphere, and their outward normals.
fn sphere_cloud(
    rng: &mut ChaCha8Rng,
    centre_m: Point,
    radius_m: f32,
    count: usize,
) -> (Vec<Point>, Vec<Point>) {
    let mut points = Vec::with_capacity(count);
    let mut normals = Vec::with_capacity(count);
    while points.len() < count {
        let d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if !(0.1..=1.0).contains(&len) {
            continue;
        }
        let n = d.map(|c| c / len);
        points.push(std::array::from_fn(|i| centre_m[i] + radius_m * n[i]));
        normals.push(n);
    }
    (points, normals)
}

/// A stand-in for the hand cloud: 17 box-shaped links (palm, four fingers
/// of four links with the thumb among them) with 1024 area-weighted surface
/// samples each, concatenated link by link as the authors' cloud is.
fn hand_like_cloud(rng: &mut ChaCha8Rng) -> Vec<Point> {
    let palm_centre_m = [-0.15, -0.55, 0.25];
    let mut links: Vec<([f32; 3], [f32; 3])> = vec![(palm_centre_m, [0.045, 0.05, 0.012])];
    for finger in 0..4 {
        let x = palm_centre_m[0] - 0.036 + 0.024 * finger as f32;
        let mut y = palm_centre_m[1] + 0.05;
        for length_m in [0.02, 0.045, 0.035, 0.03] {
            links.push((
                [x, y + length_m / 2.0, palm_centre_m[2]],
                [0.011, length_m / 2.0, 0.012],
            ));
            y += length_m;
        }
    }
    debug_assert_eq!(links.len(), HAND_LINKS);
    let mut cloud = Vec::with_capacity(HAND_LINKS * SAMPLES_PER_LINK);
    for (centre, half) in links {
        for _ in 0..SAMPLES_PER_LINK {
            cloud.push(box_surface_sample(rng, centre, half));
        }
    }
    cloud
}

fn box_surface_sample(rng: &mut ChaCha8Rng, centre: [f32; 3], half: [f32; 3]) -> Point {
    let areas = [half[1] * half[2], half[0] * half[2], half[0] * half[1]];
    let pick = rng.random_range(0.0..areas.iter().sum::<f32>());
    let axis = if pick < areas[0] {
        0
    } else if pick < areas[0] + areas[1] {
        1
    } else {
        2
    };
    let mut p = [0.0; 3];
    for a in 0..3 {
        p[a] = if a == axis {
            if rng.random_bool(0.5) {
                half[a]
            } else {
                -half[a]
            }
        } else {
            rng.random_range(-half[a]..half[a])
        };
        p[a] += centre[a];
    }
    p
}

struct Timing {
    median: Duration,
    p99: Duration,
    iterations: usize,
}

fn time_case(case: &mut Case, iterations: usize) -> Timing {
    let warm_up_start = Instant::now();
    let mut warm_up_calls = 0;
    while warm_up_calls < WARM_UP_MIN_CALLS || warm_up_start.elapsed() < WARM_UP_MIN_TIME {
        (case.run)();
        warm_up_calls += 1;
    }
    let mut samples: Vec<Duration> = (0..iterations)
        .map(|_| {
            let t = Instant::now();
            (case.run)();
            t.elapsed()
        })
        .collect();
    samples.sort_unstable();
    let at = |q: f64| samples[((samples.len() - 1) as f64 * q).round() as usize];
    Timing {
        median: at(0.5),
        p99: at(0.99),
        iterations,
    }
}

fn millis(d: Duration) -> String {
    format!("{:.3} ms", d.as_secs_f64() * 1e3)
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick")
        || std::env::var("CORDVIP_BENCH_QUICK").is_ok_and(|v| !v.is_empty() && v != "0");
    // cargo passes `--bench`; anything else not starting with `-` filters.
    let filters: Vec<&String> = args.iter().filter(|a| !a.starts_with('-')).collect();
    let iterations = if quick {
        QUICK_ITERATIONS
    } else {
        FULL_ITERATIONS
    };

    println!(
        "{:<56} {:>12} {:>12} {:>6}",
        "kernel", "median", "p99", "iters"
    );
    for group in case_groups() {
        for mut case in group() {
            if !filters.is_empty() && !filters.iter().any(|f| case.name.contains(f.as_str())) {
                continue;
            }
            let timing = time_case(&mut case, iterations);
            println!(
                "{:<56} {:>12} {:>12} {:>6}",
                case.name,
                millis(timing.median),
                millis(timing.p99),
                timing.iterations
            );
        }
    }
}
