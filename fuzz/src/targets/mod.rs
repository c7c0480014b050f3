//! The fuzz targets, one per reader, each with its pristine inputs made once.
use crate::Target;
use std::path::{Path, PathBuf};

pub mod checkpoints;
pub mod highd;
pub mod intentions;
pub mod shrp2;
pub mod tracks;
pub mod windows;

/// Every target's name, in the order `all` runs them.
pub const NAMES: [&str; 8] = [
    "highd",
    "shrp2-h5",
    "shrp2-csv",
    "shrp2-parquet",
    "tracks",
    "windows",
    "intentions",
    "checkpoints",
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
        "shrp2-h5" => Box::new(shrp2::Shrp2Target::new(fixtures, setup, shrp2::Format::H5)?),
        "shrp2-csv" => Box::new(shrp2::Shrp2Target::new(
            fixtures,
            setup,
            shrp2::Format::Csv,
        )?),
        "shrp2-parquet" => Box::new(shrp2::Shrp2Target::new(
            fixtures,
            setup,
            shrp2::Format::Parquet,
        )?),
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

/// The first non-finite value of `values`, as a message.
pub(crate) fn first_non_finite<'a>(
    columns: impl IntoIterator<Item = (&'a str, &'a [f64])>,
) -> Option<String> {
    for (name, v) in columns {
        if let Some((row, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Some(format!("accepted, but `{name}` row {row} is {x}"));
        }
    }
    None
}
