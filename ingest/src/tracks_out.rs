//! Building and writing `tracks` files: one column vector per field, sorted by agent then
//! frame, written atomically with the stage configuration in the metadata. Shared by every
//! dataset reader.
use crate::{Error, Result};
use arrow::array::{
    ArrayRef, BooleanArray, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray,
};
use rhp_schemas::enums::{AgentClass, Dataset};
use rhp_schemas::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::tracks::tracks_schema;
use std::path::Path;
use std::sync::Arc;

/// Rows of one `tracks` file as columns (see `rhp_schemas::tracks` for the meaning and unit of
/// each). `dataset` and `recording` per row allow SHRP2 files holding many events.
#[derive(Debug, Default, Clone)]
#[allow(missing_docs)]
pub struct TrackRows {
    pub dataset: Vec<Dataset>,
    pub recording: Vec<String>,
    pub agent_id: Vec<i64>,
    pub is_ego: Vec<bool>,
    pub frame: Vec<i64>,
    pub t: Vec<f64>,
    pub road: Vec<i32>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub ax: Vec<f64>,
    pub ay: Vec<f64>,
    pub heading: Vec<f64>,
    pub length: Vec<f64>,
    pub width: Vec<f64>,
    pub class: Vec<AgentClass>,
    pub lane_id: Vec<Option<i32>>,
    /// The eight neighbour ids in `rhp_schemas::tracks::NEIGHBOUR_ID_COLUMNS` order.
    pub neighbours: [Vec<Option<i64>>; 8],
    pub in_event: Vec<Option<bool>>,
    pub length_is_default: Vec<bool>,
}

impl TrackRows {
    /// Empty rows with room for `n`.
    pub fn with_capacity(n: usize) -> Self {
        let mut rows = TrackRows::default();
        rows.reserve(n);
        rows
    }

    fn reserve(&mut self, n: usize) {
        self.dataset.reserve(n);
        self.recording.reserve(n);
        self.agent_id.reserve(n);
        self.is_ego.reserve(n);
        self.frame.reserve(n);
        self.t.reserve(n);
        self.road.reserve(n);
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.vx,
            &mut self.vy,
            &mut self.ax,
            &mut self.ay,
            &mut self.heading,
            &mut self.length,
            &mut self.width,
        ] {
            v.reserve(n);
        }
        self.class.reserve(n);
        self.lane_id.reserve(n);
        for v in &mut self.neighbours {
            v.reserve(n);
        }
        self.in_event.reserve(n);
        self.length_is_default.reserve(n);
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.agent_id.len()
    }

    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.agent_id.is_empty()
    }

    /// Reorders the rows by (recording, agent_id, frame), the order of `tracks` files.
    pub fn sort(&mut self) {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by(|&a, &b| {
            (&self.recording[a], self.agent_id[a], self.frame[a]).cmp(&(
                &self.recording[b],
                self.agent_id[b],
                self.frame[b],
            ))
        });
        if order.iter().enumerate().all(|(i, &o)| i == o) {
            return;
        }
        fn take<T: Clone>(v: &mut Vec<T>, order: &[usize]) {
            *v = order.iter().map(|&i| v[i].clone()).collect();
        }
        take(&mut self.dataset, &order);
        take(&mut self.recording, &order);
        take(&mut self.agent_id, &order);
        take(&mut self.is_ego, &order);
        take(&mut self.frame, &order);
        take(&mut self.t, &order);
        take(&mut self.road, &order);
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.vx,
            &mut self.vy,
            &mut self.ax,
            &mut self.ay,
            &mut self.heading,
            &mut self.length,
            &mut self.width,
        ] {
            take(v, &order);
        }
        take(&mut self.class, &order);
        take(&mut self.lane_id, &order);
        for v in &mut self.neighbours {
            take(v, &order);
        }
        take(&mut self.in_event, &order);
        take(&mut self.length_is_default, &order);
    }

    /// The rows as one Arrow batch of the `tracks` schema.
    pub fn to_batch(&self) -> Result<RecordBatch> {
        let f64s = |v: &Vec<f64>| Arc::new(Float64Array::from(v.clone())) as ArrayRef;
        let mut columns: Vec<ArrayRef> = vec![
            Arc::new(StringArray::from_iter_values(
                self.dataset.iter().map(|d| d.as_str()),
            )),
            Arc::new(StringArray::from_iter_values(self.recording.iter())),
            Arc::new(Int64Array::from(self.agent_id.clone())),
            Arc::new(BooleanArray::from(self.is_ego.clone())),
            Arc::new(Int64Array::from(self.frame.clone())),
            f64s(&self.t),
            Arc::new(Int32Array::from(self.road.clone())),
            f64s(&self.x),
            f64s(&self.y),
            f64s(&self.vx),
            f64s(&self.vy),
            f64s(&self.ax),
            f64s(&self.ay),
            f64s(&self.heading),
            f64s(&self.length),
            f64s(&self.width),
            Arc::new(StringArray::from_iter_values(
                self.class.iter().map(|c| c.as_str()),
            )),
            Arc::new(Int32Array::from(self.lane_id.clone())),
        ];
        for v in &self.neighbours {
            columns.push(Arc::new(Int64Array::from(v.clone())));
        }
        columns.push(Arc::new(BooleanArray::from(self.in_event.clone())));
        columns.push(Arc::new(BooleanArray::from(self.length_is_default.clone())));
        RecordBatch::try_new(tracks_schema(), columns).map_err(|source| Error::Arrow {
            context: "building tracks rows".into(),
            source,
        })
    }

    /// Sorts and writes the rows to `path` atomically (zstd, schema tag, `config_json` in the
    /// metadata); returns the row count.
    pub fn write(mut self, path: &Path, config_json: &str) -> Result<u64> {
        self.sort();
        let batch = self.to_batch()?;
        let options = WriteOptions {
            config_json: config_json.to_string(),
            ..WriteOptions::default()
        };
        Ok(write_batches(path, &tracks_schema(), &[batch], &options)?)
    }
}
