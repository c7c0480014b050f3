//! Parquet files of the store: zstd, schema tag and configuration in the key-value metadata,
//! written atomically; read back with the schema checked.
use crate::artifact::{Artifact, CONFIG_KEY, SCHEMA_KEY};
use crate::runtime::atomic::write_atomic;
use crate::{Error, Result};
use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{WriterProperties, WriterPropertiesBuilder};
use std::fs::File;
use std::path::Path;

/// Options of a Parquet write.
#[derive(Debug, Clone)]
pub struct WriteOptions {
    /// Rows per row group (the unit a streaming reader loads at once).
    pub row_group_rows: usize,
    /// zstd level.
    pub zstd_level: i32,
    /// The producing stage's configuration as JSON, stored under [`CONFIG_KEY`].
    pub config_json: String,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            row_group_rows: 128 * 1024,
            zstd_level: 3,
            config_json: "{}".into(),
        }
    }
}

/// Writes `batches` (all of `schema`) to `path` atomically and returns the row count. The
/// schema's [`SCHEMA_KEY`] metadata and the configuration go into the file's key-value metadata.
pub fn write_batches(
    path: &Path,
    schema: &SchemaRef,
    batches: &[RecordBatch],
    options: &WriteOptions,
) -> Result<u64> {
    write_stream(
        path,
        schema,
        options,
        |p| p,
        |sink| {
            for batch in batches {
                sink.write(batch)?;
            }
            Ok(())
        },
    )
    .map(|(rows, ())| rows)
}

/// The receiving end of [`write_stream`]: batches written here go to the file in order.
pub struct BatchSink<'a, W: std::io::Write + Send> {
    writer: ArrowWriter<W>,
    path: &'a Path,
    rows: u64,
}

impl<W: std::io::Write + Send> BatchSink<'_, W> {
    /// Appends one batch (of the stream's schema).
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        self.rows += batch.num_rows() as u64;
        self.writer.write(batch).map_err(|source| Error::Parquet {
            path: self.path.to_path_buf(),
            source,
        })
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }
}

/// Writes `path` atomically from batches produced one at a time by `fill` (so a large file
/// never has to be in memory at once), like [`write_batches`]; `tune` may adjust the writer
/// properties (per-column encodings, dictionary) on top of the compression, row-group size and
/// metadata of `options`. Returns the row count and `fill`'s value. On any error nothing is left.
pub fn write_stream<T>(
    path: &Path,
    schema: &SchemaRef,
    options: &WriteOptions,
    tune: impl FnOnce(WriterPropertiesBuilder) -> WriterPropertiesBuilder,
    fill: impl FnOnce(&mut BatchSink<'_, &mut std::io::BufWriter<File>>) -> Result<T>,
) -> Result<(u64, T)> {
    let parquet_err = |source| Error::Parquet {
        path: path.to_path_buf(),
        source,
    };
    let level = ZstdLevel::try_new(options.zstd_level).map_err(parquet_err)?;
    let mut kv = vec![KeyValue::new(
        CONFIG_KEY.to_string(),
        options.config_json.clone(),
    )];
    if let Some(tag) = schema.metadata().get(SCHEMA_KEY) {
        kv.push(KeyValue::new(SCHEMA_KEY.to_string(), tag.clone()));
    }
    let props = tune(
        WriterProperties::builder()
            .set_compression(Compression::ZSTD(level))
            .set_max_row_group_row_count(Some(options.row_group_rows.max(1)))
            .set_key_value_metadata(Some(kv)),
    )
    .build();
    write_atomic(path, |w| {
        let writer = ArrowWriter::try_new(w, schema.clone(), Some(props)).map_err(parquet_err)?;
        let mut sink = BatchSink {
            writer,
            path,
            rows: 0,
        };
        let value = fill(&mut sink)?;
        let rows = sink.rows;
        sink.writer.close().map_err(parquet_err)?;
        Ok((rows, value))
    })
}

/// Opens `path` as a reader builder after checking it against `artifact` (schema tag and
/// columns) and, where the file lies in a store whose manifest records it, its size and BLAKE3
/// hash against that record ([`crate::runtime::manifest::verify_recorded`]: a flipped byte is caught
/// before any value is used); errors name the file.
pub fn open_checked(
    path: &Path,
    artifact: &Artifact,
) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    crate::runtime::manifest::verify_recorded(path, None)?;
    open_unverified(path, artifact)
}

/// [`open_checked`] without the check against the manifest, for callers that verified the
/// content themselves (`rhp-check`) or read files outside a store.
pub fn open_unverified(
    path: &Path,
    artifact: &Artifact,
) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(file).map_err(|source| Error::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
    let tag = key_value(
        builder.metadata().file_metadata().key_value_metadata(),
        SCHEMA_KEY,
    );
    artifact.validate(path, tag.as_deref(), builder.schema())?;
    Ok(builder)
}

/// Runs `decode` (a Parquet read of `path`) and turns a panic of the decoder into an error
/// naming the file: parquet 60.2 panics on some corrupt pages (an out-of-bounds index in its
/// BYTE_STREAM_SPLIT decoder, found by the fuzz drivers) instead of returning an error.
///
/// Generic over the caller's error type, so that other crates' readers (the windows loader)
/// take the same guard.
pub fn guard_decode<T, E: From<Error>>(
    path: &Path,
    decode: impl FnOnce() -> std::result::Result<T, E>,
) -> std::result::Result<T, E> {
    crate::runtime::guard::catch_panic(decode).unwrap_or_else(|message| {
        Err(Error::Schema {
            path: path.to_path_buf(),
            message: format!("corrupt Parquet data: the decoder failed ({message})"),
        }
        .into())
    })
}

/// Reads every batch of `path` after checking it against `artifact` (a panic of the Parquet
/// decoder on corrupt data is an error naming the file, see [`guard_decode`]).
pub fn read_checked(path: &Path, artifact: &Artifact) -> Result<Vec<RecordBatch>> {
    guard_decode(path, || read_checked_unguarded(path, artifact))
}

fn read_checked_unguarded(path: &Path, artifact: &Artifact) -> Result<Vec<RecordBatch>> {
    let reader = open_checked(path, artifact)?
        .with_batch_size(64 * 1024)
        .build()
        .map_err(|source| Error::Parquet {
            path: path.to_path_buf(),
            source,
        })?;
    reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|source| Error::Arrow {
            context: path.display().to_string(),
            source,
        })
}

/// Looks a key up in Parquet key-value metadata.
pub fn key_value(kv: Option<&Vec<KeyValue>>, key: &str) -> Option<String> {
    kv?.iter()
        .find(|e| e.key == key)
        .and_then(|e| e.value.clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifact::col;
    use arrow::array::{Float64Array, Int64Array};
    use arrow::datatypes::DataType;
    use std::sync::Arc;

    #[test]
    fn round_trip_keeps_tag_config_and_values() {
        let artifact = Artifact {
            name: "demo",
            version: 1,
            columns: vec![
                col("id", DataType::Int64, false, "", "id"),
                col("x", DataType::Float64, false, "m", "x"),
            ],
        };
        let schema = Arc::new(artifact.schema());
        let batch = RecordBatch::try_new(
            schema.clone(),
            vec![
                Arc::new(Int64Array::from(vec![1, 2, 3])),
                Arc::new(Float64Array::from(vec![0.5, 1.5, -2.0])),
            ],
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.parquet");
        let options = WriteOptions {
            config_json: r#"{"hz":5}"#.into(),
            ..WriteOptions::default()
        };
        assert_eq!(
            write_batches(&path, &schema, std::slice::from_ref(&batch), &options).unwrap(),
            3
        );
        let builder = open_checked(&path, &artifact).unwrap();
        let kv = builder.metadata().file_metadata().key_value_metadata();
        assert_eq!(key_value(kv, CONFIG_KEY).unwrap(), r#"{"hz":5}"#);
        let back = read_checked(&path, &artifact).unwrap();
        assert_eq!(back[0].column(1).as_ref(), batch.column(1).as_ref());
        let other = Artifact {
            version: 2,
            ..artifact
        };
        let err = open_checked(&path, &other).unwrap_err().to_string();
        assert!(
            err.contains("d.parquet: schema is `demo/1`, expected `demo/2`"),
            "{err}"
        );
    }
}
