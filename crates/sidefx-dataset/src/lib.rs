//! LeRobot datasets for sidefx: write v3.0, read v2.1 and v3.0, lazily.
//!
//! Side-effect labels are ordinary features (`side_effect`, `side_effect.kind`,
//! see [`labels`]), so a dataset written here opens in LeRobot and Hugging
//! Face `datasets` unchanged, and a robot team's own recordings open here.

pub mod bench;
pub mod candidates;
mod columns;
pub mod error;
pub mod features;
pub mod image;
pub mod info;
pub mod label_file;
pub mod labels;
pub mod merge;
pub mod reader;
pub mod relabel;
pub mod rewrite;
pub mod schema;
pub mod stats;
pub mod summary;
pub mod synthetic;
pub mod validate;
pub mod value;
pub mod video;
pub mod writer;

pub use error::{DatasetError, Location, Problem, Result};
pub use features::{DType, Feature, Features};
pub use image::{EncodedImage, ImageValue, RgbImage};
pub use info::{Info, Version};
pub use reader::{Columns, Dataset, EpisodeInfo, Frame, VideoFrameRef};
pub use value::{NumericVec, Value, Values};
pub use writer::{DatasetWriter, EpisodeSummary, WriteSummary, WriterConfig};
