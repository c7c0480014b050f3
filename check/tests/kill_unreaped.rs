//! A writer killed and left unreaped (a zombie: its parent has not waited on it, as under a
//! container without an init) must not keep its temporary files alive: the next run of the
//! stage removes them and `rhp-check` finds the store clean (issue 27). The liveness of a
//! writer is the lock it holds on its temporary file (`rhp_schemas::runtime::atomic`), which the kernel
//! releases when the process dies; the PID in the file's name stays in use while the zombie
//! lasts and must not count.
//!
//! For each stage reachable without rhp-train (ingest, features, cluster): this test binary is
//! re-executed as the stage's process (`RHP_KILL_CHILD` set, the `child` test), SIGKILLed as
//! soon as a temporary file of a write appears in the store, and not waited on; the test checks
//! that the child is a zombie with its temporary file still there, re-runs the stage (in this
//! process, the zombie's parent) and requires `rhp_check::check_store` to find no problem.
mod common;

use common::{cluster_options, features_config};
use rhp_schemas::runtime::atomic::TEMP_MARKER;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Set in a child: the stage it runs (`ingest`, `features`, `cluster`).
const CHILD: &str = "RHP_KILL_CHILD";
/// Set in a child: the store.
const STORE: &str = "RHP_KILL_STORE";
/// Set in a child: the raw highD folder (ingest).
const RAW: &str = "RHP_KILL_RAW";

/// One run of `stage` on `store` (raw highD input in `raw`), in this process.
fn run_stage(stage: &str, store: &Path, raw: &Path) {
    match stage {
        "ingest" => {
            let s =
                rhp_ingest::highd::run(&rhp_ingest::highd::HighdOptions::new(raw, store)).unwrap();
            assert!(s.failed.is_empty(), "{s:?}");
        }
        "features" => {
            let s = rhp_features::stage::run(&features_config(store)).unwrap();
            assert_eq!(s.exit_code(), 0);
        }
        "cluster" => {
            let s = rhp_cluster::run(&cluster_options(store)).unwrap();
            assert_eq!(s.exit_code(), 0);
        }
        other => panic!("unknown stage {other}"),
    }
}

/// The child's side: runs its stage, then exits (the test harness never sees it finish).
#[test]
fn child() {
    let Some(stage) = std::env::var_os(CHILD) else {
        return;
    };
    let store = PathBuf::from(std::env::var_os(STORE).unwrap());
    let raw = PathBuf::from(std::env::var_os(RAW).unwrap());
    run_stage(&stage.to_string_lossy(), &store, &raw);
    std::process::exit(0);
}

fn copy(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dest = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy(&p, &dest);
        } else {
            std::fs::copy(&p, &dest).unwrap();
        }
    }
}

/// The temporary files below `dir` (none when it does not exist).
fn temps(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(temps(&p));
        } else if e.file_name().to_string_lossy().contains(TEMP_MARKER) {
            out.push(p);
        }
    }
    out
}

/// The process state letter of `pid` (`Z` for a zombie), from /proc.
fn state(pid: u32) -> Option<char> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?.1.trim_start().chars().next()
}

fn spawn(stage: &str, store: &Path, raw: &Path) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child", "--nocapture", "--test-threads", "1"])
        .env(CHILD, stage)
        .env(STORE, store)
        .env(RAW, raw)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Kills `stage`'s process on a copy of `base` as soon as a temporary file appears in its
/// stage folder `watch`, until a kill leaves one behind; leaves the child unreaped, re-runs the
/// stage here and requires a clean store. Returns the zombies, to be reaped by the caller.
fn kill_unreaped(stage: &str, base: &Path, raw: &Path, watch: &str, work: &Path) -> Vec<Child> {
    let mut zombies = Vec::new();
    for attempt in 0..40 {
        let store = work.join(format!("{stage}-{attempt}"));
        copy(base, &store);
        let mut child = spawn(stage, &store, raw);
        let started = Instant::now();
        let left = loop {
            if !temps(&store.join(watch)).is_empty() {
                child.kill().unwrap();
                break true;
            }
            if started.elapsed() > Duration::from_secs(60) {
                panic!("{stage}: the child ran for a minute");
            }
            // Not yet killed: reaping a child that finished on its own is harmless.
            if child.try_wait().unwrap().is_some() {
                break false;
            }
            std::thread::yield_now();
        };
        if !left {
            continue;
        }
        // SIGKILL is asynchronous: wait (without reaping) until the child is a zombie.
        let pid = child.id();
        let deadline = Instant::now() + Duration::from_secs(10);
        while state(pid) != Some('Z') {
            assert!(Instant::now() < deadline, "{stage}: pid {pid} never died");
            std::thread::sleep(Duration::from_millis(2));
        }
        let leftovers = temps(&store.join(watch));
        if leftovers.is_empty() {
            // It renamed its file into place between the sighting and the kill.
            zombies.push(child);
            continue;
        }
        eprintln!(
            "{stage}: attempt {attempt}: killed pid {pid} (a zombie, not reaped) leaving {leftovers:?}"
        );
        // The zombie's PID is still in use: the PID in the file name would say "alive".
        assert_eq!(state(pid), Some('Z'));
        run_stage(stage, &store, raw);
        assert_eq!(state(pid), Some('Z'), "the zombie must outlive the re-run");
        let report = rhp_check::check_store(&store).unwrap();
        assert!(
            report.is_clean(),
            "{stage}: after a kill left unreaped and a re-run:\n{}",
            report.text()
        );
        assert!(temps(&store).is_empty());
        zombies.push(child);
        return zombies;
    }
    panic!("{stage}: no kill of 40 left a temporary file");
}

#[test]
fn a_writer_killed_and_left_unreaped_leaves_a_clean_store_after_the_next_run() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    rhp_ingest::synth::highd::generate(&rhp_ingest::synth::highd::SynthHighdOptions {
        out: raw.clone(),
        recordings: 2,
        minutes: 0.3,
        seed: 6,
        first_recording: 1,
        truth: false,
        threads: Some(1),
    })
    .unwrap();
    // The inputs of each stage: an empty store, then its predecessors' outputs.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let tracks = dir.path().join("tracks");
    run_stage("ingest", &tracks, &raw);
    let windows = dir.path().join("windows");
    copy(&tracks, &windows);
    run_stage("features", &windows, &raw);
    let work = dir.path().join("work");
    let mut zombies = Vec::new();
    zombies.extend(kill_unreaped("ingest", &empty, &raw, "tracks", &work));
    zombies.extend(kill_unreaped("features", &tracks, &raw, "", &work));
    zombies.extend(kill_unreaped(
        "cluster",
        &windows,
        &raw,
        "intentions",
        &work,
    ));
    // Reaped only now, after every check.
    for mut z in zombies {
        z.wait().unwrap();
    }
}
