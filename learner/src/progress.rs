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

/// Most actions one report may add: a larger gap since an actor's last seen report (a
/// million actions at the ~2 actions/s of an actor is days of lost reports) is a corrupt or
/// forged sequence number, refused so that it cannot move the iteration count the schedule,
/// the checkpoints and the stop condition read.
pub const MAX_ACTIONS_PER_REPORT: u64 = 1_000_000;

/// A report [`Progress::apply`] refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "action report of actor {actor_id} (incarnation {incarnation}) jumps {gap} actions \
     (at most {MAX_ACTIONS_PER_REPORT}); left out"
)]
pub struct ImplausibleReport {
    /// The actor.
    pub actor_id: u32,
    /// Its incarnation.
    pub incarnation: u64,
    /// Actions the report would have added.
    pub gap: u64,
}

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

    /// Applies one report; returns how many actions it added to the global count. A report
    /// that would add more than [`MAX_ACTIONS_PER_REPORT`] changes nothing.
    pub fn apply(&mut self, r: &ActionReport) -> Result<u64, ImplausibleReport> {
        let added = match self.actors.get(&r.actor_id) {
            Some(c) if c.incarnation == r.incarnation => {
                if r.sequence <= c.sequence {
                    return Ok(0); // repeated or reordered: counted already
                }
                r.sequence - c.sequence
            }
            // A new actor, or a restarted one: every action of this incarnation so far.
            _ => r.sequence,
        };
        if added > MAX_ACTIONS_PER_REPORT {
            return Err(ImplausibleReport {
                actor_id: r.actor_id,
                incarnation: r.incarnation,
                gap: added,
            });
        }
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
        Ok(added)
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

    impl Progress {
        fn apply_ok(&mut self, r: &ActionReport) -> u64 {
            self.apply(r).unwrap()
        }
    }

    #[test]
    fn a_sequence_number_jumping_too_far_is_refused_and_changes_nothing() {
        let m = MethodConfig::default();
        let mut p = Progress::new(&m);
        assert_eq!(p.apply_ok(&report(0, 7, 5, None)), 5);
        let before = p.clone();
        for forged in [
            report(0, 7, u64::MAX, Some(1.0)), // the same incarnation, far ahead
            report(0, 8, 5 + MAX_ACTIONS_PER_REPORT + 1, None), // a "restart" far ahead
            report(3, 1, u64::MAX, None),      // a new actor
        ] {
            let e = p.apply(&forged).unwrap_err();
            assert_eq!(
                (e.actor_id, e.incarnation),
                (forged.actor_id, forged.incarnation)
            );
        }
        assert_eq!(p, before, "neither the count, the cursors nor T_g moved");
        // The largest allowed jump still counts, and the actor goes on from there.
        assert_eq!(
            p.apply_ok(&report(0, 7, 5 + MAX_ACTIONS_PER_REPORT, None)),
            MAX_ACTIONS_PER_REPORT
        );
        assert_eq!(
            p.apply_ok(&report(0, 7, 6 + MAX_ACTIONS_PER_REPORT, None)),
            1
        );
    }

    #[test]
    fn counts_each_action_once_across_loss_repeats_and_restarts() {
        let m = MethodConfig::default();
        let mut p = Progress::new(&m);
        assert_eq!(p.apply_ok(&report(0, 7, 1, None)), 1);
        assert_eq!(p.apply_ok(&report(1, 9, 1, None)), 1);
        assert_eq!(
            p.apply_ok(&report(0, 7, 1, None)),
            0,
            "a repeat counts nothing"
        );
        assert_eq!(
            p.apply_ok(&report(0, 7, 4, None)),
            3,
            "reports 2 and 3 were lost"
        );
        assert_eq!(
            p.apply_ok(&report(0, 8, 2, None)),
            2,
            "restarted actor: its first two"
        );
        assert_eq!(p.global_iteration(), 7);
    }

    #[test]
    fn t_g_moves_after_pushes_only() {
        let m = MethodConfig::default();
        let mut p = Progress::new(&m);
        p.apply_ok(&report(0, 1, 1, Some(1.0)));
        assert!((p.t_g() - 0.525).abs() < 1e-6);
        p.apply_ok(&report(0, 1, 2, None)); // a grasp with Q 0.9: T_g stays
        assert!((p.t_g() - 0.525).abs() < 1e-6);
        p.apply_ok(&report(0, 1, 3, Some(0.0)));
        assert!((p.t_g() - 0.49875).abs() < 1e-6);
        p.apply_ok(&report(0, 1, 3, Some(1.0))); // repeat: no second update
        assert!((p.t_g() - 0.49875).abs() < 1e-6);
    }
}
