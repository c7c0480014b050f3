//! `rhp-eval`: parses the arguments and runs the evaluation stage.
use clap::Parser;
use rhp_train::eval::cli::{EvalArgs, Outcome, run_command};
use rhp_train::eval::tables::format_tables;

fn main() {
    rhp_train::allocator::keep_freed_memory();
    let args = EvalArgs::parse();
    let json = match &args.command {
        None => args.eval.json,
        Some(rhp_train::eval::cli::EvalCommand::Compare(c)) => c.json,
        Some(rhp_train::eval::cli::EvalCommand::Seeds(s)) => s.json,
        Some(_) => false,
    };
    let code = match run_command(&args) {
        Ok(Outcome::Evaluated(report)) => {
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
        Ok(Outcome::Plotted(paths)) => {
            for p in paths {
                println!("{}", p.display());
            }
            0
        }
        Ok(Outcome::Compared(rows)) => {
            print_rows(&rows, json);
            0
        }
        Ok(Outcome::Seeds(rows)) => {
            if json {
                println!("{}", serde_json::to_string(&rows).unwrap_or_default());
            } else {
                print!("{}", rhp_train::eval::seeds::format_seed_tables(&rows));
            }
            0
        }
        Err(e) => {
            eprintln!("rhp-eval: {e}");
            e.exit_code()
        }
    };
    std::process::exit(code);
}

fn print_rows(rows: &[rhp_train::eval::stage::SummaryRow], json: bool) {
    if json {
        println!("{}", serde_json::to_string(rows).unwrap_or_default());
    } else {
        print!("{}", format_tables(rows));
    }
}
