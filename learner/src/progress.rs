//! The global iteration count and T_g, advanced by the actors' action reports.
//!
//! Each report carries the actor's running sequence number within one process start
//! (incarnation), so the count is exact even when reports are lost or repeated: an actor's
//! first report from a new incarnation counts all its actions so far, later ones count the
//! gap since the last seen. T_g moves once per push report (β-smoothing towards that push's
//! next best grasp Q); a lost push report is a missed T_g update, nothing worse.

use std::collections::BTreeMap;

use opg_common::action::Primitive;
use opg_common::config::MethodConfig;
use opg_ipc::learner_protocol::ActionReport;

use opg_common::rewards::GraspThreshold;

pub use opg_policy::checkpoint::ActorCursor;

/// Global iteration, per-actor cursors and T_g.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    global_iteration: u64,
    actors: BTreeMap<u32, ActorCursor>,
    t_g: GraspThreshold,
}

impl Progress {
    /// A fresh run.
    pub fn new(m: &MethodConfig) -> Self {
        Progress {
            global_iteration: 0,
            actors: BTreeMap::new(),
            t_g: GraspThreshold::new(m),
        }
    }

    /// Restored from a checkpoint.
    pub fn restore(
        m: &MethodConfig,
        global_iteration: u64,
        actors: BTreeMap<u32, ActorCursor>,
        t_g: f32,
    ) -> Self {
        Progress {
            global_iteration,
            actors,
            t_g: GraspThreshold::with_value(m, t_g),
        }
    }

    /// Actions taken by all actors.
    pub fn global_iteration(&self) -> u64 {
        self.global_iteration
    }

    /// The adaptive push threshold.
    pub fn t_g(&self) -> f32 {
        self.t_g.value()
    }

    /// The per-actor cursors (for checkpoints).
    pub fn actors(&self) -> &BTreeMap<u32, ActorCursor> {
        &self.actors
    }

    /// Applies one report; returns how many actions it added to the global count.
    pub fn apply(&mut self, r: &ActionReport) -> u64 {
        let added = match self.actors.get(&r.actor_id) {
            Some(c) if c.incarnation == r.incarnation => {
                if r.sequence <= c.sequence {
                    return 0; // repeated or reordered: counted already
                }
                r.sequence - c.sequence
            }
            // A new actor, or a restarted one: every action of this incarnation so far.
            _ => r.sequence,
        };
        self.actors.insert(
            r.actor_id,
            ActorCursor {
                incarnation: r.incarnation,
                sequence: r.sequence,
            },
        );
        self.global_iteration += added;
        if r.primitive == Primitive::Push {
            self.t_g.update_after_push(r.next_best_grasp_q);
        }
        added
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(actor_id: u32, incarnation: u64, sequence: u64, push_q: Option<f32>) -> ActionReport {
        ActionReport {
            actor_id,
            incarnation,
            sequence,
            primitive: if push_q.is_some() {
                Primitive::Push
            } else {
                Primitive::Grasp
            },
            next_best_grasp_q: push_q.unwrap_or(0.9),
        }
    }

    #[test]
    fn counts_each_action_once_across_loss_repeats_and_restarts() {
        let m = MethodConfig::default();
        let mut p = Progress::new(&m);
        assert_eq!(p.apply(&report(0, 7, 1, None)), 1);
        assert_eq!(p.apply(&report(1, 9, 1, None)), 1);
        assert_eq!(
            p.apply(&report(0, 7, 1, None)),
            0,
            "a repeat counts nothing"
        );
        assert_eq!(
            p.apply(&report(0, 7, 4, None)),
            3,
            "reports 2 and 3 were lost"
        );
        assert_eq!(
            p.apply(&report(0, 8, 2, None)),
            2,
            "restarted actor: its first two"
        );
        assert_eq!(p.global_iteration(), 7);
    }

    #[test]
    fn t_g_moves_after_pushes_only() {
        let m = MethodConfig::default();
        let mut p = Progress::new(&m);
        p.apply(&report(0, 1, 1, Some(1.0)));
        assert!((p.t_g() - 0.525).abs() < 1e-6);
        p.apply(&report(0, 1, 2, None)); // a grasp with Q 0.9: T_g stays
        assert!((p.t_g() - 0.525).abs() < 1e-6);
        p.apply(&report(0, 1, 3, Some(0.0)));
        assert!((p.t_g() - 0.49875).abs() < 1e-6);
        p.apply(&report(0, 1, 3, Some(1.0))); // repeat: no second update
        assert!((p.t_g() - 0.49875).abs() < 1e-6);
    }
}
