//! The point-cloud operations on decoded values. The RPC layer decodes and
//! validates wire messages into these inputs; the CLI's dataset tools can
//! call the same functions.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError, RwLock};

use cordvip_geometry::Point;
use cordvip_geometry::contact_map::{ContactParameters, contact_map};
use cordvip_geometry::hand_cloud::{HandCloudConfig, HandCloudGenerator, SamplingMode};
use cordvip_geometry::mesh::MeshOrPoints;
use cordvip_geometry::normals::estimate_normals;
use cordvip_geometry::object_cloud::{ModelCloud, ObjectModel};
use cordvip_geometry::robot_description::{GeometrySource, LoadOptions, RobotModel};
use cordvip_geometry::scene_cloud::{self, CameraDepth, WorkspaceBox};
use cordvip_telemetry::{Metrics, StageTimer};
use nalgebra::{Isometry3, Vector3};

use crate::config::{PointCloudConfig, RobotArgs};
use crate::error::EngineError;

/// Length of the joint vector.
const JOINTS: usize = cordvip_proto::JOINT_COUNT;

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> EngineError {
    EngineError::Field(cordvip_proto::convert::FieldError::new(field, reason))
}

/// Loads the robot the flags describe and builds its hand-cloud generator.
pub fn hand_cloud_generator(robot: &RobotArgs) -> Result<HandCloudGenerator, EngineError> {
    let options = LoadOptions {
        package_roots: robot.package_dirs.clone(),
        geometry: if robot.collision_geometry {
            GeometrySource::Collision
        } else {
            GeometrySource::Visual
        },
    };
    let model = RobotModel::from_urdf_file_or_builtin(robot.urdf.as_deref(), &options)
        .map_err(|e| EngineError::Setup(format!("robot description: {e}")))?;
    let config = HandCloudConfig {
        hand_root_link: robot.hand_root_link.clone(),
        samples_per_link: robot.samples_per_link,
        num_points: robot.hand_points,
        seed: robot.seed,
        ..HandCloudConfig::default()
    }
    .with_joint_names(&robot.joint_names)
    .map_err(|e| EngineError::Setup(format!("--joint-names: {e}")))?;
    HandCloudGenerator::new(model, config)
        .map_err(|e| EngineError::Setup(format!("hand cloud: {e}")))
}

/// One object's poses over the frames of a request.
#[derive(Debug, Clone)]
pub struct ObjectTrack {
    pub object_id: String,
    pub object_in_base: Vec<Isometry3<f64>>,
    /// 0 = the service default.
    pub num_points: usize,
}

/// Object clouds of T frames, objects concatenated in request order.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectClouds {
    pub frames: usize,
    /// T x M points.
    pub points: Vec<Point>,
    /// T x M surface normals (the model's own).
    pub normals: Vec<Point>,
    pub object_points: Vec<usize>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SceneClouds {
    pub points: Vec<Point>,
    pub points_in_box: Vec<usize>,
    pub num_points: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RegisteredObjectInfo {
    pub source_from_centre_m: Vector3<f64>,
    pub source_vertices: usize,
}

/// Hand, object and (optionally) contact clouds of T frames.
#[derive(Debug, Clone, PartialEq)]
pub struct InteractionClouds {
    pub hand_points: Vec<Point>,
    pub hand_points_per_frame: usize,
    pub objects: ObjectClouds,
    /// T x M when asked for.
    pub contact: Option<Vec<f32>>,
    pub mode: SamplingMode,
}

/// What `Describe` reports.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    pub joint_names: Vec<String>,
    pub hand_links: Vec<String>,
    pub base_link: String,
    pub samples_per_link: usize,
    pub hand_points: usize,
    pub default_mode: SamplingMode,
    pub seed: u64,
    pub registered_objects: Vec<String>,
    pub lower_limit_rad: Vec<f64>,
    pub upper_limit_rad: Vec<f64>,
}

/// A registered model and the clouds sampled from it so far, by point count.
struct RegisteredObject {
    model: ObjectModel,
    samples: Mutex<HashMap<usize, Arc<SampledObject>>>,
}

/// One sampled model cloud plus its PCA normals by neighbour count: PCA
/// normals are invariant under rigid motion, so they are estimated once on
/// the model and rotated per frame rather than re-estimated.
struct SampledObject {
    cloud: ModelCloud,
    pca_normals: Mutex<HashMap<usize, Arc<Vec<Point>>>>,
}

impl SampledObject {
    fn pca_normals(&self, neighbours: usize) -> Arc<Vec<Point>> {
        let mut cache = self
            .pca_normals
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        cache
            .entry(neighbours)
            .or_insert_with(|| Arc::new(estimate_normals(&self.cloud.points, neighbours)))
            .clone()
    }
}

pub struct PointCloudEngine {
    hand: HandCloudGenerator,
    default_mode: SamplingMode,
    object_points: usize,
    scene_points: usize,
    max_frames: usize,
    seed: u64,
    objects: RwLock<HashMap<String, Arc<RegisteredObject>>>,
    metrics: Option<Metrics>,
}

impl PointCloudEngine {
    /// Loads the robot, samples its links and warms the default fixed
    /// subset, and registers the configured objects.
    pub fn new(config: &PointCloudConfig) -> Result<Self, EngineError> {
        for (name, value) in [
            ("--hand-points", config.robot.hand_points),
            ("--samples-per-link", config.robot.samples_per_link),
            ("--object-points", config.object_points),
            ("--scene-points", config.scene_points),
            ("--max-frames", config.max_frames),
        ] {
            if value == 0 {
                return Err(EngineError::Setup(format!("{name} must be at least 1")));
            }
        }
        let hand = hand_cloud_generator(&config.robot)?;
        // Choosing the fixed subset is the one slow start-up step; doing it
        // now keeps it off the first request.
        hand.cloud(
            &[0.0; JOINTS],
            SamplingMode::Fixed,
            config.robot.hand_points,
        )
        .map_err(|e| EngineError::Setup(format!("hand cloud warm-up: {e}")))?;
        let engine = Self {
            hand,
            default_mode: config.robot.mode,
            object_points: config.object_points,
            scene_points: config.scene_points,
            max_frames: config.max_frames,
            seed: config.robot.seed,
            objects: RwLock::new(HashMap::new()),
            metrics: None,
        };
        for (object_id, path) in &config.objects {
            let geometry = MeshOrPoints::from_file(path, &Vector3::new(1.0, 1.0, 1.0))
                .map_err(|e| EngineError::Setup(format!("--object {object_id}: {e}")))?;
            engine.register_object(object_id, geometry, "--object")?;
        }
        Ok(engine)
    }

    /// Times each stage (hand_cloud, object_cloud, contact_map,
    /// scene_cloud, register_object) in `metrics` from now on.
    pub fn with_metrics(mut self, metrics: Metrics) -> Self {
        self.metrics = Some(metrics);
        self
    }

    fn time(&self, stage: &str) -> Option<StageTimer> {
        self.metrics.as_ref().map(|m| m.stage(stage))
    }

    pub fn describe(&self) -> Description {
        let joint_names = self.hand.joint_layout().to_vec();
        let robot = self.hand.model();
        // Every layout name was checked against the model when the generator
        // was built, so a missing joint cannot happen; report it as unlimited
        // rather than fail a read-only call.
        let (lower_limit_rad, upper_limit_rad) = joint_names
            .iter()
            .map(|name| {
                robot
                    .joint_limits(name)
                    .map_or((f64::NEG_INFINITY, f64::INFINITY), |l| (l.lower, l.upper))
            })
            .unzip();
        let mut registered_objects: Vec<String> = self
            .objects
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .keys()
            .cloned()
            .collect();
        registered_objects.sort();
        Description {
            joint_names,
            hand_links: self
                .hand
                .hand_link_names()
                .into_iter()
                .map(str::to_owned)
                .collect(),
            base_link: robot.root_link_name().to_owned(),
            samples_per_link: self.hand.samples_per_link(),
            hand_points: self.hand.config().num_points,
            default_mode: self.default_mode,
            seed: self.seed,
            registered_objects,
            lower_limit_rad,
            upper_limit_rad,
        }
    }

    fn check_frames(&self, field: &str, frames: usize) -> Result<(), EngineError> {
        if frames > self.max_frames {
            return Err(invalid(
                field,
                format!(
                    "{frames} frames is more than this service takes per request ({})",
                    self.max_frames
                ),
            ));
        }
        Ok(())
    }

    /// Hand clouds of T frames: `joints` is T x 22, the result T x N.
    pub fn hand_clouds(
        &self,
        field: &str,
        joints: &[f64],
        mode: Option<SamplingMode>,
        num_points: usize,
    ) -> Result<(Vec<Point>, usize, SamplingMode), EngineError> {
        let mode = mode.unwrap_or(self.default_mode);
        let n = if num_points == 0 {
            self.hand.config().num_points
        } else {
            num_points
        };
        self.check_frames(field, joints.len() / JOINTS)?;
        let _span = tracing::info_span!("hand_cloud", frames = joints.len() / JOINTS, points = n, mode = ?mode)
            .entered();
        let _timer = self.time("hand_cloud");
        let points = self
            .hand
            .cloud_batch(joints, mode, n)
            .map_err(|e| EngineError::geometry(field, e))?;
        Ok((points, n, mode))
    }

    /// Registers (or replaces) an object model.
    pub fn register_object(
        &self,
        object_id: &str,
        geometry: MeshOrPoints,
        field: &str,
    ) -> Result<RegisteredObjectInfo, EngineError> {
        if object_id.is_empty() {
            return Err(invalid(format!("{field}.object_id"), "is empty"));
        }
        let _span = tracing::info_span!("register_object", object_id).entered();
        let _timer = self.time("register_object");
        let source_vertices = geometry.num_points();
        let model = match geometry {
            MeshOrPoints::Mesh(mesh) => ObjectModel::from_mesh(mesh),
            MeshOrPoints::Points(points) => ObjectModel::from_points(points.points),
        }
        .map_err(|e| EngineError::geometry(field, e))?;
        let info = RegisteredObjectInfo {
            source_from_centre_m: model.source_from_centre().translation.vector,
            source_vertices,
        };
        let entry = Arc::new(RegisteredObject {
            model,
            samples: Mutex::new(HashMap::new()),
        });
        self.objects
            .write()
            .unwrap_or_else(PoisonError::into_inner)
            .insert(object_id.to_owned(), entry);
        Ok(info)
    }

    fn sampled(
        &self,
        object_id: &str,
        num_points: usize,
    ) -> Result<Arc<SampledObject>, EngineError> {
        let object = self
            .objects
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .get(object_id)
            .cloned()
            .ok_or_else(|| EngineError::UnknownObject(object_id.to_owned()))?;
        let mut samples = object
            .samples
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        if let Some(sampled) = samples.get(&num_points) {
            return Ok(sampled.clone());
        }
        let cloud = object
            .model
            .sample(num_points, self.seed)
            .map_err(|e| EngineError::geometry(object_id, e))?;
        let sampled = Arc::new(SampledObject {
            cloud,
            pca_normals: Mutex::new(HashMap::new()),
        });
        samples.insert(num_points, sampled.clone());
        Ok(sampled)
    }

    fn resolve_tracks(
        &self,
        field: &str,
        tracks: &[ObjectTrack],
    ) -> Result<(usize, Vec<Arc<SampledObject>>), EngineError> {
        let first = tracks
            .first()
            .ok_or_else(|| invalid(field, "holds no objects"))?;
        let frames = first.object_in_base.len();
        if frames == 0 {
            return Err(invalid(
                format!("{field}[0].object_in_base"),
                "holds no poses",
            ));
        }
        self.check_frames(field, frames)?;
        let mut sampled = Vec::with_capacity(tracks.len());
        for (i, track) in tracks.iter().enumerate() {
            if track.object_in_base.len() != frames {
                return Err(invalid(
                    format!("{field}[{i}].object_in_base"),
                    format!(
                        "has {} poses but object 0 has {frames}; every object needs one per frame",
                        track.object_in_base.len()
                    ),
                ));
            }
            let n = if track.num_points == 0 {
                self.object_points
            } else {
                track.num_points
            };
            sampled.push(self.sampled(&track.object_id, n)?);
        }
        Ok((frames, sampled))
    }

    /// Object model clouds placed by per-frame poses.
    pub fn object_clouds(
        &self,
        field: &str,
        tracks: &[ObjectTrack],
    ) -> Result<ObjectClouds, EngineError> {
        Ok(self.place_tracks(field, tracks)?.0)
    }

    /// The placed clouds and the sampled models they came from.
    fn place_tracks(
        &self,
        field: &str,
        tracks: &[ObjectTrack],
    ) -> Result<(ObjectClouds, Vec<Arc<SampledObject>>), EngineError> {
        let _span = tracing::info_span!("object_cloud", objects = tracks.len()).entered();
        let _timer = self.time("object_cloud");
        let (frames, sampled) = self.resolve_tracks(field, tracks)?;
        let placed: Vec<(&ModelCloud, &[Isometry3<f64>])> = sampled
            .iter()
            .zip(tracks)
            .map(|(object, track)| (&object.cloud, track.object_in_base.as_slice()))
            .collect();
        let clouds = place_objects(frames, &placed);
        Ok((clouds, sampled))
    }

    /// Contact maps of T frames between given clouds (see [`contact_maps`]).
    pub fn contact_maps(
        &self,
        hand: &[Point],
        hand_per_frame: usize,
        object: &[Point],
        object_per_frame: usize,
        parameters: &ContactParameters,
    ) -> Result<Vec<f32>, EngineError> {
        self.check_frames(
            "ContactMapRequest.object_points",
            object.len() / object_per_frame.max(1),
        )?;
        let _span = tracing::info_span!(
            "contact_map",
            frames = object.len() / object_per_frame.max(1)
        )
        .entered();
        let _timer = self.time("contact_map");
        contact_maps(hand, hand_per_frame, object, object_per_frame, parameters)
    }

    /// Scene clouds of T depth frames (see [`scene_clouds`]); 0 points means
    /// the service default.
    pub fn scene_clouds(
        &self,
        frames: &[CameraDepth],
        crop: &WorkspaceBox,
        num_points: usize,
    ) -> Result<SceneClouds, EngineError> {
        self.check_frames("SceneCloudRequest.frames", frames.len())?;
        let n = if num_points == 0 {
            self.scene_points
        } else {
            num_points
        };
        let _span = tracing::info_span!("scene_cloud", frames = frames.len(), points = n).entered();
        let _timer = self.time("scene_cloud");
        scene_clouds(frames, crop, n)
    }

    /// Hand and object clouds of T frames, and contact maps when asked for.
    /// A single object's contact normals come from its model (rotated);
    /// with several objects they are estimated on each frame's combined
    /// cloud, as the authors do.
    pub fn interaction_clouds(
        &self,
        joints: &[f64],
        tracks: &[ObjectTrack],
        mode: Option<SamplingMode>,
        hand_points: usize,
        contact: Option<&ContactParameters>,
    ) -> Result<InteractionClouds, EngineError> {
        let field = "InteractionCloudRequest";
        let (hand, n, mode) = self.hand_clouds(
            "InteractionCloudRequest.joint_positions",
            joints,
            mode,
            hand_points,
        )?;
        let (objects, sampled) = self.place_tracks("InteractionCloudRequest.objects", tracks)?;
        let frames = joints.len() / JOINTS;
        if objects.frames != frames {
            return Err(invalid(
                "InteractionCloudRequest.objects",
                format!(
                    "have {} poses per object but joint_positions has {frames} frames",
                    objects.frames
                ),
            ));
        }
        let contact = match contact {
            None => None,
            Some(parameters) => {
                let _span = tracing::info_span!("contact_map", frames).entered();
                let _timer = self.time("contact_map");
                let per_frame: usize = objects.object_points.iter().sum();
                let model_normals = match sampled.as_slice() {
                    [single] => Some(single.pca_normals(parameters.normal_neighbors)),
                    _ => None,
                };
                let mut values = Vec::with_capacity(frames * per_frame);
                for t in 0..frames {
                    let object_frame = &objects.points[t * per_frame..(t + 1) * per_frame];
                    let hand_frame = &hand[t * n..(t + 1) * n];
                    let normals = match (&model_normals, tracks) {
                        (Some(model), [single]) => rotate_all(model, &single.object_in_base[t]),
                        _ => estimate_normals(object_frame, parameters.normal_neighbors),
                    };
                    values.extend(
                        contact_map(object_frame, &normals, hand_frame, parameters)
                            .map_err(|e| EngineError::geometry(field, e))?,
                    );
                }
                Some(values)
            }
        };
        Ok(InteractionClouds {
            hand_points: hand,
            hand_points_per_frame: n,
            objects,
            contact,
            mode,
        })
    }
}

fn rotate_all(normals: &[Point], pose: &Isometry3<f64>) -> Vec<Point> {
    let rotation = pose
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .cast::<f32>();
    normals
        .iter()
        .map(|n| {
            let r = rotation * nalgebra::Vector3::new(n[0], n[1], n[2]);
            [r.x, r.y, r.z]
        })
        .collect()
}

/// Places model clouds by their per-frame poses: T frames, each the objects'
/// points concatenated in order. Every track must hold `frames` poses.
pub fn place_objects(frames: usize, tracks: &[(&ModelCloud, &[Isometry3<f64>])]) -> ObjectClouds {
    let object_points: Vec<usize> = tracks.iter().map(|(cloud, _)| cloud.points.len()).collect();
    let per_frame: usize = object_points.iter().sum();
    let mut points = Vec::with_capacity(frames * per_frame);
    let mut normals = Vec::with_capacity(frames * per_frame);
    for t in 0..frames {
        for (cloud, poses) in tracks {
            let placed = cloud.placed(&poses[t]);
            points.extend_from_slice(&placed.points);
            normals.extend_from_slice(&placed.normals);
        }
    }
    ObjectClouds {
        frames,
        points,
        normals,
        object_points,
    }
}

/// Contact maps of T frames: `hand` is T x `hand_per_frame` points, `object`
/// T x `object_per_frame`; object normals are estimated from each object
/// frame (k nearest neighbours, PCA), as the authors do.
pub fn contact_maps(
    hand: &[Point],
    hand_per_frame: usize,
    object: &[Point],
    object_per_frame: usize,
    parameters: &ContactParameters,
) -> Result<Vec<f32>, EngineError> {
    if hand_per_frame == 0 || object_per_frame == 0 {
        return Err(invalid(
            "contact map",
            "clouds must hold at least one point",
        ));
    }
    let mut contact = Vec::with_capacity(object.len());
    for (t, (hand_frame, object_frame)) in hand
        .chunks_exact(hand_per_frame)
        .zip(object.chunks_exact(object_per_frame))
        .enumerate()
    {
        let normals = estimate_normals(object_frame, parameters.normal_neighbors);
        contact.extend(
            contact_map(object_frame, &normals, hand_frame, parameters)
                .map_err(|e| EngineError::geometry(format!("frame {t}"), e))?,
        );
    }
    Ok(contact)
}

/// Scene clouds of T depth frames, `num_points` each.
pub fn scene_clouds(
    frames: &[CameraDepth],
    crop: &WorkspaceBox,
    num_points: usize,
) -> Result<SceneClouds, EngineError> {
    let mut points = Vec::with_capacity(frames.len() * num_points);
    let mut points_in_box = Vec::with_capacity(frames.len());
    for (i, frame) in frames.iter().enumerate() {
        let cloud = scene_cloud::scene_cloud(
            frame.depth.pixels(),
            &frame.intrinsics,
            &frame.camera_in_base,
            crop,
            num_points,
        )
        .map_err(|e| EngineError::geometry(format!("frames[{i}]"), e))?;
        points.extend_from_slice(&cloud.points);
        points_in_box.push(cloud.points_in_box);
    }
    Ok(SceneClouds {
        points,
        points_in_box,
        num_points,
    })
}
