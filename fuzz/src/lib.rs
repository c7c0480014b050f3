//! `rhp-fuzz`: seeded, structure-aware fuzz drivers of every reader of the RHP pipeline.
//!
//! A [`Target`] is one reader fed by mutated copies of valid inputs ([`mutate`]): the highD CSV
//! triplets, the SHRP2 tables as `.h5`, `.csv` and `.parquet`, and the Parquet (and checkpoint)
//! inputs of the later stages: `tracks` (rhp-features), `windows` (the rhp-train loader and
//! rhp-cluster's sampler), `intentions` (rhp-schemas and rhp-train) and checkpoints (rhp-train's
//! resume and rhp-eval's loading). [`run`] drives a target over a range of cases on worker
//! threads; each case draws its mutation from its own seed (`seed` and the case index), so any
//! case replays alone (`--first-case K --cases 1`). A case must end in one of two ways: the
//! input is rejected with an error naming one of the case's files, or it is accepted and the
//! output passes the target's checks (finite values, nothing half-written). A panic, an error
//! naming no file, an invalid accepted output or a case running past the time limit is a
//! finding.
#![deny(missing_docs)]

pub mod mutate;
pub mod targets;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::cell::RefCell;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How one case ended, as the target saw it.
#[derive(Debug, Clone)]
pub enum Verdict {
    /// The reader accepted the input and its output passed the target's checks.
    Accepted,
    /// The reader refused the input with this error.
    Rejected(String),
    /// The reader accepted the input but its output is invalid (a finding).
    Invalid(String),
}

/// One case: what was mutated, the files an error may name, and the verdict.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The mutation (`01_tracks.csv: mutated`, ``hostile value(s) in `x` ``).
    pub what: String,
    /// Every input file of the case: a rejection must name one of them.
    pub inputs: Vec<PathBuf>,
    /// How it ended.
    pub verdict: Verdict,
}

/// A reader under test.
pub trait Target: Send + Sync {
    /// The reader's name (`highd`, `shrp2-h5`, `tracks`).
    fn name(&self) -> &'static str;
    /// Writes one mutated input under `dir` (empty, private to the calling worker) and runs
    /// the reader on it.
    fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome;
}

/// Options of a fuzz run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Number of cases.
    pub cases: u64,
    /// Index of the first case (cases `first_case..first_case + cases` run).
    pub first_case: u64,
    /// The run's seed: with the case index, it decides each case's mutation.
    pub seed: u64,
    /// A case running longer is a hang: the process reports it and exits with code 3.
    pub time_limit: Duration,
    /// Worker threads.
    pub jobs: usize,
    /// Scratch folder (one sub-folder per worker).
    pub work: PathBuf,
    /// Findings listed in full (the rest are counted).
    pub max_listed: usize,
    /// A progress line on stderr every this many cases (0: none), so a run stopped early still
    /// says how far it got and what it found.
    pub progress_every: u64,
}

/// A case that went wrong.
#[derive(Debug, Clone, Serialize)]
pub struct Finding {
    /// The case index (replay: `--seed S --first-case K --cases 1`).
    pub case: u64,
    /// `panic`, `unnamed-error` or `invalid-output`.
    pub kind: &'static str,
    /// The mutation.
    pub what: String,
    /// The panic message, the error or the check that failed.
    pub message: String,
}

/// What a run of one target found.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// The target.
    pub reader: String,
    /// The run's seed.
    pub seed: u64,
    /// Cases run.
    pub cases: u64,
    /// Cases rejected with an error naming a file.
    pub rejected: u64,
    /// Cases accepted with a valid output.
    pub accepted: u64,
    /// Panics that escaped the readers (findings).
    pub panics: u64,
    /// Panics of a third-party decoder that the reader's own guard
    /// ([`rhp_schemas::runtime::guard::catch_panic`]) turned into an error naming the file: not
    /// findings (those cases count as rejected), counted to show where the guards are needed.
    pub guarded_panics: u64,
    /// The first cases during which a guarded panic happened, to replay and keep as regression
    /// tests: exact with one job; with more, a panic on a reader's own thread may be credited
    /// to a case that ran beside its own (replay each with `--cases 1` to confirm).
    pub guarded_cases: Vec<u64>,
    /// Errors that name none of the case's files.
    pub unnamed_errors: u64,
    /// Accepted cases with invalid output.
    pub invalid_outputs: u64,
    /// Hangs (always 0 in a report: a hang ends the process).
    pub hangs: u64,
    /// The per-case time limit (s).
    pub time_limit_s: f64,
    /// The slowest case's time (ms).
    pub max_case_ms: f64,
    /// The slowest case's index and mutation.
    pub slowest: (u64, String),
    /// Wall time of the run (s).
    pub seconds: f64,
    /// The first findings.
    pub findings: Vec<Finding>,
}

impl Report {
    /// Whether the run found nothing wrong.
    pub fn clean(&self) -> bool {
        self.panics == 0 && self.unnamed_errors == 0 && self.invalid_outputs == 0 && self.hangs == 0
    }

    /// One line for humans.
    pub fn line(&self) -> String {
        format!(
            "{:<15} {:>8} cases  {:>8} rejected  {:>7} accepted  {} panics ({} more caught by \
             a guard)  {} unnamed errors  {} invalid outputs  {} hangs  max case {:.0} ms (case \
             {}, limit {:.0} s)  {:.1} s  {:.0} cases/s",
            self.reader,
            self.cases,
            self.rejected,
            self.accepted,
            self.panics,
            self.guarded_panics,
            self.unnamed_errors,
            self.invalid_outputs,
            self.hangs,
            self.max_case_ms,
            self.slowest.0,
            self.time_limit_s,
            self.seconds,
            self.cases as f64 / self.seconds.max(1e-9)
        )
    }
}

/// The random generator of case `case` of a run seeded `seed` (a SplitMix64 step of both, so
/// neighbouring cases draw unrelated mutations).
pub fn case_rng(seed: u64, case: u64) -> ChaCha8Rng {
    let mut z = seed ^ case.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    ChaCha8Rng::seed_from_u64(z ^ (z >> 31))
}

thread_local! {
    /// The message of the last panic on this thread (set by the hook [`run`] installs).
    static LAST_PANIC: RefCell<Option<String>> = const { RefCell::new(None) };
    /// Whether this thread is a fuzz worker (whose panics each case catches).
    static IS_WORKER: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Panics on threads other than the fuzz workers since the process started, and the first
/// messages: a reader's own thread (a loader's prefetch thread, a rayon worker) may panic
/// without the panic reaching the case's `catch_unwind`. Panics inside a reader's guard are
/// counted apart ([`GUARDED_PANICS`]).
static PANICS_ANYWHERE: AtomicU64 = AtomicU64::new(0);
/// Panics inside [`rhp_schemas::runtime::guard::catch_panic`] since the process started, on any thread:
/// the guard turns each into an error, so the case sees a rejection, not a panic.
static GUARDED_PANICS: AtomicU64 = AtomicU64::new(0);
static PANIC_MESSAGES: Mutex<Vec<String>> = Mutex::new(Vec::new());

/// Replaces the panic hook with one that records the message and its location for the case
/// instead of printing it (panics are findings, reported with their case); a panic that a
/// reader's guard will catch is only counted.
fn install_panic_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            if rhp_schemas::runtime::guard::inside_guard() {
                GUARDED_PANICS.fetch_add(1, Ordering::SeqCst);
                return;
            }
            let payload = rhp_schemas::runtime::guard::panic_message(info.payload())
                .unwrap_or_else(|| "(non-text panic payload)".into());
            let at = info
                .location()
                .map(|l| format!(" at {}:{}", l.file(), l.line()))
                .unwrap_or_default();
            let message = format!("{payload}{at}");
            if !IS_WORKER.with(|w| w.get()) {
                PANICS_ANYWHERE.fetch_add(1, Ordering::SeqCst);
                let mut all = PANIC_MESSAGES.lock().unwrap_or_else(|p| p.into_inner());
                if all.len() < 20 {
                    let thread = std::thread::current()
                        .name()
                        .unwrap_or("unnamed")
                        .to_string();
                    all.push(format!("{message} (thread {thread})"));
                }
            }
            LAST_PANIC.with(|p| *p.borrow_mut() = Some(message));
        }));
    });
}

/// The latest panic recorded on a thread other than the workers (and no longer counted as
/// such), if one happened since `since`.
fn take_panic_elsewhere(since: u64) -> Option<String> {
    let mut all = PANIC_MESSAGES.lock().unwrap_or_else(|p| p.into_inner());
    if PANICS_ANYWHERE.load(Ordering::SeqCst) <= since {
        return None;
    }
    PANICS_ANYWHERE.fetch_sub(1, Ordering::SeqCst);
    all.pop()
}

/// A worker's case in flight and when it started.
type InFlight = Option<(u64, Instant)>;

/// Empties `dir` (creating it if needed).
fn fresh_dir(dir: &Path) -> std::io::Result<()> {
    match std::fs::remove_dir_all(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    std::fs::create_dir_all(dir)
}

/// Whether `message` names one of `inputs`.
fn names_a_file(message: &str, inputs: &[PathBuf]) -> bool {
    inputs
        .iter()
        .any(|p| message.contains(&p.display().to_string()))
}

/// Runs `target` over the cases of `options` on `options.jobs` threads. A case running past
/// the time limit ends the process with exit code 3 after printing the case (a hang cannot be
/// interrupted from inside the process).
pub fn run(target: &dyn Target, options: &RunOptions) -> std::io::Result<Report> {
    install_panic_hook();
    let panics_before = PANICS_ANYWHERE.load(Ordering::SeqCst);
    let guarded_before = GUARDED_PANICS.load(Ordering::SeqCst);
    let start = Instant::now();
    let jobs = options.jobs.max(1);
    let next = AtomicU64::new(options.first_case);
    let end = options.first_case + options.cases;
    let report = Mutex::new(Report {
        reader: target.name().to_string(),
        seed: options.seed,
        cases: 0,
        rejected: 0,
        accepted: 0,
        panics: 0,
        guarded_panics: 0,
        guarded_cases: Vec::new(),
        unnamed_errors: 0,
        invalid_outputs: 0,
        hangs: 0,
        time_limit_s: options.time_limit.as_secs_f64(),
        max_case_ms: 0.0,
        slowest: (0, String::new()),
        seconds: 0.0,
        findings: Vec::new(),
    });
    // Per worker: the case in flight and when it started (the watchdog's view).
    let in_flight: Arc<Mutex<Vec<InFlight>>> = Arc::new(Mutex::new(vec![None; jobs]));
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watchdog = {
        let (in_flight, done) = (in_flight.clone(), done.clone());
        let (limit, name, seed) = (options.time_limit, target.name(), options.seed);
        std::thread::spawn(move || {
            while !done.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(50));
                let slots = in_flight.lock().unwrap_or_else(|p| p.into_inner());
                for (case, t0) in slots.iter().flatten() {
                    if t0.elapsed() > limit {
                        println!(
                            "HANG: {name} case {case} (seed {seed}) ran past the {:.1} s limit; \
                             replay: rhp-fuzz {name} --seed {seed} --first-case {case} --cases 1",
                            limit.as_secs_f64()
                        );
                        std::process::exit(3);
                    }
                }
            }
        })
    };
    let result = std::thread::scope(|scope| -> std::io::Result<()> {
        let mut handles = Vec::new();
        for worker in 0..jobs {
            let (next, report, in_flight) = (&next, &report, &in_flight);
            let dir = options.work.join(format!("{}-{worker}", target.name()));
            handles.push(scope.spawn(move || -> std::io::Result<()> {
                IS_WORKER.with(|w| w.set(true));
                loop {
                    let case = next.fetch_add(1, Ordering::Relaxed);
                    if case >= end {
                        return Ok(());
                    }
                    fresh_dir(&dir)?;
                    let mut rng = case_rng(options.seed, case);
                    let t0 = Instant::now();
                    in_flight.lock().unwrap_or_else(|p| p.into_inner())[worker] = Some((case, t0));
                    let guarded_at_start = GUARDED_PANICS.load(Ordering::SeqCst);
                    let outcome = catch_unwind(AssertUnwindSafe(|| target.case(&mut rng, &dir)));
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    let guarded_during = GUARDED_PANICS.load(Ordering::SeqCst) > guarded_at_start;
                    in_flight.lock().unwrap_or_else(|p| p.into_inner())[worker] = None;
                    let mut r = report.lock().unwrap_or_else(|p| p.into_inner());
                    r.cases += 1;
                    if guarded_during && r.guarded_cases.len() < options.max_listed {
                        r.guarded_cases.push(case);
                    }
                    if ms > r.max_case_ms {
                        r.max_case_ms = ms;
                        let what = outcome
                            .as_ref()
                            .map_or("(panicked)".into(), |o| o.what.clone());
                        r.slowest = (case, what);
                    }
                    let finding = match outcome {
                        Err(_) => {
                            r.panics += 1;
                            // A panic on a reader's own thread that reached this case (rayon
                            // and polars pass them on) is this case's, not one elsewhere.
                            let message = LAST_PANIC
                                .with(|p| p.borrow_mut().take())
                                .or_else(|| take_panic_elsewhere(panics_before))
                                .unwrap_or_else(|| "(no message)".into());
                            Some(("panic", "(the case panicked)".to_string(), message))
                        }
                        Ok(o) => match o.verdict {
                            Verdict::Accepted => {
                                r.accepted += 1;
                                None
                            }
                            Verdict::Rejected(m) if names_a_file(&m, &o.inputs) => {
                                r.rejected += 1;
                                None
                            }
                            Verdict::Rejected(m) => {
                                r.unnamed_errors += 1;
                                Some(("unnamed-error", o.what, m))
                            }
                            Verdict::Invalid(m) => {
                                r.invalid_outputs += 1;
                                Some(("invalid-output", o.what, m))
                            }
                        },
                    };
                    if options.progress_every > 0 && r.cases.is_multiple_of(options.progress_every)
                    {
                        eprintln!(
                            "progress: {} {} cases ({} rejected, {} accepted, {} panics, {} \
                             caught by a guard, {} unnamed errors, {} invalid outputs) in {:.0} s",
                            r.reader,
                            r.cases,
                            r.rejected,
                            r.accepted,
                            r.panics,
                            GUARDED_PANICS.load(Ordering::SeqCst) - guarded_before,
                            r.unnamed_errors,
                            r.invalid_outputs,
                            start.elapsed().as_secs_f64()
                        );
                    }
                    if let Some((kind, what, message)) = finding
                        && r.findings.len() < options.max_listed
                    {
                        r.findings.push(Finding {
                            case,
                            kind,
                            what,
                            message,
                        });
                    }
                }
            }));
        }
        for h in handles {
            h.join()
                .unwrap_or_else(|_| Err(std::io::Error::other("a fuzz worker panicked")))?;
        }
        Ok(())
    });
    done.store(true, Ordering::Relaxed);
    let _ = watchdog.join();
    result?;
    let mut report = report.into_inner().unwrap_or_else(|p| p.into_inner());
    report.seconds = start.elapsed().as_secs_f64();
    report.guarded_panics = GUARDED_PANICS.load(Ordering::SeqCst) - guarded_before;
    // Panics no case caught (on a reader's own threads) are findings too.
    let elsewhere = PANICS_ANYWHERE.load(Ordering::SeqCst) - panics_before;
    if elsewhere > 0 {
        let messages = PANIC_MESSAGES
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .join("; ");
        report.findings.push(Finding {
            case: options.first_case,
            kind: "panic",
            what: format!(
                "{elsewhere} panics on other threads during cases {}..{end}",
                options.first_case
            ),
            message: messages,
        });
        report.panics += elsewhere;
    }
    for w in 0..jobs {
        let _ = std::fs::remove_dir_all(options.work.join(format!("{}-{w}", target.name())));
    }
    Ok(report)
}

/// The process-wide panic counters are shared by every run: a test whose reader panics on its
/// own threads takes this for writing, so that no other test's run counts its panics; every
/// other test that runs a target takes it for reading.
#[cfg(test)]
pub(crate) static PANIC_COUNTERS: std::sync::RwLock<()> = std::sync::RwLock::new(());

#[cfg(test)]
mod tests {
    use super::*;

    struct Panicky;
    impl Target for Panicky {
        fn name(&self) -> &'static str {
            "panicky"
        }
        fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
            use rand::RngExt;
            let file = dir.join("in.txt");
            let verdict = match rng.random_range(0..4) {
                0 => panic!("boom"),
                1 => Verdict::Rejected(format!("{}: bad", file.display())),
                2 => Verdict::Rejected("bad, somewhere".into()),
                _ => Verdict::Accepted,
            };
            Outcome {
                what: "test".into(),
                inputs: vec![file],
                verdict,
            }
        }
    }

    /// A reader whose decoding runs on its own thread, as the windows loader's does: one case in
    /// three its decoder panics inside the reader's guard (an error naming the file), one in three
    /// outside any guard (the thread's panic escapes; the reader still names the file).
    struct ThreadedReader;
    impl ThreadedReader {
        fn kind(rng: &mut ChaCha8Rng) -> u32 {
            use rand::RngExt;
            rng.random_range(0..3)
        }
    }
    impl Target for ThreadedReader {
        fn name(&self) -> &'static str {
            "threaded"
        }
        fn case(&self, rng: &mut ChaCha8Rng, dir: &Path) -> Outcome {
            let file = dir.join("in.parquet");
            let kind = Self::kind(rng);
            let shown = file.display().to_string();
            let verdict = std::thread::spawn(move || match kind {
                0 => rhp_schemas::runtime::guard::catch_panic(|| -> u8 { panic!("bad page") })
                    .map_or_else(
                        |m| Verdict::Rejected(format!("{shown}: {m}")),
                        |_| Verdict::Accepted,
                    ),
                1 => panic!("loose"),
                _ => Verdict::Accepted,
            })
            .join()
            .unwrap_or_else(|_| {
                Verdict::Rejected(format!("{}: reader thread died", file.display()))
            });
            Outcome {
                what: "test".into(),
                inputs: vec![file],
                verdict,
            }
        }
    }

    #[test]
    fn a_guarded_panic_on_a_reader_thread_is_counted_apart_from_a_loose_one() {
        let _alone = PANIC_COUNTERS.write().unwrap_or_else(|p| p.into_inner());
        let tmp = tempfile::tempdir().unwrap();
        let options = RunOptions {
            cases: 60,
            first_case: 0,
            seed: 9,
            time_limit: Duration::from_secs(10),
            jobs: 2,
            work: tmp.path().to_path_buf(),
            max_listed: 1000,
            progress_every: 0,
        };
        let kinds: Vec<u32> = (0..options.cases)
            .map(|case| ThreadedReader::kind(&mut case_rng(options.seed, case)))
            .collect();
        let count = |k| kinds.iter().filter(|&&x| x == k).count() as u64;
        assert!(count(0) > 5 && count(1) > 5, "{kinds:?}");
        let r = run(&ThreadedReader, &options).unwrap();
        assert_eq!(r.guarded_panics, count(0), "{r:?}");
        assert_eq!(r.panics, count(1), "{r:?}");
        assert_eq!(r.rejected, count(0) + count(1), "{r:?}");
        let loose = r.findings.iter().find(|f| f.kind == "panic").unwrap();
        assert!(loose.message.contains("loose at "), "{}", loose.message);
        assert!(!loose.message.contains("bad page"), "{}", loose.message);
        assert!(!r.clean());
    }

    #[test]
    fn panics_and_unnamed_errors_are_findings_counted_per_case() {
        let _shared = PANIC_COUNTERS.read().unwrap_or_else(|p| p.into_inner());
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().to_path_buf();
        let options = RunOptions {
            cases: 200,
            first_case: 0,
            seed: 5,
            time_limit: Duration::from_secs(10),
            jobs: 2,
            work: dir.clone(),
            max_listed: 1000,
            progress_every: 0,
        };
        let r = run(&Panicky, &options).unwrap();
        assert_eq!(r.cases, 200);
        assert_eq!(
            r.panics + r.unnamed_errors + r.rejected + r.accepted,
            200,
            "{r:?}"
        );
        assert!(
            r.panics > 20 && r.unnamed_errors > 20 && r.rejected > 20,
            "{r:?}"
        );
        assert!(!r.clean());
        let panic = r.findings.iter().find(|f| f.kind == "panic").unwrap();
        assert!(panic.message.starts_with("boom at "), "{}", panic.message);
        // The same seed gives the same counts, whatever the threads' interleaving.
        let again = run(&Panicky, &options).unwrap();
        assert_eq!(
            (again.panics, again.unnamed_errors, again.rejected),
            (r.panics, r.unnamed_errors, r.rejected)
        );
    }
}
