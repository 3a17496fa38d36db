//! Feature statistics as LeRobot stores them: min, max, mean, std, count and
//! the quantiles q01, q10, q50, q90, q99.
//!
//! - Per episode, numeric features get exact statistics over the episode's
//!   frames (population std; quantiles with linear interpolation, as numpy).
//! - Images get per-channel statistics in [0, 1] with shape (3, 1, 1), exact
//!   over every frame (LeRobot samples ~100 frames per episode; a 256-bin
//!   histogram per channel makes all frames as cheap).
//! - Dataset-wide, means and variances are pooled exactly; numeric quantiles
//!   come from a fixed 5000-bin histogram per element that widens as new
//!   ranges arrive (LeRobot's `RunningQuantileStats` idea), so memory does not
//!   grow with the dataset. Image quantiles stay exact.

use crate::image::ChannelHistogram;
use crate::value::NumericVec;
use serde_json::{Map, Value as Json};

/// The quantile levels and their stats keys.
pub const QUANTILES: [(f64, &str); 5] = [
    (0.01, "q01"),
    (0.10, "q10"),
    (0.50, "q50"),
    (0.90, "q90"),
    (0.99, "q99"),
];
const HISTOGRAM_BINS: usize = 5000;

/// Whether stats are per element (vectors) or per channel, shaped (3, 1, 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatLayout {
    Vector,
    Image,
}

/// The statistics of one feature.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    pub layout: StatLayout,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// One vector per entry of [`QUANTILES`].
    pub quantiles: Vec<Vec<f64>>,
    pub count: u64,
}

impl FeatureStats {
    /// The quantile named `key` (`"q01"`, ...).
    pub fn quantile(&self, key: &str) -> Option<&[f64]> {
        QUANTILES
            .iter()
            .position(|(_, k)| *k == key)
            .and_then(|i| self.quantiles.get(i))
            .map(Vec::as_slice)
    }

    /// The JSON object of stats.json / the episodes table.
    pub fn to_json(&self) -> Json {
        let shape = |v: &[f64]| -> Json {
            match self.layout {
                StatLayout::Vector => Json::from(v.to_vec()),
                StatLayout::Image => {
                    Json::Array(v.iter().map(|x| serde_json::json!([[x]])).collect())
                }
            }
        };
        let mut m = Map::new();
        m.insert("min".into(), shape(&self.min));
        m.insert("max".into(), shape(&self.max));
        m.insert("mean".into(), shape(&self.mean));
        m.insert("std".into(), shape(&self.std));
        m.insert("count".into(), Json::from(vec![self.count]));
        for ((_, key), q) in QUANTILES.iter().zip(&self.quantiles) {
            m.insert((*key).into(), shape(q));
        }
        Json::Object(m)
    }

    /// Reads one feature's entry of a stats.json written by any LeRobot
    /// version (quantiles may be absent; nested lists are flattened). The
    /// layout comes from the feature's dtype, not from the nesting.
    pub fn from_json(v: &Json, layout: StatLayout) -> Result<Self, String> {
        let obj = v.as_object().ok_or("feature stats must be an object")?;
        let flat = |key: &str| -> Result<Vec<f64>, String> {
            let mut out = Vec::new();
            let val = obj.get(key).ok_or_else(|| format!("missing {key:?}"))?;
            flatten_numbers(val, &mut out).map_err(|e| format!("{key:?}: {e}"))?;
            Ok(out)
        };
        let count = match obj.get("count") {
            Some(c) => {
                let mut out = Vec::new();
                flatten_numbers(c, &mut out).map_err(|e| format!("\"count\": {e}"))?;
                out.first().copied().unwrap_or(0.0) as u64
            }
            None => 0,
        };
        let quantiles = QUANTILES
            .iter()
            .filter(|(_, k)| obj.contains_key(*k))
            .map(|(_, k)| flat(k))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(FeatureStats {
            layout,
            min: flat("min")?,
            max: flat("max")?,
            mean: flat("mean")?,
            std: flat("std")?,
            quantiles: if quantiles.len() == QUANTILES.len() {
                quantiles
            } else {
                Vec::new()
            },
            count,
        })
    }
}

fn flatten_numbers(v: &Json, out: &mut Vec<f64>) -> Result<(), String> {
    match v {
        Json::Array(items) => items.iter().try_for_each(|x| flatten_numbers(x, out)),
        Json::Number(n) => {
            out.push(n.as_f64().ok_or("number out of range")?);
            Ok(())
        }
        Json::Bool(b) => {
            out.push(if *b { 1.0 } else { 0.0 });
            Ok(())
        }
        // Python's NaN and Infinity tokens, after `python_json_to_standard`.
        Json::Null => {
            out.push(f64::NAN);
            Ok(())
        }
        other => Err(format!("expected numbers, found {other}")),
    }
}

/// Python's `json` module writes NaN, Infinity and -Infinity as bare tokens,
/// which is not JSON; LeRobot's stats.json holds them when the data does.
/// Replaces them (outside strings) by `null` so the file parses.
pub fn python_json_to_standard(text: &str) -> std::borrow::Cow<'_, str> {
    if !(text.contains("NaN") || text.contains("Infinity")) {
        return std::borrow::Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len());
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
        } else if c == '"' {
            in_string = true;
        } else if let Some(token) = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| rest.starts_with(t))
        {
            out.push_str("null");
            rest = &rest[token.len()..];
            continue;
        }
        out.push(c);
        rest = &rest[c.len_utf8()..];
    }
    std::borrow::Cow::Owned(out)
}

/// Quantile `q` of sorted data with numpy's linear interpolation.
fn sorted_quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Exact statistics of a column of `values` holding `width` elements per frame.
pub fn numeric_stats(values: &NumericVec, width: usize) -> FeatureStats {
    let rows = values.len() / width.max(1);
    let mut s = FeatureStats {
        layout: StatLayout::Vector,
        min: Vec::with_capacity(width),
        max: Vec::with_capacity(width),
        mean: Vec::with_capacity(width),
        std: Vec::with_capacity(width),
        quantiles: vec![Vec::with_capacity(width); QUANTILES.len()],
        count: rows as u64,
    };
    let mut column = Vec::with_capacity(rows);
    for d in 0..width {
        column.clear();
        column.extend((0..rows).map(|r| values.get_f64(r * width + d)));
        column.sort_by(f64::total_cmp);
        let n = rows.max(1) as f64;
        let mean = column.iter().sum::<f64>() / n;
        let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        let (first, last) = (
            column.first().copied().unwrap_or(0.0),
            column.last().copied().unwrap_or(0.0),
        );
        s.min.push(first);
        s.max.push(last);
        s.mean.push(mean);
        s.std.push(var.sqrt());
        for (qi, (q, _)) in QUANTILES.iter().enumerate() {
            s.quantiles[qi].push(if column.is_empty() {
                0.0
            } else {
                sorted_quantile(&column, *q)
            });
        }
    }
    s
}

/// Exact per-channel statistics in [0, 1] from a histogram.
pub fn image_stats(hist: &ChannelHistogram) -> FeatureStats {
    let mut s = FeatureStats {
        layout: StatLayout::Image,
        min: Vec::new(),
        max: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
        quantiles: vec![Vec::new(); QUANTILES.len()],
        count: hist.images,
    };
    for counts in hist.counts.iter() {
        let n: u64 = counts.iter().sum();
        let nf = n.max(1) as f64;
        let mean = counts
            .iter()
            .enumerate()
            .map(|(v, &c)| v as f64 * c as f64)
            .sum::<f64>()
            / nf;
        let var = counts
            .iter()
            .enumerate()
            .map(|(v, &c)| (v as f64 - mean).powi(2) * c as f64)
            .sum::<f64>()
            / nf;
        let min = counts.iter().position(|&c| c > 0).unwrap_or(0);
        let max = counts.iter().rposition(|&c| c > 0).unwrap_or(0);
        // The value at 0-based rank k: the first v whose cumulative count exceeds k.
        let at_rank = |k: u64| -> f64 {
            let mut cum = 0;
            for (v, &c) in counts.iter().enumerate() {
                cum += c;
                if cum > k {
                    return v as f64;
                }
            }
            max as f64
        };
        s.min.push(min as f64 / 255.0);
        s.max.push(max as f64 / 255.0);
        s.mean.push(mean / 255.0);
        s.std.push(var.sqrt() / 255.0);
        for (qi, (q, _)) in QUANTILES.iter().enumerate() {
            let pos = q * n.saturating_sub(1) as f64;
            let (lo, hi) = (at_rank(pos.floor() as u64), at_rank(pos.ceil() as u64));
            s.quantiles[qi].push((lo + (hi - lo) * (pos - pos.floor())) / 255.0);
        }
    }
    s
}

/// Dataset-wide statistics from per-episode ones, as LeRobot aggregates
/// them: min of mins, max of maxes, count-weighted mean, pooled variance.
/// Exact global quantiles cannot be recovered from per-episode ones; like
/// LeRobot, the lower quantiles take the smallest and the upper the largest
/// episode value (a bound, not an estimate).
pub fn aggregate(parts: &[FeatureStats]) -> Option<FeatureStats> {
    let first = parts.first()?;
    let width = first.mean.len();
    if parts.iter().any(|p| {
        p.mean.len() != width
            || p.min.len() != width
            || p.max.len() != width
            || p.std.len() != width
    }) {
        return None;
    }
    let count: u64 = parts.iter().map(|p| p.count).sum();
    let n = count.max(1) as f64;
    let mean: Vec<f64> = (0..width)
        .map(|d| {
            parts
                .iter()
                .map(|p| p.mean[d] * p.count as f64)
                .sum::<f64>()
                / n
        })
        .collect();
    let std = (0..width)
        .map(|d| {
            let pooled: f64 = parts
                .iter()
                .map(|p| (p.std[d].powi(2) + (p.mean[d] - mean[d]).powi(2)) * p.count as f64)
                .sum();
            (pooled / n).sqrt()
        })
        .collect();
    let fold = |get: &dyn Fn(&FeatureStats) -> f64, pick: fn(f64, f64) -> f64| {
        parts.iter().map(get).reduce(pick).unwrap_or(0.0)
    };
    let quantiles = if parts.iter().all(|p| {
        p.quantiles.len() == QUANTILES.len() && p.quantiles.iter().all(|q| q.len() == width)
    }) {
        QUANTILES
            .iter()
            .enumerate()
            .map(|(qi, (q, _))| {
                let pick: fn(f64, f64) -> f64 = if *q <= 0.5 { f64::min } else { f64::max };
                (0..width)
                    .map(|d| fold(&|p| p.quantiles[qi][d], pick))
                    .collect()
            })
            .collect()
    } else {
        Vec::new()
    };
    Some(FeatureStats {
        layout: first.layout,
        min: (0..width).map(|d| fold(&|p| p.min[d], f64::min)).collect(),
        max: (0..width).map(|d| fold(&|p| p.max[d], f64::max)).collect(),
        mean,
        std,
        quantiles,
        count,
    })
}

/// A fixed-size histogram over a range that widens to fit new data.
#[derive(Debug, Clone)]
struct RangeHistogram {
    lo: f64,
    hi: f64,
    bins: Vec<u64>,
    count: u64,
}

impl RangeHistogram {
    fn new() -> Self {
        RangeHistogram {
            lo: 0.0,
            hi: 0.0,
            bins: vec![0; HISTOGRAM_BINS],
            count: 0,
        }
    }

    fn bin_of(&self, x: f64) -> usize {
        let width = self.hi - self.lo;
        if width <= 0.0 {
            return 0;
        }
        (((x - self.lo) / width * HISTOGRAM_BINS as f64) as usize).min(HISTOGRAM_BINS - 1)
    }

    /// Widens the range to cover [lo, hi], moving old counts by their bin centres.
    fn cover(&mut self, lo: f64, hi: f64) {
        if self.count == 0 {
            self.lo = lo;
            self.hi = if hi > lo {
                hi
            } else {
                lo + 1e-9_f64.max(lo.abs() * 1e-9)
            };
            return;
        }
        if lo >= self.lo && hi <= self.hi {
            return;
        }
        // Widen by half again so that a slowly drifting range does not rebin every episode.
        let (old_lo, old_hi) = (self.lo, self.hi);
        let span = (hi.max(old_hi) - lo.min(old_lo)) * 1.5;
        let new_lo = if lo < old_lo {
            hi.max(old_hi) - span
        } else {
            old_lo
        };
        let new_hi = if hi > old_hi { new_lo + span } else { old_hi };
        let old = std::mem::replace(&mut self.bins, vec![0; HISTOGRAM_BINS]);
        let old_width = (old_hi - old_lo) / HISTOGRAM_BINS as f64;
        self.lo = new_lo;
        self.hi = new_hi;
        for (i, c) in old.into_iter().enumerate().filter(|(_, c)| *c > 0) {
            let centre = old_lo + (i as f64 + 0.5) * old_width;
            let b = self.bin_of(centre);
            self.bins[b] += c;
        }
    }

    fn add(&mut self, x: f64) {
        let b = self.bin_of(x);
        self.bins[b] += 1;
        self.count += 1;
    }

    /// Quantile `q`, interpolated inside the bin, clamped to the data's range.
    fn quantile(&self, q: f64, min: f64, max: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = q * self.count as f64;
        let width = (self.hi - self.lo) / HISTOGRAM_BINS as f64;
        let mut cum = 0.0;
        for (i, &c) in self.bins.iter().enumerate() {
            let next = cum + c as f64;
            if next >= target && c > 0 {
                let frac = (target - cum) / c as f64;
                return (self.lo + (i as f64 + frac) * width).clamp(min, max);
            }
            cum = next;
        }
        max
    }
}

/// Dataset-wide statistics of a numeric feature, fed one episode at a time.
#[derive(Debug, Clone)]
pub struct RunningNumeric {
    width: usize,
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
    min: Vec<f64>,
    max: Vec<f64>,
    hist: Vec<RangeHistogram>,
}

impl RunningNumeric {
    pub fn new(width: usize) -> Self {
        RunningNumeric {
            width,
            count: 0,
            mean: vec![0.0; width],
            m2: vec![0.0; width],
            min: vec![f64::INFINITY; width],
            max: vec![f64::NEG_INFINITY; width],
            hist: vec![RangeHistogram::new(); width],
        }
    }

    /// Adds an episode's values and their exact statistics.
    pub fn add_episode(&mut self, values: &NumericVec, ep: &FeatureStats) {
        let nb = ep.count as f64;
        if nb == 0.0 {
            return;
        }
        let na = self.count as f64;
        let n = na + nb;
        for d in 0..self.width {
            // Chan et al.'s pairwise merge of means and squared deviations.
            let delta = ep.mean[d] - self.mean[d];
            self.mean[d] += delta * nb / n;
            self.m2[d] += ep.std[d] * ep.std[d] * nb + delta * delta * na * nb / n;
            self.min[d] = self.min[d].min(ep.min[d]);
            self.max[d] = self.max[d].max(ep.max[d]);
            let h = &mut self.hist[d];
            h.cover(ep.min[d], ep.max[d]);
            for r in 0..ep.count as usize {
                h.add(values.get_f64(r * self.width + d));
            }
        }
        self.count += ep.count;
    }

    pub fn finish(&self) -> FeatureStats {
        let n = self.count.max(1) as f64;
        let fix = |v: f64| if v.is_finite() { v } else { 0.0 };
        FeatureStats {
            layout: StatLayout::Vector,
            min: self.min.iter().map(|&x| fix(x)).collect(),
            max: self.max.iter().map(|&x| fix(x)).collect(),
            mean: self.mean.clone(),
            std: self.m2.iter().map(|m| (m / n).sqrt()).collect(),
            quantiles: QUANTILES
                .iter()
                .map(|(q, _)| {
                    (0..self.width)
                        .map(|d| self.hist[d].quantile(*q, self.min[d], self.max[d]))
                        .collect()
                })
                .collect(),
            count: self.count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::RgbImage;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn numeric_stats_match_numpy() {
        // Two elements per row: [1, 10], [2, 20], [3, 30], [4, 40].
        let v = NumericVec::Float32(vec![1.0, 10.0, 2.0, 20.0, 3.0, 30.0, 4.0, 40.0]);
        let s = numeric_stats(&v, 2);
        assert_eq!(s.count, 4);
        assert_eq!(s.min, vec![1.0, 10.0]);
        assert_eq!(s.max, vec![4.0, 40.0]);
        assert_eq!(s.mean, vec![2.5, 25.0]);
        // np.std([1,2,3,4]) = 1.118033988749895
        assert!(close(s.std[0], 1.118_033_988_749_895, 1e-12));
        // np.quantile([1,2,3,4], 0.1) = 1.3; 0.99 -> 3.97
        assert!(close(s.quantile("q10").unwrap()[0], 1.3, 1e-12));
        assert!(close(s.quantile("q99").unwrap()[1], 39.7, 1e-9));
    }

    #[test]
    fn image_stats_are_per_channel_in_unit_range() {
        let mut h = ChannelHistogram::default();
        let mut img = RgbImage::new(2, 1);
        img.put(0, 0, [255, 51, 0]);
        img.put(1, 0, [255, 0, 0]);
        h.add(&img);
        let s = image_stats(&h);
        assert_eq!(s.count, 1);
        assert_eq!(s.max, vec![1.0, 0.2, 0.0]);
        assert!(close(s.mean[1], 0.1, 1e-12));
        assert!(close(s.std[1], 0.1, 1e-12));
        let j = s.to_json();
        assert_eq!(j["mean"][0], serde_json::json!([[1.0]]));
        assert_eq!(j["count"], serde_json::json!([1]));
        let back = FeatureStats::from_json(&j, StatLayout::Image).unwrap();
        assert_eq!(back.layout, StatLayout::Image);
        assert_eq!(back.mean, s.mean);
    }

    #[test]
    fn running_stats_pool_episodes_exactly() {
        let a = NumericVec::Float64((0..1000).map(|i| i as f64).collect());
        let b = NumericVec::Float64((1000..3000).map(|i| i as f64 * 0.5).collect());
        let mut r = RunningNumeric::new(1);
        r.add_episode(&a, &numeric_stats(&a, 1));
        r.add_episode(&b, &numeric_stats(&b, 1));
        let all: Vec<f64> = a.to_f64_vec().into_iter().chain(b.to_f64_vec()).collect();
        let direct = numeric_stats(&NumericVec::Float64(all), 1);
        let got = r.finish();
        assert_eq!(got.count, 3000);
        assert!(close(got.mean[0], direct.mean[0], 1e-9));
        assert!(close(got.std[0], direct.std[0], 1e-9));
        assert_eq!(got.min, direct.min);
        assert_eq!(got.max, direct.max);
        // Histogram quantiles within a few bin widths of the exact ones.
        let span = direct.max[0] - direct.min[0];
        for (qi, (_, key)) in QUANTILES.iter().enumerate() {
            let (g, d) = (got.quantiles[qi][0], direct.quantiles[qi][0]);
            assert!(close(g, d, span * 2e-3), "{key}: {g} vs {d}");
        }
    }

    #[test]
    fn aggregate_pools_episodes() {
        let a = NumericVec::Float64(vec![1.0, 2.0, 3.0]);
        let b = NumericVec::Float64(vec![10.0, 20.0]);
        let all = numeric_stats(&NumericVec::Float64(vec![1.0, 2.0, 3.0, 10.0, 20.0]), 1);
        let agg = aggregate(&[numeric_stats(&a, 1), numeric_stats(&b, 1)]).unwrap();
        assert_eq!(agg.count, 5);
        assert!(close(agg.mean[0], all.mean[0], 1e-12));
        assert!(close(agg.std[0], all.std[0], 1e-12));
        assert_eq!((agg.min[0], agg.max[0]), (1.0, 20.0));
        assert_eq!(
            agg.quantile("q01").unwrap()[0],
            numeric_stats(&a, 1).quantile("q01").unwrap()[0]
        );
        assert_eq!(
            agg.quantile("q99").unwrap()[0],
            numeric_stats(&b, 1).quantile("q99").unwrap()[0]
        );
        assert!(aggregate(&[]).is_none());
    }

    #[test]
    fn python_nan_tokens_parse() {
        let text = r#"{"a": {"min": [NaN, -Infinity], "max": [Infinity, 1], "mean": [0], "std": [0], "count": [2]}, "NaN key": "NaN"}"#;
        let fixed = python_json_to_standard(text);
        let v: Json = serde_json::from_str(&fixed).unwrap();
        assert_eq!(v["NaN key"], "NaN");
        let s = FeatureStats::from_json(&v["a"], StatLayout::Vector).unwrap();
        assert!(s.min[0].is_nan() && s.min[1].is_nan());
        assert_eq!(s.max[1], 1.0);
    }

    #[test]
    fn stats_json_from_older_lerobot_versions() {
        let j = serde_json::json!({"min": [false], "max": [true], "mean": [0.25], "std": [0.4], "count": [8]});
        let s = FeatureStats::from_json(&j, StatLayout::Vector).unwrap();
        assert_eq!(s.max, vec![1.0]);
        assert!(s.quantiles.is_empty());
        assert!(
            FeatureStats::from_json(&serde_json::json!({"min": ["x"]}), StatLayout::Vector)
                .is_err()
        );
    }
}
