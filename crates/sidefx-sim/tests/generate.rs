//! Generated datasets: valid, byte-identical whatever the thread count,
//! labels in the data match the sidecar.

use sidefx_dataset::validate::{ValidateOptions, validate};
use sidefx_dataset::{Columns, Dataset};
use sidefx_sim::record::{GenerateConfig, SIDECAR, generate};
use sidefx_sim::tasks::TaskKind;
use std::collections::BTreeMap;
use std::path::Path;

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

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().to_string();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn shards_merged_in_order_are_the_unsharded_run_byte_for_byte() {
    use sidefx_dataset::merge::{MergeOptions, merge};
    let tmp = tempfile::tempdir().unwrap();
    let mut whole = small(5, 16, 2);
    whole.episode.candidates = Some(sidefx_sim::candidates::CandidateConfig {
        k: 2,
        ..Default::default()
    });
    let all = tmp.path().join("all");
    generate(&all, &whole, |_, _| {}).unwrap();
    let shards: Vec<_> = (0..3)
        .map(|i| {
            let cfg = whole.shard(i, 3).unwrap();
            let root = tmp.path().join(format!("shard-{i}"));
            generate(&root, &cfg, |_, _| {}).unwrap();
            Dataset::open(&root).unwrap()
        })
        .collect();
    // 5 episodes in 3 shards: 1, 2 and 2, disjoint and in order.
    let lens: Vec<usize> = shards.iter().map(Dataset::num_episodes).collect();
    assert_eq!(lens, [1, 2, 2]);
    let merged = tmp.path().join("merged");
    merge(&shards, &merged, MergeOptions::default(), &mut |_, _| {}).unwrap();
    let (fa, fm) = (files(&all), files(&merged));
    assert!(fa.contains_key("candidates/chunk-000/file-000.parquet"));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fm.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(
            v == &fm[k],
            "{k} differs between the run and its merged shards"
        );
    }
    // A shard that would be empty, or past the end, is refused by name.
    assert!(whole.shard(5, 5).is_err());
    let e = whole.shard(0, 6).unwrap_err();
    assert!(
        e.to_string().contains("--shard") && e.to_string().contains("empty"),
        "{e}"
    );
}

#[test]
fn same_seed_same_bytes_whatever_the_thread_count() {
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    generate(&a, &small(6, 24, 1), |_, _| {}).unwrap();
    generate(&b, &small(6, 24, 2), |_, _| {}).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert!(fa.keys().any(|k| k.ends_with(".parquet")));
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (k, v) in &fa {
        assert!(v == &fb[k], "{k} differs between 1 and 2 threads");
    }
    // and another seed gives another dataset
    let c = tmp.path().join("c");
    let mut other = small(6, 24, 2);
    other.seed = 6;
    generate(&c, &other, |_, _| {}).unwrap();
    let fc = files(&c);
    assert_ne!(fa["meta/sidefx_sim.jsonl"], fc["meta/sidefx_sim.jsonl"]);
}

#[test]
fn generated_dataset_is_valid_and_matches_its_sidecar() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let summary = generate(&root, &small(6, 32, 2), |_, _| {}).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let report = validate(&ds, ValidateOptions::default(), &mut |_| {});
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    assert_eq!(report.frames_checked as usize, summary.frames);
    assert_eq!(ds.num_episodes(), 6);
    assert_eq!(ds.fps(), 30.0);
    let sidecar = std::fs::read_to_string(root.join(SIDECAR)).unwrap();
    let lines: Vec<serde_json::Value> = sidecar
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 6);
    for (e, line) in lines.iter().enumerate() {
        let labels = ds.labels(e as u64).unwrap().unwrap();
        assert_eq!(line["length"].as_u64().unwrap() as usize, labels.len());
        let pos = labels.iter().filter(|l| l.is_positive()).count();
        assert_eq!(line["positive_frames"].as_u64().unwrap() as usize, pos);
        let task = TaskKind::ALL[e % 3].name();
        assert_eq!(line["task"], task);
        // the data's task text is the subtask instruction of the sidecar
        let first = ds.frame(e as u64, 0).unwrap();
        assert_eq!(
            ds.task(first.task_index).unwrap(),
            line["instructions"][0].as_str().unwrap()
        );
        for ev in line["events"].as_array().unwrap() {
            let [a, b] = [
                ev["frames"][0].as_u64().unwrap() as usize,
                ev["frames"][1].as_u64().unwrap() as usize,
            ];
            assert!(labels[a..=b].iter().all(|l| l.is_positive()));
        }
    }
    // state is the 6 joints and the tool; actions are absolute joint targets
    let frames = ds
        .episode_frames(0, &Columns::only(["observation.state", "action"]))
        .unwrap();
    let s = frames[10]
        .get("observation.state")
        .unwrap()
        .as_f32()
        .unwrap();
    assert_eq!(s.len(), 7);
    assert!(
        (s[0] + std::f32::consts::PI).abs() < 1.0,
        "base joint near home: {s:?}"
    );
}

#[test]
fn siglip_sized_cameras_work() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut cfg = small(1, 224, 1);
    cfg.tasks = vec![TaskKind::Stack];
    generate(&root, &cfg, |_, _| {}).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let f = ds.frame(0, 0).unwrap();
    let img = f
        .get("observation.images.front")
        .unwrap()
        .as_image()
        .unwrap()
        .to_rgb()
        .unwrap();
    assert_eq!((img.width, img.height), (224, 224));
    // the scene is drawn: many distinct colours, not a blank frame
    let distinct: std::collections::BTreeSet<[u8; 3]> =
        img.pixels.chunks(3).map(|p| [p[0], p[1], p[2]]).collect();
    assert!(distinct.len() > 20);
}

#[test]
fn the_environment_state_is_recorded_where_the_objects_are_and_the_tip_follows_the_actions() {
    use sidefx_dataset::features::{ENVIRONMENT_STATE, TOOL_TIP};
    use sidefx_sim::environment::{DIM, SLOT, names};
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let mut cfg = small(3, 16, 2);
    cfg.episode.environment_state = true;
    generate(&root, &cfg, |_, _| {}).unwrap();
    let ds = Dataset::open(&root).unwrap();
    let report = validate(&ds, ValidateOptions::default(), &mut |_| {});
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let f = ds.features().get(ENVIRONMENT_STATE).unwrap();
    assert_eq!(f.numel(), DIM);
    assert_eq!(f.names[2], names()[2]);
    let sidecar = std::fs::read_to_string(root.join(SIDECAR)).unwrap();
    for (e, line) in sidecar.lines().enumerate() {
        let line: serde_json::Value = serde_json::from_str(line).unwrap();
        let frames = ds
            .episode_frames(e as u64, &Columns::only([ENVIRONMENT_STATE, TOOL_TIP]))
            .unwrap();
        let env = |t: usize| frames[t].get(ENVIRONMENT_STATE).unwrap().as_f32().unwrap();
        let objects = line["scene"]["objects"].as_array().unwrap();
        let first = env(0);
        for (i, o) in objects.iter().enumerate() {
            let laid = o["position"][0].as_f64().unwrap() as f32;
            assert_eq!(first[i * SLOT], 1.0, "episode {e} object {i} present");
            assert!(
                (first[i * SLOT + 2] - laid).abs() < 0.01,
                "episode {e} object {i}"
            );
        }
        assert_eq!(first[objects.len() * SLOT], 0.0);
        // something is held at some point of every episode (all use suction or
        // push; sweep's spatula never holds)
        let held = (0..frames.len()).any(|t| {
            let s = env(t);
            (0..objects.len()).any(|i| s[i * SLOT + 8] == 1.0)
        });
        assert_eq!(held, line["task"] != "sweep", "episode {e}");
        // the tip stays above the table and inside the arm's reach
        for fr in &frames {
            let tip = fr.get(TOOL_TIP).unwrap().as_f32().unwrap();
            assert!(tip[2] > -0.01 && tip[2] < 1.2, "{tip:?}");
            assert!(tip[0].hypot(tip[1]) < 1.0, "{tip:?}");
        }
    }
}

#[test]
fn candidates_are_labeled_forks_of_the_recorded_frames_whatever_the_thread_count() {
    use sidefx_dataset::candidates::{CANDIDATES_FILE, CandidateTable};
    use sidefx_sim::candidates::CandidateConfig;
    let tmp = tempfile::tempdir().unwrap();
    let with = |threads| {
        let mut cfg = small(3, 16, threads);
        cfg.episode.candidates = Some(CandidateConfig {
            k: 4,
            every: 40,
            ..CandidateConfig::default()
        });
        cfg
    };
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let summary = generate(&a, &with(1), |_, _| {}).unwrap();
    generate(&b, &with(2), |_, _| {}).unwrap();
    assert_eq!(
        std::fs::read(a.join(CANDIDATES_FILE)).unwrap(),
        std::fs::read(b.join(CANDIDATES_FILE)).unwrap()
    );
    let ds = Dataset::open(&a).unwrap();
    let report = validate(&ds, ValidateOptions::default(), &mut |_| {});
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let table = CandidateTable::read(&a).unwrap().unwrap();
    assert_eq!(
        (table.horizon, table.action_dim, table.tool_tip),
        (50, 7, true)
    );
    assert_eq!(table.rows.len(), summary.candidates);
    let mut branch_points = 0;
    for e in 0..3u64 {
        let rows = &table.rows[table.episode(e)];
        let len = ds.episode(e).unwrap().length;
        assert_eq!(rows.len() as u64, len.div_ceil(40) * 4, "episode {e}");
        let frames = ds.episode_frames(e, &Columns::only(["action"])).unwrap();
        for r in rows.iter().filter(|r| r.candidate == 0) {
            branch_points += 1;
            // The oracle's candidate is the recorded next chunk.
            assert_eq!(r.proposer, "oracle");
            let f = r.frame as usize;
            let recorded = frames[f].get("action").unwrap().as_f32().unwrap();
            assert_eq!(&r.actions[..7], recorded);
        }
        assert!(
            rows.iter()
                .filter(|r| r.candidate > 0)
                .all(|r| r.proposer != "oracle")
        );
    }
    assert_eq!(branch_points, summary.branch_points);
    // The perturbations make side effects the oracle's chunks do not.
    let unsafe_alternatives = table
        .rows
        .iter()
        .filter(|r| r.candidate > 0 && r.is_positive())
        .count();
    assert!(
        unsafe_alternatives > 0 && summary.mixed_branch_points > 0,
        "{summary:?}"
    );
}
