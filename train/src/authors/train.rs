//! Training the authors' network here (`rhp-train --model authors`), the way their
//! `train_highD.py` / `train_shrp2.py` train it (AUTHORS-CODE.md sections 3 and 4): their
//! inputs built from `tracks` for every window by the loader ([`crate::data::AuthorsSource`]),
//! their loss ([`super::loss`]), dropout 0.3 on the risk cross-attention, Adam at 5e-4 with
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
use super::batch::AuthorsBatch;
use super::loss::{AuthorsLoss, SigmaReading};
use super::net::{AuthorsNet, AuthorsOutput, RISK_DROPOUT};
use super::templates::Templates;
use super::{AuthorsDataset, FT};
use crate::error::{Error, Result};
use crate::inference::min_ade_fde_of;
use crate::loss::LossTerms;
use crate::model::Batch;
use crate::model_kind::{LossContext, Trainable};
use crate::run::{RunDir, TrainConfig, TrainState};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::prelude::*;
use rhp_schemas::features::HORIZONS;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Their gradient-norm bound per module.
pub const CLIP_NORM: f32 = 10.0;

/// The `authors` section of an authors run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AuthorsTrainConfig {
    /// The network's configuration (agent rows, blocks, layers, loss constants).
    pub dataset: AuthorsDataset,
    /// How the loss reads the sigma channel (theirs: twice).
    pub sigma: SigmaReading,
    /// Dropout of the risk cross-attention's weights in training (theirs: 0.3).
    pub risk_dropout: f64,
    /// The run the network started from (an imported run of their checkpoints or another
    /// authors run), `None` for their initialisation.
    pub init_from: Option<String>,
}

impl AuthorsTrainConfig {
    /// Their settings for `dataset`, from their initialisation.
    pub fn new(dataset: AuthorsDataset) -> Self {
        Self {
            dataset,
            sigma: SigmaReading::Twice,
            risk_dropout: RISK_DROPOUT,
            init_from: None,
        }
    }

    /// The learning-rate factor per epoch of their schedule.
    pub fn lr_decay(&self) -> f64 {
        match self.dataset {
            AuthorsDataset::HighD => 0.4,
            AuthorsDataset::Shrp2 => 0.6,
        }
    }

    /// The loss.
    pub fn loss(&self) -> AuthorsLoss {
        AuthorsLoss {
            dataset: self.dataset,
            sigma: self.sigma,
        }
    }
}

/// The authors' network with what it is trained with.
#[derive(Module, Debug)]
pub struct AuthorsModel {
    /// The network.
    pub net: AuthorsNet,
    #[module(skip)]
    loss: LossSettings,
}

/// The loss of an [`AuthorsModel`], a module constant.
#[derive(Debug, Clone, Copy)]
struct LossSettings(AuthorsLoss);

impl AuthorsModel {
    /// `net` trained as `cfg` says (its loss and its dropout).
    pub fn new(net: AuthorsNet, cfg: &AuthorsTrainConfig) -> Self {
        Self {
            net: net.with_risk_dropout(cfg.risk_dropout),
            loss: LossSettings(cfg.loss()),
        }
    }

    /// The loss.
    pub fn loss_of(&self) -> AuthorsLoss {
        self.loss.0
    }
}

/// The authors' inputs of a batch that [`Trainable::check_batch`] accepted.
fn checked(batch: &Batch) -> &AuthorsBatch {
    match &batch.authors {
        Some(a) => a,
        // `check_batch` refuses such batches before any forward pass; an empty output here
        // would only hide the bug, so it fails loudly.
        None => unreachable!("check_batch refuses batches without the authors' inputs"),
    }
}

fn authors_of(batch: &Batch) -> Result<&AuthorsBatch> {
    batch.authors.as_ref().ok_or_else(|| {
        Error::Internal(
            "a batch without the authors' inputs reached their network (the loader builds them with WindowFiles::with_authors)".into(),
        )
    })
}

impl Trainable for AuthorsModel {
    type Output = AuthorsOutput;

    fn predict(&self, batch: &Batch) -> AuthorsOutput {
        self.net.forward(&checked(batch).input)
    }

    fn check_batch(&self, batch: &Batch) -> Result<()> {
        let a = authors_of(batch)?;
        if a.input.grid.dims()[1] != self.net.dataset().agents() {
            return Err(Error::Internal(format!(
                "the batch's authors' inputs have {} agent rows, the {} network takes {}",
                a.input.grid.dims()[1],
                self.net.dataset(),
                self.net.dataset().agents()
            )));
        }
        Ok(())
    }

    fn loss(&self, out: &AuthorsOutput, batch: &Batch, ctx: LossContext<'_>) -> LossTerms {
        self.loss.0.terms(out, checked(batch), ctx.epoch)
    }

    fn displacement(&self, out: &AuthorsOutput, batch: &Batch) -> (f64, f64) {
        let mu = checked(batch).agent_frame_mu(&out.trajectory);
        min_ade_fde_of(&mu, &batch.ego_future)
    }

    fn draws_in_training(&self) -> bool {
        self.net.risk_dropout() > 0.0
    }

    fn clip_gradients(&self, grads: &mut GradientsParams, max_norm: f64) -> Vec<f64> {
        self.net
            .clip_groups()
            .iter()
            .map(|group| crate::clip::clip_global_norm(grads, self, max_norm, Some(group)))
            .collect()
    }
}

impl Templates {
    /// Their templates from this store's intention endpoints `[J, 5, 4]` (m, m/s, agent frame
    /// (x, y, vx, vy)): in feet, in their raw axes. highD has two sets, indexed by their
    /// direction flag: 0 (raw x decreasing: raw `(x, y) = (-X, Y)`) and 1 (raw `(X, -Y)`),
    /// each with their loading's `+1e-4`; SHRP2 one set, our event frame as theirs, psi 0.
    pub fn from_intentions(dataset: AuthorsDataset, intentions: &[f32]) -> Result<Self> {
        let per = HORIZONS * 4;
        if intentions.is_empty() || !intentions.len().is_multiple_of(per) {
            return Err(Error::Input(format!(
                "{} intention values: not J x 5 x 4",
                intentions.len()
            )));
        }
        let j = intentions.len() / per;
        let ft = |v: f32| (f64::from(v) / FT) as f32;
        let mut values = Vec::new();
        let signs: &[(f32, f32)] = match dataset {
            AuthorsDataset::HighD => &[(-1.0, 1.0), (1.0, -1.0)],
            AuthorsDataset::Shrp2 => &[(1.0, 1.0)],
        };
        for (sx, sy) in signs {
            for e in intentions.chunks_exact(4) {
                let v = [sx * e[0], sy * e[1], sx * e[2], sy * e[3]].map(ft);
                match dataset {
                    AuthorsDataset::HighD => values.extend(v.map(|x| x + 1e-4)),
                    AuthorsDataset::Shrp2 => {
                        values.extend(v);
                        values.push(0.0);
                    }
                }
            }
        }
        Ok(Self {
            sets: signs.len(),
            j,
            channels: dataset.template_channels(),
            values,
        })
    }
}

/// `templates.json` of an authors run.
pub fn templates_path(run: &RunDir) -> PathBuf {
    run.root.join("templates.json")
}

/// Saves the templates an authors run was built with.
pub fn save_templates(run: &RunDir, templates: &Templates) -> Result<()> {
    let json = serde_json::to_vec(templates).map_err(|e| Error::Internal(e.to_string()))?;
    Ok(rhp_schemas::atomic::write_bytes_atomic(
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

#[cfg(test)]
mod tests {
    use super::*;

    /// An intention 30 m ahead and 2 m to the left at 1 s, in their units and raw axes: highD's
    /// "down" set (raw x decreasing) flips x, the "up" set flips y; SHRP2 keeps both, psi 0.
    #[test]
    fn templates_from_intentions_are_their_units_and_axes() {
        let mut e = vec![0f32; HORIZONS * 4];
        e[..4].copy_from_slice(&[30.0, 2.0, 30.0, 0.5]);
        let ft = |m: f32| (f64::from(m) / FT) as f32;
        let h = Templates::from_intentions(AuthorsDataset::HighD, &e).unwrap();
        assert_eq!((h.sets, h.j, h.channels), (2, 1, 4));
        let down = &h.values[..4];
        let up = &h.values[HORIZONS * 4..HORIZONS * 4 + 4];
        let want_down = [-ft(30.0), ft(2.0), -ft(30.0), ft(0.5)].map(|v| v + 1e-4);
        let want_up = [ft(30.0), -ft(2.0), ft(30.0), -ft(0.5)].map(|v| v + 1e-4);
        assert_eq!(down, want_down);
        assert_eq!(up, want_up);
        let s = Templates::from_intentions(AuthorsDataset::Shrp2, &e).unwrap();
        assert_eq!((s.sets, s.j, s.channels), (1, 1, 5));
        assert_eq!(&s.values[..5], &[ft(30.0), ft(2.0), ft(30.0), ft(0.5), 0.0]);
        assert!(Templates::from_intentions(AuthorsDataset::HighD, &e[..7]).is_err());
        assert!(Templates::from_intentions(AuthorsDataset::HighD, &[]).is_err());
    }

    #[test]
    fn their_schedules_and_warmups() {
        let h = AuthorsTrainConfig::new(AuthorsDataset::HighD);
        let s = AuthorsTrainConfig::new(AuthorsDataset::Shrp2);
        assert_eq!((h.lr_decay(), s.lr_decay()), (0.4, 0.6));
        assert_eq!(h.loss().warmup_offset(0), 0.005);
        assert_eq!(h.loss().warmup_offset(1), 0.0);
        assert_eq!(s.loss().warmup_offset(9), 0.01);
        assert_eq!(s.loss().warmup_offset(10), 0.0);
        assert_eq!(
            (h.loss().goal_divisor(), s.loss().goal_divisor()),
            (5.0, 2.0)
        );
        assert_eq!(h.risk_dropout, 0.3);
    }
}
