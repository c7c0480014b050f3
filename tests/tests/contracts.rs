//! Cross-stage contracts: the column reference (docs/artifacts.md) documents every artifact
//! exactly as the code defines it, and the store reads back in polars' lazy engine with the
//! documented column types.
use polars::prelude::*;
use rhp_ingest::options::IngestOptions;
use rhp_schemas::artifact::Artifact;
use std::path::Path;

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
fn highd_tracks_scan_lazily_with_the_documented_types() {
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
        ("tracks/highD/*.parquet", rhp_schemas::tracks::tracks()),
        (
            "tracks/highD/recordings/*.parquet",
            rhp_schemas::tracks::recordings(),
        ),
    ] {
        let pattern = store.join(glob).to_string_lossy().into_owned();
        let frame = LazyFrame::scan_parquet(pattern.as_str().into(), ScanArgsParquet::default())
            .unwrap()
            .collect()
            .unwrap();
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
fn highd_and_shrp2_tracks_read_as_one_lazy_scan() {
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
    let pattern = store
        .join("tracks/*/*.parquet")
        .to_string_lossy()
        .into_owned();
    let frame = LazyFrame::scan_parquet(pattern.as_str().into(), ScanArgsParquet::default())
        .unwrap()
        .group_by([col("dataset")])
        .agg([len().alias("rows"), col("is_ego").sum().alias("egos")])
        .sort(["dataset"], SortMultipleOptions::default())
        .collect()
        .unwrap();
    let datasets: Vec<String> = frame
        .column("dataset")
        .unwrap()
        .str()
        .unwrap()
        .iter()
        .map(|d| d.unwrap().to_string())
        .collect();
    assert_eq!(datasets, ["SHRP2", "highD"]);
    let rows: u64 = frame
        .column("rows")
        .unwrap()
        .cast(&DataType::UInt64)
        .unwrap()
        .u64()
        .unwrap()
        .sum()
        .unwrap();
    assert_eq!(rows, highd.rows + shrp2.rows);
    let egos = frame
        .column("egos")
        .unwrap()
        .cast(&DataType::UInt64)
        .unwrap();
    // Every SHRP2 event has one ego per step; highD has none.
    assert!(egos.u64().unwrap().get(0).unwrap() > 0);
    assert_eq!(egos.u64().unwrap().get(1), Some(0));
}
