//! An imported run of the authors' checkpoints: `store/runs/<run>/` holding `authors.json`
//! (what was imported, with content hashes), the three state-dict files under `checkpoint/`
//! and the template files under `templates/`, copied as they were. The import checks every
//! key and shape first and writes the folder through a temporary sibling renamed into place,
//! so a failed import writes nothing. `rhp-eval` loads the run through the same checks and
//! turns the network's outputs into this project's metres and agent frame.
use crate::error::{Error, Result};
use burn::prelude::*;
use rhp_model::authors::frame::{FramePrediction, to_agent_frame};
use rhp_model::authors::inputs::{TrackIndex, TrackSource, WindowInput, window_input};
use rhp_model::authors::net::{AuthorsInput, AuthorsNet};
use rhp_model::authors::state_dict::{CheckpointFiles, StateDict};
use rhp_model::authors::templates::Templates;
use rhp_model::authors::{AuthorsDataset, FEATURES, MODES};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The run file that marks an imported authors' run.
pub const RUN_FILE: &str = "authors.json";

/// `store/runs/<run>/authors.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuthorsRunInfo {
    /// The network's configuration.
    pub dataset: AuthorsDataset,
    /// Datasets of the store whose windows `rhp-eval` scores by default.
    pub datasets: Vec<String>,
    /// Epoch of the imported files (`epoch<N>_*.tar`).
    pub epoch: usize,
    /// Intentions per template set.
    pub intentions: usize,
    /// The imported files: name in the run folder, bytes, blake3 hash.
    pub files: Vec<ImportedFile>,
}

/// One imported file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImportedFile {
    /// Path inside the run folder.
    pub name: String,
    /// Size in bytes.
    pub bytes: u64,
    /// blake3 of the content, hex.
    pub blake3: String,
}

/// Options of `rhp-train import-authors`.
#[derive(Debug, Clone)]
pub struct ImportOptions {
    /// The store root.
    pub store: PathBuf,
    /// highD or SHRP2.
    pub dataset: AuthorsDataset,
    /// Folder of `epoch<N>_{gda,f,g}.tar` (the authors' `checkpoint/<dataset>/`).
    pub checkpoints: PathBuf,
    /// Folder of the template files (the authors' `data/<dataset>/`).
    pub templates: PathBuf,
    /// Run name (`store/runs/<RUN>/`).
    pub run: String,
    /// Epoch of the files.
    pub epoch: usize,
}

impl ImportOptions {
    /// The `dataset` network's files (`epoch12_*.tar` in `checkpoints`, the templates in
    /// `templates`) as run `authors-highd` / `authors-shrp2` of `store`.
    pub fn new(
        store: impl Into<PathBuf>,
        dataset: AuthorsDataset,
        checkpoints: impl Into<PathBuf>,
        templates: impl Into<PathBuf>,
    ) -> Self {
        ImportOptions {
            store: store.into(),
            dataset,
            checkpoints: checkpoints.into(),
            templates: templates.into(),
            run: dataset.method().to_string(),
            epoch: 12,
        }
    }
}

/// `store/runs/<run>`.
pub fn run_root(store: &Path, run: &str) -> PathBuf {
    rhp_schemas::store::Store::new(store).run(run)
}

/// Whether `root` is an imported authors' run.
pub fn is_authors_run(root: &Path) -> bool {
    root.join(RUN_FILE).is_file()
}

/// Reads the network of checkpoint files and templates, checking every key and shape.
pub fn load_network(
    dataset: AuthorsDataset,
    files: &CheckpointFiles,
    templates_dir: &Path,
    device: &Device,
) -> Result<AuthorsNet> {
    let [e, f, g] = files.all().map(StateDict::read);
    let templates = Templates::read(dataset, templates_dir)?;
    AuthorsNet::from_state_dicts(dataset, e?, f?, g?, &templates, device)
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> Error + '_ {
    move |source| Error::io(path.to_path_buf(), source)
}

/// Imports the authors' files as run `options.run`: everything is checked before anything
/// is written, and the folder appears whole or not at all.
pub fn import(options: &ImportOptions) -> Result<AuthorsRunInfo> {
    let root = run_root(&options.store, &options.run);
    if root.exists() {
        return Err(Error::Input(format!(
            "{}: the run exists; choose another --run",
            root.display()
        )));
    }
    let ds = options.dataset;
    let files = CheckpointFiles::in_dir(&options.checkpoints, options.epoch);
    let device = Device::flex();
    let net = load_network(ds, &files, &options.templates, &device)?;
    let runs = rhp_schemas::store::Store::new(&options.store).runs_dir();
    std::fs::create_dir_all(&runs).map_err(io(&runs))?;
    let tmp = runs.join(format!(".{}.import-{}", options.run, std::process::id()));
    let result = (|| -> Result<AuthorsRunInfo> {
        let mut imported = Vec::new();
        let mut copy = |src: &Path, name: String| -> Result<()> {
            let dst = tmp.join(&name);
            if let Some(parent) = dst.parent() {
                std::fs::create_dir_all(parent).map_err(io(parent))?;
            }
            let bytes = std::fs::read(src).map_err(io(src))?;
            std::fs::write(&dst, &bytes).map_err(io(&dst))?;
            imported.push(ImportedFile {
                name,
                bytes: bytes.len() as u64,
                blake3: blake3::hash(&bytes).to_hex().to_string(),
            });
            Ok(())
        };
        for src in files.all() {
            let name = src.file_name().unwrap_or_default().to_string_lossy();
            copy(src, format!("checkpoint/{name}"))?;
        }
        for f in ds.template_files() {
            copy(&options.templates.join(f), format!("templates/{f}"))?;
        }
        let info = AuthorsRunInfo {
            dataset: ds,
            datasets: vec![ds.name().to_string()],
            epoch: options.epoch,
            intentions: net.intentions(),
            files: imported,
        };
        let json = serde_json::to_vec_pretty(&info).map_err(|e| Error::Internal(e.to_string()))?;
        let p = tmp.join(RUN_FILE);
        std::fs::write(&p, json).map_err(io(&p))?;
        Ok(info)
    })();
    match result {
        Ok(info) => {
            std::fs::rename(&tmp, &root).map_err(io(&root))?;
            Ok(info)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            Err(e)
        }
    }
}

/// Reads `authors.json` of an imported run.
pub fn read_info(root: &Path) -> Result<AuthorsRunInfo> {
    let p = root.join(RUN_FILE);
    let text = std::fs::read_to_string(&p).map_err(io(&p))?;
    serde_json::from_str(&text).map_err(|e| Error::Input(format!("{}: {e}", p.display())))
}

/// Reads an imported run: its record and its network (checked again on load).
pub fn load_run(root: &Path, device: &Device) -> Result<(AuthorsRunInfo, AuthorsNet)> {
    let info = read_info(root)?;
    let files = CheckpointFiles::in_dir(&root.join("checkpoint"), info.epoch);
    let net = load_network(info.dataset, &files, &root.join("templates"), device)?;
    Ok((info, net))
}

/// The files of a run that decide whether `rhp-eval` must redo its evaluation.
pub fn run_inputs(root: &Path) -> Result<Vec<PathBuf>> {
    let info = read_info(root)?;
    Ok(std::iter::once(root.join(RUN_FILE))
        .chain(info.files.iter().map(|f| root.join(&f.name)))
        .collect())
}

/// Predicts windows of the store with an imported network: their inputs from `tracks`
/// (one file and one recording's index kept at a time), one forward pass per batch.
pub struct AuthorsPredictor {
    net: AuthorsNet,
    dataset: AuthorsDataset,
    device: Device,
    tracks: TrackSource,
}

/// The key of a window to predict: where it is anchored and its agent frame.
#[derive(Debug, Clone)]
pub struct WindowAnchor {
    /// Store dataset (`highD`, `SHRP2`).
    pub dataset: String,
    /// Recording id.
    pub recording: String,
    /// Ego agent id.
    pub ego_id: i64,
    /// t0 frame (the source's frame numbers).
    pub t0_frame: i64,
    /// The window's heading (rad, road frame).
    pub heading: f64,
}

impl AuthorsPredictor {
    /// A predictor of `net` over the store's tracks (inference without autodiff).
    pub fn new(net: AuthorsNet, store: &Path, device: Device) -> Self {
        let dataset = net.dataset();
        Self {
            net,
            dataset,
            device,
            tracks: TrackSource::new(store),
        }
    }

    fn index(&mut self, dataset: &str, recording: &str) -> Result<&TrackIndex> {
        self.tracks.index(dataset, recording)
    }

    /// The inputs of one window (`None`: the ego lacks its history in the tracks).
    pub fn input(&mut self, w: &WindowAnchor) -> Result<Option<WindowInput>> {
        let ds = self.dataset;
        let idx = self.index(&w.dataset, &w.recording)?;
        window_input(ds, idx, w.ego_id, w.t0_frame)
    }

    /// Predictions of `windows`, in order (`None` where the inputs cannot be built).
    pub fn predict(&mut self, windows: &[WindowAnchor]) -> Result<Vec<Option<FramePrediction>>> {
        let mut inputs = Vec::with_capacity(windows.len());
        for w in windows {
            inputs.push(self.input(w)?);
        }
        let filled: Vec<(usize, &WindowInput)> = inputs
            .iter()
            .enumerate()
            .filter_map(|(i, x)| x.as_ref().map(|x| (i, x)))
            .collect();
        let mut out = vec![None; windows.len()];
        if filled.is_empty() {
            return Ok(out);
        }
        let (traj, prob) = self.forward(&filled.iter().map(|(_, x)| *x).collect::<Vec<_>>())?;
        for (b, (i, x)) in filled.iter().enumerate() {
            let per = MODES * FUTURE_STEPS * 7;
            out[*i] = Some(to_agent_frame(
                &traj[b * per..(b + 1) * per],
                &prob[b * MODES..(b + 1) * MODES],
                x.signs,
                windows[*i].heading,
            ));
        }
        Ok(out)
    }

    /// One forward pass: row-major `[B, 6, 25, 7]` trajectories and `[B, 6]` probabilities.
    pub fn forward(&self, inputs: &[&WindowInput]) -> Result<(Vec<f32>, Vec<f32>)> {
        let n = self.dataset.agents();
        let b = inputs.len();
        let grid: Vec<f32> = inputs.iter().flat_map(|x| x.grid.iter().copied()).collect();
        let adj: Vec<f32> = inputs.iter().flat_map(|x| x.adj.iter().copied()).collect();
        let dir: Vec<i64> = inputs.iter().map(|x| x.direction).collect();
        let dev = &self.device;
        let input = AuthorsInput {
            grid: Tensor::from_data(TensorData::new(grid, [b, n, HISTORY_STEPS, FEATURES]), dev),
            adj: Tensor::from_data(TensorData::new(adj, [b, n]), dev),
            direction: Tensor::from_data(TensorData::new(dir, [b]), dev),
        };
        let out = self.net.forward(&input);
        let host = |t: Tensor<4>| t.into_data().try_to_vec::<f32>();
        let traj = host(out.trajectory).map_err(|e| Error::Internal(format!("{e:?}")))?;
        let prob = out
            .probability
            .into_data()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Internal(format!("{e:?}")))?;
        Ok((traj, prob))
    }
}
