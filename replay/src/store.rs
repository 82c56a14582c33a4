//! The experience store: compressed messages in a ring with item and byte capacities and FIFO
//! eviction, sum-trees per primitive for prioritised and uniform sampling, priority updates.
//!
//! Every item gets a key from a counter that only grows; its slot is `key % capacity_items`
//! (inserts always take the next ring slot), so a priority update finds its item in O(1) and
//! recognises one for an evicted item by the key stored in the slot.

use std::sync::Arc;

use opg_common::action::Primitive;
use opg_common::config::{ReplayConfig, SamplerKind};
use opg_common::transition::TransitionMeta;
use rand::Rng;

use crate::sum_tree::SumTree;

/// One stored transition.
#[derive(Debug, Clone)]
pub struct StoredItem {
    /// The item's key.
    pub key: u64,
    /// Decoded metadata (read by replay for routing; the learner decodes the message).
    pub meta: TransitionMeta,
    /// The message as it arrived: header, metadata, compressed heightmaps. Shared, so that
    /// sampling and snapshots do not copy it.
    pub message: Arc<[u8]>,
    /// Its priority p (before the α exponent).
    pub priority: f64,
}

/// One sampled item with its sampling probability and importance weight.
#[derive(Debug, Clone)]
pub struct SampledItem {
    /// Key for priority updates.
    pub key: u64,
    /// The stored message.
    pub message: Arc<[u8]>,
    /// Probability with which it was drawn from its pool.
    pub probability: f64,
    /// Importance weight (N·P)^−β normalised by the largest in the batch; 1 for uniform.
    pub weight: f32,
}

/// Counters the metrics report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StoreCounters {
    /// Items inserted.
    pub inserts: u64,
    /// Items evicted.
    pub evictions: u64,
    /// Items sampled (a batch of 16 counts 16).
    pub samples: u64,
    /// Priority updates applied.
    pub priority_updates: u64,
    /// Priority updates for items no longer stored.
    pub stale_updates: u64,
}

fn pool(kind: Primitive) -> usize {
    match kind {
        Primitive::Push => 0,
        Primitive::Grasp => 1,
    }
}

/// The store. Not thread-safe by itself: the service wraps it in a mutex.
#[derive(Debug)]
pub struct ReplayStore {
    slots: Vec<Option<StoredItem>>,
    capacity_bytes: u64,
    bytes: u64,
    raw_bytes: u64,
    head: u64,
    next_key: u64,
    /// Per primitive: p^α per slot.
    priority: [SumTree; 2],
    /// Per primitive: 1 per occupied slot (uniform sampling and counts).
    count: [SumTree; 2],
    max_priority: f64,
    alpha: f64,
    beta: f64,
    epsilon: f64,
    sampler: SamplerKind,
    counters: StoreCounters,
}

impl ReplayStore {
    /// An empty store sized from the configuration.
    pub fn new(config: &ReplayConfig) -> Self {
        let n = config.capacity_items;
        ReplayStore {
            slots: vec![None; n],
            capacity_bytes: config.capacity_bytes,
            bytes: 0,
            raw_bytes: 0,
            head: 0,
            next_key: 0,
            priority: [SumTree::new(n), SumTree::new(n)],
            count: [SumTree::new(n), SumTree::new(n)],
            max_priority: 1.0,
            alpha: config.alpha,
            beta: config.beta,
            epsilon: config.priority_epsilon,
            sampler: config.sampler,
            counters: StoreCounters::default(),
        }
    }

    /// Items stored.
    pub fn len(&self) -> usize {
        (self.next_key - self.head) as usize
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Items stored of one primitive.
    pub fn len_of(&self, kind: Primitive) -> usize {
        self.count[pool(kind)].total().round() as usize
    }

    /// Stored (compressed) bytes.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// Raw (uncompressed heightmap) bytes the stored items stand for.
    pub fn raw_bytes(&self) -> u64 {
        self.raw_bytes
    }

    /// Counters so far.
    pub fn counters(&self) -> StoreCounters {
        self.counters
    }

    /// The priority new items get: the largest seen so far (so each is sampled at least once
    /// soon, as in prioritised replay).
    pub fn max_priority(&self) -> f64 {
        self.max_priority
    }

    fn slot_of(&self, key: u64) -> usize {
        (key % self.slots.len() as u64) as usize
    }

    /// Inserts a message (already validated by the codec) at the current maximum priority,
    /// evicting the oldest items while either capacity would be exceeded. Returns its key.
    pub fn insert(&mut self, meta: TransitionMeta, message: Arc<[u8]>) -> u64 {
        let priority = self.max_priority;
        self.insert_with_priority(meta, message, priority)
    }

    /// Continues key numbering at `key`; only on an empty store (before restoring a snapshot,
    /// whose items keep their keys).
    pub fn start_keys_at(&mut self, key: u64) {
        assert!(
            self.is_empty(),
            "keys can only be renumbered on an empty store"
        );
        self.head = key;
        self.next_key = key;
    }

    /// Inserts with a given priority (used when restoring a snapshot).
    pub fn insert_with_priority(
        &mut self,
        meta: TransitionMeta,
        message: Arc<[u8]>,
        priority: f64,
    ) -> u64 {
        let size = message.len() as u64;
        while !self.is_empty()
            && (self.len() == self.slots.len() || self.bytes + size > self.capacity_bytes)
        {
            self.evict_oldest();
        }
        let key = self.next_key;
        let slot = self.slot_of(key);
        debug_assert!(self.slots[slot].is_none());
        let p = pool(meta.action.primitive);
        self.priority[p].set(slot, priority.powf(self.alpha));
        self.count[p].set(slot, 1.0);
        self.max_priority = self.max_priority.max(priority);
        self.bytes += size;
        self.raw_bytes += raw_len_of(&meta);
        self.slots[slot] = Some(StoredItem {
            key,
            meta,
            message,
            priority,
        });
        self.next_key += 1;
        self.counters.inserts += 1;
        key
    }

    fn evict_oldest(&mut self) {
        let slot = self.slot_of(self.head);
        if let Some(item) = self.slots[slot].take() {
            let p = pool(item.meta.action.primitive);
            self.priority[p].set(slot, 0.0);
            self.count[p].set(slot, 0.0);
            self.bytes -= item.message.len() as u64;
            self.raw_bytes -= raw_len_of(&item.meta);
        }
        self.head += 1;
        self.counters.evictions += 1;
    }

    /// Draws `n` items of `kind` (or of both, in proportion to their mass, when `None`).
    /// Prioritised sampling is stratified: the mass is cut into `n` equal segments and one item
    /// is drawn from each. Returns an empty batch when the pool is empty.
    pub fn sample(
        &mut self,
        n: usize,
        kind: Option<Primitive>,
        rng: &mut impl Rng,
    ) -> Vec<SampledItem> {
        let pools: Vec<usize> = match kind {
            Some(k) => vec![pool(k)],
            None => vec![0, 1],
        };
        // Only pools with mass take part, so every draw lands on an item.
        let trees: Vec<&SumTree> = pools
            .iter()
            .map(|&p| match self.sampler {
                SamplerKind::Prioritized => &self.priority[p],
                SamplerKind::Uniform => &self.count[p],
            })
            .filter(|t| t.total() > 0.0)
            .collect();
        let total: f64 = trees.iter().map(|t| t.total()).sum();
        let population: f64 = pools.iter().map(|&p| self.count[p].total()).sum();
        if trees.is_empty() || n == 0 {
            return Vec::new();
        }
        let mut picks = Vec::with_capacity(n);
        for i in 0..n {
            // Stratified: one draw from each of n equal segments of the concatenated mass.
            let mut rest = (i as f64 + rng.random::<f64>()) * total / n as f64;
            let last = trees.len() - 1;
            for (j, tree) in trees.iter().enumerate() {
                if rest < tree.total() || j == last {
                    let slot = tree
                        .find(rest)
                        .expect("trees with mass always yield a slot");
                    picks.push((slot, tree.get(slot) / total));
                    break;
                }
                rest -= tree.total();
            }
        }
        let weights: Vec<f64> = picks
            .iter()
            .map(|&(_, prob)| match self.sampler {
                SamplerKind::Prioritized => (population * prob).powf(-self.beta),
                SamplerKind::Uniform => 1.0,
            })
            .collect();
        let max_w = weights
            .iter()
            .cloned()
            .fold(0.0f64, f64::max)
            .max(f64::MIN_POSITIVE);
        self.counters.samples += picks.len() as u64;
        picks
            .into_iter()
            .zip(weights)
            .map(|((slot, probability), w)| {
                let item = self.slots[slot]
                    .as_ref()
                    .expect("sampled slots are occupied");
                SampledItem {
                    key: item.key,
                    message: item.message.clone(),
                    probability,
                    weight: (w / max_w) as f32,
                }
            })
            .collect()
    }

    /// Sets priorities from the learner: p = |δ| + ε. Updates for evicted items are counted and
    /// ignored; non-finite values are ignored.
    pub fn update_priorities(&mut self, updates: &[(u64, f64)]) {
        for &(key, abs_td) in updates {
            let slot = self.slot_of(key);
            let Some(item) = self.slots[slot].as_mut().filter(|it| it.key == key) else {
                self.counters.stale_updates += 1;
                continue;
            };
            if !abs_td.is_finite() {
                self.counters.stale_updates += 1;
                continue;
            }
            let priority = abs_td.abs() + self.epsilon;
            item.priority = priority;
            let p = pool(item.meta.action.primitive);
            self.priority[p].set(slot, priority.powf(self.alpha));
            self.max_priority = self.max_priority.max(priority);
            self.counters.priority_updates += 1;
        }
    }

    /// The stored items from oldest to newest (for snapshots).
    pub fn iter(&self) -> impl Iterator<Item = &StoredItem> {
        (self.head..self.next_key).filter_map(move |k| self.slots[self.slot_of(k)].as_ref())
    }

    /// The stored item with this key, if any.
    pub fn get(&self, key: u64) -> Option<&StoredItem> {
        self.slots[self.slot_of(key)]
            .as_ref()
            .filter(|it| it.key == key)
    }
}

/// Uncompressed heightmap bytes a message stands for.
fn raw_len_of(meta: &TransitionMeta) -> u64 {
    opg_common::transition::Heightmaps::raw_len(meta.side) as u64 * (1 + meta.has_next_state as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_ipc::wire::{encode_transition, fixtures};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn config(items: usize, bytes: u64) -> ReplayConfig {
        ReplayConfig {
            capacity_items: items,
            capacity_bytes: bytes,
            alpha: 1.0,
            beta: 1.0,
            ..ReplayConfig::default()
        }
    }

    fn item(seed: u64, kind: Primitive) -> (TransitionMeta, Arc<[u8]>) {
        let mut t = fixtures::transition(16, seed, false);
        t.meta.action.primitive = kind;
        (t.meta, encode_transition(&t).unwrap().into())
    }

    /// Inserts the item of fixture `seed` and primitive `kind`; its key.
    fn insert(s: &mut ReplayStore, seed: u64, kind: Primitive) -> u64 {
        let (m, b) = item(seed, kind);
        s.insert(m, b)
    }

    /// Inserts one push per fixture seed in `seeds`; their keys, in order.
    fn insert_pushes(s: &mut ReplayStore, seeds: std::ops::Range<u64>) -> Vec<u64> {
        seeds.map(|i| insert(s, i, Primitive::Push)).collect()
    }

    #[test]
    fn fifo_eviction_by_items_and_by_bytes() {
        let mut s = ReplayStore::new(&config(3, 1 << 30));
        let keys = insert_pushes(&mut s, 0..5);
        assert_eq!(s.len(), 3);
        assert_eq!(
            s.iter().map(|i| i.key).collect::<Vec<_>>(),
            keys[2..].to_vec()
        );
        assert_eq!(s.counters().evictions, 2);
        assert!(s.get(keys[0]).is_none());
        let raw_one = 2 * opg_common::transition::Heightmaps::raw_len(16) as u64;
        assert_eq!(s.raw_bytes(), 3 * raw_one, "raw bytes follow evictions");

        // Same-size items; the byte capacity holds two and a half.
        let size = item(0, Primitive::Grasp).1.len() as u64;
        let mut s = ReplayStore::new(&config(100, 2 * size + size / 2));
        for _ in 0..4 {
            insert(&mut s, 0, Primitive::Grasp);
        }
        assert_eq!(s.len(), 2, "byte capacity holds two items");
        assert_eq!(s.bytes(), 2 * size);
        assert_eq!(s.len_of(Primitive::Grasp), 2);
        assert_eq!(s.iter().map(|i| i.key).collect::<Vec<_>>(), vec![2, 3]);
    }

    #[test]
    fn prioritised_sampling_frequencies_are_proportional() {
        let mut s = ReplayStore::new(&config(8, 1 << 30));
        let keys = insert_pushes(&mut s, 0..4);
        // Priorities 1, 2, 3, 4 (ε is 1e-3, α = 1).
        s.update_priorities(
            &keys
                .iter()
                .enumerate()
                .map(|(i, &k)| (k, (i + 1) as f64 - 1e-3))
                .collect::<Vec<_>>(),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut hits = [0usize; 4];
        let draws = 40_000;
        for _ in 0..draws / 8 {
            for it in s.sample(8, Some(Primitive::Push), &mut rng) {
                hits[it.key as usize] += 1;
            }
        }
        for (i, &h) in hits.iter().enumerate() {
            let expected = (i + 1) as f64 / 10.0;
            let got = h as f64 / draws as f64;
            assert!(
                (got - expected).abs() < 0.01,
                "item {i}: {got} vs {expected}"
            );
        }
    }

    #[test]
    fn importance_weights_follow_probabilities() {
        let mut s = ReplayStore::new(&config(8, 1 << 30));
        let a = insert(&mut s, 0, Primitive::Push);
        let b = insert(&mut s, 1, Primitive::Push);
        s.update_priorities(&[(a, 1.0 - 1e-3), (b, 3.0 - 1e-3)]);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let batch = s.sample(64, Some(Primitive::Push), &mut rng);
        for it in &batch {
            // β = 1: w ∝ 1/P; the rarer item (P = 1/4) has weight 1, the other (P = 3/4) 1/3.
            let expected = if it.key == a { 1.0 } else { 1.0 / 3.0 };
            assert!((it.weight - expected).abs() < 1e-5, "{it:?}");
            let p = if it.key == a { 0.25 } else { 0.75 };
            assert!((it.probability - p).abs() < 1e-9);
        }
    }

    #[test]
    fn new_items_enter_at_the_current_maximum_priority() {
        let mut s = ReplayStore::new(&config(8, 1 << 30));
        let a = insert(&mut s, 0, Primitive::Grasp);
        s.update_priorities(&[(a, 5.0)]);
        let b = insert(&mut s, 1, Primitive::Grasp);
        assert!((s.get(b).unwrap().priority - 5.001).abs() < 1e-9);
    }

    #[test]
    fn per_primitive_batches_only_hold_that_primitive() {
        let mut s = ReplayStore::new(&config(64, 1 << 30));
        for i in 0..20 {
            let kind = if i % 3 == 0 {
                Primitive::Grasp
            } else {
                Primitive::Push
            };
            insert(&mut s, i, kind);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for kind in [Primitive::Push, Primitive::Grasp] {
            for it in s.sample(16, Some(kind), &mut rng) {
                assert_eq!(s.get(it.key).unwrap().meta.action.primitive, kind);
            }
        }
        assert_eq!(s.sample(16, None, &mut rng).len(), 16);
        let mut empty = ReplayStore::new(&config(4, 1 << 30));
        assert!(empty.sample(4, None, &mut rng).is_empty());
    }

    #[test]
    fn stale_and_invalid_priority_updates_are_ignored() {
        let mut s = ReplayStore::new(&config(2, 1 << 30));
        let keys = insert_pushes(&mut s, 0..3);
        s.update_priorities(&[(keys[0], 9.0), (keys[1], f64::NAN), (99, 1.0)]);
        assert_eq!(s.counters().stale_updates, 3);
        assert_eq!(s.counters().priority_updates, 0);
    }

    #[test]
    fn uniform_sampler_draws_evenly_with_unit_weights() {
        let mut cfg = config(8, 1 << 30);
        cfg.sampler = SamplerKind::Uniform;
        let mut s = ReplayStore::new(&cfg);
        let keys = insert_pushes(&mut s, 0..4);
        s.update_priorities(&[(keys[3], 100.0)]);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut hits = [0usize; 4];
        for _ in 0..2000 {
            for it in s.sample(4, None, &mut rng) {
                assert_eq!(it.weight, 1.0);
                hits[it.key as usize] += 1;
            }
        }
        for h in hits {
            assert!((h as f64 / 8000.0 - 0.25).abs() < 0.02, "{hits:?}");
        }
    }

    #[test]
    fn eviction_clears_sampling_mass() {
        let mut s = ReplayStore::new(&config(2, 1 << 30));
        insert_pushes(&mut s, 0..10);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for it in s.sample(100, None, &mut rng) {
            assert!(it.key >= 8, "sampled evicted key {}", it.key);
        }
    }
}
