//! Helpers shared by the SHRP2 tests.
#![allow(dead_code)]
use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, Int64Type};
use rhp_ingest::options::IngestOptions;
use rhp_ingest::shrp2::{self, Shrp2Options};
use rhp_schemas::runtime::stage::Summary;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The fixtures folder.
pub fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/shrp2")
}

/// Copies a folder tree.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// Options of a run over `raw` into `store`.
pub fn args(raw: &Path, store: &Path, hz: u32) -> Shrp2Options {
    Shrp2Options {
        raw: raw.to_path_buf(),
        categories: None,
        stage: IngestOptions {
            hz,
            ..IngestOptions::new(store.to_path_buf())
        },
    }
}

/// Runs the ingest.
pub fn ingest(raw: &Path, store: &Path, hz: u32) -> Summary {
    shrp2::run(&args(raw, store, hz)).unwrap()
}

/// One `tracks` row, keyed by (recording, agent, frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub is_ego: bool,
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub ax: f64,
    pub ay: f64,
    pub heading: f64,
    pub length: f64,
    pub width: f64,
    pub class: String,
    pub in_event: Option<bool>,
    pub length_is_default: bool,
}

/// Reads a `tracks` file (schema-checked) into rows by (recording, agent, frame).
pub fn read_tracks(path: &Path) -> BTreeMap<(String, i64, i64), Row> {
    let batches =
        rhp_schemas::runtime::parquet_io::read_checked(path, &rhp_schemas::tracks::tracks())
            .unwrap();
    let mut out = BTreeMap::new();
    for b in &batches {
        let s = |n: &str| b.column_by_name(n).unwrap().as_string::<i32>().clone();
        let f = |n: &str| {
            b.column_by_name(n)
                .unwrap()
                .as_primitive::<Float64Type>()
                .clone()
        };
        let i = |n: &str| {
            b.column_by_name(n)
                .unwrap()
                .as_primitive::<Int64Type>()
                .clone()
        };
        let bo = |n: &str| b.column_by_name(n).unwrap().as_boolean().clone();
        let (rec, agent, frame, ds, class) = (
            s("recording"),
            i("agent_id"),
            i("frame"),
            s("dataset"),
            s("class"),
        );
        let (ego, ev, def) = (bo("is_ego"), bo("in_event"), bo("length_is_default"));
        let cols: Vec<_> = [
            "t", "x", "y", "vx", "vy", "ax", "ay", "heading", "length", "width",
        ]
        .iter()
        .map(|n| f(n))
        .collect();
        let road = b
            .column_by_name("road")
            .unwrap()
            .as_primitive::<arrow::datatypes::Int32Type>()
            .clone();
        for r in 0..b.num_rows() {
            assert_eq!(ds.value(r), "SHRP2");
            assert_eq!(road.value(r), 0);
            assert!(b.column_by_name("lane_id").unwrap().is_null(r));
            for n in rhp_schemas::tracks::NEIGHBOUR_ID_COLUMNS {
                assert!(b.column_by_name(n).unwrap().is_null(r));
            }
            let v = |c: usize| cols[c].value(r);
            out.insert(
                (rec.value(r).to_string(), agent.value(r), frame.value(r)),
                Row {
                    is_ego: ego.value(r),
                    t: v(0),
                    x: v(1),
                    y: v(2),
                    vx: v(3),
                    vy: v(4),
                    ax: v(5),
                    ay: v(6),
                    heading: v(7),
                    length: v(8),
                    width: v(9),
                    class: class.value(r).to_string(),
                    in_event: if ev.is_null(r) {
                        None
                    } else {
                        Some(ev.value(r))
                    },
                    length_is_default: def.value(r),
                },
            );
        }
    }
    out
}

/// Reads an `events` file (schema-checked).
pub fn read_events(path: &Path) -> Vec<RecordBatch> {
    rhp_schemas::runtime::parquet_io::read_checked(path, &rhp_schemas::events::events()).unwrap()
}

/// Writes `frame` as a Parquet export at `path`, as an analyst's `DataFrame.to_parquet` of the
/// table would.
pub fn write_parquet_export(frame: &rhp_ingest::shrp2::table::Frame, path: &Path) {
    let batch = frame.to_batch().unwrap();
    let file = std::fs::File::create(path).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();
}

/// Asserts |a - b| <= tol with a message.
pub fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}
