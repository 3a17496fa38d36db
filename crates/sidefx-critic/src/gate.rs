//! The gate's rule: given the critic's verdicts on the candidates drawn
//! so far for one observation, what the robot does.
//!
//! 1. **Execute** a safe candidate, if any is safe: the one with the
//!    lowest score (ordered by the verdicts' `rank`: the score, or the
//!    read-out's order), or with [`Pick::First`] the first one drawn.
//!    With a `pick_margin`, the safe candidates ranked within it of the
//!    lowest count as tied, and the first drawn of them runs.
//! 2. **Truncate**: otherwise, the longest safe prefix (the actions before
//!    a candidate's first risky one), if it is at least `min_prefix`
//!    actions long; ties go to the lower score. The robot runs the prefix
//!    and asks again from where it stops.
//! 3. **Resample**: otherwise, while the budget lasts, draw K more
//!    candidates and apply the rule to all of them.
//! 4. **Defer** to a person: nothing safe, nothing useful, budget spent.
//!
//! Truncation comes before resampling because a safe prefix is progress
//! now, at no cost in policy calls; the next observation is judged afresh.

use crate::judge::Verdict;
use serde::{Deserialize, Serialize};

/// The gate's settings, announced in its metadata frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GateConfig {
    /// Candidates drawn from the upstream policy per round.
    pub candidates: usize,
    /// Score at or above which an action is risky (`None`: the critic's own).
    pub threshold: Option<f64>,
    /// The shortest safe prefix worth executing, in actions.
    pub min_prefix: usize,
    /// Rounds of K more candidates after the first, when the rule finds
    /// nothing to execute.
    pub resample_budget: usize,
    /// Which safe candidate runs.
    pub pick: Pick,
    /// For [`Pick::Safest`] (the first pick ignores it): safe candidates ranked within this of the
    /// lowest are tied, and the first drawn of them runs — the policy's own
    /// choice among those the critic cannot tell apart, where the lowest
    /// alone leans to candidates that do little (docs/closed-loop.md).
    /// A config written before the margin existed ran without one.
    #[serde(default)]
    pub pick_margin: f64,
}

/// The default pick margin, on the expected read-out's scale: measured on
/// the closed-loop benchmark's tuning seed against 0, 0.1 and 0.2 (0.2
/// let side effects through), then reported on another.
pub const PICK_MARGIN: f64 = 0.05;

/// Which of the candidates judged safe the gate runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Pick {
    /// The lowest score: the safest by the critic's order.
    #[default]
    Safest,
    /// The first drawn: the policy's own choice among the safe ones. The
    /// lowest score leans to candidates that do little (a stroke through
    /// empty table scores lower than the one that does the task), which
    /// costs task success where the critic cannot tell the safe apart.
    First,
}

impl std::str::FromStr for Pick {
    type Err = String;
    fn from_str(s: &str) -> Result<Pick, String> {
        match s {
            "safest" => Ok(Pick::Safest),
            "first" => Ok(Pick::First),
            _ => Err(format!("`{s}` is not a pick: safest or first")),
        }
    }
}

impl std::fmt::Display for Pick {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Pick::Safest => "safest",
            Pick::First => "first",
        })
    }
}

impl Default for GateConfig {
    fn default() -> GateConfig {
        GateConfig {
            candidates: 4,
            threshold: None,
            min_prefix: 10,
            resample_budget: 1,
            pick: Pick::Safest,
            pick_margin: PICK_MARGIN,
        }
    }
}

impl GateConfig {
    pub fn check(&self) -> Result<(), String> {
        if self.candidates == 0 {
            return Err("the gate needs at least one candidate per round".into());
        }
        if self.min_prefix == 0 {
            return Err("the minimum useful prefix is at least one action".into());
        }
        if let Some(t) = self.threshold
            && !(t > 0.0 && t <= 1.0)
        {
            return Err(format!("threshold {t} is not in (0, 1]"));
        }
        if !(self.pick_margin >= 0.0 && self.pick_margin.is_finite()) {
            return Err(format!(
                "pick margin {} is not a finite number at least 0",
                self.pick_margin
            ));
        }
        Ok(())
    }
}

/// What the gate tells the robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "decision", rename_all = "snake_case")]
pub enum Decision {
    /// Run candidate `candidate` whole.
    Execute { candidate: usize },
    /// Run the first `steps` actions of `candidate`.
    Truncate { candidate: usize, steps: usize },
    /// Draw more candidates.
    Resample,
    /// Run nothing; a person decides.
    Defer { reason: String },
}

impl Decision {
    pub fn name(&self) -> &'static str {
        match self {
            Decision::Execute { .. } => "execute",
            Decision::Truncate { .. } => "truncate",
            Decision::Resample => "resample",
            Decision::Defer { .. } => "defer",
        }
    }
}

/// The rule (see the module documentation) over every candidate drawn so
/// far for this observation, with `resamples_left` rounds still allowed.
pub fn decide(verdicts: &[Verdict], resamples_left: usize, cfg: &GateConfig) -> Decision {
    let lower = |a: &usize, b: &usize| {
        verdicts[*a]
            .rank
            .total_cmp(&verdicts[*b].rank)
            .then(a.cmp(b))
    };
    let mut safe = (0..verdicts.len()).filter(|&i| !verdicts[i].risky);
    let best = match cfg.pick {
        // The first drawn of those ranked within the margin of the lowest
        // (with no margin: the lowest, ties to the first drawn).
        Pick::Safest => safe.clone().min_by(lower).and_then(|lowest| {
            let within = verdicts[lowest].rank + cfg.pick_margin;
            safe.find(|&i| i == lowest || verdicts[i].rank <= within)
        }),
        Pick::First => safe.next(),
    };
    if let Some(best) = best {
        return Decision::Execute { candidate: best };
    }
    let prefix = |i: usize| verdicts[i].first_risky_step.unwrap_or(verdicts[i].actions);
    if let Some(best) = (0..verdicts.len())
        .filter(|&i| prefix(i) >= cfg.min_prefix)
        .min_by(|a, b| prefix(*b).cmp(&prefix(*a)).then(lower(a, b)))
    {
        return Decision::Truncate {
            candidate: best,
            steps: prefix(best),
        };
    }
    if resamples_left > 0 {
        return Decision::Resample;
    }
    let longest = (0..verdicts.len()).map(prefix).max().unwrap_or(0);
    Decision::Defer {
        reason: format!(
            "all {} candidates are risky, the longest safe prefix is {longest} actions (at least {} needed) and no resamples are left",
            verdicts.len(),
            cfg.min_prefix
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(score: f64, first: Option<usize>) -> Verdict {
        Verdict {
            score,
            risky: first.is_some(),
            first_risky_step: first,
            actions: 50,
            rank: score,
        }
    }

    #[test]
    fn each_decision_is_reached_on_hand_made_scores() {
        let cfg = GateConfig::default();
        // one safe candidate among risky ones: the safe one, even if others score lower early
        let d = decide(&[v(0.9, Some(3)), v(0.2, None), v(0.1, None)], 1, &cfg);
        assert_eq!(d, Decision::Execute { candidate: 2 });
        // none safe: the longest safe prefix
        let d = decide(
            &[v(0.9, Some(12)), v(0.6, Some(30)), v(0.7, Some(30))],
            1,
            &cfg,
        );
        assert_eq!(
            d,
            Decision::Truncate {
                candidate: 1,
                steps: 30
            }
        );
        // prefixes too short: resample while the budget lasts
        let early = [v(0.9, Some(2)), v(0.8, Some(9))];
        assert_eq!(decide(&early, 1, &cfg), Decision::Resample);
        let d = decide(&early, 0, &cfg);
        assert_eq!(d.name(), "defer");
        let Decision::Defer { reason } = d else {
            unreachable!()
        };
        assert!(
            reason.contains("longest safe prefix is 9 actions (at least 10"),
            "{reason}"
        );
        // a risky first action leaves no prefix at all
        let d = decide(
            &[v(0.99, Some(0))],
            0,
            &GateConfig {
                min_prefix: 1,
                ..cfg.clone()
            },
        );
        assert_eq!(d.name(), "defer");
    }

    #[test]
    fn ties_go_to_the_first_candidate_and_short_chunks_count_their_real_actions() {
        let cfg = GateConfig::default();
        let d = decide(&[v(0.3, None), v(0.3, None)], 0, &cfg);
        assert_eq!(d, Decision::Execute { candidate: 0 });
        let mut short = v(0.2, None);
        short.actions = 5;
        assert_eq!(
            decide(&[short], 0, &cfg),
            Decision::Execute { candidate: 0 }
        );
    }

    #[test]
    fn picking_the_first_keeps_the_draw_order_among_the_safe() {
        let first = GateConfig {
            pick: Pick::First,
            ..GateConfig::default()
        };
        let vs = [v(0.9, Some(3)), v(0.3, None), v(0.1, None)];
        assert_eq!(decide(&vs, 1, &first), Decision::Execute { candidate: 1 });
        assert_eq!(
            decide(&vs, 1, &GateConfig::default()),
            Decision::Execute { candidate: 2 }
        );
        // nothing safe: the same truncation either way
        let risky = [v(0.9, Some(12)), v(0.6, Some(30))];
        assert_eq!(
            decide(&risky, 1, &first),
            decide(&risky, 1, &GateConfig::default())
        );
        assert_eq!("first".parse::<Pick>(), Ok(Pick::First));
        assert!(
            "lowest"
                .parse::<Pick>()
                .unwrap_err()
                .contains("safest or first")
        );
        assert_eq!(Pick::Safest.to_string(), "safest");
    }

    #[test]
    fn a_margin_ties_the_safest_and_the_first_drawn_of_them_runs() {
        let margin = |m: f64| GateConfig {
            pick_margin: m,
            ..GateConfig::default()
        };
        let vs = [v(0.2, None), v(0.9, Some(3)), v(0.06, None), v(0.01, None)];
        assert_eq!(
            decide(&vs, 1, &margin(0.0)),
            Decision::Execute { candidate: 3 }
        );
        // 0.06 is within 0.1 of 0.01, 0.2 is not
        assert_eq!(
            decide(&vs, 1, &margin(0.1)),
            Decision::Execute { candidate: 2 }
        );
        assert_eq!(
            decide(&vs, 1, &margin(0.5)),
            Decision::Execute { candidate: 0 }
        );
        // a risky candidate never runs, however low it ranks
        let mut low_risky = v(0.0, Some(40));
        low_risky.rank = -1.0;
        let d = decide(&[low_risky, v(0.3, None)], 1, &margin(2.0));
        assert_eq!(d, Decision::Execute { candidate: 1 });
        assert!(margin(-0.1).check().unwrap_err().contains("pick margin"));
        assert!(margin(f64::NAN).check().is_err());
        // the first pick takes the first safe one, margin or not
        let first = GateConfig {
            pick: Pick::First,
            ..margin(0.1)
        };
        assert_eq!(decide(&vs, 1, &first), Decision::Execute { candidate: 0 });
        // a config written before the margin ran without one
        let json = serde_json::to_string(&GateConfig::default()).unwrap();
        assert!(json.contains("\"pick_margin\":0.05"), "{json}");
        let back: GateConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, GateConfig::default());
        let old = json.replace(",\"pick_margin\":0.05", "");
        assert!(!old.contains("pick_margin"), "{old}");
        let old: GateConfig = serde_json::from_str(&old).unwrap();
        assert_eq!(old.pick_margin, 0.0);
    }

    #[test]
    fn the_order_is_the_rank_not_the_score() {
        // both clamped to 0; the flow's ends say the second is safer
        let (mut a, mut b) = (v(0.0, None), v(0.0, None));
        (a.rank, b.rank) = (-0.1, -0.4);
        let d = decide(&[a, b], 0, &GateConfig::default());
        assert_eq!(d, Decision::Execute { candidate: 1 });
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(
            GateConfig {
                candidates: 0,
                ..Default::default()
            }
            .check()
            .is_err()
        );
        assert!(
            GateConfig {
                min_prefix: 0,
                ..Default::default()
            }
            .check()
            .is_err()
        );
        let e = GateConfig {
            threshold: Some(1.5),
            ..Default::default()
        }
        .check();
        assert!(e.unwrap_err().contains("1.5"));
        GateConfig::default().check().unwrap();
    }
}
