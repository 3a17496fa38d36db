//! The report's plots: a precision-recall curve per method, and score
//! timelines of held-out episodes with every method on one axis over the
//! episode's labels. Drawn on the project's canvas, like its other pictures.

use sidefx_core::StepLabel;
use sidefx_core::metrics::{PrCurve, ScoredChunk};
use sidefx_dataset::canvas::Canvas;

const BG: [u8; 3] = [24, 26, 32];
const PANEL: [u8; 3] = [34, 37, 44];
const INK: [u8; 3] = [230, 230, 235];
const DIM: [u8; 3] = [150, 152, 160];

/// A method's line colour, by its place in Table I.
pub fn method_rgb(i: usize) -> [u8; 3] {
    const C: [[u8; 3]; 6] = [
        [120, 190, 255],
        [255, 170, 90],
        [170, 130, 255],
        [120, 220, 140],
        [240, 110, 150],
        [200, 200, 200],
    ];
    C[i % C.len()]
}

/// Precision against recall of one method's chunks, with its average
/// precision and the share of positive chunks (a random scorer's level).
pub fn pr_png(title: &str, chunks: &[ScoredChunk], rgb: [u8; 3]) -> Vec<u8> {
    let (w, h, left, top, side) = (300u32, 300u32, 40u32, 30u32, 220u32);
    let mut c = Canvas::new(w, h, BG);
    c.text(8, 8, title, INK);
    c.rect(left, top, side, side, PANEL);
    let scores: Vec<f64> = chunks.iter().map(|k| k.outcome.score).collect();
    let truth: Vec<bool> = chunks.iter().map(|k| k.outcome.truth).collect();
    let px = |r: f64| (left as f64 + r.clamp(0.0, 1.0) * (side - 1) as f64) as i64;
    let py = |p: f64| (top as f64 + (1.0 - p.clamp(0.0, 1.0)) * (side - 1) as f64) as i64;
    let base = truth.iter().filter(|&&t| t).count() as f64 / truth.len().max(1) as f64;
    for x in (0..side).step_by(4) {
        c.rect(left + x, py(base) as u32, 2, 1, DIM);
    }
    let note = match PrCurve::compute(&scores, &truth) {
        Ok(pr) => {
            // Points run from high recall to low; draw them as steps.
            for i in 1..pr.recall.len() {
                let (r0, p0, r1, p1) = (
                    pr.recall[i - 1],
                    pr.precision[i - 1],
                    pr.recall[i],
                    pr.precision[i],
                );
                c.line(px(r0), py(p0), px(r1), py(p0), rgb);
                c.line(px(r1), py(p0), px(r1), py(p1), rgb);
            }
            match pr.average_precision {
                Some(ap) => format!("AP {ap:.3}, positives {:.0}%", 100.0 * base),
                None => "no positive chunks".to_string(),
            }
        }
        Err(e) => e.to_string(),
    };
    c.text(left, top + side + 6, "recall ->", DIM);
    c.text(4, top + 2, "P", DIM);
    c.text(left, top + side + 20, &note, INK);
    c.img.encode_png()
}

/// One method's line on a timeline.
pub struct Line<'a> {
    pub name: &'a str,
    pub rgb: [u8; 3],
    pub scores: Vec<f32>,
}

/// Score against label for one episode: a line per method over the label
/// band (coloured by kind), the 0.5 threshold dotted.
pub fn timeline_png(title: &str, labels: &[StepLabel], lines: &[Line]) -> Vec<u8> {
    let (w, pad, plot_h, band) = (960u32, 12u32, 140u32, 10u32);
    let legend_y = 30 + plot_h + band + 10;
    let mut c = Canvas::new(w, legend_y + 34, BG);
    c.text(pad, 10, title, INK);
    let series: Vec<(&[f32], [u8; 3])> =
        lines.iter().map(|l| (l.scores.as_slice(), l.rgb)).collect();
    c.score_plot(pad, 26, w - 2 * pad, plot_h, band, labels, &series);
    let mut x = pad;
    for l in lines {
        c.rect(x, legend_y, 14, 3, l.rgb);
        c.text(x + 18, legend_y - 3, l.name, DIM);
        x += 18 + 8 * l.name.chars().count() as u32 + 16;
    }
    c.kind_legend(pad, legend_y + 16, DIM);
    c.img.encode_png()
}
