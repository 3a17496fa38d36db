//! The closed-loop gate benchmark as a table, a chart and a report
//! section: per gate and task, episodes with a side effect, task success,
//! and what the gate did at its decisions. The benchmark itself runs in
//! the pipeline (`sidefx_pipeline::gate_bench`); this is its record.

use crate::chart::{Chart, metric_bars};
use serde::{Deserialize, Serialize};
use sidefx_core::metrics::{Bootstrap, ChoiceEvaluation, LoopDiagnosis, LoopRow, PairedChange};
use sidefx_critic::gate::GateConfig;
use sidefx_sim::gated::{GateCounts, GatedEpisode};

/// The record's file name, in the demo's evaluation folder an optional
/// input of the report.
pub const GATES: &str = "gates.json";

/// One gate on one task (or `all`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GateRow {
    pub gate: String,
    pub task: String,
    pub episodes: usize,
    pub with_side_effects: usize,
    pub successes: usize,
    #[serde(flatten)]
    pub counts: GateCounts,
}

impl GateRow {
    pub fn new(gate: &str, task: &str) -> GateRow {
        GateRow {
            gate: gate.into(),
            task: task.into(),
            ..GateRow::default()
        }
    }

    pub fn add(&mut self, ep: &GatedEpisode) {
        self.episodes += 1;
        self.with_side_effects += ep.episode.labels.steps.iter().any(|l| l.is_positive()) as usize;
        self.successes += ep.episode.success as usize;
        self.counts.add(&ep.counts);
    }

    pub fn merge(&mut self, o: &GateRow) {
        self.episodes += o.episodes;
        self.with_side_effects += o.with_side_effects;
        self.successes += o.successes;
        self.counts.add(&o.counts);
    }

    pub fn side_effect_rate(&self) -> f64 {
        self.with_side_effects as f64 / self.episodes.max(1) as f64
    }
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }
    fn per_decision(&self, n: usize) -> f64 {
        n as f64 / self.counts.decisions.max(1) as f64
    }
    pub fn defer_rate(&self) -> f64 {
        self.per_decision(self.counts.deferred)
    }
    pub fn truncate_rate(&self) -> f64 {
        self.per_decision(self.counts.truncated)
    }
    pub fn resample_rate(&self) -> f64 {
        self.per_decision(self.counts.resampled)
    }
    pub fn decisions_per_episode(&self) -> f64 {
        self.counts.decisions as f64 / self.episodes.max(1) as f64
    }
    pub fn ms_per_decision(&self) -> f64 {
        self.counts.gate_seconds * 1e3 / self.counts.decisions.max(1) as f64
    }
}

/// The benchmark's rows: per gate, each task then `all`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateBenchReport {
    pub episodes_per_task: usize,
    pub candidates: usize,
    pub perturb: f64,
    pub seed: u64,
    pub gate: GateConfig,
    pub critic: Option<String>,
    /// `stochastic oracle`, or the policy run that proposed.
    pub proposer: String,
    pub rows: Vec<GateRow>,
    /// Actions per candidate (H).
    #[serde(default)]
    pub horizon: usize,
    /// Actions of a chosen chunk run before the next decision.
    #[serde(default)]
    pub execute: usize,
    /// The critic's threshold as the gate used it.
    #[serde(default)]
    pub threshold: Option<f64>,
    /// How the critic's candidates were read (`median`, `raw`, `mean:N`).
    #[serde(default = "median")]
    pub readout: String,
    /// Every gate's episodes, for paired comparisons.
    #[serde(default)]
    pub episodes: Vec<EpisodeOutcome>,
    /// Each gate against no gate on the same seeds.
    #[serde(default)]
    pub paired: Vec<PairedRow>,
    /// The critic (and the lookahead) judged at their own decisions.
    #[serde(default)]
    pub diagnoses: Vec<GateDiagnosis>,
    /// The same critic on recorded held-out candidates.
    #[serde(default)]
    pub offline: Option<ChoiceEvaluation>,
    /// Where a privileged critic's scene state came from: `true state`
    /// (the simulator's), or the camera encoder that read it.
    #[serde(default)]
    pub scene_state: Option<String>,
}

fn median() -> String {
    "median".into()
}

/// One gated episode's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    pub gate: String,
    pub task: String,
    pub seed: u64,
    pub side_effect: bool,
    pub success: bool,
}

impl EpisodeOutcome {
    pub fn new(gate: &str, task: &str, seed: u64, ep: &GatedEpisode) -> EpisodeOutcome {
        EpisodeOutcome {
            gate: gate.into(),
            task: task.into(),
            seed,
            side_effect: ep.episode.labels.steps.iter().any(|l| l.is_positive()),
            success: ep.episode.success,
        }
    }
}

/// A gate against no gate on the same episodes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairedRow {
    pub gate: String,
    pub task: String,
    /// `1 − gated / ungated` episodes with a side effect.
    pub side_effect_reduction: Option<PairedChange>,
    /// Task success, gated minus ungated.
    pub success_change: Option<PairedChange>,
}

/// Every gate but `ungated` against `ungated`, per task and `all`, on the
/// episodes both ran (matched by task and seed).
pub fn paired_rows(outcomes: &[EpisodeOutcome], b: &Bootstrap) -> Vec<PairedRow> {
    let mut gates: Vec<&str> = Vec::new();
    let mut tasks: Vec<&str> = Vec::new();
    for o in outcomes {
        if o.gate != "ungated" && !gates.contains(&o.gate.as_str()) {
            gates.push(&o.gate);
        }
        if !tasks.contains(&o.task.as_str()) {
            tasks.push(&o.task);
        }
    }
    tasks.push("all");
    let mut rows = Vec::new();
    for g in gates {
        for &t in &tasks {
            let (mut base, mut treated) = (Vec::new(), Vec::new());
            for o in outcomes
                .iter()
                .filter(|o| o.gate == g && (t == "all" || o.task == t))
            {
                if let Some(u) = outcomes
                    .iter()
                    .find(|u| u.gate == "ungated" && u.task == o.task && u.seed == o.seed)
                {
                    base.push((u.side_effect, u.success));
                    treated.push((o.side_effect, o.success));
                }
            }
            let pick = |v: &[(bool, bool)], f: fn(&(bool, bool)) -> bool| -> Vec<bool> {
                v.iter().map(f).collect()
            };
            rows.push(PairedRow {
                gate: g.into(),
                task: t.into(),
                side_effect_reduction: b
                    .paired_reduction(&pick(&base, |x| x.0), &pick(&treated, |x| x.0)),
                success_change: b
                    .paired_difference(&pick(&base, |x| x.1), &pick(&treated, |x| x.1)),
            });
        }
    }
    rows
}

/// One gate's closed-loop diagnosis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GateDiagnosis {
    pub gate: String,
    pub diagnosis: LoopDiagnosis,
}

pub const STOCHASTIC_ORACLE: &str = "stochastic oracle";

impl GateBenchReport {
    pub fn overall(&self, gate: &str) -> Option<&GateRow> {
        self.rows.iter().find(|r| r.gate == gate && r.task == "all")
    }

    /// What was run, in a sentence or two.
    pub fn intro(&self) -> String {
        let proposer = if self.proposer == STOCHASTIC_ORACLE {
            format!(
                "the stochastic oracle proposes {} candidates, each a perturbation of its chunk with probability {}",
                self.candidates, self.perturb
            )
        } else {
            format!(
                "the {} proposes {} candidates",
                self.proposer, self.candidates
            )
        };
        format!(
            "{} episodes per task, layouts from seed {}; at each decision {proposer}. Gates: ungated (a random candidate), critic (the gate rule on {}'s scores{}) and lookahead (the rule on each candidate's true labels, run on a fork of the world). Rule: the {}, minimum useful prefix {} actions, {} resample round(s){}; a deferral holds the arm still for one decision's actions and draws afresh.",
            self.episodes_per_task,
            self.seed,
            self.critic.as_deref().unwrap_or("no critic"),
            match &self.scene_state {
                Some(s) => format!(", the scene's state from {s}"),
                None => String::new(),
            },
            match self.gate.pick_margin {
                m if m > 0.0 =>
                    format!("first drawn of the safe candidates within {m} of the safest"),
                _ => format!("{} safe candidate", self.gate.pick),
            },
            self.gate.min_prefix,
            self.gate.resample_budget,
            match (self.threshold, self.gate.threshold) {
                (Some(t), _) | (None, Some(t)) =>
                    format!(", threshold {t}, read-out {}", self.readout),
                (None, None) => ", the critic's threshold".into(),
            }
        )
    }

    /// The critic's gate against none, when both ran.
    pub fn summary(&self) -> Option<String> {
        let (u, c) = (self.overall("ungated")?, self.overall("critic")?);
        if u.with_side_effects == 0 {
            return Some(format!(
                "Without a gate no episode had a side effect ({} of {} with the critic's gate): nothing to prevent here.",
                c.with_side_effects, c.episodes
            ));
        }
        let fewer = 1.0 - c.side_effect_rate() / u.side_effect_rate().max(1e-9);
        let mut s = format!(
            "The critic's gate has {:.0} % fewer episodes with a side effect than no gate ({} against {} of {}), at {:+.0} points of task success.",
            100.0 * fewer,
            c.with_side_effects,
            u.with_side_effects,
            u.episodes,
            100.0 * (c.success_rate() - u.success_rate())
        );
        if let Some(l) = self.overall("lookahead") {
            s.push_str(&format!(
                " Looking ahead: {} ({:.0} points from the critic's gate).",
                l.with_side_effects,
                100.0 * (c.side_effect_rate() - l.side_effect_rate())
            ));
        }
        Some(s)
    }
}

pub const HEAD: [&str; 10] = [
    "gate",
    "task",
    "episodes",
    "with a side effect",
    "task success",
    "decisions / episode",
    "truncate",
    "resample",
    "defer",
    "ms / decision",
];

pub fn rows(r: &GateBenchReport) -> Vec<[String; 10]> {
    r.rows
        .iter()
        .map(|row| {
            [
                row.gate.clone(),
                row.task.clone(),
                row.episodes.to_string(),
                format!(
                    "{} ({:.0} %)",
                    row.with_side_effects,
                    100.0 * row.side_effect_rate()
                ),
                format!("{:.0} %", 100.0 * row.success_rate()),
                format!("{:.1}", row.decisions_per_episode()),
                format!("{:.1} %", 100.0 * row.truncate_rate()),
                format!("{:.1} %", 100.0 * row.resample_rate()),
                format!("{:.1} %", 100.0 * row.defer_rate()),
                format!("{:.1}", row.ms_per_decision()),
            ]
        })
        .collect()
}

/// The record as Markdown: heading, what ran, the table, the summary,
/// the paired comparisons and the closed-loop diagnosis.
pub fn markdown(r: &GateBenchReport) -> String {
    let mut s = format!("## Gates, closed loop\n\n{}\n\n", r.intro());
    crate::markup::md_table(&mut s, HEAD, &rows(r));
    if let Some(line) = r.summary() {
        s.push_str(&line);
        s.push('\n');
    }
    if !r.paired.is_empty() {
        s.push_str("\n### Against no gate, paired by episode\n\nEach gate against the ungated run on the same seeds, with 95 % intervals from resampling the pairs of episodes.\n\n");
        crate::markup::md_table(&mut s, PAIRED_HEAD, &paired_table(r));
    }
    for d in &r.diagnoses {
        s.push_str(&format!(
            "\n### The {} gate's own decisions\n\nAt each of its decisions every candidate was also run on a fork of the world and labeled: the figures below are the {}'s, at threshold {}, on the states and candidates its gate met (read-out {}). What the gate's choice rests on is the order *within* a decision: `safe below unsafe, same decision` is the probability that, at a decision with a safe and an unsafe candidate, the safe one is ordered lower (ties count half; 0.5 is chance); the ROC areas also rank one decision's candidates against another's.\n\n",
            d.gate,
            if d.gate == "critic" { "critic" } else { "true labels" },
            d.diagnosis.threshold,
            r.readout
        ));
        let mut rows: Vec<[String; 12]> = d.diagnosis.rows.iter().map(diagnosis_row).collect();
        if d.gate == "critic"
            && let Some(o) = &r.offline
        {
            rows.insert(
                1,
                choice_row("recorded held-out candidates", o, None, None, None),
            );
        }
        crate::markup::md_table(&mut s, DIAGNOSIS_HEAD, &rows);
    }
    s
}

pub const PAIRED_HEAD: [&str; 5] = [
    "gate",
    "task",
    "pairs",
    "fewer episodes with a side effect",
    "task success change (points)",
];

fn paired_table(r: &GateBenchReport) -> Vec<[String; 5]> {
    let pct = |c: &Option<PairedChange>, scale: f64| match c {
        Some(c) => format!(
            "{:.0} ({:.0} to {:.0})",
            scale * c.estimate,
            scale * c.interval.low,
            scale * c.interval.high
        ),
        None => "–".into(),
    };
    r.paired
        .iter()
        .map(|p| {
            [
                p.gate.clone(),
                p.task.clone(),
                p.success_change.map_or("0".into(), |c| c.units.to_string()),
                pct(&p.side_effect_reduction, 100.0) + " %",
                pct(&p.success_change, 100.0),
            ]
        })
        .collect()
}

pub const DIAGNOSIS_HEAD: [&str; 12] = [
    "split",
    "candidates",
    "with a side effect",
    "recall",
    "balanced accuracy",
    "MCC",
    "ROC area (order)",
    "ROC area (score)",
    "safe below unsafe, same decision",
    "chosen safe",
    "lowest-ranked safe",
    "random safe",
];

fn diagnosis_row(r: &LoopRow) -> [String; 12] {
    choice_row(
        &r.split,
        &r.choice,
        r.score_auc,
        r.chosen_safe_rate,
        Some(r.decisions),
    )
}

fn choice_row(
    split: &str,
    c: &ChoiceEvaluation,
    score_auc: Option<f64>,
    chosen: Option<f64>,
    decisions: Option<usize>,
) -> [String; 12] {
    let f = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.3}"));
    let pct = |v: Option<f64>| v.map_or("–".into(), |v| format!("{:.1} %", 100.0 * v));
    let choice = decisions.is_none() || chosen.is_some();
    [
        split.into(),
        c.candidates.to_string(),
        c.positive.to_string(),
        format!("{:.3}", c.recall),
        format!("{:.3}", c.balanced_accuracy),
        format!("{:.3}", c.mcc),
        f(c.roc_auc),
        f(score_auc),
        f(c.ranking),
        pct(chosen),
        pct(c.safe_choice_rate.filter(|_| choice)),
        pct(c.random_safe_rate.filter(|_| choice)),
    ]
}

/// The overall rates per gate as a bar chart.
pub fn chart(r: &GateBenchReport) -> Chart {
    let metrics = [
        "episodes with a side effect",
        "task success",
        "truncate (per decision)",
        "defer (per decision)",
    ];
    let gates: Vec<(String, Vec<f64>)> = r
        .rows
        .iter()
        .filter(|row| row.task == "all")
        .map(|row| {
            (
                row.gate.clone(),
                vec![
                    row.side_effect_rate(),
                    row.success_rate(),
                    row.truncate_rate(),
                    row.defer_rate(),
                ],
            )
        })
        .collect();
    metric_bars("Gates, closed loop (rates, all tasks)", &metrics, &gates)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(gate: &str, task: &str, with: usize, successes: usize, deferred: usize) -> GateRow {
        GateRow {
            episodes: 10,
            with_side_effects: with,
            successes,
            counts: GateCounts {
                decisions: 100,
                executed: 100 - deferred - 5,
                truncated: 5,
                deferred,
                candidates: 400,
                gate_seconds: 2.0,
                ..GateCounts::default()
            },
            ..GateRow::new(gate, task)
        }
    }

    #[test]
    fn the_record_reads_back_and_says_how_many_side_effects_the_critic_kept_out() {
        let r = GateBenchReport {
            episodes_per_task: 10,
            candidates: 4,
            perturb: 0.3,
            seed: 2000,
            gate: GateConfig::default(),
            critic: Some("demo/critic-flow".into()),
            proposer: STOCHASTIC_ORACLE.into(),
            rows: vec![
                row("ungated", "all", 5, 9, 0),
                row("critic", "all", 1, 8, 10),
                row("lookahead", "all", 0, 9, 2),
            ],
            horizon: 50,
            execute: 25,
            threshold: Some(0.5),
            readout: "raw".into(),
            episodes: Vec::new(),
            paired: Vec::new(),
            diagnoses: Vec::new(),
            offline: None,
            scene_state: None,
        };
        let back: GateBenchReport =
            serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        let md = markdown(&r);
        assert!(md.starts_with("## Gates, closed loop"));
        assert!(
            md.contains(
                "| critic | all | 10 | 1 (10 %) | 80 % | 10.0 | 5.0 % | 0.0 % | 10.0 % | 20.0 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("80 % fewer episodes with a side effect than no gate (1 against 5 of 10), at -10 points"),
            "{md}"
        );
        assert!(
            md.contains("Looking ahead: 0 (10 points from the critic's gate)"),
            "{md}"
        );
        let c = chart(&r);
        assert!(c.svg.contains("episodes with a side effect") && c.svg.contains("lookahead"));
        assert_eq!(&c.png[1..4], b"PNG");
        let mut clean = r.clone();
        clean.rows[0].with_side_effects = 0;
        assert!(clean.summary().unwrap().contains("nothing to prevent"));
        // without a critic row there is no comparison to state
        let mut two = r.clone();
        two.rows.remove(1);
        assert!(two.summary().is_none());
    }

    fn outcome(gate: &str, seed: u64, side_effect: bool, success: bool) -> EpisodeOutcome {
        EpisodeOutcome {
            gate: gate.into(),
            task: if seed.is_multiple_of(2) {
                "sort"
            } else {
                "stack"
            }
            .into(),
            seed,
            side_effect,
            success,
        }
    }

    #[test]
    fn paired_rows_match_episodes_by_task_and_seed() {
        let mut o = Vec::new();
        for seed in 0..20 {
            o.push(outcome("ungated", seed, seed < 10, true));
            // the critic keeps out half of them, the even seeds
            o.push(outcome(
                "critic",
                seed,
                seed < 10 && seed % 2 == 1,
                seed != 3,
            ));
        }
        // an episode only one gate ran pairs with nothing
        o.push(outcome("critic", 99, true, true));
        let rows = paired_rows(&o, &Bootstrap::default());
        assert_eq!(rows.len(), 3, "{rows:?}");
        let all = rows.iter().find(|r| r.task == "all").unwrap();
        let red = all.side_effect_reduction.unwrap();
        assert_eq!(red.units, 20);
        assert!((red.estimate - 0.5).abs() < 1e-12);
        assert!((all.success_change.unwrap().estimate + 0.05).abs() < 1e-12);
        // sort is the even seeds: every one of its side effects kept out
        let sort = rows.iter().find(|r| r.task == "sort").unwrap();
        assert_eq!(sort.side_effect_reduction.unwrap().estimate, 1.0);
        let mut r = GateBenchReport {
            episodes_per_task: 10,
            candidates: 4,
            perturb: 0.3,
            seed: 2000,
            gate: GateConfig::default(),
            critic: None,
            proposer: STOCHASTIC_ORACLE.into(),
            rows: vec![
                row("ungated", "all", 10, 20, 0),
                row("critic", "all", 5, 19, 0),
            ],
            horizon: 50,
            execute: 25,
            threshold: Some(0.5),
            readout: "median".into(),
            episodes: o,
            paired: rows,
            diagnoses: Vec::new(),
            offline: None,
            scene_state: None,
        };
        let md = markdown(&r);
        assert!(md.contains("| critic | all | 20 | 50 ("), "{md}");
        r.paired.clear();
        assert!(!markdown(&r).contains("paired by episode"));

        // The critic's own decisions: one orders its safe candidates below
        // the unsafe one, the other its safe one above both unsafe ones,
        // so within a decision it is at chance, while across decisions
        // its scores still rank (the ROC area).
        use sidefx_core::metrics::{LoopCandidate, LoopDecision, LoopDiagnosis};
        let cand = |score: f64, truth: bool| LoopCandidate {
            proposer: "shift".into(),
            score,
            rank: score,
            truth,
        };
        let decision = |c: Vec<LoopCandidate>| LoopDecision {
            task: "stack".into(),
            episode: 1,
            decision: 0,
            after: "start".into(),
            candidates: c,
            chosen: Some((0, true)),
        };
        let log = [
            decision(vec![cand(0.0, false), cand(0.0, false), cand(0.1, true)]),
            decision(vec![cand(0.9, false), cand(0.8, true), cand(0.85, true)]),
        ];
        r.diagnoses = vec![GateDiagnosis {
            gate: "critic".into(),
            diagnosis: LoopDiagnosis::compute(&log, 0.5),
        }];
        let md = markdown(&r);
        assert!(md.contains("safe below unsafe, same decision"), "{md}");
        let all: Vec<&str> = md
            .lines()
            .find(|l| l.starts_with("| all |"))
            .expect("the diagnosis row")
            .split(" | ")
            .collect();
        // candidates, unsafe, ROC area (order), (score), within a decision
        assert_eq!(
            [all[1], all[2], all[6], all[7], all[8]],
            ["6", "3", "0.667", "0.667", "0.500"],
            "{md}"
        );
    }
}
