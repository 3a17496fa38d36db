//! Two methods judged on the same episodes, compared episode by episode:
//! the MCC difference with the interval of resampling the *episodes* both
//! were scored on, so the spread the episodes share cancels. Two unpaired
//! intervals of ±0.12 on 40 episodes hide differences a paired one shows.

use crate::ReportError;
use serde::{Deserialize, Serialize};
use sidefx_core::metrics::{Bootstrap, ConfusionMatrix, PairedChange};
use sidefx_critic::eval::EpisodeConfusion;
use std::path::{Path, PathBuf};

/// What `sidefx compare` reports.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalComparison {
    pub base: ComparedEval,
    pub treated: ComparedEval,
    /// `treated − base`, with its paired bootstrap interval.
    pub mcc_difference: PairedChange,
}

/// One side: where its evaluation came from and its pooled MCC.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ComparedEval {
    pub eval: PathBuf,
    pub run: PathBuf,
    pub dataset: PathBuf,
    pub mcc: f64,
}

/// The part of an `eval.json` a comparison reads.
#[derive(Deserialize)]
struct EvalFile {
    run: PathBuf,
    dataset: PathBuf,
    stride: usize,
    per_episode: Option<Vec<EpisodeConfusion>>,
}

/// `eval.json` itself, or the folder (a run) that holds one.
fn eval_json(path: &Path) -> PathBuf {
    if path.is_dir() {
        path.join("eval.json")
    } else {
        path.to_path_buf()
    }
}

fn read(path: &Path) -> Result<(PathBuf, EvalFile, Vec<EpisodeConfusion>), ReportError> {
    let file = eval_json(path);
    let bytes = std::fs::read(&file).map_err(ReportError::io(&file))?;
    let invalid = |problem: String| ReportError::Invalid {
        path: file.clone(),
        problem,
    };
    let mut eval: EvalFile = serde_json::from_slice(&bytes).map_err(|e| invalid(e.to_string()))?;
    let per_episode = eval.per_episode.take().ok_or_else(|| {
        invalid("no per_episode counts (written before they were): run sidefx eval again".into())
    })?;
    Ok((file, eval, per_episode))
}

/// Compares two evaluations of the same episodes at the same stride.
/// Refused, naming both files, when their episodes or their chunks differ
/// (another split, dataset or stride), since pairs must be the same scenes.
pub fn compare_evals(
    base: &Path,
    treated: &Path,
    bootstrap: Bootstrap,
) -> Result<EvalComparison, ReportError> {
    let (base_file, base_eval, b) = read(base)?;
    let (treated_file, treated_eval, t) = read(treated)?;
    let mismatch = |problem: String| ReportError::Invalid {
        path: treated_file.clone(),
        problem: format!("not comparable with {}: {problem}", base_file.display()),
    };
    if base_eval.stride != treated_eval.stride {
        return Err(mismatch(format!(
            "stride {} against {}",
            treated_eval.stride, base_eval.stride
        )));
    }
    let ids = |v: &[EpisodeConfusion]| v.iter().map(|e| e.episode).collect::<Vec<_>>();
    if ids(&b) != ids(&t) {
        return Err(mismatch(format!(
            "episodes {:?} against {:?}",
            ids(&t),
            ids(&b)
        )));
    }
    let total = |m: &ConfusionMatrix| m.tp + m.fp + m.tn + m.fn_;
    if let Some((x, y)) = b
        .iter()
        .zip(&t)
        .find(|(x, y)| total(&x.confusion) != total(&y.confusion))
    {
        return Err(mismatch(format!(
            "episode {} has {} chunks against {} (another dataset?)",
            x.episode,
            total(&y.confusion),
            total(&x.confusion)
        )));
    }
    let counts = |v: &[EpisodeConfusion]| v.iter().map(|e| e.confusion).collect::<Vec<_>>();
    let (bc, tc) = (counts(&b), counts(&t));
    let mcc_difference = bootstrap.paired_mcc_difference(&bc, &tc).ok_or_else(|| {
        mismatch(format!(
            "{} episode(s): a paired interval needs at least two",
            bc.len()
        ))
    })?;
    let pooled = |v: &[ConfusionMatrix]| v.iter().sum::<ConfusionMatrix>().mcc();
    Ok(EvalComparison {
        base: ComparedEval {
            eval: base_file,
            run: base_eval.run,
            dataset: base_eval.dataset,
            mcc: pooled(&bc),
        },
        treated: ComparedEval {
            eval: treated_file,
            run: treated_eval.run,
            dataset: treated_eval.dataset,
            mcc: pooled(&tc),
        },
        mcc_difference,
    })
}

impl std::fmt::Display for EvalComparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let d = &self.mcc_difference;
        writeln!(
            f,
            "held-out MCC on the same {} episodes: base {:.3} ({}), treated {:.3} ({})",
            d.units,
            self.base.mcc,
            self.base.run.display(),
            self.treated.mcc,
            self.treated.run.display()
        )?;
        write!(
            f,
            "treated − base: {:+.3} ({:.0} % paired bootstrap interval {:+.3} to {:+.3}, {} resamples of the episodes)",
            d.estimate,
            100.0 * d.bootstrap.level,
            d.interval.low,
            d.interval.high,
            d.bootstrap.resamples
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_eval(dir: &Path, name: &str, stride: usize, eps: &[(u64, u64, u64)]) -> PathBuf {
        let per_episode: Vec<serde_json::Value> = eps
            .iter()
            .map(|&(episode, tp, fn_)| {
                serde_json::json!({"episode": episode, "tp": tp, "fp": 1, "tn": 20, "fn": fn_})
            })
            .collect();
        let json = serde_json::json!({
            "run": format!("{name}/critic.sfxc"), "dataset": "data", "stride": stride,
            "head": "flow", "per_episode": per_episode,
        });
        let path = dir.join(format!("{name}.json"));
        std::fs::write(&path, serde_json::to_vec(&json).unwrap()).unwrap();
        path
    }

    #[test]
    fn two_evaluations_of_the_same_episodes_compare_in_pairs() {
        let dir = tempfile::tempdir().unwrap();
        let eps = |caught: &dyn Fn(u64) -> u64| -> Vec<(u64, u64, u64)> {
            (0..12).map(|e| (e * 3, caught(e), 6 - caught(e))).collect()
        };
        let base = write_eval(dir.path(), "a", 5, &eps(&|_| 2));
        let better = write_eval(dir.path(), "b", 5, &eps(&|e| 3 + e % 3));
        let c = compare_evals(&base, &better, Bootstrap::default()).unwrap();
        assert_eq!(c.mcc_difference.units, 12);
        assert!(c.treated.mcc > c.base.mcc);
        let d = c.mcc_difference;
        assert!((d.estimate - (c.treated.mcc - c.base.mcc)).abs() < 1e-12);
        assert!(d.interval.low > 0.0, "every episode improved: {d:?}");
        assert_eq!(c.base.run, PathBuf::from("a/critic.sfxc"));
        let text = c.to_string();
        assert!(
            text.contains("same 12 episodes") && text.contains("paired"),
            "{text}"
        );
        // The other way round: the same difference, negated.
        let back = compare_evals(&better, &base, Bootstrap::default()).unwrap();
        assert!((back.mcc_difference.estimate + d.estimate).abs() < 1e-12);
    }

    #[test]
    fn evaluations_of_other_episodes_or_chunks_are_refused_naming_both() {
        let dir = tempfile::tempdir().unwrap();
        let eps: Vec<(u64, u64, u64)> = (0..5).map(|e| (e, 2, 3)).collect();
        let base = write_eval(dir.path(), "a", 5, &eps);
        let stride = write_eval(dir.path(), "s", 10, &eps);
        let err = compare_evals(&base, &stride, Bootstrap::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("s.json") && err.contains("a.json"), "{err}");
        assert!(err.contains("stride 10 against 5"), "{err}");
        let other: Vec<(u64, u64, u64)> = (1..6).map(|e| (e, 2, 3)).collect();
        let other = write_eval(dir.path(), "o", 5, &other);
        let err = compare_evals(&base, &other, Bootstrap::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("episodes [1, 2, 3, 4, 5] against [0, 1, 2, 3, 4]"),
            "{err}"
        );
        let mut longer = eps.clone();
        longer[2].2 = 9;
        let longer = write_eval(dir.path(), "l", 5, &longer);
        let err = compare_evals(&base, &longer, Bootstrap::default())
            .unwrap_err()
            .to_string();
        assert!(err.contains("episode 2 has 32 chunks against 26"), "{err}");
        // An eval.json from before the counts were written says what to do.
        let old = dir.path().join("old.json");
        std::fs::write(&old, br#"{"run": "r", "dataset": "d", "stride": 5}"#).unwrap();
        let err = compare_evals(&old, &base, Bootstrap::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("old.json") && err.contains("run sidefx eval again"),
            "{err}"
        );
        let missing = dir.path().join("none");
        let err = compare_evals(&base, &missing, Bootstrap::default()).unwrap_err();
        assert!(err.to_string().contains("none"), "{err}");
    }
}
