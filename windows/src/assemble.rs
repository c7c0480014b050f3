//! Dense windows from the `keys` layout (`rhp-features --layout keys`), and the one reader of
//! a windows file of either layout.
//!
//! Each row of a `windows_keys` file names a window (recording, ego, t0 frame) and its
//! neighbours (`nbr_ids`); [`Assembler::assemble`] builds that window's tensors from the `risk`
//! file of the same name, through the same code as the dense writer ([`Windower`]), so a keys
//! file read through it gives exactly the rows of the dense file. [`WindowsFile`] opens a file
//! of either layout and reads the columns a reader asks for, the tensors of a keys file
//! assembled on the way: rhp-cluster, rhp-train's loader and rhp-eval read windows through it
//! and need not know the layout.
//!
//! ```no_run
//! use rhp_windows::assemble::WindowsFile;
//! let file = WindowsFile::open(std::path::Path::new("store/windows/highD/01.parquet")).unwrap();
//! // The risk file of a keys file, read once and shared (None for a dense file).
//! let assembler = file.assembler().unwrap().map(std::sync::Arc::new);
//! for batch in file.read(&["split", "ego_future"], None, 2048, assembler).unwrap() {
//!     let batch = batch.unwrap(); // the dense file's columns, whatever the layout
//!     assert!(batch.column_by_name("ego_future").is_some());
//! }
//! ```
use crate::windower::{RiskFeatures, WindowConfig, Windower};
use crate::{Error, Result};
use arrow::array::{Array, ArrayRef, AsArray, BooleanArray, RecordBatch};
use arrow::datatypes::Int64Type;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReader,
    ParquetRecordBatchReaderBuilder,
};
use rhp_schemas::artifact::SCHEMA_KEY;
use rhp_schemas::enums::{Dataset, Scenario, WindowsLayout};
use rhp_schemas::features::{
    MISSING_ID, Sampling, risk, windows, windows_keys, windows_neighbours,
};
use rhp_schemas::table::Table;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A `windows` or `windows_keys` file, opened and checked against its artifact: its layout, its
/// neighbour slots and its footer, read once.
#[derive(Debug, Clone)]
pub struct WindowsFile {
    /// The file.
    pub path: PathBuf,
    /// Which layout it holds (by its schema tag).
    pub layout: WindowsLayout,
    /// Neighbour slots N.
    pub neighbours: usize,
    metadata: ArrowReaderMetadata,
}

impl WindowsFile {
    /// Opens `path`, checked against `windows(N)` or `windows_keys(N)` as its `rhp.schema` tag
    /// says, N read off its `nbr_ids` column (and against its manifest entry, as every reader of
    /// a store does).
    pub fn open(path: &Path) -> Result<Self> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        // A footer that does not parse is the file's fault (exit code 2), as is any decode
        // error below.
        let metadata =
            ArrowReaderMetadata::load(&file, ArrowReaderOptions::new()).map_err(|e| {
                Error::Input {
                    path: path.to_path_buf(),
                    message: format!("not a readable Parquet file: {e}"),
                }
            })?;
        let schema = metadata.schema();
        let neighbours = windows_neighbours(schema).ok_or_else(|| Error::Input {
            path: path.to_path_buf(),
            message: "no `nbr_ids` fixed-size-list column: not a windows file".into(),
        })?;
        // By the tag's name: a keys file of another version is then refused as that, by name.
        let layout = match schema.metadata().get(SCHEMA_KEY) {
            Some(tag) if tag.starts_with("windows_keys/") => WindowsLayout::Keys,
            _ => WindowsLayout::Dense,
        };
        // The full check (tag, version, every column) against the artifact of that layout.
        let artifact = match layout {
            WindowsLayout::Dense => windows(neighbours),
            WindowsLayout::Keys => windows_keys(neighbours),
        };
        rhp_schemas::runtime::parquet_io::open_checked(path, &artifact)?;
        Ok(WindowsFile {
            path: path.to_path_buf(),
            layout,
            neighbours,
            metadata,
        })
    }

    /// The footer (a row group's reader starts from it).
    pub fn metadata(&self) -> &ArrowReaderMetadata {
        &self.metadata
    }

    /// Rows of each row group, in file order.
    pub fn row_group_rows(&self) -> Vec<usize> {
        self.metadata
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows() as usize)
            .collect()
    }

    /// The assembler of a keys file's tensors (its `risk` file read and indexed: the costly
    /// part, to be done once per file and shared); `None` for a dense file.
    pub fn assembler(&self) -> Result<Option<Assembler>> {
        match self.layout {
            WindowsLayout::Dense => Ok(None),
            WindowsLayout::Keys => Assembler::for_keys_file(&self.path, self.neighbours).map(Some),
        }
    }

    /// Reads the named columns of the `windows` artifact (in its column order) from the given
    /// row groups (all when `None`), `batch_size` rows at a time. A dense file is read as it
    /// is; of a keys file the key columns are read and, when a tensor column is asked for, the
    /// tensors assembled by `assembler` (opened here when `None`: share one to read several
    /// parts of one file). [`WindowsReader::only_split`] spares the assembly of rows the
    /// caller will not use. Errors name the file and the column.
    pub fn read(
        &self,
        columns: &[&str],
        row_groups: Option<Vec<usize>>,
        batch_size: usize,
        assembler: Option<Arc<Assembler>>,
    ) -> Result<WindowsReader> {
        let dense = windows(self.neighbours);
        for c in columns {
            if !dense.columns.iter().any(|d| d.name == *c) {
                return Err(Error::Input {
                    path: self.path.clone(),
                    message: format!("column `{c}`: not a column of the windows artifact"),
                });
            }
        }
        let keys = windows_keys(self.neighbours);
        let assemble = self.layout == WindowsLayout::Keys
            && columns
                .iter()
                .any(|c| !keys.columns.iter().any(|k| k.name == *c));
        // What is read from the file: the asked columns, or every key column to assemble from.
        let read: Vec<&str> = if assemble {
            keys.columns.iter().map(|c| c.name).collect()
        } else {
            columns.to_vec()
        };
        let file = std::fs::File::open(&self.path).map_err(|e| Error::io(&self.path, e))?;
        let b = ParquetRecordBatchReaderBuilder::new_with_metadata(file, self.metadata.clone());
        let roots = read
            .iter()
            .map(|c| {
                b.schema().index_of(c).map_err(|e| Error::Input {
                    path: self.path.clone(),
                    message: format!("column `{c}`: {e}"),
                })
            })
            .collect::<Result<Vec<usize>>>()?;
        let mask = ProjectionMask::roots(b.parquet_schema(), roots);
        let mut b = b.with_projection(mask).with_batch_size(batch_size.max(1));
        if let Some(groups) = row_groups {
            b = b.with_row_groups(groups);
        }
        let reader = b.build().map_err(|e| Error::Input {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        let assembler = match (assemble, assembler) {
            (false, _) => None,
            (true, Some(a)) => Some(a),
            (true, None) => Some(Arc::new(Assembler::for_keys_file(
                &self.path,
                self.neighbours,
            )?)),
        };
        // The asked columns in the dense schema's order (what a projection of a dense file gives).
        let wanted: Vec<&'static str> = dense
            .columns
            .iter()
            .map(|c| c.name)
            .filter(|n| columns.contains(n))
            .collect();
        Ok(WindowsReader {
            path: self.path.clone(),
            reader,
            assembler,
            wanted,
            only_split: None,
        })
    }
}

/// The batches of [`WindowsFile::read`].
pub struct WindowsReader {
    path: PathBuf,
    reader: ParquetRecordBatchReader,
    assembler: Option<Arc<Assembler>>,
    wanted: Vec<&'static str>,
    only_split: Option<String>,
}

impl WindowsReader {
    /// Assemble only the rows of `split` of a keys file (its other rows are dropped before
    /// assembly, the costly part). A dense file's batches are given whole, since filtering
    /// them would copy what the caller's own split filter reads in place: a caller filters by
    /// split either way.
    pub fn only_split(mut self, split: &str) -> Self {
        self.only_split = Some(split.to_string());
        self
    }

    fn assembled(&self, assembler: &Assembler, batch: RecordBatch) -> Result<RecordBatch> {
        let arrow_err = |source| Error::arrow(self.path.display().to_string(), source);
        let batch = match &self.only_split {
            Some(split) => {
                let splits = batch
                    .column_by_name("split")
                    .and_then(|c| c.as_string_opt::<i32>())
                    .ok_or_else(|| Error::Input {
                        path: self.path.clone(),
                        message: "no Utf8 column `split`".into(),
                    })?;
                let keep: BooleanArray = splits.iter().map(|s| Some(s == Some(split))).collect();
                arrow::compute::filter_record_batch(&batch, &keep).map_err(arrow_err)?
            }
            None => batch,
        };
        let dense = assembler.assemble(&batch)?;
        let schema = dense.schema();
        let idx: Vec<usize> = self
            .wanted
            .iter()
            .filter_map(|n| schema.index_of(n).ok())
            .collect();
        dense.project(&idx).map_err(arrow_err)
    }
}

impl Iterator for WindowsReader {
    type Item = Result<RecordBatch>;

    fn next(&mut self) -> Option<Self::Item> {
        let batch = match self.reader.next()? {
            Ok(b) => b,
            Err(e) => {
                return Some(Err(Error::Input {
                    path: self.path.clone(),
                    message: format!("cannot be decoded: {e}"),
                }));
            }
        };
        Some(match &self.assembler {
            Some(a) => self.assembled(a, batch),
            None => Ok(batch),
        })
    }
}

/// The `risk` file that holds the tracks of a windows file of a store.
pub fn risk_path_of(windows_file: &Path) -> Result<PathBuf> {
    let bad = || {
        Error::usage(format!(
            "{}: not a file of a store's windows/<dataset>/ folder",
            windows_file.display()
        ))
    };
    let name = windows_file.file_name().ok_or_else(bad)?;
    let dataset_dir = windows_file.parent().ok_or_else(bad)?;
    let dataset = dataset_dir.file_name().ok_or_else(bad)?;
    let store = dataset_dir
        .parent()
        .and_then(Path::parent)
        .ok_or_else(bad)?;
    Ok(store.join("risk").join(dataset).join(name))
}

/// Builds the dense windows of the keys files of one risk file: the risk file is read and its
/// lookups made once, each [`assemble`](Self::assemble) call then costs what the dense
/// writer's filling costs.
pub struct Assembler {
    windower: Windower<'static>,
    recordings: HashMap<String, u32>,
    neighbours: usize,
}

impl Assembler {
    /// The assembler of the keys files of `neighbours` slots cut from the `risk` file at `path`
    /// (checked against its schema).
    pub fn open(path: &Path, neighbours: usize) -> Result<Self> {
        let table = Table::read(path, &risk())?;
        let risk = RiskFeatures::from_table(&table)?;
        let dataset = match table.dataset.first() {
            Some(d) => d.parse().map_err(|e: String| Error::Input {
                path: path.to_path_buf(),
                message: e,
            })?,
            None => Dataset::HighD,
        };
        let config = WindowConfig {
            neighbours,
            radius_m: 1.0,
            stride: 1,
            sampling: Sampling::default(),
        };
        let labels = vec![Scenario::Unlabelled; table.recordings.len()];
        let recordings = table
            .recordings
            .iter()
            .enumerate()
            .map(|(k, r)| (r.clone(), k as u32))
            .collect();
        let windower = Windower::owning(table, risk, config, dataset, labels)?;
        Ok(Assembler {
            windower,
            recordings,
            neighbours,
        })
    }

    /// The assembler of a keys file of a store: its `risk` file
    /// (`store/windows/<dataset>/<name>.parquet` -> `store/risk/<dataset>/<name>.parquet`).
    pub fn for_keys_file(keys_file: &Path, neighbours: usize) -> Result<Self> {
        Self::open(&risk_path_of(keys_file)?, neighbours)
    }

    /// The dense `windows` batch (N slots) of a batch of a `windows_keys` file: its key columns
    /// as they are, the tensors built from the risk file. Errors: a column missing or
    /// mistyped, a window or neighbour the risk file does not hold.
    pub fn assemble(&self, keys: &RecordBatch) -> Result<RecordBatch> {
        let path = &self.windower_path();
        let input = |message: String| Error::Input {
            path: path.clone(),
            message,
        };
        let artifact = windows_keys(self.neighbours);
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(artifact.columns.len());
        for c in &artifact.columns {
            let a = keys
                .column_by_name(c.name)
                .ok_or_else(|| input(format!("keys batch: no column `{}`", c.name)))?;
            cols.push(if a.data_type() == &c.data_type {
                a.clone()
            } else {
                arrow::compute::cast(a, &c.data_type).map_err(|source| {
                    Error::arrow(format!("keys batch column `{}`", c.name), source)
                })?
            });
        }
        let col = |name: &str| {
            &cols[artifact
                .columns
                .iter()
                .position(|c| c.name == name)
                .unwrap_or(0)]
        };
        let recording = col("recording").as_string::<i32>();
        let ego = col("ego_id").as_primitive::<Int64Type>();
        let t0 = col("t0_frame").as_primitive::<Int64Type>();
        let ids = col("nbr_ids").as_fixed_size_list();
        let id_values = ids.values().as_primitive::<Int64Type>().values();
        let n = self.neighbours;
        let mut windows = Vec::with_capacity(keys.num_rows());
        let mut neighbours = Vec::with_capacity(keys.num_rows());
        for r in 0..keys.num_rows() {
            let rec = *self.recordings.get(recording.value(r)).ok_or_else(|| {
                input(format!(
                    "keys row {r}: recording `{}` is not in this risk file",
                    recording.value(r)
                ))
            })?;
            windows.push((rec, ego.value(r), t0.value(r)));
            let at = ids.value_offset_at(r);
            neighbours.push(
                id_values[at..at + n]
                    .iter()
                    .copied()
                    .filter(|&id| id != MISSING_ID)
                    .collect::<Vec<i64>>(),
            );
        }
        self.windower.assemble_batch(cols, &windows, &neighbours)
    }

    fn windower_path(&self) -> PathBuf {
        self.windower.path().to_path_buf()
    }
}
