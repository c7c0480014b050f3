//! The `tracks` reader of `rhp-features` on a mutated `tracks/highD/01.parquet`, followed by
//! what the features stage does with the table (its units without the writes): the per-step
//! risk, the risk table, the risk features and the windows (built in memory). Half the cases
//! are valid Parquet files with hostile content ([`crate::mutate::hostile_batch`]), half
//! mutated bytes.
use super::{put, read};
use crate::mutate::{mutate_parquet, read_parquet};
use crate::{Outcome, Target, Verdict};
use arrow::array::RecordBatch;
use parquet::file::metadata::KeyValue;
use rand_chacha::ChaCha8Rng;
use rhp_features::perstep::{risk_batch, step_risk};
use rhp_ingest::highd::HighdOptions;
use rhp_ingest::options::IngestOptions;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use rhp_schemas::enums::{Dataset, Scenario};
use rhp_schemas::risk::RiskParams;
use rhp_schemas::table::Table;
use rhp_windows::windower::{RiskFeatures, WindowConfig, Windower};
use std::path::Path;

/// The `tracks` target.
pub struct TracksTarget {
    bytes: Vec<u8>,
    parsed: (RecordBatch, Option<Vec<KeyValue>>),
}

/// Options of a highD ingest of `raw` into `store` (every setting at its default, 5 Hz).
pub fn highd_args(raw: &Path, store: &Path) -> HighdOptions {
    HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: IngestOptions::new(store),
    }
}

impl TracksTarget {
    /// Generates and ingests one 9 s highD recording (long enough for a few windows: 8.2 s of
    /// history and future) under `setup`.
    pub fn new(setup: &Path) -> Result<Self, String> {
        let raw = setup.join("raw");
        let store = setup.join("store");
        generate(&SynthHighdOptions {
            out: raw.clone(),
            recordings: 1,
            minutes: 0.15,
            seed: 3,
            first_recording: 1,
            truth: false,
            threads: Some(1),
        })
        .map_err(|e| e.to_string())?;
        let s = rhp_ingest::highd::run(&highd_args(&raw, &store)).map_err(|e| e.to_string())?;
        if !s.failed.is_empty() {
            return Err(format!("setup ingest failed: {:?}", s.failed));
        }
        let bytes = read(&store.join("tracks/highD/01.parquet"))?;
        let parsed = read_parquet(&bytes)?;
        Ok(TracksTarget { bytes, parsed })
    }
}

/// The features stage's work on one tracks file, in memory.
fn features(path: &Path) -> rhp_features::Result<usize> {
    let table = Table::read(path, &rhp_schemas::tracks::tracks())?;
    let risk = step_risk(&table, &RiskParams::default(), 60.0);
    let batch = risk_batch(&table, &risk)?;
    let with_risk = Table::from_batch(path, batch)?;
    let features = RiskFeatures::from_table(&with_risk)?;
    let config = WindowConfig {
        neighbours: 4,
        radius_m: 60.0,
        stride: 1,
        sampling: Default::default(),
    };
    let scenario = vec![Scenario::Unlabelled; with_risk.recordings.len()];
    let windower = Windower::new(&with_risk, &features, config, Dataset::HighD, scenario)?;
    let mut rows = 0;
    windower.for_each_batch(1, |b| {
        rows += b.num_rows();
        Ok(())
    })?;
    Ok(rows)
}

impl Target for TracksTarget {
    fn name(&self) -> &'static str {
        "tracks"
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let path = dir.join("tracks/highD/01.parquet");
        let (bytes, what) = mutate_parquet(rng, &self.bytes, &self.parsed);
        put(&path, &bytes);
        let verdict = match features(&path) {
            Err(e) => Verdict::Rejected(e.to_string()),
            Ok(_) => Verdict::Accepted,
        };
        Outcome {
            what,
            inputs: vec![path],
            verdict,
        }
    }
}
