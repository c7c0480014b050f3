//! Prints the Markdown table of the training and evaluation artifacts (`train_log`,
//! `predictions`, `metrics`, `summary`) for the README's column reference.
//!
//! `cargo run -p rhp-train --example print_train_schemas`
fn main() {
    println!("{}", rhp_train::training::train_log().markdown());
    for artifact in rhp_train::eval::artifacts() {
        println!("{}", artifact.markdown());
    }
}
