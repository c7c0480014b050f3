//! The store's layout, in one place: where every artifact of every stage lives, and the way
//! back from a file's place to the artifact it must be (what `rhp-check` validates).
//!
//! ```text
//! store/
//!   tracks/<dataset>/<recording>.parquet            tracks            (rhp-ingest)
//!   tracks/highD/recordings/<recording>.parquet     recordings        (rhp-ingest)
//!   tracks/SHRP2/events/<table>.parquet             events            (rhp-ingest)
//!   risk/<dataset>/<recording>.parquet              risk              (rhp-features)
//!   windows/<dataset>/<recording>.parquet           windows           (rhp-features)
//!   intentions/<name>.parquet                       intentions        (rhp-cluster)
//!   runs/<run>/train_log.parquet, config.json, ...  a training run    (rhp-train)
//!   eval/<run>/<split>/{predictions,metrics,summary}.parquet          (rhp-eval)
//!   ablation/<name>.parquet                         seed summaries    (rhp-eval seeds)
//!   <stage>/manifest.json                           incremental runs  (every stage)
//! ```
//!
//! ```
//! use rhp_schemas::store::Store;
//! let store = Store::new("store");
//! let path = store.windows("highD", "01");
//! assert_eq!(path, std::path::Path::new("store/windows/highD/01.parquet"));
//! let rel = path.strip_prefix(store.root()).unwrap();
//! let artifact = Store::artifact_at(rel, &rhp_schemas::features::windows_schema(8)).unwrap();
//! assert_eq!(artifact.tag(), "windows/1");
//! ```
use crate::artifact::Artifact;
use crate::{evaluation, events, features, intentions, runs, tracks};
use std::path::{Path, PathBuf};

/// Folder of the `tracks` artifacts (and of the ingest's manifest).
pub const TRACKS: &str = "tracks";
/// Folder of the `risk` artifacts.
pub const RISK: &str = "risk";
/// Folder of the `windows` artifacts.
pub const WINDOWS: &str = "windows";
/// Folder of the `intentions` artifacts.
pub const INTENTIONS: &str = "intentions";
/// Folder of the training runs.
pub const RUNS: &str = "runs";
/// Folder of the evaluations.
pub const EVAL: &str = "eval";
/// Folder of the seed summaries.
pub const ABLATION: &str = "ablation";
/// highD's per-recording metadata, below `tracks/highD/`.
pub const RECORDINGS: &str = "recordings";
/// SHRP2's per-event tables, below `tracks/SHRP2/`.
pub const EVENTS: &str = "events";

/// A store root and the path of every artifact below it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Store {
    root: PathBuf,
}

impl Store {
    /// The store at `root` (nothing is read or created).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Store { root: root.into() }
    }

    /// The store's root folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `tracks/<dataset>/`.
    pub fn tracks_dir(&self, dataset: &str) -> PathBuf {
        self.root.join(TRACKS).join(dataset)
    }

    /// `tracks/<dataset>/<recording>.parquet`.
    pub fn tracks(&self, dataset: &str, recording: &str) -> PathBuf {
        self.tracks_dir(dataset).join(parquet(recording))
    }

    /// `tracks/highD/recordings/<recording>.parquet`: a highD recording's metadata.
    pub fn recordings(&self, recording: &str) -> PathBuf {
        self.tracks_dir(crate::enums::Dataset::HighD.as_str())
            .join(RECORDINGS)
            .join(parquet(recording))
    }

    /// `tracks/SHRP2/events/<table>.parquet`: the events of one SHRP2 table.
    pub fn events(&self, table: &str) -> PathBuf {
        self.tracks_dir(crate::enums::Dataset::Shrp2.as_str())
            .join(EVENTS)
            .join(parquet(table))
    }

    /// `risk/<dataset>/`.
    pub fn risk_dir(&self, dataset: &str) -> PathBuf {
        self.root.join(RISK).join(dataset)
    }

    /// `risk/<dataset>/<recording>.parquet`.
    pub fn risk(&self, dataset: &str, recording: &str) -> PathBuf {
        self.risk_dir(dataset).join(parquet(recording))
    }

    /// `windows/<dataset>/`.
    pub fn windows_dir(&self, dataset: &str) -> PathBuf {
        self.root.join(WINDOWS).join(dataset)
    }

    /// `windows/<dataset>/<recording>.parquet`.
    pub fn windows(&self, dataset: &str, recording: &str) -> PathBuf {
        self.windows_dir(dataset).join(parquet(recording))
    }

    /// `intentions/<name>.parquet`.
    pub fn intentions(&self, name: &str) -> PathBuf {
        self.root.join(INTENTIONS).join(parquet(name))
    }

    /// `runs/`.
    pub fn runs_dir(&self) -> PathBuf {
        self.root.join(RUNS)
    }

    /// `runs/<run>/`: one training run's folder.
    pub fn run(&self, run: &str) -> PathBuf {
        self.runs_dir().join(run)
    }

    /// `eval/<run>/<split>/`: one evaluation's folder.
    pub fn eval(&self, run: &str, split: &str) -> PathBuf {
        self.root.join(EVAL).join(run).join(split)
    }

    /// `ablation/<name>.parquet`: a seed summary.
    pub fn ablation(&self, name: &str) -> PathBuf {
        self.root.join(ABLATION).join(parquet(name))
    }

    /// `<stage>/`: where a stage keeps its manifest and lock.
    pub fn stage_dir(&self, stage: &str) -> PathBuf {
        self.root.join(stage)
    }

    /// The artifact a Parquet file at `relative` (a path inside the store) must be, from its
    /// place; windows take their neighbour count from the file's own `schema`. `None` for a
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
            [WINDOWS, _, _] => features::windows_neighbours(schema).map(features::windows),
            [INTENTIONS, _] => Some(intentions::intentions()),
            [RUNS, _, "train_log.parquet"] => Some(runs::train_log()),
            [EVAL, _, _, "predictions.parquet"] => Some(evaluation::predictions()),
            [EVAL, _, _, "metrics.parquet"] => Some(evaluation::metrics()),
            [EVAL, _, _, "summary.parquet"] => Some(evaluation::summary()),
            [ABLATION, _] => Some(evaluation::seed_summary()),
            _ => None,
        }
    }
}

fn parquet(stem: &str) -> String {
    format!("{stem}.parquet")
}

#[cfg(test)]
mod tests {
    use super::*;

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
            let got = Store::artifact_at(rel, &w).map(|a| a.tag());
            assert_eq!(got, Some(artifact.tag()), "{}", path.display());
        }
        assert_eq!(
            store.windows("highD", "01"),
            Path::new("/s/windows/highD/01.parquet")
        );
        assert!(Store::artifact_at(Path::new("runs/demo/config.json"), &w).is_none());
    }
}
