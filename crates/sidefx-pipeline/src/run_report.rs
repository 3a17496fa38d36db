//! The report of one critic run (rather than a demo folder): the run is
//! judged on its held-out episodes into `RUN/evaluation`, then the report
//! is drawn into the run folder.

use crate::ReportError;
use crate::burn::tensor::Device;
use sidefx_baselines::table::{self, TableInputs};
use sidefx_core::Progress;
use sidefx_critic::checkpoint;
use sidefx_critic::train::BEST;
use sidefx_draw::report::{self, ReportConfig, ReportFiles};
use std::path::{Path, PathBuf};

/// Whether `dir` is a demo output folder (rather than a single critic run).
pub fn is_demo(dir: &Path) -> bool {
    dir.join(crate::demo::EVALUATION)
        .join("table.json")
        .is_file()
        && dir.join(crate::demo::DATASET).is_dir()
}

/// The report of one critic run: judges it on its held-out episodes of
/// `data` (or of the dataset its `eval.json` names) into `RUN/evaluation`,
/// then writes the report into the run folder.
pub fn write_run(
    run: &Path,
    data: Option<&Path>,
    stride: usize,
    cfg: &ReportConfig,
    device: &Device,
    obs: &dyn Progress,
) -> Result<ReportFiles, ReportError> {
    let file = run.join(BEST);
    let meta = checkpoint::read_meta(&file).map_err(|e| ReportError::Invalid {
        path: file.clone(),
        problem: e.to_string(),
    })?;
    let data = match data {
        Some(d) => d.to_path_buf(),
        None => recorded_dataset(run)?,
    };
    let mut inputs = TableInputs {
        name: "data".into(),
        data: data.clone(),
        ..TableInputs::default()
    };
    let slot = if !meta.config.action_conditioning {
        &mut inputs.scene_only
    } else if meta.config.head == sidefx_critic::model::HeadKind::Bce {
        &mut inputs.bce
    } else {
        &mut inputs.flow
    };
    *slot = Some(run.to_path_buf());
    let t = table::build(&[inputs], stride, device, obs)
        .map_err(|e| ReportError::stage("evaluation", e))?;
    let eval = run.join(crate::demo::EVALUATION);
    sidefx_draw::table::write_all(&t, &eval).map_err(ReportError::io(&eval))?;
    Ok(report::write(run, &data, &eval, cfg, obs)?)
}

/// The dataset a run's `eval.json` was judged on.
fn recorded_dataset(run: &Path) -> Result<PathBuf, ReportError> {
    let f = run.join("eval.json");
    let no = || ReportError::Invalid {
        path: run.to_path_buf(),
        problem: "no dataset given and no eval.json naming one: pass --data".into(),
    };
    let bytes = std::fs::read(&f).map_err(|_| no())?;
    let v: serde_json::Value = serde_json::from_slice(&bytes).map_err(|_| no())?;
    v["dataset"].as_str().map(PathBuf::from).ok_or_else(no)
}

/// The report of `dir`, a demo folder or a critic run (judged first, see
/// [`write_run`]). A demo folder names its own dataset: `data` must be
/// `None` there.
pub fn write_report(
    dir: &Path,
    data: Option<&Path>,
    stride: usize,
    cfg: &ReportConfig,
    device: &Device,
    obs: &dyn Progress,
) -> Result<ReportFiles, ReportError> {
    let invalid = |problem: String| ReportError::Invalid {
        path: dir.to_path_buf(),
        problem,
    };
    if is_demo(dir) {
        if data.is_some() {
            let own = dir.join(crate::demo::DATASET);
            return Err(invalid(format!(
                "a demo folder: its dataset is {}",
                own.display()
            )));
        }
        let (data, eval) = (
            dir.join(crate::demo::DATASET),
            dir.join(crate::demo::EVALUATION),
        );
        Ok(report::write(dir, &data, &eval, cfg, obs)?)
    } else if dir.join(BEST).is_file() {
        write_run(dir, data, stride, cfg, device, obs)
    } else {
        Err(invalid(
            "neither a demo folder (dataset/ and evaluation/table.json) nor a critic run (critic.sfxc)"
                .into(),
        ))
    }
}
