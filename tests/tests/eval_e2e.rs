//! The whole chain on a tiny generated highD store: synth -> ingest -> features -> cluster ->
//! train (one short epoch) -> eval. Checks the evaluation files against their documented
//! schemas, recomputes the metrics and the summary independently from the predictions and the
//! windows, checks the constant-velocity baseline against its closed form, and that a second
//! evaluation does no work.
mod common;

use arrow::array::{
    Array, BooleanArray, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array,
    RecordBatch, StringArray,
};
use rhp_schemas::enums::Dataset;
use rhp_schemas::features::{STEP_FEATURES, step_feature_index, windows};
use rhp_schemas::runtime::parquet_io::read_checked;
use rhp_schemas::runtime::stage::UnitError;
use rhp_train::eval::commands::{CompareOptions, PlotOptions, compare, plot_window};
use rhp_train::eval::stage::eval_dir;
use rhp_train::eval::stage::{EvalOptions, run};
use std::collections::HashMap;
use std::path::Path;

fn concat(batches: Vec<RecordBatch>) -> RecordBatch {
    arrow::compute::concat_batches(&batches[0].schema(), &batches).unwrap()
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str) -> &'a T {
    b.column_by_name(name)
        .unwrap_or_else(|| panic!("no column {name}"))
        .as_any()
        .downcast_ref::<T>()
        .unwrap_or_else(|| panic!("column {name} has another type"))
}

fn list(b: &RecordBatch, name: &str, row: usize) -> Vec<f32> {
    let l = col::<FixedSizeListArray>(b, name);
    l.value(row)
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap()
        .values()
        .to_vec()
}

/// Builds the store up to a trained run `r` (1 epoch over the tiny data).
fn build_store(store: &Path, raw: &Path) {
    rhp_ingest::synth::highd::run(&rhp_ingest::synth::highd::SynthHighdOptions {
        recordings: 1,
        minutes: 1.0,
        seed: 3,
        ..rhp_ingest::synth::highd::SynthHighdOptions::new(raw)
    })
    .unwrap();
    rhp_ingest::highd::run(&rhp_ingest::highd::HighdOptions::new(raw, store)).unwrap();
    let mut features = rhp_features::stage::FeaturesConfig::new(store);
    features.datasets = vec![Dataset::HighD];
    features.stride = 5;
    rhp_features::stage::run(&features).unwrap();
    common::cluster_and_train_for_eval(store, 8);
}

/// Checks the evaluation of `run` on the test split against the documented schemas and an
/// independent computation of every metric from its predictions and the windows' futures
/// (`modes` per window for the model, one each for cv and ca). Returns the windows and the
/// rows of its test windows.
fn check_evaluation(store: &Path, run: &str, modes: usize) -> (RecordBatch, Vec<usize>) {
    let out = eval_dir(store, run, "test");

    // Schemas as documented.
    let [pred_a, metrics_a, summary_a] =
        <[_; 3]>::try_from(rhp_schemas::evaluation::artifacts()).unwrap();
    let pred = concat(read_checked(&out.join("predictions.parquet"), &pred_a).unwrap());
    let metrics = concat(read_checked(&out.join("metrics.parquet"), &metrics_a).unwrap());
    let summary = concat(read_checked(&out.join("summary.parquet"), &summary_a).unwrap());

    // The test windows, keyed like the evaluation rows.
    let wfile = store.join("windows/highD/01.parquet");
    let w = concat(read_checked(&wfile, &windows(8)).unwrap());
    let split = col::<StringArray>(&w, "split");
    let test_rows: Vec<usize> = (0..w.num_rows())
        .filter(|r| split.value(*r) == "test")
        .collect();
    assert!(
        test_rows.len() > 5,
        "too few test windows: {}",
        test_rows.len()
    );
    let key = |b: &RecordBatch, r: usize| {
        (
            col::<Int64Array>(b, "ego_id").value(r),
            col::<Int64Array>(b, "t0_frame").value(r),
        )
    };
    let window_of: HashMap<(i64, i64), usize> =
        test_rows.iter().map(|r| (key(&w, *r), *r)).collect();

    // Row counts: the model's modes, one for each of cv and ca; one metrics row per method.
    let n = test_rows.len();
    assert_eq!(pred.num_rows(), n * (modes + 2));
    assert_eq!(metrics.num_rows(), n * 3);

    // Probabilities of each window's model modes sum to 1.
    let method = col::<StringArray>(&pred, "method");
    let prob = col::<Float64Array>(&pred, "probability");
    let mut sums: HashMap<(String, i64, i64), f64> = HashMap::new();
    for r in 0..pred.num_rows() {
        *sums
            .entry((
                method.value(r).to_string(),
                key(&pred, r).0,
                key(&pred, r).1,
            ))
            .or_default() += prob.value(r);
    }
    assert!(sums.values().all(|s| (s - 1.0).abs() < 1e-5), "{sums:?}");

    // Independent minADE / minFDE / top-1 error from the predictions and the windows' futures;
    // road-frame positions from the origin and heading; cv in closed form.
    let heading = col::<Float64Array>(&w, "heading");
    let (ox, oy) = (
        col::<Float64Array>(&w, "origin_x"),
        col::<Float64Array>(&w, "origin_y"),
    );
    let f = STEP_FEATURES.len();
    let (ivx, ivy) = (
        step_feature_index("vx").unwrap(),
        step_feature_index("vy").unwrap(),
    );
    let sigma_x = col::<FixedSizeListArray>(&pred, "sigma_x");
    // (method, ego, t0) -> modes of (probability, xs, ys)
    type Mode = (f64, Vec<f32>, Vec<f32>);
    let mut modes: HashMap<(String, i64, i64), Vec<Mode>> = HashMap::new();
    for r in 0..pred.num_rows() {
        let k = key(&pred, r);
        let wr = window_of[&k];
        let (xs, ys) = (list(&pred, "mu_x", r), list(&pred, "mu_y", r));
        let (rx, ry) = (list(&pred, "road_x", r), list(&pred, "road_y", r));
        let (sn, cs) = heading.value(wr).sin_cos();
        for s in 0..25 {
            let ex = ox.value(wr) + cs * xs[s] as f64 - sn * ys[s] as f64;
            let ey = oy.value(wr) + sn * xs[s] as f64 + cs * ys[s] as f64;
            assert!((ex - rx[s] as f64).abs() < 1e-2 && (ey - ry[s] as f64).abs() < 1e-2);
        }
        let m = method.value(r);
        assert_eq!(
            sigma_x.is_null(r),
            m == "cv" || m == "ca",
            "sigma is null exactly for the baselines"
        );
        if m == "cv" {
            let hist = list(&w, "ego_hist", wr);
            let (vx, vy) = (hist[15 * f + ivx], hist[15 * f + ivy]);
            let (x0, y0) = (hist[15 * f], hist[15 * f + 1]);
            for s in 0..25 {
                let t = 0.2 * (s + 1) as f32;
                assert!((xs[s] - (x0 + vx * t)).abs() < 1e-3);
                assert!((ys[s] - (y0 + vy * t)).abs() < 1e-3);
            }
        }
        modes
            .entry((m.to_string(), k.0, k.1))
            .or_default()
            .push((prob.value(r), xs, ys));
    }
    let m_method = col::<StringArray>(&metrics, "method");
    let mut sum_ade5: HashMap<String, (f64, usize)> = HashMap::new();
    for r in 0..metrics.num_rows() {
        let k = key(&metrics, r);
        let wr = window_of[&k];
        let fut = list(&w, "ego_future", wr);
        let ms = &modes[&(m_method.value(r).to_string(), k.0, k.1)];
        let err = |mode: &Mode, s: usize| {
            ((mode.1[s] - fut[s * 4]) as f64).hypot((mode.2[s] - fut[s * 4 + 1]) as f64)
        };
        let top1 = ms
            .iter()
            .enumerate()
            .fold(0, |b, (c, m)| if m.0 > ms[b].0 { c } else { b });
        // The paper's convention: the one mode with the least summed error over 25 steps.
        let summed = |m: &Mode| (0..25).map(|s| err(m, s)).sum::<f64>();
        let best = (0..ms.len()).fold(0, |b, c| {
            if summed(&ms[c]) < summed(&ms[b]) {
                c
            } else {
                b
            }
        });
        for h in 1..=5usize {
            let k = 5 * h;
            let ade = ms
                .iter()
                .map(|m| (0..k).map(|s| err(m, s)).sum::<f64>() / k as f64)
                .fold(f64::INFINITY, f64::min);
            let fde = ms
                .iter()
                .map(|m| err(m, k - 1))
                .fold(f64::INFINITY, f64::min);
            let got_ade = col::<Float64Array>(&metrics, &format!("min_ade_{h}s")).value(r);
            let got_fde = col::<Float64Array>(&metrics, &format!("min_fde_{h}s")).value(r);
            let got_top1 = col::<Float64Array>(&metrics, &format!("top1_error_{h}s")).value(r);
            // The files hold f32 positions; the metrics were computed before rounding.
            assert!(
                (got_ade - ade).abs() < 1e-3,
                "minADE@{h}: {got_ade} vs {ade}"
            );
            assert!(
                (got_fde - fde).abs() < 1e-3,
                "minFDE@{h}: {got_fde} vs {fde}"
            );
            assert!((got_top1 - err(&ms[top1], k - 1)).abs() < 1e-3);
            let got_best_ade =
                col::<Float64Array>(&metrics, &format!("best_mode_ade_{h}s")).value(r);
            let got_best_fde =
                col::<Float64Array>(&metrics, &format!("best_mode_fde_{h}s")).value(r);
            let best_ade = (0..k).map(|s| err(&ms[best], s)).sum::<f64>() / k as f64;
            assert!((got_best_ade - best_ade).abs() < 1e-3, "paper minADE@{h}");
            assert!(
                (got_best_fde - err(&ms[best], k - 1)).abs() < 1e-3,
                "paper minFDE@{h}"
            );
            assert!(got_best_ade >= got_ade - 1e-9 && got_best_fde >= got_fde - 1e-9);
            if h == 5 {
                let e = sum_ade5.entry(m_method.value(r).to_string()).or_default();
                e.0 += got_ade;
                e.1 += 1;
            }
        }
        // Labels copied from the window.
        assert_eq!(
            col::<BooleanArray>(&metrics, "collision_in_10s").value(r),
            col::<BooleanArray>(&w, "collision_in_10s").value(wr)
        );
    }

    // The summary's highD/all rows are the means of the metrics.
    let (s_method, s_ds, s_group) = (
        col::<StringArray>(&summary, "method"),
        col::<StringArray>(&summary, "dataset"),
        col::<StringArray>(&summary, "group"),
    );
    let s_h = col::<Int32Array>(&summary, "horizon_s");
    let s_ade = col::<Float64Array>(&summary, "min_ade_m");
    let s_convention = col::<StringArray>(&summary, "convention");
    let mut checked = 0;
    for r in 0..summary.num_rows() {
        // minADE at 5 s is the same in both conventions.
        if s_ds.value(r) == "highD"
            && s_group.value(r) == "all"
            && s_h.value(r) == 5
            && s_convention.value(r) == "per_horizon_min"
        {
            let (sum, count) = sum_ade5[s_method.value(r)];
            assert!((s_ade.value(r) - sum / count as f64).abs() < 1e-9);
            assert_eq!(col::<Int64Array>(&summary, "windows").value(r), n as i64);
            checked += 1;
        }
    }
    assert_eq!(checked, 3, "one highD/all/5 s row per method");
    (w, test_rows)
}

#[test]
fn evaluation_files_agree_with_an_independent_computation() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raw) = (dir.path().join("store"), dir.path().join("raw"));
    build_store(&store, &raw);
    let args = EvalOptions {
        plot_windows: 2,
        ..EvalOptions::new(&store, "r")
    };
    let report = run(&args).unwrap();
    assert_eq!(report.stage.done, 1, "{:?}", report.stage);
    let (w, test_rows) = check_evaluation(&store, "r", 3);

    // Plots: the two sampled windows, the weight box plots and the ego profile, SVG and PNG.
    let pngs: Vec<_> = report
        .plots
        .iter()
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    assert!(pngs.len() >= 4, "{:?}", report.plots);
    for p in &report.plots {
        assert!(
            std::fs::metadata(p).unwrap().len() > 1000,
            "{}",
            p.display()
        );
    }

    // A second evaluation has no work; a window plot on demand names its file.
    let again = run(&args).unwrap();
    assert_eq!((again.stage.done, again.stage.skipped), (0, 1));
    let (ego, t0) = (
        col::<Int64Array>(&w, "ego_id").value(test_rows[0]),
        col::<Int64Array>(&w, "t0_frame").value(test_rows[0]),
    );
    let plot = |window: String| PlotOptions {
        store: store.clone(),
        run: "r".into(),
        split: "test".into(),
        window,
    };
    let files = plot_window(&plot(format!("highD/01/{ego}/{t0}"))).unwrap();
    assert_eq!(files.len(), 2);
    assert!(files.iter().all(|p| p.exists()));

    // Bad input: an unknown run and a malformed key are input errors (exit code 2).
    let bad = EvalOptions::new(&store, "nope");
    assert_eq!(run(&bad).unwrap_err().exit_code(), 2);
    let bad_key = plot("highD/01/x".into());
    assert_eq!(plot_window(&bad_key).unwrap_err().exit_code(), 2);
}

/// The authors' network, imported from checkpoints of their exact format (the test fixtures:
/// random weights, saved by PyTorch), is evaluated beside a run trained here on the same test
/// windows: six modes per window, its metrics agree with its predictions, and `compare` lists
/// both.
#[test]
fn an_imported_authors_run_is_evaluated_beside_a_trained_one() {
    let dir = tempfile::tempdir().unwrap();
    let (store, raw) = (dir.path().join("store"), dir.path().join("raw"));
    build_store(&store, &raw);
    let fixtures =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../train/tests/fixtures/authors/highd");
    let import = rhp_train::authors::run::ImportOptions::new(
        &store,
        rhp_model::authors::AuthorsDataset::HighD,
        &fixtures,
        &fixtures,
    );
    let info = rhp_train::authors::run::import(&import).unwrap();
    assert_eq!(info.epoch, 12);
    for run in ["r", "authors-highd"] {
        let args = EvalOptions {
            plots: false,
            ..EvalOptions::new(&store, run)
        };
        let report = rhp_train::eval::stage::run(&args).unwrap();
        assert_eq!(report.stage.done, 1, "{run}: {:?}", report.stage);
    }
    let (_, r_rows) = check_evaluation(&store, "r", 3);
    let (_, authors_rows) = check_evaluation(&store, "authors-highd", 6);
    assert_eq!(
        r_rows, authors_rows,
        "both runs score the same test windows"
    );
    let rows = compare(&CompareOptions {
        store: store.clone(),
        runs: vec!["r".into(), "authors-highd".into()],
        split: "test".into(),
    })
    .unwrap();
    for method in ["r", "authors-highd", "cv", "ca"] {
        assert!(
            rows.iter().any(|row| row.method == method),
            "{method} missing from the comparison"
        );
    }
}
