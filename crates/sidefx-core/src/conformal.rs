//! Conformal thresholds for runtime failure scores, as FAIL-Detect uses
//! them: a score series per episode (one value per policy call / chunk),
//! calibrated on side-effect-free episodes only, so that a clean episode
//! stays under the threshold for its whole length with probability at
//! least 1 − α.
//!
//! - [`FunctionalBand`]: the time-varying upper band of Diquigiovanni et
//!   al.'s functional conformal prediction with the modulation FAIL-Detect
//!   uses. The calibration series are split 30/70 into D_A (mean and
//!   modulation) and D_B (the conformal quantile); `U(t) = μ(t) + k·h(t)`.
//!   An episode is flagged at its first `S(t) ≥ U(t)`.
//! - [`CumulativeThreshold`]: the alternative mode — the running sum of the
//!   scores against one constant, the (1 − α) quantile of the calibration
//!   episodes' final sums.
//!
//! Episodes differ in length; a series shorter than the longest is extended
//! by repeating its last score (a stopped episode keeps its last state), in
//! calibration and when a longer test series outruns the band.

use serde::{Deserialize, Serialize};

/// α of FAIL-Detect's flow-matching policy setting.
pub const DEFAULT_ALPHA: f64 = 0.025;
/// Share of the calibration series that goes to D_A.
pub const DEFAULT_SHAPE_FRACTION: f64 = 0.3;

/// How the (1 − α) quantile of the calibration scores is taken.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QuantileRule {
    /// The ⌈(n + 1)(1 − α)⌉-th smallest of n: split conformal's rank, which
    /// guarantees coverage ≥ 1 − α for exchangeable series (∞ — nothing
    /// flagged — when n is too small for α).
    #[default]
    Conformal,
    /// numpy's interpolated quantile, as FAIL-Detect's code takes it (its
    /// (n + 1) rank is commented out): about 1/n less coverage.
    Interpolated,
}

impl QuantileRule {
    pub fn apply(self, values: &[f64], alpha: f64) -> f64 {
        match self {
            QuantileRule::Interpolated => quantile(values, 1.0 - alpha),
            QuantileRule::Conformal => {
                let n = values.len();
                let rank = (((n + 1) as f64) * (1.0 - alpha)).ceil() as usize;
                if rank > n {
                    return f64::INFINITY;
                }
                let mut v = values.to_vec();
                v.sort_by(f64::total_cmp);
                v[rank.max(1) - 1]
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BandConfig {
    /// Miscoverage: a clean series crosses the band with probability ≤ α.
    pub alpha: f64,
    /// Share of the calibration series for the mean and modulation (D_A).
    pub shape_fraction: f64,
    /// Seed of the D_A / D_B split.
    pub seed: u64,
    pub rule: QuantileRule,
}

impl Default for BandConfig {
    fn default() -> Self {
        BandConfig {
            alpha: DEFAULT_ALPHA,
            shape_fraction: DEFAULT_SHAPE_FRACTION,
            seed: 0,
            rule: QuantileRule::Conformal,
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConformalError {
    #[error("alpha must be in (0, 1), got {0}")]
    Alpha(f64),
    #[error("the shape fraction must be in (0, 1), got {0}")]
    Fraction(f64),
    #[error(
        "calibration needs at least 2 series in each of D_A and D_B, got {shape} and {calibration}"
    )]
    TooFew { shape: usize, calibration: usize },
    #[error("calibration series {0} is empty")]
    Empty(usize),
    #[error("calibration series {series} has a non-finite score at step {step}")]
    NotFinite { series: usize, step: usize },
}

/// `q`-quantile of `values` with linear interpolation between order
/// statistics (numpy's default, which FAIL-Detect's band uses).
pub fn quantile(values: &[f64], q: f64) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Indices `0..n` in a seeded order: sorted by a splitmix64 hash of
/// `(seed, index)`, so the split needs no random-number crate.
pub fn seeded_order(n: usize, seed: u64) -> Vec<usize> {
    let mix = |i: u64| {
        let mut z = seed ^ i.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let mut idx: Vec<usize> = (0..n).collect();
    idx.sort_by_key(|&i| (mix(i as u64), i));
    idx
}

fn check(series: &[Vec<f64>]) -> Result<usize, ConformalError> {
    let mut len = 0;
    for (i, s) in series.iter().enumerate() {
        if s.is_empty() {
            return Err(ConformalError::Empty(i));
        }
        if let Some(step) = s.iter().position(|v| !v.is_finite()) {
            return Err(ConformalError::NotFinite { series: i, step });
        }
        len = len.max(s.len());
    }
    Ok(len)
}

/// Score at step `t`, repeating the last one past the end.
fn at(s: &[f64], t: usize) -> f64 {
    s[t.min(s.len() - 1)]
}

/// Where a series first reaches its threshold, and the per-step view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepFlag {
    pub score: f64,
    /// The threshold the score is compared with at this step.
    pub threshold: f64,
    /// `score ≥ threshold` here.
    pub flag: bool,
    /// Some step up to this one was flagged (the alarm latches).
    pub latched: bool,
}

fn latch(pairs: impl Iterator<Item = (f64, f64)>) -> Vec<StepFlag> {
    let mut latched = false;
    pairs
        .map(|(score, threshold)| {
            let flag = score >= threshold;
            latched |= flag;
            StepFlag {
                score,
                threshold,
                flag,
                latched,
            }
        })
        .collect()
}

/// The functional conformal band (upper, one-sided).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FunctionalBand {
    pub alpha: f64,
    /// μ(t): the pointwise mean of D_A.
    pub mean: Vec<f64>,
    /// h(t): the modulation (the widest deviation among D_A's typical series).
    pub modulation: Vec<f64>,
    /// k: the (1 − α) quantile of D_B's modulated exceedances (see
    /// [`QuantileRule`]).
    pub k: f64,
}

impl FunctionalBand {
    /// Calibrates on side-effect-free series, split into D_A / D_B by
    /// `cfg.shape_fraction` in a seeded order.
    pub fn calibrate(series: &[Vec<f64>], cfg: &BandConfig) -> Result<Self, ConformalError> {
        if !(cfg.shape_fraction > 0.0 && cfg.shape_fraction < 1.0) {
            return Err(ConformalError::Fraction(cfg.shape_fraction));
        }
        let order = seeded_order(series.len(), cfg.seed);
        let n_a = (series.len() as f64 * cfg.shape_fraction).round() as usize;
        let pick = |ix: &[usize]| ix.iter().map(|&i| series[i].clone()).collect::<Vec<_>>();
        Self::fit(
            &pick(&order[..n_a]),
            &pick(&order[n_a..]),
            cfg.alpha,
            cfg.rule,
        )
    }

    /// The band from an explicit D_A (`shape`) and D_B (`calibration`).
    pub fn fit(
        shape: &[Vec<f64>],
        calibration: &[Vec<f64>],
        alpha: f64,
        rule: QuantileRule,
    ) -> Result<Self, ConformalError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(ConformalError::Alpha(alpha));
        }
        if shape.len() < 2 || calibration.len() < 2 {
            return Err(ConformalError::TooFew {
                shape: shape.len(),
                calibration: calibration.len(),
            });
        }
        let len = check(shape)?.max(check(calibration)?);
        let n_a = shape.len();
        let mean: Vec<f64> = (0..len)
            .map(|t| shape.iter().map(|s| at(s, t)).sum::<f64>() / n_a as f64)
            .collect();
        let dev = |s: &[f64], t: usize| (at(s, t) - mean[t]).abs();
        let sup: Vec<f64> = shape
            .iter()
            .map(|s| (0..len).map(|t| dev(s, t)).fold(0.0, f64::max))
            .collect();
        // γ: the ⌈(n_A + 1)(1 − α)⌉-th smallest sup-deviation (capped at n_A)
        let mut sorted = sup.clone();
        sorted.sort_by(f64::total_cmp);
        let rank = (((n_a + 1) as f64) * (1.0 - alpha)).ceil() as usize;
        let gamma = sorted[rank.clamp(1, n_a) - 1];
        let modulation: Vec<f64> = (0..len)
            .map(|t| {
                shape
                    .iter()
                    .zip(&sup)
                    .filter(|(_, d)| **d <= gamma)
                    .map(|(s, _)| dev(s, t))
                    .fold(0.0, f64::max)
                    + 1e-8
            })
            .collect();
        let r: Vec<f64> = calibration
            .iter()
            .map(|s| {
                (0..len)
                    .map(|t| (at(s, t) - mean[t]) / modulation[t])
                    .fold(f64::NEG_INFINITY, f64::max)
            })
            .collect();
        Ok(FunctionalBand {
            alpha,
            k: rule.apply(&r, alpha),
            mean,
            modulation,
        })
    }

    /// U(t), with the last step's value past the calibrated length.
    pub fn upper(&self, t: usize) -> f64 {
        at(&self.mean, t) + self.k * at(&self.modulation, t)
    }

    /// Each step of `series` against the band.
    pub fn flags(&self, series: &[f64]) -> Vec<StepFlag> {
        latch(series.iter().enumerate().map(|(t, &s)| (s, self.upper(t))))
    }

    /// The first step with `S(t) ≥ U(t)`, if any.
    pub fn first_crossing(&self, series: &[f64]) -> Option<usize> {
        series
            .iter()
            .enumerate()
            .position(|(t, &s)| s >= self.upper(t))
    }
}

/// The cumulative-sum mode: `Σ_{τ ≤ t} S(τ) ≥ threshold`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CumulativeThreshold {
    pub alpha: f64,
    pub threshold: f64,
}

impl CumulativeThreshold {
    /// The (1 − α) quantile of the calibration series' final sums, each
    /// series extended to the longest by its last score.
    pub fn calibrate(
        series: &[Vec<f64>],
        alpha: f64,
        rule: QuantileRule,
    ) -> Result<Self, ConformalError> {
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(ConformalError::Alpha(alpha));
        }
        if series.len() < 2 {
            return Err(ConformalError::TooFew {
                shape: 0,
                calibration: series.len(),
            });
        }
        let len = check(series)?;
        let totals: Vec<f64> = series
            .iter()
            .map(|s| (0..len).map(|t| at(s, t)).sum())
            .collect();
        Ok(CumulativeThreshold {
            alpha,
            threshold: rule.apply(&totals, alpha),
        })
    }

    /// Each step's running sum against the threshold.
    pub fn flags(&self, series: &[f64]) -> Vec<StepFlag> {
        let mut sum = 0.0;
        latch(series.iter().map(|&s| {
            sum += s;
            (sum, self.threshold)
        }))
    }

    pub fn first_crossing(&self, series: &[f64]) -> Option<usize> {
        self.flags(series).iter().position(|f| f.flag)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded stream of standard normals (Box–Muller over splitmix64).
    struct Normals(u64);
    impl Normals {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let (u, v) = (self.uniform().max(1e-300), self.uniform());
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
        }
    }

    /// A clean score series: a rising mean, correlated noise whose spread
    /// grows along the episode, and a random length.
    fn clean(rng: &mut Normals) -> Vec<f64> {
        let len = 30 + (rng.uniform() * 20.0) as usize;
        let mut e = 0.0;
        (0..len)
            .map(|t| {
                e = 0.7 * e + rng.next();
                1.0 + 0.05 * t as f64 + (0.3 + 0.02 * t as f64) * e
            })
            .collect()
    }

    /// Mean coverage of held-out clean series over 30 calibrations of 100.
    fn coverage(alpha: f64, rule: QuantileRule) -> f64 {
        let mut rng = Normals(7);
        let (runs, per_run) = (30u64, 400usize);
        let mut covered = 0usize;
        for seed in 0..runs {
            let cal: Vec<Vec<f64>> = (0..100).map(|_| clean(&mut rng)).collect();
            let cfg = BandConfig {
                alpha,
                seed,
                rule,
                ..BandConfig::default()
            };
            let band = FunctionalBand::calibrate(&cal, &cfg).unwrap();
            covered += (0..per_run)
                .filter(|_| band.first_crossing(&clean(&mut rng)).is_none())
                .count();
        }
        covered as f64 / (runs as usize * per_run) as f64
    }

    #[test]
    fn held_out_clean_series_stay_under_the_band_at_rate_one_minus_alpha() {
        for alpha in [0.1, 0.05] {
            // ≥ 1 − α up to sampling error (σ ≈ 0.006 for the mean of 30
            // calibrations); not vacuous either.
            let rate = coverage(alpha, QuantileRule::Conformal);
            assert!(rate >= 1.0 - alpha - 0.015, "α {alpha}: coverage {rate}");
            assert!(
                rate <= 1.0 - alpha + 0.04,
                "α {alpha}: coverage {rate}, band too wide"
            );
        }
        // FAIL-Detect's interpolated quantile gives up about 1/n_B (n_B = 70).
        let (c, i) = (
            coverage(0.1, QuantileRule::Conformal),
            coverage(0.1, QuantileRule::Interpolated),
        );
        assert!(i < c && i > c - 0.04, "{i} vs {c}");
    }

    #[test]
    fn a_shifted_series_is_flagged_at_the_shift() {
        let mut rng = Normals(3);
        let cal: Vec<Vec<f64>> = (0..60).map(|_| clean(&mut rng)).collect();
        let band = FunctionalBand::calibrate(&cal, &BandConfig::default()).unwrap();
        let mut s = clean(&mut rng);
        let hit = band.first_crossing(&s);
        for v in &mut s[20..] {
            *v += 50.0;
        }
        let first = band.first_crossing(&s).unwrap();
        assert!(first <= 20 && hit.is_none_or(|h| h >= first), "{first}");
        let f = band.flags(&s);
        assert!(f[first].flag && f[first..].iter().all(|f| f.latched));
        assert!(f[..first].iter().all(|f| !f.latched));
        // past the calibrated length the band keeps its last value
        assert_eq!(band.upper(10_000), band.upper(band.mean.len() - 1));
    }

    #[test]
    fn the_cumulative_mode_covers_clean_series_and_catches_a_drift() {
        let alpha = 0.1;
        let mut rng = Normals(11);
        let cal: Vec<Vec<f64>> = (0..400).map(|_| clean(&mut rng)).collect();
        let c = CumulativeThreshold::calibrate(&cal, alpha, QuantileRule::Conformal).unwrap();
        let n = 2000;
        let under = (0..n)
            .filter(|_| c.first_crossing(&clean(&mut rng)).is_none())
            .count();
        let rate = under as f64 / n as f64;
        assert!(rate >= 1.0 - alpha - 0.02, "coverage {rate}");
        let drift: Vec<f64> = clean(&mut rng).iter().map(|v| v + 3.0).collect();
        assert!(c.first_crossing(&drift).is_some());
    }

    #[test]
    fn bad_calibration_is_named() {
        let ok = vec![vec![1.0, 2.0]; 10];
        let e = FunctionalBand::fit(&ok[..1], &ok, 0.1, QuantileRule::Conformal).unwrap_err();
        assert_eq!(
            e,
            ConformalError::TooFew {
                shape: 1,
                calibration: 10
            }
        );
        let mut bad = ok.clone();
        bad[4] = vec![1.0, f64::NAN];
        let e = FunctionalBand::fit(&ok, &bad, 0.1, QuantileRule::Conformal).unwrap_err();
        assert_eq!(e, ConformalError::NotFinite { series: 4, step: 1 });
        assert!(FunctionalBand::fit(&ok, &ok, 1.5, QuantileRule::Conformal).is_err());
        let cfg = BandConfig {
            shape_fraction: 0.0,
            ..BandConfig::default()
        };
        assert!(FunctionalBand::calibrate(&ok, &cfg).is_err());
    }

    #[test]
    fn quantile_interpolates_like_numpy() {
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!((quantile(&v, 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&v, 0.9) - 3.7).abs() < 1e-12);
        let o = seeded_order(50, 3);
        let mut s = o.clone();
        s.sort();
        assert_eq!(s, (0..50).collect::<Vec<_>>());
        assert_ne!(o, seeded_order(50, 4));
    }
}
