//! The floor of the highD ingest: polars reading every CSV of a folder under the same explicit
//! schemas as `rhp-ingest highd`, in parallel over recordings, and nothing else.
//!
//! `cargo run --release -p rhp-ingest --example read_floor -- RAW_DIR`
use rayon::prelude::*;
use rhp_ingest::csv::read_csv;
use rhp_ingest::highd::format::{RECORDING_META, TRACKS, TRACKS_META, file_names};
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let raw = std::path::PathBuf::from(std::env::args().nth(1).ok_or("usage: read_floor RAW_DIR")?);
    let ids: Vec<String> = rhp_ingest::highd::discover(&raw)?.into_keys().collect();
    let start = Instant::now();
    let rows: usize = ids
        .par_iter()
        .map(|id| {
            let [r, m, t] = file_names(id);
            read_csv(&raw.join(r), &RECORDING_META)?;
            read_csv(&raw.join(m), &TRACKS_META)?;
            Ok(read_csv(&raw.join(t), &TRACKS)?.rows())
        })
        .collect::<Result<Vec<_>, rhp_ingest::Error>>()?
        .into_iter()
        .sum();
    println!(
        "{{\"recordings\":{},\"rows\":{rows},\"seconds\":{:.3}}}",
        ids.len(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
