//! A Parquet output that starts a new file when the current one would pass a
//! size cap, numbering files as LeRobot v3.0 does: `file_index` counts up to
//! `chunks_size` files per chunk folder, then wraps to 0 in the next chunk.

use crate::error::{DatasetError, Result};
use crate::info::format_path;
use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};

pub(crate) struct RollingParquet {
    root: PathBuf,
    template: String,
    schema: SchemaRef,
    props: WriterProperties,
    cap_bytes: u64,
    chunks_size: u64,
    chunk: u64,
    file: u64,
    writer: Option<(ArrowWriter<File>, PathBuf)>,
    files_written: u64,
}

impl RollingParquet {
    pub fn new(
        root: &Path,
        template: &str,
        schema: SchemaRef,
        props: WriterProperties,
        cap_bytes: u64,
        chunks_size: u64,
    ) -> Self {
        RollingParquet {
            root: root.to_path_buf(),
            template: template.to_string(),
            schema,
            props,
            cap_bytes,
            chunks_size,
            chunk: 0,
            file: 0,
            writer: None,
            files_written: 0,
        }
    }

    /// Writes `batch` as one row group and returns the (chunk, file) it went to.
    /// The batch never straddles two files.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<(u64, u64)> {
        let at = self.place(batch.get_array_memory_size() as u64)?;
        self.write_placed(batch)?;
        Ok(at)
    }

    /// Chooses the file for a batch of about `size` bytes, closing the current
    /// file first when the batch would take it past the cap.
    pub fn place(&mut self, size: u64) -> Result<(u64, u64)> {
        if let Some((w, _)) = &self.writer {
            let used = (w.bytes_written() + w.in_progress_size()) as u64;
            if used > 0 && used + size > self.cap_bytes {
                self.close_current()?;
                self.file += 1;
                if self.file >= self.chunks_size {
                    self.file = 0;
                    self.chunk += 1;
                }
            }
        }
        Ok((self.chunk, self.file))
    }

    /// Writes `batch` into the file chosen by the last [`Self::place`].
    pub fn write_placed(&mut self, batch: &RecordBatch) -> Result<()> {
        if self.writer.is_none() {
            self.open()?;
        }
        let (w, path) = self.writer.as_mut().expect("opened above");
        w.write(batch)
            .map_err(|e| DatasetError::parquet(&*path, e))?;
        w.flush().map_err(|e| DatasetError::parquet(&*path, e))?;
        Ok(())
    }

    fn open(&mut self) -> Result<()> {
        let rel = format_path(
            &self.template,
            &[("chunk_index", &self.chunk), ("file_index", &self.file)],
        )
        .expect("writer templates are well-formed");
        let path = self.root.join(rel);
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        }
        let f = File::create(&path).map_err(|e| DatasetError::io(&path, e))?;
        let w = ArrowWriter::try_new(f, self.schema.clone(), Some(self.props.clone()))
            .map_err(|e| DatasetError::parquet(&path, e))?;
        self.writer = Some((w, path));
        self.files_written += 1;
        Ok(())
    }

    fn close_current(&mut self) -> Result<()> {
        if let Some((w, path)) = self.writer.take() {
            // The footer is written here; without it the file does not read.
            w.close().map_err(|e| DatasetError::parquet(&path, e))?;
        }
        Ok(())
    }

    /// Closes the last file; returns how many files were written.
    pub fn finish(mut self) -> Result<u64> {
        self.close_current()?;
        Ok(self.files_written)
    }
}
