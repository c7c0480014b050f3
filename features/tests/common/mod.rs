//! Helpers of the end-to-end tests: tracks files built row by row.
#![allow(dead_code)]
use arrow::array::{ArrayRef, Float64Array, Int64Array, RecordBatch, StringArray};
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::tracks::TrackRows;
use std::path::Path;
use std::sync::Arc;

/// One tracks row (road frame).
#[derive(Debug, Clone)]
pub struct Row {
    pub recording: String,
    pub agent_id: i64,
    pub is_ego: bool,
    pub frame: i64,
    pub t: f64,
    pub road: i32,
    pub x: f64,
    pub y: f64,
    pub vx: f64,
    pub vy: f64,
    pub ax: f64,
    pub ay: f64,
    pub heading: f64,
    pub length: f64,
    pub width: f64,
    pub class: &'static str,
    pub lane_id: Option<i32>,
}

/// A vehicle moving at constant velocity, sampled at 5 Hz on the highD frame clock (frame
/// 1 + 5 k at t = 0.2 k), for steps `k0..k1`.
#[allow(clippy::too_many_arguments)]
pub fn constant_velocity(
    recording: &str,
    id: i64,
    road: i32,
    steps: std::ops::Range<i64>,
    x0: f64,
    y0: f64,
    vx: f64,
    vy: f64,
) -> Vec<Row> {
    steps
        .map(|k| {
            let t = 0.2 * k as f64;
            Row {
                recording: recording.into(),
                agent_id: id,
                is_ego: false,
                frame: 1 + 5 * k,
                t,
                road,
                x: x0 + vx * t,
                y: y0 + vy * t,
                vx,
                vy,
                ax: 0.0,
                ay: 0.0,
                heading: vy.atan2(vx),
                length: 4.5,
                width: 2.0,
                class: "car",
                lane_id: Some(3),
            }
        })
        .collect()
}

/// Writes rows (sorted by agent, then frame) as a `tracks` file of `dataset`.
pub fn write_tracks(path: &Path, dataset: &str, rows: &[Row]) {
    write_tracks_tagged(path, dataset, rows, None);
}

/// Like [`write_tracks`], with another schema tag when given.
pub fn write_tracks_tagged(path: &Path, dataset: &str, rows: &[Row], tag: Option<&str>) {
    let mut rows = rows.to_vec();
    rows.sort_by_key(|r| (r.agent_id, r.frame));
    let mut schema = (*rhp_schemas::tracks::tracks_schema()).clone();
    if let Some(tag) = tag {
        schema.metadata.insert(
            rhp_schemas::artifact::SCHEMA_KEY.to_string(),
            tag.to_string(),
        );
    }
    let schema = Arc::new(schema);
    let dataset = dataset.parse().unwrap();
    let mut t = TrackRows::with_capacity(rows.len());
    for r in &rows {
        t.dataset.push(dataset);
        t.recording.push(r.recording.clone());
        t.agent_id.push(r.agent_id);
        t.is_ego.push(r.is_ego);
        t.frame.push(r.frame);
        t.t.push(r.t);
        t.road.push(r.road);
        t.x.push(r.x);
        t.y.push(r.y);
        t.vx.push(r.vx);
        t.vy.push(r.vy);
        t.ax.push(r.ax);
        t.ay.push(r.ay);
        t.heading.push(r.heading);
        t.length.push(r.length);
        t.width.push(r.width);
        t.class.push(r.class.parse().unwrap());
        t.lane_id.push(r.lane_id);
        for n in &mut t.neighbours {
            n.push(None);
        }
        t.in_event.push(None);
        t.length_is_default.push(false);
    }
    // The builder's batch under the (possibly re-tagged) schema; rows stay in (agent, frame)
    // order, as the callers sorted them.
    let batch =
        RecordBatch::try_new(schema.clone(), t.to_batch().unwrap().columns().to_vec()).unwrap();
    write_batches(path, &schema, &[batch], &WriteOptions::default()).unwrap();
}

/// A small deterministic traffic scene on `lanes` lanes of one road: vehicles enter at x = 0
/// at random times with random speeds and keep them (no car following), so faster ones close
/// in on slower ones ahead: a mix of safe gaps and collision courses.
pub fn random_traffic(recording: &str, seed: u64, vehicles: i64, lanes: i32) -> Vec<Row> {
    let mut state = seed.wrapping_mul(2654435761).wrapping_add(1);
    let mut rnd = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut rows = Vec::new();
    for id in 1..=vehicles {
        let lane = (rnd() * lanes as f64) as i32;
        let speed = 24.0 + rnd() * 12.0;
        let k0 = (rnd() * 1500.0) as i64;
        let steps = (400.0 / speed / 0.2) as i64;
        let y = -1.75 - 3.5 * lane as f64 + (rnd() - 0.5) * 0.6;
        let x0 = -speed * 0.2 * k0 as f64;
        let mut v = constant_velocity(recording, id, 1, k0..k0 + steps, x0, y, speed, 0.0);
        for r in &mut v {
            r.lane_id = Some(2 + lane);
        }
        rows.extend(v);
    }
    rows
}

/// Writes an `events` table giving each (recording, scenario).
pub fn write_events(path: &Path, events: &[(&str, &str)]) {
    use rhp_schemas::events::events_schema;
    let schema = events_schema();
    let n = events.len();
    let s = |v: Vec<&str>| -> ArrayRef { Arc::new(StringArray::from(v)) };
    let f = |v: f64| -> ArrayRef { Arc::new(Float64Array::from(vec![v; n])) };
    let i = |v: i64| -> ArrayRef { Arc::new(Int64Array::from(vec![v; n])) };
    let cols: Vec<ArrayRef> = vec![
        s(vec!["SHRP2"; n]),
        s(events.iter().map(|e| e.0).collect()),
        Arc::new(Int64Array::from(
            events
                .iter()
                .map(|e| e.0.parse::<i64>().unwrap())
                .collect::<Vec<_>>(),
        )),
        s(vec!["NearCrash"; n]),
        s(events.iter().map(|e| e.1).collect()),
        s(vec!["NearCrash/Ego_birdseye.h5"; n]),
        f(4.5),
        f(1.8),
        i(100),
        f(9.9),
        i(1),
        Arc::new(Float64Array::from(vec![None::<f64>; n])),
        Arc::new(Float64Array::from(vec![None::<f64>; n])),
        Arc::new(Float64Array::from(vec![None::<f64>; n])),
        Arc::new(Int64Array::from(vec![None::<i64>; n])),
        i(0),
    ];
    let batch = RecordBatch::try_new(schema.clone(), cols).unwrap();
    write_batches(path, &schema, &[batch], &WriteOptions::default()).unwrap();
}
