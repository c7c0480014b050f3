//! The training stage (`rhp-train`'s top): the request of one invocation, the run it starts or
//! resumes, and the one training loop every kind of network goes through ([`train_run`]).
use crate::data::WindowFiles;
use crate::device::device;
use crate::error::{Error, Result};
use crate::run::{
    RunDir, TrainConfig, TrainState, init_model, load_checkpoint_into, load_intentions,
    save_intentions,
};
use crate::training::{Progress, TrainOptions, TrainSummary, train_on};
use burn::config::Config;
use burn::prelude::*;
use rhp_model::kind::{AnyModel, ModelKind, Trainable};
use rhp_model::rhp::config::{InputNorm, OutputScales, RhpConfig};
use rhp_model::rhp::form::Preset;
use rhp_model::rhp::variant::Variant;
use rhp_schemas::features::FUTURE_STEPS;
use rhp_schemas::risk::FieldParams;
use std::path::{Path, PathBuf};

/// What one `rhp-train` invocation asks for: which run, on which windows, with which model and
/// training settings (fresh, or with `resume` the continuation of the run). `rhp-train`'s
/// command line maps its flags onto this; [`TrainRequest::new`] gives its defaults.
#[derive(Debug, Clone)]
pub struct TrainRequest {
    /// The store folder.
    pub store: PathBuf,
    /// Datasets whose windows to train on.
    pub datasets: Vec<String>,
    /// Intentions name (`store/intentions/<NAME>.parquet`); required for variants with endpoint risk.
    pub intentions: Option<String>,
    /// Run name (`store/runs/<RUN>/`).
    pub run: String,
    /// The network: `rhp`, the learned baselines `cs-lstm` and `s-lstm` (docs/baselines.md),
    /// or `authors`, the authors' own network trained their way (docs/authors-training.md).
    pub model: ModelKind,
    /// Ablation variant of the RHP model: a..h, rhp, i, ii, iii.
    pub variant: Variant,
    /// The model's form where the project and the paper differ: `default` (the project's
    /// choices) or `paper` (the paper's, the authors' code where the paper is silent; see
    /// docs/deviations.md).
    pub preset: Preset,
    /// Single choices over the preset, each KEY=VALUE
    /// ([`rhp_model::rhp::form::FORM_KEYS`]).
    pub form: Vec<String>,
    /// Initial parameters of the learnable risk field: `windows` (those the windows were made
    /// with, from their `rhp.config`), `default` (METHOD.md's), or `authors` (the authors'
    /// highD decoder constants), each resolved at the training split's mean speed and width.
    pub risk_init: RiskInit,
    /// Epochs (`None`: 12 for a fresh run; on resume the run's own, where a larger number
    /// extends the run).
    pub epochs: Option<usize>,
    /// Windows per batch.
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Learning-rate factor applied after each epoch (`None`: 0.4; the authors' model 0.4 on
    /// highD, 0.6 on SHRP2, as their scripts).
    pub lr_decay: Option<f64>,
    /// Encoder blocks.
    pub encoder_layers: usize,
    /// Decoder layers.
    pub decoder_layers: usize,
    /// Modes c.
    pub modes: usize,
    /// Hidden size D.
    pub d_model: usize,
    /// Seed of the initialisation and the data order.
    pub seed: u64,
    /// Also checkpoint every this many steps (0: at epoch ends only).
    pub checkpoint_every: usize,
    /// Gradient clipping by global norm, 0 = off (`None`: 5; the authors' model 10 over each
    /// of its three modules, as their scripts).
    pub grad_clip: Option<f32>,
    /// What the clipping bound applies to: `global` (the norm of the whole gradient, or of each
    /// of the authors' modules: PyTorch's `clip_grad_norm_`) or `per-tensor` (Burn's own
    /// clipping, as runs before global clipping were trained).
    pub grad_clip_scope: rhp_model::clip::ClipScope,
    /// The authors' model only: start from the network of this run (an imported run of their
    /// checkpoints, `rhp-train import-authors`, or another `--model authors` run) instead of
    /// their initialisation: fine-tuning.
    pub init_from: Option<String>,
    /// Shuffle-buffer capacity in windows.
    pub shuffle_buffer: usize,
    /// Continue the run from its latest checkpoint.
    pub resume: bool,
    /// Backend: `cpu` (Flex, the default), `wgpu`, `cuda`, or `tch` / `tch-cuda` (LibTorch),
    /// each with the cargo feature of the same name.
    pub device: String,
    /// Train data-parallel on these devices instead of `device` (e.g. `cuda:0`, `cuda:1`;
    /// `NAME:K` is device K of a backend): each batch is split across them; the first holds
    /// the model, validates and checkpoints.
    pub devices: Option<Vec<String>>,
    /// Worker threads of the CPU backend (default: one per core).
    pub threads: Option<usize>,
    /// The model's operations on the CPU: `fused` (its own kernels) or `burn` (the composed
    /// operations every other backend runs; the same maths, slower).
    pub kernels: rhp_kernels::Kernels,
}

impl TrainRequest {
    /// A fresh run `run` of `store`: every other setting at its default (the command line's):
    /// RHP on highD, 12 epochs of batches of 128 at learning rate 5e-4 (x 0.4 per epoch), D = 64,
    /// 6 modes, one encoder and one decoder layer, seed 0, the risk field started from the
    /// windows' parameters, the fused kernels, on the CPU.
    pub fn new(store: &Path, run: &str) -> Self {
        TrainRequest {
            store: store.to_path_buf(),
            datasets: vec!["highD".to_string()],
            intentions: None,
            run: run.to_string(),
            model: ModelKind::Rhp,
            variant: Variant::Rhp,
            preset: Preset::Project,
            form: Vec::new(),
            risk_init: RiskInit::Windows,
            epochs: None,
            batch: 128,
            lr: 5e-4,
            lr_decay: None,
            encoder_layers: 1,
            decoder_layers: 1,
            modes: 6,
            d_model: 64,
            seed: 0,
            checkpoint_every: 0,
            grad_clip: None,
            grad_clip_scope: rhp_model::clip::ClipScope::Global,
            init_from: None,
            shuffle_buffer: 8192,
            resume: false,
            device: "cpu".to_string(),
            devices: None,
            threads: None,
            kernels: rhp_kernels::Kernels::Fused,
        }
    }
}

/// Where the learnable risk field starts (`--risk-init`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RiskInit {
    /// The parameters the windows were made with (`rhp-features --risk-params`).
    Windows,
    /// METHOD.md's defaults.
    Default,
    /// The authors' fixed highD constants of the decoder's future risk.
    Authors,
}

impl RiskInit {
    /// The names, as `--risk-init` takes them.
    pub const NAMES: [&str; 3] = ["windows", "default", "authors"];
}

impl std::str::FromStr for RiskInit {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "windows" => Ok(RiskInit::Windows),
            "default" => Ok(RiskInit::Default),
            "authors" => Ok(RiskInit::Authors),
            other => Err(format!(
                "unknown risk initialisation `{other}` (one of {})",
                RiskInit::NAMES.join(", ")
            )),
        }
    }
}

/// The risk-field parameters the windows were made with: `params` of every file's
/// `rhp.config`, which must agree.
pub fn windows_risk_params(files: &WindowFiles) -> Result<rhp_schemas::risk::RiskParams> {
    let mut found: Option<(PathBuf, rhp_schemas::risk::RiskParams)> = None;
    for path in &files.files {
        let params = rhp_schemas::windows_config::WindowsConfig::params_from_file(path)?;
        match &found {
            None => found = Some((path.clone(), params)),
            Some((first, p)) if *p != params => {
                return Err(Error::Input(format!(
                    "{} and {} were made with different risk parameters (rhp-features --risk-params): train on windows of one configuration",
                    first.display(),
                    path.display()
                )));
            }
            Some(_) => {}
        }
    }
    found
        .map(|f| f.1)
        .ok_or_else(|| Error::Input("no windows files".into()))
}

/// Takes the run's lock (`store/runs/RUN/.lock`; a second trainer of the same run refuses at
/// once, naming the holder) and removes the temporary files a killed trainer left behind.
fn lock_run(run: &RunDir) -> Result<rhp_schemas::runtime::lock::StageLock> {
    let lock = rhp_schemas::runtime::lock::StageLock::acquire(&run.lock(), false)?;
    rhp_schemas::runtime::atomic::remove_stale_temps(&run.root)?;
    Ok(lock)
}

/// Reads the J x 5 x 4 intention endpoints of `store/intentions/<name>.parquet` (the
/// `intentions` artifact of `rhp-cluster`, schema checked), row-major `[J, 5, 4]`.
pub fn read_intentions(path: &Path) -> Result<Vec<f32>> {
    if !path.exists() {
        return Err(Error::Input(format!(
            "{}: no such intentions file (run rhp-cluster first)",
            path.display()
        )));
    }
    let (j, v) = rhp_schemas::intentions::read_endpoints(path)?;
    if j == 0 || v.len() != j * 20 || v.iter().any(|x| !x.is_finite()) {
        return Err(Error::Read {
            path: path.to_path_buf(),
            message: "no intentions, or non-finite endpoints".into(),
        });
    }
    Ok(v)
}

/// Runs `rhp-train`: a fresh run or, with `--resume`, the continuation of one.
pub fn run(args: &TrainRequest) -> Result<TrainSummary> {
    rhp_schemas::store::Store::new(&args.store).require()?;
    // Dataset names are checked (and trimmed) by the schemas crate, as in every stage.
    let args = &TrainRequest {
        datasets: rhp_schemas::enums::Dataset::parse_names(&args.datasets)?,
        ..args.clone()
    };
    crate::allocator::keep_freed_memory();
    rhp_kernels::set_kernels(args.kernels);
    if let Some(t) = args.threads {
        // Only the first call in a process sets the pool; later ones keep it.
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(t.max(1))
            .build_global();
    }
    let devices = match &args.devices {
        Some(names) if !names.is_empty() => names
            .iter()
            .map(|d| device(d))
            .collect::<Result<Vec<_>>>()?,
        _ => vec![device(&args.device)?],
    };
    let device = devices[0].clone();
    let run = RunDir::new(&args.store, &args.run);
    // A bar on a terminal, lines in a log or a pipe.
    let progress = if std::io::IsTerminal::is_terminal(&std::io::stderr()) {
        Progress::Bar
    } else {
        Progress::Lines
    };
    let opts = TrainOptions {
        max_steps: None,
        progress,
    };
    if args.resume {
        let _lock = lock_run(&run)?;
        let Some(ckpt) = run.latest_checkpoint()? else {
            return Err(Error::Input(format!(
                "{}: no checkpoint to resume from",
                run.root.display()
            )));
        };
        let mut cfg = run.read_config()?;
        if let Some(e) = args.epochs {
            cfg.epochs = e.max(1);
        }
        let intentions = load_intentions(&run.intentions(), &device)?;
        let files = WindowFiles::discover(&args.store, &cfg.datasets)?;
        eprintln!("{}", start_line("resuming", args, &cfg, &files)?);
        return train_run(&run, &cfg, &files, Some(&ckpt), intentions, &devices, &opts);
    }
    if run.latest().exists() {
        return Err(Error::Input(format!(
            "{}: the run exists; pass --resume to continue it or choose another --run",
            run.root.display()
        )));
    }
    let files = WindowFiles::discover(&args.store, &args.datasets)?;
    let (cfg, intentions) = new_config(args, &files)?;
    // The authors' network's templates: from the run it starts from, or this store's
    // intentions in their units (checked before the run folder is written).
    let templates = match &cfg.authors {
        Some(a) => Some(crate::authors::train::starting_templates(
            &args.store,
            a,
            &intentions,
            &device.clone().without_autodiff(),
        )?),
        None => None,
    };
    std::fs::create_dir_all(&run.root).map_err(|source| Error::io(run.root.clone(), source))?;
    let _lock = lock_run(&run)?;
    cfg.save(run.config())
        .map_err(|source| Error::io(run.config(), source))?;
    save_intentions(&run.intentions(), &intentions)?;
    if let Some(t) = &templates {
        crate::authors::train::save_templates(&run, t)?;
    }
    let j = intentions.len() / rhp_schemas::intentions::ENDPOINT_LEN;
    let intentions = Tensor::<3>::from_data(TensorData::new(intentions, [j, 5, 4]), &device);
    eprintln!("{}", start_line("training", args, &cfg, &files)?);
    train_run(&run, &cfg, &files, None, intentions, &devices, &opts)
}

/// The line a training starts with, before its first (possibly long) epoch: what trains
/// (`verb` run, model, variant and form), on what (train and validation windows, steps per
/// epoch) and where (device, threads).
fn start_line(
    verb: &str,
    args: &TrainRequest,
    cfg: &TrainConfig,
    files: &WindowFiles,
) -> Result<String> {
    use rhp_model::rhp::form::Preset;
    let model = match cfg.kind {
        ModelKind::Rhp => {
            let form = &cfg.model.form;
            let gated = cfg.model.gated_risk_memory;
            let preset = [Preset::Project, Preset::Paper]
                .into_iter()
                .find(|p| p.form() == *form && p.gated_risk_memory() == gated)
                .map_or("custom (--form)".to_string(), |p| p.to_string());
            format!("model rhp, variant {}, preset {preset}", cfg.model.variant)
        }
        kind => format!("model {}", kind.name()),
    };
    let (train, val) = (files.split_rows("train")?, files.split_rows("val")?);
    let device = match &args.devices {
        Some(d) if !d.is_empty() => d.join(","),
        _ => args.device.clone(),
    };
    Ok(format!(
        "{verb} run {}: {model}; {train} train and {val} validation windows of {}; {} steps per epoch (batch {}), {} epochs; device {device}, {} threads",
        args.run,
        cfg.datasets.join(","),
        train / cfg.batch.max(1),
        cfg.batch,
        cfg.epochs,
        rayon::current_num_threads()
    ))
}

/// A fresh model, optimiser and state for `cfg` (seeded). The initial weights are drawn on
/// Flex whatever the device and then loaded onto it, so that a seed starts every backend
/// (whose random generators differ) from the same model.
pub fn fresh(
    cfg: &TrainConfig,
    intentions: &[f32],
    device: &Device,
) -> (
    rhp_model::rhp::RhpModel,
    burn::optim::ModuleOptimizer,
    TrainState,
) {
    use burn::module::Module;
    let j = intentions.len() / rhp_schemas::intentions::ENDPOINT_LEN;
    let on =
        |d: &Device| Tensor::<3>::from_data(TensorData::new(intentions.to_vec(), [j, 5, 4]), d);
    let flex = Device::flex().autodiff();
    flex.seed(cfg.seed);
    let mut model = cfg.model.init(on(&flex), &flex);
    // Burn draws a parameter's values at its first use; drawn now, in the module's order, they
    // depend on the seed alone, not on what touches them first (a forward pass, a copy to
    // another device: a lazy parameter's copy draws values of its own).
    model.visit(&mut DrawParameters);
    if *device != flex {
        device.seed(cfg.seed);
        model = cfg
            .model
            .init(on(device), device)
            .load_record(model.into_record());
    }
    (model, cfg.optimizer(), TrainState::start(cfg))
}

/// Initialises every lazily initialised parameter of the module it visits.
struct DrawParameters;

impl burn::module::ModuleVisitor for DrawParameters {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
        let _ = param.val();
    }
    fn visit_int<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D, Int>>) {
        let _ = param.val();
    }
    fn visit_bool<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D, Bool>>) {
        let _ = param.val();
    }
}

/// The authors' model's settings of a request: their configuration from the one dataset
/// trained on, their loss and dropout, and `--form sigma_reading=twice|once` (the only switch
/// it takes).
fn authors_config(args: &TrainRequest) -> Result<rhp_model::authors::model::AuthorsTrainConfig> {
    let [dataset] = args.datasets.as_slice() else {
        return Err(Error::Input(format!(
            "--model authors trains on one dataset's windows (its configuration, highD or SHRP2, is the dataset's); got {}",
            args.datasets.join(",")
        )));
    };
    let dataset: rhp_model::authors::AuthorsDataset = dataset.parse()?;
    let mut cfg = rhp_model::authors::model::AuthorsTrainConfig::new(dataset);
    cfg.init_from = args.init_from.clone();
    for assignment in &args.form {
        match assignment.split_once('=') {
            Some(("sigma_reading", v)) => cfg.sigma = v.parse().map_err(Error::Input)?,
            _ => {
                return Err(Error::Input(format!(
                    "--form {assignment}: --model authors takes only sigma_reading=twice|once"
                )));
            }
        }
    }
    Ok(cfg)
}

fn new_config(args: &TrainRequest, files: &WindowFiles) -> Result<(TrainConfig, Vec<f32>)> {
    // The learned baselines use no risk: their runs hold the risk-free variant's statistics.
    let variant = match args.model {
        ModelKind::Rhp => args.variant,
        _ => Variant::A,
    };
    let authors = match args.model {
        ModelKind::Authors => Some(authors_config(args)?),
        _ => {
            if args.init_from.is_some() {
                return Err(Error::Input(
                    "--init-from is for --model authors (the other models resume with --resume)"
                        .into(),
                ));
            }
            None
        }
    };
    // Their templates are this store's intentions in their units (unless they come from
    // --init-from's run).
    let needs = variant.risk_source() != rhp_model::rhp::variant::RiskSource::None
        || authors.as_ref().is_some_and(|a| a.init_from.is_none());
    let (name, intentions) = match (&args.intentions, needs) {
        (Some(n), _) => {
            let store = rhp_schemas::store::Store::new(&args.store);
            if !store.intentions(n).exists() {
                return Err(store.no_intentions(n).into());
            }
            (n.clone(), read_intentions(&store.intentions(n))?)
        }
        (None, false) => (String::new(), Vec::new()),
        (None, true) if authors.is_some() => {
            return Err(Error::Input(
                "--model authors needs --intentions NAME (their templates) or --init-from RUN"
                    .into(),
            ));
        }
        (None, true) => {
            return Err(Error::Input(format!(
                "variant {} needs --intentions NAME",
                args.variant
            )));
        }
    };
    let stats_windows = 200_000;
    let stats = files.statistics("train", stats_windows)?;
    let width = stats.mean_width_m.max(0.5);
    let risk = match args.risk_init {
        RiskInit::Windows => {
            windows_risk_params(files)?.resolve(stats.mean_speed_mps, width, width)
        }
        RiskInit::Default => FieldParams::defaults_at(stats.mean_speed_mps, width),
        RiskInit::Authors => rhp_model::rhp::risk_field::authors_highd_field(stats.mean_speed_mps),
    };
    let mut form = args.preset.form();
    let mut gated = args.preset.gated_risk_memory();
    // The authors' model takes its own switches (authors_config); the RHP form is unused.
    let rhp_form: &[String] = if authors.is_some() { &[] } else { &args.form };
    for assignment in rhp_form {
        // The gate predates the form (a field of its own in the model configuration).
        match assignment.as_str() {
            "risk_gate=on" => gated = true,
            "risk_gate=off" => gated = false,
            other => form
                .set(other)
                .map_err(|e| Error::Input(format!("--form {e}")))?,
        }
    }
    debug_assert_eq!(stats.pos_scale.len(), FUTURE_STEPS * 2);
    let model = RhpConfig::new(
        files.features,
        intentions.len() / 20,
        risk,
        OutputScales::new(stats.pos_scale.clone(), stats.vel_scale.clone()),
    )
    .with_variant(variant)
    .with_d_model(args.d_model)
    .with_encoder_layers(args.encoder_layers)
    .with_decoder_layers(args.decoder_layers)
    .with_modes(args.modes)
    .with_form(form)
    .with_gated_risk_memory(gated)
    .with_input_norm(InputNorm::new(
        stats.feature_mean.clone(),
        stats.feature_std.clone(),
    ));
    let cfg = TrainConfig::new(
        model,
        rhp_model::loss::LossConfig::of_preset(args.preset, &args.datasets),
        args.datasets.clone(),
        name,
    )
    .with_epochs(args.epochs.unwrap_or(12))
    .with_batch(args.batch)
    .with_lr(args.lr)
    .with_lr_decay(
        args.lr_decay
            .unwrap_or_else(|| authors.as_ref().map_or(0.4, |a| a.lr_decay())),
    )
    .with_grad_clip(args.grad_clip.unwrap_or(if authors.is_some() {
        rhp_model::authors::model::CLIP_NORM
    } else {
        5.0
    }))
    .with_grad_clip_scope(args.grad_clip_scope)
    .with_seed(args.seed)
    .with_checkpoint_every(args.checkpoint_every)
    .with_shuffle_buffer(args.shuffle_buffer)
    .with_stats_windows(stats_windows)
    .with_kind(args.model)
    .with_learned(
        matches!(args.model, ModelKind::CsLstm | ModelKind::SLstm)
            .then(rhp_model::baselines::LearnedConfig::new),
    )
    .with_authors(authors);
    cfg.validate()?;
    Ok((cfg, intentions))
}

/// Trains the run from a fresh network (`checkpoint` `None`, the optimiser and state fresh) or
/// from a checkpoint folder, whatever its kind: the one training loop, [`train_on`].
pub fn train_run(
    run: &RunDir,
    cfg: &TrainConfig,
    files: &WindowFiles,
    checkpoint: Option<&Path>,
    intentions: Tensor<3>,
    devices: &[Device],
    opts: &TrainOptions,
) -> Result<TrainSummary> {
    let Some(device) = devices.first() else {
        return Err(Error::Input("no training device".into()));
    };
    if cfg.kind == ModelKind::Authors {
        return crate::authors::train::train_run(run, cfg, files, checkpoint, devices, opts);
    }
    fn go<M: Trainable>(
        run: &RunDir,
        cfg: &TrainConfig,
        files: &WindowFiles,
        checkpoint: Option<&Path>,
        model: M,
        devices: &[Device],
        opts: &TrainOptions,
    ) -> Result<TrainSummary> {
        let start = match checkpoint {
            Some(dir) => load_checkpoint_into(dir, cfg, model)?,
            None => (model, cfg.optimizer(), TrainState::start(cfg)),
        };
        Ok(train_on(run, cfg, files, start, devices, opts)?.1)
    }
    if checkpoint.is_none() && cfg.kind == ModelKind::Rhp {
        // A fresh RHP model draws its weights on Flex, the same on every backend.
        let host = intentions
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .map_err(|e| Error::Internal(format!("intentions off the device: {e:?}")))?;
        let (model, optim, state) = fresh(cfg, &host, device);
        return Ok(train_on(run, cfg, files, (model, optim, state), devices, opts)?.1);
    }
    if checkpoint.is_none() {
        device.seed(cfg.seed);
    }
    let model = init_model(cfg, intentions, device)?;
    match model {
        AnyModel::Rhp(m) => go(run, cfg, files, checkpoint, m, devices, opts),
        AnyModel::CsLstm(m) => go(run, cfg, files, checkpoint, m, devices, opts),
        AnyModel::SLstm(m) => go(run, cfg, files, checkpoint, m, devices, opts),
    }
}
