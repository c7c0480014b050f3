//! `rhp-check`: validates a store, for users who copied one from elsewhere or suspect damage.
//!
//! For every stage folder of the store (`tracks`, `risk`, `windows`, `intentions` and any other
//! folder holding a `_manifest.json`):
//! - the manifest parses, and every output it records exists with the recorded size, BLAKE3
//!   hash and row count (the Parquet footer's and the rows actually decoded);
//! - every Parquet file matches its artifact's schema (tag, columns, types; by its place in the
//!   store), decodes completely, and is recorded in the manifest;
//! - inputs a unit recorded from another stage of the store still have the hash it was made
//!   from (otherwise the output is stale);
//! - `windows` files keep the invariants of [`windows`]; no temporary file of a killed run is
//!   left.
//!
//! `eval/` is a stage folder of `rhp-eval`. The training runs (`runs/<run>/`, no manifest) are
//! checked apart: `config.json`, the checkpoint `latest.json` names and `train_log.parquet`.
//! Any other top-level folder without a manifest is listed as not checked.
//!
//! ```no_run
//! let report = rhp_check::check_store(std::path::Path::new("store")).unwrap();
//! print!("{}", report.text());
//! std::process::exit(report.exit_code());
//! ```
#![deny(missing_docs)]

pub mod windows;

/// rhp-check fails only as the store fails (a store path that is not a folder, an unreadable
/// folder): its error is the store's.
pub use rhp_schemas::{Error, Result};

use arrow::array::RecordBatch;
use rhp_schemas::artifact::SCHEMA_KEY;
use rhp_schemas::runtime::atomic::TEMP_MARKER;
use rhp_schemas::runtime::manifest::{FileRecord, MANIFEST_FILE, Manifest, hash_file};
use rhp_schemas::runtime::parquet_io::{key_value, open_unverified};
use rhp_schemas::store::RunPaths;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Stage folders checked even without a manifest (their files are then reported unrecorded).
pub const STAGES: [&str; 4] = [
    rhp_schemas::store::TRACKS,
    rhp_schemas::store::RISK,
    rhp_schemas::store::WINDOWS,
    rhp_schemas::store::INTENTIONS,
];

/// At most this many problems are listed per file (the rest are counted).
pub const MAX_PROBLEMS_PER_FILE: usize = 20;

/// What was found about one file of the store.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FileReport {
    /// Path relative to the store (`windows/highD/01.parquet`).
    pub path: String,
    /// The artifact's schema tag (`windows/1`) when known.
    pub artifact: Option<String>,
    /// Rows decoded, for Parquet files that decoded.
    pub rows: Option<u64>,
    /// What is wrong; empty when the file is sound.
    pub problems: Vec<String>,
}

impl FileReport {
    fn new(path: String) -> Self {
        FileReport {
            path,
            artifact: None,
            rows: None,
            problems: Vec::new(),
        }
    }

    fn problem(&mut self, message: impl Into<String>) {
        self.problems.push(message.into());
    }
}

/// The result of checking a store.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// The store root.
    pub store: PathBuf,
    /// Every file checked (manifests included), sorted by path.
    pub files: Vec<FileReport>,
    /// Top-level folders that are neither stage folders nor `runs/` and were not checked.
    pub not_checked: Vec<String>,
}

impl Report {
    /// Number of problems over all files.
    pub fn problems(&self) -> usize {
        self.files.iter().map(|f| f.problems.len()).sum()
    }

    /// Whether no problem was found.
    pub fn is_clean(&self) -> bool {
        self.problems() == 0
    }

    /// The exit code: 0 clean, 1 problems.
    pub fn exit_code(&self) -> i32 {
        if self.is_clean() { 0 } else { 1 }
    }

    /// The report for humans: one line per file (`ok` or `FAIL` with every problem), then a
    /// summary line.
    pub fn text(&self) -> String {
        let mut out = String::new();
        for f in &self.files {
            let what = match (&f.artifact, f.rows) {
                (Some(a), Some(r)) => format!(" ({a}, {r} rows)"),
                (Some(a), None) => format!(" ({a})"),
                _ => String::new(),
            };
            if f.problems.is_empty() {
                out.push_str(&format!("ok   {}{what}\n", f.path));
            } else {
                out.push_str(&format!("FAIL {}{what}\n", f.path));
                for p in &f.problems {
                    out.push_str(&format!("     {}: {p}\n", f.path));
                }
            }
        }
        let bad = self.files.iter().filter(|f| !f.problems.is_empty()).count();
        out.push_str(&format!(
            "{}: {} files checked, {} with problems, {} problems",
            self.store.display(),
            self.files.len(),
            bad,
            self.problems()
        ));
        if !self.not_checked.is_empty() {
            out.push_str(&format!(
                "; not checked (no manifest): {}",
                self.not_checked.join(", ")
            ));
        }
        out.push('\n');
        out
    }
}

/// Every file below `dir`, as paths relative to `root`, sorted.
fn walk(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let entries = std::fs::read_dir(dir).map_err(|source| Error::io(dir.to_path_buf(), source))?;
    for entry in entries {
        let entry = entry.map_err(|source| Error::io(dir.to_path_buf(), source))?;
        let path = entry.path();
        if path.is_dir() {
            walk(root, &path, out)?;
        } else if let Ok(rel) = path.strip_prefix(root) {
            out.push(rel.to_path_buf());
        }
    }
    out.sort();
    Ok(())
}

/// Checks the store at `store`. Problems found are in the report; an error means the store
/// could not be checked at all (not a folder, unreadable).
pub fn check_store(store: &Path) -> Result<Report> {
    // The same messages as every stage's for a missing store or a file in its place.
    rhp_schemas::store::Store::new(store).require()?;
    let mut top: Vec<(String, PathBuf)> = Vec::new();
    let mut not_checked = Vec::new();
    let entries =
        std::fs::read_dir(store).map_err(|source| Error::io(store.to_path_buf(), source))?;
    for entry in entries {
        let entry = entry.map_err(|source| Error::io(store.to_path_buf(), source))?;
        let path = entry.path();
        if !path.is_dir() {
            continue;
        }
        let name = entry.file_name().to_string_lossy().into_owned();
        if name == rhp_schemas::store::RUNS {
            // Checked on their own below: a run has no manifest.
            continue;
        }
        if path.join(MANIFEST_FILE).is_file() || STAGES.contains(&name.as_str()) {
            top.push((name, path));
        } else {
            not_checked.push(name);
        }
    }
    top.sort();
    not_checked.sort();

    // Every output recorded by any manifest, by store-relative path: (manifest, unit, record).
    let mut manifests: BTreeMap<String, Manifest> = BTreeMap::new();
    let mut files: BTreeMap<String, FileReport> = BTreeMap::new();
    for (stage, dir) in &top {
        let mpath = dir.join(MANIFEST_FILE);
        let rel = format!("{stage}/{MANIFEST_FILE}");
        if !mpath.is_file() {
            continue;
        }
        let mut report = FileReport::new(rel.clone());
        match Manifest::load(&mpath, stage) {
            Ok(m) => {
                manifests.insert(stage.clone(), m);
            }
            Err(e) => report.problem(format!("cannot be used: {e}")),
        }
        files.insert(rel, report);
    }
    let mut recorded: BTreeMap<String, (String, String, FileRecord)> = BTreeMap::new();
    for (stage, m) in &manifests {
        for (unit, u) in &m.units {
            for o in &u.outputs {
                recorded.insert(o.path.clone(), (stage.clone(), unit.clone(), o.clone()));
            }
        }
    }

    // Files on disk.
    let mut on_disk: BTreeSet<String> = BTreeSet::new();
    for (stage, dir) in &top {
        let mut rels = Vec::new();
        walk(store, dir, &mut rels)?;
        for rel in rels {
            let rel_s = rel.to_string_lossy().into_owned();
            let name = rel
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            if name == MANIFEST_FILE || name.starts_with(".lock-") {
                continue;
            }
            on_disk.insert(rel_s.clone());
            let mut report = FileReport::new(rel_s.clone());
            if name.contains(TEMP_MARKER) {
                report.problem(
                    "temporary file of an interrupted write (the next run of the stage removes it)",
                );
                files.insert(rel_s, report);
                continue;
            }
            let record = recorded.get(&rel_s);
            match record {
                Some((_, _, rec)) => check_record(&store.join(&rel), rec, &mut report),
                None => report.problem(format!(
                    "not recorded in {stage}/{MANIFEST_FILE} (a file put there by hand, or the \
                     manifest is from another store)"
                )),
            }
            if name.ends_with(".parquet") {
                check_parquet(store, &rel, record.and_then(|r| r.2.rows), &mut report);
            }
            files.insert(rel_s, report);
        }
    }

    // Recorded outputs that are gone.
    for (path, (stage, unit, _)) in &recorded {
        if !on_disk.contains(path) {
            let mut report = FileReport::new(path.clone());
            report.problem(format!(
                "missing: {stage}/{MANIFEST_FILE} records it as an output of unit `{unit}`"
            ));
            files.insert(path.clone(), report);
        }
    }

    // Inputs taken from another stage of this store must still be what the unit was made from.
    for (stage, m) in &manifests {
        for (unit, u) in &m.units {
            for input in &u.inputs {
                let Some((_, _, now)) = recorded.get(&input.path) else {
                    continue;
                };
                if now.blake3 != input.blake3 {
                    for o in &u.outputs {
                        let report = files
                            .entry(o.path.clone())
                            .or_insert_with(|| FileReport::new(o.path.clone()));
                        report.problem(format!(
                            "stale: unit `{unit}` of {stage}/{MANIFEST_FILE} was made from a \
                             different {} than the store now holds (re-run the stage)",
                            input.path
                        ));
                    }
                }
            }
        }
    }

    check_runs(store, &mut files)?;

    Ok(Report {
        store: store.to_path_buf(),
        files: files.into_values().collect(),
        not_checked,
    })
}

/// The training runs (`runs/<run>/`, no manifest): `config.json` and `checkpoints/latest.json`
/// parse, the checkpoint `latest.json` names is a folder of the run, and `train_log.parquet`
/// is the `train_log` artifact, read in full. A run's Burn records are not decoded here (the
/// trainer's resume and rhp-eval check those).
fn check_runs(store: &Path, files: &mut BTreeMap<String, FileReport>) -> Result<()> {
    let runs = rhp_schemas::store::Store::new(store).runs_dir();
    let Ok(entries) = std::fs::read_dir(&runs) else {
        return Ok(());
    };
    let mut dirs: Vec<PathBuf> = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|source| Error::io(runs.clone(), source))?;
        // Folders starting with `.` are imports in progress.
        if entry.path().is_dir() && !entry.file_name().to_string_lossy().starts_with('.') {
            dirs.push(entry.path());
        }
    }
    dirs.sort();
    let rel = |p: &Path| {
        p.strip_prefix(store)
            .unwrap_or(p)
            .to_string_lossy()
            .into_owned()
    };
    let json = |p: &Path, report: &mut FileReport| -> Option<serde_json::Value> {
        match std::fs::read_to_string(p).map(|t| serde_json::from_str::<serde_json::Value>(&t)) {
            Ok(Ok(v)) => Some(v),
            Ok(Err(e)) => {
                report.problem(format!("not valid JSON: {e}"));
                None
            }
            Err(e) => {
                report.problem(format!("cannot be read: {e}"));
                None
            }
        }
    };
    for dir in dirs {
        let run = RunPaths::at(dir);
        // A folder without `config.json` is a run killed before it began: nothing to check.
        let config = run.config();
        if config.exists() {
            let mut report = FileReport::new(rel(&config));
            json(&config, &mut report);
            files.insert(rel(&config), report);
        }
        let latest = run.latest();
        if latest.exists() {
            let mut report = FileReport::new(rel(&latest));
            if let Some(v) = json(&latest, &mut report) {
                match v["dir"].as_str() {
                    Some(d)
                        if rhp_schemas::runs::is_checkpoint_name(d)
                            && latest.with_file_name(d).is_dir() => {}
                    Some(d) => {
                        report.problem(format!("names `{d}`, not a checkpoint folder of the run"))
                    }
                    None => report.problem("has no `dir`"),
                }
            }
            files.insert(rel(&latest), report);
        }
        let log = run.log();
        if log.exists() {
            let log_rel = rel(&log);
            let mut report = FileReport::new(log_rel.clone());
            check_parquet(store, Path::new(&log_rel), None, &mut report);
            files.insert(log_rel, report);
        }
    }
    Ok(())
}

/// Size and hash of a file against its manifest record.
fn check_record(path: &Path, rec: &FileRecord, report: &mut FileReport) {
    let size = match std::fs::metadata(path) {
        Ok(m) => m.len(),
        Err(e) => {
            report.problem(format!("cannot be read: {e}"));
            return;
        }
    };
    if size != rec.size {
        report.problem(format!(
            "{size} bytes, the manifest records {} (truncated or rewritten)",
            rec.size
        ));
        return;
    }
    match hash_file(path) {
        Ok(h) if h == rec.blake3 => {}
        Ok(h) => report.problem(format!(
            "content differs from the manifest's record (BLAKE3 {}, recorded {}): corrupted or \
             changed after it was written",
            &h[..16],
            &rec.blake3[..16.min(rec.blake3.len())]
        )),
        Err(e) => report.problem(format!("cannot be read: {e}")),
    }
}

/// Schema, full decode, row counts and (windows) invariants of one Parquet file.
fn check_parquet(store: &Path, rel: &Path, recorded_rows: Option<u64>, report: &mut FileReport) {
    let path = store.join(rel);
    let probe = match std::fs::File::open(&path)
        .map_err(|e| e.to_string())
        .and_then(|f| {
            parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
                .map_err(|e| e.to_string())
        }) {
        Ok(b) => b,
        Err(e) => {
            report.problem(format!("not a readable Parquet file: {e}"));
            return;
        }
    };
    let footer_rows = probe.metadata().file_metadata().num_rows();
    let tag = key_value(
        probe.metadata().file_metadata().key_value_metadata(),
        SCHEMA_KEY,
    );
    let Some(artifact) = rhp_schemas::catalog::artifact_at(rel, probe.schema()) else {
        report.problem(format!(
            "no artifact lives here (schema tag {})",
            tag.as_deref().unwrap_or("none")
        ));
        return;
    };
    drop(probe);
    report.artifact = Some(artifact.tag());
    let builder = match open_unverified(&path, &artifact) {
        Ok(b) => b,
        Err(e) => {
            report.problem(strip_path(&e.to_string(), &path));
            return;
        }
    };
    let reader = match builder.with_batch_size(8192).build() {
        Ok(r) => r,
        Err(e) => {
            report.problem(format!("cannot be decoded: {e}"));
            return;
        }
    };
    let is_windows = artifact.name == "windows";
    let neighbours = rhp_schemas::features::windows_neighbours(&artifact.schema()).unwrap_or(0);
    // A keys file's windows are checked as the loader will read them: assembled from the risk
    // file of the same name (a window or neighbour that file lacks is a problem too).
    let assembler = if artifact.name == "windows_keys" {
        match rhp_windows::assemble::Assembler::for_keys_file(&path, neighbours) {
            Ok(a) => Some(a),
            Err(e) => {
                report.problem(format!("its windows cannot be assembled: {e}"));
                return;
            }
        }
    } else {
        None
    };
    let mut rows: u64 = 0;
    let mut invariant_problems = Vec::new();
    let mut more = 0usize;
    for batch in reader {
        let batch: RecordBatch = match batch {
            Ok(b) => b,
            Err(e) => {
                report.problem(format!("cannot be decoded after {rows} rows: {e}"));
                return;
            }
        };
        let assembled = match &assembler {
            Some(a) => match a.assemble(&batch) {
                Ok(dense) => Some(dense),
                Err(e) => {
                    report.problem(format!("rows {rows}..: cannot be assembled: {e}"));
                    return;
                }
            },
            None => None,
        };
        if let Some(batch) = assembled.as_ref().or(is_windows.then_some(&batch)) {
            let mut found = Vec::new();
            windows::check_batch(batch, neighbours, rows, &mut found);
            for p in found {
                if invariant_problems.len() < MAX_PROBLEMS_PER_FILE {
                    invariant_problems.push(p);
                } else {
                    more += 1;
                }
            }
        }
        rows += batch.num_rows() as u64;
    }
    report.rows = Some(rows);
    if i64::try_from(rows).ok() != Some(footer_rows) {
        report.problem(format!(
            "decoded {rows} rows, the Parquet footer says {footer_rows}"
        ));
    }
    if let Some(r) = recorded_rows
        && r != rows
    {
        report.problem(format!("{rows} rows, the manifest records {r}"));
    }
    report.problems.extend(invariant_problems);
    if more > 0 {
        report.problem(format!("... and {more} more invariant violations"));
    }
}

/// A store error's text without the leading path (the report names the file already).
fn strip_path(message: &str, path: &Path) -> String {
    let prefix = format!("{}: ", path.display());
    message.strip_prefix(&prefix).unwrap_or(message).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow::datatypes::Schema;

    /// The problems reported for `path`, joined (a panic when the report does not list it).
    fn problems_of(report: &Report, path: &str) -> String {
        report
            .files
            .iter()
            .find(|f| f.path == path)
            .map(|f| f.problems.join("; "))
            .unwrap_or_else(|| panic!("{path} not in the report: {report:?}"))
    }

    #[test]
    fn artifacts_follow_from_the_place_in_the_store() {
        let empty = Schema::empty();
        let tag =
            |p: &str| rhp_schemas::catalog::artifact_at(Path::new(p), &empty).map(|a| a.tag());
        assert_eq!(tag("tracks/highD/01.parquet").as_deref(), Some("tracks/1"));
        assert_eq!(
            tag("tracks/highD/recordings/01.parquet").as_deref(),
            Some("recordings/1")
        );
        assert_eq!(
            tag("tracks/SHRP2/events/Crash.parquet").as_deref(),
            Some("events/1")
        );
        assert_eq!(tag("risk/SHRP2/Crash.parquet").as_deref(), Some("risk/1"));
        assert_eq!(
            tag("intentions/highD-k5.parquet").as_deref(),
            Some("intentions/1")
        );
        assert_eq!(
            tag("runs/demo/train_log.parquet").as_deref(),
            Some("train_log/2")
        );
        // A run's other files are Burn records and JSON, not artifacts.
        assert_eq!(tag("runs/demo/best/train_log.parquet"), None);
        // A windows file without an `nbr_ids` column has no neighbour count: no artifact.
        assert_eq!(tag("windows/highD/01.parquet"), None);
        let w = rhp_schemas::features::windows_schema(3);
        assert_eq!(
            rhp_schemas::catalog::artifact_at(Path::new("windows/highD/01.parquet"), &w)
                .map(|a| a.columns.len()),
            Some(rhp_schemas::features::windows(3).columns.len())
        );
        assert_eq!(tag("tracks/x.parquet"), None);
    }

    #[test]
    fn a_missing_store_is_bad_usage_and_an_empty_one_is_clean() {
        let dir = tempfile::tempdir().unwrap();
        let err = check_store(&dir.path().join("nope")).unwrap_err();
        assert_eq!(rhp_schemas::runtime::stage::UnitError::exit_code(&err), 2);
        assert!(err.to_string().contains("nope: no such store"), "{err}");
        std::fs::create_dir_all(dir.path().join("runs/r1")).unwrap();
        let report = check_store(dir.path()).unwrap();
        assert!(report.is_clean());
        assert_eq!(report.exit_code(), 0);
        assert!(report.not_checked.is_empty(), "{:?}", report.not_checked);
    }

    /// A run's JSON files must parse and its latest checkpoint must exist.
    #[test]
    fn runs_with_broken_json_or_a_dangling_checkpoint_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("runs/r1");
        std::fs::create_dir_all(run.join("checkpoints/step-5")).unwrap();
        std::fs::write(run.join("config.json"), "{\"epochs\": 3").unwrap();
        std::fs::write(run.join("checkpoints/latest.json"), r#"{"dir": "step-9"}"#).unwrap();
        let report = check_store(dir.path()).unwrap();
        let problems = |p: &str| problems_of(&report, p);
        assert!(problems("runs/r1/config.json").contains("not valid JSON"));
        assert!(problems("runs/r1/checkpoints/latest.json").contains("`step-9`"));
        // `..` is a folder, but not one of the run's checkpoints (the trainer's rule).
        std::fs::write(run.join("checkpoints/latest.json"), r#"{"dir": ".."}"#).unwrap();
        let report = check_store(dir.path()).unwrap();
        assert!(problems_of(&report, "runs/r1/checkpoints/latest.json").contains("`..`"));
        std::fs::write(run.join("config.json"), "{}").unwrap();
        std::fs::write(run.join("checkpoints/latest.json"), r#"{"dir": "step-5"}"#).unwrap();
        assert!(check_store(dir.path()).unwrap().is_clean());
    }

    #[test]
    fn unrecorded_temp_and_missing_files_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path();
        std::fs::create_dir_all(store.join("tracks/highD")).unwrap();
        std::fs::write(store.join("tracks/highD/notes.txt"), b"x").unwrap();
        std::fs::write(
            store.join(format!("tracks/highD/.01.parquet{TEMP_MARKER}1-0")),
            b"x",
        )
        .unwrap();
        let mut m = Manifest::new("tracks");
        m.units.insert(
            "highD/02".into(),
            rhp_schemas::runtime::manifest::UnitRecord {
                code_version: "v".into(),
                config_hash: "c".into(),
                inputs: vec![],
                outputs: vec![FileRecord {
                    path: "tracks/highD/02.parquet".into(),
                    size: 1,
                    mtime_ns: None,
                    blake3: "0".repeat(64),
                    rows: Some(1),
                }],
            },
        );
        m.save(&Manifest::path(store, "tracks")).unwrap();
        let report = check_store(store).unwrap();
        let problems = |p: &str| problems_of(&report, p);
        assert!(problems("tracks/highD/notes.txt").contains("not recorded"));
        assert!(
            problems(&format!("tracks/highD/.01.parquet{TEMP_MARKER}1-0"))
                .contains("temporary file")
        );
        assert!(problems("tracks/highD/02.parquet").contains("missing"));
        assert_eq!(problems("tracks/_manifest.json"), "");
        assert_eq!(report.problems(), 3);
        assert_eq!(report.exit_code(), 1);
        assert!(report.text().contains("FAIL tracks/highD/02.parquet"));
    }
}
