//! The sampling switches (`docs/sampling.md`), each against what it says and nothing else:
//! raw-rate tracks with the default anchors give the windows of 5 Hz tracks; anchors on every
//! frame give every raw frame, and at the 5 Hz phase the same windows; the authors' slot
//! selection picks, in a hand-built scene, the vehicles a hand computation of their rule picks.
mod common;

use arrow::array::{Array, FixedSizeListArray, Int32Array, Int64Array, RecordBatch};
use common::{Row, constant_velocity, write_tracks};
use rhp_features::stage::{FeaturesConfig, Preset, run};
use rhp_schemas::enums::{Anchors, NeighbourSelection};
use rhp_schemas::features::{Sampling, windows};
use rhp_schemas::runtime::parquet_io::read_checked;
use std::path::Path;

/// A vehicle weaving about its lane at 25 Hz on the highD clock (frame 1 + k at t = 0.04 k) for
/// frames `f0..f1`: a sinusoidal lateral motion and a slow speed change, so every feature
/// changes from frame to frame.
fn weaving(id: i64, lane: i32, frames: std::ops::Range<i64>, x0: f64, speed: f64) -> Vec<Row> {
    let y0 = -1.75 - 3.5 * f64::from(lane - 2);
    let (amp, w, acc) = (
        0.3 + 0.05 * id as f64,
        0.7 + 0.1 * id as f64,
        0.05 * id as f64 - 0.2,
    );
    frames
        .map(|f| {
            let t = 0.04 * (f - 1) as f64;
            let (vx, vy) = (speed + acc * t, amp * w * (w * t).cos());
            Row {
                recording: "01".into(),
                agent_id: id,
                is_ego: false,
                frame: f,
                t,
                road: 1,
                x: x0 + speed * t + 0.5 * acc * t * t,
                y: y0 + amp * (w * t).sin(),
                vx,
                vy,
                ax: acc,
                ay: -amp * w * w * (w * t).sin(),
                heading: vy.atan2(vx),
                length: 4.0 + 0.2 * id as f64,
                width: 1.8 + 0.02 * id as f64,
                class: "car",
                lane_id: Some(lane),
            }
        })
        .collect()
}

/// Eight vehicles on three lanes over 16 s at 25 Hz; 6 and 7 enter or leave mid-way (partial
/// neighbour histories and endpoints), 8 is too short to be an ego.
fn raw_scene() -> Vec<Row> {
    let mut rows = Vec::new();
    for (id, lane, x0, speed) in [
        (1, 2, 0.0, 30.0),
        (2, 2, 25.0, 27.0),
        (3, 1, 8.0, 33.0),
        (4, 3, -12.0, 26.0),
        (5, 1, -30.0, 31.0),
    ] {
        rows.extend(weaving(id, lane, 1..402, x0, speed));
    }
    rows.extend(weaving(6, 3, 60..402, 20.0, 25.0));
    rows.extend(weaving(7, 2, 1..260, -20.0, 29.0));
    rows.extend(weaving(8, 1, 100..180, 40.0, 28.0));
    rows
}

/// The rows a 5 Hz ingest keeps of 25 Hz highD rows (frames 1, 6, 11, ...).
fn decimated(rows: &[Row]) -> Vec<Row> {
    rows.iter()
        .filter(|r| (r.frame - 1) % 5 == 0)
        .cloned()
        .collect()
}

fn windows_of(store: &Path, config: &FeaturesConfig) -> RecordBatch {
    let s = run(config).unwrap();
    assert_eq!(s.exit_code(), 0, "{:?}", s.lines());
    let path = store.join("windows/highD/01.parquet");
    let b = read_checked(&path, &windows(config.neighbours)).unwrap();
    arrow::compute::concat_batches(&b[0].schema(), &b).unwrap()
}

fn store_with(rows: &[Row]) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_tracks(&dir.path().join("tracks/highD/01.parquet"), "highD", rows);
    dir
}

fn keys(b: &RecordBatch) -> Vec<(i64, i64)> {
    let ego = b.column_by_name("ego_id").unwrap();
    let ego = ego.as_any().downcast_ref::<Int64Array>().unwrap();
    let t0 = b.column_by_name("t0_frame").unwrap();
    let t0 = t0.as_any().downcast_ref::<Int64Array>().unwrap();
    (0..b.num_rows())
        .map(|r| (ego.value(r), t0.value(r)))
        .collect()
}

/// The rows of `b` whose (ego, t0 frame) is in `wanted`, in `b`'s order.
fn rows_of(b: &RecordBatch, wanted: &[(i64, i64)]) -> RecordBatch {
    let k = keys(b);
    let idx: Vec<u32> = (0..b.num_rows() as u32)
        .filter(|&r| wanted.contains(&k[r as usize]))
        .collect();
    let idx = arrow::array::UInt32Array::from(idx);
    arrow::compute::take_record_batch(b, &idx).unwrap()
}

/// Every column of two windows batches equal (the file metadata aside).
fn assert_same_windows(a: &RecordBatch, b: &RecordBatch) {
    assert_eq!(a.num_rows(), b.num_rows());
    for (f, (ca, cb)) in a
        .schema()
        .fields()
        .iter()
        .zip(a.columns().iter().zip(b.columns()))
    {
        assert_eq!(ca.as_ref(), cb.as_ref(), "column `{}` differs", f.name());
    }
}

#[test]
fn raw_rate_tracks_with_the_default_anchors_give_the_5hz_windows() {
    let raw = raw_scene();
    let (a, b) = (store_with(&raw), store_with(&decimated(&raw)));
    let from_raw = windows_of(a.path(), &FeaturesConfig::new(a.path()));
    let from_5hz = windows_of(b.path(), &FeaturesConfig::new(b.path()));
    // Egos 1..5 span 81 steps at 5 Hz: 81 - 15 - 25 windows each; 7 spans frames 1..259, 52
    // steps: 12 windows; 6 (frames 60..401, 69 steps) 29; 8 none.
    assert_eq!(from_5hz.num_rows(), 5 * 41 + 12 + 29);
    assert_same_windows(&from_raw, &from_5hz);
}

#[test]
fn anchors_on_every_frame_give_every_raw_frame_and_the_same_windows_at_the_5hz_phase() {
    let raw = raw_scene();
    let dir = store_with(&raw);
    let mut config = FeaturesConfig::new(dir.path());
    let default = windows_of(dir.path(), &config);
    config.sampling.anchors = Anchors::EveryFrame;
    let every = windows_of(dir.path(), &config);
    // Each ego of L raw frames anchors L - 75 - 125 windows: 401 frames (egos 1..5), 259 (7),
    // 342 (6): about 5x the 5 Hz windows.
    assert_eq!(every.num_rows(), 5 * 201 + 59 + 142);
    let k = keys(&every);
    for ego in [1, 6, 7] {
        let frames: Vec<i64> = k.iter().filter(|e| e.0 == ego).map(|e| e.1).collect();
        let first = raw.iter().find(|r| r.agent_id == ego).unwrap().frame + 75;
        let want: Vec<i64> = (first..first + frames.len() as i64).collect();
        assert_eq!(frames, want, "ego {ego}: one window per raw frame");
    }
    // The windows at the 5 Hz phase are the default windows, value for value.
    let phase: Vec<(i64, i64)> = k.iter().copied().filter(|e| (e.1 - 1) % 5 == 0).collect();
    assert_eq!(phase, keys(&default));
    assert_same_windows(&rows_of(&every, &phase), &default);
    // Stride counts raw frames: every 5th frame from the first is the 5 Hz phase here.
    config.stride = 5;
    let strided = windows_of(dir.path(), &config);
    assert_eq!(keys(&strided), phase);
}

#[test]
fn anchors_on_every_frame_of_5hz_tracks_are_refused() {
    let dir = store_with(&decimated(&raw_scene()));
    let mut config = FeaturesConfig::new(dir.path());
    config.apply_preset(Preset::Paper);
    let s = run(&config).unwrap();
    assert_eq!(s.exit_code(), 2);
    let err = &s.windows[0].failed[0].error;
    assert!(err.contains("--hz 25"), "{err}");
    assert!(!dir.path().join("windows/highD/01.parquet").exists());
}

/// The scene of `paper_neighbours`' hand computation (its `selection_by_hand` test), as
/// tracks: at t0 = 3 s (frame 76) every vehicle is at its designed place relative to ego 1
/// (30 m/s, lane 2); the others drive at 25 m/s unless said. Vehicle 70 is on the other road.
fn slot_scene() -> Vec<Row> {
    let mut rows = constant_velocity("01", 1, 1, 0..45, -90.0, 0.0, 30.0, 0.0);
    let mut add = |id: i64, lane: i32, x: f64, y: f64, v: f64, road: i32| {
        let mut r = constant_velocity("01", id, road, 0..45, x - 3.0 * v, y, v, 0.0);
        for r in &mut r {
            r.lane_id = Some(lane);
        }
        rows.extend(r);
    };
    for (k, x) in [10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 100.0]
        .into_iter()
        .enumerate()
    {
        add(10 + k as i64, 2, x, 0.0, 25.0, 1);
    }
    add(30, 2, -15.0, 0.0, 25.0, 1);
    add(31, 2, -90.0, 0.0, 25.0, 1);
    add(40, 1, 5.0, 3.5, 25.0, 1);
    add(41, 1, 60.0, 3.5, 25.0, 1);
    add(42, 1, -85.0, 3.5, 25.0, 1);
    add(50, 3, 20.0, -3.5, 30.0, 1);
    add(60, 0, 8.0, 7.0, 25.0, 1);
    add(70, 2, 3.0, 0.0, 30.0, 2);
    for r in &mut rows {
        if r.agent_id == 1 {
            r.lane_id = Some(2);
        }
    }
    rows
}

fn ids_of(b: &RecordBatch, ego: i64, t0: i64) -> Vec<i64> {
    let r = keys(b).iter().position(|k| *k == (ego, t0)).unwrap();
    let n = b.column_by_name("num_neighbours").unwrap();
    let n = n.as_any().downcast_ref::<Int32Array>().unwrap().value(r) as usize;
    let ids = b.column_by_name("nbr_ids").unwrap();
    let ids = ids.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
    let v = ids.value(r);
    let v = v.as_any().downcast_ref::<Int64Array>().unwrap();
    assert!(
        (n..v.len()).all(|k| v.value(k) == -1),
        "padding after the filled slots"
    );
    (0..n).map(|k| v.value(k)).collect()
}

#[test]
fn the_slot_selection_picks_what_the_authors_rule_picks() {
    let dir = store_with(&slot_scene());
    let mut config = FeaturesConfig::new(dir.path());
    config.neighbours = 30;
    let nearest = windows_of(dir.path(), &config);
    config.sampling.neighbours = NeighbourSelection::PaperSlots;
    let slots = windows_of(dir.path(), &config);
    assert_eq!(
        ids_of(&slots, 1, 76),
        [40, 10, 30, 11, 50, 12, 13, 14, 41],
        "see paper_neighbours::tests::selection_by_hand"
    );
    // The default: everything on the road within 60 m, nearest first (60 at 10.6 m, 15 at
    // 60 m; 41 at 60.1 m is out).
    assert_eq!(
        ids_of(&nearest, 1, 76),
        [40, 10, 60, 30, 11, 50, 12, 13, 14, 15]
    );
    // Only the neighbour columns differ: the same windows (keys, ego tensors).
    assert_eq!(keys(&slots), keys(&nearest));
    for name in [
        "ego_hist",
        "ego_future",
        "split",
        "t0_s",
        "origin_x",
        "heading",
    ] {
        assert_eq!(
            slots.column_by_name(name).unwrap().as_ref(),
            nearest.column_by_name(name).unwrap().as_ref(),
            "{name}"
        );
    }
}

#[test]
fn the_paper_preset_through_the_cli() {
    let dir = store_with(&raw_scene());
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_rhp-features"))
        .arg("--store")
        .arg(dir.path())
        .args(["--preset", "paper", "--json"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["windows"][0]["rows"], 5 * 201 + 59 + 142);
    let path = dir.path().join("windows/highD/01.parquet");
    let builder = rhp_schemas::runtime::parquet_io::open_checked(&path, &windows(30)).unwrap();
    let config = rhp_schemas::runtime::parquet_io::key_value(
        builder.metadata().file_metadata().key_value_metadata(),
        rhp_schemas::artifact::CONFIG_KEY,
    )
    .unwrap();
    let config: serde_json::Value = serde_json::from_str(&config).unwrap();
    assert_eq!(config["neighbours"], 30);
    assert_eq!(config["anchors"], "every-frame");
    assert_eq!(config["neighbour_selection"], "paper-slots");
    let mut want = FeaturesConfig::new(dir.path());
    want.apply_preset(Preset::Paper);
    assert_eq!(want.sampling, Sampling::paper());
    assert_eq!(want.neighbours, 30);
}

#[test]
fn the_keys_layout_assembles_to_the_dense_windows() {
    let dir = store_with(&raw_scene());
    let mut config = FeaturesConfig::new(dir.path());
    config.apply_preset(Preset::Paper);
    let dense = windows_of(dir.path(), &config);
    config.layout = Some(rhp_schemas::enums::WindowsLayout::Keys);
    let s = run(&config).unwrap();
    assert_eq!(s.exit_code(), 0, "{:?}", s.lines());
    let keys_file = dir.path().join("windows/highD/01.parquet");
    let keys =
        read_checked(&keys_file, &rhp_schemas::features::windows_keys(30)).expect("a keys file");
    let assembler = rhp_windows::assemble::Assembler::for_keys_file(&keys_file, 30).unwrap();
    let assembled: Vec<RecordBatch> = keys
        .iter()
        .map(|b| assembler.assemble(b).unwrap())
        .collect();
    let assembled = arrow::compute::concat_batches(&assembled[0].schema(), &assembled).unwrap();
    assert_same_windows(&assembled, &dense);
    // A neighbour the risk file does not hold at t0 is an error naming it.
    let mut broken = keys[0].columns().to_vec();
    let at = keys[0].schema().index_of("t0_frame").unwrap();
    broken[at] = std::sync::Arc::new(Int64Array::from(vec![1i64; keys[0].num_rows()]));
    let broken = RecordBatch::try_new(keys[0].schema(), broken).unwrap();
    let err = assembler.assemble(&broken).unwrap_err().to_string();
    assert!(err.contains("no complete window"), "{err}");
}

/// The layout left unset is chosen by the dense files' estimated size: the estimate is the
/// tracks' rows over the stride, and the rule switches to keys just past 4 GB.
#[test]
fn an_unset_layout_is_dense_below_the_size_limit_and_keys_above() {
    use rhp_features::stage::{
        DENSE_BYTES_PER_WINDOW, DENSE_LIMIT_BYTES, layout_by_size, layout_for,
    };
    use rhp_schemas::enums::WindowsLayout;
    let rows = raw_scene();
    let dir = store_with(&rows);
    let tracks = vec![dir.path().join("tracks/highD/01.parquet")];
    // A few thousand rows: far below the limit at any stride.
    assert_eq!(layout_by_size(&tracks, 1).unwrap(), WindowsLayout::Dense);
    let at_limit = DENSE_LIMIT_BYTES / DENSE_BYTES_PER_WINDOW;
    assert_eq!(layout_for(at_limit), WindowsLayout::Dense);
    assert_eq!(layout_for(at_limit + 1), WindowsLayout::Keys);
    // Full highD at the paper's sampling: about 23 M rows at 25 Hz, a window per row.
    assert_eq!(layout_for(23_000_000), WindowsLayout::Keys);
    // The same recordings at the default sampling (5 Hz rows): about 4.6 M windows.
    assert_eq!(layout_for(4_600_000), WindowsLayout::Dense);
    // A run with the layout unset writes the dense layout for this store and records it.
    let config = FeaturesConfig::new(dir.path());
    assert_eq!(config.layout, None);
    let dense = windows_of(dir.path(), &config);
    assert!(dense.num_rows() > 0);
}
