//! Progress bars on stderr (hidden when stderr is not a terminal): the
//! one place the CLI draws progress, for every library's observer.

use indicatif::{ProgressBar, ProgressStyle};
use sidefx_core::Progress;
use std::sync::Mutex;

pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>16} [{bar:30}] {pos}/{len} ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

/// Progress bars for training.
pub struct Bars {
    current: Mutex<Option<ProgressBar>>,
    last_val: Mutex<String>,
}

impl Bars {
    pub fn new() -> Bars {
        Bars {
            current: Mutex::new(None),
            last_val: Mutex::new(String::new()),
        }
    }

    /// Clears the bar on screen.
    pub fn finish(&self) {
        if let Some(pb) = self.current.lock().expect("bar").take() {
            pb.finish_and_clear();
        }
    }

    /// A line above the bar (or on stderr when the bar is hidden, e.g. a log file).
    fn line(&self, line: &str) {
        let cur = self.current.lock().expect("bar");
        match cur.as_ref() {
            // A hidden bar prints nothing: write the line itself so a
            // logged run shows progress.
            Some(pb) if !pb.is_hidden() => pb.println(line),
            _ => eprintln!("{line}"),
        }
    }

    fn replace(&self, pb: ProgressBar) {
        if let Some(old) = self.current.lock().expect("bar").replace(pb) {
            old.finish_and_clear();
        }
    }
    fn with(&self, f: impl FnOnce(&ProgressBar)) {
        if let Some(pb) = self.current.lock().expect("bar").as_ref() {
            f(pb);
        }
    }
}

impl Progress for Bars {
    fn loading(&self, part: &str, episodes: usize) {
        self.replace(bar(episodes as u64, part));
    }
    fn loaded_episode(&self) {
        self.with(|pb| pb.inc(1));
    }
    fn started(&self, first: usize, max: usize) {
        let pb = bar(max as u64, "training");
        pb.set_position(first as u64);
        self.replace(pb);
    }
    fn step(&self, step: usize, loss: f64) {
        let val = self.last_val.lock().expect("val").clone();
        self.with(|pb| {
            pb.set_position(step as u64);
            pb.set_message(format!("loss {loss:.4}{val}"));
        });
    }
    fn validated(&self, step: usize, what: &str, value: f64, best: f64) {
        *self.last_val.lock().expect("val") = format!(" val {what} {value:.4} (best {best:.4})");
        self.line(&format!(
            "step {step}: validation {what} {value:.4}, best {best:.4}"
        ));
    }
    fn progress(&self, part: &str, done: usize, total: usize) {
        let same = self
            .current
            .lock()
            .expect("bar")
            .as_ref()
            .is_some_and(|pb| pb.message() == part && pb.length() == Some(total as u64));
        if !same {
            self.replace(bar(total as u64, part));
        }
        self.with(|pb| pb.set_position(done as u64));
    }
}
