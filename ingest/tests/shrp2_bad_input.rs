//! Every bad input of the SHRP2 ingest gives a clear error naming the file, the event and the
//! column; nothing partial is written; `--keep-going` finishes the other units and exits 2.
mod shrp2_common;
use rhp_ingest::shrp2;
use rhp_schemas::runtime::stage::UnitError;
use shrp2_common::*;
use std::path::Path;

/// A release with Crash as the CSV exports (easy to edit) and the SafeBaseline h5 chunks.
fn release() -> tempfile::TempDir {
    let raw = tempfile::tempdir().unwrap();
    std::fs::copy(
        fixtures().join("release/metadata_birdseye.csv"),
        raw.path().join("metadata_birdseye.csv"),
    )
    .unwrap();
    copy_dir(&fixtures().join("Crash_csv"), &raw.path().join("Crash"));
    copy_dir(
        &fixtures().join("release/SafeBaseline"),
        &raw.path().join("SafeBaseline"),
    );
    raw
}

fn edit(path: &Path, f: impl FnOnce(Vec<String>) -> Vec<String>) {
    let text = std::fs::read_to_string(path).unwrap();
    let lines = f(text.lines().map(str::to_string).collect());
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

/// Runs over `raw`; returns the failure message of `SHRP2/Crash` after checking that it wrote
/// nothing, and that `--keep-going` still did the two SafeBaseline chunks (exit code 2).
fn crash_error(raw: &Path) -> String {
    let store = tempfile::tempdir().unwrap();
    let mut a = args(raw, store.path(), 5);
    a.stage.keep_going = true;
    let s = shrp2::run(&a).unwrap();
    assert_eq!(s.done, 2, "{s:?}");
    assert_eq!(s.failed.len(), 1, "{s:?}");
    assert_eq!(s.failed[0].unit, "SHRP2/Crash");
    assert!(s.failed[0].bad_input);
    assert_eq!(s.exit_code(), 2);
    let dir = store.path().join("tracks/SHRP2");
    assert!(!dir.join("Crash.parquet").exists());
    assert!(!dir.join("events/Crash.parquet").exists());
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(
        leftovers.len(),
        3,
        "only the two chunks and events/: {leftovers:?}"
    );
    s.failed[0].error.clone()
}

fn assert_has(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "`{p}` not in: {msg}");
    }
}

#[test]
fn a_missing_column() {
    let raw = release();
    let ego = raw.path().join("Crash/Ego_birdseye.csv");
    edit(&ego, |lines| {
        lines
            .into_iter()
            .map(|l| {
                let mut f: Vec<&str> = l.split(',').collect();
                f.remove(3);
                f.join(",")
            })
            .collect()
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &["Crash/Ego_birdseye.csv", "column `x_ekf`", "missing column"],
    );
}

#[test]
fn a_wrong_dtype() {
    let raw = release();
    std::fs::remove_file(raw.path().join("Crash/Ego_birdseye.csv")).unwrap();
    std::fs::copy(
        fixtures().join("wrong_dtype.h5"),
        raw.path().join("Crash/Ego_birdseye.h5"),
    )
    .unwrap();
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Ego_birdseye.h5",
            "column `x_ekf`",
            "dtype is bool, expected a number",
        ],
    );
    // And a text where a number belongs, in CSV, names the line.
    let raw = release();
    edit(
        &raw.path().join("Crash/Surrounding_birdseye.csv"),
        |mut lines| {
            lines[3] = lines[3].replacen(",3.5,", ",abc,", 1);
            lines
        },
    );
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Surrounding_birdseye.csv:4",
            "column `y_ekf`",
            "`abc` is not a number",
        ],
    );
}

#[test]
fn h5_files_that_are_not_pandas_fixed_format_stores() {
    for (fixture, expected) in [
        (
            "table_format.h5",
            "not a pandas fixed-format store: pandas_type is `frame_table`",
        ),
        ("series.h5", "pandas_type is `series`"),
        ("other_key.h5", "no group `/data`"),
    ] {
        let raw = release();
        std::fs::remove_file(raw.path().join("Crash/Ego_birdseye.csv")).unwrap();
        std::fs::copy(
            fixtures().join(fixture),
            raw.path().join("Crash/Ego_birdseye.h5"),
        )
        .unwrap();
        let e = crash_error(raw.path());
        assert_has(&e, &["Crash/Ego_birdseye.h5", expected]);
    }
    // Not HDF5 at all.
    let raw = release();
    std::fs::remove_file(raw.path().join("Crash/Ego_birdseye.csv")).unwrap();
    std::fs::write(
        raw.path().join("Crash/Ego_birdseye.h5"),
        b"event_id,timestamp\n1,2\n",
    )
    .unwrap();
    let e = crash_error(raw.path());
    assert_has(&e, &["Crash/Ego_birdseye.h5", "not a readable HDF5 file"]);
}

#[test]
fn truncated_and_corrupt_h5_files() {
    let good = std::fs::read(fixtures().join("release/Crash/Ego_birdseye.h5")).unwrap();
    let mut zeroed = good.clone();
    zeroed[800..1600].fill(0);
    for (bytes, expected) in [
        (good[..good.len() / 2].to_vec(), "truncated file"),
        (good[..100].to_vec(), "truncated file"),
        (zeroed, "Crash/Ego_birdseye.h5"),
    ] {
        let raw = release();
        std::fs::remove_file(raw.path().join("Crash/Ego_birdseye.csv")).unwrap();
        std::fs::write(raw.path().join("Crash/Ego_birdseye.h5"), bytes).unwrap();
        let e = crash_error(raw.path());
        assert_has(&e, &["Crash/Ego_birdseye.h5", expected]);
    }
}

#[test]
fn an_event_with_no_ego_rows() {
    let raw = release();
    edit(&raw.path().join("Crash/Ego_birdseye.csv"), |lines| {
        lines
            .into_iter()
            .filter(|l| !l.starts_with("102,"))
            .collect()
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Surrounding_birdseye.csv:11",
            "column `event_id`",
            "event 102 has no ego rows",
        ],
    );
}

#[test]
fn surrounding_rows_of_an_unknown_event() {
    let raw = release();
    edit(
        &raw.path().join("Crash/Surrounding_birdseye.csv"),
        |mut lines| {
            lines[2] = lines[2].replacen("101,", "999,", 1);
            lines
        },
    );
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Surrounding_birdseye.csv:3",
            "column `event_id`",
            "surrounding rows of unknown event 999",
        ],
    );
}

#[test]
fn non_monotonic_timestamps() {
    let raw = release();
    edit(&raw.path().join("Crash/Ego_birdseye.csv"), |mut lines| {
        lines.swap(3, 4);
        lines
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Ego_birdseye.csv:5",
            "column `timestamp`",
            "event 101",
            "timestamps not increasing",
        ],
    );
    // An object's timestamps too.
    let raw = release();
    edit(
        &raw.path().join("Crash/Surrounding_birdseye.csv"),
        |mut lines| {
            lines.swap(1, 2);
            lines
        },
    );
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Surrounding_birdseye.csv:3",
            "event 101, target 7001",
            "timestamps not increasing",
        ],
    );
    // A timestamp off the 10 Hz clock.
    let raw = release();
    edit(&raw.path().join("Crash/Ego_birdseye.csv"), |mut lines| {
        lines[2] = lines[2].replacen(",1100,", ",1150,", 1);
        lines
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &["Crash/Ego_birdseye.csv:3", "not on the event's 10 Hz clock"],
    );
}

#[test]
fn a_target_id_of_zero_and_a_bad_event_flag() {
    let raw = release();
    edit(
        &raw.path().join("Crash/Surrounding_birdseye.csv"),
        |mut lines| {
            lines[1] = lines[1].replacen(",7001,", ",0,", 1);
            lines
        },
    );
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Surrounding_birdseye.csv:2",
            "column `target_id`",
            "agent 0 is the ego",
        ],
    );
    let raw = release();
    edit(&raw.path().join("Crash/Ego_birdseye.csv"), |mut lines| {
        let l = lines[1].clone();
        lines[1] = format!("{},2", &l[..l.rfind(',').unwrap()]);
        lines
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Ego_birdseye.csv:2",
            "column `event`",
            "not a 0/1 flag",
        ],
    );
}

#[test]
fn events_missing_from_or_misfiled_in_the_metadata() {
    let raw = release();
    edit(&raw.path().join("metadata_birdseye.csv"), |lines| {
        lines
            .into_iter()
            .filter(|l| !l.starts_with("102,"))
            .collect()
    });
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &[
            "Crash/Ego_birdseye.csv:8",
            "event 102 is not in metadata_birdseye.csv",
        ],
    );
    let raw = release();
    edit(&raw.path().join("metadata_birdseye.csv"), |mut lines| {
        lines[2] = lines[2].replacen(",Crash,", ",NearCrash,", 1);
        lines
    });
    let e = crash_error(raw.path());
    assert_has(&e, &["event 102 is a `NearCrash` event", "`Crash` folder"]);
}

#[test]
fn a_missing_surrounding_file() {
    let raw = release();
    std::fs::remove_file(raw.path().join("Crash/Surrounding_birdseye.csv")).unwrap();
    let e = crash_error(raw.path());
    assert_has(
        &e,
        &["Crash/Ego_birdseye.csv", "missing `Surrounding_birdseye`"],
    );
}

#[test]
fn unknown_categories_and_rates_are_refused() {
    let raw = release();
    copy_dir(&fixtures().join("Crash_csv"), &raw.path().join("Bogus"));
    let store = tempfile::tempdir().unwrap();
    let e = shrp2::run(&args(raw.path(), store.path(), 5)).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert_has(&e.to_string(), &["Bogus", "unknown event category `Bogus`"]);
    assert!(!store.path().join("tracks").exists(), "nothing written");

    let raw = release();
    edit(&raw.path().join("metadata_birdseye.csv"), |mut lines| {
        lines[1] = lines[1].replacen(",Crash,", ",Crashh,", 1);
        lines
    });
    let e = shrp2::run(&args(raw.path(), store.path(), 5))
        .unwrap_err()
        .to_string();
    assert_has(
        &e,
        &[
            "metadata_birdseye.csv:2",
            "column `event_category`",
            "unknown event category `Crashh`",
        ],
    );

    let raw = release();
    let e = shrp2::run(&args(raw.path(), store.path(), 3)).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert_has(&e.to_string(), &["--hz 3", "does not divide"]);
    let mut a = args(raw.path(), store.path(), 5);
    a.categories = Some(vec!["Nope".into()]);
    assert_has(
        &shrp2::run(&a).unwrap_err().to_string(),
        &["--categories", "`Nope`"],
    );
}

#[test]
fn without_keep_going_the_run_stops_at_the_first_failure() {
    let raw = release();
    std::fs::remove_file(raw.path().join("Crash/Surrounding_birdseye.csv")).unwrap();
    let store = tempfile::tempdir().unwrap();
    let s = shrp2::run(&args(raw.path(), store.path(), 5)).unwrap();
    assert_eq!(s.failed.len(), 1);
    assert_eq!(s.exit_code(), 2);
    assert!(!store.path().join("tracks/SHRP2/Crash.parquet").exists());
}

#[test]
fn post_parse_checks_name_the_file_line_after_a_blank_line_a_bom_and_crlf() {
    type Edit = fn(&mut Vec<String>);
    // (file, the bad line's index, its edit, column, message)
    let cases: [(&str, usize, Edit, &str, &str); 5] = [
        (
            "Surrounding_birdseye.csv",
            2,
            |l| l[2] = l[2].replacen("101,", "999,", 1),
            "event_id",
            "surrounding rows of unknown event 999",
        ),
        (
            "Surrounding_birdseye.csv",
            1,
            |l| l[1] = l[1].replacen(",7001,", ",0,", 1),
            "target_id",
            "agent 0 is the ego",
        ),
        (
            "Ego_birdseye.csv",
            2,
            |l| l[2] = l[2].replacen(",1100,", ",1150,", 1),
            "timestamp",
            "not on the event's 10 Hz clock",
        ),
        (
            "Ego_birdseye.csv",
            4,
            |l| l.swap(3, 4),
            "timestamp",
            "timestamps not increasing",
        ),
        (
            "Ego_birdseye.csv",
            1,
            |l| {
                let k = l[1].rfind(',').unwrap();
                l[1] = format!("{},2", &l[1][..k]);
            },
            "event",
            "not a 0/1 flag",
        ),
    ];
    for (file, at, edit, column, message) in cases {
        let raw = release();
        let path = raw.path().join("Crash").join(file);
        let mut lines: Vec<String> = std::fs::read_to_string(&path)
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
        edit(&mut lines);
        let bad = lines[at].clone();
        lines.insert(at, String::new());
        let text = format!("\u{feff}{}\r\n", lines.join("\r\n"));
        std::fs::write(&path, &text).unwrap();
        // Counted independently: the 1-based line of the bad row in the file as written.
        let line = text
            .split('\n')
            .position(|l| l.trim_end_matches('\r') == bad)
            .unwrap()
            + 1;
        assert_eq!(line, at + 2);
        let e = crash_error(raw.path());
        assert_has(
            &e,
            &[
                &format!("Crash/{file}:{line}: column `{column}`: "),
                message,
            ],
        );
    }
}
