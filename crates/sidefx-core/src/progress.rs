//! What long work reports as it goes: loading, training, validating,
//! scoring. Libraries call it; the CLI draws it (progress bars), tests and
//! servers pass [`Quiet`].

/// Receives the progress of long work. Every method has a silent default,
/// so an implementation listens only to what it shows.
pub trait Progress: Sync {
    /// Loading `episodes` episodes for `part` ("training", "validation", ...).
    fn loading(&self, _part: &str, _episodes: usize) {}
    /// One more episode of the current part is loaded.
    fn loaded_episode(&self) {}
    /// A training run starts at `first_step` of `max_steps`.
    fn started(&self, _first_step: usize, _max_steps: usize) {}
    /// Training step `step` (1-based) ended with this batch loss.
    fn step(&self, _step: usize, _loss: f64) {}
    /// A validation at `step` measured `what` ("MCC", "loss"): its value and
    /// the best so far.
    fn validated(&self, _step: usize, _what: &str, _value: f64, _best: f64) {}
    /// Other long work (scoring, evaluating): `done` of `total` in `part`.
    fn progress(&self, _part: &str, _done: usize, _total: usize) {}
    /// Asked after each checkpoint; `true` ends the run there, resumable.
    fn should_stop(&self) -> bool {
        false
    }
}

/// Progress that shows nothing.
pub struct Quiet;
impl Progress for Quiet {}
