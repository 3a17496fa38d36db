//! sidefx-baselines: what the paper compares the side effect critic with.
//!
//! - [`policy`]: a π0-style flow-matching action-chunk policy built from the
//!   critic's encoder and backbone, trained on side-effect-free episodes;
//!   FAIL-Detect monitors it through its observation features.
//! - [`logpzo`] and [`rnd`]: FAIL-Detect's two best scores.
//! - The conformal bands they are thresholded with live in
//!   `sidefx_core::conformal`.
pub mod error;
pub mod faildetect;
pub mod logpzo;
pub mod mlp;
pub mod policy;
pub mod policy_train;
pub mod rnd;
pub mod runner;
pub mod table;

pub use error::BaselineError;
pub use sidefx_critic::burn;

#[cfg(test)]
mod backbone_tests;
#[cfg(test)]
mod pipeline_tests;
#[cfg(test)]
mod tests;
