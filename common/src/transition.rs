//! One transition as every process sees it: the action record, the outcome facts the learner
//! turns into a reward, the coordinator's features, the ids and Q values around it, and the
//! heightmaps of the state and the next state. The bytes it travels as are `opg-ipc`'s wire
//! format; this module is the record itself, so the simulator, the players and the learner
//! share it without linking any IPC.

use serde::{Deserialize, Serialize};

pub use crate::action::{Action, Primitive};
pub use crate::coordinator::CoordinatorFeatures;
pub use crate::gti::GtiFacts;

/// Heights travel as unsigned tenths of a millimetre: 0.1 mm resolution up to 6.55 m.
pub const HEIGHT_QUANTUM_M: f32 = 1e-4;
/// Largest heightmap side accepted, cells.
pub const MAX_HEIGHTMAP_SIDE: u16 = 1024;
/// Who chose a demonstrated action: a teacher acting in a training actor instead of the
/// policy (`actor.teacher`). It sees what the heightmaps do not (the planner: the exact state
/// and lookahead on cloned simulators; the heuristic: object ids), so the learner may treat
/// its transitions apart.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Teacher {
    /// The privileged planner on cloned simulators.
    Planner,
    /// The scripted heuristic.
    Heuristic,
}

/// The facts the learner turns into a reward with its current `T_g` (ARCHITECTURE §5). Both
/// families' facts travel on every transition; `method.family` says which the reward reads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum OutcomeFacts {
    /// A grasp: reward 1 if the target was grasped, else 0.25 if the grasp point lay inside the
    /// target's amodal mask, else 0 (OPG's).
    Grasp {
        /// The target was lifted out.
        target_grasped: bool,
        /// The grasp pixel lies inside the target's amodal mask.
        inside_amodal: bool,
        /// What GTI's reward reads.
        gti: GtiFacts,
    },
    /// A push: reward 1 if the next best grasp Q exceeds `T_g` (or, with
    /// `method.push_reward_checked`, if the policy's best grasp after it lifted the target and,
    /// `push_reward_relative`, the one before it did not), else 0.5 if the occlusion ratio
    /// fell by at least 0.1, else 0 (OPG's).
    Push {
        /// Target occlusion ratio before the push.
        occlusion_before: f32,
        /// Target occlusion ratio after it.
        occlusion_after: f32,
        /// Whether the policy's best grasp at the state before the push, tried on a clone of
        /// that scene, lifted the target (`method.push_reward_relative`); `None` where it was
        /// not tried.
        grasp_before: Option<bool>,
        /// Whether the policy's best grasp at the state after the push, tried on a clone of
        /// that scene, lifted the target (`method.push_reward_checked`); `None` where it was
        /// not tried (the check is off, or the push lost the target).
        grasp_after: Option<bool>,
        /// What GTI's reward reads.
        gti: GtiFacts,
    },
}

/// What the simulator measured around one action: the exact masks, never what the policy
/// perceives (rewards are the environment's signal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// The target was lifted out.
    pub target_grasped: bool,
    /// The action's cell lies inside the target's exact amodal mask.
    pub inside_amodal: bool,
    /// Target occlusion ratio before the action.
    pub occlusion_before: f32,
    /// Target occlusion ratio after it (1 when the target is out of view or gone).
    pub occlusion_after: f32,
    /// GTI's facts (`opg_common::gti`).
    pub gti: GtiFacts,
}

impl OutcomeFacts {
    /// The facts of a `primitive` that the learner's reward reads.
    pub fn of(primitive: Primitive, m: Measured) -> Self {
        match primitive {
            Primitive::Grasp => OutcomeFacts::Grasp {
                target_grasped: m.target_grasped,
                inside_amodal: m.inside_amodal,
                gti: m.gti,
            },
            Primitive::Push => OutcomeFacts::Push {
                occlusion_before: m.occlusion_before,
                occlusion_after: m.occlusion_after,
                grasp_before: None,
                grasp_after: None,
                gti: m.gti,
            },
        }
    }

    /// The same facts with a push's checked grasps, at the state before it and after it; a
    /// grasp's are unchanged.
    pub fn with_grasp_checks(mut self, before: Option<bool>, after: Option<bool>) -> Self {
        if let OutcomeFacts::Push {
            grasp_before,
            grasp_after,
            ..
        } = &mut self
        {
            *grasp_before = before;
            *grasp_after = after;
        }
        self
    }

    /// GTI's facts of either primitive.
    pub fn gti(&self) -> &GtiFacts {
        match self {
            OutcomeFacts::Grasp { gti, .. } | OutcomeFacts::Push { gti, .. } => gti,
        }
    }

    /// The same, to change.
    pub fn gti_mut(&mut self) -> &mut GtiFacts {
        match self {
            OutcomeFacts::Grasp { gti, .. } | OutcomeFacts::Push { gti, .. } => gti,
        }
    }
}

/// Everything about a transition except its heightmaps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransitionMeta {
    /// Which actor process produced it.
    pub actor_id: u32,
    /// Scene counter of that actor.
    pub scene_id: u64,
    /// Episode (target attempt) counter of that actor.
    pub episode_id: u64,
    /// Action index within the episode.
    pub step: u32,
    /// Global iteration (actions by all actors) when the action was chosen.
    pub global_iteration: u64,
    /// Weight version the action was chosen with.
    pub policy_version: u64,
    /// When the actor published it, ns since the Unix epoch (replay measures its
    /// publish → sampleable latency from it; one host, one clock).
    pub sent_at_ns: u64,
    /// What was done.
    pub action: Action,
    /// Chosen by training-time exploration rather than the policy's argmax (the coordinator
    /// does not learn from such grasps: its features describe the argmax grasp).
    pub explored: bool,
    /// The Q the policy predicted at the executed action.
    pub predicted_q: f32,
    /// The actor's best push Q at the next state.
    pub next_best_push_q: f32,
    /// The actor's best grasp Q at the next state (the push reward and `T_g` use it).
    pub next_best_grasp_q: f32,
    /// The actor's argmax over both heads at the next state (the learner's double-Q target
    /// evaluates its target network there; meaningless when terminal).
    pub next_argmax: Action,
    /// Outcome facts for the reward.
    pub outcome: OutcomeFacts,
    /// Coordinator features at the state.
    pub coordinator: CoordinatorFeatures,
    /// The target was grasped: no future term.
    pub terminal: bool,
    /// Heightmap side, cells.
    pub side: u16,
    /// Whether the message carries the next state (non-terminal transitions do).
    pub has_next_state: bool,
    /// `Some` when a teacher chose the action rather than the policy: a demonstration.
    pub teacher: Option<Teacher>,
    /// On a demonstration: the policy's own argmax of the executed primitive's head at the
    /// state, as the actor computed it (the learner's large-margin loss ranks the teacher's
    /// action above it, `learner.teacher_margin`); `None` on every other transition.
    pub student_best: Option<Action>,
    /// Tried on a clone of the scene at the state, not executed (`actor.counterfactual_grasps`):
    /// a label for the grasp head. Also `explored`, except the policy's own best grasp at a
    /// state where it did something else; the coordinator learns from that one only with
    /// `learner.coordinator_counterfactuals`. No action report goes with it, so T_g and the
    /// iteration count never see it.
    pub counterfactual: bool,
    /// An executed grasp that lifted another object, sent again relabelled as a successful
    /// grasp of that object (GTI's augmented replay, `actor.relabel_other_grasps`): the
    /// state's mask planes show that object, the outcome is a target grasp, terminal. Like a
    /// counterfactual label it is no action of its own.
    pub relabelled: bool,
}

impl TransitionMeta {
    /// Whether this transition is an action an actor took (counted by replay's ratio and
    /// reported to the learner), not a label made beside one (a grasp tried on a clone, or a
    /// relabelled copy).
    pub fn is_action(&self) -> bool {
        !self.counterfactual && !self.relabelled
    }
}

/// The heightmaps of one state: colour I, depth D, amodal mask A and visible mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Heightmaps {
    /// Cells per side.
    pub side: u16,
    /// RGB, row-major, 3 bytes a cell.
    pub color: Vec<u8>,
    /// Height above the table in tenths of a millimetre ([`HEIGHT_QUANTUM_M`]).
    pub height: Vec<u16>,
    /// Target amodal mask, 0 or 1 a cell.
    pub amodal: Vec<u8>,
    /// Target visible mask, 0 or 1 a cell.
    pub visible: Vec<u8>,
}

impl Heightmaps {
    /// Raw size of one state's planes, bytes.
    pub fn raw_len(side: u16) -> usize {
        let n = side as usize * side as usize;
        n * (3 + 2 + 1 + 1)
    }

    /// Builds the planes from metric heights (m) and boolean masks; heights are quantised to
    /// [`HEIGHT_QUANTUM_M`] and clamped to the representable range.
    pub fn from_parts(
        side: u16,
        color: Vec<u8>,
        heights_m: &[f32],
        amodal: &[bool],
        visible: &[bool],
    ) -> Self {
        let height = heights_m
            .iter()
            .map(|h| (h / HEIGHT_QUANTUM_M).round().clamp(0.0, u16::MAX as f32) as u16)
            .collect();
        Heightmaps {
            side,
            color,
            height,
            amodal: amodal.iter().map(|&b| b as u8).collect(),
            visible: visible.iter().map(|&b| b as u8).collect(),
        }
    }

    /// Height of cell `k` in metres.
    pub fn height_m(&self, k: usize) -> f32 {
        self.height[k] as f32 * HEIGHT_QUANTUM_M
    }

    /// Checks that the planes match the side and the side its limit.
    pub fn check(&self) -> Result<(), String> {
        let n = self.side as usize * self.side as usize;
        if self.side == 0 || self.side > MAX_HEIGHTMAP_SIDE {
            return Err(format!(
                "heightmap side {} outside 1..={MAX_HEIGHTMAP_SIDE}",
                self.side
            ));
        }
        if self.color.len() != 3 * n
            || self.height.len() != n
            || self.amodal.len() != n
            || self.visible.len() != n
        {
            return Err(format!("heightmap planes do not match side {}", self.side));
        }
        Ok(())
    }

    /// Appends the raw planes (colour, heights little-endian, amodal, visible).
    pub fn append_raw(&self, out: &mut Vec<u8>) {
        out.extend_from_slice(&self.color);
        for h in &self.height {
            out.extend_from_slice(&h.to_le_bytes());
        }
        out.extend_from_slice(&self.amodal);
        out.extend_from_slice(&self.visible);
    }

    /// Parses raw planes as [`Heightmaps::append_raw`] writes them.
    pub fn from_raw(side: u16, raw: &[u8]) -> Result<Self, String> {
        let n = side as usize * side as usize;
        if raw.len() != Self::raw_len(side) {
            return Err(format!("{} raw bytes for side {side}", raw.len()));
        }
        let (color, rest) = raw.split_at(3 * n);
        let (height, rest) = rest.split_at(2 * n);
        let (amodal, visible) = rest.split_at(n);
        if amodal.iter().chain(visible).any(|&b| b > 1) {
            return Err("mask cells must be 0 or 1".into());
        }
        Ok(Heightmaps {
            side,
            color: color.to_vec(),
            height: height
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
            amodal: amodal.to_vec(),
            visible: visible.to_vec(),
        })
    }
}

/// A whole transition.
#[derive(Debug, Clone, PartialEq)]
pub struct Transition {
    /// Ids, action, Q values, outcome facts, coordinator features.
    pub meta: TransitionMeta,
    /// The state s.
    pub state: Heightmaps,
    /// The next state s′; `None` exactly when the transition is terminal.
    pub next_state: Option<Heightmaps>,
}
