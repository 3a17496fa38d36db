//! Table I as files: `table.md` for people, `table.json` (with every row's
//! evaluation record) for machines and the report, and a confusion matrix
//! picture per row.

use crate::confusion::confusion_png;
use sidefx_baselines::table::{Table, TableKind};
use sidefx_core::FlowStart;
use sidefx_core::metrics::Bootstrap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Table I as Markdown: one row per method, three columns per dataset;
/// Table II (the backbones) in the paper's layout, one MCC column per
/// dataset.
pub fn markdown(t: &Table) -> String {
    let backbones = t.kind == TableKind::Backbones;
    let mut m = String::from(if backbones {
        "# Table II: the critic's backbone initialisation (the same critic, head, training and backbone settings; π0's expert is π0's own, as in the paper)\n\n"
    } else {
        "# Table I: chunk-level side-effect prediction\n\n"
    });
    for s in &t.sections {
        let _ = writeln!(
            m,
            "- **{}** (`{}`): {} held-out episodes, {} chunks of H = {} starting every {} frames; a chunk is predicted positive when any action scores ≥ 0.5 (FAIL-Detect: when its score reaches the conformal band).",
            s.name,
            s.data.display(),
            s.held_out_episodes,
            s.chunks,
            s.horizon,
            s.stride
        );
    }
    let _ = write!(
        m,
        "\n| {} |",
        if backbones {
            "Backbone initialisation"
        } else {
            "Method"
        }
    );
    for s in &t.sections {
        if backbones {
            let _ = write!(m, " {} MCC |", s.name);
        } else {
            let _ = write!(m, " {0} Recall | {0} Bal. acc. | {0} MCC |", s.name);
        }
    }
    let _ = write!(m, "\n|---|");
    for _ in &t.sections {
        m.push_str(if backbones { "---|" } else { "---|---|---|" });
    }
    m.push('\n');
    for &method in t.kind.rows() {
        if !t
            .sections
            .iter()
            .any(|s| s.rows.iter().any(|r| r.method() == method))
        {
            continue;
        }
        let _ = write!(m, "| {method} |");
        for s in &t.sections {
            match s.rows.iter().find(|r| r.method() == method) {
                Some(r) if backbones => {
                    let _ = write!(m, " {:.3} |", r.mcc);
                }
                None if backbones => m.push_str(" – |"),
                Some(r) => {
                    let _ = write!(
                        m,
                        " {:.3} | {:.3} | {:.3} |",
                        r.recall, r.balanced_accuracy, r.mcc
                    );
                }
                None => m.push_str(" – | – | – |"),
            }
        }
        m.push('\n');
    }
    for s in &t.sections {
        let known: Vec<String> = s
            .rows
            .iter()
            .filter_map(|r| {
                let i = r.mcc_interval?;
                Some(format!("{} {:.2}–{:.2}", r.method(), i.low, i.high))
            })
            .collect();
        if !known.is_empty() {
            // The rows' intervals are drawn with the default bootstrap.
            let b = Bootstrap::default();
            let _ = writeln!(
                m,
                "\n{}: MCC's {:.0} % interval over its {} episodes ({} bootstrap resamples of whole episodes): {}.",
                s.name,
                100.0 * b.level,
                s.held_out_episodes,
                b.resamples,
                known.join("; ")
            );
        }
    }
    let median: Vec<&str> = t
        .sections
        .iter()
        .flat_map(|s| &s.rows)
        .filter(|r| r.record.flow_start == Some(FlowStart::Median))
        .map(|r| r.method())
        .collect();
    if !median.is_empty() {
        let _ = writeln!(
            m,
            "\nFlow sampling starts at the noise median (as these runs were validated) for: {}.",
            median.join(", ")
        );
    }
    m
}

/// A file-name-safe version of `s`.
pub fn slug(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '-'
            }
        })
        .collect();
    while out.contains("--") {
        out = out.replace("--", "-");
    }
    out.trim_matches('-').to_string()
}

/// Writes `table.md`, `table.json` and `confusion-<dataset>-<method>.png`
/// into `dir` (each to a temporary name, then renamed).
pub fn write_all(t: &Table, dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut files: Vec<(String, Vec<u8>)> = vec![
        ("table.md".into(), markdown(t).into_bytes()),
        (
            "table.json".into(),
            serde_json::to_vec(t).map_err(std::io::Error::other)?,
        ),
    ];
    for s in &t.sections {
        for r in &s.rows {
            files.push((
                format!("confusion-{}-{}.png", slug(&s.name), slug(r.method())),
                confusion_png(&format!("{}: {}", s.name, r.method()), &r.confusion),
            ));
        }
    }
    let mut out = Vec::new();
    for (name, bytes) in files {
        let path = dir.join(&name);
        sidefx_core::write_atomic(&path, &bytes).map_err(|(_, e)| e)?;
        out.push(path);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use sidefx_baselines::table::{BACKBONES, TableRow, TableSection};
    use sidefx_core::metrics::ConfusionMatrix;
    use sidefx_core::{EvalEpisodes, EvaluationRecord};

    fn row(method: &str, mcc: f64) -> TableRow {
        TableRow {
            recall: 0.5,
            balanced_accuracy: 0.6,
            mcc,
            confusion: ConfusionMatrix::default(),
            roc_auc: None,
            mcc_interval: None,
            record: EvaluationRecord {
                method: method.into(),
                run: "run".into(),
                dataset: "data".into(),
                horizon: 50,
                stride: 5,
                threshold: 0.5,
                flow_start: None,
                split: EvalEpisodes::HeldOut,
                episodes: vec![1],
                chunks: Vec::new(),
            },
        }
    }

    #[test]
    fn table_ii_has_one_mcc_column_per_dataset_and_the_backbones_in_order() {
        let section = |name: &str, rows| TableSection {
            name: name.into(),
            data: "data".into(),
            held_out_episodes: 1,
            chunks: 10,
            horizon: 50,
            stride: 5,
            rows,
        };
        let t = Table {
            kind: TableKind::Backbones,
            sections: vec![
                section(
                    "real",
                    vec![row(BACKBONES[2], 0.25), row(BACKBONES[0], 0.75)],
                ),
                section("sim", vec![row(BACKBONES[0], 0.5)]),
            ],
        };
        let md = markdown(&t);
        assert!(md.starts_with("# Table II"), "{md}");
        assert!(
            md.contains("| Backbone initialisation | real MCC | sim MCC |"),
            "{md}"
        );
        assert!(md.contains("| π0.5 | 0.750 | 0.500 |"), "{md}");
        assert!(
            md.contains("| PaliGemma (no robot pretraining) | 0.250 | – |"),
            "{md}"
        );
        assert!(
            !md.contains("| π0 |"),
            "a backbone without runs has no row: {md}"
        );
        let first = md.find("| π0.5 |").unwrap();
        assert!(first < md.find("| PaliGemma").unwrap(), "the paper's order");
    }
}
