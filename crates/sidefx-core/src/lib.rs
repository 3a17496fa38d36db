//! The shared vocabulary of sidefx: the side-effect taxonomy, per-step labels,
//! action-chunk windows and the chunk-level metrics the paper reports.
//!
//! Nothing here knows about file formats, physics or neural networks.

pub mod atomic;
pub mod conformal;
pub mod label;
pub mod metrics;
pub mod progress;
pub mod record;
pub mod taxonomy;
pub mod window;

pub use atomic::write_atomic;
pub use label::{LabelError, StepLabel};
pub use progress::{Progress, Quiet};
pub use record::{EvalEpisodes, EvaluationRecord, FlowStart};
pub use taxonomy::SideEffectKind;
pub use window::{
    ChunkLabel, ChunkWindow, DEFAULT_HORIZON, EndPolicy, KindSet, WindowConfig, WindowError,
    episode_chunk_labels,
};
