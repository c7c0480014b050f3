//! The fuzz targets, one per reader, each with its pristine inputs made once.
use crate::Target;
use rhp_ingest::shrp2::table::Format;
use std::path::{Path, PathBuf};

pub mod checkpoints;
pub mod highd;
pub mod intentions;
pub mod shrp2;
pub mod tracks;
pub mod windows;

/// Every target's name, in the order `all` runs them (the slowest last).
pub const NAMES: [&str; 8] = [
    "highd",
    "shrp2-h5",
    "shrp2-csv",
    "shrp2-parquet",
    "intentions",
    "checkpoints",
    "windows",
    "tracks",
];

/// The SHRP2 fixtures (pandas-written `.h5` stores, their CSV exports and a metadata file)
/// of the ingest tests.
pub fn default_fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../ingest/tests/fixtures/shrp2")
}

/// Builds the target `name`, making its pristine inputs under `setup` (a folder of its own).
pub fn build(name: &str, setup: &Path, fixtures: &Path) -> Result<Box<dyn Target>, String> {
    std::fs::create_dir_all(setup).map_err(|e| format!("{}: {e}", setup.display()))?;
    Ok(match name {
        "highd" => Box::new(highd::HighdTarget::new(setup)?),
        "shrp2-h5" => Box::new(shrp2::Shrp2Target::new(fixtures, setup, Format::H5)?),
        "shrp2-csv" => Box::new(shrp2::Shrp2Target::new(fixtures, setup, Format::Csv)?),
        "shrp2-parquet" => Box::new(shrp2::Shrp2Target::new(fixtures, setup, Format::Parquet)?),
        "tracks" => Box::new(tracks::TracksTarget::new(setup)?),
        "windows" => Box::new(windows::WindowsTarget::new(setup)?),
        "intentions" => Box::new(intentions::IntentionsTarget::new(setup)?),
        "checkpoints" => Box::new(checkpoints::CheckpointsTarget::new(setup)?),
        other => {
            return Err(format!(
                "unknown reader `{other}` (expected one of {})",
                NAMES.join(", ")
            ));
        }
    })
}

/// Reads a file, with the path in the error.
pub(crate) fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// Writes a file (creating its folder), panicking on failure: the scratch folder is the
/// driver's own, and a failed write there is the machine's fault, not the reader's.
pub(crate) fn put(path: &Path, bytes: &[u8]) {
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent)
            .unwrap_or_else(|e| panic!("fuzz scratch {}: {e}", parent.display()));
    }
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("fuzz scratch {}: {e}", path.display()));
}

/// The first non-finite float of `tracks` rows, as a message.
pub(crate) fn tracks_non_finite(t: &rhp_schemas::tracks::TrackRows) -> Option<String> {
    let columns: [(&str, &[f64]); 10] = [
        ("t", &t.t),
        ("x", &t.x),
        ("y", &t.y),
        ("vx", &t.vx),
        ("vy", &t.vy),
        ("ax", &t.ax),
        ("ay", &t.ay),
        ("heading", &t.heading),
        ("length", &t.length),
        ("width", &t.width),
    ];
    columns.iter().find_map(|(name, v)| {
        let (row, x) = v.iter().enumerate().find(|(_, x)| !x.is_finite())?;
        Some(format!("accepted, but `{name}` row {row} is {x}"))
    })
}

/// The seeded subset of the fuzz drivers (bench/fuzz/run.sh runs the full ones in release):
/// a few dozen cases of every reader, each of which must end in an error naming one of the
/// case's files or in a valid output; no panic, no unnamed error, no invalid output, no case
/// over the time limit. Each reader must also reject a good share of its mutations (a driver
/// whose mutations all pass tests nothing) and accept some (one whose mutations all fail
/// exercises only the first check).
#[cfg(test)]
mod seeded {
    use crate::{RunOptions, run};
    use std::time::Duration;

    /// One job, a 60 s limit per case, progress off: `cases` cases from `first_case` of `seed`.
    fn options(cases: u64, first_case: u64, seed: u64, work: std::path::PathBuf) -> RunOptions {
        RunOptions {
            cases,
            first_case,
            seed,
            time_limit: Duration::from_secs(60),
            jobs: 1,
            work,
            max_listed: 5,
            progress_every: 0,
        }
    }

    fn fuzz(name: &str, cases: u64) {
        let _shared = crate::PANIC_COUNTERS
            .read()
            .unwrap_or_else(|p| p.into_inner());
        let dir = tempfile::tempdir().unwrap();
        let target = super::build(name, &dir.path().join("setup"), &super::default_fixtures())
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let report = run(
            target.as_ref(),
            &options(cases, 0, 2026, dir.path().join("work")),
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

    /// The cases of `bench/fuzz/run.sh` (seed 20) that panicked before their fixes: a lone `"`
    /// in a highD number (polars), corrupt BYTE_STREAM_SPLIT pages of an intentions file
    /// (parquet 60.2), a run's `config.json` that builds no model (burn's constructors), and
    /// windows files on which parquet 60.2 panics on the loader's reader threads (a negative
    /// column start, a dictionary page missing). Each must now be an error naming the file;
    /// the windows cases must still reach the decoder's panic, inside the loader's guard.
    #[test]
    fn cases_that_panicked_are_errors_now() {
        let _shared = crate::PANIC_COUNTERS
            .read()
            .unwrap_or_else(|p| p.into_inner());
        for (name, cases) in [
            ("highd", &[47544u64][..]),
            ("intentions", &[4960, 8700, 9228, 9834][..]),
            // 4770 was one too; a case mutates the fixture run's bytes, and its `config.json`
            // has since gained fields (the clipping scope, the authors' section, the loss's
            // offset, the position MSE), so that case now mutates another byte and is accepted.
            // 9557 still reaches Burn's constructors inside the guard.
            ("checkpoints", &[3902, 3931, 6026, 9557, 9941][..]),
            (
                "windows",
                &[6478, 22990, 30295, 36285, 72031, 76389, 81610][..],
            ),
        ] {
            let dir = tempfile::tempdir().unwrap();
            let target =
                super::build(name, &dir.path().join("setup"), &super::default_fixtures()).unwrap();
            for &case in cases {
                let report = run(
                    target.as_ref(),
                    &options(1, case, 20, dir.path().join("work")),
                )
                .unwrap();
                assert!(
                    report.clean() && report.rejected == 1,
                    "{name} case {case}: {report:?}"
                );
                // Another test's reader beside this one may add to the count, never take away.
                if name == "windows" {
                    assert!(report.guarded_panics >= 1, "{name} case {case}: {report:?}");
                }
            }
        }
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
}
