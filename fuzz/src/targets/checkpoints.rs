//! The checkpoint readers on a training run of which one file is mutated: rhp-eval's loading
//! of a run (`load_any_run`: `config.json`, `intentions.json`, `checkpoints/latest.json` and
//! the model, for the best and the last checkpoint) and rhp-train's resume
//! (`load_checkpoint`: model, optimiser and `state.json`). Binary files get byte and block
//! mutations, JSON files structure-aware ones ([`mutate_json`]).
use super::{put, read};
use crate::mutate::{corrupt_binary, mutate_json};
use crate::{Outcome, Target, Verdict};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rhp_train::inference::Checkpoint;
use rhp_train::inference::load_any_run;
use rhp_train::run::{RunDir, load_checkpoint, load_intentions};
use rhp_train::stage::TrainRequest;
use std::path::{Path, PathBuf};

/// The checkpoints target.
pub struct CheckpointsTarget {
    /// Every file of the run folder: path relative to the store, bytes.
    files: Vec<(PathBuf, Vec<u8>)>,
}

fn walk(root: &Path, dir: &Path, out: &mut Vec<(PathBuf, Vec<u8>)>) -> Result<(), String> {
    let entries = std::fs::read_dir(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let mut paths: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    paths.sort();
    for p in paths {
        if p.is_dir() {
            walk(root, &p, out)?;
        } else {
            let rel = p
                .strip_prefix(root)
                .map_err(|e| e.to_string())?
                .to_path_buf();
            out.push((rel, read(&p)?));
        }
    }
    Ok(())
}

impl CheckpointsTarget {
    /// Trains a tiny run (d_model 16, one epoch over 40 generated windows) under `setup`.
    pub fn new(setup: &Path) -> Result<Self, String> {
        let store = setup.join("store");
        let windows = store.join("windows/highD/01.parquet");
        rhp_train::synthetic::write_windows(&windows, 40, 4, 1, 16).map_err(|e| e.to_string())?;
        rhp_train::synthetic::write_intentions(&store.join("intentions/highD-k6.parquet"), 6)
            .map_err(|e| e.to_string())?;
        let args = TrainRequest {
            intentions: Some("highD-k6".into()),
            epochs: Some(1),
            batch: 8,
            modes: 3,
            d_model: 16,
            seed: 3,
            checkpoint_every: 2,
            shuffle_buffer: 16,
            threads: Some(1),
            ..TrainRequest::new(&store, "r")
        };
        rhp_train::stage::run(&args).map_err(|e| e.to_string())?;
        let mut files = Vec::new();
        walk(&store, &store.join("runs/r"), &mut files)?;
        // The training log is not read by either loader.
        files.retain(|(p, _)| p.extension().is_none_or(|e| e != "parquet"));
        if !files.iter().any(|(p, _)| p.ends_with("model.bpk")) {
            return Err("setup run wrote no model.bpk".into());
        }
        Ok(CheckpointsTarget { files })
    }
}

/// Both loaders on the run `r` of `store`.
fn load(store: &Path) -> Result<(), String> {
    // On the plain device: on the autodiff device every loaded model's parameters stay in its
    // graph when no backward pass follows (measured: about 200 KB a case, which ran the 24 GB
    // machine out of memory at about 80,000 cases; on the plain device the driver stays at
    // 40 MB). The loaders' checks are the same on either device.
    let plain = burn::prelude::Device::flex();
    for which in [Checkpoint::Best, Checkpoint::Last] {
        load_any_run(store, "r", which, &plain).map_err(|e| e.to_string())?;
    }
    let run = RunDir::new(store, "r");
    let cfg = run.read_config().map_err(|e| e.to_string())?;
    let intentions = load_intentions(&run.intentions(), &plain).map_err(|e| e.to_string())?;
    let latest = run
        .latest_checkpoint()
        .map_err(|e| e.to_string())?
        .ok_or_else(|| format!("{}: no checkpoint", run.root.display()))?;
    load_checkpoint(&latest, &cfg, intentions, &plain).map_err(|e| e.to_string())?;
    Ok(())
}

impl Target for CheckpointsTarget {
    fn name(&self) -> &'static str {
        "checkpoints"
    }

    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
        let store = dir.join("store");
        let k = rng.random_range(0..self.files.len());
        for (i, (rel, bytes)) in self.files.iter().enumerate() {
            let path = store.join(rel);
            if i != k {
                put(&path, bytes);
            } else if rel.extension().is_some_and(|e| e == "json") {
                put(&path, &mutate_json(rng, bytes));
            } else {
                put(&path, &corrupt_binary(rng, bytes));
            }
        }
        Outcome {
            what: format!("{} mutated", self.files[k].0.display()),
            inputs: self.files.iter().map(|(rel, _)| store.join(rel)).collect(),
            verdict: match load(&store) {
                Ok(()) => Verdict::Accepted,
                Err(m) => Verdict::Rejected(m),
            },
        }
    }
}
