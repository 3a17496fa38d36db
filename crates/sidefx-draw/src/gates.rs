//! The closed-loop gate benchmark as a table, a chart and a report
//! section: per gate and task, episodes with a side effect, task success,
//! and what the gate did at its decisions. The benchmark itself runs in
//! the pipeline (`sidefx_pipeline::gate_bench`); this is its record.

use crate::chart::{Chart, metric_bars};
use serde::{Deserialize, Serialize};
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
            "{} episodes per task, layouts from seed {}; at each decision {proposer}. Gates: ungated (a random candidate), critic (the gate rule on {}'s scores) and lookahead (the rule on each candidate's true labels, run on a fork of the world). Rule: minimum useful prefix {} actions, {} resample round(s){}; a deferral holds the arm still for one decision's actions and draws afresh.",
            self.episodes_per_task,
            self.seed,
            self.critic.as_deref().unwrap_or("no critic"),
            self.gate.min_prefix,
            self.gate.resample_budget,
            match self.gate.threshold {
                Some(t) => format!(", threshold {t}"),
                None => ", the critic's threshold".into(),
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

/// The record as Markdown: heading, what ran, the table, the summary.
pub fn markdown(r: &GateBenchReport) -> String {
    let mut s = format!("## Gates, closed loop\n\n{}\n\n", r.intro());
    crate::markup::md_table(&mut s, HEAD, &rows(r));
    if let Some(line) = r.summary() {
        s.push_str(&line);
        s.push('\n');
    }
    s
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
}
