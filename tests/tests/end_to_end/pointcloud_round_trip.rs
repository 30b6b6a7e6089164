//! Every point-cloud call over a real socket: health, reflection, and the
//! shapes and values of each reply.

// Test helpers fail the test by panicking, as assertions do.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use cordvip_e2e::{CUP_OBJ, PointCloudServer, joints_all, reflected_services};
use cordvip_proto::convert::{Tensor, encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use nalgebra::{Isometry3, Vector3};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_reports_serving_and_reflection_lists_the_service() {
    let server = PointCloudServer::start(&[]).await;
    let channel = server.channel().await;
    for service in ["", cordvip_pointcloud::SERVICE_NAME] {
        let status = HealthClient::new(channel.clone())
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner()
            .status;
        assert_eq!(status, ServingStatus::Serving as i32, "service {service:?}");
    }

    let names = reflected_services(channel).await;
    assert!(
        names.iter().any(|n| n == cordvip_pointcloud::SERVICE_NAME),
        "{names:?}"
    );
    assert!(
        names.iter().any(|n| n == "grpc.health.v1.Health"),
        "{names:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn describe_reports_the_builtin_robot() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    let d = client
        .describe(v1::DescribeRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(d.joint_names.len(), 22);
    assert_eq!(d.joint_names[0], "leap_0");
    assert_eq!(d.joint_names[16], "shoulder_pan");
    assert_eq!(d.base_link, "base");
    assert!(
        d.hand_links.iter().any(|l| l == "palm"),
        "{:?}",
        d.hand_links
    );
    assert_eq!(d.hand_points, 1024);
    assert_eq!(d.default_mode, v1::HandSamplingMode::Fps as i32);
    assert_eq!(d.lower_limit_rad.len(), 22);
    assert!(
        d.lower_limit_rad
            .iter()
            .zip(&d.upper_limit_rad)
            .all(|(lo, hi)| lo < hi)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn hand_cloud_batches_frames_in_both_modes() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    let mut joints = joints_all(0.0);
    joints.extend(joints_all(0.3));
    joints.extend(joints_all(-0.2));
    for mode in [v1::HandSamplingMode::Fps, v1::HandSamplingMode::Fixed] {
        let reply = client
            .hand_cloud(v1::HandCloudRequest {
                joint_positions: Some(encode_f32(&[3, 22], &joints)),
                mode: mode as i32,
                num_points: 256,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(reply.mode, mode as i32);
        let cloud = Tensor::decode("points", reply.points.as_ref()).unwrap();
        assert_eq!(cloud.shape, [3, 256, 3]);
        // Frames differ: the arm moved.
        assert_ne!(cloud.values[..768], cloud.values[768..1536]);
    }
    // One frame as a bare (22,) vector, default point count and mode.
    let reply = client
        .hand_cloud(v1::HandCloudRequest {
            joint_positions: Some(encode_f32(&[22], &joints_all(0.1))),
            mode: 0,
            num_points: 0,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.mode, v1::HandSamplingMode::Fps as i32);
    assert_eq!(
        Tensor::decode("p", reply.points.as_ref()).unwrap().shape,
        [1, 1024, 3]
    );
}

fn cup_model(object_id: &str) -> v1::RegisterObjectRequest {
    v1::RegisterObjectRequest {
        model: Some(v1::ObjectModel {
            object_id: object_id.into(),
            geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
                format: v1::MeshFormat::Obj as i32,
                data: CUP_OBJ.to_vec(),
                scale: 1.0,
            })),
        }),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn object_clouds_follow_their_poses_with_per_object_budgets() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    let registered = client
        .register_object(cup_model("cup"))
        .await
        .unwrap()
        .into_inner();
    // The cup's base is at z = 0 in its file, so its centre sits above.
    assert!(registered.source_from_centre_m.unwrap().z > 0.01);
    let mut block = Vec::new();
    for corner in 0..8u8 {
        block.extend([
            f32::from(corner & 1) * 0.05,
            f32::from((corner >> 1) & 1) * 0.05,
            f32::from((corner >> 2) & 1) * 0.05,
        ]);
    }
    client
        .register_object(v1::RegisterObjectRequest {
            model: Some(v1::ObjectModel {
                object_id: "block".into(),
                geometry: Some(v1::object_model::Geometry::Points(encode_f32(
                    &[8, 3],
                    &block,
                ))),
            }),
        })
        .await
        .unwrap();

    let at = |x: f64, y: f64, z: f64| encode_pose(&Isometry3::translation(x, y, z));
    let reply = client
        .object_cloud(v1::ObjectCloudRequest {
            objects: vec![
                v1::ObjectTrack {
                    object_id: "cup".into(),
                    object_in_base: vec![at(0.0, -0.5, 0.2), at(0.1, -0.5, 0.2)],
                    num_points: 824,
                },
                v1::ObjectTrack {
                    object_id: "block".into(),
                    object_in_base: vec![at(-0.2, -0.6, 0.15), at(-0.2, -0.6, 0.15)],
                    num_points: 200,
                },
            ],
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.object_points, [824, 200]);
    let points = Tensor::decode("points", reply.points.as_ref()).unwrap();
    assert_eq!(points.shape, [2, 1024, 3]);
    let normals = Tensor::decode("normals", reply.normals.as_ref()).unwrap();
    assert_eq!(normals.shape, [2, 1024, 3]);
    // The cup's centre is its pose; moving the pose by 10 cm in x moves
    // every cup point by exactly that.
    let frame = |t: usize| &points.values[t * 1024 * 3..(t + 1) * 1024 * 3];
    let cup_centre = |t: usize| {
        let cup = &frame(t)[..824 * 3];
        let mut c = Vector3::<f64>::zeros();
        for p in cup.chunks_exact(3) {
            c += Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        }
        c / 824.0
    };
    assert!((cup_centre(0) - Vector3::new(0.0, -0.5, 0.2)).norm() < 0.01);
    for (a, b) in frame(0)[..824 * 3]
        .chunks_exact(3)
        .zip(frame(1)[..824 * 3].chunks_exact(3))
    {
        assert!((b[0] - a[0] - 0.1).abs() < 1e-5 && (b[1] - a[1]).abs() < 1e-6);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn contact_map_is_one_at_contact_and_falls_with_distance() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    // Object: a 10 x 10 grid on z = 0. Hand: one point on the object, one
    // far away.
    let mut object = Vec::new();
    for i in 0..10 {
        for j in 0..10 {
            object.extend([i as f32 * 0.01, j as f32 * 0.01, 0.0]);
        }
    }
    let hand = vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
    let reply = client
        .contact_map(v1::ContactMapRequest {
            hand_points: Some(encode_f32(&[2, 3], &hand)),
            object_points: Some(encode_f32(&[100, 3], &object)),
            parameters: None,
        })
        .await
        .unwrap()
        .into_inner();
    let contact = Tensor::decode("contact", reply.contact.as_ref()).unwrap();
    assert_eq!(contact.shape, [1, 100]);
    assert!(
        (contact.values[0] - 1.0).abs() < 1e-6,
        "{}",
        contact.values[0]
    );
    assert!(contact.values.iter().all(|c| (0.0..=1.0).contains(c)));
    assert!(contact.values[1] > contact.values[5] && contact.values[5] > contact.values[9]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn interaction_cloud_returns_hand_object_and_contact_per_frame() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    client.register_object(cup_model("cup")).await.unwrap();
    let mut joints = joints_all(0.0);
    joints.extend(joints_all(0.2));
    let pose = encode_pose(&Isometry3::translation(0.1, -0.4, 0.3));
    let reply = client
        .interaction_cloud(v1::InteractionCloudRequest {
            joint_positions: Some(encode_f32(&[2, 22], &joints)),
            objects: vec![v1::ObjectTrack {
                object_id: "cup".into(),
                object_in_base: vec![pose, pose],
                num_points: 0,
            }],
            mode: v1::HandSamplingMode::Fixed as i32,
            hand_points: 0,
            with_contact_map: true,
            contact_parameters: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(reply.mode, v1::HandSamplingMode::Fixed as i32);
    let hand = Tensor::decode("hand", reply.hand_points.as_ref()).unwrap();
    let object = Tensor::decode("object", reply.object_points.as_ref()).unwrap();
    let contact = Tensor::decode("contact", reply.contact.as_ref()).unwrap();
    assert_eq!(hand.shape, [2, 1024, 3]);
    assert_eq!(object.shape, [2, 1024, 3]);
    assert_eq!(contact.shape, [2, 1024]);

    // The service's contact map equals the one ContactMap computes from the
    // same two clouds (model normals rotated = normals re-estimated).
    let direct = client
        .contact_map(v1::ContactMapRequest {
            hand_points: reply.hand_points.clone(),
            object_points: reply.object_points.clone(),
            parameters: None,
        })
        .await
        .unwrap()
        .into_inner();
    let direct = Tensor::decode("contact", direct.contact.as_ref()).unwrap();
    let worst = direct
        .values
        .iter()
        .zip(&contact.values)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "contact maps differ by {worst}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn scene_cloud_lifts_depth_into_the_workspace_box() {
    let server = PointCloudServer::start(&[]).await;
    let mut client = PointCloudServiceClient::new(server.channel().await);
    // A camera 0.5 m above a table at z = 0.2, looking straight down.
    let (w, h) = (64u32, 48u32);
    let mut depth = Vec::new();
    for _ in 0..w * h {
        depth.extend_from_slice(&500u16.to_le_bytes());
    }
    let camera_in_base = Isometry3::new(
        Vector3::new(-0.15, -0.55, 0.7),
        Vector3::new(std::f64::consts::PI, 0.0, 0.0),
    );
    let frame = v1::RgbdFrame {
        camera_id: "test".into(),
        capture_time: None,
        intrinsics: Some(v1::CameraIntrinsics {
            width: w,
            height: h,
            fx: 60.0,
            fy: 60.0,
            cx: 32.0,
            cy: 24.0,
        }),
        camera_in_base: Some(encode_pose(&camera_in_base)),
        depth: Some(v1::DepthImage {
            encoding: v1::DepthEncoding::Uint16 as i32,
            width: w,
            height: h,
            data: depth,
            uint16_unit_m: 0.001,
        }),
        color: None,
    };
    let reply = client
        .scene_cloud(v1::SceneCloudRequest {
            frames: vec![frame.clone(), frame],
            crop: None,
            num_points: 128,
        })
        .await
        .unwrap()
        .into_inner();
    let points = Tensor::decode("points", reply.points.as_ref()).unwrap();
    assert_eq!(points.shape, [2, 128, 3]);
    assert_eq!(reply.points_in_box.len(), 2);
    assert!(reply.points_in_box[0] > 128);
    for p in points.values.chunks_exact(3) {
        assert!((p[2] - 0.2).abs() < 1e-4, "point off the table: {p:?}");
        assert!(
            // The crop runs in float32; allow its rounding at the faces.
            (-0.400_001..=0.100_001).contains(&p[0]) && (-0.700_001..=-0.399_999).contains(&p[1]),
            "point outside the box: {p:?}"
        );
    }
}
