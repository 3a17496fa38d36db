//! The prompt, the state's bins, the normalisation and the tokenizer.

use super::prompt::{PromptTokenizer, Quantiles, pad, prompt, state_bin};
use std::path::{Path, PathBuf};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/pi")
        .join(name)
}

#[test]
fn state_bins_are_numpys_digitize() {
    // np.digitize(x, np.linspace(-1, 1, 257)[:-1]) - 1
    let cases = [
        (-1.0, 0),
        (-1.0001, -1),
        (-7.0, -1),
        (-1.0 + 1.0 / 128.0, 1),
        (-1.0 + 1.0 / 128.0 - 1e-6, 0),
        (0.0, 128),
        (1.0 - 1.0 / 128.0, 255),
        (1.0, 255),
        (3.0, 255),
    ];
    for (x, bin) in cases {
        assert_eq!(state_bin(x), bin, "{x}");
    }
}

#[test]
fn the_prompt_is_pi05s() {
    assert_eq!(
        prompt("  push_the blue\nblock ", &[-1.0, 0.0, 0.999]),
        "Task: push the blue block, State: 0 128 255;\nAction: "
    );
}

#[test]
fn quantiles_normalise_and_come_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("norm_stats.json");
    std::fs::write(
        &path,
        r#"{"norm_stats": {"state": {"mean": [0, 0], "std": [1, 1], "q01": [-2.0, 0.0], "q99": [2.0, 10.0]}}}"#,
    )
    .unwrap();
    let q = Quantiles::from_norm_stats(&path, "state").unwrap();
    let x = [0.0, 10.0, 7.5];
    let n = q.normalise(&x);
    assert!((n[0] - 0.0).abs() < 1e-5 && (n[1] - 1.0).abs() < 1e-5);
    assert_eq!(n[2], 7.5, "a dimension without statistics passes through");
    let back = q.unnormalise(&n);
    assert!(back.iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-5));
    let e = Quantiles::from_norm_stats(&path, "actions").unwrap_err();
    assert!(e.to_string().contains("norm_stats.actions.q01"), "{e}");
    assert_eq!(pad(&[1.0, 2.0], 4), vec![1.0, 2.0, 0.0, 0.0]);
}

#[test]
fn the_tokenizer_gives_pythons_ids_after_bos() {
    let tok = PromptTokenizer::from_file(&fixture("tokenizer.json"), 48).unwrap();
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(fixture("prompts.json")).unwrap()).unwrap();
    assert!(!cases.is_empty());
    for case in cases {
        let text = case["prompt"].as_str().unwrap();
        let want: Vec<i64> = std::iter::once(2)
            .chain(
                case["ids"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_i64().unwrap()),
            )
            .collect();
        let got = tok.encode(text);
        assert_eq!(got.ids.len(), 48);
        let n = want.len().min(48);
        assert_eq!(&got.ids[..n], &want[..n], "{text}");
        assert!(got.ids[n..].iter().all(|&i| i == 0), "padded with 0");
        assert_eq!(got.valid.iter().filter(|v| **v).count(), n);
    }
    let e = PromptTokenizer::from_file(&fixture("missing.json"), 48)
        .err()
        .unwrap();
    assert!(e.to_string().contains("missing.json"), "{e}");
}
