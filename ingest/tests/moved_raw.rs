//! Inputs are keyed by content: a raw folder moved or copied elsewhere with the same files does
//! no work (each input matched on file name, size and BLAKE3, not on its path), while a changed
//! file in it is still redone.
mod shrp2_common;
use rhp_ingest::highd::{self, HighdOptions};
use rhp_ingest::options::IngestOptions;
use rhp_ingest::synth::highd::{SynthHighdOptions, generate};
use rhp_schemas::runtime::manifest::Manifest;
use rhp_schemas::runtime::stage::Summary;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

fn highd_run(raw: &Path, store: &Path) -> Summary {
    highd::run(&HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: IngestOptions::new(store),
    })
    .unwrap()
}

fn counts(s: &Summary) -> (usize, usize, usize, usize) {
    (s.done, s.skipped, s.removed, s.failed.len())
}

/// Every output of the store's `tracks` manifest with its modification time and bytes.
fn outputs(store: &Path) -> Vec<(PathBuf, SystemTime, Vec<u8>)> {
    let m = Manifest::load(&Manifest::path(store, "tracks"), "tracks").unwrap();
    m.units
        .values()
        .flat_map(|u| &u.outputs)
        .map(|o| {
            let p = store.join(&o.path);
            let mtime = fs::metadata(&p).unwrap().modified().unwrap();
            (p.clone(), mtime, fs::read(&p).unwrap())
        })
        .collect()
}

/// The input paths the manifest records.
fn recorded_inputs(store: &Path) -> Vec<String> {
    let m = Manifest::load(&Manifest::path(store, "tracks"), "tracks").unwrap();
    m.units
        .values()
        .flat_map(|u| &u.inputs)
        .map(|i| i.path.clone())
        .collect()
}

#[test]
fn a_moved_or_copied_highd_folder_does_no_work() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    generate(&SynthHighdOptions {
        out: raw.clone(),
        recordings: 2,
        minutes: 0.1,
        seed: 9,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    assert_eq!(counts(&highd_run(&raw, &store)), (2, 0, 0, 0));
    let before = outputs(&store);
    assert_eq!(before.len(), 4);
    // Moved: nothing redone, nothing removed, the outputs untouched; the manifest now
    // records the new paths.
    let moved = dir.path().join("elsewhere/highD");
    fs::create_dir_all(moved.parent().unwrap()).unwrap();
    fs::rename(&raw, &moved).unwrap();
    assert_eq!(counts(&highd_run(&moved, &store)), (0, 2, 0, 0));
    assert_eq!(outputs(&store), before);
    let paths = recorded_inputs(&store);
    assert_eq!(paths.len(), 6);
    assert!(
        paths
            .iter()
            .all(|p| p.starts_with(&moved.display().to_string())),
        "{paths:?}"
    );
    // Copied (new files, new modification times): the same.
    let copy = dir.path().join("copy");
    fs::create_dir_all(&copy).unwrap();
    for e in fs::read_dir(&moved).unwrap() {
        let p = e.unwrap().path();
        fs::copy(&p, copy.join(p.file_name().unwrap())).unwrap();
    }
    assert_eq!(counts(&highd_run(&copy, &store)), (0, 2, 0, 0));
    assert_eq!(outputs(&store), before);
    // A changed file in the copy is still redone (the content decides, not the name).
    let tracks = copy.join("02_tracks.csv");
    let text = fs::read_to_string(&tracks).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut fields: Vec<String> = lines[1].split(',').map(str::to_string).collect();
    fields[2] = format!("{}1", fields[2]);
    lines[1] = fields.join(",");
    fs::write(&tracks, lines.join("\n") + "\n").unwrap();
    assert_eq!(counts(&highd_run(&copy, &store)), (1, 1, 0, 0));
}

#[test]
fn a_moved_shrp2_release_folder_does_no_work() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    shrp2_common::copy_dir(&shrp2_common::fixtures().join("release"), &raw);
    let s = shrp2_common::ingest(&raw, &store, 5);
    assert!(s.done >= 2 && s.failed.is_empty(), "{s:?}");
    let before = outputs(&store);
    let moved = dir.path().join("moved");
    fs::rename(&raw, &moved).unwrap();
    let again = shrp2_common::ingest(&moved, &store, 5);
    assert_eq!(counts(&again), (0, s.done, 0, 0));
    assert_eq!(outputs(&store), before);
}
