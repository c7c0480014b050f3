//! The `rhp-ingest` binary: exit codes, the summary line, `--json`, `--keep-going`, the lock.
use std::path::Path;
use std::process::{Command, Output};

fn ingest(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rhp-ingest"))
        .args(args)
        .output()
        .unwrap()
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn synth(raw: &Path) {
    let out = ingest(&[
        "synth",
        "highd",
        "--out",
        raw.to_str().unwrap(),
        "--recordings",
        "2",
        "--minutes",
        "0.2",
        "--seed",
        "4",
    ]);
    assert!(out.status.success(), "{}", text(&out.stderr));
}

#[test]
fn summary_json_and_skips() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw);
    let run = || {
        ingest(&[
            "highd",
            "--raw",
            raw.to_str().unwrap(),
            "--store",
            store.to_str().unwrap(),
            "--json",
        ])
    };
    let first = run();
    assert_eq!(first.status.code(), Some(0), "{}", text(&first.stderr));
    let json: serde_json::Value = serde_json::from_slice(&first.stdout).unwrap();
    assert_eq!(json["done"], 2);
    assert!(json["rows"].as_u64().unwrap() > 0);
    let second = run();
    assert_eq!(second.status.code(), Some(0));
    assert!(
        text(&second.stderr).contains("tracks: 0 done, 2 skipped"),
        "{}",
        text(&second.stderr)
    );
}

#[test]
fn bad_input_exits_2_and_keep_going_lists_failures() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw);
    std::fs::write(raw.join("01_tracks.csv"), "frame,id\n1,2\n").unwrap();
    let args = [
        "highd",
        "--raw",
        raw.to_str().unwrap(),
        "--store",
        store.to_str().unwrap(),
        "--keep-going",
        "--threads",
        "1",
    ];
    let out = ingest(&args);
    assert_eq!(out.status.code(), Some(2));
    let err = text(&out.stderr);
    assert!(
        err.contains("failed: highD/01:") && err.contains("01_tracks.csv:1"),
        "{err}"
    );
    assert!(err.contains("1 done") && err.contains("1 failed"), "{err}");
    assert!(store.join("tracks/highD/02.parquet").exists());
    // Usage errors are exit code 2 as well.
    let out = ingest(&[
        "highd",
        "--raw",
        raw.to_str().unwrap(),
        "--store",
        store.to_str().unwrap(),
        "--shard",
        "3/2",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let out = ingest(&[
        "highd",
        "--raw",
        dir.path().join("nothing").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out.stderr).contains("no such folder"));
}

#[test]
fn shards_split_the_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw);
    let mut done = 0;
    for shard in ["1/2", "2/2"] {
        let out = ingest(&[
            "highd",
            "--raw",
            raw.to_str().unwrap(),
            "--store",
            store.to_str().unwrap(),
            "--shard",
            shard,
            "--json",
        ]);
        assert_eq!(out.status.code(), Some(0));
        let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        done += json["done"].as_u64().unwrap();
        assert_eq!(json["removed"], 0);
    }
    assert_eq!(done, 2);
    let manifest = std::fs::read_to_string(store.join("tracks/_manifest.json")).unwrap();
    assert!(manifest.contains("highD/01") && manifest.contains("highD/02"));
}

#[test]
fn a_second_run_refuses_while_the_lock_is_held() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    synth(&raw);
    let _held =
        rhp_schemas::runtime::lock::StageLock::acquire(&store.join("tracks/.lock-highD"), false)
            .unwrap();
    let out = ingest(&[
        "highd",
        "--raw",
        raw.to_str().unwrap(),
        "--store",
        store.to_str().unwrap(),
        "--no-wait",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        text(&out.stderr).contains("another run of this stage holds the lock"),
        "{}",
        text(&out.stderr)
    );
    assert!(!store.join("tracks/highD/01.parquet").exists());
}
