//! The tonic implementation: decode and validate each request into engine
//! inputs, run the engine on the blocking pool (the geometry is CPU-bound),
//! encode the reply. Errors become statuses only here.

use std::sync::Arc;

use cordvip_geometry::Point;
use cordvip_geometry::contact_map::ContactParameters;
use cordvip_geometry::hand_cloud::SamplingMode;
use cordvip_geometry::scene_cloud::WorkspaceBox;
use cordvip_proto::JOINT_COUNT;
use cordvip_proto::convert::{
    FieldError, Tensor, decode_pose, decode_vec3, encode_f32, encode_vec3,
};
use cordvip_proto::geometry::{camera_depth, object_geometry};
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_server::PointCloudService;
use tonic::{Request, Response, Status};

use crate::engine::{ObjectTrack, PointCloudEngine};
use crate::error::EngineError;

pub struct PointCloudRpc {
    engine: Arc<PointCloudEngine>,
}

impl PointCloudRpc {
    pub fn new(engine: Arc<PointCloudEngine>) -> Self {
        Self { engine }
    }

    /// Runs CPU-bound engine work off the async workers, inside the
    /// call's span so its stage spans are the call's children.
    async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce(&PointCloudEngine) -> Result<T, EngineError> + Send + 'static,
    ) -> Result<T, Status> {
        let engine = self.engine.clone();
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || span.in_scope(|| work(&engine)))
            .await
            .map_err(|e| Status::internal(format!("point-cloud worker failed: {e}")))?
            .map_err(Status::from)
    }
}

fn mode_from_wire(field: &str, mode: i32) -> Result<Option<SamplingMode>, FieldError> {
    match v1::HandSamplingMode::try_from(mode) {
        Ok(v1::HandSamplingMode::Unspecified) => Ok(None),
        Ok(v1::HandSamplingMode::Fps) => Ok(Some(SamplingMode::Fps)),
        Ok(v1::HandSamplingMode::Fixed) => Ok(Some(SamplingMode::Fixed)),
        Err(_) => Err(FieldError::new(
            field,
            format!("unknown sampling mode {mode}"),
        )),
    }
}

fn mode_to_wire(mode: SamplingMode) -> i32 {
    match mode {
        SamplingMode::Fps => v1::HandSamplingMode::Fps as i32,
        SamplingMode::Fixed => v1::HandSamplingMode::Fixed as i32,
    }
}

fn joint_rows(field: &str, array: Option<&v1::FloatArray>) -> Result<Vec<f64>, FieldError> {
    let tensor = Tensor::decode_rows(field, array, JOINT_COUNT)?;
    Ok(tensor.values.iter().map(|&v| f64::from(v)).collect())
}

fn clouds(
    field: &str,
    array: Option<&v1::FloatArray>,
) -> Result<(Vec<Point>, usize, usize), FieldError> {
    let tensor = Tensor::decode_clouds(field, array)?;
    let (frames, per_frame) = (tensor.shape[0], tensor.shape[1]);
    let points = tensor
        .values
        .chunks_exact(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect();
    Ok((points, frames, per_frame))
}

fn flatten(points: &[Point]) -> Vec<f32> {
    points.iter().flatten().copied().collect()
}

fn object_tracks(field: &str, tracks: &[v1::ObjectTrack]) -> Result<Vec<ObjectTrack>, FieldError> {
    tracks
        .iter()
        .enumerate()
        .map(|(i, track)| {
            let poses = track
                .object_in_base
                .iter()
                .enumerate()
                .map(|(t, pose)| {
                    decode_pose(&format!("{field}[{i}].object_in_base[{t}]"), Some(pose))
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(ObjectTrack {
                object_id: track.object_id.clone(),
                object_in_base: poses,
                num_points: track.num_points as usize,
            })
        })
        .collect()
}

fn contact_parameters(
    field: &str,
    wire: Option<&v1::ContactParameters>,
) -> Result<ContactParameters, FieldError> {
    let mut parameters = ContactParameters::default();
    if let Some(wire) = wire {
        if wire.gamma != 0.0 {
            parameters.gamma = wire.gamma;
        }
        if wire.theta != 0.0 {
            parameters.theta = wire.theta;
        }
        if wire.normal_neighbors != 0 {
            parameters.normal_neighbors = wire.normal_neighbors as usize;
        }
    }
    if !(parameters.gamma.is_finite() && parameters.gamma >= 0.0) {
        return Err(FieldError::new(
            format!("{field}.gamma"),
            "must be finite and >= 0",
        ));
    }
    if !(parameters.theta.is_finite() && parameters.theta > 0.0) {
        return Err(FieldError::new(
            format!("{field}.theta"),
            "must be finite and > 0",
        ));
    }
    Ok(parameters)
}

#[tonic::async_trait]
impl PointCloudService for PointCloudRpc {
    async fn describe(
        &self,
        _: Request<v1::DescribeRequest>,
    ) -> Result<Response<v1::RobotDescription>, Status> {
        let d = self.engine.describe();
        Ok(Response::new(v1::RobotDescription {
            joint_names: d.joint_names,
            hand_links: d.hand_links,
            base_link: d.base_link,
            samples_per_link: d.samples_per_link as u32,
            hand_points: d.hand_points as u32,
            default_mode: mode_to_wire(d.default_mode),
            seed: d.seed,
            registered_objects: d.registered_objects,
            lower_limit_rad: d.lower_limit_rad,
            upper_limit_rad: d.upper_limit_rad,
        }))
    }

    async fn hand_cloud(
        &self,
        request: Request<v1::HandCloudRequest>,
    ) -> Result<Response<v1::HandCloudReply>, Status> {
        let request = request.into_inner();
        let joints = joint_rows(
            "HandCloudRequest.joint_positions",
            request.joint_positions.as_ref(),
        )?;
        let mode = mode_from_wire("HandCloudRequest.mode", request.mode)?;
        let num_points = request.num_points as usize;
        let (points, n, mode) = self
            .run(move |engine| {
                engine.hand_clouds(
                    "HandCloudRequest.joint_positions",
                    &joints,
                    mode,
                    num_points,
                )
            })
            .await?;
        let frames = points.len() / n;
        Ok(Response::new(v1::HandCloudReply {
            points: Some(encode_f32(&[frames, n, 3], &flatten(&points))),
            mode: mode_to_wire(mode),
        }))
    }

    async fn register_object(
        &self,
        request: Request<v1::RegisterObjectRequest>,
    ) -> Result<Response<v1::RegisterObjectReply>, Status> {
        let request = request.into_inner();
        let model = request
            .model
            .ok_or_else(|| FieldError::new("RegisterObjectRequest.model", "is required"))?;
        let object_id = model.object_id.clone();
        let info = self
            .run(move |engine| {
                let geometry = object_geometry("RegisterObjectRequest.model", &model)?;
                engine.register_object(&model.object_id, geometry, "RegisterObjectRequest.model")
            })
            .await?;
        Ok(Response::new(v1::RegisterObjectReply {
            object_id,
            source_from_centre_m: Some(encode_vec3(&info.source_from_centre_m)),
            source_vertices: info.source_vertices as u32,
        }))
    }

    async fn object_cloud(
        &self,
        request: Request<v1::ObjectCloudRequest>,
    ) -> Result<Response<v1::ObjectCloudReply>, Status> {
        let tracks = object_tracks("ObjectCloudRequest.objects", &request.into_inner().objects)?;
        let clouds = self
            .run(move |engine| engine.object_clouds("ObjectCloudRequest.objects", &tracks))
            .await?;
        let per_frame: usize = clouds.object_points.iter().sum();
        let shape = [clouds.frames, per_frame, 3];
        Ok(Response::new(v1::ObjectCloudReply {
            points: Some(encode_f32(&shape, &flatten(&clouds.points))),
            normals: Some(encode_f32(&shape, &flatten(&clouds.normals))),
            object_points: clouds.object_points.iter().map(|&n| n as u32).collect(),
        }))
    }

    async fn contact_map(
        &self,
        request: Request<v1::ContactMapRequest>,
    ) -> Result<Response<v1::ContactMapReply>, Status> {
        let request = request.into_inner();
        let (hand, hand_frames, hand_per_frame) = clouds(
            "ContactMapRequest.hand_points",
            request.hand_points.as_ref(),
        )?;
        let (object, object_frames, object_per_frame) = clouds(
            "ContactMapRequest.object_points",
            request.object_points.as_ref(),
        )?;
        if hand_frames != object_frames {
            return Err(FieldError::new(
                "ContactMapRequest.hand_points",
                format!("has {hand_frames} frames but object_points has {object_frames}"),
            )
            .into());
        }
        let parameters =
            contact_parameters("ContactMapRequest.parameters", request.parameters.as_ref())?;
        let contact = self
            .run(move |engine| {
                engine.contact_maps(
                    &hand,
                    hand_per_frame,
                    &object,
                    object_per_frame,
                    &parameters,
                )
            })
            .await?;
        Ok(Response::new(v1::ContactMapReply {
            contact: Some(encode_f32(&[object_frames, object_per_frame], &contact)),
        }))
    }

    async fn scene_cloud(
        &self,
        request: Request<v1::SceneCloudRequest>,
    ) -> Result<Response<v1::SceneCloudReply>, Status> {
        let request = request.into_inner();
        if request.frames.is_empty() {
            return Err(FieldError::new("SceneCloudRequest.frames", "holds no frames").into());
        }
        let frames = request
            .frames
            .iter()
            .enumerate()
            .map(|(i, f)| camera_depth(&format!("SceneCloudRequest.frames[{i}]"), f))
            .collect::<Result<Vec<_>, _>>()?;
        let crop = match &request.crop {
            None => WorkspaceBox::default(),
            Some(b) => WorkspaceBox {
                min_m: decode_vec3("SceneCloudRequest.crop.min_m", b.min_m.as_ref())?.into(),
                max_m: decode_vec3("SceneCloudRequest.crop.max_m", b.max_m.as_ref())?.into(),
            },
        };
        let num_points = request.num_points as usize;
        let clouds = self
            .run(move |engine| engine.scene_clouds(&frames, &crop, num_points))
            .await?;
        Ok(Response::new(v1::SceneCloudReply {
            points: Some(encode_f32(
                &[clouds.points_in_box.len(), clouds.num_points, 3],
                &flatten(&clouds.points),
            )),
            points_in_box: clouds.points_in_box.iter().map(|&n| n as u32).collect(),
        }))
    }

    async fn interaction_cloud(
        &self,
        request: Request<v1::InteractionCloudRequest>,
    ) -> Result<Response<v1::InteractionCloudReply>, Status> {
        let request = request.into_inner();
        let joints = joint_rows(
            "InteractionCloudRequest.joint_positions",
            request.joint_positions.as_ref(),
        )?;
        let tracks = object_tracks("InteractionCloudRequest.objects", &request.objects)?;
        let mode = mode_from_wire("InteractionCloudRequest.mode", request.mode)?;
        let contact = if request.with_contact_map {
            Some(contact_parameters(
                "InteractionCloudRequest.contact_parameters",
                request.contact_parameters.as_ref(),
            )?)
        } else {
            None
        };
        let hand_points = request.hand_points as usize;
        let clouds = self
            .run(move |engine| {
                engine.interaction_clouds(&joints, &tracks, mode, hand_points, contact.as_ref())
            })
            .await?;
        let frames = clouds.objects.frames;
        let object_per_frame: usize = clouds.objects.object_points.iter().sum();
        Ok(Response::new(v1::InteractionCloudReply {
            hand_points: Some(encode_f32(
                &[frames, clouds.hand_points_per_frame, 3],
                &flatten(&clouds.hand_points),
            )),
            object_points: Some(encode_f32(
                &[frames, object_per_frame, 3],
                &flatten(&clouds.objects.points),
            )),
            contact: clouds
                .contact
                .map(|c| encode_f32(&[frames, object_per_frame], &c)),
            mode: mode_to_wire(clouds.mode),
        }))
    }
}
