//! The tonic implementation: decode and validate each request into engine
//! inputs, run the engine on the blocking pool (ICP is CPU-bound), encode
//! the reply. Errors become statuses only here.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use cordvip_geometry::scene_cloud::PixelWindow;
use cordvip_proto::convert::{
    FieldError, decode_joint_positions, decode_pose, encode_pose, encode_vec3,
};
use cordvip_proto::geometry::{camera_depth, object_geometry};
use cordvip_proto::v1;
use cordvip_proto::v1::pose_tracker_service_server::PoseTrackerService;
use tonic::{Request, Response, Status, Streaming};

use crate::engine::{ExternalPose, PoseTrackerEngine};
use crate::error::EngineError;
use crate::tracker::{DepthFrame, PoseEstimate, TrackStatus};

pub struct PoseTrackerRpc {
    engine: Arc<PoseTrackerEngine>,
}

impl PoseTrackerRpc {
    pub fn new(engine: Arc<PoseTrackerEngine>) -> Self {
        Self { engine }
    }

    /// Runs CPU-bound engine work off the async workers, inside the
    /// call's span so its stage spans are the call's children.
    async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce(&PoseTrackerEngine) -> Result<T, EngineError> + Send + 'static,
    ) -> Result<T, Status> {
        let engine = self.engine.clone();
        let span = tracing::Span::current();
        tokio::task::spawn_blocking(move || span.in_scope(|| work(&engine)))
            .await
            .map_err(|e| Status::internal(format!("pose tracker worker failed: {e}")))?
            .map_err(Status::from)
    }
}

fn required_id<'a>(field: &str, id: &'a str) -> Result<&'a str, FieldError> {
    if id.is_empty() {
        Err(FieldError::new(field, "is empty"))
    } else {
        Ok(id)
    }
}

/// A wire timestamp as a point in time; seconds before 1970 and nanos
/// outside [0, 1e9) are refused rather than normalised.
fn decode_time(
    field: &str,
    time: Option<&prost_types::Timestamp>,
) -> Result<SystemTime, FieldError> {
    let time = time.ok_or_else(|| FieldError::new(field, "is required"))?;
    let seconds = u64::try_from(time.seconds)
        .map_err(|_| FieldError::new(format!("{field}.seconds"), "is before 1970"))?;
    let nanos = u32::try_from(time.nanos)
        .ok()
        .filter(|&n| n < 1_000_000_000)
        .ok_or_else(|| FieldError::new(format!("{field}.nanos"), "must be in [0, 1e9)"))?;
    SystemTime::UNIX_EPOCH
        .checked_add(Duration::new(seconds, nanos))
        .ok_or_else(|| FieldError::new(field, "is out of range"))
}

fn encode_time(time: SystemTime) -> Option<prost_types::Timestamp> {
    let since = time.duration_since(SystemTime::UNIX_EPOCH).ok()?;
    Some(prost_types::Timestamp {
        seconds: i64::try_from(since.as_secs()).ok()?,
        nanos: i32::try_from(since.subsec_nanos()).ok()?,
    })
}

fn depth_frame(field: &str, frame: &v1::RgbdFrame) -> Result<DepthFrame, EngineError> {
    let camera = camera_depth(field, frame)?;
    let capture_time = decode_time(
        &format!("{field}.capture_time"),
        frame.capture_time.as_ref(),
    )?;
    Ok(DepthFrame {
        camera,
        capture_time,
    })
}

/// The box as a window of pixels (bounds inclusive); clipped to the image
/// on the frame it applies to.
fn first_frame_box(
    field: &str,
    b: Option<&v1::PixelBox>,
) -> Result<Option<PixelWindow>, FieldError> {
    let Some(b) = b else {
        return Ok(None);
    };
    if b.x_min > b.x_max || b.y_min > b.y_max {
        return Err(FieldError::new(
            field,
            format!(
                "needs x_min <= x_max and y_min <= y_max, got x {}..{}, y {}..{}",
                b.x_min, b.x_max, b.y_min, b.y_max
            ),
        ));
    }
    Ok(Some(PixelWindow {
        columns: b.x_min..b.x_max.saturating_add(1),
        rows: b.y_min..b.y_max.saturating_add(1),
        stride: 1,
    }))
}

fn status_to_wire(status: TrackStatus) -> i32 {
    match status {
        TrackStatus::Tracked => v1::TrackStatus::Tracked as i32,
        TrackStatus::Held => v1::TrackStatus::Held as i32,
        TrackStatus::External => v1::TrackStatus::External as i32,
        TrackStatus::JumpFlagged => v1::TrackStatus::JumpFlagged as i32,
        TrackStatus::Carried => v1::TrackStatus::Carried as i32,
    }
}

fn encode_estimate(estimate: &PoseEstimate) -> v1::ObjectPose {
    v1::ObjectPose {
        object_id: estimate.object_id.clone(),
        object_in_base: Some(encode_pose(&estimate.object_in_base)),
        time: estimate.time.and_then(encode_time),
        status: status_to_wire(estimate.status),
        inlier_ratio: estimate.fit.inlier_ratio as f32,
        residual_m: estimate.fit.rms_residual_m as f32,
    }
}

#[tonic::async_trait]
impl PoseTrackerService for PoseTrackerRpc {
    async fn register_object(
        &self,
        request: Request<v1::RegisterTrackedObjectRequest>,
    ) -> Result<Response<v1::RegisterTrackedObjectReply>, Status> {
        let field = "RegisterTrackedObjectRequest.model";
        let model = request
            .into_inner()
            .model
            .ok_or_else(|| FieldError::new(field, "is required"))?;
        required_id(&format!("{field}.object_id"), &model.object_id)?;
        let object_id = model.object_id.clone();
        let info = self
            .run(move |engine| {
                let geometry = object_geometry(field, &model)?;
                engine.register_object(&model.object_id, geometry, field)
            })
            .await?;
        Ok(Response::new(v1::RegisterTrackedObjectReply {
            object_id,
            model_points: u32::try_from(info.model_points).unwrap_or(u32::MAX),
            source_from_centre_m: Some(encode_vec3(&info.source_from_centre_m)),
            bounding_radius_m: info.bounding_radius_m,
        }))
    }

    async fn start_track(
        &self,
        request: Request<v1::StartTrackRequest>,
    ) -> Result<Response<v1::StartTrackReply>, Status> {
        let request = request.into_inner();
        required_id("StartTrackRequest.session_id", &request.session_id)?;
        required_id("StartTrackRequest.object_id", &request.object_id)?;
        let initial = request
            .initial_object_in_base
            .as_ref()
            .map(|pose| decode_pose("StartTrackRequest.initial_object_in_base", Some(pose)))
            .transpose()?;
        let first_box = first_frame_box(
            "StartTrackRequest.first_frame_box",
            request.first_frame_box.as_ref(),
        )?;
        self.run(move |engine| {
            engine.start_track(&request.session_id, &request.object_id, initial, first_box)
        })
        .await?;
        Ok(Response::new(v1::StartTrackReply {}))
    }

    async fn track(
        &self,
        request: Request<v1::TrackRequest>,
    ) -> Result<Response<v1::TrackReply>, Status> {
        let request = request.into_inner();
        required_id("TrackRequest.session_id", &request.session_id)?;
        let frame = request
            .frame
            .as_ref()
            .ok_or_else(|| FieldError::new("TrackRequest.frame", "is required"))?;
        let frame = depth_frame("TrackRequest.frame", frame)?;
        let joints = request
            .joint_state
            .as_ref()
            .map(|state| decode_joint_positions("TrackRequest.joint_state", Some(state)))
            .transpose()?;
        let session_id = request.session_id;
        let estimates = self
            .run(move |engine| engine.track(&session_id, &frame, joints.as_ref().map(|j| &j[..])))
            .await?;
        Ok(Response::new(v1::TrackReply {
            poses: estimates.iter().map(encode_estimate).collect(),
        }))
    }

    async fn ingest_poses(
        &self,
        request: Request<Streaming<v1::ExternalPose>>,
    ) -> Result<Response<v1::IngestPosesReply>, Status> {
        let mut stream = request.into_inner();
        let mut accepted = 0u64;
        // Each pose is applied as it arrives, so a bad one fails the call
        // with every earlier pose already in effect (the reply's count is
        // lost with the error; the message says how many went before).
        while let Some(message) = stream.message().await? {
            let field = format!("ExternalPose[{accepted}]");
            let decoded = (|| -> Result<ExternalPose, FieldError> {
                let session_id = required_id(&format!("{field}.session_id"), &message.session_id)?;
                let object_id = required_id(&format!("{field}.object_id"), &message.object_id)?;
                Ok(ExternalPose {
                    session_id: session_id.to_owned(),
                    object_id: object_id.to_owned(),
                    object_in_base: decode_pose(
                        &format!("{field}.object_in_base"),
                        message.object_in_base.as_ref(),
                    )?,
                    time: decode_time(&format!("{field}.time"), message.time.as_ref())?,
                })
            })();
            let earlier = |status: Status| {
                Status::new(
                    status.code(),
                    format!(
                        "{} ({accepted} earlier poses were applied)",
                        status.message()
                    ),
                )
            };
            let pose = decoded.map_err(|e| earlier(e.into()))?;
            self.run(move |engine| engine.ingest(pose, &field))
                .await
                .map_err(earlier)?;
            accepted += 1;
        }
        Ok(Response::new(v1::IngestPosesReply { accepted }))
    }

    async fn end_track(
        &self,
        request: Request<v1::EndTrackRequest>,
    ) -> Result<Response<v1::EndTrackReply>, Status> {
        let request = request.into_inner();
        required_id("EndTrackRequest.session_id", &request.session_id)?;
        self.run(move |engine| {
            let object_id = (!request.object_id.is_empty()).then_some(request.object_id.as_str());
            engine.end_track(&request.session_id, object_id)
        })
        .await?;
        Ok(Response::new(v1::EndTrackReply {}))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_round_trip_and_bad_ones_name_their_part() {
        let wire = prost_types::Timestamp {
            seconds: 1_700_000_000,
            nanos: 250_000_000,
        };
        let time = decode_time("X.time", Some(&wire)).unwrap();
        assert_eq!(encode_time(time), Some(wire));
        let before = prost_types::Timestamp {
            seconds: -1,
            nanos: 0,
        };
        assert_eq!(
            decode_time("X.time", Some(&before)).unwrap_err().field,
            "X.time.seconds"
        );
        let nanos = prost_types::Timestamp {
            seconds: 1,
            nanos: 1_000_000_000,
        };
        assert_eq!(
            decode_time("X.time", Some(&nanos)).unwrap_err().field,
            "X.time.nanos"
        );
        assert_eq!(decode_time("X.time", None).unwrap_err().field, "X.time");
    }

    #[test]
    fn boxes_are_inclusive_and_ordered() {
        let b = v1::PixelBox {
            x_min: 10,
            y_min: 20,
            x_max: 30,
            y_max: 20,
        };
        let window = first_frame_box("B", Some(&b)).unwrap().unwrap();
        assert_eq!((window.columns, window.rows), (10..31, 20..21));
        let inverted = v1::PixelBox { x_min: 31, ..b };
        assert!(first_frame_box("B", Some(&inverted)).is_err());
        assert_eq!(first_frame_box("B", None).unwrap(), None);
    }
}
