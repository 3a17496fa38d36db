//! Parity with `transformers` on the golden fixture (see
//! `fixtures/pi/make_golden.py`), and the loader's reports and errors.

use super::gemma::Gemma;
use super::load::{LoadError, Names, load, read_header};
use super::paligemma::{PaliGemma, PaliGemmaConfig};
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use std::path::{Path, PathBuf};

/// `transformers` and burn compute in f32 with sums in other orders.
const PARITY_TOL: f32 = 1e-4;

fn golden() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/pi/golden.safetensors")
}

/// One tensor of the golden file, as f32 (F32) or i64 (I64) values; the
/// file is read once.
fn read<T: le::FromLe>(name: &str) -> (Vec<T>, Vec<usize>) {
    type Golden = (
        std::collections::BTreeMap<String, super::load::HeaderEntry>,
        Vec<u8>,
    );
    static GOLDEN: std::sync::OnceLock<Golden> = std::sync::OnceLock::new();
    let (header, bytes) = GOLDEN.get_or_init(|| {
        (
            read_header(&golden()).unwrap(),
            std::fs::read(golden()).unwrap(),
        )
    });
    let e = &header[name];
    let start = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let data = &bytes[start + e.offsets.0..start + e.offsets.1];
    (T::from_le(data), e.shape.clone())
}

mod le {
    pub trait FromLe: Sized {
        fn from_le(b: &[u8]) -> Vec<Self>;
    }
    impl FromLe for f32 {
        fn from_le(b: &[u8]) -> Vec<f32> {
            b.chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect()
        }
    }
    impl FromLe for i64 {
        fn from_le(b: &[u8]) -> Vec<i64> {
            b.chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                .collect()
        }
    }
}

fn float<const D: usize>(name: &str, device: &Device) -> Tensor<D> {
    let (v, shape) = read::<f32>(name);
    Tensor::from_data(TensorData::new(v, shape), device)
}

fn int<const D: usize>(name: &str, device: &Device) -> Tensor<D, Int> {
    let (v, shape) = read::<i64>(name);
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// Largest difference over the largest golden value.
fn relative<const D: usize>(ours: Tensor<D>, golden: Tensor<D>) -> f32 {
    assert_eq!(ours.dims(), golden.dims());
    let (a, b) = (
        ours.into_data().try_to_vec::<f32>().unwrap(),
        golden.into_data().try_to_vec::<f32>().unwrap(),
    );
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(scale > 0.1, "the golden tensor is ~0");
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
        / scale
}

fn loaded(device: &Device) -> PaliGemma {
    let fresh = PaliGemmaConfig::test_sizes().init(device);
    let (model, report) = load(fresh, &golden(), &Names::paligemma_in_pi()).unwrap();
    assert!(report.initialised.is_empty(), "{}", report.summary());
    model
}

fn causal(b: usize, n: usize, device: &Device) -> Tensor<3, Bool> {
    let allowed: Vec<bool> = (0..b * n * n).map(|i| (i % n) > (i / n) % n).collect();
    Tensor::from_data(TensorData::new(allowed, [b, n, n]), device)
}

#[test]
fn the_loader_reads_every_tensor_of_the_hub_layout() {
    let device = Device::flex();
    let fresh = PaliGemmaConfig::test_sizes().init(&device);
    let (_, report) = load(fresh, &golden(), &Names::paligemma_in_pi()).unwrap();
    let header = read_header(&golden()).unwrap();
    let weights: Vec<&String> = header
        .keys()
        .filter(|k| !k.starts_with("golden."))
        .collect();
    assert_eq!(report.loaded.len(), weights.len(), "{}", report.summary());
    // The tied output layer is the embedding; the fixture's inputs and
    // outputs are the file's only unused tensors.
    assert!(
        report
            .loaded
            .iter()
            .any(|k| k.ends_with("paligemma.lm_head.weight"))
    );
    assert!(report.ignored.iter().all(|k| k.starts_with("golden.")));
    assert_eq!(report.ignored.len(), header.len() - weights.len());
    assert!(report.initialised.is_empty());
}

#[test]
fn siglip_and_the_projector_match_transformers() {
    let device = Device::flex();
    let model = loaded(&device);
    let tokens = model.vision.forward(float("golden.pixels", &device));
    let d = relative(tokens.clone(), float("golden.image_tokens", &device));
    eprintln!("SigLIP vs transformers: {d:.2e}");
    assert!(d < PARITY_TOL, "{d}");
    let projected = model.projector.forward(tokens);
    let d = relative(projected, float("golden.projected", &device));
    assert!(d < PARITY_TOL, "projector: {d}");
}

#[test]
fn gemma_matches_transformers_at_any_positions() {
    let device = Device::flex();
    let model = loaded(&device);
    let gemma: &Gemma = &model.language;
    let ids = int::<2>("golden.ids", &device);
    let [b, n] = ids.dims();
    let x = gemma.embed(ids);
    let from_zero = Tensor::<1, Int>::arange(0..n as i64, &device)
        .unsqueeze_dim::<2>(0)
        .repeat_dim(0, b);
    let out = gemma.forward(x.clone(), from_zero, Some(causal(b, n, &device)), None);
    let d = relative(out, float("golden.text_hidden", &device));
    eprintln!("Gemma vs transformers: {d:.2e}");
    assert!(d < PARITY_TOL, "{d}");
    let shifted = int::<2>("golden.positions", &device);
    let out = gemma.forward(x, shifted, Some(causal(b, n, &device)), None);
    let d = relative(out, float("golden.text_hidden_shifted", &device));
    assert!(d < PARITY_TOL, "shifted positions: {d}");
}

fn write_file(path: &Path, tensors: &[(String, &str, Vec<usize>)]) {
    super::test_files::write_safetensors(path, tensors, true);
}

/// The fixture's weights with one change.
fn variant(dir: &Path, change: impl Fn(&str, &mut &str, &mut Vec<usize>) -> bool) -> PathBuf {
    let header = read_header(&golden()).unwrap();
    let tensors: Vec<(String, &str, Vec<usize>)> = header
        .iter()
        .filter(|(k, _)| !k.starts_with("golden."))
        .filter_map(|(k, e)| {
            let (mut dtype, mut shape) = ("F32", e.shape.clone());
            change(k, &mut dtype, &mut shape).then(|| (k.clone(), dtype, shape))
        })
        .collect();
    let path = dir.join("variant.safetensors");
    write_file(&path, &tensors);
    path
}

const Q: &str =
    "paligemma_with_expert.paligemma.model.language_model.layers.1.self_attn.q_proj.weight";

#[test]
fn a_wrong_shape_names_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = variant(dir.path(), |k, _, shape| {
        if k == Q {
            shape[0] = 24;
        }
        true
    });
    let fresh = PaliGemmaConfig::test_sizes().init(&Device::flex());
    match load(fresh, &path, &Names::paligemma_in_pi()) {
        Err(e @ LoadError::Shape { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains(Q) && msg.contains("[24, 32]") && msg.contains("[32, 32]"),
                "{msg}"
            );
        }
        other => panic!("{:?}", other.map(|(_, r)| r)),
    }
}

#[test]
fn an_unknown_dtype_names_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = variant(dir.path(), |k, dtype, _| {
        if k == Q {
            *dtype = "F8_E4M3";
        }
        true
    });
    let fresh = PaliGemmaConfig::test_sizes().init(&Device::flex());
    let e = load(fresh, &path, &Names::paligemma_in_pi())
        .map(|_| ())
        .unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, LoadError::DType { .. }) && msg.contains(Q) && msg.contains("F8_E4M3"),
        "{msg}"
    );
}

#[test]
fn a_missing_tensor_is_reported_as_initialised() {
    let dir = tempfile::tempdir().unwrap();
    let path = variant(dir.path(), |k, _, _| k != Q);
    let fresh = PaliGemmaConfig::test_sizes().init(&Device::flex());
    let (_, report) = load(fresh, &path, &Names::paligemma_in_pi()).unwrap();
    assert_eq!(
        report.initialised,
        vec!["language.layers.1.self_attn.q_proj.weight".to_string()],
        "{}",
        report.summary()
    );
}

#[test]
fn lerobot_prefix_and_a_stored_embedding_load_too() {
    // LeRobot's own saves prefix every name with `model.`; some files carry
    // `embed_tokens` as well as the tied `lm_head`, and then the embedding
    // is read and `lm_head` is unused.
    let dir = tempfile::tempdir().unwrap();
    let header = read_header(&golden()).unwrap();
    let mut tensors: Vec<(String, &str, Vec<usize>)> = header
        .iter()
        .filter(|(k, _)| !k.starts_with("golden."))
        .map(|(k, e)| (format!("model.{k}"), "F32", e.shape.clone()))
        .collect();
    tensors.push((
        "model.paligemma_with_expert.paligemma.model.language_model.embed_tokens.weight".into(),
        "F32",
        vec![99, 32],
    ));
    let path = dir.path().join("prefixed.safetensors");
    write_file(&path, &tensors);
    let fresh = PaliGemmaConfig::test_sizes().init(&Device::flex());
    let (_, report) = load(fresh, &path, &Names::paligemma_in_pi()).unwrap();
    assert!(report.initialised.is_empty(), "{}", report.summary());
    assert_eq!(
        report.ignored,
        vec!["model.paligemma_with_expert.paligemma.lm_head.weight"]
    );
    assert_eq!(report.loaded.len(), tensors.len() - 1);
}

fn random<const D: usize>(shape: [usize; D], seed: u64, device: &Device) -> Tensor<D> {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let n = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// Largest absolute difference.
fn worst<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
    (a - b).abs().max().into_scalar::<f32>()
}

/// The joint pass against one Gemma pass over the concatenated tokens,
/// when the expert is the language model itself in another guise.
fn joint_equals_one_pass(expert: &Gemma, lm: &Gemma, cond: Option<&Tensor<2>>, device: &Device) {
    let (b, p, s, w) = (2, 5, 4, 32);
    let prefix = random([b, p, w], 1, device);
    let suffix = random([b, s, w], 2, device);
    let positions = Tensor::<1, Int>::arange(0..(p + s) as i64, device)
        .unsqueeze_dim::<2>(0)
        .repeat_dim(0, b);
    // π0.5's mask: the prefix sees itself, the suffix sees everything.
    let n = p + s;
    let blocked: Vec<bool> = (0..b * n * n)
        .map(|i| (i / n) % n < p && i % n >= p)
        .collect();
    let blocked = Tensor::<3, Bool>::from_data(TensorData::new(blocked, [b, n, n]), device);
    let (jp, js) = super::joint::joint(
        lm,
        expert,
        prefix.clone(),
        suffix.clone(),
        positions.clone(),
        Some(blocked.clone()),
        cond,
    );
    let one = lm.forward(
        Tensor::cat(vec![prefix, suffix], 1),
        positions,
        Some(blocked),
        None,
    );
    let d = worst(Tensor::cat(vec![jp, js], 1), one.clone());
    assert!(one.abs().max().into_scalar::<f32>() > 0.1);
    assert!(d < 1e-5, "joint vs one pass: {d}");
}

fn tiny_gemma(device: &Device) -> Gemma {
    let mut g = super::gemma::GemmaConfig::new(32, 2, 4, 1, 8, 37).init(device);
    // Norm weights away from their zero start, so a norm read from the
    // wrong stream shows.
    for (i, l) in g.layers.iter_mut().enumerate() {
        for (j, norm) in [&mut l.input_layernorm, &mut l.post_attention_layernorm]
            .into_iter()
            .enumerate()
        {
            norm.weight = Some(burn::module::Param::from_tensor(
                random([32], 10 + 2 * i as u64 + j as u64, device) * 0.3,
            ));
        }
    }
    g
}

#[test]
fn the_joint_pass_of_one_weight_set_is_one_gemma_pass() {
    let device = Device::flex();
    let lm = tiny_gemma(&device);
    joint_equals_one_pass(&lm.clone(), &lm, None, &device);
}

#[test]
fn an_adaptive_expert_at_unit_modulation_is_the_plain_one() {
    // Zero norm weights scale by 1 like adaRMS at scale 0, shift 0; a gate
    // of 1 is the plain residual. Any conditioning gives that when the
    // modulation's weights are zero and its bias is (0, 0, 1).
    let device = Device::flex();
    let mut lm = super::gemma::GemmaConfig::new(32, 2, 4, 1, 8, 37).init(&device);
    let dense = || {
        let bias: Vec<f32> = (0..96).map(|i| (i >= 64) as u8 as f32).collect();
        burn::nn::Linear {
            weight: burn::module::Param::from_tensor(Tensor::zeros([32, 96], &device)),
            bias: Some(burn::module::Param::from_tensor(Tensor::from_data(
                TensorData::new(bias, [96]),
                &device,
            ))),
        }
    };
    let mut expert = lm.clone();
    for l in &mut expert.layers {
        l.input_layernorm = l.input_layernorm.clone().into_adaptive(dense());
        l.post_attention_layernorm = l.post_attention_layernorm.clone().into_adaptive(dense());
    }
    expert.norm = expert.norm.clone().into_adaptive(dense());
    lm.embed_tokens = None;
    let cond = random([2, 32], 3, &device);
    joint_equals_one_pass(&expert, &lm, Some(&cond), &device);
}
