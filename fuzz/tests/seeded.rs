//! The seeded subset of the fuzz drivers (bench/fuzz/run.sh runs the full ones in release):
//! a few dozen cases of every reader, each of which must end in an error naming one of the
//! case's files or in a valid output; no panic, no unnamed error, no invalid output, no case
//! over the time limit. Each reader must also reject a good share of its mutations (a driver
//! whose mutations all pass tests nothing) and accept some (one whose mutations all fail
//! exercises only the first check).
use rhp_fuzz::{RunOptions, run, targets};
use std::time::Duration;

fn fuzz(name: &str, cases: u64) {
    let dir = tempfile::tempdir().unwrap();
    let target = targets::build(
        name,
        &dir.path().join("setup"),
        &targets::default_fixtures(),
    )
    .unwrap_or_else(|e| panic!("{name}: {e}"));
    let report = run(
        target.as_ref(),
        &RunOptions {
            cases,
            first_case: 0,
            seed: 2026,
            time_limit: Duration::from_secs(60),
            jobs: 1,
            work: dir.path().join("work"),
            max_listed: 5,
        },
    )
    .unwrap();
    eprintln!("{}", report.line());
    assert!(report.clean(), "{name}: {:#?}", report.findings);
    assert_eq!(report.cases, cases);
    assert!(
        report.rejected >= cases / 4 && report.accepted >= 1,
        "{name}: {} rejected, {} accepted of {cases}",
        report.rejected,
        report.accepted
    );
}

#[test]
fn highd() {
    fuzz("highd", 60);
}

#[test]
fn shrp2_h5() {
    fuzz("shrp2-h5", 40);
}

#[test]
fn shrp2_csv() {
    fuzz("shrp2-csv", 40);
}

#[test]
fn shrp2_parquet() {
    fuzz("shrp2-parquet", 40);
}

#[test]
fn tracks() {
    fuzz("tracks", 30);
}

#[test]
fn windows() {
    fuzz("windows", 40);
}

#[test]
fn intentions() {
    fuzz("intentions", 80);
}

#[test]
fn checkpoints() {
    fuzz("checkpoints", 60);
}
