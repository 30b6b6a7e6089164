//! The action schedule: action chunks in, one joint target per servo tick
//! out. Pure: every time is an argument (agent seconds, see
//! [`crate::clock`]), nothing sleeps, so every rule below is unit-tested.
//!
//! - **Due times.** Step `i` of a chunk's `actions` is due at
//!   `first_step_time + (i + delay) * step_period`, `delay` the agent's
//!   `--action-delay-steps` (0 by default); only the executed slice
//!   `[execute_from, execute_from + execute_count)` is planned.
//! - **Late steps are dropped.** A step already due when its chunk arrives
//!   is never commanded; a chunk with no step left is not usable (the
//!   watchdog does not count it as an answer).
//! - **Interpolation** is linear in joint space between consecutive
//!   waypoints, sampled at the servo rate. A chunk's first waypoint is the
//!   position the agent was commanding when the chunk arrived, so the robot
//!   moves from where it is into the chunk's first due step instead of
//!   jumping. Linear in joint space because the targets are joint targets
//!   (the policy plans in joint space at 10–30 Hz), the segments are short,
//!   and a linear segment cannot overshoot either endpoint, so an
//!   interpolated target is inside the joint limits whenever the steps are;
//!   a spline through the steps could leave them, and Cartesian
//!   interpolation would need inverse kinematics of a redundant arm-hand.
//! - **Blending** of chunks that overlap in time: [`BlendMode::Latest`]
//!   (the newest chunk, by the observation it answers, wins from its
//!   arrival and supersedes older ones; what the authors' diffusion policy
//!   does), or [`BlendMode::Average`], a weighted average of every chunk
//!   that has a target at that time, with weights `exp(-m·i)`, `i = 0` for
//!   the oldest: the temporal ensembling of ACT (Zhao et al., "Learning
//!   Fine-Grained Bimanual Manipulation with Low-Cost Hardware", 2023),
//!   here applied to interpolated targets rather than to whole steps
//!   because chunks answering different observations need not share a step
//!   grid. Or [`BlendMode::Commit`]: a chunk, once taken, runs its executed
//!   slice to the end, and only a chunk that arrives after that is taken
//!   next; the authors' runner, which executes all n_action_steps targets
//!   of one inference before it infers again.
//! - **After the last step** the schedule holds the last step's target, so
//!   a chunk's final target is reached even when no servo tick falls
//!   exactly on its due time.

use cordvip_proto::JOINT_COUNT;
use cordvip_proto::convert::{FieldError, Tensor};
use cordvip_proto::v1;

use crate::clock::AgentClock;
use crate::drivers::JointVector;

/// How overlapping chunks combine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BlendMode {
    /// The newest chunk only.
    Latest,
    /// Weighted average; `decay` is ACT's `m` (0: plain mean; > 0 favours
    /// older chunks, as ACT does; < 0 favours newer ones).
    Average { decay: f64 },
    /// The running chunk to its last step; chunks arriving before that are
    /// declined.
    Commit,
}

/// One step to execute: when (agent seconds) and where (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedStep {
    pub due_secs: f64,
    pub target_rad: JointVector,
}

/// The executed slice of one action chunk, on the agent's timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedChunk {
    /// The observation it answers; orders chunks from oldest to newest.
    pub answers_seq: u64,
    /// Due times strictly increasing.
    pub steps: Vec<PlannedStep>,
}

impl PlannedChunk {
    /// Decodes a wire chunk, naming the field that makes it unusable; every
    /// step is due `delay_steps` periods after the chunk's own due time.
    pub fn from_wire(
        chunk: &v1::ActionChunk,
        clock: &AgentClock,
        delay_steps: u32,
    ) -> Result<Self, FieldError> {
        let first = chunk
            .first_step_time
            .as_ref()
            .ok_or_else(|| FieldError::new("ActionChunk.first_step_time", "is required"))?;
        let period = chunk
            .step_period
            .as_ref()
            .ok_or_else(|| FieldError::new("ActionChunk.step_period", "is required"))?;
        let period_secs = period.seconds as f64 + f64::from(period.nanos) * 1e-9;
        // Integer seconds and nanoseconds: never NaN.
        if period_secs <= 0.0 {
            return Err(FieldError::new(
                "ActionChunk.step_period",
                format!("must be positive, got {period_secs} s"),
            ));
        }
        let actions =
            Tensor::decode_rows("ActionChunk.actions", chunk.actions.as_ref(), JOINT_COUNT)?;
        let horizon = actions.shape[0];
        let from = chunk.execute_from as usize;
        let count = chunk.execute_count as usize;
        if count == 0 {
            return Err(FieldError::new(
                "ActionChunk.execute_count",
                "is 0: the chunk executes no step",
            ));
        }
        if from + count > horizon {
            return Err(FieldError::new(
                "ActionChunk.execute_from",
                format!(
                    "steps [{from}, {}) are outside the {horizon} actions",
                    from + count
                ),
            ));
        }
        let first_secs = clock.secs_of(first) + f64::from(delay_steps) * period_secs;
        let steps = (from..from + count)
            .map(|i| PlannedStep {
                due_secs: first_secs + i as f64 * period_secs,
                target_rad: std::array::from_fn(|j| f64::from(actions.values[i * JOINT_COUNT + j])),
            })
            .collect();
        Ok(Self {
            answers_seq: chunk.answers_seq,
            steps,
        })
    }
}

/// What happened to an inserted chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Insertion {
    /// Steps planned for execution.
    pub accepted_steps: usize,
    /// Steps already due on arrival, dropped.
    pub late_steps: usize,
    /// In `Latest` and `Commit` mode, a chunk answering an older
    /// observation than one already received is refused whole.
    pub stale: bool,
    /// In `Commit` mode, the chunk arrived while the running one still had
    /// steps to come, and was declined for it.
    pub declined: bool,
}

impl Insertion {
    /// Whether the robot has something to do from this answer on: the
    /// chunk's steps, or those of the running chunk it was declined for (an
    /// answer that keeps the watchdog from holding the robot).
    pub fn usable(&self) -> bool {
        self.accepted_steps > 0 || self.declined
    }
}

#[derive(Debug, Clone)]
struct Track {
    answers_seq: u64,
    /// The entry waypoint, then the accepted steps.
    waypoints: Vec<PlannedStep>,
}

impl Track {
    fn last_due_secs(&self) -> f64 {
        self.waypoints
            .last()
            .map_or(f64::NEG_INFINITY, |w| w.due_secs)
    }

    /// The interpolated target at `now_secs`, if the track spans it.
    fn target_at(&self, now_secs: f64) -> Option<JointVector> {
        let first = self.waypoints.first()?;
        if now_secs < first.due_secs || now_secs > self.last_due_secs() {
            return None;
        }
        // The first waypoint due after now; the segment ends there.
        let next = self.waypoints.partition_point(|w| w.due_secs <= now_secs);
        let Some(b) = self.waypoints.get(next) else {
            return self.waypoints.last().map(|w| w.target_rad);
        };
        let a = &self.waypoints[next - 1];
        let fraction = (now_secs - a.due_secs) / (b.due_secs - a.due_secs);
        Some(std::array::from_fn(|j| {
            a.target_rad[j] + fraction * (b.target_rad[j] - a.target_rad[j])
        }))
    }
}

/// Chunks waiting or executing, and how they blend.
#[derive(Debug, Clone)]
pub struct Schedule {
    mode: BlendMode,
    /// Ordered by `answers_seq`, oldest first.
    tracks: Vec<Track>,
    /// The last target of the newest finished track, held once every track
    /// has run out.
    resting: Option<(u64, JointVector)>,
    newest_seq: Option<u64>,
}

impl Schedule {
    pub fn new(mode: BlendMode) -> Self {
        Self {
            mode,
            tracks: Vec::new(),
            resting: None,
            newest_seq: None,
        }
    }

    /// Plans `chunk` arriving at `now_secs` while `commanded` is the last
    /// target sent to the robot.
    pub fn insert(
        &mut self,
        chunk: PlannedChunk,
        now_secs: f64,
        commanded: &JointVector,
    ) -> Insertion {
        let total = chunk.steps.len();
        let refused = |stale: bool| Insertion {
            accepted_steps: 0,
            late_steps: 0,
            stale,
            declined: !stale,
        };
        let newest_only = matches!(self.mode, BlendMode::Latest | BlendMode::Commit);
        if newest_only && self.newest_seq.is_some_and(|n| chunk.answers_seq < n) {
            return refused(true);
        }
        if self.mode == BlendMode::Commit
            && self.tracks.iter().any(|t| t.last_due_secs() > now_secs)
        {
            return refused(false);
        }
        let steps: Vec<PlannedStep> = chunk
            .steps
            .into_iter()
            .filter(|s| s.due_secs >= now_secs)
            .collect();
        let insertion = Insertion {
            accepted_steps: steps.len(),
            late_steps: total - steps.len(),
            stale: false,
            declined: false,
        };
        if steps.is_empty() {
            return insertion;
        }
        let mut waypoints = Vec::with_capacity(steps.len() + 1);
        if steps[0].due_secs > now_secs {
            waypoints.push(PlannedStep {
                due_secs: now_secs,
                target_rad: *commanded,
            });
        }
        waypoints.extend(steps);
        let track = Track {
            answers_seq: chunk.answers_seq,
            waypoints,
        };
        self.newest_seq = Some(
            self.newest_seq
                .map_or(track.answers_seq, |n| n.max(track.answers_seq)),
        );
        if newest_only {
            self.tracks.clear();
            self.resting = None;
        }
        match self
            .tracks
            .binary_search_by_key(&track.answers_seq, |t| t.answers_seq)
        {
            Ok(same) => self.tracks[same] = track,
            Err(at) => self.tracks.insert(at, track),
        }
        insertion
    }

    /// The target to command at `now_secs`; `None` before any chunk (or
    /// after [`Schedule::clear`]).
    pub fn target_at(&mut self, now_secs: f64) -> Option<JointVector> {
        // Finished tracks leave; the newest of them provides the resting
        // target in case nothing else covers `now`.
        let mut kept = Vec::with_capacity(self.tracks.len());
        for track in self.tracks.drain(..) {
            if track.last_due_secs() < now_secs {
                let newer = self.resting.is_none_or(|(seq, _)| track.answers_seq >= seq);
                if let (true, Some(last)) = (newer, track.waypoints.last()) {
                    self.resting = Some((track.answers_seq, last.target_rad));
                }
            } else {
                kept.push(track);
            }
        }
        self.tracks = kept;

        let covering: Vec<JointVector> = self
            .tracks
            .iter()
            .filter_map(|t| t.target_at(now_secs))
            .collect();
        match (self.mode, covering.as_slice()) {
            (_, []) => self.resting.map(|(_, target)| target),
            (BlendMode::Latest | BlendMode::Commit, [.., newest]) => Some(*newest),
            (BlendMode::Average { decay }, targets) => Some(weighted_mean(targets, decay)),
        }
    }

    /// Forgets every chunk (the watchdog is holding the robot).
    pub fn clear(&mut self) {
        self.tracks.clear();
        self.resting = None;
    }
}

/// `Σ wᵢ·xᵢ / Σ wᵢ` with `wᵢ = exp(-decay·i)`, `i = 0` for the oldest.
fn weighted_mean(targets: &[JointVector], decay: f64) -> JointVector {
    let mut sum = [0.0; JOINT_COUNT];
    let mut total_weight = 0.0;
    for (i, target) in targets.iter().enumerate() {
        let weight = (-decay * i as f64).exp();
        total_weight += weight;
        for j in 0..JOINT_COUNT {
            sum[j] += weight * target[j];
        }
    }
    std::array::from_fn(|j| sum[j] / total_weight)
}

#[cfg(test)]
mod tests {
    use std::time::{Duration, Instant, UNIX_EPOCH};

    use cordvip_proto::convert::encode_f32;

    use super::*;

    fn all(value: f64) -> JointVector {
        [value; JOINT_COUNT]
    }

    /// A chunk of constant-per-step targets `values`, step i due at
    /// `first + i * period`.
    fn chunk(seq: u64, first: f64, period: f64, values: &[f64]) -> PlannedChunk {
        PlannedChunk {
            answers_seq: seq,
            steps: values
                .iter()
                .enumerate()
                .map(|(i, &v)| PlannedStep {
                    due_secs: first + i as f64 * period,
                    target_rad: all(v),
                })
                .collect(),
        }
    }

    fn joint0(target: Option<JointVector>) -> f64 {
        target.expect("a target")[0]
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-9
    }

    #[test]
    fn nothing_to_command_before_the_first_chunk() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        assert_eq!(schedule.target_at(0.0), None);
    }

    #[test]
    fn moves_from_the_commanded_position_into_the_first_step_then_between_steps() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        let inserted = schedule.insert(chunk(1, 1.0, 0.1, &[1.0, 2.0, 2.0]), 0.5, &all(0.0));
        assert_eq!(
            inserted,
            Insertion {
                accepted_steps: 3,
                late_steps: 0,
                stale: false,
                declined: false,
            }
        );
        assert!(close(joint0(schedule.target_at(0.5)), 0.0));
        assert!(close(joint0(schedule.target_at(0.75)), 0.5));
        assert!(close(joint0(schedule.target_at(1.0)), 1.0));
        assert!(close(joint0(schedule.target_at(1.05)), 1.5));
        assert!(close(joint0(schedule.target_at(1.1)), 2.0));
    }

    #[test]
    fn servo_rate_samples_between_steps_lie_on_the_segment() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        schedule.insert(chunk(1, 0.0, 0.1, &[0.0, 1.0]), 0.0, &all(0.0));
        // 125 Hz ticks across one 10 Hz step: linear, monotone.
        let samples: Vec<f64> = (0..=12)
            .map(|k| joint0(schedule.target_at(k as f64 * 0.008)))
            .collect();
        for (k, value) in samples.iter().enumerate() {
            assert!(close(*value, k as f64 * 0.08), "tick {k}: {value}");
        }
    }

    #[test]
    fn late_steps_are_dropped_and_an_all_late_chunk_is_not_usable() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        // Steps due at 0.0, 0.1, …, 0.5; it arrives at 0.25.
        let inserted = schedule.insert(
            chunk(1, 0.0, 0.1, &[9.0, 9.0, 9.0, 3.0, 3.0, 3.0]),
            0.25,
            &all(0.0),
        );
        assert_eq!(inserted.late_steps, 3);
        assert_eq!(inserted.accepted_steps, 3);
        assert!(inserted.usable());
        // The late 9.0 targets never appear: 0 → 3 between 0.25 and 0.3.
        for k in 0..=30 {
            let t = 0.25 + k as f64 * 0.01;
            let value = joint0(schedule.target_at(t));
            assert!(value <= 3.0 + 1e-9, "t={t}: {value}");
        }

        let stale = schedule.insert(chunk(2, 0.0, 0.1, &[7.0, 7.0]), 0.6, &all(3.0));
        assert!(!stale.usable());
        assert_eq!(stale.late_steps, 2);
        assert!(close(joint0(schedule.target_at(0.6)), 3.0));
    }

    #[test]
    fn the_last_target_is_held_after_the_chunk_ends() {
        let mut schedule = Schedule::new(BlendMode::Average { decay: 0.0 });
        schedule.insert(chunk(1, 0.1, 0.1, &[1.0, 2.0]), 0.0, &all(0.0));
        // No tick lands on 0.2 exactly; the final target is still reached.
        assert!(close(joint0(schedule.target_at(0.195)), 1.95));
        assert!(close(joint0(schedule.target_at(0.203)), 2.0));
        assert!(close(joint0(schedule.target_at(5.0)), 2.0));
    }

    #[test]
    fn latest_switches_to_the_newer_chunk_at_its_arrival_and_refuses_older_ones() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        schedule.insert(chunk(1, 0.0, 0.1, &[1.0; 10]), 0.0, &all(1.0));
        assert!(close(joint0(schedule.target_at(0.2)), 1.0));
        // Chunk 2 arrives at 0.2 with its first step at 0.3: from 1.0 (the
        // commanded position) towards 5.0, chunk 1 no longer counts.
        schedule.insert(chunk(2, 0.3, 0.1, &[5.0; 5]), 0.2, &all(1.0));
        assert!(close(joint0(schedule.target_at(0.25)), 3.0));
        assert!(close(joint0(schedule.target_at(0.35)), 5.0));
        let refused = schedule.insert(chunk(1, 0.4, 0.1, &[0.0; 5]), 0.35, &all(5.0));
        assert!(refused.stale && !refused.usable());
        assert!(close(joint0(schedule.target_at(0.45)), 5.0));
    }

    #[test]
    fn commit_runs_a_chunk_to_its_end_before_it_takes_the_next() {
        let mut schedule = Schedule::new(BlendMode::Commit);
        // Steps due at 0.0 .. 0.3.
        schedule.insert(chunk(1, 0.0, 0.1, &[1.0, 2.0, 3.0, 4.0]), 0.0, &all(1.0));
        // A newer chunk while steps of chunk 1 are still to come: declined,
        // though it answers the robot (the watchdog must not hold).
        let declined = schedule.insert(chunk(2, 0.2, 0.1, &[9.0; 4]), 0.15, &all(2.5));
        assert!(declined.declined && !declined.stale && declined.usable());
        assert_eq!((declined.accepted_steps, declined.late_steps), (0, 0));
        assert!(close(joint0(schedule.target_at(0.25)), 3.5));
        assert!(close(joint0(schedule.target_at(0.3)), 4.0));
        // After the last step the next chunk is taken, from where the robot
        // was sent.
        let taken = schedule.insert(chunk(3, 0.4, 0.1, &[6.0; 4]), 0.31, &all(4.0));
        assert_eq!((taken.accepted_steps, taken.declined), (4, false));
        assert!(close(joint0(schedule.target_at(0.4)), 6.0));
        // An answer to an older observation stays refused as stale.
        let stale = schedule.insert(chunk(2, 0.9, 0.1, &[0.0; 2]), 0.8, &all(6.0));
        assert!(stale.stale && !stale.usable());
    }

    #[test]
    fn average_weights_overlapping_chunks_as_in_temporal_ensembling() {
        let m = 0.5;
        let mut schedule = Schedule::new(BlendMode::Average { decay: m });
        schedule.insert(chunk(1, 0.0, 0.1, &[1.0; 11]), 0.0, &all(1.0));
        // Chunk 2 starts due at its arrival time, so there is no entry
        // segment: from 0.5 on, both chunks have targets.
        schedule.insert(chunk(2, 0.5, 0.1, &[3.0; 11]), 0.5, &all(1.0));
        let (w_old, w_new) = (1.0, (-m).exp());
        let expected = (w_old * 1.0 + w_new * 3.0) / (w_old + w_new);
        assert!(close(joint0(schedule.target_at(0.7)), expected));
        // After chunk 1 ends (1.0), only chunk 2 remains.
        assert!(close(joint0(schedule.target_at(1.2)), 3.0));

        let mut uniform = Schedule::new(BlendMode::Average { decay: 0.0 });
        uniform.insert(chunk(1, 0.0, 0.1, &[1.0; 11]), 0.0, &all(1.0));
        uniform.insert(chunk(2, 0.5, 0.1, &[3.0; 11]), 0.5, &all(1.0));
        uniform.insert(chunk(3, 0.6, 0.1, &[8.0; 11]), 0.6, &all(1.0));
        assert!(close(joint0(uniform.target_at(0.8)), 4.0));
    }

    #[test]
    fn average_keeps_an_older_chunk_that_arrives_late_in_its_place() {
        let mut schedule = Schedule::new(BlendMode::Average { decay: 1.0 });
        schedule.insert(chunk(5, 0.0, 0.1, &[2.0; 5]), 0.0, &all(2.0));
        // seq 4 arrives after seq 5; it is the older one, weight exp(0).
        let late = schedule.insert(chunk(4, 0.0, 0.1, &[4.0; 5]), 0.0, &all(2.0));
        assert!(late.usable());
        let (w_old, w_new) = (1.0, (-1.0f64).exp());
        let expected = (w_old * 4.0 + w_new * 2.0) / (w_old + w_new);
        assert!(close(joint0(schedule.target_at(0.2)), expected));
    }

    #[test]
    fn a_chunk_answering_the_same_observation_replaces_the_first() {
        let mut schedule = Schedule::new(BlendMode::Average { decay: 0.0 });
        schedule.insert(chunk(1, 0.0, 0.1, &[1.0; 5]), 0.0, &all(1.0));
        schedule.insert(chunk(1, 0.0, 0.1, &[3.0; 5]), 0.0, &all(1.0));
        assert!(close(joint0(schedule.target_at(0.2)), 3.0));
    }

    #[test]
    fn clear_forgets_every_chunk() {
        let mut schedule = Schedule::new(BlendMode::Latest);
        schedule.insert(chunk(1, 0.0, 0.1, &[1.0; 5]), 0.0, &all(0.0));
        schedule.target_at(1.0);
        schedule.clear();
        assert_eq!(schedule.target_at(1.1), None);
    }

    fn wire_chunk(actions: &[f32], rows: usize, from: u32, count: u32) -> v1::ActionChunk {
        v1::ActionChunk {
            session_id: "s".into(),
            answers_seq: 7,
            first_step_time: Some(prost_types::Timestamp {
                seconds: 1_800_000_010,
                nanos: 0,
            }),
            step_period: Some(prost_types::Duration {
                seconds: 0,
                nanos: 100_000_000,
            }),
            actions: Some(encode_f32(&[rows, JOINT_COUNT], actions)),
            execute_from: from,
            execute_count: count,
            model_id: "m".into(),
        }
    }

    #[test]
    fn wire_chunks_plan_the_executed_slice_on_the_agent_timeline() {
        let clock = AgentClock::anchored(
            Instant::now(),
            UNIX_EPOCH + Duration::from_secs(1_800_000_000),
        );
        let actions: Vec<f32> = (0..4 * JOINT_COUNT)
            .map(|k| (k / JOINT_COUNT) as f32)
            .collect();
        let planned = PlannedChunk::from_wire(&wire_chunk(&actions, 4, 1, 2), &clock, 0).unwrap();
        assert_eq!(planned.answers_seq, 7);
        assert_eq!(planned.steps.len(), 2);
        assert!(close(planned.steps[0].due_secs, 10.1));
        assert!(close(planned.steps[1].due_secs, 10.2));
        assert_eq!(planned.steps[0].target_rad, all(1.0));
        assert_eq!(planned.steps[1].target_rad, all(2.0));

        // Delayed by two periods: the same targets, each due 0.2 s later.
        let delayed = PlannedChunk::from_wire(&wire_chunk(&actions, 4, 1, 2), &clock, 2).unwrap();
        assert!(close(delayed.steps[0].due_secs, 10.3));
        assert!(close(delayed.steps[1].due_secs, 10.4));
        assert_eq!(delayed.steps[0].target_rad, all(1.0));
    }

    #[test]
    fn unusable_wire_chunks_name_the_field() {
        let clock = AgentClock::start();
        let actions = vec![0.0f32; 4 * JOINT_COUNT];
        let field = |chunk: v1::ActionChunk| {
            PlannedChunk::from_wire(&chunk, &clock, 0)
                .unwrap_err()
                .field
        };

        assert_eq!(
            field(wire_chunk(&actions, 4, 3, 2)),
            "ActionChunk.execute_from"
        );
        assert_eq!(
            field(wire_chunk(&actions, 4, 0, 0)),
            "ActionChunk.execute_count"
        );
        let mut no_time = wire_chunk(&actions, 4, 0, 4);
        no_time.first_step_time = None;
        assert_eq!(field(no_time), "ActionChunk.first_step_time");
        let mut zero_period = wire_chunk(&actions, 4, 0, 4);
        zero_period.step_period = Some(prost_types::Duration::default());
        assert_eq!(field(zero_period), "ActionChunk.step_period");
        let narrow = v1::ActionChunk {
            actions: Some(encode_f32(&[4, 21], &[0.0; 84])),
            ..wire_chunk(&actions, 4, 0, 4)
        };
        assert_eq!(field(narrow), "ActionChunk.actions");
        let mut nan = actions.clone();
        nan[5] = f32::NAN;
        assert_eq!(field(wire_chunk(&nan, 4, 0, 4)), "ActionChunk.actions");
    }
}
