//! The `rhp-cluster` stage: one unit per intentions name, run through the shared incremental
//! runner (`rhp_schemas::runtime::stage::run_units`), chained to the windows through the windows files'
//! content and the windows manifest's hash.
use crate::kmeans::{Clustering, KMeansConfig, kmeans};
use crate::sample::{POSITIONS, ROW, Sample, sample_windows, write_npy};
use crate::{Error, Result};
use arrow::array::{
    ArrayRef, FixedSizeListArray, Float32Array, Float64Array, Int32Array, Int64Array, RecordBatch,
};
use arrow::datatypes::{DataType, Field};
use rhp_schemas::enums::{Dataset, Split};
use rhp_schemas::features::{FUTURE_STEPS, HORIZON_STEPS};
use rhp_schemas::intentions::{
    ENDPOINT_LEN, INTENTIONS_STAGE, INTENTIONS_VERSION, IntentionsMeta, IntentionsResult, PATH_LEN,
    intentions_schema,
};
use rhp_schemas::runtime::manifest::Manifest;
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::runtime::stage::{Output, StageOptions, Summary, Unit, run_units};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Everything a clustering run needs.
#[derive(Debug, Clone)]
pub struct ClusterOptions {
    /// The store root.
    pub store: PathBuf,
    /// Datasets whose windows are clustered together.
    pub datasets: Vec<Dataset>,
    /// The split clustered (METHOD.md: the training split).
    pub split: Split,
    /// k-means settings (k, inits, tolerance, iteration cap, seed, engine).
    pub kmeans: KMeansConfig,
    /// At most this many windows are clustered (a seeded uniform sample beyond it).
    pub max_windows: usize,
    /// Output name (`store/intentions/<name>.parquet`); `None`: `<datasets>-k<k>`.
    pub name: Option<String>,
    /// Also write the clustered vectors (the sample's 50 positions per window) as a `.npy`
    /// file here (benchmarks); only when the clustering runs.
    pub export: Option<PathBuf>,
    /// Wait for another run's lock rather than refuse.
    pub wait_for_lock: bool,
}

/// The configuration that decides redo or skip (stored in the manifest and the file).
#[derive(Debug, Clone, Serialize)]
struct StageConfig<'a> {
    datasets: Vec<&'static str>,
    split: &'static str,
    k: usize,
    seed: u64,
    inits: usize,
    max_windows: usize,
    tolerance: f64,
    max_iterations: usize,
    engine: &'static str,
    windows_hash: &'a str,
}

/// The default name: the datasets joined by `+`, then `-k<k>` (`highD-k100`).
pub fn default_name(datasets: &[Dataset], k: usize) -> String {
    let names: Vec<&str> = datasets.iter().map(|d| d.as_str()).collect();
    format!("{}-k{k}", names.join("+"))
}

/// The output path of intentions `name` in `store`.
pub fn intentions_path(store: &Path, name: &str) -> PathBuf {
    rhp_schemas::store::Store::new(store).intentions(name)
}

/// The windows files of `dataset` in `store`, sorted by name.
pub fn windows_files(store: &Path, dataset: Dataset) -> Result<Vec<PathBuf>> {
    let dir = rhp_schemas::store::Store::new(store).windows_dir(dataset.as_str());
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(rhp_schemas::Error::io(&dir, e).into()),
    };
    let mut files = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| rhp_schemas::Error::io(&dir, e))?.path();
        let is_parquet = path.extension().is_some_and(|x| x == "parquet");
        let hidden = path
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with('.') || n.starts_with('_'));
        if is_parquet && !hidden && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Hash of the windows manifest's units of `datasets` (`Manifest::hash_of("<dataset>/")`,
/// combined); `"none"` when the store has no windows manifest entry for them.
pub fn windows_hash(store: &Path, datasets: &[Dataset]) -> Result<String> {
    let manifest = Manifest::load(&Manifest::path(store, "windows"), "windows")?;
    let prefixes: Vec<String> = datasets.iter().map(|d| format!("{d}/")).collect();
    if !manifest
        .units
        .keys()
        .any(|k| prefixes.iter().any(|p| k.starts_with(p)))
    {
        return Ok("none".into());
    }
    let parts: Vec<String> = prefixes.iter().map(|p| manifest.hash_of(p)).collect();
    Ok(rhp_schemas::runtime::manifest::hash_str(&parts.join(",")))
}

fn check_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && !name.starts_with('.')
        && !name.starts_with('_')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "+-_.".contains(c));
    if ok {
        Ok(())
    } else {
        Err(Error::usage(format!(
            "--name `{name}`: use letters, digits and + - _ . only, not starting with . or _"
        )))
    }
}

/// Runs the stage: skips when the windows and the configuration are unchanged since the
/// intentions were made, otherwise samples, clusters and writes them.
pub fn run(options: &ClusterOptions) -> Result<Summary> {
    let k = &options.kmeans;
    if options.datasets.is_empty() {
        return Err(Error::usage(
            "--datasets must name at least one dataset".into(),
        ));
    }
    if k.k == 0 {
        return Err(Error::usage("--k must be at least 1".into()));
    }
    if k.inits == 0 {
        return Err(Error::usage("--inits must be at least 1".into()));
    }
    if options.max_windows == 0 {
        return Err(Error::usage("--max-windows must be at least 1".into()));
    }
    if k.k > options.max_windows {
        return Err(Error::usage(format!(
            "--k {} is larger than --max-windows {}",
            k.k, options.max_windows
        )));
    }
    let name = options
        .name
        .clone()
        .unwrap_or_else(|| default_name(&options.datasets, k.k));
    check_name(&name)?;
    let store = rhp_schemas::store::Store::new(&options.store);
    store.require()?;
    let mut files = Vec::new();
    for &d in &options.datasets {
        let found = windows_files(&options.store, d)?;
        // Every dataset asked for must have windows: clustering fewer than asked would give
        // intentions named for datasets they do not describe.
        if found.is_empty() {
            return Err(store.no_windows(d.as_str()).into());
        }
        files.extend(found);
    }
    let hash = windows_hash(&options.store, &options.datasets)?;
    let config = StageConfig {
        datasets: options.datasets.iter().map(|d| d.as_str()).collect(),
        split: options.split.as_str(),
        k: k.k,
        seed: k.seed,
        inits: k.inits,
        max_windows: options.max_windows,
        tolerance: k.tolerance,
        max_iterations: k.max_iterations,
        engine: k.engine.as_str(),
        windows_hash: &hash,
    };
    let config_value =
        serde_json::to_value(&config).map_err(|e| Error::usage(format!("configuration: {e}")))?;
    let stage = StageOptions {
        store: options.store.clone(),
        stage: INTENTIONS_STAGE.to_string(),
        scope: name.clone(),
        code_version: format!(
            "rhp-cluster {} intentions/{INTENTIONS_VERSION}",
            env!("CARGO_PKG_VERSION")
        ),
        config_json: config_value.to_string(),
        shard: None,
        remove_missing: false,
        keep_going: false,
        wait_for_lock: options.wait_for_lock,
    };
    let store = &options.store;
    let units = vec![Unit {
        name: name.clone(),
        inputs: files
            .iter()
            .map(|p| {
                let rel = p
                    .strip_prefix(store)
                    .unwrap_or(p)
                    .to_string_lossy()
                    .into_owned();
                (p.clone(), rel)
            })
            .collect(),
    }];
    let summary = run_units(&stage, units, |_unit| -> Result<Vec<Output>> {
        let t0 = Instant::now();
        let sample = sample_windows(&files, options.split, options.max_windows, k.seed)?;
        if sample.is_empty() {
            return Err(Error::Input(format!(
                "no `{}` windows in the {} windows files of {}",
                options.split,
                files.len(),
                config.datasets.join(", ")
            )));
        }
        if k.k > sample.len() {
            return Err(Error::Input(format!(
                "k = {} is larger than the number of `{}` windows ({})",
                k.k,
                options.split,
                sample.len()
            )));
        }
        let t_sample = t0.elapsed().as_secs_f64();
        let positions = sample.positions();
        if let Some(path) = &options.export {
            write_npy(path, &positions, POSITIONS)?;
        }
        let t1 = Instant::now();
        let clustering = kmeans(&positions, POSITIONS, k)?;
        let t_kmeans = t1.elapsed().as_secs_f64();
        drop(positions);
        let result = IntentionsResult {
            k: k.k,
            seed: k.seed,
            inertia_m2: clustering.inertia,
            sample_size: sample.len(),
            windows_seen: sample.seen,
            iterations: clustering.iterations,
            best_init: clustering.best_init,
            windows_hash: hash.clone(),
        };
        let batch = intentions_batch(&sample, &clustering)?;
        let meta = IntentionsMeta {
            config: config_value.clone(),
            result,
        };
        let meta_json =
            serde_json::to_string(&meta).map_err(|e| Error::usage(format!("metadata: {e}")))?;
        let path = intentions_path(store, &name);
        let rows = write_batches(
            &path,
            &intentions_schema(),
            &[batch],
            &WriteOptions {
                config_json: meta_json,
                ..WriteOptions::default()
            },
        )?;
        eprintln!(
            "rhp-cluster: {name}: sampled {} of {} `{}` windows in {t_sample:.2} s; k-means ({}, k {}, {} inits) in {t_kmeans:.2} s, {} iterations (init {}); inertia {:.6e} m^2 ({:.4} m^2 per window)",
            meta.result.sample_size,
            meta.result.windows_seen,
            options.split,
            k.engine.as_str(),
            k.k,
            k.inits,
            clustering.iterations,
            clustering.best_init,
            clustering.inertia,
            clustering.inertia / sample.len() as f64
        );
        Ok(vec![Output { path, rows }])
    })?;
    Ok(summary)
}

/// One row per intention: member means of the stored window values, sorted by member count
/// (largest first; ties by the mean position at 5 s).
pub fn intentions_batch(sample: &Sample, clustering: &Clustering) -> Result<RecordBatch> {
    let k = clustering.counts.len();
    let mut sums = vec![0.0f64; k * ROW];
    for (row, &l) in sample.rows.chunks_exact(ROW).zip(&clustering.labels) {
        for (a, &v) in sums[l as usize * ROW..(l as usize + 1) * ROW]
            .iter_mut()
            .zip(row)
        {
            *a += v as f64;
        }
    }
    let empty = clustering.counts.iter().filter(|&&c| c == 0).count();
    if empty > 0 {
        return Err(Error::Input(format!(
            "k-means left {empty} of the {k} intentions without members (fewer distinct futures than k?): lower --k"
        )));
    }
    let means: Vec<f64> = sums
        .chunks_exact(ROW)
        .zip(&clustering.counts)
        .flat_map(|(s, &c)| s.iter().map(move |v| v / c as f64).collect::<Vec<_>>())
        .collect();
    let mut sse = vec![0.0f64; k];
    for (row, &l) in sample.rows.chunks_exact(ROW).zip(&clustering.labels) {
        let m = &means[l as usize * ROW..l as usize * ROW + POSITIONS];
        sse[l as usize] += row[..POSITIONS]
            .iter()
            .zip(m)
            .map(|(&x, &c)| (x as f64 - c).powi(2))
            .sum::<f64>();
    }
    let last = 2 * (FUTURE_STEPS - 1);
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| {
        clustering.counts[b]
            .cmp(&clustering.counts[a])
            .then(means[a * ROW + last].total_cmp(&means[b * ROW + last]))
            .then(means[a * ROW + last + 1].total_cmp(&means[b * ROW + last + 1]))
    });
    let n = sample.len() as f64;
    let mut endpoints = Vec::with_capacity(k * ENDPOINT_LEN);
    let mut paths = Vec::with_capacity(k * PATH_LEN);
    for &j in &order {
        let m = &means[j * ROW..(j + 1) * ROW];
        for (h, &step) in HORIZON_STEPS.iter().enumerate() {
            let s = step - 1;
            endpoints.extend(
                [
                    m[2 * s],
                    m[2 * s + 1],
                    m[POSITIONS + 2 * h],
                    m[POSITIONS + 2 * h + 1],
                ]
                .map(|v| v as f32),
            );
        }
        paths.extend(m[..POSITIONS].iter().map(|&v| v as f32));
    }
    let schema = intentions_schema();
    let fsl = |values: Vec<f32>, len: usize| -> Result<ArrayRef> {
        let item = Arc::new(Field::new("item", DataType::Float32, false));
        let list = FixedSizeListArray::try_new(
            item,
            len as i32,
            Arc::new(Float32Array::from(values)),
            None,
        )
        .map_err(|source| arrow_err("intentions", source))?;
        Ok(Arc::new(list))
    };
    let columns: Vec<ArrayRef> = vec![
        Arc::new(Int32Array::from_iter_values(0..k as i32)),
        Arc::new(Int64Array::from_iter_values(
            order.iter().map(|&j| clustering.counts[j] as i64),
        )),
        Arc::new(Float64Array::from_iter_values(
            order.iter().map(|&j| clustering.counts[j] as f64 / n),
        )),
        Arc::new(Float64Array::from_iter_values(
            order.iter().map(|&j| sse[j]),
        )),
        fsl(endpoints, ENDPOINT_LEN)?,
        fsl(paths, PATH_LEN)?,
    ];
    RecordBatch::try_new(schema, columns).map_err(|source| arrow_err("intentions", source))
}

fn arrow_err(context: &str, source: arrow::error::ArrowError) -> Error {
    Error::arrow(context.to_string(), source)
}
