//! The simulated cell (`cordvip.v1.SimulatedCell`, served by
//! `cordvip-sim serve`) as the agent's arm, hand, camera and object-pose
//! source, over one gRPC address.
//!
//! The traits are blocking and are called from the servo thread and the
//! blocking pool, so each device owns a current-thread tokio runtime and
//! its own channel: a call blocks on that runtime only, whatever runtime
//! (if any) the caller is part of. The sim takes whole 22-vectors, so the
//! arm and the hand share the last target and each sends both halves. One
//! `Capture` call yields the depth frame and the ground-truth poses of the
//! same instant; the pose source hands out the poses of the latest capture.

use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use cordvip_proto::JOINT_COUNT;
use cordvip_proto::convert::decode_joint_positions;
use cordvip_proto::v1;
use cordvip_proto::v1::simulated_cell_client::SimulatedCellClient;
use tonic::transport::{Channel, Endpoint};

use super::{
    ARM_JOINTS, Arm, Camera, DriverError, DriverSafety, Drivers, HAND_JOINTS, Hand, JointReading,
    JointVector, ObjectPoseSource, split_joints,
};
use crate::config::SimPoses as SimPoseSource;
use crate::safety::SafetyLimits;

/// One device's connection: its own runtime and channel.
struct SimLink {
    /// Always `Some` until dropped.
    runtime: Option<tokio::runtime::Runtime>,
    client: SimulatedCellClient<Channel>,
    device: &'static str,
}

impl Drop for SimLink {
    fn drop(&mut self) {
        // A runtime dropped the ordinary way blocks, which panics when the
        // last owner is a task of another runtime (the session's camera).
        if let Some(runtime) = self.runtime.take() {
            runtime.shutdown_background();
        }
    }
}

impl SimLink {
    fn connect(url: &str, timeout: Duration, device: &'static str) -> Result<Self, DriverError> {
        let fail =
            |reason: String| DriverError::new(device, format!("simulated cell {url}: {reason}"));
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(|e| fail(format!("cannot start a runtime: {e}")))?;
        let endpoint = Endpoint::from_shared(url.to_owned())
            .map_err(|e| fail(format!("not a URL: {e}")))?
            .connect_timeout(timeout)
            .timeout(timeout)
            .tcp_nodelay(true);
        let channel = runtime
            .block_on(endpoint.connect())
            .map_err(|e| fail(format!("cannot connect: {e}")))?;
        let client = SimulatedCellClient::new(channel)
            .max_decoding_message_size(cordvip_rpc::DEFAULT_MAX_MESSAGE_BYTES);
        Ok(Self {
            runtime: Some(runtime),
            client,
            device,
        })
    }

    fn call<T, F>(
        &mut self,
        name: &str,
        call: impl FnOnce(SimulatedCellClient<Channel>) -> F,
    ) -> Result<T, DriverError>
    where
        F: std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
    {
        let runtime = self
            .runtime
            .as_ref()
            .ok_or_else(|| DriverError::new(self.device, "connection closed"))?;
        runtime
            .block_on(call(self.client.clone()))
            .map(tonic::Response::into_inner)
            .map_err(|status| {
                DriverError::new(
                    self.device,
                    format!(
                        "SimulatedCell.{name}: {}: {}",
                        status.code(),
                        status.message()
                    ),
                )
            })
    }

    fn read(&mut self) -> Result<(JointVector, JointVector), DriverError> {
        let reply = self.call("ReadJoints", |mut c| async move {
            c.read_joints(v1::ReadJointsRequest {}).await
        })?;
        let device = self.device;
        let positions =
            decode_joint_positions("ReadJointsReply.joint_state", reply.joint_state.as_ref())
                .map_err(|e| DriverError::new(device, e.to_string()))?;
        let velocities = reply
            .joint_state
            .map(|s| s.velocity_rad_per_sec)
            .and_then(|v| <[f64; JOINT_COUNT]>::try_from(v).ok())
            .unwrap_or([0.0; JOINT_COUNT]);
        Ok((positions, velocities))
    }

    fn command(&mut self, target: JointVector) -> Result<(), DriverError> {
        self.call("CommandJoints", |mut c| async move {
            c.command_joints(v1::CommandJointsRequest {
                target_rad: target.to_vec(),
            })
            .await
        })
        .map(|_| ())
    }
}

/// What Reset told the agent about the episode it started.
#[derive(Debug, Clone)]
pub struct SimEpisode {
    pub description: v1::CellDescription,
    /// The task the cell was reset to.
    pub task: String,
    pub reset: v1::ResetCellReply,
}

/// Connects to the simulated cell at `url`, checks its joint limits
/// against the agent's, resets it to `task` (its first task when `None`)
/// with `seed`, and returns its drivers.
pub fn connect(
    url: &str,
    task: Option<&str>,
    seed: u64,
    pose_source: SimPoseSource,
    limits: &SafetyLimits,
    timeout: Duration,
) -> Result<(Drivers, SimEpisode), DriverError> {
    let mut control = SimLink::connect(url, timeout, "simulated cell")?;
    let description = control.call("Describe", |mut c| async move {
        c.describe(v1::DescribeCellRequest {}).await
    })?;
    check_limits(&description, limits)?;
    let task = match task {
        Some(task) => task.to_owned(),
        None => description
            .tasks
            .first()
            .map(|t| t.name.clone())
            .ok_or_else(|| DriverError::new("simulated cell", "Describe lists no tasks"))?,
    };
    let reset_task = task.clone();
    let reset = control.call("Reset", |mut c| async move {
        c.reset(v1::ResetCellRequest {
            task: reset_task,
            seed,
            camera_in_base: None,
        })
        .await
    })?;
    let start = decode_joint_positions("ResetCellReply.joint_state", reset.joint_state.as_ref())
        .map_err(|e| DriverError::new("simulated cell", e.to_string()))?;
    let target = Arc::new(Mutex::new(start));
    let poses = Arc::new(Mutex::new(reset.initial_poses.clone()));
    let drivers = Drivers {
        arm: Box::new(SimArm {
            link: SimLink::connect(url, timeout, "arm")?,
            target: Arc::clone(&target),
            limits: limits.clone(),
        }),
        hand: Box::new(SimHand {
            link: SimLink::connect(url, timeout, "hand")?,
            target,
            limits: limits.clone(),
        }),
        camera: Some(Box::new(SimCamera {
            link: SimLink::connect(url, timeout, "camera")?,
            poses: Arc::clone(&poses),
        })),
        object_poses: Some(Box::new(SimPoses {
            poses,
            source: pose_source,
            captures: 0,
        })),
    };
    Ok((
        drivers,
        SimEpisode {
            description,
            task,
            reset,
        },
    ))
}

/// The sim refuses targets outside its own limits; the agent clamps to
/// the URDF's. A sim range narrower than the agent's would turn a safe
/// command into a refused one, so it is caught here, at start.
fn check_limits(
    description: &v1::CellDescription,
    limits: &SafetyLimits,
) -> Result<(), DriverError> {
    let fail =
        |reason: String| DriverError::new("simulated cell", format!("joint limits: {reason}"));
    if description.lower_limit_rad.len() != JOINT_COUNT
        || description.upper_limit_rad.len() != JOINT_COUNT
    {
        return Err(fail(format!(
            "Describe gives {} lower and {} upper limits, expected {JOINT_COUNT}",
            description.lower_limit_rad.len(),
            description.upper_limit_rad.len()
        )));
    }
    const TOLERANCE_RAD: f64 = 1e-6;
    for j in 0..JOINT_COUNT {
        let (sim_lo, sim_hi) = (
            description.lower_limit_rad[j],
            description.upper_limit_rad[j],
        );
        if sim_lo > limits.lower_rad[j] + TOLERANCE_RAD
            || sim_hi < limits.upper_rad[j] - TOLERANCE_RAD
        {
            let name = description.joint_names.get(j).map_or("?", String::as_str);
            return Err(fail(format!(
                "joint {j} ({name}): the sim allows [{sim_lo}, {sim_hi}], the agent's URDF [{}, {}]",
                limits.lower_rad[j], limits.upper_rad[j]
            )));
        }
    }
    Ok(())
}

fn lock<'a, T>(mutex: &'a Mutex<T>, device: &str) -> Result<MutexGuard<'a, T>, DriverError> {
    mutex
        .lock()
        .map_err(|_| DriverError::new(device, "shared state lock poisoned"))
}

// A hold commands where the joints are. The physics lets a joint pressed
// against its stop read a little past it, and the cell refuses a target
// outside its limits, so a hold goes to the measured position clamped into
// the agent's limits (inside the cell's, checked at connect).
struct SimArm {
    link: SimLink,
    target: Arc<Mutex<JointVector>>,
    limits: SafetyLimits,
}

struct SimHand {
    link: SimLink,
    target: Arc<Mutex<JointVector>>,
    limits: SafetyLimits,
}

impl Arm for SimArm {
    fn read(&mut self) -> Result<JointReading<ARM_JOINTS>, DriverError> {
        let (position, velocity) = self.link.read()?;
        let (_, arm_position) = split_joints(&position);
        let (_, arm_velocity) = split_joints(&velocity);
        Ok(JointReading {
            position_rad: arm_position,
            velocity_rad_per_sec: arm_velocity,
            safety: DriverSafety::Normal,
        })
    }

    fn command(&mut self, target_rad: &[f64; ARM_JOINTS]) -> Result<(), DriverError> {
        let target = {
            let mut shared = lock(&self.target, "arm")?;
            shared[HAND_JOINTS..].copy_from_slice(target_rad);
            *shared
        };
        self.link.command(target)
    }

    fn hold(&mut self) -> Result<(), DriverError> {
        let position = self.limits.clamp_position(&self.link.read()?.0);
        let target = {
            let mut shared = lock(&self.target, "arm")?;
            shared[HAND_JOINTS..].copy_from_slice(&position[HAND_JOINTS..]);
            *shared
        };
        self.link.command(target)
    }
}

impl Hand for SimHand {
    fn read(&mut self) -> Result<JointReading<HAND_JOINTS>, DriverError> {
        let (position, velocity) = self.link.read()?;
        let (hand_position, _) = split_joints(&position);
        let (hand_velocity, _) = split_joints(&velocity);
        Ok(JointReading {
            position_rad: hand_position,
            velocity_rad_per_sec: hand_velocity,
            safety: DriverSafety::Normal,
        })
    }

    fn command(&mut self, target_rad: &[f64; HAND_JOINTS]) -> Result<(), DriverError> {
        let target = {
            let mut shared = lock(&self.target, "hand")?;
            shared[..HAND_JOINTS].copy_from_slice(target_rad);
            *shared
        };
        self.link.command(target)
    }

    fn hold(&mut self) -> Result<(), DriverError> {
        let position = self.limits.clamp_position(&self.link.read()?.0);
        let target = {
            let mut shared = lock(&self.target, "hand")?;
            shared[..HAND_JOINTS].copy_from_slice(&position[..HAND_JOINTS]);
            *shared
        };
        self.link.command(target)
    }
}

struct SimCamera {
    link: SimLink,
    poses: Arc<Mutex<Vec<v1::ObjectPose>>>,
}

impl Camera for SimCamera {
    fn capture(&mut self) -> Result<v1::RgbdFrame, DriverError> {
        let reply = self.link.call("Capture", |mut c| async move {
            c.capture(v1::CaptureRequest { with_color: false }).await
        })?;
        *lock(&self.poses, "camera")? = reply.object_poses;
        reply
            .frame
            .ok_or_else(|| DriverError::new("camera", "SimulatedCell.Capture returned no frame"))
    }
}

struct SimPoses {
    poses: Arc<Mutex<Vec<v1::ObjectPose>>>,
    source: SimPoseSource,
    captures: u64,
}

impl ObjectPoseSource for SimPoses {
    fn object_poses(&mut self) -> Result<Vec<v1::ObjectPose>, DriverError> {
        self.captures += 1;
        match self.source {
            SimPoseSource::Tracked if self.captures > 1 => Ok(Vec::new()),
            _ => Ok(lock(&self.poses, "objects")?.clone()),
        }
    }
}

#[cfg(test)]
mod tests {
    use cordvip_geometry::hand_cloud::BUILTIN_JOINT_LAYOUT;

    use super::*;

    #[test]
    fn tracked_poses_are_given_once_to_start_the_tracks() {
        let pose = v1::ObjectPose {
            object_id: "toy".into(),
            ..Default::default()
        };
        let shared = Arc::new(Mutex::new(vec![pose]));
        let mut tracked = SimPoses {
            poses: Arc::clone(&shared),
            source: SimPoseSource::Tracked,
            captures: 0,
        };
        assert_eq!(tracked.object_poses().unwrap().len(), 1);
        assert!(tracked.object_poses().unwrap().is_empty());
        let mut ground_truth = SimPoses {
            poses: shared,
            source: SimPoseSource::GroundTruth,
            captures: 0,
        };
        for _ in 0..3 {
            assert_eq!(ground_truth.object_poses().unwrap().len(), 1);
        }
    }

    #[test]
    fn a_sim_narrower_than_the_urdf_is_refused_at_start() {
        let limits = SafetyLimits::load(None, &BUILTIN_JOINT_LAYOUT, 1.0).unwrap();
        let mut description = v1::CellDescription {
            joint_names: BUILTIN_JOINT_LAYOUT
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
            lower_limit_rad: limits.lower_rad.to_vec(),
            upper_limit_rad: limits.upper_rad.to_vec(),
            ..Default::default()
        };
        check_limits(&description, &limits).unwrap();
        description.upper_limit_rad[18] = 3.0;
        let err = check_limits(&description, &limits).unwrap_err();
        assert!(err.to_string().contains("elbow"), "{err}");
        description.lower_limit_rad.pop();
        assert!(check_limits(&description, &limits).is_err());
    }
}
