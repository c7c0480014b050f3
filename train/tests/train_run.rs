//! The training stage end to end on generated `windows` files: a run's folder, save/load,
//! a killed-and-resumed run against an uninterrupted one, and bad input.
use arrow::array::{Float64Array, StringArray};
use burn::module::Module;
use burn::prelude::*;
use rhp_schemas::features::FUTURE_STEPS;
use rhp_schemas::features::STEP_FEATURES;
use rhp_schemas::runtime::stage::UnitError;
use rhp_train::data::{StreamOptions, WindowFiles};
use rhp_train::run::{
    RunDir, TrainConfig, load_checkpoint, load_intentions, read_log, save_checkpoint,
};
use rhp_train::stage::{self, TrainRequest, fresh};
use rhp_train::synthetic;
use rhp_train::training::{TrainOptions, train};
use std::path::Path;

const N: usize = 4;
const F: usize = STEP_FEATURES.len();

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

/// Writes one windows file of `rows` generated windows (splits cycle train x7, val x2, test),
/// made with the default risk parameters.
fn write_windows(path: &Path, rows: usize, seed: u64) {
    synthetic::write_windows(path, rows, N, seed, 16).unwrap();
}

/// [`write_windows`] with the risk parameters `params` recorded in its `rhp.config`.
fn write_windows_with(path: &Path, rows: usize, seed: u64, params: &rhp_schemas::risk::RiskParams) {
    synthetic::write_windows_with_params(path, rows, N, seed, 16, params).unwrap();
}

fn write_intentions(path: &Path, j: usize) {
    synthetic::write_intentions(path, j).unwrap();
}

fn store() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("windows").join("highD");
    std::fs::create_dir_all(&w).unwrap();
    write_windows(&w.join("01.parquet"), 50, 1);
    write_windows(&w.join("02.parquet"), 40, 2);
    write_intentions(&dir.path().join("intentions").join("highD-k6.parquet"), 6);
    dir
}

fn args(store: &Path, run: &str) -> TrainRequest {
    TrainRequest {
        intentions: Some("highD-k6".into()),
        epochs: Some(2),
        batch: 8,
        lr: 1e-3,
        modes: 3,
        d_model: 16,
        seed: 3,
        checkpoint_every: 3,
        shuffle_buffer: 20,
        ..TrainRequest::new(store, run)
    }
}

/// Held by every test here that trains: the device's random generator is one per process and a
/// baseline draws its lazily initialised parameters at its first forward pass, so two runs
/// training at once in one test binary draw from each other's seed, and their exact-resume
/// comparisons fail under load. One run at a time keeps each run's draws its own.
fn one_run_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static RUNS: std::sync::Mutex<()> = std::sync::Mutex::new(());
    RUNS.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

#[test]
fn loader_streams_each_split_window_once_per_epoch() {
    let dir = store();
    let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
    assert_eq!(files.rows(), 90);
    assert_eq!(files.neighbours, N);
    let count = |split: &str, shuffle: bool, epoch: usize| {
        let mut s = files.stream(StreamOptions {
            split: split.into(),
            batch: 7,
            shuffle_buffer: 10,
            seed: 1,
            epoch,
            prefetch: 2,
            shuffle,
            keep_last: true,
        });
        let device = Device::flex();
        let mut futures = Vec::new();
        while let Some(b) = s.next_batch(&device).unwrap() {
            let v = host(b.ego_future.clone());
            futures.extend(
                v.chunks(FUTURE_STEPS * 4)
                    .map(|c| c[FUTURE_STEPS * 4 - 4].to_bits()),
            );
        }
        futures
    };
    // 7 train windows in every 10 rows: 35 + 28.
    let a = count("train", true, 0);
    assert_eq!(a.len(), 63);
    let b = count("train", true, 1);
    let c = count("train", false, 0);
    let sorted = |mut v: Vec<u32>| {
        v.sort();
        v
    };
    assert_eq!(
        sorted(a.clone()),
        sorted(c.clone()),
        "each window exactly once"
    );
    assert_ne!(a, b, "another epoch, another order");
    assert_eq!(
        a,
        count("train", true, 0),
        "the order is a function of seed and epoch"
    );
    assert_eq!(count("val", false, 0).len(), 18);
    assert_eq!(count("test", false, 0).len(), 9);
    // Statistics of the training split: x, y, vx, vy means over present steps.
    let st = files.statistics("train", 1_000_000).unwrap();
    assert_eq!(st.windows, 63);
    assert!(
        st.mean_speed_mps > 20.0 && st.mean_speed_mps < 35.0,
        "{}",
        st.mean_speed_mps
    );
    assert!((st.mean_width_m - 1.9).abs() < 1e-6);
    assert!(st.pos_scale.iter().all(|s| *s >= 0.05));
    // The last position step's residual scale grows with the horizon (accelerations).
    assert!(st.pos_scale[2 * (FUTURE_STEPS - 1)] > st.pos_scale[0]);
}

#[test]
fn a_run_writes_its_folder_and_resumes_exactly() {
    let _one = one_run_at_a_time();
    let dir = store();
    let a = args(dir.path(), "full");
    let summary = stage::run(&a).unwrap();
    // 63 train windows, batch 8, last partial batch dropped: 7 steps per epoch.
    assert_eq!(summary.steps, 14);
    assert_eq!(summary.epochs, 2);
    let run = RunDir::new(dir.path(), "full");
    assert!(run.config().exists() && run.intentions().exists());
    assert!(run.best().join("model.bpk").exists());
    let log = read_log(&run.log()).unwrap();
    assert_eq!(log.iter().filter(|r| r.kind == "train").count(), 14);
    assert_eq!(log.iter().filter(|r| r.kind == "val").count(), 2);
    for r in &log {
        match (r.kind, r.profiler) {
            ("train", p) => assert_eq!(p, None),
            (_, Some(p)) => {
                // The default has the risk gate, and RHP's horizon attention.
                let gate = p.risk_gate.expect("gate");
                assert!(
                    gate.abs() < 1.0 && gate != 0.0,
                    "gate {gate} opened a little"
                );
                assert!(p.weight_entropy.is_some() && p.weight_spread.is_some());
            }
            (_, None) => panic!("a validation row without profiler statistics"),
        }
    }
    let lrs: Vec<f64> = log
        .iter()
        .filter(|r| r.kind == "train")
        .map(|r| r.lr)
        .collect();
    assert!(
        (lrs[0] - 1e-3).abs() < 1e-15 && (lrs[13] - 4e-4).abs() < 1e-15,
        "per-epoch decay"
    );
    // The same run again without --resume is refused; resuming a finished run does nothing.
    assert!(matches!(stage::run(&a), Err(rhp_train::Error::Input(_))));
    let mut again = a.clone();
    again.resume = true;
    let s = stage::run(&again).unwrap();
    assert_eq!(
        (s.steps, s.steps_this_call),
        (14, 0),
        "a finished run has nothing left to do"
    );

    // A killed run: 11 steps; its last checkpoint is at step 10 (epoch 1, batch 3: every 3
    // batches of an epoch and at the epoch end, step 7), so step 11 is lost and redone.
    let cfg = TrainConfig::load(run.config()).unwrap();
    let device = Device::flex().autodiff();
    let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
    let killed = RunDir::new(dir.path(), "killed");
    std::fs::create_dir_all(&killed.root).unwrap();
    let intentions = load_intentions(&run.intentions(), &device).unwrap();
    let iv = host(intentions.clone());
    let stop = TrainOptions {
        max_steps: Some(11),
        progress: rhp_train::training::Progress::Off,
    };
    let (_, s) = train(
        &killed,
        &cfg,
        &files,
        fresh(&cfg, &iv, &device),
        &device,
        &stop,
    )
    .unwrap();
    assert_eq!(s.steps, 11);
    let ckpt = killed.latest_checkpoint().unwrap().unwrap();
    let start = load_checkpoint(&ckpt, &cfg, intentions.clone(), &device).unwrap();
    assert_eq!(start.2.step, 10);
    assert_eq!((start.2.epoch, start.2.batch_in_epoch), (1, 3));
    let (resumed, s) = train(
        &killed,
        &cfg,
        &files,
        start,
        &device,
        &TrainOptions::default(),
    )
    .unwrap();
    assert_eq!(s.steps, 14);
    assert_eq!(s.steps_this_call, 4);
    // The uninterrupted run's final parameters (its latest checkpoint) against the resumed one.
    let full = load_checkpoint(
        &run.latest_checkpoint().unwrap().unwrap(),
        &cfg,
        intentions.clone(),
        &device,
    )
    .unwrap()
    .0;
    let batch = rhp_model::synthetic::batch(5, N, F, 77, &device.clone().without_autodiff());
    let p = full.valid().forward(&batch);
    let q = resumed.valid().forward(&batch);
    let diff = host((p.mu - q.mu).abs().max())[0];
    eprintln!("resumed vs uninterrupted: max mu difference {diff} m");
    assert!(diff <= 1e-5, "resumed run differs by {diff} m");
    let log = read_log(&killed.log()).unwrap();
    assert_eq!(
        log.iter().filter(|r| r.kind == "train").count(),
        14,
        "no step logged twice"
    );

    // Save then load gives identical predictions.
    let path = dir.path().join("m.bpk");
    resumed.clone().save_file(&path).unwrap();
    let loaded = cfg
        .model
        .init(intentions, &device)
        .try_load_file(&path)
        .unwrap();
    let r = loaded.valid().forward(&batch);
    let q = resumed.valid().forward(&batch);
    assert_eq!(host(r.mu), host(q.mu));
    assert_eq!(host(r.log_probs), host(q.log_probs));
    let _ = save_checkpoint::<rhp_model::rhp::RhpModel>; // (checkpoints are exercised through `train`)

    // The run's best model loads for evaluation.
    let plain = Device::flex();
    let (cfg2, best) = rhp_train::inference::load_run(
        dir.path(),
        "full",
        rhp_train::inference::Checkpoint::Best,
        &plain,
    )
    .unwrap();
    assert_eq!(cfg2.epochs, 2);
    let p = best.forward(&rhp_model::synthetic::batch(2, N, F, 5, &plain));
    assert_eq!(p.mu.dims(), [2, 3, FUTURE_STEPS, 2]);
}

/// The model's field starts from the parameters the windows were made with (`--risk-init
/// windows`, the default), METHOD.md's (`default`) or the authors' (`authors`); windows of two
/// parameter sets are refused.
#[test]
fn the_risk_field_starts_from_the_windows_parameters() {
    let _one = one_run_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("windows").join("highD");
    std::fs::create_dir_all(&w).unwrap();
    let params = rhp_schemas::risk::RiskParams {
        gy_m: 2.5,
        t_star_s: 4.0,
        ..Default::default()
    };
    write_windows_with(&w.join("01.parquet"), 40, 1, &params);
    write_intentions(&dir.path().join("intentions").join("highD-k6.parquet"), 6);
    let one_epoch = |run: &str, init: stage::RiskInit| {
        let a = TrainRequest {
            epochs: Some(1),
            risk_init: init,
            ..args(dir.path(), run)
        };
        stage::run(&a).unwrap();
        TrainConfig::load(RunDir::new(dir.path(), run).config()).unwrap()
    };
    let from_windows = one_epoch("w", stage::RiskInit::Windows).model.risk;
    assert_eq!((from_windows.gy, from_windows.t_star), (2.5, 4.0));
    let defaults = one_epoch("d", stage::RiskInit::Default).model.risk;
    assert_eq!((defaults.gy, defaults.t_star), (1.4310, 7.5));
    // Everything else resolves the same way: gx, bx at the same speed.
    assert_eq!(
        (from_windows.gx, from_windows.bx),
        (defaults.gx, defaults.bx)
    );
    let authors = one_epoch("au", stage::RiskInit::Authors).model.risk;
    assert_eq!(
        (
            authors.by,
            authors.bp,
            authors.bt,
            authors.d_star,
            authors.t_star
        ),
        (5.5, 10.0, 3.0, 1.0, 2.0)
    );

    write_windows(&w.join("02.parquet"), 40, 2);
    let err = stage::run(&args(dir.path(), "mixed")).unwrap_err();
    assert!(
        matches!(&err, rhp_train::Error::Input(m) if m.contains("different risk parameters")),
        "{err}"
    );
}

/// `--preset paper` trains, checkpoints and resumes like the default.
#[test]
fn the_paper_preset_trains_and_resumes_exactly() {
    let _one = one_run_at_a_time();
    let dir = store();
    let paper = |run: &str| TrainRequest {
        preset: rhp_model::rhp::form::Preset::Paper,
        ..args(dir.path(), run)
    };
    let full = paper("paper-full");
    stage::run(&full).unwrap();
    let run = RunDir::new(dir.path(), "paper-full");
    let cfg = TrainConfig::load(run.config()).unwrap();
    assert_eq!(cfg.model.form, rhp_model::rhp::form::Preset::Paper.form());
    assert!(!cfg.model.gated_risk_memory);
    let device = Device::flex().autodiff();
    let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
    let intentions = load_intentions(&run.intentions(), &device).unwrap();
    let iv = host(intentions.clone());
    let killed = RunDir::new(dir.path(), "paper-killed");
    std::fs::create_dir_all(&killed.root).unwrap();
    let stop = TrainOptions {
        max_steps: Some(11),
        progress: rhp_train::training::Progress::Off,
    };
    train(
        &killed,
        &cfg,
        &files,
        fresh(&cfg, &iv, &device),
        &device,
        &stop,
    )
    .unwrap();
    let start = load_checkpoint(
        &killed.latest_checkpoint().unwrap().unwrap(),
        &cfg,
        intentions.clone(),
        &device,
    )
    .unwrap();
    let (resumed, _) = train(
        &killed,
        &cfg,
        &files,
        start,
        &device,
        &TrainOptions::default(),
    )
    .unwrap();
    let done = load_checkpoint(
        &run.latest_checkpoint().unwrap().unwrap(),
        &cfg,
        intentions,
        &device,
    )
    .unwrap()
    .0;
    let batch = rhp_model::synthetic::batch(5, N, F, 78, &device.clone().without_autodiff());
    let diff = host(
        (done.valid().forward(&batch).mu - resumed.valid().forward(&batch).mu)
            .abs()
            .max(),
    )[0];
    assert!(diff <= 1e-5, "resumed paper-preset run differs by {diff} m");
    // The log records the profiler's statistics on validation rows.
    let log = read_log(&run.log()).unwrap();
    let val: Vec<_> = log.iter().filter(|r| r.kind == "val").collect();
    assert_eq!(val.len(), 2);
    for r in val {
        let p = r.profiler.expect("profiler statistics");
        assert_eq!(p.risk_gate, None, "the paper preset has no gate");
        let e = p.weight_entropy.expect("entropy");
        assert!(e > 0.0 && e <= 5f64.ln() + 1e-9, "entropy {e}");
        assert!(p.weight_spread.expect("spread") >= 0.0);
    }
}

#[test]
fn bad_input_is_an_input_error() {
    let _one = one_run_at_a_time();
    let dir = store();
    let mut a = args(dir.path(), "x");
    a.resume = true;
    let e = stage::run(&a).unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    let mut a = args(dir.path(), "x");
    a.intentions = None;
    let e = stage::run(&a).unwrap_err();
    assert!(e.to_string().contains("--intentions"), "{e}");
    let mut a = args(dir.path(), "x");
    a.datasets = vec!["SHRP2".into()];
    assert_eq!(stage::run(&a).unwrap_err().exit_code(), 2);
    let mut a = args(dir.path(), "x");
    a.device = "tpu".into();
    assert_eq!(stage::run(&a).unwrap_err().exit_code(), 2);
    let mut a = args(dir.path(), "x");
    a.lr = -1.0;
    assert_eq!(stage::run(&a).unwrap_err().exit_code(), 2);
    // A windows file of another schema version.
    let bad = dir.path().join("windows").join("highD").join("03.parquet");
    std::fs::write(&bad, b"not parquet").unwrap();
    let a = args(dir.path(), "y");
    assert_eq!(stage::run(&a).unwrap_err().exit_code(), 2);
}

/// CS-LSTM and S-LSTM runs: the same folder, the kind in `config.json`, a killed run resumed
/// to the uninterrupted one's parameters, save / load equality, and their evaluation beside the
/// kinematic baselines (CS-LSTM with its six manoeuvre modes, S-LSTM with one).
#[test]
fn learned_baseline_runs_train_resume_and_evaluate() {
    let _one = one_run_at_a_time();
    use rhp_model::kind::ModelKind;
    use rhp_train::inference::Checkpoint;
    use rhp_train::inference::load_any_run;
    use rhp_train::run::init_model;
    use rhp_train::stage::train_run;
    let dir = store();
    for (kind, modes) in [(ModelKind::CsLstm, 6), (ModelKind::SLstm, 1)] {
        let name = kind.name();
        let mut a = args(dir.path(), name);
        a.model = kind;
        a.intentions = None;
        let summary = stage::run(&a).unwrap();
        assert_eq!((summary.steps, summary.epochs), (14, 2), "{name}");
        let run = RunDir::new(dir.path(), name);
        let cfg = run.read_config().unwrap();
        assert_eq!(cfg.kind, kind);
        let text = std::fs::read_to_string(run.config()).unwrap();
        assert!(text.contains(&format!("\"kind\": \"{name}\"")), "{text}");
        assert!(cfg.learned.is_some());
        let log = read_log(&run.log()).unwrap();
        assert_eq!(log.iter().filter(|r| r.kind == "val").count(), 2);
        assert!(log.iter().all(|r| r.terms[1] == 0.0 && r.terms[3] == 0.0));
        assert_eq!(
            log.iter().any(|r| r.terms[4] != 0.0),
            kind == ModelKind::CsLstm,
            "{name}: the manoeuvre cross-entropy"
        );

        // Killed after 11 steps (last checkpoint at step 10), resumed: the uninterrupted run's
        // parameters.
        let device = Device::flex().autodiff();
        let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
        let killed_name = format!("{name}-killed");
        let killed = RunDir::new(dir.path(), &killed_name);
        std::fs::create_dir_all(&killed.root).unwrap();
        std::fs::copy(run.config(), killed.config()).unwrap();
        std::fs::copy(run.intentions(), killed.intentions()).unwrap();
        let intentions = || load_intentions(&run.intentions(), &device).unwrap();
        let stop = TrainOptions {
            max_steps: Some(11),
            progress: rhp_train::training::Progress::Off,
        };
        let devices = std::slice::from_ref(&device);
        let s = train_run(&killed, &cfg, &files, None, intentions(), devices, &stop).unwrap();
        assert_eq!(s.steps, 11);
        let ckpt = killed.latest_checkpoint().unwrap().unwrap();
        let s = train_run(
            &killed,
            &cfg,
            &files,
            Some(&ckpt),
            intentions(),
            devices,
            &TrainOptions::default(),
        )
        .unwrap();
        assert_eq!((s.steps, s.steps_this_call), (14, 4), "{name}");
        let plain = Device::flex();
        let batch = rhp_model::synthetic::batch(5, N, F, 77, &plain);
        let (_, full) = load_any_run(dir.path(), name, Checkpoint::Last, &plain).unwrap();
        let (_, resumed) =
            load_any_run(dir.path(), &killed_name, Checkpoint::Last, &plain).unwrap();
        assert_eq!(resumed.kind(), kind);
        let (p, q) = (full.forward(&batch), resumed.forward(&batch));
        assert_eq!(p.mu.dims(), [5, modes, FUTURE_STEPS, 2]);
        let diff = host((p.mu.clone() - q.mu).abs().max())[0];
        assert!(diff <= 1e-5, "{name}: resumed run differs by {diff} m");

        // Save, load: the same predictions.
        let path = dir.path().join(format!("{name}.bpk"));
        full.clone().save_file(&path).unwrap();
        let loaded = init_model(&cfg, intentions().inner(), &plain)
            .unwrap()
            .try_load_file(&path)
            .unwrap();
        assert_eq!(loaded.kind(), kind);
        let r = loaded.forward(&batch);
        assert_eq!(host(r.mu), host(p.mu));
        assert_eq!(host(r.log_probs), host(p.log_probs));

        // Evaluated like the RHP model: the run's modes and probabilities beside cv.
        let report = rhp_train::eval::stage::run(&rhp_train::eval::stage::EvalOptions {
            store: dir.path().to_path_buf(),
            run: name.to_string(),
            split: "test".into(),
            datasets: None,
            checkpoint: Some(Checkpoint::Best),
            baselines: vec![rhp_train::kinematic::Baseline::ConstantVelocity],
            batch: 4,
            device: "cpu".into(),
            plot_windows: 0,
            plots: false,
            seed: 0,
            wait_for_lock: true,
        })
        .unwrap();
        let methods: std::collections::BTreeSet<&str> =
            report.summary.iter().map(|r| r.method.as_str()).collect();
        assert_eq!(methods, [name, "cv"].into_iter().collect(), "{name}");
        let preds = rhp_schemas::runtime::parquet_io::read_checked(
            &report.dir.join("predictions.parquet"),
            &rhp_schemas::evaluation::predictions(),
        )
        .unwrap();
        let (mut rows, mut prob) = (0usize, 0.0f64);
        for b in &preds {
            let m = b
                .column_by_name("method")
                .unwrap()
                .as_any()
                .downcast_ref::<StringArray>()
                .unwrap();
            let pr = b
                .column_by_name("probability")
                .unwrap()
                .as_any()
                .downcast_ref::<Float64Array>()
                .unwrap();
            for r in 0..b.num_rows() {
                if m.value(r) == name {
                    rows += 1;
                    prob += pr.value(r);
                }
            }
        }
        // 9 test windows (one in ten rows).
        assert_eq!(rows, 9 * modes, "{name}");
        assert!(
            (prob - 9.0).abs() < 1e-4,
            "{name}: probabilities sum to {prob}"
        );
    }
}
