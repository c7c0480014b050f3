//! Windows per second of `rhp_windows::assemble` on a `keys` layout file of a store: the risk
//! file read and indexed once, then every batch of the keys file assembled to dense windows.
//!
//! `cargo run --release --workspace --example assemble_rate -- store/windows/highD/01.parquet 30`
use rhp_windows::assemble::Assembler;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: assemble_rate KEYS_FILE N");
        std::process::exit(2);
    }
    let path = std::path::PathBuf::from(&args[1]);
    let n: usize = args[2].parse().expect("N");
    let t = Instant::now();
    let assembler = Assembler::for_keys_file(&path, n).expect("risk file");
    let open_s = t.elapsed().as_secs_f64();
    let batches = rhp_schemas::runtime::parquet_io::read_checked(
        &path,
        &rhp_schemas::features::windows_keys(n),
    )
    .expect("keys file");
    let t = Instant::now();
    let mut rows = 0;
    for b in batches.iter().flat_map(|b| {
        (0..b.num_rows())
            .step_by(2048)
            .map(move |s| b.slice(s, 2048.min(b.num_rows() - s)))
    }) {
        rows += assembler.assemble(&b).expect("assemble").num_rows();
    }
    let s = t.elapsed().as_secs_f64();
    println!(
        "risk file read and indexed in {open_s:.2} s; {rows} windows assembled in {s:.2} s: {:.0} windows/s (one thread)",
        rows as f64 / s
    );
}
