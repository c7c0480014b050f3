//! Prints the Markdown table of `train_log` (its schema lives in this crate) for the column
//! reference (docs/artifacts.md); the other artifacts come from
//! `cargo run -p rhp-schemas --example print_schemas`.
//!
//! `cargo run -p rhp-train --example print_train_schemas`
fn main() {
    println!("{}", rhp_train::training::train_log().markdown());
}
