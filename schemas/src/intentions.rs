//! The `intentions` artifact written by `rhp-cluster`: one row per intention trajectory (a
//! k-means cluster of the ego futures of the training windows), J rows in all.
//!
//! Store layout: `store/intentions/<name>.parquet` (name defaults to `<datasets>-k<k>`, e.g.
//! `highD-k100`). Tensor columns are `f32` fixed-size lists, row-major, with their shape and
//! feature names in the field metadata under [`crate::features::SHAPE_KEY`] and
//! [`crate::features::FEATURES_KEY`], as in `windows`. All values are in the agent-centric frame
//! of the windows (METHOD.md): origin at the ego at t0, x along its heading, y to its left.
//!
//! The file's `rhp.config` metadata is a JSON object with the clustering configuration
//! (`config`: datasets, split, k, seed, inits, max_windows, tolerance, max_iterations, engine)
//! and its result (`result`: inertia in m^2, sample size, windows seen, iterations, the hash of
//! the windows manifest it came from); see [`IntentionsMeta`].
//!
//! The model reads the endpoints as a `[J, 5, 4]` tensor: [`read_endpoints`].
use crate::artifact::{Artifact, CONFIG_KEY, col};
use crate::features::{FEATURES_KEY, FUTURE_STEPS, HORIZON_STEPS, SHAPE_KEY, STATE_FEATURES};
use crate::{Error, Result};
use arrow::array::{Array, AsArray, FixedSizeListArray, Float32Array};
use arrow::datatypes::{DataType, Field, Float32Type, Schema};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Arc;

/// Version of the `intentions` schema.
pub const INTENTIONS_VERSION: u32 = 1;
/// Stage folder of the intentions under the store.
pub const INTENTIONS_STAGE: &str = crate::store::INTENTIONS;
/// The features of the `path` column (the last axis).
pub const PATH_FEATURES: [&str; 2] = ["x", "y"];

fn fsl(len: usize) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", DataType::Float32, false)),
        len as i32,
    )
}

/// Values per row of `endpoints`: 5 horizon ends x (x, y, vx, vy).
pub const ENDPOINT_LEN: usize = HORIZON_STEPS.len() * STATE_FEATURES.len();
/// Values per row of `path`: 25 future steps x (x, y).
pub const PATH_LEN: usize = FUTURE_STEPS * PATH_FEATURES.len();

/// The `intentions` artifact.
pub fn intentions() -> Artifact {
    use DataType::*;
    Artifact {
        name: "intentions",
        version: INTENTIONS_VERSION,
        columns: vec![
            col(
                "intention_id",
                Int32,
                false,
                "",
                "0-based id; rows are sorted by member count, largest first (the row order of the model's [J, 5, 4] tensor)",
            ),
            col(
                "members",
                Int64,
                false,
                "",
                "windows of the clustered sample assigned to this intention",
            ),
            col("share", Float64, false, "", "members / sample size"),
            col(
                "sse_m2",
                Float64,
                false,
                "m^2",
                "sum over members of the squared distance of their 25 future positions to the mean path",
            ),
            col(
                "endpoints",
                fsl(ENDPOINT_LEN),
                false,
                "",
                "member means of (x, y, vx, vy) at the horizon ends 1..5 s (future steps 5, 10, 15, 20, 25) [5, 4], agent-centric frame, m and m/s",
            ),
            col(
                "path",
                fsl(PATH_LEN),
                false,
                "m",
                "mean future path [25, 2] (x, y) at t0+0.2 s .. t0+5 s: the k-means centroid, agent-centric frame",
            ),
        ],
    }
}

/// The Arrow schema of `intentions`, with the tensor shapes and feature names in the field
/// metadata.
pub fn intentions_schema() -> Arc<Schema> {
    let base = intentions().schema();
    let fields: Vec<Field> = base
        .fields()
        .iter()
        .map(|f| {
            let mut meta = f.metadata().clone();
            match f.name().as_str() {
                "endpoints" => {
                    meta.insert(
                        SHAPE_KEY.to_string(),
                        format!("{},{}", HORIZON_STEPS.len(), STATE_FEATURES.len()),
                    );
                    meta.insert(FEATURES_KEY.to_string(), STATE_FEATURES.join(","));
                }
                "path" => {
                    meta.insert(
                        SHAPE_KEY.to_string(),
                        format!("{FUTURE_STEPS},{}", PATH_FEATURES.len()),
                    );
                    meta.insert(FEATURES_KEY.to_string(), PATH_FEATURES.join(","));
                }
                _ => {}
            }
            f.as_ref().clone().with_metadata(meta)
        })
        .collect();
    Arc::new(Schema::new(fields).with_metadata(base.metadata().clone()))
}

/// The configuration and result stored under `rhp.config` in an intentions file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntentionsMeta {
    /// The clustering configuration (datasets, split, k, seed, inits, ...), as given.
    pub config: serde_json::Value,
    /// What the clustering found.
    pub result: IntentionsResult,
}

/// The result part of [`IntentionsMeta`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IntentionsResult {
    /// Number of intentions J (= k).
    pub k: usize,
    /// Seed of the sampling and the initialisations.
    pub seed: u64,
    /// k-means inertia of the kept initialisation: sum over the sample of the squared distance
    /// (m^2) of each window's 25 future positions (50 values) to its nearest mean path.
    pub inertia_m2: f64,
    /// Windows clustered (the sample size, at most `max_windows`).
    pub sample_size: usize,
    /// Windows of the chosen datasets and split that were streamed (the sample's population).
    pub windows_seen: u64,
    /// Lloyd iterations of the kept initialisation.
    pub iterations: usize,
    /// 0-based index of the kept initialisation.
    pub best_init: usize,
    /// Hash of the windows manifest units of the chosen datasets (`Manifest::hash_of`), or of
    /// the windows files' content where the store has no windows manifest.
    pub windows_hash: String,
}

/// Intentions read back: J rows of the file, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Intentions {
    /// Member counts [J].
    pub members: Vec<i64>,
    /// Sum of squared distances (m^2) of the members' positions to the mean path [J].
    pub sse_m2: Vec<f64>,
    /// Endpoints [J, 5, 4] flattened row-major (x, y, vx, vy at the horizon ends 1..5 s).
    pub endpoints: Vec<f32>,
    /// Mean paths [J, 25, 2] flattened row-major.
    pub paths: Vec<f32>,
    /// The file's configuration and result.
    pub meta: IntentionsMeta,
}

impl Intentions {
    /// Number of intentions J.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Whether there is no intention.
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }
}

/// Reads an intentions file (schema checked; errors name the file).
pub fn read_intentions(path: &Path) -> Result<Intentions> {
    let builder = crate::runtime::parquet_io::open_checked(path, &intentions())?;
    let config = crate::runtime::parquet_io::key_value(
        builder.metadata().file_metadata().key_value_metadata(),
        CONFIG_KEY,
    );
    let schema_err = |message: String| Error::Schema {
        path: path.to_path_buf(),
        message,
    };
    let meta: IntentionsMeta =
        serde_json::from_str(config.as_deref().unwrap_or("")).map_err(|e| {
            schema_err(format!(
                "`{CONFIG_KEY}` metadata is not an intentions record: {e}"
            ))
        })?;
    let batches = crate::runtime::parquet_io::read_checked(path, &intentions())?;
    let mut out = Intentions {
        members: Vec::new(),
        sse_m2: Vec::new(),
        endpoints: Vec::new(),
        paths: Vec::new(),
        meta,
    };
    for batch in &batches {
        let members = batch
            .column_by_name("members")
            .and_then(|c| c.as_primitive_opt::<arrow::datatypes::Int64Type>())
            .ok_or_else(|| schema_err("column `members` is not i64".into()))?;
        out.members.extend(members.values().iter().copied());
        let sse = batch
            .column_by_name("sse_m2")
            .and_then(|c| c.as_primitive_opt::<arrow::datatypes::Float64Type>())
            .ok_or_else(|| schema_err("column `sse_m2` is not f64".into()))?;
        out.sse_m2.extend(sse.values().iter().copied());
        for (name, dst) in [("endpoints", &mut out.endpoints), ("path", &mut out.paths)] {
            let list: &FixedSizeListArray = batch
                .column_by_name(name)
                .and_then(|c| c.as_fixed_size_list_opt())
                .ok_or_else(|| schema_err(format!("column `{name}` is not a fixed-size list")))?;
            let values: &Float32Array = list
                .values()
                .as_primitive_opt::<Float32Type>()
                .ok_or_else(|| schema_err(format!("column `{name}` is not f32")))?;
            let start = list.offset() * list.value_length() as usize;
            let len = list.len() * list.value_length() as usize;
            dst.extend_from_slice(&values.values()[start..start + len]);
        }
    }
    if out.members.len() != out.meta.result.k {
        return Err(schema_err(format!(
            "{} rows, but its metadata says k = {}",
            out.members.len(),
            out.meta.result.k
        )));
    }
    Ok(out)
}

/// The endpoints of an intentions file as the model's `[J, 5, 4]` tensor: `(J, values)` with
/// the values flattened row-major (x, y, vx, vy at the horizon ends 1..5 s).
pub fn read_endpoints(path: &Path) -> Result<(usize, Vec<f32>)> {
    let i = read_intentions(path)?;
    Ok((i.len(), i.endpoints))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_carries_shapes_and_tag() {
        let s = intentions_schema();
        assert_eq!(s.metadata()[crate::artifact::SCHEMA_KEY], "intentions/1");
        let e = s.field_with_name("endpoints").unwrap();
        assert_eq!(e.metadata()[SHAPE_KEY], "5,4");
        assert_eq!(e.metadata()[FEATURES_KEY], "x,y,vx,vy");
        assert_eq!(e.data_type(), &fsl(20));
        let p = s.field_with_name("path").unwrap();
        assert_eq!(p.metadata()[SHAPE_KEY], "25,2");
        assert_eq!(p.data_type(), &fsl(50));
        intentions()
            .validate(Path::new("i"), Some("intentions/1"), &s)
            .unwrap();
    }
}
