//! Quantile normalisation of state and action (π0.5's convention): each
//! dimension's 1st and 99th percentiles over the training episodes map to
//! −1 and 1. Stored with a checkpoint so inference normalises the same way.

use serde::{Deserialize, Serialize};

/// Keeps a constant dimension from dividing by zero.
const MIN_RANGE: f32 = 1e-6;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantileNorm {
    pub q01: Vec<f32>,
    pub q99: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NormError {
    #[error("no rows to fit on")]
    Empty,
    #[error("row {row} has {got} values, the first has {want}")]
    Width { row: usize, got: usize, want: usize },
    #[error("row {row}, dimension {dim}: {value} is not finite")]
    NotFinite { row: usize, dim: usize, value: f32 },
}

/// The `q`-quantile of sorted values, interpolating linearly between
/// neighbours (numpy's default).
fn quantile(sorted: &[f32], q: f64) -> f32 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let w = (pos - lo as f64) as f32;
    sorted[lo] * (1.0 - w) + sorted[hi] * w
}

impl QuantileNorm {
    /// Exact 1st and 99th percentiles of every dimension of `rows`.
    pub fn fit<R: AsRef<[f32]>>(rows: &[R]) -> Result<QuantileNorm, NormError> {
        let width = rows.first().ok_or(NormError::Empty)?.as_ref().len();
        let mut columns = vec![Vec::with_capacity(rows.len()); width];
        for (row, r) in rows.iter().enumerate() {
            let r = r.as_ref();
            if r.len() != width {
                return Err(NormError::Width {
                    row,
                    got: r.len(),
                    want: width,
                });
            }
            for (dim, &value) in r.iter().enumerate() {
                if !value.is_finite() {
                    return Err(NormError::NotFinite { row, dim, value });
                }
                columns[dim].push(value);
            }
        }
        let mut q01 = Vec::with_capacity(width);
        let mut q99 = Vec::with_capacity(width);
        for mut c in columns {
            c.sort_by(f32::total_cmp);
            let (lo, hi) = (quantile(&c, 0.01), quantile(&c, 0.99));
            // A flag set in under 1 % of rows has equal percentiles, and its
            // rare value would land at ±10⁶: map its extremes instead.
            let (first, last) = (c[0], c[c.len() - 1]);
            if hi - lo < MIN_RANGE && last - first >= MIN_RANGE {
                q01.push(first);
                q99.push(last);
            } else {
                q01.push(lo);
                q99.push(hi);
            }
        }
        Ok(QuantileNorm { q01, q99 })
    }

    pub fn dims(&self) -> usize {
        self.q01.len()
    }

    /// Normalises one row in place.
    pub fn apply(&self, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            let range = (self.q99[i] - self.q01[i]).max(MIN_RANGE);
            *v = (*v - self.q01[i]) / range * 2.0 - 1.0;
        }
    }

    /// Undoes [`QuantileNorm::apply`].
    pub fn invert(&self, x: &mut [f32]) {
        for (i, v) in x.iter_mut().enumerate() {
            let range = (self.q99[i] - self.q01[i]).max(MIN_RANGE);
            *v = (*v + 1.0) * 0.5 * range + self.q01[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_map_to_minus_one_and_one() {
        // dimension 0: 0..=100, dimension 1: constant
        let rows: Vec<[f32; 2]> = (0..=100).map(|i| [i as f32, 5.0]).collect();
        let n = QuantileNorm::fit(&rows).unwrap();
        assert_eq!(n.q01, vec![1.0, 5.0]);
        assert_eq!(n.q99, vec![99.0, 5.0]);
        let mut lo = [1.0, 5.0];
        n.apply(&mut lo);
        assert_eq!(lo, [-1.0, -1.0]);
        let mut mid = [50.0, 5.0];
        n.apply(&mut mid);
        assert!((mid[0] - 0.0).abs() < 1e-6 && mid[1].is_finite());
        let mut x = [123.0, 7.0];
        let orig = x;
        n.apply(&mut x);
        n.invert(&mut x);
        assert!((x[0] - orig[0]).abs() < 1e-3 && (x[1] - orig[1]).abs() < 1e-3);
    }

    #[test]
    fn a_rare_flag_maps_its_extremes_not_a_million() {
        // set in 1 row of 200: both percentiles are 0
        let rows: Vec<[f32; 1]> = (0..200).map(|i| [(i == 7) as u8 as f32]).collect();
        let n = QuantileNorm::fit(&rows).unwrap();
        let mut on = [1.0];
        n.apply(&mut on);
        assert_eq!(on, [1.0]);
        let mut off = [0.0];
        n.apply(&mut off);
        assert_eq!(off, [-1.0]);
    }

    #[test]
    fn interpolates_like_numpy() {
        // numpy.quantile([0, 10, 20, 30], 0.01) = 0.3
        let rows: Vec<[f32; 1]> = [0.0, 10.0, 20.0, 30.0].map(|v| [v]).to_vec();
        let n = QuantileNorm::fit(&rows).unwrap();
        assert!((n.q01[0] - 0.3).abs() < 1e-5);
        assert!((n.q99[0] - 29.7).abs() < 1e-5);
    }

    #[test]
    fn bad_rows_are_named() {
        let empty: Vec<Vec<f32>> = vec![];
        assert_eq!(QuantileNorm::fit(&empty), Err(NormError::Empty));
        let ragged = vec![vec![1.0, 2.0], vec![1.0]];
        assert_eq!(
            QuantileNorm::fit(&ragged),
            Err(NormError::Width {
                row: 1,
                got: 1,
                want: 2
            })
        );
        let nan = vec![vec![1.0, 2.0], vec![1.0, f32::NAN]];
        assert!(matches!(
            QuantileNorm::fit(&nan),
            Err(NormError::NotFinite { row: 1, dim: 1, .. })
        ));
    }

    #[test]
    fn survives_a_json_round_trip() {
        let n = QuantileNorm {
            q01: vec![-0.5, 0.25],
            q99: vec![1.5, 3.0],
        };
        let back: QuantileNorm = serde_json::from_str(&serde_json::to_string(&n).unwrap()).unwrap();
        assert_eq!(back, n);
    }
}
