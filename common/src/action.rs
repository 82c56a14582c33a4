//! The action vocabulary, one type each from the simulator through the wire to the decision
//! (ARCHITECTURE §4): which primitive, at which heightmap cell, at which rotation.
//!
//! Rotation k of `sim.rotations` = R has angle θ_k = k · 360°/R in the table plane, measured
//! from +x towards +y, i.e. from increasing column towards increasing row. The simulator turns
//! its primitives by it, the wire records k, and the networks compute one Q map per k.

use serde::{Deserialize, Serialize};

/// Push or grasp. JSON spells it lowercase; the wire carries the variant index (push 0,
/// grasp 1), which is also the channel order of the Q maps ([`Primitive::head`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Primitive {
    /// A push along the rotation angle.
    Push,
    /// A grasp closing along the rotation angle.
    Grasp,
}

impl Primitive {
    /// Both, in head order.
    pub const ALL: [Primitive; 2] = [Primitive::Push, Primitive::Grasp];

    /// The channel of this primitive's head in the Q maps (push 0, grasp 1).
    pub fn head(self) -> usize {
        match self {
            Primitive::Push => 0,
            Primitive::Grasp => 1,
        }
    }
}

/// A primitive at a heightmap cell and rotation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Action {
    /// Push or grasp.
    pub primitive: Primitive,
    /// Heightmap row (follows y).
    pub row: u16,
    /// Heightmap column (follows x).
    pub col: u16,
    /// Rotation index k in `0..sim.rotations`.
    pub rotation: u8,
}

impl Action {
    /// The action at (row, col) and rotation k, from the indices the maps and grids use.
    ///
    /// Panics if an index does not fit its field: heightmap sides are at most 1024 cells and
    /// rotations at most 64 (the configuration enforces both), so that is a bug.
    pub fn at(primitive: Primitive, row: usize, col: usize, rotation: usize) -> Self {
        let narrow = |v: usize, what: &str| -> u16 {
            u16::try_from(v).unwrap_or_else(|_| panic!("{what} {v} does not fit an action"))
        };
        Action {
            primitive,
            row: narrow(row, "row"),
            col: narrow(col, "column"),
            rotation: u8::try_from(rotation)
                .unwrap_or_else(|_| panic!("rotation {rotation} does not fit an action")),
        }
    }

    /// (row, col) as indices.
    pub fn cell(&self) -> (usize, usize) {
        (usize::from(self.row), usize::from(self.col))
    }

    /// The cell's index in a row-major `side × side` map.
    pub fn flat_cell(&self, side: usize) -> usize {
        usize::from(self.row) * side + usize::from(self.col)
    }

    /// The rotation as an index.
    pub fn rotation_index(&self) -> usize {
        usize::from(self.rotation)
    }
}

/// The angle of rotation `k` of `rotations`, radians.
pub fn rotation_angle(k: usize, rotations: usize) -> f32 {
    k as f32 * std::f32::consts::TAU / rotations as f32
}

/// The actions the simulator executes and the networks score: every cell of the `side × side`
/// heightmap at every one of `rotations` rotations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ActionSpace {
    /// Heightmap cells per side.
    pub side: usize,
    /// Rotations (`sim.rotations`).
    pub rotations: usize,
}

/// One head's best action over every rotation and cell, and its Q.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestAction {
    /// Where and at which rotation.
    pub action: Action,
    /// Q there.
    pub q: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_index_row_major() {
        let a = Action::at(Primitive::Grasp, 3, 5, 7);
        assert_eq!(a.cell(), (3, 5));
        assert_eq!(a.flat_cell(224), 3 * 224 + 5);
        assert_eq!(a.rotation_index(), 7);
    }

    #[test]
    fn rotations_turn_from_x_towards_y() {
        assert_eq!(rotation_angle(0, 16), 0.0);
        assert!((rotation_angle(4, 16) - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((rotation_angle(2, 8) - rotation_angle(4, 16)).abs() < 1e-6);
    }

    #[test]
    #[should_panic(expected = "rotation 300")]
    fn an_index_that_does_not_fit_is_a_bug() {
        Action::at(Primitive::Push, 0, 0, 300);
    }

    #[test]
    fn json_spells_primitives_lowercase() {
        let a = Action::at(Primitive::Push, 1, 2, 3);
        let text = serde_json::to_string(&a).unwrap();
        assert!(text.contains("\"push\""), "{text}");
    }
}
