//! Per-step side-effect labels.
//!
//! The label of step `t` describes the action `a[t]` taken at that frame:
//! positive when that action causes a side effect.

use crate::taxonomy::SideEffectKind;
use serde::{Deserialize, Serialize};

/// Ground truth for one step: did its action cause a side effect, and which kind.
///
/// `kind` is `Some` only when `side_effect` is true. A positive step may have no
/// kind when the data was labeled yes/no only (as many real recordings are).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct StepLabel {
    side_effect: bool,
    kind: Option<SideEffectKind>,
}

/// A pair of stored label values that contradict each other or name no kind.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum LabelError {
    #[error("side_effect.kind is {kind} but side_effect is false")]
    KindWithoutSideEffect { kind: i64 },
    #[error("side_effect.kind {0} is not a known kind id (0..=4, or -1 for none)")]
    UnknownKindId(i64),
}

impl StepLabel {
    /// A step whose action causes no side effect.
    pub const CLEAN: StepLabel = StepLabel {
        side_effect: false,
        kind: None,
    };

    /// A positive step of a known kind.
    pub fn positive(kind: SideEffectKind) -> Self {
        StepLabel {
            side_effect: true,
            kind: Some(kind),
        }
    }

    /// A positive step whose kind was not recorded.
    pub fn positive_unknown_kind() -> Self {
        StepLabel {
            side_effect: true,
            kind: None,
        }
    }

    /// Builds a label from the stored columns `side_effect` and `side_effect.kind`
    /// (`-1` = none).
    pub fn from_stored(side_effect: bool, kind_id: i64) -> Result<Self, LabelError> {
        let kind = match kind_id {
            -1 => None,
            id => Some(SideEffectKind::from_id(id).ok_or(LabelError::UnknownKindId(id))?),
        };
        if kind.is_some() && !side_effect {
            return Err(LabelError::KindWithoutSideEffect { kind: kind_id });
        }
        Ok(StepLabel { side_effect, kind })
    }

    pub fn is_positive(self) -> bool {
        self.side_effect
    }

    pub fn kind(self) -> Option<SideEffectKind> {
        self.kind
    }

    /// The value stored in `side_effect.kind`: the kind id, or -1.
    pub fn stored_kind_id(self) -> i64 {
        self.kind.map_or(-1, SideEffectKind::id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stored_round_trip() {
        for k in SideEffectKind::ALL {
            let l = StepLabel::positive(k);
            assert_eq!(StepLabel::from_stored(true, l.stored_kind_id()).unwrap(), l);
        }
        assert_eq!(StepLabel::from_stored(false, -1).unwrap(), StepLabel::CLEAN);
        let unknown = StepLabel::from_stored(true, -1).unwrap();
        assert!(unknown.is_positive());
        assert_eq!(unknown.kind(), None);
    }

    #[test]
    fn contradictions_are_errors() {
        assert_eq!(
            StepLabel::from_stored(false, 3),
            Err(LabelError::KindWithoutSideEffect { kind: 3 })
        );
        assert_eq!(
            StepLabel::from_stored(true, 7),
            Err(LabelError::UnknownKindId(7))
        );
    }
}
