//! The critic on the π backbone at test sizes: the cached prefix against
//! the joint pass, its parameter count, training steps, action
//! conditioning, the candidates' batch, loading a published-layout file
//! into it and saving and reloading it.

use super::critic::{PiCritic, PiCriticConfig, PiInput};
use super::load::{Names, load, save};
use super::model::{PiConfig, PiModel, PiVariant};
use crate::model::HeadKind;
use crate::optim::{OptimConfig, Trainer};
use burn::module::Module;
use burn::nn::LinearConfig;
use burn::tensor::{Device, Int, Tensor, TensorData};
use rand::{RngExt, SeedableRng};

const VARIANTS: [PiVariant; 2] = [PiVariant::Pi05, PiVariant::Pi0];

fn config(v: PiVariant, head: HeadKind) -> PiCriticConfig {
    PiCriticConfig::new(PiConfig::test_sizes(v), head)
}

/// π0.5's adaRMS modulations start at zero, which shuts every residual
/// branch of the expert; random ones open them, as training does.
fn open_gates(mut m: PiModel, device: &Device) -> PiModel {
    let w = m.expert.layers[0].self_attn.o_proj.weight.val().dims()[1];
    let dense = || Some(LinearConfig::new(w, 3 * w).init(device));
    for l in m.expert.layers.iter_mut() {
        if l.input_layernorm.dense.is_some() {
            l.input_layernorm.dense = dense();
            l.post_attention_layernorm.dense = dense();
        }
    }
    if m.expert.norm.dense.is_some() {
        m.expert.norm.dense = dense();
    }
    m
}

fn critic(cfg: &PiCriticConfig, seed: u64, device: &Device) -> PiCritic {
    crate::seeding::seeded(device, seed, || {
        cfg.wrap(open_gates(cfg.pi.init(device), device), device)
    })
}

/// Two rows: the second misses its second camera and has a shorter prompt.
fn input(cfg: &PiCriticConfig, seed: u64, device: &Device) -> PiInput {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut u = |n: usize| -> Vec<f32> { (0..n).map(|_| rng.random_range(-1.0..1.0)).collect() };
    let s = cfg.pi.paligemma.vision.image_size;
    let (b, h, a) = (2, cfg.pi.horizon, cfg.pi.action_dim);
    let image = |v: Vec<f32>| Tensor::from_data(TensorData::new(v, [b, 3, s, s]), device);
    let cameras = vec![
        (image(u(b * 3 * s * s)), vec![true, true]),
        (image(u(b * 3 * s * s)), vec![true, false]),
    ];
    let ids = Tensor::<2, Int>::from_data(
        TensorData::new(vec![2i64, 5, 9, 14, 3, 0, 2, 7, 7, 1, 0, 0], [b, 6]),
        device,
    );
    let id_valid = vec![
        vec![true, true, true, true, true, false],
        vec![true, true, true, true, false, false],
    ];
    PiInput {
        cameras,
        ids,
        id_valid,
        state: Tensor::from_data(TensorData::new(u(b * a), [b, a]), device),
        actions: Tensor::from_data(TensorData::new(u(b * h * a), [b, h, a]), device),
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn flow_point(b: usize, h: usize, device: &Device) -> (Tensor<2>, Tensor<1>) {
    let x: Vec<f32> = (0..b * h)
        .map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0)
        .collect();
    (
        Tensor::from_data(TensorData::new(x, [b, h]), device),
        Tensor::from_data(TensorData::new(vec![0.8f32, 0.35], [b]), device),
    )
}

#[test]
fn the_cached_prefix_gives_the_joint_pass() {
    let device = Device::flex();
    for v in VARIANTS {
        for suffix_actions in [false, true] {
            let cfg = config(v, HeadKind::Flow).with_suffix_actions(suffix_actions);
            let c = critic(&cfg, 3, &device);
            let x = input(&cfg, 5, &device);
            let (x_t, t) = flow_point(2, cfg.pi.horizon, &device);
            let cached = values(c.velocity(&c.encode(&x), x_t.clone(), t.clone()));
            let joint = values(c.velocity_uncached(&x, x_t, t));
            assert!(cached.iter().any(|x| x.abs() > 1e-3), "{v:?}: ~0");
            let d = max_diff(&cached, &joint);
            assert!(d < 1e-5, "{v:?} suffix actions {suffix_actions}: {d}");
        }
    }
}

#[test]
fn the_critic_adds_few_parameters() {
    let device = Device::flex();
    for v in VARIANTS {
        for conditioned in [true, false] {
            let cfg = config(v, HeadKind::Flow).with_action_conditioning(conditioned);
            let c = cfg.init(&device);
            assert_eq!(cfg.num_params(), c.num_params(), "{v:?} {conditioned}");
            assert_eq!(
                cfg.new_params(),
                c.num_params() - cfg.pi.init(&device).num_params()
            );
        }
    }
    // Full size: the chunk projection into Gemma's 2048 wide prefix,
    // the score's projections into and out of the 1024 wide expert.
    let full = PiCriticConfig::new(PiConfig::pi05(), HeadKind::Flow);
    assert_eq!(
        full.new_params(),
        (32 * 2048 + 2048) + (1024 + 1024) + (1024 + 1)
    );
    let total = full.num_params() as f64;
    eprintln!("π0.5 critic: {total:.4e}, {} new", full.new_params());
    assert!((3.35e9..3.36e9).contains(&total), "{total}");
}

#[test]
fn the_chunk_reaches_the_scores_only_when_conditioned() {
    let device = Device::flex();
    for conditioned in [true, false] {
        let cfg = config(PiVariant::Pi05, HeadKind::Flow).with_action_conditioning(conditioned);
        let c = critic(&cfg, 3, &device);
        let x = input(&cfg, 5, &device);
        let y = PiInput {
            actions: x.actions.clone().neg(),
            ..x.clone()
        };
        let noise = flow_point(2, cfg.pi.horizon, &device).0;
        let (a, b) = (
            values(c.scores(&x, noise.clone())),
            values(c.scores(&y, noise)),
        );
        let d = max_diff(&a, &b);
        if conditioned {
            assert!(d > 1e-4, "the chunk must change the scores: {d}");
        } else {
            assert_eq!(d, 0.0, "a scene-only critic never sees the chunk");
        }
    }
}

#[test]
fn candidates_score_as_their_own_batch() {
    let device = Device::flex();
    for (v, head) in [
        (PiVariant::Pi05, HeadKind::Flow),
        (PiVariant::Pi0, HeadKind::Bce),
    ] {
        for conditioned in [true, false] {
            let cfg = config(v, head).with_action_conditioning(conditioned);
            let c = critic(&cfg, 3, &device);
            let x = input(&cfg, 5, &device);
            // The first row as the observation, three chunks as candidates.
            let obs = PiInput {
                cameras: x
                    .cameras
                    .iter()
                    .map(|(im, p)| (im.clone().narrow(0, 0, 1), vec![p[0]]))
                    .collect(),
                ids: x.ids.clone().narrow(0, 0, 1),
                id_valid: vec![x.id_valid[0].clone()],
                state: x.state.clone().narrow(0, 0, 1),
                actions: x.actions.clone().narrow(0, 0, 1),
            };
            let k = 3;
            let cands = Tensor::cat(
                vec![
                    x.actions.clone().narrow(0, 0, 1),
                    x.actions.clone().narrow(0, 1, 1),
                    x.actions.clone().narrow(0, 0, 1) * 0.5,
                ],
                0,
            );
            let h = cfg.pi.horizon;
            let noise: Vec<f32> = (0..k * h).map(|i| ((i % 5) as f32 - 2.0) / 2.0).collect();
            let noise = Tensor::<2>::from_data(TensorData::new(noise, [k, h]), &device);
            let got = values(c.score_candidates(&obs, cands.clone(), noise.clone()));
            let batch = PiInput {
                actions: cands,
                ..obs.repeat_rows(k)
            };
            let want = values(c.scores(&batch, noise));
            assert!(max_diff(&got, &want) < 1e-5, "{v:?} {head:?} {conditioned}");
            assert!(got.iter().all(|s| (0.0..=1.0).contains(s)));
        }
    }
}

#[test]
fn training_steps_lower_the_loss() {
    let ad = Device::flex().autodiff();
    for (v, head, bf16) in [
        (PiVariant::Pi05, HeadKind::Flow, false),
        (PiVariant::Pi0, HeadKind::Bce, false),
        (PiVariant::Pi05, HeadKind::Flow, true),
    ] {
        let cfg = config(v, head);
        let mut c = critic(&cfg, 3, &ad);
        if bf16 {
            c = c.into_bf16();
        }
        let x = input(&cfg, 5, &ad);
        let h = cfg.pi.horizon;
        let y: Vec<f32> = (0..2 * h).map(|i| (i % 3 == 0) as u8 as f32).collect();
        let y = Tensor::<2>::from_data(TensorData::new(y, [2, h]), &ad);
        let mask = Tensor::<2>::ones([2, h], &ad);
        let (noise, t) = flow_point(2, h, &ad);
        let loss_of =
            |c: &PiCritic| c.loss(&x, y.clone(), mask.clone(), noise.clone(), t.clone(), 1.0);
        let mut trainer = Trainer::new(OptimConfig::new().with_lr(3e-3).with_warmup_steps(0));
        let first = loss_of(&c).into_scalar::<f32>();
        for _ in 0..30 {
            let loss = loss_of(&c);
            c = trainer.step_module(c, loss).0;
        }
        let last = loss_of(&c).into_scalar::<f32>();
        eprintln!("{v:?} {head:?} bf16 {bf16}: loss {first} → {last}");
        assert!(first.is_finite() && last < 0.8 * first, "{first} → {last}");
        if head == HeadKind::Bce {
            // Below the labels' entropy (a third positive: 0.637 nats),
            // which is the best one score for every action can do: the
            // slots are told apart by their positions alone.
            assert!(last < 0.63, "{last}");
        }
    }
}

#[test]
fn a_pi_file_loads_into_the_critic_and_a_saved_critic_reloads() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    for v in VARIANTS {
        let cfg = config(v, HeadKind::Flow);
        let pretrained =
            crate::seeding::seeded(&device, 1, || open_gates(cfg.pi.init(&device), &device));
        let base = dir.path().join(format!("{v:?}-base.safetensors"));
        save(&pretrained, &base, &Names::pi()).unwrap();
        let (c, report) = load(critic(&cfg, 2, &device), &base, &Names::pi_critic()).unwrap();
        let mut new: Vec<String> = report.initialised.clone();
        new.sort();
        let mut want: Vec<String> = ["chunk_in", "score_in", "score_out"]
            .iter()
            .flat_map(|l| [format!("{l}.bias"), format!("{l}.weight")])
            .collect();
        want.sort();
        assert_eq!(new, want, "{v:?}: {}", report.summary());
        assert!(report.ignored.is_empty(), "{}", report.summary());
        let x = input(&cfg, 5, &device);
        let (x_t, t) = flow_point(2, cfg.pi.horizon, &device);
        // The backbone is the file's: the same suffix as the pretrained
        // model's under the critic's new layers.
        let same = c.clone().with_backbone(pretrained);
        let (a, b) = (
            values(c.velocity(&c.encode(&x), x_t.clone(), t.clone())),
            values(same.velocity(&same.encode(&x), x_t.clone(), t.clone())),
        );
        assert_eq!(a, b, "{v:?}");
        // The whole critic saves under the hub's names and reloads.
        let tuned = dir.path().join(format!("{v:?}-critic.safetensors"));
        save(&c, &tuned, &Names::pi_critic()).unwrap();
        let header = super::load::read_header(&tuned).unwrap();
        assert!(header.contains_key("side_effect_critic.chunk_in.weight"));
        assert!(header.contains_key("paligemma_with_expert.paligemma.lm_head.weight"));
        let (r, report) = load(critic(&cfg, 9, &device), &tuned, &Names::pi_critic()).unwrap();
        assert!(report.initialised.is_empty(), "{}", report.summary());
        let reloaded = values(r.velocity(&r.encode(&x), x_t, t));
        assert_eq!(a, reloaded, "{v:?}");
    }
}

/// A scene-only critic's config and a PaliGemma checkpoint for it, written
/// in `transformers`' naming.
fn paligemma_file(
    dir: &std::path::Path,
    device: &Device,
) -> (
    PiCriticConfig,
    super::paligemma::PaliGemma,
    std::path::PathBuf,
) {
    let cfg = config(PiVariant::Pi05, HeadKind::Flow).with_action_conditioning(false);
    let pg = crate::seeding::seeded(device, 4, || cfg.pi.paligemma.init(device));
    let path = dir.join("paligemma.safetensors");
    save(&pg, &path, &Names::paligemma()).unwrap();
    (cfg, pg, path)
}

/// A critic's load report as the [`crate::model::Critic`] holding it
/// sees it (module paths under its `pi` field).
fn in_critic(report: super::load::LoadReport) -> super::load::LoadReport {
    super::load::LoadReport {
        initialised: report
            .initialised
            .iter()
            .map(|p| format!("pi.{p}"))
            .collect(),
        ..report
    }
}

#[test]
fn a_paligemma_checkpoint_initialises_the_no_robot_critic() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, _, path) = paligemma_file(dir.path(), &device);
    let (c, report) = load(
        critic(&cfg, 2, &device),
        &path,
        &Names::pi_critic_from_paligemma(),
    )
    .unwrap();
    assert!(report.ignored.is_empty(), "{}", report.summary());
    // The vision tower, projector and language model come from the file;
    // the expert, the time MLP and the critic's layers are new.
    assert!(
        report
            .loaded
            .iter()
            .any(|n| n.starts_with("model.vision_tower."))
    );
    assert!(
        report
            .initialised
            .iter()
            .any(|p| p.starts_with("pi.expert."))
    );
    assert!(
        report
            .initialised
            .iter()
            .any(|p| p.starts_with("score_in."))
    );
    assert!(
        report
            .initialised
            .iter()
            .all(|p| !p.starts_with("pi.paligemma."))
    );
    assert!(c.chunk_in.is_none());
}

#[test]
fn bf16_weights_score_as_f32_ones_do_within_bf16_precision() {
    let device = Device::flex();
    for v in VARIANTS {
        let cfg = config(v, HeadKind::Flow);
        let c = critic(&cfg, 3, &device);
        let half = c.clone().into_bf16();
        let dtype = |m: &PiCritic| {
            m.pi.paligemma.language.layers[0]
                .mlp
                .up_proj
                .weight
                .val()
                .dtype()
        };
        assert_eq!(dtype(&half), burn::tensor::DType::BF16);
        // Norms, the vision tower and the new layers stay f32.
        let norm = half.pi.paligemma.language.layers[0]
            .input_layernorm
            .weight
            .as_ref()
            .unwrap();
        assert_eq!(norm.val().dtype(), burn::tensor::DType::F32);
        assert_eq!(half.score_in.weight.val().dtype(), burn::tensor::DType::F32);
        let x = input(&cfg, 5, &device);
        let (x_t, t) = flow_point(2, cfg.pi.horizon, &device);
        let a = values(c.velocity(&c.encode(&x), x_t.clone(), t.clone()));
        let b = values(half.velocity(&half.encode(&x), x_t, t));
        let scale = a.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        let d = max_diff(&a, &b);
        eprintln!("{v:?}: bf16 against f32 {d} (velocities up to {scale})");
        // bf16 keeps 8 bits of mantissa: a few parts in a hundred after
        // two layers of rounding, far from agreeing by chance.
        assert!(d > 0.0 && d < 0.05 * scale.max(1.0), "{d}");
    }
}

#[test]
fn a_bf16_file_loads_at_the_precision_the_critic_runs_at() {
    use super::precision::cast_all;
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(PiVariant::Pi05, HeadKind::Flow);
    let pretrained =
        crate::seeding::seeded(&device, 1, || open_gates(cfg.pi.init(&device), &device));
    let file = dir.path().join("bf16.safetensors");
    save(
        &cast_all(pretrained.clone(), burn::tensor::DType::BF16),
        &file,
        &Names::pi(),
    )
    .unwrap();
    let header = super::load::read_header(&file).unwrap();
    assert!(header.values().all(|e| e.dtype == "BF16"));
    let x = input(&cfg, 5, &device);
    let (x_t, t) = flow_point(2, cfg.pi.horizon, &device);
    let fresh = critic(&cfg, 2, &device);
    let reference = fresh.clone().with_backbone(pretrained);
    let want = values(reference.velocity(&reference.encode(&x), x_t.clone(), t.clone()));
    for bf16 in [false, true] {
        let (c, _) = load(fresh.clone(), &file, &Names::pi_critic()).unwrap();
        let c = c.with_precision(bf16);
        let vision = &c.pi.paligemma.vision.embeddings.patch_embedding.weight;
        assert_eq!(
            vision.val().dtype(),
            burn::tensor::DType::F32,
            "the tower runs in f32"
        );
        let norm = c.pi.paligemma.language.layers[0]
            .input_layernorm
            .weight
            .as_ref()
            .unwrap();
        assert_eq!(
            norm.val().dtype(),
            burn::tensor::DType::F32,
            "norms run in f32"
        );
        let time = &c.pi.time_mlp_in.as_ref().unwrap().weight;
        assert_eq!(time.val().dtype(), burn::tensor::DType::F32);
        let mlp = c.pi.expert.layers[0].mlp.up_proj.weight.val().dtype();
        let want_dtype = if bf16 {
            burn::tensor::DType::BF16
        } else {
            burn::tensor::DType::F32
        };
        assert_eq!(mlp, want_dtype);
        let got = values(c.velocity(&c.encode(&x), x_t.clone(), t.clone()));
        let d = max_diff(&got, &want);
        assert!(d < 0.05, "bf16 {bf16}: {d}");
    }
}

/// `file`'s tensors renamed by `rename` and split into two shards in `dir`.
fn reshard(file: &std::path::Path, dir: &std::path::Path, rename: impl Fn(&str) -> String) {
    let bytes = std::fs::read(file).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<String> = st.names().into_iter().map(String::from).collect();
    names.sort();
    let half = names.len() / 2;
    std::fs::create_dir_all(dir).unwrap();
    for (i, part) in [&names[..half], &names[half..]].into_iter().enumerate() {
        let views: Vec<(String, safetensors::tensor::TensorView)> = part
            .iter()
            .map(|n| (rename(n), st.tensor(n).unwrap()))
            .collect();
        let out = safetensors::serialize(views, None).unwrap();
        std::fs::write(
            dir.join(format!("model-0000{}-of-00002.safetensors", i + 1)),
            out,
        )
        .unwrap();
    }
    std::fs::write(dir.join("model.safetensors.index.json"), b"{}").unwrap();
}

#[test]
fn a_sharded_paligemma_in_the_older_naming_loads_whole() {
    use super::critic::PiInit;
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let (cfg, pg, file) = paligemma_file(dir.path(), &device);
    // The hub's PaliGemma checkpoints: before transformers 4.52's renaming,
    // in shards.
    let shards = dir.path().join("paligemma-3b-pt-224");
    reshard(&file, &shards, |n| {
        if let Some(rest) = n.strip_prefix("model.language_model.") {
            format!("language_model.model.{rest}")
        } else if n == "lm_head.weight" {
            "language_model.lm_head.weight".into()
        } else {
            n.strip_prefix("model.").unwrap_or(n).to_string()
        }
    });
    let names = Names::pi_critic_from_paligemma();
    let (c, report) = super::load::load_all(critic(&cfg, 2, &device), &shards, &names).unwrap();
    assert!(report.ignored.is_empty(), "{}", report.summary());
    assert!(
        report
            .loaded
            .iter()
            .any(|n| n.starts_with("language_model.model.layers."))
    );
    // Everything of PaliGemma came from the shards.
    let critic_report = in_critic(report.clone());
    PiInit::PaliGemma.check(&shards, &critic_report).unwrap();
    let values = |t: burn::tensor::Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    assert_eq!(
        values(
            c.pi.paligemma
                .language
                .embed_tokens
                .as_ref()
                .unwrap()
                .weight
                .val()
        ),
        values(pg.language.embed_tokens.as_ref().unwrap().weight.val())
    );
    assert_eq!(
        values(c.pi.paligemma.language.layers[1].mlp.up_proj.weight.val()),
        values(pg.language.layers[1].mlp.up_proj.weight.val())
    );
    // A folder with no weights is named.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = super::load::load_all(critic(&cfg, 2, &device), &empty, &names).unwrap_err();
    assert!(e.to_string().contains("no .safetensors files"), "{e}");
}

#[test]
fn a_file_of_another_backbone_is_refused_by_name() {
    use super::critic::PiInit;
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    // A π0 file given where π0.5's is expected: its norms and time MLP are
    // not π0.5's.
    let pi0 = PiConfig::test_sizes(PiVariant::Pi0);
    let file = dir.path().join("pi0.safetensors");
    save(&pi0.init(&device), &file, &Names::pi()).unwrap();
    let cfg = config(PiVariant::Pi05, HeadKind::Flow);
    let (_, report) = load(critic(&cfg, 2, &device), &file, &Names::pi_critic()).unwrap();
    let critic_report = in_critic(report);
    let e = PiInit::Pi05
        .check(&file, &critic_report)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("pi0.safetensors") && e.contains("lacks") && e.contains("--backbone"),
        "{e}"
    );
    // A PaliGemma checkpoint given as a π0.5 file loads nothing by name.
    let pg = dir.path().join("pg.safetensors");
    save(&cfg.pi.paligemma.init(&device), &pg, &Names::paligemma()).unwrap();
    let (_, report) = load(critic(&cfg, 2, &device), &pg, &Names::pi_critic()).unwrap();
    assert!(report.loaded.is_empty());
    let critic_report = in_critic(report);
    assert!(PiInit::Pi05.check(&pg, &critic_report).is_err());
}
