//! Which grasps and pushes an actor also tries on clones of its scene
//! (`actor.counterfactual_grasps`, `actor.counterfactual_pushes`).
//!
//! The grasp head has to learn which of a target's cells and rotations retrieve it, and one
//! executed grasp per action teaches it one of them. The simulator is deterministic and
//! cloneable, so at each state the actor can try more grasps on copies of the scene and send
//! each outcome as a labelled transition. This module chooses them: a quarter at the policy's
//! best grasps (where its mistakes are), a quarter on cells just around the perceived mask (its
//! edge is where a perceived mask is least sure), the rest on the mask, at drawn rotations.
//! Pushes: half the policy's best (where its mistakes are), the rest drawn from every push its
//! restrictions allow. Only what the policy perceives chooses them; the simulator's outcome is
//! the label.

use opg_common::action::{Action, Primitive};
use opg_common::seeds::SplitMix64;
use opg_policy::net::head_index;
use tch::Tensor;

/// Cells (Chebyshev) around the mask that count as "around" it.
pub const AROUND_CELLS: usize = 3;

/// Up to `k` distinct grasps other than `executed`, for a state whose perceived amodal mask is
/// `mask` (0/1, `side` × `side`) and whose decision maps are `q` (`[R, 2, S, S]`), drawn from
/// `seed`. Without a perceived mask all come from the policy's best grasps.
pub fn choose_grasps(
    k: usize,
    mask: &[u8],
    side: usize,
    q: &Tensor,
    executed: Action,
    seed: u64,
) -> Vec<Action> {
    let rotations = q.size()[0] as u64;
    let mut stream = SplitMix64::new(seed);
    let on_mask: Vec<usize> = (0..side * side).filter(|&c| mask[c] != 0).collect();
    let around = ring_around(mask, side, AROUND_CELLS);
    let (best_share, around_share) = if on_mask.is_empty() {
        (k, 0)
    } else {
        (k / 4, k / 4)
    };
    let mut chosen: Vec<Action> = Vec::with_capacity(k);
    let push = |a: Action, chosen: &mut Vec<Action>| {
        if a != executed && !chosen.contains(&a) && chosen.len() < k {
            chosen.push(a);
        }
    };
    for a in best_actions(q, Primitive::Grasp, best_share + 1) {
        if chosen.len() < best_share {
            push(a, &mut chosen);
        }
    }
    let at = |cell: usize, rotation: u64| {
        Action::at(
            Primitive::Grasp,
            cell / side,
            cell % side,
            rotation as usize,
        )
    };
    // Drawn cells: a bounded number of draws, so a tiny mask cannot loop forever.
    for (pool, share) in [(&around, around_share), (&on_mask, k)] {
        let goal = (chosen.len() + share).min(k);
        for _ in 0..8 * k {
            if chosen.len() >= goal || pool.is_empty() {
                break;
            }
            let cell = pool[(stream.next() % pool.len() as u64) as usize];
            push(at(cell, stream.next() % rotations), &mut chosen);
        }
    }
    chosen
}

/// Up to `k` distinct pushes other than `executed` for a state whose decision maps are `q`
/// (`[R, 2, S, S]`, the cells its restrictions rule out at −∞), drawn from `seed`: the first
/// half (rounded up) the policy's best pushes, the rest drawn uniformly from the allowed ones.
pub fn choose_pushes(k: usize, q: &Tensor, executed: Action, seed: u64) -> Vec<Action> {
    let mut stream = SplitMix64::new(seed);
    let best_share = k.div_ceil(2);
    let mut chosen: Vec<Action> = Vec::with_capacity(k);
    for a in best_actions(q, Primitive::Push, best_share + 1) {
        if a != executed && chosen.len() < best_share {
            chosen.push(a);
        }
    }
    let push = q.select(1, head_index(Primitive::Push)); // [R, S, S]
    let side = push.size()[2];
    let allowed: Vec<i64> =
        Vec::try_from(push.flatten(0, -1).isfinite().nonzero().view([-1])).expect("indices");
    // A bounded number of draws, so a scene with few allowed pushes cannot loop forever.
    for _ in 0..8 * k {
        if chosen.len() >= k || allowed.is_empty() {
            break;
        }
        let a = action_at(
            Primitive::Push,
            allowed[(stream.next() % allowed.len() as u64) as usize],
            side,
        );
        if a != executed && !chosen.contains(&a) {
            chosen.push(a);
        }
    }
    chosen
}

/// The `n` best `primitive` actions of decision maps `q` (`[R, 2, S, S]`), best first.
fn best_actions(q: &Tensor, primitive: Primitive, n: usize) -> Vec<Action> {
    let head = q.select(1, head_index(primitive)); // [R, S, S]
    let side = head.size()[2];
    let flat = head.flatten(0, -1);
    let n = (n as i64).min(flat.size()[0]);
    let (values, index) = flat.topk(n, 0, true, true);
    let index: Vec<i64> = Vec::try_from(index).expect("indices");
    let values: Vec<f32> = Vec::try_from(values).expect("values");
    index
        .into_iter()
        .zip(values)
        .filter(|(_, v)| v.is_finite()) // cells the decision rules out sit at −∞
        .map(|(i, _)| action_at(primitive, i, side))
        .collect()
}

/// The action at flat index `i` of one head's `[R, S, S]` maps.
fn action_at(primitive: Primitive, i: i64, side: i64) -> Action {
    let cell = (i % (side * side)) as usize;
    Action::at(
        primitive,
        cell / side as usize,
        cell % side as usize,
        (i / (side * side)) as usize,
    )
}

/// Cells within `width` cells (Chebyshev) of the mask, not on it.
fn ring_around(mask: &[u8], side: usize, width: usize) -> Vec<usize> {
    let w = width as isize;
    (0..side * side)
        .filter(|&c| mask[c] == 0)
        .filter(|&c| {
            let (r, col) = ((c / side) as isize, (c % side) as isize);
            (-w..=w).any(|dr| {
                (-w..=w).any(|dc| {
                    let (rr, cc) = (r + dr, col + dc);
                    rr >= 0
                        && cc >= 0
                        && (rr as usize) < side
                        && (cc as usize) < side
                        && mask[rr as usize * side + cc as usize] != 0
                })
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    /// A 16 × 16 state with a 4 × 4 mask at rows and columns 6–9, and decision maps at 4
    /// rotations whose best grasps are known.
    fn state() -> (Vec<u8>, Tensor) {
        let side = 16;
        let mut mask = vec![0u8; side * side];
        for r in 6..10 {
            for c in 6..10 {
                mask[r * side + c] = 1;
            }
        }
        // As the decision reads them: grasps outside the mask at −∞.
        let q = Tensor::zeros([4, 2, 16, 16], (Kind::Float, Device::Cpu));
        let outside = Tensor::from_slice(&mask).view([16, 16]).eq(0);
        let _ = q.select(1, 1).masked_fill_(&outside, f64::NEG_INFINITY);
        let _ = q.get(2).get(1).get(7).get(7).fill_(0.9);
        let _ = q.get(1).get(1).get(8).get(9).fill_(0.8);
        (mask, q)
    }

    #[test]
    fn grasps_come_from_the_policy_the_mask_and_its_ring_and_never_repeat() {
        let (mask, q) = state();
        let executed = Action::at(Primitive::Grasp, 7, 7, 2); // the best grasp itself
        let chosen = choose_grasps(8, &mask, 16, &q, executed, 5);
        assert_eq!(chosen.len(), 8, "{chosen:?}");
        assert!(!chosen.contains(&executed));
        // The best grasp other than the executed one comes first.
        assert_eq!(chosen[0], Action::at(Primitive::Grasp, 8, 9, 1));
        let ring = ring_around(&mask, 16, AROUND_CELLS);
        let (mut on, mut around) = (0, 0);
        for a in &chosen {
            assert_eq!(a.primitive, Primitive::Grasp);
            assert!(a.rotation < 4);
            let cell = a.row as usize * 16 + a.col as usize;
            on += (mask[cell] != 0) as usize;
            around += ring.contains(&cell) as usize;
        }
        assert!(around >= 2, "{chosen:?}");
        assert_eq!(
            on + around,
            8,
            "every grasp is on the mask or around it: {chosen:?}"
        );
        for (i, a) in chosen.iter().enumerate() {
            assert!(!chosen[..i].contains(a), "{a:?} twice");
        }
        // The same seed draws the same grasps; another draws others.
        assert_eq!(choose_grasps(8, &mask, 16, &q, executed, 5), chosen);
        assert_ne!(choose_grasps(8, &mask, 16, &q, executed, 6), chosen);
    }

    #[test]
    fn without_a_perceived_mask_the_policy_s_best_grasps_are_tried() {
        let q = Tensor::zeros([4, 2, 16, 16], (Kind::Float, Device::Cpu));
        let _ = q.get(2).get(1).get(7).get(7).fill_(0.9);
        let _ = q.get(1).get(1).get(8).get(9).fill_(0.8);
        let empty = vec![0u8; 256];
        let executed = Action::at(Primitive::Push, 0, 0, 0);
        let chosen = choose_grasps(2, &empty, 16, &q, executed, 1);
        assert_eq!(
            chosen,
            [
                Action::at(Primitive::Grasp, 7, 7, 2),
                Action::at(Primitive::Grasp, 8, 9, 1)
            ]
        );
        assert_eq!(ring_around(&empty, 16, 3), Vec::<usize>::new());
    }

    #[test]
    fn pushes_come_from_the_policy_s_best_then_from_the_allowed_ones_and_never_repeat() {
        // Pushes allowed only at rows 2–3, columns 4–5 of rotations 0 and 3: 8 in all.
        let q = Tensor::full(
            [4, 2, 16, 16],
            f64::NEG_INFINITY,
            (Kind::Float, Device::Cpu),
        );
        for r in [0i64, 3] {
            let _ = q.get(r).get(0).narrow(0, 2, 2).narrow(1, 4, 2).fill_(0.1);
        }
        let _ = q.get(3).get(0).get(2).get(5).fill_(0.9);
        let _ = q.get(0).get(0).get(3).get(4).fill_(0.7);
        let _ = q.get(0).get(0).get(2).get(4).fill_(0.5);
        // Grasps everywhere, better than any push: never chosen.
        let _ = q.select(1, 1).fill_(2.0);
        let executed = Action::at(Primitive::Push, 2, 5, 3); // the best push itself
        let chosen = choose_pushes(4, &q, executed, 9);
        assert_eq!(chosen.len(), 4, "{chosen:?}");
        assert_eq!(
            chosen[..2],
            [
                Action::at(Primitive::Push, 3, 4, 0),
                Action::at(Primitive::Push, 2, 4, 0)
            ],
            "the best pushes other than the executed one, best first"
        );
        for (i, a) in chosen.iter().enumerate() {
            assert_eq!(a.primitive, Primitive::Push);
            assert!(a.rotation == 0 || a.rotation == 3, "{a:?}");
            assert!((2..4).contains(&a.row) && (4..6).contains(&a.col), "{a:?}");
            assert!(!chosen[..i].contains(a) && *a != executed, "{a:?}");
        }
        assert_eq!(
            choose_pushes(4, &q, executed, 9),
            chosen,
            "same seed, same pushes"
        );
        // Asked for more than are allowed: every allowed push but the executed one, once.
        assert_eq!(choose_pushes(16, &q, executed, 9).len(), 7);
        assert_eq!(choose_pushes(0, &q, executed, 9), Vec::<Action>::new());
    }
}
