//! sidefx-critic: the side effect critic `f(images, state, instruction,
//! action chunk) -> per-action scores` on burn.
//!
//! Building blocks so far: Gemma-style grouped-query attention with rotary
//! positions and a key/value cache ([`attention`]), transformer blocks with
//! RMSNorm and a gated-GELU MLP ([`block`]), a backbone whose prefix is
//! encoded once and reused ([`backbone`]), the prefix/suffix mask
//! ([`mask`]), the heads' losses and sampler ([`head`]), the critic with
//! its flow-matching and BCE heads ([`model`]), the π0/π0.5 backbone and
//! the critic on it ([`pi`]),
//! and the optimisation step ([`optim`]) and quantile normalisation ([`normalize`]).
pub use burn;

pub mod attention;
pub mod backbone;
pub mod batch;
pub mod bench;
pub mod block;
pub mod checkpoint;
pub mod curve;
pub mod data;
pub mod device;
pub mod draws;
pub mod ema;
pub mod encoder;
pub mod episode_scores;
pub mod eval;
pub mod fit;
pub mod gate;
pub mod grads;
pub mod head;
pub mod input;
pub mod judge;
pub mod mask;
pub mod model;
pub mod normalize;
pub mod optim;
pub mod parallel;
pub mod perception;
pub mod pi;
pub mod processor;
pub mod scoring;
pub mod seeding;
pub mod split;
pub mod stats_file;
pub mod stem;
pub mod train;
pub mod train_config;

#[cfg(test)]
mod candidate_tests;
#[cfg(all(test, any(feature = "vulkan", feature = "cuda")))]
mod gpu_tests;
#[cfg(test)]
mod model_tests;
#[cfg(test)]
mod perception_tests;
#[cfg(test)]
mod pipeline_tests;
#[cfg(test)]
mod privileged_tests;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod train_tests;
