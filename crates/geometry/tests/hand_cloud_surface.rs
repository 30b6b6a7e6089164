//! Hand clouds lie on the link surfaces (checked independently with
//! parry3d), the `fixed` and `fps` modes cover the hand alike, and seeds
//! make the clouds reproducible. Uses the third-party LEAP Hand (skipped
//! without the sibling `shared` folder) and a primitives-only robot.

mod support;

use cordvip_geometry::GeometryError;
use cordvip_geometry::forward_kinematics::JointMap;
use cordvip_geometry::hand_cloud::{HandCloudConfig, HandCloudGenerator, SamplingMode};
use cordvip_geometry::robot_description::{GeometrySource, LoadOptions, RobotModel};

use support::{
    bounding_diagonal, chamfer, leap_generator, load_leap, parry_hand, random_configuration, rng,
    worst_surface_distance,
};

const SURFACE_TOLERANCE_M: f64 = 1e-5;

/// Every primitive URDF knows, with origins that rotate and offset them.
const PRIMITIVE_HAND: &str = r#"<robot name="primitive_hand">
  <link name="base"/>
  <link name="palm">
    <visual><origin xyz="0.01 0 0.02" rpy="0.1 0.2 0.3"/><geometry><box size="0.08 0.1 0.02"/></geometry></visual>
    <visual><origin xyz="0 0.05 0" rpy="1.5707963 0 0"/><geometry><cylinder radius="0.01" length="0.1"/></geometry></visual>
  </link>
  <link name="finger">
    <visual><origin xyz="0 0 0.03" rpy="0 0.4 0"/><geometry><capsule radius="0.01" length="0.04"/></geometry></visual>
    <visual><origin xyz="0 0 0.07"/><geometry><sphere radius="0.012"/></geometry></visual>
  </link>
  <link name="thumb"><visual><origin xyz="0 0 0.02" rpy="0 0 0.7"/><geometry><cylinder radius="0.008" length="0.04"/></geometry></visual></link>
  <joint name="lift" type="prismatic"><parent link="base"/><child link="palm"/><origin xyz="0.3 0 0.5" rpy="0 1 0"/>
    <axis xyz="0 0 1"/><limit lower="-0.2" upper="0.2" velocity="1"/></joint>
  <joint name="knuckle" type="revolute"><parent link="palm"/><child link="finger"/><origin xyz="0.04 0 0.03"/>
    <axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" velocity="1"/></joint>
  <joint name="spin" type="continuous"><parent link="palm"/><child link="thumb"/><origin xyz="-0.04 0.02 0.03" rpy="0.5 0 0"/>
    <axis xyz="1 1 0"/></joint>
</robot>"#;

#[allow(clippy::unwrap_used, reason = "test set-up")]
fn primitive_generator(seed: u64) -> HandCloudGenerator {
    let model = RobotModel::from_urdf_str(PRIMITIVE_HAND, None, &LoadOptions::default()).unwrap();
    let config = HandCloudConfig {
        hand_root_link: "palm".to_owned(),
        samples_per_link: 512,
        num_points: 256,
        seed,
        joint_layout: vec!["knuckle".to_owned(), "spin".to_owned(), "lift".to_owned()],
    };
    HandCloudGenerator::new(model, config).unwrap()
}

#[allow(
    clippy::unwrap_used,
    reason = "test helper: a failure should fail the test"
)]
fn check_on_surface(
    generator: &HandCloudGenerator,
    num_points: usize,
    configurations: usize,
    label: &str,
) {
    let parry = parry_hand(generator);
    let map = JointMap::new(generator.model(), generator.joint_layout()).unwrap();
    let mut rng = rng(5);
    for c in 0..configurations {
        let q = if c == 0 {
            vec![0.0; map.len()]
        } else {
            random_configuration(generator.model(), &map, &mut rng)
        };
        for mode in SamplingMode::ALL {
            let (points, links) = generator.cloud_with_links(&q, mode, num_points).unwrap();
            assert_eq!(points.len(), num_points);
            let worst = worst_surface_distance(generator, &parry, &q, &points, &links);
            eprintln!(
                "{label}: configuration {c}, {mode}: worst distance to link surface {worst:.2e} m"
            );
            assert!(
                worst < SURFACE_TOLERANCE_M,
                "{label} {mode}: {worst:e} m off the surface"
            );
            // Negative control: the check must notice points 1 mm off.
            let shifted: Vec<_> = points.iter().map(|p| [p[0] + 1e-3, p[1], p[2]]).collect();
            let worst_shifted = worst_surface_distance(generator, &parry, &q, &shifted, &links);
            assert!(
                worst_shifted > 2e-4,
                "{label} {mode}: check is blind ({worst_shifted:e})"
            );
        }
    }
}

#[test]
fn primitive_hand_points_lie_on_their_link_surfaces() {
    check_on_surface(&primitive_generator(0), 256, 4, "primitives");
}

#[test]
fn leap_visual_mesh_points_lie_on_their_link_surfaces() {
    let Some(model) = load_leap(&LoadOptions::default()) else {
        return;
    };
    let generator = leap_generator(model, 1024, 0);
    assert_eq!(generator.hand_link_names().len(), 17);
    assert_eq!(generator.total_samples(), 17 * 1024);
    check_on_surface(&generator, 1024, 3, "LEAP visual");
}

#[test]
fn leap_collision_points_lie_on_their_link_surfaces() {
    let Some(model) = load_leap(&LoadOptions {
        geometry: GeometrySource::Collision,
        ..Default::default()
    }) else {
        return;
    };
    let generator = leap_generator(model, 512, 0);
    check_on_surface(&generator, 1024, 2, "LEAP collision (boxes + tip meshes)");
}

#[test]
fn fixed_and_fps_cover_the_hand_alike() {
    let Some(model) = load_leap(&LoadOptions::default()) else {
        return;
    };
    let generator = leap_generator(model, 1024, 0);
    let map = JointMap::new(generator.model(), generator.joint_layout()).unwrap();
    let mut rng = rng(21);
    for c in 0..4 {
        let q = random_configuration(generator.model(), &map, &mut rng);
        let fps = generator.cloud(&q, SamplingMode::Fps, 1024).unwrap();
        let fixed = generator.cloud(&q, SamplingMode::Fixed, 1024).unwrap();
        let diagonal_m = bounding_diagonal(&fps);
        let chamfer_m = chamfer(&fps, &fixed);
        let ratio = chamfer_m / diagonal_m;
        eprintln!(
            "configuration {c}: Chamfer(fps, fixed) = {:.2} mm, hand diagonal {:.1} mm, ratio {:.2}%",
            chamfer_m * 1e3,
            diagonal_m * 1e3,
            ratio * 100.0
        );
        // Both are ~1024-point covers of the same surface; their mean
        // nearest-neighbour gap is about the point spacing, a few mm on a
        // ~25 cm hand. 5% of the diagonal would flag a link left out or a
        // subset bunched on a few links.
        assert!(ratio < 0.05, "configuration {c}: ratio {ratio}");
    }
}

#[test]
fn same_seed_same_cloud_other_seed_other_cloud() {
    let q = [0.3, -0.2, 0.05];
    let a = primitive_generator(1);
    let b = primitive_generator(1);
    let c = primitive_generator(2);
    for mode in SamplingMode::ALL {
        let ca = a.cloud(&q, mode, 256).unwrap();
        assert_eq!(ca, b.cloud(&q, mode, 256).unwrap(), "{mode}");
        assert_eq!(ca, a.cloud(&q, mode, 256).unwrap(), "{mode}: repeat call");
        assert_ne!(ca, c.cloud(&q, mode, 256).unwrap(), "{mode}");
    }
    let Some(model) = load_leap(&LoadOptions::default()) else {
        return;
    };
    let first = leap_generator(model.clone(), 256, 9);
    let again = leap_generator(model.clone(), 256, 9);
    let other = leap_generator(model, 256, 10);
    let q = [0.1; 16];
    for mode in SamplingMode::ALL {
        let cloud = first.cloud(&q, mode, 1024).unwrap();
        assert_eq!(cloud, again.cloud(&q, mode, 1024).unwrap());
        assert_ne!(cloud, other.cloud(&q, mode, 1024).unwrap());
    }
}

#[test]
fn bad_joint_vectors_are_errors_not_panics() {
    let generator = primitive_generator(0);
    for mode in SamplingMode::ALL {
        assert!(matches!(
            generator.cloud(&[0.0; 22], mode, 256),
            Err(GeometryError::JointCount {
                expected: 3,
                got: 22
            })
        ));
        assert!(matches!(
            generator.cloud(&[0.0, f64::NAN, 0.0], mode, 256),
            Err(GeometryError::NonFinite { index: 1, .. })
        ));
    }
}
