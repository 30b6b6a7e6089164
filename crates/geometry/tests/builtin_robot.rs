//! The project's own UR5 + LEAP description (`assets/robot/`), as the
//! stack uses it: the 22-vector contract, the hand cloud on its primitives,
//! and agreement with the third-party LEAP URDF it was derived from.

mod support;

use cordvip_geometry::forward_kinematics::JointMap;
use cordvip_geometry::hand_cloud::{
    BUILTIN_JOINT_LAYOUT, DEFAULT_HAND_ROOT_LINK, HandCloudConfig, HandCloudGenerator, SamplingMode,
};
use cordvip_geometry::robot_description::{LoadOptions, RobotModel};
use nalgebra::{Isometry3, Point3, Vector3};

use support::{
    bounding_diagonal, chamfer, load_leap, parry_hand, random_configuration, rng,
    worst_surface_distance,
};

const TIPS: [&str; 4] = [
    "index_tip_head",
    "middle_tip_head",
    "ring_tip_head",
    "thumb_tip_head",
];

#[allow(clippy::unwrap_used, reason = "test set-up")]
fn builtin_generator() -> HandCloudGenerator {
    HandCloudGenerator::new(RobotModel::builtin().unwrap(), HandCloudConfig::default()).unwrap()
}

#[test]
fn builtin_description_matches_the_joint_contract() {
    let model = RobotModel::builtin().unwrap();
    assert_eq!(model.name(), "ur5_leap_right");
    assert_eq!(model.root_link_name(), "base");
    let mut movable = model.movable_joint_names();
    movable.sort_unstable();
    let mut contract = BUILTIN_JOINT_LAYOUT.to_vec();
    contract.sort_unstable();
    assert_eq!(
        movable, contract,
        "the 22 movable joints are exactly the contract's"
    );
    let map = JointMap::new(&model, &BUILTIN_JOINT_LAYOUT).unwrap();
    assert_eq!(map.len(), 22);
    let limits = model.joint_limits("leap_13").unwrap();
    assert_eq!((limits.lower, limits.upper), (-0.47, 2.443));
    let elbow = model.joint_limits("elbow").unwrap();
    assert!((elbow.upper - std::f64::consts::PI).abs() < 1e-9);

    let hand = model.subtree_links_by_name(DEFAULT_HAND_ROOT_LINK).unwrap();
    let with_geometry = hand
        .iter()
        .filter(|&&l| !model.links()[l].geometry.is_empty())
        .count();
    assert_eq!(with_geometry, 17);
    assert!(model.link("flange").unwrap().geometry.is_empty());

    // The README's flange position at q = 0 (closed-form UR5 DH).
    let poses = model.forward_kinematics(&map, &[0.0; 22]).unwrap();
    let flange = poses.base_from_link[model.link_index("flange").unwrap()]
        .translation
        .vector;
    assert!(
        (flange - Vector3::new(-0.81725, -0.19145, -0.005491)).norm() < 1e-9,
        "{flange}"
    );
}

#[test]
fn builtin_hand_cloud_lies_on_the_outer_surface_of_its_primitives() {
    let generator = builtin_generator();
    assert_eq!(generator.total_samples(), 17 * 1024);
    assert_eq!(generator.hand_link_names()[0], "palm");
    let parry = parry_hand(&generator);
    let map = JointMap::new(generator.model(), generator.joint_layout()).unwrap();
    let mut rng = rng(8);
    // Offsets to the 26 neighbours of a point on a tiny cube: a point on the
    // outer surface has at least one that leaves every primitive of its link.
    let offsets: Vec<Vector3<f64>> = (0..27)
        .filter(|&i| i != 13)
        .map(|i| {
            Vector3::new(
                f64::from(i % 3) - 1.0,
                f64::from(i / 3 % 3) - 1.0,
                f64::from(i / 9) - 1.0,
            ) * 2e-5
        })
        .collect();
    let buried = |h: usize, p: &Point3<f64>| {
        offsets
            .iter()
            .all(|d| parry[h].iter().any(|e| e.contains(&(p + d))))
    };

    // Negative control: a point on the face the palm's two middle boxes
    // share (x = −30 mm) is buried.
    let palm = generator
        .hand_link_names()
        .iter()
        .position(|&n| n == "palm")
        .unwrap();
    assert!(buried(palm, &Point3::new(-0.030, -0.04, -0.01)));

    for c in 0..3 {
        let q = random_configuration(generator.model(), &map, &mut rng);
        let poses = generator.model().forward_kinematics(&map, &q).unwrap();
        for mode in SamplingMode::ALL {
            let (points, links) = generator.cloud_with_links(&q, mode, 1024).unwrap();
            let worst = worst_surface_distance(&generator, &parry, &q, &points, &links);
            eprintln!(
                "builtin configuration {c}, {mode}: worst distance to link surface {worst:.2e} m"
            );
            assert!(worst < 1e-5);
            for (p, &h) in points.iter().zip(&links) {
                let link = generator.hand_links()[h as usize];
                let in_link = poses.base_from_link[link].inverse()
                    * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                assert!(
                    !buried(h as usize, &in_link),
                    "{mode}: point on an internal face of {}",
                    generator.hand_link_names()[h as usize]
                );
            }
        }
    }
}

#[test]
fn builtin_hand_kinematics_equal_the_third_party_leap_urdf() {
    let Some(leap) = load_leap(&LoadOptions::default()) else {
        return;
    };
    let builtin = RobotModel::builtin().unwrap();
    let builtin_map = JointMap::new(&builtin, &BUILTIN_JOINT_LAYOUT).unwrap();
    let motor_names: Vec<String> = (0..16).map(|i| i.to_string()).collect();
    let leap_map = JointMap::new(&leap, &motor_names).unwrap();
    let palm_from = |model: &RobotModel,
                     palm: &str,
                     poses: &cordvip_geometry::forward_kinematics::LinkPoses,
                     link: &str| {
        let base_from_palm = poses.base_from_link[model.link_index(palm).unwrap()];
        base_from_palm.inverse() * poses.base_from_link[model.link_index(link).unwrap()]
    };
    let mut rng = rng(4);
    for _ in 0..10 {
        let q = random_configuration(&builtin, &builtin_map, &mut rng);
        let builtin_poses = builtin.forward_kinematics(&builtin_map, &q).unwrap();
        let leap_poses = leap.forward_kinematics(&leap_map, &q[..16]).unwrap();
        for tip in TIPS {
            let ours: Isometry3<f64> = palm_from(&builtin, "palm", &builtin_poses, tip);
            let theirs = palm_from(&leap, "palm_lower", &leap_poses, tip);
            let gap = (ours.translation.vector - theirs.translation.vector).norm()
                + (ours.rotation.inverse() * theirs.rotation).angle();
            assert!(gap < 1e-12, "{tip}: {gap:e}");
        }
    }
}

#[test]
fn builtin_primitive_hand_resembles_the_mesh_hand() {
    let Some(leap) = load_leap(&LoadOptions::default()) else {
        return;
    };
    let builtin = builtin_generator();
    let mesh_hand = support::leap_generator(leap, 1024, 0);
    let map = JointMap::new(builtin.model(), builtin.joint_layout()).unwrap();
    let mut rng = rng(12);
    for c in 0..3 {
        let q = random_configuration(builtin.model(), &map, &mut rng);
        // Both clouds in their palm frames: the arm and the mounts differ.
        let to_palm = |generator: &HandCloudGenerator,
                       joints: &[f64],
                       cloud: Vec<[f32; 3]>|
         -> Vec<[f32; 3]> {
            let gmap = JointMap::new(generator.model(), generator.joint_layout()).unwrap();
            let poses = generator.model().forward_kinematics(&gmap, joints).unwrap();
            let palm_from_base = poses.base_from_link[generator.hand_links()[0]].inverse();
            cloud
                .iter()
                .map(|p| {
                    let v = palm_from_base
                        * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                    [v.x as f32, v.y as f32, v.z as f32]
                })
                .collect()
        };
        let ours = to_palm(
            &builtin,
            &q,
            builtin.cloud(&q, SamplingMode::Fps, 1024).unwrap(),
        );
        let theirs = to_palm(
            &mesh_hand,
            &q[..16],
            mesh_hand.cloud(&q[..16], SamplingMode::Fps, 1024).unwrap(),
        );
        let chamfer_m = chamfer(&ours, &theirs);
        let diagonal_m = bounding_diagonal(&theirs);
        eprintln!(
            "configuration {c}: Chamfer(builtin primitives, dex-urdf meshes) = {:.2} mm of a {:.0} mm hand",
            chamfer_m * 1e3,
            diagonal_m * 1e3
        );
        assert!(chamfer_m < 0.05 * diagonal_m);
    }
}
