//! Recording episodes in the authors' zarr layout (the one
//! `cordvip.train.dataset.zarr_store` reads):
//!
//! ```text
//! data/joint_state         (T, 22)   observed joint positions, radians
//! data/joint_action        (T, 22)   absolute targets: the joint_state 2 frames on, or commanded
//! data/object_pose         (T, 7)    x y z qw qx qy qz of the first object, when the cell knows poses
//! data/hand_point_cloud    (T, N, 3) } with a point-cloud service: its
//! data/object_point_cloud  (T, M, 3) } InteractionCloud for the episode's
//! data/contact_map         (T, M)    } T frames, called once at commit
//! meta/episode_ends        (E,)      int64, cumulative exclusive ends
//! ```
//!
//! One frame per observation. By default `joint_action[k]` follows the
//! authors' convention ([`ACTION_LOOKAHEAD_FRAMES`]): the measured joint
//! state of frame `min(k + 2, T - 1)`, not what the agent commanded; the
//! last two frames, with no frame two on, take the final state.
//! [`ActionSource::Commanded`] records the target the agent sent instead.
//!
//! An episode is buffered in memory ([`EpisodeBuffer`]) and written by
//! [`Dataset::commit`] only when complete, so a crash while recording
//! loses that episode and nothing else; how the commit itself is made
//! atomic is described in [`zarr_dataset`].

pub mod zarr_dataset;

use cordvip_proto::JOINT_COUNT;
use cordvip_proto::convert::{Tensor, encode_f32, encode_pose};
use cordvip_proto::v1;
use cordvip_proto::v1::point_cloud_service_client::PointCloudServiceClient;
use nalgebra::Isometry3;
use tonic::transport::Channel;

pub use zarr_dataset::Dataset;

use crate::drivers::JointVector;

/// Frames per InteractionCloud call: 128 frames of 1024 + 1024 points and a
/// contact map are about 3.7 MB, well inside the default message limit and
/// the service's frames-per-request cap.
pub const CLOUD_BATCH_FRAMES: usize = 128;
/// Width of `data/object_pose`: x y z qw qx qy qz.
pub const OBJECT_POSE_WIDTH: usize = 7;
/// How many frames ahead of its own frame an action's state is taken from.
/// The authors' `pkl2zarr_cordvip.py` sets the action of frame t to the
/// measured joint positions of recorded frame t + 2 (the last frame's own
/// where there is none) and never uses commanded values; the training package's
/// in-process recorder uses the same rule, as
/// `cordvip.train.dataset.synthetic.ACTION_LOOKAHEAD_FRAMES`, so datasets
/// from either recorder train alike.
pub const ACTION_LOOKAHEAD_FRAMES: usize = 2;

/// What a recorded frame's `joint_action` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ActionSource {
    /// The authors' rule: the measured joint state
    /// [`ACTION_LOOKAHEAD_FRAMES`] frames on.
    #[default]
    Measured,
    /// The target sent to the drivers at the next frame, the end of this
    /// frame's control period (the last frame: its own). A hand closed on
    /// an object measures where the object stops its fingers; sent back as
    /// targets, those joints squeeze nothing, where the commanded ones ask
    /// the fingers past the surface (in the simulated cell, measured labels
    /// replayed drop the cup that commanded ones flip: BENCHMARKS.md).
    Commanded,
}

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {reason}")]
    Dataset { path: String, reason: String },
    #[error("data/{key}: {reason}")]
    Schema { key: String, reason: String },
    #[error("episode {episode_id:?}: {reason}")]
    Episode { episode_id: String, reason: String },
    #[error("point-cloud service {call}: {status}")]
    PointCloud {
        call: &'static str,
        status: tonic::Status,
    },
    #[error("point-cloud service reply: {0}")]
    PointCloudReply(#[from] cordvip_proto::convert::FieldError),
}

/// What one observation contributes to a recording.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordedFrame {
    pub joint_state_rad: JointVector,
    /// The last target sent to the drivers when the joints were read.
    pub commanded_rad: JointVector,
    /// Ground-truth poses, when the cell knows them.
    pub object_poses: Vec<(String, Isometry3<f64>)>,
}

/// The frames of the episode being recorded. Dropping it discards them.
#[derive(Debug, Clone)]
pub struct EpisodeBuffer {
    episode_id: String,
    action_source: ActionSource,
    frames: Vec<RecordedFrame>,
}

impl EpisodeBuffer {
    pub fn new(episode_id: impl Into<String>, action_source: ActionSource) -> Self {
        Self {
            episode_id: episode_id.into(),
            action_source,
            frames: Vec::new(),
        }
    }

    pub fn push(&mut self, frame: RecordedFrame) {
        self.frames.push(frame);
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The episode's arrays, each action from the buffer's
    /// [`ActionSource`]. Every frame must carry the same objects as the
    /// first.
    pub fn into_episode(self) -> Result<Episode, RecordingError> {
        let episode_id = self.episode_id;
        let fail = |reason: String| RecordingError::Episode {
            episode_id: episode_id.clone(),
            reason,
        };
        let Some(first) = self.frames.first() else {
            return Err(fail("has no frames".to_owned()));
        };
        let object_ids: Vec<String> = first
            .object_poses
            .iter()
            .map(|(id, _)| id.clone())
            .collect();
        let frames = self.frames.len();
        let mut joint_state = Vec::with_capacity(frames * JOINT_COUNT);
        let mut joint_action = Vec::with_capacity(frames * JOINT_COUNT);
        let mut objects: Vec<ObjectTrackData> = object_ids
            .iter()
            .map(|id| ObjectTrackData {
                object_id: id.clone(),
                object_in_base: Vec::with_capacity(frames),
            })
            .collect();
        for (k, frame) in self.frames.iter().enumerate() {
            joint_state.extend(frame.joint_state_rad.iter().map(|&q| q as f32));
            let action = match self.action_source {
                ActionSource::Measured => {
                    &self.frames[(k + ACTION_LOOKAHEAD_FRAMES).min(frames - 1)].joint_state_rad
                }
                ActionSource::Commanded => &self.frames[(k + 1).min(frames - 1)].commanded_rad,
            };
            joint_action.extend(action.iter().map(|&q| q as f32));
            if frame.object_poses.len() != objects.len() {
                return Err(fail(format!(
                    "frame {k} has {} object poses, the first frame {}",
                    frame.object_poses.len(),
                    objects.len()
                )));
            }
            for track in &mut objects {
                let pose = frame
                    .object_poses
                    .iter()
                    .find(|(id, _)| *id == track.object_id)
                    .ok_or_else(|| {
                        fail(format!("frame {k} has no pose of {:?}", track.object_id))
                    })?;
                track.object_in_base.push(pose.1);
            }
        }
        Ok(Episode {
            episode_id,
            frames,
            joint_state,
            joint_action,
            objects,
            clouds: None,
        })
    }
}

/// One object's poses over an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectTrackData {
    pub object_id: String,
    pub object_in_base: Vec<Isometry3<f64>>,
}

/// Clouds and contact maps of every frame of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeClouds {
    pub hand_points_per_frame: usize,
    /// T × N × 3.
    pub hand: Vec<f32>,
    /// Empty when the episode has no objects.
    pub object_points_per_frame: usize,
    /// T × M × 3.
    pub object: Vec<f32>,
    /// T × M.
    pub contact: Vec<f32>,
    /// "fps" or "fixed", recorded in the dataset.
    pub hand_sampling_mode: String,
}

/// A complete episode, ready to commit.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub episode_id: String,
    pub frames: usize,
    /// T × 22.
    pub joint_state: Vec<f32>,
    /// T × 22.
    pub joint_action: Vec<f32>,
    pub objects: Vec<ObjectTrackData>,
    pub clouds: Option<EpisodeClouds>,
}

impl Episode {
    /// `data/object_pose` rows (the first object), if there are objects.
    pub fn object_pose_rows(&self) -> Option<Vec<f32>> {
        let track = self.objects.first()?;
        let mut rows = Vec::with_capacity(self.frames * OBJECT_POSE_WIDTH);
        for pose in &track.object_in_base {
            let t = pose.translation.vector;
            let q = pose.rotation.quaternion();
            rows.extend([t.x, t.y, t.z, q.w, q.i, q.j, q.k].map(|v| v as f32));
        }
        Some(rows)
    }

    /// Fills the clouds from a point-cloud service, [`CLOUD_BATCH_FRAMES`]
    /// frames per call: InteractionCloud with contact maps when the
    /// episode has objects (they must be registered there), HandCloud
    /// otherwise. `object_points` sizes the named objects' clouds; the
    /// others get the service's default.
    pub async fn fill_clouds(
        &mut self,
        client: &mut PointCloudServiceClient<Channel>,
        object_points: &[(String, u32)],
    ) -> Result<(), RecordingError> {
        if let Some((id, _)) = object_points
            .iter()
            .find(|(id, _)| !self.objects.iter().any(|track| track.object_id == *id))
        {
            return Err(RecordingError::Episode {
                episode_id: self.episode_id.clone(),
                reason: format!(
                    "--record-object-points names {id:?}, which this episode has no poses of"
                ),
            });
        }
        let mut clouds: Option<EpisodeClouds> = None;
        for start in (0..self.frames).step_by(CLOUD_BATCH_FRAMES) {
            let end = (start + CLOUD_BATCH_FRAMES).min(self.frames);
            let joints = encode_f32(
                &[end - start, JOINT_COUNT],
                &self.joint_state[start * JOINT_COUNT..end * JOINT_COUNT],
            );
            let batch = if self.objects.is_empty() {
                hand_batch(client, joints).await?
            } else {
                self.interaction_batch(client, joints, start..end, object_points)
                    .await?
            };
            match &mut clouds {
                None => clouds = Some(batch),
                Some(all) => {
                    if batch.hand_points_per_frame != all.hand_points_per_frame
                        || batch.object_points_per_frame != all.object_points_per_frame
                    {
                        return Err(RecordingError::Episode {
                            episode_id: self.episode_id.clone(),
                            reason: "the point-cloud service changed cloud sizes mid-episode"
                                .to_owned(),
                        });
                    }
                    all.hand.extend(batch.hand);
                    all.object.extend(batch.object);
                    all.contact.extend(batch.contact);
                }
            }
        }
        self.clouds = clouds;
        Ok(())
    }

    async fn interaction_batch(
        &self,
        client: &mut PointCloudServiceClient<Channel>,
        joints: v1::FloatArray,
        frames: std::ops::Range<usize>,
        object_points: &[(String, u32)],
    ) -> Result<EpisodeClouds, RecordingError> {
        let count = frames.len();
        let request = v1::InteractionCloudRequest {
            joint_positions: Some(joints),
            objects: self
                .objects
                .iter()
                .map(|track| v1::ObjectTrack {
                    object_id: track.object_id.clone(),
                    object_in_base: track.object_in_base[frames.clone()]
                        .iter()
                        .map(encode_pose)
                        .collect(),
                    // 0 asks for the service's default.
                    num_points: object_points
                        .iter()
                        .find(|(id, _)| *id == track.object_id)
                        .map_or(0, |(_, points)| *points),
                })
                .collect(),
            mode: v1::HandSamplingMode::Unspecified as i32,
            hand_points: 0,
            with_contact_map: true,
            contact_parameters: None,
        };
        let reply = client
            .interaction_cloud(request)
            .await
            .map_err(|status| RecordingError::PointCloud {
                call: "InteractionCloud",
                status,
            })?
            .into_inner();
        let hand = Tensor::decode_clouds(
            "InteractionCloudReply.hand_points",
            reply.hand_points.as_ref(),
        )?;
        let object = Tensor::decode_clouds(
            "InteractionCloudReply.object_points",
            reply.object_points.as_ref(),
        )?;
        let contact = Tensor::decode("InteractionCloudReply.contact", reply.contact.as_ref())?;
        check_frames("InteractionCloudReply.hand_points", &hand, count)?;
        check_frames("InteractionCloudReply.object_points", &object, count)?;
        let object_points = object.shape[1];
        if contact.shape != [count, object_points] {
            return Err(cordvip_proto::convert::FieldError::new(
                "InteractionCloudReply.contact",
                format!(
                    "expected shape [{count}, {object_points}], got {:?}",
                    contact.shape
                ),
            )
            .into());
        }
        Ok(EpisodeClouds {
            hand_points_per_frame: hand.shape[1],
            hand: hand.values,
            object_points_per_frame: object_points,
            object: object.values,
            contact: contact.values,
            hand_sampling_mode: mode_name(reply.mode),
        })
    }
}

async fn hand_batch(
    client: &mut PointCloudServiceClient<Channel>,
    joints: v1::FloatArray,
) -> Result<EpisodeClouds, RecordingError> {
    let count = joints.shape.first().copied().unwrap_or(0) as usize;
    let reply = client
        .hand_cloud(v1::HandCloudRequest {
            joint_positions: Some(joints),
            mode: v1::HandSamplingMode::Unspecified as i32,
            num_points: 0,
        })
        .await
        .map_err(|status| RecordingError::PointCloud {
            call: "HandCloud",
            status,
        })?
        .into_inner();
    let hand = Tensor::decode_clouds("HandCloudReply.points", reply.points.as_ref())?;
    check_frames("HandCloudReply.points", &hand, count)?;
    Ok(EpisodeClouds {
        hand_points_per_frame: hand.shape[1],
        hand: hand.values,
        object_points_per_frame: 0,
        object: Vec::new(),
        contact: Vec::new(),
        hand_sampling_mode: mode_name(reply.mode),
    })
}

fn check_frames(
    field: &str,
    tensor: &Tensor,
    frames: usize,
) -> Result<(), cordvip_proto::convert::FieldError> {
    if tensor.shape[0] == frames {
        Ok(())
    } else {
        Err(cordvip_proto::convert::FieldError::new(
            field,
            format!("has {} frames, {frames} were asked for", tensor.shape[0]),
        ))
    }
}

/// The dataset attribute value for a reply's sampling mode, as the
/// training package writes it.
fn mode_name(mode: i32) -> String {
    match v1::HandSamplingMode::try_from(mode) {
        Ok(v1::HandSamplingMode::Fixed) => "fixed",
        Ok(v1::HandSamplingMode::Fps) => "fps",
        _ => "unspecified",
    }
    .to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(q: f64, objects: &[&str]) -> RecordedFrame {
        RecordedFrame {
            joint_state_rad: [q; JOINT_COUNT],
            // As if each target were reached one frame later, short by 0.5.
            commanded_rad: [q + 0.5; JOINT_COUNT],
            object_poses: objects
                .iter()
                .map(|id| ((*id).to_owned(), Isometry3::translation(q, 0.0, 0.0)))
                .collect(),
        }
    }

    #[test]
    fn actions_are_the_state_two_frames_on_or_the_next_frames_target() {
        let mut buffer = EpisodeBuffer::new("e", ActionSource::Measured);
        for q in [0.0, 1.0, 2.0, 3.0, 4.0] {
            buffer.push(frame(q, &["cup"]));
        }
        let episode = buffer.clone().into_episode().unwrap();
        assert_eq!(episode.frames, 5);
        let rows = |values: &[f32]| -> Vec<f32> {
            values.chunks_exact(JOINT_COUNT).map(|row| row[0]).collect()
        };
        assert_eq!(rows(&episode.joint_state), [0.0, 1.0, 2.0, 3.0, 4.0]);
        assert_eq!(rows(&episode.joint_action), [2.0, 3.0, 4.0, 4.0, 4.0]);
        assert!(
            episode
                .joint_action
                .chunks_exact(JOINT_COUNT)
                .all(|row| row.iter().all(|&q| q == row[0])),
            "every joint of an action comes from the same frame"
        );
        let poses = episode.object_pose_rows().unwrap();
        assert_eq!(poses.len(), 5 * OBJECT_POSE_WIDTH);
        assert_eq!(&poses[7..14], &[1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]);

        buffer.action_source = ActionSource::Commanded;
        let commanded = buffer.into_episode().unwrap();
        assert_eq!(commanded.joint_state, episode.joint_state);
        assert_eq!(rows(&commanded.joint_action), [1.5, 2.5, 3.5, 4.5, 4.5]);
    }

    #[test]
    fn a_one_frame_episode_acts_on_its_own_state() {
        let mut buffer = EpisodeBuffer::new("e", ActionSource::Measured);
        buffer.push(frame(0.5, &[]));
        let episode = buffer.into_episode().unwrap();
        assert_eq!(episode.joint_action, episode.joint_state);
        assert!(episode.object_pose_rows().is_none());
    }

    #[test]
    fn an_episode_needs_frames_and_the_same_objects_throughout() {
        let err = EpisodeBuffer::new("e", ActionSource::Measured)
            .into_episode()
            .unwrap_err();
        assert!(err.to_string().contains("no frames"), "{err}");
        let mut buffer = EpisodeBuffer::new("e", ActionSource::Measured);
        buffer.push(frame(0.0, &["cup"]));
        buffer.push(frame(0.0, &["mug"]));
        let err = buffer.into_episode().unwrap_err();
        assert!(err.to_string().contains("\"cup\""), "{err}");
        let mut buffer = EpisodeBuffer::new("e", ActionSource::Measured);
        buffer.push(frame(0.0, &[]));
        buffer.push(frame(0.0, &["cup"]));
        assert!(buffer.into_episode().is_err());
    }
}
