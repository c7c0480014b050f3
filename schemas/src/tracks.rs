//! The `tracks` artifact (one row per agent per step, road frame, 5 Hz by default) and the
//! `recordings` artifact (one row per highD recording) written by `rhp-ingest`.
//!
//! Store layout: `store/tracks/<dataset>/<recording>.parquet` and, for highD,
//! `store/tracks/highD/recordings/<recording>.parquet`. Rows of `tracks` are sorted by
//! `agent_id`, then `frame`.
use crate::artifact::{Artifact, col};
use crate::enums::{AgentClass, Dataset};
use crate::runtime::parquet_io::{WriteOptions, write_batches};
use crate::{Error, Result};
use arrow::array::{
    Array, ArrayRef, BooleanArray, Float64Array, Int32Array, Int64Array, RecordBatch, StringArray,
};
use arrow::datatypes::{DataType, Field, Schema};
use std::path::Path;
use std::str::FromStr;
use std::sync::Arc;

/// Version of the `tracks` schema.
pub const TRACKS_VERSION: u32 = 1;
/// Version of the `recordings` schema.
pub const RECORDINGS_VERSION: u32 = 1;

/// The eight neighbour-id columns of `tracks`, in highD's order (left / right are the driver's).
pub const NEIGHBOUR_ID_COLUMNS: [&str; 8] = [
    "preceding_id",
    "following_id",
    "left_preceding_id",
    "left_alongside_id",
    "left_following_id",
    "right_preceding_id",
    "right_alongside_id",
    "right_following_id",
];

/// The `tracks` artifact.
pub fn tracks() -> Artifact {
    use DataType::*;
    let mut columns = vec![
        col(
            "dataset",
            Utf8,
            false,
            "",
            "source dataset: `highD` or `SHRP2`",
        ),
        col(
            "recording",
            Utf8,
            false,
            "",
            "highD recording id (`01`..`60`); SHRP2 event id",
        ),
        col(
            "agent_id",
            Int64,
            false,
            "",
            "agent id within the recording (highD vehicle id; SHRP2: 0 is the ego, objects keep their target_id)",
        ),
        col(
            "is_ego",
            Boolean,
            false,
            "",
            "SHRP2: the instrumented vehicle; highD: false (every vehicle can be an ego)",
        ),
        col(
            "frame",
            Int64,
            false,
            "",
            "source frame number (highD: 1-based at 25 Hz; SHRP2: 0-based 10 Hz sample index on the event's clock)",
        ),
        col(
            "t",
            Float64,
            false,
            "s",
            "time since the recording's first frame",
        ),
        col(
            "road",
            Int32,
            false,
            "",
            "road the agent drives on: highD driving direction 1 or 2 (each is its own road frame); SHRP2: 0",
        ),
        col(
            "x",
            Float64,
            false,
            "m",
            "centre position along the direction of travel (road frame)",
        ),
        col(
            "y",
            Float64,
            false,
            "m",
            "centre position to the driver's left (road frame)",
        ),
        col("vx", Float64, false, "m/s", "velocity along x"),
        col("vy", Float64, false, "m/s", "velocity along y"),
        col("ax", Float64, false, "m/s^2", "acceleration along x"),
        col("ay", Float64, false, "m/s^2", "acceleration along y"),
        col(
            "heading",
            Float64,
            false,
            "rad",
            "heading from +x (highD: atan2(vy, vx), 0 below 0.1 m/s; SHRP2: psi_ekf)",
        ),
        col(
            "length",
            Float64,
            false,
            "m",
            "vehicle length (highD `width`)",
        ),
        col(
            "width",
            Float64,
            false,
            "m",
            "vehicle width (highD `height`)",
        ),
        col(
            "class",
            Utf8,
            false,
            "",
            "agent class: `car`, `truck` or `vehicle` (unknown)",
        ),
        col(
            "lane_id",
            Int32,
            true,
            "",
            "highD laneId (numbered across the whole road from the top of the image); null for SHRP2",
        ),
    ];
    for name in NEIGHBOUR_ID_COLUMNS {
        columns.push(col(
            name,
            Int64,
            true,
            "",
            "highD neighbour agent id (highD's 0 sentinel becomes null); null for SHRP2",
        ));
    }
    columns.push(col(
        "in_event",
        Boolean,
        true,
        "",
        "SHRP2: inside the crash / near-crash window (`event` flag); null for highD",
    ));
    columns.push(col(
        "length_is_default",
        Boolean,
        false,
        "",
        "the length is a documented default, not a measurement (SHRP2 objects without metadata)",
    ));
    Artifact {
        name: "tracks",
        version: TRACKS_VERSION,
        columns,
    }
}

/// The Arrow schema of `tracks`.
pub fn tracks_schema() -> Arc<Schema> {
    Arc::new(tracks().schema())
}

/// Declares a struct of per-row column vectors of a `tracks` file: the fields listed before
/// `..`, then the agent's state columns that every in-memory form of the file shares
/// ([`TrackRows`] for the writers, [`crate::table::Table`] for the features stage), then the
/// fields listed after. Those columns' names, types and docs have this one home; the two forms
/// differ only in how they hold the keys and the class.
macro_rules! with_state_columns {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $($(#[$bmeta:meta])* pub $before:ident: $bty:ty,)*
            ..
            $($(#[$ameta:meta])* pub $after:ident: $aty:ty,)*
        }
    ) => {
        $(#[$meta])*
        pub struct $name {
            $($(#[$bmeta])* pub $before: $bty,)*
            /// Agent id within the recording.
            pub agent_id: Vec<i64>,
            /// Whether the row is the instrumented vehicle (SHRP2).
            pub is_ego: Vec<bool>,
            /// Source frame number.
            pub frame: Vec<i64>,
            /// Time since the recording's first frame (s).
            pub t: Vec<f64>,
            /// Road (highD driving direction; SHRP2 0).
            pub road: Vec<i32>,
            /// Centre x, road frame (m).
            pub x: Vec<f64>,
            /// Centre y, road frame (m).
            pub y: Vec<f64>,
            /// Velocity along x (m/s).
            pub vx: Vec<f64>,
            /// Velocity along y (m/s).
            pub vy: Vec<f64>,
            /// Acceleration along x (m/s^2).
            pub ax: Vec<f64>,
            /// Acceleration along y (m/s^2).
            pub ay: Vec<f64>,
            /// Heading from +x (rad).
            pub heading: Vec<f64>,
            /// Vehicle length (m).
            pub length: Vec<f64>,
            /// Vehicle width (m).
            pub width: Vec<f64>,
            $($(#[$ameta])* pub $after: $aty,)*
        }
    };
}
pub(crate) use with_state_columns;

with_state_columns! {
    /// Rows of one `tracks` file as columns, one vector per column of [`tracks`] in schema
    /// order (see there for the meaning and unit of each): the one place that spells the
    /// columns out for the writers (the dataset readers, generators, tests) and for readers
    /// ([`TrackRows::from_batch`]). `dataset` and `recording` per row allow SHRP2 files holding
    /// many events.
    #[derive(Debug, Default, Clone, PartialEq)]
    pub struct TrackRows {
        /// Source dataset.
        pub dataset: Vec<Dataset>,
        /// Recording (highD) or event (SHRP2) id.
        pub recording: Vec<String>,
        ..
        /// Agent class.
        pub class: Vec<AgentClass>,
        /// highD lane id; `None` for SHRP2.
        pub lane_id: Vec<Option<i32>>,
        /// The eight neighbour ids in [`NEIGHBOUR_ID_COLUMNS`] order.
        pub neighbours: [Vec<Option<i64>>; 8],
        /// SHRP2 event flag; `None` for highD.
        pub in_event: Vec<Option<bool>>,
        /// Whether the length is a documented default.
        pub length_is_default: Vec<bool>,
    }
}

/// The column `name` of `batch` as an array of type `A`, or a schema error naming it.
fn typed<'a, A: 'static>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a A> {
    let c = batch.column_by_name(name).ok_or_else(|| Error::Schema {
        path: path.to_path_buf(),
        message: format!("missing column `{name}`"),
    })?;
    c.as_any().downcast_ref::<A>().ok_or_else(|| Error::Schema {
        path: path.to_path_buf(),
        message: format!(
            "column `{name}` is {}, not of its documented type",
            c.data_type()
        ),
    })
}

/// An error unless `a` (the non-nullable column `name`) has no nulls.
pub(crate) fn no_nulls(a: &dyn Array, name: &str, path: &Path) -> Result<()> {
    match (0..a.len()).find(|&i| a.is_null(i)) {
        Some(row) if a.null_count() > 0 => Err(Error::Schema {
            path: path.to_path_buf(),
            message: format!("row {row}: column `{name}` is null"),
        }),
        _ => Ok(()),
    }
}

/// Parses every value of the string column `name` as `T`, parsing each distinct text once
/// (a file has few distinct datasets and classes but many rows).
fn parsed<T: FromStr<Err = String> + Copy>(
    batch: &RecordBatch,
    name: &str,
    path: &Path,
) -> Result<Vec<T>> {
    let a = typed::<StringArray>(batch, name, path)?;
    no_nulls(a, name, path)?;
    let mut last: Option<(&str, T)> = None;
    let mut out = Vec::with_capacity(a.len());
    for (row, s) in a.iter().enumerate() {
        let s = s.unwrap_or_default();
        let v = match last {
            Some((text, v)) if text == s => v,
            _ => {
                let v = s.parse::<T>().map_err(|e| Error::Schema {
                    path: path.to_path_buf(),
                    message: format!("row {row}: column `{name}`: {e}"),
                })?;
                last = Some((s, v));
                v
            }
        };
        out.push(v);
    }
    Ok(out)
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

    /// The rows as one Arrow batch of the `tracks` schema. Errors: columns of unequal length.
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

    /// Reads the rows back from a batch holding the `tracks` columns with their documented
    /// types (extra columns, e.g. those of `risk`, are ignored); `path` names the file in
    /// errors. Errors: a missing or mistyped column, a null in a non-nullable column, an
    /// unknown dataset or class.
    pub fn from_batch(batch: &RecordBatch, path: &Path) -> Result<Self> {
        fn values<A, T>(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<T>>
        where
            A: Array + 'static,
            for<'a> &'a A: IntoIterator<Item = Option<T>>,
            T: Default,
        {
            let a = typed::<A>(batch, name, path)?;
            no_nulls(a, name, path)?;
            Ok(a.into_iter().map(Option::unwrap_or_default).collect())
        }
        fn options<A, T>(batch: &RecordBatch, name: &str, path: &Path) -> Result<Vec<Option<T>>>
        where
            A: Array + 'static,
            for<'a> &'a A: IntoIterator<Item = Option<T>>,
        {
            Ok(typed::<A>(batch, name, path)?.into_iter().collect())
        }
        let f64s = |name: &str| -> Result<Vec<f64>> {
            let a = typed::<Float64Array>(batch, name, path)?;
            no_nulls(a, name, path)?;
            Ok(a.values().to_vec())
        };
        let recording = typed::<StringArray>(batch, "recording", path)?;
        no_nulls(recording, "recording", path)?;
        let neighbours =
            NEIGHBOUR_ID_COLUMNS.map(|name| options::<Int64Array, i64>(batch, name, path));
        let [n0, n1, n2, n3, n4, n5, n6, n7] = neighbours;
        Ok(TrackRows {
            dataset: parsed(batch, "dataset", path)?,
            recording: recording
                .iter()
                .map(|s| s.unwrap_or_default().to_string())
                .collect(),
            agent_id: values::<Int64Array, i64>(batch, "agent_id", path)?,
            is_ego: values::<BooleanArray, bool>(batch, "is_ego", path)?,
            frame: values::<Int64Array, i64>(batch, "frame", path)?,
            t: f64s("t")?,
            road: values::<Int32Array, i32>(batch, "road", path)?,
            x: f64s("x")?,
            y: f64s("y")?,
            vx: f64s("vx")?,
            vy: f64s("vy")?,
            ax: f64s("ax")?,
            ay: f64s("ay")?,
            heading: f64s("heading")?,
            length: f64s("length")?,
            width: f64s("width")?,
            class: parsed(batch, "class", path)?,
            lane_id: options::<Int32Array, i32>(batch, "lane_id", path)?,
            neighbours: [n0?, n1?, n2?, n3?, n4?, n5?, n6?, n7?],
            in_event: options::<BooleanArray, bool>(batch, "in_event", path)?,
            length_is_default: values::<BooleanArray, bool>(batch, "length_is_default", path)?,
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
        write_batches(path, &tracks_schema(), &[batch], &options)
    }
}

/// The `recordings` artifact: one row per highD recording.
pub fn recordings() -> Artifact {
    use DataType::*;
    let markings = List(Arc::new(Field::new("item", Float64, false)));
    Artifact {
        name: "recordings",
        version: RECORDINGS_VERSION,
        columns: vec![
            col("dataset", Utf8, false, "", "source dataset (`highD`)"),
            col("recording", Utf8, false, "", "recording id (`01`..`60`)"),
            col(
                "source_hz",
                Float64,
                false,
                "Hz",
                "frame rate of the raw recording",
            ),
            col(
                "hz",
                Float64,
                false,
                "Hz",
                "rate of the `tracks` rows after decimation",
            ),
            col("location_id", Int32, false, "", "highD location id"),
            col(
                "speed_limit",
                Float64,
                true,
                "m/s",
                "speed limit; null where the file says -1 (no limit)",
            ),
            col(
                "year",
                Int32,
                false,
                "",
                "year of the recording (from `MM.YYYY`)",
            ),
            col("month", Int32, false, "", "month of the recording, 1..12"),
            col("weekday", Utf8, false, "", "weekday as written (`Tue`)"),
            col("start_time", Utf8, false, "", "local start time `HH:MM`"),
            col("duration", Float64, false, "s", "length of the recording"),
            col(
                "total_driven_distance",
                Float64,
                false,
                "m",
                "distance driven by all vehicles",
            ),
            col(
                "total_driven_time",
                Float64,
                false,
                "s",
                "time driven by all vehicles",
            ),
            col(
                "num_vehicles",
                Int64,
                false,
                "",
                "vehicles in the recording",
            ),
            col("num_cars", Int64, false, "", "cars in the recording"),
            col("num_trucks", Int64, false, "", "trucks in the recording"),
            col(
                "lane_markings_road1_y",
                markings.clone(),
                false,
                "m",
                "lane markings of driving direction 1 as y in that road's frame (left to right of the driver)",
            ),
            col(
                "lane_markings_road2_y",
                markings,
                false,
                "m",
                "lane markings of driving direction 2 as y in that road's frame (left to right of the driver)",
            ),
            col(
                "num_rows",
                Int64,
                false,
                "",
                "rows of this recording in `tracks`",
            ),
        ],
    }
}

/// The Arrow schema of `recordings`.
pub fn recordings_schema() -> Arc<Schema> {
    Arc::new(recordings().schema())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_column_is_documented_and_unique() {
        for a in [tracks(), recordings()] {
            let mut names: Vec<_> = a.columns.iter().map(|c| c.name).collect();
            assert!(a.columns.iter().all(|c| !c.doc.is_empty()));
            names.sort();
            names.dedup();
            assert_eq!(names.len(), a.columns.len(), "{}", a.name);
        }
        assert_eq!(tracks().columns.len(), 28);
    }

    fn two_rows() -> TrackRows {
        let mut r = TrackRows::with_capacity(2);
        // Pushed out of order: agent 7 before agent 3 of the same recording.
        for (id, x, class, lane, nbr) in [
            (7, 10.5, AgentClass::Truck, Some(2), Some(3)),
            (3, -4.25, AgentClass::Car, None, None),
        ] {
            r.dataset.push(Dataset::HighD);
            r.recording.push("01".into());
            r.agent_id.push(id);
            r.is_ego.push(false);
            r.frame.push(6);
            r.t.push(0.2);
            r.road.push(1);
            r.x.push(x);
            r.y.push(-1.75);
            r.vx.push(30.0);
            r.vy.push(0.1);
            r.ax.push(-0.5);
            r.ay.push(0.0);
            r.heading.push(0.003);
            r.length.push(4.5);
            r.width.push(1.9);
            r.class.push(class);
            r.lane_id.push(lane);
            for (k, v) in r.neighbours.iter_mut().enumerate() {
                v.push(nbr.map(|n| n + k as i64));
            }
            r.in_event.push(None);
            r.length_is_default.push(false);
        }
        r
    }

    #[test]
    fn a_table_refuses_every_non_finite_numeric_column() {
        let ok = two_rows();
        assert!(crate::table::Table::from_batch(Path::new("t"), ok.to_batch().unwrap()).is_ok());
        type Set = fn(&mut TrackRows);
        let cases: [(&str, Set); 4] = [
            ("ax", |r| r.ax[1] = f64::INFINITY),
            ("ay", |r| r.ay[1] = f64::NAN),
            ("length", |r| r.length[1] = f64::NEG_INFINITY),
            ("x", |r| r.x[1] = f64::INFINITY),
        ];
        for (column, set) in cases {
            let mut rows = two_rows();
            set(&mut rows);
            let e = crate::table::Table::from_batch(Path::new("t"), rows.to_batch().unwrap())
                .unwrap_err()
                .to_string();
            assert!(e.contains(&format!("row 1: column `{column}` is")), "{e}");
        }
    }

    #[test]
    fn rows_round_trip_through_a_batch_in_schema_order() {
        let mut rows = two_rows();
        rows.sort();
        assert_eq!(rows.agent_id, vec![3, 7]);
        assert_eq!(rows.x, vec![-4.25, 10.5]);
        assert_eq!(rows.neighbours[5], vec![None, Some(8)]);
        let batch = rows.to_batch().unwrap();
        assert_eq!(batch.schema(), tracks_schema());
        let names: Vec<_> = batch
            .schema()
            .fields()
            .iter()
            .map(|f| f.name().clone())
            .collect();
        let documented: Vec<_> = tracks()
            .columns
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        assert_eq!(names, documented);
        let back = TrackRows::from_batch(&batch, Path::new("mem")).unwrap();
        assert_eq!(back, rows);
    }

    #[test]
    fn from_batch_names_bad_values() {
        let batch = two_rows().to_batch().unwrap();
        let mut cols = batch.columns().to_vec();
        cols[16] = Arc::new(StringArray::from(vec!["car", "bus"]));
        let bad = RecordBatch::try_new(tracks_schema(), cols).unwrap();
        let e = TrackRows::from_batch(&bad, Path::new("f.parquet")).unwrap_err();
        assert!(
            e.to_string().contains("f.parquet: row 1: column `class`"),
            "{e}"
        );
        let short = batch.project(&[0, 1, 2]).unwrap();
        let e = TrackRows::from_batch(&short, Path::new("f.parquet")).unwrap_err();
        assert!(e.to_string().contains("missing column `is_ego`"), "{e}");
    }
}
