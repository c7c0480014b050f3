//! Writes a synthetic windows store for the clustering benchmark:
//! `synth_windows STORE ROWS [FILES] [SEED]` writes ROWS plausible highway windows (70 % train)
//! as FILES files `STORE/windows/highD/NN.parquet` (one neighbour slot, row groups of 8192).
use rhp_cluster::synth::{highway_windows, write_windows_file};
use std::path::PathBuf;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: synth_windows STORE ROWS [FILES] [SEED]";
    let (Some(store), Some(rows)) = (
        args.get(1),
        args.get(2).and_then(|r| r.parse::<usize>().ok()),
    ) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let files: usize = args
        .get(3)
        .and_then(|f| f.parse().ok())
        .unwrap_or(10)
        .max(1);
    let seed: u64 = args.get(4).and_then(|s| s.parse().ok()).unwrap_or(1);
    let dir = PathBuf::from(store).join("windows").join("highD");
    if let Err(e) = std::fs::create_dir_all(&dir) {
        eprintln!("error: {}: {e}", dir.display());
        std::process::exit(1);
    }
    let per_file = rows.div_ceil(files);
    for f in 0..files {
        let n = per_file.min(rows.saturating_sub(f * per_file));
        let windows = highway_windows(n, seed.wrapping_mul(1000).wrapping_add(f as u64));
        let path = dir.join(format!("{:02}.parquet", f + 1));
        if let Err(e) = write_windows_file(&path, &windows, 1, 8192, None) {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
    eprintln!(
        "wrote {rows} windows in {files} files under {}",
        dir.display()
    );
}
