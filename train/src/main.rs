//! `rhp-train`: parses the arguments and runs the training stage.
use clap::Parser;
use rhp_train::cli::{TrainArgs, run};

fn main() {
    // `rhp-train import-authors ...`: the authors' released checkpoints as a run. Parsed on
    // its own: training's `--run` is required, which a subcommand of the same parser cannot
    // lift (`TrainArgs` declares the subcommand for `rhp-train -h`).
    if std::env::args().nth(1).as_deref() == Some("import-authors") {
        use rhp_train::authors::run::{ImportArgs, import_command};
        let import = ImportArgs::parse_from(std::env::args().skip(1));
        match import_command(&import) {
            Ok(info) => eprintln!(
                "imported the authors' {} network ({} intentions per template set, {} files)",
                info.dataset,
                info.intentions,
                info.files.len()
            ),
            Err(e) => {
                eprintln!("rhp-train import-authors: {e}");
                std::process::exit(e.exit_code());
            }
        }
        return;
    }
    let args = TrainArgs::parse();
    match run(&args) {
        Ok(summary) => {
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
        }
        Err(e) => {
            eprintln!("rhp-train: {e}");
            std::process::exit(e.exit_code());
        }
    }
}
