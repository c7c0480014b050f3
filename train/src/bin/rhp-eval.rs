//! `rhp-eval`: parses the command line into the library's options and runs the evaluation
//! stage or one of its commands.
//!
//! The flags' defaults are the library's ([`EvalOptions::new`]), so that a default has one
//! home.
use clap::builder::TypedValueParser;
use clap::{Args, Parser, Subcommand};
use rhp_kernels::Kernels;
use rhp_train::error::Error;
use rhp_train::eval::commands::{CompareOptions, PlotOptions, compare, plot_window};
use rhp_train::eval::report::{ReportOptions, report};
use rhp_train::eval::seeds::{SeedsOptions, format_seed_tables, seeds};
use rhp_train::eval::stage::{EvalOptions, SummaryRow, run};
use rhp_train::eval::tables::format_tables;
use rhp_train::inference::Checkpoint;
use rhp_train::kinematic::Baseline;
use std::path::PathBuf;

/// The defaults of an evaluation.
fn defaults() -> EvalOptions {
    EvalOptions::new("store", "")
}

/// Arguments of `rhp-eval`.
#[derive(Debug, Clone, Parser)]
#[command(
    name = "rhp-eval",
    about = "Evaluate a trained RHP run and the kinematic baselines on a split: predictions, metrics, summary tables and plots",
    subcommand_negates_reqs = true,
    args_conflicts_with_subcommands = true,
    after_help = "Examples:\n  rhp-eval --store store --run rhp-highd                      # test split, best model, cv + ca\n  rhp-eval plot --store store --run rhp-highd --window highD/01/123/450\n  rhp-eval compare --store store --runs rhp-highd,a-highd     # the ablation table\n  rhp-eval report --store store --runs rhp-highd,a-highd      # one HTML page: tables, curves, configs, plots\n  rhp-eval seeds --store store --set rhp=rhp-s0,rhp-s1,rhp-s2 --set a=a-s0,a-s1,a-s2   # mean +- std over seeds"
)]
struct EvalCli {
    /// `plot`, `compare`, `report` or `seeds` (without one: evaluate).
    #[command(subcommand)]
    command: Option<EvalCommand>,
    /// The evaluation's arguments.
    #[command(flatten)]
    eval: RunCli,
}

/// The subcommands.
#[derive(Debug, Clone, Subcommand)]
enum EvalCommand {
    /// Draw one window's predictions (after an evaluation of its split).
    Plot(PlotCli),
    /// Print the tables of several evaluated runs side by side.
    Compare(CompareCli),
    /// Write one self-contained HTML page of several evaluated runs (`store/reports/<NAME>.html`):
    /// the tables, training curves, configurations and the keys in which they differ, the plots.
    Report(ReportCli),
    /// Mean and spread over seeds: each method a set of runs that differ only in `--seed`.
    Seeds(SeedsCli),
}

/// Arguments of an evaluation ([`EvalOptions`]).
#[derive(Debug, Clone, Args)]
struct RunCli {
    /// The store folder.
    #[arg(long, default_value_os_t = defaults().store)]
    store: PathBuf,
    /// Run name (`store/runs/<RUN>/`).
    #[arg(long, required = true)]
    run: Option<String>,
    /// Split to evaluate: test, val or train.
    #[arg(long, default_value_t = defaults().split)]
    split: String,
    /// Comma-separated datasets to evaluate on [default: the run's training datasets].
    #[arg(long, value_delimiter = ',')]
    datasets: Option<Vec<String>>,
    /// Which model of the run: `best` (lowest validation loss) or `last` [default: last for
    /// --model authors runs, as the authors release their last epoch, and for runs trained
    /// with `--form model_kept=last` (the paper preset); best otherwise].
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(Checkpoint::NAMES).try_map(|s| s.parse::<Checkpoint>()))]
    checkpoint: Option<Checkpoint>,
    /// Comma-separated baselines evaluated beside the model (`cv`, `ca`; empty for none).
    #[arg(long, default_value = "cv,ca", value_delimiter = ',')]
    baselines: Vec<String>,
    /// Windows per forward pass.
    #[arg(long, default_value_t = defaults().batch)]
    batch: usize,
    /// Backend: `cpu`, or `wgpu` / `cuda` with the cargo feature of the same name.
    #[arg(long, default_value_t = defaults().device)]
    device: String,
    /// The model's operations on the CPU: `fused` (its own kernels) or `burn` (the composed
    /// operations every other backend runs).
    #[arg(long, default_value = "fused", value_parser = clap::builder::PossibleValuesParser::new(Kernels::NAMES).try_map(|s| s.parse::<Kernels>()))]
    kernels: Kernels,
    /// Windows drawn as prediction plots per dataset (a seeded sample, half with a collision label).
    #[arg(long, default_value_t = defaults().plot_windows)]
    plot_windows: usize,
    /// Write no plots.
    #[arg(long)]
    no_plots: bool,
    /// Seed of the plotted windows' sample.
    #[arg(long, default_value_t = defaults().seed)]
    seed: u64,
    /// Refuse at once (exit code 1) when another evaluation of the run and split holds the lock.
    #[arg(long)]
    no_wait: bool,
    /// Print the summary rows as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Print no tables (the summary line and the plots' list stay on stderr): for scripts that
    /// print them once, with `rhp-eval compare`.
    #[arg(long, conflicts_with = "json")]
    quiet: bool,
}

impl RunCli {
    /// The library's options for these arguments.
    fn options(self) -> Result<EvalOptions, Error> {
        let baselines = Baseline::parse_list(&self.baselines)
            .map_err(|e| Error::Input(format!("--baselines: {e}")))?;
        let run = self
            .run
            .ok_or_else(|| Error::Input("--run is required".into()))?;
        Ok(EvalOptions {
            store: self.store,
            run,
            split: self.split,
            datasets: self.datasets,
            checkpoint: self.checkpoint,
            baselines,
            batch: self.batch,
            device: self.device,
            plot_windows: self.plot_windows,
            plots: !self.no_plots,
            seed: self.seed,
            wait_for_lock: !self.no_wait,
        })
    }
}

/// Arguments of `rhp-eval plot` ([`PlotOptions`]).
#[derive(Debug, Clone, Args)]
struct PlotCli {
    /// The store folder.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Run name.
    #[arg(long)]
    run: String,
    /// Split whose evaluation holds the window.
    #[arg(long, default_value = "test")]
    split: String,
    /// The window: `dataset/recording/ego_id/t0_frame` (as in `metrics.parquet`).
    #[arg(long)]
    window: String,
}

/// Several evaluated runs of one split (`compare`, `report`).
#[derive(Debug, Clone, Args)]
struct EvaluatedRunsCli {
    /// The store folder.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Comma-separated evaluated runs (their baselines are shown once, from the first run).
    #[arg(long, value_delimiter = ',', required = true)]
    runs: Vec<String>,
    /// Split.
    #[arg(long, default_value = "test")]
    split: String,
}

/// Arguments of `rhp-eval compare` ([`CompareOptions`]).
#[derive(Debug, Clone, Args)]
struct CompareCli {
    #[command(flatten)]
    evaluated: EvaluatedRunsCli,
    /// Print the rows as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Arguments of `rhp-eval report` ([`ReportOptions`]).
#[derive(Debug, Clone, Args)]
struct ReportCli {
    #[command(flatten)]
    evaluated: EvaluatedRunsCli,
    /// The page's name: `store/reports/<NAME>.html` [default: the runs joined by `+`].
    #[arg(long)]
    name: Option<String>,
}

/// Arguments of `rhp-eval seeds` ([`SeedsOptions`]).
#[derive(Debug, Clone, Args)]
struct SeedsCli {
    /// The store folder.
    #[arg(long, default_value = "store")]
    store: PathBuf,
    /// Split.
    #[arg(long, default_value = "test")]
    split: String,
    /// A method and its runs, `LABEL=RUN,RUN,...` (repeat for each method). The baselines of
    /// the first set's first run are shown once.
    #[arg(long = "set", required = true)]
    sets: Vec<String>,
    /// Write the rows as Parquet (`seed_summary`) to this file.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the rows as JSON on stdout.
    #[arg(long)]
    json: bool,
}

/// Runs the command and prints what it made; the exit code.
fn run_command(cli: EvalCli) -> Result<i32, Error> {
    match cli.command {
        None => {
            let (json, quiet) = (cli.eval.json, cli.eval.quiet);
            rhp_kernels::set_kernels(cli.eval.kernels);
            let report = run(&cli.eval.options()?)?;
            for f in &report.stage.failed {
                eprintln!("failed: {}: {}", f.unit, f.error);
            }
            eprintln!("{}", report.stage.line());
            if !report.kept.is_empty() {
                // Nothing lost: say which datasets' results stayed from the earlier evaluation.
                eprintln!(
                    "eval: kept the results of {} from the earlier evaluation in {}",
                    report.kept.join(", "),
                    report.dir.display()
                );
            }
            if !quiet {
                print_rows(&report.summary, json);
            }
            if !report.plots.is_empty() {
                eprintln!("plots:");
                for p in &report.plots {
                    eprintln!("  {}", p.display());
                }
            }
            Ok(report.stage.exit_code())
        }
        Some(EvalCommand::Plot(p)) => {
            let paths = plot_window(&PlotOptions {
                store: p.store,
                run: p.run,
                split: p.split,
                window: p.window,
            })?;
            for p in paths {
                println!("{}", p.display());
            }
            Ok(0)
        }
        Some(EvalCommand::Compare(c)) => {
            let EvaluatedRunsCli { store, runs, split } = c.evaluated;
            let rows = compare(&CompareOptions { store, runs, split })?;
            print_rows(&rows, c.json);
            Ok(0)
        }
        Some(EvalCommand::Report(r)) => {
            let EvaluatedRunsCli { store, runs, split } = r.evaluated;
            let outcome = report(&ReportOptions {
                store,
                runs,
                split,
                name: r.name,
            })?;
            println!("{}", outcome.line());
            Ok(0)
        }
        Some(EvalCommand::Seeds(s)) => {
            let rows = seeds(&SeedsOptions {
                store: s.store,
                split: s.split,
                sets: s.sets,
                out: s.out,
            })?;
            if s.json {
                println!("{}", serde_json::to_string(&rows).unwrap_or_default());
            } else {
                print!("{}", format_seed_tables(&rows));
            }
            Ok(0)
        }
    }
}

fn print_rows(rows: &[SummaryRow], json: bool) {
    if json {
        println!("{}", serde_json::to_string(rows).unwrap_or_default());
    } else {
        print!("{}", format_tables(rows));
    }
}

fn main() -> std::process::ExitCode {
    rhp_train::allocator::keep_freed_memory();
    rhp_schemas::runtime::cli::exit("rhp-eval", run_command(EvalCli::parse()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The command line with only `--run` is [`EvalOptions::new`].
    #[test]
    fn the_command_line_defaults_are_the_library_defaults() {
        let parsed = EvalCli::parse_from(["rhp-eval", "--run", "r"]);
        assert!(parsed.command.is_none() && !parsed.eval.json);
        assert_eq!(parsed.eval.kernels, Kernels::Fused);
        let options = parsed.eval.options().unwrap();
        assert_eq!(
            format!("{options:?}"),
            format!("{:?}", EvalOptions::new("store", "r"))
        );
    }

    /// Unknown names are errors of bad input (exit code 2), not panics.
    #[test]
    fn bad_names_are_input_errors() {
        let parsed = EvalCli::parse_from(["rhp-eval", "--run", "r", "--baselines", "cv,zz"]);
        let err = parsed.eval.options().unwrap_err();
        assert!(err.to_string().contains("unknown baseline `zz`"), "{err}");
        assert!(EvalCli::try_parse_from(["rhp-eval", "--run", "r", "--checkpoint", "x"]).is_err());
    }
}
