//! One learner update (ARCHITECTURE §5, paper §III-D/E): rewards from outcome facts with the current
//! T_g → TD target R + γ·max over both heads of Q(s′) (no future term once the target is
//! grasped) → Huber loss at the executed pixel and rotation, importance-weighted → optimiser
//! step → |δ| as new priorities. The coordinator trains alongside with binary cross-entropy
//! on the batch's grasp transitions only (argmax grasps, not explored ones).
//!
//! With a target network (`learner.target_network_every`), max Q(s′) is the target network's
//! value at the actor's argmax over both heads (double Q): the plain max of a map of 16 × 224²
//! cells, of which only executed ones are ever trained, sits on spikes, and with γ = 0.5 and
//! terminal success a bootstrapped value near the ceiling makes a failed grasp look as good as
//! a successful one.

use opg_common::action::Action;
use opg_common::action::Primitive;
use opg_common::config::{Config, LearnerConfig, MethodConfig, MethodFamily, NextQSource};
use opg_common::transition::{Heightmaps, OutcomeFacts, TransitionMeta};
use opg_ipc::replay_protocol::Batch;
use opg_ipc::wire;
use opg_policy::coordinator::features_tensor;
use opg_policy::input::states_tensor;
use opg_policy::Policy;
use tch::{Device, Kind, Reduction, Tensor};

use crate::optimizer::{Optimizer, OptimizerSettings};
use opg_common::rewards::{has_future, reward, td_target};

/// Rotations evaluated per forward pass when the learner recomputes max Q(s′).
const RECOMPUTE_CHUNK: i64 = 16;

/// One sampled transition, decoded.
#[derive(Debug, Clone)]
pub struct TrainingItem {
    /// Replay key (for the priority update).
    pub key: u64,
    /// Importance weight.
    pub weight: f32,
    /// Everything but the heightmaps.
    pub meta: TransitionMeta,
    /// s.
    pub state: Heightmaps,
    /// s′ (absent when terminal).
    pub next_state: Option<Heightmaps>,
}

/// Decodes a batch; items that do not decode or do not fit the network come back as
/// (key, reason) and are left out.
pub fn decode_batch(
    batch: &Batch,
    side: i64,
    rotations: i64,
) -> (Vec<TrainingItem>, Vec<(u64, String)>) {
    let mut items = Vec::with_capacity(batch.items.len());
    let mut rejected = Vec::new();
    for item in &batch.items {
        match wire::decode_transition(&item.message) {
            Ok(t) if t.state.side as i64 != side => rejected.push((
                item.key,
                format!("heightmap side {}, the network takes {side}", t.state.side),
            )),
            Ok(t) if t.meta.action.rotation as i64 >= rotations => rejected.push((
                item.key,
                format!(
                    "rotation {} with {rotations} rotations",
                    t.meta.action.rotation
                ),
            )),
            Ok(t) => items.push(TrainingItem {
                key: item.key,
                weight: item.weight,
                meta: t.meta,
                state: t.state,
                next_state: t.next_state,
            }),
            Err(e) => rejected.push((item.key, e.to_string())),
        }
    }
    (items, rejected)
}

/// What one update did.
#[derive(Debug, Clone, PartialEq)]
pub struct StepReport {
    /// The Q-networks' loss: importance-weighted Huber terms and, on rewarded demonstrations,
    /// the large-margin terms, averaged over all terms.
    pub loss: f64,
    /// Demonstrations ranked above the student's own choice in this update
    /// (`learner.teacher_margin_weight`).
    pub margin_rows: usize,
    /// Their weighted large-margin loss, summed (None: no such row).
    pub margin_loss: Option<f64>,
    /// Binary cross-entropy of the coordinator (None: no grasp in the batch).
    pub coordinator_loss: Option<f64>,
    /// Successful grasps among the coordinator's examples in this batch.
    pub coordinator_positives: u64,
    /// The coordinator's examples (argmax grasps) in this batch.
    pub coordinator_examples: u64,
    /// (key, |δ|) for replay.
    pub priorities: Vec<(u64, f64)>,
    /// Rewards the items got.
    pub rewards: Vec<f32>,
    /// TD targets.
    pub targets: Vec<f32>,
    /// Q at the executed actions before the update.
    pub q: Vec<f32>,
}

/// What the TD target needs from s′.
#[derive(Debug, Clone, Copy, PartialEq)]
struct NextValues {
    /// Best grasp Q at s′, for the push reward (compared with T_g).
    grasp_q: f32,
    /// The bootstrapped value: max over both heads, or the target network's double-Q value.
    value: f32,
}

/// The networks with their optimisers and the method's constants.
#[derive(Debug)]
pub struct Trainer {
    policy: Policy,
    /// A lagging copy of the Q-networks that values s′ (None: the recorded plain max).
    target: Option<Policy>,
    /// Q on crops around the trained cells (`learner.loss_crop` where it is exact).
    crop: bool,
    /// Weight of a successful grasp in the coordinator's cross-entropy.
    coordinator_pos_weight: f64,
    dqn_optimizer: Optimizer,
    coordinator_optimizer: Optimizer,
    method: MethodConfig,
    learner: LearnerConfig,
    depth_scale_m: f32,
}

impl Trainer {
    /// Builds the networks (seed libtorch first for a reproducible start) and optimisers.
    pub fn new(config: &Config, device: Device) -> Self {
        let policy = Policy::new(&config.network, config.sim.action_space(), device);
        let l = &config.learner;
        let target = (l.target_network_every > 0).then(|| {
            let target = Policy::new(&config.network, config.sim.action_space(), device);
            target.copy_weights_from(&policy);
            target
        });
        let dqn_optimizer = Optimizer::new(
            policy.dqn_vars(),
            OptimizerSettings {
                kind: l.optimizer,
                learning_rate: l.learning_rate,
                momentum: l.momentum,
                weight_decay: l.weight_decay,
            },
        );
        let coordinator_optimizer = Optimizer::new(
            policy.coordinator_vars(),
            OptimizerSettings {
                kind: opg_common::config::OptimizerKind::Adam,
                learning_rate: l.coordinator_learning_rate,
                momentum: 0.9,
                weight_decay: 0.0,
            },
        );
        // `learner.loss_crop` where a crop is exact (ARCHITECTURE §5), else the whole map.
        let crop = l.loss_crop && policy.dqn().crop_exact();
        if l.loss_crop && !crop {
            tracing::warn!(
                "learner.loss_crop: a crop is exact only for the light trunk with \
                 network.normalisation = \"affine\"; training on whole maps"
            );
        }
        Trainer {
            policy,
            target,
            crop,
            coordinator_pos_weight: 1.0,
            dqn_optimizer,
            coordinator_optimizer,
            method: config.method.clone(),
            learner: config.learner.clone(),
            depth_scale_m: config.network.depth_scale_m,
        }
    }

    /// The networks.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// Balances the coordinator's classes from the counts of its examples so far
    /// (`learner.coordinator_balanced`): a success weighs (failures + 1) / (successes + 1).
    /// Unbalanced, with about one argmax grasp in ten succeeding, the coordinator learned
    /// P(success) < 0.5 everywhere and the coordinator stage pushed at every action (measured:
    /// the learning curve fell from 25 % to 0 % at the stage switch).
    pub fn balance_coordinator(&mut self, successes: u64, examples: u64) {
        let failures = examples.saturating_sub(successes);
        self.coordinator_pos_weight = if self.learner.coordinator_balanced {
            ((failures + 1) as f64 / (successes + 1) as f64).max(1.0)
        } else {
            1.0
        };
    }

    /// The target network, when configured.
    pub fn target(&self) -> Option<&Policy> {
        self.target.as_ref()
    }

    /// The Q-networks' optimiser.
    pub fn dqn_optimizer(&self) -> &Optimizer {
        &self.dqn_optimizer
    }

    /// Both optimisers, mutably (checkpoint restore).
    pub fn optimizers_mut(&mut self) -> (&mut Optimizer, &mut Optimizer) {
        (&mut self.dqn_optimizer, &mut self.coordinator_optimizer)
    }

    /// The coordinator's optimiser.
    pub fn coordinator_optimizer(&self) -> &Optimizer {
        &self.coordinator_optimizer
    }

    /// What each item's TD target needs from its next state; `None` for terminal items.
    fn next_values(&self, items: &[TrainingItem]) -> Vec<Option<NextValues>> {
        let device = self.policy.device();
        match (self.learner.next_q, &self.target) {
            (NextQSource::Recorded, None) => items
                .iter()
                .map(|i| {
                    (!i.meta.terminal).then_some(NextValues {
                        grasp_q: i.meta.next_best_grasp_q,
                        value: i.meta.next_best_push_q.max(i.meta.next_best_grasp_q),
                    })
                })
                .collect(),
            (NextQSource::Recorded, Some(target)) => {
                // Double Q: the actor's argmax, the target network's value there.
                let live_items: Vec<&TrainingItem> =
                    items.iter().filter(|i| live(i).is_some()).collect();
                let mut values = Vec::new();
                if !live_items.is_empty() {
                    let states: Vec<&Heightmaps> =
                        live_items.iter().filter_map(|i| live(i)).collect();
                    let x = states_tensor(&states, self.depth_scale_m, device);
                    let cells: Vec<Vec<Action>> = live_items
                        .iter()
                        .map(|i| vec![i.meta.next_argmax])
                        .collect();
                    let crop = self.learner.loss_crop;
                    let picked = tch::no_grad(|| target.dqn().q_at_cells(&x, &cells, false, crop));
                    values = Vec::try_from(picked.to_device(Device::Cpu)).expect("values");
                }
                let mut values = values.into_iter();
                items
                    .iter()
                    .map(|i| {
                        live(i).map(|_| NextValues {
                            grasp_q: i.meta.next_best_grasp_q,
                            value: values.next().expect("one value per live item"),
                        })
                    })
                    .collect()
            }
            (NextQSource::Recompute, valuer) => {
                let net = valuer.as_ref().unwrap_or(&self.policy);
                let grasp_inside_mask = self.method.grasp_inside_mask;
                items
                    .iter()
                    .map(|i| {
                        let s = states_tensor(&[live(i)?], self.depth_scale_m, device);
                        let (p, g) = net.dqn().best_q(&s, RECOMPUTE_CHUNK, grasp_inside_mask)[0];
                        Some(NextValues {
                            grasp_q: g,
                            value: p.max(g),
                        })
                    })
                    .collect()
            }
        }
    }

    /// One update on `items` with the current T_g, in the algorithm's order: TD targets →
    /// loss rows at the executed actions (and grasp twins) → rows outside the target's mask →
    /// optimise → sync the target network → priorities; then the coordinator's step.
    pub fn step(&mut self, items: &[TrainingItem], t_g: f32) -> StepReport {
        assert!(!items.is_empty(), "an update needs items");
        let (rewards, targets) = self.targets(items, t_g);
        let rows = self.loss_rows(items, &rewards, &targets);
        let loss = rows.loss_sum / rows.terms as f64;
        self.optimise(&loss);
        self.sync_target();

        // Priorities and the report: the executed actions, not their twins.
        let q = rows.q.narrow(0, 0, items.len() as i64);
        let q_values: Vec<f32> = Vec::try_from(q.detach().to_device(Device::Cpu)).expect("q");
        let priorities = items
            .iter()
            .zip(q_values.iter().zip(&targets))
            .map(|(i, (q, y))| (i.key, (q - y).abs() as f64))
            .collect();
        let coordinator_loss = self.coordinator_step(items);
        let (coordinator_positives, coordinator_examples) =
            coordinator_counts(items, &self.learner, &self.method);
        StepReport {
            loss: loss.double_value(&[]),
            margin_rows: rows.margin_rows,
            margin_loss: rows.margin_loss.map(|m| m.double_value(&[])),
            coordinator_loss,
            coordinator_positives,
            coordinator_examples,
            priorities,
            rewards,
            targets,
            q: q_values,
        }
    }

    /// Each item's reward from its outcome facts and the current T_g, and its TD target.
    fn targets(&self, items: &[TrainingItem], t_g: f32) -> (Vec<f32>, Vec<f32>) {
        let m = &self.method;
        let next = self.next_values(items);
        let mut rewards = Vec::with_capacity(items.len());
        let mut targets = Vec::with_capacity(items.len());
        for (item, next) in items.iter().zip(&next) {
            // A terminal transition has no s′: its push reward cannot depend on one.
            let next_grasp_q = next.map_or(f32::NEG_INFINITY, |n| n.grasp_q);
            let r = reward(&item.meta.outcome, next_grasp_q, t_g, m);
            let best_next = next.map_or(0.0, |n| n.value);
            rewards.push(r);
            let primitive = item.meta.action.primitive;
            // GTI's scheme also drops the future term of an action that changed nothing.
            let no_future = next.is_none() || !has_future(&item.meta.outcome, m);
            targets.push(td_target(r, best_next, no_future, primitive, m));
        }
        (rewards, targets)
    }

    /// The weighted Huber loss at the executed actions (and their grasp twins) towards their
    /// targets, at each grasp row's cells outside the target's mask towards 0
    /// (`learner.grasp_outside_negatives`), and the large-margin terms of rewarded
    /// demonstrations (`learner.teacher_margin_weight`), all read in one pass
    /// (`learner.loss_crop`: on crops).
    fn loss_rows(&self, items: &[TrainingItem], rewards: &[f32], targets: &[f32]) -> LossRows {
        let device = self.policy.device();
        let executed: Vec<Action> = items.iter().map(|i| i.meta.action).collect();
        let rotations = self.policy.dqn().shape().rotations as u8;
        let (actions, source) = training_rows(&executed, rotations, self.learner.grasp_twins);
        let outside = self.outside_mask_actions(items, &actions, &source);
        let margins = self.margin_rows(items, rewards);
        // Row r reads its action first, then its outside cells; then one row per margin term
        // reads the student's action (at its own rotation).
        let cells: Vec<Vec<Action>> = actions
            .iter()
            .zip(&outside)
            .map(|(a, o)| std::iter::once(*a).chain(o.iter().copied()).collect())
            .chain(margins.iter().map(|&(_, student)| vec![student]))
            .collect();
        let states: Vec<&Heightmaps> = source
            .iter()
            .chain(margins.iter().map(|(b, _)| b))
            .map(|&b| &items[b].state)
            .collect();
        let x = states_tensor(&states, self.depth_scale_m, device);
        let values = self.policy.dqn().q_at_cells(&x, &cells, true, self.crop);
        let mut first = Vec::with_capacity(actions.len());
        let mut rest = Vec::new();
        let mut at = 0i64;
        for row in &cells[..actions.len()] {
            first.push(at);
            rest.extend(at + 1..at + row.len() as i64);
            at += row.len() as i64;
        }
        // The margin rows follow, one cell each.
        let student_at: Vec<i64> = (at..at + margins.len() as i64).collect();
        let pick =
            |index: &[i64]| values.index_select(0, &Tensor::from_slice(index).to_device(device));
        let weights = |w: Vec<f32>| Tensor::from_slice(&w).to_device(device);
        let delta = self.learner.huber_delta;
        let q = pick(&first);
        let y = Tensor::from_slice(&source.iter().map(|&b| targets[b]).collect::<Vec<_>>())
            .to_device(device);
        let w = weights(source.iter().map(|&b| items[b].weight).collect());
        let mut loss_sum = (q.huber_loss(&y, Reduction::None, delta) * w).sum(Kind::Float);
        if !rest.is_empty() {
            let q_out = pick(&rest);
            let w_out = weights(
                source
                    .iter()
                    .zip(&outside)
                    .flat_map(|(&b, o)| std::iter::repeat_n(items[b].weight, o.len()))
                    .collect(),
            );
            let zeros = q_out.zeros_like();
            loss_sum += (q_out.huber_loss(&zeros, Reduction::None, delta) * w_out).sum(Kind::Float);
        }
        let margin_loss = (!margins.is_empty()).then(|| {
            // Executed rows come first in item order, so item b's Q(a_E) is q[b].
            let demonstrated: Vec<i64> = margins.iter().map(|&(b, _)| b as i64).collect();
            let q_teacher = q.index_select(0, &Tensor::from_slice(&demonstrated).to_device(device));
            let q_student = pick(&student_at);
            let w_margin = weights(margins.iter().map(|&(b, _)| items[b].weight).collect());
            let l = self.learner.teacher_margin as f64;
            let lambda = self.learner.teacher_margin_weight as f64;
            ((q_student + l - q_teacher).relu() * w_margin).sum(Kind::Float) * lambda
        });
        if let Some(m) = &margin_loss {
            loss_sum += m;
        }
        LossRows {
            q,
            loss_sum,
            terms: actions.len() + rest.len() + margins.len(),
            margin_rows: margins.len(),
            margin_loss,
        }
    }

    /// The demonstrations that get a large-margin term (`learner.teacher_margin_weight` > 0):
    /// a teacher's transitions whose action earned a reward — a grasp that took the target, a
    /// push with a positive reward — where the policy's own argmax differs. Returns (item,
    /// the student's action).
    fn margin_rows(&self, items: &[TrainingItem], rewards: &[f32]) -> Vec<(usize, Action)> {
        if self.learner.teacher_margin_weight <= 0.0 {
            return Vec::new();
        }
        items
            .iter()
            .zip(rewards)
            .enumerate()
            .filter_map(|(b, (item, &r))| {
                let m = &item.meta;
                let student = m.student_best.filter(|_| m.teacher.is_some())?;
                let worked = match m.outcome {
                    OutcomeFacts::Grasp { target_grasped, .. } => target_grasped,
                    OutcomeFacts::Push { .. } => r > 0.0,
                };
                (worked && student != m.action && student.primitive == m.action.primitive)
                    .then_some((b, student))
            })
            .collect()
    }

    /// Per training row, the grasps at cells just outside the target's mask near the row's
    /// grasp, at its rotation (`learner.grasp_outside_negatives`; none for push rows), drawn
    /// from the item, the update count and the row so that a resumed run draws the same.
    fn outside_mask_actions(
        &self,
        items: &[TrainingItem],
        actions: &[Action],
        source: &[usize],
    ) -> Vec<Vec<Action>> {
        let step = self.dqn_optimizer.steps();
        actions
            .iter()
            .zip(source)
            .enumerate()
            .map(|(row, (a, &b))| {
                if a.primitive != Primitive::Grasp {
                    return Vec::new();
                }
                let seed = items[b].key
                    ^ step.wrapping_mul(opg_common::seeds::GOLDEN_GAMMA)
                    ^ (row as u64) << 56;
                let state = &items[b].state;
                outside_mask_cells(
                    &state.amodal,
                    state.side as usize,
                    (a.row, a.col),
                    self.learner.grasp_outside_negatives,
                    seed,
                )
                .into_iter()
                .map(|(r, c)| Action {
                    row: r,
                    col: c,
                    ..*a
                })
                .collect()
            })
            .collect()
    }

    /// One optimiser step of the Q-networks on `loss`.
    fn optimise(&mut self, loss: &Tensor) {
        self.dqn_optimizer.zero_grad();
        loss.backward();
        self.dqn_optimizer.step();
    }

    /// Copies the online weights into the target network every `learner.target_network_every`
    /// updates.
    fn sync_target(&self) {
        let every = self.learner.target_network_every;
        if let Some(target) = &self.target {
            if every > 0 && self.dqn_optimizer.steps() % every == 0 {
                target.copy_weights_from(&self.policy);
            }
        }
    }

    /// Binary cross-entropy on the grasp transitions: did grasping from these features succeed.
    fn coordinator_step(&mut self, items: &[TrainingItem]) -> Option<f64> {
        let (features, labels): (Vec<_>, Vec<f32>) = items
            .iter()
            .filter_map(|i| match i.meta.outcome {
                // Explored grasps did not go where the features' best grasp Q points.
                OutcomeFacts::Grasp { target_grasped, .. }
                    if i.meta.action.primitive == Primitive::Grasp
                        && coordinator_example(i, &self.learner, &self.method) =>
                {
                    Some((i.meta.coordinator, if target_grasped { 1.0 } else { 0.0 }))
                }
                _ => None,
            })
            .unzip();
        if features.is_empty() {
            return None;
        }
        let device = self.policy.device();
        let x = features_tensor(&features, device);
        let y = Tensor::from_slice(&labels).to_device(device);
        let logits = self.policy.coordinator().logits(&x);
        let pos_weight =
            Tensor::from_slice(&[self.coordinator_pos_weight as f32]).to_device(device);
        let loss = logits.binary_cross_entropy_with_logits::<Tensor>(
            &y,
            None,
            Some(pos_weight),
            Reduction::Mean,
        );
        self.coordinator_optimizer.zero_grad();
        loss.backward();
        self.coordinator_optimizer.step();
        Some(loss.double_value(&[]))
    }
}

/// The loss rows of one update: the executed actions and their grasp twins.
struct LossRows {
    /// Q at each row's action, `[rows]` (the executed actions first, in item order).
    q: Tensor,
    /// Σ weight · Huber over the rows and the outside-mask cells.
    loss_sum: Tensor,
    /// How many terms `loss_sum` adds up.
    terms: usize,
    /// Large-margin terms in `loss_sum`.
    margin_rows: usize,
    /// Their weighted sum, λ included (None: none).
    margin_loss: Option<Tensor>,
}

/// The grasps the coordinator learns from (argmax grasps, not explored ones): (successes,
/// examples), counted per sampled item.
fn coordinator_counts(
    items: &[TrainingItem],
    learner: &LearnerConfig,
    method: &MethodConfig,
) -> (u64, u64) {
    let learned = || {
        items
            .iter()
            .filter(move |i| coordinator_example(i, learner, method))
    };
    let examples = learned()
        .filter(|i| i.meta.action.primitive == Primitive::Grasp)
        .count() as u64;
    let positives = learned()
        .filter(|i| {
            matches!(
                i.meta.outcome,
                OutcomeFacts::Grasp {
                    target_grasped: true,
                    ..
                }
            )
        })
        .count() as u64;
    (positives, examples)
}

/// Whether the coordinator learns from this item (if it is a grasp): the policy's own argmax
/// grasps, executed or, with `learner.coordinator_counterfactuals`, tried on a clone; under
/// GTI (`method.family`) only those that were target-oriented (their cell in the convex hull
/// of the target's mask), as GTI's coordinator collects its data.
fn coordinator_example(i: &TrainingItem, learner: &LearnerConfig, method: &MethodConfig) -> bool {
    let oriented = method.family != MethodFamily::Gti || i.meta.outcome.gti().cells_on_target > 0;
    // A relabelled copy carries the original target's features, not its grasped object's.
    !i.meta.explored
        && !i.meta.relabelled
        && (learner.coordinator_counterfactuals || !i.meta.counterfactual)
        && oriented
}

/// The rows an update trains: every executed action, then with `twins` each grasp's twin
/// turned 180° (rotation k + R/2 mod R, same cell: the same physical grasp for a parallel-jaw
/// gripper; `learner.grasp_twins`). Returns the rows and, per row, the index of the action it
/// comes from (whose target and weight it takes).
pub fn training_rows(executed: &[Action], rotations: u8, twins: bool) -> (Vec<Action>, Vec<usize>) {
    let mut rows = executed.to_vec();
    let mut source: Vec<usize> = (0..executed.len()).collect();
    if twins {
        for (b, a) in executed.iter().enumerate() {
            if a.primitive == Primitive::Grasp {
                let rotation =
                    ((a.rotation as u16 + rotations as u16 / 2) % rotations as u16) as u8;
                rows.push(Action { rotation, ..*a });
                source.push(b);
            }
        }
    }
    (rows, source)
}

/// Up to `k` distinct cells outside the amodal mask `mask` (0/1, `side` × `side`) within 12 cells
/// (Chebyshev) of `at`, drawn deterministically from `seed` (a resumed run draws the same).
pub fn outside_mask_cells(
    mask: &[u8],
    side: usize,
    at: (u16, u16),
    k: usize,
    seed: u64,
) -> Vec<(u16, u16)> {
    const RADIUS: i64 = 12;
    let mut stream = opg_common::seeds::SplitMix64::new(seed);
    let mut next = move || stream.next();
    let mut cells = Vec::with_capacity(k);
    for _ in 0..8 * k {
        if cells.len() == k {
            break;
        }
        let span = (2 * RADIUS + 1) as u64;
        let r = at.0 as i64 + (next() % span) as i64 - RADIUS;
        let c = at.1 as i64 + (next() % span) as i64 - RADIUS;
        if r < 0 || c < 0 || r >= side as i64 || c >= side as i64 {
            continue;
        }
        let cell = (r as u16, c as u16);
        if mask[r as usize * side + c as usize] == 0 && !cells.contains(&cell) {
            cells.push(cell);
        }
    }
    cells
}

/// s′ of a non-terminal item.
fn live(i: &TrainingItem) -> Option<&Heightmaps> {
    i.next_state.as_ref().filter(|_| !i.meta.terminal)
}
