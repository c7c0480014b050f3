//! End to end: tracks files built by hand -> `rhp-features` -> `risk` and `windows` files,
//! checked against closed-form values of the scenes.
mod common;

use arrow::array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use common::{Row, constant_velocity, random_traffic, write_tracks, write_tracks_tagged};
use rhp_features::risk::{AgentState, perceived};
use rhp_features::stage::{FeaturesConfig, run};
use rhp_schemas::enums::Dataset;
use rhp_schemas::features::{STEP_FEATURES, risk, step_feature_index, windows};
use rhp_schemas::risk::RiskParams;
use rhp_schemas::runtime::parquet_io::read_checked;
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

/// Scene of recording `01` (road 1 unless said): ego 1 on a slanted course at (20, 3) m/s, steps
/// 0..60; vehicle 2 ahead-left, slower; vehicle 3 present for steps 10..=30 only, on a collision
/// course with 1 (t_m = 6 - t, d_m = 1.5 m); vehicle 4 beside 1 on road 2; vehicle 5 80 m ahead.
fn scene() -> Vec<Row> {
    let mut rows = constant_velocity("01", 1, 1, 0..60, 0.0, 0.0, 20.0, 3.0);
    rows.extend(constant_velocity("01", 2, 1, 0..60, 10.0, 3.5, 18.0, 3.0));
    rows.extend(constant_velocity(
        "01",
        3,
        1,
        10..31,
        -30.0,
        -1.5,
        25.0,
        3.0,
    ));
    rows.extend(constant_velocity("01", 4, 2, 0..60, 1.0, 0.0, 20.0, 3.0));
    rows.extend(constant_velocity("01", 5, 1, 0..60, 80.0, 12.0, 20.0, 3.0));
    rows
}

fn batches(path: &Path, artifact: &rhp_schemas::artifact::Artifact) -> RecordBatch {
    let b = read_checked(path, artifact).unwrap();
    arrow::compute::concat_batches(&b[0].schema(), &b).unwrap()
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> &'a T {
    b.column_by_name(name)
        .unwrap()
        .as_any()
        .downcast_ref::<T>()
        .unwrap()
}

fn tensor(b: &RecordBatch, name: &str, row: usize) -> Vec<f32> {
    let l = col::<FixedSizeListArray>(b, name);
    let v = l.value(row);
    v.as_any()
        .downcast_ref::<Float32Array>()
        .unwrap()
        .values()
        .to_vec()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

fn setup(rows: &[Row], name: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    write_tracks(
        &dir.path().join(format!("tracks/highD/{name}.parquet")),
        "highD",
        rows,
    );
    dir
}

#[test]
fn windows_match_the_tracks_they_came_from() {
    let dir = setup(&scene(), "01");
    let mut config = FeaturesConfig::new(dir.path());
    config.datasets = vec![Dataset::HighD];
    let s = run(&config).unwrap();
    assert_eq!(
        (s.risk[0].done, s.windows[0].done, s.exit_code()),
        (1, 1, 0)
    );
    let w = batches(&dir.path().join("windows/highD/01.parquet"), &windows(8));
    let ego = col::<Int64Array>(&w, "ego_id");
    let frame = col::<Int64Array>(&w, "t0_frame");
    // Every vehicle with 60 steps gives windows at steps 15..=34; vehicle 3 (21 steps) none.
    assert_eq!(w.num_rows(), 4 * 20);
    let mut by_key = HashMap::new();
    for r in 0..w.num_rows() {
        by_key.insert((ego.value(r), frame.value(r)), r);
    }
    for id in [1, 2, 4, 5] {
        let mut frames: Vec<i64> = (0..w.num_rows())
            .filter(|&r| ego.value(r) == id)
            .map(|r| frame.value(r))
            .collect();
        frames.sort();
        assert_eq!(
            frames,
            (15..=34).map(|k| 1 + 5 * k).collect::<Vec<_>>(),
            "ego {id}"
        );
    }
    assert!(!(0..w.num_rows()).any(|r| ego.value(r) == 3));

    // Ego 1 at t0 = step 20 (t = 4 s).
    let r = by_key[&(1, 101)];
    let speed = 20f64.hypot(3.0);
    let (c, s) = (20.0 / speed, 3.0 / speed);
    assert!(close(col::<Float64Array>(&w, "t0_s").value(r), 4.0, 1e-12));
    assert!(close(
        col::<Float64Array>(&w, "origin_x").value(r),
        80.0,
        1e-12
    ));
    assert!(close(
        col::<Float64Array>(&w, "origin_y").value(r),
        12.0,
        1e-12
    ));
    assert!(close(
        col::<Float64Array>(&w, "heading").value(r),
        3f64.atan2(20.0),
        1e-12
    ));
    // The future is the track shifted to the origin and rotated: straight ahead at `speed`.
    let fut = tensor(&w, "ego_future", r);
    for step in 0..25 {
        let f = &fut[step * 4..step * 4 + 4];
        assert!(
            close(f[0] as f64, speed * 0.2 * (step + 1) as f64, 1e-6),
            "{step}: {f:?}"
        );
        assert!(f[1].abs() < 1e-4 && close(f[2] as f64, speed, 1e-6) && f[3].abs() < 1e-5);
    }
    let hist = tensor(&w, "ego_hist", r);
    let nf = STEP_FEATURES.len();
    let fx = step_feature_index("x").unwrap();
    let valid = step_feature_index("valid").unwrap();
    assert!(close(hist[fx] as f64, -speed * 3.0, 1e-6));
    assert_eq!(hist[15 * nf + fx], 0.0);
    assert!((0..16).all(|s| hist[s * nf + valid] == 1.0));

    // Neighbours: 2 (4.03 m), then 3 (10.1 m); 4 is on road 2 and 5 beyond the radius.
    assert_eq!(col::<Int32Array>(&w, "num_neighbours").value(r), 2);
    let ids = col::<FixedSizeListArray>(&w, "nbr_ids").value(r);
    let ids = ids
        .as_any()
        .downcast_ref::<Int64Array>()
        .unwrap()
        .values()
        .to_vec();
    assert_eq!(ids, vec![2, 3, -1, -1, -1, -1, -1, -1]);
    // Vehicle 3 has rows from step 10 (history steps 5..=20 -> the first 5 masked) to step 30:
    // of the horizon ends at steps 25, 30, 35, 40, 45 only the first two exist.
    let mask = tensor(&w, "nbr_hist_mask", r);
    assert_eq!(
        &mask[16..32],
        &[[0.0; 5].as_slice(), [1.0; 11].as_slice()].concat()[..]
    );
    assert!(mask[..16].iter().all(|&m| m == 1.0) && mask[32..].iter().all(|&m| m == 0.0));
    let emask = tensor(&w, "nbr_endpoints_mask", r);
    assert_eq!(
        &emask[..10],
        &[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0]
    );
    let nh = tensor(&w, "nbr_hist", r);
    assert!(nh[16 * nf..(16 + 5) * nf].iter().all(|&v| v == 0.0));
    // Vehicle 3 at the 1 s horizon (t = 5 s): (-30 + 125, -1.5 + 15) - (80, 12), rotated.
    let ends = tensor(&w, "nbr_endpoints", r);
    let (dx, dy) = (95.0 - 80.0, 13.5 - 12.0);
    let e = &ends[5 * 4..5 * 4 + 4];
    assert!(
        close(e[0] as f64, c * dx + s * dy, 1e-6) && close(e[1] as f64, -s * dx + c * dy, 1e-5)
    );
    assert!(close(e[2] as f64, c * 25.0 + s * 3.0, 1e-6));
    // Vehicle 2's history at t0 in the ego frame: (82, 15.5) - (80, 12).
    let n2 = &nh[15 * nf..16 * nf];
    assert!(
        close(n2[0] as f64, c * 2.0 + s * 3.5, 1e-6)
            && close(n2[1] as f64, -s * 2.0 + c * 3.5, 1e-5)
    );
    assert_eq!(tensor(&w, "widths", r)[..3], [2.0, 2.0, 2.0]);
    assert_eq!(tensor(&w, "classes", r)[..4], [0.0, 0.0, 0.0, -1.0]);

    // Collision course with 3: t_m = 6 - t while 3 exists (steps <= 30), d_m = 1.5 <= d* = 2.
    let c5 = col::<BooleanArray>(&w, "collision_in_5s");
    // (step 30 is t_m = 0 up to rounding, so it is left out)
    for k in (15..=34).filter(|&k| k != 30) {
        let r = by_key[&(1, 1 + 5 * k)];
        assert_eq!(c5.value(r), k < 30, "step {k}");
    }
    // Split: highD by id of 5 -> 1..3 train (<= 3.5), 4 val (<= 4), 5 test.
    let split = col::<StringArray>(&w, "split");
    for (id, want) in [(1, "train"), (2, "train"), (4, "val"), (5, "test")] {
        assert_eq!(split.value(by_key[&(id, 101)]), want);
    }

    // The risk table: ego 1 at step 20 perceives 2 and 3 only.
    let rk = batches(&dir.path().join("risk/highD/01.parquet"), &risk());
    let rid = col::<Int64Array>(&rk, "agent_id");
    let rframe = col::<Int64Array>(&rk, "frame");
    let row = (0..rk.num_rows())
        .find(|&i| rid.value(i) == 1 && rframe.value(i) == 101)
        .unwrap();
    assert_eq!(col::<Int32Array>(&rk, "num_in_radius").value(row), 2);
    let at = |x0: f64, y0: f64, vx: f64, vy: f64| AgentState {
        x: x0 + vx * 4.0,
        y: y0 + vy * 4.0,
        vx,
        vy,
        heading: vy.atan2(vx),
        width: 2.0,
    };
    let want = perceived(
        &at(0.0, 0.0, 20.0, 3.0),
        &[at(10.0, 3.5, 18.0, 3.0), at(-30.0, -1.5, 25.0, 3.0)],
        &RiskParams::default(),
    );
    assert!(close(
        col::<Float64Array>(&rk, "rs_total").value(row),
        want.subjective,
        1e-12
    ));
    assert!(close(
        col::<Float64Array>(&rk, "ro_total").value(row),
        want.objective,
        1e-12
    ));
    assert!(close(
        col::<Float64Array>(&rk, "ro_rear").value(row),
        want.objective_components.rear,
        1e-12
    ));
    assert!(want.objective > 0.0);
    assert_eq!(col::<Int64Array>(&rk, "critical_id").value(row), 3);
    assert!(close(
        col::<Float64Array>(&rk, "collision_tca_s").value(row),
        2.0,
        1e-9
    ));
    // ... and the window carries the same values as features.
    let ro = step_feature_index("ro_total").unwrap();
    assert!(close(hist[15 * nf + ro] as f64, want.objective, 1e-6));
}

#[test]
fn stride_cuts_windows_on_the_recording_clock() {
    let dir = setup(&scene(), "01");
    let mut config = FeaturesConfig::new(dir.path());
    config.stride = 5;
    config.neighbours = 3;
    run(&config).unwrap();
    let w = batches(&dir.path().join("windows/highD/01.parquet"), &windows(3));
    let frame = col::<Int64Array>(&w, "t0_frame");
    let mut f: Vec<i64> = (0..w.num_rows()).map(|r| frame.value(r)).collect();
    f.sort();
    f.dedup();
    assert_eq!(f, vec![76, 101, 126, 151]);
    assert_eq!(w.num_rows(), 16);
}

#[test]
fn splits_do_not_leak_and_label_rates_are_plausible() {
    let mut rows = random_traffic("02", 7, 300, 3);
    rows.extend(random_traffic("03", 8, 200, 2).into_iter().map(|mut r| {
        r.recording = "03".into();
        r
    }));
    let dir = tempfile::tempdir().unwrap();
    let only02: Vec<Row> = rows
        .iter()
        .filter(|r| r.recording == "02")
        .cloned()
        .collect();
    let only03: Vec<Row> = rows
        .iter()
        .filter(|r| r.recording == "03")
        .cloned()
        .collect();
    write_tracks(
        &dir.path().join("tracks/highD/02.parquet"),
        "highD",
        &only02,
    );
    write_tracks(
        &dir.path().join("tracks/highD/03.parquet"),
        "highD",
        &only03,
    );
    let mut config = FeaturesConfig::new(dir.path());
    config.stride = 2;
    run(&config).unwrap();
    let mut split_of: HashMap<(String, i64), String> = HashMap::new();
    let (mut n, mut c5, mut c10) = (0usize, 0usize, 0usize);
    let mut per_split = HashMap::new();
    for rec in ["02", "03"] {
        let w = batches(
            &dir.path().join(format!("windows/highD/{rec}.parquet")),
            &windows(8),
        );
        let (e, sp) = (
            col::<Int64Array>(&w, "ego_id"),
            col::<StringArray>(&w, "split"),
        );
        let rc = col::<StringArray>(&w, "recording");
        for r in 0..w.num_rows() {
            let key = (rc.value(r).to_string(), e.value(r));
            let s = sp.value(r).to_string();
            assert_eq!(split_of.entry(key).or_insert_with(|| s.clone()), &s);
            *per_split.entry(s).or_insert(0usize) += 1;
            n += 1;
            c5 += col::<BooleanArray>(&w, "collision_in_5s").value(r) as usize;
            c10 += col::<BooleanArray>(&w, "collision_in_10s").value(r) as usize;
        }
    }
    assert_eq!(per_split.len(), 3, "{per_split:?}");
    let (r5, r10) = (c5 as f64 / n as f64, c10 as f64 / n as f64);
    assert!(n > 1000, "{n}");
    assert!(
        r5 > 0.0 && r5 < r10 && r10 < 0.5,
        "c5 {r5}, c10 {r10} of {n}"
    );
}

#[test]
fn incremental_runs_redo_only_what_changed() {
    let dir = setup(&scene(), "01");
    write_tracks(
        &dir.path().join("tracks/highD/02.parquet"),
        "highD",
        &random_traffic("02", 1, 40, 2),
    );
    let config = FeaturesConfig::new(dir.path());
    let s = run(&config).unwrap();
    assert_eq!((s.risk[0].done, s.windows[0].done), (2, 2));
    let s = run(&config).unwrap();
    assert_eq!(
        (
            s.risk[0].done,
            s.risk[0].skipped,
            s.windows[0].done,
            s.windows[0].skipped
        ),
        (0, 2, 0, 2)
    );
    // A changed tracks file redoes its risk and windows only.
    write_tracks(
        &dir.path().join("tracks/highD/02.parquet"),
        "highD",
        &random_traffic("02", 2, 40, 2),
    );
    let s = run(&config).unwrap();
    assert_eq!(
        (s.risk[0].done, s.windows[0].done, s.windows[0].skipped),
        (1, 1, 1)
    );
    // Changed parameters redo everything.
    let mut changed = config.clone();
    changed.params.t_star_s = 5.0;
    let s = run(&changed).unwrap();
    assert_eq!((s.risk[0].done, s.windows[0].done), (2, 2));
    // A removed tracks file has its outputs removed.
    std::fs::remove_file(dir.path().join("tracks/highD/02.parquet")).unwrap();
    let s = run(&changed).unwrap();
    assert_eq!((s.risk[0].removed, s.windows[0].removed), (1, 1));
    assert!(!dir.path().join("windows/highD/02.parquet").exists());
    assert!(!dir.path().join("risk/highD/02.parquet").exists());
}

fn cli(store: &Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_rhp-features"))
        .arg("--store")
        .arg(store)
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn bad_input_is_a_clear_error_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let rows = scene();
    write_tracks_tagged(
        &dir.path().join("tracks/highD/01.parquet"),
        "highD",
        &rows,
        Some("tracks/0"),
    );
    let out = cli(dir.path(), &["--datasets", "highD"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("schema is `tracks/0`, expected `tracks/1`"),
        "{err}"
    );
    assert!(!dir.path().join("risk/highD/01.parquet").exists());
    assert!(!dir.path().join("windows/highD").exists());

    write_tracks(&dir.path().join("tracks/highD/01.parquet"), "highD", &rows);
    let params = dir.path().join("p.json");
    for (text, what) in [
        (r#"{"gy_m": 0.0}"#, "`gy_m` is 0"),
        (r#"{"bp": 1.5}"#, "`bp` is 1.5"),
    ] {
        std::fs::write(&params, text).unwrap();
        let out = cli(dir.path(), &["--risk-params", params.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains(what) && err.contains("p.json"), "{err}");
    }
    for args in [
        &["--neighbours", "0"][..],
        &["--radius", "0"],
        &["--radius", "-5"],
    ] {
        let out = cli(dir.path(), args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(args[0]), "{err}");
    }
    assert!(!dir.path().join("risk/highD/01.parquet").exists());
    assert!(!dir.path().join("windows/highD/01.parquet").exists());
    // Tracks at 6.7 Hz (not a whole multiple of 5 Hz) cannot make 5 Hz windows.
    let fast: Vec<Row> = constant_velocity("01", 1, 1, 0..60, 0.0, 0.0, 20.0, 0.0)
        .into_iter()
        .map(|mut r| {
            r.t *= 0.75;
            r
        })
        .collect();
    write_tracks(&dir.path().join("tracks/highD/01.parquet"), "highD", &fast);
    let out = cli(dir.path(), &["--json"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("windows need tracks at 5 Hz"), "{err}");
    assert!(!dir.path().join("windows/highD/01.parquet").exists());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["windows"][0]["failed"].as_array().unwrap().len(), 1);
    // And a good run through the CLI.
    write_tracks(&dir.path().join("tracks/highD/01.parquet"), "highD", &rows);
    let out = cli(dir.path(), &["--json", "--threads", "2"]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["windows"][0]["rows"], 80);
}

#[test]
fn shrp2_windows_use_the_ego_and_the_category_label() {
    let dir = tempfile::tempdir().unwrap();
    let mut rows = Vec::new();
    for (event, ego_speed, gap) in [("1001", 15.0, 30.0), ("1002", 12.0, 55.0)] {
        // SHRP2 frames: 0-based 10 Hz samples, decimated to 5 Hz (every other).
        let mut e = constant_velocity(event, 0, 0, 0..50, 0.0, 0.0, ego_speed, 0.0);
        e.extend(constant_velocity(event, 77, 0, 0..50, gap, 0.0, 8.0, 0.0));
        for r in &mut e {
            r.frame = 2 * (r.frame - 1) / 5;
            r.is_ego = r.agent_id == 0;
            r.lane_id = None;
            r.class = "vehicle";
        }
        rows.extend(e);
    }
    write_tracks(
        &dir.path().join("tracks/SHRP2/NearCrash.parquet"),
        "SHRP2",
        &rows,
    );
    let mut config = FeaturesConfig::new(dir.path());
    config.datasets = vec![Dataset::Shrp2];
    config.datasets_explicit = true;
    let s = run(&config).unwrap();
    assert_eq!(s.exit_code(), 0, "{:?}", s.lines());
    let w = batches(
        &dir.path().join("windows/SHRP2/NearCrash.parquet"),
        &windows(8),
    );
    assert_eq!(w.num_rows(), 2 * 10);
    let ego = col::<Int64Array>(&w, "ego_id");
    assert!((0..w.num_rows()).all(|r| ego.value(r) == 0));
    assert!((0..w.num_rows()).all(|r| col::<StringArray>(&w, "scenario").value(r) == "near_crash"));
    assert_eq!(tensor(&w, "lane_ids", 0)[..3], [-1.0, -1.0, -1.0]);
    assert_eq!(tensor(&w, "classes", 0)[..2], [2.0, 2.0]);
    let split = col::<StringArray>(&w, "split");
    let rec = col::<StringArray>(&w, "recording");
    for r in 0..w.num_rows() {
        assert_eq!(
            split.value(r),
            rhp_windows::split::shrp2_split(rec.value(r)).as_str()
        );
    }
    // A lead `gap` m ahead at 8 m/s: t_m = (gap - (v - 8) t0) / (v - 8).
    let c10 = col::<BooleanArray>(&w, "collision_in_10s");
    let t0 = col::<Float64Array>(&w, "t0_s");
    let mut seen = [0, 0];
    for r in 0..w.num_rows() {
        let (v, gap) = if rec.value(r) == "1001" {
            (15.0, 30.0)
        } else {
            (12.0, 55.0)
        };
        let tm = (gap - (v - 8.0) * t0.value(r)) / (v - 8.0);
        assert_eq!(
            c10.value(r),
            (0.0..=10.0).contains(&tm),
            "{} {}",
            rec.value(r),
            t0.value(r)
        );
        seen[c10.value(r) as usize] += 1;
    }
    assert!(seen[0] > 0 && seen[1] > 0, "{seen:?}");
    // With the ingest's events table, its per-event labels win over the file name, and a
    // changed events table redoes the windows.
    common::write_events(
        &dir.path().join("tracks/SHRP2/events/NearCrash.parquet"),
        &[("1001", "crash"), ("1002", "safe")],
    );
    let s = run(&config).unwrap();
    assert_eq!((s.risk[0].skipped, s.windows[0].done), (1, 1));
    let w = batches(
        &dir.path().join("windows/SHRP2/NearCrash.parquet"),
        &windows(8),
    );
    let (rec, scen) = (
        col::<StringArray>(&w, "recording"),
        col::<StringArray>(&w, "scenario"),
    );
    for r in 0..w.num_rows() {
        let want = if rec.value(r) == "1001" {
            "crash"
        } else {
            "safe"
        };
        assert_eq!(scen.value(r), want);
    }
    common::write_events(
        &dir.path().join("tracks/SHRP2/events/NearCrash.parquet"),
        &[("1001", "crash")],
    );
    let s = run(&config).unwrap();
    assert!(
        s.windows[0].failed[0].error.contains("event `1002`"),
        "{:?}",
        s.windows[0].failed
    );
    // Without an SHRP2 tracks folder, naming the dataset is an error.
    let empty = tempfile::tempdir().unwrap();
    let mut config = FeaturesConfig::new(empty.path());
    config.datasets = vec![Dataset::Shrp2];
    config.datasets_explicit = true;
    assert!(
        run(&config)
            .unwrap_err()
            .to_string()
            .contains("no tracks of SHRP2")
    );
}

#[test]
fn a_value_too_large_for_the_windows_is_refused_naming_the_recording_and_the_row() {
    // Vehicle 5 (80 m ahead, a neighbour of no one) is at x = 1e308 on one step: finite in the
    // tracks (f64) but beyond the windows' f32, and its differences overflow. Its own windows
    // would hold inf: the windows step refuses the file, naming the row, and writes nothing.
    let mut rows = scene();
    let k = rows
        .iter()
        .position(|r| r.agent_id == 5 && r.frame == 1 + 5 * 20)
        .unwrap();
    rows[k].x = 1e308;
    let dir = setup(&rows, "01");
    let out = cli(dir.path(), &["--datasets", "highD", "--stride", "1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    // The row of the file, counted independently: the rows are written sorted by agent, frame.
    let mut sorted: Vec<(i64, i64)> = rows.iter().map(|r| (r.agent_id, r.frame)).collect();
    sorted.sort();
    let row = sorted.iter().position(|&r| r == (5, 101)).unwrap();
    // Its first window is anchored at the last step of its first full history, whose 25-step
    // future holds step 20.
    let h = rhp_schemas::features::HISTORY_STEPS as i64;
    assert!(h - 1 < 20 && 20 <= h - 1 + rhp_schemas::features::FUTURE_STEPS as i64);
    let first = format!(
        "recording `01`: the window of agent 5 at frame {} would hold inf in `ego_future` (`x`)",
        1 + 5 * (h - 1)
    );
    for part in [
        "risk/highD/01.parquet",
        &first,
        &format!("computed from row {row} of this file (agent 5, frame 101; x 1e308"),
        "refused, not written",
    ] {
        assert!(err.contains(part), "`{part}` not in: {err}");
    }
    assert!(!dir.path().join("windows/highD/01.parquet").exists());
    let report = std::fs::read_dir(dir.path().join("windows/highD"))
        .map(|d| d.count())
        .unwrap_or(0);
    assert_eq!(report, 0, "no temporary file either");
}

#[test]
fn a_neighbour_value_too_large_for_the_windows_is_refused_naming_its_row() {
    // Vehicle 2 (a neighbour of 1) at vx = 1e308 on one step: the risk stays finite, but the
    // neighbour's horizon-end state in 1's window would be inf in f32. The row named is the
    // neighbour's, not the ego's.
    let mut rows = scene();
    let k = rows
        .iter()
        .position(|r| r.agent_id == 2 && r.frame == 1 + 5 * 20)
        .unwrap();
    rows[k].vx = 1e308;
    let dir = setup(&rows, "01");
    let out = cli(dir.path(), &["--datasets", "highD"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let mut sorted: Vec<(i64, i64)> = rows.iter().map(|r| (r.agent_id, r.frame)).collect();
    sorted.sort();
    let row = sorted.iter().position(|&r| r == (2, 101)).unwrap();
    let part = format!("computed from row {row} of this file (agent 2, frame 101;");
    assert!(
        err.contains("recording `01`: the window of agent 1 at frame ")
            && err.contains("in `nbr_end` (`vx`)")
            && err.contains(&part),
        "{err}"
    );
    assert!(dir.path().join("risk/highD/01.parquet").exists());
    assert!(!dir.path().join("windows/highD/01.parquet").exists());
}
