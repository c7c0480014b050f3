//! Every check the highD reader makes after parsing names the file's own line (docs/raw-input.md):
//! each bad row below is preceded by a blank line, in a file that also starts with a byte-order
//! mark and has CRLF endings, and the error must name the line `sed -n Np` shows. The raw-value
//! bounds are among those checks, on rows that the 5 Hz decimation drops as on the rows it
//! keeps; and a bound raised by its option lets the row through.
use rhp_ingest::bounds::Bounds;
use rhp_ingest::highd::{self, HighdOptions};
use rhp_ingest::options::IngestOptions;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use std::fs;
use std::path::Path;

const REC: &str = "01_recordingMeta.csv";
const META: &str = "01_tracksMeta.csv";
const TRACKS: &str = "01_tracks.csv";

/// One generated 6 s recording (01) in `out`.
fn synth(out: &Path) {
    generate(&SynthHighdOptions {
        out: out.to_path_buf(),
        recordings: 1,
        minutes: 0.1,
        seed: 4,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
}

fn lines(raw: &Path, file: &str) -> Vec<String> {
    fs::read_to_string(raw.join(file))
        .unwrap()
        .lines()
        .map(str::to_string)
        .collect()
}

fn write(raw: &Path, file: &str, lines: &[String]) {
    fs::write(raw.join(file), lines.join("\n") + "\n").unwrap();
}

fn field(line: &str, k: usize) -> String {
    line.split(',').nth(k).unwrap().to_string()
}

fn set_field(line: &str, k: usize, value: &str) -> String {
    let mut f: Vec<&str> = line.split(',').collect();
    f[k] = value;
    f.join(",")
}

/// Sets field `k` of line `at` of `file` to `value`; the case's target is that line.
fn set(raw: &Path, file: &str, at: usize, k: usize, value: &str) -> usize {
    let mut l = lines(raw, file);
    l[at] = set_field(&l[at], k, value);
    write(raw, file, &l);
    at
}

/// The index of the first tracks line on a frame the 5 Hz decimation drops (frame - 1 not a
/// multiple of 5), past the first few lines.
fn dropped_frame_line(raw: &Path) -> usize {
    let l = lines(raw, TRACKS);
    (5..l.len())
        .find(|&i| (field(&l[i], 0).parse::<i64>().unwrap() - 1) % 5 != 0)
        .unwrap()
}

/// A bad-input case: edits the recording in `raw` and returns the file the error must name,
/// the 0-based index of the bad line in it, the column and a part of the message.
type Case = fn(&Path) -> (&'static str, usize, &'static str, &'static str);

fn cases() -> Vec<(&'static str, Case)> {
    vec![
        ("recordingMeta frameRate", |r| {
            (
                REC,
                set(r, REC, 1, 1, "0"),
                "frameRate",
                "is not a positive whole number",
            )
        }),
        ("recordingMeta month", |r| {
            (REC, set(r, REC, 1, 4, "13.2017"), "month", "is not MM.YYYY")
        }),
        ("recordingMeta startTime", |r| {
            (REC, set(r, REC, 1, 6, "25:00"), "startTime", "is not HH:MM")
        }),
        ("recordingMeta lane markings", |r| {
            (
                REC,
                set(r, REC, 1, 13, "5.0;3.0"),
                "upperLaneMarkings",
                "increasing",
            )
        }),
        ("recordingMeta lane marking bound", |r| {
            (
                REC,
                set(r, REC, 1, 13, "5.0;1e308"),
                "upperLaneMarkings",
                "position bound",
            )
        }),
        ("recordingMeta speed limit bound", |r| {
            (
                REC,
                set(r, REC, 1, 3, "1000.00"),
                "speedLimit",
                "speed bound",
            )
        }),
        ("recordingMeta id", |r| {
            (
                REC,
                set(r, REC, 1, 0, "2"),
                "id",
                "does not match the file name",
            )
        }),
        ("recordingMeta vehicle totals", |r| {
            let n: i64 = field(&lines(r, REC)[1], 10).parse().unwrap();
            (
                REC,
                set(r, REC, 1, 10, &(n + 1).to_string()),
                "numVehicles",
                "disagrees",
            )
        }),
        ("tracksMeta width", |r| {
            (
                META,
                set(r, META, 2, 1, "-4.50"),
                "width",
                "-4.5 m is not a positive size",
            )
        }),
        ("tracksMeta height", |r| {
            (
                META,
                set(r, META, 2, 2, "0.00"),
                "height",
                "0 m is not a positive size",
            )
        }),
        ("tracksMeta length bound", |r| {
            (META, set(r, META, 2, 1, "31.00"), "width", "--max-length")
        }),
        ("tracksMeta speed bound", |r| {
            (
                META,
                set(r, META, 2, 10, "1000000.00"),
                "maxXVelocity",
                "speed bound",
            )
        }),
        ("tracksMeta numFrames", |r| {
            let n: i64 = field(&lines(r, META)[2], 5).parse().unwrap();
            (
                META,
                set(r, META, 2, 5, &(n + 1).to_string()),
                "numFrames",
                "disagrees with",
            )
        }),
        ("tracksMeta class", |r| {
            (
                META,
                set(r, META, 2, 6, "Bike"),
                "class",
                "is not Car or Truck",
            )
        }),
        ("tracksMeta drivingDirection", |r| {
            (
                META,
                set(r, META, 2, 7, "3"),
                "drivingDirection",
                "is not 1 or 2",
            )
        }),
        ("tracksMeta duplicate id", |r| {
            let first = field(&lines(r, META)[1], 0);
            (META, set(r, META, 2, 0, &first), "id", "appears twice")
        }),
        ("tracksMeta frames against the tracks rows", |r| {
            // One frame more for the second vehicle than its tracks rows have.
            let mut l = lines(r, META);
            let (last, n): (i64, i64) = (
                field(&l[2], 4).parse().unwrap(),
                field(&l[2], 5).parse().unwrap(),
            );
            l[2] = set_field(
                &set_field(&l[2], 4, &(last + 1).to_string()),
                5,
                &(n + 1).to_string(),
            );
            write(r, META, &l);
            (META, 2, "numFrames", "disagree with the")
        }),
        ("tracksMeta vehicle without tracks rows", |r| {
            let id = field(&lines(r, META)[2], 0);
            let l: Vec<String> = lines(r, TRACKS)
                .into_iter()
                .filter(|l| l.starts_with("frame") || field(l, 1) != id)
                .collect();
            write(r, TRACKS, &l);
            (META, 2, "numFrames", "has no rows in")
        }),
        ("tracks vehicle not in tracksMeta", |r| {
            let mut l = lines(r, TRACKS);
            let row = set_field(&l[3], 1, "99999");
            l.push(row);
            write(r, TRACKS, &l);
            (TRACKS, l.len() - 1, "id", "vehicle 99999 is not in")
        }),
        ("tracks duplicate row", |r| {
            let mut l = lines(r, TRACKS);
            let dup = l[20].clone();
            l.insert(21, dup);
            write(r, TRACKS, &l);
            (TRACKS, 21, "frame", "duplicate row")
        }),
        ("tracks gap", |r| {
            let mut l = lines(r, TRACKS);
            assert_eq!(field(&l[1], 1), field(&l[3], 1), "vehicle 1 too short");
            l.remove(2);
            write(r, TRACKS, &l);
            (TRACKS, 2, "frame", "a gap")
        }),
        ("tracks x = 1e308 on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 2, "1e308"),
                "x",
                "1e308 m is outside the position bound -100..520 m",
            )
        }),
        ("tracks x = -inf on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 2, "-inf"),
                "x",
                "`-inf` is not a finite number",
            )
        }),
        (
            "tracks y beyond the lane markings on a dropped frame",
            |r| {
                let at = dropped_frame_line(r);
                (
                    TRACKS,
                    set(r, TRACKS, at, 3, "-200.00"),
                    "y",
                    "the recording's lane markings",
                )
            },
        ),
        ("tracks speed 1e6 m/s on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 6, "1000000.00"),
                "xVelocity",
                "1e6 m/s is beyond the speed bound |v| <= 100 m/s (--max-speed)",
            )
        }),
        ("tracks acceleration on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 9, "-80.00"),
                "yAcceleration",
                "--max-accel",
            )
        }),
        ("tracks width 0 on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 4, "0.00"),
                "width",
                "0 m is not a positive size",
            )
        }),
        ("tracks height beyond a truck's on a dropped frame", |r| {
            let at = dropped_frame_line(r);
            (
                TRACKS,
                set(r, TRACKS, at, 5, "9.00"),
                "height",
                "--max-width",
            )
        }),
    ]
}

fn options(raw: &Path, store: &Path, bounds: Bounds) -> HighdOptions {
    HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: IngestOptions {
            keep_going: true,
            bounds,
            ..IngestOptions::new(store)
        },
    }
}

#[test]
fn every_post_parse_check_names_the_file_line_after_a_blank_line_a_bom_and_crlf() {
    let dir = tempfile::tempdir().unwrap();
    let pristine = dir.path().join("pristine");
    synth(&pristine);
    for (k, (name, case)) in cases().into_iter().enumerate() {
        let raw = dir.path().join(format!("raw-{k}"));
        fs::create_dir_all(&raw).unwrap();
        for f in [REC, META, TRACKS] {
            fs::copy(pristine.join(f), raw.join(f)).unwrap();
        }
        let (file, at, column, message) = case(&raw);
        // A blank line above the bad one, a BOM, CRLF endings.
        let mut l = lines(&raw, file);
        let bad = l[at].clone();
        l.insert(at, String::new());
        let text = format!("\u{feff}{}\r\n", l.join("\r\n"));
        fs::write(raw.join(file), &text).unwrap();
        // The line, counted independently: the 1-based position of the bad line in the file
        // (the last of its copies, for the duplicated row).
        let file_lines: Vec<&str> = text.split('\n').map(|x| x.trim_end_matches('\r')).collect();
        let line = file_lines.iter().rposition(|x| *x == bad).unwrap() + 1;
        assert_eq!(line, at + 2, "{name}");
        let store = dir.path().join(format!("store-{k}"));
        let s = highd::run(&options(&raw, &store, Bounds::DEFAULT)).unwrap();
        assert_eq!(s.failed.len(), 1, "{name}: {s:?}");
        let e = &s.failed[0].error;
        let at = format!("{file}:{line}: column `{column}`: ");
        assert!(e.contains(&at), "{name}: `{at}` not in: {e}");
        assert!(e.contains(message), "{name}: `{message}` not in: {e}");
        assert!(!store.join("tracks/highD/01.parquet").exists(), "{name}");
    }
}

#[test]
fn a_raised_bound_lets_the_row_through() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    synth(&raw);
    let at = dropped_frame_line(&raw);
    set(&raw, TRACKS, at, 6, "150.00");
    let s = highd::run(&options(&raw, &dir.path().join("a"), Bounds::DEFAULT)).unwrap();
    assert!(s.failed[0].error.contains("--max-speed"), "{s:?}");
    let raised = Bounds {
        max_speed_m_s: 200.0,
        ..Bounds::DEFAULT
    };
    let s = highd::run(&options(&raw, &dir.path().join("b"), raised)).unwrap();
    assert_eq!((s.done, s.failed.len()), (1, 0), "{s:?}");
    // A bound that is not a positive number is a usage error naming its flag.
    let bad = Bounds {
        max_accel_m_s2: -1.0,
        ..Bounds::DEFAULT
    };
    let e = highd::run(&options(&raw, &dir.path().join("c"), bad))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--max-accel must be a positive finite number"),
        "{e}"
    );
}

#[test]
fn a_one_digit_recording_name_is_refused_stating_the_rule() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    synth(&raw);
    for f in [REC, META, TRACKS] {
        fs::rename(raw.join(f), raw.join(f.trim_start_matches('0'))).unwrap();
    }
    let s = highd::run(&options(&raw, &dir.path().join("store"), Bounds::DEFAULT)).unwrap();
    assert_eq!(s.failed.len(), 1, "{s:?}");
    let e = &s.failed[0].error;
    assert!(
        e.contains("`1` is not a two-digit recording id")
            && e.contains("`01_tracks.csv`")
            && e.contains("rename it to `01_...`"),
        "{e}"
    );
    assert!(!e.contains("does not match"), "{e}");
    // The id inside a well-named file disagreeing with its name states the rule too.
    let raw = dir.path().join("raw2");
    synth(&raw);
    set(&raw, REC, 1, 0, "3");
    let s = highd::run(&options(&raw, &dir.path().join("store2"), Bounds::DEFAULT)).unwrap();
    let e = &s.failed[0].error;
    assert!(
        e.contains("recording id 3 does not match the file name `01_recordingMeta.csv`")
            && e.contains("two-digit id")
            && e.contains("belongs in `03_...`"),
        "{e}"
    );
}
