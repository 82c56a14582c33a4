//! The configuration schema: one TOML document, one struct per section, every field documented
//! with its default. `configs/default.toml` mirrors [`Config::default`] (a test holds them
//! together) and is embedded in every binary; `--config FILE` replaces it, and fields a file
//! leaves out take their defaults.
//!
//! Loading is two steps, as the conventions ask: serde parses the raw document
//! (`deny_unknown_fields`, so a misspelt key is an error naming it), then [`Config::validate`]
//! checks the rules serde cannot express and names the field and the rule it broke.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// The embedded default profile (`configs/default.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../configs/default.toml");

/// The whole configuration of an OPG run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Run identity and reproducibility.
    pub run: RunConfig,
    /// The clutter simulator (DESIGN §4).
    pub sim: SimConfig,
    /// The method's constants (DESIGN §5, paper §III): one visible block.
    pub method: MethodConfig,
    /// The Q-networks and the coordinator.
    pub network: NetworkConfig,
    /// The training schedule (stage, ε, curriculum, target selection).
    pub schedule: ScheduleConfig,
    /// The learner process.
    pub learner: LearnerConfig,
    /// The actor processes.
    pub actor: ActorConfig,
    /// The learning-curve evaluator.
    pub eval: EvalConfig,
    /// The privileged search policy (`opg-eval --policy planner`, and the training teacher).
    pub planner: PlannerConfig,
    /// Local inter-process communication (iceoryx2).
    pub ipc: IpcConfig,
    /// The replay service (DESIGN §2).
    pub replay: ReplayConfig,
}

/// The constants of OPG-Policy. The paper fixes γ, β, the reward values and the 0.1 occlusion
/// drop; the initial T_g, the strip width and the occupancy height are this platform's choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MethodConfig {
    /// Discount γ of the TD target. Paper: 0.5.
    pub gamma: f32,
    /// Discount of a grasp's TD target (a push's uses `gamma`). The paper's is γ = 0.5 for
    /// both. Default 0: a grasp is valued by its own outcome. With γ = 0.5 a failed grasp
    /// inside the mask leaves the scene as it was, and its target 0.25 + γ·V(s′) — V(s′) the
    /// best push, ≈ 1.5, since a push earns 1 whenever the next best grasp Q beats its own
    /// running mean T_g — equals a successful grasp's 1: the grasp head could not tell success
    /// from failure (measured: T_g 1.2–1.5, argmax grasps retrieving one time in four, and a
    /// greedy policy repeating a failed grasp on unoccluded targets).
    pub grasp_gamma: f32,
    /// Smoothing β of the adaptive push threshold: T_g ← β·T_g + (1 − β)·Q_g. Paper: 0.95.
    pub t_g_beta: f32,
    /// T_g before the first push (the paper leaves it open). Default 0.5.
    pub t_g_initial: f32,
    /// Grasp reward when the target is grasped. Paper: 1.
    pub reward_grasp_target: f32,
    /// Grasp reward when the grasp point lies inside the target's amodal mask. Paper: 0.25.
    pub reward_grasp_inside_amodal: f32,
    /// Push reward when the next best grasp Q exceeds T_g. Paper: 1.
    pub reward_push_enables_grasp: f32,
    /// Push reward when the occlusion ratio fell by at least `occlusion_drop`. Paper: 0.5.
    pub reward_push_reveals: f32,
    /// Occlusion drop that earns `reward_push_reveals`. Paper: 0.1.
    pub occlusion_drop: f32,
    /// Width of the strip m_b around the amodal mask, heightmap cells. DESIGN: 10.
    pub boundary_strip_px: usize,
    /// A strip cell higher than this above the table is occupied by another object, m.
    /// Default 0.005.
    pub occupied_height_m: f32,
    /// The best grasp — the argmax an actor executes, the next state's best grasp Q that the
    /// push reward, T_g and the TD target read — is taken over the cells of the target's
    /// amodal mask only (when the mask has any). Not the paper's, which takes it over the whole
    /// map and teaches the location with the 0.25 inside-the-mask reward. Default true:
    /// measured over a one-hour run, 51 % of the argmax grasps landed outside the mask or on
    /// another block, and a greedy policy that grasps elsewhere cannot retrieve the target.
    pub grasp_inside_mask: bool,
    /// How the coordinator stage picks push or grasp once the coordinator is ready (before,
    /// and in the ε-greedy stage, it is always "best grasp Q > T_g"). Paper: `coordinator`.
    /// Default `coordinator_or_t_g`: the coordinator models only whether a grasp now succeeds,
    /// and where it says push its pushes rarely make a grasp succeed within the protocol's
    /// five actions. Measured on a one-hour run's last checkpoint, 100 random-15 trials on the
    /// curve's seeds / held-out seeds: coordinator 46 / 37 %, T_g rule 58 / 56 %, either
    /// 61 / 59 %, coordinator at probability 0.3 60 / 50 %; under the coordinator alone 29 of
    /// 100 trials pushed five times and never grasped.
    pub action_type: ActionTypeRule,
    /// The coordinator says grasp when its success probability exceeds this. Paper: 0.5.
    pub coordinator_grasp_probability: f32,
    /// Where the target mask the policy perceives comes from: the A heightmap plane the DQNs
    /// read, the coordinator's occlusion and strip features, the cells `grasp_inside_mask`
    /// and `actor.grasp_exploration` keep. Rewards never read it: they are the simulator's,
    /// from its exact masks, in every mode. Default `oracle` (the paper's training setting).
    pub amodal: AmodalMode,
    /// The `opg-amodal train` checkpoint `amodal = "learned"` loads; a path relative to the
    /// working directory (opg-launch saves it absolute in the run's config). Ignored by the
    /// other modes.
    pub amodal_checkpoint: String,
}

/// The source of the target mask the policy perceives (`method.amodal`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmodalMode {
    /// The simulator's exact amodal mask (the target rendered alone).
    Oracle,
    /// The amodal module's prediction from the camera frame and the visible mask
    /// (`method.amodal_checkpoint`), projected onto the heightmap.
    Learned,
    /// The visible mask alone, as if there were no amodal module (the paper's ablation); the
    /// coordinator's occlusion feature reads 0, since nothing hidden is known.
    Visible,
}

/// The coordinator stage's action-type decision (`method.action_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionTypeRule {
    /// The paper's: grasp when the coordinator's probability exceeds
    /// `coordinator_grasp_probability`.
    Coordinator,
    /// Grasp when the best grasp Q exceeds T_g; the coordinator is trained but not asked.
    TG,
    /// Grasp when either says grasp: the coordinator can add grasps the T_g rule would push
    /// through, never take one away.
    CoordinatorOrTG,
    /// No coordinator and no T_g: the head whose best Q is higher (grasp on a tie), in every
    /// stage once ε is spent. The "without coordinator" ablation (`opg-eval --policy
    /// opg-no-coordinator`); see `actor/src/decide.rs` for why it pushes under the paper's
    /// rewards.
    HigherQ,
}

impl Default for MethodConfig {
    fn default() -> Self {
        Self {
            gamma: 0.5,
            grasp_gamma: 0.0,
            t_g_beta: 0.95,
            t_g_initial: 0.5,
            reward_grasp_target: 1.0,
            reward_grasp_inside_amodal: 0.25,
            reward_push_enables_grasp: 1.0,
            reward_push_reveals: 0.5,
            occlusion_drop: 0.1,
            boundary_strip_px: 10,
            occupied_height_m: 0.005,
            grasp_inside_mask: true,
            action_type: ActionTypeRule::CoordinatorOrTG,
            coordinator_grasp_probability: 0.5,
            amodal: AmodalMode::Oracle,
            amodal_checkpoint: String::new(),
        }
    }
}

/// Which convolutional trunk the Q-networks stand on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrunkKind {
    /// A small convolutional stack sized for CPU runs (the default profile): stride 16, or 8
    /// with `network.light_decoder`.
    Light,
    /// DenseNet-121 features (the paper's), ImageNet weights from `network.pretrained`.
    Densenet121,
}

/// The Q-networks and the coordinator (DESIGN §5, paper §III-C/F).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Trunk between the two input convolutions and the heads. Default "light".
    pub trunk: TrunkKind,
    /// DenseNet-121 only: ImageNet weights as safetensors in torchvision's layout
    /// (`ops/export_densenet121.py`); empty: random initialisation. Default "".
    pub pretrained: String,
    /// Rotations of the primitives, θ = k·360°/rotations. Paper: 16 (22.5° steps).
    pub rotations: usize,
    /// Channels of the light trunk's four convolutions (two input layers, two trunk layers).
    /// Default [8, 16, 32, 64].
    pub light_channels: [usize; 4],
    /// Channels of the first head convolution (the second has half). Default 64.
    pub head_channels: usize,
    /// Width of the coordinator MLP's two hidden layers. Default 64.
    pub coordinator_hidden: usize,
    /// Depth heightmap scale: the network sees height / this. Default 0.1 m.
    pub depth_scale_m: f32,
    /// The amodal-mask plane, average-pooled to the trunk's stride, joins the trunk features
    /// at both heads' input (not in the paper, whose mask enters with the other planes only).
    /// Default true: through four stride-2 layers of 8–64 channels the mask arrives diluted,
    /// and the grasp head put its maximum on other graspable blocks (measured: 64 % of argmax
    /// grasps outside the target's mask after 1,000 updates).
    pub mask_to_heads: bool,
    /// Light trunk only: a decoder step brings the heads to stride 8 — the stride-16 output
    /// upsampled ×2 beside the stride-8 layer's (a skip), fused by a 1×1 convolution to that
    /// layer's channels. Not the paper's (DenseNet, stride 32). Default true: the upsampled Q
    /// maps are bilinear, so their maxima sit on the coarse grid, every 16 cells = 3.2 cm at
    /// stride 16 — coarser than the 2.5–5 cm blocks. Measured, 12-minute runs with grasps
    /// inside the mask: training success (last 100 attempts) at 500 iterations 65 % at stride
    /// 16, 78 % at stride 8; random-15 at 500 iterations 30 % and 50 % (20 trials); at the cost
    /// of 3.2 → 2.4 actions/s.
    pub light_decoder: bool,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            trunk: TrunkKind::Light,
            pretrained: String::new(),
            rotations: 16,
            light_channels: [8, 16, 32, 64],
            head_channels: 64,
            coordinator_hidden: 64,
            depth_scale_m: 0.1,
            mask_to_heads: true,
            light_decoder: true,
        }
    }
}

/// The learner's optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// SGD with momentum and L2 weight decay, PyTorch's update rule (the VPG lineage).
    Sgd,
    /// Adam with L2 weight decay, PyTorch's update rule.
    Adam,
}

/// Where the TD target's max Q(s′) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NextQSource {
    /// The actor's Q maps at s′ (it computes them anyway to choose its next action), recorded
    /// in the transition: no extra forward passes, at most `broadcast_every` updates stale.
    Recorded,
    /// The learner's current network at s′, all rotations and both heads: fresh, but it costs
    /// `rotations` forward passes per item.
    Recompute,
}

/// The learner process: optimisation, cadence, persistence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// "auto" (CUDA when present, else CPU), "cpu", "cuda" or "cuda:N". Default "auto".
    pub device: String,
    /// Transitions per update. Default 8 (the paper leaves it open; VPG used 1).
    pub batch_size: usize,
    /// Optimiser of the Q-networks. Default "adam": the light trunk trains from scratch, and
    /// SGD at the VPG lineage's 1e-4 (made for a pretrained DenseNet; configs/paper.toml)
    /// barely moved it in a 15-minute run.
    pub optimizer: OptimizerKind,
    /// Learning rate of the Q-networks. Default 3e-4 (the VPG lineage: SGD at 1e-4).
    pub learning_rate: f64,
    /// SGD momentum (Adam: β1). Default 0.9.
    pub momentum: f64,
    /// L2 weight decay. Default 2e-5.
    pub weight_decay: f64,
    /// Huber loss threshold δ. Default 1.0 (PyTorch's smooth L1, as VPG).
    pub huber_delta: f64,
    /// Source of max Q(s′) in the TD target. Default "recorded".
    pub next_q: NextQSource,
    /// Updates between copies of the Q-networks into a target network; 0: none (the paper's
    /// plain max). With one, s′ is valued by the target network — at the actor's argmax over
    /// both heads (double Q) with `next_q = "recorded"`, by its own max with "recompute".
    /// Default 100: the plain max over 16 × 224² cells sat on spikes ≈ 1 above the 99th
    /// percentile of its map, outside the target, and every TD target bootstrapped from them.
    pub target_network_every: u64,
    /// Adam learning rate of the coordinator. Default 1e-3.
    pub coordinator_learning_rate: f64,
    /// Successful grasps the coordinator must have trained on before the actors ask it (the
    /// coordinator stage compares Q values until then). Default 20.
    pub coordinator_min_positives: u64,
    /// Weigh the coordinator's successful grasps by failures / successes so far, so that 0.5
    /// means "better than the average grasp state" rather than "succeeds more often than not"
    /// while grasps mostly fail. Default true; false: the paper's plain cross-entropy.
    pub coordinator_balanced: bool,
    /// Each grasp in a batch also trains its twin turned 180° (rotation k + R/2 at the same
    /// cell, same target): for a parallel-jaw gripper the same physical grasp, which the
    /// network sees as a different input. Not the paper's. Default true: at the centroid of a
    /// random-15 target only 1–3 of 8 distinct rotations retrieve it (measured over 20
    /// scenes: 44 of 160), so the rotation is most of what the grasp head must learn, and each
    /// grasp then teaches both of its rotations.
    pub grasp_twins: bool,
    /// With each grasp row, this many cells outside the target's amodal mask within 12 cells of
    /// the grasp are trained towards 0 at the same rotation — their value under the paper's
    /// reward (outside the mask, not the target, and a grasp's own reward with
    /// `method.grasp_gamma` = 0). Read from the maps the update computes anyway. Not the
    /// paper's. Default 4: with `method.grasp_inside_mask` no grasp outside the mask is ever
    /// executed, so nothing trained the map down there; it stayed high beside the target and 8
    /// of 20 best grasps of a trained policy sat on the mask's outermost ring of cells.
    pub grasp_outside_negatives: usize,
    /// Updates between weight broadcasts (K). Default 10.
    pub broadcast_every: u64,
    /// Updates between checkpoints; 0: only at shutdown. Default 500.
    pub checkpoint_every: u64,
    /// Checkpoints kept in the run directory (oldest removed). Default 3.
    pub keep_checkpoints: usize,
    /// How long replay may hold a sample request (rate limiter), ms. Default 1000.
    pub sample_hold_ms: u64,
    /// libtorch intra-op threads; 0: libtorch's default. Default 0.
    pub threads: usize,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            device: "auto".into(),
            batch_size: 8,
            optimizer: OptimizerKind::Adam,
            learning_rate: 3e-4,
            momentum: 0.9,
            weight_decay: 2e-5,
            huber_delta: 1.0,
            next_q: NextQSource::Recorded,
            target_network_every: 100,
            coordinator_learning_rate: 1e-3,
            coordinator_min_positives: 20,
            coordinator_balanced: true,
            grasp_twins: true,
            grasp_outside_negatives: 4,
            broadcast_every: 10,
            checkpoint_every: 500,
            keep_checkpoints: 3,
            sample_hold_ms: 1000,
            threads: 0,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

/// One stage of the obstacle curriculum: from the previous stage's end until `until` global
/// iterations, the obstacle count goes linearly from `obstacles[0]` to `obstacles[1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumStage {
    /// End of the stage, global iterations (exclusive).
    pub until: u64,
    /// Obstacle count at the stage's start and end.
    pub obstacles: [u32; 2],
}

/// The training schedule in global iterations (actions by all actors; DESIGN §5). The learner
/// owns the count and publishes where the schedule stands in its control record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// ε-greedy on the action type for this many iterations, then the coordinator. Paper: 1000.
    pub epsilon_greedy_iterations: u64,
    /// ε at the start and at the end of the ε-greedy stage, linear in between (the paper
    /// leaves the values open). Default [0.5, 0.1].
    pub epsilon: [f32; 2],
    /// Training only: in the coordinator stage, the probability that the action type is drawn
    /// at random instead of asked of the coordinator. The coordinator learns only from the
    /// grasps it is shown; one that has come to say "push" everywhere would otherwise never
    /// see another (measured: 39 grasps in 631 coordinator-stage actions, the training success
    /// rate falling from 48 % to 11 %). Default 0.1 (the ε-greedy stage's final ε); 0: the
    /// paper's coordinator alone.
    pub coordinator_epsilon: f32,
    /// Target candidates per scene. Paper: 7.
    pub target_candidates: u32,
    /// Obstacle curriculum. Paper: 3 until 1000, 3 → 8 until 3000, 13 until 5000.
    pub curriculum: Vec<CurriculumStage>,
    /// Obstacles after the last stage. Paper: 18.
    pub obstacles_after: u32,
    /// Targets are chosen at random until this iteration, then the most occluded. Paper: 3000.
    pub random_target_until: u64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            epsilon_greedy_iterations: 1000,
            epsilon: [0.5, 0.1],
            coordinator_epsilon: 0.1,
            target_candidates: 7,
            curriculum: vec![
                CurriculumStage {
                    until: 1000,
                    obstacles: [3, 3],
                },
                CurriculumStage {
                    until: 3000,
                    obstacles: [3, 8],
                },
                CurriculumStage {
                    until: 5000,
                    obstacles: [13, 13],
                },
            ],
            obstacles_after: 18,
            random_target_until: 3000,
        }
    }
}

/// The actor processes: episodes and their process settings (DESIGN §2, §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// "cpu", "auto", "cuda" or "cuda:N" for inference. Default "cpu" (the learner gets the GPU).
    pub device: String,
    /// libtorch intra-op threads per actor; 0: libtorch's default. Default 1 (several actors
    /// and a learner share the cores).
    pub threads: usize,
    /// A target attempt fails after this many actions without grasping it. Default 10.
    pub attempt_max_actions: u32,
    /// A scene is replaced after this many failed attempts (or once every candidate is
    /// retrieved or lost). Default 2.
    pub scene_max_failed_attempts: u32,
    /// How long an actor waits for the learner's first weights before it gives up, s.
    /// Default 300.
    pub wait_for_learner_s: u64,
    /// How long a transition may wait for replay before the actor gives up, s. Default 60.
    pub replay_timeout_s: u64,
    /// Wait while the run's actions are ahead of the learner at `replay.samples_per_insert`
    /// (beyond `replay.error_buffer`): the ratio kept fairly from the actors' side. Default true.
    pub pace_to_learner: bool,
    /// Training only: the probability that a grasp goes to a uniformly drawn cell of the
    /// target's amodal mask at a uniformly drawn rotation instead of the grasp head's argmax.
    /// The paper explores only the action type; argmax grasps alone rarely touch a target
    /// that covers 1–2 % of the workspace, so the grasp head would never see the reward it
    /// must learn. Default 0.3; 0 turns it off.
    pub grasp_exploration: f32,
    /// Who may act instead of the policy in a share of training episodes (`teacher_share`):
    /// `none`, `planner` (the privileged search on cloned simulators, `[planner]`) or
    /// `heuristic` (the scripted baseline). Their transitions carry the teacher on the wire
    /// (a demonstration) so the learner can treat them apart. Default `none`.
    pub teacher: TeacherChoice,
    /// The share of training episodes (target attempts) the teacher plays, drawn per episode.
    /// Default 0.
    pub teacher_share: f32,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
}

/// A training actor's teacher (`actor.teacher`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TeacherChoice {
    /// No teacher: the policy plays every episode.
    #[default]
    None,
    /// The privileged planner.
    Planner,
    /// The scripted heuristic.
    Heuristic,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            device: "cpu".into(),
            threads: 1,
            attempt_max_actions: 10,
            scene_max_failed_attempts: 2,
            wait_for_learner_s: 300,
            replay_timeout_s: 60,
            pace_to_learner: true,
            grasp_exploration: 0.3,
            teacher: TeacherChoice::None,
            teacher_share: 0.0,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

/// Evaluation during training: the learning curve (DESIGN §7's random-15 protocol).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// A learning-curve point every this many global iterations; 0: no evaluator. Default 500.
    pub every_iterations: u64,
    /// Trials per point. Default 20 (the paper's protocol runs 100; opg-eval does).
    pub trials: u32,
    /// Objects per scene. Default 15 (random-15).
    pub objects: usize,
    /// Actions per trial at most. Default 5 (paper).
    pub max_actions: u32,
    /// A trial ends after this many failed actions in a row. Default 5 (paper).
    pub max_consecutive_failures: u32,
    /// Seed of trial 0; trial i uses seed + i, the same at every point. Default 1000.
    pub seed: u64,
    /// Test-time learning, as the VPG lineage tests: after each action of a trial, one plain
    /// SGD step at this rate on that action's TD target (the training reward with the
    /// learner's T_g; grasp twins as `learner.grasp_twins`), on a copy of the weights that
    /// lives for that trial only, so trials stay independent and reproducible. Without it a
    /// greedy policy repeats a failed grasp on an unchanged scene until the trial ends. 0: the
    /// weights stay frozen. Default 0.
    pub test_time_learning_rate: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every_iterations: 500,
            trials: 20,
            objects: 15,
            max_actions: 5,
            max_consecutive_failures: 5,
            seed: 1000,
            test_time_learning_rate: 0.0,
        }
    }
}

/// The planner: a search policy that reads the simulator's exact state and tries candidate
/// actions on clones of it. Its budget is counted in simulated primitives, never in time, so a
/// decision is the same on any machine and any worker count. At depth 1 it tries `grasps`
/// grasps and `pushes` pushes; depth 2 tries `grasps_after_push` grasps on each pushed clone;
/// depth 3 also `pushes_after_push` pushes on each, each followed by `grasps_after_push`
/// grasps. `budget_scale` multiplies the first level's counts, so every depth's total (e.g.
/// `pushes × grasps_after_push` at depth 2) grows by that factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Lookahead in primitives, 1..=3: 1 tries grasps now; 2 also a push then grasps; 3 two
    /// pushes then grasps. Default 2.
    pub depth: u32,
    /// Grasps tried on the current state (most promising first). Default 24.
    pub grasps: u32,
    /// Pushes tried on the current state. Default 12.
    pub pushes: u32,
    /// Grasps tried on each pushed clone. Default 6.
    pub grasps_after_push: u32,
    /// Pushes tried on each pushed clone at depth 3. Default 4.
    pub pushes_after_push: u32,
    /// Multiplies each depth's primitive total (4 for the reruns that tell budget-limited
    /// failures from unsolvable ones). Default 1.
    pub budget_scale: f32,
    /// Spacing of the grasp candidate cells over the target's mask, cells. Default 3 (6 mm).
    pub grasp_stride_cells: u32,
    /// Grasp candidates also lie this far outside the target's mask, cells. Default 4.
    pub grasp_ring_cells: u32,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            depth: 2,
            grasps: 24,
            pushes: 12,
            grasps_after_push: 6,
            pushes_after_push: 4,
            budget_scale: 1.0,
            grasp_stride_cells: 3,
            grasp_ring_cells: 4,
        }
    }
}

impl PlannerConfig {
    /// `count` scaled by `budget_scale` (at least 1 where `count` is).
    pub fn scaled(&self, count: u32) -> usize {
        if count == 0 {
            return 0;
        }
        ((count as f32 * self.budget_scale).round() as usize).max(1)
    }
}

/// Local inter-process communication.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Namespace of this run's iceoryx2 services and files; processes of one run share it and
    /// runs side by side must differ. Letters, digits, `_` and `-`, at most 32. Default "opg".
    pub namespace: String,
    /// iceoryx2 root directory for its file-based parts; unset: iceoryx2's default.
    pub root: Option<String>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            namespace: "opg".into(),
            root: None,
        }
    }
}

/// Which sampler serves batches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// Proportional prioritised replay (sum-tree, α, β).
    Prioritized,
    /// Uniform over stored items.
    Uniform,
}

/// The replay service: storage, sampling, rate limiting, persistence, transport.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Most transitions kept; the oldest are evicted first. Default 50000.
    pub capacity_items: usize,
    /// Most bytes of stored (compressed) messages kept. Default 3 GiB (3221225472).
    pub capacity_bytes: u64,
    /// Sampler. Default "prioritized".
    pub sampler: SamplerKind,
    /// Priority exponent α: P(i) ∝ p_i^α. Default 0.6.
    pub alpha: f64,
    /// Importance-sampling exponent β: w_i = (N·P(i))^−β, normalised by the batch maximum.
    /// Default 0.4.
    pub beta: f64,
    /// Added to |δ| so no item's priority reaches zero. Default 1e-3.
    pub priority_epsilon: f64,
    /// Sampling waits until this many items are stored. Default 64.
    pub min_size_to_sample: u64,
    /// Target samples per insert (Reverb's SampleToInsertRatio); 0 turns the ratio off.
    /// Default 8.0.
    pub samples_per_insert: f64,
    /// Allowed deviation from the ratio, in samples, before one side waits. Default 1024.0.
    pub error_buffer: f64,
    /// Whether the ratio may also hold the actors back (Reverb's two-sided limiter). Default
    /// false: only the learner waits. Held inserts back-pressure the actors through iceoryx2,
    /// which serves publishers in connection order, so under a steady hold the first actor's
    /// transitions always go in and the others' time out (measured: the second of two actors
    /// starved within minutes).
    pub block_inserts: bool,
    /// Seconds between snapshots into the run directory; 0 turns periodic snapshots off.
    /// Default 60.
    pub snapshot_interval_s: u64,
    /// Most actor processes publishing transitions (iceoryx2 `max_publishers`). Default 16.
    pub max_publishers: usize,
    /// Most learner processes sampling. Default 2.
    pub max_samplers: usize,
    /// Largest transition message accepted, bytes (iceoryx2 slice limit). Default 4 MiB.
    pub max_message_bytes: usize,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
    /// Seed of the sampler's random stream (mixed with the run seed). Default 0.
    pub seed: u64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity_items: 50_000,
            capacity_bytes: 3 << 30,
            sampler: SamplerKind::Prioritized,
            alpha: 0.6,
            beta: 0.4,
            priority_epsilon: 1e-3,
            min_size_to_sample: 64,
            samples_per_insert: 8.0,
            error_buffer: 1024.0,
            block_inserts: false,
            snapshot_interval_s: 60,
            max_publishers: 16,
            max_samplers: 2,
            max_message_bytes: 4 << 20,
            metrics_addr: "127.0.0.1:0".into(),
            seed: 0,
        }
    }
}

/// Run identity and reproducibility.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Name of the run, used for the run directory and in logs. Default "opg".
    pub name: String,
    /// Master seed; every random stream of the run derives from it. Default 0.
    pub seed: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            name: "opg".into(),
            seed: 0,
        }
    }
}

/// The simulator: workspace, physics, scenes, camera, heightmap and primitives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// The workspace box in world coordinates (metres, z up, table top at z = 0).
    pub workspace: WorkspaceConfig,
    /// Rigid-body physics (rapier3d).
    pub physics: PhysicsConfig,
    /// When the scene counts as at rest.
    pub settle: SettleConfig,
    /// Random scenes: how objects are dropped.
    pub drop: DropConfig,
    /// The fixed RGB-D camera.
    pub camera: CameraConfig,
    /// The orthographic heightmap grid.
    pub heightmap: HeightmapConfig,
    /// The push primitive.
    pub push: PushConfig,
    /// The grasp primitive.
    pub grasp: GraspConfig,
}

impl SimConfig {
    /// Heightmap cells per side (224 at the defaults): the workspace width over the resolution.
    pub fn heightmap_side(&self) -> usize {
        ((self.workspace.x[1] - self.workspace.x[0]) / self.heightmap.resolution).round() as usize
    }
}

/// The workspace box. Objects whose centre leaves it leave the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorkspaceConfig {
    /// x range in metres. Default [-0.724, -0.276].
    pub x: [f32; 2],
    /// y range in metres. Default [-0.224, 0.224].
    pub y: [f32; 2],
    /// z range in metres (table top at 0). Default [0.0, 0.4].
    pub z: [f32; 2],
}

impl Default for WorkspaceConfig {
    fn default() -> Self {
        Self {
            x: [-0.724, -0.276],
            y: [-0.224, 0.224],
            z: [0.0, 0.4],
        }
    }
}

/// Rigid-body physics parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhysicsConfig {
    /// Simulation rate in steps per second. Default 240.
    pub timestep_hz: f32,
    /// rapier's length unit: the typical object size, which scales its tolerances. Default 0.05.
    pub length_unit: f32,
    /// Solver iterations per step. Default 4.
    pub solver_iterations: u32,
    /// Natural frequency of rapier's contact constraints, Hz. rapier's default (30) lets a
    /// 40 N gripper squeeze its fingers through a 2.5 cm block; 60 holds. Default 60.
    pub contact_natural_frequency: f32,
    /// Friction coefficient of the blocks. Default 0.6.
    pub object_friction: f32,
    /// Friction coefficient of the table. Default 0.5.
    pub table_friction: f32,
    /// Density of the blocks in kg/m³ (wood-like). Default 700.
    pub object_density: f32,
    /// The speed no object may exceed when a primitive's tool leaves the scene (falling left
    /// out), m/s: a faster one was launched by the physics, not moved by the gripper (pushes
    /// move at `push.speed`, grasps close at `grasp.close_speed` and lift at
    /// `grasp.lift_speed`). Reported per primitive as `Outcome::fastest_after`; the
    /// simulator's physical-primitives test holds it. Default 1.
    pub max_speed_after_primitive: f32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        Self {
            timestep_hz: 240.0,
            length_unit: 0.05,
            solver_iterations: 4,
            contact_natural_frequency: 60.0,
            object_friction: 0.6,
            table_friction: 0.5,
            object_density: 700.0,
            max_speed_after_primitive: 1.0,
        }
    }
}

/// Settle detection: the scene is at rest when every object is asleep or slower than the
/// thresholds for `quiet_steps` consecutive steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SettleConfig {
    /// Linear speed below which an object counts as still, m/s. Default 0.005.
    pub linear_speed: f32,
    /// Angular speed below which an object counts as still, rad/s. Default 0.05.
    pub angular_speed: f32,
    /// Consecutive still steps required. Default 6.
    pub quiet_steps: u32,
    /// Give up waiting after this much simulated time, s. Default 3.0.
    pub max_seconds: f32,
}

impl Default for SettleConfig {
    fn default() -> Self {
        Self {
            linear_speed: 0.005,
            angular_speed: 0.05,
            quiet_steps: 6,
            max_seconds: 3.0,
        }
    }
}

/// Random scenes: objects are dropped one by one and each is let settle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DropConfig {
    /// Drop positions are drawn inside the workspace shrunk by this margin, m. Default 0.1.
    pub margin: f32,
    /// Height of the dropped object's centre, m. Default 0.15.
    pub height: f32,
    /// Longest wait for one dropped object to come to rest, s. Default 1.0.
    pub max_seconds_per_object: f32,
}

impl Default for DropConfig {
    fn default() -> Self {
        Self {
            margin: 0.1,
            height: 0.15,
            max_seconds_per_object: 1.0,
        }
    }
}

/// The fixed RGB-D camera: pinhole intrinsics and a look-at pose in world coordinates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image width in pixels. Default 640.
    pub width: u32,
    /// Image height in pixels. Default 480.
    pub height: u32,
    /// Focal length along x in pixels. Default 618.62.
    pub fx: f32,
    /// Focal length along y in pixels. Default 618.62.
    pub fy: f32,
    /// Principal point x in pixels. Default 320.
    pub cx: f32,
    /// Principal point y in pixels. Default 240.
    pub cy: f32,
    /// Camera centre in world coordinates, m. Default [-0.5, 0.0, 0.65]: straight above the
    /// workspace centre, high enough that the 480-pixel side sees the whole 0.448 m workspace.
    pub eye: [f32; 3],
    /// The point the optical axis passes through, m. Default [-0.5, 0.0, 0.0].
    pub look_at: [f32; 3],
    /// World direction that appears as "up" in the image. Default [1.0, 0.0, 0.0].
    pub up: [f32; 3],
    /// Farthest depth the sensor reports, m; beyond it depth is 0 (no return). Default 2.0.
    pub max_depth: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 618.62,
            fy: 618.62,
            cx: 320.0,
            cy: 240.0,
            eye: [-0.5, 0.0, 0.65],
            look_at: [-0.5, 0.0, 0.0],
            up: [1.0, 0.0, 0.0],
            max_depth: 2.0,
        }
    }
}

/// The orthographic heightmap over the workspace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeightmapConfig {
    /// Cell size in metres; the workspace is 0.448 m square, so 0.002 gives 224 × 224. Default 0.002.
    pub resolution: f32,
}

impl Default for HeightmapConfig {
    fn default() -> Self {
        Self { resolution: 0.002 }
    }
}

/// The push primitive: a closed gripper tip lowered next to the chosen pixel and moved along θ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PushConfig {
    /// Push length along the rotation angle, m. Default 0.10.
    pub length: f32,
    /// The tip starts this far above the local surface, m. Default 0.10.
    pub approach_height: f32,
    /// Width of the closed fingertip (square footprint side), m. Default 0.02.
    pub tip_width: f32,
    /// Height of the fingertip, m. Default 0.05.
    pub tip_height: f32,
    /// Gap kept between the tip and the surface below it, m. Default 0.003.
    pub clearance: f32,
    /// Tip speed while pushing, m/s. Default 0.25.
    pub speed: f32,
}

impl Default for PushConfig {
    fn default() -> Self {
        Self {
            length: 0.10,
            approach_height: 0.10,
            tip_width: 0.02,
            tip_height: 0.05,
            clearance: 0.003,
            speed: 0.25,
        }
    }
}

/// The grasp primitive: an RG2-like parallel-jaw gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Distance between the open finger pads, m. Default 0.085.
    pub opening: f32,
    /// Finger width across the closing axis, m. Default 0.02.
    pub finger_width: f32,
    /// Finger thickness along the closing axis, m. Default 0.008.
    pub finger_thickness: f32,
    /// Finger length (vertical), m. Default 0.05.
    pub finger_length: f32,
    /// The gripper starts this far above the local surface, m. Default 0.15.
    pub approach_height: f32,
    /// The grasp point (the middle of the finger pads, VPG's grasp position) goes this far
    /// below the local surface height, m. Default 0.04.
    pub depth_below_surface: f32,
    /// ... but never lower than this above the table, m. Default 0.02.
    pub min_grasp_height: f32,
    /// The fingertips reach this far below the grasp point, m. Default 0.015.
    pub tip_below_grasp_point: f32,
    /// Closing force limit of each finger motor, N. Default 40.
    pub max_force: f32,
    /// Finger closing speed, m/s. Default 0.25.
    pub close_speed: f32,
    /// Friction coefficient of the finger pads. Default 2.0.
    pub finger_friction: f32,
    /// How far the gripper lifts after closing, m. Default 0.15.
    pub lift_height: f32,
    /// Lift speed, m/s. Default 0.5.
    pub lift_speed: f32,
    /// Seconds held at the top before the outcome is read. Default 0.1.
    pub hold_seconds: f32,
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            opening: 0.085,
            finger_width: 0.02,
            finger_thickness: 0.008,
            finger_length: 0.05,
            approach_height: 0.15,
            depth_below_surface: 0.04,
            min_grasp_height: 0.02,
            tip_below_grasp_point: 0.015,
            max_force: 40.0,
            close_speed: 0.25,
            finger_friction: 2.0,
            lift_height: 0.15,
            lift_speed: 0.5,
            hold_seconds: 0.1,
        }
    }
}

impl Config {
    /// The embedded default profile, parsed and validated.
    pub fn embedded_default() -> Self {
        Self::from_toml_str(DEFAULT_CONFIG_TOML, "configs/default.toml (embedded)")
            .expect("the embedded default config is valid (checked by a test)")
    }

    /// Parses and validates a TOML document; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        config.validate().map_err(|e| e.with_origin(origin))?;
        Ok(config)
    }

    /// Reads, parses and validates a TOML file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as TOML, as `--print-config` shows it.
    pub fn to_toml_string(&self) -> String {
        let mut value = toml::Value::try_from(self).expect("the config schema serialises to TOML");
        shortest_f32_floats(&mut value);
        toml::to_string_pretty(&value).expect("a TOML value prints")
    }

    /// Checks every rule serde cannot express. The error names the field and the rule.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut v = Validator::default();
        if self.run.name.trim().is_empty() {
            v.fail("run.name", "must not be empty");
        }
        let s = &self.sim;
        for (name, range) in [
            ("sim.workspace.x", s.workspace.x),
            ("sim.workspace.y", s.workspace.y),
            ("sim.workspace.z", s.workspace.z),
        ] {
            v.finite(name, &range);
            if range[0] >= range[1] || range.iter().any(|x| x.is_nan()) {
                v.fail(name, "must be [min, max] with min < max");
            }
        }
        if (s.workspace.x[1] - s.workspace.x[0] - (s.workspace.y[1] - s.workspace.y[0])).abs()
            > 1e-4
        {
            v.fail(
                "sim.workspace",
                "x and y extents must be equal (the heightmap is square)",
            );
        }
        v.positive("sim.physics.timestep_hz", s.physics.timestep_hz);
        v.positive("sim.physics.length_unit", s.physics.length_unit);
        if s.physics.solver_iterations == 0 {
            v.fail("sim.physics.solver_iterations", "must be at least 1");
        }
        v.positive(
            "sim.physics.contact_natural_frequency",
            s.physics.contact_natural_frequency,
        );
        v.non_negative("sim.physics.object_friction", s.physics.object_friction);
        v.non_negative("sim.physics.table_friction", s.physics.table_friction);
        v.positive("sim.physics.object_density", s.physics.object_density);
        v.positive(
            "sim.physics.max_speed_after_primitive",
            s.physics.max_speed_after_primitive,
        );
        v.positive("sim.settle.linear_speed", s.settle.linear_speed);
        v.positive("sim.settle.angular_speed", s.settle.angular_speed);
        if s.settle.quiet_steps == 0 {
            v.fail("sim.settle.quiet_steps", "must be at least 1");
        }
        v.positive("sim.settle.max_seconds", s.settle.max_seconds);
        v.non_negative("sim.drop.margin", s.drop.margin);
        let half_x = (s.workspace.x[1] - s.workspace.x[0]) / 2.0;
        if s.drop.margin >= half_x {
            v.fail(
                "sim.drop.margin",
                "must be smaller than half the workspace width",
            );
        }
        v.positive("sim.drop.height", s.drop.height);
        v.positive(
            "sim.drop.max_seconds_per_object",
            s.drop.max_seconds_per_object,
        );
        let c = &s.camera;
        if c.width == 0 || c.width > 8192 {
            v.fail("sim.camera.width", "must be in 1..=8192");
        }
        if c.height == 0 || c.height > 8192 {
            v.fail("sim.camera.height", "must be in 1..=8192");
        }
        v.positive("sim.camera.fx", c.fx);
        v.positive("sim.camera.fy", c.fy);
        v.finite("sim.camera.cx", &[c.cx]);
        v.finite("sim.camera.cy", &[c.cy]);
        v.finite("sim.camera.eye", &c.eye);
        v.finite("sim.camera.look_at", &c.look_at);
        v.finite("sim.camera.up", &c.up);
        v.positive("sim.camera.max_depth", c.max_depth);
        let view = sub(c.look_at, c.eye);
        if norm(view) < 1e-6 {
            v.fail("sim.camera.look_at", "must differ from sim.camera.eye");
        } else if norm(cross(view, c.up)) < 1e-6 * norm(view) * norm(c.up).max(1e-12) {
            v.fail(
                "sim.camera.up",
                "must not be parallel to the viewing direction",
            );
        }
        v.positive("sim.heightmap.resolution", s.heightmap.resolution);
        let cells = (s.workspace.x[1] - s.workspace.x[0]) / s.heightmap.resolution;
        if s.heightmap.resolution > 0.0 && !(1.0..=4096.0).contains(&cells) {
            v.fail(
                "sim.heightmap.resolution",
                "must give between 1 and 4096 cells across the workspace",
            );
        }
        let p = &s.push;
        v.positive("sim.push.length", p.length);
        v.positive("sim.push.approach_height", p.approach_height);
        v.positive("sim.push.tip_width", p.tip_width);
        v.positive("sim.push.tip_height", p.tip_height);
        v.non_negative("sim.push.clearance", p.clearance);
        v.positive("sim.push.speed", p.speed);
        let g = &s.grasp;
        v.positive("sim.grasp.opening", g.opening);
        v.positive("sim.grasp.finger_width", g.finger_width);
        v.positive("sim.grasp.finger_thickness", g.finger_thickness);
        v.positive("sim.grasp.finger_length", g.finger_length);
        v.positive("sim.grasp.approach_height", g.approach_height);
        v.non_negative("sim.grasp.depth_below_surface", g.depth_below_surface);
        v.non_negative("sim.grasp.min_grasp_height", g.min_grasp_height);
        v.non_negative("sim.grasp.tip_below_grasp_point", g.tip_below_grasp_point);
        if g.tip_below_grasp_point >= g.finger_length {
            v.fail(
                "sim.grasp.tip_below_grasp_point",
                "must be shorter than sim.grasp.finger_length",
            );
        }
        v.positive("sim.grasp.max_force", g.max_force);
        v.positive("sim.grasp.close_speed", g.close_speed);
        v.non_negative("sim.grasp.finger_friction", g.finger_friction);
        v.positive("sim.grasp.lift_height", g.lift_height);
        v.positive("sim.grasp.lift_speed", g.lift_speed);
        v.non_negative("sim.grasp.hold_seconds", g.hold_seconds);
        let m = &self.method;
        for (name, value) in [
            ("method.gamma", m.gamma),
            ("method.grasp_gamma", m.grasp_gamma),
            ("method.t_g_beta", m.t_g_beta),
        ] {
            if !(value.is_finite() && (0.0..1.0).contains(&value)) {
                v.fail(name, "must be in [0, 1)");
            }
        }
        if !(m.coordinator_grasp_probability > 0.0 && m.coordinator_grasp_probability < 1.0) {
            v.fail("method.coordinator_grasp_probability", "must be in (0, 1)");
        }
        if m.amodal == AmodalMode::Learned && m.amodal_checkpoint.trim().is_empty() {
            v.fail(
                "method.amodal_checkpoint",
                "must name an opg-amodal checkpoint when method.amodal = \"learned\"",
            );
        }
        for (name, value) in [
            ("method.t_g_initial", m.t_g_initial),
            ("method.reward_grasp_target", m.reward_grasp_target),
            (
                "method.reward_grasp_inside_amodal",
                m.reward_grasp_inside_amodal,
            ),
            (
                "method.reward_push_enables_grasp",
                m.reward_push_enables_grasp,
            ),
            ("method.reward_push_reveals", m.reward_push_reveals),
            ("method.occlusion_drop", m.occlusion_drop),
            ("method.occupied_height_m", m.occupied_height_m),
        ] {
            v.non_negative(name, value);
        }
        if m.boundary_strip_px == 0 || m.boundary_strip_px > 64 {
            v.fail("method.boundary_strip_px", "must be in 1..=64");
        }
        let n = &self.network;
        if n.rotations == 0 || n.rotations > 64 || n.rotations % 4 != 0 {
            v.fail(
                "network.rotations",
                "must be a multiple of 4 in 4..=64 (rotation maps are exact at 90°)",
            );
        }
        if n.light_channels.iter().any(|&c| c == 0 || c > 1024) {
            v.fail("network.light_channels", "every entry must be in 1..=1024");
        }
        if n.head_channels < 2 || n.head_channels > 1024 {
            v.fail("network.head_channels", "must be in 2..=1024");
        }
        if n.coordinator_hidden == 0 || n.coordinator_hidden > 4096 {
            v.fail("network.coordinator_hidden", "must be in 1..=4096");
        }
        v.positive("network.depth_scale_m", n.depth_scale_m);
        if n.trunk == TrunkKind::Light && !n.pretrained.is_empty() {
            v.fail(
                "network.pretrained",
                "applies to trunk = \"densenet121\" only",
            );
        }
        let l = &self.learner;
        if !valid_device(&l.device) {
            v.fail("learner.device", "must be auto, cpu, cuda or cuda:N");
        }
        if l.batch_size == 0 || l.batch_size > 4096 {
            v.fail("learner.batch_size", "must be in 1..=4096");
        }
        for (name, value) in [
            ("learner.learning_rate", l.learning_rate),
            (
                "learner.coordinator_learning_rate",
                l.coordinator_learning_rate,
            ),
            ("learner.huber_delta", l.huber_delta),
        ] {
            if !(value.is_finite() && value > 0.0) {
                v.fail(name, "must be a finite number > 0");
            }
        }
        if !(l.momentum.is_finite() && (0.0..1.0).contains(&l.momentum)) {
            v.fail("learner.momentum", "must be in [0, 1)");
        }
        if !(l.weight_decay.is_finite() && l.weight_decay >= 0.0) {
            v.fail("learner.weight_decay", "must be a finite number >= 0");
        }
        if l.broadcast_every == 0 {
            v.fail("learner.broadcast_every", "must be at least 1");
        }
        if l.keep_checkpoints == 0 {
            v.fail("learner.keep_checkpoints", "must be at least 1");
        }
        if l.threads > 1024 {
            v.fail("learner.threads", "must be in 0..=1024");
        }
        if l.metrics_addr.parse::<std::net::SocketAddr>().is_err() {
            v.fail(
                "learner.metrics_addr",
                "must be an IP address and port, e.g. 127.0.0.1:9101",
            );
        }
        let sc = &self.schedule;
        if sc
            .epsilon
            .iter()
            .any(|e| !(e.is_finite() && (0.0..=1.0).contains(e)))
        {
            v.fail("schedule.epsilon", "both values must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&sc.coordinator_epsilon) {
            v.fail("schedule.coordinator_epsilon", "must be in [0, 1]");
        }
        if sc.target_candidates == 0 {
            v.fail("schedule.target_candidates", "must be at least 1");
        }
        if sc.curriculum.windows(2).any(|w| w[0].until >= w[1].until)
            || sc.curriculum.first().is_some_and(|s| s.until == 0)
        {
            v.fail(
                "schedule.curriculum",
                "stages must end at increasing, positive `until` iterations",
            );
        }
        let a = &self.actor;
        if !valid_device(&a.device) {
            v.fail("actor.device", "must be auto, cpu, cuda or cuda:N");
        }
        if a.threads > 1024 {
            v.fail("actor.threads", "must be in 0..=1024");
        }
        if a.attempt_max_actions == 0 {
            v.fail("actor.attempt_max_actions", "must be at least 1");
        }
        if a.scene_max_failed_attempts == 0 {
            v.fail("actor.scene_max_failed_attempts", "must be at least 1");
        }
        if self.learner.grasp_outside_negatives > 64 {
            v.fail("learner.grasp_outside_negatives", "must be at most 64");
        }
        if !(0.0..=1.0).contains(&a.grasp_exploration) {
            v.fail("actor.grasp_exploration", "must be a probability in [0, 1]");
        }
        if !(a.teacher_share.is_finite() && (0.0..=1.0).contains(&a.teacher_share)) {
            v.fail("actor.teacher_share", "must be a number in [0, 1]");
        } else if a.teacher_share > 0.0 && a.teacher == TeacherChoice::None {
            v.fail(
                "actor.teacher_share",
                "is above 0 but actor.teacher is \"none\": name the teacher (planner or heuristic)",
            );
        }
        if a.metrics_addr.parse::<std::net::SocketAddr>().is_err() {
            v.fail(
                "actor.metrics_addr",
                "must be an IP address and port, e.g. 127.0.0.1:9102",
            );
        }
        let e = &self.eval;
        if e.trials == 0 {
            v.fail("eval.trials", "must be at least 1");
        }
        if e.objects == 0 || e.objects > 64 {
            v.fail("eval.objects", "must be in 1..=64");
        }
        if e.max_actions == 0 || e.max_consecutive_failures == 0 {
            v.fail(
                "eval.max_actions",
                "and eval.max_consecutive_failures must be at least 1",
            );
        }
        if !(e.test_time_learning_rate.is_finite()
            && (0.0..=1.0).contains(&e.test_time_learning_rate))
        {
            v.fail("eval.test_time_learning_rate", "must be a number in [0, 1]");
        }
        let pl = &self.planner;
        if !(1..=3).contains(&pl.depth) {
            v.fail("planner.depth", "must be 1, 2 or 3");
        }
        if pl.grasps == 0 {
            v.fail("planner.grasps", "must be at least 1");
        }
        if pl.depth >= 2 && (pl.pushes == 0 || pl.grasps_after_push == 0) {
            v.fail(
                "planner.pushes",
                "and planner.grasps_after_push must be at least 1 at depth 2 or more",
            );
        }
        if pl.depth == 3 && pl.pushes_after_push == 0 {
            v.fail("planner.pushes_after_push", "must be at least 1 at depth 3");
        }
        if !(pl.budget_scale.is_finite() && (0.01..=100.0).contains(&pl.budget_scale)) {
            v.fail("planner.budget_scale", "must be a number in [0.01, 100]");
        }
        if pl.grasp_stride_cells == 0 || pl.grasp_stride_cells > 32 {
            v.fail("planner.grasp_stride_cells", "must be in 1..=32");
        }
        if pl.grasp_ring_cells > 32 {
            v.fail("planner.grasp_ring_cells", "must be at most 32");
        }
        let ns = &self.ipc.namespace;
        if ns.is_empty()
            || ns.len() > 32
            || !ns
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            v.fail(
                "ipc.namespace",
                "must be 1 to 32 letters, digits, `_` or `-`",
            );
        }
        if self
            .ipc
            .root
            .as_ref()
            .is_some_and(|r| r.is_empty() || r.len() > 40)
        {
            v.fail(
                "ipc.root",
                "must be a path of 1 to 40 bytes (iceoryx2 socket paths are short)",
            );
        }
        let r = &self.replay;
        if r.capacity_items == 0 || r.capacity_items > 1 << 26 {
            v.fail("replay.capacity_items", "must be in 1..=67108864");
        }
        if (r.capacity_items as u64) < r.min_size_to_sample {
            v.fail(
                "replay.min_size_to_sample",
                "must not exceed replay.capacity_items",
            );
        }
        if r.capacity_bytes < 1 << 20 {
            v.fail("replay.capacity_bytes", "must be at least 1 MiB");
        }
        if !(r.alpha.is_finite() && (0.0..=1.0).contains(&r.alpha)) {
            v.fail("replay.alpha", "must be in [0, 1]");
        }
        if !(r.beta.is_finite() && (0.0..=1.0).contains(&r.beta)) {
            v.fail("replay.beta", "must be in [0, 1]");
        }
        if !(r.priority_epsilon.is_finite() && r.priority_epsilon > 0.0) {
            v.fail("replay.priority_epsilon", "must be a finite number > 0");
        }
        if !(r.samples_per_insert.is_finite() && r.samples_per_insert >= 0.0) {
            v.fail("replay.samples_per_insert", "must be a finite number >= 0");
        }
        if !(r.error_buffer.is_finite() && r.error_buffer >= 1.0) {
            v.fail("replay.error_buffer", "must be a finite number >= 1");
        }
        if r.max_publishers == 0 || r.max_publishers > 1024 {
            v.fail("replay.max_publishers", "must be in 1..=1024");
        }
        if r.max_samplers == 0 || r.max_samplers > 64 {
            v.fail("replay.max_samplers", "must be in 1..=64");
        }
        if r.max_message_bytes < 4096 || r.max_message_bytes > 64 << 20 {
            v.fail("replay.max_message_bytes", "must be in 4096..=67108864");
        }
        if r.metrics_addr.parse::<std::net::SocketAddr>().is_err() {
            v.fail(
                "replay.metrics_addr",
                "must be an IP address and port, e.g. 127.0.0.1:9100",
            );
        }
        v.finish()
    }
}

/// Collects the first broken rule; later checks are skipped once one failed.
#[derive(Default)]
struct Validator {
    first: Option<ConfigError>,
}

impl Validator {
    fn fail(&mut self, field: &str, rule: &str) {
        if self.first.is_none() {
            self.first = Some(ConfigError::Invalid {
                origin: String::new(),
                field: field.to_string(),
                rule: rule.to_string(),
            });
        }
    }
    fn finite(&mut self, field: &str, values: &[f32]) {
        if values.iter().any(|x| !x.is_finite()) {
            self.fail(field, "must be finite");
        }
    }
    fn positive(&mut self, field: &str, value: f32) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(field, "must be a finite number > 0");
        }
    }
    fn non_negative(&mut self, field: &str, value: f32) {
        if !(value.is_finite() && value >= 0.0) {
            self.fail(field, "must be a finite number >= 0");
        }
    }
    fn finish(self) -> Result<(), ConfigError> {
        self.first.map_or(Ok(()), Err)
    }
}

/// Every float of the schema is an `f32`; serde widens it to `f64` (618.62 would print as
/// 618.6199951171875). Re-reading each through `f32`'s shortest decimal form prints what the
/// user wrote.
fn shortest_f32_floats(value: &mut toml::Value) {
    match value {
        toml::Value::Float(x) => {
            *x = (*x as f32)
                .to_string()
                .parse()
                .expect("an f32 prints as a parseable decimal");
        }
        toml::Value::Array(items) => items.iter_mut().for_each(shortest_f32_floats),
        toml::Value::Table(table) => table.iter_mut().for_each(|(_, v)| shortest_f32_floats(v)),
        _ => {}
    }
}

/// `auto`, `cpu`, `cuda` or `cuda:N` (the learner resolves it against what libtorch sees).
fn valid_device(s: &str) -> bool {
    matches!(s, "auto" | "cpu" | "cuda")
        || s.strip_prefix("cuda:")
            .is_some_and(|n| !n.is_empty() && n.parse::<u16>().is_ok())
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_mirrors_the_code_defaults() {
        let parsed = Config::from_toml_str(DEFAULT_CONFIG_TOML, "default.toml").unwrap();
        assert_eq!(parsed, Config::default());
    }

    #[test]
    fn print_config_round_trips() {
        let c = Config::default();
        let printed = c.to_toml_string();
        let again = Config::from_toml_str(&printed, "printed").unwrap();
        assert_eq!(again, c);
        assert!(printed.contains("fx = 618.62\n"), "{printed}");
    }

    #[test]
    fn unknown_field_is_named() {
        let err = Config::from_toml_str("[sim.camera]\nfocal = 3.0\n", "bad.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("bad.toml") && msg.contains("focal"), "{msg}");
    }

    #[test]
    fn broken_rule_names_field_and_rule() {
        let err = Config::from_toml_str("[sim.camera]\nfx = -1.0\n", "bad.toml").unwrap_err();
        match &err {
            ConfigError::Invalid {
                field,
                rule,
                origin,
            } => {
                assert_eq!(field, "sim.camera.fx");
                assert!(rule.contains("> 0"));
                assert_eq!(origin, "bad.toml");
            }
            other => panic!("unexpected {other:?}"),
        }
        let err =
            Config::from_toml_str("[sim.workspace]\nx = [0.1, -0.1]\n", "w.toml").unwrap_err();
        assert!(err.to_string().contains("sim.workspace.x"), "{err}");
        for bad in ["-0.01", "2.0", "nan"] {
            let text = format!("[eval]\ntest_time_learning_rate = {bad}\n");
            let err = Config::from_toml_str(&text, "e.toml").unwrap_err();
            assert!(
                err.to_string().contains("eval.test_time_learning_rate"),
                "{bad}: {err}"
            );
        }
        for bad in ["0.0", "1.0", "nan"] {
            let text = format!("[method]\ncoordinator_grasp_probability = {bad}\n");
            let err = Config::from_toml_str(&text, "m.toml").unwrap_err();
            assert!(
                err.to_string()
                    .contains("method.coordinator_grasp_probability"),
                "{bad}: {err}"
            );
        }
        let err =
            Config::from_toml_str("[method]\naction_type = \"pushy\"\n", "m.toml").unwrap_err();
        assert!(err.to_string().contains("action_type"), "{err}");
        let c = Config::from_toml_str("[method]\naction_type = \"t_g\"\n", "m.toml").unwrap();
        assert_eq!(c.method.action_type, ActionTypeRule::TG);
        let err = Config::from_toml_str("[method]\namodal = \"learned\"\n", "m.toml").unwrap_err();
        assert!(
            err.to_string().contains("method.amodal_checkpoint"),
            "{err}"
        );
        let err = Config::from_toml_str("[method]\namodal = \"guessed\"\n", "m.toml").unwrap_err();
        assert!(err.to_string().contains("amodal"), "{err}");
        let text = "[method]\namodal = \"learned\"\namodal_checkpoint = \"a.safetensors\"\n";
        let c = Config::from_toml_str(text, "m.toml").unwrap();
        assert_eq!(c.method.amodal, AmodalMode::Learned);
    }

    #[test]
    fn partial_file_takes_defaults_for_the_rest() {
        let c = Config::from_toml_str("[run]\nseed = 7\n", "partial.toml").unwrap();
        assert_eq!(c.run.seed, 7);
        assert_eq!(c.sim, SimConfig::default());
    }

    #[test]
    fn wrong_type_is_a_parse_error_naming_the_key() {
        let err = Config::from_toml_str("[sim.camera]\nwidth = \"wide\"\n", "t.toml").unwrap_err();
        assert!(matches!(err, ConfigError::Parse { .. }));
        assert!(err.to_string().contains("width"), "{err}");
    }
}
