//! Prints the Markdown table of every artifact (the column reference, docs/artifacts.md).
//!
//! `cargo run -p rhp-schemas --example print_schemas`
fn main() {
    for artifact in rhp_schemas::artifacts() {
        println!("{}", artifact.markdown());
    }
}
