//! One actor process (ARCHITECTURE §2): **observe** (the target's amodal mask under
//! `method.amodal`: the simulator's exact one, the amodal module's prediction, or the visible
//! mask; Q maps at every rotation) → **decide** (action type: ε-greedy in the first stage, the
//! coordinator after; then the argmax cell and rotation (a share of the grasps placed
//! inside the target's mask instead: `actor.grasp_exploration`; in a share of episodes a
//! teacher chooses instead: `actor.teacher`, [`opg_play::teacher`]) → **act** (the primitive
//! in physics, the next state) → **report** (the outcome facts in a transition to replay, an
//! action report to the learner); new weights and control between actions.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use opg_common::action::Primitive;
use opg_common::config::{Config, TeacherChoice};
use opg_common::coordinator::{features_for, CoordinatorFeatures};
use opg_common::transition::{Heightmaps, OutcomeFacts, Teacher, Transition, TransitionMeta};
use opg_ipc::broadcast::{ActionReporter, PolicyListener};
use opg_ipc::learner_protocol::{ActionReport, ControlRecord};
use opg_policy::input::states_tensor;
use opg_policy::restrict::Restrictions;
use opg_policy::Policy;
use opg_replay::client::ReplayAdder;
use serde::Serialize;
use tch::Tensor;

use crate::episode::{AttemptEnd, Episodes};
use crate::metrics::ActorMetrics;
use opg_play::decide::{best_qs, choose, explore_grasp, next_state_best, Choice, DecisionContext};
use opg_play::evaluate::{TrialPolicy, TrialState};
use opg_play::explorer::Explorer;
use opg_sim::{Action, ObjectMasks, Observation, Outcome, Perception};

use opg_play::repeat_guard::RepeatGuard;
use opg_play::target_mask::{MaskSource, TargetView};
use opg_play::teacher;

/// How long an actor ahead of the learner waits before it looks again.
const PACE_WAIT: Duration = Duration::from_millis(20);

/// Whether the run's actions are ahead of what the learner has sampled at
/// `replay.samples_per_insert` samples per action, beyond the error buffer and the minimum
/// size (`actor.pace_to_learner`): replay's own insert-side admission, on the counts replay
/// last reported (the learner forwards them in the control record). On a machine where actors
/// and learner share the cores this keeps the learner's share of the CPU: measured on 2 cores
/// without it, 2 actors ran at 6 actions/s and starved the learner to 1.2 updates/s (0.25
/// updates per action). Replay's counts, not the learner's updates: a learner resumed from
/// its checkpoint has fewer updates than replay has served, and pacing on them once left the
/// actors waiting for updates while the learner waited for inserts.
pub fn ahead_of_learner(config: &Config, control: &ControlRecord) -> bool {
    let r = &config.replay;
    if !config.actor.pace_to_learner || r.samples_per_insert <= 0.0 {
        return false;
    }
    let mut limiter = opg_replay::rate_limiter::RateLimiter::for_replay(r);
    limiter.set_counts(control.replay.inserts, control.replay.samples);
    limiter.can_insert() == opg_replay::rate_limiter::Admission::WaitForRatio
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

/// Observes the scene for `target` and infers its Q maps with the decision rules' restrictions
/// ([`Restrictions`]), booking render, amodal, inference and restriction time.
fn observe(
    sim: &opg_sim::Simulator,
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
    let restrictions = Restrictions::of(config);
    let q = policy
        .dqn()
        .infer_within(&x, restrictions.region(&x).as_ref());
    metrics
        .seconds("inference")
        .inc_by(t.elapsed().as_secs_f64());
    let t = Instant::now();
    let q = restrictions.apply(&q, &x);
    metrics
        .seconds("restrictions")
        .inc_by(t.elapsed().as_secs_f64());
    Ok(Decision {
        obs,
        truth,
        view,
        state,
        q,
    })
}

fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The learner's side of an actor: weights and control in, action reports out.
struct Learner {
    listener: PolicyListener,
    reporter: ActionReporter,
    /// This process start, so the learner tells a restarted actor's reports from old ones.
    incarnation: u64,
    /// The weights version the policy holds.
    version: u64,
    control: ControlRecord,
}

impl Learner {
    /// Connects and waits for the learner's first weights and control record; `None` when
    /// told to stop first.
    fn connect(
        config: &Config,
        name: &str,
        policy: &Policy,
        metrics: &ActorMetrics,
        shutdown: &AtomicBool,
    ) -> anyhow::Result<Option<Self>> {
        let mut listener = PolicyListener::connect(config, name, metrics.rejected.clone())?;
        let reporter = ActionReporter::connect(config, &format!("{name}-reports"))?;
        let wait = Duration::from_secs(config.actor.wait_for_learner_s);
        let started = Instant::now();
        let mut version = 0u64;
        let mut control: Option<ControlRecord> = None;
        while version == 0 || control.is_none() {
            if shutdown.load(Ordering::Relaxed) {
                return Ok(None);
            }
            if let Some(w) = listener.latest_weights()? {
                // Weights that do not load are skipped; the next broadcast brings others.
                match policy.load_safetensors(&w.safetensors, &format!("weights v{}", w.version)) {
                    Ok(()) => version = w.version,
                    Err(e) => listener.skip_unloadable(w.version, &e),
                }
            }
            if let Some(c) = listener.latest_control()? {
                control = Some(c);
            }
            anyhow::ensure!(
                started.elapsed() < wait,
                "no weights and control record from the learner within {} s",
                wait.as_secs()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(Some(Learner {
            listener,
            reporter,
            incarnation: now_ns() ^ ((std::process::id() as u64) << 32),
            version,
            control: control.expect("waited for it"),
        }))
    }

    /// The action report of the action `meta` records, the `sequence`-th of this process.
    fn report(&self, actor_id: u32, sequence: u64, meta: &TransitionMeta) -> anyhow::Result<()> {
        self.reporter.report(&ActionReport {
            actor_id,
            incarnation: self.incarnation,
            sequence,
            primitive: meta.action.primitive,
            next_best_grasp_q: if meta.terminal {
                f32::NAN
            } else {
                meta.next_best_grasp_q
            },
        })?;
        Ok(())
    }

    /// New weights and schedule, between actions. Weights that do not load are skipped with a
    /// warning: the policy keeps the version it has.
    fn refresh(&mut self, policy: &Policy, metrics: &ActorMetrics) -> anyhow::Result<()> {
        if let Some(w) = self.listener.latest_weights()? {
            match policy.load_safetensors(&w.safetensors, &format!("weights v{}", w.version)) {
                Ok(()) => {
                    self.version = w.version;
                    metrics.weights_version.set(self.version as i64);
                }
                Err(e) => self.listener.skip_unloadable(w.version, &e),
            }
        }
        if let Some(c) = self.listener.latest_control()? {
            self.control = c;
        }
        metrics
            .policy_lag
            .set(self.control.weights_version.saturating_sub(self.version) as i64);
        Ok(())
    }
}

/// The decision on one state, and what the transition records about it.
struct Decided {
    choice: Choice,
    features: CoordinatorFeatures,
    /// The teacher that chose instead of the policy, if one did.
    demonstration: Option<Teacher>,
}

/// Actions tried on clones of a state, each with what it did there: labelled transitions.
type TriedOnClones = Vec<(Decided, Acted)>;

/// What the primitive did, and the next state when the target is still there.
struct Acted {
    outcome: Outcome,
    grasped_target: bool,
    next: Option<Decision>,
    /// For a push, under `method.push_reward_relative`: whether the policy's best grasp at the
    /// state before it, tried on a clone, lifted the target ([`check_grasp_before`]).
    grasp_before: Option<bool>,
    /// After a push, under `method.push_reward_checked`: whether the policy's best grasp at
    /// `next`, tried on a clone, lifted the target ([`check_grasp_after`]).
    grasp_after: Option<bool>,
}

/// `actor.teacher`: drawn once per episode; it plays every action of the episodes it got.
struct Teaching<'a> {
    oracle: &'a MaskSource,
    teacher: Option<Box<dyn TrialPolicy + 'a>>,
    drawn_for: Option<u64>,
}

/// What the policy remembers over one episode, as the evaluator does over one trial: the
/// actions that changed nothing (`method.repeat_guard`) and the explorer's push end points
/// (`method.hidden_target = "explore"`).
struct EpisodeMemory {
    episode: u64,
    guard: Option<RepeatGuard>,
    explorer: Option<Explorer>,
}

impl EpisodeMemory {
    fn new() -> Self {
        EpisodeMemory {
            episode: u64::MAX,
            guard: None,
            explorer: None,
        }
    }

    /// Starts afresh when `episode` is new.
    fn refresh(&mut self, config: &Config, episode: u64) {
        if self.episode != episode {
            let m = &config.method;
            self.episode = episode;
            self.guard = RepeatGuard::new(m.repeat_guard.then_some(m.repeat_guard_cells as usize));
            self.explorer = Explorer::for_method(m, config.sim.heightmap_side());
        }
    }
}

/// Runs an actor until `shutdown` or `max_actions`: observe → decide → act → report, with
/// new weights and control between actions.
pub fn run(
    config: &Config,
    options: &ActorOptions,
    shutdown: Arc<AtomicBool>,
    on_ready: impl FnOnce(&ActorReady),
) -> anyhow::Result<ActorSummary> {
    let a = &config.actor;
    let device = opg_policy::device::set_up("actor.device", &a.device, a.threads)
        .map_err(anyhow::Error::msg)?;
    let policy = Policy::new(&config.network, config.sim.action_space(), device);
    let masks = MaskSource::from_config(&config.method, device)?;
    let metrics = ActorMetrics::new(options.actor_id);
    let endpoint = opg_ipc::metrics::serve(&a.metrics_addr, metrics.registry.clone())
        .with_context(|| format!("serving metrics on {}", a.metrics_addr))?;
    let name = format!("opg-actor-{}", options.actor_id);
    let mut adder = ReplayAdder::connect(
        config,
        &format!("{name}-replay"),
        Duration::from_secs(a.replay_timeout_s),
    )?
    .with_stop_flag(shutdown.clone());
    let mut summary = ActorSummary {
        actions: 0,
        attempts: 0,
        retrieved: 0,
        weights_version: 0,
    };
    let Some(mut learner) = Learner::connect(config, &name, &policy, &metrics, &shutdown)? else {
        return Ok(summary);
    };
    on_ready(&ActorReady {
        metrics_addr: endpoint.addr.to_string(),
        weights_version: learner.version,
    });
    metrics.weights_version.set(learner.version as i64);

    let perception = Perception::new(&config.sim);
    let senses = Senses {
        perception: &perception,
        masks: &masks,
        policy: &policy,
        config,
        metrics: &metrics,
    };
    let t = Instant::now();
    let mut episodes = Episodes::new(config, options.actor_id, &learner.control, &perception)?;
    metrics.seconds("sim").inc_by(t.elapsed().as_secs_f64());
    let oracle = MaskSource::Oracle;
    let mut teaching = Teaching {
        oracle: &oracle,
        teacher: None,
        drawn_for: None,
    };
    let mut memory = EpisodeMemory::new();
    // The previous action's next state, reused while target and weights are unchanged.
    let mut cached: Option<(Decision, u64)> = None;

    while !shutdown.load(Ordering::Relaxed)
        && options.max_actions.is_none_or(|k| summary.actions < k)
    {
        learner.refresh(&policy, &metrics)?;
        if ahead_of_learner(config, &learner.control) {
            // Every actor reads the same counters, so they all wait alike (fair, unlike a
            // replay that holds inserts; see `replay.block_inserts`).
            let t = Instant::now();
            std::thread::sleep(PACE_WAIT);
            metrics.seconds("paced").inc_by(t.elapsed().as_secs_f64());
            continue;
        }
        let target = episodes.target;
        let decision = match cached.take() {
            Some((d, v)) if v == learner.version && d.truth.index == target => d,
            _ => observe(&episodes.sim, target, &senses)?,
        };
        let decided = decide(
            &senses,
            &learner.control,
            &mut episodes,
            (&mut teaching, &mut memory),
            &decision,
        )?;
        let (tried, grasp_before) = try_at_state(&senses, &episodes, &decided, &decision)?;
        // GTI's augmented replay needs the scene as it was before a grasp.
        let before_grasp = (config.actor.relabel_other_grasps
            && decided.choice.action.primitive == Primitive::Grasp)
            .then(|| episodes.sim.clone());
        let acted = act(&senses, &mut episodes, (&decided, &decision), grasp_before)?;
        let decided_under = (&learner.control, learner.version);
        let step = (&decided, &decision, &acted);
        let sent = transitions_of(
            &senses,
            (options.actor_id, &episodes),
            decided_under,
            step,
            &tried,
            before_grasp.as_ref(),
        )?;
        let executed = sent[0].meta;
        if !send(&mut adder, sent.into_iter())? {
            break;
        }
        summary.actions += 1;
        let kind = decided.choice.action.primitive;
        learner.report(options.actor_id, summary.actions, &executed)?;
        metrics.actions.inc();
        if kind == Primitive::Grasp {
            count_grasp(&metrics, &decided, &decision, &acted);
            if !acted.grasped_target {
                episodes.grasp_failures += 1;
            }
        }
        match end_of_attempt(config, &episodes, &acted) {
            Some(end) => {
                summary.attempts += 1;
                summary.retrieved += (end == AttemptEnd::Retrieved) as u64;
                metrics.record_attempt(end == AttemptEnd::Retrieved);
                let scene_before = episodes.scene_id;
                let t = Instant::now();
                episodes.end_attempt(end, &learner.control, &perception)?;
                metrics.seconds("sim").inc_by(t.elapsed().as_secs_f64());
                if episodes.scene_id != scene_before {
                    metrics.scenes.inc();
                }
            }
            None => cached = acted.next.map(|d| (d, learner.version)),
        }
    }
    summary.weights_version = learner.version;
    Ok(summary)
}

/// The action on `decision`: a teacher's in the episodes one was drawn for, otherwise the
/// policy's (action type, then that head's argmax; a share of grasps explored inside the
/// target's mask).
fn decide<'a>(
    senses: &Senses<'a>,
    control: &ControlRecord,
    episodes: &mut Episodes,
    (teaching, memory): (&mut Teaching<'a>, &mut EpisodeMemory),
    decision: &Decision,
) -> anyhow::Result<Decided> {
    let (config, a, m) = (senses.config, &senses.config.actor, &senses.config.method);
    let side = config.sim.heightmap_side();
    let height = &decision.obs.heightmap.height;
    // The maps the policy decides on: the guard's exclusions cut out (a copy; the recorded
    // Q of the chosen action is the same either way).
    memory.refresh(config, episodes.episode_id);
    let guarded = memory.guard.as_mut().and_then(|g| {
        g.observe(height, side);
        (!g.excluded().is_empty()).then(|| {
            let mut q = decision.q.copy();
            g.exclude(&mut q);
            q
        })
    });
    let q = guarded.as_ref().unwrap_or(&decision.q);
    let features = features_for(
        m,
        &decision.view.amodal_heightmap,
        height,
        side,
        decision.view.occlusion_ratio,
        best_qs(q),
        episodes.grasp_failures,
    );
    if a.teacher != TeacherChoice::None && teaching.drawn_for != Some(episodes.episode_id) {
        teaching.drawn_for = Some(episodes.episode_id);
        teaching.teacher = (episodes.uniform() < a.teacher_share_at(control.global_iteration))
            .then(|| opg_play::teacher::for_episode(a.teacher, config, teaching.oracle))
            .flatten();
    }
    let demonstration = teaching
        .teacher
        .is_some()
        .then(|| teacher::wire_teacher(a.teacher))
        .flatten();
    let choice = match teaching.teacher.as_mut() {
        Some(t) => {
            let state = TrialState {
                config,
                perception: senses.perception,
                sim: &episodes.sim,
                obs: &decision.obs,
                truth: &decision.truth,
                target: episodes.target,
                grasp_failures: episodes.grasp_failures,
                step: episodes.step,
                // An attempt that ends keeps its scene: no training action is a last one.
                actions_left: u32::MAX,
            };
            let started = Instant::now();
            let action = t.act(&state).context("the teacher's action")?;
            senses
                .metrics
                .seconds("teacher")
                .inc_by(started.elapsed().as_secs_f64());
            senses.metrics.teacher_decisions.inc();
            // Recorded with the policy's Q at it (its TD error is the policy's), not explored.
            Choice::of(action, &decision.q)
        }
        None => {
            let context = DecisionContext::new(
                m,
                control.stage,
                control.coordinator_ready,
                control.epsilon,
                control.t_g,
            );
            // An empty perceived mask (a hidden target) pushes: opg_play::decide's rule, or
            // the explorer's push.
            let seen = decision.view.sees_target();
            let mut choice = match memory.explorer.as_mut().filter(|_| !seen) {
                Some(e) => e.explore(q, height, config.sim.push_length_cells(), &m.gti),
                None => choose(senses.policy, q, &features, seen, context, || {
                    episodes.uniform()
                }),
            };
            if choice.action.primitive == Primitive::Grasp
                && a.grasp_exploration > 0.0
                && episodes.uniform() < a.grasp_exploration
            {
                let mask = &decision.view.amodal_heightmap;
                if let Some(explored) =
                    explore_grasp(&decision.q, mask, side, || episodes.uniform())
                {
                    choice = explored;
                }
            }
            choice
        }
    };
    if let Some(g) = memory.guard.as_mut() {
        g.acted(choice.action, height);
    }
    Ok(Decided {
        choice,
        features,
        demonstration,
    })
}

/// The transitions of one action, the executed one first, then its labels: the grasps and
/// pushes tried on clones (`actor.counterfactual_grasps`, `actor.counterfactual_pushes`) and,
/// when the grasp lifted another object than the target, GTI's relabelled copy
/// (`actor.relabel_other_grasps`; `before_grasp` is the scene before it).
fn transitions_of(
    senses: &Senses<'_>,
    (actor_id, episodes): (u32, &Episodes),
    decided_under: (&ControlRecord, u64),
    (decided, decision, acted): (&Decided, &Decision, &Acted),
    tried: &[(Decided, Acted)],
    before_grasp: Option<&opg_sim::Simulator>,
) -> anyhow::Result<Vec<Transition>> {
    let config = senses.config;
    let transition = record(
        config,
        actor_id,
        episodes,
        decided_under,
        decided,
        decision,
        acted,
    );
    let mut sent = Vec::with_capacity(1 + tried.len());
    for (d, a) in tried {
        let mut t = record(config, actor_id, episodes, decided_under, d, decision, a);
        t.meta.counterfactual = true;
        sent.push(t);
    }
    let other = acted.outcome.grasped.filter(|_| !acted.grasped_target);
    if let (Some(sim), Some(other)) = (before_grasp, other) {
        sent.push(relabelled(senses, sim, decision, &transition, other)?);
    }
    sent.insert(0, transition);
    Ok(sent)
}

/// Sends transitions to replay in order; false when told to stop while replay (stopping too)
/// was away, so that the rest is not delivered.
fn send(
    adder: &mut ReplayAdder,
    transitions: impl Iterator<Item = Transition>,
) -> anyhow::Result<bool> {
    for t in transitions {
        match adder.add(&t) {
            Ok(()) => {}
            Err(opg_replay::client::ClientError::Stopped) => return Ok(false),
            Err(e) => return Err(e).context("sending a transition to replay"),
        }
    }
    Ok(true)
}

/// `actor.counterfactual_grasps` more grasps at `decision` ([`crate::counterfactual`]), each on
/// its own clone of the scene before the action, with what each did. Their next states are
/// observed only where a grasp's target has a future term (`method.grasp_gamma` > 0).
fn try_on_clones(
    senses: &Senses<'_>,
    episodes: &Episodes,
    decided: &Decided,
    decision: &Decision,
) -> anyhow::Result<TriedOnClones> {
    let config = senses.config;
    let k = config.actor.counterfactual_grasps;
    if k == 0 {
        return Ok(Vec::new());
    }
    let t = Instant::now();
    let seed = clone_seed(config.run.seed ^ 0xc0f7, episodes);
    let grasps = crate::counterfactual::choose_grasps(
        k,
        &decision.state.amodal,
        decision.state.side as usize,
        &decision.q,
        decided.choice.action,
        seed,
    );
    let target = episodes.target;
    // The policy's own best grasp at this state, when it did not execute it: its clone's
    // outcome is an unbiased example for the coordinator (`learner.coordinator_counterfactuals`).
    let argmax = opg_policy::net::best_action(&decision.q, Primitive::Grasp);
    let mut tried = Vec::with_capacity(grasps.len());
    // Without a future term the clone's scene after the grasp is never looked at, so it is
    // not settled: the label (what the fingers held) is the same either way.
    let observe_next = config.method.grasp_gamma > 0.0;
    for action in grasps {
        let mut clone = episodes.sim.clone();
        let heightmap = &decision.obs.heightmap;
        let outcome = if observe_next {
            clone.execute(action, heightmap)
        } else {
            clone.execute_and_discard(action, heightmap)
        }
        .context("a counterfactual grasp")?;
        let grasped_target = outcome.grasped == Some(target);
        let future = observe_next && clone.in_scene().any(|i| i == target);
        let next = if future {
            Some(observe(&clone, target, senses)?)
        } else {
            None
        };
        let decided = tried_as(action, decision, &argmax, decided.features);
        let acted = Acted {
            outcome,
            grasped_target,
            next,
            grasp_before: None,
            grasp_after: None,
        };
        let result = if grasped_target { "target" } else { "miss" };
        let counted = &senses.metrics.counterfactual_grasps;
        counted.with_label_values(&[result]).inc();
        tried.push((decided, acted));
    }
    senses
        .metrics
        .seconds("counterfactual")
        .inc_by(t.elapsed().as_secs_f64());
    Ok(tried)
}

/// The seed that draws the labels tried on clones at the current state of `episodes`, from a
/// stream of the run's seed (`salted`: one per kind of label), so a resumed run draws the same.
fn clone_seed(salted: u64, episodes: &Episodes) -> u64 {
    opg_common::seeds::mix(
        opg_common::seeds::mix(salted, episodes.scene_id),
        episodes.episode_id << 16 | episodes.step as u64,
    )
}

/// How an `action` tried on a clone at `decision` is recorded: with the policy's Q at it (0
/// where the decision's restrictions rule it out: no prediction there, and the wire refuses
/// −∞), explored unless it is the policy's own best action of its head (`argmax`), the state's
/// coordinator `features`, no teacher.
fn tried_as(
    action: Action,
    decision: &Decision,
    argmax: &opg_common::action::BestAction,
    features: CoordinatorFeatures,
) -> Decided {
    let q = Some(opg_policy::net::q_at(&decision.q, action)).filter(|q| q.is_finite());
    Decided {
        choice: Choice {
            action,
            q: q.unwrap_or(0.0),
            explored: !(action == argmax.action && argmax.q.is_finite()),
        },
        features,
        demonstration: None,
    }
}

/// Everything tried on clones of the scene at `decision` before the action: the counterfactual
/// grasps and pushes, and the relative push rule's check of the state, which the executed push
/// carries too.
fn try_at_state(
    senses: &Senses<'_>,
    episodes: &Episodes,
    decided: &Decided,
    decision: &Decision,
) -> anyhow::Result<(TriedOnClones, Option<bool>)> {
    let mut tried = try_on_clones(senses, episodes, decided, decision)?;
    // One check of the state serves the executed push and every counterfactual one.
    let grasp_before = check_grasp_before(senses, episodes, decided, decision)?;
    let pushes = try_pushes_on_clones(senses, episodes, (decided, decision), grasp_before)?;
    tried.extend(pushes);
    Ok((tried, grasp_before))
}

/// `actor.counterfactual_pushes` pushes at `decision` ([`crate::counterfactual::choose_pushes`]),
/// each on its own clone of the scene before the action, with what each did: its next state
/// observed while the target is there (a push's target has a future term) and, under
/// `method.push_reward_checked`, the policy's best grasp there tried on a clone of that
/// (`grasp_before`: the same check at `decision`, [`check_grasp_before`]).
fn try_pushes_on_clones(
    senses: &Senses<'_>,
    episodes: &Episodes,
    (decided, decision): (&Decided, &Decision),
    grasp_before: Option<bool>,
) -> anyhow::Result<TriedOnClones> {
    let k = senses.config.actor.counterfactual_pushes;
    if k == 0 {
        return Ok(Vec::new());
    }
    let t = Instant::now();
    let seed = clone_seed(senses.config.run.seed ^ 0x9a5e, episodes);
    let pushes = crate::counterfactual::choose_pushes(k, &decision.q, decided.choice.action, seed);
    let argmax = opg_policy::net::best_action(&decision.q, Primitive::Push);
    let target = episodes.target;
    let mut tried = Vec::with_capacity(pushes.len());
    for action in pushes {
        let mut clone = episodes.sim.clone();
        let outcome = clone
            .execute(action, &decision.obs.heightmap)
            .context("a counterfactual push")?;
        let next = if clone.in_scene().any(|i| i == target) {
            Some(observe(&clone, target, senses)?)
        } else {
            None
        };
        let grasp_after = check_grasp_after(senses, &clone, next.as_ref(), target)?;
        let decided = tried_as(action, decision, &argmax, decided.features);
        senses.metrics.counterfactual_pushes.inc();
        tried.push((
            decided,
            Acted {
                outcome,
                grasped_target: false,
                next,
                grasp_before,
                grasp_after,
            },
        ));
    }
    senses
        .metrics
        .seconds("counterfactual_push")
        .inc_by(t.elapsed().as_secs_f64());
    Ok(tried)
}

/// Under `method.push_reward_relative`, whether the policy's best grasp at `decision` lifts the
/// target when tried on a clone of the scene, for a state where a push is executed or tried
/// (`actor.counterfactual_pushes`); `None` where no push needs it.
fn check_grasp_before(
    senses: &Senses<'_>,
    episodes: &Episodes,
    decided: &Decided,
    decision: &Decision,
) -> anyhow::Result<Option<bool>> {
    let (config, m) = (senses.config, &senses.config.method);
    let pushes = decided.choice.action.primitive == Primitive::Push
        || config.actor.counterfactual_pushes > 0;
    if !(m.push_reward_checked && m.push_reward_relative && pushes) {
        return Ok(None);
    }
    best_grasp_lifts(senses, &episodes.sim, decision, episodes.target).map(Some)
}

/// Under `method.push_reward_checked`, whether the policy's best grasp at `next` (the state
/// after a push, observed on `after`) lifts `target` when tried on a clone of `after`; `None`
/// where the check is off or the push left no target.
fn check_grasp_after(
    senses: &Senses<'_>,
    after: &opg_sim::Simulator,
    next: Option<&Decision>,
    target: usize,
) -> anyhow::Result<Option<bool>> {
    let Some(next) = next.filter(|_| senses.config.method.push_reward_checked) else {
        return Ok(None);
    };
    best_grasp_lifts(senses, after, next, target).map(Some)
}

/// Whether the policy's best grasp at `state` (observed on `scene`) lifts `target` when tried
/// on a clone of `scene`: a push check (`opg_actor_push_checks_total`).
fn best_grasp_lifts(
    senses: &Senses<'_>,
    scene: &opg_sim::Simulator,
    state: &Decision,
    target: usize,
) -> anyhow::Result<bool> {
    let t = Instant::now();
    let grasp = opg_policy::net::best_action(&state.q, Primitive::Grasp).action;
    let outcome = scene
        .clone()
        .execute_and_discard(grasp, &state.obs.heightmap)
        .context("the grasp that checks a push")?;
    let lifted = outcome.grasped == Some(target);
    let result = if lifted { "target" } else { "miss" };
    senses
        .metrics
        .push_checks
        .with_label_values(&[result])
        .inc();
    senses
        .metrics
        .seconds("push_check")
        .inc_by(t.elapsed().as_secs_f64());
    Ok(lifted)
}

/// Executes the decided primitive and observes the next state while the target is there
/// (after a push, checking the grasp it enables: `method.push_reward_checked`; `grasp_before`
/// is the check at `decision`, [`check_grasp_before`]).
fn act(
    senses: &Senses<'_>,
    episodes: &mut Episodes,
    (decided, decision): (&Decided, &Decision),
    grasp_before: Option<bool>,
) -> anyhow::Result<Acted> {
    let target = episodes.target;
    let t = Instant::now();
    let outcome = episodes
        .sim
        .execute(decided.choice.action, &decision.obs.heightmap)
        .context("executing the primitive")?;
    senses
        .metrics
        .seconds("sim")
        .inc_by(t.elapsed().as_secs_f64());
    episodes.step += 1;
    let grasped_target = outcome.grasped == Some(target);
    let next = if episodes.sim.in_scene().any(|i| i == target) {
        Some(observe(&episodes.sim, target, senses)?)
    } else {
        None
    };
    let (grasp_before, grasp_after) = match decided.choice.action.primitive {
        Primitive::Push => (
            grasp_before,
            check_grasp_after(senses, &episodes.sim, next.as_ref(), target)?,
        ),
        Primitive::Grasp => (None, None),
    };
    Ok(Acted {
        outcome,
        grasped_target,
        next,
        grasp_before,
        grasp_after,
    })
}

/// The transition of one action, as replay stores it, decided under the learner's `control`
/// with weights `policy_version`.
fn record(
    config: &Config,
    actor_id: u32,
    episodes: &Episodes,
    (control, policy_version): (&ControlRecord, u64),
    decided: &Decided,
    decision: &Decision,
    acted: &Acted,
) -> Transition {
    let executed = decided.choice.action;
    let side = decision.obs.heightmap.size;
    let next = acted.next.as_ref();
    // A terminal transition records zeros: nothing reads them.
    let next_best = next.map(|d| next_state_best(&d.q));
    let (next_push, next_grasp) = next_best.map_or((0.0, 0.0), |b| (b.push_q, b.grasp_q));
    // The reward's facts are the simulator's, whatever mask the policy perceives.
    let facts = OutcomeFacts::of(
        executed.primitive,
        opg_play::facts::measured(
            config,
            executed,
            acted.grasped_target,
            (&decision.truth, decision.obs.heightmap.height.as_slice()),
            next.map(|d| (&d.truth, d.obs.heightmap.height.as_slice())),
        ),
    )
    .with_grasp_checks(acted.grasp_before, acted.grasp_after);
    // No future term once the target is gone: grasped (the paper's case) or lost.
    let terminal = next.is_none();
    let meta = TransitionMeta {
        actor_id,
        scene_id: episodes.scene_id,
        episode_id: episodes.episode_id,
        step: episodes.step - 1,
        global_iteration: control.global_iteration,
        policy_version,
        sent_at_ns: 0,
        action: executed,
        explored: decided.choice.explored,
        // A teacher's or an explored action may fall on a cell the decision's restrictions
        // cut (−∞ in the maps): no prediction there, 0, as for counterfactual grasps. The wire
        // refuses a non-finite Q.
        predicted_q: Some(decided.choice.q)
            .filter(|q| q.is_finite())
            .unwrap_or(0.0),
        next_best_push_q: next_push,
        next_best_grasp_q: next_grasp,
        next_argmax: next_best.map_or(Action::at(Primitive::Grasp, 0, 0, 0), |b| b.argmax),
        outcome: facts,
        coordinator: decided.features,
        terminal,
        side: side as u16,
        has_next_state: !terminal,
        teacher: decided.demonstration,
        student_best: decided
            .demonstration
            .map(|_| opg_policy::net::best_action(&decision.q, executed.primitive).action),
        counterfactual: false,
        relabelled: false,
    };
    Transition {
        meta,
        state: decision.state.clone(),
        next_state: next.map(|d| d.state.clone()),
    }
}

/// GTI's augmented replay (`actor.relabel_other_grasps`): `executed`, a grasp at `decision`
/// that lifted object `other` instead of the target, as a successful grasp of `other`. Its
/// state's mask planes show what the policy would perceive of `other` there (`before` is the
/// scene before the grasp); it is terminal, rewarded as a target grasp under either family,
/// and flagged `relabelled`.
fn relabelled(
    senses: &Senses<'_>,
    before: &opg_sim::Simulator,
    decision: &Decision,
    executed: &Transition,
    other: usize,
) -> anyhow::Result<Transition> {
    let truth = senses
        .perception
        .masks(before, &decision.obs, other)
        .context("the grasped object's masks")?;
    let view = senses
        .masks
        .view(senses.perception, &decision.obs, &truth)?;
    let mut t = executed.clone();
    t.state = view.wire_heightmaps(&decision.obs);
    t.next_state = None;
    let gti = opg_common::transition::GtiFacts {
        cells_on_target: 1,
        ..*executed.meta.outcome.gti()
    };
    t.meta.outcome = OutcomeFacts::Grasp {
        target_grasped: true,
        inside_amodal: true,
        gti,
    };
    t.meta.terminal = true;
    t.meta.has_next_state = false;
    // A terminal transition records zeros for its next state, as `record` does.
    t.meta.next_best_push_q = 0.0;
    t.meta.next_best_grasp_q = 0.0;
    t.meta.next_argmax = Action::at(Primitive::Grasp, 0, 0, 0);
    // Not a demonstration of grasping `other`: the student's best was for the target.
    t.meta.teacher = None;
    t.meta.student_best = None;
    t.meta.relabelled = true;
    Ok(t)
}

/// Counts a grasp by what it did and who placed it.
fn count_grasp(metrics: &ActorMetrics, decided: &Decided, decision: &Decision, acted: &Acted) {
    let cell = decided.choice.action.flat_cell(decision.obs.heightmap.size);
    let inside = decision.truth.amodal_heightmap.bits[cell];
    let result = match (acted.grasped_target, acted.outcome.grasped, inside) {
        (true, _, _) => "target",
        (false, Some(_), _) => "other_object",
        (false, None, true) => "inside_mask",
        (false, None, false) => "outside",
    };
    let how = match (decided.demonstration, decided.choice.explored) {
        (Some(_), _) => "teacher",
        (None, true) => "explored",
        (None, false) => "argmax",
    };
    metrics.grasps.with_label_values(&[result, how]).inc();
}

/// Whether the target attempt ends here, and how.
fn end_of_attempt(config: &Config, episodes: &Episodes, acted: &Acted) -> Option<AttemptEnd> {
    if acted.grasped_target {
        Some(AttemptEnd::Retrieved)
    } else if acted.next.is_none() {
        Some(AttemptEnd::Lost)
    } else if episodes.step >= config.actor.attempt_max_actions {
        Some(AttemptEnd::OutOfActions)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::schedule::{Stage, TargetSelection};

    fn control() -> ControlRecord {
        ControlRecord {
            global_iteration: 0,
            updates: 0,
            weights_version: 1,
            stage: Stage::EpsilonGreedy,
            epsilon: 0.5,
            target_candidates: 3,
            obstacles: 8,
            target_selection: TargetSelection::Random,
            t_g: 0.5,
            coordinator_ready: false,
            replay: Default::default(),
        }
    }

    #[test]
    fn actors_pace_on_replays_counts_not_on_the_learners_updates() {
        let config = Config::from_toml_str(
            "[replay]\nmin_size_to_sample = 8\nsamples_per_insert = 4.0\nerror_buffer = 64.0\n",
            "test",
        )
        .unwrap();
        let at = |inserts, samples, updates| {
            let mut c = control();
            c.replay = opg_ipc::replay_protocol::ReplayCounts { inserts, samples };
            c.updates = updates;
            ahead_of_learner(&config, &c)
        };
        // While one more action keeps at most 4 × 8 + 64 of its samples owed, actors go on.
        assert!(!at(23, 0, 0));
        assert!(at(24, 0, 0));
        assert!(!at(24, 4, 0));
        // A learner resumed 30 updates back changes nothing: replay's counts decide.
        assert_eq!(at(24, 0, 0), at(24, 0, 1_000));
        assert_eq!(at(200, 700, 150), at(200, 700, 120));
    }

    /// What an actor senses with, on the CPU with the exact masks: an untrained policy.
    struct Kit {
        policy: Policy,
        perception: Perception,
        masks: MaskSource,
        metrics: ActorMetrics,
    }

    impl Kit {
        fn new(config: &Config) -> Self {
            Kit {
                policy: Policy::new(&config.network, config.sim.action_space(), tch::Device::Cpu),
                perception: Perception::new(&config.sim),
                masks: MaskSource::Oracle,
                metrics: ActorMetrics::new(0),
            }
        }

        fn senses<'a>(&'a self, config: &'a Config) -> Senses<'a> {
            Senses {
                perception: &self.perception,
                masks: &self.masks,
                policy: &self.policy,
                config,
                metrics: &self.metrics,
            }
        }
    }

    /// The coordinator's features at `decision` with best push Q 0 and best grasp Q `grasp_q`.
    fn features_at(config: &Config, decision: &Decision, grasp_q: f32) -> CoordinatorFeatures {
        let view = &decision.view;
        let heightmap = &decision.obs.heightmap;
        let (mask, size) = (&view.amodal_heightmap, heightmap.size);
        features_for(
            &config.method,
            mask,
            &heightmap.height,
            size,
            view.occlusion_ratio,
            (0.0, grasp_q),
            0,
        )
    }

    /// The grasps tried on clones, under `grasp_gamma`, at the first state of actor 0's first
    /// scene; and the scene afterwards.
    fn tried(grasp_gamma: f32) -> (Vec<(Decided, Acted)>, Episodes, Action) {
        tried_after(Primitive::Grasp, grasp_gamma)
    }

    /// As [`tried`], with the policy's best action of `executed`'s head executed.
    fn tried_after(
        executed: Primitive,
        grasp_gamma: f32,
    ) -> (Vec<(Decided, Acted)>, Episodes, Action) {
        let mut config = Config::default();
        config.actor.counterfactual_grasps = 6;
        config.method.grasp_gamma = grasp_gamma;
        let kit = Kit::new(&config);
        let (senses, perception) = (kit.senses(&config), &kit.perception);
        let episodes = Episodes::new(&config, 0, &control(), perception).unwrap();
        let decision = observe(&episodes.sim, episodes.target, &senses).unwrap();
        let executed = opg_policy::net::best_action(&decision.q, executed);
        let decided = Decided {
            choice: Choice::greedy(executed),
            features: features_at(&config, &decision, executed.q),
            demonstration: None,
        };
        let tried = try_on_clones(&senses, &episodes, &decided, &decision).unwrap();
        (tried, episodes, executed.action)
    }

    #[test]
    fn grasps_on_clones_leave_the_scene_alone_and_replay_exactly() {
        let (tried, episodes, executed) = tried(0.0);
        assert_eq!(tried.len(), 6);
        let poses = |sim: &opg_sim::Simulator| -> Vec<[f32; 3]> {
            sim.in_scene()
                .map(|i| sim.pose(i).unwrap().position.to_array())
                .collect()
        };
        let fresh = Episodes::new(
            &Config::default(),
            0,
            &control(),
            &Perception::new(&Config::default().sim),
        )
        .unwrap();
        assert_eq!(
            poses(&episodes.sim),
            poses(&fresh.sim),
            "the scene itself is untouched"
        );
        let perception = Perception::new(&Config::default().sim);
        let heightmap = perception.observe(&episodes.sim).heightmap;
        for (d, a) in &tried {
            let action = d.choice.action;
            assert_eq!(action.primitive, Primitive::Grasp);
            assert_ne!(action, executed);
            // Only the policy's own best grasp counts as not explored (the executed action
            // here is that grasp, so none).
            assert!(d.choice.explored && d.demonstration.is_none());
            // With grasp_gamma = 0 a grasp's target is its reward: no next state is observed.
            assert!(a.next.is_none());
            // The clone's outcome is what the same grasp on another clone gives, and it held
            // what a grasp on the scene itself (settled after) holds.
            let again = episodes.sim.clone().execute_and_discard(action, &heightmap);
            assert_eq!(again.unwrap(), a.outcome, "{action:?}");
            let settled = episodes.sim.clone().execute(action, &heightmap).unwrap();
            assert_eq!(settled.grasped, a.outcome.grasped, "{action:?}");
        }
    }

    #[test]
    fn pushes_on_clones_observe_their_next_state_and_check_the_grasp_they_enable() {
        let mut config = Config::default();
        config.actor.counterfactual_pushes = 3;
        config.method.push_reward_checked = true;
        config.method.push_reward_relative = true;
        let kit = Kit::new(&config);
        let senses = kit.senses(&config);
        let mut episodes = Episodes::new(&config, 0, &control(), &kit.perception).unwrap();
        let target = episodes.target;
        let poses = |sim: &opg_sim::Simulator| -> Vec<[f32; 3]> {
            sim.in_scene()
                .map(|i| sim.pose(i).unwrap().position.to_array())
                .collect()
        };
        let before = poses(&episodes.sim);
        let decision = observe(&episodes.sim, target, &senses).unwrap();
        let executed = opg_policy::net::best_action(&decision.q, Primitive::Push);
        let decided = Decided {
            choice: Choice::greedy(executed),
            features: features_at(&config, &decision, 0.0),
            demonstration: None,
        };
        // The relative rule's check: the policy's best grasp at the state before, on a clone.
        let before_check = check_grasp_before(&senses, &episodes, &decided, &decision).unwrap();
        let grasp = opg_policy::net::best_action(&decision.q, Primitive::Grasp).action;
        let outcome = episodes
            .sim
            .clone()
            .execute_and_discard(grasp, &decision.obs.heightmap);
        assert_eq!(before_check, Some(outcome.unwrap().grasped == Some(target)));
        let tried = try_pushes_on_clones(&senses, &episodes, (&decided, &decision), before_check);
        let tried = tried.unwrap();
        assert_eq!(tried.len(), 3);
        assert_eq!(
            poses(&episodes.sim),
            before,
            "the scene itself is untouched"
        );
        let heightmap = &decision.obs.heightmap;
        let mut checked = 0;
        for (d, a) in &tried {
            let action = d.choice.action;
            assert_eq!(action.primitive, Primitive::Push);
            assert_ne!(action, executed.action);
            // The same push on another clone does the same, and the check is the policy's
            // best grasp at the state it led to, tried on a clone of that scene.
            let mut again = episodes.sim.clone();
            assert_eq!(again.execute(action, heightmap).unwrap(), a.outcome);
            match &a.next {
                Some(next) => {
                    let grasp = opg_policy::net::best_action(&next.q, Primitive::Grasp).action;
                    let outcome = again.execute_and_discard(grasp, &next.obs.heightmap);
                    assert_eq!(
                        a.grasp_after,
                        Some(outcome.unwrap().grasped == Some(target))
                    );
                    checked += 1;
                }
                None => assert_eq!(a.grasp_after, None, "a lost target checks nothing"),
            }
        }
        assert!(checked > 0, "a first push keeps its target in the scene");
        // The executed push is checked too; each transition carries both checks.
        let acted = act(&senses, &mut episodes, (&decided, &decision), before_check).unwrap();
        assert_eq!(acted.grasp_after.is_some(), acted.next.is_some());
        let executed_push = std::iter::once((&decided, &acted));
        for (d, a) in tried.iter().map(|(d, a)| (d, a)).chain(executed_push) {
            assert_eq!(a.grasp_before, before_check);
            let t = record(&config, 0, &episodes, (&control(), 0), d, &decision, a);
            assert!(matches!(
                t.meta.outcome,
                OutcomeFacts::Push { grasp_before, grasp_after, .. }
                    if grasp_before == before_check && grasp_after == a.grasp_after
            ));
            assert_eq!(t.meta.has_next_state, a.next.is_some());
        }
        let pushes = kit.metrics.push_checks.with_label_values(&["target"]).get()
            + kit.metrics.push_checks.with_label_values(&["miss"]).get();
        assert_eq!(pushes, 1 + checked + acted.next.is_some() as u64);
        // The absolute rule checks no state before; without the key nothing is checked.
        config.method.push_reward_relative = false;
        let senses = kit.senses(&config);
        assert_eq!(
            check_grasp_before(&senses, &episodes, &decided, &decision).unwrap(),
            None
        );
        config.method.push_reward_checked = false;
        let senses = kit.senses(&config);
        let decision = observe(&episodes.sim, target, &senses).unwrap();
        let tried = try_pushes_on_clones(&senses, &episodes, (&decided, &decision), None);
        assert!(tried.unwrap().iter().all(|(_, a)| a.grasp_after.is_none()));
    }

    #[test]
    fn after_a_push_the_policys_best_grasp_tried_on_a_clone_is_not_explored() {
        let (tried, _, pushed) = tried_after(Primitive::Push, 0.0);
        assert_eq!(pushed.primitive, Primitive::Push);
        let (first, rest) = tried.split_first().expect("grasps were tried");
        assert!(
            !first.0.choice.explored,
            "the argmax grasp is the coordinator's example"
        );
        assert!(rest.iter().all(|(d, _)| d.choice.explored));
    }

    #[test]
    fn buried_scenes_drop_blocks_onto_their_first_target_from_bury_from_on() {
        let mut config = Config::default();
        config.schedule.bury.share = 1.0;
        config.schedule.bury.from = 100;
        let perception = Perception::new(&config.sim);
        let occlusion = |e: &Episodes| {
            let obs = perception.observe(&e.sim);
            opg_sim::masks::occlusion_stats(&e.sim, &perception.camera, &obs.frame)
                .into_iter()
                .find(|s| s.index == e.target)
                .expect("the target is visible")
                .occlusion_ratio
        };
        let mut kept = 0;
        for actor in 0..3 {
            let before = Episodes::new(&config, actor, &control(), &perception).unwrap();
            let mut late = control();
            late.global_iteration = 100;
            let buried = Episodes::new(&config, actor, &late, &perception).unwrap();
            if buried.scene_id != before.scene_id {
                continue; // that burial hid the target: the scene was redrawn
            }
            kept += 1;
            assert_eq!(buried.target, before.target, "the target is chosen first");
            let objects = |e: &Episodes| e.sim.in_scene().count();
            assert!(objects(&buried) > objects(&before), "actor {actor}");
            assert!(
                occlusion(&buried) > occlusion(&before),
                "actor {actor}: {} → {}",
                occlusion(&before),
                occlusion(&buried)
            );
        }
        assert!(kept >= 2, "{kept} of 3 burials kept");
    }

    #[test]
    fn a_teachers_action_on_a_cell_the_restrictions_cut_still_makes_a_valid_transition() {
        let config = Config::default();
        let kit = Kit::new(&config);
        let (senses, perception) = (kit.senses(&config), &kit.perception);
        let mut episodes = Episodes::new(&config, 0, &control(), perception).unwrap();
        let decision = observe(&episodes.sim, episodes.target, &senses).unwrap();
        // A grasp in the workspace's corner, off the target's mask: `grasp_inside_mask` cuts
        // it, so its Q in the decision's maps is −∞.
        let action = Action::at(Primitive::Grasp, 2, 2, 0);
        let choice = Choice::of(action, &decision.q);
        assert!(!choice.q.is_finite(), "the cell is cut: {}", choice.q);
        let decided = Decided {
            choice,
            features: features_at(&config, &decision, 0.0),
            demonstration: Some(Teacher::Planner),
        };
        let acted = act(&senses, &mut episodes, (&decided, &decision), None).unwrap();
        let t = record(
            &config,
            0,
            &episodes,
            (&control(), 1),
            &decided,
            &decision,
            &acted,
        );
        assert_eq!(t.meta.predicted_q, 0.0, "no prediction on a cut cell");
        let bytes = opg_ipc::wire::encode_transition(&t).expect("the wire takes it");
        let back = opg_ipc::wire::decode_transition(&bytes).expect("and gives it back");
        assert_eq!(back.meta.action, action);
    }

    #[test]
    fn a_relabelled_grasp_shows_the_other_objects_mask_and_is_no_action() {
        let config = Config::default();
        let kit = Kit::new(&config);
        let (senses, perception) = (kit.senses(&config), &kit.perception);
        let mut episodes = Episodes::new(&config, 0, &control(), perception).unwrap();
        let decision = observe(&episodes.sim, episodes.target, &senses).unwrap();
        let before = episodes.sim.clone();
        let other = before.in_scene().find(|&i| i != episodes.target).unwrap();
        let best = opg_policy::net::best_action(&decision.q, Primitive::Grasp);
        let decided = Decided {
            choice: Choice::greedy(best),
            features: features_at(&config, &decision, best.q),
            demonstration: None,
        };
        let acted = act(&senses, &mut episodes, (&decided, &decision), None).unwrap();
        let t = record(
            &config,
            0,
            &episodes,
            (&control(), 1),
            &decided,
            &decision,
            &acted,
        );
        let r = relabelled(&senses, &before, &decision, &t, other).unwrap();
        // The state as it was, its mask planes the other object's (the oracle's exact ones).
        let truth = perception.masks(&before, &decision.obs, other).unwrap();
        let bits = |plane: &[u8]| plane.iter().map(|&b| b == 1).collect::<Vec<_>>();
        assert_eq!(bits(&r.state.amodal), truth.amodal_heightmap.bits);
        assert_eq!(bits(&r.state.visible), truth.visible_heightmap.bits);
        assert_ne!(r.state.amodal, t.state.amodal, "not the target's mask");
        assert_eq!(
            (&r.state.color, &r.state.height),
            (&t.state.color, &t.state.height)
        );
        assert_eq!(r.meta.action, t.meta.action);
        assert!(matches!(
            r.meta.outcome,
            OutcomeFacts::Grasp {
                target_grasped: true,
                ..
            }
        ));
        assert!(r.meta.terminal && r.next_state.is_none() && !r.meta.is_action());
        assert!(t.meta.is_action());
        let back = opg_ipc::wire::decode_transition(&opg_ipc::wire::encode_transition(&r).unwrap())
            .expect("the wire takes a relabelled grasp");
        assert!(back.meta.relabelled);
        // The wire refuses a relabelled transition that is not a terminal target grasp.
        let mut bad = t.clone();
        bad.meta.relabelled = true;
        if let OutcomeFacts::Grasp { target_grasped, .. } = &mut bad.meta.outcome {
            *target_grasped = false;
        }
        let bytes = opg_ipc::wire::encode_transition(&bad).unwrap();
        assert!(opg_ipc::wire::decode_transition(&bytes).is_err());
    }

    #[test]
    fn with_a_future_term_each_grasp_that_leaves_the_target_observes_its_next_state() {
        let (tried, episodes, _) = tried(0.5);
        for (_, a) in &tried {
            assert_eq!(a.next.is_some(), !a.grasped_target);
            if let Some(next) = &a.next {
                assert_eq!(next.truth.index, episodes.target);
            }
        }
    }
}
