//! Helpers shared by the integration tests: where the third-party LEAP
//! Hand lives, random configurations, and an independent surface-distance
//! check built on parry3d.

#![allow(dead_code)] // each test binary uses a different part
#![allow(
    clippy::unwrap_used,
    reason = "test set-up: a failure should fail the test"
)]

use std::path::PathBuf;

use cordvip_geometry::Point;
use cordvip_geometry::forward_kinematics::JointMap;
use cordvip_geometry::hand_cloud::{HandCloudConfig, HandCloudGenerator};
use cordvip_geometry::robot_description::{LinkGeometry, LoadOptions, RobotModel};
use cordvip_geometry::surface_sampling::Shape;
use nalgebra::{Isometry3, Point3};
use parry3d::math::Vector as ParryVector;
use parry3d::query::PointQuery;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The LEAP Hand URDF in the sibling `shared` folder of the checkout, if
/// this checkout has one.
pub fn leap_urdf() -> Option<PathBuf> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/assets/leap_hand/leap_hand_right.urdf");
    if path.is_file() {
        Some(path)
    } else {
        eprintln!(
            "skipping: third-party LEAP URDF not found at {} (only checkouts with ../shared have it)",
            path.display()
        );
        None
    }
}

/// The LEAP joints in motor-ID order, the hand part of the 22-vector.
pub fn leap_motor_joints() -> Vec<String> {
    (0..16).map(|i| i.to_string()).collect()
}

pub const LEAP_HAND_ROOT: &str = "palm_lower";

pub fn load_leap(options: &LoadOptions) -> Option<RobotModel> {
    let path = leap_urdf()?;
    match RobotModel::from_urdf_file(&path, options) {
        Ok(model) => Some(model),
        Err(e) => panic!("LEAP URDF failed to load: {e}"),
    }
}

pub fn leap_generator(model: RobotModel, samples_per_link: usize, seed: u64) -> HandCloudGenerator {
    let config = HandCloudConfig {
        hand_root_link: LEAP_HAND_ROOT.to_owned(),
        samples_per_link,
        num_points: 1024,
        seed,
        joint_layout: leap_motor_joints(),
    };
    HandCloudGenerator::new(model, config).unwrap()
}

/// A uniformly random configuration within each joint's limits, in the
/// map's order.
pub fn random_configuration(model: &RobotModel, map: &JointMap, rng: &mut ChaCha8Rng) -> Vec<f64> {
    map.joint_of_slot()
        .iter()
        .map(|&j| {
            let limits = model.joints()[j].limits;
            let (lo, hi) = if limits.lower.is_finite() && limits.upper.is_finite() {
                (limits.lower, limits.upper)
            } else {
                (-std::f64::consts::PI, std::f64::consts::PI)
            };
            lo + (hi - lo) * rng.random::<f64>()
        })
        .collect()
}

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// One link element as parry sees it, with its placement in the link.
pub struct ParryElement {
    geometry_from_link: Isometry3<f64>,
    shape: ParryShape,
}

enum ParryShape {
    Mesh(Box<parry3d::shape::TriMesh>),
    Cuboid(parry3d::shape::Cuboid),
    /// parry's cylinder axis is y; URDF's is z.
    Cylinder(parry3d::shape::Cylinder),
    Ball(parry3d::shape::Ball),
    Capsule(parry3d::shape::Capsule),
}

fn vector(x: f64, y: f64, z: f64) -> ParryVector {
    ParryVector::new(x as f32, y as f32, z as f32)
}

impl ParryElement {
    pub fn new(element: &LinkGeometry) -> Self {
        let shape = match &element.shape {
            Shape::Mesh(mesh) => ParryShape::Mesh(Box::new(
                parry3d::shape::TriMesh::new(
                    mesh.vertices
                        .iter()
                        .map(|v| vector(v.x, v.y, v.z))
                        .collect(),
                    mesh.triangles.clone(),
                )
                .unwrap(),
            )),
            Shape::Box { size } => ParryShape::Cuboid(parry3d::shape::Cuboid::new(vector(
                size.x / 2.0,
                size.y / 2.0,
                size.z / 2.0,
            ))),
            Shape::Cylinder { radius, length } => ParryShape::Cylinder(
                parry3d::shape::Cylinder::new((length / 2.0) as f32, *radius as f32),
            ),
            Shape::Sphere { radius } => ParryShape::Ball(parry3d::shape::Ball::new(*radius as f32)),
            Shape::Capsule { radius, length } => ParryShape::Capsule(
                parry3d::shape::Capsule::new_z((length / 2.0) as f32, *radius as f32),
            ),
        };
        Self {
            geometry_from_link: element.link_from_geometry.inverse(),
            shape,
        }
    }

    /// Unsigned distance (m) from a point in the link frame to the surface.
    /// (parry's `distance_to_local_point` with `solid = false` is negative
    /// for a point it considers inside, hence the `abs`.)
    pub fn distance(&self, point_in_link: &Point3<f64>) -> f64 {
        let p = self.geometry_from_link * point_in_link;
        let d = match &self.shape {
            ParryShape::Mesh(s) => s.distance_to_local_point(vector(p.x, p.y, p.z), false),
            ParryShape::Cuboid(s) => s.distance_to_local_point(vector(p.x, p.y, p.z), false),
            ParryShape::Cylinder(s) => s.distance_to_local_point(vector(p.x, p.z, p.y), false),
            ParryShape::Ball(s) => s.distance_to_local_point(vector(p.x, p.y, p.z), false),
            ParryShape::Capsule(s) => s.distance_to_local_point(vector(p.x, p.y, p.z), false),
        };
        f64::from(d).abs()
    }
}

impl ParryElement {
    /// Whether a link-frame point is inside (or on) this solid primitive;
    /// meshes count as containing nothing.
    pub fn contains(&self, point_in_link: &Point3<f64>) -> bool {
        let p = self.geometry_from_link * point_in_link;
        match &self.shape {
            ParryShape::Mesh(_) => false,
            ParryShape::Cuboid(s) => s.contains_local_point(vector(p.x, p.y, p.z)),
            ParryShape::Cylinder(s) => s.contains_local_point(vector(p.x, p.z, p.y)),
            ParryShape::Ball(s) => s.contains_local_point(vector(p.x, p.y, p.z)),
            ParryShape::Capsule(s) => s.contains_local_point(vector(p.x, p.y, p.z)),
        }
    }
}

/// parry versions of every geometry element of each hand link, in the
/// generator's hand-link order.
pub fn parry_hand(generator: &HandCloudGenerator) -> Vec<Vec<ParryElement>> {
    generator
        .hand_links()
        .iter()
        .map(|&l| {
            generator.model().links()[l]
                .geometry
                .iter()
                .map(ParryElement::new)
                .collect()
        })
        .collect()
}

/// The largest distance from a hand-cloud point to the surface of the link
/// it was sampled on, after moving it back into that link's frame.
pub fn worst_surface_distance(
    generator: &HandCloudGenerator,
    parry: &[Vec<ParryElement>],
    joints: &[f64],
    points: &[Point],
    links: &[u32],
) -> f64 {
    let map = JointMap::new(generator.model(), generator.joint_layout()).unwrap();
    let poses = generator.model().forward_kinematics(&map, joints).unwrap();
    let mut worst: f64 = 0.0;
    for (p, &h) in points.iter().zip(links) {
        let link = generator.hand_links()[h as usize];
        let link_from_base = poses.base_from_link[link].inverse();
        let in_link =
            link_from_base * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let d = parry[h as usize]
            .iter()
            .map(|e| e.distance(&in_link))
            .fold(f64::INFINITY, f64::min);
        worst = worst.max(d);
    }
    worst
}

/// Symmetric Chamfer distance (mean nearest-neighbour distance both ways,
/// averaged), brute force.
pub fn chamfer(a: &[Point], b: &[Point]) -> f64 {
    let one_way = |from: &[Point], to: &[Point]| -> f64 {
        from.iter()
            .map(|p| {
                to.iter()
                    .map(|q| {
                        let d = [p[0] - q[0], p[1] - q[1], p[2] - q[2]];
                        f64::from(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
                    })
                    .fold(f64::INFINITY, f64::min)
                    .sqrt()
            })
            .sum::<f64>()
            / from.len() as f64
    };
    0.5 * (one_way(a, b) + one_way(b, a))
}

/// Diagonal of the axis-aligned bounding box, m.
pub fn bounding_diagonal(points: &[Point]) -> f64 {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    (0..3)
        .map(|k| f64::from(hi[k] - lo[k]).powi(2))
        .sum::<f64>()
        .sqrt()
}
