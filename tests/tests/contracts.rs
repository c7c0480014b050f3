//! Cross-stage contracts: the column reference (docs/artifacts.md) documents every artifact
//! exactly as the code defines it, and the store reads back in polars with the documented
//! column types, the files of one artifact as one table.
use polars::prelude::*;
use rhp_ingest::options::IngestOptions;
use rhp_schemas::artifact::Artifact;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Every `*.parquet` file directly in `dirs`, read by polars and stacked into one frame in
/// path order. Stacking fails where two files differ in a column's name, order or type, as a
/// scan of the glob (`pl.scan_parquet("tracks/*/*.parquet")`) would.
fn read_as_one(dirs: &[PathBuf]) -> DataFrame {
    let mut files: Vec<PathBuf> = dirs
        .iter()
        .flat_map(|d| std::fs::read_dir(d).unwrap().map(|e| e.unwrap().path()))
        .filter(|p| p.extension().is_some_and(|e| e == "parquet"))
        .collect();
    files.sort();
    let mut frames = files.iter().map(|p| {
        ParquetReader::new(std::fs::File::open(p).unwrap())
            .finish()
            .unwrap()
    });
    let mut all = frames.next().expect("at least one Parquet file");
    for frame in frames {
        all.vstack_mut(&frame).unwrap();
    }
    all
}

fn documented_artifacts() -> Vec<Artifact> {
    rhp_schemas::artifacts()
}

#[test]
fn column_reference_documents_every_artifact() {
    let reference =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/artifacts.md"))
            .unwrap();
    for a in documented_artifacts() {
        assert!(
            reference.contains(&a.markdown()),
            "docs/artifacts.md lacks the current table of `{}`; it should read:\n\n{}",
            a.name,
            a.markdown()
        );
    }
}

/// The polars type an Arrow column type reads back as.
fn polars_type(t: &arrow::datatypes::DataType) -> DataType {
    use arrow::datatypes::DataType as A;
    match t {
        A::Utf8 => DataType::String,
        A::Int64 => DataType::Int64,
        A::Int32 => DataType::Int32,
        A::Float64 => DataType::Float64,
        A::Float32 => DataType::Float32,
        A::Boolean => DataType::Boolean,
        A::List(f) => DataType::List(Box::new(polars_type(f.data_type()))),
        other => panic!("no polars mapping for {other}"),
    }
}

#[test]
fn highd_tracks_read_with_the_documented_types() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.clone(),
        recordings: 2,
        minutes: 0.2,
        seed: 3,
        first_recording: 1,
        truth: false,
        threads: None,
    })
    .unwrap();
    let args = rhp_ingest::highd::HighdOptions {
        raw,
        recordings: None,
        stage: IngestOptions::new(store.clone()),
    };
    let summary = rhp_ingest::highd::run(&args).unwrap();
    assert_eq!(summary.done, 2);
    for (glob, artifact) in [
        ("tracks/highD", rhp_schemas::tracks::tracks()),
        ("tracks/highD/recordings", rhp_schemas::tracks::recordings()),
    ] {
        let frame = read_as_one(&[store.join(glob)]);
        let schema = frame.schema();
        assert_eq!(schema.len(), artifact.columns.len());
        for c in &artifact.columns {
            assert_eq!(
                schema.get(c.name),
                Some(&polars_type(&c.data_type)),
                "{glob} column {}",
                c.name
            );
        }
        let recordings = frame.column("recording").unwrap().n_unique().unwrap();
        assert_eq!(recordings, 2, "{glob}");
    }
}

fn stage_args(store: &Path) -> IngestOptions {
    IngestOptions::new(store.to_path_buf())
}

#[test]
fn highd_and_shrp2_tracks_read_as_one_table() {
    let dir = tempfile::tempdir().unwrap();
    let store = dir.path().join("store");
    let (highd_raw, shrp2_raw) = (dir.path().join("highD"), dir.path().join("SHRP2"));
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: highd_raw.clone(),
        recordings: 1,
        minutes: 0.2,
        seed: 5,
        first_recording: 1,
        truth: false,
        threads: None,
    })
    .unwrap();
    rhp_ingest::synth::shrp2::run(&rhp_ingest::synth::shrp2::SynthShrp2Options {
        out: shrp2_raw.clone(),
        events: 12,
        seed: 5,
        truth: false,
    })
    .unwrap();
    let highd = rhp_ingest::highd::run(&rhp_ingest::highd::HighdOptions {
        raw: highd_raw,
        recordings: None,
        stage: stage_args(&store),
    })
    .unwrap();
    let shrp2 = rhp_ingest::shrp2::run(&rhp_ingest::shrp2::Shrp2Options {
        raw: shrp2_raw,
        categories: None,
        stage: stage_args(&store),
    })
    .unwrap();
    assert!(highd.failed.is_empty() && shrp2.failed.is_empty());
    assert!(highd.done == 1 && shrp2.done >= 1);
    let frame = read_as_one(&[store.join("tracks/SHRP2"), store.join("tracks/highD")]);
    // Rows and ego rows per dataset.
    let mut per_dataset: BTreeMap<String, (u64, u64)> = BTreeMap::new();
    let datasets = frame.column("dataset").unwrap().str().unwrap();
    let is_ego = frame.column("is_ego").unwrap().bool().unwrap();
    for (dataset, ego) in datasets.iter().zip(is_ego.iter()) {
        let entry = per_dataset.entry(dataset.unwrap().to_string()).or_default();
        entry.0 += 1;
        entry.1 += u64::from(ego.unwrap());
    }
    let names: Vec<&String> = per_dataset.keys().collect();
    assert_eq!(names, ["SHRP2", "highD"]);
    let rows: u64 = per_dataset.values().map(|v| v.0).sum();
    assert_eq!(rows, highd.rows + shrp2.rows);
    // Every SHRP2 event has one ego per step; highD has none.
    assert!(per_dataset["SHRP2"].1 > 0);
    assert_eq!(per_dataset["highD"].1, 0);
}
