//! The windows file as written by `Windower::write_file` (parallel row groups, the f32 tensor
//! columns encoded straight from their values) reads back as exactly the batches the windower
//! builds, and as what arrow-rs's own `ArrowWriter` makes of those batches.
mod common;

use arrow::array::ArrayRef;
use common::{random_traffic, write_tracks};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use rhp_schemas::enums::{Dataset, Scenario};
use rhp_schemas::features::risk;
use rhp_schemas::risk::RiskParams;
use rhp_schemas::table::Table;
use rhp_windows::windower::{
    BATCH_WINDOWS, RiskFeatures, WindowConfig, Windower, writer_properties,
};
use std::fs::File;
use std::path::Path;

/// The columns of every row group of `path` (schema metadata aside), and the row-group count.
fn read_back(path: &Path) -> (Vec<Vec<ArrayRef>>, usize) {
    let builder = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
    let groups = builder.metadata().num_row_groups();
    let reader = builder.with_batch_size(BATCH_WINDOWS).build().unwrap();
    (
        reader.map(|b| b.unwrap().columns().to_vec()).collect(),
        groups,
    )
}

#[test]
fn written_windows_read_back_as_built() {
    let dir = tempfile::tempdir().unwrap();
    // Enough traffic for several row groups, the last one partial.
    let rows = random_traffic("01", 11, 160, 3);
    let tracks = dir.path().join("tracks.parquet");
    write_tracks(&tracks, "highD", &rows);
    let table = Table::read(&tracks, &rhp_schemas::tracks::tracks()).unwrap();
    let step = rhp_features::perstep::step_risk(&table, &RiskParams::default(), 60.0);
    let risk_path = dir.path().join("risk.parquet");
    let batch = rhp_features::perstep::risk_batch(&table, &step).unwrap();
    rhp_schemas::runtime::parquet_io::write_batches(
        &risk_path,
        &batch.schema(),
        &[batch],
        &Default::default(),
    )
    .unwrap();
    let table = Table::read(&risk_path, &risk()).unwrap();
    let rf = RiskFeatures::from_table(&table).unwrap();
    let config = WindowConfig {
        neighbours: 8,
        radius_m: 60.0,
        stride: 1,
        sampling: Default::default(),
    };
    let windower = Windower::new(
        &table,
        &rf,
        config,
        Dataset::HighD,
        vec![Scenario::Unlabelled],
    )
    .unwrap();
    assert!(windower.len() > 2 * BATCH_WINDOWS && !windower.len().is_multiple_of(BATCH_WINDOWS));
    let mut batches = Vec::new();
    windower
        .for_each_batch(1, |b| {
            batches.push(b);
            Ok(())
        })
        .unwrap();
    let built: Vec<Vec<ArrayRef>> = batches.iter().map(|b| b.columns().to_vec()).collect();

    let ours = dir.path().join("ours.parquet");
    let props = || writer_properties(8, "{}", 1).unwrap();
    for parallel in [1, 3] {
        let rows = windower.write_file(&ours, props(), parallel).unwrap();
        assert_eq!(rows as usize, windower.len());
        let (back, groups) = read_back(&ours);
        assert_eq!(groups, built.len());
        assert_eq!(back, built, "parallel {parallel}");
    }

    // arrow-rs's writer with the same properties gives the same values.
    let theirs = dir.path().join("theirs.parquet");
    let mut w = ArrowWriter::try_new(
        File::create(&theirs).unwrap(),
        windower.schema().clone(),
        Some(props()),
    )
    .unwrap();
    for b in &batches {
        w.write(b).unwrap();
    }
    w.close().unwrap();
    assert_eq!(read_back(&theirs).0, read_back(&ours).0);
}
