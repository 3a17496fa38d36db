//! Errors of the baselines: training and loading the policy and
//! FAIL-Detect, and building Table I, each naming the file or setting at
//! fault.

use sidefx_critic::checkpoint::CheckpointError;
use sidefx_critic::data::DataError;
use sidefx_critic::split::SplitError;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Split(#[from] SplitError),
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error(transparent)]
    Dataset(#[from] sidefx_dataset::DatasetError),
    #[error(transparent)]
    Conformal(#[from] sidefx_core::conformal::ConformalError),
    #[error("{0}")]
    Config(String),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
}
