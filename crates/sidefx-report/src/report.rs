//! The report: gathers the dataset overview, Table I, every method's
//! curves and timelines and the caught side effects, and writes them as
//! `report.md` (pictures beside it under `report/`) and a self-contained
//! `report.html` (pictures embedded).

use crate::burn::tensor::Device;
use crate::overview::{Overview, overview};
use crate::plots::{Line, method_rgb, pr_png, timeline_png};
use crate::strip::{Caught, find, strip_png};
use crate::{ReportError, render, write_atomic};
use sidefx_baselines::table::{self, METHODS, Table, TableInputs};
use sidefx_core::Progress;
use sidefx_core::WindowConfig;
use sidefx_critic::checkpoint;
use sidefx_critic::train::BEST;
use sidefx_dataset::reader::Dataset;
use std::path::{Path, PathBuf};

pub const HTML: &str = "report.html";
pub const MARKDOWN: &str = "report.md";
/// The folder of the report's pictures, beside `report.md`.
pub const PICTURES: &str = "report";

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

/// A picture of the report: its file under `report/` and what it shows.
#[derive(Debug, Clone)]
pub struct Picture {
    pub file: String,
    pub caption: String,
    pub png: Vec<u8>,
}

/// Everything the report says.
#[derive(Debug, Clone)]
pub struct Report {
    pub dataset: PathBuf,
    pub overview: Overview,
    pub table: Table,
    /// Per Table I row: its confusion matrix and PR curve.
    pub methods: Vec<(String, Picture, Picture)>,
    pub timelines: Vec<Picture>,
    /// The method whose catches are shown, and the catches.
    pub caught_by: Option<String>,
    pub caught: Vec<(Caught, Picture)>,
}

/// The files written.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    pub html: PathBuf,
    pub markdown: PathBuf,
    pub pictures: Vec<PathBuf>,
}

/// Table I with every row's evaluation record, from an evaluation folder.
pub fn read_table(eval: &Path) -> Result<Table, ReportError> {
    let file = eval.join("table.json");
    let bytes = std::fs::read(&file).map_err(ReportError::io(&file))?;
    serde_json::from_slice(&bytes).map_err(|e| ReportError::Invalid {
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
) -> Result<Report, ReportError> {
    let ds = Dataset::open(data).map_err(|e| ReportError::Invalid {
        path: data.to_path_buf(),
        problem: e.to_string(),
    })?;
    let table = read_table(eval)?;
    let section = table.sections.first().ok_or_else(|| ReportError::Invalid {
        path: eval.to_path_buf(),
        problem: "Table I has no dataset section".into(),
    })?;
    obs.loading("report", section.rows.len() + cfg.timelines + cfg.caught);
    let stride = section.stride;
    let overview = overview(
        &ds,
        WindowConfig::new(section.horizon, stride, sidefx_core::EndPolicy::Pad).map_err(|e| {
            ReportError::Invalid {
                path: eval.to_path_buf(),
                problem: e.to_string(),
            }
        })?,
    )?;
    let colour = |method: &str| method_rgb(METHODS.iter().position(|m| *m == method).unwrap_or(5));
    let mut methods = Vec::new();
    for r in &section.rows {
        let s = table::slug(r.method());
        let confusion = Picture {
            file: format!("{PICTURES}/confusion-{s}.png"),
            caption: format!(
                "{}: confusion matrix at threshold {}",
                r.method(),
                r.record.threshold
            ),
            png: table::confusion_png(r.method(), &r.confusion),
        };
        let pr = Picture {
            file: format!("{PICTURES}/pr-{s}.png"),
            caption: format!(
                "{}: precision against recall over all thresholds",
                r.method()
            ),
            png: pr_png(r.method(), &r.record.chunks, colour(r.method())),
        };
        methods.push((r.method().to_string(), confusion, pr));
        obs.loaded_episode();
    }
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
                Picture {
                    file: format!("{PICTURES}/caught-{}-episode-{}.png", i + 1, c.episode),
                    caption: format!(
                        "episode {}: asked at frame {}, the critic scored the chunk {:.2}; the {kind} began at frame {}",
                        c.episode, c.asked, c.score, c.onset
                    ),
                    png,
                },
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
    let mut timelines = Vec::new();
    for e in episodes.into_iter().take(cfg.timelines) {
        let bad = |err: String| ReportError::Invalid {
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
        timelines.push(Picture {
            file: format!("{PICTURES}/timeline-episode-{e}.png"),
            caption: format!("episode {e} ({task}; {len} frames, {pos} labeled positive): every method's score against the labels"),
            png: timeline_png(&format!("episode {e}: {task}"), &labels, &lines),
        });
        obs.loaded_episode();
    }
    Ok(Report {
        dataset: data.to_path_buf(),
        overview,
        caught_by: critic.map(|r| r.method().to_string()),
        table,
        methods,
        timelines,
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
) -> Result<ReportFiles, ReportError> {
    let r = build(data, eval, cfg, obs)?;
    let pics = out.join(PICTURES);
    std::fs::create_dir_all(&pics).map_err(ReportError::io(&pics))?;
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
    let mut v: Vec<&Picture> = Vec::new();
    for (_, c, p) in &r.methods {
        v.push(c);
        v.push(p);
    }
    v.extend(r.timelines.iter());
    v.extend(r.caught.iter().map(|(_, p)| p));
    v
}

/// Whether `dir` is a demo output folder (rather than a single critic run).
pub fn is_demo(dir: &Path) -> bool {
    dir.join(crate::demo::EVALUATION)
        .join("table.json")
        .is_file()
        && dir.join(crate::demo::DATASET).is_dir()
}

/// The report of one critic run: judges it on its held-out episodes of
/// `data` (or of the dataset its `eval.json` names) into `RUN/evaluation`,
/// then writes the report into the run folder.
pub fn write_run(
    run: &Path,
    data: Option<&Path>,
    stride: usize,
    cfg: &ReportConfig,
    device: &Device,
    obs: &dyn Progress,
) -> Result<ReportFiles, ReportError> {
    let file = run.join(BEST);
    let meta = checkpoint::read_meta(&file).map_err(|e| ReportError::Invalid {
        path: file.clone(),
        problem: e.to_string(),
    })?;
    let data = match data {
        Some(d) => d.to_path_buf(),
        None => recorded_dataset(run)?,
    };
    let mut inputs = TableInputs {
        name: "data".into(),
        data: data.clone(),
        ..TableInputs::default()
    };
    let slot = if !meta.config.action_conditioning {
        &mut inputs.scene_only
    } else if meta.config.head == sidefx_critic::model::HeadKind::Bce {
        &mut inputs.bce
    } else {
        &mut inputs.flow
    };
    *slot = Some(run.to_path_buf());
    let t = table::build(&[inputs], stride, device, obs)
        .map_err(|e| ReportError::stage("evaluation", e))?;
    let eval = run.join(crate::demo::EVALUATION);
    table::write_all(&t, &eval).map_err(ReportError::io(&eval))?;
    write(run, &data, &eval, cfg, obs)
}

/// The dataset a run's `eval.json` was judged on.
fn recorded_dataset(run: &Path) -> Result<PathBuf, ReportError> {
    let f = run.join("eval.json");
    let no = || ReportError::Invalid {
        path: run.to_path_buf(),
        problem: "no dataset given and no eval.json naming one: pass --data".into(),
    };
    let bytes = std::fs::read(&f).map_err(|_| no())?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|_| no())?;
    v["dataset"].as_str().map(PathBuf::from).ok_or_else(no)
}
