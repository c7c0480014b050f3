//! The keys layout end to end: a store whose windows are `windows_keys` files (`rhp-features
//! --layout keys`, tensors assembled from the risk files when read) clusters, streams, trains
//! and evaluates exactly as the dense store of the same data, value for value.
mod common;

use arrow::array::RecordBatch;
use burn::prelude::*;
use rhp_schemas::enums::WindowsLayout;
use rhp_schemas::store::Store;
use rhp_train::data::{StreamOptions, WindowFiles};
use rhp_windows::assemble::WindowsFile;
use std::path::{Path, PathBuf};

/// Two stores of the same generated highD tracks (2 recordings of 1 minute), their windows
/// written dense in the first and as keys in the second.
fn dense_and_keys(root: &Path) -> (PathBuf, PathBuf) {
    let (raw, dense, keys) = (root.join("raw"), root.join("dense"), root.join("keys"));
    common::highd_store(&raw, &dense, 2, 1.0, 7);
    common::copy_tree(&dense, &keys);
    rhp_features::stage::run(&common::features_config(&dense)).unwrap();
    let mut config = common::features_config(&keys);
    config.layout = Some(WindowsLayout::Keys);
    rhp_features::stage::run(&config).unwrap();
    (dense, keys)
}

fn windows_files(store: &Path) -> Vec<PathBuf> {
    WindowFiles::discover(store, &["highD".to_string()])
        .unwrap()
        .files
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

fn host_bool<const D: usize>(t: Tensor<D, Bool>) -> Vec<bool> {
    t.into_data().try_to_vec::<bool>().unwrap()
}

/// Every batch of one epoch's stream, as host vectors of each tensor.
fn stream(files: &WindowFiles, split: &str, shuffle: bool) -> Vec<Vec<Vec<f32>>> {
    let device = Device::flex();
    let mut s = files.stream(StreamOptions {
        split: split.into(),
        batch: 16,
        shuffle_buffer: 64,
        seed: 11,
        epoch: 1,
        prefetch: 2,
        shuffle,
        keep_last: true,
    });
    let mut out = Vec::new();
    while let Some(b) = s.next_batch(&device).unwrap() {
        let flag = |m: Vec<bool>| m.into_iter().map(f32::from).collect::<Vec<f32>>();
        out.push(vec![
            host(b.hist),
            flag(host_bool(b.hist_valid)),
            host(b.last_state),
            host(b.ego_future),
            host(b.endpoints),
            flag(host_bool(b.endpoints_valid)),
        ]);
    }
    out
}

fn rows(path: &Path, drop: &[&str]) -> RecordBatch {
    common::parquet_rows(path, drop)
}

#[test]
fn a_keys_store_clusters_streams_trains_and_evaluates_as_the_dense_one() {
    let dir = tempfile::tempdir().unwrap();
    let (dense, keys) = dense_and_keys(dir.path());

    // The layouts are what they say, and each file is one row group, so that the shuffled
    // streams' orders agree too (file-major order over one-group files is the dense order).
    let key_files = windows_files(&keys);
    assert_eq!(key_files.len(), 2);
    for (d, k) in windows_files(&dense).iter().zip(&key_files) {
        let (d, k) = (WindowsFile::open(d).unwrap(), WindowsFile::open(k).unwrap());
        assert_eq!(d.layout, WindowsLayout::Dense);
        assert_eq!(k.layout, WindowsLayout::Keys);
        assert_eq!(d.row_group_rows(), k.row_group_rows());
        assert_eq!(k.row_group_rows().len(), 1);
        // Every column of the dense file, read from the keys file through the assembler.
        let names: Vec<&str> = rhp_schemas::features::windows(d.neighbours)
            .columns
            .iter()
            .map(|c| c.name)
            .collect();
        let read = |f: &WindowsFile| -> Vec<RecordBatch> {
            f.read(&names, None, 100, None)
                .unwrap()
                .map(|b| b.unwrap())
                .collect()
        };
        let (a, b) = (read(&d), read(&k));
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.columns(), y.columns(), "{}", k.path.display());
        }
        // Only a split's rows, where asked: the keys file assembles just those.
        let test_rows: usize = k
            .read(&["split", "ego_future"], None, 100, None)
            .unwrap()
            .only_split("test")
            .map(|b| b.unwrap().num_rows())
            .sum();
        let all_test: usize = a
            .iter()
            .map(|b| {
                let s = b.column_by_name("split").unwrap();
                let s = arrow::array::AsArray::as_string::<i32>(s);
                s.iter().filter(|v| *v == Some("test")).count()
            })
            .sum();
        assert_eq!(test_rows, all_test);
    }

    // The loader: every split's stream, in file order and shuffled.
    let (fd, fk) = (
        WindowFiles::discover(&dense, &["highD".to_string()]).unwrap(),
        WindowFiles::discover(&keys, &["highD".to_string()]).unwrap(),
    );
    assert!(fk.has_keys() && !fd.has_keys());
    for split in ["train", "val", "test"] {
        for shuffle in [false, true] {
            let (a, b) = (stream(&fd, split, shuffle), stream(&fk, split, shuffle));
            assert!(!a.is_empty(), "{split}");
            assert_eq!(a, b, "{split}, shuffled {shuffle}");
        }
        assert_eq!(fd.split_rows(split).unwrap(), fk.split_rows(split).unwrap());
    }
    assert_eq!(
        fd.statistics("train", 10_000).unwrap(),
        fk.statistics("train", 10_000).unwrap()
    );

    // Clustering, training and evaluation.
    for store in [&dense, &keys] {
        let s = rhp_cluster::stage::run(&common::cluster_options(store, true)).unwrap();
        assert_eq!(s.exit_code(), 0, "{:?}", s.stage.lines());
        rhp_train::stage::run(&common::train_args(store, "highD-k4", "r")).unwrap();
        rhp_train::eval::stage::run(&rhp_train::eval::stage::EvalOptions::new(store, "r")).unwrap();
    }
    let (sd, sk) = (Store::new(&dense), Store::new(&keys));
    // The intentions record the windows manifest's hash, which differs with the layout.
    assert_eq!(
        rows(&sd.intentions("highD-k4"), &[]).columns(),
        rows(&sk.intentions("highD-k4"), &[]).columns()
    );
    // The same weights from the same batches: the logs agree to the bit (timing aside).
    let log = |store: &Store| rows(&store.run_files("r").log(), &["samples_per_s"]);
    assert_eq!(log(&sd).columns(), log(&sk).columns());
    let evaluated = common::store_files(&sd.eval("r", "test"));
    assert!(evaluated.len() >= 3, "{evaluated:?}");
    for (name, a) in evaluated.iter().filter(|(n, _)| n.ends_with(".parquet")) {
        let b = sk.eval("r", "test").join(name);
        assert_eq!(rows(a, &[]).columns(), rows(&b, &[]).columns(), "{name}");
    }
    // rhp-check knows the layout and checks the assembled windows' invariants.
    let report = rhp_check::check_store(&keys).unwrap();
    assert!(report.is_clean(), "{}", report.text());
    let tags: Vec<Option<String>> = report
        .files
        .iter()
        .filter(|f| f.path.starts_with("windows/") && f.path.ends_with(".parquet"))
        .map(|f| f.artifact.clone())
        .collect();
    assert_eq!(tags, vec![Some("windows_keys/2".to_string()); 2]);
}

#[test]
fn a_keys_file_without_its_risk_file_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (_, keys) = dense_and_keys(dir.path());
    let file = windows_files(&keys).remove(0);
    let risk = Store::new(&keys)
        .root()
        .join("risk/highD")
        .join(file.file_name().unwrap());
    std::fs::remove_file(&risk).unwrap();
    let opened = WindowsFile::open(&file).unwrap();
    let err = match opened.read(&["ego_future"], None, 100, None) {
        Ok(_) => panic!("read a keys file without its risk file"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains(&risk.display().to_string()), "{err}");
    // The key columns alone need no risk file.
    assert!(opened.read(&["split", "t0_frame"], None, 100, None).is_ok());
    // rhp-check says which keys file cannot be assembled (besides the risk file it misses).
    let report = rhp_check::check_store(&keys).unwrap();
    let name = format!(
        "windows/highD/{}",
        file.file_name().unwrap().to_string_lossy()
    );
    let problems = &report
        .files
        .iter()
        .find(|f| f.path == name)
        .unwrap()
        .problems;
    assert!(
        problems.iter().any(|p| p.contains("cannot be assembled")),
        "{problems:?}"
    );
}
