//! Test-time learning in an evaluation trial (`eval.test_time_learning_rate`), as the VPG
//! lineage tests: after each action the policy takes one plain SGD step on that action's TD
//! target, so a grasp that failed on a scene it left unchanged is worth less the next time
//! the same state comes up. A frozen greedy policy is a function of the state and would
//! repeat it until the trial ends.
//!
//! The step works on a copy of the weights made for one trial ([`TestTimeLearner::new`]), so
//! trials stay independent: trial i gives the same result whichever trials ran before it.
//! Batch norm stays in eval mode (its running statistics are not touched; the gradient still
//! reaches its affine parameters). The coordinator is not trained here.

use opg_common::action::{Action, Primitive};
use opg_common::config::Config;
use opg_policy::net::head_index;
use opg_policy::Policy;
use tch::{Kind, Reduction, Tensor};

/// A trial's own copy of the policy and its SGD step.
#[derive(Debug)]
pub struct TestTimeLearner {
    policy: Policy,
    learning_rate: f64,
    huber_delta: f64,
    grasp_twins: bool,
}

impl TestTimeLearner {
    /// A copy of `base`'s weights that this trial may change.
    pub fn new(config: &Config, base: &Policy) -> Self {
        let policy = Policy::new(&config.network, config.sim.action_space(), base.device());
        policy.copy_weights_from(base);
        TestTimeLearner {
            policy,
            learning_rate: config.eval.test_time_learning_rate,
            huber_delta: config.learner.huber_delta,
            grasp_twins: config.learner.grasp_twins,
        }
    }

    /// The trial's policy, with the steps taken so far.
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// One SGD step on the Huber loss between Q(`state`, `action`) and `target` (and, for a
    /// grasp under `learner.grasp_twins`, the same grasp turned 180°). `state` is `[1, 5, S,
    /// S]`. Returns Q at the action before the step.
    pub fn learn(&self, state: &Tensor, action: &Action, target: f32) -> f32 {
        let r = self.policy.dqn().shape().rotations;
        let mut rotations = vec![action.rotation as i64];
        if self.grasp_twins && action.primitive == Primitive::Grasp {
            rotations.push((action.rotation as i64 + r / 2) % r);
        }
        let n = rotations.len() as i64;
        let states = state.expand([n, -1, -1, -1], false);
        let maps = self.policy.dqn().q_maps(&states, &rotations, false); // [n, 2, S, S]
        let q = maps
            .select(1, head_index(action.primitive))
            .select(1, action.row as i64)
            .select(1, action.col as i64); // [n]
        let y = q.detach().zeros_like() + target as f64;
        let loss = q
            .huber_loss(&y, Reduction::Mean, self.huber_delta)
            .to_kind(Kind::Float);
        let before = q.double_value(&[0]) as f32;
        let mut vars = self.policy.dqn_vars().trainable_variables();
        for v in &mut vars {
            v.zero_grad();
        }
        loss.backward();
        tch::no_grad(|| {
            for v in &mut vars {
                let g = v.grad();
                if g.defined() {
                    let _ = v.f_sub_(&(g * self.learning_rate)).expect("SGD step");
                }
                v.zero_grad();
            }
        });
        before
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::config::NetworkConfig;
    use tch::Device;

    fn small_config(rate: f64) -> Config {
        let mut c = Config {
            network: NetworkConfig {
                light_channels: [4, 4, 8, 8],
                head_channels: 8,
                ..NetworkConfig::default()
            },
            ..Config::default()
        };
        c.sim.rotations = 4;
        let w = &c.sim.workspace;
        c.sim.heightmap.resolution = (w.x[1] - w.x[0]) / 32.0; // 32 × 32 cells
        c.eval.test_time_learning_rate = rate;
        c
    }

    fn grasp_at(rotation: u8) -> Action {
        Action {
            primitive: Primitive::Grasp,
            rotation,
            row: 12,
            col: 20,
        }
    }

    fn q_at(policy: &Policy, state: &Tensor, a: &Action) -> f32 {
        let maps = tch::no_grad(|| {
            policy
                .dqn()
                .q_maps(state, &[a.rotation as i64], false)
                .select(1, head_index(a.primitive))
        });
        maps.double_value(&[0, a.row as i64, a.col as i64]) as f32
    }

    /// libtorch's generator is global: tests that seed it take turns.
    static SEEDED: std::sync::Mutex<()> = std::sync::Mutex::new(());

    #[test]
    fn a_step_moves_q_towards_the_target_on_the_copy_only() {
        let _turn = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
        for (seed, twins) in (0..4).flat_map(|s| [(s, false), (s, true)]) {
            tch::manual_seed(seed);
            let mut config = small_config(1e-3);
            config.learner.grasp_twins = twins;
            let side = config.sim.heightmap_side() as i64;
            let base = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
            let state = Tensor::rand([1, 5, side, side], (Kind::Float, Device::Cpu));
            let (a, twin) = (grasp_at(1), grasp_at(3)); // R = 4: the twin of 1 is 3
            let before = q_at(&base, &state, &a);
            let twin_before = q_at(&base, &state, &twin);
            let learner = TestTimeLearner::new(&config, &base);
            assert_eq!(q_at(learner.policy(), &state, &a), before, "an exact copy");
            let target = before.max(twin_before) + 0.5;
            let reported = learner.learn(&state, &a, target);
            assert!((reported - before).abs() < 1e-5, "Q before the step");
            let after = q_at(learner.policy(), &state, &a);
            let twin_after = q_at(learner.policy(), &state, &twin);
            let case = format!("seed {seed}, twins {twins}: {before} {twin_before} → {after} {twin_after}, target {target}");
            if twins {
                // Both rows were trained: the squared error over the pair fell (one of the
                // two may move away where their gradients oppose).
                let error = |q: f32, t: f32| (target - q).powi(2) + (target - t).powi(2);
                assert!(
                    error(after, twin_after) < error(before, twin_before),
                    "{case}"
                );
                assert_ne!(twin_after, twin_before, "the 180° twin trained too: {case}");
            } else {
                assert!(after > before, "towards the target: {case}");
            }
            assert_eq!(
                q_at(&base, &state, &a),
                before,
                "the base weights are untouched"
            );
        }
    }

    #[test]
    fn a_fresh_copy_starts_from_the_base_again() {
        let _turn = SEEDED.lock().unwrap_or_else(|e| e.into_inner());
        tch::manual_seed(4);
        let config = small_config(0.05);
        let side = config.sim.heightmap_side() as i64;
        let base = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
        let state = Tensor::rand([1, 5, side, side], (Kind::Float, Device::Cpu));
        let a = grasp_at(0);
        let first = TestTimeLearner::new(&config, &base);
        first.learn(&state, &a, 5.0);
        let second = TestTimeLearner::new(&config, &base);
        assert_eq!(q_at(second.policy(), &state, &a), q_at(&base, &state, &a));
        assert_ne!(q_at(first.policy(), &state, &a), q_at(&base, &state, &a));
    }
}
