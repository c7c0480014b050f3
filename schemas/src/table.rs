//! A `tracks` (or `risk`) file in memory as plain column vectors, with the two orders its
//! readers need: by agent (runs of one agent's steps) and by step (every agent on one road at
//! one frame). Read by the features stage and by the authors' input builder of `rhp-train`.
use crate::artifact::Artifact;
use crate::tracks::{TrackRows, no_nulls, with_state_columns};
use crate::{Error, Result};
use arrow::array::{Array, ArrayRef, RecordBatch};
use arrow::compute::{cast, concat_batches};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

with_state_columns! {
    /// The columns of a tracks file the features stage uses, one entry per row (file order).
    #[derive(Debug, Clone, Default)]
    pub struct Table {
        /// The file read.
        pub path: PathBuf,
        /// All rows as one batch, cast to the artifact's documented types (for pass-through).
        pub batch: Option<RecordBatch>,
        /// The dataset of each row (`highD`, `SHRP2`), as written.
        pub dataset: Vec<String>,
        /// Distinct recording ids, in order of first appearance.
        pub recordings: Vec<String>,
        /// Index into `recordings` of each row.
        pub rec: Vec<u32>,
        ..
        /// Class code ([`crate::enums::AgentClass::code`]).
        pub class: Vec<f32>,
        /// Lane id, where known.
        pub lane_id: Vec<Option<i32>>,
    }
}

impl Table {
    /// Reads `path`, checked against `artifact` (`tracks` or `risk`).
    pub fn read(path: &Path, artifact: &Artifact) -> Result<Self> {
        let batches = crate::runtime::parquet_io::read_checked(path, artifact)?;
        let schema = std::sync::Arc::new(artifact.schema());
        let arrow_err = |source| Error::Arrow {
            context: path.display().to_string(),
            source,
        };
        // Cast every documented column to its documented type (Utf8View -> Utf8, ...).
        let mut cast_batches = Vec::with_capacity(batches.len());
        for b in &batches {
            let mut cols: Vec<ArrayRef> = Vec::with_capacity(artifact.columns.len());
            for c in &artifact.columns {
                let a = b.column_by_name(c.name).ok_or_else(|| Error::Schema {
                    path: path.to_path_buf(),
                    message: format!("missing column `{}`", c.name),
                })?;
                cols.push(if a.data_type() == &c.data_type {
                    a.clone()
                } else {
                    cast(a, &c.data_type).map_err(arrow_err)?
                });
                if !c.nullable {
                    no_nulls(
                        cols.last().map(|a| a.as_ref()).unwrap_or(a.as_ref()),
                        c.name,
                        path,
                    )?;
                }
            }
            cast_batches.push(RecordBatch::try_new(schema.clone(), cols).map_err(arrow_err)?);
        }
        let batch = concat_batches(&schema, &cast_batches).map_err(arrow_err)?;
        Self::from_batch(path, batch)
    }

    /// Builds the table from one batch holding the `tracks` columns with their documented
    /// types (decoded by [`TrackRows::from_batch`], the columns' one home).
    pub fn from_batch(path: &Path, batch: RecordBatch) -> Result<Self> {
        let rows = TrackRows::from_batch(&batch, path)?;
        // Recordings as indices into the distinct ids (first appearance order): the per-row
        // keys the stage sorts and groups by.
        let mut recordings: Vec<String> = Vec::new();
        let mut rec = Vec::with_capacity(rows.len());
        let mut rec_index: HashMap<&str, u32> = HashMap::new();
        for s in &rows.recording {
            let k = *rec_index.entry(s.as_str()).or_insert_with(|| {
                recordings.push(s.clone());
                (recordings.len() - 1) as u32
            });
            rec.push(k);
        }
        let t = Table {
            path: path.to_path_buf(),
            batch: None,
            dataset: rows
                .dataset
                .iter()
                .map(|d| d.as_str().to_string())
                .collect(),
            recordings,
            rec,
            class: rows.class.iter().map(|c| c.code()).collect(),
            agent_id: rows.agent_id,
            is_ego: rows.is_ego,
            frame: rows.frame,
            t: rows.t,
            road: rows.road,
            x: rows.x,
            y: rows.y,
            vx: rows.vx,
            vy: rows.vy,
            ax: rows.ax,
            ay: rows.ay,
            heading: rows.heading,
            length: rows.length,
            width: rows.width,
            lane_id: rows.lane_id,
        };
        for (name, v) in [
            ("t", &t.t),
            ("x", &t.x),
            ("y", &t.y),
            ("vx", &t.vx),
            ("vy", &t.vy),
            ("ax", &t.ax),
            ("ay", &t.ay),
            ("heading", &t.heading),
            ("length", &t.length),
            ("width", &t.width),
        ] {
            if let Some(row) = v.iter().position(|x| !x.is_finite()) {
                return Err(Error::Schema {
                    path: path.to_path_buf(),
                    message: format!("row {row}: column `{name}` is {}", v[row]),
                });
            }
        }
        Ok(Table {
            batch: Some(batch),
            ..t
        })
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether the table has no rows.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Row indices sorted by (recording, agent, frame), with the runs of one agent as ranges
    /// into that order. A repeated (recording, agent, frame) is an error naming it.
    pub fn agent_runs(&self) -> Result<(Vec<u32>, Vec<std::ops::Range<usize>>)> {
        let mut order: Vec<u32> = (0..self.len() as u32).collect();
        order.sort_unstable_by_key(|&r| {
            let r = r as usize;
            (self.rec[r], self.agent_id[r], self.frame[r])
        });
        let mut runs = Vec::new();
        let mut start = 0;
        for k in 1..=order.len() {
            let same = k < order.len() && {
                let (a, b) = (order[k - 1] as usize, order[k] as usize);
                if (self.rec[a], self.agent_id[a], self.frame[a])
                    == (self.rec[b], self.agent_id[b], self.frame[b])
                {
                    return Err(Error::Schema {
                        path: self.path.clone(),
                        message: format!(
                            "rows {a} and {b}: recording `{}`, agent {} has frame {} twice",
                            self.recordings[self.rec[a] as usize], self.agent_id[a], self.frame[a]
                        ),
                    });
                }
                (self.rec[a], self.agent_id[a]) == (self.rec[b], self.agent_id[b])
            };
            if !same {
                if start < k {
                    runs.push(start..k);
                }
                start = k;
            }
        }
        Ok((order, runs))
    }

    /// Row indices sorted by (recording, road, frame, x), with the groups of one
    /// (recording, road, frame) as ranges into that order.
    pub fn step_groups(&self) -> (Vec<u32>, Vec<std::ops::Range<usize>>) {
        let mut order: Vec<u32> = (0..self.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| {
            let (a, b) = (a as usize, b as usize);
            (self.rec[a], self.road[a], self.frame[a])
                .cmp(&(self.rec[b], self.road[b], self.frame[b]))
                .then(self.x[a].total_cmp(&self.x[b]))
        });
        let mut groups = Vec::new();
        let mut start = 0;
        for k in 1..=order.len() {
            let same = k < order.len() && {
                let (a, b) = (order[k - 1] as usize, order[k] as usize);
                (self.rec[a], self.road[a], self.frame[a])
                    == (self.rec[b], self.road[b], self.frame[b])
            };
            if !same {
                if start < k {
                    groups.push(start..k);
                }
                start = k;
            }
        }
        (order, groups)
    }
}
