//! One object's track: predict, crop the depth near the prediction, refine
//! by robust point-to-plane ICP, then gate the result on its fit and on the
//! velocity bound. Pure computation on decoded values; no locking, no RPC.

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use cordvip_geometry::hand_surface::HandSurface;
use cordvip_geometry::mesh::TriangleMesh;
use cordvip_geometry::object_cloud::{ModelCloud, ObjectGeometry, ObjectModel};
use cordvip_geometry::point_to_plane_icp::{
    DEFAULT_MIN_FACING_COSINE, FitQuality, IcpParameters, VisibleModel, fit_quality, refine_pose,
    see_through_share,
};
use cordvip_geometry::scene_cloud::{
    CameraDepth, PixelWindow, WorkspaceBox, depth_to_points_in_window,
};
use cordvip_geometry::{GeometryError, Point};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::math::Vector as ParryVector;
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;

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

/// How far from its own sample a ray toward the camera starts, so that it
/// does not hit the triangle the sample lies on: well under a wall's
/// thickness (the cup's is 4 mm), so a wall behind another is still hidden.
const SELF_OCCLUSION_CLEARANCE_M: f32 = 0.002;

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
    pub hand_clearance_m: f64,
    pub hand_contact_m: f64,
    pub min_hand_contacts: usize,
    pub max_grip_balance: f64,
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
            hand_clearance_m: config.hand_clearance_m,
            hand_contact_m: config.hand_contact_m,
            min_hand_contacts: config.min_hand_contacts,
            max_grip_balance: config.max_grip_balance,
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
            ("--hand-clearance-m", settings.hand_clearance_m),
            ("--hand-contact-m", settings.hand_contact_m),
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
            ("--max-grip-balance", settings.max_grip_balance),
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
/// normals in the centred frame, how far the surface reaches, and (for a
/// mesh model) the surface to ray-cast for the samples it hides itself.
#[derive(Debug)]
pub struct TrackedModel {
    pub model: ObjectModel,
    pub cloud: ModelCloud,
    /// Largest distance of a sample from the centred frame's origin, m.
    pub bounding_radius_m: f64,
    surface: Option<TriMesh>,
}

impl TrackedModel {
    pub fn new(model: ObjectModel, points: usize, seed: u64) -> Result<Self, GeometryError> {
        let cloud = model.sample(points, seed)?;
        let bounding_radius_m = cloud
            .points
            .iter()
            .map(|p| f64::from(p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .fold(0.0, f64::max);
        let surface = match model.geometry() {
            ObjectGeometry::Mesh(mesh) => Some(parry_mesh(mesh)?),
            // A scan has no surface between its points to hide them.
            ObjectGeometry::Points(_) => None,
        };
        Ok(TrackedModel {
            model,
            cloud,
            bounding_radius_m,
            surface,
        })
    }

    /// Whether the model's own surface lies between `sample` (a point on
    /// it, centred frame) and the camera at `camera_in_model`.
    fn hides(&self, sample: &Point, camera_in_model: &Point3<f64>) -> bool {
        let Some(surface) = &self.surface else {
            return false;
        };
        let from = Vector3::new(sample[0], sample[1], sample[2]);
        let to_camera = camera_in_model.coords.cast::<f32>() - from;
        let distance = to_camera.norm();
        if distance <= 2.0 * SELF_OCCLUSION_CLEARANCE_M {
            return false;
        }
        let direction = to_camera / distance;
        let start = from + direction * SELF_OCCLUSION_CLEARANCE_M;
        let ray = Ray::new(
            ParryVector::new(start.x, start.y, start.z),
            ParryVector::new(direction.x, direction.y, direction.z),
        );
        surface
            .cast_local_ray(&ray, distance - 2.0 * SELF_OCCLUSION_CLEARANCE_M, false)
            .is_some()
    }
}

/// nalgebra to parry3d's (glam) single-precision vector.
pub(crate) fn parry_vector(v: &Vector3<f64>) -> ParryVector {
    ParryVector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// A project mesh as parry3d's, for ray casts.
pub(crate) fn parry_mesh(mesh: &TriangleMesh) -> Result<TriMesh, GeometryError> {
    TriMesh::new(
        mesh.vertices
            .iter()
            .map(|v| parry_vector(&v.coords))
            .collect(),
        mesh.triangles.clone(),
    )
    .map_err(|e| GeometryError::InvalidParameter {
        name: "object mesh".into(),
        reason: format!("cannot index its triangles: {e}"),
    })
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
    /// Gripped by the hand and not refined (the fingers hide it): the good
    /// pose moved with the palm.
    Carried,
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
    /// The palm when the good pose was set, and whether the hand gripped
    /// the object then: the next frame's prediction moves it with the palm.
    palm_at_good: Option<Isometry3<f64>>,
    in_hand: bool,
    /// While the good pose is carried, the last pose before the hand took
    /// the object (and whether it was given): where it is if the hand never
    /// held it or let it go.
    left_at: Option<(TimedPose, bool)>,
}

/// One starting guess for a frame's refinement, and what the result is
/// judged against by the velocity bound.
struct Hypothesis {
    start: Isometry3<f64>,
    reference: TimedPose,
    /// The reference was given, not refined: the init tolerance applies.
    given: bool,
    /// The frame-to-frame gate applies (the start is the tracked prediction).
    tracking: bool,
    /// The pose an accepted result's velocity is measured from; `None`
    /// where the object may have rested meanwhile.
    velocity_from: Option<TimedPose>,
}

/// A hypothesis refined against the frame.
enum Refinement {
    Accepted(Fitted),
    Jumped(Fitted),
    Poor(FitQuality),
}

/// A refined pose and its fit on the frame.
struct Fitted {
    object_in_base: Isometry3<f64>,
    fit: FitQuality,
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
            palm_at_good: None,
            in_hand: false,
            left_at: None,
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
        self.palm_at_good = None;
        self.in_hand = false;
        self.left_at = None;
    }

    /// The track's answer to `frame`; `hand` is the hand's surface at the
    /// frame's capture, when the client sent the joints.
    ///
    /// Up to three starting guesses are refined: the prediction from the
    /// good pose; the good pose moved with the palm, when the hand gripped
    /// the object; and, while carried, where the object was before the
    /// hand took it. The accepted fit with the most inliers wins; with
    /// none accepted, an object in the hand is carried, any other held.
    pub fn step(
        &mut self,
        frame: &DepthFrame,
        hand: Option<&HandSurface>,
        settings: &TrackerSettings,
    ) -> Result<PoseEstimate, GeometryError> {
        let estimate = self.answer(frame, hand, settings)?;
        self.note_hand(hand, settings);
        Ok(estimate)
    }

    /// [`Track::step`] but for remembering the hand.
    fn answer(
        &mut self,
        frame: &DepthFrame,
        hand: Option<&HandSurface>,
        settings: &TrackerSettings,
    ) -> Result<PoseEstimate, GeometryError> {
        let window = self.first_frame_box.take();
        let crop = Crop {
            frame,
            window: window.as_ref(),
            hand,
            radius_m: self.model.bounding_radius_m + settings.crop_margin_m,
        };
        if self.external_pending {
            self.external_pending = false;
            let fit = crop
                .visible_scene(&self.model, &self.good.object_in_base, settings)?
                .map_or(NO_FIT, |(visible, scene)| {
                    fit_quality(
                        &visible,
                        &scene,
                        &self.good.object_in_base,
                        settings.icp.inlier_distance_m,
                    )
                });
            return Ok(self.held(TrackStatus::External, fit));
        }
        let carried = match (hand, self.in_hand, self.palm_at_good) {
            (Some(hand), true, Some(palm_then)) => {
                Some(hand.palm_in_base() * palm_then.inverse() * self.good.object_in_base)
            }
            _ => None,
        };
        let mut hypotheses = vec![Hypothesis {
            start: self.predict(frame.capture_time, settings),
            reference: self.good,
            given: self.given,
            tracking: self.tracking,
            velocity_from: Some(self.good).filter(|_| !self.given),
        }];
        if let Some(carried) = carried {
            hypotheses.push(Hypothesis {
                start: carried,
                reference: TimedPose {
                    object_in_base: carried,
                    time: self.good.time,
                },
                given: self.given,
                tracking: false,
                velocity_from: Some(self.good).filter(|_| !self.given),
            });
        }
        if let Some((left_at, given)) = self.left_at {
            hypotheses.push(Hypothesis {
                start: left_at.object_in_base,
                reference: left_at,
                given,
                tracking: false,
                velocity_from: None,
            });
        }
        let mut accepted: Option<(usize, Fitted)> = None;
        let mut jumped = None;
        let mut predicted_fit = NO_FIT;
        for (index, hypothesis) in hypotheses.iter().enumerate() {
            match crop.refine(&self.model, hypothesis, settings)? {
                Refinement::Accepted(fitted) => {
                    if accepted
                        .as_ref()
                        .is_none_or(|(_, best)| fitted.fit.inliers > best.fit.inliers)
                    {
                        accepted = Some((index, fitted));
                    }
                }
                Refinement::Jumped(fitted) => {
                    if index == 0 {
                        predicted_fit = fitted.fit;
                    }
                    jumped.get_or_insert(fitted);
                }
                Refinement::Poor(fit) => {
                    if index == 0 {
                        predicted_fit = fit;
                    }
                }
            }
        }
        if let Some((index, refined)) = accepted {
            self.velocity = hypotheses[index].velocity_from.and_then(|from| {
                let secs = frame
                    .capture_time
                    .duration_since(from.time?)
                    .ok()?
                    .as_secs_f64();
                let turn = refined.object_in_base.rotation * from.object_in_base.rotation.inverse();
                (secs > 0.0).then(|| Velocity {
                    linear_m_per_sec: (refined.object_in_base.translation.vector
                        - from.object_in_base.translation.vector)
                        / secs,
                    angular_rad_per_sec: turn.scaled_axis() / secs,
                })
            });
            self.good = TimedPose {
                object_in_base: refined.object_in_base,
                time: Some(frame.capture_time),
            };
            self.given = false;
            self.tracking = true;
            self.left_at = None;
            return Ok(self.estimate(TrackStatus::Tracked, refined.fit));
        }
        if let Some(carried) = carried {
            self.left_at.get_or_insert((self.good, self.given));
            self.good = TimedPose {
                object_in_base: carried,
                time: Some(frame.capture_time),
            };
            self.velocity = None;
            self.given = false;
            self.tracking = false;
            return Ok(self.estimate(TrackStatus::Carried, predicted_fit));
        }
        if let Some(flagged) = jumped {
            self.velocity = None;
            self.tracking = false;
            return Ok(PoseEstimate {
                object_id: self.object_id.clone(),
                object_in_base: flagged.object_in_base,
                time: Some(frame.capture_time),
                status: TrackStatus::JumpFlagged,
                fit: flagged.fit,
            });
        }
        Ok(self.held(TrackStatus::Held, predicted_fit))
    }

    /// Remembers the palm and whether the hand grips the good pose (many
    /// samples touching, on opposite faces), for the next frame's
    /// prediction; without joints, forgets both.
    fn note_hand(&mut self, hand: Option<&HandSurface>, settings: &TrackerSettings) {
        self.palm_at_good = hand.map(|hand| *hand.palm_in_base());
        self.in_hand = hand.is_some_and(|hand| {
            let touch = hand.touch(
                &self.model.cloud,
                &self.good.object_in_base,
                settings.hand_contact_m,
            );
            touch.samples >= settings.min_hand_contacts
                && touch.normal_balance <= settings.max_grip_balance
        });
    }

    fn estimate(&self, status: TrackStatus, fit: FitQuality) -> PoseEstimate {
        PoseEstimate {
            object_id: self.object_id.clone(),
            object_in_base: self.good.object_in_base,
            time: self.good.time,
            status,
            fit,
        }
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
        self.estimate(status, fit)
    }
}

/// What one frame offers every hypothesis: its depth, the first frame's
/// region, the hand to leave out, and the crop radius around a pose.
struct Crop<'a> {
    frame: &'a DepthFrame,
    window: Option<&'a PixelWindow>,
    hand: Option<&'a HandSurface>,
    radius_m: f64,
}

impl Crop<'_> {
    /// The model's side facing the camera from `object_in_base`, less what
    /// the model hides itself, and the depth around it less the hand;
    /// `None` when either is too small to fit.
    fn visible_scene(
        &self,
        model: &TrackedModel,
        object_in_base: &Isometry3<f64>,
        settings: &TrackerSettings,
    ) -> Result<Option<(VisibleModel, Vec<Point>)>, GeometryError> {
        let scene = crop_scene(
            self.frame,
            object_in_base,
            self.radius_m,
            self.window,
            self.hand.map(|hand| (hand, settings.hand_clearance_m)),
            settings.max_scene_points,
        )?;
        let camera_in_model = object_in_base.inverse_transform_point(&Point3::from(
            self.frame.camera.camera_in_base.translation.vector,
        ));
        let visible = VisibleModel::facing_unhidden(
            &model.cloud,
            &camera_in_model,
            DEFAULT_MIN_FACING_COSINE,
            |sample| model.hides(sample, &camera_in_model),
        )
        .ok();
        Ok(visible
            .filter(|_| scene.len() >= settings.min_inliers)
            .map(|visible| (visible, scene)))
    }

    /// Refines `hypothesis` and gates the result on its fit, on depth
    /// seen through it and on the velocity bound.
    fn refine(
        &self,
        model: &TrackedModel,
        hypothesis: &Hypothesis,
        settings: &TrackerSettings,
    ) -> Result<Refinement, GeometryError> {
        let Some((visible, scene)) = self.visible_scene(model, &hypothesis.start, settings)? else {
            return Ok(Refinement::Poor(NO_FIT));
        };
        let icp = if hypothesis.tracking {
            &settings.icp_tracking
        } else {
            &settings.icp
        };
        let refined = refine_pose(&visible, &scene, &hypothesis.start, icp)?;
        let fit = refined.fit;
        let good_fit = fit.inliers >= settings.min_inliers
            && fit.inlier_ratio >= settings.min_inlier_ratio
            && fit.rms_residual_m <= settings.max_residual_m;
        let camera = &self.frame.camera;
        let seen_through = see_through_share(
            &visible,
            &refined.object_in_base,
            camera.depth.pixels(),
            &camera.intrinsics,
            &camera.camera_in_base,
            SEE_THROUGH_TOLERANCE_M,
        );
        if !good_fit || seen_through.is_none_or(|share| share > settings.max_see_through) {
            return Ok(Refinement::Poor(fit));
        }
        let reference = &hypothesis.reference;
        let since_secs = reference
            .time
            .and_then(|t| self.frame.capture_time.duration_since(t).ok())
            .unwrap_or(Duration::ZERO)
            .as_secs_f64();
        let (moved_m, turned_rad) = motion(&reference.object_in_base, &refined.object_in_base);
        let (slack_m, slack_rad) = if hypothesis.given {
            (settings.init_tolerance_m, settings.init_tolerance_rad)
        } else {
            (0.0, 0.0)
        };
        let fitted = Fitted {
            object_in_base: refined.object_in_base,
            fit,
        };
        if moved_m > settings.max_speed_m_per_sec * since_secs + slack_m
            || turned_rad > settings.max_angular_speed_rad_per_sec * since_secs + slack_rad
        {
            return Ok(Refinement::Jumped(fitted));
        }
        Ok(Refinement::Accepted(fitted))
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
/// given) are read, with a stride that keeps the read near the budget;
/// points within the clearance of `hand` are dropped, then the kept points
/// are thinned evenly to `max_points`.
fn crop_scene(
    frame: &DepthFrame,
    object_in_base: &Isometry3<f64>,
    radius_m: f64,
    restrict: Option<&PixelWindow>,
    hand: Option<(&HandSurface, f64)>,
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
    let inside = match hand {
        Some((hand, clearance_m)) => hand.without_hand(inside, clearance_m),
        None => inside,
    };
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
    use crate::testing;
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
            hand_clearance_m: 0.008,
            hand_contact_m: 0.01,
            min_hand_contacts: 20,
            max_grip_balance: 0.6,
        }
    }

    #[test]
    fn a_cups_far_inner_wall_is_hidden_behind_its_near_outer_wall() {
        let cup = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/objects/cup.obj");
        let model = ObjectModel::from_file(cup.as_ref(), &Vector3::repeat(1.0)).unwrap();
        let tracked = TrackedModel::new(model, 2000, 0).unwrap();
        // Far out along +x, level with the cup's middle: the near wall's
        // outer face and the far wall's inner face both face the camera.
        let camera = Point3::new(2.0, 0.0, 0.0);
        let facing_camera = |p: &Point, n: &Point| n[0] > 0.7 && p[0].abs() > 0.03;
        let (mut near_outer, mut far_inner) = (0, 0);
        for (p, n) in tracked.cloud.points.iter().zip(&tracked.cloud.normals) {
            if !facing_camera(p, n) {
                continue;
            }
            if p[0] > 0.0 {
                near_outer += 1;
                assert!(!tracked.hides(p, &camera), "outer wall {p:?}");
            } else {
                far_inner += 1;
                assert!(tracked.hides(p, &camera), "inner wall {p:?}");
            }
        }
        assert!(
            near_outer > 50 && far_inner > 50,
            "{near_outer} {far_inner}"
        );
        // A point model has no surface to hide anything with.
        assert!(!plane_model().hides(&[0.0, 0.0, -0.01], &Point3::new(0.0, 0.0, 1.0)));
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

    fn l_block_track(start: Isometry3<f64>) -> Track {
        let model = ObjectModel::from_mesh(testing::l_block()).unwrap();
        Track::start(
            "l",
            Arc::new(TrackedModel::new(model, 2048, 0).unwrap()),
            start,
            None,
        )
    }

    #[test]
    fn a_gripped_object_the_hand_hides_moves_with_the_palm() {
        let settings = settings();
        let rest = testing::resting_pose(0.3);
        let put_down = testing::carry(&rest, 1.0);
        let away = Isometry3::translation(0.6, 0.0, 0.3) * rest;
        let mut track = l_block_track(rest);
        // (object, hand, jaw gap) per frame: the hand away, then over the
        // block with open jaws, closing, carrying it, opening, leaving.
        let mut script = Vec::new();
        script.extend((0..4).map(|_| (rest, away, 0.03)));
        script.extend((0..3).map(|_| (rest, rest, 0.03)));
        script.push((rest, rest, 0.002));
        script.extend((1..=20).map(|i| {
            let at = testing::carry(&rest, f64::from(i) / 20.0);
            (at, at, 0.002)
        }));
        script.push((put_down, put_down, 0.03));
        script.extend((1..=6).map(|i| {
            let leaving = Isometry3::translation(0.1 * f64::from(i), 0.0, 0.05 * f64::from(i));
            (put_down, leaving * put_down, 0.03)
        }));
        let mut carried = 0;
        for (index, (object, hand, gap)) in script.iter().enumerate() {
            let (solids, surface) = testing::gripper(hand, *gap);
            let estimate = track
                .step(
                    &testing::l_block_depth_frame(
                        object,
                        solids,
                        testing::test_time(index as f64 * 0.1),
                        index as u64,
                    ),
                    Some(&surface),
                    &settings,
                )
                .unwrap();
            let (error_m, _) = testing::pose_error(&estimate.object_in_base, object);
            carried += usize::from(estimate.status == TrackStatus::Carried);
            assert!(
                error_m < 0.005,
                "frame {index}: {:?} {error_m} m off",
                estimate.status
            );
            if index < 4 || index + 3 >= script.len() {
                assert_eq!(estimate.status, TrackStatus::Tracked, "frame {index}");
            }
        }
        assert!(carried >= 15, "{carried} frames carried");
    }

    #[test]
    fn an_object_the_hand_lets_slip_is_found_where_it_was() {
        let settings = settings();
        let rest = testing::resting_pose(0.3);
        let mut track = l_block_track(rest);
        let mut statuses = Vec::new();
        for index in 0u32..16 {
            // Gripped from frame 2; from frame 4 the hand slides away
            // without the block, 4 cm a frame.
            let slide = 0.04 * f64::from(index.max(4) - 4);
            let hand = Isometry3::translation(slide, 0.0, 0.0) * rest;
            let gap = if index < 2 { 0.03 } else { 0.002 };
            let (solids, surface) = testing::gripper(&hand, gap);
            let estimate = track
                .step(
                    &testing::l_block_depth_frame(
                        &rest,
                        solids,
                        testing::test_time(f64::from(index) * 0.1),
                        u64::from(index),
                    ),
                    Some(&surface),
                    &settings,
                )
                .unwrap();
            statuses.push(estimate.status);
            if index == 15 {
                let (error_m, _) = testing::pose_error(&estimate.object_in_base, &rest);
                assert!(error_m < 0.005, "{error_m} m off");
            }
        }
        assert!(statuses.contains(&TrackStatus::Carried), "{statuses:?}");
        assert_eq!(statuses.last(), Some(&TrackStatus::Tracked), "{statuses:?}");
    }

    #[test]
    fn motion_is_distance_and_angle() {
        let a = Isometry3::translation(0.1, 0.0, 0.0);
        let b = Isometry3::new(Vector3::new(0.1, 0.3, 0.4), Vector3::new(0.0, 0.5, 0.0));
        let (m, r) = motion(&a, &b);
        assert!((m - 0.5).abs() < 1e-12 && (r - 0.5).abs() < 1e-12);
    }
}
