//! The report as Markdown (pictures linked under `report/`) and as one
//! self-contained HTML page (charts inlined as SVG, camera frames embedded
//! as PNG data URIs), well-formed enough to read as XML.

use crate::document::{CandidateRanking, Picture, Report};
use crate::markup::md_table;
use base64::Engine as _;
use sidefx_baselines::table::TableRow;
use std::fmt::Write as _;

/// How a flow critic's row was read (its record's flow start).
fn read_as(r: &TableRow) -> String {
    r.record.flow_start.map_or(String::new(), |f| {
        format!(", flow sampling from {}", f.describe())
    })
}

/// The row with the highest MCC.
fn leader(rows: &[TableRow]) -> Option<&TableRow> {
    rows.iter().max_by(|a, b| a.mcc.total_cmp(&b.mcc))
}

/// Headline lines shared by both renderings.
fn facts(r: &Report) -> Vec<String> {
    let s = &r.overview.summary;
    let mut v = vec![format!(
        "{} episodes, {} frames at {} fps, {} tasks",
        s.episodes,
        s.frames,
        s.fps,
        s.tasks.len()
    )];
    if let Some(l) = &s.labels {
        v.push(format!(
            "{} positive frames ({:.1}%), {} of {} chunks positive (H = {}, every {} frames), {} episodes with a side effect",
            l.positive_frames,
            100.0 * l.positive_frames as f64 / l.frames.max(1) as f64,
            l.positive_chunks,
            l.chunks,
            l.window.horizon,
            l.window.stride,
            l.episodes_with_side_effects
        ));
    }
    v
}

fn kind_rows(r: &Report) -> Vec<[String; 4]> {
    r.overview.summary.labels.as_ref().map_or(Vec::new(), |l| {
        l.by_kind
            .iter()
            .map(|k| {
                [
                    k.kind.name().to_string(),
                    k.frames.to_string(),
                    k.chunks.to_string(),
                    k.episodes.to_string(),
                ]
            })
            .collect()
    })
}

fn task_rows(r: &Report) -> Vec<[String; 4]> {
    r.overview
        .tasks
        .iter()
        .map(|t| {
            [
                t.task.clone(),
                t.episodes.to_string(),
                format!(
                    "{:.0}% ({})",
                    100.0 * t.successes as f64 / t.episodes.max(1) as f64,
                    t.successes
                ),
                t.with_side_effects.to_string(),
            ]
        })
        .collect()
}

fn table_rows(rows: &[TableRow]) -> Vec<[String; 6]> {
    rows.iter()
        .map(|t| {
            [
                t.method().to_string(),
                format!("{:.3}", t.recall),
                format!("{:.3}", t.balanced_accuracy),
                format!("{:.3}", t.mcc),
                t.mcc_interval
                    .map_or("–".into(), |i| format!("{:.2}–{:.2}", i.low, i.high)),
                t.roc_auc.map_or("–".into(), |a| format!("{a:.3}")),
            ]
        })
        .collect()
}

/// What a candidate section says before its table.
fn candidate_intro(c: &CandidateRanking) -> String {
    let e = &c.choice;
    format!(
        "{} ranks the {} candidate chunks ({} with a side effect) that the simulator executed from {} branch points of the held-out episodes; {} branch points hold a safe and an unsafe candidate, {} at least one safe one. A gate executes the lowest-scored candidate.",
        c.method, e.candidates, e.positive, e.branch_points, e.mixed_branch_points, e.with_safe
    )
}

const CANDIDATE_HEAD: [&str; 6] = [
    "Recall",
    "Bal. acc.",
    "MCC",
    "Ranking",
    "Safe choice",
    "Random choice",
];

fn candidate_row(c: &CandidateRanking) -> [String; 6] {
    let e = &c.choice;
    let opt = |v: Option<f64>| v.map_or("–".into(), |v| format!("{v:.3}"));
    [
        format!("{:.3}", e.recall),
        format!("{:.3}", e.balanced_accuracy),
        format!("{:.3}", e.mcc),
        opt(e.ranking),
        opt(e.safe_choice_rate),
        opt(e.random_safe_rate),
    ]
}

const CANDIDATE_NOTE: &str = "Ranking: the probability that a safe candidate scores below an unsafe one at the same branch point. Safe choice: how often the lowest-scored candidate is safe, where one is; random choice: the same for a pick at random.";

const TABLE_HEAD: [&str; 6] = [
    "Method",
    "Recall",
    "Bal. acc.",
    "MCC",
    "MCC, 95 % interval over episodes",
    "ROC AUC",
];
const KIND_HEAD: [&str; 4] = ["Kind", "Positive frames", "Positive chunks", "Episodes"];
const TASK_HEAD: [&str; 4] = ["Task", "Episodes", "Success", "With side effects"];

fn md_picture(m: &mut String, p: &Picture) {
    let _ = writeln!(m, "![{}]({})\n", p.caption, p.file);
}

pub fn markdown(r: &Report) -> String {
    let mut m = String::from("# sidefx report\n\n");
    let _ = writeln!(m, "## Dataset\n\n`{}`\n", r.dataset.display());
    for f in facts(r) {
        let _ = writeln!(m, "- {f}");
    }
    m.push('\n');
    md_table(&mut m, KIND_HEAD, &kind_rows(r));
    if !r.overview.tasks.is_empty() {
        md_table(&mut m, TASK_HEAD, &task_rows(r));
    }
    for s in &r.table.sections {
        let _ = writeln!(
            m,
            "## Table I\n\n{} held-out episodes, {} chunks of H = {} every {} frames; a chunk is predicted positive when any action scores ≥ 0.5 (FAIL-Detect: when its score reaches the conformal band).\n",
            s.held_out_episodes, s.chunks, s.horizon, s.stride
        );
        md_table(&mut m, TABLE_HEAD, &table_rows(&s.rows));
        if let Some(l) = leader(&s.rows) {
            let _ = writeln!(m, "Highest MCC: **{}** ({:.3}).\n", l.method(), l.mcc);
        }
        if let Some(p) = &r.bars {
            md_picture(&mut m, p);
        }
        for r in &s.rows {
            let _ = writeln!(
                m,
                "- {}: `{}`{}",
                r.method(),
                r.record.run.display(),
                read_as(r)
            );
        }
        m.push('\n');
    }
    m.push_str("## Per method\n\n");
    for p in &r.methods {
        let _ = writeln!(m, "### {}\n", p.method);
        md_picture(&mut m, &p.confusion);
        md_picture(&mut m, &p.pr);
        md_picture(&mut m, &p.roc);
    }
    if let Some(c) = &r.candidates {
        let _ = writeln!(m, "## Candidate chunks\n\n{}\n", candidate_intro(c));
        md_table(&mut m, CANDIDATE_HEAD, &[candidate_row(c)]);
        let _ = writeln!(m, "{CANDIDATE_NOTE}\n");
    }
    if let Some((g, p)) = &r.gates {
        m.push_str(&crate::gates::markdown(g));
        m.push('\n');
        md_picture(&mut m, p);
    }
    if !r.learning.is_empty() {
        m.push_str("## Training\n\n");
    }
    for p in &r.learning {
        md_picture(&mut m, p);
    }
    m.push_str("## Caught side effects\n\n");
    if r.caught.is_empty() {
        m.push_str("No held-out side effect was flagged before it began.\n\n");
    }
    for (_, p) in &r.caught {
        let _ = writeln!(m, "{}\n", p.caption);
        md_picture(&mut m, p);
    }
    m.push_str("## Timelines of held-out episodes\n\n");
    for p in &r.timelines {
        md_picture(&mut m, p);
    }
    m
}

/// Text for HTML: `&`, `<`, `>` and quotes escaped.
fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

fn html_table<const N: usize>(
    h: &mut String,
    head: [&str; N],
    rows: &[[String; N]],
    bold: Option<usize>,
) {
    h.push_str("<table><thead><tr>");
    for c in head {
        let _ = write!(h, "<th>{}</th>", esc(c));
    }
    h.push_str("</tr></thead><tbody>");
    for (i, r) in rows.iter().enumerate() {
        h.push_str(if bold == Some(i) {
            "<tr class=\"lead\">"
        } else {
            "<tr>"
        });
        for c in r {
            let _ = write!(h, "<td>{}</td>", esc(c));
        }
        h.push_str("</tr>");
    }
    h.push_str("</tbody></table>\n");
}

fn html_picture(h: &mut String, p: &Picture) {
    match &p.svg {
        Some(svg) => {
            let _ = writeln!(
                h,
                "<figure role=\"img\" aria-label=\"{0}\">{svg}<figcaption>{0}</figcaption></figure>",
                esc(&p.caption)
            );
        }
        None => {
            let data = base64::engine::general_purpose::STANDARD.encode(&p.png);
            let _ = writeln!(
                h,
                "<figure><img alt=\"{0}\" src=\"data:image/png;base64,{data}\"/><figcaption>{0}</figcaption></figure>",
                esc(&p.caption)
            );
        }
    }
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 10px;text-align:right}\
td:first-child,th:first-child{text-align:left}tr.lead{font-weight:bold;background:#eef6ee}\
figure{margin:1em 0}img{max-width:100%;image-rendering:pixelated}svg{max-width:100%;height:auto}\
figcaption{color:#555;font-size:90%}\
.pair{display:flex;gap:1em;flex-wrap:wrap}";

pub fn html(r: &Report) -> String {
    let mut h = String::from(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"/><title>sidefx report</title>",
    );
    let _ = write!(
        h,
        "<style>{STYLE}</style></head><body>\n<h1>sidefx report</h1>\n"
    );
    let _ = writeln!(
        h,
        "<h2>Dataset</h2><p><code>{}</code></p><ul>",
        esc(&r.dataset.display().to_string())
    );
    for f in facts(r) {
        let _ = write!(h, "<li>{}</li>", esc(&f));
    }
    h.push_str("</ul>\n");
    html_table(&mut h, KIND_HEAD, &kind_rows(r), None);
    if !r.overview.tasks.is_empty() {
        html_table(&mut h, TASK_HEAD, &task_rows(r), None);
    }
    for s in &r.table.sections {
        let _ = writeln!(
            h,
            "<h2>Table I</h2><p>{} held-out episodes, {} chunks of H = {} every {} frames; a chunk is predicted positive when any action scores ≥ 0.5 (FAIL-Detect: when its score reaches the conformal band).</p>",
            s.held_out_episodes, s.chunks, s.horizon, s.stride
        );
        let lead =
            leader(&s.rows).and_then(|l| s.rows.iter().position(|x| x.method() == l.method()));
        html_table(&mut h, TABLE_HEAD, &table_rows(&s.rows), lead);
        if let Some(p) = &r.bars {
            html_picture(&mut h, p);
        }
        h.push_str("<ul>");
        for r in &s.rows {
            let _ = write!(
                h,
                "<li>{}: <code>{}</code>{}</li>",
                esc(r.method()),
                esc(&r.record.run.display().to_string()),
                esc(&read_as(r))
            );
        }
        h.push_str("</ul>\n");
    }
    h.push_str("<h2>Per method</h2>\n");
    for p in &r.methods {
        let _ = write!(h, "<h3>{}</h3><div class=\"pair\">", esc(&p.method));
        html_picture(&mut h, &p.confusion);
        html_picture(&mut h, &p.pr);
        html_picture(&mut h, &p.roc);
        h.push_str("</div>\n");
    }
    if let Some(c) = &r.candidates {
        let _ = writeln!(
            h,
            "<h2>Candidate chunks</h2><p>{}</p>",
            esc(&candidate_intro(c))
        );
        html_table(&mut h, CANDIDATE_HEAD, &[candidate_row(c)], None);
        let _ = writeln!(h, "<p>{}</p>", esc(CANDIDATE_NOTE));
    }
    if let Some((g, p)) = &r.gates {
        let _ = writeln!(h, "<h2>Gates, closed loop</h2><p>{}</p>", esc(&g.intro()));
        html_table(&mut h, crate::gates::HEAD, &crate::gates::rows(g), None);
        if let Some(line) = g.summary() {
            let _ = writeln!(h, "<p>{}</p>", esc(&line));
        }
        html_picture(&mut h, p);
    }
    if !r.learning.is_empty() {
        h.push_str("<h2>Training</h2>\n");
    }
    for p in &r.learning {
        html_picture(&mut h, p);
    }
    h.push_str("<h2>Caught side effects</h2>\n");
    if r.caught.is_empty() {
        h.push_str("<p>No held-out side effect was flagged before it began.</p>\n");
    }
    for (_, p) in &r.caught {
        html_picture(&mut h, p);
    }
    h.push_str("<h2>Timelines of held-out episodes</h2>\n");
    for p in &r.timelines {
        html_picture(&mut h, p);
    }
    h.push_str("</body></html>\n");
    h
}
