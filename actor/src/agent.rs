//! One actor process (DESIGN §2): observe → the target's amodal mask (`method.amodal`: the
//! simulator's exact one, the amodal module's prediction, or the visible mask) → Q maps at 16 rotations → action type (ε-greedy in the first
//! stage, the coordinator after) → argmax pixel and rotation (a share of the grasps placed
//! inside the target's mask instead: `actor.grasp_exploration`; in a share of episodes a
//! teacher chooses instead: `actor.teacher`, [`crate::teacher`]) → primitive in physics →
//! outcome facts → transition to replay and an action report to the learner; new weights and
//! control between actions.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use opg_common::config::{Config, TeacherChoice};
use opg_common::coordinator::coordinator_features;
use opg_common::learner_protocol::{ActionReport, ControlRecord};
use opg_common::wire::{
    ActionRecord, Heightmaps, OutcomeFacts, PrimitiveKind, Transition, TransitionMeta,
};
use opg_policy::broadcast::{ActionReporter, PolicyListener};
use opg_policy::input::states_tensor;
use opg_policy::net::grasps_inside_mask;
use opg_policy::Policy;
use opg_replay::client::ReplayAdder;
use serde::Serialize;
use tch::Tensor;

use crate::decide::{best_qs, choose, explore_grasp, next_state_best, Choice, DecisionContext};
use crate::episode::{AttemptEnd, Episodes};
use crate::evaluate::{TrialPolicy, TrialState};
use crate::metrics::ActorMetrics;
use crate::sim::{Action, ObjectMasks, Observation, Perception, Primitive};
use crate::target_mask::{MaskSource, TargetView};
use crate::teacher;

/// A teacher's action as the actor records it: the policy's Q at that action (so its TD error
/// is the policy's), not explored.
fn choice_of(action: Action, q: &Tensor) -> Choice {
    let primitive = match action.primitive {
        Primitive::Push => PrimitiveKind::Push,
        Primitive::Grasp => PrimitiveKind::Grasp,
    };
    let (rotation, row, col) = (action.rotation as i64, action.row as i64, action.col as i64);
    let head = opg_policy::net::head_index(primitive);
    Choice {
        primitive,
        rotation,
        row,
        col,
        q: q.double_value(&[rotation, head, row, col]) as f32,
        explored: false,
    }
}

/// How long an actor ahead of the learner waits before it looks again.
const PACE_WAIT: Duration = Duration::from_millis(20);

/// Whether the run's actions are ahead of what the learner has consumed at
/// `replay.samples_per_insert` samples per action, beyond the error buffer and the minimum
/// size (`actor.pace_to_learner`). On a machine where actors and learner share the cores this
/// keeps the learner's share of the CPU: measured on 2 cores without it, 2 actors ran at 6
/// actions/s and starved the learner to 1.2 updates/s (0.25 updates per action).
pub fn ahead_of_learner(config: &Config, control: &ControlRecord) -> bool {
    let r = &config.replay;
    if !config.actor.pace_to_learner || r.samples_per_insert <= 0.0 {
        return false;
    }
    let consumed = control.updates as f64 * config.learner.batch_size as f64;
    let allowed = (consumed + r.error_buffer) / r.samples_per_insert + r.min_size_to_sample as f64;
    control.global_iteration as f64 >= allowed
}

/// What the process was asked to do.
#[derive(Debug, Clone)]
pub struct ActorOptions {
    /// This actor's id (distinct per actor of a run).
    pub actor_id: u32,
    /// Stop after this many actions (None: until shutdown).
    pub max_actions: Option<u64>,
}

/// What a run did.
#[derive(Debug, Clone, Serialize)]
pub struct ActorSummary {
    /// Actions taken.
    pub actions: u64,
    /// Target attempts ended.
    pub attempts: u64,
    /// Of which the target was retrieved.
    pub retrieved: u64,
    /// Newest weights version used.
    pub weights_version: u64,
}

/// What the actor says once it is up.
#[derive(Debug, Clone, Serialize)]
pub struct ActorReady {
    /// The Prometheus endpoint.
    pub metrics_addr: String,
    /// Weights version it starts with.
    pub weights_version: u64,
}

/// The state the decision is made on.
struct Decision {
    obs: Observation,
    /// The simulator's exact masks: the rewards' facts.
    truth: ObjectMasks,
    /// What the policy perceives: its A plane, the coordinator's mask and occlusion.
    view: TargetView,
    state: Heightmaps,
    q: Tensor,
}

/// What an actor observes with.
struct Senses<'a> {
    perception: &'a Perception,
    masks: &'a MaskSource,
    policy: &'a Policy,
    config: &'a Config,
    metrics: &'a ActorMetrics,
}

/// Observes the scene for `target` and infers its Q maps (grasps restricted to the target's
/// mask under `method.grasp_inside_mask`), booking render, amodal and inference time.
fn observe(
    sim: &crate::sim::Simulator,
    target: usize,
    senses: &Senses<'_>,
) -> anyhow::Result<Decision> {
    let Senses {
        perception,
        masks,
        policy,
        config,
        metrics,
    } = *senses;
    let t = Instant::now();
    let obs = perception.observe(sim);
    let truth = perception.masks(sim, &obs, target)?;
    metrics.seconds("render").inc_by(t.elapsed().as_secs_f64());
    let t = Instant::now();
    let view = masks.view(perception, &obs, &truth)?;
    let state = view.wire_heightmaps(&obs);
    metrics.seconds("amodal").inc_by(t.elapsed().as_secs_f64());
    let t = Instant::now();
    let x = states_tensor(&[&state], config.network.depth_scale_m, policy.device());
    let mut q = policy.dqn().infer(&x);
    if config.method.grasp_inside_mask {
        q = grasps_inside_mask(&q, &x);
    }
    metrics
        .seconds("inference")
        .inc_by(t.elapsed().as_secs_f64());
    Ok(Decision {
        obs,
        truth,
        view,
        state,
        q,
    })
}

fn primitive_of(kind: PrimitiveKind) -> Primitive {
    match kind {
        PrimitiveKind::Push => Primitive::Push,
        PrimitiveKind::Grasp => Primitive::Grasp,
    }
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Runs an actor until `shutdown` or `max_actions`.
pub fn run(
    config: &Config,
    options: &ActorOptions,
    shutdown: Arc<AtomicBool>,
    on_ready: impl FnOnce(&ActorReady),
) -> anyhow::Result<ActorSummary> {
    let a = &config.actor;
    let device = opg_policy::device::set_up("actor.device", &a.device, a.threads)
        .map_err(anyhow::Error::msg)?;
    let side = config.sim.heightmap_side() as i64;
    let policy = Policy::new(&config.network, side, device);
    let masks = MaskSource::from_config(&config.method, device)?;
    let metrics = ActorMetrics::new(options.actor_id);
    let endpoint = opg_common::metrics::serve(&a.metrics_addr, metrics.registry.clone())
        .with_context(|| format!("serving metrics on {}", a.metrics_addr))?;
    let name = format!("opg-actor-{}", options.actor_id);
    let mut listener = PolicyListener::connect(config, &name)?;
    let reporter = ActionReporter::connect(config, &format!("{name}-reports"))?;
    let mut adder = ReplayAdder::connect(
        config,
        &format!("{name}-replay"),
        Duration::from_secs(a.replay_timeout_s),
    )?
    .with_stop_flag(shutdown.clone());
    let incarnation = now_ns() ^ ((std::process::id() as u64) << 32);

    // The learner's first weights and control record, before any action.
    let started = Instant::now();
    let mut version = 0u64;
    let mut control: Option<ControlRecord> = None;
    while version == 0 || control.is_none() {
        if shutdown.load(Ordering::Relaxed) {
            return Ok(ActorSummary {
                actions: 0,
                attempts: 0,
                retrieved: 0,
                weights_version: 0,
            });
        }
        if let Some(w) = listener.latest_weights()? {
            policy
                .load_safetensors(&w.safetensors, &format!("weights v{}", w.version))
                .context("loading broadcast weights")?;
            version = w.version;
        }
        if let Some(c) = listener.latest_control()? {
            control = Some(c);
        }
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(a.wait_for_learner_s),
            "no weights and control record from the learner within {} s",
            a.wait_for_learner_s
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut control = control.expect("waited for it");
    on_ready(&ActorReady {
        metrics_addr: endpoint.addr.to_string(),
        weights_version: version,
    });
    metrics.weights_version.set(version as i64);

    let perception = Perception::new(&config.sim);
    let senses = Senses {
        perception: &perception,
        masks: &masks,
        policy: &policy,
        config,
        metrics: &metrics,
    };
    let t = Instant::now();
    let mut episodes = Episodes::new(config, options.actor_id, &control, &perception)?;
    metrics.seconds("sim").inc_by(t.elapsed().as_secs_f64());
    let m = &config.method;
    let mut summary = ActorSummary {
        actions: 0,
        attempts: 0,
        retrieved: 0,
        weights_version: version,
    };
    let mut cached: Option<(Decision, u64)> = None;
    // `actor.teacher`: drawn once per episode; it plays every action of the episodes it got.
    let oracle = MaskSource::Oracle;
    let mut teacher: Option<Box<dyn TrialPolicy + '_>> = None;
    let mut teacher_drawn_for: Option<u64> = None;

    while !shutdown.load(Ordering::Relaxed)
        && options.max_actions.is_none_or(|k| summary.actions < k)
    {
        // New weights and schedule between actions.
        if let Some(w) = listener.latest_weights()? {
            match policy.load_safetensors(&w.safetensors, &format!("weights v{}", w.version)) {
                Ok(()) => {
                    version = w.version;
                    metrics.weights_version.set(version as i64);
                }
                Err(e) => tracing::warn!("kept weights v{version}: {e}"),
            }
        }
        if let Some(c) = listener.latest_control()? {
            control = c;
        }
        metrics
            .policy_lag
            .set(control.weights_version.saturating_sub(version) as i64);
        if ahead_of_learner(config, &control) {
            // Every actor reads the same counters, so they all wait alike (fair, unlike a
            // replay that holds inserts; see `replay.block_inserts`).
            let t = Instant::now();
            std::thread::sleep(PACE_WAIT);
            metrics.seconds("paced").inc_by(t.elapsed().as_secs_f64());
            continue;
        }

        // The state: reuse the previous next-state maps when target and weights are unchanged.
        let target = episodes.target;
        let decision = match cached.take() {
            Some((d, v)) if v == version && d.truth.index == target => d,
            _ => observe(&episodes.sim, target, &senses)?,
        };

        // Action type, then the argmax of that head.
        let (best_push, best_grasp) = best_qs(&decision.q);
        let features = coordinator_features(
            &decision.view.amodal_heightmap,
            &decision.obs.heightmap.height,
            side as usize,
            decision.view.occlusion_ratio,
            best_push,
            best_grasp,
            episodes.grasp_failures,
            m.boundary_strip_px,
            m.occupied_height_m,
        );
        let context = DecisionContext::new(
            m,
            control.stage,
            control.coordinator_ready,
            control.epsilon,
            control.t_g,
        );
        if a.teacher != TeacherChoice::None && teacher_drawn_for != Some(episodes.episode_id) {
            teacher_drawn_for = Some(episodes.episode_id);
            teacher = (episodes.uniform() < a.teacher_share)
                .then(|| crate::teacher::for_episode(a.teacher, config, &oracle))
                .flatten();
        }
        let demonstration = teacher
            .is_some()
            .then(|| teacher::wire_teacher(a.teacher))
            .flatten();
        let choice = match teacher.as_mut() {
            Some(t) => {
                let state = TrialState {
                    config,
                    perception: &perception,
                    sim: &episodes.sim,
                    obs: &decision.obs,
                    truth: &decision.truth,
                    target,
                    grasp_failures: episodes.grasp_failures,
                    step: episodes.step,
                };
                let action = t.act(&state).context("the teacher's action")?;
                choice_of(action, &decision.q)
            }
            None => {
                // An empty perceived mask (a hidden target) pushes: crate::decide's rule.
                let seen = decision.view.sees_target();
                let mut choice = choose(&policy, &decision.q, &features, seen, context, || {
                    episodes.uniform()
                });
                if choice.primitive == PrimitiveKind::Grasp
                    && a.grasp_exploration > 0.0
                    && episodes.uniform() < a.grasp_exploration
                {
                    let mask = &decision.view.amodal_heightmap;
                    if let Some(explored) =
                        explore_grasp(&decision.q, mask, side as usize, || episodes.uniform())
                    {
                        choice = explored;
                    }
                }
                choice
            }
        };
        let Choice {
            primitive: kind,
            rotation: k,
            row,
            col,
            q: predicted_q,
            explored,
        } = choice;
        let action = Action {
            primitive: primitive_of(kind),
            row: row as usize,
            col: col as usize,
            rotation: k as usize,
        };

        let t = Instant::now();
        let outcome = episodes
            .sim
            .execute(action, &decision.obs.heightmap)
            .context("executing the primitive")?;
        metrics.seconds("sim").inc_by(t.elapsed().as_secs_f64());
        episodes.step += 1;

        let grasped_target = outcome.grasped == Some(target);
        let target_in_scene = episodes.sim.in_scene().any(|i| i == target);
        let next = if target_in_scene {
            Some(observe(&episodes.sim, target, &senses)?)
        } else {
            None
        };
        // A terminal transition records zeros: nothing reads them.
        let next_best = next.as_ref().map(|d| next_state_best(&d.q));
        let (next_push, next_grasp) = next_best.map_or((0.0, 0.0), |b| (b.push_q, b.grasp_q));
        let cell = row as usize * side as usize + col as usize;
        // The reward's facts are the simulator's, whatever mask the policy perceives.
        let decision_inside = decision.truth.amodal_heightmap.bits[cell];
        let facts = match kind {
            PrimitiveKind::Grasp => OutcomeFacts::Grasp {
                target_grasped: grasped_target,
                inside_amodal: decision_inside,
            },
            PrimitiveKind::Push => OutcomeFacts::Push {
                occlusion_before: decision.truth.occlusion_ratio,
                // A target pushed out of view counts as fully occluded.
                occlusion_after: next.as_ref().map_or(1.0, |d| d.truth.occlusion_ratio),
            },
        };
        // No future term once the target is gone: grasped (the paper's case) or lost.
        let terminal = next.is_none();
        let meta = TransitionMeta {
            actor_id: options.actor_id,
            scene_id: episodes.scene_id,
            episode_id: episodes.episode_id,
            step: episodes.step - 1,
            global_iteration: control.global_iteration,
            policy_version: version,
            sent_at_ns: 0,
            action: ActionRecord {
                primitive: kind,
                rotation: k as u8,
                row: row as u16,
                col: col as u16,
                explored,
            },
            predicted_q,
            next_best_push_q: next_push,
            next_best_grasp_q: next_grasp,
            next_argmax: next_best.map_or(
                ActionRecord {
                    primitive: PrimitiveKind::Grasp,
                    rotation: 0,
                    row: 0,
                    col: 0,
                    explored: false,
                },
                |b| b.argmax,
            ),
            outcome: facts,
            coordinator: features,
            terminal,
            side: side as u16,
            has_next_state: !terminal,
            teacher: demonstration,
        };
        let transition = Transition {
            meta,
            state: decision.state,
            next_state: next.as_ref().map(|d| d.state.clone()),
        };
        match adder.add(&transition) {
            Ok(()) => {}
            // Told to stop while replay (stopping too) was away: this last one is not delivered.
            Err(opg_replay::client::ClientError::Stopped) => break,
            Err(e) => return Err(e).context("sending the transition to replay"),
        }
        summary.actions += 1;
        reporter.report(&ActionReport {
            actor_id: options.actor_id,
            incarnation,
            sequence: summary.actions,
            primitive: kind,
            next_best_grasp_q: if terminal { f32::NAN } else { next_grasp },
        })?;
        metrics.actions.inc();
        if kind == PrimitiveKind::Grasp {
            let result = match (grasped_target, outcome.grasped, decision_inside) {
                (true, _, _) => "target",
                (false, Some(_), _) => "other_object",
                (false, None, true) => "inside_mask",
                (false, None, false) => "outside",
            };
            let how = match (demonstration, explored) {
                (Some(_), _) => "teacher",
                (None, true) => "explored",
                (None, false) => "argmax",
            };
            metrics.grasps.with_label_values(&[result, how]).inc();
            if !grasped_target {
                episodes.grasp_failures += 1;
            }
        }

        // Attempt bookkeeping.
        let end = if grasped_target {
            Some(AttemptEnd::Retrieved)
        } else if !target_in_scene {
            Some(AttemptEnd::Lost)
        } else if episodes.step >= config.actor.attempt_max_actions {
            Some(AttemptEnd::OutOfActions)
        } else {
            None
        };
        match end {
            Some(end) => {
                summary.attempts += 1;
                if end == AttemptEnd::Retrieved {
                    summary.retrieved += 1;
                }
                metrics.record_attempt(end == AttemptEnd::Retrieved);
                let scene_before = episodes.scene_id;
                let t = Instant::now();
                episodes.end_attempt(end, &control, &perception)?;
                metrics.seconds("sim").inc_by(t.elapsed().as_secs_f64());
                if episodes.scene_id != scene_before {
                    metrics.scenes.inc();
                }
            }
            None => cached = next.map(|d| (d, version)),
        }
    }
    summary.weights_version = version;
    Ok(summary)
}
