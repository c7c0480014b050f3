//! The `windows` readers on a mutated `windows/highD/01.parquet`: rhp-train's loader (opening
//! the file, the risk parameters of its `rhp.config`, every batch of every split) and
//! rhp-cluster's sampler of training endpoints. Half the cases are valid Parquet files with
//! hostile content, half mutated bytes.
use super::{put, read};
use crate::mutate::{mutate_parquet, read_parquet};
use crate::{Outcome, Target, Verdict};
use arrow::array::RecordBatch;
use parquet::file::metadata::KeyValue;
use rand_chacha::ChaCha8Rng;
use rhp_schemas::enums::Split;
use rhp_train::data::{StreamOptions, WindowFiles};
use std::path::Path;

/// The `windows` target.
pub struct WindowsTarget {
    bytes: Vec<u8>,
    parsed: (RecordBatch, Option<Vec<KeyValue>>),
}

impl WindowsTarget {
    /// Writes 40 generated windows (N = 4, splits train, val and test) under `setup`.
    pub fn new(setup: &Path) -> Result<Self, String> {
        let path = setup.join("01.parquet");
        rhp_train::synthetic::write_windows(&path, 40, 4, 1, 16).map_err(|e| e.to_string())?;
        let bytes = read(&path)?;
        let parsed = read_parquet(&bytes)?;
        Ok(WindowsTarget { bytes, parsed })
    }
}

/// Opens `path` as the loader does and streams every split to the end.
fn load(path: &Path) -> Result<usize, String> {
    let files = WindowFiles::open(vec![path.to_path_buf()]).map_err(|e| e.to_string())?;
    rhp_train::stage::windows_risk_params(&files).map_err(|e| e.to_string())?;
    let mut rows = 0;
    for split in ["train", "val", "test"] {
        let mut stream = files.stream(StreamOptions {
            split: split.into(),
            batch: 8,
            shuffle_buffer: 16,
            seed: 1,
            epoch: 0,
            prefetch: 2,
            shuffle: true,
            keep_last: true,
        });
        while let Some(b) = stream.next_host().map_err(|e| e.to_string())? {
            rows += b.rows;
        }
    }
    Ok(rows)
}

impl Target for WindowsTarget {
    fn name(&self) -> &'static str {
        "windows"
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let path = dir.join("windows/highD/01.parquet");
        let (bytes, what) = mutate_parquet(rng, &self.bytes, &self.parsed);
        put(&path, &bytes);
        let loaded = load(&path).and_then(|_| {
            rhp_cluster::sample::sample_windows(std::slice::from_ref(&path), Split::Train, 64, 1)
                .map(|_| ())
                .map_err(|e| e.to_string())
        });
        Outcome {
            what,
            inputs: vec![path],
            verdict: match loaded {
                Ok(()) => Verdict::Accepted,
                Err(m) => Verdict::Rejected(m),
            },
        }
    }
}
