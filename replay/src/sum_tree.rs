//! A sum-tree over a fixed number of slots: O(log n) update, total, and prefix-sum search —
//! the structure behind proportional prioritised sampling (Schaul et al., 2016).

/// Binary tree of non-negative masses; leaf `i` holds slot `i`'s mass, inner nodes the sums.
#[derive(Debug, Clone)]
pub struct SumTree {
    leaves: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` slots, all zero.
    pub fn new(capacity: usize) -> Self {
        let leaves = capacity.max(1).next_power_of_two();
        SumTree {
            leaves,
            nodes: vec![0.0; 2 * leaves],
        }
    }

    /// Number of slots it was made for (rounded up to a power of two).
    pub fn capacity(&self) -> usize {
        self.leaves
    }

    /// Sets slot `i`'s mass (negative and non-finite masses are stored as 0).
    pub fn set(&mut self, i: usize, mass: f64) {
        let mass = if mass.is_finite() && mass > 0.0 {
            mass
        } else {
            0.0
        };
        let mut k = self.leaves + i;
        self.nodes[k] = mass;
        while k > 1 {
            k /= 2;
            self.nodes[k] = self.nodes[2 * k] + self.nodes[2 * k + 1];
        }
    }

    /// Slot `i`'s mass.
    pub fn get(&self, i: usize) -> f64 {
        self.nodes[self.leaves + i]
    }

    /// Sum of all masses.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// The slot whose cumulative range contains `u` (0 ≤ u < total); `None` when the tree is
    /// empty. The descent only ever enters nodes of positive mass, so floating-point rounding
    /// can never return a zero-mass slot.
    pub fn find(&self, u: f64) -> Option<usize> {
        if self.total() <= 0.0 {
            return None;
        }
        let mut u = u.clamp(0.0, self.total());
        let mut k = 1;
        while k < self.leaves {
            let (left, right) = (self.nodes[2 * k], self.nodes[2 * k + 1]);
            if right <= 0.0 || (u < left && left > 0.0) {
                k *= 2;
                u = u.min(left);
            } else {
                u = (u - left).clamp(0.0, right);
                k = 2 * k + 1;
            }
        }
        Some(k - self.leaves)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn totals_follow_updates() {
        let mut t = SumTree::new(5);
        assert_eq!(t.capacity(), 8);
        t.set(0, 1.0);
        t.set(3, 2.5);
        t.set(4, 0.5);
        assert_eq!(t.total(), 4.0);
        t.set(3, 0.0);
        assert_eq!(t.total(), 1.5);
        t.set(1, f64::NAN);
        t.set(2, -3.0);
        assert_eq!(t.total(), 1.5);
        assert_eq!(t.find(0.99), Some(0));
        assert_eq!(t.find(1.2), Some(4));
        assert_eq!(
            t.find(1.5),
            Some(4),
            "u = total lands on the last positive slot"
        );
        assert_eq!(SumTree::new(3).find(0.0), None);
    }

    #[test]
    fn prefix_search_is_exact_at_boundaries() {
        let mut t = SumTree::new(4);
        for (i, m) in [1.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            t.set(i, m);
        }
        assert_eq!(t.find(0.0), Some(0));
        assert_eq!(t.find(0.999), Some(0));
        assert_eq!(t.find(1.0), Some(1));
        assert_eq!(t.find(2.999), Some(1));
        assert_eq!(t.find(3.0), Some(2));
        assert_eq!(t.find(6.0), Some(3));
        assert_eq!(t.find(9.999), Some(3));
    }
}
