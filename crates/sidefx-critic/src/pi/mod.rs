//! The π0 / π0.5 backbone: PaliGemma (SigLIP and Gemma) in the hub's
//! naming, so the published weights load by name (see `load`).

pub mod bench;
pub mod cache;
pub mod critic;
pub mod gemma;
pub mod joint;
pub mod layout;
pub mod load;
pub mod model;
pub mod paligemma;
pub mod precision;
pub mod prompt;
pub mod setup;
pub mod siglip;

#[cfg(test)]
mod critic_tests;
#[cfg(test)]
mod model_tests;
#[cfg(test)]
mod pipeline_tests;
#[cfg(test)]
mod prompt_tests;
#[cfg(test)]
mod test_files;
#[cfg(test)]
mod tests;
