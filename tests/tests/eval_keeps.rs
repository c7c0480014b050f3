//! Nothing lost: an evaluation folder keeps every dataset evaluated so far. Evaluating highD
//! and then SHRP2 (or SHRP2 and then highD) leaves the same files, row for row, as one
//! evaluation of both; asking again for one dataset is no work and drops nothing; a changed
//! configuration recomputes the datasets it would otherwise keep.
mod common;

use arrow::array::StringArray;
use common::*;
use rhp_schemas::enums::Dataset;
use rhp_train::eval::stage::{EvalOptions, SummaryRow, eval_dir, run};
use rhp_train::kinematic::Baseline;
use std::collections::BTreeSet;
use std::path::Path;

/// A store with highD and SHRP2 windows and a run `r` trained (one short epoch) on highD.
fn build_store(store: &Path, raw: &Path) {
    highd_store(&raw.join("highD"), store, 1, 1.0, 3);
    rhp_ingest::synth::shrp2::run(&rhp_ingest::synth::shrp2::SynthShrp2Options {
        out: raw.join("SHRP2"),
        events: 16,
        seed: 3,
        truth: false,
    })
    .unwrap();
    let shrp2 = rhp_ingest::shrp2::run(&rhp_ingest::shrp2::Shrp2Options {
        raw: raw.join("SHRP2"),
        categories: None,
        stage: rhp_ingest::options::IngestOptions::new(store.to_path_buf()),
    })
    .unwrap();
    assert!(shrp2.failed.is_empty() && shrp2.done >= 1, "{shrp2:?}");
    let mut features = features_config(store);
    features.datasets = vec![Dataset::HighD, Dataset::Shrp2];
    rhp_features::stage::run(&features).unwrap();
    common::cluster_and_train_for_eval(store, 6);
}

/// Evaluates run `r` of `store` on `datasets` (2 plotted windows per dataset).
fn evaluate(store: &Path, datasets: &[&str]) -> rhp_train::eval::stage::EvalReport {
    run(&EvalOptions {
        datasets: Some(datasets.iter().map(|d| d.to_string()).collect()),
        plot_windows: 2,
        ..EvalOptions::new(store, "r")
    })
    .unwrap()
}

/// The (method, dataset) pairs of an evaluation's metrics, and the model's windows per dataset.
type MetricsContent = (BTreeSet<(String, String)>, Vec<(String, i64)>);

/// The [`MetricsContent`] of run `r`'s test evaluation in `store`.
fn metrics_content(store: &Path) -> MetricsContent {
    let path = eval_dir(store, "r", "test").join("metrics.parquet");
    let rows = parquet_rows(&path, &[]);
    let col = |n: &str| {
        rows.column_by_name(n)
            .unwrap()
            .as_any()
            .downcast_ref::<StringArray>()
            .unwrap()
            .clone()
    };
    let (method, dataset) = (col("method"), col("dataset"));
    let pairs: BTreeSet<(String, String)> = (0..rows.num_rows())
        .map(|r| (method.value(r).to_string(), dataset.value(r).to_string()))
        .collect();
    let mut windows: Vec<(String, i64)> = Vec::new();
    for ds in ["highD", "SHRP2"] {
        let n = (0..rows.num_rows())
            .filter(|r| method.value(*r) == "r" && dataset.value(*r) == ds)
            .count();
        windows.push((ds.to_string(), n as i64));
    }
    (pairs, windows)
}

fn rows_of<'a>(summary: &'a [SummaryRow], method: &str, dataset: &str) -> Vec<&'a SummaryRow> {
    summary
        .iter()
        .filter(|r| r.method == method && r.dataset == dataset && r.group == "all")
        .collect()
}

#[test]
fn a_second_evaluation_adds_its_datasets_and_loses_none() {
    let dir = tempfile::tempdir().unwrap();
    let base = dir.path().join("base");
    build_store(&base, &dir.path().join("raw"));
    let (once, forward, backward) = (
        dir.path().join("once"),
        dir.path().join("forward"),
        dir.path().join("backward"),
    );
    for s in [&once, &forward, &backward] {
        copy_tree(&base, s);
    }
    // The reference: both datasets in one evaluation.
    let reference = evaluate(&once, &["highD", "SHRP2"]);
    assert_eq!(reference.stage.done, 1);
    let (pairs, windows) = metrics_content(&once);
    assert!(
        windows.iter().all(|(_, n)| *n > 0),
        "both datasets have test windows: {windows:?}"
    );
    assert_eq!(pairs.len(), 6, "3 methods x 2 datasets: {pairs:?}");

    // One dataset, then the other, in both orders.
    for (store, first, second) in [(&forward, "highD", "SHRP2"), (&backward, "SHRP2", "highD")] {
        evaluate(store, &[first]);
        let (pairs, _) = metrics_content(store);
        assert!(pairs.iter().all(|(_, d)| d == first), "{pairs:?}");
        let report = evaluate(store, &[second]);
        assert_eq!(report.stage.done, 1);
        // The first dataset's rows were copied, not recomputed.
        assert_eq!(report.kept, [first]);
        let context = format!("{first} then {second}");
        // The same files, row for row, as the one evaluation of both (the eval manifest's
        // output hashes depend on the files' page layout, not on their rows).
        assert_same_store(&once, store, &context, &|name: &str| {
            if name.starts_with("eval/") && name.ends_with(".parquet") {
                Compare::ParquetWithout(&[])
            } else if name.starts_with("eval/") {
                Compare::Exists
            } else {
                Compare::Bytes
            }
        });
        assert_eq!(report.summary, reference.summary, "{context}: summary");
    }

    // The pooled rows cover both datasets: their window counts add up.
    for method in ["r", "cv", "ca"] {
        let count = |ds: &str| rows_of(&reference.summary, method, ds)[0].windows;
        assert_eq!(count("all"), count("highD") + count("SHRP2"), "{method}");
    }
    let (_, windows) = metrics_content(&once);
    let shrp2_windows = windows[1].1 as u64;
    assert_eq!(
        rows_of(&reference.summary, "r", "SHRP2")[0].windows,
        shrp2_windows
    );

    // Asking for highD alone again is no work and keeps SHRP2.
    let again = evaluate(&forward, &["highD"]);
    assert_eq!((again.stage.done, again.stage.skipped), (0, 1));
    assert_eq!(again.summary, reference.summary);

    // Another configuration (no `ca`) cannot keep SHRP2's rows: they are recomputed with it.
    let report = run(&EvalOptions {
        datasets: Some(vec!["highD".into()]),
        baselines: vec![Baseline::ConstantVelocity],
        plot_windows: 2,
        ..EvalOptions::new(&forward, "r")
    })
    .unwrap();
    assert_eq!(report.stage.done, 1);
    assert!(report.kept.is_empty(), "{:?}", report.kept);
    let (pairs, windows) = metrics_content(&forward);
    let expected: BTreeSet<(String, String)> = ["r", "cv"]
        .iter()
        .flat_map(|m| ["SHRP2", "highD"].map(|d| (m.to_string(), d.to_string())))
        .collect();
    assert_eq!(pairs, expected);
    assert_eq!(windows, metrics_content(&once).1);
    // The model's figures are those of the reference: the same model on the same windows.
    for ds in ["highD", "SHRP2", "all"] {
        let (a, b) = (
            rows_of(&report.summary, "r", ds),
            rows_of(&reference.summary, "r", ds),
        );
        assert!(!a.is_empty() && a == b, "{ds}");
    }
    // Every plot on disk is a recorded output, and each dataset has its own figures.
    let plots = eval_dir(&forward, "r", "test").join("plots");
    let names: Vec<String> = std::fs::read_dir(&plots)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    for ds in ["highD", "SHRP2"] {
        assert!(
            names
                .iter()
                .any(|n| n.starts_with(&format!("window-{ds}_"))),
            "{ds}: {names:?}"
        );
        assert!(
            names.contains(&format!("horizon-weights-{ds}.png")),
            "{ds}: {names:?}"
        );
    }
    let check = rhp_check::check_store(&forward).unwrap();
    assert!(check.is_clean(), "{}", check.text());
}
