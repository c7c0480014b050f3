//! `rhp-eval`: parses the arguments and runs the evaluation stage.
use clap::Parser;
use rhp_train::eval::cli::{EvalArgs, Outcome, run_command};
use rhp_train::eval::tables::format_tables;

fn main() -> std::process::ExitCode {
    rhp_train::allocator::keep_freed_memory();
    let args = EvalArgs::parse();
    let json = match &args.command {
        None => args.eval.json,
        Some(rhp_train::eval::cli::EvalCommand::Compare(c)) => c.json,
        Some(rhp_train::eval::cli::EvalCommand::Seeds(s)) => s.json,
        Some(_) => false,
    };
    let result = run_command(&args).map(|outcome| match outcome {
        Outcome::Evaluated(report) => {
            eprintln!("{}", report.stage.line());
            print_rows(&report.summary, json);
            if !report.plots.is_empty() {
                eprintln!("plots:");
                for p in &report.plots {
                    eprintln!("  {}", p.display());
                }
            }
            report.stage.exit_code()
        }
        Outcome::Plotted(paths) => {
            for p in paths {
                println!("{}", p.display());
            }
            0
        }
        Outcome::Compared(rows) => {
            print_rows(&rows, json);
            0
        }
        Outcome::Seeds(rows) => {
            if json {
                println!("{}", serde_json::to_string(&rows).unwrap_or_default());
            } else {
                print!("{}", rhp_train::eval::seeds::format_seed_tables(&rows));
            }
            0
        }
    });
    rhp_schemas::cli::exit("rhp-eval", result)
}

fn print_rows(rows: &[rhp_train::eval::stage::SummaryRow], json: bool) {
    if json {
        println!("{}", serde_json::to_string(rows).unwrap_or_default());
    } else {
        print!("{}", format_tables(rows));
    }
}
