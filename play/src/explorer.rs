//! GTI's Bayesian explorer (Yang et al. 2020): where to push when the policy perceives none of
//! its target (`method.hidden_target = "explore"`, constants in `[method.gti]`).
//!
//! The posterior over pushes is the push head's Q map times a prior times a memory:
//! - **prior**: a push is promising where the height `explorer_step_px` cells ahead along its
//!   direction is more than `explorer_step_m` higher (it runs into something that may hide
//!   the target); the promising cells are summed over an `explorer_blur_px`-wide box around
//!   each cell and divided by 9, as GTI's blur does;
//! - **memory**: each of the last `explorer_memory` push end points lowers the posterior
//!   around it by a Gaussian of std `explorer_std_px` and depth `explorer_dip`, so the search
//!   moves on. A fresh trial remembers the map's centre, as GTI's reset leaves its memory.
//!
//! Departures from GTI's code, all small: the prior steps along the push direction in the map
//! instead of shifting a rotated copy of it, and sums its box in the map's axes with nothing
//! beyond the border (GTI's box lies in the rotated copy's axes, its border reflected).

use std::collections::VecDeque;

use opg_common::action::{Action, Primitive};
use opg_common::config::GtiConfig;
use tch::Tensor;

use crate::decide::Choice;

/// The explorer's memory of one trial (or training episode).
#[derive(Debug, Clone, PartialEq)]
pub struct Explorer {
    /// Push end points (row, col), oldest first.
    memory: VecDeque<(f64, f64)>,
    capacity: usize,
}

impl Explorer {
    /// A fresh memory on a `side × side` map: its centre.
    pub fn new(side: usize, g: &GtiConfig) -> Self {
        let centre = (side as f64 - 1.0) / 2.0;
        Explorer {
            memory: VecDeque::from([(centre, centre)]),
            capacity: g.explorer_memory as usize,
        }
    }

    /// The remembered end points, oldest first.
    pub fn memory(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.memory.iter().copied()
    }

    /// Remembers where a push ended, forgetting the oldest beyond `explorer_memory`.
    pub fn remember(&mut self, end: (f64, f64)) {
        self.memory.push_back(end);
        while self.memory.len() > self.capacity {
            self.memory.pop_front();
        }
    }

    /// The explorer's push on `q` over `heights`, its end `push_length_cells` away remembered.
    pub fn explore(
        &mut self,
        q: &Tensor,
        heights: &[f32],
        push_length_cells: f64,
        g: &GtiConfig,
    ) -> Choice {
        let choice = self.choose(q, heights, g);
        let a = choice.action;
        let rotations = q.size()[0] as usize;
        self.remember(opg_common::gti::push_end(
            a.cell(),
            a.rotation_index(),
            rotations,
            push_length_cells,
        ));
        choice
    }

    /// The explorer of a fresh trial or episode under `method`, if `method.hidden_target`
    /// asks for one.
    pub fn for_method(method: &opg_common::config::MethodConfig, side: usize) -> Option<Self> {
        (method.hidden_target == opg_common::config::HiddenTarget::Explore)
            .then(|| Explorer::new(side, &method.gti))
    }

    /// The push the posterior ranks first on `q` (`[R, 2, S, S]`) over `heights` (m), with
    /// its Q. Cells whose Q is not finite (cut by a decision rule) are never chosen.
    pub fn choose(&self, q: &Tensor, heights: &[f32], g: &GtiConfig) -> Choice {
        let size = q.size();
        let (rotations, side) = (size[0] as usize, size[2] as usize);
        let push_q: Vec<f32> = Vec::try_from(
            q.select(1, Primitive::Push.head() as i64)
                .flatten(0, -1)
                .to_device(tch::Device::Cpu),
        )
        .expect("a float Q map");
        let prior = push_prior(heights, side, rotations, g);
        let damping = self.damping(side, g);
        let mut best: Option<(usize, f32)> = None;
        for (i, (&qi, &p)) in push_q.iter().zip(&prior).enumerate() {
            if !qi.is_finite() {
                continue;
            }
            let posterior = qi * p * damping[i % (side * side)];
            if best.is_none_or(|(_, b)| posterior > b) {
                best = Some((i, posterior));
            }
        }
        // Every cell cut: the push head's argmax, as without the explorer.
        let Some((i, _)) = best else {
            return Choice::greedy(opg_policy::net::best_action(q, Primitive::Push));
        };
        let cell = i % (side * side);
        let action = Action::at(Primitive::Push, cell / side, cell % side, i / (side * side));
        Choice {
            action,
            q: push_q[i],
            explored: false,
        }
    }

    /// The memory's product of kernels over the map, row-major.
    fn damping(&self, side: usize, g: &GtiConfig) -> Vec<f32> {
        let two_var = 2.0 * f64::from(g.explorer_std_px).powi(2);
        let dip = f64::from(g.explorer_dip);
        (0..side * side)
            .map(|i| {
                let (r, c) = ((i / side) as f64, (i % side) as f64);
                self.memory
                    .iter()
                    .map(|&(er, ec)| {
                        1.0 - dip * (-((r - er).powi(2) + (c - ec).powi(2)) / two_var).exp()
                    })
                    .product::<f64>() as f32
            })
            .collect()
    }
}

/// GTI's push prior over `[R, S, S]` (module docs), from `heights` (m, `side × side`).
pub fn push_prior(heights: &[f32], side: usize, rotations: usize, g: &GtiConfig) -> Vec<f32> {
    assert_eq!(heights.len(), side * side, "heights are not side × side");
    let step = g.explorer_step_px as f64;
    let half = (g.explorer_blur_px / 2) as usize;
    let mut prior = Vec::with_capacity(rotations * side * side);
    for k in 0..rotations {
        let theta = k as f64 * std::f64::consts::TAU / rotations as f64;
        let (dr, dc) = (
            (theta.sin() * step).round() as i64,
            (theta.cos() * step).round() as i64,
        );
        let promising: Vec<u32> = (0..side * side)
            .map(|i| {
                let (r, c) = ((i / side) as i64 + dr, (i % side) as i64 + dc);
                let ahead = if r >= 0 && c >= 0 && (r as usize) < side && (c as usize) < side {
                    heights[r as usize * side + c as usize]
                } else {
                    0.0
                };
                u32::from(ahead - heights[i] > g.explorer_step_m)
            })
            .collect();
        let sums = BoxSums::new(&promising, side);
        for i in 0..side * side {
            let (r, c) = (i / side, i % side);
            let n = sums.sum(
                r.saturating_sub(half),
                (r + half).min(side - 1),
                c.saturating_sub(half),
                (c + half).min(side - 1),
            );
            prior.push(n as f32 / 9.0);
        }
    }
    prior
}

/// Sums over axis-aligned boxes of a `side × side` grid from its summed-area table.
struct BoxSums {
    table: Vec<u32>,
    side: usize,
}

impl BoxSums {
    fn new(values: &[u32], side: usize) -> Self {
        let w = side + 1;
        let mut table = vec![0u32; w * w];
        for r in 0..side {
            for c in 0..side {
                table[(r + 1) * w + c + 1] =
                    values[r * side + c] + table[r * w + c + 1] + table[(r + 1) * w + c]
                        - table[r * w + c];
            }
        }
        BoxSums { table, side }
    }

    /// The sum over rows r0..=r1 and columns c0..=c1.
    fn sum(&self, r0: usize, r1: usize, c0: usize, c1: usize) -> u32 {
        let w = self.side + 1;
        let t = &self.table;
        t[(r1 + 1) * w + c1 + 1] + t[r0 * w + c0] - t[r0 * w + c1 + 1] - t[(r1 + 1) * w + c0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn small() -> GtiConfig {
        GtiConfig {
            explorer_step_px: 4,
            explorer_blur_px: 3,
            explorer_std_px: 3.0,
            ..GtiConfig::default()
        }
    }

    #[test]
    fn the_prior_marks_pushes_that_run_into_a_step() {
        let side = 16;
        // A 5 cm wall at column 10.
        let heights: Vec<f32> = (0..side * side)
            .map(|i| if i % side == 10 { 0.05 } else { 0.0 })
            .collect();
        let prior = push_prior(&heights, side, 16, &small());
        let at = |k: usize, r: usize, c: usize| prior[k * side * side + r * side + c];
        // Rotation 0 (+x): the cells 4 columns before the wall (column 6) are promising; with a
        // 3-wide box a cell in column 6 sums its column's three rows: 3/9.
        assert!((at(0, 8, 6) - 3.0 / 9.0).abs() < 1e-6);
        assert!(
            (at(0, 8, 5) - 3.0 / 9.0).abs() < 1e-6,
            "column 6 in its box"
        );
        assert_eq!(at(0, 8, 3), 0.0);
        // The top row's box has two rows.
        assert!((at(0, 0, 6) - 2.0 / 9.0).abs() < 1e-6);
        // Rotation 8 (−x) runs into the wall from column 14; rotation 4 (+y) never does.
        assert!(at(8, 8, 14) > 0.0 && at(8, 8, 6) == 0.0);
        assert!((0..side * side).all(|i| prior[4 * side * side + i] == 0.0));
    }

    #[test]
    fn the_memory_keeps_the_last_end_points_from_the_centre() {
        let g = small();
        let mut e = Explorer::new(16, &g);
        assert_eq!(e.memory().collect::<Vec<_>>(), vec![(7.5, 7.5)]);
        e.remember((1.0, 2.0));
        e.remember((3.0, 4.0));
        assert_eq!(e.memory().count(), 3);
        e.remember((5.0, 6.0));
        assert_eq!(
            e.memory().collect::<Vec<_>>(),
            vec![(1.0, 2.0), (3.0, 4.0), (5.0, 6.0)]
        );
        // At a remembered point the kernel is 1 − dip; far from all of them about 1.
        let d = Explorer {
            memory: VecDeque::from([(2.0, 2.0)]),
            capacity: 3,
        }
        .damping(16, &g);
        assert!((d[2 * 16 + 2] - 0.75).abs() < 1e-6);
        assert!(d[15 * 16 + 15] > 0.999);
    }

    #[test]
    fn the_choice_is_the_posterior_argmax_and_skips_cut_cells() {
        let side = 16;
        let g = small();
        let heights: Vec<f32> = (0..side * side)
            .map(|i| if i % side == 10 { 0.05 } else { 0.0 })
            .collect();
        // Q 1 everywhere: the prior and memory decide. The largest prior, 3/9, belongs to
        // pushes whose box holds three promising cells; the memory (the centre, 7.5, 7.5)
        // favours the farthest of them, at the map's right edge in row 1 or 14 (rows 0 and
        // 15 sum two rows only) before the pushes running back into the wall.
        let q = Tensor::ones(
            [16, 2, side as i64, side as i64],
            (Kind::Float, Device::Cpu),
        );
        let e = Explorer::new(side, &g);
        let c = e.choose(&q, &heights, &g);
        assert_eq!(c.action.primitive, Primitive::Push);
        assert!([1, 14].contains(&c.action.row), "{:?}", c.action);
        assert_eq!((c.action.col, c.q), (15, 1.0), "{:?}", c.action);
        // Cut that push's rotation: a push of another rotation, with a finite Q.
        let cut = q.copy();
        let first = c.action.rotation;
        let _ = cut.get(i64::from(first)).get(0).fill_(f64::NEG_INFINITY);
        let c = e.choose(&cut, &heights, &g);
        assert!(c.action.rotation != first && c.q == 1.0, "{:?}", c.action);
        // Nothing promising anywhere: every posterior is 0 and the first cell is taken, as
        // an argmax over zeros does.
        let flat = vec![0.0f32; side * side];
        let c = e.choose(&q, &flat, &g);
        assert_eq!((c.action.rotation, c.action.row, c.action.col), (0, 0, 0));
    }
}
