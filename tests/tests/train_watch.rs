//! Training you can watch, through the `rhp-train` binary: the start line names the run, the
//! model, its variant and preset, the train and validation windows (counted here from the
//! files), the steps per epoch, the device and the threads; with stderr not a terminal, a
//! progress line every tenth of an epoch gives the step of the epoch's total, windows/s and the
//! ETA; a run that cannot learn (the
//! paper preset's direct outputs at a learning rate of 1e-12) is warned about, with its
//! validation minADE (the train log's) and constant velocity's on the same windows (computed
//! here from the windows' history and future); resuming a finished run says it had finished
//! instead of reporting a throughput of 0 windows/s.
//!
//! The binaries are the ones cargo built beside this test (`cargo test --workspace` builds
//! them).
mod common;

use arrow::array::{Array, FixedSizeListArray, Float32Array, Float64Array, StringArray};
use std::path::Path;

use common::run_ok as run;

/// The number after `prefix` in `line` (up to the next space).
fn number_after(line: &str, prefix: &str) -> f64 {
    let rest = &line[line
        .find(prefix)
        .unwrap_or_else(|| panic!("no `{prefix}` in {line}"))
        + prefix.len()..];
    rest.split(' ').next().unwrap().parse().unwrap()
}

#[test]
fn training_says_what_it_trains_and_flags_a_model_worse_than_constant_velocity() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    let s = |p: &Path| p.to_string_lossy().into_owned();
    common::tiny_store_by_binaries(&raw, &store);

    // What the start line must say, counted and computed from the windows files.
    let windows = common::parquet_rows(&store.join("windows/highD/01.parquet"), &[]);
    let col = |name: &str| windows.column_by_name(name).unwrap().clone();
    let splits = col("split");
    let splits = splits.as_any().downcast_ref::<StringArray>().unwrap();
    let count = |split: &str| {
        (0..splits.len())
            .filter(|r| splits.value(*r) == split)
            .count()
    };
    let (train, val) = (count("train"), count("val"));
    assert!(train >= 16 && val > 0, "train {train}, val {val}");
    let hist = col("ego_hist");
    let hist = hist.as_any().downcast_ref::<FixedSizeListArray>().unwrap();
    let future = col("ego_future");
    let future = future
        .as_any()
        .downcast_ref::<FixedSizeListArray>()
        .unwrap();
    let f = rhp_schemas::features::STEP_FEATURES.len();
    let floats = |l: &FixedSizeListArray, r: usize| {
        l.value(r)
            .as_any()
            .downcast_ref::<Float32Array>()
            .unwrap()
            .values()
            .to_vec()
    };
    // Constant velocity from the ego's state at t0 (the last history step: x, y, vx, vy).
    let mut cv_sum = 0.0;
    for r in (0..splits.len()).filter(|r| splits.value(*r) == "val") {
        let (h, u) = (floats(hist, r), floats(future, r));
        let t0 = &h[15 * f..15 * f + 4];
        let ade: f64 = (0..25)
            .map(|k| {
                let t = 0.2 * (k + 1) as f64;
                let x = t0[0] as f64 + t0[2] as f64 * t;
                let y = t0[1] as f64 + t0[3] as f64 * t;
                (x - u[k * 4] as f64).hypot(y - u[k * 4 + 1] as f64)
            })
            .sum::<f64>()
            / 25.0;
        cv_sum += ade;
    }
    let cv = cv_sum / val as f64;

    let err = run(
        "rhp-train",
        &[
            "--store",
            &s(&store),
            "--run",
            "p",
            "--intentions",
            "highD-k5",
            "--preset",
            "paper",
            "--lr",
            "1e-12",
            "--epochs",
            "1",
            "--batch",
            "16",
            "--d-model",
            "16",
            "--modes",
            "3",
            "--seed",
            "5",
            "--threads",
            "1",
        ],
    );
    let start = format!(
        "training run p: model rhp, variant rhp, preset paper; {train} train and {val} validation windows of highD; {} steps per epoch (batch 16), 1 epochs; device cpu, 1 threads",
        train / 16
    );
    let first = err.lines().next().unwrap_or_default();
    assert_eq!(first, start, "{err}");

    // Not a terminal: a progress line every tenth of the epoch, each with the step of the
    // epoch's total (the start line's steps per epoch), windows/s and the ETA.
    let total = train / 16;
    let steps: Vec<usize> = err
        .lines()
        .filter_map(|l| l.strip_prefix("train: epoch 1/1 step "))
        .map(|rest| {
            let (step, rest) = rest.split_once('/').unwrap();
            let (of, rest) = rest.split_once(", ").unwrap();
            assert_eq!(of.parse::<usize>().unwrap(), total, "{rest}");
            let (rate, eta) = rest.split_once(" windows/s, ETA ").unwrap();
            assert!(rate.parse::<f64>().unwrap() > 0.0, "{rest}");
            let (epoch_eta, run_eta) = eta.split_once(" (epoch), ").unwrap();
            assert_eq!(run_eta, format!("{epoch_eta} (run)"), "one epoch: {rest}");
            assert_eq!(epoch_eta.split(':').count(), 3, "H:MM:SS: {rest}");
            step.parse().unwrap()
        })
        .collect();
    let tenth = total.div_ceil(10);
    let expected: Vec<usize> = (1..=total)
        .filter(|s| s % tenth == 0 || *s == total)
        .collect();
    // Every tenth is there (a line every 30 s may come between them on a slow machine).
    for s in &expected {
        assert!(
            steps.contains(s),
            "no progress line at step {s}/{total}:\n{err}"
        );
    }
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    // Each line comes before the epoch's line.
    let lines: Vec<&str> = err.lines().collect();
    let epoch_line = lines
        .iter()
        .position(|l| l.starts_with("epoch 1/1:"))
        .unwrap();
    let last_progress = lines
        .iter()
        .rposition(|l| l.starts_with("train: epoch"))
        .unwrap();
    assert!(last_progress < epoch_line, "{err}");

    let warning = err
        .lines()
        .find(|l| l.starts_with("warning: epoch 1/1: validation minADE "))
        .unwrap_or_else(|| panic!("no warning on a run that cannot learn:\n{err}"));
    assert!(
        warning.contains(&format!("on the same {val} windows")),
        "{warning}"
    );
    let model_ade = number_after(warning, "validation minADE ");
    let cv_ade = number_after(warning, "constant velocity's ");
    assert!(
        (cv_ade - cv).abs() < 6e-4,
        "{warning}: constant velocity is {cv}"
    );
    // The model's figure is the one the train log keeps for the epoch.
    let log = common::parquet_rows(&store.join("runs/p/train_log.parquet"), &[]);
    let kinds = log.column_by_name("kind").unwrap();
    let kinds = kinds.as_any().downcast_ref::<StringArray>().unwrap();
    let ade = log.column_by_name("min_ade_m").unwrap();
    let ade = ade.as_any().downcast_ref::<Float64Array>().unwrap();
    let logged = (0..log.num_rows())
        .find(|r| kinds.value(*r) == "val")
        .map(|r| ade.value(r))
        .unwrap();
    assert!(
        (model_ade - logged).abs() < 6e-4,
        "{warning}: the log has {logged}"
    );
    assert!(logged > cv, "the warning is true: {logged} > {cv}");

    // Resuming the finished run: nothing to train, said so; no throughput of 0.
    let again = run(
        "rhp-train",
        &["--store", &s(&store), "--run", "p", "--resume"],
    );
    assert!(
        again.contains("done: nothing left to train: the run had finished its 1 epochs"),
        "{again}"
    );
    assert!(!again.contains("windows/s"), "{again}");
    assert!(
        again
            .lines()
            .next()
            .unwrap_or_default()
            .starts_with("resuming run p: model rhp, variant rhp, preset paper;"),
        "{again}"
    );
}
