//! The paper's episodes (ARCHITECTURE §5) over the simulator: a scene of `target_candidates` plus
//! `obstacles` objects from the control record, a target chosen among the candidates (random,
//! or the most occluded in the later stage), attempts on it until it is grasped, lost, or
//! `attempt_max_actions` pass; the scene is kept until every candidate is retrieved or lost, or
//! `scene_max_failed_attempts` attempts failed. From `schedule.bury.from` a share of scenes gets
//! blocks dropped onto its first target (`schedule.bury`).

use opg_common::config::{ActorConfig, BuryConfig, Config};
use opg_common::schedule::TargetSelection;
use opg_common::seeds::mix; // independent streams per (seed, actor, scene)
use opg_ipc::learner_protocol::ControlRecord;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use opg_sim::masks::{occlusion_stats, OcclusionStats};
use opg_sim::scene::Palette;
use opg_sim::{BlockDrop, Perception, SimError, Simulator};

/// How a target attempt ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AttemptEnd {
    /// The target was grasped.
    Retrieved,
    /// The target left the workspace (pushed out, or fell).
    Lost,
    /// `attempt_max_actions` actions without success.
    OutOfActions,
}

/// Where the episode bookkeeping stands.
#[derive(Debug)]
pub struct Episodes {
    actor: ActorConfig,
    bury: BuryConfig,
    sim_config: opg_common::config::SimConfig,
    seed: u64,
    rng: ChaCha8Rng,
    /// The scene.
    pub sim: Simulator,
    /// Candidate objects still to retrieve.
    pub candidates: Vec<usize>,
    /// The current target.
    pub target: usize,
    /// Scene counter.
    pub scene_id: u64,
    /// Attempt counter.
    pub episode_id: u64,
    /// Actions in the current attempt.
    pub step: u32,
    /// Failed grasps on the current target (f_c).
    pub grasp_failures: u32,
    failed_attempts: u32,
}

impl Episodes {
    /// The first scene, from `control`.
    pub fn new(
        config: &Config,
        actor_id: u32,
        control: &ControlRecord,
        perception: &Perception,
    ) -> Result<Self, SimError> {
        let seed = mix(config.run.seed, actor_id as u64 + 1);
        let mut e = Episodes {
            actor: config.actor.clone(),
            bury: config.schedule.bury,
            sim_config: config.sim.clone(),
            seed,
            rng: ChaCha8Rng::seed_from_u64(seed),
            sim: Simulator::new(&config.sim),
            candidates: Vec::new(),
            target: 0,
            scene_id: 0,
            episode_id: 0,
            step: 0,
            grasp_failures: 0,
            failed_attempts: 0,
        };
        e.new_scene(control, perception)?;
        Ok(e)
    }

    /// Drops a new scene and picks its first target. Scenes where no candidate is visible are
    /// redrawn.
    pub fn new_scene(
        &mut self,
        control: &ControlRecord,
        perception: &Perception,
    ) -> Result<(), SimError> {
        loop {
            self.scene_id += 1;
            let count = (control.target_candidates + control.obstacles) as usize;
            let scene_seed = mix(self.seed, self.scene_id);
            self.sim = Simulator::random(&self.sim_config, count, Palette::Vpg, scene_seed)?;
            let mut in_scene: Vec<usize> = self.sim.in_scene().collect();
            in_scene.shuffle(&mut self.rng);
            in_scene.truncate(control.target_candidates as usize);
            self.candidates = in_scene;
            self.failed_attempts = 0;
            if !self.next_target(control, perception) {
                continue;
            }
            if self.bury.active_at(control.global_iteration) && self.uniform() < self.bury.share {
                // A failed burial (the target pushed out or hidden) redraws the scene.
                if !self.bury_target(perception, scene_seed)? {
                    continue;
                }
            }
            return Ok(());
        }
    }

    /// Drops `schedule.bury.blocks` blocks onto the current target; false when the target then
    /// is out of the workspace or hidden.
    fn bury_target(&mut self, perception: &Perception, scene_seed: u64) -> Result<bool, SimError> {
        let colors = opg_sim::scene::palette::VPG;
        let color = colors[self.rng.random_range(0..colors.len())].1;
        let drop = BlockDrop::onto_target(self.bury.blocks);
        let seed = mix(scene_seed, 0xb0b);
        self.sim
            .drop_blocks_onto(self.target, drop, seed, color, None)?;
        let target = self.target;
        Ok(self
            .visible_candidates(perception)
            .iter()
            .any(|s| s.index == target))
    }

    /// The remaining candidates that are in the scene and at least partly visible.
    fn visible_candidates(&mut self, perception: &Perception) -> Vec<OcclusionStats> {
        let in_scene: Vec<usize> = self.sim.in_scene().collect();
        self.candidates.retain(|c| in_scene.contains(c));
        let obs = perception.observe(&self.sim);
        occlusion_stats(&self.sim, &perception.camera, &obs.frame)
            .into_iter()
            .filter(|s| s.visible_pixels > 0 && self.candidates.contains(&s.index))
            .collect()
    }

    /// Chooses the next target among the remaining candidates that are at least partly
    /// visible; false when there is none.
    fn next_target(&mut self, control: &ControlRecord, perception: &Perception) -> bool {
        let stats = self.visible_candidates(perception);
        if stats.is_empty() {
            return false;
        }
        self.target = match control.target_selection {
            TargetSelection::Random => stats[self.rng.random_range(0..stats.len())].index,
            TargetSelection::MostOccluded => {
                stats
                    .iter()
                    .max_by(|a, b| a.occlusion_ratio.total_cmp(&b.occlusion_ratio))
                    .expect("non-empty")
                    .index
            }
        };
        self.episode_id += 1;
        self.step = 0;
        self.grasp_failures = 0;
        true
    }

    /// Books an attempt's end and moves on: the next target, or a new scene.
    pub fn end_attempt(
        &mut self,
        end: AttemptEnd,
        control: &ControlRecord,
        perception: &Perception,
    ) -> Result<(), SimError> {
        if end != AttemptEnd::Retrieved {
            self.failed_attempts += 1;
        }
        if end == AttemptEnd::OutOfActions {
            // Leave this one for now: the next attempt goes to another candidate.
            let t = self.target;
            self.candidates.retain(|&c| c != t);
        }
        if self.failed_attempts >= self.actor.scene_max_failed_attempts
            || !self.next_target(control, perception)
        {
            self.new_scene(control, perception)?;
        }
        Ok(())
    }

    /// ε-greedy's coin.
    pub fn uniform(&mut self) -> f32 {
        self.rng.random()
    }
}
