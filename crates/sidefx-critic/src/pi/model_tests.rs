//! π0/π0.5 at test sizes: the parameter count, the file layout against the
//! module, the full-size header, save and reload.

use super::layout::{check_header, pi_tensors};
use super::load::{LoadError, Names, load, save};
use super::model::{PiConfig, PiModel, PiVariant};
use burn::module::Module;
use burn::store::{BurnToPyTorchAdapter, ModuleSnapshot};
use burn::tensor::{Device, Int, Tensor, TensorData};
use std::collections::BTreeMap;
use std::path::Path;

const VARIANTS: [PiVariant; 2] = [PiVariant::Pi05, PiVariant::Pi0];

#[test]
fn the_parameter_count_is_the_models() {
    let device = Device::flex();
    for v in VARIANTS {
        let cfg = PiConfig::test_sizes(v);
        assert_eq!(cfg.num_params(), cfg.init(&device).num_params(), "{v:?}");
    }
}

#[test]
fn full_size_pi05_and_pi0_have_the_published_sizes() {
    // 3.35 billion for π0.5 (the paper's figure, with the critic's few
    // thousand more), 3.24 billion for π0.
    let pi05 = PiConfig::pi05().num_params() as f64;
    let pi0 = PiConfig::pi0().num_params() as f64;
    eprintln!("π0.5 {pi05:.4e}, π0 {pi0:.4e}");
    assert!((3.35e9..3.36e9).contains(&pi05), "{pi05}");
    assert!((3.23e9..3.25e9).contains(&pi0), "{pi0}");
}

/// The module's tensors as the file lays them out, by module path.
fn module_tensors(m: &PiModel) -> BTreeMap<String, Vec<usize>> {
    m.collect(None, Some(Box::new(BurnToPyTorchAdapter)), false)
        .into_iter()
        .map(|t| (t.name.clone(), t.shape.to_vec()))
        .collect()
}

#[test]
fn the_file_layout_is_the_module() {
    let device = Device::flex();
    for v in VARIANTS {
        let cfg = PiConfig::test_sizes(v);
        let names = Names::pi();
        let file: BTreeMap<String, Vec<usize>> = pi_tensors(&cfg)
            .into_iter()
            .filter_map(|t| Some((names.module_path(&t.name, false)?, t.shape)))
            .collect();
        assert_eq!(file, module_tensors(&cfg.init(&device)), "{v:?}");
    }
}

/// A safetensors header (no data) listing `tensors`; returns the bytes
/// their data would take.
fn write_header(path: &Path, tensors: &[(String, &str, Vec<usize>)]) -> usize {
    super::test_files::write_safetensors(path, tensors, false)
}

#[test]
fn the_full_pi05_header_checks_without_data() {
    let cfg = PiConfig::pi05();
    let tensors: Vec<(String, &str, Vec<usize>)> = pi_tensors(&cfg)
        .into_iter()
        .map(|t| (t.name, t.dtype, t.shape))
        .collect();
    assert_eq!(
        tensors.len(),
        812,
        "the published π0.5 file has 812 tensors"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.safetensors");
    let data = write_header(&path, &tensors);
    // The published LeRobot pi05_base file is 7,473,096,344 bytes: its data
    // in this dtype split, plus a header of some tens of kilobytes.
    let header = 7_473_096_344usize
        .checked_sub(data)
        .expect("more data than the file");
    assert!(header < 256 * 1024, "{header} bytes left for the header");
    let report = check_header(&path, &cfg, &Names::pi()).unwrap();
    assert_eq!(report.loaded.len(), 811);
    assert_eq!(
        report.ignored,
        vec!["paligemma_with_expert.gemma_expert.lm_head.weight"]
    );
    assert!(report.initialised.is_empty(), "{}", report.summary());

    // One wrong shape, named.
    let mut bad = tensors.clone();
    let k = "paligemma_with_expert.gemma_expert.model.layers.7.self_attn.k_proj.weight";
    bad.iter_mut().find(|t| t.0 == k).unwrap().2 = vec![512, 1024];
    write_header(&path, &bad);
    let e = check_header(&path, &cfg, &Names::pi()).unwrap_err();
    assert!(
        matches!(e, LoadError::Shape { .. }) && e.to_string().contains(k),
        "{e}"
    );
    // π0's layout is not π0.5's: its norms are plain, its time MLP other.
    let report = check_header(&path, &PiConfig::pi0(), &Names::pi());
    assert!(report.is_err() || !report.unwrap().initialised.is_empty());
}

fn inputs(
    cfg: &PiConfig,
    device: &Device,
) -> (Tensor<4>, Tensor<2, Int>, Tensor<3>, Tensor<1>, Tensor<2>) {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let mut u = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let s = cfg.paligemma.vision.image_size;
    let (b, h, a) = (2, cfg.horizon, cfg.action_dim);
    let images = Tensor::from_data(TensorData::new(u(b * 3 * s * s), [b, 3, s, s]), device);
    let ids = Tensor::from_data(
        TensorData::new(vec![2i64, 5, 9, 14, 3, 0, 2, 7, 7, 1, 0, 0], [b, 6]),
        device,
    );
    let x_t = Tensor::from_data(TensorData::new(u(b * h * a), [b, h, a]), device);
    let t = Tensor::from_data(TensorData::new(vec![0.9f32, 0.3], [b]), device);
    let state = Tensor::from_data(TensorData::new(u(b * a), [b, a]), device);
    (images, ids, x_t, t, state)
}

fn velocity(m: &PiModel, cfg: &PiConfig, device: &Device) -> Vec<f32> {
    let (images, ids, x_t, t, state) = inputs(cfg, device);
    let text_valid = vec![
        vec![true, true, true, true, true, false],
        vec![true, true, true, true, false, false],
    ];
    // The second camera is missing for the second row.
    let cameras = [
        (images.clone(), vec![true, true]),
        (images, vec![true, false]),
    ];
    let prefix = m.embed_prefix(&cameras, ids, &text_valid);
    let state = (cfg.variant == PiVariant::Pi0).then_some(state);
    let v = m.velocity(&prefix, x_t, t, state);
    assert_eq!(v.dims(), [2, cfg.horizon, cfg.action_dim]);
    v.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn a_saved_model_reloads_by_the_hub_names() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    for v in VARIANTS {
        let cfg = PiConfig::test_sizes(v);
        let a = crate::seeding::seeded(&device, 1, || cfg.init(&device));
        let path = dir.path().join(format!("{v:?}.safetensors"));
        save(&a, &path, &Names::pi()).unwrap();
        // Exactly the published layout: the same names and shapes.
        let header = super::load::read_header(&path).unwrap();
        let mut expected: Vec<(String, Vec<usize>)> = pi_tensors(&cfg)
            .into_iter()
            .filter(|t| !t.name.ends_with("gemma_expert.lm_head.weight"))
            .map(|t| (t.name, t.shape))
            .collect();
        expected.sort();
        let written: Vec<(String, Vec<usize>)> =
            header.into_iter().map(|(k, e)| (k, e.shape)).collect();
        assert_eq!(written, expected, "{v:?}");
        let b = crate::seeding::seeded(&device, 2, || cfg.init(&device));
        let (b, report) = load(b, &path, &Names::pi()).unwrap();
        assert!(
            report.initialised.is_empty() && report.ignored.is_empty(),
            "{}",
            report.summary()
        );
        let (va, vb) = (velocity(&a, &cfg, &device), velocity(&b, &cfg, &device));
        assert!(va.iter().all(|x| x.is_finite()));
        assert!(
            va.iter().any(|x| x.abs() > 1e-3),
            "{v:?}: the velocity is ~0"
        );
        assert_eq!(va, vb, "{v:?}");
    }
}

#[test]
fn a_missing_camera_changes_nothing_but_its_rows() {
    // The second row's second camera is masked out: its tokens may hold
    // anything without changing that row's velocity. (π0, as π0.5's
    // zero-initialised adaRMS gates shut the expert's attention at first.)
    let device = Device::flex();
    let cfg = PiConfig::test_sizes(PiVariant::Pi0);
    let m = crate::seeding::seeded(&device, 1, || cfg.init(&device));
    let (images, ids, x_t, t, state) = inputs(&cfg, &device);
    let valid = vec![vec![true; 6], vec![true; 6]];
    let run = |second: Tensor<4>| {
        let cams = [
            (images.clone(), vec![true, true]),
            (second, vec![true, false]),
        ];
        let p = m.embed_prefix(&cams, ids.clone(), &valid);
        m.velocity(&p, x_t.clone(), t.clone(), Some(state.clone()))
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    let (a, b) = (run(images.clone()), run(images.clone().neg()));
    let half = a.len() / 2;
    assert!(
        (0..half).any(|i| (a[i] - b[i]).abs() > 1e-6),
        "the first row sees the camera"
    );
    assert!(
        (half..a.len()).all(|i| (a[i] - b[i]).abs() < 1e-6),
        "the second row must not"
    );
}
