//! The third-party LEAP Hand URDF (dex-urdf, OBJ meshes) loads, and its
//! forward kinematics moves the fingertips the way the joint axes say.
//! Skips, with a message, in a checkout without the sibling `shared` folder.

mod support;

use cordvip_geometry::forward_kinematics::JointMap;
use cordvip_geometry::robot_description::{GeometrySource, JointKind, LoadOptions};
use cordvip_geometry::surface_sampling::Shape;
use nalgebra::Vector3;

use support::{load_leap, random_configuration, rng};

const TIPS: [&str; 4] = [
    "index_tip_head",
    "middle_tip_head",
    "ring_tip_head",
    "thumb_tip_head",
];

#[test]
fn leap_urdf_loads_with_visual_and_collision_geometry() {
    let Some(model) = load_leap(&LoadOptions::default()) else {
        return;
    };
    assert_eq!(model.root_link_name(), "base");
    assert_eq!(model.links().len(), 22);
    assert_eq!(model.joints().len(), 21);
    // Depth-first: on each finger the palm-side joint (1, 5, 9) comes first.
    assert_eq!(
        model.movable_joint_names(),
        [
            "1", "0", "2", "3", "5", "4", "6", "7", "9", "8", "10", "11", "12", "13", "14", "15"
        ]
    );
    let hand = model.subtree_links_by_name("palm_lower").unwrap();
    assert_eq!(hand.len(), 21, "palm, 16 finger links, 4 tip markers");
    let with_geometry = hand
        .iter()
        .filter(|&&l| !model.links()[l].geometry.is_empty())
        .count();
    assert_eq!(with_geometry, 17, "the authors' 17 hand links");
    for joint in model.joints().iter().filter(|j| j.kind.is_movable()) {
        assert_eq!(joint.kind, JointKind::Revolute);
        // The README: every joint turns about −z.
        assert_eq!(
            joint.axis.into_inner(),
            -Vector3::z(),
            "joint {}",
            joint.name
        );
    }
    let limits = model.joint_limits("13").unwrap();
    assert_eq!((limits.lower, limits.upper), (-0.47, 2.443));
    let palm = &model.link("palm_lower").unwrap().geometry;
    assert_eq!(palm.len(), 1);
    assert!(matches!(&palm[0].shape, Shape::Mesh(m) if m.triangles.len() > 80_000));
    // Visual meshes are sized in metres: the palm's surface is tens of cm².
    let palm_area_m2 = palm[0].shape.area();
    assert!((0.005..0.1).contains(&palm_area_m2), "{palm_area_m2}");

    let collision = load_leap(&LoadOptions {
        geometry: GeometrySource::Collision,
        ..Default::default()
    })
    .unwrap();
    let fingertip = &collision.link("fingertip").unwrap().geometry;
    assert_eq!(fingertip.len(), 4, "three boxes and the white tip mesh");
    assert!(matches!(fingertip[3].shape, Shape::Mesh(_)));
    assert!(matches!(fingertip[0].shape, Shape::Box { .. }));
}

#[test]
fn fingertips_move_as_the_joint_axes_say() {
    let Some(model) = load_leap(&LoadOptions {
        geometry: GeometrySource::None,
        ..Default::default()
    }) else {
        return;
    };
    let map = JointMap::new(&model, &support::leap_motor_joints()).unwrap();
    let tips: Vec<usize> = TIPS.iter().map(|t| model.link_index(t).unwrap()).collect();
    let dq = 1e-5;
    let mut rng = rng(11);
    let mut checked = 0;
    // Largest tip motion seen per joint: a tip can lie close to one of its
    // joints' axes in some configurations (the thumb's distal chain runs
    // along joint 13's axis when flat), but not in all of them.
    let mut largest_motion_m = vec![0.0f64; map.len()];
    for c in 0..5 {
        let q = if c == 0 {
            vec![0.0; map.len()]
        } else {
            random_configuration(&model, &map, &mut rng)
        };
        let poses = model.forward_kinematics(&map, &q).unwrap();
        for (slot, &joint_index) in map.joint_of_slot().iter().enumerate() {
            let joint = &model.joints()[joint_index];
            let base_from_joint = poses.base_from_link[joint.parent_link] * joint.parent_from_joint;
            let axis_in_base = base_from_joint.rotation * joint.axis.into_inner();
            let joint_origin_in_base = base_from_joint.translation.vector;
            let moved_by = model.subtree_links(joint.child_link);

            let mut q_plus = q.clone();
            q_plus[slot] += dq;
            let poses_plus = model.forward_kinematics(&map, &q_plus).unwrap();
            for &tip in &tips {
                let before = poses.base_from_link[tip].translation.vector;
                let after = poses_plus.base_from_link[tip].translation.vector;
                let predicted = if moved_by.contains(&tip) {
                    axis_in_base.cross(&(before - joint_origin_in_base)) * dq
                } else {
                    Vector3::zeros()
                };
                let error = (after - before - predicted).norm();
                // Second-order term: |r| dq² / 2 with |r| < 0.2 m.
                assert!(
                    error < 1e-10,
                    "joint {} tip {}: error {error:e}",
                    joint.name,
                    model.links()[tip].name
                );
                if moved_by.contains(&tip) {
                    checked += 1;
                    largest_motion_m[slot] = largest_motion_m[slot].max(predicted.norm());
                }
            }
        }
    }
    // Each finger's 4 joints move its own tip only: 16 (joint, tip) pairs.
    assert_eq!(checked, 5 * 16);
    for (slot, motion_m) in largest_motion_m.iter().enumerate() {
        // 1 mm of lever arm or more at some configuration.
        assert!(
            *motion_m > 1e-3 * dq,
            "joint {} never moved its tip",
            map.names()[slot]
        );
    }
}
