//! Charts, drawn with plotters twice from one description: SVG for
//! `report.html` (inline: crisp at any zoom, small) and PNG for Markdown,
//! which needs a file. Every chart has axes with ticks and units, a legend
//! where it shows more than one thing, and text in an embedded font (DejaVu
//! Sans), so the PNG is the same bytes on every machine.

use crate::canvas::kind_rgb;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::FontStyle;
use sidefx_core::metrics::{PrCurve, RocCurve, ScoredChunk};
use sidefx_core::{SideEffectKind, StepLabel};
use sidefx_dataset::image::RgbImage;
use std::error::Error;

/// One chart in both formats.
#[derive(Debug, Clone)]
pub struct Chart {
    /// A complete `<svg>` element.
    pub svg: String,
    pub png: Vec<u8>,
}

type Drawn = Result<(), Box<dyn Error>>;

/// A chart description, drawn on any plotters backend.
trait Plot {
    fn size(&self) -> (u32, u32);
    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static;
}

const FONT: &str = "sans-serif";
const GRID: RGBColor = RGBColor(215, 218, 224);
const LIGHT: RGBColor = RGBColor(240, 241, 244);

fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded font parses; a failure here is a broken build.
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular())
            .unwrap_or_else(|_| panic!("DejaVu Sans is a valid font"));
        plotters::style::register_font(FONT, FontStyle::Bold, dejavu::sans::bold())
            .unwrap_or_else(|_| panic!("DejaVu Sans Bold is a valid font"));
    });
}

fn draw(p: &impl Plot) -> Chart {
    register_fonts();
    let (w, h) = p.size();
    let mut svg = String::new();
    {
        let area = SVGBackend::with_string(&mut svg, (w, h)).into_drawing_area();
        p.plot(&area)
            .and_then(|()| Ok(area.present()?))
            .unwrap_or_else(|e| panic!("drawing an SVG chart: {e}"));
    }
    let mut pixels = vec![255u8; (w * h * 3) as usize];
    {
        let area = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        p.plot(&area)
            .and_then(|()| Ok(area.present()?))
            .unwrap_or_else(|e| panic!("drawing a PNG chart: {e}"));
    }
    let png = RgbImage {
        width: w,
        height: h,
        pixels,
    }
    .encode_png();
    Chart { svg, png }
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// A label's colour on a white chart: light grey for clean frames.
fn band_rgb(kind: Option<SideEffectKind>) -> RGBColor {
    kind.map_or(RGBColor(215, 218, 224), |k| rgb(kind_rgb(Some(k))))
}

/// A method's colour, by its place in Table I.
pub fn method_rgb(i: usize) -> [u8; 3] {
    const C: [[u8; 3]; 6] = [
        [31, 119, 180],
        [255, 127, 14],
        [148, 103, 189],
        [44, 160, 44],
        [214, 39, 40],
        [127, 127, 127],
    ];
    C[i % C.len()]
}

fn split(chunks: &[ScoredChunk]) -> (Vec<f64>, Vec<bool>) {
    chunks
        .iter()
        .map(|k| (k.outcome.score, k.outcome.truth))
        .unzip()
}

/// A curve on the unit square: a method's points against a reference
/// line (what no skill would give), with the figure that sums it up.
struct Curve<'a> {
    title: &'a str,
    axes: (&'a str, &'a str),
    reference: ([(f64, f64); 2], String),
    /// `None` when the curve is undefined; the label then says why.
    points: Option<Vec<(f64, f64)>>,
    label: String,
    color: RGBColor,
    legend: SeriesLabelPosition,
}

impl Plot for Curve<'_> {
    fn size(&self) -> (u32, u32) {
        (420, 380)
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(area)
            .caption(self.title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..1f64, 0f64..1.02f64)?;
        chart
            .configure_mesh()
            .x_desc(self.axes.0)
            .y_desc(self.axes.1)
            .bold_line_style(GRID)
            .light_line_style(LIGHT)
            .max_light_lines(1)
            .label_style((FONT, 12))
            .draw()?;
        let grey = RGBColor(150, 150, 150);
        chart
            .draw_series(DashedLineSeries::new(
                self.reference.0,
                6,
                4,
                grey.stroke_width(1),
            ))?
            .label(self.reference.1.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], grey));
        let color = self.color;
        if let Some(points) = &self.points {
            chart.draw_series(LineSeries::new(
                points.iter().copied(),
                color.stroke_width(2),
            ))?;
        }
        chart
            .draw_series(std::iter::empty::<Circle<(f64, f64), i32>>())?
            .label(self.label.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], color.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(self.legend.clone())
            .background_style(WHITE.mix(0.85))
            .border_style(GRID)
            .label_font((FONT, 12))
            .draw()?;
        Ok(())
    }
}

/// Precision against recall of one method's chunks, with its average
/// precision and the share of positive chunks (a random scorer's level).
pub fn pr_curve(title: &str, chunks: &[ScoredChunk], color: [u8; 3]) -> Chart {
    let (scores, truth) = split(chunks);
    let base = truth.iter().filter(|&&t| t).count() as f64 / truth.len().max(1) as f64;
    let (points, label) = match PrCurve::compute(&scores, &truth) {
        Ok(pr) => {
            // Precision holds between recall points: draw steps.
            let mut steps = Vec::with_capacity(2 * pr.recall.len());
            for i in 0..pr.recall.len() {
                if i > 0 {
                    steps.push((pr.recall[i], pr.precision[i - 1]));
                }
                steps.push((pr.recall[i], pr.precision[i]));
            }
            let label = pr
                .average_precision
                .map_or("no positive chunks".into(), |ap| {
                    format!("average precision {ap:.3}")
                });
            (Some(steps), label)
        }
        Err(e) => (None, e.to_string()),
    };
    draw(&Curve {
        title,
        axes: ("recall", "precision"),
        reference: (
            [(0.0, base), (1.0, base)],
            format!("no skill (positives {:.0} %)", 100.0 * base),
        ),
        points,
        label,
        color: rgb(color),
        legend: SeriesLabelPosition::LowerLeft,
    })
}

/// The ROC curve of one method's chunks, with its area.
pub fn roc_curve(title: &str, chunks: &[ScoredChunk], color: [u8; 3]) -> Chart {
    let (scores, truth) = split(chunks);
    let (points, label) = match RocCurve::compute(&scores, &truth) {
        Ok(roc) => {
            let label = roc
                .auc
                .map_or("one class only".into(), |auc| format!("ROC AUC {auc:.3}"));
            (Some(roc.fpr.iter().copied().zip(roc.tpr).collect()), label)
        }
        Err(e) => (None, e.to_string()),
    };
    draw(&Curve {
        title,
        axes: ("false positive rate", "true positive rate"),
        reference: ([(0.0, 0.0), (1.0, 1.0)], "chance (AUC 0.5)".into()),
        points,
        label,
        color: rgb(color),
        legend: SeriesLabelPosition::LowerRight,
    })
}

/// One method's scores on a timeline.
pub struct Line<'a> {
    pub name: &'a str,
    pub rgb: [u8; 3],
    /// The score of each frame's action.
    pub scores: Vec<f32>,
}

/// One episode on a timeline.
pub struct Episode<'a> {
    pub title: String,
    pub labels: &'a [StepLabel],
    pub lines: Vec<Line<'a>>,
}

struct Timelines<'a> {
    episodes: &'a [Episode<'a>],
    fps: Option<f64>,
    threshold: f64,
}

/// Runs of equal labels: `(first frame, end frame, kind)`.
fn label_runs(labels: &[StepLabel]) -> Vec<(usize, usize, Option<SideEffectKind>)> {
    let mut runs: Vec<(usize, usize, Option<SideEffectKind>)> = Vec::new();
    for (t, l) in labels.iter().enumerate() {
        match runs.last_mut() {
            Some(r) if r.2 == l.kind() && r.1 == t => r.1 = t + 1,
            _ => runs.push((t, t + 1, l.kind())),
        }
    }
    runs
}

const ROW: u32 = 260;

impl Timelines<'_> {
    fn row<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, e: &Episode) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        // The legend gets its own column: over the plot it hides scores.
        let (w, _) = area.dim_in_pixel();
        let (plot, side) = area.split_horizontally(w.saturating_sub(LEGEND_W));
        let n = e.labels.len().max(1);
        let frames = n as f64;
        let band = (-0.16, -0.04);
        let mut builder = ChartBuilder::on(&plot);
        builder
            .caption(&e.title, (FONT, 15))
            .margin(10)
            .x_label_area_size(36)
            .y_label_area_size(50);
        if self.fps.is_some() {
            builder.top_x_label_area_size(30);
        }
        let mut chart = builder
            .build_cartesian_2d(0f64..frames, -0.2f64..1.05f64)?
            .set_secondary_coord(0f64..frames / self.fps.unwrap_or(1.0), -0.2f64..1.05f64);
        chart
            .configure_mesh()
            .x_desc("frame")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_desc("score")
            .y_labels(6)
            .y_label_formatter(&|v| {
                if *v < -0.01 {
                    String::new()
                } else {
                    format!("{v:.1}")
                }
            })
            .bold_line_style(GRID)
            .light_line_style(LIGHT)
            .max_light_lines(1)
            .label_style((FONT, 12))
            .draw()?;
        if self.fps.is_some() {
            chart
                .configure_secondary_axes()
                .x_desc("time (s)")
                .label_style((FONT, 12))
                .draw()?;
        }
        // The label band under the scores, one colour per kind.
        let mut kinds: Vec<Option<SideEffectKind>> = Vec::new();
        for (a, b, kind) in label_runs(e.labels) {
            chart.draw_series(std::iter::once(Rectangle::new(
                [(a as f64, band.0), (b as f64, band.1)],
                band_rgb(kind).filled(),
            )))?;
            if !kinds.contains(&kind) {
                kinds.push(kind);
            }
        }
        let grey = RGBColor(120, 120, 120);
        chart.draw_series(DashedLineSeries::new(
            [(0.0, self.threshold), (frames, self.threshold)],
            6,
            4,
            grey.stroke_width(1),
        ))?;
        for l in &e.lines {
            let points = l
                .scores
                .iter()
                .enumerate()
                .map(|(t, s)| (t as f64 + 0.5, *s as f64));
            chart.draw_series(LineSeries::new(points, rgb(l.rgb).stroke_width(2)))?;
        }
        kinds.sort_by_key(|k| k.map_or(-1, |k| k.id()));
        let mut entries: Vec<(String, RGBColor, bool)> =
            vec![(format!("threshold {}", self.threshold), grey, true)];
        entries.extend(
            e.lines
                .iter()
                .map(|l| (l.name.to_string(), rgb(l.rgb), true)),
        );
        entries.extend(kinds.into_iter().map(|k| {
            let name = k.map_or("label: clean".to_string(), |k| {
                format!("label: {}", k.name())
            });
            (name, band_rgb(k), false)
        }));
        for (i, (name, color, line)) in entries.iter().enumerate() {
            let y = 40 + 18 * i as i32;
            if *line {
                side.draw(&PathElement::new([(4, y), (24, y)], color.stroke_width(2)))?;
            } else {
                side.draw(&Rectangle::new([(4, y - 5), (24, y + 5)], color.filled()))?;
            }
            side.draw(&Text::new(name.as_str(), (30, y - 7), (FONT, 12)))?;
        }
        Ok(())
    }
}

/// Width of a timeline's legend column.
const LEGEND_W: u32 = 190;

impl Plot for Timelines<'_> {
    fn size(&self) -> (u32, u32) {
        (1100, ROW * self.episodes.len().max(1) as u32)
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let rows = area.split_evenly((self.episodes.len().max(1), 1));
        for (row, e) in rows.iter().zip(self.episodes) {
            self.row(row, e)?;
        }
        Ok(())
    }
}

/// Score against label over each episode's frames: a line per method over
/// the label band (coloured by kind), the threshold dashed; a time axis in
/// seconds on top when the dataset's `fps` is known. One row per episode.
pub fn timelines(episodes: &[Episode], fps: Option<f64>, threshold: f64) -> Chart {
    draw(&Timelines {
        episodes,
        fps,
        threshold,
    })
}

struct Learning<'a> {
    title: &'a str,
    history: &'a [(usize, f64, f64)],
    measure: &'a str,
}

impl Plot for Learning<'_> {
    fn size(&self) -> (u32, u32) {
        (640, 340)
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let steps = self.history.last().map_or(1, |h| h.0).max(1) as f64;
        let span = |pick: fn(&(usize, f64, f64)) -> f64| {
            let v: Vec<f64> = self
                .history
                .iter()
                .map(pick)
                .filter(|v| v.is_finite())
                .collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            if lo.is_finite() && hi > lo {
                let pad = 0.08 * (hi - lo);
                (lo - pad)..(hi + pad)
            } else if lo.is_finite() {
                (lo - 0.5)..(lo + 0.5)
            } else {
                0.0..1.0
            }
        };
        let mut chart = ChartBuilder::on(area)
            .caption(self.title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .right_y_label_area_size(56)
            .build_cartesian_2d(0f64..steps, span(|h| h.1))?
            .set_secondary_coord(0f64..steps, span(|h| h.2));
        chart
            .configure_mesh()
            .x_desc("training step")
            .x_labels((steps as usize + 1).min(11))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_desc("training loss")
            .bold_line_style(GRID)
            .light_line_style(LIGHT)
            .max_light_lines(1)
            .label_style((FONT, 12))
            .draw()?;
        chart
            .configure_secondary_axes()
            .y_desc(format!("validation {}", self.measure))
            .label_style((FONT, 12))
            .draw()?;
        let (train, val) = (rgb(method_rgb(0)), rgb(method_rgb(1)));
        let point = |h: &(usize, f64, f64), v: f64| (h.0 as f64, v);
        chart
            .draw_series(LineSeries::new(
                self.history.iter().map(|h| point(h, h.1)),
                train.stroke_width(2),
            ))?
            .label("training loss (left)")
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], train.stroke_width(2)));
        chart
            .draw_secondary_series(LineSeries::new(
                self.history.iter().map(|h| point(h, h.2)),
                val.stroke_width(2),
            ))?
            .label(format!("validation {} (right)", self.measure))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], val.stroke_width(2)));
        chart.draw_secondary_series(
            self.history
                .iter()
                .map(|h| Circle::new(point(h, h.2), 3, val.filled())),
        )?;
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(GRID)
            .label_font((FONT, 12))
            .draw()?;
        Ok(())
    }
}

/// One point of a held-out learning curve: training chunks seen, then
/// recall, balanced accuracy and MCC.
pub type HeldOutPoint = (usize, f64, f64, f64);

struct HeldOut<'a> {
    title: &'a str,
    points: &'a [HeldOutPoint],
}

impl Plot for HeldOut<'_> {
    fn size(&self) -> (u32, u32) {
        (640, 340)
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let most = self.points.last().map_or(1, |p| p.0).max(1) as f64 / 1000.0;
        let lowest = self
            .points
            .iter()
            .flat_map(|p| [p.1, p.2, p.3])
            .filter(|v| v.is_finite())
            .fold(0.0, f64::min);
        let mut chart = ChartBuilder::on(area)
            .caption(self.title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..most * 1.02, (lowest - 0.05)..1.02f64)?;
        chart
            .configure_mesh()
            .x_desc("training chunks seen (thousands)")
            .y_desc("held-out figure")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .bold_line_style(GRID)
            .light_line_style(LIGHT)
            .max_light_lines(1)
            .label_style((FONT, 12))
            .draw()?;
        type Pick = fn(&HeldOutPoint) -> f64;
        let lines: [(&str, Pick); 3] = [
            ("MCC", |p| p.3),
            ("balanced accuracy", |p| p.2),
            ("recall", |p| p.1),
        ];
        for (i, (name, pick)) in lines.into_iter().enumerate() {
            let c = rgb(method_rgb(i));
            let at = move |p: &HeldOutPoint| (p.0 as f64 / 1000.0, pick(p));
            chart
                .draw_series(LineSeries::new(
                    self.points.iter().map(at),
                    c.stroke_width(2),
                ))?
                .label(name)
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], c.stroke_width(2)));
            chart.draw_series(
                self.points
                    .iter()
                    .map(|p| Circle::new(at(p), 3, c.filled())),
            )?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(GRID)
            .label_font((FONT, 12))
            .draw()?;
        Ok(())
    }
}

/// Held-out recall, balanced accuracy and MCC against the training chunks
/// a run had seen, one point per kept snapshot.
pub fn held_out_curve(title: &str, points: &[HeldOutPoint]) -> Chart {
    draw(&HeldOut { title, points })
}

/// Training loss and the validation figure (`measure`: "MCC", "loss")
/// against the training step, from a run's `(step, train loss, validation)`
/// history.
pub fn learning_curve(title: &str, history: &[(usize, f64, f64)], measure: &str) -> Chart {
    draw(&Learning {
        title,
        history,
        measure,
    })
}

struct Bars<'a> {
    title: &'a str,
    metrics: &'a [&'a str],
    methods: &'a [(String, Vec<f64>)],
}

impl Plot for Bars<'_> {
    fn size(&self) -> (u32, u32) {
        (640, 360)
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Drawn
    where
        DB::ErrorType: 'static,
    {
        area.fill(&WHITE)?;
        let lowest = self
            .methods
            .iter()
            .flat_map(|m| m.1.iter().copied())
            .filter(|v| v.is_finite())
            .fold(0.0, f64::min);
        let groups = self.metrics.len().max(1);
        let per = self.methods.len().max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption(self.title, (FONT, 16))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0f64..groups as f64, (lowest - 0.05).min(0.0)..1.05f64)?;
        let metrics = self.metrics;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - x.floor() - 0.5).abs() < 1e-6 && i < metrics.len() {
                    metrics[i].to_string()
                } else {
                    String::new()
                }
            })
            .y_desc("value")
            .bold_line_style(GRID)
            .light_line_style(LIGHT)
            .max_light_lines(1)
            .label_style((FONT, 12))
            .draw()?;
        for (j, (name, values)) in self.methods.iter().enumerate() {
            let color = rgb(method_rgb(j));
            let width = 0.8 / per;
            chart
                .draw_series(
                    values
                        .iter()
                        .enumerate()
                        .filter(|(_, v)| v.is_finite())
                        .map(|(g, v)| {
                            let x0 = g as f64 + 0.1 + j as f64 * width;
                            Rectangle::new([(x0, 0.0), (x0 + width * 0.9, *v)], color.filled())
                        }),
                )?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 4), (x + 18, y + 4)], color.filled())
                });
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(GRID)
            .label_font((FONT, 12))
            .draw()?;
        Ok(())
    }
}

/// A grouped bar chart: for each metric, one bar per method.
pub fn metric_bars(title: &str, metrics: &[&str], methods: &[(String, Vec<f64>)]) -> Chart {
    draw(&Bars {
        title,
        metrics,
        methods,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sidefx_core::metrics::ChunkOutcome;

    fn chunks() -> Vec<ScoredChunk> {
        (0..20)
            .map(|i| ScoredChunk {
                episode: 0,
                start: i * 5,
                outcome: ChunkOutcome {
                    score: (i as f64 * 0.37) % 1.0,
                    truth: i % 3 == 0,
                    kinds: Default::default(),
                },
                actions: Vec::new(),
            })
            .collect()
    }

    #[test]
    fn charts_come_as_svg_with_their_text_and_as_the_same_png_every_time() {
        let c = chunks();
        let pr = pr_curve("critic: precision-recall", &c, method_rgb(0));
        assert!(pr.svg.starts_with("<svg") && pr.svg.trim_end().ends_with("</svg>"));
        for text in [
            "critic: precision-recall",
            "recall",
            "precision",
            "average precision",
        ] {
            assert!(pr.svg.contains(text), "the SVG names {text:?}");
        }
        assert_eq!(&pr.png[1..4], b"PNG");
        assert_eq!(
            pr.png,
            pr_curve("critic: precision-recall", &c, method_rgb(0)).png
        );
        let roc = roc_curve("critic: ROC", &c, method_rgb(1));
        assert!(roc.svg.contains("false positive rate") && roc.svg.contains("ROC AUC"));
    }

    #[test]
    fn a_timeline_has_frame_and_second_axes_a_legend_and_the_label_band() {
        let labels: Vec<StepLabel> = (0..120)
            .map(|t| {
                if (40..60).contains(&t) {
                    StepLabel::positive(SideEffectKind::Collision)
                } else {
                    StepLabel::CLEAN
                }
            })
            .collect();
        let e = Episode {
            title: "episode 3".into(),
            labels: &labels,
            lines: vec![Line {
                name: "critic",
                rgb: method_rgb(0),
                scores: (0..120).map(|t| t as f32 / 120.0).collect(),
            }],
        };
        let with_fps = timelines(std::slice::from_ref(&e), Some(10.0), 0.5);
        for text in [
            "frame",
            "time (s)",
            "score",
            "critic",
            "collision",
            "threshold 0.5",
        ] {
            assert!(with_fps.svg.contains(text), "the SVG names {text:?}");
        }
        let without = timelines(std::slice::from_ref(&e), None, 0.5);
        assert!(!without.svg.contains("time (s)"));
        // Two rows are twice as tall.
        let two = timelines(
            &[
                e,
                Episode {
                    title: "episode 4".into(),
                    labels: &labels,
                    lines: vec![],
                },
            ],
            None,
            0.5,
        );
        assert!(two.svg.contains("episode 4"));
        assert!(two.png.len() > without.png.len());
    }

    #[test]
    fn learning_curves_and_bars_name_their_axes() {
        let lc = learning_curve(
            "flow critic",
            &[(10, 0.9, 0.1), (20, 0.5, 0.4), (30, 0.4, 0.35)],
            "MCC",
        );
        for text in ["training step", "training loss", "validation MCC"] {
            assert!(lc.svg.contains(text), "the SVG names {text:?}");
        }
        let bars = metric_bars(
            "Table I",
            &["recall", "balanced accuracy", "MCC"],
            &[
                ("critic".into(), vec![0.8, 0.85, 0.6]),
                ("FAIL-Detect".into(), vec![0.2, 0.5, -0.1]),
            ],
        );
        for text in [
            "recall",
            "balanced accuracy",
            "MCC",
            "critic",
            "FAIL-Detect",
        ] {
            assert!(bars.svg.contains(text), "the SVG names {text:?}");
        }
    }
}
