//! The hand's own surface at one joint configuration, as a depth tracker
//! needs it: which depth points lie on the hand (dropped before an object
//! is fitted, the way a robot self-filter keeps the arm out of a scene
//! cloud), and how much of an object's surface touches the hand (an object
//! the hand holds moves with the palm).
//!
//! The surface is the hand cloud's `Fixed` subset (forward kinematics of
//! the same description the point-cloud service uses), indexed once per
//! frame in a k-d tree; the queries are nearest-sample distances, so the
//! clearance should exceed half the samples' spacing.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::{Isometry3, Point3, Vector3};

use crate::hand_cloud::{HandCloudGenerator, SamplingMode};
use crate::object_cloud::ModelCloud;
use crate::{GeometryError, Point};

/// The hand's surface samples and palm pose for one joint vector, base
/// frame.
pub struct HandSurface {
    palm_in_base: Isometry3<f64>,
    tree: ImmutableKdTree<f32, 3>,
}

impl std::fmt::Debug for HandSurface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("HandSurface")
            .field("palm_in_base", &self.palm_in_base)
            .field("samples", &self.tree.size())
            .finish()
    }
}

impl HandSurface {
    /// The hand of `generator` at `joints` (layout order), sampled with
    /// `samples` points.
    pub fn new(
        generator: &HandCloudGenerator,
        joints: &[f64],
        samples: usize,
    ) -> Result<Self, GeometryError> {
        let points = generator.cloud(joints, SamplingMode::Fixed, samples)?;
        let palm_in_base = generator.root_in_base(joints)?;
        Self::from_points(palm_in_base, &points)
    }

    /// A surface from samples already posed in the base frame.
    pub fn from_points(
        palm_in_base: Isometry3<f64>,
        points: &[Point],
    ) -> Result<Self, GeometryError> {
        if points.is_empty() {
            return Err(GeometryError::Empty {
                what: "hand surface samples".into(),
            });
        }
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(points).map_err(|e| {
            GeometryError::InvalidParameter {
                name: "hand surface".into(),
                reason: format!("cannot index the hand samples: {e}"),
            }
        })?;
        Ok(HandSurface { palm_in_base, tree })
    }

    /// The hand root link (the palm) in the base frame.
    pub fn palm_in_base(&self) -> &Isometry3<f64> {
        &self.palm_in_base
    }

    fn near(&self, point: &Point, squared_m2: f32) -> bool {
        self.tree
            .query(point)
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute()
            .distance
            <= squared_m2
    }

    /// `points` (base frame) less those within `clearance_m` of the hand.
    pub fn without_hand(&self, mut points: Vec<Point>, clearance_m: f64) -> Vec<Point> {
        let squared = (clearance_m * clearance_m) as f32;
        points.retain(|p| !self.near(p, squared));
        points
    }

    /// How `model`, placed at `object_in_base`, touches the hand: its
    /// samples within `distance_m` of the hand's surface and how their
    /// outward normals balance.
    pub fn touch(
        &self,
        model: &ModelCloud,
        object_in_base: &Isometry3<f64>,
        distance_m: f64,
    ) -> Touch {
        let squared = (distance_m * distance_m) as f32;
        let mut samples = 0;
        let mut normal_sum = Vector3::zeros();
        for (point, normal) in model.points.iter().zip(&model.normals) {
            let placed = object_in_base.transform_point(&Point3::new(
                f64::from(point[0]),
                f64::from(point[1]),
                f64::from(point[2]),
            ));
            if self.near(
                &[placed.x as f32, placed.y as f32, placed.z as f32],
                squared,
            ) {
                samples += 1;
                normal_sum += Vector3::new(
                    f64::from(normal[0]),
                    f64::from(normal[1]),
                    f64::from(normal[2]),
                );
            }
        }
        Touch {
            samples,
            normal_balance: if samples == 0 {
                1.0
            } else {
                normal_sum.norm() / samples as f64
            },
        }
    }
}

/// Where an object touches the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Touch {
    /// Model samples within the contact distance.
    pub samples: usize,
    /// Length of the touching samples' mean outward normal, 0..1: 1 when
    /// the hand touches one face only (it rests on or pushes the object),
    /// near 0 when it touches opposite faces (it grips the object).
    pub normal_balance: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot_description::RobotModel;

    #[test]
    fn points_on_the_hand_are_dropped_and_others_kept() {
        let generator = HandCloudGenerator::new(
            RobotModel::builtin().unwrap(),
            crate::hand_cloud::HandCloudConfig::default(),
        )
        .unwrap();
        let joints = [0.0; 22];
        let samples = generator.cloud(&joints, SamplingMode::Fixed, 512).unwrap();
        let surface = HandSurface::new(&generator, &joints, 2048).unwrap();
        let palm = surface.palm_in_base().translation.vector;
        let far: Point = [palm.x as f32 + 1.0, palm.y as f32, palm.z as f32];
        let kept = surface.without_hand(samples.iter().copied().chain([far]).collect(), 0.005);
        assert_eq!(kept, vec![far]);
    }

    #[test]
    fn a_touch_from_one_side_is_unbalanced_and_from_two_balanced() {
        // The hand: two 5 x 5 grids of samples 1 cm apart, in z = 0 and
        // z = 0.05.
        let grid: Vec<Point> = (0..50)
            .map(|i| {
                let j = i % 25;
                let z = if i < 25 { 0.0 } else { 0.05 };
                [(j % 5) as f32 * 0.01, (j / 5) as f32 * 0.01, z]
            })
            .collect();
        let surface = HandSurface::from_points(Isometry3::identity(), &grid).unwrap();
        // A 4 cm slab's bottom and top samples, normals outward.
        let model = ModelCloud {
            points: vec![[0.0, 0.0, -0.02], [0.0, 0.0, 0.02]],
            normals: vec![[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]],
        };
        let gripped = surface.touch(&model, &Isometry3::translation(0.02, 0.02, 0.025), 0.006);
        assert_eq!(gripped.samples, 2);
        assert!(gripped.normal_balance < 1e-9);
        let resting = surface.touch(&model, &Isometry3::translation(0.02, 0.02, 0.073), 0.006);
        assert_eq!(resting.samples, 1);
        assert!((resting.normal_balance - 1.0).abs() < 1e-9);
        let apart = surface.touch(&model, &Isometry3::translation(0.02, 0.02, 0.3), 0.006);
        assert_eq!(apart.samples, 0);
        assert!(HandSurface::from_points(Isometry3::identity(), &[]).is_err());
    }
}
