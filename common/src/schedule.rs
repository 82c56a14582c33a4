//! Where the training schedule stands at a global iteration (ARCHITECTURE §5): the action-type
//! stage and ε, the obstacle curriculum, the target-selection mode. The learner evaluates it
//! and publishes the result in its control record.

use crate::config::ScheduleConfig;

/// Which way the actors choose the action type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Stage {
    /// ε-greedy on push vs grasp.
    EpsilonGreedy,
    /// The learned coordinator.
    Coordinator,
}

/// How the actors pick the target among the candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TargetSelection {
    /// Uniformly at random.
    Random,
    /// The most occluded candidate.
    MostOccluded,
}

/// The schedule at one global iteration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulePoint {
    /// Action-type choice.
    pub stage: Stage,
    /// ε: linear over the ε-greedy stage, `coordinator_epsilon` after it.
    pub epsilon: f32,
    /// Obstacles per new scene.
    pub obstacles: u32,
    /// Target candidates per new scene.
    pub target_candidates: u32,
    /// Target choice.
    pub target_selection: TargetSelection,
}

/// Evaluates the schedule at `iteration`.
pub fn at(iteration: u64, s: &ScheduleConfig) -> SchedulePoint {
    let (stage, epsilon) = if iteration < s.epsilon_greedy_iterations {
        let f = iteration as f32 / s.epsilon_greedy_iterations as f32;
        (
            Stage::EpsilonGreedy,
            s.epsilon[0] + (s.epsilon[1] - s.epsilon[0]) * f,
        )
    } else {
        (Stage::Coordinator, s.coordinator_epsilon)
    };
    SchedulePoint {
        stage,
        epsilon,
        obstacles: obstacles_at(iteration, s),
        target_candidates: s.target_candidates,
        target_selection: if iteration < s.random_target_until {
            TargetSelection::Random
        } else {
            TargetSelection::MostOccluded
        },
    }
}

fn obstacles_at(iteration: u64, s: &ScheduleConfig) -> u32 {
    let mut start = 0;
    for stage in &s.curriculum {
        if iteration < stage.until {
            let f = (iteration - start) as f64 / (stage.until - start) as f64;
            let [a, b] = stage.obstacles;
            // Floor: the count reaches the stage's end value only at the stage's end.
            return (a as f64 + (b as f64 - a as f64) * f).floor() as u32;
        }
        start = stage.until;
    }
    s.obstacles_after
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_schedule() {
        let paper = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/paper.toml");
        let s = crate::Config::from_file(&paper)
            .unwrap_or_else(|e| panic!("{e:#}"))
            .schedule;
        let p = at(0, &s);
        assert_eq!(
            (p.stage, p.epsilon, p.obstacles),
            (Stage::EpsilonGreedy, 0.5, 3)
        );
        assert_eq!(p.target_selection, TargetSelection::Random);
        assert_eq!(p.target_candidates, 7);
        assert!((at(500, &s).epsilon - 0.3).abs() < 1e-6);
        assert_eq!(at(999, &s).stage, Stage::EpsilonGreedy);
        let p = at(1000, &s);
        assert_eq!(
            (p.stage, p.epsilon, p.obstacles),
            (Stage::Coordinator, 0.0, 3),
            "the paper's coordinator stage takes no random action types"
        );
        // 3 → 8 over 1000..3000: 2000 iterations for 5 obstacles, one more every 400.
        assert_eq!(at(1399, &s).obstacles, 3);
        assert_eq!(at(1400, &s).obstacles, 4);
        assert_eq!(at(2999, &s).obstacles, 7);
        assert_eq!(at(2999, &s).target_selection, TargetSelection::Random);
        let p = at(3000, &s);
        assert_eq!(p.obstacles, 13);
        assert_eq!(p.target_selection, TargetSelection::MostOccluded);
        assert_eq!(at(4999, &s).obstacles, 13);
        assert_eq!(at(5000, &s).obstacles, 18);
        assert_eq!(at(u64::MAX, &s).obstacles, 18);
    }

    #[test]
    fn the_default_curriculum_grows_to_the_suites_scenes_in_its_last_stage() {
        let s = ScheduleConfig::default();
        assert_eq!(at(2999, &s).obstacles, 7);
        assert_eq!(at(3000, &s).obstacles, 13);
        // 13 → 23 over 3000..5000: one more every 200.
        assert_eq!(at(3199, &s).obstacles, 13);
        assert_eq!(at(3200, &s).obstacles, 14);
        assert_eq!(at(4999, &s).obstacles, 22);
        assert_eq!(at(5000, &s).obstacles, 23);
        // With the 7 target candidates, the suites' 30 objects.
        assert_eq!(at(u64::MAX, &s).obstacles + s.target_candidates, 30);
    }
}
