//! One open Parquet data file: its footer and page index read once, then any
//! run of rows read by seeking straight to the pages that hold them.

use crate::error::{DatasetError, Result};
use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder, RowSelection,
    RowSelector,
};
use parquet::file::metadata::PageIndexPolicy;
use std::collections::{HashMap, VecDeque};
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

pub(crate) struct DataFile {
    pub path: PathBuf,
    meta: ArrowReaderMetadata,
    /// First row of each row group, plus the total row count at the end.
    group_starts: Vec<u64>,
}

impl DataFile {
    pub fn open(path: &Path) -> Result<Self> {
        let file = File::open(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                DatasetError::invalid(
                    crate::Problem::MissingFile,
                    crate::Location::file(path),
                    "data file is missing",
                )
            } else {
                DatasetError::io(path, e)
            }
        })?;
        let options = ArrowReaderOptions::new().with_page_index_policy(PageIndexPolicy::Optional);
        let meta = ArrowReaderMetadata::load(&file, options)
            .map_err(|e| DatasetError::parquet(path, e))?;
        let mut group_starts = vec![0u64];
        for rg in meta.metadata().row_groups() {
            group_starts.push(group_starts.last().unwrap() + rg.num_rows() as u64);
        }
        Ok(DataFile {
            path: path.to_path_buf(),
            meta,
            group_starts,
        })
    }

    pub fn schema(&self) -> &SchemaRef {
        self.meta.schema()
    }

    pub fn num_rows(&self) -> u64 {
        *self.group_starts.last().unwrap()
    }

    /// Root column indices of `names` in this file (absent names are skipped).
    pub fn column_indices(&self, names: &[&str]) -> Vec<usize> {
        names
            .iter()
            .filter_map(|n| self.schema().index_of(n).ok())
            .collect()
    }

    /// Rows `start .. start + count` of the given root columns.
    pub fn read_rows(&self, start: u64, count: u64, columns: &[usize]) -> Result<Vec<RecordBatch>> {
        let end = start + count;
        if end > self.num_rows() {
            return Err(DatasetError::invalid(
                crate::Problem::OutOfRange,
                crate::Location::file(&self.path),
                format!(
                    "rows {start}..{end} requested, file has {}",
                    self.num_rows()
                ),
            ));
        }
        if count == 0 {
            return Ok(Vec::new());
        }
        let first = self.group_starts.partition_point(|&s| s <= start) - 1;
        let last = self.group_starts.partition_point(|&s| s < end) - 1;
        let groups: Vec<usize> = (first..=last).collect();
        let skip = start - self.group_starts[first];
        let mut selectors = vec![
            RowSelector::skip(skip as usize),
            RowSelector::select(count as usize),
        ];
        let tail = self.group_starts[last + 1] - end;
        if tail > 0 {
            selectors.push(RowSelector::skip(tail as usize));
        }
        let file = File::open(&self.path).map_err(|e| DatasetError::io(&self.path, e))?;
        let mask = ProjectionMask::roots(
            self.meta.metadata().file_metadata().schema_descr(),
            columns.iter().copied(),
        );
        let reader = ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.meta.clone())
            .with_row_groups(groups)
            .with_row_selection(RowSelection::from(selectors))
            .with_projection(mask)
            .with_batch_size(count.min(8192) as usize)
            .build()
            .map_err(|e| DatasetError::parquet(&self.path, e))?;
        reader
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| DatasetError::arrow(&self.path, e))
    }
}

/// Recently used data files; bounded so that walking thousands of v2.1
/// episode files keeps memory flat.
pub(crate) struct FileCache {
    capacity: usize,
    inner: Mutex<CacheEntries>,
}

/// Open files by path, and paths in the order they were opened.
type CacheEntries = (HashMap<PathBuf, Arc<DataFile>>, VecDeque<PathBuf>);

impl FileCache {
    pub fn new(capacity: usize) -> Self {
        FileCache {
            capacity,
            inner: Mutex::new((HashMap::new(), VecDeque::new())),
        }
    }

    pub fn get(&self, path: &Path) -> Result<Arc<DataFile>> {
        {
            let mut g = self.inner.lock().expect("cache lock");
            let (map, order) = &mut *g;
            if let Some(f) = map.get(path).cloned() {
                // Most recently used goes to the back, last to be evicted.
                if let Some(pos) = order.iter().position(|p| p == path) {
                    let p = order.remove(pos).expect("found");
                    order.push_back(p);
                }
                return Ok(f);
            }
        }
        // Opened outside the lock: another thread may open it too, harmlessly.
        let f = Arc::new(DataFile::open(path)?);
        let mut g = self.inner.lock().expect("cache lock");
        let (map, order) = &mut *g;
        if map.insert(path.to_path_buf(), f.clone()).is_none() {
            order.push_back(path.to_path_buf());
        }
        while order.len() > self.capacity {
            if let Some(old) = order.pop_front() {
                map.remove(&old);
            }
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_array::Int64Array;
    use arrow_schema::{DataType, Field, Schema};
    use parquet::arrow::ArrowWriter;
    use parquet::file::properties::WriterProperties;

    #[test]
    fn row_ranges_across_row_groups() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rows.parquet");
        let schema = Arc::new(Schema::new(vec![Field::new("x", DataType::Int64, false)]));
        let props = WriterProperties::builder()
            .set_max_row_group_row_count(Some(3))
            .build();
        let mut w = ArrowWriter::try_new(File::create(&path).unwrap(), schema.clone(), Some(props))
            .unwrap();
        let batch =
            RecordBatch::try_new(schema, vec![Arc::new(Int64Array::from_iter_values(0..10))])
                .unwrap();
        w.write(&batch).unwrap();
        w.close().unwrap();
        let f = DataFile::open(&path).unwrap();
        assert_eq!(f.num_rows(), 10);
        assert_eq!(f.group_starts, vec![0, 3, 6, 9, 10]);
        for (start, count) in [(0, 10), (2, 6), (3, 3), (9, 1), (4, 0)] {
            let got: Vec<i64> = f
                .read_rows(start, count, &[0])
                .unwrap()
                .iter()
                .flat_map(|b| {
                    b.column(0)
                        .as_any()
                        .downcast_ref::<Int64Array>()
                        .unwrap()
                        .values()
                        .to_vec()
                })
                .collect();
            assert_eq!(
                got,
                (start as i64..(start + count) as i64).collect::<Vec<_>>(),
                "{start}+{count}"
            );
        }
        assert!(f.read_rows(8, 3, &[0]).is_err());
    }
}
