//! Kills mid-write: `rhp-ingest highd` is SIGKILLed at seeded random moments, again and again,
//! then run to completion; the store must equal, file for file, the store of an uninterrupted
//! run, with no temporary file left.
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn files(root: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let name = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                out.insert(name, fs::read(&p).unwrap());
            }
        }
    }
    out
}

#[test]
fn killed_runs_converge_to_the_uninterrupted_store() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    let bin = env!("CARGO_BIN_EXE_rhp-ingest");
    let synth = Command::new(bin)
        .args([
            "synth",
            "highd",
            "--out",
            raw.to_str().unwrap(),
            "--recordings",
            "4",
            "--minutes",
            "0.5",
            "--seed",
            "8",
        ])
        .output()
        .unwrap();
    assert!(synth.status.success());
    let run = |store: &Path| {
        Command::new(bin)
            .args([
                "highd",
                "--raw",
                raw.to_str().unwrap(),
                "--store",
                store.to_str().unwrap(),
                "--threads",
                "1",
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    };
    let reference = dir.path().join("reference");
    let started = std::time::Instant::now();
    assert!(run(&reference).wait().unwrap().success());
    let full_ms = started.elapsed().as_millis().max(50) as u64;
    let a = files(&reference);

    // Fifteen trials from an empty store, each killed twice at a random moment of the run (the
    // second kill hits the recovery run), then run to completion.
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut killed = 0;
    for trial in 0..15 {
        let store = dir.path().join(format!("killed-{trial}"));
        for _ in 0..2 {
            let mut child = run(&store);
            std::thread::sleep(Duration::from_millis(rng.random_range(1..full_ms * 4 / 5)));
            if child.try_wait().unwrap().is_none() {
                child.kill().unwrap();
                killed += 1;
            }
            child.wait().unwrap();
        }
        assert!(run(&store).wait().unwrap().success());
        compare(&a, &files(&store), trial);
    }
    eprintln!("{killed} of 30 runs were killed mid-run");
    assert!(
        killed >= 15,
        "only {killed} of 30 runs were still going when killed"
    );
}

fn compare(a: &BTreeMap<String, Vec<u8>>, b: &BTreeMap<String, Vec<u8>>, trial: usize) {
    let names = |m: &BTreeMap<String, Vec<u8>>| {
        m.keys()
            .filter(|k| !k.contains(".lock"))
            .cloned()
            .collect::<Vec<_>>()
    };
    assert_eq!(names(a), names(b), "trial {trial}");
    for (name, bytes) in a {
        if !name.contains(".lock") {
            assert!(
                &b[name] == bytes,
                "trial {trial}: {name} differs from the uninterrupted run"
            );
        }
    }
    assert!(b.keys().all(|k| !k.contains(".rhp-tmp-")));
}
