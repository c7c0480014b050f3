//! The store's layout, in one place: where every artifact of every stage lives. The way back,
//! from a file's place to the artifact it must be (what `rhp-check` validates), is
//! [`crate::catalog`]: it names every artifact module, which this module, below them (their
//! readers and the runtime take their folders from here), must not.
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
//!   reports/<name>.html                             a report page     (rhp-eval report)
//!   <stage>/manifest.json                           incremental runs  (every stage)
//! ```
//!
//! ```
//! use rhp_schemas::store::Store;
//! let store = Store::new("store");
//! let path = store.windows("highD", "01");
//! assert_eq!(path, std::path::Path::new("store/windows/highD/01.parquet"));
//! ```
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
/// Folder of the report pages (`rhp-eval report`).
pub const REPORTS: &str = "reports";
/// Folder of the seed summaries.
pub const ABLATION: &str = "ablation";
/// highD's per-recording metadata, below `tracks/highD/`.
pub const RECORDINGS: &str = "recordings";
/// SHRP2's per-event tables, below `tracks/SHRP2/`.
pub const EVENTS: &str = "events";

/// A run's training configuration, in `runs/<run>/`.
pub const RUN_CONFIG: &str = "config.json";
/// A run's intention endpoints (JSON), in `runs/<run>/`.
pub const RUN_INTENTIONS: &str = "intentions.json";
/// A run's `train_log` artifact, in `runs/<run>/`.
pub const RUN_LOG: &str = "train_log.parquet";
/// A run's checkpoint folders, in `runs/<run>/`.
pub const RUN_CHECKPOINTS: &str = "checkpoints";
/// The pointer to a run's newest complete checkpoint, in `runs/<run>/checkpoints/`.
pub const RUN_LATEST: &str = "latest.json";
/// A run's best model (by validation), in `runs/<run>/`.
pub const RUN_BEST: &str = "best";
/// The lock a trainer of the run holds, in `runs/<run>/`.
pub const RUN_LOCK: &str = ".lock";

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

    /// The files of `runs/<run>/` ([`RunPaths`]).
    pub fn run_files(&self, run: &str) -> RunPaths {
        RunPaths::at(self.run(run))
    }

    /// `eval/<run>/<split>/`: one evaluation's folder.
    pub fn eval(&self, run: &str, split: &str) -> PathBuf {
        self.root.join(EVAL).join(run).join(split)
    }

    /// `ablation/<name>.parquet`: a seed summary.
    pub fn ablation(&self, name: &str) -> PathBuf {
        self.root.join(ABLATION).join(parquet(name))
    }

    /// `reports/<name>.html`: a report page of several runs (`rhp-eval report`).
    pub fn report(&self, name: &str) -> PathBuf {
        self.root.join(REPORTS).join(format!("{name}.html"))
    }

    /// `<stage>/`: where a stage keeps its manifest and lock.
    pub fn stage_dir(&self, stage: &str) -> PathBuf {
        self.root.join(stage)
    }
}

/// The names inside one training run's folder (`runs/<run>/`), in one place for the trainer
/// that writes them, the evaluation that reads them and `rhp-check` that validates them.
///
/// ```
/// use rhp_schemas::store::Store;
/// let run = Store::new("store").run_files("demo");
/// assert_eq!(run.latest(), std::path::Path::new("store/runs/demo/checkpoints/latest.json"));
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunPaths {
    root: PathBuf,
}

impl RunPaths {
    /// The run whose folder is `root` (nothing is read or created), for callers that found the
    /// folder themselves (walking `runs/`); [`Store::run_files`] otherwise.
    pub fn at(root: impl Into<PathBuf>) -> Self {
        RunPaths { root: root.into() }
    }

    /// The run's folder, `runs/<run>/`.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `config.json`: the training configuration.
    pub fn config(&self) -> PathBuf {
        self.root.join(RUN_CONFIG)
    }

    /// `intentions.json`: the intention endpoints the run trained with.
    pub fn intentions(&self) -> PathBuf {
        self.root.join(RUN_INTENTIONS)
    }

    /// `train_log.parquet`: the `train_log` artifact.
    pub fn log(&self) -> PathBuf {
        self.root.join(RUN_LOG)
    }

    /// `checkpoints/`: one folder per checkpoint.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join(RUN_CHECKPOINTS)
    }

    /// `checkpoints/latest.json`: which checkpoint folder is the newest complete one.
    pub fn latest(&self) -> PathBuf {
        self.checkpoints().join(RUN_LATEST)
    }

    /// `best/`: the best model by validation.
    pub fn best(&self) -> PathBuf {
        self.root.join(RUN_BEST)
    }

    /// `.lock`: held by the run's trainer.
    pub fn lock(&self) -> PathBuf {
        self.root.join(RUN_LOCK)
    }
}

/// What makes the artifacts a stage reads when they are missing: one message per missing input,
/// each naming the path and the command that makes it, shared by every stage so that the same
/// cause reads the same (and exits 2, bad input) everywhere.
impl Store {
    /// Checks that the store exists as a folder, for the stages that read it: a missing store
    /// names the command that starts one, a file in its place says so.
    pub fn require(&self) -> crate::Result<()> {
        self.require_not_file()?;
        if !self.root.exists() {
            return Err(crate::Error::usage(format!(
                "{}: no such store (rhp-ingest highd --raw RAW --store {} makes one)",
                self.root.display(),
                self.root.display()
            )));
        }
        Ok(())
    }

    /// Checks that the store is not a file, for the stage that creates it (rhp-ingest).
    pub fn require_not_file(&self) -> crate::Result<()> {
        match std::fs::metadata(&self.root) {
            Ok(m) if !m.is_dir() => Err(crate::Error::usage(format!(
                "{}: the store is a file, not a folder (--store names the store's folder)",
                self.root.display()
            ))),
            _ => Ok(()),
        }
    }

    /// The error for a dataset without tracks: `tracks/<dataset>/` and the ingest that makes it.
    pub fn no_tracks(&self, dataset: crate::enums::Dataset) -> crate::Error {
        crate::Error::usage(format!(
            "{}: no tracks of {dataset} (rhp-ingest {} --raw RAW --store {} makes them)",
            self.tracks_dir(dataset.as_str()).display(),
            dataset.as_str().to_lowercase(),
            self.root.display()
        ))
    }

    /// The error for a store without tracks of any dataset.
    pub fn no_tracks_at_all(&self) -> crate::Error {
        crate::Error::usage(format!(
            "{}: no tracks of any dataset (rhp-ingest highd --raw RAW --store {} makes them, or rhp-ingest shrp2)",
            self.root.join(TRACKS).display(),
            self.root.display()
        ))
    }

    /// The error for a dataset without windows: `windows/<dataset>/` and the command that makes
    /// them.
    pub fn no_windows(&self, dataset: &str) -> crate::Error {
        crate::Error::usage(format!(
            "{}: no windows of {dataset} (rhp-features --store {} --datasets {dataset} makes them)",
            self.windows_dir(dataset).display(),
            self.root.display()
        ))
    }

    /// The error for intentions `name` that do not exist, listing those that do.
    pub fn no_intentions(&self, name: &str) -> crate::Error {
        let have = names_in(&self.root.join(INTENTIONS), |p| {
            p.extension().is_some_and(|e| e == "parquet")
        });
        crate::Error::usage(format!(
            "{}: no such intentions ({}; rhp-cluster --store {} --datasets highD --k K makes them)",
            self.intentions(name).display(),
            existing(&have),
            self.root.display()
        ))
    }

    /// The error for run `name` that does not exist, listing the runs that do.
    pub fn no_run(&self, name: &str) -> crate::Error {
        let have = names_in(&self.runs_dir(), |p| p.is_dir());
        crate::Error::usage(format!(
            "{}: no such run ({}; rhp-train --store {} --run {name} trains it)",
            self.run(name).display(),
            existing(&have),
            self.root.display()
        ))
    }

    /// The names (file stems, hidden entries aside) of the entries of `dir` that `keep` takes,
    /// sorted; empty where `dir` cannot be read.
    pub fn names_in(dir: &Path, keep: impl Fn(&Path) -> bool) -> Vec<String> {
        names_in(dir, keep)
    }
}

fn names_in(dir: &Path, keep: impl Fn(&Path) -> bool) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| keep(p))
        .filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .filter(|n| !n.starts_with('.') && !n.starts_with('_'))
        .collect();
    names.sort();
    names
}

/// `these exist: a, b` or `none exist`.
fn existing(names: &[String]) -> String {
    if names.is_empty() {
        "none exist".to_string()
    } else {
        format!("these exist: {}", names.join(", "))
    }
}

fn parquet(stem: &str) -> String {
    format!("{stem}.parquet")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The errors for missing inputs name the path, list what exists and are bad input.
    #[test]
    fn missing_inputs_name_what_exists() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("s");
        let store = Store::new(&root);
        let err = store.require().unwrap_err();
        assert!(err.is_bad_input());
        assert!(err.to_string().contains("no such store"), "{err}");
        std::fs::write(&root, b"x").unwrap();
        let err = store.require().unwrap_err().to_string();
        assert!(err.contains("the store is a file"), "{err}");
        assert!(store.require_not_file().is_err());
        std::fs::remove_file(&root).unwrap();
        assert!(store.require_not_file().is_ok());
        for name in ["b", "a"] {
            let path = store.intentions(name);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, b"").unwrap();
        }
        std::fs::write(root.join(INTENTIONS).join("notes.txt"), b"").unwrap();
        let err = store.no_intentions("c").to_string();
        assert!(
            err.contains("no such intentions (these exist: a, b;"),
            "{err}"
        );
        let err = store.no_run("r").to_string();
        assert!(err.contains("no such run (none exist;"), "{err}");
        std::fs::create_dir_all(store.run("r1")).unwrap();
        let err = store.no_run("r").to_string();
        assert!(err.contains("(these exist: r1;"), "{err}");
        let err = store.no_tracks(crate::enums::Dataset::Shrp2).to_string();
        assert!(err.contains("rhp-ingest shrp2 --raw RAW"), "{err}");
    }
}
