//! The incremental unit runner every stage uses: a lock per stage and shard, skip / redo /
//! remove decisions from the manifest, rayon across units, the manifest updated after every
//! unit (so a kill loses at most the units in flight), `--keep-going`, and the summary.
use crate::runtime::atomic::{remove_file, remove_stale_temps};
use crate::runtime::lock::StageLock;
use crate::runtime::manifest::{FileRecord, Manifest, UnitRecord, verify_recorded};
use crate::{Error, Result};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// One of `n` disjoint slices of the units (`--shard i/n`, 1-based), chosen by a stable hash of
/// the unit name so shards can run side by side on one store.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, 1..=count.
    pub index: u32,
    /// Number of shards.
    pub count: u32,
}

impl Shard {
    /// Whether `unit` belongs to this shard.
    pub fn contains(&self, unit: &str) -> bool {
        let h = blake3::hash(unit.as_bytes());
        let mut first = [0u8; 8];
        first.copy_from_slice(&h.as_bytes()[..8]);
        u64::from_le_bytes(first) % u64::from(self.count) == u64::from(self.index - 1)
    }
}

impl FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let bad = || format!("shard `{s}` is not I/N with 1 <= I <= N (e.g. 2/8)");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: u32 = i.trim().parse().map_err(|_| bad())?;
        let count: u32 = n.trim().parse().map_err(|_| bad())?;
        if index == 0 || count == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// A unit of work: its manifest name and its input files.
#[derive(Debug, Clone)]
pub struct Unit {
    /// Name in the manifest (`highD/01`); its first segment is the dataset.
    pub name: String,
    /// Input files, each with the path recorded in the manifest.
    pub inputs: Vec<(PathBuf, String)>,
}

/// An output a unit wrote (already in place, written atomically). A unit's first output is its
/// primary artifact (the summary's `rows` counts its rows).
#[derive(Debug, Clone)]
pub struct Output {
    /// Path on disk.
    pub path: PathBuf,
    /// Rows written.
    pub rows: u64,
}

/// The classification every stage's error gives, for exit codes (one mapping:
/// [`crate::runtime::cli::exit_code_of`]).
pub trait UnitError: std::fmt::Display + Send {
    /// Bad input (exit code 2) rather than an internal or machine failure (exit code 1).
    fn is_bad_input(&self) -> bool;

    /// The process exit code: 2 for bad input or usage, 1 otherwise.
    fn exit_code(&self) -> i32 {
        if self.is_bad_input() { 2 } else { 1 }
    }
}

impl UnitError for Error {
    fn is_bad_input(&self) -> bool {
        Error::is_bad_input(self)
    }
}

/// How a stage runs.
#[derive(Debug, Clone)]
pub struct StageOptions {
    /// The store root.
    pub store: PathBuf,
    /// Stage folder under the store (`tracks`).
    pub stage: String,
    /// Unit-name prefix this run owns (`highD/`): units of other datasets are never touched.
    pub scope: String,
    /// Name, version and output schema of the code (units made by another are redone).
    pub code_version: String,
    /// The configuration that affects outputs, as JSON (its hash decides redo or skip).
    pub config_json: String,
    /// Only this shard's units.
    pub shard: Option<Shard>,
    /// Whether units in the manifest but no longer among the inputs are removed. False when
    /// the user selected a subset (`--recordings`).
    pub remove_missing: bool,
    /// Go on after a failed unit.
    pub keep_going: bool,
    /// Wait for another run's lock (true) or refuse at once.
    pub wait_for_lock: bool,
}

/// A unit that failed.
#[derive(Debug, Clone, Serialize)]
pub struct Failure {
    /// Unit name.
    pub unit: String,
    /// The error, with file, line and column where known.
    pub error: String,
    /// Bad input (rather than internal).
    pub bad_input: bool,
}

/// What a run did.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// Stage folder name.
    pub stage: String,
    /// Units computed.
    pub done: usize,
    /// Units unchanged since their outputs were made.
    pub skipped: usize,
    /// Units whose inputs are gone and whose outputs were removed.
    pub removed: usize,
    /// Units that failed.
    pub failed: Vec<Failure>,
    /// Rows of the primary artifact written by this run.
    pub rows: u64,
    /// Wall time of the run.
    pub seconds: f64,
}

impl Summary {
    /// One line for humans: `tracks: 3 done, 57 skipped, 0 removed, 0 failed, 1200 rows, 1.2 s`.
    pub fn line(&self) -> String {
        format!(
            "{}: {} done, {} skipped, {} removed, {} failed, {} rows, {:.1} s",
            self.stage,
            self.done,
            self.skipped,
            self.removed,
            self.failed.len(),
            self.rows,
            self.seconds
        )
    }

    /// Exit code: 0 when nothing failed, 2 when every failure is bad input, 1 otherwise.
    pub fn exit_code(&self) -> i32 {
        if self.failed.is_empty() {
            0
        } else if self.failed.iter().all(|f| f.bad_input) {
            2
        } else {
            1
        }
    }
}

/// Runs `process` on every unit that needs it and keeps the manifest. `process` writes its
/// outputs atomically and returns them; it must not write anywhere else.
pub fn run_units<E, F>(options: &StageOptions, units: Vec<Unit>, process: F) -> Result<Summary>
where
    E: UnitError,
    F: Fn(&Unit) -> std::result::Result<Vec<Output>, E> + Sync,
{
    let start = Instant::now();
    let stage_dir = options.store.join(&options.stage);
    // A scope may name a sub-unit (`run/split`): its lock is still one file in the stage folder.
    let scope_name = options.scope.trim_end_matches('/').replace('/', "_");
    let lock_name = match options.shard {
        Some(s) => format!(".lock-{scope_name}-shard-{}-of-{}", s.index, s.count),
        None => format!(".lock-{scope_name}"),
    };
    let _lock = StageLock::acquire(&stage_dir.join(lock_name), options.wait_for_lock)?;
    remove_stale_temps(&stage_dir)?;

    let manifest_path = Manifest::path(&options.store, &options.stage);
    let manifest_lock_path = stage_dir.join(".lock-manifest");
    let previous = Manifest::load(&manifest_path, &options.stage)?;
    let config_hash = crate::runtime::manifest::hash_str(&options.config_json);
    let in_shard = |name: &str| options.shard.is_none_or(|s| s.contains(name));

    let units: Vec<Unit> = units.into_iter().filter(|u| in_shard(&u.name)).collect();
    // The manifest is re-read and merged under a cross-process lock at every update, so
    // shards writing the same manifest never lose each other's entries.
    let update = Mutex::new(());
    let commit = |name: &str, record: Option<UnitRecord>| -> Result<()> {
        let _guard = update.lock().unwrap_or_else(|p| p.into_inner());
        let _file_lock = StageLock::acquire(&manifest_lock_path, true)?;
        let mut manifest = Manifest::load(&manifest_path, &options.stage)?;
        match record {
            Some(r) => manifest.units.insert(name.to_string(), r),
            None => manifest.units.remove(name),
        };
        manifest.save(&manifest_path)
    };

    let mut removed = 0;
    if options.remove_missing {
        let gone: Vec<(&String, &UnitRecord)> = previous
            .units
            .iter()
            .filter(|(name, _)| name.starts_with(&options.scope) && in_shard(name))
            .filter(|(name, _)| !units.iter().any(|u| &u.name == *name))
            .collect();
        for (name, record) in gone {
            for out in &record.outputs {
                remove_file(&options.store.join(&out.path))?;
            }
            commit(name, None)?;
            removed += 1;
        }
    }

    let stop = AtomicBool::new(false);
    let failures = Mutex::new(Vec::new());
    let progress = Progress::new(&options.stage, units.len());
    let outcomes: Vec<Result<Outcome>> = units
        .par_iter()
        .map(|unit| {
            if stop.load(Ordering::Relaxed) {
                return Ok(Outcome::NotStarted);
            }
            let old = previous.units.get(&unit.name);
            let mut fresh = Vec::with_capacity(unit.inputs.len());
            let inputs = unit
                .inputs
                .iter()
                .map(|(path, recorded)| {
                    let prev = old.and_then(|o| o.inputs.iter().find(|i| &i.path == recorded));
                    let rec = FileRecord::of(path, recorded.clone(), prev)?;
                    // Whether the hash was computed now rather than reused from the manifest.
                    fresh.push(
                        prev.is_none_or(|p| p.mtime_ns != rec.mtime_ns || p.size != rec.size),
                    );
                    Ok(rec)
                })
                .collect::<Result<Vec<_>>>();
            let inputs = match inputs {
                Ok(i) => i,
                Err(e) => {
                    record_failure(&failures, &stop, options.keep_going, &unit.name, &e);
                    return Ok(Outcome::Failed);
                }
            };
            if let Some(old) = old
                && up_to_date(
                    old,
                    &inputs,
                    &options.code_version,
                    &config_hash,
                    &options.store,
                )
            {
                if inputs != old.inputs {
                    // Same content, newer mtime: remember it so the next run skips hashing.
                    commit(
                        &unit.name,
                        Some(UnitRecord {
                            inputs,
                            ..old.clone()
                        }),
                    )?;
                }
                progress.skipped();
                return Ok(Outcome::Skipped);
            }
            // Inputs another stage wrote into this store must be what it recorded: a flipped
            // byte fails the unit, naming the file, before anything is read or written.
            for (((path, _), rec), fresh) in unit.inputs.iter().zip(&inputs).zip(&fresh) {
                if let Err(e) = verify_recorded(path, fresh.then_some(rec)) {
                    record_failure(&failures, &stop, options.keep_going, &unit.name, &e);
                    return Ok(Outcome::Failed);
                }
            }
            let t0 = Instant::now();
            match process(unit) {
                Ok(outputs) => {
                    let mut records = Vec::with_capacity(outputs.len());
                    // The first output is the unit's primary artifact: its rows are the ones
                    // the summary counts (side tables such as per-recording metadata are not).
                    let rows = outputs.first().map_or(0, |o| o.rows);
                    for out in &outputs {
                        let relative = out
                            .path
                            .strip_prefix(&options.store)
                            .unwrap_or(&out.path)
                            .to_string_lossy()
                            .into_owned();
                        let mut rec = FileRecord::of(&out.path, relative, None)?;
                        rec.rows = Some(out.rows);
                        // Outputs are identified by content alone, so manifests of equal runs
                        // are equal byte for byte.
                        rec.mtime_ns = None;
                        records.push(rec);
                    }
                    // Outputs the unit made before but no longer makes are stale.
                    if let Some(old) = old {
                        for stale in old
                            .outputs
                            .iter()
                            .filter(|o| !records.iter().any(|r| r.path == o.path))
                        {
                            remove_file(&options.store.join(&stale.path))?;
                        }
                    }
                    commit(
                        &unit.name,
                        Some(UnitRecord {
                            code_version: options.code_version.clone(),
                            config_hash: config_hash.clone(),
                            inputs,
                            outputs: records,
                        }),
                    )?;
                    progress.done(&format!(
                        "{}: {} ({} rows, {:.2} s)",
                        options.stage,
                        unit.name,
                        rows,
                        t0.elapsed().as_secs_f64()
                    ));
                    Ok(Outcome::Done(rows))
                }
                Err(e) => {
                    record_failure(&failures, &stop, options.keep_going, &unit.name, &e);
                    Ok(Outcome::Failed)
                }
            }
        })
        .collect();

    progress.finish();
    let mut summary = Summary {
        stage: options.stage.clone(),
        done: 0,
        skipped: 0,
        removed,
        failed: failures.into_inner().unwrap_or_else(|p| p.into_inner()),
        rows: 0,
        seconds: 0.0,
    };
    for outcome in outcomes {
        match outcome? {
            Outcome::Skipped => summary.skipped += 1,
            Outcome::Done(rows) => {
                summary.done += 1;
                summary.rows += rows;
            }
            // Units never started after a failure count as neither done nor skipped.
            Outcome::Failed | Outcome::NotStarted => {}
        }
    }
    summary.seconds = start.elapsed().as_secs_f64();
    Ok(summary)
}

enum Outcome {
    Done(u64),
    Skipped,
    Failed,
    NotStarted,
}

fn up_to_date(
    old: &UnitRecord,
    inputs: &[FileRecord],
    code_version: &str,
    config_hash: &str,
    store: &Path,
) -> bool {
    old.code_version == code_version
        && old.config_hash == config_hash
        && old.inputs.len() == inputs.len()
        && old
            .inputs
            .iter()
            .zip(inputs)
            .all(|(a, b)| a.same_content(b))
        && old
            .outputs
            .iter()
            .all(|o| std::fs::metadata(store.join(&o.path)).is_ok_and(|m| m.len() == o.size))
}

fn record_failure<E: UnitError>(
    failures: &Mutex<Vec<Failure>>,
    stop: &AtomicBool,
    keep_going: bool,
    unit: &str,
    error: &E,
) {
    // With --keep-going the other units go on, so the failure is shown as it happens (and
    // again in the list at the end); otherwise the run stops here and the failure is printed
    // once, by the caller's summary ([`finish`]).
    if keep_going {
        log_line(&format!("FAILED {unit}: {error}"));
    }
    failures
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .push(Failure {
            unit: unit.to_string(),
            error: error.to_string(),
            bad_input: error.is_bad_input(),
        });
    if !keep_going {
        stop.store(true, Ordering::Relaxed);
    }
}

fn log_line(line: &str) {
    eprintln!("{line}");
}

/// A progress bar on stderr when it is a terminal; plain log lines otherwise.
struct Progress(Option<indicatif::ProgressBar>);

impl Progress {
    fn new(stage: &str, units: usize) -> Self {
        use std::io::IsTerminal;
        if !std::io::stderr().is_terminal() {
            return Progress(None);
        }
        let bar = indicatif::ProgressBar::new(units as u64);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} units, {elapsed} (eta {eta}) {msg}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_prefix(stage.to_string());
        Progress(Some(bar))
    }

    fn done(&self, line: &str) {
        match &self.0 {
            Some(bar) => {
                bar.set_message(line.to_string());
                bar.inc(1);
            }
            None => log_line(line),
        }
    }

    fn skipped(&self) {
        if let Some(bar) = &self.0 {
            bar.inc(1);
        }
    }

    fn finish(&self) {
        if let Some(bar) = &self.0 {
            bar.finish_and_clear();
        }
    }
}

/// Prints a run's summary (the line and every failure on stderr; with `json`, the summary as
/// JSON on stdout) and returns the process exit code.
pub fn finish(summary: &Summary, json: bool) -> i32 {
    for f in &summary.failed {
        eprintln!("failed: {}: {}", f.unit, f.error);
    }
    eprintln!("{}", summary.line());
    if json {
        match serde_json::to_string(summary) {
            Ok(text) => println!("{text}"),
            Err(e) => {
                eprintln!("error: cannot print the summary as JSON: {e}");
                return 1;
            }
        }
    }
    summary.exit_code()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::atomic::write_bytes_atomic;
    use std::sync::atomic::AtomicUsize;

    fn options(store: &Path) -> StageOptions {
        StageOptions {
            store: store.to_path_buf(),
            stage: "down".into(),
            scope: "d/".into(),
            code_version: "test 1".into(),
            config_json: "{}".into(),
            shard: None,
            remove_missing: true,
            keep_going: true,
            wait_for_lock: false,
        }
    }

    #[test]
    fn inputs_recorded_upstream_are_verified_before_processing() {
        let dir = tempfile::tempdir().unwrap();
        let store = dir.path();
        // An upstream stage `up` wrote up/d/a.bin and recorded it.
        let input = store.join("up/d/a.bin");
        write_bytes_atomic(&input, b"upstream output").unwrap();
        let mut up = Manifest::new("up");
        let mut rec = FileRecord::of(&input, "up/d/a.bin".into(), None).unwrap();
        rec.mtime_ns = None;
        up.units.insert(
            "d/a".into(),
            UnitRecord {
                code_version: "up 1".into(),
                config_hash: "c".into(),
                inputs: vec![],
                outputs: vec![rec],
            },
        );
        up.save(&Manifest::path(store, "up")).unwrap();
        let calls = AtomicUsize::new(0);
        let unit = Unit {
            name: "d/a".into(),
            inputs: vec![(input.clone(), "up/d/a.bin".into())],
        };
        let run = || {
            run_units(&options(store), vec![unit.clone()], |u: &Unit| {
                calls.fetch_add(1, Ordering::SeqCst);
                let out = store.join("down/d/a.out");
                write_bytes_atomic(&out, &std::fs::read(&u.inputs[0].0).unwrap())?;
                Ok::<_, Error>(vec![Output { path: out, rows: 1 }])
            })
            .unwrap()
        };
        let s = run();
        assert_eq!((s.done, s.failed.len()), (1, 0));
        // Flip a byte (same size): the unit is redone, the input fails its check, the unit
        // fails naming the file, and the stage never reads it.
        std::thread::sleep(std::time::Duration::from_millis(20));
        write_bytes_atomic(&input, b"upstream outpuT").unwrap();
        let s = run();
        assert_eq!((s.done, s.failed.len()), (0, 1), "{s:?}");
        assert_eq!(calls.load(Ordering::SeqCst), 1);
        assert!(s.failed[0].bad_input);
        assert!(
            s.failed[0]
                .error
                .starts_with(&format!("{}: content differs", input.display())),
            "{}",
            s.failed[0].error
        );
        assert_eq!(s.exit_code(), 2);
        // The previous output and its record are kept as they were.
        assert_eq!(
            std::fs::read(store.join("down/d/a.out")).unwrap(),
            b"upstream output"
        );
    }
}
