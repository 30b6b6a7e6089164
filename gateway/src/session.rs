//! Sessions: the observation window of each robot, kept here so that the
//! encoder and policy replicas stay stateless.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use cordvip_proto::v1;

use crate::step::TrackStart;

/// One encoded frame of the window.
#[derive(Debug, Clone)]
pub struct WindowFrame {
    pub features: v1::FrameFeatures,
    /// 22 joint positions, radians, `JointIndex` order.
    pub joint_state: Vec<f32>,
}

#[derive(Debug, Default)]
pub struct Session {
    pub episode_id: String,
    /// Newest last; at most n_obs_steps frames.
    frames: VecDeque<WindowFrame>,
    pub last_seq: Option<u64>,
    /// The reply to `last_seq`, so that a client retrying the same
    /// observation gets the same chunk instead of a second step.
    pub last_reply: Option<v1::ActReply>,
    /// Given poses the pose tracker has not started its tracks from yet.
    pub track_start: TrackStart,
}

impl Session {
    /// Clears the window for a new episode. Observation numbers are per
    /// episode (an agent counts from 1 in each), so the last one is
    /// forgotten too.
    pub fn start_episode(&mut self, episode_id: &str) {
        self.episode_id = episode_id.to_owned();
        self.frames.clear();
        self.last_seq = None;
        self.last_reply = None;
        self.track_start = TrackStart::default();
    }

    /// Appends `frame` and returns the window of `n_obs` frames, oldest
    /// first. At the start of an episode the first frame is repeated, as the
    /// authors' sequence sampler pads.
    pub fn push(&mut self, frame: WindowFrame, n_obs: usize) -> Vec<WindowFrame> {
        self.frames.push_back(frame);
        while self.frames.len() > n_obs {
            self.frames.pop_front();
        }
        padded_window(self.frames.iter().cloned().collect(), n_obs)
    }
}

/// `frames` (oldest first, 1..=n_obs of them) padded at the front with
/// copies of the oldest to `n_obs` frames.
pub fn padded_window(frames: Vec<WindowFrame>, n_obs: usize) -> Vec<WindowFrame> {
    let Some(first) = frames.first().cloned() else {
        return frames;
    };
    let missing = n_obs.saturating_sub(frames.len());
    std::iter::repeat_n(first, missing).chain(frames).collect()
}

struct Slot {
    session: Arc<tokio::sync::Mutex<Session>>,
    last_used: Instant,
}

/// Every session, bounded: when full, the least recently used is dropped.
pub struct Sessions {
    capacity: usize,
    slots: Mutex<HashMap<String, Slot>>,
}

impl Sessions {
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            slots: Mutex::new(HashMap::new()),
        }
    }

    /// The session `id`, created empty if it does not exist.
    pub fn get_or_create(&self, id: &str) -> Arc<tokio::sync::Mutex<Session>> {
        let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        let now = Instant::now();
        if let Some(slot) = slots.get_mut(id) {
            slot.last_used = now;
            return Arc::clone(&slot.session);
        }
        if slots.len() >= self.capacity {
            let oldest = slots
                .iter()
                .min_by_key(|(_, slot)| slot.last_used)
                .map(|(id, _)| id.clone());
            if let Some(oldest) = oldest {
                tracing::info!(session = %oldest, "session store full: dropping the least recently used");
                slots.remove(&oldest);
            }
        }
        let session = Arc::new(tokio::sync::Mutex::new(Session::default()));
        slots.insert(
            id.to_owned(),
            Slot {
                session: Arc::clone(&session),
                last_used: now,
            },
        );
        session
    }

    #[cfg(test)]
    fn get(&self, id: &str) -> Option<Arc<tokio::sync::Mutex<Session>>> {
        let mut slots = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        slots.get_mut(id).map(|slot| {
            slot.last_used = Instant::now();
            Arc::clone(&slot.session)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(tag: f32) -> WindowFrame {
        WindowFrame {
            features: v1::FrameFeatures::default(),
            joint_state: vec![tag; 22],
        }
    }

    fn tags(window: &[WindowFrame]) -> Vec<f32> {
        window.iter().map(|f| f.joint_state[0]).collect()
    }

    #[test]
    fn the_window_pads_with_the_first_frame_then_slides() {
        let mut session = Session::default();
        session.start_episode("e");
        assert_eq!(tags(&session.push(frame(1.0), 4)), [1.0, 1.0, 1.0, 1.0]);
        assert_eq!(tags(&session.push(frame(2.0), 4)), [1.0, 1.0, 1.0, 2.0]);
        session.push(frame(3.0), 4);
        session.push(frame(4.0), 4);
        assert_eq!(tags(&session.push(frame(5.0), 4)), [2.0, 3.0, 4.0, 5.0]);
        session.start_episode("f");
        assert_eq!(tags(&session.push(frame(9.0), 4)), [9.0; 4]);
    }

    #[test]
    fn a_new_episode_forgets_the_last_observation_number() {
        let mut session = Session::default();
        session.start_episode("e");
        session.last_seq = Some(38);
        session.last_reply = Some(v1::ActReply::default());
        session.start_episode("f");
        assert!(session.last_seq.is_none());
        assert!(session.last_reply.is_none());
    }

    #[test]
    fn a_full_store_drops_the_least_recently_used_session() {
        let sessions = Sessions::new(2);
        sessions.get_or_create("a");
        sessions.get_or_create("b");
        sessions.get("a");
        sessions.get_or_create("c");
        assert!(sessions.get("b").is_none());
        assert!(sessions.get("a").is_some() && sessions.get("c").is_some());
    }
}
