//! Episodes of a labeled dataset drawn as a storyboard (PNG) and a GIF.

use sidefx_dataset::Dataset;
use sidefx_draw::episode::{ShowConfig, show};
use sidefx_sim::record::{GenerateConfig, generate};
use sidefx_sim::tasks::TaskKind;

fn small(episodes: usize, resolution: u32, threads: usize) -> GenerateConfig {
    let mut cfg = GenerateConfig {
        episodes,
        seed: 5,
        threads,
        ..GenerateConfig::default()
    };
    cfg.episode.resolution = Some(resolution);
    cfg
}

#[test]
fn episodes_can_be_drawn_as_png_and_gif() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut cfg = small(1, 32, 1);
    cfg.tasks = vec![TaskKind::Stack];
    cfg.episode.injection.rate = 1.0;
    cfg.episode.injection.kinds = vec![sidefx_core::SideEffectKind::Collision];
    generate(&root, &cfg, |_, _| {}).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let png = tmp.path().join("ep.png");
    let s = show(&ds, 0, &png, &ShowConfig::default()).unwrap();
    assert!(s.positive_frames > 0);
    let labels = ds.labels(0).unwrap().unwrap();
    assert!(
        s.drawn_frames.iter().any(|&t| labels[t].is_positive()),
        "a labeled frame is drawn"
    );
    let img = image::open(&png).unwrap();
    assert!(img.width() > 300 && img.height() > 300);
    let gif = tmp.path().join("ep.gif");
    let g = show(&ds, 0, &gif, &ShowConfig::default()).unwrap();
    let mut dec = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&gif).unwrap())
        .unwrap();
    let mut n = 0;
    while dec.read_next_frame().unwrap().is_some() {
        n += 1;
    }
    assert_eq!(n, g.drawn_frames.len());
    assert!(show(&ds, 0, &tmp.path().join("ep.bmp"), &ShowConfig::default()).is_err());
    assert!(show(&ds, 5, &png, &ShowConfig::default()).is_err());
}
