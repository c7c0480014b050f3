//! Blank lines in the highD CSV files (docs/ingest.md, `rhp_ingest::csv`): skipped wherever
//! they are, as pandas skips them, in each of the three files, with LF and CRLF endings; the
//! ingest then writes exactly what it writes for the file without them. Lines that are not
//! blank but hold nothing valid (spaces, commas only) are refused with their line number, and
//! line numbers count the blank lines.
use rhp_ingest::highd::{self, HighdOptions};
use rhp_ingest::options::IngestOptions;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use std::fs;
use std::path::Path;

const FILES: [&str; 3] = ["01_recordingMeta.csv", "01_tracksMeta.csv", "01_tracks.csv"];

fn args(raw: &Path, store: &Path) -> HighdOptions {
    HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: IngestOptions {
            keep_going: true,
            ..IngestOptions::new(store)
        },
    }
}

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

/// `text`'s lines with `edit` applied, joined by `eol` (with a final `eol`).
fn relined(text: &str, eol: &str, edit: impl FnOnce(&mut Vec<String>)) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    edit(&mut lines);
    lines.iter().map(|l| format!("{l}{eol}")).collect()
}

/// The ways blank lines turn up: (name, the file's new text).
fn blank_line_variants(text: &str) -> Vec<(&'static str, String)> {
    let n = text.lines().count();
    vec![
        (
            "between records",
            relined(text, "\n", |l| {
                l.insert(1, String::new());
                l.insert(n / 2 + 1, String::new());
                l.insert(n / 2 + 1, String::new());
            }),
        ),
        (
            "at the end",
            relined(text, "\n", |l| l.extend([String::new(), String::new()])),
        ),
        (
            "before the header",
            relined(text, "\n", |l| l.insert(0, String::new())),
        ),
        ("CRLF endings", relined(text, "\r\n", |_| {})),
        (
            "CRLF blank lines between records and at the end",
            relined(text, "\r\n", |l| {
                l.insert(n / 2, String::new());
                l.push(String::new());
            }),
        ),
        (
            "CRLF without a final line ending",
            relined(text, "\r\n", |_| {}).trim_end().to_string(),
        ),
    ]
}

#[test]
fn blank_lines_are_skipped_in_every_file_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let pristine = dir.path().join("pristine");
    synth(&pristine);
    let reference = dir.path().join("reference");
    let s = highd::run(&args(&pristine, &reference)).unwrap();
    assert_eq!((s.done, s.failed.len()), (1, 0), "{s:?}");
    let expected = fs::read(reference.join("tracks/highD/01.parquet")).unwrap();
    let expected_meta = fs::read(reference.join("tracks/highD/recordings/01.parquet")).unwrap();
    let mut checked = 0;
    for file in FILES {
        let text = fs::read_to_string(pristine.join(file)).unwrap();
        for (k, (kind, edited)) in blank_line_variants(&text).into_iter().enumerate() {
            let raw = dir.path().join(format!("raw-{file}-{k}"));
            fs::create_dir_all(&raw).unwrap();
            for f in FILES {
                fs::copy(pristine.join(f), raw.join(f)).unwrap();
            }
            fs::write(raw.join(file), &edited).unwrap();
            let store = dir.path().join(format!("store-{file}-{k}"));
            let s = highd::run(&args(&raw, &store)).unwrap();
            assert!(
                s.failed.is_empty() && s.done == 1,
                "{file}, blank lines {kind}: {:?}",
                s.failed
            );
            assert!(
                fs::read(store.join("tracks/highD/01.parquet")).unwrap() == expected
                    && fs::read(store.join("tracks/highD/recordings/01.parquet")).unwrap()
                        == expected_meta,
                "{file}, blank lines {kind}: the outputs differ from the file without them"
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 18);
}

/// Ingests the pristine recording with `file` replaced by `text`; returns the unit's error.
fn failure(file: &str, edit: impl FnOnce(&str) -> String) -> String {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    synth(&raw);
    let text = fs::read_to_string(raw.join(file)).unwrap();
    fs::write(raw.join(file), edit(&text)).unwrap();
    let s = highd::run(&args(&raw, &dir.path().join("store"))).unwrap();
    assert_eq!(s.failed.len(), 1, "{file}: {s:?}");
    assert!(!dir.path().join("store/tracks/highD/01.parquet").exists());
    s.failed[0].error.clone()
}

#[test]
fn lines_that_are_not_blank_are_refused_with_their_line_number() {
    // Spaces only: a record of one field.
    let e = failure("01_tracks.csv", |t| {
        relined(t, "\n", |l| l.insert(4, "   ".into()))
    });
    assert!(
        e.contains("01_tracks.csv:5: 1 fields, expected"),
        "spaces only: {e}"
    );
    // Commas only: a record of empty fields.
    let e = failure("01_tracksMeta.csv", |t| {
        let commas = ",".repeat(t.lines().next().unwrap().matches(',').count());
        relined(t, "\n", |l| l.insert(2, commas))
    });
    assert!(
        e.contains("01_tracksMeta.csv:3: column `id`: `` is not an integer"),
        "commas only: {e}"
    );
    // Line numbers count blank lines, LF and CRLF alike: a bad field on the file's line 9.
    for eol in ["\n", "\r\n"] {
        let e = failure("01_tracks.csv", |t| {
            relined(t, eol, |l| {
                l.insert(1, String::new());
                l.insert(3, String::new());
                let mut fields: Vec<String> = l[8].split(',').map(str::to_string).collect();
                fields[2] = "fast".into();
                l[8] = fields.join(",");
            })
        });
        assert!(
            e.contains("01_tracks.csv:9: column `x`: `fast` is not a finite number"),
            "eol {eol:?}: {e}"
        );
    }
    // A file of blank lines only has no header.
    let e = failure("01_recordingMeta.csv", |_| "\n\r\n\n".into());
    assert!(e.contains("01_recordingMeta.csv: file is empty"), "{e}");
}
