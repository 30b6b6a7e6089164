//! One object's track: predict, crop the depth near the prediction, refine
//! by robust point-to-plane ICP, then gate the result on its fit and on the
//! velocity bound. Pure computation on decoded values; no locking, no RPC.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use cordvip_geometry::object_cloud::{ModelCloud, ObjectModel};
use cordvip_geometry::point_to_plane_icp::{
    DEFAULT_MIN_FACING_COSINE, FitQuality, IcpParameters, VisibleModel, fit_quality, refine_pose,
    see_through_share,
};
use cordvip_geometry::scene_cloud::{
    CameraDepth, PixelWindow, WorkspaceBox, depth_to_points_in_window,
};
use cordvip_geometry::{GeometryError, Point};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::config::{PoseTrackerConfig, Prediction};
use crate::error::EngineError;

/// Window pixels read per scene point kept: the crop keeps only the pixels
/// that land in the object's bounding sphere, roughly a third to a half of
/// its projected window, and the rest is thinned evenly afterwards.
const WINDOW_PIXELS_PER_SCENE_POINT: usize = 4;

/// How much farther than the model surface the depth must be for a pixel
/// to count as seen through it: well above depth noise and the fit's
/// residual, well below any object's thickness.
const SEE_THROUGH_TOLERANCE_M: f64 = 0.01;

/// What every track of the service is tuned by (from the config).
#[derive(Debug, Clone, PartialEq)]
pub struct TrackerSettings {
    /// ICP after a given pose or a hold.
    pub icp: IcpParameters,
    /// ICP while tracking frame to frame: the same with a smaller first
    /// gate.
    pub icp_tracking: IcpParameters,
    pub max_scene_points: usize,
    pub crop_margin_m: f64,
    pub min_inlier_ratio: f64,
    pub min_inliers: usize,
    pub max_residual_m: f64,
    pub max_see_through: f64,
    pub max_speed_m_per_sec: f64,
    pub max_angular_speed_rad_per_sec: f64,
    pub init_tolerance_m: f64,
    pub init_tolerance_rad: f64,
    pub prediction: Prediction,
}

impl TrackerSettings {
    /// The settings of `config`, checked; the error names the flag.
    pub fn from_config(config: &PoseTrackerConfig) -> Result<Self, EngineError> {
        let icp = IcpParameters {
            max_iterations: config.max_iterations,
            max_correspondence_m: config.max_correspondence_m,
            inlier_distance_m: config.inlier_distance_m,
            ..IcpParameters::default()
        };
        let settings = TrackerSettings {
            icp,
            icp_tracking: IcpParameters {
                max_correspondence_m: config.tracking_correspondence_m,
                ..icp
            },
            max_scene_points: config.max_scene_points,
            crop_margin_m: config.crop_margin_m,
            min_inlier_ratio: config.min_inlier_ratio,
            min_inliers: config.min_inliers,
            max_residual_m: config.max_residual_m,
            max_see_through: config.max_see_through,
            max_speed_m_per_sec: config.max_speed_m_per_sec,
            max_angular_speed_rad_per_sec: config.max_angular_speed_rad_per_sec,
            init_tolerance_m: config.init_tolerance_m,
            init_tolerance_rad: config.init_tolerance_rad,
            prediction: config.prediction,
        };
        for icp in [&settings.icp, &settings.icp_tracking] {
            icp.validate()
                .map_err(|e| EngineError::Setup(format!("ICP settings: {e}")))?;
        }
        if settings.max_scene_points < settings.min_inliers.max(1) {
            return Err(EngineError::Setup(
                "--max-scene-points must be at least --min-inliers (and 1)".into(),
            ));
        }
        for (flag, value) in [
            ("--crop-margin-m", settings.crop_margin_m),
            ("--max-residual-m", settings.max_residual_m),
            ("--max-speed-m-per-sec", settings.max_speed_m_per_sec),
            (
                "--max-angular-speed-rad-per-sec",
                settings.max_angular_speed_rad_per_sec,
            ),
            ("--init-tolerance-m", settings.init_tolerance_m),
            ("--init-tolerance-rad", settings.init_tolerance_rad),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(EngineError::Setup(format!(
                    "{flag} must be finite and >= 0, got {value}"
                )));
            }
        }
        for (flag, value) in [
            ("--min-inlier-ratio", settings.min_inlier_ratio),
            ("--max-see-through", settings.max_see_through),
        ] {
            if !(0.0..=1.0).contains(&value) {
                return Err(EngineError::Setup(format!(
                    "{flag} must be in [0, 1], got {value}"
                )));
            }
        }
        Ok(settings)
    }
}

/// A registered model, ready to track: its surface samples with outward
/// normals in the centred frame, and how far the surface reaches.
#[derive(Debug)]
pub struct TrackedModel {
    pub model: ObjectModel,
    pub cloud: ModelCloud,
    /// Largest distance of a sample from the centred frame's origin, m.
    pub bounding_radius_m: f64,
}

impl TrackedModel {
    pub fn new(model: ObjectModel, points: usize, seed: u64) -> Result<Self, GeometryError> {
        let cloud = model.sample(points, seed)?;
        let bounding_radius_m = cloud
            .points
            .iter()
            .map(|p| f64::from(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0, f64::max);
        Ok(TrackedModel {
            model,
            cloud,
            bounding_radius_m,
        })
    }
}

/// One depth frame and when it was captured.
#[derive(Debug, Clone)]
pub struct DepthFrame {
    pub camera: CameraDepth,
    pub capture_time: SystemTime,
}

/// What a reply says about one pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// Refined against this frame.
    Tracked,
    /// The fit was poor or the object hidden: the last good pose.
    Held,
    /// An external estimator's pose, reported once as given.
    External,
    /// The refined pose moved faster than the bounds allow; not accepted.
    JumpFlagged,
}

/// One object's answer to one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseEstimate {
    pub object_id: String,
    pub object_in_base: Isometry3<f64>,
    /// When the pose was observed: the frame's capture time for TRACKED
    /// and JUMP_FLAGGED, the held pose's own time for HELD and EXTERNAL
    /// (`None` for a client-given start pose).
    pub time: Option<SystemTime>,
    pub status: TrackStatus,
    /// The fit on this frame (of the refined pose, or of the external pose
    /// as given).
    pub fit: FitQuality,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct TimedPose {
    object_in_base: Isometry3<f64>,
    time: Option<SystemTime>,
}

/// Base-frame velocity of the centred frame: m/s, and rad/s as a scaled
/// axis.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Velocity {
    linear_m_per_sec: Vector3<f64>,
    angular_rad_per_sec: Vector3<f64>,
}

/// The state of one object in one session.
#[derive(Debug)]
pub struct Track {
    object_id: String,
    model: Arc<TrackedModel>,
    good: TimedPose,
    velocity: Option<Velocity>,
    /// The good pose was given (StartTrack, ingest), not refined: the
    /// next refinement may correct it by the init tolerance.
    given: bool,
    /// An ingested pose not yet reported.
    external_pending: bool,
    /// The last frame was tracked, so the prediction is close and the
    /// tracking gate applies.
    tracking: bool,
    /// Where the object is on the first frame, when the client knows.
    first_frame_box: Option<PixelWindow>,
}

const NO_FIT: FitQuality = FitQuality {
    inliers: 0,
    inlier_ratio: 0.0,
    rms_residual_m: 0.0,
};

impl Track {
    /// A track from a client-given pose (no time), optionally with the
    /// first frame's region of the object.
    pub fn start(
        object_id: &str,
        model: Arc<TrackedModel>,
        object_in_base: Isometry3<f64>,
        first_frame_box: Option<PixelWindow>,
    ) -> Self {
        Track {
            object_id: object_id.to_owned(),
            model,
            good: TimedPose {
                object_in_base,
                time: None,
            },
            velocity: None,
            given: true,
            external_pending: false,
            tracking: false,
            first_frame_box,
        }
    }

    /// A track from an external estimator's pose.
    pub fn external(
        object_id: &str,
        model: Arc<TrackedModel>,
        object_in_base: Isometry3<f64>,
        time: SystemTime,
    ) -> Self {
        let mut track = Self::start(object_id, model, object_in_base, None);
        track.reinitialise(object_in_base, time);
        track
    }

    /// Replaces the pose by an external estimator's: the next frame's
    /// reply reports it (EXTERNAL) and the frames after refine from it.
    pub fn reinitialise(&mut self, object_in_base: Isometry3<f64>, time: SystemTime) {
        self.good = TimedPose {
            object_in_base,
            time: Some(time),
        };
        self.velocity = None;
        self.given = true;
        self.external_pending = true;
        self.tracking = false;
        self.first_frame_box = None;
    }

    /// The track's answer to `frame`.
    pub fn step(
        &mut self,
        frame: &DepthFrame,
        settings: &TrackerSettings,
    ) -> Result<PoseEstimate, GeometryError> {
        let predicted = self.predict(frame.capture_time, settings);
        let window = self.first_frame_box.take();
        let scene = crop_scene(
            frame,
            &predicted,
            self.model.bounding_radius_m + settings.crop_margin_m,
            window.as_ref(),
            settings.max_scene_points,
        )?;
        let camera_in_model = predicted.inverse_transform_point(&Point3::from(
            frame.camera.camera_in_base.translation.vector,
        ));
        let visible = VisibleModel::facing(
            &self.model.cloud,
            &camera_in_model,
            DEFAULT_MIN_FACING_COSINE,
        )
        .ok();
        if self.external_pending {
            self.external_pending = false;
            let fit = visible.as_ref().map_or(NO_FIT, |visible| {
                fit_quality(
                    visible,
                    &scene,
                    &self.good.object_in_base,
                    settings.icp.inlier_distance_m,
                )
            });
            return Ok(self.held(TrackStatus::External, fit));
        }
        let Some(visible) = visible.filter(|_| scene.len() >= settings.min_inliers) else {
            return Ok(self.held(TrackStatus::Held, NO_FIT));
        };
        let icp = if self.tracking {
            &settings.icp_tracking
        } else {
            &settings.icp
        };
        let refined = refine_pose(&visible, &scene, &predicted, icp)?;
        let fit = refined.fit;
        let good_fit = fit.inliers >= settings.min_inliers
            && fit.inlier_ratio >= settings.min_inlier_ratio
            && fit.rms_residual_m <= settings.max_residual_m;
        let seen_through = see_through_share(
            &visible,
            &refined.object_in_base,
            frame.camera.depth.pixels(),
            &frame.camera.intrinsics,
            &frame.camera.camera_in_base,
            SEE_THROUGH_TOLERANCE_M,
        );
        if !good_fit || seen_through.is_none_or(|share| share > settings.max_see_through) {
            return Ok(self.held(TrackStatus::Held, fit));
        }
        let since_good_secs = self
            .good
            .time
            .and_then(|t| frame.capture_time.duration_since(t).ok())
            .unwrap_or(Duration::ZERO)
            .as_secs_f64();
        let (moved_m, turned_rad) = motion(&self.good.object_in_base, &refined.object_in_base);
        let (slack_m, slack_rad) = if self.given {
            (settings.init_tolerance_m, settings.init_tolerance_rad)
        } else {
            (0.0, 0.0)
        };
        let jumped = moved_m > settings.max_speed_m_per_sec * since_good_secs + slack_m
            || turned_rad > settings.max_angular_speed_rad_per_sec * since_good_secs + slack_rad;
        if jumped {
            self.velocity = None;
            self.tracking = false;
            return Ok(PoseEstimate {
                object_id: self.object_id.clone(),
                object_in_base: refined.object_in_base,
                time: Some(frame.capture_time),
                status: TrackStatus::JumpFlagged,
                fit,
            });
        }
        self.velocity = (since_good_secs > 0.0 && !self.given).then(|| {
            let turn =
                refined.object_in_base.rotation * self.good.object_in_base.rotation.inverse();
            Velocity {
                linear_m_per_sec: (refined.object_in_base.translation.vector
                    - self.good.object_in_base.translation.vector)
                    / since_good_secs,
                angular_rad_per_sec: turn.scaled_axis() / since_good_secs,
            }
        });
        self.good = TimedPose {
            object_in_base: refined.object_in_base,
            time: Some(frame.capture_time),
        };
        self.given = false;
        self.tracking = true;
        Ok(PoseEstimate {
            object_id: self.object_id.clone(),
            object_in_base: refined.object_in_base,
            time: Some(frame.capture_time),
            status: TrackStatus::Tracked,
            fit,
        })
    }

    /// The good pose moved on to `time` by the prediction model.
    fn predict(&self, time: SystemTime, settings: &TrackerSettings) -> Isometry3<f64> {
        let good = self.good.object_in_base;
        let (Prediction::ConstantVelocity, Some(velocity), Some(since)) = (
            settings.prediction,
            self.velocity,
            self.good.time.and_then(|t| time.duration_since(t).ok()),
        ) else {
            return good;
        };
        let dt = since.as_secs_f64();
        Isometry3::from_parts(
            Translation3::from(good.translation.vector + velocity.linear_m_per_sec * dt),
            UnitQuaternion::from_scaled_axis(velocity.angular_rad_per_sec * dt) * good.rotation,
        )
    }

    /// The good pose, reported with `status` and this frame's `fit`; a hold
    /// forgets the velocity, since the object may have stopped meanwhile.
    fn held(&mut self, status: TrackStatus, fit: FitQuality) -> PoseEstimate {
        if status == TrackStatus::Held {
            self.velocity = None;
            self.tracking = false;
        }
        PoseEstimate {
            object_id: self.object_id.clone(),
            object_in_base: self.good.object_in_base,
            time: self.good.time,
            status,
            fit,
        }
    }
}

/// Distance between the two poses' origins and the angle between their
/// rotations.
fn motion(from: &Isometry3<f64>, to: &Isometry3<f64>) -> (f64, f64) {
    (
        (to.translation.vector - from.translation.vector).norm(),
        to.rotation.angle_to(&from.rotation),
    )
}

/// The depth points within `radius_m` of the predicted centre, base frame:
/// only the pixels the sphere projects onto (and inside `restrict`, when
/// given) are read, with a stride that keeps the read near the budget,
/// then the kept points are thinned evenly to `max_points`.
fn crop_scene(
    frame: &DepthFrame,
    object_in_base: &Isometry3<f64>,
    radius_m: f64,
    restrict: Option<&PixelWindow>,
    max_points: usize,
) -> Result<Vec<Point>, GeometryError> {
    let centre = Point3::from(object_in_base.translation.vector);
    let Some(window) = PixelWindow::around_sphere(
        &frame.camera.intrinsics,
        &frame.camera.camera_in_base,
        &centre,
        radius_m,
    ) else {
        return Ok(Vec::new());
    };
    let window = match restrict {
        None => window,
        Some(region) => match window.intersect(region) {
            Some(window) => window,
            None => return Ok(Vec::new()),
        },
    };
    let window = window.with_pixel_budget(max_points.saturating_mul(WINDOW_PIXELS_PER_SCENE_POINT));
    let bounds = WorkspaceBox {
        min_m: (centre.coords - Vector3::repeat(radius_m)).into(),
        max_m: (centre.coords + Vector3::repeat(radius_m)).into(),
    };
    let boxed = depth_to_points_in_window(
        frame.camera.depth.pixels(),
        &frame.camera.intrinsics,
        &frame.camera.camera_in_base,
        &bounds,
        &window,
    )?;
    let centre = centre.coords.cast::<f32>();
    let radius_squared = (radius_m * radius_m) as f32;
    let inside: Vec<Point> = boxed
        .into_iter()
        .filter(|p| (Vector3::new(p[0], p[1], p[2]) - centre).norm_squared() <= radius_squared)
        .collect();
    if inside.len() <= max_points {
        return Ok(inside);
    }
    Ok((0..max_points)
        .map(|i| inside[i * inside.len() / max_points])
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use cordvip_geometry::mesh::MeshOrPoints;

    fn plane_model() -> Arc<TrackedModel> {
        // A 10 × 10 cm square of points in z = 0: the simplest surface.
        let points = (0..400)
            .map(|i| {
                Point3::new(
                    f64::from(i % 20) * 0.005 - 0.0475,
                    f64::from(i / 20) * 0.005 - 0.0475,
                    0.0,
                )
            })
            .collect();
        let model =
            ObjectModel::from_geometry(MeshOrPoints::Points(cordvip_geometry::mesh::PointSet {
                points,
            }))
            .unwrap();
        Arc::new(TrackedModel::new(model, 400, 0).unwrap())
    }

    fn settings() -> TrackerSettings {
        TrackerSettings {
            icp: IcpParameters::default(),
            icp_tracking: IcpParameters::default(),
            max_scene_points: 600,
            crop_margin_m: 0.02,
            min_inlier_ratio: 0.25,
            min_inliers: 40,
            max_residual_m: 0.003,
            max_see_through: 0.15,
            max_speed_m_per_sec: 1.0,
            max_angular_speed_rad_per_sec: 3.0,
            init_tolerance_m: 0.04,
            init_tolerance_rad: 0.5,
            prediction: Prediction::ConstantVelocity,
        }
    }

    #[test]
    fn bounding_radius_reaches_the_farthest_sample() {
        let model = plane_model();
        let corner = (2.0f64 * 0.0475 * 0.0475).sqrt();
        assert!((model.bounding_radius_m - corner).abs() < 1e-6);
    }

    #[test]
    fn constant_velocity_extrapolates_and_holds_forget_it() {
        let mut track = Track::start("p", plane_model(), Isometry3::identity(), None);
        let t0 = SystemTime::UNIX_EPOCH + Duration::from_secs(100);
        track.good.time = Some(t0);
        track.velocity = Some(Velocity {
            linear_m_per_sec: Vector3::new(0.1, 0.0, 0.0),
            angular_rad_per_sec: Vector3::new(0.0, 0.0, 1.0),
        });
        let later = t0 + Duration::from_millis(200);
        let predicted = track.predict(later, &settings());
        assert!((predicted.translation.vector.x - 0.02).abs() < 1e-12);
        assert!((predicted.rotation.angle() - 0.2).abs() < 1e-12);
        let last_pose = TrackerSettings {
            prediction: Prediction::LastPose,
            ..settings()
        };
        assert_eq!(track.predict(later, &last_pose), Isometry3::identity());
        let held = track.held(TrackStatus::Held, NO_FIT);
        assert_eq!(held.time, Some(t0));
        assert_eq!(track.velocity, None);
    }

    #[test]
    fn motion_is_distance_and_angle() {
        let a = Isometry3::translation(0.1, 0.0, 0.0);
        let b = Isometry3::new(Vector3::new(0.1, 0.3, 0.4), Vector3::new(0.0, 0.5, 0.0));
        let (m, r) = motion(&a, &b);
        assert!((m - 0.5).abs() < 1e-12 && (r - 0.5).abs() < 1e-12);
    }
}
