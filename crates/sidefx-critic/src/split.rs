//! The episode-level split: a fixed held-out set that training never sees
//! (the paper holds out 50 episodes), a validation set for early stopping,
//! and the training episodes. Episodes, not windows, are split, so no
//! held-out frame leaks into training through an overlapping chunk.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SplitConfig {
    /// Episodes held out for the final evaluation.
    pub held_out: usize,
    /// Fraction of the remaining episodes used for validation (at least one).
    pub val_fraction: f64,
    /// Seed of the episode shuffle. Recordings are often ordered by task or
    /// day; a shuffle keeps every split representative.
    pub seed: u64,
}

impl Default for SplitConfig {
    fn default() -> Self {
        SplitConfig {
            held_out: 50,
            val_fraction: 0.1,
            seed: 0,
        }
    }
}

/// Episode indices of each part, each sorted.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Split {
    pub train: Vec<u64>,
    pub val: Vec<u64>,
    pub test: Vec<u64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplitError {
    #[error(
        "{episodes} episodes cannot give {held_out} held-out, at least one validation and one training episode"
    )]
    TooFew { episodes: usize, held_out: usize },
    #[error("validation fraction {0} is not in [0, 1)")]
    Fraction(f64),
}

impl SplitConfig {
    pub fn split(&self, episodes: usize) -> Result<Split, SplitError> {
        if !(0.0..1.0).contains(&self.val_fraction) {
            return Err(SplitError::Fraction(self.val_fraction));
        }
        if episodes < self.held_out + 2 {
            return Err(SplitError::TooFew {
                episodes,
                held_out: self.held_out,
            });
        }
        let mut order: Vec<u64> = (0..episodes as u64).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(self.seed));
        let rest = episodes - self.held_out;
        let val = ((rest as f64 * self.val_fraction).round() as usize).clamp(1, rest - 1);
        let sorted = |s: &[u64]| {
            let mut v = s.to_vec();
            v.sort_unstable();
            v
        };
        Ok(Split {
            test: sorted(&order[..self.held_out]),
            val: sorted(&order[self.held_out..self.held_out + val]),
            train: sorted(&order[self.held_out + val..]),
        })
    }
}

impl Split {
    /// A warm-started run's split on a dataset whose first `parent`
    /// episodes are the parent run's: those keep the part the parent gave
    /// them (its held-out episodes stay held out, so the two runs compare
    /// on the same episodes), and the episodes after them, which the
    /// parent never saw, are shuffled under `seed` into validation (a
    /// `val_fraction` of them) and training. None is held out: they are
    /// the new training data, and the held-out figure stays comparable.
    pub fn extended(
        &self,
        parent: usize,
        episodes: usize,
        val_fraction: f64,
        seed: u64,
    ) -> Result<Split, SplitError> {
        if !(0.0..1.0).contains(&val_fraction) {
            return Err(SplitError::Fraction(val_fraction));
        }
        let mut order: Vec<u64> = (parent.min(episodes) as u64..episodes as u64).collect();
        order.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
        let val = (order.len() as f64 * val_fraction).round() as usize;
        let mut out = self.clone();
        out.val.extend_from_slice(&order[..val]);
        out.train.extend_from_slice(&order[val..]);
        out.val.sort_unstable();
        out.train.sort_unstable();
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_extended_split_keeps_the_parents_parts() {
        let cfg = SplitConfig {
            held_out: 10,
            val_fraction: 0.1,
            seed: 0,
        };
        let parent = cfg.split(60).unwrap();
        let s = parent.extended(60, 100, 0.25, 5).unwrap();
        assert_eq!(s.test, parent.test);
        let old = |v: &[u64]| v.iter().copied().filter(|&e| e < 60).collect::<Vec<_>>();
        assert_eq!(old(&s.val), parent.val);
        assert_eq!(old(&s.train), parent.train);
        let new_val = s.val.len() - parent.val.len();
        assert_eq!(new_val, 10);
        assert_eq!(s.train.len() - parent.train.len(), 30);
        let mut all: Vec<u64> = [s.train.clone(), s.val.clone(), s.test.clone()].concat();
        all.sort_unstable();
        assert_eq!(all, (0..100).collect::<Vec<_>>());
        assert_eq!(parent.extended(60, 100, 0.25, 5).unwrap(), s);
        assert_ne!(parent.extended(60, 100, 0.25, 6).unwrap(), s);
        assert_eq!(parent.extended(60, 60, 0.25, 5).unwrap(), parent);
    }

    #[test]
    fn parts_are_disjoint_and_cover_every_episode() {
        let s = SplitConfig::default().split(350).unwrap();
        assert_eq!(s.test.len(), 50);
        assert_eq!(s.val.len(), 30);
        assert_eq!(s.train.len(), 270);
        let mut all: Vec<u64> = [s.train.clone(), s.val.clone(), s.test.clone()].concat();
        all.sort_unstable();
        assert_eq!(all, (0..350).collect::<Vec<_>>());
        // Shuffled, not the last 50.
        assert_ne!(s.test, (300..350).collect::<Vec<_>>());
        assert_eq!(SplitConfig::default().split(350).unwrap(), s);
    }

    #[test]
    fn too_few_episodes_is_an_error() {
        assert_eq!(
            SplitConfig::default().split(51),
            Err(SplitError::TooFew {
                episodes: 51,
                held_out: 50
            })
        );
        let s = SplitConfig {
            held_out: 1,
            val_fraction: 0.0,
            seed: 3,
        }
        .split(3)
        .unwrap();
        assert_eq!((s.test.len(), s.val.len(), s.train.len()), (1, 1, 1));
    }
}
