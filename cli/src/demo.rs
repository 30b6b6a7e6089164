//! The demonstration client of `cordvip up`: exercises every point-cloud
//! call over gRPC the way the gateway and the dataset builder will, and
//! prints what came back and how long each call took.

use std::f64::consts::FRAC_PI_2;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use cordvip_proto::convert::{Tensor, encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use tonic::transport::Channel;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// The demo object, compiled in so the main job needs no files.
const CUP_OBJ: &[u8] = include_bytes!("../../assets/objects/cup.obj");
/// How long the demo waits for the service to report SERVING.
const READY_TIMEOUT: Duration = Duration::from_secs(120);
/// Frames in the demonstration trajectory.
const FRAMES: usize = 10;
/// The authors' UR5 home configuration (shoulder_pan .. wrist_3).
const UR5_HOME_RAD: [f64; 6] = [
    -FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, 0.0,
];

/// Waits until `endpoint` reports SERVING for the point-cloud service.
pub async fn wait_until_serving(endpoint: &str) -> Result<Channel> {
    let started = Instant::now();
    loop {
        if let Ok(channel) = Channel::from_shared(endpoint.to_owned())?.connect().await {
            let mut health = HealthClient::new(channel.clone());
            let status = health
                .check(v1_health_request())
                .await
                .map(|r| r.into_inner().status);
            if matches!(status, Ok(s) if s == ServingStatus::Serving as i32) {
                return Ok(channel);
            }
        }
        if started.elapsed() > READY_TIMEOUT {
            bail!("{endpoint} did not report SERVING within {READY_TIMEOUT:?}");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn v1_health_request() -> tonic_health::pb::HealthCheckRequest {
    tonic_health::pb::HealthCheckRequest {
        service: cordvip_pointcloud::SERVICE_NAME.to_owned(),
    }
}

/// A reach-and-close trajectory: the arm leaves home and the fingers curl.
fn trajectory() -> Vec<f32> {
    let mut joints = Vec::with_capacity(FRAMES * 22);
    for t in 0..FRAMES {
        let s = t as f64 / (FRAMES - 1) as f64;
        for motor in 0..16 {
            let curl = match motor % 4 {
                0 if motor < 12 => 0.0,
                _ => 0.9 * s,
            };
            joints.push(curl as f32);
        }
        for (i, home) in UR5_HOME_RAD.iter().enumerate() {
            let reach = [0.3, 0.25, -0.2, 0.1, 0.0, 0.4][i] * s;
            joints.push((home + reach) as f32);
        }
    }
    joints
}

fn centroid(points: &[f32]) -> Vector3<f64> {
    let n = (points.len() / 3).max(1) as f64;
    let mut sum = Vector3::zeros();
    for p in points.chunks_exact(3) {
        sum += Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    }
    sum / n
}

/// A synthetic depth frame: a camera 0.6 m above the paper's workspace box
/// looking straight down at a table plane and a box-shaped block.
fn synthetic_depth_frame() -> v1::RgbdFrame {
    let (width, height) = (640u32, 480u32);
    let (fx, fy, cx, cy) = (600.5, 601.0, 328.8, 245.8);
    let camera_height_m: f64 = 0.6;
    let table_z_m: f64 = 0.12;
    let mut data = Vec::with_capacity((width * height * 2) as usize);
    for v in 0..height {
        for u in 0..width {
            let (x, y) = ((f64::from(u) - cx) / fx, (f64::from(v) - cy) / fy);
            let mut depth_m = camera_height_m + 0.3 - table_z_m;
            if x.abs() < 0.08 && y.abs() < 0.05 {
                depth_m -= 0.06;
            }
            let depth_mm = (depth_m * 1000.0).round() as u16;
            data.extend_from_slice(&depth_mm.to_le_bytes());
        }
    }
    // Looking down: camera z along base -z, camera x along base x.
    let camera_in_base = Isometry3::from_parts(
        Translation3::new(-0.15, -0.55, camera_height_m + 0.3),
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
    );
    v1::RgbdFrame {
        camera_id: "demo".into(),
        capture_time: None,
        intrinsics: Some(v1::CameraIntrinsics {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        }),
        camera_in_base: Some(encode_pose(&camera_in_base)),
        depth: Some(v1::DepthImage {
            encoding: v1::DepthEncoding::Uint16 as i32,
            width,
            height,
            data,
            uint16_unit_m: 0.001,
        }),
        color: None,
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Runs the demonstration against a point-cloud service at `endpoint`.
pub async fn run(endpoint: &str) -> Result<()> {
    let channel = wait_until_serving(endpoint).await?;
    let mut client = PointCloudServiceClient::new(channel);
    println!("CordViP point-cloud service at {endpoint}");

    let description = client
        .describe(v1::DescribeRequest {})
        .await
        .context("Describe")?
        .into_inner();
    println!(
        "  robot: base link {:?}, {} hand links, {} samples per link, seed {}",
        description.base_link,
        description.hand_links.len(),
        description.samples_per_link,
        description.seed
    );

    let joints = trajectory();
    println!("\n  call                                   frames   points   latency");
    let mut hand = None;
    for mode in [v1::HandSamplingMode::Fps, v1::HandSamplingMode::Fixed] {
        let started = Instant::now();
        let reply = client
            .hand_cloud(v1::HandCloudRequest {
                joint_positions: Some(encode_f32(&[FRAMES, 22], &joints)),
                mode: mode as i32,
                num_points: 0,
            })
            .await
            .context("HandCloud")?
            .into_inner();
        let cloud = Tensor::decode("HandCloudReply.points", reply.points.as_ref())?;
        println!(
            "  HandCloud ({:>5})                     {:>6}   {:>6}   {:>7.2} ms",
            mode.as_str_name()
                .trim_start_matches("HAND_SAMPLING_MODE_")
                .to_lowercase(),
            cloud.shape[0],
            cloud.shape[1],
            ms(started.elapsed())
        );
        hand = Some(cloud);
    }
    let Some(hand) = hand else {
        bail!("no hand cloud came back");
    };

    let started = Instant::now();
    client
        .register_object(v1::RegisterObjectRequest {
            model: Some(v1::ObjectModel {
                object_id: "cup".into(),
                geometry: Some(v1::object_model::Geometry::Mesh(v1::MeshData {
                    format: v1::MeshFormat::Obj as i32,
                    data: CUP_OBJ.to_vec(),
                    scale: 1.0,
                })),
            }),
        })
        .await
        .context("RegisterObject")?;
    println!(
        "  RegisterObject (cup.obj)                    -        -   {:>7.2} ms",
        ms(started.elapsed())
    );

    // Put the cup beside the closing hand: place it 4 cm below the hand
    // cloud's centre at every frame.
    let per_frame = hand.shape[1] * 3;
    let poses: Vec<v1::Pose> = hand
        .values
        .chunks_exact(per_frame)
        .map(|frame| {
            let centre = centroid(frame) + Vector3::new(0.0, 0.0, -0.04);
            encode_pose(&Isometry3::translation(centre.x, centre.y, centre.z))
        })
        .collect();
    let started = Instant::now();
    let interaction = client
        .interaction_cloud(v1::InteractionCloudRequest {
            joint_positions: Some(encode_f32(&[FRAMES, 22], &joints)),
            objects: vec![v1::ObjectTrack {
                object_id: "cup".into(),
                object_in_base: poses,
                num_points: 0,
            }],
            mode: v1::HandSamplingMode::Unspecified as i32,
            hand_points: 0,
            with_contact_map: true,
            contact_parameters: None,
        })
        .await
        .context("InteractionCloud")?
        .into_inner();
    let contact = Tensor::decode(
        "InteractionCloudReply.contact",
        interaction.contact.as_ref(),
    )?;
    println!(
        "  InteractionCloud (hand + cup + contact) {:>6}   {:>6}   {:>7.2} ms",
        contact.shape[0],
        contact.shape[1],
        ms(started.elapsed())
    );
    let last = &contact.values[(FRAMES - 1) * contact.shape[1]..];
    let in_contact = last.iter().filter(|&&c| c > 0.9).count();
    let peak = last.iter().copied().fold(0.0f32, f32::max);

    let started = Instant::now();
    let scene = client
        .scene_cloud(v1::SceneCloudRequest {
            frames: vec![synthetic_depth_frame()],
            crop: None,
            num_points: 0,
        })
        .await
        .context("SceneCloud")?
        .into_inner();
    let scene_points = Tensor::decode("SceneCloudReply.points", scene.points.as_ref())?;
    println!(
        "  SceneCloud (640x480 depth)                  1   {:>6}   {:>7.2} ms",
        scene_points.shape[1],
        ms(started.elapsed())
    );
    println!(
        "\n  last frame: contact peak {peak:.3}, {in_contact} cup points with contact > 0.9; \
         scene: {} depth points inside the workspace box",
        scene.points_in_box.first().copied().unwrap_or(0)
    );
    Ok(())
}
