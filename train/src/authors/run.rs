//! An imported run of the authors' checkpoints: `store/runs/<run>/` holding `authors.json`
//! (what was imported, with content hashes), the three state-dict files under `checkpoint/`
//! and the template files under `templates/`, copied as they were. The import checks every
//! key and shape first and writes the folder through a temporary sibling renamed into place,
//! so a failed import writes nothing. `rhp-eval` loads the run through the same checks and
//! turns the network's outputs into this project's metres and agent frame.
use super::inputs::{AxisSigns, TrackIndex, TrackSource, WindowInput, window_input};
use super::net::{AuthorsInput, AuthorsNet};
use super::state_dict::{CheckpointFiles, StateDict};
use super::templates::Templates;
use super::{AuthorsDataset, FEATURES, FT, MODES};
use crate::error::{Error, Result};
use burn::prelude::*;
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

/// One window's prediction in this project's conventions: agent frame (origin at the ego's
/// t0 position, x along its t0 heading), metres.
#[derive(Debug, Clone, PartialEq)]
pub struct FramePrediction {
    /// Per mode: 25 positions (m).
    pub mu: Vec<Vec<[f64; 2]>>,
    /// Per mode and step: (sigma_x, sigma_y, rho) of the effective Gaussian (m).
    pub spread: Vec<Vec<[f32; 3]>>,
    /// Mode probabilities.
    pub probability: Vec<f64>,
}

/// Converts one window of the network's output (`traj` `[6, 25, 7]` and `prob` `[6]`,
/// row-major) to the agent frame of heading `heading` (rad, road frame) given the raw-axis
/// signs of its road.
///
/// Positions: their (y, x) feet offsets from the ego's t0 position -> road frame
/// (`X = sx * x`, `Y = sy * y`) -> rotated by `-heading`. The spread is that of the Gaussian
/// their loss trains: the sigma channel is a log-std to it (std = `exp(min(sigma, 5))` feet),
/// rotated with the same map.
pub fn to_agent_frame(
    traj: &[f32],
    prob: &[f32],
    signs: AxisSigns,
    heading: f64,
) -> FramePrediction {
    let (s, c) = heading.sin_cos();
    // M = R(-heading) * diag(sx, sy).
    let m = [[c * signs.sx, s * signs.sy], [-s * signs.sx, c * signs.sy]];
    let mut out = FramePrediction {
        mu: Vec::with_capacity(MODES),
        spread: Vec::with_capacity(MODES),
        probability: prob.iter().map(|p| *p as f64).collect(),
    };
    for k in 0..MODES {
        let mut mu = Vec::with_capacity(FUTURE_STEPS);
        let mut spread = Vec::with_capacity(FUTURE_STEPS);
        for t in 0..FUTURE_STEPS {
            let v = &traj[(k * FUTURE_STEPS + t) * 7..(k * FUTURE_STEPS + t + 1) * 7];
            let (dy, dx) = (v[0] as f64 * FT, v[1] as f64 * FT);
            mu.push([m[0][0] * dx + m[0][1] * dy, m[1][0] * dx + m[1][1] * dy]);
            let std = |sigma: f32| (sigma as f64).min(5.0).exp() * FT;
            let (sy, sx, rho) = (std(v[2]), std(v[3]), v[4] as f64);
            let cov = [[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]];
            // M cov M^T.
            let mc = |i: usize, j: usize| m[i][0] * cov[0][j] + m[i][1] * cov[1][j];
            let r = |i: usize, j: usize| mc(i, 0) * m[j][0] + mc(i, 1) * m[j][1];
            let (a, b, d) = (r(0, 0), r(0, 1), r(1, 1));
            let (sa, sd) = (a.sqrt(), d.sqrt());
            spread.push([sa as f32, sd as f32, (b / (sa * sd)) as f32]);
        }
        out.mu.push(mu);
        out.spread.push(spread);
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;

    /// highD direction 1 (raw x decreasing): a raw offset of -10 ft in x is 3.048 m ahead;
    /// raw +y (down) is to the driver's left there. The spread rotates with it.
    #[test]
    fn agent_frame_of_a_direction_one_window() {
        let mut traj = vec![0f32; MODES * FUTURE_STEPS * 7];
        traj[0] = 2.0; // dy ft
        traj[1] = -10.0; // dx ft
        traj[2] = 0.0; // log-std y: 1 ft
        traj[3] = (2f32).ln(); // log-std x: 2 ft
        traj[4] = 0.25;
        let prob = [1.0 / 6.0; 6];
        let signs = AxisSigns::of(AuthorsDataset::HighD, 1);
        let p = to_agent_frame(&traj, &prob, signs, 0.0);
        assert!((p.mu[0][0][0] - 3.048).abs() < 1e-9);
        assert!((p.mu[0][0][1] - 0.6096).abs() < 1e-9);
        let [sx, sy, rho] = p.spread[0][0];
        assert!((sx as f64 - 2.0 * FT).abs() < 1e-6 && (sy as f64 - FT).abs() < 1e-6);
        // Only x flips on direction 1: the correlation changes sign.
        assert!((rho + 0.25).abs() < 1e-6);
        // A quarter-turn heading swaps the axes.
        let q = to_agent_frame(
            &traj,
            &prob,
            AxisSigns { sx: 1.0, sy: 1.0 },
            std::f64::consts::FRAC_PI_2,
        );
        assert!((q.mu[0][0][0] - 0.6096).abs() < 1e-9 && (q.mu[0][0][1] - 3.048).abs() < 1e-9);
    }
}
