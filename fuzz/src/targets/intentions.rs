//! The `intentions` readers on a mutated `intentions/highD-k6.parquet`: rhp-schemas'
//! `read_intentions` (schema, metadata record, row count) and rhp-train's `read_intentions`
//! (the endpoints, which must be finite). Half the cases are valid Parquet files with hostile
//! content, half mutated bytes.
use super::{put, read};
use crate::mutate::{mutate_parquet, read_parquet};
use crate::{Outcome, Target, Verdict};
use arrow::array::RecordBatch;
use parquet::file::metadata::KeyValue;
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// The `intentions` target.
pub struct IntentionsTarget {
    bytes: Vec<u8>,
    parsed: (RecordBatch, Option<Vec<KeyValue>>),
}

impl IntentionsTarget {
    /// Writes six generated intentions under `setup`.
    pub fn new(setup: &Path) -> Result<Self, String> {
        let path = setup.join("highD-k6.parquet");
        rhp_train::synthetic::write_intentions(&path, 6).map_err(|e| e.to_string())?;
        let bytes = read(&path)?;
        let parsed = read_parquet(&bytes)?;
        Ok(IntentionsTarget { bytes, parsed })
    }
}

impl Target for IntentionsTarget {
    fn name(&self) -> &'static str {
        "intentions"
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let path = dir.join("intentions/highD-k6.parquet");
        let (bytes, what) = mutate_parquet(rng, &self.bytes, &self.parsed);
        put(&path, &bytes);
        let read = rhp_schemas::intentions::read_intentions(&path)
            .map_err(|e| e.to_string())
            .and_then(|_| rhp_train::stage::read_intentions(&path).map_err(|e| e.to_string()));
        let verdict = match read {
            Err(m) => Verdict::Rejected(m),
            Ok(v) if v.iter().any(|x| !x.is_finite()) => {
                Verdict::Invalid("accepted non-finite endpoints".into())
            }
            Ok(_) => Verdict::Accepted,
        };
        Outcome {
            what,
            inputs: vec![path],
            verdict,
        }
    }
}
