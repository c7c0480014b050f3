//! Kills mid-write and runs side by side, for every stage: the highD ingest, features,
//! clustering, training and evaluation (the ingest also has its own kill test in
//! ingest/tests/kill.rs).
//!
//! Each stage runs in child processes (this test binary re-executed with `RHP_FAULT_CHILD` set,
//! so no other package's binary has to be built) on copies of a tiny generated store, and is
//! SIGKILLed at seeded random moments, twice per trial (the second kill hits the recovery run; in
//! every other trial that second killed process is left unreaped, a zombie, while the stage runs
//! again), then run to completion (training with `--resume` once a checkpoint exists, as a user
//! would). Then, for each stage, a kill that surely leaves a temporary file: the child is
//! SIGKILLed as soon as one appears in the store and left unreaped (its PID still taken, as
//! under a container without an init) while the stage runs again (issue 27). Each final store
//! must equal, file for file and row for row, the store of an uninterrupted run, with no
//! temporary file left, and `rhp-check` must find it clean. Then two runs of one stage on one
//! store at once: the second waits for the first (its message names the lock file and the
//! holder) or, with `--no-wait`, refuses with that message; the store ends as one run leaves it.
//!
//! A custom harness (`harness = false`): the same binary is the test and the children.
mod common;

use common::*;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Set in a child: the stage it runs (`ingest`, `features`, `cluster`, `cluster-nowait`,
/// `train`, `eval`).
const CHILD: &str = "RHP_FAULT_CHILD";
/// Set in a child: the store.
const STORE: &str = "RHP_FAULT_STORE";
/// Set in a child: the raw highD folder (ingest).
const RAW: &str = "RHP_FAULT_RAW";
const RUN: &str = "kill";

fn train_args(store: &Path, resume: bool) -> rhp_train::stage::TrainRequest {
    rhp_train::stage::TrainRequest {
        checkpoint_every: 2,
        resume,
        ..common::train_args(store, "highD-k4", RUN)
    }
}

/// The evaluation of the fault tests: the test split of the trained run beside the two
/// baselines, without plots (drawing them would only slow the trials down).
fn eval_options(store: &Path) -> rhp_train::eval::stage::EvalOptions {
    rhp_train::eval::stage::EvalOptions {
        plots: false,
        plot_windows: 0,
        ..rhp_train::eval::stage::EvalOptions::new(store, RUN)
    }
}

/// The child's work: one stage run on the store; returns the exit code.
fn child(stage: &str) -> i32 {
    let store = PathBuf::from(std::env::var_os(STORE).expect("RHP_FAULT_STORE"));
    let code = |r: Result<i32, String>| match r {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    };
    match stage {
        "ingest" => {
            let raw = PathBuf::from(std::env::var_os(RAW).expect("RHP_FAULT_RAW"));
            code(
                rhp_ingest::highd::run(&rhp_ingest::highd::HighdOptions::new(raw, &store))
                    .map(|s| rhp_schemas::runtime::stage::finish(&s, false))
                    .map_err(|e| e.to_string()),
            )
        }
        "features" => code(
            rhp_features::stage::run(&features_config(&store))
                .map(|s| {
                    for l in s.lines() {
                        eprintln!("{l}");
                    }
                    s.exit_code()
                })
                .map_err(|e| e.to_string()),
        ),
        "cluster" | "cluster-nowait" => code(
            rhp_cluster::run(&cluster_options(&store, stage == "cluster"))
                .map(|s| rhp_schemas::runtime::stage::finish(&s, false))
                .map_err(|e| e.to_string()),
        ),
        "train" => {
            // As a user would: resume once a checkpoint exists, otherwise start (again).
            let resume = rhp_train::run::RunDir::new(&store, RUN).latest().exists();
            code(
                rhp_train::stage::run(&train_args(&store, resume))
                    .map(|_| 0)
                    .map_err(|e| e.to_string()),
            )
        }
        "eval" => code(
            rhp_train::eval::stage::run(&eval_options(&store))
                .map(|r| rhp_schemas::runtime::stage::finish(&r.stage, false))
                .map_err(|e| e.to_string()),
        ),
        other => {
            eprintln!("unknown child stage {other}");
            2
        }
    }
}

/// The raw highD folder every ingest child reads (set once by `main`).
static RAW_DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();

fn spawn(stage: &str, store: &Path, capture: bool) -> Child {
    let out = || {
        if capture {
            Stdio::piped()
        } else {
            Stdio::null()
        }
    };
    Command::new(std::env::current_exe().unwrap())
        .env(CHILD, stage)
        .env(STORE, store)
        .env(RAW, RAW_DIR.get().expect("RAW_DIR set by main"))
        .stdout(Stdio::null())
        .stderr(out())
        .spawn()
        .unwrap()
}

/// Runs a child to completion; returns its duration, asserting success.
fn complete(stage: &str, store: &Path) -> Duration {
    let t = Instant::now();
    let out = spawn(stage, store, true).wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{stage} on {} failed: {}",
        store.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    t.elapsed()
}

/// How the stores of interrupted and uninterrupted runs compare, by file. Everything is equal
/// byte for byte (outputs are deterministic), except:
/// - manifests: equal as JSON but for the inputs' modification times (a windows unit records
///   the time its risk input was written by the same run);
/// - the training run folder: Burn's training is not bit for bit reproducible across a resume
///   (nor across runs: floating-point reductions run in another order), so the model,
///   optimiser and state files (`*.bpk`, `state.json`) are compared by existence and the final
///   parameters through the model's predictions, within the training issue's 1e-5 m (see
///   `same_final_parameters`); `train_log.parquet` row for row on `kind`, `step`, `epoch` and
///   `lr` (no step lost or logged twice), without the loss values (the same rounding) and
///   `samples_per_s` (wall-clock speed); `config.json`, `intentions.json` and
///   `checkpoints/latest.json` byte for byte.
fn how(name: &str) -> Compare {
    if name.ends_with("train_log.parquet") {
        Compare::ParquetWithout(&[
            "samples_per_s",
            "loss",
            "loss_coarse",
            "loss_nll",
            "loss_vel",
            "loss_ce",
            "min_ade_m",
            "min_fde_m",
        ])
    } else if name.starts_with("runs/") && (name.ends_with(".bpk") || name.ends_with("state.json"))
    {
        Compare::Exists
    } else if name.ends_with(rhp_schemas::runtime::manifest::MANIFEST_FILE) {
        Compare::Manifest
    } else {
        Compare::Bytes
    }
}

/// The resumed run's final model predicts what the uninterrupted one does (the training
/// issue's criterion, as in train/tests/train_run.rs).
fn same_final_parameters(reference: &Path, trial: &Path, context: &str) {
    use burn::prelude::*;
    use rhp_train::inference::{Checkpoint, load_run};
    let device = Device::flex();
    let (cfg, a) = load_run(reference, RUN, Checkpoint::Last, &device).unwrap();
    let (_, b) = load_run(trial, RUN, Checkpoint::Last, &device).unwrap();
    let n = 8;
    let f = rhp_schemas::features::STEP_FEATURES.len();
    let batch = rhp_model::synthetic::batch(4, n, f, 77, &device);
    let (p, q) = (a.forward(&batch), b.forward(&batch));
    let diff: Vec<f32> = (p.mu - q.mu).abs().max().into_data().try_to_vec().unwrap();
    assert!(
        diff[0] <= 1e-5,
        "{context}: final parameters differ (max mu difference {} m; {} epochs)",
        diff[0],
        cfg.epochs
    );
}

struct Stage {
    name: &'static str,
    from: PathBuf,
    to: PathBuf,
    trials: usize,
    duration: Duration,
}

fn kill_trials(dir: &Path, rng: &mut ChaCha8Rng, s: &Stage) -> usize {
    let mut killed = 0;
    let ms = s.duration.as_millis().max(20) as u64;
    for trial in 0..s.trials {
        let store = dir.join(format!("{}-{trial}", s.name));
        copy_tree(&s.from, &store);
        let mut unreaped = Vec::new();
        for k in 0..2 {
            let mut c = spawn(s.name, &store, false);
            std::thread::sleep(Duration::from_millis(rng.random_range(1..ms * 9 / 10)));
            if c.try_wait().unwrap().is_none() {
                c.kill().unwrap();
                killed += 1;
            }
            // Every other trial leaves its second killed process unreaped while the stage
            // runs again (a zombie, as under a container without an init: its PID stays
            // taken); its temporary files must go all the same (issue 27).
            if k == 1 && trial % 2 == 1 {
                wait_for_zombie(c.id());
                unreaped.push(c);
            } else {
                c.wait().unwrap();
            }
        }
        complete(s.name, &store);
        for mut c in unreaped {
            c.wait().unwrap();
        }
        let context = format!("{} trial {trial}", s.name);
        assert_eq!(
            temps(&store),
            Vec::<String>::new(),
            "{context}: temporary files survived"
        );
        assert_same_store(&s.to, &store, &context, &how);
        if s.name == "train" {
            same_final_parameters(&s.to, &store, &context);
        }
        let report = rhp_check::check_store(&store).unwrap();
        assert!(report.is_clean(), "{context}: {}", report.text());
        std::fs::remove_dir_all(&store).unwrap();
    }
    killed
}

/// The process state letter of `pid` (`Z` for a zombie), from /proc; `None` once reaped.
fn state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(") ")?.1.chars().next()
}

/// A kill that surely leaves a temporary file: the stage's process is SIGKILLed as soon as a
/// temporary file of a write appears in the store, and left unreaped (a zombie, its PID still
/// taken, as under a container without an init) while the stage runs again to completion; the
/// zombie must outlive that run, whose store must equal the uninterrupted run's, hold no
/// temporary file and be clean for rhp-check (issue 27: the PID in a temporary file's name
/// said "alive"; the lock its writer held, released by the kernel at the kill, says "dead").
/// Tries until a kill leaves a file (the writer may rename it into place between the sighting
/// and the kill); returns the attempts it took.
fn kill_at_a_temp(dir: &Path, s: &Stage) -> usize {
    for attempt in 1..=30 {
        let store = dir.join(format!("{}-temp-{attempt}", s.name));
        copy_tree(&s.from, &store);
        let mut c = spawn(s.name, &store, false);
        let until = Instant::now() + Duration::from_secs(120);
        let seen = loop {
            if !temps(&store).is_empty() {
                c.kill().unwrap();
                break true;
            }
            // Finished before any write was seen: reaping it is harmless.
            if c.try_wait().unwrap().is_some() {
                break false;
            }
            assert!(Instant::now() < until, "{}: ran for 120 s", s.name);
            std::thread::yield_now();
        };
        if !seen {
            std::fs::remove_dir_all(&store).unwrap();
            continue;
        }
        let pid = c.id();
        wait_for_zombie(pid);
        let left = temps(&store);
        if left.is_empty() {
            c.wait().unwrap();
            std::fs::remove_dir_all(&store).unwrap();
            continue;
        }
        let context = format!("{}: killed at a temporary file, unreaped", s.name);
        assert_eq!(
            state(pid),
            Some('Z'),
            "{context}: pid {pid} is not a zombie"
        );
        complete(s.name, &store);
        assert_eq!(
            state(pid),
            Some('Z'),
            "{context}: the zombie must outlive the re-run"
        );
        assert_eq!(
            temps(&store),
            Vec::<String>::new(),
            "{context}: {left:?} left by pid {pid}; temporary files survived the re-run"
        );
        assert_same_store(&s.to, &store, &context, &how);
        if s.name == "train" {
            same_final_parameters(&s.to, &store, &context);
        }
        let report = rhp_check::check_store(&store).unwrap();
        assert!(report.is_clean(), "{context}: {}", report.text());
        c.wait().unwrap();
        std::fs::remove_dir_all(&store).unwrap();
        return attempt;
    }
    panic!("{}: no kill of 30 left a temporary file", s.name);
}

/// Waits until process `pid` (killed, not waited on) is a zombie: dead, its files closed and
/// their locks released, its PID still taken.
fn wait_for_zombie(pid: u32) {
    let stat = format!("/proc/{pid}/stat");
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let state = std::fs::read_to_string(&stat)
            .ok()
            .and_then(|s| s.rsplit_once(") ").map(|(_, rest)| rest.chars().next()));
        match state {
            Some(Some('Z')) => return,
            // Reaped already (it had finished before the kill): no zombie to keep.
            None => return,
            _ if Instant::now() > until => panic!("process {pid} is not a zombie after 20 s"),
            _ => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Two runs of one stage on one store at once.
fn side_by_side(dir: &Path, tracks: &Path, features: &Path) {
    // The second features run waits for the first's lock, says so, then finds nothing to do.
    let store = dir.join("locks-features");
    copy_tree(tracks, &store);
    let lock = store.join("risk/.lock-highD");
    let held = rhp_schemas::runtime::lock::StageLock::acquire(&lock, false).unwrap();
    let waiting = spawn("features", &store, true);
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        store_files(&store.join("risk"))
            .keys()
            .all(|k| !k.ends_with(".parquet")),
        "a features run wrote while another held the lock"
    );
    drop(held);
    let out = waiting.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.contains(&format!(
            "waiting for {} (held by pid {})",
            lock.display(),
            std::process::id()
        )),
        "no waiting message naming the lock and its holder: {err}"
    );
    assert_same_store(features, &store, "features after waiting", &how);

    // Two features runs started together: one computes, the other waits, then skips.
    let store = dir.join("locks-features-2");
    copy_tree(tracks, &store);
    let (a, b) = (
        spawn("features", &store, true),
        spawn("features", &store, true),
    );
    let (a, b) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
    assert!(a.status.success() && b.status.success());
    assert_same_store(features, &store, "two features runs at once", &how);

    // --no-wait: the second clustering run refuses at once, naming the lock and the holder,
    // exit code 2, and writes nothing.
    let store = dir.join("locks-cluster");
    copy_tree(features, &store);
    let lock = store.join("intentions/.lock-highD-k4");
    let held = rhp_schemas::runtime::lock::StageLock::acquire(&lock, false).unwrap();
    let out = spawn("cluster-nowait", &store, true)
        .wait_with_output()
        .unwrap();
    drop(held);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&lock.display().to_string())
            && err.contains(&format!("holds the lock (pid {})", std::process::id())),
        "{err}"
    );
    assert!(!store.join("intentions/highD-k4.parquet").exists());
}

fn main() {
    if let Ok(stage) = std::env::var(CHILD) {
        std::process::exit(child(&stage));
    }
    let started = Instant::now();
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.clone(),
        recordings: 2,
        minutes: 0.5,
        seed: 11,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    RAW_DIR.set(raw).unwrap();

    // The uninterrupted reference, stage by stage, timing each run.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let reference = dir.path().join("reference");
    std::fs::create_dir_all(&reference).unwrap();
    let d_ingest = complete("ingest", &reference);
    let tracks = dir.path().join("tracks-only");
    copy_tree(&reference, &tracks);
    let d_features = complete("features", &reference);
    let after_features = dir.path().join("after-features");
    copy_tree(&reference, &after_features);
    let d_cluster = complete("cluster", &reference);
    let after_cluster = dir.path().join("after-cluster");
    copy_tree(&reference, &after_cluster);
    let d_train = complete("train", &reference);
    let after_train = dir.path().join("after-train");
    copy_tree(&reference, &after_train);
    let d_eval = complete("eval", &reference);
    eprintln!(
        "uninterrupted: ingest {:.2} s, features {:.2} s, cluster {:.2} s, train {:.2} s, eval \
         {:.2} s",
        d_ingest.as_secs_f64(),
        d_features.as_secs_f64(),
        d_cluster.as_secs_f64(),
        d_train.as_secs_f64(),
        d_eval.as_secs_f64()
    );
    let windows = rhp_check::check_store(&reference).unwrap();
    assert!(windows.is_clean(), "{}", windows.text());

    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let stages = [
        Stage {
            name: "ingest",
            from: empty.clone(),
            to: tracks.clone(),
            trials: 4,
            duration: d_ingest,
        },
        Stage {
            name: "features",
            from: tracks.clone(),
            to: after_features.clone(),
            trials: 10,
            duration: d_features,
        },
        Stage {
            name: "cluster",
            from: after_features.clone(),
            to: after_cluster.clone(),
            trials: 4,
            duration: d_cluster,
        },
        Stage {
            name: "train",
            from: after_cluster.clone(),
            to: after_train.clone(),
            trials: 5,
            duration: d_train,
        },
        Stage {
            name: "eval",
            from: after_train.clone(),
            to: reference.clone(),
            trials: 4,
            duration: d_eval,
        },
    ];
    // Runs side by side first: they need no training.
    side_by_side(dir.path(), &tracks, &after_features);
    let mut total = 0;
    for s in &stages {
        let t = Instant::now();
        let killed = kill_trials(dir.path(), &mut rng, s);
        eprintln!(
            "{}: {killed} of {} runs killed mid-run; every store recovered ({:.1} s)",
            s.name,
            2 * s.trials,
            t.elapsed().as_secs_f64()
        );
        total += killed;
        let t = Instant::now();
        let attempts = kill_at_a_temp(dir.path(), s);
        eprintln!(
            "{}: killed at a temporary file and left unreaped during the re-run (attempt \
             {attempts}); the store recovered and rhp-check found it clean ({:.1} s)",
            s.name,
            t.elapsed().as_secs_f64()
        );
    }
    assert!(
        total >= 20,
        "only {total} runs were still going when killed"
    );

    eprintln!(
        "kill_stages: {total} kills across ingest, features, cluster, train and eval, locks ok, \
         {:.1} s",
        started.elapsed().as_secs_f64()
    );
}
