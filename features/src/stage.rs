//! The `rhp-features` stage: `tracks` -> `risk` -> `windows`, one unit per tracks file, each
//! step incremental through its own manifest (`store/risk/_manifest.json` records the tracks
//! file's hash, `store/windows/_manifest.json` the risk file's), so a changed tracks file redoes
//! its risk and windows and changed parameters redo everything.
use crate::perstep::{risk_batch, step_risk};
use crate::{Error, Result};
use arrow::array::{Array, StringArray};
use rhp_schemas::enums::WindowsLayout;
use rhp_schemas::enums::{Dataset, Scenario};
use rhp_schemas::events::events;
use rhp_schemas::features::{PAPER_NEIGHBOURS, Sampling};
use rhp_schemas::features::{risk, windows, windows_keys, windows_keys_schema};
use rhp_schemas::risk::RiskParams;
use rhp_schemas::runtime::parquet_io::{WriteOptions, write_batches};
use rhp_schemas::runtime::stage::{Output, Shard, StageOptions, Summary, Unit, run_units};
use rhp_schemas::store::Store;
use rhp_schemas::table::Table;
use rhp_schemas::tracks::tracks;
use rhp_schemas::windows_config::WindowsConfig;
use rhp_windows::split::scenario_of;
use rhp_windows::windower::{RiskFeatures, WindowConfig, Windower, writer_properties};
use serde::Serialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// A named set of `rhp-features` settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// The project's defaults: 5 Hz anchors, the 8 nearest neighbours within the radius.
    Default,
    /// The authors' sampling: anchors on every frame of raw-rate tracks, up to 30 neighbours
    /// by their slot rule (`docs/sampling.md`).
    Paper,
}

impl std::str::FromStr for Preset {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "default" => Ok(Preset::Default),
            "paper" => Ok(Preset::Paper),
            other => Err(format!(
                "unknown preset `{other}` (expected one of: default, paper)"
            )),
        }
    }
}

/// Configuration of a run.
#[derive(Debug, Clone)]
pub struct FeaturesConfig {
    /// The store root.
    pub store: PathBuf,
    /// Datasets to process.
    pub datasets: Vec<Dataset>,
    /// Whether the datasets were named by the user (then a missing tracks folder is an error).
    pub datasets_explicit: bool,
    /// Neighbour slots N per window (> 0).
    pub neighbours: usize,
    /// Radius (m) of the per-step risk and of the window neighbours (> 0).
    pub radius_m: f64,
    /// A window every `stride` anchors (> 0): 5 Hz steps, or track frames with anchors on
    /// every frame.
    pub stride: usize,
    /// Which frames anchor a window and how the neighbours are chosen (`docs/sampling.md`).
    pub sampling: Sampling,
    /// How windows are stored: every tensor (`dense`) or keys and neighbour ids (`keys`);
    /// `None` chooses by size ([`layout_by_size`]).
    pub layout: Option<WindowsLayout>,
    /// Risk field parameters (validated).
    pub params: RiskParams,
    /// Only this shard's units.
    pub shard: Option<Shard>,
    /// Go on after a failed unit.
    pub keep_going: bool,
}

impl FeaturesConfig {
    /// A configuration with the documented defaults for `store`.
    pub fn new(store: impl Into<PathBuf>) -> Self {
        FeaturesConfig {
            store: store.into(),
            datasets: Dataset::ALL.to_vec(),
            datasets_explicit: false,
            neighbours: 8,
            radius_m: 60.0,
            stride: 1,
            sampling: Sampling::default(),
            layout: None,
            params: RiskParams::default(),
            shard: None,
            keep_going: false,
        }
    }

    /// Applies a preset: [`Preset::Paper`] selects the authors' sampling (anchors on every
    /// frame, their slot neighbours) with N = [`PAPER_NEIGHBOURS`]; [`Preset::Default`] the
    /// project's. Other settings are kept.
    pub fn apply_preset(&mut self, preset: Preset) {
        match preset {
            Preset::Default => {
                self.sampling = Sampling::default();
                self.neighbours = 8;
            }
            Preset::Paper => {
                self.sampling = Sampling::paper();
                self.neighbours = PAPER_NEIGHBOURS;
            }
        }
    }

    /// Checks the values: N > 0, a finite radius > 0, stride > 0, parameters in range.
    pub fn validate(&self) -> Result<()> {
        if self.neighbours == 0 {
            return Err(Error::usage("--neighbours must be at least 1".into()));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return Err(Error::usage(format!(
                "--radius must be a positive number of metres, got {}",
                self.radius_m
            )));
        }
        if self.stride == 0 {
            return Err(Error::usage("--stride must be at least 1".into()));
        }
        Ok(self.params.validate()?)
    }

    fn risk_config_json(&self) -> String {
        serde_json::json!({
            "stage": "risk",
            "params": self.params,
            "radius_m": self.radius_m,
        })
        .to_string()
    }

    fn windows_config_json(&self, layout: WindowsLayout) -> String {
        WindowsConfig::new(
            self.params.clone(),
            self.radius_m,
            self.neighbours,
            self.stride,
            self.sampling,
            layout,
        )
        .to_json()
    }
}

/// Above this estimated size of a dataset's dense windows files the windows are written as keys
/// by default (`--layout` unset): 4 GB, about 5.7 M windows at [`DENSE_BYTES_PER_WINDOW`].
pub const DENSE_LIMIT_BYTES: u64 = 4_000_000_000;

/// Bytes per window of a dense windows file, as measured (`docs/sampling.md`: 705 B at N = 8,
/// 707 B at N = 30 with zstd; empty slots are zeros and compress away): the estimate of
/// [`layout_by_size`].
pub const DENSE_BYTES_PER_WINDOW: u64 = 707;

/// The layout of a dataset's windows when none is asked for: dense, unless its dense files
/// would exceed [`DENSE_LIMIT_BYTES`]; then keys (the tensors are assembled from the risk files
/// when read, as the authors' loader builds them from the tracks). The estimate counts a window
/// per `stride` rows of the dataset's `tracks_files` (their footers' row counts; a risk file
/// has its tracks file's rows): an upper bound, since every sampling anchors at most one window
/// per row (the paper's every raw frame, the default's every 5 Hz step). It reads the tracks,
/// which every shard sees whole, so that the shards of one run choose alike. Full highD at the paper's sampling (25 Hz rows, about 23 M)
/// gives keys; at the default sampling (5 Hz rows) and on the demo's data, dense.
pub fn layout_by_size(tracks_files: &[PathBuf], stride: usize) -> Result<WindowsLayout> {
    let mut rows = 0u64;
    for path in tracks_files {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let reader = parquet::file::reader::SerializedFileReader::new(file).map_err(|source| {
            Error::Store(rhp_schemas::Error::Parquet {
                path: path.clone(),
                source,
            })
        })?;
        rows += parquet::file::reader::FileReader::metadata(&reader)
            .file_metadata()
            .num_rows()
            .max(0) as u64;
    }
    Ok(layout_for(rows / stride.max(1) as u64))
}

/// The layout [`layout_by_size`] gives for an estimate of `windows`.
pub fn layout_for(windows: u64) -> WindowsLayout {
    if windows.saturating_mul(DENSE_BYTES_PER_WINDOW) > DENSE_LIMIT_BYTES {
        WindowsLayout::Keys
    } else {
        WindowsLayout::Dense
    }
}

/// What a run did: one summary per step and dataset.
#[derive(Debug, Clone, Serialize)]
pub struct FeaturesSummary {
    /// The `risk` step, per dataset.
    pub risk: Vec<Summary>,
    /// The `windows` step, per dataset.
    pub windows: Vec<Summary>,
}

impl FeaturesSummary {
    /// Exit code: the worst of every step's.
    pub fn exit_code(&self) -> i32 {
        let codes = self
            .risk
            .iter()
            .chain(&self.windows)
            .map(Summary::exit_code);
        if codes.clone().any(|c| c == 1) {
            1
        } else {
            codes.max().unwrap_or(0)
        }
    }

    /// One line per step and dataset.
    pub fn lines(&self) -> Vec<String> {
        self.risk
            .iter()
            .chain(&self.windows)
            .map(Summary::line)
            .collect()
    }
}

/// The Parquet files directly in `dir` (no hidden or `_` files, no subfolders), sorted.
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))? {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_file()
            && name.ends_with(".parquet")
            && !name.starts_with('.')
            && !name.starts_with('_')
        {
            out.push(path);
        }
    }
    out.sort();
    Ok(out)
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn check_dataset(table: &Table, dataset: Dataset) -> Result<()> {
    if let Some((row, d)) = table
        .dataset
        .iter()
        .enumerate()
        .find(|(_, d)| d.as_str() != dataset.as_str())
    {
        return Err(Error::Input {
            path: table.path.clone(),
            message: format!("row {row}: dataset is `{d}` in the `{dataset}` folder"),
        });
    }
    Ok(())
}

/// The scenario label of each recording of `table` from the `events` table of its file.
fn scenarios_from_events(path: &Path, table: &Table) -> Result<Vec<Scenario>> {
    let batches = rhp_schemas::runtime::parquet_io::read_checked(path, &events())?;
    let mut by_recording: HashMap<String, Scenario> = HashMap::new();
    for b in &batches {
        let strings = |name: &str| -> Result<StringArray> {
            let c = b.column_by_name(name).ok_or_else(|| Error::Input {
                path: path.to_path_buf(),
                message: format!("missing column `{name}`"),
            })?;
            let c = arrow::compute::cast(c, &arrow::datatypes::DataType::Utf8)
                .map_err(|source| Error::arrow(path.display().to_string(), source))?;
            c.as_any()
                .downcast_ref::<StringArray>()
                .cloned()
                .ok_or_else(|| Error::Input {
                    path: path.to_path_buf(),
                    message: format!("column `{name}` is not a string column"),
                })
        };
        let (rec, scen) = (strings("recording")?, strings("scenario")?);
        for r in 0..rec.len() {
            let s: Scenario = scen.value(r).parse().map_err(|e| Error::Input {
                path: path.to_path_buf(),
                message: format!("row {r}: column `scenario`: {e}"),
            })?;
            by_recording.insert(rec.value(r).to_string(), s);
        }
    }
    table
        .recordings
        .iter()
        .map(|r| {
            by_recording.get(r).copied().ok_or_else(|| Error::Input {
                path: path.to_path_buf(),
                message: format!(
                    "event `{r}` of {} is not in the events table",
                    table.path.display()
                ),
            })
        })
        .collect()
}

/// Runs the stage. Bad configuration is an error before anything is read or written.
pub fn run(config: &FeaturesConfig) -> Result<FeaturesSummary> {
    config.validate()?;
    Store::new(&config.store).require()?;
    // Nothing skipped silently: a store without tracks of any dataset (asked for or not) is an
    // error naming the ingest that makes them, not a run that does nothing and succeeds. Not
    // for a shard: shards run side by side on one store, and one whose ingest had no unit may
    // start before any other shard has written tracks (pipelines/cluster/shard.sh).
    let with_tracks = config.datasets.iter().any(|d| {
        let dir = Store::new(&config.store).tracks_dir(d.as_str());
        parquet_files(&dir).is_ok_and(|f| !f.is_empty())
    });
    if !with_tracks && config.shard.is_none() {
        return Err(match config.datasets.as_slice() {
            [d] if config.datasets_explicit => Store::new(&config.store).no_tracks(*d).into(),
            _ => Store::new(&config.store).no_tracks_at_all().into(),
        });
    }
    let mut summary = FeaturesSummary {
        risk: Vec::new(),
        windows: Vec::new(),
    };
    let stage = |name: &str, dataset: Dataset, json: String, tag: String| StageOptions {
        store: config.store.clone(),
        stage: name.to_string(),
        scope: format!("{dataset}/"),
        code_version: format!("rhp-features {} {tag}", env!("CARGO_PKG_VERSION")),
        config_json: json,
        shard: config.shard,
        remove_missing: true,
        keep_going: config.keep_going,
        wait_for_lock: true,
    };
    for &dataset in &config.datasets {
        let store = Store::new(&config.store);
        let tracks_dir = store.tracks_dir(dataset.as_str());
        let tracks_files = if tracks_dir.is_dir() {
            parquet_files(&tracks_dir)?
        } else if config.datasets_explicit && config.shard.is_none() {
            return Err(store.no_tracks(dataset).into());
        } else {
            continue;
        };
        // risk
        let risk_json = config.risk_config_json();
        let units: Vec<Unit> = tracks_files
            .iter()
            .map(|p| Unit {
                name: format!("{dataset}/{}", stem(p)),
                inputs: vec![(p.clone(), format!("tracks/{dataset}/{}.parquet", stem(p)))],
            })
            .collect();
        let risk_dir = store.risk_dir(dataset.as_str());
        let options = stage("risk", dataset, risk_json.clone(), risk().tag());
        let s = run_units(
            &options,
            units.clone(),
            |unit: &Unit| -> Result<Vec<Output>> {
                let input = &unit.inputs[0].0;
                let table = Table::read(input, &tracks())?;
                check_dataset(&table, dataset)?;
                let r = step_risk(&table, &config.params, config.radius_m);
                let batch = risk_batch(&table, &r)?;
                let out = risk_dir.join(format!("{}.parquet", stem(input)));
                let rows = write_batches(
                    &out,
                    &batch.schema(),
                    &[batch],
                    &WriteOptions {
                        config_json: risk_json.clone(),
                        ..WriteOptions::default()
                    },
                )?;
                Ok(vec![Output { path: out, rows }])
            },
        )?;
        summary.risk.push(s);
        // windows, from the risk files of the current tracks files
        let risk_files: Vec<PathBuf> = tracks_files
            .iter()
            .map(|p| store.risk(dataset.as_str(), &stem(p)))
            .filter(|p| p.is_file())
            .collect();
        let layout = match config.layout {
            Some(l) => l,
            None => layout_by_size(&tracks_files, config.stride)?,
        };
        let win_json = config.windows_config_json(layout);
        let win_units: Vec<Unit> = risk_files
            .into_iter()
            .map(|p| {
                let mut inputs = vec![(p.clone(), format!("risk/{dataset}/{}.parquet", stem(&p)))];
                // Only SHRP2 has per-event tables.
                let events = store.events(&stem(&p));
                if dataset == Dataset::Shrp2 && events.is_file() {
                    inputs.push((
                        events,
                        format!("tracks/{dataset}/events/{}.parquet", stem(&p)),
                    ));
                }
                Unit {
                    name: format!("{dataset}/{}", stem(&p)),
                    inputs,
                }
            })
            .collect();
        let win_dir = store.windows_dir(dataset.as_str());
        let options = stage(
            "windows",
            dataset,
            win_json.clone(),
            match layout {
                WindowsLayout::Dense => windows(config.neighbours).tag(),
                WindowsLayout::Keys => windows_keys(config.neighbours).tag(),
            },
        );
        let s = run_units(&options, win_units, |unit: &Unit| -> Result<Vec<Output>> {
            let input = &unit.inputs[0].0;
            let name = stem(input);
            let table = Table::read(input, &risk())?;
            check_dataset(&table, dataset)?;
            let scenario = match unit.inputs.get(1) {
                Some((events, _)) => scenarios_from_events(events, &table)?,
                None => {
                    let s = scenario_of(dataset, &name).ok_or_else(|| Error::Input {
                        path: input.clone(),
                        message: format!(
                            "unknown SHRP2 category `{name}` in the file name (and no events table)"
                        ),
                    })?;
                    vec![s; table.recordings.len()]
                }
            };
            let rf = RiskFeatures::from_table(&table)?;
            let wcfg = WindowConfig {
                neighbours: config.neighbours,
                radius_m: config.radius_m,
                stride: config.stride,
                sampling: config.sampling,
            };
            let windower = Windower::new(&table, &rf, wcfg, dataset, scenario)?;
            let out = win_dir.join(format!("{name}.parquet"));
            let rows = match layout {
                WindowsLayout::Dense => {
                    let props = writer_properties(config.neighbours, &win_json, 1)?;
                    windower.write_file(&out, props, rayon::current_num_threads())?
                }
                WindowsLayout::Keys => write_batches(
                    &out,
                    &windows_keys_schema(config.neighbours),
                    &windower.key_batches()?,
                    &WriteOptions {
                        config_json: win_json.clone(),
                        // The loader's unit, as in a dense file: a row group is assembled whole.
                        row_group_rows: rhp_windows::windower::BATCH_WINDOWS,
                        ..WriteOptions::default()
                    },
                )?,
            };
            Ok(vec![Output { path: out, rows }])
        })?;
        summary.windows.push(s);
    }
    Ok(summary)
}
