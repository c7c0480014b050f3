//! The raw-value bounds of the SHRP2 reader (rhp_ingest::bounds), in each of its table formats
//! (CSV, Parquet and pandas `.h5` exports): a huge coordinate, a `-inf`, a speed of 1e6 m/s,
//! each on a 10 Hz sample that the 5 Hz decimation drops, are refused naming the file, the line
//! (CSV, counted after a blank line above the row) or row, the column and the bound; so is a
//! size of 0 in the metadata; and a raised bound lets the value through.
mod shrp2_common;
use rhp_ingest::bounds::Bounds;
use rhp_ingest::shrp2::h5::{Data, write_frame};
use rhp_ingest::shrp2::table::{Format, Frame, Values};
use rhp_ingest::shrp2::{self};
use shrp2_common::*;
use std::path::Path;

/// A release with Crash as CSV exports and the SafeBaseline h5 chunks.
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

/// The row of the 10 Hz sample of event 101 at frame 1 (dropped at 5 Hz) in a Crash table.
const DROPPED_ROW: usize = 1;

/// Writes the Crash table `table` (`Ego_birdseye` or `Surrounding_birdseye`) of `raw` in
/// `format` with column `column` of row [`DROPPED_ROW`] set to `value` (CSV: as the text
/// `text`, with a blank line above the row); returns the file and the line or row the error
/// must name.
fn hostile(
    raw: &Path,
    format: Format,
    table: &str,
    column: &str,
    value: f64,
    text: &str,
) -> (String, u64) {
    let dir = raw.join("Crash");
    let csv = dir.join(format!("{table}.csv"));
    if format == Format::Csv {
        let body = std::fs::read_to_string(&csv).unwrap();
        let mut lines: Vec<String> = body.lines().map(str::to_string).collect();
        let k = lines[0].split(',').position(|c| c == column).unwrap();
        let mut fields: Vec<String> = lines[1 + DROPPED_ROW]
            .split(',')
            .map(str::to_string)
            .collect();
        fields[k] = text.to_string();
        let bad = fields.join(",");
        lines[1 + DROPPED_ROW] = bad.clone();
        lines.insert(1 + DROPPED_ROW, String::new());
        let body = lines.join("\n") + "\n";
        std::fs::write(&csv, &body).unwrap();
        // Counted independently: the 1-based line holding the bad row.
        let line = body.lines().position(|l| l == bad).unwrap() as u64 + 1;
        return (format!("Crash/{table}.csv"), line);
    }
    // The same table, typed as the release's own .h5 holds it.
    let mut frame = Frame::read(&fixtures().join(format!("release/Crash/{table}.h5"))).unwrap();
    let c = frame.columns.iter_mut().find(|c| c.name == column).unwrap();
    match &mut c.values {
        Values::F64(v) => v[DROPPED_ROW] = value,
        other => panic!("{column} is {other:?}"),
    }
    std::fs::remove_file(&csv).unwrap();
    let ext = match format {
        Format::H5 => {
            let data: Vec<Data<'_>> = frame
                .columns
                .iter()
                .map(|c| match &c.values {
                    Values::F64(x) => Data::F64(&c.name, x),
                    Values::I64(x) => Data::I64(&c.name, x),
                    other => panic!("{other:?}"),
                })
                .collect();
            write_frame(&dir.join(format!("{table}.h5")), &data).unwrap();
            "h5"
        }
        _ => {
            write_parquet_export(&frame, &dir.join(format!("{table}.parquet")));
            "parquet"
        }
    };
    // Parquet and h5 rows are named 1-based.
    (format!("Crash/{table}.{ext}"), DROPPED_ROW as u64 + 1)
}

/// Runs over `raw` with `bounds`; the failure of `SHRP2/Crash` (nothing of it written, the
/// other units done).
fn crash_error(raw: &Path, bounds: Bounds) -> Option<String> {
    let store = tempfile::tempdir().unwrap();
    let mut a = args(raw, store.path(), 5);
    a.stage.keep_going = true;
    a.stage.bounds = bounds;
    let s = shrp2::run(&a).unwrap();
    assert_eq!(s.done + s.failed.len(), 3, "{s:?}");
    let failure = s.failed.iter().find(|f| f.unit == "SHRP2/Crash")?;
    assert!(failure.bad_input && s.exit_code() == 2);
    assert!(!store.path().join("tracks/SHRP2/Crash.parquet").exists());
    Some(failure.error.clone())
}

#[test]
fn hostile_values_on_dropped_samples_are_refused_in_every_format() {
    // The sample is on frame 1 of its event: 5 Hz keeps the even frames only.
    let ego = Frame::read(&fixtures().join("release/Crash/Ego_birdseye.h5")).unwrap();
    assert_eq!(ego.i64s("timestamp").unwrap()[..2], [1000, 1100]);
    let cases: [(&str, &str, f64, &str, &str); 3] = [
        (
            "Ego_birdseye",
            "x_ekf",
            1e308,
            "1e308",
            "1e308 m is outside the position bound",
        ),
        (
            "Ego_birdseye",
            "x_ekf",
            f64::NEG_INFINITY,
            "-inf",
            "-inf is not a finite number",
        ),
        (
            "Surrounding_birdseye",
            "v_ekf",
            1e6,
            "1000000.0",
            "1e6 m/s is beyond the speed bound |v| <= 100 m/s (--max-speed)",
        ),
    ];
    for format in [Format::Csv, Format::Parquet, Format::H5] {
        for (table, column, value, text, message) in cases {
            let raw = release();
            let (file, line) = hostile(raw.path(), format, table, column, value, text);
            let e = crash_error(raw.path(), Bounds::DEFAULT)
                .unwrap_or_else(|| panic!("{format:?} {table} {column}: accepted"));
            let at = format!("{file}:{line}: column `{column}`: ");
            assert!(e.contains(&at), "{format:?}: `{at}` not in: {e}");
            assert!(e.contains(message), "{format:?}: `{message}` not in: {e}");
        }
    }
}

#[test]
fn a_raised_bound_lets_the_value_through() {
    let raw = release();
    hostile(
        raw.path(),
        Format::H5,
        "Surrounding_birdseye",
        "v_ekf",
        150.0,
        "",
    );
    let e = crash_error(raw.path(), Bounds::DEFAULT).unwrap();
    assert!(e.contains("--max-speed"), "{e}");
    let raised = Bounds {
        max_speed_m_s: 200.0,
        ..Bounds::DEFAULT
    };
    assert_eq!(crash_error(raw.path(), raised), None);
}

#[test]
fn a_size_of_zero_or_beyond_a_truck_in_the_metadata_is_refused() {
    for (column, k, value, message) in [
        ("ego_width", 3, "0", "0 m is not a positive size"),
        ("ego_length", 2, "45", "--max-length"),
        ("target_width", 6, "0.0", "0 m is not a positive size"),
    ] {
        let raw = release();
        let meta = raw.path().join("metadata_birdseye.csv");
        let body = std::fs::read_to_string(&meta).unwrap();
        let mut lines: Vec<String> = body.lines().map(str::to_string).collect();
        assert_eq!(lines[0].split(',').nth(k), Some(column));
        let mut fields: Vec<String> = lines[1].split(',').map(str::to_string).collect();
        fields[k] = value.into();
        lines[1] = fields.join(",");
        lines.insert(1, String::new());
        std::fs::write(&meta, lines.join("\n") + "\n").unwrap();
        let store = tempfile::tempdir().unwrap();
        let e = shrp2::run(&args(raw.path(), store.path(), 5))
            .unwrap_err()
            .to_string();
        let at = format!("metadata_birdseye.csv:3: column `{column}`: ");
        assert!(e.contains(&at) && e.contains(message), "{e}");
    }
}
