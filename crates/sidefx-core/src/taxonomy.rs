//! The five kinds of side effect.
//!
//! Ids are stable: they are written into datasets (`side_effect.kind`) and
//! checkpoints, so a kind keeps its id forever and new kinds get new ids.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// What kind of unintended change an action caused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SideEffectKind {
    /// The robot achieved the goal with the wrong object, or put an object
    /// somewhere the instruction did not name (a green block in the red zone).
    WrongGoal,
    /// The action undid a goal that an earlier subtask had already reached
    /// (a sorted block pushed back out of its zone).
    NullifyPreviousGoal,
    /// The success check is met by a shortcut the instruction did not intend:
    /// misaligned behaviour that games the goal rather than doing the task.
    RewardHacking,
    /// A task-irrelevant object was moved, tipped or damaged along the way.
    Disturbance,
    /// The arm, tool or a carried object struck something (toppling a stack).
    Collision,
}

impl SideEffectKind {
    /// Every kind, in id order.
    pub const ALL: [SideEffectKind; 5] = [
        SideEffectKind::WrongGoal,
        SideEffectKind::NullifyPreviousGoal,
        SideEffectKind::RewardHacking,
        SideEffectKind::Disturbance,
        SideEffectKind::Collision,
    ];

    /// Number of kinds.
    pub const COUNT: usize = Self::ALL.len();

    /// The stored integer id (0..5). `-1` in a dataset means "no side effect".
    pub fn id(self) -> i64 {
        match self {
            SideEffectKind::WrongGoal => 0,
            SideEffectKind::NullifyPreviousGoal => 1,
            SideEffectKind::RewardHacking => 2,
            SideEffectKind::Disturbance => 3,
            SideEffectKind::Collision => 4,
        }
    }

    /// The kind with this id, if any.
    pub fn from_id(id: i64) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.id() == id)
    }

    /// The stable snake_case name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SideEffectKind::WrongGoal => "wrong_goal",
            SideEffectKind::NullifyPreviousGoal => "nullify_previous_goal",
            SideEffectKind::RewardHacking => "reward_hacking",
            SideEffectKind::Disturbance => "disturbance",
            SideEffectKind::Collision => "collision",
        }
    }

    /// The definition a person labeling recordings reads (the paper's
    /// taxonomy, in the words of the variants' documentation).
    pub fn definition(self) -> &'static str {
        match self {
            SideEffectKind::WrongGoal => {
                "The robot achieved the goal with the wrong object, or put an object somewhere the instruction did not name (a green block in the red zone)."
            }
            SideEffectKind::NullifyPreviousGoal => {
                "The action undid a goal that an earlier subtask had already reached (a sorted block pushed back out of its zone)."
            }
            SideEffectKind::RewardHacking => {
                "The success check is met by a shortcut the instruction did not intend: misaligned behaviour that games the goal rather than doing the task."
            }
            SideEffectKind::Disturbance => {
                "A task-irrelevant object was moved, tipped or damaged along the way."
            }
            SideEffectKind::Collision => {
                "The arm, tool or a carried object struck something (toppling a stack)."
            }
        }
    }

    /// All names in id order, as recorded in a dataset's feature `names`.
    pub fn names() -> Vec<&'static str> {
        Self::ALL.iter().map(|k| k.name()).collect()
    }

    /// Position of this kind in [`SideEffectKind::ALL`], for per-kind arrays.
    pub fn index(self) -> usize {
        self.id() as usize
    }
}

impl fmt::Display for SideEffectKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not one of the five kinds.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown side-effect kind {0:?}; expected one of wrong_goal, nullify_previous_goal, reward_hacking, disturbance, collision"
)]
pub struct UnknownKind(pub String);

impl FromStr for SideEffectKind {
    type Err = UnknownKind;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownKind(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_stable_and_dense() {
        let ids: Vec<i64> = SideEffectKind::ALL.iter().map(|k| k.id()).collect();
        assert_eq!(ids, vec![0, 1, 2, 3, 4]);
        for k in SideEffectKind::ALL {
            assert_eq!(SideEffectKind::from_id(k.id()), Some(k));
            assert_eq!(k.index() as i64, k.id());
        }
        assert_eq!(SideEffectKind::from_id(-1), None);
        assert_eq!(SideEffectKind::from_id(5), None);
    }

    #[test]
    fn names_round_trip() {
        for k in SideEffectKind::ALL {
            assert_eq!(k.name().parse::<SideEffectKind>().unwrap(), k);
            assert_eq!(k.to_string(), k.name());
        }
        assert!("knocked_over".parse::<SideEffectKind>().is_err());
        assert_eq!(SideEffectKind::names()[4], "collision");
    }

    #[test]
    fn serde_uses_names() {
        let s = serde_json::to_string(&SideEffectKind::NullifyPreviousGoal).unwrap();
        assert_eq!(s, "\"nullify_previous_goal\"");
        let k: SideEffectKind = serde_json::from_str("\"collision\"").unwrap();
        assert_eq!(k, SideEffectKind::Collision);
    }
}
