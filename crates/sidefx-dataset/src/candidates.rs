//! Candidate chunks: alternative action chunks proposed at recorded frames,
//! each with its own per-action labels — what a simulator that can fork
//! the world knows and no recording does. Stored inside the dataset folder
//! as one Parquet table, [`CANDIDATES_FILE`], which LeRobot ignores (it reads
//! only what `info.json` names). The observation of a candidate is the
//! recorded frame it was proposed at, so nothing is stored twice.
//!
//! Columns, one row per candidate:
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `episode_index`, `frame_index` | int64 | the recorded frame the chunk starts at |
//! | `candidate_index` | int64 | 0, 1, … within the frame |
//! | `proposer` | string | what proposed it (`oracle`, `lower`, …) |
//! | `action` | `[H][D]` float32 | the chunk, in the dataset's action units |
//! | `action.tool_tip` | `[H][3]` float32, optional | the tool tip each action commands |
//! | `side_effect` | `[H]` bool | action `i` causes a side effect |
//! | `side_effect.kind` | `[H]` int64 | its kind's id, −1 for none (as the frame labels) |

use crate::error::{DatasetError, Location, Problem, Result};
use crate::features::{ACTION, TOOL_TIP};
use crate::labels::{SIDE_EFFECT, SIDE_EFFECT_KIND};
use arrow_array::builder::{
    BooleanBuilder, FixedSizeListBuilder, Float32Builder, Int64Builder, StringBuilder,
};
use arrow_array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    StringArray,
};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use sidefx_core::StepLabel;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The table, relative to the dataset root.
pub const CANDIDATES_FILE: &str = "candidates/chunk-000/file-000.parquet";

/// One candidate chunk.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub episode: u64,
    pub frame: u64,
    pub candidate: u32,
    pub proposer: String,
    /// `H × action_dim`, row by row.
    pub actions: Vec<f32>,
    /// `H × 3` tool tips, or empty.
    pub tool_tip: Vec<f32>,
    /// One per action.
    pub labels: Vec<StepLabel>,
}

impl Candidate {
    pub fn is_positive(&self) -> bool {
        self.labels.iter().any(|l| l.is_positive())
    }
}

/// Every candidate of a dataset, in (episode, frame, candidate) order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CandidateTable {
    pub horizon: usize,
    pub action_dim: usize,
    /// Whether rows carry tool tips.
    pub tool_tip: bool,
    pub rows: Vec<Candidate>,
}

fn invalid(path: &Path, row: Option<usize>, field: &str, detail: String) -> DatasetError {
    let mut at = Location::file(path).with_field(field);
    if let Some(r) = row {
        at = at.with_field(format!("{field} (row {r})"));
    }
    DatasetError::invalid(Problem::ShapeMismatch, at, detail)
}

impl CandidateTable {
    /// Rows of one episode, as a range of [`CandidateTable::rows`].
    pub fn episode(&self, episode: u64) -> std::ops::Range<usize> {
        let lo = self.rows.partition_point(|r| r.episode < episode);
        let hi = self.rows.partition_point(|r| r.episode <= episode);
        lo..hi
    }

    fn check_shapes(&self, path: &Path) -> Result<()> {
        self.check_rows(path, &self.rows)
    }

    /// `rows` have this table's shape (checked before a write, so nothing
    /// malformed reaches the file).
    fn check_rows(&self, path: &Path, rows: &[Candidate]) -> Result<()> {
        for (i, r) in rows.iter().enumerate() {
            let bad = |field: &str, detail: String| Err(invalid(path, Some(i), field, detail));
            if r.actions.len() != self.horizon * self.action_dim {
                return bad(
                    ACTION,
                    format!(
                        "{} values for {} actions of {}",
                        r.actions.len(),
                        self.horizon,
                        self.action_dim
                    ),
                );
            }
            let tips = if self.tool_tip { self.horizon * 3 } else { 0 };
            if r.tool_tip.len() != tips {
                return bad(
                    TOOL_TIP,
                    format!("{} values, expected {tips}", r.tool_tip.len()),
                );
            }
            if r.labels.len() != self.horizon {
                return bad(
                    SIDE_EFFECT,
                    format!("{} labels for {} actions", r.labels.len(), self.horizon),
                );
            }
            if let Some(v) = r.actions.iter().chain(&r.tool_tip).find(|v| !v.is_finite()) {
                return bad(ACTION, format!("{v} is not finite"));
            }
        }
        Ok(())
    }

    /// Writes the table under `root` (a dataset folder, possibly still being
    /// written) as [`CANDIDATES_FILE`], through a temporary name.
    pub fn write(&self, root: &Path) -> Result<PathBuf> {
        let mut w = CandidateWriter::create(root, self.horizon, self.action_dim, self.tool_tip)?;
        w.write(&self.rows)?;
        w.finish()
    }

    /// Reads the table of the dataset at `root`; `None` when it has none.
    pub fn read(root: &Path) -> Result<Option<CandidateTable>> {
        let path = root.join(CANDIDATES_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let file = std::fs::File::open(&path).map_err(|source| DatasetError::Io {
            path: path.clone(),
            source,
        })?;
        let parquet = |source| DatasetError::Parquet {
            path: path.clone(),
            source,
        };
        let reader = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(parquet)?
            .build()
            .map_err(parquet)?;
        let mut table = CandidateTable::default();
        let mut first = true;
        for batch in reader {
            let batch = batch.map_err(|source| DatasetError::Arrow {
                path: path.clone(),
                source,
            })?;
            read_batch(&path, &batch, &mut table, &mut first)?;
        }
        table.check_shapes(&path)?;
        let sorted = table.rows.windows(2).all(|w| {
            (w[0].episode, w[0].frame, w[0].candidate) < (w[1].episode, w[1].frame, w[1].candidate)
        });
        if !sorted {
            return Err(DatasetError::invalid(
                Problem::IndexMismatch,
                Location::file(&path),
                "rows are not in (episode, frame, candidate) order, or one is repeated",
            ));
        }
        Ok(Some(table))
    }
}

/// Writes a candidate table one group of rows at a time (an episode's, as
/// they are generated), to a temporary name renamed by [`CandidateWriter::finish`].
pub struct CandidateWriter {
    shape: CandidateTable,
    path: PathBuf,
    tmp: PathBuf,
    writer: ArrowWriter<std::fs::File>,
}

impl CandidateWriter {
    pub fn create(
        root: &Path,
        horizon: usize,
        action_dim: usize,
        tool_tip: bool,
    ) -> Result<CandidateWriter> {
        let path = root.join(CANDIDATES_FILE);
        let shape = CandidateTable {
            horizon,
            action_dim,
            tool_tip,
            rows: Vec::new(),
        };
        let schema = shape.batch(&path, &[])?.schema();
        let dir = path.parent().expect("the file is in a folder");
        std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let tmp = path.with_extension("parquet.partial");
        let file = std::fs::File::create(&tmp).map_err(|source| DatasetError::Io {
            path: tmp.clone(),
            source,
        })?;
        let props = parquet::file::properties::WriterProperties::builder()
            .set_compression(parquet::basic::Compression::SNAPPY)
            .build();
        let writer = ArrowWriter::try_new(file, schema, Some(props)).map_err(|source| {
            DatasetError::Parquet {
                path: path.clone(),
                source,
            }
        })?;
        Ok(CandidateWriter {
            shape,
            path,
            tmp,
            writer,
        })
    }

    /// Appends rows (checked for shape) as one row group.
    pub fn write(&mut self, rows: &[Candidate]) -> Result<()> {
        if rows.is_empty() {
            return Ok(());
        }
        let batch = self.shape.batch(&self.path, rows)?;
        self.writer
            .write(&batch)
            .and_then(|_| self.writer.flush())
            .map_err(|source| DatasetError::Parquet {
                path: self.path.clone(),
                source,
            })
    }

    /// Closes the file and gives it its name.
    pub fn finish(self) -> Result<PathBuf> {
        self.writer
            .close()
            .map_err(|source| DatasetError::Parquet {
                path: self.path.clone(),
                source,
            })?;
        std::fs::rename(&self.tmp, &self.path).map_err(|source| DatasetError::Io {
            path: self.path.clone(),
            source,
        })?;
        Ok(self.path)
    }
}

impl CandidateTable {
    /// `rows` as a record batch of this table's shape.
    fn batch(&self, path: &Path, rows: &[Candidate]) -> Result<RecordBatch> {
        self.check_rows(path, rows)?;
        let (h, d) = (self.horizon as i32, self.action_dim as i32);
        let n = rows.len();
        let mut episode = Int64Builder::with_capacity(n);
        let mut frame = Int64Builder::with_capacity(n);
        let mut candidate = Int64Builder::with_capacity(n);
        let mut proposer = StringBuilder::new();
        let nested = |inner: i32| {
            FixedSizeListBuilder::new(FixedSizeListBuilder::new(Float32Builder::new(), inner), h)
        };
        let mut action = nested(d);
        let mut tip = nested(3);
        let mut se = FixedSizeListBuilder::new(BooleanBuilder::new(), h);
        let mut kind = FixedSizeListBuilder::new(Int64Builder::new(), h);
        for r in rows {
            episode.append_value(r.episode as i64);
            frame.append_value(r.frame as i64);
            candidate.append_value(r.candidate as i64);
            proposer.append_value(&r.proposer);
            for row in r.actions.chunks_exact(self.action_dim) {
                action.values().values().append_slice(row);
                action.values().append(true);
            }
            action.append(true);
            if self.tool_tip {
                for row in r.tool_tip.chunks_exact(3) {
                    tip.values().values().append_slice(row);
                    tip.values().append(true);
                }
                tip.append(true);
            }
            for l in &r.labels {
                se.values().append_value(l.is_positive());
                kind.values().append_value(l.stored_kind_id());
            }
            se.append(true);
            kind.append(true);
        }
        let mut columns: Vec<(&str, ArrayRef)> = vec![
            ("episode_index", Arc::new(episode.finish())),
            ("frame_index", Arc::new(frame.finish())),
            ("candidate_index", Arc::new(candidate.finish())),
            ("proposer", Arc::new(proposer.finish())),
            (ACTION, Arc::new(action.finish())),
        ];
        if self.tool_tip {
            columns.push((TOOL_TIP, Arc::new(tip.finish())));
        }
        columns.push((SIDE_EFFECT, Arc::new(se.finish())));
        columns.push((SIDE_EFFECT_KIND, Arc::new(kind.finish())));
        RecordBatch::try_from_iter(columns).map_err(|source| DatasetError::Arrow {
            path: path.to_path_buf(),
            source,
        })
    }
}

fn column<'a, T: 'static>(path: &Path, batch: &'a RecordBatch, name: &str) -> Result<&'a T> {
    batch
        .column_by_name(name)
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::SchemaMismatch,
                Location::file(path).with_field(name),
                "missing column",
            )
        })?
        .as_any()
        .downcast_ref::<T>()
        .ok_or_else(|| {
            DatasetError::invalid(
                Problem::DtypeMismatch,
                Location::file(path).with_field(name),
                "another type than the candidates table's",
            )
        })
}

/// `[n][inner]` floats of a nested fixed-size list column, flat.
fn nested_floats(path: &Path, batch: &RecordBatch, name: &str) -> Result<(Vec<f32>, usize, usize)> {
    let outer = column::<FixedSizeListArray>(path, batch, name)?;
    let inner = outer
        .values()
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .ok_or_else(|| invalid(path, None, name, "not a list of lists".into()))?;
    let values = inner
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .ok_or_else(|| invalid(path, None, name, "not float32".into()))?;
    Ok((
        values.values().to_vec(),
        outer.value_length() as usize,
        inner.value_length() as usize,
    ))
}

fn read_batch(
    path: &Path,
    batch: &RecordBatch,
    table: &mut CandidateTable,
    first: &mut bool,
) -> Result<()> {
    let episode = column::<Int64Array>(path, batch, "episode_index")?;
    let frame = column::<Int64Array>(path, batch, "frame_index")?;
    let candidate = column::<Int64Array>(path, batch, "candidate_index")?;
    let proposer = column::<StringArray>(path, batch, "proposer")?;
    let (actions, h, d) = nested_floats(path, batch, ACTION)?;
    let tips = match batch.column_by_name(TOOL_TIP) {
        Some(_) => Some(nested_floats(path, batch, TOOL_TIP)?.0),
        None => None,
    };
    let se = column::<FixedSizeListArray>(path, batch, SIDE_EFFECT)?;
    let kind = column::<FixedSizeListArray>(path, batch, SIDE_EFFECT_KIND)?;
    let se_values = se
        .values()
        .as_any()
        .downcast_ref::<BooleanArray>()
        .ok_or_else(|| invalid(path, None, SIDE_EFFECT, "not bool".into()))?;
    let kind_values = kind
        .values()
        .as_any()
        .downcast_ref::<Int64Array>()
        .ok_or_else(|| invalid(path, None, SIDE_EFFECT_KIND, "not int64".into()))?;
    if se.value_length() as usize != h || kind.value_length() as usize != h {
        return Err(invalid(
            path,
            None,
            SIDE_EFFECT,
            format!("labels for {} actions, chunks of {h}", se.value_length()),
        ));
    }
    if *first {
        (table.horizon, table.action_dim, table.tool_tip) = (h, d, tips.is_some());
        *first = false;
    } else if (table.horizon, table.action_dim, table.tool_tip) != (h, d, tips.is_some()) {
        return Err(invalid(
            path,
            None,
            ACTION,
            "row groups of different shapes".into(),
        ));
    }
    for i in 0..batch.num_rows() {
        let labels = (0..h)
            .map(|j| {
                let k = i * h + j;
                StepLabel::from_stored(se_values.value(k), kind_values.value(k)).map_err(|e| {
                    DatasetError::invalid(
                        Problem::BadLabel,
                        Location::file(path)
                            .with_field(format!("{SIDE_EFFECT_KIND} (row {i}, action {j})")),
                        e.to_string(),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let (Ok(e), Ok(f), Ok(c)) = (
            u64::try_from(episode.value(i)),
            u64::try_from(frame.value(i)),
            u32::try_from(candidate.value(i)),
        ) else {
            return Err(DatasetError::invalid(
                Problem::OutOfRange,
                Location::file(path).with_field(format!("row {i}")),
                "a negative index",
            ));
        };
        table.rows.push(Candidate {
            episode: e,
            frame: f,
            candidate: c,
            proposer: proposer.value(i).to_string(),
            actions: actions[i * h * d..(i + 1) * h * d].to_vec(),
            tool_tip: tips
                .as_ref()
                .map_or_else(Vec::new, |t| t[i * h * 3..(i + 1) * h * 3].to_vec()),
            labels,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use sidefx_core::SideEffectKind;

    fn table(tool_tip: bool) -> CandidateTable {
        let h = 4;
        let rows = (0..6u32)
            .map(|i| Candidate {
                episode: (i / 3) as u64,
                frame: 10,
                candidate: i % 3,
                proposer: if i % 3 == 0 { "oracle" } else { "lower" }.into(),
                actions: (0..h * 2).map(|v| v as f32 + i as f32).collect(),
                tool_tip: if tool_tip { vec![0.5; h * 3] } else { vec![] },
                labels: (0..h)
                    .map(|j| {
                        if i % 3 == 1 && j >= 2 {
                            StepLabel::positive(SideEffectKind::Collision)
                        } else {
                            StepLabel::CLEAN
                        }
                    })
                    .collect(),
            })
            .collect();
        CandidateTable {
            horizon: h,
            action_dim: 2,
            tool_tip,
            rows,
        }
    }

    #[test]
    fn a_table_reads_back_as_written_with_or_without_tool_tips() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(CandidateTable::read(dir.path()).unwrap(), None);
        for tips in [false, true] {
            let t = table(tips);
            t.write(dir.path()).unwrap();
            let back = CandidateTable::read(dir.path()).unwrap().unwrap();
            assert_eq!(back, t);
            assert_eq!(back.episode(1), 3..6);
            assert_eq!(back.episode(7), 6..6);
            assert!(back.rows[1].is_positive() && !back.rows[0].is_positive());
        }
    }

    #[test]
    fn bad_tables_are_refused_naming_the_file_and_row() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = table(false);
        t.rows[2].actions.pop();
        let e = t.write(dir.path()).unwrap_err().to_string();
        assert!(e.contains(CANDIDATES_FILE) && e.contains("row 2"), "{e}");
        let mut t = table(false);
        t.rows.swap(0, 1);
        t.write(dir.path()).unwrap();
        let e = CandidateTable::read(dir.path()).unwrap_err().to_string();
        assert!(e.contains("order"), "{e}");
    }
}
