//! End-to-end tests of the clustering stage on small windows files written here.
use rhp_cluster::kmeans::{Engine, KMeansConfig};
use rhp_cluster::stage::intentions_path;
use rhp_cluster::synth::{SynthWindow, future_from, write_windows_file};
use rhp_cluster::{ClusterOptions, run};
use rhp_schemas::enums::{Dataset, Split};
use rhp_schemas::intentions::{intentions, intentions_schema, read_intentions};
use std::path::Path;

/// Four well-separated planted intentions: keep lane at 30 m/s, change left, change right,
/// brake hard (x at 5 s: 150, 150, 150, 100 m; y: 0, 3.5, -3.5, 0).
fn planted() -> Vec<Vec<f32>> {
    vec![
        future_from(30.0, 0.0, 0.0),
        future_from(30.0, 0.0, 3.5),
        future_from(30.0, 0.0, -3.5),
        future_from(30.0, -4.0, 0.0),
    ]
}

/// `count[c]` training windows of planted cluster c with a deterministic jitter of at most
/// 0.1 m (0.05 m/s on velocities), plus val/test windows far away (must be ignored).
fn planted_windows(counts: &[usize]) -> (Vec<SynthWindow>, Vec<Vec<Vec<f32>>>) {
    let centres = planted();
    let mut out = Vec::new();
    let mut members = vec![Vec::new(); centres.len()];
    for (c, &count) in counts.iter().enumerate() {
        for m in 0..count {
            let future: Vec<f32> = centres[c]
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let phase = (m * 31 + i * 17 + c * 7) as f32;
                    let amp = if i % 4 < 2 { 0.1 } else { 0.05 };
                    v + amp * phase.sin()
                })
                .collect();
            members[c].push(future.clone());
            out.push(SynthWindow {
                split: Split::Train,
                future,
            });
        }
    }
    for (i, split) in [Split::Val, Split::Test, Split::Val]
        .into_iter()
        .enumerate()
    {
        out.push(SynthWindow {
            split,
            future: future_from(5.0 + i as f64, 0.0, 20.0),
        });
    }
    (out, members)
}

fn options(store: &Path, k: usize, seed: u64, engine: Engine) -> ClusterOptions {
    ClusterOptions {
        store: store.to_path_buf(),
        datasets: vec![Dataset::HighD],
        split: Split::Train,
        kmeans: KMeansConfig {
            k,
            inits: 4,
            seed,
            engine,
            ..KMeansConfig::default()
        },
        max_windows: 1_000_000,
        name: None,
        export: None,
        wait_for_lock: true,
    }
}

fn write_store(store: &Path, windows: &[SynthWindow]) {
    let dir = store.join("windows").join("highD");
    std::fs::create_dir_all(&dir).unwrap();
    let half = windows.len() / 2;
    write_windows_file(&dir.join("01.parquet"), &windows[..half], 2, 16, None).unwrap();
    write_windows_file(&dir.join("02.parquet"), &windows[half..], 2, 16, None).unwrap();
}

#[test]
fn planted_clusters_are_recovered_exactly_by_both_engines() {
    let counts = [40, 30, 25, 20];
    let (windows, members) = planted_windows(&counts);
    for engine in [Engine::Fast, Engine::Linfa] {
        let dir = tempfile::tempdir().unwrap();
        write_store(dir.path(), &windows);
        let summary = run(&options(dir.path(), 4, 3, engine)).unwrap();
        assert_eq!((summary.done, summary.rows), (1, 4), "{engine:?}");
        let got = read_intentions(&intentions_path(dir.path(), "highD-k4")).unwrap();
        // Sorted by member count: the planted sizes exactly (the val/test windows are ignored).
        assert_eq!(got.members, vec![40, 30, 25, 20], "{engine:?}");
        assert_eq!(got.meta.result.sample_size, 115);
        assert_eq!(got.meta.result.windows_seen, 115);
        for (j, cluster) in members.iter().enumerate() {
            // Independent member means at the horizon ends (steps 5, 10, ..., 25).
            for (h, step) in [5usize, 10, 15, 20, 25].into_iter().enumerate() {
                for f in 0..4 {
                    let mean: f64 = cluster
                        .iter()
                        .map(|m| m[(step - 1) * 4 + f] as f64)
                        .sum::<f64>()
                        / cluster.len() as f64;
                    let v = got.endpoints[j * 20 + h * 4 + f] as f64;
                    assert!(
                        (v - mean).abs() < 1e-4,
                        "{engine:?} intention {j} step {step} feature {f}: {v} vs {mean}"
                    );
                }
            }
            let x5 = got.paths[j * 50 + 48] as f64;
            let mean_x5: f64 =
                cluster.iter().map(|m| m[24 * 4] as f64).sum::<f64>() / cluster.len() as f64;
            assert!((x5 - mean_x5).abs() < 1e-4);
        }
        // The inertia is the sum of squared distances to the member means (converged run;
        // linfa's modified update stops a little short of the means).
        let sse: f64 = members
            .iter()
            .map(|cluster| {
                let n = cluster.len() as f64;
                (0..25)
                    .flat_map(|s| [s * 4, s * 4 + 1])
                    .map(|i| {
                        let mean = cluster.iter().map(|m| m[i] as f64).sum::<f64>() / n;
                        cluster
                            .iter()
                            .map(|m| (m[i] as f64 - mean).powi(2))
                            .sum::<f64>()
                    })
                    .sum::<f64>()
            })
            .sum();
        let inertia = got.meta.result.inertia_m2;
        let tol = if engine == Engine::Fast { 1e-9 } else { 1e-3 };
        assert!(
            inertia >= sse * (1.0 - 1e-12) && inertia - sse <= tol * sse,
            "{engine:?}: {inertia} vs {sse}"
        );
    }
}

#[test]
fn same_seed_same_intentions_and_output_reads_back() {
    let windows = rhp_cluster::synth::highway_windows(600, 11);
    let mut results = Vec::new();
    for _ in 0..2 {
        let dir = tempfile::tempdir().unwrap();
        write_store(dir.path(), &windows);
        run(&options(dir.path(), 8, 42, Engine::Fast)).unwrap();
        let path = intentions_path(dir.path(), "highD-k8");
        // The documented schema: tag, columns, types, tensor shapes.
        let builder = rhp_schemas::runtime::parquet_io::open_checked(&path, &intentions()).unwrap();
        let expected = intentions_schema();
        for f in expected.fields() {
            let got = builder.schema().field_with_name(f.name()).unwrap();
            assert_eq!(got.data_type(), f.data_type(), "{}", f.name());
            for key in [
                rhp_schemas::features::SHAPE_KEY,
                rhp_schemas::features::FEATURES_KEY,
            ] {
                assert_eq!(
                    got.metadata().get(key),
                    f.metadata().get(key),
                    "{} {key}",
                    f.name()
                );
            }
        }
        let got = read_intentions(&path).unwrap();
        assert_eq!(got.len(), 8);
        assert_eq!(got.endpoints.len(), 8 * 20);
        assert_eq!(
            got.members.iter().sum::<i64>() as usize,
            got.meta.result.sample_size
        );
        assert!(got.members.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(got.meta.config["seed"], 42);
        assert_eq!(got.meta.result.k, 8);
        results.push(got);
    }
    assert_eq!(results[0], results[1]);
}

#[test]
fn several_inits_never_worse_than_the_first() {
    // Unstructured data with many local minima.
    let windows = rhp_cluster::synth::highway_windows(800, 5);
    for seed in [1, 2, 3] {
        let mut inertia = Vec::new();
        for inits in [1, 4] {
            let dir = tempfile::tempdir().unwrap();
            write_store(dir.path(), &windows);
            let mut o = options(dir.path(), 12, seed, Engine::Fast);
            o.kmeans.inits = inits;
            run(&o).unwrap();
            let got = read_intentions(&intentions_path(dir.path(), "highD-k12")).unwrap();
            // The sum of the per-intention SSEs (to the member means) never exceeds the inertia
            // (to the centres): the mean minimises the squared distance.
            let sse: f64 = got.sse_m2.iter().sum();
            assert!(sse <= got.meta.result.inertia_m2 * (1.0 + 1e-9));
            inertia.push(got.meta.result.inertia_m2);
        }
        assert!(inertia[1] <= inertia[0], "seed {seed}: {inertia:?}");
    }
}

#[test]
fn unchanged_windows_mean_no_work_and_new_windows_a_new_clustering() {
    let (windows, _) = planted_windows(&[10, 10, 10, 10]);
    let dir = tempfile::tempdir().unwrap();
    write_store(dir.path(), &windows);
    let o = options(dir.path(), 4, 0, Engine::Fast);
    assert_eq!(run(&o).unwrap().done, 1);
    let again = run(&o).unwrap();
    assert_eq!((again.done, again.skipped), (0, 1));
    // Another k is another configuration of another name: computed, the first kept.
    let mut o3 = o.clone();
    o3.kmeans.k = 3;
    assert_eq!(run(&o3).unwrap().done, 1);
    assert!(intentions_path(dir.path(), "highD-k4").exists());
    // New training windows: the clustering is redone and sees them.
    let (more, _) = planted_windows(&[5, 0, 0, 0]);
    let extra: Vec<SynthWindow> = more
        .into_iter()
        .filter(|w| w.split == Split::Train)
        .collect();
    write_windows_file(
        &dir.path().join("windows/highD/03.parquet"),
        &extra,
        2,
        16,
        None,
    )
    .unwrap();
    assert_eq!(run(&o).unwrap().done, 1);
    let got = read_intentions(&intentions_path(dir.path(), "highD-k4")).unwrap();
    assert_eq!(got.meta.result.windows_seen, 45);
    assert_eq!(got.members[0], 15);
}

#[test]
fn sampling_caps_the_windows_clustered() {
    let windows = rhp_cluster::synth::highway_windows(500, 9);
    let train = windows.iter().filter(|w| w.split == Split::Train).count() as u64;
    let dir = tempfile::tempdir().unwrap();
    write_store(dir.path(), &windows);
    let mut o = options(dir.path(), 5, 1, Engine::Fast);
    o.max_windows = 100;
    run(&o).unwrap();
    let got = read_intentions(&intentions_path(dir.path(), "highD-k5")).unwrap();
    assert_eq!(got.meta.result.sample_size, 100);
    assert_eq!(got.meta.result.windows_seen, train);
    assert_eq!(got.members.iter().sum::<i64>(), 100);
}

#[test]
fn bad_input_is_a_clear_error() {
    let (windows, _) = planted_windows(&[3, 3, 0, 0]);
    let dir = tempfile::tempdir().unwrap();
    write_store(dir.path(), &windows);
    // k < 1.
    let e = run(&options(dir.path(), 0, 0, Engine::Fast)).unwrap_err();
    assert!(
        e.is_bad_input() && e.to_string().contains("--k must be at least 1"),
        "{e}"
    );
    // k larger than the windows: reported as a bad-input failure of the unit.
    let s = run(&options(dir.path(), 7, 0, Engine::Fast)).unwrap();
    assert_eq!(s.exit_code(), 2);
    assert!(
        s.failed[0]
            .error
            .contains("k = 7 is larger than the number of `train` windows (6)"),
        "{:?}",
        s.failed
    );
    assert!(!intentions_path(dir.path(), "highD-k7").exists());
    // An empty split.
    let only_val: Vec<SynthWindow> = windows
        .iter()
        .filter(|w| w.split != Split::Train)
        .cloned()
        .collect();
    let empty = tempfile::tempdir().unwrap();
    write_store(empty.path(), &only_val);
    let s = run(&options(empty.path(), 2, 0, Engine::Fast)).unwrap();
    assert_eq!(s.exit_code(), 2);
    assert!(
        s.failed[0].error.contains("no `train` windows"),
        "{:?}",
        s.failed
    );
    // No windows at all.
    let none = tempfile::tempdir().unwrap();
    let e = run(&options(none.path(), 2, 0, Engine::Fast)).unwrap_err();
    assert!(
        e.is_bad_input()
            && e.to_string()
                .contains("windows/highD: no windows of highD (rhp-features --store"),
        "{e}"
    );
    // Windows of another schema version.
    let other = tempfile::tempdir().unwrap();
    let dir2 = other.path().join("windows/highD");
    std::fs::create_dir_all(&dir2).unwrap();
    let s = rhp_schemas::features::windows_schema(2);
    let mut meta = s.metadata().clone();
    meta.insert(
        rhp_schemas::artifact::SCHEMA_KEY.to_string(),
        "windows/99".to_string(),
    );
    let wrong = std::sync::Arc::new(s.as_ref().clone().with_metadata(meta));
    write_windows_file(&dir2.join("01.parquet"), &windows, 2, 16, Some(wrong)).unwrap();
    let s = run(&options(other.path(), 2, 0, Engine::Fast)).unwrap();
    assert_eq!(s.exit_code(), 2);
    assert!(
        s.failed[0]
            .error
            .contains("schema is `windows/99`, expected `windows/1`"),
        "{:?}",
        s.failed
    );
}

#[test]
fn cli_exit_codes_and_json_summary() {
    let (windows, _) = planted_windows(&[6, 6, 6, 6]);
    let dir = tempfile::tempdir().unwrap();
    write_store(dir.path(), &windows);
    let bin = env!("CARGO_BIN_EXE_rhp-cluster");
    let store = dir.path().to_str().unwrap();
    let out = std::process::Command::new(bin)
        .args(["--store", store, "--k", "4", "--json"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        (summary["done"].as_u64(), summary["rows"].as_u64()),
        (Some(1), Some(4))
    );
    let again = std::process::Command::new(bin)
        .args(["--store", store, "--k", "4", "--json"])
        .output()
        .unwrap();
    let summary: serde_json::Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(summary["skipped"].as_u64(), Some(1));
    let bad = std::process::Command::new(bin)
        .args(["--store", store, "--k", "0"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--k must be at least 1"));
    let too_many = std::process::Command::new(bin)
        .args(["--store", store, "--k", "30"])
        .output()
        .unwrap();
    assert_eq!(too_many.status.code(), Some(2));
}
