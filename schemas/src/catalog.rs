//! The way back from a file's place in the store to the artifact it must be (what `rhp-check`
//! validates). It sits above every artifact module because it names them all; the layout itself
//! ([`crate::store`]) sits below them, so that their readers and the runtime can take their
//! folders from it without a circle.
//!
//! ```
//! use rhp_schemas::{catalog, store::Store};
//! let store = Store::new("store");
//! let path = store.windows("highD", "01");
//! let rel = path.strip_prefix(store.root()).unwrap();
//! let artifact = catalog::artifact_at(rel, &rhp_schemas::features::windows_schema(8)).unwrap();
//! assert_eq!(artifact.tag(), "windows/1");
//! ```
use crate::artifact::Artifact;
use crate::store::{
    ABLATION, EVAL, EVENTS, INTENTIONS, RECORDINGS, RISK, RUN_LOG, RUNS, TRACKS, WINDOWS,
};
use crate::{evaluation, events, features, intentions, runs, tracks};
use std::path::Path;

/// The artifact a Parquet file at `relative` (a path inside the store) must be, from its
/// place; windows take their neighbour count and layout (`windows` or `windows_keys`, by the
/// schema tag) from the file's own `schema`. `None` for a
/// place no artifact lives at.
pub fn artifact_at(relative: &Path, schema: &arrow::datatypes::Schema) -> Option<Artifact> {
    let parts: Vec<String> = relative
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let parts: Vec<&str> = parts.iter().map(String::as_str).collect();
    match parts.as_slice() {
        [TRACKS, _, _] => Some(tracks::tracks()),
        [TRACKS, "highD", RECORDINGS, _] => Some(tracks::recordings()),
        [TRACKS, "SHRP2", EVENTS, _] => Some(events::events()),
        [RISK, _, _] => Some(features::risk()),
        [WINDOWS, _, _] => features::windows_neighbours(schema).map(|n| {
            // The keys layout by its tag (the same folder holds either layout).
            let tag = schema.metadata().get(crate::artifact::SCHEMA_KEY);
            if tag.is_some_and(|t| t.starts_with("windows_keys/")) {
                features::windows_keys(n)
            } else {
                features::windows(n)
            }
        }),
        [INTENTIONS, _] => Some(intentions::intentions()),
        [RUNS, _, RUN_LOG] => Some(runs::train_log()),
        [EVAL, _, _, "predictions.parquet"] => Some(evaluation::predictions()),
        [EVAL, _, _, "metrics.parquet"] => Some(evaluation::metrics()),
        [EVAL, _, _, "summary.parquet"] => Some(evaluation::summary()),
        [ABLATION, _] => Some(evaluation::seed_summary()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::Store;

    /// Every path the store names is where `artifact_at` finds the artifact it holds.
    #[test]
    fn every_named_path_decodes_to_its_artifact() {
        let store = Store::new("/s");
        let w = features::windows_schema(3);
        let cases = [
            (store.tracks("highD", "01"), tracks::tracks()),
            (store.recordings("01"), tracks::recordings()),
            (store.events("Crash"), events::events()),
            (store.risk("SHRP2", "Crash"), features::risk()),
            (store.windows("highD", "01"), features::windows(3)),
            (store.intentions("highD-k100"), intentions::intentions()),
            (
                store.run("demo").join("train_log.parquet"),
                runs::train_log(),
            ),
            (
                store.eval("demo", "test").join("summary.parquet"),
                evaluation::summary(),
            ),
            (store.ablation("highD"), evaluation::seed_summary()),
        ];
        for (path, artifact) in cases {
            let rel = path.strip_prefix(store.root()).unwrap();
            let got = artifact_at(rel, &w).map(|a| a.tag());
            assert_eq!(got, Some(artifact.tag()), "{}", path.display());
        }
        assert_eq!(
            store.windows("highD", "01"),
            Path::new("/s/windows/highD/01.parquet")
        );
        assert!(artifact_at(Path::new("runs/demo/config.json"), &w).is_none());
    }
}
