//! The report: gathers the dataset overview, Table I, every method's
//! curves and timelines and the caught side effects, and writes them as
//! `report.md` (pictures beside it under `report/`) and a self-contained
//! `report.html` (pictures embedded).

use crate::chart::{
    Episode, Line, held_out_curve, learning_curve, method_rgb, metric_bars, pr_curve, roc_curve,
    timelines,
};
use crate::confusion::confusion_png;
pub use crate::document::{CandidateRanking, MethodPictures, Picture, Report};
use crate::overview::overview;
use crate::strip::{find, strip_png};
use crate::table::slug;
use crate::{DrawError, render, write_atomic};
use sidefx_baselines::table::{METHODS, Table};
use sidefx_core::{Progress, WindowConfig};
use sidefx_critic::checkpoint;
use sidefx_critic::curve::LearningCurve;
use sidefx_critic::train::{BEST, LAST};
use sidefx_dataset::reader::Dataset;
use std::path::{Path, PathBuf};

pub const HTML: &str = "report.html";
pub const MARKDOWN: &str = "report.md";
/// The folder of the report's pictures, beside `report.md`.
pub const PICTURES: &str = "report";
/// Optional inputs beside `table.json` in the evaluation folder: a critic's
/// learning curve on the held-out episodes ([`LearningCurve`]) and its
/// choice among the held-out episodes' candidate chunks ([`CandidateRanking`]).
pub const CURVE: &str = "curve.json";
pub const CANDIDATES: &str = "candidates.json";

/// An optional JSON input of the report: absent is `None`, unreadable an error.
fn read_optional<T: serde::de::DeserializeOwned>(file: &Path) -> Result<Option<T>, DrawError> {
    match std::fs::read(file) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| DrawError::Invalid {
                path: file.to_path_buf(),
                problem: e.to_string(),
            }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(DrawError::io(file)(e)),
    }
}

/// What the report shows.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportConfig {
    /// Held-out episodes drawn as timelines (side-effect episodes first).
    pub timelines: usize,
    /// Caught side effects drawn as strips of frames.
    pub caught: usize,
}

impl Default for ReportConfig {
    fn default() -> Self {
        ReportConfig {
            timelines: 4,
            caught: 3,
        }
    }
}

/// The files written.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    pub html: PathBuf,
    pub markdown: PathBuf,
    pub pictures: Vec<PathBuf>,
}

/// Table I with every row's evaluation record, from an evaluation folder.
pub fn read_table(eval: &Path) -> Result<Table, DrawError> {
    let file = eval.join("table.json");
    let bytes = std::fs::read(&file).map_err(DrawError::io(&file))?;
    serde_json::from_slice(&bytes).map_err(|e| DrawError::Invalid {
        path: file.clone(),
        problem: format!("not a Table I: {e}"),
    })
}

/// Gathers the report of the evaluation in `eval` on the dataset at `data`.
pub fn build(
    data: &Path,
    eval: &Path,
    cfg: &ReportConfig,
    obs: &dyn Progress,
) -> Result<Report, DrawError> {
    let ds = Dataset::open(data).map_err(|e| DrawError::Invalid {
        path: data.to_path_buf(),
        problem: e.to_string(),
    })?;
    let table = read_table(eval)?;
    let section = table.sections.first().ok_or_else(|| DrawError::Invalid {
        path: eval.to_path_buf(),
        problem: "Table I has no dataset section".into(),
    })?;
    obs.loading("report", section.rows.len() + cfg.timelines + cfg.caught);
    let stride = section.stride;
    let overview = overview(
        &ds,
        WindowConfig::new(section.horizon, stride, sidefx_core::EndPolicy::Pad).map_err(|e| {
            DrawError::Invalid {
                path: eval.to_path_buf(),
                problem: e.to_string(),
            }
        })?,
    )?;
    let colour = |method: &str| method_rgb(METHODS.iter().position(|m| *m == method).unwrap_or(5));
    let mut methods = Vec::new();
    let mut learning = Vec::new();
    for r in &section.rows {
        let (m, s) = (r.method(), slug(r.method()));
        let confusion = Picture::frames(
            format!("{PICTURES}/confusion-{s}.png"),
            format!("{m}: confusion matrix at threshold {}", r.record.threshold),
            confusion_png(m, &r.confusion),
        );
        let pr = Picture::chart(
            format!("{PICTURES}/pr-{s}.png"),
            format!("{m}: precision against recall over all thresholds"),
            pr_curve(m, &r.record.chunks, colour(m)),
        );
        let roc = Picture::chart(
            format!("{PICTURES}/roc-{s}.png"),
            format!("{m}: true against false positive rate over all thresholds"),
            roc_curve(m, &r.record.chunks, colour(m)),
        );
        methods.push(MethodPictures {
            method: m.to_string(),
            confusion,
            pr,
            roc,
        });
        // A critic run's latest checkpoint holds its whole training
        // history (the best one's stops at its best step); the record names
        // the best checkpoint or its run folder.
        let run = &r.record.run;
        let folder = if run.is_dir() {
            run.as_path()
        } else {
            run.parent().unwrap_or(run)
        };
        let ckpt = [folder.join(LAST), folder.join(BEST)]
            .into_iter()
            .find(|f| f.is_file())
            .unwrap_or_else(|| run.clone());
        if let Ok(meta) = checkpoint::read_meta(&ckpt) {
            let h = &meta.progress.history;
            learning.push(Picture::chart(
                format!("{PICTURES}/learning-{s}.png"),
                format!(
                    "{m}: mean training loss between validations and validation MCC, {} steps (best {:.3} at step {})",
                    meta.progress.step, meta.progress.best, meta.progress.best_step
                ),
                learning_curve(&format!("{m}: training"), h, "MCC"),
            ));
        }
        obs.loaded_episode();
    }
    if let Some(c) = read_optional::<LearningCurve>(&eval.join(CURVE))? {
        let points: Vec<_> = c
            .points
            .iter()
            .map(|p| (p.samples, p.recall, p.balanced_accuracy, p.mcc))
            .collect();
        let name = section.rows.first().map_or("critic", |r| r.method());
        learning.push(Picture::chart(
            format!("{PICTURES}/held-out-curve.png"),
            format!(
                "{name}: held-out recall, balanced accuracy and MCC against training chunks seen ({} episodes, {} chunks every {} frames, one point per validation's weights)",
                c.episodes, c.chunks, c.stride
            ),
            held_out_curve(&format!("{name}: held-out learning curve"), &points),
        ));
    }
    let candidates = read_optional::<CandidateRanking>(&eval.join(CANDIDATES))?;
    let gates = read_optional::<crate::gates::GateBenchReport>(&eval.join(crate::gates::GATES))?
        .map(|g| {
            let picture = Picture::chart(
                format!("{PICTURES}/gates.png"),
                format!(
                    "Gates, closed loop: episodes with a side effect, task success, truncations and deferrals per gate ({} episodes each)",
                    g.overall("ungated").map_or(0, |r| r.episodes)
                ),
                crate::gates::chart(&g),
            );
            (g, picture)
        });
    let bars = (!section.rows.is_empty()).then(|| {
        let rows: Vec<(String, Vec<f64>)> = section
            .rows
            .iter()
            .map(|r| (r.method().to_string(), vec![r.recall, r.balanced_accuracy, r.mcc]))
            .collect();
        Picture::chart(
            format!("{PICTURES}/table-i.png"),
            format!(
                "Table I: chunk-level recall, balanced accuracy and MCC of every method ({} held-out chunks)",
                section.chunks
            ),
            metric_bars("Table I", &["recall", "balanced accuracy", "MCC"], &rows),
        )
    });
    // Catches of the first critic row (the flow critic in the demo).
    let critic = section
        .rows
        .iter()
        .find(|r| !r.method().starts_with("FAIL-Detect"));
    let mut caught = Vec::new();
    if let Some(r) = critic {
        for (i, c) in find(&ds, &r.record, cfg.caught)?.into_iter().enumerate() {
            let png = strip_png(&ds, &c, r.method())?;
            let kind = c.kind.map_or("side effect", |k| k.name());
            caught.push((
                c.clone(),
                Picture::frames(
                    format!("{PICTURES}/caught-{}-episode-{}.png", i + 1, c.episode),
                    format!(
                        "episode {}: asked at frame {}, the critic scored the chunk {:.2}; the {kind} began at frame {}",
                        c.episode, c.asked, c.score, c.onset
                    ),
                    png,
                ),
            ));
            obs.loaded_episode();
        }
    }
    // Timelines: episodes with a caught side effect, then other side-effect
    // episodes, then clean ones.
    let mut episodes: Vec<u64> = section.rows.first().map_or(Vec::new(), |r| {
        let mut e: Vec<u64> = r.record.chunks.iter().map(|k| k.episode).collect();
        e.dedup();
        e
    });
    let positive = |e: u64| {
        section.rows.iter().any(|r| {
            r.record
                .chunks
                .iter()
                .any(|k| k.episode == e && k.outcome.truth)
        })
    };
    episodes.sort_by_key(|&e| (!caught.iter().any(|(c, _)| c.episode == e), !positive(e), e));
    let fps = overview.summary.fps;
    let threshold = section.rows.first().map_or(0.5, |r| r.record.threshold);
    let mut timeline_pictures = Vec::new();
    for e in episodes.into_iter().take(cfg.timelines) {
        let bad = |err: String| DrawError::Invalid {
            path: data.to_path_buf(),
            problem: format!("episode {e}: {err}"),
        };
        let info = ds.episode(e).map_err(|err| bad(err.to_string()))?;
        let len = info.length as usize;
        let labels = ds
            .labels(e)
            .map_err(|err| bad(err.to_string()))?
            .ok_or_else(|| bad("no labels".into()))?;
        let lines: Vec<Line> = section
            .rows
            .iter()
            .map(|r| Line {
                name: r.method(),
                rgb: colour(r.method()),
                scores: r.record.per_frame(e, len),
            })
            .collect();
        let task = info.tasks.first().cloned().unwrap_or_default();
        let pos = labels.iter().filter(|l| l.is_positive()).count();
        let episode = Episode {
            title: format!("episode {e}: {task}"),
            labels: &labels,
            lines,
        };
        timeline_pictures.push(Picture::chart(
            format!("{PICTURES}/timeline-episode-{e}.png"),
            format!("episode {e} ({task}; {len} frames, {pos} labeled positive): every method's score against the labels"),
            timelines(std::slice::from_ref(&episode), Some(fps), threshold),
        ));
        obs.loaded_episode();
    }
    Ok(Report {
        dataset: data.to_path_buf(),
        overview,
        caught_by: critic.map(|r| r.method().to_string()),
        table,
        bars,
        methods,
        learning,
        candidates,
        gates,
        timelines: timeline_pictures,
        caught,
    })
}

/// Writes the report of `eval` on `data` into `out`.
pub fn write(
    out: &Path,
    data: &Path,
    eval: &Path,
    cfg: &ReportConfig,
    obs: &dyn Progress,
) -> Result<ReportFiles, DrawError> {
    let r = build(data, eval, cfg, obs)?;
    let pics = out.join(PICTURES);
    std::fs::create_dir_all(&pics).map_err(DrawError::io(&pics))?;
    let mut pictures = Vec::new();
    for p in all_pictures(&r) {
        let path = out.join(&p.file);
        write_atomic(&path, &p.png)?;
        pictures.push(path);
    }
    let markdown = out.join(MARKDOWN);
    write_atomic(&markdown, render::markdown(&r).as_bytes())?;
    let html = out.join(HTML);
    write_atomic(&html, render::html(&r).as_bytes())?;
    Ok(ReportFiles {
        html,
        markdown,
        pictures,
    })
}

/// Every picture, in the order the report shows them.
pub fn all_pictures(r: &Report) -> Vec<&Picture> {
    let mut v: Vec<&Picture> = r.bars.iter().collect();
    for m in &r.methods {
        v.extend([&m.confusion, &m.pr, &m.roc]);
    }
    v.extend(r.gates.iter().map(|(_, p)| p));
    v.extend(r.learning.iter());
    v.extend(r.timelines.iter());
    v.extend(r.caught.iter().map(|(_, p)| p));
    v
}
