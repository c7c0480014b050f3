//! The floor of the highD ingest: polars' bare CSV read of every CSV of a folder under the same
//! explicit schemas as `rhp-ingest highd`, in parallel over recordings, and nothing else (no
//! header check, no line numbering, no null or bounds checks: what a script that trusts its
//! files would do).
//!
//! `cargo run --release --example read_floor -- RAW_DIR`
use polars::prelude::*;
use rayon::prelude::*;
use rhp_ingest::csv::CsvSpec;
use rhp_ingest::highd::format::{RECORDING_META, TRACKS, TRACKS_META, file_names};
use std::time::Instant;

fn read(path: std::path::PathBuf, spec: &CsvSpec) -> PolarsResult<usize> {
    let frame = CsvReadOptions::default()
        .with_has_header(true)
        .with_schema(Some(Arc::new(spec.schema())))
        .with_rechunk(true)
        .try_into_reader_with_file_path(Some(path))?
        .finish()?;
    Ok(frame.height())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let raw = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: read_floor RAW_DIR")?);
    let ids: Vec<String> = rhp_ingest::highd::discover(&raw)?.into_keys().collect();
    let start = Instant::now();
    let rows: usize = ids
        .par_iter()
        .map(|id| {
            let [r, m, t] = file_names(id);
            read(raw.join(r), &RECORDING_META)?;
            read(raw.join(m), &TRACKS_META)?;
            read(raw.join(t), &TRACKS)
        })
        .collect::<PolarsResult<Vec<_>>>()?
        .into_iter()
        .sum();
    println!(
        "{{\"recordings\":{},\"rows\":{rows},\"seconds\":{:.3}}}",
        ids.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
