//! Helpers shared by the fault tests of the workspace (kills, flipped bytes, locks): a tiny
//! generated store, tree copies that keep modification times (so manifests of copies compare
//! byte for byte), and store comparison file for file and row for row.
#![allow(dead_code)]
use arrow::array::RecordBatch;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Every file below `root` by its path relative to `root`, lock files excluded (they hold the
/// pid of their last holder).
pub fn store_files(root: &Path) -> BTreeMap<String, PathBuf> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = fs::read_dir(&dir) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                let file = p.file_name().unwrap().to_string_lossy().into_owned();
                if !file.starts_with(".lock") {
                    out.insert(name, p);
                }
            }
        }
    }
    out
}

/// Copies the tree `from` to `to`, keeping every file's modification time.
pub fn copy_tree(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        let dest = to.join(e.file_name());
        if p.is_dir() {
            copy_tree(&p, &dest);
        } else {
            fs::copy(&p, &dest).unwrap();
            let mtime = fs::metadata(&p).unwrap().modified().unwrap();
            fs::File::options()
                .write(true)
                .open(&dest)
                .unwrap()
                .set_modified(mtime)
                .unwrap();
        }
    }
}

/// Temporary files of interrupted writes below `root`.
pub fn temps(root: &Path) -> Vec<String> {
    store_files(root)
        .into_keys()
        .filter(|k| k.contains(rhp_schemas::runtime::atomic::TEMP_MARKER))
        .collect()
}

/// A Parquet file's rows (all batches concatenated), with the named columns dropped.
pub fn parquet_rows(path: &Path, drop: &[&str]) -> RecordBatch {
    let file = fs::File::open(path).unwrap();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    let schema = builder.schema().clone();
    let batches: Vec<RecordBatch> = builder.build().unwrap().map(|b| b.unwrap()).collect();
    let all = arrow::compute::concat_batches(&schema, &batches).unwrap();
    let keep: Vec<usize> = (0..schema.fields().len())
        .filter(|&i| !drop.contains(&schema.field(i).name().as_str()))
        .collect();
    all.project(&keep).unwrap()
}

/// The Parquet key-value metadata of a file.
pub fn parquet_kv(path: &Path) -> Vec<(String, Option<String>)> {
    let file = fs::File::open(path).unwrap();
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
    builder
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| {
            kv.iter()
                .map(|e| (e.key.clone(), e.value.clone()))
                .collect()
        })
        .unwrap_or_default()
}

/// How two stores are compared, file by file.
pub enum Compare {
    /// Byte for byte.
    Bytes,
    /// Parquet content (schema, key-value metadata and every row) without these columns.
    ParquetWithout(&'static [&'static str]),
    /// A manifest: equal but for the modification times of its inputs (an input written by an
    /// earlier step of the same run, such as the risk file a windows unit reads, has the time
    /// of that run's write).
    Manifest,
    /// Only that the file exists in both.
    Exists,
}

/// A manifest's JSON without the inputs' `mtime_ns`.
pub fn manifest_content(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&fs::read(path).unwrap()).unwrap();
    if let Some(units) = v["units"].as_object_mut() {
        for unit in units.values_mut() {
            if let Some(inputs) = unit["inputs"].as_array_mut() {
                for i in inputs {
                    if let Some(o) = i.as_object_mut() {
                        o.remove("mtime_ns");
                    }
                }
            }
        }
    }
    v
}

/// Asserts that `trial` holds the same files as `reference` (locks aside) and that each is
/// equal as `how` says for its relative path; every Parquet file is also compared row for row.
pub fn assert_same_store(
    reference: &Path,
    trial: &Path,
    context: &str,
    how: &dyn Fn(&str) -> Compare,
) {
    let a = store_files(reference);
    let b = store_files(trial);
    assert_eq!(
        a.keys().collect::<Vec<_>>(),
        b.keys().collect::<Vec<_>>(),
        "{context}: the stores hold different files"
    );
    for (name, pa) in &a {
        let pb = &b[name];
        match how(name) {
            Compare::Bytes => {
                assert!(
                    fs::read(pa).unwrap() == fs::read(pb).unwrap(),
                    "{context}: {name} differs from the uninterrupted run's"
                );
                if name.ends_with(".parquet") {
                    assert_eq!(
                        parquet_rows(pa, &[]),
                        parquet_rows(pb, &[]),
                        "{context}: {name} rows differ"
                    );
                }
            }
            Compare::ParquetWithout(drop) => {
                assert_eq!(
                    parquet_kv(pa),
                    parquet_kv(pb),
                    "{context}: {name} metadata differs"
                );
                let (ra, rb) = (parquet_rows(pa, drop), parquet_rows(pb, drop));
                assert_eq!(ra.num_rows(), rb.num_rows(), "{context}: {name} row count");
                assert_eq!(ra, rb, "{context}: {name} rows differ (beyond {drop:?})");
            }
            Compare::Manifest => assert_eq!(
                manifest_content(pa),
                manifest_content(pb),
                "{context}: {name} differs from the uninterrupted run's"
            ),
            Compare::Exists => {}
        }
    }
}

/// Generates `recordings` highD recordings of `minutes` (seeded) into `raw` and ingests them
/// into `store` (tracks with their manifest).
pub fn highd_store(raw: &Path, store: &Path, recordings: u32, minutes: f64, seed: u64) {
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.to_path_buf(),
        recordings,
        minutes,
        seed,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    let args = rhp_ingest::highd::HighdOptions {
        raw: raw.to_path_buf(),
        recordings: None,
        stage: rhp_ingest::options::IngestOptions::new(store.to_path_buf()),
    };
    let summary = rhp_ingest::highd::run(&args).unwrap();
    assert_eq!(summary.done, recordings as usize);
}

/// The features configuration of the fault tests: highD only, a window every 5 steps.
pub fn features_config(store: &Path) -> rhp_features::stage::FeaturesConfig {
    let mut c = rhp_features::stage::FeaturesConfig::new(store);
    c.datasets = vec![rhp_schemas::enums::Dataset::HighD];
    c.datasets_explicit = true;
    c.stride = 5;
    c
}

/// The clustering options of the fault tests: k = 4 over the highD training windows.
pub fn cluster_options(store: &Path, wait: bool) -> rhp_cluster::stage::ClusterOptions {
    rhp_cluster::stage::ClusterOptions {
        store: store.to_path_buf(),
        datasets: vec![rhp_schemas::enums::Dataset::HighD],
        split: rhp_schemas::enums::Split::Train,
        kmeans: rhp_cluster::kmeans::KMeansConfig {
            k: 4,
            inits: 2,
            seed: 3,
            ..Default::default()
        },
        max_windows: 100_000,
        name: Some("highD-k4".into()),
        export: None,
        wait_for_lock: wait,
    }
}

/// The training arguments of the fault tests: a tiny RHP model (D = 16, 3 modes) on the highD
/// windows of `store` with `intentions`, one thread, 2 epochs at batch 16, no step checkpoints.
pub fn train_args(store: &Path, intentions: &str, run: &str) -> rhp_train::stage::TrainRequest {
    rhp_train::stage::TrainRequest {
        intentions: Some(intentions.into()),
        epochs: Some(2),
        batch: 16,
        lr: 1e-3,
        modes: 3,
        d_model: 16,
        seed: 3,
        shuffle_buffer: 64,
        threads: Some(1),
        ..rhp_train::stage::TrainRequest::new(store, run)
    }
}

/// A relative path under `store`.
pub fn at(store: &Path, rel: &str) -> PathBuf {
    store.join(rel)
}

/// `target/<profile>/<binary>`, beside the running test's `target/<profile>/deps/`
/// (`cargo test --workspace` builds the binaries; after `cargo test -p rhp-tests` alone, build
/// them with `cargo build --workspace --bins`).
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap();
    let path = dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.is_file(),
        "{} is not built: run `cargo build --workspace --bins` (`cargo test --workspace` builds it)",
        path.display()
    );
    path
}

/// Runs the built `program` with `args`: (exit code, stdout, stderr).
pub fn run_binary(program: &str, args: &[&str]) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(binary(program))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs the built `program`, which must succeed; its stderr.
pub fn run_ok(program: &str, args: &[&str]) -> String {
    let (code, _, err) = run_binary(program, args);
    assert_eq!(code, Some(0), "{program} {args:?}: {err}");
    err
}

/// A tiny store made through the binaries as a user types them: one generated highD recording
/// of 1 minute (seed 3) in `raw`, its tracks, windows (stride 5) and intentions `highD-k5`
/// (seed 1) in `store`.
pub fn tiny_store_by_binaries(raw: &Path, store: &Path) {
    let s = |p: &Path| p.to_string_lossy().into_owned();
    run_ok(
        "rhp-ingest",
        &[
            "synth",
            "highd",
            "--out",
            &s(raw),
            "--recordings",
            "1",
            "--minutes",
            "1",
            "--seed",
            "3",
        ],
    );
    run_ok(
        "rhp-ingest",
        &["highd", "--raw", &s(raw), "--store", &s(store)],
    );
    run_ok("rhp-features", &["--store", &s(store), "--stride", "5"]);
    run_ok(
        "rhp-cluster",
        &[
            "--store",
            &s(store),
            "--datasets",
            "highD",
            "--k",
            "5",
            "--seed",
            "1",
        ],
    );
}

/// Trains run `run` on the store of [`tiny_store_by_binaries`] through `rhp-train` (a tiny RHP
/// model: D = 16, 3 modes, one epoch at batch 16, seed 5, one thread; `extra` flags after
/// those) and evaluates it through `rhp-eval` with two plotted windows; rhp-train's stderr.
pub fn train_and_evaluate_by_binaries(store: &Path, run: &str, extra: &[&str]) -> String {
    let store = store.to_string_lossy().into_owned();
    let mut args = vec![
        "--store",
        &store,
        "--run",
        run,
        "--intentions",
        "highD-k5",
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
    ];
    args.extend_from_slice(extra);
    let err = run_ok("rhp-train", &args);
    run_ok(
        "rhp-eval",
        &[
            "--store",
            &store,
            "--run",
            run,
            "--plot-windows",
            "2",
            "--quiet",
        ],
    );
    err
}

/// The evaluation tests' model: intentions `i<k>` clustered from the store's highD training
/// windows (k-means seed 1), then run `r` trained on them for one epoch (batch 32, D = 16,
/// 3 modes, seed 5).
pub fn cluster_and_train_for_eval(store: &Path, k: usize) {
    let name = format!("i{k}");
    rhp_cluster::stage::run(&rhp_cluster::stage::ClusterOptions {
        store: store.to_path_buf(),
        datasets: vec![rhp_schemas::enums::Dataset::HighD],
        split: rhp_schemas::enums::Split::Train,
        kmeans: rhp_cluster::kmeans::KMeansConfig {
            k,
            seed: 1,
            ..Default::default()
        },
        max_windows: 100_000,
        name: Some(name.clone()),
        export: None,
        wait_for_lock: true,
    })
    .unwrap();
    let train = rhp_train::stage::TrainRequest {
        intentions: Some(name),
        epochs: Some(1),
        batch: 32,
        d_model: 16,
        modes: 3,
        seed: 5,
        ..rhp_train::stage::TrainRequest::new(store, "r")
    };
    rhp_train::stage::run(&train).unwrap();
}

/// The repository's root (the folder above `tests/`).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// The folder of the built binaries (`target/<profile>`), each of `needed` checked to be built.
pub fn bin_dir(needed: &[&str]) -> PathBuf {
    let exe = std::env::current_exe().unwrap();
    let dir = exe.parent().and_then(Path::parent).unwrap().to_path_buf();
    for b in needed {
        binary(b);
    }
    dir
}
