//! The demo pipeline end to end at a tiny scale.

use crate::burn::tensor::Device;
use crate::demo::{DemoConfig, DemoSummary, STAGE_NAMES, run};
use crate::proposer::generate_with_policy;
use crate::run_report::is_demo;
use crate::stage::StageObserver;
use base64::Engine as _;
use sidefx_baselines::table::METHODS;
use sidefx_core::Progress;
use sidefx_dataset::EncodedImage;
use sidefx_dataset::candidates::{CANDIDATES_FILE, CandidateTable};
use sidefx_draw::report::{HTML, MARKDOWN};
use sidefx_sim::candidates::CandidateConfig;
use sidefx_sim::episode::EpisodeConfig;
use sidefx_sim::record::GenerateConfig;
use std::path::Path;

struct Quiet;
impl Progress for Quiet {}
impl StageObserver for Quiet {}

fn decodes(png: &[u8], what: &str) -> (u32, u32) {
    let img = EncodedImage {
        bytes: png.to_vec(),
        path: None,
    }
    .decode()
    .unwrap_or_else(|e| panic!("{what} is not a PNG: {e}"));
    assert!(img.width > 0 && img.height > 0, "{what} is empty");
    (img.width, img.height)
}

/// Every file under `dir` with its modification time and bytes.
fn snapshot(dir: &Path) -> Vec<(std::path::PathBuf, std::time::SystemTime, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let m = std::fs::metadata(&p).unwrap().modified().unwrap();
                out.push((p.clone(), m, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

/// The demo's rows: the flow and scene-only critics, logpZO and RND per
/// window and latched.
fn demo_methods() -> Vec<&'static str> {
    vec![
        METHODS[0], METHODS[2], METHODS[3], METHODS[4], METHODS[5], METHODS[6],
    ]
}

fn check_report(out: &Path) {
    // report.html: well-formed, every picture embedded and a PNG, every row named.
    let html = std::fs::read_to_string(out.join(HTML)).unwrap();
    let opts = roxmltree::ParsingOptions {
        allow_dtd: true,
        ..Default::default()
    };
    let doc =
        roxmltree::Document::parse_with_options(&html, opts).expect("report.html is well-formed");
    // Charts are inline SVG with named axes; camera frames and matrices
    // are embedded PNGs.
    let figures: Vec<_> = doc
        .descendants()
        .filter(|n| n.has_tag_name("figure"))
        .collect();
    assert!(
        figures.len() > 3 * demo_methods().len(),
        "{} pictures",
        figures.len()
    );
    let (mut charts, mut frames) = (0, 0);
    for f in &figures {
        let svg = f.children().find(|n| n.tag_name().name() == "svg");
        let img = f.children().find(|n| n.has_tag_name("img"));
        match (svg, img) {
            (Some(svg), None) => {
                let text: String = svg
                    .descendants()
                    .filter(|n| n.tag_name().name() == "text")
                    .filter_map(|n| n.text())
                    .collect::<Vec<_>>()
                    .join(" ");
                assert!(
                    [
                        "recall",
                        "false positive rate",
                        "frame",
                        "training step",
                        "value"
                    ]
                    .iter()
                    .any(|axis| text.contains(axis)),
                    "a chart names its axes: {text}"
                );
                charts += 1;
            }
            (None, Some(n)) => {
                let src = n.attribute("src").expect("an img has a src");
                let b64 = src
                    .strip_prefix("data:image/png;base64,")
                    .expect("pictures are embedded, not linked");
                let png = base64::engine::general_purpose::STANDARD
                    .decode(b64)
                    .unwrap();
                decodes(&png, "an embedded picture");
                frames += 1;
            }
            _ => panic!("a figure holds one chart or one picture"),
        }
    }
    assert!(
        charts > 0 && frames > 0,
        "{charts} charts, {frames} pictures"
    );
    let cells: Vec<String> = doc
        .descendants()
        .filter(|n| n.has_tag_name("td"))
        .filter_map(|n| n.text().map(String::from))
        .collect();
    for m in demo_methods() {
        assert!(
            cells.iter().any(|c| c == m),
            "Table I in report.html lacks {m}"
        );
    }
    // report.md: every row, every linked picture exists and decodes.
    let md = std::fs::read_to_string(out.join(MARKDOWN)).unwrap();
    assert!(
        md.contains("## Candidate chunks") && md.contains("| Safe choice |"),
        "the report ranks the held-out candidates"
    );
    assert!(
        md.contains("](report/held-out-curve.png)"),
        "the report draws the held-out learning curve"
    );
    for m in demo_methods() {
        assert!(
            md.contains(&format!("| {m} |")),
            "report.md lacks the row {m}"
        );
    }
    assert!(
        md.contains("| MCC, 95 % interval over episodes |"),
        "Table I gives each MCC's interval"
    );
    let links: Vec<&str> = md
        .split("](")
        .skip(1)
        .map(|s| s.split(')').next().unwrap())
        .collect();
    assert_eq!(
        links.len(),
        figures.len(),
        "both renderings show the same pictures"
    );
    for l in links {
        decodes(&std::fs::read(out.join(l)).unwrap(), l);
    }
}

/// The stages a run did not reuse.
fn reran(s: &DemoSummary) -> Vec<&str> {
    s.stages
        .iter()
        .filter(|s| !s.reused)
        .map(|s| s.stage.as_str())
        .collect()
}

#[test]
fn the_demo_runs_end_to_end_writes_its_report_and_reuses_finished_stages() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let device = Device::flex();
    let cfg = DemoConfig::tiny(0);
    let first = run(&out, &cfg, false, &device, &Quiet).unwrap();
    let ran: Vec<&str> = first.stages.iter().map(|s| s.stage.as_str()).collect();
    assert_eq!(ran, STAGE_NAMES, "every stage, in order");
    assert!(
        first.stages.iter().all(|s| !s.reused),
        "nothing to reuse yet"
    );
    let rows: Vec<&str> = first.table.sections[0]
        .rows
        .iter()
        .map(|r| r.method())
        .collect();
    assert_eq!(rows, demo_methods());
    for r in &first.table.sections[0].rows {
        assert!(
            !r.record.chunks.is_empty(),
            "{} kept its scored chunks",
            r.method()
        );
        assert_eq!(
            r.confusion.total(),
            first.table.sections[0].chunks,
            "{}",
            r.method()
        );
    }
    assert!(is_demo(&out));
    check_report(&out);
    // The record's horizon and flow start reach the report as evaluated.
    let md = std::fs::read_to_string(out.join(MARKDOWN)).unwrap();
    let sec = &first.table.sections[0];
    assert!(
        md.contains(&format!(
            "chunks of H = {} every {} frames",
            sec.horizon, sec.stride
        )),
        "{md}"
    );
    for r in &sec.rows {
        if let Some(f) = r.record.flow_start {
            let line = format!(
                "- {}: `{}`, flow sampling from {}",
                r.method(),
                r.record.run.display(),
                f.describe()
            );
            assert!(md.contains(&line), "{line}");
        }
    }

    // Nothing changed: nothing reruns and no file is touched.
    let before = snapshot(&out);
    let second = run(&out, &cfg, false, &device, &Quiet).unwrap();
    assert!(
        second.stages.iter().all(|s| s.reused),
        "{:?}",
        second.stages
    );
    assert!(before == snapshot(&out), "a reused run rewrote files");

    // A lost output reruns its stage only.
    std::fs::remove_file(out.join(HTML)).unwrap();
    let again = run(&out, &cfg, false, &device, &Quiet).unwrap();
    assert_eq!(reran(&again), ["report"]);
    check_report(&out);

    // A changed stage reruns with everything downstream of it only.
    let mut changed = cfg.clone();
    changed.scene_train.max_steps = 3;
    let third = run(&out, &changed, false, &device, &Quiet).unwrap();
    assert_eq!(reran(&third), ["critic-scene-only", "evaluation", "report"]);

    // --fresh reruns everything; the same seed gives the same dataset bytes.
    let data_file =
        |o: &Path| std::fs::read(o.join("dataset/data/chunk-000/file-000.parquet")).unwrap();
    let outputs = |o: &Path| {
        [
            "critic-flow/critic.sfxc",
            "policy/policy.sfxp",
            "fail-detect/fail_detect.sfxf",
            // the evaluation records: every method's scored chunks
            "evaluation/table.json",
            "evaluation/table.md",
        ]
        .map(|f| std::fs::read(o.join(f)).unwrap())
    };
    let (old, old_outputs) = (data_file(&out), outputs(&out));
    let fresh = run(&out, &changed, true, &device, &Quiet).unwrap();
    assert!(fresh.stages.iter().all(|s| !s.reused));
    assert_eq!(old, data_file(&out), "same seed, same dataset");
    for (i, (a, b)) in old_outputs.iter().zip(outputs(&out)).enumerate() {
        assert!(
            *a == b,
            "output {i} differs after a fresh run with the same seed"
        );
    }
    check_report(&out);
    policy_proposes_candidates(&out.join("policy/policy.sfxp"), &cfg, &device);
    gates_the_simulator_with_the_demo_critic(&out.join("critic-flow"), &device);
    collects_gated_episodes_that_merge_with_the_demo_data(&out, &cfg, &device);
    aggregates_rounds_from_the_demo_critic(&out, &cfg, &device);
}

/// Rounds of collect, merge and fine-tune from the demo's critic: each
/// round's data grows by what was collected, its critic keeps the demo's
/// held-out episodes, and a rerun reuses every finished step.
fn aggregates_rounds_from_the_demo_critic(out: &Path, demo: &DemoConfig, device: &Device) {
    use crate::aggregate::{AggregatePlan, FineTune, aggregate};
    use sidefx_critic::checkpoint::read_meta;
    use sidefx_critic::train::BEST;
    let dir = tempfile::tempdir().unwrap();
    let mut plan = AggregatePlan {
        rounds: 1,
        fine_tune: FineTune {
            steps: 2,
            warmup: 1,
            eval_every: 1,
            ..FineTune::default()
        },
        ..AggregatePlan::default()
    };
    plan.collect.tasks = vec![sidefx_sim::tasks::TaskKind::Stack];
    plan.collect.episodes = 1;
    plan.collect.gated.episode = demo.generate.episode.clone();
    plan.collect.gated.episode.candidates = None;
    plan.collect.gated.max_steps = 50;
    let (data, critic) = (out.join("dataset"), out.join("critic-flow"));
    let agg = dir.path().join("agg");
    let s = aggregate(&data, &critic, &plan, &agg, false, device, &Quiet).unwrap();
    assert_eq!(s.rounds.len(), 1);
    let r = &s.rounds[0];
    let merged = sidefx_dataset::Dataset::open(&r.data).unwrap();
    assert_eq!(
        merged.num_episodes(),
        demo.generate.episodes + r.collected.episodes
    );
    let parent = read_meta(&critic.join(BEST)).unwrap();
    let child = read_meta(&r.critic.join(BEST)).unwrap();
    assert_eq!(child.split.test, parent.split.test);
    assert_eq!(
        child.train.warm_start.as_deref(),
        Some(critic.join(BEST).as_path())
    );
    assert!(s.stages.iter().all(|st| !st.reused), "{:?}", s.stages);
    // a second round reuses the first, and runs its own three steps
    plan.rounds = 2;
    let s = aggregate(&data, &critic, &plan, &agg, false, device, &Quiet).unwrap();
    let reused: Vec<(&str, bool)> = s
        .stages
        .iter()
        .map(|st| (st.stage.as_str(), st.reused))
        .collect();
    assert_eq!(
        reused,
        [
            ("round-1-collect", true),
            ("round-1-merge", true),
            ("round-1-train", true),
            ("round-2-collect", false),
            ("round-2-merge", false),
            ("round-2-train", false),
        ]
    );
    let second = read_meta(&s.rounds[1].critic.join(BEST)).unwrap();
    assert_eq!(second.split.test, parent.split.test);
    assert_eq!(
        second.dataset.episodes,
        demo.generate.episodes + r.collected.episodes + s.rounds[1].collected.episodes
    );
}

/// `sim collect` with the demo's critic: a dataset of what ran, every
/// decision's candidates labeled in its candidate table, that merges with
/// the demo's generated dataset.
fn collects_gated_episodes_that_merge_with_the_demo_data(
    out: &Path,
    demo: &DemoConfig,
    device: &Device,
) {
    use crate::collect::{CollectPlan, collect};
    let dir = tempfile::tempdir().unwrap();
    let mut plan = CollectPlan {
        tasks: vec![sidefx_sim::tasks::TaskKind::Stack],
        episodes: 1,
        critic: Some(out.join("critic-flow")),
        ..CollectPlan::default()
    };
    plan.gated.episode = demo.generate.episode.clone();
    plan.gated.episode.candidates = None;
    plan.gated.max_steps = 100;
    plan.gated.perturb = 0.5;
    let got = dir.path().join("collected");
    let s = collect(&plan, &got, device, &Quiet).unwrap();
    assert_eq!(s.episodes, 1);
    let ds = sidefx_dataset::Dataset::open(&got).unwrap();
    assert_eq!(ds.num_episodes(), 1);
    assert_eq!(ds.info().total_frames as usize, s.frames);
    let table = CandidateTable::read(&got).unwrap().unwrap();
    assert_eq!(table.rows.len(), s.candidates);
    assert!(s.candidates >= 4 && s.candidates.is_multiple_of(4), "{s:?}");
    let positive = table.rows.iter().filter(|r| r.is_positive()).count();
    assert_eq!(positive, s.positive_candidates);
    assert!(
        table.rows.iter().all(|r| (r.frame as usize) < s.frames),
        "each candidate branches from a recorded frame"
    );
    // the same plan, the same bytes
    let again = dir.path().join("again");
    collect(&plan, &again, device, &Quiet).unwrap();
    let data = |o: &Path| std::fs::read(o.join("data/chunk-000/file-000.parquet")).unwrap();
    assert_eq!(data(&got), data(&again));
    assert_eq!(
        std::fs::read(got.join(CANDIDATES_FILE)).unwrap(),
        std::fs::read(again.join(CANDIDATES_FILE)).unwrap()
    );
    // it merges with generated data, candidates and all
    let generated = sidefx_dataset::Dataset::open(out.join("dataset")).unwrap();
    let before = CandidateTable::read(&out.join("dataset")).unwrap().unwrap();
    let merged = dir.path().join("merged");
    sidefx_dataset::merge::merge(
        &[generated, ds],
        &merged,
        sidefx_dataset::merge::MergeOptions { overwrite: false },
        &mut |_, _| {},
    )
    .unwrap();
    let m = sidefx_dataset::Dataset::open(&merged).unwrap();
    assert_eq!(m.num_episodes(), demo.generate.episodes + 1);
    let rows = CandidateTable::read(&merged).unwrap().unwrap().rows;
    assert_eq!(rows.len(), before.rows.len() + s.candidates);
}

/// The gate benchmark with the demo's critic: every gate's rows, counts
/// that add up, the same episodes on a second run, and its three files.
fn gates_the_simulator_with_the_demo_critic(critic: &Path, device: &Device) {
    use crate::gate_bench::{GateBenchPlan, gate_bench, write};
    let plan = GateBenchPlan {
        tasks: vec![
            sidefx_sim::tasks::TaskKind::Stack,
            sidefx_sim::tasks::TaskKind::Sweep,
        ],
        episodes: 1,
        gated: sidefx_sim::gated::GatedConfig {
            perturb: 0.5,
            max_steps: 200,
            ..Default::default()
        },
        critic: Some(critic.to_path_buf()),
        ..GateBenchPlan::default()
    };
    let bench = gate_bench(&plan, device, &Quiet).unwrap();
    let r = &bench.report;
    let names: Vec<(&str, &str)> = r
        .rows
        .iter()
        .map(|r| (r.gate.as_str(), r.task.as_str()))
        .collect();
    assert_eq!(
        names,
        [
            ("ungated", "stack"),
            ("ungated", "sweep"),
            ("ungated", "all"),
            ("critic", "stack"),
            ("critic", "sweep"),
            ("critic", "all"),
            ("lookahead", "stack"),
            ("lookahead", "sweep"),
            ("lookahead", "all"),
        ]
    );
    for row in &r.rows {
        let c = &row.counts;
        assert!(c.decisions > 0, "{row:?}");
        assert_eq!(
            c.executed + c.truncated + c.deferred,
            c.decisions,
            "{row:?}"
        );
        assert!(c.candidates >= 4 * c.decisions, "{row:?}");
    }
    let all = r.overall("critic").unwrap();
    assert_eq!(all.episodes, 2);
    // the critic and the lookahead judged at each of their decisions: one
    // logged decision per decision counted, every candidate labeled
    for gate in ["critic", "lookahead"] {
        let (_, log) = bench.decisions.iter().find(|(g, _)| g == gate).unwrap();
        let row = r.overall(gate).unwrap();
        assert_eq!(log.len(), row.counts.decisions, "{gate}");
        let drawn: usize = log.iter().map(|d| d.candidates.len()).sum();
        assert_eq!(drawn, row.counts.candidates, "{gate}");
        let diag = &r
            .diagnoses
            .iter()
            .find(|d| d.gate == gate)
            .unwrap()
            .diagnosis;
        assert_eq!(diag.row("all").unwrap().choice.candidates, drawn);
        assert!(diag.row("task stack").is_some() && diag.row("start").is_some());
        assert!(
            log.iter()
                .filter(|d| d.decision == 0)
                .all(|d| d.after == "start"),
            "{gate}"
        );
    }
    // the lookahead runs only candidates it labeled safe where one was
    let look = &r
        .diagnoses
        .iter()
        .find(|d| d.gate == "lookahead")
        .unwrap()
        .diagnosis;
    let all = look.row("all").unwrap();
    if all.chosen_safe_rate.is_some() {
        assert_eq!(all.chosen_safe_rate, Some(1.0));
    }
    if all.choice.positive > 0 && all.choice.positive < all.choice.candidates {
        assert_eq!(all.choice.mcc, 1.0);
    }
    assert_eq!(
        r.paired.len(),
        2 * 3,
        "critic and lookahead, two tasks and all"
    );
    let again = gate_bench(&plan, device, &Quiet).unwrap().report;
    let without_time = |r: &sidefx_draw::gates::GateBenchReport| {
        r.rows
            .iter()
            .map(|row| {
                let mut row = row.clone();
                row.counts.gate_seconds = 0.0;
                row
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(
        without_time(r),
        without_time(&again),
        "same seeds, same episodes"
    );
    assert_eq!(r.diagnoses, again.diagnoses);
    let dir = tempfile::tempdir().unwrap();
    let files = write(&bench, dir.path()).unwrap();
    assert_eq!(files.len(), 4);
    let md = std::fs::read_to_string(&files[1]).unwrap();
    assert!(
        md.contains("| critic | all | 2 |") && md.contains("fewer episodes with a side effect"),
        "{md}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&files[0]).unwrap()).unwrap();
    assert_eq!(json["rows"].as_array().unwrap().len(), 9);
    decodes(&std::fs::read(&files[2]).unwrap(), "gates.png");
}

/// The demo's trained policy samples candidates: `policy` of each branch
/// point's alternatives, the same bytes at one and two threads.
fn policy_proposes_candidates(policy: &Path, demo: &DemoConfig, device: &Device) {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = demo.generate.clone();
    cfg.episodes = 2;
    let cc = CandidateConfig {
        k: 4,
        every: 30,
        policy: 2,
        ..CandidateConfig::default()
    };
    cfg.episode.candidates = Some(cc);
    let table = |threads: usize| {
        let out = dir.path().join(format!("t{threads}"));
        let c = GenerateConfig {
            threads,
            ..cfg.clone()
        };
        generate_with_policy(&out, &c, policy, device, |_, _| {}).unwrap();
        let bytes = std::fs::read(out.join(CANDIDATES_FILE)).unwrap();
        (bytes, CandidateTable::read(&out).unwrap().unwrap())
    };
    let (one, two) = (table(1), table(2));
    assert!(
        one.0 == two.0,
        "the candidate table depends on the thread count"
    );
    let rows = &one.1.rows;
    let by = |p: &str| rows.iter().filter(|r| r.proposer == p).count();
    let branches = rows.iter().filter(|r| r.proposer == "oracle").count();
    assert!(branches > 0);
    assert_eq!(
        by("policy"),
        2 * branches,
        "two policy samples per branch point"
    );
    assert_eq!(rows.len(), cc.k * branches);
    // Two samples of one branch point are different chunks.
    let first: Vec<_> = rows
        .iter()
        .filter(|r| r.proposer == "policy")
        .take(2)
        .collect();
    assert_eq!(
        (first[0].episode, first[0].frame),
        (first[1].episode, first[1].frame)
    );
    assert_ne!(first[0].actions, first[1].actions);
    // A policy that cannot drive the arm is refused by name.
    let e = generate_with_policy(
        &dir.path().join("none"),
        &GenerateConfig {
            episode: EpisodeConfig::default(),
            ..cfg.clone()
        },
        policy,
        device,
        |_, _| {},
    )
    .unwrap_err();
    assert!(e.to_string().contains("candidates"), "{e}");
}

/// A critic that reads the scene's true state and each action's tool tip
/// gates the simulator on what the simulator gives it at each decision;
/// a camera encoder without a critic is refused by name.
#[test]
fn a_privileged_critic_gates_the_simulator_on_the_scene_state_it_is_given() {
    use crate::gate_bench::{GateBenchPlan, gate_bench};
    use sidefx_critic::data::DataSpec;
    use sidefx_critic::model::{CriticConfig, HeadKind};
    use sidefx_critic::train::{TrainConfig, train_on};
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let data = dir.path().join("data");
    let generate = GenerateConfig {
        tasks: vec![sidefx_sim::tasks::TaskKind::Stack],
        episodes: 4,
        seed: 11,
        episode: EpisodeConfig {
            resolution: Some(16),
            environment_state: true,
            ..EpisodeConfig::default()
        },
        threads: 1,
        ..GenerateConfig::default()
    };
    sidefx_sim::record::generate(&data, &generate, |_, _| {}).unwrap();
    let ds = sidefx_dataset::Dataset::open(&data).unwrap();
    let spec = DataSpec::standard(&ds, 0)
        .unwrap()
        .privileged()
        .with_tool_tip();
    let cfg = spec.size(&ds, CriticConfig::tiny(HeadKind::Flow)).unwrap();
    let mut tc = TrainConfig {
        batch_size: 8,
        max_steps: 4,
        eval_every: 2,
        min_val_chunks: 0,
        threads: 1,
        ..TrainConfig::default()
    };
    (tc.split.held_out, tc.split.val_fraction) = (1, 0.25);
    tc.optim = tc.optim.with_total_steps(4).with_warmup_steps(1);
    let run = dir.path().join("run");
    train_on(&ds, Some(&spec), cfg, tc, &run, false, &device, &Quiet).unwrap();

    let plan = GateBenchPlan {
        tasks: vec![sidefx_sim::tasks::TaskKind::Stack],
        episodes: 1,
        seed: 5,
        gated: sidefx_sim::gated::GatedConfig {
            perturb: 0.5,
            max_steps: 150,
            ..Default::default()
        },
        critic: Some(run.clone()),
        ..GateBenchPlan::default()
    };
    let bench = gate_bench(&plan, &device, &Quiet).unwrap();
    let r = &bench.report;
    assert_eq!(r.scene_state.as_deref(), Some("the simulator (true state)"));
    assert!(
        r.intro().contains("the scene's state from the simulator"),
        "{}",
        r.intro()
    );
    let critic = r.overall("critic").expect("a critic row");
    assert!(critic.counts.decisions > 0);
    let judged = bench
        .decisions
        .iter()
        .find(|(g, _)| g == "critic")
        .map(|(_, d)| d.len())
        .unwrap_or(0);
    assert!(judged > 0, "the critic's decisions were logged");

    // The same critic on the state a camera encoder reads closed loop.
    let enc = dir.path().join("enc");
    let mut pc = sidefx_critic::perception::PretrainConfig {
        stride: 20,
        batch_size: 4,
        max_steps: 2,
        eval_every: 2,
        min_steps: 0,
        threads: 1,
        ..Default::default()
    };
    (pc.split.held_out, pc.split.val_fraction) = (1, 0.25);
    let ec = sidefx_critic::perception::EncoderConfig {
        image_size: 16,
        patch: 8,
        hidden: 8,
        ..Default::default()
    };
    sidefx_critic::perception::pretrain(&ds, ec, pc, &enc, &device, &Quiet).unwrap();
    let read = gate_bench(
        &GateBenchPlan {
            state_from: Some(enc.clone()),
            ..plan.clone()
        },
        &device,
        &Quiet,
    )
    .unwrap();
    let r = &read.report;
    assert_eq!(
        r.scene_state,
        Some(format!("the camera encoder {}", enc.display()))
    );
    assert!(r.overall("critic").unwrap().counts.decisions > 0);
    // What the encoder reads is not the true state, so the first scores differ.
    let first_scores = |b: &crate::gate_bench::GateBench| -> Vec<f64> {
        let (_, log) = b.decisions.iter().find(|(g, _)| g == "critic").unwrap();
        log[0].candidates.iter().map(|c| c.score).collect()
    };
    assert_ne!(first_scores(&bench), first_scores(&read));

    let e = gate_bench(
        &GateBenchPlan {
            critic: None,
            state_from: Some(enc),
            ..plan
        },
        &device,
        &Quiet,
    )
    .err()
    .expect("refused")
    .to_string();
    assert!(e.contains("enc") && e.contains("no critic"), "{e}");
}
