//! Evaluation trials (DESIGN §7) with fixed seeds, so every evaluation point and every method
//! sees the same scenes: a random scene of `objects` blocks, a target (random, or the most
//! occluded), and the greedy policy (ε = 0) until the target is retrieved, `max_actions` pass,
//! or `max_consecutive_failures` actions in a row fail (a grasp that does not retrieve the
//! target, or a push that moves nothing). With `eval.test_time_learning_rate` > 0 the policy
//! learns from each of the trial's own actions as it goes ([`crate::test_time`]).

use opg_common::config::Config;
use opg_common::coordinator::coordinator_features;
use opg_common::learner_protocol::Stage;
use opg_common::rewards::{reward, td_target};
use opg_common::wire::{ActionRecord, OutcomeFacts, PrimitiveKind};
use opg_policy::input::states_tensor;
use opg_policy::net::grasps_inside_mask;
use opg_policy::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Tensor;

use crate::decide::{best_qs, choose, DecisionContext};
use crate::sim::masks::{occlusion_stats, OcclusionStats};
use crate::sim::{Action, Perception, Primitive, SimError, Simulator};
use crate::target_mask::MaskSource;
use crate::test_time::TestTimeLearner;

/// Which target a trial asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum TrialTarget {
    /// A random visible object.
    Random,
    /// The most occluded visible object.
    MostOccluded,
}

/// One protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Protocol {
    /// Objects per scene.
    pub objects: usize,
    /// Target choice.
    pub target: TrialTarget,
    /// Actions per trial at most.
    pub max_actions: u32,
    /// A trial ends after this many failed actions in a row.
    pub max_consecutive_failures: u32,
    /// Trials.
    pub trials: u32,
    /// Seed of trial 0 (trial i uses seed + i).
    pub seed: u64,
}

/// What one trial did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialResult {
    /// Trial index.
    pub trial: u32,
    /// The target was retrieved.
    pub success: bool,
    /// Grasp attempts.
    pub grasps: u32,
    /// Push attempts.
    pub pushes: u32,
    /// Occlusion ratio of the target at the start.
    pub initial_occlusion: f32,
}

/// The protocol's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalSummary {
    /// Trials run.
    pub trials: u32,
    /// Fraction of trials that retrieved the target.
    pub success_rate: f64,
    /// Mean grasp + push attempts per trial (all trials).
    pub mean_attempts: f64,
    /// Mean attempts over the successful trials.
    pub mean_attempts_successful: f64,
    /// Every trial.
    pub results: Vec<TrialResult>,
}

/// The greedy decision context of an evaluation under `config`'s rule: the learner's stage,
/// coordinator readiness and T_g, with ε = 0.
pub fn greedy_context(
    config: &Config,
    stage: Stage,
    coordinator_ready: bool,
    t_g: f32,
) -> DecisionContext {
    DecisionContext::new(&config.method, stage, coordinator_ready, 0.0, t_g)
}

/// Trial `index`'s scene (seed `protocol.seed + index`) and its target, as every method and
/// every diagnostic sees them.
pub fn trial_scene(
    config: &Config,
    perception: &Perception,
    protocol: &Protocol,
    index: u32,
) -> Result<(Simulator, OcclusionStats), SimError> {
    let seed = protocol.seed.wrapping_add(index as u64);
    let sim = Simulator::random(
        &config.sim,
        protocol.objects,
        crate::sim::Palette::Vpg,
        seed,
    )?;
    let obs = perception.observe(&sim);
    let stats: Vec<_> = occlusion_stats(&sim, &perception.camera, &obs.frame)
        .into_iter()
        .filter(|s| s.visible_pixels > 0)
        .collect();
    if stats.is_empty() {
        return Err(SimError::Scene(format!(
            "trial {index}: no object is visible"
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let pick = match protocol.target {
        TrialTarget::Random => stats[rng.random_range(0..stats.len())],
        TrialTarget::MostOccluded => *stats
            .iter()
            .max_by(|a, b| a.occlusion_ratio.total_cmp(&b.occlusion_ratio))
            .expect("non-empty"),
    };
    Ok((sim, pick))
}

/// Q maps of one state `[1, 5, S, S]`, grasps restricted to the target's mask under
/// `method.grasp_inside_mask`.
fn q_maps(config: &Config, policy: &Policy, x: &Tensor) -> Tensor {
    let q = policy.dqn().infer(x);
    if config.method.grasp_inside_mask {
        grasps_inside_mask(&q, x)
    } else {
        q
    }
}

/// The previous action of a trial, kept for test-time learning until its next state is seen.
struct Pending {
    state: Tensor,
    action: ActionRecord,
    inside_amodal: bool,
    occlusion_before: f32,
}

/// Runs one trial; the policy perceives its target through `masks` (`method.amodal`).
pub fn trial(
    config: &Config,
    policy: &Policy,
    masks: &MaskSource,
    context: DecisionContext,
    protocol: &Protocol,
    index: u32,
) -> Result<TrialResult, SimError> {
    let learner =
        (config.eval.test_time_learning_rate > 0.0).then(|| TestTimeLearner::new(config, policy));
    let policy = learner.as_ref().map_or(policy, |l| l.policy());
    let mut pending: Option<Pending> = None;
    let perception = Perception::new(&config.sim);
    let (mut sim, pick) = trial_scene(config, &perception, protocol, index)?;
    let target = pick.index;
    let side = config.sim.heightmap_side();
    let m = &config.method;
    let mut result = TrialResult {
        trial: index,
        success: false,
        grasps: 0,
        pushes: 0,
        initial_occlusion: pick.occlusion_ratio,
    };
    let (mut failures_in_row, mut grasp_failures) = (0, 0);
    for _ in 0..protocol.max_actions {
        let obs = perception.observe(&sim);
        // The exact masks give the test-time learner its rewards; the policy sees `view`.
        let truth = perception.masks(&sim, &obs, target)?;
        let view = masks.view(&perception, &obs, &truth)?;
        let state = view.wire_heightmaps(&obs);
        let x = states_tensor(&[&state], config.network.depth_scale_m, policy.device());
        let mut q = q_maps(config, policy, &x);
        if let (Some(learner), Some(p)) = (&learner, pending.take()) {
            // The previous action's TD target as the learner would form it (the trial goes on,
            // so it was not terminal), one step, and this state's maps again.
            let (next_push, next_grasp) = best_qs(&q);
            let facts = match p.action.primitive {
                PrimitiveKind::Grasp => OutcomeFacts::Grasp {
                    target_grasped: false,
                    inside_amodal: p.inside_amodal,
                },
                PrimitiveKind::Push => OutcomeFacts::Push {
                    occlusion_before: p.occlusion_before,
                    occlusion_after: truth.occlusion_ratio,
                },
            };
            let r = reward(&facts, next_grasp, context.t_g, m);
            let y = td_target(r, next_push.max(next_grasp), false, p.action.primitive, m);
            learner.learn(&p.state, &p.action, y);
            q = q_maps(config, policy, &x);
        }
        let (best_push, best_grasp) = best_qs(&q);
        let features = coordinator_features(
            &view.amodal_heightmap,
            &obs.heightmap.height,
            side,
            view.occlusion_ratio,
            best_push,
            best_grasp,
            grasp_failures,
            m.boundary_strip_px,
            m.occupied_height_m,
        );
        let c = choose(policy, &q, &features, context, || 1.0);
        let action = Action {
            primitive: match c.primitive {
                PrimitiveKind::Push => Primitive::Push,
                PrimitiveKind::Grasp => Primitive::Grasp,
            },
            row: c.row as usize,
            col: c.col as usize,
            rotation: c.rotation as usize,
        };
        let outcome = sim.execute(action, &obs.heightmap)?;
        if learner.is_some() {
            pending = Some(Pending {
                state: x,
                action: ActionRecord {
                    primitive: c.primitive,
                    rotation: c.rotation as u8,
                    row: c.row as u16,
                    col: c.col as u16,
                    explored: false,
                },
                inside_amodal: truth.amodal_heightmap.bits[action.row * side + action.col],
                occlusion_before: truth.occlusion_ratio,
            });
        }
        let failed = match c.primitive {
            PrimitiveKind::Grasp => {
                result.grasps += 1;
                if outcome.grasped == Some(target) {
                    result.success = true;
                    break;
                }
                grasp_failures += 1;
                true
            }
            PrimitiveKind::Push => {
                result.pushes += 1;
                outcome.moved.is_empty()
            }
        };
        if !sim.in_scene().any(|i| i == target) {
            break; // pushed out: the trial is lost
        }
        failures_in_row = if failed { failures_in_row + 1 } else { 0 };
        if failures_in_row >= protocol.max_consecutive_failures {
            break;
        }
    }
    Ok(result)
}

/// Runs every trial of a protocol.
pub fn run(
    config: &Config,
    policy: &Policy,
    masks: &MaskSource,
    context: DecisionContext,
    protocol: &Protocol,
) -> Result<EvalSummary, SimError> {
    let results: Vec<TrialResult> = (0..protocol.trials)
        .map(|i| trial(config, policy, masks, context, protocol, i))
        .collect::<Result<_, _>>()?;
    let n = results.len().max(1) as f64;
    let attempts = |r: &TrialResult| (r.grasps + r.pushes) as f64;
    let successes: Vec<&TrialResult> = results.iter().filter(|r| r.success).collect();
    Ok(EvalSummary {
        trials: protocol.trials,
        success_rate: successes.len() as f64 / n,
        mean_attempts: results.iter().map(attempts).sum::<f64>() / n,
        mean_attempts_successful: if successes.is_empty() {
            f64::NAN
        } else {
            successes.iter().map(|r| attempts(r)).sum::<f64>() / successes.len() as f64
        },
        results,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn test_time_learning_keeps_trials_independent_and_the_base_policy_unchanged() {
        let mut config = Config::default();
        config.eval.test_time_learning_rate = 0.01;
        tch::manual_seed(0);
        let side = config.sim.heightmap_side() as i64;
        let policy = Policy::new(&config.network, side, Device::Cpu);
        let base = policy.to_safetensors().expect("weights");
        let protocol = Protocol {
            objects: 4,
            target: TrialTarget::Random,
            max_actions: 3,
            max_consecutive_failures: 3,
            trials: 2,
            seed: 7,
        };
        let context = greedy_context(&config, Stage::EpsilonGreedy, false, 0.5);
        let first =
            trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 1).expect("trial 1");
        assert!(
            first.grasps + first.pushes >= 2 || first.success,
            "it learned at least once"
        );
        trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 0).expect("trial 0");
        let again = trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 1)
            .expect("trial 1 again");
        assert_eq!(
            first, again,
            "trial 1 does not depend on what ran before it"
        );
        assert!(
            policy.to_safetensors().expect("weights") == base,
            "the trials learned on their own copies"
        );
    }
}
