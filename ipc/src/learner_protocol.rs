//! The learner's broadcasts and the actors' action reports (ARCHITECTURE §2):
//! - **weights** (learner → actors): the DQN and coordinator parameters as safetensors bytes with
//!   a version number; the service keeps the latest, so an actor that starts late has it at once;
//! - **control** (learner → actors): where the schedule stands and the current T_g;
//! - **action reports** (actor → learner): one per action taken. The learner owns the global
//!   iteration count (actions by all actors) and T_g; both advance from these reports.
//!
//! Each message is a small little-endian header; every length is bounded before allocation.

use crate::replay_protocol::{ProtocolError, Reader, ReplayCounts};
use opg_common::action::Primitive;
use opg_common::schedule::{Stage, TargetSelection};

const WEIGHTS_MAGIC: [u8; 4] = *b"OPGN";
const CONTROL_MAGIC: [u8; 4] = *b"OPGC";
const ACTION_MAGIC: [u8; 4] = *b"OPGA";
/// Version of these three layouts.
pub const LEARNER_PROTOCOL_VERSION: u16 = 3;
/// Largest weights payload accepted, bytes (DenseNet-121 with heads is about 30 MB).
pub const MAX_WEIGHTS_BYTES: usize = 256 << 20;
/// Size of an encoded weights header, bytes.
pub const WEIGHTS_HEADER_LEN: usize = 4 + 2 + 8 + 8 + 8 + 4 + 4;

/// A weights broadcast, borrowed: `safetensors` is the parameter file as bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsMessage<'a> {
    /// Increases by one with every broadcast of a run (checkpoints keep it across restarts).
    pub version: u64,
    /// Learner updates behind these weights.
    pub updates: u64,
    /// Global iteration when they were sent.
    pub global_iteration: u64,
    /// The parameters (DQN under `dqn.`, coordinator under `coordinator.`).
    pub safetensors: &'a [u8],
}

impl<'a> WeightsMessage<'a> {
    /// Encoded size.
    pub fn encoded_len(&self) -> usize {
        WEIGHTS_HEADER_LEN + self.safetensors.len()
    }

    /// Writes the message into `out` (exactly [`Self::encoded_len`] bytes), so a publisher can
    /// encode straight into loaned shared memory.
    pub fn encode_into(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.encoded_len(), "weights buffer size");
        let mut at = 0;
        let mut put = |b: &[u8]| {
            out[at..at + b.len()].copy_from_slice(b);
            at += b.len();
        };
        put(&WEIGHTS_MAGIC);
        put(&LEARNER_PROTOCOL_VERSION.to_le_bytes());
        put(&self.version.to_le_bytes());
        put(&self.updates.to_le_bytes());
        put(&self.global_iteration.to_le_bytes());
        put(&(self.safetensors.len() as u32).to_le_bytes());
        put(&crc32fast::hash(self.safetensors).to_le_bytes());
        put(self.safetensors);
    }

    /// Encodes into a new buffer.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = vec![0; self.encoded_len()];
        self.encode_into(&mut out);
        out
    }

    /// Decodes and checks the header, the length and the checksum; the payload is borrowed.
    pub fn decode(bytes: &'a [u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(bytes, "weights", WEIGHTS_MAGIC, LEARNER_PROTOCOL_VERSION)?;
        let version = r.u64()?;
        let updates = r.u64()?;
        let global_iteration = r.u64()?;
        let len = r.u32()? as usize;
        let crc = r.u32()?;
        if len > MAX_WEIGHTS_BYTES {
            return Err(r.err(&format!(
                "payload of {len} bytes is more than {MAX_WEIGHTS_BYTES}"
            )));
        }
        if r.remaining() != len {
            return Err(r.err(&format!(
                "header declares {len} payload bytes, message has {}",
                r.remaining()
            )));
        }
        let safetensors = r.take(len)?;
        if crc32fast::hash(safetensors) != crc {
            return Err(r.err("payload checksum does not match"));
        }
        r.finish()?;
        Ok(WeightsMessage {
            version,
            updates,
            global_iteration,
            safetensors,
        })
    }
}

/// Where the schedule stands (ARCHITECTURE §5), as the learner publishes it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControlRecord {
    /// Actions taken by all actors.
    pub global_iteration: u64,
    /// Learner updates so far.
    pub updates: u64,
    /// Latest weights version broadcast.
    pub weights_version: u64,
    /// Action-type choice.
    pub stage: Stage,
    /// ε of the ε-greedy stage (0 in the coordinator stage).
    pub epsilon: f32,
    /// Target candidates per scene.
    pub target_candidates: u32,
    /// Obstacles per scene (curriculum level).
    pub obstacles: u32,
    /// Target choice.
    pub target_selection: TargetSelection,
    /// The adaptive push threshold T_g.
    pub t_g: f32,
    /// Whether the coordinator has trained on enough successful grasps to be asked; until then
    /// the coordinator stage compares the best push and grasp Q instead (a coordinator that only
    /// ever saw failures says "push" forever, and no grasp would teach it otherwise).
    pub coordinator_ready: bool,
    /// Replay's limiter counts in the learner's latest answer from replay: what the actors
    /// pace themselves on (`actor.pace_to_learner`).
    pub replay: ReplayCounts,
}

/// Size of an encoded control record, bytes.
pub const CONTROL_LEN: usize = 4 + 2 + 8 + 8 + 8 + 1 + 4 + 4 + 4 + 1 + 4 + 1 + 8 + 8;

impl ControlRecord {
    /// Encodes the record.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(CONTROL_LEN);
        out.extend_from_slice(&CONTROL_MAGIC);
        out.extend_from_slice(&LEARNER_PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&self.global_iteration.to_le_bytes());
        out.extend_from_slice(&self.updates.to_le_bytes());
        out.extend_from_slice(&self.weights_version.to_le_bytes());
        out.push(match self.stage {
            Stage::EpsilonGreedy => 0,
            Stage::Coordinator => 1,
        });
        out.extend_from_slice(&self.epsilon.to_le_bytes());
        out.extend_from_slice(&self.target_candidates.to_le_bytes());
        out.extend_from_slice(&self.obstacles.to_le_bytes());
        out.push(match self.target_selection {
            TargetSelection::Random => 0,
            TargetSelection::MostOccluded => 1,
        });
        out.extend_from_slice(&self.t_g.to_le_bytes());
        out.push(self.coordinator_ready as u8);
        out.extend_from_slice(&self.replay.inserts.to_le_bytes());
        out.extend_from_slice(&self.replay.samples.to_le_bytes());
        out
    }

    /// Decodes and checks a record.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(bytes, "control", CONTROL_MAGIC, LEARNER_PROTOCOL_VERSION)?;
        let global_iteration = r.u64()?;
        let updates = r.u64()?;
        let weights_version = r.u64()?;
        let stage = match r.u8()? {
            0 => Stage::EpsilonGreedy,
            1 => Stage::Coordinator,
            other => return Err(r.err(&format!("stage code {other}"))),
        };
        let epsilon = r.f32()?;
        if !(0.0..=1.0).contains(&epsilon) {
            return Err(r.err(&format!("epsilon {epsilon} outside [0, 1]")));
        }
        let target_candidates = r.u32()?;
        let obstacles = r.u32()?;
        let target_selection = match r.u8()? {
            0 => TargetSelection::Random,
            1 => TargetSelection::MostOccluded,
            other => return Err(r.err(&format!("target selection code {other}"))),
        };
        let t_g = r.f32()?;
        if !t_g.is_finite() {
            return Err(r.err("T_g is not finite"));
        }
        let coordinator_ready = match r.u8()? {
            0 => false,
            1 => true,
            other => return Err(r.err(&format!("coordinator-ready code {other}"))),
        };
        let replay = ReplayCounts {
            inserts: r.u64()?,
            samples: r.u64()?,
        };
        r.finish()?;
        Ok(ControlRecord {
            global_iteration,
            updates,
            weights_version,
            stage,
            epsilon,
            target_candidates,
            obstacles,
            target_selection,
            t_g,
            coordinator_ready,
            replay,
        })
    }
}

/// One action an actor took. `sequence` counts the actions of one actor process from 1; a
/// restarted actor draws a new `incarnation`, so the learner counts each action once even when
/// reports are repeated or an actor restarts.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionReport {
    /// The actor.
    pub actor_id: u32,
    /// Random per actor process start.
    pub incarnation: u64,
    /// 1 for the process's first action, then +1 per action.
    pub sequence: u64,
    /// What was done.
    pub primitive: Primitive,
    /// Best grasp Q at the next state (T_g follows it after pushes); NaN after a terminal
    /// action, which has no next state (T_g skips non-finite values).
    pub next_best_grasp_q: f32,
}

/// Size of an encoded action report, bytes.
pub const ACTION_REPORT_LEN: usize = 4 + 2 + 4 + 8 + 8 + 1 + 4;

impl ActionReport {
    /// Encodes the report.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(ACTION_REPORT_LEN);
        out.extend_from_slice(&ACTION_MAGIC);
        out.extend_from_slice(&LEARNER_PROTOCOL_VERSION.to_le_bytes());
        out.extend_from_slice(&self.actor_id.to_le_bytes());
        out.extend_from_slice(&self.incarnation.to_le_bytes());
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.push(match self.primitive {
            Primitive::Push => 1,
            Primitive::Grasp => 2,
        });
        out.extend_from_slice(&self.next_best_grasp_q.to_le_bytes());
        out
    }

    /// Decodes and checks a report.
    pub fn decode(bytes: &[u8]) -> Result<Self, ProtocolError> {
        let mut r = Reader::versioned(
            bytes,
            "action report",
            ACTION_MAGIC,
            LEARNER_PROTOCOL_VERSION,
        )?;
        let actor_id = r.u32()?;
        let incarnation = r.u64()?;
        let sequence = r.u64()?;
        if sequence == 0 {
            return Err(r.err("sequence starts at 1"));
        }
        let primitive = match r.u8()? {
            1 => Primitive::Push,
            2 => Primitive::Grasp,
            other => return Err(r.err(&format!("primitive code {other}"))),
        };
        let next_best_grasp_q = r.f32()?;
        r.finish()?;
        Ok(ActionReport {
            actor_id,
            incarnation,
            sequence,
            primitive,
            next_best_grasp_q,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_round_trip_and_reject_corruption() {
        let payload: Vec<u8> = (0..1000u32).map(|i| (i * 7) as u8).collect();
        let m = WeightsMessage {
            version: 5,
            updates: 50,
            global_iteration: 1234,
            safetensors: &payload,
        };
        let bytes = m.encode();
        assert_eq!(WeightsMessage::decode(&bytes).unwrap(), m);
        let mut flipped = bytes.clone();
        *flipped.last_mut().unwrap() ^= 1;
        let err = WeightsMessage::decode(&flipped).unwrap_err();
        assert!(err.detail.contains("checksum"), "{err}");
        let err = WeightsMessage::decode(&bytes[..bytes.len() - 1]).unwrap_err();
        assert!(err.detail.contains("payload bytes"), "{err}");
        let mut huge = bytes.clone();
        huge[30..34].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(WeightsMessage::decode(&huge)
            .unwrap_err()
            .detail
            .contains("more than"));
    }

    #[test]
    fn control_and_action_reports_round_trip() {
        let c = ControlRecord {
            global_iteration: 3001,
            updates: 77,
            weights_version: 8,
            stage: Stage::Coordinator,
            epsilon: 0.0,
            target_candidates: 7,
            obstacles: 13,
            target_selection: TargetSelection::MostOccluded,
            t_g: 0.61,
            coordinator_ready: true,
            replay: ReplayCounts {
                inserts: 2990,
                samples: 47_000,
            },
        };
        let bytes = c.encode();
        assert_eq!(bytes.len(), CONTROL_LEN);
        assert_eq!(ControlRecord::decode(&bytes).unwrap(), c);
        let mut bad = bytes.clone();
        bad[30] = 9;
        assert!(ControlRecord::decode(&bad)
            .unwrap_err()
            .detail
            .contains("stage"));
        let a = ActionReport {
            actor_id: 2,
            incarnation: 0xdead_beef,
            sequence: 9,
            primitive: Primitive::Push,
            next_best_grasp_q: 0.4,
        };
        let bytes = a.encode();
        assert_eq!(bytes.len(), ACTION_REPORT_LEN);
        assert_eq!(ActionReport::decode(&bytes).unwrap(), a);
        assert!(ActionReport::decode(&bytes[..bytes.len() - 2]).is_err());
        // NaN is how a terminal action says it has no next state (T_g skips it): it travels.
        let terminal = ActionReport {
            next_best_grasp_q: f32::NAN,
            ..a
        };
        let back = ActionReport::decode(&terminal.encode()).unwrap();
        assert!(back.next_best_grasp_q.is_nan());
    }
}
