//! Loading a trained run (any kind) and predicting with it.
use crate::error::Result;
use crate::run::{
    RunDir, TrainConfig, build_from_config, init_model, load_intentions, load_model_record,
};
use burn::module::Module;
use burn::prelude::*;
use rhp_model::kind::AnyModel;
use rhp_model::{Batch, Prediction, rhp::RhpModel};
use std::path::Path;

/// Predicts a batch without tracking gradients (the model's inference copy).
pub fn predict(model: &RhpModel, batch: &Batch) -> Prediction {
    model.valid().forward(batch)
}

/// Which saved model of a run to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Checkpoint {
    /// The model with the lowest validation loss (`best/model.bpk`).
    Best,
    /// The newest checkpoint (`checkpoints/latest.json`).
    Last,
}

impl Checkpoint {
    /// The names, as `rhp-eval --checkpoint` takes them.
    pub const NAMES: [&str; 2] = ["best", "last"];
}

impl std::str::FromStr for Checkpoint {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "best" => Ok(Checkpoint::Best),
            "last" => Ok(Checkpoint::Last),
            other => Err(format!("checkpoint `{other}`: expected `best` or `last`")),
        }
    }
}

/// Loads an RHP run's configuration and model (for evaluation) on `device` (without
/// autodiff): [`load_any_run`], for a run known to be of the RHP model.
pub fn load_run(
    store: &Path,
    run: &str,
    which: Checkpoint,
    device: &Device,
) -> Result<(TrainConfig, RhpModel)> {
    match load_any_run(store, run, which, device)? {
        (cfg, AnyModel::Rhp(model)) => Ok((cfg, model)),
        (_, other) => Err(crate::Error::Input(format!(
            "run {run} is a {} run, not one of the RHP model",
            other.kind().name()
        ))),
    }
}

/// The model file of a run's saved model `which` (an input error where there is none).
pub fn model_file(dir: &RunDir, which: Checkpoint) -> Result<std::path::PathBuf> {
    use crate::Error;
    let path = match which {
        Checkpoint::Best => dir.best().join("model.bpk"),
        Checkpoint::Last => dir
            .latest_checkpoint()?
            .ok_or_else(|| Error::Input(format!("{}: no checkpoint", dir.root.display())))?
            .join("model.bpk"),
    };
    if !path.exists() {
        return Err(Error::Input(format!(
            "{}: no such model file",
            path.display()
        )));
    }
    Ok(path)
}

/// Loads a run's configuration and saved network of any kind (for evaluation) on `device`.
pub fn load_any_run(
    store: &Path,
    run: &str,
    which: Checkpoint,
    device: &Device,
) -> Result<(TrainConfig, AnyModel)> {
    let dir = RunDir::new(store, run);
    let cfg = dir.read_config()?;
    let intentions = load_intentions(&dir.intentions(), device)?;
    let path = model_file(&dir, which)?;
    // The trainer saves the network itself (not this enum, whose records name the variant).
    let built = build_from_config(&dir.config(), || init_model(&cfg, intentions, device))?;
    let model = match built? {
        AnyModel::Rhp(m) => AnyModel::Rhp(load_model_record(m, &path)?),
        AnyModel::CsLstm(m) => AnyModel::CsLstm(load_model_record(m, &path)?),
        AnyModel::SLstm(m) => AnyModel::SLstm(load_model_record(m, &path)?),
    };
    Ok((cfg, model))
}
