//! `rhp-check` end to end: a small store made by the real stages checks clean; each kind of
//! damage (a flipped byte, a deleted file, a wrong row count in the manifest, a broken windows
//! invariant with a consistent hash, a leftover temporary file) is reported naming the file,
//! and the binary's exit codes follow (0 clean, 1 problems, 2 bad usage).
mod common;

use arrow::array::{ArrayRef, AsArray, FixedSizeListArray, Float32Array, RecordBatch};
use arrow::datatypes::{DataType, Field, Float32Type, Int32Type};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rhp_check::check_store;
use rhp_schemas::runtime::manifest::{FileRecord, Manifest};
use std::path::Path;
use std::process::Command;
use std::sync::Arc;

fn copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// tracks, risk, windows (stride 5) and intentions (k = 4) of two short highD recordings.
fn build(dir: &Path) -> std::path::PathBuf {
    let raw = dir.join("raw");
    let store = dir.join("store");
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.clone(),
        recordings: 2,
        minutes: 0.3,
        seed: 6,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    let s = rhp_ingest::highd::run(&rhp_ingest::highd::HighdOptions {
        raw,
        recordings: None,
        stage: rhp_ingest::options::IngestOptions::new(store.clone()),
    })
    .unwrap();
    assert_eq!(s.done, 2);
    assert_eq!(
        rhp_features::stage::run(&common::features_config(&store))
            .unwrap()
            .exit_code(),
        0
    );
    let c = common::cluster_options(&store);
    assert_eq!(rhp_cluster::run(&c).unwrap().exit_code(), 0);
    store
}

fn cli(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rhp-check"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The problems reported for `path`, joined.
fn problems_of(store: &Path, path: &str) -> String {
    let report = check_store(store).unwrap();
    report
        .files
        .iter()
        .find(|f| f.path == path)
        .map(|f| f.problems.join("; "))
        .unwrap_or_else(|| panic!("{path} is not in the report:\n{}", report.text()))
}

fn edit_manifest(store: &Path, stage: &str, f: impl FnOnce(&mut Manifest)) {
    let path = Manifest::path(store, stage);
    let mut m = Manifest::load(&path, stage).unwrap();
    f(&mut m);
    m.save(&path).unwrap();
}

/// The output record of `rel` in `stage`'s manifest.
fn record<'a>(m: &'a mut Manifest, rel: &str) -> &'a mut FileRecord {
    m.units
        .values_mut()
        .flat_map(|u| u.outputs.iter_mut())
        .find(|o| o.path == rel)
        .unwrap()
}

#[test]
fn a_sound_store_checks_clean_and_each_damage_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let clean = build(dir.path());

    // Clean: every artifact is there with the manifest's row counts.
    let report = check_store(&clean).unwrap();
    assert!(report.is_clean(), "{}", report.text());
    let tags: Vec<(&str, Option<&str>)> = report
        .files
        .iter()
        .map(|f| (f.path.as_str(), f.artifact.as_deref()))
        .collect();
    for (path, tag) in [
        ("tracks/highD/01.parquet", "tracks/1"),
        ("tracks/highD/recordings/02.parquet", "recordings/1"),
        ("risk/highD/01.parquet", "risk/1"),
        ("windows/highD/02.parquet", "windows/1"),
        ("intentions/highD-k4.parquet", "intentions/1"),
    ] {
        assert!(tags.contains(&(path, Some(tag))), "{path}: {tags:?}");
    }
    let windows = Manifest::load(&Manifest::path(&clean, "windows"), "windows").unwrap();
    let w1 = &windows.units["highD/01"].outputs[0];
    let checked = report
        .files
        .iter()
        .find(|f| f.path == "windows/highD/01.parquet")
        .unwrap();
    assert!(w1.rows.unwrap() > 0);
    assert_eq!(checked.rows, w1.rows);
    let (code, out, _) = cli(&["--store", clean.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{out}");
    assert!(
        out.contains("ok   windows/highD/01.parquet (windows/1, "),
        "{out}"
    );
    let (code, json, _) = cli(&["--store", clean.to_str().unwrap(), "--json"]);
    assert_eq!(code, Some(0));
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert_eq!(v["files"].as_array().unwrap().len(), report.files.len());

    // Bad usage.
    let (code, _, err) = cli(&["--store", dir.path().join("nope").to_str().unwrap()]);
    assert_eq!(code, Some(2));
    assert!(err.contains("nope: no such store"), "{err}");
    assert_eq!(cli(&[]).0, Some(2));

    // A flipped byte.
    let store = dir.path().join("flipped");
    copy(&clean, &store);
    let target = store.join("windows/highD/01.parquet");
    let mut bytes = std::fs::read(&target).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x10;
    std::fs::write(&target, bytes).unwrap();
    let p = problems_of(&store, "windows/highD/01.parquet");
    assert!(
        p.contains("content differs from the manifest's record"),
        "{p}"
    );
    let (code, out, _) = cli(&["--store", store.to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(out.contains("FAIL windows/highD/01.parquet"), "{out}");

    // A deleted file.
    let store = dir.path().join("deleted");
    copy(&clean, &store);
    std::fs::remove_file(store.join("tracks/highD/02.parquet")).unwrap();
    let p = problems_of(&store, "tracks/highD/02.parquet");
    assert!(
        p.contains("missing: tracks/_manifest.json records it as an output of unit `highD/02`"),
        "{p}"
    );

    // A wrong row count in the manifest.
    let store = dir.path().join("rows");
    copy(&clean, &store);
    let rows = w1.rows.unwrap();
    edit_manifest(&store, "windows", |m| {
        record(m, "windows/highD/01.parquet").rows = Some(rows + 3);
    });
    let p = problems_of(&store, "windows/highD/01.parquet");
    assert!(
        p.contains(&format!("{rows} rows, the manifest records {}", rows + 3)),
        "{p}"
    );

    // A broken invariant, written consistently (valid Parquet, the manifest's hash updated):
    // a value under a zero mask in the first window that has an empty neighbour slot.
    let store = dir.path().join("invariant");
    copy(&clean, &store);
    let target = store.join("windows/highD/01.parquet");
    let builder =
        ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&target).unwrap()).unwrap();
    let config = rhp_schemas::runtime::parquet_io::key_value(
        builder.metadata().file_metadata().key_value_metadata(),
        rhp_schemas::artifact::CONFIG_KEY,
    )
    .unwrap();
    let schema = builder.schema().clone();
    let batches: Vec<RecordBatch> = builder.build().unwrap().map(|b| b.unwrap()).collect();
    let all = arrow::compute::concat_batches(&schema, &batches).unwrap();
    let num = all
        .column_by_name("num_neighbours")
        .unwrap()
        .as_primitive::<Int32Type>();
    let n = rhp_schemas::features::windows_neighbours(&schema).unwrap();
    let row = (0..all.num_rows())
        .find(|&r| (num.value(r) as usize) < n)
        .expect("a window with an empty slot");
    let slot = num.value(row) as usize;
    let idx = all.schema().index_of("nbr_hist").unwrap();
    let hist = all.column(idx).as_fixed_size_list();
    let per = hist.value_length() as usize;
    let mut values: Vec<f32> = hist
        .values()
        .as_primitive::<Float32Type>()
        .values()
        .to_vec();
    let f = rhp_schemas::features::STEP_FEATURES.len();
    let h = rhp_schemas::features::HISTORY_STEPS;
    values[row * per + (slot * h + 3) * f + 2] = 0.5;
    let list: ArrayRef = Arc::new(
        FixedSizeListArray::try_new(
            Arc::new(Field::new("item", DataType::Float32, false)),
            per as i32,
            Arc::new(Float32Array::from(values)),
            None,
        )
        .unwrap(),
    );
    let mut columns = all.columns().to_vec();
    columns[idx] = list;
    let broken = RecordBatch::try_new(schema.clone(), columns).unwrap();
    rhp_schemas::runtime::parquet_io::write_batches(
        &target,
        &schema,
        &[broken],
        &rhp_schemas::runtime::parquet_io::WriteOptions {
            config_json: config,
            ..Default::default()
        },
    )
    .unwrap();
    let fresh = FileRecord::of(&target, "windows/highD/01.parquet".into(), None).unwrap();
    edit_manifest(&store, "windows", |m| {
        let r = record(m, "windows/highD/01.parquet");
        r.size = fresh.size;
        r.blake3 = fresh.blake3.clone();
    });
    let p = problems_of(&store, "windows/highD/01.parquet");
    assert!(
        p.contains(&format!(
            "row {row}: `nbr_hist` slot {slot} step 3 is masked out but not zero"
        )),
        "{p}"
    );
    assert!(!p.contains("content differs"), "{p}");
    // The clusterer downstream now sees changed windows: its output is reported stale.
    let p = problems_of(&store, "intentions/highD-k4.parquet");
    assert!(p.contains("stale"), "{p}");

    // A leftover temporary file.
    let store = dir.path().join("temp");
    copy(&clean, &store);
    let temp = format!(
        "risk/highD/.01.parquet{}4242-0",
        rhp_schemas::runtime::atomic::TEMP_MARKER
    );
    std::fs::write(store.join(&temp), b"partial").unwrap();
    assert!(problems_of(&store, &temp).contains("temporary file"));
    let report = check_store(&store).unwrap();
    assert_eq!(report.problems(), 1, "{}", report.text());
}
