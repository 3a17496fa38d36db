//! Table II and Table I's fine-tuned VLM row over critics on π backbones
//! at test sizes, each started from a file in the published layout.

use crate::burn;
use crate::table::{self, BACKBONES, BackboneInputs, METHODS, TableInputs, TableKind};
use burn::tensor::Device;
use sidefx_core::Quiet;
use sidefx_critic::data::DataSpec;
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::pi::load::{Names, save};
use sidefx_critic::pi::setup::{self, Freeze, PiKind, PiSize};
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::{TrainConfig, train_on};
use sidefx_dataset::reader::Dataset;
use sidefx_dataset::synthetic::SyntheticConfig;
use std::path::{Path, PathBuf};

fn synthetic(dir: &Path) -> Dataset {
    let cfg = SyntheticConfig {
        episodes: 7,
        min_len: 16,
        max_len: 24,
        image_height: 20,
        image_width: 20,
        side_effect_rate: 0.4,
        seed: 9,
        ..SyntheticConfig::default()
    };
    cfg.write_and_open(&dir.join("data")).unwrap()
}

fn tokenizer() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../sidefx-critic/fixtures/pi/tokenizer.json")
}

fn quick(steps: usize) -> TrainConfig {
    TrainConfig {
        split: SplitConfig {
            held_out: 2,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 4,
        val_stride: 6,
        min_val_chunks: 0,
        batch_size: 2,
        max_steps: steps,
        eval_every: steps,
        patience: 100,
        min_steps: 0,
        optim: OptimConfig::new()
            .with_lr(1e-3)
            .with_warmup_steps(0)
            .with_total_steps(steps),
        seed: 3,
        threads: 1,
        ..TrainConfig::default()
    }
}

/// A file in the layout `kind`'s published weights have, at test sizes.
fn published(dir: &Path, kind: PiKind, device: &Device) -> PathBuf {
    // The model the test size gives, so the file fits it.
    let probe = setup::backbone(
        kind,
        PiSize::Test,
        None,
        &tokenizer(),
        32,
        Freeze::default(),
    )
    .unwrap()
    .model;
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(format!("{kind:?}.safetensors"));
    let model = sidefx_critic::seeding::seeded(device, 4, || probe.init(device));
    match kind {
        PiKind::PaliGemma => save(&model.paligemma, &path, &Names::paligemma()).unwrap(),
        _ => save(&model, &path, &Names::pi()).unwrap(),
    }
    path
}

fn run(ds: &Dataset, dir: &Path, kind: PiKind, scene_only: bool, tc: TrainConfig) -> PathBuf {
    let device = Device::flex();
    let file = published(dir, kind, &device);
    let pi = setup::backbone(
        kind,
        PiSize::Test,
        Some(&file),
        &tokenizer(),
        32,
        Freeze::default(),
    )
    .unwrap();
    let spec = DataSpec::standard(ds, 2).unwrap();
    let mut cfg = spec
        .size(ds, CriticConfig::on_pi(pi, HeadKind::Flow, 2))
        .unwrap();
    cfg.action_conditioning = !scene_only;
    let out = dir.join(format!("{kind:?}-{scene_only}"));
    train_on(ds, Some(&spec), cfg, tc, &out, false, &device, &Quiet).unwrap();
    out
}

#[test]
fn table_ii_compares_initialisations_and_table_i_takes_the_vlm() {
    let dir = tempfile::tempdir().unwrap();
    let ds = synthetic(dir.path());
    let device = Device::flex();
    let pi05 = run(&ds, dir.path(), PiKind::Pi05, false, quick(2));
    let pi0 = run(&ds, dir.path(), PiKind::Pi0, false, quick(2));
    let pg = run(&ds, dir.path(), PiKind::PaliGemma, false, quick(2));
    let inputs = BackboneInputs {
        name: "synthetic".into(),
        data: ds.root().to_path_buf(),
        pi05: Some(pi05.clone()),
        pi0: Some(pi0),
        paligemma: Some(pg.clone()),
    };
    let t = table::build_backbones(std::slice::from_ref(&inputs), 4, &device, &Quiet).unwrap();
    assert_eq!(t.kind, TableKind::Backbones);
    let s = &t.sections[0];
    let rows: Vec<&str> = s.rows.iter().map(|r| r.method()).collect();
    assert_eq!(rows, BACKBONES);
    let chunks = s.rows[0].confusion.total();
    assert!(chunks > 0 && s.rows.iter().all(|r| r.confusion.total() == chunks));
    assert!(s.rows.iter().all(|r| r.mcc.is_finite()));

    // A run in the wrong slot, or trained otherwise, is refused by name.
    let swapped = BackboneInputs {
        pi0: Some(pi05.clone()),
        ..inputs.clone()
    };
    let e = table::build_backbones(&[swapped], 4, &device, &Quiet).unwrap_err();
    assert!(e.to_string().contains("not π0"), "{e}");
    let longer = run(
        &ds,
        &dir.path().join("longer"),
        PiKind::Pi0,
        false,
        quick(3),
    );
    let other = BackboneInputs {
        pi0: Some(longer),
        ..inputs
    };
    let e = table::build_backbones(&[other], 4, &device, &Quiet).unwrap_err();
    assert!(e.to_string().contains("other settings"), "{e}");

    // Table I: the PaliGemma critic without action conditioning is the
    // fine-tuned VLM's row; an action-conditioned one is refused.
    let vlm = run(
        &ds,
        &dir.path().join("vlm"),
        PiKind::PaliGemma,
        true,
        quick(2),
    );
    let t1 = |vlm: PathBuf| {
        table::build(
            &[TableInputs {
                name: "synthetic".into(),
                data: ds.root().to_path_buf(),
                flow: Some(pi05.clone()),
                vlm: Some(vlm),
                ..TableInputs::default()
            }],
            4,
            &device,
            &Quiet,
        )
    };
    let t = t1(vlm).unwrap();
    let rows: Vec<&str> = t.sections[0].rows.iter().map(|r| r.method()).collect();
    assert_eq!(rows, [METHODS[0], METHODS[7]]);
    let e = t1(pg).unwrap_err();
    assert!(e.to_string().contains("without action conditioning"), "{e}");
}
