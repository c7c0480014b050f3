//! Predicting with a trained model, and the displacement metrics used by validation.
use crate::model::{Batch, Prediction, RhpModel};
use burn::module::Module;
use burn::prelude::*;

/// minADE over the full 5 s and minFDE at 5 s of a prediction (mean over samples, metres).
pub fn min_ade_fde(pred: &Prediction, ego_future: &Tensor<3>) -> (f64, f64) {
    min_ade_fde_of(&pred.mu, ego_future)
}

/// minADE over 5 s and minFDE at 5 s of position means `mu` [B, c, 25, 2] (m, agent frame)
/// against the ego future [B, 25, >= 2] (mean over samples, metres).
pub fn min_ade_fde_of(mu: &Tensor<4>, ego_future: &Tensor<3>) -> (f64, f64) {
    let [b, c, t, _] = mu.dims();
    let u = ego_future.clone().narrow(2, 0, 2).unsqueeze_dim::<4>(1);
    let err = (mu.clone() - u)
        .square()
        .sum_dim(3)
        .sqrt()
        .reshape([b, c, t]);
    let ade = err.clone().mean_dim(2).reshape([b, c]).min_dim(1).mean();
    let fde = err.narrow(2, t - 1, 1).reshape([b, c]).min_dim(1).mean();
    let v = |x: Tensor<1>| x.into_scalar::<f32>() as f64;
    (v(ade), v(fde))
}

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

/// Loads a run's configuration and model (for evaluation) on `device` (without autodiff).
pub fn load_run(
    store: &std::path::Path,
    run: &str,
    which: Checkpoint,
    device: &Device,
) -> crate::Result<(crate::run::TrainConfig, RhpModel)> {
    use crate::run::{RunDir, load_intentions};
    let dir = RunDir::new(store, run);
    let cfg = dir.read_config()?;
    let intentions = load_intentions(&dir.intentions(), device)?;
    let path = model_file(&dir, which)?;
    let model =
        crate::run::build_from_config(&dir.config(), || cfg.model.init(intentions, device))?;
    let model = crate::run::load_model_record(model, &path)?;
    Ok((cfg, model))
}

/// The model file of a run's saved model `which` (an input error where there is none).
pub fn model_file(
    dir: &crate::run::RunDir,
    which: Checkpoint,
) -> crate::Result<std::path::PathBuf> {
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
