//! What the examples share (`bench.rs`, `authors_bench.rs`, `profile.rs`, `profile_bound.rs`): their
//! `--name value` arguments and the batch-1 latency measurement.
#![allow(dead_code)] // each example uses part of it

use std::time::Instant;

/// The value after `name` on the command line, or `default`.
pub fn arg(name: &str, default: &str) -> String {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
        .unwrap_or_else(|| default.to_string())
}

/// Median and 90th percentile (ms) of `runs` calls of `infer` after 5 warm-up calls; `infer`
/// must wait for its result (read it back from the device).
pub fn latency_ms(runs: usize, mut infer: impl FnMut()) -> (f64, f64) {
    let mut times = Vec::new();
    for k in 0..runs.max(1) + 5 {
        let t = Instant::now();
        infer();
        if k >= 5 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(|a, b| a.total_cmp(b));
    (times[times.len() / 2], times[times.len() * 9 / 10])
}
