//! `cordvip pointcloud <tool>`: the point-cloud service's computations on
//! `.npy` files, so that datasets can be built and numbers checked from a
//! shell. Each output gets a `<out>.json` sidecar saying how it was made.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use cordvip_geometry::Point;
use cordvip_geometry::contact_map::{self, ContactParameters};
use cordvip_geometry::mesh::MeshOrPoints;
use cordvip_geometry::object_cloud::ObjectModel;
use cordvip_geometry::scene_cloud::{CameraDepth, OwnedDepth};
use cordvip_geometry::scene_cloud::{CameraIntrinsics, WorkspaceBox};
use cordvip_pointcloud::RobotArgs;
use cordvip_pointcloud::engine;
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde_json::json;

use crate::npy;

#[derive(Debug, Args)]
pub struct PointcloudArgs {
    #[command(subcommand)]
    pub tool: Tool,
}

#[derive(Debug, Subcommand)]
pub enum Tool {
    /// Hand cloud by forward kinematics from a joint vector (22,) or a
    /// trajectory (T, 22); writes (N, 3) or (T, N, 3).
    Hand(HandArgs),
    /// Object model cloud placed by poses (4, 4) or (T, 4, 4); several
    /// objects by repeating --model/--poses/--points; writes (T, M, 3).
    Object(ObjectArgs),
    /// Object-centric contact map between a hand cloud and an object cloud,
    /// (N, 3)/(M, 3) or (T, N, 3)/(T, M, 3); writes (M,) or (T, M).
    Contact(ContactArgs),
    /// Scene cloud from a depth image (H, W): back-project, move to the base
    /// frame, crop to the workspace box, farthest-point sample.
    Scene(SceneArgs),
}

#[derive(Debug, Args)]
pub struct HandArgs {
    /// Joint positions, radians, joint-vector order: (22,) or (T, 22).
    #[arg(long, value_name = "NPY")]
    pub joints: PathBuf,
    /// Output cloud.
    #[arg(long, value_name = "NPY")]
    pub out: PathBuf,
    #[command(flatten)]
    pub robot: RobotArgs,
}

#[derive(Debug, Args)]
pub struct ObjectArgs {
    /// Object model file: mesh (OBJ, STL, PLY) or PLY point cloud; repeatable.
    #[arg(long = "model", value_name = "FILE", required = true)]
    pub models: Vec<PathBuf>,
    /// Poses of each model, object_in_base, (4, 4) or (T, 4, 4); one per
    /// --model, in the same order.
    #[arg(long = "poses", value_name = "NPY", required = true)]
    pub poses: Vec<PathBuf>,
    /// Points per model, in --model order (default 1024 each; the authors'
    /// two-object tasks use 824 and 200).
    #[arg(long = "points", value_name = "N", value_delimiter = ',')]
    pub points: Vec<usize>,
    /// Multiplies the model's coordinates (e.g. 0.001 for millimetres).
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Seed of the surface sampling.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output cloud.
    #[arg(long, value_name = "NPY")]
    pub out: PathBuf,
    /// Also write the surface normals here.
    #[arg(long, value_name = "NPY")]
    pub normals_out: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ContactArgs {
    /// Hand cloud, (N, 3) or (T, N, 3).
    #[arg(long, value_name = "NPY")]
    pub hand: PathBuf,
    /// Object cloud, (M, 3) or (T, M, 3).
    #[arg(long, value_name = "NPY")]
    pub object: PathBuf,
    /// Alignment exponent scale gamma (the authors use 1).
    #[arg(long, default_value_t = contact_map::AUTHORS_GAMMA)]
    pub gamma: f64,
    /// Sigmoid scale theta (the authors use 10).
    #[arg(long, default_value_t = contact_map::AUTHORS_THETA)]
    pub theta: f64,
    /// Neighbours for the object normals (the authors use 30).
    #[arg(long, default_value_t = contact_map::AUTHORS_NORMAL_NEIGHBORS)]
    pub normal_neighbors: usize,
    /// Output contact map.
    #[arg(long, value_name = "NPY")]
    pub out: PathBuf,
}

#[derive(Debug, Args)]
pub struct SceneArgs {
    /// Depth image (H, W): uint16 (times --depth-unit-m) or float metres.
    #[arg(long, value_name = "NPY")]
    pub depth: PathBuf,
    /// Metres per uint16 depth step (0.001 for millimetres, 0.00025 for an
    /// L515).
    #[arg(long, default_value_t = 0.001)]
    pub depth_unit_m: f64,
    /// Camera matrix K, (3, 3).
    #[arg(long, value_name = "NPY")]
    pub intrinsics: PathBuf,
    /// The camera's pose in the UR5 base frame, (4, 4).
    #[arg(long, value_name = "NPY")]
    pub camera_in_base: PathBuf,
    /// Workspace box minimum x,y,z in metres (default: the paper's box).
    #[arg(long, value_delimiter = ',', num_args = 3, value_name = "X,Y,Z")]
    pub crop_min: Option<Vec<f64>>,
    /// Workspace box maximum x,y,z in metres (default: the paper's box).
    #[arg(long, value_delimiter = ',', num_args = 3, value_name = "X,Y,Z")]
    pub crop_max: Option<Vec<f64>>,
    /// Points in the cloud.
    #[arg(long, default_value_t = 1024)]
    pub points: usize,
    /// Output cloud.
    #[arg(long, value_name = "NPY")]
    pub out: PathBuf,
}

pub fn run(args: PointcloudArgs) -> Result<()> {
    match args.tool {
        Tool::Hand(args) => hand(args),
        Tool::Object(args) => object(args),
        Tool::Contact(args) => contact(args),
        Tool::Scene(args) => scene(args),
    }
}

fn write_sidecar(out: &Path, meta: serde_json::Value) -> Result<()> {
    let mut path = out.as_os_str().to_owned();
    path.push(".json");
    let path = PathBuf::from(path);
    std::fs::write(&path, serde_json::to_string_pretty(&meta)? + "\n")
        .with_context(|| format!("cannot write {}", path.display()))
}

fn flatten(points: &[Point]) -> Vec<f32> {
    points.iter().flatten().copied().collect()
}

fn hand(args: HandArgs) -> Result<()> {
    let joints = npy::read_f64(&args.joints)?;
    let frames = match joints.shape.as_slice() {
        [22] => None,
        [t, 22] => Some(*t),
        other => bail!(
            "--joints {}: expected shape (22,) or (T, 22), got {other:?}",
            args.joints.display()
        ),
    };
    let generator = engine::hand_cloud_generator(&args.robot)?;
    let n = args.robot.hand_points;
    let points = generator
        .cloud_batch(&joints.values, args.robot.mode, n)
        .with_context(|| format!("--joints {}", args.joints.display()))?;
    let shape = match frames {
        None => vec![n, 3],
        Some(t) => vec![t, n, 3],
    };
    npy::write_f32(&args.out, &shape, &flatten(&points))?;
    write_sidecar(
        &args.out,
        json!({
            "tool": "hand",
            "mode": args.robot.mode.name(),
            "seed": args.robot.seed,
            "num_points": n,
            "samples_per_link": args.robot.samples_per_link,
            "hand_root_link": args.robot.hand_root_link,
            "urdf": args.robot.urdf.as_ref().map_or("builtin".into(), |p| p.display().to_string()),
            "frame": "UR5 base",
        }),
    )
}

/// Reads poses (4, 4) or (T, 4, 4) as isometries, refusing matrices that
/// are not rigid transforms.
fn read_poses(path: &Path) -> Result<Vec<Isometry3<f64>>> {
    let array = npy::read_f64(path)?;
    let frames = match array.shape.as_slice() {
        [4, 4] => 1,
        [t, 4, 4] => *t,
        other => bail!(
            "{}: expected shape (4, 4) or (T, 4, 4), got {other:?}",
            path.display()
        ),
    };
    (0..frames)
        .map(|t| {
            let m = Matrix4::from_row_slice(&array.values[t * 16..(t + 1) * 16]);
            isometry_from_matrix(&m).with_context(|| format!("{}: pose {t}", path.display()))
        })
        .collect()
}

fn isometry_from_matrix(m: &Matrix4<f64>) -> Result<Isometry3<f64>> {
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let orthogonality = (r.transpose() * r - Matrix3::identity()).norm();
    if orthogonality > 1e-4 || r.determinant() < 0.0 {
        bail!("is not a rotation (|RᵀR - I| = {orthogonality:.2e})");
    }
    if (m.row(3) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() > 1e-9 {
        bail!("last row must be [0, 0, 0, 1]");
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&r));
    Ok(Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        rotation,
    ))
}

fn object(args: ObjectArgs) -> Result<()> {
    if args.models.len() != args.poses.len() {
        bail!(
            "--poses: {} given for {} --model; give one per model",
            args.poses.len(),
            args.models.len()
        );
    }
    if !args.points.is_empty() && args.points.len() != args.models.len() {
        bail!(
            "--points: {} given for {} --model; give one per model or none",
            args.points.len(),
            args.models.len()
        );
    }
    if !(args.scale.is_finite() && args.scale > 0.0) {
        bail!("--scale must be finite and > 0");
    }
    let scale = Vector3::new(args.scale, args.scale, args.scale);
    let mut clouds = Vec::new();
    let mut poses = Vec::new();
    for (i, (model_path, poses_path)) in args.models.iter().zip(&args.poses).enumerate() {
        let geometry = MeshOrPoints::from_file(model_path, &scale)?;
        let model = match geometry {
            MeshOrPoints::Mesh(mesh) => ObjectModel::from_mesh(mesh),
            MeshOrPoints::Points(points) => ObjectModel::from_points(points.points),
        }
        .with_context(|| format!("--model {}", model_path.display()))?;
        let n = args.points.get(i).copied().unwrap_or(1024);
        clouds.push(
            model
                .sample(n, args.seed)
                .with_context(|| format!("--model {}", model_path.display()))?,
        );
        poses.push(read_poses(poses_path)?);
    }
    let frames = poses[0].len();
    if let Some((i, p)) = poses.iter().enumerate().find(|(_, p)| p.len() != frames) {
        bail!(
            "--poses {}: {} poses, but the first model has {frames}",
            args.poses[i].display(),
            p.len()
        );
    }
    let tracks: Vec<_> = clouds
        .iter()
        .zip(&poses)
        .map(|(cloud, poses)| (cloud, poses.as_slice()))
        .collect();
    let placed = engine::place_objects(frames, &tracks);
    let per_frame: usize = placed.object_points.iter().sum();
    npy::write_f32(&args.out, &[frames, per_frame, 3], &flatten(&placed.points))?;
    if let Some(normals_out) = &args.normals_out {
        npy::write_f32(
            normals_out,
            &[frames, per_frame, 3],
            &flatten(&placed.normals),
        )?;
    }
    write_sidecar(
        &args.out,
        json!({
            "tool": "object",
            "models": args.models.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
            "object_points": placed.object_points,
            "seed": args.seed,
            "scale": args.scale,
            "centre": "area-weighted surface centroid (mesh) / mean (points)",
            "frame": "UR5 base",
        }),
    )
}

/// Reads (N, 3) or (T, N, 3) as points, returning (frames, per frame,
/// points, whether the input had a frame axis).
fn read_cloud(flag: &str, path: &Path) -> Result<(usize, usize, Vec<Point>, bool)> {
    let array = npy::read_f64(path)?;
    let (frames, n, stacked) = match array.shape.as_slice() {
        [n, 3] => (1, *n, false),
        [t, n, 3] => (*t, *n, true),
        other => bail!(
            "{flag} {}: expected shape (N, 3) or (T, N, 3), got {other:?}",
            path.display()
        ),
    };
    if n == 0 || frames == 0 {
        bail!("{flag} {}: the cloud is empty", path.display());
    }
    let points = array
        .values
        .chunks_exact(3)
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect();
    Ok((frames, n, points, stacked))
}

fn contact(args: ContactArgs) -> Result<()> {
    let (hand_frames, hand_n, hand, _) = read_cloud("--hand", &args.hand)?;
    let (object_frames, object_n, object, stacked) = read_cloud("--object", &args.object)?;
    if hand_frames != object_frames {
        bail!("--hand has {hand_frames} frames but --object has {object_frames}");
    }
    let parameters = ContactParameters {
        gamma: args.gamma,
        theta: args.theta,
        normal_neighbors: args.normal_neighbors,
    };
    let contact = engine::contact_maps(&hand, hand_n, &object, object_n, &parameters)?;
    let shape = if stacked {
        vec![object_frames, object_n]
    } else {
        vec![object_n]
    };
    npy::write_f32(&args.out, &shape, &contact)?;
    write_sidecar(
        &args.out,
        json!({
            "tool": "contact",
            "gamma": args.gamma,
            "theta": args.theta,
            "normal_neighbors": args.normal_neighbors,
            "normals": "k-nearest-neighbour PCA of the object cloud, unoriented",
        }),
    )
}

fn scene(args: SceneArgs) -> Result<()> {
    let depth = npy::read_f64(&args.depth)?;
    let (height, width) = match depth.shape.as_slice() {
        [h, w] => (*h, *w),
        other => bail!(
            "--depth {}: expected shape (H, W), got {other:?}",
            args.depth.display()
        ),
    };
    let pixels = if npy::is_uint16(&args.depth)? {
        OwnedDepth::Uint16 {
            data: depth.values.iter().map(|&v| v as u16).collect(),
            unit_m: args.depth_unit_m,
        }
    } else {
        OwnedDepth::Float32M(depth.values.iter().map(|&v| v as f32).collect())
    };
    let k = npy::read_f64(&args.intrinsics)?;
    if k.shape != [3, 3] {
        bail!(
            "--intrinsics {}: expected shape (3, 3), got {:?}",
            args.intrinsics.display(),
            k.shape
        );
    }
    let too_large = || anyhow::anyhow!("--depth {}: image too large", args.depth.display());
    let intrinsics = CameraIntrinsics {
        width: u32::try_from(width).map_err(|_| too_large())?,
        height: u32::try_from(height).map_err(|_| too_large())?,
        fx: k.values[0],
        fy: k.values[4],
        cx: k.values[2],
        cy: k.values[5],
    };
    let camera_in_base = read_poses(&args.camera_in_base)?;
    let [camera_in_base] = camera_in_base.as_slice() else {
        bail!("--camera-in-base: expected one (4, 4) pose");
    };
    let mut crop = WorkspaceBox::default();
    if let Some(min) = &args.crop_min {
        crop.min_m = [min[0], min[1], min[2]];
    }
    if let Some(max) = &args.crop_max {
        crop.max_m = [max[0], max[1], max[2]];
    }
    let frame = CameraDepth {
        intrinsics,
        camera_in_base: *camera_in_base,
        depth: pixels,
    };
    let cloud = engine::scene_clouds(std::slice::from_ref(&frame), &crop, args.points)?;
    npy::write_f32(&args.out, &[args.points, 3], &flatten(&cloud.points))?;
    write_sidecar(
        &args.out,
        json!({
            "tool": "scene",
            "num_points": args.points,
            "points_in_box": cloud.points_in_box[0],
            "crop_min_m": crop.min_m,
            "crop_max_m": crop.max_m,
            "sampling": "farthest point, start index 0",
            "frame": "UR5 base",
        }),
    )
}
