//! The tracker's state on decoded values: the object registry and the
//! sessions, each holding one [`Track`] per object. Bounded everywhere
//! (objects, sessions, tracks per session) so that no client can grow the
//! memory without limit; a session idle past the configured time is
//! evicted when a new one needs its room.
//!
//! Locking: the registry and the session map are held only to look up or
//! insert; a session's own lock is held while its frame is refined, so
//! sessions run in parallel and one session's calls run in order.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, PoisonError, RwLock};
use std::time::{Duration, Instant, SystemTime};

use cordvip_geometry::hand_cloud::{HandCloudConfig, HandCloudGenerator};
use cordvip_geometry::hand_surface::HandSurface;
use cordvip_geometry::mesh::MeshOrPoints;
use cordvip_geometry::object_cloud::ObjectModel;
use cordvip_geometry::robot_description::{LoadOptions, RobotModel};
use cordvip_geometry::scene_cloud::PixelWindow;
use nalgebra::{Isometry3, Vector3};

use cordvip_telemetry::{Metrics, StageTimer};

use crate::config::PoseTrackerConfig;
use crate::error::EngineError;
use crate::tracker::{DepthFrame, PoseEstimate, Track, TrackedModel, TrackerSettings};

/// What registering a model reports.
#[derive(Debug, Clone, PartialEq)]
pub struct RegisteredObjectInfo {
    /// Surface samples the tracker matches against.
    pub model_points: usize,
    /// The centred model frame's origin in the source file's frame, m: a
    /// pose of the file's frame (what FoundationPose reports) becomes a
    /// pose of the centred frame by `base_from_source * translation(this)`.
    pub source_from_centre_m: Vector3<f64>,
    pub bounding_radius_m: f64,
}

/// An external estimator's pose for one object.
#[derive(Debug, Clone, PartialEq)]
pub struct ExternalPose {
    pub session_id: String,
    pub object_id: String,
    pub object_in_base: Isometry3<f64>,
    pub time: SystemTime,
}

#[derive(Debug)]
struct Session {
    tracks: BTreeMap<String, Track>,
    last_frame_time: Option<SystemTime>,
    last_used: Instant,
}

impl Session {
    fn new() -> Self {
        Session {
            tracks: BTreeMap::new(),
            last_frame_time: None,
            last_used: Instant::now(),
        }
    }
}

type SharedSession = Arc<Mutex<Session>>;

pub struct PoseTrackerEngine {
    settings: TrackerSettings,
    /// The robot's hand, posed by a Track request's joints; its
    /// `num_points` are the hand surface's samples.
    hand: HandCloudGenerator,
    model_points: usize,
    seed: u64,
    max_objects: usize,
    max_sessions: usize,
    max_tracks_per_session: usize,
    session_idle: Duration,
    initial_poses: HashMap<String, Isometry3<f64>>,
    objects: RwLock<HashMap<String, Arc<TrackedModel>>>,
    sessions: Mutex<HashMap<String, SharedSession>>,
    metrics: Option<Metrics>,
}

fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    // A panic while holding a lock cannot leave a track half-written in a
    // way later frames would misread (each step replaces whole values), so
    // a poisoned lock is used as it is rather than failing every call.
    mutex.lock().unwrap_or_else(PoisonError::into_inner)
}

impl PoseTrackerEngine {
    /// Checks the config and registers its `--object` models.
    pub fn new(config: &PoseTrackerConfig) -> Result<Self, EngineError> {
        let settings = TrackerSettings::from_config(config)?;
        for (flag, value) in [
            ("--model-points", config.model_points),
            ("--max-objects", config.max_objects),
            ("--max-sessions", config.max_sessions),
            ("--max-tracks-per-session", config.max_tracks_per_session),
            ("--hand-samples", config.hand_samples),
        ] {
            if value == 0 {
                return Err(EngineError::Setup(format!("{flag} must be at least 1")));
            }
        }
        let robot = RobotModel::from_urdf_file_or_builtin(
            config.urdf.as_deref(),
            &LoadOptions {
                package_roots: config.package_dirs.clone(),
                ..LoadOptions::default()
            },
        )
        .map_err(|e| EngineError::Setup(format!("robot description: {e}")))?;
        let hand_config = HandCloudConfig {
            hand_root_link: config.hand_root_link.clone(),
            num_points: config.hand_samples,
            seed: config.seed,
            ..HandCloudConfig::default()
        }
        .with_joint_names(&config.joint_names)
        .map_err(|e| EngineError::Setup(format!("--joint-names: {e}")))?;
        let hand = HandCloudGenerator::new(robot, hand_config)
            .map_err(|e| EngineError::Setup(format!("hand: {e}")))?;
        let engine = PoseTrackerEngine {
            settings,
            hand,
            model_points: config.model_points,
            seed: config.seed,
            max_objects: config.max_objects,
            max_sessions: config.max_sessions,
            max_tracks_per_session: config.max_tracks_per_session,
            session_idle: Duration::from_secs(config.session_idle_secs),
            initial_poses: config.initial_poses.iter().cloned().collect(),
            objects: RwLock::new(HashMap::new()),
            sessions: Mutex::new(HashMap::new()),
            metrics: None,
        };
        for (object_id, path) in &config.objects {
            let geometry = MeshOrPoints::from_file(path, &Vector3::new(1.0, 1.0, 1.0))
                .map_err(|e| EngineError::Setup(format!("--object {object_id}: {e}")))?;
            engine.register_object(object_id, geometry, "--object")?;
        }
        Ok(engine)
    }

    /// Times each stage (register_object, track) in `metrics` from now
    /// on.
    pub fn with_metrics(mut self, metrics: Metrics) -> Self {
        self.metrics = Some(metrics);
        self
    }

    fn time(&self, stage: &str) -> Option<StageTimer> {
        self.metrics.as_ref().map(|m| m.stage(stage))
    }

    /// Registers (or replaces) a model. Tracks already running keep the
    /// model they started with until they are restarted.
    pub fn register_object(
        &self,
        object_id: &str,
        geometry: MeshOrPoints,
        field: &str,
    ) -> Result<RegisteredObjectInfo, EngineError> {
        let _span = tracing::info_span!("register_object", object_id).entered();
        let _timer = self.time("register_object");
        if object_id.is_empty() {
            return Err(EngineError::field(format!("{field}.object_id"), "is empty"));
        }
        let model =
            ObjectModel::from_geometry(geometry).map_err(|e| EngineError::geometry(field, e))?;
        let tracked = TrackedModel::new(model, self.model_points, self.seed)
            .map_err(|e| EngineError::geometry(field, e))?;
        let info = RegisteredObjectInfo {
            model_points: tracked.cloud.len(),
            source_from_centre_m: tracked.model.source_from_centre().translation.vector,
            bounding_radius_m: tracked.bounding_radius_m,
        };
        let mut objects = self.objects.write().unwrap_or_else(PoisonError::into_inner);
        if !objects.contains_key(object_id) && objects.len() >= self.max_objects {
            return Err(EngineError::Capacity(format!(
                "{} objects are registered, the most this service holds (--max-objects)",
                objects.len()
            )));
        }
        objects.insert(object_id.to_owned(), Arc::new(tracked));
        Ok(info)
    }

    fn object(&self, object_id: &str) -> Result<Arc<TrackedModel>, EngineError> {
        self.objects
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .get(object_id)
            .cloned()
            .ok_or_else(|| EngineError::UnknownObject(object_id.to_owned()))
    }

    fn existing_session(&self, session_id: &str) -> Result<SharedSession, EngineError> {
        lock(&self.sessions)
            .get(session_id)
            .cloned()
            .ok_or_else(|| EngineError::UnknownSession(session_id.to_owned()))
    }

    /// The session, created when absent; at the cap, the session idle the
    /// longest (past the idle time) is evicted first.
    fn session_or_new(&self, session_id: &str, field: &str) -> Result<SharedSession, EngineError> {
        if session_id.is_empty() {
            return Err(EngineError::field(
                format!("{field}.session_id"),
                "is empty",
            ));
        }
        let mut sessions = lock(&self.sessions);
        if let Some(session) = sessions.get(session_id) {
            return Ok(session.clone());
        }
        if sessions.len() >= self.max_sessions {
            // A session busy with a frame cannot be locked and is not idle.
            let idlest = sessions
                .iter()
                .filter_map(|(id, s)| s.try_lock().ok().map(|s| (id.clone(), s.last_used)))
                .filter(|(_, used)| used.elapsed() >= self.session_idle)
                .min_by_key(|(_, used)| *used)
                .map(|(id, _)| id);
            match idlest {
                Some(id) => {
                    tracing::info!(session = %id, "evicting an idle session for a new one");
                    sessions.remove(&id);
                }
                None => {
                    return Err(EngineError::Capacity(format!(
                        "{} sessions are open, the most this service holds (--max-sessions); \
                         end one with EndTrack",
                        sessions.len()
                    )));
                }
            }
        }
        let session = Arc::new(Mutex::new(Session::new()));
        sessions.insert(session_id.to_owned(), session.clone());
        Ok(session)
    }

    fn check_track_room(&self, session: &Session, object_id: &str) -> Result<(), EngineError> {
        if !session.tracks.contains_key(object_id)
            && session.tracks.len() >= self.max_tracks_per_session
        {
            return Err(EngineError::Capacity(format!(
                "the session tracks {} objects, the most this service allows \
                 (--max-tracks-per-session)",
                session.tracks.len()
            )));
        }
        Ok(())
    }

    /// Starts (or restarts) tracking `object_id` in `session_id` from
    /// `initial` or the object's configured initial pose.
    pub fn start_track(
        &self,
        session_id: &str,
        object_id: &str,
        initial: Option<Isometry3<f64>>,
        first_frame_box: Option<PixelWindow>,
    ) -> Result<(), EngineError> {
        let model = self.object(object_id)?;
        let object_in_base = initial
            .or_else(|| self.initial_poses.get(object_id).copied())
            .ok_or_else(|| {
                EngineError::field(
                    "StartTrackRequest.initial_object_in_base",
                    format!(
                        "is required: object {object_id:?} has no configured initial pose \
                         (--initial-pose); or push one with IngestPoses"
                    ),
                )
            })?;
        let session = self.session_or_new(session_id, "StartTrackRequest")?;
        let mut session = lock(&session);
        self.check_track_room(&session, object_id)?;
        session.last_used = Instant::now();
        session.tracks.insert(
            object_id.to_owned(),
            Track::start(object_id, model, object_in_base, first_frame_box),
        );
        Ok(())
    }

    /// Refines every track of the session against `frame`, in object-id
    /// order; `joints` (joint-vector order) place the hand in the frame.
    pub fn track(
        &self,
        session_id: &str,
        frame: &DepthFrame,
        joints: Option<&[f64]>,
    ) -> Result<Vec<PoseEstimate>, EngineError> {
        let session = self.existing_session(session_id)?;
        let mut session = lock(&session);
        let _span = tracing::info_span!("track", objects = session.tracks.len()).entered();
        let _timer = self.time("track");
        session.last_used = Instant::now();
        if let Some(last) = session.last_frame_time
            && frame.capture_time <= last
        {
            return Err(EngineError::field(
                "TrackRequest.frame.capture_time",
                format!(
                    "{:?} is not after the session's previous frame ({last:?}); frames must \
                     arrive in capture order",
                    frame.capture_time
                ),
            ));
        }
        let hand = joints
            .map(|joints| HandSurface::new(&self.hand, joints, self.hand.config().num_points))
            .transpose()
            .map_err(|e| EngineError::geometry("TrackRequest.joint_state", e))?;
        let settings = &self.settings;
        let estimates = session
            .tracks
            .iter_mut()
            .map(|(object_id, track)| {
                let _span =
                    tracing::info_span!("track_object", object_id = object_id.as_str()).entered();
                track.step(frame, hand.as_ref(), settings)
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| EngineError::geometry("TrackRequest.frame", e))?;
        session.last_frame_time = Some(frame.capture_time);
        Ok(estimates)
    }

    /// Re-initialises (or starts) a track from an external estimator.
    pub fn ingest(&self, pose: ExternalPose, field: &str) -> Result<(), EngineError> {
        let model = self.object(&pose.object_id)?;
        let session = self.session_or_new(&pose.session_id, field)?;
        let mut session = lock(&session);
        session.last_used = Instant::now();
        match session.tracks.get_mut(&pose.object_id) {
            Some(track) => track.reinitialise(pose.object_in_base, pose.time),
            None => {
                self.check_track_room(&session, &pose.object_id)?;
                let track = Track::external(&pose.object_id, model, pose.object_in_base, pose.time);
                session.tracks.insert(pose.object_id, track);
            }
        }
        Ok(())
    }

    /// Ends one track, or with `object_id` `None` the whole session; a
    /// session left without tracks is removed.
    pub fn end_track(&self, session_id: &str, object_id: Option<&str>) -> Result<(), EngineError> {
        let mut sessions = lock(&self.sessions);
        let session = sessions
            .get(session_id)
            .cloned()
            .ok_or_else(|| EngineError::UnknownSession(session_id.to_owned()))?;
        let Some(object_id) = object_id else {
            sessions.remove(session_id);
            return Ok(());
        };
        let mut state = lock(&session);
        if state.tracks.remove(object_id).is_none() {
            return Err(EngineError::UnknownTrack {
                session_id: session_id.to_owned(),
                object_id: object_id.to_owned(),
            });
        }
        if state.tracks.is_empty() {
            drop(state);
            sessions.remove(session_id);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use cordvip_geometry::mesh::PointSet;
    use nalgebra::Point3;

    fn engine(flags: &[&str]) -> Result<PoseTrackerEngine, EngineError> {
        #[derive(Parser)]
        struct Flags {
            #[command(flatten)]
            config: PoseTrackerConfig,
        }
        let args = std::iter::once("pose-tracker").chain(flags.iter().copied());
        PoseTrackerEngine::new(&Flags::try_parse_from(args).unwrap().config)
    }

    fn cube() -> MeshOrPoints {
        MeshOrPoints::Points(PointSet {
            points: (0..8)
                .map(|i| {
                    Point3::new(
                        f64::from(i & 1) * 0.05,
                        f64::from((i >> 1) & 1) * 0.05,
                        f64::from((i >> 2) & 1) * 0.05,
                    )
                })
                .collect(),
        })
    }

    #[test]
    fn idle_sessions_make_room_and_busy_limits_hold() {
        let engine = engine(&[
            "--max-sessions",
            "1",
            "--session-idle-secs",
            "0",
            "--max-tracks-per-session",
            "1",
        ])
        .unwrap();
        engine.register_object("cube", cube(), "model").unwrap();
        engine.register_object("other", cube(), "model").unwrap();
        let here = Some(Isometry3::identity());
        engine.start_track("a", "cube", here, None).unwrap();
        assert!(matches!(
            engine.start_track("a", "other", here, None),
            Err(EngineError::Capacity(_))
        ));
        // "a" has been idle for at least 0 s: "b" takes its place.
        engine.start_track("b", "cube", here, None).unwrap();
        assert!(matches!(
            engine.end_track("a", None),
            Err(EngineError::UnknownSession(_))
        ));
        let patient = self::engine(&["--max-sessions", "1"]).unwrap();
        patient.register_object("cube", cube(), "model").unwrap();
        patient.start_track("a", "cube", here, None).unwrap();
        assert!(matches!(
            patient.start_track("b", "cube", here, None),
            Err(EngineError::Capacity(_))
        ));
    }

    #[test]
    fn unusable_settings_name_their_flag() {
        for (flags, needle) in [
            (&["--min-inlier-ratio", "2"][..], "--min-inlier-ratio"),
            (&["--max-see-through", "1.5"][..], "--max-see-through"),
            (
                &["--max-speed-m-per-sec", "NaN"][..],
                "--max-speed-m-per-sec",
            ),
            (&["--max-sessions", "0"][..], "--max-sessions"),
            (&["--max-scene-points", "10"][..], "--max-scene-points"),
            (&["--inlier-distance-m", "0"][..], "inlier_distance_m"),
            (
                &["--tracking-correspondence-m", "0.001"][..],
                "max_correspondence_m",
            ),
        ] {
            match engine(flags) {
                Err(EngineError::Setup(message)) => {
                    assert!(message.contains(needle), "{flags:?}: {message}")
                }
                other => panic!("{flags:?}: {:?}", other.err()),
            }
        }
        assert!(engine(&["--object", "cup=no-such-file.obj"]).is_err());
    }
}
