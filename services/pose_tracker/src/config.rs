//! The pose tracker's one config type. Every field is a flag with an
//! environment variable (`CORDVIP_POSE_TRACKER_*`) and a documented default;
//! `cordvip serve pose-tracker --help` prints them.

use std::path::PathBuf;

use cordvip_geometry::{hand_cloud, point_to_plane_icp};
use cordvip_rpc::ServerArgs;
use cordvip_telemetry::TelemetryArgs;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

/// Surface samples per registered model (with normals); the visible half
/// of them is matched against the depth points.
pub const DEFAULT_MODEL_POINTS: usize = 2048;
/// Depth points per object and frame that reach ICP (a regular subsample
/// of the crop): the main cost/accuracy knob.
pub const DEFAULT_MAX_SCENE_POINTS: usize = 600;
/// Added to the model's bounding radius around the predicted pose when
/// cropping the depth: the prediction error it tolerates.
pub const DEFAULT_CROP_MARGIN_M: f64 = 0.02;
/// ICP iteration cap per frame.
pub const DEFAULT_MAX_ITERATIONS: usize = point_to_plane_icp::DEFAULT_MAX_ITERATIONS;
/// First ICP correspondence gate.
pub const DEFAULT_MAX_CORRESPONDENCE_M: f64 = point_to_plane_icp::DEFAULT_MAX_CORRESPONDENCE_M;
/// First ICP gate while the object is being tracked frame to frame (the
/// prediction is then close): small, so that a hand against the object
/// cannot pull the fit onto itself.
pub const DEFAULT_TRACKING_CORRESPONDENCE_M: f64 = 0.015;
/// Final ICP gate, and the distance that makes a depth point an inlier.
pub const DEFAULT_INLIER_DISTANCE_M: f64 = point_to_plane_icp::DEFAULT_INLIER_DISTANCE_M;
/// Below this share of inliers among the cropped points the fit is poor
/// and the last good pose is held. The crop also holds the table and the
/// hand, so a good unoccluded fit scores about 0.5–0.9, not 1.
pub const DEFAULT_MIN_INLIER_RATIO: f64 = 0.25;
/// Fewer inliers than this cannot pin six degrees of freedom against
/// noise: held.
pub const DEFAULT_MIN_INLIERS: usize = 40;
/// Inlier RMS point-to-plane residual above this is a poor fit: held.
pub const DEFAULT_MAX_RESIDUAL_M: f64 = 0.003;
/// Above this share of the model's camera-facing surface with the camera
/// seeing farther through it (free-space violations), the fit is wrong
/// (settled on clutter beside the object) and the last good pose is held.
pub const DEFAULT_MAX_SEE_THROUGH: f64 = 0.15;
/// Fastest plausible object speed; a refined pose implying more is
/// flagged as a jump and not accepted.
pub const DEFAULT_MAX_SPEED_M_PER_SEC: f64 = 1.0;
/// Fastest plausible object rotation rate (about 170°/s).
pub const DEFAULT_MAX_ANGULAR_SPEED_RAD_PER_SEC: f64 = 3.0;
/// How far the first refinement after a (re)initialisation may move from
/// the given pose: the error a client's or an estimator's pose may have.
pub const DEFAULT_INIT_TOLERANCE_M: f64 = 0.04;
/// See [`DEFAULT_INIT_TOLERANCE_M`] (about 29°).
pub const DEFAULT_INIT_TOLERANCE_RAD: f64 = 0.5;
/// Sessions held at once; more get RESOURCE_EXHAUSTED unless an idle one
/// can be evicted.
pub const DEFAULT_MAX_SESSIONS: usize = 64;
/// Objects tracked per session.
pub const DEFAULT_MAX_TRACKS_PER_SESSION: usize = 16;
/// Registered object models.
pub const DEFAULT_MAX_OBJECTS: usize = 256;
/// A session untouched for this long may be evicted to make room for a
/// new one (a client that died without EndTrack).
pub const DEFAULT_SESSION_IDLE_SECS: u64 = 600;
/// Seed of the model surface sampling.
pub const DEFAULT_SEED: u64 = 0;
pub const DEFAULT_HAND_SAMPLES: usize = 2048;
pub const DEFAULT_HAND_CLEARANCE_M: f64 = 0.008;
pub const DEFAULT_HAND_CONTACT_M: f64 = 0.01;
pub const DEFAULT_MIN_HAND_CONTACTS: usize = 20;
pub const DEFAULT_MAX_GRIP_BALANCE: f64 = 0.6;

/// How a track predicts the next pose before refining it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Prediction {
    /// Extrapolate the last two tracked poses at constant velocity.
    ConstantVelocity,
    /// Start from the last good pose.
    LastPose,
}

/// Configuration of the pose tracker service.
#[derive(Debug, Clone, clap::Args)]
pub struct PoseTrackerConfig {
    #[command(flatten)]
    pub server: ServerArgs,
    #[command(flatten)]
    pub telemetry: TelemetryArgs,
    /// Surface samples per registered model.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MODEL_POINTS", default_value_t = DEFAULT_MODEL_POINTS)]
    pub model_points: usize,
    /// Depth points per object and frame that reach ICP.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_SCENE_POINTS", default_value_t = DEFAULT_MAX_SCENE_POINTS)]
    pub max_scene_points: usize,
    /// Margin beyond the model's bounding radius of the depth crop, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_CROP_MARGIN_M", default_value_t = DEFAULT_CROP_MARGIN_M)]
    pub crop_margin_m: f64,
    /// ICP iteration cap per frame.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_ITERATIONS", default_value_t = DEFAULT_MAX_ITERATIONS)]
    pub max_iterations: usize,
    /// First ICP correspondence gate after a given pose or a hold, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_CORRESPONDENCE_M", default_value_t = DEFAULT_MAX_CORRESPONDENCE_M)]
    pub max_correspondence_m: f64,
    /// First ICP correspondence gate while tracking frame to frame, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_TRACKING_CORRESPONDENCE_M", default_value_t = DEFAULT_TRACKING_CORRESPONDENCE_M)]
    pub tracking_correspondence_m: f64,
    /// Final ICP gate and inlier distance, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_INLIER_DISTANCE_M", default_value_t = DEFAULT_INLIER_DISTANCE_M)]
    pub inlier_distance_m: f64,
    /// Least inlier share of the cropped points for a fit to be accepted.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MIN_INLIER_RATIO", default_value_t = DEFAULT_MIN_INLIER_RATIO)]
    pub min_inlier_ratio: f64,
    /// Least inliers for a fit to be accepted.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MIN_INLIERS", default_value_t = DEFAULT_MIN_INLIERS)]
    pub min_inliers: usize,
    /// Largest inlier RMS residual of an accepted fit, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_RESIDUAL_M", default_value_t = DEFAULT_MAX_RESIDUAL_M)]
    pub max_residual_m: f64,
    /// Largest share of the facing model surface the camera may see
    /// through for a fit to be accepted.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_SEE_THROUGH", default_value_t = DEFAULT_MAX_SEE_THROUGH)]
    pub max_see_through: f64,
    /// Velocity bound, m/s: faster refined motion is flagged JUMP_FLAGGED.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_SPEED_M_PER_SEC", default_value_t = DEFAULT_MAX_SPEED_M_PER_SEC)]
    pub max_speed_m_per_sec: f64,
    /// Angular velocity bound, rad/s.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_ANGULAR_SPEED_RAD_PER_SEC", default_value_t = DEFAULT_MAX_ANGULAR_SPEED_RAD_PER_SEC)]
    pub max_angular_speed_rad_per_sec: f64,
    /// Translation the first refinement after a given pose may add, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_INIT_TOLERANCE_M", default_value_t = DEFAULT_INIT_TOLERANCE_M)]
    pub init_tolerance_m: f64,
    /// Rotation the first refinement after a given pose may add, radians.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_INIT_TOLERANCE_RAD", default_value_t = DEFAULT_INIT_TOLERANCE_RAD)]
    pub init_tolerance_rad: f64,
    /// How each frame's starting pose is predicted.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_PREDICTION", value_enum, default_value_t = Prediction::ConstantVelocity)]
    pub prediction: Prediction,
    /// Sessions held at once.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_SESSIONS", default_value_t = DEFAULT_MAX_SESSIONS)]
    pub max_sessions: usize,
    /// Objects tracked per session.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_TRACKS_PER_SESSION", default_value_t = DEFAULT_MAX_TRACKS_PER_SESSION)]
    pub max_tracks_per_session: usize,
    /// Registered object models.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_OBJECTS", default_value_t = DEFAULT_MAX_OBJECTS)]
    pub max_objects: usize,
    /// Idle time after which a session may be evicted for a new one, s.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_SESSION_IDLE_SECS", default_value_t = DEFAULT_SESSION_IDLE_SECS)]
    pub session_idle_secs: u64,
    /// Seed of the model surface sampling.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_SEED", default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Object models to register at start: ID=FILE (OBJ, STL, PLY, metres);
    /// repeatable.
    #[arg(long = "object", value_name = "ID=FILE", value_parser = parse_named_path)]
    pub objects: Vec<(String, PathBuf)>,
    /// Pose a StartTrack without `initial_object_in_base` uses for an
    /// object: ID=x,y,z,qw,qx,qy,qz (the centred model frame in the base
    /// frame, metres, unit quaternion); repeatable.
    #[arg(long = "initial-pose", value_name = "ID=X,Y,Z,QW,QX,QY,QZ", value_parser = parse_initial_pose)]
    pub initial_poses: Vec<(String, Isometry3<f64>)>,
    /// URDF of the robot whose hand handles the objects, used when a Track
    /// request carries joints. Default: the built-in UR5 + right LEAP Hand
    /// (the point-cloud service's).
    #[arg(long, env = "CORDVIP_POSE_TRACKER_URDF", value_name = "PATH")]
    pub urdf: Option<PathBuf>,
    /// Root for `package://NAME/...` mesh paths, as NAME=DIR; repeatable.
    #[arg(long = "package-dir", value_name = "NAME=DIR", value_parser = parse_named_path)]
    pub package_dirs: Vec<(String, PathBuf)>,
    /// The link whose subtree is the hand; a held object moves with it.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_HAND_ROOT_LINK", default_value = hand_cloud::DEFAULT_HAND_ROOT_LINK)]
    pub hand_root_link: String,
    /// The 22 URDF joint names in joint-vector order, comma-separated.
    /// Default: the built-in robot's.
    #[arg(
        long,
        env = "CORDVIP_POSE_TRACKER_JOINT_NAMES",
        value_delimiter = ',',
        value_name = "NAMES"
    )]
    pub joint_names: Vec<String>,
    /// Samples of the hand's surface per frame; their spacing (about 5 mm
    /// at the default on the LEAP Hand) should stay under the clearance.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_HAND_SAMPLES", default_value_t = DEFAULT_HAND_SAMPLES)]
    pub hand_samples: usize,
    /// Depth points this close to the hand's surface are the hand's and
    /// are left out of every fit, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_HAND_CLEARANCE_M", default_value_t = DEFAULT_HAND_CLEARANCE_M)]
    pub hand_clearance_m: f64,
    /// A model sample this close to the hand's surface touches it, metres.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_HAND_CONTACT_M", default_value_t = DEFAULT_HAND_CONTACT_M)]
    pub hand_contact_m: f64,
    /// Touching model samples (of --model-points) from which the hand may
    /// grip an object: a gripped object whose fit fails moves with the
    /// palm (CARRIED).
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MIN_HAND_CONTACTS", default_value_t = DEFAULT_MIN_HAND_CONTACTS)]
    pub min_hand_contacts: usize,
    /// Largest length of the touching samples' mean outward normal for a
    /// grip, 0..1: a hand that touches one face only (1) rests on or
    /// pushes the object; one that touches opposite faces (near 0) grips
    /// it.
    #[arg(long, env = "CORDVIP_POSE_TRACKER_MAX_GRIP_BALANCE", default_value_t = DEFAULT_MAX_GRIP_BALANCE)]
    pub max_grip_balance: f64,
}

fn parse_named_path(value: &str) -> Result<(String, PathBuf), String> {
    match value.split_once('=') {
        Some((id, path)) if !id.is_empty() && !path.is_empty() => {
            Ok((id.to_owned(), PathBuf::from(path)))
        }
        _ => Err(format!("expected NAME=PATH, got {value:?}")),
    }
}

fn parse_initial_pose(value: &str) -> Result<(String, Isometry3<f64>), String> {
    let usage = || format!("expected ID=x,y,z,qw,qx,qy,qz, got {value:?}");
    let (id, numbers) = value
        .split_once('=')
        .filter(|(id, _)| !id.is_empty())
        .ok_or_else(usage)?;
    let numbers: Vec<f64> = numbers
        .split(',')
        .map(|n| n.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("{}: {e}", usage()))?;
    let [x, y, z, qw, qx, qy, qz] = numbers.as_slice() else {
        return Err(usage());
    };
    if numbers.iter().any(|v| !v.is_finite()) {
        return Err(format!("{}: every number must be finite", usage()));
    }
    let quaternion = Quaternion::new(*qw, *qx, *qy, *qz);
    let norm = quaternion.norm();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(format!("{}: quaternion norm is {norm}, not 1", usage()));
    }
    Ok((
        id.to_owned(),
        Isometry3::from_parts(
            Translation3::new(*x, *y, *z),
            UnitQuaternion::from_quaternion(quaternion),
        ),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initial_poses_parse_or_say_why_not() {
        let (id, pose) = parse_initial_pose("cup=0.1,-0.5,0.05,1,0,0,0").unwrap();
        assert_eq!(id, "cup");
        assert_eq!(pose, Isometry3::translation(0.1, -0.5, 0.05));
        for bad in [
            "cup=0.1,0,0",
            "=0,0,0,1,0,0,0",
            "cup=0,0,0,2,0,0,0",
            "cup=0,0,x,1,0,0,0",
            "cup=0,0,NaN,1,0,0,0",
        ] {
            assert!(parse_initial_pose(bad).is_err(), "{bad}");
        }
        assert!(parse_named_path("cup=a.obj").is_ok());
        assert!(parse_named_path("cup").is_err());
    }
}
