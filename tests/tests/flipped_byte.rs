//! A flipped byte in a file one stage wrote is caught by the next stage that reads it: the
//! upstream manifest records every output's size and BLAKE3 hash, and the stage runner (and
//! every schema-checked read) compares the file against that record before using it. The
//! error names the file; nothing is written for the unit.
mod common;

use common::*;
use std::path::Path;

/// XORs the byte in the middle of `path`, keeping its size and modification time.
fn flip(path: &Path) {
    let mtime = std::fs::metadata(path).unwrap().modified().unwrap();
    let mut bytes = std::fs::read(path).unwrap();
    let at = bytes.len() / 2;
    bytes[at] ^= 0x5a;
    std::fs::write(path, &bytes).unwrap();
    std::fs::File::options()
        .write(true)
        .open(path)
        .unwrap()
        .set_modified(mtime)
        .unwrap();
}

fn manifest(store: &Path, stage: &str) -> rhp_schemas::runtime::manifest::Manifest {
    rhp_schemas::runtime::manifest::Manifest::load(
        &rhp_schemas::runtime::manifest::Manifest::path(store, stage),
        stage,
    )
    .unwrap()
}

#[test]
fn a_flipped_byte_in_tracks_stops_features_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    highd_store(&dir.path().join("raw"), &store, 2, 0.3, 4);
    let bad = store.join("tracks/highD/01.parquet");
    flip(&bad);
    let mut config = features_config(&store);
    config.keep_going = true;
    let summary = rhp_features::stage::run(&config).unwrap();
    let risk = &summary.risk[0];
    assert_eq!(risk.failed.len(), 1, "{risk:?}");
    assert_eq!(risk.failed[0].unit, "highD/01");
    let error = &risk.failed[0].error;
    assert!(
        error.starts_with(&bad.display().to_string())
            && error.contains("content differs from its record in")
            && error.contains("tracks/_manifest.json"),
        "{error}"
    );
    assert!(risk.failed[0].bad_input);
    assert_eq!(summary.exit_code(), 2);
    // Nothing of the unit was written; the other recording was processed.
    assert!(!store.join("risk/highD/01.parquet").exists());
    assert!(!store.join("windows/highD/01.parquet").exists());
    assert!(store.join("windows/highD/02.parquet").exists());
    assert!(!manifest(&store, "risk").units.contains_key("highD/01"));
    assert!(!manifest(&store, "windows").units.contains_key("highD/01"));
    // A schema-checked read of the file names it too.
    let err = rhp_schemas::runtime::parquet_io::read_checked(&bad, &rhp_schemas::tracks::tracks())
        .unwrap_err()
        .to_string();
    assert!(err.starts_with(&bad.display().to_string()), "{err}");
}

#[test]
fn a_flipped_byte_in_windows_stops_cluster_and_train_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    highd_store(&dir.path().join("raw"), &store, 2, 0.3, 4);
    let s = rhp_features::stage::run(&features_config(&store)).unwrap();
    assert_eq!(s.exit_code(), 0);
    // Intentions from the sound windows, for the training run below.
    let mut sound = cluster_options(&store, true);
    sound.name = Some("sound".into());
    assert_eq!(rhp_cluster::run(&sound).unwrap().exit_code(), 0);
    let bad = store.join("windows/highD/02.parquet");
    flip(&bad);

    let summary = rhp_cluster::run(&cluster_options(&store, true)).unwrap();
    assert_eq!(summary.failed.len(), 1, "{summary:?}");
    let error = &summary.failed[0].error;
    assert!(
        error.starts_with(&bad.display().to_string()) && error.contains("windows/_manifest.json"),
        "{error}"
    );
    assert_eq!(summary.exit_code(), 2);
    assert!(!store.join("intentions/highD-k4.parquet").exists());
    assert!(
        !manifest(&store, "intentions")
            .units
            .contains_key("highD-k4")
    );

    let args = rhp_train::stage::TrainRequest {
        epochs: Some(1),
        ..train_args(&store, "sound", "r")
    };
    let err = rhp_train::stage::run(&args).unwrap_err().to_string();
    assert!(err.contains(&bad.display().to_string()), "{err}");
    assert!(err.contains("content differs from its record"), "{err}");
    assert!(!store.join("runs/r").exists());

    // rhp-check names it as well.
    let report = rhp_check::check_store(&store).unwrap();
    let file = report
        .files
        .iter()
        .find(|f| f.path == "windows/highD/02.parquet")
        .unwrap();
    assert!(
        file.problems.iter().any(|p| p.contains("content differs")),
        "{file:?}"
    );
}
