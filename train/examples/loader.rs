//! Benchmark of the streaming loader alone: a training epoch of `store/windows/<dataset>/`
//! read as the trainer reads it (row groups in the epoch's order, the background readers, the
//! shuffle buffer, batches of 128 moved to the device as [`Batch`] tensors), with no model.
//! Prints one JSON line per epoch with the windows per second. Used by `bench/loader/run.sh`.
//!
//! `cargo run --release --workspace --example loader -- --store S [--datasets highD] [--epochs 3]`
use burn::prelude::*;
use clap::Parser;
use rhp_schemas::runtime::stage::UnitError;
use rhp_train::data::{StreamOptions, WindowFiles};
use std::time::Instant;

#[derive(Parser)]
struct Args {
    /// The store whose `windows` files are streamed.
    #[arg(long)]
    store: std::path::PathBuf,
    /// Datasets (comma-separated).
    #[arg(long, default_value = "highD", value_delimiter = ',')]
    datasets: Vec<String>,
    /// Epochs to stream (each is timed; the first also warms the page cache).
    #[arg(long, default_value_t = 3)]
    epochs: usize,
    /// Windows per batch.
    #[arg(long, default_value_t = 128)]
    batch: usize,
    /// Shuffle-buffer capacity (windows), as `rhp-train --shuffle-buffer`.
    #[arg(long, default_value_t = 8192)]
    shuffle_buffer: usize,
    /// Row groups decoded ahead.
    #[arg(long, default_value_t = 4)]
    prefetch: usize,
    /// Decode threads (0: the loader's default for this machine).
    #[arg(long, default_value_t = 0)]
    readers: usize,
    /// Split streamed.
    #[arg(long, default_value = "train")]
    split: String,
    /// First write ROWS generated windows (`rhp_train::synthetic`) with `--neighbours` slots
    /// into `STORE/windows/highD/`, encoded as `rhp-features` writes windows (zstd level 1,
    /// plain encoding, 2048 rows per row group), in files of 5000 windows.
    #[arg(long, value_name = "ROWS")]
    generate: Option<usize>,
    /// Neighbour slots N of the generated windows.
    #[arg(long, default_value_t = 8)]
    neighbours: usize,
}

/// Writes `rows` generated windows into `store/windows/highD/`.
fn generate(store: &std::path::Path, rows: usize, n: usize) -> Result<(), String> {
    let dir = store.join("windows").join("highD");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let per_file = 5000;
    for (k, start) in (0..rows).step_by(per_file).enumerate() {
        let batch = rhp_train::synthetic::windows_batch(per_file.min(rows - start), n, k as u64)
            .map_err(|e| e.to_string())?;
        let props =
            rhp_windows::windower::writer_properties(n, "{}", 1).map_err(|e| e.to_string())?;
        let path = dir.join(format!("{k:03}.parquet"));
        let file = std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let mut w = parquet::arrow::ArrowWriter::try_new(file, batch.schema(), Some(props))
            .map_err(|e| e.to_string())?;
        w.write(&batch).map_err(|e| e.to_string())?;
        w.close().map_err(|e| e.to_string())?;
    }
    Ok(())
}

fn main() {
    // As rhp-train reads: with its allocator settings.
    rhp_train::allocator::keep_freed_memory();
    let args = Args::parse();
    if let Some(rows) = args.generate
        && let Err(e) = generate(&args.store, rows, args.neighbours)
    {
        eprintln!("loader: {e}");
        std::process::exit(2);
    }
    let files = match WindowFiles::discover(&args.store, &args.datasets) {
        Ok(f) => f.with_readers(args.readers),
        Err(e) => {
            eprintln!("loader: {e}");
            std::process::exit(e.exit_code());
        }
    };
    let device = Device::flex();
    let bytes: u64 = files
        .files
        .iter()
        .filter_map(|p| std::fs::metadata(p).ok())
        .map(|m| m.len())
        .sum();
    for epoch in 0..args.epochs {
        let t = Instant::now();
        let mut stream = files.stream(StreamOptions {
            split: args.split.clone(),
            batch: args.batch,
            shuffle_buffer: args.shuffle_buffer,
            seed: 0,
            epoch,
            prefetch: args.prefetch,
            shuffle: true,
            keep_last: false,
        });
        let (mut windows, mut batches) = (0usize, 0usize);
        // A checksum of the batches, so that nothing is optimised away and runs compare.
        let mut check = 0f64;
        loop {
            match stream.next_batch(&device) {
                Ok(Some(b)) => {
                    windows += b.len();
                    batches += 1;
                    if batches == 1 {
                        check += b.hist.clone().sum().into_scalar::<f32>() as f64;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    eprintln!("loader: {e}");
                    std::process::exit(e.exit_code());
                }
            }
        }
        let secs = t.elapsed().as_secs_f64();
        println!(
            "{{\"what\": \"loader\", \"neighbours\": {}, \"epoch\": {epoch}, \"windows\": {windows}, \"batches\": {batches}, \"seconds\": {secs:.4}, \"windows_per_s\": {:.1}, \"files\": {}, \"row_groups\": {}, \"file_bytes\": {bytes}, \"readers\": {}, \"prefetch\": {}, \"first_batch_sum\": {check}}}",
            files.neighbours,
            windows as f64 / secs.max(1e-9),
            files.files.len(),
            files.row_groups.len(),
            rhp_train::data::readers_for(args.readers),
            args.prefetch,
        );
    }
}
