//! An evaluation's pages and Table I's files, from a tiny critic trained
//! on synthetic data.

use sidefx_baselines::table::{self, TableInputs};
use sidefx_core::Quiet;
use sidefx_critic::burn::tensor::Device;
use sidefx_critic::eval::{EvalConfig, evaluate};
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::train::{BEST, TrainConfig, train};
use sidefx_dataset::synthetic::SyntheticConfig;
use sidefx_dataset::{Dataset, WriterConfig};

#[test]
fn an_evaluation_and_table_i_are_written_as_markdown_json_and_pictures() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("data");
    SyntheticConfig {
        episodes: 8,
        min_len: 40,
        max_len: 90,
        image_height: 16,
        image_width: 16,
        seed: 5,
        ..SyntheticConfig::default()
    }
    .write(&root, WriterConfig::default(), &mut |_| {})
    .unwrap();
    let ds = Dataset::open(&root).unwrap();
    let device = Device::flex();
    let run = dir.path().join("run");
    let tc = TrainConfig {
        split: SplitConfig {
            held_out: 3,
            val_fraction: 0.2,
            seed: 1,
        },
        stride: 4,
        val_stride: 8,
        min_val_chunks: 0,
        batch_size: 8,
        max_steps: 4,
        eval_every: 2,
        optim: OptimConfig::new().with_warmup_steps(2),
        threads: 1,
        ..TrainConfig::default()
    };
    let cfg = CriticConfig::tiny(HeadKind::Flow);
    train(&ds, cfg, tc, &run, false, &device, &Quiet).unwrap();

    let ec = EvalConfig {
        stride: 3,
        threads: 1,
        ..EvalConfig::default()
    };
    let r = evaluate(&ds, &run.join(BEST), &ec, &device, &|_, _, _| {}).unwrap();
    let files = sidefx_draw::eval::write_all(&r, &run).unwrap();
    assert_eq!(files.len(), 3);
    let md = std::fs::read_to_string(run.join("eval.md")).unwrap();
    assert!(md.contains("| Method | Recall | Balanced acc. | MCC |"));
    assert!(md.contains("every **3 frames**"));
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run.join("eval.json")).unwrap()).unwrap();
    assert_eq!(json["stride"], 3);
    let png = image::open(run.join("timelines.png")).unwrap();
    assert!(png.width() > 100 && png.height() >= 200 * r.timelines.len() as u32);

    let inputs = TableInputs {
        name: "synthetic".into(),
        data: root.clone(),
        flow: Some(run.clone()),
        ..TableInputs::default()
    };
    let t = table::build(&[inputs], 3, &device, &Quiet).unwrap();
    let out = dir.path().join("table");
    let files = sidefx_draw::table::write_all(&t, &out).unwrap();
    assert_eq!(files.len(), 2 + 1);
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| side effect critic (flow) |"), "{md}");
    let back: table::Table =
        serde_json::from_slice(&std::fs::read(out.join("table.json")).unwrap()).unwrap();
    assert_eq!(back.sections[0].rows.len(), 1);
    assert_eq!(
        back.sections[0].rows[0].record, t.sections[0].rows[0].record,
        "the record survives table.json bit for bit"
    );
    let confusion = image::open(&files[2]).unwrap();
    assert!(confusion.width() > 100);
}
