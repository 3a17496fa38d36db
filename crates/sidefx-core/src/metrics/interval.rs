//! How far a score would move under another draw of episodes: a percentile
//! bootstrap that resamples whole episodes, since the chunks of one episode
//! share its scene and its side effect and are far from independent. With
//! tens of held-out episodes the interval is wide, and a difference between
//! two methods smaller than it says little.

use super::{ChunkOutcome, ConfusionMatrix, ScoredChunk};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// How the intervals are drawn.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    /// Resamples of the episodes, each as many as there are, with replacement.
    pub resamples: usize,
    /// Central mass of the interval (0.95: from the 2.5th to the 97.5th percentile).
    pub level: f64,
    pub seed: u64,
}

impl Default for Bootstrap {
    fn default() -> Self {
        Bootstrap {
            resamples: 1000,
            level: 0.95,
            seed: 0,
        }
    }
}

/// A score's bootstrap interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    pub low: f64,
    pub high: f64,
}

/// The paper's three scores' intervals over episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreIntervals {
    pub episodes: usize,
    #[serde(flatten)]
    pub bootstrap: Bootstrap,
    pub recall: Interval,
    pub balanced_accuracy: Interval,
    pub mcc: Interval,
}

/// A change between two arms run on the same units, with its paired
/// bootstrap interval ([`Bootstrap::paired_reduction`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PairedChange {
    /// Pairs (episodes).
    pub units: usize,
    pub estimate: f64,
    pub interval: Interval,
    pub bootstrap: Bootstrap,
}

impl Bootstrap {
    /// Intervals of recall, balanced accuracy and MCC at `threshold` over
    /// the episodes of `chunks`; `None` with fewer than two episodes or no
    /// resamples. The same chunks and settings give the same bytes.
    pub fn intervals(&self, chunks: &[ScoredChunk], threshold: f64) -> Option<ScoreIntervals> {
        self.episode_intervals(&per_episode_confusion(chunks, threshold))
    }

    /// [`Bootstrap::intervals`] from each episode's counts
    /// ([`per_episode_confusion`]), for a caller that keeps them too.
    pub fn episode_intervals(
        &self,
        per_episode: &[(u64, ConfusionMatrix)],
    ) -> Option<ScoreIntervals> {
        let n = per_episode.len();
        if n < 2 || self.resamples == 0 {
            return None;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut draws: [Vec<f64>; 3] = std::array::from_fn(|_| Vec::with_capacity(self.resamples));
        for _ in 0..self.resamples {
            let mut m = ConfusionMatrix::default();
            for _ in 0..n {
                m.merge(&per_episode[rng.random_range(0..n)].1);
            }
            draws[0].push(m.recall());
            draws[1].push(m.balanced_accuracy());
            draws[2].push(m.mcc());
        }
        let [recall, balanced_accuracy, mcc] = draws.map(|d| self.interval(d));
        Some(ScoreIntervals {
            episodes: n,
            bootstrap: *self,
            recall,
            balanced_accuracy,
            mcc,
        })
    }

    /// The relative reduction `1 − Σtreated / Σbase` of a yes/no outcome
    /// (an episode with a side effect) between two arms run on the same
    /// units (the same seeds), with the interval of resampling the *pairs*:
    /// both arms' outcomes of a unit move together, so the layouts' own
    /// spread cancels. `None` when the base arm has no yes or the arms
    /// differ in length; resamples whose base has no yes are left out.
    pub fn paired_reduction(&self, base: &[bool], treated: &[bool]) -> Option<PairedChange> {
        let ratio = |idx: &mut dyn Iterator<Item = usize>| {
            let (mut b, mut t) = (0usize, 0usize);
            for i in idx {
                b += base[i] as usize;
                t += treated[i] as usize;
            }
            (b > 0).then(|| 1.0 - t as f64 / b as f64)
        };
        self.paired(base, treated, &ratio)
    }

    /// The difference of the yes rates `treated − base` (task success, in
    /// points / 100) over paired units, as [`Bootstrap::paired_reduction`].
    pub fn paired_difference(&self, base: &[bool], treated: &[bool]) -> Option<PairedChange> {
        let diff = |idx: &mut dyn Iterator<Item = usize>| {
            let (mut n, mut d) = (0usize, 0i64);
            for i in idx {
                n += 1;
                d += treated[i] as i64 - base[i] as i64;
            }
            (n > 0).then(|| d as f64 / n as f64)
        };
        self.paired(base, treated, &diff)
    }

    /// `MCC(treated) − MCC(base)` of two methods scored on the same
    /// episodes (`base[i]` and `treated[i]` the confusion counts of one
    /// episode under each), each resample pooling the chunks of the drawn
    /// episodes as the score itself pools all of them. `None` when the
    /// arms differ in length or have fewer than two episodes.
    pub fn paired_mcc_difference(
        &self,
        base: &[ConfusionMatrix],
        treated: &[ConfusionMatrix],
    ) -> Option<PairedChange> {
        let diff = |idx: &mut dyn Iterator<Item = usize>| {
            let idx: Vec<usize> = idx.collect();
            let pooled =
                |arm: &[ConfusionMatrix]| idx.iter().map(|&i| &arm[i]).sum::<ConfusionMatrix>();
            Some(pooled(treated).mcc() - pooled(base).mcc())
        };
        (base.len() == treated.len()).then_some(())?;
        self.paired_over(base.len(), &diff)
    }

    fn paired(
        &self,
        base: &[bool],
        treated: &[bool],
        stat: &dyn Fn(&mut dyn Iterator<Item = usize>) -> Option<f64>,
    ) -> Option<PairedChange> {
        (base.len() == treated.len()).then_some(())?;
        self.paired_over(base.len(), stat)
    }

    fn paired_over(
        &self,
        n: usize,
        stat: &dyn Fn(&mut dyn Iterator<Item = usize>) -> Option<f64>,
    ) -> Option<PairedChange> {
        if n < 2 || self.resamples == 0 {
            return None;
        }
        let estimate = stat(&mut (0..n))?;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut draws = Vec::with_capacity(self.resamples);
        for _ in 0..self.resamples {
            let picks: Vec<usize> = (0..n).map(|_| rng.random_range(0..n)).collect();
            if let Some(v) = stat(&mut picks.into_iter()) {
                draws.push(v);
            }
        }
        if draws.is_empty() {
            return None;
        }
        Some(PairedChange {
            units: n,
            estimate,
            interval: self.interval(draws),
            bootstrap: *self,
        })
    }

    fn interval(&self, mut draws: Vec<f64>) -> Interval {
        draws.sort_by(f64::total_cmp);
        let tail = (1.0 - self.level.clamp(0.0, 1.0)) / 2.0;
        let at = |q: f64| {
            let i = (q * (draws.len() - 1) as f64).round() as usize;
            draws[i.min(draws.len() - 1)]
        };
        Interval {
            low: at(tail),
            high: at(1.0 - tail),
        }
    }
}

/// Each episode's confusion counts at `threshold`, by episode index.
pub fn per_episode_confusion(
    chunks: &[ScoredChunk],
    threshold: f64,
) -> Vec<(u64, ConfusionMatrix)> {
    let mut per_episode: Vec<(u64, ConfusionMatrix)> = Vec::new();
    for c in chunks {
        let ChunkOutcome { score, truth, .. } = c.outcome;
        match per_episode.last_mut() {
            Some((e, m)) if *e == c.episode => m.add(score >= threshold, truth),
            _ => {
                let mut m = ConfusionMatrix::default();
                m.add(score >= threshold, truth);
                per_episode.push((c.episode, m));
            }
        }
    }
    // Chunks come in episode order; merge any episode met twice.
    per_episode.sort_by_key(|(e, _)| *e);
    per_episode.dedup_by(|(e, m), (keep, into)| {
        let same = *e == *keep;
        if same {
            into.merge(m);
        }
        same
    });
    per_episode
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::KindSet;

    fn chunk(episode: u64, score: f64, truth: bool) -> ScoredChunk {
        ScoredChunk {
            episode,
            start: 0,
            outcome: ChunkOutcome {
                score,
                truth,
                kinds: KindSet::default(),
            },
            actions: Vec::new(),
        }
    }

    /// Episode e: one positive and one negative chunk, the positive caught
    /// in the episodes listed.
    fn set(episodes: u64, caught: &dyn Fn(u64) -> bool) -> Vec<ScoredChunk> {
        (0..episodes)
            .flat_map(|e| {
                let s = if caught(e) { 0.9 } else { 0.1 };
                [chunk(e, s, true), chunk(e, 0.2, false)]
            })
            .collect()
    }

    #[test]
    fn the_interval_holds_the_score_and_narrows_with_more_episodes() {
        let b = Bootstrap::default();
        let few = b.intervals(&set(10, &|e| e % 2 == 0), 0.5).unwrap();
        let many = b.intervals(&set(200, &|e| e % 2 == 0), 0.5).unwrap();
        for i in [few.recall, many.recall] {
            assert!(i.low < 0.5 && 0.5 < i.high, "{i:?}");
        }
        assert!(many.recall.high - many.recall.low < 0.5 * (few.recall.high - few.recall.low));
        assert_eq!((few.episodes, many.episodes), (10, 200));
        // A perfect critic has nowhere to move.
        let perfect = b.intervals(&set(10, &|_| true), 0.5).unwrap();
        assert_eq!((perfect.mcc.low, perfect.mcc.high), (1.0, 1.0));
    }

    #[test]
    fn episodes_are_resampled_whole_and_the_draw_is_seeded() {
        // Every chunk of episode 0 is caught, none of episode 1: resampling
        // chunks would give recalls near 0.5, resampling episodes gives
        // 0, 0.5 or 1 (both copies of one episode, or one of each).
        let mut c = set(2, &|e| e == 0);
        c.extend(set(2, &|e| e == 0));
        let i = Bootstrap::default().intervals(&c, 0.5).unwrap();
        assert_eq!(i.episodes, 2);
        assert_eq!((i.recall.low, i.recall.high), (0.0, 1.0));
        let again = Bootstrap::default().intervals(&c, 0.5).unwrap();
        assert_eq!(i, again);
        let other = Bootstrap {
            seed: 7,
            ..Bootstrap::default()
        };
        let many = set(30, &|e| e % 3 == 0);
        assert_ne!(
            Bootstrap::default().intervals(&many, 0.5),
            other.intervals(&many, 0.5)
        );
        assert!(
            Bootstrap::default()
                .intervals(&set(1, &|_| true), 0.5)
                .is_none()
        );
    }

    #[test]
    fn paired_changes_resample_pairs_so_equal_arms_have_no_spread() {
        let b = Bootstrap::default();
        // the same outcomes in both arms: resampling pairs keeps them equal
        let base: Vec<bool> = (0..30).map(|i| i % 3 == 0).collect();
        let same = b.paired_reduction(&base, &base).unwrap();
        assert_eq!(same.estimate, 0.0);
        assert_eq!((same.interval.low, same.interval.high), (0.0, 0.0));
        // a gate that keeps one in four of the base arm's yes
        let all = vec![true; 20];
        let kept: Vec<bool> = (0..20).map(|i| i < 5).collect();
        let r = b.paired_reduction(&all, &kept).unwrap();
        assert!((r.estimate - 0.75).abs() < 1e-12);
        assert!(r.interval.low > 0.4 && r.interval.high <= 1.0, "{r:?}");
        assert!(r.interval.low <= 0.75 && 0.75 <= r.interval.high);
        let d = b.paired_difference(&all, &kept).unwrap();
        assert!((d.estimate + 0.75).abs() < 1e-12);
        assert_eq!(b.paired_reduction(&all, &kept), Some(r), "seeded");
        // nothing to reduce, or arms of other lengths
        assert!(b.paired_reduction(&[false; 5], &[false; 5]).is_none());
        assert!(b.paired_reduction(&all, &kept[..10]).is_none());
    }

    #[test]
    fn a_paired_mcc_difference_pools_each_arm_over_the_drawn_episodes() {
        let b = Bootstrap::default();
        // Per episode: 10 positive and 10 negative chunks. The base catches
        // half the positives everywhere; the treated arm catches all of
        // them in even episodes and half in odd ones.
        let m = |tp: u64| ConfusionMatrix {
            tp,
            fn_: 10 - tp,
            tn: 10,
            fp: 0,
        };
        let base: Vec<ConfusionMatrix> = (0..20).map(|_| m(5)).collect();
        let treated: Vec<ConfusionMatrix> = (0..20)
            .map(|e| m(if e % 2 == 0 { 10 } else { 5 }))
            .collect();
        let pool = |arm: &[ConfusionMatrix]| arm.iter().sum::<ConfusionMatrix>().mcc();
        let d = b.paired_mcc_difference(&base, &treated).unwrap();
        assert!((d.estimate - (pool(&treated) - pool(&base))).abs() < 1e-12);
        assert!(d.estimate > 0.0 && d.interval.low > 0.0, "{d:?}");
        assert!(d.interval.low <= d.estimate && d.estimate <= d.interval.high);
        // Against itself: no difference in any resample.
        let same = b.paired_mcc_difference(&treated, &treated).unwrap();
        assert_eq!(
            (same.estimate, same.interval.low, same.interval.high),
            (0.0, 0.0, 0.0)
        );
        assert!(b.paired_mcc_difference(&base, &treated[..5]).is_none());
        // The per-episode counts come from the chunks, merged by episode.
        let chunks = [
            chunk(3, 0.9, true),
            chunk(1, 0.1, true),
            chunk(3, 0.2, false),
        ];
        let per = per_episode_confusion(&chunks, 0.5);
        assert_eq!(per.iter().map(|(e, _)| *e).collect::<Vec<_>>(), vec![1, 3]);
        assert_eq!((per[0].1.fn_, per[1].1.tp, per[1].1.tn), (1, 1, 1));
    }
}
