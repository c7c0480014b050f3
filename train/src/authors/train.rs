//! Training the authors' network here (`rhp-train --model authors`), the way their
//! `train_highD.py` / `train_shrp2.py` train it (AUTHORS-CODE.md sections 3 and 4): their
//! inputs built from `tracks` for every window by the loader ([`crate::data::AuthorsSource`]),
//! their loss (`rhp_model::authors::loss`), dropout 0.3 on the risk cross-attention, Adam at 5e-4 with
//! each of their three modules clipped to a global norm of 10 on its own, the learning rate
//! times 0.4 (highD) or 0.6 (SHRP2) after each epoch, batches of 128; the last epoch's
//! network is what `rhp-eval` scores by default, the best by validation loss is kept beside it.
//!
//! Their three Adam optimisers share every setting (learning rate, betas, epsilon, schedule),
//! and Adam's update is element-wise, so one Adam over all parameters takes exactly their
//! three optimisers' steps; what differs per module is the clipping, which
//! [`AuthorsNet::clip_groups`] gives.
//!
//! The run folder is the trainer's ([`crate::run`]), plus `templates.json`: the intention
//! templates the network was built with (this store's intentions in their units, or the
//! templates of the run it was initialised from).
use crate::error::{Error, Result};
use crate::run::{RunDir, TrainConfig, TrainState};
use burn::prelude::*;
use rhp_model::authors::model::{AuthorsModel, AuthorsTrainConfig};
use rhp_model::authors::net::AuthorsNet;
use rhp_model::authors::templates::Templates;
use std::path::{Path, PathBuf};

/// `templates.json` of an authors run.
pub fn templates_path(run: &RunDir) -> PathBuf {
    run.root.join("templates.json")
}

/// Saves the templates an authors run was built with.
pub fn save_templates(run: &RunDir, templates: &Templates) -> Result<()> {
    let json = serde_json::to_vec(templates).map_err(|e| Error::Internal(e.to_string()))?;
    Ok(rhp_schemas::runtime::atomic::write_bytes_atomic(
        &templates_path(run),
        &json,
    )?)
}

/// Reads the templates of an authors run.
pub fn read_templates(run: &RunDir) -> Result<Templates> {
    let p = templates_path(run);
    let text = std::fs::read_to_string(&p).map_err(|source| Error::io(p.clone(), source))?;
    serde_json::from_str(&text).map_err(|e| Error::Checkpoint {
        path: p,
        message: e.to_string(),
    })
}

/// The store folder of a run folder (`store/runs/RUN`).
fn store_of(run: &RunDir) -> Result<&Path> {
    run.root
        .parent()
        .and_then(Path::parent)
        .ok_or_else(|| Error::Internal(format!("{}: not a run folder", run.root.display())))
}

/// The network an authors run saved at `path` (a `model.bpk` of its checkpoints or of
/// `best/`: an [`AuthorsModel`] record), built from the run's configuration and templates.
pub fn load_saved(run: &RunDir, path: &Path, device: &Device) -> Result<(AuthorsModel, Templates)> {
    let cfg = run.read_config()?;
    let a = cfg.authors.as_ref().ok_or_else(|| {
        Error::Input(format!(
            "{}: not an authors run (no `authors` section)",
            run.config().display()
        ))
    })?;
    let templates = read_templates(run)?;
    let model = AuthorsModel::new(AuthorsNet::init(a.dataset, &templates, device)?, a);
    Ok((crate::run::load_model_record(model, path)?, templates))
}

/// The network and templates of `cfg.init_from`: an imported run of their checkpoints, or the
/// last checkpoint of another authors run, of `cfg`'s configuration.
pub fn initial_network(
    store: &Path,
    cfg: &AuthorsTrainConfig,
    device: &Device,
) -> Result<(AuthorsNet, Templates)> {
    let Some(from) = &cfg.init_from else {
        return Err(Error::Internal(
            "initial_network without --init-from".into(),
        ));
    };
    let source = RunDir::new(store, from);
    let (net, templates) = if super::run::is_authors_run(&source.root) {
        let (info, net) = super::run::load_run(&source.root, device)?;
        let templates = Templates::read(info.dataset, &source.root.join("templates"))?;
        (net, templates)
    } else {
        if source.read_config()?.authors.is_none() {
            return Err(Error::Input(format!(
                "--init-from {from}: {} is neither an imported run of the authors' checkpoints nor an authors run",
                source.root.display()
            )));
        }
        let ckpt = source.latest_checkpoint()?.ok_or_else(|| {
            Error::Input(format!("--init-from {from}: the run has no checkpoint"))
        })?;
        let (model, templates) = load_saved(&source, &ckpt.join("model.bpk"), device)?;
        (model.net, templates)
    };
    if net.dataset() != cfg.dataset {
        return Err(Error::Input(format!(
            "--init-from {from}: a {} network, this run trains the {} configuration (their inputs differ in agent rows and units)",
            net.dataset(),
            cfg.dataset
        )));
    }
    Ok((net, templates))
}

/// The templates a new authors run is built with: those of the `--init-from` run (whose
/// network is checked to load, before the run folder is written), else this store's
/// intentions `[J, 5, 4]` in their units.
pub fn starting_templates(
    store: &Path,
    cfg: &AuthorsTrainConfig,
    intentions: &[f32],
    device: &Device,
) -> Result<Templates> {
    match cfg.init_from {
        Some(_) => Ok(initial_network(store, cfg, device)?.1),
        None => Templates::from_intentions(cfg.dataset, intentions),
    }
}

/// Trains an authors run (fresh from `start`'s network, or resumed from `checkpoint`) on the
/// windows `files`, on one device.
pub fn train_run(
    run: &RunDir,
    cfg: &TrainConfig,
    files: &crate::data::WindowFiles,
    checkpoint: Option<&Path>,
    devices: &[Device],
    opts: &crate::training::TrainOptions,
) -> Result<crate::training::TrainSummary> {
    let a = cfg
        .authors
        .as_ref()
        .ok_or_else(|| Error::Input("an authors run without its `authors` section".into()))?;
    let [device] = devices else {
        return Err(Error::Input(
            "--model authors trains on one device (their loss divides by batch-wide counts; --devices is for the other models)".into(),
        ));
    };
    let templates = read_templates(run)?;
    let files = files.clone().with_authors(store_of(run)?, a.dataset);
    let start = match checkpoint {
        Some(dir) => {
            let net = AuthorsNet::init(a.dataset, &templates, device)?;
            crate::run::load_checkpoint_into(dir, cfg, AuthorsModel::new(net, a))?
        }
        None => {
            let net = match &a.init_from {
                Some(_) => initial_network(store_of(run)?, a, device)?.0,
                None => {
                    device.seed(cfg.seed);
                    AuthorsNet::init(a.dataset, &templates, device)?
                }
            };
            (
                AuthorsModel::new(net, a),
                cfg.optimizer(),
                TrainState::start(cfg),
            )
        }
    };
    Ok(crate::training::train_on(run, cfg, &files, start, devices, opts)?.1)
}
