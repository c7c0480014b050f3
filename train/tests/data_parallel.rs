//! Data-parallel training (`--devices`) through the same code path a machine with several
//! GPUs takes (the batch split into shards, one replica per device on its own thread, Burn's
//! multi-device optimiser step), on two Flex devices: Flex has a single device, so both
//! replicas run on it, which checks the arithmetic (the shards' weighted gradients give the
//! single-device step) and the seed and resume semantics, but not transfers between devices.
use burn::module::Module;
use burn::prelude::*;
use rhp_schemas::features::STEP_FEATURES;
use rhp_schemas::runtime::stage::UnitError;
use rhp_train::data::WindowFiles;
use rhp_train::run::{RunDir, TrainConfig, load_checkpoint, load_intentions, read_log};
use rhp_train::stage::{self, TrainRequest, fresh};
use rhp_train::synthetic;
use rhp_train::training::{TrainOptions, train_on};

const N: usize = 4;

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

fn store() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let w = dir.path().join("windows").join("highD");
    std::fs::create_dir_all(&w).unwrap();
    synthetic::write_windows(&w.join("01.parquet"), 50, N, 1, 16).unwrap();
    synthetic::write_windows(&w.join("02.parquet"), 40, N, 2, 16).unwrap();
    synthetic::write_intentions(&dir.path().join("intentions").join("k6.parquet"), 6).unwrap();
    dir
}

fn args(store: &std::path::Path, run: &str, devices: Option<&[&str]>) -> TrainRequest {
    TrainRequest {
        intentions: Some("k6".into()),
        epochs: Some(2),
        batch: 9,
        lr: 1e-3,
        modes: 3,
        d_model: 16,
        seed: 3,
        checkpoint_every: 3,
        shuffle_buffer: 20,
        devices: devices.map(|d| d.iter().map(|s| s.to_string()).collect()),
        ..TrainRequest::new(store, run)
    }
}

fn max_rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-12)
}

#[test]
fn two_devices_train_as_one_and_resume_on_any_number() {
    let dir = store();
    let one = stage::run(&args(dir.path(), "one", None)).unwrap();
    // Batches of 9 split 5 + 4 (and 3 + 3 + 3): shards of unequal size, so that the weights
    // of the shards' losses matter.
    let two = stage::run(&args(dir.path(), "two", Some(&["cpu", "cpu"]))).unwrap();
    let three = stage::run(&args(dir.path(), "three", Some(&["cpu", "cpu:0", "flex"]))).unwrap();
    // 63 train windows, batches of 9: 7 steps per epoch.
    assert_eq!((one.steps, two.steps, three.steps), (14, 14, 14));
    let log = |run: &str| read_log(&RunDir::new(dir.path(), run).log()).unwrap();
    let (l1, l2, l3) = (log("one"), log("two"), log("three"));
    assert_eq!(l1.len(), l2.len());
    let mut worst = 0f64;
    for ((a, b), c) in l1.iter().zip(&l2).zip(&l3) {
        assert_eq!((a.kind, a.step), (b.kind, b.step));
        for k in 0..5 {
            worst = worst.max(max_rel(a.terms[k], b.terms[k]));
            worst = worst.max(max_rel(a.terms[k], c.terms[k]));
        }
    }
    eprintln!("data-parallel vs one device: largest relative loss-term difference {worst:e}");
    assert!(worst < 1e-4, "the data-parallel losses differ by {worst:e}");

    // A data-parallel run killed after 10 steps (last checkpoint at step 10: epoch 1, batch 3)
    // and resumed on one device ends where the uninterrupted data-parallel run ended.
    let run = RunDir::new(dir.path(), "two");
    let cfg = TrainConfig::load(run.config()).unwrap();
    let device = Device::flex().autodiff();
    let devices = [device.clone(), device.clone()];
    let files = WindowFiles::discover(dir.path(), &["highD".into()]).unwrap();
    let intentions = load_intentions(&run.intentions(), &device).unwrap();
    let killed = RunDir::new(dir.path(), "killed");
    std::fs::create_dir_all(&killed.root).unwrap();
    let stop = TrainOptions {
        max_steps: Some(10),
        progress: rhp_train::training::Progress::Off,
    };
    let iv = host(intentions.clone());
    train_on(
        &killed,
        &cfg,
        &files,
        fresh(&cfg, &iv, &device),
        &devices,
        &stop,
    )
    .unwrap();
    let ckpt = killed.latest_checkpoint().unwrap().unwrap();
    let start = load_checkpoint(&ckpt, &cfg, intentions.clone(), &device).unwrap();
    assert_eq!(
        (start.2.step, start.2.epoch, start.2.batch_in_epoch),
        (10, 1, 3)
    );
    let (resumed, s) = train_on(
        &killed,
        &cfg,
        &files,
        start,
        std::slice::from_ref(&device),
        &TrainOptions::default(),
    )
    .unwrap();
    assert_eq!((s.steps, s.steps_this_call), (14, 4));
    let full = load_checkpoint(
        &run.latest_checkpoint().unwrap().unwrap(),
        &cfg,
        intentions.clone(),
        &device,
    )
    .unwrap()
    .0;
    let batch = rhp_model::synthetic::batch(5, N, STEP_FEATURES.len(), 77, &Device::flex());
    let diff = host(
        (full.valid().forward(&batch).mu - resumed.valid().forward(&batch).mu)
            .abs()
            .max(),
    )[0];
    eprintln!("resumed on one device vs uninterrupted on two: max mu difference {diff} m");
    assert!(diff <= 1e-4, "the resumed run differs by {diff} m");
}

#[test]
fn device_lists_are_checked() {
    let dir = store();
    for bad in [&["cpu", "tpu"][..], &["cpu:x"], &["cpu:1"]] {
        let e = stage::run(&args(dir.path(), "bad", Some(bad))).unwrap_err();
        assert_eq!(e.exit_code(), 2, "{bad:?}: {e}");
    }
}
