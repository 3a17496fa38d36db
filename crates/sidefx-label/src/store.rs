//! The label file behind the page: every edit names one interval (or one
//! episode's review mark), is applied to the file as it is on disk now, and
//! is written at once through a temporary file and a rename. Two tabs on
//! one file therefore never corrupt it, and neither loses the other's
//! other intervals: the last write to an interval wins.

use sidefx_dataset::label_file::{EpisodeLabels, Interval, LabelFile};
use sidefx_dataset::{Dataset, DatasetError};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// An edit the page sends.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
pub enum Edit {
    /// Adds the interval, or replaces the one with its id.
    Put {
        interval: Interval,
    },
    Delete {
        id: String,
    },
    Review {
        reviewed: bool,
    },
}

pub struct Store {
    path: PathBuf,
    /// Serialises this server's writers; other processes are covered by
    /// re-reading the file before each edit.
    lock: Mutex<()>,
    lengths: Vec<u64>,
}

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("{0}")]
    Bad(String),
}

impl Store {
    /// The label file at `path` for `ds`, created from the dataset's own
    /// labels when it does not exist yet.
    pub fn open(ds: &Dataset, path: &Path) -> Result<Self, StoreError> {
        if !path.exists() {
            sidefx_dataset::relabel::export(ds)?.write(path)?;
        }
        let file = LabelFile::read(path)?;
        let lengths: Vec<u64> = ds.episodes().iter().map(|e| e.length).collect();
        if file.episodes.len() != lengths.len() {
            return Err(StoreError::Bad(format!(
                "{}: labels for {} episodes; {} has {}",
                path.display(),
                file.episodes.len(),
                ds.root().display(),
                lengths.len()
            )));
        }
        Ok(Store {
            path: path.to_path_buf(),
            lock: Mutex::new(()),
            lengths,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn read(&self) -> Result<LabelFile, StoreError> {
        Ok(LabelFile::read(&self.path)?)
    }

    /// Applies `edit` to episode `episode` by `who` at `when`; returns the
    /// episode's labels as saved.
    pub fn apply(
        &self,
        episode: u64,
        edit: Edit,
        who: Option<&str>,
        when: &str,
    ) -> Result<EpisodeLabels, StoreError> {
        let _guard = self.lock.lock().unwrap_or_else(|e| e.into_inner());
        let len = *self
            .lengths
            .get(episode as usize)
            .ok_or_else(|| StoreError::Bad(format!("episode {episode} does not exist")))?;
        let mut file = LabelFile::read(&self.path)?;
        let ep = &mut file.episodes[episode as usize];
        match edit {
            Edit::Put { mut interval } => {
                if interval.last >= len || interval.first > interval.last {
                    return Err(StoreError::Bad(format!(
                        "episode {episode}: frames {}..={} outside its {len} frames",
                        interval.first, interval.last
                    )));
                }
                interval.labeled_by = who.map(String::from);
                interval.labeled_at = Some(when.to_string());
                match ep.intervals.iter_mut().find(|i| i.id == interval.id) {
                    Some(old) => *old = interval,
                    None => ep.intervals.push(interval),
                }
                ep.intervals
                    .sort_by(|a, b| (a.first, &a.id).cmp(&(b.first, &b.id)));
            }
            Edit::Delete { id } => ep.intervals.retain(|i| i.id != id),
            Edit::Review { reviewed } => ep.reviewed = reviewed,
        }
        ep.labeled_by = who.map(String::from);
        ep.labeled_at = Some(when.to_string());
        // Another episode may hold an interval of this id: ids are unique
        // in the file, so the check runs on the whole of it.
        file.check(&self.path)
            .map_err(|e| StoreError::Bad(e.to_string()))?;
        file.frame_labels(episode, len, &self.path)
            .map_err(|e| StoreError::Bad(e.to_string()))?;
        file.write(&self.path)?;
        Ok(file.episodes[episode as usize].clone())
    }
}
