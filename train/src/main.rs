//! `rhp-train`: parses the arguments and runs the training stage.
use clap::Parser;
use rhp_train::cli::{TrainArgs, run};
use std::process::ExitCode;

fn main() -> ExitCode {
    // `rhp-train import-authors ...`: the authors' released checkpoints as a run. Parsed on
    // its own: training's `--run` is required, which a subcommand of the same parser cannot
    // lift (`TrainArgs` declares the subcommand for `rhp-train -h`).
    if std::env::args().nth(1).as_deref() == Some("import-authors") {
        use rhp_train::authors::run::{ImportArgs, import_command};
        let import = ImportArgs::parse_from(std::env::args().skip(1));
        let result = import_command(&import).map(|info| {
            eprintln!(
                "imported the authors' {} network ({} intentions per template set, {} files)",
                info.dataset,
                info.intentions,
                info.files.len()
            );
            0
        });
        return rhp_schemas::cli::exit("rhp-train import-authors", result);
    }
    let args = TrainArgs::parse();
    let result = run(&args).map(|summary| {
        eprintln!(
            "done: {} steps, {} epochs, best val loss {}, {:.1} windows/s, {:.1} s",
            summary.steps,
            summary.epochs,
            summary.best_val.map_or("-".into(), |v| format!("{v:.4}")),
            summary.samples_per_s,
            summary.seconds
        );
        if args.json {
            println!("{}", serde_json::to_string(&summary).unwrap_or_default());
        }
        0
    });
    rhp_schemas::cli::exit("rhp-train", result)
}
