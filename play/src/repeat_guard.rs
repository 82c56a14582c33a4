//! Not trying again what just failed on a scene that did not change (`method.repeat_guard`).
//!
//! A greedy policy is a function of its state, and the simulator is deterministic: an action
//! that changed nothing (a push through free space, a grasp that closed on air) leaves the
//! state as it was, so the policy chooses the same action again, and again, until the trial
//! ends. On the shipped policy this was most of what failed: 60 of the 78 failed
//! random-30-hard trials at seed 0 repeated an action that had just changed nothing, and 10 of
//! the 12 failed random-15 trials repeated a missed grasp.
//!
//! The guard sees only what the policy sees: the height map before and after its own action.
//! When fewer than [`UNCHANGED_CELLS_224`] cells (per 224 × 224) moved by more than
//! [`CHANGED_M`] — the change test of the VPG lineage's code — the scene counts as unchanged,
//! and the action joins the excluded ones: its primitive's Q is cut within `radius` cells of
//! its cell at its rotation (and, for a grasp, at the same closing axis turned 180°, which is
//! the same grasp). Any change clears the exclusions. The next argmax is the policy's own
//! second choice.

use opg_common::action::{Action, Primitive};
use opg_policy::net::head_index;
use tch::Tensor;

/// A cell whose height moved by more than this (m) has changed.
pub const CHANGED_M: f32 = 0.01;

/// A scene with at most this many changed cells per 224 × 224 map is unchanged (VPG's 300).
pub const UNCHANGED_CELLS_224: usize = 300;

/// Q given to excluded actions: below anything a head can output.
const EXCLUDED_Q: f64 = -1.0e9;

/// Whether the height map `after` shows the same scene as `before` (both `side` × `side`).
pub fn unchanged(before: &[f32], after: &[f32], side: usize) -> bool {
    let allowed = UNCHANGED_CELLS_224 * side * side / (224 * 224);
    let changed = before
        .iter()
        .zip(after)
        .filter(|(b, a)| (*a - *b).abs() > CHANGED_M)
        .count();
    changed <= allowed
}

/// One trial's (or one episode's) memory of its failed actions on the unchanged scene.
#[derive(Debug, Clone)]
pub struct RepeatGuard {
    radius: usize,
    /// The last action, and the height map it was chosen on; `None` before the first.
    last: Option<(Action, Vec<f32>)>,
    excluded: Vec<Action>,
}

impl RepeatGuard {
    /// A guard that cuts within `radius` cells (`method.repeat_guard_cells`), or `None` (off).
    pub fn new(radius: Option<usize>) -> Option<Self> {
        radius.map(|radius| RepeatGuard {
            radius,
            last: None,
            excluded: Vec::new(),
        })
    }

    /// The actions excluded now.
    pub fn excluded(&self) -> &[Action] {
        &self.excluded
    }

    /// Sees the state the policy is about to decide on (its height map, `side` × `side`): the
    /// last action joins the exclusions when it changed nothing, and any change clears them.
    pub fn observe(&mut self, height: &[f32], side: usize) {
        if let Some((action, before)) = self.last.take() {
            if unchanged(&before, height, side) {
                self.excluded.push(action);
            } else {
                self.excluded.clear();
            }
        }
    }

    /// Cuts the excluded actions out of `q` (`[R, 2, S, S]`, changed in place).
    pub fn exclude(&self, q: &mut Tensor) {
        let size = q.size();
        let (rotations, side) = (size[0], size[2]);
        for a in &self.excluded {
            let mut turns = vec![i64::from(a.rotation)];
            if a.primitive == Primitive::Grasp && rotations % 2 == 0 {
                turns.push((i64::from(a.rotation) + rotations / 2) % rotations);
            }
            let window = |at: u16| {
                let lo = (i64::from(at) - self.radius as i64).max(0);
                let hi = (i64::from(at) + self.radius as i64 + 1).min(side);
                (lo, hi - lo)
            };
            let ((r0, rn), (c0, cn)) = (window(a.row), window(a.col));
            for t in turns {
                let _ = q
                    .narrow(0, t, 1)
                    .narrow(1, head_index(a.primitive), 1)
                    .narrow(2, r0, rn)
                    .narrow(3, c0, cn)
                    .fill_(EXCLUDED_Q);
            }
        }
    }

    /// Remembers the action chosen on the state last observed (its height map).
    pub fn acted(&mut self, action: Action, height: &[f32]) {
        self.last = Some((action, height.to_vec()));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_policy::net::best_action;
    use tch::{Device, Kind};

    const SIDE: usize = 32;

    fn maps() -> Tensor {
        // Q rises along the columns and falls down the rows and with the rotation: each
        // head's argmax is the last column of row 0 at rotation 0, its runner-up beside it.
        let line = || Tensor::arange(SIDE as i64, (Kind::Float, Device::Cpu));
        let cols = line() / SIDE as f64;
        let rows = line() * -1.0;
        let turns = Tensor::arange(4, (Kind::Float, Device::Cpu)) * -100.0;
        (cols.view([1, 1, 1, SIDE as i64])
            + rows.view([1, 1, SIDE as i64, 1])
            + turns.view([4, 1, 1, 1]))
        .expand([4, 2, SIDE as i64, SIDE as i64], false)
        .contiguous()
    }

    fn flat(h: f32) -> Vec<f32> {
        vec![h; SIDE * SIDE]
    }

    #[test]
    fn a_scene_is_unchanged_below_the_scaled_cell_count() {
        let before = flat(0.0);
        // 32 × 32 allows 300 · 1024 / 50176 = 6 changed cells.
        let mut after = before.clone();
        for c in after.iter_mut().take(6) {
            *c = 0.05;
        }
        assert!(unchanged(&before, &after, SIDE));
        after[6] = 0.05;
        assert!(!unchanged(&before, &after, SIDE));
        // Moves of a centimetre or less are not changes.
        assert!(unchanged(&before, &flat(CHANGED_M), SIDE));
    }

    #[test]
    fn a_failed_action_on_an_unchanged_scene_is_not_chosen_again() {
        let mut guard = RepeatGuard::new(Some(2)).unwrap();
        let scene = flat(0.0);
        guard.observe(&scene, SIDE);
        let mut q = maps();
        guard.exclude(&mut q);
        let first = best_action(&q, Primitive::Grasp).action;
        guard.acted(first, &scene);
        // Nothing moved: the same grasp, its neighbours within 2 cells and its twin at the
        // opposite rotation are out; the next best lies 3 columns away.
        guard.observe(&scene, SIDE);
        assert_eq!(guard.excluded(), &[first]);
        let mut q = maps();
        guard.exclude(&mut q);
        let second = best_action(&q, Primitive::Grasp).action;
        assert_eq!((second.rotation, second.col), (0, first.col - 3));
        let twin = (first.rotation + 2) % 4;
        let at = |rotation: u8, col: u16| {
            q.double_value(&[i64::from(rotation), 1, i64::from(first.row), i64::from(col)])
        };
        assert_eq!(at(twin, first.col), EXCLUDED_Q);
        // The push head is untouched.
        assert_eq!(best_action(&q, Primitive::Push).action.col, first.col);
        // A scene that changed clears the exclusions.
        guard.acted(second, &scene);
        let mut moved = scene.clone();
        for c in moved.iter_mut().take(100) {
            *c = 0.05;
        }
        guard.observe(&moved, SIDE);
        assert!(guard.excluded().is_empty());
    }

    #[test]
    fn off_is_no_guard() {
        assert!(RepeatGuard::new(None).is_none());
    }
}
