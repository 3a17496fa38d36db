//! The `sidefx` binary end to end.

use std::path::Path;
use std::process::{Command, Output};

fn sidefx(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sidefx"))
        .args(args)
        .output()
        .expect("sidefx runs")
}

fn ok(args: &[&str]) -> String {
    let o = sidefx(args);
    assert!(
        o.status.success(),
        "sidefx {args:?} failed:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn p(path: &Path) -> &str {
    path.to_str().unwrap()
}

/// `dataset synth --out DS` followed by `extra`.
fn synth_args<'a>(ds: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["dataset", "synth", "--out", p(ds)];
    args.extend_from_slice(extra);
    args
}

#[test]
fn synth_info_validate_frame() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(
        &ds,
        &[
            "--episodes",
            "6",
            "--seed",
            "1",
            "--resolution",
            "32",
            "--side-effect-rate",
            "1.0",
        ],
    ));

    let info: serde_json::Value = serde_json::from_str(&ok(&[
        "dataset",
        "info",
        p(&ds),
        "--json",
        "--horizon",
        "10",
        "--stride",
        "5",
    ]))
    .unwrap();
    assert_eq!(info["episodes"], 6);
    assert_eq!(info["codebase_version"], "v3.0");
    let labels = &info["labels"];
    assert_eq!(labels["episodes_with_side_effects"], 6);
    assert_eq!(labels["window"]["horizon"], 10);
    let frames = info["frames"].as_u64().unwrap();
    assert_eq!(labels["frames"].as_u64().unwrap(), frames);
    let by_kind_frames: u64 = labels["by_kind"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["frames"].as_u64().unwrap())
        .sum();
    assert_eq!(by_kind_frames, labels["positive_frames"].as_u64().unwrap());
    assert!(labels["positive_chunks"].as_u64().unwrap() > 0);

    let text = ok(&["dataset", "info", p(&ds)]);
    assert!(
        text.contains("positive frames") && text.contains("nullify_previous_goal"),
        "{text}"
    );

    let text = ok(&["dataset", "validate", p(&ds)]);
    assert!(
        text.contains("valid") && text.contains(&format!("{frames} frames")),
        "{text}"
    );

    let fr: serde_json::Value = serde_json::from_str(&ok(&[
        "dataset",
        "frame",
        p(&ds),
        "--episode",
        "2",
        "--frame",
        "3",
        "--json",
    ]))
    .unwrap();
    assert_eq!(fr["episode_index"], 2);
    assert_eq!(fr["frame_index"], 3);
    assert_eq!(fr["values"]["observation.images.top"]["width"], 32);
    assert_eq!(
        fr["values"]["observation.state"].as_array().unwrap().len(),
        7
    );
}

#[test]
fn validate_reports_problems_and_fails() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(&ds, &["--episodes", "2", "--resolution", "16"]));
    let info_path = ds.join("meta/info.json");
    let text = std::fs::read_to_string(&info_path)
        .unwrap()
        .replace("\"float32\"", "\"float64\"");
    std::fs::write(&info_path, text).unwrap();
    let o = sidefx(&["dataset", "validate", p(&ds)]);
    assert!(!o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("problem") && out.contains("float64"), "{out}");

    let o = sidefx(&[
        "dataset",
        "validate",
        p(&dir.path().join("missing")),
        "--json",
    ]);
    assert!(!o.status.success());
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["valid"], false);
    assert!(v["errors"][0].as_str().unwrap().contains("does not exist"));

    let o = sidefx(&["dataset", "info", p(&dir.path().join("missing"))]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("meta/info.json"));
}

#[test]
fn synth_refuses_to_overwrite() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(&ds, &["--episodes", "1", "--resolution", "16"]));
    let o = sidefx(&synth_args(&ds, &["--episodes", "1", "--resolution", "16"]));
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("exists already"));
    ok(&synth_args(
        &ds,
        &["--episodes", "1", "--resolution", "16", "--overwrite"],
    ));
}

#[test]
fn demo_reports_reuses_its_stages_and_reports_a_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let first = ok(&["demo", "--out", p(&out), "--scale", "tiny"]);
    for row in [
        "side effect critic (flow)",
        "scene-only critic",
        "FAIL-Detect logpZO",
        "FAIL-Detect RND",
    ] {
        assert!(
            first.contains(&format!("| {row} |")),
            "Table I lacks {row}: {first}"
        );
    }
    assert!(
        first.contains("8 stages ran, 0 reused") && first.contains("report.html"),
        "{first}"
    );
    let second = ok(&["demo", "--out", p(&out), "--scale", "tiny"]);
    assert!(second.contains("0 stages ran, 8 reused"), "{second}");
    // The report of the demo folder again, and of one critic run.
    let again = ok(&["report", p(&out)]);
    assert!(again.contains("report.html"), "{again}");
    let run = out.join("critic-flow");
    let r = ok(&[
        "report",
        p(&run),
        "--data",
        p(&out.join("dataset")),
        "--stride",
        "25",
    ]);
    assert!(r.contains("report.html"), "{r}");
    let html = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert!(html.contains("side effect critic (flow)") && html.contains("data:image/png;base64,"));
    // Not a demo or a run: a clear error naming the folder.
    let o = sidefx(&["report", p(dir.path())]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("neither a demo folder"));
}

#[test]
fn bench_prints_every_row() {
    let o = ok(&[
        "bench", "--suite", "dataset", "--frames", "200", "--repeat", "1", "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&o).unwrap();
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 7);
    assert!(
        rows.iter().all(|r| r["median"].as_f64().unwrap() > 0.0),
        "{o}"
    );
    assert!(v["cores"].as_u64().unwrap() >= 1);
    let o = ok(&[
        "bench",
        "--suite",
        "sim",
        "--sim-episodes",
        "1",
        "--repeat",
        "2",
        "--json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&o).unwrap();
    let rows = v["rows"].as_array().unwrap();
    // Per task: end to end, physics with labels, physics steps.
    assert_eq!(rows.len(), 9, "{o}");
    for r in rows {
        let (lo, mid, hi) = (
            r["min"].as_f64().unwrap(),
            r["median"].as_f64().unwrap(),
            r["max"].as_f64().unwrap(),
        );
        assert!(lo > 0.0 && lo <= mid && mid <= hi, "{r}");
    }
    for task in ["sweep", "sort", "stack"] {
        assert!(
            rows.iter().any(|r| r["name"]
                .as_str()
                .unwrap()
                .starts_with(&format!("sim {task}:"))),
            "{task}"
        );
    }
}

#[test]
fn bench_prints_a_markdown_table() {
    let o = ok(&[
        "bench",
        "--suite",
        "dataset",
        "--frames",
        "100",
        "--repeat",
        "1",
        "--markdown",
    ]);
    let lines: Vec<&str> = o.lines().collect();
    assert!(lines[0].starts_with("# sidefx bench: "), "{o}");
    assert_eq!(lines[2], "| benchmark | median | min | max | unit |");
    let rows: Vec<&&str> = lines[4..].iter().filter(|l| l.starts_with("| ")).collect();
    assert_eq!(rows.len(), 7, "{o}");
    assert!(rows.iter().all(|r| r.matches('|').count() == 6), "{o}");
}

/// Every command that runs a model takes `--device`; a backend this
/// binary lacks, or a name that is none, is refused saying which.
#[test]
fn every_model_command_takes_one_device_switch() {
    for cmd in [
        &["train"][..],
        &["perceive"],
        &["eval"],
        &["policy", "train"],
        &["policy", "rollout"],
        &["fail-detect"],
        &["serve"],
        &["bench"],
        &["demo"],
        &["report"],
        &["gate-bench"],
        &["sim", "generate"],
        &["label", "serve"],
    ] {
        let mut args = cmd.to_vec();
        args.push("--help");
        let help = ok(&args);
        assert!(help.contains("--device <SPEC>"), "{cmd:?}: {help}");
        assert!(help.contains("cpu, cuda[:N] or vulkan[:N]"), "{cmd:?}");
    }
    let bench = [
        "bench", "--suite", "critic", "--critic", "tiny", "--repeat", "1",
    ];
    let refused = |extra: &[&str], env: Option<&str>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_sidefx"));
        c.args(bench).args(extra);
        if let Some(v) = env {
            c.env("SIDEFX_DEVICE", v);
        }
        let o = c.output().unwrap();
        assert!(!o.status.success(), "{extra:?} {env:?}");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = refused(&["--device", "gpu"], None);
    assert!(e.contains("unknown device \"gpu\""), "{e}");
    #[cfg(not(feature = "cuda"))]
    {
        let e = refused(&["--device", "cuda:1"], None);
        assert!(e.contains("built without the cuda backend"), "{e}");
        assert!(e.contains("--device cuda:1"), "{e}");
        let e = refused(&[], Some("cuda"));
        assert!(e.contains("built without the cuda backend"), "{e}");
    }
    #[cfg(not(feature = "vulkan"))]
    {
        let e = refused(&["--device", "vulkan"], None);
        assert!(e.contains("built without the vulkan backend"), "{e}");
    }
}

#[test]
fn sim_generate_validate_and_show() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("sim");
    let out = ok(&[
        "sim",
        "generate",
        "--task",
        "sort",
        "--episodes",
        "2",
        "--seed",
        "3",
        "--resolution",
        "32",
        "--side-effect-rate",
        "1",
        "--out",
        p(&ds),
    ]);
    assert!(out.contains("2 episodes"), "{out}");
    let v = ok(&["dataset", "validate", p(&ds)]);
    assert!(v.contains("valid"), "{v}");
    // refuses to overwrite without --overwrite
    let again = sidefx(&["sim", "generate", "--episodes", "1", "--out", p(&ds)]);
    assert!(!again.status.success());
    let png = dir.path().join("ep.png");
    let shown = ok(&["sim", "show", p(&ds), "--episode", "1", "--out", p(&png)]);
    assert!(shown.contains("drew episode 1"), "{shown}");
    assert!(image::open(&png).is_ok());
    let gif = dir.path().join("ep.gif");
    ok(&["sim", "show", p(&ds), "--episode", "0", "--out", p(&gif)]);
    assert!(std::fs::metadata(&gif).unwrap().len() > 1000);
}

#[test]
fn sim_rejects_bad_arguments_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let out = |args: &[&str]| {
        let o = sidefx(args);
        assert!(!o.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let ds = dir.path().join("x");
    assert!(out(&["sim", "generate", "--task", "juggle", "--out", p(&ds)]).contains("--task"));
    assert!(
        out(&[
            "sim",
            "generate",
            "--side-effect-rate",
            "2",
            "--out",
            p(&ds)
        ])
        .contains("--side-effect-rate")
    );
    assert!(out(&["sim", "generate", "--kinds", "chaos", "--out", p(&ds)]).contains("--kinds"));
    assert!(out(&["sim", "show", p(&ds), "--out", "a.png"]).contains(p(&ds)));
    assert!(out(&["sim", "generate", "--task", "sort,sort", "--out", p(&ds)]).contains("twice"));
    assert!(
        out(&["sim", "generate", "--physics-hz", "100", "--out", p(&ds)]).contains("--physics-hz")
    );
    assert!(out(&["sim", "generate", "--episodes", "0", "--out", p(&ds)]).contains("--episodes"));
    let kinds = out(&[
        "sim",
        "generate",
        "--task",
        "sweep",
        "--kinds",
        "collision",
        "--out",
        p(&ds),
    ]);
    assert!(
        kinds.contains("--kinds") && kinds.contains("sweep: wrong_goal, disturbance"),
        "{kinds}"
    );
    assert!(!ds.exists());
}

#[test]
fn train_then_eval_a_tiny_critic() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(&ds, &["--episodes", "8", "--resolution", "32"]));
    let run = dir.path().join("run");
    let train = [
        "train",
        "--data",
        p(&ds),
        "--config",
        "tiny",
        "--out",
        p(&run),
        "--held-out",
        "2",
        "--steps",
        "6",
        "--eval-every",
        "3",
        "--batch",
        "4",
        "--json",
    ];
    let out = sidefx(&train);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Validation lines reach a log even without a terminal.
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("step 3: validation MCC"), "{log}");
    assert!(log.contains("step 6: validation MCC"), "{log}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["steps"], 6);
    assert_eq!(v["held_out_episodes"], 2);
    assert!(run.join("critic.sfxc").exists() && run.join("last.sfxc").exists());
    // A camera encoder needs the scene's state, which this dataset lacks.
    let enc = dir.path().join("enc");
    let out = sidefx(&["perceive", "--data", p(&ds), "--out", p(&enc)]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no `observation.environment_state` feature"),
        "{err}"
    );
    assert!(!enc.join("encoder.sfxe").exists());
    // Reading the state into a copy needs the copy's name, and an encoder.
    let copy = dir.path().join("perceived");
    let out = sidefx(&["perceive", "--data", p(&ds), "--state-from", p(&enc)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--out"));
    let out = sidefx(&[
        "perceive",
        "--data",
        p(&ds),
        "--state-from",
        p(&enc),
        "--out",
        p(&copy),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(p(&enc)) && err.contains("No such file"),
        "{err}"
    );
    assert!(!copy.exists());
    // The same folder again without --resume is refused, naming the flag.
    let again = sidefx(&train);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("--resume"));
    // New settings that cannot work are refused by name, before training.
    let other = dir.path().join("other");
    for (flag, value, names) in [
        ("--image-size", "20", "--image-size 20"),
        ("--aux-environment", "NaN", "--aux-environment"),
        // The synthetic set has no environment state to learn.
        ("--aux-environment", "0.5", "observation.environment_state"),
    ] {
        let mut args = train.to_vec();
        args[6] = p(&other);
        args.extend([flag, value]);
        let out = sidefx(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(names),
            "{flag} {value}: {err}"
        );
        assert!(!other.join("critic.sfxc").exists());
    }

    let o = ok(&["eval", "--run", p(&run), "--data", p(&ds), "--stride", "4"]);
    assert!(
        o.contains("| Method | Recall | Balanced acc. | MCC |"),
        "{o}"
    );
    assert!(o.contains("every **4 frames**"), "{o}");
    assert!(
        o.contains("% intervals over episodes (1000 resamples of the 2 episodes"),
        "{o}"
    );
    for f in ["eval.json", "eval.md", "timelines.png"] {
        assert!(run.join(f).exists(), "{f}");
    }
    let missing = sidefx(&[
        "eval",
        "--run",
        p(&dir.path().join("nope.sfxc")),
        "--data",
        p(&ds),
    ]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("nope.sfxc"));
}

#[test]
fn policy_fail_detect_and_table_one() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(
        &ds,
        &["--episodes", "24", "--resolution", "32"],
    ));
    let split = ["--held-out", "3", "--val-fraction", "0.25"];
    let pol = dir.path().join("pol");
    let mut args = vec![
        "policy",
        "train",
        "--data",
        p(&ds),
        "--config",
        "tiny",
        "--out",
        p(&pol),
        "--steps",
        "4",
        "--eval-every",
        "2",
        "--batch",
        "4",
    ];
    args.extend(split);
    let o = ok(&args);
    assert!(o.contains("trained the policy 4 steps"), "{o}");
    // closed loop in the simulator: a barely trained policy, honestly scored
    let rollouts = dir.path().join("rollouts");
    let o = ok(&[
        "policy",
        "rollout",
        "--policy",
        p(&pol),
        "--task",
        "stack",
        "--episodes",
        "1",
        "--max-steps",
        "30",
        "--json",
        "--out",
        p(&rollouts),
    ]);
    let v: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert_eq!(v[0]["task"], "stack");
    assert_eq!(v[0]["episodes"], 1);
    assert!(v[0]["frames"].as_u64().unwrap() > 0);
    // the rollouts are a valid labeled dataset of that many frames
    let o = ok(&["dataset", "validate", p(&rollouts)]);
    assert!(o.contains("valid"), "{o}");
    let o = ok(&["dataset", "info", p(&rollouts), "--json"]);
    let info: serde_json::Value = serde_json::from_str(&o).unwrap();
    assert_eq!(info["frames"], v[0]["frames"], "{o}");
    let o = ok(&[
        "fail-detect",
        "--data",
        p(&ds),
        "--policy",
        p(&pol),
        "--steps",
        "10",
        "--batch",
        "8",
        "--hidden",
        "16",
        "--calibration-fraction",
        "0.5",
    ]);
    assert!(o.contains("fail_detect.sfxf"), "{o}");
    let critic = dir.path().join("bce");
    let mut args = vec![
        "train",
        "--data",
        p(&ds),
        "--config",
        "tiny",
        "--head",
        "bce",
        "--out",
        p(&critic),
        "--steps",
        "2",
        "--eval-every",
        "2",
        "--batch",
        "4",
    ];
    args.extend(split);
    ok(&args);
    let table = dir.path().join("table");
    let o = ok(&[
        "eval",
        "--table",
        "--data",
        p(&ds),
        "--bce",
        p(&critic),
        "--fail-detect",
        p(&pol),
        "--out",
        p(&table),
    ]);
    for row in [
        "| side effect critic (BCE head) |",
        "| FAIL-Detect logpZO |",
        "| FAIL-Detect RND |",
    ] {
        assert!(o.contains(row), "{o}");
    }
    assert!(table.join("table.json").exists() && table.join("table.md").exists());
    // Every row's MCC interval over the three held-out episodes, in the
    // table and in its JSON.
    assert!(
        o.contains("MCC's 95 % interval over its 3 episodes") && o.contains("FAIL-Detect RND "),
        "{o}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(table.join("table.json")).unwrap()).unwrap();
    for r in json["sections"][0]["rows"].as_array().unwrap() {
        let i = &r["mcc_interval"];
        assert!(
            i["low"].as_f64().unwrap() <= i["high"].as_f64().unwrap(),
            "{r}"
        );
    }
    // a critic of another split is refused by name
    let other = dir.path().join("other");
    ok(&[
        "train",
        "--data",
        p(&ds),
        "--config",
        "tiny",
        "--head",
        "bce",
        "--out",
        p(&other),
        "--steps",
        "2",
        "--eval-every",
        "2",
        "--batch",
        "4",
        "--held-out",
        "4",
    ]);
    let e = sidefx(&[
        "eval",
        "--table",
        "--data",
        p(&ds),
        "--bce",
        p(&other),
        "--fail-detect",
        p(&pol),
    ]);
    assert!(!e.status.success());
    assert!(
        String::from_utf8_lossy(&e.stderr).contains("hold out different episodes"),
        "{}",
        String::from_utf8_lossy(&e.stderr)
    );
}

#[test]
fn gate_bench_runs_the_gates_closed_loop_and_serve_refuses_what_it_cannot_serve() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gates");
    let md = ok(&[
        "gate-bench",
        "--task",
        "stack",
        "--episodes",
        "1",
        "--perturb",
        "0.5",
        "--out",
        p(&out),
    ]);
    assert!(md.contains("## Gates, closed loop"), "{md}");
    assert!(
        md.contains("| ungated | all | 1 |") && md.contains("| lookahead | all | 1 |"),
        "{md}"
    );
    for f in ["gates.json", "gates.md", "gates.png"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let e = sidefx(&["gate-bench", "--task", "juggle", "--out", p(&out)]);
    assert!(!e.status.success());
    assert!(String::from_utf8_lossy(&e.stderr).contains("unknown task \"juggle\""));

    let nothing = sidefx(&["serve", "--port", "0"]);
    assert!(!nothing.status.success());
    assert!(String::from_utf8_lossy(&nothing.stderr).contains("nothing to serve"));
    let missing = dir.path().join("no-such-run");
    let e = sidefx(&["serve", "--critic", p(&missing), "--port", "0"]);
    assert!(!e.status.success());
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(err.contains("no-such-run"), "{err}");
}

#[test]
fn a_video_recording_is_inspected_labeled_and_labeled_again() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("rec");
    ok(&synth_args(
        &ds,
        &[
            "--episodes",
            "3",
            "--resolution",
            "64",
            "--video",
            "--seed",
            "2",
        ],
    ));
    let info: serde_json::Value =
        serde_json::from_str(&ok(&["dataset", "info", p(&ds), "--json"])).unwrap();
    assert_eq!(info["episodes"], 3);
    let text = ok(&["dataset", "validate", p(&ds), "--quick"]);
    assert!(text.contains("valid"), "{text}");
    let fr: serde_json::Value = serde_json::from_str(&ok(&[
        "dataset",
        "frame",
        p(&ds),
        "--episode",
        "1",
        "--frame",
        "4",
        "--json",
    ]))
    .unwrap();
    assert_eq!(fr["values"]["observation.images.top"]["width"], 64);
    assert_eq!(fr["values"]["observation.images.front"]["height"], 64);

    // Out to a label file, a person's edit, and back in.
    let labels = dir.path().join("labels.json");
    let text = ok(&["label", "export", p(&ds), "--out", p(&labels)]);
    assert!(text.contains("over 3 episodes"), "{text}");
    let mut file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&labels).unwrap()).unwrap();
    assert!(file["episodes"][0]["reviewed"].as_bool().unwrap());
    file["episodes"][0]["intervals"] = serde_json::json!([
        {"id": "mine", "first": 0, "last": 4, "kind": "collision", "note": "hits the wall"}
    ]);
    std::fs::write(&labels, file.to_string()).unwrap();
    let out = dir.path().join("relabeled");
    let text = ok(&["label", "apply", p(&ds), p(&labels), "--out", p(&out)]);
    assert!(text.contains("labeled 3 episodes"), "{text}");
    let again = dir.path().join("again.json");
    ok(&["label", "export", p(&out), "--out", p(&again)]);
    let back: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&again).unwrap()).unwrap();
    let first = &back["episodes"][0]["intervals"];
    assert_eq!(first.as_array().unwrap().len(), 1, "{first}");
    assert_eq!(
        (first[0]["first"].as_u64(), first[0]["last"].as_u64()),
        (Some(0), Some(4))
    );
    assert_eq!(first[0]["kind"], "collision");
    // The other episodes kept their labels.
    assert_eq!(back["episodes"][2], file["episodes"][2]);
    let text = ok(&["dataset", "validate", p(&out)]);
    assert!(text.contains("valid"), "{text}");
    // A second apply does not overwrite, and says which path is in the way.
    let o = sidefx(&["label", "apply", p(&ds), p(&labels), "--out", p(&out)]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("relabeled") && err.contains("exists"), "{err}");
}

#[test]
fn sharded_generation_merges_into_the_unsharded_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let d = |n: &str| dir.path().join(n);
    let gen_args = [
        "sim",
        "generate",
        "--episodes",
        "4",
        "--resolution",
        "16",
        "--seed",
        "3",
    ];
    let (all, bad_out) = (d("all"), d("bad"));
    let mut whole = gen_args.to_vec();
    whole.extend(["--out", p(&all)]);
    ok(&whole);
    for i in 0..2 {
        let shard = format!("{i}/2");
        let out = d(&format!("s{i}"));
        let mut args = gen_args.to_vec();
        args.extend(["--shard", &shard, "--out", p(&out)]);
        ok(&args);
    }
    let text = ok(&[
        "dataset",
        "merge",
        p(&d("s0")),
        p(&d("s1")),
        "--out",
        p(&d("merged")),
    ]);
    assert!(text.contains("4 episodes"), "{text}");
    let files = |root: &Path| {
        let mut out = std::collections::BTreeMap::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(dir) = stack.pop() {
            for e in std::fs::read_dir(&dir).unwrap() {
                let path = e.unwrap().path();
                if path.is_dir() {
                    stack.push(path);
                } else {
                    let rel = path
                        .strip_prefix(root)
                        .unwrap()
                        .to_string_lossy()
                        .into_owned();
                    out.insert(rel, std::fs::read(&path).unwrap());
                }
            }
        }
        out
    };
    assert!(
        files(&d("all")) == files(&d("merged")),
        "the merged shards differ from the run"
    );
    let mut bad = gen_args.to_vec();
    bad.extend(["--shard", "2/2", "--out", p(&bad_out)]);
    let o = sidefx(&bad);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shard"));
}

#[test]
fn a_labeled_video_recording_trains_reports_and_is_the_real_column_of_table_one() {
    let dir = tempfile::tempdir().unwrap();
    let (real, sim) = (dir.path().join("real"), dir.path().join("sim"));
    ok(&synth_args(
        &real,
        &[
            "--episodes",
            "8",
            "--resolution",
            "64",
            "--video",
            "--seed",
            "5",
        ],
    ));
    ok(&synth_args(
        &sim,
        &["--episodes", "8", "--resolution", "32", "--seed", "6"],
    ));
    let mut runs = Vec::new();
    for (name, data) in [("real", &real), ("sim", &sim)] {
        let run = dir.path().join(format!("run-{name}"));
        ok(&[
            "train",
            "--data",
            p(data),
            "--config",
            "tiny",
            "--out",
            p(&run),
            "--held-out",
            "2",
            "--steps",
            "4",
            "--eval-every",
            "2",
            "--batch",
            "4",
        ]);
        runs.push(run);
    }
    let text = ok(&["report", p(&runs[0]), "--data", p(&real)]);
    assert!(runs[0].join("report.html").exists(), "{text}");
    let sections = dir.path().join("sections.json");
    let list = serde_json::json!([
        {"name": "real", "data": real, "flow": runs[0]},
        {"name": "sim", "data": sim, "flow": runs[1]},
    ]);
    std::fs::write(&sections, list.to_string()).unwrap();
    let out = dir.path().join("table");
    ok(&[
        "eval",
        "--table",
        "--sections",
        p(&sections),
        "--out",
        p(&out),
    ]);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    let names: Vec<&str> = json["sections"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["real", "sim"]);
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("real") && md.contains("sim"), "{md}");
}

#[test]
fn a_pi05_file_fine_tunes_and_is_the_row_of_table_two() {
    use sidefx_critic::pi::load::{Names, save};
    use sidefx_critic::pi::setup::{self, Freeze, PiKind, PiSize};
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    ok(&synth_args(&ds, &["--episodes", "6", "--resolution", "20"]));
    let tokenizer =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../sidefx-critic/fixtures/pi/tokenizer.json");
    // Weights in the published π0.5 layout, at the test size.
    let model = setup::backbone(
        PiKind::Pi05,
        PiSize::Test,
        None,
        &tokenizer,
        32,
        Freeze::default(),
    )
    .unwrap()
    .model;
    let device = sidefx_critic::burn::tensor::Device::flex();
    let base = dir.path().join("model.safetensors");
    save(&model.init(&device), &base, &Names::pi()).unwrap();
    let run = dir.path().join("run");
    let train = |backbone: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--data",
            p(&ds),
            "--out",
            p(&run),
            "--backbone",
            backbone,
            "--pi-size",
            "test",
            "--prompt-len",
            "32",
            "--freeze",
            "vision",
            "--held-out",
            "2",
            "--steps",
            "2",
            "--eval-every",
            "2",
            "--batch",
            "2",
            "--min-val-chunks",
            "0",
        ];
        args.extend_from_slice(extra);
        sidefx(&args)
    };
    // A π backbone needs the tokenizer, named.
    let out = train("pi05", &["--init", p(&base)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--tokenizer"));
    // The small backbone's settings, and a file of another backbone, are
    // refused by name before anything trains.
    for (backbone, extra, names) in [
        ("pi05", Some("--staged"), "--staged"),
        ("pi0", None, "lacks"),
    ] {
        let mut args = vec!["--init", p(&base), "--tokenizer", p(&tokenizer)];
        args.extend(extra);
        let out = train(backbone, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(names),
            "{names}: {err}"
        );
        assert!(!run.join("critic.sfxc").exists());
    }
    let out = train("pi05", &["--init", p(&base), "--tokenizer", p(&tokenizer)]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("backbone from")
            && text.contains(", 6 parameters newly initialised")
            && !text.contains(" 0 tensors loaded"),
        "{text}"
    );

    let table = dir.path().join("table");
    let o = ok(&[
        "eval",
        "--table",
        "backbone",
        "--data",
        p(&ds),
        "--pi05",
        p(&run),
        "--stride",
        "5",
        "--out",
        p(&table),
    ]);
    assert!(o.contains("# Table II") && o.contains("| π0.5 |"), "{o}");
    assert!(table.join("table.json").exists());

    // The π timing at the test size, in bf16 with the tower frozen.
    let v: serde_json::Value = serde_json::from_str(&ok(&[
        "bench",
        "--suite",
        "pi",
        "--pi-size",
        "test",
        "--bf16",
        "--freeze",
        "vision",
        "--repeat",
        "1",
        "--train-batch",
        "1",
        "--json",
    ]))
    .unwrap();
    let names: Vec<&str> = v["rows"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    for want in [
        "1 chunk (H=6, 10 flow steps)",
        "16 candidate chunks",
        "training step (batch 1)",
    ] {
        assert!(
            names
                .iter()
                .any(|n| n.starts_with("π critic (bf16") && n.ends_with(want)),
            "{want}: {names:?}"
        );
    }
    assert_eq!(v["detail"]["pi"]["frozen_vision"], true);
}
