//! `rhp-train`: parses the command line into the library's requests and runs them.
//!
//! The flags' defaults are the library's ([`TrainRequest::new`], [`ImportOptions::new`]), so
//! that a default has one home.
use clap::builder::TypedValueParser;
use clap::{Parser, Subcommand};
use rhp_kernels::Kernels;
use rhp_model::authors::AuthorsDataset;
use rhp_model::kind::ModelKind;
use rhp_model::rhp::form::Preset;
use rhp_model::rhp::variant::Variant;
use rhp_train::authors::run::{ImportOptions, import};
use rhp_train::stage::{RiskInit, TrainRequest, run};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// The defaults of a training request.
fn defaults() -> TrainRequest {
    TrainRequest::new(Path::new("store"), "")
}

/// Arguments of `rhp-train` ([`TrainRequest`], and `--json`).
#[derive(Debug, Clone, Parser)]
#[command(
    name = "rhp-train",
    about = "Train the RHP trajectory-prediction model on the store's windows",
    after_help = "Example:\n  rhp-train --store store --datasets highD --intentions highD-k100 --run rhp-highd --epochs 12\n  rhp-train --store store --run rhp-highd --resume    # continue a killed run",
    args_conflicts_with_subcommands = true
)]
struct TrainCli {
    /// A command other than training (training takes the options below). `main` dispatches
    /// it before this parser runs; it is declared here so that `rhp-train -h` lists it.
    #[command(subcommand)]
    command: Option<TrainCommand>,
    /// The store folder.
    #[arg(long, default_value_os_t = defaults().store)]
    store: PathBuf,
    /// Comma-separated datasets whose windows to train on.
    #[arg(long, default_value = "highD", value_delimiter = ',')]
    datasets: Vec<String>,
    /// Intentions name (`store/intentions/<NAME>.parquet`); required for variants with endpoint risk.
    #[arg(long)]
    intentions: Option<String>,
    /// Run name (`store/runs/<RUN>/`).
    #[arg(long)]
    run: String,
    /// The network: `rhp`, the learned baselines `cs-lstm` and `s-lstm` (docs/baselines.md),
    /// or `authors`, the authors' own network trained their way (docs/authors-training.md).
    #[arg(long, default_value = "rhp")]
    model: ModelKind,
    /// `--model authors` only: start from this run's network (an imported run of their
    /// checkpoints, or another authors run) instead of their initialisation.
    #[arg(long)]
    init_from: Option<String>,
    /// Ablation variant of the RHP model: a..h, rhp, i, ii, iii.
    #[arg(long, default_value = "rhp")]
    variant: Variant,
    /// The model's form where the project and the paper differ: `default` (the project's
    /// choices) or `paper` (the paper's, the authors' code where the paper is silent; see
    /// docs/deviations.md).
    #[arg(long, default_value = "default")]
    preset: Preset,
    /// Single choices over the preset, comma-separated KEY=VALUE: output=residual|direct,
    /// loss_units=scales|metres, sigma=softplus|exp-clip, risk_residual=norm|plain,
    /// risk_gate=on|off, causal_decoder=on|off, endpoint_risk=totals|directional,
    /// detach_coarse=on|off, horizon_norm=on|off, position_mse=on|off,
    /// risk_scale=linear|log, risk_bias=on|off, risk_entry=attention|context,
    /// mode_loss=best|relaxed; --model authors: sigma_reading=twice|once.
    #[arg(long, value_delimiter = ',')]
    form: Vec<String>,
    /// Initial parameters of the learnable risk field: `windows` (those the windows were made
    /// with, from their `rhp.config`), `default` (METHOD.md's), or `authors` (the authors'
    /// highD decoder constants), each resolved at the training split's mean speed and width.
    #[arg(long, default_value = "windows", value_parser = clap::builder::PossibleValuesParser::new(RiskInit::NAMES).try_map(|s| s.parse::<RiskInit>()))]
    risk_init: RiskInit,
    /// Epochs [default: 12; on --resume, the run's own unless given: more extends the run].
    #[arg(long)]
    epochs: Option<usize>,
    /// Windows per batch.
    #[arg(long, default_value_t = defaults().batch)]
    batch: usize,
    /// Initial learning rate.
    #[arg(long, default_value_t = defaults().lr)]
    lr: f64,
    /// Learning-rate factor applied after each epoch [default: 0.4; --model authors: 0.4 on
    /// highD, 0.6 on SHRP2].
    #[arg(long)]
    lr_decay: Option<f64>,
    /// Encoder blocks.
    #[arg(long, default_value_t = defaults().encoder_layers)]
    encoder_layers: usize,
    /// Decoder layers.
    #[arg(long, default_value_t = defaults().decoder_layers)]
    decoder_layers: usize,
    /// Modes c.
    #[arg(long, default_value_t = defaults().modes)]
    modes: usize,
    /// Hidden size D.
    #[arg(long, default_value_t = defaults().d_model)]
    d_model: usize,
    /// Seed of the initialisation and the data order.
    #[arg(long, default_value_t = defaults().seed)]
    seed: u64,
    /// Also checkpoint every this many steps (0: at epoch ends only).
    #[arg(long, default_value_t = defaults().checkpoint_every)]
    checkpoint_every: usize,
    /// Gradient clipping by global norm, 0 = off [default: 5; --model authors: 10 over each of
    /// its three modules].
    #[arg(long)]
    grad_clip: Option<f32>,
    /// What the clipping bound applies to: `global` (the whole gradient's norm, PyTorch's
    /// clip_grad_norm_) or `per-tensor` (Burn's, each tensor on its own).
    #[arg(long, default_value = "global", value_parser = clap::builder::PossibleValuesParser::new(rhp_model::clip::ClipScope::NAMES).try_map(|s| s.parse::<rhp_model::clip::ClipScope>()))]
    grad_clip_scope: rhp_model::clip::ClipScope,
    /// Shuffle-buffer capacity in windows.
    #[arg(long, default_value_t = defaults().shuffle_buffer)]
    shuffle_buffer: usize,
    /// Continue the run from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Backend: `cpu` (Flex, the default), `wgpu`, `cuda`, or `tch` / `tch-cuda` (LibTorch),
    /// each with the cargo feature of the same name.
    #[arg(long, default_value_t = defaults().device)]
    device: String,
    /// Train data-parallel on these devices instead of `--device` (comma-separated, e.g.
    /// `cuda:0,cuda:1`; `NAME:K` is device K of a backend): each batch is split across them;
    /// the first holds the model, validates and checkpoints.
    #[arg(long, value_delimiter = ',')]
    devices: Option<Vec<String>>,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Worker threads of the CPU backend (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// The model's operations on the CPU: `fused` (its own kernels) or `burn` (the composed
    /// operations every other backend runs; the same maths, slower).
    #[arg(long, default_value = "fused", value_parser = clap::builder::PossibleValuesParser::new(Kernels::NAMES).try_map(|s| s.parse::<Kernels>()))]
    kernels: Kernels,
}

impl TrainCli {
    /// The library's request for these arguments.
    fn request(self) -> TrainRequest {
        TrainRequest {
            store: self.store,
            datasets: self.datasets,
            intentions: self.intentions,
            run: self.run,
            model: self.model,
            variant: self.variant,
            preset: self.preset,
            form: self.form,
            risk_init: self.risk_init,
            epochs: self.epochs,
            batch: self.batch,
            lr: self.lr,
            lr_decay: self.lr_decay,
            encoder_layers: self.encoder_layers,
            decoder_layers: self.decoder_layers,
            modes: self.modes,
            d_model: self.d_model,
            seed: self.seed,
            checkpoint_every: self.checkpoint_every,
            grad_clip: self.grad_clip,
            grad_clip_scope: self.grad_clip_scope,
            init_from: self.init_from,
            shuffle_buffer: self.shuffle_buffer,
            resume: self.resume,
            device: self.device,
            devices: self.devices,
            threads: self.threads,
            kernels: self.kernels,
        }
    }
}

/// The subcommands of `rhp-train`.
#[derive(Debug, Clone, Subcommand)]
enum TrainCommand {
    /// Import the authors' released RHP checkpoints as a run that rhp-eval evaluates.
    ImportAuthors(ImportCli),
}

/// Arguments of `rhp-train import-authors` ([`ImportOptions`]).
#[derive(Debug, Clone, Parser)]
#[command(
    name = "import-authors",
    bin_name = "rhp-train import-authors",
    about = "Import the authors' released RHP checkpoints as a run that rhp-eval evaluates",
    after_help = "Example:\n  rhp-train import-authors --dataset highD --checkpoints RHP/checkpoint/highd --templates RHP/data/highd --run authors-highd\n  rhp-eval --store store --run authors-highd --split test"
)]
struct ImportCli {
    /// The store folder.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Which released network: highD or SHRP2.
    #[arg(long)]
    dataset: AuthorsDataset,
    /// Folder of `epoch<N>_{gda,f,g}.tar` (their `checkpoint/highd` or `checkpoint/shrp2`).
    #[arg(long)]
    checkpoints: PathBuf,
    /// Folder of the templates (their `data/highd`: ego_goal_{down,up}.mat; `data/shrp2`:
    /// ego_goal_5s.mat).
    #[arg(long)]
    templates: PathBuf,
    /// Run name (`store/runs/<RUN>/`) [default: authors-highd / authors-shrp2].
    #[arg(long)]
    run: Option<String>,
    /// Epoch of the files (the released ones are epoch 12).
    #[arg(long)]
    epoch: Option<usize>,
}

impl ImportCli {
    /// The library's options for these arguments.
    fn options(self) -> ImportOptions {
        let mut options =
            ImportOptions::new(self.store, self.dataset, self.checkpoints, self.templates);
        if let Some(run) = self.run {
            options.run = run;
        }
        if let Some(epoch) = self.epoch {
            options.epoch = epoch;
        }
        options
    }
}

fn main() -> ExitCode {
    // `rhp-train import-authors ...`: the authors' released checkpoints as a run. Parsed on
    // its own: training's `--run` is required, which a subcommand of the same parser cannot
    // lift (`TrainCli` declares the subcommand for `rhp-train -h`).
    if std::env::args().nth(1).as_deref() == Some("import-authors") {
        let options = ImportCli::parse_from(std::env::args().skip(1)).options();
        let result = import(&options).map(|info| {
            eprintln!(
                "imported the authors' {} network ({} intentions per template set, {} files)",
                info.dataset,
                info.intentions,
                info.files.len()
            );
            0
        });
        return rhp_schemas::runtime::cli::exit("rhp-train import-authors", result);
    }
    let cli = TrainCli::parse();
    let json = cli.json;
    let result = run(&cli.request()).map(|summary| {
        let best = summary.best_val.map_or("-".into(), |v| format!("{v:.4}"));
        if summary.steps_this_call == 0 {
            // A finished run resumed: no throughput to report (it trained nothing now).
            eprintln!(
                "done: nothing left to train: the run had finished its {} epochs ({} steps, best val loss {best}); --resume --epochs N with N above {} extends it",
                summary.epochs, summary.steps, summary.epochs
            );
        } else {
            eprintln!(
                "done: {} steps, {} epochs, best val loss {best}, {:.1} windows/s, {:.1} s",
                summary.steps, summary.epochs, summary.samples_per_s, summary.seconds
            );
        }
        if json {
            println!("{}", serde_json::to_string(&summary).unwrap_or_default());
        }
        0
    });
    rhp_schemas::runtime::cli::exit("rhp-train", result)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The command line with only `--store` and `--run` is [`TrainRequest::new`].
    #[test]
    fn the_command_line_defaults_are_the_library_defaults() {
        let parsed = TrainCli::parse_from(["rhp-train", "--store", "/tmp/s", "--run", "r1"]);
        assert!(!parsed.json && parsed.command.is_none());
        let request = TrainRequest::new(Path::new("/tmp/s"), "r1");
        assert_eq!(format!("{:?}", parsed.request()), format!("{request:?}"));
        assert_eq!(
            (request.batch, request.epochs, request.seed),
            (128, None, 0)
        );
        assert_eq!(request.datasets, ["highD"]);
    }

    /// `import-authors` with only the required flags is [`ImportOptions::new`].
    #[test]
    fn the_import_defaults_are_the_library_defaults() {
        let parsed = ImportCli::parse_from([
            "import-authors",
            "--dataset",
            "SHRP2",
            "--checkpoints",
            "c",
            "--templates",
            "t",
        ]);
        let options = ImportOptions::new("store", AuthorsDataset::Shrp2, "c", "t");
        assert_eq!(format!("{:?}", parsed.options()), format!("{options:?}"));
        assert_eq!((options.run.as_str(), options.epoch), ("authors-shrp2", 12));
    }
}
