//! The side-effect injector: which episodes the oracle is perturbed in, and
//! into which kind of side effect. The tasks' oracles carry the
//! perturbations out; the labeler judges what actually happened.
//!
//! Choices are seeded and stratified so that small datasets still hold
//! every kind: a task's episodes are taken in blocks of twice the number of
//! kinds allowed for it; in each block a seeded shuffle picks `rate × block`
//! episodes to perturb, and those cycle through the kinds in a seeded order.
//! Episode `j` of a task depends only on (seed, task, j), never on how many
//! episodes are generated or in what order.

use crate::tasks::TaskKind;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use sidefx_core::SideEffectKind;

/// How often and which side effects are injected.
#[derive(Debug, Clone, PartialEq)]
pub struct InjectionConfig {
    /// Fraction of episodes that are perturbed.
    pub rate: f64,
    /// Kinds that may be chosen (among those the task supports); empty = all.
    pub kinds: Vec<SideEffectKind>,
}

impl Default for InjectionConfig {
    fn default() -> Self {
        InjectionConfig {
            rate: 0.5,
            kinds: Vec::new(),
        }
    }
}

impl InjectionConfig {
    /// The kinds `task` may be perturbed into under this configuration.
    pub fn allowed(&self, task: TaskKind) -> Vec<SideEffectKind> {
        task.injectable()
            .iter()
            .copied()
            .filter(|k| self.kinds.is_empty() || self.kinds.contains(k))
            .collect()
    }

    /// The perturbation of episode `j` of `task` (counting that task's
    /// episodes only), if any.
    pub fn choose(&self, task: TaskKind, seed: u64, j: usize) -> Option<SideEffectKind> {
        let kinds = self.allowed(task);
        if kinds.is_empty() || self.rate <= 0.0 {
            return None;
        }
        let block = 2 * kinds.len();
        let (b, pos) = (j / block, j % block);
        let mut rng = ChaCha8Rng::seed_from_u64(crate::seed::episode_seed(
            seed ^ 0x1_4EC7,
            (task as u64) << 40 | b as u64,
        ));
        let mut slots: Vec<usize> = (0..block).collect();
        slots.shuffle(&mut rng);
        let mut order = kinds.clone();
        order.shuffle(&mut rng);
        // Cumulative rounding: over many blocks the share is `rate` exactly,
        // and each block's count still depends on that block alone.
        let rate = self.rate.min(1.0);
        let upto = |b: usize| (rate * (block * b) as f64).round() as usize;
        let m = upto(b + 1) - upto(b);
        let k = slots[..m].iter().position(|&s| s == pos)?;
        Some(order[k % order.len()])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn half_perturbed_and_every_kind_in_each_block() {
        let cfg = InjectionConfig::default();
        for task in TaskKind::ALL {
            let n = 2 * task.injectable().len();
            for b in 0..5 {
                let picks: Vec<_> = (b * n..(b + 1) * n)
                    .filter_map(|j| cfg.choose(task, 3, j))
                    .collect();
                assert_eq!(picks.len(), n / 2, "{task:?} block {b}");
                let mut ids: Vec<i64> = picks.iter().map(|k| k.id()).collect();
                ids.sort();
                let mut want: Vec<i64> = task.injectable().iter().map(|k| k.id()).collect();
                want.sort();
                assert_eq!(ids, want);
            }
        }
    }

    #[test]
    fn rate_kinds_and_seed_are_respected() {
        let only = InjectionConfig {
            rate: 1.0,
            kinds: vec![SideEffectKind::Collision],
        };
        assert!(
            (0..10).all(|j| only.choose(TaskKind::Stack, 0, j) == Some(SideEffectKind::Collision))
        );
        assert!((0..10).all(|j| only.choose(TaskKind::Sort, 0, j).is_none()));
        let never = InjectionConfig {
            rate: 0.0,
            kinds: vec![],
        };
        assert!((0..10).all(|j| never.choose(TaskKind::Sweep, 0, j).is_none()));
        let cfg = InjectionConfig::default();
        let a: Vec<_> = (0..40).map(|j| cfg.choose(TaskKind::Sort, 1, j)).collect();
        let b: Vec<_> = (0..40).map(|j| cfg.choose(TaskKind::Sort, 2, j)).collect();
        assert_ne!(a, b);
        assert_eq!(
            a,
            (0..40)
                .map(|j| cfg.choose(TaskKind::Sort, 1, j))
                .collect::<Vec<_>>()
        );
    }
}

#[cfg(test)]
mod rate_tests {
    use super::*;

    #[test]
    fn small_rates_are_honoured_over_many_episodes() {
        for rate in [0.1, 0.25, 0.7] {
            let cfg = InjectionConfig {
                rate,
                kinds: vec![],
            };
            for task in TaskKind::ALL {
                let n = 600;
                let hits = (0..n).filter(|&j| cfg.choose(task, 9, j).is_some()).count();
                let share = hits as f64 / n as f64;
                assert!((share - rate).abs() < 0.02, "{task:?} at {rate}: {share}");
            }
        }
    }
}
