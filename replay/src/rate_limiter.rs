//! Reverb's sample-to-insert ratio limiter: keeps the number of samples per inserted item near
//! a target so the learner neither overfits a small buffer nor falls behind the actors.
//!
//! With ratio r, minimum size m and error buffer e, let diff = inserts · r − samples. Sampling
//! waits until the store holds m items and while diff − n < r·m − e (the learner is ahead);
//! inserting waits while diff + r > r·m + e (the actors are ahead). A ratio of 0 only enforces
//! the minimum size.
//!
//! Replay counts as inserts only the actions the actors executed (not counterfactual labels),
//! since the actors pace on these counts; the minimum size is about what can be sampled, so it
//! counts every stored item. Every stored action is an item, so an insert held for the ratio
//! (which needs inserts ≥ m) never meets a sample held for the minimum size.

/// Whether an operation may go ahead now.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// Go ahead.
    Go,
    /// Wait: too few items stored yet.
    WaitForMinSize,
    /// Wait: the other side must catch up.
    WaitForRatio,
}

/// The limiter's state: counts of inserts and samples.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    min_size: u64,
    ratio: f64,
    error_buffer: f64,
    inserts: u64,
    samples: u64,
}

impl RateLimiter {
    /// The limiter a run's configuration asks for: replay's, and the one the actors pace on.
    pub fn for_replay(r: &opg_common::config::ReplayConfig) -> Self {
        RateLimiter::new(r.min_size_to_sample, r.samples_per_insert, r.error_buffer)
    }

    /// A limiter with minimum size `min_size`, target `ratio` samples per insert and tolerance
    /// `error_buffer` samples.
    pub fn new(min_size: u64, ratio: f64, error_buffer: f64) -> Self {
        RateLimiter {
            min_size,
            ratio,
            error_buffer,
            inserts: 0,
            samples: 0,
        }
    }

    fn diff(&self) -> f64 {
        self.inserts as f64 * self.ratio - self.samples as f64
    }

    /// May one item be inserted now?
    pub fn can_insert(&self) -> Admission {
        if self.ratio <= 0.0 || self.inserts < self.min_size {
            return Admission::Go;
        }
        let max_diff = self.ratio * self.min_size as f64 + self.error_buffer;
        if self.diff() + self.ratio > max_diff {
            Admission::WaitForRatio
        } else {
            Admission::Go
        }
    }

    /// May `n` items be sampled now from a store of `stored` items?
    pub fn can_sample(&self, n: u64, stored: u64) -> Admission {
        if stored < self.min_size {
            return Admission::WaitForMinSize;
        }
        if self.ratio <= 0.0 {
            return Admission::Go;
        }
        let min_diff = self.ratio * self.min_size as f64 - self.error_buffer;
        if self.diff() - n as f64 >= min_diff {
            Admission::Go
        } else {
            Admission::WaitForRatio
        }
    }

    /// Records an insert.
    pub fn inserted(&mut self) {
        self.inserts += 1;
    }

    /// Records `n` sampled items.
    pub fn sampled(&mut self, n: u64) {
        self.samples += n;
    }

    /// Restores the counts (after a snapshot restore, inserts = items restored).
    pub fn set_counts(&mut self, inserts: u64, samples: u64) {
        self.inserts = inserts;
        self.samples = samples;
    }

    /// Inserts and samples so far.
    pub fn counts(&self) -> (u64, u64) {
        (self.inserts, self.samples)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The actors pace on `can_insert` and the learner waits on `can_sample`, both on these
    /// counts: for the shipped profiles no counts hold both at once, so no restart that moves
    /// the counts can leave each waiting for the other.
    #[test]
    fn the_shipped_profiles_never_hold_inserts_and_samples_at_once() {
        let text = |name: &str| {
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
            std::fs::read_to_string(dir.join(name)).unwrap()
        };
        for name in ["default.toml", "smoke.toml", "paper.toml"] {
            let config = opg_common::Config::from_toml_str(&text(name), name).unwrap();
            let mut limiter = RateLimiter::for_replay(&config.replay);
            let batch = config.learner.batch_size as u64;
            let step = (config.replay.samples_per_insert as u64).max(1);
            for inserts in (0..2000).step_by(7) {
                for samples in (0..inserts * step + 3000).step_by(step as usize * 3 + 1) {
                    limiter.set_counts(inserts, samples);
                    // The store holds at least the inserted actions: the fewest items is
                    // the case most likely to hold samples.
                    let both = limiter.can_insert() == Admission::WaitForRatio
                        && limiter.can_sample(batch, inserts) != Admission::Go;
                    assert!(
                        !both,
                        "{name}: {inserts} inserts, {samples} samples hold both"
                    );
                }
            }
        }
    }

    #[test]
    fn sampling_waits_for_the_minimum_size() {
        let mut r = RateLimiter::new(10, 0.0, 1.0);
        for _ in 0..9 {
            r.inserted();
        }
        assert_eq!(r.can_sample(1, r.counts().0), Admission::WaitForMinSize);
        r.inserted();
        assert_eq!(
            r.can_sample(1000, r.counts().0),
            Admission::Go,
            "ratio 0 only enforces the minimum"
        );
        assert_eq!(r.can_insert(), Admission::Go);
        // Stored items count, inserted actions or not: labels fill the minimum too.
        let r = RateLimiter::new(10, 4.0, 8.0);
        assert_eq!(r.can_sample(1, 9), Admission::WaitForMinSize);
        assert_ne!(r.can_sample(1, 10), Admission::WaitForMinSize);
    }

    #[test]
    fn ratio_holds_within_the_error_buffer() {
        // 4 samples per insert, min size 10, tolerance 8 samples.
        let mut r = RateLimiter::new(10, 4.0, 8.0);
        for _ in 0..10 {
            assert_eq!(r.can_insert(), Admission::Go);
            r.inserted();
        }
        // diff = 40; min_diff = 32: a batch of 8 may go, the next may not.
        assert_eq!(r.can_sample(8, r.counts().0), Admission::Go);
        r.sampled(8);
        assert_eq!(r.can_sample(1, r.counts().0), Admission::WaitForRatio);
        // One more insert lifts diff by 4: a batch of 4 may go.
        r.inserted();
        assert_eq!(r.can_sample(4, r.counts().0), Admission::Go);
        assert_eq!(r.can_sample(5, r.counts().0), Admission::WaitForRatio);
        // Inserting far ahead of sampling blocks inserts: max_diff = 48.
        let mut r = RateLimiter::new(10, 4.0, 8.0);
        let mut inserted = 0;
        while r.can_insert() == Admission::Go && inserted < 100 {
            r.inserted();
            inserted += 1;
        }
        assert_eq!(inserted, 12, "diff 48 reached after 12 inserts");
        r.sampled(4);
        assert_eq!(r.can_insert(), Admission::Go);
    }

    #[test]
    fn sustained_alternation_keeps_the_ratio() {
        let mut r = RateLimiter::new(5, 2.0, 16.0);
        let (mut inserts, mut samples) = (0u64, 0u64);
        for _ in 0..10_000 {
            if r.can_sample(4, r.counts().0) == Admission::Go {
                r.sampled(4);
                samples += 4;
            } else if r.can_insert() == Admission::Go {
                r.inserted();
                inserts += 1;
            } else {
                panic!("deadlock at inserts {inserts}, samples {samples}");
            }
        }
        let ratio = samples as f64 / inserts as f64;
        assert!((ratio - 2.0).abs() < 0.05, "{ratio}");
    }
}
