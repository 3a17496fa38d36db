//! `sidefx demo`: simulate, train, evaluate and report, on built-in defaults.
//!
//! Stages run in order, each in its own folder under the output folder:
//! `dataset` (the simulated LeRobot dataset), `critic-flow`,
//! `critic-scene-only`, `policy` (the baselines' flow policy), `fail-detect`
//! (logpZO and RND on its features), `evaluation` (Table I and every
//! method's scored chunks; then `gates`, the closed-loop gate benchmark
//! with the flow critic, adds its record there) and the report (`report.html`, `report.md`,
//! `report/`). A stage is reused when its record under `stages/` carries
//! the same key: its configuration and its inputs' keys.

use crate::ReportError;
use crate::burn::tensor::Device;
use crate::gate_bench::{GateBenchPlan, gate_bench};
use crate::stage::{self, Runner, StageObserver, StageOutcome, failed, fresh_dir};
use serde::Serialize;
use sidefx_baselines::faildetect::{FAIL_DETECT_FILE, FailDetectConfig, train_fail_detect};
use sidefx_baselines::policy::PolicyConfig;
use sidefx_baselines::policy_train::{POLICY_FILE, PolicyTrainConfig, train_policy};
use sidefx_baselines::table::{self, Table, TableInputs, TableKind};
use sidefx_critic::curve::learning_curve;
use sidefx_critic::eval::{EvalConfig, EvalReport};
use sidefx_critic::model::{CriticConfig, HeadKind};
use sidefx_critic::optim::OptimConfig;
use sidefx_critic::split::SplitConfig;
use sidefx_critic::stem::CameraStem;
use sidefx_critic::train::{BEST, TrainConfig, train};
use sidefx_dataset::reader::Dataset;
use sidefx_draw::report::{self, CandidateRanking, ReportConfig};
use sidefx_sim::candidates::CandidateConfig;
use sidefx_sim::episode::EpisodeConfig;
use sidefx_sim::record::{GenerateConfig, generate};
use std::path::{Path, PathBuf};

/// Folder names under the demo's output folder.
pub const DATASET: &str = "dataset";
pub const CRITIC_FLOW: &str = "critic-flow";
pub const CRITIC_SCENE: &str = "critic-scene-only";
pub const POLICY: &str = "policy";
pub const FAIL_DETECT: &str = "fail-detect";
pub const EVALUATION: &str = "evaluation";
pub const GATES: &str = "gates";
/// The stages, in the order they run.
pub const STAGE_NAMES: [&str; 8] = [
    DATASET,
    CRITIC_FLOW,
    CRITIC_SCENE,
    POLICY,
    FAIL_DETECT,
    EVALUATION,
    GATES,
    "report",
];

/// Gate-benchmark episodes per task and gate in the demo.
const GATE_EPISODES: usize = 10;

/// Everything the demo does, stage by stage.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    pub generate: GenerateConfig,
    /// The split every trained stage uses, so all share the held-out episodes.
    pub split: SplitConfig,
    /// The critic (flow head); the scene-only critic is the same without actions.
    pub critic: CriticConfig,
    pub critic_train: TrainConfig,
    pub scene_train: TrainConfig,
    pub policy: PolicyConfig,
    pub policy_train: PolicyTrainConfig,
    pub fail_detect: FailDetectConfig,
    /// Frames between judged chunk starts (also FAIL-Detect's band step).
    pub eval_stride: usize,
    /// Frames between chunk starts of the held-out learning curve.
    pub curve_stride: usize,
    /// The gate benchmark (its critic: the flow critic).
    pub gates: GateBenchPlan,
    pub report: ReportConfig,
}

impl DemoConfig {
    /// The built-in defaults: 240 simulated episodes, sized so the whole
    /// demo runs in about ten minutes on two cores.
    pub fn standard(seed: u64) -> DemoConfig {
        let split = SplitConfig {
            held_out: 40,
            val_fraction: 0.1,
            seed,
        };
        // The conv stem with random shifts led the ablation on this data
        // (held-out MCC 0.48 against 0.38 for linear patches at 1,500 steps).
        let critic = CriticConfig::tiny(HeadKind::Flow).with_camera_stem(CameraStem::Conv);
        // `train`'s own recipe: the candidates from branch points with a
        // safe and an unsafe one teach what the actions change in one
        // state; with the gate's expected read-out they took the
        // critic-gated side-effect episodes from 26 to 14 of 90
        // (docs/closed-loop.md).
        let critic_train = TrainConfig {
            split: split.clone(),
            seed,
            snapshots: true,
            // Measured and timed at stride 10 (1,200 validation chunks);
            // denser validation would cost the demo's time.
            min_val_chunks: 0,
            ..TrainConfig::recipe()
        };
        let scene_train = TrainConfig {
            max_steps: 600,
            optim: critic_train.optim.clone().with_total_steps(600),
            snapshots: false,
            // A critic that never sees the actions cannot tell one
            // state's candidates apart.
            candidate_fraction: 0.0,
            mixed_candidates: false,
            ..critic_train.clone()
        };
        let policy_train = PolicyTrainConfig {
            split: split.clone(),
            stride: 5,
            batch_size: 32,
            max_steps: 1000,
            eval_every: 250,
            optim: OptimConfig::new().with_lr(1e-3).with_total_steps(1000),
            seed,
            threads: 0,
        };
        DemoConfig {
            generate: GenerateConfig {
                episodes: 240,
                seed,
                overwrite: true,
                episode: EpisodeConfig {
                    // Fewer and sparser than `sim generate`'s default, to
                    // keep the demo in its time.
                    candidates: Some(CandidateConfig {
                        k: 4,
                        every: 25,
                        ..CandidateConfig::default()
                    }),
                    ..EpisodeConfig::default()
                },
                ..GenerateConfig::default()
            },
            split,
            // The policy keeps linear patches: FAIL-Detect reads its
            // features, and they stay as they were measured.
            policy: PolicyConfig::new(critic.clone().with_camera_stem(CameraStem::Patches)),
            critic,
            critic_train,
            scene_train,
            policy_train,
            // 1000 steps, not FAIL-Detect's 200 epochs (the library's and
            // `sidefx fail-detect`'s default), to keep the demo in its time.
            fail_detect: FailDetectConfig {
                steps: 1000,
                epochs: None,
                hidden: 256,
                seed,
                ..FailDetectConfig::default()
            },
            eval_stride: 5,
            curve_stride: 25,
            gates: GateBenchPlan {
                episodes: GATE_EPISODES,
                ..GateBenchPlan::default()
            },
            report: ReportConfig::default(),
        }
    }

    /// Seconds on any machine: for tests of the pipeline itself.
    pub fn tiny(seed: u64) -> DemoConfig {
        let mut c = DemoConfig::standard(seed);
        c.generate.episodes = 18;
        c.generate.episode.resolution = Some(32);
        // Half the standard's branch points: the tests run this demo
        // three times, and the forks were most of its dataset's time.
        if let Some(k) = c.generate.episode.candidates.as_mut() {
            k.every = 50;
        }
        c.split.held_out = 3;
        c.split.val_fraction = 0.2;
        for t in [&mut c.critic_train, &mut c.scene_train] {
            t.split = c.split.clone();
            t.batch_size = 8;
            t.max_steps = 4;
            t.eval_every = 2;
            t.stride = 25;
            t.val_stride = 25;
            t.optim = t.optim.clone().with_warmup_steps(1).with_total_steps(4);
        }
        c.policy_train.split = c.split.clone();
        c.policy_train.batch_size = 8;
        c.policy_train.max_steps = 4;
        c.policy_train.eval_every = 2;
        c.policy_train.stride = 25;
        c.fail_detect.steps = 4;
        c.fail_detect.batch_size = 16;
        c.fail_detect.hidden = 16;
        c.fail_detect.depth = 2;
        c.fail_detect.stride = 25;
        // FAIL-Detect calibrates on two halves of at least two clean episodes each.
        c.fail_detect.calibration_fraction = 0.7;
        c.eval_stride = 25;
        c.gates.tasks = vec![sidefx_sim::tasks::TaskKind::Stack];
        c.gates.episodes = 1;
        c.gates.gated.max_steps = 100;
        c
    }

    fn scene_critic(&self) -> CriticConfig {
        let mut c = self.critic.clone();
        c.action_conditioning = false;
        c
    }
}

/// What the demo did and where its outputs are.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    pub out: PathBuf,
    pub stages: Vec<StageOutcome>,
    pub table: Table,
    pub report_html: PathBuf,
    pub report_md: PathBuf,
}

/// Runs every stage into `out`, reusing the finished ones unless `fresh`.
pub fn run(
    out: &Path,
    cfg: &DemoConfig,
    fresh: bool,
    device: &Device,
    obs: &dyn StageObserver,
) -> Result<DemoSummary, ReportError> {
    std::fs::create_dir_all(out).map_err(ReportError::io(out))?;
    let mut runner = Runner {
        out,
        fresh,
        obs,
        stages: Vec::new(),
    };
    let data = out.join(DATASET);
    let k_data = stage::key(&[&cfg.generate]);
    runner.stage(DATASET, &k_data, &[data.join("meta/info.json")], || {
        obs.loading("simulating", cfg.generate.episodes);
        generate(&data, &cfg.generate, |_, _| obs.loaded_episode())
            .map(|_| ())
            .map_err(failed(DATASET))
    })?;
    let ds = Dataset::open(&data).map_err(|e| ReportError::stage(DATASET, e))?;

    // The two critics differ only in their configuration.
    let mut critic = |name: &str, c: CriticConfig, tc: &TrainConfig| {
        let dir = out.join(name);
        let key = stage::key(&[&k_data, &c, tc]);
        runner.stage(name, &key, &[dir.join(BEST)], || {
            fresh_dir(&dir)?;
            train(&ds, c.clone(), tc.clone(), &dir, false, device, obs)
                .map(|_| ())
                .map_err(|e| ReportError::stage(name, e))
        })?;
        Ok::<_, ReportError>((dir, key))
    };
    let (flow, k_flow) = critic(CRITIC_FLOW, cfg.critic.clone(), &cfg.critic_train)?;
    let (scene, k_scene) = critic(CRITIC_SCENE, cfg.scene_critic(), &cfg.scene_train)?;
    let policy = out.join(POLICY);
    let k_policy = stage::key(&[&k_data, &cfg.policy, &cfg.policy_train]);
    runner.stage(POLICY, &k_policy, &[policy.join(POLICY_FILE)], || {
        fresh_dir(&policy)?;
        train_policy(
            &ds,
            cfg.policy.clone(),
            cfg.policy_train.clone(),
            &policy,
            false,
            device,
            obs,
        )
        .map(|_| ())
        .map_err(failed(POLICY))
    })?;
    let fd = out.join(FAIL_DETECT);
    let k_fd = stage::key(&[&k_policy, &cfg.fail_detect]);
    runner.stage(FAIL_DETECT, &k_fd, &[fd.join(FAIL_DETECT_FILE)], || {
        fresh_dir(&fd)?;
        let fc = FailDetectConfig {
            stride: cfg.eval_stride,
            ..cfg.fail_detect.clone()
        };
        train_fail_detect(&ds, &policy.join(POLICY_FILE), fc, &fd, device, obs)
            .map(|_| ())
            .map_err(failed(FAIL_DETECT))
    })?;
    let eval = out.join(EVALUATION);
    let k_eval = stage::key(&[&k_flow, &k_scene, &k_fd, &cfg.eval_stride]);
    runner.stage(EVALUATION, &k_eval, &[eval.join("table.json")], || {
        let inputs = TableInputs {
            name: "sim".into(),
            data: data.clone(),
            flow: Some(flow.clone()),
            bce: None,
            scene_only: Some(scene.clone()),
            fail_detect: Some(fd.join(FAIL_DETECT_FILE)),
            vlm: None,
        };
        let judged = table::evaluated_section(&inputs, cfg.eval_stride, device, obs)
            .map_err(failed(EVALUATION))?;
        let flow_report = judged.report(table::METHODS[0]).cloned();
        let t = Table {
            kind: TableKind::Methods,
            sections: vec![judged.section],
        };
        sidefx_draw::table::write_all(&t, &eval).map_err(|e| ReportError::io(&eval)(e))?;
        critic_extras(&ds, &flow, flow_report, &eval, cfg, device, obs)
    })?;
    let k_gates = stage::key(&[&k_flow, &cfg.gates]);
    let gates_file = eval.join(sidefx_draw::gates::GATES);
    runner.stage(GATES, &k_gates, std::slice::from_ref(&gates_file), || {
        // the flow critic's recorded held-out candidates, when it had any
        let offline = eval.join(report::CANDIDATES);
        let plan = GateBenchPlan {
            critic: Some(flow.join(BEST)),
            offline: offline.exists().then_some(offline),
            ..cfg.gates.clone()
        };
        let r = gate_bench(&plan, device, obs)?;
        crate::gate_bench::write(&r, &eval).map(|_| ())
    })?;
    let k_report = stage::key(&[&k_eval, &k_gates, &cfg.report]);
    runner.stage(
        "report",
        &k_report,
        &[out.join(report::HTML), out.join(report::MARKDOWN)],
        || Ok(report::write(out, &data, &eval, &cfg.report, obs).map(|_| ())?),
    )?;
    let table = report::read_table(&eval)?;
    Ok(DemoSummary {
        out: out.to_path_buf(),
        stages: runner.stages,
        table,
        report_html: out.join(report::HTML),
        report_md: out.join(report::MARKDOWN),
    })
}

/// The flow critic's choice among the held-out candidates (from its
/// evaluation for Table I) and its learning curve on the held-out
/// episodes, beside Table I for the report.
fn critic_extras(
    ds: &Dataset,
    run: &Path,
    flow: Option<EvalReport>,
    eval: &Path,
    cfg: &DemoConfig,
    device: &Device,
    obs: &dyn StageObserver,
) -> Result<(), ReportError> {
    let ec = EvalConfig {
        stride: cfg.eval_stride,
        ..EvalConfig::default()
    };
    let write = |name: &str, json: Vec<u8>| crate::write_atomic(&eval.join(name), &json);
    if let Some(EvalReport {
        candidates: Some(choice),
        run: file,
        ..
    }) = flow
    {
        let ranking = CandidateRanking {
            method: table::METHODS[0].to_string(),
            run: file,
            choice,
        };
        write(report::CANDIDATES, to_json(&ranking))?;
    }
    if cfg.critic_train.snapshots {
        let curve_ec = EvalConfig {
            stride: cfg.curve_stride,
            ..ec
        };
        let curve = learning_curve(ds, run, &curve_ec, device, &|done, total| {
            obs.progress("learning curve", done, total)
        })
        .map_err(failed(EVALUATION))?;
        write(report::CURVE, to_json(&curve))?;
    }
    Ok(())
}

fn to_json<T: Serialize>(value: &T) -> Vec<u8> {
    serde_json::to_vec_pretty(value).expect("plain data serialises")
}
