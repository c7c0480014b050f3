//! Dense windows from the `keys` layout (`rhp-features --layout keys`): each row of a
//! `windows_keys` file names a window (recording, ego, t0 frame) and its neighbours (`nbr_ids`);
//! [`Assembler::assemble`] builds that window's tensors from the `risk` file of the same name,
//! through the same code as the dense writer (`Windower`), so a keys file read through it gives
//! exactly the rows of the dense file. The one assembling function for every reader of keys
//! files (the trainer's loader, `rhp-eval`).
//!
//! ```no_run
//! use rhp_features::assemble::{Assembler, RiskSource};
//! let keys_file = std::path::Path::new("store/windows/highD/01.parquet");
//! let source = RiskSource::for_keys_file(keys_file).unwrap();
//! let assembler = Assembler::new(&source, 30).unwrap();
//! for batch in rhp_schemas::runtime::parquet_io::read_checked(
//!     keys_file,
//!     &rhp_schemas::features::windows_keys(30),
//! )
//! .unwrap()
//! {
//!     let dense = assembler.assemble(&batch).unwrap(); // the `windows` schema, N = 30
//!     assert_eq!(dense.num_rows(), batch.num_rows());
//! }
//! ```
use crate::windows::{RiskFeatures, WindowConfig, Windower};
use crate::{Error, Result};
use arrow::array::{Array, ArrayRef, AsArray, RecordBatch};
use arrow::datatypes::Int64Type;
use rhp_schemas::enums::{Dataset, Scenario};
use rhp_schemas::features::{MISSING_ID, Sampling, risk, windows_keys};
use rhp_schemas::table::Table;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A `risk` file in memory, the source of the tensors of the windows of its keys file.
pub struct RiskSource {
    table: Table,
    risk: RiskFeatures,
    dataset: Dataset,
}

impl RiskSource {
    /// Reads the `risk` file `path` (checked against its schema).
    pub fn open(path: &Path) -> Result<Self> {
        let table = Table::read(path, &risk())?;
        let risk = RiskFeatures::from_table(&table)?;
        let dataset = match table.dataset.first() {
            Some(d) => d.parse().map_err(|e: String| Error::Input {
                path: path.to_path_buf(),
                message: e,
            })?,
            None => Dataset::HighD,
        };
        Ok(RiskSource {
            table,
            risk,
            dataset,
        })
    }

    /// The `risk` file of a keys file of a store (`store/windows/<dataset>/<name>.parquet` ->
    /// `store/risk/<dataset>/<name>.parquet`), read.
    pub fn for_keys_file(keys_file: &Path) -> Result<Self> {
        Self::open(&risk_path_of(keys_file)?)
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

/// Builds dense windows of one risk file: the lookups are made once, each
/// [`assemble`](Self::assemble) call then costs what the dense writer's filling costs.
pub struct Assembler<'a> {
    windower: Windower<'a>,
    recordings: HashMap<&'a str, u32>,
    neighbours: usize,
}

impl<'a> Assembler<'a> {
    /// Prepares the lookups of `source` for keys files of `neighbours` slots.
    pub fn new(source: &'a RiskSource, neighbours: usize) -> Result<Self> {
        let config = WindowConfig {
            neighbours,
            radius_m: 1.0,
            stride: 1,
            sampling: Sampling::default(),
        };
        let labels = vec![Scenario::Unlabelled; source.table.recordings.len()];
        let windower = Windower::new(&source.table, &source.risk, config, source.dataset, labels)?;
        let recordings = source
            .table
            .recordings
            .iter()
            .enumerate()
            .map(|(k, r)| (r.as_str(), k as u32))
            .collect();
        Ok(Assembler {
            windower,
            recordings,
            neighbours,
        })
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
