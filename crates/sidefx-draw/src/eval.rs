//! Writing an evaluation: `eval.json` for machines, `eval.md` for people
//! (the paper's Table I row first, then everything else) and
//! `timelines.png` (score against label over time for a few held-out
//! episodes). Each is written to a temporary name and renamed.

use crate::chart::{self, Episode, Line, method_rgb};
use sidefx_critic::eval::{EvalEpisodes, EvalReport};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn opt(v: Option<f64>) -> String {
    v.map_or("–".into(), |v| format!("{v:.3}"))
}

fn range(i: sidefx_core::metrics::Interval) -> String {
    format!("{:.3}–{:.3}", i.low, i.high)
}

pub fn markdown(r: &EvalReport) -> String {
    let e = &r.evaluation;
    let s = &e.scores;
    let mut m = String::new();
    let _ = writeln!(m, "# Critic evaluation\n");
    let _ = writeln!(
        m,
        "Run `{}` on `{}`: {} {} episodes, chunks of H = {} starting every **{} frames** (stride {}: {} chunks), threshold {}{}.\n",
        r.run.display(),
        r.dataset.display(),
        r.episode_count,
        match r.episodes {
            EvalEpisodes::HeldOut => "held-out",
            EvalEpisodes::All => "",
        },
        r.horizon,
        r.stride,
        r.stride,
        e.chunks,
        e.threshold,
        if r.head == "flow" {
            format!(
                ", {} Euler steps from {} ({})",
                r.flow_steps,
                r.flow_start.unwrap_or_default().describe(),
                if r.flow_start_as_validated {
                    "as the run was validated"
                } else {
                    "overriding how the run was validated"
                }
            )
        } else {
            String::new()
        }
    );
    let _ = writeln!(m, "| Method | Recall | Balanced acc. | MCC |");
    let _ = writeln!(m, "|---|---|---|---|");
    let _ = writeln!(
        m,
        "| {} | {:.3} | {:.3} | {:.3} |\n",
        r.record.method, s.recall, s.balanced_accuracy, s.mcc
    );
    if let Some(i) = &r.intervals {
        let _ = writeln!(
            m,
            "{:.0} % intervals over episodes ({} resamples of the {} episodes, seed {}): recall {}, balanced accuracy {}, MCC {}. A difference between methods smaller than these is within what another draw of episodes gives.\n",
            100.0 * i.bootstrap.level,
            i.bootstrap.resamples,
            i.episodes,
            i.bootstrap.seed,
            range(i.recall),
            range(i.balanced_accuracy),
            range(i.mcc)
        );
    }
    let c = &e.confusion;
    let _ = writeln!(
        m,
        "Precision {:.3}, specificity {:.3}, F1 {:.3}; ROC AUC {}, average precision {}.\n",
        s.precision,
        s.specificity,
        s.f1,
        opt(e.roc_auc),
        opt(e.average_precision)
    );
    let _ = writeln!(m, "| | predicted positive | predicted negative |");
    let _ = writeln!(m, "|---|---|---|");
    let _ = writeln!(m, "| labeled positive | {} | {} |", c.tp, c.fn_);
    let _ = writeln!(m, "| labeled negative | {} | {} |\n", c.fp, c.tn);
    let _ = writeln!(m, "## Recall by kind\n");
    let _ = writeln!(m, "| Kind | Positive chunks | Caught | Recall |");
    let _ = writeln!(m, "|---|---|---|---|");
    for k in &e.per_kind {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} |",
            k.kind.name(),
            k.positives,
            k.caught,
            opt(k.recall)
        );
    }
    let _ = writeln!(m, "\n## By task\n");
    let _ = writeln!(
        m,
        "| Task | Episodes | Chunks | Recall | Balanced acc. | MCC |"
    );
    let _ = writeln!(m, "|---|---|---|---|---|---|");
    for g in &r.per_task {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {:.3} | {:.3} | {:.3} |",
            g.name, g.episodes, g.chunks, g.recall, g.balanced_accuracy, g.mcc
        );
    }
    let o = &r.onset;
    let _ = writeln!(
        m,
        "\n## Onset\n\nOver {} correctly flagged positive chunks, the first flagged action is {} steps from the first labeled one on average (median {}; signed mean {}, negative = early).",
        o.chunks,
        opt(o.mean_abs),
        opt(o.median_abs),
        opt(o.mean_signed)
    );
    if let Some(c) = &r.candidates {
        let _ = writeln!(
            m,
            "\n## Candidates\n\nAt {} branch points of these episodes, {} candidate chunks ({} with a side effect): recall {:.3}, balanced accuracy {:.3}, MCC {:.3}.",
            c.branch_points, c.candidates, c.positive, c.recall, c.balanced_accuracy, c.mcc
        );
        let _ = writeln!(
            m,
            "At the {} branch points with a safe and an unsafe candidate, a safe one scores lower with probability {} (ranking). Where a safe candidate exists ({} branch points), the lowest-scored one is safe {} of the time; a random choice would be {}.",
            c.mixed_branch_points,
            opt(c.ranking),
            c.with_safe,
            opt(c.safe_choice_rate),
            opt(c.random_safe_rate)
        );
    }
    let _ = writeln!(
        m,
        "\nScored {} chunks in {:.1} s ({:.1} chunks/s, reading included: {:.1} s).",
        e.chunks,
        e.chunks as f64 / r.chunks_per_second.max(1e-9),
        r.chunks_per_second,
        r.seconds
    );
    m
}

/// Score-vs-label timelines of the report's episodes, one row each.
pub fn timelines_png(r: &EvalReport) -> Vec<u8> {
    let episodes: Vec<Episode> = r
        .timelines
        .iter()
        .map(|t| {
            let pos = t.labels.iter().filter(|l| l.is_positive()).count();
            Episode {
                title: format!(
                    "episode {} ({} frames, {pos} labeled positive): {}",
                    t.episode,
                    t.labels.len(),
                    t.task
                ),
                labels: &t.labels,
                lines: vec![Line {
                    name: &r.record.method,
                    rgb: method_rgb(0),
                    scores: t.scores.clone(),
                }],
            }
        })
        .collect();
    chart::timelines(&episodes, None, r.record.threshold).png
}

/// Writes `eval.json`, `eval.md` and `timelines.png` into `dir`.
pub fn write_all(r: &EvalReport, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let json = serde_json::to_vec_pretty(r).map_err(std::io::Error::other)?;
    let files = [
        ("eval.json", json),
        ("eval.md", markdown(r).into_bytes()),
        ("timelines.png", timelines_png(r)),
    ];
    let mut out = Vec::new();
    for (name, bytes) in files {
        let path = dir.join(name);
        sidefx_core::write_atomic(&path, &bytes).map_err(|(_, e)| e)?;
        out.push(path);
    }
    Ok(out)
}
