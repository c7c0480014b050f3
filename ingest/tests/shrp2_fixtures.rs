//! The real-pandas fixtures (written by `fixtures/shrp2/make_fixtures.py` with pandas +
//! PyTables) read correctly, and the ingest of the miniature release gives the values the
//! conversion formulas give. Expected values are recomputed here from the closed forms that the
//! script documents.
mod shrp2_common;
use arrow::array::{Array, AsArray};
use arrow::datatypes::{Float64Type, Int64Type};
use rhp_ingest::shrp2::table::{Frame, Values};
use shrp2_common::*;

/// (event, first timestamp, ego samples, is crash, [(target, sample indices)]) as in the script.
type FixtureEvent = (i64, i64, i64, bool, Vec<(i64, Vec<i64>)>);

fn events() -> Vec<FixtureEvent> {
    vec![
        (
            101,
            1000,
            6,
            true,
            vec![(7001, vec![0, 1, 2, 3, 4, 5]), (7002, vec![2, 3, 5])],
        ),
        (102, 50000, 5, true, vec![(9, vec![0, 1, 2])]),
        (301, 200, 4, false, vec![(31, vec![1, 2, 3])]),
        (302, 0, 3, false, vec![]),
        (303, 123400, 4, false, vec![(41, vec![0, 1]), (42, vec![3])]),
    ]
}

fn ego_value(col: &str, k: i64) -> f64 {
    let k = k as f64;
    match col {
        "time" => 0.1 * k,
        "x_ekf" => 10.0 * 0.1 * k,
        "y_ekf" => 0.1 * k,
        "psi_ekf" => 0.05 * k,
        "v_ekf" => 10.0 + 0.5 * k,
        "omega_ekf" => 0.02,
        "acc_ekf" => -1.5,
        _ => unreachable!(),
    }
}

fn object_value(col: &str, j: usize, k: i64) -> f64 {
    let (j, k) = (j as f64, k as f64);
    match col {
        "time" => 0.1 * k,
        "x_ekf" => 20.0 + 5.0 * j - 2.0 * (0.1 * k),
        "y_ekf" => 3.5 - 0.25 * j,
        "v_ekf" => 8.0 + 0.3 * k + 0.01 * k * k,
        "psi_ekf" => 0.1 * j + 0.02 * k,
        _ => unreachable!(),
    }
}

fn check_ego_frame(frame: &Frame, ids: &[i64]) {
    let names: Vec<&str> = frame.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "event_id",
            "timestamp",
            "time",
            "x_ekf",
            "y_ekf",
            "psi_ekf",
            "v_ekf",
            "omega_ekf",
            "acc_ekf",
            "event"
        ]
    );
    for c in &frame.columns {
        let want = if ["event_id", "timestamp", "event"].contains(&c.name.as_str()) {
            "int64"
        } else {
            "float64"
        };
        assert_eq!(c.dtype, want, "{}", c.name);
    }
    let evs = events();
    let mut row = 0;
    for &id in ids {
        let (_, ts0, n, crash, _) = evs.iter().find(|e| e.0 == id).unwrap().clone();
        for k in 0..n {
            assert_eq!(frame.i64s("event_id").unwrap()[row], id);
            assert_eq!(frame.i64s("timestamp").unwrap()[row], ts0 + 100 * k);
            assert_eq!(
                frame.i64s("event").unwrap()[row],
                i64::from(crash && k >= 2)
            );
            for col in [
                "time",
                "x_ekf",
                "y_ekf",
                "psi_ekf",
                "v_ekf",
                "omega_ekf",
                "acc_ekf",
            ] {
                assert_eq!(
                    frame.f64s(col).unwrap()[row],
                    ego_value(col, k),
                    "{col} row {row}"
                );
            }
            row += 1;
        }
    }
    assert_eq!(frame.rows, row);
}

fn check_surrounding_frame(frame: &Frame, ids: &[i64]) {
    let names: Vec<&str> = frame.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "event_id",
            "target_id",
            "timestamp",
            "time",
            "x_ekf",
            "y_ekf",
            "v_ekf",
            "psi_ekf"
        ]
    );
    let evs = events();
    let mut row = 0;
    for &id in ids {
        let (_, ts0, _, _, objects) = evs.iter().find(|e| e.0 == id).unwrap().clone();
        for (j, (target, ks)) in objects.iter().enumerate() {
            for &k in ks {
                assert_eq!(frame.i64s("event_id").unwrap()[row], id);
                assert_eq!(frame.i64s("target_id").unwrap()[row], *target);
                assert_eq!(frame.i64s("timestamp").unwrap()[row], ts0 + 100 * k);
                for col in ["time", "x_ekf", "y_ekf", "v_ekf", "psi_ekf"] {
                    assert_eq!(
                        frame.f64s(col).unwrap()[row],
                        object_value(col, j, k),
                        "{col} row {row}"
                    );
                }
                row += 1;
            }
        }
    }
    assert_eq!(frame.rows, row);
}

#[test]
fn pandas_stores_read_with_values_dtypes_and_row_counts() {
    let rel = fixtures().join("release");
    // Uncompressed contiguous stores (two blocks each: int64 and float64).
    check_ego_frame(
        &Frame::read(&rel.join("Crash/Ego_birdseye.h5")).unwrap(),
        &[101, 102],
    );
    check_surrounding_frame(
        &Frame::read(&rel.join("Crash/Surrounding_birdseye.h5")).unwrap(),
        &[101, 102],
    );
    check_ego_frame(
        &Frame::read(&rel.join("SafeBaseline/Ego_birdseye_0.h5")).unwrap(),
        &[301],
    );
    // A SafeBaseline-style chunk written with complevel=5 (chunked, shuffle + zlib).
    check_ego_frame(
        &Frame::read(&rel.join("SafeBaseline/Ego_birdseye_1.h5")).unwrap(),
        &[302, 303],
    );
    check_surrounding_frame(
        &Frame::read(&rel.join("SafeBaseline/Surrounding_birdseye_1.h5")).unwrap(),
        &[302, 303],
    );
    // The same tables exported by pandas to CSV read to the same values.
    let csv = fixtures().join("Crash_csv");
    check_ego_frame_values_only(&Frame::read(&csv.join("Ego_birdseye.csv")).unwrap());
}

fn check_ego_frame_values_only(csv: &Frame) {
    let h5 = Frame::read(&fixtures().join("release/Crash/Ego_birdseye.h5")).unwrap();
    assert_eq!(csv.rows, h5.rows);
    for c in ["event_id", "timestamp", "event"] {
        assert_eq!(csv.i64s(c).unwrap(), h5.i64s(c).unwrap(), "{c}");
    }
    for c in [
        "time",
        "x_ekf",
        "y_ekf",
        "psi_ekf",
        "v_ekf",
        "omega_ekf",
        "acc_ekf",
    ] {
        assert_eq!(csv.f64s(c).unwrap(), h5.f64s(c).unwrap(), "{c}");
    }
}

#[test]
fn every_block_dtype_decodes() {
    let f = Frame::read(&fixtures().join("dtypes.h5")).unwrap();
    assert_eq!(f.rows, 10);
    let dtypes: Vec<(&str, &str)> = f
        .columns
        .iter()
        .map(|c| (c.name.as_str(), c.dtype.as_str()))
        .collect();
    assert_eq!(
        dtypes,
        [
            ("f64", "float64"),
            ("i64", "int64"),
            ("f32", "float32"),
            ("i32", "int32"),
            ("u8", "uint8"),
            ("flag", "bool")
        ]
    );
    let r: Vec<i64> = (0..10).collect();
    assert_eq!(
        f.f64s("f64").unwrap(),
        r.iter().map(|&x| 0.5 * x as f64).collect::<Vec<_>>()
    );
    assert_eq!(
        f.i64s("i64").unwrap(),
        r.iter().map(|&x| 1_000_000_000_000 + x).collect::<Vec<_>>()
    );
    assert_eq!(
        f.f64s("f32").unwrap(),
        r.iter().map(|&x| 0.25 * x as f64).collect::<Vec<_>>()
    );
    assert_eq!(
        f.i64s("i32").unwrap(),
        r.iter().map(|&x| -x).collect::<Vec<_>>()
    );
    assert_eq!(f.i64s("u8").unwrap(), r);
    assert_eq!(
        f.columns[5].values,
        Values::Bool(r.iter().map(|x| x % 2 == 1).collect())
    );
}

#[test]
fn ingest_of_the_fixture_release_follows_the_conversion() {
    let store = tempfile::tempdir().unwrap();
    let summary = ingest(&fixtures().join("release"), store.path(), 10);
    assert_eq!((summary.done, summary.failed.len()), (3, 0), "{summary:?}");
    let dir = store.path().join("tracks/SHRP2");
    let crash = read_tracks(&dir.join("Crash.parquet"));
    // Event 101: metadata ego 4.8 x 1.9, target 7001 of 5.0 x 2.1.
    for k in 0..6 {
        let r = &crash[&("101".to_string(), 0, k)];
        let (x, y, psi, v) = (
            ego_value("x_ekf", k),
            ego_value("y_ekf", k),
            ego_value("psi_ekf", k),
            ego_value("v_ekf", k),
        );
        assert!(r.is_ego);
        assert_eq!((r.length, r.width, r.length_is_default), (4.8, 1.9, false));
        assert_eq!(r.class, "vehicle");
        close(r.t, 0.1 * k as f64, 1e-12, "t");
        close(r.x, x, 1e-12, "x");
        close(r.y, y, 1e-12, "y");
        close(r.heading, psi, 1e-12, "heading");
        close(r.vx, v * psi.cos(), 1e-12, "vx");
        close(r.vy, v * psi.sin(), 1e-12, "vy");
        // Longitudinal -1.5 m/s^2 plus centripetal v * omega (omega = 0.02 rad/s).
        close(r.ax, -1.5 * psi.cos() - v * 0.02 * psi.sin(), 1e-12, "ax");
        close(r.ay, -1.5 * psi.sin() + v * 0.02 * psi.cos(), 1e-12, "ay");
        assert_eq!(r.in_event, Some(k >= 2));
    }
    for (j, target, len, wid, default) in [
        (0usize, 7001i64, 5.0, 2.1, false),
        (1, 7002, 4.5, 1.8, true),
    ] {
        let ks: Vec<i64> = if j == 0 {
            (0..6).collect()
        } else {
            vec![2, 3, 5]
        };
        for &k in &ks {
            let r = &crash[&("101".to_string(), target, k)];
            let psi = object_value("psi_ekf", j, k);
            let v = object_value("v_ekf", j, k);
            assert!(!r.is_ego);
            assert_eq!(
                (r.length, r.width, r.length_is_default),
                (len, wid, default)
            );
            close(
                r.x,
                object_value("x_ekf", j, k) - 0.5 * len * psi.cos(),
                1e-12,
                "object x",
            );
            close(
                r.y,
                object_value("y_ekf", j, k) - 0.5 * len * psi.sin(),
                1e-12,
                "object y",
            );
            close(r.vx, v * psi.cos(), 1e-12, "object vx");
            assert_eq!(r.in_event, Some(k >= 2), "the ego's flag at that step");
        }
        // Finite differences of vx = v cos(psi) at 10 Hz.
        let vx = |k: i64| object_value("v_ekf", j, k) * object_value("psi_ekf", j, k).cos();
        let ax = |k: i64| crash[&("101".to_string(), target, k)].ax;
        if j == 0 {
            close(ax(0), (vx(1) - vx(0)) / 0.1, 1e-9, "forward difference");
            close(ax(3), (vx(4) - vx(2)) / 0.2, 1e-9, "central difference");
            close(ax(5), (vx(5) - vx(4)) / 0.1, 1e-9, "backward difference");
        } else {
            close(ax(2), (vx(3) - vx(2)) / 0.1, 1e-9, "run start");
            close(ax(3), (vx(3) - vx(2)) / 0.1, 1e-9, "run end");
            assert_eq!(ax(5), 0.0, "a lone sample");
        }
    }
    assert_eq!(crash.len(), 6 + 6 + 3 + 5 + 3);
    assert!(crash.keys().filter(|k| k.0 == "102" && k.1 == 9).count() == 3);
    assert!(
        crash[&("102".to_string(), 9, 0)].length_is_default,
        "102 has no target in the metadata"
    );

    // The events table.
    let ev = read_events(&dir.join("events/Crash.parquet"));
    let b = &ev[0];
    assert_eq!(b.num_rows(), 2);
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
    assert_eq!(s("recording").value(0), "101");
    assert_eq!(s("category").value(0), "Crash");
    assert_eq!(s("scenario").value(0), "crash");
    assert_eq!(s("source_file").value(0), "Crash/Ego_birdseye.h5");
    assert_eq!(
        (f("ego_length").value(0), f("ego_width").value(0)),
        (4.8, 1.9)
    );
    assert_eq!(
        (i("num_samples").value(0), i("num_objects").value(0)),
        (6, 2)
    );
    close(f("duration").value(0), 0.5, 1e-12, "duration");
    close(f("event_start").value(0), 0.2, 1e-12, "event start");
    close(f("event_end").value(0), 0.5, 1e-12, "event end");
    close(
        f("impact").value(0),
        0.5,
        1e-12,
        "impact = (1500 - 1000) ms",
    );
    assert_eq!(i("target_id").value(0), 7001);
    assert_eq!(i("timestamp_start").value(0), 1000);
    // Event 102 is a crash without impact time or target in the metadata.
    close(f("event_start").value(1), 0.2, 1e-12, "102 start");
    close(f("event_end").value(1), 0.4, 1e-12, "102 end");
    assert!(f("impact").is_null(1) && i("target_id").is_null(1));

    // SafeBaseline chunks: one output per chunk; event 303's timestamps start at 123400 ms.
    let safe1 = read_tracks(&dir.join("SafeBaseline_1.parquet"));
    assert_eq!(safe1.len(), 3 + 4 + 2 + 1);
    assert_eq!(safe1[&("303".to_string(), 42, 3)].in_event, Some(false));
    let ev = read_events(&dir.join("events/SafeBaseline_1.parquet"));
    assert_eq!(
        ev[0]
            .column_by_name("scenario")
            .unwrap()
            .as_string::<i32>()
            .value(0),
        "safe"
    );
    assert!(dir.join("SafeBaseline_0.parquet").is_file());
}

#[test]
fn five_hz_keeps_the_even_frames_of_each_event_clock() {
    let store = tempfile::tempdir().unwrap();
    ingest(&fixtures().join("release"), store.path(), 5);
    let crash = read_tracks(&store.path().join("tracks/SHRP2/Crash.parquet"));
    let frames = |rec: &str, agent: i64| -> Vec<i64> {
        crash
            .keys()
            .filter(|k| k.0 == rec && k.1 == agent)
            .map(|k| k.2)
            .collect()
    };
    assert_eq!(frames("101", 0), [0, 2, 4]);
    assert_eq!(frames("101", 7002), [2]);
    assert_eq!(frames("102", 0), [0, 2, 4]);
    // Decimation keeps the 10 Hz finite difference (central at frame 2 of target 7001).
    let vx = |k: i64| object_value("v_ekf", 0, k) * object_value("psi_ekf", 0, k).cos();
    close(
        crash[&("101".to_string(), 7001, 2)].ax,
        (vx(3) - vx(1)) / 0.2,
        1e-9,
        "ax at 5 Hz",
    );
}

#[test]
fn csv_and_parquet_exports_ingest_like_the_h5_files() {
    let h5_store = tempfile::tempdir().unwrap();
    let raw = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixtures().join("release/metadata_birdseye.csv"),
        raw.path().join("metadata_birdseye.csv"),
    )
    .unwrap();
    copy_dir(&fixtures().join("release/Crash"), &raw.path().join("Crash"));
    ingest(raw.path(), h5_store.path(), 5);
    let want = read_tracks(&h5_store.path().join("tracks/SHRP2/Crash.parquet"));

    // CSV (as pandas exported them).
    for f in ["Ego_birdseye.h5", "Surrounding_birdseye.h5"] {
        std::fs::remove_file(raw.path().join("Crash").join(f)).unwrap();
    }
    copy_dir(&fixtures().join("Crash_csv"), &raw.path().join("Crash"));
    let store = tempfile::tempdir().unwrap();
    ingest(raw.path(), store.path(), 5);
    assert_eq!(
        read_tracks(&store.path().join("tracks/SHRP2/Crash.parquet")),
        want
    );

    // Parquet, written here from the h5 tables' columns.
    for name in ["Ego_birdseye", "Surrounding_birdseye"] {
        let frame = Frame::read(&fixtures().join(format!("release/Crash/{name}.h5"))).unwrap();
        write_parquet_export(&frame, &raw.path().join(format!("Crash/{name}.parquet")));
        std::fs::remove_file(raw.path().join(format!("Crash/{name}.csv"))).unwrap();
    }
    let store = tempfile::tempdir().unwrap();
    ingest(raw.path(), store.path(), 5);
    assert_eq!(
        read_tracks(&store.path().join("tracks/SHRP2/Crash.parquet")),
        want
    );
}

#[test]
fn reruns_are_incremental() {
    let raw = tempfile::tempdir().unwrap();
    copy_dir(&fixtures().join("release"), raw.path());
    let store = tempfile::tempdir().unwrap();
    let s = ingest(raw.path(), store.path(), 5);
    assert_eq!((s.done, s.skipped, s.removed), (3, 0, 0));
    let s = ingest(raw.path(), store.path(), 5);
    assert_eq!((s.done, s.skipped, s.removed, s.rows), (0, 3, 0, 0));
    // A removed chunk has its outputs removed.
    for f in ["Ego_birdseye_0.h5", "Surrounding_birdseye_0.h5"] {
        std::fs::remove_file(raw.path().join("SafeBaseline").join(f)).unwrap();
    }
    let s = ingest(raw.path(), store.path(), 5);
    assert_eq!((s.done, s.skipped, s.removed), (0, 2, 1));
    let dir = store.path().join("tracks/SHRP2");
    assert!(!dir.join("SafeBaseline_0.parquet").exists());
    assert!(!dir.join("events/SafeBaseline_0.parquet").exists());
    // --categories runs only those, and keeps the others' outputs.
    let mut a = args(raw.path(), store.path(), 10);
    a.categories = Some(vec!["Crash".into()]);
    let s = rhp_ingest::shrp2::run(&a).unwrap();
    assert_eq!((s.done, s.skipped, s.removed), (1, 0, 0));
    assert!(dir.join("SafeBaseline_1.parquet").exists());
    // A changed rate redoes everything.
    let s = ingest(raw.path(), store.path(), 2);
    assert_eq!(s.done, 2);
}
