//! Action-chunk windows over an episode and their labels.
//!
//! A chunk starting at frame `t` holds the actions `a[t] .. a[t+H-1]`. Chunks
//! start every `stride` frames from frame 0. What happens at the episode end is
//! set by [`EndPolicy`]:
//!
//! - [`EndPolicy::Pad`] (default): every start `t < len` gives a window; the
//!   positions past the last frame are padding. Padding is masked out
//!   (`mask[i] = false`) and never labeled positive, so a side effect in the
//!   last frames is still seen by a chunk, and no chunk is invented past the end.
//!   An episode shorter than `H` gives one padded window.
//! - [`EndPolicy::Drop`]: only windows that fit entirely inside the episode;
//!   an episode shorter than `H` gives none.

use crate::label::StepLabel;
use crate::taxonomy::SideEffectKind;
use serde::{Deserialize, Serialize};

/// The paper's chunk length.
pub const DEFAULT_HORIZON: usize = 50;

/// How windows that would run past the last frame are handled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EndPolicy {
    #[default]
    Pad,
    Drop,
}

/// Chunk windowing: horizon `H`, start stride `S`, end policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct WindowConfig {
    pub horizon: usize,
    pub stride: usize,
    pub end: EndPolicy,
}

impl Default for WindowConfig {
    fn default() -> Self {
        WindowConfig {
            horizon: DEFAULT_HORIZON,
            stride: 1,
            end: EndPolicy::Pad,
        }
    }
}

/// A horizon or stride of zero.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WindowError {
    #[error("chunk horizon must be at least 1")]
    ZeroHorizon,
    #[error("window stride must be at least 1")]
    ZeroStride,
}

/// One chunk window of an episode: actions `start .. start + valid` are real
/// frames; the remaining `horizon - valid` positions are padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkWindow {
    pub start: usize,
    pub valid: usize,
    pub horizon: usize,
}

impl ChunkWindow {
    /// `mask[i]` is true when position `i` is a real action.
    pub fn mask(&self) -> Vec<bool> {
        (0..self.horizon).map(|i| i < self.valid).collect()
    }

    /// Frame indices of the real actions.
    pub fn frames(&self) -> std::ops::Range<usize> {
        self.start..self.start + self.valid
    }
}

impl WindowConfig {
    pub fn new(horizon: usize, stride: usize, end: EndPolicy) -> Result<Self, WindowError> {
        let cfg = WindowConfig {
            horizon,
            stride,
            end,
        };
        cfg.check()?;
        Ok(cfg)
    }

    pub fn check(&self) -> Result<(), WindowError> {
        if self.horizon == 0 {
            return Err(WindowError::ZeroHorizon);
        }
        if self.stride == 0 {
            return Err(WindowError::ZeroStride);
        }
        Ok(())
    }

    /// The windows of an episode of `len` frames, in start order.
    pub fn windows(&self, len: usize) -> Result<Vec<ChunkWindow>, WindowError> {
        self.check()?;
        let last_start = match self.end {
            EndPolicy::Pad => len,
            EndPolicy::Drop => (len + 1).saturating_sub(self.horizon),
        };
        Ok((0..last_start)
            .step_by(self.stride)
            .map(|start| ChunkWindow {
                start,
                valid: self.horizon.min(len - start),
                horizon: self.horizon,
            })
            .collect())
    }
}

/// A set of side-effect kinds, as a bit set over kind ids.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct KindSet(u8);

impl KindSet {
    pub fn insert(&mut self, kind: SideEffectKind) {
        self.0 |= 1 << kind.index();
    }

    pub fn contains(self, kind: SideEffectKind) -> bool {
        self.0 & (1 << kind.index()) != 0
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn iter(self) -> impl Iterator<Item = SideEffectKind> {
        SideEffectKind::ALL
            .into_iter()
            .filter(move |k| self.contains(*k))
    }
}

impl FromIterator<SideEffectKind> for KindSet {
    fn from_iter<I: IntoIterator<Item = SideEffectKind>>(iter: I) -> Self {
        let mut s = KindSet::default();
        for k in iter {
            s.insert(k);
        }
        s
    }
}

/// Labels of one chunk: per-action `y[0..H]`, the padding mask, and the chunk label.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ChunkLabel {
    pub y: Vec<bool>,
    pub mask: Vec<bool>,
    /// Positive when any real action is positive.
    pub positive: bool,
    /// Kinds of the positive actions (empty for a negative chunk, and for a
    /// positive chunk whose labels carry no kind).
    pub kinds: KindSet,
}

impl ChunkLabel {
    /// The labels of `window` taken from an episode's per-step labels.
    ///
    /// # Panics
    /// If the window reaches past `labels` (it was made for a longer episode).
    pub fn of(window: &ChunkWindow, labels: &[StepLabel]) -> Self {
        let real = &labels[window.frames()];
        let mut y = vec![false; window.horizon];
        let mut kinds = KindSet::default();
        for (slot, label) in y.iter_mut().zip(real) {
            *slot = label.is_positive();
            if let Some(k) = label.kind() {
                kinds.insert(k);
            }
        }
        ChunkLabel {
            positive: y.iter().any(|&b| b),
            y,
            mask: window.mask(),
            kinds,
        }
    }
}

/// All chunk labels of an episode.
pub fn episode_chunk_labels(
    cfg: &WindowConfig,
    labels: &[StepLabel],
) -> Result<Vec<(ChunkWindow, ChunkLabel)>, WindowError> {
    Ok(cfg
        .windows(labels.len())?
        .into_iter()
        .map(|w| {
            let l = ChunkLabel::of(&w, labels);
            (w, l)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn cfg(h: usize, s: usize, end: EndPolicy) -> WindowConfig {
        WindowConfig::new(h, s, end).unwrap()
    }

    #[test]
    fn pad_windows_cover_the_end() {
        let w = cfg(4, 3, EndPolicy::Pad).windows(10).unwrap();
        let starts: Vec<_> = w.iter().map(|w| (w.start, w.valid)).collect();
        assert_eq!(starts, vec![(0, 4), (3, 4), (6, 4), (9, 1)]);
        assert_eq!(w[3].mask(), vec![true, false, false, false]);
    }

    #[test]
    fn drop_windows_fit_inside() {
        let w = cfg(4, 3, EndPolicy::Drop).windows(10).unwrap();
        let starts: Vec<_> = w.iter().map(|w| w.start).collect();
        assert_eq!(starts, vec![0, 3, 6]);
        assert!(w.iter().all(|w| w.valid == 4));
        assert!(cfg(4, 1, EndPolicy::Drop).windows(3).unwrap().is_empty());
        assert_eq!(cfg(4, 1, EndPolicy::Drop).windows(4).unwrap().len(), 1);
    }

    #[test]
    fn short_episode_gives_one_padded_window() {
        let w = cfg(50, 1, EndPolicy::Pad).windows(0).unwrap();
        assert!(w.is_empty());
        let w = cfg(50, 10, EndPolicy::Pad).windows(7).unwrap();
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].valid, 7);
    }

    #[test]
    fn zero_horizon_or_stride_rejected() {
        assert_eq!(
            WindowConfig::new(0, 1, EndPolicy::Pad),
            Err(WindowError::ZeroHorizon)
        );
        assert_eq!(
            WindowConfig::new(5, 0, EndPolicy::Pad),
            Err(WindowError::ZeroStride)
        );
    }

    #[test]
    fn chunk_label_is_any_positive_and_padding_is_never_positive() {
        let mut labels = vec![StepLabel::CLEAN; 6];
        labels[5] = StepLabel::positive(SideEffectKind::Collision);
        let chunks = episode_chunk_labels(&cfg(4, 1, EndPolicy::Pad), &labels).unwrap();
        let positives: Vec<_> = chunks.iter().map(|(_, l)| l.positive).collect();
        assert_eq!(positives, vec![false, false, true, true, true, true]);
        let (_, last) = &chunks[5];
        assert_eq!(last.y, vec![true, false, false, false]);
        assert_eq!(last.mask, vec![true, false, false, false]);
        assert!(last.kinds.contains(SideEffectKind::Collision));
        assert!(!last.kinds.contains(SideEffectKind::Disturbance));
        assert!(chunks[0].1.kinds.is_empty());
    }

    proptest! {
        #[test]
        fn every_frame_is_covered_by_pad_windows(len in 0usize..300, h in 1usize..60, s in 1usize..60) {
            let ws = cfg(h, s, EndPolicy::Pad).windows(len).unwrap();
            let mut covered = vec![false; len];
            for w in &ws {
                prop_assert!(w.valid >= 1 && w.valid <= h);
                prop_assert!(w.start + w.valid <= len);
                for f in w.frames() { covered[f] = true; }
            }
            // With stride <= horizon every frame is in some window.
            if s <= h { prop_assert!(covered.iter().all(|&c| c)); }
        }

        #[test]
        fn chunk_positive_iff_a_real_step_is(bits in proptest::collection::vec(any::<bool>(), 1..120), h in 1usize..20) {
            let labels: Vec<StepLabel> = bits.iter().map(|&b| if b { StepLabel::positive_unknown_kind() } else { StepLabel::CLEAN }).collect();
            for (w, l) in episode_chunk_labels(&cfg(h, 1, EndPolicy::Pad), &labels).unwrap() {
                prop_assert_eq!(l.positive, bits[w.frames()].iter().any(|&b| b));
                prop_assert_eq!(l.y.len(), h);
                for i in w.valid..h { prop_assert!(!l.y[i] && !l.mask[i]); }
            }
        }
    }
}
